"""Walls and drives of a DEM assembly: the rigid walls, the pressure servo of a plane wall, the
velocity gradient and the stress servo of a periodic cell.

:class:`Walls` holds the walls as arrays; :class:`Driving` is a part of
:class:`dem.simulation.Simulation` that sets the controls the kernels read
(:func:`dem.kernels.advance`, :func:`dem.kernels.cell_servo_update`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import kernels as K
from . import layout
from .state import SimState, cell_volume


@dataclass
class Walls:
    """Rigid walls as arrays (W walls).

    Parameters
    ----------
    kind : (W,) int64
        ``dem.kernels.PLANE`` or ``CYLINDER``.
    point : (W, 3) float
        A point of the plane, or of the cylinder's axis [m].
    normal : (W, 3) float
        Plane: unit normal into the domain; cylinder: axis direction [-].
    radius : (W,) float
        Cylinder radius [m] (unused for planes).
    velocity : (W, 3) float
        Wall velocity [m/s].
    names : tuple of str
        One name per wall (:meth:`index`).
    """

    kind: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    point: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    normal: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    names: tuple = ()

    @classmethod
    def build(cls, specs):
        """``specs``: list of dicts with keys name, kind ('plane'|'cylinder'), point, normal,
        radius."""
        kinds = {"plane": K.PLANE, "cylinder": K.CYLINDER}
        kind = np.array([kinds[s["kind"]] for s in specs], dtype=np.int64)
        point = np.array([s["point"] for s in specs], dtype=float).reshape(-1, 3)
        normal = np.array(
            [np.asarray(s["normal"], float) / np.linalg.norm(s["normal"]) for s in specs]
        ).reshape(-1, 3)
        radius = np.array([s.get("radius", 0.0) for s in specs], dtype=float)
        return cls(
            kind, point, normal, radius, np.zeros((len(specs), 3)), tuple(s["name"] for s in specs)
        )

    def index(self, name):
        return self.names.index(name)


class Driving:
    """Wall servo and cell controls of :class:`dem.simulation.Simulation` (see the module
    docstring).

    Parameters
    ----------
    state : SimState
        Reads ``walls``, ``periodic``, ``dt``, ``S`` and ``H`` (the stress at the start of a
        cell control); writes ``L``, ``servo`` and ``cservo``.
    """

    def __init__(self, state: SimState):
        self.state = state

    def set_velocity_gradient(self, L):
        """Macroscopic velocity gradient of a periodic cell: ``dH/dt = L H`` (affine)."""
        L = np.asarray(L, dtype=float).reshape(3, 3)
        if not np.all(np.isfinite(L)):
            raise ValueError("velocity gradient contains non-finite values")
        self.state.L = L.copy()

    def set_servo(self, wall, area, p_start, p_end, t_start, t_end, v_max, band, relax_steps=100):
        """Pressure-controlled plane wall (see :func:`dem.kernels.advance`); the wall velocity
        follows
        the control law with a relaxation time of ``relax_steps`` steps."""
        w = self.state.walls.index(wall) if isinstance(wall, str) else int(wall)
        if self.state.walls.kind[w] != K.PLANE:
            raise ValueError("only plane walls can be pressure-controlled")
        if band <= 0 or v_max < 0 or area <= 0:
            raise ValueError(
                f"servo needs band > 0, v_max >= 0, area > 0; got {band}, {v_max}, {area}"
            )
        servo = np.zeros(layout.N_SERVO)
        servo[layout.SV_WALL], servo[layout.SV_AREA], servo[layout.SV_BAND] = w, area, band
        servo[layout.SV_P_START], servo[layout.SV_P_END] = p_start, p_end
        servo[layout.SV_T_START], servo[layout.SV_T_END] = t_start, t_end
        servo[layout.SV_V_MAX], servo[layout.SV_ALPHA] = v_max, 1.0 / max(1.0, float(relax_steps))
        self.state.servo = servo

    def clear_servo(self):
        self.state.servo[layout.SV_WALL] = -1.0

    def set_cell_stress_control(
        self, mask, target, *, band, rate_max, relax_steps=50, integral_steps=1000, reset=False
    ):
        """Stress control of chosen components of a periodic cell (see
        :func:`dem.kernels.cell_servo_update`).

        ``mask`` (3x3 booleans, symmetric): the stress-controlled components; the others follow the
        velocity gradient set with :meth:`set_velocity_gradient`. ``target`` (3x3) [Pa], tension
        positive. ``band`` [Pa]: the stress error that asks for the full rate ``rate_max`` [1/s];
        the measured stress is filtered over ``relax_steps`` steps and the integral term acts over
        ``integral_steps`` steps (of the current step size). ``reset`` clears the integral and the
        filter (a new control problem); otherwise they carry over, so a control changed between
        chunks stays smooth."""
        if not self.state.periodic.all():
            raise ValueError("cell stress control needs a periodic cell in all three directions")
        mask = np.asarray(mask, dtype=bool).reshape(3, 3)
        target = np.asarray(target, dtype=float).reshape(3, 3)
        if not (np.array_equal(mask, mask.T) and np.allclose(target, target.T)):
            raise ValueError("cell stress control: mask and target must be symmetric")
        if not np.all(np.isfinite(target)):
            raise ValueError("cell stress control: target stress contains non-finite values")
        for key, v in (
            ("band", band),
            ("rate_max", rate_max),
            ("relax_steps", relax_steps),
            ("integral_steps", integral_steps),
        ):
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"cell stress control: {key} must be > 0, got {v!r}")
        cs = self.state.cservo
        first = cs[K.CS_ACTIVE] == 0.0
        cs[K.CS_ACTIVE] = 1.0
        cs[K.CS_BAND] = band
        cs[K.CS_RATE] = rate_max
        cs[K.CS_ALPHA] = 1.0 / max(1.0, float(relax_steps))
        cs[K.CS_TAUI] = 1.0 / (float(integral_steps) * self.state.dt)
        newmask = mask.reshape(-1).astype(float)
        if reset or first:
            cs[K.CS_INT : K.CS_INT + 9] = 0.0
            # start the filter from the current stress so that the controller does not kick
            cs[K.CS_FILT : K.CS_FILT + 9] = (
                self.state.S.reshape(-1) / cell_volume(self.state)
                if first
                else cs[K.CS_RAW : K.CS_RAW + 9]
            )
        else:
            turned_on = (newmask != 0.0) & (cs[K.CS_MASK : K.CS_MASK + 9] == 0.0)
            cs[K.CS_INT : K.CS_INT + 9][turned_on] = 0.0
            cs[K.CS_FILT : K.CS_FILT + 9][turned_on] = cs[K.CS_RAW : K.CS_RAW + 9][turned_on]
        cs[K.CS_MASK : K.CS_MASK + 9] = newmask
        cs[K.CS_TARGET : K.CS_TARGET + 9] = target.reshape(-1)

    def clear_cell_stress_control(self):
        self.state.cservo[:] = 0.0

    def mean_cell_stress(self, clear=True):
        """Mean Love-Weber stress (3x3) [Pa] over the steps since the last clear (needs the cell
        servo
        active, see :meth:`set_cell_stress_control`); ``clear`` starts a new average."""
        cs = self.state.cservo
        n = cs[K.CS_NSUM]
        if n < 1:
            raise ValueError(
                "no stress has been measured since the last clear: run some steps with the cell "
                "servo on"
            )
        m = cs[K.CS_SUM : K.CS_SUM + 9].reshape(3, 3) / n
        if clear:
            cs[K.CS_SUM : K.CS_SUM + 9] = 0.0
            cs[K.CS_NSUM] = 0.0
        return m.copy()

    @property
    def cell_stress(self):
        """Love-Weber stress of the last step as the cell servo measured it (3x3) [Pa]."""
        return self.state.cservo[K.CS_RAW : K.CS_RAW + 9].reshape(3, 3).copy()
