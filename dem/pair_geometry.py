"""The geometry of a particle pair: what every pair loop of both integrators computes first.

:func:`pair_geometry` gives a listed pair ``c = (i, j)`` its branch vector, distance, overlap,
normal and effective radius (SPEC 1, 3.1) as a :class:`PairGeometry`; the explicit kernels
(:mod:`dem.kernels`) and the implicit quasi-static integrator (:mod:`dem.quasistatic`) read these
fields instead of writing the preamble again. A loop that skips the pairs out of contact calls its
two halves, :func:`pair_distance` (the contact test) and :func:`contact_frame` (the rest, for the
pairs in contact only). :func:`velocity_difference`, :func:`affine_velocity` and
:func:`spin_velocity` give the relative velocity at the contact point in the explicit kernels.

Conventions (as in :mod:`dem.kernels`): ``l = x_j - x_i - H s_c`` (the periodic image shift ``s_c``
of ``j`` in cell units), ``d = |l|``, ``n = l / d`` from ``i`` to ``j``, overlap
``delta = r_i + r_j - d`` (positive in contact), ``r_eff = r_i r_j / (r_i + r_j)``.

Normal rounding: the explicit kernels take ``n = l (1 / d)`` (one division for three components,
fields ``n0, n1, n2``); the implicit integrator and the spectral estimate divide each component,
``l / d`` (:func:`quotient_normal`). The two differ in the last bit; each integrator keeps its own,
so that its results stay bit for bit.

Inlining: these are small plain ``@njit`` functions, which LLVM inlines into each loop. Two
measured rules (``benchmarks/throughput_before_after.py``, 2000 particles, one thread): a helper
that takes arrays must stay small (a composite one, the whole contact velocity in one function,
was not inlined and cost the Kelvin-Voigt pass a third of its throughput), and numba's own
``inline="always"`` is kept for functions of scalars (the Maxwell step, :mod:`dem.sintering`): an
array passed to an inlined function costs a reference count per call.
"""

from __future__ import annotations

import math
from collections import namedtuple

from numba import njit

PairGeometry = namedtuple(
    "PairGeometry",
    [
        "l0",
        "l1",
        "l2",
        "d2",
        "d",
        "rs",
        "delta",
        "n0",
        "n1",
        "n2",
        "r_eff",
        "r_min",
        "ri_c",
        "rj_c",
    ],
)
PairGeometry.__doc__ = """The geometry of one pair (:func:`pair_geometry`).

l0, l1, l2 : float
    Branch vector ``l = x_j - x_i - H s_c`` [m].
d2, d : float
    ``|l|^2`` [m^2] and the centre distance ``|l|`` [m].
rs : float
    Sum of the radii ``r_i + r_j`` [m].
delta : float
    Overlap ``r_i + r_j - d`` [m] (positive in contact).
n0, n1, n2 : float
    Unit normal from ``i`` to ``j``, ``l (1 / d)``.
r_eff, r_min : float
    Effective radius ``r_i r_j / (r_i + r_j)`` and ``min(r_i, r_j)`` [m].
ri_c, rj_c : float
    Lever arms from the centres to the contact point, ``r - delta / 2`` [m].
"""


@njit(cache=True, error_model="numpy")
def branch_vector(pos, H, shift, c, i, j):
    """``l = x_j - x_i - H s_c`` of pair ``c`` (``s_c`` its periodic image shift in cell units)."""
    s0, s1, s2 = shift[c, 0], shift[c, 1], shift[c, 2]
    return (
        pos[j, 0] - pos[i, 0] - (H[0, 0] * s0 + H[0, 1] * s1 + H[0, 2] * s2),
        pos[j, 1] - pos[i, 1] - (H[1, 0] * s0 + H[1, 1] * s1 + H[1, 2] * s2),
        pos[j, 2] - pos[i, 2] - (H[2, 0] * s0 + H[2, 1] * s1 + H[2, 2] * s2),
    )


@njit(cache=True, error_model="numpy")
def pair_distance(pos, radius, H, shift, c, i, j):
    """The first part of :func:`pair_geometry`, enough for the contact test: the branch vector
    ``l0, l1, l2`` [m], ``|l|^2`` [m^2] and ``r_i + r_j`` [m] of pair ``c = (i, j)``."""
    l0, l1, l2 = branch_vector(pos, H, shift, c, i, j)
    return l0, l1, l2, l0 * l0 + l1 * l1 + l2 * l2, radius[i] + radius[j]


@njit(cache=True, error_model="numpy")
def contact_frame(radius, i, j, l0, l1, l2, d2, d, rs):
    """The rest of :func:`pair_geometry` from :func:`pair_distance`'s values and the distance
    ``d = sqrt(d2)`` (a loop that tests the overlap ``rs - d`` first takes its root once):
    overlap, normal, radii (:class:`PairGeometry`)."""
    ri = radius[i]
    rj = radius[j]
    delta = rs - d
    inv_d = 1.0 / d
    return PairGeometry(
        l0,
        l1,
        l2,
        d2,
        d,
        rs,
        delta,
        l0 * inv_d,
        l1 * inv_d,
        l2 * inv_d,
        ri * rj / rs,
        min(ri, rj),
        ri - 0.5 * delta,
        rj - 0.5 * delta,
    )


@njit(cache=True, error_model="numpy")
def pair_geometry(pos, radius, H, shift, c, i, j):
    """The geometry of pair ``c = (i, j)`` (:class:`PairGeometry`; conventions in the module
    docstring): :func:`contact_frame` of :func:`pair_distance`. A loop that skips the pairs out of
    contact tests ``d2 >= rs^2`` of :func:`pair_distance` first and completes the frame only for
    the others (the square root and the division of every listed pair cost the Kelvin-Voigt pass a
    measured factor 2).

    Parameters
    ----------
    pos : (N, 3) float
        Positions [m].
    radius : (N,) float
        Radii [m].
    H : (3, 3) float
        Cell matrix [m] (columns the cell vectors).
    shift : (M, 3) float
        Periodic image shifts of the pairs in cell units.
    c, i, j : int
        The pair and its two particles.

    Returns
    -------
    PairGeometry
        A coincident pair (``d = 0``) has an infinite or NaN normal (numpy's error model), which
        the explicit integrator reports as a NaN state.
    """
    l0, l1, l2, d2, rs = pair_distance(pos, radius, H, shift, c, i, j)
    return contact_frame(radius, i, j, l0, l1, l2, d2, math.sqrt(d2), rs)


@njit(cache=True, error_model="numpy")
def quotient_normal(g):
    """The unit normal ``l / d`` of the geometry ``g``, each component divided (the rounding of the
    implicit integrator and the spectral estimate; module docstring)."""
    return g.l0 / g.d, g.l1 / g.d, g.l2 / g.d


@njit(cache=True, error_model="numpy")
def effective_mass(mass, i, j):
    """``m_eff = m_i m_j / (m_i + m_j)`` of a pair [kg] (SPEC 3.1, the damping of Eq. 9)."""
    return mass[i] * mass[j] / (mass[i] + mass[j])


@njit(cache=True, error_model="numpy")
def velocity_difference(vel, i, j):
    """``v_j - v_i`` of the fluctuating velocities [m/s]."""
    return vel[j, 0] - vel[i, 0], vel[j, 1] - vel[i, 1], vel[j, 2] - vel[i, 2]


@njit(cache=True, error_model="numpy")
def affine_velocity(v0, v1, v2, L, l0, l1, l2):
    """``v + L l``: the relative velocity with the affine part of a deforming cell, summed left
    to right, ``(v + L_a0 l0) + L_a1 l1 + L_a2 l2`` [m/s]."""
    return (
        v0 + L[0, 0] * l0 + L[0, 1] * l1 + L[0, 2] * l2,
        v1 + L[1, 0] * l0 + L[1, 1] * l1 + L[1, 2] * l2,
        v2 + L[2, 0] * l0 + L[2, 1] * l1 + L[2, 2] * l2,
    )


@njit(cache=True, error_model="numpy")
def spin_velocity(v0, v1, v2, omega, i, j, n0, n1, n2, ri_c, rj_c):
    """``v + w_j x (-r_j,c n) - w_i x (r_i,c n)``: the spins' part of the relative velocity at the
    contact point [m/s]."""
    wx = -(rj_c * omega[j, 0] + ri_c * omega[i, 0])
    wy = -(rj_c * omega[j, 1] + ri_c * omega[i, 1])
    wz = -(rj_c * omega[j, 2] + ri_c * omega[i, 2])
    return v0 + (wy * n2 - wz * n1), v1 + (wz * n0 - wx * n2), v2 + (wx * n1 - wy * n0)
