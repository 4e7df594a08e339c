"""Identification of the continuum sintering law from RVE runs (SPEC 8).

The law (tension positive): ``sigma_m - sigma_s = K e_dot`` and ``sigma' = 2 G D'``, with
``e_dot = tr D`` and ``rho_dot = -rho e_dot``.

Runs (``homogenization.rve.run_rve_case`` Datasets) at one reference temperature:

- free sintering (``sigma = 0``), hydrostatic pressure at two or more levels: per density bin a
  least-squares line ``sigma_m = K e_dot + sigma_s`` through every isotropic run's
  (e_dot, sigma_m), interpolated to the bin centre along each run's density history;
- a deviatoric test, closed die or uniaxial stress, gives ``G`` per bin (mean over such runs).
  **[decision]** For the closed die ``G`` is taken from the axial response,
  ``sigma_zz - sigma_s = (K + 4/3 G) e_dot``, so that the law reproduces the closed-die
  densification rate, the quantity the die model needs. A die builds an anisotropic contact
  fabric that the isotropic law cannot represent: its mean stress is not ``K e_dot + sigma_s``
  (measured: about 20 % more compressive at 30 MPa, 300 particles). The deviatoric-stress form
  ``G_dev = sigma' : D' / (2 D' : D')`` of the same runs is stored beside it
  (``shear_viscosity_deviatoric``) to show the size of that anisotropy. For uniaxial stress the
  two forms coincide with ``G = sigma'_zz / (2 D'_zz)``;
- a room-temperature closed-die compaction run: the loading-stage response, axial stress and
  lateral stress ratio vs density.

Temperature (SPEC 8): in the viscous-dominated limit the RVE's only temperature dependence is
``D_eff(T)``, so ``K, G ~ 1/D_eff(T)`` at fixed microstructure and ``sigma_s`` does not depend on
``T``. The table is built at the reference temperature and scaled to the requested ones with the
``D_eff`` of the runs' own material (read from their attrs, :func:`run_material`; recorded in the
table's attrs ``material_*``); how well that holds is measured against RVE runs at other
temperatures (:func:`rate_error`).

Another material (:func:`rescale_table`): a material that differs only in the parameters of
``D_eff`` (:data:`DIFFUSION_FIELDS`) has the same table with the viscosities scaled by the ratio of
the diffusivities, without new RVE runs (the argument is in its docstring).

Records used: those whose controlled stress is within ``stress_tol`` of its target (the servo
transient at a run's start is dropped) and whose density lies in the run's range.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict, fields

import numpy as np
import xarray as xr
from scipy.integrate import solve_ivp

from multisinter.dem.material import T_ROOM, T_SINTER, Material, get_material
from multisinter.dem.versions import library_versions

from .table import TableExtrapolationWarning, TableMaterial

__all__ = [
    "default_cases",
    "identify_table",
    "run_arrays",
    "law_rate",
    "law_density_history",
    "rate_error",
    "history_error",
    "DIFFUSION_FIELDS",
    "run_material",
    "table_material",
    "as_material",
    "rescalable",
    "rescale_table",
]

# The Material fields that enter the DEM model only through D_eff(T) = D0_gb exp(-dH_gb/(R T))
# gb_width atomic_volume / (k_B T) (SPEC 2, Eqs. 15-16; dem.thermal.Simulation.enable_sintering
# folds them into the two slots S_D0_GB, S_DH_R), and D_eff only through the neck viscosity
# eta = pi a^4 / (8 D_eff) (Eq. 14): :func:`rescale_table`.
DIFFUSION_FIELDS = ("D0_gb", "dH_gb", "gb_width", "atomic_volume")
_MATERIAL_FIELDS = tuple(f.name for f in fields(Material))


def default_cases(
    *,
    temperature: float = T_SINTER,
    pressures=(5e6, 30e6),
    closed_die_pressure: float = 30e6,
    compaction_pressure: float = 30e6,
    n_particles: int = 300,
    seeds=(0,),
    final_density: float = 0.85,
    free_final_density: float = 0.72,
    inertia_target: float = 2e-3,
    holdout_pressures=(),
    holdout_seeds=(),
    n_output: int = 40,
    max_strain: float = 0.25,
    material: dict | None = None,
    sintering_law: str | None = None,
    neck_cap: str | None = None,
    mass_scaling_mode: str | None = None,
    packing: str | None = None,
    integrator: str | None = None,
    implicit_tol: float | None = None,
) -> list[dict]:
    """The RVE runs the identification needs, as ``run_rve_case`` keyword dicts (with a ``label``).

    Per packing seed: free sintering (to ``free_final_density``), hydrostatic at each of
    ``pressures``, a closed die at ``closed_die_pressure`` (all at ``temperature``, to
    ``final_density``), and a room-temperature closed-die compaction to ``compaction_pressure``.
    ``holdout_pressures`` / ``holdout_seeds`` add hydrostatic and closed-die runs labelled
    ``holdout``, which :func:`identify_table` does not fit and uses for its error estimate.
    ``max_strain``: the largest cell strain of a run (``run_rve_case``); raise it (e.g. 0.4) for
    closed-die runs beyond ~0.82. ``sintering_law``, ``neck_cap``: those of every run (default:
    ``dem.sintering``'s; given only when set, so the cases of the default stay as they were);
    ``mass_scaling_mode``, ``packing`` likewise (``run_rve_case``'s ``"uniform"``, ``"library"``
    when not set); ``integrator``, ``implicit_tol`` likewise: ``"implicit"`` runs the sintering
    cases with the quasi-static implicit scheme (:class:`homogenization.rve.RVE`; the compaction
    stays explicit; ``benchmarks/results/rve_implicit.md`` compares the two).
    """
    if len(pressures) < 1:
        raise ValueError(
            "default_cases: at least one hydrostatic pressure is needed (plus free sintering)"
        )
    for p in list(pressures) + [closed_die_pressure, compaction_pressure] + list(holdout_pressures):
        if not np.isfinite(p) or p <= 0:
            raise ValueError(f"default_cases: pressures must be > 0 Pa, got {p!r}")
    common = {
        "temperature": float(temperature),
        "n_particles": int(n_particles),
        "inertia_target": float(inertia_target),
        "n_output": int(n_output),
        "max_strain": float(max_strain),
    }
    if material:
        common["material"] = dict(material)
    if sintering_law is not None:
        common["sintering_law"] = str(sintering_law)
    if neck_cap is not None:
        common["neck_cap"] = str(neck_cap)
    if mass_scaling_mode is not None:
        common["mass_scaling_mode"] = str(mass_scaling_mode)
    if packing is not None:
        common["packing"] = str(packing)
    if integrator is not None:
        common["integrator"] = str(integrator)
    if implicit_tol is not None:
        common["implicit_tol"] = float(implicit_tol)
    cases = []
    for seed in seeds:
        c = common | {"seed": int(seed), "label": "fit"}
        cases.append(c | {"control": "free_sintering", "final_density": float(free_final_density)})
        for p in pressures:
            cases.append(
                c
                | {
                    "control": "hydrostatic",
                    "pressure": float(p),
                    "final_density": float(final_density),
                }
            )
        cases.append(
            c
            | {
                "control": "closed_die",
                "pressure": float(closed_die_pressure),
                "final_density": float(final_density),
            }
        )
        cases.append(
            c
            | {
                "control": "compaction",
                "pressure": float(compaction_pressure),
                "final_density": None,
            }
        )
    for seed in tuple(seeds) + tuple(holdout_seeds):
        c = common | {"seed": int(seed), "label": "holdout"}
        for p in holdout_pressures:
            cases.append(
                c
                | {
                    "control": "hydrostatic",
                    "pressure": float(p),
                    "final_density": float(final_density),
                }
            )
            cases.append(
                c
                | {
                    "control": "closed_die",
                    "pressure": float(p),
                    "final_density": float(final_density),
                }
            )
        if seed in holdout_seeds:
            cases.append(
                c | {"control": "free_sintering", "final_density": float(free_final_density)}
            )
    return cases


ISOTROPIC = ("free_sintering", "hydrostatic")
DEVIATORIC = ("closed_die", "uniaxial")


def relative_cost(case: dict, start_density: float = 0.64, mean_radius: float = 7.5e-6) -> float:
    """The steps an RVE case of :func:`default_cases` will take, up to a common factor (for the
    order of a sweep: the slowest first). ``RVE.run`` holds the strain-rate norm at
    ``I / d sqrt(p_ref / rho)``, ``p_ref`` the larger of the pressure and the sintering-stress scale
    ``3 gamma_s / r (1 - rho)^2``, so a run to ``final_density`` takes steps in proportion to
    ``ln(rho_1 / rho_0) / (k sqrt(p_ref))``, ``k = |e_dot| / |D|``: sqrt(3) for an isotropic run,
    1 for a closed die (one strain component). Over the main job's runs this ranks them as their
    steps do (free sintering 87-102 k, closed die at 15 MPa 57-61 k, ... hydrostatic at 30 MPa
    24 k). The room-temperature compaction (a fixed 60 s at a fixed factor, ~2 k steps): 0."""
    if case.get("control") == "compaction" or not case.get("final_density"):
        return 0.0
    mat = get_material(**(case.get("material") or {}))
    sigma_ref = 3.0 * mat.surface_energy / mean_radius * (1.0 - start_density) ** 2
    p_ref = max(float(case.get("pressure", 0.0)), sigma_ref)
    k = 1.0 if case.get("control") in DEVIATORIC else math.sqrt(3.0)
    return math.log(float(case["final_density"]) / start_density) / (k * math.sqrt(p_ref))


def run_arrays(ds: xr.Dataset, stress_tol: float = 0.1):
    """Per usable record of a run: density at the middle of the record interval, mean stress,
    volumetric strain rate, deviatoric stress and strain rate (arrays, sorted by density)."""
    rho = np.asarray(ds["relative_density"].values, dtype=float)
    rho_prev = np.concatenate([[float(ds.attrs.get("initial_density", rho[0]))], rho[:-1]])
    rho_mid = 0.5 * (rho + rho_prev)
    S = np.asarray(ds["stress"].values, dtype=float)
    D = np.asarray(ds["strain_rate"].values, dtype=float)
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    D = 0.5 * (D + np.swapaxes(D, 1, 2))
    sm = np.trace(S, axis1=1, axis2=2) / 3.0
    e = np.trace(D, axis1=1, axis2=2)
    I = np.eye(3)
    Sd = S - sm[:, None, None] * I
    Dd = D - (e / 3.0)[:, None, None] * I
    ax = {"x": 0, "y": 1, "z": 2}[str(ds.attrs.get("case_axis", "z"))]
    ok = (
        np.asarray(ds["stress_error"].values) < stress_tol
        if "stress_error" in ds
        else np.ones(len(rho), bool)
    )
    ok[0] = False  # the first interval holds the start-up of the servo and of the time scaling
    ok &= np.isfinite(e) & np.isfinite(sm)
    order = np.argsort(rho_mid[ok])
    return {
        "rho": rho_mid[ok][order],
        "sigma_m": sm[ok][order],
        "e_dot": e[ok][order],
        "sigma_dev": Sd[ok][order],
        "D_dev": Dd[ok][order],
        "sigma_ax": S[ok][order][:, ax, ax],
        "D_dev_ax": Dd[ok][order][:, ax, ax],
        "temperature": float(np.mean(ds["temperature"].values)),
        "control": ds.attrs.get("control"),
    }


def _interp(x, xp, fp):
    """Linear interpolation along the first axis of ``fp`` (shape (n, ...)); NaN outside ``xp``."""
    fp = np.asarray(fp)
    flat = fp.reshape(len(xp), -1)
    out = np.empty((len(x), flat.shape[1]))
    for k in range(flat.shape[1]):
        out[:, k] = np.interp(x, xp, flat[:, k], left=np.nan, right=np.nan)
    return out.reshape((len(x),) + fp.shape[1:])


def identify_table(
    runs,
    *,
    density_bins=None,
    bin_width: float = 0.005,
    temperatures=None,
    stress_tol: float = 0.1,
    min_levels: int = 2,
) -> xr.Dataset:
    """The constitutive table from RVE runs (see the module docstring).

    ``runs``: Datasets from :func:`homogenization.rve.run_rve_case` (``attrs['label']`` ``holdout``
    ones are not fitted; they give the error estimate). ``density_bins``: the table's density
    coordinate (default: every ``bin_width`` over the range where at least ``min_levels``
    distinct stress levels are available). ``temperatures`` [K]: the table's temperature
    coordinate (default: room temperature, the switch temperature and 100 K steps from the
    reference temperature down to the switch). Below the switch the RVE's contacts are elastic,
    not viscous; there the table continues the ``1/D_eff`` scaling, which makes the viscosities so
    large (x 2e4 at the switch, x 1e27 at room temperature, relative to 1400 degC) that a viscous
    solver sees a rigid body, which is what the heating ramp below the switch should be.
    The scaling uses the ``D_eff`` of the runs' material (:func:`run_material`; all sintering runs
    must share it; runs without material attrs count as the NiAl preset), recorded in the attrs
    ``material_<field>`` (:meth:`dem.material.Material.as_attrs`).
    Returns an ``xarray.Dataset`` with coords ``relative_density``, ``temperature``,
    ``compaction_density`` and variables ``sintering_stress``, ``bulk_viscosity``,
    ``shear_viscosity`` (relative_density, temperature), the fit diagnostics and the compaction
    curve ``compaction_axial_stress``, ``compaction_lateral_ratio`` (compaction_density).
    """
    runs = list(runs)
    sinter, comp, holdout, T_ref = _sort_runs(runs)
    iso, dev = _usable_runs(sinter, stress_tol, min_levels)
    if density_bins is None:
        density_bins = _default_density_bins(iso, dev, bin_width, min_levels)
    rho_b, K, ss, G, Gd, n_lev, res = _fit_bins(
        np.asarray(density_bins, dtype=float), iso, dev, min_levels
    )
    mat = _runs_material(sinter)  # the D_eff of the runs' own material scales the table (SPEC 8)
    Tg = _table_temperatures(temperatures, mat, T_ref)
    ratio = np.asarray(mat.D_eff(T_ref) / mat.D_eff(Tg))  # K(T) = K(T_ref) D_eff(T_ref) / D_eff(T)
    ds = xr.Dataset(
        {
            "sintering_stress": (
                ("relative_density", "temperature"),
                np.repeat(ss[:, None], len(Tg), 1),
                {"units": "Pa", "long_name": "sintering stress sigma_s (T-independent, SPEC 8)"},
            ),
            "bulk_viscosity": (
                ("relative_density", "temperature"),
                K[:, None] * ratio[None, :],
                {"units": "Pa s", "long_name": "bulk viscosity K (scaled by 1/D_eff(T))"},
            ),
            "shear_viscosity": (
                ("relative_density", "temperature"),
                G[:, None] * ratio[None, :],
                {"units": "Pa s", "long_name": "shear viscosity G (scaled by 1/D_eff(T))"},
            ),
            "shear_viscosity_deviatoric": (
                ("relative_density",),
                Gd,
                {
                    "units": "Pa s",
                    "long_name": "G_dev = sigma':D'/(2 D':D') of the deviatoric runs "
                    "at the reference temperature (diagnostic)",
                },
            ),
            "fit_levels": (
                ("relative_density",),
                n_lev,
                {"units": "1", "long_name": "isotropic runs in the sigma_m-e_dot fit"},
            ),
            "fit_residual": (
                ("relative_density",),
                res,
                {"units": "Pa", "long_name": "rms residual of the sigma_m fit"},
            ),
        },
        coords={
            "relative_density": (
                "relative_density",
                rho_b,
                {"units": "1", "long_name": "relative density"},
            ),
            "temperature": ("temperature", Tg, {"units": "K", "long_name": "temperature"}),
        },
        attrs=library_versions()
        | {
            "kind": "multisinter_constitutive_table",
            "reference_temperature": T_ref,
            "temperature_scaling": "K, G ~ 1/D_eff(T); sigma_s independent of T (SPEC 8)",
            "stress_tol": stress_tol,
            "n_fit_runs": len(sinter),
            "n_holdout_runs": len(holdout),
            "runs": json.dumps([_describe(r) for r in runs]),
        }
        | mat.as_attrs(),
    )
    if comp:
        ds = ds.merge(_compaction_curve(comp))
        ds.attrs["fill_density"] = float(ds["compaction_density"].values[0])
    if holdout:
        err = [rate_error(ds, r, stress_tol) for r in holdout]
        ds.attrs["holdout_rate_error_median"] = float(np.nanmedian([e["median"] for e in err]))
        ds.attrs["holdout_rate_error_max"] = float(np.nanmax([e["max"] for e in err]))
        ds.attrs["holdout_runs"] = json.dumps(
            [_describe(r) | {k: float(v) for k, v in e.items()} for r, e in zip(holdout, err)]
        )
    return ds


def _sort_runs(runs):
    """The runs of :func:`identify_table` by role: ``(sintering runs fitted, compaction runs,
    holdout runs, reference temperature [K])``; the sintering runs must share one temperature and
    have a control the law can be fitted to."""
    if not runs:
        raise ValueError("identify_table: no runs")
    fit = [r for r in runs if r.attrs.get("label", "fit") != "holdout"]
    holdout = [r for r in runs if r.attrs.get("label", "fit") == "holdout"]
    sinter = [r for r in fit if r.attrs.get("control") not in ("compaction", None)]
    comp = [r for r in fit if r.attrs.get("control") == "compaction"]
    if not sinter:
        raise ValueError(
            "identify_table: no sintering runs (free_sintering / hydrostatic / closed_die) to fit"
        )
    T_ref = round(float(np.mean([r["temperature"].values.mean() for r in sinter])), 6)
    Ts = [float(r["temperature"].values.mean()) for r in sinter]
    if max(Ts) - min(Ts) > 1.0:
        raise ValueError(
            f"identify_table: the sintering runs must share one temperature (got {min(Ts):.2f} .. "
            f"{max(Ts):.2f} K); "
            "other temperatures follow from the D_eff scaling"
        )
    bad_ctrl = [
        r.attrs.get("control")
        for r in sinter
        if r.attrs.get("control") not in ISOTROPIC + DEVIATORIC
    ]
    if bad_ctrl:
        raise ValueError(
            f"identify_table: cannot fit runs with control {bad_ctrl[0]!r} "
            f"(use {ISOTROPIC + DEVIATORIC} and 'compaction')"
        )
    return sinter, comp, holdout, T_ref


def _usable_runs(sinter, stress_tol, min_levels):
    """The :func:`run_arrays` of the isotropic and of the deviatoric sintering runs that have at
    least two usable records; at least ``min_levels`` isotropic and one deviatoric are needed."""
    iso = [
        a
        for a in (run_arrays(r, stress_tol) for r in sinter if r.attrs["control"] in ISOTROPIC)
        if len(a["rho"]) >= 2
    ]
    dev = [
        a
        for a in (run_arrays(r, stress_tol) for r in sinter if r.attrs["control"] in DEVIATORIC)
        if len(a["rho"]) >= 2
    ]
    if len(iso) < min_levels or not dev:
        raise ValueError(
            f"identify_table: need at least {min_levels} isotropic runs (free sintering, "
            "hydrostatic) "
            f"and one deviatoric run (closed die, uniaxial) with usable records; got {len(iso)} "
            f"and {len(dev)}"
        )
    return iso, dev


def _default_density_bins(iso, dev, bin_width, min_levels):
    """Every ``bin_width`` over the isotropic runs' density range where at least ``min_levels``
    isotropic runs and one deviatoric run have records."""
    lo = min(a["rho"][0] for a in iso)
    hi = max(a["rho"][-1] for a in iso)
    grid = np.arange(math.ceil(lo / bin_width) * bin_width, hi + 1e-12, bin_width)
    counts = np.array([sum(a["rho"][0] <= g <= a["rho"][-1] for a in iso) for g in grid])
    dcount = np.array([sum(a["rho"][0] <= g <= a["rho"][-1] for a in dev) for g in grid])
    grid = grid[(counts >= min_levels) & (dcount >= 1)]
    if len(grid) < 2:
        raise ValueError("identify_table: fewer than two density bins are covered by enough runs")
    return grid


def _fit_bins(rho_b, iso, dev, min_levels):
    """The law per density bin: ``K`` and ``sigma_s`` from the least-squares line
    ``sigma_m = K e_dot + sigma_s`` through the isotropic runs, ``G`` from the deviatoric runs'
    axial response (closed die: ``sigma_zz - sigma_s = (K + 4/3 G) e_dot``; uniaxial:
    ``G = sigma'_zz / (2 D'_zz)``) and the diagnostic ``G_dev = sigma':D' / (2 D':D')``.
    Returns ``(rho_b, K, sigma_s, G, G_dev, fit levels, fit residual)`` of the bins where ``K``
    and ``G`` are positive and ``sigma_s`` finite."""
    nb = len(rho_b)
    K = np.full(nb, np.nan)
    ss = np.full(nb, np.nan)
    G = np.full(nb, np.nan)
    Gd = np.full(nb, np.nan)
    n_lev = np.zeros(nb, dtype=int)
    res = np.full(nb, np.nan)
    sm_all = np.array([_interp(rho_b, a["rho"], a["sigma_m"]) for a in iso])  # (runs, bins)
    e_all = np.array([_interp(rho_b, a["rho"], a["e_dot"]) for a in iso])
    for b in range(nb):
        ok = np.isfinite(sm_all[:, b]) & np.isfinite(e_all[:, b])
        x, y = e_all[ok, b], sm_all[ok, b]
        if ok.sum() >= max(2, min_levels) and np.ptp(y) > 0:
            A = np.stack([x, np.ones_like(x)], axis=1)
            (k_b, s_b), *_ = np.linalg.lstsq(A, y, rcond=None)
            K[b], ss[b] = k_b, s_b
            n_lev[b] = int(ok.sum())
            res[b] = float(np.sqrt(np.mean((A @ np.array([k_b, s_b]) - y) ** 2)))
    g_ax, g_dev = [], []
    for a in dev:
        e = _interp(rho_b, a["rho"], a["e_dot"])
        if a["control"] == "closed_die":
            sax = _interp(rho_b, a["rho"], a["sigma_ax"])
            g_ax.append(0.75 * ((sax - ss) / e - K))
        else:
            g_ax.append(
                _interp(rho_b, a["rho"], a["sigma_ax"] - a["sigma_m"])
                / (2.0 * _interp(rho_b, a["rho"], a["D_dev_ax"]))
            )
        Sd = _interp(rho_b, a["rho"], a["sigma_dev"])
        Dd = _interp(rho_b, a["rho"], a["D_dev"])
        g_dev.append(np.einsum("bij,bij->b", Sd, Dd) / (2.0 * np.einsum("bij,bij->b", Dd, Dd)))
    with np.errstate(all="ignore"):
        G = np.nanmean(np.array(g_ax), axis=0) if np.isfinite(np.array(g_ax)).any() else G
        Gd = np.nanmean(np.array(g_dev), axis=0) if np.isfinite(np.array(g_dev)).any() else Gd
    bad = ~(np.isfinite(K) & (K > 0) & np.isfinite(G) & (G > 0) & np.isfinite(ss))
    if bad.all():
        raise ValueError(
            "identify_table: no density bin gave positive K and G (need free/hydrostatic runs at "
            "two "
            "stress levels and a deviatoric run)"
        )
    if bad.any():
        keep = ~bad
        rho_b, K, ss, G, Gd, n_lev, res = (
            rho_b[keep],
            K[keep],
            ss[keep],
            G[keep],
            Gd[keep],
            n_lev[keep],
            res[keep],
        )
    return rho_b, K, ss, G, Gd, n_lev, res


def _table_temperatures(temperatures, mat, T_ref):
    """The table's temperature coordinate [K], sorted and without repeats (default: room
    temperature, the switch temperature and 100 K steps from ``T_ref`` down to the switch); every
    one must lie between 0 and the melting point."""
    if temperatures is None:
        temperatures = np.concatenate(
            [[T_ROOM, mat.T_switch], np.arange(T_ref, mat.T_switch, -100.0)]
        )
    Tg = np.asarray(
        sorted(set(round(float(t), 6) for t in np.atleast_1d(temperatures))), dtype=float
    )
    if np.any(Tg <= 0) or np.any(Tg >= mat.melting_point):
        raise ValueError(
            f"identify_table: table temperatures must lie in (0, {mat.melting_point}) K, got {Tg}"
        )
    return Tg


def run_material(run: xr.Dataset) -> Material | None:
    """The material of an RVE run from its attrs, or ``None`` when it carries none.

    :meth:`homogenization.rve.RVE.run` writes ``material_`` + :meth:`Material.as_attrs`, i.e.
    ``material_material_dH_gb`` [J/mol] etc.; ``material_dH_gb`` (the table's form) is read too.
    Every field must be present once one is.
    """
    vals = {}
    for f in _MATERIAL_FIELDS:
        for k in (f"material_material_{f}", f"material_{f}"):
            if k in run.attrs:
                v = run.attrs[k]
                vals[f] = str(v) if f == "name" else float(v)
                break
    if not vals:
        return None
    missing = [f for f in _MATERIAL_FIELDS if f not in vals]
    if missing:
        raise ValueError(
            f"run_material: the run's attrs name some material fields but not {missing}"
        )
    return Material(**vals)


def table_material(table: xr.Dataset) -> Material | None:
    """The material a table was identified with (its attrs ``material_<field>``), or ``None`` (a
    table written before the attrs existed)."""
    return run_material(
        xr.Dataset(attrs={k: v for k, v in table.attrs.items() if k.startswith("material_")})
    )


def _runs_material(runs) -> Material:
    """The one material of ``runs`` (NiAl when they carry none); runs of two materials are
    refused."""
    mats = {m for m in (run_material(r) for r in runs) if m is not None}
    if len(mats) > 1:
        a, b = list(mats)[:2]
        diff = [f for f in _MATERIAL_FIELDS if getattr(a, f) != getattr(b, f)]
        raise ValueError(
            "identify_table: the sintering runs are of different materials (they differ in "
            f"{diff}); "
            "a table is identified from runs of one material"
        )
    return mats.pop() if mats else get_material()


def as_material(m) -> Material:
    """A Material, or a dict of [material] keys (``preset`` plus overrides)."""
    if isinstance(m, Material):
        return m
    d = dict(m or {})
    return get_material(d.pop("preset", "NiAl"), **d)


def rescalable(source, target) -> list[str]:
    """The fields (other than ``name`` and :data:`DIFFUSION_FIELDS`) in which ``target`` differs
    from
    ``source``: empty when :func:`rescale_table` can turn a table of ``source`` into one of
    ``target``. Materials or dicts of [material] keys."""
    a, b = asdict(as_material(source)), asdict(as_material(target))
    return [
        f for f in _MATERIAL_FIELDS if f != "name" and f not in DIFFUSION_FIELDS and a[f] != b[f]
    ]


def rescale_table(table: xr.Dataset, material, *, source=None) -> xr.Dataset:
    """The constitutive table of ``material`` from a table of a material that differs from it only
    in the parameters of ``D_eff`` (:data:`DIFFUSION_FIELDS`: ``dH_gb``, ``D0_gb``, ``gb_width``,
    ``atomic_volume``), without RVE runs:

        K_2(rho, T) = K_1(rho, T) D_eff,1(T) / D_eff,2(T),  G_2 likewise,
        sigma_s,2 = sigma_s,1,  compaction curve unchanged,

    ``D_eff(T) = D0_gb exp(-dH_gb / (R T)) delta_gb Omega / (k_B T)`` (SPEC 2, Eqs. 15-16). At the
    reference temperature ``T_ref`` of the RVE runs this is ``K_2 = K_1 / f`` with
    ``f = D_eff,2(T_ref) / D_eff,1(T_ref)`` (attr ``diffusivity_ratio``); at the other table
    temperatures it is the table of ``T_ref`` scaled with material 2's own ``1/D_eff,2(T)``, as
    :func:`identify_table` would scale it.

    Why (SPEC 3.3, 8): those parameters enter the DEM model only through ``D_eff``, and ``D_eff``
    only through the neck viscosity ``eta = pi a^4 / (8 D_eff)`` of the Maxwell contact
    ``dN/dt = k (d delta/dt - N / eta)``; the neck (``a`` from the overlap) and the driving force
    ``F_s`` are geometric. With ``D_eff,2 = f D_eff,1`` the trajectory ``delta_2(t) = delta_1(f
    t)``,
    ``N_2(t) = N_1(f t)`` solves the contacts of material 2 exactly (elastic ``k`` included):
    the isothermal RVE runs of material 2 are those of material 1 in rescaled time, their stresses
    at a density the same and their strain rates ``f`` times larger. Only inertia (and the contact
    damping, a rate term) breaks the invariance, and the RVE's time-scaling controller holds the
    inertia number at its target in both. The room-temperature compaction run does not depend on
    ``D_eff`` at all. Measured on the main job (``benchmarks/results/comparison_rescale.md``,
    dH_gb 184 -> 163 kJ/mol, f = 4.51): the ten RVE runs of material 2 take 0.1-0.5 % fewer steps
    and end within 0.2 % of ``t_1 / f``; the rescaled table against theirs at ``T_ref``: K within
    5e-5 (median) and 3 % (max, the first density bins), G 1.6e-3 and 2 %, against a held-out
    packing scatter of 5 % (median strain-rate error); the FE die's mean density within 0.0025.

    Parameters
    ----------
    table : xarray.Dataset
        A table of :func:`identify_table` (or of this function).
    material : dem.material.Material or dict
        The material of the new table (a dict: [material] keys, ``preset`` plus overrides).
    source : dem.material.Material or dict, optional
        The table's material; default the one recorded in its attrs (:func:`table_material`),
        needed for a table written before they existed.

    Returns
    -------
    xarray.Dataset
        The table of ``material``; attrs ``material_*`` its fields, ``rescaled_from`` (JSON: the
        source's ``D_eff`` parameters and their units), ``diffusivity_ratio`` ``f`` at
        ``reference_temperature``; the held-out errors are the source table's (relative rate
        errors: unchanged in rescaled time).

    Raises
    ------
    ValueError
        When the materials differ in anything but :data:`DIFFUSION_FIELDS` (naming the fields), or
        the table records no material and ``source`` is not given.
    """
    src = table_material(table) if source is None else as_material(source)
    if src is None:
        raise ValueError(
            "rescale_table: the table records no material (attrs material_*; a table identified "
            "before they existed): pass source=, the material of its RVE runs"
        )
    dst = as_material(material)
    other = rescalable(src, dst)
    if other:
        raise ValueError(
            f"rescale_table: the material differs from the table's in {other}, not only in the "
            "D_eff "
            f"parameters {list(DIFFUSION_FIELDS)}; such a table needs its own RVE runs "
            f"({', '.join(f'{f}: {getattr(src, f)!r} -> {getattr(dst, f)!r}' for f in other)})"
        )
    T = np.asarray(table["temperature"].values, dtype=float)
    T_ref = float(table.attrs.get("reference_temperature", T[-1]))
    factor = xr.DataArray(
        np.asarray(src.D_eff(T) / dst.D_eff(T)),
        dims=("temperature",),
        coords={"temperature": table["temperature"]},
    )  # K_2 / K_1 = D_eff,1 / D_eff,2
    f_ref = float(dst.D_eff(T_ref) / src.D_eff(T_ref))
    out = table.copy()
    scaled = {
        k: (table[k] * factor).transpose(*table[k].dims)
        for k in ("bulk_viscosity", "shear_viscosity")
    }
    if "shear_viscosity_deviatoric" in table:  # at the reference temperature
        scaled["shear_viscosity_deviatoric"] = table["shear_viscosity_deviatoric"] / f_ref
    for k, da in scaled.items():
        da.attrs = dict(table[k].attrs)
        out[k] = da
    units = {"D0_gb": "m^2/s", "dH_gb": "J/mol", "gb_width": "m", "atomic_volume": "m^3"}
    out.attrs = {
        k: v for k, v in table.attrs.items() if not k.startswith("material_")
    } | dst.as_attrs()
    out.attrs["rescaled_from"] = json.dumps(
        {f: getattr(src, f) for f in DIFFUSION_FIELDS} | {"units": units}
    )
    out.attrs["diffusivity_ratio"] = f_ref
    out.attrs["temperature_scaling"] = (
        f"rescaled from the table of another material (rescaled_from): K, G x "
        f"D_eff,1(T)/D_eff,2(T) (x {1 / f_ref:.6g} at {T_ref:g} K), sigma_s and the "
        "compaction curve unchanged; K, G ~ 1/D_eff(T) (SPEC 8)"
    )
    return out


def _describe(r: xr.Dataset) -> dict:
    keys = (
        "control",
        "case_pressure",
        "case_temperature",
        "seed",
        "n_particles",
        "label",
        "case_axis",
    )
    return {
        k: (r.attrs[k].item() if hasattr(r.attrs.get(k), "item") else r.attrs.get(k))
        for k in keys
        if k in r.attrs
    }


def _compaction_curve(comp):
    """Mean closed-die compaction curve of the runs: axial stress (compression positive) and lateral
    stress ratio on a common density grid."""
    curves = []
    for r in comp:
        ax = {"x": 0, "y": 1, "z": 2}[r.attrs.get("case_axis", "z")]
        S = np.asarray(r["stress"].values)
        rho = np.asarray(r["relative_density"].values)
        sax = -S[:, ax, ax]
        lat = [k for k in range(3) if k != ax]
        slat = -0.5 * (S[:, lat[0], lat[0]] + S[:, lat[1], lat[1]])
        keep = sax > 0.02 * sax.max()
        # the compaction curve must be monotonic in density: keep the running maximum
        order = np.argsort(rho[keep])
        curves.append(
            (
                rho[keep][order],
                sax[keep][order],
                (slat / np.where(sax > 0, sax, np.nan))[keep][order],
            )
        )
    lo = max(c[0][0] for c in curves)
    hi = min(c[0][-1] for c in curves)
    if not hi > lo:
        raise ValueError("identify_table: the compaction runs do not share a density range")
    grid = np.linspace(lo, hi, 25)
    sax = np.mean([np.interp(grid, c[0], np.maximum.accumulate(c[1])) for c in curves], axis=0)
    slat = np.mean([np.interp(grid, c[0], c[1] * c[2]) for c in curves], axis=0)
    return xr.Dataset(
        {
            "compaction_axial_stress": (
                ("compaction_density",),
                sax,
                {"units": "Pa", "long_name": "closed-die axial stress (compression positive)"},
            ),
            "compaction_lateral_stress": (
                ("compaction_density",),
                slat,
                {"units": "Pa", "long_name": "closed-die lateral stress (compression positive)"},
            ),
            "compaction_lateral_ratio": (
                ("compaction_density",),
                slat / sax,
                {"units": "1", "long_name": "lateral / axial stress in the closed die"},
            ),
        },
        coords={
            "compaction_density": (
                "compaction_density",
                grid,
                {"units": "1", "long_name": "relative density in closed-die compaction"},
            )
        },
    )


# ------------------------------------------------------------------------------------------------
# the identified law, used on runs it was not fitted to
# ------------------------------------------------------------------------------------------------
def law_rate(table, control: str, pressure: float, rho, T, *, extrapolation="error"):
    """Volumetric strain rate ``e_dot`` the identified law gives for a control at density ``rho``:
    free sintering ``-sigma_s/K``; hydrostatic ``(-p - sigma_s)/K``; closed die
    ``(-p - sigma_s)/(K + 4/3 G)``; uniaxial ``(-p/3 - sigma_s)/K``."""
    c = TableMaterial(table, extrapolation=extrapolation).viscous_coefficients(rho, T)
    K, G, s = c.bulk_viscosity, c.shear_viscosity, c.sintering_stress
    if control == "free_sintering":
        return -s / K
    if control == "hydrostatic":
        return (-pressure - s) / K
    if control == "closed_die":
        return (-pressure - s) / (K + 4.0 / 3.0 * G)
    if control == "uniaxial":
        return (-pressure / 3.0 - s) / K
    raise ValueError(f"law_rate: no closed-form rate for control {control!r}")


def law_density_history(
    table, control: str, pressure: float, temperature: float, rho0: float, times
):
    """``rho(t)`` of the identified law, ``d rho/dt = -rho e_dot(rho)``, integrated by scipy's
    ``solve_ivp`` (LSODA, rtol 1e-8) from ``rho0`` at ``times[0]``. The integrator may probe a
    little past the table's edge; there the edge value is used (a history that really leaves the
    table shows up as a large density error, not as a number taken on trust)."""
    times = np.asarray(times, dtype=float)

    def f(t, y):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", TableExtrapolationWarning)
            return [
                -y[0]
                * float(
                    law_rate(table, control, pressure, y[0], temperature, extrapolation="clamp")
                )
            ]

    sol = solve_ivp(
        f, (times[0], times[-1]), [rho0], t_eval=times, rtol=1e-8, atol=1e-12, method="LSODA"
    )
    if not sol.success:
        raise RuntimeError(f"law_density_history: {sol.message}")
    return sol.y[0]


def rate_error(table, run: xr.Dataset, stress_tol: float = 0.1) -> dict:
    """Relative error of the law's volumetric strain rate against a run's, over its usable records
    inside the table's density range: ``|e_law - e_rve| / |e_rve|`` (median and max)."""
    a = run_arrays(run, stress_tol)
    rho_t = table["relative_density"].values
    inside = (a["rho"] >= rho_t[0]) & (a["rho"] <= rho_t[-1])
    if not inside.any():
        return {"median": float("nan"), "max": float("nan"), "n": 0}
    ctrl = run.attrs["control"]
    p = float(run.attrs.get("case_pressure", 0.0))
    e_law = law_rate(table, ctrl, p, a["rho"][inside], a["temperature"])
    e = a["e_dot"][inside]
    rel = np.abs(e_law - e) / np.abs(e)
    return {"median": float(np.median(rel)), "max": float(np.max(rel)), "n": int(inside.sum())}


def history_error(table, run: xr.Dataset) -> dict:
    """Density history of a run against the law integrated from the run's second record (the first
    holds the servo start-up), within the table's density range: max ``|rho_law - rho_rve|`` over
    the records, and the densification over the compared span."""
    t = np.asarray(run["time"].values)
    rho = np.asarray(run["relative_density"].values)
    rho_t = table["relative_density"].values
    k0 = 1 if len(t) > 2 else 0
    while k0 < len(rho) - 1 and rho[k0] < rho_t[0]:
        k0 += 1
    keep = (np.arange(len(rho)) >= k0) & (rho <= rho_t[-1])
    if keep.sum() < 2:
        return {"max_density_error": float("nan"), "n": int(keep.sum())}
    T = float(np.mean(run["temperature"].values))
    pred = law_density_history(
        table,
        run.attrs["control"],
        float(run.attrs.get("case_pressure", 0.0)),
        T,
        rho[keep][0],
        t[keep],
    )
    return {
        "max_density_error": float(np.max(np.abs(pred - rho[keep]))),
        "n": int(keep.sum()),
        "densification": float(rho[keep][-1] - rho[keep][0]),
    }
