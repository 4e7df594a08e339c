"""Radial flow of the axisymmetric FE model against closed forms (SPEC 9).

In the frictionless die ``v_r = 0``, so the hoop strain rate ``v_r / r`` and the radial and hoop
stresses meet no closed form there. Two references that involve them:

- a manufactured solution: smooth ``v_r(r, z)``, ``v_z(r, z)``, the body force of the linear
  viscous law derived by hand from the cylindrical equilibrium equations (checked here by finite
  differences of the analytic field), solved with the project's forms and assembly; the error
  converges at the element's order;
- free sintering of a cylinder whose lateral surface is free (``DieConfig`` has no option that
  releases the wall; ``DieModel`` takes a mesh whose ``wall`` boundary is empty, which frees
  it): the exact solution is isotropic shrinkage ``v = (e_dot / 3) x`` with
  ``e_dot = -sigma_s / K``, a linear field the elements reproduce exactly.
"""

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse.linalg as spla
from skfem import Basis, LinearForm

from multisinter.dem.schedule import Stage
from multisinter.fem import DieConfig, DieModel
from multisinter.fem.assembly import Assembly
from multisinter.fem.die import _vector_element
from multisinter.fem.forms import TWO_PI, viscous_power
from multisinter.fem.mesh import die_mesh
from multisinter.homogenization.material_point import VISCOUS, ProcessSchedule
from multisinter.homogenization.olevsky import OlevskyMaterial

pytestmark = pytest.mark.filterwarnings("ignore::multisinter.fem.errors.LockingWarning")

# -- the manufactured solution --------------------------------------------------------------------
# Domain 0 <= r, z <= 1, constant viscosities, lam = K - 2G/3 (so sigma = 2 G D + lam tr(D) I).
# Field (v_r odd in r and 0 on the axis, v_z even in r; both vanish on r = 1, z = 0, z = 1):
#     v_r = r (1 - r^2) s(z),  v_z = (1 - r^2) q(z),  s = sin(pi z),  q = sin(2 pi z)
# Rate of deformation:
#     D_rr = (1 - 3 r^2) s,  D_tt = v_r / r = (1 - r^2) s,  D_zz = (1 - r^2) q',
#     D_rz = (r (1 - r^2) s' - 2 r q) / 2,  e = tr D = (2 - 4 r^2) s + (1 - r^2) q'
# Stress: s_rr = 2G (1 - 3r^2) s + lam e,  s_tt = 2G (1 - r^2) s + lam e,
#     s_zz = 2G (1 - r^2) q' + lam e,  s_rz = G r ((1 - r^2) s' - 2 q)
# Equilibrium with a body force f (cylindrical coordinates, axisymmetric):
#     d_r s_rr + d_z s_rz + (s_rr - s_tt) / r + f_r = 0
#     d_r s_rz + s_rz / r + d_z s_zz + f_z = 0
# With d_r e = -8 r s - 2 r q' and d_z e = (2 - 4 r^2) s' + (1 - r^2) q'':
#     d_r s_rr = -12 G r s + lam (-8 r s - 2 r q'),  d_z s_rz = G r ((1 - r^2) s'' - 2 q'),
#     (s_rr - s_tt) / r = -4 G r s
#  => f_r = r (16 G s + lam (8 s + 2 q') - G (1 - r^2) s'' + 2 G q')
#     d_r s_rz + s_rz / r = G ((2 - 4 r^2) s' - 4 q),
#     d_z s_zz = 2 G (1 - r^2) q'' + lam ((2 - 4 r^2) s' + (1 - r^2) q'')
#  => f_z = -((G + lam) (2 - 4 r^2) s' - 4 G q + (2 G + lam) (1 - r^2) q'')
G_MS, K_MS = 1.0, 3.0
LAM_MS = K_MS - 2.0 * G_MS / 3.0


def _s(z, k=0):
    return (np.sin(np.pi * z), np.pi * np.cos(np.pi * z), -(np.pi**2) * np.sin(np.pi * z))[k]


def _q(z, k=0):
    w = 2.0 * np.pi
    return (np.sin(w * z), w * np.cos(w * z), -(w**2) * np.sin(w * z))[k]


def ms_velocity(r, z):
    return r * (1 - r**2) * _s(z), (1 - r**2) * _q(z)


def ms_rate(r, z):
    """(D_rr, D_zz, D_tt, D_rz) of the manufactured field, by hand."""
    return (
        (1 - 3 * r**2) * _s(z),
        (1 - r**2) * _q(z, 1),
        (1 - r**2) * _s(z),
        0.5 * (r * (1 - r**2) * _s(z, 1) - 2 * r * _q(z)),
    )


def ms_body_force(r, z):
    G, lam = G_MS, LAM_MS
    s, s1, s2 = _s(z), _s(z, 1), _s(z, 2)
    q, q1, q2 = _q(z), _q(z, 1), _q(z, 2)
    fr = r * (16 * G * s + lam * (8 * s + 2 * q1) - G * (1 - r**2) * s2 + 2 * G * q1)
    fz = -((G + lam) * (2 - 4 * r**2) * s1 - 4 * G * q + (2 * G + lam) * (1 - r**2) * q2)
    return fr, fz


@LinearForm
def body_force_power(w, p):
    """int f . w 2 pi r dA of the manufactured body force."""
    fr, fz = ms_body_force(p.x[0], p.x[1])
    return (fr * w[0] + fz * w[1]) * TWO_PI * p.x[0]


def test_manufactured_body_force_satisfies_the_cylindrical_equilibrium():
    """The hand derivation above, checked by central differences of the analytic velocity:
    D from differences of v, sigma from D, div sigma from differences of sigma (hoop terms
    included). Step 1e-3: truncation ~h^2 times the fourth derivatives (~1e-5 of |f|), round-off
    ~1e-16/h^2 = 1e-10; tolerance 1e-4 of max |f|."""
    h = 1e-3
    rng = np.random.default_rng(3)
    r, z = rng.uniform(0.05, 0.95, 50), rng.uniform(0.05, 0.95, 50)

    def stress(r, z):
        vr, vz = ms_velocity(r, z)
        d_r = [(a - b) / (2 * h) for a, b in zip(ms_velocity(r + h, z), ms_velocity(r - h, z))]
        d_z = [(a - b) / (2 * h) for a, b in zip(ms_velocity(r, z + h), ms_velocity(r, z - h))]
        D = (d_r[0], d_z[1], vr / r, 0.5 * (d_z[0] + d_r[1]))
        e = D[0] + D[1] + D[2]
        return [2 * G_MS * D[i] + LAM_MS * e * (i < 3) for i in range(4)]

    S = stress(r, z)
    Sr = [(a - b) / (2 * h) for a, b in zip(stress(r + h, z), stress(r - h, z))]
    Sz = [(a - b) / (2 * h) for a, b in zip(stress(r, z + h), stress(r, z - h))]
    fr = -(Sr[0] + Sz[3] + (S[0] - S[2]) / r)
    fz = -(Sr[3] + S[3] / r + Sz[1])
    ref = ms_body_force(r, z)
    scale = max(np.abs(ref[0]).max(), np.abs(ref[1]).max())
    assert np.abs(fr - ref[0]).max() < 1e-4 * scale
    assert np.abs(fz - ref[1]).max() < 1e-4 * scale
    # and the strain rates of the comment above, by central differences of v: error h^2/6 v''',
    # (2 pi)^3 h^2 / 6 = 4e-5 for sin(2 pi z) (measured 4.0e-5); tolerance 1e-4
    vr, vz = ms_velocity(r, z)
    d_r = [(a - b) / (2 * h) for a, b in zip(ms_velocity(r + h, z), ms_velocity(r - h, z))]
    d_z = [(a - b) / (2 * h) for a, b in zip(ms_velocity(r, z + h), ms_velocity(r, z - h))]
    fd = (d_r[0], d_z[1], vr / r, 0.5 * (d_z[0] + d_r[1]))
    assert max(np.abs(a - b).max() for a, b in zip(ms_rate(r, z), fd)) < 1e-4


def _ms_errors(n, element, order):
    """Relative L2 error of v and of D (the four components, hoop included; an H1-type norm),
    weighted by 2 pi r, on an n x n mesh: axis v_r = 0 (v_z free there, as in the die model),
    both components 0 on r = 1, z = 0, z = 1."""
    mesh = die_mesh(1.0, 1.0, n, n, element, order)
    el, o = _vector_element(mesh)
    intorder = 2 * o + 3  # above the die model's 2p + 1: the load and the error norms are not
    asb = Assembly(mesh, el, intorder)  # polynomial
    g = asb.geometry(mesh.doflocs)
    ne, nq = g.dx.shape
    A = asb.bilinear(viscous_power, g, G=np.full((ne, nq), G_MS), K=np.full((ne, nq), K_MS))
    b = asb.linear(body_force_power, g)
    basis = Basis(mesh, el, intorder=intorder)
    fixed = np.unique(
        np.concatenate(
            [basis.get_dofs(mesh.boundaries["axis"]).all("u^1")]
            + [basis.get_dofs(mesh.boundaries[k]).all() for k in ("wall", "bottom", "top")]
        )
    )
    free = np.setdiff1d(np.arange(asb.N), fixed)
    u = np.zeros(asb.N)
    u[free] = spla.spsolve(A[free][:, free].tocsc(), b[free])
    uh = asb.interpolate(g, u)
    r, z = g.x
    w = TWO_PI * r * g.dx
    v = ms_velocity(r, z)
    e_v = sum(np.sum((uh[c] - v[c]) ** 2 * w) for c in range(2))
    n_v = sum(np.sum(v[c] ** 2 * w) for c in range(2))
    gr = uh.grad
    Dh = (gr[0][0], gr[1][1], uh[0] / r, 0.5 * (gr[0][1] + gr[1][0]))
    D = ms_rate(r, z)
    wt = (1.0, 1.0, 1.0, 2.0)  # D : D counts the rz entry twice
    e_d = sum(wt[i] * np.sum((Dh[i] - D[i]) ** 2 * w) for i in range(4))
    n_d = sum(wt[i] * np.sum(D[i] ** 2 * w) for i in range(4))
    return np.sqrt(e_v / n_v), np.sqrt(e_d / n_d)


@pytest.mark.parametrize("element,order", [("tri", 1), ("tri", 2), ("quad", 1), ("quad", 2)])
def test_manufactured_solution_converges_at_the_element_order(element, order):
    """L2 error of v at order p + 1, of D at order p, on meshes 8-16-32 (p = 1) and 4-8-16
    (p = 2).

    Measured rates (coarse pair, fine pair; v then D): P1 1.87, 1.96 and 0.98, 1.00; P2 3.09,
    3.07 and 1.93, 1.98; Q1 1.97, 1.99 and 0.99, 1.00; Q2 3.02, 3.01 and 1.97, 1.99. Asserted:
    every rate within 0.2 of p + 1 (v) and p (D): the largest measured distance, 0.13 (P1's
    pre-asymptotic coarse pair), with a margin of 0.07. Dropping the hoop term ``v_r / r`` from
    ``fem.forms.strain_rate`` stalls the L2 error at 0.3 (rates about -0.1).
    """
    ns = (8, 16, 32) if order == 1 else (4, 8, 16)
    errs = np.array([_ms_errors(n, element, order) for n in ns])
    rates = np.log2(errs[:-1] / errs[1:])  # (pair, norm)
    assert np.all(np.abs(rates[:, 0] - (order + 1)) < 0.2), (errs, rates)
    assert np.all(np.abs(rates[:, 1] - order) < 0.2), (errs, rates)


# -- free sintering with a free lateral surface --------------------------------------------------
MAT = OlevskyMaterial()
T_HOLD = 1673.15
HOLD = 7200.0


def free_die(nr=4, nz=3, seed=0):
    """The die model of a free cylinder: no wall (empty ``wall`` boundary), flexible punch at zero
    pressure (free top face), frictionless bottom punch (the mirror plane ``v_z = 0``). Interior
    vertices moved at random by up to 0.2 of an element (straight edges) so that no symmetry of
    the mesh helps."""
    cfg = DieConfig(nr=nr, nz=nz, order=2, punch="flexible", rtol=1e-7)
    mesh = cfg.mesh()
    X = mesh.doflocs.copy()
    nv = int(mesh.t.max()) + 1  # the vertices come first, then one mid-side node per facet
    edge = 1e-9 * cfg.radius
    P = X[:, :nv]
    inner = np.where(
        (P[0] > edge) & (P[0] < cfg.radius - edge) & (P[1] > edge) & (P[1] < cfg.height - edge)
    )[0]
    h = np.array([[cfg.radius / nr], [cfg.height / nz]])
    X[:, inner] += 0.2 * h * np.random.default_rng(seed).uniform(-1, 1, (2, inner.size))
    X[:, nv:] = 0.5 * (X[:, mesh.facets[0]] + X[:, mesh.facets[1]])  # straight edges
    bnd = dict(mesh.boundaries)
    bnd["wall"] = np.zeros(0, dtype=bnd["wall"].dtype)
    mesh = replace(mesh, doflocs=X, _boundaries=bnd)
    schedule = ProcessSchedule((Stage("sintering", HOLD, T_HOLD, T_HOLD, 0.0, 0.0),))
    return DieModel(MAT, schedule, cfg, mesh)


def test_free_cylinder_shrinks_isotropically():
    """Free sintering, no wall: ``v_r = e r / 3``, ``v_z = e z / 3`` with ``e = -sigma_s / K``.

    - The velocity field at the start against the closed form, ``e`` from the Olevsky law at the
      fill density (the law's formulas, module ``homogenization.olevsky``): the field is linear,
      in the element space, so the FE reproduces it to round-off (measured 5e-15 of max |v|;
      tolerance 1e-9). Without the hoop term the solve gives ``3K / (2K + 2G/3)`` times the
      closed form (the r and z faces free, the hoop direction not counted): 9/7 at 0.60.
    - Over a 2 h hold (14 steps): geometric similarity, every node at ``x_0 (rho_0 /
      rho)^(1/3)`` (measured 2e-16 of the radius; tolerance 1e-10), one density in every cell
      (measured 3e-15; tolerance 1e-12), and the density against the closed form of
      ``d rho/dt = rho sigma_s / K = 9 gamma_s / (4 r_0 eta_0) (1 - rho)``:
      ``rho = 1 - (1 - rho_0) exp(-9 gamma_s t / (4 r_0 eta_0))`` (measured 3e-13 with dp54 at
      rtol 1e-7; tolerance 1e-9, 3000 times that; a 1 % error of ``sigma_s / K`` moves the end
      density by 6e-4).
    """
    m = free_die()
    X0 = m.mesh0.doflocs
    rho0 = m.config.fill_density
    ev = m.evaluate(0.0, X0, None, VISCOUS, 0)
    eta0 = float(MAT.eta0(T_HOLD))
    gamma, r0 = MAT.material.surface_energy, MAT.particle_radius
    K = 4.0 / 3.0 * eta0 * rho0**3 / (1.0 - rho0)
    e_dot = -(3.0 * gamma / r0 * rho0**2) / K
    V_exact = e_dot / 3.0 * X0
    scale = np.abs(V_exact).max()
    assert np.abs(ev["V"] - V_exact).max() < 1e-9 * scale, np.abs(ev["V"] - V_exact).max() / scale
    ds = m.run()
    rho = ds.mean_relative_density.values
    assert rho[-1] > rho0 + 0.05  # the hold densifies (0.60 -> 0.66)
    similar = X0.T[None] * ((rho0 / rho) ** (1.0 / 3.0))[:, None, None]
    assert np.abs(ds.position.values - similar).max() < 1e-10 * m.config.radius
    assert np.ptp(ds.relative_density.values, axis=1).max() < 1e-12
    c = 9.0 * gamma / (4.0 * r0 * eta0)
    ref = 1.0 - (1.0 - rho0) * np.exp(-c * ds.time.values)
    assert np.abs(rho - ref).max() < 1e-9, np.abs(rho - ref).max()
