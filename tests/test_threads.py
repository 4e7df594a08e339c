"""The thread-count rule of dem.threads on a simulated host (the readings of /proc/stat and of the
process's own CPU time replaced), and that a run's result does not depend on it."""

import numba
import numpy as np
import pytest

from multisinter.dem import threads as TH


class FakeHost:
    """A host of ``n`` CPUs on which other processes burn ``other`` cores and this one ``own``."""

    def __init__(self, monkeypatch, n=2, other=0.0, own=1.0):
        self.t, self.n, self.other, self.own = 100.0, n, other, own
        self.busy, self.cpu = 0.0, 0.0
        monkeypatch.setattr(TH, "_host_busy", lambda: (self.busy, self.n))
        monkeypatch.setattr(TH, "_own_cpu", lambda: self.cpu)
        monkeypatch.setattr(TH, "_n_cpu_available", lambda: self.n)
        monkeypatch.setattr(TH.time, "perf_counter", lambda: self.t)
        monkeypatch.setattr(TH.time, "sleep", self.advance)

    def advance(self, dt):
        self.t += dt
        self.busy += (self.other + self.own) * dt
        self.cpu += self.own * dt


@pytest.mark.parametrize("other, expected", [(0.0, 2), (0.3, 2), (0.6, 1), (1.0, 1), (1.9, 1)])
def test_two_threads_only_when_half_a_core_is_idle(monkeypatch, other, expected):
    host = FakeHost(monkeypatch, other=other)
    pol = TH.ThreadPolicy()
    assert pol.choose(2) == expected  # the first call samples the host
    host.advance(1.0)
    assert pol.choose(2) == expected
    assert pol.other_cores == pytest.approx(other, abs=1e-9)


def test_the_choice_follows_the_load_and_never_exceeds_the_request(monkeypatch):
    host = FakeHost(monkeypatch, n=4, other=0.0, own=4.0)
    pol = TH.ThreadPolicy()
    assert pol.choose(4) == 4 and pol.choose(3) == 3  # within MIN_INTERVAL: the last choice, capped
    host.other = 2.0
    host.advance(1.0)
    assert pol.choose(4) == 2
    host.other = 0.0
    host.advance(1.0)
    assert pol.choose(4) == 4


def test_one_thread_requested_or_fixed_mode_reads_nothing(monkeypatch):
    monkeypatch.setattr(TH, "_host_busy", lambda: pytest.fail("read /proc/stat"))
    assert TH.ThreadPolicy().choose(1) == 1
    monkeypatch.setenv(TH.ENV, "fixed")
    assert TH.ThreadPolicy().choose(2) == 2
    monkeypatch.setenv(TH.ENV, "sometimes")
    with pytest.raises(ValueError, match="MULTISINTER_THREADS"):
        TH.ThreadPolicy()


def test_call_restores_the_requested_count(monkeypatch):
    FakeHost(monkeypatch, other=1.0)
    pol = TH.ThreadPolicy()
    numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
    requested = numba.get_num_threads()
    seen = pol.call(numba.get_num_threads)
    assert seen == 1 and numba.get_num_threads() == requested
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two numba threads")
def test_a_run_is_the_same_whatever_the_policy_chooses(monkeypatch):
    """Forced to one thread by a loaded (fake) host, a run gives the bits of the two-thread run."""
    from multisinter.dem.material import get_material
    from multisinter.dem.scenes import periodic_packing
    from multisinter.dem.simulation import ContactModel, Simulation

    pos, radii, H = periodic_packing(
        120,
        seed=3,
        distribution="uniform",
        r_min=8e-6,
        r_max=12e-6,
        solid_fraction=0.64,
        relax_steps=500,
    )
    out = []
    for other in (0.0, 1.5):
        FakeHost(monkeypatch, other=other)
        monkeypatch.setattr(TH, "POLICY", TH.ThreadPolicy())
        import multisinter.dem.simulation as S

        monkeypatch.setattr(S, "THREADS", TH.POLICY)
        numba.set_num_threads(2)
        sim = Simulation(
            pos, radii, get_material(), ContactModel("hertz"), H=H, periodic=[True] * 3
        )
        sim.set_velocity_gradient(np.diag([1e3, -1e3, 0.0]))
        sim.run(600)
        out.append((TH.POLICY.choice, sim.pos.copy(), sim.vel.copy()))
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    assert (out[0][0], out[1][0]) == (2, 1)
    np.testing.assert_array_equal(out[0][1], out[1][1])
    np.testing.assert_array_equal(out[0][2], out[1][2])


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two numba threads")
@pytest.mark.parametrize("sintering", [False, True], ids=["friction", "sintering"])
def test_the_one_thread_variant_gives_the_bits_of_the_parallel_one(monkeypatch, sintering):
    """One requested thread runs advance's plain-loop variant (compiled without numba's parallel
    passes), two the block-parallel one (dem.kernels.BLOCK pairs or particles per block, over a
    packing of several blocks): the same bits on the friction and on the sintering path."""
    import multisinter.dem.simulation as S
    from multisinter.dem import kernels as K
    from multisinter.dem.material import T_ROOM, get_material
    from multisinter.dem.scenes import periodic_packing
    from multisinter.dem.simulation import ContactModel, Simulation

    monkeypatch.setattr(S.THREADS, "mode", "fixed")  # two threads even on a loaded host
    pos, radii, H = periodic_packing(
        300,
        seed=4,
        distribution="uniform",
        r_min=8e-6,
        r_max=12e-6,
        solid_fraction=0.64,
        relax_steps=300,
    )
    assert pos.shape[0] > 3 * K.BLOCK
    mat = get_material()
    if sintering:
        # the cell and the centres expand with the radii (as RVE.set_temperature does): a jump of
        # the radii alone by alpha dT = 2 % overlaps every contact at once, and on some machines'
        # trajectories the kinetic energy ran away within 8 steps
        f = 1.0 + mat.thermal_expansion * (1673.15 - T_ROOM)
        pos, H = pos * f, H * f
    out = []
    for th in (1, 2):
        numba.set_num_threads(th)
        sim = Simulation(pos, radii, mat, ContactModel("hertz"), H=H, periodic=[True] * 3)
        if sintering:
            sim.enable_sintering(time_scaling=1e3)
            sim.set_temperature(1673.15)
        sim.set_velocity_gradient(np.diag([-2e2, -2e2, -2e2]))
        sim.run(400)
        out.append((sim.pos.copy(), sim.vel.copy(), sim.hist.copy()))
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    assert sim.pi.shape[0] > 3 * K.BLOCK
    if sintering:
        assert (
            sim.sintering_active and np.count_nonzero(sim.hist[:, K.H_STATE] == K.SINTERING) > 100
        )
    # the variants compiled: a plain-loop one (parallel=None) and a parallel one (an array)
    last = {str(sig[-1]) for sig in K.advance.signatures}
    assert "none" in last and any(s.startswith("array") for s in last)
    for a, b in zip(out[0], out[1]):
        np.testing.assert_array_equal(a, b)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two numba threads")
def test_the_one_thread_variant_gives_the_bits_of_the_parallel_one_with_walls(monkeypatch):
    """The same with walls (a box of six plane walls pressed onto a packing, friction and rotation
    on): the plain loops add the pair forces to the wall and external forces as they go, the
    parallel ones gather them after the wall pass; both must add the same terms in the same
    order."""
    import multisinter.dem.simulation as S
    from multisinter.dem import kernels as K
    from multisinter.dem.material import get_material
    from multisinter.dem.scenes import periodic_packing
    from multisinter.dem.simulation import ContactModel, Simulation, Walls

    monkeypatch.setattr(S.THREADS, "mode", "fixed")
    pos, radii, H = periodic_packing(
        300,
        seed=5,
        distribution="uniform",
        r_min=8e-6,
        r_max=12e-6,
        solid_fraction=0.64,
        relax_steps=300,
    )
    side = np.diag(H)
    # walls pressed 0.2 um (2 % of a radius) into the outermost particles
    lo = (pos - radii[:, None]).min(axis=0) + 0.2e-6
    hi = (pos + radii[:, None]).max(axis=0) - 0.2e-6
    walls = Walls.build(
        [
            {
                "name": f"{a}{s}",
                "kind": "plane",
                "point": list(np.where(np.arange(3) == a, lo if s == "-" else hi, 0.5 * side)),
                "normal": list(np.where(np.arange(3) == a, 1.0 if s == "-" else -1.0, 0.0)),
            }
            for a in range(3)
            for s in "-+"
        ]
    )
    out = []
    for th in (1, 2):
        numba.set_num_threads(th)
        sim = Simulation(
            pos,
            radii,
            get_material(),
            ContactModel("hertz"),
            H=H,
            periodic=[False] * 3,
            walls=walls,
            overlap_limit=None,
        )
        sim.ext_force[:, 2] = -1e-5  # an external force on every particle
        sim.run(400)
        out.append((sim.pos.copy(), sim.vel.copy(), sim.omega.copy(), sim.wforce.copy()))
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    # the walls carry load and the particles spin
    assert sim.pi.shape[0] > 3 * K.BLOCK and sim.wforce[:, K.WF_NORMAL].sum() > 0.0
    assert np.abs(sim.omega).max() > 0.0
    for a, b in zip(out[0], out[1]):
        np.testing.assert_array_equal(a, b)
