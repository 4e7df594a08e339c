"""Scene files, the ``multisinter`` command line, plots and tables.

Every shipped scene under ``workflows/scenes/`` is run here (DESIGN); the die scenes with 300
particles in a proportionally smaller die (the full 1751-particle runs are in tests/test_dem_*);
the hot-pressing scenes with 200 particles, a 1 min hold and faster time scaling.
Runs use one numba thread: the test machine is shared and oversubscribed threads are slow.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from multisinter.dem.atomic import write_atomic
from multisinter.workflows import cli
from multisinter.workflows.dispatch import run_scene
from multisinter.workflows.errors import SceneError
from multisinter.workflows.plots import format_table, plot_die, write_table
from multisinter.workflows.scenefile import load_scene
from multisinter.workflows.schema import SCHEMA

SCENES = Path(__file__).resolve().parents[1] / "workflows" / "scenes"
# workflow files (a [workflow] section) are run by tests/test_workflows_pipeline.py
SHIPPED = sorted(p.name for p in SCENES.glob("*.toml") if "[workflow]" not in p.read_text())
TESTED = {
    "two_particle_hertz.toml",
    "two_particle_linear.toml",
    "die_hertz_30MPa.toml",
    "die_linear_30MPa.toml",
    "periodic_compression.toml",
    "two_particle_sintering_1400C.toml",
    "hot_pressing_hertz_30MPa.toml",
    "hot_pressing_hertz_5MPa.toml",
}
# 300 particles; the die diameter scaled by (300/1751)^(1/3) keeps the aspect ratio of the fill
SMALL_DIE = {
    "scene": {"n_particles": 300, "die_diameter": 200e-6 * (300 / 1751) ** (1 / 3)},
    "numerics": {"n_output": 10},
}


def test_every_shipped_scene_is_run_here():
    assert set(SHIPPED) == TESTED, "a scene was added or removed: run it in this file"


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenes_validate_and_document_every_key(name):
    scene = load_scene(SCENES / name)
    text = (SCENES / name).read_text()
    for line in text.splitlines():
        s = line.strip()
        if s and not s.startswith("#") and not s.startswith("[") and "=" in s:
            assert "#" in s, f"{name}: key without a comment: {s}"
    assert scene.kind in name


# ------------------------------------------------------------------------------------------------
# two particles: the numbers of Fig. 4
# ------------------------------------------------------------------------------------------------
def test_two_particle_hertz_matches_eq22():
    ds = run_scene(SCENES / "two_particle_hertz.toml", progress=False, threads=1)
    assert ds.attrs["elastic_model"] == "hertz" and ds.sizes["sample"] == 41
    f, ref = ds["normalized_force"].values[1:], ds["reference_HM_eq22"].values[1:]
    np.testing.assert_allclose(f, ref, rtol=1e-6)
    assert abs(ds["normalized_penetration"].values[-1] - 2e-3) < 1e-15
    assert "two_particle_hertz.toml" in ds.attrs["scene_file"]
    assert '"elastic": "hertz"' in ds.attrs["scene_config"]


def test_two_particle_linear_matches_eq3_4_and_eq21_is_twice():
    ds = run_scene(SCENES / "two_particle_linear.toml", progress=False, threads=1)
    f = ds["normalized_force"].values[1:]
    np.testing.assert_allclose(f, ds["reference_LM_eq3_4"].values[1:], rtol=1e-6)
    np.testing.assert_allclose(
        ds["reference_LM_eq21"].values, 2 * ds["reference_LM_eq3_4"].values, rtol=1e-12
    )
    # beta E u/2R at u/2R = 2e-3 with the NiAl values
    assert math.isclose(f[-1], 0.5 * 183e9 * 2e-3, rel_tol=1e-6)


def test_two_particle_table_csv_and_markdown(tmp_path):
    ds = run_scene(
        SCENES / "two_particle_hertz.toml",
        progress=False,
        threads=1,
        overrides={"protocol": {"n_samples": 5}},
    )
    csv_path = write_table(ds, tmp_path / "t.csv")
    lines = csv_path.read_text().splitlines()
    assert lines[0].split(",") == [
        "u/2R",
        "F/4R^2 simulated [Pa]",
        "F/4R^2 LM Eqs 3-4 [Pa]",
        "F/4R^2 LM Eq 21 [Pa]",
        "F/4R^2 HM Eq 22 [Pa]",
    ]
    assert len(lines) == 6
    last = [float(x) for x in lines[-1].split(",")]
    assert math.isclose(last[0], 2e-3) and math.isclose(last[1], last[4], rel_tol=1e-6)
    assert math.isclose(last[3], 2 * last[2], rel_tol=1e-9)
    md = write_table(ds, tmp_path / "t.md").read_text().splitlines()
    assert md[0].startswith("| u/2R |") and md[1].startswith("|---:") and len(md) == 7


# ------------------------------------------------------------------------------------------------
# die: Fig. 10 (HM densifies more than LM), punch and Love-Weber stresses agree
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def die_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("die")
    pk = d / "packing.nc"
    hm = run_scene(
        SCENES / "die_hertz_30MPa.toml",
        progress=False,
        threads=1,
        overrides={**SMALL_DIE, "output": {"packing": str(pk)}},
    )
    # the LM run reads the packing the HM run generated (the same one it would generate itself)
    lm = run_scene(
        SCENES / "die_linear_30MPa.toml",
        progress=False,
        threads=1,
        overrides={"packing": {"file": str(pk)}, "numerics": {"n_output": 10}},
    )
    return hm, lm, pk


def test_die_scenes(die_runs):
    hm, lm, pk = die_runs
    assert pk.is_file() and lm.attrs["packing_file"] == str(pk)
    for ds, model in ((hm, "hertz"), (lm, "linear")):
        assert ds.attrs["elastic_model"] == model and ds.attrs["n_particles"] == 300
        assert ds.sizes["time"] == 10
        assert math.isclose(
            float(ds["pressure"][-1]), 30e6, rel_tol=1e-4
        )  # last record within a step of the end
        top = float(ds["punch_stress_top"][-1])
        assert abs(top - 30e6) < 0.05 * 30e6
        lw = -float(ds["stress"].sel(i="z", j="z")[-1])
        assert abs(lw - top) < 0.1 * top, "Love-Weber sigma_zz and the punch stress disagree"
        rho = ds["relative_density"].values
        assert 0.5 < rho[0] < rho[-1] < 0.7
    assert hm.attrs["initial_height"] == lm.attrs["initial_height"]
    gain_hm = float(hm["relative_density"][-1] - hm["relative_density"][0])
    gain_lm = float(lm["relative_density"][-1] - lm["relative_density"][0])
    assert gain_hm > 2 * gain_lm, "Fig. 10: HM densifies more than LM"


def test_die_plot_with_two_datasets_and_table(die_runs, tmp_path):
    hm, lm, _ = die_runs
    png = plot_die([lm, hm], tmp_path / "fig10.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = write_table(hm, tmp_path / "die.csv").read_text().splitlines()
    assert len(rows) == 11 and "relative density" in rows[0]


# ------------------------------------------------------------------------------------------------
# periodic
# ------------------------------------------------------------------------------------------------
def test_periodic_compression(tmp_path):
    ds = run_scene(SCENES / "periodic_compression.toml", progress=False, threads=1)
    assert ds.attrs["n_particles"] == 300 and ds.sizes["time"] == 21
    H = ds["cell"].values
    # affine cell deformation: H_zz shrinks as exp(-strain), the lateral sides stay
    np.testing.assert_allclose(H[-1, 2, 2] / H[0, 2, 2], math.exp(-0.02), rtol=1e-3)
    np.testing.assert_allclose(H[-1, 0, 0], H[0, 0, 0], rtol=1e-12)
    phi = ds["relative_density"].values
    np.testing.assert_allclose(phi[-1] / phi[0], H[0, 2, 2] / H[-1, 2, 2], rtol=1e-9)
    s = ds["stress"].values[-1]
    assert s[2, 2] < s[0, 0] < 0 and s[2, 2] < s[1, 1] < 0  # compressed hardest along z
    assert ds["pressure"].values[-1] > ds["pressure"].values[0] > 0
    from multisinter.workflows.plots import plot_periodic

    assert plot_periodic(ds, tmp_path / "p.png").stat().st_size > 1000
    assert "sigma_zz [Pa]" in write_table(ds, tmp_path / "p.csv").read_text().splitlines()[0]


# ------------------------------------------------------------------------------------------------
# validation: errors before any work, naming section.key and the value
# ------------------------------------------------------------------------------------------------
def _scene(**sections):
    base = {"scene": {"kind": "two_particle", "radius": 10e-6}}
    for k, v in sections.items():
        base[k] = {**base.get(k, {}), **v}
    return base


def _error(cfg, *fragments, key=None):
    with pytest.raises(SceneError) as e:
        load_scene(cfg)
    for f in fragments:
        assert f in str(e.value), str(e.value)
    if key is not None:
        assert e.value.key == key, (e.value.key, str(e.value))
    return e.value


def test_unknown_key_is_named_with_a_suggestion():
    e = _error(
        _scene(material={"youngs_modulu": 1e9}),
        "youngs_modulu",
        "did you mean material.youngs_modulus",
        key="material.youngs_modulu",
    )
    assert isinstance(e, ValueError)
    _error(_scene(numerics={"seed": 1}), "numerics.seed", "packing.seed")


def test_unknown_section_and_kind():
    _error(
        _scene(matrial={"preset": "NiAl"}), "unknown section [matrial]", "did you mean [material]"
    )
    _error(
        {"scene": {"kind": "two_particles"}},
        "scene.kind",
        "'two_particles'",
        "did you mean 'two_particle'",
        key="scene.kind",
    )
    _error({"material": {}}, "scene.kind", "missing")


def test_poisson_ratio_half_is_rejected():
    _error(
        _scene(material={"poisson_ratio": 0.5}),
        "material.poisson_ratio",
        "0.5",
        "(-1, 0.5)",
        key="material.poisson_ratio",
    )


def test_non_physical_values():
    _error(
        {"scene": {"kind": "two_particle", "radius": -1e-6}},
        "scene.radius",
        "-1e-06",
        "> 0",
        key="scene.radius",
    )
    _error(_scene(material={"youngs_modulus": -5.0}), "material.youngs_modulus", "-5.0")
    _error(_scene(contact={"friction": -0.1}), "contact.friction", "-0.1")
    _error(_scene(contact={"elastic": "hertzian"}), "contact.elastic", "did you mean 'hertz'")
    _error(_scene(protocol={"max_strain": 0.5}), "protocol.max_strain", "0.5")
    _error(_scene(numerics={"safety": 1.5}), "numerics.safety", "1.5")


def test_wrong_types():
    _error(
        _scene(material={"youngs_modulus": "183e9"}),
        "material.youngs_modulus",
        "must be a number",
        "'183e9'",
        "without quotes",
    )
    _error(_scene(protocol={"n_samples": 4.5}), "protocol.n_samples", "integer")
    _error(_scene(contact={"rotation": 1}), "contact.rotation", "true or false")
    _error(_scene(numerics={"threads": True}), "numerics.threads", "integer")
    _error({"scene": "die"}, "[scene] must be a table")
    per = {"scene": {"kind": "periodic"}, "protocol": {"strain_rate": [[0, 0], [0, 0]]}}
    _error(per, "protocol.strain_rate", "3x3")


def test_keys_of_another_scene_kind_are_errors():
    _error(
        _scene(protocol={"pressure": 30e6}), "protocol.pressure", "not used by a two_particle scene"
    )
    _error(_scene(packing={"seed": 1}), "section [packing] is not used by a two_particle scene")
    die = {"scene": {"kind": "die"}, "packing": {"distribution": "normal", "radius": 5e-6}}
    _error(die, "packing.radius", "'monodisperse'", "'normal'")
    _error(
        {"scene": {"kind": "die"}, "packing": {"switch_fraction": 0.3}},
        "packing.switch_fraction",
        "insertion_solid_fraction",
    )
    _error({"scene": {"kind": "die", "die_diameter": 50e-6}}, "scene.die_diameter", "too small")


def test_periodic_strain_rate_forms():
    both = {
        "scene": {"kind": "periodic"},
        "protocol": {"strain_rate": [[0] * 3] * 3, "strain_rate_zz": -1.0},
    }
    _error(both, "not both")
    s = load_scene(
        {"scene": {"kind": "periodic"}, "protocol": {"strain_rate_xz": 2.0, "strain_rate_yy": -1.0}}
    )
    L = s.kwargs["strain_rate"]
    assert L[0, 2] == L[2, 0] == 2.0 and L[1, 1] == -1.0 and L.sum() == 3.0
    _error({"scene": {"kind": "periodic"}}, "protocol.strain_rate", "is zero")
    _error(
        {
            "scene": {"kind": "periodic"},
            "protocol": {"strain_rate_zz": -1.0},
            "packing": {"distribution": "uniform", "r_min": 5e-6, "r_max": 4e-6},
        },
        "packing.r_min",
        "r_max",
    )


def test_celsius_keys():
    s = load_scene(_scene(material={"melting_point_C": 1638.0}))
    assert math.isclose(s.material.melting_point, 1911.15)
    _error(_scene(material={"melting_point_C": 1638.0, "melting_point": 1911.0}), "not both")


def test_packing_file_checks(tmp_path):
    die = {"scene": {"kind": "die"}, "packing": {"file": "nope.nc", "seed": 3}}
    _error(die, "packing.seed", "packing.file")
    _error(
        {"scene": {"kind": "die"}, "packing": {"file": str(tmp_path / "nope.nc")}},
        "packing.file",
        "no such file",
    )
    bad = tmp_path / "bad.nc"
    bad.write_text("not netcdf")
    _error({"scene": {"kind": "die"}, "packing": {"file": str(bad)}}, "packing.file", "cannot read")


def test_overrides_merge_and_remove():
    s = load_scene(
        SCENES / "die_hertz_30MPa.toml",
        overrides={"scene": {"n_particles": 400}, "packing": {"seed": None}},
    )
    assert s.packing_kw["n_particles"] == 400 and "seed" not in s.packing_kw
    assert s.packing_kw["mean_diameter"] == 15e-6 and s.kwargs["pressure"] == 30e6
    with pytest.raises(SceneError, match="die_hertz_30MPa.toml: packing.sed"):
        load_scene(SCENES / "die_hertz_30MPa.toml", overrides={"packing": {"sed": 1}})


def test_bad_toml_and_missing_file(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text("[scene]\nkind = two_particle\n")
    _error(f, "broken.toml", "not valid TOML")
    _error(tmp_path / "missing.toml", "no such scene file")


def test_every_schema_key_has_a_doc():
    for sec, keys in SCHEMA.items():
        for k, spec in keys.items():
            assert spec.doc, f"{sec}.{k}"


# ------------------------------------------------------------------------------------------------
# the command line
# ------------------------------------------------------------------------------------------------
def test_cli_run_writes_dataset_plot_and_table(tmp_path, capsys):
    out = tmp_path / "tp.nc"
    rc = cli.main(
        [
            "run",
            str(SCENES / "two_particle_hertz.toml"),
            "-o",
            str(out),
            "--threads",
            "1",
            "--no-progress",
            "--set",
            "protocol.n_samples=6",
        ]
    )
    assert rc == 0
    with xr.open_dataset(out) as ds:
        assert ds.sizes["sample"] == 6 and ds.attrs["threads"] == 1
        np.testing.assert_allclose(
            ds["normalized_force"][1:], ds["reference_HM_eq22"][1:], rtol=1e-6
        )
    assert out.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"
    assert out.with_suffix(".csv").read_text().startswith("u/2R,")
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "tp.csv",
        "tp.nc",
        "tp.png",
    ]  # no temp files
    assert "wrote" in capsys.readouterr().out
    out2 = tmp_path / "np.nc"
    assert (
        cli.main(
            [
                "run",
                str(SCENES / "two_particle_linear.toml"),
                "-o",
                str(out2),
                "--no-plot",
                "--no-table",
                "--threads",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["np.nc", "tp.csv", "tp.nc", "tp.png"]


def test_cli_bad_scene_exits_2_without_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[scene]\nkind = "two_particle"\nradius = -1e-6\n')
    out = tmp_path / "out.nc"
    r = subprocess.run(
        [sys.executable, "-m", "multisinter", "run", str(bad), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert "scene.radius" in r.stderr and "-1e-06" in r.stderr and "bad.toml" in r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == [bad]


def test_cli_in_process_errors(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[scene]\nkind = "two_particle"\n[material]\npoisson_ratio = 0.5\n')
    assert cli.main(["run", str(bad), "-o", str(tmp_path / "o.nc")]) == 2
    assert "material.poisson_ratio" in capsys.readouterr().err
    good = str(SCENES / "two_particle_hertz.toml")
    assert cli.main(["run", good, "-o", str(tmp_path / "o.nc"), "--set", "scene.radius"]) == 2
    assert "SECTION.KEY=VALUE" in capsys.readouterr().err
    assert cli.main(["run", good, "-o", str(tmp_path / "o.nc"), "--set", "scene.radus=1e-5"]) == 2
    assert "did you mean scene.radius" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli.main(["run", good, "-o", str(tmp_path / "o.nc"), "--threads", "0"])
    assert e.value.code == 2
    assert list(tmp_path.iterdir()) == [bad]
    # a missing folder is created, as 'multisinter multiscale -o' does (issue 15)
    assert (
        cli.main(["run", good, "-o", str(tmp_path / "nofolder" / "deeper" / "o.nc"), "--no-plot"])
        == 0
    )
    assert (tmp_path / "nofolder" / "deeper" / "o.nc").is_file()


def test_cli_failed_run_leaves_no_partial_file(tmp_path, monkeypatch, capsys):
    out = tmp_path / "tp.nc"
    out.write_bytes(b"previous result")

    def broken_to_netcdf(self, path, *a, **k):
        with open(path, "wb") as fh:
            fh.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", broken_to_netcdf)
    rc = cli.main(
        [
            "run",
            str(SCENES / "two_particle_hertz.toml"),
            "-o",
            str(out),
            "--threads",
            "1",
            "--no-progress",
            "--no-plot",
            "--no-table",
            "--set",
            "protocol.n_samples=3",
        ]
    )
    assert rc == 1 and "disk full" in capsys.readouterr().err
    assert out.read_bytes() == b"previous result"  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tp.nc"]  # no .part left


def test_cli_simulation_error_exits_1(tmp_path, monkeypatch, capsys):
    from multisinter.dem import scenes
    from multisinter.dem.simulation import SimulationError

    def boom(*a, **k):
        raise SimulationError("kinetic energy ran away", 12, 1e-9, str(tmp_path / "state.npz"))

    monkeypatch.setattr(scenes, "two_particle", boom)
    out = tmp_path / "x.nc"
    assert (
        cli.main(["run", str(SCENES / "two_particle_hertz.toml"), "-o", str(out), "--no-progress"])
        == 1
    )
    assert "kinetic energy ran away" in capsys.readouterr().err and not out.exists()


def test_write_atomic_keeps_target_on_failure(tmp_path):
    target = tmp_path / "a.txt"

    def fail(tmp):
        Path(tmp).write_text("partial")
        raise RuntimeError("no")

    with pytest.raises(RuntimeError):
        write_atomic(target, fail)
    assert list(tmp_path.iterdir()) == []
    write_atomic(target, lambda tmp: Path(tmp).write_text("ok"))
    assert target.read_text() == "ok" and (target.stat().st_mode & 0o777) == 0o666 & ~_umask()


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m


def test_help_documents_every_option():
    r = subprocess.run(
        [sys.executable, "-m", "multisinter", "run", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0
    for opt in (
        "-o OUT.nc",
        "--output",
        "--threads N",
        "--no-progress",
        "--plot",
        "--no-plot",
        "--table",
        "--set",
        "--overwrite",
        "Exit status",
    ):
        assert opt in r.stdout, opt
    top = cli.build_parser().format_help()
    assert "run" in top and "python -m multisinter" in top
    for action in cli.build_parser()._subparsers._group_actions[0].choices["run"]._actions:
        assert action.help, action.dest


def test_format_table_rejects_unknown_format():
    with pytest.raises(ValueError, match="csv or markdown"):
        format_table([("a", [1.0])], "xlsx")


def test_value_error_during_the_run_is_a_scene_error():
    # 0.449 passes the validator, but 200 particles of up to 30 um do not fit a 120 um die at that
    # fraction
    cfg = {
        "scene": {"kind": "die", "n_particles": 200, "die_diameter": 120e-6},
        "packing": {"insertion_solid_fraction": 0.449, "switch_fraction": 0.6, "seed": 1},
    }
    with pytest.raises(SceneError, match="during the run: random insertion"):
        run_scene(cfg, progress=False, threads=1)


def test_two_particle_collision_plot_and_no_table(tmp_path):
    cfg = {
        "scene": {"kind": "two_particle"},
        "contact": {"friction": 0.0},
        "protocol": {"mode": "collision", "impact_velocity": 0.1},
    }
    ds = run_scene(cfg, progress=False, threads=1)
    assert (
        0 < float(ds["kinetic_energy_after"]) < float(ds["kinetic_energy_before"])
    )  # damped (xi = 0.9)
    from multisinter.workflows.plots import plot_dataset

    assert plot_dataset(ds, tmp_path / "c.png").stat().st_size > 1000
    assert write_table(ds, tmp_path / "c.csv") is None and not (tmp_path / "c.csv").exists()
    _error({**cfg, "output": {"table": True}}, "output.table", "collision")
    _error(
        {**cfg, "protocol": {"mode": "collision", "max_strain": 1e-3}},
        "protocol.max_strain",
        "collision",
    )


# ------------------------------------------------------------------------------------------------
# sintering: two spheres at 1400 degC
# ------------------------------------------------------------------------------------------------
def test_two_particle_sintering_scene(tmp_path):
    ds = run_scene(
        SCENES / "two_particle_sintering_1400C.toml",
        progress=False,
        threads=1,
        overrides={"protocol": {"duration": 60.0}, "numerics": {"n_output": 12}},
    )
    assert ds.attrs["scene"] == "two_particle_sintering" and ds.sizes["time"] == 12
    assert math.isclose(ds.attrs["temperature"], 1673.15, rel_tol=1e-12)  # temperature_C = 1400
    assert ds.attrs["sintering_law"] == "coble_min" and ds.attrs["neck_cap"] == "creep"
    t = ds["time"].values
    # records are log-spaced up to the duration; each lands within one (scaled) step after its time
    assert np.all(np.diff(t) > 0) and 60.0 <= t[-1] < 60.0 * (1 + 1e-3) and t[0] < 1e-2
    a, delta = ds["neck_radius"].values, ds["penetration"].values
    R = 10e-6
    assert np.all(np.diff(a) >= 0) and a[-1] > 1.5 * a[0] > 0, "the neck grows monotonically"
    assert a[-1] < R * math.sin(math.radians(72.5))  # below the cap a_max = R sin(Psi/2)
    assert np.all(np.diff(delta) > 0) and delta[0] > 0, "the centres approach"
    # a pressed pair approaches faster than a free one
    pressed = run_scene(
        SCENES / "two_particle_sintering_1400C.toml",
        progress=False,
        threads=1,
        overrides={"protocol": {"duration": 60.0, "load": 1e-3}, "numerics": {"n_output": 3}},
    )
    assert float(pressed["penetration"][-1]) > float(ds["penetration"][-1])
    from multisinter.workflows.plots import plot_dataset

    assert plot_dataset(ds, tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"
    rows = write_table(ds, tmp_path / "s.csv").read_text().splitlines()
    assert rows[0].startswith("time [s],approach delta [m],neck radius [m]") and len(rows) == 13


def test_cli_runs_two_particle_sintering(tmp_path, capsys):
    out = tmp_path / "tps.nc"
    assert (
        cli.main(
            [
                "run",
                str(SCENES / "two_particle_sintering_1400C.toml"),
                "-o",
                str(out),
                "--threads",
                "1",
                "--no-progress",
                "--set",
                "protocol.duration=10.0",
                "--set",
                "numerics.n_output=4",
                "--set",
                "protocol.temperature_C=1300",
            ]
        )
        == 0
    )
    with xr.open_dataset(out) as ds:
        assert math.isclose(ds.attrs["temperature"], 1573.15) and ds.sizes["time"] == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tps.csv", "tps.nc", "tps.png"]
    # a spent step budget is a failed run (exit 1), not a traceback
    assert (
        cli.main(
            [
                "run",
                str(SCENES / "two_particle_sintering_1400C.toml"),
                "-o",
                str(tmp_path / "x.nc"),
                "--threads",
                "1",
                "--no-progress",
                "--set",
                "numerics.max_steps=10",
            ]
        )
        == 1
    )
    assert "max_steps = 10" in capsys.readouterr().err and not (tmp_path / "x.nc").exists()


# ------------------------------------------------------------------------------------------------
# hot pressing: the five stages of Fig. 9
# ------------------------------------------------------------------------------------------------
# 200 particles in a 100 um die, a 1 min hold, 2 records per stage; a larger inertia number keeps it
# short
SMALL_HP = {
    "scene": {"n_particles": 200, "die_diameter": 100e-6},
    "protocol": {"hold": 60.0},
    "numerics": {"n_output": 2, "min_steps_per_stage": 500, "inertia_target": 3e-3},
}


@pytest.fixture(scope="module")
def hp_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("hp")
    pk = d / "packing.nc"
    hp30 = run_scene(
        SCENES / "hot_pressing_hertz_30MPa.toml",
        progress=False,
        threads=1,
        overrides={**SMALL_HP, "output": {"packing": str(pk)}},
    )
    hp5 = run_scene(
        SCENES / "hot_pressing_hertz_5MPa.toml",
        progress=False,
        threads=1,
        overrides={**SMALL_HP, "packing": {"file": str(pk)}},
    )
    return hp30, hp5, load_scene(SCENES / "hot_pressing_hertz_30MPa.toml", overrides=SMALL_HP)


def _last_of(ds, stage):
    return int(np.flatnonzero(ds["stage"].values.astype(str) == stage)[-1])


def test_hot_pressing_stages_and_schedule(hp_runs):
    hp30, hp5, scene = hp_runs
    schedule = scene.kwargs["schedule"]
    names = ("loading", "heating", "sintering", "cooling", "unloading")
    assert schedule.names == names
    # 1400 degC, 20 K/min both ways: heating and cooling last 1380 K / (1/3 K/s) = 4140 s
    np.testing.assert_allclose(schedule.boundaries, [0, 60, 4200, 4260, 8400, 8460], rtol=1e-12)
    for ds, p in ((hp30, 30e6), (hp5, 5e6)):
        assert ds.attrs["n_particles"] == 200 and ds.sizes["time"] == 10
        stage = ds["stage"].values.astype(str)
        seen = [s for k, s in enumerate(stage) if k == 0 or s != stage[k - 1]]
        assert tuple(seen) == names, "stages in schedule order, each once"
        assert ds.attrs["stage_names"] == " ".join(names)
        from multisinter.workflows.plots import stages

        np.testing.assert_allclose(
            [b for _, b, _ in stages(ds)] + [stages(ds)[-1][2]], schedule.boundaries, rtol=1e-6
        )
        t, T = ds["time"].values, ds["temperature"].values
        assert np.all(np.diff(t) > 0) and math.isclose(t[-1], 8460.0, rel_tol=1e-6)
        np.testing.assert_allclose(T, schedule.temperature(t), rtol=1e-9)
        k = _last_of(ds, "heating")
        assert math.isclose(t[k], 4200.0, rel_tol=1e-9) and math.isclose(
            T[k], 1673.15, rel_tol=1e-9
        )
        assert np.all(T[stage == "sintering"] == 1673.15)
        pr = ds["pressure"].values
        assert np.all(pr[(stage != "loading") & (stage != "unloading")] == p)
        assert pr[_last_of(ds, "loading")] == p and pr[-1] == 0.0
        top = ds["punch_stress_top"].values[stage == "sintering"]
        assert np.all(np.abs(top - p) < 0.05 * p), "the servo holds the pressure"
        # no sintering below 0.5 T_m; necks only grow and survive cooling (bonded)
        bonds, neck = ds["bonded_contacts"].values, ds["mean_neck_radius"].values
        assert np.all(bonds[stage == "loading"] == 0) and np.all(neck[stage == "loading"] == 0)
        assert bonds[-1] > 100 and np.all(np.diff(bonds) >= 0)
        assert np.all(np.diff(neck[stage != "loading"]) >= 0) and neck[-1] > 1e-6
        rho = ds["relative_density"].values
        assert (
            rho[_last_of(ds, "sintering")]
            > rho[_last_of(ds, "heating")]
            > rho[_last_of(ds, "loading")]
            > 0.5
        )
    gain = [
        float(
            d["relative_density"][_last_of(d, "cooling")]
            - d["relative_density"][_last_of(d, "loading")]
        )
        for d in (hp30, hp5)
    ]
    assert gain[0] > gain[1] > 0, "30 MPa densifies more than 5 MPa"
    assert hp5.attrs["packing_file"].endswith("packing.nc")


def test_hot_pressing_plot_table_and_netcdf(hp_runs, tmp_path):
    hp30, hp5, _ = hp_runs
    from multisinter.workflows.plots import plot_dataset, plot_hot_pressing

    measured = [
        (4260.0, 0.66, "measured (illustrative)"),
        (8460.0, 0.67, "measured (illustrative)"),
    ]
    png = plot_hot_pressing(
        [hp30, hp5], tmp_path / "fig9.png", measured=measured, labels=["30 MPa", "5 MPa"]
    )
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plot_dataset(hp30, tmp_path / "one.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="labels"):
        plot_hot_pressing([hp30, hp5], tmp_path / "x.png", labels=["only one"])
    rows = write_table(hp30, tmp_path / "hp.csv").read_text().splitlines()
    assert rows[0].split(",")[:6] == [
        "time [s]",
        "stage",
        "temperature [K]",
        "target pressure [Pa]",
        "top punch stress [Pa]",
        "relative density",
    ]
    assert "mean neck radius [m]" in rows[0] and len(rows) == 11
    assert [r.split(",")[1] for r in rows[1:]][::2] == [
        "loading",
        "heating",
        "sintering",
        "cooling",
        "unloading",
    ]
    md = write_table(hp30, tmp_path / "hp.md").read_text().splitlines()
    assert md[1].split("|")[2] == ":---" and "| loading |" in md[2]
    nc = tmp_path / "hp.nc"
    hp30.to_netcdf(nc)
    with xr.open_dataset(nc) as back:
        assert list(back["stage"].values.astype(str)) == list(hp30["stage"].values.astype(str))
        assert back.attrs["stage_boundaries"] == hp30.attrs["stage_boundaries"]


# ------------------------------------------------------------------------------------------------
# sintering scenes: bad input
# ------------------------------------------------------------------------------------------------
TPS_SCENE = {"scene": {"kind": "two_particle_sintering"}}
HP_SCENE = {"scene": {"kind": "hot_pressing", "n_particles": 200, "die_diameter": 100e-6}}


def _with(base, **sections):
    out = {k: dict(v) for k, v in base.items()}
    for k, v in sections.items():
        out[k] = {**out.get(k, {}), **v}
    return out


def test_sintering_temperature_checks():
    # at or above the melting point (NiAl: T_m = 1911 K = 1637.85 degC)
    _error(
        _with(TPS_SCENE, protocol={"temperature": 1911.0}),
        "protocol.temperature",
        "1911.0 K",
        "melting point",
        key="protocol.temperature",
    )
    _error(
        _with(TPS_SCENE, protocol={"temperature_C": 1700}),
        "protocol.temperature_C",
        "1700.0 degC",
        "melting point",
        key="protocol.temperature_C",
    )
    _error(
        _with(TPS_SCENE, protocol={"temperature": 1800.0}, material={"melting_point_C": 1500}),
        "protocol.temperature",
        "1773.15 K",
    )
    _error(
        _with(TPS_SCENE, protocol={"temperature": 900.0}),
        "protocol.temperature",
        "T_switch",
        "955.5 K",
    )
    _error(
        _with(TPS_SCENE, protocol={"temperature_C": 1400, "temperature": 1673.15}),
        "protocol.temperature_C",
        "protocol.temperature [K]",
        "not both",
    )
    _error(
        _with(HP_SCENE, protocol={"T_sinter_C": 1650}),
        "protocol.T_sinter_C",
        "1650.0 degC",
        "melting point",
        key="protocol.T_sinter_C",
    )
    _error(
        _with(HP_SCENE, protocol={"T_sinter": 2000.0}),
        "protocol.T_sinter",
        "2000.0 K",
        key="protocol.T_sinter",
    )
    _error(_with(HP_SCENE, protocol={"T_sinter_C": 1400, "T_sinter": 1673.15}), "not both")
    _error(
        _with(HP_SCENE, protocol={"T_sinter_C": -300}),
        "protocol.T_sinter_C",
        "-300.0 degC",
        "> 0 K",
    )
    _error(_with(HP_SCENE, protocol={"T_sinter": "1400C"}), "protocol.T_sinter", "must be a number")
    s = load_scene(
        _with(
            HP_SCENE,
            protocol={
                "T_sinter_C": 1300,
                "heating_rate_K_per_min": 10.0,
                "cooling_rate_K_per_min": 30.0,
                "hold": 600.0,
            },
        )
    )
    st = s.kwargs["schedule"].stages
    assert math.isclose(st[1].T_end, 1573.15, rel_tol=1e-12) and math.isclose(
        st[1].duration, 1280 * 6.0
    )
    assert math.isclose(st[3].duration, 1280 * 2.0) and st[2].duration == 600.0


def test_sintering_unknown_and_foreign_keys():
    _error(
        _with(TPS_SCENE, protocol={"temperatur": 1600.0}),
        "protocol.temperatur",
        "did you mean protocol.temperature",
        key="protocol.temperatur",
    )
    _error(
        _with(HP_SCENE, protocol={"heating_rate": 0.3}),
        "did you mean protocol.heating_rate_K_per_min",
    )
    _error(
        _with(HP_SCENE, protocol={"temperature_C": 1400}),
        "protocol.temperature_C",
        "not used by a hot_pressing scene",
        key="protocol.temperature_C",
    )
    _error(
        _with(TPS_SCENE, protocol={"T_sinter_C": 1400}),
        "protocol.T_sinter_C",
        "not used by a two_particle_",
    )
    _error(_with(TPS_SCENE, protocol={"pressure": 1e6}), "protocol.pressure", "not used")
    _error(
        _with(TPS_SCENE, numerics={"safety": 0.1}),
        "numerics.safety",
        "not used by a two_particle_sintering",
    )
    _error(_with(TPS_SCENE, packing={"seed": 1}), "section [packing] is not used")
    _error(
        _with(HP_SCENE, numerics={"expected_strain": 0.1}),
        "numerics.expected_strain",
        "only by die",
    )
    _error(_with(HP_SCENE, numerics={"max_steps": 10}), "numerics.max_steps", "not used")
    _error(
        {"scene": {"kind": "die"}, "contact": {"sintering_law": "paper"}},
        "contact.sintering_law",
        "not used by a die scene",
    )
    _error(
        {"scene": {"kind": "die", "die_expansion": 0.0}},
        "scene.die_expansion",
        "only by hot_pressing",
    )
    _error(
        {"scene": {"kind": "two_particle"}, "protocol": {"temperature": 1600.0}},
        "protocol.temperature",
    )


def test_sintering_option_values():
    _error(
        _with(TPS_SCENE, contact={"sintering_law": "papr"}),
        "contact.sintering_law",
        "did you mean 'paper'",
    )
    _error(
        _with(TPS_SCENE, contact={"neck_cap": "stopp"}), "contact.neck_cap", "did you mean 'stop'"
    )
    _error(
        _with(TPS_SCENE, contact={"neck_coefficient": 2}), "contact.neck_coefficient"
    )  # the former option
    _error(_with(HP_SCENE, scene={"die_expansion": -1e-6}), "scene.die_expansion", "-1e-06")
    _error(
        _with(TPS_SCENE, protocol={"initial_overlap": 0.2}), "protocol.initial_overlap", "(0, 0.1)"
    )
    _error(_with(TPS_SCENE, protocol={"load": -1.0}), "protocol.load", ">= 0")
    _error(_with(HP_SCENE, protocol={"hold": 0.0}), "protocol.hold", "> 0")
    _error(
        _with(HP_SCENE, protocol={"cooling_rate_K_per_min": -20.0}),
        "protocol.cooling_rate_K_per_min",
    )
    _error(
        _with(HP_SCENE, numerics={"min_steps_per_stage": 0}), "numerics.min_steps_per_stage", ">= 1"
    )
    _error(_with(HP_SCENE, scene={"die_diameter": 40e-6}), "scene.die_diameter", "too small")
    s = load_scene(
        _with(
            TPS_SCENE,
            contact={"sintering_law": "paper", "neck_cap": "stop"},
            numerics={"chunk_steps": 50},
        )
    )
    assert (s.kwargs["sintering_law"], s.kwargs["neck_cap"], s.kwargs["chunk_steps"]) == (
        "paper",
        "stop",
        50,
    )
    assert s.contact.elastic == "hertz" and s.table  # a table by default
    hp = load_scene(_with(HP_SCENE, scene={"die_expansion": 0.0}))
    assert hp.kwargs["die_expansion"] == 0.0 and hp.packing_kw["n_particles"] == 200
