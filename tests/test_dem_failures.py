"""Bad input is rejected before any work with the key and value named; runs that go bad stop with
the step, the cause and the last good state saved."""

import math
import re

import numpy as np
import pytest
import xarray as xr

from multisinter.dem.material import get_material
from multisinter.dem.packing import sample_radii
from multisinter.dem.scenes import periodic_packing
from multisinter.dem.simulation import ContactModel, Simulation, SimulationError

R = 10e-6


def _pair(gap=0.0, **kw):
    c = 40e-6
    pos = np.array([[c, c, c - R - gap / 2], [c, c, c + R + gap / 2]])
    return pos, np.array([R, R])


@pytest.mark.parametrize(
    "key,value,match",
    [
        ("youngs_modulus", -1e9, "youngs_modulus"),
        ("poisson_ratio", 0.5, "poisson_ratio"),
        ("poisson_ratio", -1.0, "poisson_ratio"),
        ("friction", -0.01, "friction"),
        ("density", 0.0, "density"),
        ("dihedral_angle_deg", 190.0, "dihedral_angle_deg"),
    ],
)
def test_non_physical_material_rejected(key, value, match):
    with pytest.raises(ValueError, match=match) as e:
        get_material("NiAl", **{key: value})
    assert repr(value) in str(e.value) or str(value) in str(e.value)


def test_bad_contact_and_radii_rejected():
    with pytest.raises(ValueError, match="contact.elastic"):
        ContactModel("hooke")
    with pytest.raises(ValueError, match="contact.friction"):
        ContactModel("hertz", friction=-1.0)
    pos, r = _pair(1e-6)
    with pytest.raises(ValueError, match="radius must be > 0, got -1e-05"):
        Simulation(
            pos, [R, -R], get_material(), ContactModel(), H=np.eye(3) * 80e-6, periodic=[False] * 3
        )
    with pytest.raises(ValueError, match="packing.distribution"):
        sample_radii(10, np.random.default_rng(0), "lognormal")
    with pytest.raises(ValueError, match="packing.r_min"):
        sample_radii(10, np.random.default_rng(0), "uniform", r_min=5e-6, r_max=1e-6)


def test_initial_overlap_limit():
    pos, r = _pair(gap=-0.1 * R)  # overlap 0.1 R = 0.2 r_eff
    with pytest.raises(
        ValueError,
        match=r"initial overlap .* 0\.2000 r_eff, above the limit numerics.overlap_limit = 0.05",
    ):
        Simulation(
            pos, r, get_material(), ContactModel(), H=np.eye(3) * 80e-6, periodic=[False] * 3
        )
    Simulation(
        pos,
        r,
        get_material(),
        ContactModel(),
        H=np.eye(3) * 80e-6,
        periodic=[False] * 3,
        overlap_limit=0.3,
    )


def test_step_above_critical_rejected():
    pos, r = _pair(gap=0.01 * R)
    sim = Simulation(
        pos, r, get_material(), ContactModel("linear"), H=np.eye(3) * 80e-6, periodic=[False] * 3
    )
    # LM: k = 4 beta E r_eff, m_eff = m/2 -> dt_c = 2 sqrt(m_eff/k) for the pair, the wall bound is
    # equal
    m = 5910 * 4 / 3 * math.pi * R**3
    dtc = 2 * math.sqrt(0.5 * m / (4 * 0.5 * 183e9 * R / 2))
    assert sim.dt_critical == pytest.approx(dtc, rel=1e-12)
    with pytest.raises(ValueError, match="numerics.dt = .* exceeds the critical step"):
        Simulation(
            pos,
            r,
            get_material(),
            ContactModel("linear"),
            H=np.eye(3) * 80e-6,
            periodic=[False] * 3,
            dt=1.01 * dtc,
        )
    with pytest.raises(ValueError, match="numerics.safety"):
        Simulation(
            pos,
            r,
            get_material(),
            ContactModel(),
            H=np.eye(3) * 80e-6,
            periodic=[False] * 3,
            safety=1.5,
        )


# The packing is compressed to 0.64, the jamming point of frictionless monodisperse spheres, so
# its largest overlap depends on the trajectory: measured 0.045 / 0.063 / 0.038 / 0.075 / 0.036 /
# 0.062 / 0.027 / 0.048 r_eff on seeds 0-7 (mean 0.049, sd 0.017, mean + 3 sd 0.10) against the
# default limit 0.05. These tests are about stability, not the initial overlap: 0.15.
OVERLAP_LIMIT = 0.15


@pytest.fixture(scope="module")
def jammed_packing():
    return periodic_packing(120, seed=1, solid_fraction=0.64, relax_steps=500)


def _jammed_at_fixed_step(tmp_path, packing, fraction):
    """The jammed packing (LM) settled for 500 adaptive steps, then switched to a fixed step of
    ``fraction`` of the single-contact critical step; failures are written to ``tmp_path``."""
    pos, r, H = packing
    path = tmp_path / "failed.nc"
    sim = Simulation(
        pos,
        r,
        get_material(),
        ContactModel("linear"),
        H=H,
        periodic=[True] * 3,
        failure_path=str(path),
        overlap_limit=OVERLAP_LIMIT,
    )
    sim.run(500)  # settle the (Hertz-made) packing with the linear law at the adaptive step
    sim.dt = fraction * sim.dt_critical
    sim.fixed_dt = True
    return sim, path


def test_unstable_fixed_step_stops_the_run(tmp_path, jammed_packing):
    """Leap-frog with a dashpot is stable only for dt < dt_c (sqrt(1 + xi^2) - xi) on one contact
    (0.445 dt_c for xi = 0.9) and for less in a jammed packing, where particles are caged by several
    damped contacts: a fixed step of 0.9 dt_c is unstable. The damped-assembly limit
    (Simulation.spectral_step) stops the run after its first call of the kernel with both limits
    named and the
    last good state on disk."""
    sim, path = _jammed_at_fixed_step(tmp_path, jammed_packing, 0.9)
    step0 = sim.step
    with pytest.raises(SimulationError, match="damped assembly") as e:
        sim.run(20)
    err = e.value
    assert step0 < err.step <= step0 + 20 and err.state_path == str(
        path
    )  # a rebuild may end the chunk early
    dt_spec = float(re.search(r"([0-9.e+-]+) s of the damped assembly", err.cause).group(1))
    assert (
        dt_spec < 0.445 * sim.dt_critical
    )  # below the single-contact damped limit: caged particles
    ds = xr.open_dataset(path)
    assert np.all(np.isfinite(ds.position.values)) and step0 <= ds.attrs["step"] < err.step


def test_unstable_step_blows_up_with_saved_state(tmp_path, jammed_packing):
    """The same unstable step with the stability checks disabled (an instability they miss): the
    run blows up and must stop with the cause and the last good state on disk."""
    sim, path = _jammed_at_fixed_step(tmp_path, jammed_packing, 0.9)
    sim.spectral_step = lambda: math.inf
    with pytest.raises(SimulationError) as e:
        for _ in range(400):
            sim.run(50)
    err = e.value
    assert err.cause.startswith(("runaway kinetic energy", "non-finite"))
    assert err.step > 0 and err.state_path == str(path)
    ds = xr.open_dataset(path)
    assert np.all(np.isfinite(ds.position.values))
    assert ds.attrs["step"] < err.step
    assert f"step {err.step}" in str(err)


def test_nan_is_detected(tmp_path):
    pos, r = _pair(gap=0.05 * R)
    sim = Simulation(
        pos,
        r,
        get_material(),
        ContactModel(),
        H=np.eye(3) * 80e-6,
        periodic=[False] * 3,
        failure_path=str(tmp_path / "nan.nc"),
    )
    sim.run(3)
    sim.vel[0, 0] = np.nan
    with pytest.raises(SimulationError, match="NaN"):
        sim.run(10)
    assert (tmp_path / "nan.nc").exists()


def test_collapsing_adaptive_step_stops_the_run(tmp_path):
    """A contact that goes unstable raises the stiffness it reports every step, so the adaptive step
    shrinks chunk after chunk (seen in a cooling die with necks at the cap and 36x the paper's
    diffusivity: 2.3e-9 s -> 2e-19 s, velocities 1e49 m/s, a run that never ends). Legitimate
    stiffening lowers the critical step by about 5x at most, so a step below 1/100 of the initial
    one stops the run with the cause and the last good state. Here the collapse is injected: the
    critical step reported drops 1000x after the first chunk."""
    pos, r = _pair(gap=-0.01 * R)
    path = tmp_path / "collapse.nc"
    sim = Simulation(
        pos,
        r,
        get_material(),
        ContactModel(),
        H=np.eye(3) * 80e-6,
        periodic=[False] * 3,
        failure_path=str(path),
    )
    dt0 = sim.dt
    sim.run(20)
    assert sim.dt == pytest.approx(dt0, rel=0.5)  # a healthy pair keeps its step
    sim.critical_step = lambda: 1e-3 * sim.dt_critical
    with pytest.raises(SimulationError, match="time step collapsed") as e:
        sim.run(20)
    assert e.value.state_path == str(path) and path.exists()
    assert "particle" in e.value.cause and "k_n/m_eff" in e.value.cause
