"""Mass conservation of overlapping spheres by radius growth (after Olmos, Martin and Bouvard).

Spheres that sinter approach and overlap; the lens volume of an overlap is counted by both
spheres, so without a correction the solid volume the packing occupies (the union of the
spheres) shrinks while the mass stays: ``sum(m) / (rho V)`` passes 1 and the union solid fraction
saturates far below it (measured on the 300-particle die: 1.07 against 0.83). In the real powder
the matter of the overlap moves to the neck and the pore surfaces. Here it is returned to the
particles: each particle ``i`` grows so that the volume it owns, its sphere less the caps cut off
by its neighbours and by the walls, stays its own volume ``V_i(T) = 4/3 pi (r_i0 (1 + alpha (T -
T_0)))^3``:

    4/3 pi r_i^3 - sum_j cap_ij - sum_w cap_iw = V_i(T)        (one fixed-point step per call)

with ``cap_ij`` the cap of sphere ``i`` beyond the plane of the intersection circle (height
``h_i = r_i - (d^2 + r_i^2 - r_j^2) / (2 d)``; the two caps of a pair make its lens) and the
wall caps as in :meth:`dem.simulation.Simulation.overlap_volume`. The growth is applied between
chunks of steps; it lags the overlap by one chunk.

**Measured limit.** Where the pores around a particle close, growing gains it as much overlap as
volume and the fixed point has no solution: on the 300-particle die at 30 MPa (paper law, cap
"creep", dH_gb 165 kJ/mol) the largest growth ran away in the hold (0.1 -> 1.1 -> 13) and the
step collapsed. A growth above :data:`MAX_GROWTH` therefore stops the run with
:class:`MassConservationError`, naming the particle. The option serves the moderate densities of
free or low-pressure sintering, not the last pores (SPEC 10: the sphere model's limit).

The growth loads the contacts as a growth of the overlap ``delta`` at the rate ``(dr_i + dr_j) /
T_c`` over the chunk duration ``T_c`` (the kernel's rate of the overlap includes the radii's own
rate the same way for thermal expansion, SPEC 3.2): a Kelvin-Voigt or bonded contact sees it in
its elastic overlap at once; a Maxwell contact gets the exact superposition of that rate on its
branch, ``dN_M = eta (d_delta / T_c) (1 - exp(-T_c k_n / eta))`` (elastic ``k_n d_delta`` when
``T_c << tau``, viscous ``eta d_delta / T_c`` when ``T_c >> tau``), and its viscous overlap the
rest, ``d_delta_v = d_delta - dN_M / k_n``. So the growth pushes the particles apart where they
overlap, and the approach slows as the pores close: the union and ``sum(m) / (rho V)`` stay
together and below 1.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import sintering as SN
from .layout import TH_ALPHA, TH_T0
from .measures import _die_geometry, union_solid_fraction
from .simulation import SimulationError

__all__ = [
    "own_caps",
    "grow_radii",
    "needs_rebuild",
    "MAX_GROWTH",
    "MAX_STEP_GROWTH",
    "MODES",
    "MassConservationError",
]

MAX_GROWTH = 0.5  # relative radius growth beyond which the growth is taken to have no solution
MAX_STEP_GROWTH = 1e-3  # largest relative radius growth per call (per chunk of steps)


class MassConservationError(SimulationError):
    """The growth has no solution: a particle enclosed by its neighbours gains as much overlap as
    volume when it grows (measured on the 300-particle die, 30 MPa, dH_gb 165 kJ/mol: the largest
    growth ran 0.1 -> 1.1 -> 13 within the hold, then the step collapsed)."""


def own_caps(sim) -> np.ndarray:
    """Per particle: the volume of its sphere inside its neighbours (its cap of every overlapping
    pair) plus the caps cut off by the walls [m^3]."""
    n = len(sim.radius)
    caps = np.zeros(n)
    r = sim.radius
    if len(sim.pi):
        d = np.linalg.norm(sim.branch_vectors(), axis=1)
        ri, rj = r[sim.pi], r[sim.pj]
        k = (ri + rj - d > 0) & (d > np.abs(ri - rj))
        d, ri, rj = d[k], ri[k], rj[k]
        xi = (d * d + ri * ri - rj * rj) / (
            2 * d
        )  # centre i to the plane of the intersection circle
        hi, hj = ri - xi, rj - (d - xi)
        np.add.at(caps, sim.pi[k], np.pi * hi**2 * (3 * ri - hi) / 3)
        np.add.at(caps, sim.pj[k], np.pi * hj**2 * (3 * rj - hj) / 3)
    for w in range(len(sim.walls.kind)):
        h = np.clip(sim.wall_overlaps(w) * r, 0.0, 2 * r)
        caps += np.pi * h**2 * (3 * r - h) / 3
    return caps


MODES = ("global", "particle")


def grow_radii(
    sim, radius_solid0: np.ndarray, chunk_time: float, mode: str = "global", spacing=None
) -> float:
    """One fixed-point step of the growth (module docstring): sets ``sim.radius0`` / ``sim.radius``
    and loads the contacts with the growth over ``chunk_time`` (simulated seconds of the chunk just
    run). ``radius_solid0``: the particles' own radii at T_0 (the packing's). ``mode``:
    ``"particle"`` each particle keeps its own volume (its sphere less its caps); ``"global"`` (the
    default) every radius grows by one factor so that the union of the spheres inside the die
    (:func:`dem.measures.union_solid_fraction`, grid ``spacing``) holds the particles' total volume.
    At most :data:`MAX_STEP_GROWTH` per call. Returns the largest relative growth of a radius so
    far, ``max(r0 / r_solid0) - 1``."""
    if mode not in MODES:
        raise ValueError(f"mass conservation mode must be one of {', '.join(MODES)}, got {mode!r}")
    th = 1.0 + float(sim.thermal[TH_ALPHA]) * (sim.temperature() - float(sim.thermal[TH_T0]))
    r_own = radius_solid0 * th
    if mode == "particle":
        caps = own_caps(sim)
        r_new = np.cbrt(r_own**3 + 3.0 * caps / (4.0 * np.pi))
    else:
        _, _, R, z0, z1 = _die_geometry(sim)
        v_union = union_solid_fraction(sim, spacing=spacing) * np.pi * R * R * (z1 - z0)
        v_own = 4.0 / 3.0 * np.pi * float(np.sum(r_own**3))
        r_new = sim.radius * np.cbrt(max(v_own / v_union, 1.0))
    r_new = np.clip(
        r_new, sim.radius, sim.radius * (1.0 + MAX_STEP_GROWTH)
    )  # never shrinks, grows gradually
    g = r_new / r_own - 1.0
    if g.max() > MAX_GROWTH:
        i = int(np.argmax(g))
        where = (
            f"particle {i} would grow by {g[i]:.1%} (> {MAX_GROWTH:.0%}) to return the overlap "
            "volume, its "
            "neighbours enclose it"
            if mode == "particle"
            else f"the radii would grow by {g[i]:.1%} (> {MAX_GROWTH:.0%}) and the union of the "
            "spheres still not hold "
            "the particles' volume"
        )
        raise MassConservationError(
            f"mass conservation by radius growth has no solution here: {where} (the pores are "
            "closed around "
            "overlapping spheres): the sphere model's limit; run without mass_conservation",
            sim.step,
            sim.t,
            None,
        )
    dr = r_new - sim.radius
    if len(sim.pi) and sim.sprm is not None and chunk_time > 0:
        h = sim.hist
        dd = dr[sim.pi] + dr[sim.pj]
        maxwell = h[:, SN.H_STATE] == SN.SINTERING
        if maxwell.any():
            c = np.flatnonzero(maxwell)
            ri, rj = sim.radius[sim.pi[c]], sim.radius[sim.pj[c]]
            r_eff = ri * rj / (ri + rj)
            a = np.sqrt(h[c, SN.H_A2])
            d = np.linalg.norm(sim.branch_vectors()[c], axis=1)
            delta = ri + rj - d
            m = sim.material
            kn = _maxwell_stiffnesses(
                sim.model,
                a,
                delta - h[c, SN.H_DV],
                delta,
                r_eff,
                m.E_star,
                m.youngs_modulus,
                m.stiffness_scaling,
            )
            eta = _viscosities(a, float(sim.sprm[SN.S_DEFF]))
            rate = dd[c] / chunk_time
            with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
                x = np.where(eta > 0, chunk_time * kn / np.where(eta > 0, eta, 1.0), np.inf)
                dN = np.where(eta > 0, eta * rate * -np.expm1(-np.minimum(x, 700.0)), 0.0)
            h[c, SN.H_NM] += dN
            h[c, SN.H_DV] += dd[c] - dN / kn
    sim.radius0 = (
        r_new / th
    )  # a new array: the packing's radii (often the same array) stay as they are
    sim.radius[:] = r_new
    return float(np.max(sim.radius0 / radius_solid0) - 1.0)


@njit(cache=True)
def _viscosities(a, D_eff):
    """:func:`dem.sintering.gb_viscosity` (Eq. 14) of each listed contact [N s/m]."""
    eta = np.empty(a.shape[0])
    for q in range(a.shape[0]):
        eta[q] = SN.gb_viscosity(a[q], D_eff)
    return eta


@njit(cache=True)
def _maxwell_stiffnesses(model, a, delta_e, delta, r_eff, E_star, E, beta):
    """:func:`dem.sintering.maxwell_stiffness` of each listed contact [N/m]."""
    k = np.empty(a.shape[0])
    for q in range(a.shape[0]):
        k[q] = SN.maxwell_stiffness(model, a[q], delta_e[q], delta[q], r_eff[q], E_star, E, beta)
    return k


def needs_rebuild(sim, radius_at_rebuild: np.ndarray) -> bool:
    """Whether the radii grew so much since the neighbour list was built (``radius_at_rebuild``)
    that a pair within reach could be missing: more than a quarter of the Verlet skin."""
    return (
        bool(np.max(sim.radius - radius_at_rebuild) > 0.25 * sim.skin)
        if len(radius_at_rebuild)
        else False
    )
