"""The PD law of pkm_controller.pd on its own (not through the plant).

tau_i = sat_i(Kp_i (theta_ref_i - theta_i) + Kd_i (thetadot_ref_i - thetadot_i)), checked
against a formula written here, for the compiled pd_torque (what the plant's integrator
inlines for continuous control), its Python source and the sampled PDController.
"""

import math

import numpy as np
import pytest

from pkm_controller.pd import ControllerError, PDController, PDGains, pd_torque

GAINS = PDGains(kp=(50.0, 30.0), kd=(1.0, 2.5), tau_max=(4.0, 6.0))


def law(kp, kd, tau_max, ref, ref_dot, theta, theta_dot):
    """The law as the paper writes it, with numpy: (tau, saturated)."""
    raw = np.asarray(kp) * (np.asarray(ref) - theta) + np.asarray(kd) * (np.asarray(ref_dot) - theta_dot)
    tau = np.clip(raw, -np.asarray(tau_max), np.asarray(tau_max))
    return tau, np.abs(raw) > np.asarray(tau_max)


def _implementations():
    out = [pytest.param(pd_torque, id="compiled")]
    if hasattr(pd_torque, "py_func"):                  # numba: the source it was compiled from
        out.append(pytest.param(pd_torque.py_func, id="python"))
    return out


@pytest.mark.parametrize("fn", _implementations())
def test_zero_error_gives_zero_torque(fn):
    for ref, ref_dot in ((0.0, 0.0), (1.3, -0.7), (-2.0, 5.0)):
        tau, sat = fn(50.0, 1.0, 10.0, ref, ref_dot, ref, ref_dot)
        assert tau == 0.0 and not sat


@pytest.mark.parametrize("fn", _implementations())
def test_sign_conventions(fn):
    # reference ahead of the joint: positive torque Kp e; joint ahead: negative
    assert fn(50.0, 1.0, math.inf, 0.1, 0.0, 0.0, 0.0) == pytest.approx((5.0, False))
    assert fn(50.0, 1.0, math.inf, 0.0, 0.0, 0.1, 0.0) == pytest.approx((-5.0, False))
    # joint moving forward with a reference at rest: damping against the motion
    assert fn(50.0, 1.0, math.inf, 0.0, 0.0, 0.0, 2.0) == pytest.approx((-2.0, False))


@pytest.mark.parametrize("fn", _implementations())
def test_derivative_acts_on_the_reference_velocity_error(fn):
    # D term is Kd (ref_dot - theta_dot): tracking the reference velocity gives no D torque,
    # a reference velocity alone gives Kd ref_dot (a derivative on -theta_dot only would not)
    assert fn(50.0, 2.0, math.inf, 0.0, 0.3, 0.0, 0.3)[0] == pytest.approx(0.0, abs=1e-15)
    assert fn(50.0, 2.0, math.inf, 0.0, 0.3, 0.0, 0.0)[0] == pytest.approx(0.6)
    base = fn(50.0, 2.0, math.inf, 0.2, 0.1, 0.05, -0.4)[0]
    assert fn(50.0, 2.0, math.inf, 0.2, 0.1 + 0.25, 0.05, -0.4)[0] - base == pytest.approx(2.0 * 0.25)


@pytest.mark.parametrize("fn", _implementations())
def test_saturation_clamps_and_reports(fn):
    assert fn(50.0, 1.0, 4.0, 1.0, 0.0, 0.0, 0.0) == (4.0, True)        # raw 50
    assert fn(50.0, 1.0, 4.0, -1.0, 0.0, 0.0, 0.0) == (-4.0, True)      # raw -50
    assert fn(50.0, 1.0, 4.0, 0.05, 0.0, 0.0, 0.0) == pytest.approx((2.5, False))
    assert fn(40.0, 0.0, 4.0, 0.1, 0.0, 0.0, 0.0) == pytest.approx((4.0, False))   # at the limit: not clamped
    assert fn(50.0, 1.0, math.inf, 100.0, 0.0, 0.0, 0.0) == (5000.0, False)        # inf: no limit


@pytest.mark.parametrize("fn", _implementations())
def test_matches_the_formula_on_random_inputs(fn):
    rng = np.random.default_rng(7)
    for _ in range(200):
        kp, kd = rng.uniform(0, 100), rng.uniform(0, 5)
        tau_max = rng.choice([rng.uniform(0.1, 20), math.inf])
        ref, ref_dot, theta, theta_dot = rng.normal(0, 1, 4)
        tau, sat = fn(kp, kd, tau_max, ref, ref_dot, theta, theta_dot)
        want, want_sat = law(kp, kd, tau_max, ref, ref_dot, theta, theta_dot)
        assert tau == pytest.approx(float(want), rel=1e-12, abs=1e-12) and sat == bool(want_sat)


def test_sampled_controller_gives_the_continuous_law_torque():
    """PDController (the node and the sampled loop) = pd_torque (the continuous loop) per joint."""
    rng = np.random.default_rng(11)
    c = PDController(GAINS)
    for _ in range(200):
        ref, ref_dot, theta, theta_dot = (rng.normal(0, 0.2, 2) for _ in range(4))
        tau = c.compute(ref, ref_dot, theta, theta_dot)
        for i in range(2):
            t_i, s_i = pd_torque(GAINS.kp[i], GAINS.kd[i], GAINS.tau_max[i], ref[i], ref_dot[i], theta[i],
                                 theta_dot[i])
            assert tau[i] == t_i and c.saturated[i] == s_i
        want, want_sat = law(GAINS.kp, GAINS.kd, GAINS.tau_max, ref, ref_dot, theta, theta_dot)
        np.testing.assert_allclose(tau, want, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(c.saturated, want_sat)


def test_each_joint_uses_its_own_gains_and_limit():
    c = PDController(GAINS)
    tau = c.compute([0.01, 0.01], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
    np.testing.assert_allclose(tau, [0.5, 0.3])
    tau = c.compute([1.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])      # raw 50 and 30
    np.testing.assert_array_equal(tau, [4.0, 6.0])
    np.testing.assert_array_equal(c.saturated, [True, True])
    tau = c.compute([0.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])      # only joint 2 saturates
    np.testing.assert_array_equal(tau, [0.0, 6.0])
    np.testing.assert_array_equal(c.saturated, [False, True])


def test_saturation_count_counts_samples_with_any_joint_saturated():
    c = PDController(GAINS)
    zero = [0.0, 0.0]
    c.compute(zero, zero, zero, zero)
    assert c.saturation_count == 0 and not c.saturated.any()
    c.compute([1.0, 1.0], zero, zero, zero)
    c.compute([0.0, -1.0], zero, zero, zero)
    assert c.saturation_count == 2
    c.compute(zero, zero, zero, zero)                       # the flags follow the last sample
    assert c.saturation_count == 2 and not c.saturated.any()


@pytest.mark.parametrize("name, value", [("ref", [math.nan, 0.0]), ("ref_dot", [0.0, math.inf]),
                                         ("theta", [-math.inf, 0.0]), ("theta_dot", [0.0, math.nan])])
def test_non_finite_inputs_are_refused_with_their_name(name, value):
    args = {"ref": [0.0, 0.0], "ref_dot": [0.0, 0.0], "theta": [0.0, 0.0], "theta_dot": [0.0, 0.0]}
    args[name] = value
    with pytest.raises(ControllerError, match=f"^{name} = "):
        PDController(GAINS).compute(**args)


@pytest.mark.parametrize("kw, match", [
    ({"kp": (-1.0, 50.0)}, "kp"), ({"kd": (1.0, math.nan)}, "kd"), ({"kp": (50.0,)}, "kp"),
    ({"tau_max": (0.0, 1.0)}, "tau_max"), ({"tau_max": (math.nan, 1.0)}, "tau_max"),
])
def test_bad_gains_are_refused(kw, match):
    with pytest.raises(ControllerError, match=match):
        PDGains(**kw)


def test_gains_from_the_paper_preset():
    from pkm_msgs_py.robot import load_preset

    g = PDGains.from_robot(load_preset("paper"))
    assert g.kp == (50.0, 50.0) and g.kd == (1.0, 1.0) and g.tau_max == (math.inf, math.inf)


def test_three_actuators_of_a_planar_robot():
    """A planar robot's law: one gain per actuated joint, revolute or prismatic, each saturated."""
    from pkm_msgs_py.robot import load_preset
    g = PDGains.from_robot(load_preset("3prr"))
    assert g.n == 3
    pd = PDController(PDGains((100.0, 200.0, 300.0), (1.0, 2.0, 3.0), (math.inf, 5.0, math.inf)))
    tau = pd.compute([0.1, 0.1, 0.1], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.5, 0.0])
    np.testing.assert_allclose(tau, [10.0, 5.0, 33.0])
    assert pd.saturated.tolist() == [False, True, False] and pd.saturation_count == 1
    with pytest.raises(ControllerError, match=r"^theta = \[0.0, 0.0\]: expected 3 values"):
        pd.compute([0.0] * 3, [0.0] * 3, [0.0, 0.0], [0.0] * 3)
    with pytest.raises(ControllerError, match=r"kp = \(1.0, 1.0, 1.0\), kd = \(1.0, 1.0\)"):
        PDGains((1.0, 1.0, 1.0), (1.0, 1.0), (1.0, 1.0, 1.0))
