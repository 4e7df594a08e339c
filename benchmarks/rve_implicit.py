"""The RVE's sintering runs with the quasi-static implicit scheme (``RVE(integrator="implicit")``,
dem.quasistatic on a periodic cell, issue 17) against the explicit one (leap-frog, time scaling at
the inertia target, the PI servo on the velocity gradient; the default): the identification cases of
the main job (``homogenization.identify.default_cases``: free sintering to 0.72, hydrostatic 5 and
30 MPa and a closed die at 30 MPa to 0.85, 300 particles, 1400 degC), the same packing and law.

Per case and scheme: CPU time (``time.process_time``; numba compilation excluded by a warm-up run),
steps, the physical time to the final density, the largest error of the controlled stress over the
records (relative to the reference stress), and the volumetric densification rate ``-tr D`` at
common densities: its relative difference from the explicit run's (median and largest over the
densities between the switch transient and the end). With ``--tolerances`` the implicit scheme runs
at each ``implicit_tol``; against the smallest of them (the reference of the step error) the same
rate
difference and the relative difference of the physical time the run took to its final density.

Writes ``benchmarks/results/rve_implicit.md`` and ``rve_implicit.png`` (rewritten after every case).

    NUMBA_NUM_THREADS=1 python benchmarks/rve_implicit.py                       # the four cases,
    tol 0.05 and 0.2
    NUMBA_NUM_THREADS=1 python benchmarks/rve_implicit.py --cases closed_die --tolerances 0.05
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from multisinter.homogenization.identify import default_cases
from multisinter.homogenization.rve import run_rve_case

OUT = os.path.join(os.path.dirname(__file__), "results")


def _name(c):
    return c["control"] + (f" {c['pressure'] / 1e6:g} MPa" if c.get("pressure") else "")


def _rate_on(ds, grid):
    """``-tr D`` against the relative density at the record midpoints, interpolated on ``grid``."""
    rho = ds.relative_density.values
    rate = -np.trace(ds.strain_rate.values, axis1=1, axis2=2)
    mid = np.concatenate([[ds.attrs["initial_density"]], rho[:-1]]) * 0.5 + rho * 0.5
    return np.interp(grid, mid, rate, left=np.nan, right=np.nan)


def _write(path, args, rows):
    lines = [
        "# RVE sintering runs: the quasi-static implicit scheme against the explicit one (issue "
        "17)",
        "",
        f"Command: `NUMBA_NUM_THREADS=1 python benchmarks/rve_implicit.py {' '.join(args.argv)}`; "
        f"{args.n} particles, seed {args.seed}, 1400 degC, the main job's identification cases "
        "(`homogenization.identify.default_cases`); one numba thread, CPU time after a warm-up; "
        "host: 2 shared cores. Rate difference: `-tr D` of the implicit run against the explicit "
        "run's at "
        "the same densities (the records' midpoints, interpolated), over the densities past the "
        "first "
        "tenth of the densification (the switch transient) - median and largest.",
        "",
        "| case | scheme | implicit_tol | CPU [s] | steps | solves | physical time [s] | final "
        "density | "
        "largest stress error / p_ref | rate vs explicit, median | rate vs explicit, largest | "
        "rate vs smallest tol, median | rate vs smallest tol, largest | time vs smallest tol |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['scheme']} | {r['tol']} | {r['cpu']:.1f} | {r['steps']} | "
            f"{r['solves']} | "
            f"{r['t']:.4g} | {r['rho']:.4f} | {r['err']:.1e} | {r['dmed']} | {r['dmax']} | "
            f"{r.get('rmed', '-')} | {r.get('rmax', '-')} | {r.get('dt', '-')} |"
        )
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cases", nargs="+", default=["free_sintering", "hydrostatic", "closed_die"])
    ap.add_argument("--tolerances", type=float, nargs="+", default=[0.05, 0.2])
    ap.add_argument("--out", default=os.path.join(OUT, "rve_implicit.md"))
    args = ap.parse_args(argv)
    import sys

    args.argv = sys.argv[1:] if argv is None else list(argv)
    cases = [
        c
        for c in default_cases(n_particles=args.n, seeds=(args.seed,))
        if c["control"] in args.cases
    ]
    warm = dict(cases[0], final_density=None, duration=0.01, n_output=1)
    run_rve_case(**warm)
    run_rve_case(**warm, integrator="implicit")
    rows, curves = [], []
    for c in cases:
        res, t_of = {}, {}
        for scheme, tol in [("explicit", None)] + [
            ("implicit", t) for t in sorted(args.tolerances)
        ]:
            kw = {} if tol is None else {"integrator": "implicit", "implicit_tol": tol}
            t0 = time.process_time()
            ds = run_rve_case(**c, **kw)
            cpu = time.process_time() - t0
            res[(scheme, tol)] = ds
            rho0, rho1 = ds.attrs["initial_density"], float(ds.relative_density[-1])
            row = {
                "case": _name(c),
                "scheme": scheme,
                "tol": "-" if tol is None else f"{tol:g}",
                "cpu": cpu,
                "steps": ds.attrs["steps"],
                "solves": ds.attrs.get("implicit_solves", "-"),
                "t": float(
                    ds.time[-1]
                ),  # the run's RVE starts its clock at 0 (run_rve_case, no compaction)
                "rho": rho1,
                "err": float(ds.stress_error.max()),
                "dmed": "-",
                "dmax": "-",
            }
            if tol is not None:
                lo = rho0 + 0.1 * (rho1 - rho0)
                tol0 = min(args.tolerances)
                for ref, k_med, k_max in (
                    (res[("explicit", None)], "dmed", "dmax"),
                    (res[("implicit", tol0)], "rmed", "rmax"),
                ):
                    if ref is ds:
                        continue
                    grid = np.linspace(lo, min(rho1, float(ref.relative_density[-1])), 40)[1:-1]
                    d = _rate_on(ds, grid) / _rate_on(ref, grid) - 1
                    d = d[np.isfinite(d)]
                    if d.size:
                        row[k_med], row[k_max] = (
                            f"{np.median(np.abs(d)):.4f}",
                            f"{np.max(np.abs(d)):.4f}",
                        )
                if tol != tol0:
                    row["dt"] = f"{row['t'] / t_of[tol0] - 1:+.4f}"
                t_of[tol] = row["t"]
            rows.append(row)
            print(row, flush=True)
            _write(args.out, args, rows)
        curves.append((_name(c), res))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(curves), figsize=(4.2 * len(curves), 3.6), squeeze=False)
    for ax, (name, res) in zip(axes[0], curves):
        for (scheme, tol), ds in res.items():
            rate = -np.trace(ds.strain_rate.values, axis1=1, axis2=2)
            ax.semilogy(
                ds.relative_density,
                rate,
                "o-" if tol is None else ".--",
                ms=3,
                label=scheme if tol is None else f"implicit, tol {tol:g}",
            )
        ax.set_title(name)
        ax.set_xlabel("relative density")
    axes[0][0].set_ylabel("densification rate -tr D [1/s]")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out[:-3] + ".png", dpi=110)


if __name__ == "__main__":
    main()
