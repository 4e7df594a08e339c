"""Closed-form Olevsky (Skorohod) material point: the reference backing of SPEC 8.

Viscous regime (linear viscous continuum theory of sintering, Olevsky 1998, with
theta = 1 - rho the porosity)::

    G       = eta0(T) (1 - theta)^2                      shear viscosity   [Pa s]
    K       = (4/3) eta0(T) (1 - theta)^3 / theta        bulk viscosity    [Pa s]
    sigma_s = (3 gamma_s / r0) (1 - theta)^2             sintering stress  [Pa]
    sigma   = 2 G D' + K tr(D) I + sigma_s I             (tension positive)

Dense-material viscosity ``eta0(T)`` **[decision]**: grain-boundary diffusion controlled, so
``eta0 proportional to 1 / D_eff(T)`` with the NiAl ``D_eff`` of SPEC 2 (Arrhenius with
dH_gb = 184 kJ/mol, times T)::

    eta0(T) = eta0_ref * (T / T_ref) * exp(dH_gb / R * (1/T - 1/T_ref))

This is the same temperature dependence SPEC 8 states for the RVE (``K, G ~ 1/D_eff``).
Default ``eta0_ref = 2.0e10 Pa s`` at ``T_ref = 1673.15 K`` (1400 degC), not fitted to the DEM:
chosen on the SPEC 6 protocol at 30 MPa in a frictionless closed die
(:func:`olevsky_closed_die`; what it gives against the paper and why one constant cannot match
both pressures: ``benchmarks/results/olevsky_default.md``). Set ``arrhenius=False`` for a
temperature-independent ``eta0 = eta0_ref``.

Sintering stress: ``gamma_s`` = 1.57 J/m^2 (SPEC 2), ``r0`` = 7.5 um, the mean particle radius of
the SPEC 5 size distribution (mean diameter 15 um). It is temperature independent (SPEC 8).

Compaction regime (room-temperature loading) **[decision]**: the Heckel (1961) compaction law
in a closed die, ``ln((1 - rho_fill)/(1 - rho)) = k_H p_axial``, i.e. the closed-die axial
stress ``|sigma_zz| = ln((1 - rho_fill)/(1 - rho)) / k_H``, with a constant lateral stress ratio
``k0 = sigma_rr / sigma_zz``. Its tangent (see ``material_point``): constrained modulus
``M = rho d|sigma_zz|/d rho = rho / (k_H (1 - rho))``, ``K_t = M (1 + 2 k0)/3``,
``G_t = M (1 - k0)/2``. Defaults ``k_H = 5e-9 1/Pa`` (0.60 -> 0.656 at 30 MPa, 0.60 -> 0.610 at
5 MPa: the order of the loading densification of the paper's Fig. 10, not fitted) and
``k0 = 0.4`` (a typical die-compaction value for metal powders, 0.3-0.5). Named honestly: a
nonlinear-elastic (hypoelastic) fit to monotonic closed-die compaction, not a plasticity model;
it does not know about unloading.

Limits: relative density strictly inside (0, 1) (``K`` diverges at theta -> 0 and the law is
meaningless at rho -> 0); temperature > 0 K. Violations raise ``ValueError`` naming the value.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
import xarray as xr

from multisinter.dem.material import R_GAS, T_SINTER, Material, get_material
from multisinter.dem.schedule import ProcessSchedule

from .material_point import (
    CompactionTangent,
    LinearViscous,
    MaterialPointBase,
    check_relative_density,
    check_temperature,
)

__all__ = [
    "OlevskyMaterial",
    "OLEVSKY_KEYS",
    "olevsky_from_params",
    "olevsky_closed_die",
    "olevsky_table",
]


@dataclass(frozen=True)
class OlevskyMaterial(MaterialPointBase):
    """Olevsky viscous law plus Heckel compaction; the module docstring gives every formula.

    Parameters
    ----------
    eta0_ref : float
        Dense-material viscosity at ``T_ref`` [Pa s].
    T_ref : float
        Reference temperature [K].
    arrhenius : bool
        ``eta0`` follows ``1/D_eff(T)`` (else constant ``eta0_ref``).
    particle_radius : float
        Mean particle radius ``r0`` of the sintering stress [m].
    heckel_coefficient : float
        ``k_H`` of the closed-die compaction curve [1/Pa].
    lateral_stress_ratio : float
        ``k0 = sigma_rr / sigma_zz`` of closed-die compaction, in [0, 1) [1].
    material : dem.material.Material
        Supplies the surface energy [J/m^2] and ``dH_gb`` [J/mol].
    """

    eta0_ref: float = 2.0e10  # Pa s at T_ref
    T_ref: float = T_SINTER  # K (1400 degC)
    arrhenius: bool = True
    particle_radius: float = 7.5e-6  # r0 [m]
    heckel_coefficient: float = 5e-9  # k_H [1/Pa]
    lateral_stress_ratio: float = 0.4  # k0 [-]
    material: Material = field(default_factory=get_material)
    name: str = "olevsky"

    def __post_init__(self):
        for key in ("eta0_ref", "T_ref", "particle_radius", "heckel_coefficient"):
            v = getattr(self, key)
            if not np.isfinite(v) or v <= 0.0:
                raise ValueError(f"OlevskyMaterial.{key} must be > 0, got {v!r}")
        k0 = self.lateral_stress_ratio
        if not (np.isfinite(k0) and 0.0 <= k0 < 1.0):
            raise ValueError(f"OlevskyMaterial.lateral_stress_ratio must lie in [0, 1), got {k0!r}")

    # -- the three functions of SPEC 8 ----------------------------------------------------------
    def eta0(self, temperature):
        """Dense-material viscosity eta0(T) [Pa s] (module docstring)."""
        T = check_temperature(temperature, self.name)
        if not self.arrhenius:
            return np.full_like(T, self.eta0_ref)
        dH = self.material.dH_gb
        return self.eta0_ref * (T / self.T_ref) * np.exp(dH / R_GAS * (1.0 / T - 1.0 / self.T_ref))

    def shear_viscosity(self, relative_density, temperature):
        """``G = eta0(T) rho^2`` [Pa s] at relative density [1] and temperature [K]."""
        rho = check_relative_density(relative_density, self.name)
        return self.eta0(temperature) * rho**2

    def bulk_viscosity(self, relative_density, temperature):
        """``K = 4/3 eta0(T) rho^3 / (1 - rho)`` [Pa s] at relative density [1] and temperature
        [K]."""
        rho = check_relative_density(relative_density, self.name)
        return (4.0 / 3.0) * self.eta0(temperature) * rho**3 / (1.0 - rho)

    def sintering_stress(self, relative_density, temperature=None):
        """``sigma_s = 3 gamma_s / r0 rho^2`` [Pa] at relative density [1] (temperature
        independent)."""
        rho = check_relative_density(relative_density, self.name)
        return 3.0 * self.material.surface_energy / self.particle_radius * rho**2

    def viscous_coefficients(self, relative_density, temperature) -> LinearViscous:
        """``G``, ``K`` [Pa s] and ``sigma_s`` [Pa] at relative density [1] and temperature [K]
        (broadcast together)."""
        rho = check_relative_density(relative_density, self.name)
        eta = self.eta0(temperature)
        return LinearViscous(
            shear_viscosity=eta * rho**2,
            bulk_viscosity=(4.0 / 3.0) * eta * rho**3 / (1.0 - rho),
            sintering_stress=3.0 * self.material.surface_energy / self.particle_radius * rho**2
            + 0.0 * eta,
        )

    # -- compaction (loading) -------------------------------------------------------------------
    def closed_die_axial_stress(self, relative_density, fill_density):
        """Heckel: |sigma_zz| [Pa] that compacts a ``fill_density`` powder to
        ``relative_density``."""
        rho = check_relative_density(relative_density, self.name)
        rho0 = check_relative_density(fill_density, self.name)
        return np.log((1.0 - rho0) / (1.0 - rho)) / self.heckel_coefficient

    def closed_die_density(self, axial_pressure, fill_density):
        """Inverse Heckel: density reached in a closed die under ``axial_pressure`` [Pa]."""
        rho0 = check_relative_density(fill_density, self.name)
        return 1.0 - (1.0 - rho0) * np.exp(
            -self.heckel_coefficient * np.asarray(axial_pressure, dtype=float)
        )

    def compaction_tangent(self, relative_density, temperature=None) -> CompactionTangent:
        """Heckel tangent ``G_t = M (1 - k0)/2``, ``K_t = M (1 + 2 k0)/3`` [Pa] with
        ``M = rho / (k_H (1 - rho))``, at relative density [1]."""
        rho = check_relative_density(relative_density, self.name)
        k0 = self.lateral_stress_ratio
        M = rho / (self.heckel_coefficient * (1.0 - rho))
        return CompactionTangent(
            shear_modulus=M * (1.0 - k0) / 2.0, bulk_modulus=M * (1.0 + 2.0 * k0) / 3.0
        )

    def attrs(self) -> dict:
        """The law's parameters as netCDF attributes (units in the names)."""
        return {
            "material_point": self.name,
            "eta0_ref_Pa_s": self.eta0_ref,
            "T_ref_K": self.T_ref,
            "arrhenius": int(self.arrhenius),
            "particle_radius_m": self.particle_radius,
            "heckel_coefficient_per_Pa": self.heckel_coefficient,
            "lateral_stress_ratio": self.lateral_stress_ratio,
            "surface_energy_J_m2": self.material.surface_energy,
            "dH_gb_J_mol": self.material.dH_gb,
        }


OLEVSKY_KEYS = tuple(f.name for f in fields(OlevskyMaterial) if f.name not in ("material", "name"))
"""The parameters of :class:`OlevskyMaterial` a workflow file may set (``[homogenization]``)."""


def olevsky_from_params(
    params: dict | None = None, material: dict | None = None
) -> OlevskyMaterial:
    """An :class:`OlevskyMaterial` from plain parameters.

    Parameters
    ----------
    params : dict, optional
        Values of :data:`OLEVSKY_KEYS` (other keys are ignored), in the units of the fields.
    material : dict, optional
        ``preset`` (default ``"NiAl"``) and overrides of ``dem.material.get_material``.

    Returns
    -------
    OlevskyMaterial
    """
    m = dict(material or {})
    kw = {k: v for k, v in (params or {}).items() if k in OLEVSKY_KEYS}
    return OlevskyMaterial(material=get_material(m.pop("preset", "NiAl"), **m), **kw)


def _var(dims, data, units, long_name):
    return (dims, data, {"units": units, "long_name": long_name})


def olevsky_closed_die(
    schedule=None,
    olevsky: dict | None = None,
    material: dict | None = None,
    fill_density: float = 0.60,
    n_output: int = 40,
    rtol: float = 1e-8,
) -> xr.Dataset:
    """Relative density of a frictionless closed die through a schedule with the Olevsky law.

    Loading stage (named ``loading``): the Heckel closed-die curve
    ``rho = 1 - (1 - rho_fill) exp(-k_H p)``; every other stage ``d rho/dt = -rho e_dot`` with
    ``e_dot = -(p + sigma_s) / (4/3 G + K)`` (``LinearViscous.closed_die_strain_rate``),
    integrated with ``scipy.integrate.solve_ivp`` (LSODA, absolute tolerance 1e-12).

    Parameters
    ----------
    schedule : dem.schedule.ProcessSchedule, optional
        The process schedule (default: ``ProcessSchedule.hot_pressing()``, SPEC 6 at 30 MPa).
    olevsky, material : dict, optional
        The law's parameters, as :func:`olevsky_from_params`.
    fill_density : float
        Relative density of the fill [1].
    n_output : int
        Records per stage.
    rtol : float
        Relative tolerance of the ODE solver.

    Returns
    -------
    xarray.Dataset
        ``relative_density`` [1], ``temperature`` [K], ``pressure`` [Pa], ``stage`` on ``time``
        [s]; attrs ``scene``, ``pressure`` (the schedule's first stage end pressure [Pa]),
        ``fill_density``, ``stage_names``, ``stage_boundaries`` and the law's attrs.
    """
    # scipy.integrate (about 0.3 s) only for this history: this module is imported at every start
    # of the command, which most runs never call
    from scipy.integrate import solve_ivp

    if schedule is None:
        schedule = ProcessSchedule.hot_pressing()
    sched = schedule
    mat = olevsky_from_params(olevsky, material)
    b = sched.boundaries
    t_all, rho_all, stage_all = [], [], []
    rho = float(fill_density)
    for k, st in enumerate(sched.stages):
        tt = np.linspace(b[k], b[k + 1], int(n_output) + 1)
        if k > 0:
            tt = tt[1:]
        if st.name == "loading":
            r = mat.closed_die_density(sched.pressure(tt), fill_density)
        else:

            def f(t, y):
                y = np.clip(y, 1e-6, 1 - 1e-9)
                e = mat.viscous_coefficients(y, sched.temperature(t)).closed_die_strain_rate(
                    sched.pressure(t)
                )
                return -y * e

            sol = solve_ivp(
                f, (b[k], b[k + 1]), [rho], method="LSODA", t_eval=tt, rtol=rtol, atol=1e-12
            )
            if not sol.success:  # pragma: no cover - a stiff failure is a bug to see
                raise RuntimeError(f"olevsky_closed_die: stage {st.name}: {sol.message}")
            r = sol.y[0]
        rho = float(r[-1])
        t_all.append(tt)
        rho_all.append(r)
        stage_all += [st.name] * len(tt)
    t = np.concatenate(t_all)
    ds = xr.Dataset(
        {
            "relative_density": _var(
                ("time",), np.concatenate(rho_all), "1", "relative density (closed die)"
            ),
            "temperature": _var(("time",), sched.temperature(t), "K", "prescribed temperature"),
            "pressure": _var(("time",), sched.pressure(t), "Pa", "prescribed axial pressure"),
            "stage": ("time", np.array(stage_all), {"long_name": "process stage"}),
        },
        coords={"time": _var(("time",), t, "s", "process time")},
    )
    ds.attrs.update(
        {
            "scene": "olevsky_closed_die",
            "pressure": float(sched.stages[0].p_end),
            "fill_density": float(fill_density),
            "stage_names": " ".join(sched.names),
            "stage_boundaries": " ".join(f"{x:.17g}" for x in sched.boundaries),
            **{k: (int(v) if isinstance(v, bool) else v) for k, v in mat.attrs().items()},
        }
    )
    return ds


def olevsky_table(
    olevsky: dict | None = None,
    material: dict | None = None,
    fill_density: float = 0.60,
    relative_density=None,
    temperature=None,
) -> xr.Dataset:
    """The Olevsky law as a constitutive table in the layout of the identified ones.

    Parameters
    ----------
    olevsky, material : dict, optional
        The law's parameters, as :func:`olevsky_from_params`.
    fill_density : float
        Fill density the compaction curve starts from [1].
    relative_density : array_like, optional
        Density grid [1] (default 50 points over 0.5 .. 0.99).
    temperature : array_like, optional
        Temperature grid [K] (default 800, 1000, 1200, 1400 degC).

    Returns
    -------
    xarray.Dataset
        Coords ``relative_density`` [1] and ``temperature`` [K]; ``sintering_stress`` [Pa],
        ``bulk_viscosity`` and ``shear_viscosity`` [Pa s] on both; on ``relative_density`` the
        compaction curve ``compaction_axial_stress`` [Pa] (the closed-die axial stress reaching
        each density from ``fill_density``, Heckel; 0 at or below the fill) and
        ``lateral_stress_ratio`` [1].
    """
    m = olevsky_from_params(olevsky, material)
    rho = (
        np.linspace(0.5, 0.99, 50)
        if relative_density is None
        else np.asarray(relative_density, float)
    )
    T = (
        np.array([1073.15, 1273.15, 1473.15, 1673.15])
        if temperature is None
        else np.asarray(temperature, float)
    )
    R, TT = np.meshgrid(rho, T, indexing="ij")
    c = m.viscous_coefficients(R, TT)
    sig_c = np.where(
        rho > fill_density,
        m.closed_die_axial_stress(np.maximum(rho, fill_density + 1e-12), fill_density),
        0.0,
    )
    a = lambda u, n: {"units": u, "long_name": n}  # noqa: E731
    ds = xr.Dataset(
        {
            "sintering_stress": (
                ("relative_density", "temperature"),
                np.asarray(c.sintering_stress) * np.ones_like(R),
                a("Pa", "sintering stress sigma_s"),
            ),
            "bulk_viscosity": (
                ("relative_density", "temperature"),
                np.asarray(c.bulk_viscosity),
                a("Pa s", "bulk viscosity K"),
            ),
            "shear_viscosity": (
                ("relative_density", "temperature"),
                np.asarray(c.shear_viscosity),
                a("Pa s", "shear viscosity G"),
            ),
            "compaction_axial_stress": (
                ("relative_density",),
                sig_c,
                a("Pa", "closed-die axial stress of the loading stage"),
            ),
            "lateral_stress_ratio": (
                ("relative_density",),
                np.full(rho.shape, m.lateral_stress_ratio),
                a("1", "closed-die lateral stress ratio sigma_rr / sigma_zz"),
            ),
        },
        coords={
            "relative_density": ("relative_density", rho, a("1", "relative density")),
            "temperature": ("temperature", T, a("K", "temperature")),
        },
    )
    ds.attrs.update(
        {
            "source": "closed-form Olevsky law (homogenization.olevsky)",
            "fill_density": fill_density,
            **{k: (int(v) if isinstance(v, bool) else v) for k, v in m.attrs().items()},
        }
    )
    return ds
