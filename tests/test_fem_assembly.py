"""multisinter.fem.assembly: the fixed-structure assembly on the moved mesh agrees with skfem.Basis
/ skfem.asm
to round-off, for every element the die model takes."""

from dataclasses import replace

import numpy as np
import pytest
from skfem import Basis, asm

from multisinter.fem import DieConfig
from multisinter.fem.assembly import Assembly
from multisinter.fem.die import _vector_element
from multisinter.fem.forms import initial_stress_rate, prestress_power, viscous_power


@pytest.mark.parametrize("element,order", [("tri", 2), ("tri", 1), ("quad", 2), ("quad", 1)])
def test_assembly_matches_skfem_on_a_moved_mesh(element, order):
    mesh = DieConfig(element=element, order=order, nr=4, nz=2).mesh()
    el, o = _vector_element(mesh)
    intorder = 2 * o + 1
    rng = np.random.default_rng(0)
    X = mesh.doflocs + 1e-3 * rng.standard_normal(mesh.doflocs.shape) * np.array([[1.0], [0.5]])
    basis = Basis(replace(mesh, doflocs=X), el, intorder=intorder)
    asb = Assembly(mesh, el, intorder)
    g = asb.geometry(X)
    assert np.allclose(g.x, basis.mapping.F(basis.X), rtol=0, atol=1e-15)
    assert np.allclose(g.detJ, basis.mapping.detDF(basis.X), rtol=1e-13, atol=0)
    assert np.allclose(g.dx, basis.dx, rtol=1e-13, atol=0)
    ne, nq = g.dx.shape
    G, K = rng.uniform(1, 2, (ne, nq)), rng.uniform(1, 2, (ne, nq))
    S = dict(zip(("s_rr", "s_zz", "s_tt", "s_rz"), rng.uniform(-1, 1, (4, ne, nq))))
    for form, kw in ((viscous_power, dict(G=G, K=K)), (initial_stress_rate, S)):
        ref, ours = asm(form, basis, **kw), asb.bilinear(form, g, **kw)
        assert abs(ref - ours).max() <= 1e-13 * abs(ref).max()
    ref, ours = asm(prestress_power, basis, **S), asb.linear(prestress_power, g, **S)
    assert np.abs(ref - ours).max() <= 1e-13 * np.abs(ref).max()
    u = rng.standard_normal(basis.N)
    ref, ours = basis.interpolate(u), asb.interpolate(g, u)
    assert np.allclose(np.asarray(ours), np.asarray(ref), rtol=0, atol=1e-14)
    assert np.allclose(ours.grad, ref.grad, rtol=1e-12, atol=1e-12 * np.abs(ref.grad).max())
