"""The result store of a run folder: one netCDF file per task, written atomically, keyed by a hash.

Layout of a run folder ``DIR``::

    DIR/tasks/<kind>/<key>.nc      one task result (an xarray Dataset) per file
    DIR/errors/<kind>/<key>.json   a task that failed after its retries: params, traceback, attempts

``key`` is :func:`task_key`: the sha256 of the canonical JSON of the task function's name and its
parameters, so the same work always lands in the same file, whoever computes it and how often
(a task recomputed after a worker died replaces its own file: no duplicates by construction).

Writing (:meth:`Store.write`): the dataset is written to a temporary name in the same folder,
re-opened, its data digest (sha256 over every variable's name, dtype, shape and values) and then
the completeness marker ``multisinter_complete = 1`` are appended as attributes -- the marker is
the last thing written -- and the file is renamed onto ``<key>.nc`` (``os.replace``: atomic on
POSIX). Provenance attributes: ``multisinter_task`` (function name), ``multisinter_key``,
``multisinter_params`` (JSON), ``multisinter_version``, ``multisinter_created`` (UTC, ISO 8601).

Validation (:meth:`Store.valid`): the file opens, carries the expected key and the completeness
marker, and its data, read in full, has the recorded digest. A truncated or corrupted file fails
one of these and is recomputed, never read as data (:meth:`Store.status` says which).

Analysis: ``Store(DIR).open_mfdataset(kind)`` (``xarray.open_mfdataset`` over the valid results of
one kind, concatenated along a new ``task`` dimension with the key as coordinate) or
``xarray.open_mfdataset("DIR/tasks/<kind>/*.nc", combine="nested", concat_dim="task")``.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
import traceback as _tb
from pathlib import Path

import numpy as np
import xarray as xr

from dem.versions import library_versions

from .scenefile import write_atomic

__all__ = ["canonical_json", "task_key", "data_digest", "Store", "COMPLETE_ATTR", "KEY_ATTR", "version"]

COMPLETE_ATTR = "multisinter_complete"
KEY_ATTR = "multisinter_key"
DIGEST_ATTR = "multisinter_data_sha256"
TASK_ATTR = "multisinter_task"
PARAMS_ATTR = "multisinter_params"


def version() -> str:
    try:
        from importlib.metadata import version as _v
        return _v("multisinter")
    except Exception:  # noqa: BLE001 - not installed
        return "unknown"


def _plain(obj):
    """JSON-ready copy: numpy scalars/arrays to Python, tuples to lists, keys to str; floats must
    be finite (a NaN parameter has no canonical text)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return _plain(obj.item())
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise ValueError(f"task parameters must be finite numbers, got {obj!r}")
        return obj
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    raise TypeError(f"task parameters must be JSON data (numbers, strings, lists, tables), got "
                    f"{type(obj).__name__}: {obj!r}")


def canonical_json(obj) -> str:
    """One text per value: sorted keys, no spaces, floats as Python's shortest round-trip repr,
    an integral float kept distinct from an int (``1.0`` vs ``1``)."""
    return json.dumps(_plain(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def task_key(name: str, params: dict) -> str:
    """sha256 (hex) of the canonical JSON of ``{"task": name, "params": params}``."""
    return hashlib.sha256(canonical_json({"task": name, "params": params}).encode()).hexdigest()


def data_digest(ds: xr.Dataset) -> str:
    """sha256 over every variable and coordinate (sorted by name): name, dims, dtype, shape,
    values (text arrays by their UTF-8 text). Attributes are not included."""
    h = hashlib.sha256()
    for name in sorted(map(str, ds.variables)):
        v = ds.variables[name]
        a = np.asarray(v.values)
        h.update(f"{name}|{','.join(map(str, v.dims))}|{a.shape}|".encode())
        if a.dtype.kind in "OUS":
            h.update(b"text|" + "\x1f".join(x.decode() if isinstance(x, bytes) else str(x)
                                            for x in a.ravel()).encode())
        else:
            h.update(a.dtype.str.encode() + b"|" + np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _attr_value(v):
    """netCDF attributes hold numbers, strings and 1-D numeric arrays; anything else as JSON."""
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (int, float, str, np.integer, np.floating)):
        return v
    if isinstance(v, np.ndarray) and v.ndim == 1 and v.dtype.kind in "iuf":
        return v
    try:
        return canonical_json(v)
    except (TypeError, ValueError):
        return str(v)


def _write_json_atomic(path: Path, obj):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp):
        with open(tmp, "w") as fh:
            json.dump(obj, fh, indent=1, sort_keys=True)

    return write_atomic(path, write)


class Store:
    """The task results of one run folder (module docstring)."""

    def __init__(self, root):
        self.root = Path(root)

    # -- paths ----------------------------------------------------------------------------------
    def folder(self, kind: str) -> Path:
        if not kind or "/" in kind or kind.startswith("."):
            raise ValueError(f"a task kind is a plain name, got {kind!r}")
        return self.root / "tasks" / kind

    def path(self, kind: str, key: str) -> Path:
        return self.folder(kind) / f"{key}.nc"

    def error_path(self, kind: str, key: str) -> Path:
        return self.root / "errors" / kind / f"{key}.json"

    # -- validation -----------------------------------------------------------------------------
    def status(self, kind: str, key: str) -> str:
        """``"valid"``, ``"missing"``, or why the file cannot be used: ``"unreadable"``,
        ``"wrong key"``, ``"incomplete"`` (no completeness marker), ``"corrupt"`` (digest)."""
        p = self.path(kind, key)
        if not p.exists():
            return "missing"
        try:
            with xr.open_dataset(p, engine="netcdf4", cache=False) as ds:
                if ds.attrs.get(KEY_ATTR) != key:
                    return "wrong key"
                if int(ds.attrs.get(COMPLETE_ATTR, 0)) != 1:
                    return "incomplete"
                ds.load()
                if data_digest(ds) != ds.attrs.get(DIGEST_ATTR):
                    return "corrupt"
        except Exception:  # noqa: BLE001 - any failure to read is an unusable file
            return "unreadable"
        return "valid"

    def valid(self, kind: str, key: str) -> bool:
        return self.status(kind, key) == "valid"

    def load(self, kind: str, key: str) -> xr.Dataset:
        """The stored result, loaded into memory (the file is closed); ``ValueError`` unless valid."""
        s = self.status(kind, key)
        if s != "valid":
            raise ValueError(f"task result {self.path(kind, key)} is {s}")
        with xr.open_dataset(self.path(kind, key), engine="netcdf4", cache=False) as ds:
            return ds.load()

    # -- writing --------------------------------------------------------------------------------
    def write(self, kind: str, key: str, ds: xr.Dataset, task: str, params: dict, extra_attrs=None) -> Path:
        """Write ``ds`` atomically as the result of (``task``, ``params``) with key ``key``."""
        if task_key(task, params) != key:
            raise ValueError(f"key {key} is not the key of task {task!r} with these parameters")
        folder = self.folder(kind)
        folder.mkdir(parents=True, exist_ok=True)
        out = ds.copy()
        out.attrs = {k: _attr_value(v) for k, v in ds.attrs.items()}
        out.attrs.update({TASK_ATTR: task, KEY_ATTR: key, PARAMS_ATTR: canonical_json(params),
                          "multisinter_version": version(),
                          "multisinter_created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")})
        for k, v in library_versions().items():  # where the task did not record its own
            out.attrs.setdefault(k, v)
        for k, v in (extra_attrs or {}).items():
            out.attrs[k] = _attr_value(v)
        out.attrs.pop(COMPLETE_ATTR, None)
        out.attrs.pop(DIGEST_ATTR, None)
        final = self.path(kind, key)

        def write(tmp):
            out.to_netcdf(tmp, engine="netcdf4")
            with xr.open_dataset(tmp, engine="netcdf4", cache=False) as back:
                digest = data_digest(back.load())
            import netCDF4
            with netCDF4.Dataset(tmp, "a") as nc:
                nc.setncattr(DIGEST_ATTR, digest)
                nc.setncattr(COMPLETE_ATTR, 1)  # the last thing written

        write_atomic(final, write)
        self.clear_error(kind, key)
        return final

    def record_error(self, kind: str, key: str, task: str, params: dict, error: BaseException | str,
                     attempts: int, tb: str | None = None) -> Path:
        """Record a task that failed for good (JSON: task, key, params, error, traceback, attempts)."""
        if tb is None and isinstance(error, BaseException):
            tb = "".join(_tb.format_exception(type(error), error, error.__traceback__))
        return _write_json_atomic(self.error_path(kind, key), {
            "task": task, "key": key, "params": json.loads(canonical_json(params)),
            "error": f"{type(error).__name__}: {error}" if isinstance(error, BaseException) else str(error),
            "traceback": tb or "", "attempts": int(attempts), "multisinter_version": version(),
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")})

    def clear_error(self, kind: str, key: str):
        p = self.error_path(kind, key)
        if p.exists():
            p.unlink()

    def errors(self, kind: str) -> list[dict]:
        folder = self.root / "errors" / kind
        out = []
        for p in sorted(folder.glob("*.json")) if folder.is_dir() else []:
            with open(p) as fh:
                out.append(json.load(fh))
        return out

    def remove_partials(self, kind: str) -> int:
        """Delete temporary files left by a writer that died (``.<name>.part``); returns how many."""
        folder = self.folder(kind)
        n = 0
        for p in folder.glob(".*.part") if folder.is_dir() else []:
            try:
                p.unlink()
                n += 1
            except FileNotFoundError:  # pragma: no cover - raced with another cleaner
                pass
        return n

    # -- reading many ---------------------------------------------------------------------------
    def keys(self, kind: str) -> list[str]:
        """Keys of the valid results of ``kind`` (sorted)."""
        folder = self.folder(kind)
        if not folder.is_dir():
            return []
        return sorted(p.stem for p in folder.glob("*.nc") if self.valid(kind, p.stem))

    def open_mfdataset(self, kind: str, keys=None, **kw) -> xr.Dataset:
        """``xarray.open_mfdataset`` over the valid results of ``kind`` (or of ``keys``), nested
        along a new ``task`` dimension whose coordinate is the key; ``kw`` go to open_mfdataset."""
        keys = sorted(keys) if keys is not None else self.keys(kind)
        if not keys:
            raise FileNotFoundError(f"no valid task results of kind {kind!r} under {self.folder(kind)}")
        paths = [str(self.path(kind, k)) for k in keys]
        opts = {"combine": "nested", "concat_dim": "task", "engine": "netcdf4",
                "combine_attrs": "drop_conflicts", "coords": "minimal", "data_vars": "all",
                "compat": "override", "join": "outer"}
        opts.update(kw)
        ds = xr.open_mfdataset(paths, **opts)
        return ds.assign_coords(task=("task", keys))
