"""The report of ``multisinter calibrate`` (:mod:`workflows.calibrate`): ``DIR/report/index.md``
with ``fit.png`` (density curves of the fitted and of the paper's value with the measured points)
and ``objective.png`` (the RMS difference against the parameter for every search)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from multisinter.dem.atomic import write_atomic

from .plots import _save, plt
from .report import _md_table

__all__ = ["make_calibration_report", "TARGETS"]

TARGETS = {"fit_rms": 0.02, "fit_max": 0.04, "held_out_max": 0.05}  # a calibration's acceptance


def _curve(trial, measure):
    """Seed curves over physical time [min]: (t, (seed, time) array)."""
    dss = [ds for ds in trial.datasets if ds is not None]
    t = dss[0]["time"].values / 60.0
    ys = np.array(
        [np.interp(dss[0]["time"].values, ds["time"].values, ds[measure].values) for ds in dss]
    )
    return t, ys


def _plot_fit(path, cal, fit, held, paper, ver_trials):
    cfg = cal.cfg
    pressures = [cfg.fit_pressure, *cfg.held_out_pressures]
    fig, axes = plt.subplots(1, len(pressures), figsize=(6.2 * len(pressures), 4.6), squeeze=False)
    for ax, p in zip(axes[0], pressures):
        tr = fit["trial"] if abs(p - cfg.fit_pressure) < 1.0 else held[p]
        for trial, color, label in (
            (tr, "C0", f"fitted {tr.value / 1e3:.1f} kJ/mol"),
            (paper[p], "C7", f"paper {paper[p].value / 1e3:.0f} kJ/mol"),
        ):
            if not trial.ok:
                continue
            t, ys = _curve(trial, cfg.measure)
            for y in ys:
                ax.plot(t, y, color=color, lw=0.6, alpha=0.5)
            ax.plot(
                t,
                ys.mean(axis=0),
                color=color,
                lw=1.8,
                label=f"{label} ({len(ys)} seeds, {cfg.n_particles} p.)",
            )
        big = ver_trials.get(p)
        if big is not None and big.ok:
            t, ys = _curve(big, cfg.measure)
            ax.plot(
                t,
                ys.mean(axis=0),
                color="C3",
                lw=1.4,
                ls="--",
                label=f"fitted, {int(big.datasets[0].attrs['n_particles'])} particles",
            )
        if tr.ok:
            ax.plot(
                tr.times / 60.0,
                tr.measured,
                "ks",
                ms=6,
                label=f"measured (Table 2), points at '{tr.point_times}'",
            )
        ds0 = next((ds for ds in tr.datasets if ds is not None), None)
        if ds0 is not None:
            b = [float(x) / 60.0 for x in str(ds0.attrs["stage_boundaries"]).split()]
            for x in b[1:-1]:
                ax.axvline(x, color="0.8", lw=0.8)
        ax.set_xlabel("process time [min]")
        ax.set_ylabel(cfg.measure.replace("_", " "))
        role = "fitted" if abs(p - cfg.fit_pressure) < 1.0 else "held out"
        ax.set_title(f"{p / 1e6:g} MPa ({role}), {cfg.law} law, cap '{cfg.cap}'")
        ax.set_ylim(0.5, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    return _save(fig, path)


def _plot_objective(path, searches):
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for i, r in enumerate(searches):
        xs = np.array(list(r["scores"]))
        ys = np.array([r["scores"][x] for x in xs])
        ok = np.isfinite(ys)
        label = f"{r['case']}, {r['pressure'] / 1e6:g} MPa"
        ax.plot(xs[ok] / 1e3, ys[ok], "o-", ms=3, color=f"C{i}", label=label)
        if (~ok).any():
            ax.plot(
                xs[~ok] / 1e3,
                np.full((~ok).sum(), np.nanmax(ys[ok]) if ok.any() else 1.0),
                "x",
                color=f"C{i}",
            )
        ax.plot([r["best"] / 1e3], [r["f"]], "*", ms=10, color=f"C{i}")
    ax.axhline(TARGETS["fit_rms"], color="k", ls=":", lw=0.8, label="target RMS 0.02")
    ax.set_xlabel("dH_gb [kJ/mol]")
    ax.set_ylabel("RMS(simulated seed mean - measured)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    return _save(fig, path)


def _f(x, nd=3):
    return "—" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def _stage_of(ds, t):
    b = [float(x) for x in str(ds.attrs["stage_boundaries"]).split()]
    names = str(ds.attrs["stage_names"]).split()
    k = int(
        np.clip(np.searchsorted(b, t * (1 - 1e-12), side="left") - 1, 0, len(names) - 1)
    )  # a boundary: the stage it ends
    return names[k]


def _points_table(cfg, trial, paper_trial, big=None):
    ds0 = next(ds for ds in trial.datasets if ds is not None)
    header = [
        "point",
        "time [min]",
        "stage",
        "measured",
        f"paper value ({paper_trial.value / 1e3:.0f} kJ/mol)",
        f"fitted ({trial.value / 1e3:.1f} kJ/mol)",
        "difference",
        "seed spread",
    ]
    if big is not None and big.ok:
        header.append(f"fitted, {int(big.datasets[0].attrs['n_particles'])} particles")
    rows = []
    spread = np.ptp(trial.simulated, axis=0)
    for i, pt in enumerate(trial.points):
        r = [
            str(pt),
            f"{trial.times[i] / 60:.1f}",
            _stage_of(ds0, trial.times[i]),
            f"{trial.measured[i]:.3f}",
            _f(paper_trial.mean[i]) if paper_trial.ok else "failed",
            f"{trial.mean[i]:.3f}",
            f"{trial.mean[i] - trial.measured[i]:+.3f}",
            f"{spread[i]:.3f}",
        ]
        if big is not None and big.ok:
            r.append(f"{big.mean[i]:.3f}")
        rows.append(r)
    return _md_table(header, rows)


def _stage_gaps(trial):
    """Mean difference (simulated - measured) per stage of the points."""
    ds0 = next(ds for ds in trial.datasets if ds is not None)
    by = {}
    for i, t in enumerate(trial.times):
        by.setdefault(_stage_of(ds0, t), []).append(trial.mean[i] - trial.measured[i])
    return {k: float(np.mean(v)) for k, v in by.items()}


def _activation_volume_reading(v_omega):
    """What a pressure slope of dH_gb of ``v_omega`` molar atomic volumes means: measured activation
    volumes of diffusion in metals are of the order of one (about 0.5-1.5 Omega N_A)."""
    if v_omega <= 0:
        return (
            "V* ≤ 0: the model densifies too slowly at the higher pressure relative to the lower; "
            "no "
            "activation volume of diffusion reads that way."
        )
    if v_omega <= 3:
        return (
            "Read as the pressure dependence of grain-boundary diffusion, V* is of the size of "
            "measured "
            "activation volumes (about one Ω N_A): a plausible physical second parameter."
        )
    return (
        "Read as the pressure dependence of grain-boundary diffusion, V* would be an activation "
        "volume; "
        "measured ones are of the order of one Ω N_A, so a V* of this size says the model lacks a "
        "mechanism "
        "whose rate depends on pressure less than linearly, not that diffusion slows under "
        "pressure."
    )


def make_calibration_report(out, cal, fit, held, paper, per_pressure, summary) -> Path:
    """Write ``out/report/index.md`` of a calibration with ``fit.png`` and ``objective.png``.

    Parameters
    ----------
    out : str or pathlib.Path
        The calibration's output folder.
    cal
        The calibration (its configuration ``cal.cfg`` and its trials ``cal.trials``).
    fit : dict
        The search at the fitted pressure (``best``, ``trial``, ``at_bound``, ...).
    held : dict
        Pressure [Pa] -> the held-out trial at the fitted value.
    paper : dict
        Pressure [Pa] -> the paper's measured points.
    per_pressure : dict
        Pressure [Pa] -> the search at that pressure alone.
    summary : dict
        The calibration's summary (versions, wall times, sensitivity, verification, failures).

    Returns
    -------
    pathlib.Path
        The path of ``index.md``.
    """
    cfg = cal.cfg
    rep = Path(out) / "report"
    rep.mkdir(parents=True, exist_ok=True)
    ver_trials = {}
    for t in cal.trials:
        if (
            t.datasets
            and t.datasets[0] is not None
            and int(t.datasets[0].attrs["n_particles"]) != cfg.n_particles
            and t.value == fit["best"]
            and t.case == "main"
        ):
            ver_trials[t.pressure] = t
    _plot_fit(rep / "fit.png", cal, fit, held, paper, ver_trials)
    searches = [fit, *per_pressure.values()]
    _plot_objective(rep / "objective.png", searches)
    tr = fit["trial"]
    L = _summary_lines(out, cal, fit, held, summary)
    L += _points_lines(cfg, tr, held, paper, ver_trials, summary)
    L += _per_pressure_lines(searches, fit, summary)
    L += ["![objective](objective.png)", ""]
    L += _sensitivity_lines(summary, fit, tr, held)
    L += _appendix_lines(summary, cfg)
    path = rep / "index.md"
    text = "\n".join(L)
    write_atomic(path, lambda tmp: Path(tmp).write_text(text))
    return path


def _summary_lines(out, cal, fit, held, summary) -> list[str]:
    """The title and the first paragraphs: the fitted value, the targets, the model, the cost."""
    cfg = cal.cfg
    tr = fit["trial"]
    L = [
        f"# Calibration of {cfg.parameter} against Table 2",
        "",
        f"Command: `multisinter calibrate {cfg.path or '(defaults)'} -o {out}`. Model "
        f"{summary['versions']['model']}.",
        "",
        f"Fitted at {cfg.fit_pressure / 1e6:g} MPa: **{cfg.parameter} = {fit['best'] / 1e3:.2f} "
        "kJ/mol** "
        + (
            f"(seed scatter of the per-seed optima ±{summary['fit']['seed_std'] / 1e3:.1f} kJ/mol; "
            if np.isfinite(summary["fit"]["seed_std"])
            else "(per-seed optima not bracketed: a bound or a failed value next to the best; "
        )
        + f"the paper's {cfg.paper_value / 1e3:.0f} "
        f"kJ/mol){' — AT THE BOUND of the search' if fit['at_bound'] else ''}; "
        f"RMS {tr.rms:.4f}, largest difference {tr.max_abs:.4f}.",
        "",
    ]
    ok_fit = tr.rms <= TARGETS["fit_rms"] and tr.max_abs <= TARGETS["fit_max"]
    ok_held = all(t.ok and t.max_abs <= TARGETS["held_out_max"] for t in held.values())
    L += [
        f"- Targets (SPEC 10): fit RMS ≤ {TARGETS['fit_rms']} and every point within "
        f"{TARGETS['fit_max']}: "
        f"**{'met' if ok_fit else 'not met'}**; held out, every point within "
        f"{TARGETS['held_out_max']}: "
        f"**{'met' if ok_held else 'not met'}** "
        f"({', '.join(f'{p / 1e6:g} MPa: {_f(t.max_abs)}' for p, t in held.items())}).",
        f"- Model: `{cfg.law}` sintering law, neck cap `{cfg.cap}`, compared on `{cfg.measure}` "
        "(largest value in "
        f"any trial: {summary['max_measure']:.4f}; it cannot pass 1). Points at the times "
        f"`{cfg.point_times}` "
        f"(workflows.accessor.POINT_TIMES). {cfg.n_particles} particles in a "
        f"{cfg.die_diameter * 1e6:g} µm die, "
        f"seeds {', '.join(map(str, cfg.seeds))}.",
        f"- Cost: the search at {cfg.fit_pressure / 1e6:g} MPa with its held-out check "
        f"{summary.get('search_wall_s', summary['calibration_wall_s']) / 60:.1f} min wall (the "
        "issue-13 target: "
        f"≤ 20 min), with the per-pressure searches {summary['calibration_wall_s'] / 60:.1f} min"
        + (
            f", sensitivity {summary.get('sensitivity_wall_s', 0) / 60:.1f} min"
            if summary["sensitivity"]
            else ""
        )
        + (
            f", verification {summary.get('verification_wall_s', 0) / 60:.1f} min"
            if summary["verification"]
            else ""
        )
        + f"; {summary['wall_s'] / 60:.1f} min in all, {summary['cpu_s'] / 60:.1f} min of run CPU "
        f"({len(cal.trials)} trials, {len(summary['failed_trials'])} failed).",
        "",
        "![fit](fit.png)",
        "",
    ]
    return L


def _points_lines(cfg, tr, held, paper, ver_trials, summary) -> list[str]:
    """Why the fit falls short (when the densest trial is below measured points), and the
    point-by-point tables of the fitted and the held-out pressures."""
    L = []
    gaps = _stage_gaps(tr)
    top = max(
        float(np.max(tr.measured)), *[float(np.max(t.measured)) for t in held.values() if t.ok]
    )
    if summary["max_measure"] < top:
        above = [
            f"{p / 1e6:g} MPa point {int(pt)} ({m:.3f})"
            for p, t in [(cfg.fit_pressure, tr), *held.items()]
            if t.ok
            for pt, m in zip(t.points, t.measured)
            if m > summary["max_measure"]
        ]
        L += [
            f"**Why the fit falls short:** the densest state of any trial reaches {cfg.measure} = "
            f"{summary['max_measure']:.3f}, below {len(above)} measured points "
            f"({', '.join(above)}): no value of "
            f"{cfg.parameter} reaches them with this model (law, cap, mass conservation and "
            "packing as above). "
            "Lowering the parameter further makes the runs fail (recorded below) rather than "
            "denser.",
            "",
        ]
    L += [
        "## Point by point",
        "",
        f"### {cfg.fit_pressure / 1e6:g} MPa (fitted)",
        "",
        *_points_table(cfg, tr, paper[cfg.fit_pressure], ver_trials.get(cfg.fit_pressure)),
        "",
        "Mean difference by stage of the points: "
        + ", ".join(f"{k} {v:+.3f}" for k, v in gaps.items())
        + ".",
        "",
    ]
    for p, t in held.items():
        L += [f"### {p / 1e6:g} MPa (held out)", ""]
        if t.ok:
            L += [
                *_points_table(cfg, t, paper[p], ver_trials.get(p)),
                "",
                "Mean difference by stage: "
                + ", ".join(f"{k} {v:+.3f}" for k, v in _stage_gaps(t).items())
                + ".",
                "",
            ]
        else:
            L += [f"failed: {t.error}", ""]
    return L


def _per_pressure_lines(searches, fit, summary) -> list[str]:
    """The best value per pressure, how far the optima differ and, when measured, the
    pressure dependence of dH_gb that closes the gap."""
    L = []
    L += [
        "## Best value per pressure",
        "",
        *_md_table(
            [
                "pressure [MPa]",
                "best [kJ/mol]",
                "seed scatter [kJ/mol]",
                "RMS",
                "largest difference",
                "trials",
                "at bound",
            ],
            [
                [
                    f"{r['pressure'] / 1e6:g}",
                    f"{r['best'] / 1e3:.2f}",
                    f"±{np.std(r['seed_optima'], ddof=1) / 1e3:.1f}"
                    if len(r["seed_optima"]) > 1 and np.all(np.isfinite(r["seed_optima"]))
                    else "not bracketed",
                    _f(r["f"], 4),
                    _f(r["trial"].max_abs, 4),
                    str(len(r["scores"])),
                    str(r["at_bound"]),
                ]
                for r in searches
            ],
        ),
        "",
    ]
    if len(searches) > 1:
        d = [abs(r["best"] - fit["best"]) / 1e3 for r in searches[1:]]
        L += [
            "One value serves both pressures only if their optima agree within their scatter: "
            "they differ by "
            f"{', '.join(f'{x:.1f}' for x in d)} kJ/mol.",
            "",
        ]
    pdep = summary.get("pressure_dependence")
    if pdep:
        ok = [
            a["rms"] <= TARGETS["fit_rms"]
            and a["max_abs"] <= TARGETS["fit_max"]
            and not a["at_bound"]
            for a in pdep["at"]
        ]
        L += [
            "**A second parameter that closes it, measured:** dH_gb linear in the applied pressure "
            "through the "
            f"two optima, dH_gb(p) = {pdep['intercept'] / 1e3:.2f} kJ/mol + V* p with V* = "
            f"{pdep['slope']:.3g} m³/mol ({pdep['slope_in_omega']:.0f} molar atomic volumes Ω N_A "
            "= "
            f"{pdep['molar_atomic_volume']:.3g} m³/mol). At each pressure it takes that pressure's "
            "optimum, so "
            "its errors are the measured ones of the table above: "
            + "; ".join(
                f"{a['pressure'] / 1e6:g} MPa RMS {a['rms']:.4f}, largest {a['max_abs']:.3f}"
                for a in pdep["at"]
            )
            + f" (fit targets RMS ≤ {TARGETS['fit_rms']}, every point within {TARGETS['fit_max']}: "
            + (
                "met at both"
                if all(ok)
                else "not met at "
                + ", ".join(f"{a['pressure'] / 1e6:g} MPa" for a, o in zip(pdep["at"], ok) if not o)
            )
            + "). "
            + _activation_volume_reading(pdep["slope_in_omega"]),
            "",
        ]
    return L


def _sensitivity_lines(summary, fit, tr, held) -> list[str]:
    """The sensitivity section: the search again with one input changed (when run)."""
    L = []
    if summary["sensitivity"]:
        L += [
            "## Sensitivity to the inputs the paper does not give",
            "",
            "Each row is the whole search again with one input changed (the fitted pressure), then "
            "the held-out "
            "pressures at its fitted value.",
            "",
        ]
        rows = [
            [
                "default",
                "—",
                f"{fit['best'] / 1e3:.2f}",
                _f(tr.rms, 4),
                _f(tr.max_abs, 3),
                ", ".join(_f(t.max_abs) for t in held.values()),
            ]
        ]
        for s in summary["sensitivity"]:
            if "error" in s:
                rows.append([s["case"], str(s["changes"]), "failed", s["error"], "", ""])
                continue
            f = s["fit"]
            rows.append(
                [
                    s["case"],
                    ", ".join(f"{k} = {v}" for k, v in s["changes"].items()),
                    f"{f['best'] / 1e3:.2f}" + (" (bound)" if f["at_bound"] else ""),
                    _f(f["rms"], 4),
                    _f(f["trial"].get("max_abs"), 3),
                    ", ".join(_f(h.get("max_abs")) for h in s["held_out"]),
                ]
            )
        L += _md_table(
            [
                "alternative",
                "changes",
                "fitted [kJ/mol]",
                "fit RMS",
                "fit largest diff.",
                "held-out largest diff.",
            ],
            rows,
        ) + [""]
        vals = [s["fit"]["best"] for s in summary["sensitivity"] if "fit" in s]
        if vals:
            k = int(np.argmax([abs(v - fit["best"]) for v in vals]))
            names = [s["case"] for s in summary["sensitivity"] if "fit" in s]
            L += [
                f"The fitted value moves most with **{names[k]}** "
                f"({(vals[k] - fit['best']) / 1e3:+.1f} kJ/mol).",
                "",
            ]
    return L


def _appendix_lines(summary, cfg) -> list[str]:
    """The verification at the paper's particle count (when run), the failed trials and the
    files of the folder."""
    L = []
    if summary["verification"]:
        L += ["## Verification at the paper's particle count", ""]
        rows = []
        for v in summary["verification"]:
            if v["ok"]:
                rows.append(
                    [
                        f"{v['pressure'] / 1e6:g}",
                        str(v["n_seeds"]),
                        _f(v["rms"], 4),
                        _f(v["max_abs"], 3),
                        " ".join(f"{x:+.3f}" for x in (v["difference_to_small"] or [])),
                    ]
                )
            else:
                rows.append(
                    [f"{v['pressure'] / 1e6:g}", str(v["n_seeds"]), "failed", v["error"], ""]
                )
        L += _md_table(
            [
                "pressure [MPa]",
                "seeds",
                "RMS",
                "largest diff.",
                f"minus the {cfg.n_particles}-particle mean, points 1-6",
            ],
            rows,
        ) + [""]
    if summary["failed_trials"]:
        L += ["## Failed trials (recorded under errors/, scored as infinitely bad)", ""]
        L += _md_table(
            ["value [kJ/mol]", "pressure [MPa]", "case", "error"],
            [
                [f"{f['value'] / 1e3:.2f}", f"{f['pressure'] / 1e6:g}", f["case"], f["error"][:300]]
                for f in summary["failed_trials"]
            ],
        ) + [""]
    L += [
        "## Files",
        "",
        "- `material.toml`: the fitted material (name it as `[material] file = ...`).",
        "- `calibration.nc`: every trial (value, pressure, case, per-seed simulated points, RMS, "
        "status).",
        "- `tasks/die_hot_pressing/`: every run (xarray; "
        '`workflows.store.Store(DIR).open_mfdataset("die_hot_pressing")`).',
        "- `run.log`: the log.",
        "",
    ]
    return L
