"""DEM throughput before and after a change: two commits of this repository, interleaved in one run.

Issue 14 asks that a redesign does not make the engine slower: the throughput of the commit
after it divided by that of the commit before, median of repeats, at least 0.98 on one and on
two threads. Timings on a shared host are noisy, so the two commits are measured in the same
run, alternately (round k runs BEFORE then AFTER, round k+1 AFTER then BEFORE), each timed run in
a fresh process that imports the commit's own tree (a ``git worktree``), and the ratio is taken
of the medians::

    python benchmarks/throughput_before_after.py --commits cffd0f0 HEAD
    python benchmarks/throughput_before_after.py --commits A B --threads 1 --rounds 3 \
        --cases jammed_mono

Cases (all on the same packing for both commits, built once by the current tree and cached
under ``benchmarks/out/throughput_before_after/``):

* ``jammed_mono``: a periodic cube of ``--n`` monodisperse NiAl spheres (r = 10 um) compressed to
  a solid fraction of 0.64, Hertz normal law with damping, Mindlin tangential spring, friction
  0.02, rotation (the explicit kernel ``pair_pass``);
* ``jammed_poly``: the same with radii uniform in 5-15 um at 0.66;
* ``sintering``: the mono packing with the sintering contact state machine, heated slowly across
  the switch temperature during the warm-up (every contact then a Maxwell contact,
  ``pair_pass_sinter``), paper law, time scaling 1.

Each timed process builds the simulation, runs ``--warmup`` steps (numba compilation, loaded
from the commit's own numba cache after the first process, and thread start), then times
``Simulation.run(steps)`` with ``steps`` = ``--particle-steps`` / N. Throughput is
particle-steps per second of wall time. Threads: ``NUMBA_NUM_THREADS``. The table also gives
the host's 1-minute load average at each timed run, so that a noisy round can be recognised.

Writes ``benchmarks/results/throughput_before_after.md`` (or ``--md``) and the raw timings as
JSON next to it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out" / "throughput_before_after"
CASES = ("jammed_mono", "jammed_poly", "sintering")

# what a timed process runs inside the commit's tree: public API only (Simulation, ContactModel,
# get_material, enable_sintering, set_temperature), present in every commit compared
WORKER = r"""
import importlib, json, os, sys, time
import numpy as np
# the commit's own code (cwd is its tree): the multisinter namespace, or the top-level packages
# of a tree from before it
ns = "multisinter." if os.path.isfile("multisinter/__init__.py") else ""
get_material = importlib.import_module(ns + "dem.material").get_material
simulation = importlib.import_module(ns + "dem.simulation")
ContactModel, Simulation = simulation.ContactModel, simulation.Simulation

case, pack, warmup, psteps = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
z = np.load(pack)
mat = get_material(friction=0.02, damping_ratio=0.9)
sim = Simulation(z["positions"], z["radii"], mat, ContactModel("hertz"), H=z["H"],
                 periodic=[True] * 3, safety=0.2, overlap_limit=None)
if case == "sintering":
    # cross the switch temperature during the warm-up, heating slowly: every contact in compression
    # becomes a Maxwell contact carrying its elastic force over (force continuity)
    sim.enable_sintering(time_scaling=1.0, law="paper")
    Ts = mat.T_switch
    sim.set_temperature(Ts - 0.01, rate=0.02 / (warmup * sim.dt))
sim.run(warmup)
if case == "sintering":
    assert sim.sintering_active, "the warm-up did not reach the switch temperature"
n = len(sim.radius)
steps = max(1, int(psteps / n))
t0 = time.perf_counter()
c0 = time.process_time()
sim.run(steps)
wall = time.perf_counter() - t0
print("RESULT " + json.dumps({"n": n, "steps": steps, "wall_s": wall,
                              "cpu_s": time.process_time() - c0,
                              "particle_steps_per_s": n * steps / wall, "load1": os.getloadavg()[0],
                              "contacts": int(sim.n_contacts)}))
"""


def packing(case: str, n: int, seed: int = 0) -> Path:
    """The case's packing (positions, radii, H) as .npz, made once by the current tree."""
    kind = "poly" if case == "jammed_poly" else "mono"
    path = OUT / f"pack_{kind}_n{n}_s{seed}.npz"
    if path.exists():
        return path
    sys.path.insert(0, str(ROOT))
    import numpy as np

    from multisinter.dem.scenes import periodic_packing

    kw = (
        dict(distribution="uniform", r_min=5e-6, r_max=15e-6, solid_fraction=0.66)
        if kind == "poly"
        else dict(distribution="monodisperse", radius=10e-6, solid_fraction=0.64)
    )
    t0 = time.perf_counter()
    pos, rad, H = periodic_packing(n, seed=seed, **kw)
    OUT.mkdir(parents=True, exist_ok=True)
    np.savez(path, positions=pos, radii=rad, H=H)
    print(f"packing {path.name}: {time.perf_counter() - t0:.0f} s", flush=True)
    return path


def worktree(commit: str, work: Path) -> tuple[str, Path]:
    sha = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", commit], check=True, capture_output=True, text=True
    ).stdout.strip()
    tree = work / sha[:12]
    if not tree.exists():
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), sha],
            check=True,
            capture_output=True,
        )
    return sha, tree


def timed(
    tree: Path, cache: Path, case: str, pack: Path, threads: int, warmup: int, psteps: float
) -> dict:
    env = dict(
        os.environ, PYTHONPATH=str(tree), NUMBA_NUM_THREADS=str(threads), NUMBA_CACHE_DIR=str(cache)
    )
    p = subprocess.run(
        [sys.executable, "-c", WORKER, case, str(pack), str(warmup), str(psteps)],
        env=env,
        cwd=str(tree),
        capture_output=True,
        text=True,
    )
    if p.returncode != 0:
        raise RuntimeError(
            f"timed run failed in {tree} ({case}, {threads} threads):\n{p.stderr[-3000:]}"
        )
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT ") :])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--commits", nargs=2, required=True, metavar=("BEFORE", "AFTER"))
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--n", type=int, default=2000, help="particles (default 2000)")
    ap.add_argument("--rounds", type=int, default=5, help="timed runs per commit and case (median)")
    ap.add_argument("--warmup", type=int, default=200, help="steps before the timed run")
    ap.add_argument("--particle-steps", type=float, default=4e6, help="work per timed run")
    ap.add_argument(
        "--md", type=Path, default=ROOT / "benchmarks" / "results" / "throughput_before_after.md"
    )
    ap.add_argument(
        "--work", type=Path, default=None, help="folder for the worktrees and numba caches"
    )
    a = ap.parse_args(argv)
    work = a.work or Path(tempfile.mkdtemp(prefix="tput-"))
    work.mkdir(parents=True, exist_ok=True)
    trees = [worktree(c, work) for c in a.commits]
    raw = []
    rows = []
    for case in a.cases:
        pack = packing(case, a.n)
        for threads in a.threads:
            per = {0: [], 1: []}
            for r in range(a.rounds):
                order = (0, 1) if r % 2 == 0 else (1, 0)
                for k in order:
                    sha, tree = trees[k]
                    res = timed(
                        tree,
                        work / f"nb-{sha[:12]}",
                        case,
                        pack,
                        threads,
                        a.warmup,
                        a.particle_steps,
                    )
                    res.update(case=case, threads=threads, round=r, commit=a.commits[k], sha=sha)
                    raw.append(res)
                    per[k].append(res)
                    print(
                        f"{case} {threads}T round {r} {a.commits[k]}: "
                        f"{res['particle_steps_per_s']:.3g} "
                        f"particle-steps/s (load {res['load1']:.2f})",
                        flush=True,
                    )
            m0 = statistics.median(x["particle_steps_per_s"] for x in per[0])
            m1 = statistics.median(x["particle_steps_per_s"] for x in per[1])
            pair = [
                b["particle_steps_per_s"] / f["particle_steps_per_s"]
                for f, b in zip(per[0], per[1])
            ]
            rows.append(
                dict(
                    case=case,
                    threads=threads,
                    n=per[0][0]["n"],
                    contacts=per[0][0]["contacts"],
                    before=m0,
                    after=m1,
                    ratio=m1 / m0,
                    round_min=min(pair),
                    round_max=max(pair),
                    load=statistics.median(x["load1"] for x in per[0] + per[1]),
                )
            )
    lines = [
        f"# DEM throughput: {a.commits[0]} ({trees[0][0][:12]}) against {a.commits[1]} "
        f"({trees[1][0][:12]})",
        "",
        f"Command: `python benchmarks/throughput_before_after.py --commits {a.commits[0]} "
        f"{a.commits[1]}"
        f" --rounds {a.rounds}` ({a.n} particles, {a.particle_steps:.3g} particle-steps per timed "
        "run, "
        "interleaved, a fresh process per timed run).",
        "",
        "| case | threads | particles | contacts | before [particle-steps/s] | after "
        "[particle-steps/s] "
        "| ratio of medians | per-round ratio, min-max | median load |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['threads']} | {r['n']} | {r['contacts']} | {r['before']:.4g} | "
            f"{r['after']:.4g} "
            f"| **{r['ratio']:.3f}** | {r['round_min']:.3f}-{r['round_max']:.3f} | {r['load']:.2f} "
            "|"
        )
    worst = min(r["ratio"] for r in rows)
    lines += ["", f"Lowest ratio of medians: **{worst:.3f}** (issue 14 asks for >= 0.98)."]
    a.md.parent.mkdir(parents=True, exist_ok=True)
    a.md.write_text("\n".join(lines) + "\n")
    a.md.with_suffix(".json").write_text(json.dumps(raw, indent=1))
    print("\n".join(lines))
    for _, tree in trees:
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
            capture_output=True,
        )
    return 0 if worst >= 0.98 else 1


if __name__ == "__main__":
    sys.exit(main())
