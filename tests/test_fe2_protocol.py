"""FE^2 of a whole hot-pressing protocol (issue 17): ``run_fe2(..., outside=table)`` runs the
loading,
the heating up to the switch, the cooling below it and the unloading on the table and the sintering
window on live RVEs. A fast protocol (3000 K/min, a 3 s hold) on a 2x1 P2 mesh with wall friction,
250-particle implicit RVEs: about 80 s."""

import numpy as np
import pytest

from multisinter.dem.material import get_material
from multisinter.dem.schedule import ProcessSchedule, Stage
from multisinter.fem import DieConfig, run_die
from multisinter.fem.die import DieModel
from multisinter.fem.fe2 import FE2Error
from multisinter.homogenization.olevsky import OlevskyMaterial
from multisinter.homogenization.table import TableExtrapolationWarning
from multisinter.workflows.fe2 import (
    RVESpec,
    identify_outside_table,
    loaded_state,
    run_fe2,
    sintering_window,
)

P, RATE, HOLD = 30e6, 3000.0 / 60.0, 3.0
SCHED = ProcessSchedule.hot_pressing(P, hold=HOLD, heating_rate=RATE, cooling_rate=RATE)
CFG = DieConfig(nr=2, nz=1, wall_friction=0.3)
KW = dict(n_clusters=2, dT_max=40.0)
T_SWITCH = get_material().T_switch


@pytest.fixture(scope="module")
def spec():
    return RVESpec.from_packing(250, seed=0, integrator="implicit", implicit_tol=0.2)


@pytest.fixture(scope="module")
def table(spec):
    # the workflow's outside table (fe2.table = "identify"), its sintering runs ending at 0.70
    return identify_outside_table(spec, final_density=0.70)


def _tab(table):
    from multisinter.homogenization.table import TableMaterial

    return TableMaterial(table, extrapolation="olevsky")  # as the workflow's (fe2.table)


@pytest.fixture(scope="module")
def full(spec, table):
    return run_fe2(spec, SCHED, CFG, outside=_tab(table), **KW)


def test_die_run_in_parts_is_the_whole_run():
    # cut at a stage boundary (the heating starts), the second part from the first one's end:
    # the same steps, so the same bits (the steps restart at every stage in the whole run too)
    sched = ProcessSchedule.hot_pressing(P, hold=600.0)
    cfg = DieConfig(nr=2, nz=1, wall_friction=0.3)
    whole = run_die(OlevskyMaterial(), sched, cfg)
    b = sched.boundaries
    m = DieModel(OlevskyMaterial(), sched, cfg)
    first = m.run(t_stop=b[1])
    second = DieModel(OlevskyMaterial(), sched, cfg).run(
        t_start=b[1], X0=first["position"].values[-1].T
    )
    joined = np.concatenate([first["position"].values, second["position"].values[1:]])
    np.testing.assert_array_equal(joined, whole["position"].values)
    np.testing.assert_array_equal(
        np.concatenate([first["time"].values, second["time"].values[1:]]), whole["time"].values
    )
    # a cut inside a stage: the steps up to the cut are the whole run's, the last one clipped
    cut = 0.5 * (b[2] + b[3])
    part = DieModel(OlevskyMaterial(), sched, cfg).run(t_stop=cut)
    n = part.sizes["time"] - 1
    np.testing.assert_array_equal(part["position"].values[:n], whole["position"].values[:n])
    assert part["time"].values[-1] == cut and whole["time"].values[n] > cut
    with pytest.raises(ValueError, match="inside the compaction stage"):
        DieModel(OlevskyMaterial(), sched, cfg).run(t_start=0.5 * b[1])
    with pytest.raises(ValueError, match="t_start < t_stop"):
        DieModel(OlevskyMaterial(), sched, cfg).run(t_start=b[2], t_stop=b[1])


def test_sintering_window_is_where_the_temperature_is_at_or_above_the_switch():
    t_on, t_off = sintering_window(SCHED, T_SWITCH)
    b = SCHED.boundaries
    # closed form: the 3000 K/min ramps cross T_switch on the heating and on the cooling
    T_room = SCHED.stages[0].T_start
    assert t_on == pytest.approx(b[1] + (T_SWITCH - T_room) / RATE, rel=1e-12)
    assert t_off == pytest.approx(b[3] + (SCHED.stages[3].T_start - T_SWITCH) / RATE, rel=1e-12)
    assert SCHED.temperature(t_on) >= T_SWITCH and SCHED.temperature(t_off) >= T_SWITCH
    assert SCHED.temperature(np.nextafter(t_on, -np.inf)) < T_SWITCH + 1e-9
    two = ProcessSchedule(
        (
            Stage("a", 10, 1200, 1200, P, P),
            Stage("b", 10, 1200, 800, P, P),
            Stage("c", 10, 800, 1200, P, P),
        )
    )
    with pytest.raises(FE2Error, match="more than one window"):
        sintering_window(two, T_SWITCH)
    with pytest.raises(FE2Error, match="never reaches"):
        sintering_window(ProcessSchedule.loading_only(P), T_SWITCH)


def test_whole_protocol_runs_table_outside_and_rves_inside_the_window(spec, table, full):
    t_on, t_off = full.attrs["fe2_window_start_s"], full.attrs["fe2_window_end_s"]
    t = full["time"].values
    assert t[0] == 0.0 and t[-1] == pytest.approx(SCHED.duration, rel=1e-12)
    assert np.all(np.diff(t) > 0)  # one record per time: the parts' shared states are not doubled
    coupled = full["rve_coupled"].values.astype(bool)
    np.testing.assert_array_equal(coupled, (t >= t_on) & (t <= t_off))
    assert full["temperature"].values[coupled].min() >= T_SWITCH
    # mass is conserved across the three parts (Lagrangian points: the same mass per point)
    m = full["mass"].values
    assert np.max(np.abs(m / m[0] - 1)) < 1e-12
    # the part before the window is the table's own die run, bit for bit, up to its last record
    # (the cut at t_on)
    with pytest.warns(TableExtrapolationWarning):  # one by one here; run_fe2 counts them instead
        ref = run_die(
            _tab(table),
            SCHED,
            DieConfig(nr=2, nz=1, wall_friction=0.3, fill_density=_tab(table).fill_density),
        )
    # the loose fill lies below the table's first row (where all its sintering runs have started,
    # past the jammed packing's density): the loading's points are clamped and counted
    assert full.attrs["fe2_outside_extrapolated_points"] > 0
    n_pre = int(np.argmax(coupled))
    np.testing.assert_array_equal(full["position"].values[:n_pre], ref["position"].values[:n_pre])
    # the loading densified the fill; every cluster's RVE starts the window at its cluster's density
    # (compacted to it at room temperature, exactly) plus the densification of the closed-die
    # presinter (0.3 s at 30 MPa at the switch: the elastic contacts' indentation, measured 5.5e-4
    # at
    # 250 particles); below 2e-3, a tenth of what the loading added
    i_load = int(np.where(full["stage"].values == "loading")[0][-1])
    added = full["mean_relative_density"].values[i_load] - full["mean_relative_density"].values[0]
    assert added > 0.005
    gap = full["cluster_rve_density"].values[n_pre] - full["cluster_relative_density"].values[n_pre]
    assert np.all(np.abs(gap) < 2e-3)
    # against the table's own run of the whole protocol (the same RVE family): the final mean
    # density within 0.004, the 250-particle packing scatter of tests/test_fe2.py (measured 6e-5 at
    # 600 K/min); the window densified well beyond that (teeth)
    rho_fe2, rho_tab = full["mean_relative_density"].values, ref["mean_relative_density"].values
    assert abs(rho_fe2[-1] - rho_tab[-1]) < 0.004
    assert rho_fe2[coupled][-1] - rho_fe2[coupled][0] > 0.01
    # after the window nothing flows any more (below the switch): the unloading ends where the
    # window did
    assert abs(rho_fe2[-1] - rho_fe2[coupled][-1]) < 1e-4
    assert full["pressure"].values[-1] == 0.0


def test_loaded_state_compacts_to_the_cluster_density(spec):
    rve = spec.build()
    target = rve.relative_density + 0.01
    state, op = loaded_state(spec, target, 60.0, T_SWITCH + 1.0, P, 1e-3)
    got = spec.build(state)
    assert got.temperature == pytest.approx(T_SWITCH + 1.0, abs=1e-9)
    # rate control of the cell: the compaction ends at the target (to round-off in the cell's
    # exponential update; 1e-6 as the catch-up of tests/test_fe2.py)
    assert op["loaded_density"] == pytest.approx(target, abs=1e-6)
    assert op["loaded_axial_stress"] < 0  # it carried a compressive load at room temperature
    # the presinter at 30 MPa only densifies (the axial stress after a 0.01 compaction is below it)
    assert got.relative_density >= op["loaded_density"]
    assert op["stress"][1, 1] < 0  # compressed along the die axis (FE order r, z, theta)
    with pytest.raises(FE2Error, match="loading_time"):
        loaded_state(spec, target, 0.0, T_SWITCH + 1.0, P, 1e-3)


def test_resume_inside_the_window_gives_identical_numbers(spec, table, full, tmp_path):
    ck = tmp_path / "ck"
    part = run_fe2(spec, SCHED, CFG, outside=_tab(table), checkpoint_dir=str(ck), max_steps=2, **KW)
    assert part.attrs["fe2_steps"] == 2 and part["time"].values[-1] < full.attrs["fe2_window_end_s"]
    res = run_fe2(
        spec,
        SCHED,
        CFG,
        outside=_tab(table),
        checkpoint_dir=str(ck),
        resume=True,
        max_steps=4,
        **KW,
    )
    assert res.attrs["fe2_steps"] == 4
    n = int(np.argmax(res["rve_coupled"].values)) + 4
    for v in (
        "time",
        "position",
        "relative_density",
        "cluster_bulk_viscosity",
        "cluster_rve_density",
    ):
        np.testing.assert_array_equal(res[v].values[:n], full[v].values[:n], err_msg=v)


def test_protocol_input_errors_are_named(spec, table):
    no_curve = _tab(
        table.drop_vars([v for v in table.data_vars if v.startswith("compaction")]).drop_dims(
            "compaction_density"
        )
    )
    with pytest.raises(FE2Error, match="no compaction curve"):
        run_fe2(spec, SCHED, CFG, outside=no_curve, **KW)
    with pytest.raises(FE2Error, match="dT_max"):
        run_fe2(spec, SCHED, CFG, outside=_tab(table), n_clusters=1, dT_max=0.0)
    with pytest.raises(FE2Error, match="material point"):
        run_fe2(spec, SCHED, CFG, outside="table.nc", **KW)
    with pytest.raises(FE2Error, match="never reaches"):
        run_fe2(spec, ProcessSchedule.loading_only(P), CFG, outside=_tab(table), **KW)
    with pytest.raises(FE2Error, match="initial is the start of a window-only run"):
        run_fe2(spec, SCHED, CFG, outside=_tab(table), initial=(None, None), **KW)
