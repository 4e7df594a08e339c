"""Calibration of the paper's fitting parameter against Table 2 (``multisinter calibrate``; SPEC
3.3, 10).

The paper treated the activation enthalpy of grain-boundary diffusion ``dH_gb`` as "a fitting
parameter". This module fits it the same way, with the die scene of the project and every input the
paper does not give made explicit:

1. **Search** at the fitting pressure (default 30 MPa): a first bracket of ``n_grid`` values across
   ``bounds`` plus the paper's own value, run in parallel, then golden-section search in the bracket
   of the best one down to ``xtol`` (at most ``max_trials`` values). A value is one **trial**: the
   full hot-pressing protocol in the die (:func:`workflows.tasks.die_hot_pressing_task`) for every
   packing seed of ``seeds`` (replicas), each a task of the store (``DIR/tasks/die_hot_pressing``:
   cached, so a second call reuses every run; on the dask cluster). The objective is the RMS
   difference between the seed-mean simulated density and the measured one over the points of that
   pressure, the points at the times of ``point_times``
   (:data:`workflows.accessor.POINT_TIMES`), the density on ``measure`` (default the union solid
   fraction, which cannot pass 1). With ``contact.mass_conservation`` (the default) the particles
   grow to return the overlap volume (:mod:`dem.mass_conservation`, global mode).
2. **Held out**: the fitted value at the other pressures (default 5 MPa), and the best value per
   pressure (its own search), so the report says whether one value serves both.
3. **Sensitivity** to the unknown inputs: for each alternative of ``[[sensitivity]]`` (by default:
   the points all in the hold, the density as sum(m)/(rho V), no mass conservation, heating at
   10 K/min, a frictionless fill), the search again and the
   held-out error at its fitted value.
4. **Verification**: the fitted value at ``verification.n_particles`` (1751, the paper's die) at
   every pressure, and its difference to the 300-particle seed mean.

A trial whose run fails (a ``SimulationError``: unstable, ...) is recorded (``DIR/errors/``, the
trial table with the reason) and scores infinity; the search goes on. If every value of the first
bracket fails, the calibration stops and says why.

Outputs in ``DIR``: ``material.toml`` (the fitted material, nameable from scene and workflow files
as ``[material] file = ...``, with the fit's provenance), ``calibration.nc`` (every trial and the
point-by-point comparison), ``report/index.md`` with ``report/fit.png`` (curves with the points) and
``report/objective.png``, ``run.log``.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from multisinter.dem.atomic import write_atomic
from multisinter.dem.material import K_BOLTZMANN, R_GAS, get_material
from multisinter.dem.sintering import CAPS, DEFAULT_CAP, DEFAULT_LAW, LAWS
from multisinter.dem.versions import library_versions, model_version

from .accessor import POINT_TIMES, read_measured
from .errors import scene_error
from .logs import SUMMARY, get_logger, run_log
from .schema import Key, unknown_key_message
from .store import Store, canonical_json
from .sweep import dask_client, run_sweep
from .tasks import material_from_params
from .tomlio import deep_merge, parse_toml, read_text_file, resolve_material_file
from .workflow import WORKFLOW_SCHEMA, _check_protocol, _check_table, _material_of

log = get_logger("calibrate")

__all__ = [
    "CalibrationConfig",
    "CalibrationError",
    "load_calibration",
    "run_calibration",
    "CALIBRATION_SCHEMA",
    "DEFAULT_SENSITIVITY",
    "golden_search",
]

TASK = "die_hot_pressing"
PARAMETERS = {"dH_gb": ("J/mol", "activation enthalpy of grain-boundary diffusion")}
MEASURES = (
    "union_solid_fraction",
    "core_union_solid_fraction",
    "relative_density",
    "solid_fraction",
)
PACKING_KEYS = ("insertion_solid_fraction", "settle_pressure", "packing_friction")
PROTOCOL_KEYS = (
    "loading_time",
    "heating_rate_K_per_min",
    "cooling_rate_K_per_min",
    "unloading_time",
    "hold",
)
OBJECTIVE_KEYS = ("point_times", "measure")  # alternatives that reuse the same runs
DEFAULT_SENSITIVITY = (
    {"name": "points in the hold", "point_times": "hold"},
    {"name": "density as sum(m) / (rho V)", "measure": "relative_density"},
    {"name": "no mass conservation", "mass_conservation": False},
    {"name": "heating 10 K/min", "heating_rate_K_per_min": 10.0},
    {"name": "frictionless fill", "packing_friction": 0.0},
)
GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


class CalibrationError(RuntimeError):
    """The calibration cannot go on (every trial of a bracket failed, ...); the message says why."""


# ------------------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------------------
def _k(type_, doc, **kw):
    return Key(type_, doc=doc, **kw)


def _schema():
    """The keys of a calibration file, section by section (the shared ones from the workflow
    schema)."""
    return {
        "calibration": {
            "parameter": _k("str", "the fitted material field", choices=tuple(PARAMETERS)),
            "bounds": _k(
                "float_list", "search interval of the parameter [J/mol]", lo=0.0, min_len=2
            ),
            "fit_pressure": _k("float", "punch pressure of the fitted points [Pa]", lo=0.0, hi=1e9),
            "held_out_pressures": _k(
                "float_list", "pressures not fitted, only compared [Pa]", lo=0.0, hi=1e9, min_len=0
            ),
            "seeds": _k(
                "int_list", "packing seeds: the replicas of every trial", lo=0, lo_open=False
            ),
            "n_grid": _k(
                "int",
                "values of the first bracket (evenly spaced in bounds)",
                lo=3,
                lo_open=False,
                hi=50,
                hi_open=False,
            ),
            "xtol": _k("float", "width of the final bracket [J/mol]", lo=0.0),
            "max_trials": _k(
                "int", "most values tried per search", lo=3, lo_open=False, hi=200, hi_open=False
            ),
            "point_times": _k("str", "times of the measured points", choices=tuple(POINT_TIMES)),
            "measure": _k(
                "str", "simulated density compared with the measured one", choices=MEASURES
            ),
            "measured_file": _k("str", "CSV of measured densities (default: Table 2 of the paper)"),
            "fit_held_out": _k("bool", "also the best value per held-out pressure"),
            "sensitivity": _k("bool", "run the [[sensitivity]] alternatives"),
        },
        "die": {
            "n_particles": _k(
                "int", "particles in the die", lo=2, lo_open=False, hi=1_000_000, hi_open=False
            ),
            "die_diameter": _k("float", "die diameter [m]", lo=0.0),
            "insertion_solid_fraction": _k(
                "float", "solid fraction of the random insertion", lo=0.01, hi=0.45
            ),
            "settle_pressure": _k("float", "punch pressure of the settled loose fill [Pa]", lo=0.0),
            "packing_friction": _k(
                "float", "friction during the fill (default: the material's)", lo=0.0, lo_open=False
            ),
        },
        "contact": {
            "sintering_law": _k("str", "named sintering law (dem.sintering)", choices=tuple(LAWS)),
            "neck_cap": _k(
                "str", "behaviour at the neck cap a_max (dem.sintering)", choices=tuple(CAPS)
            ),
            "mass_conservation": _k(
                "bool", "radius growth returns the overlap volume (dem.mass_conservation)"
            ),
        },
        "numerics": {
            "inertia_target": _k("float", "target inertia number", lo=0.0, hi=1.0),
            "mass_scaling_mode": _k("str", "mass scaling", choices=("uniform", "per_particle")),
            "n_output": _k(
                "int", "records per stage", lo=2, lo_open=False, hi=10_000, hi_open=False
            ),
        },
        "verification": {
            "enabled": _k("bool", "run the verification at n_particles"),
            "n_particles": _k(
                "int",
                "particles of the verification die",
                lo=2,
                lo_open=False,
                hi=1_000_000,
                hi_open=False,
            ),
            "die_diameter": _k("float", "its die diameter [m]", lo=0.0),
            "seeds": _k("int_list", "its packing seeds", lo=0, lo_open=False),
        },
        "protocol": WORKFLOW_SCHEMA["protocol"],
        "material": WORKFLOW_SCHEMA["material"],
        "cluster": {
            k: WORKFLOW_SCHEMA["cluster"][k] for k in ("n_workers", "scheduler", "retries")
        },
    }


CALIBRATION_SCHEMA = _schema()


@dataclass(frozen=True)
class CalibrationConfig:
    """A validated calibration (:func:`load_calibration`). Units SI; the parameter in J/mol."""

    parameter: str = "dH_gb"
    bounds: tuple = (130e3, 200e3)
    fit_pressure: float = 30e6
    held_out_pressures: tuple = (5e6,)
    seeds: tuple = (0, 1, 2)
    n_grid: int = 4
    xtol: float = 3e3
    max_trials: int = 10
    point_times: str = "heating_hold"
    measure: str = "union_solid_fraction"
    measured_file: str | None = None
    fit_held_out: bool = True
    sensitivity_enabled: bool = True
    n_particles: int = 300
    die_diameter: float = 120e-6
    packing: dict = field(default_factory=dict)
    sintering_law: str | None = None
    neck_cap: str | None = None
    mass_conservation: bool = True
    numerics: dict = field(default_factory=dict)
    protocol: dict = field(default_factory=dict)
    material: dict = field(default_factory=lambda: {"preset": "NiAl"})
    material_source: str | None = None
    sensitivity: tuple = DEFAULT_SENSITIVITY
    verification: dict = field(
        default_factory=lambda: {
            "enabled": True,
            "n_particles": 1751,
            "die_diameter": 200e-6,
            "seeds": [0],
        }
    )
    cluster: dict = field(default_factory=dict)
    path: str | None = None
    text: str | None = None

    @property
    def law(self) -> str:
        return self.sintering_law or DEFAULT_LAW

    @property
    def cap(self) -> str:
        return self.neck_cap or DEFAULT_CAP

    @property
    def paper_value(self) -> float:
        return float(getattr(get_material(), self.parameter))


def load_calibration(source=None, overrides: dict | None = None) -> CalibrationConfig:
    """A :class:`CalibrationConfig` from a TOML file (or a dict; ``None``: every default), with
    ``overrides`` (``{"section": {"key": value}}``, as ``--set``) merged in. Every key and value is
    checked before anything runs; errors are :class:`workflows.errors.SceneError` naming the
    key."""
    schema = CALIBRATION_SCHEMA
    path, text = None, None
    if source is None:
        cfg = {}
    elif isinstance(source, dict):
        cfg = json.loads(json.dumps(source))
    else:
        path = Path(source)
        text = read_text_file(path, "calibration file")
        cfg = parse_toml(text, path)
    if overrides:
        cfg = deep_merge(cfg, overrides)
    mat_raw = cfg.get("material")
    material_source = mat_raw.get("file") if isinstance(mat_raw, dict) else None
    cfg = resolve_material_file(cfg, path)
    sens_in = cfg.pop("sensitivity", None)
    for sec in cfg:
        if sec not in schema:
            raise scene_error(
                path,
                sec,
                None,
                unknown_key_message("", sec, list(schema) + ["sensitivity"], {}).replace(
                    "key", "section", 1
                ),
            )
    vals = {
        sec: _check_table(
            path, sec, cfg.get(sec, {}), schema[sec], celsius={"T_sinter", "melting_point"}
        )
        for sec in schema
    }
    c = vals["calibration"]
    kw = {}
    for k in (
        "parameter",
        "fit_pressure",
        "n_grid",
        "xtol",
        "max_trials",
        "point_times",
        "measure",
        "fit_held_out",
    ):
        if k in c:
            kw[k] = c[k]
    if "sensitivity" in c:
        kw["sensitivity_enabled"] = c["sensitivity"]
    if "bounds" in c:
        b = c["bounds"]
        if len(b) != 2:
            raise scene_error(
                path, "calibration.bounds", b, f"must be [lower, upper], got {len(b)} values"
            )
        if not b[0] < b[1]:
            raise scene_error(
                path,
                "calibration.bounds",
                b,
                f"must be increasing, [lower, upper]: got {b!r} (bounds reversed or equal)",
            )
        kw["bounds"] = (float(b[0]), float(b[1]))
    if "held_out_pressures" in c:
        kw["held_out_pressures"] = tuple(float(x) for x in c["held_out_pressures"])
    if "seeds" in c:
        if len(set(c["seeds"])) != len(c["seeds"]):
            raise scene_error(path, "calibration.seeds", c["seeds"], "has a seed twice")
        kw["seeds"] = tuple(int(x) for x in c["seeds"])
    if "measured_file" in c:
        mf = Path(c["measured_file"])
        if not mf.is_absolute() and path is not None:
            mf = path.parent / mf
        if not mf.exists():
            raise scene_error(
                path, "calibration.measured_file", c["measured_file"], f"no such file {mf}"
            )
        kw["measured_file"] = str(mf)
    d = vals["die"]
    for k in ("n_particles", "die_diameter"):
        if k in d:
            kw[k] = d[k]
    kw["packing"] = _packing_of(d)
    con = vals["contact"]
    kw["sintering_law"], kw["neck_cap"] = con.get("sintering_law"), con.get("neck_cap")
    kw["mass_conservation"] = bool(con.get("mass_conservation", True))
    kw["numerics"] = dict(vals["numerics"])
    mat = vals["material"] or {"preset": "NiAl"}
    material = _material_of(path, "material", mat)
    kw["material"] = mat
    kw["protocol"] = (
        _check_protocol(path, "protocol", cfg.get("protocol", {}), material)
        if cfg.get("protocol")
        else {}
    )
    v = vals["verification"]
    kw["verification"] = {
        "enabled": v.get("enabled", True),
        "n_particles": v.get("n_particles", 1751),
        "die_diameter": v.get("die_diameter", 200e-6),
        "seeds": list(v.get("seeds", [0])),
    }
    kw["cluster"] = dict(vals["cluster"])
    if sens_in is not None:
        kw["sensitivity"] = tuple(
            _check_sensitivity(path, sens_in, mat, kw.get("parameter", "dH_gb"))
        )
    cc = CalibrationConfig(
        path=str(path) if path else None, text=text, material_source=material_source, **kw
    )
    _check_points(cc, path)
    return cc


def _packing_of(d: dict) -> dict:
    pk = {k: d[k] for k in ("insertion_solid_fraction", "settle_pressure") if k in d}
    if "packing_friction" in d:
        pk["friction"] = d["packing_friction"]
    return pk


def _check_sensitivity(path, items, material_table, parameter) -> list[dict]:
    if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
        raise scene_error(
            path,
            "sensitivity",
            items,
            "must be an array of tables ([[sensitivity]] with name = ...)",
        )
    schema = CALIBRATION_SCHEMA
    rules = {
        "name": Key("str"),
        "point_times": schema["calibration"]["point_times"],
        "measure": schema["calibration"]["measure"],
        "mass_conservation": schema["contact"]["mass_conservation"],
        **{k: schema["die"][k] for k in PACKING_KEYS},
        **{k: schema["protocol"][k] for k in PROTOCOL_KEYS},
    }
    out, names = [], set()
    for i, item in enumerate(items):
        label = f"sensitivity[{i}]"
        mat_over = item.get("material") if isinstance(item, dict) else None
        vals = _check_table(path, label, {k: v for k, v in item.items() if k != "material"}, rules)
        if mat_over is not None:
            # a second parameter: the search again with other material values (the fitted one
            # excluded)
            mo = _check_table(
                path, f"{label}.material", mat_over, schema["material"], celsius={"melting_point"}
            )
            if "preset" in mo or "file" in mo:
                raise scene_error(
                    path,
                    f"{label}.material",
                    mat_over,
                    "changes material fields only (no preset or file)",
                )
            if parameter in mo:
                raise scene_error(
                    path,
                    f"{label}.material.{parameter}",
                    mo[parameter],
                    "is the fitted parameter: every alternative fits it again",
                )
            if not mo:
                raise scene_error(
                    path,
                    f"{label}.material",
                    mat_over,
                    "is empty: give the material fields it changes",
                )
            _material_of(path, f"{label}.material", {**material_table, **mo})
            vals["material"] = mo
        if "name" not in vals:
            raise scene_error(path, f"{label}.name", None, "missing: every alternative has a name")
        if vals["name"] in names:
            raise scene_error(path, f"{label}.name", vals["name"], "is used twice")
        if len(vals) == 1:
            raise scene_error(
                path,
                label,
                item,
                "changes nothing: give point_times, measure, mass_conservation, a packing "
                "or a protocol key, or a [material] table of fields",
            )
        names.add(vals["name"])
        prot = {k: vals[k] for k in PROTOCOL_KEYS if k in vals}
        if prot:
            _check_protocol(path, label, prot, _material_of(path, "material", material_table))
        out.append(vals)
    return out


def _check_points(cfg: CalibrationConfig, path):
    rows = read_measured(cfg.measured_file)
    have = sorted({r["pressure_MPa"] for r in rows})
    for key, p in [("calibration.fit_pressure", cfg.fit_pressure)] + [
        ("calibration.held_out_pressures", p) for p in cfg.held_out_pressures
    ]:
        if not any(abs(r["pressure_MPa"] * 1e6 - p) < 1.0 for r in rows):
            raise scene_error(
                path,
                key,
                p,
                f"no measured points at {p / 1e6:g} MPa (the measured file has "
                f"{', '.join(f'{x:g}' for x in have)} MPa)",
            )
    if any(abs(p - cfg.fit_pressure) < 1.0 for p in cfg.held_out_pressures):
        raise scene_error(
            path,
            "calibration.held_out_pressures",
            list(cfg.held_out_pressures),
            "contains the fitting pressure: a held-out point is one not fitted",
        )
    lo, hi = cfg.bounds
    if cfg.xtol >= hi - lo:
        raise scene_error(
            path,
            "calibration.xtol",
            cfg.xtol,
            f"must be below the width of calibration.bounds ({hi - lo:g})",
        )


# ------------------------------------------------------------------------------------------------
# the search
# ------------------------------------------------------------------------------------------------
def golden_search(
    evaluate, lo: float, hi: float, n_grid: int, xtol: float, max_trials: int, extra=()
) -> dict:
    """Minimise ``f`` over ``[lo, hi]``: ``evaluate(values) -> {value: f}`` (``inf`` for a failed
    value) is called first with ``n_grid`` evenly spaced values (and ``extra`` ones inside the
    bounds) at once, then golden-section search in the bracket of the best of them, one new value
    per call, until the bracket is narrower than ``xtol`` or ``max_trials`` values were tried.
    Returns ``{"best", "f", "bracket", "scores", "at_bound"}``; ``scores`` every value tried.
    Raises :class:`CalibrationError` when no value of the first bracket has a finite ``f``."""
    grid = sorted(
        set(np.linspace(lo, hi, n_grid).tolist()) | {float(x) for x in extra if lo <= x <= hi}
    )
    scores = dict(evaluate(grid))
    if not any(np.isfinite(v) for v in scores.values()):
        raise CalibrationError(
            f"every value of the first bracket failed ({', '.join(f'{x:g}' for x in grid)})"
        )
    i = int(np.argmin([scores[x] for x in grid]))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    c, d = b - GOLDEN * (b - a), a + GOLDEN * (b - a)
    new = [x for x in (c, d) if x not in scores]
    if new and len(scores) + len(new) <= max_trials:
        scores.update(evaluate(new))
    while b - a > xtol and len(scores) < max_trials and c in scores and d in scores:
        if scores[c] <= scores[d]:
            b, d = d, c
            c = b - GOLDEN * (b - a)
            x = c
        else:
            a, c = c, d
            d = a + GOLDEN * (b - a)
            x = d
        scores.update(evaluate([x]))
    best = min(scores, key=lambda x: (scores[x], x))
    return {
        "best": best,
        "f": scores[best],
        "bracket": (a, b),
        "scores": dict(sorted(scores.items())),
        "at_bound": bool(best in (lo, hi) and np.isfinite(scores[best])),
    }


def parabola_minimum(xs, ys) -> float:
    """Vertex of the parabola through the lowest finite point and its nearest finite neighbours on
    either side: the per-seed optimum from the values tried. NaN when the lowest point has no
    finite neighbour on one side (at a bound, or next to a failed value: not bracketed)."""
    order = sorted(range(len(xs)), key=lambda k: xs[k])
    xs, ys = [float(xs[k]) for k in order], [float(ys[k]) for k in order]
    fin = [k for k in range(len(xs)) if np.isfinite(ys[k])]
    if not fin:
        return float("nan")
    b = min(fin, key=lambda k: ys[k])
    if b == 0 or b == len(xs) - 1 or not (np.isfinite(ys[b - 1]) and np.isfinite(ys[b + 1])):
        return float("nan")
    (x1, y1), (x0, y0), (x2, y2) = (xs[b - 1], ys[b - 1]), (xs[b], ys[b]), (xs[b + 1], ys[b + 1])
    A = np.array([[x1**2, x1, 1.0], [x0**2, x0, 1.0], [x2**2, x2, 1.0]])
    try:
        p = np.linalg.solve(A, [y1, y0, y2])
    except np.linalg.LinAlgError:
        return float(x0)
    if p[0] <= 0:
        return float(x0)
    return float(np.clip(-p[1] / (2 * p[0]), x1, x2))


@dataclass
class Trial:
    """One value of the parameter at one pressure and case: its runs (one per seed) compared with
    the
    measured points."""

    value: float
    pressure: float
    case: str
    point_times: str
    measure: str
    keys: list
    datasets: list  # one per seed (None: failed)
    errors: list  # one per seed (None: done)
    points: np.ndarray | None = None  # measured point numbers
    times: np.ndarray | None = None
    measured: np.ndarray | None = None
    simulated: np.ndarray | None = None  # (seed, point)
    max_measure: float = float("nan")

    @property
    def ok(self) -> bool:
        return all(e is None for e in self.errors)

    @property
    def mean(self) -> np.ndarray:
        return np.mean(self.simulated, axis=0)  # NaN where a seed failed

    @property
    def rms(self) -> float:
        if not self.ok or self.simulated is None or not np.all(np.isfinite(self.mean)):
            return float("inf")
        return float(np.sqrt(np.mean((self.mean - self.measured) ** 2)))

    @property
    def max_abs(self) -> float:
        if not self.ok or self.simulated is None:
            return float("inf")
        return float(np.max(np.abs(self.mean - self.measured)))

    def seed_rms(self) -> np.ndarray:
        """RMS per seed (inf for a seed whose run failed)."""
        if self.simulated is None:
            return np.full(len(self.keys), np.inf)
        r = np.sqrt(np.mean((self.simulated - self.measured) ** 2, axis=1))
        return np.where(np.isfinite(r), r, np.inf)

    @property
    def cpu_s(self) -> float:
        return float(sum(ds.attrs.get("wall_time", 0.0) for ds in self.datasets if ds is not None))

    @property
    def error(self) -> str:
        return "; ".join(f"seed {i}: {e}" for i, e in enumerate(self.errors) if e is not None)


class Calibrator:
    """Runs trials through the store (and the cluster), remembers them, fits."""

    def __init__(
        self, cfg: CalibrationConfig, out, client=None, retries=0, progress=True, store=None
    ):
        self.cfg, self.out, self.client, self.retries, self.progress = (
            cfg,
            Path(out),
            client,
            retries,
            progress,
        )
        self.store = Store(store if store is not None else self.out)
        self.trials: list[Trial] = []
        self._memo: dict = {}
        self.wall: dict = {}

    # -- task parameters --------------------------------------------------------------------------
    def run_params(
        self, value, pressure, case: dict, seed, n_particles=None, die_diameter=None
    ) -> dict:
        cfg = self.cfg
        prot = {
            **cfg.protocol,
            "pressure": float(pressure),
            **{k: case[k] for k in PROTOCOL_KEYS if k in case},
        }
        pk = {**cfg.packing, **_packing_of(case)}
        return {
            "n_particles": int(n_particles or cfg.n_particles),
            "die_diameter": float(die_diameter or cfg.die_diameter),
            "seed": int(seed),
            "packing": pk,
            "material": {**cfg.material, **case.get("material", {}), cfg.parameter: float(value)},
            "protocol": prot,
            "sintering_law": cfg.law,
            "neck_cap": cfg.cap,
            "mass_conservation": bool(case.get("mass_conservation", cfg.mass_conservation)),
            "numerics": dict(cfg.numerics),
        }

    def _run(self, params_list):
        res = run_sweep(
            TASK,
            params_list,
            self.store,
            kind=TASK,
            client=self.client,
            retries=self.retries,
            progress=self.progress,
        )
        out = []
        for k in res.keys:
            if k in res.failed:
                out.append((k, None, res.failed[k]))
            else:
                out.append((k, self.store.load(TASK, k), None))
        return out

    def trials_at(self, values, pressure, case: dict, seeds=None, **size) -> list[Trial]:
        """The trials of ``values`` at ``pressure`` for the alternative ``case`` (all runs at
        once)."""
        seeds = list(seeds if seeds is not None else self.cfg.seeds)
        point_times = case.get("point_times", self.cfg.point_times)
        measure = case.get("measure", self.cfg.measure)
        params = [self.run_params(v, pressure, case, s, **size) for v in values for s in seeds]
        runs = self._run(params)
        trials = []
        for i, v in enumerate(values):
            rr = runs[i * len(seeds) : (i + 1) * len(seeds)]
            t = Trial(
                float(v),
                float(pressure),
                case.get("name", "main"),
                point_times,
                measure,
                [r[0] for r in rr],
                [r[1] for r in rr],
                [r[2] for r in rr],
            )
            self._compare(t)
            trials.append(t)
            self.trials.append(t)
            log.info(
                "%s %s = %.4g at %g MPa (%s): %s",
                t.case,
                self.cfg.parameter,
                v,
                pressure / 1e6,
                point_times,
                f"RMS {t.rms:.4f}, max |diff| {t.max_abs:.4f}" if t.ok else f"FAILED: {t.error}",
            )
        return trials

    def _compare(self, t: Trial):
        """Simulated points per seed (NaN rows for failed seeds); the objective needs every seed."""
        sims = []
        for ds in t.datasets:
            if ds is None:
                sims.append(None)
                continue
            cmp = ds.sinter.compare_measured(
                self.cfg.measured_file,
                pressure=t.pressure,
                point_times=t.point_times,
                measure=t.measure,
            )
            sims.append(cmp["simulated"].values)
            t.points, t.times, t.measured = (
                cmp["point"].values,
                cmp["time"].values,
                cmp["measured"].values,
            )
            t.max_measure = max(np.nan_to_num(t.max_measure, nan=-1.0), float(ds[t.measure].max()))
        if t.points is None:
            return
        t.simulated = np.array(
            [x if x is not None else np.full(len(t.points), np.nan) for x in sims]
        )

    def search(self, pressure, case: dict) -> dict:
        """The golden-section fit at ``pressure`` for ``case``; returns the search result with the
        best trial and the per-seed optima."""
        cfg = self.cfg
        point_times = case.get("point_times", cfg.point_times)
        memo_key = self._memo_key(pressure, case, {})
        found: dict[float, Trial] = {}

        def evaluate(values):
            todo = [v for v in values if (memo_key, v) not in self._memo]
            if todo:
                for t in self.trials_at(todo, pressure, case):
                    self._memo[(memo_key, t.value)] = t
            for v in values:
                found[v] = self._memo[(memo_key, v)]
            return {v: found[v].rms for v in values}

        t0 = time.perf_counter()
        try:
            res = golden_search(
                evaluate,
                cfg.bounds[0],
                cfg.bounds[1],
                cfg.n_grid,
                cfg.xtol,
                cfg.max_trials,
                extra=(cfg.paper_value,),
            )
        except CalibrationError as e:
            first = next((t.error for t in found.values() if not t.ok), "")
            raise CalibrationError(
                f"{case.get('name', 'main')} at {pressure / 1e6:g} MPa: {e}; the first error: "
                f"{first} (every failure is recorded under {self.out / 'errors' / TASK})"
            ) from None
        res["trial"] = found[res["best"]]
        res["trials"] = [found[v] for v in res["scores"]]
        xs = list(res["scores"])
        per_seed = np.array([found[v].seed_rms() for v in xs])  # (value, seed)
        res["seed_optima"] = [
            parabola_minimum(xs, per_seed[:, j]) for j in range(per_seed.shape[1])
        ]
        res["wall_s"] = time.perf_counter() - t0
        res["pressure"], res["case"], res["point_times"] = (
            float(pressure),
            case.get("name", "main"),
            point_times,
        )
        return res

    def at(self, value, pressure, case: dict, **size) -> Trial:
        """One trial (memoised like the search's)."""
        memo_key = self._memo_key(pressure, case, size)
        if (memo_key, value) not in self._memo:
            size = dict(size)
            seeds = size.pop("seeds", None)
            self._memo[(memo_key, value)] = self.trials_at(
                [value], pressure, case, seeds=seeds, **size
            )[0]
        return self._memo[(memo_key, value)]

    def _memo_key(self, pressure, case, size):
        runs = canonical_json(
            {k: v for k, v in case.items() if k not in ("name",) + OBJECTIVE_KEYS}
        )
        return (
            float(pressure),
            runs,
            case.get("point_times", self.cfg.point_times),
            case.get("measure", self.cfg.measure),
            canonical_json(size),
        )


# ------------------------------------------------------------------------------------------------
# the workflow
# ------------------------------------------------------------------------------------------------
def run_calibration(
    source=None,
    out="results/calibration",
    overrides=None,
    client=None,
    scheduler=None,
    n_workers=None,
    retries=None,
    progress=True,
    sensitivity=None,
    verification=None,
    store=None,
) -> dict:
    """The whole calibration (module docstring) into ``out``; returns the summary (also written as
    ``out/calibration.json``). ``client``: a ``distributed.Client``; ``None`` starts one
    (``scheduler``
    / ``n_workers`` / ``[cluster]``); ``False`` runs every task in this process. ``sensitivity``,
    ``verification``: override the file's switches."""
    cfg = source if isinstance(source, CalibrationConfig) else load_calibration(source, overrides)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with run_log(out):
        if cfg.text is not None:
            write_atomic(out / "calibration.toml", lambda tmp: Path(tmp).write_text(cfg.text))
        retries = cfg.cluster.get("retries", 0) if retries is None else retries
        if client is None:
            with dask_client(
                scheduler or cfg.cluster.get("scheduler"), n_workers or cfg.cluster.get("n_workers")
            ) as c:
                return _calibrate(cfg, out, c, retries, progress, sensitivity, verification, store)
        return _calibrate(
            cfg, out, client or None, retries, progress, sensitivity, verification, store
        )


def _calibrate(cfg, out, client, retries, progress, sensitivity, verification, store=None) -> dict:
    t_start = time.perf_counter()
    cal = Calibrator(cfg, out, client, retries, progress, store)
    main = {"name": "main"}
    summary = {
        "parameter": cfg.parameter,
        "units": PARAMETERS[cfg.parameter][0],
        "paper_value": cfg.paper_value,
        "sintering_law": cfg.law,
        "neck_cap": cfg.cap,
        "measure": cfg.measure,
        "point_times": cfg.point_times,
        "seeds": list(cfg.seeds),
        "n_particles": cfg.n_particles,
        "fit_pressure": cfg.fit_pressure,
        "held_out_pressures": list(cfg.held_out_pressures),
    }
    log.info(
        "calibration of %s at %g MPa: %s law, cap %s, %d seeds, %d particles, points %s, measure "
        "%s",
        cfg.parameter,
        cfg.fit_pressure / 1e6,
        cfg.law,
        cfg.cap,
        len(cfg.seeds),
        cfg.n_particles,
        cfg.point_times,
        cfg.measure,
    )
    t0 = time.perf_counter()
    fit = cal.search(cfg.fit_pressure, main)
    best = fit["best"]
    summary["fit"] = _fit_summary(fit)
    held = {}
    for p in cfg.held_out_pressures:
        t = cal.at(best, p, main)
        held[p] = t
    summary["held_out"] = [_trial_summary(t) for t in held.values()]
    summary["search_wall_s"] = time.perf_counter() - t0
    per_pressure = {}
    if cfg.fit_held_out:
        for p in cfg.held_out_pressures:
            per_pressure[p] = cal.search(p, main)
        summary["per_pressure"] = [_fit_summary(r) for r in per_pressure.values()]
        summary["pressure_dependence"] = pressure_dependence(cfg, fit, per_pressure)
    paper = {
        p: cal.at(cfg.paper_value, p, main) for p in (cfg.fit_pressure, *cfg.held_out_pressures)
    }
    summary["paper"] = [_trial_summary(t) for t in paper.values()]
    summary["calibration_wall_s"] = time.perf_counter() - t0
    log.info(
        "fitted %s = %.4g %s (RMS %.4f at %g MPa); held out: %s",
        cfg.parameter,
        best,
        summary["units"],
        fit["f"],
        cfg.fit_pressure / 1e6,
        ", ".join(f"{p / 1e6:g} MPa max |diff| {t.max_abs:.3f}" for p, t in held.items()),
        extra={SUMMARY: True},
    )
    sens = []
    if (cfg.sensitivity_enabled if sensitivity is None else sensitivity) and cfg.sensitivity:
        t1 = time.perf_counter()
        for case in cfg.sensitivity:
            try:
                r = cal.search(cfg.fit_pressure, case)
            except CalibrationError as e:
                sens.append({"case": case["name"], "changes": _changes(case), "error": str(e)})
                log.warning("sensitivity %s: %s", case["name"], e)
                continue
            ho = [cal.at(r["best"], p, case) for p in cfg.held_out_pressures]
            sens.append(
                {
                    "case": case["name"],
                    "changes": _changes(case),
                    "fit": _fit_summary(r),
                    "held_out": [_trial_summary(t) for t in ho],
                }
            )
        summary["sensitivity_wall_s"] = time.perf_counter() - t1
    summary["sensitivity"] = sens
    ver = []
    vcfg = cfg.verification
    if vcfg.get("enabled", True) if verification is None else verification:
        t2 = time.perf_counter()
        for p in (cfg.fit_pressure, *cfg.held_out_pressures):
            big = cal.at(
                best,
                p,
                main,
                n_particles=vcfg["n_particles"],
                die_diameter=vcfg["die_diameter"],
                seeds=vcfg["seeds"],
            )
            small = fit["trial"] if abs(p - cfg.fit_pressure) < 1.0 else held[p]
            s = _trial_summary(big)
            s["difference_to_small"] = (
                (big.mean - small.mean).tolist() if big.ok and small.ok else None
            )
            ver.append(s)
        summary["verification_wall_s"] = time.perf_counter() - t2
    summary["verification"] = ver
    failed = [t for t in cal.trials if not t.ok]
    summary["failed_trials"] = [
        {"value": t.value, "pressure": t.pressure, "case": t.case, "error": t.error} for t in failed
    ]
    summary["max_measure"] = float(
        np.nanmax(
            [t.max_measure for t in cal.trials if t.ok and t.measure == cfg.measure] or [np.nan]
        )
    )
    summary["cpu_s"] = float(sum(t.cpu_s for t in cal.trials))
    summary["wall_s"] = time.perf_counter() - t_start
    summary["versions"] = _versions()
    write_material(out / "material.toml", cfg, best, fit, summary)
    _write_trials(out / "calibration.nc", cal, fit, held, paper, summary)
    _write_json(out / "calibration.json", summary)
    # matplotlib (through .calibration_report) only when a report is written: the command line's
    # file checks import this module too
    from .calibration_report import make_calibration_report

    summary["report"] = str(
        make_calibration_report(out, cal, fit, held, paper, per_pressure, summary)
    )
    _write_json(out / "calibration.json", summary)
    return summary


def pressure_dependence(cfg: CalibrationConfig, fit: dict, per_pressure: dict) -> dict | None:
    """The second parameter measured by the per-pressure searches: ``dH_gb`` linear in the
    applied pressure through the optima of the two pressures, ``dH_gb(p) = dH_0 + V* p``. At each of
    the two pressures its value is that pressure's optimum, so its errors there are the measured
    ones
    of the per-pressure search (no further run). ``V*`` is an apparent activation volume [m^3/mol],
    given also in molar atomic volumes ``Omega N_A`` of the material. ``None`` unless the parameter
    is
    ``dH_gb`` and exactly one held-out pressure was searched."""
    if cfg.parameter != "dH_gb" or len(per_pressure) != 1:
        return None
    ((p_h, r_h),) = per_pressure.items()
    p_f = cfg.fit_pressure
    slope = (fit["best"] - r_h["best"]) / (p_f - p_h)
    molar = (
        float(material_from_params(cfg.material).atomic_volume) * R_GAS / K_BOLTZMANN
    )  # Omega N_A
    at = [
        {
            "pressure": p,
            "value": r["best"],
            "rms": r["trial"].rms,
            "max_abs": r["trial"].max_abs,
            "at_bound": r["at_bound"],
        }
        for p, r in ((p_f, fit), (p_h, r_h))
    ]
    return {
        "slope": slope,
        "intercept": fit["best"] - slope * p_f,
        "molar_atomic_volume": molar,
        "slope_in_omega": slope / molar,
        "at": at,
    }


def _changes(case):
    """What an alternative changes, flat: ``{"point_times": "hold", "material.surface_energy":
    0.785}``."""
    out = {k: v for k, v in case.items() if k not in ("name", "material")}
    out.update({f"material.{k}": v for k, v in case.get("material", {}).items()})
    return out


def _trial_summary(t: Trial) -> dict:
    d = {
        "value": t.value,
        "pressure": t.pressure,
        "case": t.case,
        "point_times": t.point_times,
        "measure": t.measure,
        "ok": t.ok,
        "n_seeds": len(t.keys),
    }
    if t.ok:
        d.update(
            rms=t.rms,
            max_abs=t.max_abs,
            points=t.points.tolist(),
            times=t.times.tolist(),
            measured=t.measured.tolist(),
            simulated=t.mean.tolist(),
            seed_spread=(np.ptp(t.simulated, axis=0).tolist()),
            max_measure=t.max_measure,
            cpu_s=t.cpu_s,
        )
    else:
        d["error"] = t.error
    return d


def _fit_summary(r: dict) -> dict:
    so = np.array(r["seed_optima"], dtype=float)
    std = float(np.std(so, ddof=1)) if so.size > 1 and np.all(np.isfinite(so)) else float("nan")
    return {
        "best": r["best"],
        "rms": r["f"],
        "bracket": list(r["bracket"]),
        "at_bound": r["at_bound"],
        "n_trials": len(r["scores"]),
        "scores": {f"{k:.6g}": v for k, v in r["scores"].items()},
        "seed_optima": so.tolist(),
        "seed_std": std,
        "pressure": r["pressure"],
        "case": r["case"],
        "point_times": r["point_times"],
        "wall_s": r["wall_s"],
        "trial": _trial_summary(r["trial"]),
    }


def _versions() -> dict:
    return {"model": model_version(), **library_versions()}


def _write_json(path, obj):
    def plain(o):
        if isinstance(o, (np.floating, np.integer)):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, float) and not math.isfinite(o):
            return str(o)
        raise TypeError(type(o).__name__)

    text = json.dumps(_finite(obj), indent=1, default=plain)
    write_atomic(path, lambda tmp: Path(tmp).write_text(text))


def _finite(o):
    if isinstance(o, dict):
        return {str(k): _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    return o


def write_material(path, cfg: CalibrationConfig, value, fit, summary):
    """The fitted material as a material file: ``[material]`` (the base material and the fitted
    value) and ``[calibration]`` (its provenance: how and against what it was fitted)."""
    base = {k: v for k, v in cfg.material.items()}
    base[cfg.parameter] = float(value)
    held = summary["held_out"]
    lines = [
        f"# Material fitted by `multisinter calibrate` on {_dt.date.today().isoformat()}.",
        f'# Name it from a scene or workflow file:  [material] file = "{Path(path).name}"',
        f'# Valid with the contact it was fitted with: sintering_law = "{cfg.law}", neck_cap = '
        f'"{cfg.cap}".',
        "",
        "[material]",
    ]
    for k, v in base.items():
        lines.append(f"{k} = {json.dumps(v)}")
    t = fit["trial"]
    lines += [
        "",
        "[calibration]  # provenance (read by people and by the report, not by the model)",
        f'parameter = "{cfg.parameter}"',
        f"value = {float(value)!r}",
        f"paper_value = {cfg.paper_value!r}",
        f"seed_std = {summary['fit']['seed_std']!r}",
        f"fit_pressure = {cfg.fit_pressure!r}",
        f"rms = {t.rms!r}",
        f"max_abs = {t.max_abs!r}",
        "held_out = "
        f"{json.dumps([{'pressure': h['pressure'], 'max_abs': h.get('max_abs')} for h in held])!r}",
        f'sintering_law = "{cfg.law}"',
        f'neck_cap = "{cfg.cap}"',
        f'measure = "{cfg.measure}"',
        f'point_times = "{cfg.point_times}"',
        f"seeds = {list(cfg.seeds)}",
        f"n_particles = {cfg.n_particles}",
        f"die_diameter = {cfg.die_diameter!r}",
        f"protocol = {json.dumps(json.dumps(cfg.protocol))}",
        f"packing = {json.dumps(json.dumps(cfg.packing))}",
        f"numerics = {json.dumps(json.dumps(cfg.numerics))}",
        f'model = "{summary["versions"]["model"]}"',
        f'command = "multisinter calibrate {cfg.path or "(defaults)"}"',
    ]
    text = "\n".join(lines) + "\n"
    parse_toml(text, path)  # what is written must read back
    write_atomic(path, lambda tmp: Path(tmp).write_text(text))


def _write_trials(path, cal: Calibrator, fit, held, paper, summary):
    ts = cal.trials
    n_seed = max(len(t.keys) for t in ts)
    n_pt = max((len(t.points) for t in ts if t.points is not None), default=6)
    sim = np.full((len(ts), n_seed, n_pt), np.nan)
    meas = np.full((len(ts), n_pt), np.nan)
    times = np.full((len(ts), n_pt), np.nan)
    for i, t in enumerate(ts):
        if t.ok and t.simulated is not None:
            sim[i, : t.simulated.shape[0], : t.simulated.shape[1]] = t.simulated
            meas[i, : len(t.measured)] = t.measured
            times[i, : len(t.times)] = t.times
    ds = xr.Dataset(
        {
            "value": (
                "trial",
                [t.value for t in ts],
                {
                    "units": PARAMETERS[cal.cfg.parameter][0],
                    "long_name": PARAMETERS[cal.cfg.parameter][1],
                },
            ),
            "pressure": ("trial", [t.pressure for t in ts], {"units": "Pa"}),
            "case": ("trial", [t.case for t in ts]),
            "point_times": ("trial", [t.point_times for t in ts]),
            "measure": ("trial", [t.measure for t in ts]),
            "n_particles": (
                "trial",
                [
                    int(t.datasets[0].attrs["n_particles"]) if t.datasets[0] is not None else -1
                    for t in ts
                ],
            ),
            "rms": (
                "trial",
                [t.rms for t in ts],
                {"units": "1", "long_name": "RMS of seed mean - measured"},
            ),
            "max_abs": ("trial", [t.max_abs for t in ts], {"units": "1"}),
            "status": ("trial", ["done" if t.ok else "failed" for t in ts]),
            "error": ("trial", [t.error for t in ts]),
            "simulated": (
                ("trial", "seed", "point"),
                sim,
                {"units": "1", "long_name": "simulated density (the trial's measure)"},
            ),
            "measured": (("trial", "point"), meas, {"units": "1"}),
            "point_time": (("trial", "point"), times, {"units": "s"}),
            "task_keys": ("trial", [" ".join(t.keys) for t in ts]),
        },
        coords={"trial": np.arange(len(ts)), "point": np.arange(1, n_pt + 1)},
        attrs={
            "parameter": cal.cfg.parameter,
            "fitted_value": fit["best"],
            "sintering_law": cal.cfg.law,
            "neck_cap": cal.cfg.cap,
            "measure": cal.cfg.measure,
            **{f"version_{k}": str(v) for k, v in summary["versions"].items()},
        },
    )
    write_atomic(path, lambda tmp: ds.to_netcdf(tmp))
