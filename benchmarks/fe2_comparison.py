"""FE^2 against the cheaper material models on a coarse die with wall friction (issue 7).

Scene: the 120 mm die, 2x1 P2 mesh (``--nr/--nz``), wall friction mu_w = 0.3, a hold of
``--hold`` s at 1400 degC and 30 MPa from the FE^2 start state (250-particle RVE, seed 0,
0.3 s of closed die first). Runs: (a) FE^2 with k clusters (and a finer k' for the clustering
error), (b) adaptive (table inside its trusted density range, RVEs outside), (c) the table
alone, (d) Olevsky. The table is identified here from 250-particle RVE runs of the same seed
(``homogenization.identify``). Writes benchmarks/results/fe2_comparison.{md,png}.

    NUMBA_NUM_THREADS=1 python benchmarks/fe2_comparison.py --hold 3 --k 2 --k-fine 4
"""
from __future__ import annotations

import argparse
import os
import time
import warnings

import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--hold", type=float, default=3.0)
    ap.add_argument("--nr", type=int, default=2)
    ap.add_argument("--nz", type=int, default=1)
    ap.add_argument("--k", type=int, default=2)
    ap.add_argument("--k-fine", type=int, default=4)
    ap.add_argument("--friction", type=float, default=0.3)
    ap.add_argument("--n-particles", type=int, default=250)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--trusted", type=float, nargs=2, default=None, help="narrow the table's trusted density range")
    a = ap.parse_args(argv)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dem.schedule import ProcessSchedule, Stage
    from fem import DieConfig, run_die
    from homogenization.identify import identify_table
    from homogenization.olevsky import OlevskyMaterial
    from homogenization.rve import run_rve_case
    from homogenization.table import TableMaterial
    from workflows.fe2 import RVESpec, initial_state, run_fe2
    from workflows.sweep import dask_client

    T, P = 1673.15, 30e6
    sched = ProcessSchedule((Stage("sintering", a.hold, T, T, P, P),))
    cfg = DieConfig(nr=a.nr, nz=a.nz, wall_friction=a.friction)
    spec = RVESpec.from_packing(a.n_particles, seed=0)
    start = initial_state(spec, T, P, 0.3)
    rho0 = spec.build(start[0]).relative_density
    out = {}
    t0 = time.perf_counter()
    common = dict(n_particles=a.n_particles, seed=0, n_output=20)
    runs = [run_rve_case(control="free_sintering", final_density=0.68, **common),
            run_rve_case(control="hydrostatic", pressure=5e6, final_density=0.72, **common),
            run_rve_case(control="hydrostatic", pressure=30e6, final_density=0.72, **common),
            run_rve_case(control="closed_die", pressure=30e6, final_density=0.72, **common)]
    table_ds = identify_table(runs)
    t_table = time.perf_counter() - t0
    table = TableMaterial(table_ds, extrapolation="clamp")
    with dask_client(n_workers=a.workers, verbose=False, dashboard=False) as client:
        for name, kw in ((f"(a) FE2 k={a.k}", dict(n_clusters=a.k)),
                         (f"FE2 k={a.k_fine}", dict(n_clusters=a.k_fine)),
                         (f"(b) adaptive k={a.k}", dict(n_clusters=a.k, table=TableMaterial(table_ds, extrapolation="clamp"),
                                                       trusted_density=a.trusted))):
            ds = run_fe2(spec, sched, cfg, initial=start, client=client, **kw)
            out[name] = ds
            print(name, ds.attrs["wall_time_s"], float(ds.mean_relative_density[-1]), flush=True)
    for name, m in (("(c) table", table), ("(d) Olevsky", OlevskyMaterial())):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ds = run_die(m, sched, DieConfig(nr=a.nr, nz=a.nz, wall_friction=a.friction, fill_density=rho0))
        out[name] = ds
        print(name, ds.attrs["wall_time_s"], float(ds.mean_relative_density[-1]), flush=True)

    ref = out[f"(a) FE2 k={a.k}"]
    rref = ref["relative_density"].values[-1]
    tref = ref["height"].values[0] - ref["height"].values[-1]
    lines = [f"# FE2 vs table vs Olevsky: {a.nr}x{a.nz} P2 die mesh, mu_w = {a.friction}, {a.hold} s hold at 1400 degC, 30 MPa",
             "", f"Start: 250-particle RVE (seed 0) after 0.3 s of closed die, relative density {rho0:.4f}. "
             f"Table identified from 4 RVE runs of the same packing in {t_table:.0f} s "
             f"(density range {table.density_range[0]:.3f}-{table.density_range[1]:.3f}). Reference: (a). "
             f"2 dask workers, 1 thread each, on a shared 2-core machine.", "",
             "| model | final mean density | punch travel [mm] | travel error vs (a) | max cell density error vs (a) | wall time [s] | RVE tasks |",
             "|---|---|---|---|---|---|---|"]
    for name, ds in out.items():
        rho = ds["relative_density"].values[-1]
        trav = ds["height"].values[0] - ds["height"].values[-1]
        lines.append(f"| {name} | {float(ds.mean_relative_density[-1]):.4f} | {1e3 * trav:.3f} | "
                     f"{(trav - tref) / tref:+.1%} | {np.max(np.abs(rho - rref)):.4f} | {ds.attrs['wall_time_s']:.1f} | "
                     f"{ds.attrs.get('fe2_tasks', 0)} |")
    fine = out[f"FE2 k={a.k_fine}"]
    lines += ["", f"Clustering error (k={a.k} vs k={a.k_fine}): max cell density difference "
              f"{np.max(np.abs(fine['relative_density'].values[-1] - rref)):.4f}; largest in-cluster density spread "
              f"(RMS) k={a.k}: {float(ref['cluster_density_spread'].max()):.2e}."]
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    with open(os.path.join(HERE, "results", "fe2_comparison.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for name, ds in out.items():
        ax[0].plot(ds["time"], ds["mean_relative_density"], label=name)
        ax[1].plot(np.arange(ds.sizes["cell"]), ds["relative_density"].values[-1], "o-", label=name)
    ax[0].set_xlabel("time in hold [s]"); ax[0].set_ylabel("mean relative density"); ax[0].legend()
    ax[1].set_xlabel("cell"); ax[1].set_ylabel("final relative density")
    fig.tight_layout()
    fig.savefig(os.path.join(HERE, "results", "fe2_comparison.png"), dpi=120)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
