"""The material-point interface between the continuum (FE) and the microscale (SPEC 8).

One protocol, several backings: the closed-form Olevsky model
(:class:`homogenization.olevsky.OlevskyMaterial`), later a table identified from RVE runs and a
live DEM RVE (FE^2). The FE die model (``fem``) talks to a material only through this module.

Conventions (SPEC 1): SI units; stress tension positive; ``strain_rate`` is the symmetric rate of
deformation ``D`` with ``tr D = e_dot < 0`` when densifying. Every array argument is vectorised
over leading "point" axes ``(...)`` (e.g. ``(n_elements, n_quadrature_points)``); tensors carry
two trailing axes ``(..., 3, 3)``. For the axisymmetric FE model the tensor components are
ordered ``(r, z, theta)``; the laws here are isotropic, so any orthonormal ordering works.

Two regimes, chosen by the caller (the FE model maps process stages to regimes):

``"viscous"`` (heating, sintering hold, cooling, unloading)
    Linear viscous sintering law ``sigma = 2 G D' + K e_dot I + sigma_s I`` with shear viscosity
    ``G``, bulk viscosity ``K`` and sintering stress ``sigma_s`` (all > 0), functions of relative
    density and temperature (:meth:`MaterialPoint.viscous_coefficients`). Stress depends on the
    current rate only; no history.

``"compaction"`` (room-temperature loading)
    A rate-independent response in incremental (hypoelastic) form
    ``d sigma = 2 G_t d eps' + K_t d eps_v I`` with tangent moduli ``G_t``, ``K_t`` [Pa]
    (:meth:`MaterialPoint.compaction_tangent`). The stress is part of the state. A backing
    defines the tangent from its closed-die compaction curve (axial stress and lateral stress
    ratio against density, SPEC 8 "loading stage"): with the constrained modulus
    ``M = rho d|sigma_zz|/d rho`` and lateral ratio ``k0 = sigma_rr/sigma_zz`` (constant),
    ``K_t = M (1 + 2 k0)/3`` and ``G_t = M (1 - k0)/2`` reproduce that curve exactly in a closed
    die. This is a nonlinear-elastic description of monotonic compaction: it is path-correct only
    for monotonic loading and does not model unloading (plastic set); the FE model therefore uses
    it for the loading stage only.

In both regimes the density follows mass conservation, ``rho_new = rho exp(-tr(D) dt)``
(SPEC 8: ``rho_dot = -rho e_dot``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from multisinter.dem.schedule import (
    ProcessSchedule,
)  # re-export: the FE model takes its schedule from here

__all__ = [
    "ProcessSchedule",
    "VISCOUS",
    "COMPACTION",
    "REGIMES",
    "MaterialState",
    "LinearViscous",
    "CompactionTangent",
    "MaterialPoint",
    "MaterialPointBase",
    "check_relative_density",
    "check_temperature",
    "deviator",
    "trace",
]

VISCOUS = "viscous"
COMPACTION = "compaction"
REGIMES = (VISCOUS, COMPACTION)

_I3 = np.eye(3)


def trace(A):
    """Trace over the two trailing axes of ``(..., 3, 3)``."""
    return np.trace(A, axis1=-2, axis2=-1)


def deviator(A):
    """Deviatoric part ``A - tr(A)/3 I`` of ``(..., 3, 3)``."""
    return A - trace(A)[..., None, None] / 3.0 * _I3


def check_relative_density(rho, who: str = "material point"):
    """Return ``rho`` as a float array; raise ``ValueError`` unless 0 < rho < 1 and finite."""
    rho = np.asarray(rho, dtype=float)
    bad = ~np.isfinite(rho) | (rho <= 0.0) | (rho >= 1.0)
    if np.any(bad):
        idx = np.argwhere(bad)[0] if rho.ndim else ()
        val = rho[tuple(idx)] if rho.ndim else float(rho)
        raise ValueError(
            f"{who}: relative_density must lie in (0, 1) (exclusive: a dense body has no sintering "
            f"law), got {val!r} at index {tuple(int(i) for i in idx)} ({int(bad.sum())} bad values)"
        )
    return rho


def check_temperature(T, who: str = "material point"):
    """Return ``T`` as a float array; raise ``ValueError`` unless finite and > 0 K."""
    T = np.asarray(T, dtype=float)
    bad = ~np.isfinite(T) | (T <= 0.0)
    if np.any(bad):
        val = T[tuple(np.argwhere(bad)[0])] if T.ndim else float(T)
        raise ValueError(
            f"{who}: temperature must be a finite positive value in kelvin, got {val!r}"
        )
    return T


@dataclass(frozen=True)
class MaterialState:
    """State carried per material point.

    ``relative_density``: shape ``(...)``. ``stress``: ``(..., 3, 3)`` Cauchy stress at the end of
    the last update (state of the rate-independent compaction regime; informative otherwise).
    """

    relative_density: np.ndarray
    stress: np.ndarray | None = None

    @classmethod
    def initial(cls, relative_density) -> "MaterialState":
        rho = np.asarray(relative_density, dtype=float)
        return cls(rho, np.zeros(rho.shape + (3, 3)))


@dataclass(frozen=True)
class LinearViscous:
    """Coefficients of ``sigma = 2 G D' + K tr(D) I + sigma_s I`` (SPEC 8), each shape ``(...)``.

    ``shear_viscosity`` G [Pa s], ``bulk_viscosity`` K [Pa s], ``sintering_stress`` sigma_s [Pa].
    These are also the FE tangent: d sigma / d D = 2 G (I4 - I(x)I/3) + K I(x)I.
    """

    shear_viscosity: np.ndarray
    bulk_viscosity: np.ndarray
    sintering_stress: np.ndarray

    def stress(self, strain_rate):
        D = np.asarray(strain_rate, dtype=float)
        G = np.asarray(self.shear_viscosity)[..., None, None]
        K = np.asarray(self.bulk_viscosity)[..., None, None]
        s = np.asarray(self.sintering_stress)[..., None, None]
        return 2.0 * G * deviator(D) + (K * trace(D)[..., None, None] + s) * _I3

    def closed_die_strain_rate(self, pressure):
        """Axial strain rate in a frictionless closed die under axial stress ``-pressure``.

        sigma_zz = (4/3 G + K) e_dot + sigma_s = -p  =>  e_dot = -(p + sigma_s) / (4/3 G + K).
        """
        return -(np.asarray(pressure) + self.sintering_stress) / (
            4.0 / 3.0 * self.shear_viscosity + self.bulk_viscosity
        )


@dataclass(frozen=True)
class CompactionTangent:
    """Rate-independent tangent ``d sigma = 2 G_t d eps' + K_t d eps_v I`` [Pa], each ``(...)``."""

    shear_modulus: np.ndarray
    bulk_modulus: np.ndarray

    def stress_increment(self, strain_increment):
        de = np.asarray(strain_increment, dtype=float)
        G = np.asarray(self.shear_modulus)[..., None, None]
        K = np.asarray(self.bulk_modulus)[..., None, None]
        return 2.0 * G * deviator(de) + K * trace(de)[..., None, None] * _I3


@runtime_checkable
class MaterialPoint(Protocol):
    """What an FE code may call. Implementations: Olevsky (closed form), table, live RVE."""

    name: str

    def viscous_coefficients(self, relative_density, temperature) -> LinearViscous:
        """G, K, sigma_s of the viscous regime at the given points."""

    def compaction_tangent(self, relative_density, temperature) -> CompactionTangent:
        """Tangent moduli of the rate-independent compaction regime."""

    def update(
        self, state: MaterialState, temperature, strain_rate, dt: float, regime: str = VISCOUS
    ):
        """Advance one step: returns ``(stress (...,3,3), new MaterialState)``."""

    def attrs(self) -> dict:
        """Provenance attributes (name, parameters) for Datasets."""


class MaterialPointBase:
    """Shared ``update`` for backings that supply coefficients (closed form, tables).

    A live-RVE backing overrides :meth:`update` (and provides the coefficients as a numerical
    tangent). Coefficients are evaluated at the start-of-step density (explicit in the state).
    """

    name = "abstract"

    def viscous_coefficients(
        self, relative_density, temperature
    ) -> LinearViscous:  # pragma: no cover
        raise NotImplementedError

    def compaction_tangent(
        self, relative_density, temperature
    ) -> CompactionTangent:  # pragma: no cover
        raise NotImplementedError

    def attrs(self) -> dict:
        return {"material_point": self.name}

    def update(
        self, state: MaterialState, temperature, strain_rate, dt: float, regime: str = VISCOUS
    ):
        if regime not in REGIMES:
            raise ValueError(f"regime must be one of {REGIMES}, got {regime!r}")
        if not np.isfinite(dt) or dt <= 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        rho = check_relative_density(state.relative_density, self.name)
        D = np.asarray(strain_rate, dtype=float)
        if D.shape[-2:] != (3, 3) or D.shape[:-2] != rho.shape:
            raise ValueError(f"strain_rate must have shape {rho.shape + (3, 3)}, got {D.shape}")
        if regime == VISCOUS:
            stress = self.viscous_coefficients(rho, temperature).stress(D)
        else:
            old = state.stress if state.stress is not None else np.zeros(rho.shape + (3, 3))
            stress = old + self.compaction_tangent(rho, temperature).stress_increment(D * dt)
        rho_new = rho * np.exp(-trace(D) * dt)
        check_relative_density(rho_new, f"{self.name} (density after the step dt={dt!r} s)")
        return stress, MaterialState(rho_new, stress)
