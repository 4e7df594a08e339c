"""Issue 15: store keys that follow the model version (stale results recomputed and counted), sweep
datasets for analysis (own record axis, parameters as coordinates, no warnings), logging (the
``multisinter`` logger, ``--log-level``, ``run.log``), packaging. Cheap tasks only (the Olevsky
closed-die ODE, synthetic datasets): no DEM."""

from __future__ import annotations

import json
import logging
import tomllib
import warnings
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr

from multisinter import workflows  # noqa: F401 - ds.sinter
from multisinter.dem import versions
from multisinter.workflows import cli
from multisinter.workflows import store as st
from multisinter.workflows.logs import get_logger, run_log
from multisinter.workflows.pipeline import run_workflow_sweep, stored
from multisinter.workflows.report import store_lines
from multisinter.workflows.store import MF_OPTIONS, Store, as_run, model_version, task_key
from multisinter.workflows.sweep import run_sweep
from multisinter.workflows.workflow import load_workflow

ROOT = Path(__file__).resolve().parents[1]
ODE = "olevsky_closed_die"
CHEAP = [
    {"protocol": {"pressure": p, "hold": h}, "n_output": n}
    for p, (h, n) in [(5e6, (600.0, 4)), (30e6, (600.0, 4)), (30e6, (1800.0, 7))]
]


# ------------------------------------------------------------------------------------------------
# 1. the model version in every key
# ------------------------------------------------------------------------------------------------
def test_model_version_enters_the_key(monkeypatch):
    p = {"x": 1}
    k = task_key("t", p)
    assert (
        model_version().endswith(f"+rev{versions.MODEL_REVISION}") and versions.MODEL_REVISION >= 2
    )
    assert task_key("t", p, model=model_version()) == k
    monkeypatch.setattr(versions, "MODEL_REVISION", versions.MODEL_REVISION + 1)
    assert task_key("t", p) != k


def test_another_model_revision_recomputes_every_task(tmp_path, monkeypatch):
    first = run_sweep(ODE, CHEAP, tmp_path, progress=False)
    assert first.ok and len(first.computed) == 3 and not first.stale
    before = first.datasets()
    again = run_sweep(ODE, CHEAP, tmp_path, progress=False)  # unchanged revision: everything reused
    assert len(again.cached) == 3 and not again.computed and not again.stale
    assert Store(tmp_path).summary() == {ODE: {"valid": 3, "stale": 0, "unusable": 0, "failed": 0}}

    monkeypatch.setattr(versions, "MODEL_REVISION", versions.MODEL_REVISION + 1)
    s = Store(tmp_path)
    assert s.summary()[ODE] == {"valid": 0, "stale": 3, "unusable": 0, "failed": 0}
    assert all(s.status(ODE, k) == "stale" for k in first.keys)  # never read as data
    assert s.keys(ODE) == []
    bumped = run_sweep(ODE, CHEAP, tmp_path, progress=False)
    assert len(bumped.computed) == 3 and not bumped.cached and len(bumped.stale) == 3
    assert "3 stale results of another model version recomputed" in bumped.summary()
    assert set(bumped.keys).isdisjoint(first.keys)
    # the stale files were replaced: the folder holds the new results only
    assert s.summary()[ODE] == {"valid": 3, "stale": 0, "unusable": 0, "failed": 0}
    assert sorted(p.stem for p in s.folder(ODE).glob("*.nc")) == sorted(bumped.keys)
    for k in bumped.keys:
        assert s.load(ODE, k).attrs["multisinter_model"] == model_version()
    # identical numbers: the ODE did not change, only its revision
    np.testing.assert_array_equal(
        s.load(ODE, bumped.keys[0])["relative_density"].values, before[0]["relative_density"].values
    )


def test_results_from_before_model_versions_are_stale(tmp_path):
    res = run_sweep(ODE, CHEAP[:1], tmp_path, progress=False)
    p = Store(tmp_path).path(ODE, res.keys[0])
    with netCDF4.Dataset(p, "a") as nc:
        nc.delncattr("multisinter_model")
    assert Store(tmp_path).status(ODE, res.keys[0]) == "stale"


def test_pipeline_steps_recompute_stale_results_and_the_report_counts_them(tmp_path, monkeypatch):
    s = Store(tmp_path)
    calls = []

    def compute():
        calls.append(1)
        return xr.Dataset({"y": ("time", np.arange(3.0))}, coords={"time": [0.0, 1.0, 2.0]})

    counts = {}
    _, k1, cached = stored(s, "table", "step", {"a": 1}, compute, stale=counts)
    assert not cached and counts == {}
    _, k2, cached = stored(s, "table", "step", {"a": 1}, compute, stale=counts)
    assert cached and k2 == k1 and len(calls) == 1
    monkeypatch.setattr(versions, "MODEL_REVISION", versions.MODEL_REVISION + 1)
    _, k3, cached = stored(s, "table", "step", {"a": 1}, compute, stale=counts)
    assert not cached and k3 != k1 and len(calls) == 2 and counts == {"table": 1}
    assert not s.path("table", k1).exists()
    text = "\n".join(store_lines(tmp_path, {"model": model_version(), "stale": counts}))
    assert "recomputed by the run: **1** (table: 1)" in text and "| table | 1 | 0 | 0 | 0 |" in text


# ------------------------------------------------------------------------------------------------
# 2. sweep datasets for analysis
# ------------------------------------------------------------------------------------------------
def _synthetic(tmp_path):
    """Three runs with separate time axes (different lengths, different times) and a string
    parameter, written as a store would."""
    s = Store(tmp_path)
    runs = {}
    for control, pressure, n in [("free", 0.0, 5), ("die", 30e6, 8), ("die", 5e6, 3)]:
        params = {
            "control": control,
            "pressure": pressure,
            "seed": 0,
            "material": {"preset": "NiAl"},
        }
        t = np.cumsum(np.linspace(1.0, 2.0, n)) * (1 + pressure / 1e8)  # a time axis of its own
        ds = xr.Dataset(
            {
                "relative_density": ("time", 0.6 + 0.01 * np.arange(n), {"units": "1"}),
                "stress": (("time", "i", "j"), np.ones((n, 3, 3)) * pressure),
                "stage": ("time", np.array(["sintering"] * n)),
            },
            coords={"time": ("time", t, {"units": "s"}), "i": [0, 1, 2], "j": [0, 1, 2]},
            attrs={
                "pressure": pressure,
                "stage_names": "sintering",
                "stage_boundaries": f"0 {t[-1]:.17g}",
            },
        )
        k = task_key("synthetic", params)
        s.write("synthetic", k, ds, "synthetic", params)
        runs[k] = (params, ds)
    return s, runs


def test_sweep_dataset_layout_without_padding_or_warnings(tmp_path):
    s, runs = _synthetic(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no FutureWarning about join/compat/coords defaults
        with s.open_mfdataset("synthetic") as ds:
            assert dict(ds.sizes) == {"task": 3, "record": 8, "i": 3, "j": 3}
            assert ds["time"].dims == ("task", "record") and "time" not in ds.dims
            assert ds["control"].dims == ("task",) and ds["material.preset"].dims == ("task",)
            assert ds["pressure"].dims == (
                "task",
            )  # a parameter (the datasets have it as an attribute only)
            for k, (params, one) in runs.items():
                r = ds.sel(task=k)
                n = int(r["n_records"])
                assert n == one.sizes["time"]
                np.testing.assert_array_equal(
                    r["time"].values[:n], one["time"].values
                )  # its own times
                np.testing.assert_array_equal(
                    r["relative_density"].values[:n], one["relative_density"].values
                )
                assert not np.isnan(r["relative_density"].values[:n]).any()  # no alignment padding
                assert str(r["control"].values) == params["control"]
                # the accessor works on one run of the sweep dataset
                back = ds.sinter.run(k)
                assert back["relative_density"].dims == ("time",) and back.sizes["time"] == n
                np.testing.assert_allclose(
                    back.sinter.density.values, one["relative_density"].values
                )
                assert back.sinter.stage("sintering").sizes["time"] == n
            g = ds["relative_density"].isel(record=0).groupby("control").mean()
            assert sorted(g["control"].values) == ["die", "free"]
            die = ds.where(ds.control == "die", drop=True)
            assert die.sizes["task"] == 2


def test_a_parameter_named_like_a_variable(tmp_path):
    s = Store(tmp_path)
    params = {"temperature": 1673.15}
    ds = xr.Dataset({"temperature": ("time", [1.0, 2.0])}, coords={"time": [0.0, 1.0]})
    s.write("k", task_key("t", params), ds, "t", params)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with s.open_mfdataset("k") as m:
            assert float(m["task_temperature"][0]) == 1673.15 and m["temperature"].dims == (
                "task",
                "record",
            )


def test_docs_example_of_a_real_sweep_raises_no_warning(tmp_path):
    res = run_sweep(ODE, CHEAP, tmp_path, progress=False)
    readme = (ROOT / "docs" / "workflows.md").read_text()
    assert (
        'xr.open_mfdataset("DIR/tasks/rve/*.nc", preprocess=store.as_run, **store.MF_OPTIONS)'
        in readme
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with (
            xr.open_mfdataset(
                str(tmp_path / "tasks" / ODE / "*.nc"), preprocess=as_run, **MF_OPTIONS
            ) as a,
            res.open_mfdataset() as b,
        ):
            assert a.sizes["task"] == b.sizes["task"] == 3
            assert b.sizes["record"] == max(ds.sizes["time"] for ds in res.datasets())
            assert sorted(map(float, b["protocol.pressure"].values)) == [5e6, 30e6, 30e6]
            assert sorted(map(float, b["protocol.hold"].values)) == [600.0, 600.0, 1800.0]
            for k, one in zip(res.keys, res.datasets()):
                run = b.sinter.run(k)
                np.testing.assert_array_equal(run["time"].values, one["time"].values)
                assert float(run.sinter.stage("sintering").sinter.density[-1]) == float(
                    one.sinter.stage("sintering").sinter.density[-1]
                )
                np.testing.assert_array_equal(
                    a["relative_density"].sel(task=k).values,
                    b["relative_density"].sel(task=k).values,
                )


# ------------------------------------------------------------------------------------------------
# 4. logging
# ------------------------------------------------------------------------------------------------
SWEEP_TOML = """
[workflow]
kind = "sweep"
name = "ode sweep"
[sweep]
task = "olevsky_closed_die"
[sweep.fixed]
n_output = 4
[sweep.grid]
fill_density = [0.55, 0.6]
[cluster]
retries = 1
"""


def test_a_failing_task_leaves_its_traceback_in_run_log(tmp_path, monkeypatch):
    src = tmp_path / "sweep.toml"
    src.write_text(SWEEP_TOML)
    wf = load_workflow(src)
    import multisinter.workflows.sweep as sw

    real = sw.execute

    def flaky(ref, params):
        if params["fill_density"] == 0.55:
            raise FloatingPointError("the die ran out of powder")
        return real(ref, params)

    monkeypatch.setattr(sw, "execute", flaky)
    out = tmp_path / "run"
    res = run_workflow_sweep(wf, out, client=False, progress=False)
    assert len(res.failed) == 1 and len(res.computed) == 1
    log = (out / "run.log").read_text()
    assert "attempt 1 of 2 failed (FloatingPointError: the die ran out of powder); retrying" in log
    assert "failed after 2 attempt(s)" in log and "Traceback (most recent call last)" in log
    assert 'raise FloatingPointError("the die ran out of powder")' in log
    assert "1 computed, 0 already done, 1 failed" in log  # the summary
    err = Store(out).errors(res.kind)
    assert len(err) == 1 and "the die ran out of powder" in err[0]["traceback"]
    # the handler is gone after the run, a second run appends
    assert not any(isinstance(h, logging.FileHandler) for h in get_logger().handlers)
    run_workflow_sweep(wf, out, client=False, progress=False)
    assert (out / "run.log").read_text().startswith(log)


def test_run_log_keeps_dask_warnings_not_its_chatter(tmp_path):
    with run_log(tmp_path) as path:
        logging.getLogger("distributed.nanny").warning("worker process 1234 was killed by signal 9")
        logging.getLogger("distributed.scheduler").info("receive client connection")
        get_logger("pipeline").info("stage one")
        get_logger("pipeline").debug("details")
    logging.getLogger("distributed.nanny").warning("after the run")
    text = Path(path).read_text()
    assert "WARNING distributed.nanny: worker process 1234 was killed by signal 9" in text
    assert "INFO multisinter.pipeline: stage one" in text
    assert (
        "receive client connection" not in text
        and "details" not in text
        and "after the run" not in text
    )


def test_dask_client_keeps_warnings_and_points_at_the_dashboard_extra():
    import inspect

    import multisinter.workflows.sweep as sw

    src = inspect.getsource(sw.dask_client)
    assert "silence_logs=logging.WARNING" in src and 'pip install -e ".[dashboard]"' in src
    assert "print(" not in inspect.getsource(sw) and "print(" not in inspect.getsource(
        __import__("multisinter.workflows.pipeline", fromlist=["x"])
    )


def test_every_subcommand_takes_log_level(tmp_path, capsys):
    parser = cli.build_parser()
    for name in cli.COMMANDS:
        argv = {
            "run": ["run", "s.toml", "-o", "o.nc"],
            "report": ["report", "d"],
            "check": ["check", "s.toml"],
        }.get(name, [name, "w.toml", "-o", "d"])
        assert parser.parse_args(argv + ["--log-level", "debug"]).log_level == "DEBUG"
        assert parser.parse_args(argv).log_level == "INFO"
    with pytest.raises(SystemExit):
        parser.parse_args(["report", "d", "--log-level", "loud"])
    assert "--log-level" in capsys.readouterr().err


def test_log_options_before_or_after_the_subcommand():
    """``--log-level`` (any case), ``-v`` and ``-q`` work before and after the subcommand's name;
    one given after it wins, each -v/-q moves one level, held within DEBUG..CRITICAL."""
    parser = cli.build_parser()
    for argv, level in [
        (["--log-level", "debug", "report", "d"], "DEBUG"),
        (["report", "d", "--log-level", "Error"], "ERROR"),
        (["--log-level", "ERROR", "report", "d"], "ERROR"),
        (["--log-level", "DEBUG", "report", "d", "--log-level", "warning"], "WARNING"),
        (["-v", "report", "d"], "DEBUG"),
        (["report", "d", "-qq"], "ERROR"),
        (["--log-level", "warning", "report", "d", "-v"], "INFO"),
        (["-qqqqqq", "report", "d"], "CRITICAL"),
        (["-vvv", "report", "d"], "DEBUG"),
        (["report", "d"], "INFO"),
    ]:
        assert cli.log_level(parser.parse_args(argv)) == level, argv


# ------------------------------------------------------------------------------------------------
# 3. packaging
# ------------------------------------------------------------------------------------------------
def test_packaging_claims_what_it_does():
    pp = tomllib.loads((ROOT / "pyproject.toml").read_text())
    proj = pp["project"]
    assert proj["requires-python"] == ">=3.11"  # tomllib without a fallback
    assert "Python ≥ 3.11" in (ROOT / "README.md").read_text()
    extras = proj["optional-dependencies"]
    assert any(r.startswith("bokeh") for r in extras["dashboard"])
    assert any(r.startswith("dask-jobqueue") for r in extras["jobqueue"])
    setup = pp["tool"]["setuptools"]
    # one namespace: every installed package is multisinter or below it, from its folder
    assert all(p == "multisinter" or p.startswith("multisinter.") for p in setup["packages"])
    folder = setup["package-dir"]
    assert all((ROOT / folder[p] / "__init__.py").is_file() for p in setup["packages"])
    data = setup.get("package-data", {})
    for pkg, patterns in data.items():  # every declared data pattern matches a file
        for pat in patterns:
            assert list((ROOT / folder[pkg]).glob(pat)), f"{pkg}: {pat} matches nothing"
    lic = (ROOT / "LICENSE").read_text()
    assert (
        lic.startswith("MIT License")
        and "multisinter developers" in lic
        and proj["license"]["text"] == "MIT"
    )
    yaml = pytest.importorskip("yaml")  # PyYAML: not a dependency
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert (
        cff["cff-version"].startswith("1.2")
        and cff["version"] == proj["version"]
        and cff["license"] == "MIT"
    )
    ref = cff["references"][0]
    assert ref["doi"] == "10.1007/s10035-016-0699-9" and ref["journal"] == "Granular Matter"
    assert ref["authors"][0]["family-names"] == "Nosewicz" and ref["year"] == 2017
    assert json.dumps(st.MF_OPTIONS)  # plain data


def test_multiscale_run_recomputes_every_stage_of_another_model_revision(tmp_path, monkeypatch):
    """The Olevsky workflow on a 2x2 mesh (table, reference ODE, FE die): an unchanged revision
    reuses all three results, another recomputes all three and the manifest and report count
    them."""
    from multisinter.workflows.pipeline import run_multiscale

    src = ROOT / "workflows" / "scenes" / "multiscale_nial_30MPa_olevsky.toml"
    over = {"fem": {"nr": 2, "nz": 2, "rtol": 1e-3, "dt_max_fraction": 0.25}}
    out = tmp_path / "run"
    m1 = run_multiscale(src, out, overrides=over, report=False, quiet=True)
    assert m1["stages"] == {"table": "computed", "fem": "computed"} and m1["stale"] == {}
    m2 = run_multiscale(src, out, overrides=over, report=False, quiet=True)
    assert m2["stages"] == {"table": "reused", "fem": "reused"} and m2["stale"] == {}
    monkeypatch.setattr(versions, "MODEL_REVISION", versions.MODEL_REVISION + 1)
    m3 = run_multiscale(src, out, overrides=over, report=True, quiet=True)
    assert m3["stages"] == {"table": "computed", "fem": "computed"}
    assert m3["stale"] == {"table": 1, "reference": 1, "fem": 1} and m3["model"] == model_version()
    assert all(c["stale"] == 0 and c["valid"] == 1 for c in Store(out).summary().values())
    index = (out / m3["report"]).read_text()
    assert "recomputed by the run: **3**" in index and model_version() in index
    log = (out / "run.log").read_text()
    assert (
        log.count("multiscale workflow") == 3
        and "is stale (another model version): recomputing" in log
    )


def test_run_log_of_a_sweep_on_a_local_cluster(tmp_path):
    """A local cluster resets the level of every stream handler of the ``distributed`` logger while
    it runs (distributed.utils.silence_logging_cmgr): the run's own INFO lines must survive it."""
    src = tmp_path / "sweep.toml"
    src.write_text(SWEEP_TOML)
    out = tmp_path / "run"
    res = run_workflow_sweep(load_workflow(src), out, n_workers=1, progress=False)
    assert res.ok and len(res.computed) == 2
    log = (out / "run.log").read_text()
    assert "dask: local cluster of 1 worker processes" in log
    assert "olevsky_closed_die: 2 tasks, 0 already done, 2 to compute" in log
    assert "2 computed, 0 already done, 0 failed" in log


def test_cli_sweep_prints_its_summary_once_and_logs_the_rest(tmp_path, capsys):
    src = tmp_path / "sweep.toml"
    src.write_text(SWEEP_TOML)
    out = tmp_path / "run"
    assert cli.main(["sweep", str(src), "-o", str(out), "--workers", "1", "--no-progress"]) == 0
    cap = capsys.readouterr()
    assert cap.out.count("2 tasks, 2 computed") == 1 and "2 tasks, 2 computed" not in cap.err
    assert "2 to compute" in cap.err and "print" not in cap.err  # the log on stderr at INFO
    assert cap.out.count("2 tasks, 2 computed") == 1
    assert "2 tasks, 2 computed" in (out / "run.log").read_text()  # the summary is in the log too
    assert (
        cli.main(
            [
                "sweep",
                str(src),
                "-o",
                str(out),
                "--workers",
                "1",
                "--no-progress",
                "--log-level",
                "WARNING",
            ]
        )
        == 0
    )
    cap = capsys.readouterr()
    assert cap.err == "" and "2 already done" in cap.out
