"""Where does the model's density fall short of the measured one (issue 3, Fig. 9)? A sensitivity
study of the hot-pressing protocol to the one parameter the paper fitted: the activation enthalpy
of grain-boundary diffusion dH_gb (184 kJ/mol in the paper and in SPEC; the default stays as is).
A lower dH_gb raises D_eff at every temperature (by exp(d(dH)/(R T)): x2.7 per -14 kJ/mol at
1400 degC) and moves the start of fast densification earlier in the heating ramp.

For each dH_gb and pressure the script runs the full protocol (loading, heating, 30 min hold,
cooling, unloading) and compares the six measured points of Table 2 (times as assumed in
benchmarks/paper_fig9.py). It reports the RMS difference per pressure and the dH_gb that minimises
it (parabola through the three best), so one can see whether a single diffusivity fits both
pressures: if the best values differ, the gap is not a calibration of D_gb alone.

    NUMBA_NUM_THREADS=1 python benchmarks/fig9_gap.py [--n 300] [--dH 184 164 154 144] [--pressures
    5e6 30e6]
        [--inertia 1e-3] [--out benchmarks/out]

Writes `fig9_gap.md` and `fig9_gap.png` (density histories and the measured points; RMS vs dH_gb).
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

import numpy as np

from multisinter.dem.material import get_material
from multisinter.dem.scenes import generate_die_packing, hot_pressing
from multisinter.dem.schedule import ProcessSchedule
from multisinter.dem.simulation import ContactModel, SimulationError

HERE = os.path.dirname(os.path.abspath(__file__))


def main(argv=None):
    from paper_fig9 import measured_points

    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--n", type=int, default=300, help="particles (default 300 in a 120 um die)")
    ap.add_argument(
        "--dH",
        nargs="+",
        type=float,
        default=[184.0, 164.0, 154.0, 144.0],
        help="activation enthalpies [kJ/mol]",
    )
    ap.add_argument("--pressures", nargs="+", type=float, default=[5e6, 30e6])
    ap.add_argument("--inertia", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=os.path.join(HERE, "out"))
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    m0 = get_material()
    pk = generate_die_packing(a.n, 200e-6 if a.n >= 1000 else 120e-6, material=m0, seed=a.seed)
    rows, runs, failed = [], [], []
    for p in a.pressures:
        sched = ProcessSchedule.hot_pressing(pressure=p)
        pts = measured_points(p, sched)
        for dH in a.dH:
            m = replace(m0, dH_gb=dH * 1e3)
            c0 = time.process_time()
            ds = None
            for safety in (0.2, 0.1):
                try:
                    ds = hot_pressing(
                        pk,
                        m,
                        ContactModel("hertz"),
                        schedule=sched,
                        inertia_target=a.inertia,
                        mass_scaling_mode="per_particle",
                        n_output=40,
                        safety=safety,
                    )
                    break
                except (
                    SimulationError
                ) as e:  # reported, not hidden; retried once with half the step
                    failed.append(
                        f"{p / 1e6:g} MPa, dH_gb {dH:g} kJ/mol, safety {safety:g}: {e} "
                        f"(after {time.process_time() - c0:.0f} s CPU)"
                    )
                    print(failed[-1], flush=True)
            if ds is None:
                continue
            cpu = time.process_time() - c0
            sim = np.array(
                [float(np.interp(t, ds.time.values, ds.relative_density.values)) for t, _, _ in pts]
            )
            meas = np.array([rho for _, rho, _ in pts])
            rows.append(
                dict(
                    p=p,
                    dH=dH,
                    cpu=cpu,
                    safety=float(ds.attrs["safety"]),
                    steps=int(ds.attrs["steps"]),
                    sim=sim,
                    meas=meas,
                    rms=float(np.sqrt(np.mean((sim - meas) ** 2))),
                    load=float(ds.relative_density.values[ds.stage.values == "loading"][-1]),
                )
            )
            runs.append((p, dH, ds, pts))
            print(
                p,
                dH,
                f"cpu {cpu:.0f} s",
                "sim",
                np.round(sim, 3),
                "rms",
                round(rows[-1]["rms"], 4),
                flush=True,
            )
    best = {}
    for p in a.pressures:
        rr = sorted((r for r in rows if r["p"] == p), key=lambda r: r["rms"])[:3]
        x, y = np.array([r["dH"] for r in rr]), np.array([r["rms"] for r in rr])
        c = np.polyfit(x, y, 2) if len(rr) == 3 else None
        edge = rr and rr[0]["dH"] in (min(a.dH), max(a.dH))
        best[p] = (
            f"at or beyond {rr[0]['dH']:g} kJ/mol (the RMS falls to the end of the range tried)"
            if edge or c is None or c[0] <= 0
            else f"{-c[1] / (2 * c[0]):.1f} kJ/mol"
        )
    lines = [
        f"# The density gap: sensitivity to dH_gb, {a.n} particles, HM, per-particle mass scaling, "
        f"I = {a.inertia:g}",
        "",
        "Command: `NUMBA_NUM_THREADS=1 python benchmarks/fig9_gap.py --n {} --dH {} --pressures "
        "{}`".format(
            a.n, " ".join(f"{x:g}" for x in a.dH), " ".join(f"{x:g}" for x in a.pressures)
        ),
        "",
        "The paper's value (and the default) is 184 kJ/mol; D_eff at 1400 degC relative to it: "
        "exp((184 - dH) 1e3 / (R 1673.15 K)).",
        "Simulated density at the six measured points (Table 2; point times as assumed in "
        "paper_fig9.py):",
        "",
        "| p [MPa] | dH_gb [kJ/mol] | D_eff(1400 C) / paper | step safety | end of loading | "
        "points 1-6 simulated | measured | RMS diff. | CPU [s] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        f = np.exp((184.0 - r["dH"]) * 1e3 / (8.314462618 * 1673.15))
        lines.append(
            f"| {r['p'] / 1e6:g} | {r['dH']:g} | {f:.1f} | {r['safety']:g} | {r['load']:.3f} | "
            f"{' '.join(f'{x:.3f}' for x in r['sim'])} | "
            f"{' '.join(f'{x:.3f}' for x in r['meas'])} | {r['rms']:.3f} | {r['cpu']:.0f} |"
        )
    if failed:
        lines += ["", "Runs that stopped (each retried once at safety 0.1):", ""] + [
            f"- {x}" for x in failed
        ]
    lines += [
        "",
        "Best-fitting dH_gb per pressure (minimum of the RMS difference, parabola through the "
        "three best): " + ", ".join(f"{p / 1e6:g} MPa: {best[p]}" for p in a.pressures) + ".",
    ]
    md = os.path.join(a.out, "fig9_gap.md")
    open(md, "w").write("\n".join(lines) + "\n")
    print("\n".join(lines))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [2, 1]})
    cmap = plt.get_cmap("viridis")
    for p, dH, ds, pts in runs:
        k = a.dH.index(dH)
        ls = "-" if p == max(a.pressures) else "--"
        axes[0].plot(
            ds.time / 60,
            ds.relative_density,
            ls,
            color=cmap(k / max(1, len(a.dH) - 1)),
            lw=1,
            label=f"{p / 1e6:g} MPa, dH {dH:g}",
        )
    for p in a.pressures:
        pts = measured_points(p, ProcessSchedule.hot_pressing(pressure=p))
        axes[0].plot(
            [t / 60 for t, _, _ in pts],
            [r for _, r, _ in pts],
            "ko" if p == max(a.pressures) else "ks",
            mfc="none",
            label=f"{p / 1e6:g} MPa measured",
        )
        rr = [r for r in rows if r["p"] == p]
        axes[1].plot([r["dH"] for r in rr], [r["rms"] for r in rr], "o-", label=f"{p / 1e6:g} MPa")
    axes[0].set_xlabel("time [min]")
    axes[0].set_ylabel("relative density")
    axes[0].legend(fontsize=6, ncol=2)
    axes[1].set_xlabel("dH_gb [kJ/mol]")
    axes[1].set_ylabel("RMS difference to the measured points")
    axes[1].axvline(184.0, color="0.5", ls=":", label="paper")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(md[:-3] + ".png", dpi=120)


if __name__ == "__main__":
    main()
