"""The store, the dask sweeps (retries, a killed worker, interrupt and resume, corrupt files) and
the multiscale pipeline with its report and command line.

Tasks are cheap real DEM runs (two NiAl spheres sintering, ``inertia_target`` raised or lowered to
set their cost) and the Olevsky closed-die ODE; the FE die model runs on a 2x2 mesh. One numba
thread everywhere (``NUMBA_NUM_THREADS=1``): the test machine is shared. The DEM is deterministic
for one thread, so a result computed again (another worker, another run) is bit-identical: the
tests compare with ``assert_array_equal``.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr
from closed_die_reference import closed_die_density, hot_pressing_stages

from multisinter import workflows  # noqa: F401 - ds.sinter
from multisinter.homogenization.olevsky import olevsky_table
from multisinter.workflows import cli
from multisinter.workflows.pipeline import run_multiscale, run_workflow_sweep
from multisinter.workflows.store import (
    COMPLETE_ATTR,
    Store,
    canonical_json,
    model_version,
    task_key,
)
from multisinter.workflows.sweep import dask_client, run_sweep
from multisinter.workflows.tasks import olevsky_closed_die_task
from multisinter.workflows.workflow import load_workflow

ENV_BEFORE = os.environ.get(
    "NUMBA_NUM_THREADS"
)  # the test process's own setting (None: numba's default)

SCENES = Path(__file__).resolve().parents[1] / "workflows" / "scenes"
# cheap: ~0.05 s per task; slow: ~0.3-0.6 s per task (long enough to kill a worker mid-task)
CHEAP = [{"duration": 600.0, "temperature": 1473.15 + 25.0 * i, "n_output": 6} for i in range(8)]
SLOW = [
    {"duration": 1800.0, "temperature": 1500.0 + 20.0 * i, "n_output": 6, "inertia_target": 1.5e-4}
    for i in range(8)
]
# a 2x2 mesh, loose step control: the FE cost is per step (about 250 solves through the protocol)
TINY_FEM = {"fem": {"nr": 2, "nz": 2, "rtol": 1e-3, "dt_max_fraction": 0.25}}


@pytest.fixture(scope="module")
def client():
    with dask_client(n_workers=2, verbose=False) as c:
        yield c


def _neck(store, kind, key):
    return store.load(kind, key)["neck_radius"].values


# ------------------------------------------------------------------------------------------------
# keys and the store
# ------------------------------------------------------------------------------------------------
def test_task_key_is_sha256_of_canonical_json():
    key = task_key("t", {"b": [1.5, "x"], "a": 1})
    text = '{"model":"%s","params":{"a":1,"b":[1.5,"x"]},"task":"t"}' % model_version()
    assert (
        canonical_json({"task": "t", "params": {"b": [1.5, "x"], "a": 1}, "model": model_version()})
        == text
    )
    assert key == hashlib.sha256(text.encode()).hexdigest()
    # order of keys does not matter; an int and a float are different parameters; numpy == python
    assert task_key("t", {"a": 1, "b": [1.5, "x"]}) == key
    assert task_key("t", {"a": 1.0, "b": [1.5, "x"]}) != key
    assert task_key("t", {"a": np.int64(1), "b": np.array([1.5]).tolist() + ["x"]}) == key
    with pytest.raises(ValueError, match="finite"):
        task_key("t", {"a": float("nan")})


def test_store_write_provenance_and_validation(tmp_path):
    st = Store(tmp_path)
    ds = olevsky_closed_die_task({"pressure": 30e6}, n_output=5)
    params = {"protocol": {"pressure": 30e6}, "n_output": 5}
    key = task_key("ode", params)
    st.write("ode", key, ds, "ode", params)
    back = st.load("ode", key)
    np.testing.assert_array_equal(back["relative_density"].values, ds["relative_density"].values)
    a = back.attrs
    assert a["multisinter_task"] == "ode" and a["multisinter_key"] == key and a[COMPLETE_ATTR] == 1
    assert json.loads(a["multisinter_params"]) == params and a["multisinter_version"]
    assert "T" in a["multisinter_created"]
    assert [p.name for p in (tmp_path / "tasks" / "ode").iterdir()] == [f"{key}.nc"]
    with pytest.raises(ValueError, match="not the key"):
        st.write("ode", key, ds, "ode", {"n_output": 6})
    # every way a file can be unusable is detected (each check in a fresh read of the file)
    p = st.path("ode", key)
    good = p.read_bytes()
    p.write_bytes(good[: len(good) // 2])
    assert st.status("ode", key) == "unreadable"
    buf = bytearray(good)
    i = buf.find(ds["relative_density"].values[3:].tobytes())
    assert i > 0
    buf[i + 8] ^= 0x01  # one bit of one density value
    p.write_bytes(bytes(buf))
    assert st.status("ode", key) == "corrupt"
    p.write_bytes(good)
    with netCDF4.Dataset(p, "a") as nc:
        nc.delncattr(COMPLETE_ATTR)
    assert st.status("ode", key) == "incomplete"
    p.write_bytes(good)
    other = task_key("ode", {"x": 1})
    os.replace(p, st.path("ode", other))
    assert st.status("ode", other) == "wrong key" and st.status("ode", key) == "missing"


def test_open_mfdataset_over_a_run_folder(tmp_path):
    res = run_sweep("two_particle_sintering", CHEAP[:3], tmp_path, progress=False)
    assert res.ok and len(res.computed) == 3
    with res.open_mfdataset() as m:
        assert m.sizes["task"] == 3 and list(m["task"].values) == sorted(set(res.keys))
        for k, ds in zip(res.keys, res.datasets()):
            np.testing.assert_array_equal(
                m["neck_radius"].sel(task=k).values, ds["neck_radius"].values
            )
            np.testing.assert_array_equal(m["time"].sel(task=k).values, ds["time"].values)
            assert (
                float(m["temperature"].sel(task=k))
                == dict(zip(res.keys, res.params))[k]["temperature"]
            )
    from multisinter.workflows.store import MF_OPTIONS, as_run

    with xr.open_mfdataset(
        str(tmp_path / "tasks" / "two_particle_sintering" / "*.nc"), preprocess=as_run, **MF_OPTIONS
    ) as m:
        assert m.sizes["task"] == 3


# ------------------------------------------------------------------------------------------------
# failures, interruption, resume
# ------------------------------------------------------------------------------------------------
_FLAKY_COUNT = {}


def flaky(name: str, fail_times: int):
    """Fails the first ``fail_times`` calls for ``name`` (test helper: impure on purpose)."""
    _FLAKY_COUNT[name] = _FLAKY_COUNT.get(name, 0) + 1
    if _FLAKY_COUNT[name] <= fail_times:
        raise RuntimeError(f"transient failure {_FLAKY_COUNT[name]}")
    return xr.Dataset({"calls": ((), _FLAKY_COUNT[name])})


def test_failed_task_is_retried_then_recorded_and_the_rest_goes_on(tmp_path):
    res = run_sweep(
        flaky,
        [{"name": "a", "fail_times": 2}, {"name": "b", "fail_times": 3}],
        tmp_path,
        retries=2,
        progress=False,
    )
    ka, kb = res.keys
    assert res.computed == [ka] and list(res.failed) == [kb]
    assert int(res.store.load(res.kind, ka)["calls"]) == 3  # 2 failures, success at the 3rd attempt
    err = res.store.errors(res.kind)
    assert len(err) == 1 and err[0]["key"] == kb and err[0]["attempts"] == 3
    assert "transient failure 3" in err[0]["traceback"] and err[0]["params"] == {
        "name": "b",
        "fail_times": 3,
    }
    # a real task with an impossible parameter fails the same way; its neighbours complete
    params = CHEAP[:2] + [{"temperature": 10.0}]
    res = run_sweep("two_particle_sintering", params, tmp_path, retries=1, progress=False)
    assert len(res.computed) == 2 and len(res.failed) == 1
    (e,) = res.store.errors("two_particle_sintering")
    assert e["attempts"] == 2 and "protocol.temperature" in e["error"]


def test_interrupt_then_restart_recomputes_only_the_missing(tmp_path):
    full = run_sweep("two_particle_sintering", CHEAP, tmp_path / "full", progress=False)
    seen = []

    def stop_after_three(key, status):
        seen.append(key)
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(
            "two_particle_sintering",
            CHEAP,
            tmp_path / "run",
            progress=False,
            on_result=stop_after_three,
        )
    again = run_sweep("two_particle_sintering", CHEAP, tmp_path / "run", progress=False)
    assert sorted(again.cached) == sorted(seen) and len(again.computed) == len(CHEAP) - 3
    for k in full.keys:
        np.testing.assert_array_equal(
            _neck(again.store, again.kind, k), _neck(full.store, full.kind, k)
        )
    # a third run computes nothing
    third = run_sweep("two_particle_sintering", CHEAP, tmp_path / "run", progress=False)
    assert third.computed == [] and len(third.cached) == len(CHEAP)


def test_truncated_and_corrupt_results_are_recomputed_never_read(tmp_path):
    res = run_sweep("two_particle_sintering", CHEAP[:4], tmp_path, progress=False)
    st, kind = res.store, res.kind
    ref = {k: _neck(st, kind, k) for k in res.keys}
    k0, k1, k2, _ = res.keys
    p = st.path(kind, k0)
    p.write_bytes(p.read_bytes()[:1000])  # truncated
    p = st.path(kind, k1)
    buf = bytearray(p.read_bytes())
    i = buf.find(ref[k1][2:].tobytes())
    buf[i + 3] ^= 0xFF  # a flipped byte in the data
    p.write_bytes(bytes(buf))
    with netCDF4.Dataset(st.path(kind, k2), "a") as nc:  # as if the writer died before the marker
        nc.delncattr(COMPLETE_ATTR)
    (st.folder(kind) / f".{k0}.nc.abc.part").write_bytes(b"half a file")
    again = run_sweep("two_particle_sintering", CHEAP[:4], tmp_path, progress=False)
    assert again.replaced == {k0: "unreadable", k1: "corrupt", k2: "incomplete"}
    assert sorted(again.computed) == sorted([k0, k1, k2]) and len(again.cached) == 1
    for k in res.keys:
        np.testing.assert_array_equal(_neck(st, kind, k), ref[k])
    assert sorted(p.name for p in st.folder(kind).iterdir()) == sorted(f"{k}.nc" for k in res.keys)


# ------------------------------------------------------------------------------------------------
# dask: loopback, worker environment, a killed worker
# ------------------------------------------------------------------------------------------------
def test_local_cluster_listens_on_loopback_with_one_numba_thread(client):
    info = client.scheduler_info()
    assert info["address"].startswith("tcp://127.0.0.1:")
    assert len(info["workers"]) == 2 and all(
        a.startswith("tcp://127.0.0.1:") for a in info["workers"]
    )
    assert set(client.run(lambda: os.environ.get("NUMBA_NUM_THREADS")).values()) == {"1"}
    assert set(client.run(lambda: __import__("numba").get_num_threads()).values()) == {1}
    # ... and not in this process: numba here would refuse to compile anything new
    assert os.environ.get("NUMBA_NUM_THREADS") == ENV_BEFORE
    assert set(w["nthreads"] for w in info["workers"].values()) == {1}


FRESH_WORKER_SCRIPT = """
import numba  # imported by the main module, as the multisinter command does: spawned workers too
from multisinter.workflows.sweep import dask_client
from multisinter.workflows.tasks import run_pinned


def compile_new():
    @numba.njit(cache=False)
    def affine(x):
        return 2 * x + 1
    return affine(20), numba.config.NUMBA_NUM_THREADS, numba.get_num_threads()


if __name__ == "__main__":
    with dask_client(n_workers=1, verbose=False, dashboard=False) as c:
        print("RESULT", c.submit(run_pinned, compile_new, pure=False).result())
"""


def test_a_fresh_worker_compiles_a_new_kernel_after_its_threads_are_pinned(tmp_path):
    """The first kernel a worker compiles (an empty numba cache: a fresh clone's first main job)
    after its task pinned one thread. The worker process imports the parent's main module, and
    with it numba at the parent's thread count (none set here: the cores), before the nanny sets
    ``NUMBA_NUM_THREADS=1``; numba then refused the compilation ("Cannot set NUMBA_NUM_THREADS
    ... once the threads have been launched")."""
    import subprocess
    import sys

    script = tmp_path / "fresh_worker.py"
    script.write_text(FRESH_WORKER_SCRIPT)
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_NUM_THREADS"}
    env["PYTHONPATH"] = os.pathsep.join(
        [str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")]
    )
    r = subprocess.run(
        [sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=300
    )
    assert "RESULT (41, 1, 1)" in r.stdout, r.stdout[-2000:] + r.stderr[-3000:]


def test_killing_a_worker_mid_sweep_loses_nothing_and_duplicates_nothing(tmp_path, client):
    serial = run_sweep("two_particle_sintering", SLOW, tmp_path / "serial", progress=False)
    killed = []

    def kill_one(key, status):
        if killed:
            return
        busy = {w: ts for w, ts in client.processing().items() if ts}
        if busy:
            pids = client.run(os.getpid)
            victim = sorted(busy)[0]
            killed.append((victim, len(busy[victim])))
            os.kill(pids[victim], signal.SIGKILL)

    res = run_sweep(
        "two_particle_sintering",
        SLOW,
        tmp_path / "dask",
        client=client,
        progress=False,
        on_result=kill_one,
    )
    assert killed and killed[0][1] >= 1, "no worker was busy when the first result came back"
    assert res.ok and sorted(res.computed) == sorted(serial.keys)
    names = sorted(p.name for p in res.store.folder(res.kind).iterdir())
    assert names == sorted(f"{k}.nc" for k in serial.keys)  # every key once, nothing else
    for k in serial.keys:
        np.testing.assert_array_equal(
            _neck(res.store, res.kind, k), _neck(serial.store, serial.kind, k)
        )


def test_dask_sweep_resumes_and_records_failures(tmp_path, client):
    params = CHEAP[:3] + [{"temperature": 10.0}]
    res = run_sweep(
        "two_particle_sintering", params, tmp_path, client=client, retries=1, progress=False
    )
    assert len(res.computed) == 3 and len(res.failed) == 1
    (e,) = res.store.errors(res.kind)
    assert e["attempts"] == 2 and "protocol.temperature" in e["traceback"] + e["error"]
    again = run_sweep("two_particle_sintering", params[:3], tmp_path, client=client, progress=False)
    assert again.computed == [] and len(again.cached) == 3


# ------------------------------------------------------------------------------------------------
# the shipped workflows, the pipeline, the report, the command line
# ------------------------------------------------------------------------------------------------
WORKFLOWS = sorted(p.name for p in SCENES.glob("*.toml") if "[workflow]" in p.read_text())


def test_every_shipped_workflow_is_run_here():
    # the table workflows (multiscale_nial_30MPa / _5MPa) are run in test_workflows_table.py, the
    # FE2 workflows (reduced) in test_cli_parity.py
    assert WORKFLOWS == [
        "fe2_nial_30MPa.toml",
        "fe2_nial_30MPa_protocol.toml",
        "multiscale_nial_30MPa.toml",
        "multiscale_nial_30MPa_olevsky.toml",
        "multiscale_nial_5MPa.toml",
        "sweep_two_particle_sintering.toml",
    ]
    for name in WORKFLOWS:
        for line in (SCENES / name).read_text().splitlines():
            s = line.strip()
            if s and not s.startswith("#") and not s.startswith("[") and "=" in s:
                assert "#" in s, f"{name}: key without a comment: {s}"


def test_shipped_sweep_workflow_on_the_local_cluster(tmp_path, client):
    wf = load_workflow(SCENES / "sweep_two_particle_sintering.toml")
    res = run_workflow_sweep(wf, tmp_path, client=client, progress=False)
    assert res.ok and len(res.computed) == 6  # 3 temperatures x 2 radii
    with res.open_mfdataset() as m:
        assert m.sizes["task"] == 6 and (m["n_records"] == m.sizes["record"]).all()
        assert sorted(set(map(float, m["radius"].values))) == [
            5e-6,
            10e-6,
        ]  # the grid as coordinates
        neck = m["neck_radius"].isel(record=-1).values
    # the neck grows faster when hotter (D_eff Arrhenius) and relative to a smaller sphere:
    # every run grew its neck from the initial contact, and the spread is real
    assert np.all(neck > 0) and neck.max() / neck.min() > 1.5
    assert "6 computed" in (tmp_path / "run.log").read_text()


def test_multiscale_frictionless_reproduces_the_closed_die_ode(tmp_path):
    """SPEC 9: a frictionless die with uniform T is homogeneous and must reproduce the closed-die
    history of its material: here the Olevsky ODE written out and integrated independently in
    tests/closed_die_reference.py (SPEC 6's stages, SPEC 8's formulas), over the whole protocol.
    The FE difference is its time integration's: measured max 1.2e-4 at rtol 1e-3 (this run),
    3.2e-5 at rtol 1e-4 (it falls with rtol: no modelling difference left); 5e-4 is 4x the
    measured. The pipeline's stored reference curve (LSODA, rtol 1e-8) differs by 9.8e-8
    (1.3e-9 at rtol 1e-10); 1e-6 is 10x that. Mass is conserved exactly by rho*exp(-e dt)."""
    over = {**TINY_FEM, "fem": {**TINY_FEM["fem"], "wall_friction": 0.0}}
    m = run_multiscale(
        SCENES / "multiscale_nial_30MPa_olevsky.toml",
        tmp_path,
        overrides=over,
        report=False,
        quiet=True,
    )
    die = xr.open_dataset(tmp_path / m["fem"]).load()
    ode = xr.open_dataset(tmp_path / m["reference"]).load()
    # the workflow's protocol: 30 MPa, 1400 degC, hold 1800 s, 60 s ramps, 20 K/min
    stages = hot_pressing_stages(30e6, hold=1800.0)
    ref = closed_die_density(stages, die.time.values, fill=0.60)
    err = np.abs(die["mean_relative_density"].values - ref).max()
    assert err < 5e-4, err
    end = die.sinter.stage("sintering").sinter.density[-1]
    i_end = np.flatnonzero(die.stage.values == "sintering")[-1]
    assert abs(float(end) - ref[i_end]) < 5e-4
    ref_ode = closed_die_density(stages, ode.time.values, fill=0.60)
    assert np.abs(ode["relative_density"].values - ref_ode).max() < 1e-6
    mass = die["mass"].values
    assert np.max(np.abs(mass / mass[0] - 1)) < 1e-10
    r = die["relative_density"].isel(time=-1).values
    assert r.max() - r.min() < 1e-6  # homogeneous


def test_multiscale_cli_resume_report_and_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    argv = [
        "multiscale",
        str(SCENES / "multiscale_nial_30MPa_olevsky.toml"),
        "-o",
        str(out),
        "--no-progress",
        "--set",
        "fem.nr=2",
        "--set",
        "fem.nz=2",
        "--set",
        "fem.rtol=1e-3",
        "--set",
        "fem.dt_max_fraction=0.25",
    ]
    assert cli.main(argv) == 0
    man = json.loads((out / "manifest.json").read_text())
    assert man["stages"] == {"table": "computed", "fem": "computed"}
    for k in ("fem", "table", "vtu", "xdmf", "report", "reference"):
        assert (out / man[k]).is_file(), k
    rep = out / "report"
    for name in ("density_vs_time.png", "density_field.png", "constitutive_table.png", "index.md"):
        assert (rep / name).stat().st_size > 1000, name
    assert sorted(p.name for p in (rep / "benchmarks").glob("*.md"))  # benchmark tables copied
    index = (rep / "index.md").read_text()
    assert "| 6 |" in index and "0.992" in index  # Table 2, point 6 at 30 MPa
    die1 = xr.open_dataset(out / man["fem"]).load()
    cmp = die1.sinter.compare_measured()
    assert list(cmp["point"].values) == [1, 2, 3, 4, 5, 6]
    np.testing.assert_allclose(cmp["measured"].values, [0.888, 0.905, 0.917, 0.978, 0.985, 0.992])
    # the wall friction (0.3) makes the density field non-uniform (the reason for a macroscale
    # model)
    rho = die1.sinter.stage("sintering")["relative_density"].isel(time=-1).values
    assert rho.max() - rho.min() > 1e-3
    # run again: everything reused, same numbers; report alone
    assert cli.main(argv) == 0
    man2 = json.loads((out / "manifest.json").read_text())
    assert man2["stages"] == {"table": "reused", "fem": "reused"}
    die2 = xr.open_dataset(out / man2["fem"]).load()
    np.testing.assert_array_equal(die2["relative_density"].values, die1["relative_density"].values)
    assert cli.main(["report", str(out), "-o", str(tmp_path / "rep2")]) == 0
    assert (tmp_path / "rep2" / "index.md").read_text().splitlines()[0] == index.splitlines()[0]
    capsys.readouterr()


def test_multiscale_5MPa_workflow(tmp_path):
    """The Olevsky law at 5 MPa (the Olevsky workflow with its pressure set: 'olevsky' stays
    selectable for either pressure; the shipped 5 MPa workflow is the table path)."""
    over = {"protocol": {"pressure": 5e6}, "fem": {**TINY_FEM["fem"], "vtu": False, "xdmf": False}}
    m = run_multiscale(
        SCENES / "multiscale_nial_30MPa_olevsky.toml",
        tmp_path,
        overrides=over,
        report=False,
        quiet=True,
    )
    assert "vtu" not in m and not (tmp_path / "fem" / "vtu").exists()
    die = xr.open_dataset(tmp_path / m["fem"]).load()
    assert m["pressure"] == 5e6 and float(die["pressure"].max()) == pytest.approx(5e6, rel=1e-12)
    cmp = die.sinter.compare_measured()
    np.testing.assert_allclose(cmp["measured"].values, [0.788, 0.804, 0.887, 0.902, 0.907, 0.922])
    # bounds from the independent closed-die ODE (tests/closed_die_reference.py). Above: the
    # frictionless die at 5 MPa (0.78745 at the end of the hold); wall friction only takes axial
    # force away, so it cannot densify more (margin 1e-4: the frictionless FE's time error here is
    # 1.1e-5). Below: Janssen, the axial stress decays with depth as exp(-4 mu k z / D), so no
    # column carries less than q = exp(-4 mu k H0 / D) of the punch pressure, with mu = 0.3, the
    # fill height H0 = 30 mm (the specimen only gets lower), D = 120 mm and the closed-die
    # lateral stress ratio k = (K - 2/3 G) / (K + 4/3 G) = 0.70 at rho = 0.80 (the largest k the
    # hold reaches below that density; Heckel loading has k0 = 0.4): q = 0.81, and the ODE at
    # q * 5 MPa gives 0.764. Measured 0.7797 (the bottom carries 0.87 of the punch force, Janssen
    # with the hold's height and k: 0.86).
    end = float(die.sinter.stage("sintering").sinter.density[-1])
    i_end = np.flatnonzero(die.stage.values == "sintering")[-1]
    t_end = die.time.values[[i_end]]
    upper = closed_die_density(hot_pressing_stages(5e6), t_end, fill=0.60)[0]
    rho_k, mu, H0, D = 0.80, 0.3, 0.03, 0.12
    kg = 4 / 3 * rho_k / (1 - rho_k)  # K / G of the Olevsky law
    q = np.exp(-4 * mu * (kg - 2 / 3) / (kg + 4 / 3) * H0 / D)
    lower = closed_die_density(hot_pressing_stages(q * 5e6), t_end, fill=0.60)[0]
    assert lower < end < upper + 1e-4, (lower, end, upper)
    assert end < upper - 1e-3  # friction does lower the mean (measured -7.8e-3 on this mesh)


def test_cli_errors_are_usage_errors(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[workflow]\nkind = "multiscale"\n[protocol]\npresure = 5e6\n')
    assert cli.main(["multiscale", str(bad), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "protocol.presure" in err and "did you mean protocol.pressure?" in err
    assert cli.main(["report", str(tmp_path)]) == 2
    assert "manifest.json" in capsys.readouterr().err
    esc = tmp_path / "esc.toml"
    esc.write_text('[workflow]\nkind = "multiscale"\n[output]\nreport = "../../elsewhere"\n')
    assert cli.main(["multiscale", str(esc), "-o", str(tmp_path / "o")]) == 2
    assert "leaves the output folder" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_olevsky_table_values():
    """The tabulated law equals the closed form of SPEC 8 at a grid point (same formula: 1e-12)."""
    t = olevsky_table()
    from multisinter.homogenization.olevsky import OlevskyMaterial

    m = OlevskyMaterial()
    c = m.viscous_coefficients(0.8, 1673.15)
    p = t.sel(relative_density=t.relative_density[30], temperature=1673.15)
    rho = float(t.relative_density[30])
    c = m.viscous_coefficients(rho, 1673.15)
    assert float(p.bulk_viscosity) == pytest.approx(float(c.bulk_viscosity), rel=1e-12)
    assert float(p.shear_viscosity) == pytest.approx(float(c.shear_viscosity), rel=1e-12)
    assert float(p.sintering_stress) == pytest.approx(float(c.sintering_stress), rel=1e-12)


def test_comparison_material_runs_the_chain_again_and_the_report_shows_both(tmp_path):
    """[comparison_material]: the same chain with another material into DIR/comparison; its FE
    result
    is the one a run with that material as [material] gives (bit for bit: the chain is
    deterministic),
    and the report's table of measured points gets its column."""
    other = {
        "preset": "NiAl",
        "surface_energy": 3.14,
    }  # twice the sintering stress of the Olevsky law
    over = {**TINY_FEM, "comparison_material": other}
    m = run_multiscale(
        SCENES / "multiscale_nial_30MPa_olevsky.toml", tmp_path / "both", overrides=over, quiet=True
    )
    assert m["comparison"] == "comparison/fem/die.nc"
    alone = run_multiscale(
        SCENES / "multiscale_nial_30MPa_olevsky.toml",
        tmp_path / "alone",
        overrides={**TINY_FEM, "material": other},
        report=False,
        quiet=True,
    )
    a = xr.open_dataset(tmp_path / "both" / m["comparison"]).load()
    b = xr.open_dataset(tmp_path / "alone" / alone["fem"]).load()
    np.testing.assert_array_equal(
        a["mean_relative_density"].values, b["mean_relative_density"].values
    )
    main = xr.open_dataset(tmp_path / "both" / m["fem"]).load()
    assert float(a.sinter.density[-1]) > float(
        main.sinter.density[-1]
    )  # the larger sintering stress densifies more
    text = (tmp_path / "both" / m["report"]).read_text()
    assert "comparison chain" in text and "[comparison_material]" in text
    for name in ("heating_hold", "hold"):  # both assumptions on the point times, each with its RMS
        c = main.sinter.compare_measured(point_times=name)
        d = c["simulated"].values - c["measured"].values
        assert f"### Points at `{name}`" in text and f"RMS {np.sqrt(np.mean(d**2)):.3f}" in text


def test_comparison_table_mode_rescales_only_a_material_of_another_d_eff():
    """homogenization.comparison (issue 17): "rescale" (the default) takes the main table through
    rescale_table when the comparison material differs only in the D_eff parameters (the shipped
    main job: dH_gb 163 kJ/mol against 184), else the chain runs its own RVE sweep and says why;
    "run" always runs it; a bad value is a clear error at load time, and the key is refused on the
    Olevsky path (no RVE runs to spare there)."""
    from multisinter.workflows.errors import SceneError
    from multisinter.workflows.pipeline import comparison_table_mode

    main = SCENES / "multiscale_nial_30MPa.toml"
    wf = load_workflow(main)
    mode, why = comparison_table_mode(wf, wf.comparison())
    assert mode == "rescale" and "only in dH_gb" in why
    wf = load_workflow(main, {"homogenization": {"comparison": "run"}})
    assert comparison_table_mode(wf, wf.comparison())[0] == "run"
    wf = load_workflow(
        main,
        {
            "comparison_material": {
                "file": None,
                "preset": "NiAl",
                "dH_gb": 170e3,
                "surface_energy": 2.0,
            }
        },
    )
    mode, why = comparison_table_mode(wf, wf.comparison())
    assert mode == "run" and "differs from [material] in surface_energy" in why
    assert "comparison" not in wf.case_options()  # not an option of the RVE cases
    with pytest.raises(
        SceneError, match=r"homogenization\.comparison: must be one of rescale, run, got 'rescaled'"
    ):
        load_workflow(main, {"homogenization": {"comparison": "rescaled"}})
    with pytest.raises(
        SceneError,
        match=r"homogenization\.comparison.*only with homogenization\.material = 'table'",
    ):
        load_workflow(
            SCENES / "multiscale_nial_30MPa_olevsky.toml", {"homogenization": {"comparison": "run"}}
        )
    ol = load_workflow(
        SCENES / "multiscale_nial_30MPa_olevsky.toml", {"comparison_material": {"dH_gb": 170e3}}
    )
    assert comparison_table_mode(ol, ol.comparison())[0] == "run"


def _timed(name: str, pause: float, p: int):
    """A task that records when it started (test helper)."""
    import time

    t = time.time()
    time.sleep(pause)
    return xr.Dataset(attrs={"start": t, "pid": os.getpid(), "p": p, "name": name})


def _warm():
    import time

    time.sleep(1.15)  # not a multiple of the tasks' 0.3 s
    return os.getpid()


def test_a_sweep_with_priorities_starts_them_in_order_one_per_free_worker(tmp_path, client):
    """dask runs a worker's queue in the order the tasks came, so with every task submitted at
    once (the old way) the order held only for the first two. Handed out one per free worker, the
    starts follow the priority; the warm-up holds the second worker first."""
    import sys

    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import tests/
    try:
        ps = [
            3,
            6,
            1,
            9,
            5,
            2,
            10,
            4,
            8,
            7,
        ]  # 3 s of tasks: the other worker joins after its warm-up
        params = [{"name": f"t{p}", "pause": 0.3, "p": p} for p in ps]
        res = run_sweep(
            _timed,
            params,
            tmp_path,
            client=client,
            progress=False,
            priority=lambda q: q["p"],
            warmup=_warm,
        )
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert res.ok and len(res.computed) == len(ps)
    start = {int(ds.attrs["p"]): float(ds.attrs["start"]) for ds in res.datasets()}
    order = sorted(ps, reverse=True)
    # each task starts no earlier than the one of the next higher priority, within 50 ms (two
    # workers that free up together take the next two at once); submitted all at once, the second
    # worker took low-priority tasks as soon as its warm-up ended, 0.3 s and more out of order
    assert all(start[b] >= start[a] - 0.05 for a, b in zip(order, order[1:])), start
    # the first tasks ran while the warm-up held the other worker, which then took part
    assert len({int(ds.attrs["pid"]) for ds in res.datasets()}) == 2
