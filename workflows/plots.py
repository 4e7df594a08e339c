"""Plots and tables of scene datasets (matplotlib, Agg backend: no display needed).

- :func:`plot_two_particle`: the paper's Fig. 4 analog, ``F/4R^2`` vs ``u/2R`` with Eqs. 3-4, 21,
  22;
- :func:`plot_die`: the Fig. 10 analog, relative density vs punch pressure (one or several
  datasets on one axes), and the punch, wall and Love-Weber stresses vs the target pressure;
- :func:`plot_periodic`: stress components and solid fraction vs strain;
- :func:`plot_two_particle_sintering`: neck radius and approach of two sintering spheres vs time;
- :func:`plot_hot_pressing`: the Fig. 9 analog, relative density vs process time with the stages
  marked, temperature and pressure below, optionally measured points;
- :func:`write_table`: the curves as CSV or markdown (by the file suffix, or ``fmt``); the
  hot-pressing table has one row per record: time, stage, T, p, density, neck radius.

:func:`plot_dataset` and :func:`table_frame` dispatch on the dataset's ``scene`` attribute through
the
registry :data:`dem.scenes.SCENES`: the plots are registered with their scenes here (matplotlib
stays
out of ``dem``), the tables live in the scene modules.
"""

from __future__ import annotations

import csv
import io
import math
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from multisinter.dem.atomic import write_atomic  # noqa: E402
from multisinter.dem.scenes import SCENES, register_plot  # noqa: E402
from multisinter.dem.scenes.die import table as die_table  # noqa: E402,F401 (the tables live with their scenes)
from multisinter.dem.scenes.hot_pressing import table as hot_pressing_table  # noqa: E402
from multisinter.dem.scenes.periodic import strain as periodic_strain  # noqa: E402,F401
from multisinter.dem.scenes.periodic import table as periodic_table  # noqa: E402,F401
from multisinter.dem.scenes.two_particle import table as two_particle_table  # noqa: E402
from multisinter.dem.scenes.two_particle_sintering import table as two_particle_sintering_table  # noqa: E402

from . import accessor  # noqa: E402,F401 - registers ds.sinter (measured_points)
from .accessor import DEFAULT_POINT_TIMES  # noqa: E402

EQ21_NOTE = (
    "Eq. 21 of the paper is a factor 2 above Eqs. 3-4 for the linear model (LM); the code "
    "uses Eqs. 3-4. Eq. 22 agrees with Eq. 5 (HM)."
)


def _as_list(ds):
    return list(ds) if isinstance(ds, (list, tuple)) else [ds]


def _label(ds):
    model = {"hertz": "HM", "linear": "LM"}.get(
        ds.attrs.get("elastic_model"), ds.attrs.get("elastic_model", "?")
    )
    return model


def _save(fig, path, layout=True):
    if layout:
        fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=130, format="png"))
    plt.close(fig)
    return Path(path)


# ------------------------------------------------------------------------------------------------
# two particles
# ------------------------------------------------------------------------------------------------
def plot_two_particle(ds, path):
    """``F/4R^2`` [MPa] vs ``u/2R``: simulated points and the three references of the dataset.
    Left: linear axes with the references of the simulated law; right: log-log with all three
    (LM slope 1, HM slope 3/2). The Eq. 21 note goes below."""
    if "normalized_force" not in ds:
        return _plot_collision(ds, path)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    x = ds["normalized_penetration"].values
    refs = [
        ("reference_LM_eq3_4", "-", "C0", "LM, Eqs. 3-4 (used)", "linear"),
        ("reference_LM_eq21", "--", "C0", "LM, Eq. 21 (paper, 2x)", "linear"),
        ("reference_HM_eq22", "-", "C1", "HM, Eq. 22 (= Eq. 5)", "hertz"),
    ]
    model = ds.attrs.get("elastic_model")
    pos = x > 0
    for k, ax in enumerate(axes):
        for name, ls, c, lab, m in refs:
            if k == 0 and m != model:
                continue
            xx, yy = (x, ds[name].values) if k == 0 else (x[pos], ds[name].values[pos])
            ax.plot(xx, yy / 1e6, ls, color=c, label=lab)
        y = ds["normalized_force"].values
        xx, yy = (x, y) if k == 0 else (x[pos], y[pos])
        ax.plot(
            xx,
            yy / 1e6,
            "o",
            mfc="none",
            color="k",
            ms=5,
            label=f"DEM, {_label(ds)} ({ds.attrs.get('mode', '')} control)",
        )
        ax.set_xlabel("normalized penetration u / 2R [-]")
        ax.set_ylabel("normalized force F / 4R² [MPa]")
        ax.legend(loc="upper left", fontsize=8)
        ax.grid(alpha=0.3, which="both")
    axes[1].set_xscale("log")
    axes[1].set_yscale("log")
    axes[0].set_title(f"Two equal spheres, {_label(ds)} (Fig. 4 analog)")
    axes[1].set_title("all references, log-log")
    fig.text(
        0.5,
        0.01,
        ds.attrs.get("eq21_note", EQ21_NOTE),
        ha="center",
        va="bottom",
        fontsize=8,
        color="0.3",
        wrap=True,
    )
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return _save(fig, path, layout=False)


def _wrap(text, width):
    """``text`` wrapped to lines of at most ``width`` characters."""
    return "\n".join(textwrap.wrap(text, width))


def _plot_collision(ds, path):
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    t = ds["time"].values
    a1.plot(t * 1e9, ds["normal_force"].values, "-k")
    a1.set_xlabel("time since contact [ns]")
    a1.set_ylabel("contact force [N]")
    a2.plot(ds["penetration"].values * 1e9, ds["normal_force"].values, "-k")
    a2.set_xlabel("penetration u [nm]")
    a2.set_ylabel("contact force [N]")
    ke0, ke1 = float(ds["kinetic_energy_before"]), float(ds["kinetic_energy_after"])
    fig.suptitle(
        f"Two-sphere collision, {_label(ds)}: contact time {float(ds['contact_time']) * 1e9:.2f} "
        "ns, "
        f"restitution sqrt(KE1/KE0) = {np.sqrt(ke1 / ke0):.3f}",
        fontsize=10,
    )
    for a in (a1, a2):
        a.grid(alpha=0.3)
    return _save(fig, path)


# ------------------------------------------------------------------------------------------------
# die
# ------------------------------------------------------------------------------------------------
def plot_die(datasets, path, labels=None):
    """Left: relative density vs punch pressure (Fig. 10 analog) for one or several runs.
    Right: top and bottom punch stress, wall stress and Love-Weber ``-sigma_zz`` vs target
    pressure."""
    dss = _as_list(datasets)
    labels = labels or [_label(d) for d in dss]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5))
    for k, (ds, lab) in enumerate(zip(dss, labels)):
        c = f"C{k}"
        p = ds["pressure"].values / 1e6
        a1.plot(p, ds["relative_density"].values, "-", color=c, label=lab)
        ls = "-" if k == 0 else "--"
        a2.plot(p, ds["punch_stress_top"].values / 1e6, ls, color="C0", label=f"{lab} top punch")
        a2.plot(
            p, ds["punch_stress_bottom"].values / 1e6, ls, color="C1", label=f"{lab} bottom punch"
        )
        a2.plot(p, ds["wall_stress"].values / 1e6, ls, color="C2", label=f"{lab} die wall (radial)")
        a2.plot(
            p,
            -ds["stress"].sel(i="z", j="z").values / 1e6,
            ls,
            color="C3",
            lw=1,
            label=f"{lab} Love-Weber -σzz",
        )
    a1.set_xlabel("punch pressure [MPa]")
    a1.set_ylabel("relative density [-]")
    a1.set_title("Die compaction (Fig. 10 analog)")
    a1.legend(fontsize=8)
    a2.set_xlabel("target punch pressure [MPa]")
    a2.set_ylabel("stress, compression positive [MPa]")
    a2.set_title("Punch, wall and Love-Weber stresses")
    a2.legend(fontsize=7, ncol=1 if len(dss) == 1 else 2)
    pmax = max(float(d["pressure"].max()) for d in dss) / 1e6
    a2.plot([0, pmax], [0, pmax], color="0.6", lw=0.8, zorder=0)
    n = dss[0].attrs.get("n_particles", "?")
    fig.suptitle(
        f"{n} particles, die diameter {dss[0].attrs.get('die_diameter', float('nan')) * 1e6:.0f} "
        "µm",
        fontsize=9,
    )
    for a in (a1, a2):
        a.grid(alpha=0.3)
    return _save(fig, path)


# ------------------------------------------------------------------------------------------------
# periodic
# ------------------------------------------------------------------------------------------------
def plot_periodic(ds, path):
    """Stress components and pressure (left) and solid fraction (right) vs strain."""
    eps, _ = periodic_strain(ds)
    x = np.abs(eps)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5))
    for i, c in enumerate("xyz"):
        a1.plot(x, -ds["stress"].sel(i=c, j=c).values / 1e6, label=f"-σ{c}{c}", color=f"C{i}")
    for i, (a, b) in enumerate((("x", "y"), ("x", "z"), ("y", "z"))):
        a1.plot(
            x,
            ds["stress"].sel(i=a, j=b).values / 1e6,
            ":",
            lw=1,
            color=f"C{i + 3}",
            label=f"σ{a}{b}",
        )
    a1.plot(x, ds["pressure"].values / 1e6, "-k", lw=2, label="p = -tr(σ)/3")
    a1.set_xlabel("strain |ε| of the dominant component [-]")
    a1.set_ylabel("stress, compression positive [MPa]")
    a1.set_title("Periodic cell: Love-Weber stress")
    a1.legend(fontsize=8)
    a2.plot(x, ds["relative_density"].values, "-k")
    a2.set_xlabel("strain |ε| of the dominant component [-]")
    a2.set_ylabel("solid fraction [-]")
    a2.set_title(f"{ds.attrs.get('n_particles', '?')} particles, {_label(ds)}")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    return _save(fig, path)


# ------------------------------------------------------------------------------------------------
# sintering: two spheres, hot pressing
# ------------------------------------------------------------------------------------------------
def plot_two_particle_sintering(ds, path):
    """Neck radius ``a/R`` (left) and approach ``delta/R`` (right) of two sintering spheres vs
    physical time, log-log. The neck cap ``a_max/R = sin(Psi/2)`` is dashed."""
    t = ds["time"].values
    R = float(ds.attrs.get("radius", np.nan))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5))
    a1.plot(t, ds["neck_radius"].values / R, "o-", color="C0", ms=3, label="DEM neck radius a/R")
    psi = ds.attrs.get("material_dihedral_angle_deg")
    if psi is not None:
        a1.axhline(
            math.sin(math.radians(0.5 * float(psi))),
            ls="--",
            color="0.5",
            label="a_max/R = sin(Ψ/2)",
        )
    a1.set_ylabel("neck radius a / R [-]")
    a1.set_title("Neck growth")
    a2.plot(t, ds["penetration"].values / R, "o-", color="C1", ms=3, label="DEM approach δ/R")
    a2.set_ylabel("approach (overlap) δ / R [-]")
    a2.set_title("Approach of the centres")
    T = ds.attrs.get("temperature", np.nan)
    load = ds.attrs.get("load", 0.0)
    fig.suptitle(
        f"Two spheres sintering, R = {R * 1e6:g} µm, T = {T:g} K ({T - 273.15:g} °C), "
        f"load {load:g} N, {_label(ds)}",
        fontsize=10,
    )
    for a in (a1, a2):
        a.set_xscale("log")
        a.set_yscale("log")
        a.set_xlabel("physical time [s]")
        a.grid(alpha=0.3, which="both")
        a.legend(fontsize=8, loc="upper left")
    return _save(fig, path)


def stages(ds):
    """``[(name, t_start, t_end), ...]`` of a hot-pressing dataset, from its ``stage_names`` and
    ``stage_boundaries`` attributes (space-separated text or arrays)."""
    names = ds.attrs.get("stage_names", "")
    names = names.split() if isinstance(names, str) else [str(n) for n in np.atleast_1d(names)]
    b = ds.attrs.get("stage_boundaries", "")
    b = (
        [float(x) for x in b.split()]
        if isinstance(b, str)
        else [float(x) for x in np.atleast_1d(b)]
    )
    if len(b) != len(names) + 1:
        raise ValueError(
            f"dataset attrs: {len(names)} stage_names need {len(names) + 1} stage_boundaries, "
            f"got {len(b)}"
        )
    return [(n, b[k], b[k + 1]) for k, n in enumerate(names)]


STAGE_COLORS = {
    "loading": "#dbe9f6",
    "heating": "#fde3c8",
    "sintering": "#f9c9c4",
    "cooling": "#d7ecd4",
    "unloading": "#e6e0f0",
}


def plot_hot_pressing(datasets, path, measured=None, labels=None):
    """The Fig. 9 analog. Top: relative density vs process time [min] for one or several runs,
    the stages of the first dataset shaded and named; ``measured``: a list of
    ``(time_s, density, label)`` points drawn as markers (one legend entry per label). Bottom:
    prescribed temperature [degC] (left axis) and target pressure [MPa] (right axis)."""
    dss = _as_list(datasets)
    labels = labels or [
        f"DEM, {_label(d)}, {d.attrs.get('pressure', float('nan')) / 1e6:g} MPa" for d in dss
    ]
    if len(labels) != len(dss):
        raise ValueError(f"{len(dss)} datasets need {len(dss)} labels, got {len(labels)}")
    fig, (a1, a2) = plt.subplots(
        2, 1, figsize=(9, 7), sharex=True, gridspec_kw={"height_ratios": [3, 2]}
    )
    st = stages(dss[0])
    for name, t0, t1 in st:
        for a in (a1, a2):
            a.axvspan(
                t0 / 60, t1 / 60, color=STAGE_COLORS.get(name, "0.92"), alpha=0.7, lw=0, zorder=0
            )
            a.axvline(t0 / 60, color="0.55", lw=0.6, zorder=1)
        a1.text(
            0.5 * (t0 + t1) / 60,
            1.0,
            name,
            transform=a1.get_xaxis_transform(),
            ha="center",
            va="bottom",
            fontsize=8,
            rotation=0 if (t1 - t0) > 0.08 * st[-1][2] else 60,
        )
    for k, (ds, lab) in enumerate(zip(dss, labels)):
        a1.plot(
            ds["time"].values / 60,
            ds["relative_density"].values,
            "o-",
            ms=3,
            color=f"C{k}",
            label=lab,
        )
    if measured:
        groups: dict = {}
        for t, rho, lab in measured:
            groups.setdefault(lab, []).append((float(t), float(rho)))
        for j, (lab, pts) in enumerate(groups.items()):
            tt, rr = np.array(pts).T
            a1.plot(
                tt / 60,
                rr,
                "s",
                mfc="none",
                mec=f"C{len(dss) + j}",
                ms=7,
                mew=1.5,
                ls="none",
                label=lab,
            )
    a1.set_ylabel("relative density [-]")
    a1.legend(fontsize=8, loc="lower right")
    a1.grid(alpha=0.3)
    ds = dss[0]
    t = ds["time"].values / 60
    a2.plot(t, ds["temperature"].values - 273.15, "-", color="C3", label="temperature")
    a2.set_ylabel("temperature [°C]", color="C3")
    a2.set_xlabel("process time [min]")
    a2.grid(alpha=0.3)
    b = a2.twinx()
    for k, d in enumerate(dss):
        b.plot(
            d["time"].values / 60,
            d["pressure"].values / 1e6,
            "--",
            color=f"C{k}",
            lw=1.2,
            label=f"pressure, {labels[k]}",
        )
    b.set_ylabel("target pressure [MPa]")
    b.set_ylim(bottom=0)
    h1, l1 = a2.get_legend_handles_labels()
    h2, l2 = b.get_legend_handles_labels()
    a2.legend(h1 + h2, l1 + l2, fontsize=7, loc="center right")
    n = ds.attrs.get("n_particles", "?")
    fig.suptitle(
        f"Hot pressing in the die (Fig. 9 analog): {n} particles, die diameter "
        f"{ds.attrs.get('die_diameter', float('nan')) * 1e6:.0f} µm",
        fontsize=10,
    )
    return _save(fig, path)


def plot_dataset(ds, path):
    """The plot of a scene dataset, by its ``scene`` attribute (the plot registered with the scene,
    :data:`dem.scenes.SCENES`); ``None`` for a registered scene without a plot."""
    scene = ds.attrs.get("scene")
    if scene not in SCENES:
        raise ValueError(f"no plot for a dataset of scene {scene!r}")
    fn = SCENES[scene].plot
    return None if fn is None else fn(ds, path)


def measured_points(ds):
    """The paper's measured densities (Table 2) at the run's pressure, at the default assumed
    times (``workflows.accessor.POINT_TIMES``), as ``plot_hot_pressing``'s ``measured``; ``None``
    where the paper has none (another pressure, or no heating and hold stage)."""
    try:
        cmp = ds.sinter.compare_measured()
    except KeyError:
        return None
    label = (
        f"measured (Table 2), {cmp.attrs['pressure'] / 1e6:g} MPa; times assumed "
        f"('{DEFAULT_POINT_TIMES}')"
    )
    return [
        (float(t), float(m), label)
        for t, m in zip(cmp["time"].values, cmp["measured"].values)
        if np.isfinite(t)
    ]


# ------------------------------------------------------------------------------------------------
# tables
# ------------------------------------------------------------------------------------------------
def table_frame(ds):
    """The table columns of a scene dataset (the table registered with the scene,
    :data:`dem.scenes.SCENES`), or ``None`` where it has none (a collision, an unknown scene)."""
    entry = SCENES.get(ds.attrs.get("scene"))
    if entry is None or entry.table is None:
        return None
    return entry.table(ds)


def format_table(columns, fmt="csv"):
    """``columns``: list of (name, values); values are numbers or text (a stage name).
    ``fmt``: ``csv`` or ``markdown``."""
    names = [c[0] for c in columns]
    cols = [np.asarray(c[1]) for c in columns]
    cols = [c if c.dtype.kind in "USO" else c.astype(float) for c in cols]
    text = [c.dtype.kind in "USO" for c in cols]

    def cell(v, is_text, digits):
        return str(v) if is_text else f"{v:.{digits}g}"

    rows = list(zip(*cols))
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(names)
        w.writerows([[cell(v, s, 10) for v, s in zip(r, text)] for r in rows])
        return buf.getvalue()
    if fmt in ("markdown", "md"):
        lines = [
            "| " + " | ".join(names) + " |",
            "|" + "|".join(":---" if s else "---:" for s in text) + "|",
        ]
        lines += ["| " + " | ".join(cell(v, s, 6) for v, s in zip(r, text)) + " |" for r in rows]
        return "\n".join(lines) + "\n"
    raise ValueError(f"table format must be csv or markdown, got {fmt!r}")


def write_table(ds, path, fmt=None):
    """Write the dataset's table (:func:`table_frame`: two_particle: u/2R, simulated F/4R^2, LM Eqs
    3-4,
    LM Eq 21, HM Eq 22; hot_pressing: time, stage, T, p, punch stress, density, neck, bonds; ...)
    as CSV or markdown (``fmt``, default from the suffix: ``.md`` is markdown). Returns the path, or
    ``None`` if the dataset has no table."""
    cols = table_frame(ds)
    if cols is None:
        return None
    path = Path(path)
    fmt = fmt or ("markdown" if path.suffix.lower() in (".md", ".markdown") else "csv")
    text = format_table(cols, fmt)

    def write(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)

    return write_atomic(path, write)


# the plots of the registered scenes (here, not in dem.scenes: they need matplotlib, and the
# hot-pressing
# plot marks the paper's measured densities through the workflows accessor)
register_plot("two_particle", plot_two_particle)
register_plot("die", plot_die)
register_plot("periodic", plot_periodic)
register_plot("two_particle_sintering", plot_two_particle_sintering)
register_plot(
    "hot_pressing", lambda ds, path: plot_hot_pressing(ds, path, measured=measured_points(ds))
)

__all__ = [
    "plot_two_particle",
    "plot_die",
    "plot_periodic",
    "plot_two_particle_sintering",
    "plot_hot_pressing",
    "plot_dataset",
    "write_table",
    "format_table",
    "table_frame",
    "two_particle_table",
    "periodic_strain",
    "two_particle_sintering_table",
    "hot_pressing_table",
    "stages",
]
