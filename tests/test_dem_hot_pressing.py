"""The full hot-pressing protocol in a small die (SPEC 6): stages, flat density where nothing
sinters, densification in the hold, bonds after cooling. The 1751-particle validation against
the measured densities is `benchmarks/paper_fig9.py` (slow)."""

import numpy as np
import pytest

from multisinter.dem.material import get_material
from multisinter.dem.scenes import generate_die_packing, hot_pressing
from multisinter.dem.schedule import ProcessSchedule
from multisinter.dem.simulation import ContactModel


@pytest.fixture(scope="module")
def run():
    m = get_material()
    pk = generate_die_packing(300, 120e-6, material=m, seed=1)
    sched = ProcessSchedule.hot_pressing(pressure=30e6, hold=900.0)
    return hot_pressing(pk, m, ContactModel("hertz"), schedule=sched, n_output=8), sched, m


def test_stages_in_order_and_prescribed_path(run):
    ds, sched, m = run
    st = list(dict.fromkeys(ds.stage.values.tolist()))
    assert st == ["loading", "heating", "sintering", "cooling", "unloading"]
    np.testing.assert_allclose(ds.temperature.values, sched.temperature(ds.time.values), rtol=1e-6)
    assert ds.time.values[-1] == pytest.approx(sched.duration, rel=1e-9)
    assert float(ds.temperature.max()) == pytest.approx(1673.15, rel=1e-6)
    # the punch follows the schedule's pressure (except at the end of unloading, where it lifts off)
    hold = ds.stage.values == "sintering"
    np.testing.assert_allclose(ds.punch_stress_top.values[hold], 30e6, rtol=0.02)
    assert np.all(np.isfinite(ds.relative_density.values))


def test_density_flat_without_sintering_and_rising_in_the_hold(run):
    ds, sched, m = run
    T = ds.temperature.values
    rho = ds.relative_density.values
    stage = ds.stage.values
    below = T < 0.95 * m.T_switch
    heat = (stage == "heating") & below
    cool = (stage == "cooling") & below
    # thermal expansion alone does not change the relative density (thermally matched die)
    assert np.ptp(rho[heat]) < 2e-3
    assert np.ptp(rho[cool]) < 3e-3
    hold = stage == "sintering"
    assert np.all(np.diff(rho[hold]) > 0)
    assert rho[hold][-1] > rho[stage == "loading"][-1] + 0.05
    # necks grew and the bonds survive cooling and unloading
    assert float(ds.mean_neck_radius[-1]) > 1e-6
    assert int(ds.bonded_contacts[-1]) > 300
    assert ds.attrs["steps"] > 0 and float(ds.time_scaling.max()) > 1e6
    # overlap lenses are counted twice by sum(m) / (rho V): the solid fraction lies below it; after
    # elastic loading by < 0.1 % (overlaps ~1e-2 r), after sintering by more than 0.5 % (viscous
    # overlaps)
    sf, rd, un = (
        ds.solid_fraction.values,
        ds.relative_density.values,
        ds.union_solid_fraction.values,
    )
    lens = 1 - sf / rd
    assert np.all(lens > 0)
    assert lens[stage == "loading"][-1] < 1e-3
    assert lens[-1] > 5e-3
    # the exact union of the spheres lies between the pairwise-corrected bound (Bonferroni) and the
    # sum
    # of the volumes, within the grid's error (dem.measures); the pairwise bound misses only the
    # triple
    # overlaps, under 1 % of the volume at these densities (0.3-0.4 % measured at 0.97). The grid's
    # error is of either sign from record to record: while the bound is tight (loading, heating) the
    # sampled union of this die's 40 records lay within -1.1e-4 .. +1.1e-4 of it (measured on the
    # trajectory that a last-bit change of the friction law gave; the former margin of 1e-4 had
    # passed on the one before), so the margin is 3e-4, three times the largest seen
    grid = 3e-4
    assert np.all(sf <= un + grid) and np.all(un <= rd + grid) and np.all(un <= 1.0)
    assert np.all(un - sf < 0.01)
    # the wall layer (within a diameter of the die wall and the punches) is looser than the core
    core = ds.core_union_solid_fraction.values
    assert np.all(core <= 1.0) and core[hold][-1] > un[hold][-1]


def test_the_punch_carries_the_load_after_the_switch():
    """At the switch temperature the contacts turn viscous and the packing can densify faster than
    the punch may move at a time scaling chosen while nothing moved; the controller cuts the factor
    while the servo is saturated (dem.time_scaling), so the load is back within the heating ramp:
    from 300 K above the switch on (about 15 min at 20 K/min) the punch carries the target within
    the 2 % of the hold (the servo's band is 2 %). Without the cut it carried 8-10 MPa of 30
    there."""
    m = get_material()
    pk = generate_die_packing(150, 100e-6, material=m, seed=2)
    sched = ProcessSchedule.hot_pressing(pressure=30e6, hold=120.0)
    ds = hot_pressing(
        pk, m, ContactModel("hertz"), schedule=sched, n_output=20, inertia_target=3e-3
    )
    T, st = ds.temperature.values, ds.stage.values
    sel = (st == "heating") & (T >= m.T_switch + 300.0)
    assert sel.sum() >= 4
    np.testing.assert_allclose(ds.punch_stress_top.values[sel], 30e6, rtol=0.02)


def test_restart_from_checkpoint_is_bit_for_bit(tmp_path):
    m = get_material()
    pk = generate_die_packing(150, 100e-6, material=m, seed=2)
    sched = ProcessSchedule.hot_pressing(pressure=30e6, hold=120.0)
    kw = dict(schedule=sched, n_output=3, inertia_target=3e-3)
    full = hot_pressing(pk, m, ContactModel("hertz"), **kw)
    ck = tmp_path / "ck.nc"
    part = hot_pressing(
        pk,
        m,
        ContactModel("hertz"),
        checkpoint=str(ck),
        checkpoint_every=2,
        stop_after_records=7,
        **kw,
    )
    assert part.sizes["time"] == 7 and ck.exists()
    resumed = hot_pressing(pk, m, ContactModel("hertz"), checkpoint=str(ck), **kw)
    assert resumed.sizes["time"] == full.sizes["time"] == 15
    for name in (
        "relative_density",
        "temperature",
        "punch_stress_top",
        "mean_neck_radius",
        "time_scaling",
        "height",
    ):
        np.testing.assert_array_equal(resumed[name].values, full[name].values)
    np.testing.assert_array_equal(resumed.time.values, full.time.values)
    assert resumed.attrs["steps"] == full.attrs["steps"]


def test_time_scaling_controller_ignores_punch_noise():
    """Hard case for the adaptive time scaling: updates every 50 steps (a quarter of the default).
    The controller fits the physical strain rate over the last ``rate_window`` steps and changes
    the factor by at most 2x per 200 steps, so it must hold the target inertia number through the
    hold and leave the punch servo at its steady state: a proportional servo with band b that
    needs a third of its speed limit (the limit is 3x the target rate) sits b/3 = 0.67 % below the
    target pressure. The one-chunk controller this replaced fell into a cycle with the servo here:
    pressure 5.2 % low on average (8.8 % at worst), inertia number 1.35x the target."""
    m = get_material()
    pk = generate_die_packing(150, 100e-6, material=m, seed=2)
    sched = ProcessSchedule.hot_pressing(pressure=30e6, hold=120.0)
    ds = hot_pressing(
        pk,
        m,
        ContactModel("hertz"),
        schedule=sched,
        n_output=6,
        inertia_target=1e-3,
        chunk_steps=50,
    )
    hold = ds.stage.values == "sintering"
    ratio = ds.punch_stress_top.values[hold] / ds.pressure.values[hold]
    steady = 1.0 - 0.02 / 3.0  # servo_band 0.02
    assert np.all(np.abs(ratio - steady) < 2e-3)
    assert np.mean(ds.inertia_number.values[hold]) == pytest.approx(1e-3, rel=0.05)
    assert ds.attrs["chunk_steps"] == 50 and ds.attrs["rate_window"] == 1000


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["uniform", "per_particle"])
def test_halving_the_inertia_target_changes_the_final_density_little(mode):
    """Issue 3's honesty check on the paper's specimen (1751 particles, 30 MPa, HM; uniform about
    5 minutes, per-particle about 2 minutes of CPU): halving the target inertia number from 1e-3
    changes the final density by less than 0.002. The configuration is that of
    benchmarks/sintering_speed_error.py (n_output = 10, chunk_steps = 200): its runs gave final
    densities uniform 0.78164 -> 0.78258 (+0.0009), per-particle 0.78254 -> 0.78335 (+0.0008);
    across replicas (chunk_steps 190/200/210) the final density scatters by up to 0.0012 (sd) at
    I = 2.5e-4 (stick-slip at lift-off), so 0.002 is about two standard deviations of a difference
    of two runs. The ensemble means converge (sintering_speed_error_N1751.md: end-of-hold halvings
    +0.0030, +0.0008, -0.0001 per-particle, with the damped-assembly step limit)."""
    m = get_material()
    pk = generate_die_packing(1751, 200e-6, material=m, seed=0)
    sched = ProcessSchedule.hot_pressing(pressure=30e6)
    rho = [
        float(
            hot_pressing(
                pk,
                m,
                ContactModel("hertz"),
                schedule=sched,
                inertia_target=I,
                n_output=10,
                mass_scaling_mode=mode,
            ).relative_density[-1]
        )
        for I in (1e-3, 5e-4)
    ]
    assert abs(rho[0] - rho[1]) < 2e-3


def test_per_particle_mass_scaling_same_answer_in_fewer_steps(run):
    """Per-particle mass scaling (m_i' = m_i max(1, (r_mean / r_i)^2)) at the same target inertia
    number, same 300-particle protocol as the fixture: the step grows by r_mean / r_min, so the run
    takes fewer steps (measured 0.36 of them here, 0.37-0.39 in the benchmark), and the density at
    the end of the hold (point 6 of Table 2) is the same within what defines a 300-particle result:
    in benchmarks/results/sintering_speed_error_N300.md (3 replicas per configuration) the
    ensemble means of the two modes at I = 1e-3 differ by 2.3e-3 and at I = 2.5e-4 by 3.3e-3, the
    replicas at I = 2.5e-4 scatter with sd 3.0e-3, and no halving sequence converges below about
    2e-3 at this size (at 1751 particles it does, to 1e-4). Measured here: 1.2e-3."""
    ds, sched, m = run
    pk = generate_die_packing(300, 120e-6, material=m, seed=1)
    pp = hot_pressing(
        pk, m, ContactModel("hertz"), schedule=sched, n_output=8, mass_scaling_mode="per_particle"
    )
    assert pp.attrs["mass_scaling_mode"] == "per_particle"
    assert pp.attrs["mass_scaling_radius"] == pytest.approx(float(pk.radii.mean()), rel=1e-12)
    r = pk.radii
    assert pp.attrs["mass_scaling_max"] == pytest.approx((r.mean() / r.min()) ** 2, rel=1e-12)
    w = r**3
    assert pp.attrs["mass_density_factor"] == pytest.approx(
        np.sum(w * np.maximum(1, (r.mean() / r) ** 2)) / w.sum(), rel=1e-12
    )
    assert pp.attrs["steps"] < 0.6 * ds.attrs["steps"]
    hold = lambda d: float(d.relative_density.values[d.stage.values == "sintering"][-1])  # noqa: E731
    assert abs(hold(pp) - hold(ds)) < HOLD_TOL


HOLD_TOL = 3e-3  # scatter of equally valid 300-particle runs (docstring above)


def test_die_just_below_the_melting_point_stays_quasi_static():
    """Hard case in the die: the full protocol with the hold 11 K below the melting point (D_eff
    5.2x that of 1400 degC; necks reach their cap, many stiff damped contacts cage the small
    particles). The single-contact critical step alone went unstable here in the hold (this
    packing: step collapse and 6e10 m/s at step 96027, issue 3); with the damped-assembly limit
    (Simulation.spectral_step) the run is quasi-static to the end. Quasi-static means: the kinetic
    energy of cooling and unloading (bonded contacts at full necks) stays within 10x the hold's,
    where the controller sets the inertia number (measured: 2.4x; a run that survived the old step
    at D x17.7 had 2e4x), and the particles rattle so little that the neighbour list is rebuilt
    less than once per 100 steps (measured 1/400; that surviving run: 1/24)."""
    m = get_material()
    pk = generate_die_packing(150, 100e-6, material=m, seed=0)
    T = m.melting_point - 11.15
    sched = ProcessSchedule.hot_pressing(pressure=30e6, T_sinter=T)
    ds = hot_pressing(
        pk,
        m,
        ContactModel("hertz"),
        schedule=sched,
        n_output=20,
        inertia_target=1e-3,
        mass_scaling_mode="per_particle",
    )
    st = ds.stage.values
    assert float(ds.temperature.max()) == pytest.approx(T, abs=1e-6)
    for v in ("relative_density", "kinetic_energy", "elastic_energy", "punch_stress_top"):
        assert np.all(np.isfinite(ds[v].values)), v
    ke = ds.kinetic_energy.values
    ke_hold = ke[st == "sintering"].max()
    assert ke[(st == "cooling") | (st == "unloading")].max() < 10.0 * ke_hold
    assert ds.attrs["neighbor_rebuilds"] < 0.01 * ds.attrs["steps"]
    # it sintered: denser at the end of the hold than at its start
    rho = ds.relative_density.values
    assert rho[st == "sintering"][-1] > rho[st == "heating"][-1] + 0.05
