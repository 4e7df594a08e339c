"""Where the die model is dense and where it is not: density (and mean stress) at named points.

The full SPEC 6 protocol at 30 MPa, 1400 C, Olevsky material, die-wall friction mu_w = 0.3, for
the boundary options of SPEC 9 / issue 5: rigid or flexible punch, punch faces frictionless or
with Coulomb friction 0.3 (top only, or top and bottom). Values at the end of the loading stage
and at the end of the sintering hold, material points given by their initial normalized coordinates
(r/R, z/H0) (the Lagrangian cell that holds them), on two meshes to show which differences are
resolved; then a tall specimen (H/D = 1) where the wall reaches the axis. Writes
``benchmarks/out/fem_friction_field.md``.

    OMP_NUM_THREADS=1 python benchmarks/fem_friction_field.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from multisinter.fem import DieConfig, run_die  # noqa: E402
from multisinter.fem.convergence import probe_cells  # noqa: E402
from multisinter.homogenization.material_point import ProcessSchedule  # noqa: E402
from multisinter.homogenization.olevsky import OlevskyMaterial  # noqa: E402

OUT = os.path.join(os.path.dirname(__file__), "out")

# name: (r/R, z/h)
POINTS = {
    "centre (axis, mid-height)": (0.01, 0.5),
    "core (r = R/2, mid-height)": (0.5, 0.5),
    "under punch, axis": (0.01, 0.99),
    "under punch, r = R/2": (0.5, 0.99),
    "wall, mid-height": (0.99, 0.5),
    "top-wall corner": (0.99, 0.99),
    "bottom-wall corner": (0.99, 0.01),
    "bottom punch, axis": (0.01, 0.01),
}

OPTIONS = [
    ("rigid, punch faces frictionless", dict(punch="rigid")),
    ("rigid, top punch mu 0.3", dict(punch="rigid", punch_friction=0.3)),
    ("rigid, both punches mu 0.3", dict(punch="rigid", punch_friction=0.3, bottom_friction=0.3)),
    ("flexible, punch faces frictionless", dict(punch="flexible")),
    ("flexible, top punch mu 0.3", dict(punch="flexible", punch_friction=0.3)),
]


def at_points(ds, n):
    pr = np.array([p[0] for p in POINTS.values()])
    pz = np.array([p[1] for p in POINTS.values()])
    idx, _ = probe_cells(ds, n, pr, pz)
    rho = ds.relative_density.values[n][idx]
    S = ds.stress.values[n][idx]
    return rho, -np.trace(S, axis1=1, axis2=2) / 3.0


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="8x4 mesh only")
    ap.add_argument("--cases", nargs="*", default=None, help="subset, e.g. 30:16x8 120:8x8")
    args = ap.parse_args(argv)
    os.makedirs(OUT, exist_ok=True)
    mat = OlevskyMaterial()
    sched = ProcessSchedule.hot_pressing(30e6)
    meshes = [(0.03, 8, 4)] if args.quick else [(0.03, 8, 4), (0.03, 16, 8), (0.12, 8, 8)]
    if args.cases:
        meshes = [
            (float(h) / 1e3, *map(int, m.split("x"))) for h, m in (c.split(":") for c in args.cases)
        ]
    md = [
        "Full SPEC 6 protocol, 30 MPa, Olevsky material, die wall mu_w = 0.3, P2 triangles, dp54 "
        "rtol 1e-4. "
        "Relative density of the (Lagrangian) cell holding the material point that started at "
        "(r/R, z/H0); "
        "in brackets the difference to the centre (axis, mid-height) in units of 1e-4; "
        "p = -tr(sigma)/3 [MPa] at the end of the loading stage.",
        "",
    ]
    names = list(POINTS)
    for H, nr, nz in meshes:
        for label, opts in OPTIONS if (H, nr) == (0.03, 8) else [OPTIONS[k] for k in (0, 1, 3, 4)]:
            t0 = time.perf_counter()
            ds = run_die(mat, sched, DieConfig(height=H, nr=nr, nz=nz, wall_friction=0.3, **opts))
            wall = time.perf_counter() - t0
            nl = int(np.where(ds.stage.values == "loading")[0][-1])
            nh = int(np.where(ds.stage.values == "sintering")[0][-1])
            rl, pl = at_points(ds, nl)
            rh, _ = at_points(ds, nh)
            md += [
                f"### H0 = {H * 1e3:.0f} mm (H/D = {H / 0.12:.2f}), {label}, {nr}x{nz} ({wall:.0f} "
                "s)",
                "",
                "| point (r/R, z/H0) | rho end of loading | p end of loading [MPa] | rho end of "
                "hold |",
                "|---|---|---|---|",
            ]
            for k, name in enumerate(names):
                md.append(
                    f"| {name} {POINTS[name]} | {rl[k]:.5f} ({1e4 * (rl[k] - rl[0]):+.1f}) | "
                    f"{pl[k] / 1e6:.2f} | "
                    f"{rh[k]:.5f} ({1e4 * (rh[k] - rh[0]):+.1f}) |"
                )
            md.append(
                f"| specimen mean | {ds.mean_relative_density.values[nl]:.5f} | | "
                f"{ds.mean_relative_density.values[nh]:.5f} |"
            )
            F = ds.punch_force.values
            on = np.abs(F) > 1e-6 * np.abs(F).max()  # the unloading ends at p = 0
            balance = np.abs(F - ds.bottom_force - ds.wall_friction_force).values[on] / np.abs(
                F[on]
            )
            md += [
                "",
                f"Whole protocol: mass drift max |m/m0 - 1| = "
                f"{np.abs(ds.mass.values / ds.mass.values[0] - 1).max():.1e}, force balance max "
                f"|F_punch - F_bottom - F_wall| / F_punch = "
                f"{np.max(balance):.1e}"
                " "
                "(records with p > 1e-6 max p).",
                "",
            ]
            print("\n".join(md[-len(names) - 8 :]), flush=True)
    tag = "" if not args.cases else "_" + "_".join(c.replace(":", "mm_") for c in args.cases)
    with open(os.path.join(OUT, f"fem_friction_field{tag}.md"), "w") as f:
        f.write("\n".join(md) + "\n")


if __name__ == "__main__":
    main()
