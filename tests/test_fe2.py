"""FE^2 (fem.fe2, run by workflows.fe2): live RVEs as the die model's material (issue 7). Tiny RVEs
(250
particles, seed 0), a 2x1 P2 mesh, a 3 s hold at 1400 degC and 30 MPa: about 1.5 minutes in all."""

import os

import numpy as np
import pytest

from multisinter.dem.schedule import ProcessSchedule, Stage
from multisinter.fem import DieConfig
from multisinter.fem.fe2 import FE2Error, cluster_1d
from multisinter.homogenization.rve import Control
from multisinter.workflows.fe2 import RVESpec, initial_state, run_fe2

T, P, HOLD, PRE = 1673.15, 30e6, 3.0, 0.3
SCHED = ProcessSchedule((Stage("sintering", HOLD, T, T, P, P),))
CFG = DieConfig(nr=2, nz=1)
KW = dict(n_clusters=1, strain_step=0.005, presinter=PRE)


@pytest.fixture(scope="module")
def spec():
    return RVESpec.from_packing(250, seed=0)


@pytest.fixture(scope="module")
def start(spec):
    return initial_state(spec, T, P, PRE)


@pytest.fixture(scope="module")
def full(spec, start):
    return run_fe2(spec, SCHED, CFG, initial=start, **KW)


def test_frictionless_fe2_reproduces_the_closed_die_rve(spec, start, full):
    # the same packing and schedule as one closed-die RVE run (stress control, 30 MPa)
    rve = spec.build(start[0])
    rho0 = rve.relative_density
    ref = rve.run(Control.closed_die(P), duration=HOLD, n_output=1)
    rho_ref = float(ref["relative_density"].values[-1])
    rho_fe = float(full["mean_relative_density"].values[-1])
    assert full["time"].values[-1] == pytest.approx(HOLD, rel=1e-12)
    assert full["mean_relative_density"].values[0] == pytest.approx(rho0, abs=1e-12)
    # Both runs start from the same pre-sintered packing, so packing scatter is not part of the
    # difference; what differs is (a) the FE^2 time step and (b) the coupling tolerance. (a)
    # measured by halving strain_step: diff 1.47e-4 / 2.40e-4 / 2.81e-4 at 0.005 / 0.0025 /
    # 0.00125 (the changes 9.2e-5, 4.1e-5 fall as a first-order method's: the zero-step limit is
    # about 3.2e-4, so this step's error is about 1.7e-4). (b) the implicit coupling accepts a
    # step with the RVE's mean stress within 5 % of the FE's (tolerance 0.05), which moves the
    # densification rate by up to 5 %: 0.05 x 0.0164 (this run's densification) = 8.2e-4.
    # Tolerance 1e-3 = (a) + (b), 7x the measured difference.
    assert abs(rho_fe - rho_ref) < 1e-3, rho_fe - rho_ref
    assert rho_fe - rho0 > 0.01  # it did densify (measured 0.0165), 10x the tolerance above
    # homogeneous: every cell at the same density; mass conserved to round-off
    cells = full["relative_density"].values[-1]
    assert np.ptp(cells) < 1e-9
    m = full["mass"].values
    assert abs(m[-1] / m[0] - 1) < 1e-12
    # the FE density is the RVE's own (the cluster's volumetric rate drives it exactly)
    rve_rho = full["cluster_rve_density"].values[-2, 0]
    assert rve_rho == pytest.approx(rho_fe, abs=1e-6)


def test_fe2_with_implicit_rves_densifies_as_with_explicit_ones(start, full):
    """The RVEs on the quasi-static implicit scheme (``RVESpec(integrator="implicit")``: the probes
    and advances under pure strain-rate control), from the same pre-sintered state and packing: the
    final mean density within 1.2e-3 of the explicit RVEs' (the coupling's stress tolerance, 5 % of
    a densification of 0.0165, 8.2e-4, plus the two schemes' own difference; measured 2.5e-4), in
    the same time; it did densify by more than 0.005."""
    spec_i = RVESpec.from_packing(250, seed=0, integrator="implicit")
    ds = run_fe2(spec_i, SCHED, CFG, initial=start, **KW)
    assert ds.attrs["fe2_integrator"] == "implicit"
    assert ds["time"].values[-1] == pytest.approx(HOLD, rel=1e-12)
    rho_i, rho_e = (float(d["mean_relative_density"].values[-1]) for d in (ds, full))
    assert abs(rho_i - rho_e) < 1.2e-3
    assert rho_i - float(ds["mean_relative_density"].values[0]) > 0.005


def test_implicit_coupling_holds_the_rve_at_the_punch_pressure(full):
    # frictionless and homogeneous: the FE stress is -P in z exactly (equilibrium), so the RVE's
    # step-mean sigma_zz must be -P to within the coupling tolerance. Explicit coupling
    # (iterations=1) on this scene: sigma_zz from -56.5 to -12.6 MPa (RMS error 14.8 MPa);
    # implicit (iterations=4, tolerance 0.05): -31.3 to -29.8 MPa
    # (benchmarks/results/fe2_comparison.md).
    szz = full["cluster_rve_stress"].values[:-1, 0, 1, 1]
    res = full["cluster_coupling_residual"].values[:-1, 0]
    its = full["coupling_iterations"].values[:-1]
    assert np.all(its >= 1) and np.all(its <= 4)
    # a step is accepted below the tolerance unless it ran out of iterations
    assert np.all((res <= 0.05) | (its == 4))
    # 0.1 P = 3 MPa: twice the tolerance (the residual bounds the mean stress and the deviator along
    # dev D; sigma_zz adds both, and the orthogonal deviator is not controlled). Explicit: 26.5 MPa.
    assert np.max(np.abs(szz + P)) < 0.1 * P
    assert np.any(
        its > 1
    )  # the iteration did something on this scene (first solve residual 0.08 mean)


def test_killing_a_worker_during_a_step_loses_nothing(spec, start, full, tmp_path):
    # a dask cluster of 2 worker processes (1 numba thread each); the fault file makes the first
    # RVE advance of step 1 kill its worker (os._exit) before it returns: dask reruns that task
    # from the same inputs on a live worker and the run goes on
    from multisinter.workflows.sweep import dask_client

    n = 2  # steps
    fault = tmp_path / "fault"
    fault.write_text("kill the worker that takes the next RVE advance")
    with dask_client(n_workers=2, verbose=False, dashboard=False) as client:
        client.wait_for_workers(2)
        before = set(client.run(os.getpid).values())
        res = run_fe2(
            spec, SCHED, CFG, initial=start, client=client, max_steps=n, fault_path=str(fault), **KW
        )
        client.wait_for_workers(2, timeout=60)
        after = set(client.run(os.getpid).values())
    assert not fault.exists()  # a worker took the fault ...
    assert len(before - after) == 1  # ... and died (the nanny started a new process)
    assert res.attrs["fe2_steps"] == n
    # bit for bit the same as the run without a fault (in this process, any thread count: the
    # contact passes write one slot per pair or particle, no parallel reduction), state by state
    k = n + 1
    np.testing.assert_array_equal(res["time"].values, full["time"].values[:k])
    np.testing.assert_array_equal(res["position"].values, full["position"].values[:k])
    np.testing.assert_array_equal(
        res["relative_density"].values, full["relative_density"].values[:k]
    )
    np.testing.assert_array_equal(res["height"].values, full["height"].values[:k])
    np.testing.assert_array_equal(
        res["cluster_rve_stress"].values[:n], full["cluster_rve_stress"].values[:n]
    )
    assert float(res["height"].values[0] - res["height"].values[-1]) > 0  # the punch moved


def test_adaptive_uses_the_table_inside_its_range_and_the_rve_outside(spec, start):
    # a table that is the start RVE's own linear law (constant in density), trusted a little above
    # the fill density;
    # with wall friction the densification is not uniform, so the fastest cluster leaves the
    # trusted range a step before the other: one step with a cluster on its RVE and one on the table
    import xarray as xr

    from multisinter.fem.fe2 import operating_coefficients
    from multisinter.homogenization.table import TableMaterial
    from multisinter.workflows.fe2 import probe_task

    s0, op0 = start
    c = operating_coefficients(probe_task(spec, s0, T, abs(np.trace(op0["strain_rate"]))), op0)
    tab = xr.Dataset(
        {
            k: (("relative_density", "temperature"), np.full((2, 2), v))
            for k, v in zip(("shear_viscosity", "bulk_viscosity", "sintering_stress"), c)
        },
        coords={"relative_density": [0.64, 0.70], "temperature": [T - 100, T]},
    )
    sched = ProcessSchedule((Stage("sintering", 0.4, T, T, P, P),))
    cfg = DieConfig(nr=2, nz=1, wall_friction=0.3)
    # the trusted limit between the two clusters' densities after the first step, from a first
    # step with every point on the table (no RVE called: the same step as the run's own first one),
    # so that the test follows the packing instead of one packing's numbers
    pilot = run_fe2(
        spec,
        sched,
        cfg,
        initial=start,
        n_clusters=2,
        table=TableMaterial(tab),
        trusted_density=(0.5, 0.99),
        max_steps=1,
        presinter=PRE,
    )
    assert (
        pilot["points_on_table"].values[0] == pilot.sizes["cell"] * pilot.sizes["quadrature_point"]
    )
    fast, slow = pilot["cluster_relative_density"].values[1]
    assert fast > slow > spec.build(s0).relative_density
    trusted = 0.5 * (fast + slow)
    ds = run_fe2(
        spec,
        sched,
        cfg,
        initial=start,
        n_clusters=2,
        table=TableMaterial(tab),
        trusted_density=(0.5, trusted),
        max_steps=2,
        presinter=PRE,
    )
    nq = ds.sizes["cell"] * ds.sizes["quadrature_point"]
    on_tab = ds["points_on_table"].values
    act = ds["cluster_active"].values
    G = ds["cluster_shear_viscosity"].values
    # step 0: every point at the fill density, below the trusted limit: all on the table, no RVE
    # probed
    assert on_tab[0] == nq and act[0].tolist() == [0, 0] and np.all(np.isnan(G[0]))
    # step 1: the fast cluster left the range (labels follow the pilot volumetric rate, most
    # negative
    # first, so the fastest-densifying cluster is 0)
    assert 0 < on_tab[1] < nq and act[1].tolist() == [1, 0]
    assert np.isfinite(G[1, 0]) and np.isnan(G[1, 1])
    rc = ds["cluster_relative_density"].values
    assert rc[1, 0] > trusted > rc[1, 1]
    assert ds.attrs["fe2_rve_catch_ups"] == 2  # each idle RVE brought to its cluster's density once
    # the caught-up RVE: brought to its cluster's density exactly (the last part under rate
    # control), then advanced with the cluster's exact volumetric rate, so after the step it is at
    # the cluster's density again (1e-6 as in the homogeneous test; a catch-up that stopped at its
    # first check past the target, as before, was 2.3e-4 off here)
    assert abs(ds["cluster_rve_density"].values[1, 0] - rc[2, 0]) < 1e-6


def test_resume_from_checkpoint_gives_identical_numbers(spec, start, full, tmp_path):
    ck = tmp_path / "ck"
    part = run_fe2(spec, SCHED, CFG, initial=start, checkpoint_dir=str(ck), max_steps=2, **KW)
    assert part["time"].values[-1] < HOLD  # interrupted
    # JSON for the FE state, netCDF for the RVE; only the last complete step is kept
    assert sorted(p.name for p in ck.iterdir()) == [
        "manifest.json",
        "step000002_fe.json",
        "step000002_rve000.nc",
    ]
    # resume for two more steps (not to the end: the test is about the restart, and it is cheaper)
    res = run_fe2(
        spec, SCHED, CFG, initial=start, checkpoint_dir=str(ck), resume=True, max_steps=4, **KW
    )
    assert res.attrs["fe2_steps"] == 4
    # bit for bit against the run that was not interrupted, the records before the restart (read
    # back from the JSON) and after it: every task is a pure function of (state, inputs)
    k = 5
    for v in (
        "time",
        "position",
        "relative_density",
        "cluster_bulk_viscosity",
        "cluster_rve_stress",
        "cluster_coupling_residual",
        "coupling_iterations",
    ):
        np.testing.assert_array_equal(res[v].values[: k - 1], full[v].values[: k - 1], err_msg=v)
    for v in ("time", "position", "relative_density", "cluster_bulk_viscosity"):
        np.testing.assert_array_equal(res[v].values[k - 1], full[v].values[k - 1], err_msg=v)


def test_checkpoint_json_round_trip_is_exact():
    import json

    from multisinter.workflows.fe2_checkpoint import from_json, to_json

    x = {
        "X": np.array([[0.1, 1 / 3], [np.nan, -np.inf]]),
        "labels": np.array([[0, 2]], dtype=np.int64),
        "idle": np.array([True, False]),
        "t": np.float64(2 / 3),
        "step": np.int64(7),
        "flag": np.bool_(True),
        "pair": (1, "a"),
        "rows": [{"s": "sintering", "v": 1e-300}],
    }
    y = from_json(json.loads(json.dumps(to_json(x))))
    np.testing.assert_array_equal(y["X"], x["X"])  # NaN at the same place, every other bit the same
    assert y["X"].dtype == np.float64 and y["labels"].dtype == np.int64 and y["idle"].dtype == bool
    assert y["t"] == 2 / 3 and y["step"] == 7 and y["flag"] is True and y["pair"] == (1, "a")
    assert y["rows"] == [{"s": "sintering", "v": 1e-300}]
    with pytest.raises(FE2Error, match="cannot store a object"):
        to_json({"bad": object()})


def test_coupling_residual_measures_mean_stress_and_deviator_along_the_rate():
    from multisinter.fem.fe2 import coupling_residual

    D = np.diag([0.0, -1e-3, 0.0])  # closed die
    S = np.diag([-20e6, -30e6, -20e6])
    assert coupling_residual(S, S, D) == 0.0
    assert coupling_residual(S - 3e6 * np.eye(3), S, D) == pytest.approx(
        3e6, rel=1e-12
    )  # mean stress only
    # a deviator along dev D counts with its projection ...
    Dd = D - np.trace(D) / 3 * np.eye(3)
    n = Dd / np.sqrt(np.sum(Dd * Dd))
    assert coupling_residual(S + 2e6 * n, S, D) == pytest.approx(2e6, rel=1e-12)
    # ... and one orthogonal to it (shear) is not seen: the isotropic law cannot match it
    assert (
        coupling_residual(
            S + 1e6 * (np.eye(3)[[0]].T @ np.eye(3)[[2]] + np.eye(3)[[2]].T @ np.eye(3)[[0]]), S, D
        )
        == 0.0
    )


def test_cluster_1d_separates_and_orders():
    v = np.array([1.0, 1.1, 5.0, 5.2, 9.0, 0.9])
    lab = cluster_1d(v, np.ones(6), 3)
    assert lab.tolist() == [0, 0, 1, 1, 2, 0]
    assert cluster_1d(np.zeros(4), np.ones(4), 1).tolist() == [0, 0, 0, 0]


def test_bad_input_is_named(spec, start):
    with pytest.raises(FE2Error, match="n_clusters"):
        run_fe2(spec, SCHED, CFG, initial=start, n_clusters=0)
    with pytest.raises(FE2Error, match="strain_step"):
        run_fe2(spec, SCHED, CFG, initial=start, strain_step=0.5)
    with pytest.raises(FE2Error, match="compaction stages"):
        run_fe2(spec, ProcessSchedule.hot_pressing(30e6), CFG, initial=start)
    with pytest.raises(FE2Error, match="trusted_density needs a table"):
        run_fe2(spec, SCHED, CFG, initial=start, trusted_density=(0.6, 0.7))
    with pytest.raises(FE2Error, match="iterations"):
        run_fe2(spec, SCHED, CFG, initial=start, iterations=0)
    with pytest.raises(FE2Error, match="tolerance"):
        run_fe2(spec, SCHED, CFG, initial=start, tolerance=0.0)
    with pytest.raises(FE2Error, match="spec"):
        run_fe2("not a spec", SCHED, CFG)
    with pytest.raises(FE2Error, match="n_clusters must lie"):
        cluster_1d(np.zeros(3), np.ones(3), 4)
