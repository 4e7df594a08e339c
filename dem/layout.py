"""The kernel state by name: the structures :func:`dem.kernels.advance` takes and the slots of
the packed float arrays inside them.

:class:`dem.simulation.Simulation` owns the arrays (structure of arrays) and groups them, for
each kernel call, into six named tuples that numba compiles to plain structs (and the call's
controls into a seventh):

==============  ==================================================================================
``Particles``   per particle: position, velocity, current and reference radii, mass, inertia,
                external force, total force and torque
``Cell``        the cell matrix ``H``, its velocity gradient ``L`` and the cell stress servo
``Pairs``       the Verlet pair list with its image shifts, adjacency, contact history, the
                reference state of the list (``pos_ref``, ``H_ref``) and the per-pair results
``Walls``       the rigid walls, the forces on them and the wall pressure servo
``Laws``        the contact-law id and parameters (``prm``) and the temperature (``thermal``)
``Scratch``     the measured Love-Weber sum ``S``, the diagnostics ``diag`` and work space
``Stepping``    the controls of one :func:`dem.kernels.advance` call: steps, time, step, skin,
                kinetic-energy limit, background damping
==============  ==================================================================================

The optional parts (spin ``omega``, tangential history ``ft`` and ``wall_ft``, sintering
parameters ``sprm``) stay separate arguments: numba compiles a kernel without them when they are
``None`` (a frictionless scene runs no friction code), which it does for plain arguments only.

Packed arrays hold parameters and controller state as contiguous floats; every slot is named here,
once. The contact history columns and the sintering parameters are named in :mod:`dem.sintering`
(``H_*``, ``S_*``), next to the law that uses them. Flags in these arrays hold exactly ``0.0``
(off) or ``1.0`` (on).
"""

from __future__ import annotations

from collections import namedtuple

Particles = namedtuple(
    "Particles",
    ["pos", "vel", "radius", "radius0", "mass", "inertia", "ext_force", "force", "torque"],
)
Particles.__doc__ = """Per-particle arrays (N particles).

pos, vel : (N, 3) float
    Position [m] and (fluctuating) velocity [m/s].
radius, radius0 : (N,) float
    Current radius and radius at ``T_0`` [m].
mass, inertia : (N,) float
    Mass [kg] and moment of inertia [kg m^2] (mass scaling included).
ext_force, force, torque : (N, 3) float
    Constant external force, total force of the last step [N], torque [N m].
"""

Cell = namedtuple("Cell", ["H", "L", "servo"])
Cell.__doc__ = """The periodic (or bounding) cell.

H : (3, 3) float
    Cell matrix, columns the cell vectors [m].
L : (3, 3) float
    Macroscopic velocity gradient, ``dH/dt = L H`` [1/s].
servo : (N_CSERVO,) float
    Cell stress servo, slots ``CS_*``.
"""

Pairs = namedtuple(
    "Pairs",
    ["pi", "pj", "shift", "adj_start", "adj_ent", "hist", "pos_ref", "H_ref", "Fc", "Tc", "kmc"],
)
Pairs.__doc__ = """The Verlet pair list (M pairs) and everything carried per pair.

pi, pj : (M,) int64
    The two particles of each pair, ``pi < pj``.
shift : (M, 3) float
    Periodic image shift of ``pj`` in cell units.
adj_start, adj_ent : int64
    Per-particle pair lists (CSR, :func:`dem.kernels.build_adjacency`).
hist : (M, 3) or (M, N_HIST) float
    Contact history, columns ``H_*`` of :mod:`dem.sintering`.
pos_ref, H_ref : float
    Positions [m] and cell matrix [m] when the list was built.
Fc, Tc, kmc : float
    Force on ``pj`` (M, 3) [N], torques on ``pi`` and ``pj`` (M, 6) [N m], ``k_n / m_eff`` (M,)
    [1/s^2] of the last step.
"""

Walls = namedtuple("Walls", ["kind", "point", "normal", "radius", "velocity", "force", "servo"])
Walls.__doc__ = """Rigid walls (W walls).

kind : (W,) int64
    ``PLANE`` or ``CYLINDER`` (:mod:`dem.kernels`).
point, normal, velocity : (W, 3) float
    A point [m], the unit normal into the domain (plane) or the axis (cylinder), velocity [m/s].
radius : (W,) float
    Cylinder radius [m].
force : (W, N_WFORCE) float
    Force on each wall [N], slots 0..2 and ``WF_NORMAL``.
servo : (N_SERVO,) float
    Pressure servo of one plane wall, slots ``SV_*``.
"""

Laws = namedtuple("Laws", ["model", "prm", "thermal"])
Laws.__doc__ = """Contact-law choice and parameters.

model : int
    ``LINEAR`` or ``HERTZ`` (:mod:`dem.contact_laws`).
prm : (N_PRM,) float
    Moduli and coefficients, slots ``P_*``.
thermal : (N_THERMAL,) float
    Temperature history and thermal expansion, slots ``TH_*``.
"""

Scratch = namedtuple("Scratch", ["S", "diag", "work", "Sc"])
Scratch.__doc__ = """Measured results and work space.

S : (3, 3) float
    Love-Weber sum ``sum f (x) l`` of the last measured step [N m].
diag : (N_DIAG,) float
    Diagnostics, slots ``D_*``.
work : (2, N) float
    Work space of :func:`dem.kernels.advance`.
Sc : (3, 3) float
    Work space of the cell servo.
"""

Stepping = namedtuple("Stepping", ["nsteps", "t", "dt", "skin", "ke_limit", "vdamp"])
Stepping.__doc__ = """The controls of one :func:`dem.kernels.advance` call.

nsteps : int
    Largest number of steps.
t, dt : float
    Time at the start and the step [s].
skin : float
    Verlet skin [m].
ke_limit : float
    Kinetic energy above which the run counts as blown up [J].
vdamp : float
    Velocity factor per step (background damping; 1 in physical runs) [-].
"""

# contact-law parameters ``prm`` (Simulation.prm, from ContactModel.params)
P_E_STAR = 0  # E* of two particles, Eq. 6 [Pa]
P_G_STAR = 1  # G* of two particles (Mindlin) [Pa]
P_E = 2  # Young's modulus E [Pa]
P_BETA = 3  # stiffness scaling beta of the linear model [-]
P_XI = 4  # damping ratio xi, Eq. 9 [-]
P_MU = 5  # friction coefficient mu [-]
P_E_STAR_WALL = 6  # E* of a particle on a rigid wall [Pa]
P_G_STAR_WALL = 7  # G* of a particle on a rigid wall [Pa]
N_PRM = 8

# pressure servo of a plane wall ``servo`` (Simulation.set_servo; see dem.kernels.advance)
SV_WALL = 0  # index of the controlled wall; < 0: servo off
SV_AREA = 1  # area the pressure acts on [m^2]
SV_P_START = 2  # target pressure at SV_T_START [Pa]
SV_P_END = 3  # target pressure at SV_T_END [Pa]
SV_T_START = 4  # start of the linear pressure ramp [s]
SV_T_END = 5  # end of the ramp [s]
SV_V_MAX = 6  # largest wall speed [m/s]
SV_BAND = 7  # pressure error that asks for the full speed [Pa]
SV_ALPHA = 8  # relaxation fraction of the wall velocity per step [-]
N_SERVO = 9

# temperature ``thermal``: T(t) = T_a + T_rate (t - t_a), radii r_0 (1 + alpha (T - T_0))
TH_ALPHA = 0  # linear thermal expansion coefficient alpha [1/K]
TH_T0 = 1  # reference temperature T_0 of the radii r_0 [K]
TH_TA = 2  # temperature T_a at the time t_a [K]
TH_TIME_A = 3  # time t_a [s]
TH_RATE = 4  # heating rate T_rate [K/s]
N_THERMAL = 5

# wall forces ``wforce[w]``: 0..2 the force on the wall [N], then:
WF_NORMAL = 3  # sum of the normal force magnitudes on the wall [N]
N_WFORCE = 4

# diagnostics ``diag``
D_EEL = 0  # elastic energy in contacts [J]
D_KE = 1  # translational kinetic energy (fluctuating velocities) [J]
# slot 2 is free (rotational kinetic energy is included in D_KE)
D_NC = 3  # number of particle-particle contacts
D_NW = 4  # number of particle-wall contacts
D_KM = 5  # max k_n / m_eff over contacts [1/s^2]
D_DMAX = 6  # max overlap / r_eff
D_SLIDE = 7  # number of sliding contacts
D_SERVO_P = 8  # measured servo pressure [Pa]
D_SERVO_T = 9  # target servo pressure [Pa]
N_DIAG = 10

# cell servo ``cservo`` (stress control of a periodic cell, dem.kernels.cell_servo_update)
CS_ACTIVE, CS_BAND, CS_RATE, CS_ALPHA, CS_TAUI = 0, 1, 2, 3, 4
CS_MASK = 5  # 9 entries: 1 where the component (a, b) is stress-controlled
CS_TARGET = 14  # 9 entries: target Cauchy stress [Pa] (tension positive)
CS_INT = 23  # 9 entries: time integral of the normalised error [s]
CS_FILT = 32  # 9 entries: filtered measured stress [Pa]
CS_RAW = 41  # 9 entries: stress of the last step [Pa]
CS_SUM = 50  # 9 entries: sum of the per-step stress since the caller last cleared it [Pa]
CS_NSUM = 59  # number of steps in that sum
N_CSERVO = 60
