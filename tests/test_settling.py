"""Packings come to rest by a criterion rattlers cannot defeat, and a packing that cannot come to
rest fails within its stated bound (homogenization.rve.SETTLE_MAX_STEPS, RVE.equilibrate)."""

import math

import numpy as np
import pytest

from multisinter.homogenization.rve import RVE, Control, SettlingError, generate_rve

P_JAM = 0.1e6


@pytest.fixture(scope="module")
def jammed():
    return generate_rve(120, seed=2, jamming_pressure=P_JAM)


def test_unbalanced_force_ratio_is_the_mean_net_over_the_mean_contact_force(jammed):
    rve = RVE(*jammed)
    sim = rve.sim
    sim.run(50)
    # the pair forces of the last step (a neighbour rebuild after it keeps them in _last_contacts);
    # the ratio is recomputed from them here, independently of Simulation.unbalanced_force_ratio
    pi, pj, Fc = sim._last_contacts or (sim.pi, sim.pj, sim.Fc)
    f = np.linalg.norm(Fc, axis=1)
    net = np.zeros((len(sim.radius), 3))  # Newton's third law: +F on j, -F on i
    np.add.at(net, pj, Fc)
    np.add.at(net, pi, -Fc)
    np.testing.assert_allclose(net, sim.force, rtol=1e-9, atol=1e-12 * f.max())
    loaded = f > 0
    carriers = np.unique(np.concatenate([pi[loaded], pj[loaded]]))
    expect = np.linalg.norm(net[carriers], axis=1).mean() / f[loaded].mean()
    assert sim.unbalanced_force_ratio() == pytest.approx(expect, rel=1e-9)


def test_a_spinning_rattler_does_not_keep_a_packing_from_settling(jammed):
    """The old criterion (kinetic energy below 5 % of the elastic energy) never ended when rattlers
    kept their energy. A rattler (no contact) set spinning with ten times the elastic energy of the
    packing keeps it (no contact, no torque), and the packing still counts as at rest at once."""
    rve = RVE(*jammed)
    sim = rve.sim
    sim.run(10)
    if sim.omega is None:
        pytest.skip("rotation is off")
    loaded = np.linalg.norm(sim.Fc, axis=1) > 0
    n_contacts = np.bincount(
        np.concatenate([sim.pi[loaded], sim.pj[loaded]]), minlength=len(sim.radius)
    )
    rattlers = np.flatnonzero(n_contacts == 0)
    if rattlers.size == 0:
        pytest.skip("this packing has no rattler")
    r = rattlers[0]
    sim.omega[r] = [math.sqrt(2 * 10 * sim.elastic_energy / sim.inertia[r]), 0.0, 0.0]
    step0 = sim.step
    rve.equilibrate(Control.hydrostatic(P_JAM), calm_chunks=5)
    assert sim.step - step0 <= 20 * rve.chunk_steps  # settled at once: the packing was at rest
    assert sim.kinetic_energy > 5 * sim.elastic_energy  # what the old criterion waited for in vain


def test_a_packing_that_cannot_settle_fails_within_the_bound(jammed):
    """A uniform body force g on every particle of a periodic cell has no reaction (no wall, no
    floor): the whole assembly accelerates, so every particle keeps the net force m g and the
    unbalanced-force ratio stays near m g / <f_c>, here set to 0.5, far above 0.01. equilibrate
    must stop after at most max_steps (+ one chunk) with a SettlingError that names the reason."""
    rve = RVE(*jammed)
    sim = rve.sim
    sim.run(10)
    f_mean = np.linalg.norm(sim.Fc, axis=1)
    f_mean = f_mean[f_mean > 0].mean()
    g = 0.5 * f_mean / sim.mass.mean()
    sim.ext_force[:] = 0.0
    sim.ext_force[:, 2] = sim.mass * g
    step0 = sim.step
    bound = 4000
    with pytest.raises(
        SettlingError, match=rf"not settled within {bound} steps.*unbalanced-force ratio"
    ):
        rve.equilibrate(Control.hydrostatic(P_JAM), max_steps=bound)
    assert bound <= sim.step - step0 <= bound + rve.chunk_steps
    assert sim.unbalanced_force_ratio() > 0.1


def test_a_bound_below_one_step_is_refused(jammed):
    with pytest.raises(ValueError, match="max_steps"):
        RVE(*jammed).equilibrate(Control.hydrostatic(P_JAM), max_steps=0)
