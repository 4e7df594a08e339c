"""The DEM simulation object: particle state (structure of arrays), cell, walls, neighbour list,
the run loop with its failure handling, and the measures of the last step. Scenes build one and
drive it; the heavy lifting is in :mod:`dem.kernels`.

Its state is one :class:`dem.state.SimState` (``sim.state``; every field is also an attribute,
``sim.pos is sim.state.pos``). :class:`Simulation` is put together from parts that each live in
their own module, hold that same state and name the fields they read and write:

- ``sim.thermal_control``, :class:`dem.thermal.Thermal`: temperature, thermal expansion and the
  sintering stage;
- ``sim.step_control``, :class:`dem.step_control.StepControl`: the critical and the damped
  (spectral) step limits;
- ``sim.driving``, :class:`dem.driving.Driving`: walls, the wall pressure servo, the cell velocity
  gradient and stress servo;
- ``sim.checkpointing``, :class:`dem.checkpoint.Checkpointing`: snapshots, checkpoints and failure
  dumps.

The parts' public methods are methods of the simulation as well (``sim.set_temperature`` is
``sim.thermal_control.set_temperature``).
"""

from __future__ import annotations

import functools
import math
import time as _time
from dataclasses import dataclass

import numba
import numpy as np

from . import kernels as K
from . import layout
from . import sintering as SN
from . import state as ST
from .checkpoint import Checkpointing
from .contact_laws import ELASTIC_MODELS
from .driving import Driving, Walls
from .material import T_ROOM, Material
from .neighbors import _wrap, build_neighbor_list, image_shifts, transfer_history
from .step_control import (
    DT_COLLAPSE,
    SPECTRAL_FRACTION,
    SPECTRAL_ITERS,  # noqa: F401 - re-exported
    SPECTRAL_ITERS_FIRST,  # noqa: F401
    StepControl,
    per_particle_mass_factors,
)
from .thermal import Thermal, sintering_law  # noqa: F401
from .threads import POLICY as THREADS

__all__ = [
    "ContactModel",
    "Simulation",
    "SimulationError",
    "Walls",
    "per_particle_mass_factors",
    "sintering_law",
    "DT_COLLAPSE",
    "SPECTRAL_FRACTION",
    "SETTLE_FORCE_RATIO",
]

# an assembly counts as at rest (packing generation) when its unbalanced-force ratio
# (:meth:`Simulation.unbalanced_force_ratio`) is below this, the usual threshold of YADE and PFC
SETTLE_FORCE_RATIO = 0.01


class SimulationError(RuntimeError):
    """A run that went bad (NaN, runaway kinetic energy). ``step``, ``time``, ``cause`` and the path
    of the saved last good state (``state_path``) are attributes."""

    def __init__(self, cause, step, time, state_path):
        self.cause, self.step, self.time, self.state_path = cause, step, time, state_path
        saved = f"last good state saved to {state_path}" if state_path else "no state saved"
        super().__init__(f"simulation stopped at step {step} (t = {time:.6e} s): {cause}; {saved}")


@dataclass
class ContactModel:
    """Contact-law choices of SPEC 3.1 for a scene.

    ``elastic``: ``"hertz"`` (Eq. 5) or ``"linear"`` (Eqs. 2-3). ``friction``/``damping_ratio``
    default to the material's values. ``rotation`` defaults to on exactly when friction is on
    (without tangential forces there are no moments).
    """

    elastic: str = "hertz"
    friction: float | None = None
    damping_ratio: float | None = None
    rotation: bool | None = None

    def __post_init__(self):
        if self.elastic not in ELASTIC_MODELS:
            raise ValueError(
                f"contact.elastic must be one of {sorted(ELASTIC_MODELS)}, got {self.elastic!r}"
            )
        if self.friction is not None and (not np.isfinite(self.friction) or self.friction < 0):
            raise ValueError(f"contact.friction must be >= 0, got {self.friction!r}")
        if self.damping_ratio is not None and (
            not np.isfinite(self.damping_ratio) or self.damping_ratio < 0
        ):
            raise ValueError(f"contact.damping_ratio must be >= 0, got {self.damping_ratio!r}")

    def resolved(self, material: Material) -> "ContactModel":
        mu = material.friction if self.friction is None else self.friction
        xi = material.damping_ratio if self.damping_ratio is None else self.damping_ratio
        rot = (mu > 0) if self.rotation is None else bool(self.rotation)
        return ContactModel(self.elastic, mu, xi, rot)

    def params(self, material: Material) -> tuple:
        """The kernels' contact-law parameters, slot by slot as :mod:`dem.layout` names them
        (``P_*``).

        Parameters
        ----------
        material : Material

        Returns
        -------
        tuple of float
            ``N_PRM`` values: moduli [Pa], damping ratio and friction coefficient [-].
        """
        c = self.resolved(material)
        p = [0.0] * layout.N_PRM
        p[layout.P_E_STAR], p[layout.P_G_STAR] = material.E_star, material.G_star
        p[layout.P_E], p[layout.P_BETA] = material.youngs_modulus, material.stiffness_scaling
        p[layout.P_XI], p[layout.P_MU] = c.damping_ratio, c.friction
        p[layout.P_E_STAR_WALL], p[layout.P_G_STAR_WALL] = (
            material.E_star_wall,
            material.G_star_wall,
        )
        return tuple(p)


def _particle_arrays(positions, radii):
    """Positions (N, 3) and radii (N,) as fresh float arrays, checked: same length, at least one
    particle, finite positions, finite radii > 0."""
    pos = np.ascontiguousarray(positions, dtype=float).reshape(-1, 3).copy()
    rad = np.ascontiguousarray(radii, dtype=float).reshape(-1).copy()
    if pos.shape[0] != rad.shape[0]:
        raise ValueError(f"positions ({pos.shape[0]}) and radii ({rad.shape[0]}) differ in length")
    if pos.shape[0] < 1:
        raise ValueError("a simulation needs at least one particle")
    if not np.all(np.isfinite(pos)):
        raise ValueError("positions contain non-finite values")
    if np.any(~np.isfinite(rad)) or np.any(rad <= 0):
        k = int(np.nonzero(~(np.isfinite(rad) & (rad > 0)))[0][0])
        raise ValueError(f"particle radius must be > 0, got {float(rad[k])!r} (particle {k})")
    return pos, rad


def _check_numerics(mass_scaling, safety):
    """``numerics.mass_scaling`` > 0 and ``numerics.safety`` in (0, 1)."""
    for key, v in (("mass_scaling", mass_scaling), ("safety", safety)):
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"numerics.{key} must be > 0, got {v!r}")
    if safety >= 1.0:
        raise ValueError(
            f"numerics.safety must be < 1 (fraction of the critical step), got {safety!r}"
        )


def _mass_factors(rad, mass_scaling: float, mode, radius):
    """The mass scaling of SPEC 4 per particle.

    Parameters
    ----------
    rad : (N,) float
        Radii [m].
    mass_scaling : float
        ``s_m``.
    mode : str
        ``"uniform"`` or ``"per_particle"`` (:func:`per_particle_mass_factors`).
    radius : float or None
        ``r_ref`` [m] of the per-particle mode; default the mean radius.

    Returns
    -------
    r_ref : float or None
        The reference radius in use (``None`` in the uniform mode) [m].
    factors : (N,) float
        The factor on each particle's mass and moment of inertia.
    """
    if mode not in ("uniform", "per_particle"):
        raise ValueError(
            f"numerics.mass_scaling_mode must be 'uniform' or 'per_particle', got {mode!r}"
        )
    if mode == "per_particle":
        r_ref = float(np.mean(rad)) if radius is None else float(radius)
        if not np.isfinite(r_ref) or r_ref <= 0:
            raise ValueError(f"numerics.mass_scaling_radius must be > 0, got {radius!r}")
        return r_ref, mass_scaling * per_particle_mass_factors(rad, r_ref)
    if radius is not None:
        raise ValueError(
            "numerics.mass_scaling_radius is only used with mass_scaling_mode = 'per_particle'"
        )
    return None, np.full(len(rad), mass_scaling)


def _skin(rad, skin):
    """The Verlet skin [m]: ``skin``, default 0.2 r_min; checked > 0."""
    value = 0.2 * float(rad.min()) if skin is None else float(skin)
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"numerics.skin must be > 0, got {skin!r}")
    return value


def _initial_state(pos, rad, material, contact, H, periodic, walls, numerics, velocities):
    """The state of a new simulation at rest at room temperature, with an empty pair list.

    ``numerics``: ``mass_scaling``, ``mass_scaling_mode``, ``mass_scaling_radius``,
    ``mass_factors``, ``safety``, ``hertz_reference_overlap`` and ``skin`` (checked values).
    """
    resolved = contact.resolved(material)
    walls = walls if walls is not None else Walls()
    # temperature: (alpha, T_0, T_a, t_a, T_rate) -> T(t) = T_a + T_rate (t - t_a)
    thermal = np.zeros(layout.N_THERMAL)
    thermal[layout.TH_ALPHA] = material.thermal_expansion
    thermal[layout.TH_T0] = thermal[layout.TH_TA] = T_ROOM
    mass0 = material.density * 4.0 / 3.0 * np.pi * rad**3
    mass = mass0 * numerics["mass_factors"]
    # off (SV_WALL < 0); area, band and relaxation 1 keep it finite
    servo = np.zeros(layout.N_SERVO)
    servo[[layout.SV_WALL, layout.SV_AREA, layout.SV_BAND, layout.SV_ALPHA]] = (-1.0, 1.0, 1.0, 1.0)
    friction_on = resolved.friction > 0
    nw = len(walls.kind)
    return ST.SimState(
        material=material,
        contact=resolved,
        model=ELASTIC_MODELS[resolved.elastic],
        prm=np.array(contact.params(material), dtype=float),
        thermal=thermal,
        friction_on=friction_on,
        H=np.ascontiguousarray(H, dtype=float).copy(),
        periodic=np.array(periodic, dtype=np.bool_),
        L=np.zeros((3, 3)),
        cservo=np.zeros(K.N_CSERVO),
        walls=walls,
        servo=servo,
        wforce=np.zeros((nw, layout.N_WFORCE)),
        wall_ft=np.zeros((len(rad), nw, 3)) if friction_on else None,
        pos=pos,
        vel=(
            np.zeros_like(pos)
            if velocities is None
            else np.array(velocities, dtype=float).reshape(-1, 3)
        ),
        omega=np.zeros_like(pos) if resolved.rotation else None,
        radius=rad.copy(),  # current radii r_0 (1 + alpha (T - T_0)), updated by the kernel
        radius0=rad,  # radii at T_0
        mass=mass,
        inertia=0.4 * mass * rad**2,
        ext_force=np.zeros_like(pos),
        force=np.zeros_like(pos),
        torque=np.zeros_like(pos),
        S=np.zeros((3, 3)),
        diag=np.zeros(K.N_DIAG),
        work=np.zeros((2, len(rad))),
        Sc=np.zeros((3, 3)),
        # mass-weighted mean mass factor: the scaled density of the assembly is rho * this
        mass_density_factor=(
            numerics["mass_scaling"]
            if numerics["mass_scaling_mode"] == "uniform"
            else float(mass.sum() / mass0.sum())
        ),
        **numerics,
    )


def _forward(part: str, method):
    """A method of :class:`Simulation` that calls ``method`` of its part ``part``."""

    @functools.wraps(method)
    def forwarded(self, *args, **kwargs):
        return method(getattr(self, part), *args, **kwargs)

    return forwarded


def _forward_property(part: str, prop: property):
    """A property of :class:`Simulation` that is the property ``prop`` of its part ``part``."""

    def get(self):
        return prop.fget(getattr(self, part))

    def set_(self, value):
        prop.fset(getattr(self, part), value)

    return property(get, set_ if prop.fset is not None else None, doc=prop.__doc__)


@ST.share_fields
class Simulation:
    """A DEM assembly ready to integrate.

    Parameters
    ----------
    positions, radii : (N,3), (N,) arrays [m]
    material : Material
    contact : ContactModel
    H : (3,3) cell matrix (columns = cell vectors, origin 0). For walled scenes a bounding box.
    periodic : three booleans
    walls : Walls or None
    mass_scaling : factor ``s_m`` on every mass and moment of inertia (SPEC 4)
    mass_scaling_mode : ``"uniform"`` (default: every mass times ``s_m``) or ``"per_particle"``:
        particle ``i`` gets ``m_i' = s_m m_i max(1, (r_ref / r_i)^2)`` (see
        :func:`per_particle_mass_factors`):
        the particles smaller than ``r_ref``, which set the critical step, are scaled up most, so
        that each has the critical step (and local inertia time) of an unscaled ``r_ref`` particle
    mass_scaling_radius : ``r_ref`` [m] of the per-particle mode (default: the mean radius)
    safety : time step as a fraction of the critical step ``2 sqrt(m_eff/k_n)`` of the stiffest
        contact; the adaptive step is also kept below ``SPECTRAL_FRACTION`` (0.8) of the damped
        limit of the whole assembly (:meth:`spectral_step`), re-estimated after every kernel call.
        That second limit bites where many stiff damped contacts cage a particle (large necks at
        high density, bonded contacts in cooling), not in loose or lightly loaded packings
    dt : fixed step [s]; must not exceed the critical step (checked at the start) nor the damped
        assembly limit (checked after every kernel call: the run stops with a SimulationError)
    skin : Verlet skin [m]; default 0.2 r_min
    overlap_limit : largest initial overlap / r_eff accepted (default 0.05)
    hertz_reference_overlap : overlap / r_eff used to bound the Hertz stiffness for the critical
        step before contacts are that deep (default 0.01, i.e. above 50 MPa compaction overlaps)
    failure_path : where the last good state is written if the run goes bad
    """

    def __init__(
        self,
        positions,
        radii,
        material: Material,
        contact: ContactModel,
        *,
        H,
        periodic,
        walls: Walls | None = None,
        mass_scaling: float = 1.0,
        mass_scaling_mode: str = "uniform",
        mass_scaling_radius: float | None = None,
        safety: float = 0.2,
        dt: float | None = None,
        skin: float | None = None,
        overlap_limit: float = 0.05,
        hertz_reference_overlap: float = 0.01,
        failure_path: str | None = None,
        velocities=None,
    ):
        pos, rad = _particle_arrays(positions, radii)
        _check_numerics(mass_scaling, safety)
        r_ref, factors = _mass_factors(
            rad, float(mass_scaling), mass_scaling_mode, mass_scaling_radius
        )
        numerics = dict(
            mass_scaling=float(mass_scaling),
            mass_scaling_mode=mass_scaling_mode,
            mass_scaling_radius=r_ref,
            mass_factors=factors,
            safety=float(safety),
            hertz_reference_overlap=float(hertz_reference_overlap),
            skin=_skin(rad, skin),
        )
        self.state = _initial_state(
            pos, rad, material, contact, H, periodic, walls, numerics, velocities
        )
        # the parts, each on the same state
        self.thermal_control = Thermal(self.state)
        self.step_control = StepControl(self.state)
        self.driving = Driving(self.state)
        self.checkpointing = Checkpointing(self.state, failure_path)
        self._rebuild()
        self._check_initial_overlaps(overlap_limit)
        self._start_step_control(dt)

    def _start_step_control(self, dt):
        """The power-iteration start vectors of the spectral step estimate and the first step:
        ``dt``, checked against the critical step, or ``safety`` times the critical step."""
        # power-iteration vectors of the spectral step estimate (warm starts; part of the state)
        x0 = np.random.default_rng(20261214).standard_normal(3 * len(self.radius))
        self.spectral_x0 = x0 / np.linalg.norm(x0)
        self.spectral_xk = self.spectral_x0.copy()
        self.spectral_xc = self.spectral_x0.copy()
        self.dt_critical = self.critical_step()
        if dt is None:
            self.dt = self.safety * self.dt_critical
            self.fixed_dt = False
        else:
            if not np.isfinite(dt) or dt <= 0:
                raise ValueError(f"numerics.dt must be > 0, got {dt!r}")
            if dt > self.dt_critical:
                raise ValueError(
                    f"numerics.dt = {dt:.4e} s exceeds the critical step {self.dt_critical:.4e} s "
                    f"(2 sqrt(m_eff/k_n) on the stiffest contact)"
                )
            self.dt = float(dt)
            self.fixed_dt = True

    # -- the parts' methods on the simulation (each part works on self.state) --------------------
    # temperature and sintering (dem.thermal)
    temperature = _forward("thermal_control", Thermal.temperature)
    set_temperature = _forward("thermal_control", Thermal.set_temperature)
    enable_sintering = _forward("thermal_control", Thermal.enable_sintering)
    contact_state = _forward("thermal_control", Thermal.contact_state)
    time_scaling = _forward_property("thermal_control", Thermal.time_scaling)
    sintering_law = _forward_property("thermal_control", Thermal.sintering_law)
    neck_cap = _forward_property("thermal_control", Thermal.neck_cap)
    sintering_active = _forward_property("thermal_control", Thermal.sintering_active)
    # step limits (dem.step_control)
    critical_step = _forward("step_control", StepControl.critical_step)
    spectral_step = _forward("step_control", StepControl.spectral_step)
    # walls and cell controls (dem.driving)
    set_velocity_gradient = _forward("driving", Driving.set_velocity_gradient)
    set_servo = _forward("driving", Driving.set_servo)
    clear_servo = _forward("driving", Driving.clear_servo)
    set_cell_stress_control = _forward("driving", Driving.set_cell_stress_control)
    clear_cell_stress_control = _forward("driving", Driving.clear_cell_stress_control)
    mean_cell_stress = _forward("driving", Driving.mean_cell_stress)
    cell_stress = _forward_property("driving", Driving.cell_stress)
    # state copies (dem.checkpoint)
    snapshot = _forward("checkpointing", Checkpointing.snapshot)
    restore = _forward("checkpointing", Checkpointing.restore)
    checkpoint_dataset = _forward("checkpointing", Checkpointing.checkpoint_dataset)
    save_checkpoint = _forward("checkpointing", Checkpointing.save_checkpoint)
    restore_checkpoint = _forward("checkpointing", Checkpointing.restore_checkpoint)
    _save_failure = _forward("checkpointing", Checkpointing.save_failure)
    # the state's fields are attributes (ST.share_fields); these two go by the run loop's names
    _km_seen = ST.SharedField("km_seen")
    _last_contacts = ST.SharedField("last_contacts")

    @property
    def failure_path(self):
        """Where the last good state is written when a run goes bad (None: the temporary
        folder)."""
        return self.checkpointing.failure_path

    @failure_path.setter
    def failure_path(self, path):
        self.checkpointing.failure_path = path

    # -- kernel state ---------------------------------------------------------------------------
    def kernel_state(self):
        """The arrays of this simulation grouped as the kernels take them (:mod:`dem.layout`).

        The structures hold the live arrays (no copies); they are built for each kernel call, since
        a neighbour-list rebuild or a restore replaces arrays.

        Returns
        -------
        tuple
            ``(Particles, Cell, Pairs, Walls, Laws, Scratch)``.
        """
        return ST.kernel_state(self.state)

    # -- neighbour list and history ----------------------------------------------------------
    @property
    def ft(self):
        return self.hist[:, SN.H_FT : SN.H_FT + 3] if self.friction_on else None

    def rebuild_neighbor_list(self):
        """Rebuild the neighbour list now (between runs; e.g. after the radii grew,
        :mod:`dem.mass_conservation`), keeping the last step's contacts for the step control as
        :meth:`run` does."""
        self._last_contacts = (self.pi, self.pj, self.Fc)
        self._rebuild()

    def _rebuild(self):
        if self.periodic.any():
            _wrap(self.pos, self.H, np.linalg.inv(self.H), self.periodic)
        pi, pj, shift = build_neighbor_list(self.pos, self.radius, self.H, self.periodic, self.skin)
        n = len(self.radius)
        if self.sprm is not None and len(self.pi):
            # bonded contacts stay listed however far they are stretched
            bonded = self.hist[:, SN.H_STATE] != SN.KV
            if bonded.any():
                keys = pi * n + pj
                bi, bj = self.pi[bonded], self.pj[bonded]
                missing = ~np.isin(bi * n + bj, keys)
                if missing.any():
                    pi = np.concatenate([pi, bi[missing]])
                    pj = np.concatenate([pj, bj[missing]])
                    order = np.argsort(pi * n + pj, kind="stable")
                    pi, pj = pi[order], pj[order]
                    shift = image_shifts(self.pos, self.H, self.periodic, pi, pj)
        if (self.friction_on or self.sprm is not None) and len(self.pi):
            self.hist = transfer_history(self.pi, self.pj, self.hist, pi, pj, n)
        else:
            self.hist = np.zeros((len(pi), SN.N_HIST_FT if self.sprm is None else SN.N_HIST))
        self.pi, self.pj, self.shift = pi, pj, shift
        self.adj_start, self.adj_ent = K.build_adjacency(len(self.radius), pi, pj)
        m = len(pi)
        self.Fc = np.zeros((m, 3))
        self.Tc = np.zeros((m, 6))
        self.kmc = np.zeros(m)
        self.pos_ref = self.pos.copy()
        self.H_ref = self.H.copy()
        self.rebuilds += 1

    def _check_initial_overlaps(self, limit):
        if limit is None:
            return
        d = self.pair_overlaps()
        if len(d) and d.max() > limit:
            k = int(np.argmax(d))
            raise ValueError(
                f"initial overlap of particles {self.pi[k]} and {self.pj[k]} is {d[k]:.4f} r_eff, "
                f"above the limit numerics.overlap_limit = {limit}"
            )
        for w in range(len(self.walls.kind)):
            dw = self.wall_overlaps(w)
            if len(dw) and dw.max() > limit:
                p = int(np.argmax(dw))
                raise ValueError(
                    f"initial overlap of particle {p} with wall {self.walls.names[w]!r} is "
                    f"{dw[p]:.4f} r, above the limit numerics.overlap_limit = {limit}"
                )

    def branch_vectors(self):
        """Minimum-image branch vectors ``x_j - x_i`` of the listed pairs, shape (M, 3)
        (:func:`dem.state.branch_vectors`)."""
        return ST.branch_vectors(self.state)

    def pair_overlaps(self):
        """Overlap / r_eff of every listed pair (negative: gap; :func:`dem.state.pair_overlaps`)."""
        return ST.pair_overlaps(self.state)

    def wall_overlaps(self, w):
        """Overlap / r of every particle with wall ``w`` (negative: gap;
        :func:`dem.state.wall_overlaps`)."""
        return ST.wall_overlaps(self.state, w)

    def run(self, nsteps, ke_limit=None):
        """Advance ``nsteps`` steps, rebuilding the neighbour list and adapting the step as needed.

        ``ke_limit`` [J]: kinetic energy above which the run counts as blown up; default
        1e3 times (kinetic + elastic energy at the start of each chunk, floored by the energy of
        the assembly moving at 1 m/s).
        """
        done = 0
        M = float(self.mass.sum())
        t0 = _time.perf_counter()
        while done < nsteps:
            chunk = nsteps - done
            sintering = self.sintering_active
            if self.sprm is not None and self.thermal[layout.TH_RATE] != 0.0:
                # end the chunk where the temperature crosses the switch, so that the compiled
                # variant (friction and rotation off while sintering) matches the stage
                T_now, Ts = self.temperature(), self.sprm[SN.S_T_SWITCH]
                rate = self.thermal[layout.TH_RATE]
                if (rate > 0 and T_now < Ts) or (rate < 0 and T_now >= Ts):
                    k_cross = int(math.floor((Ts - T_now) / (rate * self.dt))) + 1
                    if 0 < k_cross < chunk:
                        chunk = k_cross
            ft = None if sintering else self.ft
            omega = None if sintering else self.omega
            wall_ft = None if sintering else self.wall_ft
            snap = self.snapshot()
            lim = ke_limit
            if lim is None:
                lim = 1e3 * max(self.diag[K.D_KE] + self.diag[K.D_EEL], 0.5 * M * 1.0)
            # the thread count from the host's idle cores (dem.threads; the result does not depend
            # on
            # it); a call on one thread takes the kernel's plain-loop variant (the same bits): it
            # compiles in about half the time, and on one thread it is faster than the parallel one
            # (its pairs add their forces to the particles as they go)
            threads = THREADS.choose(numba.get_num_threads())
            parallel = None if threads == 1 else K.PARALLEL
            k, t, code = THREADS.call_on(
                threads,
                K.advance,
                layout.Stepping(
                    chunk,
                    self.t,
                    self.dt,
                    self.skin,
                    lim,
                    math.exp(-self.background_damping * self.dt),
                ),
                *self.kernel_state(),
                omega,
                ft,
                wall_ft,
                self.sprm,
                parallel,
            )
            self.t = t
            self.step += k
            done += k
            if code == K.NAN or code == K.RUNAWAY:
                cause = (
                    "non-finite positions or energy (NaN)"
                    if code == K.NAN
                    else f"runaway kinetic energy ({self.diag[K.D_KE]:.3e} J > limit {lim:.3e} J)"
                )
                path = self._save_failure(snap, cause)
                self.wall_time += _time.perf_counter() - t0
                raise SimulationError(cause, self.step, self.t, path)
            self._km_seen = float(self.diag[K.D_KM])  # stiffest contact of the last step
            dt_spec = (
                self.spectral_step()
            )  # on the contacts of the last step, before a rebuild clears them
            if code == K.REBUILD:
                self._last_contacts = (self.pi, self.pj, self.Fc)  # the rebuild replaces them
                self._rebuild()
            else:
                self._last_contacts = None
            if sintering and not self.sintering_active and self.omega is not None:
                self.omega[:] = 0.0  # rotation resumes from rest after sintering
            if not self.fixed_dt:
                self.dt = min(self.safety * self.critical_step(), SPECTRAL_FRACTION * dt_spec)
                if self.dt < DT_COLLAPSE * self.safety * self.dt_critical:
                    speed = np.sqrt(np.sum(self.vel**2, axis=1))
                    p = int(np.argmax(speed))
                    cause = (
                        f"time step collapsed to {self.dt:.3e} s, below {DT_COLLAPSE:g} of the "
                        "initial "
                        f"{self.safety * self.dt_critical:.3e} s: a contact went unstable "
                        "(stiffest "
                        f"k_n/m_eff {self._km_seen:.3e} 1/s^2; particle {p} at {speed[p]:.3e} "
                        "m/s); "
                        "a smaller step may run: lower numerics.safety (e.g. 0.1)"
                    )
                    path = self._save_failure(snap, cause)
                    self.wall_time += _time.perf_counter() - t0
                    raise SimulationError(cause, self.step, self.t, path)
            elif self._km_seen > 0 and self.dt > min(2.0 / math.sqrt(self._km_seen), dt_spec):
                path = self._save_failure(snap, "step above critical")
                raise SimulationError(
                    f"fixed step {self.dt:.3e} s exceeds the critical step: "
                    f"{2.0 / math.sqrt(self._km_seen):.3e} s of the stiffest contact, "
                    f"{dt_spec:.3e} s of the damped assembly (Simulation.spectral_step)",
                    self.step,
                    self.t,
                    path,
                )
        self.wall_time += _time.perf_counter() - t0
        return self

    # -- measures -------------------------------------------------------------------------------
    @property
    def kinetic_energy(self):
        return float(self.diag[K.D_KE])

    @property
    def elastic_energy(self):
        return float(self.diag[K.D_EEL])

    @property
    def n_contacts(self):
        return int(self.diag[K.D_NC])

    @property
    def n_wall_contacts(self):
        return int(self.diag[K.D_NW])

    def unbalanced_force_ratio(self):
        """Mean ``|net force|`` on the particles that carry a contact force, over the mean
        ``|contact force|`` of the loaded particle pairs, at the last step (the unbalanced-force
        ratio of YADE and PFC): 0 in static equilibrium, about 1 in a collision-dominated flow.
        Particles without loaded pair contacts (rattlers, or particles that touch only walls) do not
        enter, so their motion cannot keep an assembly from counting as settled. ``nan`` before
        any pair contact carries force."""
        pi, pj, Fc = self._last_contacts or (self.pi, self.pj, self.Fc)
        f = np.sqrt(np.einsum("ij,ij->i", Fc, Fc))
        loaded = f > 0.0
        if not np.any(loaded):
            return math.nan
        carrier = np.zeros(len(self.radius), dtype=bool)
        carrier[pi[loaded]] = True
        carrier[pj[loaded]] = True
        net = np.sqrt(np.einsum("ij,ij->i", self.force[carrier], self.force[carrier]))
        return float(net.mean() / f[loaded].mean())

    def coordination_number(self):
        """Mean number of particle-particle contacts per particle, ``2 N_c / N``."""
        return 2.0 * self.diag[K.D_NC] / len(self.radius)

    def love_weber(self, volume):
        """Love-Weber stress ``(1/V) sum f (x) l`` (tension positive) of the last force
        evaluation."""
        return self.S / volume

    def cell_volume(self):
        """``|det H|`` [m^3]."""
        return ST.cell_volume(self.state)

    def solid_volume(self):
        return float(np.sum(4.0 / 3.0 * np.pi * self.radius**3))

    def overlap_volume(self):
        """Volume counted twice by overlapping spheres: the lenses of overlapping pairs,
        ``pi (r_i + r_j - d)^2 (d^2 + 2 d (r_i + r_j) - 3 (r_i - r_j)^2) / (12 d)``, plus the caps
        cut
        off by walls, ``pi h^2 (3 r - h) / 3`` (the die wall treated as locally plane)."""
        v = 0.0
        if len(self.pi):
            d = np.linalg.norm(self.branch_vectors(), axis=1)
            ri, rj = self.radius[self.pi], self.radius[self.pj]
            h = ri + rj - d
            k = (h > 0) & (d > np.abs(ri - rj))
            v += float(
                np.sum(
                    np.pi
                    * h[k] ** 2
                    * (d[k] ** 2 + 2 * d[k] * (ri[k] + rj[k]) - 3 * (ri[k] - rj[k]) ** 2)
                    / (12 * d[k])
                )
            )
        for w in range(len(self.walls.kind)):
            h = self.wall_overlaps(w) * self.radius
            k = h > 0
            r = self.radius[k]
            v += float(np.sum(np.pi * h[k] ** 2 * (3 * r - h[k]) / 3))
        return v
