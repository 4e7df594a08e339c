"""Speed against error of the FE die model over mesh sizes and element orders.

Full SPEC 6 protocol at 30 MPa, 1400 C, wall friction mu_w = 0.3, Olevsky material, adaptive
dp54 (rtol 1e-4, the default). Errors of the density field at the end of the sintering hold
against the finest run (P2 triangles 16 x 8):

- probe RMS: density of the cells holding 20 x 10 material probe points (initial normalized
  coordinates r/R, z/H0; the mesh is Lagrangian), which includes the piecewise-constant
  sampling error of the cell output;
- region RMS: density of the 8 material regions of the initial 4 x 2 rectangles
  (``fem.convergence``: fine cells' mass over their volume, triangles and quadrilaterals nest in
  them), volume weighted: the discretization error proper;
- locking indicators: the range of the cell densities and the largest jump between two cells
  that share an edge. Linear (P1) triangles lock volumetrically as rho -> 1 (K/G = 4/3
  rho/(1 - rho) grows): the cell densities oscillate from cell to cell near the friction
  corners, and the oscillation *grows* under mesh refinement, instead of converging.

Time per step = CPU time / accepted steps (each step is 6 quasi-static solves of dp54 plus
rejected trials). Writes ``benchmarks/out/fem_speed_error.{md,csv,png}``.

    OMP_NUM_THREADS=1 python benchmarks/fem_speed_error.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from multisinter.fem import DieConfig, DieModel, LockingWarning  # noqa: E402
from multisinter.fem.convergence import coarse_mesh, end_index, probe_cells, region_density  # noqa: E402
from multisinter.homogenization.material_point import ProcessSchedule  # noqa: E402
from multisinter.homogenization.olevsky import OlevskyMaterial  # noqa: E402

OUT = os.path.join(os.path.dirname(__file__), "out")


def adjacent_jump(ds, n):
    """Largest density difference between two cells sharing an edge, at record ``n``."""
    c = ds.cells.values
    nv = c.shape[1]
    edges = np.concatenate([np.sort(c[:, [k, (k + 1) % nv]], axis=1) for k in range(nv)])
    owner = np.tile(np.arange(c.shape[0]), nv)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    e, o = edges[order], owner[order]
    same = np.all(e[1:] == e[:-1], axis=1)
    rho = ds.relative_density.values[n]
    return float(np.max(np.abs(rho[o[1:][same]] - rho[o[:-1][same]]), initial=0.0))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="coarser reference, fewer runs")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", LockingWarning)  # P1 is here precisely to measure it
    os.makedirs(OUT, exist_ok=True)
    mat = OlevskyMaterial()
    sched = ProcessSchedule.hot_pressing(30e6)
    g = np.linspace(0.025, 0.975, 20)
    pr, pz = [a.ravel() for a in np.meshgrid(g, np.linspace(0.05, 0.95, 10))]
    # (element, order, nr, nz)
    runs = [
        ("tri", 1, 4, 2),
        ("tri", 1, 8, 4),
        ("tri", 1, 16, 8),
        ("tri", 2, 4, 2),
        ("tri", 2, 8, 4),
        ("quad", 1, 8, 4),
        ("quad", 2, 4, 2),
        ("quad", 2, 8, 4),
    ]
    ref_run = ("tri", 2, 8, 4) if args.quick else ("tri", 2, 16, 8)
    if args.quick:
        runs = [("tri", 1, 4, 2), ("tri", 1, 8, 4), ("tri", 2, 4, 2)]
    regions = coarse_mesh(
        DieConfig(element="quad"), 4, 2
    )  # rectangles: triangles and quads nest in them
    results = {}
    for key in runs + [ref_run]:
        if key in results:
            continue
        element, order, nr, nz = key
        cfg = DieConfig(nr=nr, nz=nz, element=element, order=order, wall_friction=0.3)
        model = DieModel(mat, sched, cfg)
        load0 = os.getloadavg()[0]
        t0, c0 = time.perf_counter(), time.process_time()
        ds = model.run()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        n = end_index(ds, "sintering")
        reg, vol = region_density(ds, n, regions)
        rho = ds.relative_density.values[n]
        results[key] = dict(
            wall=wall,
            cpu=cpu,
            steps=ds.sizes["time"] - 1,
            solves=model.n_solves,
            dofs=model.dofs.n,
            probe=rho[probe_cells(ds, n, pr, pz)[0]],
            region=reg,
            vol=vol,
            disp=cfg.height - ds.height.values[n],
            mean=ds.mean_relative_density.values[n],
            rmin=rho.min(),
            rmax=rho.max(),
            jump=adjacent_jump(ds, n),
            load=load0,
        )
        print(
            f"{element} P{order} {nr}x{nz}: {wall:.1f} s wall, {cpu:.1f} s cpu, "
            f"{results[key]['steps']} steps, "
            f"load {load0:.2f}",
            flush=True,
        )
    ref = results[ref_run]
    rows = []
    for key in runs:
        r = results[key]
        rows.append(
            dict(
                element=key[0],
                order=key[1],
                nr=key[2],
                nz=key[3],
                dofs=r["dofs"],
                steps=r["steps"],
                solves=r["solves"],
                wall_s=r["wall"],
                cpu_s=r["cpu"],
                ms_per_step=1e3 * r["cpu"] / r["steps"],
                probe_rms_error=float(np.sqrt(np.mean((r["probe"] - ref["probe"]) ** 2))),
                region_rms_error=float(
                    np.sqrt(
                        np.sum(ref["vol"] * (r["region"] - ref["region"]) ** 2) / ref["vol"].sum()
                    )
                ),
                punch_disp_error_m=float(abs(r["disp"] - ref["disp"])),
                mean_density=float(r["mean"]),
                rho_min=float(r["rmin"]),
                rho_max=float(r["rmax"]),
                max_adjacent_jump=r["jump"],
                load_avg=r["load"],
            )
        )
    hdr = list(rows[0])
    with open(os.path.join(OUT, "fem_speed_error.csv"), "w") as f:
        f.write(",".join(hdr) + "\n")
        for row in rows:
            f.write(",".join(str(row[k]) for k in hdr) + "\n")

    def name(e, o):
        return {
            ("tri", 1): "P1 tri",
            ("tri", 2): "P2 tri",
            ("quad", 1): "Q1 quad",
            ("quad", 2): "Q2 quad",
        }[(e, o)]

    md = [
        f"Reference: {name(*ref_run[:2])} {ref_run[2]}x{ref_run[3]} ({ref['cpu']:.1f} s cpu, "
        f"{ref['dofs']} DOFs, "
        f"cell densities {ref['rmin']:.4f}..{ref['rmax']:.4f}, max adjacent-cell jump "
        f"{ref['jump']:.1e}). "
        "Full SPEC 6 protocol, 30 MPa, mu_w = 0.3, adaptive dp54 rtol 1e-4, density field at the "
        "end of the hold. "
        f"One core (OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}) of a shared "
        "2-core host; "
        "load = 1-min load average at the start of the run; cpu = process CPU time (the one-core "
        "cost, "
        "less sensitive than wall time to the other users of the host); ms/step = cpu / accepted "
        "steps.",
        "",
        "| elements | DOFs | steps | solves | wall [s] | cpu [s] | ms/step | probe RMS error | "
        "region RMS error | "
        "punch displacement error [m] | cell density min..max | max adjacent jump | load |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {name(r['element'], r['order'])} {r['nr']}x{r['nz']} | {r['dofs']} | {r['steps']} "
            f"| {r['solves']} | "
            f"{r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['ms_per_step']:.0f} | "
            f"{r['probe_rms_error']:.2e} | {r['region_rms_error']:.2e} | "
            f"{r['punch_disp_error_m']:.2e} | {r['rho_min']:.4f}..{r['rho_max']:.4f} | "
            f"{r['max_adjacent_jump']:.1e} | "
            f"{r['load_avg']:.2f} |"
        )
    # the budget is 30 s on one core; CPU times of the same run vary by ~10 % on this
    # shared host (P2 8x4: 19.0 to 20.5 s over three sessions), so keep a 25 % margin
    fast = [r for r in rows if r["cpu_s"] < 0.75 * 30.0]
    if fast:
        best = min(fast, key=lambda r: r["region_rms_error"])
        md += [
            "",
            "Recommended default (smallest region error under 30 s of one core with a 25 % "
            "margin, "
            f"cpu < 22.5 s): {name(best['element'], best['order'])} "
            f"{best['nr']}x{best['nz']} ({best['cpu_s']:.1f} s cpu, {best['wall_s']:.1f} s wall, "
            f"region RMS density error {best['region_rms_error']:.1e}, "
            f"probe RMS {best['probe_rms_error']:.1e}); `DieConfig()` defaults to P2 triangles "
            "8x4.",
        ]
        better = [r for r in rows if r["region_rms_error"] < best["region_rms_error"]]
        if better:
            b2 = min(better, key=lambda r: r["cpu_s"])
            md.append(
                f"More accurate at more cost: {name(b2['element'], b2['order'])} "
                f"{b2['nr']}x{b2['nz']} "
                f'(`DieConfig(element="{b2["element"]}", nr={b2["nr"]}, nz={b2["nz"]})`: '
                f"{b2['cpu_s']:.1f} s cpu, "
                f"region RMS {b2['region_rms_error']:.1e})."
            )
    p1 = [r for r in rows if r["order"] == 1 and r["element"] == "tri"]
    if len(p1) >= 2:
        md += [
            "",
            "Volumetric locking of linear elements: P1 triangles' largest adjacent-cell jump "
            + " -> ".join(f"{r['max_adjacent_jump']:.3f} ({r['nr']}x{r['nz']})" for r in p1)
            + ", probe error "
            + " -> ".join(f"{r['probe_rms_error']:.1e}" for r in p1)
            + ": the density field oscillates cell to cell and gets worse under refinement; "
            "the mean density and punch displacement are still fine. Use order=2.",
        ]
    text = "\n".join(md) + "\n"
    with open(os.path.join(OUT, "fem_speed_error.md"), "w") as f:
        f.write(text)
    print(text)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, col, lab in (
        (axes[0], "region_rms_error", "region RMS density error"),
        (axes[1], "probe_rms_error", "probe RMS density error"),
    ):
        for e, o in (("tri", 1), ("tri", 2), ("quad", 1), ("quad", 2)):
            sel = [r for r in rows if r["order"] == o and r["element"] == e]
            if sel:
                ax.loglog(
                    [r["cpu_s"] for r in sel],
                    [max(r[col], 1e-12) for r in sel],
                    "o-",
                    label=name(e, o),
                )
                for r in sel:
                    ax.annotate(
                        f"{r['nr']}x{r['nz']}", (r["cpu_s"], max(r[col], 1e-12)), fontsize=8
                    )
        ax.axvline(30.0, color="0.6", ls=":")
        ax.set_xlabel("CPU time, whole protocol [s] (1 core)")
        ax.set_ylabel(lab)
        ax.legend()
    fig.suptitle(f"FE die model, error vs reference {name(*ref_run[:2])} {ref_run[2]}x{ref_run[3]}")
    fig.tight_layout()
    fig.savefig(os.path.join(OUT, "fem_speed_error.png"), dpi=120)


if __name__ == "__main__":
    main()
