"""Contact laws against closed forms and independently integrated ODEs (SPEC 3.1, paper Eqs. 2-12,
21-22)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import beta as beta_fn

from multisinter.dem.material import get_material
from multisinter.dem.scenes import two_particle
from multisinter.dem.simulation import ContactModel, Simulation, Walls

R = 10e-6


@pytest.mark.parametrize("elastic", ["hertz", "linear"])
def test_force_penetration_equals_eqs_3_to_5(elastic):
    m = get_material()
    ds = two_particle(
        m, ContactModel(elastic), radius=R, mode="displacement", max_strain=3e-3, n_samples=31
    )
    u = ds.penetration.values
    F = ds.normal_force.values
    # closed forms written out here, independent of the code: Eq. 3-4 (LM), Eq. 5-6 (HM)
    Estar = 1.0 / (2 * (1 - 0.318**2) / 183e9)
    r_eff = R / 2
    expected = (
        4 * 0.5 * 183e9 * r_eff * u
        if elastic == "linear"
        else 4 / 3 * Estar * math.sqrt(r_eff) * u**1.5
    )
    sel = u > 0
    assert np.max(np.abs(F[sel] / expected[sel] - 1)) < 1e-6
    assert F[0] < 1e-12 * F[-1]  # touching spheres: zero up to round-off of the positions
    # normalised curves of Fig. 4: Eq. 22 equals Eq. 5; Eq. 21 is a factor 2 above Eqs. 3-4
    e = ds.normalized_penetration.values
    if elastic == "hertz":
        np.testing.assert_allclose(
            ds.normalized_force.values[sel], (183e9 / (3 * (1 - 0.318**2)) * e**1.5)[sel], rtol=1e-6
        )
    else:
        np.testing.assert_allclose(
            ds.normalized_force.values[sel], (0.5 * 183e9 * e)[sel], rtol=1e-6
        )
        np.testing.assert_allclose(
            ds.reference_LM_eq21.values[sel] / ds.normalized_force.values[sel], 2.0, rtol=1e-6
        )


def test_fig4_hm_softer_than_lm_below_50MPa():
    """Fig. 4 from the two-sphere scene itself: both laws pressed by displacement control up to
    u/2R = 0.01, past F/4R^2 = 50 MPa of HM (reached at u/2R = 8.2e-3), with the moduli computed
    here from Table 1 (E = 183 GPa, nu = 0.318, beta = 0.5). Each normalised curve follows its
    closed form, Eqs. 3-4 as Eq. 21 halved (LM: beta E u/2R) and Eq. 22 = Eq. 5 (HM:
    E / (3 (1 - nu^2)) (u/2R)^1.5), to 1e-6 (measured 6e-13: round-off of the positions); and the
    paper's statement on Eqs. 21-22 holds on the code's forces: "the HM predicts a softer
    behavior in the standard range of hot pressing pressure up to 50 MPa", against Eqs. 3-4 and
    against Eq. 21, with the ratio HM/LM at every sample equal to its closed form
    sqrt(u/2R) / (3 beta (1 - nu^2)) (0.067 at 50 MPa)."""
    E, nu, beta = 183e9, 0.318, 0.5  # Table 1
    E_star = 1.0 / (2 * (1 - nu**2) / E)  # Eq. 6, two equal spheres
    runs = {
        el: two_particle(
            get_material(),
            ContactModel(el),
            radius=R,
            mode="displacement",
            max_strain=1e-2,
            n_samples=41,
        )
        for el in ("hertz", "linear")
    }
    hm, lm = runs["hertz"], runs["linear"]
    u = hm.penetration.values
    np.testing.assert_array_equal(u, lm.penetration.values)  # the same imposed approach
    e, sel = u / (2 * R), u > 0
    s_hm = hm.normal_force.values / (4 * R**2)
    s_lm = lm.normal_force.values / (4 * R**2)
    # the forces against Eqs. 3-5 with r_eff = R/2 (Eq. 4), then normalised as the paper does
    np.testing.assert_allclose(
        hm.normal_force.values[sel], (4 / 3 * E_star * math.sqrt(R / 2) * u**1.5)[sel], rtol=1e-6
    )
    np.testing.assert_allclose(
        lm.normal_force.values[sel], (4 * beta * E * R / 2 * u)[sel], rtol=1e-6
    )
    np.testing.assert_allclose(s_hm[sel], (E / (3 * (1 - nu**2)) * e**1.5)[sel], rtol=1e-6)
    np.testing.assert_allclose(s_lm[sel], (beta * E * e)[sel], rtol=1e-6)
    np.testing.assert_allclose(hm.normalized_force.values, s_hm, rtol=1e-12)
    np.testing.assert_allclose(lm.reference_LM_eq21.values, 2 * beta * E * e, rtol=1e-12)
    range_ = sel & (s_hm <= 50e6)
    assert s_hm.max() > 50e6 and range_.sum() >= 30  # the whole range to 50 MPa is sampled
    assert np.all(s_hm[range_] < s_lm[range_]) and np.all(s_hm[range_] < 2 * beta * E * e[range_])
    np.testing.assert_allclose(
        (s_hm / s_lm)[sel], (np.sqrt(e) / (3 * beta * (1 - nu**2)))[sel], rtol=1e-6
    )


@pytest.mark.parametrize("elastic", ["hertz", "linear"])
def test_force_control_equilibrium(elastic):
    """A prescribed force relaxes (damped dynamics) to the penetration of the static law."""
    m = get_material()
    ds = two_particle(
        m,
        ContactModel(elastic, friction=0.0),
        radius=R,
        mode="force",
        max_strain=2e-3,
        n_samples=5,
        settle_steps=6000,
    )
    F = ds.normal_force.values[1:]
    u = ds.penetration.values[1:]
    Estar = m.E_star
    if elastic == "hertz":
        u_exact = (F / (4 / 3 * Estar * math.sqrt(R / 2))) ** (2 / 3)
    else:
        u_exact = F / (4 * 0.5 * 183e9 * R / 2)
    np.testing.assert_allclose(u, u_exact, rtol=1e-6)


@pytest.mark.parametrize("elastic", ["hertz", "linear"])
def test_undamped_frictionless_collision_conserves_energy_and_duration(elastic):
    m = get_material(damping_ratio=0.0, friction=0.0)
    v0 = 0.1
    ds = two_particle(
        m, ContactModel(elastic), radius=R, mode="collision", impact_velocity=v0, safety=0.005
    )
    ke0 = float(ds.kinetic_energy_before)
    ke1 = float(ds.kinetic_energy_after)
    # leap-frog is symplectic: the energy error after the collision is O(dt^2), here below 1e-4
    assert abs(ke1 / ke0 - 1) < 1e-4
    mass = 5910 * 4 / 3 * math.pi * R**3
    m_eff = mass / 2
    vrel = 2 * v0
    if elastic == "hertz":
        k = 4 / 3 * m.E_star * math.sqrt(R / 2)
        x_max = (5 * m_eff * vrel**2 / (4 * k)) ** 0.4
        # t_c = 2 x_max / v * int_0^1 du / sqrt(1 - u^(5/2)) = 2 x_max / v * (2/5) B(2/5, 1/2)
        t_c = 2 * x_max / vrel * 0.4 * beta_fn(0.4, 0.5)
        assert float(ds.max_penetration) == pytest.approx(x_max, rel=2e-3)
    else:
        k = 4 * 0.5 * 183e9 * R / 2
        t_c = math.pi * math.sqrt(m_eff / k)
    # contact detected at step resolution: relative error ~ dt / t_c < 1 %
    assert float(ds.contact_time) == pytest.approx(t_c, rel=1e-2)


def test_damped_hertz_rebound_matches_ode():
    """Normal damping c_n = 2 xi sqrt(m_eff k_n) with the no-tension cut, against scipy on the same
    ODE."""
    m = get_material(friction=0.0)  # xi = 0.9
    v0 = 0.05
    mass = 5910 * 4 / 3 * math.pi * R**3
    m_eff = mass / 2
    Es = m.E_star
    r_eff = R / 2

    def rhs(t, y):
        d, dd = y
        if d <= 0:
            return [dd, 0.0]
        kn = 2 * Es * math.sqrt(r_eff * d)
        N = 4 / 3 * Es * math.sqrt(r_eff) * d**1.5 + 2 * 0.9 * math.sqrt(m_eff * kn) * dd
        return [dd, -max(N, 0.0) / m_eff]

    ev = lambda t, y: y[0] + 1e-15  # noqa: E731
    ev.terminal, ev.direction = True, -1
    sol = solve_ivp(
        rhs, [0, 1e-5], [1e-16, 2 * v0], events=ev, rtol=1e-10, atol=1e-20, max_step=1e-10
    )
    e_ode = -sol.y_events[0][0][1] / (2 * v0)
    pos = np.array([[40e-6, 40e-6, 40e-6 - R - 0.05e-6], [40e-6, 40e-6, 40e-6 + R + 0.05e-6]])
    sim = Simulation(
        pos,
        [R, R],
        m,
        ContactModel("hertz"),
        H=np.eye(3) * 80e-6,
        periodic=[False] * 3,
        velocities=[[0, 0, v0], [0, 0, -v0]],
        safety=0.005,
    )
    touched = False
    for _ in range(200000):
        sim.run(10)
        touched = touched or sim.n_contacts > 0
        if touched and sim.pos[1, 2] - sim.pos[0, 2] > 2 * R + 1e-8:
            break
    e_dem = (sim.vel[1, 2] - sim.vel[0, 2]) / (2 * v0)
    assert 0.05 < e_ode < 0.5
    assert e_dem == pytest.approx(e_ode, rel=5e-3)


def _sphere_on_floor(material, contact, Fn, omega0=None):
    walls = Walls.build(
        [{"name": "floor", "kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]}]
    )
    E = material.E_star_wall
    delta = (Fn / (4 / 3 * E * math.sqrt(R))) ** (2 / 3)
    pos = np.array([[50e-6, 50e-6, R - delta]])
    sim = Simulation(
        pos,
        [R],
        material,
        contact,
        H=np.eye(3) * 100e-6,
        periodic=[False] * 3,
        walls=walls,
        safety=0.05,
    )
    sim.ext_force[0] = [0, 0, -Fn]
    if omega0 is not None:
        sim.omega[0] = omega0
    return sim


def test_mindlin_stick_stiffness_and_coulomb_slip():
    """Rotation off: a tangential load below mu N is carried by k_t = 8 G* sqrt(r delta) (Eq. 11)
    with the
    tangential displacement F_t/k_t; above mu N the sphere slides with acceleration (F_t - mu
    N)/m."""
    m = get_material(friction=0.3, damping_ratio=0.9)
    c = ContactModel("hertz", rotation=False)
    Fn = 1e-3
    sim = _sphere_on_floor(m, c, Fn)
    sim.run(3000)
    delta = R - sim.pos[0, 2]
    kt = 8 * m.G_star_wall * math.sqrt(R * delta)
    x0 = sim.pos[0, 0]
    Ft = 0.5 * 0.3 * Fn
    sim.ext_force[0, 0] = Ft
    # tangential contact is undamped: let the oscillation about the stick point be averaged out
    xs = []
    for _ in range(400):
        sim.run(10)
        xs.append(sim.pos[0, 0] - x0)
    assert np.mean(xs[100:]) == pytest.approx(Ft / kt, rel=0.03)
    # slip: F_t = 2 mu N -> acceleration mu N / m after the cap is reached
    sim.ext_force[0, 0] = 2 * 0.3 * Fn
    sim.run(2000)
    v1, t1 = sim.vel[0, 0], sim.t
    sim.run(2000)
    acc = (sim.vel[0, 0] - v1) / (sim.t - t1)
    mass = sim.mass[0]
    assert acc == pytest.approx(0.3 * Fn / mass, rel=1e-3)


def test_spinning_sphere_rolls_at_two_sevenths():
    """A sphere spinning at omega0 on a floor slides, friction converts spin into rolling;
    rigid-body
    mechanics give v = (2/7) omega0 r once rolling (I = 2/5 m r^2)."""
    m = get_material(friction=0.3)
    omega0 = 1e5  # rad/s about y: contact point moves in -x, friction pushes +x
    Fn = 1e-6
    sim = _sphere_on_floor(m, ContactModel("hertz"), Fn, omega0=[0.0, omega0, 0.0])
    r_c = R
    # sliding time: v = mu g' t with g' = mu N / m; t_roll = (2/7) omega0 r m / (mu N)
    t_roll = 2 / 7 * omega0 * r_c * sim.mass[0] / (0.3 * Fn)
    assert t_roll > 200 * sim.dt
    n = int(2.0 * t_roll / sim.dt) + 2000
    sim.run(n)
    assert sim.vel[0, 0] == pytest.approx(2 / 7 * omega0 * r_c, rel=1e-2)
    assert sim.omega[0, 1] * r_c == pytest.approx(sim.vel[0, 0], rel=1e-2)


def test_overlap_lens_volume_equals_two_caps():
    """Equal spheres: the lens is two spherical caps of height delta/2, pi h^2 (3R - h)/3 each."""
    delta = 0.05 * R
    c = 40e-6
    pos = np.array([[c, c, c - R + delta / 2], [c, c, c + R - delta / 2]])
    sim = Simulation(
        pos,
        [R, R],
        get_material(),
        ContactModel(),
        H=np.eye(3) * 80e-6,
        periodic=[False] * 3,
        overlap_limit=None,
    )
    h = delta / 2
    assert sim.overlap_volume() == pytest.approx(2 * math.pi * h**2 * (3 * R - h) / 3, rel=1e-12)
