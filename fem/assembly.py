"""Assembly on the moving Lagrangian mesh, with the structure built once.

The die model moves the nodes of one mesh: the element connectivity, the reference basis
functions at the quadrature points and the sparsity pattern of the matrix never change; only the
geometry (Jacobians, radii, gradients) does. :class:`Assembly` holds what is fixed and computes
what moves with array operations:

- :meth:`Assembly.geometry`: the isoparametric map ``x = sum_k X_k phi_k(xi)`` of every element at
  every quadrature point, its Jacobian ``J = dx/dxi``, ``dx = |det J| w`` and the global
  gradients ``grad phi_k = J^-T dphi_k/dxi`` (what ``skfem.Basis`` computes, without rebuilding it);
- :meth:`Assembly.bilinear` / :meth:`Assembly.linear`: a form of :mod:`fem.forms` evaluated once
  per quadrature point on the six unit features of each argument (value and gradient components:
  the form's coefficient matrix, as the form is bilinear and first order), contracted with the basis
  functions' features and ``dx`` per element (``einsum``) and summed into the fixed CSR pattern (or
  the load vector) by one ``np.bincount``, instead of ``skfem.asm``'s Python loop over the pairs of
  local basis functions;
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
        self.map_phi = np.array(
            [melem.lbasis(quad, k)[0] for k in range(self.map_nodes.shape[0])]
        )  # (nm, nq)
        self.map_dphi = np.array(
            [melem.lbasis(quad, k)[1] for k in range(self.map_nodes.shape[0])]
        )  # (nm, 2, nq)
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
        inv = (
            np.array([[J[1, 1], -J[0, 1]], [-J[1, 0], J[0, 0]]]) / det
        )  # inv[b, a] = d xi_b / d x_a
        grad = np.einsum("baeq,kbq->akeq", inv, self.dphi)
        return Geometry(x=x, detJ=det, dx=np.abs(det) * self.weights, grad=grad)

    # -- forms ----------------------------------------------------------------------------------
    # A first-order bilinear form is f(v, w) = sum_ab C_ab(x) F_a(v) F_b(w) over the six features
    # F = (v_r, dv_r/dr, dv_r/dz, v_z, dv_z/dr, dv_z/dz) of each argument, feature 3c + a: component
    # c, a = value, d/dr, d/dz; C_ab is the form itself on the unit features (a field whose feature
    # a
    # is 1 and the others 0). The local basis function 2k + c is phi_k e_c: its features are phi_k
    # (value of component c) and grad phi_k (gradient row c).
    @staticmethod
    def _units(axis):
        val = np.zeros((2, 6))
        grd = np.zeros((2, 2, 6))
        for c in range(2):
            val[c, 3 * c] = 1.0
            for a in range(2):
                grd[c, a, 3 * c + 1 + a] = 1.0
        shape = (6, 1) if axis == 0 else (1, 6)
        return DiscreteField(
            value=val.reshape((2,) + shape + (1, 1)), grad=grd.reshape((2, 2) + shape + (1, 1))
        )

    def _coefficients(self, form, g: Geometry, *units, **coeffs):
        """The form on the unit features, times dx, by (component, value/d/dr/d/dz) per argument:
        (2, 3, 2, 3, ne, nq) for a bilinear form (trial first), (2, 3, ne, nq) for a linear one."""
        C = form.form(*units, SimpleNamespace(x=g.x, **coeffs)) * g.dx
        return np.broadcast_to(C, (6,) * len(units) + g.dx.shape).reshape(
            (2, 3) * len(units) + g.dx.shape
        )

    def _shape(self, g: Geometry):
        """(3, nb, ne, nq): value, d/dr and d/dz of the scalar basis functions."""
        return np.concatenate(
            [np.broadcast_to(self.phi[None, :, None, :], (1, self.nb, self.ne, self.nq)), g.grad]
        )

    def coefficients(self, form, g: Geometry, **coeffs) -> np.ndarray:
        """The coefficient matrix (times dx) of ``form`` (a ``skfem.BilinearForm`` of ``fem.forms``,
        bilinear and first order) with quadrature-point coefficients ``coeffs`` (arrays (ne, nq)):
        linear in the form, so the coefficients of a sum of forms are the sum of theirs."""
        return self._coefficients(form, g, self._units(0), self._units(1), **coeffs)

    def local(self, C, g: Geometry) -> np.ndarray:
        """Element matrices ``data[j, i, e]`` (trial j, test i) of the :meth:`coefficients`
        ``C``."""
        P = self._shape(g)
        W = np.einsum("cadbeq,bleq->cadleq", C, P)
        K = np.einsum("akeq,cadleq->kclde", P, W)
        return K.reshape(2 * self.nb, 2 * self.nb, self.ne)

    def bilinear(self, form, g: Geometry, **coeffs) -> sp.csr_matrix:
        """The matrix of ``form`` (see :meth:`coefficients`) in the fixed CSR pattern."""
        return self.matrix(self.local(self.coefficients(form, g, **coeffs), g))

    def matrix(self, data) -> sp.csr_matrix:
        """CSR matrix of local entries ``data[j, i, e]`` (trial j, test i) in the fixed pattern."""
        vals = np.bincount(self.slot, weights=data.ravel(), minlength=self.nnz)
        return sp.csr_matrix((vals, self.indices, self.indptr), shape=(self.N, self.N))

    def linear(self, form, g: Geometry, **coeffs) -> np.ndarray:
        """The load vector of ``form`` (a ``skfem.LinearForm``, first order) with coefficients
        ``coeffs``."""
        u = self._units(0)
        test = DiscreteField(value=np.asarray(u)[:, :, 0], grad=u.grad[:, :, :, 0])  # (2, 6, 1, 1)
        C = self._coefficients(form, g, test, **coeffs)  # (2, 3, ne, nq)
        L = np.einsum("dbeq,bleq->lde", C, self._shape(g))
        return np.bincount(
            self.vslot, weights=L.reshape(2 * self.nb, self.ne).ravel(), minlength=self.N
        )

    def interpolate(self, g: Geometry, u) -> DiscreteField:
        """The vector field of dofs ``u`` at the quadrature points: value (2, ne, nq), grad (2, 2,
        ne, nq)."""
        ue = np.stack([u[self.element_dofs[0::2]], u[self.element_dofs[1::2]]])  # (2, nb, ne)
        return DiscreteField(
            value=np.einsum("cke,kq->ceq", ue, self.phi),
            grad=np.einsum("cke,akeq->caeq", ue, g.grad),
        )
