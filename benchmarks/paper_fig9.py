"""The paper's Fig. 9 analog: relative density of the 1751-particle NiAl specimen through the
whole hot-pressing protocol (1400 degC, 30 min hold) at 5 and 30 MPa, HM and LM,
against the six measured points of Table 2 (`shared/data/nial_hot_pressing_density.csv`).

    python benchmarks/paper_fig9.py [--n 1751] [--laws hertz linear] [--pressures 5e6 30e6] [--tag
    _LM] [--out benchmarks/out]

Every law runs at every pressure given. Run it single-threaded (NUMBA_NUM_THREADS=1) on a shared
machine; the table gives wall and CPU time.

The paper does not give the times of the measured points. **Assumption** (stated in the data file
for points 4-6): points 1-3 lie on the heating ramp at 1100, 1250 and 1400 degC, points 4-6 at 10,
20 and 30 min into the hold (point 6 is its end). Writes `fig9_*.nc`, `fig9_hot_pressing.png` and
`fig9_hot_pressing.md` (simulated vs measured density at each point, wall time, steps).
"""

from __future__ import annotations

import argparse
import csv
import os
import time

import numpy as np

from multisinter.dem.material import get_material
from multisinter.dem.scenes import generate_die_packing, hot_pressing
from multisinter.dem.schedule import ProcessSchedule
from multisinter.dem.simulation import ContactModel
from multisinter.dem.sintering import CAPS, DEFAULT_CAP, DEFAULT_LAW, LAWS

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.join(HERE, "data", "nial_hot_pressing_density.csv")


def measured_points(pressure, schedule):
    """(time [s], density, point) for the pressure, with the time assumption of the module doc."""
    rows = [
        r
        for r in csv.DictReader(line for line in open(DATA) if not line.startswith("#"))
        if abs(float(r["pressure_MPa"]) * 1e6 - pressure) < 1.0
    ]
    b = schedule.boundaries
    heat = schedule.stages[1]
    t_heat = [
        b[1] + (T + 273.15 - heat.T_start) / (heat.T_end - heat.T_start) * heat.duration
        for T in (1100.0, 1250.0, 1400.0)
    ]
    t_hold = [b[2] + f * schedule.stages[2].duration for f in (1 / 3, 2 / 3, 1.0)]
    times = t_heat + t_hold
    return [
        (times[int(r["point"]) - 1], float(r["relative_density"]), int(r["point"])) for r in rows
    ]


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--n", type=int, default=1751, help="particles (default 1751)")
    ap.add_argument(
        "--laws",
        nargs="+",
        default=["hertz", "linear"],
        help="elastic laws (each at every pressure)",
    )
    ap.add_argument(
        "--pressures", nargs="+", type=float, default=[5e6, 30e6], help="punch pressures [Pa]"
    )
    ap.add_argument(
        "--inertia", type=float, default=1e-3, help="target inertia number (default 1e-3)"
    )
    ap.add_argument(
        "--mass-scaling-mode",
        default="uniform",
        choices=["uniform", "per_particle"],
        help="mass scaling (default uniform; per_particle: m_i' = m_i max(1, (r_mean / r_i)^2))",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--sintering-law",
        default=DEFAULT_LAW,
        choices=list(LAWS),
        help=f"sintering law (SPEC 3.3, dem.sintering; default {DEFAULT_LAW})",
    )
    ap.add_argument(
        "--neck-cap",
        default=DEFAULT_CAP,
        choices=list(CAPS),
        help=f"what happens at the neck cap a_max (default {DEFAULT_CAP})",
    )
    ap.add_argument(
        "--compare",
        nargs="*",
        default=[],
        help="earlier fig9_*.nc datasets (e.g. the HM runs) shown beside these runs in the table "
        "and plot",
    )
    ap.add_argument("--tag", default="", help="suffix of the output names")
    ap.add_argument("--out", default=os.path.join(HERE, "out"))
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    m = get_material()
    packing = generate_die_packing(a.n, 200e-6, material=m, seed=a.seed, progress=True)
    runs = []
    for p in a.pressures:
        for law in a.laws:
            sched = ProcessSchedule.hot_pressing(pressure=p)
            t0, c0 = time.perf_counter(), time.process_time()
            ds = hot_pressing(
                packing,
                m,
                ContactModel(law),
                schedule=sched,
                inertia_target=a.inertia,
                progress=True,
                sintering_law=a.sintering_law,
                neck_cap=a.neck_cap,
                mass_scaling_mode=a.mass_scaling_mode,
            )
            wall = time.perf_counter() - t0
            ds.attrs["wall_time_total"] = wall
            ds.attrs["cpu_time_total"] = time.process_time() - c0
            ds.to_netcdf(os.path.join(a.out, f"fig9_{law}_{p / 1e6:g}MPa{a.tag}.nc"))
            runs.append((p, law, sched, ds, wall))
    import xarray as xr

    for path in a.compare:
        ds = xr.load_dataset(path)
        p = float(ds.attrs["pressure"])
        runs.append(
            (
                p,
                f"{ds.attrs['elastic_model']} ({os.path.basename(path)})",
                ProcessSchedule.hot_pressing(pressure=p),
                ds,
                float(ds.attrs.get("wall_time_total", ds.attrs["wall_time"])),
            )
        )
        ds.attrs.setdefault("cpu_time_total", float("nan"))
    lines = [
        f"# Hot pressing, {a.n} particles, 1400 degC, 30 min hold (Fig. 9 analog)",
        "",
        f"Sintering law {a.sintering_law}, neck cap {a.neck_cap}; target inertia number "
        f"{a.inertia:g}, "
        f"{a.mass_scaling_mode} mass scaling. Command: `NUMBA_NUM_THREADS=1 python "
        "benchmarks/paper_fig9.py "
        f"--laws {' '.join(a.laws)} --pressures {' '.join(f'{x:g}' for x in a.pressures)} "
        f"--inertia {a.inertia:g} "
        f"--mass-scaling-mode {a.mass_scaling_mode} --sintering-law {a.sintering_law} --neck-cap "
        f"{a.neck_cap}" + (f" --tag {a.tag}" if a.tag else "") + "`",
        "",
        "Measured: Table 2 of the paper. Point times are an assumption (see the script).",
        "",
        "| p [MPa] | law | point | time [s] | measured | simulated | difference |",
        "|---|---|---|---|---|---|---|",
    ]
    for p, law, sched, ds, wall in runs:
        for t, rho, k in measured_points(p, sched):
            sim = float(np.interp(t, ds.time.values, ds.relative_density.values))
            lines.append(
                f"| {p / 1e6:g} | {law} | {k} | {t:.0f} | {rho:.3f} | {sim:.3f} | {sim - rho:+.3f} "
                "|"
            )
    lines += [
        "",
        "| p [MPa] | law | wall time [s] | CPU time [s] | steps | end-of-hold density | final "
        "density |",
        "|---|---|---|---|---|---|---|",
    ]
    for p, law, sched, ds, wall in runs:
        hold = float(ds.relative_density.values[ds.stage.values == "sintering"][-1])
        lines.append(
            f"| {p / 1e6:g} | {law} | {wall:.0f} | {ds.attrs['cpu_time_total']:.0f} | "
            f"{ds.attrs['steps']} | "
            f"{hold:.4f} | {float(ds.relative_density[-1]):.4f} |"
        )
    T_switch = 0.5 * m.melting_point
    lines += [
        "",
        "Flat stages (the paper: density kept at the same level while heating and cooling below "
        "the "
        f"switch at 0.5 T_m = {T_switch:.1f} K; densities interpolated from the records):",
        "",
        "| p [MPa] | law | end of loading | at the switch (heating) | change | at the switch "
        "(cooling) | "
        "end of cooling | change |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p, law, sched, ds, wall in runs:
        b = sched.boundaries
        heat, cool = sched.stages[1], sched.stages[3]
        t_up = b[1] + (T_switch - heat.T_start) / (heat.T_end - heat.T_start) * heat.duration
        t_down = b[3] + (T_switch - cool.T_start) / (cool.T_end - cool.T_start) * cool.duration
        r = [
            float(np.interp(t, ds.time.values, ds.relative_density.values))
            for t in (b[1], t_up, t_down, b[4])
        ]
        lines.append(
            f"| {p / 1e6:g} | {law} | {r[0]:.4f} | {r[1]:.4f} | {r[1] - r[0]:+.4f} | {r[2]:.4f} | "
            f"{r[3]:.4f} | "
            f"{r[3] - r[2]:+.4f} |"
        )
    open(os.path.join(a.out, f"fig9_hot_pressing{a.tag}.md"), "w").write("\n".join(lines) + "\n")
    print("\n".join(lines))
    try:
        from multisinter.workflows.plots import plot_hot_pressing

        meas = [
            (t, rho, f"{p / 1e6:g} MPa measured (Table 2)")
            for p, law, sched, ds, wall in runs
            if law == runs[0][1]
            for t, rho, k in measured_points(p, sched)
        ]
        plot_hot_pressing(
            [r[3] for r in runs],
            os.path.join(a.out, f"fig9_hot_pressing{a.tag}.png"),
            measured=meas,
            labels=[f"{r[1]} {r[0] / 1e6:g} MPa" for r in runs],
        )
    except ImportError:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(8, 4.5))
        for p, law, sched, ds, wall in runs:
            ax.plot(ds.time / 60, ds.relative_density, label=f"{law} {p / 1e6:g} MPa")
            for t, rho, k in measured_points(p, sched):
                ax.plot(t / 60, rho, "ko", ms=4)
        ax.set_xlabel("time [min]")
        ax.set_ylabel("relative density [-]")
        ax.legend()
        fig.savefig(os.path.join(a.out, f"fig9_hot_pressing{a.tag}.png"), dpi=120)


if __name__ == "__main__":
    main()
