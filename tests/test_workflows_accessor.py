"""The ``ds.sinter`` accessor: densification rate, stage selection, comparison with Table 2."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from multisinter import workflows  # noqa: F401 - registers ds.sinter
from multisinter.workflows.tasks import olevsky_closed_die_task


def _synthetic(rho, t, **attrs):
    return xr.Dataset({"relative_density": ("time", rho)}, coords={"time": t}, attrs=attrs)


def test_densification_rate_of_an_exponential_is_its_exponent():
    """ln(rho) linear in t: numpy.gradient (second order, non-uniform spacing) is exact up to
    rounding, so 1e-6 relative is a loose bound (the error is ~1e-12)."""
    t = np.sort(np.random.default_rng(1).uniform(0, 3000, 60))
    k = 1.3e-4
    ds = _synthetic(0.6 * np.exp(k * t), t)
    np.testing.assert_allclose(ds.sinter.densification_rate().values, k, rtol=1e-6)
    # porosity closing exponentially: 1 - rho = 0.4 exp(-k t) -> -d ln(1 - rho)/dt = k
    ds = _synthetic(1 - 0.4 * np.exp(-k * t), t)
    np.testing.assert_allclose(ds.sinter.densification_rate("porosity").values, k, rtol=1e-6)
    r = ds.sinter.densification_rate()
    assert r.attrs["units"] == "1/s" and r.dims == ("time",)
    with pytest.raises(ValueError, match="kind"):
        ds.sinter.densification_rate("volume")


def test_densification_rate_drops_repeated_times_and_uses_the_fe_density():
    t = np.array([0.0, 1.0, 1.0, 2.0, 3.0, 4.0])
    ds = xr.Dataset(
        {
            "mean_relative_density": ("time", 0.7 * np.exp(2e-3 * t)),
            "relative_density": (("time", "cell"), np.ones((6, 2))),
        },
        coords={"time": t},
    )
    r = ds.sinter.densification_rate()
    assert r.sizes["time"] == 5
    np.testing.assert_allclose(r.values, 2e-3, rtol=1e-9)


def test_stage_selection_by_variable_and_by_boundaries():
    t = np.linspace(0, 10, 11)
    stage = np.array(["loading"] * 3 + ["heating"] * 4 + ["sintering"] * 4)
    attrs = {"stage_names": "loading heating sintering", "stage_boundaries": "0 2.5 6.5 10"}
    ds = _synthetic(np.linspace(0.6, 0.9, 11), t, **attrs).assign(stage=("time", stage))
    h = ds.sinter.stage("heating")
    np.testing.assert_array_equal(h["time"].values, [3.0, 4.0, 5.0, 6.0])
    assert ds.sinter.stages() == [
        ("loading", 0.0, 2.5),
        ("heating", 2.5, 6.5),
        ("sintering", 6.5, 10.0),
    ]
    by_b = ds.drop_vars("stage").sinter.stage("heating")  # no stage variable: the boundaries
    np.testing.assert_array_equal(by_b["time"].values, [3.0, 4.0, 5.0, 6.0])
    with pytest.raises(KeyError, match="cooling"):
        ds.sinter.stage("cooling")


def test_compare_measured_points_of_the_closed_die_ode():
    """Times of Table 2 (assumption of benchmarks/paper_fig9.py): heating at 20 K/min from
    293.15 K after a 60 s loading -> 1100 degC at 60 + 1080*3 = 3300 s, 1250 degC at 3750 s,
    1400 degC at 60 + 1380*3 = 4200 s; the hold is 4200..6000 s. The simulated value at the end of
    the hold is
    the ODE's last hold record (interpolation at a record time is exact)."""
    ds = olevsky_closed_die_task({"pressure": 30e6}, n_output=30)
    cmp = ds.sinter.compare_measured()
    np.testing.assert_allclose(
        cmp["time"].values, [3300.0, 3750.0, 4200.0, 4800.0, 5400.0, 6000.0], atol=1e-6
    )
    np.testing.assert_allclose(cmp["measured"].values, [0.888, 0.905, 0.917, 0.978, 0.985, 0.992])
    end = float(ds.sinter.stage("sintering").sinter.density[-1])
    assert float(cmp["simulated"].values[-1]) == pytest.approx(end, abs=1e-12)
    np.testing.assert_allclose(cmp["difference"], cmp["simulated"] - cmp["measured"], atol=1e-15)
    assert cmp.attrs["pressure"] == 30e6
    five = olevsky_closed_die_task({"pressure": 5e6}, n_output=10).sinter.compare_measured()
    np.testing.assert_allclose(five["measured"].values, [0.788, 0.804, 0.887, 0.902, 0.907, 0.922])
    with pytest.raises(KeyError, match="12 MPa"):
        ds.sinter.compare_measured(pressure=12e6)


def test_hot_pressing_plots_get_the_measured_points_of_their_pressure():
    from multisinter.workflows.plots import measured_points
    from multisinter.workflows.tasks import olevsky_closed_die_task

    pts = measured_points(olevsky_closed_die_task({"pressure": 30e6}, n_output=10))
    assert [round(m, 3) for _, m, _ in pts] == [
        0.888,
        0.905,
        0.917,
        0.978,
        0.985,
        0.992,
    ]  # Table 2, 30 MPa
    assert all("30 MPa" in label for _, _, label in pts)
    assert [t for t, _, _ in pts] == sorted(t for t, _, _ in pts)
    assert (
        measured_points(olevsky_closed_die_task({"pressure": 12e6}, n_output=10)) is None
    )  # no points at 12 MPa
