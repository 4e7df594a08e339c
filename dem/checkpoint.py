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


class Checkpointing:
    """State copies of :class:`dem.simulation.Simulation` (see the module docstring)."""

    _STATE = (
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

    def snapshot(self):
        """A deep copy of the full mutable state (for restarts and failure dumps)."""
        return {
            k: (None if getattr(self, k) is None else np.array(getattr(self, k), copy=True))
            for k in self._STATE
        } | {
            "wall_point": self.walls.point.copy(),
            "wall_velocity": self.walls.velocity.copy(),
            "t": self.t,
            "step": self.step,
            "dt": self.dt,
        }

    def restore(self, snap):
        for k in self._STATE:
            setattr(self, k, None if snap[k] is None else np.array(snap[k], copy=True))
        self.walls.point[:] = snap["wall_point"]
        self.walls.velocity[:] = snap["wall_velocity"]
        self.t, self.step, self.dt = snap["t"], snap["step"], snap["dt"]

    _CKPT_ARRAYS = (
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
        "ext_force",
        "L",
        "servo",
        "cservo",
        "diag",
        "S",
        "wforce",
        "force",
        "torque",
        "spectral_xk",
        "spectral_xc",
    )
    _CKPT_SCALARS = (
        "t",
        "step",
        "dt",
        "_km_seen",
        "background_damping",
        "rebuilds",
        "fixed_dt",
        "friction_on",
        "spectral_calls",
    )

    def checkpoint_dataset(self, extra: dict | None = None):
        """Everything the trajectory depends on, as an ``xarray.Dataset`` (float64/int64 exact):
        restoring it with :meth:`restore_checkpoint` continues bit for bit. ``extra``: the driver's
        own state (arrays or scalars), stored with the prefix ``scene_``."""
        import xarray as xr

        data = {}
        for k in self._CKPT_ARRAYS:
            v = getattr(self, k)
            if v is None:
                continue
            v = np.array(v, copy=True)  # a snapshot: the live arrays keep changing
            data[k] = ([f"{k}_d{i}" for i in range(v.ndim)], v)
        data["wall_point"] = (["wall", "xyz"], self.walls.point.copy())
        data["wall_velocity"] = (["wall", "xyz"], self.walls.velocity.copy())
        data["wall_radius"] = (["wall"], self.walls.radius.copy())
        attrs = {
            k: (
                int(getattr(self, k))
                if isinstance(getattr(self, k), (bool, np.bool_))
                else getattr(self, k)
            )
            for k in self._CKPT_SCALARS
        }
        attrs["kind"] = "multisinter_checkpoint"
        attrs["n_particles"] = len(self.radius0)
        for k, v in (extra or {}).items():
            if np.ndim(v) == 0 and not isinstance(v, np.ndarray):
                attrs[f"scene_{k}"] = v
            else:
                v = np.array(v, copy=True)
                data[f"scene_{k}"] = ([f"scene_{k}_d{i}" for i in range(v.ndim)], v)
        return xr.Dataset(data, attrs=attrs)

    def save_checkpoint(self, path, extra: dict | None = None):
        """Write :meth:`checkpoint_dataset` to netCDF atomically (temporary file, then rename)."""
        from .atomic import write_atomic

        ds = self.checkpoint_dataset(extra)
        write_atomic(path, lambda tmp: ds.to_netcdf(tmp))

    def restore_checkpoint(self, source) -> dict:
        """Restore the state written by :meth:`save_checkpoint` (path or Dataset) into this
        simulation
        (built from the same particles, material and contact model); returns the driver's extra
        state."""
        import xarray as xr

        ds = xr.load_dataset(source) if not isinstance(source, xr.Dataset) else source
        if ds.attrs.get("kind") != "multisinter_checkpoint":
            raise ValueError(f"{source!r} is not a multisinter checkpoint")
        if int(ds.attrs["n_particles"]) != len(self.radius0):
            raise ValueError(
                f"checkpoint has {ds.attrs['n_particles']} particles, the simulation "
                f"{len(self.radius0)}"
            )
        for k in self._CKPT_ARRAYS:
            if k in ds:
                setattr(
                    self, k, np.array(ds[k].values, order="C", copy=True)
                )  # never share with the Dataset
            elif k in ("omega", "wall_ft", "sprm"):
                setattr(self, k, None)
        self.walls.point[:] = ds["wall_point"].values
        self.walls.velocity[:] = ds["wall_velocity"].values
        self.walls.radius[:] = ds["wall_radius"].values
        for k in self._CKPT_SCALARS:
            if k not in ds.attrs:  # written before the key existed (spectral_calls)
                continue
            v = ds.attrs[k]
            setattr(
                self,
                k,
                bool(v)
                if k in ("fixed_dt", "friction_on")
                else (int(v) if k in ("step", "rebuilds", "spectral_calls") else float(v)),
            )
        self.work = np.zeros((2, len(self.radius0)))
        extra = {}
        for k, v in ds.attrs.items():
            if k.startswith("scene_"):
                extra[k[6:]] = v
        for k in ds.data_vars:
            if k.startswith("scene_"):
                extra[k[6:]] = ds[k].values
        return extra

    def _save_failure(self, snap, cause):
        import xarray as xr

        path = self.failure_path or os.path.join(
            tempfile.gettempdir(), f"multisinter-failure-{os.getpid()}-{int(_time.time())}.nc"
        )
        ds = xr.Dataset(
            {
                "position": (("particle", "xyz"), snap["pos"], {"units": "m"}),
                "velocity": (("particle", "xyz"), snap["vel"], {"units": "m/s"}),
                "radius": (("particle",), self.radius, {"units": "m"}),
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
