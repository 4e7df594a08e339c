"""Numba kernels: contact forces (particle-particle, particle-wall) and leap-frog integration.

Structure of arrays throughout, grouped into the named structures of :mod:`dem.layout`
(``Particles``, ``Cell``, ``Pairs``, ``Walls``, ``Laws``, ``Scratch``); no Python objects inside the
loops. The laws themselves are the functions of :mod:`dem.contact_laws` and :mod:`dem.sintering`;
the kernels only evaluate them per contact. Optional physics is
specialised at compile time by passing ``None``: ``ft=None`` (and ``wall_ft=None``) compiles
no tangential/friction path, ``omega=None`` no rotation. numba prunes the dead branches for a
``None`` argument, so a frictionless scene runs a kernel without friction code. The same way
``advance(..., parallel=None)`` compiles a variant whose pair and particle loops are plain loops
(for calls on one thread, such as the workers of a sweep: numba's parallel passes took about
half of the compilation time; its pairs add their forces to the particles as they go), and
``parallel=PARALLEL`` one whose loops run in blocks on numba's threads (the pairs store their
forces, which a second pass gathers per particle). Both add the same terms in the same order and
give the same bits.

Conventions: ``l = x_j - x_i`` (minimum image), ``n = l/|l|``; the force ``F`` is the force on
``j`` (on the wall, for wall contacts), ``-F`` acts on ``i``. The Love-Weber sum
``S = sum_c f (x) l`` is accumulated with the force on the body at the branch start, so that
``sigma = S / V`` is tension-positive (SPEC 1, 7).

Periodic cells use fluctuating velocities ``v' = v - L x`` (``L`` the macroscopic velocity
gradient); the affine part of the relative velocity of a pair is ``L l``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import sintering as SN
from .contact_laws import (
    damping_coefficient,
    kelvin_voigt_normal,
    mindlin_tangential_stiffness,
    mindlin_tangential_update,
    normal_elastic,
)
from .neighbors import inv3
from .pair_geometry import (
    affine_velocity,
    branch_vector,
    contact_frame,
    effective_mass,
    pair_distance,
    pair_geometry,
    quotient_normal,
    spin_velocity,
    velocity_difference,
)
from .sintering import (
    begin_sintering,
    bond_broken,
    bonded_elastic,
    bonded_normal_force,
    effective_diffusivity,
    maxwell_normal_force,
    maxwell_params,
    maxwell_step,
    neck_limits,
)

# wall kinds
PLANE = 0
CYLINDER = 1

#: pass as ``parallel`` to :func:`advance` for its variant on numba's threads (``None``: plain
#: loops)
PARALLEL = np.zeros(1)

# return codes of advance()
DONE = 0
REBUILD = 1
NAN = 2
RUNAWAY = 3

# the slots of the packed arrays (dem.layout), importable from here as before
from .layout import (  # noqa: E402
    CS_ACTIVE,
    CS_ALPHA,
    CS_BAND,
    CS_FILT,
    CS_INT,
    CS_MASK,
    CS_NSUM,
    CS_RATE,
    CS_RAW,  # noqa: F401
    CS_SUM,
    CS_TARGET,
    CS_TAUI,
    D_DMAX,
    D_EEL,
    D_KE,
    D_KM,
    D_NC,
    D_NW,
    D_SERVO_P,
    D_SERVO_T,
    D_SLIDE,
    N_CSERVO,  # noqa: F401 - re-exported (K.N_CSERVO)
    N_DIAG,
    P_BETA,
    P_E,
    P_E_STAR,
    P_E_STAR_WALL,
    P_G_STAR,
    P_G_STAR_WALL,
    P_MU,
    P_XI,
    SV_ALPHA,
    SV_AREA,
    SV_BAND,
    SV_P_END,
    SV_P_START,
    SV_T_END,
    SV_T_START,
    SV_V_MAX,
    SV_WALL,
    TH_ALPHA,
    TH_RATE,
    TH_T0,
    TH_TA,
    TH_TIME_A,
    WF_NORMAL,
)
from .sintering import (  # noqa: E402
    BONDED,
    EQUILIBRIUM,
    H_A2,
    H_D0,
    H_DV,
    H_FT,
    H_NM,
    H_STATE,
    KV,
    SINTERING,
)

# The kernels take the structures of dem.layout and read their fields one assignment per line
# (``pos = particles.pos``): numba 0.68's parallel pass miscompiled a tuple-unpack of several array
# fields (``pi, pj, ..., kmc = pairs.pi, pairs.pj, ..., pairs.kmc``): the last array was not
# written.

# No fast-math in the pair kernels (docs/reproducibility.md): the former flags
# {"nsz", "arcp", "contract", "afn", "reassoc"} bought nothing (benchmarks/fastmath.py, N = 2000,
# one thread: strict / fast-math time 0.98 with friction, 0.96 sintering; the same positions to
# the bit after 1000 steps), while "reassoc" and "contract" (FMA) let the rounding, and so a
# chaotic packing's trajectory, depend on the compiler and the CPU.
FASTMATH = False

# numpy's error model in the per-pair and per-particle functions and the laws they call
# (``error_model="numpy"``): a division by zero gives inf or NaN, which advance() reports as NAN
# (the
# run stops with its last good state saved) instead of raising ZeroDivisionError from inside the
# step. numba's parallel loops always had it; the plain-loop variant and the laws, no longer inlined
# into the parallel loops, declare it (seen: tests/test_dem_failures.py's blow-up raised
# ZeroDivisionError without it). It changes nothing for a divisor other than zero.


@njit(cache=True)
def has_affine_rate(L):
    """Whether the cell deforms (``L != 0``): the pair kernels then add the affine relative
    velocity ``L l`` (otherwise it is zero and skipped)."""
    for a in range(3):
        for b in range(3):
            if L[a, b] != 0.0:
                return True
    return False


@njit(cache=True, error_model="numpy")
def tangential_step(f0, f1, f2, g, v0, v1, v2, vn, kt, dt, mu, N):
    """The Mindlin tangential force (SPEC 3.1, :func:`dem.contact_laws.mindlin_tangential_update`)
    of a pair with geometry ``g`` after one step of the sliding velocity ``v - vn n``, from the
    force ``f`` [N], with the stiffness ``kt`` [N/m], the Coulomb limit ``mu N`` [N]. Returns the
    new force and whether it slid."""
    return mindlin_tangential_update(
        f0,
        f1,
        f2,
        g.n0,
        g.n1,
        g.n2,
        v0 - vn * g.n0,
        v1 - vn * g.n1,
        v2 - vn * g.n2,
        kt,
        dt,
        mu,
        N,
    )


@njit(cache=True, error_model="numpy")
def clear_pair(Fc, Tc, kmc, c, i, j, omega, acc, tacc, torques):
    """A listed pair out of contact: no force (``Fc``, ``kmc`` zero; with ``torques``, rotation and
    no ``acc``, zero ``Tc``) and, for the plain loops, its zero terms added to ``acc``, ``tacc`` in
    their place (:func:`scatter_pair`). ``Fc``, ``Tc``, ``kmc``: the fields of ``pairs`` (the
    arrays, not the structure: a field read per pair costs a reference count)."""
    Fc[c, 0] = 0.0
    Fc[c, 1] = 0.0
    Fc[c, 2] = 0.0
    kmc[c] = 0.0
    if torques and omega is not None and acc is None:
        for a in range(6):
            Tc[c, a] = 0.0
    if acc is not None:
        scatter_pair(acc, tacc, omega, i, j, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@njit(cache=True, error_model="numpy")
def store_pair(Fc, Tc, kmc, c, i, j, g, N, t0, t1, t2, km, omega, ft, acc, tacc, torques):
    """The force ``F = N n + t`` on ``j`` of a pair in contact (``-F`` on ``i``; the tangential
    force ``t`` only with friction, ``ft`` not ``None``) and, with rotation, the torques of ``t``
    on ``i``, ``(r_i,c n) x (-F)``, and on ``j``, ``(-r_j,c n) x F``: stored in ``Fc``, ``Tc``
    (without ``acc``), ``k_n / m_eff = km`` in ``kmc`` (the arrays of ``pairs``); the plain loops
    add them to ``acc``, ``tacc`` (:func:`scatter_pair`). Without friction, ``torques`` zeroes
    ``Tc`` (the sintering kernel's contacts carry no moment)."""
    F0 = N * g.n0
    F1 = N * g.n1
    F2 = N * g.n2
    tx = 0.0
    ty = 0.0
    tz = 0.0
    if ft is not None:
        F0 += t0
        F1 += t1
        F2 += t2
        if omega is not None:
            # only F_t contributes to the torques
            tx = g.n1 * t2 - g.n2 * t1
            ty = g.n2 * t0 - g.n0 * t2
            tz = g.n0 * t1 - g.n1 * t0
            if acc is None:
                Tc[c, 0] = -g.ri_c * tx
                Tc[c, 1] = -g.ri_c * ty
                Tc[c, 2] = -g.ri_c * tz
                Tc[c, 3] = -g.rj_c * tx
                Tc[c, 4] = -g.rj_c * ty
                Tc[c, 5] = -g.rj_c * tz
    elif torques and omega is not None and acc is None:
        for a in range(6):
            Tc[c, a] = 0.0
    Fc[c, 0] = F0
    Fc[c, 1] = F1
    Fc[c, 2] = F2
    kmc[c] = km
    if acc is not None:
        if ft is not None:
            ri_c = g.ri_c
            rj_c = g.rj_c
            scatter_pair(
                acc,
                tacc,
                omega,
                i,
                j,
                F0,
                F1,
                F2,
                -ri_c * tx,
                -ri_c * ty,
                -ri_c * tz,
                -rj_c * tx,
                -rj_c * ty,
                -rj_c * tz,
            )
        else:
            scatter_pair(acc, tacc, omega, i, j, F0, F1, F2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def kv_pairs(lo, hi, particles, cell, pairs, laws, dt, omega, ft, acc, tacc):
    """Kelvin-Voigt contact forces (SPEC 3.1) of the listed pairs ``lo .. hi - 1`` (without ``acc``
    each pair writes only its own slots, so any split of the pairs gives the same bits).

    Parameters
    ----------
    lo, hi : int
        The range of pairs.
    particles, cell, pairs, laws : dem.layout.Particles, Cell, Pairs, Laws
        The kernel state; ``pairs.Fc[c]`` gets the force on ``j`` [N], ``pairs.Tc[c]`` the torques
        on ``i`` (0:3) and ``j`` (3:6) [N m], ``pairs.kmc[c]`` ``k_n / m_eff`` [1/s^2] (0 for a pair
        not in contact).
    dt : float
        Time step [s].
    omega : (N, 3) float or None
        Spins [1/s]; ``None`` compiles no rotation.
    ft : (M, 3) float or None
        Tangential force history [N], updated; ``None`` compiles no friction.
    acc, tacc : (N, 3) float or None
        ``None`` (the parallel variant): the forces and torques stay in ``pairs.Fc`` and
        ``pairs.Tc`` for :func:`integrate_particles` to gather. Arrays (the plain-loop variant):
        each pair also adds its force to ``acc`` (``-F`` to ``i``, ``F`` to ``j``) and, with
        rotation, its torques to ``tacc`` (:func:`scatter_pair`); ``pairs.Tc`` is then not written.
    """
    pos = particles.pos
    vel = particles.vel
    radius = particles.radius
    mass = particles.mass
    H = cell.H
    L = cell.L
    pi = pairs.pi
    pj = pairs.pj
    shift = pairs.shift
    Fc = pairs.Fc
    Tc = pairs.Tc
    kmc = pairs.kmc
    model = laws.model
    prm = laws.prm
    E_star, G_star, E, beta, xi, mu = (
        prm[P_E_STAR],
        prm[P_G_STAR],
        prm[P_E],
        prm[P_BETA],
        prm[P_XI],
        prm[P_MU],
    )
    affine = has_affine_rate(L)
    for c in range(lo, hi):
        i = pi[c]
        j = pj[c]
        l0, l1, l2, d2, rs = pair_distance(pos, radius, H, shift, c, i, j)
        if d2 >= rs * rs:  # out of contact (the test on the squared distance)
            if ft is not None:
                ft[c, 0] = 0.0
                ft[c, 1] = 0.0
                ft[c, 2] = 0.0
            clear_pair(Fc, Tc, kmc, c, i, j, omega, acc, tacc, ft is not None)
            continue
        g = contact_frame(radius, i, j, l0, l1, l2, d2, math.sqrt(d2), rs)
        m_eff = effective_mass(mass, i, j)
        v0, v1, v2 = velocity_difference(vel, i, j)
        if affine:
            v0, v1, v2 = affine_velocity(v0, v1, v2, L, g.l0, g.l1, g.l2)
        if omega is not None:
            v0, v1, v2 = spin_velocity(v0, v1, v2, omega, i, j, g.n0, g.n1, g.n2, g.ri_c, g.rj_c)
        vn = v0 * g.n0 + v1 * g.n1 + v2 * g.n2
        Ne, kn, Ue = normal_elastic(model, g.delta, g.r_eff, E_star, E, beta)
        cn = damping_coefficient(kn, m_eff, xi)
        N = kelvin_voigt_normal(Ne, cn, -vn)
        t0 = 0.0
        t1 = 0.0
        t2 = 0.0
        if ft is not None:
            kt = mindlin_tangential_stiffness(g.delta, g.r_eff, G_star)
            t0, t1, t2, slid = tangential_step(
                ft[c, 0], ft[c, 1], ft[c, 2], g, v0, v1, v2, vn, kt, dt, mu, N
            )
            ft[c, 0] = t0
            ft[c, 1] = t1
            ft[c, 2] = t2
        store_pair(Fc, Tc, kmc, c, i, j, g, N, t0, t1, t2, kn / m_eff, omega, ft, acc, tacc, False)


@njit(cache=True, error_model="numpy")
def scatter_pair(acc, tacc, omega, i, j, F0, F1, F2, ti0, ti1, ti2, tj0, tj1, tj2):
    """Add a pair's force (``-F`` on ``i``, ``F`` on ``j``) to ``acc`` and its torques to ``tacc``
    (only with rotation, ``omega`` not ``None``).

    Called for every listed pair in increasing pair index, contacts or not, this adds to each
    particle the terms :func:`integrate_particles` would gather from ``pairs.Fc`` and ``pairs.Tc``
    in the same order (its adjacency lists are in increasing pair index, the first particle's
    entry first), so both give the same bits; the plain loops save the second pass over the
    pairs (measured in ``benchmarks/dem_throughput.py``).
    """
    acc[i, 0] -= F0
    acc[i, 1] -= F1
    acc[i, 2] -= F2
    acc[j, 0] += F0
    acc[j, 1] += F1
    acc[j, 2] += F2
    if omega is not None:
        tacc[i, 0] += ti0
        tacc[i, 1] += ti1
        tacc[i, 2] += ti2
        tacc[j, 0] += tj0
        tacc[j, 1] += tj1
        tacc[j, 2] += tj2


@njit(cache=True, error_model="numpy", inline="always")
def sinter_transition(state, active, switch_now, g, a_max2, mp, NM, dv, d0, a2):
    """The state transitions of SPEC 3.3 at the start of a pair's step (states in
    :mod:`dem.sintering`), on the pair's history ``N_M, delta_v, delta_0, a^2`` [N, m, m, m^2].

    While sintering is on (``active``) a Kelvin-Voigt contact becomes a Maxwell contact
    (:func:`dem.sintering.begin_sintering`; at the first step at the switch temperature,
    ``switch_now``, it keeps its elastic force: force continuity), a re-heated bonded contact
    returns to the Maxwell law with its elastic force; after sintering a Maxwell contact and an
    equilibrium bond (``cap = "stop"``) become bonded (friction on again). Returns the new
    ``(state, N_M, delta_v, delta_0, a^2)``."""
    if active and state == KV:
        N_M = 0.0
        if switch_now:
            Ne0, kn0, Ue0 = normal_elastic(mp.model, g.delta, g.r_eff, mp.E_star, mp.E, mp.beta)
            N_M = Ne0
        NM, dv, d0, a2 = begin_sintering(g.delta, N_M, mp.law, mp.cap, g.r_min, g.r_eff, a_max2)
        state = SINTERING
    elif active and state == BONDED:
        a_ = math.sqrt(a2)
        Neb, knb = bonded_elastic(mp.model, g.delta - dv, g.r_eff, a_, mp.E_star, mp.E, mp.beta)
        NM = Neb
        state = SINTERING
    elif (not active) and state == SINTERING:
        state = BONDED
    elif (not active) and state == EQUILIBRIUM:
        state = BONDED
    return state, NM, dv, d0, a2


@njit(cache=True, error_model="numpy", inline="always")
def sinter_normal_force(state, g, delta_dot, m_eff, dt, xi, sigma_t, mp, NM, dv, d0, a2):
    """The normal force of a pair in the state ``state`` (after :func:`sinter_transition`), with
    its history ``N_M, delta_v, delta_0, a^2``.

    ``KV``: Kelvin-Voigt (SPEC 3.1); ``SINTERING``: the Maxwell step
    (:func:`dem.sintering.maxwell_step` at the end neck) and the damped Maxwell force
    (:func:`dem.sintering.maxwell_normal_force`: damping of the elastic part of the approach rate
    only, ``dN_M / (k_n dt)``); bonded (``BONDED`` after sintering, ``EQUILIBRIUM`` at the neck cap
    while sintering): Kelvin-Voigt on the elastic overlap, tension allowed, until the bond breaks
    (a cohesionless contact from then on).

    Returns
    -------
    N : float
        Normal force [N] (repulsive positive).
    kn : float
        Normal stiffness [N/m].
    delta_t : float
        The overlap of the tangential stiffness [m]; ``<= 0``: no tangential force (sintering).
    state, N_M, delta_v, a2 : int, float, float, float
        The pair's new state and history.
    """
    if state == KV:
        # cohesionless Kelvin-Voigt (below the switch, never sintered)
        Ne, kn, Ue = normal_elastic(mp.model, g.delta, g.r_eff, mp.E_star, mp.E, mp.beta)
        cn = damping_coefficient(kn, m_eff, xi)
        return kelvin_voigt_normal(Ne, cn, delta_dot), kn, g.delta, state, NM, dv, a2
    if state == SINTERING:
        a2, NM_new, dv, equilibrium, kn, Fs = maxwell_step(
            a2, d0, dv, NM, g.delta, g.delta, delta_dot, dt, None, g.r_min, g.r_eff, mp
        )
        cn = damping_coefficient(kn, m_eff, xi)
        N = maxwell_normal_force(NM_new, NM, Fs, cn, kn, dt)
        return N, kn, -1.0, EQUILIBRIUM if equilibrium else state, NM_new, dv, a2
    a = math.sqrt(a2)
    Ne, kn = bonded_elastic(mp.model, g.delta - dv, g.r_eff, a, mp.E_star, mp.E, mp.beta)
    cn = damping_coefficient(kn, m_eff, xi)
    N = bonded_normal_force(Ne, cn, delta_dot)
    new_state = state
    if bond_broken(N, a, sigma_t):
        new_state = KV
        N = 0.0
    # no tangential force while sintering (state EQUILIBRIUM)
    delta_t = max(g.delta - dv, a * a / g.r_eff) if state == BONDED else -1.0
    return N, kn, delta_t, new_state, NM, dv, a2


@njit(cache=True, error_model="numpy")
def store_history(hist, c, state, NM, dv, d0, a2):
    """Row ``c`` of the contact history: state, ``N_M``, ``delta_v``, ``delta_0``, ``a^2``."""
    hist[c, H_STATE] = float(state)
    hist[c, H_NM] = NM
    hist[c, H_DV] = dv
    hist[c, H_D0] = d0
    hist[c, H_A2] = a2


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def sinter_pairs(lo, hi, particles, cell, pairs, laws, sprm, dt, omega, ft, acc, tacc):
    """Pair forces of the listed pairs ``lo .. hi - 1`` with the full contact state machine of SPEC
    3.3 (see :mod:`dem.sintering`):
    cohesionless Kelvin-Voigt (``KV``), Maxwell sintering contact (``SINTERING``, while sintering
    is on: no tangential force, no moment), bonded Kelvin-Voigt with offset after sintering
    (``BONDED``), elastic bond with offset at the neck cap while sintering (``EQUILIBRIUM``,
    ``cap = "stop"``). At the first step at the switch temperature (slot ``S_SWITCH_NOW``) every
    contact in compression becomes a sintering contact carrying its elastic force over (force
    continuity). The stages: :func:`sinter_transition`, :func:`sinter_normal_force`, the
    tangential force of a bonded or Kelvin-Voigt contact (:func:`tangential_step`),
    :func:`store_pair`.

    Parameters
    ----------
    lo, hi : int
        The range of pairs.
    particles, cell, pairs, laws : dem.layout.Particles, Cell, Pairs, Laws
        The kernel state, as in :func:`kv_pairs`; ``pairs.hist`` (M, N_HIST) is the full contact
        history (columns ``H_*``), updated.
    sprm : (N_SPRM,) float
        Sintering parameters, slots ``dem.sintering.S_*`` (the law and the cap among them).
    dt : float
        Time step [s].
    omega : (N, 3) float or None
        Spins [1/s]; ``None`` compiles no rotation.
    ft : array or None
        Not ``None`` when friction is on (the tangential force lives in ``hist``).
    acc, tacc : (N, 3) float or None
        As in :func:`kv_pairs`: ``None`` leaves the forces in ``pairs.Fc`` and ``pairs.Tc`` to be
        gathered; arrays get them added per pair (:func:`scatter_pair`).
    """
    pos = particles.pos
    vel = particles.vel
    radius = particles.radius
    mass = particles.mass
    H = cell.H
    L = cell.L
    pi = pairs.pi
    pj = pairs.pj
    shift = pairs.shift
    Fc = pairs.Fc
    Tc = pairs.Tc
    kmc = pairs.kmc
    hist = pairs.hist
    prm = laws.prm
    G_star, xi, mu = prm[P_G_STAR], prm[P_XI], prm[P_MU]
    mp = maxwell_params(laws.model, prm, sprm)
    affine = has_affine_rate(L)
    active = sprm[SN.S_ACTIVE] != 0.0
    switch_now = sprm[SN.S_SWITCH_NOW] != 0.0
    sigma_t = sprm[SN.S_SIGMA_T]
    for c in range(lo, hi):
        i = pi[c]
        j = pj[c]
        l0, l1, l2, d2, rs = pair_distance(pos, radius, H, shift, c, i, j)
        d = math.sqrt(d2)
        state = int(hist[c, H_STATE])
        if state == KV and rs - d <= 0.0:
            for a in range(3):
                hist[c, H_FT + a] = 0.0
            clear_pair(Fc, Tc, kmc, c, i, j, omega, acc, tacc, True)
            continue
        g = contact_frame(radius, i, j, l0, l1, l2, d2, d, rs)
        m_eff = effective_mass(mass, i, j)
        _, a_max2 = neck_limits(mp.law, g.r_min, g.r_eff, mp.sin_h)
        v0, v1, v2 = velocity_difference(vel, i, j)
        if affine:
            v0, v1, v2 = affine_velocity(v0, v1, v2, L, g.l0, g.l1, g.l2)
        if omega is not None:
            v0, v1, v2 = spin_velocity(v0, v1, v2, omega, i, j, g.n0, g.n1, g.n2, g.ri_c, g.rj_c)
        vn = v0 * g.n0 + v1 * g.n1 + v2 * g.n2
        # approach rate of the overlap, including the thermal growth of the radii (r_i' + r_j'):
        # a free thermal expansion (d' = r_i' + r_j') leaves the sintering dashpot unloaded
        delta_dot = -vn + g.rs * sprm[SN.S_RDOT]
        NM, dv, d0, a2 = hist[c, H_NM], hist[c, H_DV], hist[c, H_D0], hist[c, H_A2]
        state, NM, dv, d0, a2 = sinter_transition(
            state, active, switch_now, g, a_max2, mp, NM, dv, d0, a2
        )
        N, kn, delta_t, state, NM, dv, a2 = sinter_normal_force(
            state, g, delta_dot, m_eff, dt, xi, sigma_t, mp, NM, dv, d0, a2
        )
        store_history(hist, c, state, NM, dv, d0, a2)
        t0 = 0.0
        t1 = 0.0
        t2 = 0.0
        if ft is not None:
            if delta_t > 0.0:
                kt = mindlin_tangential_stiffness(delta_t, g.r_eff, G_star)
                t0, t1, t2, slid = tangential_step(
                    hist[c, H_FT],
                    hist[c, H_FT + 1],
                    hist[c, H_FT + 2],
                    g,
                    v0,
                    v1,
                    v2,
                    vn,
                    kt,
                    dt,
                    mu,
                    abs(N),
                )
            hist[c, H_FT] = t0
            hist[c, H_FT + 1] = t1
            hist[c, H_FT + 2] = t2
        store_pair(Fc, Tc, kmc, c, i, j, g, N, t0, t1, t2, kn / m_eff, omega, ft, acc, tacc, True)


@njit(cache=True)
def build_adjacency(n, pi, pj):
    """Per-particle lists of the pairs a particle belongs to (CSR), entries ``2 c + side`` with
    side 0 for the first particle of pair ``c`` and 1 for the second, in increasing ``c``."""
    start = np.zeros(n + 1, dtype=np.int64)
    m = pi.shape[0]
    for c in range(m):
        start[pi[c] + 1] += 1
        start[pj[c] + 1] += 1
    for p in range(n):
        start[p + 1] += start[p]
    fill = start[:-1].copy()
    ent = np.empty(2 * m, dtype=np.int64)
    for c in range(m):
        ent[fill[pi[c]]] = 2 * c
        fill[pi[c]] += 1
        ent[fill[pj[c]]] = 2 * c + 1
        fill[pj[c]] += 1
    return start, ent


@njit(cache=True)
def measure_pairs(particles, cell, pairs, laws, scratch, ft):
    """Love-Weber sum and contact statistics from the pair forces of the current configuration.

    Every pair that carries a force counts (bonded contacts in tension included); the elastic
    energy is that of the Kelvin-Voigt spring on the geometric overlap (an estimate for sintering
    contacts).

    Parameters
    ----------
    particles, cell, pairs, laws : dem.layout.Particles, Cell, Pairs, Laws
        The kernel state after the pair pass (``pairs.Fc``).
    scratch : dem.layout.Scratch
        ``S`` gets ``sum f (x) l`` [N m] added; ``diag`` the elastic energy ``D_EEL`` [J], the
        counts ``D_NC``, ``D_SLIDE`` and the largest relative overlap ``D_DMAX``.
    ft : (M, 3) float or None
        Tangential force history [N]; ``None`` without friction.
    """
    pos = particles.pos
    radius = particles.radius
    H = cell.H
    pi = pairs.pi
    pj = pairs.pj
    shift = pairs.shift
    Fc = pairs.Fc
    model = laws.model
    prm = laws.prm
    S = scratch.S
    diag = scratch.diag
    E_star, G_star, E, beta, mu = prm[P_E_STAR], prm[P_G_STAR], prm[P_E], prm[P_BETA], prm[P_MU]
    for c in range(pi.shape[0]):
        if Fc[c, 0] == 0.0 and Fc[c, 1] == 0.0 and Fc[c, 2] == 0.0:
            continue
        g = pair_geometry(pos, radius, H, shift, c, pi[c], pj[c])
        l0, l1, l2, d, delta, r_eff = g.l0, g.l1, g.l2, g.d, g.delta, g.r_eff
        if delta > 0.0:
            Ne, kn, Ue = normal_elastic(model, delta, r_eff, E_star, E, beta)
            diag[D_EEL] += Ue
            if ft is not None:
                kt = mindlin_tangential_stiffness(delta, r_eff, G_star)
                f2 = ft[c, 0] ** 2 + ft[c, 1] ** 2 + ft[c, 2] ** 2
                if kt > 0.0:
                    diag[D_EEL] += 0.5 * f2 / kt
                # Coulomb cap reached (relative tolerance for round-off)
                fnn = abs(Fc[c, 0] * l0 + Fc[c, 1] * l1 + Fc[c, 2] * l2) / d
                if f2 > 0.0 and math.sqrt(f2) >= (1.0 - 1e-9) * mu * fnn:
                    diag[D_SLIDE] += 1.0
            dr = delta / r_eff
            if dr > diag[D_DMAX]:
                diag[D_DMAX] = dr
        l = (l0, l1, l2)
        for a in range(3):
            for b in range(3):
                S[a, b] -= Fc[c, a] * l[b]
        diag[D_NC] += 1.0


@njit(cache=True)
def cell_stress(particles, cell, pairs, S):
    """Love-Weber sum ``S = sum_c f (x) l`` (tension positive, like :func:`measure_pairs`) over
    every pair that carries a force; nothing else. Used by the cell servo every step.

    Parameters
    ----------
    particles, cell, pairs : dem.layout.Particles, Cell, Pairs
        The kernel state after the pair pass.
    S : (3, 3) float
        Overwritten with the sum [N m].
    """
    pos = particles.pos
    H = cell.H
    pi = pairs.pi
    pj = pairs.pj
    shift = pairs.shift
    Fc = pairs.Fc
    for a in range(3):
        for b in range(3):
            S[a, b] = 0.0
    for c in range(pi.shape[0]):
        f0, f1, f2 = Fc[c, 0], Fc[c, 1], Fc[c, 2]
        if f0 == 0.0 and f1 == 0.0 and f2 == 0.0:
            continue
        i = pi[c]
        j = pj[c]
        l0, l1, l2 = branch_vector(pos, H, shift, c, i, j)
        S[0, 0] -= f0 * l0
        S[0, 1] -= f0 * l1
        S[0, 2] -= f0 * l2
        S[1, 0] -= f1 * l0
        S[1, 1] -= f1 * l1
        S[1, 2] -= f1 * l2
        S[2, 0] -= f2 * l0
        S[2, 1] -= f2 * l1
        S[2, 2] -= f2 * l2


@njit(cache=True)
def cell_servo_update(cservo, Sc, H, L, dt):
    """Stress control of a periodic cell, per component (SPEC 5: strain-rate, stress or mixed).

    For every stress-controlled component ``(a, b)`` (``cservo[CS_MASK + 3a + b] = 1``; off-diagonal
    components symmetric), the measured Cauchy stress ``sigma = S / V`` is low-pass filtered with
    the
    fraction ``alpha`` per step, the normalised error ``e = (sigma_target - sigma_f) / band`` is
    integrated in time, and the velocity gradient is set to
    ``L_ab = rate_max clip(e + int(e) dt / tau_I, -1, 1)`` (a PI controller: raising the stress
    needs a larger, more tensile, strain rate in a viscous or elastic body; the integral is frozen
    while the output saturates, so that it does not wind up). Strain-rate-controlled
    components keep the ``L`` the caller set. Every step the (symmetrised) stress is also stored in
    ``CS_RAW`` and added to ``CS_SUM`` (``CS_NSUM`` counts the steps), for time averages; with
    an all-zero mask the servo only measures."""
    V = abs(
        H[0, 0] * (H[1, 1] * H[2, 2] - H[1, 2] * H[2, 1])
        - H[0, 1] * (H[1, 0] * H[2, 2] - H[1, 2] * H[2, 0])
        + H[0, 2] * (H[1, 0] * H[2, 1] - H[1, 1] * H[2, 0])
    )
    band = cservo[CS_BAND]
    rate = cservo[CS_RATE]
    alpha = cservo[CS_ALPHA]
    tau_inv = cservo[CS_TAUI]
    cservo[CS_NSUM] += 1.0
    for a in range(3):
        for b in range(a, 3):
            k = 3 * a + b
            sig = 0.5 * (Sc[a, b] + Sc[b, a]) / V
            cservo[CS_RAW + k] = sig
            cservo[CS_RAW + 3 * b + a] = sig
            cservo[CS_SUM + k] += sig
            if b != a:
                cservo[CS_SUM + 3 * b + a] += sig
            if cservo[CS_MASK + k] == 0.0:
                continue
            f = (1.0 - alpha) * cservo[CS_FILT + k] + alpha * sig
            cservo[CS_FILT + k] = f
            e = (cservo[CS_TARGET + k] - f) / band
            u = e + cservo[CS_INT + k] * tau_inv
            # conditional integration (anti-windup): the integral grows only while the output is
            # not saturated, or when the error drives it back from saturation
            if (u < 1.0 or e < 0.0) and (u > -1.0 or e > 0.0):
                cservo[CS_INT + k] += e * dt
                u = e + cservo[CS_INT + k] * tau_inv
            if u > 1.0:
                u = 1.0
            elif u < -1.0:
                u = -1.0
            L[a, b] = rate * u
            L[b, a] = rate * u


@njit(cache=True)
def wall_gap(px, py, pz, r, kind, wpt, wnrm, wrad, w):
    """Overlap ``delta`` of a sphere (centre ``p``, radius ``r``) with wall ``w`` and the unit
    normal
    ``n`` from the centre towards the wall (the direction of the force on the wall): planes
    (``wnrm`` = unit normal into the domain) and the inside of cylinders (axis through ``wpt``
    along ``wnrm``, radius ``wrad``). A centre on a cylinder's axis gives ``delta = -1`` (no
    contact)."""
    dx = px - wpt[w, 0]
    dy = py - wpt[w, 1]
    dz = pz - wpt[w, 2]
    ax, ay, az = wnrm[w, 0], wnrm[w, 1], wnrm[w, 2]
    if kind == PLANE:
        return r - (dx * ax + dy * ay + dz * az), -ax, -ay, -az
    h = dx * ax + dy * ay + dz * az
    ex = dx - h * ax
    ey = dy - h * ay
    ez = dz - h * az
    rho = math.sqrt(ex * ex + ey * ey + ez * ez)
    if rho > 0.0:
        return r - (wrad[w] - rho), ex / rho, ey / rho, ez / rho
    return -1.0, 1.0, 0.0, 0.0


@njit(cache=True)
def wall_forces(particles, walls, laws, dt, measure, scratch, omega, wall_ft):
    """Particle-wall contacts (rigid walls, Kelvin-Voigt of SPEC 3.1), added to ``particles.force``
    and ``particles.torque``: planes (``walls.normal`` = unit normal into the domain) and the inside
    of cylinders (axis through ``walls.point`` along ``walls.normal``, radius ``walls.radius``).

    Parameters
    ----------
    particles, walls, laws : dem.layout.Particles, Walls, Laws
        The kernel state; ``walls.force[w, 0:3]`` gets the force on wall ``w`` [N],
        ``walls.force[w, WF_NORMAL]`` the sum of the normal force magnitudes on it [N].
    dt : float
        Time step [s].
    measure : bool
        Whether to add to the Love-Weber sum ``scratch.S`` and to ``scratch.diag``.
    scratch : dem.layout.Scratch
    omega : (N, 3) float or None
        Spins [1/s]; ``None`` compiles no rotation.
    wall_ft : (N, W, 3) float or None
        Tangential force history of the wall contacts [N]; ``None`` compiles no friction.
    """
    pos = particles.pos
    vel = particles.vel
    radius = particles.radius
    mass = particles.mass
    force = particles.force
    torque = particles.torque
    wkind = walls.kind
    wpt = walls.point
    wnrm = walls.normal
    wrad = walls.radius
    wvel = walls.velocity
    wforce = walls.force
    model = laws.model
    prm = laws.prm
    S = scratch.S
    diag = scratch.diag
    E, beta, xi, mu = prm[P_E], prm[P_BETA], prm[P_XI], prm[P_MU]
    E_star_w, G_star_w = prm[P_E_STAR_WALL], prm[P_G_STAR_WALL]
    nw = wkind.shape[0]
    for w in range(nw):
        for a in range(4):
            wforce[w, a] = 0.0
    for p in range(pos.shape[0]):
        r = radius[p]
        for w in range(nw):
            delta, n0, n1, n2 = wall_gap(
                pos[p, 0], pos[p, 1], pos[p, 2], r, wkind[w], wpt, wnrm, wrad, w
            )
            if delta <= 0.0:
                if wall_ft is not None:
                    wall_ft[p, w, 0] = 0.0
                    wall_ft[p, w, 1] = 0.0
                    wall_ft[p, w, 2] = 0.0
                continue
            rc = r - 0.5 * delta
            # velocity of the wall relative to the particle's contact point
            v0 = wvel[w, 0] - vel[p, 0]
            v1 = wvel[w, 1] - vel[p, 1]
            v2 = wvel[w, 2] - vel[p, 2]
            if omega is not None:
                wx, wy, wz = omega[p, 0] * rc, omega[p, 1] * rc, omega[p, 2] * rc
                v0 -= wy * n2 - wz * n1
                v1 -= wz * n0 - wx * n2
                v2 -= wx * n1 - wy * n0
            vn = v0 * n0 + v1 * n1 + v2 * n2
            Ne, kn, Ue = normal_elastic(model, delta, r, E_star_w, E, beta)
            cn = damping_coefficient(kn, mass[p], xi)
            N = kelvin_voigt_normal(Ne, cn, -vn)
            F0, F1, F2 = N * n0, N * n1, N * n2
            if wall_ft is not None:
                kt = mindlin_tangential_stiffness(delta, r, G_star_w)
                t0, t1, t2, slid = mindlin_tangential_update(
                    wall_ft[p, w, 0],
                    wall_ft[p, w, 1],
                    wall_ft[p, w, 2],
                    n0,
                    n1,
                    n2,
                    v0 - vn * n0,
                    v1 - vn * n1,
                    v2 - vn * n2,
                    kt,
                    dt,
                    mu,
                    N,
                )
                wall_ft[p, w, 0] = t0
                wall_ft[p, w, 1] = t1
                wall_ft[p, w, 2] = t2
                F0 += t0
                F1 += t1
                F2 += t2
                if omega is not None:
                    torque[p, 0] -= rc * (n1 * t2 - n2 * t1)
                    torque[p, 1] -= rc * (n2 * t0 - n0 * t2)
                    torque[p, 2] -= rc * (n0 * t1 - n1 * t0)
                if measure:
                    if slid:
                        diag[D_SLIDE] += 1.0
                    if kt > 0.0:
                        diag[D_EEL] += 0.5 * (t0 * t0 + t1 * t1 + t2 * t2) / kt
            force[p, 0] -= F0
            force[p, 1] -= F1
            force[p, 2] -= F2
            wforce[w, 0] += F0
            wforce[w, 1] += F1
            wforce[w, 2] += F2
            wforce[w, WF_NORMAL] += N
            km = kn / mass[p]
            if km > diag[D_KM]:
                diag[D_KM] = km
            if measure:
                diag[D_EEL] += Ue
                # Love-Weber: force on the particle (-F) times branch vector (rc n)
                Fv = (F0, F1, F2)
                nv = (n0, n1, n2)
                for a in range(3):
                    for b in range(3):
                        S[a, b] -= Fv[a] * rc * nv[b]
                diag[D_NW] += 1.0
                dr = delta / r
                if dr > diag[D_DMAX]:
                    diag[D_DMAX] = dr


@njit(cache=True, error_model="numpy")
def integrate_particles(
    lo, hi, dt, particles, pairs, L, Fm, fbase, ke_p, u_p, vdamp, omega, acc, tacc
):
    """Per particle ``lo .. hi - 1``: sum the pair forces in a fixed order (deterministic for any
    split of the particles) onto ``fbase`` (external + wall forces), then the leap-frog (central
    difference) update of velocity, spin and position.

    With ``acc`` not ``None`` (it is then ``particles.force``) the pair passes have already added
    the pair forces to it and the pair torques to ``tacc`` (:func:`scatter_pair`: the same terms in
    the same order as the gather here); only the update remains.

    Parameters
    ----------
    lo, hi : int
        The range of particles.
    dt : float
        Time step [s].
    particles, pairs : dem.layout.Particles, Pairs
        The kernel state (``particles.force`` gets the total force [N]).
    L : (3, 3) float
        Velocity gradient of the cell [1/s].
    Fm : (3, 3) float
        ``H_{n+1} H_ref^-1``, the deformation since the last neighbour-list build [-].
    fbase : (N, 3) float
        External plus wall forces [N].
    ke_p, u_p : (N,) float
        Get the kinetic energy at mid-step velocities ``(v_old + v_new)/2`` [J] and the squared
        non-affine displacement ``|x - Fm x_ref|^2`` since the last build [m^2].
    vdamp : float
        Factor < 1 on the new velocities (background damping, used only to generate packings;
        1 in physical runs).
    omega : (N, 3) float or None
        Spins [1/s]; ``None`` compiles no rotation.
    acc, tacc : (N, 3) float or None
        The scattered pair forces (``particles.force``) and torques, see above; ``None`` to gather
        from ``pairs``.
    """
    pos = particles.pos
    vel = particles.vel
    mass = particles.mass
    inertia = particles.inertia
    force = particles.force
    torque = particles.torque
    adj_start = pairs.adj_start
    adj_ent = pairs.adj_ent
    Fc = pairs.Fc
    Tc = pairs.Tc
    pos_ref = pairs.pos_ref
    for p in range(lo, hi):
        if acc is not None:
            integrate_particle(
                p,
                dt,
                pos,
                vel,
                mass,
                inertia,
                acc[p, 0],
                acc[p, 1],
                acc[p, 2],
                torque,
                tacc[p, 0],
                tacc[p, 1],
                tacc[p, 2],
                L,
                Fm,
                pos_ref,
                ke_p,
                u_p,
                vdamp,
                omega,
            )
            continue
        f0 = fbase[p, 0]
        f1 = fbase[p, 1]
        f2 = fbase[p, 2]
        t0 = 0.0
        t1 = 0.0
        t2 = 0.0
        for e in range(adj_start[p], adj_start[p + 1]):
            code = adj_ent[e]
            c = code >> 1
            if code & 1:
                f0 += Fc[c, 0]
                f1 += Fc[c, 1]
                f2 += Fc[c, 2]
                if omega is not None:
                    t0 += Tc[c, 3]
                    t1 += Tc[c, 4]
                    t2 += Tc[c, 5]
            else:
                f0 -= Fc[c, 0]
                f1 -= Fc[c, 1]
                f2 -= Fc[c, 2]
                if omega is not None:
                    t0 += Tc[c, 0]
                    t1 += Tc[c, 1]
                    t2 += Tc[c, 2]
        force[p, 0] = f0
        force[p, 1] = f1
        force[p, 2] = f2
        integrate_particle(
            p,
            dt,
            pos,
            vel,
            mass,
            inertia,
            f0,
            f1,
            f2,
            torque,
            t0,
            t1,
            t2,
            L,
            Fm,
            pos_ref,
            ke_p,
            u_p,
            vdamp,
            omega,
        )


@njit(cache=True, error_model="numpy")
def kick(x, p, f0, f1, f2, c, vdamp, m):
    """The leap-frog kick ``x[p] <- (x[p] + c f) vdamp`` of a velocity (``c = dt / m``) or a spin
    (``c = dt / J``); returns the new components and ``1/2 m |x_mid|^2`` at the mid-step value.

    Written out per component: a loop over a tuple of the three components kept them in memory
    (the update took 3x as long)."""
    o0 = x[p, 0]
    o1 = x[p, 1]
    o2 = x[p, 2]
    n0 = (o0 + f0 * c) * vdamp
    n1 = (o1 + f1 * c) * vdamp
    n2 = (o2 + f2 * c) * vdamp
    x[p, 0] = n0
    x[p, 1] = n1
    x[p, 2] = n2
    h0 = 0.5 * (o0 + n0)
    h1 = 0.5 * (o1 + n1)
    h2 = 0.5 * (o2 + n2)
    e = 0.5 * m * h0 * h0
    e += 0.5 * m * h1 * h1
    e += 0.5 * m * h2 * h2
    return n0, n1, n2, e


@njit(cache=True, error_model="numpy")
def integrate_particle(
    p,
    dt,
    pos,
    vel,
    mass,
    inertia,
    f0,
    f1,
    f2,
    torque,
    t0,
    t1,
    t2,
    L,
    Fm,
    pos_ref,
    ke_p,
    u_p,
    vdamp,
    omega,
):
    """The leap-frog update of particle ``p`` under the total force ``f`` and the pair torque ``t``
    (the wall torques in ``torque[p]`` are added here; ``torque[p]`` gets the total)."""
    m = mass[p]
    v0, v1, v2, ke = kick(vel, p, f0, f1, f2, dt / m, vdamp, m)
    if omega is not None:
        t0 += torque[p, 0]
        t1 += torque[p, 1]
        t2 += torque[p, 2]
        torque[p, 0] = t0
        torque[p, 1] = t1
        torque[p, 2] = t2
        J = inertia[p]
        _, _, _, ke_rot = kick(omega, p, t0, t1, t2, dt / J, vdamp, J)
        ke += ke_rot
    # positions (fluctuating velocity plus the affine L x) and the non-affine displacement since
    # the last neighbour-list build
    x0 = pos[p, 0]
    x1 = pos[p, 1]
    x2 = pos[p, 2]
    y0 = x0 + (v0 + L[0, 0] * x0 + L[0, 1] * x1 + L[0, 2] * x2) * dt
    y1 = x1 + (v1 + L[1, 0] * x0 + L[1, 1] * x1 + L[1, 2] * x2) * dt
    y2 = x2 + (v2 + L[2, 0] * x0 + L[2, 1] * x1 + L[2, 2] * x2) * dt
    pos[p, 0] = y0
    pos[p, 1] = y1
    pos[p, 2] = y2
    r0 = pos_ref[p, 0]
    r1 = pos_ref[p, 1]
    r2 = pos_ref[p, 2]
    d0 = y0 - (Fm[0, 0] * r0 + Fm[0, 1] * r1 + Fm[0, 2] * r2)
    d1 = y1 - (Fm[1, 0] * r0 + Fm[1, 1] * r1 + Fm[1, 2] * r2)
    d2 = y2 - (Fm[2, 0] * r0 + Fm[2, 1] * r1 + Fm[2, 2] * r2)
    ke_p[p] = ke
    u_p[p] = (d0 * d0 + d1 * d1) + d2 * d2


# ------------------------------------------------------------------------------------------------
# the loops of a step on numba's threads: the same per-pair and per-particle functions over blocks
# ------------------------------------------------------------------------------------------------
#: pairs (or particles) per block of a parallel loop; the threads share the blocks in numba's static
#: split. Every pair and particle writes only its own slots, so the bits do not depend on it.
BLOCK = 64


@njit(cache=True, parallel=True)
def pair_pass(particles, cell, pairs, laws, dt, omega, ft):
    """:func:`kv_pairs` of every listed pair, in blocks of :data:`BLOCK` pairs on numba's
    threads."""
    n = pairs.pi.shape[0]
    for b in prange((n + BLOCK - 1) // BLOCK):
        kv_pairs(
            b * BLOCK,
            min(n, (b + 1) * BLOCK),
            particles,
            cell,
            pairs,
            laws,
            dt,
            omega,
            ft,
            None,
            None,
        )


@njit(cache=True, parallel=True)
def pair_pass_sinter(particles, cell, pairs, laws, sprm, dt, omega, ft):
    """:func:`sinter_pairs` of every listed pair, in blocks of :data:`BLOCK` pairs on numba's
    threads."""
    n = pairs.pi.shape[0]
    for b in prange((n + BLOCK - 1) // BLOCK):
        sinter_pairs(
            b * BLOCK,
            min(n, (b + 1) * BLOCK),
            particles,
            cell,
            pairs,
            laws,
            sprm,
            dt,
            omega,
            ft,
            None,
            None,
        )


@njit(cache=True, parallel=True)
def gather_integrate(dt, particles, pairs, L, Fm, fbase, ke_p, u_p, vdamp, omega):
    """:func:`integrate_particles` of every particle, in blocks of :data:`BLOCK` on numba's
    threads."""
    n = particles.pos.shape[0]
    for b in prange((n + BLOCK - 1) // BLOCK):
        integrate_particles(
            b * BLOCK,
            min(n, (b + 1) * BLOCK),
            dt,
            particles,
            pairs,
            L,
            Fm,
            fbase,
            ke_p,
            u_p,
            vdamp,
            omega,
            None,
            None,
        )


@njit(cache=True)
def cell_deformation(H, L, Href_inv, dt, pair_range, Hn, Fm):
    """The cell at the end of the step, ``Hn = H + dt L H``, the deformation since the last
    neighbour-list build ``Fm = Hn H_ref^-1``, and the affine stretch of a pair at the list's range
    ``|Fm - I| pair_range`` [m] (returned)."""
    stretch = 0.0
    for a in range(3):
        for b in range(3):
            Hn[a, b] = H[a, b] + dt * (L[a, 0] * H[0, b] + L[a, 1] * H[1, b] + L[a, 2] * H[2, b])
    for a in range(3):
        for b in range(3):
            Fm[a, b] = (
                Hn[a, 0] * Href_inv[0, b] + Hn[a, 1] * Href_inv[1, b] + Hn[a, 2] * Href_inv[2, b]
            )
            e = Fm[a, b] - (1.0 if a == b else 0.0)
            stretch += e * e
    return math.sqrt(stretch) * pair_range


@njit(cache=True)
def thermal_radii(thermal, t, radius, radius0):
    """Temperature ``T = T_a + T_rate (t - t_a)`` (SPEC 3.2, slots ``TH_*``) and every radius
    ``radius0 (1 + alpha (T - T_0))``; returns ``T`` [K] and the factor ``1 + alpha (T - T_0)``."""
    T = thermal[TH_TA] + thermal[TH_RATE] * (t - thermal[TH_TIME_A])
    scale = 1.0 + thermal[TH_ALPHA] * (T - thermal[TH_T0])
    for p in range(radius.shape[0]):
        radius[p] = radius0[p] * scale
    return T, scale


@njit(cache=True)
def sintering_controls(sprm, T, thermal, scale):
    """The sintering slots of the step at the temperature ``T``: on above the switch
    (``S_ACTIVE``), the first step there (``S_SWITCH_NOW``), ``D_eff(T)`` time scaling included
    (``S_DEFF``), the thermal growth rate of the radii ``r'/r`` (``S_RDOT``). Returns whether
    sintering is on."""
    active = T >= sprm[SN.S_T_SWITCH]
    sprm[SN.S_ACTIVE] = 1.0 if active else 0.0
    sprm[SN.S_SWITCH_NOW] = 1.0 if (active and sprm[SN.S_SWITCHED] == 0.0) else 0.0
    sprm[SN.S_DEFF] = effective_diffusivity(
        T, sprm[SN.S_D0_GB], sprm[SN.S_DH_R], sprm[SN.S_TIME_SCALING]
    )
    sprm[SN.S_RDOT] = thermal[TH_ALPHA] * thermal[TH_RATE] / scale  # r'/r
    return active


@njit(cache=True)
def pair_forces(particles, cell, pairs, laws, sprm, dt, omega, ft, parallel, tacc):
    """The pair pass of a step: :func:`sinter_pairs` with ``sprm``, else :func:`kv_pairs`; plain
    loops adding to ``particles.force`` and ``tacc`` (``parallel`` ``None``) or blocks on numba's
    threads (:func:`pair_pass_sinter`, :func:`pair_pass`)."""
    n_pairs = pairs.pi.shape[0]
    force = particles.force
    if sprm is not None:
        if parallel is None:
            sinter_pairs(0, n_pairs, particles, cell, pairs, laws, sprm, dt, omega, ft, force, tacc)
        else:
            pair_pass_sinter(particles, cell, pairs, laws, sprm, dt, omega, ft)
    elif parallel is None:
        kv_pairs(0, n_pairs, particles, cell, pairs, laws, dt, omega, ft, force, tacc)
    else:
        pair_pass(particles, cell, pairs, laws, dt, omega, ft)


@njit(cache=True)
def pressure_servo(walls, t, diag):
    """The pressure-controlled plane wall (``walls.servo``, slots ``SV_*``; :func:`advance`): its
    velocity relaxes by the fraction ``SV_ALPHA`` towards ``v_max clip((p_target - p_meas) / band,
    -1, 1)`` along its normal; ``diag`` gets the measured and the target pressure [Pa]."""
    wnrm = walls.normal
    wvel = walls.velocity
    wforce = walls.force
    servo = walls.servo
    sw = int(servo[SV_WALL])
    p_meas = (
        -(wforce[sw, 0] * wnrm[sw, 0] + wforce[sw, 1] * wnrm[sw, 1] + wforce[sw, 2] * wnrm[sw, 2])
        / servo[SV_AREA]
    )
    t0, t1 = servo[SV_T_START], servo[SV_T_END]
    p0, p1 = servo[SV_P_START], servo[SV_P_END]
    if t >= t1 or t1 <= t0:
        p_tgt = p1
    elif t <= t0:
        p_tgt = p0
    else:
        p_tgt = p0 + (p1 - p0) * (t - t0) / (t1 - t0)
    u = (p_tgt - p_meas) / servo[SV_BAND]
    if u > 1.0:
        u = 1.0
    elif u < -1.0:
        u = -1.0
    alpha = servo[SV_ALPHA]
    for a in range(3):
        wvel[sw, a] = (1.0 - alpha) * wvel[sw, a] + alpha * servo[SV_V_MAX] * u * wnrm[sw, a]
    diag[D_SERVO_P] = p_meas
    diag[D_SERVO_T] = p_tgt


@njit(cache=True)
def start_forces(particles, walls, laws, dt, measure, scratch, omega, wall_ft, parallel, tacc):
    """Clear the sums of a step and add the external and wall forces first (the particles' sums
    start from them): ``scratch.S`` when measured, the torques, ``particles.force`` (external
    plus wall forces, :func:`wall_forces`) and, for the plain loops with rotation, ``tacc``."""
    force = particles.force
    ext_force = particles.ext_force
    torque = particles.torque
    S = scratch.S
    n = force.shape[0]
    has_walls = walls.kind.shape[0] > 0
    if measure:
        for a in range(3):
            for b in range(3):
                S[a, b] = 0.0
    if omega is not None:
        for p in range(n):
            for a in range(3):
                torque[p, a] = 0.0
    if has_walls or parallel is None:
        for p in range(n):
            for a in range(3):
                force[p, a] = ext_force[p, a]
    if has_walls:
        wall_forces(particles, walls, laws, dt, measure, scratch, omega, wall_ft)
    if parallel is None and omega is not None:
        for p in range(n):
            for a in range(3):
                tacc[p, a] = 0.0


@njit(cache=True)
def advance(
    stepping, particles, cell, pairs, walls, laws, scratch, omega, ft, wall_ft, sprm, parallel
):
    """Run up to ``stepping.nsteps`` leap-frog steps.

    Stops early when the Verlet list must be rebuilt (non-affine displacement plus affine pair
    stretch exceeds the skin) or when the state turns bad (NaN, kinetic energy above
    ``ke_limit``). When the call runs to the end, ``scratch.S`` and ``scratch.diag`` describe the
    forces of its last step; ``diag[D_KM]`` is the stiffest ``k_n/m_eff`` seen in the last step in
    any case.

    Pressure servo (``walls.servo``, slots ``SV_*``, :func:`pressure_servo`): a
    pressure-controlled plane wall moving along its normal; its velocity relaxes each step by the
    fraction ``SV_ALPHA`` towards ``v = v_max clip((p_target - p_meas) / band, -1, 1)`` (a
    first-order filter that keeps the contact dashpots from driving the servo into chatter),
    ``p_target`` ramping linearly from ``SV_P_START`` at ``SV_T_START`` to ``SV_P_END`` at
    ``SV_T_END``; ``SV_WALL < 0`` disables it.

    Temperature (SPEC 3.2, ``laws.thermal``, slots ``TH_*``, :func:`thermal_radii`): ``T = T_a +
    T_rate (t - t_a)`` and every radius ``radius0 (1 + alpha (T - T_0))``, updated each step
    (``particles.radius`` holds the current radii). Sintering (SPEC 3.3): with ``sprm`` not None
    the pair forces come from :func:`pair_pass_sinter` on the full ``pairs.hist``; the slots
    ``dem.sintering.S_D0_GB, S_DH_R, S_TIME_SCALING, S_T_SWITCH, S_SWITCHED`` give ``D_eff(T)``
    scaled by the time scaling (into ``S_DEFF``), the switch temperature and whether the switch
    has happened; ``S_RDOT`` gets the thermal growth rate ``r'/r`` of the radii
    (:func:`sintering_controls`).

    Cell servo (periodic cells, ``cell.servo``, slots ``CS_*``): with ``CS_ACTIVE`` on, the
    stress-controlled components of ``cell.L`` are updated at the end of every step by
    :func:`cell_servo_update` from the Love-Weber stress of that step, so that the next step
    deforms the cell consistently with its particles.

    Parameters
    ----------
    stepping : dem.layout.Stepping
        ``nsteps`` the largest number of steps; ``t``, ``dt`` the time at the start and the step
        [s]; ``skin`` the Verlet skin [m]; ``ke_limit`` the kinetic energy above which the run
        counts as blown up [J]; ``vdamp`` the velocity factor per step (background damping, see
        :func:`gather_integrate`).
    particles, cell, pairs, walls, laws, scratch : dem.layout structures
        The kernel state (updated in place).
    omega, ft, wall_ft, sprm : array or None
        Spins (N, 3) [1/s], tangential force history of pairs (M, 3) and walls (N, W, 3) [N],
        sintering parameters; ``None`` compiles the kernel without rotation, friction or
        sintering.
    parallel : array or None
        ``None``: the pair and particle loops run as plain loops, and the variant compiles without
        numba's parallel passes (a process on one thread, such as a sweep's worker, compiles in
        about half the time); an array (:data:`PARALLEL`): they run on numba's threads
        (:func:`pair_pass`, :func:`pair_pass_sinter`, :func:`gather_integrate`). The plain loops add
        each pair's force to its two particles as they go (:func:`scatter_pair`), the parallel ones
        gather them per particle afterwards; both add the same terms in the same order and give the
        same bits. (numba prunes the untaken branch only for a ``None`` argument, hence this way
        round.)

    Returns
    -------
    steps_done : int
    t : float
        Time at the end [s].
    code : int
        ``DONE``, ``REBUILD``, ``NAN`` or ``RUNAWAY``.
    """
    nsteps = stepping.nsteps
    t = stepping.t
    dt = stepping.dt
    skin = stepping.skin
    ke_limit = stepping.ke_limit
    vdamp = stepping.vdamp
    pos = particles.pos
    radius = particles.radius
    force = particles.force
    H = cell.H
    L = cell.L
    cservo = cell.servo
    kmc = pairs.kmc
    wkind = walls.kind
    wpt = walls.point
    wvel = walls.velocity
    diag = scratch.diag
    work = scratch.work
    n = pos.shape[0]
    sw = int(walls.servo[SV_WALL])
    pair_range = 2.0 * radius.max() + skin
    Href_inv = inv3(pairs.H_ref)
    Fm = np.empty((3, 3))
    Hn = np.empty((3, 3))
    ke_p = work[0]
    u_p = work[1]
    fbase = force if wkind.shape[0] > 0 else particles.ext_force
    # the plain loops add the pair forces and torques to the particles as they go (kv_pairs' acc,
    # tacc); the parallel ones gather them afterwards (integrate_particles)
    tacc = np.zeros((n, 3))
    for step in range(nsteps):
        measure = step == nsteps - 1
        for k in range(N_DIAG):
            diag[k] = 0.0
        # deformation since the last rebuild at the end of this step (H_{n+1} = H + dt L H)
        stretch = cell_deformation(H, L, Href_inv, dt, pair_range, Hn, Fm)
        T, scale = thermal_radii(laws.thermal, t, radius, particles.radius0)
        start_forces(particles, walls, laws, dt, measure, scratch, omega, wall_ft, parallel, tacc)
        active = False
        if sprm is not None:
            active = sintering_controls(sprm, T, laws.thermal, scale)
        pair_forces(particles, cell, pairs, laws, sprm, dt, omega, ft, parallel, tacc)
        if sprm is not None and active:
            sprm[SN.S_SWITCHED] = 1.0
        if measure:
            measure_pairs(particles, cell, pairs, laws, scratch, ft)
        if sw >= 0:
            pressure_servo(walls, t, diag)
        if parallel is None:
            integrate_particles(
                0, n, dt, particles, pairs, L, Fm, fbase, ke_p, u_p, vdamp, omega, force, tacc
            )
        else:
            gather_integrate(dt, particles, pairs, L, Fm, fbase, ke_p, u_p, vdamp, omega)
        ke = 0.0
        umax2 = 0.0
        for p in range(n):
            ke += ke_p[p]
            if u_p[p] > umax2:
                umax2 = u_p[p]
        diag[D_KE] = ke
        for w in range(wkind.shape[0]):
            for a in range(3):
                wpt[w, a] += wvel[w, a] * dt
        for a in range(3):
            for b in range(3):
                H[a, b] = Hn[a, b]
        t += dt
        if cservo[CS_ACTIVE] != 0.0:
            cell_stress(particles, cell, pairs, scratch.Sc)
            cell_servo_update(cservo, scratch.Sc, H, L, dt)
        code = step_code(ke, umax2, stretch, ke_limit, skin)
        if code != DONE:
            _km(kmc, diag)
            return step + 1, t, code
    _km(kmc, diag)
    return nsteps, t, DONE


@njit(cache=True)
def step_code(ke, umax2, stretch, ke_limit, skin):
    """The state after a step: ``NAN`` (non-finite kinetic energy or displacement), ``RUNAWAY``
    (kinetic energy above ``ke_limit``), ``REBUILD`` (twice the largest non-affine displacement
    plus the affine stretch beyond the skin) or ``DONE`` (go on)."""
    if not (math.isfinite(ke) and math.isfinite(umax2)):
        return NAN
    if ke > ke_limit:
        return RUNAWAY
    if 2.0 * math.sqrt(umax2) + stretch > skin:
        return REBUILD
    return DONE


@njit(cache=True)
def _km(kmc, diag):
    km = diag[D_KM]
    for c in range(kmc.shape[0]):
        if kmc[c] > km:
            km = kmc[c]
    diag[D_KM] = km


@njit(cache=True)
def _spectral_matvec(x, y, inv_sqm, pi, pj, nrm, w, wblk):
    """``y = M^-1/2 A M^-1/2 x`` for ``A = sum_c w_c (e_i - e_j)(e_i - e_j)^T (x) n_c n_c^T`` plus
    the
    per-particle wall blocks ``wblk`` (3x3, symmetric): the normal stiffness (or damping) matrix."""
    n = inv_sqm.shape[0]
    for p in range(n):
        s = inv_sqm[p]
        u0, u1, u2 = x[3 * p] * s, x[3 * p + 1] * s, x[3 * p + 2] * s
        y[3 * p] = wblk[p, 0, 0] * u0 + wblk[p, 0, 1] * u1 + wblk[p, 0, 2] * u2
        y[3 * p + 1] = wblk[p, 1, 0] * u0 + wblk[p, 1, 1] * u1 + wblk[p, 1, 2] * u2
        y[3 * p + 2] = wblk[p, 2, 0] * u0 + wblk[p, 2, 1] * u1 + wblk[p, 2, 2] * u2
    for c in range(pi.shape[0]):
        i = pi[c]
        j = pj[c]
        si = inv_sqm[i]
        sj = inv_sqm[j]
        d0 = x[3 * i] * si - x[3 * j] * sj
        d1 = x[3 * i + 1] * si - x[3 * j + 1] * sj
        d2 = x[3 * i + 2] * si - x[3 * j + 2] * sj
        f = w[c] * (d0 * nrm[c, 0] + d1 * nrm[c, 1] + d2 * nrm[c, 2])
        for a in range(3):
            y[3 * i + a] += f * nrm[c, a]
            y[3 * j + a] -= f * nrm[c, a]
    for p in range(n):
        s = inv_sqm[p]
        y[3 * p] *= s
        y[3 * p + 1] *= s
        y[3 * p + 2] *= s


@njit(cache=True)
def _power_iteration(x, y, inv_sqm, pi, pj, nrm, w, wblk, iters):
    """Largest eigenvalue of the symmetric positive semi-definite ``M^-1/2 A M^-1/2`` by power
    iteration from ``x`` (overwritten with the last iterate, unit norm): the Rayleigh quotient, a
    lower bound that converges from below."""
    nx = math.sqrt(np.sum(x * x))
    if nx == 0.0:
        return 0.0
    x /= nx
    lam = 0.0
    for it in range(iters):
        _spectral_matvec(x, y, inv_sqm, pi, pj, nrm, w, wblk)
        lam = np.sum(x * y)
        ny = math.sqrt(np.sum(y * y))
        if ny == 0.0:
            return 0.0
        for k in range(x.shape[0]):
            x[k] = y[k] / ny
    return lam


@njit(cache=True)
def spectral_radii(particles, cell, pairs, walls, laws, xk, xc, iters):
    """Sharp estimates of the largest eigenvalues of ``M^-1 K`` and ``M^-1 C`` (normal contact
    stiffness and damping of the contacts present, particle-particle with ``k_n = kmc m_eff`` as
    used in the last step and particle-wall recomputed here), by ``iters`` power iterations each
    from the vectors ``xk`` and ``xc`` (warm starts, updated). Returns ``(lam_K, lam_C)``.

    Why: the leap-frog with the contact damping taken at the half-step velocity is stable for a
    mode of frequency ``w`` and damping rate ``g`` only if ``dt^2 w^2 + 2 dt g < 4``. A particle
    caged by many stiff, damped contacts (large necks at high density) has ``g`` several times the
    single-contact ``c/m_eff``, so the single-contact critical step alone does not keep it stable.

    A Maxwell contact enters with its full elastic stiffness and damping; over a step its exact
    update relaxes both by ``(1 - e^-x) / x`` (``x = dt k_n / eta``), so the estimate is
    conservative
    for contacts in the viscous regime (``x >> 1``) and sharp in the elastic one.

    Parameters
    ----------
    particles, cell, pairs, walls, laws : dem.layout structures
        The kernel state after a step (``pairs.kmc`` as that step left it).
    xk, xc : (3 N,) float
        Start vectors, overwritten with the last iterates.
    iters : int
        Power iterations per estimate.

    Returns
    -------
    lam_K : float
        Largest eigenvalue of ``M^-1 K`` [1/s^2].
    lam_C : float
        Largest eigenvalue of ``M^-1 C`` [1/s].
    """
    pos = particles.pos
    radius = particles.radius
    mass = particles.mass
    H = cell.H
    pi = pairs.pi
    pj = pairs.pj
    shift = pairs.shift
    kmc = pairs.kmc
    wkind = walls.kind
    wpt = walls.point
    wnrm = walls.normal
    wrad = walls.radius
    model = laws.model
    prm = laws.prm
    xi = prm[P_XI]
    E, beta, E_star_w = prm[P_E], prm[P_BETA], prm[P_E_STAR_WALL]
    nc = pi.shape[0]
    n = pos.shape[0]
    cnt = 0
    for c in range(nc):
        if kmc[c] > 0.0:
            cnt += 1
    qi = np.empty(cnt, dtype=np.int64)
    qj = np.empty(cnt, dtype=np.int64)
    nrm = np.empty((cnt, 3))
    wk = np.empty(cnt)
    wc = np.empty(cnt)
    q = 0
    for c in range(nc):
        if kmc[c] <= 0.0:
            continue
        i = pi[c]
        j = pj[c]
        g = pair_geometry(pos, radius, H, shift, c, i, j)
        m_eff = effective_mass(mass, i, j)
        kn = kmc[c] * m_eff
        qi[q] = i
        qj[q] = j
        nrm[q, 0], nrm[q, 1], nrm[q, 2] = quotient_normal(g)
        wk[q] = kn
        wc[q] = damping_coefficient(kn, m_eff, xi)
        q += 1
    bk = np.zeros((n, 3, 3))
    bc = np.zeros((n, 3, 3))
    for p in range(n):
        r = radius[p]
        for w in range(wkind.shape[0]):
            delta, n0, n1, n2 = wall_gap(
                pos[p, 0], pos[p, 1], pos[p, 2], r, wkind[w], wpt, wnrm, wrad, w
            )
            if delta <= 0.0:
                continue
            Ne, kn, Ue = normal_elastic(model, delta, r, E_star_w, E, beta)
            cn = damping_coefficient(kn, mass[p], xi)
            nv = (n0, n1, n2)
            for a in range(3):
                for b in range(3):
                    bk[p, a, b] += kn * nv[a] * nv[b]
                    bc[p, a, b] += cn * nv[a] * nv[b]
    inv_sqm = 1.0 / np.sqrt(mass)
    y = np.empty(3 * n)
    lam_k = _power_iteration(xk, y, inv_sqm, qi, qj, nrm, wk, bk, iters)
    lam_c = _power_iteration(xc, y, inv_sqm, qi, qj, nrm, wc, bc, iters)
    return lam_k, lam_c
