"""The checkpoint of an FE^2 run: written after every coupled step, read by ``resume``.

A checkpoint folder holds the last complete step: the FE state, the model's records and the
diagnostics as JSON (``stepNNNNNN_fe.json``; floats written exactly by :func:`to_json`), every
cluster's ``RVE.state()`` as netCDF (``stepNNNNNN_rveJJJ.nc``), and ``manifest.json``, written
atomically and last (a step counts only once it is complete); the step before is then deleted.
"""

from __future__ import annotations

import json
import os

import numpy as np
import xarray as xr

from multisinter.dem.atomic import write_atomic
from multisinter.fem.fe2 import FE2Error

__all__ = [
    "CHECKPOINT_FORMAT",
    "to_json",
    "from_json",
    "write_json",
    "write_checkpoint",
    "read_checkpoint",
]

CHECKPOINT_FORMAT = 2  # 1: the FE state as a pickle (not read any more); 2: JSON


def to_json(obj):
    """Plain JSON data for the FE state: arrays as ``{"__array__": dtype, "shape", "data"}``,
    tuples tagged; floats are written by ``repr`` (exact round trip, NaN/inf as JSON extensions)."""
    if isinstance(obj, np.ndarray):
        return {"__array__": obj.dtype.str, "shape": list(obj.shape), "data": obj.ravel().tolist()}
    if isinstance(obj, dict):
        bad = [k for k in obj if not isinstance(k, str)]
        if bad:
            raise FE2Error(f"checkpoint: dict key {bad[0]!r} is not a string")
        return {k: to_json(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return {"__tuple__": [to_json(v) for v in obj]}
    if isinstance(obj, list):
        return [to_json(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj)
    if obj is None or isinstance(obj, str):
        return obj
    raise FE2Error(f"checkpoint: cannot store a {type(obj).__name__} in JSON")


def from_json(obj):
    """The inverse of :func:`to_json`: arrays (their dtype and shape) and tuples restored."""
    if isinstance(obj, dict):
        if "__array__" in obj:
            return np.array(obj["data"], dtype=np.dtype(obj["__array__"])).reshape(obj["shape"])
        if "__tuple__" in obj:
            return tuple(from_json(v) for v in obj["__tuple__"])
        return {k: from_json(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_json(v) for v in obj]
    return obj


def write_json(obj, path):
    """``obj`` as JSON into the file ``path``."""
    with open(path, "w") as f:
        json.dump(obj, f)


def write_checkpoint(folder, step, fe, states, records, diag):
    """Write step ``step`` into ``folder``: the FE state ``fe`` (a dict), the model's ``records``,
    the diagnostics ``diag`` and the clusters' RVE ``states``, then the manifest; the files of
    the step before are deleted."""
    os.makedirs(folder, exist_ok=True)
    tag = f"step{step:06d}"
    for j, st in enumerate(states):
        write_atomic(os.path.join(folder, f"{tag}_rve{j:03d}.nc"), st.to_netcdf)
    write_atomic(
        os.path.join(folder, f"{tag}_fe.json"),
        lambda tmp: write_json(to_json({"fe": fe, "records": records, "diag": diag}), tmp),
    )
    man = os.path.join(folder, "manifest.json")
    old = None
    if os.path.exists(man):
        with open(man) as f:
            old = json.load(f).get("tag")
    # the manifest last: a step counts only once it is complete
    write_atomic(
        man,
        lambda tmp: write_json(
            {"format": CHECKPOINT_FORMAT, "step": step, "tag": tag, "n_clusters": len(states)}, tmp
        ),
    )
    if old and old != tag:  # the step before is superseded
        for name in os.listdir(folder):
            if name.startswith(old + "_"):
                os.remove(os.path.join(folder, name))


def read_checkpoint(folder):
    """``(fe, states, records, diag)`` of the last complete step in ``folder`` (``None`` without a
    manifest); :class:`fem.fe2.FE2Error` for a checkpoint of another format."""
    man = os.path.join(folder, "manifest.json")
    if not os.path.exists(man):
        return None
    with open(man) as f:
        m = json.load(f)
    if m.get("format") != CHECKPOINT_FORMAT:
        raise FE2Error(
            f"checkpoint {folder!r}: format {m.get('format', 1)!r}, this version reads format "
            f"{CHECKPOINT_FORMAT} only (start the run again without resume=True)"
        )
    with open(os.path.join(folder, f"{m['tag']}_fe.json")) as f:
        d = from_json(json.load(f))
    states = [
        xr.load_dataset(os.path.join(folder, f"{m['tag']}_rve{j:03d}.nc"))
        for j in range(m["n_clusters"])
    ]
    return d["fe"], states, d["records"], d["diag"]
