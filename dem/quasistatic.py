"""Quasi-static implicit integration of the viscous (sintering) stages.

Above the switch temperature every particle contact is a Maxwell contact (SPEC 3.3; rotations and
tangential forces off) and the assembly is in quasi-static equilibrium: the inertia the explicit
scheme carries (and bounds with the inertia number, mass and time scaling) is removed, not bounded.
One step of length ``dt`` solves for the particle velocities ``v`` (constant over the step) and,
under pressure control, the punch velocity ``w`` that balance every force at the end of the step.

Per contact the end-of-step force is affine in its approach rate ``delta_dot``, through the exact
Maxwell update of :func:`dem.sintering.maxwell_update` (the same function the explicit kernel
calls): ``N = A + B delta_dot - F_s`` with ``A = maxwell_update(N_M, 0, k_n, eta, dt) = N_M e^{-x}``
and ``B = maxwell_update(0, 1, k_n, eta, dt) = eta (1 - e^{-x})``, ``x = dt k_n / eta``, and
``delta_dot = -n . (v_j - v_i) + (r_i + r_j) r'/r`` (the thermal growth of the radii does not load
the dashpot, SPEC 3.2). With ``g_c`` the gradient of ``delta_dot`` in the unknowns ``u = (v, w)``
the force balance ``sum_c -g_c N_c + f_ext = 0`` is the sparse symmetric positive semi-definite
system

    (sum_c B_c g_c g_c^T + Z) u = f_ext - sum_c g_c (A_c - F_s,c + B_c delta_dot_0,c)

(``3 N`` unknowns, plus ``w`` with the load ``p A`` on its right-hand side). Walls are rigid
Kelvin-Voigt contacts as in the explicit code (:func:`dem.contact_laws.normal_elastic`, Hertz or
linear), taken implicitly (backward Euler on the overlap at the end of the step, Newton-linearised;
a contact that would pull is dropped: walls act as unilateral constraints). The contact damping
``c_n`` of the explicit code is left out: it scales with ``sqrt(mass)`` and is negligible against
``eta`` in the inertia-free limit (``c_n ~ 1e-3 N s/m``, ``eta ~ 1e4 N s/m`` for a 1 um neck at
1400 degC).

**Neck (nonlinear).** ``eta = pi a^4 / (8 D_eff)`` (:func:`dem.sintering.gb_viscosity`) grows with
the approach through the neck law (:func:`dem.sintering.neck_law`, capped as the explicit kernel
does). It is taken at the end of the step (backward Euler in the neck), found by a fixed-point
iteration of the linear solve (``max_iter``, stopping when the neck the solution gives differs from
the one it was solved with, and the solution from the velocities the walls were linearised at, by
less than ``iter_tol``: one solve per step when both hold): stable for a young contact with a tiny
neck, whose explicit-in-``eta`` step would overshoot without bound. With ``newton`` (default) each
iteration's matrix carries every Maxwell contact's tangent ``dN/d delta_dot`` with the neck
following the approach (:func:`maxwell_terms` at the iterate and at a one-sided difference of
``1e-6`` of the rate; floored at ``B/10`` so that the system stays positive definite) instead of
``B`` at the frozen neck: the same converged step in fewer solves (measured 2.5 against 2.8 per
step on a 300-particle die, 3.8 against 5.1 at 1751 particles). The wall contacts are
Newton-linearised in the same loop.

**Regularisation.** Tangential (sliding) relative motion has no stiffness while sintering and a
particle without contacts none at all, so the matrix is singular. Two drags make it definite
(stated; their effect on the density curve is measured in ``benchmarks/implicit_vs_explicit.py``):
a tangential drag ``eps_t B_c (I - n n^T)`` on the relative velocity of every Maxwell contact, and
an absolute drag ``eps_a B_med`` on every particle velocity and on the punch (``B_med`` the median
``B_c`` of the step).

**Neck of the step.** ``theta = 1/2`` (default) takes ``eta`` and ``F_s`` at the neck midway through
the step, ``a^2 + theta (a^2_end - a^2)`` (second order; ``theta = 1`` the end, first order); the
stored neck is the end one. With ``cap = "stop"`` a step in which a neck reaches its cap is redone
to
end there (the approach stops at the cap).

**Step size (the rule).** After a step of ``dt`` the next is ``dt * clip(0.9 min_k tol_k / e_k,
0.5, 2)`` over the measured changes ``e_k`` of that step: the largest relative change of the neck
area ``a^2`` of a contact whose neck is past its youth (``a^2 > young_neck * r_eff^2``; younger
necks are stable by the backward-Euler neck and would otherwise hold the step at the scale of
their first seconds), tolerance ``tol_neck``; the change of ``ln D_eff(T)`` over the step
(the temperature ramp), ``tol_diffusivity``; the largest particle displacement over the Verlet
skin, ``tol_displacement`` (contacts that close within a step start at the next one, as in the
explicit scheme; this bounds their initial overlap and keeps the neighbour list valid). A step
whose neck change exceeded ``3 tol_neck`` (or displacement ``3 tol_displacement``) is redone at the
smaller step, unless the redone step, at most half as long, changed by more than half as much: a
change that does not shrink with the step is an instantaneous (elastic) response to the state the
step starts from, not a rate (the hand-over from the explicit scheme, whose state is balanced only
to its inertia and servo band; the jump of young necks of a few nanometres); it is taken at that
step (counted in ``jumps``) and the next step starts at the first try's length. Steps land exactly
on the requested end time; a landing step shorter than the step in force keeps that step for the
next advance unless its own proposal without the growth limit, ``0.9 dt min_k tol_k / e_k``, is
smaller (records do not restart the step from a sliver).

Contact states: a Kelvin-Voigt pair that comes into overlap while sintering becomes a Maxwell
contact at the start of the next step with ``N_M = 0`` and its neck from its overlap, exactly as in
:func:`dem.kernels.sinter_pairs` (so no Kelvin-Voigt pair contact exists in these stages); with
``cap = "stop"`` a contact at the neck cap becomes the elastic bond of :mod:`dem.sintering` (state
3), taken like a wall contact (Newton-linearised elastic force).
"""

from __future__ import annotations

import math
import time as _time
from collections import namedtuple

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit

try:  # LDL^T with a reusable symbolic analysis; SuperLU in symmetric mode without it
    import qdldl
except (
    ImportError
):  # pragma: no cover - qdldl is a dependency; kept optional for platforms without its wheel
    qdldl = None

from . import sintering as SN
from .contact_laws import normal_elastic
from .kernels import wall_gap
from .layout import (
    D_NC,
    D_NW,
    P_BETA,
    P_E,
    P_E_STAR_WALL,
    TH_ALPHA,
    TH_RATE,
    TH_T0,
    WF_NORMAL,
)
from .pair_geometry import pair_geometry, quotient_normal
from .sintering import (
    EQUILIBRIUM,
    H_A2,
    H_D0,
    H_DV,
    H_NM,
    H_STATE,
    KV,
    SINTERING,
    begin_sintering,
    bonded_elastic,
    capped_neck,
    effective_diffusivity,
    maxwell_coefficients,
    maxwell_params,
    maxwell_step,
    maxwell_update,
    neck_law,
    neck_limits,
    store_maxwell,
    store_sintering_start,
)

__all__ = ["QuasiStatic", "QuasiStaticError", "INTEGRATORS", "TOL_NECK", "EPS_TANGENTIAL"]

#: the schemes of the sintering stages (the die scene's ``numerics.integrator``, the RVE's
#: ``integrator``)
INTEGRATORS = ("explicit", "implicit")
#: the defaults of the step rule (``tol_neck``) and the tangential drag (``eps_tangential``), in one
#: place for
#: :class:`QuasiStatic`, the die scene (``numerics.implicit_tol``, ``implicit_drag``), the RVE and
#: FE²
TOL_NECK = 0.05
EPS_TANGENTIAL = 1e-2


class SPDFactor:
    """The sparse symmetric positive definite solve of every step (the linear algebra was two thirds
    of an implicit run with SuperLU's general LU: ``gstrf``, 4.5 ms per 900-unknown system of a
    300-particle die).

    **Factorisation.** With ``qdldl`` (LDL^T, no pivoting: the matrix is symmetric positive definite
    by the regularisation): the AMD ordering and the symbolic factorisation are made once per
    sparsity pattern, and a matrix with the pattern of the factorised one only refactorises its
    values (``update``): 2.3 ms new, 1.3 ms refactorised, against SuperLU's 4.5 ms
    (``benchmarks/results/implicit_vs_explicit.md``). Without ``qdldl``: SuperLU in symmetric mode
    without pivoting (2.9 ms). ``patterns``/``refactorisations`` count the two kinds.

    **Reuse (:meth:`solve_coo`, the integrator's path).** The matrix of one step differs little from
    the last factorised one (the necks grow by a few per cent per step; a new contact adds one
    block). Its solve is conjugate gradients preconditioned by that factor, started from the last
    solution: converged when the preconditioned residual, ``r^T M^-1 r``, is below ``pcg_tol^2
    |x^T b|`` (an energy-norm relative error of ``pcg_tol``; ``x^T b`` estimates ``b^T A^-1 b``).
    When it has not converged in ``pcg_max`` iterations the matrix is refactorised and solved
    directly; a solve that took more than half of ``pcg_max`` has the next one refactorise first.
    ``pcg_max = "auto"`` (default) sets it per factorisation to the number of iterations that cost
    one factorisation, from the factor's column counts ``c_j``: ``sum c_j^2`` against ``4 nnz(L) +
    4 nnz(A)`` floating-point operations per iteration (two triangular solves and the product), at
    least 8 and at most 200 (measured: ~14 for a 300-particle die, ~70 for 1751 particles, where a
    factorisation takes 70 ms and an iteration 1.6 ms). The count is a property of the pattern, so
    the result does not depend on timings. The upper-triangle CSC structure of the step's COO
    entries (the order :func:`assemble` writes them in) is built once per entry pattern and its
    values summed with ``numpy.bincount`` (scipy's COO to CSC conversion, duplicate summation and
    ``triu`` were a third of the step). ``pcg_solves``/``pcg_iterations`` count the iterative solves
    and their iterations."""

    def __init__(self, pcg_tol=1e-6, pcg_max="auto"):
        if not (np.isfinite(pcg_tol) and 0 < pcg_tol < 1):
            raise ValueError(f"pcg_tol must lie in (0, 1), got {pcg_tol!r}")
        if pcg_max != "auto" and not (isinstance(pcg_max, (int, np.integer)) and pcg_max >= 0):
            raise ValueError(f"pcg_max must be 'auto' or an integer >= 0, got {pcg_max!r}")
        self.pcg_tol, self.pcg_max = float(pcg_tol), pcg_max
        self._cap = 8 if pcg_max == "auto" else int(pcg_max)  # the iteration limit in force
        self._stale = False  # the last iterative solve took more than half the limit
        self._solver = None
        self._solver_n = -1  # the size of the factorised matrix
        self._indptr = None
        self._indices = None
        self._coo = None  # (rows, cols) of the last COO pattern, and its CSC structure:
        self._upper = None  # the entries in the upper triangle,
        self._map = None  # their CSC slot,
        self._csc = None  # (indptr, indices) of the upper triangle
        self.patterns = 0
        self.refactorisations = 0
        self.pcg_solves = 0
        self.pcg_iterations = 0

    def _factor(self, A):
        """Factorise the upper-triangle CSC matrix ``A`` (sorted indices)."""
        self._solver_n = A.shape[0]
        if qdldl is None:
            full = (A + sp.triu(A, 1).T).tocsc()
            self._solver = spla.splu(
                full,
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options=dict(SymmetricMode=True),
            )
            self._indptr = None
            self.patterns += 1
            return
        same = (
            self._solver is not None
            and self._indptr is not None
            and np.array_equal(A.indptr, self._indptr)
            and np.array_equal(A.indices, self._indices)
        )
        if same:
            self._solver.update(A, upper=True)
            self.refactorisations += 1
        else:
            self._solver = qdldl.Solver(A, upper=True)
            self._indptr, self._indices = A.indptr.copy(), A.indices.copy()
            self.patterns += 1
            if self.pcg_max == "auto":
                L = self._solver.factors()[0]
                c = np.diff(L.indptr).astype(float)
                per_iteration = 4.0 * (L.nnz + A.nnz)
                self._cap = int(np.clip(float(c @ c) / per_iteration, 8, 200))

    def solve(self, A, rhs):
        """``A^-1 rhs`` by a fresh factorisation of the CSC matrix ``A`` (sorted indices, both
        triangles); raises ``ValueError``/``RuntimeError`` on a singular matrix."""
        self._factor(sp.triu(A, format="csc"))
        return self._solver.solve(rhs)

    def _structure(self, rows, cols, nu):
        """The upper-triangle CSC structure of the COO entries ``(rows, cols)``
        (:func:`upper_csc_structure`)."""
        upper, slot, indptr, indices = upper_csc_structure(rows, cols, nu)
        self._coo = (rows.copy(), cols.copy())
        self._upper, self._map = upper, slot
        self._csc = (indptr, indices)

    def solve_coo(self, rows, cols, vals, rhs, x0=None):
        """``A^-1 rhs`` for the symmetric matrix of the COO entries ``(rows, cols, vals)``
        (duplicates summed), iteratively from ``x0`` with the last factor where it serves (class
        docstring); raises ``ValueError``/``RuntimeError`` on a singular matrix."""
        nu = len(rhs)
        if self._coo is None or not (
            np.array_equal(rows, self._coo[0]) and np.array_equal(cols, self._coo[1])
        ):
            self._structure(rows, cols, nu)
        indptr, indices = self._csc
        data = np.bincount(self._map, weights=vals[self._upper], minlength=len(indices))
        if self._solver is not None and self._solver_n == nu and self._cap > 0 and not self._stale:
            x = np.zeros(nu) if x0 is None else np.array(x0, dtype=float)
            it, ok = _pcg(
                indptr, indices, data, rhs, x, self._solver.solve, self.pcg_tol, self._cap
            )
            self.pcg_iterations += it
            if ok:
                self.pcg_solves += 1
                self._stale = 2 * it > self._cap
                return x
        self._stale = False
        self._factor(sp.csc_matrix((data, indices, indptr), shape=(nu, nu)))
        return self._solver.solve(rhs)


@njit(cache=True)
def upper_csc_structure(rows, cols, nu):
    """The upper-triangle CSC structure of the COO entries ``(rows, cols)`` of an ``nu x nu``
    symmetric matrix: the entries with ``row <= col`` (``upper``, in entry order), the CSC slot of
    each (``slot``; duplicates share one), and the CSC ``indptr``, ``indices`` (rows sorted within
    each column). The slots are those of the sorted unique keys ``col nu + row``, as
    ``numpy.unique`` gives them, by buckets per column (``numpy.unique`` sorted every key: 1.0 ms
    against 0.44 ms for a 250-particle RVE's 33 000 entries; a new pattern comes every other
    step)."""
    m = rows.shape[0]
    n_up = 0
    count = np.zeros(nu + 1, dtype=np.int64)
    for e in range(m):
        if rows[e] <= cols[e]:
            n_up += 1
            count[cols[e] + 1] += 1
    upper = np.empty(n_up, dtype=np.int64)
    k = 0
    for e in range(m):
        if rows[e] <= cols[e]:
            upper[k] = e
            k += 1
    start = np.cumsum(count)  # the entries of column c at start[c] .. start[c + 1] - 1
    fill = start[:nu].copy()
    by_col = np.empty(n_up, dtype=np.int64)  # positions in upper, bucketed by column
    for q in range(n_up):
        c = cols[upper[q]]
        by_col[fill[c]] = q
        fill[c] += 1
    slot = np.empty(n_up, dtype=np.int64)
    indptr = np.zeros(nu + 1, dtype=np.int64)
    indices = np.empty(n_up, dtype=np.int64)
    mark = np.full(nu, -1, dtype=np.int64)  # the column that last saw a row
    rank = np.empty(nu, dtype=np.int64)  # a row's slot in the present column
    n_slot = 0
    for c in range(nu):
        a, b = start[c], start[c + 1]
        k0 = n_slot
        for x in range(a, b):  # the column's distinct rows, then sorted (insertion: about a dozen)
            r = rows[upper[by_col[x]]]
            if mark[r] != c:
                mark[r] = c
                y = n_slot - 1
                while y >= k0 and indices[y] > r:
                    indices[y + 1] = indices[y]
                    y -= 1
                indices[y + 1] = r
                n_slot += 1
        for y in range(k0, n_slot):
            rank[indices[y]] = y
        for x in range(a, b):
            q = by_col[x]
            slot[q] = rank[rows[upper[q]]]
        indptr[c + 1] = n_slot
    return upper, slot, indptr, indices[:n_slot].copy()


@njit(cache=True)
def sym_matvec(indptr, indices, data, x, y):
    """``y = A x`` for the symmetric matrix whose upper triangle is the CSC ``(indptr, indices,
    data)``."""
    for k in range(y.shape[0]):
        y[k] = 0.0
    for j in range(indptr.shape[0] - 1):
        xj = x[j]
        s = 0.0
        for q in range(indptr[j], indptr[j + 1]):
            i = indices[q]
            a = data[q]
            y[i] += a * xj
            if i != j:
                s += a * x[i]
        y[j] += s


def _pcg(indptr, indices, data, b, x, precond, tol, max_iter):
    """Conjugate gradients on the upper-CSC symmetric matrix from ``x`` (updated in place),
    preconditioned by ``precond``; returns (iterations, converged) with convergence at
    ``r^T M^-1 r <= tol^2 |x^T b|`` (:class:`SPDFactor`)."""
    Ax = np.empty_like(b)
    sym_matvec(indptr, indices, data, x, Ax)
    r = b - Ax
    z = precond(r)
    rz = float(r @ z)
    tol2 = tol * tol
    if rz <= tol2 * abs(float(x @ b)):
        return 0, True
    p = z.copy()
    for it in range(1, max_iter + 1):
        sym_matvec(indptr, indices, data, p, Ax)
        pAp = float(p @ Ax)
        if not pAp > 0.0:
            return it, False
        alpha = rz / pAp
        x += alpha * p
        r -= alpha * Ax
        z = precond(r)
        rz_new = float(r @ z)
        if rz_new <= tol2 * abs(float(x @ b)):
            return it, True
        p *= rz_new / rz
        p += z
        rz = rz_new
    return max_iter, False


class QuasiStaticError(RuntimeError):
    """The implicit step failed (singular system, non-finite solution, step collapse)."""


#: the per-pair terms of an iterate (:func:`contact_terms`), arrays over the listed pairs: normal
#: ``nrm`` (M, 3) (j from i), ``Bc`` the Maxwell update's ``B`` at the iterate's neck, ``Tc`` the
#: tangent the matrix carries, ``N0c`` the rest of the force, ``a2e`` the end-of-step neck, ``kind``
#: (0 none, 1 Maxwell, 2 elastic bond of cap "stop"), ``cross`` the fraction of the step at which a
#: neck reaches its cap (2: it does not)
PairTerms = namedtuple("PairTerms", ["nrm", "Bc", "Tc", "N0c", "a2e", "kind", "cross"])
#: the Newton-linearised wall contacts of an iterate (:func:`wall_terms`), arrays over the entries:
#: particle ``wp``, wall ``ww``, normal ``wn`` (from the centre to the wall), ``wB``, ``wN0``
WallTerms = namedtuple("WallTerms", ["wp", "ww", "wn", "wB", "wN0"])
#: the affine terms of a periodic cell (:func:`cell_terms`): ``va`` the affine normal relative
#: velocity at the iterate, ``vf`` its prescribed part, ``cD`` its gradient in the cell's rate
#: unknowns, ``lv`` the branch vectors, ``loadD`` the loads of the rate unknowns
CellTerms = namedtuple("CellTerms", ["va", "vf", "cD", "lv", "loadD"])
#: the COO entries of the system matrix (``rows``, ``cols``, ``vals``) and its right-hand side
System = namedtuple("System", ["rows", "cols", "vals", "rhs"])


@njit(cache=True)
def normal_velocity(u, i, j, n0, n1, n2):
    """``n . (v_j - v_i)`` of the velocities ``v`` in the unknowns ``u`` (``3 p .. 3 p + 2``)
    [m/s]."""
    return (
        n0 * (u[3 * j] - u[3 * i])
        + n1 * (u[3 * j + 1] - u[3 * i + 1])
        + n2 * (u[3 * j + 2] - u[3 * i + 2])
    )


@njit(cache=True)
def maxwell_or_bond(state):
    """Whether a contact in ``state`` is one of the implicit integrator's: a Maxwell contact
    (``SINTERING``) or the elastic bond at the neck cap (``EQUILIBRIUM``, cap "stop")."""
    return state == SINTERING or state == EQUILIBRIUM


@njit(cache=True)
def implicit_pair(particles, cell, pairs, u, c):
    """The geometry of pair ``c`` (:func:`dem.pair_geometry.pair_geometry`), its normal ``l / d``
    and the normal relative velocity ``n . (v_j - v_i)`` of the unknowns ``u`` [m/s]."""
    i = pairs.pi[c]
    j = pairs.pj[c]
    g = pair_geometry(particles.pos, particles.radius, cell.H, pairs.shift, c, i, j)
    n0, n1, n2 = quotient_normal(g)
    return g, n0, n1, n2, normal_velocity(u, i, j, n0, n1, n2)


@njit(cache=True)
def start_contacts(particles, cell, pairs, sprm):
    """The state transitions of :func:`dem.kernels.sinter_pairs` at the start of a step while
    sintering is on: a Kelvin-Voigt pair in overlap becomes a Maxwell contact with ``N_M = 0``
    (:func:`dem.sintering.begin_sintering`). Returns the number of new contacts."""
    pi = pairs.pi
    pj = pairs.pj
    hist = pairs.hist
    law = int(sprm[SN.S_LAW])
    cap = int(sprm[SN.S_CAP])
    sin_h = sprm[SN.S_SIN_HALF]
    new = 0
    for c in range(pi.shape[0]):
        if int(hist[c, H_STATE]) != KV:
            continue
        g = pair_geometry(particles.pos, particles.radius, cell.H, pairs.shift, c, pi[c], pj[c])
        if g.delta <= 0.0:
            continue
        _, a_max2 = neck_limits(law, g.r_min, g.r_eff, sin_h)
        NM, dv, d0, a2 = begin_sintering(g.delta, 0.0, law, cap, g.r_min, g.r_eff, a_max2)
        store_sintering_start(hist, c, NM, dv, d0, a2)
        new += 1
    return new


@njit(cache=True)
def maxwell_terms(mp, a2_old, delta, delta_end, delta0, N_M, delta_v, r_min, r_eff, dt, theta):
    """The end-of-step force of a Maxwell contact whose overlap goes from ``delta`` to
    ``delta_end``, ``N = A + B rate - F_s`` (module docstring; ``mp`` the
    :class:`dem.sintering.MaxwellParams`): returns the end neck ``a^2`` (capped), the fraction of
    the step at which it reaches its cap (2: it does not), ``A``, ``B`` and ``F_s``, at the neck of
    the step ``a^2_old + theta (a^2_end - a^2_old)``."""
    r_star, a_max2 = neck_limits(mp.law, r_min, r_eff, mp.sin_h)
    a2_law = neck_law(mp.law, a2_old, delta_end, delta0, r_min, r_eff)
    a2 = capped_neck(mp.cap, a2_law, a_max2)
    cross = 2.0
    if mp.cap != SN.CAP_NONE and a2_law > a_max2 and a2_old < a_max2:
        cross = (a_max2 - a2_old) / (a2_law - a2_old)  # fraction of the step at which it is reached
    a2t = a2_old + theta * (a2 - a2_old)  # the neck of the step: theta = 1 its end, 1/2 its middle
    a, kn, eta, Fs = maxwell_coefficients(mp, a2t, delta, delta_v, r_eff, r_star, a_max2)
    A = maxwell_update(N_M, 0.0, kn, eta, dt)
    B = maxwell_update(0.0, 1.0, kn, eta, dt)
    return a2, cross, A, B, Fs


@njit(cache=True)
def median_active(Bc, kind):
    """The median of ``Bc`` over the contacts with ``kind > 0`` (``numpy.median``'s value), -1
    without any (the step's ``B_med``; in numba: numpy's wrappers were 4 % of a 250-particle RVE's
    step)."""
    m = 0
    for c in range(kind.shape[0]):
        if kind[c] > 0:
            m += 1
    if m == 0:
        return -1.0
    act = np.empty(m)
    m = 0
    for c in range(kind.shape[0]):
        if kind[c] > 0:
            act[m] = Bc[c]
            m += 1
    return np.median(act)


@njit(cache=True)
def contact_terms(particles, cell, pairs, laws, sprm, u, dt, rdot, theta, newton, ct, pt):
    """Per listed pair, the affine end-of-step force ``N = N0 + T g.u`` about ``u`` (the
    unknowns of the current iterate), into the :data:`PairTerms` ``pt``: normal ``nrm`` (j from
    i), ``Bc`` (the Maxwell update's ``B`` at the iterate's neck), ``Tc`` (the tangent the matrix
    carries: ``dN/d delta_dot`` with the neck following the approach with ``newton``, else ``B``),
    ``N0c`` (everything but the mechanical approach: ``A - F_s + B (r_i + r_j) r'/r`` for a Maxwell
    contact without ``newton``), the end-of-step neck ``a2e`` (Maxwell), ``kind`` (0 none, 1
    Maxwell, 2 elastic bond of cap "stop") and ``cross``, the fraction of the step at which a neck
    reaches its cap (2: it does not).

    The neck, ``k_n`` and ``eta`` are those of the overlap at the end of the step predicted by
    ``u`` (backward Euler in the neck, module docstring); ``D_eff`` is ``sprm[S_DEFF]``, ``rdot``
    the thermal growth rate ``r'/r`` of the radii [1/s]. Periodic cell (the :data:`CellTerms`
    ``ct``): ``ct.va[c] = n . L l`` is the affine part of the pair's normal relative velocity at
    the iterate (``L`` the prescribed part plus the stress-controlled unknowns), ``ct.vf[c]`` its
    prescribed part (:func:`cell_terms`); both 0 without a cell."""
    pi = pairs.pi
    hist = pairs.hist
    va = ct.va
    vf = ct.vf
    nrm = pt.nrm
    Bc = pt.Bc
    Tc = pt.Tc
    N0c = pt.N0c
    a2e = pt.a2e
    kind = pt.kind
    cross = pt.cross
    mp = maxwell_params(laws.model, laws.prm, sprm)
    for c in range(pi.shape[0]):
        state = int(hist[c, H_STATE])
        kind[c] = 0
        Bc[c] = 0.0
        Tc[c] = 0.0
        N0c[c] = 0.0
        if not maxwell_or_bond(state):
            continue
        g, n0, n1, n2, vn = implicit_pair(particles, cell, pairs, u, c)
        nrm[c, 0] = n0
        nrm[c, 1] = n1
        nrm[c, 2] = n2
        dd0 = g.rs * rdot  # thermal part of the approach rate
        rate = dd0 - vn - va[c]  # approach rate of the iterate
        delta_end = g.delta + rate * dt
        a2_old = hist[c, H_A2]
        if state == EQUILIBRIUM:
            a = math.sqrt(a2_old)
            de_end = delta_end - hist[c, H_DV]
            Ne, kn = bonded_elastic(mp.model, de_end, g.r_eff, a, mp.E_star, mp.E, mp.beta)
            # N = Ne(de*) + kn (de(u) - de*), de(u) = delta - dv + (dd0 - vf + g.u) dt (g.u = -vn(u)
            # - the unknowns' affine part): N = N0 + B g.u
            Bc[c] = kn * dt
            Tc[c] = kn * dt
            N0c[c] = Ne + kn * (vn + va[c] - vf[c]) * dt
            kind[c] = 2
            a2e[c] = a2_old
            continue
        delta0, N_M, delta_v = hist[c, H_D0], hist[c, H_NM], hist[c, H_DV]
        a2, cr, A, B, Fs = maxwell_terms(
            mp, a2_old, g.delta, delta_end, delta0, N_M, delta_v, g.r_min, g.r_eff, dt, theta
        )
        cross[c] = cr
        a2e[c] = a2
        N = A + B * rate - Fs
        T = B
        if newton:
            # the tangent dN/d(rate) with the neck following the approach (one-sided difference);
            # floored at B / 10 so that the system stays positive definite
            h = 1e-6 * max(abs(rate), 1e-9 * g.r_eff / dt)
            _, _, A2, B2, Fs2 = maxwell_terms(
                mp,
                a2_old,
                g.delta,
                delta_end + h * dt,
                delta0,
                N_M,
                delta_v,
                g.r_min,
                g.r_eff,
                dt,
                theta,
            )
            T = max((A2 + B2 * (rate + h) - Fs2 - N) / h, 0.1 * B)
        Bc[c] = B
        Tc[c] = T
        N0c[c] = N - T * rate + T * (dd0 - vf[c])  # N = N0 + T g.u about the iterate
        kind[c] = 1


@njit(cache=True)
def wall_terms(particles, walls, laws, servo_wall, u, dt, reach, wt):
    """Particle-wall contacts at the end of the step, Newton-linearised about the overlap the
    iterate ``u`` predicts: ``N = N0 + B g.u`` with ``g.u = n . v_p - n . v_wall`` (the servo
    wall's speed ``w = u[3N]`` along its normal). ``particles.radius`` are the end-of-step radii,
    ``walls.radius`` the die radii at the end-of-step temperature. Candidates: particles within
    ``reach`` of a wall. Returns the number of entries written to the :data:`WallTerms` ``wt``
    (-1: more than it holds)."""
    pos = particles.pos
    radius_end = particles.radius
    wkind = walls.kind
    wpt = walls.point
    wnrm = walls.normal
    wrad = walls.radius
    wvel = walls.velocity
    wp, ww, wn, wB, wN0 = wt
    model = laws.model
    prm = laws.prm
    E = prm[P_E]
    beta = prm[P_BETA]
    E_star_w = prm[P_E_STAR_WALL]
    n = pos.shape[0]
    q = 0
    for p in range(n):
        r = radius_end[p]
        for w in range(wkind.shape[0]):
            delta0, n0, n1, n2 = wall_gap(
                pos[p, 0], pos[p, 1], pos[p, 2], r, wkind[w], wpt, wnrm, wrad, w
            )
            if delta0 < -reach:
                continue
            # prescribed wall velocity (not the servo's), then the iterate
            vw = wvel[w, 0] * n0 + wvel[w, 1] * n1 + wvel[w, 2] * n2
            gu = n0 * u[3 * p] + n1 * u[3 * p + 1] + n2 * u[3 * p + 2]
            cw = 0.0
            if w == servo_wall:
                vw = 0.0
                cw = wnrm[w, 0] * n0 + wnrm[w, 1] * n1 + wnrm[w, 2] * n2
                gu -= cw * u[3 * n]
            base = delta0 - vw * dt  # overlap at the end of the step without the unknowns
            d_star = base + gu * dt
            if d_star <= 0.0:
                continue
            Ne, kn, Ue = normal_elastic(model, d_star, r, E_star_w, E, beta)
            if q >= wp.shape[0]:
                return -1
            wp[q] = p
            ww[q] = w
            wn[q, 0] = n0
            wn[q, 1] = n1
            wn[q, 2] = n2
            wB[q] = kn * dt
            # N(u) = Ne + kn (base + g.u dt - d_star) = [Ne + kn (base - d_star)] + kn dt g.u
            wN0[q] = Ne + kn * (base - d_star)
            q += 1
    return q


@njit(cache=True)
def assemble(particles, pairs, walls, pt, wt, nwc, ct, servo_wall, zeta, eps_t, load, system):
    """COO entries of the system matrix and its right-hand side (module docstring) into the
    :data:`System` ``system``. Pair ``c`` (the :data:`PairTerms` ``pt``): ``g = (+n on i, -n on j,
    -cD[c] on the cell's rate unknowns)``, the block ``T g g^T`` plus the tangential drag ``eps_t B
    (I - n n^T)`` on the (fluctuating) relative velocity; wall contact (the first ``nwc`` entries of
    the :data:`WallTerms` ``wt``): ``g = (n on p, -(n . normal) on the servo's w)``; the absolute
    drag ``zeta`` on every velocity and the punch, the load ``load`` on the punch and
    ``particles.ext_force`` on the particles. The ``nD = cD.shape[1]`` unknowns of a periodic
    cell's stress-controlled components come last, with the loads ``ct.loadD`` (``V sigma* :
    E_k``, :func:`cell_terms`). Returns the number of entries."""
    n = particles.pos.shape[0]
    ext_force = particles.ext_force
    rows, cols, vals, rhs = system  # (not a parallel kernel: the unpack compiles correctly)
    nu = rhs.shape[0]
    nD = ct.cD.shape[1]
    base = nu - nD
    for k in range(nu):
        rhs[k] = 0.0
    for p in range(n):
        for a in range(3):
            rhs[3 * p + a] = ext_force[p, a]
    if servo_wall >= 0:
        rhs[3 * n] = load
    for k in range(nD):
        rhs[base + k] = ct.loadD[k]
    q = 0
    for k in range(base):
        rows[q] = k
        cols[q] = k
        vals[q] = zeta
        q += 1
    q = _assemble_pairs(pairs, pt, ct.cD, eps_t, base, q, system)
    return _assemble_walls(n, walls.normal, wt, nwc, servo_wall, q, system)


@njit(cache=True)
def _assemble_pairs(pairs, pt, cD, eps_t, base, q, system):
    """The pair contacts' entries of :func:`assemble` from entry ``q`` on; returns the next
    entry."""
    pi = pairs.pi
    pj = pairs.pj
    nrm, Bc, Tc, N0c, _, kind, _ = pt
    rows, cols, vals, rhs = system
    nD = cD.shape[1]
    for c in range(pi.shape[0]):
        if kind[c] == 0:
            continue
        i = pi[c]
        j = pj[c]
        B = Tc[c]
        Bt = eps_t * Bc[c] if kind[c] == 1 else 0.0
        for k in range(nD):
            # g_k = -cD[c, k]: -g_k N0 on the right; T g g^T with the particles and the other rates
            ck = cD[c, k]
            rhs[base + k] += ck * N0c[c]
            for a in range(3):
                m = B * nrm[c, a] * ck
                rows[q] = 3 * i + a
                cols[q] = base + k
                vals[q] = -m
                rows[q + 1] = base + k
                cols[q + 1] = 3 * i + a
                vals[q + 1] = -m
                rows[q + 2] = 3 * j + a
                cols[q + 2] = base + k
                vals[q + 2] = m
                rows[q + 3] = base + k
                cols[q + 3] = 3 * j + a
                vals[q + 3] = m
                q += 4
            for l in range(nD):
                rows[q] = base + k
                cols[q] = base + l
                vals[q] = B * ck * cD[c, l]
                q += 1
        for a in range(3):
            # -g N0: on i -n N0, on j +n N0
            rhs[3 * i + a] -= nrm[c, a] * N0c[c]
            rhs[3 * j + a] += nrm[c, a] * N0c[c]
            for b in range(3):
                m = B * nrm[c, a] * nrm[c, b] + Bt * (
                    (1.0 if a == b else 0.0) - nrm[c, a] * nrm[c, b]
                )
                rows[q] = 3 * i + a
                cols[q] = 3 * i + b
                vals[q] = m
                rows[q + 1] = 3 * j + a
                cols[q + 1] = 3 * j + b
                vals[q + 1] = m
                rows[q + 2] = 3 * i + a
                cols[q + 2] = 3 * j + b
                vals[q + 2] = -m
                rows[q + 3] = 3 * j + a
                cols[q + 3] = 3 * i + b
                vals[q + 3] = -m
                q += 4
    return q


@njit(cache=True)
def _assemble_walls(n, wnrm, wt, nwc, servo_wall, q, system):
    """The wall contacts' entries of :func:`assemble` from entry ``q`` on; returns the number of
    entries."""
    wp, ww, wn, wB, wN0 = wt
    rows, cols, vals, rhs = system
    for e in range(nwc):
        p = wp[e]
        w = ww[e]
        B = wB[e]
        g0 = wn[e, 0]
        g1 = wn[e, 1]
        g2 = wn[e, 2]
        gw = 0.0
        if w == servo_wall:
            gw = -(wnrm[w, 0] * g0 + wnrm[w, 1] * g1 + wnrm[w, 2] * g2)
        g = (g0, g1, g2)
        for a in range(3):
            rhs[3 * p + a] -= g[a] * wN0[e]
            for b in range(3):
                rows[q] = 3 * p + a
                cols[q] = 3 * p + b
                vals[q] = B * g[a] * g[b]
                q += 1
        if gw != 0.0:
            rhs[3 * n] -= gw * wN0[e]
            for a in range(3):
                rows[q] = 3 * p + a
                cols[q] = 3 * n
                vals[q] = B * g[a] * gw
                rows[q + 1] = 3 * n
                cols[q + 1] = 3 * p + a
                vals[q + 1] = B * g[a] * gw
                q += 2
            rows[q] = 3 * n
            cols[q] = 3 * n
            vals[q] = B * gw * gw
            q += 1
    return q


@njit(cache=True)
def cell_terms(particles, cell, pairs, Lfix, comps, ct):
    """Per listed pair of a periodic cell, at the start of the step, into the :data:`CellTerms`
    ``ct``: the branch vector ``lv[c] = l``, the prescribed affine part ``vf[c] = n . Lfix l`` of
    the normal relative velocity, and its gradient in the rates of the stress-controlled components
    ``comps[k] = (a, b)`` (``L_ab = L_ba = D_k``): ``cD[c, k] = n_a l_a`` (a = b),
    ``n_a l_b + n_b l_a`` (a != b)."""
    pi = pairs.pi
    pj = pairs.pj
    vf = ct.vf
    cD = ct.cD
    lv = ct.lv
    for c in range(pi.shape[0]):
        g = pair_geometry(particles.pos, particles.radius, cell.H, pairs.shift, c, pi[c], pj[c])
        n = quotient_normal(g)
        l = (g.l0, g.l1, g.l2)
        s = 0.0
        for a in range(3):
            lv[c, a] = l[a]
            for b in range(3):
                s += n[a] * Lfix[a, b] * l[b]
        vf[c] = s
        for k in range(comps.shape[0]):
            a = comps[k, 0]
            b = comps[k, 1]
            cD[c, k] = n[a] * l[a] if a == b else n[a] * l[b] + n[b] * l[a]


@njit(cache=True)
def update_contacts(particles, cell, pairs, laws, sprm, u, dt, rdot, theta, va):
    """The state update of the step with the solved velocities ``u``: the Maxwell step of every
    Maxwell contact (:func:`dem.sintering.maxwell_step`, the explicit kernel's: the neck at the
    end-of-step overlap, capped, taken at ``theta`` through the step; the exact Maxwell update of
    ``N_M``, the viscous overlap; ``cap = "stop"``: the transition to the elastic bond at the cap),
    the elastic force of a bond. ``va``: the affine part of the normal relative velocities
    (:func:`contact_terms`). ``pairs.Fc`` gets the force on ``j``. Returns the number of contacts
    carrying a force."""
    pi = pairs.pi
    hist = pairs.hist
    Fc = pairs.Fc
    mp = maxwell_params(laws.model, laws.prm, sprm)
    ncon = 0
    for c in range(pi.shape[0]):
        state = int(hist[c, H_STATE])
        Fc[c, 0] = 0.0
        Fc[c, 1] = 0.0
        Fc[c, 2] = 0.0
        if not maxwell_or_bond(state):
            continue
        g, n0, n1, n2, vn = implicit_pair(particles, cell, pairs, u, c)
        delta_dot = -vn - va[c] + g.rs * rdot
        delta_end = g.delta + delta_dot * dt
        if state == EQUILIBRIUM:
            a = math.sqrt(hist[c, H_A2])
            Ne, kn = bonded_elastic(
                mp.model, delta_end - hist[c, H_DV], g.r_eff, a, mp.E_star, mp.E, mp.beta
            )
            N = Ne
        else:
            a2, NM, dv, equilibrium, kn, Fs = maxwell_step(
                hist[c, H_A2],
                hist[c, H_D0],
                hist[c, H_DV],
                hist[c, H_NM],
                g.delta,
                delta_end,
                delta_dot,
                dt,
                theta,
                g.r_min,
                g.r_eff,
                mp,
            )
            store_maxwell(hist, c, a2, NM, dv, equilibrium)
            N = NM - Fs
        Fc[c, 0] = N * n0
        Fc[c, 1] = N * n1
        Fc[c, 2] = N * n2
        if N != 0.0:
            ncon += 1
    return ncon


@njit(cache=True)
def neck_change(particles, pairs, a2e, young):
    """Largest relative change ``|a2e / a^2 - 1|`` over Maxwell contacts past their youth
    (``a^2 > young r_eff^2``)."""
    pi = pairs.pi
    pj = pairs.pj
    radius = particles.radius
    hist = pairs.hist
    e = 0.0
    for c in range(pi.shape[0]):
        if int(hist[c, H_STATE]) != SINTERING:
            continue
        ri = radius[pi[c]]
        rj = radius[pj[c]]
        r_eff = ri * rj / (ri + rj)
        a2 = hist[c, H_A2]
        if a2 <= young * r_eff * r_eff:
            continue
        x = abs(a2e[c] / a2 - 1.0)
        if x > e:
            e = x
    return e


class QuasiStatic:
    """The implicit quasi-static integrator of the sintering stages (module docstring).

    Parameters
    ----------
    eps_tangential : float
        Tangential drag ``eps_t`` relative to each contact's ``B`` (regularisation) [1].
    eps_absolute : float
        Absolute drag on every velocity relative to the median ``B`` [1].
    tol_neck, tol_diffusivity, tol_displacement : float
        Step-size tolerances (module docstring) [1].
    young_neck : float
        Necks with ``a^2 <= young_neck r_eff^2`` do not limit the step [1].
    max_iter, iter_tol : int, float
        Fixed-point iterations of the neck and wall linearisation per step and their tolerance.
    solve_tol : float, optional
        Tolerance of each linear solve (:class:`SPDFactor`'s ``pcg_tol``, an energy-norm relative
        error); default ``iter_tol / 10``, so that the solve's error stays below what the fixed
        point accepts. Measured on a 250-particle RVE in closed die
        (``benchmarks/rve_implicit.py``):
        the stresses within 0.1 % of those at 1e-6 (the step error of ``tol_neck = 0.2`` is 1 %),
        1.2x faster.
    newton : bool
        Each iteration with the contacts' tangents (module docstring); False: ``B`` at the
        iterate's neck (Picard).
    dt_first : float
        First step [s].
    """

    def __init__(
        self,
        *,
        eps_tangential=EPS_TANGENTIAL,
        eps_absolute=1e-6,
        tol_neck=TOL_NECK,
        tol_diffusivity=0.05,
        tol_displacement=0.5,
        young_neck=1e-2,
        max_iter=6,
        iter_tol=1e-3,
        dt_first=1e-2,
        theta=0.5,
        newton=True,
        solve_tol=None,
    ):
        for k, v in (
            ("eps_tangential", eps_tangential),
            ("eps_absolute", eps_absolute),
            ("tol_neck", tol_neck),
            ("tol_diffusivity", tol_diffusivity),
            ("tol_displacement", tol_displacement),
            ("dt_first", dt_first),
        ):
            if not np.isfinite(v) or v < 0 or (v == 0 and k not in ("eps_tangential",)):
                raise ValueError(f"numerics.implicit {k} must be > 0, got {v!r}")
        self.eps_t, self.eps_a = float(eps_tangential), float(eps_absolute)
        self.tol_neck, self.tol_D, self.tol_x = (
            float(tol_neck),
            float(tol_diffusivity),
            float(tol_displacement),
        )
        self.young = float(young_neck)
        if not 0.5 <= theta <= 1.0:
            raise ValueError(f"numerics.implicit theta must lie in [0.5, 1], got {theta!r}")
        self.theta = float(theta)
        self.newton = bool(newton)
        self.max_iter, self.iter_tol = int(max_iter), float(iter_tol)
        self.dt_first = float(dt_first)
        self.dt = self.dt_first
        self.u = None
        self.factor = SPDFactor(pcg_tol=0.1 * self.iter_tol if solve_tol is None else solve_tol)
        self.steps = 0
        self.solves = 0
        self.rejected = 0
        self.jumps = 0
        self.limits = [0, 0, 0]  # steps limited by the neck, the diffusivity, the displacement
        self.new_contacts = 0
        self.cpu = 0.0
        self._work_key = None
        self._work_arrays = None
        self._cell = None  # (comps, stress(t), rate(t)) of a periodic cell while advance() runs
        self.stress = None  # periodic cell: the Love-Weber stress of the last step [Pa]
        self.stress_integral = np.zeros(
            (3, 3)
        )  # its integral over the steps [Pa s] (callers reset it)

    def restart(self):
        """Forget the step size and the warm start (the next step is ``dt_first`` from rest), as
        for a new integrator; the linear algebra's factor is kept: on a run from the same state
        (the probes of :func:`workflows.fe2.probe_task`) it preconditions the first solves, which a
        new integrator factorises afresh."""
        self.dt = self.dt_first
        self.u = None

    # ------------------------------------------------------------------------------------------
    def advance(
        self,
        sim,
        t_end,
        temperature,
        pressure=None,
        servo_wall=-1,
        area=None,
        wall_radius=None,
        after_step=None,
        cell_mask=None,
        cell_stress=None,
        cell_rate=None,
        stop=None,
    ):
        """Implicit steps from ``sim.t`` to ``t_end`` (simulated = physical time: no time scaling).

        Parameters
        ----------
        sim : dem.simulation.Simulation
            With sintering enabled and the switch done (every contact a Maxwell contact).
        t_end : float
            End time [s] (landed on exactly).
        temperature : callable
            ``T(t)`` [K].
        pressure : callable, optional
            Target pressure ``p(t)`` [Pa] on the servo wall.
        servo_wall : int
            Index of the pressure-controlled plane wall (``< 0``: none).
        area : callable, optional
            Area ``A(T)`` [m^2] the pressure acts on.
        wall_radius : callable, optional
            ``(wall index, T) -> radius`` of the cylinders at ``T`` (thermal expansion of the die).
        after_step : callable, optional
            ``after_step(sim, dt)`` after every step (e.g. mass conservation).
        cell_mask : (3, 3) bool, optional
            A periodic cell under mixed control (the RVE, :class:`homogenization.rve.Control`): True
            where the stress is prescribed, ``cell_stress(t)`` (3x3) [Pa, tension positive]; the
            other components of the velocity gradient are ``cell_rate(t)`` (3x3) [1/s]. The rates
            ``L_ab = L_ba`` of the stress-controlled components are unknowns of the step, with the
            loads ``V sigma*_aa`` (``2 V sigma*_ab`` off the diagonal) against the Love-Weber sums
            ``-sum_c N_c (n_a l_b + n_b l_a) / 2``: the system stays symmetric (the virtual power of
            the contact forces in an affine rate), and the step ends in equilibrium at the
            prescribed stress. Positions ``x += (v + L x) dt``, cell ``H += dt L H`` (the explicit
            kernel's update; ``v`` are the fluctuating velocities, and the regularising drags act on
            them). :attr:`stress` is the step's Love-Weber stress, :attr:`stress_integral` its sum
            times the step.
        stop : callable, optional
            ``stop(sim)`` after every step; True ends the advance there (before ``t_end``).
        """
        t0 = _time.process_time()
        self._cell = None
        if cell_mask is not None:
            m = np.asarray(cell_mask, dtype=bool).reshape(3, 3)
            if not np.array_equal(m, m.T):
                raise ValueError("cell_mask must be symmetric")
            if not sim.periodic.all():
                raise ValueError("cell control needs a periodic cell in all three directions")
            if m.any() and cell_stress is None:
                raise ValueError(
                    "cell_mask has stress-controlled components: cell_stress is needed"
                )
            comps = np.array(
                [(a, b) for a in range(3) for b in range(a, 3) if m[a, b]], dtype=np.int64
            ).reshape(-1, 2)
            zero = np.zeros((3, 3))
            self._cell = (
                comps,
                cell_stress if cell_stress is not None else (lambda t: zero),
                cell_rate if cell_rate is not None else (lambda t: zero),
                m,
            )
        sim.time_scaling = 1.0
        while sim.t < t_end * (1 - 1e-14) - 1e-300:
            dt = min(self.dt, t_end - sim.t)
            if t_end - sim.t - dt < 1e-3 * dt:
                dt = t_end - sim.t
            full = dt >= self.dt * (1 - 1e-12)
            dt_used, dt_next, dt_free = self._step(
                sim, dt, temperature, pressure, servo_wall, area, wall_radius
            )
            if after_step is not None:
                after_step(sim, dt_used)
            if full or dt_used < dt:
                self.dt = dt_next
            else:
                # a shorter step that lands on t_end keeps the step in force, unless its own error
                # asks
                # for a smaller one: the proposal without the growth limit (the measures grow with
                # the
                # step), not twice the landing step (a sliver landing collapsed the step, and it
                # took
                # ~8 steps to regrow: a quarter of the steps of an FE^2 probe)
                self.dt = min(self.dt, dt_free)
            if stop is not None and stop(sim):
                break
        self._cell = None
        self.cpu += _time.process_time() - t0

    def _step(self, sim, dt, temperature, pressure, servo_wall, area, wall_radius):
        """One implicit step of (at most) ``dt`` from ``sim.t``, redone at a smaller step where the
        rule asks (module docstring); returns ``(dt_used, dt_next, dt_free)``."""
        t_a = sim.t
        T_a = float(temperature(t_a))
        particles, cell, pairs = sim.kernel_state()[:3]
        self.new_contacts += start_contacts(particles, cell, pairs, sim.sprm)
        dt_try, e_prev, dt_prev, jump = dt, math.inf, dt, False
        for attempt in range(8):
            trial = self._try_step(
                sim, dt, t_a, T_a, temperature, pressure, servo_wall, area, wall_radius
            )
            e_neck, e_x, ratio = trial["e_neck"], trial["e_x"], min(trial["ratios"])
            e_step = max(e_neck / self.tol_neck, e_x / self.tol_x)
            if attempt > 0 and e_step > 0.5 * e_prev and dt <= 0.5 * dt_prev:
                # the change did not shrink with the step: an instantaneous (elastic) response to
                # the state the step starts from (a hand-over from the explicit scheme, a contact
                # that closed), not a rate; taken in this step, and the next one starts at the
                # first try's
                self.jumps += 1
                jump = True
                break
            if (e_neck > 3 * self.tol_neck or e_x > 3 * self.tol_x) and attempt < 7:
                self.rejected += 1
                e_prev, dt_prev = e_step, dt
                dt = dt * max(0.1, 0.9 * ratio)
                continue
            cross = trial["info"]["cross"]
            if int(sim.sprm[SN.S_CAP]) == SN.CAP_STOP and cross < 0.9 and attempt < 7:
                # cap "stop": the approach ends at the cap; land on it (a step past it would
                # overshoot)
                self.rejected += 1
                dt = dt * max(cross * 1.001, 1e-3)
                continue
            break
        self._apply_step(sim, trial, dt, t_a, T_a, servo_wall)
        ratio = min(trial["ratios"])
        if jump:
            return dt, dt_try, math.inf
        return dt, dt * min(2.0, max(0.5, 0.9 * ratio)), dt * 0.9 * ratio

    def _try_step(self, sim, dt, t_a, T_a, temperature, pressure, servo_wall, area, wall_radius):
        """Solve one try of a step of ``dt`` from ``t_a`` (temperature ``T_a``): the thermal and
        cell terms of the step, the velocities (:meth:`_solve`) and the step-size measures (module
        docstring). Returns a dict of them."""
        n = len(sim.radius)
        servo = servo_wall >= 0
        cell = self._cell
        nD = 0 if cell is None else len(cell[0])
        nu = 3 * n + (1 if servo else 0) + nD
        sprm = sim.sprm
        T_b = float(temperature(t_a + dt))
        T_m = 0.5 * (T_a + T_b)
        sim.set_temperature(T_a, rate=(T_b - T_a) / dt)
        th = sim.thermal
        scale = 1.0 + th[TH_ALPHA] * (T_a - th[TH_T0])
        rdot = float(th[TH_ALPHA] * th[TH_RATE] / scale)
        D_eff = effective_diffusivity(T_m, sprm[SN.S_D0_GB], sprm[SN.S_DH_R], 1.0)
        sprm[SN.S_DEFF] = D_eff
        radius_end = sim.radius0 * (1.0 + th[TH_ALPHA] * (T_b - th[TH_T0]))
        W = sim.walls
        wrad = W.radius.copy()
        if wall_radius is not None:
            for w in range(len(W.kind)):
                if W.kind[w] != 0:
                    wrad[w] = wall_radius(w, T_b)
        load = 0.0
        if servo:
            load = float(pressure(t_a + dt)) * float(area(T_b))
        L_cell = self._cell_terms(sim, n, nu, t_a, dt)
        u, info = self._solve(sim, n, nu, dt, rdot, radius_end, wrad, servo_wall, load)
        if cell is not None:
            L_cell = L_cell.copy()
            for k, (a, b) in enumerate(cell[0]):
                L_cell[a, b] = L_cell[b, a] = u[nu - nD + k]
        # step-size measures
        particles, _, pairs = sim.kernel_state()[:3]
        e_neck = neck_change(particles, pairs, info["a2e"], self.young)
        e_D = (
            abs(sprm[SN.S_DH_R] * (1.0 / T_a - 1.0 / T_b) + math.log(T_a / T_b))
            if T_b != T_a
            else 0.0
        )
        # the largest displacement relative to the neighbours: the fluctuation plus the affine
        # stretch of a pair at the list's range
        disp = float(np.sqrt(np.max(np.sum(u[: 3 * n].reshape(n, 3) ** 2, axis=1)))) * dt
        if cell is not None:
            disp += float(np.linalg.norm(L_cell)) * (2.0 * float(sim.radius.max()) + sim.skin) * dt
        e_x = disp / sim.skin
        ratios = (
            self.tol_neck / max(e_neck, 1e-300),
            self.tol_D / max(e_D, 1e-300),
            self.tol_x / max(e_x, 1e-300),
        )
        return {
            "T_b": T_b,
            "rdot": rdot,
            "wrad": wrad,
            "L_cell": L_cell,
            "u": u,
            "info": info,
            "e_neck": e_neck,
            "e_x": e_x,
            "ratios": ratios,
        }

    def _apply_step(self, sim, trial, dt, t_a, T_a, servo_wall):
        """Take the solved try ``trial`` of the step: the contacts' state (:func:`update_contacts`,
        the explicit kernel's law functions), velocities, positions (and the cell), walls, time and
        temperature, the counters; the neighbour list rebuilt by the explicit kernel's rule."""
        n = len(sim.radius)
        u, info, T_b, L_cell = trial["u"], trial["info"], trial["T_b"], trial["L_cell"]
        cell = self._cell
        wk = self._work_arrays
        particles, kcell, pairs, _, laws, _ = sim.kernel_state()
        ncon = update_contacts(
            particles, kcell, pairs, laws, sim.sprm, u, dt, trial["rdot"], self.theta, wk["va"]
        )
        v = u[: 3 * n].reshape(n, 3)
        sim.vel[:] = v
        if cell is not None:
            # the Love-Weber stress of the step (the branch vectors the balance was written
            # with), then the affine update of the explicit kernel: x += (v + L x) dt, H += dt L H
            S = -(sim.Fc.T @ wk["lv"])
            self.stress = 0.5 * (S + S.T) / sim.cell_volume()
            self.stress_integral += self.stress * dt
            sim.pos += (v + sim.pos @ L_cell.T) * dt
            sim.H[:] = sim.H + dt * (L_cell @ sim.H)
            sim.L[:] = L_cell
        else:
            sim.pos += v * dt
        W = sim.walls
        W.radius[:] = trial["wrad"]
        sim.wforce[:] = 0.0
        wp, ww, wn, wN = info["walls"]
        for w in np.unique(ww):
            on = ww == w
            sim.wforce[w, :3] = wN[on] @ wn[on]
            sim.wforce[w, WF_NORMAL] = wN[on].sum()
        if servo_wall >= 0:
            W.point[servo_wall] += u[3 * n] * W.normal[servo_wall] * dt
            W.velocity[servo_wall] = 0.0
        sim.t = t_a + dt
        sim.set_temperature(T_b, rate=(T_b - T_a) / dt)
        sim.diag[:] = 0.0
        sim.diag[D_NC] = ncon
        sim.diag[D_NW] = len(wp)
        sim.step += 1
        self.steps += 1
        self.limits[int(np.argmin(trial["ratios"]))] += 1
        self.u = u
        # neighbour list: the explicit kernel's rule (twice the displacement since the last build;
        # in a periodic cell the non-affine one, plus the affine stretch of a pair at the list's
        # range)
        if cell is not None:
            Fm = sim.H @ np.linalg.inv(sim.H_ref)
            d2 = np.max(np.sum((sim.pos - sim.pos_ref @ Fm.T) ** 2, axis=1))
            stretch = float(np.linalg.norm(Fm - np.eye(3))) * (
                2.0 * float(sim.radius.max()) + sim.skin
            )
        else:
            d2, stretch = np.max(np.sum((sim.pos - sim.pos_ref) ** 2, axis=1)), 0.0
        if 2.0 * math.sqrt(d2) + stretch > sim.skin:
            sim.rebuild_neighbor_list()
            self.u = None

    def _work(self, n, nu, m, nD=0):
        """Work arrays of :meth:`_solve` for ``m`` contact pairs and ``nD`` cell rates (kept while
        their sizes hold): ``"pair"`` the :data:`PairTerms`, ``"wall"`` the :data:`WallTerms`,
        ``"system"`` the :data:`System`, and the cell terms by name (:data:`CellTerms`)."""
        key = (n, nu, m, nD)
        if self._work_key != key:
            cap_w = 8 * n + 16
            nnz_max = nu + (36 + 12 * nD + nD * nD) * m + 16 * cap_w
            w = {
                "va": np.zeros(m),
                "vf": np.zeros(m),
                "cD": np.zeros((m, nD)),
                "lv": np.zeros((m, 3)),
                "loadD": np.zeros(0),
            }
            w["pair"] = PairTerms(
                np.zeros((m, 3)),
                np.zeros(m),
                np.zeros(m),
                np.zeros(m),
                np.zeros(m),
                np.zeros(m, dtype=np.int64),
                np.zeros(m),
            )
            w["wall"] = WallTerms(
                np.zeros(cap_w, dtype=np.int64),
                np.zeros(cap_w, dtype=np.int64),
                np.zeros((cap_w, 3)),
                np.zeros(cap_w),
                np.zeros(cap_w),
            )
            w["system"] = System(
                np.zeros(nnz_max, dtype=np.int64),
                np.zeros(nnz_max, dtype=np.int64),
                np.zeros(nnz_max),
                np.zeros(nu),
            )
            self._work_arrays = w
            self._work_key = key
        return self._work_arrays

    def _cell_terms(self, sim, n, nu, t_a, dt):
        """The per-pair affine terms of a periodic cell for a step from ``t_a`` (:func:`cell_terms`:
        the prescribed rate at mid-step, the loads at its end); zeros without a cell. Returns the
        prescribed velocity gradient."""
        cell = self._cell
        nD = 0 if cell is None else len(cell[0])
        w = self._work(n, nu, len(sim.pi), nD)
        if cell is None:
            return np.zeros((3, 3))
        comps, stress, rate, mask = cell
        Lfix = np.where(mask, 0.0, np.asarray(rate(t_a + 0.5 * dt), dtype=float).reshape(3, 3))
        particles, kcell, pairs = sim.kernel_state()[:3]
        cell_terms(particles, kcell, pairs, Lfix, comps, self._cell_arrays(w))
        sig = np.asarray(stress(t_a + dt), dtype=float).reshape(3, 3)
        V = sim.cell_volume()
        w["loadD"] = np.array([V * sig[a, b] * (1.0 if a == b else 2.0) for a, b in comps])
        return Lfix

    @staticmethod
    def _cell_arrays(w):
        """The :data:`CellTerms` of the work arrays ``w``."""
        return CellTerms(w["va"], w["vf"], w["cD"], w["lv"], w["loadD"])

    def _solve(self, sim, n, nu, dt, rdot, radius_end, wrad, servo_wall, load):
        """The velocities of a step of ``dt``: the fixed point of the neck and the wall
        linearisation (module docstring), one linear solve per iteration. Returns the unknowns
        ``u`` and a dict: the end necks ``"a2e"``, the first cap crossing ``"cross"``, the wall
        contacts that push at the solution ``"walls"`` (particle, wall, normal, force), the
        iterations ``"iters"``."""
        m = len(sim.pi)
        u = np.zeros(nu)
        if self.u is not None and len(self.u) == nu:
            u[:] = self.u  # warm start: the last step's velocities
        cell = self._cell
        nD = 0 if cell is None else len(cell[0])
        w = self._work(n, nu, m, nD)
        ct = self._cell_arrays(w)
        pt, wt, system = w["pair"], w["wall"], w["system"]
        pt.cross[:] = 2.0
        particles, kcell, pairs, walls, laws, _ = sim.kernel_state()
        # the walls and radii at the end of the step
        ends = (particles._replace(radius=radius_end), walls._replace(radius=wrad))
        kstate = (particles, kcell, pairs, laws)
        r_max = float(sim.radius.max())
        nwc = self._terms(kstate, ends, sim.sprm, ct, pt, wt, u, dt, rdot, servo_wall, sim.skin)
        for it in range(self.max_iter):
            B_med = median_active(pt.Bc, pt.kind)
            if B_med < 0.0:
                B_med = float(np.median(wt.wB[:nwc])) if nwc else 1.0
            zeta = self.eps_a * B_med
            q = assemble(
                particles, pairs, walls, pt, wt, nwc, ct, servo_wall, zeta, self.eps_t, load, system
            )
            try:
                u_new = self.factor.solve_coo(
                    system.rows[:q], system.cols[:q], system.vals[:q], system.rhs, u
                )
            except (RuntimeError, ValueError) as e:
                raise QuasiStaticError(
                    f"quasi-static system is singular at t = {sim.t:.6e} s: {e}"
                ) from None
            self.solves += 1
            if not np.all(np.isfinite(u_new)):
                raise QuasiStaticError(f"non-finite quasi-static velocities at t = {sim.t:.6e} s")
            a2_used = pt.a2e.copy()
            u_old = u
            u = u_new
            nwc = self._terms(kstate, ends, sim.sprm, ct, pt, wt, u, dt, rdot, servo_wall, sim.skin)
            if self._converged(u_old, u, nu - nD, nD, pt, a2_used, r_max):
                break
        return u, {
            "a2e": pt.a2e,
            "cross": float(pt.cross.min()) if m else 2.0,
            "walls": self._pushing_walls(wt, nwc, u, n, servo_wall, walls.normal),
            "iters": it + 1,
        }

    def _terms(self, kstate, ends, sprm, ct, pt, wt, u, dt, rdot, servo_wall, reach):
        """The linearised pair (:func:`contact_terms`) and wall (:func:`wall_terms`) terms at the
        iterate ``u``; returns the number of wall entries. ``kstate`` the kernel state
        ``(particles, cell, pairs, laws)``, ``ends`` the particles and walls at the end of the
        step."""
        particles, kcell, pairs, laws = kstate
        nD = ct.cD.shape[1]
        if nD:
            np.add(ct.vf, ct.cD @ u[len(u) - nD :], out=ct.va)
        else:
            ct.va[:] = ct.vf  # the prescribed part only (zeros without a cell)
        contact_terms(
            particles, kcell, pairs, laws, sprm, u, dt, rdot, self.theta, self.newton, ct, pt
        )
        nwc = wall_terms(ends[0], ends[1], laws, servo_wall, u, dt, reach, wt)
        if nwc < 0:
            raise QuasiStaticError("too many wall contacts for the work space")
        return nwc

    def _converged(self, u_old, u, nv, nD, pt, a2_used, r_max):
        """Whether the fixed point has converged: the neck the solution gives (``eta ~ a^4``)
        against the one it was solved with, and the velocities (the point the walls were
        linearised at) against the solution, both within ``iter_tol`` (the cell's rates, of other
        units, against their own scale)."""
        du = float(np.max(np.abs(u[:nv] - u_old[:nv]))) if nv else 0.0
        dD = float(np.max(np.abs(u[nv:] - u_old[nv:]))) if nD else 0.0
        k1 = pt.kind == 1
        a2e = pt.a2e
        neck_ok = (
            not k1.any()
            or float(np.max(np.abs(a2e[k1] / np.maximum(a2_used[k1], 1e-300) - 1.0)))
            < self.iter_tol
        )
        Dmax = float(np.max(np.abs(u[nv:]))) if nD else 0.0
        v_scale = max(float(np.max(np.abs(u[:nv]))) if nv else 0.0, Dmax * 2.0 * r_max, 1e-300)
        return bool(
            neck_ok and du <= self.iter_tol * v_scale and dD <= self.iter_tol * max(Dmax, 1e-300)
        )

    @staticmethod
    def _pushing_walls(wt, nwc, u, n, servo_wall, wnrm):
        """The wall contacts of the linearised terms ``wt`` (the last ones, taken at the solution
        ``u``) that push there: ``(particle, wall, normal, force)``."""
        wp, ww, wn = wt.wp[:nwc], wt.ww[:nwc], wt.wn[:nwc]
        g = np.einsum("ea,ea->e", wn, u[: 3 * n].reshape(n, 3)[wp])
        if servo_wall >= 0:
            on = ww == servo_wall
            g[on] -= (wn[on] @ wnrm[servo_wall]) * u[3 * n]
        Nw = wt.wN0[:nwc] + wt.wB[:nwc] * g
        keep = Nw > 0
        return wp[keep], ww[keep], wn[keep], Nw[keep]
