"""The multiscale hot-pressing pipeline (``multisinter multiscale WORKFLOW.toml -o DIR``).

Stages, each a pure function of its inputs whose result is stored under its key in ``DIR``
(:mod:`workflows.store`), so a second run, or a run restarted after an interruption, recomputes
only what is missing:

1. **RVE sweep** (``homogenization.material = "table"``): the cases of
   ``homogenization.identify.default_cases(**[homogenization])`` -- the states the process passes
   through -- run as dask tasks ``homogenization.rve.run_rve_case(**case)`` (``DIR/tasks/rve``).
2. **Identification**: ``homogenization.identify.identify_table(runs,
   **[homogenization.identify])``,
   the constitutive table (coords ``relative_density``, ``temperature``), keyed by the keys of its
   runs and the ``D_eff`` parameters it is scaled with in temperature (those of the runs'
   material). With ``material = "olevsky"`` the closed-form Olevsky law is tabulated instead on a
   grid
   (:func:`homogenization.olevsky.olevsky_table`), so the report shows the same curves either way.
   Copied to
   ``output.table`` (default ``DIR/constitutive_table.nc``).
3. **FE die model**: ``fem.run_die(material, schedule, fem.DieConfig(**[fem]))`` with the material
   ``homogenization.table.TableMaterial(table)`` or ``OlevskyMaterial``; the dataset goes to
   ``DIR/fem/die.nc``, the VTU series to ``DIR/fem/vtu/die.pvd`` and ``DIR/fem/die.xdmf``. With the
   Olevsky material the frictionless closed-die ODE
   (:func:`homogenization.olevsky.olevsky_closed_die`) is
   stored beside it as a reference curve. With the table, the FE fill is the table's
   ``fill_density`` unless ``[fem] fill_density`` is given; ``homogenization.extrapolation``
   (``"error"`` | ``"clamp"``) decides what happens outside the table, clamped evaluations are
   counted (``die.nc`` attr ``table_extrapolated_points``) and ``manifest["table_coverage"]``
   (:func:`homogenization.table.table_coverage`) says how far the FE densities went against the
   table's range.
4. **Report** (:func:`workflows.report.make_report`): ``DIR/report/index.md`` and its PNGs.

**Comparison chain** (``[comparison_material]``, into ``DIR/comparison/``): stages 1-3 again with
that material, or, with ``homogenization.comparison = "rescale"`` (the default) and a comparison
material that differs from ``[material]`` only in the parameters of ``D_eff`` (``dH_gb``,
``D0_gb``, ``gb_width``, ``atomic_volume``), stages 1-2 replaced by
``homogenization.identify.rescale_table(main table, comparison material)``: its RVE runs would be
the main chain's in rescaled time (the argument is in that docstring; the measured difference in
``benchmarks/results/comparison_rescale.md``), so the ten RVE runs are not run a second time.
The rescaled table is stored under the key of (the main table's key, the comparison material);
:func:`comparison_table_mode` decides and says why, ``manifest["comparison_table"]`` records
``"rescaled"`` or ``"identified"``. ``homogenization.comparison = "run"``: its own RVE runs always.

``DIR/manifest.json`` names the products; ``DIR/workflow.toml`` is a copy of the workflow file
and ``DIR/workflow.json`` its validated content; ``DIR/run.log`` the log of every run in the folder
(:func:`workflows.logs.run_log`: the stages, every failed task with its traceback, dask's warnings).

Every stored result carries the model version in its key (:mod:`workflows.store`): a result of
another model version is stale and recomputed, never reused; ``manifest["stale"]`` counts, per
kind, the stale results this run replaced, and the report says so.
"""

from __future__ import annotations

import contextlib
import json
import logging
import shutil
import time
import warnings
from pathlib import Path

import xarray as xr

from multisinter import fem
from multisinter.dem.atomic import write_atomic
from multisinter.homogenization.identify import (
    DIFFUSION_FIELDS,
    as_material,
    default_cases,
    identify_table,
    relative_cost,
    rescalable,
    rescale_table,
)
from multisinter.homogenization.olevsky import olevsky_from_params, olevsky_table
from multisinter.homogenization.rve import compile_sintering_kernels, packing_source
from multisinter.homogenization.table import (
    TableExtrapolationWarning,
    TableMaterial,
    table_coverage,
)

from .errors import SceneError
from .logs import SUMMARY, get_logger, run_log
from .outputs import check_writable
from .store import Store, _write_json_atomic, canonical_json, model_version, task_key
from .sweep import SweepResult, dask_client, run_sweep
from .tasks import olevsky_closed_die_task
from .workflow import Workflow, load_workflow

__all__ = [
    "PipelineError",
    "run_multiscale",
    "run_workflow_sweep",
    "stored",
    "rve_cases",
    "comparison_table_mode",
]


log = get_logger("pipeline")


class PipelineError(RuntimeError):
    """A stage of the pipeline could not finish (its message says which and where the errors
    are)."""


def stored(store: Store, kind: str, name: str, params: dict, compute, extra_attrs=None, stale=None):
    """The result of the step ``name(params)``, computed at most once per model version.

    Parameters
    ----------
    store : workflows.store.Store
        The run folder's store.
    kind : str
        The store's sub-folder (``rve``, ``table``, ``fem``, ``reference``).
    name : str
        The step's name (enters the key with ``params``).
    params : dict
        JSON data: the step's inputs.
    compute : callable
        ``compute() -> xarray.Dataset``, called when no valid stored result exists.
    extra_attrs : dict, optional
        Attributes stored with a new result.
    stale : dict, optional
        ``stale[kind]`` counts the stale results (another model version) of the same step that a
        new result replaced (they are deleted once it is written).

    Returns
    -------
    (xarray.Dataset, str, bool)
        ``(dataset, key, was_cached)``.
    """
    key = task_key(name, params)
    status = store.status(kind, key)
    if status == "valid":
        return store.load(kind, key), key, True
    if status != "missing":
        store.path(kind, key).unlink()
    old = store.stale(kind).get((name, canonical_json(params)), [])
    if old:
        log.info(
            "%s: the stored result of %s is stale (another model version): recomputing", kind, name
        )
    ds = compute()
    store.write(kind, key, ds, name, params, extra_attrs)
    for q in old:
        q.unlink(missing_ok=True)
    if stale is not None and old:
        stale[kind] = stale.get(kind, 0) + 1
    return store.load(kind, key), key, False


def rve_cases(wf: Workflow) -> list[dict]:
    """The RVE cases of the identification: ``default_cases(**[homogenization] options)``."""
    opts = wf.case_options()
    over = {k: v for k, v in wf.section("material").items() if k != "preset"}
    if over and "material" not in opts:
        opts["material"] = over  # [material] overrides reach the RVE runs
    return [dict(c) for c in default_cases(**opts)]


def _packing_of(case: dict):
    """The packing an RVE case starts from (``homogenization.rve.cached_packing``'s inputs)."""
    return (
        case.get("n_particles", 300),
        case.get("seed", 0),
        case.get("jamming_pressure", 0.1e6),
        case.get("elastic", "hertz"),
        canonical_json(case.get("material") or {}),
        case.get("packing", "library"),
    )


def _rve_priority(case: dict) -> int:
    """The slowest RVE runs first (:func:`homogenization.identify.relative_cost`: free sintering,
    then the closed dies, ...), so that on a few workers the sweep does not end with one of them
    running alone."""
    return int(round(1e9 * relative_cost(case)))


def _client(wf: Workflow, scheduler, n_workers, verbose=True):
    """The workflow's dask client (:func:`workflows.sweep.dask_client`): ``scheduler`` and
    ``n_workers`` if given, else those of [cluster]."""
    cl = wf.section("cluster")
    return dask_client(
        scheduler or cl.get("scheduler"), n_workers or cl.get("n_workers"), verbose=verbose
    )


def _say(msg, quiet, summary=False):
    """A status line: INFO (DEBUG with ``quiet``) on the ``multisinter.pipeline`` logger;
    ``summary``: a line the command line prints itself (:data:`workflows.logs.SUMMARY`)."""
    log.log(
        logging.DEBUG if quiet else logging.INFO, msg, extra={SUMMARY: True} if summary else None
    )


def run_workflow_sweep(
    wf: Workflow,
    out,
    client=None,
    scheduler=None,
    n_workers=None,
    retries=None,
    progress=True,
    quiet=False,
) -> SweepResult:
    """The sweep of a workflow, logged to ``out/run.log``.

    Parameters
    ----------
    wf : workflows.workflow.Workflow
        A ``kind = "sweep"`` workflow (its [sweep] grid) or a multiscale one with
        ``homogenization.material = "table"`` (its RVE cases; the cases of one packing seed
        prefer one worker, which then generates that packing once).
    out : str or pathlib.Path
        The run folder.
    client : distributed.Client or False, optional
        ``None`` starts a cluster (``scheduler`` / ``n_workers`` / ``[cluster]``); ``False`` runs
        the tasks one after the other in this process (no dask; the tests use it).
    scheduler, n_workers, retries
        Where and how (``retries``: re-executions of a failed task; default the workflow's).
    progress, quiet : bool
        A progress bar; status lines at DEBUG instead of INFO.

    Returns
    -------
    workflows.sweep.SweepResult
    """
    with run_log(out):
        return _workflow_sweep(wf, out, client, scheduler, n_workers, retries, progress, quiet)


def _workflow_sweep(wf, out, client, scheduler, n_workers, retries, progress, quiet) -> SweepResult:
    store = Store(out)
    retries = wf.retries if retries is None else retries
    group = priority = warmup = None
    if wf.kind == "sweep":
        task, params, kind = wf.section("sweep")["task"], wf.sweep_params(), None
    elif wf.material_kind == "table":
        task, params, kind = "rve_case", rve_cases(wf), "rve"
        # a packing to generate is generated once per worker when its cases share one; the
        # library's need no placement (dask balances the runs itself)
        if any(packing_source(*_packing_of(c)) == "generated" for c in params):
            group = _packing_of
        priority = _rve_priority
        warmup = compile_sintering_kernels
    else:
        raise SceneError(
            "homogenization.material is 'olevsky': this multiscale workflow has no RVE sweep "
            "(set homogenization.material = 'table')",
            path=wf.path,
            key="homogenization.material",
        )
    if client is None:
        with _client(wf, scheduler, n_workers, verbose=not quiet) as c:
            res = run_sweep(
                task,
                params,
                store,
                kind=kind,
                client=c,
                retries=retries,
                progress=progress,
                group=group,
                priority=priority,
                warmup=warmup,
            )
    else:
        res = run_sweep(
            task,
            params,
            store,
            kind=kind,
            client=client or None,
            retries=retries,
            progress=progress,
            group=group,
            priority=priority,
            warmup=warmup,
        )
    _say(res.summary(), quiet, summary=True)
    if res.failed:
        log.warning(
            "%d failed tasks recorded under %s", len(res.failed), store.root / "errors" / res.kind
        )
    return res


def _prepare(out: Path, wf: Workflow):
    out.mkdir(parents=True, exist_ok=True)
    if wf.text is not None:
        write_atomic(out / "workflow.toml", lambda tmp: Path(tmp).write_text(wf.text))
    _write_json_atomic(out / "workflow.json", json.loads(canonical_json(wf.config)))


COMPARISON = "comparison"  # sub-folder of the comparison chain ([comparison_material])


def comparison_table_mode(wf: Workflow, cmp_wf: Workflow) -> tuple[str, str]:
    """How the comparison chain gets its constitutive table: ``("rescale", why)`` -- the main
    table through :func:`homogenization.identify.rescale_table` -- when
    ``homogenization.comparison``
    is ``"rescale"`` (the default), the workflow is on the table path and the comparison material
    differs from [material] only in the ``D_eff`` parameters
    (:data:`homogenization.identify.DIFFUSION_FIELDS`); else ``("run", why)``: the chain runs its
    own RVE sweep (or, on the Olevsky path, tabulates the Olevsky law of its material)."""
    if wf.material_kind != "table":
        return (
            "run",
            "homogenization.material = 'olevsky': the closed-form law of the comparison material",
        )
    asked = wf.section("homogenization").get("comparison", "rescale")
    if asked == "run":
        return "run", "homogenization.comparison = 'run': its own RVE runs"
    other = rescalable(wf.section("material"), cmp_wf.section("material"))
    if other:
        return "run", (
            "its own RVE runs: the comparison material differs from [material] in "
            f"{', '.join(other)}, "
            f"not only in the D_eff parameters ({', '.join(DIFFUSION_FIELDS)})"
        )
    a, b = as_material(wf.section("material")), as_material(cmp_wf.section("material"))
    diff = [f for f in DIFFUSION_FIELDS if getattr(a, f) != getattr(b, f)]
    return "rescale", (
        "the main table rescaled by the D_eff ratio (homogenization.identify.rescale_table): the "
        f"comparison material differs from [material] only in {', '.join(diff) or 'nothing'}"
    )


def run_multiscale(
    source,
    out,
    overrides=None,
    client=None,
    scheduler=None,
    n_workers=None,
    retries=None,
    progress=True,
    report=True,
    quiet=False,
) -> dict:
    """Run the whole pipeline (module docstring) into a folder.

    Parameters
    ----------
    source : str, pathlib.Path or workflows.workflow.Workflow
        The workflow file (or the loaded workflow), ``kind = "multiscale"``.
    out : str or pathlib.Path
        The run folder.
    overrides : dict, optional
        ``--set`` overrides of the workflow file.
    client, scheduler, n_workers, retries, progress, quiet
        As :func:`run_workflow_sweep`.
    report : bool
        Also write the report (:func:`workflows.report.make_report`).

    Returns
    -------
    dict
        The manifest: product name -> path relative to ``out``, plus ``stages`` (what was computed
        or reused), ``stale``, ``table_coverage`` (table material), ``wall_s`` [s].
    """
    t0 = time.perf_counter()
    wf = source if isinstance(source, Workflow) else load_workflow(source, overrides)
    if wf.kind != "multiscale":
        raise SceneError(
            f"workflow.kind is {wf.kind!r}; 'multisinter multiscale' runs kind = 'multiscale' "
            "(use 'multisinter sweep' for a sweep)",
            path=wf.path,
            key="workflow.kind",
        )
    out = Path(out)
    paths = wf.output_paths(out)
    # every place written is checked before any work starts (nothing is created by the checks)
    check_writable(out, "output folder", folder=True, path=wf.path)
    for k, p in paths.items():
        check_writable(p, f"output.{k}", folder=k != "table", create=True, path=wf.path)
    _prepare(out, wf)
    with run_log(out):
        log.info("multiscale workflow %r (model %s) into %s", wf.name, model_version(), out)
        try:
            cmp_wf = wf.comparison()
            mode, why = comparison_table_mode(wf, cmp_wf) if cmp_wf is not None else (None, None)
            # the run's own local cluster lives through every stage when the table path needs one:
            # the RVE sweep, then the comparison chain's FE run on a worker beside the main chain's
            own = (
                client is None
                and wf.material_kind == "table"
                and not (scheduler or wf.section("cluster").get("scheduler"))
            )
            with (
                _client(wf, None, n_workers, verbose=not quiet)
                if own
                else contextlib.nullcontext(client)
            ) as c:
                return _chains(
                    wf,
                    cmp_wf,
                    mode,
                    why,
                    out,
                    paths,
                    c,
                    own,
                    scheduler,
                    n_workers,
                    retries,
                    progress,
                    report,
                    quiet,
                    t0,
                )
        except Exception as e:
            # the command line reports it itself (SUMMARY): on the console once, in run.log in full
            log.error(
                "the run stopped: %s: %s",
                type(e).__name__,
                e,
                exc_info=not isinstance(e, PipelineError),
                extra={SUMMARY: True},
            )
            raise


def _chains(
    wf,
    cmp_wf,
    mode,
    why,
    out,
    paths,
    client,
    own,
    scheduler,
    n_workers,
    retries,
    progress,
    report,
    quiet,
    t0,
) -> dict:
    """The main chain and the comparison chain of :func:`run_multiscale` (``own``: ``client`` is
    this run's local cluster, which may run the comparison chain's FE model)."""
    sub = out / COMPARISON
    pre = {}  # the comparison chain's rescaled table and FE future, prepared beside the main chain

    def after_table(table, tkey):
        if not (own and cmp_wf is not None and mode == "rescale"):
            return
        _prepare(sub, cmp_wf)
        cstore, pre_stale = Store(sub), {}
        done = _rescaled(cmp_wf, cstore, {"table": table, "key": tkey}, pre_stale)
        pre["rescale"] = {"table": table, "key": tkey, "done": done + (pre_stale,)}
        material, mat_params, fem_cfg = table_material(
            cmp_wf, done[0], done[1], cmp_wf.fem_config()
        )
        pre["future"] = submit_fe(
            client, cmp_wf, cstore, cmp_wf.output_paths(sub)["fem"], material, mat_params, fem_cfg
        )
        if pre["future"] is not None:
            _say(
                "comparison chain: its FE model started on a dask worker, beside the main chain's",
                quiet,
            )

    man = _stages(
        wf,
        out,
        paths,
        client,
        scheduler,
        n_workers,
        retries,
        progress,
        report and cmp_wf is None,
        quiet,
        t0,
        after_table=after_table,
    )
    if cmp_wf is None:
        return man
    # the same chain with the comparison material, into out/comparison (its own store)
    _say(f"comparison chain with [comparison_material] into {sub}; its table: {why}", quiet)
    _prepare(sub, cmp_wf)
    man["material_params"] = {
        "main": wf.section("material"),
        "comparison": cmp_wf.section("material"),
    }
    man["comparison_table"] = (
        "rescaled"
        if mode == "rescale"
        else "identified"
        if wf.material_kind == "table"
        else "olevsky"
    )
    man["comparison_table_reason"] = why
    rescale = pre.get("rescale") or (
        {"table": Store(out).load("table", man["table_key"]), "key": man["table_key"]}
        if mode == "rescale"
        else None
    )
    try:
        cm = _stages(
            cmp_wf,
            sub,
            cmp_wf.output_paths(sub),
            client,
            scheduler,
            n_workers,
            retries,
            progress,
            False,
            quiet,
            time.perf_counter(),
            rescale=rescale,
            fe_future=pre.get("future"),
        )
    except PipelineError as e:
        # the main chain's results stand; the comparison's failure is recorded and reported
        log.warning("the comparison chain did not finish: %s", e)
        man["comparison_error"] = str(e)
    else:
        man["comparison"] = f"{COMPARISON}/{cm['fem']}"
        man["comparison_stages"] = cm["stages"]
        if "diffusivity_ratio" in cm:
            man["comparison_diffusivity_ratio"] = cm["diffusivity_ratio"]
    man["wall_s"] = round(time.perf_counter() - t0, 2)
    _write_json_atomic(out / "manifest.json", man)
    if report:
        index = _make_report(out, paths["report"])
        man["report"] = str(Path(index).resolve().relative_to(out.resolve()))
        _write_json_atomic(out / "manifest.json", man)
        _say(f"report: {index}", quiet)
    return man


def olevsky_material(wf: Workflow):
    """The FE material of ``homogenization.material = "olevsky"`` and its parameters (the key of the
    FE
    result): ``(OlevskyMaterial, params)``."""
    op = wf.olevsky_params()
    return olevsky_from_params(op, wf.section("material")), {
        "kind": "olevsky",
        "params": op,
        "material": wf.section("material"),
    }


def table_material(wf: Workflow, table: xr.Dataset, tkey: str, fem_cfg: dict):
    """The FE material of a constitutive table (its store key ``tkey``), with the workflow's
    ``homogenization.extrapolation``: ``(TableMaterial, params, fem_cfg)``; the FE fill is the
    table's
    ``fill_density`` unless ``[fem] fill_density`` is given."""
    extrap = wf.section("homogenization").get("extrapolation", "error")
    material = TableMaterial(table, extrapolation=extrap)
    mat_params = {"kind": "table", "table": tkey, "extrapolation": extrap}
    if "fill_density" not in fem_cfg and getattr(material, "has_compaction", False):
        # the FE fill starts where the RVE compaction curve starts (the RVE's jammed packing)
        fem_cfg = {**fem_cfg, "fill_density": float(material.fill_density)}
    return material, mat_params, fem_cfg


def run_die_task(material, schedule, kw: dict, last_good_path: str, mat_kind: str) -> xr.Dataset:
    """``fem.run_die`` of stage 3 (in this process or on a dask worker): the table material's
    clamped evaluations counted (``attrs["table_extrapolated_points"]``) instead of one warning
    each; a failed FE run is a :class:`PipelineError`."""
    counted = hasattr(material, "extrapolated")
    if counted:
        material.extrapolated = 0
    try:
        with warnings.catch_warnings():
            if counted:  # one warning per clamped call would flood the console: counted instead
                warnings.simplefilter("ignore", TableExtrapolationWarning)
            ds = fem.run_die(material, schedule, fem.DieConfig(**kw, last_good_path=last_good_path))
    except fem.FEMError as e:
        raise PipelineError(f"FE die model ({mat_kind} material) failed: {e}") from e
    except ValueError as e:
        if "outside the table" not in str(e):
            raise
        raise PipelineError(
            f"FE die model left the constitutive table: {e} (homogenization.extrapolation = "
            "'error'; extend the table, e.g. a higher homogenization.final_density, or set "
            "homogenization.extrapolation = 'clamp')"
        ) from e
    if counted:
        ds.attrs["table_extrapolated_points"] = int(material.extrapolated)
    return ds


def _fe_inputs(wf: Workflow, mat_params: dict, fem_cfg: dict):
    """``(schedule, run_die_task keywords, store params)`` of stage 3."""
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in fem_cfg.items()}
    params = {"material": mat_params, "protocol": wf.section("protocol"), "fem": fem_cfg}
    return wf.schedule(), kw, params


def fe_stage(
    wf: Workflow,
    store: Store,
    fem_dir: Path,
    material,
    mat_params: dict,
    fem_cfg: dict,
    stale=None,
    quiet=False,
    future=None,
):
    """Stage 3: ``fem.run_die(material, schedule, fem.DieConfig(**fem_cfg))`` of the workflow's
    schedule (:func:`run_die_task`), stored under its key (``mat_params``, [protocol], ``fem_cfg``)
    in ``store``, so that the same inputs give the stored result. ``future``: that run already
    submitted to dask (:func:`submit_fe`), whose result is waited for instead. Returns
    ``(dataset, key, was_cached)``; a failed FE run is a :class:`PipelineError`."""
    fem_dir.mkdir(parents=True, exist_ok=True)
    schedule, kw, params = _fe_inputs(wf, mat_params, fem_cfg)

    def die():
        if future is not None:
            _say(
                "FE die model: waiting for its run on a dask worker (started beside the main "
                "chain's)",
                quiet,
            )
            return future.result()
        _say("FE die model: running (scikit-fem, axisymmetric)", quiet)
        return run_die_task(
            material, schedule, kw, str(fem_dir / "last_good.nc"), mat_params["kind"]
        )

    return stored(store, "fem", "fem.run_die", params, die, stale=stale)


def submit_fe(
    client, wf: Workflow, store: Store, fem_dir: Path, material, mat_params: dict, fem_cfg: dict
):
    """Stage 3 of ``wf`` submitted to ``client`` (a local cluster: the worker writes the
    ``last_good`` file into ``fem_dir``), or ``None`` when its result is stored already."""
    schedule, kw, params = _fe_inputs(wf, mat_params, fem_cfg)
    if store.status("fem", task_key("fem.run_die", params)) == "valid":
        return None
    fem_dir.mkdir(parents=True, exist_ok=True)
    return client.submit(
        run_die_task,
        material,
        schedule,
        kw,
        str(fem_dir / "last_good.nc"),
        mat_params["kind"],
        pure=False,
        key=f"fem-{task_key('fem.run_die', params)}",
    )


def write_fe_outputs(wf: Workflow, die_ds: xr.Dataset, fem_dir: Path, quiet=False) -> dict:
    """``fem_dir/die.nc`` (atomic) and the VTU series / XDMF file the [fem] section asks for
    (``vtu``, ``xdmf``, ``output_stride``); returns ``{"fem": path, "vtu": path, "xdmf": path}``
    (those written)."""
    die_nc = fem_dir / "die.nc"
    write_atomic(die_nc, lambda tmp: die_ds.to_netcdf(tmp))
    out = {"fem": die_nc}
    fe = wf.section("fem")
    stride = fe.get("output_stride", 1)
    if fe.get("vtu", True):
        out["vtu"] = fem.write_vtu_series(die_ds, fem_dir / "vtu", stride=stride)
    if fe.get("xdmf", True):
        out["xdmf"] = fem.write_xdmf(die_ds, fem_dir / "die.xdmf", stride=stride)
    _say(
        f"FE die model: {die_nc} (end of hold: mean relative density "
        f"{float(die_ds.sinter.stage('sintering').sinter.density[-1]):.4f})",
        quiet,
    )
    return out


def _rescaled(wf: Workflow, store: Store, rescale: dict, stale: dict):
    """The comparison chain's table from the main one
    (:func:`homogenization.identify.rescale_table`),
    stored: ``(table, key, was_cached)``."""
    mat_cfg = wf.section("material")
    return stored(
        store,
        "table",
        "homogenization.identify.rescale_table",
        {"table": rescale["key"], "material": mat_cfg},
        lambda: rescale_table(rescale["table"], mat_cfg),
        stale=stale,
    )


def _stages(
    wf,
    out,
    paths,
    client,
    scheduler,
    n_workers,
    retries,
    progress,
    report,
    quiet,
    t0,
    rescale=None,
    after_table=None,
    fe_future=None,
) -> dict:
    """Stages 1-4 of ``wf`` into ``out``.

    ``rescale`` (the comparison chain, :func:`comparison_table_mode`): ``{"table": Dataset,
    "key": its store key}``, the main table that :func:`homogenization.identify.rescale_table`
    turns into this chain's instead of stages 1-2 (with ``"done": (table, key, was_cached,
    stale)`` when that was done already). ``after_table(table, key)`` is called once the table is
    there, before stage 3; ``fe_future``: stage 3 already running on dask (:func:`submit_fe`)."""
    store = Store(out)
    root = out.resolve()
    rel = lambda p: str(Path(p).resolve().relative_to(root))  # noqa: E731
    manifest = {
        "workflow": wf.name,
        "material": wf.material_kind,
        "model": model_version(),
        "stages": {},
    }
    stale = {}  # kind -> stale results of another model version recomputed by this run
    schedule = wf.schedule()
    fem_cfg = wf.fem_config()

    # 1-2. RVE sweep and identification, or the rescaled main table, or the Olevsky table
    if wf.material_kind == "table" and rescale is not None:
        table, tkey, cached = _rescaled_table(wf, store, rescale, stale, manifest, quiet)
        material, mat_params, fem_cfg = table_material(wf, table, tkey, fem_cfg)
    elif wf.material_kind == "table":
        sweep = dict(
            client=client,
            scheduler=scheduler,
            n_workers=n_workers,
            retries=retries,
            progress=progress,
            quiet=quiet,
        )
        table, tkey, cached = _identified_table(wf, out, store, stale, manifest, sweep)
        material, mat_params, fem_cfg = table_material(wf, table, tkey, fem_cfg)
    else:
        table, tkey, cached, material, mat_params = _olevsky_tables(
            wf, store, stale, manifest, fem_cfg, rel
        )
    manifest["stages"]["table"] = "reused" if cached else "computed"
    manifest["table_key"] = tkey
    paths["table"].parent.mkdir(parents=True, exist_ok=True)
    write_atomic(paths["table"], lambda tmp: shutil.copyfile(store.path("table", tkey), tmp))
    manifest["table"] = rel(paths["table"])
    _say(f"constitutive table ({wf.material_kind}): {paths['table']}", quiet)

    # 3. FE die model
    fem_dir = paths["fem"]
    if after_table is not None:
        after_table(table, tkey)
    die_ds, dkey, cached = fe_stage(
        wf,
        store,
        fem_dir,
        material,
        mat_params,
        fem_cfg,
        stale=stale,
        quiet=quiet,
        future=fe_future,
    )
    manifest["stages"]["fem"] = "reused" if cached else "computed"
    if wf.material_kind == "table":
        manifest["table_coverage"] = table_coverage(table, die_ds)
        _say_coverage(manifest["table_coverage"], quiet)
    manifest.update({k: rel(v) for k, v in write_fe_outputs(wf, die_ds, fem_dir, quiet).items()})
    manifest["stale"] = stale
    if stale:
        _say(
            "stale results of another model version recomputed: "
            + ", ".join(f"{k} {n}" for k, n in stale.items()),
            quiet,
        )
    manifest["pressure"] = float(schedule.stages[0].p_end)
    manifest["wall_s"] = round(time.perf_counter() - t0, 2)
    _write_json_atomic(out / "manifest.json", manifest)

    # 4. report
    if report:
        index = _make_report(out, paths["report"])
        manifest["report"] = rel(index)
        _write_json_atomic(out / "manifest.json", manifest)
        _say(f"report: {index}", quiet)
    return manifest


def _rescaled_table(wf, store: Store, rescale: dict, stale: dict, manifest: dict, quiet):
    """Stages 1-2 of the comparison chain with ``homogenization.comparison = "rescale"``: the main
    table rescaled (:func:`_rescaled`, or ``rescale["done"]`` when that was done already);
    ``(table, key, was_cached)``, the manifest's ``table_source`` and ``diffusivity_ratio``."""
    if "done" in rescale:
        table, tkey, cached, pre_stale = rescale["done"]
        stale.update(pre_stale)
    else:
        table, tkey, cached = _rescaled(wf, store, rescale, stale)
    manifest["table_source"] = "rescaled"
    manifest["diffusivity_ratio"] = float(table.attrs["diffusivity_ratio"])
    _say(
        f"constitutive table: the main table ({rescale['key'][:12]}) rescaled, K and G / "
        f"{manifest['diffusivity_ratio']:.4g} at the reference temperature (D_eff ratio); no "
        "RVE runs",
        quiet,
    )
    return table, tkey, cached


def _identified_table(wf, out, store: Store, stale: dict, manifest: dict, sweep: dict):
    """Stages 1-2 on the table path: the RVE sweep (:func:`run_workflow_sweep` with ``sweep``'s
    keywords) and the table identified from its runs (stored under the runs' keys, the options and
    the D_eff parameters of the runs' material); ``(table, key, was_cached)``. A failed RVE run
    is a :class:`PipelineError`."""
    res = run_workflow_sweep(wf, out, **sweep)
    manifest["stages"]["rve"] = {
        "computed": len(res.computed),
        "cached": len(res.cached),
        "failed": len(res.failed),
    }
    if res.stale:
        stale["rve"] = len(res.stale)
    if res.failed:
        raise PipelineError(
            f"{len(res.failed)} of {len(dict.fromkeys(res.keys))} RVE runs failed after "
            f"their retries (errors under {store.root / 'errors' / 'rve'}); the table is "
            "identified only from a complete sweep. Run the same command again to retry them."
        )
    keys = list(dict.fromkeys(res.keys))
    opts = wf.identify_options()

    def identify():
        return identify_table([store.load("rve", k) for k in keys], **opts)

    # the D_eff the table is scaled with in temperature (the runs' material) is in the key: runs
    # of materials with other D_eff parameters give another table
    runs_mat = as_material(wf.section("material"))
    scaling = {f: getattr(runs_mat, f) for f in DIFFUSION_FIELDS}
    table, tkey, cached = stored(
        store,
        "table",
        "homogenization.identify.identify_table",
        {"runs": keys, "options": opts, "temperature_scaling": scaling},
        identify,
        stale=stale,
    )
    manifest["table_source"] = "identified"
    return table, tkey, cached


def _olevsky_tables(wf, store: Store, stale: dict, manifest: dict, fem_cfg: dict, rel):
    """Stages 1-2 on the Olevsky path: the Olevsky law tabulated on a grid and the closed-die
    reference curve (:func:`workflows.tasks.olevsky_closed_die_task`), both stored, at the fill
    density of [fem] (0.60 by default); ``(table, key, was_cached, material, material params)``
    and the manifest's ``reference`` (a path relative to the run folder, by ``rel``)."""
    fill = fem_cfg.get("fill_density", 0.60)
    protocol = wf.section("protocol")
    op = wf.olevsky_params()
    table, tkey, cached = stored(
        store,
        "table",
        "multisinter.workflows.pipeline:olevsky_table",
        {"olevsky": op, "material": wf.section("material"), "fill_density": fill},
        lambda: olevsky_table(op, wf.section("material"), fill),
        stale=stale,
    )
    material, mat_params = olevsky_material(wf)
    ref, rkey, rc = stored(
        store,
        "reference",
        "multisinter.workflows.tasks:olevsky_closed_die",
        {
            "protocol": protocol,
            "olevsky": op,
            "material": wf.section("material"),
            "fill_density": fill,
        },
        lambda: olevsky_closed_die_task(protocol, op, wf.section("material"), fill),
        stale=stale,
    )
    manifest["reference"] = rel(store.path("reference", rkey))
    return table, tkey, cached, material, mat_params


def _say_coverage(cov: dict, quiet):
    """The status line of ``manifest["table_coverage"]``: the FE density range against the
    table's, and the material-point evaluations outside it."""
    _say(
        f"FE density range {cov['fe_min']:.4f} .. {cov['fe_max']:.4f} (viscous stages) against "
        "the table's "
        f"{cov['table_min']:.4f} .. {cov['table_max']:.4f}: {cov['extrapolated_points']} "
        "material-point "
        f"evaluations outside it ({cov['extrapolation']})",
        quiet,
    )


def _make_report(out, folder):
    """:func:`workflows.report.make_report` of the run folder ``out`` into ``folder``."""
    # matplotlib (through .report) is imported only when a report is written: the command line's
    # planning commands and the dask workers that run run_die_task import this module too
    from .report import make_report

    return make_report(out, folder)
