"""Workflow files: TOML in, a validated :class:`Workflow` out (``multisinter sweep | multiscale``).

Sections (every key is optional unless said so; units SI, temperatures also in Celsius with ``_C``)::

    [workflow]        kind = "multiscale" | "sweep" (required), name, description
    [material]        preset = "NiAl" plus overrides of any dem.material.Material field
    [protocol]        the five-stage hot-pressing schedule (SPEC 6): pressure, T_sinter (T_sinter_C),
                      hold, loading_time, heating_rate_K_per_min, cooling_rate_K_per_min, unloading_time
    [homogenization]  material = "olevsky" | "table"; Olevsky parameters (eta0_ref, T_ref, arrhenius,
                      particle_radius, heckel_coefficient, lateral_stress_ratio); with "table" every
                      other key goes to homogenization.identify.default_cases and the sub-table
                      [homogenization.identify] to identify_table
    [sweep]           (kind = "sweep") task = a name of workflows.tasks.TASKS; [sweep.fixed] parameters
                      of every task; [sweep.grid] lists whose Cartesian product makes the tasks
    [fem]             fem.DieConfig fields (radius, height, fill_density, nr, nz, wall_friction, ...)
                      plus vtu, xdmf (write them, default true) and output_stride
    [cluster]         n_workers, scheduler (address of an existing dask scheduler), retries
    [output]          table, fem, report: paths inside the output folder

A workflow file is data: no value is evaluated or imported (a sweep names a task of the registry,
never a module); every output path must resolve inside the output folder (absolute paths and
``..`` that leave it are errors). Errors are :class:`workflows.scenefile.SceneError` naming the
file, ``section.key`` and the value, with the closest valid key for a misspelt one.
"""
from __future__ import annotations

import dataclasses
import inspect
import itertools
import os
from dataclasses import dataclass
from pathlib import Path

from .scenefile import (CELSIUS_OFFSET, SCHEMA as SCENE_SCHEMA, Key, SceneError, _check_value, _suggest, deep_merge,
                        read_toml, unknown_key_message)
from .tasks import OLEVSKY_KEYS, TASKS, load_function

__all__ = ["Workflow", "WORKFLOW_SCHEMA", "load_workflow", "inside"]

KINDS = ("multiscale", "sweep")
MS, SW = frozenset({"multiscale"}), frozenset({"sweep"})
BOTH = MS | SW


def _k(type_, kinds=BOTH, doc="", **kw):
    return Key(type_, kinds, doc=doc, **kw)


def _fem_keys():
    """Keys of [fem]: the fields of fem.DieConfig (typed by their defaults) and the export options."""
    import fem
    keys = {}
    for f in dataclasses.fields(fem.DieConfig):
        if f.name in ("last_good_path",):  # a path: the pipeline sets it inside the output folder
            continue
        d = f.default
        t = ("bool" if isinstance(d, bool) else "int" if isinstance(d, int) else "float" if isinstance(d, float)
             else "str_list" if isinstance(d, tuple) else "str" if isinstance(d, str)
             else "int" if f.name in ("intorder",) else "float")
        keys[f.name] = _k(t, MS, f"fem.DieConfig.{f.name} (default {d!r})")
    keys["vtu"] = _k("bool", MS, "write the VTU series (ParaView .pvd), default true")
    keys["xdmf"] = _k("bool", MS, "write the XDMF time series, default true")
    keys["output_stride"] = _k("int", MS, "every n-th step in VTU/XDMF", lo=1, lo_open=False)
    return keys


WORKFLOW_SCHEMA: dict[str, dict[str, Key]] = {
    "workflow": {"kind": _k("str", doc=" | ".join(KINDS), choices=KINDS),
                 "name": _k("str", doc="a name for the run"),
                 "description": _k("str", doc="free text")},
    "material": dict(SCENE_SCHEMA["material"]),
    "protocol": {
        "pressure": _k("float", MS, "final punch pressure [Pa]", lo=0.0, hi=1e9, hi_open=False),
        "T_sinter": _k("float", MS, "hold temperature [K] (T_sinter_C: degC)", lo=0.0),
        "hold": _k("float", MS, "duration of the sintering hold [s]", lo=0.0),
        "loading_time": _k("float", MS, "pressure ramp [s]", lo=0.0),
        "heating_rate_K_per_min": _k("float", MS, "heating rate [K/min]", lo=0.0),
        "cooling_rate_K_per_min": _k("float", MS, "cooling rate [K/min]", lo=0.0),
        "unloading_time": _k("float", MS, "unloading ramp [s]", lo=0.0),
    },
    "homogenization": {
        "material": _k("str", MS, "olevsky (closed form) | table (identified from RVE runs)",
                       choices=("olevsky", "table")),
        "eta0_ref": _k("float", MS, "Olevsky: dense viscosity at T_ref [Pa s]", lo=0.0),
        "T_ref": _k("float", MS, "Olevsky: reference temperature [K]", lo=0.0),
        "arrhenius": _k("bool", MS, "Olevsky: Arrhenius temperature dependence"),
        "particle_radius": _k("float", MS, "Olevsky: r0 of the sintering stress [m]", lo=0.0),
        "heckel_coefficient": _k("float", MS, "Olevsky: Heckel k_H [1/Pa]", lo=0.0),
        "lateral_stress_ratio": _k("float", MS, "Olevsky: k0", lo=0.0, hi=1.0, lo_open=False),
        "extrapolation": _k("str", MS, "table: outside the table's densities 'error' (default) or 'clamp'",
                            choices=("error", "clamp")),
    },
    "sweep": {"task": _k("str", SW, "a registered task: " + " | ".join(TASKS), choices=tuple(TASKS))},
    "fem": {},  # filled lazily (imports fem)
    "cluster": {
        "n_workers": _k("int", BOTH, "local cluster size (default: the cores available)", lo=1, lo_open=False),
        "scheduler": _k("str", BOTH, "address of an existing dask scheduler (tcp://host:8786 or a .json "
                        "scheduler file)"),
        "retries": _k("int", BOTH, "re-executions of a failed task (default 2)", lo=0, lo_open=False),
    },
    "output": {
        "table": _k("str", MS, "constitutive table (netCDF), default constitutive_table.nc"),
        "fem": _k("str", MS, "folder of the FE results, default fem"),
        "report": _k("str", MS, "folder of the report, default report"),
    },
}
SECTION_KINDS = {"workflow": BOTH, "material": BOTH, "protocol": MS, "homogenization": MS, "sweep": SW,
                 "fem": MS, "cluster": BOTH, "output": MS}
SUBTABLES = {("homogenization", "identify"), ("sweep", "fixed"), ("sweep", "grid")}
CELSIUS = {("protocol", "T_sinter"), ("material", "melting_point")}
OUTPUT_DEFAULTS = {"table": "constitutive_table.nc", "fem": "fem", "report": "report"}


def _schema():
    if not WORKFLOW_SCHEMA["fem"]:
        WORKFLOW_SCHEMA["fem"] = _fem_keys()
    return WORKFLOW_SCHEMA


def _err(path, key, value, msg):
    return SceneError(f"{key}: {msg}" if key else msg, path=path, key=key, value=value)


def inside(root, rel, key="output", path=None) -> Path:
    """``root / rel`` if it stays inside ``root``; else a SceneError naming ``key``. Refused:
    absolute paths, ``~``, ``..`` that climb out (checked on the text), and, when ``root`` is
    given, any path that resolves outside it through a symbolic link."""
    if not isinstance(rel, str) or not rel.strip():
        raise _err(path, key, rel, "must be a non-empty relative path inside the output folder")
    if os.path.isabs(rel) or rel.startswith("~"):
        raise _err(path, key, rel, "must be a relative path inside the output folder, not an absolute one")
    norm = os.path.normpath(rel)
    if norm == os.curdir:
        raise _err(path, key, rel, "must name something inside the output folder, not the folder itself")
    if norm == os.pardir or norm.startswith(os.pardir + os.sep):
        raise _err(path, key, rel, "leaves the output folder ('..' climbs out of it)")
    if root is None:
        return Path(norm)
    base = Path(root).resolve()
    target = (base / norm).resolve()
    if base not in target.parents:
        raise _err(path, key, rel, f"leaves the output folder {base} (resolves to {target} through a link)")
    return target


def _check_any(path, key, v):
    """A parameter value of a sweep or of the homogenization layer: TOML data only."""
    if isinstance(v, dict):
        return {k: _check_any(path, f"{key}.{k}", x) for k, x in v.items()}
    if isinstance(v, list):
        return [_check_any(path, key, x) for x in v]
    if isinstance(v, (bool, int, float, str)):
        if isinstance(v, float) and v != v:
            raise _err(path, key, v, "must be a number, got nan")
        return v
    raise _err(path, key, v, f"must be a number, string, boolean, list or table, got {type(v).__name__}")


def _check_params(path, section, fn, params: dict):
    """Names of ``params`` against the signature of ``fn`` (any name when it takes ``**kw``)."""
    sig = inspect.signature(fn)
    if hasattr(fn, "parameters"):  # a wrapper names the parameters it passes on
        names = list(fn.parameters())
    elif any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
        return
    else:
        names = [n for n, p in sig.parameters.items() if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)]
    for k in params:
        if k not in names:
            hint = _suggest(k, names)
            raise _err(path, f"{section}.{k}", params[k], f"unknown parameter {k!r} of {fn.__module__}."
                       f"{fn.__qualname__}" + (f"; did you mean {section}.{hint}?" if hint else "")
                       + f" (parameters: {', '.join(names)})")


@dataclass
class Workflow:
    """A validated workflow file."""

    kind: str
    config: dict  # validated sections (SI; Celsius converted)
    path: Path | None = None
    text: str | None = None  # the file as written

    def section(self, name) -> dict:
        return self.config.get(name, {})

    @property
    def name(self) -> str:
        return self.section("workflow").get("name", self.path.stem if self.path else "workflow")

    @property
    def retries(self) -> int:
        return self.section("cluster").get("retries", 2)

    @property
    def material_kind(self) -> str:
        return self.section("homogenization").get("material", "olevsky")

    def schedule(self):
        from .tasks import schedule_from_protocol
        return schedule_from_protocol(self.section("protocol"))

    def olevsky_params(self) -> dict:
        return {k: v for k, v in self.section("homogenization").items() if k in OLEVSKY_KEYS}

    def case_options(self) -> dict:
        h = self.section("homogenization")
        return {k: v for k, v in h.items() if k not in OLEVSKY_KEYS and k not in ("material", "identify",
                                                                                   "extrapolation")}

    def identify_options(self) -> dict:
        return dict(self.section("homogenization").get("identify", {}))

    def fem_config(self) -> dict:
        return {k: v for k, v in self.section("fem").items() if k not in ("vtu", "xdmf", "output_stride")}

    def output_paths(self, root) -> dict:
        """``{"table": Path, "fem": Path, "report": Path}`` inside ``root`` (checked again here:
        the root is known only now)."""
        op = {**OUTPUT_DEFAULTS, **self.section("output")}
        return {k: inside(root, v, f"output.{k}", self.path) for k, v in op.items()}

    def sweep_params(self) -> list[dict]:
        """The tasks of a ``sweep`` workflow: [sweep.fixed] merged with each point of the grid;
        ``material`` / ``protocol`` sections go to tasks that take them."""
        sw = self.section("sweep")
        fixed = dict(sw.get("fixed", {}))
        fn = load_function(TASKS[sw["task"]])
        sig = inspect.signature(fn).parameters
        if "material" in sig and self.section("material") and "material" not in fixed:
            fixed["material"] = dict(self.section("material"))
        grid = sw.get("grid", {})
        names = list(grid)
        out = []
        for combo in itertools.product(*(grid[n] for n in names)) if names else [()]:
            out.append({**fixed, **dict(zip(names, combo))})
        return out


def load_workflow(source, overrides: dict | None = None) -> Workflow:
    """Read (a path) or take (a dict) a workflow, merge ``overrides`` ({section: {key: value}}, a
    value None removes a key), validate it completely. Raises SceneError on the first problem."""
    text = None
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        raw = read_toml(path)
        try:
            text = path.read_text()
        except OSError:  # pragma: no cover - read a moment ago
            text = None
    elif isinstance(source, dict):
        path, raw = None, source
    else:
        raise TypeError(f"a workflow is a path or a dict, got {type(source).__name__}")
    cfg = deep_merge(raw, overrides)
    schema = _schema()
    for sec, body in cfg.items():
        if sec not in schema:
            hint = _suggest(sec, schema)
            raise _err(path, sec, body, f"unknown section [{sec}]" + (f"; did you mean [{hint}]?" if hint else "")
                       + f" (sections: {', '.join(f'[{s}]' for s in schema)})")
        if not isinstance(body, dict):
            raise _err(path, sec, body, f"[{sec}] must be a table of keys, got {body!r}")
    wf = cfg.get("workflow", {})
    if "kind" not in wf:
        raise _err(path, "workflow.kind", None, f"missing: every workflow file needs [workflow] kind = "
                   f"{' | '.join(repr(k) for k in KINDS)}")
    kind = _check_value(path, "workflow", "kind", schema["workflow"]["kind"], wf["kind"])
    out: dict[str, dict] = {}
    for sec, body in cfg.items():
        if kind not in SECTION_KINDS[sec]:
            users = " and ".join(sorted(SECTION_KINDS[sec]))
            raise _err(path, sec, body, f"section [{sec}] is not used by a {kind} workflow (only by {users})")
        vals = {}
        for name, v in body.items():
            if (sec, name) in SUBTABLES:
                if not isinstance(v, dict):
                    raise _err(path, f"{sec}.{name}", v, f"must be a table ([{sec}.{name}])")
                vals[name] = _check_any(path, f"{sec}.{name}", v)
                continue
            shown = name
            if name.endswith("_C") and (sec, name[:-2]) in CELSIUS:
                if name[:-2] in body:
                    raise _err(path, f"{sec}.{name}", v, f"give either {sec}.{name[:-2]} [K] or {sec}.{name} "
                               f"[degC], not both")
                c = _check_value(path, sec, name, Key("float"), v)
                name, v = name[:-2], c + CELSIUS_OFFSET
            spec = schema[sec].get(name)
            if spec is None:
                if sec == "homogenization":  # options of the RVE cases, checked below
                    vals[name] = _check_any(path, f"{sec}.{name}", v)
                    continue
                msg = unknown_key_message(sec, name, list(schema[sec]) + [s for (t, s) in SUBTABLES if t == sec],
                                          schema)
                raise _err(path, f"{sec}.{name}", v, msg + f" (keys of [{sec}]: {', '.join(schema[sec]) or 'none'})")
            if spec.type == "str_list":
                if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
                    raise _err(path, f"{sec}.{shown}", v, f"must be a list of strings, got {v!r}")
                vals[name] = list(v)
                continue
            vals[name] = _check_value(path, sec, shown, spec, v)
        out[sec] = vals
    _cross_checks(kind, out, path)
    return Workflow(kind, out, path, text)


def _cross_checks(kind, cfg, path):
    from dem.material import get_material

    mat = dict(cfg.get("material", {}))
    try:
        material = get_material(mat.pop("preset", "NiAl"), **mat)
    except (ValueError, KeyError) as e:
        raise _err(path, None, None, f"[material]: {e.args[0] if e.args else e}") from None
    cl = cfg.get("cluster", {})
    if "scheduler" in cl and "n_workers" in cl:
        raise _err(path, "cluster.n_workers", cl["n_workers"], "sizes the local cluster; it cannot be combined "
                   "with cluster.scheduler (the existing cluster has its own workers)")
    if kind == "sweep":
        sw = cfg.get("sweep", {})
        if "task" not in sw:
            raise _err(path, "sweep.task", None, f"missing: a sweep names its task ({' | '.join(TASKS)})")
        fn = load_function(TASKS[sw["task"]])
        fixed, grid = sw.get("fixed", {}), sw.get("grid", {})
        for k, v in grid.items():
            if not isinstance(v, list) or not v:
                raise _err(path, f"sweep.grid.{k}", v, "must be a non-empty list of values (the grid axis)")
            if k in fixed:
                raise _err(path, f"sweep.grid.{k}", v, f"is also in [sweep.fixed]; give it once")
        _check_params(path, "sweep.fixed", fn, fixed)
        _check_params(path, "sweep.grid", fn, grid)
        return
    pr = cfg.get("protocol", {})
    T = pr.get("T_sinter", 1673.15)
    if not (material.T_switch <= T < material.melting_point):
        shown = f"{T - CELSIUS_OFFSET:g} degC" if "T_sinter" in pr else f"{T:g} K"
        raise _err(path, "protocol.T_sinter", T, f"must lie in [T_switch = {material.T_switch:g} K, T_m = "
                   f"{material.melting_point:g} K), got {shown}")
    try:
        from .tasks import schedule_from_protocol
        schedule_from_protocol(pr)
    except ValueError as e:
        raise _err(path, None, None, f"[protocol]: {e}") from None
    h = cfg.get("homogenization", {})
    mk = h.get("material", "olevsky")
    extra = {k: v for k, v in h.items() if k not in WORKFLOW_SCHEMA["homogenization"] and k != "identify"}
    if mk == "olevsky":
        if extra or "identify" in h or "extrapolation" in h:
            k = next(iter(extra), "identify" if "identify" in h else "extrapolation")
            raise _err(path, f"homogenization.{k}", h[k], "is an option of the RVE identification, used only with "
                       "homogenization.material = 'table' (material is 'olevsky')")
        try:
            from .tasks import olevsky_from_params
            olevsky_from_params({k: v for k, v in h.items() if k in OLEVSKY_KEYS}, cfg.get("material"))
        except ValueError as e:
            raise _err(path, None, None, f"[homogenization]: {e}") from None
    else:
        oly = [k for k in h if k in OLEVSKY_KEYS]
        if oly:
            raise _err(path, f"homogenization.{oly[0]}", h[oly[0]], "is a parameter of the Olevsky material, "
                       "not used with homogenization.material = 'table'")
        try:
            from homogenization.identify import default_cases, identify_table
            from homogenization.table import TableMaterial  # noqa: F401
        except ImportError as e:
            raise _err(path, "homogenization.material", mk, f"'table' needs homogenization.identify and "
                       f"homogenization.table, which this installation lacks ({e})") from None
        _check_params(path, "homogenization", default_cases, extra)
        _check_params(path, "homogenization.identify", identify_table, h.get("identify", {}))
    fe = cfg.get("fem", {})
    import fem
    try:
        fem.DieConfig(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in fe.items()
                         if k not in ("vtu", "xdmf", "output_stride")})
    except (ValueError, TypeError) as e:
        msg = str(e)
        key = next((f"fem.{k}" for k in fe if f"DieConfig.{k}" in msg), None)
        raise _err(path, key, fe.get(key[4:]) if key else None, msg) from None
    for k, v in cfg.get("output", {}).items():
        inside(None, v, f"output.{k}", path)
