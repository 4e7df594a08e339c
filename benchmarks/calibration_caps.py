"""Which neck cap does Table 2 support? The calibration of dH_gb (``multisinter calibrate``, one
packing
seed, no sensitivity, no verification) once per cap behaviour of ``dem.sintering`` ("creep", "none",
"stop"), every run stored in one shared store (a second call, or the full calibration of the same
settings, reuses them). The default cap follows the best fit (issue 13, SPEC 3.3).

    NUMBA_NUM_THREADS=1 python benchmarks/calibration_caps.py [--calibration
    workflows/calibrations/calibration_nial.toml]
        [--store results/calibration] [--caps creep none stop] [--seeds 0] [--workers 2]

Writes ``benchmarks/results/calibration_caps.md`` (and the calibrations under
``benchmarks/out/caps_<cap>/``).
"""

from __future__ import annotations

import argparse
import os
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def main(argv=None):
    from multisinter.workflows.calibrate import load_calibration, run_calibration
    from multisinter.workflows.sweep import dask_client

    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--calibration",
        default=os.path.join(ROOT, "workflows", "calibrations", "calibration_nial.toml"),
    )
    ap.add_argument(
        "--store",
        default=os.path.join(ROOT, "results", "calibration"),
        help="run folder whose stored runs are shared (default results/calibration)",
    )
    ap.add_argument("--caps", nargs="+", default=["creep", "none", "stop"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--point-times", default=None, help="times of the points (default: the calibration file's)"
    )
    a = ap.parse_args(argv)
    rows = []
    t0 = time.perf_counter()
    with dask_client(n_workers=a.workers) as client:
        for cap in a.caps:
            cfg = load_calibration(
                a.calibration,
                {
                    "contact": {"neck_cap": cap},
                    "calibration": {
                        "seeds": a.seeds,
                        "sensitivity": False,
                        "fit_held_out": False,
                        **({"point_times": a.point_times} if a.point_times else {}),
                    },
                    "verification": {"enabled": False},
                },
            )
            tag = f"caps_{cap}" + (f"_{a.point_times}" if a.point_times else "")
            s = run_calibration(
                cfg, os.path.join(HERE, "out", tag), client=client, progress=False, store=a.store
            )
            rows.append((cap, s))
            print(cap, s["fit"]["best"], s["fit"]["rms"], flush=True)
    wall = time.perf_counter() - t0
    cfg = load_calibration(
        a.calibration, {"calibration": {"point_times": a.point_times}} if a.point_times else None
    )
    md = [
        f"# Neck cap against Table 2: the calibration of dH_gb per cap ({cfg.law} law)",
        "",
        "Command: `NUMBA_NUM_THREADS=1 python benchmarks/calibration_caps.py --caps "
        f"{' '.join(a.caps)} "
        f"--seeds {' '.join(map(str, a.seeds))}"
        + (f" --point-times {a.point_times}" if a.point_times else "")
        + f"`; {cfg.n_particles} particles, {cfg.measure}, points "
        f"`{cfg.point_times}`, fitted at {cfg.fit_pressure / 1e6:g} MPa; {wall / 60:.1f} min wall "
        f"on {a.workers} "
        "workers (stored runs reused).",
        "",
        "| cap | fitted dH_gb [kJ/mol] | at bound | fit RMS | fit largest diff. | held-out largest "
        "diff. | "
        "largest measure | trials (failed) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cap, s in rows:
        f = s["fit"]
        md.append(
            f"| {cap} | {f['best'] / 1e3:.1f} | {f['at_bound']} | {f['rms']:.4f} | "
            f"{f['trial']['max_abs']:.3f} | "
            + ", ".join(f"{h.get('max_abs', float('nan')):.3f}" for h in s["held_out"])
            + f" | {s['max_measure']:.3f} | {f['n_trials']} ({len(s['failed_trials'])}) |"
        )
    best = min(rows, key=lambda r: r[1]["fit"]["rms"])
    md += [
        "",
        f"Best fit: **{best[0]}** (RMS {best[1]['fit']['rms']:.4f}). Simulated points at the fit, "
        "per cap:",
        "",
    ]
    for cap, s in rows:
        t = s["fit"]["trial"]
        md.append(
            f"- {cap}: "
            + " ".join(f"{x:.3f}" for x in t["simulated"])
            + " (measured "
            + " ".join(f"{x:.3f}" for x in t["measured"])
            + ")"
        )
    path = os.path.join(
        HERE, "results", "calibration_caps" + (f"_{a.point_times}" if a.point_times else "") + ".md"
    )
    with open(path, "w") as fh:
        fh.write("\n".join(md) + "\n")
    print("wrote", path)


if __name__ == "__main__":
    main()
