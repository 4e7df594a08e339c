"""The DEM simulation object: particle state (structure of arrays), cell, walls, neighbour list,
the run loop with its failure handling, and the measures of the last step. Scenes build one and
drive it; the heavy lifting is in :mod:`dem.kernels`.

:class:`Simulation` is put together from parts that each live in their own module:

- :mod:`dem.thermal`: temperature, thermal expansion and the sintering stage;
- :mod:`dem.step_control`: the critical and the damped (spectral) step limits;
- :mod:`dem.driving`: walls, the wall pressure servo, the cell velocity gradient and stress servo;
- :mod:`dem.checkpoint`: snapshots, checkpoints and failure dumps.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass

import numba
import numpy as np

from . import kernels as K
from . import layout
from . import sintering as SN
from .checkpoint import Checkpointing
from .contact_laws import ELASTIC_MODELS
from .driving import Driving, Walls
from .material import T_ROOM, Material
from .neighbors import _wrap, build_neighbor_list, transfer_history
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


class Simulation(Thermal, StepControl, Driving, Checkpointing):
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
        pos = np.ascontiguousarray(positions, dtype=float).reshape(-1, 3).copy()
        rad = np.ascontiguousarray(radii, dtype=float).reshape(-1).copy()
        if pos.shape[0] != rad.shape[0]:
            raise ValueError(
                f"positions ({pos.shape[0]}) and radii ({rad.shape[0]}) differ in length"
            )
        if pos.shape[0] < 1:
            raise ValueError("a simulation needs at least one particle")
        if not np.all(np.isfinite(pos)):
            raise ValueError("positions contain non-finite values")
        if np.any(~np.isfinite(rad)) or np.any(rad <= 0):
            k = int(np.nonzero(~(np.isfinite(rad) & (rad > 0)))[0][0])
            raise ValueError(f"particle radius must be > 0, got {float(rad[k])!r} (particle {k})")
        for key, v in (("mass_scaling", mass_scaling), ("safety", safety)):
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"numerics.{key} must be > 0, got {v!r}")
        if safety >= 1.0:
            raise ValueError(
                f"numerics.safety must be < 1 (fraction of the critical step), got {safety!r}"
            )
        self.material = material
        self.contact = contact.resolved(material)
        self.model = ELASTIC_MODELS[self.contact.elastic]
        self.prm = np.array(contact.params(material), dtype=float)
        self.H = np.ascontiguousarray(H, dtype=float).copy()
        self.periodic = np.array(periodic, dtype=np.bool_)
        self.walls = walls if walls is not None else Walls()
        self.mass_scaling = float(mass_scaling)
        if mass_scaling_mode not in ("uniform", "per_particle"):
            raise ValueError(
                "numerics.mass_scaling_mode must be 'uniform' or 'per_particle', got "
                f"{mass_scaling_mode!r}"
            )
        self.mass_scaling_mode = mass_scaling_mode
        if mass_scaling_mode == "per_particle":
            self.mass_scaling_radius = (
                float(np.mean(rad)) if mass_scaling_radius is None else float(mass_scaling_radius)
            )
            if not np.isfinite(self.mass_scaling_radius) or self.mass_scaling_radius <= 0:
                raise ValueError(
                    f"numerics.mass_scaling_radius must be > 0, got {mass_scaling_radius!r}"
                )
            self.mass_factors = self.mass_scaling * per_particle_mass_factors(
                rad, self.mass_scaling_radius
            )
        else:
            if mass_scaling_radius is not None:
                raise ValueError(
                    "numerics.mass_scaling_radius is only used with mass_scaling_mode = "
                    "'per_particle'"
                )
            self.mass_scaling_radius = None
            self.mass_factors = np.full(len(rad), self.mass_scaling)
        self.safety = float(safety)
        self.hertz_reference_overlap = float(hertz_reference_overlap)
        self.pos = pos
        self.radius0 = rad  # radii at T_0
        self.radius = rad.copy()  # current radii r_0 (1 + alpha (T - T_0)), updated by the kernel
        # temperature: (alpha, T_0, T_a, t_a, T_rate) -> T(t) = T_a + T_rate (t - t_a)
        self.thermal = np.zeros(layout.N_THERMAL)
        self.thermal[layout.TH_ALPHA] = material.thermal_expansion
        self.thermal[layout.TH_T0] = self.thermal[layout.TH_TA] = T_ROOM
        self.sprm = None  # sintering parameters, see enable_sintering()
        self.vel = (
            np.zeros_like(pos)
            if velocities is None
            else np.array(velocities, dtype=float).reshape(-1, 3)
        )
        mass = material.density * 4.0 / 3.0 * np.pi * rad**3
        self.mass = mass * self.mass_factors
        # mass-weighted mean mass factor: the scaled density of the assembly is rho * this
        self.mass_density_factor = (
            self.mass_scaling
            if mass_scaling_mode == "uniform"
            else float(self.mass.sum() / mass.sum())
        )
        self.inertia = 0.4 * self.mass * rad**2
        self.omega = np.zeros_like(pos) if self.contact.rotation else None
        self.ext_force = np.zeros_like(pos)
        self.L = np.zeros((3, 3))
        self.t = 0.0
        self.step = 0
        self.skin = 0.2 * float(rad.min()) if skin is None else float(skin)
        if not np.isfinite(self.skin) or self.skin <= 0:
            raise ValueError(f"numerics.skin must be > 0, got {skin!r}")
        self.failure_path = failure_path
        self.servo = np.zeros(
            layout.N_SERVO
        )  # off (SV_WALL < 0); area, band and relaxation 1 keep it finite
        self.servo[[layout.SV_WALL, layout.SV_AREA, layout.SV_BAND, layout.SV_ALPHA]] = (
            -1.0,
            1.0,
            1.0,
            1.0,
        )
        self.cservo = np.zeros(K.N_CSERVO)
        self._Sc = np.zeros((3, 3))
        self.friction_on = self.contact.friction > 0
        nw = len(self.walls.kind)
        self.wall_ft = np.zeros((len(rad), nw, 3)) if self.friction_on else None
        self.force = np.zeros_like(pos)
        self.torque = np.zeros_like(pos)
        self.wforce = np.zeros((nw, layout.N_WFORCE))
        self.work = np.zeros((2, len(rad)))
        self.S = np.zeros((3, 3))
        self.diag = np.zeros(K.N_DIAG)
        self.rebuilds = 0
        self._last_contacts = None  # (pi, pj, Fc) of the last step when a rebuild replaced them
        self.pi = np.zeros(0, dtype=np.int64)
        self.pj = np.zeros(0, dtype=np.int64)
        self.hist = np.zeros((0, 3))
        self._rebuild()
        self._check_initial_overlaps(overlap_limit)
        self._km_seen = 0.0
        # power-iteration vectors of the spectral step estimate (warm starts; part of the state)
        x0 = np.random.default_rng(20261214).standard_normal(3 * len(rad))
        self.spectral_x0 = x0 / np.linalg.norm(x0)
        self.spectral_xk = self.spectral_x0.copy()
        self.spectral_xc = self.spectral_x0.copy()
        self.spectral_calls = 0
        self.spectral_lambda = (0.0, 0.0)  # (lam_K, lam_C) of the last estimate [1/s^2, 1/s]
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
        self.wall_time = 0.0
        # velocity damping rate [1/s] applied to every particle; for packing generation only
        self.background_damping = 0.0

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
        W = self.walls
        return (
            layout.Particles(
                self.pos,
                self.vel,
                self.radius,
                self.radius0,
                self.mass,
                self.inertia,
                self.ext_force,
                self.force,
                self.torque,
            ),
            layout.Cell(self.H, self.L, self.cservo),
            layout.Pairs(
                self.pi,
                self.pj,
                self.shift,
                self.adj_start,
                self.adj_ent,
                self.hist,
                self.pos_ref,
                self.H_ref,
                self.Fc,
                self.Tc,
                self.kmc,
            ),
            layout.Walls(W.kind, W.point, W.normal, W.radius, W.velocity, self.wforce, self.servo),
            layout.Laws(self.model, self.prm, self.thermal),
            layout.Scratch(self.S, self.diag, self.work, self._Sc),
        )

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
                    from .neighbors import image_shifts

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
        """Minimum-image branch vectors ``x_j - x_i`` of the listed pairs, shape (M, 3)."""
        l = self.pos[self.pj] - self.pos[self.pi]
        if self.periodic.any():
            s = l @ np.linalg.inv(self.H).T
            s = s - np.where(self.periodic, np.floor(s + 0.5), 0.0)
            l = s @ self.H.T
        return l

    def pair_overlaps(self):
        """Overlap / r_eff of every listed pair (negative: gap)."""
        if len(self.pi) == 0:
            return np.zeros(0)
        d = np.linalg.norm(self.branch_vectors(), axis=1)
        ri, rj = self.radius[self.pi], self.radius[self.pj]
        return (ri + rj - d) / (ri * rj / (ri + rj))

    def wall_overlaps(self, w):
        """Overlap / r of every particle with wall ``w`` (negative: gap)."""
        W = self.walls
        dx = self.pos - W.point[w]
        a = W.normal[w]
        if W.kind[w] == K.PLANE:
            dist = dx @ a
        else:
            e = dx - np.outer(dx @ a, a)
            dist = W.radius[w] - np.linalg.norm(e, axis=1)
        return (self.radius - dist) / self.radius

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
                chunk,
                self.t,
                self.dt,
                self.skin,
                lim,
                math.exp(-self.background_damping * self.dt),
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
        return abs(float(np.linalg.det(self.H)))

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
