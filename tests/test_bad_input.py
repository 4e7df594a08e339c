"""Every bad input is refused before work starts (issue 16): malformed scene and workflow files,
run folders and command lines. Each case asserts exit status 2 from ``workflows.cli.main``, the
``section.key`` (or option, or path) in the message, no traceback, and that nothing was written:
the folder the case runs in holds exactly what it held before (no output file, no run folder, no
temporary or probe file). Nothing here runs a simulation; the whole file takes seconds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from multisinter.dem.atomic import write_atomic
from multisinter.dem.scenes import MAX_PARTICLES
from multisinter.workflows import cli, outputs, scenefile
from multisinter.workflows.errors import SceneError

ROOT = Path(__file__).resolve().parents[1]

TP = '[scene]\nkind = "two_particle"\n'
DIE = '[scene]\nkind = "die"\n'
PER = '[scene]\nkind = "periodic"\n[protocol]\nstrain_rate_zz = -1.0\n'
HIST = DIE + '[packing]\ndistribution = "histogram"\n'
MS = '[workflow]\nkind = "multiscale"\n'
TABLE = MS + '[homogenization]\nmaterial = "table"\n'
SW = '[workflow]\nkind = "sweep"\n[sweep]\ntask = "two_particle_sintering"\n'
PC = '[workflow]\nkind = "sweep"\n[sweep]\ntask = "periodic_compression"\n'
RVE = '[workflow]\nkind = "sweep"\n[sweep]\ntask = "rve_case"\n'
OCD = '[workflow]\nkind = "sweep"\n[sweep]\ntask = "olevsky_closed_die"\n'
HUGE = str(10**400)  # a TOML integer beyond the float range


def _tree(folder: Path):
    return sorted((str(p.relative_to(folder)), p.is_dir()) for p in folder.rglob("*"))


def _main(argv) -> int:
    try:
        return cli.main([str(a) for a in argv])
    except SystemExit as e:  # argparse: usage errors
        return e.code


def _refused(tmp, capsys, argv, fragments):
    before = _tree(tmp)
    rc = _main(argv)
    err = capsys.readouterr().err
    assert rc == 2, (rc, err)
    for f in fragments:
        assert f.format(tmp=tmp) in err, (f, err)
    assert "Traceback" not in err, err
    assert _tree(tmp) == before, "something was written"
    return err


# ------------------------------------------------------------------------------------------------
# files: (id, command, file content, extra arguments, fragments of the message)
# ------------------------------------------------------------------------------------------------
FILES = [
    # 1. non-finite entries inside lists, and integers beyond the float range
    (
        "bin_edges_nan",
        "run",
        HIST + "bin_edges = [10e-6, nan, 30e-6]\ncounts = [1, 2]\n",
        (),
        ["packing.bin_edges", "entry 2 of 3", "finite"],
    ),
    (
        "bin_edges_inf",
        "run",
        HIST + "bin_edges = [10e-6, 20e-6, inf]\ncounts = [1, 2]\n",
        (),
        ["packing.bin_edges", "entry 3 of 3"],
    ),
    (
        "counts_inf",
        "run",
        HIST + "bin_edges = [10e-6, 20e-6, 30e-6]\ncounts = [1, inf]\n",
        (),
        ["packing.counts", "finite"],
    ),
    (
        "counts_negative",
        "run",
        HIST + "bin_edges = [10e-6, 20e-6, 30e-6]\ncounts = [-1, 2]\n",
        (),
        ["packing.counts", ">= 0"],
    ),
    (
        "bin_edges_one_entry",
        "run",
        HIST + "bin_edges = [10e-6]\ncounts = []\n",
        (),
        ["packing.bin_edges"],
    ),
    (
        "strain_rate_nan",
        "run",
        '[scene]\nkind = "periodic"\n[protocol]\n'
        "strain_rate = [[0, 0, 0], [0, 0, 0], [0, 0, nan]]\n",
        (),
        ["protocol.strain_rate", "row 3, column 3"],
    ),
    (
        "strain_rate_huge_int",
        "run",
        '[scene]\nkind = "periodic"\n[protocol]\n'
        f"strain_rate = [[{HUGE}, 0, 0], [0, 0, 0], [0, 0, -1]]\n",
        (),
        ["protocol.strain_rate", "finite"],
    ),
    (
        "strain_rate_zz_inf",
        "run",
        '[scene]\nkind = "periodic"\n[protocol]\nstrain_rate_zz = -inf\n',
        (),
        ["protocol.strain_rate_zz", "finite"],
    ),
    (
        "pressure_huge_int",
        "run",
        DIE + f"[protocol]\npressure = {HUGE}\n",
        (),
        ["protocol.pressure", "finite"],
    ),
    (
        "grid_temperature_nan",
        "sweep",
        SW + "[sweep.grid]\ntemperature = [1500.0, nan]\n",
        (),
        ["sweep.grid.temperature", "finite"],
    ),
    (
        "grid_radius_inf",
        "sweep",
        SW + "[sweep.grid]\nradius = [5e-6, inf]\n",
        (),
        ["sweep.grid.radius", "finite"],
    ),
    (
        "fixed_duration_nan",
        "sweep",
        SW + "[sweep.fixed]\nduration = nan\n",
        (),
        ["sweep.fixed.duration", "finite"],
    ),
    (
        "homogenization_pressures_inf",
        "multiscale",
        TABLE + "pressures = [5e6, inf]\n",
        (),
        ["homogenization.pressures", "finite"],
    ),
    (
        "density_bins_nan",
        "multiscale",
        TABLE + "[homogenization.identify]\ndensity_bins = [0.7, nan]\n",
        (),
        ["homogenization.identify.density_bins", "finite"],
    ),
    ("fem_rtol_nan", "multiscale", MS + "[fem]\nrtol = nan\n", (), ["fem.rtol", "finite"]),
    (
        "set_list_inf",
        "run",
        HIST + "bin_edges = [10e-6, 20e-6, 30e-6]\ncounts = [1, 2]\n",
        ("--set", "packing.bin_edges=[1e-5, inf, 3e-5]"),
        ["packing.bin_edges", "finite"],
    ),
    # 2. particle and record counts
    (
        "n_particles_1e9",
        "run",
        DIE + "n_particles = 1000000000\n",
        (),
        ["scene.n_particles", "1,000,000"],
    ),
    (
        "n_particles_int64",
        "run",
        DIE + "n_particles = 100000000000000000000\n",
        (),
        ["scene.n_particles"],
    ),
    (
        "set_n_particles_1e9",
        "run",
        PER,
        ("--set", "scene.n_particles=1000000000"),
        ["scene.n_particles"],
    ),
    (
        "homogenization_n_particles",
        "multiscale",
        TABLE + "n_particles = 1000000000\n",
        (),
        ["homogenization.n_particles", "1,000,000"],
    ),
    (
        "fixed_n_particles",
        "sweep",
        PC + "[sweep.fixed]\nn_particles = 1000000000\n",
        (),
        ["sweep.fixed.n_particles"],
    ),
    (
        "grid_n_particles",
        "sweep",
        PC + "[sweep.grid]\nn_particles = [60, 1000000000]\n",
        (),
        ["sweep.grid.n_particles", "entry 2 of 2"],
    ),
    (
        "rve_n_particles",
        "sweep",
        RVE + '[sweep.fixed]\ncontrol = "hydrostatic"\nn_particles = 5000000\n',
        (),
        ["sweep.fixed.n_particles"],
    ),
    ("n_output_1e9", "run", DIE + "[numerics]\nn_output = 1000000000\n", (), ["numerics.n_output"]),
    (
        "packing_file_is_a_folder",
        "run",
        DIE + '[packing]\nfile = "."\n',
        (),
        ["packing.file", "is a folder"],
    ),
    (
        "die_too_wide_for_fill",
        "run",
        DIE + "die_diameter = 0.1\n",
        (),
        ["scene.die_diameter", "one particle"],
    ),
    (
        "grid_too_many_tasks",
        "sweep",
        SW + "[sweep.grid]\n"
        f"temperature = {[1500.0 + i for i in range(100)]}\nradius = "
        f"{[1e-6 * (i + 1) for i in range(100)]}\n"
        f"load = {[1e-6 * i for i in range(11)]}\n",
        (),
        ["sweep.grid", "110,000 tasks"],
    ),
    # 4. a key given twice names section.key
    ("duplicate_scene_kind", "run", TP + 'kind = "die"\n', (), ["scene.kind", "twice"]),
    (
        "duplicate_material_key",
        "run",
        TP + "[material]\nyoungs_modulus = 1e11\nyoungs_modulus = 2e11\n",
        (),
        ["material.youngs_modulus", "line 5"],
    ),
    (
        "duplicate_table",
        "run",
        TP + "[numerics]\nsafety = 0.1\n[numerics]\nsafety = 0.2\n",
        (),
        ["numerics", "twice"],
    ),
    (
        "duplicate_last_line",
        "run",
        TP + "radius = 1e-5\nradius = 2e-5",
        (),
        ["scene.radius", "twice"],
    ),
    ("duplicate_fem_key", "multiscale", MS + "[fem]\nnr = 2\nnr = 4\n", (), ["fem.nr", "twice"]),
    (
        "duplicate_grid_key",
        "sweep",
        SW + "[sweep.grid]\ntemperature = [1500.0]\ntemperature = [1600.0]\n",
        (),
        ["sweep.grid.temperature", "twice"],
    ),
    # 5. workflow values by value
    ("fem_nr_zero", "multiscale", MS + "[fem]\nnr = 0\n", (), ["fem.nr", ">= 1"]),
    (
        "fem_element",
        "multiscale",
        MS + '[fem]\nelement = "hex"\n',
        (),
        ["fem.element", "tri, quad"],
    ),
    ("fem_order", "multiscale", MS + "[fem]\norder = 3\n", (), ["fem.order", "1, 2"]),
    ("fem_refine", "multiscale", MS + "[fem]\nrefine = 10\n", (), ["fem.refine"]),
    (
        "fem_too_many_cells",
        "multiscale",
        MS + "[fem]\nnr = 2000\nnz = 1000\n",
        (),
        ["fem.nr", "cells"],
    ),
    (
        "fem_compaction_stages",
        "multiscale",
        MS + '[fem]\ncompaction_stages = ["loadin"]\n',
        (),
        ["fem.compaction_stages", "did you mean 'loading'"],
    ),
    ("fem_intorder", "multiscale", MS + "[fem]\nintorder = 40\n", (), ["fem.intorder"]),
    (
        "fem_fill_density",
        "multiscale",
        MS + "[fem]\nfill_density = 1.5\n",
        (),
        ["fem.fill_density"],
    ),
    ("fem_grading", "multiscale", MS + "[fem]\ngrading_r = -1.0\n", (), ["fem.grading_r"]),
    ("fem_method", "multiscale", MS + '[fem]\nmethod = "rk4"\n', (), ["fem.method"]),
    ("fem_vtu_type", "multiscale", MS + '[fem]\nvtu = "yes"\n', (), ["fem.vtu", "true or false"]),
    (
        "homogenization_seeds",
        "multiscale",
        TABLE + "seeds = [-1]\n",
        (),
        ["homogenization.seeds", ">= 0"],
    ),
    (
        "homogenization_temperature",
        "multiscale",
        TABLE + "temperature = 3000.0\n",
        (),
        ["homogenization.temperature", "melting point"],
    ),
    (
        "homogenization_final_density",
        "multiscale",
        TABLE + "final_density = 1.5\n",
        (),
        ["homogenization.final_density"],
    ),
    (
        "homogenization_pressures_empty",
        "multiscale",
        TABLE + "pressures = []\n",
        (),
        ["homogenization.pressures", "non-empty"],
    ),
    (
        "homogenization_unknown_option",
        "multiscale",
        TABLE + "n_particle = 300\n",
        (),
        ["homogenization.n_particle", "did you mean homogenization.n_particles"],
    ),
    (
        "identify_bin_width",
        "multiscale",
        TABLE + "[homogenization.identify]\nbin_width = -0.01\n",
        (),
        ["homogenization.identify.bin_width"],
    ),
    (
        "identify_density_bins_order",
        "multiscale",
        TABLE + "[homogenization.identify]\ndensity_bins = [0.8, 0.7]\n",
        (),
        ["homogenization.identify.density_bins", "increasing"],
    ),
    (
        "fixed_duration_negative",
        "sweep",
        SW + "[sweep.fixed]\nduration = -1.0\n",
        (),
        ["sweep.fixed.duration", "> 0"],
    ),
    (
        "fixed_n_output_string",
        "sweep",
        SW + '[sweep.fixed]\nn_output = "20"\n',
        (),
        ["sweep.fixed.n_output", "without quotes"],
    ),
    (
        "grid_empty_list",
        "sweep",
        SW + "[sweep.grid]\ntemperature = []\n",
        (),
        ["sweep.grid.temperature", "non-empty"],
    ),
    (
        "grid_not_a_list",
        "sweep",
        SW + "[sweep.grid]\ntemperature = 1500.0\n",
        (),
        ["sweep.grid.temperature"],
    ),
    (
        "grid_temperature_melts",
        "sweep",
        SW + "[sweep.grid]\ntemperature = [1500.0, 3000.0]\n",
        (),
        ["sweep.grid.temperature", "melting point"],
    ),
    (
        "fixed_material_value",
        "sweep",
        SW + "[sweep.fixed.material]\nyoungs_modulus = -1.0\n",
        (),
        ["sweep.fixed.material.youngs_modulus"],
    ),
    (
        "rve_control_misspelt",
        "sweep",
        RVE + '[sweep.fixed]\ncontrol = "hydrostatc"\n',
        (),
        ["sweep.fixed.control", "did you mean 'hydrostatic'"],
    ),
    (
        "ocd_protocol_value",
        "sweep",
        OCD + "[sweep.fixed.protocol]\npressure = -1.0\n",
        (),
        ["sweep.fixed.protocol.pressure"],
    ),
    (
        "ocd_grid_fill_density",
        "sweep",
        OCD + "[sweep.grid]\nfill_density = [0.6, 1.5]\n",
        (),
        ["sweep.grid.fill_density", "entry 2 of 2"],
    ),
    (
        "cluster_scheduler_format",
        "sweep",
        SW + '[cluster]\nscheduler = "not an address"\n',
        (),
        ["cluster.scheduler"],
    ),
    (
        "cluster_n_workers",
        "sweep",
        SW + "[cluster]\nn_workers = 100000\n",
        (),
        ["cluster.n_workers", "256"],
    ),
    ("cluster_retries", "sweep", SW + "[cluster]\nretries = -1\n", (), ["cluster.retries"]),
    # classes handled before: unknown keys, misspelt sections, types, ranges, kinds, TOML syntax
    (
        "unknown_key",
        "run",
        TP + "[material]\nyoungs_modulu = 1e9\n",
        (),
        ["material.youngs_modulu", "did you mean material.youngs_modulus"],
    ),
    (
        "misspelt_section",
        "run",
        TP + '[matrial]\npreset = "NiAl"\n',
        (),
        ["[matrial]", "did you mean [material]"],
    ),
    (
        "misspelt_kind",
        "run",
        '[scene]\nkind = "two_particles"\n',
        (),
        ["scene.kind", "did you mean 'two_particle'"],
    ),
    (
        "quoted_number",
        "run",
        TP + '[material]\nyoungs_modulus = "183e9"\n',
        (),
        ["material.youngs_modulus", "without quotes"],
    ),
    (
        "poisson_half",
        "run",
        TP + "[material]\npoisson_ratio = 0.5\n",
        (),
        ["material.poisson_ratio"],
    ),
    ("negative_radius", "run", TP + "radius = -1e-6\n", (), ["scene.radius", "> 0"]),
    (
        "key_of_other_kind",
        "run",
        TP + "[protocol]\npressure = 30e6\n",
        (),
        ["protocol.pressure", "not used by a two_particle scene"],
    ),
    ("not_toml", "run", "[scene]\nkind = two_particle\n", (), ["not valid TOML"]),
    (
        "celsius_and_kelvin",
        "multiscale",
        MS + "[protocol]\nT_sinter = 1673.15\nT_sinter_C = 1400\n",
        (),
        ["protocol.T_sinter_C", "not both"],
    ),
    (
        "workflow_kind_missing",
        "sweep",
        '[sweep]\ntask = "two_particle_sintering"\n',
        (),
        ["workflow.kind", "missing"],
    ),
    ("multiscale_on_sweep", "multiscale", SW, (), ["workflow.kind"]),
    (
        "output_escapes",
        "multiscale",
        MS + '[output]\nreport = "../elsewhere"\n',
        (),
        ["output.report", "leaves the output folder"],
    ),
    (
        "task_is_a_module",
        "sweep",
        '[workflow]\nkind = "sweep"\n[sweep]\ntask = "os:system"\n',
        (),
        ["sweep.task"],
    ),
    # command-line options
    ("set_without_value", "run", TP, ("--set", "scene.radius"), ["SECTION.KEY=VALUE"]),
    ("set_three_parts", "run", TP, ("--set", "scene.radius.x=1"), ["SECTION.KEY=VALUE"]),
    (
        "set_unknown_key",
        "run",
        TP,
        ("--set", "scene.radus=1e-5"),
        ["scene.radus", "did you mean scene.radius"],
    ),
    ("set_nan", "run", TP, ("--set", "scene.radius=nan"), ["scene.radius", "finite"]),
    ("threads_zero", "run", TP, ("--threads", "0"), ["--threads", ">= 1"]),
    ("threads_word", "run", TP, ("--threads", "two"), ["--threads", "whole number"]),
    ("threads_too_many", "run", TP, ("--threads", "100000"), ["--threads 100000", "at most"]),
    ("workers_zero", "sweep", SW, ("--workers", "0"), ["--workers", ">= 1"]),
    ("workers_too_many", "sweep", SW, ("--workers", "100000"), ["--workers", "<= 256"]),
    ("retries_negative", "sweep", SW, ("--retries", "-1"), ["--retries"]),
    (
        "workers_with_scheduler",
        "sweep",
        SW,
        ("--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"),
        ["--workers 2", "--scheduler"],
    ),
    (
        "scheduler_file_missing",
        "multiscale",
        MS,
        ("--scheduler", "{tmp}/nope.json"),
        ["--scheduler", "no such scheduler file"],
    ),
    ("scheduler_address", "sweep", SW, ("--scheduler", "htp//x"), ["--scheduler"]),
]


@pytest.mark.parametrize("case", FILES, ids=[c[0] for c in FILES])
def test_bad_file_or_option_is_refused_before_work(tmp_path, capsys, case):
    _, cmd, text, extra, fragments = case
    src = tmp_path / "in.toml"
    src.write_text(text)
    out = tmp_path / ("o.nc" if cmd == "run" else "run")
    _refused(
        tmp_path,
        capsys,
        [cmd, src, "-o", out, "--no-progress", *[a.format(tmp=tmp_path) for a in extra]],
        fragments,
    )


# ------------------------------------------------------------------------------------------------
# 3. files that are no text files, or cannot be read
# ------------------------------------------------------------------------------------------------
def _png(tmp):
    p = tmp / "scene.toml"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    return p


def _latin1(tmp):
    p = tmp / "scene.toml"
    p.write_bytes(b'[scene]\nkind = "two_particle"\ndescription = "caf\xe9"\n')
    return p


def _nul(tmp):
    p = tmp / "wf.toml"
    p.write_bytes(b'[workflow]\nkind = "sweep"\n\x00\x00\x00')
    return p


def _folder(tmp):
    (tmp / "adir.toml").mkdir()
    return tmp / "adir.toml"


def _huge(tmp):
    p = tmp / "big.toml"
    p.write_bytes(TP.encode() + b"#" * (10 * 2**20) + b"\n")
    return p


READ = [
    ("binary_scene", "run", _png, ["scene.toml", "binary file"]),
    ("latin1_scene", "run", _latin1, ["scene.toml", "not UTF-8", "0xe9"]),
    ("binary_workflow", "sweep", _nul, ["wf.toml", "binary file"]),
    ("folder_as_scene", "run", _folder, ["adir.toml", "is a folder"]),
    (
        "folder_as_workflow",
        "multiscale",
        _folder,
        ["adir.toml", "is a folder, not a workflow file"],
    ),
    (
        "missing_scene",
        "run",
        lambda tmp: tmp / "missing.toml",
        ["missing.toml", "no such scene file"],
    ),
    (
        "missing_workflow",
        "sweep",
        lambda tmp: tmp / "missing.toml",
        ["missing.toml", "no such workflow file"],
    ),
    ("oversized_scene", "run", _huge, ["big.toml", "larger than 10 MiB"]),
]


@pytest.mark.parametrize("case", READ, ids=[c[0] for c in READ])
def test_unreadable_file_is_refused(tmp_path, capsys, case):
    _, cmd, make, fragments = case
    src = make(tmp_path)
    out = tmp_path / ("o.nc" if cmd == "run" else "run")
    _refused(tmp_path, capsys, [cmd, src, "-o", out], fragments)


def test_file_without_read_permission(tmp_path, capsys):
    src = tmp_path / "locked.toml"
    src.write_text(TP)
    src.chmod(0)
    try:
        if os.access(src, os.R_OK):
            pytest.skip("running with privileges that read any file (root)")
        _refused(
            tmp_path,
            capsys,
            ["run", src, "-o", tmp_path / "o.nc"],
            ["locked.toml", "permission denied"],
        )
    finally:
        src.chmod(0o644)


def test_file_that_fails_to_read(tmp_path, capsys):
    """A file that exists but whose read fails (an I/O error) -- /proc/self/mem, even for root."""
    if not Path("/proc/self/mem").exists():
        pytest.skip("no /proc")
    _refused(
        tmp_path,
        capsys,
        ["run", "/proc/self/mem", "-o", tmp_path / "o.nc"],
        ["/proc/self/mem", "cannot read"],
    )


# ------------------------------------------------------------------------------------------------
# 6. a damaged run folder for `multisinter report`
# ------------------------------------------------------------------------------------------------
GOOD_MANIFEST = {
    "workflow": "w",
    "material": "olevsky",
    "fem": "fem/die.nc",
    "table": "constitutive_table.nc",
    "stages": {},
}


def _run_folder(tmp, manifest, fem=b"CDF\x01 not really"):
    run = tmp / "run"
    (run / "fem").mkdir(parents=True)
    (run / "fem" / "die.nc").write_bytes(fem)
    (run / "constitutive_table.nc").write_bytes(b"CDF\x01 not really")
    if manifest is not None:
        (run / "manifest.json").write_bytes(
            manifest if isinstance(manifest, bytes) else json.dumps(manifest).encode()
        )
    return run


REPORT = [
    (
        "manifest_truncated",
        json.dumps(GOOD_MANIFEST)[:25].encode(),
        (),
        ["manifest.json", "not valid JSON"],
    ),
    ("manifest_binary", b"\x89PNG\r\n\x1a\n\xff\xfe", (), ["manifest.json", "not UTF-8"]),
    ("manifest_empty", b"", (), ["manifest.json", "not valid JSON"]),
    ("manifest_a_list", b"[1, 2]", (), ["manifest.json", "JSON object"]),
    (
        "manifest_without_fem",
        {k: v for k, v in GOOD_MANIFEST.items() if k != "fem"},
        (),
        ["manifest.json", "'fem'"],
    ),
    (
        "manifest_names_missing_file",
        {**GOOD_MANIFEST, "table": "nope.nc"},
        (),
        ["manifest table", "nope.nc"],
    ),
    (
        "manifest_path_escapes",
        {**GOOD_MANIFEST, "fem": "../../etc/passwd"},
        (),
        ["manifest fem", "leaves"],
    ),
    (
        "manifest_bad_number",
        {**GOOD_MANIFEST, "pressure": "30 MPa"},
        (),
        ["manifest.json", "pressure"],
    ),
    ("result_not_netcdf", GOOD_MANIFEST, (), ["manifest fem", "cannot read", "die.nc"]),
    (
        "report_dir_under_a_file",
        GOOD_MANIFEST,
        ("-o", "{tmp}/run/fem/die.nc/report"),
        ["-o", "is a file"],
    ),
]


@pytest.mark.parametrize("case", REPORT, ids=[c[0] for c in REPORT])
def test_damaged_run_folder_is_refused_by_report(tmp_path, capsys, case):
    _, manifest, extra, fragments = case
    run = _run_folder(tmp_path, manifest)
    _refused(tmp_path, capsys, ["report", run, *[a.format(tmp=tmp_path) for a in extra]], fragments)


def test_report_of_a_missing_or_empty_folder(tmp_path, capsys):
    _refused(tmp_path, capsys, ["report", tmp_path / "nothing"], ["nothing", "no such run folder"])
    _refused(tmp_path, capsys, ["report", tmp_path], ["no manifest.json"])


# ------------------------------------------------------------------------------------------------
# 7. output locations that cannot be written, found before any work
# ------------------------------------------------------------------------------------------------
def _a_file(tmp):
    f = tmp / "afile"
    f.write_text("x")
    return f


def _existing_folder(tmp, name):
    (tmp / name).mkdir(parents=True)
    return tmp / name


def _run_with_file(tmp, name):
    (tmp / "run").mkdir()
    (tmp / "run" / name).write_text("x")
    return tmp / "run"


OUTPUTS = [
    (
        "run_parent_is_a_file",
        "run",
        TP,
        lambda tmp: _a_file(tmp) / "o.nc",
        ["-o", "afile", "is a file"],
    ),
    ("run_no_suffix", "run", TP, lambda tmp: tmp / "result", ["-o", "give the netCDF file name"]),
    (
        "run_output_is_a_folder",
        "run",
        TP,
        lambda tmp: _existing_folder(tmp, "res.nc"),
        ["-o", "is a folder"],
    ),
    (
        "run_plot_is_a_folder",
        "run",
        TP,
        lambda tmp: _existing_folder(tmp, "o.png").with_suffix(".nc"),
        ["-o", "o.png", "--no-plot"],
    ),
    (
        "sweep_parent_is_a_file",
        "sweep",
        SW,
        lambda tmp: _a_file(tmp) / "sub" / "run",
        ["-o", "afile", "is a file"],
    ),
    ("sweep_output_is_a_file", "sweep", SW, _a_file, ["-o", "afile", "not a folder"]),
    (
        "multiscale_parent_is_a_file",
        "multiscale",
        MS,
        lambda tmp: _a_file(tmp) / "run",
        ["-o", "afile"],
    ),
    (
        "multiscale_table_is_a_folder",
        "multiscale",
        MS,
        lambda tmp: _existing_folder(tmp, "run/constitutive_table.nc").parent,
        ["output.table", "is a folder"],
    ),
    (
        "multiscale_fem_is_a_file",
        "multiscale",
        MS + '[output]\nfem = "results"\n',
        lambda tmp: _run_with_file(tmp, "results"),
        ["output.fem", "not a folder"],
    ),
]


@pytest.mark.parametrize("case", OUTPUTS, ids=[c[0] for c in OUTPUTS])
def test_unwritable_output_is_refused_before_work(tmp_path, capsys, case):
    _, cmd, text, make_out, fragments = case
    src = tmp_path / "in.toml"
    src.write_text(text)
    out = make_out(tmp_path)
    assert isinstance(out, Path) and tmp_path in out.parents, (
        out
    )  # a case never writes outside tmp_path
    _refused(tmp_path, capsys, [cmd, src, "-o", out, "--no-progress"], fragments)


@pytest.mark.parametrize("cmd", ["run", "sweep", "multiscale", "report"])
def test_read_only_output_folder_is_refused_before_work(tmp_path, capsys, monkeypatch, cmd):
    """A folder nobody may write (a probe file cannot be created): simulated so that the test also
    holds for root, which writes through permission bits."""
    ro = tmp_path / "ro"
    ro.mkdir()
    real = outputs._probe

    def probe(folder):
        if Path(folder).resolve() == ro.resolve():
            raise PermissionError(13, "Permission denied")
        return real(folder)

    monkeypatch.setattr(outputs, "_probe", probe)
    src = tmp_path / "in.toml"
    src.write_text({"run": TP, "sweep": SW, "multiscale": MS, "report": TP}[cmd])
    if cmd == "report":
        run = _run_folder(tmp_path, GOOD_MANIFEST)
        argv = ["report", run, "-o", ro / "report"]
    else:
        argv = [cmd, src, "-o", ro / ("o.nc" if cmd == "run" else "new/run"), "--no-progress"]
    _refused(tmp_path, capsys, argv, ["-o", "ro", "not writable", "Permission denied"])


def test_really_read_only_folders(tmp_path, capsys):
    """The same with a folder this process really cannot write: chmod 555 (not for root) or /sys."""
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    src = tmp_path / "in.toml"
    src.write_text(TP)
    try:
        candidates = [ro] + [Path("/sys")] * Path("/sys").is_dir()
        folder = next((c for c in candidates if outputs.unwritable(c, folder=True)), None)
        if folder is None:
            pytest.skip("every folder is writable here")
        err = _refused(
            tmp_path, capsys, ["run", src, "-o", folder / "o.nc"], ["-o", "not writable"]
        )
        assert "multisinter-probe" not in err and ".part" not in err
    finally:
        ro.chmod(0o755)


def test_write_atomic_names_the_users_file_not_the_temporary_one(tmp_path, monkeypatch):
    import tempfile

    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied", str(tmp_path / ".o.nc.xyz.part"))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(OSError) as e:
        write_atomic(tmp_path / "o.nc", lambda tmp: None)
    assert "o.nc" in str(e.value) and ".part" not in str(e.value)


# ------------------------------------------------------------------------------------------------
# the installed program (python -m multisinter is the same program as `multisinter`)
# ------------------------------------------------------------------------------------------------
SCRIPT = Path(sys.executable).with_name("multisinter")  # the console script of this environment
SUBPROCESS = [
    (
        "duplicate_key",
        "run",
        TP + "radius = 1e-5\nradius = 2e-5\n",
        ["scene.radius", "twice"],
        True,
    ),
    ("binary_workflow", "multiscale", "\x00\x01\x02", ["binary file"], False),
]


@pytest.mark.parametrize("case", SUBPROCESS, ids=[c[0] for c in SUBPROCESS])
def test_the_program_exits_2_without_a_traceback(tmp_path, case):
    """The installed ``multisinter`` (this checkout first on the path) and ``python -m
    multisinter``."""
    _, cmd, text, fragments, installed = case
    src = tmp_path / "in.toml"
    src.write_text(text)
    before = _tree(tmp_path)
    out = tmp_path / ("o.nc" if cmd == "run" else "run")
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    prog = (
        [str(SCRIPT)] if installed and SCRIPT.is_file() else [sys.executable, "-m", "multisinter"]
    )
    r = subprocess.run(
        [*prog, cmd, str(src), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env=env,
    )
    assert r.returncode == 2, r.stderr
    for f in fragments:
        assert f in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert _tree(tmp_path) == before


def test_scene_api_rules():
    """The rules hold for scene dicts too (the Python API), not only for files."""
    with pytest.raises(SceneError) as e:
        scenefile.load_scene({"scene": {"kind": "die", "n_particles": MAX_PARTICLES + 1}})
    assert e.value.key == "scene.n_particles"
    with pytest.raises(SceneError) as e:
        scenefile.load_scene(
            {
                "scene": {"kind": "die"},
                "packing": {
                    "distribution": "histogram",
                    "bin_edges": [1e-5, float("nan"), 3e-5],
                    "counts": [1.0, 1.0],
                },
            }
        )
    assert e.value.key == "packing.bin_edges"
