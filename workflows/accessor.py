"""The ``ds.sinter`` xarray accessor: the analysis users repeat on sintering datasets.

Registered when ``multisinter.workflows`` is imported (``workflows/__init__.py`` imports
this module). Works on every dataset with a ``time`` coordinate and a density history: the DEM
scenes (``relative_density`` over ``time``), the FE die model (``mean_relative_density``), the
RVE runs and :func:`workflows.tasks.olevsky_closed_die`::

    import multisinter.workflows, xarray as xr
    ds = xr.open_dataset("run/fem/die.nc")
    ds.sinter.densification_rate()          # d ln(rho)/dt = rho_dot / rho [1/s] over time
    ds.sinter.stage("sintering")            # the records of one process stage
    ds.sinter.compare_measured()            # simulated vs Table 2 of the paper, point by point

A sweep dataset (``workflows.store.Store(DIR).open_mfdataset(kind)``: dims ``task, record``,
``time`` a coordinate) gives one run with ``sw.sinter.run(key)`` (or ``sw.isel(task=0).sinter``):
the run's own records (the padding at its end dropped, ``n_records``) over ``time``.

Measured points: ``benchmarks/data/nial_hot_pressing_density.csv`` (Table 2 of Nosewicz et al.
2017) at the dataset's pressure. The paper gives no times (its Fig. 11, the scheme of the points,
is not in the text), so the times are a named, documented input (:data:`POINT_TIMES`, SPEC 10):

- ``"heating_hold"`` (the default, as in ``benchmarks/paper_fig9.py``): points 1-3 on the heating
  ramp at 1100, 1250 and 1400 degC, points 4-6 at 1/3, 2/3 and the end of the hold;
- ``"hold"``: all six in the hold, equally spaced from its start to its end (0, 6, ..., 30 min).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import xarray as xr

__all__ = ["SinterAccessor", "MEASURED_CSV", "read_measured"]

MEASURED_CSV = (
    Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "nial_hot_pressing_density.csv"
)
HEATING_POINTS_C = (1100.0, 1250.0, 1400.0)
HOLD_FRACTIONS = (1 / 3, 2 / 3, 1.0)
# name -> (heating-ramp temperatures [degC], fractions of the hold), points in order
POINT_TIMES = {
    "heating_hold": (HEATING_POINTS_C, HOLD_FRACTIONS),
    "hold": ((), (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)),
}
DEFAULT_POINT_TIMES = "heating_hold"
DENSITY_MEASURES = (
    "relative_density",
    "solid_fraction",
    "union_solid_fraction",
    "core_union_solid_fraction",
)


def read_measured(path=None) -> list[dict]:
    """Rows of the measured-density CSV (comment lines ``#`` skipped), numbers as floats/ints."""
    path = Path(path or MEASURED_CSV)
    with open(path) as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    return [
        {
            "temperature_C": float(r["temperature_C"]),
            "pressure_MPa": float(r["pressure_MPa"]),
            "point": int(r["point"]),
            "relative_density": float(r["relative_density"]),
        }
        for r in rows
    ]


def _text_list(v):
    return v.split() if isinstance(v, str) else [str(x) for x in np.atleast_1d(v)]


def _one_run(ds: xr.Dataset) -> xr.Dataset:
    """One task of a sweep dataset (dim ``record``, coordinate ``time(record)``, no ``task`` dim)
    back over ``time``, its first ``n_records`` records; anything else unchanged."""
    if (
        "record" in ds.dims
        and "task" not in ds.dims
        and "time" in ds.coords
        and ds["time"].dims == ("record",)
    ):
        n = (
            int(ds["n_records"])
            if "n_records" in ds.coords and ds["n_records"].ndim == 0
            else ds.sizes["record"]
        )
        ds = ds.isel(record=slice(0, n)).swap_dims({"record": "time"}).drop_vars("record")
    return ds


@xr.register_dataset_accessor("sinter")
class SinterAccessor:
    """``ds.sinter``: density, densification rate, stages, comparison with measured points."""

    def __init__(self, ds: xr.Dataset):
        self._ds = _one_run(ds)

    def run(self, task) -> xr.Dataset:
        """One run of a sweep dataset (dims ``task, record``) in the layout of a single result:
        over ``time``, its padding dropped."""
        if "task" not in self._ds.dims:
            raise KeyError("this dataset has no task dimension (it is one run already)")
        return _one_run(self._ds.sel(task=task))

    # -- the density history --------------------------------------------------------------------
    @property
    def density(self) -> xr.DataArray:
        """The relative density over ``time``: ``mean_relative_density`` (FE) or a 1-D
        ``relative_density`` (DEM, RVE, ODE)."""
        ds = self._ds
        for name in ("mean_relative_density", "relative_density"):
            if name in ds and ds[name].dims == ("time",):
                return ds[name]
        raise KeyError(
            "no relative density over time in this dataset (mean_relative_density or "
            "relative_density with dims ('time',))"
        )

    def densification_rate(self, kind: str = "density") -> xr.DataArray:
        """``kind="density"``: ``d ln(rho)/dt = rho_dot / rho`` [1/s]; ``kind="porosity"``:
        ``-d ln(1 - rho)/dt`` [1/s], the rate at which the porosity closes. Second-order central
        differences in time (``numpy.gradient``, exact for a logarithm linear or quadratic in
        time, one-sided second order at the ends). Records at repeated times (a stage boundary
        written twice) are dropped first."""
        rho = self.density
        t = rho["time"].values.astype(float)
        keep = np.concatenate([[True], np.diff(t) > 0])
        rho = rho.isel(time=keep)
        t = t[keep]
        if t.size < 3:
            raise ValueError(f"a densification rate needs at least 3 distinct times, got {t.size}")
        r = rho.values.astype(float)
        if kind == "density":
            y, name, sign = np.log(r), "densification rate rho_dot / rho", 1.0
        elif kind == "porosity":
            y, name, sign = np.log1p(-r), "porosity closure rate -d ln(1 - rho)/dt", -1.0
        else:
            raise ValueError(f"kind must be 'density' or 'porosity', got {kind!r}")
        rate = sign * np.gradient(y, t, edge_order=2)
        return xr.DataArray(
            rate,
            coords={"time": rho["time"]},
            dims=("time",),
            name="densification_rate",
            attrs={"units": "1/s", "long_name": name},
        )

    # -- stages ---------------------------------------------------------------------------------
    def stages(self) -> list[tuple]:
        """``[(name, t_start, t_end), ...]`` from the ``stage_names``/``stage_boundaries``
        attributes
        (DEM scenes, ODE) or ``schedule_boundaries_s`` with the ``stage`` variable (FE)."""
        a = self._ds.attrs
        if "stage_names" in a and "stage_boundaries" in a:
            names = _text_list(a["stage_names"])
            b = [float(x) for x in _text_list(a["stage_boundaries"])]
        elif "schedule_boundaries_s" in a and "stage" in self._ds:
            b = [float(x) for x in np.atleast_1d(a["schedule_boundaries_s"])]
            names = list(dict.fromkeys(str(s) for s in self._ds["stage"].values))
        else:
            raise KeyError(
                "this dataset has no stage information (stage_names/stage_boundaries or "
                "schedule_boundaries_s attributes)"
            )
        if len(b) != len(names) + 1:
            raise ValueError(f"{len(names)} stages need {len(names) + 1} boundaries, got {len(b)}")
        return [(n, b[k], b[k + 1]) for k, n in enumerate(names)]

    def stage(self, name: str) -> xr.Dataset:
        """The records of stage ``name``: where the ``stage`` variable equals it, else the times in
        ``[t_start, t_end]`` of the stage boundaries."""
        ds = self._ds
        if "stage" in ds and ds["stage"].dims == ("time",):
            sel = np.asarray([str(s) for s in ds["stage"].values]) == name
            if not sel.any():
                known = list(dict.fromkeys(str(s) for s in ds["stage"].values))
                raise KeyError(f"no stage {name!r} in this dataset (stages: {', '.join(known)})")
            return ds.isel(time=np.flatnonzero(sel))
        for n, t0, t1 in self.stages():
            if n == name:
                t = ds["time"].values
                return ds.isel(time=np.flatnonzero((t >= t0) & (t <= t1)))
        raise KeyError(
            f"no stage {name!r} in this dataset (stages: {', '.join(s[0] for s in self.stages())})"
        )

    # -- measured points ------------------------------------------------------------------------
    def pressure(self) -> float:
        """The process pressure [Pa]: the ``pressure`` attribute, else the largest of the
        variable."""
        ds = self._ds
        if "pressure" in ds.attrs:
            return float(ds.attrs["pressure"])
        if "pressure" in ds:
            return float(ds["pressure"].max())
        raise KeyError("no pressure in this dataset (attribute or variable)")

    def measured_times(self, mapping: str = DEFAULT_POINT_TIMES) -> list[float]:
        """Times [s] of measured points 1-6 under the named assumption ``mapping`` of
        :data:`POINT_TIMES` (module docstring)."""
        if mapping not in POINT_TIMES:
            raise KeyError(f"unknown point_times {mapping!r}; known: {', '.join(POINT_TIMES)}")
        heating_C, hold_fractions = POINT_TIMES[mapping]
        st = {n: (t0, t1) for n, t0, t1 in self.stages()}
        if "heating" not in st or "sintering" not in st:
            raise KeyError("the measured points need a heating and a sintering stage")
        times = []
        if heating_C:
            h = self.stage("heating")
            t, T = h["time"].values, h["temperature"].values
        for Tc in heating_C:
            Tk = Tc + 273.15
            if Tk > T.max() + 1e-9:
                times.append(float("nan"))
            else:
                times.append(float(np.interp(Tk, T, t)))
        t0, t1 = st["sintering"]
        times += [t0 + f * (t1 - t0) for f in hold_fractions]
        return times

    def compare_measured(
        self,
        csv_path=None,
        pressure: float | None = None,
        point_times: str = DEFAULT_POINT_TIMES,
        measure: str | None = None,
    ) -> xr.Dataset:
        """Simulated (interpolated in time) vs measured relative density at each measured point of
        the dataset's pressure (or ``pressure`` [Pa]), the points at the times of ``point_times``
        (:data:`POINT_TIMES`); ``measure``: the simulated variable (one of
        :data:`DENSITY_MEASURES`; default :attr:`density`). Dataset over ``point``: ``time``,
        ``measured``, ``simulated``, ``difference`` (simulated - measured)."""
        p = self.pressure() if pressure is None else float(pressure)
        rows = [r for r in read_measured(csv_path) if abs(r["pressure_MPa"] * 1e6 - p) < 1.0]
        if not rows:
            raise KeyError(f"no measured points at {p / 1e6:g} MPa")
        times = self.measured_times(point_times)
        if measure is None:
            rho = self.density
        elif measure not in DENSITY_MEASURES:
            raise KeyError(
                f"unknown density measure {measure!r}; known: {', '.join(DENSITY_MEASURES)}"
            )
        elif measure not in self._ds or self._ds[measure].dims != ("time",):
            raise KeyError(f"this dataset has no {measure!r} over time")
        else:
            rho = self._ds[measure]
        tt, rr = rho["time"].values.astype(float), rho.values.astype(float)
        pts = np.array([r["point"] for r in rows])
        t = np.array([times[k - 1] for k in pts])
        meas = np.array([r["relative_density"] for r in rows])
        sim = np.interp(t, tt, rr, left=np.nan, right=np.nan)
        return xr.Dataset(
            {
                "time": (
                    "point",
                    t,
                    {"units": "s", "long_name": "assumed time of the measurement"},
                ),
                "measured": (
                    "point",
                    meas,
                    {"units": "1", "long_name": "measured relative density (Table 2)"},
                ),
                "simulated": (
                    "point",
                    sim,
                    {"units": "1", "long_name": "simulated relative density"},
                ),
                "difference": (
                    "point",
                    sim - meas,
                    {"units": "1", "long_name": "simulated - measured"},
                ),
            },
            coords={"point": ("point", pts)},
            attrs={"pressure": p, "point_times": point_times, "measure": str(rho.name)},
        )
