"""The DEM simulation object: particle state (structure of arrays), cell, walls, neighbour list,
time step control, failure handling. Scenes build one and drive it; the heavy lifting is in
:mod:`dem.kernels`.
"""
from __future__ import annotations

import math
import os
import tempfile
import time as _time
from dataclasses import dataclass, field

import numpy as np

from . import kernels as K
from . import layout
from .contact_laws import ELASTIC_MODELS, HERTZ, normal_stiffness_bound
from .material import K_BOLTZMANN, R_GAS, T_ROOM, Material
from . import sintering as SN
from .neighbors import _wrap, build_neighbor_list, transfer_history


def per_particle_mass_factors(radii, r_ref):
    """Per-particle mass scaling factors ``s_i = max(1, (r_ref / r_i)^2)`` (SPEC 4, polydisperse).

    Both contact laws have ``k_n`` proportional to the radius at a given relative overlap
    (LM ``4 beta E r_eff``, HM ``2 E* r_eff sqrt(delta / r_eff)``) while ``m ~ r^3``, so the
    critical step ``2 sqrt(m / k_n)`` grows like ``r`` and is set by the smallest particles.
    ``m_i' = m_i (r_ref / r_i)^2`` makes ``m' / k_n`` the same for every particle below ``r_ref``:
    each gets the critical step of an unscaled ``r_ref`` particle, and its local inertia number
    ``eps_dot sqrt(m_i' / (p d_i))`` equals that of an unscaled ``r_ref`` particle, so no particle
    is more inertial than the unscaled ones above ``r_ref``. Particles above ``r_ref`` keep their mass,
    so the mass (most of it in the large particles) grows much less than with a uniform factor
    buying the same step: the step gains ``r_ref / r_min``."""
    r = np.asarray(radii, dtype=float)
    return np.maximum(1.0, (float(r_ref) / r) ** 2)


# an adaptive step below this fraction of the initial one means an instability, not stiffening:
# stiffening by overlap (Hertz, k ~ sqrt(delta)) or by a neck (k = 2 E* a, a <= r) lowers the
# critical step by a factor of about 5 at most
DT_COLLAPSE = 0.01

# the adaptive step stays below this fraction of the damped multi-contact stability limit
# (:meth:`Simulation.spectral_step`); power iteration estimates that limit from below, and runs
# blew up within a few thousand steps once the step reached it (issue 3: 300-particle die, 30 MPa,
# D_gb x17.7)
SPECTRAL_FRACTION = 0.8
# power iterations per estimate: the first from a random start, then warm-started from the
# previous estimate's vectors (the contact network changes little between two estimates)
SPECTRAL_ITERS_FIRST = 60
SPECTRAL_ITERS = 6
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
            raise ValueError(f"contact.elastic must be one of {sorted(ELASTIC_MODELS)}, got {self.elastic!r}")
        if self.friction is not None and (not np.isfinite(self.friction) or self.friction < 0):
            raise ValueError(f"contact.friction must be >= 0, got {self.friction!r}")
        if self.damping_ratio is not None and (not np.isfinite(self.damping_ratio) or self.damping_ratio < 0):
            raise ValueError(f"contact.damping_ratio must be >= 0, got {self.damping_ratio!r}")

    def resolved(self, material: Material) -> "ContactModel":
        mu = material.friction if self.friction is None else self.friction
        xi = material.damping_ratio if self.damping_ratio is None else self.damping_ratio
        rot = (mu > 0) if self.rotation is None else bool(self.rotation)
        return ContactModel(self.elastic, mu, xi, rot)

    def params(self, material: Material) -> tuple:
        """The kernels' contact-law parameters, slot by slot as :mod:`dem.layout` names them (``P_*``).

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
        p[layout.P_E_STAR_WALL], p[layout.P_G_STAR_WALL] = material.E_star_wall, material.G_star_wall
        return tuple(p)


@dataclass
class Walls:
    """Rigid walls as arrays: ``kind`` (PLANE/CYLINDER), ``point``, ``normal`` (plane: unit normal into
    the domain; cylinder: axis direction), ``radius`` (cylinders), ``velocity``."""

    kind: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    point: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    normal: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    names: tuple = ()

    @classmethod
    def build(cls, specs):
        """``specs``: list of dicts with keys name, kind ('plane'|'cylinder'), point, normal, radius."""
        kinds = {"plane": K.PLANE, "cylinder": K.CYLINDER}
        kind = np.array([kinds[s["kind"]] for s in specs], dtype=np.int64)
        point = np.array([s["point"] for s in specs], dtype=float).reshape(-1, 3)
        normal = np.array([np.asarray(s["normal"], float) / np.linalg.norm(s["normal"]) for s in specs]).reshape(-1, 3)
        radius = np.array([s.get("radius", 0.0) for s in specs], dtype=float)
        return cls(kind, point, normal, radius, np.zeros((len(specs), 3)), tuple(s["name"] for s in specs))

    def index(self, name):
        return self.names.index(name)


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
        particle ``i`` gets ``m_i' = s_m m_i max(1, (r_ref / r_i)^2)`` (see :func:`per_particle_mass_factors`):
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

    def __init__(self, positions, radii, material: Material, contact: ContactModel, *, H, periodic,
                 walls: Walls | None = None, mass_scaling: float = 1.0, mass_scaling_mode: str = "uniform",
                 mass_scaling_radius: float | None = None, safety: float = 0.2,
                 dt: float | None = None, skin: float | None = None, overlap_limit: float = 0.05,
                 hertz_reference_overlap: float = 0.01, failure_path: str | None = None,
                 velocities=None):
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
        for key, v in (("mass_scaling", mass_scaling), ("safety", safety)):
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"numerics.{key} must be > 0, got {v!r}")
        if safety >= 1.0:
            raise ValueError(f"numerics.safety must be < 1 (fraction of the critical step), got {safety!r}")
        self.material = material
        self.contact = contact.resolved(material)
        self.model = ELASTIC_MODELS[self.contact.elastic]
        self.prm = np.array(contact.params(material), dtype=float)
        self.H = np.ascontiguousarray(H, dtype=float).copy()
        self.periodic = np.array(periodic, dtype=np.bool_)
        self.walls = walls if walls is not None else Walls()
        self.mass_scaling = float(mass_scaling)
        if mass_scaling_mode not in ("uniform", "per_particle"):
            raise ValueError(f"numerics.mass_scaling_mode must be 'uniform' or 'per_particle', got {mass_scaling_mode!r}")
        self.mass_scaling_mode = mass_scaling_mode
        if mass_scaling_mode == "per_particle":
            self.mass_scaling_radius = float(np.mean(rad)) if mass_scaling_radius is None else float(mass_scaling_radius)
            if not np.isfinite(self.mass_scaling_radius) or self.mass_scaling_radius <= 0:
                raise ValueError(f"numerics.mass_scaling_radius must be > 0, got {mass_scaling_radius!r}")
            self.mass_factors = self.mass_scaling * per_particle_mass_factors(rad, self.mass_scaling_radius)
        else:
            if mass_scaling_radius is not None:
                raise ValueError("numerics.mass_scaling_radius is only used with mass_scaling_mode = 'per_particle'")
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
        self.vel = np.zeros_like(pos) if velocities is None else np.array(velocities, dtype=float).reshape(-1, 3)
        mass = material.density * 4.0 / 3.0 * np.pi * rad**3
        self.mass = mass * self.mass_factors
        # mass-weighted mean mass factor: the scaled density of the assembly is rho * this
        self.mass_density_factor = (self.mass_scaling if mass_scaling_mode == "uniform"
                                    else float(self.mass.sum() / mass.sum()))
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
        self.servo = np.zeros(layout.N_SERVO)  # off (SV_WALL < 0); area, band and relaxation 1 keep it finite
        self.servo[[layout.SV_WALL, layout.SV_AREA, layout.SV_BAND, layout.SV_ALPHA]] = (-1.0, 1.0, 1.0, 1.0)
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
                raise ValueError(f"numerics.dt = {dt:.4e} s exceeds the critical step {self.dt_critical:.4e} s "
                                 f"(2 sqrt(m_eff/k_n) on the stiffest contact)")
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
        return (layout.Particles(self.pos, self.vel, self.radius, self.radius0, self.mass, self.inertia,
                                 self.ext_force, self.force, self.torque),
                layout.Cell(self.H, self.L, self.cservo),
                layout.Pairs(self.pi, self.pj, self.shift, self.adj_start, self.adj_ent, self.hist, self.pos_ref,
                             self.H_ref, self.Fc, self.Tc, self.kmc),
                layout.Walls(W.kind, W.point, W.normal, W.radius, W.velocity, self.wforce, self.servo),
                layout.Laws(self.model, self.prm, self.thermal),
                layout.Scratch(self.S, self.diag, self.work, self._Sc))

    # -- neighbour list and history ----------------------------------------------------------
    @property
    def ft(self):
        return self.hist[:, SN.H_FT:SN.H_FT + 3] if self.friction_on else None

    # -- temperature and sintering ----------------------------------------------------------
    def temperature(self, t=None):
        th = self.thermal
        return float(th[layout.TH_TA] + th[layout.TH_RATE] * ((self.t if t is None else t) - th[layout.TH_TIME_A]))

    def set_temperature(self, T, rate=0.0):
        """Prescribe a uniform temperature ``T`` [K] now, changing at ``rate`` [K/s of simulated time]."""
        if not np.isfinite(T) or T <= 0:
            raise ValueError(f"temperature must be > 0 K, got {T!r}")
        if self.sprm is not None and T >= self.material.melting_point:
            raise ValueError(f"temperature {T} K is at or above the melting point {self.material.melting_point} K")
        self.thermal[[layout.TH_TA, layout.TH_TIME_A, layout.TH_RATE]] = (T, self.t, rate)
        self.radius[:] = self.radius0 * (1.0 + self.thermal[layout.TH_ALPHA] * (T - self.thermal[layout.TH_T0]))

    def enable_sintering(self, *, time_scaling=1.0, law=None, cap=None, tensile_strength=0.0, c_neck=None,
                         rstar=None):
        """Switch on the contact state machine of SPEC 3.3 (Maxwell contact above 0.5 T_m).

        ``time_scaling`` s_t multiplies D_eff (SPEC 4); ``law`` the sintering law, one of
        ``dem.sintering.LAWS``: ``"coble_min"`` (default, the law before issue 13), ``"kratos"``,
        ``"paper"`` (Eqs. 17-20 as printed), ``"paper_half"`` (the other reading of Eq. 18);
        ``cap`` what happens at the neck cap ``a_max``: ``"creep"`` (default), ``"stop"``,
        ``"none"`` (see :mod:`dem.sintering`; issue 13 asks for ``law = "paper"`` by default once
        Delta H_gb is calibrated, and for the cap the calibration chooses);
        ``tensile_strength`` sigma_t [Pa] of bonds after sintering (0: unbreakable).
        ``c_neck``, ``rstar``: deprecated, mapped to a law (2 and "min": coble_min; 2 and "r_eff": paper)."""
        m = self.material
        law = sintering_law(law, c_neck, rstar)
        cap = SN.DEFAULT_CAP if cap is None else cap
        if cap not in SN.CAPS:
            raise ValueError(f"contact.neck_cap must be one of {', '.join(map(repr, SN.CAPS))}, got {cap!r}")
        if not np.isfinite(time_scaling) or time_scaling <= 0:
            raise ValueError(f"numerics.time_scaling must be > 0, got {time_scaling!r}")
        if not np.isfinite(tensile_strength) or tensile_strength < 0:
            raise ValueError(f"contact.tensile_strength must be >= 0, got {tensile_strength!r}")
        half = 0.5 * m.dihedral_angle
        sprm = np.zeros(SN.N_SPRM)
        sprm[SN.S_GAMMA] = m.surface_energy
        sprm[SN.S_SIN_HALF], sprm[SN.S_COS_HALF] = math.sin(half), math.cos(half)
        sprm[SN.S_LAW], sprm[SN.S_CAP] = SN.LAWS[law], SN.CAPS[cap]
        sprm[SN.S_SIGMA_T] = tensile_strength
        sprm[SN.S_D0_GB] = m.D0_gb * m.gb_width * m.atomic_volume / K_BOLTZMANN
        sprm[SN.S_DH_R] = m.dH_gb / R_GAS
        sprm[SN.S_TIME_SCALING] = time_scaling
        sprm[SN.S_T_SWITCH] = m.T_switch
        self.sprm = sprm
        hist = np.zeros((len(self.pi), SN.N_HIST))
        hist[:, SN.H_FT:SN.H_FT + 3] = self.hist[:, SN.H_FT:SN.H_FT + 3]
        self.hist = hist
        self.friction_on = self.contact.friction > 0
        if self.omega is None and self.contact.rotation:
            self.omega = np.zeros_like(self.pos)

    @property
    def time_scaling(self):
        return 1.0 if self.sprm is None else float(self.sprm[SN.S_TIME_SCALING])

    @property
    def sintering_law(self):
        """The name of the sintering law in use (None before :meth:`enable_sintering`)."""
        return None if self.sprm is None else {v: k for k, v in SN.LAWS.items()}[int(self.sprm[SN.S_LAW])]

    @property
    def neck_cap(self):
        """The neck-cap behaviour in use (None before :meth:`enable_sintering`)."""
        return None if self.sprm is None else {v: k for k, v in SN.CAPS.items()}[int(self.sprm[SN.S_CAP])]

    @time_scaling.setter
    def time_scaling(self, s):
        if self.sprm is None:
            raise ValueError("time scaling applies to sintering: call enable_sintering() first")
        if not np.isfinite(s) or s <= 0:
            raise ValueError(f"numerics.time_scaling must be > 0, got {s!r}")
        self.sprm[SN.S_TIME_SCALING] = float(s)

    @property
    def sintering_active(self):
        return self.sprm is not None and self.temperature() >= self.sprm[SN.S_T_SWITCH]

    def contact_state(self):
        """Per listed pair: state (0 KV, 1 sintering, 2 bonded, 3 at the neck cap with cap "stop"),
        N_M, delta_v, neck radius a."""
        if self.sprm is None:
            z = np.zeros(len(self.pi))
            return z, z, z, z
        h = self.hist
        return h[:, SN.H_STATE].copy(), h[:, SN.H_NM].copy(), h[:, SN.H_DV].copy(), np.sqrt(h[:, SN.H_A2])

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
            raise ValueError(f"initial overlap of particles {self.pi[k]} and {self.pj[k]} is {d[k]:.4f} r_eff, "
                             f"above the limit numerics.overlap_limit = {limit}")
        for w in range(len(self.walls.kind)):
            dw = self.wall_overlaps(w)
            if len(dw) and dw.max() > limit:
                p = int(np.argmax(dw))
                raise ValueError(f"initial overlap of particle {p} with wall {self.walls.names[w]!r} is "
                                 f"{dw[p]:.4f} r, above the limit numerics.overlap_limit = {limit}")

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

    # -- time step ----------------------------------------------------------------------------
    def critical_step(self):
        """``2 sqrt(m_eff/k_n)`` on the stiffest contact present or possible (SPEC 4).

        LM: the stiffness ratio ``k_n/m_eff`` is largest for the smallest particles (pair or wall).
        HM: the tangent grows with overlap; the bound uses the deepest current overlap or
        ``hertz_reference_overlap``, whichever is larger, on the smallest particle, and the stiffest
        contact of the last step. Wall contacts count only when the scene has walls.
        """
        m = self.material
        if self.mass_scaling_mode == "per_particle":
            return self._critical_step_per_particle()
        rmin = float(self.radius.min())
        mmin = m.density * 4 / 3 * np.pi * rmin**3 * self.mass_scaling
        if self.model == HERTZ:
            dref = self.hertz_reference_overlap
            cur = self.pair_overlaps()
            if len(cur):
                dref = max(dref, float(cur.max()))
            # pair of two smallest particles (r_eff = r_min / 2, m_eff = m_min / 2) and smallest
            # particle on a wall (r_eff = r_min, m_eff = m_min)
            km = self._stiffness_bound(dref, rmin / 2, m.E_star) / (mmin / 2)
            if len(self.walls.kind):
                km = max(km, self._stiffness_bound(dref, rmin, m.E_star_wall) / mmin)
        else:
            km = self._stiffness_bound(0.0, rmin, m.E_star) / mmin
        km = max(km, getattr(self, "_km_seen", 0.0))
        return 2.0 / math.sqrt(km)

    def _stiffness_bound(self, overlap_ratio, r_eff, E_star):
        """:func:`dem.contact_laws.normal_stiffness_bound` of this simulation's law and material [N/m]."""
        m = self.material
        return float(normal_stiffness_bound(self.model, float(overlap_ratio), float(r_eff), float(E_star),
                                            float(m.youngs_modulus), float(m.stiffness_scaling)))

    def _critical_step_per_particle(self):
        """The bound of :meth:`critical_step` for any masses: for a pair, ``k_n / m_eff`` is
        ``c (x_i r_j + x_j r_i) / (r_i + r_j)`` with ``x = r / m`` and ``c = 2 E* sqrt(delta / r_eff)``
        (HM) or ``4 beta E`` (LM), a weighted mean of ``c x_i`` and ``c x_j``: no pair is stiffer than
        the self-pair of the particle with the largest ``r / m``; a wall contact gives ``c_wall x``."""
        m = self.material
        x = float(np.max(self.radius / self.mass))
        if self.model == HERTZ:
            dref = self.hertz_reference_overlap
            cur = self.pair_overlaps()
            if len(cur):
                dref = max(dref, float(cur.max()))
            # k_n / r_eff (the bound with r_eff = 1) times r / m
            km = self._stiffness_bound(dref, 1.0, m.E_star) * x
            if len(self.walls.kind):
                km = max(km, self._stiffness_bound(dref, 1.0, m.E_star_wall) * x)
        else:
            km = self._stiffness_bound(0.0, 1.0, m.E_star) * x
        km = max(km, getattr(self, "_km_seen", 0.0))
        return 2.0 / math.sqrt(km)

    def spectral_step(self):
        """The damped stability limit of the contacts present, from the whole assembly rather than
        one contact: the step with ``dt^2 lam_K + 2 dt lam_C = 4``, ``lam_K`` and ``lam_C`` the largest
        eigenvalues of ``M^-1 K`` and ``M^-1 C`` (normal contact stiffness and damping, walls
        included), estimated by warm-started power iteration (:func:`dem.kernels.spectral_radii`).

        The leap-frog takes the damping at the half-step velocity; for a mode of frequency ``w`` and
        damping rate ``g`` it is stable only if ``dt^2 w^2 + 2 dt g < 4``. On one contact with the
        damping ratio ``xi`` this is ``w dt < 2 (sqrt(1 + xi^2) - xi)`` (0.89 for ``xi = 0.9``), which
        the default ``safety`` 0.2 of :meth:`critical_step` keeps; but a particle caged by many stiff
        damped contacts (large necks at high density) has a damping rate several times that of one
        contact. Returns ``inf`` without contacts. Tangential springs and rotation are not included."""
        # keep every mode present in the warm starts (a new unstable region may appear elsewhere)
        for x in (self.spectral_xk, self.spectral_xc):
            x += 0.05 * self.spectral_x0
        particles, cell, pairs, walls, laws, _ = self.kernel_state()
        lam_k, lam_c = K.spectral_radii(particles, cell, pairs, walls, laws, self.spectral_xk, self.spectral_xc,
                                        SPECTRAL_ITERS if self.spectral_calls else SPECTRAL_ITERS_FIRST)
        self.spectral_calls += 1
        self.spectral_lambda = (float(lam_k), float(lam_c))
        if lam_k <= 0.0:
            return math.inf
        return (math.sqrt(lam_c * lam_c + 4.0 * lam_k) - lam_c) / lam_k

    # -- driving --------------------------------------------------------------------------------
    def set_velocity_gradient(self, L):
        """Macroscopic velocity gradient of a periodic cell: ``dH/dt = L H`` (affine)."""
        L = np.asarray(L, dtype=float).reshape(3, 3)
        if not np.all(np.isfinite(L)):
            raise ValueError("velocity gradient contains non-finite values")
        self.L = L.copy()

    def set_servo(self, wall, area, p_start, p_end, t_start, t_end, v_max, band, relax_steps=100):
        """Pressure-controlled plane wall (see :func:`dem.kernels.advance`); the wall velocity follows
        the control law with a relaxation time of ``relax_steps`` steps."""
        w = self.walls.index(wall) if isinstance(wall, str) else int(wall)
        if self.walls.kind[w] != K.PLANE:
            raise ValueError("only plane walls can be pressure-controlled")
        if band <= 0 or v_max < 0 or area <= 0:
            raise ValueError(f"servo needs band > 0, v_max >= 0, area > 0; got {band}, {v_max}, {area}")
        servo = np.zeros(layout.N_SERVO)
        servo[layout.SV_WALL], servo[layout.SV_AREA], servo[layout.SV_BAND] = w, area, band
        servo[layout.SV_P_START], servo[layout.SV_P_END] = p_start, p_end
        servo[layout.SV_T_START], servo[layout.SV_T_END] = t_start, t_end
        servo[layout.SV_V_MAX], servo[layout.SV_ALPHA] = v_max, 1.0 / max(1.0, float(relax_steps))
        self.servo = servo

    def clear_servo(self):
        self.servo[layout.SV_WALL] = -1.0

    def set_cell_stress_control(self, mask, target, *, band, rate_max, relax_steps=50, integral_steps=1000,
                                reset=False):
        """Stress control of chosen components of a periodic cell (see :func:`dem.kernels.cell_servo_update`).

        ``mask`` (3x3 booleans, symmetric): the stress-controlled components; the others follow the
        velocity gradient set with :meth:`set_velocity_gradient`. ``target`` (3x3) [Pa], tension
        positive. ``band`` [Pa]: the stress error that asks for the full rate ``rate_max`` [1/s];
        the measured stress is filtered over ``relax_steps`` steps and the integral term acts over
        ``integral_steps`` steps (of the current step size). ``reset`` clears the integral and the
        filter (a new control problem); otherwise they carry over, so a control changed between
        chunks stays smooth."""
        if not self.periodic.all():
            raise ValueError("cell stress control needs a periodic cell in all three directions")
        mask = np.asarray(mask, dtype=bool).reshape(3, 3)
        target = np.asarray(target, dtype=float).reshape(3, 3)
        if not (np.array_equal(mask, mask.T) and np.allclose(target, target.T)):
            raise ValueError("cell stress control: mask and target must be symmetric")
        if not np.all(np.isfinite(target)):
            raise ValueError("cell stress control: target stress contains non-finite values")
        for key, v in (("band", band), ("rate_max", rate_max), ("relax_steps", relax_steps),
                       ("integral_steps", integral_steps)):
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"cell stress control: {key} must be > 0, got {v!r}")
        cs = self.cservo
        first = cs[K.CS_ACTIVE] == 0.0
        cs[K.CS_ACTIVE] = 1.0
        cs[K.CS_BAND] = band
        cs[K.CS_RATE] = rate_max
        cs[K.CS_ALPHA] = 1.0 / max(1.0, float(relax_steps))
        cs[K.CS_TAUI] = 1.0 / (float(integral_steps) * self.dt)
        newmask = mask.reshape(-1).astype(float)
        if reset or first:
            cs[K.CS_INT:K.CS_INT + 9] = 0.0
            # start the filter from the current stress so that the controller does not kick
            cs[K.CS_FILT:K.CS_FILT + 9] = self.S.reshape(-1) / self.cell_volume() if first else cs[K.CS_RAW:K.CS_RAW + 9]
        else:
            turned_on = (newmask != 0.0) & (cs[K.CS_MASK:K.CS_MASK + 9] == 0.0)
            cs[K.CS_INT:K.CS_INT + 9][turned_on] = 0.0
            cs[K.CS_FILT:K.CS_FILT + 9][turned_on] = cs[K.CS_RAW:K.CS_RAW + 9][turned_on]
        cs[K.CS_MASK:K.CS_MASK + 9] = newmask
        cs[K.CS_TARGET:K.CS_TARGET + 9] = target.reshape(-1)

    def clear_cell_stress_control(self):
        self.cservo[:] = 0.0

    def mean_cell_stress(self, clear=True):
        """Mean Love-Weber stress (3x3) [Pa] over the steps since the last clear (needs the cell servo
        active, see :meth:`set_cell_stress_control`); ``clear`` starts a new average."""
        cs = self.cservo
        n = cs[K.CS_NSUM]
        if n < 1:
            raise ValueError("no stress has been measured since the last clear: run some steps with the cell servo on")
        m = cs[K.CS_SUM:K.CS_SUM + 9].reshape(3, 3) / n
        if clear:
            cs[K.CS_SUM:K.CS_SUM + 9] = 0.0
            cs[K.CS_NSUM] = 0.0
        return m.copy()

    @property
    def cell_stress(self):
        """Love-Weber stress of the last step as the cell servo measured it (3x3) [Pa]."""
        return self.cservo[K.CS_RAW:K.CS_RAW + 9].reshape(3, 3).copy()

    _STATE = ("pos", "vel", "omega", "H", "hist", "pi", "pj", "shift", "adj_start", "adj_ent", "wall_ft",
              "pos_ref", "H_ref", "Fc", "Tc", "kmc", "radius", "radius0", "thermal", "sprm", "L", "cservo",
              "spectral_xk", "spectral_xc")

    def snapshot(self):
        """A deep copy of the full mutable state (for restarts and failure dumps)."""
        return {k: (None if getattr(self, k) is None else np.array(getattr(self, k), copy=True))
                for k in self._STATE} | {
            "wall_point": self.walls.point.copy(), "wall_velocity": self.walls.velocity.copy(),
            "t": self.t, "step": self.step, "dt": self.dt}

    def restore(self, snap):
        for k in self._STATE:
            setattr(self, k, None if snap[k] is None else np.array(snap[k], copy=True))
        self.walls.point[:] = snap["wall_point"]
        self.walls.velocity[:] = snap["wall_velocity"]
        self.t, self.step, self.dt = snap["t"], snap["step"], snap["dt"]

    # -- checkpoints ----------------------------------------------------------------------------
    _CKPT_ARRAYS = ("pos", "vel", "omega", "H", "hist", "pi", "pj", "shift", "adj_start", "adj_ent", "wall_ft",
                    "pos_ref", "H_ref", "Fc", "Tc", "kmc", "radius", "radius0", "thermal", "sprm", "ext_force", "L", "servo", "cservo",
                    "diag", "S", "wforce", "force", "torque", "spectral_xk", "spectral_xc")
    _CKPT_SCALARS = ("t", "step", "dt", "_km_seen", "background_damping", "rebuilds", "fixed_dt", "friction_on",
                     "spectral_calls")

    def checkpoint_dataset(self, extra: dict | None = None):
        """Everything the trajectory depends on, as an ``xarray.Dataset`` (float64/int64 exact):
        restoring it with :meth:`restore_checkpoint` continues bit for bit. ``extra``: the driver's
        own state (arrays or scalars), stored with the prefix ``scene_``."""
        import xarray as xr
        data = {}
        for k in self._CKPT_ARRAYS:
            v = getattr(self, k)
            if v is None:
                continue
            v = np.array(v, copy=True)  # a snapshot: the live arrays keep changing
            data[k] = ([f"{k}_d{i}" for i in range(v.ndim)], v)
        data["wall_point"] = (["wall", "xyz"], self.walls.point.copy())
        data["wall_velocity"] = (["wall", "xyz"], self.walls.velocity.copy())
        data["wall_radius"] = (["wall"], self.walls.radius.copy())
        attrs = {k: (int(getattr(self, k)) if isinstance(getattr(self, k), (bool, np.bool_)) else getattr(self, k))
                 for k in self._CKPT_SCALARS}
        attrs["kind"] = "multisinter_checkpoint"
        attrs["n_particles"] = len(self.radius0)
        for k, v in (extra or {}).items():
            if np.ndim(v) == 0 and not isinstance(v, np.ndarray):
                attrs[f"scene_{k}"] = v
            else:
                v = np.array(v, copy=True)
                data[f"scene_{k}"] = ([f"scene_{k}_d{i}" for i in range(v.ndim)], v)
        return xr.Dataset(data, attrs=attrs)

    def save_checkpoint(self, path, extra: dict | None = None):
        """Write :meth:`checkpoint_dataset` to netCDF atomically (temporary file, then rename)."""
        from .atomic import write_atomic
        ds = self.checkpoint_dataset(extra)
        write_atomic(path, lambda tmp: ds.to_netcdf(tmp))

    def restore_checkpoint(self, source) -> dict:
        """Restore the state written by :meth:`save_checkpoint` (path or Dataset) into this simulation
        (built from the same particles, material and contact model); returns the driver's extra state."""
        import xarray as xr
        ds = xr.load_dataset(source) if not isinstance(source, xr.Dataset) else source
        if ds.attrs.get("kind") != "multisinter_checkpoint":
            raise ValueError(f"{source!r} is not a multisinter checkpoint")
        if int(ds.attrs["n_particles"]) != len(self.radius0):
            raise ValueError(f"checkpoint has {ds.attrs['n_particles']} particles, the simulation {len(self.radius0)}")
        for k in self._CKPT_ARRAYS:
            if k in ds:
                setattr(self, k, np.array(ds[k].values, order="C", copy=True))  # never share with the Dataset
            elif k in ("omega", "wall_ft", "sprm"):
                setattr(self, k, None)
        self.walls.point[:] = ds["wall_point"].values
        self.walls.velocity[:] = ds["wall_velocity"].values
        self.walls.radius[:] = ds["wall_radius"].values
        for k in self._CKPT_SCALARS:
            if k not in ds.attrs:  # written before the key existed (spectral_calls)
                continue
            v = ds.attrs[k]
            setattr(self, k, bool(v) if k in ("fixed_dt", "friction_on") else (int(v) if k in ("step", "rebuilds", "spectral_calls") else float(v)))
        self.work = np.zeros((2, len(self.radius0)))
        extra = {}
        for k, v in ds.attrs.items():
            if k.startswith("scene_"):
                extra[k[6:]] = v
        for k in ds.data_vars:
            if k.startswith("scene_"):
                extra[k[6:]] = ds[k].values
        return extra

    def _save_failure(self, snap, cause):
        import xarray as xr
        path = self.failure_path or os.path.join(tempfile.gettempdir(), f"multisinter-failure-{os.getpid()}-{int(_time.time())}.nc")
        ds = xr.Dataset(
            {"position": (("particle", "xyz"), snap["pos"], {"units": "m"}),
             "velocity": (("particle", "xyz"), snap["vel"], {"units": "m/s"}),
             "radius": (("particle",), self.radius, {"units": "m"}),
             "cell": (("xyz", "cell_vector"), snap["H"], {"units": "m"}),
             "wall_point": (("wall", "xyz"), snap["wall_point"], {"units": "m"})},
            attrs={"cause": cause, "step": snap["step"], "time": snap["t"], "dt": snap["dt"],
                   "note": "last good state before the failure"})
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        ds.to_netcdf(path)
        return path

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
            k, t, code = K.advance(chunk, self.t, self.dt, self.skin, lim,
                                   math.exp(-self.background_damping * self.dt), *self.kernel_state(),
                                   omega, ft, wall_ft, self.sprm)
            self.t = t
            self.step += k
            done += k
            if code == K.NAN or code == K.RUNAWAY:
                cause = "non-finite positions or energy (NaN)" if code == K.NAN else \
                    f"runaway kinetic energy ({self.diag[K.D_KE]:.3e} J > limit {lim:.3e} J)"
                path = self._save_failure(snap, cause)
                self.wall_time += _time.perf_counter() - t0
                raise SimulationError(cause, self.step, self.t, path)
            self._km_seen = float(self.diag[K.D_KM])  # stiffest contact of the last step
            dt_spec = self.spectral_step()  # on the contacts of the last step, before a rebuild clears them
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
                    cause = (f"time step collapsed to {self.dt:.3e} s, below {DT_COLLAPSE:g} of the initial "
                             f"{self.safety * self.dt_critical:.3e} s: a contact went unstable (stiffest "
                             f"k_n/m_eff {self._km_seen:.3e} 1/s^2; particle {p} at {speed[p]:.3e} m/s); "
                             "a smaller step may run: lower numerics.safety (e.g. 0.1)")
                    path = self._save_failure(snap, cause)
                    self.wall_time += _time.perf_counter() - t0
                    raise SimulationError(cause, self.step, self.t, path)
            elif self._km_seen > 0 and self.dt > min(2.0 / math.sqrt(self._km_seen), dt_spec):
                path = self._save_failure(snap, "step above critical")
                raise SimulationError(f"fixed step {self.dt:.3e} s exceeds the critical step: "
                                      f"{2.0 / math.sqrt(self._km_seen):.3e} s of the stiffest contact, "
                                      f"{dt_spec:.3e} s of the damped assembly (Simulation.spectral_step)",
                                      self.step, self.t, path)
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
        """Love-Weber stress ``(1/V) sum f (x) l`` (tension positive) of the last force evaluation."""
        return self.S / volume

    def cell_volume(self):
        return abs(float(np.linalg.det(self.H)))

    def solid_volume(self):
        return float(np.sum(4.0 / 3.0 * np.pi * self.radius**3))

    def overlap_volume(self):
        """Volume counted twice by overlapping spheres: the lenses of overlapping pairs,
        ``pi (r_i + r_j - d)^2 (d^2 + 2 d (r_i + r_j) - 3 (r_i - r_j)^2) / (12 d)``, plus the caps cut
        off by walls, ``pi h^2 (3 r - h) / 3`` (the die wall treated as locally plane)."""
        v = 0.0
        if len(self.pi):
            d = np.linalg.norm(self.branch_vectors(), axis=1)
            ri, rj = self.radius[self.pi], self.radius[self.pj]
            h = ri + rj - d
            k = (h > 0) & (d > np.abs(ri - rj))
            v += float(np.sum(np.pi * h[k] ** 2 * (d[k] ** 2 + 2 * d[k] * (ri[k] + rj[k]) - 3 * (ri[k] - rj[k]) ** 2)
                              / (12 * d[k])))
        for w in range(len(self.walls.kind)):
            h = self.wall_overlaps(w) * self.radius
            k = h > 0
            r = self.radius[k]
            v += float(np.sum(np.pi * h[k] ** 2 * (3 * r - h[k]) / 3))
        return v


def sintering_law(law=None, c_neck=None, rstar=None) -> str:
    """The name of a sintering law (``dem.sintering.LAWS``), from ``law`` or from the deprecated
    options ``c_neck`` / ``rstar`` (``c_neck = 2`` with ``rstar = "min"``: ``"coble_min"``, with
    ``"r_eff"``: ``"paper"``); ``None`` everywhere gives the default ``dem.sintering.DEFAULT_LAW``."""
    if c_neck is not None or rstar is not None:
        import warnings
        c = 2.0 if c_neck is None else float(c_neck)
        r = "min" if rstar is None else rstar
        if r not in ("min", "r_eff"):
            raise ValueError(f"contact.sintering_radius must be 'min' or 'r_eff', got {rstar!r}")
        if c != 2.0:
            raise ValueError(f"contact.neck_coefficient = {c_neck!r} (a^2 = c R* delta) is no longer offered: "
                             "c = 1 is neither the printed law nor the authors' code; use contact.sintering_law "
                             "'paper', 'paper_half', 'kratos' or 'coble_min'")
        mapped = "coble_min" if r == "min" else "paper"
        if law is not None and law != mapped:
            raise ValueError(f"contact.sintering_law = {law!r} contradicts the deprecated c_neck = {c_neck!r}, "
                             f"rstar = {rstar!r} (= {mapped!r}); give the law only")
        warnings.warn(f"c_neck / rstar are deprecated: use law={mapped!r}", DeprecationWarning, stacklevel=3)
        return mapped
    law = SN.DEFAULT_LAW if law is None else law
    if law not in SN.LAWS:
        raise ValueError(f"contact.sintering_law must be one of {', '.join(map(repr, SN.LAWS))}, got {law!r}")
    return law
