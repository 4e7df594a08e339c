"""The Maxwell sintering contact against an independently integrated quasi-static ODE (SPEC 3.3),
and the hard cases of the state machine."""

import math

import numba
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from multisinter.dem.material import K_BOLTZMANN, R_GAS, get_material
from multisinter.dem.scenes import two_particle_sintering

R = 10e-6


def _ode(ds, material, T, load, i0):
    """Quasi-static two-sphere sintering ODE written from the equations of SPEC 3.3:
    force balance N_M = F + F_s(a); Maxwell rate delta' = N_M'/k + N_M/eta with k = 2 E* a (flat
    punch of the neck, HM bonded); neck a^2 = 2 R* delta; eta = pi a^4 / (8 D_eff)."""
    m = material
    Rt = R * (1 + m.thermal_expansion * (T - 293.15))
    psi2 = 0.5 * math.radians(m.dihedral_angle_deg)
    Dgb = m.D0_gb * math.exp(-m.dH_gb / (R_GAS * T))
    Deff = Dgb * m.gb_width * m.atomic_volume / (K_BOLTZMANN * T)
    Estar = m.youngs_modulus / (2 * (1 - m.poisson_ratio**2))
    gam = m.surface_energy

    def rhs(t, y):
        d = y[0]
        a = math.sqrt(min(2 * Rt * d, (Rt * math.sin(psi2)) ** 2))
        capped = 2 * Rt * d >= (Rt * math.sin(psi2)) ** 2
        Fs = 0.0 if capped else math.pi * gam * (4 * Rt * (1 - math.cos(psi2)) + a * math.sin(psi2))
        NM = load + Fs
        eta = math.pi * a**4 / (8 * Deff)
        k = 2 * Estar * a
        dFs_dd = 0.0 if capped else math.pi * gam * math.sin(psi2) * (2 * Rt) / (2 * a)
        return [NM / eta / (1 - dFs_dd / k)]

    t = ds.time.values
    sol = solve_ivp(
        rhs,
        [t[i0], t[-1]],
        [float(ds.penetration[i0])],
        t_eval=t[i0:],
        rtol=1e-10,
        atol=1e-18,
        method="LSODA",
    )
    d = sol.y[0]
    a = np.sqrt(np.minimum(2 * Rt * d, (Rt * math.sin(psi2)) ** 2))
    return t[i0:], d, a


@pytest.mark.parametrize("T", [1673.15, 1273.15])
@pytest.mark.parametrize("load", [0.0, 1e-3])
def test_two_spheres_follow_the_quasi_static_ode(T, load):
    numba.set_num_threads(1)
    m = get_material()
    # the ODE above is that of the Coble neck with R* = R (law "coble_min"); every law against its
    # own ODE: tests/test_sintering_laws.py
    ds = two_particle_sintering(
        m, temperature=T, load=load, duration=1800.0, n_output=60, sintering_law="coble_min"
    )
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    i0 = int(np.searchsorted(ds.time.values, 1.0))  # past the initial elastic/inertial transient
    t, d_ode, a_ode = _ode(ds, m, T, load, i0)
    d_dem = ds.penetration.values[i0:]
    a_dem = ds.neck_radius.values[i0:]
    approach_dem = d_dem - d_dem[0]
    approach_ode = d_ode - d_ode[0]
    # the approach grows by a factor > 2 over the hold: the comparison is not trivial
    assert approach_dem[-1] > 1.0 * d_dem[0]
    np.testing.assert_allclose(a_dem, a_ode, rtol=1e-2)
    late = approach_ode > 0.05 * approach_ode[-1]
    np.testing.assert_allclose(approach_dem[late], approach_ode[late], rtol=1e-2)
    # the time scaling was used, not a fixed factor: it grows as the neck slows down
    assert ds.time_scaling.values[-1] > 10 * ds.time_scaling.values[0]


# ------------------------------------------------------------------------------------------------
# hard cases
# ------------------------------------------------------------------------------------------------
from multisinter.dem.simulation import ContactModel, Simulation  # noqa: E402
from multisinter.dem.sintering import maxwell_update  # noqa: E402


def test_maxwell_update_exact_and_stable_for_huge_steps():
    k, eta, v = 2e5, 3e-3, 1e-6  # tau = 1.5e-8 s
    tau = eta / k
    # exact solution of dN/dt = k (v - N/eta) from N0
    for dt in (1e-3 * tau, tau, 1e3 * tau, 1e6 * tau):
        N0 = 5e-4
        N = maxwell_update(N0, v, k, eta, dt)
        exact = eta * v + (N0 - eta * v) * math.exp(-dt / tau)
        assert N == pytest.approx(exact, rel=1e-12, abs=1e-300)
    # repeated huge steps: monotone approach to the viscous limit eta v, no overshoot
    N = 1e-3
    for _ in range(10):
        N_new = maxwell_update(N, v, k, eta, 1e3 * tau)
        assert eta * v <= N_new <= N
        N = N_new
    assert N == pytest.approx(eta * v, rel=1e-12)
    assert maxwell_update(1.0, v, k, 0.0, 1e-9) == 0.0  # no neck: no Maxwell force


def _pair(material, T, gap_over_R, load=0.0, mass_scaling=1.0, **kw):
    scale = 1 + material.thermal_expansion * (T - 293.15)
    Rt = R * scale
    c = 4 * Rt
    d0 = 2 * Rt + gap_over_R * R
    pos = np.array([[c, c, c - d0 / 2], [c, c, c + d0 / 2]])
    sim = Simulation(
        pos,
        [R, R],
        material,
        ContactModel("hertz"),
        H=np.eye(3) * 8 * Rt,
        periodic=[False] * 3,
        mass_scaling=mass_scaling,
        overlap_limit=None,
        **kw,
    )
    sim.enable_sintering(time_scaling=1.0)
    sim.set_temperature(T)
    sim.ext_force[0, 2] = load
    sim.ext_force[1, 2] = -load
    return sim


def _finite(sim):
    return (
        np.all(np.isfinite(sim.pos))
        and np.all(np.isfinite(sim.vel))
        and np.all(np.isfinite(sim.Fc))
        and np.all(np.isfinite(sim.hist))
    )


def test_step_far_above_relaxation_time_reaches_viscous_limit():
    """Near the melting point the relaxation time tau = eta / k_n of a small neck is far below the
    step: under displacement control (the spheres' velocities prescribed every step) the Maxwell
    force must sit at its viscous limit eta * delta_dot at every step, without oscillation."""
    m = get_material()
    sim = _pair(m, 1900.0, -1e-3, mass_scaling=1e12)
    sim.time_scaling = 1e6
    v = 1e-3 * (1e-3 * R) / sim.dt  # 0.1 % of the initial overlap per step
    ratios, forces = [], []
    for _ in range(20):
        for _ in range(100):
            sim.vel[0, 2], sim.vel[1, 2] = 0.5 * v, -0.5 * v
            sim.run(1)
        st, NM, dv, a = sim.contact_state()
        kn = 2 * m.E_star * a[0]
        eta = math.pi * a[0] ** 4 / (8 * 1e6 * m.D_eff(1900.0))
        ratios.append(eta / kn / sim.dt)
        forces.append(NM[0] / (eta * v))
    assert max(ratios) < 1e-3  # the step is more than 1e3 relaxation times
    assert _finite(sim) and st[0] == 1
    np.testing.assert_allclose(forces, 1.0, rtol=1e-2)  # viscous limit, every record
    assert a[0] > math.sqrt(2 * R * 1e-3 * R)  # the neck grew with the overlap


def test_neck_starting_at_zero_is_stable():
    m = get_material()
    sim = _pair(m, 1673.15, -1e-12)  # overlap 1e-17 m: a_0 ~ 1e-11 m, eta ~ 0
    sim.time_scaling = 1e4
    sim.run(5000)
    st, NM, dv, a = sim.contact_state()
    assert _finite(sim)
    assert a[0] > 1e-8  # the sintering force closed the gap and grew a neck
    assert np.all(np.abs(sim.Fc) < 1.0)


def test_just_below_melting_point_and_melting_rejected():
    m = get_material()
    sim = _pair(m, m.melting_point - 1.0, -1e-3)
    sim.time_scaling = 1e5
    sim.run(3000)
    assert _finite(sim)
    with pytest.raises(ValueError, match="melting point"):
        sim.set_temperature(m.melting_point)


def test_pressure_step_during_sintering():
    m = get_material()
    sim = _pair(m, 1673.15, -1e-3, load=0.0)
    sim.time_scaling = 1e5
    sim.run(2000)
    d1 = sim.pair_overlaps()[0]
    sim.ext_force[0, 2], sim.ext_force[1, 2] = 5e-2, -5e-2  # 50x the sintering force, at once
    sim.run(4000)
    assert _finite(sim)
    assert sim.pair_overlaps()[0] > d1
    # after the elastic jump the pair is back in force balance: N = F
    assert abs(sim.force[1, 2]) < 1e-2 * 5e-2


def test_contact_formed_during_sintering_starts_without_force():
    m = get_material()
    sim = _pair(m, 1673.15, +2e-3, load=1e-4)  # a gap: the load brings them together
    sim.time_scaling = 1e3
    assert len(sim.contact_state()[0]) == 0 or sim.contact_state()[0][0] == 0
    sim.run(4000)
    st, NM, dv, a = sim.contact_state()
    assert st[0] == 1  # became a sintering contact after the switch (N_M started from 0)
    assert a[0] > 0 and _finite(sim)


def test_cooling_through_the_switch_keeps_the_bond_in_tension():
    """After sintering, the bonded contact returns to the elastic law on delta - delta_v; pulled
    apart
    it carries tension with the flat-punch stiffness of its neck: delta_e = -F / (2 E* a)."""
    m = get_material()
    sim = _pair(m, 1673.15, -1e-3, mass_scaling=1.0)
    sim.time_scaling = 1e5
    sim.run(4000)
    sim.ext_force[:] = 0.0
    # cool to room temperature across the switch
    T_end = 293.15
    n_cool = 6000
    sim.set_temperature(1673.15, rate=-(1673.15 - T_end) / (n_cool * sim.dt))
    sim.run(n_cool)
    sim.set_temperature(T_end)
    st, NM, dv, a = sim.contact_state()
    assert st[0] == 2 and not sim.sintering_active
    sim.run(3000)
    F = 1e-3
    sim.ext_force[0, 2], sim.ext_force[1, 2] = -F, F  # pull apart
    for _ in range(20):
        sim.run(1000)
    st, NM, dv, a = sim.contact_state()
    d_e = sim.pair_overlaps()[0] * (R / 2) - dv[0]
    assert st[0] == 2 and _finite(sim)
    assert d_e < 0  # in tension
    assert d_e == pytest.approx(-F / (2 * m.E_star * a[0]), rel=2e-2)
