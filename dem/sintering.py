"""The Maxwell sintering contact (SPEC 3.3; paper Eqs. 13-20), one small ``@njit`` function each.

Per-contact state (columns of the contact history, after the three tangential-force columns):
``N_M`` Maxwell force, ``delta_v`` viscous (permanent) overlap, ``a^2`` neck radius squared, the
contact ``state`` and ``delta_0``, the overlap at which the contact started sintering (the start of
the neck of Eq. 18). States: 0 cohesionless Kelvin-Voigt, 1 sintering (Maxwell), 2 bonded after
sintering (Kelvin-Voigt on the elastic overlap ``delta - delta_v``, tension allowed), 3 at
equilibrium while sintering (``cap = "stop"``: the same elastic bond with offset ``delta_v``,
``F_s = 0``, no tangential force, no viscous approach; it becomes state 2 on cooling).

Sintering laws (``law``; SPEC 3.3). ``R_F`` is the radius in the driving force (Eq. 17) and in the
cap ``a_max = R_F sin(Psi/2)`` (Eq. 20); ``R_min = min(r_i, r_j)``, ``r_eff = r_i r_j / (r_i +
r_j)``.

===============  =======  ==========================================================================
law              R_F      neck
===============  =======  ==========================================================================
``coble_min``    R_min    Coble, ``a^2 = max(a^2, 2 R_min delta)``, non-decreasing: the default of
                          the first releases of this project, kept bit for bit.
``kratos``       R_min    the authors' later Kratos DEM code (``DEM_sintering_continuum_CL.cpp``):
                          ``a = 1.43 sqrt(R_min^2 - (b/2)^2)``, ``b = 2 R_min - delta`` (the centre
                          distance for equal spheres), from the *current* overlap (not a ratchet);
                          ``a^2 = 1.43^2 (R_min delta - delta^2/4)`` ~ Coble for small overlaps.
``paper``        r_eff    **The default.** Eqs. 17-20 as printed. Eq. 18 ("from simple geometrical
considerations",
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

- ``"creep"`` (**the default**; Table 2 rejects "stop" and does not separate "creep" from "none",
  docs/calibration.md): the neck is frozen at ``a_max``,
  ``F_s = 0``, the dashpot goes on at ``eta(a_max)``: under a load ``F`` the approach rate is
  ``F / eta(a_max)`` for ever.
- ``"stop"`` (SPEC 3.3 and the authors' code): the contact has reached equilibrium and becomes an
  elastic bonded contact (state 3) with offset ``delta_v``, set at the transition so that the
  elastic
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
from collections import namedtuple

from numba import njit

from .contact_laws import HERTZ, hertz_stiffness, linear_stiffness
from .layout import P_BETA, P_E, P_E_STAR

KV = 0
SINTERING = 1
BONDED = 2
EQUILIBRIUM = 3  # cap = "stop": elastic bond with offset while sintering

# history columns
H_FT = 0  # 0..2 tangential force
N_HIST_FT = 3  # the history without sintering: the tangential force only
H_NM = 3  # Maxwell force
H_DV = 4  # viscous overlap
H_A2 = 5  # neck radius squared
H_STATE = 6  # contact state
H_D0 = 7  # overlap at the start of sintering (delta_0 of Eq. 18)
N_HIST = 8

# slots of the sintering parameters ``sprm`` (set by Simulation.enable_sintering and the run loop)
S_ACTIVE = 0  # sintering on (T >= T_switch) this step
S_SWITCH_NOW = 1  # first step at the switch temperature
S_DEFF = 2  # D_eff(T), time scaling included
S_GAMMA = 3  # surface energy gamma_s
S_SIN_HALF = 4  # sin(Psi/2)
S_COS_HALF = 5  # cos(Psi/2)
S_LAW = 6  # LAW_* code
S_CAP = 7  # CAP_* code
S_SIGMA_T = 8  # tensile strength of bonds (0: unbreakable)
S_D0_GB = 9  # D0 delta Omega / k_B
S_DH_R = 10  # Delta H_gb / R
S_TIME_SCALING = 11
S_T_SWITCH = 12
S_SWITCHED = 13  # the switch has happened
S_RDOT = 14  # thermal growth rate r'/r of the radii
N_SPRM = 15

# sintering laws (S_LAW) and neck caps (S_CAP)
LAW_COBLE_MIN = 0
LAW_KRATOS = 1
LAW_PAPER = 2
LAW_PAPER_HALF = 3
LAWS = {
    "coble_min": LAW_COBLE_MIN,
    "kratos": LAW_KRATOS,
    "paper": LAW_PAPER,
    "paper_half": LAW_PAPER_HALF,
}
CAP_CREEP = 0
CAP_STOP = 1
CAP_NONE = 2
CAPS = {"creep": CAP_CREEP, "stop": CAP_STOP, "none": CAP_NONE}
DEFAULT_LAW = "paper"  # SPEC 3.3 [decision, revised]: the paper's law
# SPEC 3.3: Table 2 rejects "stop" and does not separate "creep" from "none" (docs/calibration.md)
DEFAULT_CAP = "creep"
KRATOS_NECK_FACTOR = 1.43  # a = 1.43 sqrt(R*^2 - (b/2)^2) in the Kratos code


@njit(cache=True, error_model="numpy")
def neck_coble_min(a2, r_min, delta):
    """Coble neck (law ``coble_min``, SPEC 3.3): ``a^2 = max(a^2, 2 R_min delta)``, non-decreasing.

    Parameters
    ----------
    a2 : float
        Neck radius squared so far [m^2].
    r_min : float
        ``min(r_i, r_j)`` [m].
    delta : float
        Overlap [m].

    Returns
    -------
    float
        New ``a^2`` [m^2].
    """
    g = 2.0 * r_min * delta
    if g > a2:
        a2 = g
    return a2


@njit(cache=True, error_model="numpy")
def neck_kratos(r_min, delta):
    """Kratos neck (law ``kratos``, SPEC 3.3): ``a = 1.43 sqrt(R^2 - (b/2)^2)``, ``b = 2 R_min -
    delta``,
    from the current overlap (0 for a gap).

    Parameters
    ----------
    r_min : float
        ``min(r_i, r_j)`` [m].
    delta : float
        Overlap [m].

    Returns
    -------
    float
        ``a^2`` [m^2].
    """
    h = 0.5 * (2.0 * r_min - delta)
    g = r_min * r_min - h * h
    if g < 0.0:
        g = 0.0
    return KRATOS_NECK_FACTOR * KRATOS_NECK_FACTOR * g


@njit(cache=True, error_model="numpy")
def neck_initial(law, r_eff, delta0):
    """The neck at the start of sintering, Eq. 18 (SPEC 3.3): ``a_0^2 = 2 r_eff delta_0``
    (``paper``,
    the geometric intersection) or ``r_eff delta_0 / 2`` (``paper_half``); 0 for ``delta_0 < 0``.

    Parameters
    ----------
    law : int
        ``LAW_PAPER`` or ``LAW_PAPER_HALF``.
    r_eff : float
        Effective radius [m].
    delta0 : float
        Overlap at the start of sintering [m].

    Returns
    -------
    float
        ``a_0^2`` [m^2].
    """
    if law == LAW_PAPER_HALF:
        return 0.5 * r_eff * max(delta0, 0.0)
    return 2.0 * r_eff * max(delta0, 0.0)


@njit(cache=True, error_model="numpy")
def neck_paper(a2, law, r_eff, delta, delta0):
    """Eqs. 18-19 integrated (laws ``paper``, ``paper_half``; SPEC 3.3):
    ``a^2 = max(a^2, a_0^2 + 2 r_eff (delta - delta_0))``, non-decreasing.

    Parameters
    ----------
    a2 : float
        Neck radius squared so far [m^2].
    law : int
        ``LAW_PAPER`` or ``LAW_PAPER_HALF`` (the reading of Eq. 18, :func:`neck_initial`).
    r_eff : float
        Effective radius [m].
    delta, delta0 : float
        Overlap now and at the start of sintering [m].

    Returns
    -------
    float
        New ``a^2`` [m^2].
    """
    g = neck_initial(law, r_eff, delta0) + 2.0 * r_eff * (delta - delta0)
    if g > a2:
        a2 = g
    return a2


@njit(cache=True, error_model="numpy")
def neck_law(law, a2, delta, delta0, r_min, r_eff):
    """The uncapped neck ``a^2`` of the contact's law after an overlap ``delta`` (the table of the
    module docstring; SPEC 3.3).

    Parameters
    ----------
    law : int
        ``LAW_*``.
    a2 : float
        Neck radius squared so far [m^2].
    delta, delta0 : float
        Overlap now and at the start of sintering [m].
    r_min, r_eff : float
        ``min(r_i, r_j)`` and the effective radius [m].

    Returns
    -------
    float
        ``a^2`` [m^2].
    """
    if law == LAW_KRATOS:
        return neck_kratos(r_min, delta)
    if law == LAW_PAPER or law == LAW_PAPER_HALF:
        return neck_paper(a2, law, r_eff, delta, delta0)
    return neck_coble_min(a2, r_min, delta)


@njit(cache=True, error_model="numpy")
def force_radius(law, r_min, r_eff):
    """``R_F`` of Eq. 17 and of ``a_max = R_F sin(Psi/2)`` (Eq. 20; SPEC 3.3): ``r_eff`` for the
    paper's laws, ``min(r_i, r_j)`` for ``coble_min`` and ``kratos``.

    Parameters
    ----------
    law : int
        ``LAW_*``.
    r_min, r_eff : float
        ``min(r_i, r_j)`` and the effective radius [m].

    Returns
    -------
    float
        ``R_F`` [m].
    """
    if law == LAW_PAPER or law == LAW_PAPER_HALF:
        return r_eff
    return r_min


@njit(cache=True, error_model="numpy")
def neck_cap_squared(r_star, sin_half):
    """Eq. 20, the largest neck (SPEC 3.3): ``a_max^2 = (R_F sin(Psi/2))^2``.

    Parameters
    ----------
    r_star : float
        ``R_F`` of :func:`force_radius` [m].
    sin_half : float
        ``sin(Psi/2)``, ``Psi`` the dihedral angle [-].

    Returns
    -------
    float
        ``a_max^2`` [m^2].
    """
    return (r_star * sin_half) ** 2


@njit(cache=True, error_model="numpy")
def sintering_force(a, r_star, gamma_s, sin_half, cos_half):
    """Sintering (driving) force, Eq. 17 (SPEC 3.3), as a positive (attractive) magnitude:
    ``F_s = pi gamma_s [4 R_F (1 - cos(Psi/2)) + a sin(Psi/2)]``.

    Parameters
    ----------
    a : float
        Neck radius [m].
    r_star : float
        ``R_F`` of :func:`force_radius` [m].
    gamma_s : float
        Surface energy [J/m^2].
    sin_half, cos_half : float
        ``sin(Psi/2)``, ``cos(Psi/2)`` [-].

    Returns
    -------
    float
        ``F_s`` [N], ``>= 0``.
    """
    return math.pi * gamma_s * (4.0 * r_star * (1.0 - cos_half) + a * sin_half)


@njit(cache=True, error_model="numpy")
def effective_diffusivity(T, d0_gb, dh_r, time_scaling):
    """Grain-boundary diffusion parameter of Eqs. 14-16 (SPEC 3.3, 4), time scaling included:
    ``D_eff = s_t D0 delta_gb Omega / (k_B T) exp(-Delta H_gb / (R T))``.

    Parameters
    ----------
    T : float
        Temperature [K].
    d0_gb : float
        ``D0 delta_gb Omega / k_B`` [m^5 K / (J s)] (slot ``S_D0_GB``).
    dh_r : float
        ``Delta H_gb / R`` [K] (slot ``S_DH_R``).
    time_scaling : float
        ``s_t`` [-] (SPEC 4).

    Returns
    -------
    float
        ``D_eff`` [m^5 / (J s)] = [m^4 / (Pa s)].
    """
    return time_scaling * d0_gb * math.exp(-dh_r / T) / T


@njit(cache=True, error_model="numpy")
def gb_viscosity(a, D_eff):
    """Viscosity of the neck, Eq. 14 (SPEC 3.3): ``eta = pi a^4 / (8 D_eff)``.

    Parameters
    ----------
    a : float
        Neck radius [m].
    D_eff : float
        :func:`effective_diffusivity` [m^4 / (Pa s)].

    Returns
    -------
    float
        ``eta`` [N s / m].
    """
    a2 = a * a
    return math.pi * a2 * a2 / (8.0 * D_eff)


@njit(cache=True, error_model="numpy")
def maxwell_stiffness(model, a, delta_e, delta, r_eff, E_star, E, beta):
    """Normal stiffness of the elastic spring of the Maxwell branch (SPEC 3.3, the decision on the
    bonded stiffness; paper Eq. 13 with ``k_n`` of Eqs. 3 and 7).

    HM: the neck as a flat punch of radius ``a`` or the Hertz tangent on the elastic overlap,
    whichever is stiffer, ``k_n = 2 E* max(a, sqrt(r_eff max(delta_e, 0)))``; without a neck and
    without elastic overlap (``k_n = 0``) the Hertz tangent on the total overlap,
    ``2 E* sqrt(r_eff max(delta, 1e-12 r_eff))``, so that ``k_n > 0``. LM: ``k_n = 4 beta E r_eff``.

    Parameters
    ----------
    model : int
        ``HERTZ`` or ``LINEAR``.
    a : float
        Neck radius [m].
    delta_e : float
        Elastic overlap ``delta - delta_v`` [m].
    delta : float
        Total overlap [m].
    r_eff : float
        Effective radius [m].
    E_star, E, beta : float
        ``E*`` [Pa], Young's modulus [Pa], stiffness scaling [-].

    Returns
    -------
    float
        ``k_n`` [N/m], ``> 0``.
    """
    if model == HERTZ:
        kn = 2.0 * E_star * max(a, math.sqrt(r_eff * max(delta_e, 0.0)))
        if kn <= 0.0:
            kn = hertz_stiffness(max(delta, 1e-12 * r_eff), r_eff, E_star)
        return kn
    return linear_stiffness(r_eff, E, beta)


@njit(cache=True, error_model="numpy")
def maxwell_update(N_M, delta_dot, k_n, eta, dt):
    """Maxwell branch force over one step, Eq. 13 (SPEC 3.3): the exact solution of
    ``dN_M/dt = k_n (delta_dot - N_M / eta)`` for a constant ``delta_dot`` over ``dt``,
    ``N_M e^{-x} + eta delta_dot (1 - e^{-x})`` with ``x = dt k_n / eta``.

    ``eta = 0`` (no neck yet) gives ``N_M = 0``: the branch is a free slider.

    Parameters
    ----------
    N_M : float
        Maxwell force at the start of the step [N].
    delta_dot : float
        Approach rate of the overlap [m/s].
    k_n : float
        :func:`maxwell_stiffness` [N/m].
    eta : float
        :func:`gb_viscosity` [N s/m].
    dt : float
        Time step [s].

    Returns
    -------
    float
        ``N_M`` at the end of the step [N].
    """
    if eta <= 0.0:
        return 0.0
    x = dt * k_n / eta
    if x > 700.0:
        return eta * delta_dot
    e = math.exp(-x)
    return N_M * e + eta * delta_dot * (1.0 - e)


@njit(cache=True, error_model="numpy")
def maxwell_viscous_increment(delta_dot, dt, N_M, N_M_old, k_n):
    """Growth of the viscous (permanent) overlap over one step (SPEC 3.3): the approach not taken
    by the spring, ``d delta_v = delta_dot dt - (N_M - N_M_old) / k_n``.

    Parameters
    ----------
    delta_dot : float
        Approach rate [m/s].
    dt : float
        Time step [s].
    N_M, N_M_old : float
        Maxwell force after and before the step [N].
    k_n : float
        :func:`maxwell_stiffness` [N/m].

    Returns
    -------
    float
        ``d delta_v`` [m].
    """
    return delta_dot * dt - (N_M - N_M_old) / k_n


@njit(cache=True, error_model="numpy")
def maxwell_normal_force(N_M, N_M_old, F_s, c_n, k_n, dt):
    """Total normal force of a sintering contact (SPEC 3.3, Eqs. 13 and 17): the Maxwell force less
    the sintering force, damped on the elastic part of the approach,
    ``N = N_M - F_s + c_n (N_M - N_M_old) / (k_n dt)``.

    Parameters
    ----------
    N_M, N_M_old : float
        Maxwell force after and before the step [N].
    F_s : float
        :func:`sintering_force` [N] (0 at the neck cap).
    c_n : float
        Damping coefficient, Eq. 9 [N s/m].
    k_n : float
        :func:`maxwell_stiffness` [N/m].
    dt : float
        Time step [s].

    Returns
    -------
    float
        ``N`` [N], repulsive positive (may be negative: the neck pulls).
    """
    return N_M - F_s + c_n * (N_M - N_M_old) / (k_n * dt)


@njit(cache=True, error_model="numpy")
def bonded_elastic(model, delta_e, r_eff, a, E_star, E, beta):
    """Elastic force and tangent of a bonded contact (SPEC 3.3, the decision on the bonded
    stiffness) on the elastic overlap ``delta_e`` (may be < 0: tension).

    LM: ``k delta_e`` with ``k = 4 beta E r_eff`` (Eq. 3). HM: flat punch of the neck radius ``a``
    below ``delta_a = a^2 / r_eff`` (``2 E* a delta_e``), Hertz above
    (``2 E* a delta_a + 4/3 E* sqrt(r_eff) (delta_e^{3/2} - delta_a^{3/2})``), continuous in force
    and stiffness.

    Parameters
    ----------
    model : int
        ``HERTZ`` or ``LINEAR``.
    delta_e : float
        Elastic overlap ``delta - delta_v`` [m].
    r_eff : float
        Effective radius [m].
    a : float
        Neck radius [m], ``> 0`` for HM.
    E_star, E, beta : float
        ``E*`` [Pa], Young's modulus [Pa], stiffness scaling [-].

    Returns
    -------
    N_e : float
        Elastic normal force [N].
    k_n : float
        Tangent stiffness [N/m].
    """
    if model != HERTZ:
        k = linear_stiffness(r_eff, E, beta)
        return k * delta_e, k
    d_a = a * a / r_eff
    if delta_e <= d_a:
        k = 2.0 * E_star * a
        return k * delta_e, k
    sq = math.sqrt(r_eff)
    f = 2.0 * E_star * a * d_a + (4.0 / 3.0) * E_star * sq * (delta_e**1.5 - d_a**1.5)
    return f, 2.0 * E_star * sq * math.sqrt(delta_e)


@njit(cache=True, error_model="numpy")
def bonded_normal_force(N_e, c_n, delta_dot):
    """Total normal force of a bonded contact (SPEC 3.3): Kelvin-Voigt on the elastic overlap,
    tension allowed, ``N = N_e + c_n delta_dot``.

    Parameters
    ----------
    N_e : float
        :func:`bonded_elastic` force [N].
    c_n : float
        Damping coefficient, Eq. 9 [N s/m].
    delta_dot : float
        Approach rate [m/s].

    Returns
    -------
    float
        ``N`` [N], repulsive positive.
    """
    return N_e + c_n * delta_dot


@njit(cache=True, error_model="numpy")
def bond_broken(N, a, sigma_t):
    """Whether a bond fails in tension (SPEC 3.3): ``sigma_t > 0`` and ``N < -sigma_t pi a^2``.

    Parameters
    ----------
    N : float
        Normal force [N], repulsive positive.
    a : float
        Neck radius [m].
    sigma_t : float
        Tensile strength [Pa]; 0 makes bonds unbreakable.

    Returns
    -------
    bool
    """
    return sigma_t > 0.0 and N < -sigma_t * math.pi * a * a


@njit(cache=True, error_model="numpy")
def bonded_offset(model, N, r_eff, a, E_star, E, beta):
    """Inverse of :func:`bonded_elastic`: the elastic overlap ``delta_e`` at which the bond carries
    ``N`` (``cap = "stop"``: the offset ``delta_v = delta - delta_e`` keeps the force continuous).

    Parameters
    ----------
    model, r_eff, a, E_star, E, beta
        As in :func:`bonded_elastic`.
    N : float
        Elastic normal force [N].

    Returns
    -------
    float
        ``delta_e`` [m].
    """
    if model != HERTZ:
        return N / linear_stiffness(r_eff, E, beta)
    d_a = a * a / r_eff
    f_a = 2.0 * E_star * a * d_a
    if N <= f_a:
        return N / (2.0 * E_star * a)
    return ((N - f_a) / ((4.0 / 3.0) * E_star * math.sqrt(r_eff)) + d_a**1.5) ** (2.0 / 3.0)


# ------------------------------------------------------------------------------------------------
# the Maxwell contact's step: the laws above composed on a contact's history row, taken by both the
# explicit kernel (dem.kernels.sinter_pairs) and the implicit integrator (dem.quasistatic)
# ------------------------------------------------------------------------------------------------
MaxwellParams = namedtuple(
    "MaxwellParams",
    ["model", "law", "cap", "E_star", "E", "beta", "D_eff", "gamma_s", "sin_h", "cos_h"],
)
MaxwellParams.__doc__ = """The parameters of a Maxwell contact's step (:func:`maxwell_params`).

model : int
    ``LINEAR`` or ``HERTZ`` (:mod:`dem.contact_laws`).
law, cap : int
    ``LAW_*`` and ``CAP_*``.
E_star, E, beta : float
    Contact moduli [Pa] and the linear model's stiffness scaling [-] (``dem.layout.P_*``).
D_eff : float
    Effective grain-boundary diffusivity of :func:`gb_viscosity` [m^6/(J s)] (slot ``S_DEFF``).
gamma_s, sin_h, cos_h : float
    Surface energy [J/m^2], ``sin(Psi/2)``, ``cos(Psi/2)``.
"""


@njit(cache=True, error_model="numpy", inline="always")
def maxwell_params(model, prm, sprm):
    """The :class:`MaxwellParams` of the contact-law parameters ``prm`` (``dem.layout.P_*``) and
    the sintering parameters ``sprm`` (``S_*``; ``S_DEFF`` as set for the step)."""
    return MaxwellParams(
        model,
        int(sprm[S_LAW]),
        int(sprm[S_CAP]),
        prm[P_E_STAR],
        prm[P_E],
        prm[P_BETA],
        sprm[S_DEFF],
        sprm[S_GAMMA],
        sprm[S_SIN_HALF],
        sprm[S_COS_HALF],
    )


@njit(cache=True, error_model="numpy", inline="always")
def neck_limits(law, r_min, r_eff, sin_half):
    """``R_F`` (:func:`force_radius`, Eq. 17) and the cap ``a_max^2`` (:func:`neck_cap_squared`,
    Eq. 20) of a pair [m, m^2]."""
    r_star = force_radius(law, r_min, r_eff)
    return r_star, neck_cap_squared(r_star, sin_half)


@njit(cache=True, error_model="numpy", inline="always")
def capped_neck(cap, a2, a_max2):
    """The neck ``a^2`` of the law held at the cap ``a_max^2`` (Eq. 20) unless ``cap`` is
    ``CAP_NONE`` (module docstring) [m^2]."""
    if cap != CAP_NONE and a2 > a_max2:
        return a_max2
    return a2


@njit(cache=True, error_model="numpy", inline="always")
def begin_sintering(delta, N_M, law, cap, r_min, r_eff, a_max2):
    """A contact becomes a Maxwell contact (SPEC 3.3, state ``SINTERING``): its history
    ``(N_M, delta_v, delta_0, a^2)`` [N, m, m, m^2]. ``N_M`` is carried over (the elastic force at
    the switch, force continuity; 0 for a contact that closes while sintering), ``delta_v = 0``,
    ``delta_0 = delta`` and the neck is that of its law at the overlap ``delta`` (Eq. 18), held at
    the cap ``a_max^2`` unless ``cap`` is ``CAP_NONE``.

    A pure function of scalars, inlined: the callers read and write the history row (an array
    passed to an inlined function costs a reference count per call)."""
    a2_0 = neck_law(law, 0.0, delta, delta, r_min, r_eff)
    return N_M, 0.0, delta, a2_0 if (cap == CAP_NONE or a2_0 <= a_max2) else a_max2


@njit(cache=True, error_model="numpy", inline="always")
def maxwell_coefficients(mp, a2, delta, delta_v, r_eff, r_star, a_max2):
    """``k_n`` (:func:`maxwell_stiffness`), ``eta`` (:func:`gb_viscosity`, Eq. 14) and ``F_s``
    (:func:`sintering_force`, Eq. 17; 0 at the cap) of a Maxwell contact with the neck ``a^2``
    [m^2] at the overlap ``delta`` [m], its viscous part ``delta_v`` [m]; ``mp`` the
    :class:`MaxwellParams`. Returns ``(a, k_n, eta, F_s)`` [m, N/m, N s/m, N]."""
    a = math.sqrt(a2)
    kn = maxwell_stiffness(mp.model, a, delta - delta_v, delta, r_eff, mp.E_star, mp.E, mp.beta)
    eta = gb_viscosity(a, mp.D_eff)
    Fs = 0.0 if a2 >= a_max2 else sintering_force(a, r_star, mp.gamma_s, mp.sin_h, mp.cos_h)
    return a, kn, eta, Fs


@njit(cache=True, error_model="numpy", inline="always")
def maxwell_step(
    a2_old, delta0, delta_v, NM_old, delta, delta_end, delta_dot, dt, theta, r_min, r_eff, mp
):
    """Advance a Maxwell (sintering) contact over one step (SPEC 3.3, Eqs. 13-20).

    1. The neck: the law's ``a^2`` at the overlap ``delta_end`` (:func:`neck_law`), held at the
       cap (:func:`capped_neck`).
    2. The neck of the step ``a^2_s``: the end neck (``theta`` ``None``, the explicit step) or
       ``a^2_old + theta (a^2 - a^2_old)`` (the implicit one: ``theta = 1/2`` the middle).
    3. ``k_n``, ``eta``, ``F_s`` at ``a^2_s`` (:func:`maxwell_coefficients`), the exact update of
       ``N_M`` (:func:`maxwell_update`, Eq. 13) and of the viscous overlap
       (:func:`maxwell_viscous_increment`).
    4. ``cap = "stop"`` and the neck at the cap: the contact becomes the elastic bond (state
       ``EQUILIBRIUM``) with the offset ``delta_v = delta_end - delta_e(N_M)``
       (:func:`bonded_offset`: force continuity).

    A pure function of scalars, inlined into both integrators: the callers read the contact's
    history row (columns ``H_A2, H_D0, H_DV, H_NM``) and store the new one
    (:func:`store_maxwell`).

    Parameters
    ----------
    a2_old, delta0, delta_v, NM_old : float
        The contact's history at the start of the step: neck ``a^2`` [m^2], overlap at the start
        of sintering [m], viscous overlap [m], Maxwell force [N].
    delta, delta_end : float
        Overlap at the start of the step (the stiffness's) and the one the neck follows (the end
        of the step in the implicit step; ``delta`` in the explicit one) [m].
    delta_dot : float
        Approach rate of the overlap, the thermal growth of the radii included (a free thermal
        expansion leaves the dashpot unloaded, SPEC 3.2) [m/s].
    dt : float
        Time step [s].
    theta : float or None
        Where in the step the neck is taken (2.); ``None`` compiles the end neck.
    r_min, r_eff : float
        ``min(r_i, r_j)`` and the effective radius [m].
    mp : MaxwellParams
        The law's parameters.

    Returns
    -------
    a2, NM, delta_v, equilibrium : float, float, float, bool
        The new history: neck [m^2], Maxwell force [N], viscous overlap [m], and whether the
        contact became the equilibrium bond (4.).
    kn, Fs : float
        The stiffness [N/m] and the sintering force [N] of the step.
    """
    r_star, a_max2 = neck_limits(mp.law, r_min, r_eff, mp.sin_h)
    a2 = capped_neck(mp.cap, neck_law(mp.law, a2_old, delta_end, delta0, r_min, r_eff), a_max2)
    a2s = a2
    if theta is not None:
        a2s = a2_old + theta * (a2 - a2_old)
    a, kn, eta, Fs = maxwell_coefficients(mp, a2s, delta, delta_v, r_eff, r_star, a_max2)
    NM = maxwell_update(NM_old, delta_dot, kn, eta, dt)
    dv = delta_v + maxwell_viscous_increment(delta_dot, dt, NM, NM_old, kn)
    equilibrium = mp.cap == CAP_STOP and a2 >= a_max2
    if equilibrium:
        # equilibrium neck: an elastic bond from the next step on, its offset set so that it
        # carries the Maxwell force (force continuity)
        a_end = math.sqrt(a2)
        dv = delta_end - bonded_offset(mp.model, NM, r_eff, a_end, mp.E_star, mp.E, mp.beta)
    return a2, NM, dv, equilibrium, kn, Fs


@njit(cache=True, error_model="numpy")
def store_maxwell(hist, c, a2, NM, delta_v, equilibrium):
    """Store a Maxwell contact's new history (:func:`maxwell_step`) in row ``c`` of ``hist``; the
    equilibrium bond (``cap = "stop"``) also gets its state ``EQUILIBRIUM``."""
    hist[c, H_A2] = a2
    hist[c, H_NM] = NM
    hist[c, H_DV] = delta_v
    if equilibrium:
        hist[c, H_STATE] = float(EQUILIBRIUM)


@njit(cache=True, error_model="numpy")
def store_sintering_start(hist, c, NM, delta_v, delta0, a2):
    """Store the history of a contact that becomes a Maxwell contact (:func:`begin_sintering`) in
    row ``c`` of ``hist``, state ``SINTERING``."""
    hist[c, H_NM] = NM
    hist[c, H_DV] = delta_v
    hist[c, H_D0] = delta0
    hist[c, H_A2] = a2
    hist[c, H_STATE] = float(SINTERING)
