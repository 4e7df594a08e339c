"""Time step limits of a DEM assembly (SPEC 4): the critical step of the stiffest contact, the
damped stability limit of the whole assembly, and the per-particle mass scaling that evens out
the critical step over a polydisperse packing.

:class:`StepControl` is a part of :class:`dem.simulation.Simulation`; it reads the material,
radii, masses, contacts and walls of the simulation's state (:class:`dem.state.SimState`). The
stiffness laws come from :mod:`dem.contact_laws`.
"""

from __future__ import annotations

import math

import numpy as np

from . import kernels as K
from .contact_laws import HERTZ, normal_stiffness_bound
from .state import SimState, kernel_state, pair_overlaps


def per_particle_mass_factors(radii, r_ref):
    """Per-particle mass scaling factors ``s_i = max(1, (r_ref / r_i)^2)`` (SPEC 4, polydisperse).

    Both contact laws have ``k_n`` proportional to the radius at a given relative overlap
    (LM ``4 beta E r_eff``, HM ``2 E* r_eff sqrt(delta / r_eff)``) while ``m ~ r^3``, so the
    critical step ``2 sqrt(m / k_n)`` grows like ``r`` and is set by the smallest particles.
    ``m_i' = m_i (r_ref / r_i)^2`` makes ``m' / k_n`` the same for every particle below ``r_ref``:
    each gets the critical step of an unscaled ``r_ref`` particle, and its local inertia number
    ``eps_dot sqrt(m_i' / (p d_i))`` equals that of an unscaled ``r_ref`` particle, so no particle
    is more inertial than the unscaled ones above ``r_ref``. Particles above ``r_ref`` keep their
    mass,
    so the mass (most of it in the large particles) grows much less than with a uniform factor
    buying the same step: the step gains ``r_ref / r_min``."""
    r = np.asarray(radii, dtype=float)
    return np.maximum(1.0, (float(r_ref) / r) ** 2)


# an adaptive step below this fraction of the initial one means an instability, not stiffening:
# stiffening by overlap (Hertz, k ~ sqrt(delta)) or by a neck (k = 2 E* a, a <= r) lowers the
# critical step by a factor of about 5 at most
DT_COLLAPSE = 0.01

# the adaptive step stays below this fraction of the damped multi-contact stability limit
# (:meth:`Simulation.spectral_step`); power iteration estimates that limit from below, and runs
# blew up within a few thousand steps once the step reached it (300-particle die, 30 MPa,
# D_gb x17.7)
SPECTRAL_FRACTION = 0.8
# power iterations per estimate: the first from a random start, then warm-started from the
# previous estimate's vectors (the contact network changes little between two estimates)
SPECTRAL_ITERS_FIRST = 60
SPECTRAL_ITERS = 6


class StepControl:
    """Step limits of :class:`dem.simulation.Simulation` (see the module docstring).

    Parameters
    ----------
    state : SimState
        Reads ``material``, ``model``, ``mass_scaling``, ``mass_scaling_mode``,
        ``hertz_reference_overlap``, ``radius``, ``mass``, ``walls``, ``km_seen``, the pairs
        (:func:`dem.state.pair_overlaps`) and, for :meth:`spectral_step`, the kernel view
        (:func:`dem.state.kernel_state`); writes ``spectral_xk``, ``spectral_xc`` (in place),
        ``spectral_calls`` and ``spectral_lambda``.
    """

    def __init__(self, state: SimState):
        self.state = state

    def critical_step(self):
        """``2 sqrt(m_eff/k_n)`` on the stiffest contact present or possible (SPEC 4).

        LM: the stiffness ratio ``k_n/m_eff`` is largest for the smallest particles (pair or wall).
        HM: the tangent grows with overlap; the bound uses the deepest current overlap or
        ``hertz_reference_overlap``, whichever is larger, on the smallest particle, and the stiffest
        contact of the last step. Wall contacts count only when the scene has walls.
        """
        m = self.state.material
        if self.state.mass_scaling_mode == "per_particle":
            return self._critical_step_per_particle()
        rmin = float(self.state.radius.min())
        mmin = m.density * 4 / 3 * np.pi * rmin**3 * self.state.mass_scaling
        if self.state.model == HERTZ:
            dref = self.state.hertz_reference_overlap
            cur = pair_overlaps(self.state)
            if len(cur):
                dref = max(dref, float(cur.max()))
            # pair of two smallest particles (r_eff = r_min / 2, m_eff = m_min / 2) and smallest
            # particle on a wall (r_eff = r_min, m_eff = m_min)
            km = self._stiffness_bound(dref, rmin / 2, m.E_star) / (mmin / 2)
            if len(self.state.walls.kind):
                km = max(km, self._stiffness_bound(dref, rmin, m.E_star_wall) / mmin)
        else:
            km = self._stiffness_bound(0.0, rmin, m.E_star) / mmin
        km = max(km, self.state.km_seen)
        return 2.0 / math.sqrt(km)

    def _stiffness_bound(self, overlap_ratio, r_eff, E_star):
        """:func:`dem.contact_laws.normal_stiffness_bound` of this simulation's law and material
        [N/m]."""
        m = self.state.material
        return float(
            normal_stiffness_bound(
                self.state.model,
                float(overlap_ratio),
                float(r_eff),
                float(E_star),
                float(m.youngs_modulus),
                float(m.stiffness_scaling),
            )
        )

    def _critical_step_per_particle(self):
        """The bound of :meth:`critical_step` for any masses: for a pair, ``k_n / m_eff`` is
        ``c (x_i r_j + x_j r_i) / (r_i + r_j)`` with ``x = r / m`` and ``c = 2 E* sqrt(delta /
        r_eff)``
        (HM) or ``4 beta E`` (LM), a weighted mean of ``c x_i`` and ``c x_j``: no pair is stiffer
        than
        the self-pair of the particle with the largest ``r / m``; a wall contact gives ``c_wall
        x``."""
        m = self.state.material
        x = float(np.max(self.state.radius / self.state.mass))
        if self.state.model == HERTZ:
            dref = self.state.hertz_reference_overlap
            cur = pair_overlaps(self.state)
            if len(cur):
                dref = max(dref, float(cur.max()))
            # k_n / r_eff (the bound with r_eff = 1) times r / m
            km = self._stiffness_bound(dref, 1.0, m.E_star) * x
            if len(self.state.walls.kind):
                km = max(km, self._stiffness_bound(dref, 1.0, m.E_star_wall) * x)
        else:
            km = self._stiffness_bound(0.0, 1.0, m.E_star) * x
        km = max(km, self.state.km_seen)
        return 2.0 / math.sqrt(km)

    def spectral_step(self):
        """The damped stability limit of the contacts present, from the whole assembly rather than
        one contact: the step with ``dt^2 lam_K + 2 dt lam_C = 4``, ``lam_K`` and ``lam_C`` the
        largest
        eigenvalues of ``M^-1 K`` and ``M^-1 C`` (normal contact stiffness and damping, walls
        included), estimated by warm-started power iteration (:func:`dem.kernels.spectral_radii`).

        The leap-frog takes the damping at the half-step velocity; for a mode of frequency ``w`` and
        damping rate ``g`` it is stable only if ``dt^2 w^2 + 2 dt g < 4``. On one contact with the
        damping ratio ``xi`` this is ``w dt < 2 (sqrt(1 + xi^2) - xi)`` (0.89 for ``xi = 0.9``),
        which
        the default ``safety`` 0.2 of :meth:`critical_step` keeps; but a particle caged by many
        stiff
        damped contacts (large necks at high density) has a damping rate several times that of one
        contact. Returns ``inf`` without contacts. Tangential springs and rotation are not
        included."""
        # keep every mode present in the warm starts (a new unstable region may appear elsewhere)
        for x in (self.state.spectral_xk, self.state.spectral_xc):
            x += 0.05 * self.state.spectral_x0
        particles, cell, pairs, walls, laws, _ = kernel_state(self.state)
        lam_k, lam_c = K.spectral_radii(
            particles,
            cell,
            pairs,
            walls,
            laws,
            self.state.spectral_xk,
            self.state.spectral_xc,
            SPECTRAL_ITERS if self.state.spectral_calls else SPECTRAL_ITERS_FIRST,
        )
        self.state.spectral_calls += 1
        self.state.spectral_lambda = (float(lam_k), float(lam_c))
        if lam_k <= 0.0:
            return math.inf
        return (math.sqrt(lam_c * lam_c + 4.0 * lam_k) - lam_c) / lam_k
