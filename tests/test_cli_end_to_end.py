"""Every ``multisinter`` subcommand run to completion as a user runs it: the installed script (and
``python -m multisinter`` once) in a subprocess, at a small size, its output files opened and
checked against what must hold whatever the numbers: the schedule of the protocol in closed form,
mass conservation, axial force balance of the die, the die wall where the die is, densities in
(0, 1] that only grow while the load is held, the paper's Table 2 where it is echoed, and the
report's numbers against the dataset they summarise.

Sizes: a 60-particle hot-pressing scene with a 1 min hold, a 2x2 FE mesh with the Olevsky law, a
60-particle calibration with one seed, a 30-particle FE^2 RVE on a 1x1 mesh (the physics of each
at its real size is in tests/test_dem_*, test_fem_*, test_calibrate.py, test_fe2.py, and Table 2 in
tests/test_table2.py). One numba thread and one dask worker: the test machine is shared.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "workflows" / "scenes"
CALIBRATIONS = ROOT / "workflows" / "calibrations"
EXE = shutil.which("multisinter")
ENV = {**os.environ, "NUMBA_NUM_THREADS": "1"}

# Table 2 of the paper (Nosewicz et al. 2017; /work/shared/seed), relative density at points 1-6
TABLE2 = {
    5e6: [0.788, 0.804, 0.887, 0.902, 0.907, 0.922],
    30e6: [0.888, 0.905, 0.917, 0.978, 0.985, 0.992],
}
T_ROOM = 293.15  # [K], the schedule's room temperature (20 degC)
# the shipped protocol (every scene and workflow used here): 30 MPa, 1400 degC, 30 min hold,
# 60 s loading and unloading ramps, 20 K/min heating and cooling
P, T_S, LOAD, RATE = 30e6, 1673.15, 60.0, 20.0 / 60.0
RAMP = (T_S - T_ROOM) / RATE  # 4140 s of heating (and of cooling)


def _boundaries(hold):
    """Stage boundaries [s] of loading, heating, hold, cooling, unloading, in closed form."""
    return np.cumsum([0.0, LOAD, RAMP, hold, RAMP, LOAD])


def _temperature(t, hold):
    """The prescribed temperature [K] at the times ``t`` (piecewise linear)."""
    b = _boundaries(hold)
    return np.interp(t, b, [T_ROOM, T_ROOM, T_S, T_S, T_ROOM, T_ROOM])


def _pressure(t, hold):
    """The prescribed punch pressure [Pa]: ramps up, held from heating to cooling, ramps down."""
    b = _boundaries(hold)
    return np.interp(t, b, [0.0, P, P, P, P, 0.0])


def _cli(*args, cwd, module=False, timeout=600):
    """Run ``multisinter ARGS`` (``python -m multisinter`` with ``module``); it must succeed
    without a traceback. Returns the completed process."""
    assert EXE is not None, "the multisinter script is not installed (pip install -e .)"
    head = [sys.executable, "-m", "multisinter"] if module else [EXE]
    r = subprocess.run(
        [*head, *(str(a) for a in args)],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=cwd,
        timeout=timeout,
    )
    assert r.returncode == 0, f"exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    assert "Traceback" not in r.stderr, r.stderr[-4000:]
    return r


def _sets(**kw):
    return [x for k, v in kw.items() for x in ("--set", f"{k.replace('__', '.')}={v}")]


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """One folder for every run of this module (the runs that read another's output share it)."""
    return tmp_path_factory.mktemp("cli_end_to_end")


def _tree(folder: Path):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# ------------------------------------------------------------------------------------------------
# check
# ------------------------------------------------------------------------------------------------
HP = SCENES / "hot_pressing_hertz_30MPa.toml"
# 60 particles in a 100 um die, a 1 min hold, 3 records per stage, a larger inertia number: ~20 s
HOLD = 60.0
HP_SET = _sets(
    scene__n_particles=60,
    scene__die_diameter="100e-6",
    protocol__hold=HOLD,
    numerics__n_output=3,
    numerics__min_steps_per_stage=500,
    numerics__inertia_target="3e-3",
)


@pytest.mark.parametrize(
    "path, kind",
    [(HP, "scene"), (SCENES / "fe2_nial_30MPa.toml", "workflow")],
)
def test_check_prints_the_resolved_file_and_writes_nothing(work, path, kind):
    """``python -m multisinter check``: the JSON of the resolved file with --set applied, and for
    the scene the schedule of the protocol in closed form; nothing written."""
    folder = work / f"check_{kind}"
    folder.mkdir()
    r = _cli("check", path, *(HP_SET if kind == "scene" else []), cwd=folder, module=True)
    assert _tree(folder) == []
    res = json.loads(r.stdout)
    assert res["type"] == kind
    if kind == "scene":
        assert res["config"]["scene"]["n_particles"] == 60
        stages = res["kwargs"]["schedule"]["stages"]
        assert [s["name"] for s in stages] == [
            "loading",
            "heating",
            "sintering",
            "cooling",
            "unloading",
        ]
        # durations from the protocol's numbers: exact up to the round-off of (T_S - T_ROOM)/rate
        np.testing.assert_allclose(
            [s["duration"] for s in stages], np.diff(_boundaries(HOLD)), rtol=1e-12
        )


# ------------------------------------------------------------------------------------------------
# run
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def hp_run(work):
    out = work / "run" / "hp.nc"
    r = _cli("run", HP, "-o", out, "--threads", "1", "--no-progress", *HP_SET, cwd=work)
    return out, r


def test_run_writes_a_dataset_that_follows_the_protocol(hp_run):
    out, r = hp_run
    png, csv = out.with_suffix(".png"), out.with_suffix(".csv")
    assert f"wrote {out}" in r.stdout or "wrote" in r.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ds = xr.load_dataset(out)
    t = ds["time"].values
    assert ds.attrs["n_particles"] == 60 and ds.sizes["time"] == 15  # 3 records x 5 stages
    # the stages and the prescribed temperature and pressure in closed form (round-off only)
    b = [float(x) for x in str(ds.attrs["stage_boundaries"]).split()]
    np.testing.assert_allclose(b, _boundaries(HOLD), rtol=1e-12)
    assert t[-1] == pytest.approx(_boundaries(HOLD)[-1], rel=1e-12)
    np.testing.assert_allclose(ds["temperature"].values, _temperature(t, HOLD), rtol=1e-9)
    np.testing.assert_allclose(ds["pressure"].values, _pressure(t, HOLD), rtol=1e-9, atol=1e-3)
    # the punch servo holds the pressure: its band is 2 % (servo_band of the scene); 60 particles
    # scatter the punch force: measured within 0.7 % in the hold, 5 % allowed
    hold = ds["stage"].values == "sintering"
    top = ds["punch_stress_top"].values[hold]
    assert np.all(np.abs(top - P) < 0.05 * P), top
    # mass: m = rho_rel rho_theo(T) pi R_die(T)^2 h with rho_theo ~ (1 + a dT)^-3 and the die wall
    # expanding like the powder (R_die ~ 1 + a dT): rho_rel h / (1 + a dT) is constant. At constant
    # T round-off only (1e-15 measured); on the ramps the wall radius follows T once per chunk of
    # steps: 4e-4 measured, 1e-3 allowed
    a = ds.attrs["material_thermal_expansion"]
    T = ds["temperature"].values
    m = ds["relative_density"].values * ds["height"].values / (1.0 + a * (T - T_ROOM))
    iso = np.isin(ds["stage"].values, ["loading", "sintering", "unloading"])
    np.testing.assert_allclose(m[iso], m[0], rtol=1e-9)
    np.testing.assert_allclose(m, m[0], rtol=1e-3)
    # the union of the spheres cannot fill more than the die; under the held load at 1400 degC the
    # necks only grow: the density never falls in the hold
    u = ds["union_solid_fraction"].values
    assert np.all((u > 0) & (u <= 1))
    assert np.all(np.diff(u[hold]) >= 0) and u[hold][-1] > u[hold][0]
    # the table is the dataset's numbers (10 significant digits printed)
    lines = csv.read_text().splitlines()
    head = lines[0].split(",")
    assert head[0] == "time [s]" and "relative density" in head and len(lines) == 1 + len(t)
    col = head.index("relative density")
    rho = [float(x.split(",")[col]) for x in lines[1:]]
    np.testing.assert_allclose(rho, ds["relative_density"].values, rtol=1e-9)


# ------------------------------------------------------------------------------------------------
# fem, multiscale, report: the Olevsky workflow on a 2x2 mesh
# ------------------------------------------------------------------------------------------------
OLEVSKY = SCENES / "multiscale_nial_30MPa_olevsky.toml"
FEM_SET = _sets(fem__nr=2, fem__nz=2, fem__rtol="1e-3", fem__dt_max_fraction=0.25)
R_FEM, H_FEM, FILL, MU = 0.06, 0.03, 0.60, 0.3  # the workflow's [fem]
HOLD_FEM = 1800.0


def _check_die(ds, fill, hold=None, radius=R_FEM, height=H_FEM):
    """What every axisymmetric die result must satisfy (relative mass, volume, wall, forces)."""
    area = math.pi * radius**2
    # the cells fill the die: their volumes sum to pi R^2 h; the relative mass sum(rho V) is the
    # fill's, rho_fill pi R^2 H0, at every record (the density update conserves it; round-off,
    # 1e-15 measured, 1e-9 allowed)
    vol = ds["cell_volume"].sum("cell").values
    np.testing.assert_allclose(vol, area * ds["height"].values, rtol=1e-9)
    mass = (ds["relative_density"] * ds["cell_volume"]).sum("cell").values
    np.testing.assert_allclose(mass, fill * area * height, rtol=1e-9)
    np.testing.assert_allclose(ds["mass"].values, fill * area * height, rtol=1e-9)
    rho = ds["relative_density"].values
    assert np.all((rho > 0) & (rho <= 1))
    # the die wall: nodes that start at r = R stay there, nodes on the axis stay on it
    r = ds["position"].sel(component="r").values
    on_wall, on_axis = np.isclose(r[0], radius, rtol=1e-12), r[0] == 0.0
    assert on_wall.sum() >= 2 and on_axis.sum() >= 2
    np.testing.assert_allclose(r[:, on_wall], radius, rtol=1e-12)
    assert np.all(r[:, on_axis] == 0.0)
    # axial balance of the specimen: punch = bottom + wall friction (quasi-static; 1e-13 measured
    # relative to the punch force, 1e-9 allowed); while the full load is on, friction carries part
    # of it, never more than all
    pf, bf, wf = (ds[v].values for v in ("punch_force", "bottom_force", "wall_friction_force"))
    np.testing.assert_allclose(pf, bf + wf, rtol=0, atol=1e-9 * pf.max())
    on = ds["pressure"].values == P
    assert on.any() and np.all((wf[on] >= 0) & (wf[on] <= pf[on]))
    np.testing.assert_allclose(ds["applied_punch_force"].values, ds["pressure"].values * area)
    if hold is not None:
        t = ds["time"].values
        np.testing.assert_allclose(ds["pressure"].values, _pressure(t, hold), rtol=1e-12)
        np.testing.assert_allclose(ds["temperature"].values, _temperature(t, hold), rtol=1e-12)
        np.testing.assert_allclose(ds.attrs["schedule_boundaries_s"], _boundaries(hold))


@pytest.fixture(scope="module")
def fem_run(work):
    out = work / "fem"
    r = _cli("fem", OLEVSKY, "-o", out, *FEM_SET, cwd=work)
    return out, r


def test_fem_writes_a_die_that_conserves_mass_and_balances_forces(fem_run):
    out, r = fem_run
    for f in ("fem/die.nc", "fem/vtu/die.pvd", "fem/die.xdmf", "run.log"):
        assert (out / f).stat().st_size > 0, f
    ds = xr.load_dataset(out / "fem" / "die.nc")
    assert ds.sizes["cell"] == 2 * 2 * 2  # nr x nz quadrilaterals, two triangles each
    _check_die(ds, FILL, hold=HOLD_FEM)
    # mean density: rho_fill H0 / h in a die of fixed radius (round-off)
    np.testing.assert_allclose(
        ds["mean_relative_density"].values * ds["height"].values, FILL * H_FEM, rtol=1e-9
    )
    # the load only grows or is held, and the temperature only rises or is held, until the end of
    # the hold: the specimen densifies monotonically there (viscous flow under compression)
    upto = ds["time"].values <= _boundaries(HOLD_FEM)[3]
    m = ds["mean_relative_density"].values[upto]
    assert np.all(np.diff(m) >= -1e-12) and m[-1] > FILL
    end = float(ds["mean_relative_density"].values[-1])
    assert f"{end:.4f} at the end" in r.stdout
    # the wall friction (0.3) carries part of the punch load through the hold
    assert float(ds["wall_friction_force"].values[upto].max()) > 0


@pytest.fixture(scope="module")
def ms_run(work):
    out = work / "multiscale"
    r = _cli(
        "multiscale", OLEVSKY, "-o", out, "--workers", "1", "--no-progress", *FEM_SET, cwd=work
    )
    return out, r


def _report_rows(text, mapping):
    """Rows (point, time [min], measured, simulated, difference) of the report's table of
    ``mapping``."""
    block = text.split(f"### Points at `{mapping}`", 1)[1].split("RMS", 1)[0]
    rows = re.findall(
        r"^\| (\d) \| ([-\d.]+) \| ([-\d.]+) \| ([-\d.]+) \| ([-+\d.]+) \|$", block, re.M
    )
    return np.array([[float(x) for x in row] for row in rows])


def test_multiscale_and_report_state_the_die_s_numbers_against_table2(work, ms_run, fem_run):
    out, r = ms_run
    man = json.loads((out / "manifest.json").read_text())
    assert man["stages"] == {"table": "computed", "fem": "computed"}
    for k in ("fem", "table", "vtu", "xdmf", "report"):
        assert (out / man[k]).is_file(), k
    ds = xr.load_dataset(out / man["fem"])
    _check_die(ds, FILL, hold=HOLD_FEM)
    # `multisinter fem` runs the same stage on the same inputs: the same numbers, bit for bit
    alone = xr.load_dataset(fem_run[0] / "fem" / "die.nc")
    np.testing.assert_array_equal(ds["relative_density"].values, alone["relative_density"].values)

    # `multisinter report` into another folder: the same report as the run's own
    rep = work / "report"
    _cli("report", out, "-o", rep, cwd=work)
    own, text = (out / "report" / "index.md").read_text(), (rep / "index.md").read_text()
    assert text.splitlines()[0] == own.splitlines()[0]
    for name in ("density_vs_time.png", "density_field.png", "index.md"):
        assert (rep / name).stat().st_size > 1000, name
    # the report names its inputs: the workflow, the material, the pressure, the mesh, the friction
    wf = tomllib.loads(OLEVSKY.read_text())
    assert wf["workflow"]["name"] in text.splitlines()[0]
    assert "**olevsky**" in text and "30 MPa" in text and "8 cells" in text
    assert f"wall friction {MU}" in text
    # its tables: the paper's Table 2, at the times of each mapping in closed form, against the
    # mean density of the dataset there (3 decimals printed: 5e-4, and 1e-3 for a difference)
    t0 = _boundaries(HOLD_FEM)[2]
    heat = [LOAD + (Tc + 273.15 - T_ROOM) / RATE for Tc in (1100.0, 1250.0, 1400.0)]
    times = {
        "hold": t0 + HOLD_FEM * np.linspace(0.0, 1.0, 6),
        "heating_hold": np.array(heat + [t0 + HOLD_FEM * f for f in (1 / 3, 2 / 3, 1.0)]),
    }
    for mapping, tt in times.items():
        rows = _report_rows(text, mapping)
        assert list(rows[:, 0]) == [1, 2, 3, 4, 5, 6], mapping
        np.testing.assert_allclose(rows[:, 1], tt / 60.0, atol=0.05 + 1e-9)
        np.testing.assert_allclose(rows[:, 2], TABLE2[P], atol=1e-12)
        sim = np.interp(tt, ds["time"].values, ds["mean_relative_density"].values)
        np.testing.assert_allclose(rows[:, 3], sim, atol=5e-4 + 1e-9)
        np.testing.assert_allclose(rows[:, 4], sim - np.array(TABLE2[P]), atol=1e-3)


# ------------------------------------------------------------------------------------------------
# calibrate: one seed of 60 particles, a bracket of three values and the paper's
# ------------------------------------------------------------------------------------------------
CAL = CALIBRATIONS / "calibration_nial_core.toml"
BOUNDS = (150e3, 200e3)
# 60 particles fill the smallest die (the largest particle must stay below a quarter of the die
# radius) one layer deep: no core, so the whole die's union solid fraction is compared
CAL_SET = [
    "--no-sensitivity",
    "--no-verification",
    *_sets(
        calibration__bounds=f"[{BOUNDS[0]:.0f}, {BOUNDS[1]:.0f}]",
        calibration__seeds="[0]",
        calibration__n_grid=3,
        calibration__xtol="20e3",
        calibration__max_trials=4,
        calibration__fit_held_out="false",
        calibration__measure='"union_solid_fraction"',
        die__n_particles=60,
        numerics__n_output=4,
        numerics__inertia_target="3e-3",
    ),
]


def test_calibrate_writes_a_material_that_a_scene_can_name(work):
    out = work / "calibration"
    r = _cli("calibrate", CAL, "-o", out, "--workers", "1", "--no-progress", *CAL_SET, cwd=work)
    for f in ("material.toml", "calibration.nc", "calibration.json", "run.log"):
        assert (out / f).stat().st_size > 0, f
    for f in ("fit.png", "objective.png"):
        assert (out / "report" / f).read_bytes()[:4] == b"\x89PNG", f
    summary = json.loads((out / "calibration.json").read_text())
    best = summary["fit"]["best"]
    mat = tomllib.loads((out / "material.toml").read_text())
    assert mat["material"]["dH_gb"] == best and BOUNDS[0] <= best <= BOUNDS[1]
    ds = xr.load_dataset(out / "calibration.nc")
    assert set(ds["status"].values) == {"done"}
    # the measured points are Table 2's, at the times of "hold" in closed form (0, 6, ..., 30 min
    # of the 30 min hold)
    t0 = _boundaries(1800.0)[2]
    for i in range(ds.sizes["trial"]):
        p = float(ds["pressure"][i])
        np.testing.assert_allclose(ds["measured"][i].values, TABLE2[p], atol=1e-12)
        np.testing.assert_allclose(
            ds["point_time"][i].values, t0 + 1800.0 * np.linspace(0, 1, 6), rtol=1e-12
        )
    sim = ds["simulated"].values
    assert np.all((sim > 0) & (sim <= 1))  # the union solid fraction
    # the fitted value is the best of those tried at 30 MPa, by the RMS over the six points
    main = (ds["pressure"].values == P) & (ds["case"].values == "main")
    rms = np.sqrt(np.mean((sim.mean(axis=1) - ds["measured"].values) ** 2, axis=1))
    np.testing.assert_allclose(ds["rms"].values, rms, rtol=1e-12)
    vals = ds["value"].values[main]
    assert best == vals[np.argmin(rms[main])] and 184e3 in vals  # the paper's value is tried
    assert f"dH_gb = {best / 1e3:.2f} kJ/mol" in (out / "report" / "index.md").read_text()
    assert "Material:" in r.stdout
    # a scene file names the fitted material; `check` resolves it from the file
    scene = out / "scene.toml"
    scene.write_text(
        '[scene]\nkind = "two_particle_sintering"\n[material]\nfile = "material.toml"\n'
    )
    res = json.loads(_cli("check", scene, cwd=out).stdout)
    assert res["material"]["dH_gb"] == best


# ------------------------------------------------------------------------------------------------
# fe2: one cluster of a 30-particle RVE on a 1x1 mesh, 0.3 s of the hold
# ------------------------------------------------------------------------------------------------
FE2 = SCENES / "fe2_nial_30MPa.toml"
FE2_HOLD, FE2_DT = 0.3, 0.1
FE2_SET = _sets(
    fe2__n_particles=30,
    fe2__n_clusters=1,
    protocol__hold=FE2_HOLD,
    fe2__dt_max=FE2_DT,
    fe2__iterations=1,
    fem__nr=1,
    fem__nz=1,
)


def test_fe2_runs_the_hold_with_conserved_mass_and_balanced_forces(work):
    out = work / "fe2"
    r = _cli("fe2", FE2, "-o", out, "--workers", "1", "--no-progress", *FE2_SET, cwd=work)
    for f in ("fe2.nc", "workflow.toml", "run.log"):
        assert (out / f).stat().st_size > 0, f
    assert not (out / "checkpoint").exists()  # removed once fe2.nc is written
    ds = xr.load_dataset(out / "fe2.nc")
    t = ds["time"].values
    # the hold from its start to its end in steps of at most dt_max
    assert t[0] == 0.0 and t[-1] == pytest.approx(FE2_HOLD, rel=1e-12)
    assert np.all(np.diff(t) <= FE2_DT * (1 + 1e-12)) and int(ds.attrs["fe2_steps"]) >= 3
    np.testing.assert_allclose(ds["temperature"].values, T_S, rtol=1e-12)
    np.testing.assert_allclose(ds["pressure"].values, P, rtol=1e-12)
    _check_die(ds, float(ds.attrs["fe2_initial_relative_density"]))
    # the held load at 1400 degC: the specimen densifies at every step
    m = ds["mean_relative_density"].values
    assert np.all(np.diff(m) > 0)
    assert f"mean relative density {m[-1]:.4f} at the end" in r.stdout
