"""Issue 15, CLI parity: ``multisinter check``, ``run --checkpoint/--resume``, ``fem`` and ``fe2``.

Every refused input is exit status 2 with the file, ``section.key`` or option named, before any
work and with nothing written (the folder's tree is compared before and after). The runs are the
smallest that exercise each path (one numba thread): a 50-particle hot-pressing scene in a 70 um
die, a 2x2 FE mesh with the Olevsky law, a 1x1 FE mesh on a 60-particle FE^2 RVE.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from multisinter.workflows import cli
from multisinter.workflows.workflow import load_workflow

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "workflows" / "scenes"
CAL = ROOT / "workflows" / "calibrations" / "calibration_nial.toml"


def _tree(folder: Path):
    return sorted((str(p.relative_to(folder)), p.is_dir()) for p in folder.rglob("*"))


def _main(argv, capsys):
    """``(exit status, stdout, stderr)`` of ``multisinter ARGV`` in this process."""
    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as e:  # argparse: usage errors
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


# ------------------------------------------------------------------------------------------------
# check
# ------------------------------------------------------------------------------------------------
def test_check_prints_the_resolved_scene_and_writes_nothing(tmp_path, capsys, monkeypatch):
    from multisinter.dem.material import get_material
    from multisinter.workflows.scenefile import load_scene

    monkeypatch.chdir(tmp_path)
    scene = tmp_path / "hp.toml"
    scene.write_text((SCENES / "hot_pressing_hertz_30MPa.toml").read_text())
    before = _tree(tmp_path)
    rc, out, err = _main(
        ["check", scene, "--set", "scene.n_particles=300", "--set", "material.dH_gb=150e3"], capsys
    )
    assert rc == 0, err
    assert _tree(tmp_path) == before  # nothing written
    res = json.loads(out)
    assert (
        res["type"] == "scene"
        and res["kind"] == "hot_pressing"
        and res["function"] == "multisinter.dem.scenes.hot_pressing"
    )
    assert res["config"]["scene"]["n_particles"] == 300
    # the material resolved: the override, and every other field the preset's (exact: copied values)
    m = get_material()
    assert res["material"]["dH_gb"] == 150e3 and res["material"]["melting_point"] == m.melting_point
    # the keyword arguments of dem.scenes.hot_pressing are those load_scene builds (the same loader)
    ref = load_scene(scene, {"scene": {"n_particles": 300}, "material": {"dH_gb": 150e3}})
    kw = res["kwargs"]
    assert set(kw) == set(ref.kwargs)
    stages = ref.kwargs["schedule"].stages
    assert [s["name"] for s in kw["schedule"]["stages"]] == [s.name for s in stages]
    assert [s["duration"] for s in kw["schedule"]["stages"]] == [s.duration for s in stages]
    assert res["packing"]["kwargs"]["n_particles"] == 300
    assert res["contact"]["friction"] == m.friction  # resolved from the material


def test_check_workflow_and_calibration_files(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, err = _main(
        ["check", SCENES / "multiscale_nial_30MPa_olevsky.toml", "--set", "fem.nr=3"], capsys
    )
    assert rc == 0, err
    res = json.loads(out)
    assert res["type"] == "workflow" and res["kind"] == "multiscale"
    assert res["fem"]["config"]["nr"] == 3 and res["fem"]["config"]["wall_friction"] == 0.3
    assert res["homogenization"]["material"] == "olevsky"
    assert (
        res["homogenization"]["olevsky"]["eta0_ref_Pa_s"] == 2.0e10
    )  # the file's, resolved by the law
    assert [s["name"] for s in res["schedule"]["stages"]] == [
        "loading",
        "heating",
        "sintering",
        "cooling",
        "unloading",
    ]
    rc, out, err = _main(["check", SCENES / "sweep_two_particle_sintering.toml"], capsys)
    assert rc == 0 and json.loads(out)["n_tasks"] == 6  # 3 temperatures x 2 radii
    rc, out, err = _main(["check", CAL, "--set", "calibration.n_grid=5"], capsys)
    assert rc == 0, err
    res = json.loads(out)
    assert res["type"] == "calibration" and res["n_grid"] == 5 and res["parameter"] == "dH_gb"
    assert _tree(tmp_path) == []


# (command, its extra arguments, file content): each refused by check exactly as by the command
BAD = [
    ("run", '[scene]\nkind = "two_particle"\nradius = -1e-6\n'),
    ("run", '[scene]\nkind = "two_particl"\n'),
    ("run", '[scene]\nkind = "die"\n[packing]\nsed = 1\n'),
    ("run", '[scene]\nkind = "hot_pressing"\n[protocol]\nT_sinter_C = 1700\n'),
    ("run", '[scene]\nkind = "die"\n[numerics]\nsafety = 0.2\nsafety = 0.3\n'),
    ("run", '[scene]\nkind = "die"\nn_particles = "300"\n'),
    ("run", '[scene]\nkind = "two_particle"\n[material]\npoisson_ratio = 0.5\n'),
    ("run", '[scene]\nkind = "two_particle"\nradius = [1\n'),
    ("multiscale", '[workflow]\nkind = "multiscale"\n[fem]\nnr = 0\n'),
    ("multiscale", '[workflow]\nkind = "multiscale"\n[fem]\nwall_fricton = 0.3\n'),
    ("multiscale", '[workflow]\nkind = "multiscale"\n[cluster]\nscheduler = "missing.json"\n'),
    (
        "sweep",
        '[workflow]\nkind = "sweep"\n[sweep]\ntask = "two_particle_sintering"\n[sweep.grid]\n'
        "temperature = [1000.0, 900.0]\n",
    ),
    ("calibrate", "[calibration]\nbounds = [200e3, 130e3]\n"),
    ("calibrate", "[calibration]\nn_gird = 3\n"),
]


@pytest.mark.parametrize("command, text", BAD, ids=[f"{c}-{i}" for i, (c, _) in enumerate(BAD)])
def test_check_refuses_a_bad_file_as_the_command_does(tmp_path, capsys, monkeypatch, command, text):
    monkeypatch.chdir(tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    out = tmp_path / ("out.nc" if command == "run" else "out")
    before = _tree(tmp_path)
    rc_cmd, _, err_cmd = _main([command, bad, "-o", out], capsys)
    rc, stdout, err = _main(["check", bad], capsys)
    assert rc == rc_cmd == 2, (err, err_cmd)
    assert err == err_cmd and "bad.toml" in err and "Traceback" not in err
    assert stdout == ""
    assert _tree(tmp_path) == before  # neither wrote anything


def test_check_file_type_errors(tmp_path, capsys):
    before = _tree(tmp_path)
    # a missing file: its type is unknown, so the message says what it could have been; with --as
    # the type's loader reads it, word for word as the command
    rc, _, err = _main(["check", tmp_path / "none.toml"], capsys)
    assert rc == 2 and "no such scene, workflow or calibration file" in err
    rc, _, err = _main(["check", tmp_path / "none.toml", "--as", "scene"], capsys)
    rc_run, _, err_run = _main(["run", tmp_path / "none.toml", "-o", tmp_path / "o.nc"], capsys)
    assert rc == rc_run == 2 and err == err_run
    f = tmp_path / "x.toml"
    f.write_text('[material]\npreset = "NiAl"\n')
    rc, _, err = _main(["check", f], capsys)
    assert rc == 2 and "no [scene], [workflow] or [calibration] table" in err and "--as" in err
    f.write_text('[scene]\nkind = "die"\n[workflow]\nkind = "sweep"\n')
    rc, _, err = _main(["check", f], capsys)
    assert rc == 2 and "[scene] and [workflow]" in err
    rc, _, err = _main(
        ["check", SCENES / "two_particle_hertz.toml", "--set", "scene.radus=1e-5"], capsys
    )
    assert rc == 2 and "did you mean scene.radius" in err
    f.unlink()
    assert _tree(tmp_path) == before


# ------------------------------------------------------------------------------------------------
# run --checkpoint / --resume
# ------------------------------------------------------------------------------------------------
HP = SCENES / "hot_pressing_hertz_30MPa.toml"
# 60 particles in a 100 um die (the largest particle must stay below a quarter of the die radius),
# a 1 min hold, 2 records per stage (10 in all), a larger inertia number: ~15 s on one thread
HP_SET = [
    "--set",
    "scene.n_particles=60",
    "--set",
    "scene.die_diameter=100e-6",
    "--set",
    "protocol.hold=60.0",
    "--set",
    "numerics.n_output=2",
    "--set",
    "numerics.min_steps_per_stage=500",
    "--set",
    "numerics.inertia_target=3e-3",
]
HP_ARGS = ["--threads", "1", "--no-progress", "--no-plot", "--no-table"]


def _same_dataset(a: xr.Dataset, b: xr.Dataset, skip_attrs=("wall_time",)):
    """Bit for bit: every variable and coordinate (NaN where the other has NaN), every attribute
    but the wall-clock time."""
    assert set(a.variables) == set(b.variables)
    for v in a.variables:
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)
    keys = (set(a.attrs) | set(b.attrs)) - set(skip_attrs)
    differ = [
        k
        for k in keys
        if k not in a.attrs
        or k not in b.attrs
        or not np.array_equal(np.asarray(a.attrs[k]), np.asarray(b.attrs[k]))
    ]
    assert not differ, {k: (a.attrs.get(k), b.attrs.get(k)) for k in differ}


def test_run_checkpoint_and_resume_give_the_straight_run(tmp_path, capsys, monkeypatch):
    from multisinter.dem import scenes

    straight = tmp_path / "straight" / "hp.nc"
    rc, out, err = _main(["run", HP, "-o", straight, *HP_ARGS, *HP_SET], capsys)
    assert rc == 0, err
    # an interruption after 4 of the 10 records, as Ctrl-C would come (the checkpoint is written
    # at records 3 and 4 with --checkpoint-every 3; dem.scenes.hot_pressing's stop_after_records)
    orig = scenes.hot_pressing

    def interrupted(*a, **k):
        orig(*a, stop_after_records=4, **k)
        raise KeyboardInterrupt

    monkeypatch.setattr(scenes, "hot_pressing", interrupted)
    run = tmp_path / "run"
    res = run / "hp.nc"
    rc, out, err = _main(
        ["run", HP, "-o", res, *HP_ARGS, *HP_SET, "--checkpoint", "--checkpoint-every", "3"], capsys
    )
    monkeypatch.undo()
    ck, tag = run / "hp.checkpoint.nc", run / "hp.checkpoint.json"
    assert rc == 130 and f"the checkpoint {ck} is kept" in err
    assert ck.is_file() and tag.is_file() and not res.exists()
    with xr.open_dataset(ck) as c:
        assert int(c.attrs["scene_k_rec"]) == 4
    assert json.loads(tag.read_text())["scene_config"]["scene"]["n_particles"] == 60

    # refused before any work (exit 2), the folder unchanged
    before = _tree(tmp_path)
    for extra, fragment in (
        ([], f"--checkpoint {ck}: exists (a run that was interrupted): give --resume"),
        (["--checkpoint"], "give --resume to continue"),
        (
            ["--resume", "--set", "protocol.hold=61.0"],
            "was written for another scene (differs in protocol.hold)",
        ),
        (
            ["--resume", "--checkpoint", tmp_path / "none.nc"],
            f"there is no checkpoint {tmp_path / 'none.nc'}",
        ),
        (["--checkpoint-every", "2"], "--checkpoint-every 2: needs --checkpoint"),
    ):
        if not extra or extra[0] == "--checkpoint-every":
            extra = extra if extra else ["--checkpoint", ck]
        rc, _, err = _main(["run", HP, "-o", res, *HP_ARGS, *HP_SET, *extra], capsys)
        assert rc == 2 and fragment in err and "Traceback" not in err, (extra, err)
    rc, _, err = _main(
        ["run", SCENES / "die_hertz_30MPa.toml", "-o", tmp_path / "die.nc", "--checkpoint"], capsys
    )
    assert (
        rc == 2 and "--checkpoint: a die scene has no checkpoints; only hot_pressing scenes" in err
    )
    assert _tree(tmp_path) == before

    # resumed: the same dataset as the straight run, bit for bit; the checkpoint is gone
    seen = []

    def spy(*a, **k):  # the scene function starts from the checkpoint
        seen.append((k["checkpoint"], os.path.isfile(k["checkpoint"])))
        return orig(*a, **k)

    monkeypatch.setattr(scenes, "hot_pressing", spy)
    rc, out, err = _main(["run", HP, "-o", res, *HP_ARGS, *HP_SET, "--resume"], capsys)
    monkeypatch.undo()
    assert rc == 0, err
    assert seen == [(str(ck), True)]
    assert f"(checkpoint {ck} removed)" in out and not ck.exists() and not tag.exists()
    with xr.open_dataset(straight) as a, xr.open_dataset(res) as b:
        assert a.sizes["time"] == 10
        _same_dataset(a.load(), b.load())


# ------------------------------------------------------------------------------------------------
# fem
# ------------------------------------------------------------------------------------------------
OLEVSKY = SCENES / "multiscale_nial_30MPa_olevsky.toml"
# a 2x2 mesh and loose time-step control: the FE stage in seconds (tests/test_workflows_pipeline.py)
TINY_FEM = {"nr": 2, "nz": 2, "rtol": 1e-3, "dt_max_fraction": 0.25}
FEM_SET = [x for k, v in TINY_FEM.items() for x in ("--set", f"fem.{k}={v}")]


@pytest.fixture(scope="module")
def olevsky_run(tmp_path_factory):
    """The multiscale pipeline on the Olevsky workflow with the tiny mesh: (folder, manifest)."""
    from multisinter.workflows.pipeline import run_multiscale

    folder = tmp_path_factory.mktemp("ms")
    return folder, run_multiscale(
        OLEVSKY, folder, overrides={"fem": TINY_FEM}, report=False, quiet=True
    )


def test_fem_alone_gives_the_pipeline_s_fe_result(tmp_path, capsys, olevsky_run):
    ms, man = olevsky_run
    out = tmp_path / "fem"
    rc, stdout, err = _main(["fem", OLEVSKY, "-o", out, *FEM_SET], capsys)
    assert rc == 0, err
    for f in ("fem/die.nc", "fem/vtu/die.pvd", "fem/die.xdmf", "run.log"):
        assert (out / f).is_file(), f
    # the same function on the same inputs: the same stored key and the same numbers, bit for bit
    with xr.open_dataset(ms / man["fem"]) as a, xr.open_dataset(out / "fem" / "die.nc") as b:
        a, b = a.load(), b.load()
    assert a.attrs["multisinter_key"] == b.attrs["multisinter_key"]
    # attributes too, but the clock times and the folder of the last-good state (each run its own)
    _same_dataset(a, b, skip_attrs=("wall_time_s", "multisinter_created", "fem_last_good_path"))
    hold = float(b.sinter.stage("sintering").sinter.density[-1])
    assert (
        f"mean relative density {hold:.4f} at the end of the hold" in stdout
        and "computed" in stdout
    )
    assert "FE die model" in (out / "run.log").read_text()
    # a second run reuses the stored result
    rc, stdout, err = _main(["fem", OLEVSKY, "-o", out, *FEM_SET, "--set", "fem.vtu=false"], capsys)
    assert rc == 0 and "(olevsky, reused)" in stdout


def test_fem_refuses_bad_input_before_work(tmp_path, capsys):
    table_wf = SCENES / "multiscale_nial_30MPa.toml"
    bad = tmp_path / "bad.nc"
    bad.write_text("not netCDF")
    notab = tmp_path / "notab.nc"
    xr.Dataset({"x": ("a", [1.0])}).to_netcdf(notab)
    sweep = SCENES / "sweep_two_particle_sintering.toml"
    before = _tree(tmp_path)
    for argv, fragment in (
        ([OLEVSKY, "--set", "fem.nr=0"], "fem.nr"),
        ([OLEVSKY, "--set", "fem.wall_fricton=0.1"], "did you mean fem.wall_friction"),
        (
            [OLEVSKY, "--table", notab],
            "--table " + str(notab) + ": the workflow's homogenization.material is 'olevsky'",
        ),
        ([table_wf], "homogenization.material is 'table': give --table PATH"),
        (
            [table_wf, "--table", tmp_path / "none.nc"],
            f"--table {tmp_path / 'none.nc'}: no such file",
        ),
        ([table_wf, "--table", bad], "cannot read a netCDF file"),
        ([table_wf, "--table", notab], "is not a constitutive table (it lacks relative_density"),
        ([sweep], "workflow.kind is 'sweep'; 'multisinter fem' runs"),
    ):
        rc, _, err = _main(["fem", *argv, "-o", tmp_path / "out"], capsys)
        assert rc == 2 and fragment in err and "Traceback" not in err, (argv, err)
    assert _tree(tmp_path) == before


def _table_of(olevsky_table: Path, out: Path, fill=0.60) -> Path:
    """A constitutive table in the layout of the identified ones (a compaction curve on its own
    densities) made of the pipeline's tabulated Olevsky law, written to ``out``."""
    t = xr.load_dataset(olevsky_table)
    rho = t["relative_density"].values
    above = rho > fill
    tab = t.drop_vars(["compaction_axial_stress", "lateral_stress_ratio"])
    tab = tab.assign_coords(compaction_density=("compaction_density", np.r_[fill, rho[above]]))
    tab["compaction_axial_stress"] = (
        "compaction_density",
        np.r_[0.0, t["compaction_axial_stress"].values[above]],
    )
    tab["compaction_lateral_ratio"] = ("compaction_density", np.full(above.sum() + 1, 0.4))
    tab.attrs = {k: v for k, v in tab.attrs.items() if not k.startswith("multisinter")}
    tab.attrs["fill_density"] = fill
    tab.to_netcdf(out)
    return out


def test_fem_with_a_table_is_run_die_of_that_table(tmp_path, capsys, olevsky_run):
    from multisinter import fem
    from multisinter.homogenization.table import TableMaterial
    from multisinter.workflows.workflow import load_workflow

    ms, man = olevsky_run
    table = _table_of(ms / man["table"], tmp_path / "table.nc")
    wf_file = (
        SCENES / "multiscale_nial_30MPa.toml"
    )  # homogenization.material = "table", no fem.fill_density
    out = tmp_path / "run"
    rc, stdout, err = _main(
        [
            "fem",
            wf_file,
            "-o",
            out,
            "--table",
            table,
            *FEM_SET,
            "--set",
            "homogenization.extrapolation=clamp",
        ],
        capsys,
    )
    assert rc == 0, err
    assert "FE die model (table, computed)" in stdout
    # the same as fem.run_die of that table (the FE fill: the table's fill_density), bit for bit
    wf = load_workflow(wf_file, {"fem": TINY_FEM, "homogenization": {"extrapolation": "clamp"}})
    with warnings.catch_warnings():  # clamped evaluations: the command counts them instead
        warnings.simplefilter("ignore")
        ref = fem.run_die(
            TableMaterial(xr.load_dataset(table), extrapolation="clamp"),
            wf.schedule(),
            fem.DieConfig(**wf.fem_config(), fill_density=0.60),
        )
    with xr.open_dataset(out / "fem" / "die.nc") as b:
        b = b.load()
    for v in ("relative_density", "mean_relative_density", "position", "time"):
        np.testing.assert_array_equal(b[v].values, ref[v].values, err_msg=v)


# ------------------------------------------------------------------------------------------------
# fe2
# ------------------------------------------------------------------------------------------------
FE2 = SCENES / "fe2_nial_30MPa.toml"
# one cluster of a 30-particle RVE on a 1x1 mesh, a 0.3 s hold in steps of at most 0.1 s, explicit
# coupling: three steps of a few seconds (tests/test_fe2.py checks the physics on 250 particles)
FE2_SET = [
    "--set",
    "fe2.n_particles=30",
    "--set",
    "fe2.n_clusters=1",
    "--set",
    "protocol.hold=0.3",
    "--set",
    "fe2.dt_max=0.1",
    "--set",
    "fe2.iterations=1",
    "--set",
    "fem.nr=1",
    "--set",
    "fem.nz=1",
    "--no-progress",
]


@pytest.fixture
def one_thread():
    """One numba thread for the RVE runs in this process (the test machine is shared)."""
    import numba

    old = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(old)


def test_fe2_runs_and_resumes_with_the_same_numbers(tmp_path, capsys, one_thread):
    straight = tmp_path / "straight"
    rc, out, err = _main(["fe2", FE2, "-o", straight, *FE2_SET], capsys)
    assert rc == 0, err
    ds = xr.load_dataset(straight / "fe2.nc")
    n = int(ds.attrs["fe2_steps"])
    assert n >= 3 and ds["time"].values[-1] == pytest.approx(0.3, rel=1e-12)
    assert (
        ds["mean_relative_density"].values[-1] > ds["mean_relative_density"].values[0]
    )  # it densified
    assert f"mean relative density {float(ds['mean_relative_density'].values[-1]):.4f}" in out
    assert not (straight / "checkpoint").exists() and (straight / "run.log").is_file()

    # stopped after 1 step (fe2.max_steps): exit 1, no result, the checkpoint kept
    run = tmp_path / "run"
    rc, out, err = _main(["fe2", FE2, "-o", run, *FE2_SET, "--set", "fe2.max_steps=1"], capsys)
    assert rc == 1 and "fe2.max_steps = 1 steps reached" in err and "--resume" in err
    assert (run / "checkpoint" / "manifest.json").is_file() and not (run / "fe2.nc").exists()
    before = _tree(tmp_path)
    for extra, fragment in (
        ([], "holds the checkpoint of an FE^2 run that did not finish"),
        (
            ["--resume", "--set", "fe2.strain_step=0.004"],
            "was written for other inputs (differs in fe2.strain_step)",
        ),
    ):
        rc, _, err = _main(["fe2", FE2, "-o", run, *FE2_SET, *extra], capsys)
        assert rc == 2 and fragment in err and "Traceback" not in err, err
    rc, _, err = _main(["fe2", FE2, "-o", tmp_path / "new", *FE2_SET, "--resume"], capsys)
    assert rc == 2 and f"there is no checkpoint {tmp_path / 'new' / 'checkpoint'}" in err
    assert _tree(tmp_path) == before

    # resumed (fe2.max_steps and [cluster] may differ): the straight run's numbers, bit for bit
    rc, out, err = _main(["fe2", FE2, "-o", run, *FE2_SET, "--resume"], capsys)
    assert rc == 0, err
    assert not (run / "checkpoint").exists()
    # every variable and attribute but the clock and the task and solve counts of this process
    _same_dataset(
        ds, xr.load_dataset(run / "fe2.nc"), skip_attrs=("wall_time_s", "fe2_tasks", "n_solves")
    )


def test_fe2_refuses_bad_input_before_work(tmp_path, capsys):
    before = _tree(tmp_path)
    for extra, fragment in (
        (
            ["--set", "protocol.loading_time=60.0"],
            "protocol.loading_time: is not used by a fe2 workflow",
        ),
        (
            ["--set", "fem.fill_density=0.6"],
            "fem.fill_density: is not used by a fe2 workflow",
        ),
        (["--set", "fe2.n_clusers=2"], "did you mean fe2.n_clusters?"),
        (
            ["--set", "fe2.n_clusters=15"],
            "fe2.n_clusters: must not exceed the quadrature points of the mesh (14 for",
        ),
        (["--set", "fe2.strain_step=0.5"], "fe2.strain_step: must lie in (0, 0.05]"),
        (["--set", "protocol.T_sinter_C=600"], "protocol.T_sinter: must lie in [T_switch"),
        (
            ["--set", 'homogenization.material="olevsky"'],
            "section [homogenization] is not used by a fe2 workflow",
        ),
        (["--workers", "0"], "--workers"),
    ):
        rc, _, err = _main(
            ["fe2", FE2, "-o", tmp_path / "out", "--set", "fem.nr=1", "--set", "fem.nz=1", *extra],
            capsys,
        )
        assert rc == 2 and fragment in err and "Traceback" not in err, (extra, err)
    rc, _, err = _main(["fe2", OLEVSKY, "-o", tmp_path / "out"], capsys)
    assert rc == 2 and "workflow.kind is 'multiscale'; 'multisinter fe2' runs kind = 'fe2'" in err
    # the shipped file: valid, and check prints what run_fe2 would get
    rc, out, err = _main(["check", FE2], capsys)
    res = json.loads(out)
    assert rc == 0 and res["kind"] == "fe2" and res["run_fe2"]["n_clusters"] == 2
    assert [s["name"] for s in res["schedule"]["stages"]] == ["sintering"]
    assert res["schedule"]["stages"][0]["T_start"] == pytest.approx(1673.15, abs=1e-9)
    assert _tree(tmp_path) == before


FE2_FULL = SCENES / "fe2_nial_30MPa_protocol.toml"
# the whole protocol, reduced: one cluster of a 60-particle RVE on a 1x1 mesh, ramps at 3000 K/min
# in coupled steps of at most 100 K, a 3 s hold, explicit coupling, the outside table's runs to
# 0.75:
# about 10 s (tests/test_fe2_protocol.py checks the physics on 250 particles)
FE2_FULL_SET = [
    "--set",
    "fe2.n_particles=60",
    "--set",
    "fe2.n_clusters=1",
    "--set",
    "protocol.hold=3.0",
    "--set",
    "protocol.heating_rate_K_per_min=3000",
    "--set",
    "protocol.cooling_rate_K_per_min=3000",
    "--set",
    "fe2.dT_max=100",
    "--set",
    "fe2.iterations=1",
    "--set",
    "fem.nr=1",
    "--set",
    "fem.nz=1",
    "--no-progress",
]


def test_fe2_whole_protocol_workflow_identifies_its_table_and_reads_one(
    tmp_path, capsys, one_thread
):
    run = tmp_path / "run"
    rc, out, err = _main(
        [
            "fe2",
            FE2_FULL,
            "-o",
            run,
            *FE2_FULL_SET,
            "--set",
            "fe2.table_final_density=0.75",
            "--workers",
            "1",
        ],
        capsys,
    )
    assert rc == 0, err
    ds, tab = xr.load_dataset(run / "fe2.nc"), xr.load_dataset(run / "outside_table.nc")
    sched = load_workflow(
        FE2_FULL,
        {
            "protocol": {
                "hold": 3.0,
                "heating_rate_K_per_min": 3000.0,
                "cooling_rate_K_per_min": 3000.0,
            }
        },
    ).fe2_schedule()
    assert sched.names == ("loading", "heating", "sintering", "cooling", "unloading")
    assert ds["time"].values[-1] == pytest.approx(sched.duration, rel=1e-12)
    assert set(ds["stage"].values) == set(sched.names)
    # the coupled records: every step of the window and its closing state
    assert int(ds["rve_coupled"].values.sum()) == ds.attrs["fe2_steps"] + 1
    assert "compaction_axial_stress" in tab and float(
        tab["relative_density"].max()
    ) == pytest.approx(0.75, abs=0.02)
    assert (
        f"mean relative density {float(ds['mean_relative_density'].values[-1]):.4f} at the end"
        in out
    )
    assert (run / "density_vs_time.png").stat().st_size > 10_000  # the plot (a PNG of the history)
    # the same table from a file (relative to the workflow file: here an absolute path): the same
    # run, bit for bit
    rc, _, err = _main(
        [
            "fe2",
            FE2_FULL,
            "-o",
            tmp_path / "file",
            *FE2_FULL_SET,
            "--set",
            f'fe2.table="{run / "outside_table.nc"}"',
            "--workers",
            "1",
        ],
        capsys,
    )
    assert rc == 0, err
    _same_dataset(
        ds,
        xr.load_dataset(tmp_path / "file" / "fe2.nc"),
        skip_attrs=("wall_time_s", "fe2_tasks", "n_solves"),
    )
    assert not (tmp_path / "file" / "outside_table.nc").exists()
    # bad input named before work
    for extra, fragment in (
        (
            [
                "--set",
                "fe2.table_final_density=0.8",
                "--set",
                f'fe2.table="{run / "outside_table.nc"}"',
            ],
            "fe2.table_final_density: is an option of fe2.table = 'identify'",
        ),
        (
            ["--set", 'fe2.protocol="hold"'],
            "fe2.table: belongs to the outside table of fe2.protocol = 'full'",
        ),
    ):
        rc, _, err = _main(["fe2", FE2_FULL, "-o", tmp_path / "bad", *FE2_FULL_SET, *extra], capsys)
        assert rc == 2 and fragment in err and "Traceback" not in err, (extra, err)
    rc, _, err = _main(
        [
            "fe2",
            FE2_FULL,
            "-o",
            tmp_path / "missing",
            *FE2_FULL_SET,
            "--set",
            f'fe2.table="{tmp_path / "no_such.nc"}"',
            "--workers",
            "1",
        ],
        capsys,
    )
    assert (
        rc == 2
        and "fe2.table: cannot read the constitutive table" in err
        and "Traceback" not in err
    ), err
    rc, out, _ = _main(["check", FE2_FULL], capsys)
    res = json.loads(out)
    assert rc == 0 and [s["name"] for s in res["schedule"]["stages"]] == list(sched.names)
