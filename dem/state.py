"""The state of a DEM simulation by name: one dataclass that the parts of
:class:`dem.simulation.Simulation` share, and the plain functions of it that more than one part
needs (the kernels' view of it, pair and wall overlaps, the cell volume).

:class:`Simulation` owns one :class:`SimState` and hands the same object to each of its parts
(:class:`dem.thermal.Thermal`, :class:`dem.step_control.StepControl`,
:class:`dem.driving.Driving`, :class:`dem.checkpoint.Checkpointing`); each part's docstring names
the fields it reads and writes. ``sim.pos`` is ``sim.state.pos`` for every field (see
:class:`SharedField`), so scenes and the homogenization layer keep reading the simulation itself.

Arrays are replaced, not only changed in place (a neighbour-list rebuild replaces the pair arrays,
a restore replaces every array): code that needs the current arrays reads them from the state
when it needs them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from . import kernels as K
from . import layout

if TYPE_CHECKING:  # type names only: dem.simulation imports this module
    from .driving import Walls
    from .material import Material
    from .simulation import ContactModel

_EMPTY_INT = np.zeros(0, dtype=np.int64)


@dataclass(eq=False)
class SimState:
    """Everything the parts of a simulation share (N particles, M listed pairs, W walls).

    Model
        ``material`` (:class:`dem.material.Material`), ``contact`` (the resolved
        :class:`dem.simulation.ContactModel`), ``model`` (contact-law id,
        :mod:`dem.contact_laws`), ``prm`` (its parameters, slots ``P_*`` of :mod:`dem.layout`),
        ``thermal`` (temperature history, slots ``TH_*``), ``sprm`` (sintering parameters, slots
        ``S_*`` of :mod:`dem.sintering`; ``None`` before sintering is enabled), ``friction_on``.
    Cell and walls
        ``H`` (3, 3) cell matrix [m], ``periodic`` (3,) bool, ``L`` (3, 3) velocity gradient
        [1/s], ``cservo`` cell stress servo (slots ``CS_*``), ``walls``
        (:class:`dem.driving.Walls`), ``servo`` wall pressure servo (slots ``SV_*``), ``wforce``
        (W, N_WFORCE) forces on the walls [N], ``wall_ft`` (N, W, 3) tangential wall springs [m]
        (``None`` without friction).
    Particles
        ``pos``, ``vel`` (N, 3) [m], [m/s]; ``omega`` (N, 3) spin [1/s] (``None`` without
        rotation); ``radius``, ``radius0`` (N,) current radii and radii at ``T_0`` [m]; ``mass``,
        ``inertia`` (N,) with the mass scaling [kg], [kg m^2]; ``ext_force``, ``force``,
        ``torque`` (N, 3) [N], [N m].
    Pairs
        ``pi``, ``pj`` (M,) int64; ``shift`` (M, 3) image shifts; ``adj_start``, ``adj_ent``
        per-particle pair lists; ``hist`` contact history (columns ``H_*``); ``pos_ref``,
        ``H_ref`` the state at the last rebuild; ``Fc``, ``Tc``, ``kmc`` per-pair results of the
        last step; ``last_contacts`` ``(pi, pj, Fc)`` of the last step when a rebuild replaced
        them, else ``None``.
    Results and work space
        ``S`` (3, 3) Love-Weber sum [N m], ``diag`` diagnostics (slots ``D_*``), ``work`` (2, N),
        ``Sc`` (3, 3) (:class:`dem.layout.Scratch`).
    Time
        ``t`` [s], ``step``, ``dt`` [s], ``fixed_dt`` (a step given by the user),
        ``dt_critical`` (the critical step at the start) [s].
    Numerics
        ``mass_scaling`` ``s_m``, ``mass_scaling_mode``, ``mass_scaling_radius`` [m] (``None`` in
        the uniform mode), ``mass_factors`` (N,), ``mass_density_factor``, ``safety``,
        ``hertz_reference_overlap``, ``skin`` [m], ``background_damping`` [1/s].
    Step-control memory
        ``km_seen`` stiffest ``k_n / m_eff`` of the last step [1/s^2]; ``spectral_x0``,
        ``spectral_xk``, ``spectral_xc`` (3N,) power-iteration vectors, ``spectral_calls``,
        ``spectral_lambda`` ``(lam_K, lam_C)`` of the last estimate [1/s^2, 1/s].
    Bookkeeping
        ``rebuilds`` (neighbour-list builds), ``wall_time`` (seconds spent in ``run``).
    """

    # model
    material: Material
    contact: ContactModel
    model: int
    prm: np.ndarray
    thermal: np.ndarray
    friction_on: bool
    # cell and walls
    H: np.ndarray
    periodic: np.ndarray
    L: np.ndarray
    cservo: np.ndarray
    walls: Walls
    servo: np.ndarray
    wforce: np.ndarray
    wall_ft: np.ndarray | None
    # particles
    pos: np.ndarray
    vel: np.ndarray
    omega: np.ndarray | None
    radius: np.ndarray
    radius0: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    ext_force: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    # results and work space
    S: np.ndarray
    diag: np.ndarray
    work: np.ndarray
    Sc: np.ndarray
    # numerics
    mass_scaling: float
    mass_scaling_mode: str
    mass_scaling_radius: float | None
    mass_factors: np.ndarray
    mass_density_factor: float
    safety: float
    hertz_reference_overlap: float
    skin: float
    sprm: np.ndarray | None = None
    background_damping: float = 0.0
    # time
    t: float = 0.0
    step: int = 0
    dt: float = 0.0
    fixed_dt: bool = False
    dt_critical: float = 0.0
    # pairs (set by the first neighbour-list build)
    pi: np.ndarray = field(default_factory=lambda: _EMPTY_INT.copy())
    pj: np.ndarray = field(default_factory=lambda: _EMPTY_INT.copy())
    shift: np.ndarray | None = None
    adj_start: np.ndarray | None = None
    adj_ent: np.ndarray | None = None
    hist: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    pos_ref: np.ndarray | None = None
    H_ref: np.ndarray | None = None
    Fc: np.ndarray | None = None
    Tc: np.ndarray | None = None
    kmc: np.ndarray | None = None
    last_contacts: tuple | None = None
    # step-control memory
    km_seen: float = 0.0
    spectral_x0: np.ndarray | None = None
    spectral_xk: np.ndarray | None = None
    spectral_xc: np.ndarray | None = None
    spectral_calls: int = 0
    spectral_lambda: tuple = (0.0, 0.0)
    # bookkeeping
    rebuilds: int = 0
    wall_time: float = 0.0


FIELDS = tuple(f.name for f in fields(SimState))


class SharedField:
    """An attribute of an owner of a :class:`SimState` that is the state's field of that name:
    ``owner.x`` reads and ``owner.x = v`` writes ``owner.state.x``.

    Parameters
    ----------
    name : str, optional
        The field; default the attribute's own name.
    """

    def __init__(self, name: str | None = None):
        self.field = name

    def __set_name__(self, owner, name):
        if self.field is None:
            self.field = name

    def __get__(self, obj, owner=None) -> Any:
        return self if obj is None else getattr(obj.state, self.field)

    def __set__(self, obj, value):
        setattr(obj.state, self.field, value)


def share_fields(cls):
    """Class decorator: every field of :class:`SimState` that ``cls`` does not define itself
    becomes a :class:`SharedField` of ``cls`` (whose instances hold the state as ``state``)."""
    for name in FIELDS:
        if name not in cls.__dict__:
            setattr(cls, name, SharedField(name))
    return cls


def kernel_state(s: SimState):
    """The arrays of ``s`` grouped as the kernels take them (:mod:`dem.layout`).

    The structures hold the live arrays (no copies); they are built for each kernel call, since
    a neighbour-list rebuild or a restore replaces arrays.

    Returns
    -------
    tuple
        ``(Particles, Cell, Pairs, Walls, Laws, Scratch)``.
    """
    W = s.walls
    return (
        layout.Particles(
            s.pos, s.vel, s.radius, s.radius0, s.mass, s.inertia, s.ext_force, s.force, s.torque
        ),
        layout.Cell(s.H, s.L, s.cservo),
        layout.Pairs(
            s.pi,
            s.pj,
            s.shift,
            s.adj_start,
            s.adj_ent,
            s.hist,
            s.pos_ref,
            s.H_ref,
            s.Fc,
            s.Tc,
            s.kmc,
        ),
        layout.Walls(W.kind, W.point, W.normal, W.radius, W.velocity, s.wforce, s.servo),
        layout.Laws(s.model, s.prm, s.thermal),
        layout.Scratch(s.S, s.diag, s.work, s.Sc),
    )


def branch_vectors(s: SimState):
    """Minimum-image branch vectors ``x_j - x_i`` of the listed pairs, shape (M, 3) [m]."""
    l = s.pos[s.pj] - s.pos[s.pi]
    if s.periodic.any():
        c = l @ np.linalg.inv(s.H).T
        c = c - np.where(s.periodic, np.floor(c + 0.5), 0.0)
        l = c @ s.H.T
    return l


def pair_overlaps(s: SimState):
    """Overlap / r_eff of every listed pair (negative: gap)."""
    if len(s.pi) == 0:
        return np.zeros(0)
    d = np.linalg.norm(branch_vectors(s), axis=1)
    ri, rj = s.radius[s.pi], s.radius[s.pj]
    return (ri + rj - d) / (ri * rj / (ri + rj))


def wall_overlaps(s: SimState, w):
    """Overlap / r of every particle with wall ``w`` (negative: gap)."""
    W = s.walls
    dx = s.pos - W.point[w]
    a = W.normal[w]
    if W.kind[w] == K.PLANE:
        dist = dx @ a
    else:
        e = dx - np.outer(dx @ a, a)
        dist = W.radius[w] - np.linalg.norm(e, axis=1)
    return (s.radius - dist) / s.radius


def cell_volume(s: SimState) -> float:
    """``|det H|`` [m^3]."""
    return abs(float(np.linalg.det(s.H)))
