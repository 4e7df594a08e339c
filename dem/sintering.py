"""The Maxwell sintering contact (SPEC 3.3; paper Eqs. 13-20), one small ``@njit`` function each.

Per-contact state (columns of the contact history, after the three tangential-force columns):
``N_M`` Maxwell force, ``delta_v`` viscous (permanent) overlap, ``a^2`` neck radius squared, the
contact ``state`` and ``delta_0``, the overlap at which the contact started sintering (the start of
the neck of Eq. 18). States: 0 cohesionless Kelvin-Voigt, 1 sintering (Maxwell), 2 bonded after
sintering (Kelvin-Voigt on the elastic overlap ``delta - delta_v``, tension allowed), 3 at
equilibrium while sintering (``cap = "stop"``: the same elastic bond with offset ``delta_v``,
``F_s = 0``, no tangential force, no viscous approach; it becomes state 2 on cooling).

Sintering laws (``law``; SPEC 3.3). ``R_F`` is the radius in the driving force (Eq. 17) and in the
cap ``a_max = R_F sin(Psi/2)`` (Eq. 20); ``R_min = min(r_i, r_j)``, ``r_eff = r_i r_j / (r_i + r_j)``.

===============  =======  ==========================================================================
law              R_F      neck
===============  =======  ==========================================================================
``coble_min``    R_min    Coble, ``a^2 = max(a^2, 2 R_min delta)``, non-decreasing: the default of
                          this project before issue 13, kept bit for bit.
``kratos``       R_min    the authors' later Kratos DEM code (``DEM_sintering_continuum_CL.cpp``):
                          ``a = 1.43 sqrt(R_min^2 - (b/2)^2)``, ``b = 2 R_min - delta`` (the centre
                          distance for equal spheres), from the *current* overlap (not a ratchet);
                          ``a^2 = 1.43^2 (R_min delta - delta^2/4)`` ~ Coble for small overlaps.
``paper``        r_eff    **The default.** Eqs. 17-20 as printed. Eq. 18 ("from simple geometrical considerations",
                          garbled in the text) read as the intersection circle of the two spheres,
                          ``a_0^2 = 2 r_eff delta_0``; Eq. 19, ``a' = -r_eff v_rn / a``, grows
                          ``a^2`` by ``2 r_eff`` per unit of approach: ``a^2 = max(a^2, a_0^2 +
                          2 r_eff (delta - delta_0))`` = ``2 r_eff delta`` (``R delta`` for equal
                          spheres).
``paper_half``   r_eff    the other reading of Eq. 18, ``a_0 = sqrt(r_eff delta_0 / 2)``, then
                          Eq. 19 as for ``paper``: ``a^2 = a_0^2 + 2 r_eff (delta - delta_0)``.
===============  =======  ==========================================================================

The former options map onto these: ``c_neck = 2, rstar = "min"`` is ``coble_min``, ``c_neck = 2,
rstar = "r_eff"`` is ``paper``; ``c_neck = 1`` (``a^2 = R* delta``, half the printed neck area)
is no law of the paper or of the authors' code and is no longer offered.

What happens when the neck reaches ``a_max`` (``cap``; **[decision, open]**, SPEC 3.3):

- ``"creep"`` (**the default**; Table 2 rejects "stop" and does not separate "creep" from "none", README "Calibration"): the neck is frozen at ``a_max``,
  ``F_s = 0``, the dashpot goes on at ``eta(a_max)``: under a load ``F`` the approach rate is
  ``F / eta(a_max)`` for ever.
- ``"stop"`` (SPEC 3.3 and the authors' code): the contact has reached equilibrium and becomes an
  elastic bonded contact (state 3) with offset ``delta_v``, set at the transition so that the elastic
  force equals the Maxwell force (force continuity); ``F_s = 0``; no further viscous approach.
- ``"none"``: the neck keeps its law past ``a_max`` (``F_s = 0`` there), the dashpot at ``eta(a)``.

Other decisions (SPEC 3.3):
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

The kernel parameters ``sprm`` are named by the ``S_*`` slots below.
"""
from __future__ import annotations

import math

from numba import njit

from .contact_laws import HERTZ

KV = 0
SINTERING = 1
BONDED = 2
EQUILIBRIUM = 3  # cap = "stop": elastic bond with offset while sintering

# history columns
H_FT = 0       # 0..2 tangential force
H_NM = 3       # Maxwell force
H_DV = 4       # viscous overlap
H_A2 = 5       # neck radius squared
H_STATE = 6    # contact state
H_D0 = 7       # overlap at the start of sintering (delta_0 of Eq. 18)
N_HIST = 8

# slots of the sintering parameters ``sprm`` (set by Simulation.enable_sintering and the run loop)
S_ACTIVE = 0       # sintering on (T >= T_switch) this step
S_SWITCH_NOW = 1   # first step at the switch temperature
S_DEFF = 2         # D_eff(T), time scaling included
S_GAMMA = 3        # surface energy gamma_s
S_SIN_HALF = 4     # sin(Psi/2)
S_COS_HALF = 5     # cos(Psi/2)
S_LAW = 6          # LAW_* code
S_CAP = 7          # CAP_* code
S_SIGMA_T = 8      # tensile strength of bonds (0: unbreakable)
S_D0_GB = 9        # D0 delta Omega / k_B
S_DH_R = 10        # Delta H_gb / R
S_TIME_SCALING = 11
S_T_SWITCH = 12
S_SWITCHED = 13    # the switch has happened
S_RDOT = 14        # thermal growth rate r'/r of the radii
N_SPRM = 15

# sintering laws (S_LAW) and neck caps (S_CAP)
LAW_COBLE_MIN = 0
LAW_KRATOS = 1
LAW_PAPER = 2
LAW_PAPER_HALF = 3
LAWS = {"coble_min": LAW_COBLE_MIN, "kratos": LAW_KRATOS, "paper": LAW_PAPER, "paper_half": LAW_PAPER_HALF}
CAP_CREEP = 0
CAP_STOP = 1
CAP_NONE = 2
CAPS = {"creep": CAP_CREEP, "stop": CAP_STOP, "none": CAP_NONE}
DEFAULT_LAW = "paper"  # SPEC 3.3 [decision, revised]: the paper's law (issue 13)
DEFAULT_CAP = "creep"  # SPEC 3.3: Table 2 rejects "stop" and does not separate "creep" from "none" (README, "Calibration")
KRATOS_NECK_FACTOR = 1.43  # a = 1.43 sqrt(R*^2 - (b/2)^2) in the Kratos code


@njit(cache=True, inline="always")
def neck_coble_min(a2, r_min, delta):
    """Coble neck (law ``coble_min``): ``a^2 = max(a^2, 2 R_min delta)``, non-decreasing."""
    g = 2.0 * r_min * delta
    if g > a2:
        a2 = g
    return a2


@njit(cache=True, inline="always")
def neck_kratos(r_min, delta):
    """Kratos neck (law ``kratos``): ``a = 1.43 sqrt(R^2 - (b/2)^2)``, ``b = 2 R_min - delta``, from
    the current overlap."""
    h = 0.5 * (2.0 * r_min - delta)
    g = r_min * r_min - h * h
    if g < 0.0:
        g = 0.0
    return KRATOS_NECK_FACTOR * KRATOS_NECK_FACTOR * g


@njit(cache=True, inline="always")
def neck_initial(law, r_eff, delta0):
    """Eq. 18, the neck at the start of sintering: ``a_0^2 = 2 r_eff delta_0`` (``paper``, the
    geometric intersection) or ``r_eff delta_0 / 2`` (``paper_half``)."""
    if law == LAW_PAPER_HALF:
        return 0.5 * r_eff * max(delta0, 0.0)
    return 2.0 * r_eff * max(delta0, 0.0)


@njit(cache=True, inline="always")
def neck_paper(a2, law, r_eff, delta, delta0):
    """Eqs. 18-19 integrated (laws ``paper``, ``paper_half``): ``a^2 = max(a^2, a_0^2 + 2 r_eff
    (delta - delta_0))``, non-decreasing."""
    g = neck_initial(law, r_eff, delta0) + 2.0 * r_eff * (delta - delta0)
    if g > a2:
        a2 = g
    return a2


@njit(cache=True, inline="always")
def neck_law(law, a2, delta, delta0, r_min, r_eff):
    """The uncapped neck ``a^2`` of the contact's law after an overlap ``delta`` (see the table above)."""
    if law == LAW_KRATOS:
        return neck_kratos(r_min, delta)
    if law == LAW_PAPER or law == LAW_PAPER_HALF:
        return neck_paper(a2, law, r_eff, delta, delta0)
    return neck_coble_min(a2, r_min, delta)


@njit(cache=True, inline="always")
def force_radius(law, r_min, r_eff):
    """``R_F`` of Eq. 17 and of ``a_max = R_F sin(Psi/2)`` (Eq. 20): ``r_eff`` for the paper's laws,
    ``min(r_i, r_j)`` for ``coble_min`` and ``kratos``."""
    if law == LAW_PAPER or law == LAW_PAPER_HALF:
        return r_eff
    return r_min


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


@njit(cache=True, inline="always")
def bonded_offset(model, N, r_eff, a, E_star, E, beta):
    """Inverse of :func:`bonded_elastic`: the elastic overlap ``delta_e`` at which the bond carries
    ``N`` (``cap = "stop"``: the offset ``delta_v = delta - delta_e`` keeps the force continuous)."""
    if model != HERTZ:
        return N / (4.0 * beta * E * r_eff)
    d_a = a * a / r_eff
    f_a = 2.0 * E_star * a * d_a
    if N <= f_a:
        return N / (2.0 * E_star * a)
    return ((N - f_a) / ((4.0 / 3.0) * E_star * math.sqrt(r_eff)) + d_a**1.5) ** (2.0 / 3.0)
