import numpy as np
import pytest

from multisinter.dem import ProcessSchedule, get_material


def test_hot_pressing_schedule_values():
    s = ProcessSchedule.hot_pressing(pressure=30e6)
    assert s.names == ("loading", "heating", "sintering", "cooling", "unloading")
    # heating 293.15 -> 1673.15 K at 20 K/min takes 1380/20 min = 4140 s
    assert s.stages[1].duration == pytest.approx(4140.0, rel=1e-12)
    b = s.boundaries
    assert s.pressure(30.0) == pytest.approx(15e6, rel=1e-12)  # mid-ramp of 60 s loading
    assert s.temperature(b[1] + 2070.0) == pytest.approx(983.15, rel=1e-12)
    assert s.stage_name(b[2] + 1.0) == "sintering"
    t_sw = s.first_time_at_temperature(955.5)
    assert t_sw == pytest.approx(60.0 + (955.5 - 293.15) * 3.0, rel=1e-12)
    assert s.scaled(10.0).duration == pytest.approx(s.duration / 10.0, rel=1e-12)


def test_schedule_rejects_bad_input():
    with pytest.raises(ValueError, match="duration"):
        ProcessSchedule.loading_only(30e6, duration=-1.0)
    with pytest.raises(ValueError, match="p_end"):
        ProcessSchedule.loading_only(-5.0)


def test_material_derived_and_validation():
    m = get_material("NiAl")
    assert m.E_star == pytest.approx(183e9 / (2 * (1 - 0.318**2)), rel=1e-12)
    G = 183e9 / (2 * 1.318)
    assert m.G_star == pytest.approx(G / (2 * (2 - 0.318)), rel=1e-12)
    # D_gb at 1400 C from Eq. 16
    assert m.D_gb(1673.15) == pytest.approx(
        2.55e-5 * np.exp(-184e3 / (8.314462618 * 1673.15)), rel=1e-12
    )
    assert m.T_switch == pytest.approx(955.5)
    assert m.theoretical_density(293.15) == pytest.approx(5910.0)
    with pytest.raises(ValueError, match="poisson_ratio"):
        get_material("NiAl", poisson_ratio=0.5)
    with pytest.raises(ValueError, match="youngs_modulus"):
        get_material("NiAl", youngs_modulus=-1.0)
    with pytest.raises(ValueError, match="friction"):
        get_material("NiAl", friction=-0.1)
    with pytest.raises(KeyError, match="bogus"):
        get_material("NiAl", bogus=1.0)
