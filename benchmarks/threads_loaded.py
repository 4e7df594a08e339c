"""One and two numba threads on an idle and on a loaded host (issue 17: two threads never slower
than
one on a loaded host).

Scenes: the jammed FCC crystal of ``advance_throughput.py`` (2048 NiAl spheres, ~12 contacts each),
``friction`` (Hertz-Mindlin, rotation) and ``sintering`` (Maxwell contacts above the switch).
Host states: ``idle`` and ``loaded`` (one extra process spinning in a Python loop for the whole
measurement: one of the two cores busy, as when another engineer's job runs). Configurations (each
in a fresh process, since numba reads the threading layer and OpenMP its wait policy at start):

- ``fixed``: numba's OpenMP layer as it comes (``MULTISINTER_THREADS=fixed``), the code before
  :mod:`dem.threads`;
- ``passive``: the same with ``OMP_WAIT_POLICY=PASSIVE`` (idle OpenMP threads sleep instead of
  spinning);
- ``workqueue``: numba's own threading layer (``NUMBA_THREADING_LAYER=workqueue``);
- ``adaptive``: :mod:`dem.threads` (the default): the thread count of every kernel call from the
  host's idle cores.

Each process builds the scene, runs a warm-up on both counts, then alternates ``--rounds`` times a
timed run of ``--steps`` steps on one thread and one with two threads requested (numba's count; the
adaptive rule may use fewer), the order swapped every round. The ratio two / one of the medians is
that of one process (> 1: two threads faster); the table gives its median and lowest value over
``--repeats`` processes::

    python benchmarks/threads_loaded.py                 # writes benchmarks/results/
    python benchmarks/threads_loaded.py --quick         # 1 repeat, friction only, 300 steps
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CONFIGS = {
    "fixed": {"MULTISINTER_THREADS": "fixed"},
    "passive": {"MULTISINTER_THREADS": "fixed", "OMP_WAIT_POLICY": "PASSIVE"},
    "workqueue": {"MULTISINTER_THREADS": "fixed", "NUMBA_THREADING_LAYER": "workqueue"},
    "adaptive": {"MULTISINTER_THREADS": "adaptive"},
}
SPIN = "import time\nt = time.time() + {s}\nwhile time.time() < t:\n    pass\n"


def worker(kind, steps, rounds):
    """One process: the scene, then ``rounds`` alternations of a timed run on one thread and one
    with
    two threads requested (the order swapped every round), medians per count: the ratio compares
    runs of the same process in the same minutes."""
    sys.path.insert(0, str(HERE))
    import numba
    from advance_throughput import fcc_scene

    from multisinter.dem.threads import POLICY

    sim = fcc_scene(kind)
    for th in (2, 1):
        numba.set_num_threads(th)
        sim.run(200)  # compile (or load from the cache) and start the threads
    wall = {1: [], 2: []}
    used = set()
    for k in range(rounds):
        for th in (1, 2) if k % 2 == 0 else (2, 1):
            numba.set_num_threads(th)
            t0 = time.perf_counter()
            sim.run(steps)
            wall[th].append(time.perf_counter() - t0)
            if th == 2 and POLICY.choice is not None:
                used.add(POLICY.choice)
    return {
        "steps_per_s_1": steps / statistics.median(wall[1]),
        "steps_per_s_2": steps / statistics.median(wall[2]),
        "ratio": statistics.median(wall[1]) / statistics.median(wall[2]),
        "threads_used": sorted(used),
        "other_cores_last": POLICY.other_cores,
        "layer": numba.threading_layer(),
    }


def one(config, kind, steps, rounds, cache):
    env = dict(
        os.environ,
        PYTHONPATH=str(ROOT),
        NUMBA_NUM_THREADS="2",
        NUMBA_CACHE_DIR=str(cache / config),
        **CONFIGS[config],
    )
    out = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--worker", kind, str(steps), str(rounds)],
        env=env,
        cwd=str(ROOT),
        capture_output=True,
        text=True,
    )
    if out.returncode:
        raise RuntimeError(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    p.add_argument("--kinds", nargs="+", default=["friction", "sintering"])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--cache", type=Path, default=Path("/tmp/threads-loaded-cache"))
    p.add_argument("--out", type=Path, default=HERE / "results" / "threads_loaded.md")
    p.add_argument(
        "--rounds", type=int, default=7, help="alternations of 1 and 2 threads per process"
    )
    p.add_argument("--worker", nargs=3, metavar=("KIND", "STEPS", "ROUNDS"), help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker:
        print(json.dumps(worker(a.worker[0], int(a.worker[1]), int(a.worker[2]))))
        return 0
    if a.quick:
        a.repeats, a.kinds, a.steps, a.rounds = 1, ["friction"], 300, 3
        a.out = a.out.with_name(a.out.stem + "_quick.md")
    t_start = time.perf_counter()
    for c in a.configs:  # compile every configuration into its cache first (not timed)
        for kind in a.kinds:
            one(c, kind, 10, 1, a.cache)
    res = {}
    for load in ("idle", "loaded"):
        spinner = None
        if load == "loaded":
            spinner = subprocess.Popen([sys.executable, "-c", SPIN.format(s=3600)])
            time.sleep(1.0)
        try:
            for rep in range(a.repeats):
                for c in a.configs:
                    for kind in a.kinds:
                        r = one(c, kind, a.steps, a.rounds, a.cache)
                        res.setdefault((load, c, kind), []).append(r)
                        print(
                            f"{load:6s} rep {rep} {c:9s} {kind:9s}: 1 thread "
                            f"{r['steps_per_s_1']:8.1f}, 2 requested "
                            f"{r['steps_per_s_2']:8.1f} steps/s, ratio {r['ratio']:.2f} (threads "
                            "used "
                            f"{r['threads_used']}, other {r['other_cores_last']:.2f} cores, layer "
                            f"{r['layer']})",
                            flush=True,
                        )
        finally:
            if spinner is not None:
                spinner.kill()
                spinner.wait()
    rows = []
    for load in ("idle", "loaded"):
        for c in a.configs:
            for kind in a.kinds:
                rr = res[(load, c, kind)]
                used = sorted({u for r in rr for u in r["threads_used"]})
                rows.append(
                    (
                        load,
                        c,
                        kind,
                        statistics.median(r["steps_per_s_1"] for r in rr),
                        statistics.median(r["steps_per_s_2"] for r in rr),
                        statistics.median(r["ratio"] for r in rr),
                        min(r["ratio"] for r in rr),
                        used,
                        rr[0]["layer"],
                    )
                )
    L = [
        "# One and two numba threads on an idle and a loaded host (issue 17)",
        "",
        f"Command: `python benchmarks/threads_loaded.py{' --quick' if a.quick else ''}`; "
        f"{os.cpu_count()} CPUs; "
        f"{a.repeats} processes per row; in each, {a.rounds} alternations of a run of {a.steps} "
        "steps on one "
        "thread and one with two requested (medians per count; the ratio is that of one process, "
        "so the "
        "process-to-process scatter of a shared host, ~20 % here, does not enter it). Scene: the "
        "2048-sphere "
        "jammed FCC crystal of `advance_throughput.py`. Loaded: one other process spins on a core "
        "throughout. "
        "Configurations: see the script's docstring (`fixed` is the code before `dem.threads`, "
        "`adaptive` the "
        "default now).",
        "",
        "| host | configuration | scene | 1 thread [steps/s] | 2 requested [steps/s] | 2 / 1 "
        "(median) | 2 / 1 (lowest) "
        "| threads used (adaptive) | layer |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for load, c, kind, s1, s2, r, rmin, used, layer in rows:
        L.append(
            f"| {load} | {c} | {kind} | {s1:.1f} | {s2:.1f} | {r:.2f} | {rmin:.2f} | "
            f"{', '.join(map(str, used)) if c == 'adaptive' else '-'} | {layer} |"
        )
    worst = min(
        (rmin for load, c, kind, s1, s2, r, rmin, *_ in rows if c == "adaptive"),
        default=float("nan"),
    )
    L += [
        "",
        "- adaptive: the lowest 2 / 1 ratio of any process, both host states and scenes: "
        f"{worst:.2f} "
        "(the issue: two threads never slower than one).",
        f"- wall {time.perf_counter() - t_start:.0f} s.",
        "",
    ]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(L))
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    sys.exit(main())
