"""Speed against error of the time scaling in the full hot-pressing protocol (SPEC 4, issue 3):
wall time and final relative density over a range of target inertia numbers, the error measured
against the run with the smallest target (the run converged in the scaling factors).

    python benchmarks/sintering_speed_error.py [--n 1751] [--pressure 30e6] [--inertia 4e-3 2e-3 1e-3 5e-4 2.5e-4]

Writes `out/sintering_speed_error_N{n}.{md,png}`. Single-threaded by default (--threads).
"""
from __future__ import annotations

import argparse
import os
import time

import numba

from dem.material import get_material
from dem.scenes import generate_die_packing, hot_pressing
from dem.schedule import ProcessSchedule
from dem.simulation import ContactModel

HERE = os.path.dirname(os.path.abspath(__file__))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1751, help="particles (default 1751)")
    ap.add_argument("--pressure", type=float, default=30e6)
    ap.add_argument("--inertia", nargs="+", type=float, default=[4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4],
                    help="target inertia numbers; the smallest is the reference")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=os.path.join(HERE, "out"))
    a = ap.parse_args(argv)
    numba.set_num_threads(a.threads)
    os.makedirs(a.out, exist_ok=True)
    m = get_material()
    diam = 200e-6 if a.n >= 1000 else 120e-6  # smaller specimens: a 120 um die (wall ratio > 4)
    pk = generate_die_packing(a.n, diam, material=m, seed=0)
    sched = ProcessSchedule.hot_pressing(pressure=a.pressure)
    hot_pressing(pk, m, ContactModel("hertz"), schedule=ProcessSchedule.hot_pressing(pressure=a.pressure, hold=10.0),
                 n_output=1, inertia_target=1e-2)  # compile
    rows = []
    for I in sorted(a.inertia, reverse=True):
        t0 = time.perf_counter()
        ds = hot_pressing(pk, m, ContactModel("hertz"), schedule=sched, inertia_target=I, n_output=10)
        rows.append((I, time.perf_counter() - t0, ds.attrs["steps"], float(ds.relative_density[-1]),
                     float(ds.relative_density.values[ds.stage.values == "sintering"][-1])))
        print(rows[-1], flush=True)
    ref = min(rows, key=lambda r: r[0])
    lines = [f"# Time scaling: speed against error, hot pressing {a.pressure / 1e6:g} MPa, {a.n} particles, "
             f"{a.threads} thread(s)", "",
             f"Reference: inertia target {ref[0]:g}. Error = |final density - reference|.", "",
             "| inertia target | wall time [s] | steps | final density | error | end-of-hold density |",
             "|---|---|---|---|---|---|"]
    for I, w, n, rho, rho_hold in rows:
        lines.append(f"| {I:g} | {w:.1f} | {n} | {rho:.5f} | {abs(rho - ref[3]):.2e} | {rho_hold:.5f} |")
    md = os.path.join(a.out, f"sintering_speed_error_N{a.n}.md")
    open(md, "w").write("\n".join(lines) + "\n")
    print("\n".join(lines))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 4))
    err = [max(abs(r[3] - ref[3]), 1e-6) for r in rows if r is not ref]
    ax.loglog([r[1] for r in rows if r is not ref], err, "o-")
    for r in rows:
        if r is not ref:
            ax.annotate(f"I={r[0]:g}", (r[1], max(abs(r[3] - ref[3]), 1e-6)), fontsize=8)
    ax.axhline(0.003, color="k", ls=":", lw=1, label="target error 0.003")
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("final density error")
    ax.legend()
    ax.set_title(f"{a.n} particles, {a.pressure / 1e6:g} MPa")
    fig.tight_layout()
    fig.savefig(md[:-3] + ".png", dpi=120)


if __name__ == "__main__":
    main()
