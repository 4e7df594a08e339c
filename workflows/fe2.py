"""FE^2 runs: live DEM RVEs as the cluster micro models of :class:`fem.fe2.FE2Coupling`.

The coupling method is :mod:`fem.fe2`; the RVE and its tasks are :mod:`workflows.fe2_tasks`
(:class:`RVESpec`, :func:`initial_state`, :func:`loaded_state`, :func:`probe_task`,
:func:`advance_task`, :func:`catch_up_task`), the micro model that submits them
:mod:`workflows.fe2_runner` (:class:`RVEClusters`), the checkpoint :mod:`workflows.fe2_checkpoint`.
This module runs them:

- :func:`run_fe2`: a coupled run, of one of two kinds:

  - **the sintering window only** (``outside`` not given): every stage of the schedule is
    viscous and at or above the material's switch temperature; every cluster starts from
    :func:`initial_state` and the die's fill density is the RVE's after ``presinter``;
  - **a whole protocol** (``outside`` given, e.g. ``ProcessSchedule.hot_pressing``): outside
    the window ``[t_on, t_off]`` where the temperature is at or above ``T_switch``
    (:func:`sintering_window`: the loading at room temperature, the heating up to the switch,
    the cooling below it, the unloading) the RVE's response is not a viscous law, and the die
    runs on ``outside`` (its adaptive steps, the die config's options, the fill density the
    start of its compaction curve). At ``t_on`` the clusters come from a pilot solve with
    ``outside``'s coefficients, and each cluster's RVE is compacted at room temperature to the
    cluster's density, heated and presintered at the cluster's mean axial stress
    (:func:`loaded_state`); in the window the run is coupled as in the first kind; from
    ``t_off`` on ``outside`` again (:func:`identify_outside_table` identifies such a table
    from runs of the same RVE);

  with a checkpoint after every step (the FE state as JSON, floats written exactly, and every
  cluster's ``RVE.state()`` as netCDF, then a manifest, atomically and last; the step before is
  then deleted) and ``resume`` from the last manifest, which gives the same numbers as a run that
  was not interrupted;
- :func:`run_fe2_workflow`: a ``kind = "fe2"`` workflow (``multisinter fe2 WORKFLOW.toml -o DIR``).

FE axes ``(r, z, theta)`` map to RVE axes ``(x, z, y)`` (:data:`FE_TO_RVE`).
"""

from __future__ import annotations

import json
import shutil
import time as _time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import xarray as xr
from tqdm import tqdm

from multisinter.dem.atomic import write_atomic
from multisinter.dem.material import get_material
from multisinter.fem.die import DieConfig, DieModel
from multisinter.fem.fe2 import (
    DT_MAX,
    FE2Coupling,
    FE2Error,
    FE2State,
    check_coupling_options,
    coupled_model,
    coupling_dataset,
    outside_diagnostics,
)
from multisinter.homogenization.identify import identify_table
from multisinter.homogenization.table import TableExtrapolationWarning, TableMaterial

from . import accessor  # noqa: F401 - registers ds.sinter (the plot's measured points)
from .errors import SceneError
from .fe2_checkpoint import read_checkpoint, write_checkpoint, write_json
from .fe2_runner import RVEClusters
from .fe2_tasks import (
    FE_TO_RVE,
    RVESpec,
    advance_task,
    catch_up_task,
    initial_state,
    loaded_state,
    probe_task,
    rve_case_task,
)
from .logs import get_logger, run_log
from .pipeline import _prepare
from .report import plot_density_history
from .store import canonical_json
from .sweep import available_cores, dask_client
from .tasks import run_pinned

# the RVE, its tasks and the micro model are re-exported: the FE^2 API is one import
__all__ = [
    "RVESpec",
    "FE2Error",
    "probe_task",
    "advance_task",
    "catch_up_task",
    "initial_state",
    "RVEClusters",
    "run_fe2",
    "FE_TO_RVE",
    "FE2Incomplete",
    "loaded_state",
    "sintering_window",
    "outside_table_cases",
    "identify_outside_table",
    "run_fe2_workflow",
    "check_fe2_checkpoint",
    "fe2_fingerprint",
]


# -- the driver -----------------------------------------------------------------------------------
def sintering_window(schedule, T_switch: float):
    """``(t_on, t_off)`` [s]: the part of ``schedule`` at or above ``T_switch`` [K], its ends moved
    inward to round-off so that the temperature there is not below ``T_switch`` (an RVE at a
    temperature a round-off below it would leave the Maxwell law). ``FE2Error`` if the schedule
    never reaches it."""
    try:
        w = schedule.window_at_or_above(float(T_switch))
    except ValueError as exc:
        raise FE2Error(str(exc)) from None
    if w is None:
        raise FE2Error(
            f"the schedule never reaches the switch temperature {T_switch:.2f} K: no sintering "
            "stage "
            "for the RVEs"
        )
    t_on, t_off = w
    while float(schedule.temperature(t_on)) < T_switch:
        t_on = float(np.nextafter(t_on, np.inf))
    while float(schedule.temperature(t_off)) < T_switch:
        t_off = float(np.nextafter(t_off, -np.inf))
    return t_on, t_off


def run_fe2(
    spec: RVESpec,
    schedule,
    config: DieConfig = DieConfig(),
    *,
    n_clusters: int = 1,
    presinter: float = 0.3,
    strain_step: float = 0.005,
    dt_max: float | None = None,
    table=None,
    trusted_density=None,
    client=None,
    retries: int = 2,
    checkpoint_dir=None,
    resume: bool = False,
    max_steps: int = 10_000,
    fault_path: str | None = None,
    initial: xr.Dataset | None = None,
    progress: bool = False,
    iterations: int = 4,
    tolerance: float = 0.05,
    outside=None,
    dT_max: float = DT_MAX,
    shape=None,
) -> xr.Dataset:
    """Run the die model with live RVEs (FE^2; with ``table``: adaptive),
    :class:`fem.fe2.FE2Coupling`: the sintering window only (``outside`` not given) or a whole
    protocol (``outside`` given), the two kinds of run of the module docstring.

    Parameters
    ----------
    spec : RVESpec
        The RVE of every cluster.
    schedule
        The process schedule (e.g. ``dem.schedule.ProcessSchedule``).
    config : fem.DieConfig
        The die model; its ``fill_density`` is replaced by the RVE's after ``presinter`` (or by
        ``outside``'s fill density).
    n_clusters : int
        Number of clusters (at most; empty ones are dropped).
    presinter : float
        Closed-die run of the RVE at the window's first temperature and pressure before the
        first coupled step [s] (:func:`initial_state`, :func:`loaded_state`).
    strain_step : float
        Largest volumetric strain of a point per step, in (0, 0.05] [1].
    dt_max : float, optional
        Largest step [s] (default: a tenth of the window).
    table : homogenization.table.TableMaterial, optional
        Points inside its trusted region take its coefficients (adaptive FE^2).
    trusted_density : (float, float), optional
        Narrows the table's density range [1].
    client : distributed.Client, optional
        Where the RVE tasks run (``None``: in this process).
    retries : int
        dask retries of a task whose worker died.
    checkpoint_dir : str, optional
        Folder of the checkpoint written after every coupled step (a resumed whole protocol
        runs its part before the window again: it is the same, deterministic die run).
    resume : bool
        Continue from the checkpoint in ``checkpoint_dir`` (if there is one).
    max_steps : int
        Stop after this many coupled steps (a whole protocol then stops inside its window).
    fault_path : str, optional
        Tests: see :func:`advance_task`.
    initial : (xarray.Dataset, dict), optional
        The result of :func:`initial_state`, if already computed (the window-only kind).
    progress : bool
        Show a progress bar.
    iterations : int
        Most solves and RVE advances per step (1: explicit coupling).
    tolerance : float
        Accept a step once every RVE's step-mean stress is within ``tolerance`` x the punch
        pressure of the FE stress at its cluster (:func:`fem.fe2.coupling_residual`) [1].
    outside : homogenization.table.TableMaterial, optional
        The die's material outside the sintering window (a whole protocol): a table with a
        compaction curve when the schedule has a stage of ``config.compaction_stages``, best
        identified from runs of the same RVE.
    dT_max : float
        Largest temperature change of a coupled step [K] (the RVEs and the solve take the
        temperature of the step's start).
    shape : material point or False, optional
        Carries each cluster's coefficients to its points' densities by its density dependence
        (:class:`fem.fe2.FE2Coupling`; default: ``outside`` in a whole protocol, where the
        points of a cluster drift apart in density over the hold, else none; ``False``: none).

    Returns
    -------
    xarray.Dataset
        The die Dataset of :func:`fem.output.to_dataset` plus the FE^2 diagnostics
        (:func:`fem.fe2.coupling_dataset`; ``rve_coupled`` 0 outside the window) and attrs
        ``fe2_*``.
    """
    opts = dict(
        n_clusters=n_clusters,
        strain_step=strain_step,
        dt_max=dt_max,
        iterations=iterations,
        tolerance=tolerance,
        table=table,
        trusted_density=trusted_density,
        dT_max=dT_max,
    )
    t_on, t_off = _check_inputs(spec, schedule, config, presinter, outside, opts)
    if outside is not None and initial is not None:
        raise FE2Error(
            "initial is the start of a window-only run; a whole protocol (outside given) starts "
            "every cluster's RVE from loaded_state"
        )
    with warnings.catch_warnings():
        if outside is not None:
            # the outside table's clamped points are counted, not warned about one by one
            warnings.simplefilter("ignore", TableExtrapolationWarning)
            if hasattr(outside, "extrapolated"):
                outside.extrapolated = 0
        micro = RVEClusters(spec, client, retries, fault_path)
        wall0 = _time.perf_counter()
        saved = read_checkpoint(checkpoint_dir) if (resume and checkpoint_dir) else None
        rho_fill, out_cfg, pre, start = _fill(
            spec, schedule, config, micro, outside, saved, initial, presinter, t_on
        )
        model = coupled_model(schedule, config, rho_fill, _provenance(spec, presinter, **opts))
        shape = (outside if shape is None else shape) or None
        coupling = _coupling(model, micro, schedule, (t_on, t_off), max_steps, shape, **opts)
        if saved is not None:
            st, diag = _restored(saved, model)
        elif outside is None:
            st, diag = coupling.start(*start, n_clusters), []
        else:
            args = (outside, pre, t_on, n_clusters, presinter, schedule, config)
            st, diag = _start_window(coupling, micro, *args), []
        st, diag = _march(coupling, st, diag, checkpoint_dir, rho_fill, progress)
        if outside is not None:
            diag = _join_outside(model, st, diag, outside, schedule, out_cfg, pre, t_off)
        model.wall_time = _time.perf_counter() - wall0
        ds = coupling_dataset(model, diag, st.labels)
        _record_run(ds, micro, coupling, st, diag, rho_fill, (t_on, t_off), dT_max, outside)
        return ds


def _fill(spec, schedule, config, micro, outside, saved, initial, presinter, t_on):
    """The die's fill density of a run and what starts it: ``(rho_fill, out_cfg, pre, start)``.

    A whole protocol (``outside`` given): the fill density of ``outside``'s compaction curve (or
    ``config``'s), ``out_cfg`` the die config with it, ``pre`` the die run on ``outside`` up to
    ``t_on`` (``None`` when the window starts with the schedule). A window-only run: the RVE's
    density after :func:`initial_state` (``start``, the ``(state, operating point)`` it starts
    from; ``initial`` if given), or the checkpoint's when resuming (``saved``)."""
    out_cfg = pre = start = None
    b = np.asarray(schedule.boundaries, float)
    if outside is not None:
        rho_fill = (
            float(outside.fill_density)
            if getattr(outside, "has_compaction", False)
            else config.fill_density
        )
        out_cfg = replace(config, fill_density=rho_fill)
        if t_on > b[0]:
            pre = DieModel(outside, schedule, out_cfg)
            pre.run(t_stop=t_on)
    elif saved is None:
        T0, p0 = float(schedule.temperature(t_on)), float(schedule.pressure(t_on))
        s0, op0 = initial if initial is not None else micro.initial(T0, p0, presinter)
        rho_fill = spec.build(s0).relative_density
        start = (s0, op0)
    else:
        rho_fill = saved[0]["rho_fill"]
    return rho_fill, out_cfg, pre, start


def _coupling(
    model,
    micro,
    schedule,
    window,
    max_steps,
    shape,
    *,
    strain_step,
    dt_max,
    iterations,
    tolerance,
    table,
    trusted_density,
    dT_max,
    **_,
) -> FE2Coupling:
    """The :class:`fem.fe2.FE2Coupling` of a run over ``window = (t_on, t_off)`` [s] (the
    options of :func:`run_fe2`; ``dt_max`` by default a tenth of the window)."""
    t_on, t_off = window
    return FE2Coupling(
        model,
        micro,
        schedule,
        strain_step=strain_step,
        dt_max=float(dt_max) if dt_max is not None else 0.1 * (t_off - t_on),
        iterations=iterations,
        tolerance=tolerance,
        max_steps=max_steps,
        table=table,
        trusted_density=trusted_density,
        dT_max=dT_max,
        t_start=t_on,
        t_stop=t_off,
        shape=shape,
    )


def _join_outside(model, st, diag, outside, schedule, out_cfg, pre, t_off) -> list:
    """A whole protocol after its window: the die run on ``outside`` from ``t_off`` on (when the
    window was run to its end and the schedule goes on), the records of the die runs before and
    after the window joined to the model's. Returns the diagnostics of the whole run (those of the
    die runs outside: :func:`fem.fe2.outside_diagnostics`)."""
    k, nq = len(st.states), int(model.mass_q.size)
    b = np.asarray(schedule.boundaries, float)
    post = None
    if st.t >= t_off * (1 - 1e-12) and t_off < b[-1] * (1 - 1e-12):
        post = DieModel(outside, schedule, out_cfg)
        post.run(t_start=t_off, X0=st.X)
    before = pre.records[:-1] if pre is not None else []  # its last state is the window's first
    after = post.records[1:] if post is not None else []
    model.records = before + model.records + after
    return (
        outside_diagnostics(before, k, nq)
        + diag
        + outside_diagnostics(after, k, nq, int(diag[-1]["catch_ups"]))
    )


def _record_run(ds, micro, coupling, st, diag, rho_fill, window, dT_max, outside):
    """The run's ``fe2_*`` attrs on the result ``ds``: tasks, catch-ups, clusters, steps, fill
    density, window [s], ``dT_max`` [K], the outside and shape materials (and the outside
    table's own attrs and its clamped points)."""
    t_on, t_off = window
    ds.attrs |= {
        "fe2_tasks": int(micro.n_tasks),
        "fe2_rve_catch_ups": int(diag[-1]["catch_ups"]),
        "fe2_n_clusters_used": int(len(st.states)),
        "fe2_steps": int(st.step),
        "fe2_initial_relative_density": float(rho_fill),
        "fe2_window_start_s": float(t_on),
        "fe2_window_end_s": float(t_off),
        "fe2_dT_max_K": float(dT_max),
        "fe2_outside_material": ""
        if outside is None
        else getattr(outside, "name", type(outside).__name__),
        "fe2_shape_material": ""
        if coupling.shape is None
        else getattr(coupling.shape, "name", type(coupling.shape).__name__),
    }
    if outside is not None:
        ds.attrs |= {
            f"fe2_outside_{key}": v for key, v in outside.attrs().items() if key != "material_point"
        }
        ds.attrs["fe2_outside_extrapolated_points"] = int(getattr(outside, "extrapolated", 0))


def outside_table_cases(
    spec: RVESpec,
    pressure: float = 30e6,
    final_density: float = 0.88,
    compaction_pressure: float = 50e6,
    max_strain: float = 0.4,
    n_output: int = 20,
) -> list:
    """The RVE runs (keyword arguments of :func:`homogenization.rve.run_rve_case`) of the table a
    whole-protocol FE^2 run takes outside its window: the packing and scheme of ``spec``; free
    sintering (to 0.70), hydrostatic at 5 and 30 MPa and at ``pressure`` (the fit of ``K`` and
    ``sigma_s`` above the free-sintering run needs two levels at least), closed die at
    ``pressure`` (each to ``final_density``) and a room-temperature closed-die compaction to
    ``compaction_pressure`` (above the process pressure, so that the loading stays on the curve)
    [Pa]."""
    material = dict(spec.material) or None  # the spec's packing: the same key of cached_packing
    common = dict(
        n_particles=int(len(spec.radii)),
        seed=int(spec.seed),
        elastic=spec.elastic,
        material=material,
        inertia_target=float(spec.inertia_target),
        integrator=spec.integrator,
        implicit_tol=float(spec.implicit_tol),
        n_output=int(n_output),
        max_strain=float(max_strain),
    )
    levels = sorted({5e6, 30e6, float(pressure)})
    return (
        [dict(control="free_sintering", final_density=0.70, **common)]
        + [
            dict(control="hydrostatic", pressure=q, final_density=float(final_density), **common)
            for q in levels
        ]
        + [
            dict(
                control="closed_die",
                pressure=float(pressure),
                final_density=float(final_density),
                **common,
            ),
            dict(control="compaction", pressure=float(compaction_pressure), **common),
        ]
    )


def identify_outside_table(spec: RVESpec, client=None, **kw) -> xr.Dataset:
    """The table of :func:`outside_table_cases` (``kw``), its runs as dask tasks on ``client``
    (``None``: here), identified by :func:`homogenization.identify.identify_table`."""
    cases = outside_table_cases(spec, **kw)
    if client is None:
        runs = [rve_case_task(c) for c in cases]
    else:
        runs = client.gather(
            [client.submit(run_pinned, rve_case_task, c, pure=False) for c in cases]
        )
    return identify_table(runs)


def _start_window(coupling, micro, outside, pre, t_on, n_clusters, presinter, schedule, config):
    """The coupling state at ``t_on`` of a whole protocol: the clusters of a pilot solve with the
    outside material's coefficients on the die's state there, each cluster's RVE loaded to its
    density and presintered at its mean axial stress in that solve (:func:`loaded_state`)."""
    model = coupling.model
    X = pre.records[-1]["X"].copy() if pre is not None else model.mesh0.doflocs.copy()
    T, p = float(schedule.temperature(t_on)), float(schedule.pressure(t_on))
    dV = model.point_volumes(X)
    c = outside.viscous_coefficients(np.minimum(model.mass_q / dV, 1.0 - 1e-9), T)
    labels, ev = coupling.pilot_labels(
        t_on, X, (c.shear_viscosity, c.bulk_viscosity, c.sintering_stress), n_clusters, solve=True
    )
    k = int(labels.max()) + 1
    rho_c = [float(np.sum(model.mass_q[labels == j]) / np.sum(dV[labels == j])) for j in range(k)]
    # each RVE's presinter at its cluster's mean axial stress (with wall friction below the punch's)
    p_c = [
        float(-np.sum(ev["sigma"][1][labels == j] * dV[labels == j]) / np.sum(dV[labels == j]))
        for j in range(k)
    ]
    b = np.asarray(schedule.boundaries, float)
    loading = (
        sum(
            float(min(b[i + 1], t_on) - b[i])
            for i, n in enumerate(schedule.names)
            if n in config.compaction_stages and b[i] < t_on
        )
        or 60.0
    )
    got = micro.loaded(
        [(rho, loading, T, max(pc, 1e-3 * p), presinter) for rho, pc in zip(rho_c, p_c)]
    )
    return FE2State(X, t_on, 0, labels, [g[0] for g in got], [g[1] for g in got], np.zeros(k, bool))


def _check_inputs(spec, schedule, config, presinter, outside, opts):
    """Every input of :func:`run_fe2` checked before any work: :class:`FE2Error` naming the first
    bad one. Returns the coupled window ``(t_on, t_off)`` [s]."""
    if not isinstance(spec, RVESpec):
        raise FE2Error(f"spec must be a workflows.fe2.RVESpec, got {type(spec).__name__}")
    if not (np.isfinite(presinter) and presinter >= 0):
        raise FE2Error(f"presinter must be >= 0 s, got {presinter!r}")
    mat = get_material(**spec.material)
    b = np.asarray(schedule.boundaries, float)
    if outside is None:
        check_coupling_options(schedule, config, **opts)
        T0 = float(schedule.temperature(0.0))
        if T0 < mat.T_switch:
            raise FE2Error(
                f"schedule starts at {T0:.2f} K, below the switch temperature {mat.T_switch:.2f} K "
                "of the "
                "viscous contacts: FE^2 needs a sintering state (or give `outside`, the die's "
                "material "
                "outside the sintering window, for a whole protocol)"
            )
        return float(b[0]), float(b[-1])
    if not hasattr(outside, "viscous_coefficients") or not hasattr(outside, "compaction_tangent"):
        raise FE2Error(
            f"outside must be a material point (e.g. a homogenization.table.TableMaterial), got "
            f"{type(outside).__name__}"
        )
    t_on, t_off = sintering_window(schedule, mat.T_switch)
    check_coupling_options(schedule, config, window=(t_on, t_off), **opts)
    comp = [
        n for n, t0 in zip(schedule.names, b[:-1]) if n in config.compaction_stages and t0 < t_on
    ]
    if comp and not getattr(outside, "has_compaction", True):
        raise FE2Error(
            f"outside has no compaction curve, and the schedule's stages {comp} are compaction "
            "stages "
            "of the die model: give a table identified with a 'compaction' RVE run"
        )
    if not presinter > 0:
        raise FE2Error(
            f"presinter must be > 0 s (the operating point of the first step), got {presinter!r}"
        )
    return t_on, t_off


def _provenance(
    spec, presinter, *, n_clusters, strain_step, iterations, tolerance, table, **_
) -> dict:
    """The attrs the coupled model's material reports (``material_point``, ``fe2_*``)."""
    attrs = {
        "material_point": "fe2" if table is None else "fe2_adaptive",
        "fe2_n_clusters": int(n_clusters),
        "fe2_n_particles": int(len(spec.radii)),
        "fe2_seed": int(spec.seed),
        "fe2_presinter_s": float(presinter),
        "fe2_strain_step": float(strain_step),
        "fe2_probe_strain": float(spec.probe_strain),
        "fe2_integrator": spec.integrator,
        "fe2_implicit_tol": float(spec.implicit_tol),
        "fe2_max_iterations": int(iterations),
        "fe2_tolerance": float(tolerance),
    }
    if table is not None:
        attrs |= {f"fe2_{k}": v for k, v in table.attrs().items() if k != "material_point"}
    return attrs


def _restored(saved, model):
    """The coupling state and diagnostics of a checkpoint; the model gets its records back."""
    fe, states, records, diag = saved
    model.records = list(records)
    catch_ups = int(diag[-1]["catch_ups"]) if diag else 0
    return FE2State(
        fe["X"], fe["t"], fe["step"], fe["labels"], states, fe["ops"], fe["idle"], catch_ups
    ), diag


def _march(coupling: FE2Coupling, st: FE2State, diag: list, checkpoint_dir, rho_fill, progress):
    """Step to the end of the schedule (or ``max_steps``), a checkpoint after every step.
    Returns the last state and the diagnostics of every recorded step."""
    bar = tqdm(
        total=coupling.t_end - coupling.t_begin,
        desc=f"FE2 k={len(st.states)}",
        disable=not progress,
        leave=False,
    )
    while True:
        new, d = coupling.step(st)
        diag.append(d)
        if new is None:
            break
        bar.update(new.t - st.t)
        st = new
        if checkpoint_dir:
            fe = {
                "X": st.X,
                "t": st.t,
                "step": st.step,
                "labels": st.labels,
                "ops": list(st.ops),
                "idle": st.idle.copy(),
                "rho_fill": rho_fill,
            }
            write_checkpoint(checkpoint_dir, st.step, fe, st.states, coupling.model.records, diag)
    bar.close()
    return st, diag


# -- the workflow (``multisinter fe2 WORKFLOW.toml -o DIR``) ------------------------------------
FE2_RESULT = "fe2.nc"  # DIR/fe2.nc
CHECKPOINT = (
    "checkpoint"  # DIR/checkpoint/ (manifest.json, the last step's FE state and RVE states)
)
CHECKPOINT_TAG = "workflow.json"  # in DIR/checkpoint/: the inputs the checkpoint belongs to


# DIR/density_vs_time.png: mean density, cells' range, Table 2 where it applies
FE2_PLOT = "density_vs_time.png"


def _plot_result(ds, path, log):
    """The mean relative density of an FE^2 result against process time, the cells' range, the
    stages, the coupled window's edges (a whole protocol) and the paper's measured points where
    they apply (a plotting failure is logged: the result is already written)."""
    try:
        try:
            measured = ds.sinter.compare_measured()
        except (
            KeyError,
            ValueError,
        ):  # no heating and hold stage, or a pressure the paper did not measure
            measured = None
        window = None
        if ds.attrs.get("fe2_outside_material"):  # a whole protocol: mark the window of live RVEs
            window = (
                float(ds.attrs["fe2_window_start_s"]),
                float(ds.attrs["fe2_window_end_s"]),
                "RVEs coupled (T >= T_switch)",
            )
        plot_density_history(
            ds, path, comparison=measured, label="FE$^2$, mean relative density", window=window
        )
        log.info("plot: %s", path)
    except Exception as exc:  # noqa: BLE001
        log.warning("the plot %s was not written: %s", path, exc)


# DIR/outside_table.nc: the identified outside table of fe2.protocol = "full"
OUTSIDE_TABLE = "outside_table.nc"


def _outside_table(wf, spec, client, out, sched, resume):
    """The outside table of a ``fe2.protocol = "full"`` workflow: ``fe2.table`` read (relative to
    the workflow file), or identified from the clusters' RVE (:func:`identify_outside_table`, its
    runs on ``client``) and written to ``out/OUTSIDE_TABLE`` (read back when resuming)."""
    log = get_logger("fe2")
    src = wf.section("fe2").get("table", "identify")
    if src == "identify":
        path = Path(out) / OUTSIDE_TABLE
        if resume and path.is_file():
            ds = xr.load_dataset(path)
            log.info("outside table: %s (identified by the interrupted run)", path)
        else:
            t0 = _time.perf_counter()
            ds = identify_outside_table(
                spec,
                client,
                pressure=float(np.max([s.p_end for s in sched.stages])),
                final_density=float(wf.section("fe2").get("table_final_density", 0.88)),
            )
            write_atomic(path, ds.to_netcdf)
            log.info(
                "outside table identified from the clusters' RVE in %.1f s: %s",
                _time.perf_counter() - t0,
                path,
            )
    else:
        path = Path(src).expanduser()
        if not path.is_absolute() and wf.path is not None:
            path = Path(wf.path).parent / path
        try:
            ds = xr.load_dataset(path)
        except (OSError, ValueError) as exc:
            raise SceneError(
                f"fe2.table: cannot read the constitutive table {path}: {exc}",
                path=wf.path,
                key="fe2.table",
                value=src,
            ) from None
        log.info("outside table: %s", path)
    try:
        return TableMaterial(ds, extrapolation="olevsky")
    except (KeyError, ValueError) as exc:
        raise SceneError(
            f"fe2.table: {path} is not a constitutive table: {exc}",
            path=wf.path,
            key="fe2.table",
            value=src,
        ) from None


class FE2Incomplete(RuntimeError):
    """The run stopped before the end of its schedule (``fe2.max_steps``); its checkpoint is
    kept."""


def fe2_fingerprint(wf) -> dict:
    """The inputs that decide an FE^2 run's numbers.

    Parameters
    ----------
    wf : workflows.workflow.Workflow
        A validated ``kind = "fe2"`` workflow.

    Returns
    -------
    dict
        Its configuration without [cluster] (where the tasks run), ``fe2.max_steps`` (how far it
        goes) and the run's name and description.
    """
    cfg = json.loads(canonical_json(wf.config))
    cfg.pop("cluster", None)
    cfg.get("fe2", {}).pop("max_steps", None)
    for k in ("name", "description"):
        cfg.get("workflow", {}).pop(k, None)
    return cfg


def check_fe2_checkpoint(wf, out, resume: bool):
    """Check the checkpoint folder before any work.

    Parameters
    ----------
    wf : workflows.workflow.Workflow
        The workflow to run.
    out : str or pathlib.Path
        The output folder.
    resume : bool
        ``True``: ``out/checkpoint`` must hold the checkpoint of a run of the same inputs
        (:func:`fe2_fingerprint`); ``False``: it must hold none (a run that was interrupted).

    Returns
    -------
    pathlib.Path
        The checkpoint folder. A problem is a :class:`workflows.errors.SceneError`.
    """
    ck = Path(out) / CHECKPOINT
    man = ck / "manifest.json"
    if resume:
        if not man.is_file():
            raise SceneError(
                f"--resume: there is no checkpoint {ck} to continue from (start the run without "
                "--resume)"
            )
        tag = ck / CHECKPOINT_TAG
        if tag.is_file():
            try:
                written = json.loads(tag.read_text())
            except (OSError, ValueError):
                written = None
            now = fe2_fingerprint(wf)
            if written is not None and written != now:
                diff = sorted(
                    f"{s}.{k}"
                    for s in set(written) | set(now)
                    for k in set(written.get(s, {})) | set(now.get(s, {}))
                    if written.get(s, {}).get(k) != now.get(s, {}).get(k)
                )
                raise SceneError(
                    f"--resume: the checkpoint {ck} was written for other inputs (differs in "
                    f"{', '.join(diff[:5]) or 'its sections'}); resume with the same workflow and "
                    "--set (fe2.max_steps and [cluster] may change), or remove it to start afresh",
                    path=wf.path,
                )
    elif man.exists():
        raise SceneError(
            f"-o {out}: holds the checkpoint of an FE^2 run that did not finish ({ck}): give "
            "--resume "
            "to continue from it, or remove it to start afresh",
            path=wf.path,
        )
    return ck


def run_fe2_workflow(
    wf,
    out,
    client=None,
    scheduler=None,
    n_workers=None,
    retries=None,
    resume: bool = False,
    progress: bool = True,
) -> xr.Dataset:
    """Run a ``kind = "fe2"`` workflow into a folder.

    :func:`run_fe2` of its [fe2], [protocol] (the hold, or the whole schedule with
    ``fe2.protocol = "full"``: :meth:`workflows.workflow.Workflow.fe2_schedule`; then the outside
    table of ``fe2.table``, by default identified into ``out/outside_table.nc``), [material] and
    [fem]; checkpoints in
    ``out/checkpoint/`` after every step, the result in ``out/fe2.nc`` (atomic; the checkpoint
    is removed then), the log in ``out/run.log``.

    Parameters
    ----------
    wf : workflows.workflow.Workflow
        The validated workflow.
    out : str or pathlib.Path
        The output folder.
    client : distributed.Client or False, optional
        Where the tasks run (``False``: in this process).
    scheduler : str, optional
        Without ``client``: the address of a dask scheduler (else [cluster]).
    n_workers : int, optional
        Without ``client`` and scheduler: workers of a local cluster (else [cluster], else
        ``min(cores, n_clusters)``; one worker runs the tasks in this process).
    retries : int, optional
        dask retries of a lost task (default: the workflow's).
    resume : bool
        Continue from the checkpoint (the same numbers as a run that was not interrupted).
    progress : bool
        Show a progress bar.

    Returns
    -------
    xarray.Dataset
        The result written to ``out/fe2.nc``. A run that reaches ``fe2.max_steps`` before the
        end of the schedule raises :class:`FE2Incomplete` (its checkpoint kept).
    """
    if wf.kind != "fe2":
        raise SceneError(
            f"workflow.kind is {wf.kind!r}; an FE^2 run is a kind = 'fe2' workflow",
            path=wf.path,
            key="workflow.kind",
            value=wf.kind,
        )
    out = Path(out)
    ck = check_fe2_checkpoint(wf, out, resume)
    spec_kw, run_kw = wf.fe2_options()
    sched = wf.fe2_schedule()
    cfg = DieConfig(
        **{k: (tuple(v) if isinstance(v, list) else v) for k, v in wf.fem_config().items()}
    )
    cl = wf.section("cluster")
    address = scheduler or cl.get("scheduler")
    workers = (
        n_workers or cl.get("n_workers") or min(available_cores(), int(run_kw.get("n_clusters", 1)))
    )
    retries = wf.retries if retries is None else retries
    log = get_logger("fe2")
    _prepare(out, wf)
    with run_log(out):
        log.info(
            "FE^2 workflow %r into %s (%s)",
            wf.name,
            out,
            "resumed from its checkpoint" if resume else "started",
        )
        ck.mkdir(parents=True, exist_ok=True)
        write_atomic(ck / CHECKPOINT_TAG, lambda tmp: write_json(fe2_fingerprint(wf), tmp))
        spec = RVESpec.from_packing(**spec_kw)

        def go(c):
            kw = dict(run_kw)
            if wf.fe2_protocol == "full":
                kw["outside"] = _outside_table(wf, spec, c, out, sched, resume)
            return run_fe2(
                spec,
                sched,
                cfg,
                client=c,
                retries=retries,
                checkpoint_dir=str(ck),
                resume=resume,
                progress=progress,
                **kw,
            )

        try:
            if client is not None:
                ds = go(client or None)
            elif address is None and workers == 1:
                log.info("the RVE tasks run in this process (one worker)")
                ds = go(None)
            else:
                with dask_client(address, None if address else workers) as c:
                    ds = go(c)
        except BaseException:
            if (ck / "manifest.json").is_file():
                log.warning(
                    "the run stopped; its checkpoint %s is kept (--resume continues from it)", ck
                )
            raise
        t_end = float(sched.duration)
        t = float(ds["time"].values[-1])
        if t < t_end * (1 - 1e-9):
            msg = (
                f"fe2.max_steps = {run_kw.get('max_steps', 10_000)} steps reached at t = {t:.6g} s "
                "of the "
                f"{t_end:g} s {'schedule' if wf.fe2_protocol == 'full' else 'hold'}; the "
                f"checkpoint {ck} is kept: run again with --resume (and a larger "
                "fe2.max_steps) to continue"
            )
            log.error(msg)
            raise FE2Incomplete(msg)
        ds.attrs.update({"workflow": wf.name, "workflow_file": str(wf.path) if wf.path else ""})
        write_atomic(out / FE2_RESULT, ds.to_netcdf)
        shutil.rmtree(ck)
        _plot_result(ds, out / FE2_PLOT, log)
        log.info(
            "FE^2: %s (mean relative density %.4f at the end, %d coupled steps)",
            out / FE2_RESULT,
            float(ds["mean_relative_density"].values[-1]),
            int(ds.attrs["fe2_steps"]),
        )
    return ds
