"""Die compaction at room temperature (the paper's Fig. 10 analog), 1751 particles, LM and HM at 30
MPa.

A packing is chaotic: another numba / numpy / compiler or thread count gives another trajectory.
The tests run one packing (seed 0; a packing and its two runs cost ~75 s of one core, so several
seeds would multiply the file's runtime) with bounds set from the scatter over packings 0-4,
measured
with NUMBA_NUM_THREADS=1 (numba 0.68.1, numpy 2.4.6), quoted in each test."""

import numpy as np
import pytest

from multisinter.dem.material import get_material
from multisinter.dem.scenes import die, generate_die_packing
from multisinter.dem.simulation import ContactModel

P = 30e6


@pytest.fixture(scope="module")
def packing():
    return generate_die_packing(1751, 200e-6, seed=0)


@pytest.fixture(scope="module")
def runs(packing):
    return {
        el: die(packing, get_material(), ContactModel(el), pressure=P, n_output=30)
        for el in ("hertz", "linear")
    }


def test_packing_is_loose_and_complete(packing):
    # solid fraction measured 0.6053 / 0.6062 / 0.6037 / 0.6049 / 0.6042 on seeds 0-4
    assert len(packing.radii) == 1751
    d = 2 * packing.radii
    assert d.min() >= 5e-6 and d.max() <= 30e-6
    assert np.mean(d) == pytest.approx(15e-6, rel=0.05)  # truncated normal, mean 15 um
    phi = np.sum(4 / 3 * np.pi * packing.radii**3) / (
        np.pi * packing.die_radius**2 * packing.height
    )
    assert 0.55 < phi < 0.64  # loose random packing, below random close packing
    rxy = np.hypot(
        packing.positions[:, 0] - packing.die_radius, packing.positions[:, 1] - packing.die_radius
    )
    assert np.all(rxy + packing.radii < packing.die_radius * (1 + 0.01))


def test_hm_densifies_more_than_lm(runs):
    """Measured on packings 0-4: gain ratio HM/LM 4.9 / 7.3 / 5.4 / 5.6 / 6.0 (mean 5.8, sd 0.9:
    mean - 3 sd 3.1), final densities HM - LM 0.0107 / 0.0129 / 0.0134 / 0.0108 / 0.0122 (>
    0.005)."""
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
    """Quasi-static: the kinetic/elastic energy ratio and the inertia number over the records above
    20 % of the final pressure, and the servo's tracking of the pressure ramp.

    The maximum of kinetic/elastic over one run is set by isolated bursts (a rearrangement turns
    stored elastic energy into kinetic energy in one record), so it is heavy-tailed and differs from
    trajectory to trajectory (the old bound 0.02 failed at 0.021-0.024 for seed 0 on another
    install). Measured on packings 0-4 (1751 particles, NUMBA_NUM_THREADS=1):
    max ratio HM 0.0058 / 0.013 / 0.026 / 0.0034 / 0.0088, LM 0.021 / 0.0036 / 0.034 / 0.045 /
    0.0084
    (all ten: mean 0.017, sd 0.014; LM mean + 3 sd 0.074): asserted < 0.1, which still fails a run
    that is not quasi-static (ratio of order 1). The median is robust: HM 2.0 / 7.1 / 7.8 / 2.1 /
    5.5e-4, LM 1.8 / 0.8 / 2.0 / 2.8 / 1.2e-4 (HM mean + 3 sd 1.3e-3): asserted < 2e-3.
    The inertia number is what the time scaling targets (1e-3 at the final pressure) and what the
    punch-speed cap bounds (3 x target, by construction): every record below 3e-3, and the median
    below the target (measured medians HM 1.2-1.6e-4, LM 1.0-1.3e-5; maxima HM 3.2-5.8e-4).
    Servo: the top-punch pressure follows the ramp within the measured max error HM 0.0105 /
    0.0173 / 0.0174 / 0.0124 / 0.0120 (mean 0.0139, sd 0.0032, mean + 3 sd 0.0236; LM at most
    0.0023): asserted < 0.025 (was 0.02, which the worst seeds come within 13 % of)."""
    ds = runs[elastic]
    late = ds.pressure.values >= 0.2 * P
    ratio = ds.kinetic_energy.values[late] / ds.elastic_energy.values[late]
    # bookkeeping (exact): the reported maximum is the maximum over these records
    assert ds.attrs["max_kinetic_to_elastic_ratio"] == pytest.approx(ratio.max())
    assert np.median(ratio) < 2e-3
    assert ratio.max() < 0.1
    I = ds.inertia_number.values[late]
    assert np.all(I < 3e-3)
    assert np.median(I) < 1e-3
    # the measured top-punch pressure follows the ramp (above 20 % of the final value)
    err = ds.punch_stress_top.values[late] / ds.pressure.values[late] - 1
    assert np.max(np.abs(err)) < 0.025
    assert float(ds.pressure[-1]) == pytest.approx(P, rel=1e-3)


@pytest.mark.parametrize("elastic", ["hertz", "linear"])
def test_love_weber_matches_wall_stresses(runs, elastic):
    """Love-Weber stress of the assembly (particle and wall contacts) against the stresses measured
    on
    the punches and on the die wall; the difference is the inertial term, small in a quasi-static
    run.
    Measured on packings 0-4: max axial difference HM 0.0068 / 0.0035 / 0.0047 / 0.0044 / 0.0060
    (mean + 3 sd 0.0090), LM 0.0034-0.0051 (0.0065); lateral at most 0.0017; asserted 0.01. Bottom /
    top punch 0.951-0.991 (HM), 0.958-0.995 (LM): inside (0.9, 1.01)."""
    ds = runs[elastic]
    late = ds.pressure.values >= 0.2 * P
    s = ds.stress.values[late]
    axial = 0.5 * (ds.punch_stress_top.values + ds.punch_stress_bottom.values)[late]
    np.testing.assert_allclose(-s[:, 2, 2], axial, rtol=0.01)
    np.testing.assert_allclose(
        -0.5 * (s[:, 0, 0] + s[:, 1, 1]), ds.wall_stress.values[late], rtol=0.01
    )
    # wall friction (mu = 0.02) carries part of the load: bottom below top, by less than 10 %
    bot, top = ds.punch_stress_bottom.values[late], ds.punch_stress_top.values[late]
    assert np.all(bot < top * 1.01) and np.all(bot > 0.9 * top)
