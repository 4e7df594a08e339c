"""The Maxwell sintering contact (SPEC 3.3; paper Eqs. 13-20), one small ``@njit`` function each.

Per-contact state (columns of the contact history, after the three tangential-force columns):
``N_M`` Maxwell force, ``delta_v`` viscous (permanent) overlap, ``a^2`` neck radius squared, and
the contact ``state``: 0 cohesionless Kelvin-Voigt, 1 sintering (Maxwell), 2 bonded after
sintering (Kelvin-Voigt on the elastic overlap ``delta - delta_v``, tension allowed).

Decisions (SPEC 3.3, kept behind options):
- ``R* = min(r_i, r_j)`` in the driving force and the neck law (``rstar_mode = 0``); ``r_eff`` as
  printed in Eq. 17 with ``rstar_mode = 1``.
- Neck ``a^2 = c_neck R* delta``, non-decreasing, capped at ``a_max = R* sin(Psi/2)``; ``c_neck = 2``
  (Coble) by default, ``1`` (geometric, Eqs. 18-19) as an option.
- **[decision, this code]** Normal stiffness of a bonded contact in the Hertz model: the neck acts
  as a flat punch of radius ``a``, ``k_n = 2 E* max(a, sqrt(r_eff delta_e))``; the force is linear
  (``2 E* a delta_e``, tension allowed) up to ``delta_a = a^2 / r_eff`` and Hertzian beyond,
  continuous in force and stiffness. The linear model keeps ``k_n = 4 beta E r_eff``.
- The approach rate that drives the branch is that of the overlap ``delta = r_i(T) + r_j(T) - d``,
  thermal growth of the radii included: a free thermal expansion (``d' = r_i' + r_j'``) does not
  load the dashpot (SPEC 3.2).
- Time integration of the Maxwell branch: exact exponential update for a constant approach rate
  over the step, ``N_M <- N_M e^{-dt/tau} + eta delta_dot (1 - e^{-dt/tau})``, ``tau = eta / k_n``:
  stable for any ``dt / tau``; the viscous overlap takes the rest,
  ``delta_v += delta_dot dt - dN_M / k_n``.
"""
from __future__ import annotations

import math

from numba import njit

from .contact_laws import HERTZ

KV = 0
SINTERING = 1
BONDED = 2

# history columns
H_FT = 0       # 0..2 tangential force
H_NM = 3       # Maxwell force
H_DV = 4       # viscous overlap
H_A2 = 5       # neck radius squared
H_STATE = 6    # contact state
N_HIST = 7


@njit(cache=True, inline="always")
def neck_update(a2, c_neck, r_star, delta, a_max2):
    """Neck law: ``a^2 = max(a^2, c_neck R* delta)`` capped at ``a_max^2`` (Eq. 20)."""
    g = c_neck * r_star * delta
    if g > a2:
        a2 = g
    if a2 > a_max2:
        a2 = a_max2
    return a2


@njit(cache=True, inline="always")
def sintering_force(a, r_star, gamma_s, sin_half, cos_half):
    """Eq. 17 as a positive magnitude: ``F_s = pi gamma_s [4 R* (1 - cos(Psi/2)) + a sin(Psi/2)]``."""
    return math.pi * gamma_s * (4.0 * r_star * (1.0 - cos_half) + a * sin_half)


@njit(cache=True, inline="always")
def gb_viscosity(a, D_eff):
    """Eq. 14: ``eta = pi a^4 / (8 D_eff)``."""
    a2 = a * a
    return math.pi * a2 * a2 / (8.0 * D_eff)


@njit(cache=True, inline="always")
def maxwell_update(N_M, delta_dot, k_n, eta, dt):
    """Exact update of ``dN/dt = k_n (delta_dot - N/eta)`` for constant ``delta_dot`` over ``dt``.

    ``eta = 0`` (no neck yet) gives ``N = 0``: the branch is a free slider."""
    if eta <= 0.0:
        return 0.0
    x = dt * k_n / eta
    if x > 700.0:
        return eta * delta_dot
    e = math.exp(-x)
    return N_M * e + eta * delta_dot * (1.0 - e)


@njit(cache=True, inline="always")
def bonded_elastic(model, delta_e, r_eff, a, E_star, E, beta):
    """Elastic force and tangent of a bonded contact on the elastic overlap ``delta_e`` (may be < 0).

    LM: ``k delta_e`` with ``k = 4 beta E r_eff``. HM: flat punch of the neck radius ``a`` below
    ``delta_a = a^2/r_eff`` (``2 E* a delta_e``), Hertz above, continuous in force and stiffness."""
    if model != HERTZ:
        k = 4.0 * beta * E * r_eff
        return k * delta_e, k
    d_a = a * a / r_eff
    if delta_e <= d_a:
        k = 2.0 * E_star * a
        return k * delta_e, k
    sq = math.sqrt(r_eff)
    f = 2.0 * E_star * a * d_a + (4.0 / 3.0) * E_star * sq * (delta_e**1.5 - d_a**1.5)
    return f, 2.0 * E_star * sq * math.sqrt(delta_e)
