"""Sweeps: many pure tasks run on a dask cluster (or in this process), every result in the store.

:func:`run_sweep` takes a task (:mod:`workflows.tasks`), a list of parameter tables and a
:class:`workflows.store.Store`, and

1. keys every task (:func:`workflows.store.task_key`; identical parameter tables run once),
2. skips the tasks whose result file exists and validates; a file that does not validate
   (truncated, corrupt, from an interrupted writer) is deleted and its task recomputed; a result
   of the same task and parameters computed by another model version
   (``dem.versions.MODEL_REVISION``
   or package version: another key) is **stale**: the task is recomputed, the stale file deleted
   once the new result is written, and the count reported (:attr:`SweepResult.stale`),
3. submits the rest to the dask client (``retries`` re-executions after an exception, default 2;
   a task whose worker dies is rescheduled by dask on another worker),
4. writes each result as it completes (in this process: one writer, atomic rename onto the
   key's file, so a task computed twice -- its first worker was killed after finishing, say --
   still leaves exactly one file), with a tqdm progress bar over the completed futures,
5. records a task that failed after its retries (``errors/<kind>/<key>.json`` with the traceback)
   and goes on with the rest; every failed attempt is logged at WARNING, a task that failed for
   good at ERROR with its traceback (logger ``multisinter.sweep``, :mod:`workflows.logs`).

Interrupting a sweep loses only the tasks in flight: running it again computes only what is
missing. :func:`dask_client` gives a client: a ``distributed.LocalCluster`` on loopback
(``127.0.0.1``) sized to the machine, worker processes with one thread and ``NUMBA_NUM_THREADS=1``
each, or a connection to an existing scheduler (``--scheduler ADDRESS``).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
import traceback
from dataclasses import dataclass, field

import xarray as xr
from tqdm.auto import tqdm

from .logs import get_logger
from .store import MODEL_ATTR, Store, _file_attrs, canonical_json, task_key
from .tasks import execute, resolve

log = get_logger("sweep")

__all__ = ["SweepResult", "run_sweep", "dask_client", "available_cores", "WORKER_ENV"]

WORKER_ENV = {
    "NUMBA_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
}
DEFAULT_RETRIES = 2


def available_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@dataclass
class SweepResult:
    """What a sweep did. ``keys`` follow the order of the parameter list (duplicates included)."""

    store: Store
    kind: str
    task: str
    keys: list
    params: list
    computed: list = field(default_factory=list)
    cached: list = field(default_factory=list)
    replaced: dict = field(default_factory=dict)  # key -> why its old file was unusable
    stale: dict = field(
        default_factory=dict
    )  # key -> model versions of the stale results it replaces
    failed: dict = field(default_factory=dict)  # key -> error text
    wall_s: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed

    def datasets(self) -> list:
        """The results in the order of ``keys`` (``None`` for a failed task)."""
        return [None if k in self.failed else self.store.load(self.kind, k) for k in self.keys]

    def open_mfdataset(self, **kw) -> xr.Dataset:
        return self.store.open_mfdataset(
            self.kind, [k for k in dict.fromkeys(self.keys) if k not in self.failed], **kw
        )

    def summary(self) -> str:
        n = len(dict.fromkeys(self.keys))
        s = (
            f"{self.kind}: {n} tasks, {len(self.computed)} computed, {len(self.cached)} already "
            "done, "
            f"{len(self.failed)} failed ({self.wall_s:.1f} s)"
        )
        if self.stale:
            s += f"; {len(self.stale)} stale results of another model version recomputed"
        if self.replaced:
            s += f"; {len(self.replaced)} unusable result files recomputed"
        return s


def _progress(total, desc, progress):
    """A tqdm bar of ``total`` tasks on stderr (``progress=False``: none)."""
    return tqdm(
        total=total, desc=desc, unit="task", disable=None if progress else True, file=sys.stderr
    )


def _placement(client, groups: list) -> dict:
    """Worker per group (group -> worker address), round robin, or ``{}`` when the groups cannot be
    spread evenly over the workers (then dask places every task itself)."""
    workers = sorted(client.scheduler_info().get("workers", {}))
    uniq = list(dict.fromkeys(groups))
    if not workers or len(uniq) < len(workers) or len(uniq) % len(workers):
        return {}
    return {g: workers[i % len(workers)] for i, g in enumerate(uniq)}


def run_sweep(
    task,
    params_list,
    store,
    kind: str | None = None,
    client=None,
    retries: int = DEFAULT_RETRIES,
    progress: bool = True,
    on_result=None,
    group=None,
    priority=None,
    warmup=None,
) -> SweepResult:
    """Run ``task`` once per parameter table of ``params_list`` (module docstring).

    ``task``: a registry name of :data:`workflows.tasks.TASKS`, ``"module:function"`` or a
    module-level function. ``store``: a :class:`Store` or a run folder. ``kind``: the folder of the
    results (default: the task name). ``client``: a ``distributed.Client``; ``None`` runs the
    tasks one after the other in this process (same retries, same files). ``on_result(key,
    status)`` is called after each task is written or recorded as failed (``status`` ``"done"`` or
    ``"failed"``); an exception raised there stops the sweep (what was written stays).
    ``group(params)`` (optional): tasks of one group prefer one worker (a loose dask restriction,
    round robin over the workers, only when the groups divide evenly among them), e.g. the RVE
    cases of one packing seed, whose packing a worker process then generates once.
    ``priority(params)`` (optional, a number): on dask, tasks of a higher priority start first
    (equal ones in the order given), e.g. the slowest first, so that the workers finish together:
    the tasks are then handed out one per free worker (a worker runs what it was given in the
    order it came, so a queue per worker would keep the order only at the start). ``warmup``
    (optional, a function of no arguments): on dask with two or more workers, run on the second
    worker before its first task, when there are tasks to run (e.g. compiling another part of the
    kernels than the first tasks compile); its failure is logged, not fatal."""
    t0 = time.perf_counter()
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ValueError(f"retries must be a whole number >= 0, got {retries!r}")
    store = store if isinstance(store, Store) else Store(store)
    name, ref = resolve(task)
    kind = kind or name.replace(":", "_").replace(".", "_")
    params_list = [dict(p) for p in params_list]
    keys = [task_key(name, p) for p in params_list]
    res = SweepResult(store, kind, name, keys, params_list)
    store.remove_partials(kind)
    pending, stale_files = _pending(store, kind, name, keys, params_list, res)

    def done(k, ds):
        store.write(kind, k, ds, name, pending[k])
        for q in stale_files.get(k, ()):
            q.unlink(missing_ok=True)
        res.computed.append(k)
        if on_result is not None:
            on_result(k, "done")

    def failed(k, err, attempts, tb=None):
        path = store.record_error(kind, k, name, pending[k], err, attempts, tb)
        res.failed[k] = (
            f"{type(err).__name__}: {err}" if isinstance(err, BaseException) else str(err)
        )
        if tb is None and isinstance(err, BaseException):
            tb = "".join(traceback.format_exception(type(err), err, err.__traceback__))
        log.error(
            "%s task %s failed after %d attempt(s): %s (params %s; recorded in %s)\n%s",
            kind,
            k[:12],
            attempts,
            res.failed[k],
            canonical_json(pending[k]),
            path,
            (tb or "").rstrip(),
        )
        if on_result is not None:
            on_result(k, "failed")

    bar = _progress(len(pending), kind, progress)
    try:
        if client is None:
            _run_here(pending, ref, kind, retries, done, failed, bar)
        else:
            order = dict(group=group, priority=priority, warmup=warmup)
            _run_on_dask(client, pending, ref, kind, retries, order, done, failed, bar)
    finally:
        bar.close()
        store.remove_partials(kind)
        res.wall_s = time.perf_counter() - t0
    return res


def _pending(store: Store, kind: str, name: str, keys: list, params_list: list, res: SweepResult):
    """The tasks of a sweep still to run: ``(pending, stale_files)``, ``pending`` key -> params
    (each key once), ``stale_files`` key -> the stale result files it replaces. A valid result is
    counted in ``res.cached``, an unusable one deleted and counted in ``res.replaced``, the model
    versions of stale ones in ``res.stale``."""
    pending = {}
    for k, p in zip(keys, params_list):
        if k in pending or k in res.cached:
            continue
        status = store.status(kind, k)
        if status == "valid":
            res.cached.append(k)
            continue
        if status != "missing":
            res.replaced[k] = status
            store.path(kind, k).unlink()
        pending[k] = p
    stale_files = {}
    if pending:
        index = store.stale(kind)
        for k, p in pending.items():
            paths = index.get((name, canonical_json(p)))
            if paths:
                stale_files[k] = paths
                res.stale[k] = sorted({_model_of(q) for q in paths})
        if res.stale:
            log.info(
                "%s: %d of %d results to compute replace stale results of another model version "
                "(%s)",
                kind,
                len(res.stale),
                len(pending),
                ", ".join(sorted({m for v in res.stale.values() for m in v})),
            )
    log.info(
        "%s: %d tasks, %d already done, %d to compute",
        kind,
        len(dict.fromkeys(keys)),
        len(res.cached),
        len(pending),
    )
    return pending, stale_files


def _run_here(pending: dict, ref, kind: str, retries: int, done, failed, bar):
    """The pending tasks one after the other in this process, each tried ``retries + 1`` times;
    ``done(key, ds)`` or ``failed(key, error, attempts)`` for each."""
    for k, p in pending.items():
        for attempt in range(retries + 1):
            try:
                ds = execute(ref, p)
            except Exception as e:  # noqa: BLE001 - recorded, the sweep goes on
                if attempt == retries:
                    failed(k, e, attempt + 1)
                else:
                    log.warning(
                        "%s task %s: attempt %d of %d failed (%s: %s); retrying",
                        kind,
                        k[:12],
                        attempt + 1,
                        retries + 1,
                        type(e).__name__,
                        e,
                    )
            else:
                done(k, ds)
                break
        bar.update(1)


def _run_on_dask(
    client, pending: dict, ref, kind: str, retries: int, order: dict, done, failed, bar
):
    """The pending tasks on the dask ``client`` (dask retries ``retries`` times), each result
    handed to ``done(key, ds)`` or ``failed(key, error, attempts, traceback text)`` as it
    completes. ``order``: the ``group``, ``priority`` and ``warmup`` of :func:`run_sweep`. An
    interrupted sweep cancels what it submitted."""
    # distributed takes 0.6 s to import: sweeps in this process (client=None) never import it
    from distributed import as_completed

    group, priority, warmup = order["group"], order["priority"], order["warmup"]
    where = _placement(client, [group(p) for p in pending.values()]) if group is not None else {}
    workers = sorted(client.scheduler_info().get("workers", {}))
    queue = list(pending.items())
    window = len(queue)  # every task at once; with a priority, one per worker at a time
    if priority is not None:
        # dask places a task on a worker when it is submitted and runs a worker's queue in
        # the order it came, so the order is kept by handing out the next task only when a
        # worker is free: the slowest first, then whichever is next for the worker that ends
        queue.sort(key=lambda kp: -priority(kp[1]))
        window = max(1, len(workers))
    queue.reverse()  # popped from the end
    warm = None
    if warmup is not None and queue and len(workers) >= 2:
        warm = client.submit(
            warmup,
            workers=[workers[1]],
            allow_other_workers=False,
            pure=False,
            key=f"{kind}-warmup",
        )
    futures = {}

    def submit_next():
        k, p = queue.pop()
        w = where.get(group(p)) if where else None
        extra = {"workers": [w], "allow_other_workers": True} if w else {}
        fut = client.submit(
            execute, ref, p, key=f"{kind}-{k}", retries=retries, pure=False, **extra
        )
        futures[fut] = k
        return fut

    first = [submit_next() for _ in range(min(len(queue), window - (warm is not None)))]
    try:
        pending_futures = as_completed(first + ([warm] if warm is not None else []))
        for fut in pending_futures:
            if fut is warm:  # the second worker is free: its first task
                if warm.status == "error":
                    log.warning(
                        "%s: the warm-up task failed (%s); the tasks do not need it",
                        kind,
                        warm.exception(),
                    )
                if queue:
                    pending_futures.add(submit_next())
                continue
            k = futures[fut]
            if fut.status not in ("finished", "error", "cancelled"):
                # finished on a worker that died before the result was fetched: dask
                # recomputes it elsewhere, so wait for it again instead of calling it failed
                log.warning(
                    "%s task %s: its result was lost with its worker; recomputed elsewhere",
                    kind,
                    k[:12],
                )
                pending_futures.add(fut)
                continue
            if fut.status == "finished":
                done(k, fut.result())
            else:
                try:
                    err, tb = fut.exception(), fut.traceback()
                except BaseException as e:  # noqa: BLE001 - cancelled (the cluster went away)
                    err, tb = e, None
                text = (
                    "".join(traceback.format_exception(type(err), err, tb))
                    if tb is not None
                    else None
                )
                failed(k, err, retries + 1, text)
            fut.release()
            bar.update(1)
            if queue:
                pending_futures.add(submit_next())
    finally:
        for fut in list(futures) + ([warm] if warm is not None else []):
            if (
                fut.status == "pending"
            ):  # an interrupted sweep leaves nothing running on the cluster
                fut.cancel()


def _model_of(path) -> str:
    """The model version a stored result file was computed by."""
    return str((_file_attrs(path) or {}).get(MODEL_ATTR, "before model versions"))


@contextlib.contextmanager
def dask_client(
    scheduler: str | None = None,
    n_workers: int | None = None,
    memory_limit="auto",
    verbose: bool = True,
    dashboard: bool = True,
):
    """A ``distributed.Client``: connected to ``scheduler`` (an address such as
    ``tcp://10.0.0.5:8786``, or a scheduler file path ending in ``.json``) or to a new
    ``LocalCluster`` of ``n_workers`` processes (default: the cores this process may use), one
    thread each, listening on 127.0.0.1 only, ``NUMBA_NUM_THREADS=1`` in every worker, dask's logs
    kept from WARNING up (they go to the run's ``run.log``, :mod:`workflows.logs`). Logs the
    dashboard address (when bokeh is installed: ``pip install -e ".[dashboard]"``) at INFO if
    ``verbose``."""
    # distributed takes 0.6 s to import: only a sweep on dask needs it, not this module's users
    from distributed import Client, LocalCluster

    if scheduler:
        if scheduler.endswith(".json"):
            client = Client(scheduler_file=scheduler)
        else:
            client = Client(scheduler)
        cluster = None
        where = f"dask: connected to {scheduler}"
    else:
        n = int(n_workers or available_cores())
        if n < 1:
            raise ValueError(f"n_workers must be >= 1, got {n}")
        # the workers' environment through ``env`` only: distributed's "pre-spawn-environ" would set
        # it in this process too (the nannies of a local cluster live here), and numba refuses a
        # later compilation here once its environment says another thread count than it started with
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0" if dashboard else None,
            memory_limit=memory_limit,
            env=dict(WORKER_ENV),
            silence_logs=logging.WARNING,
        )
        client = Client(cluster)
        where = (
            f"dask: local cluster of {n} worker processes (1 thread each) at "
            f"{cluster.scheduler_address}"
        )
    if verbose:
        link = None
        try:
            import bokeh  # noqa: F401 - the dashboard needs it

            link = client.dashboard_link
        except Exception:  # noqa: BLE001
            pass
        log.info(
            where
            + (
                f"; dashboard {link}"
                if link
                else '; dashboard: unavailable (needs bokeh: pip install -e ".[dashboard]")'
            )
        )
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
