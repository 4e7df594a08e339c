"""Two equal spheres heated through the switch temperature to the hold, free and under a load,
against the quasi-static Maxwell ODE integrated here with scipy (SPEC 3.2-3.3, paper Eqs. 8,
13-19); both integrators, the explicit one (leap-frog with adaptive time scaling) and the implicit
one (dem.quasistatic).

The ODE is written from the SPEC's formulas, not from the kernel. For two equal spheres of radius
``r(T) = R (1 + alpha (T - T_0))`` (Eq. 8), ``r_eff = r / 2``, overlap ``delta = 2 r(T) - d`` (the
thermal growth of the radii is in ``delta``, so a free expansion leaves it unchanged and does not
load the dashpot, SPEC 3.2), under the load ``F``:

- force balance (quasi-static): ``N_M = F + F_s``, ``F_s = pi gamma_s [4 r_eff (1 - cos(Psi/2)) +
  a sin(Psi/2)]`` (Eq. 17);
- neck (law "paper", Eqs. 18-19 as SPEC 3.3 integrates them): ``a^2 = max(a_0^2, 2 r_eff delta)``
  with ``a_0^2 = 2 r_eff(T_switch) delta_0``, ``delta_0`` the overlap at the switch (the ratchet
  holds the neck while the elastic overlap relaxes after the switch of the free pair);
- Maxwell contact (Eq. 13): ``delta' = N_M' / k + N_M / eta``, ``eta = pi a^4 / (8 D_eff(T))``
  (Eq. 14), ``D_eff = D0_gb exp(-dH_gb / (R T)) delta_gb Omega / (k_B T)`` (Eqs. 15-16), ``k =
  2 E* a`` (the bonded flat punch of the neck);
- so ``delta' (1 - dF_s/d delta / k) = N_M / eta + (dF_s/dt at fixed delta) / k``, the last term
  the thermal growth of ``r_eff`` in ``F_s`` and in the neck.

The protocol: the paper's default heating rate 20 K/min (SPEC 6) from below the switch (under the
load; a cohesionless free pair below the switch would fly apart) or from the switch (free), to the
hold at 1400 degC, held 900 s. The diffusivity rises by 1e4 over the ramp, so most of the approach
happens at its top and in the hold; freezing ``D_eff`` at the hold temperature nearly doubles the
approach at the end of the ramp (checked below), so a kernel that lost the temperature dependence
fails the 1 % comparison by far.
"""

import math

import numba
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from multisinter.dem.material import K_BOLTZMANN, R_GAS, T_ROOM, T_SINTER, get_material
from multisinter.dem.quasistatic import QuasiStatic
from multisinter.dem.simulation import ContactModel, Simulation
from multisinter.dem.time_scaling import TimeScalingController, factor_for_rate

R = 10e-6
LOAD = 1e-3  # N: about 14x the sintering force at the switch (7e-5 N)
OVERLAP_FREE = (
    1e-3  # the free pair's overlap at the switch / r (as the two_particle_sintering scene)
)
RATE = 20.0 / 60.0  # K/s, SPEC 6
HOLD = 900.0  # s at T_SINTER
T_BELOW = (
    50.0  # K: the loaded pair starts this far below the switch (150 s of Kelvin-Voigt heating)
)
START = 60.0  # s after the switch: the comparison starts past the switch transient (20 K above it)
# the ODE's tolerances: rtol 1e-10 is 1e-8 of the 1 % criterion


def _schedule(m):
    """``T(t)``, ``T'(t)`` [K, K/s] with ``t`` the physical time from the switch, and the end of the
    ramp and of the hold [s]."""
    T_sw = m.T_switch
    t_ramp = (T_SINTER - T_sw) / RATE

    def T_of(t):
        return T_sw + RATE * min(t, t_ramp) if t >= 0 else T_sw + RATE * t

    def Tdot(t):
        return RATE if t < t_ramp * (1 - 1e-12) else 0.0

    return T_of, Tdot, t_ramp, t_ramp + HOLD


def _hertz_overlap(m, F, r):
    """The Kelvin-Voigt equilibrium overlap of two equal spheres of radius ``r`` under ``F`` (Eq. 5:
    ``F = 4/3 E* sqrt(r_eff) delta^(3/2)``)."""
    E_star = m.youngs_modulus / (2 * (1 - m.poisson_ratio**2))
    return (3 * F / (4 * E_star * math.sqrt(r / 2))) ** (2 / 3)


def _ode(m, load, t, d_start, T_of, Tdot, frozen=False):
    """The quasi-static ODE of the module docstring from ``(t[0], d_start)`` to ``t[-1]``;
    ``frozen``: ``D_eff`` at the hold temperature throughout (the sensitivity check). Returns the
    overlap and the neck radius at ``t``."""
    alpha, gam = m.thermal_expansion, m.surface_energy
    psi2 = 0.5 * math.radians(m.dihedral_angle_deg)
    s, c = math.sin(psi2), math.cos(psi2)
    E_star = m.youngs_modulus / (2 * (1 - m.poisson_ratio**2))
    T_sw = m.T_switch
    r_sw = R * (1 + alpha * (T_sw - T_ROOM))
    d0 = OVERLAP_FREE * r_sw if load == 0 else _hertz_overlap(m, load, r_sw)
    a02 = 2 * (r_sw / 2) * d0  # Eq. 18, the intersection circle at the switch

    def D_eff(T):
        return (m.D0_gb * math.exp(-m.dH_gb / (R_GAS * T)) * m.gb_width * m.atomic_volume) / (
            K_BOLTZMANN * T
        )

    def state(tt, d):
        T = T_of(tt)
        r_eff = 0.5 * R * (1 + alpha * (T - T_ROOM))
        r_eff_dot = 0.5 * R * alpha * Tdot(tt)
        a2 = 2 * r_eff * d
        return T, r_eff, r_eff_dot, max(a2, a02), a2 > a02

    def rhs(tt, y):
        d = y[0]
        T, r_eff, r_eff_dot, a2, growing = state(tt, d)
        a = math.sqrt(a2)
        N_M = load + math.pi * gam * (4 * r_eff * (1 - c) + a * s)
        eta = math.pi * a2 * a2 / (8 * D_eff(T_SINTER if frozen else T))
        k = 2 * E_star * a
        # dF_s = pi gamma [4 (1 - c) dr_eff + s da], da = (dr_eff d + r_eff dd) / a while growing
        dFs_dd = math.pi * gam * s * r_eff / a if growing else 0.0
        dFs_dt = (
            math.pi * gam * (4 * (1 - c) * r_eff_dot + (s * r_eff_dot * d / a if growing else 0.0))
        )
        return [(N_M / eta + dFs_dt / k) / (1 - dFs_dd / k)]

    sol = solve_ivp(
        rhs,
        [t[0], t[-1]],
        [d_start],
        t_eval=t,
        rtol=1e-10,
        atol=1e-20,
        method="LSODA",
        max_step=30.0,  # the kink of the rate at the end of the ramp is not stepped over
    )
    assert sol.success
    d = sol.y[0]
    a = np.sqrt([state(tt, x)[3] for tt, x in zip(t, d)])
    return d, a


def _pair(m, load, T0):
    """Two equal spheres at ``T0``, sintering enabled (law "paper", cap "creep"): free at the
    overlap ``OVERLAP_FREE r``, or under ``load`` at their Kelvin-Voigt equilibrium overlap."""
    scale = 1 + m.thermal_expansion * (T0 - T_ROOM)
    r = R * scale
    d0 = OVERLAP_FREE * r if load == 0 else _hertz_overlap(m, load, r)
    c = 4 * r
    pos = np.array([[c, c, c - (2 * r - d0) / 2], [c, c, c + (2 * r - d0) / 2]])
    sim = Simulation(
        pos,
        [R, R],
        m,
        ContactModel("hertz"),
        H=np.eye(3) * 8 * r,
        periodic=[False] * 3,
        overlap_limit=None,
    )
    sim.enable_sintering(time_scaling=1.0, law="paper", cap="creep")
    sim.ext_force[0, 2] = load
    sim.ext_force[1, 2] = -load
    return sim


def _delta(sim):
    return 2 * sim.radius[0] - float(np.linalg.norm(sim.pos[1] - sim.pos[0]))


def _to_the_switch(m, load, T_of, Tdot):
    """The pair from its start to the first Maxwell step (force continuity at the switch).

    Under the load: Kelvin-Voigt heating from ``T_switch - T_BELOW`` at a fixed time scaling that
    spreads the 150 s over ~20 000 steps (rate-independent contacts: the factor only maps the run
    onto physical time). Returns the simulation and its simulated time at the switch [s]."""
    sim = _pair(m, load, T_of(0.0) - (T_BELOW if load else 0.0))
    if load:
        s1 = T_BELOW / RATE / (20_000 * sim.dt)
        sim.time_scaling = s1
        sim.set_temperature(m.T_switch - T_BELOW, rate=RATE * s1)
    else:
        sim.set_temperature(m.T_switch)
    while sim.contact_state()[0][0] != 1:
        sim.run(50)
    # the physical time of the simulated switch time: the ramp's start at t_sim = 0
    t_sw_sim = sim.t - (sim.temperature() - m.T_switch) / (RATE * sim.time_scaling) if load else 0.0
    return sim, t_sw_sim


def _explicit(m, load, marks):
    """The explicit scheme through ``marks`` (physical times from the switch, the end of the ramp
    among them): the adaptive time scaling of the two_particle_sintering scene (inertia number
    1e-3 on the approach rate plus the thermal rate alpha T', the factor 0.5x..2x per 200-step
    chunk), the temperature prescribed per chunk with the rate scaled by the chunk's factor.
    Returns (overlap, neck radius) at ``marks``."""
    T_of, Tdot, _, _ = _schedule(m)
    sim, t_sw_sim = _to_the_switch(m, load, T_of, Tdot)
    t_phys = (sim.t - t_sw_sim) * sim.time_scaling
    rho_s = m.density
    Fs0 = math.pi * m.surface_energy * 4 * R * (1 - math.cos(0.5 * m.dihedral_angle))
    t_in = 2 * R * math.sqrt(rho_s * (2 * R) ** 2 / (load + Fs0))
    scaling = TimeScalingController(1.0, 1e-3, 200)
    rows, k = [], 0
    numba.set_num_threads(1)
    try:
        while k < len(marks):
            n, s_c = scaling.plan(marks[k] - t_phys, sim.dt)
            sim.time_scaling = s_c
            sim.set_temperature(T_of(t_phys), rate=Tdot(t_phys) * s_c)
            d_a, ts_a = _delta(sim), sim.t
            sim.run(n)
            t_phys += s_c * (sim.t - ts_a)
            if t_phys >= marks[k] * (1 - 1e-9):
                rows.append((_delta(sim), float(sim.contact_state()[3][0])))
                t_phys = max(t_phys, marks[k])
                k += 1
            rate = abs(_delta(sim) - d_a) / (sim.t - ts_a) / s_c / (2 * R)
            rate += m.thermal_expansion * Tdot(t_phys)
            scaling.update(factor_for_rate(rate, t_in, 1e-3) if rate > 0 else None)
    finally:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return np.array(rows)


def _implicit(m, load, marks):
    """The same start as :func:`_explicit` (the switch made by the explicit scheme), then the
    implicit scheme on ``T(t)`` in physical time through ``marks``."""
    T_of, Tdot, _, _ = _schedule(m)
    sim, t_sw_sim = _to_the_switch(m, load, T_of, Tdot)
    t_off = (sim.t - t_sw_sim) * sim.time_scaling  # physical time of the switch step's end
    sim.t = t_off  # the implicit scheme runs in physical time from here
    sim.vel[:] = 0.0
    qs = QuasiStatic()
    rows = []
    for tm in marks:
        qs.advance(sim, tm, T_of)
        rows.append((_delta(sim), float(sim.contact_state()[3][0])))
    return np.array(rows), qs


def _marks(m):
    _, _, t_ramp, t_end = _schedule(m)
    return np.unique(np.r_[np.linspace(START, t_end, 60), t_ramp])


def _errors(m, load, marks, rows, frozen=False):
    """The largest relative errors of the neck radius and of the approach since ``START`` (where
    the ODE's approach is past 5 % of its last), against the ODE from the run's overlap at
    ``START``."""
    T_of, Tdot, _, _ = _schedule(m)
    d_ode, a_ode = _ode(m, load, marks, rows[0, 0], T_of, Tdot, frozen)
    app, app_ode = rows[:, 0] - rows[0, 0], d_ode - d_ode[0]
    late = app_ode > 0.05 * app_ode[-1]
    return (
        float(np.max(np.abs(rows[:, 1] / a_ode - 1))),
        float(np.max(np.abs(app[late] / app_ode[late] - 1))),
        d_ode,
    )


@pytest.mark.parametrize("load", [0.0, LOAD])
@pytest.mark.parametrize("scheme", ["explicit", "implicit"])
def test_heating_ramp_through_the_switch_follows_the_ode(scheme, load):
    """The neck radius and the approach since 20 K above the switch, over the ramp and the hold,
    against the ODE. Explicit within 1 % (the issue's criterion): measured 3.6e-4 / 9.5e-4 (neck /
    approach) free and 6.9e-4 / 3.8e-4 under the load, the inertial error of the target inertia
    number 1e-3, so 1 % is 10x it. Implicit within 1e-3: measured 6.5e-5 / 6.3e-5 free and 2.6e-5
    / 1.8e-5 under the load (the step error of the midpoint neck at tol_neck 0.05, as in
    tests/test_quasistatic.py), 1e-3 is 15x it."""
    m = get_material()
    marks = _marks(m)
    if scheme == "explicit":
        rows, tol = _explicit(m, load, marks), 1e-2
    else:
        rows, tol = _implicit(m, load, marks)[0], 1e-3
    err_a, err_d, d_ode = _errors(m, load, marks, rows)
    print(f"{scheme} load {load}: errors neck {err_a:.2e}, approach {err_d:.2e}")
    # not a trivial comparison: the approach grows several-fold after the start
    assert rows[-1, 0] > 3 * rows[0, 0]
    assert err_a < tol and err_d < tol


def test_the_temperature_dependence_is_not_negligible():
    """The ODE with ``D_eff`` frozen at the hold temperature through the ramp: its approach since
    the switch at the end of the ramp is 1.86 times the true one's and its neck at the end 1.16
    times (so a kernel that lost the temperature dependence is far outside the 1 % above; asserted
    with margin: 1.5 and 1.1)."""
    m = get_material()
    T_of, Tdot, t_ramp, t_end = _schedule(m)
    marks = _marks(m)
    r_sw = R * (1 + m.thermal_expansion * (m.T_switch - T_ROOM))
    d_start = OVERLAP_FREE * r_sw
    d, a = _ode(m, 0.0, marks, d_start, T_of, Tdot)
    d_f, a_f = _ode(m, 0.0, marks, d_start, T_of, Tdot, frozen=True)
    i = int(np.searchsorted(marks, t_ramp))
    ratio = (d_f[i] - d_start) / (d[i] - d_start)
    print(f"frozen D_eff: approach at the ramp end x{ratio:.2f}, neck at the end {a_f[-1] / a[-1]}")
    assert ratio > 1.5
    assert a_f[-1] / a[-1] > 1.1
