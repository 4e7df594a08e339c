"""Die compaction at room temperature (the paper's Fig. 10 analog), 1751 particles, LM and HM at 30 MPa."""


import numpy as np
import pytest

from dem.material import get_material
from dem.scenes import die, generate_die_packing
from dem.simulation import ContactModel

P = 30e6


@pytest.fixture(scope="module")
def packing():
    return generate_die_packing(1751, 200e-6, seed=0)


@pytest.fixture(scope="module")
def runs(packing):
    return {el: die(packing, get_material(), ContactModel(el), pressure=P, n_output=30) for el in ("hertz", "linear")}


def test_packing_is_loose_and_complete(packing):
    assert len(packing.radii) == 1751
    d = 2 * packing.radii
    assert d.min() >= 5e-6 and d.max() <= 30e-6
    assert np.mean(d) == pytest.approx(15e-6, rel=0.05)  # truncated normal, mean 15 um
    phi = np.sum(4 / 3 * np.pi * packing.radii**3) / (np.pi * packing.die_radius**2 * packing.height)
    assert 0.55 < phi < 0.64  # loose random packing, below random close packing
    rxy = np.hypot(packing.positions[:, 0] - packing.die_radius, packing.positions[:, 1] - packing.die_radius)
    assert np.all(rxy + packing.radii < packing.die_radius * (1 + 0.01))


def test_hm_densifies_more_than_lm(runs):
    hm, lm = runs["hertz"], runs["linear"]
    for ds in (hm, lm):
        assert ds.relative_density.attrs["units"] == "1"
        assert ds.pressure.attrs["units"] == "Pa"
        assert ds.attrs["time_scaling"] > 1
    gain_hm = float(hm.relative_density[-1] - hm.relative_density[0])
    gain_lm = float(lm.relative_density[-1] - lm.relative_density[0])
    # Fig. 10: HM, softer below 50 MPa (Fig. 4), densifies more; here by a factor > 3
    assert float(hm.relative_density[-1]) > float(lm.relative_density[-1]) + 0.005
    assert gain_hm > 3 * gain_lm > 0


def test_density_is_mass_over_cylinder_volume(runs, packing):
    ds = runs["hertz"]
    m = np.sum(5910 * 4 / 3 * np.pi * packing.radii**3)
    V = np.pi * packing.die_radius**2 * ds.height.values
    np.testing.assert_allclose(ds.relative_density.values, m / (5910 * V), rtol=1e-12)


@pytest.mark.parametrize("elastic", ["hertz", "linear"])
def test_quasi_static_and_servo_tracking(runs, elastic):
    ds = runs[elastic]
    late = ds.pressure.values >= 0.2 * P
    ratio = ds.kinetic_energy.values[late] / ds.elastic_energy.values[late]
    assert ratio.max() < 0.02
    assert ds.attrs["max_kinetic_to_elastic_ratio"] == pytest.approx(ratio.max())
    # the measured top-punch pressure follows the ramp within 2 % (above 20 % of the final value)
    err = ds.punch_stress_top.values[late] / ds.pressure.values[late] - 1
    assert np.max(np.abs(err)) < 0.02
    assert float(ds.pressure[-1]) == pytest.approx(P, rel=1e-3)
    assert np.all(ds.inertia_number.values[late] < 3e-3)


@pytest.mark.parametrize("elastic", ["hertz", "linear"])
def test_love_weber_matches_wall_stresses(runs, elastic):
    """Love-Weber stress of the assembly (particle and wall contacts) against the stresses measured on
    the punches and on the die wall; the difference is the inertial term, small in a quasi-static run."""
    ds = runs[elastic]
    late = ds.pressure.values >= 0.2 * P
    s = ds.stress.values[late]
    axial = 0.5 * (ds.punch_stress_top.values + ds.punch_stress_bottom.values)[late]
    np.testing.assert_allclose(-s[:, 2, 2], axial, rtol=0.01)
    np.testing.assert_allclose(-0.5 * (s[:, 0, 0] + s[:, 1, 1]), ds.wall_stress.values[late], rtol=0.01)
    # wall friction (mu = 0.02) carries part of the load: bottom below top, by less than 10 %
    bot, top = ds.punch_stress_bottom.values[late], ds.punch_stress_top.values[late]
    assert np.all(bot < top * 1.01) and np.all(bot > 0.9 * top)

