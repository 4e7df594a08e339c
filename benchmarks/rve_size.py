"""RVE size against error (issue 4): the identified sintering stress, bulk and shear viscosity at
three densities for RVEs of N particles over several packing seeds, with the scatter and the time
per identification, so that the default RVE size is a measured choice.

Per (N, seed): a jammed packing (``homogenization.rve.generate_rve``), then the identification
runs of ``homogenization.identify.default_cases`` (free sintering, hydrostatic 5 and 30 MPa,
closed die 30 MPa at 1400 degC, a short span of densification) and ``identify_table``. Each
(N, seed) is one task in a process pool (``--workers``, one numba thread each).

    python benchmarks/rve_size.py                    # N = 250 500 1000 2000 4000
    python benchmarks/rve_size.py --sizes 250 500 --seeds 3

Writes ``benchmarks/out/rve_size.{md,png,json}`` (copy the md/png to benchmarks/results/).
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

DENSITIES = (0.66, 0.67, 0.68)
SEEDS_FOR = {250: 4, 500: 4, 1000: 3, 2000: 2, 4000: 1}


def one(args):
    n, seed, final_density, free_final = args
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    from multisinter.homogenization.identify import default_cases, identify_table
    from multisinter.homogenization.rve import run_rve_case

    t0 = time.perf_counter()
    cases = [
        c
        for c in default_cases(
            n_particles=n,
            seeds=(seed,),
            final_density=final_density,
            free_final_density=free_final,
            n_output=20,
        )
        if c["control"] != "compaction"
    ]
    runs = [run_rve_case(**c) for c in cases]
    tab = identify_table(runs, density_bins=np.asarray(DENSITIES), temperatures=[1673.15])
    wall = time.perf_counter() - t0
    t = tab.isel(temperature=0)
    out = {"n": n, "seed": seed, "wall": wall, "steps": int(sum(r.attrs["steps"] for r in runs))}
    for k, rho in enumerate(DENSITIES):
        if rho in t["relative_density"].values:
            s = t.sel(relative_density=rho)
            out[f"K{k}"] = float(s["bulk_viscosity"])
            out[f"G{k}"] = float(s["shear_viscosity"])
            out[f"s{k}"] = float(s["sintering_stress"])
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=sorted(SEEDS_FOR))
    ap.add_argument(
        "--seeds", type=int, default=None, help="packing seeds per size (default: 4, 4, 3, 2, 1)"
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--final-density", type=float, default=0.69)
    ap.add_argument("--free-final-density", type=float, default=0.685)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    jobs = [
        (n, s, a.final_density, a.free_final_density)
        for n in a.sizes
        for s in range(a.seeds or SEEDS_FOR.get(n, 2))
    ]
    # big ones first, so that the pool stays busy
    jobs.sort(key=lambda j: -j[0])
    with ProcessPoolExecutor(max_workers=a.workers) as ex:
        res = []
        for r in ex.map(one, jobs):
            print(
                f"N={r['n']:5d} seed={r['seed']} {r['wall']:7.1f} s  "
                + "  ".join(f"K{k}={r.get(f'K{k}', float('nan')):.3g}" for k in range(3)),
                flush=True,
            )
            res.append(r)
    write(res, a.out, a.workers)


def write(res, out, workers=2):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = sorted({r["n"] for r in res})
    lines = [
        "# RVE size against scatter: identified coefficients at 1400 degC",
        "",
        f"Command: `python benchmarks/rve_size.py --workers {workers}` ({workers} worker "
        "process(es), one numba "
        "thread each, shared 2-core host).",
        "Per N: mean and relative scatter (sample standard deviation / mean, over packing seeds) "
        "of the",
        "sintering stress sigma_s, bulk viscosity K and shear viscosity G at each density; wall "
        "time per",
        "identification (4 RVE runs: free sintering, hydrostatic 5 and 30 MPa, closed die 30 MPa).",
        "",
        "| N | seeds | rho | sigma_s [MPa] | scatter | K [Pa s] | scatter | G [Pa s] | scatter | "
        "time / identification [s] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    fig, axs = plt.subplots(1, 3, figsize=(13, 4))
    for n in sizes:
        rs = [r for r in res if r["n"] == n]
        wall = np.median([r["wall"] for r in rs])
        for k, rho in enumerate(DENSITIES):
            vals = {}
            for q in "sKG":
                v = np.array([r.get(f"{q}{k}", np.nan) for r in rs])
                v = v[np.isfinite(v)]
                m = v.mean() if v.size else np.nan
                sd = v.std(ddof=1) / abs(m) if v.size > 1 else np.nan
                vals[q] = (m, sd)
            lines.append(
                f"| {n} | {len(rs)} | {rho:.2f} | {vals['s'][0] / 1e6:.3f} | {vals['s'][1]:.2f} | "
                f"{vals['K'][0]:.3g} | {vals['K'][1]:.2f} | {vals['G'][0]:.3g} | "
                f"{vals['G'][1]:.2f} | {wall:.0f} |"
            )
    for ax, q, name in zip(
        axs, "sKG", ("sintering stress [Pa]", "bulk viscosity [Pa s]", "shear viscosity [Pa s]")
    ):
        for k, rho in enumerate(DENSITIES):
            for n in sizes:
                v = [r.get(f"{q}{k}", np.nan) for r in res if r["n"] == n]
                ax.plot(
                    [n] * len(v),
                    v,
                    "o",
                    color=f"C{k}",
                    alpha=0.6,
                    label=f"rho = {rho}" if n == sizes[0] else None,
                )
        ax.set_xscale("log")
        ax.set_yscale("log" if q != "s" else "linear")
        ax.set_xlabel("particles in the RVE")
        ax.set_ylabel(name)
        ax.legend(fontsize=8)
    fig.suptitle("Identified coefficients vs RVE size (each point one packing seed)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "rve_size.png"), dpi=120)
    import json

    with open(os.path.join(out, "rve_size.json"), "w") as f:
        json.dump(res, f, indent=1)
    with open(os.path.join(out, "rve_size.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
