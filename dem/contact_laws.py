"""Contact laws of the Kelvin-Voigt compaction stage (SPEC 3.1), one small ``@njit`` function each.

Notation (SPEC 1): overlap ``delta = r_i + r_j - d >= 0`` in compression, normal force ``N > 0``
repulsive. ``r_eff = r_i r_j / (r_i + r_j)`` (Eq. 4), ``m_eff = m_i m_j / (m_i + m_j)``.
For a particle against a rigid wall ``r_eff = r_i``, ``m_eff = m_i`` and the rigid-limit moduli.

Model ids used by the kernels: ``LINEAR = 0`` (LM), ``HERTZ = 1`` (HM).

Every stiffness and force of these laws is written here once: the pair and wall kernels
(:mod:`dem.kernels`), the step limits (:mod:`dem.step_control`) and the tests call these
functions. The laws of the sintering stage (Maxwell, bonded) are in :mod:`dem.sintering`.
"""

from __future__ import annotations

import math

from numba import njit

LINEAR = 0
HERTZ = 1
ELASTIC_MODELS = {"linear": LINEAR, "hertz": HERTZ}


@njit(cache=True, error_model="numpy")
def linear_stiffness(r_eff, E, beta):
    """LM normal stiffness, Eq. 3 (SPEC 3.1): ``k_n = 4 beta E r_eff``.

    Parameters
    ----------
    r_eff : float
        Effective radius [m] (``r_i`` against a wall).
    E : float
        Young's modulus [Pa].
    beta : float
        Stiffness scaling of the linear model [-].

    Returns
    -------
    float
        ``k_n`` [N/m], independent of the overlap.
    """
    return 4.0 * beta * E * r_eff


@njit(cache=True, error_model="numpy")
def linear_normal(delta, r_eff, E, beta):
    """LM normal force, Eqs. 2-3 (SPEC 3.1): ``N_e = k_n delta``, ``k_n`` from
    :func:`linear_stiffness`.

    Parameters
    ----------
    delta : float
        Overlap [m]; valid for any ``delta >= 0`` (the caller skips ``delta <= 0``).
    r_eff, E, beta : float
        As in :func:`linear_stiffness` ([m], [Pa], [-]).

    Returns
    -------
    N_e : float
        Elastic normal force [N].
    k_n : float
        Normal stiffness [N/m].
    """
    k = linear_stiffness(r_eff, E, beta)
    return k * delta, k


@njit(cache=True, error_model="numpy")
def hertz_stiffness(delta, r_eff, E_star):
    """HM tangent normal stiffness, Eq. 7 (SPEC 3.1): ``k_n = dN_e/d delta = 2 E* sqrt(r_eff
    delta)``.

    Parameters
    ----------
    delta : float
        Overlap [m], ``>= 0``.
    r_eff : float
        Effective radius [m].
    E_star : float
        Effective modulus ``E*`` of Eq. 6 [Pa].

    Returns
    -------
    float
        ``k_n`` [N/m].
    """
    return 2.0 * E_star * math.sqrt(r_eff * delta)


@njit(cache=True, error_model="numpy")
def hertz_normal(delta, r_eff, E_star):
    """HM normal force, Eqs. 5 and 7 (SPEC 3.1): ``N_e = 4/3 E* sqrt(r_eff) delta^{3/2}``.

    Small-strain Hertz: meaningful for ``delta << r_eff``.

    Parameters
    ----------
    delta : float
        Overlap [m], ``>= 0``.
    r_eff : float
        Effective radius [m].
    E_star : float
        Effective modulus ``E*`` of Eq. 6 [Pa].

    Returns
    -------
    N_e : float
        Elastic normal force [N].
    k_n : float
        Tangent stiffness [N/m], :func:`hertz_stiffness`.
    """
    a = math.sqrt(r_eff * delta)
    return (4.0 / 3.0) * E_star * a * delta, hertz_stiffness(delta, r_eff, E_star)


@njit(cache=True, error_model="numpy")
def normal_stiffness_bound(model, overlap_ratio, r_eff, E_star, E, beta):
    """Normal stiffness at a given relative overlap ``delta / r_eff``, for the critical step (SPEC
    4).

    HM, Eq. 7 written on the relative overlap: ``k_n = 2 E* r_eff sqrt(delta / r_eff)``; LM, Eq. 3:
    ``k_n = 4 beta E r_eff`` (any overlap). With ``r_eff = 1`` it is the stiffness per unit
    effective radius, ``k_n / r_eff``.

    Parameters
    ----------
    model : int
        ``HERTZ`` or ``LINEAR``.
    overlap_ratio : float
        ``delta / r_eff`` [-], ``>= 0`` (HM only).
    r_eff : float
        Effective radius [m].
    E_star, E, beta : float
        ``E*`` [Pa] (HM), Young's modulus [Pa] and stiffness scaling [-] (LM).

    Returns
    -------
    float
        ``k_n`` [N/m].
    """
    if model == HERTZ:
        return 2.0 * E_star * r_eff * math.sqrt(overlap_ratio)
    return linear_stiffness(r_eff, E, beta)


@njit(cache=True, error_model="numpy")
def hertz_energy(delta, r_eff, E_star):
    """Elastic energy of a Hertz contact (SPEC 3.1, the integral of Eq. 5):
    ``U_e = 8/15 E* sqrt(r_eff) delta^{5/2}``.

    Parameters
    ----------
    delta, r_eff, E_star : float
        Overlap [m], effective radius [m], ``E*`` [Pa].

    Returns
    -------
    float
        ``U_e`` [J].
    """
    return (8.0 / 15.0) * E_star * math.sqrt(r_eff) * delta**2.5


@njit(cache=True, error_model="numpy")
def normal_elastic(model, delta, r_eff, E_star, E, beta):
    """The elastic normal law of the model (SPEC 3.1): :func:`hertz_normal` or
    :func:`linear_normal`.

    Parameters
    ----------
    model : int
        ``HERTZ`` or ``LINEAR``.
    delta, r_eff : float
        Overlap and effective radius [m].
    E_star, E, beta : float
        ``E*`` [Pa] (HM), Young's modulus [Pa] and stiffness scaling [-] (LM).

    Returns
    -------
    N_e : float
        Elastic normal force [N].
    k_n : float
        Tangent stiffness [N/m].
    U_e : float
        Elastic energy [J]: ``2/5 N_e delta`` (HM), ``1/2 N_e delta`` (LM).
    """
    if model == HERTZ:
        f, k = hertz_normal(delta, r_eff, E_star)
        return f, k, 0.4 * f * delta
    f, k = linear_normal(delta, r_eff, E, beta)
    return f, k, 0.5 * f * delta


@njit(cache=True, error_model="numpy")
def damping_coefficient(k_n, m_eff, xi):
    """Normal damping coefficient, Eq. 9 (SPEC 3.1): ``c_n = 2 xi sqrt(m_eff k_n)``.

    Parameters
    ----------
    k_n : float
        Normal stiffness [N/m].
    m_eff : float
        Effective mass [kg].
    xi : float
        Damping ratio [-] (1: critical).

    Returns
    -------
    float
        ``c_n`` [N s/m].
    """
    return 2.0 * xi * math.sqrt(m_eff * k_n)


@njit(cache=True, error_model="numpy")
def kelvin_voigt_normal(N_e, c_n, delta_dot):
    """Total normal force of a cohesionless Kelvin-Voigt contact (SPEC 3.1, Eqs. 8-9):
    ``N = max(N_e + c_n delta_dot, 0)`` (no tension).

    Parameters
    ----------
    N_e : float
        Elastic force [N].
    c_n : float
        :func:`damping_coefficient` [N s/m].
    delta_dot : float
        Approach rate of the overlap [m/s].

    Returns
    -------
    float
        ``N`` [N], ``>= 0``.
    """
    N = N_e + c_n * delta_dot
    return N if N > 0.0 else 0.0


@njit(cache=True, error_model="numpy")
def mindlin_tangential_stiffness(delta, r_eff, G_star):
    """Tangential stiffness, Eq. 11 (SPEC 3.1): ``k_t = 8 G* sqrt(r_eff delta)``
    (Mindlin-Deresiewicz,
    no slip).

    Parameters
    ----------
    delta, r_eff : float
        Overlap and effective radius [m].
    G_star : float
        Effective shear modulus ``G*`` [Pa].

    Returns
    -------
    float
        ``k_t`` [N/m].
    """
    return 8.0 * G_star * math.sqrt(r_eff * delta)


@njit(cache=True, error_model="numpy")
def mindlin_tangential_update(f0, f1, f2, n0, n1, n2, v0, v1, v2, k_t, dt, mu, N):
    """Incremental tangential force, Eqs. 10-12, on the stored force ``(f0, f1, f2)``.

    1. rotate the stored force into the current tangent plane (unit normal ``n``), keeping its
       magnitude;
    2. add ``-k_t v_t dt`` (``v_t`` the tangential velocity of the second body relative to the
       first);
    3. cap at the Coulomb limit ``|F_t| <= mu N``.

    Parameters
    ----------
    f0, f1, f2 : float
        Stored tangential force [N].
    n0, n1, n2 : float
        Unit contact normal [-].
    v0, v1, v2 : float
        Tangential relative velocity [m/s].
    k_t : float
        :func:`mindlin_tangential_stiffness` [N/m].
    dt : float
        Time step [s].
    mu : float
        Friction coefficient [-].
    N : float
        Normal force magnitude [N], >= 0.

    Returns
    -------
    f0, f1, f2 : float
        New tangential force [N].
    slid : bool
        Whether the Coulomb cap was reached.
    """
    # 1. the projection onto the tangent plane, rescaled to the old magnitude (one root: the
    #    ratio of the squared magnitudes)
    fn = f0 * n0 + f1 * n1 + f2 * n2
    old2 = f0 * f0 + f1 * f1 + f2 * f2
    f0 -= fn * n0
    f1 -= fn * n1
    f2 -= fn * n2
    new2 = f0 * f0 + f1 * f1 + f2 * f2
    if new2 > 0.0:
        s = math.sqrt(old2 / new2)
        f0 *= s
        f1 *= s
        f2 *= s
    # 2. the elastic increment
    kdt = k_t * dt
    f0 -= kdt * v0
    f1 -= kdt * v1
    f2 -= kdt * v2
    # 3. the Coulomb cap, compared on the squares (a root only when it acts)
    mag2 = f0 * f0 + f1 * f1 + f2 * f2
    cap = mu * N
    slid = False
    if mag2 > cap * cap:
        slid = True
        s = cap / math.sqrt(mag2)
        f0 *= s
        f1 *= s
        f2 *= s
    return f0, f1, f2, slid
