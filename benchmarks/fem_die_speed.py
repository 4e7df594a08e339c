"""CPU time of the main job's FE die run (issue 17, "Speed where users wait").

The FE die run of ``multisinter multiscale workflows/scenes/multiscale_nial_30MPa.toml``, built
exactly as ``workflows.pipeline`` builds it: the workflow's schedule (``[protocol]``), the
``DieConfig`` of its ``[fem]`` section, and

- ``table``: the ``TableMaterial`` of the main job's constitutive table with the workflow's
  ``homogenization.extrapolation`` ("olevsky"), the FE fill at the table's ``fill_density``;
- ``olevsky``: the closed-form Olevsky material of ``multiscale_nial_30MPa_olevsky.toml`` (the same
  [protocol] and [fem], fill 0.60).

Each run is repeated (``--repeats``, default 3); CPU time is ``time.process_time`` (the host has 2
shared cores: wall time is reported beside it, not trusted). One more table run under cProfile
gives the profile summary (top 15 by cumulative time). ``--save FILE.nc`` writes the density
fields of each material to ``FILE_<material>.nc``; ``--baseline FILE.nc`` compares this run's
fields with ``FILE_<material>.nc`` (max |difference| of the cell ``relative_density`` over all
cells and records) and puts the baseline's own timing rows ("before") above this run's.

    OMP_NUM_THREADS=1 python benchmarks/fem_die_speed.py --table /tmp/fem_ref_table.nc --save
    /tmp/fem_baseline.nc
    OMP_NUM_THREADS=1 python benchmarks/fem_die_speed.py --table /tmp/fem_ref_table.nc --baseline
    /tmp/fem_baseline.nc

Writes ``benchmarks/results/fem_die_speed.md`` (``--out``).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dask.array  # noqa: E402,F401  xarray imports it on the first Dataset it builds (0.5 s); the pipeline has it loaded
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

from multisinter import fem  # noqa: E402
from multisinter.homogenization.table import TableExtrapolationWarning  # noqa: E402
from multisinter.workflows import pipeline  # noqa: E402
from multisinter.workflows.workflow import load_workflow  # noqa: E402

SCENES = ROOT / "workflows" / "scenes"
WORKFLOWS = {
    "table": SCENES / "multiscale_nial_30MPa.toml",
    "olevsky": SCENES / "multiscale_nial_30MPa_olevsky.toml",
}
DEFAULT_TABLE = ROOT / "results" / "multiscale_30MPa" / "constitutive_table.nc"
OUT = ROOT / "benchmarks" / "results" / "fem_die_speed.md"


def build(kind: str, table_path):
    """``(material, schedule, DieConfig)`` of the main job's FE run, by the pipeline's own
    helpers."""
    wf = load_workflow(WORKFLOWS[kind])
    fem_cfg = wf.fem_config()
    if kind == "table":
        material, _, fem_cfg = pipeline.table_material(
            wf, xr.load_dataset(table_path), "benchmark", fem_cfg
        )
    else:
        material, _ = pipeline.olevsky_material(wf)
    kw = {
        k: (tuple(v) if isinstance(v, list) else v) for k, v in fem_cfg.items()
    }  # as pipeline.fe_stage
    return material, wf.schedule(), fem.DieConfig(**kw)


def run_once(kind, table_path):
    """One FE die run (the material built afresh, as the pipeline does): (dataset, model, cpu s,
    wall s)."""
    material, schedule, cfg = build(kind, table_path)
    with warnings.catch_warnings():
        warnings.simplefilter(
            "ignore", TableExtrapolationWarning
        )  # counted, as in pipeline.fe_stage
        c0, w0 = time.process_time(), time.perf_counter()
        model = fem.DieModel(material, schedule, cfg)
        ds = model.run()
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return ds, model, cpu, wall


def end_of_hold(ds):
    idx = np.where(ds.stage.values == "sintering")[0]
    return float(ds.mean_relative_density.values[idx[-1]])


def fields(ds) -> xr.Dataset:
    """What ``--save`` keeps: the density fields and the step history."""
    return ds[["relative_density", "mean_relative_density", "stage", "dt", "height"]]


def density_difference(ds, base) -> tuple[float, str]:
    """max |rho - rho_base| over all cells and records; records matched by time (linear
    interpolation in time onto the baseline's records when the step sequences differ)."""
    t, tb = ds.time.values, base.time.values
    a, b = ds.relative_density.values, base.relative_density.values
    if t.shape == tb.shape and np.allclose(t, tb, rtol=0, atol=1e-9 * max(tb[-1], 1.0)):
        return float(np.max(np.abs(a - b))), "same records"
    ai = np.stack([np.interp(tb, t, a[:, c]) for c in range(a.shape[1])], axis=1)
    return float(np.max(np.abs(ai - b))), f"interpolated in time ({t.size} vs {tb.size} records)"


def measure(kind, table_path, repeats):
    cpus, walls, ds, model = [], [], None, None
    for _ in range(repeats):
        ds, model, cpu, wall = run_once(kind, table_path)
        cpus.append(cpu)
        walls.append(wall)
        print(f"  {kind}: {cpu:.2f} s CPU, {wall:.2f} s wall", flush=True)
    row = {
        "material": kind,
        "cpu_median": float(np.median(cpus)),
        "cpu_min": float(min(cpus)),
        "cpu_max": float(max(cpus)),
        "wall_median": float(np.median(walls)),
        "steps": int(ds.sizes["time"] - 1),
        "solves": int(model.n_solves),
        "picard": int(ds.picard_iterations.sum()),
        "final": float(ds.mean_relative_density.values[-1]),
        "hold": end_of_hold(ds),
        "load": float(os.getloadavg()[0]),
    }
    return ds, row


def profile_table(table_path, top=15) -> str:
    material, schedule, cfg = build("table", table_path)
    pr = cProfile.Profile()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TableExtrapolationWarning)
        pr.enable()
        fem.DieModel(material, schedule, cfg).run()
        pr.disable()
    s = io.StringIO()
    st = pstats.Stats(pr, stream=s)
    st.strip_dirs().sort_stats("cumulative").print_stats(top)
    text = s.getvalue()
    return text[text.index("   ncalls") :] if "   ncalls" in text else text  # drop pstats' preamble


def suffixed(path, kind):
    p = Path(path)
    return p.with_name(f"{p.stem}_{kind}{p.suffix or '.nc'}")


def table_rows(rows, label):
    out = []
    for r in rows:
        diff = r.get("diff")
        d = "" if diff is None else f"{diff:.2e}"
        out.append(
            f"| {label} | {r['material']} | {r['cpu_median']:.2f} | {r['cpu_min']:.2f} | "
            f"{r['cpu_max']:.2f} | "
            f"{r['wall_median']:.2f} | {r['steps']} | {r['solves']} | {r['picard']} | "
            f"{r['final']:.6f} | "
            f"{r['hold']:.6f} | {d} | {r['load']:.2f} |"
        )
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--table", default=str(DEFAULT_TABLE), help="the main job's constitutive table (netCDF)"
    )
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--materials", nargs="+", default=["table", "olevsky"], choices=sorted(WORKFLOWS)
    )
    ap.add_argument(
        "--save", help="write the density fields to FILE_<material>.nc (with this run's timing row)"
    )
    ap.add_argument("--baseline", help="compare with FILE_<material>.nc written by --save")
    ap.add_argument(
        "--label",
        default=None,
        help="label of this run's rows (default: 'after' with --baseline, else 'this run')",
    )
    ap.add_argument(
        "--note", action="append", default=[], help="a line added under the table (repeatable)"
    )
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    label = args.label or ("after" if args.baseline else "this run")
    rows, before, notes = [], [], []
    for kind in args.materials:
        ds, row = measure(kind, args.table, args.repeats)
        if args.baseline:
            base = xr.load_dataset(suffixed(args.baseline, kind))
            row["diff"], how = density_difference(ds, base)
            row["diff_mean"] = float(
                np.max(
                    np.abs(
                        np.interp(base.time.values, ds.time.values, ds.mean_relative_density.values)
                        - base.mean_relative_density.values
                    )
                )
            )
            notes.append(
                f"- {kind}: density difference against `{suffixed(args.baseline, kind).name}` "
                f"{row['diff']:.3e} (cells), {row['diff_mean']:.3e} (mean density); {how}"
            )
            if "timing" in base.attrs:
                before.append({**json.loads(base.attrs["timing"]), "diff": None})
        if args.save:
            f = fields(ds)
            f.attrs["timing"] = json.dumps(row)
            f.attrs["label"] = label
            f.to_netcdf(suffixed(args.save, kind))
        rows.append(row)
    prof = None if args.no_profile else profile_table(args.table)
    head = (
        "| run | material | CPU s median | CPU s min | CPU s max | wall s median | steps | solves "
        "| "
        "Picard iterations | final mean density | end-of-hold mean density | max abs density "
        "difference | load |"
    )
    lines = [
        "# FE die speed (issue 17)",
        "",
        "The main job's FE die run (`workflows/scenes/multiscale_nial_30MPa.toml` [fem] and "
        "[protocol], "
        "built by `workflows.pipeline`'s helpers; P2 triangles 8 x 4, wall friction 0.3, dp54) "
        "with the "
        'RVE-identified table (`extrapolation = "olevsky"`) and with the closed-form Olevsky law '
        "(`multiscale_nial_30MPa_olevsky.toml`). `benchmarks/fem_die_speed.py`; CPU time "
        f"(`time.process_time`) over {args.repeats} repeats; host: 2 shared cores (load: 1-minute "
        "load "
        "average after the runs). Steps: accepted steps; solves: quasi-static solves (right-hand "
        "sides); "
        "Picard iterations: friction iterations of the accepted states' last solves, summed. "
        "Density "
        "difference: max |rho - rho_before| of the cell relative density over all cells and "
        "records.",
        "",
        head,
        "|" + "---|" * (head.count("|") - 1),
    ]
    lines += table_rows(before, "before") + table_rows(rows, label)
    notes += [f"- {n}" for n in args.note]
    if notes:
        lines += [""] + notes
    if prof:
        lines += [
            "",
            f"## Profile of one table run ({label}), top 15 by cumulative time",
            "",
            "```",
            prof.rstrip(),
            "```",
        ]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
