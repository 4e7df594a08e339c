"""Material presets and derived quantities (SPEC 2; Table 1 of Nosewicz et al. 2017)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

import numpy as np

R_GAS = 8.314462618  # J/(mol K)
K_BOLTZMANN = 1.380649e-23  # J/K
T_ROOM = 293.15  # K, room temperature: the reference temperature T_0 of SPEC 3.2
# K, the paper's sintering temperature (1400 degC): the default of every sintering stage
T_SINTER = 1673.15


@dataclass(frozen=True)
class Material:
    """Powder material parameters in SI units. All fields are validated on construction."""

    name: str = "NiAl"
    density: float = 5910.0  # rho_theo [kg/m^3]
    youngs_modulus: float = 183e9  # E [Pa]
    poisson_ratio: float = 0.318  # nu [-]
    friction: float = 0.02  # mu [-]
    damping_ratio: float = 0.9  # xi [-]
    stiffness_scaling: float = 0.5  # beta (LM) [-]
    thermal_expansion: float = 11.5e-6  # alpha [1/K]
    atomic_volume: float = 1.2e-29  # Omega [m^3]
    D0_gb: float = 2.55e-5  # [m^2/s]
    dH_gb: float = 184e3  # activation enthalpy [J/mol]
    gb_width: float = 0.5e-9  # delta_gb [m]
    surface_energy: float = 1.57  # gamma_s [J/m^2]
    dihedral_angle_deg: float = 145.0  # Psi [deg]
    melting_point: float = 1911.0  # T_m [K]

    def __post_init__(self):
        positive = (
            "density",
            "youngs_modulus",
            "atomic_volume",
            "D0_gb",
            "dH_gb",
            "gb_width",
            "surface_energy",
            "melting_point",
        )
        for k in positive:
            v = getattr(self, k)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"material.{k} must be > 0, got {v!r}")
        nu = self.poisson_ratio
        if not (-1.0 < nu < 0.5):
            raise ValueError(f"material.poisson_ratio must lie in (-1, 0.5), got {nu!r}")
        for k in ("friction", "damping_ratio", "thermal_expansion"):
            v = getattr(self, k)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"material.{k} must be >= 0, got {v!r}")
        if not np.isfinite(self.stiffness_scaling) or self.stiffness_scaling <= 0:
            raise ValueError(
                f"material.stiffness_scaling must be > 0, got {self.stiffness_scaling!r}"
            )
        if not (0.0 < self.dihedral_angle_deg < 180.0):
            raise ValueError(
                f"material.dihedral_angle_deg must lie in (0, 180), got {self.dihedral_angle_deg!r}"
            )

    # -- derived ------------------------------------------------------------------------------
    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu))."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def E_star(self) -> float:
        """Effective modulus of two equal particles, 1/E* = 2 (1 - nu^2)/E (Eq. 6)."""
        return self.youngs_modulus / (2.0 * (1.0 - self.poisson_ratio**2))

    @property
    def G_star(self) -> float:
        """Mindlin effective shear modulus of two equal particles, 1/G* = 2 (2 - nu)/G."""
        return self.shear_modulus / (2.0 * (2.0 - self.poisson_ratio))

    @property
    def E_star_wall(self) -> float:
        """Particle against a rigid wall: 1/E* = (1 - nu^2)/E."""
        return self.youngs_modulus / (1.0 - self.poisson_ratio**2)

    @property
    def G_star_wall(self) -> float:
        """Particle against a rigid wall: 1/G* = (2 - nu)/G."""
        return self.shear_modulus / (2.0 - self.poisson_ratio)

    @property
    def T_switch(self) -> float:
        """Kelvin-Voigt -> Maxwell switch temperature 0.5 T_m."""
        return 0.5 * self.melting_point

    @property
    def dihedral_angle(self) -> float:
        return np.deg2rad(self.dihedral_angle_deg)

    def D_gb(self, T):
        """Grain-boundary diffusion coefficient D0 exp(-dH/(R T)) (Eq. 16) [m^2/s]."""
        return self.D0_gb * np.exp(-self.dH_gb / (R_GAS * np.asarray(T, dtype=float)))

    def D_eff(self, T):
        """Effective GB diffusion coefficient D_gb delta Omega / (k_B T) (Eq. 15) [m^5/(J s)]."""
        T = np.asarray(T, dtype=float)
        return self.D_gb(T) * self.gb_width * self.atomic_volume / (K_BOLTZMANN * T)

    def theoretical_density(self, T=T_ROOM):
        """rho_theo(T) = rho_theo / (1 + alpha (T - T_0))^3 (SPEC 7)."""
        return (
            self.density
            / (1.0 + self.thermal_expansion * (np.asarray(T, dtype=float) - T_ROOM)) ** 3
        )

    def with_overrides(self, **kw) -> "Material":
        names = {f.name for f in fields(self)}
        for k in kw:
            if k not in names:
                raise KeyError(f"unknown material key {k!r}; known: {sorted(names)}")
        return replace(self, **kw)

    def as_attrs(self) -> dict:
        return {f"material_{k}": v for k, v in asdict(self).items()}


PRESETS = {"NiAl": Material()}


def get_material(preset: str = "NiAl", **overrides) -> Material:
    """A preset with optional overrides; unknown presets or keys raise with the offending name."""
    if preset not in PRESETS:
        raise KeyError(f"unknown material preset {preset!r}; known: {sorted(PRESETS)}")
    return PRESETS[preset].with_overrides(**overrides)
