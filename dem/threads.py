"""How many numba threads a kernel call uses on a shared host, so that two threads are never
slower than one on a loaded host.

numba runs a ``prange`` loop on a fixed team of threads with a static split of the iterations. When
another process holds one of two cores, the thread that shares a core with it finishes its half
late, and every parallel region waits for it at the barrier: two threads then run slower than one
(8-28x slower was measured on this project's benchmark host with the OpenMP layer, whose idle
threads spin and take the busy core's time slices as well).

**[decision]** Before each kernel call of :meth:`dem.simulation.Simulation.run` (one call advances
until the next neighbour-list rebuild or the end of the run) the thread count is chosen from the
host's idle cores, measured from ``/proc/stat`` since the previous call, less this process's own
CPU time::

    other = (host busy CPU - own CPU) / wall     [cores, over the interval]
    n     = clamp(floor(n_cpu - other + 1/2), 1, numba.get_num_threads())

so a process asks for a core only when at least half of it is idle. The requested count
(``numba.get_num_threads()``, e.g. ``NUMBA_NUM_THREADS`` or ``numba.set_num_threads``) is an upper
bound and is restored after the call; with one thread requested nothing is read. The kernels'
results do not depend on the thread count (per-contact forces gathered per particle in a fixed
order; ``tests/test_dem_periodic.py::test_same_result_on_one_and_two_threads``), so the choice
changes the speed only, never the trajectory. A call on one thread, chosen or requested, runs the
kernel's plain-loop variant (``dem.kernels.advance(..., parallel=None)``), which is faster on one
thread than the parallel one.

``MULTISINTER_THREADS=fixed`` in the environment turns the rule off (numba's count is used as is);
the default is ``adaptive``. ``benchmarks/threads_loaded.py`` measures both on an idle and a loaded
host.
"""

from __future__ import annotations

import math
import os
import time

import numba

#: shortest interval between two readings [s]: shorter kernel calls reuse the last choice
MIN_INTERVAL = 0.05
#: the environment variable that selects the rule: "adaptive" (default) or "fixed"
ENV = "MULTISINTER_THREADS"
MODES = ("adaptive", "fixed")


def _mode() -> str:
    m = os.environ.get(ENV, "adaptive").strip().lower() or "adaptive"
    if m not in MODES:
        raise ValueError(f"{ENV} must be one of {', '.join(MODES)}, got {m!r}")
    return m


def _host_busy():
    """(busy seconds of all CPUs since boot, number of CPUs) from ``/proc/stat``; ``None`` where it
    cannot be read (not Linux)."""
    try:
        with open("/proc/stat") as f:
            first = f.readline().split()
            n = sum(1 for line in f if line.startswith("cpu"))
    except OSError:
        return None
    v = [int(x) for x in first[1:]]
    idle = v[3] + (v[4] if len(v) > 4 else 0)  # idle + iowait
    busy = sum(v[:8]) - idle  # user nice system idle iowait irq softirq steal (guest is in user)
    return busy / os.sysconf("SC_CLK_TCK"), max(n, 1)


def _own_cpu() -> float:
    t = os.times()
    return t.user + t.system


def _n_cpu_available() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


class ThreadPolicy:
    """The rule of the module docstring; one per process (:data:`POLICY`)."""

    def __init__(self):
        self.mode = _mode()
        self._last = None  # (wall, host busy, own cpu) of the previous reading
        self.choice = None  # threads of the last call
        self.other_cores = float("nan")  # the last measured load of other processes [cores]

    def choose(self, requested: int) -> int:
        """The thread count for the next kernel call, at most ``requested``."""
        if requested <= 1 or self.mode == "fixed":
            return requested
        now = time.perf_counter()
        if (
            self._last is not None
            and self.choice is not None
            and now - self._last[0] < MIN_INTERVAL
        ):
            return min(self.choice, requested)
        host = _host_busy()
        if host is None:
            return requested
        busy, n_stat = host
        own = _own_cpu()
        if self._last is None:
            # first call of the process: a short sample of the host before any kernel runs
            self._last = (now, busy, own)
            time.sleep(MIN_INTERVAL)
            now = time.perf_counter()
            busy, n_stat = _host_busy()
            own = _own_cpu()
        w0, b0, o0 = self._last
        wall = max(now - w0, 1e-9)
        other = max((busy - b0) - (own - o0), 0.0) / wall
        self._last = (now, busy, own)
        self.other_cores = other
        n_cpu = min(_n_cpu_available(), n_stat)
        self.choice = max(1, min(requested, int(math.floor(n_cpu - other + 0.5))))
        return self.choice

    def call(self, fn, *args):
        """``fn(*args)`` on the chosen number of threads, the requested count restored after it."""
        return self.call_on(self.choose(numba.get_num_threads()), fn, *args)

    @staticmethod
    def call_on(n, fn, *args):
        """``fn(*args)`` on ``n`` threads (a count from :meth:`choose`), the requested count
        restored
        after it."""
        requested = numba.get_num_threads()
        if n == requested:
            return fn(*args)
        numba.set_num_threads(n)
        try:
            return fn(*args)
        finally:
            numba.set_num_threads(requested)


POLICY = ThreadPolicy()
