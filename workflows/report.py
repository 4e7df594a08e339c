"""The report of a multiscale run folder (``multisinter report DIR``): PNGs and ``index.md``.

Reads ``DIR/manifest.json`` (written by :func:`workflows.pipeline.run_multiscale`) and writes, in
one folder (default ``DIR/report``):

- ``density_vs_time.png``: mean relative density of the FE specimen vs process time, the stages
  shaded, the Olevsky closed-die reference (when the material is Olevsky), the density range of an
  RVE-identified table and the paper's measured points
  (``benchmarks/data/nial_hot_pressing_density.csv``, times as in :mod:`workflows.accessor`);
- ``density_field.png``: the specimen's density field at the end of the hold (``fem.plot_density``);
- ``constitutive_table.png``: sintering stress, bulk and shear viscosity vs density per
  temperature, and the compaction curves of the table;
- ``rve_runs.png`` (with an RVE sweep): density vs time of every RVE run;
- ``benchmarks/``: copies of the speed-vs-error tables and plots of ``benchmarks/results``;
- ``index.md``: what was run (and by which model version: how many stored results were stale,
  of another model version, and recomputed by the run, how many are stale in the folder now:
  :func:`store_lines`), the simulated-vs-measured table, for an RVE-identified table its
  ranges, the held-out error (attrs ``holdout_rate_error_*``, per held-out run) and how far the FE
  densities went against it (clamped evaluations counted), links to all of the above.

Before anything is written the run folder is checked (:func:`read_manifest`): ``manifest.json``
must be readable UTF-8 JSON, a table whose ``fem`` and ``table`` (and optional ``reference``) name
files inside the folder that open as netCDF, and the report folder must be writable. A damaged or
truncated manifest or result file is a :class:`~workflows.errors.SceneError` naming the file
(``multisinter report``: exit status 2), never a traceback.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

from multisinter import fem  # noqa: E402
from multisinter.dem.atomic import write_atomic  # noqa: E402
from multisinter.dem.material import get_material  # noqa: E402
from multisinter.dem.versions import model_version  # noqa: E402
from multisinter.homogenization.table import table_coverage  # noqa: E402

from . import accessor  # noqa: F401,E402 - ds.sinter
from .accessor import POINT_TIMES  # noqa: E402
from .errors import SceneError  # noqa: E402
from .outputs import check_writable  # noqa: E402
from .plots import STAGE_COLORS, _save  # noqa: E402
from .store import Store  # noqa: E402
from .tomlio import read_text_file  # noqa: E402
from .workflow import inside  # noqa: E402

__all__ = ["make_report", "read_manifest", "store_lines", "BENCHMARK_RESULTS"]

BENCHMARK_RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"


def _open(path) -> xr.Dataset:
    with xr.open_dataset(path) as ds:
        return ds.load()


MANIFEST_FILES = {
    "fem": True,
    "table": True,
    "reference": False,
    "comparison": False,
}  # key -> required


def read_manifest(run) -> dict:
    """``run/manifest.json`` checked: JSON text holding a table whose ``fem`` / ``table`` /
    ``reference`` entries are paths of files inside ``run``; SceneError naming the file
    otherwise."""
    run = Path(run)
    mf = run / "manifest.json"
    if not run.is_dir():
        raise SceneError(
            f"{run}: no such run folder" if not run.exists() else f"{run}: is not a folder"
        )
    if not mf.exists():
        raise SceneError(
            f"{run}: no manifest.json; is this the output folder of 'multisinter multiscale'?"
        )
    text = read_text_file(mf, "manifest", fmt="JSON")
    hint = "run 'multisinter multiscale' with this output folder again to rewrite it"
    try:
        manifest = json.loads(text)
    except ValueError as e:
        where = (
            f": line {e.lineno}, column {e.colno}" if isinstance(e, json.JSONDecodeError) else ""
        )
        raise SceneError(
            f"damaged manifest: not valid JSON ({getattr(e, 'msg', e)}{where}); {hint}", path=mf
        ) from None
    if not isinstance(manifest, dict):
        raise SceneError(
            f"damaged manifest: must be a JSON object, got {type(manifest).__name__}; {hint}",
            path=mf,
        )
    for k, required in MANIFEST_FILES.items():
        if k not in manifest or (not required and not manifest[k]):
            if required:
                raise SceneError(
                    f"damaged manifest: no {k!r} entry (the run did not finish?); {hint}",
                    path=mf,
                    key=k,
                )
            continue
        f = inside(run, manifest[k], f"manifest {k}", mf)
        if not f.is_file():
            raise SceneError(
                f"manifest {k}: names {manifest[k]!r}, which is not a file in {run}; {hint}",
                path=mf,
                key=k,
            )
    for k in ("pressure", "wall_s"):
        if k in manifest and (
            isinstance(manifest[k], bool) or not isinstance(manifest[k], (int, float))
        ):
            raise SceneError(
                f"damaged manifest: {k} must be a number, got {manifest[k]!r}; {hint}",
                path=mf,
                key=k,
            )
    if not isinstance(manifest.get("stages", {}), dict):
        raise SceneError(
            f"damaged manifest: stages must be a table, got {manifest['stages']!r}; {hint}",
            path=mf,
            key="stages",
        )
    return manifest


def _open_result(run, manifest, k) -> xr.Dataset:
    f = Path(run) / manifest[k]
    try:
        return _open(f)
    except Exception as e:  # noqa: BLE001 - any unreadable result is a damaged run folder
        raise SceneError(
            f"manifest {k}: cannot read {f} as netCDF ({type(e).__name__}: {e}); run "
            "'multisinter multiscale' with this output folder again to recompute it",
            key=k,
        ) from None


def _shade(ax, stages):
    for name, t0, t1 in stages:
        ax.axvspan(
            t0 / 60, t1 / 60, color=STAGE_COLORS.get(name, "0.92"), alpha=0.7, lw=0, zorder=0
        )
        ax.text(
            0.5 * (t0 + t1) / 60,
            1.0,
            name,
            transform=ax.get_xaxis_transform(),
            ha="center",
            va="bottom",
            fontsize=7,
        )


def _material_label(params) -> str:
    """``NiAl, dH_gb 184 kJ/mol`` of a [material] table (the preset's value when not overridden)."""
    p = dict(params or {})
    try:
        m = get_material(p.pop("preset", "NiAl"), **{k: v for k, v in p.items() if k != "file"})
    except (KeyError, ValueError):
        return "material"
    return f"{m.name}, dH_gb {m.dH_gb / 1e3:.1f} kJ/mol"


def plot_density_history(
    die,
    path,
    reference=None,
    comparison=None,
    table_range=None,
    other=None,
    label="FE die model, mean relative density",
    window=None,
):
    """``other``: ``(die dataset, label)`` of a second chain (the comparison material), drawn
    dashed;
    ``window``: ``(t_start, t_end, label)`` [s] of a part of the run marked by two dotted lines
    (e.g.
    where FE^2 coupled its RVEs)."""
    fig, (a1, a2) = plt.subplots(
        2, 1, figsize=(9, 6.5), sharex=True, gridspec_kw={"height_ratios": [3, 1.4]}
    )
    st = die.sinter.stages()
    _shade(a1, st)
    rho = die.sinter.density
    a1.plot(rho["time"] / 60, rho, "-", color="C0", lw=1.8, label=label)
    if other is not None:
        o = other[0].sinter.density
        a1.plot(o["time"] / 60, o, "--", color="C4", lw=1.6, label=other[1])
    if "relative_density" in die and die["relative_density"].ndim == 2:
        r = die["relative_density"]
        a1.fill_between(
            die["time"] / 60,
            r.min("cell"),
            r.max("cell"),
            color="C0",
            alpha=0.2,
            lw=0,
            label="FE cell density range",
        )
    if reference is not None:
        a1.plot(
            reference["time"] / 60,
            reference.sinter.density,
            "--",
            color="C2",
            lw=1.2,
            label="Olevsky closed-die ODE (frictionless)",
        )
    if table_range is not None:
        for k, edge in enumerate(table_range):
            a1.axhline(
                edge,
                color="0.4",
                ls=":",
                lw=1,
                label="density range of the constitutive table" if k == 0 else None,
            )
    if window is not None:
        for k, t in enumerate(window[:2]):
            a1.axvline(t / 60, color="C0", ls=":", lw=1.2, label=window[2] if k == 0 else None)
    if comparison is not None:
        a1.plot(
            comparison["time"] / 60,
            comparison["measured"],
            "s",
            mfc="none",
            mec="C3",
            ms=7,
            mew=1.5,
            label=f"measured (Table 2), {comparison.attrs['pressure'] / 1e6:g} MPa",
        )
    a1.set_ylabel("relative density [-]")
    a1.grid(alpha=0.3)
    a1.legend(fontsize=8, loc="lower right")
    a2.plot(die["time"] / 60, die["temperature"] - 273.15, color="C3")
    a2.set_ylabel("T [°C]", color="C3")
    a2.set_xlabel("process time [min]")
    a2.grid(alpha=0.3)
    b = a2.twinx()
    b.plot(die["time"] / 60, die["pressure"] / 1e6, "--", color="C1")
    b.set_ylabel("p [MPa]", color="C1")
    return _save(fig, path)


def plot_table(table, path):
    """Sintering stress, bulk and shear viscosity vs density (one line per temperature) and every
    variable over density alone (the compaction curves)."""
    two = [
        v
        for v in ("sintering_stress", "bulk_viscosity", "shear_viscosity")
        if v in table and set(table[v].dims) == {"relative_density", "temperature"}
    ]
    # compaction curves: 1-D over a density coordinate (relative_density or compaction_density)
    one = [
        v
        for v in table.data_vars
        if table[v].ndim == 1
        and "density" in table[v].dims[0]
        and (v.startswith("compaction_") or v == "lateral_stress_ratio")
    ]
    n = len(two) + (1 if one else 0)
    if n == 0:
        raise ValueError(
            "the constitutive table has none of sintering_stress, bulk_viscosity, shear_viscosity "
            "over (relative_density, temperature)"
        )
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.8), squeeze=False)
    rho = table["relative_density"].values
    for ax, v in zip(axes[0], two):
        da = table[v].transpose("relative_density", "temperature")
        hot = np.nanmedian(np.abs(da.values[:, -1])) if da.sizes["temperature"] else np.nan
        off = []
        for k, T in enumerate(table["temperature"].values):
            if v != "sintering_stress" and np.nanmedian(da.values[:, k]) > 1e8 * hot:
                off.append(f"{T - 273.15:.0f}")  # e.g. room temperature: a rigid body, x 1e27
                continue
            ax.plot(rho, da.values[:, k], color=f"C{k}", label=f"{T - 273.15:.0f} °C")
        if off:
            ax.text(
                0.02,
                0.98,
                f"off scale (> 1e8 x the {table['temperature'].values[-1] - 273.15:.0f} °C value): "
                f"{', '.join(off)} °C",
                transform=ax.transAxes,
                fontsize=6,
                va="top",
            )
        if v != "sintering_stress":
            ax.set_yscale("log")
        ax.set_title(da.attrs.get("long_name", v), fontsize=9)
        ax.set_xlabel("relative density")
        ax.set_ylabel(f"{v} [{da.attrs.get('units', '')}]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    if one:
        ax = axes[0][len(two)]
        twin = None
        for k, v in enumerate(one):
            da = table[v]
            x = table[da.dims[0]].values
            if da.attrs.get("units") == "Pa":
                ok = da.values > 0
                ax.plot(x[ok], da.values[ok], color=f"C{k}", label=f"{v} [Pa]")
            else:
                twin = twin or ax.twinx()
                twin.plot(
                    x,
                    da.values,
                    "--",
                    color=f"C{k}",
                    label=f"{v} [{da.attrs.get('units', '')}] (right)",
                )
        ax.set_yscale("log")
        ax.set_title("compaction (loading stage)", fontsize=9)
        ax.set_xlabel("relative density")
        ax.grid(alpha=0.3)
        h, lab = ax.get_legend_handles_labels()
        if twin is not None:
            h2, l2 = twin.get_legend_handles_labels()
            h, lab = h + h2, lab + l2
        ax.legend(h, lab, fontsize=7)
    return _save(fig, path)


def plot_rve_runs(runs, path):
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for k, ds in enumerate(runs):
        try:
            rho = ds.sinter.density
        except KeyError:
            continue
        lab = " ".join(
            f"{a}={ds.attrs[a]}"
            for a in ("control", "case_pressure", "case_temperature")
            if a in ds.attrs
        )
        ax.plot(rho["time"], rho, "-", color=f"C{k % 10}", lw=1, label=lab or f"run {k}")
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlabel("physical time [s]")
    ax.set_ylabel("relative density")
    ax.grid(alpha=0.3)
    if len(runs) <= 12:
        ax.legend(fontsize=6)
    ax.set_title(f"RVE runs of the identification ({len(runs)})", fontsize=9)
    return _save(fig, path)


def _md_table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(rows_i) + " |" for rows_i in rows]
    return out


def _table_section(table, die) -> list:
    """Markdown on an RVE-identified table: what it was fitted to, its ranges, the held-out error
    and where the FE run went against it."""
    a = table.attrs
    cov = table_coverage(table, die)
    lines = [
        "## Constitutive table (identified from RVE runs)",
        "",
        f"Fitted to {a.get('n_fit_runs', '?')} RVE sintering runs at "
        f"{float(a.get('reference_temperature', np.nan)) - 273.15:.0f} °C "
        f"(plus the compaction runs), {a.get('n_holdout_runs', 0)} held out; "
        f"viscous law tabulated for relative density {cov['table_min']:.4f} to "
        f"{cov['table_max']:.4f}, "
        f"compaction curve from the fill {float(table['compaction_density'][0]):.4f} to "
        f"{cov['compaction_max']:.4f} "
        f"(axial stress {float(table['compaction_axial_stress'][-1]) / 1e6:.1f} MPa).",
        "",
    ]
    if "holdout_rate_error_median" in a:
        lines += [
            "Held-out error (relative error of the volumetric strain rate of the identified law "
            "against "
            "RVE runs not used in the fit, inside the table): median "
            f"**{float(a['holdout_rate_error_median']):.3f}**, "
            f"max {float(a['holdout_rate_error_max']):.3f}.",
            "",
        ]
        try:
            rows = json.loads(a.get("holdout_runs", "[]"))
        except ValueError:
            rows = []
        if rows:
            lines += _md_table(
                ["run", "pressure [MPa]", "seed", "median", "max", "records"],
                [
                    [
                        str(r.get("control")),
                        f"{float(r.get('case_pressure', 0)) / 1e6:g}",
                        str(r.get("seed", "")),
                        f"{r.get('median', float('nan')):.3f}",
                        f"{r.get('max', float('nan')):.3f}",
                        f"{int(r.get('n', 0))}",
                    ]
                    for r in rows
                ],
            )
            lines.append("")
    else:
        lines += [
            "No held-out RVE runs: no error estimate (add `holdout_pressures` to "
            "[homogenization]).",
            "",
        ]
    lines += [
        f"FE run against the table: cell densities {cov['fe_min']:.4f} to {cov['fe_max']:.4f} in "
        "the viscous "
        f"stages (loading stage up to {cov['fe_loading_max']:.4f}); extrapolation "
        f"`{cov['extrapolation']}`, "
        f"**{cov['extrapolated_points']}** material-point evaluations outside the table"
        + (
            f" (first above the table at {cov['first_time_above_table'] / 60:.1f} min, "
            f"{cov['first_stage_above_table']} stage;"
            + (
                " there the Olevsky porosity law from the edge values)"
                if cov["extrapolation"] == "olevsky"
                else " there the edge values are used)"
            )
            if cov["first_time_above_table"] is not None
            else ""
        )
        + ".",
        "",
    ]
    return lines


def _comparison_table_sentence(manifest, table) -> str:
    """One sentence on where the comparison chain's table came from
    (``manifest["comparison_table"]``)."""
    if (
        manifest.get("comparison_table") != "rescaled"
        or "comparison_diffusivity_ratio" not in manifest
    ):
        return ""
    f = float(manifest["comparison_diffusivity_ratio"])
    T = float(table.attrs.get("reference_temperature", np.nan)) - 273.15
    return (
        " Its constitutive table is the main table rescaled by the D_eff ratio, without RVE runs "
        "of its own "
        "(the materials differ only in the D_eff parameters; "
        "homogenization.identify.rescale_table): "
        f"D_eff,comparison / D_eff,main = {f:.4g} at {T:.0f} °C, K and G divided by {f:.4g}, "
        "sigma_s and the "
        "compaction curve the same, exact up to inertia (measured: "
        "benchmarks/results/comparison_rescale.md; "
        'homogenization.comparison = "run" for its own RVE runs).'
    )


def store_lines(run, manifest) -> list[str]:
    """The markdown lines on the store of ``run``: the model version of the run, the stale results
    it recomputed (``manifest["stale"]``) and, per kind, the valid and stale files now
    (:meth:`workflows.store.Store.summary`)."""
    summ = Store(run).summary()
    lines = [
        "## Stored results",
        "",
        f"Model version of the run: `{manifest.get('model', 'not recorded')}` (this installation: "
        f"`{model_version()}`).",
        "",
    ]
    recomputed = manifest.get("stale") or {}
    n = sum(int(v) for v in recomputed.values())
    lines.append(
        f"Stale results (of another model version) recomputed by the run: **{n}**"
        + (" (" + ", ".join(f"{k}: {v}" for k, v in recomputed.items()) + ")" if n else "")
        + "."
    )
    lines.append("")
    if summ:
        lines += _md_table(
            ["kind", "valid", "stale", "unusable", "failed"],
            [
                [k, str(c["valid"]), str(c["stale"]), str(c["unusable"]), str(c["failed"])]
                for k, c in summ.items()
            ],
        )
        lines.append("")
    return lines


def _rms_max(c):
    d = c["simulated"].values - c["measured"].values
    return float(np.sqrt(np.mean(d**2))), float(np.max(np.abs(d)))


def _measured_section(name, c, other=None) -> list[str]:
    """The point-by-point table of one assumption on the point times, with its RMS and largest
    difference (per chain)."""
    heads = ["point", "time [min]", "measured", "simulated", "difference"]
    cols = [c["point"].values, c["time"].values, c["measured"].values, c["simulated"].values]
    if other is not None:
        heads += ["comparison chain", "difference"]
        cols.append(other["simulated"].values)
    rows = []
    for v in zip(*cols):
        p, t, m, sim = v[:4]
        row = [str(int(p)), f"{t / 60:.1f}", f"{m:.3f}", f"{sim:.3f}", f"{sim - m:+.3f}"]
        if other is not None:
            row += [f"{v[4]:.3f}", f"{v[4] - m:+.3f}"]
        rows.append(row)
    summary = "RMS {:.3f}, largest difference {:.3f}".format(*_rms_max(c))
    if other is not None:
        summary += "; comparison chain: RMS {:.3f}, largest difference {:.3f}".format(
            *_rms_max(other)
        )
    return [f"### Points at `{name}`", "", *_md_table(heads, rows), "", summary + ".", ""]


def make_report(run_dir, report_dir=None) -> Path:
    """Write the report of a run folder.

    Parameters
    ----------
    run_dir : str or pathlib.Path
        The output folder of ``multisinter multiscale`` (checked first: :func:`read_manifest`).
    report_dir : str or pathlib.Path, optional
        Where to write (default ``run_dir/report``).

    Returns
    -------
    pathlib.Path
        The path of ``index.md``.
    """
    run = Path(run_dir)
    manifest = read_manifest(run)
    out = Path(report_dir) if report_dir is not None else run / "report"
    check_writable(out, "-o" if report_dir is not None else "report folder", folder=True)
    die = _open_result(run, manifest, "fem")
    table = _open_result(run, manifest, "table")
    reference = _open_result(run, manifest, "reference") if manifest.get("reference") else None
    other = _open_result(run, manifest, "comparison") if manifest.get("comparison") else None
    mats = manifest.get("material_params", {})
    main_label = (
        f"FE die, mean density: {_material_label(mats.get('main'))}"
        if other is not None
        else "FE die model, mean relative density"
    )
    other_label = (
        f"FE die, mean density: {_material_label(mats.get('comparison'))}"
        if other is not None
        else None
    )
    out.mkdir(parents=True, exist_ok=True)
    try:
        comparison = die.sinter.compare_measured()
        other_cmp = other.sinter.compare_measured() if other is not None else None
    except KeyError:
        comparison = other_cmp = None
    identified = (
        "compaction_density" in table and "n_fit_runs" in table.attrs
    )  # RVE-identified table
    trange = (
        (float(table["relative_density"][0]), float(table["relative_density"][-1]))
        if identified
        else None
    )
    plot_density_history(
        die,
        out / "density_vs_time.png",
        reference,
        comparison,
        trange,
        (other, other_label) if other is not None else None,
        main_label,
    )
    figs = _other_figures(run, out, die, table)
    bench = _copy_benchmarks(out)

    lines = _summary_lines(run, manifest, die, other, table)
    if comparison is not None:
        lines += _measured_lines(manifest, die, other, other_cmp)
    if identified:
        lines += _table_section(table, die)
    lines += store_lines(run, manifest)
    lines += ["## Figures", ""] + [f"![{t}]({n})" for n, t in figs.items()] + [""]
    lines += [
        "## Files",
        "",
        f"- FE dataset: `{manifest['fem']}`; constitutive table: `{manifest['table']}`",
    ]
    for k in ("vtu", "xdmf"):
        if manifest.get(k):
            lines.append(f"- {k.upper()}: `{manifest[k]}` (ParaView)")
    if bench:
        lines += ["", "## Benchmarks (speed vs error)", ""]
        lines += [f"- [{p.stem}](benchmarks/{p.name})" for p in bench]
    lines.append("")
    index = out / "index.md"
    write_atomic(index, lambda tmp: Path(tmp).write_text("\n".join(lines)))
    return index


def _other_figures(run, out, die, table) -> dict:
    """The report's figures after the density history: the density field at the end of the hold,
    the constitutive table and (when the run has RVE runs) the RVE runs; returns file name ->
    caption of every figure of the report."""
    figs = {
        "density_vs_time.png": "Relative density vs process time",
        "density_field.png": "Density field at the end of the hold",
        "constitutive_table.png": "Constitutive table",
    }
    tmp = out / f".density_field.{os.getpid()}.png"  # plot_density picks the format by the suffix
    fem.plot_density(die, tmp)
    os.replace(tmp, out / "density_field.png")
    plot_table(table, out / "constitutive_table.png")
    rve = run / "tasks" / "rve"
    if rve.is_dir():
        st = Store(run)
        runs = [st.load("rve", k) for k in st.keys("rve")]
        if runs:
            plot_rve_runs(runs, out / "rve_runs.png")
            figs["rve_runs.png"] = "RVE runs"
    return figs


def _copy_benchmarks(out) -> list:
    """The benchmark results (:data:`BENCHMARK_RESULTS`: markdown and PNG) copied into
    ``out/benchmarks``; returns the markdown files, in name order."""
    bench = []
    if BENCHMARK_RESULTS.is_dir():
        (out / "benchmarks").mkdir(exist_ok=True)
        for p in sorted(BENCHMARK_RESULTS.iterdir()):
            if p.suffix in (".md", ".png") and p.is_file():
                shutil.copyfile(p, out / "benchmarks" / p.name)
                if p.suffix == ".md":
                    bench.append(p)
    return bench


def _summary_lines(run, manifest, die, other, table) -> list[str]:
    """The report's title and first paragraphs: material, pressure, mesh, wall time, the
    densities at the end of the hold and after unloading, the stages, and the comparison chain's
    end (or why it did not finish)."""
    mats = manifest.get("material_params", {})
    sint = die.sinter.stage("sintering")
    lines = [
        f"# multisinter report: {manifest.get('workflow', run.name)}",
        "",
        f"Material: **{manifest.get('material')}**; pressure "
        f"{manifest.get('pressure', float('nan')) / 1e6:g} MPa; "
        f"FE mesh {die.attrs.get('n_cells', '?')} cells, wall friction "
        f"{die.attrs.get('fem_wall_friction', '?')}; "
        f"pipeline wall time {manifest.get('wall_s', float('nan')):.1f} s.",
        "",
        f"Mean relative density at the end of the hold: **{float(sint.sinter.density[-1]):.4f}** "
        f"(cells {float(sint['relative_density'][-1].min()):.4f} to "
        f"{float(sint['relative_density'][-1].max()):.4f}); "
        f"after unloading {float(die.sinter.density[-1]):.4f}.",
        "",
        "Stages: " + ", ".join(f"{k}: {v}" for k, v in manifest.get("stages", {}).items()),
        "",
    ]
    if manifest.get("comparison_error"):
        lines[-1:-1] = [
            f"Comparison chain ({_material_label(mats.get('comparison'))}, [comparison_material]): "
            f"**did not finish**: {manifest['comparison_error']}",
            "",
        ]
    if other is not None:
        o_sint = other.sinter.stage("sintering")
        lines[-1:-1] = [
            f"Comparison chain ({_material_label(mats.get('comparison'))}): end of the hold "
            f"**{float(o_sint.sinter.density[-1]):.4f}**, after unloading "
            f"{float(other.sinter.density[-1]):.4f}." + _comparison_table_sentence(manifest, table),
            "",
        ]
    return lines


def _measured_lines(manifest, die, other, other_cmp) -> list[str]:
    """The section on the paper's measured points (Table 2), one table per assumption on the
    point times (:data:`workflows.accessor.POINT_TIMES`), with the comparison chain's column when
    it has the points too (``other_cmp`` not ``None``)."""
    mats = manifest.get("material_params", {})
    lines = [
        "## Simulated vs measured (Table 2 of the paper)",
        "",
        "Times of the points are an assumption (not in the paper; "
        "workflows.accessor.POINT_TIMES), "
        "so both are shown: `heating_hold` (the default: points 1-3 on the heating ramp at "
        "1100/1250/1400 °C, 4-6 at 1/3, 2/3 and the end of the hold; the plot's markers) and "
        "`hold` "
        "(all six in the hold, 0, 6, ..., 30 min: the shipped calibration's).",
        "",
    ]
    if other_cmp is not None:
        lines += [
            f"Both chains: **{_material_label(mats.get('main'))}** ([material]) and "
            f"**{_material_label(mats.get('comparison'))}** ([comparison_material], "
            f"`{manifest['comparison']}`).",
            "",
        ]
    for name in POINT_TIMES:
        main_c = die.sinter.compare_measured(point_times=name)
        other_c = other.sinter.compare_measured(point_times=name) if other_cmp is not None else None
        lines += _measured_section(name, main_c, other_c)
    return lines
