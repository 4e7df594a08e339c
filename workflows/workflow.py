"""Workflow files: TOML in, a validated :class:`Workflow` out (``multisinter sweep | multiscale``).

Sections (every key is optional unless said so; units SI, temperatures also in Celsius with
``_C``)::

    [workflow]        kind = "multiscale" | "sweep" | "fe2" (required), name, description
    [material]        preset = "NiAl" plus overrides of any dem.material.Material field, or
                      file = "material.toml" (a material file, e.g. of ``multisinter calibrate``)
    [comparison_material]  (multiscale, optional) the same keys: the whole chain runs a second time
                      with this material into DIR/comparison/, and the report shows both (e.g. the
                      calibrated material in [material], the paper's Table 1 here)
    [protocol]        the five-stage hot-pressing schedule (SPEC 6): pressure, T_sinter
                      (T_sinter_C), hold, loading_time, heating_rate_K_per_min,
                      cooling_rate_K_per_min, unloading_time
    [homogenization]  material = "olevsky" | "table"; Olevsky parameters (eta0_ref, T_ref,
                      arrhenius, particle_radius, heckel_coefficient, lateral_stress_ratio);
                      with "table": extrapolation, comparison = "rescale" | "run" (the
                      comparison chain's table: the main one rescaled by the D_eff ratio where
                      allowed, or its own RVE runs), every other key goes to
                      homogenization.identify.default_cases and the sub-table
                      [homogenization.identify] to identify_table
    [sweep]           (kind = "sweep") task = a name of workflows.tasks.TASKS; [sweep.fixed]
                      parameters of every task; [sweep.grid] lists whose Cartesian product
                      makes the tasks
    [fem]             fem.DieConfig fields (radius, height, fill_density, nr, nz,
                      wall_friction, ...) plus vtu, xdmf (write them, default true) and
                      output_stride
    [fe2]             (kind = "fe2", ``multisinter fe2``) the options of workflows.fe2.run_fe2
                      (n_clusters, presinter, strain_step, dt_max, max_steps, iterations,
                      tolerance) and of each cluster's RVE (workflows.fe2.RVESpec.from_packing:
                      n_particles, seed, jamming_pressure, elastic, inertia_target,
                      probe_strain); [protocol] is the hold only (pressure, T_sinter, hold),
                      [fem] the mesh, punch and friction keys (the driver sets the fill and its
                      steps); protocol = "full" runs the whole [protocol] (the RVEs at or above
                      the switch temperature, the outside table fe2.table elsewhere, [fem]'s
                      steps there)
    [cluster]         n_workers, scheduler (address of an existing dask scheduler), retries
    [output]          table, fem, report: paths inside the output folder

A workflow file is data: no value is evaluated or imported (a sweep names a task of the registry,
never a module); every output path must resolve inside the output folder (absolute paths and
``..`` that leave it are errors). Errors are :class:`workflows.errors.SceneError` naming the
file, ``section.key`` and the value, with the closest valid key for a misspelt one.

Every value is checked by value at load time, before anything is computed or written, with the
rules of scene files (:mod:`workflows.schema`: types, finite numbers also inside lists, 64-bit
integers, at most ``MAX_PARTICLES`` particles, the file readable UTF-8 text without repeated keys):

- ``[fem]``: each field by its type and range (:data:`FEM_RULES`: ``nr``/``nz`` >= 1, ``element``
  tri | quad, ``order`` 1 | 2, ``intorder`` 1-19, ``compaction_stages`` names of stages, ...), the
  mesh at most :data:`MAX_FE_CELLS` cells (``nr * nz * 4**refine``), then ``fem.DieConfig`` is
  constructed (its own checks);
- ``[homogenization]`` options of the RVE cases and ``[homogenization.identify]``, and
  ``[sweep.fixed]`` / every entry of each ``[sweep.grid]`` list: by name against the function's
  signature, by value with the rule of the same-named parameter (:func:`parameter_rules`: the
  scene-file rule where one exists, e.g. ``temperature`` as ``protocol.temperature``,
  ``n_particles`` as ``scene.n_particles``; otherwise the type of the function's default); a
  sintering temperature must lie in [T_switch, T_m) of the material; ``material``, ``protocol`` and
  ``olevsky`` tables are checked like the sections of the same name; ``default_cases`` is called
  once (it is cheap and pure) so its own checks run now;
- ``[sweep.grid]``: non-empty lists, at most :data:`MAX_SWEEP_TASKS` tasks in all;
- ``[cluster]``: ``n_workers`` at most :data:`MAX_WORKERS`, ``retries`` at most
  :data:`MAX_RETRIES`, ``scheduler`` an address ``scheme://host:port`` / ``host:port`` or a
  ``.json`` scheduler file.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import itertools
import os
import re
from dataclasses import dataclass
from pathlib import Path

from multisinter.dem.material import T_SINTER, get_material
from multisinter.dem.quasistatic import INTEGRATORS
from multisinter.dem.scenes import MAX_PARTICLES
from multisinter.dem.schedule import STAGE_NAMES, ProcessSchedule, Stage
from multisinter.homogenization.identify import default_cases, identify_table
from multisinter.homogenization.olevsky import OLEVSKY_KEYS, olevsky_from_params
from multisinter.homogenization.rve import CONTROLS, PACKING_SOURCES

from .errors import SceneError, scene_error
from .schema import (
    CELSIUS_OFFSET,
    Key,
    check_sintering_temperature,
    check_value,
    suggest,
    unknown_key_message,
)
from .schema import SCHEMA as SCENE_SCHEMA
from .tasks import TASKS, load_function, schedule_from_protocol
from .tomlio import deep_merge, parse_toml, read_text_file, resolve_material_file

__all__ = [
    "Workflow",
    "WORKFLOW_SCHEMA",
    "load_workflow",
    "inside",
    "parameter_rules",
    "check_scheduler",
    "MAX_WORKERS",
    "MAX_RETRIES",
    "MAX_SWEEP_TASKS",
    "MAX_FE_CELLS",
]

MAX_WORKERS = 256  # worker processes of a local cluster (cluster.n_workers, --workers)
MAX_RETRIES = 100  # re-executions of a failed task (cluster.retries, --retries)
MAX_SWEEP_TASKS = 100_000  # tasks of one sweep (the product of the [sweep.grid] list lengths)
MAX_FE_CELLS = 100_000  # cells of the FE mesh, nr * nz * 4**refine (P2: ~8 unknowns per cell)

KINDS = ("multiscale", "sweep", "fe2")
COMPARISON_TABLES = (
    "rescale",
    "run",
)  # homogenization.comparison (workflows.pipeline.comparison_table_mode)
MS, SW, FE2 = frozenset({"multiscale"}), frozenset({"sweep"}), frozenset({"fe2"})
BOTH = MS | SW
EVERY = MS | SW | FE2
MAX_FE2_CLUSTERS = 1000  # RVEs of one FE^2 run (fe2.n_clusters)
# [protocol] of an FE^2 run: the isothermal hold of the hot-pressing schedule (its other stages are
# not RVE sintering states: the loading at room temperature, the ramps through T_switch)
FE2_PROTOCOL = ("pressure", "T_sinter", "hold")
# [fem] keys an FE^2 run does not use: the driver sets the fill density (the RVE's), its own
# explicit
# steps (strain-adapted) and runs viscous stages only
FE2_FEM_UNUSED = (
    "fill_density",
    "adaptive",
    "method",
    "rtol",
    "dt_fixed",
    "dt_initial_fraction",
    "dt_max_fraction",
    "dt_min",
    "compaction_stages",
    "geometric_stiffness",
    "vtu",
    "xdmf",
    "output_stride",
)
# ... with fe2.protocol = "full" the time-stepping keys serve the die's parts outside the window
FE2_FEM_UNUSED_FULL = ("fill_density", "vtu", "xdmf", "output_stride")


def _k(type_, kinds=BOTH, doc="", **kw):
    return Key(type_, kinds, doc=doc, **kw)


_POS = {"lo": 0.0}  # > 0
_NONNEG = {"lo": 0.0, "lo_open": False}  # >= 0
_FRACTION = {"lo": 0.0, "hi": 1.0, "hi_open": False}  # (0, 1]
FEM_RULES = {  # ranges of the fem.DieConfig fields ([fem]); types come from the defaults
    "radius": _POS,
    "height": _POS,
    "fill_density": {"lo": 0.0, "hi": 1.0},
    "nr": {"lo": 1, "lo_open": False},
    "nz": {"lo": 1, "lo_open": False},
    "element": {"choices": ("tri", "quad")},
    "order": {"choices": (1, 2)},
    "grading_r": _POS,
    "grading_z": _POS,
    "refine": {"lo": 0, "lo_open": False, "hi": 6, "hi_open": False},
    "intorder": {
        "lo": 1,
        "lo_open": False,
        "hi": 19,
        "hi_open": False,
    },  # scikit-fem's triangle rules end at 19
    "punch": {"choices": ("rigid", "flexible")},
    "wall_friction": _NONNEG,
    "punch_friction": _NONNEG,
    "bottom_friction": _NONNEG,
    "friction_regularization": _POS,
    "compaction_stages": {"min_len": 0},  # choices: the stage names (dem.schedule.STAGE_NAMES)
    "rtol": {"lo": 0.0, "hi": 1.0},
    "dt_fixed": _POS,
    "dt_initial_fraction": _FRACTION,
    "dt_max_fraction": _FRACTION,
    "dt_min": _POS,
    "picard_tol": _POS,
    "picard_maxiter": {"lo": 1, "lo_open": False},
}


def _fem_keys():
    """Keys of [fem]: the fields of fem.DieConfig (typed by their defaults, ranges of
    :data:`FEM_RULES`) and the export options."""
    # scikit-fem is imported here, not at the top: it adds ~60 ms to every command's start-up
    # (multisinter --help included), and the [fem] keys are built on the first workflow loaded
    from multisinter import fem
    from multisinter.fem.integrate import TABLEAUS

    rules = {
        **FEM_RULES,
        "compaction_stages": {"min_len": 0, "choices": STAGE_NAMES},
        "method": {"choices": tuple(sorted(TABLEAUS))},
    }
    keys = {}
    for f in dataclasses.fields(fem.DieConfig):
        if f.name in ("last_good_path",):  # a path: the pipeline sets it inside the output folder
            continue
        d = f.default
        t = (
            "bool"
            if isinstance(d, bool)
            else "int"
            if isinstance(d, int)
            else "float"
            if isinstance(d, float)
            else "str_list"
            if isinstance(d, tuple)
            else "str"
            if isinstance(d, str)
            else "int"
            if f.name in ("intorder",)
            else "float"
        )
        keys[f.name] = _k(t, MS, f"fem.DieConfig.{f.name} (default {d!r})", **rules.get(f.name, {}))
    keys["vtu"] = _k("bool", MS, "write the VTU series (ParaView .pvd), default true")
    keys["xdmf"] = _k("bool", MS, "write the XDMF time series, default true")
    keys["output_stride"] = _k("int", MS, "every n-th step in VTU/XDMF", lo=1, lo_open=False)
    return keys


WORKFLOW_SCHEMA: dict[str, dict[str, Key]] = {
    "workflow": {
        "kind": _k("str", doc=" | ".join(KINDS), choices=KINDS),
        "name": _k("str", doc="a name for the run"),
        "description": _k("str", doc="free text"),
    },
    "material": dict(SCENE_SCHEMA["material"]),
    "comparison_material": dict(SCENE_SCHEMA["material"]),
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
        "material": _k(
            "str",
            MS,
            "olevsky (closed form) | table (identified from RVE runs)",
            choices=("olevsky", "table"),
        ),
        "eta0_ref": _k("float", MS, "Olevsky: dense viscosity at T_ref [Pa s]", lo=0.0),
        "T_ref": _k("float", MS, "Olevsky: reference temperature [K]", lo=0.0),
        "arrhenius": _k("bool", MS, "Olevsky: Arrhenius temperature dependence"),
        "particle_radius": _k("float", MS, "Olevsky: r0 of the sintering stress [m]", lo=0.0),
        "heckel_coefficient": _k("float", MS, "Olevsky: Heckel k_H [1/Pa]", lo=0.0),
        "lateral_stress_ratio": _k("float", MS, "Olevsky: k0", lo=0.0, hi=1.0, lo_open=False),
        "extrapolation": _k(
            "str",
            MS,
            "table: outside the table's densities 'error' (default), 'clamp' or "
            "'olevsky' (clamp, and above the table the Olevsky porosity dependence)",
            choices=("error", "clamp", "olevsky"),
        ),
        "comparison": _k(
            "str",
            MS,
            "table: the table of the comparison chain ([comparison_material]): 'rescale' "
            "(default) the main table rescaled by the D_eff ratio when the comparison material "
            "differs "
            "only in dH_gb, D0_gb, gb_width, atomic_volume (homogenization.identify.rescale_table: "
            "its "
            "RVE runs would be the main ones in rescaled time; otherwise its own RVE runs) | 'run' "
            "its "
            "own RVE runs always",
            choices=COMPARISON_TABLES,
        ),
    },
    "sweep": {
        "task": _k("str", SW, "a registered task: " + " | ".join(TASKS), choices=tuple(TASKS))
    },
    "fem": {},  # filled lazily (imports fem)
    "cluster": {
        "n_workers": _k(
            "int",
            BOTH,
            f"local cluster size (default: the cores available; at most {MAX_WORKERS})",
            lo=1,
            lo_open=False,
            hi=MAX_WORKERS,
            hi_open=False,
        ),
        "scheduler": _k(
            "str",
            BOTH,
            "address of an existing dask scheduler (tcp://host:8786 or a .json scheduler file)",
        ),
        "retries": _k(
            "int",
            BOTH,
            f"re-executions of a failed task (default 2; at most {MAX_RETRIES})",
            lo=0,
            lo_open=False,
            hi=MAX_RETRIES,
            hi_open=False,
        ),
    },
    # workflows.fe2.run_fe2 and the RVE of every cluster (workflows.fe2.RVESpec.from_packing)
    "fe2": {
        "n_clusters": _k(
            "int",
            FE2,
            "clusters of quadrature points, one live RVE each (default 1)",
            lo=1,
            lo_open=False,
            hi=MAX_FE2_CLUSTERS,
            hi_open=False,
        ),
        "presinter": _k(
            "float", FE2, "closed-die RVE run before the first step [s] (default 0.3)", lo=0.0
        ),
        "strain_step": _k(
            "float",
            FE2,
            "largest volumetric strain of a point per step (default 0.005)",
            lo=0.0,
            hi=0.05,
            hi_open=False,
        ),
        "dt_max": _k("float", FE2, "largest step [s] (default: a tenth of the hold)", lo=0.0),
        "max_steps": _k(
            "int",
            FE2,
            "give up after this many steps (default 10000; a checkpoint is kept)",
            lo=1,
            lo_open=False,
            hi=10_000_000,
            hi_open=False,
        ),
        "iterations": _k(
            "int",
            FE2,
            "most solves and RVE advances per step (1: explicit coupling; default 4)",
            lo=1,
            lo_open=False,
            hi=100,
            hi_open=False,
        ),
        "tolerance": _k(
            "float",
            FE2,
            "accepted coupling residual, a fraction of the punch pressure (default 0.05)",
            lo=0.0,
        ),
        "n_particles": _k(
            "int",
            FE2,
            "particles of each RVE (default 250)",
            lo=20,
            lo_open=False,
            hi=MAX_PARTICLES,
            hi_open=False,
        ),
        "seed": _k("int", FE2, "packing seed of the RVE (default 0)", lo=0, lo_open=False),
        "jamming_pressure": _k(
            "float",
            FE2,
            "pressure of the jammed RVE packing [Pa] (default 0.1e6)",
            lo=0.0,
            hi=1e9,
            hi_open=False,
        ),
        "elastic": _k(
            "str", FE2, "contact law of the RVE (default hertz)", choices=("hertz", "linear")
        ),
        "inertia_target": _k("float", FE2, "inertia number of the RVE runs (default 2e-3)", lo=0.0),
        "integrator": _k(
            "str",
            FE2,
            "the RVEs above the switch temperature: explicit (default; leap-frog, time "
            "scaling) or implicit (quasi-static, dem.quasistatic)",
            choices=INTEGRATORS,
        ),
        "implicit_tol": _k(
            "float",
            FE2,
            "implicit RVEs: largest relative change of a neck area per step (default 0.05)",
            lo=0.0,
            hi=1.0,
            hi_open=False,
        ),
        "probe_strain": _k(
            "float",
            FE2,
            "strain of each probe of the RVE's viscosities (default 2e-3)",
            lo=0.0,
            hi=0.1,
        ),
        "protocol": _k(
            "str",
            FE2,
            "hold (default): the isothermal hold of [protocol] on live RVEs | full: the whole "
            "five-stage protocol, the RVEs in the window at or above the switch temperature and "
            "the "
            "outside table elsewhere",
            choices=("hold", "full"),
        ),
        "table": _k(
            "str",
            FE2,
            "protocol = full: the outside table, 'identify' (default: from runs of the "
            "clusters' RVE, workflows.fe2.outside_table_cases, written to DIR/outside_table.nc) or "
            "a "
            "constitutive table (netCDF with a compaction curve, e.g. a multiscale run's "
            "constitutive_table.nc; relative to the workflow file)",
        ),
        "table_final_density": _k(
            "float",
            FE2,
            "table = 'identify': where its hydrostatic and closed-die RVE runs end (default 0.88)",
            lo=0.7,
            hi=0.99,
            lo_open=False,
            hi_open=False,
        ),
        "dT_max": _k(
            "float", FE2, "largest temperature change of a coupled step [K] (default 10)", lo=0.0
        ),
    },
    "output": {
        "table": _k("str", MS, "constitutive table (netCDF), default constitutive_table.nc"),
        "fem": _k("str", MS, "folder of the FE results, default fem"),
        "report": _k("str", MS, "folder of the report, default report"),
    },
}
SECTION_KINDS = {
    "workflow": EVERY,
    "material": EVERY,
    "comparison_material": MS,
    "protocol": MS | FE2,
    "homogenization": MS,
    "sweep": SW,
    "fem": MS | FE2,
    "cluster": EVERY,
    "output": MS,
    "fe2": FE2,
}
SUBTABLES = {("homogenization", "identify"), ("sweep", "fixed"), ("sweep", "grid")}
CELSIUS = {
    ("protocol", "T_sinter"),
    ("material", "melting_point"),
    ("comparison_material", "melting_point"),
}
OUTPUT_DEFAULTS = {"table": "constitutive_table.nc", "fem": "fem", "report": "report"}


def _schema():
    if not WORKFLOW_SCHEMA["fem"]:
        WORKFLOW_SCHEMA["fem"] = _fem_keys()
    return WORKFLOW_SCHEMA


def inside(root, rel, key="output", path=None) -> Path:
    """``root / rel`` if it stays inside ``root``; else a SceneError naming ``key``. Refused:
    absolute paths, ``~``, ``..`` that climb out (checked on the text), and, when ``root`` is
    given, any path that resolves outside it through a symbolic link."""
    if not isinstance(rel, str) or not rel.strip():
        raise scene_error(
            path, key, rel, "must be a non-empty relative path inside the output folder"
        )
    if os.path.isabs(rel) or rel.startswith("~"):
        raise scene_error(
            path, key, rel, "must be a relative path inside the output folder, not an absolute one"
        )
    norm = os.path.normpath(rel)
    if norm == os.curdir:
        raise scene_error(
            path, key, rel, "must name something inside the output folder, not the folder itself"
        )
    if norm == os.pardir or norm.startswith(os.pardir + os.sep):
        raise scene_error(path, key, rel, "leaves the output folder ('..' climbs out of it)")
    if root is None:
        return Path(norm)
    base = Path(root).resolve()
    target = (base / norm).resolve()
    if base not in target.parents:
        raise scene_error(
            path, key, rel, f"leaves the output folder {base} (resolves to {target} through a link)"
        )
    return target


def _value(path, label, spec, v):
    """:func:`workflows.schema.check_value` of the value at ``label`` (``section.key``, possibly
    dotted deeper)."""
    sec, _, name = label.rpartition(".")
    return check_value(path, sec, name, spec, v) if sec else check_value(path, label, "", spec, v)


def _check_table(path, label, body, keys, celsius=frozenset()) -> dict:
    """A table under ``label`` whose keys are ``keys`` (name -> Key); ``name_C`` for a name of
    ``celsius`` is the same temperature in degC. Returns the converted values."""
    if not isinstance(body, dict):
        raise scene_error(path, label, body, f"[{label}] must be a table of keys, got {body!r}")
    vals = {}
    for name, v in body.items():
        shown = name
        if name.endswith("_C") and name[:-2] in celsius:
            if name[:-2] in body:
                raise scene_error(
                    path,
                    f"{label}.{name}",
                    v,
                    f"give either {label}.{name[:-2]} [K] or {label}.{name} [degC], not both",
                )
            c = check_value(path, label, name, Key("float"), v)
            name, v = name[:-2], c + CELSIUS_OFFSET
        spec = keys.get(name)
        if spec is None:
            msg = unknown_key_message(label, name, list(keys), {})
            raise scene_error(
                path,
                f"{label}.{name}",
                v,
                msg + f" (keys of [{label}]: {', '.join(keys) or 'none'})",
            )
        vals[name] = check_value(path, label, shown, spec, v)
    return vals


def _check_any(path, key, v):
    """A parameter value of a sweep or of the homogenization layer: TOML data only, numbers
    finite."""
    if isinstance(v, dict):
        return {k: _check_any(path, f"{key}.{k}", x) for k, x in v.items()}
    if isinstance(v, list):
        return [_check_any(path, key, x) for x in v]
    if isinstance(v, (bool, str)):
        return v
    if isinstance(v, (int, float)):
        _value(path, key, Key("int" if isinstance(v, int) else "float"), v)
        return v
    raise scene_error(
        path, key, v, f"must be a number, string, boolean, list or table, got {type(v).__name__}"
    )


# ------------------------------------------------------------------------------------------------
# parameters of tasks and of the RVE identification, by value
# ------------------------------------------------------------------------------------------------
_RULES: dict[str, Key] = {}
SINTERING_TASKS = ("two_particle_sintering",)  # their ``temperature`` must lie in [T_switch, T_m)


def _scene_rule(sec, name, **kw):
    """The rule of a scene-file key, for a parameter of the same meaning."""
    return dataclasses.replace(SCENE_SCHEMA[sec][name], kinds=BOTH, **kw)


def parameter_rules() -> dict[str, Key]:
    """Rule (type, range, choices) per parameter name of the registered tasks, of
    ``homogenization.identify.default_cases`` and of ``identify_table``: a parameter of the same
    name means the same thing in each; where a scene file has the same quantity its rule is used."""
    if _RULES:
        return _RULES
    pressure = {"hi": 1e9, "hi_open": False}
    _RULES.update(
        {
            "integrator": _k(
                "str",
                doc="the RVE's sintering runs: explicit (leap-frog, time scaling) or implicit "
                "(quasi-static, dem.quasistatic)",
                choices=tuple(INTEGRATORS),
            ),
            "implicit_tol": _k(
                "float",
                doc="implicit: largest relative change of a neck area per step",
                lo=0.0,
                hi=1.0,
                hi_open=False,
            ),
            "radius": _scene_rule("scene", "radius"),
            "n_particles": _scene_rule("scene", "n_particles"),
            "temperature": _scene_rule("protocol", "temperature"),
            "load": _scene_rule("protocol", "load"),
            "duration": _scene_rule("protocol", "duration"),
            "initial_overlap": _scene_rule("protocol", "initial_overlap"),
            "strain": _scene_rule("protocol", "strain"),
            "strain_rate": _scene_rule("protocol", "strain_rate"),
            "strain_rate_zz": _scene_rule("protocol", "strain_rate_zz"),
            "seed": _scene_rule("packing", "seed"),
            "solid_fraction": _scene_rule("packing", "solid_fraction"),
            "relax_steps": _scene_rule("packing", "relax_steps"),
            "inertia_target": _scene_rule("numerics", "inertia_target"),
            "mass_scaling": _scene_rule("numerics", "mass_scaling"),
            "mass_scaling_mode": _scene_rule("numerics", "mass_scaling_mode"),
            "chunk_steps": _scene_rule("numerics", "chunk_steps"),
            "n_output": _scene_rule("numerics", "n_output"),
            "max_steps": _scene_rule("numerics", "max_steps"),
            "sintering_law": _scene_rule("contact", "sintering_law"),
            "neck_cap": _scene_rule("contact", "neck_cap"),
            "elastic": _scene_rule("contact", "elastic"),
            "pressure": _k("float", doc="pressure [Pa]", lo=0.0, lo_open=False, **pressure),
            "jamming_pressure": _k(
                "float", doc="pressure of the jammed packing [Pa]", lo=0.0, **pressure
            ),
            "closed_die_pressure": _k("float", doc="[Pa]", lo=0.0, **pressure),
            "compaction_pressure": _k("float", doc="[Pa]", lo=0.0, lo_open=False, **pressure),
            "pressures": _k("float_list", doc="[Pa]", lo=0.0, **pressure),
            "holdout_pressures": _k("float_list", doc="[Pa]", lo=0.0, min_len=0, **pressure),
            "seeds": _k("int_list", doc="packing seeds", lo=0, lo_open=False),
            "holdout_seeds": _k("int_list", doc="packing seeds", lo=0, lo_open=False, min_len=0),
            "final_density": _k("float", doc="relative density", lo=0.0, hi=1.0),
            "free_final_density": _k("float", doc="relative density", lo=0.0, hi=1.0),
            "fill_density": _k("float", doc="relative density", lo=0.0, hi=1.0),
            "max_strain": _k("float", doc="largest cell strain", lo=0.0, hi=1.0, hi_open=False),
            "control": _k("str", doc="RVE control", choices=tuple(CONTROLS)),
            "axis": _k("str", doc="loading axis", choices=("x", "y", "z")),
            "label": _k("str", doc="label of an RVE run"),
            "packing": _k(
                "str",
                doc="where an RVE run's packing comes from (homogenization.library)",
                choices=tuple(PACKING_SOURCES),
            ),
            "progress": _k("bool", doc="progress bar"),
            "rtol": _k("float", doc="relative tolerance", lo=0.0, hi=1.0),
            "density_bins": _k(
                "float_list", doc="table densities (increasing)", lo=0.0, hi=1.0, min_len=2
            ),
            "bin_width": _k("float", doc="density bin", lo=0.0, hi=0.5),
            "temperatures": _k("float_list", doc="table temperatures [K]", lo=0.0),
            "stress_tol": _k("float", doc="stress error of a usable record", lo=0.0),
            "min_levels": _k("int", doc="isotropic runs per density bin", lo=1, lo_open=False),
        }
    )
    return _RULES


def _default_rule(fn, name):
    """A rule from the type of the default of ``name`` in ``fn`` (``None`` when it has none)."""
    try:
        p = inspect.signature(fn).parameters.get(name)
    except (TypeError, ValueError):  # pragma: no cover - builtins
        return None
    d = None if p is None else p.default
    if isinstance(d, bool):
        return _k("bool")
    if isinstance(d, int):
        return _k("int")
    if isinstance(d, float):
        return _k("float")
    if isinstance(d, str):
        return _k("str")
    return None


def _material_of(path, label, mat):
    """A dem Material of a [material]-like table (checked like the section)."""
    vals = _check_table(path, label, mat, WORKFLOW_SCHEMA["material"], celsius={"melting_point"})
    try:
        return get_material(
            vals.get("preset", "NiAl"), **{k: v for k, v in vals.items() if k != "preset"}
        )
    except (ValueError, KeyError) as e:
        msg = e.args[0] if e.args else str(e)
        key = next((f"{label}.{k}" for k in vals if f"material.{k}" in str(msg)), None)
        raise scene_error(path, key, None, f"[{label}]: {msg}") from None


def _check_protocol(path, label, pr, material):
    """A [protocol]-like table: its keys, the hold temperature in [T_switch, T_m), the schedule."""
    vals = _check_table(path, label, pr, WORKFLOW_SCHEMA["protocol"], celsius={"T_sinter"})
    T = vals.get("T_sinter", T_SINTER)
    if not (material.T_switch <= T < material.melting_point):
        shown = f"{T - CELSIUS_OFFSET:g} degC" if "T_sinter_C" in pr else f"{T:g} K"
        raise scene_error(
            path,
            f"{label}.T_sinter",
            T,
            f"must lie in [T_switch = {material.T_switch:g} K, T_m = "
            f"{material.melting_point:g} K), got {shown}",
        )
    try:
        schedule_from_protocol(vals)
    except ValueError as e:
        raise scene_error(path, None, None, f"[{label}]: {e}") from None
    return vals


def _check_olevsky(path, label, params, material_cfg):
    keys = {k: WORKFLOW_SCHEMA["homogenization"][k] for k in OLEVSKY_KEYS}
    vals = _check_table(path, label, params, keys)
    try:
        olevsky_from_params(vals, material_cfg)
    except ValueError as e:
        raise scene_error(path, None, None, f"[{label}]: {e}") from None
    return vals


def _check_parameter(path, label, fn, name, v, materials=(), material_cfg=None):
    """One value of the parameter ``name`` of ``fn`` (``label``: ``section.key`` for messages);
    returns it as written, integers as int."""
    if name == "material":
        if not isinstance(v, dict):
            raise scene_error(
                path,
                label,
                v,
                f"must be a table of material keys ([material] overrides), got {v!r}",
            )
        _material_of(path, label, v)
        return v
    if name == "protocol":
        if not isinstance(v, dict):
            raise scene_error(path, label, v, f"must be a table of [protocol] keys, got {v!r}")
        for m in materials:
            _check_protocol(path, label, v, m)
        return v
    if name == "olevsky":
        if not isinstance(v, dict):
            raise scene_error(
                path,
                label,
                v,
                f"must be a table of Olevsky parameters ({', '.join(OLEVSKY_KEYS)}), got {v!r}",
            )
        _check_olevsky(path, label, v, material_cfg)
        return v
    rule = parameter_rules().get(name) or _default_rule(fn, name)
    if rule is None:
        return _check_any(path, label, v)
    sec, key = label.rsplit(".", 1)
    out = check_value(path, sec, key, rule, v)
    if name == "density_bins" and any(b <= a for a, b in zip(out, out[1:])):
        raise scene_error(path, label, v, f"must be increasing, got {v!r}")
    return out if rule.type in ("int", "int_list") else v


def _check_params(
    path,
    section,
    fn,
    params: dict,
    materials=(),
    material_cfg=None,
    grid=False,
    sintering=False,
    exclude=(),
) -> dict:
    """``params`` against ``fn``: names against its signature (any name when it takes ``**kw``
    and names none; never those of ``exclude``, which the caller passes itself), values by
    :func:`_check_parameter` (``grid``: each a non-empty list of values, every entry checked).
    ``sintering``: ``temperature`` must lie in [T_switch, T_m) of each of ``materials`` (dem
    Materials). Returns the values (integers as int)."""
    sig = inspect.signature(fn)
    if hasattr(fn, "parameters"):  # a wrapper names the parameters it passes on
        names = list(fn.parameters())
    elif any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
        names = None
    else:
        names = [
            n
            for n, p in sig.parameters.items()
            if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
        ]
    if names is not None:
        names = [n for n in names if n not in exclude]
    for k in params if names is not None else ():
        if k not in names:
            hint = suggest(k, names)
            raise scene_error(
                path,
                f"{section}.{k}",
                params[k],
                f"unknown parameter {k!r} of {fn.__module__}."
                f"{fn.__qualname__}"
                + (f"; did you mean {section}.{hint}?" if hint else "")
                + f" (parameters: {', '.join(names)})",
            )
    out = {}
    for k, v in params.items():
        label = f"{section}.{k}"
        values = v if grid else [v]
        if grid and (not isinstance(v, list) or not v):
            raise scene_error(path, label, v, "must be a non-empty list of values (the grid axis)")
        checked = []
        for i, x in enumerate(values):
            try:
                checked.append(_check_parameter(path, label, fn, k, x, materials, material_cfg))
            except SceneError as e:
                if not grid:
                    raise
                rest = (
                    e.reason[len(e.key) + 2 :]
                    if e.key and e.reason.startswith(f"{e.key}: ")
                    else e.reason
                )
                where = f"entry {i + 1} of {len(values)}" + (
                    "" if e.key == label else f" of {label}"
                )
                raise SceneError(
                    f"{e.key or label}: {where}: {rest}",
                    path=path,
                    key=e.key or label,
                    value=e.value,
                ) from None
            if sintering and k == "temperature":
                for m in materials:
                    check_sintering_temperature(
                        functools.partial(scene_error, path), m, label, float(x), ()
                    )
        out[k] = checked if grid else checked[0]
    return out


@dataclass
class Workflow:
    """A validated workflow file."""

    kind: str
    config: dict  # validated sections (SI; Celsius converted)
    path: Path | None = None
    text: str | None = None  # the file as written

    def section(self, name) -> dict:
        return self.config.get(name, {})

    def comparison(self) -> "Workflow | None":
        """The workflow of the comparison chain ([comparison_material] as its [material]), or
        None."""
        if "comparison_material" not in self.config:
            return None
        cfg = {k: v for k, v in self.config.items() if k != "comparison_material"}
        cfg["material"] = dict(self.config["comparison_material"])
        name = self.section("workflow").get("name", "multiscale")
        cfg["workflow"] = {**self.section("workflow"), "name": f"{name} (comparison material)"}
        return Workflow(self.kind, cfg, self.path, None)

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
        """The five-stage hot-pressing schedule of [protocol]
        (:func:`workflows.tasks.schedule_from_protocol`)."""
        return schedule_from_protocol(self.section("protocol"))

    def olevsky_params(self) -> dict:
        return {k: v for k, v in self.section("homogenization").items() if k in OLEVSKY_KEYS}

    def case_options(self) -> dict:
        h = self.section("homogenization")
        return {
            k: v
            for k, v in h.items()
            if k not in OLEVSKY_KEYS
            and k not in ("material", "identify", "extrapolation", "comparison")
        }

    def identify_options(self) -> dict:
        return dict(self.section("homogenization").get("identify", {}))

    def fem_config(self) -> dict:
        return {
            k: v
            for k, v in self.section("fem").items()
            if k not in ("vtu", "xdmf", "output_stride")
        }

    def output_paths(self, root) -> dict:
        """``{"table": Path, "fem": Path, "report": Path}`` inside ``root`` (checked again here:
        the root is known only now)."""
        op = {**OUTPUT_DEFAULTS, **self.section("output")}
        return {k: inside(root, v, f"output.{k}", self.path) for k, v in op.items()}

    @property
    def fe2_protocol(self) -> str:
        """``"hold"`` or ``"full"`` (``fe2.protocol``)."""
        return self.section("fe2").get("protocol", "hold")

    def fe2_schedule(self):
        """The schedule of an FE^2 run: the isothermal hold of [protocol] (one stage, "sintering"),
        or with ``fe2.protocol = "full"`` the five-stage schedule of [protocol]."""
        if self.fe2_protocol == "full":
            return self.schedule()
        pr = self.section("protocol")
        T, p = pr.get("T_sinter", T_SINTER), pr.get("pressure", 30e6)
        return ProcessSchedule((Stage("sintering", pr.get("hold", 1800.0), T, T, p, p),))

    def fe2_options(self) -> tuple[dict, dict]:
        """``(RVESpec.from_packing keyword arguments, run_fe2 keyword arguments)`` of [fe2] and
        [material]."""
        f2 = self.section("fe2")
        spec = {
            k: f2[k]
            for k in (
                "n_particles",
                "seed",
                "jamming_pressure",
                "elastic",
                "inertia_target",
                "probe_strain",
                "integrator",
                "implicit_tol",
            )
            if k in f2
        }
        spec["material"] = dict(self.section("material"))
        run = {
            k: f2[k]
            for k in (
                "n_clusters",
                "presinter",
                "strain_step",
                "dt_max",
                "max_steps",
                "iterations",
                "tolerance",
                "dT_max",
            )
            if k in f2
        }
        return spec, run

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
        text = read_text_file(path, "workflow file")
        raw = parse_toml(text, path)
    elif isinstance(source, dict):
        path, raw = None, source
    else:
        raise TypeError(f"a workflow is a path or a dict, got {type(source).__name__}")
    cfg = resolve_material_file(deep_merge(raw, overrides), path)
    if isinstance(cfg.get("comparison_material"), dict) and "file" in cfg["comparison_material"]:
        cfg = {
            **cfg,
            "comparison_material": resolve_material_file(
                {"material": cfg["comparison_material"]}, path
            )["material"],
        }
    schema = _schema()
    for sec, body in cfg.items():
        if sec not in schema:
            hint = suggest(sec, schema)
            raise scene_error(
                path,
                sec,
                body,
                f"unknown section [{sec}]"
                + (f"; did you mean [{hint}]?" if hint else "")
                + f" (sections: {', '.join(f'[{s}]' for s in schema)})",
            )
        if not isinstance(body, dict):
            raise scene_error(path, sec, body, f"[{sec}] must be a table of keys, got {body!r}")
    wf = cfg.get("workflow", {})
    if "kind" not in wf:
        raise scene_error(
            path,
            "workflow.kind",
            None,
            f"missing: every workflow file needs [workflow] kind = "
            f"{' | '.join(repr(k) for k in KINDS)}",
        )
    kind = check_value(path, "workflow", "kind", schema["workflow"]["kind"], wf["kind"])
    out: dict[str, dict] = {}
    for sec, body in cfg.items():
        if kind not in SECTION_KINDS[sec]:
            users = " and ".join(sorted(SECTION_KINDS[sec]))
            raise scene_error(
                path,
                sec,
                body,
                f"section [{sec}] is not used by a {kind} workflow (only by {users})",
            )
        vals = {}
        for name, v in body.items():
            if (sec, name) in SUBTABLES:
                if not isinstance(v, dict):
                    raise scene_error(path, f"{sec}.{name}", v, f"must be a table ([{sec}.{name}])")
                vals[name] = _check_any(path, f"{sec}.{name}", v)  # by value in _cross_checks
                continue
            shown = name
            if name.endswith("_C") and (sec, name[:-2]) in CELSIUS:
                if name[:-2] in body:
                    raise scene_error(
                        path,
                        f"{sec}.{name}",
                        v,
                        f"give either {sec}.{name[:-2]} [K] or {sec}.{name} [degC], not both",
                    )
                c = check_value(path, sec, name, Key("float"), v)
                name, v = name[:-2], c + CELSIUS_OFFSET
            spec = schema[sec].get(name)
            if spec is None:
                if sec == "homogenization":  # options of the RVE cases, checked by value below
                    vals[name] = _check_any(path, f"{sec}.{name}", v)
                    continue
                msg = unknown_key_message(
                    sec, name, list(schema[sec]) + [s for (t, s) in SUBTABLES if t == sec], schema
                )
                raise scene_error(
                    path,
                    f"{sec}.{name}",
                    v,
                    msg + f" (keys of [{sec}]: {', '.join(schema[sec]) or 'none'})",
                )
            vals[name] = check_value(path, sec, shown, spec, v)
        out[sec] = vals
    _cross_checks(kind, out, path)
    return Workflow(kind, out, path, text)


def check_scheduler(address, key="cluster.scheduler", path=None, exists=False) -> str:
    """A dask scheduler address: ``scheme://host:port``, ``host:port`` or a scheduler file ending in
    ``.json`` (``exists``: the file must exist and be readable, checked when the run starts)."""
    if not isinstance(address, str) or not address.strip():
        raise scene_error(
            path,
            key,
            address,
            "must be a scheduler address (tcp://host:8786) or a scheduler file (.json)",
        )
    if address.endswith(".json"):
        if exists:
            f = Path(address)
            if not f.is_file():
                raise scene_error(path, key, address, f"no such scheduler file: {f}")
            if not os.access(f, os.R_OK):
                raise scene_error(path, key, address, f"cannot read the scheduler file {f}")
        return address
    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9+.-]*://\S+|[^\s/]+:\d{1,5}", address):
        raise scene_error(
            path,
            key,
            address,
            "must be a scheduler address such as tcp://127.0.0.1:8786 (scheme://host:port "
            "or host:port) or a scheduler file ending in .json",
        )
    return address


def _fem_cells(fe) -> int:
    return int(fe.get("nr", 8)) * int(fe.get("nz", 4)) * 4 ** int(fe.get("refine", 0))


def fe2_quadrature_points(fe: dict) -> int:
    """Quadrature points of the FE mesh of a [fem] table (what ``fe2.n_clusters`` may not exceed):
    cells (``nr * nz * 4**refine``, twice that for triangles) times the points of the rule
    (``intorder``, default ``2 * order + 1``)."""
    # scikit-fem is imported here, not at the top: it adds ~60 ms to every command's start-up
    from skfem.quadrature import get_quadrature
    from skfem.refdom import RefQuad, RefTri

    order, element = int(fe.get("order", 2)), fe.get("element", "tri")
    rule = get_quadrature(
        RefTri if element == "tri" else RefQuad, int(fe.get("intorder") or 2 * order + 1)
    )
    return (2 if element == "tri" else 1) * _fem_cells(fe) * int(rule[1].size)


def _fe2_checks(cfg, path):
    """A fe2 workflow: [protocol] is the hold only (unless fe2.protocol = "full"), [fem] has no key
    the FE^2 driver sets itself, the clusters fit the mesh."""
    pr, fe, f2 = cfg.get("protocol", {}), cfg.get("fem", {}), cfg.get("fe2", {})
    full = f2.get("protocol", "hold") == "full"
    for k in ("table", "table_final_density"):
        if not full and k in f2:
            raise scene_error(
                path,
                f"fe2.{k}",
                f2[k],
                "belongs to the outside table of fe2.protocol = 'full' (set it, "
                f"or remove fe2.{k})",
            )
    if "table_final_density" in f2 and f2.get("table", "identify") != "identify":
        raise scene_error(
            path,
            "fe2.table_final_density",
            f2["table_final_density"],
            "is an option of fe2.table = 'identify' (the table is read from a file here)",
        )
    for k, v in pr.items():
        if k not in FE2_PROTOCOL and not full:
            raise scene_error(
                path,
                f"protocol.{k}",
                v,
                "is not used by a fe2 workflow of the hold: FE^2 runs the "
                "isothermal hold of the hot-pressing schedule (keys: pressure, T_sinter or "
                "T_sinter_C, hold; "
                "fe2.protocol = 'full' runs the whole schedule)",
            )
    for k, v in fe.items():
        if k in (FE2_FEM_UNUSED_FULL if full else FE2_FEM_UNUSED):
            raise scene_error(
                path,
                f"fem.{k}",
                v,
                "is not used by a fe2 workflow (the FE^2 driver starts from the "
                "RVE's density, or with fe2.protocol = 'full' from the outside table's fill, takes "
                "its own "
                "explicit strain-adapted steps in the coupled window and writes DIR/fe2.nc)",
            )
    n = f2.get("n_clusters", 1)
    if _fem_cells(fe) <= MAX_FE_CELLS and n > fe2_quadrature_points(fe):
        raise scene_error(
            path,
            "fe2.n_clusters",
            n,
            f"must not exceed the quadrature points of the mesh "
            f"({fe2_quadrature_points(fe)} for fem.nr = {fe.get('nr', 8)}, fem.nz = "
            f"{fe.get('nz', 4)})",
        )


def _cross_checks(kind, cfg, path):
    """The rules between keys and sections of a workflow of ``kind``, and the values checked by
    the functions that take them (the material, the schedule, the Olevsky law, the RVE cases,
    ``fem.DieConfig``); ``cfg`` holds the values checked one by one (:func:`load_workflow`)."""
    if "comparison_material" in cfg:
        _material_of(path, "comparison_material", cfg["comparison_material"])
    material = _section_material(cfg, path)
    _check_cluster(cfg.get("cluster", {}), path)
    if kind == "sweep":
        _check_sweep(cfg, path, material)
        return
    pr = cfg.get("protocol", {})
    if kind == "fe2":
        _fe2_checks(cfg, path)
    _check_hold_temperature(pr, material, path)
    if kind == "multiscale":
        try:
            schedule_from_protocol(pr)
        except ValueError as e:
            raise scene_error(path, None, None, f"[protocol]: {e}") from None
    if kind != "fe2":  # fe2 has no [homogenization]: the material of every point is a live RVE
        _check_homogenization(cfg, path, material)
    _check_fem(cfg.get("fem", {}), path)
    for k, v in cfg.get("output", {}).items():
        inside(None, v, f"output.{k}", path)


def _section_material(cfg, path):
    """The dem Material of the [material] section."""
    mat = dict(cfg.get("material", {}))
    try:
        return get_material(mat.pop("preset", "NiAl"), **mat)
    except (ValueError, KeyError) as e:
        raise scene_error(path, None, None, f"[material]: {e.args[0] if e.args else e}") from None


def _check_cluster(cl, path):
    """[cluster]: the scheduler address, and not both a scheduler and a local cluster's size."""
    if "scheduler" in cl:
        check_scheduler(cl["scheduler"], "cluster.scheduler", path)
    if "scheduler" in cl and "n_workers" in cl:
        raise scene_error(
            path,
            "cluster.n_workers",
            cl["n_workers"],
            "sizes the local cluster; it cannot be combined "
            "with cluster.scheduler (the existing cluster has its own workers)",
        )


def _check_sweep(cfg, path, material):
    """A sweep workflow: its task, the grid (non-empty lists, at most :data:`MAX_SWEEP_TASKS`
    tasks) and every parameter of [sweep.fixed] and [sweep.grid] by name and value; the checked
    values replace those of ``cfg["sweep"]``."""
    sw = cfg.get("sweep", {})
    if "task" not in sw:
        raise scene_error(
            path, "sweep.task", None, f"missing: a sweep names its task ({' | '.join(TASKS)})"
        )
    fn = load_function(TASKS[sw["task"]])
    fixed, grid = sw.get("fixed", {}), sw.get("grid", {})
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise scene_error(
                path, f"sweep.grid.{k}", v, "must be a non-empty list of values (the grid axis)"
            )
        if k in fixed:
            raise scene_error(path, f"sweep.grid.{k}", v, "is also in [sweep.fixed]; give it once")
    n_tasks = 1
    for v in grid.values():
        n_tasks *= len(v)
    if n_tasks > MAX_SWEEP_TASKS:
        k = max(grid, key=lambda g: len(grid[g]))
        raise scene_error(
            path,
            f"sweep.grid.{k}",
            f"{len(grid[k])} values",
            f"the grid makes {n_tasks:,} tasks "
            f"({' x '.join(str(len(v)) for v in grid.values())}); at most {MAX_SWEEP_TASKS:,}",
        )
    # the material of the tasks: [sweep.fixed] material, else the [material] section
    mat_cfg = fixed.get("material", cfg.get("material") or None)
    if "material" in fixed:
        material = _material_of(path, "sweep.fixed.material", fixed["material"])
    materials = [material]
    if "material" in grid:
        _check_params(path, "sweep.grid", fn, {"material": grid["material"]}, grid=True)
        materials = [_material_of(path, "sweep.grid.material", m) for m in grid["material"]]
    sintering = sw["task"] in SINTERING_TASKS
    if "fixed" in sw:
        sw["fixed"] = _check_params(
            path, "sweep.fixed", fn, fixed, [material], mat_cfg, sintering=sintering
        )
    if "grid" in sw:
        sw["grid"] = _check_params(
            path, "sweep.grid", fn, grid, materials, mat_cfg, grid=True, sintering=sintering
        )


def _check_hold_temperature(pr, material, path):
    """``protocol.T_sinter`` (default :data:`dem.material.T_SINTER`) in [T_switch, T_m)."""
    T = pr.get("T_sinter", T_SINTER)
    if not (material.T_switch <= T < material.melting_point):
        shown = f"{T - CELSIUS_OFFSET:g} degC" if "T_sinter" in pr else f"{T:g} K"
        raise scene_error(
            path,
            "protocol.T_sinter",
            T,
            f"must lie in [T_switch = {material.T_switch:g} K, T_m = "
            f"{material.melting_point:g} K), got {shown}",
        )


def _check_homogenization(cfg, path, material):
    """[homogenization] of a multiscale workflow: the Olevsky parameters (checked by
    ``olevsky_from_params``), or with ``material = 'table'`` the options of the RVE cases and of
    the identification by name and value, then ``default_cases`` itself."""
    h = cfg.get("homogenization", {})
    mk = h.get("material", "olevsky")
    extra = {
        k: v for k, v in h.items() if k not in WORKFLOW_SCHEMA["homogenization"] and k != "identify"
    }
    if mk == "olevsky":
        table_only = [k for k in ("identify", "extrapolation", "comparison") if k in h]
        if extra or table_only:
            k = next(iter(extra), table_only[0] if table_only else None)
            raise scene_error(
                path,
                f"homogenization.{k}",
                h[k],
                "is an option of the RVE identification, used only with "
                "homogenization.material = 'table' (material is 'olevsky')",
            )
        try:
            olevsky_from_params(
                {k: v for k, v in h.items() if k in OLEVSKY_KEYS}, cfg.get("material")
            )
        except ValueError as e:
            raise scene_error(path, None, None, f"[homogenization]: {e}") from None
        return
    oly = [k for k in h if k in OLEVSKY_KEYS]
    if oly:
        raise scene_error(
            path,
            f"homogenization.{oly[0]}",
            h[oly[0]],
            "is a parameter of the Olevsky material, "
            "not used with homogenization.material = 'table'",
        )
    # by name and by value (the RVE runs use the [material] section), then default_cases itself
    _check_params(
        path,
        "homogenization",
        default_cases,
        extra,
        [material],
        cfg.get("material"),
        sintering=True,
    )
    _check_params(
        path,
        "homogenization.identify",
        identify_table,
        h.get("identify", {}),
        exclude=("runs",),
    )
    try:
        default_cases(**extra)
    except (ValueError, TypeError) as e:
        msg = str(e)
        key = next((f"homogenization.{k}" for k in extra if k in msg), None)
        raise scene_error(
            path,
            key,
            extra.get(key[len("homogenization.") :]) if key else None,
            f"[homogenization]: {msg}",
        ) from None


def _check_fem(fe, path):
    """[fem]: the mesh at most :data:`MAX_FE_CELLS` cells, then ``fem.DieConfig`` constructed
    (its own checks)."""
    # scikit-fem is imported here, not at the top: it adds ~60 ms to every command's start-up
    # (multisinter --help included) and only the FE checks and runs need it
    from multisinter import fem

    cells = _fem_cells(fe)
    if cells > MAX_FE_CELLS:
        k = "refine" if "refine" in fe else ("nr" if fe.get("nr", 8) >= fe.get("nz", 4) else "nz")
        raise scene_error(
            path,
            f"fem.{k}",
            fe.get(k),
            f"the mesh would have {cells:,} cells (nr * nz * 4**refine = "
            f"{fe.get('nr', 8)} * {fe.get('nz', 4)} * 4**{fe.get('refine', 0)}); at most "
            f"{MAX_FE_CELLS:,}",
        )
    try:
        fem.DieConfig(
            **{
                k: (tuple(v) if isinstance(v, list) else v)
                for k, v in fe.items()
                if k not in ("vtu", "xdmf", "output_stride")
            }
        )
    except (ValueError, TypeError) as e:
        msg = str(e)
        key = next((f"fem.{k}" for k in fe if f"DieConfig.{k}" in msg), None)
        raise scene_error(path, key, fe.get(key[4:]) if key else None, msg) from None
