"""The comparison chain's table rescaled from the main one against its own RVE runs (issue 17).

The main job (``multisinter multiscale workflows/scenes/multiscale_nial_30MPa.toml``) runs the
chain twice, the second time with ``[comparison_material]`` (the calibrated NiAl, which differs
only in dH_gb). Such a material's RVE runs are the main ones in rescaled time (exact up to
inertia: ``homogenization.identify.rescale_table``), so by default the comparison chain now takes
the main table with K, G x D_eff,1/D_eff,2 instead of running its 10 RVE runs again. This script
measures what that costs in accuracy, from the folder of one job run the old way
(``homogenization.comparison = "run"``, or a job of before issue 17), which holds both chains'
RVE runs:

1. the tables: both re-identified with the current code from the stored RVE runs (the main one
   must come out as stored; the comparison one differs from the stored one only away from the
   reference temperature, where the old code scaled it with the preset's dH_gb), then the
   rescaled table against the comparison chain's own one at the reference temperature, per density
   bin (relative differences of K, G, sigma_s), beside the scatter between packings the tables
   report (held-out strain-rate errors) and the strain-rate error of either table against the
   comparison material's own held-out RVE runs;
2. the FE die model (the workflow's [fem], the pipeline's ``fe_stage``) with the rescaled table
   and with the comparison chain's re-identified table: the mean relative density at the six
   measured points (both assumptions on their times), at the end of the hold and after unloading;
   the stored comparison FE result (its table scaled with the wrong dH_gb) beside them;
3. the cost: the comparison chain's RVE runs (their recorded wall times) against the rescaling.

    python benchmarks/comparison_rescale.py RUN_DIR [--out benchmarks/results/comparison_rescale.md]

``RUN_DIR``: e.g. ``results/multiscale_30MPa`` of a full job run with comparison = "run" (it
needs ``tasks/rve``, ``constitutive_table.nc``, ``comparison/tasks/rve``,
``comparison/constitutive_table.nc``, ``comparison/fem/die.nc``, ``workflow.json``). Two FE runs
of the workflow's mesh (~15 s each on the 8x4 P2 mesh); no DEM runs.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _git(*args):
    try:
        return subprocess.run(
            ["git", *args], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"


def reidentify(run_dir: Path, table_path: Path):
    """The table of ``table_path`` identified again with the current code from the RVE runs its
    store attrs name (``multisinter_params``: runs and options), and those runs."""
    from multisinter.homogenization.identify import identify_table
    from multisinter.workflows.store import Store

    stored = xr.load_dataset(table_path)
    params = json.loads(stored.attrs["multisinter_params"])
    st = Store(run_dir)
    runs = [st.load("rve", k) for k in params["runs"]]
    return identify_table(runs, **params.get("options", {})), runs, stored


def rel_stats(a, b):
    d = np.abs(np.asarray(a) / np.asarray(b) - 1.0)
    return {
        "median": float(np.median(d)),
        "p90": float(np.quantile(d, 0.9)),
        "max": float(np.max(d)),
        "argmax": int(np.argmax(d)),
    }


def holdout_rate_errors(table, runs):
    """Median and max relative strain-rate error of ``table``'s law against each held-out run."""
    from multisinter.homogenization.identify import rate_error

    out = []
    for r in runs:
        if r.attrs.get("label") == "holdout":
            e = rate_error(table, r, float(table.attrs.get("stress_tol", 0.1)))
            out.append(
                {
                    "control": r.attrs["control"],
                    "pressure": float(r.attrs.get("case_pressure", 0.0)),
                    "seed": int(r.attrs.get("seed", -1)),
                    **e,
                }
            )
    return out


def fe_run(wf, table, label, tmp):
    """The pipeline's FE stage on ``table`` (a private store under ``tmp``): (die dataset,
    seconds)."""
    from multisinter.workflows.pipeline import fe_stage, table_material
    from multisinter.workflows.store import Store

    material, mat_params, fem_cfg = table_material(wf, table, label, wf.fem_config())
    t0 = time.perf_counter()
    ds, _, _ = fe_stage(
        wf,
        Store(Path(tmp) / label),
        Path(tmp) / label / "fem",
        material,
        mat_params,
        fem_cfg,
        quiet=True,
    )
    return ds.load(), time.perf_counter() - t0


def densities(die):
    """Mean relative density at the end of the hold, after unloading, at the six measured points
    (both assumptions on their times) and the RMS / largest difference against Table 2."""
    from multisinter import workflows  # noqa: F401 - ds.sinter

    out = {
        "end of hold": float(die.sinter.stage("sintering").sinter.density[-1]),
        "after unloading": float(die.sinter.density[-1]),
    }
    for name in ("heating_hold", "hold"):
        c = die.sinter.compare_measured(point_times=name)
        for p, t, v in zip(c["point"].values, c["time"].values, c["simulated"].values):
            out[f"point {int(p)} ({name}, {t / 60:.1f} min)"] = float(v)
        d = c["simulated"].values - c["measured"].values
        out[f"RMS against Table 2 ({name})"] = float(np.sqrt(np.mean(d**2)))
        out[f"largest difference to Table 2 ({name})"] = float(np.max(np.abs(d)))
    return out


def invariance_rows(runs1, runs2, f):
    """Per pair of RVE runs (same case, materials 1 and 2): steps and the end time of run 2 against
    run 1's in rescaled time, ``t_end,1 / (f t_end,2) - 1`` (0 if the invariance were exact), and
    the end densities."""
    rows = []
    keys = ("control", "case_pressure", "seed", "label")
    for r1, r2 in zip(runs1, runs2):
        if any(str(r1.attrs.get(k)) != str(r2.attrs.get(k)) for k in keys):
            raise SystemExit("the two chains' RVE runs are not the same cases in the same order")
        t1, t2 = float(r1["time"].values[-1]), float(r2["time"].values[-1])
        iso = r1.attrs["control"] != "compaction"
        rows.append(
            [
                f"{r1.attrs['control']} {float(r1.attrs.get('case_pressure', 0)) / 1e6:g} MPa",
                str(r1.attrs.get("seed")),
                str(r1.attrs.get("label")),
                str(int(r1.attrs["steps"])),
                str(int(r2.attrs["steps"])),
                f"{int(r2.attrs['steps']) / int(r1.attrs['steps']) - 1:+.4f}",
                f"{t1 / ((f if iso else 1.0) * t2) - 1:+.4f}",
                f"{float(r1['relative_density'].values[-1]):.4f} / "
                f"{float(r2['relative_density'].values[-1]):.4f}",
            ]
        )
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "run_dir", type=Path, help="folder of a full main job run with its own comparison RVE runs"
    )
    ap.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks" / "results" / "comparison_rescale.md"
    )
    a = ap.parse_args(argv)
    run = a.run_dir
    from multisinter.dem.material import get_material
    from multisinter.homogenization.identify import rescale_table
    from multisinter.workflows.workflow import load_workflow

    wf = load_workflow(json.loads((run / "workflow.json").read_text()))
    cmp_wf = wf.comparison()
    if cmp_wf is None:
        raise SystemExit(f"{run}: the workflow has no [comparison_material]")
    main_cfg, cmp_cfg = dict(wf.section("material")), dict(cmp_wf.section("material"))
    m1 = get_material(main_cfg.pop("preset", "NiAl"), **main_cfg)
    m2 = get_material(cmp_cfg.pop("preset", "NiAl"), **cmp_cfg)

    # 1. tables
    t1, runs1, t1_stored = reidentify(run, run / "constitutive_table.nc")
    t2, runs2, t2_stored = reidentify(
        run / "comparison", run / "comparison" / "constitutive_table.nc"
    )
    same_main = max(
        float(np.max(np.abs(t1[k].values / t1_stored[k].values - 1)))
        for k in ("bulk_viscosity", "shear_viscosity", "sintering_stress")
    )
    T_ref = float(t1.attrs["reference_temperature"])
    Tg = t2["temperature"].values
    old_scaling = (
        (t2_stored["bulk_viscosity"] / t2["bulk_viscosity"]).isel(relative_density=0).values
    )
    t0 = time.perf_counter()
    t2r = rescale_table(t1, wf.comparison().section("material"))
    rescale_s = time.perf_counter() - t0
    f = float(t2r.attrs["diffusivity_ratio"])
    rho1, rho2 = t2r["relative_density"].values, t2["relative_density"].values
    common = np.intersect1d(np.round(rho1, 9), np.round(rho2, 9))
    A = t2r.sel(temperature=T_ref).sel(relative_density=common, method="nearest")
    B = t2.sel(temperature=T_ref).sel(relative_density=common, method="nearest")
    stats = {
        k: rel_stats(A[k].values, B[k].values)
        for k in ("bulk_viscosity", "shear_viscosity", "sintering_stress")
    }
    ss_abs = np.abs(A["sintering_stress"].values - B["sintering_stress"].values)
    # the main table against the comparison's un-rescaled: what the rescaling corrects (chains
    # differ by 1/f)
    raw = rel_stats(
        t1.sel(temperature=T_ref)["bulk_viscosity"]
        .sel(relative_density=common, method="nearest")
        .values,
        B["bulk_viscosity"].values,
    )
    hold_resc = holdout_rate_errors(t2r, runs2)
    hold_run = holdout_rate_errors(t2, runs2)
    hold_main = holdout_rate_errors(t1, runs1)

    # 2. FE
    with tempfile.TemporaryDirectory() as tmp:
        die_r, s_r = fe_run(cmp_wf, t2r, "rescaled", tmp)
        die_i, s_i = fe_run(cmp_wf, t2, "identified", tmp)
    die_old = xr.load_dataset(run / "comparison" / "fem" / "die.nc")
    die_main = xr.load_dataset(run / "fem" / "die.nc")
    d_r, d_i, d_old, d_main = (
        densities(die_r),
        densities(die_i),
        densities(die_old),
        densities(die_main),
    )

    inv = invariance_rows(runs1, runs2, f)

    # 3. cost
    rve_wall = sum(float(r.attrs.get("wall_time", np.nan)) for r in runs2)
    cman = (
        json.loads((run / "comparison" / "manifest.json").read_text())
        if (run / "comparison" / "manifest.json").is_file()
        else {}
    )

    L = [
        "# The comparison chain's table rescaled from the main one (issue 17)",
        "",
        f"Command: `python benchmarks/comparison_rescale.py {run}`; "
        f"{_dt.date.today().isoformat()}, commit "
        f"`{_git('rev-parse', '--short', 'HEAD')}`"
        + (" (uncommitted changes)" if _git("status", "--porcelain", "-uno") else "")
        + "; "
        f"host load {os.getloadavg()[0]:.2f} (2 shared cores).",
        "",
        "Run folder: a full main job with the comparison chain's own RVE runs (model "
        f"{t1_stored.attrs.get('multisinter_model', '?')}, "
        f"table of {t1_stored.attrs.get('multisinter_created', '?')}). Main material: dH_gb = "
        f"{m1.dH_gb / 1e3:.3f} kJ/mol; "
        f"comparison: dH_gb = {m2.dH_gb / 1e3:.3f} kJ/mol (the other fields equal). Diffusivity "
        "ratio "
        f"f = D_eff,2/D_eff,1 = **{f:.4f}** at {T_ref - 273.15:.0f} °C: the rescaled table has K, "
        f"G / {f:.4f} there.",
        "",
        "## The RVE runs of the two materials",
        "",
        "Same cases, same packings; if the time invariance were exact, material 2's isothermal "
        "runs would be "
        "material 1's in time / f (the same steps, the same records at the same densities); the "
        "room-temperature "
        "compaction run does not depend on D_eff (end-time ratio without f).",
        "",
        "| run | seed | label | steps, main | steps, comparison | ratio - 1 | t_end,1 / (f "
        "t_end,2) - 1 | end density main / comparison |",
        "|---|---|---|---|---|---|---|---|",
    ]
    L += ["| " + " | ".join(r) + " |" for r in inv]
    L += [
        "",
        "## Tables at the reference temperature",
        "",
        "Both tables identified again with this commit from the stored RVE runs; the main one "
        "equals the stored "
        f"one to {same_main:.1e} (relative). The comparison chain's stored table was scaled to the "
        "other temperatures "
        "with the preset's 184 kJ/mol (the bug fixed in this issue): off by x "
        f"{old_scaling.min():.3g} .. "
        f"{old_scaling.max():.3g} over {Tg.min():.0f} .. {Tg.max():.0f} K, equal at T_ref; its "
        "re-identified table "
        "is the reference below.",
        "",
        "Rescaled main table against the comparison chain's own (10 RVE runs of its material), "
        f"{len(common)} common "
        "density bins, relative difference |rescaled / own - 1|:",
        "",
        "| quantity | median | 90 % | max | at density |",
        "|---|---|---|---|---|",
    ]
    for k, s in stats.items():
        L.append(
            f"| {k} | {s['median']:.2e} | {s['p90']:.2e} | {s['max']:.2e} | "
            f"{common[s['argmax']]:.4f} |"
        )
    L += [
        "",
        f"sigma_s absolute: median {np.median(ss_abs) / 1e3:.2f} kPa, max {ss_abs.max() / 1e3:.2f} "
        "kPa at density "
        f"{common[int(np.argmax(ss_abs))]:.4f} "
        f"(sigma_s {B['sintering_stress'].values.min() / 1e6:.3f} .. "
        f"{B['sintering_stress'].values.max() / 1e6:.3f} MPa; "
        f"the max relative difference sits where sigma_s is "
        f"{B['sintering_stress'].values[stats['sintering_stress']['argmax']] / 1e3:.1f} kPa). "
        "Without the rescaling "
        f"(the main table as is) K would differ by median {raw['median']:.3f}, i.e. the factor f.",
        "",
        "The scatter the tables themselves report: the strain-rate error of the identified law "
        "against held-out "
        "RVE runs (another pressure, another packing), relative, median / max per run:",
        "",
        "| held-out run | seed | main table, main runs | comparison's own table, its runs | "
        "rescaled table, comparison's runs |",
        "|---|---|---|---|---|",
    ]
    for a_, b_, c_ in zip(hold_main, hold_run, hold_resc):
        L.append(
            f"| {a_['control']} {a_['pressure'] / 1e6:g} MPa | {a_['seed']} | {a_['median']:.3f} / "
            f"{a_['max']:.3f} | "
            f"{b_['median']:.3f} / {b_['max']:.3f} | {c_['median']:.3f} / {c_['max']:.3f} |"
        )
    L += [
        "",
        "Table attrs: main held-out median "
        f"{t1.attrs.get('holdout_rate_error_median', float('nan')):.3f}, "
        f"max {t1.attrs.get('holdout_rate_error_max', float('nan')):.3f}; comparison's own "
        f"{t2.attrs.get('holdout_rate_error_median', float('nan')):.3f} / "
        f"{t2.attrs.get('holdout_rate_error_max', float('nan')):.3f}.",
        "",
        "## FE die model with the comparison material",
        "",
        f"The workflow's [fem] ({cmp_wf.fem_config()}) through the pipeline's `fe_stage`; "
        f"rescaled {s_r:.1f} s, own table {s_i:.1f} s of wall time.",
        "",
        "| mean relative density | rescaled table | own table (re-identified) | difference | "
        "stored comparison run (old scaling) | main chain (184 kJ/mol) |",
        "|---|---|---|---|---|---|",
    ]
    for k in d_r:
        L.append(
            f"| {k} | {d_r[k]:.4f} | {d_i[k]:.4f} | {d_r[k] - d_i[k]:+.4f} | {d_old[k]:.4f} | "
            f"{d_main[k]:.4f} |"
        )
    diffs = np.array([d_r[k] - d_i[k] for k in d_r if k.startswith(("point", "end", "after"))])
    L += [
        "",
        f"Largest |difference| rescaled - own: {np.max(np.abs(diffs)):.4f}; the main and "
        "comparison chains "
        f"differ by up to {max(abs(d_i[k] - d_main[k]) for k in d_i):.3f}.",
        "",
        "## Cost",
        "",
        f"The comparison chain's own RVE runs: {len(runs2)} runs, {rve_wall:.1f} s of recorded run "
        "time (the tasks' "
        f"`wall_time`, packings and compilation not included; the stored comparison chain took "
        f"{cman.get('wall_s', float('nan')):.1f} s of wall time with its FE run). The rescaling: "
        f"{rescale_s * 1e3:.1f} ms.",
        "",
    ]
    hold_keys = [k for k in d_r if k.startswith("point") and "(hold," in k] + ["end of hold"]
    summary = (
        f"**Summary.** Rescaled against the comparison chain's own table at {T_ref - 273.15:.0f} "
        "°C: K median "
        f"{stats['bulk_viscosity']['median']:.1e} (max {stats['bulk_viscosity']['max']:.1e}), G "
        "median "
        f"{stats['shear_viscosity']['median']:.1e} (max {stats['shear_viscosity']['max']:.1e}), "
        "sigma_s median "
        f"{np.median(ss_abs) / 1e3:.2f} kPa (max {ss_abs.max() / 1e3:.0f} kPa); the maxima of K "
        "and G at density "
        f"{common[stats['bulk_viscosity']['argmax']]:.4f} and "
        f"{common[stats['shear_viscosity']['argmax']]:.4f} "
        f"(the table starts at {common[0]:.4f}); to compare, the packing scatter the table reports "
        "(held-out "
        "strain-rate error) has median "
        f"{t1.attrs.get('holdout_rate_error_median', float('nan')):.3f}. FE mean density: largest "
        f"|rescaled - own| {np.max(np.abs(diffs)):.4f} (on the heating ramp), "
        f"{max(abs(d_r[k] - d_i[k]) for k in hold_keys):.4f} in the hold; the two materials' "
        "chains differ by "
        f"up to {max(abs(d_i[k] - d_main[k]) for k in d_i if k.startswith('point')):.3f}. Saved: "
        f"{len(runs2)} RVE runs ({rve_wall:.0f} s of run time) for a {rescale_s * 1e3:.0f} ms "
        "rescaling."
    )
    L[6:6] = [summary, ""]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(L))
    print("\n".join(L))


if __name__ == "__main__":
    main()
