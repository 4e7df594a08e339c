"""The paper's Fig. 10 analog: relative density against punch pressure during die compaction at
room temperature, linear (LM) and Hertz (HM) contact, the same 1751-particle packing.

    python benchmarks/paper_fig10.py [--pressure 30e6] [--n 1751] [--seed 0] [--out benchmarks/out]

Writes ``fig10_die_{hertz,linear}.nc``, ``fig10_die.png`` and ``fig10_die.md`` (density at a few
pressures for both laws, wall time, time scaling, the largest kinetic/elastic energy ratio).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from multisinter.dem.material import get_material
from multisinter.dem.scenes import die, generate_die_packing
from multisinter.dem.simulation import ContactModel


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--pressure", type=float, default=30e6, help="final punch pressure [Pa] (default 30e6)"
    )
    ap.add_argument(
        "--n", type=int, default=1751, help="number of particles (default 1751, the paper's)"
    )
    ap.add_argument("--seed", type=int, default=0, help="packing seed (default 0)")
    ap.add_argument(
        "--out", default=os.path.join(os.path.dirname(__file__), "out"), help="output folder"
    )
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    m = get_material()
    t0 = time.perf_counter()
    packing = generate_die_packing(a.n, 200e-6, material=m, seed=a.seed, progress=True)
    t_pack = time.perf_counter() - t0
    runs = {}
    for el in ("linear", "hertz"):
        runs[el] = die(
            packing, m, ContactModel(el), pressure=a.pressure, n_output=60, progress=True
        )
        runs[el].to_netcdf(os.path.join(a.out, f"fig10_die_{el}.nc"))
    from multisinter.workflows.plots import plot_die

    plot_die(
        [runs["linear"], runs["hertz"]],
        os.path.join(a.out, "fig10_die.png"),
        labels=["LM (beta = 0.5)", "HM"],
    )
    lines = [
        f"# Die compaction, {a.n} particles, {a.pressure / 1e6:g} MPa (Fig. 10 analog)",
        "",
        f"Packing generation: {t_pack:.1f} s; initial relative density "
        f"{float(runs['hertz'].relative_density[0]):.4f}.",
        "",
        "| pressure [MPa] | rho_rel LM | rho_rel HM |",
        "|---|---|---|",
    ]
    for frac in (0.1, 0.25, 0.5, 0.75, 1.0):
        p = frac * a.pressure
        row = [f"{p / 1e6:.1f}"]
        for el in ("linear", "hertz"):
            ds = runs[el]
            row.append(
                f"{np.interp(p, ds.punch_stress_top.values, ds.relative_density.values):.4f}"
            )
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        "| law | wall time [s] | steps | time scaling | max KE/E_el (p >= 20 %) |",
        "|---|---|---|---|---|",
    ]
    for el in ("linear", "hertz"):
        at = runs[el].attrs
        lines.append(
            f"| {el} | {at['wall_time']:.1f} | {at['steps']} | {at['time_scaling']:.3g} | "
            f"{at['max_kinetic_to_elastic_ratio']:.2e} |"
        )
    open(os.path.join(a.out, "fig10_die.md"), "w").write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
