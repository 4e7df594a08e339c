"""Mass conservation by radius growth (dem.mass_conservation): volumes against the closed-form lens
of two spheres, the enclosed particle that has no solution, and the load the growth puts on a
Maxwell contact against the exact superposition."""

from __future__ import annotations

import math

import numpy as np
import pytest

from multisinter.dem import sintering as SN
from multisinter.dem.mass_conservation import (
    MAX_GROWTH,
    MassConservationError,
    grow_radii,
    own_caps,
)
from multisinter.dem.material import get_material
from multisinter.dem.simulation import ContactModel, Simulation


def _sim(pos, radii):
    return Simulation(
        np.asarray(pos, float),
        radii,
        get_material(),
        ContactModel("hertz"),
        H=np.eye(3) * 200e-6,
        periodic=[False] * 3,
        overlap_limit=None,
    )


def _lens(r1, r2, d):
    """Volume of the intersection of two spheres (closed form)."""
    h = r1 + r2 - d
    return math.pi * h * h * (d * d + 2 * d * (r1 + r2) - 3 * (r1 - r2) ** 2) / (12 * d)


def test_the_caps_of_a_pair_make_its_lens():
    R = 10e-6
    sim = _sim([[100e-6, 100e-6, 100e-6], [100e-6 + 1.5 * R, 100e-6, 100e-6]], [R, 0.8 * R])
    caps = own_caps(sim)
    assert caps.sum() == pytest.approx(_lens(R, 0.8 * R, 1.5 * R), rel=1e-12)
    # each sphere's part beyond the plane of the intersection circle, by quadrature of disk slices
    from scipy.integrate import quad

    x = ((1.5 * R) ** 2 + R**2 - (0.8 * R) ** 2) / (2 * 1.5 * R)  # centre 0 to the plane
    v0 = quad(lambda z: math.pi * (R**2 - z**2), x, R)[0]
    v1 = quad(lambda z: math.pi * ((0.8 * R) ** 2 - z**2), 1.5 * R - x, 0.8 * R)[0]
    assert caps == pytest.approx([v0, v1], rel=1e-9)
    assert caps[1] > caps[0]  # the smaller sphere loses the larger cap


def test_two_overlapping_spheres_grow_until_their_union_holds_both_volumes():
    R1, R2, d = 10e-6, 8e-6, 14e-6
    sim = _sim([[100e-6, 100e-6, 100e-6], [100e-6 + d, 100e-6, 100e-6]], [R1, R2])
    r_own = sim.radius0.copy()
    for _ in range(400):  # the fixed point: each call one step, at most MAX_STEP_GROWTH
        grow_radii(sim, r_own, 0.0, mode="particle")
    r1, r2 = sim.radius
    union = 4 / 3 * math.pi * (r1**3 + r2**3) - _lens(r1, r2, d)
    own = 4 / 3 * math.pi * (R1**3 + R2**3)
    # converged to round-off: the union (closed form) holds exactly the particles' own volumes
    assert union == pytest.approx(own, rel=1e-10)
    assert r1 > R1 and r2 > R2


def test_global_growth_in_a_die_makes_the_union_hold_the_volume():
    from multisinter.dem.measures import union_solid_fraction
    from multisinter.dem.scenes import _die_walls

    R, Rd, h = 10e-6, 60e-6, 60e-6
    pos = np.array(
        [[Rd - 0.7 * R, Rd, 30e-6], [Rd + 0.7 * R, Rd, 30e-6], [Rd, Rd + 1.2 * R, 30e-6]]
    )
    sim = Simulation(
        pos,
        [R, R, R],
        get_material(),
        ContactModel("hertz"),
        H=np.diag([2 * Rd, 2 * Rd, h]),
        periodic=[False] * 3,
        walls=_die_walls(Rd, h),
        overlap_limit=None,
    )
    r_own = sim.radius0.copy()
    V = math.pi * Rd**2 * h
    spacing = (
        R / 40
    )  # the grid's error on three spheres ~0.1 (h/r)^2 / sqrt(3) ~ 4e-5 (dem.measures)
    for _ in range(300):
        grow_radii(sim, r_own, 0.0, mode="global", spacing=spacing)
    own = 3 * 4 / 3 * math.pi * R**3
    assert union_solid_fraction(sim, spacing=spacing) * V == pytest.approx(own, rel=1e-3)
    assert np.ptp(sim.radius) == 0.0 and sim.radius[0] > R  # one factor for all


def test_an_enclosed_particle_has_no_solution_and_says_so():
    R, c = 10e-6, 100e-6
    pos = [[c, c, c]] + [
        [c + s * R * (k == 0), c + s * R * (k == 1), c + s * R * (k == 2)]
        for k in range(3)
        for s in (-1.0, 1.0)
    ]
    sim = _sim(pos, [R] * 7)
    # six neighbours at d = R: each cuts a cap of height R/2 from the centre particle, 94 % of its
    # volume in all, so it would have to grow by (1 + 0.938)^(1/3) - 1 = 24.7 % > MAX_GROWTH
    caps = own_caps(sim)
    assert caps[0] / (4 / 3 * math.pi * R**3) == pytest.approx(
        6 * (0.25 * 2.5 / 3) / (4 / 3), rel=1e-12
    )
    assert MAX_GROWTH < 0.247 * 3  # grown by a quarter, it overlaps yet more: it cannot catch up
    r_own = sim.radius0.copy()
    with pytest.raises(MassConservationError, match="particle 0 would grow by"):
        for _ in range(2000):
            grow_radii(sim, r_own, 0.0, mode="particle")


@pytest.mark.parametrize(
    "D_eff, regime", [(1e-40, "elastic"), (1e-22, "between"), (1e-12, "viscous")]
)
def test_growth_loads_a_maxwell_contact_by_the_exact_superposition(D_eff, regime):
    R, d = 10e-6, 19e-6
    sim = _sim([[100e-6, 100e-6, 100e-6], [100e-6 + d, 100e-6, 100e-6]], [R, R])
    sim.enable_sintering()
    h = sim.hist
    a = 3e-6
    h[0, SN.H_STATE], h[0, SN.H_A2], h[0, SN.H_NM], h[0, SN.H_DV] = 1.0, a * a, 0.0, 0.0
    sim.sprm[SN.S_DEFF] = D_eff
    T_c = 1e-6
    r_before = sim.radius.copy()
    grow_radii(sim, sim.radius0.copy(), T_c, mode="particle")
    dd = float(np.sum(sim.radius - r_before))
    assert dd > 0
    E_star = get_material().E_star
    r_eff = R / 2
    kn = (
        2 * E_star * max(a, math.sqrt(r_eff * (2 * R - d)))
    )  # flat punch of the neck (dem.sintering)
    eta = math.pi * a**4 / (8 * D_eff)
    x = T_c * kn / eta
    dN = eta * dd / T_c * -math.expm1(-x)  # dN/dt = kn (rate - N / eta) from 0 over T_c
    assert h[0, SN.H_NM] == pytest.approx(dN, rel=1e-9)
    assert h[0, SN.H_DV] == pytest.approx(dd - dN / kn, rel=1e-9, abs=1e-18)
    if regime == "elastic":
        assert h[0, SN.H_NM] == pytest.approx(kn * dd, rel=1e-6)
    elif regime == "viscous":
        assert h[0, SN.H_NM] == pytest.approx(eta * dd / T_c, rel=1e-6)
