"""One quasi-static solve of the die problem with the boundary conditions of SPEC 9.

Boundaries (node sets of the mesh's named facets; vector dofs are interleaved, node k owns dofs
``2k`` (r) and ``2k+1`` (z)):

- axis ``v_r = 0``; die wall ``v_r = 0``; bottom punch ``v_z = 0`` (all Dirichlet, zero);
- top punch, ``rigid`` (default): every top ``v_z`` equals one unknown punch velocity ``V``,
  whose equation is the total force ``F = -p pi R^2`` (a master dof through a tie matrix
  ``u = T x``); ``flexible``: uniform traction ``-p`` on the top face, ``v_z`` free;
- regularized Coulomb friction on the die wall (and optionally the punch faces), lumped at the
  nodes: the tangential nodal force on the body is ``f_t = -mu N v_t / sqrt(v_t^2 + v_eps^2)``
  with ``N = max(-n . R, 0)`` the compressive nodal normal force (``R`` the reaction of the
  normal constraint, ``n`` the outward normal sign; on the face of a flexible punch, which has
  no normal constraint, ``R`` is the prescribed traction's nodal load) and ``v_eps = reg * max|v|``. The friction
  law is solved by two Picard iterations (lagged ``N`` and ``|v_t|``), then Newton to ``picard_tol``.
  ``mu = 0`` compiles no friction: the solve is one linear solve.

Linear algebra (issue 17): the friction terms of the Picard and Newton matrices live in the rows
of the ``k`` sliding (tangential) dofs only, ``K = K0 + E M`` (``E`` those rows of the identity,
``M`` a dense ``k x n`` block), so every iteration solves with the one factorization of the
frictionless ``K0`` by the Sherman-Morrison-Woodbury identity
``K^-1 f = y - Z (I + M Z)^-1 M y`` with ``y = K0^-1 f``, ``Z = K0^-1 E``: the same linear systems as
factorizing each ``K``, to round-off, at one factorization per solve.

The same routine solves the rate problem of the loading regime: there the load is the punch
force rate and ``N`` the normal-force rate, so ``f_t`` is the friction-force rate of steady
sliding (``d/dt (mu N) sign(v_t)``).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from .errors import StepError

__all__ = ["DofSets", "FrictionSurface", "Solution", "solve_quasistatic"]


@dataclass(frozen=True)
class FrictionSurface:
    """Nodes of one sliding surface: tangential and normal dofs, outward normal sign, mu."""

    name: str
    tangential: np.ndarray
    normal: np.ndarray
    normal_sign: float
    mu: float
    prescribed: bool = False  # normal force = the prescribed traction load (flexible punch face)


@dataclass(frozen=True)
class DofSets:
    """Dof bookkeeping built once from the initial mesh (facet sets travel with the mesh)."""

    n: int
    fixed: np.ndarray
    top_z: np.ndarray
    bottom_z: np.ndarray
    wall_z: np.ndarray
    free: np.ndarray
    rigid: bool
    T: sp.csr_matrix  # u = T x  (x: free dofs, then the punch dof if rigid)
    friction: tuple

    @classmethod
    def build(cls, basis, mesh, punch: str = "rigid", wall_friction=0.0, punch_friction=0.0,
              bottom_friction=0.0):
        def nodes(name):
            dofs = basis.get_dofs(mesh.boundaries[name]).all("u^1")  # r-dofs, one per node
            return np.sort(dofs)

        axis, wall, bottom, top = (nodes(k) for k in ("axis", "wall", "bottom", "top"))
        n = basis.N
        fixed = np.unique(np.concatenate([axis, wall, bottom + 1]))
        top_z = np.setdiff1d(top + 1, fixed)
        rigid = punch == "rigid"
        if punch not in ("rigid", "flexible"):
            raise ValueError(f"punch must be 'rigid' or 'flexible', got {punch!r}")
        mask = np.ones(n, bool)
        mask[fixed] = False
        if rigid:
            mask[top_z] = False
        free = np.where(mask)[0]
        ncol = free.size + (1 if rigid else 0)
        rows = np.concatenate([free, top_z]) if rigid else free
        cols = np.concatenate([np.arange(free.size), np.full(top_z.size, free.size)]) if rigid else np.arange(free.size)
        T = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n, ncol))
        fr = []
        for name, mu, ns, tang, norm in (
            ("wall", wall_friction, 1.0, wall + 1, wall),
            ("top", punch_friction, 1.0, top, top + 1),
            ("bottom", bottom_friction, -1.0, bottom, bottom + 1),
        ):
            prescribed = name == "top" and not rigid
            if not np.isfinite(mu) or mu < 0:
                raise ValueError(f"{name} friction coefficient must be >= 0, got {mu!r}")
            if mu > 0:
                keep = ~np.isin(tang, fixed)  # a fixed tangential dof cannot slide
                fr.append(FrictionSurface(name, tang[keep], norm[keep], ns, float(mu), prescribed))
        return cls(n, fixed, top_z, bottom + 1, np.setdiff1d(wall + 1, bottom + 1), free, rigid, T, tuple(fr))

    # -- derived once (the dataclass is frozen: cached on first use) -------------------------------
    @cached_property
    def Tt(self) -> sp.csr_matrix:
        return self.T.T.tocsr()

    @cached_property
    def reduced(self) -> np.ndarray:
        """Index in ``x`` of every full dof (``-1``: fixed): ``u = T x`` is ``u[a] = x[reduced[a]]``."""
        red = np.full(self.n, -1)
        red[self.free] = np.arange(self.free.size)
        if self.rigid:
            red[self.top_z] = self.free.size
        return red

    @cached_property
    def sliding(self):
        """``(rows, tangential, row_of)``: the reduced rows of the sliding dofs (the rows the
        friction terms change), every sliding dof of all surfaces, and its position in ``rows``."""
        tang = np.unique(np.concatenate([s.tangential for s in self.friction])) if self.friction else np.zeros(0, int)
        rows = np.unique(self.reduced[tang])
        return rows, tang, np.searchsorted(rows, self.reduced[tang])


@dataclass
class Solution:
    u: np.ndarray  # full dof vector
    reaction: np.ndarray  # A u - b: nodal force the supports/punch exert on the body
    friction_force: np.ndarray  # lumped friction nodal forces on the body (full vector)
    punch_velocity: float
    iterations: int


def _friction(u, R, dofs, veps, jacobian, A_rows=None, b=None):
    """Lumped friction nodal forces ``g`` (as a load on the left: A u - b + g = 0) and, if asked,
    the rows of the sliding dofs of the reduced Jacobian ``T^t (dg/du) T`` (dense, ``k x n_x``, rows
    ``dofs.sliding[0]``). ``A_rows``: per surface, the rows of its normal dofs of ``A T`` (dense; the
    normal force ``N = -n . (A u - b)_normal`` depends on ``u`` where in contact); ``b``: the load
    vector (normal force of a prescribed-traction surface)."""
    g = np.zeros(dofs.n)
    if jacobian:
        rows, _, _ = dofs.sliding
        M = np.zeros((rows.size, dofs.T.shape[1]))
    for k, s in enumerate(dofs.friction):
        Rn = -s.normal_sign * (b[s.normal] if s.prescribed else R[s.normal])
        N = np.maximum(Rn, 0.0)
        vt = u[s.tangential]
        q = np.sqrt(vt**2 + veps**2)
        g[s.tangential] = s.mu * N * vt / q
        if jacobian:
            # d/dv of mu N v/q  and  d/du of N (N = -n . (A u - b)_normal where in contact)
            red = dofs.reduced[s.tangential]
            at = np.searchsorted(rows, red)
            np.add.at(M, (at, red), s.mu * N * veps**2 / q**3)
            act = Rn > 0
            if np.any(act) and not s.prescribed:  # a prescribed N does not depend on u
                scale = s.mu * (vt / q)[act] * (-s.normal_sign)
                np.add.at(M, at[act], scale[:, None] * A_rows[k][act])
    if not jacobian:
        return g
    return g, M


def _rows_update_solver(lu, rows, n):
    """``solve(M, f)``: the solution of ``(K0 + E M) x = f`` (``E``: the columns ``rows`` of the
    identity, ``M`` dense ``len(rows) x n``) from the factorization ``lu`` of ``K0`` (Woodbury)."""
    E = np.zeros((n, rows.size))
    E[rows, np.arange(rows.size)] = 1.0
    Z = lu.solve(E)
    eye = np.eye(rows.size)

    def solve(M, f):
        y = lu.solve(f)
        return y - Z @ np.linalg.solve(eye + M @ Z, M @ y)
    return solve


def solve_quasistatic(A, b, dofs: DofSets, punch_force: float, regularization: float = 1e-3,
                      tol: float = 1e-10, maxiter: int = 50, time=None, normal_load=None) -> Solution:
    """Solve ``A u - b + g(u) = 0`` with the constraints of ``dofs`` (see module docstring).

    ``A``: assembled viscous (or tangent) matrix; ``b``: load without the punch force;
    ``punch_force``: total z-force of the rigid punch on the body (``-p pi R^2``), ignored
    for a flexible punch (whose traction is already in ``b``). With friction: ``v_eps`` is fixed
    from the frictionless solution, then two Picard (lagged coefficient) iterations and Newton
    iterations on the full regularized law to ``|dx| <= tol |x|``. ``normal_load``: nodal load of
    the flexible punch's traction (the normal force of its face friction), else unused.
    """
    nb = normal_load
    T = dofs.T
    Tt = dofs.Tt
    fp = np.zeros(T.shape[1])
    if dofs.rigid:
        fp[-1] = punch_force
    K0 = (Tt @ A @ T).tocsc()
    lu = splu(K0)
    x = lu.solve(Tt @ b + fp)
    u = T @ x
    it = 0
    g = np.zeros(dofs.n)
    if dofs.friction:
        vmax = np.max(np.abs(u))
        veps = regularization * vmax if vmax > 0 else 1.0
        rows, tang, row_of = dofs.sliding
        solve = _rows_update_solver(lu, rows, T.shape[1])
        A_rows = [(A[s.normal] @ T).toarray() for s in dofs.friction]
        red_t = dofs.reduced[tang]
        hist = []
        for it in range(1, maxiter + 1):
            R = A @ u - b
            if it <= 2:  # Picard: friction as a lagged drag coefficient
                g = _friction(u, R, dofs, veps, False, b=nb)
                c = np.divide(g[tang], u[tang], out=np.zeros(tang.size), where=u[tang] != 0)
                M = np.zeros((rows.size, T.shape[1]))
                np.add.at(M, (row_of, red_t), c)
                x_new = solve(M, Tt @ b + fp)
            else:  # Newton on F(x) = T^t (A T x - b + g(T x)) - fp, backtracking on |F|
                g, M = _friction(u, R, dofs, veps, True, A_rows, b=nb)
                F = Tt @ (R + g) - fp
                step = solve(M, F)
                f0 = np.linalg.norm(F)
                lam = 1.0
                for _ in range(30):
                    x_new = x - lam * step
                    u_new = T @ x_new
                    R_new = A @ u_new - b
                    F_new = Tt @ (R_new + _friction(u_new, R_new, dofs, veps, False, b=nb)) - fp
                    if np.linalg.norm(F_new) < f0 or lam < 1e-6:
                        break
                    lam *= 0.5
            dx = np.max(np.abs(x_new - x))
            hist.append(dx / max(np.max(np.abs(x_new)), 1e-300))
            x = x_new
            u = T @ x
            if it > 2 and dx <= tol * max(np.max(np.abs(x)), 1e-300):
                break
        else:
            raise StepError(f"friction iteration did not converge in {maxiter} iterations "
                            f"(relative changes of the last iterations: {np.array2string(np.array(hist[-6:]), precision=2)})", time=time)
        g = _friction(u, A @ u - b, dofs, veps, False, b=nb)
    R = A @ u - b
    V = float(u[dofs.top_z[0]]) if dofs.top_z.size else 0.0
    return Solution(u, R, -g, V, it)
