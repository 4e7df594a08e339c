"""The calibration workflow (workflows.calibrate, issue 13): the search against closed forms, bad
input by
key, the material file round trip, and a small end-to-end calibration in this process with a failing
trial recorded."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import xarray as xr

from multisinter.workflows.calibrate import (
    GOLDEN,
    CalibrationConfig,
    CalibrationError,
    golden_search,
    load_calibration,
    parabola_minimum,
    run_calibration,
    write_material,
)
from multisinter.workflows.errors import SceneError


# ------------------------------------------------------------------------------------------------
# the search
# ------------------------------------------------------------------------------------------------
def test_golden_search_finds_the_minimum_of_a_parabola_to_xtol():
    calls = []

    def ev(xs):
        calls.append(list(xs))
        return {x: (x - 3.7) ** 2 + 1.0 for x in xs}

    r = golden_search(ev, 0.0, 10.0, 5, 1e-3, 60)
    # the minimiser lies in the final bracket, whose width is below xtol
    a, b = r["bracket"]
    assert b - a <= 1e-3 and a <= 3.7 <= b
    assert abs(r["best"] - 3.7) <= 1e-3
    assert (
        len(calls[0]) == 5 and len(calls[1]) == 2
    )  # the first bracket at once, then both golden points
    assert all(len(c) == 1 for c in calls[2:])  # then one new value per step
    # golden section shrinks the bracket (two grid cells, 5.0 wide, with its two golden points) by
    # 0.618 per new value: below 1e-3 after ceil(ln(1e-3 / 5) / ln 0.618) = 18 values
    assert len(r["scores"]) == 5 + 2 + math.ceil(math.log(1e-3 / 5.0) / math.log(GOLDEN))


def test_golden_search_goes_on_past_failed_values_and_stops_when_all_fail():
    r = golden_search(
        lambda xs: {x: (math.inf if x < 2.0 else (x - 3.7) ** 2) for x in xs},
        0.0,
        10.0,
        6,
        1e-2,
        40,
    )
    assert abs(r["best"] - 3.7) < 1e-2
    assert math.isinf(r["scores"][0.0])  # the failed value is kept in the record, scored infinite
    with pytest.raises(CalibrationError, match="every value of the first bracket failed"):
        golden_search(lambda xs: {x: math.inf for x in xs}, 0.0, 1.0, 3, 1e-2, 10)


def test_golden_search_reports_a_minimum_at_the_bound():
    r = golden_search(lambda xs: {x: x for x in xs}, 1.0, 2.0, 4, 1e-3, 30)
    assert r["best"] == 1.0 and r["at_bound"]


def test_parabola_minimum_is_exact_for_a_parabola_and_falls_back_otherwise():
    xs = [0.0, 1.0, 2.0, 3.0, 5.0]
    assert parabola_minimum(xs, [(x - 1.3) ** 2 for x in xs]) == pytest.approx(1.3, abs=1e-12)
    assert math.isnan(
        parabola_minimum(xs, [x for x in xs])
    )  # the minimum at the edge: not bracketed
    assert math.isnan(
        parabola_minimum(xs, [math.inf, 1.0, 2.0, 3.0, 4.0])
    )  # a failed neighbour: not bracketed
    assert math.isnan(parabola_minimum(xs, [math.inf] * 5))
    # unsorted input, the neighbours by position: the same vertex
    assert parabola_minimum(xs[::-1], [(x - 1.3) ** 2 for x in xs[::-1]]) == pytest.approx(
        1.3, abs=1e-12
    )


# ------------------------------------------------------------------------------------------------
# bad input, by key
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "cfg, key, text",
    [
        ({"calibration": {"bounds": [200e3, 130e3]}}, "calibration.bounds", "reversed"),
        ({"calibration": {"bounds": [130e3]}}, "calibration.bounds", "at least 2"),
        (
            {"calibration": {"fit_pressure": 12e6}},
            "calibration.fit_pressure",
            "no measured points at 12 MPa",
        ),
        (
            {"calibration": {"held_out_pressures": [7e6]}},
            "calibration.held_out_pressures",
            "no measured points at 7",
        ),
        (
            {"calibration": {"held_out_pressures": [30e6]}},
            "calibration.held_out_pressures",
            "fitting pressure",
        ),
        (
            {"calibration": {"bound": [1, 2]}},
            "calibration.bound",
            "did you mean calibration.bounds",
        ),
        ({"calibration": {"seeds": [0, 0]}}, "calibration.seeds", "twice"),
        ({"calibration": {"xtol": 1e6}}, "calibration.xtol", "width"),
        ({"calibration": {"point_times": "random"}}, "calibration.point_times", "heating_hold"),
        ({"calibration": {"measure": "volume"}}, "calibration.measure", "union_solid_fraction"),
        ({"contact": {"neck_cap": "halt"}}, "contact.neck_cap", "stop"),
        ({"die": {"n_particles": 0}}, "die.n_particles", "[2, 1,000,000]"),
        ({"material": {"dH_gb": -1.0}}, "material.dH_gb", "> 0"),
        ({"material": {"file": "no_such_material.toml"}}, "material.file", "no such material file"),
        ({"protocol": {"T_sinter_C": 2000}}, "protocol.T_sinter", "T_m = 1911 K"),
        ({"sensitivity": [{"point_times": "hold"}]}, "sensitivity[0].name", "missing"),
        ({"sensitivity": [{"name": "x"}]}, "sensitivity[0]", "changes nothing"),
        (
            {"sensitivity": [{"name": "x", "heating_rate": 10.0}]},
            "sensitivity[0].heating_rate",
            "unknown key",
        ),
        (
            {"sensitivity": [{"name": "x", "material": {"dH_gb": 150e3}}]},
            "sensitivity[0].material.dH_gb",
            "fitted parameter",
        ),
        (
            {"sensitivity": [{"name": "x", "material": {"surface_energy": -1.0}}]},
            "sensitivity[0].material.surface_energy",
            "> 0",
        ),
        (
            {"sensitivity": [{"name": "x", "material": {"surface_enrgy": 3.0}}]},
            "sensitivity[0].material.surface_enrgy",
            "surface_energy",
        ),
        ({"sensitivity": [{"name": "x", "material": {}}]}, "sensitivity[0].material", "empty"),
        ({"calibraton": {}}, "calibraton", "calibration"),
    ],
)
def test_bad_calibration_input_names_the_key(cfg, key, text):
    with pytest.raises(SceneError) as e:
        load_calibration(cfg)
    assert e.value.key == key
    assert text in str(e.value)


def test_a_material_alternative_changes_that_field_of_its_runs_only(tmp_path):
    from multisinter.workflows.calibrate import Calibrator

    cfg = load_calibration(
        {"sensitivity": [{"name": "gamma x2", "material": {"surface_energy": 3.14}}]}
    )
    case = cfg.sensitivity[0]
    assert case["material"] == {"surface_energy": 3.14}
    cal = Calibrator(cfg, tmp_path / "cal")
    alt = cal.run_params(150e3, 30e6, case, 0)["material"]
    main = cal.run_params(150e3, 30e6, {"name": "main"}, 0)["material"]
    assert alt == {**main, "surface_energy": 3.14} and main.get("surface_energy") is None
    assert alt["dH_gb"] == main["dH_gb"] == 150e3  # the fitted parameter is the trial's
    assert cal._memo_key(30e6, case, {}) != cal._memo_key(30e6, {"name": "main"}, {})  # other runs


def test_the_command_line_refuses_bad_input_with_status_2_before_any_work(tmp_path, capsys):
    from multisinter.workflows.cli import main

    out = tmp_path / "cal"
    assert main(["calibrate", "--set", "calibration.bounds=[2e5, 1e5]", "-o", str(out)]) == 2
    assert "calibration.bounds" in capsys.readouterr().err
    assert main(["calibrate", "--set", "calibration.fit_pressure=12e6", "-o", str(out)]) == 2
    assert "no measured points at 12 MPa" in capsys.readouterr().err
    assert not any(out.iterdir()) if out.exists() else True  # nothing written


def test_the_shipped_calibration_file_loads_with_its_documented_defaults():
    from pathlib import Path

    shipped = load_calibration(
        Path(__file__).resolve().parents[1] / "workflows" / "calibrations" / "calibration_nial.toml"
    )
    default = load_calibration()
    for f in (
        "bounds",
        "fit_pressure",
        "held_out_pressures",
        "seeds",
        "n_grid",
        "xtol",
        "max_trials",
        "point_times",
        "measure",
        "n_particles",
        "die_diameter",
        "sensitivity",
    ):
        assert getattr(shipped, f) == getattr(default, f), f
    assert shipped.law == default.law and shipped.cap == default.cap


# ------------------------------------------------------------------------------------------------
# the material file
# ------------------------------------------------------------------------------------------------
def test_material_file_round_trip_into_scene_and_workflow_files(tmp_path):
    from multisinter.workflows.scenefile import load_scene
    from multisinter.workflows.workflow import load_workflow

    cfg = CalibrationConfig()
    summary = {
        "fit": {"seed_std": 1.5e3},
        "held_out": [{"pressure": 5e6, "max_abs": 0.03}],
        "versions": {"model": "test"},
    }

    class T:  # the best trial's numbers
        rms, max_abs = 0.01, 0.02

    write_material(tmp_path / "material.toml", cfg, 171234.5, {"trial": T()}, summary)
    (tmp_path / "scene.toml").write_text(
        '[scene]\nkind = "two_particle_sintering"\n'
        '[material]\nfile = "material.toml"\nsurface_energy = 1.6\n'
    )
    sc = load_scene(tmp_path / "scene.toml")
    assert sc.material.dH_gb == 171234.5  # from the file
    assert sc.material.surface_energy == 1.6  # a key beside file overrides the file
    wf = load_workflow(
        {"workflow": {"kind": "multiscale"}, "material": {"file": str(tmp_path / "material.toml")}}
    )
    assert wf.section("material")["dH_gb"] == 171234.5
    (tmp_path / "bad.toml").write_text('[material]\nfile = "material.toml"\n')
    with pytest.raises(SceneError, match="cannot name another material file"):
        load_scene(
            {
                "scene": {"kind": "two_particle_sintering"},
                "material": {"file": str(tmp_path / "bad.toml")},
            }
        )


# ------------------------------------------------------------------------------------------------
# end to end, small
# ------------------------------------------------------------------------------------------------
SMALL = {
    "calibration": {
        "bounds": [150e3, 200e3],
        "seeds": [0],
        "n_grid": 3,
        "xtol": 10e3,
        "max_trials": 5,
        "sensitivity": False,
    },
    "die": {"n_particles": 60, "die_diameter": 120e-6},
    "protocol": {"hold": 300.0, "heating_rate_K_per_min": 100.0, "cooling_rate_K_per_min": 100.0},
    "numerics": {"n_output": 8, "inertia_target": 2e-3},
    "verification": {"enabled": False},
}


def _calibrate_with_a_failing_value(out):
    """The small calibration in this process, the run of the lowest value failing as an unstable
    run does (a SimulationError)."""
    import multisinter.workflows.tasks as tasks

    real = tasks.die_hot_pressing_task

    def flaky(**params):
        if params["material"]["dH_gb"] < 151e3:
            from multisinter.dem.simulation import SimulationError

            raise SimulationError("runaway kinetic energy (test)", 0, 0.0, None)
        return real(**params)

    tasks.die_hot_pressing_task = flaky
    try:
        return run_calibration(load_calibration(SMALL), out, client=False, progress=False)
    finally:
        tasks.die_hot_pressing_task = real


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("calibration")
    return out, _calibrate_with_a_failing_value(out)


def test_small_calibration_writes_its_files_and_records_the_failed_trial(small_run):
    out, s = small_run
    for f in (
        "material.toml",
        "calibration.nc",
        "calibration.json",
        "report/index.md",
        "report/fit.png",
        "report/objective.png",
        "run.log",
    ):
        assert (out / f).is_file(), f
    # the failing value, tried at the fitting pressure and in the per-pressure search at 5 MPa
    assert sorted((f["pressure"], f["value"]) for f in s["failed_trials"]) == [
        (5e6, 150e3),
        (30e6, 150e3),
    ]
    assert "runaway kinetic energy" in s["failed_trials"][0]["error"]
    assert list((out / "errors" / "die_hot_pressing").glob("*")), (
        "the failure is recorded in the store"
    )
    ds = xr.open_dataset(out / "calibration.nc")
    assert (ds["status"] == "failed").sum() == 2
    # the fitted value is the best of the values tried, and within the bounds
    done = ds.where(ds["status"] == "done", drop=True)
    main = done.where((done["case"] == "main") & (done["pressure"] == 30e6), drop=True)
    assert s["fit"]["best"] == float(main["value"][int(np.argmin(main["rms"].values))])
    assert 150e3 <= s["fit"]["best"] <= 200e3
    # the RMS is that of the seed-mean curve against Table 2 at the stated times
    i = int(np.argmin(main["rms"].values))
    diff = main["simulated"][i].mean("seed") - main["measured"][i]
    assert float(np.sqrt((diff**2).mean())) == pytest.approx(float(main["rms"][i]), rel=1e-12)
    assert s["max_measure"] <= 1.0  # the union solid fraction cannot pass 1
    assert json.loads((out / "calibration.json").read_text())["fit"]["best"] == s["fit"]["best"]


def test_the_per_pressure_optima_give_the_pressure_dependence(small_run):
    """dH_gb(p) through the two optima: the slope, its intercept and the errors at each pressure are
    those of the searches, and the report states them."""
    out, s = small_run
    pd = s["pressure_dependence"]
    b30, b5 = s["fit"]["best"], s["per_pressure"][0]["best"]
    assert pd["slope"] == pytest.approx((b30 - b5) / 25e6, rel=1e-12)
    assert pd["intercept"] + pd["slope"] * 5e6 == pytest.approx(b5, rel=1e-12)
    assert pd["slope_in_omega"] == pytest.approx(pd["slope"] / (1.2e-29 * 6.02214076e23), rel=1e-9)
    assert [a["rms"] for a in pd["at"]] == pytest.approx(
        [s["fit"]["rms"], s["per_pressure"][0]["rms"]], rel=1e-12
    )
    assert (
        "A second parameter that closes it, measured" in (out / "report" / "index.md").read_text()
    )


def test_the_reading_of_the_pressure_slope_follows_its_size():
    from multisinter.workflows.calibration_report import _activation_volume_reading

    assert "no activation volume" in _activation_volume_reading(-2.0)
    assert "plausible physical second parameter" in _activation_volume_reading(1.0)
    assert "lacks a mechanism" in _activation_volume_reading(61.0)


def test_a_second_calibration_reuses_every_run(small_run):
    out, s = small_run
    s2 = _calibrate_with_a_failing_value(out)
    assert s2["fit"]["best"] == s["fit"]["best"]
    # the same stored runs (their recorded CPU time is read back, not measured again)
    assert s2["cpu_s"] == s["cpu_s"]
    assert s2["fit"]["scores"] == s["fit"]["scores"]
