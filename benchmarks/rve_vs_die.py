"""The RVE under closed-die control against the die scene (issue 4 consistency, SPEC 5-7), and the
temperature scaling of SPEC 8 against RVE runs at other temperatures.

Part 1: the full hot-pressing protocol (SPEC 6) on periodic RVEs of ``--n`` particles and several
packing seeds, under closed-die control (lateral strain rates 0, axial stress the schedule's
pressure): loading at room temperature, heating at 20 K/min (the contacts switch at 0.5 T_m),
the 30 min hold at 1400 degC. Their densification from the end of loading to the end of the
hold is compared with the die scene's (``dem.scenes.hot_pressing``, 1751 particles, the same
physics), whose walls the RVE does not have.

Part 2: hydrostatic 30 MPa runs of one packing at 1400, 1200 and 1000 degC; the strain rate at
the same density against the 1400 degC rate scaled by D_eff(T)/D_eff(1400 degC) (SPEC 8: exact in
the viscous-dominated limit; it fails where the elastic relaxation of the contacts is no longer
short against the process).

    python benchmarks/rve_vs_die.py [--n 500] [--seeds 3] [--pressure 30e6] [--skip-die]

Writes ``benchmarks/out/rve_vs_die.{md,png}``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def rve_protocol(n, seed, pressure, T_s=1673.15, hold=1800.0, rate_K_min=20.0, n_output=20):
    from multisinter.dem.material import T_ROOM, get_material
    from multisinter.homogenization.rve import RVE, Control, cached_packing

    m = get_material()
    r = RVE(*cached_packing(n, seed, 1e5, "hertz", "{}"), inertia_target=2e-3)
    t0 = time.perf_counter()
    d_load = r.run(Control.closed_die(pressure, pressure_start=0.0), duration=60.0, n_output=4)
    sim = r.sim
    solid_loaded = (sim.solid_volume() - sim.overlap_volume()) / sim.cell_volume()
    rate = rate_K_min / 60.0
    T_sw = m.T_switch
    d_h1 = r.run(
        Control.closed_die(pressure),
        duration=(T_sw - 1.0 - T_ROOM) / rate,
        temperature_rate=rate,
        n_output=4,
    )
    d_h2 = r.run(
        Control.closed_die(pressure),
        duration=(T_s - r.temperature) / rate,
        temperature_rate=rate,
        n_output=n_output,
    )
    d_hold = r.run(Control.closed_die(pressure), duration=hold, n_output=n_output)
    solid_end = (sim.solid_volume() - sim.overlap_volume()) / sim.cell_volume()
    wall = time.perf_counter() - t0
    t = np.concatenate([d["time"].values for d in (d_load, d_h1, d_h2, d_hold)])
    rho = np.concatenate([d["relative_density"].values for d in (d_load, d_h1, d_h2, d_hold)])
    return {
        "t": t,
        "rho": rho,
        "loaded": float(d_load["relative_density"].values[-1]),
        "heated": float(d_h2["relative_density"].values[-1]),
        "end": float(d_hold["relative_density"].values[-1]),
        "solid_loaded": solid_loaded,
        "solid_end": solid_end,
        "wall": wall,
    }


def die_protocol(pressure, out):
    """The die scene, stopped (checkpointed) at the end of loading and at the end of the hold, so
    that the interior solid fraction can be measured away from the walls."""
    from multisinter.dem.scenes import hot_pressing

    ck = os.path.join(out, f"die_{pressure / 1e6:g}MPa_checkpoint.nc")
    if os.path.exists(ck):
        os.remove(ck)
    t0 = time.perf_counter()
    n_out = 40
    hot_pressing(
        pressure=pressure,
        inertia_target=2e-3,
        n_output=n_out,
        checkpoint=ck,
        stop_after_records=n_out,
    )
    f_load = interior_fraction(ck)
    ds = hot_pressing(
        pressure=pressure,
        inertia_target=2e-3,
        n_output=n_out,
        checkpoint=ck,
        stop_after_records=3 * n_out,
    )
    f_end = interior_fraction(ck)
    st = ds["stage"].values
    rho = ds["relative_density"].values
    sf = ds["solid_fraction"].values
    return {
        "t": ds["time"].values,
        "rho": rho,
        "loaded": float(rho[st == "loading"][-1]),
        "heated": float(rho[st == "heating"][-1]),
        "end": float(rho[st == "sintering"][-1]),
        "solid_loaded": float(sf[st == "loading"][-1]),
        "solid_end": float(sf[st == "sintering"][-1]),
        "interior": (f_load, f_end),
        "wall": time.perf_counter() - t0,
    }


def interior_fraction(checkpoint, margins=(1.0, 2.0), n_points=200_000, seed=0):
    """Solid fraction (union of the spheres) inside the die at least ``margin`` mean diameters from
    the wall and the punches, by Monte Carlo over ``n_points`` points."""
    import xarray as xr
    from scipy.spatial import cKDTree

    ds = xr.load_dataset(checkpoint)
    pos = ds["pos"].values
    r = ds["radius"].values
    wp = ds["wall_point"].values  # bottom, top, cylinder
    R = float(ds["wall_radius"].values[2])
    cx, cy = wp[2, 0], wp[2, 1]
    zb, zt = wp[0, 2], wp[1, 2]
    d = 2 * r.mean()
    rng = np.random.default_rng(seed)
    tree = cKDTree(pos)
    res = {}
    for m in margins:
        a = R - m * d
        pts = np.column_stack(
            [
                rng.uniform(cx - a, cx + a, n_points),
                rng.uniform(cy - a, cy + a, n_points),
                rng.uniform(zb + m * d, zt - m * d, n_points),
            ]
        )
        pts = pts[np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) < a]
        dist, idx = tree.query(pts, k=12)
        res[m] = float(np.mean(np.any(dist < r[idx], axis=1)))
    return res


def temperature_scaling(
    n=300, seed=0, pressure=30e6, temps=(1673.15, 1473.15, 1273.15), final=0.70
):
    from multisinter.dem.material import get_material
    from multisinter.homogenization.identify import _interp, run_arrays
    from multisinter.homogenization.rve import run_rve_case

    m = get_material()
    rows = []
    ref = None
    for T in temps:
        t0 = time.perf_counter()
        ds = run_rve_case(
            control="hydrostatic",
            pressure=pressure,
            temperature=T,
            n_particles=n,
            seed=seed,
            final_density=final,
            n_output=20,
        )
        a = run_arrays(ds)
        grid = np.array([0.665, 0.675, 0.685])
        e = _interp(grid, a["rho"], a["e_dot"])
        if ref is None:
            ref = e
        scaled = ref * float(m.D_eff(T) / m.D_eff(temps[0]))
        rows.append((T, grid, e, scaled, time.perf_counter() - t0))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--pressure", type=float, default=30e6)
    ap.add_argument("--skip-die", action="store_true")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    rves = []
    for s in range(a.seeds):
        r = rve_protocol(a.n, s, a.pressure)
        print(
            f"RVE seed {s}: loaded {r['loaded']:.4f} heated {r['heated']:.4f} end {r['end']:.4f} "
            f"({r['wall']:.0f} s)",
            flush=True,
        )
        rves.append(r)
    die = None if a.skip_die else die_protocol(a.pressure, a.out)
    if die:
        print(
            f"die: loaded {die['loaded']:.4f} heated {die['heated']:.4f} end {die['end']:.4f} "
            f"({die['wall']:.0f} s)"
        )
    ts = temperature_scaling(pressure=a.pressure)
    P = a.pressure / 1e6
    lines = [
        f"# RVE (closed-die control) vs die scene, {P:g} MPa, 1400 degC, 30 min hold",
        "",
        f"Command: `python benchmarks/rve_vs_die.py --n {a.n} --seeds {a.seeds} --pressure "
        f"{a.pressure:g}` "
        "(one numba thread, shared host).",
        "",
        "Relative density (SPEC 7, mass over volume) after loading, heating and the hold; solid "
        "fraction",
        "(overlap lenses subtracted) after loading and the hold; for the die also the solid "
        "fraction of its",
        "interior, 1 and 2 mean diameters away from the wall and the punches (Monte Carlo, 2e5 "
        "points).",
        "",
        "| run | rel. density loaded | heated | end of hold | densification | solid fraction "
        "loaded | end | "
        "change | wall [s] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s_, r in enumerate(rves):
        lines.append(
            f"| RVE N={a.n} seed {s_} | {r['loaded']:.4f} | {r['heated']:.4f} | {r['end']:.4f} | "
            f"{r['end'] - r['loaded']:.4f} | {r['solid_loaded']:.4f} | {r['solid_end']:.4f} | "
            f"{r['solid_end'] - r['solid_loaded']:.4f} | {r['wall']:.0f} |"
        )
    dd = np.array([r["end"] - r["loaded"] for r in rves])
    ds_ = np.array([r["solid_end"] - r["solid_loaded"] for r in rves])

    def sd(x):
        return x.std(ddof=1) if len(x) > 1 else float("nan")

    lines.append(
        f"| RVE mean +- sd | | | | {dd.mean():.4f} +- {sd(dd):.4f} | | | {ds_.mean():.4f} +- "
        f"{sd(ds_):.4f} | |"
    )
    if die:
        lines.append(
            f"| die scene, 1751 particles | {die['loaded']:.4f} | {die['heated']:.4f} | "
            f"{die['end']:.4f} | "
            f"{die['end'] - die['loaded']:.4f} | {die['solid_loaded']:.4f} | "
            f"{die['solid_end']:.4f} | "
            f"{die['solid_end'] - die['solid_loaded']:.4f} | {die['wall']:.0f} |"
        )
        for m in sorted(die["interior"][0]):
            f0, f1 = die["interior"][0][m], die["interior"][1][m]
            lines.append(
                f"| die interior, {m:g} d from walls | | | | | {f0:.4f} | {f1:.4f} | {f1 - f0:.4f} "
                "| |"
            )
    lines += [
        "",
        f"## Temperature scaling (hydrostatic {P:g} MPa, 300 particles, seed 0)",
        "",
        "Volumetric strain rate at equal density against the 1400 degC rate scaled by "
        "D_eff(T)/D_eff(1400 degC).",
        "",
        "| T [degC] | density | e_dot RVE [1/s] | e_dot scaled [1/s] | error | wall [s] |",
        "|---|---|---|---|---|---|",
    ]
    for T, grid, e, sc, w in ts:
        for g, x, y in zip(grid, e, sc):
            lines.append(
                f"| {T - 273.15:.0f} | {g:.3f} | {x:.3e} | {y:.3e} | {abs(x / y - 1):.3f} | "
                f"{w:.0f} |"
            )
    with open(os.path.join(a.out, "rve_vs_die.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for s, r in enumerate(rves):
        ax.plot(
            r["t"] / 60,
            r["rho"] - r["loaded"],
            color="C0",
            alpha=0.7,
            label="RVE closed die" if s == 0 else None,
        )
    if die:
        ax.plot(die["t"] / 60, die["rho"] - die["loaded"], color="C3", label="die scene (1751)")
    ax.set_xlabel("time [min]")
    ax.set_ylabel("density change since the end of loading")
    ax.legend()
    ax.set_title(f"Closed-die RVE vs die scene, {P:g} MPa")
    fig.tight_layout()
    fig.savefig(os.path.join(a.out, "rve_vs_die.png"), dpi=120)


if __name__ == "__main__":
    main()
