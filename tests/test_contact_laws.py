"""Every law function of ``dem.contact_laws`` and ``dem.sintering`` against its closed form.

Tolerances:

- ``ALG = 1e-12`` (relative) where the test evaluates the same formula in another order or with
  numpy: a handful of roundings of ~1.1e-16 each, so anything above ~1e-14 would be a wrong
  formula, not rounding.
- ``FD = 1e-6`` (relative) for a stiffness against the central difference of its force,
  ``(f(x + h) - f(x - h)) / 2h`` with ``h = 1e-4 x``: truncation error ``h^2 f''' / 6`` relative
  to ``f'`` is ~``(h / x)^2 = 1e-8`` for the power laws here (``x^1``, ``x^1.5``), rounding
  ``eps |f| / (h f') ~ 2e-16 * 1e4 = 2e-12``; 1e-6 leaves two orders of margin on both.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from multisinter.dem import contact_laws as CL
from multisinter.dem import sintering as SN
from multisinter.dem.material import K_BOLTZMANN, R_GAS, T_SINTER, get_material

ALG = 1e-12
FD = 1e-6

M = get_material()
E, NU, BETA = M.youngs_modulus, M.poisson_ratio, M.stiffness_scaling
E_STAR = E / (2.0 * (1.0 - NU**2))  # Eq. 6, equal spheres of one material
G_STAR = E / (4.0 * (2.0 - NU) * (1.0 + NU))  # Mindlin, equal spheres
R = 50e-6
R_EFF = R / 2.0


def central_difference(f, x, rel=1e-4):
    h = rel * abs(x)
    return (f(x + h) - f(x - h)) / (2.0 * h)


# ---------------------------------------------------------------- Kelvin-Voigt (contact_laws)
def test_material_effective_moduli_are_the_closed_forms():
    assert M.E_star == pytest.approx(E_STAR, rel=ALG)
    assert M.G_star == pytest.approx(G_STAR, rel=ALG)


@pytest.mark.parametrize("delta", [1e-9, 1e-7, 1e-6])
def test_linear_law(delta):
    k = CL.linear_stiffness(R_EFF, E, BETA)
    assert k == pytest.approx(4.0 * BETA * E * R_EFF, rel=ALG)
    f, k2 = CL.linear_normal(delta, R_EFF, E, BETA)
    assert f == pytest.approx(k * delta, rel=ALG) and k2 == k
    assert central_difference(
        lambda d: CL.linear_normal(d, R_EFF, E, BETA)[0], delta
    ) == pytest.approx(k, rel=FD)


@pytest.mark.parametrize("delta", [1e-9, 1e-7, 1e-6])
def test_hertz_law(delta):
    f, k = CL.hertz_normal(delta, R_EFF, E_STAR)
    assert f == pytest.approx(4.0 / 3.0 * E_STAR * math.sqrt(R_EFF) * delta**1.5, rel=ALG)
    assert k == pytest.approx(2.0 * E_STAR * math.sqrt(R_EFF * delta), rel=ALG)
    assert CL.hertz_stiffness(delta, R_EFF, E_STAR) == k
    assert central_difference(
        lambda d: CL.hertz_normal(d, R_EFF, E_STAR)[0], delta
    ) == pytest.approx(k, rel=FD)
    # the energy is the integral of the force
    U = CL.hertz_energy(delta, R_EFF, E_STAR)
    assert U == pytest.approx(8.0 / 15.0 * E_STAR * math.sqrt(R_EFF) * delta**2.5, rel=ALG)
    assert central_difference(lambda d: CL.hertz_energy(d, R_EFF, E_STAR), delta) == pytest.approx(
        f, rel=FD
    )


@pytest.mark.parametrize("delta", [1e-8, 1e-6])
def test_normal_elastic_dispatch(delta):
    f, k, U = CL.normal_elastic(CL.HERTZ, delta, R_EFF, E_STAR, E, BETA)
    assert (f, k) == CL.hertz_normal(delta, R_EFF, E_STAR)
    assert U == pytest.approx(CL.hertz_energy(delta, R_EFF, E_STAR), rel=ALG)  # 2/5 N delta
    f, k, U = CL.normal_elastic(CL.LINEAR, delta, R_EFF, E_STAR, E, BETA)
    assert (f, k) == CL.linear_normal(delta, R_EFF, E, BETA)
    assert U == pytest.approx(0.5 * k * delta**2, rel=ALG)


@pytest.mark.parametrize("ratio", [1e-4, 1e-2, 0.05])
def test_normal_stiffness_bound(ratio):
    k = CL.normal_stiffness_bound(CL.HERTZ, ratio, R_EFF, E_STAR, E, BETA)
    assert k == pytest.approx(CL.hertz_stiffness(ratio * R_EFF, R_EFF, E_STAR), rel=ALG)
    assert k == pytest.approx(2.0 * E_STAR * R_EFF * math.sqrt(ratio), rel=ALG)
    k = CL.normal_stiffness_bound(CL.LINEAR, ratio, R_EFF, E_STAR, E, BETA)
    assert k == pytest.approx(CL.linear_stiffness(R_EFF, E, BETA), rel=ALG)
    # r_eff = 1: the stiffness per unit effective radius
    assert CL.normal_stiffness_bound(
        CL.HERTZ, ratio, 1.0, E_STAR, E, BETA
    ) * R_EFF == pytest.approx(
        CL.normal_stiffness_bound(CL.HERTZ, ratio, R_EFF, E_STAR, E, BETA), rel=ALG
    )


def test_damping_and_kelvin_voigt():
    k, m, xi = 3.7e5, 2.1e-9, 0.9
    c = CL.damping_coefficient(k, m, xi)
    assert c == pytest.approx(2.0 * xi * math.sqrt(m * k), rel=ALG)
    # critical damping at xi = 1: c^2 = 4 m k
    assert CL.damping_coefficient(k, m, 1.0) ** 2 == pytest.approx(4.0 * m * k, rel=ALG)
    assert CL.kelvin_voigt_normal(2.0, 0.5, 3.0) == pytest.approx(3.5, rel=ALG)
    assert CL.kelvin_voigt_normal(2.0, 0.5, -3.0) == pytest.approx(0.5, rel=ALG)
    assert CL.kelvin_voigt_normal(2.0, 0.5, -5.0) == 0.0  # no tension in a cohesionless contact


def test_mindlin_tangential():
    delta = 1e-7
    kt = CL.mindlin_tangential_stiffness(delta, R_EFF, G_STAR)
    assert kt == pytest.approx(8.0 * G_STAR * math.sqrt(R_EFF * delta), rel=ALG)
    n = np.array([0.0, 0.0, 1.0])
    dt, mu, N = 1e-8, 0.3, 1e-3
    # from zero: the elastic increment -k_t v_t dt, no slip
    v = np.array([1e-3, -2e-3, 0.0])
    f0, f1, f2, slid = CL.mindlin_tangential_update(0.0, 0.0, 0.0, *n, *v, kt, dt, mu, N)
    np.testing.assert_allclose([f0, f1, f2], -kt * v * dt, rtol=ALG, atol=0)
    assert not slid
    # the stored force is turned into the tangent plane at its magnitude
    f_old = np.array([3e-5, 0.0, 4e-5])
    f = np.array(CL.mindlin_tangential_update(*f_old, *n, 0.0, 0.0, 0.0, kt, dt, mu, N)[:3])
    np.testing.assert_allclose(f, [5e-5, 0.0, 0.0], rtol=ALG, atol=1e-20)
    # Coulomb cap |F_t| <= mu N
    f = CL.mindlin_tangential_update(0.0, 0.0, 0.0, *n, 1e3, 0.0, 0.0, kt, dt, mu, N)
    assert f[0] == pytest.approx(-mu * N, rel=ALG) and f[1] == 0.0 and f[3]


# ---------------------------------------------------------------- necks (sintering)
def test_neck_laws():
    r_min, r_eff, delta, d0 = 40e-6, 20e-6, 1e-7, 4e-8
    assert SN.neck_coble_min(0.0, r_min, delta) == pytest.approx(2.0 * r_min * delta, rel=ALG)
    assert SN.neck_coble_min(1.0, r_min, delta) == 1.0  # non-decreasing
    b = 2.0 * r_min - delta
    assert SN.neck_kratos(r_min, delta) == pytest.approx(
        1.43**2 * (r_min**2 - (b / 2.0) ** 2), rel=ALG
    )
    assert SN.neck_kratos(r_min, -1e-6) == 0.0  # a gap: no neck
    assert SN.neck_initial(SN.LAW_PAPER, r_eff, d0) == pytest.approx(2.0 * r_eff * d0, rel=ALG)
    assert SN.neck_initial(SN.LAW_PAPER_HALF, r_eff, d0) == pytest.approx(0.5 * r_eff * d0, rel=ALG)
    assert SN.neck_initial(SN.LAW_PAPER, r_eff, -d0) == 0.0
    for law in (SN.LAW_PAPER, SN.LAW_PAPER_HALF):
        a0 = SN.neck_initial(law, r_eff, d0)
        assert SN.neck_paper(0.0, law, r_eff, delta, d0) == pytest.approx(
            a0 + 2.0 * r_eff * (delta - d0), rel=ALG
        )
        assert SN.neck_paper(1.0, law, r_eff, delta, d0) == 1.0
        assert SN.neck_law(law, 0.0, delta, d0, r_min, r_eff) == SN.neck_paper(
            0.0, law, r_eff, delta, d0
        )
    assert SN.neck_law(SN.LAW_KRATOS, 0.0, delta, d0, r_min, r_eff) == SN.neck_kratos(r_min, delta)
    assert SN.neck_law(SN.LAW_COBLE_MIN, 0.0, delta, d0, r_min, r_eff) == SN.neck_coble_min(
        0.0, r_min, delta
    )
    assert SN.force_radius(SN.LAW_PAPER, r_min, r_eff) == r_eff
    assert SN.force_radius(SN.LAW_PAPER_HALF, r_min, r_eff) == r_eff
    assert SN.force_radius(SN.LAW_COBLE_MIN, r_min, r_eff) == r_min
    assert SN.force_radius(SN.LAW_KRATOS, r_min, r_eff) == r_min


def test_neck_cap_and_sintering_force():
    half = 0.5 * M.dihedral_angle
    s, c = math.sin(half), math.cos(half)
    assert SN.neck_cap_squared(R_EFF, s) == pytest.approx((R_EFF * math.sin(half)) ** 2, rel=ALG)
    a = 3e-6
    Fs = SN.sintering_force(a, R_EFF, M.surface_energy, s, c)
    assert Fs == pytest.approx(
        math.pi * M.surface_energy * (4.0 * R_EFF * (1.0 - c) + a * s), rel=ALG
    )
    assert Fs > 0.0


def test_effective_diffusivity_and_viscosity():
    T, s_t = T_SINTER, 7.0
    d0 = (
        M.D0_gb * M.gb_width * M.atomic_volume / K_BOLTZMANN
    )  # as Simulation.enable_sintering sets it
    D = SN.effective_diffusivity(T, d0, M.dH_gb / R_GAS, s_t)
    expected = s_t * float(M.D_gb(T)) * M.gb_width * M.atomic_volume / (K_BOLTZMANN * T)
    assert D == pytest.approx(expected, rel=ALG)
    a = 3e-6
    assert SN.gb_viscosity(a, D) == pytest.approx(math.pi * a**4 / (8.0 * D), rel=ALG)


# ---------------------------------------------------------------- Maxwell branch (sintering)
def test_maxwell_update_is_the_exact_solution():
    k, eta, rate, N0 = 2e5, 3e2, 1e-6, 1e-4
    tau = eta / k
    for dt in (1e-2 * tau, tau, 10.0 * tau):
        e = math.exp(-dt / tau)
        assert SN.maxwell_update(N0, rate, k, eta, dt) == pytest.approx(
            N0 * e + eta * rate * (1.0 - e), rel=ALG
        )
        # a step of dt is two steps of dt / 2 (constant rate: the exact flow)
        half = SN.maxwell_update(SN.maxwell_update(N0, rate, k, eta, dt / 2), rate, k, eta, dt / 2)
        assert SN.maxwell_update(N0, rate, k, eta, dt) == pytest.approx(half, rel=ALG)
    # short step: elastic, dN = k rate dt; long step: viscous, N = eta rate
    dt = 1e-8 * tau
    assert SN.maxwell_update(0.0, rate, k, eta, dt) == pytest.approx(
        k * rate * dt, rel=1e-7
    )  # O(dt / tau)
    assert SN.maxwell_update(N0, rate, k, eta, 1e3 * tau) == eta * rate
    assert SN.maxwell_update(N0, rate, k, 0.0, tau) == 0.0  # no neck: a free slider


@pytest.mark.parametrize("delta_e", [-1e-8, 1e-9, 1e-7, 1e-6])
def test_maxwell_stiffness_is_the_bond_tangent(delta_e):
    # delta_a = a^2 / r_eff = 3.6e-9: the smaller overlaps on the punch, the larger Hertzian
    a = 3e-7
    k = SN.maxwell_stiffness(CL.HERTZ, a, delta_e, 2e-6, R_EFF, E_STAR, E, BETA)
    assert k == pytest.approx(2.0 * E_STAR * max(a, math.sqrt(R_EFF * max(delta_e, 0.0))), rel=ALG)
    # the tangent of the bonded law on the same elastic overlap
    fd = central_difference(
        lambda d: SN.bonded_elastic(CL.HERTZ, d, R_EFF, a, E_STAR, E, BETA)[0], delta_e
    )
    assert k == pytest.approx(fd, rel=FD)
    assert SN.maxwell_stiffness(
        CL.LINEAR, a, delta_e, 2e-6, R_EFF, E_STAR, E, BETA
    ) == pytest.approx(4.0 * BETA * E * R_EFF, rel=ALG)


def test_maxwell_stiffness_without_neck_or_elastic_overlap():
    # no neck, no elastic overlap: the Hertz tangent on the total overlap keeps k_n > 0
    k = SN.maxwell_stiffness(CL.HERTZ, 0.0, -1e-9, 1e-7, R_EFF, E_STAR, E, BETA)
    assert k == pytest.approx(2.0 * E_STAR * math.sqrt(R_EFF * 1e-7), rel=ALG)
    k = SN.maxwell_stiffness(CL.HERTZ, 0.0, 0.0, -1e-7, R_EFF, E_STAR, E, BETA)
    assert k == pytest.approx(2.0 * E_STAR * math.sqrt(R_EFF * 1e-12 * R_EFF), rel=ALG)


def test_maxwell_step_balance():
    rate, dt, k, NM0, NM1, Fs, c = 2e-6, 1e-5, 4e5, 1e-4, 1.3e-4, 2e-5, 3.0
    ddv = SN.maxwell_viscous_increment(rate, dt, NM1, NM0, k)
    assert ddv == pytest.approx(rate * dt - (NM1 - NM0) / k, rel=ALG)
    # the approach splits into the spring's and the dashpot's part
    assert (NM1 - NM0) / k + ddv == pytest.approx(rate * dt, rel=ALG)
    N = SN.maxwell_normal_force(NM1, NM0, Fs, c, k, dt)
    assert N == pytest.approx(NM1 - Fs + c * (NM1 - NM0) / (k * dt), rel=ALG)


# ---------------------------------------------------------------- bonded contacts (sintering)
@pytest.mark.parametrize("delta_e", [-1e-8, 1e-9, 1e-7, 1e-6])
def test_bonded_elastic(delta_e):
    a = 3e-7
    d_a = a * a / R_EFF
    f, k = SN.bonded_elastic(CL.HERTZ, delta_e, R_EFF, a, E_STAR, E, BETA)
    if delta_e <= d_a:
        assert f == pytest.approx(2.0 * E_STAR * a * delta_e, rel=ALG)
        assert k == pytest.approx(2.0 * E_STAR * a, rel=ALG)
    else:
        ref = 2.0 * E_STAR * a * d_a + 4.0 / 3.0 * E_STAR * math.sqrt(R_EFF) * (
            delta_e**1.5 - d_a**1.5
        )
        assert f == pytest.approx(ref, rel=ALG)
        assert k == pytest.approx(2.0 * E_STAR * math.sqrt(R_EFF * delta_e), rel=ALG)
    fd = central_difference(
        lambda d: SN.bonded_elastic(CL.HERTZ, d, R_EFF, a, E_STAR, E, BETA)[0], delta_e
    )
    assert k == pytest.approx(fd, rel=FD)
    f, k = SN.bonded_elastic(CL.LINEAR, delta_e, R_EFF, a, E_STAR, E, BETA)
    assert k == pytest.approx(4.0 * BETA * E * R_EFF, rel=ALG) and f == pytest.approx(
        k * delta_e, rel=ALG
    )


def test_bonded_elastic_continuous_at_the_punch_edge():
    a = 3e-7
    d_a = a * a / R_EFF
    below = SN.bonded_elastic(CL.HERTZ, d_a * (1 - 1e-12), R_EFF, a, E_STAR, E, BETA)
    above = SN.bonded_elastic(CL.HERTZ, d_a * (1 + 1e-12), R_EFF, a, E_STAR, E, BETA)
    np.testing.assert_allclose(
        below, above, rtol=1e-10
    )  # the jump of x by 2e-12 d_a, plus rounding


@pytest.mark.parametrize("model", [CL.HERTZ, CL.LINEAR])
@pytest.mark.parametrize("N", [-1e-4, 1e-6, 1e-3, 1e-1])
def test_bonded_offset_inverts_bonded_elastic(model, N):
    a = 3e-7
    de = SN.bonded_offset(model, N, R_EFF, a, E_STAR, E, BETA)
    assert SN.bonded_elastic(model, de, R_EFF, a, E_STAR, E, BETA)[0] == pytest.approx(N, rel=ALG)


def test_bonded_normal_force_and_breaking():
    assert SN.bonded_normal_force(1e-3, 2.0, -1e-3) == pytest.approx(
        -1e-3, rel=ALG
    )  # tension allowed
    a, sigma = 1e-6, 1e8
    limit = sigma * math.pi * a * a
    assert SN.bond_broken(-1.01 * limit, a, sigma)
    assert not SN.bond_broken(-0.99 * limit, a, sigma)
    assert not SN.bond_broken(-1e9, a, 0.0)  # sigma_t = 0: unbreakable
