"""Speed against error of the quasi-static acceleration in the full hot-pressing protocol (SPEC 4,
issue 3): wall and CPU time and final relative density over a range of target inertia numbers,
for the uniform mass scaling (the default) and, with ``--modes uniform per_particle``, the
per-particle mass scaling; the error is measured against the run with the smallest target of the
first mode, for the final density (after unloading) and the density at the end of the hold. The
table lists the change of every halving: the reference counts as converged only where they shrink
(at 300 and 1751 particles they do not below about 1e-3: benchmarks/results/sintering_speed_error_*.md).

    python benchmarks/sintering_speed_error.py [--n 1751] [--pressure 30e6] [--inertia 2e-3 1e-3 5e-4 2.5e-4]
        [--modes uniform per_particle] [--hold 1800] [--tag ""]

Writes `out/sintering_speed_error_N{n}{tag}.{md,png}` and one netCDF per run. Single-threaded by
default (--threads). On a shared machine the wall time carries the load of the others: CPU time is
given beside it.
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
    ap.add_argument("--hold", type=float, default=1800.0, help="hold [s] (default the paper's 30 min)")
    ap.add_argument("--inertia", nargs="+", type=float, default=[2e-3, 1e-3, 5e-4, 2.5e-4],
                    help="target inertia numbers; the smallest (first mode) is the reference")
    ap.add_argument("--modes", nargs="+", default=["uniform"], choices=["uniform", "per_particle"],
                    help="mass scaling modes (the reference is the smallest target of the first)")
    ap.add_argument("--modes-inertia", nargs="*", type=float, default=None,
                    help="targets for the modes after the first (default: all of --inertia)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reuse", action="store_true",
                    help="read the runs' netCDF files from --out (written by an earlier call) instead of running")
    ap.add_argument("--tag", default="", help="suffix of the output names")
    ap.add_argument("--out", default=os.path.join(HERE, "out"))
    a = ap.parse_args(argv)
    numba.set_num_threads(a.threads)
    os.makedirs(a.out, exist_ok=True)
    m = get_material()
    diam = 200e-6 if a.n >= 1000 else 120e-6  # smaller specimens: a 120 um die (wall ratio > 4)
    if not a.reuse:
        pk = generate_die_packing(a.n, diam, material=m, seed=a.seed)
    sched = ProcessSchedule.hot_pressing(pressure=a.pressure, hold=a.hold)
    for mode in ([] if a.reuse else a.modes):  # compile every variant outside the timings
        hot_pressing(pk, m, ContactModel("hertz"), schedule=ProcessSchedule.hot_pressing(pressure=a.pressure, hold=10.0),
                     n_output=1, inertia_target=1e-2, mass_scaling_mode=mode)
    rows = []
    for k, mode in enumerate(a.modes):
        targets = a.inertia if (k == 0 or a.modes_inertia is None) else a.modes_inertia
        for I in sorted(targets, reverse=True):
            nc = os.path.join(a.out, f"sintering_speed_error_N{a.n}{a.tag}_{mode}_I{I:g}.nc")
            if a.reuse:
                import xarray as xr
                ds = xr.load_dataset(nc)
                wall, cpu = float(ds.attrs["wall_time_total"]), float(ds.attrs["cpu_time_total"])
            else:
                t0, c0 = time.perf_counter(), time.process_time()
                ds = hot_pressing(pk, m, ContactModel("hertz"), schedule=sched, inertia_target=I, n_output=10,
                                  mass_scaling_mode=mode)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                ds.attrs["wall_time_total"], ds.attrs["cpu_time_total"] = wall, cpu
                ds.to_netcdf(nc)
            st = ds.stage.values
            rows.append(dict(I=I, mode=mode, wall=wall, cpu=cpu, steps=int(ds.attrs["steps"]),
                             rho=float(ds.relative_density[-1]),
                             hold=float(ds.relative_density.values[st == "sintering"][-1]),
                             mdf=float(ds.attrs["mass_density_factor"]), smax=float(ds.attrs["mass_scaling_max"])))
            print(rows[-1], flush=True)
    ref = min((r for r in rows if r["mode"] == a.modes[0]), key=lambda r: r["I"])
    lines = [f"# Quasi-static acceleration: speed against error, hot pressing {a.pressure / 1e6:g} MPa, "
             f"hold {a.hold:g} s, {a.n} particles, {a.threads} thread(s)", "",
             f"Command: `python benchmarks/sintering_speed_error.py --n {a.n} --pressure {a.pressure:g} --hold {a.hold:g} "
             f"--inertia {' '.join(f'{x:g}' for x in a.inertia)} --modes {' '.join(a.modes)}"
             + (f" --modes-inertia {' '.join(f'{x:g}' for x in a.modes_inertia)}" if a.modes_inertia else "")
             + (f" --tag {a.tag}" if a.tag else "") + "`", "",
             f"Reference: {ref['mode']} mass scaling, inertia target {ref['I']:g}. Error = |density - reference| for the "
             "final density (after unloading) and the density at the end of the hold (point 6 of Table 2); "
             "'halving' = change from the run at twice the target (same mode).", "",
             "| mass scaling | inertia target | wall time [s] | CPU time [s] | steps | final density | error | halving | "
             "end-of-hold density | error | halving | scaled density / rho | largest factor |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        prev = [q for q in rows if q["mode"] == r["mode"] and abs(q["I"] - 2 * r["I"]) < 1e-12 * r["I"]]
        half = f"{r['rho'] - prev[0]['rho']:+.5f}" if prev else ""
        halfh = f"{r['hold'] - prev[0]['hold']:+.5f}" if prev else ""
        lines.append(f"| {r['mode']} | {r['I']:g} | {r['wall']:.1f} | {r['cpu']:.1f} | {r['steps']} | {r['rho']:.5f} | "
                     f"{abs(r['rho'] - ref['rho']):.2e} | {half} | {r['hold']:.5f} | {abs(r['hold'] - ref['hold']):.2e} | "
                     f"{halfh} | {r['mdf']:.3f} | {r['smax']:.2f} |")
    md = os.path.join(a.out, f"sintering_speed_error_N{a.n}{a.tag}.md")
    open(md, "w").write("\n".join(lines) + "\n")
    print("\n".join(lines))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, key, what in zip(axes, ("rho", "hold"), ("final density", "end-of-hold density")):
        for k, mode in enumerate(a.modes):
            rr = [r for r in rows if r["mode"] == mode and r is not ref]
            err = [max(abs(r[key] - ref[key]), 1e-6) for r in rr]
            ax.loglog([r["cpu"] for r in rr], err, "o-" if k == 0 else "s--", label=f"{mode} mass scaling")
            for r, e in zip(rr, err):
                ax.annotate(f"I={r['I']:g}", (r["cpu"], e), fontsize=7)
        ax.axhline(0.003, color="k", ls=":", lw=1, label="target error 0.003")
        ax.axvline(120.0, color="0.5", ls=":", lw=1, label="target 120 s")
        ax.set_xlabel("CPU time [s] (one thread)")
        ax.set_ylabel(f"|{what} - reference|")
        ax.legend(fontsize=7)
        ax.set_title(f"{what}: {a.n} particles, {a.pressure / 1e6:g} MPa, ref. I={ref['I']:g} ({ref['mode']})", fontsize=8)
    fig.tight_layout()
    fig.savefig(md[:-3] + ".png", dpi=120)


if __name__ == "__main__":
    main()
