"""Wall time of ``benchmarks/fe2_comparison.py`` for several checkouts and RVE schemes, same host.

The FE^2 comparison benchmark's own table gives each run's wall time on the host it ran on, and
this project's hosts differ by up to 3x in speed: a ratio against a number from another day is not
a measurement. This script runs the benchmark (the whole of it, with the stability runs) for each
configuration in turn, alternating within each repeat so that the host's drift falls on all of them
alike, and writes the medians and their ratios to the first configuration.

A configuration is ``TREE[:ARGS]``: a checkout of the project (a ``git worktree`` of an older
commit, or this one) and the arguments for its ``benchmarks/fe2_comparison.py`` (comma-separated).
Every run uses this interpreter with ``PYTHONPATH=TREE`` (it takes precedence over an editable
install, here and in the dask workers), one numba thread per process, and a warm numba cache
(``--warmup`` runs each configuration once first, not counted). A tree whose benchmark knows
``--stem`` writes to ``results/fe2_speed_tmp.*`` (removed afterwards); an older one overwrites its
own ``results/fe2_comparison.*`` (use a worktree).

``--reference-repeats N`` also times the reference run (a) alone, N times in one cluster per
configuration after a first run (the whole benchmark's (a) is one run on a host whose speed drifts
by 10-20 % between runs; this gives its median).

    git worktree add /tmp/base 7ba9200   # the code before issue 17
    python benchmarks/fe2_comparison_speed.py /tmp/base . .:--integrator,implicit \\
        .:--integrator,implicit,--implicit-tol,0.2 --repeats 2 --warmup --reference-repeats 5

Writes ``benchmarks/results/fe2_comparison_speed.md``: per configuration the commit, the whole
benchmark's wall time, that of the reference run (a) and of the other FE^2 runs, the ratios, and
(a)'s final mean density and punch travel (the answer the speed must not change beyond the
benchmark's uncertainty); with ``--reference-repeats`` the medians of (a) alone.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "fe2_comparison_speed.md"
RUN_LINE = re.compile(
    r"^(\(a\) FE2 k=\d+|\(a\) FE2 k=\d+, dt_max / 2|FE2 k=\d+|\(b\) adaptive k=\d+|"
    r"FE2 k=\d+ explicit|frictionless \d) ([0-9.]+)",
    re.M,
)


def parse_config(text: str) -> tuple[Path, list[str]]:
    """``TREE[:ARGS]`` -> (tree, argument list)."""
    tree, _, args = text.partition(":")
    path = Path(tree).resolve()
    if not (path / "benchmarks" / "fe2_comparison.py").is_file():
        raise SystemExit(f"{path} has no benchmarks/fe2_comparison.py")
    return path, [a for a in args.split(",") if a]


def run_once(tree: Path, args: list[str]) -> dict:
    """One whole run of the tree's benchmark: wall times and (a)'s answer."""
    bench = tree / "benchmarks" / "fe2_comparison.py"
    has_stem = "--stem" in bench.read_text()
    stem = (
        "fe2_speed_tmp"
        if has_stem
        else ("fe2_comparison" if "implicit" not in args else "fe2_comparison_implicit")
    )
    cmd = [sys.executable, "-u", str(bench), *args] + (["--stem", stem] if has_stem else [])
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    env.pop("NUMBA_CACHE_DIR", None)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{tree} {args}: the benchmark failed:\n{p.stderr[-3000:]}")
    runs = {}
    for name, t in RUN_LINE.findall(p.stdout):
        runs[name] = float(t)
    md = tree / "benchmarks" / "results" / f"{stem}.md"
    row = re.search(r"^\| \(a\) FE2 k=\d+ \| ([0-9.]+) \| ([0-9.]+) \|", md.read_text(), re.M)
    if has_stem:
        for ext in (".md", ".png"):
            (tree / "benchmarks" / "results" / f"{stem}{ext}").unlink(missing_ok=True)
    a_name = next(k for k in runs if k.startswith("(a)") and "dt_max" not in k)
    return {
        "whole_s": wall,
        "a_s": runs[a_name],
        "fe2_s": sum(runs.values()),
        "density": float(row.group(1)),
        "travel_mm": float(row.group(2)),
    }


# the reference run (a) alone, in one dask cluster: a first run (the workers' numba loads), then the
# timed ones; the same scene and call as fe2_comparison.py's (a), for any tree that has run_fe2
REFERENCE_DRIVER = """
import json, sys


def main():
    from multisinter.dem.schedule import ProcessSchedule, Stage
    from multisinter.fem import DieConfig
    from multisinter.workflows.fe2 import RVESpec, initial_state, run_fe2
    from multisinter.workflows.sweep import dask_client
    opts = json.loads(sys.argv[1])
    T, P = 1673.15, 30e6
    sched = ProcessSchedule((Stage("sintering", 3.0, T, T, P, P),))
    cfg = DieConfig(nr=4, nz=2, wall_friction=0.3)
    kw = {} if opts["integrator"] == "explicit" else dict(integrator=opts["integrator"],
                                                          implicit_tol=opts["implicit_tol"])
    spec = RVESpec.from_packing(250, seed=0, **kw)
    start = initial_state(spec, T, P, 0.3)
    times = []
    with dask_client(n_workers=2, verbose=False, dashboard=False) as client:
        for _ in range(opts["repeats"] + 1):
            ds = run_fe2(spec, sched, cfg, initial=start, client=client, n_clusters=2)
            times.append(float(ds.attrs["wall_time_s"]))
    travel = 1e3 * float(ds["height"].values[0] - ds["height"].values[-1])
    print("RESULT " + json.dumps({"times": times[1:], "first_s": times[0], "travel_mm": travel,
                                  "density": float(ds.mean_relative_density[-1])}))


if __name__ == "__main__":
    main()
"""


def run_reference(tree: Path, args: list[str], repeats: int) -> dict:
    """(a) alone ``repeats`` times in one cluster (after a first run), with the configuration's
    ``--integrator`` and ``--implicit-tol`` (fe2_comparison.py's defaults otherwise)."""
    opts = {"integrator": "explicit", "implicit_tol": 0.05, "repeats": int(repeats)}
    for flag, key, conv in (
        ("--integrator", "integrator", str),
        ("--implicit-tol", "implicit_tol", float),
    ):
        if flag in args:
            opts[key] = conv(args[args.index(flag) + 1])
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    env.pop("NUMBA_CACHE_DIR", None)
    with tempfile.TemporaryDirectory() as tmp:
        driver = Path(tmp) / "fe2_reference_driver.py"
        driver.write_text(REFERENCE_DRIVER)
        p = subprocess.run(
            [sys.executable, str(driver), json.dumps(opts)],
            cwd=tree,
            env=env,
            capture_output=True,
            text=True,
        )
    if p.returncode != 0:
        raise RuntimeError(f"{tree} {args}: the reference driver failed:\n{p.stderr[-3000:]}")
    line = next(x for x in p.stdout.splitlines() if x.startswith("RESULT "))
    return json.loads(line[len("RESULT ") :])


def _values(rows, key):
    return ", ".join(f"{x[key]:.4f}" for x in rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "configs", nargs="+", help="TREE[:ARG,ARG,...]; the first is the reference of the ratios"
    )
    ap.add_argument("--repeats", type=int, default=1, help="rounds of whole benchmarks (0: none)")
    ap.add_argument(
        "--warmup", action="store_true", help="run each configuration once first (numba's cache)"
    )
    ap.add_argument(
        "--reference-repeats",
        type=int,
        default=0,
        help="also time the reference run (a) alone this many times per configuration, in one "
        "cluster after a first run, and report the medians (0: not)",
    )
    a = ap.parse_args(argv)
    if a.repeats < 0 or a.reference_repeats < 0 or a.repeats + a.reference_repeats == 0:
        raise SystemExit("--repeats and --reference-repeats must be >= 0, and not both 0")
    configs = [parse_config(c) for c in a.configs]
    if a.warmup:
        for tree, args in configs:
            print("warm-up", tree, " ".join(args), flush=True)
            run_once(tree, args)
    results = [[] for _ in configs]
    for r in range(a.repeats):
        for i, (tree, args) in enumerate(configs):
            res = run_once(tree, args)
            results[i].append(res)
            print(
                f"repeat {r} {tree} {' '.join(args)}: whole {res['whole_s']:.1f} s, (a) "
                f"{res['a_s']:.1f} s, "
                f"(a) density {res['density']:.4f}, travel {res['travel_mm']:.4f} mm",
                flush=True,
            )

    refs = []
    for tree, args in configs if a.reference_repeats else []:
        res = run_reference(tree, args, a.reference_repeats)
        refs.append(res)
        print(
            f"reference {tree} {' '.join(args)}: (a) median {statistics.median(res['times']):.2f} "
            "s of "
            f"{res['times']}, travel {res['travel_mm']:.4f} mm",
            flush=True,
        )

    def med(i, k):
        return statistics.median(x[k] for x in results[i])

    commits = [
        subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=tree, capture_output=True, text=True
        ).stdout.strip()
        for tree, _ in configs
    ]
    lines = [
        "# The FE2 comparison benchmark's wall time, same host, same run",
        "",
        f"Written by `python benchmarks/fe2_comparison_speed.py {' '.join(a.configs)} --repeats "
        f"{a.repeats}"
        f"{' --warmup' if a.warmup else ''} --reference-repeats {a.reference_repeats}` on "
        f"{time.strftime('%Y-%m-%d')} ({os.cpu_count()} cores; every process one numba thread, 2 "
        "dask "
        "workers; numba's cache warm). Ratios against the first row.",
    ]
    if a.repeats:
        lines += [
            "",
            f"**The whole benchmark**, medians of {a.repeats}. Whole: the command, from the "
            "interpreter's "
            "start to its exit (the dask cluster's start, the start state, the table's "
            "identification, every "
            "run, the plot). FE2 runs: the sum of the runs' own wall times ((a), dt_max / 2, k+1, "
            "(b), the "
            "explicit coupling, the two frictionless runs).",
            "",
            "| tree | commit | arguments | whole [s] | speed-up | (a) [s] | speed-up | FE2 runs "
            "[s] | speed-up "
            "| (a) final mean density | (a) punch travel [mm] |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for i, (tree, args) in enumerate(configs):
            lines.append(
                f"| {tree.name} | {commits[i]} | {' '.join(args) or '(defaults)'} | "
                f"{med(i, 'whole_s'):.1f} | {med(0, 'whole_s') / med(i, 'whole_s'):.2f} | "
                f"{med(i, 'a_s'):.2f} | {med(0, 'a_s') / med(i, 'a_s'):.2f} | "
                f"{med(i, 'fe2_s'):.1f} | "
                f"{med(0, 'fe2_s') / med(i, 'fe2_s'):.2f} | "
                f"{_values(results[i], 'density')} | {_values(results[i], 'travel_mm')} |"
            )
        lines += [
            "",
            "Every run:",
            "",
            "| tree | arguments | repeat | whole [s] | (a) [s] | FE2 runs [s] |",
            "|---|---|---|---|---|---|",
        ]
        for i, (tree, args) in enumerate(configs):
            for r, x in enumerate(results[i]):
                lines.append(
                    f"| {tree.name} | {' '.join(args) or '(defaults)'} | {r} | {x['whole_s']:.1f} "
                    "| "
                    f"{x['a_s']:.2f} | {x['fe2_s']:.1f} |"
                )
    if refs:
        m0 = statistics.median(refs[0]["times"])
        lines += [
            "",
            "**The reference run (a) alone** (the 4x2 mesh, mu_w 0.3, 3 s hold, k = 2, "
            "250-particle RVE), "
            f"{a.reference_repeats} times in one 2-worker cluster per configuration after a first "
            "run (the "
            "workers' numba loads; not counted), configurations in turn: its own wall time "
            "(`wall_time_s`).",
            "",
            "| tree | commit | arguments | (a) median [s] | speed-up | runs [s] | first run [s] "
            "| final mean density | punch travel [mm] |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for i, (tree, args) in enumerate(configs):
            r = refs[i]
            m = statistics.median(r["times"])
            lines.append(
                f"| {tree.name} | {commits[i]} | {' '.join(args) or '(defaults)'} | {m:.2f} | "
                f"{m0 / m:.2f} | "
                f"{', '.join(f'{t:.2f}' for t in r['times'])} | {r['first_s']:.2f} | "
                f"{r['density']:.4f} | "
                f"{r['travel_mm']:.4f} |"
            )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("\n".join(lines) + "\n")
    print(OUT)


if __name__ == "__main__":
    main()
