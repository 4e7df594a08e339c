"""The constitutive table as a material point (SPEC 8): the backing the FE model uses by default.

A table is the Dataset :func:`homogenization.identify.identify_table` writes (netCDF, units in
the attrs): ``sintering_stress``, ``bulk_viscosity``, ``shear_viscosity`` on
(``relative_density``, ``temperature``), and the closed-die compaction curve
``compaction_axial_stress``, ``compaction_lateral_ratio`` on ``compaction_density``.

Interpolation: bilinear in (density, 1/temperature); the viscosities in log space, as
``ln(K/T)`` and ``ln(G/T)`` (they change by orders of magnitude with density and temperature;
with ``K ~ 1/D_eff ~ T exp(dH/RT)`` these are exactly linear in ``1/T``), the sintering stress
linearly. Outside
the table ``extrapolation`` decides: ``"error"`` (default) raises ``ValueError`` naming the value
and the range; ``"clamp"`` uses the nearest edge value, warns (``TableExtrapolationWarning``)
and counts the points in :attr:`TableMaterial.extrapolated`: flagged, never silent;
``"olevsky"`` is ``"clamp"`` but above the densest row, where the viscosities follow the porosity
dependence of the closed-form Olevsky law (SPEC 8) from the edge value ``e``:
``G = G_e (rho/rho_e)^2``, ``K = K_e (rho/rho_e)^3 (1 - rho_e)/(1 - rho)``,
``sigma_s = sigma_s,e (rho/rho_e)^2``, so the bulk viscosity grows without bound as the pores close
and a specimen driven past the table approaches rho = 1 instead of reaching it (with ``"clamp"``
the edge viscosities let it run to 1 in finite time). Flagged and counted the same way.

Compaction tangent (loading stage), as documented in ``material_point``: the constrained modulus
``M = rho d|sigma_zz|/d rho`` with the slope of the tabulated curve's segment (so that a closed-die
path integrated with the tangent follows the table's piecewise-linear curve exactly) and the
incremental lateral ratio ``k0 = d sigma_rr / d sigma_zz`` (the slope of the least-squares line
through ``compaction_lateral_stress`` against the axial stress; without it, the mean total ratio):
``K_t = M (1 + 2 k0)/3``, ``G_t = M (1 - k0)/2``.
"""

from __future__ import annotations

import warnings

import numpy as np
import xarray as xr

from .material_point import (
    CompactionTangent,
    LinearViscous,
    MaterialPointBase,
    check_relative_density,
    check_temperature,
)

__all__ = ["TableMaterial", "TableExtrapolationWarning", "EXTRAPOLATION", "table_coverage"]

EXTRAPOLATION = ("error", "clamp", "olevsky")


class TableExtrapolationWarning(UserWarning):
    """A material point was evaluated outside its table and clamped to the edge."""


def _locate(x, grid, name, mode, owner):
    """Indices and weights of linear interpolation of ``x`` on ``grid`` (shape of x)."""
    x = np.asarray(x, dtype=float)
    lo, hi = grid[0], grid[-1]
    tol = 1e-9 * max(abs(lo), abs(hi))  # round-off at the edges is not extrapolation
    out = (x < lo - tol) | (x > hi + tol)
    n_out = int(np.count_nonzero(out))
    if n_out:
        bad = float(x[out].reshape(-1)[0])
        if mode == "error":
            raise ValueError(
                f"{owner.name}: {name} {bad!r} lies outside the table [{lo:.6g}, {hi:.6g}] "
                f"({n_out} points); extend the table or use extrapolation='clamp'"
            )
        owner.extrapolated += n_out
        warnings.warn(
            f"{owner.name}: {n_out} points with {name} outside [{lo:.6g}, {hi:.6g}] clamped to the "
            "edge "
            f"(e.g. {bad!r})",
            TableExtrapolationWarning,
            stacklevel=4,
        )
    x = np.clip(x, lo, hi)
    if len(grid) == 1:
        return np.zeros(x.shape, dtype=int), np.zeros(x.shape)
    k = np.clip(np.searchsorted(grid, x, side="right") - 1, 0, len(grid) - 2)
    w = (x - grid[k]) / (grid[k + 1] - grid[k])
    return k, w


class TableMaterial(MaterialPointBase):
    """Material point backed by an identified constitutive table (module docstring).

    Parameters
    ----------
    table : xarray.Dataset or str or pathlib.Path
        The table (or its netCDF file): ``sintering_stress`` [Pa], ``bulk_viscosity`` and
        ``shear_viscosity`` [Pa s] on (``relative_density`` [1], ``temperature`` [K]), both
        increasing; optionally the compaction curve ``compaction_axial_stress`` [Pa] and
        ``compaction_lateral_ratio`` [1] (and ``compaction_lateral_stress`` [Pa]) on
        ``compaction_density`` [1].
    extrapolation : str
        Outside the table: ``"error"``, ``"clamp"`` or ``"olevsky"`` (:data:`EXTRAPOLATION`).

    Attributes
    ----------
    extrapolated : int
        Points evaluated outside the table so far (clamped).
    """

    name = "table"

    def __init__(self, table, *, extrapolation: str = "error"):
        if not isinstance(table, xr.Dataset):
            table = xr.load_dataset(table)
        if extrapolation not in EXTRAPOLATION:
            raise ValueError(f"extrapolation must be one of {EXTRAPOLATION}, got {extrapolation!r}")
        need = ("sintering_stress", "bulk_viscosity", "shear_viscosity")
        missing = [k for k in need if k not in table]
        if missing:
            raise ValueError(f"constitutive table lacks {missing} (has {sorted(table.data_vars)})")
        self.table = table
        self.extrapolation = extrapolation
        self.extrapolated = 0
        t = table.transpose("relative_density", "temperature", ...)
        self.rho = np.asarray(t["relative_density"].values, dtype=float)
        self.T = np.asarray(t["temperature"].values, dtype=float)
        if np.any(np.diff(self.rho) <= 0) or np.any(np.diff(self.T) <= 0):
            raise ValueError("constitutive table coordinates must increase strictly")
        with np.errstate(divide="ignore", invalid="ignore"):
            self.lnK = np.log(np.asarray(t["bulk_viscosity"].values, dtype=float) / self.T[None, :])
            self.lnG = np.log(
                np.asarray(t["shear_viscosity"].values, dtype=float) / self.T[None, :]
            )
        self.ss = np.asarray(t["sintering_stress"].values, dtype=float)
        for k, v in (
            ("bulk_viscosity", self.lnK),
            ("shear_viscosity", self.lnG),
            ("sintering_stress", self.ss),
        ):
            if not np.all(np.isfinite(v)):
                raise ValueError(f"constitutive table: {k} has non-finite or non-positive values")
        self.has_compaction = "compaction_axial_stress" in table
        if self.has_compaction:
            self.rho_c = np.asarray(table["compaction_density"].values, dtype=float)
            self.sax = np.asarray(table["compaction_axial_stress"].values, dtype=float)
            self.k0 = np.asarray(table["compaction_lateral_ratio"].values, dtype=float)
            self.slope = np.diff(self.sax) / np.diff(self.rho_c)  # d|sigma_zz|/d rho per segment
            if np.any(self.slope <= 0):
                raise ValueError(
                    "constitutive table: the compaction curve must increase with density"
                )
            if "compaction_lateral_stress" in table:
                # incremental lateral ratio d sigma_rr / d sigma_zz, the tangent's own (the total
                # ratio is pulled towards 1 by the isotropic jamming pre-stress): the slope of the
                # least-squares line through (sigma_zz, sigma_rr), one constant (the RVE's lateral
                # stress is too noisy segment by segment)
                lat = np.asarray(table["compaction_lateral_stress"].values, dtype=float)
                k0_inc = float(np.polyfit(self.sax, lat, 1)[0])
                self.k0_seg = np.full(len(self.slope), k0_inc)
            else:
                self.k0_seg = 0.5 * (self.k0[1:] + self.k0[:-1])
            if (
                np.any(~np.isfinite(self.k0_seg))
                or np.any(self.k0_seg < 0)
                or np.any(self.k0_seg >= 1)
            ):
                raise ValueError(
                    "constitutive table: the incremental lateral stress ratio of the compaction "
                    "curve must "
                    f"lie in [0, 1) (a positive shear tangent), got {self.k0_seg.min():.3f} .. "
                    f"{self.k0_seg.max():.3f}"
                )

    @property
    def fill_density(self) -> float:
        """Density at the start of the compaction curve [1] (the fill an FE model should start
        from)."""
        if not self.has_compaction:
            raise ValueError("constitutive table has no compaction curve")
        return float(self.rho_c[0])

    @property
    def density_range(self):
        """``(lowest, highest)`` relative density of the viscous table [1]."""
        return float(self.rho[0]), float(self.rho[-1])

    def _weights(self, rho, T):
        """Bracketing indices and weights in (density, 1/T); out-of-range points handled (and
        counted once) here."""
        i, wi = _locate(rho, self.rho, "relative_density", self.extrapolation, self)
        j, wj = _locate(T, self.T, "temperature", self.extrapolation, self)
        i1 = i + 1 if len(self.rho) > 1 else i
        if len(self.T) > 1:
            Tc = np.clip(T, self.T[0], self.T[-1])
            ta, tb = 1.0 / self.T[j], 1.0 / self.T[j + 1]
            wj = (1.0 / Tc - ta) / (tb - ta)
            j1 = j + 1
        else:
            j1 = j
        return i, i1, wi, j, j1, wj

    @staticmethod
    def _bilinear(F, w):
        i, i1, wi, j, j1, wj = w
        return (
            (1 - wi) * (1 - wj) * F[i, j]
            + wi * (1 - wj) * F[i1, j]
            + (1 - wi) * wj * F[i, j1]
            + wi * wj * F[i1, j1]
        )

    def viscous_coefficients(self, relative_density, temperature) -> LinearViscous:
        """``G``, ``K`` [Pa s] and ``sigma_s`` [Pa] at relative density [1] and temperature [K]
        (broadcast together), interpolated as in the module docstring.
        """
        rho = check_relative_density(relative_density, self.name)
        T = check_temperature(temperature, self.name)
        rho, T = np.broadcast_arrays(rho, T)
        w = self._weights(rho, T)
        G = T * np.exp(self._bilinear(self.lnG, w))
        K = T * np.exp(self._bilinear(self.lnK, w))
        ss = self._bilinear(self.ss, w)
        if self.extrapolation == "olevsky":
            hi = float(self.rho[-1])
            x = np.where(rho > hi, np.minimum(rho, 1.0 - 1e-12) / hi, 1.0)  # 1 inside the table
            G = G * x * x
            K = K * x**3 * np.where(rho > hi, (1.0 - hi) / np.maximum(1.0 - rho, 1e-12), 1.0)
            ss = ss * x * x
        return LinearViscous(shear_viscosity=G, bulk_viscosity=K, sintering_stress=ss)

    def compaction_tangent(self, relative_density, temperature=None) -> CompactionTangent:
        """The compaction tangent ``G_t``, ``K_t`` [Pa] at relative density [1] (module
        docstring)."""
        if not self.has_compaction:
            raise ValueError(
                "constitutive table has no compaction curve: add a 'compaction' RVE run"
            )
        rho = check_relative_density(relative_density, self.name)
        k, w = _locate(rho, self.rho_c, "compaction density", self.extrapolation, self)
        M = rho * self.slope[k]
        k0 = self.k0_seg[k]
        return CompactionTangent(
            shear_modulus=M * (1.0 - k0) / 2.0, bulk_modulus=M * (1.0 + 2.0 * k0) / 3.0
        )

    def closed_die_axial_stress(self, relative_density):
        """The tabulated closed-die axial stress [Pa] (compression positive) at relative density
        [1]."""
        rho = check_relative_density(relative_density, self.name)
        k, w = _locate(rho, self.rho_c, "compaction density", self.extrapolation, self)
        return (1 - w) * self.sax[k] + w * self.sax[k + 1]

    def attrs(self) -> dict:
        """The table's provenance as netCDF attributes (density range, temperatures,
        extrapolation)."""
        a = {
            "material_point": self.name,
            "table_density_range": f"{self.rho[0]:.4f} {self.rho[-1]:.4f}",
            "table_temperatures": " ".join(f"{t:.2f}" for t in self.T),
            "extrapolation": self.extrapolation,
        }
        for k in ("reference_temperature", "holdout_rate_error_median", "holdout_rate_error_max"):
            if k in self.table.attrs:
                a[f"table_{k}"] = self.table.attrs[k]
        return a


def table_coverage(table: xr.Dataset, die: xr.Dataset) -> dict:
    """Where an FE run went against a constitutive table.

    Parameters
    ----------
    table : xarray.Dataset
        The table (coords ``relative_density`` and, with a compaction curve,
        ``compaction_density``).
    die : xarray.Dataset
        The die model's result (``stage``, ``relative_density`` on time x cell, ``time`` [s]; attrs
        ``table_extrapolated_points``, ``extrapolation``).

    Returns
    -------
    dict
        ``fe_min``, ``fe_max``: lowest and highest cell density [1] of the stages the viscous law
        serves (all but ``loading``); ``fe_loading_max``: highest of the loading stage (NaN
        without one); ``table_min``, ``table_max``: the table's density range; ``compaction_max``:
        the end of its compaction curve (NaN without one); ``extrapolated_points``: clamped
        material-point evaluations; ``extrapolation``: the mode; ``first_time_above_table`` [s]
        and ``first_stage_above_table``: where a cell first went above the table (``None``: never).
    """
    stage = np.asarray(die["stage"].values).astype(str)
    rho = np.asarray(die["relative_density"].values)
    visc = stage != "loading"
    rc = table["compaction_density"].values if "compaction_density" in table else [np.nan]
    rt = table["relative_density"].values
    out = {
        "fe_min": float(rho[visc].min()),
        "fe_max": float(rho[visc].max()),
        "table_min": float(rt[0]),
        "table_max": float(rt[-1]),
        "fe_loading_max": float(rho[~visc].max()) if (~visc).any() else float("nan"),
        "compaction_max": float(rc[-1]),
        "extrapolated_points": int(die.attrs.get("table_extrapolated_points", 0)),
        "extrapolation": str(die.attrs.get("extrapolation", "error")),
    }
    above = rho[visc].max(axis=1) > rt[-1] if visc.any() else np.zeros(0, bool)
    times = np.asarray(die["time"].values)[visc]
    out["first_time_above_table"] = float(times[above][0]) if above.any() else None
    out["first_stage_above_table"] = str(stage[visc][above][0]) if above.any() else None
    return out
