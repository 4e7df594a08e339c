"""Scaling of a dask sweep: the same RVE-like DEM tasks on 1 and on 2 worker processes.

    NUMBA_NUM_THREADS=1 python benchmarks/sweep_scaling.py [--tasks 8] [--repeats 3] [--n 200]
                                                         [--workers 1 2] [--out benchmarks/results]

Each task is ``workflows.tasks.periodic_compression_task``: a periodic NiAl cell of ``--n``
particles packed and compressed along z (real DEM work of a few seconds, one numba thread), each
with its own seed. A sweep runs through :func:`workflows.sweep.run_sweep` exactly as
``multisinter sweep`` does (local cluster on 127.0.0.1, one thread per worker, every result
written atomically to a fresh run folder). Before timing, every worker runs one small task so that
numba compilation (or loading its cache) is not timed. Wall time per sweep, median of
``--repeats``; speedup = median(1 worker) / median(N workers). The load average of the machine is
recorded before and after: on a shared machine other processes take cores and spoil the number.
Writes ``sweep_scaling.md`` to ``--out``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from multisinter.workflows.sweep import dask_client, run_sweep  # noqa: E402
from multisinter.workflows.tasks import periodic_compression_task  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def _warm():
    periodic_compression_task(n_particles=30, strain=0.002, n_output=1, relax_steps=10)
    return os.getpid()


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--tasks", type=int, default=8, help="tasks per sweep (default 8)")
    ap.add_argument("--repeats", type=int, default=3, help="sweeps per worker count (default 3)")
    ap.add_argument("--n", type=int, default=200, help="particles per task (default 200)")
    ap.add_argument(
        "--strain", type=float, default=0.03, help="compression strain per task (default 0.03)"
    )
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    a = ap.parse_args(argv)
    params = [
        {"n_particles": a.n, "seed": s, "strain": a.strain, "n_output": 5} for s in range(a.tasks)
    ]
    load0 = os.getloadavg()
    rows = []
    for nw in a.workers:
        with dask_client(n_workers=nw, verbose=False) as client:
            client.run(_warm)
            walls = []
            for r in range(a.repeats):
                with tempfile.TemporaryDirectory() as tmp:
                    t0 = time.perf_counter()
                    res = run_sweep(
                        "periodic_compression", params, tmp, client=client, progress=False
                    )
                    walls.append(time.perf_counter() - t0)
                    if not res.ok or len(res.computed) != a.tasks:
                        raise SystemExit(f"sweep failed: {res.summary()}")
                print(f"{nw} worker(s), repeat {r + 1}: {walls[-1]:.2f} s", flush=True)
        rows.append((nw, walls))
    load1 = os.getloadavg()
    base = statistics.median(rows[0][1])
    lines = [
        "# Sweep scaling: dask LocalCluster, 1 thread per worker",
        "",
        f"`NUMBA_NUM_THREADS=1 python benchmarks/sweep_scaling.py --tasks {a.tasks} --repeats "
        f"{a.repeats} "
        f"--n {a.n}` on {os.cpu_count()} cores. Task: `periodic_compression` ({a.n} particles, "
        "strain "
        f"{a.strain:g}), {a.tasks} tasks per sweep, each result written to the store. Median of "
        f"{a.repeats} "
        "sweeps; numba compilation excluded (every worker ran a small task first).",
        "",
        "| workers | median wall [s] | min [s] | max [s] | per task [s] | speedup | efficiency |",
        "|---|---|---|---|---|---|---|",
    ]
    for nw, walls in rows:
        med = statistics.median(walls)
        lines.append(
            f"| {nw} | {med:.2f} | {min(walls):.2f} | {max(walls):.2f} | {med / a.tasks:.2f} | "
            f"{base / med:.2f} | {base / med / nw:.2f} |"
        )
    lines += [
        "",
        f"Load average (1, 5, 15 min) before: {load0[0]:.2f}, {load0[1]:.2f}, {load0[2]:.2f}; "
        "after: "
        f"{load1[0]:.2f}, {load1[1]:.2f}, {load1[2]:.2f}. A load above the worker count means "
        "other "
        "processes shared the cores during the measurement, which lowers the 2-worker speedup.",
        "",
    ]
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, "sweep_scaling.md")
    with open(path, "w") as fh:
        fh.write("\n".join(lines))
    print("\n".join(lines))
    return path


if __name__ == "__main__":
    main()
