"""Contact detection: cell lists in fractional coordinates and a Verlet list with a skin.

One code path for walled and periodic cells: the simulation box is a 3x3 matrix ``H`` whose
columns are the cell vectors (origin at 0); axes flagged periodic use the minimum image,
the others are plain bounding-box axes. Pairs ``(i, j)``, ``i < j``, are listed when their
centre distance is below ``r_i + r_j + skin``; they come out sorted by the key ``i * N + j`` so
that contact history (tangential force, later the sintering state) is carried across rebuilds
by a merge on that key (:func:`transfer_history`).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def inv3(H):
    """Inverse of a 3x3 matrix (explicit cofactors)."""
    a, b, c = H[0, 0], H[0, 1], H[0, 2]
    d, e, f = H[1, 0], H[1, 1], H[1, 2]
    g, h, i = H[2, 0], H[2, 1], H[2, 2]
    A = e * i - f * h
    B = -(d * i - f * g)
    C = d * h - e * g
    det = a * A + b * B + c * C
    out = np.empty((3, 3))
    out[0, 0] = A / det
    out[1, 0] = B / det
    out[2, 0] = C / det
    out[0, 1] = -(b * i - c * h) / det
    out[1, 1] = (a * i - c * g) / det
    out[2, 1] = -(a * h - b * g) / det
    out[0, 2] = (b * f - c * e) / det
    out[1, 2] = -(a * f - c * d) / det
    out[2, 2] = (a * e - b * d) / det
    return out


@njit(cache=True)
def min_image(xi, xj, H, Hinv, per, out):
    """Branch vector ``x_j - x_i`` (minimum image along periodic axes) written into ``out``."""
    dx0 = xj[0] - xi[0]
    dx1 = xj[1] - xi[1]
    dx2 = xj[2] - xi[2]
    s0 = Hinv[0, 0] * dx0 + Hinv[0, 1] * dx1 + Hinv[0, 2] * dx2
    s1 = Hinv[1, 0] * dx0 + Hinv[1, 1] * dx1 + Hinv[1, 2] * dx2
    s2 = Hinv[2, 0] * dx0 + Hinv[2, 1] * dx1 + Hinv[2, 2] * dx2
    n0 = np.floor(s0 + 0.5) if per[0] else 0.0
    n1 = np.floor(s1 + 0.5) if per[1] else 0.0
    n2 = np.floor(s2 + 0.5) if per[2] else 0.0
    out[0] = dx0 - (H[0, 0] * n0 + H[0, 1] * n1 + H[0, 2] * n2)
    out[1] = dx1 - (H[1, 0] * n0 + H[1, 1] * n1 + H[1, 2] * n2)
    out[2] = dx2 - (H[2, 0] * n0 + H[2, 1] * n1 + H[2, 2] * n2)


def cell_widths(H):
    """Perpendicular widths of the cell along each cell vector: ``V / |a_j x a_k|``."""
    a = H[:, 0], H[:, 1], H[:, 2]
    V = abs(np.linalg.det(H))
    return np.array(
        [
            V / np.linalg.norm(np.cross(a[1], a[2])),
            V / np.linalg.norm(np.cross(a[2], a[0])),
            V / np.linalg.norm(np.cross(a[0], a[1])),
        ]
    )


@njit(cache=True)
def _wrap(pos, H, Hinv, per):
    """Map positions back into the cell along periodic axes (in place)."""
    n = pos.shape[0]
    for p in range(n):
        s = np.empty(3)
        for a in range(3):
            s[a] = Hinv[a, 0] * pos[p, 0] + Hinv[a, 1] * pos[p, 1] + Hinv[a, 2] * pos[p, 2]
            if per[a]:
                s[a] -= np.floor(s[a])
        for a in range(3):
            pos[p, a] = H[a, 0] * s[0] + H[a, 1] * s[1] + H[a, 2] * s[2]


@njit(cache=True)
def _build_pairs(pos, radius, H, Hinv, per, ncell, skin, cap):
    """Cell-list pair search. Returns ``(pi, pj, count)``; ``count > cap`` means: retry bigger."""
    n = pos.shape[0]
    nc = ncell[0] * ncell[1] * ncell[2]
    cell_of = np.empty(n, dtype=np.int64)
    for p in range(n):
        c = np.empty(3, dtype=np.int64)
        for a in range(3):
            s = Hinv[a, 0] * pos[p, 0] + Hinv[a, 1] * pos[p, 1] + Hinv[a, 2] * pos[p, 2]
            if per[a]:
                s -= np.floor(s)
            k = int(np.floor(s * ncell[a]))
            if k < 0:
                k = 0
            if k >= ncell[a]:
                k = ncell[a] - 1
            c[a] = k
        cell_of[p] = (c[0] * ncell[1] + c[1]) * ncell[2] + c[2]
    # counting sort of particles by cell
    start = np.zeros(nc + 1, dtype=np.int64)
    for p in range(n):
        start[cell_of[p] + 1] += 1
    for c in range(nc):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for p in range(n):
        order[fill[cell_of[p]]] = p
        fill[cell_of[p]] += 1
    # neighbour cell offsets along each axis, de-duplicated for small periodic grids
    pi = np.empty(cap, dtype=np.int64)
    pj = np.empty(cap, dtype=np.int64)
    count = 0
    l = np.empty(3)
    buf = np.empty(n, dtype=np.int64)
    nbr = np.empty(27, dtype=np.int64)
    for i in range(n):
        ci = cell_of[i]
        cz = ci % ncell[2]
        cy = (ci // ncell[2]) % ncell[1]
        cx = ci // (ncell[1] * ncell[2])
        nn = 0
        for dx in range(-1, 2):
            x = cx + dx
            if per[0]:
                x %= ncell[0]
            elif x < 0 or x >= ncell[0]:
                continue
            for dy in range(-1, 2):
                y = cy + dy
                if per[1]:
                    y %= ncell[1]
                elif y < 0 or y >= ncell[1]:
                    continue
                for dz in range(-1, 2):
                    z = cz + dz
                    if per[2]:
                        z %= ncell[2]
                    elif z < 0 or z >= ncell[2]:
                        continue
                    c = (x * ncell[1] + y) * ncell[2] + z
                    dup = False
                    for q in range(nn):
                        if nbr[q] == c:
                            dup = True
                            break
                    if not dup:
                        nbr[nn] = c
                        nn += 1
        m = 0
        for q in range(nn):
            c = nbr[q]
            for s in range(start[c], start[c + 1]):
                j = order[s]
                if j <= i:
                    continue
                min_image(pos[i], pos[j], H, Hinv, per, l)
                cut = radius[i] + radius[j] + skin
                if l[0] * l[0] + l[1] * l[1] + l[2] * l[2] < cut * cut:
                    buf[m] = j
                    m += 1
        # sort the (short) segment so keys come out ordered
        for a in range(1, m):
            v = buf[a]
            b = a - 1
            while b >= 0 and buf[b] > v:
                buf[b + 1] = buf[b]
                b -= 1
            buf[b + 1] = v
        for a in range(m):
            if count < cap:
                pi[count] = i
                pj[count] = buf[a]
            count += 1
    return pi, pj, count


@njit(cache=True)
def transfer_history(old_i, old_j, old_hist, new_i, new_j, n):
    """Carry per-contact history rows from an old sorted pair list to a new one (merge on key)."""
    m_new = new_i.shape[0]
    nh = old_hist.shape[1]
    hist = np.zeros((m_new, nh))
    a = 0
    m_old = old_i.shape[0]
    for b in range(m_new):
        key = new_i[b] * n + new_j[b]
        while a < m_old and old_i[a] * n + old_j[a] < key:
            a += 1
        if a < m_old and old_i[a] * n + old_j[a] == key:
            for c in range(nh):
                hist[b, c] = old_hist[a, c]
    return hist


def image_shifts(pos, H, per, pi, pj):
    """Integer image vectors ``n`` (as floats) with ``l = x_j - x_i - H n`` the minimum image."""
    s = (pos[pj] - pos[pi]) @ np.linalg.inv(H).T
    return np.ascontiguousarray(np.where(np.asarray(per, dtype=bool), np.floor(s + 0.5), 0.0))


def build_neighbor_list(pos, radius, H, per, skin):
    """Verlet list of pairs closer than ``r_i + r_j + skin``: returns sorted ``(pi, pj, shift)``,
    ``shift`` the image vectors (see :func:`image_shifts`), valid until positions are wrapped.

    Raises ``ValueError`` when a periodic cell is too thin for the minimum image convention.
    """
    Hinv = np.linalg.inv(H)
    cutoff = 2.0 * float(radius.max()) + skin
    w = cell_widths(H)
    for a in range(3):
        if per[a] and w[a] < 2.0 * cutoff:
            raise ValueError(
                f"periodic cell width {w[a]:.3e} m along axis {a} is below twice the interaction "
                f"range {cutoff:.3e} m (2 r_max + skin): use more particles or a thinner skin"
            )
    ncell = np.maximum(1, np.floor(w / cutoff)).astype(np.int64)
    # keep the grid modest for very elongated or nearly empty boxes
    while np.prod(ncell) > max(8 * len(radius), 27):
        ncell = np.maximum(1, ncell // 2)
    cap = max(16, 16 * len(radius))
    while True:
        pi, pj, count = _build_pairs(
            pos, radius, H, Hinv, np.asarray(per, dtype=np.bool_), ncell, skin, cap
        )
        if count <= cap:
            pi, pj = pi[:count].copy(), pj[:count].copy()
            return pi, pj, image_shifts(pos, H, per, pi, pj)
        cap = int(count * 1.25) + 16
