"""The full hot-pressing protocol in the die: loading, heating, sintering, cooling, unloading (SPEC
6)."""

from __future__ import annotations

import math
import os
import time as _time
from dataclasses import dataclass

import numpy as np
import xarray as xr

from .. import quasistatic
from ..mass_conservation import grow_radii, needs_rebuild
from ..material import T_ROOM, T_SINTER, Material, get_material
from ..measures import (
    CORE_MARGIN_DIAMETERS,
    core_union_solid_fraction,
    default_spacing,
    union_solid_fraction,
)
from ..particle_output import ParticleOutput
from ..quasistatic import EPS_TANGENTIAL, INTEGRATORS, TOL_NECK, QuasiStatic
from ..recording import Recorder
from ..schedule import DEFAULT_HOLD, DEFAULT_RAMP_TIME, DEFAULT_RATE_K_PER_MIN, ProcessSchedule
from ..simulation import ContactModel, Simulation
from ..sintering import KV, S_SWITCHED, S_T_SWITCH
from ..time_scaling import LogRateWindow, TimeScalingController, inertia_number
from . import common_params as P
from ._common import progress_bar, provenance
from ._params import check, defaults, keyword_function, param
from .die_packing import (
    DiePacking,
    _die_state,
    _die_walls,
    generate_die_packing,
    packing_from_file,
)

CHECKPOINT_EVERY = 5  # records between checkpoints (the default of run's checkpoint_every)


@dataclass(frozen=True)
class HotPressingParams:
    """Hot pressing in the die: the five-stage protocol of SPEC 6 at a uniform, prescribed
    temperature."""

    schedule: ProcessSchedule | None = param(
        None,
        "the process schedule (default: the five stages of the protocol fields below)",
        type="schedule",
    )
    pressure: float = P.pressure(doc="punch pressure held from heating to cooling")
    T_sinter: float = param(
        T_SINTER,
        "sintering (hold) temperature, below T_m",
        units="K",
        section="protocol",
        lo=0.0,
        key_doc="sintering (hold) temperature [K] (T_sinter_C: degC), below T_m",
    )
    hold: float = param(
        DEFAULT_HOLD,
        "duration of the isothermal sintering stage",
        units="s",
        section="protocol",
        lo=0.0,
    )
    loading_time: float = P.loading_time()
    heating_rate_K_per_min: float = param(
        DEFAULT_RATE_K_PER_MIN, "heating rate", units="K/min", section="protocol", lo=0.0
    )
    cooling_rate_K_per_min: float = param(
        DEFAULT_RATE_K_PER_MIN, "cooling rate", units="K/min", section="protocol", lo=0.0
    )
    unloading_time: float = param(
        DEFAULT_RAMP_TIME,
        "duration of the linear unloading ramp",
        units="s",
        section="protocol",
        lo=0.0,
    )
    die_expansion: float | None = param(
        None,
        "thermal expansion coefficient of the die wall (default: the powder's)",
        units="1/K",
        section="scene",
        type="float",
        lo=0.0,
        lo_open=False,
    )
    sintering_law: str = P.sintering_law()
    neck_cap: str = P.neck_cap()
    mass_conservation: bool | str = param(
        False,
        "radius growth returns the overlap volume (dem.mass_conservation; "
        "true: global mode, or 'global' / 'particle')",
        section="contact",
        type="bool",
        key_doc="radius growth returns the overlap volume "
        "(dem.mass_conservation, global mode; default false)",
    )
    inertia_target: float = P.inertia_target()
    servo_band: float = P.servo_band()
    min_steps_per_stage: int = param(
        2000,
        "fewest time steps per stage (caps the time scaling)",
        units="1",
        section="numerics",
        lo=1,
        lo_open=False,
    )
    chunk_steps: int = P.chunk_steps()
    rate_window: int = param(
        1000,
        "steps over which the punch strain rate is fitted for the time scaling",
        units="1",
        section="numerics",
        lo=1,
        lo_open=False,
    )
    mass_scaling_mode: str = param(
        "uniform",
        "uniform: every mass times s_m; per_particle: m_i s_m max(1, (r_mean/r_i)^2)",
        section="numerics",
        choices=("uniform", "per_particle"),
    )
    safety: float = P.safety(0.2)
    mass_scaling: float = P.mass_scaling()
    mass_scaling_radius: float | None = param(
        None,
        "reference radius of per-particle mass scaling (default: the mean radius)",
        units="m",
        type="float",
    )
    n_output: int = P.n_output(40, "number of output records per stage")
    integrator: str = param(
        "explicit",
        "the sintering stages above T_switch: explicit (leap-frog, time and mass "
        "scaling) or implicit (quasi-static, dem.quasistatic; loading, heating and cooling below "
        "T_switch and unloading stay explicit)",
        section="numerics",
        choices=INTEGRATORS,
    )
    implicit_drag: float = param(
        EPS_TANGENTIAL,
        "implicit: tangential drag of a contact over its normal viscous coefficient "
        "(the regularisation of sliding, dem.quasistatic)",
        units="1",
        section="numerics",
        lo=0.0,
        lo_open=False,
    )
    implicit_tol: float = param(
        TOL_NECK,
        "implicit: largest relative change of a neck area per step (the step rule of "
        "dem.quasistatic)",
        units="1",
        section="numerics",
        lo=0.0,
        hi=1.0,
    )

    def __post_init__(self):
        check(self)
        mc = self.mass_conservation
        if not (isinstance(mc, (bool, np.bool_)) or mc in ("global", "particle")):
            raise ValueError(
                f"contact.mass_conservation must be true, false, 'global' or 'particle', got {mc!r}"
            )

    def process_schedule(self) -> ProcessSchedule:
        """``schedule``, or the five-stage hot-pressing schedule of the protocol fields.

        Returns
        -------
        dem.schedule.ProcessSchedule
        """
        if self.schedule is not None:
            return self.schedule
        return ProcessSchedule.hot_pressing(
            pressure=self.pressure,
            T_sinter=self.T_sinter,
            hold=self.hold,
            loading_time=self.loading_time,
            heating_rate=self.heating_rate_K_per_min / 60.0,
            cooling_rate=self.cooling_rate_K_per_min / 60.0,
            unloading_time=self.unloading_time,
        )


_D = defaults(HotPressingParams)


def run(
    params: HotPressingParams,
    material: Material | None = None,
    contact: ContactModel | None = None,
    *,
    packing: DiePacking | None = None,
    checkpoint: str | None = None,
    checkpoint_every: int = CHECKPOINT_EVERY,
    stop_after_records: int | None = None,
    progress: bool = False,
    packing_kw: dict | None = None,
    particle_output: ParticleOutput | None = None,
) -> xr.Dataset:
    """The full hot-pressing protocol in the die (SPEC 6): loading, heating, sintering, cooling,
    unloading, driven by ``params.process_schedule()``.

    Temperature is uniform and prescribed; thermal expansion acts in every stage.
    **[decision]** The die wall expands with the coefficient ``die_expansion`` (default: the
    powder's own, a thermally matched die), so that thermal expansion alone changes neither the
    relative density nor the wall stress; ``die_expansion = 0`` gives a rigid, non-expanding die.
    Contacts switch to the Maxwell law at 0.5 T_m and back to a bonded Kelvin-Voigt law below it.
    ``mass_conservation``: ``True`` / ``"global"`` or ``"particle"``: the particles grow to return
    the overlap volume (:mod:`dem.mass_conservation`, after Olmos, Martin and Bouvard) after every
    chunk.

    Time scaling is adaptive (SPEC 4): after every chunk of ``chunk_steps`` steps the factor is set
    so that the inertia number ``I = eps_dot d sqrt(rho s_m / p)`` equals ``inertia_target``, with
    ``p`` the target pressure (floored at 5 % of the maximum) and ``eps_dot = s_t (|d ln h / dt| +
    alpha |dT/dt|)``: the punch strain rate in *physical* time is the least-squares slope of ``ln
    h``
    at the chunk ends of the last ``rate_window`` steps of the current stage (a process property,
    independent of the factor, and filtered against the servo's oscillation of the punch), the
    thermal rate is the schedule's. The factor changes by at most 2x per 200 steps (so the punch
    servo, relaxing over 100 steps, can follow) and leaves every stage at least
    ``min_steps_per_stage`` steps; chunks shortened to land on a record or a stage end use a smaller
    factor for that chunk only. Records ``n_output`` states per stage against physical time.

    Mass scaling (SPEC 4): ``mass_scaling`` s_m on every mass; ``mass_scaling_mode =
    "per_particle"``
    scales particle ``i`` by ``s_m max(1, (r_ref / r_i)^2)`` (``r_ref = mass_scaling_radius``,
    default
    the mean radius; see :func:`dem.simulation.per_particle_mass_factors`), which raises the
    critical step by ``r_ref / r_min``. The inertia number uses the scaled masses. The factors are
    reported in the attributes (``mass_scaling_mode``, ``mass_scaling_radius``,
    ``mass_density_factor``, ``mass_scaling_max``).

    Integrator (``integrator``): ``"explicit"`` (the default) runs every stage as above.
    ``"implicit"`` runs the sintering window, from the explicit step that makes the switch (force
    continuity) to where the schedule's temperature falls back below ``T_switch`` (heating past the
    switch, the hold, cooling down to the switch; :func:`_implicit_now`), with the quasi-static
    implicit step of :class:`dem.quasistatic.QuasiStatic`: no inertia, no time or mass scaling
    (``time_scaling`` 1, ``inertia_number`` and ``kinetic_energy`` 0 there), the top punch's speed
    an
    unknown with the load ``p A`` on its right-hand side (the punch carries the load at the end of
    every step), the step from its neck-change rule (``implicit_tol``), the sliding regularised by
    ``implicit_drag``. The explicit scheme takes over again below ``T_switch``, from rest. The
    attributes ``implicit_*`` count steps, linear solves, rejected steps and the CPU time of the
    implicit part, and of the linear algebra (:class:`dem.quasistatic.SPDFactor`) the sparsity
    patterns analysed (``implicit_new_patterns``), the refactorisations, and the solves done by
    conjugate gradients on the last factor with their iterations (``implicit_pcg_solves``,
    ``implicit_pcg_iterations``). No checkpoints with it yet.

    Parameters
    ----------
    params : HotPressingParams
    material : dem.material.Material, optional
        Default: the NiAl preset.
    contact : dem.simulation.ContactModel, optional
        The law below 0.5 T_m; default Hertz with the material's friction and damping.
    packing : DiePacking, optional
        The loose packing; default: generated with ``packing_kw``.
    checkpoint : str, optional
        A netCDF path: the full state (simulation and this driver) is written atomically every
        ``checkpoint_every`` records; if the file exists when the run starts, the run resumes from
        it and ends with the same numbers as an uninterrupted run (bit for bit).
    checkpoint_every : int
        Records between checkpoints.
    stop_after_records : int, optional
        End the run early after that many records (checkpoint written), as an interruption would;
        the partial dataset is returned.
    progress : bool
        Show a progress bar.
    packing_kw : dict, optional
        Keyword arguments of :func:`dem.scenes.generate_die_packing`.
    particle_output : dem.particle_output.ParticleOutput, optional
        Frames at physical process time; a resumed run keeps the frames written up to its
        checkpoint and rewrites the later ones.

    Returns
    -------
    xarray.Dataset
        Over physical process ``time`` [s]: ``stage``, ``temperature`` [K], target ``pressure``
        [Pa],
        punch and wall stresses [Pa], ``relative_density``, ``solid_fraction``,
        ``union_solid_fraction`` and ``core_union_solid_fraction`` (the die without its wall layer,
        :func:`dem.measures.core_union_solid_fraction`) [1], ``radius_growth``, ``mean_neck_radius``
        [m],
        ``bonded_contacts``, ``coordination_number``, energies [J], ``time_scaling``,
        ``inertia_number``, ``height`` [m], ``steps``.

    Raises
    ------
    ValueError
        A schedule that reaches the melting point of the material.
    """
    p = params
    if p.integrator == "implicit" and checkpoint is not None:
        raise ValueError(
            "numerics.integrator = 'implicit' does not write checkpoints yet (its step state is "
            "not saved): run without a checkpoint"
        )
    schedule = p.process_schedule()
    material = material or get_material()
    contact = (contact or ContactModel()).resolved(material)
    if max(max(st.T_start, st.T_end) for st in schedule.stages) >= material.melting_point:
        raise ValueError(
            f"protocol: the schedule reaches the melting point {material.melting_point} K"
        )
    if packing is None:
        packing = generate_die_packing(material=material, progress=progress, **(packing_kw or {}))
    drive = _Drive(p, schedule, material, contact, packing, checkpoint)
    drive.start()
    bar = progress_bar(
        len(drive.t_rec), f"hot pressing {contact.elastic} {drive.p_max / 1e6:g} MPa", progress
    )
    wall0 = _time.perf_counter()
    drive.prepare_stages(particle_output)
    drive.stages(checkpoint_every, stop_after_records, bar, particle_output)
    if bar is not None:
        bar.close()
    return drive.rec.dataset(attrs=drive.attrs(_time.perf_counter() - wall0))


def _die_simulation(p, material, contact, packing) -> Simulation:
    """The packing in the die (its height with 5 % room above the top punch), with the mass
    scaling and the step safety of ``p``, sintering with the law and cap of ``p``."""
    R = packing.die_radius
    h0 = packing.height
    sim = Simulation(
        packing.positions,
        packing.radii,
        material,
        contact,
        H=np.diag([2 * R, 2 * R, h0 * 1.05 + 2 * packing.radii.max()]),
        periodic=[False] * 3,
        walls=_die_walls(R, h0),
        mass_scaling=p.mass_scaling,
        mass_scaling_mode=p.mass_scaling_mode,
        mass_scaling_radius=p.mass_scaling_radius,
        safety=p.safety,
        overlap_limit=0.05,
    )
    sim.enable_sintering(time_scaling=1.0, law=p.sintering_law, cap=p.neck_cap)
    return sim


RECORD_KEYS = (  # the recorder's columns, in the order of the checkpoint
    "t",
    "stage",
    "T",
    "p",
    "top",
    "bottom",
    "wall",
    "density",
    "solid",
    "union",
    "growth",
    "neck",
    "z",
    "ke",
    "eel",
    "st",
    "I",
    "h",
    "bonded",
    "steps",
    "core",
)


def _recorder(union_spacing, core_margin) -> Recorder:
    """The columns of the dataset over physical process time; ``union_spacing`` [m] is the grid of
    the union solid fractions, ``core_margin`` [m] the distance of the core from every wall."""
    rec = Recorder(RECORD_KEYS)
    rec.coordinate("t", "time", "s", "physical process time")
    rec.variable("T", "temperature", "K", "prescribed temperature")
    rec.variable("p", "pressure", "Pa", "target punch pressure")
    rec.variable(
        "top", "punch_stress_top", "Pa", "axial stress on the top punch (compression positive)"
    )
    rec.variable("bottom", "punch_stress_bottom", "Pa", "axial stress on the bottom punch")
    rec.variable("wall", "wall_stress", "Pa", "radial stress on the die wall")
    rec.variable("density", "relative_density", "1", "relative density sum(m) / (rho_theo(T) V)")
    rec.variable(
        "solid",
        "solid_fraction",
        "1",
        "solid fraction with overlap lenses and wall caps subtracted",
    )
    rec.variable(
        "union",
        "union_solid_fraction",
        "1",
        "solid fraction: the union of the spheres inside the die, "
        "measured on a grid of spacing h (attribute spacing, m)",
        attrs={"spacing": union_spacing},
    )
    rec.variable(
        "core",
        "core_union_solid_fraction",
        "1",
        "solid fraction of the die's core: the union of the "
        "spheres at least a margin (attribute margin, m) from the die wall and both punches",
        attrs={"spacing": union_spacing, "margin": core_margin},
    )
    rec.variable(
        "growth",
        "radius_growth",
        "1",
        "largest relative radius growth of a particle (mass conservation; 0 without)",
    )
    rec.variable("neck", "mean_neck_radius", "m", "mean neck radius of bonded contacts")
    rec.variable("bonded", "bonded_contacts", "1", "number of bonded (sintered) contacts")
    rec.variable("z", "coordination_number", "1", "mean contacts per particle")
    rec.variable("ke", "kinetic_energy", "J", "kinetic energy (scaled masses)")
    rec.variable("eel", "elastic_energy", "J", "elastic energy estimate in contacts")
    rec.variable(
        "st",
        "time_scaling",
        "1",
        "time scaling factor of the controller (a chunk landing on a record uses a smaller one)",
    )
    rec.variable(
        "I",
        "inertia_number",
        "1",
        "inertia number at that factor from the filtered physical strain rate",
    )
    rec.variable("h", "height", "m", "distance between the punches")
    rec.variable("steps", "steps", "1", "time steps done so far", dtype=np.int64)
    rec.variable("stage", "stage", "", "process stage")
    return rec


class _Drive:
    """The driver of one hot-pressing run: the simulation, the schedule, the time scaling, the
    recorder and the state that a checkpoint saves (``t_phys``, ``k_rec``), advanced chunk by
    chunk through the stages of the schedule.

    Parameters
    ----------
    p : HotPressingParams
    schedule : dem.schedule.ProcessSchedule
    material : dem.material.Material
    contact : dem.simulation.ContactModel
        Resolved against the material.
    packing : DiePacking
    checkpoint : str or None
        The checkpoint path (resumed from where it exists).
    """

    def __init__(self, p, schedule, material, contact, packing, checkpoint):
        self.p, self.schedule, self.material, self.contact = p, schedule, material, contact
        self.packing, self.checkpoint = packing, checkpoint
        self.implicit = p.integrator == "implicit"
        self.sim = sim = _die_simulation(p, material, contact, packing)
        self.R = packing.die_radius
        die_expansion = p.die_expansion
        self.alpha_die = (
            material.thermal_expansion if die_expansion is None else float(die_expansion)
        )
        self.d_mean = float(2 * np.mean(packing.radii))
        self.rho_s = material.density * sim.mass_density_factor  # scaled density (uniform: rho s_m)
        self.p_max = max(max(st.p_start, st.p_end) for st in schedule.stages)
        self.m_solid = float(np.sum(material.density * 4 / 3 * np.pi * packing.radii**3))
        self.b = b = schedule.boundaries
        # one grid for the whole run (the radii at room temperature)
        self.union_spacing = default_spacing(packing.radii)
        # the core: this far from every wall
        self.core_margin = CORE_MARGIN_DIAMETERS * 2.0 * float(np.mean(packing.radii))
        self.rec = _recorder(self.union_spacing, self.core_margin)
        self.t_rec = np.concatenate(
            [np.linspace(b[k], b[k + 1], p.n_output + 1)[1:] for k in range(len(schedule.stages))]
        )
        self.resumed = checkpoint is not None and os.path.exists(checkpoint)
        # s_t I_target / I from the windowed punch rate, at most 2x per 200 steps (the servo can
        # follow)
        self.scaling = TimeScalingController(
            None,
            p.inertia_target,
            int(p.chunk_steps),
            max_change=2.0,
            change_steps=200.0,
            window=LogRateWindow(p.rate_window),
        )

    def start(self):
        """Resume from the checkpoint, or take the first step and the first guess of the time
        scaling: the loading ramp at the target inertia number (15 % strain)."""
        sim, scaling, schedule, rec = self.sim, self.scaling, self.schedule, self.rec
        if self.resumed:
            extra = sim.restore_checkpoint(self.checkpoint)
            self.t_phys, self.k_rec = float(extra["t_phys"]), int(extra["k_rec"])
            scaling.restore(extra)
            if self.k_rec > 0:
                for k in RECORD_KEYS:
                    vals = np.atleast_1d(
                        extra.get(f"rec_{k}", np.full(self.k_rec, np.nan))
                    )  # NaN: written before the key
                    rec.columns[k] = (
                        [schedule.names[int(v)] for v in vals] if k == "stage" else vals.tolist()
                    )
        else:
            sim.run(1)
            self.t_phys = 0.0
            rate0 = self.p.inertia_target / self.d_mean * math.sqrt(self.p_max / self.rho_s)
            scaling.factor = schedule.stages[0].duration / (0.15 / rate0)
            self.k_rec = 0

    def save(self):
        """Write the checkpoint: the simulation and this driver's state."""
        ts = self.scaling.state()  # s_t and the rate window (win_stage, win_t, win_lnh, win_k)
        extra = {"t_phys": self.t_phys, "s_t": ts.pop("s_t"), "k_rec": self.k_rec, **ts}
        if self.k_rec > 0:
            for key, vals in self.rec.columns.items():
                extra[f"rec_{key}"] = (
                    np.array([self.schedule.names.index(x) for x in vals])
                    if key == "stage"
                    else np.asarray(vals, dtype=float)
                )
        self.sim.save_checkpoint(self.checkpoint, extra)

    def prepare_stages(self, particle_output):
        """The state of the stages: mass conservation's reference radii and growth, the particle
        output's first frame, the implicit scheme and its window."""
        sim = self.sim
        # radii when the neighbour list was built
        self.mc_ref, self.mc_rebuilds = sim.radius.copy(), sim.rebuilds
        # the particles' own radii at T_0
        self.r_solid0 = np.array(self.packing.radii, dtype=float, copy=True)
        self.growth = float(np.max(sim.radius0 / self.r_solid0) - 1.0)
        if particle_output is not None:
            particle_output.begin(sim, self.t_phys, resume_at=self.k_rec if self.resumed else None)
        p = self.p
        self.qs = (
            QuasiStatic(eps_tangential=p.implicit_drag, tol_neck=p.implicit_tol)
            if self.implicit
            else None
        )
        self.T_sw = float(sim.sprm[S_T_SWITCH])
        self.t_off = _implicit_end(self.schedule, self.T_sw)
        self.in_implicit = False

    def die_radius(self, w, T):
        """The die wall's radius [m] at the temperature ``T`` [K] (``w``: the wall index)."""
        return self.R * (1.0 + self.alpha_die * (T - T_ROOM))

    def mc_step(self, sim_, dt_):
        """Mass conservation after a step of ``dt_`` (both schemes); True if it rebuilt the
        neighbour list."""
        if sim_.rebuilds != self.mc_rebuilds:
            self.mc_ref, self.mc_rebuilds = sim_.radius.copy(), sim_.rebuilds
        mc = self.p.mass_conservation
        self.growth = grow_radii(
            sim_,
            self.r_solid0,
            dt_,
            mc if isinstance(mc, str) else "global",
            self.union_spacing,
        )
        if needs_rebuild(sim_, self.mc_ref):
            sim_.rebuild_neighbor_list()
            return True
        return False

    def mc_step_implicit(self, sim_, dt_):
        """:meth:`mc_step` after an implicit step; a rebuild drops the implicit warm start."""
        if self.mc_step(sim_, dt_):
            self.qs.u = None  # the warm start belongs to the former contact list

    def stages(self, checkpoint_every, stop_after_records, bar, particle_output):
        """Chunks through the stages up to the end of the schedule (or ``stop_after_records``),
        recording at the record times, writing the checkpoint every ``checkpoint_every`` records."""
        sim, schedule, scaling, b = self.sim, self.schedule, self.scaling, self.b
        T_end = b[-1]
        while self.t_phys < T_end * (1 - 1e-12):
            t_phys = self.t_phys
            k = int(schedule.stage_index(t_phys))
            st = schedule.stages[k]
            t_stage_end = b[k + 1]
            window = scaling.window
            if k != window.stage:  # a new stage: the rate window starts afresh
                window.start(k, t_phys, sim.walls.point[1, 2] - sim.walls.point[0, 2], sim.step)
            t_next = self.t_rec[self.k_rec] if self.k_rec < len(self.t_rec) else T_end
            if self.implicit and _implicit_now(sim, t_phys, self.t_off):
                state = self.implicit_chunk(st, t_next, t_stage_end)
            else:
                state = self.explicit_chunk(k, st, t_next, t_stage_end)
            if self.k_rec < len(self.t_rec) and self.t_phys >= self.t_rec[self.k_rec] * (1 - 1e-9):
                self.record(st, *state, bar, particle_output)
                stop = stop_after_records is not None and self.k_rec >= stop_after_records
                if self.checkpoint is not None and (
                    self.k_rec % max(1, int(checkpoint_every)) == 0 or stop
                ):
                    self.save()
                if stop:
                    break

    def implicit_chunk(self, st, t_next, t_stage_end):
        """The quasi-static implicit scheme (dem.quasistatic) up to the next record, the stage end
        or the end of the implicit window: physical time, no time or mass scaling. Returns the
        target pressure at the chunk end, the die state and the inertia number (0)."""
        sim, schedule = self.sim, self.schedule
        self.in_implicit = True
        t_b = min(t_next, t_stage_end, self.t_off)
        _implicit_chunk(
            self.qs,
            sim,
            schedule,
            self.t_phys,
            t_b,
            self.die_radius,
            self.mc_step_implicit if self.p.mass_conservation else None,
        )
        self.t_phys = t_b
        T_rate = (st.T_end - st.T_start) / st.duration
        sim.set_temperature(float(schedule.temperature(self.t_phys)), rate=T_rate)
        p_b = float(schedule.pressure(self.t_phys))
        hh, V, top, bot, wall = _die_state(sim, float(sim.walls.radius[2]))
        I = 0.0
        return p_b, hh, V, top, bot, wall, I

    def explicit_chunk(self, k, st, t_next, t_stage_end):
        """One chunk of the explicit scheme: time scaling planned to land on the next record or
        the stage end, temperature and die radius prescribed, the top punch servo ramping the
        pressure, then the time scaling updated from the inertia number of the filtered punch
        rate. Returns the target pressure at the chunk end, the die state and the inertia
        number."""
        sim, schedule, scaling, p = self.sim, self.schedule, self.scaling, self.p
        window = scaling.window
        p_max, servo_band = self.p_max, p.servo_band
        if self.in_implicit:
            # back to the explicit scheme (cooling below T_switch): from rest, the rate window
            # afresh
            self.in_implicit = False
            sim.vel[:] = 0.0
            sim.walls.velocity[:] = 0.0
            window.start(k, self.t_phys, sim.walls.point[1, 2] - sim.walls.point[0, 2], sim.step)
        t_phys = self.t_phys
        # the stage sets an upper bound on the time scaling
        scaling.cap(st.duration / (p.min_steps_per_stage * sim.dt))
        dt = sim.dt
        # land exactly on the record / stage end: this chunk uses a slightly smaller factor s_c
        n, s_c = scaling.plan(min(t_next, t_stage_end) - t_phys, dt)
        T_rate = (st.T_end - st.T_start) / st.duration
        sim.time_scaling = s_c
        T_a = float(schedule.temperature(t_phys))
        T_sw = self.T_sw
        if self.implicit and sim.sprm[S_SWITCHED] == 0.0 and T_rate > 0.0 and T_a < T_sw:
            # the explicit scheme makes the switch (its first step at T_switch: force
            # continuity), one step more, then hands over to the implicit one
            n = max(1, min(n, int(math.floor((T_sw - T_a) / (T_rate * s_c * dt))) + 2))
        sim.set_temperature(T_a, rate=T_rate * s_c)
        # die wall radius at the mid-chunk temperature
        T_mid = T_a + 0.5 * T_rate * s_c * dt * n
        sim.walls.radius[2] = self.R * (1.0 + self.alpha_die * (T_mid - T_ROOM))
        t_b = min(t_phys + s_c * dt * n, t_stage_end)
        p_a, p_b = float(schedule.pressure(t_phys)), float(schedule.pressure(t_b))
        h = sim.walls.point[1, 2] - sim.walls.point[0, 2]
        v_max = (
            3.0
            * p.inertia_target
            / self.d_mean
            * math.sqrt(max(p_a, 0.05 * p_max) / self.rho_s)
            * h
        )
        A_T = math.pi * float(sim.walls.radius[2]) ** 2
        sim.set_servo(
            "top", A_T, p_a, p_b, sim.t, sim.t + n * dt, v_max, servo_band * max(p_max, 1.0)
        )
        t_sim_a = sim.t
        sim.run(n)
        n_dt = sim.t - t_sim_a  # simulated time advanced (the step may adapt inside run())
        if p.mass_conservation:
            self.mc_step(sim, n_dt)
        t_phys = t_phys + s_c * n_dt
        if abs(t_phys - t_stage_end) < max(1e-6 * (t_stage_end - self.b[k]), s_c * max(dt, sim.dt)):
            # the step adapted inside the chunk (a rebuild): the chunk ends within a step of the
            # stage end; snap to it, temperature with it (else the next stage would start from a
            # record past its start taken at this stage's temperature)
            t_phys = t_stage_end
            sim.set_temperature(float(schedule.temperature(t_phys)), rate=T_rate * s_c)
        self.t_phys = t_phys
        hh, V, top, bot, wall = _die_state(sim, float(sim.walls.radius[2]))
        window.add(t_phys, hh, sim.step)  # keeps the last rate_window steps
        rate_phys = window.rate() + self.material.thermal_expansion * abs(T_rate)
        I = inertia_number(
            rate_phys * scaling.factor, self.d_mean, self.rho_s, max(p_b, 0.05 * p_max)
        )
        # a saturated servo (the punch at its speed limit, short of the target by more than twice
        # its band) does not apply the load, and I then measures the punch's speed limit: cut the
        # factor
        short = p_b > 0.0 and p_b - top > 2.0 * servo_band * max(p_max, 1.0)
        scaling.update_from_inertia(I, load_ratio=max(top, 0.0) / p_b if short else None)
        return p_b, hh, V, top, bot, wall, I

    def record(self, st, p_b, hh, V, top, bot, wall, I, bar, particle_output):
        """One record of the dataset at ``t_phys`` in the stage ``st`` (and a particle frame)."""
        sim, material, rec = self.sim, self.material, self.rec
        T_now = sim.temperature()
        state, NM, dv, a = sim.contact_state()
        bonded = state != KV  # every contact that has sintered (dem.sintering states)
        rec.append(
            t=self.t_phys,
            stage=st.name,
            T=T_now,
            p=p_b,
            top=top,
            bottom=bot,
            wall=wall,
            density=self.m_solid / (float(material.theoretical_density(T_now)) * V),
            solid=(sim.solid_volume() - sim.overlap_volume()) / V,
            union=union_solid_fraction(sim, spacing=self.union_spacing),
            growth=self.growth,
            core=core_union_solid_fraction(sim, self.core_margin, spacing=self.union_spacing),
            neck=float(a[bonded].mean()) if bonded.any() else 0.0,
            z=sim.coordination_number(),
            ke=sim.kinetic_energy,
            eel=sim.elastic_energy,
            I=I,
            h=hh,
            st=1.0 if self.in_implicit else self.scaling.factor,  # implicit: physical time
            bonded=int(bonded.sum()),
            steps=sim.step,
        )
        self.k_rec += 1
        if particle_output is not None:
            particle_output.record(sim, self.t_phys, self.k_rec, last=self.k_rec == len(self.t_rec))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(stage=st.name, density=f"{rec['density'][-1]:.4f}", T=f"{T_now:.0f}K")

    def attrs(self, wall_time) -> dict:
        """The dataset attributes: provenance, the numerical options and counts, the stages."""
        p, sim, packing = self.p, self.sim, self.packing
        return provenance(
            "hot_pressing",
            self.material,
            self.contact,
            pressure=self.p_max,
            inertia_target=p.inertia_target,
            mass_scaling=p.mass_scaling,
            mass_scaling_mode=p.mass_scaling_mode,
            mass_scaling_radius=(
                sim.mass_scaling_radius if sim.mass_scaling_radius is not None else 0.0
            ),
            mass_density_factor=sim.mass_density_factor,
            mass_scaling_max=float(sim.mass_factors.max()),
            chunk_steps=int(p.chunk_steps),
            rate_window=int(p.rate_window),
            safety=p.safety,
            n_particles=len(packing.radii),
            die_diameter=2 * self.R,
            seed=packing.seed,
            steps=sim.step,
            wall_time=wall_time,
            neighbor_rebuilds=sim.rebuilds,
            sintering_law=p.sintering_law,
            neck_cap=p.neck_cap,
            mass_conservation=str(p.mass_conservation),
            integrator=p.integrator,
            **(_implicit_attrs(p, self.qs) if self.implicit else {}),
            stage_names=" ".join(self.schedule.names),
            stage_boundaries=" ".join(f"{x:.17g}" for x in self.b),
        )


def _implicit_attrs(p, qs):
    """The implicit scheme's options and counts for the dataset attributes."""
    return {
        "implicit_drag": p.implicit_drag,
        "implicit_tol": p.implicit_tol,
        "implicit_steps": qs.steps,
        "implicit_solves": qs.solves,
        "implicit_rejected": qs.rejected,
        "implicit_jumps": qs.jumps,
        "implicit_new_contacts": qs.new_contacts,
        "implicit_cpu": qs.cpu,
        "implicit_new_patterns": qs.factor.patterns,
        "implicit_refactorisations": qs.factor.refactorisations,
        "implicit_pcg_solves": qs.factor.pcg_solves,
        "implicit_pcg_iterations": qs.factor.pcg_iterations,
        "implicit_solver": "superlu" if quasistatic.qdldl is None else "qdldl",
    }


def _implicit_now(sim, t_phys, t_off):
    """The switch rule of ``numerics.integrator = "implicit"``: the implicit scheme runs once the
    explicit one has made the switch to the Maxwell law (its first step at ``T_switch``, force
    continuity: :mod:`dem.sintering`), while sintering is on, up to ``t_off``
    (:func:`_implicit_end`),
    where the schedule's temperature falls back below ``T_switch``; the explicit scheme does the
    rest
    (loading, heating up to the switch, cooling below it, unloading)."""
    return sim.sprm[S_SWITCHED] != 0.0 and sim.sintering_active and t_phys < t_off * (1 - 1e-12)


def _implicit_chunk(qs, sim, schedule, t_a, t_b, die_radius, after_step):
    """Implicit steps over the process interval ``[t_a, t_b]`` (physical time; the simulation's own
    clock ``sim.t`` runs on from the explicit stages): the prescribed temperature, the die radius
    expanding with it, and the top punch (wall 1) pressure-controlled, its speed an unknown with the
    load ``p(t) pi R_die(T)^2`` on its right-hand side."""
    off = t_a - sim.t
    qs.advance(
        sim,
        sim.t + (t_b - t_a),
        lambda t: float(schedule.temperature(t + off)),
        pressure=lambda t: float(schedule.pressure(t + off)),
        servo_wall=sim.walls.index("top"),
        area=lambda T: math.pi * die_radius(2, T) ** 2,
        wall_radius=die_radius,
        after_step=after_step,
    )


def _implicit_end(schedule, T_switch):
    """The time the implicit window of ``numerics.integrator = "implicit"`` ends: where the
    schedule's
    temperature falls back below ``T_switch`` after having reached it (``inf`` if never)."""
    b = schedule.boundaries
    reached = False
    for k, st in enumerate(schedule.stages):
        if max(st.T_start, st.T_end) >= T_switch:
            reached = True
        if reached and st.T_start >= T_switch > st.T_end:
            return float(b[k] + (st.T_start - T_switch) / (st.T_start - st.T_end) * st.duration)
    return math.inf


hot_pressing = keyword_function(
    run,
    HotPressingParams,
    "hot_pressing",
    """The full hot-pressing protocol in the die (:func:`run` of :class:`HotPressingParams`).

    Without ``schedule``: the paper's protocol at ``pressure``, ``T_sinter`` and ``hold`` with the
    documented default ramps (:meth:`dem.schedule.ProcessSchedule.hot_pressing`).
    """,
    leading=("packing", "material", "contact"),
)


SCHEDULE_KEYS = (
    "pressure",
    "T_sinter",
    "hold",
    "loading_time",
    "heating_rate_K_per_min",
    "cooling_rate_K_per_min",
    "unloading_time",
)


def from_file(v) -> dict:
    """The keyword arguments of :func:`hot_pressing` from a scene file's values ``v``
    (``workflows.scenefile.FileValues``): the packing, the schedule of the [protocol] keys (checked
    against the material), the sintering law and the parameters given."""
    kw = packing_from_file(v)
    pr = v.section("protocol")
    T = pr.get("T_sinter", _D["T_sinter"])
    v.check_sintering_temperature("protocol.T_sinter", T)
    if T <= T_ROOM:  # only with a material whose 0.5 T_m lies below room temperature
        key = (
            "protocol.T_sinter_C" if "protocol.T_sinter" in v.celsius_given else "protocol.T_sinter"
        )
        raise v.fail(key, T, f"must exceed room temperature T_room = {T_ROOM} K, got {T!r} K")
    try:
        kw["schedule"] = HotPressingParams(
            **{k: pr[k] for k in SCHEDULE_KEYS if k in pr}
        ).process_schedule()
    except ValueError as e:  # pragma: no cover - every key is range-checked before
        raise v.fail(None, None, f"protocol: cannot build the hot-pressing schedule: {e}") from None
    given = v.given(HotPressingParams)
    for k in SCHEDULE_KEYS:
        given.pop(k, None)
    kw["sintering_law"] = given.pop("sintering_law", _D["sintering_law"])
    kw["neck_cap"] = given.pop("neck_cap", _D["neck_cap"])
    kw["mass_conservation"] = bool(given.pop("mass_conservation", _D["mass_conservation"]))
    kw.update({k: given.pop(k) for k in ("safety", "mass_scaling", "n_output") if k in given})
    kw.update(given)
    return kw


def table(ds):
    """Columns (name, values), one row per record: time, stage, T, p, punch stress, density, neck,
    bonds."""
    return [
        ("time [s]", ds["time"].values),
        ("stage", ds["stage"].values.astype(str)),
        ("temperature [K]", ds["temperature"].values),
        ("target pressure [Pa]", ds["pressure"].values),
        ("top punch stress [Pa]", ds["punch_stress_top"].values),
        ("relative density", ds["relative_density"].values),
        ("mean neck radius [m]", ds["mean_neck_radius"].values),
        ("bonded contacts", ds["bonded_contacts"].values),
    ]
