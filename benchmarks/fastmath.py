"""What fast-math buys the DEM kernels, and what it costs in reproducibility.

The two pair kernels (``dem.kernels.kv_pairs``, ``sinter_pairs``) are compiled with the
flags of ``dem.kernels.FASTMATH``. This script makes two copies of ``dem/`` in a temporary folder
that differ only in that line (``FASTMATH = False`` and the former set
``{"nsz", "arcp", "contract", "afn", "reassoc"}``), each with its own numba cache, and in each:

* ``friction``: a jammed periodic packing of ``--n`` particles (5-10 um radii, solid fraction 0.645,
  coordination about 6; Hertz-Mindlin, friction 0.3,
  rotation), ``--steps`` steps under slow isotropic compression (the ``pair_pass`` path);
* ``sintering``: the same packing at 1400 C with the Maxwell sintering contact under
  hydrostatic compression (the ``pair_pass_sinter`` path).

Timing: wall time of ``Simulation.run`` after a warm-up run (compilation excluded), one numba
thread, ``--repeats`` alternating runs of the two variants (median). Trajectory: the relative
difference of the positions after the timed steps between the two variants, which is what a
compiler or library change does to a chaotic packing as well.

    python benchmarks/fastmath.py                 # N = 2000, 2000 steps, 5 repeats
    python benchmarks/fastmath.py --n 500 --steps 500 --repeats 3

Writes ``benchmarks/out/fastmath.md`` (and prints it).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OLD_FLAGS = '{"nsz", "arcp", "contract", "afn", "reassoc"}'

WORKER = r"""
import json, sys, time
import numpy as np
from multisinter.dem.material import get_material
from multisinter.dem.scenes import periodic_packing
from multisinter.dem.simulation import ContactModel, Simulation
from multisinter.dem import kernels
n, steps, case = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
mat = get_material()
pos, rad, H = periodic_packing(n, seed=7, distribution="uniform", r_min=6e-6, r_max=10e-6,
                               solid_fraction=0.645, relax_steps=2000)
sim = Simulation(pos, rad, mat, ContactModel("hertz", friction=0.3, rotation=True), H=H,
                 periodic=[True] * 3)
if case == "sintering":
    sim.enable_sintering(time_scaling=1e3)
    sim.set_temperature(1673.15)
sim.set_velocity_gradient(np.diag([-1.0, -1.0, -1.0]) * 1e-6 / sim.dt)  # strain 1e-6 per step
sim.run(200)  # compile (or load) and start
t0 = time.perf_counter()
sim.run(steps)
wall = time.perf_counter() - t0
print(json.dumps({"wall": wall, "pos": sim.pos.ravel().tolist(), "flags": str(kernels.FASTMATH)}))
"""


def variant(tmp: Path, name: str, flags: str) -> dict:
    root = tmp / name
    shutil.copytree(ROOT / "dem", root / "dem", ignore=shutil.ignore_patterns("__pycache__"))
    k = root / "dem" / "kernels.py"
    text = k.read_text()
    line = next(ln for ln in text.splitlines() if ln.startswith("FASTMATH ="))
    k.write_text(text.replace(line, f"FASTMATH = {flags}", 1))
    env = dict(
        os.environ, PYTHONPATH=str(root), NUMBA_CACHE_DIR=str(root / "cache"), NUMBA_NUM_THREADS="1"
    )
    return {"name": name, "env": env, "flags": flags}


def run(v, n, steps, case):
    out = subprocess.run(
        [sys.executable, "-c", WORKER, str(n), str(steps), case],
        env=v["env"],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "fastmath.md"))
    a = ap.parse_args(argv)
    import numpy as np

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        vs = [variant(Path(tmp), "strict", "False"), variant(Path(tmp), "fastmath", OLD_FLAGS)]
        for case in ("friction", "sintering"):
            walls = {v["name"]: [] for v in vs}
            pos = {}
            for _ in range(a.repeats):
                for v in vs:
                    r = run(v, a.n, a.steps, case)
                    walls[v["name"]].append(r["wall"])
                    pos[v["name"]] = np.asarray(r["pos"])
            med = {k: statistics.median(w) for k, w in walls.items()}
            scale = float(np.abs(pos["strict"]).max())
            diff = float(np.abs(pos["strict"] - pos["fastmath"]).max()) / scale
            rows.append(
                (case, med["strict"], med["fastmath"], med["strict"] / med["fastmath"], diff)
            )
    lines = [
        f"# fast-math in the pair kernels (N = {a.n}, {a.steps} steps, 1 thread, median of "
        f"{a.repeats})",
        "",
        f"`python benchmarks/fastmath.py --n {a.n} --steps {a.steps} --repeats {a.repeats}`",
        "",
        "| case | strict [s] | fastmath [s] | strict / fastmath | max position difference / cell |",
        "|---|---|---|---|---|",
    ]
    lines += [f"| {c} | {s:.3f} | {f:.3f} | {r:.3f} | {d:.2e} |" for c, s, f, r, d in rows]
    text = "\n".join(lines) + "\n"
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
