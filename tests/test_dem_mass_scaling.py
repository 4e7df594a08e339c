"""Per-particle mass scaling (SPEC 4, issue 3): m_i' = s_m m_i max(1, (r_ref / r_i)^2).

The critical step of the scaled masses, its bound over every possible pair, a stable undamped
collision at that step, the scene-file key and the hot-pressing attributes. Whether it pays on the
die protocol is measured in benchmarks/sintering_speed_error.py (results file)."""

import numpy as np
import pytest

from multisinter.dem.material import get_material
from multisinter.dem.simulation import ContactModel, Simulation, Walls, per_particle_mass_factors


def _pair(r1, r2, gap, v, model, **kw):
    """Two spheres on the x axis, ``gap`` apart, approaching each other at ``v`` each."""
    m = get_material()
    L = 10 * (r1 + r2)
    pos = np.array(
        [[0.5 * L - r1 - 0.5 * gap, 0.5 * L, 0.5 * L], [0.5 * L + r2 + 0.5 * gap, 0.5 * L, 0.5 * L]]
    )
    vel = np.array([[v, 0.0, 0.0], [-v, 0.0, 0.0]])
    return Simulation(
        pos,
        np.array([r1, r2]),
        m,
        ContactModel(model, friction=0.0, damping_ratio=0.0),
        H=np.eye(3) * L,
        periodic=[False] * 3,
        velocities=vel,
        **kw,
    )


def test_factors_and_the_critical_step_gain_is_r_ref_over_r_min():
    r = np.array([2e-6, 4e-6, 7.5e-6, 10e-6])
    np.testing.assert_allclose(
        per_particle_mass_factors(r, 7.5e-6), [(7.5 / 2) ** 2, (7.5 / 4) ** 2, 1.0, 1.0], rtol=1e-15
    )
    # LM: k_n / m_eff of the self pair is 4 beta E r / m, so the bound is exact and the step grows
    # by
    # exactly r_ref / r_min; the mass of the particles above r_ref is unchanged
    a = _pair(2e-6, 10e-6, 1e-6, 0.0, "linear")
    b = _pair(
        2e-6,
        10e-6,
        1e-6,
        0.0,
        "linear",
        mass_scaling_mode="per_particle",
        mass_scaling_radius=7.5e-6,
    )
    assert b.dt_critical / a.dt_critical == pytest.approx(7.5 / 2, rel=1e-12)
    assert b.mass[1] == a.mass[1] and b.mass[0] == pytest.approx(
        a.mass[0] * (7.5 / 2) ** 2, rel=1e-14
    )
    assert b.mass_density_factor == pytest.approx(b.mass.sum() / a.mass.sum(), rel=1e-14)
    # default r_ref: the mean radius; uniform mode keeps the factor s_m exactly
    c = _pair(2e-6, 10e-6, 1e-6, 0.0, "hertz", mass_scaling_mode="per_particle", mass_scaling=2.0)
    assert c.mass_scaling_radius == pytest.approx(6e-6, rel=1e-15)
    assert c.mass[1] == pytest.approx(2.0 * a.mass[1], rel=1e-15)
    assert _pair(2e-6, 10e-6, 1e-6, 0.0, "hertz", mass_scaling=2.0).mass_density_factor == 2.0


def test_per_particle_bound_covers_every_pair():
    """The bound of Simulation._critical_step_per_particle: no pair (nor wall contact) of any two
    particles of a polydisperse set has a larger k_n / m_eff (HM at the reference overlap)."""
    m = get_material()
    rng = np.random.default_rng(3)
    r = rng.uniform(2.5e-6, 15e-6, 40)
    pos = np.column_stack([np.arange(40) * 40e-6 + 20e-6, np.full(40, 20e-6), np.full(40, 20e-6)])
    sim = Simulation(
        pos,
        r,
        m,
        ContactModel("hertz"),
        H=np.diag([1700e-6, 40e-6, 40e-6]),
        periodic=[False] * 3,
        walls=Walls.build(
            [{"name": "w", "kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]}]
        ),
        mass_scaling_mode="per_particle",
    )
    dref = sim.hertz_reference_overlap
    mass = sim.mass
    i, j = np.triu_indices(40, 0)
    reff = r[i] * r[j] / (r[i] + r[j])
    meff = mass[i] * mass[j] / (mass[i] + mass[j])
    km_pairs = 2 * m.E_star * np.sqrt(reff * dref * reff) / meff
    km_walls = 2 * m.E_star_wall * np.sqrt(r * dref * r) / mass
    km_bound = (2.0 / sim.dt_critical) ** 2
    assert max(km_pairs.max(), km_walls.max()) <= km_bound * (1 + 1e-12)
    # and it is attained (the wall contact of the particle with the largest r / m)
    assert max(km_pairs.max(), km_walls.max()) == pytest.approx(km_bound, rel=1e-12)


def _collide(r1, r2, model, **kw):
    """KE after / before - 1 of an undamped head-on collision at 0.05 m/s (each sphere), and the
    step."""
    s = _pair(r1, r2, 0.05e-6, 0.05, model, **kw)
    ke0 = 0.5 * float(np.sum(s.mass[:, None] * s.vel**2))
    p0 = (s.mass[:, None] * s.vel).sum(axis=0)
    for _ in range(400):
        s.run(50)
        if s.n_contacts == 0 and s.step > 200 and s.vel[0, 0] < s.vel[1, 0]:
            break
    assert s.n_contacts == 0 and s.vel[0, 0] < s.vel[1, 0]  # separated
    np.testing.assert_allclose((s.mass[:, None] * s.vel).sum(axis=0), p0, atol=1e-12 * abs(p0[0]))
    return 0.5 * float(np.sum(s.mass[:, None] * s.vel**2)) / ke0 - 1, s.dt


PP = dict(mass_scaling_mode="per_particle", mass_scaling_radius=7.5e-6)


@pytest.mark.parametrize("model", ["linear", "hertz"])
def test_collisions_at_the_scaled_step_are_resolved_as_well_as_the_uniform_stiffest_one(model):
    """With per-particle masses the step is 3.75x larger (2 um smallest, r_ref 7.5 um), and a 2 um
    sphere hitting a 10 um one is resolved no worse than the stiffest contact of the uniform scheme
    at the same safety (two 2 um spheres): leap-frog's energy error after an undamped collision
    grows with (omega dt)^2, and the per-particle bound keeps omega dt of every pair at or below
    that of the uniform stiffest pair. Measured (safety 0.2): LM 4.6e-3 vs 1.5e-2, HM 7.2e-5 vs
    2.3e-4."""
    err_pp, dt_pp = _collide(2e-6, 10e-6, model, **PP)
    err_u, dt_u = _collide(2e-6, 2e-6, model)
    assert dt_pp / dt_u == pytest.approx(3.75, rel=0.02)
    assert abs(err_pp) <= abs(err_u)


def test_small_scaled_spheres_collide_exactly_like_unscaled_reference_spheres():
    """LM is scale-free in the radius at a given m / k_n: two 2 um spheres with the per-particle
    masses (m' = m (7.5/2)^2) collide with the same step and the same energy error as two unscaled
    7.5 um spheres. Measured: relative difference 5e-7 (the 0.05 um starting gap is a different
    fraction of the radius, so the phase of the first contact step differs slightly); tolerance
    1e-4."""
    err_pp, dt_pp = _collide(2e-6, 2e-6, "linear", **PP)
    err_ref, dt_ref = _collide(7.5e-6, 7.5e-6, "linear")
    assert dt_pp == pytest.approx(dt_ref, rel=1e-12)
    assert err_pp == pytest.approx(err_ref, rel=1e-4)


def test_option_errors():
    with pytest.raises(ValueError, match="mass_scaling_mode"):
        _pair(2e-6, 10e-6, 1e-6, 0.0, "hertz", mass_scaling_mode="per-particle")
    with pytest.raises(ValueError, match="mass_scaling_radius"):
        _pair(2e-6, 10e-6, 1e-6, 0.0, "hertz", mass_scaling_radius=5e-6)
    with pytest.raises(ValueError, match="mass_scaling_radius must be > 0"):
        _pair(
            2e-6,
            10e-6,
            1e-6,
            0.0,
            "hertz",
            mass_scaling_mode="per_particle",
            mass_scaling_radius=0.0,
        )


def test_scene_file_key():
    from multisinter.workflows.errors import SceneError
    from multisinter.workflows.scenefile import load_scene

    base = {"scene": {"kind": "hot_pressing", "n_particles": 200, "die_diameter": 110e-6}}
    s = load_scene({**base, "numerics": {"mass_scaling_mode": "per_particle"}})
    assert s.kwargs["mass_scaling_mode"] == "per_particle"
    with pytest.raises(SceneError, match="numerics.mass_scaling_mode"):
        load_scene({**base, "numerics": {"mass_scaling_mode": "perparticle"}})
    with pytest.raises(SceneError, match="numerics.mass_scaling_mode"):
        load_scene({"scene": {"kind": "die"}, "numerics": {"mass_scaling_mode": "per_particle"}})
