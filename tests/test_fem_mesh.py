"""fem.mesh directly: the meshed specimen against its closed forms (volume pi R^2 H, cross-section
R H, the four named boundaries), node and element counts, grading, orientation and the checks.

Tolerance of the integrals, 1e-12 relative: the boundary of the specimen is straight, so every
element (straight-sided; the order-2 mid-side nodes sit at the edge midpoints) maps affinely
(triangles) or as an axis-aligned rectangle (quadrilaterals), and the integrands (1, r, r^2) are
polynomials of degree <= 2 in the reference coordinates times a constant Jacobian: a quadrature
rule of order 4 integrates them exactly. What is left is round-off of a sum over a few hundred
points of size ~eps each, below 1e-13 relative; 1e-12 leaves a margin of ten."""

import numpy as np
import pytest
from skfem import Basis, FacetBasis

from multisinter.fem.errors import MeshError
from multisinter.fem.mesh import (
    BOUNDARIES,
    check_mesh,
    die_mesh,
    graded_points,
    jacobians,
    orientation,
)

R, H = 0.06, 0.03
RTOL = 1e-12
MESHES = [
    (element, order, gr, gz)
    for element in ("tri", "quad")
    for order in (1, 2)
    for gr, gz in ((1.0, 1.0), (3.0, 2.0))
]


def _volume_integrals(mesh):
    b = Basis(mesh, mesh.elem(), intorder=4)
    r = b.mapping.F(b.X)[0]
    return (
        float(np.sum(b.dx)),
        float(np.sum(2 * np.pi * r * b.dx)),
        float(np.sum(2 * np.pi * r**3 * b.dx)),
    )


@pytest.mark.parametrize("element,order,gr,gz", MESHES)
def test_volume_and_cross_section_are_the_cylinders(element, order, gr, gz):
    mesh = die_mesh(R, H, nr=5, nz=3, element=element, order=order, grading_r=gr, grading_z=gz)
    area, volume, r2 = _volume_integrals(mesh)
    assert area == pytest.approx(R * H, rel=RTOL)  # the r-z cross-section
    assert volume == pytest.approx(np.pi * R**2 * H, rel=RTOL)  # int 2 pi r dr dz
    assert r2 == pytest.approx(
        np.pi * R**4 * H / 2, rel=RTOL
    )  # int 2 pi r^3: the polar moment, degree 3 in r


@pytest.mark.parametrize("element,order", [("tri", 1), ("tri", 2), ("quad", 1), ("quad", 2)])
def test_named_boundaries_are_the_four_sides(element, order):
    mesh = die_mesh(R, H, nr=4, nz=3, element=element, order=order, grading_r=2.0)
    assert set(BOUNDARIES) <= set(mesh.boundaries)
    x = mesh.doflocs
    side = {"axis": (0, 0.0), "wall": (0, R), "bottom": (1, 0.0), "top": (1, H)}
    all_boundary = set(mesh.boundary_facets().tolist())
    tagged = set()
    for name, (axis, value) in side.items():
        facets = mesh.boundaries[name]
        nodes = np.unique(mesh.facets[:, facets])
        np.testing.assert_allclose(x[axis, nodes], value, atol=1e-15)
        assert facets.size == (4 if name in ("bottom", "top") else 3)  # one facet per element side
        # the side's length and its lateral area (2 pi r ds): R and pi R^2 for a punch face,
        # H and 2 pi R H for the wall, H and 0 for the axis
        fb = FacetBasis(mesh, mesh.elem(), facets=facets, intorder=4)
        length = float(np.sum(fb.dx))
        area = float(np.sum(2 * np.pi * np.asarray(fb.global_coordinates())[0] * fb.dx))
        assert length == pytest.approx(R if name in ("bottom", "top") else H, rel=RTOL)
        exp = {"axis": 0.0, "wall": 2 * np.pi * R * H, "bottom": np.pi * R**2, "top": np.pi * R**2}[
            name
        ]
        assert area == pytest.approx(exp, rel=RTOL, abs=1e-18)
        tagged |= set(facets.tolist())
    assert tagged == all_boundary  # every boundary facet is on exactly one named side ...
    assert sum(mesh.boundaries[n].size for n in BOUNDARIES) == len(all_boundary)  # ... and only one


@pytest.mark.parametrize("nr,nz,refine", [(3, 2, 0), (4, 1, 1), (2, 2, 2)])
def test_node_and_element_counts(nr, nz, refine):
    n_r, n_z = nr * 2**refine, nz * 2**refine  # a uniform refinement halves every element side
    tri = die_mesh(R, H, nr, nz, "tri", 1, refine=refine)
    quad = die_mesh(R, H, nr, nz, "quad", 1, refine=refine)
    vertices = (n_r + 1) * (n_z + 1)
    assert tri.nvertices == quad.nvertices == vertices
    assert tri.nelements == 2 * n_r * n_z and quad.nelements == n_r * n_z
    # order 2: one node per edge (triangles: horizontal, vertical and one diagonal per square) and,
    # for the nine-node quadrilateral, one per cell
    edges_tri = n_r * (n_z + 1) + n_z * (n_r + 1) + n_r * n_z
    edges_quad = n_r * (n_z + 1) + n_z * (n_r + 1)
    tri2 = die_mesh(R, H, nr, nz, "tri", 2, refine=refine)
    quad2 = die_mesh(R, H, nr, nz, "quad", 2, refine=refine)
    assert tri2.doflocs.shape[1] == vertices + edges_tri
    assert quad2.doflocs.shape[1] == vertices + edges_quad + n_r * n_z
    assert tri2.nelements == tri.nelements and quad2.nelements == quad.nelements


def test_order_2_midside_nodes_sit_at_the_edge_midpoints():
    from skfem import ElementQuad2, ElementTriP2

    for element, elem in (("tri", ElementTriP2()), ("quad", ElementQuad2())):
        mesh = die_mesh(R, H, 3, 2, element, 2, grading_r=2.0)
        dofs = Basis(
            mesh, elem
        ).element_dofs  # corners first, then one node per edge (and the centre)
        nc = 3 if element == "tri" else 4
        x = mesh.doflocs[:, dofs]  # (2, dofs per element, elements)
        corners = x[:, :nc]
        pairs = (
            [(a, (a + 1) % nc) for a in range(nc)]
            if element == "quad"
            else [(0, 1), (1, 2), (0, 2)]
        )
        mids = np.stack([0.5 * (corners[:, a] + corners[:, b]) for a, b in pairs], axis=1)
        key = lambda p: np.sort(p[0] * 1e3 + p[1], axis=0)  # noqa: E731 - an order-free comparison
        np.testing.assert_allclose(key(x[:, nc : 2 * nc]), key(mids), rtol=0, atol=1e-15)
        if element == "quad":  # the nine-node element's centre node at the corners' mean
            np.testing.assert_allclose(x[:, -1], corners.mean(axis=1), rtol=0, atol=1e-15)


def test_elements_are_counter_clockwise_and_the_check_passes():
    for element in ("tri", "quad"):
        for order in (1, 2):
            mesh = die_mesh(R, H, 4, 3, element, order, grading_r=3.0, grading_z=2.0)
            assert np.all(orientation(mesh) > 0)
            assert np.all(jacobians(mesh) > 0)
            check_mesh(mesh)  # no error


def test_check_mesh_names_a_folded_element():
    mesh = die_mesh(R, H, 3, 2, "tri", 1)
    x = mesh.doflocs.copy()
    interior = np.setdiff1d(np.arange(mesh.nvertices), mesh.boundary_nodes())
    x[:, interior[0]] = [2 * R, 2 * H]  # far outside: the elements around it fold over
    folded = type(mesh)(x, mesh.t, sort_t=False)
    with pytest.raises(MeshError, match="inverted or degenerate"):
        check_mesh(folded, "folded mesh")


def test_graded_points():
    np.testing.assert_allclose(graded_points(2.0, 4), [0, 0.5, 1.0, 1.5, 2.0], rtol=0, atol=1e-15)
    p = graded_points(1.0, 5, ratio=4.0)
    h = np.diff(p)
    assert p[0] == 0.0 and p[-1] == pytest.approx(1.0, rel=1e-15) and p.size == 6
    assert h[-1] / h[0] == pytest.approx(
        1 / 4.0, rel=1e-12
    )  # the last interval 1/ratio times the first
    np.testing.assert_allclose(h[1:] / h[:-1], (1 / 4.0) ** (1 / 4), rtol=1e-12)  # geometric
    for bad in ({"n": 0}, {"n": 3, "ratio": 0.0}, {"n": 3, "ratio": np.nan}):
        with pytest.raises(MeshError):
            graded_points(1.0, **bad)


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"radius": 0.0}, "radius"),
        ({"height": -1.0}, "height"),
        ({"element": "hex"}, "element"),
        ({"order": 3}, "order"),
    ],
)
def test_bad_mesh_options_are_named(kw, match):
    with pytest.raises(MeshError, match=match):
        die_mesh(**kw)
