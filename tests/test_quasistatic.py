"""The quasi-static implicit integration of the sintering stages (dem.quasistatic, issue 17):
two spheres, free and under load, against the independent quasi-static ODE of
tests/test_sintering_laws.py (SPEC 3.3), and the system's pieces."""

import math

import numpy as np
import pytest
import xarray as xr
from test_sintering_laws import LOAD, OVERLAP0, _ode

from multisinter.dem.material import T_ROOM, get_material
from multisinter.dem.quasistatic import QuasiStatic
from multisinter.dem.simulation import ContactModel, Simulation

R = 10e-6
T = 1673.15


def _two_spheres(m, load, law, cap, **kw):
    """Two equal spheres as the two_particle_sintering scene sets them up; the switch step (force
    continuity) explicit, then the implicit integrator through the records of that scene."""
    scale = 1 + m.thermal_expansion * (T - T_ROOM)
    c = 4 * R * scale
    d0 = 2 * R * scale - OVERLAP0 * R * scale
    pos = np.array([[c, c, c - d0 / 2], [c, c, c + d0 / 2]])
    sim = Simulation(
        pos,
        [R, R],
        m,
        ContactModel("hertz"),
        H=np.eye(3) * 8 * R * scale,
        periodic=[False] * 3,
        overlap_limit=None,
    )
    sim.enable_sintering(time_scaling=1.0, law=law, cap=cap)
    sim.set_temperature(T)
    sim.ext_force[0, 2] = load
    sim.ext_force[1, 2] = -load
    sim.run(1)  # the switch: every contact in compression becomes a Maxwell contact
    sim.t = 0.0
    qs = QuasiStatic(**kw)
    rows = []
    for tr in np.geomspace(1800 * 1e-4, 1800, 60):
        qs.advance(sim, tr, lambda t: T)
        st, NM, dv, a = sim.contact_state()
        rows.append((tr, 2 * sim.radius[0] - np.linalg.norm(sim.pos[1] - sim.pos[0]), a[0]))
    rows = np.array(rows)
    ds = xr.Dataset(
        {"penetration": ("time", rows[:, 1]), "neck_radius": ("time", rows[:, 2])},
        coords={"time": rows[:, 0]},
    )
    return ds, qs, sim


def _errors(ds, m, load, law, cap, growth=5.0):
    i0 = int(
        np.searchsorted(ds.time.values, 1.0)
    )  # as the explicit test: past the switch transient
    d_ode, a_ode, amax2 = _ode(ds, m, T, load, law, cap, i0)
    d = ds.penetration.values[i0:]
    app, app_ode = d - d[0], d_ode - d_ode[0]
    late = app_ode > 0.05 * app_ode[-1]
    assert d[-1] > growth * d[0]  # the approach grows several-fold: not a trivial comparison
    return (
        float(np.max(np.abs(ds.neck_radius.values[i0:] / a_ode - 1))),
        float(np.max(np.abs(app[late] / app_ode[late] - 1))),
    )


@pytest.mark.parametrize("load", [0.0, LOAD])
def test_two_spheres_follow_the_quasi_static_ode(load):
    """Midpoint neck (theta = 1/2, the default): second order in the step; measured 1e-5 (neck) and
    7e-5 (approach) at the default tolerances, so 1e-3 is a tenth of the issue's 1 % and still
    ten times the measured error."""
    m = get_material()
    ds, qs, sim = _two_spheres(m, load, "paper", "creep")
    err_a, err_d = _errors(ds, m, load, "paper", "creep")
    print(
        f"load {load}: {qs.steps} steps, {qs.solves} solves; errors neck {err_a:.1e}, approach "
        f"{err_d:.1e}"
    )
    assert err_a < 1e-3 and err_d < 1e-3
    assert qs.steps < 400  # 60 records over four decades of time: the step grows with the neck
    # no inertia: the velocities balance the forces, the particles' momentum is zero
    np.testing.assert_allclose(sim.vel[0] + sim.vel[1], 0.0, atol=1e-6 * np.abs(sim.vel).max())


@pytest.mark.parametrize("load", [0.0, LOAD])
def test_newton_tangents_give_the_picard_step_in_fewer_solves(load):
    """The Maxwell contacts' Newton tangents change the iteration, not its fixed point: the records
    agree with the frozen-neck (Picard) iteration's within the fixed point's tolerance iter_tol =
    1e-3
    (measured 2e-5 free, 2e-4 under the load, where the step sequences differ by three steps), in
    fewer solves (measured 0.71 of them both times)."""
    m = get_material()
    ds_n, qs_n, _ = _two_spheres(m, load, "paper", "creep")
    ds_p, qs_p, _ = _two_spheres(m, load, "paper", "creep", newton=False)
    assert qs_n.newton and not qs_p.newton
    for v in ("penetration", "neck_radius"):
        assert np.max(np.abs(ds_n[v].values / ds_p[v].values - 1)) < 1e-3
    assert qs_n.solves < 0.8 * qs_p.solves


def test_backward_euler_neck_is_first_order():
    """theta = 1 (the neck at the end of the step) is first order: its error at tol_neck 0.05 is
    about 2 % (measured 1.85 %), and it falls with the tolerance; the midpoint neck is far
    closer."""
    m = get_material()
    errs = []
    for tol in (0.05, 0.0125):
        ds, qs, sim = _two_spheres(m, 0.0, "paper", "creep", theta=1.0, tol_neck=tol)
        errs.append(_errors(ds, m, 0.0, "paper", "creep")[1])
    assert 5e-3 < errs[0] < 5e-2
    assert errs[1] < 0.5 * errs[0]


@pytest.mark.parametrize("cap", ["creep", "stop"])
def test_neck_cap_follows_the_ode(cap):
    """Past a_max (Psi = 24 deg puts it at ~50 s under the load, as in
    tests/test_sintering_laws.py):
    "creep" F_s = 0 and the approach at load / eta(a_max); "stop" the elastic bond, no approach."""
    m = get_material(dihedral_angle_deg=24.0)
    ds, qs, sim = _two_spheres(m, LOAD, "coble_min", cap)
    err_a, err_d = _errors(ds, m, LOAD, "coble_min", cap, growth=3.0)
    print(f"cap {cap}: errors neck {err_a:.1e}, approach {err_d:.1e}")
    st, NM, dv, a = sim.contact_state()
    Rt = R * (1 + m.thermal_expansion * (T - T_ROOM))
    assert a[0] == pytest.approx(Rt * math.sin(0.5 * m.dihedral_angle), rel=1e-12)  # at the cap
    assert st[0] == (3 if cap == "stop" else 1)
    # measured 3.6e-4 (creep: the kink of F_s at the cap falls inside a step) and 8e-5 (stop: the
    # step lands on the cap)
    assert err_a < 1e-3 and err_d < 2e-3


def test_options_checked():
    with pytest.raises(ValueError, match="theta"):
        QuasiStatic(theta=0.2)
    with pytest.raises(ValueError, match="tol_neck"):
        QuasiStatic(tol_neck=0.0)


@pytest.mark.parametrize("with_qdldl", [True, False])
def test_spd_factor_solves_and_reuses_its_pattern(monkeypatch, with_qdldl):
    """SPDFactor against scipy's spsolve on a sparse SPD matrix (a graph Laplacian plus a diagonal,
    as
    the regularised contact system): a new pattern is analysed once, the same pattern
    refactorised."""
    import scipy.sparse as sp
    import scipy.sparse.linalg  # noqa: F401 - sp.linalg.norm
    from scipy.sparse.linalg import spsolve

    from multisinter.dem import quasistatic as Q

    if not with_qdldl:
        monkeypatch.setattr(Q, "qdldl", None)
    elif Q.qdldl is None:
        pytest.skip("qdldl not installed")
    rng = np.random.default_rng(1)
    n = 300
    i, j = rng.integers(0, n, 1500), rng.integers(0, n, 1500)
    w = rng.uniform(1.0, 1e4, 1500)
    Lap = sp.coo_matrix(
        (np.r_[-w, -w, w, w], (np.r_[i, j, i, j], np.r_[j, i, i, j])), shape=(n, n)
    ).tocsc()
    f = Q.SPDFactor()
    for k, scale in enumerate((1.0, 3.0)):
        A = (Lap * scale + sp.identity(n) * 1e-3).tocsc()
        A.sort_indices()
        b = rng.standard_normal(n)
        x = f.solve(A, b)
        ref = spsolve(A, b)
        # backward error (both factorisations are backward stable: ~1e-16; the forward error carries
        # the condition number, ~1e10 here)
        normA = sp.linalg.norm(A, 1)
        for y in (x, ref):
            assert np.linalg.norm(A @ y - b, 1) <= 1e-12 * (
                normA * np.linalg.norm(y, 1) + np.linalg.norm(b, 1)
            )
    assert (f.patterns, f.refactorisations) == ((1, 1) if with_qdldl else (2, 0))


def _coo_system(i, j, w, n):
    """COO entries (both triangles, duplicates as assemble writes them) of the weighted graph
    Laplacian of the pairs ``(i, j)`` plus a unit diagonal: the shape of the regularised contact
    system (condition number ~1e5)."""
    rows = np.r_[np.arange(n), i, j, i, j]
    cols = np.r_[np.arange(n), j, i, i, j]
    vals = np.r_[np.ones(n), -w, -w, w, w]
    return rows, cols, vals


@pytest.mark.parametrize("with_qdldl", [True, False])
def test_spd_factor_coo_path_reuses_the_factor_as_preconditioner(monkeypatch, with_qdldl):
    """SPDFactor.solve_coo (the integrator's path) against scipy's spsolve: the first matrix is
    factorised; a matrix of the same pattern with its weights changed by up to 3 % (a step's necks),
    and one with a new pair (a new contact), are solved by conjugate gradients preconditioned by
    that factor, to its energy-norm tolerance; a matrix the factor no longer fits (weights scaled by
    up to 100) is refactorised and solved directly. Errors in the energy norm relative to the
    solution's: a direct solve's is round-off times the condition number (< 1e-9); the iterative one
    stops at pcg_tol against a preconditioner within 3 % of the matrix (< 2 pcg_tol)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    from multisinter.dem import quasistatic as Q

    if not with_qdldl:
        monkeypatch.setattr(Q, "qdldl", None)
    elif Q.qdldl is None:
        pytest.skip("qdldl not installed")
    rng = np.random.default_rng(3)
    n, m = 300, 1500
    i, j = rng.integers(0, n, m), rng.integers(0, n, m)
    w = rng.uniform(1.0, 1e4, m)
    f = Q.SPDFactor()
    x = None

    def check(i, j, w):
        nonlocal x
        r, c, v = _coo_system(i, j, w, n)
        b = rng.standard_normal(n)
        x = f.solve_coo(r, c, v, b, x)
        A = sp.coo_matrix((v, (r, c)), shape=(n, n)).tocsc()
        ref = spsolve(A, b)
        return float(np.sqrt((x - ref) @ (A @ (x - ref)) / (ref @ b)))  # energy-norm relative error

    assert check(i, j, w) < 1e-9
    assert (f.patterns, f.pcg_solves) == (1, 0)  # factorised, solved directly
    w2 = w * rng.uniform(0.97, 1.03, m)
    assert check(i, j, w2) < 2 * f.pcg_tol
    assert (f.patterns, f.pcg_solves) == (1, 1)  # iterative, to its tolerance
    # one more pair: a new pattern, still preconditioned by the old factor
    i3, j3, w3 = np.r_[i, 0], np.r_[j, 1], np.r_[w2, 50.0]
    assert check(i3, j3, w3) < 2 * f.pcg_tol
    assert (f.patterns, f.pcg_solves) == (1, 2)
    # weights the factor no longer fits: refactorised (the new pattern analysed), solved directly
    assert check(i3, j3, w3 * rng.uniform(1.0, 100.0, m + 1)) < 1e-9
    assert f.pcg_solves == 2 and f.patterns + f.refactorisations == 2
    assert f.pcg_iterations > 0


def test_sym_matvec_is_the_symmetric_product():
    """The upper-triangle CSC product against scipy's full matrix."""
    import scipy.sparse as sp

    from multisinter.dem.quasistatic import sym_matvec

    rng = np.random.default_rng(4)
    n = 50
    r, c, v = _coo_system(
        rng.integers(0, n, 200), rng.integers(0, n, 200), rng.uniform(1.0, 1e4, 200), n
    )
    A = sp.coo_matrix((v, (r, c)), shape=(n, n)).tocsc()
    U = sp.triu(A, format="csc")
    U.sort_indices()
    x = rng.standard_normal(n)
    y = np.empty(n)
    sym_matvec(U.indptr.astype(np.int64), U.indices.astype(np.int64), U.data, x, y)
    np.testing.assert_allclose(y, A @ x, rtol=1e-12, atol=1e-12 * np.abs(A @ x).max())


def test_upper_csc_structure_is_scipys_upper_triangle():
    """The upper-triangle CSC structure built from COO entries (duplicates included) against
    scipy's: summing the entries into their slots gives scipy's ``triu`` of the summed matrix
    exactly (the same pattern, rows sorted within each column; sums of the same terms in entry
    order), and the slots of the upper entries point at their own (row, col)."""
    import scipy.sparse as sp

    from multisinter.dem.quasistatic import upper_csc_structure

    rng = np.random.default_rng(5)
    n = 80
    r, c, v = _coo_system(
        rng.integers(0, n, 400), rng.integers(0, n, 400), rng.uniform(1.0, 1e4, 400), n
    )
    upper, slot, indptr, indices = upper_csc_structure(r, c, n)
    np.testing.assert_array_equal(upper, np.flatnonzero(r <= c))
    data = np.zeros(indices.size)
    np.add.at(data, slot, v[upper])
    U = sp.triu(sp.coo_matrix((v, (r, c)), shape=(n, n)).tocsc(), format="csc")
    U.sum_duplicates()
    U.sort_indices()
    np.testing.assert_array_equal(indptr, U.indptr)
    np.testing.assert_array_equal(indices, U.indices)
    np.testing.assert_allclose(data, U.data, rtol=1e-14)
    col_of_slot = np.repeat(np.arange(n), np.diff(indptr))
    np.testing.assert_array_equal(indices[slot], r[upper])
    np.testing.assert_array_equal(col_of_slot[slot], c[upper])
