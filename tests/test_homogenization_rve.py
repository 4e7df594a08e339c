"""The periodic RVE as a material (homogenization/rve.py, identify.py, rve_material.py; SPEC 5, 7,
8).

One jammed packing of 300 particles (seed 3) is shared by the tests (generation ~3-15 s).

A packing is chaotic: another numba / numpy / compiler or thread count gives another trajectory.
Bounds on trajectory properties are therefore set from the scatter over packings (seeds 3-11, or
3-7 for the three-axis runs), measured with NUMBA_NUM_THREADS=1 (numba 0.68.1, numpy 2.4.6,
scipy 1.17.1) by the same calls as the tests, and quoted in each test; the tests themselves run one
packing, so that the file keeps its runtime (a seed costs ~25 s of one core for all the runs here).
A machine change is a draw from the same distribution as a reseed."""

import numpy as np
import pytest

from multisinter.homogenization.identify import (
    default_cases,
    history_error,
    identify_table,
    rate_error,
)
from multisinter.homogenization.material_point import MaterialState
from multisinter.homogenization.rve import RVE, Control, cached_packing, run_rve_case
from multisinter.homogenization.rve_material import RVEMaterial
from multisinter.homogenization.table import TableMaterial

T_S = 1673.15
N, SEED = 300, 3


@pytest.fixture(scope="module")
def packing():
    return cached_packing(N, SEED, 1e5, "hertz", "{}")


@pytest.fixture(scope="module")
def closed_die_runs(packing):
    out = {}
    for ax in "xyz":
        r = RVE(*packing, inertia_target=2e-3)
        r.set_temperature(T_S)
        ds = r.run(
            Control.closed_die(30e6, ax), final_density=r.relative_density + 0.03, n_output=24
        )
        out[ax] = (r, ds)
    return out


def test_jammed_packing(packing):
    # measured on seeds 3-11: density 0.638-0.646 (mean 0.6415, sd 0.0026), z 4.99-5.28
    r = RVE(*packing)
    # a jammed frictional packing of the SPEC 5 powder at 0.1 MPa: about 0.64, z about 5
    assert 0.62 < r.relative_density < 0.67
    assert r.sim.coordination_number() > 4.0


# a cyclic permutation of the axes, a proper rotation (det +1): new x = old z, new y = old x,
# new z = old y; old axis i is new axis ROT.index(i)
ROT = [2, 0, 1]


def test_closed_die_is_frame_indifferent_and_the_stress_symmetric(closed_die_runs, packing):
    """Frame indifference, exact: the same packing turned by a rotation of the frame and loaded
    along the turned axis is the same physical problem, so every record (time to densify by 0.03,
    density, stress with its components turned) must equal the unturned run's up to round-off,
    for every trajectory: measured 3e-11 relative in time, 2e-13 in density, 1e-12 of the punch
    stress in the stress (one and two numba threads); asserted 1e-8, the margin for round-off
    amplified by a chaotic packing on another install. An axis-dependent term (a servo, cell
    update or stress index that treats one axis differently) shows at the scale of the physics.

    Packing isotropy (a statistical property of a finite packing, not of the code): along x, y
    and z of the unturned packing the times to densify by 0.03 agree within the packing's scatter.
    Measured (300 particles, seeds 3-7, each along x, y and z): spread (max - min)/mean over the
    axes 0.213 / 0.247 / 0.173 / 0.173 / 0.275 with one numba thread, and 0.362 for seed 3 with two
    threads in CI (another trajectory of the same packing). The range of three draws is about 1.7
    sigma on average, so sigma = 0.24 / 1.7 = 0.14 for one axis's time; the range of three draws
    exceeds 4.1 sigma (0.58) with probability 1 %: asserted < 0.6. Lateral stress ratio: range over
    the axes 0.078 / 0.061 / 0.092 / 0.074 / 0.090 (mean + 3 sd 0.12, asserted < 0.15), mean
    0.625-0.669 (asserted in (0.4, 0.9)). Servo error at the end at most 1e-3 (asserted 0.005);
    the stress asymmetry ~2e-17 relative (round-off; asserted 1e-12)."""
    pos, rad, H = packing
    pos_t = np.ascontiguousarray(pos[:, ROT])
    H_t = np.ascontiguousarray(H[ROT][:, ROT])
    times, k0 = [], []
    for a, (rve, ds) in closed_die_runs.items():
        ax = "xyz".index(a)
        lat = [k for k in range(3) if k != ax]
        S = ds["stress"].values[-1]
        assert ds["stress_error"].values[-1] < 0.005  # the servo holds -30 MPa within 0.5 %
        assert S[ax, ax] == pytest.approx(-30e6, rel=0.005)
        # lateral strain rates are held at 0 exactly (strain-rate control)
        D = ds["strain_rate"].values[-1]
        assert np.abs(D[lat, lat]).max() < 1e-9 * abs(D[ax, ax])
        times.append(float(ds["time"].values[-1]))
        k0.append(0.5 * (S[lat[0], lat[0]] + S[lat[1], lat[1]]) / S[ax, ax])
        # central forces while sintering: the Love-Weber sum is symmetric to round-off
        Sraw = rve.sim.S
        assert np.abs(Sraw - Sraw.T).max() < 1e-12 * np.abs(Sraw).max()
        # the turned problem
        r = RVE(pos_t, rad, H_t, inertia_target=2e-3)
        r.set_temperature(T_S)
        turned = "xyz"[ROT.index(ax)]
        dt = r.run(
            Control.closed_die(30e6, turned),
            final_density=r.relative_density + 0.03,
            n_output=24,
        )
        assert dt.sizes["time"] == ds.sizes["time"]
        np.testing.assert_allclose(dt["time"].values, ds["time"].values, rtol=1e-8, atol=0)
        np.testing.assert_allclose(
            dt["relative_density"].values, ds["relative_density"].values, rtol=1e-8, atol=0
        )
        inv = np.argsort(ROT)  # old axis i is new axis inv[i]
        S_t = dt["stress"].values[:, inv][:, :, inv]  # the turned run's stress in the old axes
        np.testing.assert_allclose(S_t, ds["stress"].values, rtol=0, atol=1e-8 * 30e6)
    spread = (max(times) - min(times)) / np.mean(times)
    assert spread < 0.6
    assert max(k0) - min(k0) < 0.15
    assert 0.4 < np.mean(k0) < 0.9


def test_rate_control_reproduces_the_stress_controlled_run(closed_die_runs, packing):
    """The live-RVE material point under strain-rate control, fed the strain rates the stress-
    controlled closed die took, returns the axial stress that run held (-30 MPa) and the density
    that mass conservation gives, rho0 exp(-sum tr(D) dt): the cell update H <- (I + L dt) H is
    first order, its relative error below |strain| x (step strain, < 1e-5) / 2, so 1e-7 (measured
    at most 1.1e-8 on seeds 3-11): an identity that holds on any trajectory.

    The stress is a trajectory property. Measured on seeds 3-11 (relative error of the replayed
    axial stress against -30 MPa, records from the third on): the last third's max |error|
    0.115 / 0.093 / 0.033 / 0.096 / 0.059 / 0.059 / 0.054 / 0.020 / 0.125 (mean 0.073, sd 0.036,
    mean + 3 sd 0.18): asserted < 0.18. The second half's mean error -0.092 / -0.063 / +0.026 /
    -0.092 / -0.037 / -0.038 / -0.038 / -0.025 / -0.073 (mean -0.048, sd 0.037): asserted inside
    mean -+ 3 sd, (-0.16, +0.07). Finding: the replay is systematically less compressive than the
    run it replays, by 4.8 % +- 1.2 % (mean +- standard error; 8 of 9 seeds below, t = -3.9), about
    the size of the packing-to-packing scatter (sd 3.7 %), not larger; the old bounds (4 % / 3.5 %)
    sat inside that bias, seed 3 is among the worst seeds (-9 % to -10 %)."""
    _, ds = closed_die_runs["z"]
    r = RVE(*packing, inertia_target=2e-3)
    r.set_temperature(T_S)
    mp = RVEMaterial(r)
    state = mp.initial_state()
    rho0 = float(state.relative_density[0])
    t = np.concatenate([[0.0], ds["time"].values])
    ez = 0.0
    axial = []
    for k in range(1, len(t)):
        D = np.zeros((1, 3, 3))
        D[0, 2, 2] = float(ds["strain_rate"].values[k - 1, 2, 2])
        dt = t[k] - t[k - 1]
        stress, state = mp.update(state, T_S, D, dt)
        ez += D[0, 2, 2] * dt
        assert float(state.relative_density[0]) == pytest.approx(rho0 * np.exp(-ez), rel=1e-7)
        if k >= 3:  # after the start-up transient of the stress-controlled run
            axial.append(stress[0, 2, 2])
    # The first intervals, where necks grow from nothing and the stress-controlled run's servo and
    # time scaling settle, differ by up to 95 % (not asserted); bounds from the seeds (docstring).
    axial = np.asarray(axial)
    assert np.abs(axial[2 * len(axial) // 3 :] / -30e6 - 1).max() < 0.18
    assert -0.16 < np.mean(axial[len(axial) // 2 :]) / -30e6 - 1 < 0.07
    # the state and the RVE agree, and a wrong density is refused
    with pytest.raises(ValueError, match="its RVE"):
        mp.update(MaterialState.initial([0.7]), T_S, np.zeros((1, 3, 3)), 1.0)


@pytest.fixture(scope="module")
def table_and_runs():
    # the identification method on the Coble law (its bounds below were measured with it; the
    # paper's
    # law densifies ~4x faster at the same D_eff and leaves a larger start-up residual in the first
    # bin)
    cases = default_cases(
        n_particles=N,
        seeds=(SEED,),
        final_density=0.71,
        free_final_density=0.675,
        pressures=(5e6, 30e6),
        holdout_pressures=(15e6,),
        n_output=20,
        sintering_law="coble_min",
    )
    runs = [run_rve_case(**c) for c in cases]
    return identify_table(runs), runs


def test_identified_law_reproduces_runs_it_was_not_fitted_to(table_and_runs):
    """Fitted on free sintering, hydrostatic 5 and 30 MPa and a 30 MPa closed die; the 15 MPa
    hydrostatic and closed-die runs are held out. The law integrated as an ODE (scipy) follows
    their density histories within 2e-3 over a densification of ~0.05; strain rates within 10 %
    (median; the closed die's fabric anisotropy, see homogenization.identify). Measured on seeds
    3-11: max density error hydrostatic 1e-4 - 8e-4, closed die 0.9 / 0.5 / 0.3 / 0.4 / 0.2 / 0.3 /
    0.3 / 0.6 / 0.9 e-3 (mean + 3 sd 1.3e-3); median rate error hydrostatic at most 0.045, closed
    die 0.049 / 0.026 / 0.018 / 0.015 / 0.015 / 0.011 / 0.023 / 0.016 / 0.046 (mean + 3 sd 0.066);
    densification 0.046-0.052; K increasing on every seed. The rms residual of the sigma_m fit
    (free sintering, 5 and 30 MPa: three levels, two parameters, so it measures the nonlinearity
    and record noise) max over the bins 2.22 / 0.44 / 0.80 / 0.98 / 0.68 / 2.45 / 0.83 / 1.73 /
    0.67 e5 Pa (mean 1.2e5, sd 0.74e5, mean + 3 sd 3.4e5): asserted < 3.5e5 Pa, 1.2 % of the
    30 MPa span (the old 1e5 was below the median seed)."""
    table, runs = table_and_runs
    assert table.attrs["n_holdout_runs"] == 2
    assert np.all(table["bulk_viscosity"] > 0) and np.all(table["shear_viscosity"] > 0)
    assert np.all(table["sintering_stress"] > 0)
    # K grows with density (necks grow): monotonic at the reference temperature
    K = table["bulk_viscosity"].sel(temperature=T_S, method="nearest").values
    assert np.all(np.diff(K) > 0)
    held = [r for r in runs if r.attrs["label"] == "holdout"]
    for r in held:
        h = history_error(table, r)
        assert h["n"] >= 5 and h["densification"] > 0.03
        assert h["max_density_error"] < 2e-3, (r.attrs["control"], h)
        assert rate_error(table, r)["median"] < 0.10
    # the isotropic fit passes through the isotropic runs: residual small against the pressures
    assert float(table["fit_residual"].max()) < 3.5e5


def test_table_temperature_scaling_and_compaction(table_and_runs):
    table, runs = table_and_runs
    from multisinter.dem.material import get_material

    m = get_material()
    mat = TableMaterial(table)
    rho = float(table["relative_density"].values[2])
    hi = mat.viscous_coefficients(rho, T_S)
    lo = mat.viscous_coefficients(rho, 1373.15)
    assert float(lo.bulk_viscosity / hi.bulk_viscosity) == pytest.approx(
        float(m.D_eff(T_S) / m.D_eff(1373.15)), rel=1e-9
    )
    assert float(lo.sintering_stress) == pytest.approx(float(hi.sintering_stress), rel=1e-12)
    # the compaction curve: the loading-stage densification at 30 MPa, axial stress increasing
    sax = table["compaction_axial_stress"].values
    assert np.all(np.diff(sax) >= 0) and sax[-1] > 20e6
    t = mat.compaction_tangent(float(table["compaction_density"].values[5]))
    assert float(t.bulk_modulus) > 0 and float(t.shear_modulus) > 0


def test_bad_input():
    with pytest.raises(ValueError, match="control must be one of"):
        run_rve_case(control="biaxial")
    with pytest.raises(ValueError, match="needs a pressure > 0"):
        run_rve_case(control="hydrostatic", pressure=0.0)
    with pytest.raises(ValueError, match="stress_mask must be symmetric"):
        Control("x", np.triu(np.ones((3, 3), dtype=bool)))
    with pytest.raises(ValueError, match="axis must be one of"):
        Control.closed_die(1e6, axis="w")


def test_state_is_a_snapshot_and_probes_leave_the_rve_as_it_was(packing):
    """RVE.state() is a copy: running on after it, then restoring, gives back the saved state bit
    for bit; the probe tangent of RVEMaterial leaves its RVE unchanged."""
    r = RVE(*packing, inertia_target=2e-3)
    r.set_temperature(T_S)
    r.run(Control.closed_die(30e6), duration=0.5, n_output=1)
    saved = r.state()
    before = {k: saved[k].values.copy() for k in ("pos", "vel", "H", "hist")}
    r.run(Control.closed_die(30e6), duration=0.5, n_output=1)
    for k, v in before.items():
        np.testing.assert_array_equal(
            saved[k].values, v
        )  # the saved state did not move with the RVE
    r.restore(saved)
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(r.sim, k), v)
    mp = RVEMaterial(r)
    snap = r.state()
    c = mp.viscous_coefficients([r.relative_density], T_S, rate=1e-3)
    after = r.state()
    for k in ("pos", "vel", "H", "hist"):
        np.testing.assert_array_equal(after[k].values, snap[k].values)
    assert float(c.bulk_viscosity[0]) > 0 and float(c.shear_viscosity[0]) > 0


def test_per_particle_mass_scaling_takes_fewer_steps_at_the_same_inertia_target(packing):
    """``mass_scaling_mode = "per_particle"`` (issue 17): the smallest particles no longer set the
    critical step, so the same densification takes fewer steps (0.43-0.63 of them over the ten
    RVE runs of the main job, benchmarks/results/rve_mass_scaling.md; 0.62 here, +0.06 at 30 MPa),
    while the time scaling holds the inertia number on the scaled density (rho x the mass-weighted
    mean factor); uniform runs are as before (factor 1)."""
    runs = {}
    for mode in ("uniform", "per_particle"):
        r = RVE(*packing, inertia_target=2e-3, mass_scaling_mode=mode)
        r.set_temperature(T_S)
        rho0 = r.relative_density
        runs[mode] = (r, r.run(Control.hydrostatic(30e6), final_density=rho0 + 0.06, n_output=8))
    (_, du), (_, dp) = runs["uniform"], runs["per_particle"]
    assert du.attrs["mass_scaling_mode"] == "uniform" and du.attrs["mass_density_factor"] == 1.0
    # SPEC 5 powder (15 +- 4 um): (r_mean / r)^2 > 1 for the smaller half, mass-weighted ~1.1
    assert (
        dp.attrs["mass_scaling_mode"] == "per_particle"
        and 1.02 < dp.attrs["mass_density_factor"] < 1.3
    )
    assert float(du.relative_density[-1]) >= du.attrs["initial_density"] + 0.0599
    assert float(dp.relative_density[-1]) >= dp.attrs["initial_density"] + 0.0599
    assert dp.attrs["steps"] < 0.8 * du.attrs["steps"]
    # the time scaling reaches its target in both (records after the first, the start-up)
    for ds in (du, dp):
        I = np.asarray(ds["inertia_number"].values[1:])
        assert np.median(I) == pytest.approx(2e-3, rel=0.5)
    with pytest.raises(ValueError, match="mass_scaling_mode"):
        RVE(*packing, mass_scaling_mode="heavy")
