"""The clusters' RVEs of an FE^2 run as a :class:`fem.fe2.MicroModel`: every request of the
coupling becomes one RVE task (:mod:`workflows.fe2_tasks`), submitted to a dask client or run in
this process.
"""

from __future__ import annotations

from .fe2_tasks import (
    RVESpec,
    advance_task,
    catch_up_task,
    initial_state,
    loaded_state,
    probe_task,
)
from .tasks import run_pinned

__all__ = ["TaskRunner", "RVEClusters"]


class TaskRunner:
    """Submit tasks to a dask client, or run them here.

    Parameters
    ----------
    client : distributed.Client or None
        Where the tasks run (``None``: in this process, one after the other).
    retries : int
        dask retries of a task whose worker died.
    """

    def __init__(self, client, retries):
        self.client, self.retries = client, retries
        self.n_tasks = 0
        self._held = []  # the last map's futures

    def map(self, fn, arglists):
        """``[fn(*a) for a in arglists]``, as one map of dask tasks when there is a client."""
        self.n_tasks += len(arglists)
        if self.client is None:
            return [fn(*a) for a in arglists]
        # one message for the map's tasks, and the last map's futures released after it: the
        # client sends at most one message per 10 ms to the scheduler, so a second submit, or a
        # submit just after a release, waits up to 10 ms (16 % of an FE^2 run of 25-130 ms maps)
        futs = self.client.map(
            run_pinned, [fn] * len(arglists), *zip(*arglists), pure=False, retries=self.retries
        )
        self._held = futs
        return self.client.gather(futs)


class RVEClusters:
    """The clusters' RVEs as a :class:`fem.fe2.MicroModel`: each request becomes one RVE task.

    Parameters
    ----------
    spec : RVESpec
        The RVE every cluster runs.
    client : distributed.Client or None
        Where the tasks run (``None``: in this process, one after the other).
    retries : int
        dask retries of a task whose worker died.
    fault_path : str, optional
        Tests: see :func:`advance_task`.
    """

    def __init__(self, spec: RVESpec, client=None, retries: int = 2, fault_path: str | None = None):
        self.spec, self.fault_path = spec, fault_path
        self.runner = TaskRunner(client, retries)

    @property
    def n_tasks(self) -> int:
        """Tasks submitted so far."""
        return self.runner.n_tasks

    def initial(self, temperature: float, pressure: float, presinter: float):
        """:func:`initial_state` as a task: ``(state, operating point)``."""
        return self.runner.map(initial_state, [(self.spec, temperature, pressure, presinter)])[0]

    def loaded(self, requests):
        """:func:`loaded_state` as tasks; requests ``(density, loading_time, temperature, pressure,
        presinter)``, results ``(state, operating point)``."""
        return self.runner.map(loaded_state, [(self.spec,) + tuple(r) for r in requests])

    def probe(self, requests):
        """:func:`probe_task` as tasks; requests ``(state, temperature, rate)``."""
        return self.runner.map(probe_task, [(self.spec, s, T, rate) for s, T, rate in requests])

    def advance(self, requests):
        """:func:`advance_task` as tasks; requests ``(state, temperature, strain_rate, dt)``."""
        return self.runner.map(
            advance_task, [(self.spec, s, T, D, dt, self.fault_path) for s, T, D, dt in requests]
        )

    def catch_up(self, requests):
        """:func:`catch_up_task` as tasks; requests ``(state, temperature, pressure, density)``."""
        return self.runner.map(
            catch_up_task, [(self.spec, s, T, p, rho) for s, T, p, rho in requests]
        )
