"""The quasi-static implicit scheme of the sintering stages (``numerics.integrator = "implicit"``,
dem.quasistatic) against the explicit one (leap-frog with time and mass scaling, the default) in the
hot-pressing die (issue 17): the same packings, the same law, the full protocol; end-of-hold and
final relative densities, their differences, and the CPU time of each run (``time.process_time``,
numba compilation excluded by a warm-up run). Then the effect of the implicit regularisation (the
tangential drag eps_t, scene key ``numerics.implicit_drag``, and the absolute drag eps_a of
:class:`dem.quasistatic.QuasiStatic`) on the end-of-hold density.

Writes ``benchmarks/results/implicit_vs_explicit.md`` (rewritten after every run, so a partial run
leaves its rows), ``implicit_vs_explicit.png``, with ``--regularisation``
``implicit_vs_explicit_regularisation.md``, and with ``--tolerances`` the implicit scheme's speed
against its step error (``numerics.implicit_tol``, the first seed, each pressure, the smallest
tolerance the reference; the explicit run beside it) in ``implicit_vs_explicit_tolerance.md`` and
``.png``.

    NUMBA_NUM_THREADS=1 python benchmarks/implicit_vs_explicit.py                # 300 particles,
    seeds 0 1 2, 30 and 5 MPa
    NUMBA_NUM_THREADS=1 python benchmarks/implicit_vs_explicit.py --no-comparison --regularisation
    --seeds 0 --pressures 30e6
    NUMBA_NUM_THREADS=1 python benchmarks/implicit_vs_explicit.py --n 1751 --die 200e-6 --seeds 0
    --pressures 30e6
    NUMBA_NUM_THREADS=1 python benchmarks/implicit_vs_explicit.py --no-comparison --seeds 0
    --tolerances 0.0125 0.05 0.1 0.2 0.5
"""

from __future__ import annotations

import argparse
import functools
import importlib
import os
import sys
import time

import numpy as np

from multisinter.dem import quasistatic
from multisinter.dem.material import get_material
from multisinter.dem.scenes import generate_die_packing, hot_pressing
from multisinter.dem.schedule import ProcessSchedule
from multisinter.dem.simulation import ContactModel

HP = importlib.import_module(
    "multisinter.dem.scenes.hot_pressing"
)  # the scene's module (dem.scenes.hot_pressing is its function)
OUT = os.path.join(os.path.dirname(__file__), "results")


def _run(pk, m, pressure, hold, integrator, n_output, eps_a=None, stop_at_hold=False, **kw):
    """One full protocol (or up to the end of the hold); returns (dataset, CPU seconds)."""
    sched = ProcessSchedule.hot_pressing(pressure=pressure, hold=hold)
    saved = HP.QuasiStatic
    if (
        eps_a is not None
    ):  # the absolute drag is not a scene key: set it on the integrator the scene builds
        HP.QuasiStatic = functools.partial(quasistatic.QuasiStatic, eps_absolute=eps_a)
    try:
        t0 = time.process_time()
        ds = hot_pressing(
            pk,
            m,
            ContactModel("hertz"),
            schedule=sched,
            n_output=n_output,
            integrator=integrator,
            stop_after_records=3 * n_output if stop_at_hold else None,
            **kw,
        )
        cpu = time.process_time() - t0
    finally:
        HP.QuasiStatic = saved
    return ds, cpu


def _end_of_hold(ds):
    st = ds.stage.values
    return float(ds.relative_density.values[st == "sintering"][-1])


def _write(path, args, rows, n_particles):
    L = [
        "# Implicit (quasi-static) vs explicit scheme of the sintering stages (issue 17)",
        "",
        f"Hot-pressing die, {n_particles} particles, die diameter {args.die * 1e6:g} um, Hertz, "
        "the scene's "
        f"default sintering law and neck cap, hold {args.hold:g} s, 20 K/min, loading and "
        "unloading 60 s; "
        f"{args.n_output} records per stage. CPU: `time.process_time()` of `hot_pressing` alone "
        "(packing "
        "generation and numba compilation excluded), one thread (`NUMBA_NUM_THREADS=1`), on a "
        "shared 2-core "
        "machine (timings are upper bounds).",
        "",
        "Command: `NUMBA_NUM_THREADS=1 python benchmarks/implicit_vs_explicit.py "
        + " ".join(args.argv)
        + "`",
        "",
        "| seed | p [MPa] | rho end of hold, explicit | implicit | diff | rho final, explicit | "
        "implicit | diff "
        "| CPU explicit [s] | CPU implicit [s] | implicit part [s] | implicit steps | solves |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        L.append(
            f"| {r['seed']} | {r['p'] / 1e6:g} | {r['he']:.4f} | {r['hi']:.4f} | "
            f"{r['hi'] - r['he']:+.4f} | "
            f"{r['fe']:.4f} | {r['fi']:.4f} | {r['fi'] - r['fe']:+.4f} | {r['ce']:.1f} | "
            f"{r['ci']:.1f} | "
            f"{r['qcpu']:.1f} | {r['steps']} | {r['solves']} |"
        )
    if rows:
        dh = np.array([r["hi"] - r["he"] for r in rows])
        df = np.array([r["fi"] - r["fe"] for r in rows])
        L += [
            "",
            f"Largest |difference|: end of hold {np.abs(dh).max():.4f}, final "
            f"{np.abs(df).max():.4f} "
            f"(mean {dh.mean():+.4f} and {df.mean():+.4f}); issue target 0.002.",
            "`implicit part`: CPU inside `QuasiStatic.advance` (the rest of the implicit run is "
            "the explicit "
            "loading, heating to the switch, cooling below it and unloading, and the records).",
        ]
    with open(path, "w") as f:
        f.write("\n".join(L) + "\n")


def _write_reg(path, args, reg, n_particles):
    L = [
        "# Implicit scheme: the effect of its regularisation on the end-of-hold density (issue 17)",
        "",
        f"Hot-pressing die, {n_particles} particles, die diameter {args.die * 1e6:g} um, seed "
        f"{args.seeds[0]}, "
        f"{args.pressures[0] / 1e6:g} MPa, hold {args.hold:g} s (runs stopped at the end of the "
        "hold). eps_t: the "
        "tangential drag (`numerics.implicit_drag`), eps_a: the absolute drag of "
        "`dem.quasistatic.QuasiStatic` "
        "(module docstring).",
        "",
        "Command: `NUMBA_NUM_THREADS=1 python benchmarks/implicit_vs_explicit.py "
        + " ".join(args.argv)
        + "`",
        "",
        "| eps_t | eps_a | rho end of hold | minus the default's | implicit steps | CPU [s] |",
        "|---|---|---|---|---|---|",
    ]
    for r in reg:
        L.append(
            f"| {r['eps_t']:g} | {r['eps_a']:g} | {r['h']:.5f} | {r['dh']:+.5f} | {r['steps']} | "
            f"{r['cpu']:.1f} |"
        )
    with open(path, "w") as f:
        f.write("\n".join(L) + "\n")


def _write_tol(path, args, tol_rows, n_particles):
    L = [
        "# Implicit scheme: speed against step error (issue 17)",
        "",
        f"Hot-pressing die, {n_particles} particles, die diameter {args.die * 1e6:g} um, seed "
        f"{args.seeds[0]}, "
        f"Hertz, hold {args.hold:g} s, the full protocol. The implicit scheme at each step "
        "tolerance "
        "`numerics.implicit_tol` (the largest relative change of a mature neck's area per step, "
        "dem.quasistatic); reference: the smallest tolerance. The explicit scheme (the scene's "
        "default inertia "
        "number and mass scaling) of the same packing beside it: its difference is to the implicit "
        "reference "
        "(the explicit scheme's own error against its converged limit is in the sintering "
        "speed-vs-error "
        "tables). CPU: `time.process_time()` of `hot_pressing`, one thread.",
        "",
        "Command: `NUMBA_NUM_THREADS=1 python benchmarks/implicit_vs_explicit.py "
        + " ".join(args.argv)
        + "`",
        "",
        "| p [MPa] | scheme | implicit_tol | steps (explicit: all; implicit: its own) | solves | "
        "CPU [s] | CPU implicit part [s] | rho end of hold "
        "| minus reference | rho final | minus reference |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in sorted({r["p"] for r in tol_rows}, reverse=True):
        rows = [r for r in tol_rows if r["p"] == p]
        imp = [r for r in rows if r["scheme"] == "implicit"]
        if not imp:
            continue
        ref = min(imp, key=lambda r: r["tol"])
        for r in sorted(rows, key=lambda r: (r["scheme"] != "implicit", r["tol"] or 0)):
            L.append(
                f"| {p / 1e6:g} | {r['scheme']} | "
                f"{'' if r['tol'] is None else format(r['tol'], 'g')} | "
                f"{r['steps']} | {r['solves'] if r['solves'] is not None else ''} | {r['cpu']:.1f} "
                "| "
                f"{'' if r['qcpu'] is None else format(r['qcpu'], '.1f')} | {r['h']:.5f} | "
                f"{r['h'] - ref['h']:+.5f} | {r['f']:.5f} | {r['f'] - ref['f']:+.5f} |"
            )
    with open(path, "w") as f:
        f.write("\n".join(L) + "\n")


def _plot_tol(path, tol_rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for p, c in zip(sorted({r["p"] for r in tol_rows}, reverse=True), ("C0", "C1", "C2", "C3")):
        rows = [r for r in tol_rows if r["p"] == p]
        imp = sorted([r for r in rows if r["scheme"] == "implicit"], key=lambda r: r["tol"])
        if len(imp) < 2:
            continue
        ref = imp[0]
        ax.loglog(
            [r["cpu"] for r in imp[1:]],
            [max(abs(r["f"] - ref["f"]), 1e-6) for r in imp[1:]],
            "o-",
            color=c,
            label=f"{p / 1e6:g} MPa implicit (final density)",
        )
        for r in imp[1:]:
            ax.annotate(
                f"{r['tol']:g}",
                (r["cpu"], max(abs(r["f"] - ref["f"]), 1e-6)),
                fontsize=8,
                textcoords="offset points",
                xytext=(4, 4),
            )
        for r in rows:
            if r["scheme"] == "explicit":
                ax.loglog(
                    [r["cpu"]],
                    [max(abs(r["f"] - ref["f"]), 1e-6)],
                    "s",
                    color=c,
                    mfc="none",
                    label=f"{p / 1e6:g} MPa explicit, against the implicit reference",
                )
    ax.axhline(0.002, color="k", ls=":", lw=1, label="issue 17: 0.002")
    ax.set_xlabel("CPU of the full protocol [s]")
    ax.set_ylabel("|final density - reference|")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--die", type=float, default=120e-6)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--pressures", type=float, nargs="+", default=[30e6, 5e6])
    ap.add_argument("--hold", type=float, default=1800.0)
    ap.add_argument("--n-output", type=int, default=10)
    ap.add_argument(
        "--regularisation",
        action="store_true",
        help="also the eps_t / eps_a study (first seed and pressure; its own table)",
    )
    ap.add_argument(
        "--no-comparison", action="store_true", help="skip the implicit vs explicit table"
    )
    ap.add_argument(
        "--tolerances",
        type=float,
        nargs="+",
        default=None,
        help="also the implicit speed-vs-error study at these numerics.implicit_tol values (first "
        "seed, "
        "each pressure; the smallest is the reference; its own table)",
    )
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    args.argv = sys.argv[1:] if argv is None else list(argv)
    os.makedirs(OUT, exist_ok=True)
    tag = "implicit_vs_explicit" if args.n == 300 else f"implicit_vs_explicit_{args.n}"
    path = args.out or os.path.join(OUT, tag + ".md")
    m = get_material()
    rows, reg, curves = [], [], {}
    # warm-up: compile both schemes on a tiny die (not timed)
    pk0 = generate_die_packing(150, 100e-6, material=m, seed=2)
    for integ in ("explicit", "implicit"):
        _run(pk0, m, 30e6, 60.0, integ, 2)
    for seed in [] if args.no_comparison else args.seeds:
        pk = generate_die_packing(args.n, args.die, material=m, seed=seed)
        for p in args.pressures:
            r = {"seed": seed, "p": p}
            for integ in ("explicit", "implicit"):
                ds, cpu = _run(pk, m, p, args.hold, integ, args.n_output)
                s = integ[0]
                r["h" + s], r["f" + s], r["c" + s] = (
                    _end_of_hold(ds),
                    float(ds.relative_density[-1]),
                    cpu,
                )
                curves[(seed, p, integ)] = (ds.time.values, ds.relative_density.values)
                if integ == "implicit":
                    r["qcpu"], r["steps"], r["solves"] = (
                        ds.attrs["implicit_cpu"],
                        ds.attrs["implicit_steps"],
                        ds.attrs["implicit_solves"],
                    )
                print(
                    f"seed {seed} p {p / 1e6:g} MPa {integ}: end of hold {r['h' + s]:.4f} final "
                    f"{r['f' + s]:.4f} "
                    f"CPU {cpu:.1f} s",
                    flush=True,
                )
            rows.append(r)
            _write(path, args, rows, args.n)
    if args.regularisation:
        seed, p = args.seeds[0], args.pressures[0]
        pk = generate_die_packing(args.n, args.die, material=m, seed=seed)
        base = None
        eps_t0, eps_a0 = HP._D["implicit_drag"], quasistatic.QuasiStatic().eps_a
        # the default first, then ten times the tangential drag, then a hundred times the absolute
        # one
        for eps_t, eps_a in ((eps_t0, eps_a0), (10 * eps_t0, eps_a0), (eps_t0, 100 * eps_a0)):
            ds, cpu = _run(
                pk,
                m,
                p,
                args.hold,
                "implicit",
                args.n_output,
                eps_a=eps_a,
                stop_at_hold=True,
                implicit_drag=eps_t,
            )
            h = _end_of_hold(ds)
            base = h if base is None else base
            reg.append(
                {
                    "eps_t": eps_t,
                    "eps_a": eps_a,
                    "h": h,
                    "dh": h - base,
                    "cpu": cpu,
                    "steps": ds.attrs["implicit_steps"],
                }
            )
            print(
                f"eps_t {eps_t:g} eps_a {eps_a:g}: end of hold {h:.5f} ({h - base:+.5f})",
                flush=True,
            )
            _write_reg(path[:-3] + "_regularisation.md", args, reg, args.n)
    if args.tolerances:
        seed = args.seeds[0]
        pk = generate_die_packing(args.n, args.die, material=m, seed=seed)
        tol_rows = []
        tpath = path[:-3] + "_tolerance.md"
        for p in args.pressures:
            ds, cpu = _run(pk, m, p, args.hold, "explicit", args.n_output)
            tol_rows.append(
                {
                    "p": p,
                    "scheme": "explicit",
                    "tol": None,
                    "steps": int(ds.steps.values[-1]),
                    "solves": None,
                    "cpu": cpu,
                    "qcpu": None,
                    "h": _end_of_hold(ds),
                    "f": float(ds.relative_density[-1]),
                }
            )
            for tol in sorted(args.tolerances):
                ds, cpu = _run(pk, m, p, args.hold, "implicit", args.n_output, implicit_tol=tol)
                tol_rows.append(
                    {
                        "p": p,
                        "scheme": "implicit",
                        "tol": tol,
                        "steps": ds.attrs["implicit_steps"],
                        "solves": ds.attrs["implicit_solves"],
                        "cpu": cpu,
                        "qcpu": ds.attrs["implicit_cpu"],
                        "h": _end_of_hold(ds),
                        "f": float(ds.relative_density[-1]),
                    }
                )
                print(
                    f"p {p / 1e6:g} MPa implicit_tol {tol:g}: end of hold {tol_rows[-1]['h']:.5f} "
                    "final "
                    f"{tol_rows[-1]['f']:.5f} CPU {cpu:.1f} s",
                    flush=True,
                )
                _write_tol(tpath, args, tol_rows, args.n)
        _plot_tol(tpath[:-3] + ".png", tol_rows)
    if curves:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4.5))
        seed = args.seeds[0]
        for p in args.pressures:
            for integ, ls in (("explicit", "-"), ("implicit", "--")):
                if (seed, p, integ) in curves:
                    t, rho = curves[(seed, p, integ)]
                    ax.plot(t / 60, rho, ls, label=f"{p / 1e6:g} MPa {integ}")
        ax.set_xlabel("time [min]")
        ax.set_ylabel("relative density")
        ax.set_title(f"{args.n} particles, seed {seed}")
        ax.legend()
        fig.tight_layout()
        fig.savefig(path[:-3] + ".png", dpi=110)


if __name__ == "__main__":
    main()
