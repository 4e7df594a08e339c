"""Wall friction of the FE die (SPEC 9) against Janssen and the Coulomb law.

A column of a material with a constant lateral stress ratio ``k = sigma_rr / sigma_zz`` in a die
of radius ``R`` with wall friction ``mu``: the force balance of a horizontal slice,
``d(pi R^2 sigma_zz) = 2 pi R mu k sigma_zz d(depth)``, gives Janssen's decay

    sigma_zz(depth) = sigma_0 exp(-2 mu k depth / R)      (depth below the moving punch)

The slice closure (one ratio ``k`` over the whole cross-section) is exact to first order in
``mu``: friction bends the flow, and the ratio at the wall departs from ``k`` by ``O(mu)``, so the
decay exponent carries a relative error ``O(mu)`` and the stress a relative error
``O(mu^2 depth / R)``. Measured here (P2, H/R = 4): the largest relative deviation of the
slab-mean axial stress from Janssen is 0.20-0.23 mu^2 for the viscous law with k = 1/2,
0.15-0.19 mu^2 for the Heckel compaction tangent (k = k0 = 0.4), for mu from 0.05 to 0.4; it
changes by less than 0.4 % of itself between 4x16, 8x32 and 16x64 meshes for mu <= 0.2 (5 % at
mu = 0.4): the deviation is the closure's, not the discretisation's.
"""

import numpy as np
import pytest

from multisinter.dem.schedule import Stage
from multisinter.fem import DieConfig, DieModel
from multisinter.homogenization.material_point import (
    COMPACTION,
    VISCOUS,
    LinearViscous,
    MaterialPointBase,
    ProcessSchedule,
)
from multisinter.homogenization.olevsky import OlevskyMaterial

R, H, P = 0.01, 0.04, 30e6  # a slender column (H/R = 4): the stress decays to 0.45-0.8
NR, NZ = 8, 32
G_V = 1e9  # Pa s
K_V = 8.0 / 3.0 * G_V  # uniaxial flow: k = (K - 2G/3) / (K + 4G/3) = 1/2


class ConstantViscous(MaterialPointBase):
    """``sigma = 2 G D' + K tr(D) I``, constant G and K, no sintering stress."""

    name = "constant-viscous"

    def viscous_coefficients(self, relative_density, temperature):
        shape = np.shape(relative_density)
        return LinearViscous(np.full(shape, G_V), np.full(shape, K_V), np.zeros(shape))


def _solve(regime, mu):
    """One solve on the fill state: the viscous law (stress) or the compaction tangent of the
    Olevsky material at room temperature (stress rate of the first loading step). Returns the
    model, its evaluation, the axial stress (or rate) it is driven by and the lateral ratio."""
    if regime == "viscous":
        mat, k = ConstantViscous(), (K_V - 2 * G_V / 3) / (K_V + 4 * G_V / 3)
        schedule = ProcessSchedule((Stage("sintering", 100.0, 1673.15, 1673.15, P, P),))
    else:
        mat = OlevskyMaterial()
        k = mat.lateral_stress_ratio
        schedule = ProcessSchedule.loading_only(P)
    cfg = DieConfig(radius=R, height=H, nr=NR, nz=NZ, order=2, wall_friction=mu)
    m = DieModel(mat, schedule, cfg)
    S0 = np.zeros((4,) + m.mass_q.shape)
    ev = m.evaluate(0.0, m.mesh0.doflocs, S0, VISCOUS if regime == "viscous" else COMPACTION, 0)
    return m, ev, k


def _slab_means(m, ev, regime):
    """Volume mean of sigma_zz (or its rate) over each row of elements, bottom to top."""
    s = ev["sigma"][1] if regime == "viscous" else ev["dS"][1]
    dV = ev["dV"]
    row = np.clip((ev["geometry"].x[1].mean(axis=1) / H * NZ).astype(int), 0, NZ - 1)
    return np.bincount(row, weights=(s * dV).sum(axis=1), minlength=NZ) / np.bincount(
        row, weights=dV.sum(axis=1), minlength=NZ
    )


@pytest.mark.parametrize("regime", ["viscous", "compaction"])
@pytest.mark.parametrize("mu", [0.1, 0.3])
def test_axial_stress_decays_as_janssen(regime, mu):
    """Slab means of the axial stress against Janssen's slab means,
    ``-p (exp(-a d0) - exp(-a d1)) / (a (d1 - d0))`` with ``a = 2 mu k / R`` (the stress rate and
    the pressure rate in the compaction regime).

    Tolerance: ``0.3 mu^2`` relative, the closure error (module docstring; measured here 0.22
    and 0.19 mu^2 for the viscous law at mu = 0.1 and 0.3, 0.18 and 0.16 mu^2 for the compaction
    tangent, mesh independent): a margin of 1.35 over the largest. Janssen's decay over the
    column is to 0.67 and 0.30 (viscous), 0.73 and 0.38 (compaction) of the punch stress; a
    friction coefficient 10 % off moves the worst slab by 3.9 and 12.7 % (viscous), 3.1 and
    10.2 % (compaction), 3.8 to 13 times the tolerance.
    """
    m, ev, k = _solve(regime, mu)
    szz = _slab_means(m, ev, regime)
    load = P if regime == "viscous" else ev["load"]
    z = np.linspace(0.0, H, NZ + 1)
    d0, d1 = H - z[1:], H - z[:-1]  # depth below the punch of each slab's top and bottom
    a = 2.0 * mu * k / R
    janssen = -load * (np.exp(-a * d0) - np.exp(-a * d1)) / (a * (d1 - d0))
    dev = szz / janssen - 1.0
    assert np.abs(dev).max() < 0.3 * mu**2, (np.abs(dev).max() / mu**2, dev)
    # the forces: what the wall carries is what Janssen's column loses, p pi R^2 (1 - e^{-a H}),
    # to the same 0.3 mu^2 of the punch force (measured 0.10 and 0.03 mu^2); the recorded forces
    # of the compaction regime are the integrated ones (zero at the first step): viscous only
    if regime == "viscous":
        wall = m.record(ev, 0, 0.0)["wall_friction_force"]
        F = P * np.pi * R**2
        assert abs(wall - F * (1.0 - np.exp(-a * H))) < 0.3 * mu**2 * F, wall / F


@pytest.mark.parametrize("regime", ["viscous", "compaction"])
def test_sliding_wall_nodes_carry_mu_times_the_normal_force(regime):
    """Coulomb at the wall nodes, ``N`` the compressive normal reaction of the wall constraint:
    ``|f_t| <= mu N`` everywhere, ``|f_t| = mu N`` opposing the motion where the node slides.

    The law the solver states (``fem.solver``) is regularized: ``f_t = -mu N v / sqrt(v^2 +
    v_eps^2)``, ``v_eps = 1e-3`` max|v| of the frictionless solve (recomputed here): every wall
    node against it to 1e-7 of ``mu N`` (the friction iteration stops at a relative change of
    1e-10 of the velocity; measured: exact, the returned force is the law at the last iterate).
    Where the node slides at 30 ``v_eps`` or more (56 and 58 of the 64 wall nodes; the others
    lie next to the bottom corner, where ``v_z -> 0``) this is ``mu N`` within 1/(2 30^2) =
    5.6e-4 (measured at most 4.6e-4); tolerance 1e-3.
    """
    mu = 0.3
    m, ev, _ = _solve(regime, mu)
    sol, sl = ev["sol"], m.dofs.sliding
    assert [s.name for s in m.dofs.friction] == ["wall"]
    N = sl.normal_force(sol.reaction)
    ft, vt = sol.friction_force[sl.tangential], sol.u[sl.tangential]
    assert np.all(N > 0)  # the column presses on the wall everywhere
    assert np.all(np.abs(ft) <= mu * N * (1 + 1e-12))
    v_eps = 1e-3 * np.abs(_solve(regime, 0.0)[1]["sol"].u).max()
    law = -mu * N * vt / np.sqrt(vt**2 + v_eps**2)
    assert np.abs(ft - law).max() < 1e-7 * (mu * N).max(), np.abs(ft - law).max() / (mu * N).max()
    sliding = np.abs(vt) >= 30.0 * v_eps
    assert sliding.sum() >= 0.8 * vt.size, sliding.sum()
    ratio = np.abs(ft[sliding]) / (mu * N[sliding])
    assert np.abs(ratio - 1.0).max() < 1e-3, ratio
    assert np.all(ft[sliding] * vt[sliding] < 0)  # friction opposes the sliding
