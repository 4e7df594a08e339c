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
Default ``eta0_ref = 2.0e10 Pa s`` at ``T_ref = 1673.15 K`` (1400 degC). It is *not* fitted to
the DEM (whose tables do not exist yet); it is chosen so that the SPEC 6 protocol at 30 MPa in a
frictionless closed die takes a 0.60 fill to 0.979 at the end of the hold (Table 2: 0.992); the
same value gives 0.788 at 5 MPa (Table 2: 0.922): one constant cannot match both pressures. For comparison, Coble grain-boundary creep of dense NiAl with 15 um
grains (``eta = pi d^3 / (444 D_eff)``) gives about 2e12 Pa s at 1400 degC: the porous compact
with young necks is softer than that, as the DEM contact law (``eta = pi a^4/(8 D_eff)``) says.
Set ``arrhenius=False`` for a temperature-independent ``eta0 = eta0_ref``.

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

from dataclasses import dataclass, field

import numpy as np

from dem.material import R_GAS, T_SINTER, Material, get_material

from .material_point import (
    CompactionTangent,
    LinearViscous,
    MaterialPointBase,
    check_relative_density,
    check_temperature,
)

__all__ = ["OlevskyMaterial"]


@dataclass(frozen=True)
class OlevskyMaterial(MaterialPointBase):
    """Olevsky viscous law plus Heckel compaction; see the module docstring for every formula."""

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
        rho = check_relative_density(relative_density, self.name)
        return self.eta0(temperature) * rho**2

    def bulk_viscosity(self, relative_density, temperature):
        rho = check_relative_density(relative_density, self.name)
        return (4.0 / 3.0) * self.eta0(temperature) * rho**3 / (1.0 - rho)

    def sintering_stress(self, relative_density, temperature=None):
        rho = check_relative_density(relative_density, self.name)
        return 3.0 * self.material.surface_energy / self.particle_radius * rho**2

    def viscous_coefficients(self, relative_density, temperature) -> LinearViscous:
        rho = check_relative_density(relative_density, self.name)
        eta = self.eta0(temperature)
        return LinearViscous(
            shear_viscosity=eta * rho**2,
            bulk_viscosity=(4.0 / 3.0) * eta * rho**3 / (1.0 - rho),
            sintering_stress=3.0 * self.material.surface_energy / self.particle_radius * rho**2 + 0.0 * eta,
        )

    # -- compaction (loading) -------------------------------------------------------------------
    def closed_die_axial_stress(self, relative_density, fill_density):
        """Heckel: |sigma_zz| [Pa] that compacts a ``fill_density`` powder to ``relative_density``."""
        rho = check_relative_density(relative_density, self.name)
        rho0 = check_relative_density(fill_density, self.name)
        return np.log((1.0 - rho0) / (1.0 - rho)) / self.heckel_coefficient

    def closed_die_density(self, axial_pressure, fill_density):
        """Inverse Heckel: density reached in a closed die under ``axial_pressure`` [Pa]."""
        rho0 = check_relative_density(fill_density, self.name)
        return 1.0 - (1.0 - rho0) * np.exp(-self.heckel_coefficient * np.asarray(axial_pressure, dtype=float))

    def compaction_tangent(self, relative_density, temperature=None) -> CompactionTangent:
        rho = check_relative_density(relative_density, self.name)
        k0 = self.lateral_stress_ratio
        M = rho / (self.heckel_coefficient * (1.0 - rho))
        return CompactionTangent(shear_modulus=M * (1.0 - k0) / 2.0, bulk_modulus=M * (1.0 + 2.0 * k0) / 3.0)

    def attrs(self) -> dict:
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
