"""The frictionless closed die of the Olevsky law, written out here and integrated with scipy.

An independent reference for the FE die model and the multiscale pipeline: the formulas of SPEC 8
(Olevsky viscous law, Heckel loading) and SPEC 2 (Table 1's dH_gb and gamma_s) are written out
below, and the schedule's piecewise-linear T(t) and p(t) of SPEC 6 are rebuilt from the stage
list, so no function of the library takes part in the reference.

A frictionless die with uniform T is homogeneous: ``v_r = 0``, ``sigma_zz = -p``. Loading (Heckel,
room temperature): ``rho = 1 - (1 - rho_fill) exp(-k_H p)``. Every other stage, with the
closed-die strain ``e_zz = e`` and ``sigma_zz = (4/3 G + K) e + sigma_s = -p``::

    d rho / dt = rho (p + sigma_s) / (4/3 G + K)
    G = eta0 rho^2,  K = 4/3 eta0 rho^3 / (1 - rho),  sigma_s = 3 gamma_s / r0 rho^2
    eta0(T) = eta0_ref (T / T_ref) exp(dH_gb / R (1/T - 1/T_ref))
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

R_GAS = 8.314462618  # J/(mol K), CODATA
DH_GB = 184e3  # J/mol, Table 1 of the paper
GAMMA_S = 1.57  # J/m^2, Table 1 of the paper
T_ROOM = 293.15  # K, SPEC 6
T_SINTER = 1673.15  # K, 1400 degC


def hot_pressing_stages(p, hold=1800.0, ramp=60.0, rate=20.0 / 60.0, T_s=T_SINTER):
    """SPEC 6's five stages as (name, duration [s], T_start, T_end [K], p_start, p_end [Pa])."""
    dT = T_s - T_ROOM
    return [
        ("loading", ramp, T_ROOM, T_ROOM, 0.0, p),
        ("heating", dT / rate, T_ROOM, T_s, p, p),
        ("sintering", hold, T_s, T_s, p, p),
        ("cooling", dT / rate, T_s, T_ROOM, p, p),
        ("unloading", ramp, T_ROOM, T_ROOM, p, 0.0),
    ]


def eta0(T, eta0_ref=2.0e10, T_ref=T_SINTER):
    """Dense-material viscosity [Pa s], proportional to 1 / D_eff(T) (D_eff ~ exp(-dH/RT) / T)."""
    return eta0_ref * (T / T_ref) * np.exp(DH_GB / R_GAS * (1.0 / T - 1.0 / T_ref))


def closed_die_density(
    stages, times, fill=0.60, eta0_ref=2.0e10, r0=7.5e-6, k_H=5e-9, rtol=1e-12
) -> np.ndarray:
    """Relative density at ``times`` [s] of a frictionless closed die through ``stages``."""
    times = np.asarray(times, dtype=float)
    b = np.concatenate([[0.0], np.cumsum([s[1] for s in stages])])
    out = np.full(times.shape, np.nan)
    rho = fill
    for k, (name, dur, T0, T1, p0, p1) in enumerate(stages):
        sel = (times >= b[k]) & (times <= b[k + 1])
        if name == "loading":
            # Heckel in closed form (the pressure ramps linearly from p0)
            assert p0 == 0.0 and T0 == T1
            p = p0 + (p1 - p0) * (times[sel] - b[k]) / dur
            out[sel] = 1.0 - (1.0 - fill) * np.exp(-k_H * p)
            rho = 1.0 - (1.0 - fill) * np.exp(-k_H * p1)
            continue

        def f(t, y, k=k, T0=T0, T1=T1, p0=p0, p1=p1, dur=dur):
            w = (t - b[k]) / dur
            T, p = T0 + w * (T1 - T0), p0 + w * (p1 - p0)
            r = y[0]
            e0 = eta0(T, eta0_ref)
            G, K = e0 * r**2, 4.0 / 3.0 * e0 * r**3 / (1.0 - r)
            ss = 3.0 * GAMMA_S / r0 * r**2
            return [r * (p + ss) / (4.0 / 3.0 * G + K)]

        sol = solve_ivp(
            f, (b[k], b[k + 1]), [rho], method="DOP853", rtol=rtol, atol=1e-14, dense_output=True
        )
        assert sol.success, sol.message
        if sel.any():
            out[sel] = sol.sol(times[sel])[0]
        rho = float(sol.y[0, -1])
    return out
