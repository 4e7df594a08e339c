"""Weak forms of the axisymmetric quasi-static problem (SPEC 9), written as on paper.

Unknown: velocity ``v = (v_r, v_z)`` (in the rate-independent loading regime, its rate
problem). Coordinates ``x = (r, z)``. Rate of deformation in the (r, z, theta) components::

    D_rr = d v_r/dr,  D_zz = d v_z/dz,  D_rz = (d v_r/dz + d v_z/dr)/2,  D_tt = v_r / r  (hoop)

Material law (SPEC 8), at every quadrature point::

    sigma = 2 G D' + K tr(D) I + sigma0      (sigma0 = sigma_s I: sintering stress)

Virtual power, with the axisymmetric volume element ``dV = 2 pi r dr dz``::

    int_Omega sigma(v) : D(w) dV  =  int_Gamma_top t . w dA        for all admissible w
    a(v, w) = int (2 G D'(v):D'(w) + K tr D(v) tr D(w)) 2 pi r dr dz
    l(w)    = int t . w 2 pi r ds  -  int sigma0 : D(w) 2 pi r dr dz

Loading regime (rate problem, updated Lagrangian): the equilibrium ``int sigma : grad w dV = l(w)``
holds on the moving mesh at all times, so its time derivative (with ``w`` convected by the mesh,
``d/dt grad w = -grad w L``, ``d/dt dV = tr L dV``) is the rate equation::

    int (C : D(v)) : D(w) dV + int (sigma : grad w tr L(v) - sigma : (grad w L(v))) dV = dl/dt (w)

The second integral (``initial_stress_rate``, nonsymmetric) is the geometric (initial-stress)
term; without it the integrated stress drifts out of equilibrium with the punch force by the
order of sigma/M times the strain (0.3 % at the end of a 30 MPa loading with wall friction).

Symmetric tensors are carried as their four (r, z, theta, rz) components ``(rr, zz, tt, rz)``.
"""

from __future__ import annotations

import numpy as np
from skfem import BilinearForm, LinearForm

__all__ = [
    "strain_rate",
    "tr",
    "dev",
    "ddot",
    "to_tensor",
    "from_tensor",
    "viscous_power",
    "prestress_power",
    "punch_traction",
    "initial_stress_rate",
]

TWO_PI = 2.0 * np.pi


def strain_rate(v, r):
    """(D_rr, D_zz, D_tt, D_rz) of a vector field ``v`` (a skfem DiscreteField) at radius ``r``."""
    g = v.grad
    return (g[0][0], g[1][1], v[0] / r, 0.5 * (g[0][1] + g[1][0]))


def tr(A):
    return A[0] + A[1] + A[2]


def dev(A):
    m = tr(A) / 3.0
    return (A[0] - m, A[1] - m, A[2] - m, A[3])


def ddot(A, B):
    """A : B of two symmetric tensors in (rr, zz, tt, rz) components."""
    return A[0] * B[0] + A[1] * B[1] + A[2] * B[2] + 2.0 * A[3] * B[3]


def to_tensor(A):
    """(rr, zz, tt, rz) components -> (..., 3, 3) array ordered (r, z, theta)."""
    A = [np.asarray(a) for a in A]
    out = np.zeros(np.broadcast(*A).shape + (3, 3))
    out[..., 0, 0], out[..., 1, 1], out[..., 2, 2] = A[0], A[1], A[2]
    out[..., 0, 1] = out[..., 1, 0] = A[3]
    return out


def from_tensor(S):
    """(..., 3, 3) ordered (r, z, theta) -> (rr, zz, tt, rz) components (stacked on axis 0)."""
    return np.stack([S[..., 0, 0], S[..., 1, 1], S[..., 2, 2], S[..., 0, 1]])


@BilinearForm
def viscous_power(v, w, p):
    """a(v, w) = int (2 G D'(v) : D'(w) + K tr D(v) tr D(w)) 2 pi r dA."""
    r = p.x[0]
    Dv, Dw = strain_rate(v, r), strain_rate(w, r)
    return (2.0 * p.G * ddot(dev(Dv), dev(Dw)) + p.K * tr(Dv) * tr(Dw)) * TWO_PI * r


@LinearForm
def prestress_power(w, p):
    """int sigma0 : D(w) 2 pi r dA, with sigma0 = (s_rr, s_zz, s_tt, s_rz) at quadrature points."""
    r = p.x[0]
    return ddot((p.s_rr, p.s_zz, p.s_tt, p.s_rz), strain_rate(w, r)) * TWO_PI * r


@LinearForm
def punch_traction(w, p):
    """int t . w 2 pi r ds on the top face, uniform pressure t = -p n (flexible punch; n the
    outward normal of the current face). Its z-resultant is p times the *projected* area, p pi R^2
    for any shape of the face (the face spans 0 <= r <= R), so the punch force is the prescribed
    one however the face bends; a dead load -p e_z per current area would exceed it by the
    face's extra area (2 % once friction bends the face)."""
    return -p.pressure * (w[0] * p.n[0] + w[1] * p.n[1]) * TWO_PI * p.x[0]


def _grad_with_hoop(v, r):
    """Full velocity gradient in (r, z, theta): 2x2 in-plane block and the hoop entry v_r/r."""
    g = v.grad
    return ((g[0][0], g[0][1]), (g[1][0], g[1][1])), v[0] / r


@BilinearForm
def initial_stress_rate(v, w, p):
    """int (sigma : grad w tr L(v) - sigma : (grad w L(v))) 2 pi r dA, sigma = (s_rr, s_zz, s_tt,
    s_rz).

    ``grad w`` and ``L(v) = grad v`` are the unsymmetrized gradients with the hoop entries
    ``w_r/r`` and ``v_r/r`` (axisymmetry: no r-theta or z-theta coupling).
    """
    r = p.x[0]
    Gw, hw = _grad_with_hoop(w, r)
    Lv, hv = _grad_with_hoop(v, r)
    S = ((p.s_rr, p.s_rz), (p.s_rz, p.s_zz))
    trL = Lv[0][0] + Lv[1][1] + hv
    s_gw = sum(S[i][j] * Gw[i][j] for i in range(2) for j in range(2)) + p.s_tt * hw
    s_gwl = (
        sum(S[i][j] * Gw[i][k] * Lv[k][j] for i in range(2) for j in range(2) for k in range(2))
        + p.s_tt * hw * hv
    )
    return (s_gw * trL - s_gwl) * TWO_PI * r
