"""Speed against error of the FE die model over mesh sizes and element orders.

Full SPEC 6 protocol at 30 MPa, 1400 C, wall friction mu_w = 0.3, Olevsky material. Error: RMS
difference of the density field at the end of the sintering hold, sampled at 20 x 10 probe
points in normalized coordinates (r/R, z/h) of the deformed specimen, against the finest run
(P2, 16 x 8). Writes ``benchmarks/out/fem_speed_error.{md,csv,png}``.

    OMP_NUM_THREADS=1 python benchmarks/fem_speed_error.py [--quick]
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402
from skfem import MeshQuad, MeshTri  # noqa: E402

from fem import DieConfig, DieModel  # noqa: E402
from homogenization.material_point import ProcessSchedule  # noqa: E402
from homogenization.olevsky import OlevskyMaterial  # noqa: E402

OUT = os.path.join(os.path.dirname(__file__), "out")


def probe_density(ds, n, pr, pz):
    """Cell density at probe points (r/R, z/h) of the deformed mesh at record ``n``."""
    nv = int(ds.attrs["n_vertices"])
    X = ds.position.values[n, :nv].T
    cells = ds.cells.values.T
    h = ds.height.values[n]
    lin = (MeshTri if cells.shape[0] == 3 else MeshQuad)(X, cells, sort_t=False)
    find = lin.element_finder()
    idx = find(pr * X[0].max(), pz * h)
    return ds.relative_density.values[n][idx]


def end_of_hold(ds):
    return int(np.where(ds.stage.values == "sintering")[0][-1])


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="coarser reference, fewer runs")
    args = ap.parse_args(argv)
    os.makedirs(OUT, exist_ok=True)
    mat = OlevskyMaterial()
    sched = ProcessSchedule.hot_pressing(30e6)
    g = np.linspace(0.025, 0.975, 20)
    pr, pz = [a.ravel() for a in np.meshgrid(g, np.linspace(0.05, 0.95, 10))]
    runs = [(1, 4, 2), (1, 8, 4), (1, 16, 8), (2, 4, 2), (2, 8, 4)]
    ref_run = (2, 8, 4) if args.quick else (2, 16, 8)
    if args.quick:
        runs = runs[:2] + runs[3:4]
    results = {}
    for order, nr, nz in runs + [ref_run]:
        if (order, nr, nz) in results:
            continue
        cfg = DieConfig(nr=nr, nz=nz, order=order, wall_friction=0.3, method="dp54", rtol=1e-4)
        model = DieModel(mat, sched, cfg)
        t0 = time.perf_counter()
        ds = model.run()
        wall = time.perf_counter() - t0
        n = end_of_hold(ds)
        results[(order, nr, nz)] = dict(ds=ds, wall=wall, steps=ds.sizes["time"] - 1, solves=model.n_solves,
                                        dofs=model.dofs.n, rho=probe_density(ds, n, pr, pz),
                                        disp=0.03 - ds.height.values[n], mean=ds.mean_relative_density.values[n])
        print(f"P{order} {nr}x{nz}: {wall:.1f} s, {results[(order, nr, nz)]['steps']} steps", flush=True)
    ref = results[ref_run]
    rows = []
    for key in runs:
        r = results[key]
        err = float(np.sqrt(np.mean((r["rho"] - ref["rho"]) ** 2)))
        rows.append(dict(order=key[0], nr=key[1], nz=key[2], dofs=r["dofs"], steps=r["steps"], solves=r["solves"],
                         wall_s=r["wall"], ms_per_step=1e3 * r["wall"] / r["steps"], rms_density_error=err,
                         punch_disp_error_m=abs(r["disp"] - ref["disp"]), mean_density=r["mean"]))
    hdr = list(rows[0])
    with open(os.path.join(OUT, "fem_speed_error.csv"), "w") as f:
        f.write(",".join(hdr) + "\n")
        for row in rows:
            f.write(",".join(str(row[k]) for k in hdr) + "\n")
    md = [f"Reference: P{ref_run[0]} {ref_run[1]}x{ref_run[2]} ({ref['wall']:.1f} s). Full protocol, 30 MPa, mu_w = 0.3, "
          "density field at the end of the hold, 200 probes.", "",
          "| elements | DOFs | steps | solves | wall [s] | ms/step | RMS density error | punch displacement error [m] |",
          "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| P{r['order']} tri {r['nr']}x{r['nz']} | {r['dofs']} | {r['steps']} | {r['solves']} | {r['wall_s']:.1f} | "
                  f"{r['ms_per_step']:.0f} | {r['rms_density_error']:.2e} | {r['punch_disp_error_m']:.2e} |")
    fast = [r for r in rows if r["wall_s"] < 30.0]
    if fast:
        best = min(fast, key=lambda r: r["rms_density_error"])
        md += ["", f"Recommended default (best error under 30 s): P{best['order']} {best['nr']}x{best['nz']} "
               f"({best['wall_s']:.1f} s, RMS density error {best['rms_density_error']:.1e})."]
    text = "\n".join(md) + "\n"
    with open(os.path.join(OUT, "fem_speed_error.md"), "w") as f:
        f.write(text)
    print(text)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for order in (1, 2):
        sel = [r for r in rows if r["order"] == order]
        if sel:
            ax.loglog([r["wall_s"] for r in sel], [max(r["rms_density_error"], 1e-12) for r in sel], "o-", label=f"P{order}")
            for r in sel:
                ax.annotate(f"{r['nr']}x{r['nz']}", (r["wall_s"], max(r["rms_density_error"], 1e-12)))
    ax.set_xlabel("wall time, whole protocol [s]")
    ax.set_ylabel("RMS error of the density field")
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(OUT, "fem_speed_error.png"), dpi=120)


if __name__ == "__main__":
    main()
