"""The quasi-static implicit scheme on a periodic cell under stress, strain-rate or mixed control
(dem.quasistatic with ``cell_mask``; homogenization.rve with ``integrator = "implicit"``, issue 17).

A simple cubic lattice of equal spheres in a periodic cell has, by symmetry, no fluctuations: every
contact along an axis approaches at the same rate, and the Love-Weber stress along it is
``sigma = -N / (d_x d_y)`` (``d`` the lattice spacings). So under a prescribed stress each contact
is
the two-sphere problem of tests/test_sintering_laws.py with the load ``p d_x d_y``, and its
quasi-static ODE (written from the paper's equations, not from the kernel) is the reference."""

import math

import numpy as np
import pytest
import xarray as xr
from scipy.integrate import solve_ivp
from test_sintering_laws import LOAD, OVERLAP0, _constants, _law, _ode

from multisinter.dem.material import T_ROOM, T_SINTER, get_material
from multisinter.dem.quasistatic import QuasiStatic
from multisinter.dem.simulation import ContactModel, Simulation
from multisinter.homogenization.rve import RVE, Control, cached_packing

R = 10e-6
T = 1673.15
K = 3  # lattice cells per side


def _lattice(m, mask, stress, law="paper", cap="creep", records=None):
    """The K^3 simple cubic lattice (spacing 2R - OVERLAP0 R at T), switched explicitly, then the
    implicit scheme under ``mask``/``stress`` (no prescribed rate) through ``records`` (default 60
    over four decades)."""
    scale = 1 + m.thermal_expansion * (T - T_ROOM)
    d0 = (2 - OVERLAP0) * R
    g = (np.arange(K) + 0.5) * d0
    pos = np.array([[x, y, z] for x in g for y in g for z in g])
    sim = Simulation(
        pos,
        [R] * len(pos),
        m,
        ContactModel("hertz"),
        H=np.eye(3) * K * d0,
        periodic=[True] * 3,
        overlap_limit=None,
    )
    sim.enable_sintering(time_scaling=1.0, law=law, cap=cap)
    for a in (
        sim.pos,
        sim.H,
        sim.pos_ref,
        sim.H_ref,
    ):  # free thermal expansion to T, as RVE.set_temperature
        a *= scale
    sim.set_temperature(T)
    sim.run(1)  # the switch: every contact in compression becomes a Maxwell contact
    sim.t = 0.0
    qs = QuasiStatic()
    rows = []
    for tr in np.geomspace(1800 * 1e-4, 1800, 60) if records is None else records:
        qs.advance(sim, tr, lambda t: T, cell_mask=mask, cell_stress=lambda t: stress)
        st, NM, dv, a = sim.contact_state()
        l = sim.branch_vectors()
        along = np.abs(l[:, 2]) > 0.5 * np.linalg.norm(l, axis=1)  # the contacts along z
        d = np.diag(sim.H) / K
        rows.append(
            (
                tr,
                2 * sim.radius[0] - d[2],
                a[along].mean(),
                np.ptp(a[along]) / a[along].mean(),
                2 * sim.radius[0] - d[0],
                d[0],
                d[1],
                *np.diag(qs.stress),
                np.abs(sim.vel).max(),
            )
        )
    return np.array(rows), qs, sim


def _ode_lattice(t, d0, m, p, law, i0):
    """Hydrostatic ``p``: the contact load ``p d^2`` changes with the spacing ``d = 2R - delta``, so
    ``N_M = p d^2 + F_s`` and the Maxwell contact give ``delta' (1 - (F_s' - 2 p d) / k) = N_M /
    eta``."""
    Rt, psi2, Deff, Estar = _constants(m, T)
    RF, a2_of, da2 = _law(law, Rt)
    gam = m.surface_energy

    def rhs(_, y):
        d = y[0]
        a = math.sqrt(a2_of(d))
        Fs = math.pi * gam * (4 * RF * (1 - math.cos(psi2)) + a * math.sin(psi2))
        dFs = math.pi * gam * math.sin(psi2) * da2(d) / (2 * a)
        eta = math.pi * a**4 / (8 * Deff)
        return [
            (p * (2 * Rt - d) ** 2 + Fs)
            / eta
            / (1 - (dFs - 2 * p * (2 * Rt - d)) / (2 * Estar * a))
        ]

    sol = solve_ivp(
        rhs, [t[i0], t[-1]], [d0], t_eval=t[i0:], rtol=1e-10, atol=1e-18, method="LSODA"
    )
    return sol.y[0], np.sqrt([a2_of(x) for x in sol.y[0]])


def _rel_errors(t, d, a, d_ode, a_ode, i0):
    app, app_ode = d[i0:] - d[i0], d_ode - d_ode[0]
    late = app_ode > 0.05 * app_ode[-1]
    assert d[-1] > 5 * d[i0]  # the approach grows several-fold: not a trivial comparison
    return float(np.max(np.abs(a[i0:] / a_ode - 1))), float(
        np.max(np.abs(app[late] / app_ode[late] - 1))
    )


@pytest.mark.parametrize("load", [0.0, LOAD])
def test_lattice_under_hydrostatic_stress_follows_the_ode(load):
    """Free sintering (stress 0) and hydrostatic pressure p = LOAD / (2R)^2 (the two-sphere test's
    contact load): the neck and the approach within 1e-3 of the ODE (measured 1.4e-5 / 7e-5 free,
    2.3e-4 /
    5e-4 under load: the same second-order midpoint neck as the two-sphere test); the stress met in
    every step (the rates are unknowns of the step, not a servo's output), the cell cubic and the
    fluctuations zero."""
    m = get_material()
    Rt = R * (1 + m.thermal_expansion * (T - T_ROOM))
    p = load / (2 * Rt) ** 2
    rows, qs, sim = _lattice(m, np.eye(3, dtype=bool), -p * np.eye(3))
    t = rows[:, 0]
    i0 = int(np.searchsorted(t, 1.0))  # past the switch transient, as the two-sphere tests
    d_ode, a_ode = _ode_lattice(t, rows[i0, 1], m, p, "paper", i0)
    err_a, err_d = _rel_errors(t, rows[:, 1], rows[:, 2], d_ode, a_ode, i0)
    print(
        f"p {p:.3g} Pa: {qs.steps} steps, {qs.solves} solves; errors neck {err_a:.1e}, approach "
        f"{err_d:.1e}"
    )
    assert err_a < 1e-3 and err_d < 1e-3
    # the controlled stress: equilibrium at the target in every step (to the tolerance of the linear
    # solve, an energy-norm relative error, and the drag on the fluctuations, which are zero here):
    # within that tolerance (1e-4) of the larger of p and the sintering-stress scale 3 gamma_s / R
    # (measured: 6e-6 of it free, 3 Pa against 5e5 Pa; 1e-3 Pa with the solve at 1e-6)
    scale = max(p, 3 * m.surface_energy / R)
    np.testing.assert_allclose(rows[:, 7:10], -p, rtol=0, atol=qs.factor.pcg_tol * scale)
    np.testing.assert_allclose(
        rows[:, 5], rows[:, 6], rtol=1e-12
    )  # d_x = d_y (= d_z, the approach above)
    np.testing.assert_allclose(rows[:, 4], rows[:, 1], rtol=1e-9, atol=1e-9 * R)
    assert rows[:, 3].max() < 1e-6  # every z contact has the same neck
    assert (
        rows[:, 10].max() < 1e-6 * R
    )  # no fluctuating velocity [m/s] (the affine rate is ~1e-4 R/s)


@pytest.mark.parametrize("records", ["geomspace", "linspace"])
def test_a_record_costs_at_most_one_step(records):
    """Records split the run into advances, each landing on its end time with a shorter step. A
    landing step keeps the step size in force (its error does not ask for less on this smooth
    problem), so each record adds at most one step to the run's (a sliver landing used to collapse
    the step to twice the sliver: free sintering, 443 steps for 200 geometric records against 79
    for one advance, 135 for 60 even ones; now 216 and 118), and the end state is the same to the
    step error (the approach within 2e-3, twice the 1e-3 each run keeps to the ODE above)."""
    m = get_material()
    mask, stress = np.eye(3, dtype=bool), np.zeros((3, 3))
    one, qs1, _ = _lattice(m, mask, stress, records=[1800.0])
    times = (
        np.geomspace(1800 * 1e-4, 1800, 200)
        if records == "geomspace"
        else np.linspace(30.0, 1800, 60)
    )
    many, qsn, _ = _lattice(m, mask, stress, records=times)
    print(
        f"{records}: {qsn.steps} steps for {len(times)} records against {qs1.steps} for one advance"
    )
    assert qsn.steps <= qs1.steps + len(times)
    assert abs(many[-1, 1] / one[-1, 1] - 1) < 2e-3


def test_lattice_in_a_closed_die_follows_the_ode():
    """Mixed control: axial stress -p, lateral strain rate 0 (the closed die). The lateral spacings
    stay as they are, so each axial contact carries the constant load ``p d_x d_y``: the two-sphere
    ODE
    of tests/test_sintering_laws.py with that load (within 1e-3); the lateral contacts do not
    approach."""
    m = get_material()
    Rt = R * (1 + m.thermal_expansion * (T - T_ROOM))
    p = LOAD / (2 * Rt) ** 2
    mask = np.zeros((3, 3), dtype=bool)
    mask[2, 2] = True
    rows, qs, sim = _lattice(m, mask, -p * np.diag([0.0, 0.0, 1.0]))
    dx = rows[0, 5]
    np.testing.assert_allclose(rows[:, 5:7], dx, rtol=1e-12)  # the lateral spacings do not change
    t = rows[:, 0]
    i0 = int(np.searchsorted(t, 1.0))
    ds = xr.Dataset({"penetration": ("time", rows[:, 1])}, coords={"time": t})
    d_ode, a_ode, _ = _ode(ds, m, T, p * dx * dx, "paper", "creep", i0)
    err_a, err_d = _rel_errors(t, rows[:, 1], rows[:, 2], d_ode, a_ode, i0)
    print(f"closed die: {qs.steps} steps; errors neck {err_a:.1e}, approach {err_d:.1e}")
    assert err_a < 1e-3 and err_d < 1e-3
    np.testing.assert_allclose(
        rows[:, 9], -p, rtol=qs.factor.pcg_tol
    )  # to the linear solve's tolerance


def test_rve_implicit_closed_die_against_explicit():
    """The 300-particle RVE of the main job, closed die at 30 MPa and 1400 degC for 1 s, both
    schemes
    from the same packing. The implicit one meets the axial stress in every step (the explicit servo
    only on average) and keeps the lateral strain rate at 0. The densification rate after the
    switch transient (records 2-4) agrees with the explicit one within 10 % (measured 0.1-4 % over
    3 s; the trajectories differ, the packing is chaotic, the explicit scheme carries its inertia
    and
    servo errors), and the density gained within 0.002 (the issue's criterion; measured 5e-4)."""
    pos, rad, H = cached_packing(300, 0, 0.1e6, "hertz", "{}", "library")
    out = {}
    for integrator in ("explicit", "implicit"):
        rve = RVE(
            pos,
            rad,
            H,
            get_material(),
            ContactModel("hertz"),
            seed=0,
            inertia_target=2e-3,
            integrator=integrator,
        )
        rve.set_temperature(T_SINTER)
        out[integrator] = rve.run(Control.closed_die(30e6), duration=1.0, n_output=4)
    ex, im = out["explicit"], out["implicit"]
    assert im.attrs["integrator"] == "implicit" and ex.attrs["integrator"] == "explicit"
    # met to the fixed point's tolerance (iter_tol 1e-3 on the necks and velocities the forces
    # follow):
    # measured 3e-5 in the first record (the switch transient), 2e-10 after
    np.testing.assert_allclose(im.stress.values[:, 2, 2], -30e6, rtol=1e-3)
    np.testing.assert_allclose(im.stress.values[1:, 2, 2], -30e6, rtol=1e-6)
    assert np.all(im.strain_rate.values[:, 0, 0] == 0.0) and np.all(
        im.strain_rate.values[:, 1, 1] == 0.0
    )
    assert np.all(im.time_scaling.values == 1.0)
    r_ex, r_im = ex.strain_rate.values[1:, 2, 2], im.strain_rate.values[1:, 2, 2]
    print("D_zz explicit", r_ex, "implicit", r_im)
    assert np.all(r_im < 0) and np.max(np.abs(r_im / r_ex - 1)) < 0.10
    gain_ex = float(ex.relative_density[-1] - ex.attrs["initial_density"])
    gain_im = float(im.relative_density[-1] - im.attrs["initial_density"])
    assert gain_im > 0.005 and abs(gain_im - gain_ex) < 0.002


def test_rve_implicit_heating_against_explicit():
    """Hydrostatic 30 MPa while heating at 10 K/s from 1523 to 1623 K (above the switch throughout):
    the cell's rates carry the thermal expansion, the records the mechanical rate. The implicit run
    meets the stress and its volumetric rate after the first record is the explicit one within 10 %
    (measured 0-2 %), the density within 0.002 (measured 3e-4)."""
    pos, rad, H = cached_packing(300, 0, 0.1e6, "hertz", "{}", "library")
    out = {}
    for integrator in ("explicit", "implicit"):
        rve = RVE(pos, rad, H, seed=0, inertia_target=2e-3, integrator=integrator)
        rve.set_temperature(T_SINTER - 150)
        out[integrator] = rve.run(
            Control.hydrostatic(30e6), duration=10.0, temperature_rate=10.0, n_output=5
        )
    ex, im = out["explicit"], out["implicit"]
    assert im.attrs["integrator"] == "implicit"
    assert float(im.temperature[-1]) == pytest.approx(T_SINTER - 50, abs=1e-6)
    np.testing.assert_allclose(
        np.trace(im.stress.values, axis1=1, axis2=2)[1:] / 3, -30e6, rtol=1e-6
    )
    r_ex, r_im = (np.trace(d.strain_rate.values, axis1=1, axis2=2)[1:] for d in (ex, im))
    print("D_vol explicit", r_ex, "implicit", r_im)
    assert np.all(r_im < 0) and np.max(np.abs(r_im / r_ex - 1)) < 0.10
    assert abs(float(im.relative_density[-1] - ex.relative_density[-1])) < 0.002


def test_rve_implicit_strain_rate_probes_against_explicit():
    """Pure strain-rate control (every component prescribed: no rate unknowns, the affine part
    of each pair's approach prescribed), as the FE2 probes run it: a 250-particle RVE pre-sintered
    0.3 s
    in a closed die at 30 MPa, then two axial rates for a strain of 2e-3, each from that state with
    both
    schemes. The stresses agree within 3 % in every record (measured 0.3-0.8 %: the packing barely
    rearranges over such a strain; the explicit scheme carries its inertia error), and the faster
    rate gives the larger stress in both."""
    pos, rad, H = cached_packing(250, 0, 0.1e6, "hertz", "{}", "library")
    rve = RVE(pos, rad, H, seed=0, inertia_target=2e-3)
    rve.set_temperature(T_SINTER)
    rve.run(Control.closed_die(30e6), duration=0.3, n_output=1)
    state = rve.state().copy(deep=True)
    out = {}
    for integrator in ("explicit", "implicit"):
        for rate in (0.02, 0.04):
            r = RVE(pos, rad, H, seed=0, inertia_target=2e-3, integrator=integrator)
            r.restore(state.copy(deep=True))
            ds = r.run(Control.rate(np.diag([0.0, 0.0, -rate])), duration=2e-3 / rate, n_output=4)
            assert ds.attrs["integrator"] == integrator
            out[integrator, rate] = ds.stress.values
    for rate in (0.02, 0.04):
        ex, im = out["explicit", rate], out["implicit", rate]
        print(rate, ex[:, 2, 2] / 1e6, im[:, 2, 2] / 1e6)
        np.testing.assert_allclose(im[:, 2, 2], ex[:, 2, 2], rtol=0.03)
        np.testing.assert_allclose(im[:, 0, 0], ex[:, 0, 0], rtol=0.03)
    for k in ("explicit", "implicit"):
        assert out[k, 0.04][-1, 2, 2] < out[k, 0.02][-1, 2, 2] < 0


def test_rve_integrator_checked_and_cold_runs_stay_explicit():
    pos, rad, H = cached_packing(300, 0, 0.1e6, "hertz", "{}", "library")
    with pytest.raises(ValueError, match="integrator"):
        RVE(pos, rad, H, integrator="newmark")
    rve = RVE(pos, rad, H, integrator="implicit")
    ds = rve.run(
        Control.closed_die(5e6, pressure_start=0.0), duration=1.0, n_output=1
    )  # room temperature
    assert ds.attrs["integrator"] == "explicit" and rve.quasistatic.steps == 0
    sim = Simulation(
        pos, rad, get_material(), ContactModel("hertz"), H=H, periodic=[True, True, False]
    )
    with pytest.raises(ValueError, match="periodic"):
        QuasiStatic().advance(
            sim,
            1.0,
            lambda t: T,
            cell_mask=np.eye(3, dtype=bool),
            cell_stress=lambda t: np.zeros((3, 3)),
        )
