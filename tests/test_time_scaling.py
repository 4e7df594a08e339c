"""The time-scaling controller of SPEC 4 (dem.time_scaling) against hand-computed values.

Values built from powers of two are exact in binary floating point, so those checks use ``==``;
the others state their tolerance next to it.
"""

import math

import numpy as np
import pytest

from multisinter.dem.time_scaling import (
    LogRateWindow,
    TimeScalingController,
    clipped_factor,
    factor_for_rate,
    inertia_number,
    landing_chunk,
    least_squares_slope,
    rescaled_factor,
)

EPS = np.finfo(float).eps


def test_inertia_number():
    # |eps_dot| d sqrt(rho / p) = 2 * 1e-5 * sqrt(4 / 1) = 4e-5 (two roundings of 1e-5 products: 2
    # ulp)
    assert inertia_number(-2.0, 1e-5, 4.0, 1.0) == pytest.approx(4e-5, rel=2 * EPS)
    assert inertia_number(1.0, 1.0, 1.0, 0.0) == pytest.approx(
        1e15, rel=2 * EPS
    )  # p floored at 1e-30


def test_landing_chunk_full_when_the_mark_is_beyond():
    # a full chunk covers n s_t dt = 200 * 0.25 * 0.5 = 25 s
    assert landing_chunk(30.0, 0.25, 0.5, 200) == (200, 0.25)


def test_landing_chunk_exact_fit_keeps_the_factor():
    # 10 s at s_t dt = 0.125 s per step: exactly 80 steps at the same factor
    assert landing_chunk(10.0, 0.25, 0.5, 200) == (80, 0.25)
    # the mark exactly at the chunk end lands too (<=), with the full length
    assert landing_chunk(25.0, 0.25, 0.5, 200) == (200, 0.25)


def test_landing_chunk_shortened_uses_a_smaller_factor():
    # 10.1 s: ceil(10.1 / 0.125) = ceil(80.8) = 81 steps at s_c = 10.1 / (81 * 0.5)
    n, s_c = landing_chunk(10.1, 0.25, 0.5, 200)
    assert n == 81
    assert s_c == 10.1 / 40.5
    assert s_c < 0.25
    # the chunk ends on the mark: n s_c dt = remaining up to the two roundings of s_c and the
    # product
    assert n * s_c * 0.5 == pytest.approx(10.1, rel=2 * EPS)
    # a mark closer than one step: one step at the factor that reaches it
    assert landing_chunk(0.01, 0.25, 0.5, 200) == (1, 0.01 / 0.5)


def test_clipped_factor():
    assert clipped_factor(10.0, 1.0, 2.0) == 2.0
    assert clipped_factor(0.1, 1.0, 2.0) == 0.5
    assert clipped_factor(1.3, 1.0, 2.0) == 1.3
    assert clipped_factor(None, 3.0, 2.0) == 6.0  # no rate measured: grow by the limit


def test_rescaled_factor_and_factor_for_rate():
    assert rescaled_factor(4.0, 2.0**-9, 2.0**-10) == 2.0
    assert rescaled_factor(4.0, 0.0, 1e-3) is None
    # I_target / (t_I eps_dot) = 2^-10 / (2^-4 2^-2) = 2^-4
    assert factor_for_rate(2.0**-2, 2.0**-4, 2.0**-10) == 2.0**-4


def test_controller_per_chunk_limits_about_the_controller_factor():
    c = TimeScalingController(1.0, 1e-3, 200)
    assert c.plan(None, 1.0) == (200, 1.0)
    assert c.update(100.0) == 2.0  # at most 2x per chunk
    assert c.update(None) == 4.0
    # a shortened landing chunk: its factor is smaller, the limits stay about s_t
    n, s_c = c.plan(20.0, 0.5)  # ceil(20 / (4 * 0.5)) = 10 steps at s_c = 4
    assert (n, s_c) == (10, 4.0)
    n, s_c = c.plan(21.0, 0.5)  # ceil(10.5) = 11 steps at 21 / 5.5
    assert n == 11 and s_c < 4.0
    assert c.update(0.1) == 2.0  # 0.5 * s_t, not 0.5 * s_c


def test_controller_limits_about_the_chunk_factor():
    c = TimeScalingController(4.0, 2.0**-10, 100, about_chunk=True)
    c.plan(2.0, 1.0)  # ceil(2 / 4) = 1 step at s_c = 2
    assert (c.n, c.chunk_factor) == (1, 2.0)
    # I at s_c twice the target: s_c I_target / I = 1; clipped to [s_c / 2, 2 s_c] = [1, 4]
    assert c.update_from_inertia(2.0**-9) == 1.0
    assert c.update_from_inertia(0.0) == 4.0  # no rate: 2 s_c, s_c = 2 still the last chunk's


def test_controller_limit_per_steps_and_cap():
    c = TimeScalingController(8.0, 1e-3, 200, max_change=2.0, change_steps=200.0)
    c.plan(None, 1.0)
    assert c.limit() == 2.0
    c.plan(8.0 * 50, 1.0)  # 50 steps: 2^(50/200) = 2^0.25 (pow is correctly rounded to 1 ulp)
    assert c.n == 50
    assert c.limit() == pytest.approx(2.0**0.25, rel=EPS)
    assert c.update(1e9) == pytest.approx(8.0 * 2.0**0.25, rel=2 * EPS)
    c.cap(3.0)
    assert c.factor == 3.0
    c.cap(5.0)
    assert c.factor == 3.0


def test_controller_cut_when_the_servo_is_saturated():
    """A saturated pressure servo: the measured rate is the punch's speed limit, so the inertia
    number is ignored and the factor is cut by the load ratio, at least halved, at most by
    SERVO_CUT, past the usual 2x limit; without a load ratio the inertia rule applies."""
    from multisinter.dem.time_scaling import SERVO_CUT

    c = TimeScalingController(1e8, 1e-3, 200, max_change=2.0, change_steps=200.0)
    c.plan(None, 1.0)
    assert (
        c.update_from_inertia(1e-4, load_ratio=0.9) == 0.5e8
    )  # small deficit: halved, whatever I says
    assert c.update_from_inertia(1e-4, load_ratio=0.2) == pytest.approx(
        0.1e8, rel=EPS
    )  # by the ratio
    assert c.update_from_inertia(1e-4, load_ratio=0.0) == pytest.approx(0.1e8 / SERVO_CUT, rel=EPS)
    f = c.factor
    assert c.update_from_inertia(1e-3) == f  # at the target and not saturated: unchanged


def test_least_squares_slope_against_polyfit():
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0.0, 50.0, 25))
    y = 0.3 - 2e-3 * t + 1e-4 * rng.standard_normal(25)
    ref = np.polyfit(t, y, 1)[0]
    # both are backward-stable least-squares solutions: they agree to about cond(V) eps
    V = np.vander(t, 2)
    tol = 100 * np.linalg.cond(V) * EPS
    assert least_squares_slope(t, y) == pytest.approx(ref, rel=tol)
    assert least_squares_slope([1.0, 1.0], [0.0, 5.0]) == 0.0  # t does not advance


def test_rate_window_keeps_the_last_steps_of_the_stage():
    w = LogRateWindow(300)
    r = -1e-3
    w.start(0, 0.0, 1.0, 0)
    for k in range(100, 1001, 100):
        w.add(k * 0.1, math.exp(r * k * 0.1), k)
    # a point leaves once the next is 300 steps old: the window is steps 700 .. 1000
    assert w.k == [700, 800, 900, 1000]
    # ln h is linear in t: the slope is r up to the rounding of exp/log and the sums (~10 ulp)
    assert w.rate() == pytest.approx(abs(r), rel=1e-12)
    w.start(1, 100.0, 0.5, 1000)  # a new stage starts afresh
    assert (w.stage, w.t, w.k) == (1, [100.0], [1000])


def test_controller_state_roundtrip():
    c = TimeScalingController(0.7, 1e-3, 200, change_steps=200.0, window=LogRateWindow(1000))
    c.window.start(2, 1.0, 2.0, 10)
    c.window.add(1.5, 1.9, 210)
    st = c.state()
    assert set(st) == {
        "s_t",
        "win_stage",
        "win_t",
        "win_lnh",
        "win_k",
    }  # the checkpoint keys of hot_pressing
    d = TimeScalingController(None, 1e-3, 200, change_steps=200.0, window=LogRateWindow(1000))
    d.restore(st)
    assert d.factor == 0.7
    assert (d.window.stage, d.window.t, d.window.lnh, d.window.k) == (
        2,
        [1.0, 1.5],
        c.window.lnh,
        [10, 210],
    )
    assert d.window.rate() == c.window.rate()
