"""The periodic representative volume (RVE) with the full contact physics, as a material (SPEC 5, 7,
8).

An :class:`RVE` is a periodic DEM cell (``dem.Simulation`` with the sintering state machine on)
driven per component of the macroscopic strain rate or stress (:class:`Control`):

- strain-rate control: the cell deforms affinely with the prescribed (mechanical) rate;
- stress control: a PI servo on the velocity gradient (:func:`dem.kernels.cell_servo_update`) holds
  the Love-Weber stress at its target;
- mixed: e.g. closed die (lateral strain rate 0, axial stress ``-p``), free sintering (stress 0).

Time and mass scaling follow SPEC 4: the run chooses the time-scaling factor ``s_t`` after every
chunk so that the inertia number ``I = |D| d sqrt(rho_s s_m / p_ref)`` equals ``inertia_target``
(``p_ref`` the larger of the controlled stress and a sintering-stress scale). Rates and times in
the results are physical (simulated ones divided by ``s_t``); strain rates are mechanical (the
thermal expansion rate ``alpha T_dot / (1 + alpha (T - T_0))`` removed), consistent with the
relative density of SPEC 7, which thermal expansion alone does not change.

Results are ``xarray.Dataset`` s with ``time`` (physical) and the DESIGN names: ``stress``
(time, i, j; averaged over the steps since the previous record), ``strain_rate`` (time, i, j),
``relative_density``, ``temperature``, ``coordination_number``, ``mean_neck_radius``, neck
statistics, energies and the scaling factors in use.

:func:`run_rve_case` is the pure function a sweep calls: one case dict in, one Dataset out,
deterministic for a seed and thread count.
"""

from __future__ import annotations

import functools
import json
import math
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr
from tqdm import tqdm

from multisinter.dem import kernels as K
from multisinter.dem.material import T_ROOM, T_SINTER, Material, get_material
from multisinter.dem.quasistatic import EPS_TANGENTIAL, INTEGRATORS, TOL_NECK, QuasiStatic
from multisinter.dem.recording import Recorder
from multisinter.dem.scenes import VERSION, periodic_packing
from multisinter.dem.simulation import SETTLE_FORCE_RATIO, ContactModel, Simulation
from multisinter.dem.sintering import DEFAULT_CAP, DEFAULT_LAW, KV, S_SWITCHED
from multisinter.dem.time_scaling import TimeScalingController, inertia_number
from multisinter.dem.versions import library_versions

from .library import LIBRARY_DIR, SHIPPED, lookup, packing_inputs, packing_name, write_packing

__all__ = [
    "Control",
    "RVE",
    "CONTROLS",
    "run_rve_case",
    "generate_rve",
    "cached_packing",
    "PACKING_SOURCES",
    "packing_source",
    "compile_sintering_kernels",
    "SettlingError",
    "SETTLE_MAX_STEPS",
    "regenerate_library",
]

# Bound on the steps a packing may take to come to rest (RVE.equilibrate, generate_rve). The
# SPEC 5 powder settles at 0.1 MPa in about 40 000 steps at 250 particles (unbalanced-force ratio
# below 0.01); 300 000 steps are about 20 s of one core at 300 particles.
SETTLE_MAX_STEPS = 300_000

CONTROLS = ("free_sintering", "hydrostatic", "uniaxial", "closed_die", "strain_rate", "compaction")
_AXES = {"x": 0, "y": 1, "z": 2, 0: 0, 1: 1, 2: 2}


def _axis(axis):
    if axis not in _AXES:
        raise ValueError(f"axis must be one of 'x', 'y', 'z' (or 0, 1, 2), got {axis!r}")
    return _AXES[axis]


@dataclass(frozen=True)
class Control:
    """What is prescribed on each component of a periodic cell.

    ``stress_mask`` (3x3 bool, symmetric): True where the stress is prescribed (``stress`` [Pa],
    tension positive), False where the mechanical strain rate is (``strain_rate`` [1/s], physical
    time). Off-diagonal components are strain-rate controlled (zero: the cell does not shear) in
    the presets. ``stress_end``: with a value, the stress target ramps linearly from ``stress``
    to ``stress_end`` over the run's duration (the compaction stage).
    """

    name: str
    stress_mask: np.ndarray
    stress: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    strain_rate: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    stress_end: np.ndarray | None = None

    def __post_init__(self):
        m = np.asarray(self.stress_mask, dtype=bool).reshape(3, 3)
        s = np.asarray(self.stress, dtype=float).reshape(3, 3)
        d = np.asarray(self.strain_rate, dtype=float).reshape(3, 3)
        for key, a in (("stress", s), ("strain_rate", d)):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"control {self.name!r}: {key} contains non-finite values")
            if not np.allclose(a, a.T, rtol=0, atol=1e-12 * max(1.0, np.abs(a).max())):
                raise ValueError(f"control {self.name!r}: {key} must be symmetric")
        if not np.array_equal(m, m.T):
            raise ValueError(f"control {self.name!r}: stress_mask must be symmetric")
        object.__setattr__(self, "stress_mask", m)
        object.__setattr__(self, "stress", np.where(m, s, 0.0))
        object.__setattr__(self, "strain_rate", np.where(m, 0.0, d))
        if self.stress_end is not None:
            e = np.asarray(self.stress_end, dtype=float).reshape(3, 3)
            if not np.all(np.isfinite(e)):
                raise ValueError(f"control {self.name!r}: stress_end contains non-finite values")
            object.__setattr__(self, "stress_end", np.where(m, e, 0.0))

    @property
    def mixed(self) -> bool:
        return bool(self.stress_mask.any())

    def target(self, fraction: float):
        """Stress target at ``fraction`` (0..1) of the run."""
        if self.stress_end is None:
            return self.stress
        return self.stress + (self.stress_end - self.stress) * min(max(fraction, 0.0), 1.0)

    @property
    def stress_scale(self) -> float:
        s = np.abs(self.stress).max()
        if self.stress_end is not None:
            s = max(s, np.abs(self.stress_end).max())
        return float(s)

    # -- presets ------------------------------------------------------------------------------
    @classmethod
    def free_sintering(cls):
        """Stress 0 on the normal components (free sintering, SPEC 8)."""
        return cls("free_sintering", np.eye(3, dtype=bool))

    @classmethod
    def hydrostatic(cls, pressure):
        """Normal stresses ``-pressure``."""
        return cls("hydrostatic", np.eye(3, dtype=bool), -float(pressure) * np.eye(3))

    @classmethod
    def uniaxial(cls, pressure, axis="z"):
        """Axial stress ``-pressure`` along ``axis``, the two lateral normal stresses 0."""
        a = _axis(axis)
        s = np.zeros((3, 3))
        s[a, a] = -float(pressure)
        return cls("uniaxial", np.eye(3, dtype=bool), s)

    @classmethod
    def closed_die(cls, pressure, axis="z", pressure_start=None):
        """Axial stress ``-pressure`` along ``axis``, lateral strain rates 0 (a frictionless die).
        With ``pressure_start`` the axial stress ramps from it to ``pressure`` (compaction)."""
        a = _axis(axis)
        m = np.zeros((3, 3), dtype=bool)
        m[a, a] = True
        s = np.zeros((3, 3))
        if pressure_start is None:
            s[a, a] = -float(pressure)
            return cls("closed_die", m, s)
        s[a, a] = -float(pressure_start)
        e = np.zeros((3, 3))
        e[a, a] = -float(pressure)
        return cls("compaction", m, s, stress_end=e)

    @classmethod
    def rate(cls, strain_rate):
        """Every component strain-rate controlled (3x3 [1/s], symmetric)."""
        return cls("strain_rate", np.zeros((3, 3), dtype=bool), strain_rate=strain_rate)


def generate_rve(
    n_particles=300,
    *,
    seed=0,
    jamming_pressure=0.1e6,
    distribution="normal",
    material=None,
    contact=None,
    insertion_density=0.5,
    generation_inertia=5e-3,
    max_steps=SETTLE_MAX_STEPS,
    progress=False,
    **dist_kw,
):
    """A jammed periodic packing (SPEC 5 size distribution by default): random loose insertion,
    frictionless affine compression to ``insertion_density``, then hydrostatic compression under
    stress control with the full Kelvin-Voigt contact (friction included) to
    ``jamming_pressure`` [Pa] at room temperature, until the stress holds within 2 % and the
    unbalanced-force ratio is below ``SETTLE_FORCE_RATIO`` = 0.01 (:meth:`RVE.equilibrate`, at the
    inertia number
    ``generation_inertia``: only the end state matters), at most ``max_steps`` steps
    (:class:`SettlingError` otherwise). The density is what the packing reaches (about 0.64 for
    the default powder). Returns ``(positions, radii, H)`` with the particles at rest."""
    if distribution == "normal":
        dist_kw = {
            "mean_diameter": 15e-6,
            "std_diameter": 4e-6,
            "min_diameter": 5e-6,
            "max_diameter": 30e-6,
        } | dist_kw
    if not np.isfinite(jamming_pressure) or jamming_pressure <= 0:
        raise ValueError(f"jamming_pressure must be > 0 Pa, got {jamming_pressure!r}")
    material = material or get_material()
    pos, rad, H = periodic_packing(
        int(n_particles),
        material=material,
        seed=seed,
        distribution=distribution,
        solid_fraction=insertion_density,
        progress=progress,
        **dist_kw,
    )
    rve = RVE(pos, rad, H, material, contact, seed=seed, inertia_target=generation_inertia)
    rve.equilibrate(Control.hydrostatic(jamming_pressure), max_steps=max_steps, progress=progress)
    sim = rve.sim
    sim.vel[:] = 0.0
    if sim.omega is not None:
        sim.omega[:] = 0.0
    return sim.pos.copy(), sim.radius0.copy(), sim.H.copy()


class SettlingError(RuntimeError):
    """A packing that did not come to rest within its bounded number of steps."""


@dataclass(frozen=True)
class _ExplicitDrive:
    """What an explicit :meth:`RVE.run` drives the cell with: the reference stress ``p_ref``
    [Pa], the scaled solid density ``rho_s`` [kg/m^3], the target strain rate in simulated time
    ``rate_target`` [1/s], the prescribed mechanical strain rate ``D_phys`` (physical, 3x3 [1/s]),
    the time-scaling controller and whether its factor adapts to the inertia number."""

    p_ref: float
    rho_s: float
    rate_target: float
    D_phys: np.ndarray
    scaling: TimeScalingController
    adaptive: bool


def _recorder() -> Recorder:
    """The variables :meth:`RVE.run` records (one value per record)."""
    ij = ("time", "i", "j")
    rec = Recorder()
    rec.coordinate("t", "time", "s", "physical time")
    rec.variable(
        "stress",
        "stress",
        "Pa",
        "Love-Weber stress (tension positive), mean over the steps since the previous record",
        dims=ij,
        shape=(3, 3),
    )
    rec.variable(
        "err",
        "stress_error",
        "1",
        "largest |mean stress - target| of the controlled components / reference stress",
    )
    rec.derived(
        "mean_stress",
        "Pa",
        "mean stress tr(sigma)/3",
        lambda r: np.trace(np.asarray(r["stress"]).reshape(-1, 3, 3), axis1=1, axis2=2) / 3,
    )
    rec.variable(
        "D",
        "strain_rate",
        "1/s",
        "mechanical strain rate sym(log(H_b H_a^-1))/dt minus the thermal rate, since the previous "
        "record",
        dims=ij,
        shape=(3, 3),
    )
    rec.variable("rho", "relative_density", "1", "relative density sum(m) / (rho_theo(T) V)")
    rec.variable("T", "temperature", "K", "temperature")
    rec.variable("z", "coordination_number", "1", "mean contacts per particle")
    rec.variable("neck", "mean_neck_radius", "m", "mean neck radius of bonded contacts")
    rec.variable("neck_std", "neck_radius_std", "m", "standard deviation of the neck radius")
    rec.variable("bonded", "bonded_contacts", "1", "number of bonded (sintered) contacts")
    rec.variable(
        "ke",
        "kinetic_energy",
        "J",
        "kinetic energy of the fluctuating motion (scaled masses; 0 in implicit runs)",
    )
    rec.variable(
        "eel", "elastic_energy", "J", "elastic energy estimate in contacts (0 in implicit runs)"
    )
    rec.variable("st", "time_scaling", "1", "time scaling factor s_t in use")
    rec.variable("I", "inertia_number", "1", "inertia number of the last chunk")
    rec.variable("H", "cell", "m", "cell matrix (columns: cell vectors)", dims=ij, shape=(3, 3))
    return rec


class RVE:
    """A periodic RVE that carries its state between calls of :meth:`run` (a material point's
    history). Temperature changes expand the cell affinely with the particles.

    Parameters
    ----------
    positions, radii, H : the packing at room temperature (``generate_rve``)
    material, contact : NiAl and Hertz by default (SPEC 2-3)
    inertia_target : the target inertia number of the time scaling (SPEC 4)
    mass_scaling : ``s_m`` on every mass (SPEC 4); the time scaling does the rest
    mass_scaling_mode : ``"uniform"`` (default) or ``"per_particle"``: particle ``i`` gets
        ``s_m m_i max(1, (r_mean / r_i)^2)`` (:func:`dem.simulation.per_particle_mass_factors`), so
        the small particles no longer set the critical step; the inertia number uses the scaled
        density of the assembly, ``rho_s = rho x`` the mass-weighted mean factor
        (``Simulation.mass_density_factor``), so the time scaling holds the same target
    sintering_law, neck_cap : the sintering law and the neck-cap behaviour (SPEC 3.3,
    :mod:`dem.sintering`)
    chunk_steps : steps between control and scaling updates
    servo_band : stress error (as a fraction of the reference stress) that asks for the full rate
    integrator : ``"explicit"`` (default: leap-frog with time and mass scaling, the servo on the
        velocity gradient) or ``"implicit"``: a run at or above the switch temperature throughout
        (the sintering regime) takes the quasi-static implicit steps of
        :class:`dem.quasistatic.QuasiStatic`: physical time, no inertia, no time or mass
        scaling and no servo; the rates of the stress-controlled components are unknowns of each
        step, so the controlled stress is met in every step, not on average. The first run above
        the switch makes the switch with one explicit step (force continuity). Runs that reach
        below the switch temperature (loading, cooling) stay explicit and start from rest. The
        implicit scheme's step size and warm start carry over between runs of this RVE, not through
        :meth:`state` / :meth:`restore` (a restored RVE starts at the first step of
        :class:`dem.quasistatic.QuasiStatic`).
    implicit_tol, implicit_drag : the implicit scheme's step rule (largest relative change of a
        neck area per step) and tangential drag, as ``numerics.implicit_tol`` and
        ``numerics.implicit_drag`` of the die scene
    """

    def __init__(
        self,
        positions,
        radii,
        H,
        material: Material | None = None,
        contact: ContactModel | None = None,
        *,
        inertia_target: float = 1e-3,
        mass_scaling: float = 1.0,
        mass_scaling_mode: str = "uniform",
        safety: float = 0.2,
        sintering_law: str = DEFAULT_LAW,
        neck_cap: str = DEFAULT_CAP,
        chunk_steps: int = 100,
        servo_band: float = 0.05,
        seed=None,
        integrator: str = "explicit",
        implicit_tol: float = TOL_NECK,
        implicit_drag: float = EPS_TANGENTIAL,
    ):
        self.material = material or get_material()
        self.contact = (contact or ContactModel("hertz")).resolved(self.material)
        for key, v in (
            ("inertia_target", inertia_target),
            ("mass_scaling", mass_scaling),
            ("servo_band", servo_band),
        ):
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"RVE: {key} must be > 0, got {v!r}")
        if int(chunk_steps) < 1:
            raise ValueError(f"RVE: chunk_steps must be >= 1, got {chunk_steps!r}")
        if integrator not in INTEGRATORS:
            raise ValueError(f"RVE: integrator must be one of {INTEGRATORS}, got {integrator!r}")
        self.integrator = integrator
        # the implicit scheme's state (step size, warm start) carries over between runs
        self.quasistatic = (
            QuasiStatic(tol_neck=implicit_tol, eps_tangential=implicit_drag)
            if integrator == "implicit"
            else None
        )
        self._implicit_last = False  # the last run was implicit
        self.sim = Simulation(
            positions,
            radii,
            self.material,
            self.contact,
            H=H,
            periodic=[True] * 3,
            mass_scaling=mass_scaling,
            mass_scaling_mode=mass_scaling_mode,
            safety=safety,
        )
        self.sim.enable_sintering(time_scaling=1.0, law=sintering_law, cap=neck_cap)
        self.inertia_target = float(inertia_target)
        self.mass_scaling = float(mass_scaling)
        self.mass_scaling_mode = mass_scaling_mode
        self.chunk_steps = int(chunk_steps)
        self.servo_band = float(servo_band)
        self.sintering_law, self.neck_cap, self.seed = sintering_law, neck_cap, seed
        self.time = 0.0  # physical time [s]
        self.s_t = None  # time scaling in use (None: not yet chosen)
        self.m_solid = float(np.sum(self.material.density * 4 / 3 * np.pi * self.sim.radius0**3))
        self.d_mean = float(2 * np.mean(self.sim.radius0))
        g = self.material.surface_energy
        # sintering-stress scale 3 gamma_s / r (1 - rho)^2 at the start (Olevsky's form, SPEC 8)
        self.sigma_ref = 3 * g / (0.5 * self.d_mean) * (1 - self.relative_density) ** 2
        self.sim.set_cell_stress_control(
            np.zeros((3, 3), dtype=bool), np.zeros((3, 3)), band=1.0, rate_max=1.0
        )
        self.sim.run(1)

    @classmethod
    def generate(
        cls,
        n_particles=300,
        *,
        seed=0,
        jamming_pressure=0.1e6,
        distribution="normal",
        material=None,
        contact=None,
        progress=False,
        packing_kw=None,
        **kw,
    ):
        """A new RVE on a packing from :func:`generate_rve`."""
        pos, rad, H = generate_rve(
            n_particles,
            seed=seed,
            jamming_pressure=jamming_pressure,
            distribution=distribution,
            material=material,
            contact=contact,
            progress=progress,
            **(packing_kw or {}),
        )
        return cls(pos, rad, H, material, contact, seed=seed, **kw)

    # -- state ------------------------------------------------------------------------------
    @property
    def temperature(self) -> float:
        return self.sim.temperature()

    @property
    def relative_density(self) -> float:
        T = self.sim.temperature()
        return self.m_solid / (float(self.material.theoretical_density(T)) * self.sim.cell_volume())

    def set_temperature(self, T):
        """Jump to temperature ``T`` [K]: radii and cell expand together (free thermal expansion,
        nothing loaded by it)."""
        T = float(T)
        if not np.isfinite(T) or T <= 0:
            raise ValueError(
                f"RVE: temperature must be a finite positive value in kelvin, got {T!r}"
            )
        if T >= self.material.melting_point:
            raise ValueError(
                f"RVE: temperature {T} K is at or above the melting point "
                f"{self.material.melting_point} K"
            )
        sim = self.sim
        a = self.material.thermal_expansion
        f = (1 + a * (T - T_ROOM)) / (1 + a * (sim.temperature() - T_ROOM))
        if f != 1.0:
            sim.pos *= f
            sim.H *= f
            sim.pos_ref *= f
            sim.H_ref *= f
        sim.set_temperature(T)

    def state(self) -> xr.Dataset:
        """The full state (checkpoint): restore with :meth:`restore`."""
        return self.sim.checkpoint_dataset(
            {"rve_time": self.time, "rve_s_t": -1.0 if self.s_t is None else self.s_t}
        )

    def restore(self, ds: xr.Dataset):
        extra = self.sim.restore_checkpoint(ds)
        self.time = float(extra["rve_time"])
        self.s_t = None if float(extra["rve_s_t"]) < 0 else float(extra["rve_s_t"])

    # -- running ----------------------------------------------------------------------------
    def _reference_stress(self, control: Control):
        return max(control.stress_scale, self.sigma_ref)

    def equilibrate(
        self,
        control: Control,
        *,
        rtol=0.02,
        force_ratio=SETTLE_FORCE_RATIO,
        calm_chunks=5,
        max_steps=SETTLE_MAX_STEPS,
        progress=False,
    ):
        """Run a constant stress ``control`` at the present temperature until, for ``calm_chunks``
        chunks in a row, every controlled stress is within ``rtol`` of its target (relative to the
        largest target) and the assembly is at rest: the unbalanced-force ratio
        (:meth:`dem.simulation.Simulation.unbalanced_force_ratio`, mean net force on the loaded
        particles over the mean contact force) is below ``force_ratio``. Rattlers (particles
        without contacts, which keep their kinetic energy and spin) do not enter that measure, so
        they cannot keep a packing from settling. Used to make packings (rate-independent contacts:
        the physical time is not advanced).

        A run that has not settled after ``max_steps`` steps (default :data:`SETTLE_MAX_STEPS`; the
        check runs every ``chunk_steps``, so at most ``max_steps + chunk_steps`` steps) raises
        :class:`SettlingError` with the stress error and the force ratio reached."""
        if not control.mixed or control.stress_end is not None:
            raise ValueError("RVE.equilibrate needs a constant stress control")
        if np.any(control.strain_rate != 0.0):
            raise ValueError("RVE.equilibrate: the strain-rate-controlled components must be 0")
        if isinstance(max_steps, bool) or int(max_steps) != max_steps or max_steps < 1:
            raise ValueError(
                f"RVE.equilibrate: max_steps must be a whole number >= 1, got {max_steps!r}"
            )
        sim = self.sim
        p_ref = self._reference_stress(control)
        rho_s = (
            self.material.density * self.sim.mass_density_factor
        )  # scaled density (uniform: rho s_m)
        rate_target = self.inertia_target / self.d_mean * math.sqrt(p_ref / rho_s)
        sim.set_velocity_gradient(np.where(control.stress_mask, sim.L, 0.0))
        sim.set_cell_stress_control(
            control.stress_mask,
            control.stress,
            band=self.servo_band * p_ref,
            rate_max=3.0 * rate_target,
            reset=True,
        )
        scale = max(np.abs(control.stress).max(), 1e-300)
        calm = 0
        steps0 = sim.step
        sim.cservo[K.CS_SUM : K.CS_NSUM + 1] = 0.0
        err = ufr = math.nan
        while calm < calm_chunks:
            if sim.step - steps0 >= max_steps:
                raise SettlingError(
                    f"RVE.equilibrate ({control.name}): not settled within {int(max_steps)} steps: "
                    "stress error "
                    f"{err:.3g} of the target (needs < {rtol:g}), unbalanced-force ratio {ufr:.3g} "
                    "(needs < "
                    f"{force_ratio:g}); stress {np.diag(sim.cell_stress)} Pa, target "
                    f"{np.diag(control.stress)} Pa"
                )
            sim.run(self.chunk_steps)
            err = (
                np.abs(
                    np.where(control.stress_mask, sim.mean_cell_stress() - control.stress, 0.0)
                ).max()
                / scale
            )
            ufr = sim.unbalanced_force_ratio()
            ok = err < rtol and ufr < force_ratio  # nan (no loaded contact) is not at rest
            calm = calm + 1 if ok else 0
        sim.set_velocity_gradient(np.zeros((3, 3)))
        return self

    def run(
        self,
        control: Control,
        *,
        duration: float | None = None,
        final_density: float | None = None,
        temperature_rate: float = 0.0,
        n_output: int = 40,
        max_steps: int = 5_000_000,
        max_strain: float = 0.25,
        progress: bool = False,
    ) -> xr.Dataset:
        """Drive the RVE under ``control`` for ``duration`` [s of physical time] or until the
        relative
        density reaches ``final_density`` (whichever comes first; at least one is needed).
        ``temperature_rate`` [K/s] changes the temperature during the run (radii expand; the
        thermal strain rate is added to the strain-rate-controlled components). Records
        ``n_output`` states, evenly spaced in time (or in density when only ``final_density`` is
        given). The run also ends, with a last record and ``attrs["stopped"] = "max_strain"``, when
        a
        principal logarithmic strain of the cell since the start exceeds ``max_strain`` (a
        shape-changing control such as uniaxial stress would otherwise shear the cell below the
        width the neighbour search needs). Raises ``RuntimeError`` if ``max_steps`` run out
        first."""
        rho0 = self._check_run(control, duration, final_density, n_output, temperature_rate)
        sim, mat = self.sim, self.material
        p_ref = self._reference_stress(control)
        rho_s = mat.density * sim.mass_density_factor  # scaled density (uniform: rho s_m)
        rate_target = (
            self.inertia_target / self.d_mean * math.sqrt(p_ref / rho_s)
        )  # simulated [1/s]
        D_phys = np.asarray(control.strain_rate)
        nD = float(np.linalg.norm(D_phys))
        if not control.mixed and nD == 0.0 and temperature_rate == 0.0:
            raise ValueError(
                "RVE.run: a strain-rate control with zero rate and no stress control does nothing"
            )
        kv_only = self.temperature < self.material.T_switch and (
            temperature_rate == 0.0
            or self.temperature + temperature_rate * duration < self.material.T_switch
        )
        T_low = (
            self.temperature
            if duration is None
            else min(self.temperature, self.temperature + temperature_rate * duration)
        )
        if self.integrator == "implicit" and T_low >= self.material.T_switch:
            return self._run_implicit(
                control,
                duration=duration,
                final_density=final_density,
                temperature_rate=temperature_rate,
                n_output=n_output,
                max_steps=max_steps,
                max_strain=max_strain,
                progress=progress,
            )
        if self._implicit_last:
            sim.vel[:] = (
                # the explicit scheme takes over from rest (the implicit velocities are physical)
                0.0
            )
            self._implicit_last = False
        scaling, adaptive = self._start_explicit(control, kv_only, duration, p_ref, rate_target, nD)
        drive = _ExplicitDrive(p_ref, rho_s, rate_target, D_phys, scaling, adaptive)
        return self._run_explicit(
            control,
            drive,
            rho0,
            duration=duration,
            final_density=final_density,
            temperature_rate=temperature_rate,
            n_output=n_output,
            max_steps=max_steps,
            max_strain=max_strain,
            progress=progress,
        )

    def _check_run(self, control, duration, final_density, n_output, temperature_rate) -> float:
        """The arguments of :meth:`run` checked (an error names the offending one); returns the
        relative density at the start."""
        if not isinstance(control, Control):
            raise TypeError(
                f"control must be a homogenization.rve.Control, got {type(control).__name__}"
            )
        if duration is None and final_density is None:
            raise ValueError("RVE.run needs a duration or a final_density")
        if duration is not None and (not np.isfinite(duration) or duration <= 0):
            raise ValueError(f"RVE.run: duration must be > 0 s, got {duration!r}")
        if duration is not None and duration <= 1e-12 * max(abs(self.time), 1e-300):
            raise ValueError(
                f"RVE.run: duration {duration!r} s is below the resolution of the RVE's clock "
                f"(t = {self.time!r} s)"
            )
        rho0 = self.relative_density
        if final_density is not None:
            if not (np.isfinite(final_density) and rho0 < final_density < 1.0):
                raise ValueError(
                    f"RVE.run: final_density must lie in ({rho0:.4f} (now), 1), got "
                    f"{final_density!r}"
                )
        if int(n_output) < 1:
            raise ValueError(f"RVE.run: n_output must be >= 1, got {n_output!r}")
        if not np.isfinite(temperature_rate):
            raise ValueError(f"RVE.run: temperature_rate must be finite, got {temperature_rate!r}")
        if temperature_rate != 0.0 and duration is None:
            raise ValueError("RVE.run: a temperature_rate needs a duration")
        if duration is not None and temperature_rate != 0.0:
            T_end = self.temperature + temperature_rate * duration
            if T_end >= self.material.melting_point or T_end <= 0:
                raise ValueError(f"RVE.run: the temperature would reach {T_end:.1f} K")
        return rho0

    def _start_explicit(self, control, kv_only, duration, p_ref, rate_target, nD):
        """The explicit run's first time-scaling factor (``self.s_t``) and stress servo; returns
        the time-scaling controller and whether the factor adapts to the inertia number."""
        if kv_only:
            # rate-independent contacts: the time scaling only maps the run onto the physical time;
            # it is fixed: the exact factor for pure rate control, else such that a strain of 5 %
            # over the run has the target inertia number
            if duration is None:
                raise ValueError("RVE.run below the switch temperature needs a duration")
            self.s_t = (
                rate_target / nD
                if (not control.mixed and nD > 0)
                else duration * rate_target / 0.05
            )
        elif not control.mixed and nD > 0:
            self.s_t = rate_target / nD  # pure rate control: the exact factor
        else:
            # stress or mixed control: start low (the contacts are then stiff in simulated time, so
            # the servo reaches its target within a small strain) and let the factor grow by at
            # most 2 per chunk towards the target inertia number
            self.s_t = 1.0 if self.s_t is None else 0.01 * self.s_t
        self.sim.set_cell_stress_control(
            control.stress_mask,
            control.target(0.0),
            band=self.servo_band * p_ref,
            rate_max=3.0 * rate_target,
            reset=True,
        )
        # stress and mixed controls adapt the factor: s_c I_target / I of the last chunk, 0.5x..2x
        # about that chunk's factor s_c; a pure rate control and a run below the switch keep theirs
        adaptive = not kv_only and (control.mixed or nD == 0)
        scaling = TimeScalingController(
            self.s_t, self.inertia_target, self.chunk_steps, about_chunk=True
        )
        return scaling, adaptive

    def _run_explicit(
        self,
        control,
        drive,
        rho0,
        *,
        duration,
        final_density,
        temperature_rate,
        n_output,
        max_steps,
        max_strain,
        progress,
    ):
        """The chunk loop of :meth:`run` with the explicit scheme (``drive``: its time scaling and
        stress servo as :meth:`_start_explicit` set them up): a record whenever the next mark (of
        time, or of density) is reached, the stress and target averaged over the steps since the
        previous record."""
        sim = self.sim
        p_ref = drive.p_ref
        t0 = self.time
        t_end = None if duration is None else t0 + duration
        if t_end is not None:
            marks = np.linspace(t0, t_end, int(n_output) + 1)[1:]
        else:
            marks = np.linspace(rho0, final_density, int(n_output) + 1)[1:]
        rec = _recorder()
        bar = tqdm(total=len(marks), desc=f"RVE {control.name}", disable=not progress, leave=False)
        S_acc = np.zeros((3, 3))
        tgt_acc = np.zeros((3, 3))
        n_acc = 0
        H_rec = sim.H.copy()
        t_rec = self.time
        T_rec = self.temperature
        steps0 = sim.step
        wall0 = _time.perf_counter()
        k_mark = 0
        H_start = sim.H.copy()
        stopped = "end"
        sim.cservo[K.CS_SUM : K.CS_NSUM + 1] = 0.0  # a fresh stress average
        while k_mark < len(marks):
            if sim.step - steps0 > max_steps:
                bar.close()
                raise RuntimeError(
                    f"RVE.run ({control.name}): {max_steps} steps used before the end "
                    f"(t = {self.time:.4g} s, relative density {self.relative_density:.4f}); "
                    f"raise max_steps or the inertia target"
                )
            # the chunk; with a duration it lands exactly on the next record at a smaller factor
            horizon = None if t_end is None else min(marks[k_mark], t_end) - self.time
            frac = 0.0 if t_end is None else (self.time - t0) / duration
            n, s_t, I = self._explicit_chunk(control, drive, temperature_rate, horizon, frac)
            S_acc += sim.mean_cell_stress(clear=True) * n
            tgt_acc += control.target(frac) * n
            n_acc += n
            rho = self.relative_density
            reached = (
                (self.time >= marks[k_mark] * (1 - 1e-12))
                if t_end is not None
                else (rho >= marks[k_mark])
            )
            if t_end is not None and final_density is not None and rho >= final_density:
                reached, marks = True, marks[: k_mark + 1]
                stopped = "final_density"
            if np.abs(_log_rate(H_start, sim.H, 1.0)).max() > max_strain:
                reached, marks = True, marks[: k_mark + 1]
                stopped = "max_strain"
            if not reached:
                continue
            self._record(
                rec,
                control,
                p_ref,
                S_acc / max(n_acc, 1),
                tgt_acc / max(n_acc, 1),
                H_rec,
                t_rec,
                T_rec,
                s_t,
                I,
            )
            S_acc[:] = 0.0
            tgt_acc[:] = 0.0
            n_acc = 0
            H_rec = sim.H.copy()
            t_rec, T_rec = self.time, self.temperature
            k_mark += 1
            bar.update(1)
            bar.set_postfix(density=f"{rho:.4f}")
        bar.close()
        return self._dataset(
            rec,
            control,
            rho0,
            p_ref,
            sim.step - steps0,
            stopped,
            _time.perf_counter() - wall0,
            "explicit",
        )

    def _explicit_chunk(self, control, drive, temperature_rate, horizon, frac):
        """One chunk of the explicit run: the steps and time-scaling factor the controller plans
        for the ``horizon`` [s of physical time, ``None``: open], the temperature, the velocity
        gradient of the rate-controlled components (mechanical plus thermal rate) and the servo
        target at the run's fraction ``frac``, then the steps; the physical clock advances by
        ``s_t`` times the simulated time. Returns ``(steps, s_t, inertia number of the chunk)``;
        an adaptive controller takes its next factor from that inertia number."""
        sim, alpha = self.sim, self.material.thermal_expansion
        n, s_t = drive.scaling.plan(horizon, sim.dt)
        sim.time_scaling = s_t
        T_a = self.temperature
        sim.set_temperature(T_a, rate=temperature_rate * s_t)
        thermal_rate = alpha * temperature_rate / (1 + alpha * (T_a - T_ROOM))  # physical
        L = s_t * (drive.D_phys + thermal_rate * np.eye(3))
        sim.set_velocity_gradient(np.where(control.stress_mask, sim.L, L))
        sim.set_cell_stress_control(
            control.stress_mask,
            control.target(frac),
            band=self.servo_band * drive.p_ref,
            rate_max=3.0 * drive.rate_target,
        )
        H_a = sim.H.copy()
        t_sim = sim.t
        sim.run(n)
        dt_sim = sim.t - t_sim
        self.time += s_t * dt_sim
        # chunk strain rate (simulated) -> inertia number -> next time scaling
        Dm = _log_rate(H_a, sim.H, dt_sim)
        I = inertia_number(float(np.linalg.norm(Dm)), self.d_mean, drive.rho_s, drive.p_ref)
        if drive.adaptive:
            self.s_t = drive.scaling.update_from_inertia(I)
        return n, s_t, I

    def _record(self, rec, control, p_ref, S_mean, tgt_mean, H_rec, t_rec, T_rec, s_t, I):
        """Append the state now to ``rec``: ``S_mean``/``tgt_mean`` the mean stress and target since
        the last record, which was at time ``t_rec``, temperature ``T_rec`` and cell ``H_rec``."""
        sim, alpha = self.sim, self.material.thermal_expansion
        T_now = self.temperature
        dt_rec = self.time - t_rec
        thermal = math.log((1 + alpha * (T_now - T_ROOM)) / (1 + alpha * (T_rec - T_ROOM)))
        D_rec = _log_rate(H_rec, sim.H, dt_rec) - thermal / dt_rec * np.eye(3)
        state, NM, dv, a2 = sim.contact_state()
        neck = a2[state != KV]  # every contact that has sintered (dem.sintering states)
        err = float(np.abs(np.where(control.stress_mask, S_mean - tgt_mean, 0.0)).max()) / p_ref
        rec.append(
            t=self.time,
            T=T_now,
            rho=self.relative_density,
            stress=S_mean,
            err=err,
            D=D_rec,
            z=sim.coordination_number(),
            neck=float(neck.mean()) if neck.size else 0.0,
            neck_std=float(neck.std()) if neck.size else 0.0,
            bonded=int(neck.size),
            ke=sim.kinetic_energy,
            eel=sim.elastic_energy,
            st=s_t,
            I=I,
            H=sim.H.copy(),
        )

    def _run_implicit(
        self,
        control,
        *,
        duration,
        final_density,
        temperature_rate,
        n_output,
        max_steps,
        max_strain,
        progress,
    ):
        """:meth:`run` with the quasi-static implicit scheme (``integrator = "implicit"``, a run at
        or
        above the switch temperature throughout): the records as the explicit run's, the stress
        their
        time average over the steps (met in every step for the controlled components), the time
        scaling 1 and the inertia number 0."""
        sim, mat, qs = self.sim, self.material, self.quasistatic
        alpha = mat.thermal_expansion
        p_ref = self._reference_stress(control)
        rho0 = self.relative_density
        if sim.sprm[S_SWITCHED] == 0.0:
            # the explicit scheme makes the switch to the Maxwell law (its first step at T_switch
            # carries
            # the elastic forces over); physical time, at rest
            sim.time_scaling = 1.0
            sim.set_temperature(self.temperature)
            sim.set_velocity_gradient(np.zeros((3, 3)))
            sim.set_cell_stress_control(
                np.zeros((3, 3), dtype=bool), np.zeros((3, 3)), band=1.0, rate_max=1.0, reset=True
            )
            t_a = sim.t
            sim.run(1)
            self.time += sim.t - t_a
            sim.vel[:] = 0.0
        t0, T0, ts0 = self.time, self.temperature, sim.t
        t_end = None if duration is None else t0 + duration
        marks = (
            np.linspace(t0, t_end, int(n_output) + 1)[1:]
            if t_end is not None
            else np.linspace(rho0, final_density, int(n_output) + 1)[1:]
        )
        D_phys = np.asarray(control.strain_rate, dtype=float)

        def temperature(ts):
            return T0 + temperature_rate * (ts - ts0)

        def rate(ts):  # the strain-rate-controlled components: mechanical plus thermal rate
            T = temperature(ts)
            return D_phys + alpha * temperature_rate / (1 + alpha * (T - T_ROOM)) * np.eye(3)

        def target(ts):
            return control.target(0.0 if duration is None else (ts - ts0) / duration)

        H_start = sim.H.copy()
        state = {"stopped": "end"}

        def stop(sim_):
            if np.abs(_log_rate(H_start, sim_.H, 1.0)).max() > max_strain:
                state["stopped"] = "max_strain"
                return True
            if qs.steps - steps0 > max_steps:
                return True  # raised by the loop
            rho = self.relative_density
            if t_end is not None and final_density is not None and rho >= final_density:
                state["stopped"] = "final_density"
                return True
            return t_end is None and rho >= marks[k_mark]

        rec = _recorder()
        bar = tqdm(
            total=len(marks),
            desc=f"RVE {control.name} (implicit)",
            disable=not progress,
            leave=False,
        )
        steps0, solves0, cpu0, wall0 = qs.steps, qs.solves, qs.cpu, _time.perf_counter()
        self._implicit_last = True
        H_rec, t_rec, T_rec = sim.H.copy(), self.time, self.temperature
        k_mark = 0
        while k_mark < len(marks):
            if qs.steps - steps0 > max_steps:
                bar.close()
                raise RuntimeError(
                    f"RVE.run ({control.name}, implicit): {max_steps} steps used before the end "
                    f"(t = {self.time:.4g} s, relative density {self.relative_density:.4f})"
                )
            qs.stress_integral[:] = 0.0
            ts_a = sim.t
            # up to the next record (a duration), or far enough for the density to be reached
            horizon = marks[k_mark] - self.time if t_end is not None else math.inf
            if not math.isfinite(horizon):
                horizon = 1e6 * max(self.time - t0, qs.dt, 1.0)
            qs.advance(
                sim,
                ts_a + horizon,
                temperature,
                cell_mask=control.stress_mask,
                cell_stress=target,
                cell_rate=rate,
                stop=stop,
            )
            span = sim.t - ts_a
            self.time += span
            S_mean = qs.stress_integral / span if span > 0 else qs.stress
            self._record(
                rec,
                control,
                p_ref,
                S_mean,
                target(ts_a + 0.5 * span),
                H_rec,
                t_rec,
                T_rec,
                1.0,
                0.0,
            )
            H_rec, t_rec, T_rec = sim.H.copy(), self.time, self.temperature
            k_mark += 1
            bar.update(1)
            bar.set_postfix(density=f"{self.relative_density:.4f}")
            if state["stopped"] != "end":
                break
        bar.close()
        sim.set_velocity_gradient(np.zeros((3, 3)))
        ds = self._dataset(
            rec,
            control,
            rho0,
            p_ref,
            qs.steps - steps0,
            state["stopped"],
            _time.perf_counter() - wall0,
            "implicit",
        )
        ds.attrs |= {
            "implicit_tol": qs.tol_neck,
            "implicit_drag": qs.eps_t,
            "implicit_solves": qs.solves - solves0,
            "implicit_cpu": qs.cpu - cpu0,
        }
        return ds

    def _dataset(self, rec, control, rho0, p_ref, steps, stopped, wall_time, integrator):
        """The records of a run as a Dataset with its attributes (``integrator``: the scheme that
        ran)."""
        sim, mat = self.sim, self.material
        attrs = library_versions() | {
            "scene": "periodic_rve",
            "control": control.name,
            "n_particles": len(sim.radius0),
            "seed": -1 if self.seed is None else int(self.seed),
            "inertia_target": self.inertia_target,
            "mass_scaling": self.mass_scaling,
            "mass_scaling_mode": self.mass_scaling_mode,
            "mass_density_factor": float(sim.mass_density_factor),
            "servo_band": self.servo_band,
            "chunk_steps": self.chunk_steps,
            "sintering_law": self.sintering_law,
            "neck_cap": self.neck_cap,
            "elastic": self.contact.elastic,
            "integrator": integrator,
            "steps": steps,
            "stopped": stopped,
            "wall_time": wall_time,
            "reference_stress": p_ref,
            "initial_density": rho0,
            "stress_mask": " ".join(str(int(v)) for v in control.stress_mask.reshape(-1)),
            "stress_target": " ".join(f"{v:.17g}" for v in control.stress.reshape(-1)),
            "strain_rate_target": " ".join(f"{v:.17g}" for v in control.strain_rate.reshape(-1)),
        }
        attrs["multisinter_version"] = VERSION
        attrs |= (
            {f"material_{k}": v for k, v in mat.as_attrs().items()}
            if hasattr(mat, "as_attrs")
            else {}
        )
        return rec.dataset(coords={"i": ["x", "y", "z"], "j": ["x", "y", "z"]}, attrs=attrs)


def _log_rate(Ha, Hb, dt):
    """Symmetric logarithmic strain rate of the cell between two states: sym(log(Hb Ha^-1)) / dt."""
    F = Hb @ np.linalg.inv(Ha)
    C = F.T @ F  # log of the right stretch U = sqrt(C), from the eigen-decomposition of C
    w, v = np.linalg.eigh(0.5 * (C + C.T))
    E = (v * (0.5 * np.log(w))) @ v.T
    return E / dt


PACKING_SOURCES = ("library", "generate")


def compile_sintering_kernels(temperature: float = T_SINTER) -> float:
    """Compile (or load from numba's cache) the kernels of an RVE run at the sintering
    temperature, on a 27-particle lattice, without those of the room-temperature contact that
    every RVE compiles first (:class:`RVE` takes a step when it is made). A sweep's second worker
    runs this before its first case, so that two workers on an empty cache compile the two
    specializations at the same time; :mod:`dem.numba_cache` has each compiled once and loaded by
    the other. Returns the seconds it took (15-30 s on an empty cache on this project's 2-core
    host, a fraction of a second on a full one)."""
    t0 = _time.perf_counter()
    mat = get_material()
    f = 1.0 + mat.thermal_expansion * (float(temperature) - T_ROOM)
    r, n = 7.5e-6, 3
    a = 2.0 * r * 0.998  # neighbours overlap by 0.2 % of the diameter
    g = (np.arange(n) + 0.5) * a
    pos = np.array([[x, y, z] for x in g for y in g for z in g]) * f
    sim = Simulation(
        pos,
        np.full(len(pos), r),
        mat,
        ContactModel("hertz"),
        H=np.eye(3) * n * a * f,
        periodic=[True] * 3,
    )
    sim.enable_sintering(time_scaling=1.0, law=DEFAULT_LAW, cap=DEFAULT_CAP)
    sim.set_temperature(float(temperature))
    sim.set_cell_stress_control(
        np.ones((3, 3), dtype=bool), np.zeros((3, 3)), band=1e5, rate_max=1.0
    )
    sim.run(10)
    return _time.perf_counter() - t0


@functools.lru_cache(maxsize=32)
def packing_source(
    n_particles, seed, jamming_pressure, elastic, material_json, source="library"
) -> str:
    """Where :func:`cached_packing` takes this packing from: ``"library:<file name>"`` or
    ``"generated"`` (once per process and inputs: the pipeline asks for every case, each run once
    more)."""
    if source == "library":
        if (
            lookup(n_particles, seed, jamming_pressure, elastic, material_json, quiet=True)
            is not None
        ):
            return "library:" + packing_name(
                n_particles, seed, jamming_pressure, elastic, material_json
            )
    return "generated"


@functools.lru_cache(maxsize=8)
def cached_packing(n_particles, seed, jamming_pressure, elastic, material_json, source="library"):
    """The jammed packing of :func:`generate_rve` for these inputs: the packing library's
    (:mod:`homogenization.library`) when it holds one and ``source`` is ``"library"``, else
    generated; once per process (packings are pure functions of their inputs; the last 8 are kept).

    Parameters
    ----------
    n_particles : int
        Number of particles.
    seed : int
        Packing seed.
    jamming_pressure : float
        Pressure the packing is jammed at [Pa].
    elastic : str
        Elastic contact law, ``"hertz"`` or ``"linear"``.
    material_json : str
        Overrides of the NiAl preset as JSON text (sorted keys: the cache key).
    source : str
        ``"library"`` (the shipped packing where there is one, else generated) or ``"generate"``.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray, numpy.ndarray)
        Positions (n, 3) [m], radii (n,) [m] and the cell matrix H (3, 3) [m], read-only.
    """
    if source not in PACKING_SOURCES:
        raise ValueError(f"packing source must be one of {PACKING_SOURCES}, got {source!r}")
    shipped = None
    if source == "library":
        shipped = lookup(n_particles, seed, jamming_pressure, elastic, material_json)
    if shipped is not None:
        pos, rad, H = shipped
    else:
        pos, rad, H = generate_rve(
            n_particles,
            seed=seed,
            jamming_pressure=jamming_pressure,
            material=get_material(**json.loads(material_json)),
            contact=ContactModel(elastic),
        )
    for a in (pos, rad, H):
        a.setflags(write=False)
    return pos, rad, H


def regenerate_library(entries=SHIPPED, directory=None, progress=True) -> list:
    """Generate every packing of ``entries`` (tuples of the arguments of
    :func:`homogenization.library.lookup`) with :func:`generate_rve` into the packing library
    (``python -m multisinter.homogenization.library``); returns the paths written."""
    out = []
    directory = Path(directory or LIBRARY_DIR)
    directory.mkdir(parents=True, exist_ok=True)
    for n, seed, p, elastic, mjson in entries:
        pos, rad, H = generate_rve(
            n,
            seed=seed,
            jamming_pressure=p,
            material=get_material(**json.loads(mjson)),
            contact=ContactModel(elastic),
            progress=progress,
        )
        path = write_packing(
            directory / packing_name(n, seed, p, elastic, mjson),
            pos,
            rad,
            H,
            packing_inputs(n, seed, p, elastic, mjson),
        )
        out.append(path)
        print(f"{path}: {n} particles, seed {seed}")
    return out


def run_rve_case(
    *,
    control: str,
    pressure: float = 0.0,
    temperature: float = T_SINTER,
    n_particles: int = 300,
    seed: int = 0,
    jamming_pressure: float = 0.1e6,
    final_density: float | None = 0.8,
    duration: float | None = None,
    axis: str = "z",
    strain_rate=None,
    inertia_target: float = 2e-3,
    mass_scaling: float = 1.0,
    mass_scaling_mode: str = "uniform",
    elastic: str = "hertz",
    sintering_law: str = DEFAULT_LAW,
    neck_cap: str = DEFAULT_CAP,
    compaction_pressure: float = 0.0,
    n_output: int = 40,
    max_steps: int = 5_000_000,
    max_strain: float = 0.25,
    material: dict | None = None,
    label: str = "",
    packing: str = "library",
    integrator: str = "explicit",
    implicit_tol: float = TOL_NECK,
    progress: bool = False,
) -> xr.Dataset:
    """One RVE run from a plain case description (what a sweep task calls; pure and deterministic).

    ``control``: ``free_sintering`` | ``hydrostatic`` | ``uniaxial`` | ``closed_die`` (at
    ``pressure`` [Pa] along ``axis``) | ``strain_rate`` (``strain_rate`` 3x3 [1/s]) | ``compaction``
    (room-temperature closed-die loading, axial stress ramped 0 -> ``pressure`` over ``duration``,
    default 60 s, recorded against time). Every control starts from a jammed packing
    (:func:`generate_rve` at ``jamming_pressure``, or the library's, see ``packing``); the
    sintering controls optionally load it in a closed die to ``compaction_pressure`` at room
    temperature, then jump to ``temperature`` and run to ``final_density`` (or ``duration``).
    ``material``: overrides of the NiAl preset. ``label`` is stored in the attrs (e.g. ``fit`` or
    ``holdout`` for :func:`homogenization.identify.identify_table`). ``packing``: ``"library"``
    (the shipped packing of these inputs where :mod:`homogenization.library` holds one, else
    generated) or ``"generate"`` (:func:`cached_packing`). ``max_strain``: see
    :meth:`RVE.run` (a closed die reaches ``ln(rho/rho0)`` axially: 0.25 stops it near 0.82 from
    0.64; the cell must stay wider than twice the interaction range, which the neighbour search
    checks). ``integrator``, ``implicit_tol``: see :class:`RVE` (the sintering controls above the
    switch temperature run implicit with ``"implicit"``; the compaction stays explicit).
    """
    if control not in CONTROLS:
        raise ValueError(f"control must be one of {CONTROLS}, got {control!r}")
    if not np.isfinite(pressure) or pressure < 0:
        raise ValueError(f"pressure must be >= 0 Pa, got {pressure!r}")
    mat = get_material(**(material or {}))
    if control in ("hydrostatic", "uniaxial", "closed_die") and pressure == 0:
        raise ValueError(
            f"control {control!r} needs a pressure > 0 (use free_sintering for zero stress)"
        )
    pos, rad, H = cached_packing(
        int(n_particles),
        int(seed),
        float(jamming_pressure),
        elastic,
        json.dumps(material or {}, sort_keys=True),
        packing,
    )
    rve = RVE(
        pos,
        rad,
        H,
        mat,
        ContactModel(elastic),
        seed=seed,
        inertia_target=inertia_target,
        mass_scaling=mass_scaling,
        mass_scaling_mode=mass_scaling_mode,
        sintering_law=sintering_law,
        neck_cap=neck_cap,
        integrator=integrator,
        implicit_tol=implicit_tol,
    )
    case_attrs = {
        "case_pressure": float(pressure),
        "case_axis": str(axis),
        "case_temperature": float(temperature),
        "compaction_pressure": float(compaction_pressure),
        "label": str(label),
        "packing_source": packing_source(
            int(n_particles),
            int(seed),
            float(jamming_pressure),
            elastic,
            json.dumps(material or {}, sort_keys=True),
            packing,
        ),
    }
    if control == "compaction":
        ds = rve.run(
            Control.closed_die(pressure, axis=axis, pressure_start=0.0),
            duration=60.0 if duration is None else duration,
            n_output=n_output,
            max_steps=max_steps,
            progress=progress,
        )
        ds.attrs |= case_attrs | {"case_temperature": float(rve.temperature)}
        return ds
    if compaction_pressure > 0:
        rve.run(
            Control.closed_die(compaction_pressure, axis=axis, pressure_start=0.0),
            duration=60.0,
            n_output=1,
            max_steps=max_steps,
        )
    rve.set_temperature(temperature)
    ctrl = {
        "free_sintering": lambda: Control.free_sintering(),
        "hydrostatic": lambda: Control.hydrostatic(pressure),
        "uniaxial": lambda: Control.uniaxial(pressure, axis),
        "closed_die": lambda: Control.closed_die(pressure, axis),
        "strain_rate": lambda: Control.rate(
            np.zeros((3, 3)) if strain_rate is None else strain_rate
        ),
    }[control]()
    ds = rve.run(
        ctrl,
        duration=duration,
        final_density=final_density,
        n_output=n_output,
        max_steps=max_steps,
        max_strain=max_strain,
        progress=progress,
    )
    ds.attrs |= case_attrs
    return ds
