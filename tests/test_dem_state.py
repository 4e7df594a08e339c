"""The simulation's state by name: one :class:`dem.state.SimState` that the simulation and its
parts share, every field of it an attribute of the simulation."""

import copy
import pickle

import numpy as np

from multisinter.dem import state as ST
from multisinter.dem.material import get_material
from multisinter.dem.simulation import ContactModel, Simulation

R = 50e-6


def _sim():
    return Simulation(
        [[0.0, 0.0, 0.0], [0.0, 0.0, 2 * R * 0.999]],
        [R, R],
        get_material(),
        ContactModel("hertz", friction=0.3),
        H=np.eye(3) * 1e-3,
        periodic=[False] * 3,
    )


def test_every_field_is_an_attribute_and_the_parts_share_the_state():
    sim = _sim()
    parts = (sim.thermal_control, sim.step_control, sim.driving, sim.checkpointing)
    assert all(p.state is sim.state for p in parts)
    for name in ST.FIELDS:
        assert getattr(sim, name) is getattr(sim.state, name)
    new = sim.pos + 1e-9
    sim.pos = new  # an assignment replaces the state's array
    assert sim.state.pos is new
    sim.dt = 0.5 * sim.dt
    assert sim.state.dt == sim.dt
    sim.enable_sintering(time_scaling=3.0)
    assert sim.state.sprm is sim.sprm and sim.time_scaling == 3.0


def test_copies_keep_one_state_per_simulation():
    sim = _sim()
    for other in (pickle.loads(pickle.dumps(sim)), copy.deepcopy(sim)):
        assert other.state is not sim.state
        assert other.driving.state is other.state is other.checkpointing.state
        other.pos[0, 0] = 1e-9
        assert sim.pos[0, 0] == 0.0
