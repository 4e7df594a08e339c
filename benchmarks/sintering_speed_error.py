"""Speed against error of the quasi-static acceleration in the full hot-pressing protocol (SPEC 4,
issue 3): CPU time and relative density (end of the hold, and final after unloading) over a range
of target inertia numbers, for the uniform mass scaling (the default) and, with
``--modes uniform per_particle``, the per-particle mass scaling.

A DEM trajectory through the sintering stage is chaotic (friction is off while sintering, so the
packing rearranges in discrete events whose outcome branches on round-off-sized differences), so a
single run is not "converged" in the scaling factors; its statistics are. Every configuration is
therefore run as an ensemble of equally valid replicas of the *same* specimen, differing only in
``chunk_steps`` (the steps between updates of the time scaling: ``--chunks``, default 190 200 210).
The reference is the ensemble mean at the smallest target, pooled over the modes given. For every
configuration the table gives the ensemble mean and standard deviation, the bias of the mean
(against the reference, with its standard error) and the RMS error of a single run (what a user
gets from one run); the halving column is the change of the ensemble mean from twice the target.

    python benchmarks/sintering_speed_error.py [--n 1751] [--pressure 30e6] [--inertia 2e-3 1e-3
    5e-4 2.5e-4]
        [--modes uniform per_particle] [--modes-inertia ...] [--chunks 190 200 210] [--hold 1800]
        [--tag ""]
        [--reuse]

Writes `out/sintering_speed_error_N{n}{tag}.{md,png}` and one netCDF per run (`--reuse` reads them
back instead of running). Single-threaded by default (--threads); CPU time is the number to compare
on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import time

import numba
import numpy as np

from multisinter.dem.material import get_material
from multisinter.dem.scenes import generate_die_packing, hot_pressing
from multisinter.dem.schedule import ProcessSchedule
from multisinter.dem.simulation import ContactModel

HERE = os.path.dirname(os.path.abspath(__file__))


def _stats(x):
    x = np.asarray(x, dtype=float)
    sd = float(x.std(ddof=1)) if len(x) > 1 else float("nan")
    return float(x.mean()), sd, sd / np.sqrt(len(x)) if len(x) > 1 else float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--n", type=int, default=1751, help="particles (default 1751)")
    ap.add_argument("--pressure", type=float, default=30e6)
    ap.add_argument(
        "--hold", type=float, default=1800.0, help="hold [s] (default the paper's 30 min)"
    )
    ap.add_argument(
        "--inertia",
        nargs="+",
        type=float,
        default=[2e-3, 1e-3, 5e-4, 2.5e-4],
        help="target inertia numbers; the smallest is the reference",
    )
    ap.add_argument(
        "--modes",
        nargs="+",
        default=["uniform"],
        choices=["uniform", "per_particle"],
        help="mass scaling modes",
    )
    ap.add_argument(
        "--modes-inertia",
        nargs="*",
        type=float,
        default=None,
        help="targets for the modes after the first (default: all of --inertia)",
    )
    ap.add_argument(
        "--chunks",
        nargs="+",
        type=int,
        default=[190, 200, 210],
        help="chunk_steps of the replicas of every configuration (default 190 200 210)",
    )
    ap.add_argument("--seed", type=int, default=0, help="packing seed (the specimen)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--reuse",
        action="store_true",
        help="read the runs' netCDF files from --out (written by an earlier call) instead of "
        "running",
    )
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
    for mode in [] if a.reuse else a.modes:  # compile every variant outside the timings
        hot_pressing(
            pk,
            m,
            ContactModel("hertz"),
            schedule=ProcessSchedule.hot_pressing(pressure=a.pressure, hold=10.0),
            n_output=1,
            inertia_target=1e-2,
            mass_scaling_mode=mode,
        )
    runs = []
    for k, mode in enumerate(a.modes):
        targets = a.inertia if (k == 0 or a.modes_inertia is None) else a.modes_inertia
        for I in sorted(targets, reverse=True):
            for ch in a.chunks:
                nc = os.path.join(
                    a.out, f"sintering_speed_error_N{a.n}{a.tag}_{mode}_I{I:g}_c{ch}.nc"
                )
                if a.reuse:
                    import xarray as xr

                    ds = xr.load_dataset(nc)
                    cpu = float(ds.attrs["cpu_time_total"])
                else:
                    c0 = time.process_time()
                    ds = hot_pressing(
                        pk,
                        m,
                        ContactModel("hertz"),
                        schedule=sched,
                        inertia_target=I,
                        n_output=10,
                        mass_scaling_mode=mode,
                        chunk_steps=ch,
                    )
                    cpu = time.process_time() - c0
                    ds.attrs["cpu_time_total"] = cpu
                    ds.to_netcdf(nc)
                st = ds.stage.values
                p_hold = ds.pressure.values[st == "sintering"]
                runs.append(
                    dict(
                        I=I,
                        mode=mode,
                        chunk=ch,
                        cpu=cpu,
                        steps=int(ds.attrs["steps"]),
                        rho=float(ds.relative_density[-1]),
                        hold=float(ds.relative_density.values[st == "sintering"][-1]),
                        ptop=float(np.mean(ds.punch_stress_top.values[st == "sintering"] / p_hold)),
                        mdf=float(ds.attrs["mass_density_factor"]),
                        smax=float(ds.attrs["mass_scaling_max"]),
                    )
                )
                print(runs[-1], flush=True)
    I_ref = min(r["I"] for r in runs)
    ref_runs = [r for r in runs if r["I"] == I_ref]
    ref = {key: _stats([r[key] for r in ref_runs]) for key in ("rho", "hold")}
    configs = []
    for mode in a.modes:
        for I in sorted({r["I"] for r in runs if r["mode"] == mode}, reverse=True):
            rr = [r for r in runs if r["mode"] == mode and r["I"] == I]
            c = dict(
                mode=mode,
                I=I,
                n=len(rr),
                cpu=float(np.median([r["cpu"] for r in rr])),
                steps=int(np.median([r["steps"] for r in rr])),
                ptop=float(np.mean([r["ptop"] for r in rr])),
                mdf=rr[0]["mdf"],
                smax=rr[0]["smax"],
            )
            for key in ("rho", "hold"):
                mean, sd, se = _stats([r[key] for r in rr])
                c[key] = (mean, sd, se)
                c[key + "_bias"] = mean - ref[key][0]
                c[key + "_rms"] = float(np.sqrt(np.mean([(r[key] - ref[key][0]) ** 2 for r in rr])))
            configs.append(c)
    for c in configs:
        prev = [
            q
            for q in configs
            if q["mode"] == c["mode"] and abs(q["I"] - 2 * c["I"]) < 1e-12 * c["I"]
        ]
        for key in ("rho", "hold"):
            c[key + "_half"] = (
                (c[key][0] - prev[0][key][0], np.hypot(c[key][2], prev[0][key][2]))
                if prev
                else None
            )

    def pm(x):
        return f"{x[0]:+.4f} +- {x[1]:.4f}" if x is not None else ""

    lines = [
        f"# Quasi-static acceleration: speed against error, hot pressing {a.pressure / 1e6:g} MPa, "
        f"hold {a.hold:g} s, {a.n} particles, {a.threads} thread(s)",
        "",
        f"Command: `python benchmarks/sintering_speed_error.py --n {a.n} --pressure {a.pressure:g} "
        f"--hold {a.hold:g} "
        f"--inertia {' '.join(f'{x:g}' for x in a.inertia)} --modes {' '.join(a.modes)}"
        + (
            f" --modes-inertia {' '.join(f'{x:g}' for x in a.modes_inertia)}"
            if a.modes_inertia
            else ""
        )
        + f" --chunks {' '.join(str(x) for x in a.chunks)}"
        + (f" --tag {a.tag}" if a.tag else "")
        + "`",
        "",
        f"Replicas: chunk_steps {', '.join(str(x) for x in a.chunks)} (same specimen, packing seed "
        f"{a.seed}). "
        f"Reference: the {len(ref_runs)} runs at I = {I_ref:g} (modes pooled): end of hold "
        f"{ref['hold'][0]:.5f} +- {ref['hold'][2]:.5f} (standard error; sd {ref['hold'][1]:.5f}), "
        "final "
        f"{ref['rho'][0]:.5f} +- {ref['rho'][2]:.5f} (sd {ref['rho'][1]:.5f}). 'bias' = ensemble "
        "mean - reference "
        "(+- standard error of the mean), 'RMS' = root-mean-square error of a single run against "
        "the reference, "
        "'halving' = change of the ensemble mean from twice the target (+- its standard error).",
        "",
        "| mass scaling | I | CPU [s] (median) | steps | end of hold: mean | sd | bias | RMS one "
        "run | halving | "
        "final: mean | sd | bias | RMS one run | halving | punch / target (hold) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in configs:
        lines.append(
            f"| {c['mode']} | {c['I']:g} | {c['cpu']:.1f} | {c['steps']} | {c['hold'][0]:.5f} | "
            f"{c['hold'][1]:.5f} | "
            f"{c['hold_bias']:+.4f} +- {c['hold'][2]:.4f} | {c['hold_rms']:.4f} | "
            f"{pm(c['hold_half'])} | "
            f"{c['rho'][0]:.5f} | {c['rho'][1]:.5f} | {c['rho_bias']:+.4f} +- {c['rho'][2]:.4f} | "
            f"{c['rho_rms']:.4f} | {pm(c['rho_half'])} | {c['ptop']:.4f} |"
        )
    lines += [
        "",
        "Single runs:",
        "",
        "| mass scaling | I | chunk_steps | CPU [s] | steps | end of hold | final |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['mode']} | {r['I']:g} | {r['chunk']} | {r['cpu']:.1f} | {r['steps']} | "
        f"{r['hold']:.5f} | {r['rho']:.5f} |"
        for r in runs
    ]
    md = os.path.join(a.out, f"sintering_speed_error_N{a.n}{a.tag}.md")
    open(md, "w").write("\n".join(lines) + "\n")
    print("\n".join(lines))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, key, what in zip(axes, ("hold", "rho"), ("end-of-hold density", "final density")):
        for k, mode in enumerate(a.modes):
            cc = [c for c in configs if c["mode"] == mode]
            ax.loglog(
                [c["cpu"] for c in cc],
                [max(c[key + "_rms"], 1e-5) for c in cc],
                "o-" if k == 0 else "s--",
                label=f"{mode}: RMS error of one run",
            )
            cb = [c for c in cc if c["I"] != I_ref]  # the reference's own bias is 0 by construction
            ax.loglog(
                [c["cpu"] for c in cb],
                [max(abs(c[key + "_bias"]), 1e-5) for c in cb],
                "o:" if k == 0 else "s:",
                mfc="none",
                label=f"{mode}: |bias| of the ensemble mean",
            )
            for c in cc:
                ax.annotate(f"I={c['I']:g}", (c["cpu"], max(c[key + "_rms"], 1e-5)), fontsize=7)
        ax.axhline(0.003, color="k", ls=":", lw=1, label="target error 0.003")
        ax.axhspan(
            1e-5, max(ref[key][2], 1e-5), color="0.85", label="standard error of the reference"
        )
        ax.axvline(120.0, color="0.5", ls=":", lw=1, label="target 120 s")
        ax.set_xlabel("CPU time [s] (one thread)")
        ax.set_ylabel(f"error of the {what}")
        ax.legend(fontsize=6)
        ax.set_title(
            f"{what}: {a.n} particles, {a.pressure / 1e6:g} MPa, reference I={I_ref:g}", fontsize=8
        )
    fig.tight_layout()
    fig.savefig(md[:-3] + ".png", dpi=120)


if __name__ == "__main__":
    main()
