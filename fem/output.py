"""Results of the die model: an xarray Dataset (netCDF), meshio VTU/XDMF series, a density plot.

Dataset layout (every variable has ``units`` and ``long_name``):

- dims ``time``, ``node`` (all mesh nodes, vertices first), ``cell``, ``vertex`` (corners of a
  cell), ``component`` = (r, z), ``i``, ``j`` = (r, z, theta);
- per time: ``temperature``, ``pressure``, ``stage``, ``regime``, ``dt``, ``height``,
  ``mean_relative_density``, ``mass``, ``volume``, ``punch_force``, ``bottom_force``,
  ``wall_friction_force`` (``punch_force = bottom_force + wall_friction_force`` by equilibrium),
  ``punch_velocity``;
- nodal: ``position`` and ``velocity`` (time, node, component);
- cell (volume averages over the cell's quadrature points): ``relative_density`` (cell mass
  over cell volume), ``stress`` and ``strain_rate`` (time, cell, i, j);
- static: ``cells`` (cell, vertex) connectivity of the corner vertices.
"""

from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np
import xarray as xr

from multisinter.dem.atomic import write_atomic
from multisinter.dem.versions import library_versions

__all__ = ["to_dataset", "write_netcdf", "write_vtu_series", "write_xdmf", "plot_density"]


def _a(units, long_name):
    return {"units": units, "long_name": long_name}


def to_dataset(model, status: str = "complete") -> xr.Dataset:
    recs = model.records
    cfg = model.config
    mesh = model.mesh0
    nv = 3 if mesh.t.shape[0] in (3, 6) else 4
    g = lambda k: np.array([r[k] for r in recs])  # noqa: E731
    ds = xr.Dataset(
        {
            "temperature": ("time", g("temperature"), _a("K", "prescribed uniform temperature")),
            "pressure": ("time", g("pressure"), _a("Pa", "prescribed punch pressure")),
            "stage": (
                "time",
                np.array([r["stage"] for r in recs], dtype=str),
                {"long_name": "process stage"},
            ),
            "regime": (
                "time",
                np.array([r["regime"] for r in recs], dtype=str),
                {"long_name": "material regime"},
            ),
            "dt": ("time", g("dt"), _a("s", "accepted step that ended at this time")),
            "height": ("time", g("height"), _a("m", "specimen height (mean top-punch position)")),
            "mean_relative_density": (
                "time",
                g("mean_density"),
                _a("1", "mass over volume / theoretical density"),
            ),
            "mass": (
                "time",
                g("mass"),
                _a("m3", "integral of relative density over the volume (mass / rho_theo)"),
            ),
            "volume": ("time", g("volume"), _a("m3", "specimen volume")),
            "punch_force": (
                "time",
                g("punch_force"),
                _a("N", "compressive force of the top punch on the specimen"),
            ),
            "bottom_force": (
                "time",
                g("bottom_force"),
                _a("N", "reaction of the bottom punch on the specimen (upward)"),
            ),
            "wall_friction_force": (
                "time",
                g("wall_friction_force"),
                _a("N", "upward friction force of the die wall on the specimen"),
            ),
            "applied_punch_force": (
                "time",
                g("applied_punch_force"),
                _a("N", "prescribed punch force p(t) pi R^2"),
            ),
            "equilibrium_error": (
                "time",
                g("equilibrium_error"),
                _a(
                    "1",
                    "loading stage: max(|interior nodal force|, |punch force - p pi R^2|) of the "
                    "integrated stress, over p pi R^2",
                ),
            ),
            "punch_velocity": ("time", g("punch_velocity"), _a("m/s", "top punch velocity (z)")),
            "picard_iterations": (
                "time",
                g("picard_iterations"),
                _a("1", "friction iterations of the last solve"),
            ),
            "position": (
                ("time", "node", "component"),
                np.stack([r["X"].T for r in recs]),
                _a("m", "node position"),
            ),
            "velocity": (
                ("time", "node", "component"),
                np.stack([r["V"].T for r in recs]),
                _a("m/s", "node velocity"),
            ),
            "relative_density": (
                ("time", "cell"),
                np.stack([r["rho_cell"] for r in recs]),
                _a("1", "cell relative density"),
            ),
            "cell_volume": (
                ("time", "cell"),
                np.stack([r["cell_volume"] for r in recs]),
                _a("m3", "cell volume (2 pi r weighted)"),
            ),
            "stress": (
                ("time", "cell", "i", "j"),
                np.stack([r["sigma_cell"] for r in recs]),
                _a("Pa", "cell-mean Cauchy stress, tension positive"),
            ),
            "strain_rate": (
                ("time", "cell", "i", "j"),
                np.stack([r["D_cell"] for r in recs]),
                _a("1/s", "cell-mean rate of deformation"),
            ),
            "cells": (
                ("cell", "vertex"),
                mesh.t[:nv].T.astype(np.int64),
                {"long_name": "corner vertices of each cell (node indices)"},
            ),
        },
        coords={
            "time": ("time", g("time"), _a("s", "time")),
            "component": ("component", ["r", "z"]),
            "i": ("i", ["r", "z", "theta"]),
            "j": ("j", ["r", "z", "theta"]),
        },
    )
    attrs = {
        f"fem_{k}": (str(v) if not isinstance(v, (int, float)) or isinstance(v, bool) else v)
        for k, v in vars(cfg).items()
        if v is not None
    }
    attrs.update(
        {
            k: (v if isinstance(v, (int, float, str)) else str(v))
            for k, v in model.material.attrs().items()
        }
    )
    attrs.update(library_versions())
    attrs.update(
        title="multisinter axisymmetric die model (scikit-fem)",
        status=status,
        mesh_type=type(mesh).__name__,
        n_dofs=int(model.dofs.n),
        n_cells=int(mesh.t.shape[1]),
        n_vertices=int(model.n_vertices),
        n_solves=int(model.n_solves),
        wall_time_s=float(getattr(model, "wall_time", np.nan)),
        schedule_boundaries_s=np.asarray(model.schedule.boundaries, dtype=float),
    )
    ds.attrs.update(attrs)
    return ds


def write_netcdf(ds: xr.Dataset, path) -> str:
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    write_atomic(path, lambda tmp: ds.to_netcdf(tmp))
    return path


def _meshio_cells(ds):
    kind = "triangle" if ds.sizes["vertex"] == 3 else "quad"
    return [(kind, ds["cells"].values)]


def _step_data(ds, n):
    nv = int(ds.attrs["n_vertices"])
    pts = np.zeros((nv, 3))
    pts[:, :2] = ds["position"].values[n, :nv]
    vel = np.zeros((nv, 3))
    vel[:, :2] = ds["velocity"].values[n, :nv]
    disp = pts.copy()
    disp[:, :2] -= ds["position"].values[0, :nv]
    S = ds["stress"].values[n]
    cell_data = {
        "relative_density": [ds["relative_density"].values[n]],
        "stress_rr": [S[:, 0, 0]],
        "stress_zz": [S[:, 1, 1]],
        "stress_tt": [S[:, 2, 2]],
        "stress_rz": [S[:, 0, 1]],
        "pressure": [-np.trace(S, axis1=1, axis2=2) / 3.0],
    }
    return pts, {"velocity": vel, "displacement": disp}, cell_data


def write_vtu_series(ds: xr.Dataset, directory, stride: int = 1) -> str:
    """One VTU per stored step (moving mesh) plus a ParaView ``.pvd`` collection; returns its
    path."""
    os.makedirs(directory, exist_ok=True)
    cells = _meshio_cells(ds)
    entries = []
    for n in range(0, ds.sizes["time"], stride):
        pts, pdata, cdata = _step_data(ds, n)
        name = f"die_{n:05d}.vtu"
        mesh = meshio.Mesh(pts, cells, point_data=pdata, cell_data=cdata)
        write_atomic(
            os.path.join(directory, name), lambda tmp: meshio.write(tmp, mesh, file_format="vtu")
        )
        entries.append((float(ds["time"].values[n]), name))
    pvd = os.path.join(directory, "die.pvd")
    text = (
        '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n<Collection>\n'
        + "".join(
            f'<DataSet timestep="{t!r}" part="0" file={quoteattr(name)}/>\n' for t, name in entries
        )
        + "</Collection>\n</VTKFile>\n"
    )
    write_atomic(pvd, lambda tmp: Path(tmp).write_text(text))
    return pvd


def write_xdmf(ds: xr.Dataset, path, stride: int = 1) -> str:
    """XDMF time series on the initial mesh; the motion is the point field ``displacement``
    (ParaView: Warp By Vector). Data inline as XML (no h5py needed)."""
    cells = _meshio_cells(ds)
    pts0, _, _ = _step_data(ds, 0)

    def write(tmp):
        with meshio.xdmf.TimeSeriesWriter(tmp, data_format="XML") as w:
            w.write_points_cells(pts0, cells)
            for n in range(0, ds.sizes["time"], stride):
                _, pdata, cdata = _step_data(ds, n)
                w.write_data(float(ds["time"].values[n]), point_data=pdata, cell_data=cdata)

    write_atomic(path, write)
    return os.fspath(path)


def plot_density(ds: xr.Dataset, path, time=None, title=None) -> str:
    """Density field on the deformed mesh at ``time`` (default: end of the sintering hold if the
    schedule has one, else the last step). Writes an image file; returns its path."""
    # matplotlib (with pyplot about 0.8 s) only for a plot: importing it with the module would add
    # that to every start of the package and of the command
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    if time is None:
        stages = ds["stage"].values
        idx = np.where(stages == "sintering")[0]
        n = int(idx[-1]) if idx.size else ds.sizes["time"] - 1
    else:
        n = int(np.argmin(np.abs(ds["time"].values - time)))
    X = ds["position"].values[n] * 1e3
    verts = X[ds["cells"].values]
    rho = ds["relative_density"].values[n]
    fig, ax = plt.subplots(figsize=(7, 4))
    pc = PolyCollection(verts, array=rho, cmap="viridis", edgecolors="face")
    ax.add_collection(pc)
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xlabel("r [mm]")
    ax.set_ylabel("z [mm]")
    fig.colorbar(pc, ax=ax, label="relative density")
    ax.set_title(title or f"{ds['stage'].values[n]}, t = {ds['time'].values[n]:.0f} s")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return os.fspath(path)
