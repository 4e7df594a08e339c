"""Snapshots, checkpoints and failure dumps of a DEM simulation.

:class:`Checkpointing` is a part of :class:`dem.simulation.Simulation`: ``snapshot``/``restore``
copy the mutable state in memory (restarts within a run, the state before a failed chunk),
``checkpoint_dataset``/``save_checkpoint``/``restore_checkpoint`` write and read everything the
trajectory depends on as netCDF, so that a restored run continues bit for bit.
"""

from __future__ import annotations

import os
import tempfile
import time as _time

import numpy as np

from .atomic import write_atomic
from .state import SimState

# the arrays of the state that a snapshot copies (restarts within a run, failure dumps)
SNAPSHOT_ARRAYS = (
    "pos",
    "vel",
    "omega",
    "H",
    "hist",
    "pi",
    "pj",
    "shift",
    "adj_start",
    "adj_ent",
    "wall_ft",
    "pos_ref",
    "H_ref",
    "Fc",
    "Tc",
    "kmc",
    "radius",
    "radius0",
    "thermal",
    "sprm",
    "L",
    "cservo",
    "spectral_xk",
    "spectral_xc",
)
# the arrays of the state that a checkpoint records, under their field names: a snapshot's and
# what a run started from a file needs beyond it
CKPT_ARRAYS = SNAPSHOT_ARRAYS + ("ext_force", "servo", "diag", "S", "wforce", "force", "torque")
# the scalars a checkpoint records as attributes: attribute name -> state field
CKPT_SCALARS = {
    "t": "t",
    "step": "step",
    "dt": "dt",
    "_km_seen": "km_seen",
    "background_damping": "background_damping",
    "rebuilds": "rebuilds",
    "fixed_dt": "fixed_dt",
    "friction_on": "friction_on",
    "spectral_calls": "spectral_calls",
}


class Checkpointing:
    """State copies of :class:`dem.simulation.Simulation` (see the module docstring).

    Parameters
    ----------
    state : SimState
        Reads and writes the fields named in :data:`SNAPSHOT_ARRAYS`, :data:`CKPT_ARRAYS` and
        :data:`CKPT_SCALARS`, the walls' points, velocities and radii (in place) and ``work``
        (fresh after a restore); reads ``radius`` for a failure dump.
    failure_path : str or None
        Where :meth:`save_failure` writes; ``None``: a new file in the temporary folder.
    """

    def __init__(self, state: SimState, failure_path: str | None = None):
        self.state = state
        self.failure_path = failure_path

    def snapshot(self):
        """A deep copy of the full mutable state (for restarts and failure dumps)."""
        st = self.state
        return {
            k: (None if getattr(st, k) is None else np.array(getattr(st, k), copy=True))
            for k in SNAPSHOT_ARRAYS
        } | {
            "wall_point": st.walls.point.copy(),
            "wall_velocity": st.walls.velocity.copy(),
            "t": st.t,
            "step": st.step,
            "dt": st.dt,
        }

    def restore(self, snap):
        """Put back the state of :meth:`snapshot` ``snap`` (copied: ``snap`` stays reusable)."""
        st = self.state
        for k in SNAPSHOT_ARRAYS:
            setattr(st, k, None if snap[k] is None else np.array(snap[k], copy=True))
        st.walls.point[:] = snap["wall_point"]
        st.walls.velocity[:] = snap["wall_velocity"]
        st.t, st.step, st.dt = snap["t"], snap["step"], snap["dt"]

    def checkpoint_dataset(self, extra: dict | None = None):
        """Everything the trajectory depends on, as an ``xarray.Dataset`` (float64/int64 exact):
        restoring it with :meth:`restore_checkpoint` continues bit for bit. ``extra``: the driver's
        own state (arrays or scalars), stored with the prefix ``scene_``."""
        import xarray as xr  # start-up time: a simulation that writes no checkpoint needs no xarray

        st = self.state
        data = {}
        for k in CKPT_ARRAYS:
            v = getattr(st, k)
            if v is None:
                continue
            v = np.array(v, copy=True)  # a snapshot: the live arrays keep changing
            data[k] = ([f"{k}_d{i}" for i in range(v.ndim)], v)
        data["wall_point"] = (["wall", "xyz"], st.walls.point.copy())
        data["wall_velocity"] = (["wall", "xyz"], st.walls.velocity.copy())
        data["wall_radius"] = (["wall"], st.walls.radius.copy())
        attrs = {}
        for k, name in CKPT_SCALARS.items():
            v = getattr(st, name)
            attrs[k] = int(v) if isinstance(v, (bool, np.bool_)) else v
        attrs["kind"] = "multisinter_checkpoint"
        attrs["n_particles"] = len(st.radius0)
        for k, v in (extra or {}).items():
            if np.ndim(v) == 0 and not isinstance(v, np.ndarray):
                attrs[f"scene_{k}"] = v
            else:
                v = np.array(v, copy=True)
                data[f"scene_{k}"] = ([f"scene_{k}_d{i}" for i in range(v.ndim)], v)
        return xr.Dataset(data, attrs=attrs)

    def save_checkpoint(self, path, extra: dict | None = None):
        """Write :meth:`checkpoint_dataset` to netCDF atomically (temporary file, then rename)."""
        ds = self.checkpoint_dataset(extra)
        write_atomic(path, lambda tmp: ds.to_netcdf(tmp))

    def restore_checkpoint(self, source) -> dict:
        """Restore the state written by :meth:`save_checkpoint` (path or Dataset) into this
        simulation (built from the same particles, material and contact model); returns the
        driver's extra state."""
        import xarray as xr  # start-up time: a simulation that writes no checkpoint needs no xarray

        st = self.state
        ds = xr.load_dataset(source) if not isinstance(source, xr.Dataset) else source
        if ds.attrs.get("kind") != "multisinter_checkpoint":
            raise ValueError(f"{source!r} is not a multisinter checkpoint")
        if int(ds.attrs["n_particles"]) != len(st.radius0):
            raise ValueError(
                f"checkpoint has {ds.attrs['n_particles']} particles, the simulation "
                f"{len(st.radius0)}"
            )
        for k in CKPT_ARRAYS:
            if k in ds:
                # a copy in C order: never share memory with the Dataset
                setattr(st, k, np.array(ds[k].values, order="C", copy=True))
            elif k in ("omega", "wall_ft", "sprm"):
                setattr(st, k, None)
        st.walls.point[:] = ds["wall_point"].values
        st.walls.velocity[:] = ds["wall_velocity"].values
        st.walls.radius[:] = ds["wall_radius"].values
        for k, name in CKPT_SCALARS.items():
            if k not in ds.attrs:  # a checkpoint without the key (spectral_calls) keeps the value
                continue
            v = ds.attrs[k]
            if k in ("fixed_dt", "friction_on"):
                v = bool(v)
            elif k in ("step", "rebuilds", "spectral_calls"):
                v = int(v)
            else:
                v = float(v)
            setattr(st, name, v)
        st.work = np.zeros((2, len(st.radius0)))
        extra = {}
        for k, v in ds.attrs.items():
            if k.startswith("scene_"):
                extra[k[6:]] = v
        for k in ds.data_vars:
            if k.startswith("scene_"):
                extra[k[6:]] = ds[k].values
        return extra

    def save_failure(self, snap, cause):
        """Write the positions, velocities and cell of the snapshot ``snap`` (the last good
        state) with ``cause`` to :attr:`failure_path` as netCDF; returns the path."""
        import xarray as xr  # start-up time: only a failed run needs xarray here

        path = self.failure_path or os.path.join(
            tempfile.gettempdir(), f"multisinter-failure-{os.getpid()}-{int(_time.time())}.nc"
        )
        ds = xr.Dataset(
            {
                "position": (("particle", "xyz"), snap["pos"], {"units": "m"}),
                "velocity": (("particle", "xyz"), snap["vel"], {"units": "m/s"}),
                "radius": (("particle",), self.state.radius, {"units": "m"}),
                "cell": (("xyz", "cell_vector"), snap["H"], {"units": "m"}),
                "wall_point": (("wall", "xyz"), snap["wall_point"], {"units": "m"}),
            },
            attrs={
                "cause": cause,
                "step": snap["step"],
                "time": snap["t"],
                "dt": snap["dt"],
                "note": "last good state before the failure",
            },
        )
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        ds.to_netcdf(path)
        return path
