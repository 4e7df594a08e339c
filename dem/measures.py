"""Measures of a DEM state that need more than sums over particles and contacts (SPEC 7).

:func:`union_solid_fraction` is the solid fraction of the die as a volume: the fraction of the
die cylinder (radius ``R`` about a vertical axis, between the bottom and top punch planes
``z0 < z1``) covered by the *union* of the spheres. ``sum(m) / (rho_theo V)`` counts every overlap
lens twice and can exceed 1; the pairwise correction of
:meth:`dem.simulation.Simulation.overlap_volume` (volume minus lenses minus wall caps) is a
Bonferroni lower bound that undershoots where three spheres share a point. The union volume
counts every point once, so the fraction lies in [0, 1] however far the packing is compressed.

Method: the bounding box of the cylinder is tiled by ``nx x ny x nz`` cells of sides
``hx, hy, hz <= spacing`` (``n = ceil(length / spacing)``, so the grid fits the box and the punch
planes are cell faces); the sample points are the cell centres. For each sphere the points inside
it (``|x - c|^2 <= r^2``) are marked in a ``uint8`` mask (a loop over the columns of the sphere's
bounding box, the z range of each column from its chord). A column counts with ``w``, the exact
fraction of its cross-section inside the die circle (1 inside, 0 outside, the circle-rectangle
area at the wall), so that the grid's die volume is exactly ``pi R^2 (z1 - z0)``: the fraction is
``sum w m / sum w nz`` (``m`` marked points of the column), never above 1 (``m <= nz``, the two
sums accumulated alike) and non-decreasing in the radii. Weighting matters: plain counts (marked
points over the points inside the cylinder) carry the staircase error of the discrete cylinder,
2.4e-4 on the dense 300-particle die below at the default spacing, against 2e-5 with the
weights. Serial, one fixed loop order: deterministic.

Memory: one byte per grid point, ``(2R / h)^2 (z1 - z0) / h``: the paper's die (1751 particles,
200 um, fill height 0.197 mm, smallest diameter 5.3 um) at the default ``h = d_min / 8 = 0.66 um``
has 302 x 302 x 297 points, 27 MB (at most 32 MB for ``d_min = 5 um``, the size distribution's
lower cut). Cost: ``pi/6 (d/h)^3`` writes per sphere (a memset per column) plus one pass over the
mask: 2.8 ms for 300 particles in the 120 um die, 15 ms for the 1751-particle die (one core).

Discretisation error, measured by refinement against ``h = d_min / 40`` (300) and ``d_min / 27``
(1751) on hot-pressing states (the ends of the runs of ``neck_cap="none"``, ``dH_gb = 150 kJ/mol``,
per-particle mass scaling; and the 1751 loose packing):

    spacing     300, end (0.807)   1751, loose (0.604)   1751, end (0.867)
    d_min / 4   +6.7e-5            -4.9e-5               +1.8e-4
    d_min / 6   +1.5e-4            -3.3e-5               +4.0e-5
    d_min / 8   +2.1e-5            +2.4e-5               +8.7e-6
    d_min / 16  -5.7e-5            -4.3e-6               -6.9e-6

The errors of the individual spheres (relative volume error, rms over grid offsets, about
``0.1 (h / r)^2``: 6e-3 at ``r / h = 4``, 2e-3 at 8) are of either sign and average out, so the
error of the fraction is about ``0.1 f (h / r)^2 / sqrt(N)``: a few 1e-5 for these dies, but a few
1e-3 for a handful of spheres at ``r / h = 4`` (give a finer ``spacing`` there). From record to
record
of one run it varies more than the table suggests: the 40 records of the 300-particle die of
``tests/test_dem_hot_pressing.py`` lay within -1.1e-4 .. +1.1e-4 of the pairwise bound while that
bound is tight (loading and heating, no triple overlaps).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "union_solid_fraction",
    "core_union_solid_fraction",
    "union_sums",
    "default_spacing",
    "DEFAULT_SPACING_FRACTION",
    "CORE_MARGIN_DIAMETERS",
    "MAX_GRID_POINTS",
]

#: the default grid spacing as a fraction of the smallest particle diameter
DEFAULT_SPACING_FRACTION = 1.0 / 8.0
#: the margin of :func:`core_union_solid_fraction` from every wall, in mean particle diameters
CORE_MARGIN_DIAMETERS = 1.0
#: the largest mask (bytes = points) :func:`union_solid_fraction` allocates
MAX_GRID_POINTS = 2**30


@njit(cache=True)
def _quadrant_area(x, y, R):
    """Area of the disk ``X^2 + Y^2 <= R^2`` within ``[0, x] x [0, y]`` (``x, y >= 0``)."""
    x = min(x, R)
    y = min(y, R)
    s = math.sqrt(max(R * R - y * y, 0.0))  # where the circle crosses Y = y
    if x <= s:
        return x * y
    # y s plus the area under the circle from s to x: F(t) = (t sqrt(R^2 - t^2) + R^2 asin(t / R)) /
    # 2
    fx = 0.5 * (x * math.sqrt(max(R * R - x * x, 0.0)) + R * R * math.asin(min(x / R, 1.0)))
    fs = 0.5 * (s * math.sqrt(max(R * R - s * s, 0.0)) + R * R * math.asin(min(s / R, 1.0)))
    return y * s + fx - fs


@njit(cache=True)
def _signed_area(x, y, R):
    """Signed area of the disk within the rectangle spanned by the origin and ``(x, y)``."""
    sx = 1.0 if x >= 0.0 else -1.0
    sy = 1.0 if y >= 0.0 else -1.0
    return sx * sy * _quadrant_area(abs(x), abs(y), R)


@njit(cache=True)
def _cell_disk_fraction(xa, xb, ya, yb, R):
    """Fraction of the cell ``[xa, xb] x [ya, yb]`` (coordinates about the disk centre) inside the
    disk of radius ``R``: exactly 1 or 0 for cells wholly inside or outside, else the closed
    form."""
    fx = max(xa * xa, xb * xb)
    fy = max(ya * ya, yb * yb)
    if fx + fy <= R * R:
        return 1.0
    nx = 0.0 if xa <= 0.0 <= xb else min(xa * xa, xb * xb)
    ny = 0.0 if ya <= 0.0 <= yb else min(ya * ya, yb * yb)
    if nx + ny >= R * R:
        return 0.0
    a = (
        _signed_area(xb, yb, R)
        - _signed_area(xa, yb, R)
        - _signed_area(xb, ya, R)
        + _signed_area(xa, ya, R)
    )
    return min(1.0, max(0.0, a / ((xb - xa) * (yb - ya))))


@njit(cache=True)
def union_sums(pos, radius, cx, cy, R, z0, z1, nx, ny, nz):
    """The sampled union: ``(covered, total)`` with ``covered = sum_columns w m`` and ``total = nz
    sum_columns w``, where ``m`` is the number of cell centres of a column covered by a sphere and
    ``w`` the fraction of the column's cross-section inside the die circle (1 inside, 0 outside,
    the exact circle-rectangle fraction at the wall). The grid tiles ``[cx - R, cx + R] x
    [cy - R, cy + R] x [z0, z1]`` with ``nx x ny x nz`` cells; ``total hx hy hz`` is the die volume
    ``pi R^2 (z1 - z0)``. ``pos`` (N, 3) and ``radius`` (N,) in m. Deterministic (serial)."""
    hx = 2.0 * R / nx
    hy = 2.0 * R / ny
    hz = (z1 - z0) / nz
    x0 = cx - R
    y0 = cy - R
    mask = np.zeros((nx, ny, nz), dtype=np.uint8)
    for p in range(pos.shape[0]):
        r = radius[p]
        px = pos[p, 0]
        py = pos[p, 1]
        pz = pos[p, 2]
        r2 = r * r
        # index ranges of the centres x0 + (i + 1/2) hx within [px - r, px + r]
        i_lo = max(0, int(math.ceil((px - r - x0) / hx - 0.5)))
        i_hi = min(nx - 1, int(math.floor((px + r - x0) / hx - 0.5)))
        j_lo = max(0, int(math.ceil((py - r - y0) / hy - 0.5)))
        j_hi = min(ny - 1, int(math.floor((py + r - y0) / hy - 0.5)))
        for i in range(i_lo, i_hi + 1):
            dx = x0 + (i + 0.5) * hx - px
            dx2 = dx * dx
            for j in range(j_lo, j_hi + 1):
                dy = y0 + (j + 0.5) * hy - py
                rho2 = dx2 + dy * dy
                if rho2 > r2:
                    continue
                c = math.sqrt(r2 - rho2)  # half chord of the column
                k_lo = max(0, int(math.ceil((pz - c - z0) / hz - 0.5)))
                k_hi = min(nz - 1, int(math.floor((pz + c - z0) / hz - 0.5)))
                if k_hi >= k_lo:
                    mask[i, j, k_lo : k_hi + 1] = 1  # a memset: twice as fast as the element loop
    covered = 0.0
    total = (
        0.0  # summed like covered, term by term, so that covered <= total holds in floating point
    )
    for i in range(nx):
        xa = -R + i * hx
        for j in range(ny):
            ya = -R + j * hy
            w = _cell_disk_fraction(xa, xa + hx, ya, ya + hy, R)
            if w <= 0.0:
                continue
            m = 0
            for k in range(nz):
                m += mask[i, j, k]
            covered += w * m
            total += w * nz
    return covered, total


def _die_geometry(sim):
    """``(cx, cy, R, z0, z1)`` of a simulation with the die walls ``bottom``, ``top`` (planes with
    normals +z, -z) and ``die`` (a cylinder along z), as built by ``dem.scenes._die_walls``."""
    W = sim.walls
    try:
        ib, it, ic = W.index("bottom"), W.index("top"), W.index("die")
    except (ValueError, AttributeError):
        raise ValueError(
            "union_solid_fraction: the simulation has no die walls 'bottom', 'top', 'die' "
            f"(walls: {getattr(W, 'names', None)!r})"
        ) from None
    ez = np.array([0.0, 0.0, 1.0])
    for w, allowed in ((ib, (1.0,)), (it, (-1.0,)), (ic, (1.0, -1.0))):
        n = np.asarray(W.normal[w], dtype=float)
        if not any(np.allclose(n, s * ez, atol=1e-12) for s in allowed):
            raise ValueError(
                f"union_solid_fraction: wall {W.names[w]!r} has normal {n.tolist()}; "
                "the measure needs punches normal to z and a die axis along z"
            )
    return (
        float(W.point[ic, 0]),
        float(W.point[ic, 1]),
        float(W.radius[ic]),
        float(W.point[ib, 2]),
        float(W.point[it, 2]),
    )


def default_spacing(radii):
    """The default grid spacing: ``DEFAULT_SPACING_FRACTION`` (1/8) of the smallest diameter."""
    return DEFAULT_SPACING_FRACTION * 2.0 * float(np.min(radii))


def union_solid_fraction(
    positions, radii=None, *, centre=None, die_radius=None, z_bottom=None, z_top=None, spacing=None
):
    """Volume fraction of the die cylinder covered by the union of the spheres, sampled on the
    cell centres of a grid of spacing at most ``spacing`` (see the module docstring).

    ``positions``: a :class:`dem.simulation.Simulation` with the die walls (the geometry and
    current radii are read from it; give no other argument than ``spacing``), or an (N, 3) array
    of centres [m] with ``radii`` (N,) [m], ``centre`` (the axis ``(cx, cy)``), ``die_radius`` R and
    the punch planes ``z_bottom < z_top``. ``spacing`` [m]: default 1/8 of the smallest diameter
    (:func:`default_spacing`): 268 points in the smallest sphere, 4 per radius; for the dies of
    300-1751 particles the fraction is then within 3e-5 of the refined value, at 2-3 % of the time
    per record of :func:`dem.scenes.hot_pressing` (module docstring). Raises ``ValueError`` on
    inconsistent or non-finite input and on a grid above ``MAX_GRID_POINTS`` points. Only reads its
    input.
    """
    if hasattr(positions, "walls") and hasattr(positions, "radius"):
        sim = positions
        if any(v is not None for v in (radii, centre, die_radius, z_bottom, z_top)):
            raise ValueError(
                "union_solid_fraction: with a Simulation give only spacing; the geometry is its "
                "walls'"
            )
        cx, cy, R, z0, z1 = _die_geometry(sim)
        pos = np.asarray(sim.pos, dtype=np.float64)
        rad = np.asarray(sim.radius, dtype=np.float64)
    else:
        missing = [
            k
            for k, v in (
                ("radii", radii),
                ("centre", centre),
                ("die_radius", die_radius),
                ("z_bottom", z_bottom),
                ("z_top", z_top),
            )
            if v is None
        ]
        if missing:
            raise ValueError(f"union_solid_fraction: with arrays give {', '.join(missing)} too")
        pos = np.asarray(positions, dtype=np.float64)
        rad = np.asarray(radii, dtype=np.float64)
        c = np.asarray(centre, dtype=np.float64).ravel()
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValueError(
                f"union_solid_fraction: centre must be two finite numbers (cx, cy), got {centre!r}"
            )
        cx, cy = float(c[0]), float(c[1])
        R, z0, z1 = float(die_radius), float(z_bottom), float(z_top)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"union_solid_fraction: positions must have shape (N, 3), got {pos.shape}")
    if rad.shape != (pos.shape[0],):
        raise ValueError(
            f"union_solid_fraction: radii must have shape ({pos.shape[0]},), got {rad.shape}"
        )
    if pos.shape[0] == 0:
        raise ValueError("union_solid_fraction: no particles")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(rad))) or np.any(rad <= 0):
        raise ValueError("union_solid_fraction: positions must be finite and radii finite and > 0")
    if not (math.isfinite(R) and R > 0):
        raise ValueError(f"union_solid_fraction: die_radius must be > 0, got {R!r}")
    if not (math.isfinite(z0) and math.isfinite(z1) and z1 > z0):
        raise ValueError(f"union_solid_fraction: need finite z_bottom < z_top, got {z0!r}, {z1!r}")
    h = default_spacing(rad) if spacing is None else float(spacing)
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"union_solid_fraction: spacing must be > 0 m, got {spacing!r}")
    nx = ny = max(1, int(math.ceil(2.0 * R / h)))
    nz = max(1, int(math.ceil((z1 - z0) / h)))
    if nx * ny * nz > MAX_GRID_POINTS:
        raise ValueError(
            f"union_solid_fraction: spacing {h!r} m needs {nx}x{ny}x{nz} = {nx * ny * nz:.3g} grid "
            f"points (bytes), above MAX_GRID_POINTS = {MAX_GRID_POINTS}; use a larger spacing"
        )
    covered, total = union_sums(pos, rad, cx, cy, R, z0, z1, nx, ny, nz)
    return covered / total


def core_union_solid_fraction(sim, margin, spacing=None):
    """The union solid fraction of the die's core: the cylinder ``margin`` inside the die wall and
    both punches (:func:`union_solid_fraction` on that smaller cylinder).

    A die of a few hundred particles has a wall layer in which the spheres cannot fill the space
    next to the flat punches and the die wall (the porosity of a packing rises towards a wall over
    about one diameter). Within one diameter of a wall lies two thirds of a 120 um die 70 um high
    with 300 particles of 15 um, but a negligible part of the paper's 120 mm specimen. The core
    excludes
    that layer and is the die's measure of the bulk density; the whole die stays the measure of the
    die itself. Like the whole-die fraction it lies in [0, 1].

    Parameters
    ----------
    sim : dem.simulation.Simulation
        A simulation with the die walls ``bottom``, ``top`` and ``die``.
    margin : float
        Distance of the core from every wall [m], e.g. ``CORE_MARGIN_DIAMETERS`` mean diameters.
    spacing : float or None
        Grid spacing [m] (default: :func:`default_spacing` of the current radii).

    Returns
    -------
    float
        The fraction [1], or NaN when the die has no core (``R <= margin`` or the height at most
        ``2 margin``).
    """
    margin = float(margin)
    if not (math.isfinite(margin) and margin >= 0.0):
        raise ValueError(f"core_union_solid_fraction: margin must be >= 0 m, got {margin!r}")
    cx, cy, R, z0, z1 = _die_geometry(sim)
    if R <= margin or z1 - z0 <= 2.0 * margin:
        return float("nan")
    return union_solid_fraction(
        np.asarray(sim.pos, dtype=np.float64),
        np.asarray(sim.radius, dtype=np.float64),
        centre=(cx, cy),
        die_radius=R - margin,
        z_bottom=z0 + margin,
        z_top=z1 - margin,
        spacing=spacing,
    )
