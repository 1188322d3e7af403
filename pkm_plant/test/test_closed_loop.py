"""pkm_plant.closed_loop: the one closed-loop step (PD law + the model's integration step).

The runner, its batch and the shaper's prediction all advance through it (their agreement is
tested where they are: lockstep = offline, run_batch = run, the refined design's end state);
here: that a period is the saturated PD law held over the plant's own step, bit for bit, and
that another model's step gets the same closed loop (for_model) about its own coordinates.
"""

import numpy as np
import pytest

from pkm_msgs_py.control_law import saturated_pd
from pkm_msgs_py.jit import njit
from pkm_msgs_py.robot import load_preset
from pkm_plant import closed_loop
from pkm_plant import integrators as itg
from pkm_plant.plant import Plant

ROBOT = load_preset("paper")
GAINS = np.array([*ROBOT.kp, *ROBOT.kd, *ROBOT.tau_max], float)


def _work():
    return (np.empty((4, 8)), np.empty((4, itg.N_AUX)), np.zeros((itg.MAX_EVENTS, 3)), np.zeros(4),
            np.empty((itg.MAX_STAGES, 8)), np.empty(8))


@pytest.mark.parametrize("kind", ["hold", "servo"])
def test_a_step_is_the_pd_law_over_the_plants_own_integration(kind):
    x0 = Plant.rest_state(ROBOT, (0.6, 1.15))
    x0[4:] = (0.3, -0.2, 0.1, 0.05)
    r, rd = x0[[0, 2]] + (0.05, -0.03), np.array([0.2, -0.1])
    stops, flags = np.array([0.004, 0.01]), np.array([True, True])
    s = itg.IntegratorSettings("rk4", 1e-3).vector()
    p = ROBOT.params_array()
    x = x0.copy()
    out_x, out_aux, events, state, K, y = _work()
    c = np.zeros(itg.N_CTL)
    if kind == "hold":
        st, _ = closed_loop.hold_period(x, 0.0, stops, flags, r[0], r[1], rd[0], rd[1], GAINS, 1e-3, 1, p,
                                        c, s, out_x, out_aux, events, state, K, y)
        tau = [saturated_pd(GAINS[j], GAINS[2 + j], GAINS[4 + j], r[j], rd[j], x0[2 * j], x0[4 + 2 * j])[0]
               for j in (0, 1)]
        want_c = itg.make_control(tau=tuple(tau), tau_max=tuple(ROBOT.tau_max))
    else:
        st, _ = closed_loop.servo_segment(x, 0.0, stops, flags, -0.5, r[0], r[1], rd[0], rd[1], GAINS, 1e-3,
                                          1, p, c, s, out_x, out_aux, events, state, K, y)
        want_c = itg.make_control(kp=tuple(ROBOT.kp), kd=tuple(ROBOT.kd), tau_max=tuple(ROBOT.tau_max),
                                  ref=tuple(r), ref_slope=tuple(rd), ref_time=-0.5, pd=True)
    want_x = x0.copy()
    w_x, w_aux, w_events, w_state, _, _ = _work()
    want_st, _ = itg.integrate_kernel(want_x, 0.0, stops, flags, 1e-3, 1, p, want_c, s, w_x, w_aux, w_events,
                                      w_state)
    assert st == want_st == itg.STATUS_OK
    np.testing.assert_array_equal(c, want_c)
    np.testing.assert_array_equal(x, want_x)
    np.testing.assert_array_equal(out_aux[:2], w_aux[:2])


@njit(cache=False)
def _double_integrator(x, t0, stops, record, dt, method, p, c, s, out_x, out_aux, events, state, K, y):
    """A toy model's step (q'' = tau / p[0], two coordinates), exact over held torques."""
    t = t0
    for i in range(stops.shape[0]):
        h = stops[i] - t
        for j in range(2):
            a = c[itg.CTL_TAU1 + j] / p[0]
            x[j] += x[2 + j] * h + 0.5 * a * h * h
            x[2 + j] += a * h
        t = stops[i]
    return itg.STATUS_OK, t


def test_another_model_gets_the_closed_loop_about_its_own_step_and_coordinates():
    loop = closed_loop.for_model(_double_integrator, actuated=(0, 1), n_coords=2)
    x = np.array([0.1, -0.2, 0.5, 0.0])
    gains = np.array([10.0, 20.0, 1.0, 2.0, 1.5, 100.0])
    c = np.zeros(itg.N_CTL)
    st, t = loop.hold_period(x, 0.0, np.array([0.01]), np.array([False]), 0.0, 0.0, 0.0, 0.0, gains, 1e-3, 0,
                             np.array([2.0]), c, np.zeros(4), *_work())
    # tau1 = 10 (0 - 0.1) + 1 (0 - 0.5) = -1.5 (at the limit 1.5); tau2 = 20 * 0.2 = 4
    assert (st, t) == (itg.STATUS_OK, 0.01)
    assert (c[itg.CTL_TAU1], c[itg.CTL_TAU2], c[itg.CTL_MODE]) == (-1.5, 4.0, itg.MODE_HOLD)
    # q += qd h + a h^2 / 2, qd += a h with a = tau / 2 over h = 0.01 s
    want = [0.1 + 0.005 - 0.375e-4, -0.2 + 1e-4, 0.5 - 0.0075, 0.02]
    np.testing.assert_allclose(x, want, rtol=0, atol=1e-15)


def test_for_model_names_bad_coordinates():
    with pytest.raises(ValueError, match=r"actuated = \(1, 1\)"):
        closed_loop.for_model(_double_integrator, actuated=(1, 1), n_coords=2)
    with pytest.raises(ValueError, match=r"actuated = \(0, 2\)"):
        closed_loop.for_model(_double_integrator, actuated=(0, 2), n_coords=2)
