"""Kernel throughput of two source trees, interleaved: ``Simulation.run`` steps per second.

A refactoring of the kernels must not make them slower. This script times the same two scenes on
two trees (e.g. two ``git worktree`` checkouts), alternating the trees from one repeat to the
next, each timing in a fresh process with ``PYTHONPATH`` at its tree and its own numba cache
(compiled once, before the first timed repeat)::

    python benchmarks/advance_throughput.py --trees OLD_TREE NEW_TREE --threads 1 2 --repeats 5

Scenes (periodic, no walls; a jammed FCC crystal of 2048 NiAl spheres, radii 10 um +- 2 %,
compressed to a mean overlap of about 0.5 % of the radius, so that every particle carries about
12 contacts):

- ``friction``: Hertz-Mindlin with friction and rotation (``pair_pass``);
- ``sintering``: the same above the switch temperature (``pair_pass_sinter``, Maxwell contacts).

Each process builds the scene, runs a warm-up, then times ``--steps`` steps three times and
reports the median, per second of wall time and per second of its own CPU time (on a shared host
the CPU time of a one-thread run is the steadier measure); the table gives the medians over the
repeats, per tree, and the ratio new / old of the throughput (> 1: the new tree is faster).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path


def fcc_scene(kind, cells=8, seed=0):
    import numpy as np

    from multisinter.dem.material import T_SINTER, get_material
    from multisinter.dem.simulation import ContactModel, Simulation

    m = get_material()
    r0 = 10e-6
    a = 2.0 * math.sqrt(2.0) * r0 * (1.0 - 0.005)  # nearest neighbours at 2 r0 (1 - 0.5 %)
    base = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    g = np.stack(np.meshgrid(*[np.arange(cells)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    pos = ((g[:, None, :] + base[None, :, :]).reshape(-1, 3) + 0.25) * a
    rng = np.random.default_rng(seed)
    rad = r0 * (1.0 + 0.02 * (rng.random(len(pos)) - 0.5))
    H = np.eye(3) * cells * a
    sim = Simulation(
        pos,
        rad,
        m,
        ContactModel("hertz", friction=0.02 if kind == "friction" else 0.0),
        H=H,
        periodic=[True] * 3,
        overlap_limit=None,
    )
    if kind == "sintering":
        sim.run(
            20
        )  # the step control brings dt below the damped limit of the caged particles first
        sim.enable_sintering()
        sim.set_temperature(T_SINTER)
    return sim


def worker(kind, steps):
    sim = fcc_scene(kind)
    sim.run(200)  # compile (or load from the cache) and start the threads
    wall, cpu = [], []
    for _ in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        sim.run(steps)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {
        "steps_per_s": steps / statistics.median(wall),
        "steps_per_cpu_s": steps / statistics.median(cpu),
        "n": len(sim.radius),
        "contacts": sim.n_contacts,
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trees", nargs=2, type=Path, metavar=("OLD", "NEW"))
    p.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    p.add_argument("--kinds", nargs="+", default=["friction", "sintering"])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--cache", type=Path, default=Path("/tmp/advance-throughput-cache"))
    p.add_argument("--worker", nargs=2, metavar=("KIND", "STEPS"), help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker:
        print(json.dumps(worker(a.worker[0], int(a.worker[1]))))
        return 0
    res = {}
    for rep in range(a.repeats + 1):  # repeat 0 compiles into the caches and is not counted
        for th in a.threads:
            for kind in a.kinds:
                order = a.trees if rep % 2 == 0 else a.trees[::-1]
                for tree in order:
                    env = dict(
                        os.environ,
                        PYTHONPATH=str(tree.resolve()),
                        NUMBA_NUM_THREADS=str(th),
                        NUMBA_CACHE_DIR=str(a.cache / tree.name),
                    )
                    out = subprocess.run(
                        [
                            sys.executable,
                            str(Path(__file__).resolve()),
                            "--worker",
                            kind,
                            str(a.steps),
                        ],
                        env=env,
                        cwd=str(tree),
                        capture_output=True,
                        text=True,
                    )
                    if out.returncode:
                        raise RuntimeError(out.stderr)
                    r = json.loads(out.stdout.strip().splitlines()[-1])
                    if rep:
                        res.setdefault((th, kind, str(tree)), []).append(r)
                    print(
                        f"rep {rep} threads {th} {kind:9s} {tree}: {r['steps_per_s']:.1f} steps/s "
                        "wall, "
                        f"{r['steps_per_cpu_s']:.1f} steps per CPU s (N {r['n']}, contacts "
                        f"{r['contacts']})",
                        flush=True,
                    )
    print(
        "\nmedians over the repeats; wall: steps per second of wall time, CPU: per second of "
        "process CPU time"
        "\n\n| threads | scene | old wall | new wall | new / old | old CPU | new CPU | new / old |"
        "\n|---|---|---|---|---|---|---|---|"
    )
    for th in a.threads:
        for kind in a.kinds:
            row = []
            for key in ("steps_per_s", "steps_per_cpu_s"):
                o = statistics.median(r[key] for r in res[(th, kind, str(a.trees[0]))])
                n = statistics.median(r[key] for r in res[(th, kind, str(a.trees[1]))])
                row += [f"{o:.1f}", f"{n:.1f}", f"{n / o:.3f}"]
            print(f"| {th} | {kind} | " + " | ".join(row) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
