"""multisinter.fem.solver: the friction rows of the Newton matrix and their Woodbury solve with the
one
factorization of the frictionless matrix (issue 17)."""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import splu, spsolve

from multisinter.fem import DieConfig, DieModel
from multisinter.fem.forms import viscous_power
from multisinter.fem.solver import _friction, _rows_update_solver, solve_quasistatic
from multisinter.homogenization.material_point import ProcessSchedule
from multisinter.homogenization.olevsky import OlevskyMaterial


@pytest.mark.parametrize("punch", ["rigid", "flexible"])
def test_friction_rows_are_the_jacobian_and_the_woodbury_solve_is_exact(punch):
    m = DieModel(
        OlevskyMaterial(),
        ProcessSchedule.hot_pressing(30e6),
        DieConfig(nr=4, nz=2, punch=punch, wall_friction=0.3, punch_friction=0.2),
    )
    d = m.dofs
    g = m.assembly.geometry(m.mesh0.doflocs)
    ne, nq = g.dx.shape
    A = m.assembly.bilinear(viscous_power, g, G=np.full((ne, nq), 1e9), K=np.full((ne, nq), 3e9))
    rng = np.random.default_rng(1)
    b = rng.standard_normal(d.n) * 1e3
    T, Tt = d.T, d.Tt
    K0 = (Tt @ A @ T).tocsc()
    x = rng.standard_normal(T.shape[1]) * 1e-6
    veps = 1e-8
    A_rows = d.reduce_columns(A[d.sliding.normal].toarray())

    def F(x, veps=veps):
        u = T @ x
        R = A @ u - b
        return Tt @ (R + _friction(u, R, d, veps, False, b=b))

    u = T @ x
    _, M = _friction(u, A @ u - b, d, veps, True, A_rows, b=b)
    rows = d.sliding.rows
    E = sp.csr_matrix(
        (np.ones(rows.size), (rows, np.arange(rows.size))), shape=(T.shape[1], rows.size)
    )
    K = (K0 + E @ sp.csr_matrix(M)).toarray()
    for _ in range(3):  # directional derivatives by central differences
        dx = rng.standard_normal(x.size) * 1e-12
        fd = (F(x + dx) - F(x - dx)) / 2
        assert np.allclose(fd, K @ dx, rtol=0, atol=1e-6 * np.abs(K @ dx).max())
    f = rng.standard_normal(x.size)
    ours = _rows_update_solver(splu(K0), rows, T.shape[1])(M, f)
    ref = spsolve(sp.csc_matrix(K), f)
    assert np.allclose(ours, ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    sol = solve_quasistatic(A, b, d, -1e3, time=0.0, normal_load=b)
    assert (
        sol.iterations > 2
    )  # friction iterations ran: the residual of the regularized law vanishes
    veps_solve = 1e-3 * np.max(
        np.abs(T @ splu(K0).solve(Tt @ b + _fp(d, -1e3)))
    )  # from the frictionless solve
    res = F(_x_of(sol.u, d), veps_solve) - _fp(d, -1e3)
    assert np.linalg.norm(res) <= 1e-8 * np.linalg.norm(Tt @ b)


def _x_of(u, d):
    x = np.zeros(d.T.shape[1])
    x[: d.free.size] = u[d.free]
    if d.rigid:
        x[-1] = u[d.top_z[0]]
    return x


def _fp(d, punch_force):
    fp = np.zeros(d.T.shape[1])
    if d.rigid:
        fp[-1] = punch_force
    return fp


@pytest.mark.parametrize("punch", ["rigid", "flexible"])
@pytest.mark.parametrize("band_max", [64, 0])  # 0: SuperLU
def test_reduced_matrix_and_its_factorization(punch, band_max, monkeypatch):
    import multisinter.fem.solver as solver

    monkeypatch.setattr(solver, "BAND_MAX", band_max)
    m = DieModel(
        OlevskyMaterial(), ProcessSchedule.hot_pressing(30e6), DieConfig(nr=6, nz=3, punch=punch)
    )
    d = m.dofs
    g = m.assembly.geometry(m.mesh0.doflocs)
    rng = np.random.default_rng(2)
    A = m.assembly.bilinear(
        viscous_power, g, G=rng.uniform(1, 2, g.dx.shape), K=rng.uniform(1, 5, g.dx.shape)
    )
    red = solver.Reduction(d, A)
    assert red.banded == (band_max > 0)
    K0 = (d.Tt @ A @ d.T).tocsc()
    assert abs(red.matrix(A) - K0).max() <= 1e-14 * abs(K0).max()
    lu = d.factorize(A)
    for f in (rng.standard_normal(K0.shape[0]), rng.standard_normal((K0.shape[0], 3))):
        ref = spsolve(K0, f).reshape(f.shape)
        assert np.allclose(lu.solve(f), ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_the_friction_iteration_stops_at_roundoff_only_where_it_has_stopped_converging():
    """Newton's changes shrink quadratically (never stalled); changes that hover at 2-5e-10, as seen
    near full density against picard_tol = 1e-10, are round-off; a slow linear convergence above
    ROUNDOFF_TOL, or one large change among the last four, is not."""
    from multisinter.fem.solver import ROUNDOFF_TOL, _stalled_at_roundoff

    assert not _stalled_at_roundoff(
        [1e-2, 1e-4, 1e-8, 1e-16, 1e-17]
    )  # quadratic: each far below the last
    assert _stalled_at_roundoff(
        [5.26e-10, 3.10e-10, 1.88e-10, 2.55e-10, 1.76e-10]
    )  # the stall of the main job
    assert not _stalled_at_roundoff(
        [0.5 * 10 * ROUNDOFF_TOL] * 5
    )  # stalled, but above the round-off level
    assert not _stalled_at_roundoff([1e-9, 2e-9, 5e-6, 1e-9, 1e-9])  # one change above ROUNDOFF_TOL
    assert not _stalled_at_roundoff(
        [1e-8, 5e-10, 2.5e-11, 1.25e-12, 6.25e-14]
    )  # still converging, 20-fold per step
    assert not _stalled_at_roundoff([1e-10] * 4)  # fewer than five changes: too early to tell
