"""Wall time of the README's main job, from an empty numba cache, for several checkouts in turn.

Each TREE is a clone of the project with its own virtual environment in ``TREE/.venv`` (made by
the README's first command: ``python3 -m venv .venv && . .venv/bin/activate && python3 -m pip
install -e .``). Each repeat deletes the tree's numba cache files (``__pycache__/*.nbi``,
``*.nbc``, the compile locks), then runs ``multisinter multiscale
workflows/scenes/multiscale_nial_30MPa.toml -o DIR`` in it, with neither ``NUMBA_NUM_THREADS``
nor ``NUMBA_CACHE_DIR`` set, as a fresh machine would. The trees alternate within a repeat, so
that the host's drift (this 2-core host's speed changes by 30-40 % within minutes) falls on all of
them alike; compare the ratios of the medians.

    python benchmarks/main_job_time.py /tmp/old /tmp/new --repeats 2

Writes ``benchmarks/results/main_job_time.md``: per run the command's wall time, the workflow's
own (``done in``), the RVE sweep's, and the end-of-hold densities of both chains.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "main_job_time.md"
CMD = "multisinter multiscale workflows/scenes/multiscale_nial_30MPa.toml -o {out}"


def _clear_cache(tree: Path):
    for pat in ("*.nbi", "*.nbc", "*.compiling", "*.nbi.lock"):
        for p in tree.rglob(pat):
            if ".venv" not in p.parts:
                p.unlink()


def run_once(tree: Path, out: Path) -> dict:
    _clear_cache(tree)
    shutil.rmtree(out, ignore_errors=True)
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_NUM_THREADS", "NUMBA_CACHE_DIR")}
    env["PATH"] = f"{tree / '.venv' / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(tree / ".venv")
    t0 = time.perf_counter()
    p = subprocess.run(
        CMD.format(out=out), shell=True, cwd=tree, env=env, capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{tree}: the main job failed:\n{p.stderr[-3000:]}")
    text = p.stdout + p.stderr
    log = (out / "run.log").read_text()
    done = re.search(r"done in ([0-9.]+) s", text)
    sweep = re.search(r"rve: 10 tasks, 10 computed.*?\(([0-9.]+) s\)", log)
    holds = re.findall(r"end of hold: mean relative density ([0-9.]+)", text)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=tree, capture_output=True, text=True
    ).stdout.strip()
    return {
        "tree": str(tree),
        "commit": commit,
        "command_s": wall,
        "workflow_s": float(done.group(1)) if done else None,
        "sweep_s": float(sweep.group(1)) if sweep else None,
        "holds": " / ".join(holds),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trees", nargs="+", type=Path, help="clones with a .venv each")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("/tmp/main_job_time"))
    a = ap.parse_args()
    rows = []
    for rep in range(a.repeats):
        for k, tree in enumerate(a.trees):
            r = run_once(tree.resolve(), a.out / f"run_{rep}_{k}")
            r["repeat"] = rep
            rows.append(r)
            print(r, flush=True)
    lines = [
        "# The main job's wall time from an empty numba cache (issue 17)",
        "",
        f"`python benchmarks/main_job_time.py {' '.join(str(t) for t in a.trees)} --repeats "
        f"{a.repeats}`; "
        f"{time.strftime('%Y-%m-%d %H:%M')}; host: {os.cpu_count()} cores (shared, drifting). The "
        "README's main-job "
        "command in each clone (its own venv; the install is not timed), the numba cache deleted "
        "before each run.",
        "",
        "| repeat | commit | command [s] | workflow [s] | RVE sweep [s] | end of hold (main / "
        "comparison) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['repeat']} | {r['commit']} | {r['command_s']:.1f} | {r['workflow_s']:.1f} | "
            f"{r['sweep_s']:.1f} | {r['holds']} |"
        )
    lines += [
        "",
        "| commit | runs | command median [s] | workflow median [s] | RVE sweep median [s] |",
        "|---|---|---|---|---|",
    ]
    for tree in a.trees:
        rs = [r for r in rows if r["tree"] == str(tree.resolve())]
        lines.append(
            f"| {rs[0]['commit']} | {len(rs)} | "
            f"{statistics.median(r['command_s'] for r in rs):.1f} | "
            f"{statistics.median(r['workflow_s'] for r in rs):.1f} | "
            f"{statistics.median(r['sweep_s'] for r in rs):.1f} |"
        )
    OUT.write_text("\n".join(lines) + "\n")
    print(OUT)


if __name__ == "__main__":
    main()
