"""Mesh and step convergence of the FE die model, and the time of the recommended default.

Wall friction mu_w = 0.3, Olevsky material, 30 MPa: loading (60 s) + a 120 s hold at 1400 C
(the same case as tests/test_fem_die.py). Quantities at the end of the hold: punch displacement
and the density field on the material cells of the 4x2 mesh (``fem.convergence``). Orders from
successive differences (ratio 2). Then the whole SPEC 6 protocol with the recommended default
``DieConfig(wall_friction=0.3)`` (P2 8x4, adaptive dp54), timed on this core.
Writes ``benchmarks/out/fem_convergence.md``.

    OMP_NUM_THREADS=1 python benchmarks/fem_convergence.py
"""

from __future__ import annotations

import os
import sys
import time
import warnings

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from multisinter.dem.schedule import Stage  # noqa: E402
from multisinter.fem import DieConfig, DieModel, LockingWarning, run_die  # noqa: E402
from multisinter.fem.convergence import coarse_mesh, refinement_table  # noqa: E402
from multisinter.homogenization.material_point import ProcessSchedule  # noqa: E402
from multisinter.homogenization.olevsky import OlevskyMaterial  # noqa: E402

OUT = os.path.join(os.path.dirname(__file__), "out")


def fmt_rows(label, values, tab):
    rows = []
    for k, v in enumerate(values):
        dd = f"{tab['displacement_diff'][k - 1]:.3e}" if k else ""
        fd = f"{tab['field_diff'][k - 1]:.3e}" if k else ""
        do = f"{tab['displacement_order'][k - 2]:.2f}" if k >= 2 else ""
        fo = f"{tab['field_order'][k - 2]:.2f}" if k >= 2 else ""
        rows.append(
            f"| {label} | {v} | {tab['displacement'][k] * 1e3:.6f} | {dd} | {do} | {fd} | {fo} |"
        )
    return rows


def main():
    warnings.simplefilter("ignore", LockingWarning)
    os.makedirs(OUT, exist_ok=True)
    mat = OlevskyMaterial()
    s = ProcessSchedule(
        (
            Stage("loading", 60.0, 293.15, 293.15, 0.0, 30e6),
            Stage("sintering", 120.0, 1673.15, 1673.15, 30e6, 30e6),
        )
    )
    coarse = coarse_mesh(DieConfig(), 4, 2)
    hdr = [
        "| study | level | punch displacement [mm] | diff to previous | observed order | "
        "density-field RMS diff | observed order |",
        "|---|---|---|---|---|---|---|",
    ]
    md = [
        "Wall friction 0.3, 30 MPa, loading + 120 s hold; end of the hold. Orders from successive "
        "differences (refinement ratio 2).",
        "",
    ]
    for order, expected in (
        (2, "2 (corner singularities of the friction; smooth P2 would give 3)"),
        (1, "locks (not recommended)"),
    ):
        runs, t0 = [], time.perf_counter()
        for n in (2, 4, 8):
            runs.append(
                run_die(
                    mat,
                    s,
                    DieConfig(
                        nr=2 * n,
                        nz=n,
                        order=order,
                        wall_friction=0.3,
                        rtol=1e-7,
                        dt_initial_fraction=0.02,
                        dt_max_fraction=0.5,
                    ),
                )
            )
        tab = refinement_table(runs, coarse)
        md += [
            f"Mesh refinement, P{order} triangles, adaptive dp54 rtol 1e-7 (time error < 1e-10); "
            "expected order "
            f"{expected}; {time.perf_counter() - t0:.1f} s",
            "",
        ] + hdr
        md += fmt_rows(f"mesh P{order}", ["4x2", "8x4", "16x8"], tab) + [""]
        print("\n".join(md[-6:]), flush=True)
    for method, expected in (("dp54", 5), ("bs32", 3), ("euler", 1)):
        dts = [60.0 / 2**k for k in range(5 if method != "dp54" else 4)]
        runs = [
            run_die(
                mat,
                s,
                DieConfig(
                    nr=4, nz=2, wall_friction=0.3, method=method, adaptive=False, dt_fixed=dt
                ),
            )
            for dt in dts
        ]
        tab = refinement_table(runs, coarse)
        md += [
            f"Step refinement, fixed steps, {method} (expected order {expected}), P2 4x2",
            "",
        ] + hdr
        md += fmt_rows(method, [f"dt={dt:g} s" for dt in dts], tab) + [""]
        print("\n".join(md[-len(dts) - 4 :]), flush=True)
    cfg = DieConfig(wall_friction=0.3)
    model = DieModel(mat, ProcessSchedule.hot_pressing(30e6), cfg)
    t0 = time.perf_counter()
    ds = model.run()
    wall = time.perf_counter() - t0
    md += [
        f"Recommended default, whole SPEC 6 protocol (30 MPa, mu_w 0.3): P{cfg.order} "
        f"{cfg.element} "
        f"{cfg.nr}x{cfg.nz}, {cfg.method} rtol {cfg.rtol:g}: {wall:.1f} s wall on one core "
        f"(OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}), {ds.sizes['time'] - 1} "
        "steps, "
        f"{model.n_solves} solves, {model.dofs.n} DOFs, final mean density "
        f"{ds.mean_relative_density.values[-1]:.4f}."
    ]
    print(md[-1])
    with open(os.path.join(OUT, "fem_convergence.md"), "w") as f:
        f.write("\n".join(md) + "\n")


if __name__ == "__main__":
    main()
