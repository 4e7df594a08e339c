"""The task functions a sweep runs: pure functions of their parameters, each returning a Dataset.

A task is named by a registry name (:data:`TASKS`); a workflow file may only name these (it is
data: nothing in it is imported or evaluated). From Python, :func:`workflows.sweep.run_sweep` also
takes any importable module-level function. The task key is the hash of the name and the
parameters (:func:`workflows.store.task_key`), so a task must be a pure function of them:
same parameters, same numbers (the DEM is deterministic for a seed with one numba thread).

Registered tasks:

``rve_case``
    one periodic-RVE run, ``homogenization.rve.run_rve_case(**case)`` (imported when it runs).
``two_particle_sintering``
    two NiAl spheres sintering (``dem.scenes.two_particle_sintering``): a cheap real DEM task.
``periodic_compression``
    a small periodic cell compressed at a constant strain rate (``dem.scenes.periodic``): real
    DEM work of seconds, the load of ``benchmarks/sweep_scaling.py``.
``die_hot_pressing``
    the full hot-pressing protocol in the die (``dem.scenes.hot_pressing``) on a generated loose
    packing: one trial of the calibration (:mod:`workflows.calibrate`), tens of seconds at 300
    particles.
``olevsky_closed_die``
    the closed-form Olevsky material in a frictionless closed die through the hot-pressing
    schedule (:func:`olevsky_closed_die_task`, :func:`homogenization.olevsky.olevsky_closed_die`):
    an ODE, milliseconds.
"""

from __future__ import annotations

import difflib
import importlib
import inspect
import json
import os

import numba
import numpy as np
import xarray as xr
from numba.np.ufunc import parallel

from multisinter.dem.material import T_SINTER, get_material
from multisinter.dem.scenes import (
    generate_die_packing,
    hot_pressing,
    periodic,
    two_particle_sintering,
)
from multisinter.dem.schedule import ProcessSchedule
from multisinter.dem.simulation import ContactModel
from multisinter.dem.sintering import DEFAULT_CAP, DEFAULT_LAW
from multisinter.homogenization.olevsky import olevsky_closed_die
from multisinter.homogenization.rve import run_rve_case

__all__ = [
    "TASKS",
    "resolve",
    "execute",
    "olevsky_closed_die_task",
    "two_particle_sintering_task",
    "die_hot_pressing_task",
    "periodic_compression_task",
    "rve_case_task",
    "schedule_from_protocol",
]


# ------------------------------------------------------------------------------------------------
# helpers shared with the pipeline
# ------------------------------------------------------------------------------------------------
PROTOCOL_DEFAULTS = {
    "pressure": 30e6,
    "T_sinter": T_SINTER,
    "hold": 1800.0,
    "loading_time": 60.0,
    "heating_rate_K_per_min": 20.0,
    "cooling_rate_K_per_min": 20.0,
    "unloading_time": 60.0,
}


def schedule_from_protocol(protocol: dict):
    """The five-stage hot-pressing schedule of a ``[protocol]`` table.

    Parameters
    ----------
    protocol : dict
        A validated ``[protocol]`` table: ``pressure`` [Pa], ``T_sinter`` [K], ``hold``,
        ``loading_time``, ``unloading_time`` [s], ``heating_rate_K_per_min``,
        ``cooling_rate_K_per_min`` [K/min]; missing keys take :data:`PROTOCOL_DEFAULTS`.

    Returns
    -------
    dem.schedule.ProcessSchedule
    """
    p = {**PROTOCOL_DEFAULTS, **protocol}
    return ProcessSchedule.hot_pressing(
        pressure=p["pressure"],
        T_sinter=p["T_sinter"],
        hold=p["hold"],
        loading_time=p["loading_time"],
        heating_rate=p["heating_rate_K_per_min"] / 60.0,
        cooling_rate=p["cooling_rate_K_per_min"] / 60.0,
        unloading_time=p["unloading_time"],
    )


def material_from_params(material: dict | None):
    """A :class:`dem.material.Material` from a ``[material]`` table: ``preset`` (default ``"NiAl"``)
    and overrides of its fields (SI units).
    """
    m = dict(material or {})
    return get_material(m.pop("preset", "NiAl"), **m)


# ------------------------------------------------------------------------------------------------
# tasks
# ------------------------------------------------------------------------------------------------
def olevsky_closed_die_task(
    protocol: dict | None = None,
    olevsky: dict | None = None,
    material: dict | None = None,
    fill_density: float = 0.60,
    n_output: int = 40,
    rtol: float = 1e-8,
) -> xr.Dataset:
    """The registered task ``olevsky_closed_die``: :func:`homogenization.olevsky.olevsky_closed_die`
    through the schedule of a ``[protocol]`` table.

    Parameters
    ----------
    protocol : dict, optional
        A ``[protocol]`` table (:func:`schedule_from_protocol`).
    olevsky, material : dict, optional
        The law's parameters and the material (:func:`homogenization.olevsky.olevsky_from_params`).
    fill_density : float
        Relative density of the fill [1].
    n_output : int
        Records per stage.
    rtol : float
        Relative tolerance of the ODE solver.

    Returns
    -------
    xarray.Dataset
        ``relative_density`` [1], ``temperature`` [K], ``pressure`` [Pa], ``stage`` on ``time`` [s].
    """
    return olevsky_closed_die(
        schedule_from_protocol(protocol or {}), olevsky, material, fill_density, n_output, rtol
    )


def two_particle_sintering_task(material: dict | None = None, **params) -> xr.Dataset:
    """``dem.scenes.two_particle_sintering(material, **params)`` (a cheap real DEM task)."""
    return two_particle_sintering(material_from_params(material), **params)


def _tps_parameters():
    names = [n for n in inspect.signature(two_particle_sintering).parameters if n != "contact"]
    return names


two_particle_sintering_task.parameters = _tps_parameters  # what a workflow file may set


def periodic_compression_task(
    material: dict | None = None,
    n_particles: int = 60,
    seed: int = 0,
    solid_fraction: float = 0.55,
    strain_rate_zz: float = -1e2,
    strain: float = 0.02,
    n_output: int = 10,
    relax_steps: int = 500,
) -> xr.Dataset:
    """A periodic cell of ``n_particles`` (monodisperse NiAl, 7.5 um) packed to ``solid_fraction``
    and compressed along z at ``strain_rate_zz`` [1/s] to ``strain`` (``dem.scenes.periodic``)."""
    L = np.zeros((3, 3))
    L[2, 2] = strain_rate_zz
    return periodic(
        material_from_params(material),
        n_particles=n_particles,
        seed=seed,
        distribution="monodisperse",
        solid_fraction=solid_fraction,
        strain_rate=L,
        strain=strain,
        n_output=n_output,
        packing_kw={"radius": 7.5e-6, "relax_steps": relax_steps},
    )


def rve_case_task(**case) -> xr.Dataset:
    """One periodic-RVE run of the homogenization layer:
    ``homogenization.rve.run_rve_case(**case)``."""
    return run_rve_case(**case)


def _rve_parameters():
    return list(inspect.signature(run_rve_case).parameters)


rve_case_task.parameters = _rve_parameters  # what a workflow file may set


DIE_PACKING_DEFAULTS = {
    "insertion_solid_fraction": 0.35,
    "settle_pressure": 0.1e6,
    "friction": None,
}
DIE_NUMERICS_DEFAULTS = {
    "inertia_target": 1e-3,
    "mass_scaling_mode": "per_particle",
    "n_output": 40,
}
_PACKINGS: dict = {}  # packing cache of this process: (parameters) -> DiePacking


def die_packing(
    n_particles: int,
    die_diameter: float,
    seed: int,
    packing: dict | None = None,
    material: dict | None = None,
):
    """The loose die packing of ``dem.scenes.generate_die_packing``, generated once per process.

    Deterministic for a seed and a thread count; the trials of a calibration differ only in
    sintering parameters, which the packing does not use.

    Parameters
    ----------
    n_particles : int
        Number of particles.
    die_diameter : float
        Die diameter [m].
    seed : int
        Packing seed.
    packing : dict, optional
        Options of ``generate_die_packing`` (:data:`DIE_PACKING_DEFAULTS`).
    material : dict, optional
        A ``[material]`` table (:func:`material_from_params`).

    Returns
    -------
    dem.scenes.DiePacking
    """
    pk = {**DIE_PACKING_DEFAULTS, **(packing or {})}
    mat = material_from_params(material)
    elastic = {
        k: getattr(mat, k)
        for k in ("youngs_modulus", "poisson_ratio", "friction", "damping_ratio", "density")
    }
    key = json.dumps(
        [int(n_particles), float(die_diameter), int(seed), pk, elastic], sort_keys=True
    )
    if key not in _PACKINGS:
        if len(_PACKINGS) > 16:
            _PACKINGS.clear()
        _PACKINGS[key] = generate_die_packing(
            int(n_particles), float(die_diameter), material=mat, seed=int(seed), **pk
        )
    return _PACKINGS[key]


def die_hot_pressing_task(
    n_particles: int = 300,
    die_diameter: float = 120e-6,
    seed: int = 0,
    packing: dict | None = None,
    material: dict | None = None,
    protocol: dict | None = None,
    sintering_law: str | None = None,
    neck_cap: str | None = None,
    mass_conservation: bool = False,
    numerics: dict | None = None,
) -> xr.Dataset:
    """The hot-pressing protocol (``[protocol]`` of :func:`schedule_from_protocol`) in a die of
    ``die_diameter`` filled with ``n_particles`` (packing ``seed``, ``packing`` options of
    ``generate_die_packing``: :data:`DIE_PACKING_DEFAULTS`), Hertz contacts, the named sintering
    law and neck cap (default: ``dem.sintering``'s), ``mass_conservation`` (radius growth,
    :mod:`dem.mass_conservation`), ``numerics`` of ``hot_pressing``
    (:data:`DIE_NUMERICS_DEFAULTS`)."""
    num = {**DIE_NUMERICS_DEFAULTS, **(numerics or {})}
    pk = die_packing(n_particles, die_diameter, seed, packing, material)
    ds = hot_pressing(
        pk,
        material_from_params(material),
        ContactModel("hertz"),
        schedule=schedule_from_protocol(protocol or {}),
        sintering_law=sintering_law or DEFAULT_LAW,
        neck_cap=neck_cap or DEFAULT_CAP,
        mass_conservation=bool(mass_conservation),
        **num,
    )
    ds.attrs["packing_height"] = pk.height
    return ds


TASKS = {
    "rve_case": "multisinter.workflows.tasks:rve_case_task",
    "die_hot_pressing": "multisinter.workflows.tasks:die_hot_pressing_task",
    "two_particle_sintering": "multisinter.workflows.tasks:two_particle_sintering_task",
    "periodic_compression": "multisinter.workflows.tasks:periodic_compression_task",
    "olevsky_closed_die": "multisinter.workflows.tasks:olevsky_closed_die_task",
}


def resolve(task):
    """The registry name and import path of a task.

    Parameters
    ----------
    task : str or callable
        A registry name (:data:`TASKS`), an import path ``"module:function"`` or a module-level
        function.

    Returns
    -------
    (str, str)
        ``(name, "module:function")``; the name enters the task key.
    """
    if callable(task):
        ref = f"{task.__module__}:{task.__qualname__}"
        if "<" in ref:
            raise ValueError(
                f"a task must be a module-level function (importable by workers), got {ref}"
            )
        return ref, ref
    if not isinstance(task, str):
        raise TypeError(f"a task is a registry name, 'module:function' or a function, got {task!r}")
    if task in TASKS:
        return task, TASKS[task]
    if ":" in task:
        return task, task
    hint = difflib.get_close_matches(task, list(TASKS), n=1, cutoff=0.6)
    raise ValueError(
        f"unknown task {task!r}"
        + (f"; did you mean {hint[0]!r}?" if hint else "")
        + f" (tasks: {', '.join(TASKS)})"
    )


def load_function(ref: str):
    """The function an import path ``"module:function"`` names (``function`` may be dotted)."""
    module, _, name = ref.partition(":")
    obj = importlib.import_module(module)
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


def _numba_config_from_environment():
    """Make numba's thread count that of this process's environment before its threads start.

    A dask nanny sets the worker's environment (``NUMBA_NUM_THREADS=1``) only after the spawned
    worker process has imported the parent's main module, and with it numba, whose configuration
    then holds the parent's count (the cores). numba re-reads its environment at every compilation
    and refuses one whose ``NUMBA_NUM_THREADS`` differs from the count its threads were started
    with, so the first kernel a worker compiles (a fresh clone, an empty numba cache) would fail.
    Re-read here, while no thread runs yet; a no-op where the two agree."""
    env = os.environ.get("NUMBA_NUM_THREADS")
    if (
        env is not None
        and not getattr(parallel, "_is_initialized", True)
        and int(env) != numba.config.NUMBA_NUM_THREADS
    ):
        numba.config.reload_config()


def pin_numba_threads():
    """One numba thread for what this thread runs next (numba's count is per thread), after
    :func:`_numba_config_from_environment`: the first call of every task on a worker."""
    _numba_config_from_environment()
    try:
        numba.set_num_threads(1)
    except Exception:  # noqa: BLE001 - numba's threads already pinned lower
        pass


def run_pinned(fn, *args):
    """``fn(*args)`` after :func:`pin_numba_threads` (tasks submitted as plain functions)."""
    pin_numba_threads()
    return fn(*args)


def execute(ref: str, params: dict) -> xr.Dataset:
    """Run one task where it lands (a dask worker or this process) with one numba thread: numba's
    threading layer collapses when several worker processes share cores. (Workers get
    ``NUMBA_NUM_THREADS=1`` in their environment from :mod:`workflows.sweep`; setting it here would
    make numba's next compilation in this process fail once its threads run with another count.)"""
    pin_numba_threads()
    ds = load_function(ref)(**params)
    if not isinstance(ds, xr.Dataset):
        raise TypeError(f"task {ref} returned {type(ds).__name__}, not an xarray.Dataset")
    return ds.load()
