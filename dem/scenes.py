"""Scenes of the Kelvin-Voigt compaction stage (SPEC 5): two particles, the die, the periodic cell.

Each scene is a plain function of validated parameters that returns an ``xarray.Dataset`` with
units and provenance attributes. The scene-file front end (``workflows.scenefile``) maps TOML
sections onto these parameters.
"""
from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass

import numpy as np
import xarray as xr

from . import kernels as K
from .contact_laws import ELASTIC_MODELS
from .material import T_ROOM, T_SINTER, Material, get_material
from .mass_conservation import grow_radii, needs_rebuild
from .measures import default_spacing, union_solid_fraction
from .particle_output import ParticleOutput
from .packing import (cube_for_fraction, height_for_fraction, random_loose_box, random_loose_cylinder,
                      sample_radii)
from .versions import library_versions
from .simulation import SETTLE_FORCE_RATIO, ContactModel, Simulation, SimulationError, Walls
from .sintering import DEFAULT_CAP, DEFAULT_LAW
from .recording import Recorder, variable
from .time_scaling import LogRateWindow, TimeScalingController, factor_for_rate, inertia_number

VERSION = "0.1.0"


def _progress(total, desc, enabled):
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None
    return tqdm(total=total, desc=desc, disable=None if enabled else True, leave=False)


def _provenance(scene, material: Material, contact: ContactModel, **extra):
    attrs = {"scene": scene, "multisinter_version": VERSION, "elastic_model": contact.elastic,
             "friction": contact.friction, "damping_ratio": contact.damping_ratio,
             "rotation": int(bool(contact.rotation))}
    attrs.update(material.as_attrs())
    attrs.update(library_versions())
    for k, v in extra.items():
        attrs[k] = v if not isinstance(v, bool) else int(v)
    return attrs


# ------------------------------------------------------------------------------------------------
# two particles
# ------------------------------------------------------------------------------------------------
def fig4_reference(strain, material: Material):
    """Normalised force ``F/(4R^2)`` of two equal spheres against ``u/(2R)`` (paper's Fig. 4).

    Returns a dict: ``LM_eq3_4`` (Eqs. 2-4, what the code uses: ``beta E u/(2R)``), ``LM_eq21``
    (the paper's Eq. 21, ``2 beta E u/(2R)``: a factor 2 above Eqs. 3-4) and ``HM_eq22`` (Eq. 22,
    ``E/(3(1-nu^2)) (u/(2R))^{3/2}``, identical to Eq. 5).
    """
    e = np.asarray(strain, dtype=float)
    E, nu, beta = material.youngs_modulus, material.poisson_ratio, material.stiffness_scaling
    return {"LM_eq3_4": beta * E * e, "LM_eq21": 2.0 * beta * E * e,
            "HM_eq22": E / (3.0 * (1.0 - nu**2)) * e**1.5}


def two_particle(material: Material | None = None, contact: ContactModel | None = None, *,
                 radius: float = 10e-6, mode: str = "displacement", max_strain: float = 2e-3,
                 n_samples: int = 41, impact_velocity: float = 0.1, safety: float = 0.01,
                 settle_steps: int | None = None, progress: bool = False,
                 particle_output: ParticleOutput | None = None) -> xr.Dataset:
    """Two equal spheres of radius ``radius`` pressed together (the paper's Section 3 test).

    mode ``displacement``: quasi-static steps of the penetration ``u`` up to ``max_strain`` (u/2R),
        the contact force evaluated with both spheres at rest;
    mode ``force``: the force ``F(u)`` of the displacement curve applied as external load, the pair
        relaxed to equilibrium under damping, and the resulting penetration recorded;
    mode ``collision``: head-on impact at relative velocity ``2 impact_velocity``; records the
        contact duration and the kinetic energy before and after.

    ``particle_output``: a :class:`dem.particle_output.ParticleOutput` (frames: displacement, the
    state of every sample, its time the sample number; force, the state before the first load and
    after each load level; collision, every step in contact, at the simulated time).
    """
    material = material or get_material()
    contact = (contact or ContactModel()).resolved(material)
    if not np.isfinite(radius) or radius <= 0:
        raise ValueError(f"scene.radius must be > 0, got {radius!r}")
    if mode not in ("displacement", "force", "collision"):
        raise ValueError(f"protocol.mode must be displacement, force or collision, got {mode!r}")
    if not (0 < max_strain < 0.2):
        raise ValueError(f"protocol.max_strain (u/2R) must lie in (0, 0.2), got {max_strain!r}")
    R = float(radius)
    box = np.eye(3) * 8 * R
    c = 4 * R
    ref = fig4_reference(np.zeros(1), material)  # noqa: F841 (validates material)
    attrs = _provenance("two_particle", material, contact, mode=mode, radius=R)
    if mode == "collision":
        v0 = float(impact_velocity)
        if not np.isfinite(v0) or v0 <= 0:
            raise ValueError(f"protocol.impact_velocity must be > 0, got {impact_velocity!r}")
        gap = 0.02 * R
        pos = np.array([[c, c, c - R - gap], [c, c, c + R + gap]])
        sim = Simulation(pos, [R, R], material, contact, H=box, periodic=[False] * 3,
                         velocities=[[0, 0, v0], [0, 0, -v0]], safety=safety)
        m = sim.mass
        ke0 = 0.5 * float(np.sum(m * v0**2))
        t_in = t_out = None
        max_pen = 0.0
        times, pens, forces = [], [], []
        # fly until just before contact in one chunk, then step by step
        n_fly = int(gap / (v0 * sim.dt)) - 2
        if particle_output is not None:
            particle_output.begin(sim, sim.t)
        if n_fly > 0:
            sim.run(n_fly)
        limit = 10**6
        for _ in range(limit):
            sim.run(1)
            pen = 2 * R - float(np.linalg.norm(sim.pos[1] - sim.pos[0]))
            if sim.n_contacts and t_in is None:
                t_in = sim.t - sim.dt  # forces of the last step used x_n at t - dt
            if t_in is not None:
                times.append(sim.t - sim.dt)
                pens.append(pen)
                forces.append(float(np.linalg.norm(sim.force[1])))
                max_pen = max(max_pen, pen)
                if particle_output is not None:
                    particle_output.record(sim, sim.t, len(times), last=sim.n_contacts == 0)
                if sim.n_contacts == 0:
                    t_out = sim.t - sim.dt
                    break
        if t_out is None:
            raise RuntimeError("the collision did not end within the step budget")
        sim.run(5)
        v = sim.vel
        ke1 = 0.5 * float(np.sum(m[:, None] * v**2))
        if sim.omega is not None:
            ke1 += 0.5 * float(np.sum(sim.inertia[:, None] * sim.omega**2))
        attrs.update(dt=sim.dt, impact_velocity=v0)
        return xr.Dataset(
            {"contact_time": variable((), t_out - t_in, "s", "measured contact duration"),
             "kinetic_energy_before": variable((), ke0, "J", "kinetic energy before impact"),
             "kinetic_energy_after": variable((), ke1, "J", "kinetic energy after separation"),
             "max_penetration": variable((), max_pen, "m", "largest penetration u"),
             "penetration": variable(("time",), pens, "m", "penetration u = 2R - d"),
             "normal_force": variable(("time",), forces, "N", "contact force")},
            coords={"time": ("time", np.asarray(times) - t_in, {"units": "s", "long_name": "time since contact"})},
            attrs=attrs)

    strain = np.linspace(0.0, max_strain, int(n_samples))
    u = strain * 2 * R
    ref = fig4_reference(strain, material)
    if mode == "displacement":
        F = np.zeros_like(u)
        Fe = np.zeros_like(u)
        for k, uk in enumerate(u):
            pos = np.array([[c, c, c - R + uk / 2], [c, c, c + R - uk / 2]])
            sim = Simulation(pos, [R, R], material, contact, H=box, periodic=[False] * 3, overlap_limit=None)
            sim.run(1)  # one force evaluation at rest
            if particle_output is not None:
                if k == 0:
                    particle_output.begin(sim, 0.0)
                particle_output.record(sim, float(k + 1), k + 1, last=k == len(u) - 1)
            F[k] = sim.force[1, 2] if sim.n_contacts else 0.0
            F[k] = abs(F[k])
            Fe[k] = F[k]
        u_out = u
    else:
        # force control: apply the displacement-curve force, relax under damping to equilibrium
        u_out = np.zeros_like(u)
        Fe = np.zeros_like(u)
        if contact.elastic == "hertz":
            F_target = 4.0 / 3.0 * material.E_star * math.sqrt(R / 2) * u**1.5
        else:
            F_target = 4 * material.stiffness_scaling * material.youngs_modulus * (R / 2) * u
        pos = np.array([[c, c, c - R], [c, c, c + R]])
        sim = Simulation(pos, [R, R], material, contact, H=box, periodic=[False] * 3, safety=0.1)
        if particle_output is not None:
            particle_output.begin(sim, 0.0)
        for k in range(len(u)):
            sim.ext_force[0, 2] = F_target[k]
            sim.ext_force[1, 2] = -F_target[k]
            n_settle = settle_steps or 4000
            sim.run(n_settle)
            u_out[k] = 2 * R - float(np.linalg.norm(sim.pos[1] - sim.pos[0]))
            Fe[k] = F_target[k]
            if particle_output is not None:
                particle_output.record(sim, float(k + 1), k + 1, last=k == len(u) - 1)
        F = Fe
    ds = xr.Dataset(
        {"penetration": variable(("sample",), u_out, "m", "penetration u = 2R - d"),
         "normal_force": variable(("sample",), F, "N", "contact normal force"),
         "normalized_penetration": variable(("sample",), u_out / (2 * R), "1", "u / 2R"),
         "normalized_force": variable(("sample",), F / (4 * R**2), "Pa", "F / 4R^2"),
         "reference_LM_eq3_4": variable(("sample",), ref["LM_eq3_4"], "Pa", "F/4R^2 from Eqs. 2-4 (used)"),
         "reference_LM_eq21": variable(("sample",), ref["LM_eq21"], "Pa", "F/4R^2 from the paper's Eq. 21 (factor 2 above Eqs. 3-4)"),
         "reference_HM_eq22": variable(("sample",), ref["HM_eq22"], "Pa", "F/4R^2 from Eq. 22 (= Eq. 5)")},
        coords={"sample": np.arange(len(u))}, attrs=attrs)
    ds.attrs["eq21_note"] = ("Eq. 21 of the paper gives F/4R^2 = 2 beta E u/2R, a factor 2 above Eqs. 3-4 "
                             "(F/4R^2 = beta E u/2R for equal spheres); the code uses Eqs. 3-4.")
    return ds


def two_particle_sintering(material: Material | None = None, contact: ContactModel | None = None, *,
                           radius: float = 10e-6, temperature: float = T_SINTER, load: float = 0.0,
                           duration: float = 1800.0, initial_overlap: float = 1e-3, inertia_target: float = 1e-3,
                           mass_scaling: float = 1.0, chunk_steps: int = 200, n_output: int = 100,
                           sintering_law: str = DEFAULT_LAW, neck_cap: str = DEFAULT_CAP,
                           max_steps: int = 5_000_000, particle_output: ParticleOutput | None = None) -> xr.Dataset:
    """Two equal spheres sintering at a constant ``temperature`` [K] (>= 0.5 T_m), free
    (``load = 0``) or pressed together by a constant force ``load`` [N] (SPEC 5).

    The spheres start touching with overlap ``initial_overlap * R`` (the neck starts from it) and
    sinter from the first step. Time scaling is adaptive: after every ``chunk_steps`` steps the
    factor is set so that the inertia number ``I = eps_dot d sqrt(rho s_m / p)`` (``eps_dot``
    the approach rate over 2R, ``p = N / (2R)^2``) equals ``inertia_target``, changing by at most a
    factor 2 per chunk; the Maxwell contact is invariant under this rescaling in the inertia-free
    limit (SPEC 4). Records over physical time: penetration, neck radius, Maxwell force,
    viscous overlap, contact state, the time scaling used. ``sintering_law``, ``neck_cap``: see
    :mod:`dem.sintering` (SPEC 3.3). ``particle_output``: a :class:`dem.particle_output.ParticleOutput`
    (frames at physical time).
    """
    material = material or get_material()
    contact = (contact or ContactModel()).resolved(material)
    R = float(radius)
    if not np.isfinite(R) or R <= 0:
        raise ValueError(f"scene.radius must be > 0, got {radius!r}")
    if not (material.T_switch <= temperature < material.melting_point):
        raise ValueError(f"protocol.temperature must lie in [T_switch = {material.T_switch} K, T_m = "
                         f"{material.melting_point} K), got {temperature!r}")
    if not np.isfinite(load) or load < 0:
        raise ValueError(f"protocol.load must be >= 0 N, got {load!r}")
    if not np.isfinite(duration) or duration <= 0:
        raise ValueError(f"protocol.duration must be > 0 s, got {duration!r}")
    if not (0 < initial_overlap < 0.1):
        raise ValueError(f"protocol.initial_overlap (delta_0 / R) must lie in (0, 0.1), got {initial_overlap!r}")
    scale = 1.0 + material.thermal_expansion * (temperature - T_ROOM)
    c = 4 * R * scale
    d0 = 2 * R * scale - initial_overlap * R * scale
    pos = np.array([[c, c, c - d0 / 2], [c, c, c + d0 / 2]])
    sim = Simulation(pos, [R, R], material, contact, H=np.eye(3) * 8 * R * scale, periodic=[False] * 3,
                     mass_scaling=mass_scaling, overlap_limit=None)
    sim.enable_sintering(time_scaling=1.0, law=sintering_law, cap=neck_cap)
    sim.set_temperature(temperature)
    sim.ext_force[0, 2] = load
    sim.ext_force[1, 2] = -load
    rho_s = material.density * mass_scaling
    Fs0 = math.pi * material.surface_energy * 4 * R * scale * (1 - math.cos(0.5 * material.dihedral_angle))
    t_phys = 0.0
    # the factor at which the physical approach rate has the target inertia number, 0.5x..2x per chunk
    scaling = TimeScalingController(1.0, inertia_target, chunk_steps)
    rec = Recorder()
    rec.coordinate("t", "time", "s", "physical time")
    rec.variable("delta", "penetration", "m", "overlap delta = 2R(T) - d")
    rec.variable("a", "neck_radius", "m", "grain-boundary (neck) radius a")
    rec.variable("NM", "maxwell_force", "N", "Maxwell branch force N_M")
    rec.variable("dv", "viscous_overlap", "m", "viscous overlap delta_v")
    rec.variable("state", "contact_state", "1", "0 Kelvin-Voigt, 1 sintering, 2 bonded, 3 at the neck cap (cap 'stop')")
    rec.variable("st", "time_scaling", "1", "time scaling factor in use")
    rec.variable("ke", "kinetic_energy", "J", "kinetic energy (scaled masses)")
    t_rec = np.geomspace(duration * 1e-4, duration, int(n_output))
    k_rec = 0

    def delta_now():
        return 2 * sim.radius[0] - float(np.linalg.norm(sim.pos[1] - sim.pos[0]))

    sim.time_scaling = scaling.factor
    steps = 0
    if particle_output is not None:
        particle_output.begin(sim, 0.0)
    while t_phys < duration and steps < max_steps:
        # land exactly on the next record: this chunk uses a slightly smaller factor s_c
        t_next = t_rec[k_rec] if k_rec < len(t_rec) else duration
        n, s_c = scaling.plan(t_next - t_phys, sim.dt)
        sim.time_scaling = s_c
        d_before = delta_now()
        t_sim_a = sim.t
        sim.run(n)
        steps += n
        dt_used = (sim.t - t_sim_a) / n
        t_phys += s_c * (sim.t - t_sim_a)
        d_after = delta_now()
        if k_rec < len(t_rec) and t_phys >= t_rec[k_rec] * (1 - 1e-9):
            if abs(t_phys - t_rec[k_rec]) < 1e-9 * t_rec[k_rec]:
                t_phys = t_rec[k_rec]
            st, NM, dv, a = sim.contact_state()
            rec.append(t=t_phys, delta=d_after, a=float(a[0]) if len(a) else 0.0,
                       NM=float(NM[0]) if len(NM) else 0.0, dv=float(dv[0]) if len(dv) else 0.0,
                       state=float(st[0]) if len(st) else 0.0, st=scaling.factor, ke=sim.kinetic_energy)
            k_rec += 1
            if particle_output is not None:
                particle_output.record(sim, t_phys, k_rec, last=k_rec == len(t_rec))
        # adaptive time scaling from the inertia number of the last chunk (its physical approach
        # rate; a shortened landing chunk does not pull the factor down)
        rate_sim = abs(d_after - d_before) / (dt_used * n) / (2 * R)
        p = max(load + Fs0, 1e-30) / (2 * R) ** 2
        t_in = 2 * R * math.sqrt(rho_s / p)
        scaling.update(factor_for_rate(rate_sim / s_c, t_in, inertia_target) if rate_sim > 0 else None)
    if t_phys < duration * (1 - 1e-9):
        cause = f"two-particle sintering reached max_steps = {max_steps} at t = {t_phys:.3e} s"
        raise SimulationError(cause, sim.step, sim.t, sim._save_failure(sim.snapshot(), cause))
    attrs = _provenance("two_particle_sintering", material, contact, radius=R, temperature=temperature, load=load,
                        duration=duration, initial_overlap=initial_overlap, inertia_target=inertia_target,
                        mass_scaling=mass_scaling, sintering_law=sintering_law, neck_cap=neck_cap, steps=steps)
    return rec.dataset(attrs=attrs)


# ------------------------------------------------------------------------------------------------
# die
# ------------------------------------------------------------------------------------------------
@dataclass
class DiePacking:
    """A loose packing in the die: positions, radii, die radius, punch heights (bottom at z = 0)."""

    positions: np.ndarray
    radii: np.ndarray
    die_radius: float
    height: float
    seed: int

    def to_dataset(self):
        return xr.Dataset({"position": variable(("particle", "xyz"), self.positions, "m", "particle centre"),
                           "radius": variable(("particle",), self.radii, "m", "particle radius")},
                          attrs={"die_radius": self.die_radius, "height": self.height, "seed": self.seed,
                                 "kind": "die_packing"})

    @classmethod
    def from_dataset(cls, ds):
        return cls(ds["position"].values, ds["radius"].values, float(ds.attrs["die_radius"]),
                   float(ds.attrs["height"]), int(ds.attrs["seed"]))


def _die_walls(R, height):
    return Walls.build([
        {"name": "bottom", "kind": "plane", "point": [R, R, 0.0], "normal": [0, 0, 1]},
        {"name": "top", "kind": "plane", "point": [R, R, height], "normal": [0, 0, -1]},
        {"name": "die", "kind": "cylinder", "point": [R, R, 0.0], "normal": [0, 0, 1], "radius": R},
    ])


def _die_state(sim, R):
    W = sim.walls
    h = W.point[1, 2] - W.point[0, 2]
    A = math.pi * R**2
    V = A * h
    top = -(sim.wforce[1, :3] @ W.normal[1]) / A
    bot = -(sim.wforce[0, :3] @ W.normal[0]) / A
    wall = sim.wforce[2, 3] / (2 * math.pi * R * h)
    return h, V, top, bot, wall


def generate_die_packing(n_particles=1751, die_diameter=200e-6, *, material: Material | None = None,
                         seed=0, distribution="normal", insertion_solid_fraction=0.35,
                         settle_pressure=0.1e6, switch_fraction=0.5, friction=None, safety=0.2,
                         progress=False, debug=False, **dist_kw) -> DiePacking:
    """Random loose insertion in the die (solid fraction ``insertion_solid_fraction``), then dynamic
    densification by the top punch (contracting boundary): constant speed up to ``switch_fraction``,
    then pressure control at a small ``settle_pressure`` until the assembly is at rest: the loose
    packing before loading (SPEC 5). ``debug`` prints the settle diagnostics (solid fraction, punch
    pressures, energies) every 500 steps of the pressure-controlled phase. Generation uses the Hertz law and the material's friction
    (or ``friction``), so LM and HM runs start from the same packing. No gravity."""
    material = material or get_material()
    R = 0.5 * float(die_diameter)
    if not np.isfinite(R) or R <= 0:
        raise ValueError(f"scene.die_diameter must be > 0, got {die_diameter!r}")
    if not (0.01 < insertion_solid_fraction < 0.45):
        raise ValueError(f"packing.insertion_solid_fraction must lie in (0.01, 0.45), got {insertion_solid_fraction!r}")
    rng = np.random.default_rng(seed)
    radii = sample_radii(n_particles, rng, distribution, **dist_kw)
    if radii.max() > 0.25 * R:
        raise ValueError(f"largest particle radius {radii.max():.3e} m is too large for the die radius {R:.3e} m")
    area = math.pi * R**2
    h0 = height_for_fraction(radii, area, insertion_solid_fraction)
    pos, radii = random_loose_cylinder(radii, R, h0, rng)
    contact = ContactModel("hertz", friction=friction)
    sim = Simulation(pos, radii, material, contact, H=np.diag([2 * R, 2 * R, h0]), periodic=[False] * 3,
                     walls=_die_walls(R, h0), safety=safety)
    # Phase 1: the top punch contracts at constant speed v_gen (40 % of the fill height in about
    # 30000 steps) until the solid fraction reaches ``switch_fraction``; collisions are damped by
    # the contact dashpots only (no artificial damping).
    v_gen = 0.4 * h0 / (30000 * sim.dt)
    sim.walls.velocity[1] = [0.0, 0.0, -v_gen]
    bar = _progress(None, "die packing", progress)
    settled = 0
    phase = 1
    for it in range(600):
        tops, bots = [], []
        for _ in range(10):  # punch pressures averaged over the chunk (contacts are intermittent)
            sim.run(50)
            h, V, top, bot, wall = _die_state(sim, R)
            tops.append(top)
            bots.append(bot)
        top, bot = float(np.mean(tops)), float(np.mean(bots))
        phi = sim.solid_volume() / V
        if bar is not None:
            bar.update(1)
            bar.set_postfix(solid_fraction=f"{phi:.3f}", p_top=f"{top:.2e}", p_bottom=f"{bot:.2e}")
        if phase == 1:
            if phi >= switch_fraction:
                # Phase 2: pressure control at the settle pressure until the packing is at rest
                phase = 2
                sim.set_servo("top", area, settle_pressure, settle_pressure, 0.0, 0.0, 0.3 * v_gen,
                              0.5 * settle_pressure)
            continue
        # at rest: the unbalanced-force ratio, which rattlers (no contacts, free to move) do not enter
        ufr = sim.unbalanced_force_ratio()
        quiet = ufr < SETTLE_FORCE_RATIO
        if debug:
            print(f"packing step {sim.step}: solid fraction {phi:.4f}, p_top {top:.3e} Pa, p_bottom {bot:.3e} Pa, "
                  f"KE {sim.kinetic_energy:.3e} J, E_el {sim.elastic_energy:.3e} J, force ratio {ufr:.3e}")
        if abs(top - settle_pressure) < 0.3 * settle_pressure and abs(bot - settle_pressure) < 0.3 * settle_pressure and quiet:
            settled += 1
            if settled >= 2:
                break
        else:
            settled = 0
    if bar is not None:
        bar.close()
    if settled < 2:
        cause = "die packing did not settle at packing.settle_pressure within 300000 steps"
        raise SimulationError(cause, sim.step, sim.t, sim._save_failure(sim.snapshot(), cause))
    h = sim.walls.point[1, 2] - sim.walls.point[0, 2]
    return DiePacking(sim.pos.copy(), sim.radius.copy(), R, float(h), int(seed))


def die(packing: DiePacking | None = None, material: Material | None = None,
        contact: ContactModel | None = None, *, pressure: float = 30e6, loading_time: float = 60.0,
        inertia_target: float = 1e-3, expected_strain: float = 0.15, mass_scaling: float = 1.0,
        safety: float = 0.2, n_output: int = 100, servo_band: float = 0.02, progress: bool = False,
        packing_kw: dict | None = None, particle_output: ParticleOutput | None = None) -> xr.Dataset:
    """Die compaction at room temperature: the top punch follows a linear pressure ramp
    ``0 -> pressure`` (from the packing's settle pressure), the bottom punch is fixed.

    Quasi-static acceleration (SPEC 4): the physical ramp ``loading_time`` is run in
    ``loading_time / time_scaling`` of simulated time, the time scaling chosen so that the inertia
    number ``I = eps_dot d sqrt(rho s_m / p)`` at the final pressure equals ``inertia_target`` for
    a total axial strain ``expected_strain``; the punch speed is additionally capped at
    ``3 I_target / d sqrt(p_target / (rho s_m))`` times the height. The Kelvin-Voigt law is rate
    independent but for its damping, so the time scaling changes only the inertial error, which is
    reported (``inertia_number``, ``kinetic_energy`` / ``elastic_energy``). ``particle_output``: a
    :class:`dem.particle_output.ParticleOutput` (frames at process time, ``physical_time``).
    """
    material = material or get_material()
    contact = (contact or ContactModel()).resolved(material)
    if not np.isfinite(pressure) or pressure <= 0 or pressure > 1e9:
        raise ValueError(f"protocol.pressure must lie in (0, 1e9] Pa, got {pressure!r}")
    for key, v in (("protocol.loading_time", loading_time), ("numerics.inertia_target", inertia_target),
                   ("numerics.expected_strain", expected_strain), ("numerics.servo_band", servo_band)):
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"{key} must be > 0, got {v!r}")
    if packing is None:
        packing = generate_die_packing(material=material, progress=progress, **(packing_kw or {}))
    R = packing.die_radius
    A = math.pi * R**2
    h0 = packing.height
    sim = Simulation(packing.positions, packing.radii, material, contact,
                     H=np.diag([2 * R, 2 * R, h0 * 1.001 + 2 * packing.radii.max()]), periodic=[False] * 3,
                     walls=_die_walls(R, h0), mass_scaling=mass_scaling, safety=safety, overlap_limit=0.05)
    d_mean = float(2 * np.mean(packing.radii))
    rho_s = material.density * mass_scaling
    rate_final = inertia_target / d_mean * math.sqrt(pressure / rho_s)
    t_sim = expected_strain / rate_final
    time_scaling = loading_time / t_sim
    # settle at the packing's pressure under this contact model, then ramp
    sim.run(1)
    _, _, p0, _, _ = _die_state(sim, R)
    p_start = max(0.0, min(p0, 0.01 * pressure))
    sim.set_servo("top", A, p_start, pressure, 0.0, t_sim, 3 * rate_final * h0, servo_band * pressure)
    sim.t = 0.0
    n_steps_est = int(t_sim / sim.dt)
    rec = Recorder()
    rec.coordinate("time", "time", "s", "simulated (scaled) time")
    rec.variable("target", "pressure", "Pa", "target punch pressure")
    rec.variable("top", "punch_stress_top", "Pa", "axial stress on the top punch (compression positive)")
    rec.variable("bottom", "punch_stress_bottom", "Pa", "axial stress on the bottom punch (compression positive)")
    rec.variable("wall", "wall_stress", "Pa", "radial stress on the die wall (compression positive)")
    rec.variable("stress", "stress", "Pa", "Love-Weber stress (tension positive)", dims=("time", "i", "j"), shape=(3, 3))
    rec.variable("density", "relative_density", "1", "relative density sum(m)/(rho_theo V)")
    rec.variable("ke", "kinetic_energy", "J", "kinetic energy (scaled masses)")
    rec.variable("eel", "elastic_energy", "J", "elastic energy in contacts")
    rec.variable("z", "coordination_number", "1", "mean particle-particle contacts per particle")
    rec.variable("inertia", "inertia_number", "1", "inertia number |eps_dot| d sqrt(rho s_m / p)")
    rec.variable("height", "height", "m", "distance between the punches")
    rec.variable("dmax", "max_overlap", "1", "largest overlap / r_eff")
    rec.variable("nw", "wall_contacts", "1", "number of particle-wall contacts")
    rec.variable("dt", "dt", "s", "time step")
    rec.derived("stage", "", "process stage", lambda r: np.array(["loading"] * len(r)))
    t_out = np.linspace(0.0, t_sim, int(n_output) + 1)[1:]
    bar = _progress(len(t_out), f"die {contact.elastic} {pressure / 1e6:g} MPa", progress)
    h_prev, t_prev = h0, 0.0
    m_solid = float(np.sum(material.density * 4 / 3 * np.pi * packing.radii**3))
    wall0 = _time.perf_counter()
    if particle_output is not None:
        particle_output.begin(sim, 0.0)
    for t_next in t_out:
        # records within half a step of their time; the last one at or past the end of the ramp
        while sim.t < t_next - 0.5 * sim.dt or (t_next == t_out[-1] and sim.t < t_next):
            n = max(1, int(math.ceil((t_next - sim.t) / sim.dt - 0.5)))
            sim.run(min(n, 2000))
            # cap the punch speed from the inertia number at the current target pressure
            p_t = max(sim.diag[K.D_SERVO_T], 0.05 * pressure)
            sim.servo[6] = 3.0 * inertia_target / d_mean * math.sqrt(p_t / rho_s) * (sim.walls.point[1, 2] - sim.walls.point[0, 2])
        h, V, top, bot, wall = _die_state(sim, R)
        rate = (h - h_prev) / max(sim.t - t_prev, 1e-300) / h
        h_prev, t_prev = h, sim.t
        rec.append(time=sim.t, target=sim.diag[K.D_SERVO_T], top=top, bottom=bot, wall=wall,
                   stress=sim.love_weber(V).copy(), density=m_solid / (material.theoretical_density() * V),
                   ke=sim.kinetic_energy, eel=sim.elastic_energy, z=sim.coordination_number(),
                   inertia=inertia_number(rate, d_mean, rho_s, max(top, 1.0)), height=h, dmax=sim.diag[K.D_DMAX],
                   nw=sim.n_wall_contacts, dt=sim.dt)
        if particle_output is not None:
            particle_output.record(sim, sim.t * time_scaling, len(rec), last=t_next == t_out[-1])
        if bar is not None:
            bar.update(1)
            bar.set_postfix(density=f"{rec['density'][-1]:.4f}", p=f"{top / 1e6:.2f}MPa")
    if bar is not None:
        bar.close()
    wall_time = _time.perf_counter() - wall0
    t = np.asarray(rec["time"])
    attrs = _provenance("die", material, contact, pressure=pressure, loading_time=loading_time,
                        time_scaling=time_scaling, mass_scaling=mass_scaling, inertia_target=inertia_target,
                        expected_strain=expected_strain, safety=safety, n_particles=len(packing.radii),
                        die_diameter=2 * R, seed=packing.seed, initial_height=h0, steps=sim.step,
                        estimated_steps=n_steps_est, wall_time=wall_time, neighbor_rebuilds=sim.rebuilds,
                        settle_pressure=p_start)
    ratio = np.asarray(rec["ke"]) / np.maximum(np.asarray(rec["eel"]), 1e-300)
    # quasi-static check: the ramp start (switch from the settle state) is excluded
    sel = np.asarray(rec["target"]) >= 0.2 * pressure
    attrs["max_kinetic_to_elastic_ratio"] = float(ratio[sel].max()) if sel.any() else float(ratio.max())
    attrs["max_kinetic_to_elastic_ratio_note"] = "maximum of kinetic/elastic energy over samples with target >= 20 % of the final pressure"
    return rec.dataset(coords={"physical_time": ("time", t * time_scaling, {"units": "s", "long_name": "process time"}),
                               "i": ["x", "y", "z"], "j": ["x", "y", "z"]}, attrs=attrs)


def hot_pressing(packing: DiePacking | None = None, material: Material | None = None,
                 contact: ContactModel | None = None, *, schedule=None, pressure: float = 30e6,
                 T_sinter: float = T_SINTER, hold: float = 1800.0, inertia_target: float = 1e-3,
                 mass_scaling: float = 1.0, mass_scaling_mode: str = "uniform",
                 mass_scaling_radius: float | None = None, safety: float = 0.2, min_steps_per_stage: int = 2000,
                 chunk_steps: int = 200, rate_window: int = 1000, n_output: int = 40, servo_band: float = 0.02,
                 sintering_law: str = DEFAULT_LAW, neck_cap: str = DEFAULT_CAP, mass_conservation: bool | str = False,
                 die_expansion: float | None = None, checkpoint: str | None = None,
                 checkpoint_every: int = 5, stop_after_records: int | None = None, progress: bool = False,
                 packing_kw: dict | None = None, particle_output: ParticleOutput | None = None) -> xr.Dataset:
    """The full hot-pressing protocol in the die (SPEC 6): loading, heating, sintering, cooling,
    unloading, driven by a :class:`dem.schedule.ProcessSchedule` (default: the paper's 1400 degC,
    30 min hold at ``pressure``, with the documented default ramps). ``sintering_law``, ``neck_cap``:
    the named sintering law and neck-cap behaviour of :mod:`dem.sintering` (SPEC 3.3).
    ``mass_conservation``: ``True`` / ``"global"`` or ``"particle"``: the particles grow to return
    the overlap volume (:mod:`dem.mass_conservation`, after Olmos, Martin and Bouvard), after
    every chunk; ``False`` (default): no growth.

    Temperature is uniform and prescribed; thermal expansion acts in every stage.
    **[decision]** The die wall expands with the coefficient ``die_expansion`` (default: the
    powder's own, a thermally matched die), so that thermal expansion alone changes neither the
    relative density nor the wall stress; ``die_expansion = 0`` gives a rigid, non-expanding die. Contacts switch to the Maxwell law at 0.5 T_m and back to a bonded Kelvin-Voigt
    law below it. Time scaling is adaptive (SPEC 4): after every chunk of ``chunk_steps`` steps the
    factor is set so that the inertia number ``I = eps_dot d sqrt(rho s_m / p)`` equals
    ``inertia_target``, with ``p`` the target pressure (floored at 5 % of the maximum) and
    ``eps_dot = s_t (|d ln h / dt| + alpha |dT/dt|)``: the punch strain rate in *physical* time is the
    least-squares slope of ``ln h`` at the chunk ends of the last ``rate_window`` steps of the
    current stage (a process property, independent of the factor, and filtered against the servo's
    oscillation of the punch), the thermal rate is the schedule's. The factor changes by at most 2x
    per 200 steps (so the punch servo, relaxing over 100 steps, can follow) and leaves every stage
    at least ``min_steps_per_stage`` steps; chunks shortened to land on a record or a stage end use
    a smaller factor for that chunk only. Records ``n_output`` states per stage
    against physical time.

    Mass scaling (SPEC 4): ``mass_scaling`` s_m on every mass; ``mass_scaling_mode = "per_particle"``
    scales particle ``i`` by ``s_m max(1, (r_ref / r_i)^2)`` (``r_ref = mass_scaling_radius``, default
    the mean radius; see :func:`dem.simulation.per_particle_mass_factors`), which raises the
    critical step by ``r_ref / r_min``. The inertia number uses the scaled masses: ``rho s_m`` above
    is the scaled density of the assembly, ``rho sum(m') / sum(m)``. The factors are reported in the
    attributes (``mass_scaling_mode``, ``mass_scaling_radius``, ``mass_density_factor``,
    ``mass_scaling_max``).

    Checkpoints: with ``checkpoint`` (a netCDF path) the full state (simulation and this driver) is
    written atomically every ``checkpoint_every`` records; if the file exists when the run starts,
    the run resumes from it and ends with the same numbers as an uninterrupted run (bit for bit).
    ``stop_after_records`` ends the run early after that many records (checkpoint written), as an
    interruption would; the partial dataset is returned.

    ``particle_output``: a :class:`dem.particle_output.ParticleOutput` (frames at physical process
    time; a resumed run keeps the frames written up to its checkpoint and rewrites the later ones).
    """
    import os

    from .schedule import ProcessSchedule

    material = material or get_material()
    contact = (contact or ContactModel()).resolved(material)
    if schedule is None:
        schedule = ProcessSchedule.hot_pressing(pressure=pressure, T_sinter=T_sinter, hold=hold)
    if max(max(st.T_start, st.T_end) for st in schedule.stages) >= material.melting_point:
        raise ValueError(f"protocol: the schedule reaches the melting point {material.melting_point} K")
    for key, v in (("numerics.inertia_target", inertia_target), ("numerics.mass_scaling", mass_scaling)):
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"{key} must be > 0, got {v!r}")
    if not (isinstance(mass_conservation, (bool, np.bool_)) or mass_conservation in ("global", "particle")):
        raise ValueError(f"contact.mass_conservation must be true, false, 'global' or 'particle', got {mass_conservation!r}")
    for key, v in (("numerics.chunk_steps", chunk_steps), ("numerics.rate_window", rate_window)):  # steps
        if int(v) != v or v < 1:
            raise ValueError(f"{key} must be a whole number >= 1, got {v!r}")
    if packing is None:
        packing = generate_die_packing(material=material, progress=progress, **(packing_kw or {}))
    R = packing.die_radius
    h0 = packing.height
    sim = Simulation(packing.positions, packing.radii, material, contact,
                     H=np.diag([2 * R, 2 * R, h0 * 1.05 + 2 * packing.radii.max()]), periodic=[False] * 3,
                     walls=_die_walls(R, h0), mass_scaling=mass_scaling, mass_scaling_mode=mass_scaling_mode,
                     mass_scaling_radius=mass_scaling_radius, safety=safety, overlap_limit=0.05)
    sim.enable_sintering(time_scaling=1.0, law=sintering_law, cap=neck_cap)
    alpha_die = material.thermal_expansion if die_expansion is None else float(die_expansion)
    if not np.isfinite(alpha_die) or alpha_die < 0:
        raise ValueError(f"scene.die_expansion must be >= 0 1/K, got {die_expansion!r}")
    d_mean = float(2 * np.mean(packing.radii))
    rho_s = material.density * sim.mass_density_factor  # scaled density (uniform: rho s_m)
    p_max = max(max(st.p_start, st.p_end) for st in schedule.stages)
    m_solid = float(np.sum(material.density * 4 / 3 * np.pi * packing.radii**3))
    b = schedule.boundaries
    keys = ("t", "stage", "T", "p", "top", "bottom", "wall", "density", "solid", "union", "growth", "neck", "z", "ke",
            "eel", "st", "I", "h", "bonded", "steps")
    union_spacing = default_spacing(packing.radii)  # one grid for the whole run (the radii at room temperature)
    rec = Recorder(keys)  # the columns in the order of the checkpoint
    rec.coordinate("t", "time", "s", "physical process time")
    rec.variable("T", "temperature", "K", "prescribed temperature")
    rec.variable("p", "pressure", "Pa", "target punch pressure")
    rec.variable("top", "punch_stress_top", "Pa", "axial stress on the top punch (compression positive)")
    rec.variable("bottom", "punch_stress_bottom", "Pa", "axial stress on the bottom punch")
    rec.variable("wall", "wall_stress", "Pa", "radial stress on the die wall")
    rec.variable("density", "relative_density", "1", "relative density sum(m) / (rho_theo(T) V)")
    rec.variable("solid", "solid_fraction", "1", "solid fraction with overlap lenses and wall caps subtracted")
    rec.variable("union", "union_solid_fraction", "1", "solid fraction: the union of the spheres inside the die, "
                 "measured on a grid of spacing h (attribute spacing, m)", attrs={"spacing": union_spacing})
    rec.variable("growth", "radius_growth", "1",
                 "largest relative radius growth of a particle (mass conservation; 0 without)")
    rec.variable("neck", "mean_neck_radius", "m", "mean neck radius of bonded contacts")
    rec.variable("bonded", "bonded_contacts", "1", "number of bonded (sintered) contacts")
    rec.variable("z", "coordination_number", "1", "mean contacts per particle")
    rec.variable("ke", "kinetic_energy", "J", "kinetic energy (scaled masses)")
    rec.variable("eel", "elastic_energy", "J", "elastic energy estimate in contacts")
    rec.variable("st", "time_scaling", "1",
                 "time scaling factor of the controller (a chunk landing on a record uses a smaller one)")
    rec.variable("I", "inertia_number", "1", "inertia number at that factor from the filtered physical strain rate")
    rec.variable("h", "height", "m", "distance between the punches")
    rec.variable("steps", "steps", "1", "time steps done so far", dtype=np.int64)
    rec.variable("stage", "stage", "", "process stage")
    t_rec = np.concatenate([np.linspace(b[k], b[k + 1], n_output + 1)[1:] for k in range(len(schedule.stages))])
    resumed = checkpoint is not None and os.path.exists(checkpoint)
    # s_t I_target / I from the windowed punch rate, at most 2x per 200 steps (the servo can follow)
    scaling = TimeScalingController(None, inertia_target, int(chunk_steps), max_change=2.0, change_steps=200.0,
                                    window=LogRateWindow(rate_window))
    if resumed:
        extra = sim.restore_checkpoint(checkpoint)
        t_phys, k_rec = float(extra["t_phys"]), int(extra["k_rec"])
        scaling.restore(extra)
        if k_rec > 0:
            for k in keys:
                vals = np.atleast_1d(extra.get(f"rec_{k}", np.full(k_rec, np.nan)))  # NaN: written before the key
                rec.columns[k] = [schedule.names[int(v)] for v in vals] if k == "stage" else vals.tolist()
    else:
        sim.run(1)
        t_phys = 0.0
        # first guess of the time scaling: the loading ramp at the target inertia number (15 % strain)
        rate0 = inertia_target / d_mean * math.sqrt(p_max / rho_s)
        scaling.factor = schedule.stages[0].duration / (0.15 / rate0)
        k_rec = 0

    def save():
        ts = scaling.state()  # s_t and the rate window (win_stage, win_t, win_lnh, win_k)
        extra = {"t_phys": t_phys, "s_t": ts.pop("s_t"), "k_rec": k_rec, **ts}
        if k_rec > 0:
            for key, vals in rec.columns.items():
                extra[f"rec_{key}"] = (np.array([schedule.names.index(x) for x in vals]) if key == "stage"
                                       else np.asarray(vals, dtype=float))
        sim.save_checkpoint(checkpoint, extra)

    bar = _progress(len(t_rec), f"hot pressing {contact.elastic} {p_max / 1e6:g} MPa", progress)
    wall0 = _time.perf_counter()
    T_end = b[-1]
    mc_ref, mc_rebuilds = sim.radius.copy(), sim.rebuilds  # radii when the neighbour list was built
    r_solid0 = np.array(packing.radii, dtype=float, copy=True)  # the particles' own radii at T_0
    growth = float(np.max(sim.radius0 / r_solid0) - 1.0)
    if particle_output is not None:
        particle_output.begin(sim, t_phys, resume_at=k_rec if resumed else None)
    while t_phys < T_end * (1 - 1e-12):
        k = int(schedule.stage_index(t_phys))
        st = schedule.stages[k]
        t_stage_end = b[k + 1]
        window = scaling.window
        if k != window.stage:  # a new stage: the rate window starts afresh
            window.start(k, t_phys, sim.walls.point[1, 2] - sim.walls.point[0, 2], sim.step)
        # the stage sets an upper bound on the time scaling
        scaling.cap(st.duration / (min_steps_per_stage * sim.dt))
        dt = sim.dt
        t_next = t_rec[k_rec] if k_rec < len(t_rec) else T_end
        # land exactly on the record / stage end: this chunk uses a slightly smaller factor s_c
        n, s_c = scaling.plan(min(t_next, t_stage_end) - t_phys, dt)
        T_rate = (st.T_end - st.T_start) / st.duration
        sim.time_scaling = s_c
        T_a = float(schedule.temperature(t_phys))
        sim.set_temperature(T_a, rate=T_rate * s_c)
        # die wall radius at the mid-chunk temperature
        T_mid = T_a + 0.5 * T_rate * s_c * dt * n
        sim.walls.radius[2] = R * (1.0 + alpha_die * (T_mid - T_ROOM))
        t_b = min(t_phys + s_c * dt * n, t_stage_end)
        p_a, p_b = float(schedule.pressure(t_phys)), float(schedule.pressure(t_b))
        h = sim.walls.point[1, 2] - sim.walls.point[0, 2]
        v_max = 3.0 * inertia_target / d_mean * math.sqrt(max(p_a, 0.05 * p_max) / rho_s) * h
        A_T = math.pi * float(sim.walls.radius[2]) ** 2
        sim.set_servo("top", A_T, p_a, p_b, sim.t, sim.t + n * dt, v_max, servo_band * max(p_max, 1.0))
        t_sim_a = sim.t
        sim.run(n)
        n_dt = sim.t - t_sim_a  # simulated time advanced (the step may adapt inside run())
        if mass_conservation:
            if sim.rebuilds != mc_rebuilds:
                mc_ref, mc_rebuilds = sim.radius.copy(), sim.rebuilds
            growth = grow_radii(sim, r_solid0, n_dt, mass_conservation if isinstance(mass_conservation, str)
                                else "global", union_spacing)
            if needs_rebuild(sim, mc_ref):
                sim.rebuild_neighbor_list()
        t_phys = t_phys + s_c * n_dt
        if abs(t_phys - t_stage_end) < 1e-6 * (t_stage_end - b[k]):
            # the step adapted inside the chunk (a rebuild): snap to the stage end, temperature with it
            t_phys = t_stage_end
            sim.set_temperature(float(schedule.temperature(t_phys)), rate=T_rate * s_c)
        hh, V, top, bot, wall = _die_state(sim, float(sim.walls.radius[2]))
        window.add(t_phys, hh, sim.step)  # keeps the last rate_window steps
        rate_phys = window.rate() + material.thermal_expansion * abs(T_rate)
        I = inertia_number(rate_phys * scaling.factor, d_mean, rho_s, max(p_b, 0.05 * p_max))
        scaling.update_from_inertia(I)
        if k_rec < len(t_rec) and t_phys >= t_rec[k_rec] * (1 - 1e-9):
            T_now = sim.temperature()
            state, NM, dv, a = sim.contact_state()
            bonded = state > 0.5
            rec.append(t=t_phys, stage=st.name, T=T_now, p=p_b, top=top, bottom=bot, wall=wall,
                       density=m_solid / (float(material.theoretical_density(T_now)) * V),
                       solid=(sim.solid_volume() - sim.overlap_volume()) / V,
                       union=union_solid_fraction(sim, spacing=union_spacing), growth=growth,
                       neck=float(a[bonded].mean()) if bonded.any() else 0.0, z=sim.coordination_number(),
                       ke=sim.kinetic_energy, eel=sim.elastic_energy, st=scaling.factor, I=I, h=hh,
                       bonded=int(bonded.sum()), steps=sim.step)
            k_rec += 1
            if particle_output is not None:
                particle_output.record(sim, t_phys, k_rec, last=k_rec == len(t_rec))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(stage=st.name, density=f"{rec['density'][-1]:.4f}", T=f"{T_now:.0f}K")
            stop = stop_after_records is not None and k_rec >= stop_after_records
            if checkpoint is not None and (k_rec % max(1, int(checkpoint_every)) == 0 or stop):
                save()
            if stop:
                break
    if bar is not None:
        bar.close()
    attrs = _provenance("hot_pressing", material, contact, pressure=p_max, inertia_target=inertia_target,
                        mass_scaling=mass_scaling, mass_scaling_mode=mass_scaling_mode,
                        mass_scaling_radius=(sim.mass_scaling_radius if sim.mass_scaling_radius is not None else 0.0),
                        mass_density_factor=sim.mass_density_factor, mass_scaling_max=float(sim.mass_factors.max()),
                        chunk_steps=int(chunk_steps), rate_window=int(rate_window), safety=safety,
                        n_particles=len(packing.radii), die_diameter=2 * R,
                        seed=packing.seed, steps=sim.step, wall_time=_time.perf_counter() - wall0,
                        neighbor_rebuilds=sim.rebuilds, sintering_law=sintering_law, neck_cap=neck_cap,
                        mass_conservation=str(mass_conservation),
                        stage_names=" ".join(schedule.names),
                        stage_boundaries=" ".join(f"{x:.17g}" for x in b))
    return rec.dataset(attrs=attrs)


# ------------------------------------------------------------------------------------------------
# periodic cell
# ------------------------------------------------------------------------------------------------
def periodic_packing(n_particles=500, *, material: Material | None = None, seed=0, distribution="monodisperse",
                     solid_fraction=0.6, insertion_solid_fraction=0.3, strain_per_step=2e-5, safety=0.2,
                     relax_steps=2000, progress=False, **dist_kw):
    """A periodic packing at ``solid_fraction``: random insertion in a cube, then frictionless
    isotropic compression by affine cell deformation and a relaxation at fixed cell.
    Returns ``(positions, radii, H)``."""
    material = material or get_material()
    if not (insertion_solid_fraction < solid_fraction < 0.74):
        raise ValueError(f"packing.solid_fraction must lie in ({insertion_solid_fraction}, 0.74), got {solid_fraction!r}")
    rng = np.random.default_rng(seed)
    radii = sample_radii(n_particles, rng, distribution, **dist_kw)
    Lb = cube_for_fraction(radii, insertion_solid_fraction)
    pos, radii = random_loose_box(radii, [Lb] * 3, rng)
    sim = Simulation(pos, radii, material.with_overrides(friction=0.0), ContactModel("hertz"),
                     H=np.eye(3) * Lb, periodic=[True] * 3, safety=safety)
    target_V = sim.solid_volume() / solid_fraction
    bar = _progress(None, "periodic packing", progress)
    while sim.cell_volume() > target_V * (1 + 1e-9):
        # shrink at a constant strain per step, exactly onto the target volume
        rate = strain_per_step / sim.dt
        n = 200
        need = math.log(sim.cell_volume() / target_V) / 3.0
        if rate * sim.dt * n > need:
            n = max(1, int(math.ceil(need / (rate * sim.dt))))
            rate = need / (n * sim.dt)
        sim.set_velocity_gradient(-rate * np.eye(3))
        sim.run(n)
        if bar is not None:
            bar.update(1)
    sim.set_velocity_gradient(np.zeros((3, 3)))
    sim.vel[:] = 0.0
    sim.run(relax_steps)
    if bar is not None:
        bar.close()
    return sim.pos.copy(), sim.radius.copy(), sim.H.copy()


def periodic(material: Material | None = None, contact: ContactModel | None = None, *, positions=None,
             radii=None, H=None, n_particles=500, seed=0, distribution="monodisperse", solid_fraction=0.6,
             strain_rate=None, strain=0.05, mass_scaling=1.0, safety=0.2, n_output=50, progress=False,
             packing_kw=None, particle_output: ParticleOutput | None = None) -> xr.Dataset:
    """A periodic cell deformed at a constant macroscopic velocity gradient ``strain_rate`` (3x3
    [1/s], e.g. ``-1e3`` on zz for compression, symmetric off-diagonals for shear) until the largest
    strain component reaches ``strain``; records the Love-Weber stress, solid fraction,
    coordination number and energies. Without ``positions`` a packing is generated.
    ``particle_output``: a :class:`dem.particle_output.ParticleOutput` (frames at simulated time)."""
    material = material or get_material()
    contact = (contact or ContactModel()).resolved(material)
    if positions is None:
        positions, radii, H = periodic_packing(n_particles, material=material, seed=seed, distribution=distribution,
                                               solid_fraction=solid_fraction, progress=progress, **(packing_kw or {}))
    Lr = np.zeros((3, 3)) if strain_rate is None else np.asarray(strain_rate, dtype=float).reshape(3, 3)
    if not np.all(np.isfinite(Lr)):
        raise ValueError("protocol.strain_rate contains non-finite values")
    if not np.isfinite(strain) or strain < 0:
        raise ValueError(f"protocol.strain must be >= 0, got {strain!r}")
    sim = Simulation(positions, radii, material, contact, H=H, periodic=[True] * 3,
                     mass_scaling=mass_scaling, safety=safety)
    sim.set_velocity_gradient(Lr)
    rmax = float(np.abs(Lr).max())
    duration = strain / rmax if rmax > 0 else 1000 * sim.dt
    t_out = np.linspace(0, duration, int(n_output) + 1)
    m_solid = float(np.sum(material.density * 4 / 3 * np.pi * sim.radius**3))
    D = 0.5 * (Lr + Lr.T)
    rec = Recorder()
    rec.coordinate("time", "time", "s", "simulated time")
    rec.variable("stress", "stress", "Pa", "Love-Weber stress (tension positive)", dims=("time", "i", "j"), shape=(3, 3))
    rec.derived("pressure", "Pa", "mean pressure -tr(sigma)/3", lambda r: [-np.trace(s) / 3 for s in r["stress"]])
    rec.variable("density", "relative_density", "1", "solid fraction sum(m)/(rho_theo V)")
    rec.derived("strain_rate", "1/s", "macroscopic strain rate sym(L)", lambda r: D, dims=("i", "j"))
    rec.variable("H", "cell", "m", "cell matrix (columns: cell vectors)", dims=("time", "i", "j"), shape=(3, 3))
    rec.variable("ke", "kinetic_energy", "J", "kinetic energy of the fluctuating motion")
    rec.variable("eel", "elastic_energy", "J", "elastic energy in contacts")
    rec.variable("z", "coordination_number", "1", "mean contacts per particle")
    bar = _progress(len(t_out), "periodic", progress)
    wall0 = _time.perf_counter()
    if particle_output is not None:
        particle_output.begin(sim, sim.t)
    for k, t_next in enumerate(t_out):
        while sim.t < t_next - 0.5 * sim.dt or (k == 0 and sim.step == 0):
            n = max(1, int(math.ceil((t_next - sim.t) / sim.dt - 0.5)))
            sim.run(min(n, 2000))
        V = sim.cell_volume()
        rec.append(time=sim.t, stress=sim.love_weber(V).copy(), density=m_solid / (material.theoretical_density() * V),
                   ke=sim.kinetic_energy, eel=sim.elastic_energy, z=sim.coordination_number(), H=sim.H.copy())
        if particle_output is not None:
            particle_output.record(sim, sim.t, k + 1, last=k == len(t_out) - 1)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    attrs = _provenance("periodic", material, contact, n_particles=len(sim.radius), seed=seed,
                        mass_scaling=mass_scaling, safety=safety, steps=sim.step,
                        wall_time=_time.perf_counter() - wall0, neighbor_rebuilds=sim.rebuilds)
    return rec.dataset(coords={"i": ["x", "y", "z"], "j": ["x", "y", "z"]}, attrs=attrs)


__all__ = ["two_particle", "two_particle_sintering", "hot_pressing", "fig4_reference", "die", "generate_die_packing", "DiePacking", "periodic",
           "periodic_packing", "inertia_number", "ELASTIC_MODELS"]
