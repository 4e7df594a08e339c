"""FE^2 against the cheaper material models on a coarse die with wall friction (issue 7).

Scene: the 120 mm die (30 mm fill), 4x2 P2 mesh (``--nr/--nz``), wall friction mu_w = 0.3, a
hold of ``--hold`` s at 1400 degC and 30 MPa from the FE^2 start state (250-particle RVE, seed 0,
0.3 s of closed die first). Runs:

- (a) FE^2, implicit coupling, k clusters: the reference; FE^2 with k+1 clusters gives the
  clustering error and (a) with dt_max halved the time-stepping error, the uncertainty of (a);
- (b) adaptive, k clusters: the table where a point lies in its trusted region, the cluster's RVE
  elsewhere. The trusted region is narrowed to densities <= ``--trusted-hi`` (default 0.6605, which
  the points pass in the last third of the hold), so that the run covers more than the table is
  trusted for and clusters switch from the table to their RVE at different times;
- (c) the table alone; (d) closed-form Olevsky;
- the coupling's stability: (a) again with ``iterations=1`` (the explicit coupling), and the
  frictionless one-cluster 2x1 case of ``tests/test_fe2.py`` explicit and implicit, where the
  RVE's sigma_zz must be -30 MPa.

The table is identified here from 250-particle RVE runs of the same seed
(``homogenization.identify``).
Writes benchmarks/results/fe2_comparison.{md,png}. 2.5 minutes with explicit RVEs, 28 s with
implicit ones
at --implicit-tol 0.2 (2 workers, 1 thread each; results/fe2_comparison_speed.md, 2026-12-24; 8
minutes on the
host of 2026-12-15):

    NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 python benchmarks/fe2_comparison.py
    NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 python benchmarks/fe2_comparison.py --integrator implicit
    # -> fe2_comparison_implicit.*
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time
import warnings

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
NOTES_MARK = "## Notes kept by hand"  # fe2_comparison.md from this heading on is not generated
sys.path.insert(0, os.path.dirname(HERE))


def _stress_stats(ds, k=None):
    """RVE sigma_zz [MPa] over the steps (all clusters, or cluster k) and the coupling residuals."""
    s = ds["cluster_rve_stress"].values[:-1, :, 1, 1] / 1e6
    r = ds["cluster_coupling_residual"].values[:-1]
    r1 = ds["cluster_coupling_residual_first"].values[:-1]
    if k is not None:
        s, r, r1 = s[:, k], r[:, k], r1[:, k]
    s = s[np.isfinite(s)]
    return dict(
        smin=float(np.min(s)),
        smax=float(np.max(s)),
        sstd=float(np.std(s)),
        rmax=float(np.nanmax(r)),
        rmean=float(np.nanmean(r)),
        r1mean=float(np.nanmean(r1)),
        steps=int(ds.attrs["fe2_steps"]),
        its=int(ds["coupling_iterations"].values[:-1].sum()),
    )


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--hold", type=float, default=3.0)
    ap.add_argument("--nr", type=int, default=4)
    ap.add_argument("--nz", type=int, default=2)
    ap.add_argument("--k", type=int, default=2)
    ap.add_argument("--friction", type=float, default=0.3)
    ap.add_argument("--n-particles", type=int, default=250)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--trusted-hi",
        type=float,
        default=0.6605,
        help="upper end of the table's trusted density range in (b)",
    )
    ap.add_argument("--no-stability", action="store_true", help="skip the explicit-coupling runs")
    ap.add_argument(
        "--integrator",
        default="explicit",
        choices=("explicit", "implicit"),
        help="the RVEs' scheme above T_switch (RVESpec.integrator) and that of the table's RVE "
        "runs; "
        "implicit writes results/fe2_comparison_implicit.{md,png}",
    )
    ap.add_argument(
        "--implicit-tol", type=float, default=0.05, help="implicit_tol of the implicit RVEs"
    )
    ap.add_argument(
        "--stem",
        default=None,
        help="output name in results/ (default fe2_comparison, "
        "fe2_comparison_implicit with --integrator implicit)",
    )
    a = ap.parse_args(argv)
    t_begin = time.perf_counter()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from multisinter.dem.schedule import ProcessSchedule, Stage
    from multisinter.fem import DieConfig, run_die
    from multisinter.homogenization.identify import identify_table, relative_cost
    from multisinter.homogenization.olevsky import OlevskyMaterial
    from multisinter.homogenization.rve import run_rve_case
    from multisinter.homogenization.table import TableMaterial
    from multisinter.workflows.fe2 import RVESpec, initial_state, run_fe2
    from multisinter.workflows.sweep import dask_client
    from multisinter.workflows.tasks import run_pinned

    T, P = 1673.15, 30e6
    sched = ProcessSchedule((Stage("sintering", a.hold, T, T, P, P),))
    cfg = DieConfig(nr=a.nr, nz=a.nz, wall_friction=a.friction)
    spec = RVESpec.from_packing(
        a.n_particles, seed=0, integrator=a.integrator, implicit_tol=a.implicit_tol
    )
    common = dict(
        n_particles=a.n_particles,
        seed=0,
        n_output=20,
        integrator=a.integrator,
        implicit_tol=a.implicit_tol,
    )
    cases = [
        dict(control="free_sintering", final_density=0.68, **common),
        dict(control="hydrostatic", pressure=5e6, final_density=0.72, **common),
        dict(control="hydrostatic", pressure=30e6, final_density=0.72, **common),
        dict(control="closed_die", pressure=30e6, final_density=0.72, **common),
    ]
    A, F, B = f"(a) FE2 k={a.k}", f"FE2 k={a.k + 1}", f"(b) adaptive k={a.k}"
    E = f"FE2 k={a.k} explicit"
    A2 = f"(a) FE2 k={a.k}, dt_max / 2"
    C1, C2 = "(c') table, FE2 driver steps", "(c') table, FE2 driver, dt_max / 2"
    out, stab, steps = {}, {}, {}
    with dask_client(n_workers=a.workers, verbose=False, dashboard=False) as client:
        # the start state and the table's RVE runs as tasks on the workers (the slowest runs first)
        t0 = time.perf_counter()
        start_f = client.submit(
            run_pinned, functools.partial(initial_state, spec, T, P, 0.3), pure=False
        )
        futures = {
            i: client.submit(run_pinned, functools.partial(run_rve_case, **cases[i]), pure=False)
            for i in sorted(range(len(cases)), key=lambda i: -relative_cost(cases[i]))
        }
        table_ds = identify_table(client.gather([futures[i] for i in range(len(cases))]))
        start = start_f.result()
        t_table = time.perf_counter() - t0
        rho0 = spec.build(start[0]).relative_density
        table = TableMaterial(table_ds, extrapolation="clamp")
        trusted = (0.5, float(a.trusted_hi))
        todo = [
            (A, dict(n_clusters=a.k)),
            (A2, dict(n_clusters=a.k, dt_max=0.05 * a.hold)),
            (F, dict(n_clusters=a.k + 1)),
            (
                B,
                dict(
                    n_clusters=a.k,
                    table=TableMaterial(table_ds, extrapolation="clamp"),
                    trusted_density=trusted,
                ),
            ),
        ]
        if not a.no_stability:
            todo.append((E, dict(n_clusters=a.k, iterations=1)))
        for name, kw in todo:
            ds = run_fe2(spec, sched, cfg, initial=start, client=client, **kw)
            (stab if name == E else steps if name == A2 else out)[name] = ds
            print(name, ds.attrs["wall_time_s"], float(ds.mean_relative_density[-1]), flush=True)
        # the table through the FE^2 driver's own explicit Euler steps (trusted everywhere: no RVE
        # is called): its difference from (c) is the time-stepping error of (a) and (b)
        for name, kw in ((C1, {}), (C2, dict(dt_max=0.05 * a.hold))):
            ds = run_fe2(
                spec,
                sched,
                cfg,
                initial=start,
                client=client,
                n_clusters=a.k,
                table=TableMaterial(table_ds, extrapolation="clamp"),
                trusted_density=(0.5, 0.99),
                **kw,
            )
            steps[name] = ds
            print(name, ds.attrs["wall_time_s"], float(ds.mean_relative_density[-1]), flush=True)
        if not a.no_stability:
            sched0 = ProcessSchedule((Stage("sintering", 3.0, T, T, P, P),))
            for it in (1, 4):
                ds = run_fe2(
                    spec,
                    sched0,
                    DieConfig(nr=2, nz=1),
                    initial=start,
                    client=client,
                    n_clusters=1,
                    iterations=it,
                )
                stab[f"frictionless 2x1 k=1, iterations={it}"] = ds
                print("frictionless", it, ds.attrs["wall_time_s"], flush=True)
    for name, m in (("(c) table", table), ("(d) Olevsky", OlevskyMaterial())):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ds = run_die(
                m, sched, DieConfig(nr=a.nr, nz=a.nz, wall_friction=a.friction, fill_density=rho0)
            )
        out[name] = ds
        print(name, ds.attrs["wall_time_s"], float(ds.mean_relative_density[-1]), flush=True)

    ref = out[A]
    rref = ref["relative_density"].values[-1]
    tref = float(ref["height"].values[0] - ref["height"].values[-1])
    wref = ref.attrs["wall_time_s"]

    def travel(ds):
        return float(ds["height"].values[0] - ds["height"].values[-1])

    fine = out[F]
    d_cl = float(np.max(np.abs(fine["relative_density"].values[-1] - rref)))
    t_cl = abs(travel(fine) - tref) / tref
    lines = [
        f"# FE2 vs adaptive vs table vs Olevsky: {a.nr}x{a.nz} P2 die mesh, mu_w = {a.friction}, "
        f"{a.hold:g} s hold at 1400 degC, 30 MPa",
        "",
        f"Written by `NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 python benchmarks/fe2_comparison.py` "
        f"(defaults: --nr {a.nr} --nz {a.nz} --k {a.k} --hold {a.hold:g} --trusted-hi "
        f"{a.trusted_hi} "
        f"--integrator {a.integrator} --implicit-tol {a.implicit_tol:g}).",
        "",
        f"RVE scheme above T_switch: **{a.integrator}** (`RVESpec.integrator`; the table's RVE "
        "runs too).",
        "",
        f"Start: {a.n_particles}-particle RVE (seed 0) after 0.3 s of closed die, relative density "
        f"{rho0:.4f}, "
        "the 120 mm x 30 mm fill. Table identified from 4 RVE runs of the same packing on the "
        "workers, beside "
        f"the start state's closed-die run, in {t_table:.0f} s "
        f"(density range {table.density_range[0]:.3f}-{table.density_range[1]:.3f}; not counted in "
        "(b), (c)). "
        "FE2 runs: implicit coupling (at most 4 solves and RVE advances per step, accepted when "
        "the "
        f"RVE's step-mean stress is within 0.05 p of the FE stress at its cluster), "
        f"{a.workers} dask workers with 1 thread each on a 2-core machine shared with other work; "
        f"(c), (d): one process. Reference: (a).",
        "",
        "| model | final mean density | punch travel [mm] | travel error vs (a) | max cell density "
        "error vs (a) "
        "| wall time [s] | cost vs (a) | RVE tasks |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, ds in out.items():
        rho = ds["relative_density"].values[-1]
        trav = travel(ds)
        lines.append(
            f"| {name} | {float(ds.mean_relative_density[-1]):.4f} | {1e3 * trav:.4f} | "
            f"{(trav - tref) / tref:+.2%} | {np.max(np.abs(rho - rref)):.4f} | "
            f"{ds.attrs['wall_time_s']:.1f} | "
            f"{ds.attrs['wall_time_s'] / wref:.3f} | {ds.attrs.get('fe2_tasks', 0)} |"
        )
    tab = out["(c) table"]
    e_t = (travel(tab) - tref) / tref
    e_d = float(np.max(np.abs(tab["relative_density"].values[-1] - rref)))
    lines += [
        "",
        f"**Uncertainty of (a)** (clustering error, k={a.k} vs k={a.k + 1}): punch travel "
        f"{t_cl:.2%}, "
        f"max cell density {d_cl:.4f}; largest in-cluster density spread (RMS) k={a.k}: "
        f"{float(ref['cluster_density_spread'].max()):.1e}. The packing scatter of a 250-particle "
        "RVE "
        "(about 0.002 in density over such a hold, tests/test_fe2.py) is not in this number: (a) "
        "is one seed.",
        "",
        f"**(c) vs (a):** punch travel {e_t:+.2%}, max cell density error {e_d:.4f}, at "
        f"{tab.attrs['wall_time_s'] / wref:.3f} of the wall time of (a) "
        f"(x{wref / tab.attrs['wall_time_s']:.0f} cheaper; the table's one-off identification, "
        f"{t_table:.0f} s, "
        f"is {t_table / wref:.2f} of one (a) run). "
        f"**(d) vs (a):** punch travel {(travel(out['(d) Olevsky']) - tref) / tref:+.1%} "
        f"(the Olevsky defaults are not fitted to this RVE).",
    ]
    a2 = steps[A2]
    e_a = (tref - travel(a2)) / travel(a2)
    rich = 2 * travel(a2) - tref  # first order in dt (the table runs below show it): Richardson
    lines += [
        "",
        f"**Time stepping of (a)** (explicit Euler in the node positions, {ref.attrs['fe2_steps']} "
        "steps, "
        f"dt_max = {0.1 * a.hold:g} s): against the same run with dt_max halved "
        f"({a2.attrs['fe2_steps']} steps, {a2.attrs['wall_time_s']:.0f} s): punch travel "
        f"{e_a:+.2%}, max cell density "
        f"{np.max(np.abs(a2['relative_density'].values[-1] - rref)):.4f}. Extrapolated to dt -> 0 "
        "(first order): "
        f"travel {1e3 * rich:.4f} mm; (c) against that: {(travel(tab) - rich) / rich:+.2%}. "
        "(c) against (a) with dt_max halved: travel "
        f"{(travel(tab) - travel(a2)) / travel(a2):+.2%}, "
        "max cell density "
        f"{np.max(np.abs(tab.relative_density.values[-1] - a2.relative_density.values[-1])):.4f}.",
    ]
    c1, c2 = steps[C1], steps[C2]
    e_step = (travel(c1) - travel(tab)) / travel(tab)
    lines += [
        "",
        f"**The same check on the table:** the table through the FE2 driver's explicit Euler steps "
        f"({c1.attrs['fe2_steps']} steps, dt_max = {0.1 * a.hold:g} s, as (a)) against (c) "
        "(adaptive dp54): "
        f"punch travel {e_step:+.2%}, max cell density "
        f"{np.max(np.abs(c1.relative_density.values[-1] - tab.relative_density.values[-1])):.4f}; "
        f"with dt_max halved ({c2.attrs['fe2_steps']} steps): travel "
        f"{(travel(c2) - travel(tab)) / travel(tab):+.2%} (first order). The table's law is "
        "stiffer in "
        "time than (a) (its densification rate is higher at the start of the hold and changes "
        "faster), so the same steps are less accurate "
        "on it: (b), which uses the table for most of the hold, carries up to this error; (a) "
        "does not.",
    ]
    # adaptivity
    ad = out[B]
    on_tab = ad["points_on_table"].values
    nq = ad.sizes["cell"] * ad.sizes["quadrature_point"]
    act = ad["cluster_active"].values
    mixed = int(np.sum((on_tab > 0) & (on_tab < nq)))
    first = [
        float(ad["time"].values[np.argmax(act[:, j] > 0)]) if np.any(act[:, j]) else float("nan")
        for j in range(act.shape[1])
    ]
    lines += [
        "",
        f"## Adaptivity (b): table trusted for density <= {a.trusted_hi}",
        "",
        f"Over {ad.sizes['time']} solves of {nq} quadrature points: {int(on_tab.sum())} point "
        "evaluations by the "
        f"table, {int(nq * ad.sizes['time'] - on_tab.sum())} by an RVE; "
        f"{int(act.sum())} cluster-steps called an RVE ({ad.attrs['fe2_tasks']} RVE tasks, "
        f"{ad.attrs['fe2_rve_catch_ups']} catch-up runs of idle RVEs) against "
        f"{int(ref['cluster_active'].values.sum())} cluster-steps ({ref.attrs['fe2_tasks']} tasks) "
        "in (a). "
        f"{mixed} solves had points on the table and points on an RVE at once. First RVE call per "
        "cluster: " + ", ".join(f"cluster {j}: t = {x:.2f} s" for j, x in enumerate(first)) + ".",
        "",
        "| time [s] | points on table | clusters on RVE |",
        "|---|---|---|",
    ]
    idx = sorted(
        set(np.linspace(0, ad.sizes["time"] - 1, 8).astype(int).tolist())
        | set(np.flatnonzero((on_tab > 0) & (on_tab < nq)).tolist())
    )
    for i in idx:
        lines.append(
            f"| {float(ad['time'].values[i]):.3f} | {int(on_tab[i])} / {nq} | "
            f"{', '.join(str(j) for j in np.flatnonzero(act[i])) or '-'} |"
        )
    if stab:
        lines += [
            "",
            "## Coupling stability: explicit (iterations=1) vs implicit (iterations <= 4, "
            "tolerance 0.05)",
            "",
            "RVE sigma_zz: step-mean axial stress returned by the RVEs (all clusters). Residual: "
            "|RVE step-mean stress - FE stress at the cluster| / p in the mean stress and the "
            "deviator along "
            "dev D (`cluster_coupling_residual`); for the explicit coupling the accepted and the "
            "first-solve "
            "residual are the same.",
            "",
            "| run | steps | solves+advances | RVE sigma_zz min..max [MPa] | std [MPa] | residual "
            "mean / max (accepted) "
            "| residual mean, first solve | final mean density | punch travel [mm] | wall [s] |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        rows = [(f"{A} (implicit)", ref), (E, stab.get(E))] + [
            (k, v) for k, v in stab.items() if k != E
        ]
        for name, ds in rows:
            if ds is None:
                continue
            st = _stress_stats(ds)
            lines.append(
                f"| {name} | {st['steps']} | {st['its']} | {st['smin']:.1f} .. {st['smax']:.1f} | "
                f"{st['sstd']:.1f} | {st['rmean']:.3f} / {st['rmax']:.3f} | {st['r1mean']:.3f} | "
                f"{float(ds.mean_relative_density[-1]):.4f} | {1e3 * travel(ds):.4f} | "
                f"{ds.attrs['wall_time_s']:.1f} |"
            )
    lines += [
        "",
        f"**The whole benchmark:** {time.perf_counter() - t_begin:.0f} s of wall time (imports, "
        "the dask "
        f"cluster's start, the start state, the table, every run above; the plot not included).",
    ]
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    stem = a.stem or "fe2_comparison" + ("" if a.integrator == "explicit" else "_" + a.integrator)
    md = os.path.join(HERE, "results", stem + ".md")
    kept = ""  # the sections below NOTES_MARK are written by hand: a new run keeps them
    if os.path.exists(md):
        with open(md) as f:
            old = f.read()
        if NOTES_MARK in old:
            kept = "\n" + old[old.index(NOTES_MARK) :]
    with open(md, "w") as f:
        f.write("\n".join(lines) + "\n" + kept)

    fig, ax = plt.subplots(2, 2, figsize=(12, 8))
    for name, ds in out.items():
        ax[0, 0].plot(ds["time"], ds["mean_relative_density"], label=name)
        ax[0, 1].plot(
            np.arange(ds.sizes["cell"]), ds["relative_density"].values[-1], "o-", label=name
        )
    ax[0, 0].set_xlabel("time in hold [s]")
    ax[0, 0].set_ylabel("mean relative density")
    ax[0, 0].legend(fontsize=8)
    ax[0, 1].set_xlabel("cell")
    ax[0, 1].set_ylabel("final relative density")
    names = list(out)
    ax[1, 0].bar(range(len(names)), [out[n].attrs["wall_time_s"] for n in names])
    ax[1, 0].set_xticks(
        range(len(names)), [n.split(" ", 1)[0] if n.startswith("(") else n for n in names]
    )
    ax[1, 0].set_yscale("log")
    ax[1, 0].set_ylabel("wall time [s]")
    for n, (name, ds) in enumerate([(f"{A} implicit", ref)] + list(stab.items())):
        s = ds["cluster_rve_stress"].values[:-1, :, 1, 1] / 1e6
        for j in range(s.shape[1]):  # one colour per run, one line style per cluster
            ax[1, 1].plot(
                ds["time"].values[:-1],
                s[:, j],
                ("-", "--", ":")[j % 3],
                color=f"C{n}",
                marker="." if "explicit" in name or "=1" in name else "o",
                ms=3,
                label=name + (" (one line per cluster)" if s.shape[1] > 1 else "")
                if j == 0
                else None,
            )
    ax[1, 1].axhline(-P / 1e6, color="k", lw=0.5)
    ax[1, 1].set_xlabel("time in hold [s]")
    ax[1, 1].set_ylabel("RVE step-mean sigma_zz [MPa]")
    ax[1, 1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(HERE, "results", stem + ".png"), dpi=110)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
