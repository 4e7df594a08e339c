"""The tolerance of the implicit scheme's linear solves (``QuasiStatic(solve_tol=...)``, the
conjugate gradients of :class:`dem.quasistatic.SPDFactor`) against its speed and its answer
(issue 17).

Two cases, each run at every tolerance from the same state, interleaved (the CPU times are
medians over ``--repeat`` rounds, ``time.process_time``, numba compilation excluded):

- **RVE**: the 250-particle FE^2 RVE (seed 0) after 0.3 s of closed die at 1400 degC and 30 MPa,
  then 0.9 s at that run's strain rate (rate control, ``implicit_tol`` 0.2, the FE^2 benchmark's
  setting): the step-mean axial stresses of three records and the end stress.
- **die**: the 300-particle hot-pressing die (seed 0, 30 MPa, 1800 s hold, implicit): the
  end-of-hold and final densities.

The reference is the smallest tolerance. Writes ``benchmarks/results/implicit_solve_tol.md``.

    NUMBA_NUM_THREADS=1 python benchmarks/implicit_solve_tol.py                 # about 5 minutes
    NUMBA_NUM_THREADS=1 python benchmarks/implicit_solve_tol.py --no-die --repeat 3
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
OUT = os.path.join(HERE, "results")


def _rve_case(spec, state, D, tol):
    from multisinter.homogenization.rve import Control

    rve = spec.build(state)
    qs = rve.quasistatic
    qs.factor.pcg_tol = tol
    t0 = time.process_time()
    ds = rve.run(Control.rate(D), duration=0.9, n_output=3)
    cpu = time.process_time() - t0
    return cpu, dict(
        steps=qs.steps,
        solves=qs.solves,
        pcg=qs.factor.pcg_iterations,
        s=ds["stress"].values[:, 2, 2] / 1e6,
        end=qs.stress[2, 2] / 1e6,
    )


def _die_case(pk, tol):
    import functools
    import importlib

    from multisinter.dem import quasistatic
    from multisinter.dem.material import get_material
    from multisinter.dem.scenes import hot_pressing
    from multisinter.dem.schedule import ProcessSchedule
    from multisinter.dem.simulation import ContactModel

    HP = importlib.import_module("multisinter.dem.scenes.hot_pressing")
    saved = HP.QuasiStatic
    HP.QuasiStatic = functools.partial(quasistatic.QuasiStatic, solve_tol=tol)
    try:
        t0 = time.process_time()
        ds = hot_pressing(
            pk,
            get_material(),
            ContactModel("hertz"),
            schedule=ProcessSchedule.hot_pressing(pressure=30e6, hold=1800.0),
            n_output=10,
            integrator="implicit",
        )
        cpu = time.process_time() - t0
    finally:
        HP.QuasiStatic = saved
    st = ds.stage.values
    return cpu, dict(
        hold=float(ds.relative_density.values[st == "sintering"][-1]),
        final=float(ds.relative_density.values[-1]),
        steps=int(ds.attrs.get("implicit_steps", -1)),
    )


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--tolerances", type=float, nargs="+", default=[1e-6, 1e-5, 1e-4, 1e-3])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--no-die", action="store_true")
    a = ap.parse_args(argv)
    from multisinter.dem.scenes import generate_die_packing
    from multisinter.workflows.fe2_tasks import RVESpec, initial_state, to_rve

    spec = RVESpec.from_packing(250, seed=0, integrator="implicit", implicit_tol=0.2)
    state, op = initial_state(spec, 1673.15, 30e6, 0.3)
    D = to_rve(op["strain_rate"])
    D = 0.5 * (D + D.T)
    _rve_case(spec, state, D, a.tolerances[0])  # warm-up (compilation)
    rve = {t: [] for t in a.tolerances}
    for _ in range(a.repeat):
        for t in a.tolerances:
            rve[t].append(_rve_case(spec, state, D, t))
    die = {}
    if not a.no_die:
        pk = generate_die_packing(300, 120e-6, seed=0)
        for t in a.tolerances:
            die[t] = _die_case(pk, t)
    ref = a.tolerances[0]
    r0 = rve[ref][0][1]
    lines = [
        "# Tolerance of the implicit scheme's linear solves: speed against answer",
        "",
        f"Command: `NUMBA_NUM_THREADS=1 python benchmarks/implicit_solve_tol.py "
        f"{' '.join(sys.argv[1:] if argv is None else argv)}`  ",
        f"Date: {time.strftime('%Y-%m-%d %H:%M')}; one thread; CPU `time.process_time`, median of "
        f"{a.repeat} interleaved rounds (RVE). Reference: `solve_tol` = {ref:g}.",
        "",
        "RVE: 250 particles (seed 0) after 0.3 s of closed die at 1400 degC, 30 MPa, then 0.9 s at "
        "that run's "
        "strain rate, `implicit_tol` 0.2; sigma_zz step means of three records and at the end "
        "[MPa].",
        "",
        "| solve_tol | CPU [s] | vs reference | steps | solves | CG iterations | sigma_zz records "
        "| "
        "rel. diff [%] | end | rel. diff [%] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    c_ref = float(np.median([c for c, _ in rve[ref]]))
    for t in a.tolerances:
        c = float(np.median([c for c, _ in rve[t]]))
        r = rve[t][0][1]
        rel = 100 * (r["s"] / r0["s"] - 1)
        lines.append(
            f"| {t:g} | {c:.2f} | {c / c_ref:.2f} | {r['steps']} | {r['solves']} | {r['pcg']} | "
            f"{' / '.join(f'{v:.2f}' for v in r['s'])} | {' / '.join(f'{v:+.2f}' for v in rel)} | "
            f"{r['end']:.2f} | {100 * (r['end'] / r0['end'] - 1):+.2f} |"
        )
    if die:
        d0 = die[ref][1]
        lines += [
            "",
            "Die: 300 particles (seed 0), 120 um die, 30 MPa, 1800 s hold, 20 K/min, implicit "
            "sintering "
            "stages; one run each.",
            "",
            "| solve_tol | CPU [s] | vs reference | rho end of hold | diff | rho final | diff |",
            "|---|---|---|---|---|---|---|",
        ]
        for t in a.tolerances:
            c, d = die[t]
            lines.append(
                f"| {t:g} | {c:.1f} | {c / die[ref][0]:.2f} | {d['hold']:.4f} | "
                f"{d['hold'] - d0['hold']:+.4f} | "
                f"{d['final']:.4f} | {d['final'] - d0['final']:+.4f} |"
            )
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(OUT, "implicit_solve_tol.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
