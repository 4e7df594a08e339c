"""Table 2 of the paper against the calibrated DEM die: the shipped material
(``workflows/materials/nial_calibrated.toml``) run as its calibration ran it
(``workflows/calibrations/calibration_nial_core.toml``: 300 particles in a 120 um die, packing
seeds 0, 1, 2, the full protocol, the density on the core of the die at the six points of the
hold), its seed mean held to the acceptance targets of the calibration report
(``workflows.calibration_report.TARGETS``). A change that moves the densification curve off the
measured points fails it.

The targets bound the expected seed mean; three seeds estimate it with the standard error
``s / sqrt(3)`` of their spread ``s`` (measured 0.002-0.009 per point at 30 MPa, 0.003-0.006 at
5 MPa). A change of the numbers that is not a change of the physics (another summation order, a
library version) draws another realisation of the chaotic packings and moves the three-seed mean
by about that much, so each bound is the target plus two standard errors of the mean (two sided
95 %); the spread itself is bounded so that it cannot excuse a miss.

The six runs take about 75 s on one core (12 s each): ``pytest -m slow tests/test_table2.py``.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from multisinter import workflows  # noqa: F401 - ds.sinter
from multisinter.workflows.accessor import read_measured
from multisinter.workflows.calibrate import Calibrator, load_calibration
from multisinter.workflows.calibration_report import TARGETS
from multisinter.workflows.tasks import die_hot_pressing_task

ROOT = Path(__file__).resolve().parents[1]
CALIBRATION = ROOT / "workflows" / "calibrations" / "calibration_nial_core.toml"
MATERIAL = ROOT / "workflows" / "materials" / "nial_calibrated.toml"
# Table 2 of the paper (Nosewicz et al. 2017; /work/shared/seed): relative density, points 1-6
TABLE2 = {
    5e6: [0.788, 0.804, 0.887, 0.902, 0.907, 0.922],
    30e6: [0.888, 0.905, 0.917, 0.978, 0.985, 0.992],
}
# largest standard error of a point's three-seed mean: 0.005 measured (30 MPa, point 2), 2x
MAX_SE = 0.01


def test_the_measured_file_is_table2():
    """The project's copy of the measured densities is the paper's Table 2."""
    rows = read_measured()
    for p, values in TABLE2.items():
        got = sorted(
            (r["point"], r["relative_density"]) for r in rows if r["pressure_MPa"] == p / 1e6
        )
        assert got == list(enumerate(values, start=1)), p
        assert all(r["temperature_C"] == 1400.0 for r in rows)


def test_the_shipped_material_is_that_of_the_calibration_file():
    """The material's provenance is the calibration file's set-up (so the slow test below runs
    what was fitted), and the fitted value is the material's."""
    cfg = load_calibration(CALIBRATION)
    mat = tomllib.loads(MATERIAL.read_text())
    prov = mat["calibration"]
    assert mat["material"]["dH_gb"] == prov["value"]
    assert prov["parameter"] == cfg.parameter == "dH_gb"
    assert (prov["measure"], prov["point_times"]) == (cfg.measure, cfg.point_times)
    assert (prov["sintering_law"], prov["neck_cap"]) == (cfg.law, cfg.cap)
    assert tuple(prov["seeds"]) == cfg.seeds and prov["n_particles"] == cfg.n_particles
    assert prov["die_diameter"] == cfg.die_diameter and prov["fit_pressure"] == cfg.fit_pressure


def _points(ds, measure, hold_fractions):
    """The density ``measure`` at the hold's fractions ``hold_fractions``, interpolated in time;
    the hold from the stage boundaries of the dataset."""
    names = str(ds.attrs["stage_names"]).split()
    b = [float(x) for x in str(ds.attrs["stage_boundaries"]).split()]
    i = names.index("sintering")
    t = b[i] + (b[i + 1] - b[i]) * np.asarray(hold_fractions)
    return np.interp(t, ds["time"].values, ds[measure].values, left=np.nan, right=np.nan)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """``{pressure: (seed, point) array}`` of the calibrated material at 30 and 5 MPa."""
    import numba

    cfg = load_calibration(CALIBRATION)
    assert cfg.point_times == "hold"  # the six points equally spaced over the hold
    value = tomllib.loads(MATERIAL.read_text())["material"]["dH_gb"]
    # the calibrator only for the task parameters of its runs (the same runs the calibration made)
    cal = Calibrator(cfg, tmp_path_factory.mktemp("table2"), client=False, progress=False)
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        out = {}
        for p in (cfg.fit_pressure, *cfg.held_out_pressures):
            rows = []
            for seed in cfg.seeds:
                ds = die_hot_pressing_task(**cal.run_params(value, p, {}, seed))
                for m in ("union_solid_fraction", cfg.measure):
                    v = ds[m].values
                    assert np.all(v[np.isfinite(v)] <= 1.0), m  # a union cannot pass the die
                rows.append(_points(ds, cfg.measure, np.linspace(0.0, 1.0, 6)))
            out[p] = np.array(rows)
    finally:
        numba.set_num_threads(old)
    assert set(out) == set(TABLE2)
    return out


def _against_table2(sim, p):
    """(seed mean - measured, standard error of the mean) per point."""
    n = sim.shape[0]
    assert np.all(np.isfinite(sim)), sim
    se = sim.std(axis=0, ddof=1) / math.sqrt(n)
    assert se.max() <= MAX_SE, f"the seeds scatter by {se.max():.4f} (standard error of the mean)"
    return sim.mean(axis=0) - np.array(TABLE2[p]), se


@pytest.mark.slow
def test_calibrated_die_meets_the_fit_targets_at_30MPa(runs):
    diff, se = _against_table2(runs[30e6], 30e6)
    rms, rms_se = math.sqrt(np.mean(diff**2)), math.sqrt(np.mean(se**2))
    msg = f"seed mean - Table 2: {np.round(diff, 4)}, standard errors {np.round(se, 4)}"
    assert rms <= TARGETS["fit_rms"] + 2 * rms_se, f"RMS {rms:.4f}; {msg}"
    assert np.all(np.abs(diff) <= TARGETS["fit_max"] + 2 * se), msg


@pytest.mark.slow
def test_higher_pressure_densifies_more_at_every_point(runs):
    """Table 2's ordering, for every packing: 30 MPa denser than 5 MPa at every point (the model
    gives 0.09-0.14 more, Table 2 0.07-0.10)."""
    assert np.all(runs[30e6] > runs[5e6])


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="known (docs/calibration.md): held out at 5 MPa the largest "
    "difference is 0.080 against the target 0.05; one dH_gb does not serve both pressures",
)
def test_calibrated_die_meets_the_held_out_target_at_5MPa(runs):
    diff, se = _against_table2(runs[5e6], 5e6)
    assert np.all(np.abs(diff) <= TARGETS["held_out_max"] + 2 * se), np.round(diff, 4)
