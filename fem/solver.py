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
  no normal constraint, ``R`` is the prescribed traction's nodal load) and ``v_eps = reg * max|v|``.
  The friction
  law is solved by two Picard iterations (lagged ``N`` and ``|v_t|``), then Newton to
  ``picard_tol``,
  or to round-off: where the relative change stops shrinking (four Newton iterations in a row
  all below ``ROUNDOFF_TOL`` = 1e-7, none less than a tenth of the one before them; Newton's
  quadratic convergence shrinks each by far more), the iteration has reached the accuracy of the
  linear algebra and stops (``Solution.roundoff``). Seen near full density, where the bulk
  viscosity grows without bound: the changes stall at 2-5e-10 against ``picard_tol`` = 1e-10.
  ``mu = 0`` compiles no friction: the solve is one linear solve.

Linear algebra: the friction terms of the Picard and Newton matrices live in the rows
of the ``k`` sliding (tangential) dofs only, ``K = K0 + E M`` (``E`` those rows of the identity,
``M`` a dense ``k x n`` block), so every iteration solves with the one factorization of the
frictionless ``K0`` by the Sherman-Morrison-Woodbury identity
``K^-1 f = y - Z (I + M Z)^-1 M y`` with ``y = K0^-1 f``, ``Z = K0^-1 E``: the same linear systems
as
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
from scipy.linalg.lapack import dgbtrf, dgbtrs
from scipy.sparse.csgraph import reverse_cuthill_mckee
from scipy.sparse.linalg import splu

from .errors import StepError

__all__ = ["DofSets", "FrictionSurface", "Solution", "solve_quasistatic", "ROUNDOFF_TOL"]

ROUNDOFF_TOL = (
    1e-7  # friction iterations: relative changes below this that no longer shrink are round-off
)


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
    def build(
        cls,
        basis,
        mesh,
        punch: str = "rigid",
        wall_friction=0.0,
        punch_friction=0.0,
        bottom_friction=0.0,
    ):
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
        cols = (
            np.concatenate([np.arange(free.size), np.full(top_z.size, free.size)])
            if rigid
            else np.arange(free.size)
        )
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
        return cls(
            n,
            fixed,
            top_z,
            bottom + 1,
            np.setdiff1d(wall + 1, bottom + 1),
            free,
            rigid,
            T,
            tuple(fr),
        )

    # -- derived once (the dataclass is frozen: cached on first use) -------------------------------
    @cached_property
    def Tt(self) -> sp.csr_matrix:
        return self.T.T.tocsr()

    @cached_property
    def reduced(self) -> np.ndarray:
        """Index in ``x`` of every full dof (``-1``: fixed): ``u = T x`` is ``u[a] =
        x[reduced[a]]``."""
        red = np.full(self.n, -1)
        red[self.free] = np.arange(self.free.size)
        if self.rigid:
            red[self.top_z] = self.free.size
        return red

    def to_full(self, x) -> np.ndarray:
        """``T x``: the full dof vector of the reduced unknowns ``x`` (fixed dofs 0)."""
        return np.append(x, 0.0)[self.reduced]

    @cached_property
    def _kept(self):
        return np.where(self.reduced >= 0)[0]

    def to_reduced(self, v) -> np.ndarray:
        """``T^t v``: the reduced vector of a full one (the punch entry sums its tied dofs)."""
        k = self._kept
        return np.bincount(self.reduced[k], weights=v[k], minlength=self.T.shape[1])

    def factorize(self, A):
        """LU factorization of the reduced matrix ``T^t A T`` (an object with ``solve(f)`` for a
        vector or the columns of an array), by :class:`Reduction` (built for ``A``'s sparsity
        pattern on the first call, kept while the pattern is the same: the die model assembles
        every matrix into one fixed pattern)."""
        A = A.tocsr()
        red = self.__dict__.get("_reduction")
        if red is None or not red.matches(A):
            red = Reduction(self, A)
            object.__setattr__(self, "_reduction", red)
        return red.factorize(A)

    def reduce_columns(self, Md) -> np.ndarray:
        """``Md T`` of a dense ``Md`` (rows of a full matrix): its reduced columns."""
        out = Md[:, self.free]
        if self.rigid:
            out = np.concatenate([out, Md[:, self.top_z].sum(axis=1, keepdims=True)], axis=1)
        return out

    @cached_property
    def sliding(self) -> "Sliding":
        return Sliding.build(self)


BAND_MAX = 64  # widest half-bandwidth factorized as a band (LAPACK gbtrf); wider: SuperLU


class Reduction:
    """``T^t A T`` of matrices with one sparsity pattern, by one scatter of ``A.data``, and its LU.

    Banded (the default mesh): the reduced dofs but the rigid punch's are put in the reverse
    Cuthill-McKee order of their pattern, a band of half-width ``kl``, factorized by LAPACK
    ``gbtrf`` (partial pivoting; no fill-reducing analysis per matrix); the punch dof, tied to every
    top dof (a dense row and column), is eliminated by its Schur complement: for
    ``K = [[K11, k12], [k21, k22]]``, ``x2 = (f2 - k21 K11^-1 f1) / (k22 - k21 K11^-1 k12)`` and
    ``x1 = K11^-1 (f1 - k12 x2)``. Wider than ``BAND_MAX`` (fine meshes): SuperLU on the CSC matrix.
    """

    def __init__(self, dofs: "DofSets", A):
        m = dofs.T.shape[1]
        self.indptr, self.indices, self.m = A.indptr.copy(), A.indices.copy(), m
        r = dofs.reduced[np.repeat(np.arange(dofs.n), np.diff(A.indptr))]
        k = dofs.reduced[A.indices]
        self.keep = (r >= 0) & (k >= 0)
        r, k = r[self.keep], k[self.keep]
        uniq, self.slot = np.unique(
            k.astype(np.int64) * m + r, return_inverse=True
        )  # CSC: column-major
        self.csc = (
            (uniq % m).astype(np.int32),
            np.searchsorted(uniq // m, np.arange(m + 1)).astype(np.int32),
        )
        nb = m - 1 if dofs.rigid else m  # the band: every reduced dof but the punch's
        inner = (r < nb) & (k < nb)
        pat = sp.csr_matrix((np.ones(int(inner.sum())), (r[inner], k[inner])), shape=(nb, nb))
        self.order = reverse_cuthill_mckee((pat + pat.T).tocsr(), symmetric_mode=True).astype(int)
        at = np.empty(nb, int)
        at[self.order] = np.arange(nb)  # position of each band dof in the order
        i, j = at[np.minimum(r, nb - 1)], at[np.minimum(k, nb - 1)]
        self.kl = int(np.max(np.abs(i - j)[inner], initial=0))
        self.banded = self.kl <= BAND_MAX and nb > 0
        self.nb, self.rigid, self.ld = (
            nb,
            dofs.rigid,
            3 * self.kl + 1,
        )  # gbtrf: kl more rows for the pivots' fill
        nband = self.ld * nb
        # flat index of every entry: the band (row 2 kl + i - j, column j), then k12, k21, k22
        self.target = np.select(
            [inner, (r < nb) & (k == nb), (r == nb) & (k < nb)],
            [(2 * self.kl + i - j) * nb + j, nband + i, nband + nb + j],
            nband + 2 * nb,
        )
        self.size = nband + 2 * nb + 1

    def matches(self, A) -> bool:
        return np.array_equal(self.indptr, A.indptr) and np.array_equal(self.indices, A.indices)

    def matrix(self, A) -> sp.csc_matrix:
        """``T^t A T`` (CSC) of a matrix with this pattern."""
        m = self.m
        data = np.bincount(self.slot, weights=A.data[self.keep], minlength=self.csc[0].size)
        return sp.csc_matrix((data, *self.csc), shape=(m, m))

    def factorize(self, A):
        if not self.banded:
            return splu(self.matrix(A))
        return _BorderedBandLU(
            self, np.bincount(self.target, weights=A.data[self.keep], minlength=self.size)
        )


class _BorderedBandLU:
    """The LU of :class:`Reduction` (banded case): ``solve(f)`` in the reduced dofs' order."""

    def __init__(self, red: Reduction, data):
        n, kl = red.nb, red.kl
        ab = data[: red.ld * n].reshape(red.ld, n)
        self.red = red
        self.lu, self.piv, info = dgbtrf(ab, kl, kl, overwrite_ab=True)
        if info != 0:
            raise RuntimeError(f"Factor is exactly singular (gbtrf info {info})")
        if red.rigid:
            off = red.ld * n
            self.k12, self.k21, k22 = (
                data[off : off + n],
                data[off + n : off + 2 * n],
                data[off + 2 * n],
            )
            self.w = self._band_solve(self.k12)
            self.schur = k22 - self.k21 @ self.w

    def _band_solve(self, f):
        x, info = dgbtrs(self.lu, self.red.kl, self.red.kl, f, self.piv)
        return x

    def solve(self, f):
        red = self.red
        x = np.empty_like(f, dtype=float)
        y = self._band_solve(f[red.order])
        if red.rigid:
            x2 = (f[-1] - self.k21 @ y) / self.schur
            y = y - (self.w[:, None] * x2 if y.ndim == 2 else self.w * x2)
            x[-1] = x2
        x[red.order] = y
        return x


@dataclass(frozen=True)
class Sliding:
    """Every sliding (tangential) dof of all friction surfaces in one set, with its surface's
    normal dof, outward normal sign, mu and whether its normal force is prescribed; ``red``: its
    index in ``x``; ``rows``: the distinct reduced rows the friction terms change; ``at``: the
    position of each sliding dof's row in ``rows``."""

    tangential: np.ndarray
    normal: np.ndarray
    normal_sign: np.ndarray
    mu: np.ndarray
    prescribed: np.ndarray
    red: np.ndarray
    rows: np.ndarray
    at: np.ndarray

    @property
    def distinct_rows(self) -> bool:
        return self.rows.size == self.red.size

    @cached_property
    def row_order(self) -> np.ndarray:
        """The sliding dof of each row of ``rows`` (when ``distinct_rows``)."""
        return np.argsort(self.at)

    @classmethod
    def build(cls, dofs: "DofSets"):
        surf = dofs.friction
        cat = lambda f: np.concatenate([f(s) for s in surf]) if surf else np.zeros(0)  # noqa: E731
        tang = cat(lambda s: s.tangential).astype(int)
        if np.unique(tang).size != tang.size:
            raise ValueError("a dof slides on two friction surfaces")
        red = dofs.reduced[tang]
        rows = np.unique(red)
        return cls(
            tang,
            cat(lambda s: s.normal).astype(int),
            cat(lambda s: np.full(s.tangential.size, s.normal_sign)),
            cat(lambda s: np.full(s.tangential.size, s.mu)),
            cat(lambda s: np.full(s.tangential.size, s.prescribed)).astype(bool),
            red,
            rows,
            np.searchsorted(rows, red),
        )

    def normal_force(self, R, b=None):
        """Compressive nodal normal force ``-n . R`` of every sliding dof (``b`` on a prescribed
        surface)."""
        Rn = R[self.normal]
        if b is not None and np.any(self.prescribed):
            Rn = np.where(self.prescribed, b[self.normal], Rn)
        return -self.normal_sign * Rn


@dataclass
class Solution:
    u: np.ndarray  # full dof vector
    reaction: np.ndarray  # A u - b: nodal force the supports/punch exert on the body
    friction_force: np.ndarray  # lumped friction nodal forces on the body (full vector)
    punch_velocity: float
    iterations: int
    roundoff: bool = (
        False  # the friction iteration stopped at round-off, above its tolerance (module docstring)
    )


def coulomb_regularized(vt, N, mu, veps):
    """Regularized Coulomb friction force on the body, as a load on the left:
    ``mu N v_t / sqrt(v_t^2 + v_eps^2)`` (``N >= 0`` the compressive normal force)."""
    return mu * N * vt / np.sqrt(vt**2 + veps**2)


def _friction(u, R, dofs, veps, jacobian, A_rows=None, b=None):
    """Lumped friction nodal forces ``g`` (as a load on the left: A u - b + g = 0) and, if asked,
    the rows of the sliding dofs of the reduced Jacobian ``T^t (dg/du) T`` (dense, ``k x n_x``, rows
    ``dofs.sliding.rows``). ``A_rows``: the rows of ``A T`` of the sliding dofs' normal dofs (dense;
    the normal force ``N = -n . (A u - b)_normal`` depends on ``u`` where in contact); ``b``: the
    load
    vector (normal force of a prescribed-traction surface)."""
    sl = dofs.sliding
    g = np.zeros(dofs.n)
    Rn = sl.normal_force(R, b)
    N = np.maximum(Rn, 0.0)
    vt = u[sl.tangential]
    g[sl.tangential] = coulomb_regularized(vt, N, sl.mu, veps)
    if not jacobian:
        return g
    # d/dv of mu N v/q  and  d/du of N (N = -n . (A u - b)_normal where in contact)
    q = np.sqrt(vt**2 + veps**2)
    act = (Rn > 0) & ~sl.prescribed  # a prescribed N does not depend on u
    Ms = (
        A_rows * np.where(act, sl.mu * (vt / q) * (-sl.normal_sign), 0.0)[:, None]
    )  # one row per sliding dof
    Ms[np.arange(vt.size), sl.red] += sl.mu * N * veps**2 / q**3
    return g, _sum_rows(Ms, sl)


def _sum_rows(Ms, sl):
    """The rows of the sliding dofs ``Ms`` summed into the distinct reduced rows ``sl.rows``."""
    if sl.distinct_rows:
        return Ms[sl.row_order]
    M = np.zeros((sl.rows.size, Ms.shape[1]))
    np.add.at(M, sl.at, Ms)
    return M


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


def solve_quasistatic(
    A,
    b,
    dofs: DofSets,
    punch_force: float,
    regularization: float = 1e-3,
    tol: float = 1e-10,
    maxiter: int = 50,
    time=None,
    normal_load=None,
) -> Solution:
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
    fp = np.zeros(T.shape[1])
    if dofs.rigid:
        fp[-1] = punch_force
    lu = dofs.factorize(A)  # of T^t A T
    rhs = dofs.to_reduced(b) + fp
    x = lu.solve(rhs)
    u = dofs.to_full(x)
    it = 0
    roundoff = False
    g = np.zeros(dofs.n)
    if dofs.friction:
        vmax = np.max(np.abs(u))
        veps = regularization * vmax if vmax > 0 else 1.0
        sl = dofs.sliding
        rows, tang = sl.rows, sl.tangential
        solve = _rows_update_solver(lu, rows, T.shape[1])
        A_rows = dofs.reduce_columns(A[sl.normal].toarray())
        hist = []
        for it in range(1, maxiter + 1):
            R = A @ u - b
            if it <= 2:  # Picard: friction as a lagged drag coefficient
                g = _friction(u, R, dofs, veps, False, b=nb)
                c = np.divide(g[tang], u[tang], out=np.zeros(tang.size), where=u[tang] != 0)
                Ms = np.zeros((tang.size, T.shape[1]))
                Ms[np.arange(tang.size), sl.red] = c
                x_new = solve(_sum_rows(Ms, sl), rhs)
            else:  # Newton on F(x) = T^t (A T x - b + g(T x)) - fp, backtracking on |F|
                g, M = _friction(u, R, dofs, veps, True, A_rows, b=nb)
                F_R = dofs.to_reduced(R) - fp
                F = F_R + dofs.to_reduced(g)
                step = solve(M, F)
                # along x - lam step, only the sliding dofs and their normal forces enter the
                # friction: R(x - lam step) = R(x) - lam A T step, v_t = (x - lam step)[red]
                A_step = A @ dofs.to_full(step)
                F_step = dofs.to_reduced(A_step)
                Rn = sl.normal_force(R, nb)
                Rn_step = np.where(
                    sl.prescribed, 0.0, -sl.normal_sign * A_step[sl.normal]
                )  # a prescribed N is fixed
                f0 = np.linalg.norm(F)
                lam = 1.0
                for _ in range(30):
                    x_new = x - lam * step
                    N_new = np.maximum(Rn - lam * Rn_step, 0.0)
                    g_t = coulomb_regularized(x_new[sl.red], N_new, sl.mu, veps)
                    F_new = F_R - lam * F_step + np.bincount(sl.red, weights=g_t, minlength=x.size)
                    if np.linalg.norm(F_new) < f0 or lam < 1e-6:
                        break
                    lam *= 0.5
            dx = np.max(np.abs(x_new - x))
            hist.append(dx / max(np.max(np.abs(x_new)), 1e-300))
            x = x_new
            u = dofs.to_full(x)
            if it > 2 and dx <= tol * max(np.max(np.abs(x)), 1e-300):
                break
            if it > 6 and _stalled_at_roundoff(hist[-5:]):
                roundoff = True
                break
        else:
            raise StepError(
                f"friction iteration did not converge in {maxiter} iterations "
                "(relative changes of the last iterations: "
                f"{np.array2string(np.array(hist[-6:]), precision=2)})",
                time=time,
            )
        g = _friction(u, A @ u - b, dofs, veps, False, b=nb)
    R = A @ u - b
    V = float(u[dofs.top_z[0]]) if dofs.top_z.size else 0.0
    return Solution(u, R, -g, V, it, roundoff)


def _stalled_at_roundoff(last5) -> bool:
    """The last four relative changes all below :data:`ROUNDOFF_TOL` and none less than a tenth of
    the change before it (``last5``: the last five changes): no longer converging, at round-off."""
    h = np.asarray(last5, dtype=float)
    return h.size == 5 and bool(np.all(h[1:] <= ROUNDOFF_TOL) and np.all(h[1:] >= 0.1 * h[:-1]))
