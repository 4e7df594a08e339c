"""Assembly on the moving Lagrangian mesh, with the structure built once (issue 17).

The die model moves the nodes of one mesh: the element connectivity, the reference basis
functions at the quadrature points and the sparsity pattern of the matrix never change; only the
geometry (Jacobians, radii, gradients) does. :class:`Assembly` holds what is fixed and computes
what moves with array operations:

- :meth:`Assembly.geometry`: the isoparametric map ``x = sum_k X_k phi_k(xi)`` of every element at
  every quadrature point, its Jacobian ``J = dx/dxi``, ``dx = |det J| w`` and the global
  gradients ``grad phi_k = J^-T dphi_k/dxi`` (what ``skfem.Basis`` computes, without rebuilding it);
- :meth:`Assembly.bilinear` / :meth:`Assembly.linear`: a form of :mod:`fem.forms` evaluated once
  on all pairs of local basis functions (the basis-function indices are two more broadcast axes of
  the same arrays ``skfem`` passes it one pair at a time), integrated ``sum_q f dx`` per element and
  summed into the fixed CSR pattern (or the load vector) by one ``np.bincount``;
- :meth:`Assembly.interpolate`: a finite element field at the quadrature points.

The forms are the same functions ``skfem.asm`` calls (``form.form``), so the weak form stays
written once, as on paper; the entries agree with ``skfem.asm`` to round-off
(``tests/test_fem_assembly.py``).
"""
from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import scipy.sparse as sp
from skfem import Basis
from skfem.element import DiscreteField

__all__ = ["Assembly", "Geometry"]


@dataclass(frozen=True)
class Geometry:
    """The moved mesh at the quadrature points (``ne`` elements, ``nq`` points)."""

    x: np.ndarray  # (2, ne, nq) global coordinates (r, z)
    detJ: np.ndarray  # (ne, nq) signed Jacobian determinant
    dx: np.ndarray  # (ne, nq) |det J| times the quadrature weight (no 2 pi r)
    grad: np.ndarray  # (2, nb, ne, nq) global gradients of the scalar basis functions


class Assembly:
    """Fixed structure of a vector (``ElementVector``) basis on ``mesh`` and ``intorder``."""

    def __init__(self, mesh, element, intorder):
        basis = Basis(mesh, element, intorder=intorder)
        self.N = basis.N
        quad = basis.X  # reference quadrature points (2, nq)
        self.weights = basis.W  # (nq,)
        # isoparametric map: the mesh's own element on its dofs
        melem = mesh.elem()
        self.map_nodes = mesh.dofs.element_dofs  # (nm, ne) into mesh.doflocs
        self.map_phi = np.array([melem.lbasis(quad, k)[0] for k in range(self.map_nodes.shape[0])])  # (nm, nq)
        self.map_dphi = np.array([melem.lbasis(quad, k)[1] for k in range(self.map_nodes.shape[0])])  # (nm, 2, nq)
        # velocity: scalar element per component, dofs interleaved (u_r, u_z) per node
        edofs = basis.element_dofs  # (2 nb, ne)
        if not (np.array_equal(edofs[1::2], edofs[0::2] + 1) and np.all(edofs[0::2] % 2 == 0)):
            raise ValueError("fem.assembly expects interleaved (r, z) vector dofs per node")
        self.element_dofs = edofs
        self.nodes = edofs[0::2] // 2  # (nb, ne) scalar node of each local basis function
        selem = element.elem
        nb = self.nodes.shape[0]
        self.phi = np.array([selem.lbasis(quad, k)[0] for k in range(nb)])  # (nb, nq)
        self.dphi = np.array([selem.lbasis(quad, k)[1] for k in range(nb)])  # (nb, 2, nq)
        self.nb, self.ne, self.nq = nb, edofs.shape[1], quad.shape[1]
        # CSR pattern of all couplings (row: test dof, column: trial dof) and the slot of every
        # local entry data[j, i, e] (trial j, test i: the layout of skfem's BilinearForm)
        n_loc = 2 * nb
        rows = np.broadcast_to(edofs[None, :, :], (n_loc, n_loc, self.ne)).ravel()
        cols = np.broadcast_to(edofs[:, None, :], (n_loc, n_loc, self.ne)).ravel()
        key = rows.astype(np.int64) * self.N + cols
        uniq, self.slot = np.unique(key, return_inverse=True)
        self.indices = (uniq % self.N).astype(np.int32)
        self.indptr = np.searchsorted(uniq // self.N, np.arange(self.N + 1)).astype(np.int32)
        self.nnz = uniq.size
        self.vslot = edofs.ravel()  # rows of the load vector entries data[i, e]

    # -- geometry ---------------------------------------------------------------------------------
    def geometry(self, X) -> Geometry:
        """``X``: node positions (2, n_nodes) of the moved mesh."""
        Xe = X[:, self.map_nodes]  # (2, nm, ne)
        x = np.einsum("ake,kq->aeq", Xe, self.map_phi)
        J = np.einsum("ake,kbq->abeq", Xe, self.map_dphi)  # J[a, b] = d x_a / d xi_b
        det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
        inv = np.array([[J[1, 1], -J[0, 1]], [-J[1, 0], J[0, 0]]]) / det  # inv[b, a] = d xi_b / d x_a
        grad = np.einsum("baeq,kbq->akeq", inv, self.dphi)
        return Geometry(x=x, detJ=det, dx=np.abs(det) * self.weights, grad=grad)

    def fields(self, g: Geometry):
        """Trial and test vector basis functions as DiscreteFields with the local index on extra
        axes: trial (2, n_loc, 1, ne, nq), test (2, 1, n_loc, ne, nq); function 2k + c is
        ``phi_k e_c``."""
        n_loc = 2 * self.nb
        val = np.zeros((2, n_loc, self.ne, self.nq))
        grd = np.zeros((2, 2, n_loc, self.ne, self.nq))
        phi = np.broadcast_to(self.phi[:, None, :], (self.nb, self.ne, self.nq))
        for c in range(2):
            val[c, c::2] = phi
            grd[c, :, c::2] = g.grad
        trial = DiscreteField(value=val[:, :, None], grad=grd[:, :, :, None])
        test = DiscreteField(value=val[:, None], grad=grd[:, :, None])
        return trial, test

    def local(self, form, g: Geometry, fields=None, **coeffs) -> np.ndarray:
        """Element matrices ``data[j, i, e]`` (trial j, test i) of ``form`` (a ``skfem.BilinearForm``
        of ``fem.forms``) with quadrature-point coefficients ``coeffs`` (arrays (ne, nq));
        ``fields``: :meth:`fields` of ``g``, when already built."""
        trial, test = self.fields(g) if fields is None else fields
        p = SimpleNamespace(x=g.x, **coeffs)
        return np.sum(form.form(trial, test, p) * g.dx, axis=-1)

    def bilinear(self, form, g: Geometry, fields=None, **coeffs) -> sp.csr_matrix:
        """The matrix of ``form`` (see :meth:`local`) in the fixed CSR pattern."""
        return self.matrix(self.local(form, g, fields, **coeffs))

    def matrix(self, data) -> sp.csr_matrix:
        """CSR matrix of local entries ``data[j, i, e]`` (trial j, test i) in the fixed pattern."""
        vals = np.bincount(self.slot, weights=np.broadcast_to(data, (2 * self.nb, 2 * self.nb, self.ne)).ravel(),
                           minlength=self.nnz)
        return sp.csr_matrix((vals, self.indices, self.indptr), shape=(self.N, self.N))

    def linear(self, form, g: Geometry, fields=None, **coeffs) -> np.ndarray:
        """The load vector of ``form`` (a ``skfem.LinearForm``) with coefficients ``coeffs``."""
        test = (self.fields(g) if fields is None else fields)[1]
        test = DiscreteField(value=np.asarray(test)[:, 0], grad=test.grad[:, :, 0])
        p = SimpleNamespace(x=g.x, **coeffs)
        data = np.sum(form.form(test, p) * g.dx, axis=-1)  # (test, ne)
        return np.bincount(self.vslot, weights=np.broadcast_to(data, (2 * self.nb, self.ne)).ravel(), minlength=self.N)

    def interpolate(self, g: Geometry, u) -> DiscreteField:
        """The vector field of dofs ``u`` at the quadrature points: value (2, ne, nq), grad (2, 2, ne, nq)."""
        ue = np.stack([u[self.element_dofs[0::2]], u[self.element_dofs[1::2]]])  # (2, nb, ne)
        return DiscreteField(value=np.einsum("cke,kq->ceq", ue, self.phi),
                             grad=np.einsum("cke,akeq->caeq", ue, g.grad))
