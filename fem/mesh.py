"""Axisymmetric r-z mesh of the die specimen (SPEC 9): 0 <= r <= R, 0 <= z <= H.

Coordinates: ``x[0] = r`` (radial), ``x[1] = z`` (axial, bottom punch at z = 0). Named boundaries
(facet index sets that travel with the Lagrangian mesh): ``axis`` (r = 0), ``wall`` (r = R),
``bottom`` (z = 0), ``top`` (z = H, the moving punch).

Refinement options: ``nr``, ``nz`` elements, geometric grading toward the die wall and the top
punch (where friction makes the gradients), uniform ``refine`` levels, triangles or
quadrilaterals, linear or quadratic (isoparametric) geometry for order-2 elements.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from skfem import Basis, MeshQuad, MeshQuad2, MeshTri, MeshTri2

from .errors import MeshError

__all__ = ["graded_points", "die_mesh", "orientation", "jacobians", "check_mesh", "BOUNDARIES"]

BOUNDARIES = ("axis", "wall", "bottom", "top")


def graded_points(length: float, n: int, ratio: float = 1.0) -> np.ndarray:
    """``n + 1`` points on [0, length] whose last interval is ``1/ratio`` times the first.

    ``ratio = 1``: uniform; ``ratio > 1``: refined toward ``length`` (geometric sizes).
    """
    if n < 1:
        raise MeshError(f"need at least one element per direction, got n={n!r}")
    if not np.isfinite(ratio) or ratio <= 0:
        raise MeshError(f"grading ratio must be > 0, got {ratio!r}")
    if n == 1 or ratio == 1.0:
        return np.linspace(0.0, length, n + 1)
    q = (1.0 / ratio) ** (1.0 / (n - 1))
    h = q ** np.arange(n)
    return length * np.concatenate([[0.0], np.cumsum(h) / h.sum()])


def orientation(mesh) -> np.ndarray:
    """Signed Jacobian determinant at the element corners' centroid, one value per element."""
    p = mesh.doflocs[:, mesh.t[:3]] if mesh.t.shape[0] in (3, 6) else mesh.doflocs[:, mesh.t[:4]]
    a = p[:, 1] - p[:, 0]
    b = p[:, 2] - p[:, 0] if mesh.t.shape[0] == 3 else p[:, -1] - p[:, 0]
    return a[0] * b[1] - a[1] * b[0]


def jacobians(mesh, intorder: int = 4) -> np.ndarray:
    """Signed Jacobian determinants at quadrature points, shape (n_elements, n_points)."""
    b = Basis(mesh, mesh.elem(), intorder=intorder)
    return b.mapping.detDF(b.X)


def check_mesh(mesh, where: str = "input mesh") -> None:
    """Raise :class:`MeshError` when any element is inverted or degenerate.

    Inverted: a signed Jacobian of the other sign than the mesh as a whole (a folded mesh), or
    one that changes sign inside an element (a bow-tie quadrilateral, a folded quadratic
    element); degenerate: a zero Jacobian. Clockwise numbering of every element is not an error.
    """
    det = jacobians(mesh)
    sign = np.sign(np.sum(det)) or 1.0
    bad = np.where(np.any(det * sign <= 0.0, axis=1))[0]
    if bad.size:
        k = int(bad[0])
        corners = mesh.doflocs[:, mesh.t[:, k]].T
        raise MeshError(
            f"{where}: {bad.size} inverted or degenerate element(s); first: element {k}, nodes "
            f"{np.array2string(corners, precision=5)}, Jacobian determinant {det[k].min():.3e}",
            elements=bad,
        )


def die_mesh(
    radius: float = 0.06,
    height: float = 0.03,
    nr: int = 12,
    nz: int = 6,
    element: str = "tri",
    order: int = 1,
    grading_r: float = 1.0,
    grading_z: float = 1.0,
    refine: int = 0,
):
    """Structured mesh of the specimen, counter-clockwise elements, named boundaries.

    ``grading_r`` / ``grading_z``: ratio of the first to the last element size (> 1 refines toward
    the wall / the top punch). ``refine``: uniform refinements applied afterwards.
    ``order=2`` returns the isoparametric quadratic mesh (MeshTri2 / MeshQuad2) so that the
    Lagrangian update moves the mid-side nodes too.
    """
    for key, v in (("radius", radius), ("height", height)):
        if not np.isfinite(v) or v <= 0:
            raise MeshError(f"{key} must be > 0 m, got {v!r}")
    if element not in ("tri", "quad"):
        raise MeshError(f"element must be 'tri' or 'quad', got {element!r}")
    if order not in (1, 2):
        raise MeshError(f"order must be 1 or 2, got {order!r}")
    r = graded_points(radius, int(nr), grading_r)
    z = graded_points(height, int(nz), grading_z)
    base = (MeshTri if element == "tri" else MeshQuad).init_tensor(r, z)
    if refine:
        base = base.refined(int(refine))
    # counter-clockwise: positive Jacobian everywhere
    t = base.t.copy()
    neg = orientation(base) < 0
    if element == "tri":
        t[1, neg], t[2, neg] = base.t[2, neg], base.t[1, neg]
    else:
        t[:, neg] = base.t[[0, 3, 2, 1]][:, neg]
    base = type(base)(base.p, t, sort_t=False)
    tol = 1e-9 * max(radius, height)
    base = base.with_boundaries(
        {
            "axis": lambda x: np.abs(x[0]) < tol,
            "wall": lambda x: np.abs(x[0] - radius) < tol,
            "bottom": lambda x: np.abs(x[1]) < tol,
            "top": lambda x: np.abs(x[1] - height) < tol,
        }
    )
    if order == 2:
        quad = (MeshTri2 if element == "tri" else MeshQuad2).from_mesh(base)
        quad = replace(quad, _boundaries=base._boundaries) if quad.boundaries is None else quad
        return quad
    return base
