"""The default multiscale workflow on its real path, with tiny settings: RVE sweep -> identification
-> constitutive table (netCDF) -> FE die model with ``TableMaterial`` -> report, and its resume.

The shipped ``multiscale_nial_30MPa.toml`` is run with overrides that make it cheap: 250-particle
RVEs, one packing seed, short density spans (free sintering to 0.655, the rest to 0.75), a 5-minute
hold (the specimen leaves the 0.75 table in it: flagged and counted; a table that ends far below
the densities of a long hold is clamped so much that the specimen runs away to rho = 1), the RVE
runs in this process (no dask: the cluster path is tested in test_workflows_pipeline.py), a 2x2 FE
mesh with loose step control, the Coble law ("coble_min"; the paper's law, the default, densifies
~4x faster and takes the 0.75 table's specimen to rho = 1 within the 5-minute hold). One numba
thread (the machine is shared). The DEM is deterministic
for a seed and one thread, so the resumed run must give bit-identical numbers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from multisinter import workflows  # noqa: F401 - ds.sinter
from multisinter.homogenization.table import table_coverage
from multisinter.workflows.pipeline import PipelineError, run_multiscale
from multisinter.workflows.workflow import load_workflow

SCENES = Path(__file__).resolve().parents[1] / "workflows" / "scenes"
TINY = {
    "comparison_material": None,  # the main job's second chain: not here
    "material": {"file": None},  # Table 1 of the paper, not the calibrated material
    "protocol": {"hold": 300.0},
    "homogenization": {
        "n_particles": 250,
        "seeds": [0],
        "final_density": 0.75,
        "free_final_density": 0.655,
        "holdout_pressures": [15e6],
        "holdout_seeds": [],
        "n_output": 20,
        "sintering_law": "coble_min",
        "extrapolation": "clamp",
    },
    "fem": {"nr": 2, "nz": 2, "rtol": 1e-3, "dt_max_fraction": 0.25, "vtu": False, "xdmf": True},
}


def test_shipped_table_workflows_are_the_table_path():
    for name, p in (("multiscale_nial_30MPa.toml", 30e6), ("multiscale_nial_5MPa.toml", 5e6)):
        wf = load_workflow(SCENES / name)
        assert wf.material_kind == "table" and wf.section("protocol")["pressure"] == p
        h = wf.section("homogenization")
        # the compaction curve must go past the process pressure (cells under the punch see more)
        assert h["compaction_pressure"] >= 1.5 * p
        assert "fill_density" not in wf.section("fem")  # the FE fill is the table's
    assert load_workflow(SCENES / "multiscale_nial_30MPa_olevsky.toml").material_kind == "olevsky"


@pytest.fixture(scope="module")
def table_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("table") / "run"
    man = run_multiscale(
        SCENES / "multiscale_nial_30MPa.toml",
        out,
        overrides=TINY,
        client=False,
        progress=False,
        quiet=True,
    )
    return out, man


def test_table_path_end_to_end(table_run):
    out, man = table_run
    assert man["material"] == "table"
    assert man["stages"]["rve"] == {
        "computed": 7,
        "cached": 0,
        "failed": 0,
    }  # 5 fit + 2 held-out runs
    assert man["stages"]["table"] == "computed" and man["stages"]["fem"] == "computed"
    table = xr.open_dataset(out / man["table"]).load()
    rho = table["relative_density"].values
    # the table spans the fitted runs: from the jammed packing (~0.64, first usable bin above it)
    # to the hydrostatic / closed-die end (0.75, the last bin of width 0.0025 at or below it)
    assert 0.640 < rho[0] < 0.655 and 0.74 < rho[-1] <= 0.75
    K = table["bulk_viscosity"].sel(temperature=table.attrs["reference_temperature"]).values
    G = table["shear_viscosity"].sel(temperature=table.attrs["reference_temperature"]).values
    # a denser packing has more and larger necks: K and G grow with density (strictly, bin to bin,
    # over this span K grows by more than x3; measured x10)
    assert np.all(np.diff(K) > 0) and K[-1] / K[0] > 3
    assert np.all(G > 0)
    # K, G ~ 1/D_eff(T): colder is more viscous
    Kt = table["bulk_viscosity"].isel(relative_density=0).values
    assert np.all(np.diff(Kt) < 0)
    # held-out error: median relative error of the strain rate of the held-out 15 MPa runs; the
    # law is linear in the stress and 15 MPa lies between the fitted 5 and 30 MPa, so the median
    # is small (measured 0.01-0.03 at 300 particles); 0.25 allows the scatter of 250 particles
    assert 0 < table.attrs["holdout_rate_error_median"] < 0.25
    # FE: the fill is the table's fill density (the compaction curve's start)
    die = xr.open_dataset(out / man["fem"]).load()
    assert float(die["relative_density"].isel(time=0).mean()) == pytest.approx(
        table.attrs["fill_density"], abs=1e-12
    )
    mass = die["mass"].values
    assert (
        np.max(np.abs(mass / mass[0] - 1)) < 1e-10
    )  # rho <- rho exp(-e dt) conserves mass exactly
    hold = die.sinter.stage("sintering").sinter.density.values
    # densification under 30 MPa at 1400 degC: the mean density increases monotonically over the
    # hold
    assert np.all(np.diff(hold) >= 0) and hold[-1] - hold[0] > 0.003
    # the FE run stays inside the table or is flagged: this tiny table ends at 0.75, the specimen
    # goes beyond it in the hold, so with extrapolation = "clamp" the evaluations are counted
    cov = man["table_coverage"]
    assert cov == table_coverage(table, die)
    assert cov["extrapolation"] == "clamp"
    assert cov["fe_max"] > cov["table_max"] and cov["extrapolated_points"] > 0
    # the viscous stages start where the loading ended, above the fill (a closed die only
    # densifies);
    # whether that is inside the table's range is a trajectory property (with the lowest library
    # versions the heating started at 0.6460, below the table's 0.6475): then those evaluations
    # are clamped and counted with the rest (extrapolated_points, asserted above)
    assert cov["fe_min"] >= table.attrs["fill_density"] - 1e-9
    assert (
        cov["fe_loading_max"] <= cov["compaction_max"]
    )  # the loading stays on the compaction curve
    # report
    rep = out / "report"
    for name in (
        "density_vs_time.png",
        "density_field.png",
        "constitutive_table.png",
        "rve_runs.png",
        "index.md",
    ):
        assert (rep / name).stat().st_size > 1000, name
    index = (rep / "index.md").read_text()
    assert "Held-out error" in index and f"{table.attrs['holdout_rate_error_median']:.3f}" in index
    assert f"**{cov['extrapolated_points']}** material-point evaluations outside the table" in index
    assert "| 6 |" in index and "0.992" in index  # the measured points of Table 2 at 30 MPa
    assert (out / man["xdmf"]).is_file() and "vtu" not in man


def test_table_path_resume_recomputes_nothing_same_numbers(table_run):
    out, man = table_run
    die1 = xr.open_dataset(out / man["fem"]).load()
    # a truncated RVE result is detected and recomputed (bit-identical: deterministic DEM)
    rve = sorted((out / "tasks" / "rve").glob("*.nc"))
    assert len(rve) == 7
    victim = rve[0]
    good = victim.read_bytes()
    victim.write_bytes(good[: len(good) // 3])
    man2 = run_multiscale(
        SCENES / "multiscale_nial_30MPa.toml",
        out,
        overrides=TINY,
        client=False,
        progress=False,
        quiet=True,
        report=False,
    )
    assert man2["stages"]["rve"] == {"computed": 1, "cached": 6, "failed": 0}
    assert man2["stages"]["table"] == "reused" and man2["stages"]["fem"] == "reused"
    a = xr.open_dataset(victim).load()
    die2 = xr.open_dataset(out / man2["fem"]).load()
    np.testing.assert_array_equal(die2["relative_density"].values, die1["relative_density"].values)
    assert a.attrs["multisinter_key"] == victim.stem


def test_table_path_error_mode_names_the_density(tmp_path, table_run):
    """With extrapolation = 'error' the same FE run stops with a pipeline error naming the density
    outside the table (the RVE runs and the table are reused from the first run's folder). Which
    edge it meets first depends on the mesh: a quadrature point of a bottom cell, compacted less
    under the wall friction, can lie a little below the table's first bin while the cell means
    stay inside."""
    out, man = table_run
    import shutil

    shutil.copytree(out / "tasks", tmp_path / "tasks")
    over = {**TINY, "homogenization": {**TINY["homogenization"], "extrapolation": "error"}}
    with pytest.raises(
        PipelineError,
        match=r"left the constitutive table: .*relative_density 0\.\d+ lies outside "
        r"the table \[(0\.\d+), (0\.\d+)\]",
    ) as err:
        run_multiscale(
            SCENES / "multiscale_nial_30MPa.toml",
            tmp_path,
            overrides=over,
            client=False,
            progress=False,
            quiet=True,
            report=False,
        )
    # the range it names is the table's own
    import re

    lo, hi = map(
        float, re.search(r"outside the table \[(0\.\d+), (0\.\d+)\]", str(err.value)).groups()
    )
    with xr.open_dataset(out / "constitutive_table.nc") as tab:
        rho = tab["relative_density"].values
    assert lo == pytest.approx(rho.min(), abs=1e-4) and hi == pytest.approx(rho.max(), abs=1e-4)


def test_5MPa_table_workflow(tmp_path, table_run):
    """The shipped 5 MPa table workflow, tiny: its RVE runs and its table are those of the 30 MPa
    one (same cases, same keys: reused from a copy of its store); only the FE run differs."""
    out, man = table_run
    import shutil

    shutil.copytree(out / "tasks", tmp_path / "tasks")
    over = {**TINY, "fem": {**TINY["fem"], "xdmf": False}}
    m = run_multiscale(
        SCENES / "multiscale_nial_5MPa.toml",
        tmp_path,
        overrides=over,
        client=False,
        progress=False,
        quiet=True,
    )
    assert m["stages"]["rve"] == {"computed": 0, "cached": 7, "failed": 0} and m["pressure"] == 5e6
    assert m["stages"]["table"] == "reused" and m["stages"]["fem"] == "computed"
    table = xr.open_dataset(tmp_path / m["table"]).load()
    # the compaction curve ends near the 50 MPa of its run (the curve is the running maximum of the
    # RVE's axial stress, recorded as averages over the intervals of the ramp: up to a few per cent
    # low)
    assert float(table["compaction_axial_stress"][-1]) == pytest.approx(50e6, rel=0.06)
    die = xr.open_dataset(tmp_path / m["fem"]).load()
    hold = die.sinter.stage("sintering").sinter.density.values
    hold30 = (
        xr.open_dataset(out / man["fem"]).load().sinter.stage("sintering").sinter.density.values
    )
    # same law, less pressure: densifies monotonically, and less than at 30 MPa
    assert np.all(np.diff(hold) >= 0) and hold[-1] < hold30[-1] - 0.01
    assert "| 6 |" in (tmp_path / "report" / "index.md").read_text()  # the 5 MPa points of Table 2


def test_comparison_chain_rescales_the_main_table(tmp_path, table_run):
    """[comparison_material] with another dH_gb only (issue 17): the comparison chain runs no RVE
    sweep; its table is the main one with K, G x D_eff,1(T) / D_eff,2(T) (rescale_table: to
    round-off), stored under a key of the main table's key and the material, so a second run
    reuses it; the higher dH_gb densifies less (a lower one takes this tiny clamped table's specimen
    to rho = 1, see the module docstring); the report says where the table came from."""
    out, man = table_run
    import shutil

    from multisinter.dem.material import get_material

    shutil.copytree(out / "tasks", tmp_path / "tasks")
    over = {
        **TINY,
        "comparison_material": {"preset": "NiAl", "dH_gb": 190e3},
        "fem": {**TINY["fem"], "xdmf": False},
    }
    m = run_multiscale(
        SCENES / "multiscale_nial_30MPa.toml",
        tmp_path,
        overrides=over,
        client=False,
        progress=False,
        quiet=True,
    )
    assert (
        m["stages"]["rve"] == {"computed": 0, "cached": 7, "failed": 0}
        and m["stages"]["table"] == "reused"
    )
    assert m["comparison_table"] == "rescaled" and "only in dH_gb" in m["comparison_table_reason"]
    assert m["comparison_stages"] == {"table": "computed", "fem": "computed"}  # no RVE stage
    assert not (tmp_path / "comparison" / "tasks" / "rve").exists()
    t1 = xr.open_dataset(tmp_path / m["table"]).load()
    t2 = xr.open_dataset(tmp_path / "comparison" / "constitutive_table.nc").load()
    T = t1["temperature"].values
    m1, m2 = get_material(), get_material(dH_gb=190e3)
    np.testing.assert_allclose(
        (t2["bulk_viscosity"] / t1["bulk_viscosity"]).values,
        np.broadcast_to(m1.D_eff(T) / m2.D_eff(T), t1["bulk_viscosity"].shape),
        rtol=1e-12,
    )
    f = float(
        m2.D_eff(t1.attrs["reference_temperature"]) / m1.D_eff(t1.attrs["reference_temperature"])
    )
    assert m["comparison_diffusivity_ratio"] == pytest.approx(f, rel=1e-12) and 0.6 < f < 0.7
    die1 = xr.open_dataset(tmp_path / m["fem"]).load()
    die2 = xr.open_dataset(tmp_path / m["comparison"]).load()
    assert float(die2.sinter.stage("sintering").sinter.density[-1]) < float(
        die1.sinter.stage("sintering").sinter.density[-1]
    )
    index = (tmp_path / m["report"]).read_text()
    assert "main table rescaled by the D_eff ratio" in index and f"{f:.4g}" in index
    m2nd = run_multiscale(
        SCENES / "multiscale_nial_30MPa.toml",
        tmp_path,
        overrides=over,
        client=False,
        progress=False,
        quiet=True,
        report=False,
    )
    assert m2nd["comparison_stages"] == {"table": "reused", "fem": "reused"}


def test_run_folder_parents_are_created_a_file_in_the_way_is_an_error(tmp_path):
    """The README's main job writes to results/multiscale_30MPa in a fresh checkout, where
    results/ does not exist yet."""
    from multisinter.workflows.cli import _out_dir
    from multisinter.workflows.errors import SceneError

    assert (
        _out_dir(str(tmp_path / "results" / "multiscale_30MPa"))
        == tmp_path / "results" / "multiscale_30MPa"
    )
    (tmp_path / "file").write_text("x")
    with pytest.raises(SceneError, match="is a file, not a folder"):
        _out_dir(str(tmp_path / "file" / "sub" / "run"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]  # nothing created by the check
