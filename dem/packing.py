"""Packing generation: particle size distributions and random loose insertion (SPEC 5).

**[decision]** The paper gives the NiAl size distribution only as a figure (Fig. 5); the default
is a number distribution of diameters, normal with mean 15 um and standard deviation 4 um,
truncated to 5-30 um. Other choices: ``monodisperse``, ``uniform`` radii in a range, or a user
histogram of diameters (bin edges and counts; uniform within a bin).
"""

from __future__ import annotations

import numpy as np
from numba import njit


def _positive(name, v):
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"packing.{name} must be > 0, got {v!r}")
    return float(v)


def sample_radii(
    n,
    rng,
    distribution="normal",
    *,
    mean_diameter=15e-6,
    std_diameter=4e-6,
    min_diameter=5e-6,
    max_diameter=30e-6,
    radius=None,
    r_min=None,
    r_max=None,
    bin_edges=None,
    counts=None,
):
    """Draw ``n`` radii [m].

    distribution:
      ``normal``      truncated normal number distribution of diameters (the NiAl default);
      ``monodisperse`` all radii equal to ``radius``;
      ``uniform``     radii uniform in [``r_min``, ``r_max``];
      ``histogram``   diameters from ``bin_edges`` (m) with number ``counts`` per bin.
    """
    n = int(n)
    if n < 1:
        raise ValueError(f"packing.n_particles must be >= 1, got {n!r}")
    if distribution == "normal":
        mu = _positive("mean_diameter", mean_diameter)
        sd = _positive("std_diameter", std_diameter)
        lo = _positive("min_diameter", min_diameter)
        hi = _positive("max_diameter", max_diameter)
        if lo >= hi:
            raise ValueError(
                f"packing.min_diameter ({lo}) must be below packing.max_diameter ({hi})"
            )
        out = np.empty(0)
        while out.size < n:
            d = rng.normal(mu, sd, size=2 * n)
            out = np.concatenate([out, d[(d >= lo) & (d <= hi)]])
        return 0.5 * out[:n]
    if distribution == "monodisperse":
        return np.full(n, _positive("radius", radius if radius is not None else 10e-6))
    if distribution == "uniform":
        a = _positive("r_min", r_min)
        b = _positive("r_max", r_max)
        if a > b:
            raise ValueError(f"packing.r_min ({a}) must not exceed packing.r_max ({b})")
        return rng.uniform(a, b, size=n)
    if distribution == "histogram":
        edges = np.asarray(bin_edges, dtype=float)
        c = np.asarray(counts, dtype=float)
        if edges.ndim != 1 or c.ndim != 1 or edges.size != c.size + 1:
            raise ValueError("packing.bin_edges must have one more entry than packing.counts")
        if np.any(np.diff(edges) <= 0) or edges[0] <= 0:
            raise ValueError(
                f"packing.bin_edges must be positive and increasing, got {edges.tolist()}"
            )
        if np.any(c < 0) or c.sum() <= 0:
            raise ValueError(f"packing.counts must be >= 0 with a positive sum, got {c.tolist()}")
        b = rng.choice(c.size, size=n, p=c / c.sum())
        return 0.5 * rng.uniform(edges[b], edges[b + 1])
    raise ValueError(
        f"packing.distribution must be one of normal, monodisperse, uniform, histogram; "
        f"got {distribution!r}"
    )


@njit(cache=True)
def _insert(radii, lo, hi, cyl_r, cyl_c, periodic, seed, max_tries):
    """Sequential random insertion without overlap in a box [lo, hi] (optionally inside a vertical
    cylinder of radius ``cyl_r`` centred at ``cyl_c`` in x-y). Returns positions and the count
    placed."""
    np.random.seed(seed)
    n = radii.shape[0]
    rmax = radii.max()
    cs = 2.0 * rmax
    L = hi - lo
    nc = np.empty(3, dtype=np.int64)
    for a in range(3):
        nc[a] = max(1, int(L[a] / cs))
    ncell = nc[0] * nc[1] * nc[2]
    cap = 64
    grid = -np.ones((ncell, cap), dtype=np.int64)
    fill = np.zeros(ncell, dtype=np.int64)
    pos = np.zeros((n, 3))
    placed = 0
    x = np.empty(3)
    for p in range(n):
        r = radii[p]
        ok = False
        for _ in range(max_tries):
            for a in range(3):
                if periodic[a]:
                    x[a] = lo[a] + np.random.random() * L[a]
                else:
                    x[a] = lo[a] + r + np.random.random() * (L[a] - 2 * r)
            if cyl_r > 0:
                dx = x[0] - cyl_c[0]
                dy = x[1] - cyl_c[1]
                if dx * dx + dy * dy > (cyl_r - r) ** 2:
                    continue
            ci = np.empty(3, dtype=np.int64)
            for a in range(3):
                ci[a] = min(nc[a] - 1, max(0, int((x[a] - lo[a]) / L[a] * nc[a])))
            clash = False
            for dx_ in range(-1, 2):
                if clash:
                    break
                for dy_ in range(-1, 2):
                    if clash:
                        break
                    for dz_ in range(-1, 2):
                        cc = np.empty(3, dtype=np.int64)
                        off = np.array([dx_, dy_, dz_])
                        skip = False
                        for a in range(3):
                            cc[a] = ci[a] + off[a]
                            if periodic[a]:
                                cc[a] %= nc[a]
                            elif cc[a] < 0 or cc[a] >= nc[a]:
                                skip = True
                        if skip:
                            continue
                        c = (cc[0] * nc[1] + cc[1]) * nc[2] + cc[2]
                        for s in range(fill[c]):
                            q = grid[c, s]
                            d2 = 0.0
                            for a in range(3):
                                d = x[a] - pos[q, a]
                                if periodic[a]:
                                    d -= L[a] * np.floor(d / L[a] + 0.5)
                                d2 += d * d
                            if d2 < (r + radii[q]) ** 2:
                                clash = True
                                break
                        if clash:
                            break
            if not clash:
                ok = True
                break
        if not ok:
            return pos, placed
        for a in range(3):
            pos[p, a] = x[a]
        c = (ci[0] * nc[1] + ci[1]) * nc[2] + ci[2]
        if fill[c] >= cap:
            return pos, placed
        grid[c, fill[c]] = p
        fill[c] += 1
        placed += 1
    return pos, placed


def random_loose_box(radii, lengths, rng, periodic=(True, True, True), max_tries=20000):
    """Place spheres (largest first) at random without overlap in a box ``[0, lengths]``."""
    order = np.argsort(-radii, kind="stable")
    r = np.ascontiguousarray(radii[order])
    lo = np.zeros(3)
    hi = np.asarray(lengths, dtype=float)
    pos, placed = _insert(
        r,
        lo,
        hi,
        0.0,
        np.zeros(2),
        np.array(periodic, dtype=np.bool_),
        int(rng.integers(2**31 - 1)),
        max_tries,
    )
    if placed < len(r):
        raise ValueError(
            f"random insertion placed only {placed} of {len(r)} particles: the insertion "
            f"box is too small (solid fraction {np.sum(4 / 3 * np.pi * r**3) / np.prod(hi):.3f}); "
            f"lower packing.insertion_solid_fraction"
        )
    return pos, r


def random_loose_cylinder(radii, cyl_radius, height, rng, max_tries=20000):
    """Place spheres at random without overlap inside a cylinder of radius ``cyl_radius``, axis
    along z
    through (R, R), between z = 0 and ``height``."""
    order = np.argsort(-radii, kind="stable")
    r = np.ascontiguousarray(radii[order])
    lo = np.zeros(3)
    hi = np.array([2 * cyl_radius, 2 * cyl_radius, height])
    pos, placed = _insert(
        r,
        lo,
        hi,
        cyl_radius,
        np.array([cyl_radius, cyl_radius]),
        np.zeros(3, dtype=np.bool_),
        int(rng.integers(2**31 - 1)),
        max_tries,
    )
    if placed < len(r):
        raise ValueError(
            f"random insertion placed only {placed} of {len(r)} particles in the die: "
            f"lower packing.insertion_solid_fraction"
        )
    return pos, r


def solid_fraction(radii, volume):
    return float(np.sum(4.0 / 3.0 * np.pi * np.asarray(radii) ** 3) / volume)


def height_for_fraction(radii, area, fraction):
    return float(np.sum(4.0 / 3.0 * np.pi * radii**3) / (area * fraction))


def mean_diameter(radii):
    return float(2.0 * np.mean(radii))


def cube_for_fraction(radii, fraction):
    return float((np.sum(4.0 / 3.0 * np.pi * radii**3) / fraction) ** (1.0 / 3.0))


__all__ = [
    "sample_radii",
    "random_loose_box",
    "random_loose_cylinder",
    "solid_fraction",
    "height_for_fraction",
    "cube_for_fraction",
    "mean_diameter",
]


def spatial_order(positions, lengths, origin=(0.0, 0.0, 0.0), bits=10):
    """A permutation of the particles along a Morton (Z-order) curve through the box.

    Neighbours in space become neighbours in memory: the pair loops then find the data of both
    particles of a pair in cache (LAMMPS sorts its atoms spatially for the same reason). The box
    ``origin + [0, lengths)`` is cut into ``2**bits`` cells per axis (positions outside are wrapped
    in); the cells are visited in the order of their interleaved coordinate bits, the particles of a
    cell in their given order. Use it on a packing's positions and radii alike
    (``pos[order], radii[order]``); it changes the labels only, not the packing.

    Returns
    -------
    numpy.ndarray
        The permutation (int).
    """
    x = (np.asarray(positions, dtype=float) - np.asarray(origin, dtype=float)) / np.asarray(
        lengths, dtype=float
    )
    cells = np.floor(x * (1 << bits)).astype(np.int64) % (1 << bits)
    key = np.zeros(len(x), dtype=np.int64)
    for b in range(bits):
        for a in range(3):
            key |= ((cells[:, a] >> b) & 1) << (3 * b + a)
    return np.argsort(key, kind="stable")
