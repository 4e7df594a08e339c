"""The result store of a run folder: one netCDF file per task, written atomically, keyed by a hash.

Layout of a run folder ``DIR``::

    DIR/tasks/<kind>/<key>.nc      one task result (an xarray Dataset) per file
    DIR/errors/<kind>/<key>.json   a task that failed after its retries: params, traceback, attempts

``key`` is :func:`task_key`: the sha256 of the canonical JSON of the task function's name, its
parameters and the model version (:func:`model_version`: the package version plus
``dem.versions.MODEL_REVISION``, bumped whenever results change), so the same work always lands
in the same file, whoever computes it and how often (a task recomputed after a worker died
replaces its own file: no duplicates by construction), and a result of another model version is
never reused: it is **stale** (:meth:`Store.status`), recomputed by the sweep and the pipeline
(which then delete the stale file) and counted (:attr:`workflows.sweep.SweepResult.stale`,
:meth:`Store.summary`, ``multisinter report``).

Writing (:meth:`Store.write`): the dataset is written to a temporary name in the same folder,
re-opened, its data digest (sha256 over every variable's name, dtype, shape and values) and then
the completeness marker ``multisinter_complete = 1`` are appended as attributes -- the marker is
the last thing written -- and the file is renamed onto ``<key>.nc`` (``os.replace``: atomic on
POSIX). Provenance attributes: ``multisinter_task`` (function name), ``multisinter_key``,
``multisinter_params`` (JSON), ``multisinter_version``, ``multisinter_model``
(:func:`model_version`),
``multisinter_created`` (UTC, ISO 8601).

Validation (:meth:`Store.valid`): the file opens, carries the expected key and the completeness
marker, and its data, read in full, has the recorded digest. A truncated or corrupted file fails
one of these and is recomputed, never read as data (:meth:`Store.status` says which).

Validation also says ``"stale"``: a complete file of another model version (or of the time before
the model version entered the key).

Analysis: ``Store(DIR).open_mfdataset(kind)``, the valid results of one kind of the current model
version concatenated along a ``task`` dimension (coordinate: the key), each run on its own record
axis: the dimension ``time`` of every file becomes ``record`` (0, 1, ...) with ``time`` kept as a
coordinate ``(task, record)``, so runs with separate time axes are not aligned on the union of
their times (which left each run mostly NaN); a run shorter than the longest is padded at its end
only (``n_records`` along ``task`` says how long each is). The task parameters are coordinates
along ``task`` (scalars, nested tables flattened with ``.``: ``ds.sel(task=key)``,
``ds.where(ds.control == "die", drop=True)``, ``ds.groupby("control")``). With xarray alone::

    xr.open_mfdataset("DIR/tasks/<kind>/*.nc", preprocess=workflows.store.as_run,
                      **workflows.store.MF_OPTIONS)

(:func:`as_run` does the renaming per file; :data:`MF_OPTIONS` spells out ``combine``,
``concat_dim``, ``join``, ``compat``, ``coords``, ``data_vars`` and ``combine_attrs``, so no
default that xarray is changing is relied on). That form reads every file in the folder, stale or
damaged ones included; the Store's reads only the valid ones.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import traceback as _tb
from pathlib import Path

import numpy as np
import xarray as xr

from multisinter.dem.atomic import write_atomic
from multisinter.dem.versions import library_versions, model_version, version

__all__ = [
    "canonical_json",
    "task_key",
    "data_digest",
    "Store",
    "COMPLETE_ATTR",
    "KEY_ATTR",
    "MODEL_ATTR",
    "version",
    "model_version",
    "as_run",
    "MF_OPTIONS",
    "RECORD_DIM",
]

COMPLETE_ATTR = "multisinter_complete"
KEY_ATTR = "multisinter_key"
DIGEST_ATTR = "multisinter_data_sha256"
TASK_ATTR = "multisinter_task"
PARAMS_ATTR = "multisinter_params"
MODEL_ATTR = "multisinter_model"
RECORD_DIM = "record"
MF_OPTIONS = {
    "combine": "nested",
    "concat_dim": "task",
    "join": "outer",
    "compat": "override",
    "coords": "minimal",
    "data_vars": "all",
    "combine_attrs": "drop_conflicts",
    "engine": "netcdf4",
}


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
    raise TypeError(
        f"task parameters must be JSON data (numbers, strings, lists, tables), got "
        f"{type(obj).__name__}: {obj!r}"
    )


def canonical_json(obj) -> str:
    """One text per value: sorted keys, no spaces, floats as Python's shortest round-trip repr,
    an integral float kept distinct from an int (``1.0`` vs ``1``)."""
    return json.dumps(
        _plain(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
    )


def task_key(name: str, params: dict, model: str | None = None) -> str:
    """sha256 (hex) of the canonical JSON of ``{"task": name, "params": params, "model": model}``,
    ``model`` the current :func:`model_version` unless given."""
    model = model_version() if model is None else model
    return hashlib.sha256(
        canonical_json({"task": name, "params": params, "model": model}).encode()
    ).hexdigest()


def data_digest(ds: xr.Dataset) -> str:
    """sha256 over every variable and coordinate (sorted by name): name, dims, dtype, shape,
    values (text arrays by their UTF-8 text). Attributes are not included."""
    h = hashlib.sha256()
    for name in sorted(map(str, ds.variables)):
        v = ds.variables[name]
        a = np.asarray(v.values)
        h.update(f"{name}|{','.join(map(str, v.dims))}|{a.shape}|".encode())
        if a.dtype.kind in "OUS":
            h.update(
                b"text|"
                + "\x1f".join(
                    x.decode() if isinstance(x, bytes) else str(x) for x in a.ravel()
                ).encode()
            )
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
        ``"wrong key"``, ``"incomplete"`` (no completeness marker), ``"stale"`` (a complete file of
        another model version), ``"corrupt"`` (digest)."""
        p = self.path(kind, key)
        if not p.exists():
            return "missing"
        try:
            with xr.open_dataset(p, engine="netcdf4", cache=False) as ds:
                if ds.attrs.get(KEY_ATTR) != key:
                    return "wrong key"
                if int(ds.attrs.get(COMPLETE_ATTR, 0)) != 1:
                    return "incomplete"
                if ds.attrs.get(MODEL_ATTR) != model_version():
                    return "stale"
                ds.load()
                if data_digest(ds) != ds.attrs.get(DIGEST_ATTR):
                    return "corrupt"
        except Exception:  # noqa: BLE001 - any failure to read is an unusable file
            return "unreadable"
        return "valid"

    def valid(self, kind: str, key: str) -> bool:
        return self.status(kind, key) == "valid"

    def load(self, kind: str, key: str) -> xr.Dataset:
        """The stored result, loaded into memory (the file is closed); ``ValueError`` unless
        valid."""
        s = self.status(kind, key)
        if s != "valid":
            raise ValueError(f"task result {self.path(kind, key)} is {s}")
        with xr.open_dataset(self.path(kind, key), engine="netcdf4", cache=False) as ds:
            return ds.load()

    # -- writing --------------------------------------------------------------------------------
    def write(
        self, kind: str, key: str, ds: xr.Dataset, task: str, params: dict, extra_attrs=None
    ) -> Path:
        """Write ``ds`` atomically as the result of (``task``, ``params``) with key ``key``."""
        if task_key(task, params) != key:
            raise ValueError(f"key {key} is not the key of task {task!r} with these parameters")
        folder = self.folder(kind)
        folder.mkdir(parents=True, exist_ok=True)
        out = ds.copy()
        out.attrs = {k: _attr_value(v) for k, v in ds.attrs.items()}
        out.attrs.update(
            {
                TASK_ATTR: task,
                KEY_ATTR: key,
                PARAMS_ATTR: canonical_json(params),
                "multisinter_version": version(),
                MODEL_ATTR: model_version(),
                "multisinter_created": _dt.datetime.now(_dt.timezone.utc).isoformat(
                    timespec="seconds"
                ),
            }
        )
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
            # netCDF4 is imported on first use: the command line imports this module at start
            import netCDF4

            with netCDF4.Dataset(tmp, "a") as nc:
                nc.setncattr(DIGEST_ATTR, digest)
                nc.setncattr(COMPLETE_ATTR, 1)  # the last thing written

        write_atomic(final, write)
        self.clear_error(kind, key)
        return final

    def record_error(
        self,
        kind: str,
        key: str,
        task: str,
        params: dict,
        error: BaseException | str,
        attempts: int,
        tb: str | None = None,
    ) -> Path:
        """Record a task that failed for good (JSON: task, key, params, error, traceback,
        attempts)."""
        if tb is None and isinstance(error, BaseException):
            tb = "".join(_tb.format_exception(type(error), error, error.__traceback__))
        return _write_json_atomic(
            self.error_path(kind, key),
            {
                "task": task,
                "key": key,
                "params": json.loads(canonical_json(params)),
                "error": f"{type(error).__name__}: {error}"
                if isinstance(error, BaseException)
                else str(error),
                "traceback": tb or "",
                "attempts": int(attempts),
                "multisinter_version": version(),
                "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            },
        )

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
        """Delete temporary files left by a writer that died (``.<name>.part``); returns how
        many."""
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
    def kinds(self) -> list[str]:
        """The kinds that have a folder under ``tasks/`` (sorted)."""
        root = self.root / "tasks"
        return sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []

    def keys(self, kind: str) -> list[str]:
        """Keys of the valid results of ``kind`` of the current model version (sorted)."""
        folder = self.folder(kind)
        if not folder.is_dir():
            return []
        return sorted(p.stem for p in folder.glob("*.nc") if self.valid(kind, p.stem))

    def stale(self, kind: str) -> dict:
        """The complete files of ``kind`` written by another model version, by what they computed:
        ``{(task name, canonical params JSON): [path, ...]}`` (read from the attributes only)."""
        out: dict = {}
        folder = self.folder(kind)
        current = model_version()
        for p in sorted(folder.glob("*.nc")) if folder.is_dir() else []:
            a = _file_attrs(p)
            if (
                not a
                or a.get(KEY_ATTR) != p.stem
                or int(a.get(COMPLETE_ATTR, 0)) != 1
                or a.get(MODEL_ATTR) == current
            ):
                continue
            try:
                params = canonical_json(json.loads(str(a.get(PARAMS_ATTR, "null"))))
            except (TypeError, ValueError):
                continue
            out.setdefault((str(a.get(TASK_ATTR)), params), []).append(p)
        return out

    def summary(self, kind: str | None = None) -> dict:
        """What the run folder holds, per kind (all kinds unless ``kind``): ``{kind: {"valid": n,
        "stale": n, "unusable": n, "failed": n}}``: valid results of the current model version,
        complete results of another one (recomputed when their task runs again), files that do
        not validate, recorded failures."""
        out = {}
        for k in [kind] if kind else self.kinds():
            counts = {"valid": 0, "stale": 0, "unusable": 0, "failed": len(self.errors(k))}
            folder = self.folder(k)
            for p in sorted(folder.glob("*.nc")) if folder.is_dir() else []:
                s = self.status(k, p.stem)
                counts["valid" if s == "valid" else "stale" if s == "stale" else "unusable"] += 1
            out[k] = counts
        return out

    def open_mfdataset(self, kind: str, keys=None, **kw) -> xr.Dataset:
        """The valid results of ``kind`` (or of ``keys``) as one dataset along ``task``, each run on
        its own ``record`` axis with ``time`` a coordinate and the task parameters coordinates along
        ``task`` (module docstring: :func:`as_run`, :data:`MF_OPTIONS`); ``kw`` go to
        ``xarray.open_mfdataset`` and replace the options of the same name."""
        keys = sorted(dict.fromkeys(keys)) if keys is not None else self.keys(kind)
        if not keys:
            raise FileNotFoundError(
                f"no valid task results of kind {kind!r} under {self.folder(kind)}"
            )
        paths = [str(self.path(kind, k)) for k in keys]
        rows = []
        for p in paths:
            a = _file_attrs(p) or {}
            rows.append(flat_params(a.get(PARAMS_ATTR)))
        table = _param_columns(rows)
        index = {k: i for i, k in enumerate(keys)}

        def pre(ds):
            i = index[ds.attrs[KEY_ATTR]]
            return as_run(ds, {n: col[i] for n, col in table.items()})

        opts = {**MF_OPTIONS, "preprocess": pre}
        opts.update(kw)
        return xr.open_mfdataset(paths, **opts)


def _file_attrs(path) -> dict | None:
    """The global attributes of a netCDF file, ``None`` if it does not open."""
    try:
        import netCDF4  # on first use: the command line imports this module at start

        with netCDF4.Dataset(str(path), "r") as nc:
            return {k: nc.getncattr(k) for k in nc.ncattrs()}
    except Exception:  # noqa: BLE001 - unreadable
        return None


def flat_params(params) -> dict:
    """Task parameters (a table, or its JSON text) as one level: nested tables joined with ``.``
    (``{"protocol": {"pressure": 3e7}}`` -> ``{"protocol.pressure": 3e7}``), lists as their
    canonical JSON text, ``None`` as ``""``."""
    if params is None:
        return {}
    if isinstance(params, (str, bytes)):
        try:
            params = json.loads(params)
        except ValueError:
            return {}
    out = {}

    def walk(prefix, v):
        if isinstance(v, dict):
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), x)
        elif isinstance(v, (list, tuple)):
            out[prefix] = canonical_json(v)
        elif v is None:
            out[prefix] = ""
        else:
            out[prefix] = v

    if isinstance(params, dict):
        walk("", params)
    return out


def _param_columns(rows: list[dict]) -> dict:
    """One column per parameter name over all rows, of one type: numbers (float, NaN where a row
    lacks it; int where every row has an int), bools where every row has one, else text ("")."""
    names = list(dict.fromkeys(n for r in rows for n in r))
    cols = {}
    for n in names:
        vals = [r.get(n) for r in rows]
        present = [v for v in vals if v is not None]
        if all(isinstance(v, bool) for v in vals):
            cols[n] = vals
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in vals):
            cols[n] = vals
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
            cols[n] = [float("nan") if v is None else float(v) for v in vals]
        else:
            cols[n] = ["" if v is None else str(v) for v in vals]
    return cols


def as_run(ds: xr.Dataset, params: dict | None = None) -> xr.Dataset:
    """One task result made ready to be concatenated with others along ``task`` (the ``preprocess``
    of :meth:`Store.open_mfdataset`): the dimension ``time`` becomes ``record`` (coordinate 0, 1,
    ..., with ``time`` kept as a coordinate), every variable and non-index coordinate gains the
    dimension ``task`` (coordinate: the key), and the parameters (default: the file's own,
    :func:`flat_params` of ``multisinter_params``) and ``n_records`` become coordinates along
    ``task``; a parameter named like a variable of the dataset (``temperature``) is
    ``task_<name>``."""
    key = str(ds.attrs.get(KEY_ATTR, ds.encoding.get("source", "")))
    if params is None:
        params = flat_params(ds.attrs.get(PARAMS_ATTR))
    n = 0
    if "time" in ds.dims:
        n = int(ds.sizes["time"])
        ds = ds.swap_dims({"time": RECORD_DIM}).assign_coords({RECORD_DIM: np.arange(n)})
    names = [c for c in ds.coords if c not in ds.indexes]
    ds = ds.reset_coords(names).expand_dims(task=[key]).set_coords(names)
    coords = {"n_records": ("task", np.array([n]))}
    for name, v in params.items():
        cname = (
            f"task_{name}"
            if name in ds.variables or name in ds.dims or name == "n_records"
            else name
        )
        coords[cname] = ("task", np.array([v]))
    return ds.assign_coords(coords)
