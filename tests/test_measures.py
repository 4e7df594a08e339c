"""The union solid fraction of the die (dem.measures) against closed forms.

Two kinds of tolerance, both set by the grid spacing h (cells of sides <= h, half-diagonal
delta = sqrt(3)/2 h):

* an envelope that holds for every single evaluation: every cell whose centre lies in a set S lies
  within delta of S, and every point deeper than delta inside S lies in such a cell, so the covered
  volume lies between vol(S eroded by delta) and vol(S dilated by delta); for unions of balls these
  contain / are contained in the unions of the balls of radii r -/+ delta, whose volumes are the
  closed forms at shifted radii. Rigorous, but only first order in h.
* a statistical one, sharp: the number of lattice points in a set translated by a uniformly random
  vector over one cell has expectation vol / cell volume exactly. The mean over K random shifts of
  the spheres must therefore match the exact volume within 4 standard errors (sample standard
  deviation / sqrt(K)); the seeds are fixed, so the tests are deterministic.
"""

import math

import numpy as np
import pytest

from multisinter.dem.measures import (
    DEFAULT_SPACING_FRACTION,
    default_spacing,
    union_solid_fraction,
    union_sums,
)

R = 15e-6  # die radius; the axis at (R, R) as in dem.scenes._die_walls
Z0, Z1 = 2e-6, 32e-6  # punch planes
DIE = dict(centre=(R, R), die_radius=R, z_bottom=Z0, z_top=Z1)
VD = math.pi * R**2 * (Z1 - Z0)
ZC = 0.5 * (Z0 + Z1)


def sphere(r):
    return 4.0 / 3.0 * math.pi * r**3


def lens(r1, r2, d):
    """Volume of the lens of two overlapping spheres (as in Simulation.overlap_volume)."""
    return (
        math.pi * (r1 + r2 - d) ** 2 * (d * d + 2 * d * (r1 + r2) - 3 * (r1 - r2) ** 2) / (12 * d)
    )


def cap(r, t):
    """Volume of a spherical cap of height t."""
    return math.pi * t * t * (3 * r - t) / 3


def cells(h, z0=Z0, z1=Z1, r=R):
    """The cell sides the measure uses for spacing h."""
    nx, nz = math.ceil(2 * r / h), math.ceil((z1 - z0) / h)
    return np.array([2 * r / nx, 2 * r / nx, (z1 - z0) / nz]), nz


def delta(h):
    return 0.5 * float(np.linalg.norm(cells(h)[0]))


def shifted(centres, radii, exact, h, K, seed, axes=(0, 1, 2)):
    """Errors ``f V_die - exact(u)`` over K uniform random shifts ``u`` of the spheres by up to one
    cell along ``axes``: (mean, standard error, the errors)."""
    rng = np.random.default_rng(seed)
    c, _ = cells(h)
    e = []
    for _ in range(K):
        u = np.zeros(3)
        u[list(axes)] = rng.uniform(0.0, 1.0, len(axes)) * c[list(axes)]
        e.append(union_solid_fraction(centres + u, radii, spacing=h, **DIE) * VD - exact(u))
    e = np.asarray(e)
    return float(e.mean()), float(e.std(ddof=1) / math.sqrt(K)), e


def test_single_sphere_inside():
    r = 5e-6
    h = r / 8
    c = np.array([[R + 0.3e-6, R - 0.2e-6, ZC + 0.1e-6]])
    f = union_solid_fraction(c, [r], spacing=h, **DIE)
    dl = delta(h)
    # envelope (module docstring), the die volume exact to 1e-9 (the circle-cell fractions)
    assert sphere(r - dl) / VD * (1 - 1e-8) <= f <= sphere(r + dl) / VD * (1 + 1e-8)
    mean, se, e = shifted(c, np.array([r]), lambda u: sphere(r), h, K=64, seed=1)
    assert abs(mean) <= 4 * se
    assert se < 2e-3 * sphere(r)  # the test resolves a 1 % bias
    assert np.max(np.abs(e)) < 0.04 * sphere(
        r
    )  # r / h = 8: measured up to 0.020 over the 64 shifts


def test_two_overlapping_spheres_count_the_lens_once():
    r1, r2, d = 5e-6, 4e-6, 6e-6
    c = np.array([[R - 3e-6, R + 0.5e-6, ZC], [R + 3e-6, R + 0.5e-6, ZC]])
    rad = np.array([r1, r2])

    def union(a, b):
        return sphere(a) + sphere(b) - lens(a, b, d)

    h = r2 / 8
    dl = delta(h)
    f = union_solid_fraction(c, rad, spacing=h, **DIE)
    assert (
        union(r1 - dl, r2 - dl) / VD * (1 - 1e-8) <= f <= union(r1 + dl, r2 + dl) / VD * (1 + 1e-8)
    )
    mean, se, _ = shifted(c, rad, lambda u: union(r1, r2), h, K=64, seed=2)
    assert abs(mean) <= 4 * se
    assert lens(r1, r2, d) > 20 * se  # counting the lens twice would fail by far


def test_spheres_cut_by_the_punch_planes():
    """One sphere cut by the bottom punch, one by the top. Shifts in x, y only: for each z level of
    the grid the mean disc section is then exact, so the reference is the midpoint rule in z of the
    section areas pi (r^2 - (z - z_c)^2). The spheres are placed so that their far poles lie on cell
    faces: every cell of the support is then a full cell of the quadratic, where the midpoint rule
    errs by exactly pi hz^3 / 12, and the reference is the closed-form capped volume plus that."""
    r = 5e-6
    h = r / 8
    (_, _, hz), nz = cells(h)
    n = 11  # cells between the punch and the pole
    a = n * hz - r  # centre height above the bottom punch (pole at Z0 + 11 hz)
    assert 0 < a < r
    c = np.array([[R - 7e-6, R, Z0 + a], [R + 7e-6, R, Z1 - a]])
    rad = np.array([r, r])
    capped = 2 * (sphere(r) - cap(r, r - a))
    zk = Z0 + (np.arange(nz) + 0.5) * hz
    mid = sum(float(np.sum(np.pi * np.maximum(r * r - (zk - z) ** 2, 0.0)) * hz) for z in c[:, 2])
    assert mid == pytest.approx(capped + 2 * n * math.pi * hz**3 / 12, rel=1e-12)
    mean, se, _ = shifted(c, rad, lambda u: mid, h, K=64, seed=3, axes=(0, 1))
    assert abs(mean) <= 4 * se
    assert cap(r, r - a) > 20 * se
    # the envelope: the cells tile the slab, so the covered cells lie between the slab parts of
    # the balls of radii r -/+ delta
    dl = delta(h)
    f = union_solid_fraction(c, rad, spacing=h, **DIE)
    lo, hi = (2 * (sphere(s) - cap(s, s - a)) for s in (r - dl, r + dl))
    assert lo / VD * (1 - 1e-8) <= f <= hi / VD * (1 + 1e-8)


def _monte_carlo(centres, radii, n, seed, inside=lambda p: np.ones(len(p), bool)):
    """Volume of the union of the spheres (and ``inside``) by uniform sampling of its bounding box:
    (estimate, standard error)."""
    rng = np.random.default_rng(seed)
    lo, hi = (centres - radii[:, None]).min(0), (centres + radii[:, None]).max(0)
    box = float(np.prod(hi - lo))
    hits = 0
    for _ in range(n // 500_000):
        p = lo + rng.random((500_000, 3)) * (hi - lo)
        d2 = ((p[:, None, :] - centres[None, :, :]) ** 2).sum(-1)
        hits += int(np.count_nonzero((d2 <= radii**2).any(1) & inside(p)))
    q = hits / n
    return box * q, box * math.sqrt(q * (1 - q) / n)


def test_three_spheres_beyond_the_pairwise_correction():
    """Three spheres at mutual distance r share a region: volume minus the three lenses (the
    correction of Simulation.overlap_volume) undershoots the union by the triple intersection."""
    r = 5e-6
    rad = np.full(3, r)
    ang = np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
    c = np.column_stack(
        [R + r / math.sqrt(3) * np.cos(ang), R + r / math.sqrt(3) * np.sin(ang), np.full(3, ZC)]
    )
    pairwise = 3 * sphere(r) - 3 * lens(r, r, r)
    mc, se_mc = _monte_carlo(c, rad, 2_000_000, seed=4)
    h = r / 8
    mean, se, e = shifted(c, rad, lambda u: mc, h, K=32, seed=5)
    tol = 4 * math.hypot(se, se_mc)
    assert abs(mean) <= tol
    assert mc - pairwise > 10 * tol  # the triple region, 7.1 % of the union
    # a single evaluation at the default spacing, d_min / 8 (= r / 4 here: errors of a few % for a
    # handful of spheres, measured 4.1 % here), is above the pairwise bound
    f = union_solid_fraction(c, rad, **DIE)
    assert f * VD - pairwise > 0.5 * (mc - pairwise)


def test_sphere_through_the_die_wall():
    """A sphere pressed 2 um into the die wall: its part inside the cylinder (no closed form)
    against Monte Carlo. The wall columns count with their exact area inside the circle, so the
    grid's die volume is exact; the sphere is placed at random angles about the axis and random
    heights (the exact volume does not change), which randomises its position relative to the
    grid. Measured mean errors -2e-4 (r/8), -6e-4 (r/16) of the sphere, within the Monte Carlo's
    standard error 7e-4: no bias of the wall columns is resolved."""
    r, pen = 5e-6, 2e-6
    rad = np.array([r])
    rr = R - r + pen  # distance of the centre from the axis

    def in_die(p):
        return (p[:, 0] - R) ** 2 + (p[:, 1] - R) ** 2 <= R * R

    mc, se_mc = _monte_carlo(np.array([[R + rr, R, ZC]]), rad, 2_000_000, seed=6, inside=in_die)
    assert (
        mc < sphere(r) - cap(r, pen) - 10 * se_mc
    )  # the concave side: more than the plane cap is cut
    h = r / 8
    rng = np.random.default_rng(7)
    e = []
    for _ in range(64):
        th, u = rng.uniform(0, 2 * np.pi), rng.uniform(0, 1) * cells(h)[0][2]
        c = np.array([[R + rr * math.cos(th), R + rr * math.sin(th), ZC + u]])
        e.append(union_solid_fraction(c, rad, spacing=h, **DIE) * VD - mc)
    se = float(np.std(e, ddof=1)) / 8
    assert abs(float(np.mean(e))) <= 4 * math.hypot(se, se_mc)


def test_convergence_under_halving_the_spacing():
    """RMS error over random shifts of the two-sphere union: measured 2.3e-2, 6.3e-3, 2.2e-3, 5.8e-4
    at d_min / 4, 8, 16, 32, ratios 2.8-3.9 per halving
    (second order, the lattice-point error of a smooth surface); asserted > 2."""
    r1, r2, d = 5e-6, 4e-6, 6e-6
    c = np.array([[R - 3e-6, R + 0.5e-6, ZC], [R + 3e-6, R + 0.5e-6, ZC]])
    U = sphere(r1) + sphere(r2) - lens(r1, r2, d)
    rms = []
    for div in (4, 8, 16, 32):
        _, _, e = shifted(c, np.array([r1, r2]), lambda u: U, 2 * r2 / div, K=32, seed=10 + div)
        rms.append(math.sqrt(float(np.mean(e**2))) / U)
    assert all(a > 2 * b for a, b in zip(rms, rms[1:])), rms
    assert rms[1] < 1e-2  # d_min / 8: below 1 % for two spheres


def _packing(n, seed):
    """Random, overlapping spheres in the die, some cut by the punches and the wall."""
    rng = np.random.default_rng(seed)
    rad = rng.uniform(2.5e-6, 4e-6, n)
    rho = R * np.sqrt(rng.random(n))
    phi = rng.uniform(0, 2 * np.pi, n)
    pos = np.column_stack([R + rho * np.cos(phi), R + rho * np.sin(phi), rng.uniform(Z0, Z1, n)])
    return pos, rad


def test_packing_converges_and_matches_the_default():
    pos, rad = _packing(60, seed=8)
    h0 = default_spacing(rad)
    assert h0 == DEFAULT_SPACING_FRACTION * 2 * rad.min()
    ref = union_solid_fraction(pos, rad, spacing=h0 / 4, **DIE)
    err = [abs(union_solid_fraction(pos, rad, spacing=h0 * s, **DIE) - ref) for s in (2, 1, 0.5)]
    # many spheres: the errors of the individual surfaces (up to 2e-2 of each sphere at d_min / 8,
    # of either sign) average out; measured 1.1e-3, 2.4e-4, 2.8e-5 at d_min / 4, 8, 16 (fraction
    # 0.30)
    assert max(err) < 2e-3, err
    assert err[1] < 5e-4
    assert union_solid_fraction(pos, rad, **DIE) == union_solid_fraction(
        pos, rad, spacing=h0, **DIE
    )


def test_never_above_one_and_monotone_in_the_radii():
    pos, rad = _packing(150, seed=9)  # sum of the sphere volumes: 1.09 V_die, union 0.61
    f = union_solid_fraction(pos, rad, spacing=0.5e-6, **DIE)
    big = union_solid_fraction(pos, 1.5 * rad, spacing=0.5e-6, **DIE)
    assert np.sum(4 / 3 * np.pi * (1.5 * rad) ** 3) / VD > 3  # mass / volume would be far above 1
    assert f <= big <= 1.0  # every point marked for r is marked for 1.5 r
    assert big > 0.9  # measured 0.92
    # the whole die inside one sphere: exactly 1
    assert union_solid_fraction([[R, R, ZC]], [60e-6], spacing=1e-6, **DIE) == 1.0
    # the weights make the grid's die volume the exact one
    (hx, hy, hz), nz = cells(1e-6)
    nx = round(2 * R / hx)
    _, total = union_sums(np.array([[R, R, ZC]]), np.array([1e-6]), R, R, R, Z0, Z1, nx, nx, nz)
    assert total * hx * hy * hz == pytest.approx(VD, rel=1e-9)


def test_simulation_input_and_deterministic():
    from multisinter.dem.material import get_material
    from multisinter.dem.scenes import _die_walls
    from multisinter.dem.simulation import ContactModel, Simulation

    pos, rad = _packing(30, seed=11)
    rad = 0.5 * rad
    Rd, h = 20e-6, 40e-6
    pos = pos - [R, R, Z0] + [Rd, Rd, 4e-6]
    sim = Simulation(
        pos,
        rad,
        get_material(),
        ContactModel("hertz"),
        H=np.diag([2 * Rd, 2 * Rd, h]),
        periodic=[False] * 3,
        walls=_die_walls(Rd, h),
        overlap_limit=10.0,
    )
    sim.walls.radius[2] = 1.01 * Rd  # an expanded die, as hot_pressing sets it: read from the walls
    pos0 = sim.pos.copy()
    f = union_solid_fraction(sim)
    assert f == union_solid_fraction(
        pos0, rad, centre=(Rd, Rd), die_radius=1.01 * Rd, z_bottom=0.0, z_top=h
    )
    assert f == union_solid_fraction(sim)
    assert np.array_equal(sim.pos, pos0)  # only reads
    with pytest.raises(ValueError, match="only spacing"):
        union_solid_fraction(sim, rad)


def test_core_of_the_die():
    """The core (``margin`` inside the die wall and both punches) against the closed form: one
    sphere
    inside the core covers 4/3 pi r^3 of pi (R - m)^2 (H - 2 m), within the envelope of radii
    r -/+ delta (delta the half-diagonal of a cell); a second sphere in the wall layer adds nothing
    to the core; no core when the margin reaches the radius or half the height."""
    from multisinter.dem.material import get_material
    from multisinter.dem.measures import core_union_solid_fraction
    from multisinter.dem.scenes import _die_walls
    from multisinter.dem.simulation import ContactModel, Simulation

    Rd, H, m, r, h = 20e-6, 40e-6, 5e-6, 8e-6, 0.25e-6
    pos = np.array([[Rd, Rd, 0.5 * H], [Rd, Rd + 17e-6, 2.5e-6]])  # the second: in the layer
    rad = np.array([r, 2.4e-6])
    sim = Simulation(
        pos,
        rad,
        get_material(),
        ContactModel("hertz"),
        H=np.diag([2 * Rd, 2 * Rd, H]),
        periodic=[False] * 3,
        walls=_die_walls(Rd, H),
        overlap_limit=10.0,
    )
    Vc = math.pi * (Rd - m) ** 2 * (H - 2 * m)
    d = 0.5 * math.sqrt(3.0) * h
    f = core_union_solid_fraction(sim, m, spacing=h)
    assert sphere(r - d) / Vc <= f <= sphere(r + d) / Vc
    # the grid error of one sphere is about 0.1 (h / r)^2 = 1e-4 rms (dem.measures): 20x margin
    assert f == pytest.approx(sphere(r) / Vc, rel=2e-3)
    whole = union_solid_fraction(sim, spacing=h)
    assert whole < f  # the layer's sphere adds less than the core's volume share removes
    assert math.isnan(core_union_solid_fraction(sim, Rd, spacing=h))
    assert math.isnan(core_union_solid_fraction(sim, 0.5 * H, spacing=h))
    with pytest.raises(ValueError, match="margin must be >= 0"):
        core_union_solid_fraction(sim, -1e-6)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(spacing=0.0), "spacing must be > 0"),
        (dict(spacing=float("nan")), "spacing must be > 0"),
        (dict(spacing=1e-9), "MAX_GRID_POINTS"),
        (dict(die_radius=-1.0), "die_radius must be > 0"),
        (dict(z_top=Z0), "z_bottom < z_top"),
        (dict(centre=(1.0,)), "centre must be two"),
        (dict(radii=[1e-6, 1e-6]), r"radii must have shape \(1,\)"),
        (dict(radii=[-1e-6]), "radii finite and > 0"),
        (dict(positions=[[0.0, 0.0]]), r"shape \(N, 3\)"),
        (dict(z_bottom=None), "give z_bottom too"),
    ],
)
def test_bad_input(kw, match):
    args = dict(positions=[[R, R, ZC]], radii=[1e-6], **DIE)
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        union_solid_fraction(args.pop("positions"), args.pop("radii"), **args)
