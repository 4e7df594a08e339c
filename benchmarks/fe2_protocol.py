"""FE^2 of the whole hot-pressing protocol (30 MPa; ``--pressure``) on the default die mesh (issue
17).

``run_fe2(..., outside=table)``: loading, heating up to the switch, cooling below it and unloading
on the RVE-identified table (the RVE's response there is not a viscous law); from the switch
temperature on heating to it again on cooling, live RVEs (k clusters, implicit scheme), each
cluster's RVE compacted at room temperature to its cluster's density at the switch
(``workflows.fe2.loaded_state``).

Rows:

- (a) FE^2, k clusters, the die's default 8 x 4 P2 mesh, wall friction 0.3, on two dask workers;
- (a') the same with ``dT_max`` halved (``--no-dT-check`` skips it): the temperature-step error;
- (a'') the same with one cluster more (``--no-k-check`` skips it): the clustering error;
- (c) the same table alone through the die model's own adaptive steps (what the main job runs).

The table is identified first from RVE runs of the same packing
(``workflows.fe2.identify_outside_table``: free sintering, hydrostatic at 5 and 30 MPa and the
process pressure, closed die at the process pressure to ``--final-density``, a room-temperature
compaction to
50 MPa), not counted in the FE^2 time.

    python benchmarks/fe2_protocol.py            # about 15 minutes on 2 cores
    python benchmarks/fe2_protocol.py --quick    # a 60 K/min protocol with a 60 s hold (a smoke
    run)

Writes ``benchmarks/results/fe2_protocol.{md,png}`` (``--out`` another stem).
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def at(ds, t):
    """The record at time ``t`` [s] (every run's steps end on the stage boundaries)."""
    i = int(np.argmin(np.abs(ds["time"].values - t)))
    assert abs(ds["time"].values[i] - t) < 1e-6 * max(t, 1.0), (ds["time"].values[i], t)
    return i


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--nr", type=int, default=8)
    ap.add_argument("--nz", type=int, default=4)
    ap.add_argument("--friction", type=float, default=0.3)
    ap.add_argument("--k", type=int, default=2, help="clusters (one RVE each)")
    ap.add_argument("--n-particles", type=int, default=250)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--implicit-tol", type=float, default=0.2)
    ap.add_argument(
        "--dT-max",
        type=float,
        default=10.0,
        help="largest temperature change of a coupled step [K]",
    )
    ap.add_argument("--pressure", type=float, default=30e6, help="punch pressure [Pa]")
    ap.add_argument("--hold", type=float, default=1800.0, help="[s]")
    ap.add_argument("--rate", type=float, default=20.0, help="heating and cooling rate [K/min]")
    ap.add_argument(
        "--final-density", type=float, default=0.88, help="end of the table's sintering runs"
    )
    ap.add_argument("--no-dT-check", action="store_true", help="skip the run with dT_max halved")
    ap.add_argument("--no-k-check", action="store_true", help="skip the run with one cluster more")
    ap.add_argument(
        "--quick", action="store_true", help="60 K/min, a 60 s hold, a 4 x 2 mesh, no dT check"
    )
    ap.add_argument("--out", default=str(HERE / "results" / "fe2_protocol"))
    a = ap.parse_args(argv)
    if a.quick:
        a.rate, a.hold, a.nr, a.nz, a.no_dT_check, a.no_k_check = 60.0, 60.0, 4, 2, True, True
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from multisinter.dem.schedule import ProcessSchedule
    from multisinter.fem import DieConfig, run_die
    from multisinter.homogenization.table import TableMaterial
    from multisinter.workflows.fe2 import RVESpec, identify_outside_table, run_fe2
    from multisinter.workflows.sweep import dask_client

    P = float(a.pressure)
    sched = ProcessSchedule.hot_pressing(
        P, hold=a.hold, heating_rate=a.rate / 60.0, cooling_rate=a.rate / 60.0
    )
    cfg = DieConfig(nr=a.nr, nz=a.nz, wall_friction=a.friction)
    spec = RVESpec.from_packing(
        a.n_particles, seed=0, integrator="implicit", implicit_tol=a.implicit_tol
    )
    t0 = time.perf_counter()
    table_ds = identify_outside_table(spec, pressure=P, final_density=a.final_density)
    t_table = time.perf_counter() - t0
    print(f"table: {t_table:.1f} s", flush=True)

    def table():
        return TableMaterial(table_ds, extrapolation="olevsky")

    out, cpu = {}, {}
    A, A2, A3, C = (
        f"(a) FE2 k={a.k}",
        f"(a') FE2 k={a.k}, dT_max / 2",
        f"(a'') FE2 k={a.k + 1}",
        "(c) table",
    )
    with dask_client(n_workers=a.workers, verbose=False, dashboard=False) as client:
        todo = (
            [(A, a.dT_max, a.k)]
            + ([] if a.no_dT_check else [(A2, 0.5 * a.dT_max, a.k)])
            + ([] if a.no_k_check else [(A3, a.dT_max, a.k + 1)])
        )
        for name, dT, k in todo:
            c0 = time.process_time()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ds = run_fe2(
                    spec, sched, cfg, n_clusters=k, outside=table(), client=client, dT_max=dT
                )
            cpu[name] = time.process_time() - c0
            out[name] = ds
            print(
                name,
                f"{ds.attrs['wall_time_s']:.1f} s",
                float(ds.mean_relative_density[-1]),
                flush=True,
            )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c0 = time.process_time()
        tab = table()
        ds = run_die(
            tab,
            sched,
            DieConfig(nr=a.nr, nz=a.nz, wall_friction=a.friction, fill_density=tab.fill_density),
        )
        cpu[C] = time.process_time() - c0
    out[C] = ds
    print(C, f"{ds.attrs['wall_time_s']:.1f} s", float(ds.mean_relative_density[-1]), flush=True)

    ref = out[A]
    b = np.asarray(sched.boundaries, float)

    def travel(ds, i=-1):
        return float(ds["height"].values[0] - ds["height"].values[i]) * 1e3

    lines = [
        f"# FE2 of the whole hot-pressing protocol: {a.nr}x{a.nz} P2 die mesh, mu_w = "
        f"{a.friction}, {P / 1e6:g} MPa, "
        f"1400 degC, {a.hold:g} s hold, {a.rate:g} K/min",
        "",
        f"Written by `python benchmarks/fe2_protocol.py{' --quick' if a.quick else ''}` "
        "(`run_fe2(..., "
        f"outside=table)`, {a.k} clusters of {a.n_particles}-particle RVEs, implicit scheme, "
        "implicit_tol "
        f"{a.implicit_tol:g}, dT_max {a.dT_max:g} K, {a.workers} dask workers of one thread on "
        "this 2-core "
        f"machine).",
        "",
        f"The outside material (and (c)) is the table identified from RVE runs of the same packing "
        f"(`workflows.fe2.identify_outside_table`: free sintering, hydrostatic at "
        f"{', '.join(f'{q / 1e6:g}' for q in sorted({5e6, 30e6, P}))} MPa, "
        f"closed die at {P / 1e6:g} MPa to {a.final_density:g}, a room-temperature compaction to "
        "50 MPa) in "
        f"{t_table:.0f} s (density range {tab.density_range[0]:.3f}-{tab.density_range[1]:.3f}, "
        "Olevsky "
        f"extrapolation above it; not counted below). Sintering window (T >= T_switch): "
        f"{ref.attrs['fe2_window_start_s']:.1f} to {ref.attrs['fe2_window_end_s']:.1f} s of "
        f"{float(sched.duration):.0f} s.",
        "",
        "| run | end of loading | end of hold | final mean density | punch travel [mm] | coupled "
        "steps | "
        "RVE tasks | wall time [s] | CPU of this process [s] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, ds in out.items():
        coupled = int(ds["rve_coupled"].values.sum()) if "rve_coupled" in ds else 0
        tasks = ds.attrs.get("fe2_tasks", 0)
        lines.append(
            f"| {name} | {float(ds.mean_relative_density[at(ds, b[1])]):.4f} | "
            f"{float(ds.mean_relative_density[at(ds, b[3])]):.4f} | "
            f"{float(ds.mean_relative_density[-1]):.4f} | {travel(ds):.3f} | {coupled} | {tasks} | "
            f"{ds.attrs['wall_time_s']:.1f} | {cpu[name]:.1f} |"
        )
    rr, rc = ref["relative_density"].values[-1], out[C]["relative_density"].values[-1]
    lines += [
        "",
        "**(c) vs (a):** final mean density "
        f"{float(out[C].mean_relative_density[-1] - ref.mean_relative_density[-1]):+.4f}, "
        f"largest cell difference {float(np.max(np.abs(rc - rr))):.4f}, punch travel "
        f"{(travel(out[C]) - travel(ref)) / travel(ref):+.2%}.",
    ]

    def against(other):
        """``ref`` - ``other``: end of hold, final mean density, largest final cell difference,
        punch travel."""
        other_end = float(other.mean_relative_density[at(other, b[3])])
        return (
            "end of hold "
            f"{float(ref.mean_relative_density[at(ref, b[3])] - other_end):+.5f}"
            ", "
            "final mean density "
            f"{float(ref.mean_relative_density[-1] - other.mean_relative_density[-1]):+.5f}, "
            "largest cell difference "
            f"{float(np.max(np.abs(rr - other['relative_density'].values[-1]))):.5f}, "
            f"punch travel {(travel(ref) - travel(other)) / travel(other):+.2%}."
        )

    if A2 in out:
        lines += [
            "",
            f"**Temperature step** (dT_max {a.dT_max:g} against {0.5 * a.dT_max:g} K): "
            f"{against(out[A2])}",
        ]
    if A3 in out:
        lines += [
            "",
            f"**Clusters** (k = {a.k} against {a.k + 1}; the clustering error): {against(out[A3])}",
        ]
    hi = tab.density_range[1]
    above = out[C]["mean_relative_density"].values > hi

    def gap(t):
        return float(
            np.interp(t, out[C]["time"].values, out[C]["mean_relative_density"].values)
            - np.interp(t, ref["time"].values, ref["mean_relative_density"].values)
        )

    if above.any():
        past = float(out[C]["time"].values[np.argmax(above)])
        lines += [
            "",
            f"Where (c) leaves its table: its mean density passes the table's last row ({hi:.3f}) "
            "at "
            f"t = {past:.0f} s (the hold runs {b[2]:.0f}-{b[3]:.0f} s); above it the table's "
            "viscosities "
            "follow the Olevsky porosity law from the edge. (c) - (a) in mean density: "
            f"{gap(b[2]):+.4f} at "
            f"the start of the hold, {gap(past):+.4f} there, {gap(b[3]):+.4f} at the end of the "
            "hold, "
            f"{gap(float(b[-1])):+.4f} at the end.",
        ]
    else:
        lines += [
            "",
            f"(c) stays inside its table (mean density below its last row, {hi:.3f}). (c) - (a) in "
            "mean "
            f"density: {gap(b[2]):+.4f} at the start of the hold, {gap(b[3]):+.4f} at its end, "
            f"{gap(float(b[-1])):+.4f} at the end.",
        ]
    co = ref["rve_coupled"].values.astype(bool)
    res = ref["cluster_coupling_residual"].values[co]
    cluster_rho0 = ref.cluster_relative_density.values[co][0, 0]
    lines += [
        "",
        f"Coupling of (a): residual after the accepted iteration median {np.nanmedian(res):.3f}, "
        "largest "
        f"{np.nanmax(res):.3f} (of the punch pressure; accepted at 0.05 or after 4 iterations); "
        f"{int(np.sum(ref['coupling_iterations'].values[co] == 4))} of {int(co.sum())} steps used "
        "all 4 iterations. "
        "The first cluster RVE starts the window "
        f"{float(ref.cluster_rve_density.values[co][0, 0] - cluster_rho0):+.1e}"
        " "
        "off its cluster's density (its closed-die presinter).",
    ]
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out + ".md").write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for name, ds in out.items():
        t = ds["time"].values / 60.0
        ax[0].plot(t, ds.mean_relative_density.values, label=name)
        ax[1].plot(ds["temperature"].values - 273.15, ds.mean_relative_density.values, label=name)
    for x in ax:
        x.set_ylabel("mean relative density")
        x.grid(alpha=0.3)
    ax[0].set_xlabel("time [min]")
    ax[1].set_xlabel("temperature [degC]")
    ax[0].legend()
    fig.suptitle("FE2 of the whole protocol vs the RVE-identified table")
    fig.tight_layout()
    fig.savefig(a.out + ".png", dpi=120)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
