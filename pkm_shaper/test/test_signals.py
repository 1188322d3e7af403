"""Piecewise-linear references and their exact shaping."""

import math

import numpy as np
import pytest

from pkm_shaper.shapers import ImpulseSequence, ShaperError, multi_mode, zv, zvd
from pkm_shaper.signals import PiecewiseLinear, shape


@pytest.fixture
def pl():
    # Segments: [1, 2) from (0, 0) slope (1, 0); jump at 2 to (1, 2) slope (2, -1);
    # jump at 4 to (5, 5), flat; before 1: (-1, -1).
    return PiecewiseLinear(t=[1.0, 2.0, 4.0], r0=[[0, 0], [1, 2], [5, 5]],
                           v=[[1, 0], [2, -1], [0, 0]], initial=[-1, -1])


def test_value_and_slope_hand_computed(pl):
    t = np.array([0.5, 1.0, 1.5, 1.999, 2.0, 3.0, 3.5, 4.0, 10.0])
    expected_value = [[-1, -1], [0, 0], [0.5, 0], [0.999, 0], [1, 2], [3, 1], [4, 0.5],
                      [5, 5], [5, 5]]
    expected_slope = [[0, 0], [1, 0], [1, 0], [1, 0], [2, -1], [2, -1], [2, -1], [0, 0],
                      [0, 0]]
    np.testing.assert_allclose(pl.value(t), expected_value, atol=1e-15)
    np.testing.assert_allclose(pl.slope(t), expected_slope, atol=0)
    assert pl.value(3.0).shape == (2,) and pl.slope(0.0).shape == (2,)
    np.testing.assert_allclose(pl.value(3.0), [3, 1])
    np.testing.assert_allclose(pl.value(0.0), [-1, -1])
    assert pl.n_channels == 2


def test_segment_at_and_breakpoints(pl):
    k, t_k, r0, v, t_next = pl.segment_at(0.0)
    assert (k, t_k, t_next) == (-1, -math.inf, 1.0)
    np.testing.assert_array_equal(r0, [-1, -1])
    np.testing.assert_array_equal(v, [0, 0])
    k, t_k, r0, v, t_next = pl.segment_at(2.0)
    assert (k, t_k, t_next) == (1, 2.0, 4.0)
    np.testing.assert_array_equal(r0, [1, 2])
    np.testing.assert_array_equal(v, [2, -1])
    assert pl.segment_at(100.0)[0] == 2 and pl.segment_at(100.0)[4] == math.inf
    np.testing.assert_array_equal(pl.breakpoints(), [1.0, 2.0, 4.0])


def test_step_ramp_and_constant():
    s = PiecewiseLinear.step(0.5, [0.0, 1.0], [2.0, -1.0])
    np.testing.assert_array_equal(s.value([0.4999, 0.5, 3.0]), [[0, 1], [2, -1], [2, -1]])
    r = PiecewiseLinear.ramp(1.0, [0.0, 1.0], [2.0, -1.0], 4.0)
    np.testing.assert_allclose(r.value([0.0, 1.0, 3.0, 5.0, 9.0]),
                               [[0, 1], [0, 1], [1, 0], [2, -1], [2, -1]])
    np.testing.assert_allclose(r.slope([0.0, 2.0, 5.0]), [[0, 0], [0.5, -0.5], [0, 0]])
    c = PiecewiseLinear.constant([3.0, 4.0])
    np.testing.assert_array_equal(c.value([-1e9, 0.0, 1e9]), [[3, 4]] * 3)
    np.testing.assert_array_equal(c.slope(5.0), [0, 0])
    assert c.breakpoints().size == 0
    assert c.segment_at(0.0)[0] == -1


def test_shifted_scaled_and_added(pl):
    t = np.linspace(-1, 12, 131)
    np.testing.assert_allclose(pl.shifted(0.7).value(t), pl.value(t - 0.7), atol=1e-14)
    np.testing.assert_allclose(pl.scaled(2.5).value(t), 2.5 * pl.value(t))
    np.testing.assert_allclose(pl.scaled([1.0, -1.0]).value(t), pl.value(t) * [1, -1])
    other = PiecewiseLinear.ramp(1.5, [0.0, 0.0], [1.0, 3.0], 2.0)
    total = pl + other
    np.testing.assert_array_equal(total.breakpoints(), [1.0, 1.5, 2.0, 3.5, 4.0])
    np.testing.assert_allclose(total.value(t), pl.value(t) + other.value(t), atol=1e-14)
    np.testing.assert_allclose(total.slope(t), pl.slope(t) + other.slope(t), atol=1e-14)
    np.testing.assert_allclose(sum([pl, other, other]).value(t),
                               pl.value(t) + 2 * other.value(t), atol=1e-14)


def test_bad_signals_are_rejected():
    with pytest.raises(ShaperError, match="strictly increasing"):
        PiecewiseLinear([1.0, 1.0], [[0], [1]], [[0], [0]], [0])
    with pytest.raises(ShaperError, match="shape"):
        PiecewiseLinear([1.0, 2.0], [[0, 0], [1, 1]], [[0], [0]], [0, 0])
    with pytest.raises(ShaperError, match="finite"):
        PiecewiseLinear([1.0], [[float("nan")]], [[0]], [0])
    with pytest.raises(ShaperError, match="duration"):
        PiecewiseLinear.ramp(0.0, [0.0], [1.0], 0.0)
    with pytest.raises(ShaperError, match="sizes differ"):
        PiecewiseLinear.step(0.0, [0.0, 1.0], [1.0])
    with pytest.raises(ShaperError, match="channels"):
        PiecewiseLinear.constant([0.0]) + PiecewiseLinear.constant([0.0, 1.0])


def test_shaped_step_is_the_staircase_of_cumulative_amplitudes():
    seq = zvd(2 * math.pi * 1.3, 0.1)
    start, goal = np.array([0.2, -0.1]), np.array([1.2, 0.4])
    out = shape(PiecewiseLinear.step(0.3, start, goal), seq)
    np.testing.assert_allclose(out.breakpoints(), 0.3 + seq.times, rtol=1e-15)
    t = np.linspace(0.0, 2.0, 777)
    frac = np.array([seq.amplitudes[seq.times <= tt - 0.3].sum() for tt in t])
    np.testing.assert_allclose(out.value(t), start + np.outer(frac, goal - start), atol=1e-14)
    np.testing.assert_array_equal(out.slope(t), np.zeros((t.size, 2)))


@pytest.mark.parametrize("t0", [0.04, 0.05, 0.09, 0.1, 0.37])
def test_shaped_step_takes_the_value_after_each_jump_at_its_knot(t0):
    # For these t0, (t0 + t_i) - t_i < t0 in floating point: a naive evaluation of the
    # delayed copies at the new knots would miss the jump.
    seq = zvd(2 * math.pi * 1.3, 0.1)
    out = shape(PiecewiseLinear.step(t0, [0.0], [1.0]), seq)
    np.testing.assert_allclose(out.value(out.breakpoints())[:, 0], np.cumsum(seq.amplitudes),
                               atol=1e-15)


def test_shaped_ramp_matches_the_sum_of_delayed_ramps():
    seq = multi_mode("zv", [(3.0, 0.05), (17.0, 0.2)])
    ramp = PiecewiseLinear.ramp(0.2, [0.0, 1.0], [1.0, -1.0], 3.0)
    out = shape(ramp, seq)
    t = np.linspace(-0.5, 6.0, 1301)
    expected = sum(a * ramp.value(t - ti) for a, ti in zip(seq.amplitudes, seq.times))
    np.testing.assert_allclose(out.value(t), expected, atol=1e-14)
    np.testing.assert_allclose(out.value(10.0), [1.0, -1.0], atol=1e-15)
    # Once every copy is on its ramp, the slope is the ramp's.
    mid = 0.2 + seq.times[-1] + 0.01
    assert mid < 3.2
    np.testing.assert_allclose(out.slope(mid), [1 / 3, -2 / 3], atol=1e-14)


def test_shaping_a_three_step_signal_with_sixteen_impulses_is_exact():
    seq = multi_mode("zvdd", [(3.0, 0.05), (17.0, 0.2)])
    assert len(seq) == 16
    sig = (PiecewiseLinear.step(0.1, [0.0, 0.0], [0.3, 0.1])
           + PiecewiseLinear.step(1.3, [0.0, 0.0], [-0.2, 0.4])
           + PiecewiseLinear.step(2.2, [0.0, 0.0], [0.5, -0.3]))
    out = shape(sig, seq)
    assert out.breakpoints().size == 48
    reference = sum((sig.shifted(ti).scaled(a) for a, ti in zip(seq.amplitudes, seq.times)),
                    PiecewiseLinear.constant([0.0, 0.0]))
    t = np.linspace(0.0, 6.0, 3001)
    np.testing.assert_allclose(out.value(t), reference.value(t), atol=1e-14)


def test_shaping_a_constant_or_with_a_single_impulse_is_identity(pl):
    c = PiecewiseLinear.constant([1.0, 2.0])
    np.testing.assert_allclose(shape(c, zv(3.0, 0.1)).value(5.0), [1.0, 2.0])
    one = ImpulseSequence([1.0], [0.0])
    t = np.linspace(0, 6, 61)
    np.testing.assert_array_equal(shape(pl, one).value(t), pl.value(t))
