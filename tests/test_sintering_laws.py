"""The named sintering laws and neck caps of SPEC 3.3 (issue 13, part 1), each on two equal spheres
against a quasi-static ODE integrated with scipy.

The ODE is written here from the paper's equations, not from the kernel: force balance
``N_M = F + F_s(a)`` (Eq. 17 for F_s), the Maxwell contact ``delta' = N_M'/k + N_M/eta`` (Eq. 13)
with ``eta = pi a^4 / (8 D_eff)`` (Eq. 14) and ``k = 2 E* a`` (the bonded flat punch of the neck),
and the neck ``a(delta)`` of each law; so ``delta' (1 - F_s'(delta)/k) = N_M / eta``."""

import math

import numba
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from multisinter.dem.material import K_BOLTZMANN, R_GAS, get_material
from multisinter.dem.scenes import two_particle_sintering
from multisinter.dem.simulation import sintering_law

R = 10e-6
OVERLAP0 = 1e-3  # the scene's initial overlap / R
LOAD = 1e-3  # N: about 50x the free sintering force


def _constants(m, T):
    Rt = R * (1 + m.thermal_expansion * (T - 293.15))
    psi2 = 0.5 * math.radians(m.dihedral_angle_deg)
    Deff = (
        m.D0_gb
        * math.exp(-m.dH_gb / (R_GAS * T))
        * m.gb_width
        * m.atomic_volume
        / (K_BOLTZMANN * T)
    )
    Estar = m.youngs_modulus / (2 * (1 - m.poisson_ratio**2))
    return Rt, psi2, Deff, Estar


def _law(law, Rt):
    """(R_F, a^2(delta), d a^2 / d delta) of a law for two equal spheres of radius Rt."""
    r_eff = Rt / 2
    d0 = OVERLAP0 * Rt
    if law == "coble_min":  # R* = min(r_i, r_j) = R, Coble a^2 = 2 R delta
        return Rt, (lambda d: 2 * Rt * d), (lambda d: 2 * Rt)
    if law == "kratos":  # a = 1.43 sqrt(R^2 - (b/2)^2), b = 2R - delta
        c = 1.43**2
        return Rt, (lambda d: c * (Rt**2 - (Rt - d / 2) ** 2)), (lambda d: c * (Rt - d / 2))
    # Eq. 18 then Eq. 19 (a a' = r_eff delta'): a^2 = a0^2 + 2 r_eff (delta - delta0)
    a02 = 2 * r_eff * d0 if law == "paper" else r_eff * d0 / 2
    return r_eff, (lambda d: a02 + 2 * r_eff * (d - d0)), (lambda d: 2 * r_eff)


def _ode(ds, m, T, load, law, cap, i0):
    """The quasi-static ODE from the record ``i0`` on; past ``a_max = R_F sin(Psi/2)`` (Eq. 20):
    creep: a = a_max, F_s = 0; none: a from the law, F_s = 0; stop: no more approach."""
    Rt, psi2, Deff, Estar = _constants(m, T)
    RF, a2_of, da2 = _law(law, Rt)
    amax2 = (RF * math.sin(psi2)) ** 2
    gam = m.surface_energy

    def rhs(t, y):
        d = y[0]
        capped = a2_of(d) >= amax2
        if capped and cap == "stop":
            return [0.0]
        a = math.sqrt(amax2 if (capped and cap == "creep") else a2_of(d))
        Fs = 0.0 if capped else math.pi * gam * (4 * RF * (1 - math.cos(psi2)) + a * math.sin(psi2))
        dFs = 0.0 if capped else math.pi * gam * math.sin(psi2) * da2(d) / (2 * a)
        eta = math.pi * a**4 / (8 * Deff)
        return [(load + Fs) / eta / (1 - dFs / (2 * Estar * a))]

    t = ds.time.values

    def at_cap(t, y):
        return a2_of(y[0]) - amax2

    # "stop": the approach ends at the cap; the integration ends there (an event, not the rhs's jump
    # to
    # zero, which LSODA would chatter on at rtol 1e-10) and the penetration stays
    at_cap.terminal = True
    d0 = float(ds.penetration[i0])
    if cap == "stop" and a2_of(d0) >= amax2:
        d = np.full(len(t) - i0, d0)
    else:
        sol = solve_ivp(
            rhs,
            [t[i0], t[-1]],
            [d0],
            t_eval=t[i0:],
            rtol=1e-10,
            atol=1e-18,
            method="LSODA",
            max_step=(t[-1] - t[i0]) / 200,
            events=at_cap if cap == "stop" else None,
        )
        d = np.full(
            len(t) - i0, sol.y_events[0][0][0] if cap == "stop" and sol.status == 1 else np.nan
        )
        d[: sol.y.shape[1]] = sol.y[0]
    a2 = np.array([a2_of(x) for x in d])
    if cap != "none":
        a2 = np.minimum(a2, amax2)
    return d, np.sqrt(a2), amax2


def _run(m, T, load, law="coble_min", cap="creep"):
    numba.set_num_threads(1)
    try:
        return two_particle_sintering(
            m,
            temperature=T,
            load=load,
            duration=1800.0,
            n_output=60,
            sintering_law=law,
            neck_cap=cap,
        )
    finally:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)


def _compare(ds, d_ode, a_ode, i0):
    d_dem = ds.penetration.values[i0:]
    a_dem = ds.neck_radius.values[i0:]
    app_dem, app_ode = d_dem - d_dem[0], d_ode - d_ode[0]
    late = app_ode > 0.05 * app_ode[-1]
    err_a = float(np.max(np.abs(a_dem / a_ode - 1)))
    err_d = float(np.max(np.abs(app_dem[late] / app_ode[late] - 1)))
    return err_a, err_d


@pytest.mark.parametrize("law", ["coble_min", "kratos", "paper", "paper_half"])
@pytest.mark.parametrize("load", [0.0, LOAD])
def test_law_follows_the_quasi_static_ode(law, load):
    m = get_material()
    T = 1673.15
    ds = _run(m, T, load, law)
    assert ds.attrs["sintering_law"] == law
    i0 = int(np.searchsorted(ds.time.values, 1.0))  # past the initial elastic/inertial transient
    d_ode, a_ode, amax2 = _ode(ds, m, T, load, law, "creep", i0)
    assert ds.neck_radius.values[-1] ** 2 < 0.9 * amax2  # the law itself, below the cap
    assert ds.penetration.values[-1] > 5 * ds.penetration.values[i0]  # not a trivial comparison
    err_a, err_d = _compare(ds, d_ode, a_ode, i0)
    print(f"{law} load={load}: max rel. error neck {err_a:.2e}, approach {err_d:.2e}")
    assert err_a < 1e-2 and err_d < 1e-2


def test_laws_differ_as_printed():
    """Early on (a << a_max) the paper's neck (r_eff, a^2 = R delta for equal spheres) is
    1/sqrt(2) of the Coble neck with R* = min; Kratos is Coble to O(delta/R); paper_half starts
    from a quarter of the paper's a_0^2."""
    from multisinter.dem.sintering import (
        LAW_PAPER,
        LAW_PAPER_HALF,
        neck_coble_min,
        neck_initial,
        neck_kratos,
        neck_paper,
    )

    Rm, d = 7e-6, 1e-8
    r_eff = Rm / 2
    assert neck_coble_min(0.0, Rm, d) == 2 * Rm * d
    assert neck_kratos(Rm, d) == pytest.approx(1.43**2 * Rm * d, rel=1e-3)
    assert neck_paper(0.0, LAW_PAPER, r_eff, d, d) == pytest.approx(Rm * d, rel=1e-12)
    assert neck_initial(LAW_PAPER_HALF, r_eff, d) == pytest.approx(
        0.25 * neck_initial(LAW_PAPER, r_eff, d)
    )
    # non-decreasing (paper, coble) vs the current overlap (kratos)
    assert neck_paper(5.0 * Rm * d, LAW_PAPER, r_eff, d, d) == 5.0 * Rm * d
    assert neck_coble_min(5.0 * Rm * d, Rm, d) == 5.0 * Rm * d
    assert sintering_law() == "paper"  # the default (SPEC 3.3, issue 13)
    with pytest.warns(DeprecationWarning):
        assert sintering_law(c_neck=2.0, rstar="r_eff") == "paper"
    with pytest.raises(ValueError, match="no longer offered"):
        sintering_law(c_neck=1.0, rstar="r_eff")
    with pytest.raises(ValueError, match="sintering_law"):
        sintering_law("papr")


# ------------------------------------------------------------------------------------------------
# the neck cap: Psi = 24 deg puts a_max = 0.21 R at ~50 s of the 1800 s under the load
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def capped():
    m = get_material(dihedral_angle_deg=24.0)
    T = 1673.15
    runs = {cap: _run(m, T, LOAD, "coble_min", cap) for cap in ("creep", "stop", "none")}
    return m, T, runs


def _cap_index(ds, amax2):
    """First record with the neck at the cap (a^2 >= a_max^2 to rounding)."""
    a2 = ds.neck_radius.values**2
    return int(np.argmax(a2 >= amax2 * (1 - 1e-12)))


@pytest.mark.parametrize("cap", ["creep", "stop", "none"])
def test_cap_follows_the_quasi_static_ode(capped, cap):
    m, T, runs = capped
    ds = runs[cap]
    assert ds.attrs["neck_cap"] == cap
    i0 = int(np.searchsorted(ds.time.values, 1.0))
    d_ode, a_ode, amax2 = _ode(ds, m, T, LOAD, "coble_min", cap, i0)
    k = _cap_index(runs["creep"], amax2)
    assert 0 < k < len(ds.time) - 15  # the cap is reached early enough to see what follows
    err_a, err_d = _compare(ds, d_ode, a_ode, i0)
    print(f"cap {cap}: max rel. error neck {err_a:.2e}, approach {err_d:.2e}")
    assert err_a < 1e-2 and err_d < 1e-2


def test_cap_creep_approaches_at_load_over_eta_max(capped):
    m, T, runs = capped
    ds = runs["creep"]
    Rt, psi2, Deff, Estar = _constants(m, T)
    amax = Rt * math.sin(psi2)
    k = _cap_index(ds, amax**2)
    t, d = ds.time.values, ds.penetration.values
    assert np.all(ds.contact_state.values[k:] == 1)
    np.testing.assert_allclose(ds.neck_radius.values[k:], amax, rtol=1e-12)  # frozen at a_max
    rate = np.diff(d[k + 2 :]) / np.diff(t[k + 2 :])  # past the force drop of F_s at the cap
    expected = LOAD / (math.pi * amax**4 / (8 * Deff))
    print(
        f"creep: approach rate / (F / eta(a_max)) - 1 in [{rate.min() / expected - 1:.2e}, "
        f"{rate.max() / expected - 1:.2e}]"
    )
    np.testing.assert_allclose(rate, expected, rtol=1e-2)


def test_cap_stop_ends_the_approach(capped):
    """After the cap only the elastic overlap of the bond may change: at most (F + F_s)/k, k the
    bond's stiffness 2 E* a_max (the whole elastic overlap; F_s drops to 0 at the cap), against an
    approach of ~0.02 R (3000x more) in the creeping contact over the same time."""
    m, T, runs = capped
    ds, creep = runs["stop"], runs["creep"]
    Rt, psi2, Deff, Estar = _constants(m, T)
    amax = Rt * math.sin(psi2)
    k = _cap_index(ds, amax**2)
    st = ds.contact_state.values
    assert st[k - 1] == 1 and np.all(st[k + 1 :] == 3)  # an equilibrium bond from the cap on
    Fs_max = math.pi * m.surface_energy * (4 * Rt * (1 - math.cos(psi2)) + amax * math.sin(psi2))
    bound = (LOAD + Fs_max) / (2 * Estar * amax)
    d = ds.penetration.values
    drift = np.max(np.abs(d[k + 1 :] - d[k + 1]))
    creep_approach = creep.penetration.values[-1] - creep.penetration.values[k + 1]
    print(
        f"stop: drift after the cap {drift:.3e} m, elastic bound {bound:.3e} m, creep "
        f"{creep_approach:.3e} m"
    )
    assert drift < bound < 1e-2 * creep_approach
    np.testing.assert_allclose(ds.neck_radius.values[k:], amax, rtol=1e-12)
    # the late approach rate: below 1e-3 of the creep rate F / eta(a_max)
    t = ds.time.values
    rate = abs(d[-1] - d[-10]) / (t[-1] - t[-10])
    assert rate < 1e-3 * LOAD / (math.pi * amax**4 / (8 * Deff))


def test_cap_none_neck_keeps_its_law(capped):
    m, T, runs = capped
    ds = runs["none"]
    Rt, psi2, Deff, Estar = _constants(m, T)
    amax = Rt * math.sin(psi2)
    a, d = ds.neck_radius.values, ds.penetration.values
    past = a > amax
    assert past.sum() > 10 and a[-1] > 1.1 * amax  # well past the cap
    np.testing.assert_allclose(a[past] ** 2, 2 * Rt * d[past], rtol=1e-3)  # Coble a^2 = 2 R delta
    assert np.all(ds.contact_state.values == 1)
    # past the cap F_s = 0: the approach rate is F / eta(a), slower than the frozen neck's
    t = ds.time.values
    i = np.nonzero(past)[0][2:]
    rate = np.diff(d[i]) / np.diff(t[i])
    a_mid = np.sqrt(0.5 * (a[i][1:] ** 2 + a[i][:-1] ** 2))
    np.testing.assert_allclose(rate, LOAD / (math.pi * a_mid**4 / (8 * Deff)), rtol=2e-2)


def test_stop_bond_offset_keeps_the_force():
    """The offset set at the cap ("stop") makes the elastic bond carry the Maxwell force: the
    inverse of the bonded law in both of its HM regimes and in LM."""
    from multisinter.dem.contact_laws import HERTZ
    from multisinter.dem.sintering import bonded_elastic, bonded_offset

    m = get_material()
    r_eff, a = 5e-6, 2e-6
    for model in (HERTZ, 1 - HERTZ):
        for N in (
            -1e-3,
            1e-4,
            1e-1,
            10.0,
        ):  # tension, flat punch, and Hertz above delta_a = a^2/r_eff
            de = bonded_offset(model, N, r_eff, a, m.E_star, m.youngs_modulus, m.stiffness_scaling)
            f, _ = bonded_elastic(
                model, de, r_eff, a, m.E_star, m.youngs_modulus, m.stiffness_scaling
            )
            assert f == pytest.approx(N, rel=1e-10)


def test_stop_bond_cools_into_the_bonded_state():
    """An equilibrium bond (state 3) is bonded after cooling (state 2): friction and rotation on
    again, the neck and the offset kept."""
    from multisinter.dem.simulation import ContactModel, Simulation

    m = get_material(dihedral_angle_deg=24.0)
    T = 1673.15
    Rt = R * (1 + m.thermal_expansion * (T - 293.15))
    d0 = 2 * Rt - 0.03 * Rt  # a neck past a_max = 0.21 R from the start: a^2 = 2 R delta = 0.06 R^2
    pos = np.array([[4 * Rt, 4 * Rt, 4 * Rt - d0 / 2], [4 * Rt, 4 * Rt, 4 * Rt + d0 / 2]])
    sim = Simulation(
        pos,
        [R, R],
        m,
        ContactModel("hertz"),
        H=np.eye(3) * 8 * Rt,
        periodic=[False] * 3,
        overlap_limit=None,
    )
    sim.enable_sintering(law="coble_min", cap="stop")
    assert (sim.sintering_law, sim.neck_cap) == ("coble_min", "stop")
    sim.set_temperature(T)
    sim.run(2000)
    st, NM, dv, a = sim.contact_state()
    assert st[0] == 3 and a[0] == pytest.approx(Rt * math.sin(math.radians(12.0)), rel=1e-12)
    dv3 = dv[0]
    sim.set_temperature(T, rate=-(T - 293.15) / (3000 * sim.dt))
    sim.run(3000)
    sim.set_temperature(293.15)
    sim.run(10)
    st, NM, dv, a = sim.contact_state()
    assert st[0] == 2 and dv[0] == dv3 and np.all(np.isfinite(sim.pos))
