"""The continuous timing's PD inside the plant's integrator is the controller's PD law.

The plant (pkm_plant.integrators) evaluates a position-servo actuator at every stage for
the continuous control timing; the controller (pkm_controller.pd) owns the PD law of the
sampled timing. Neither package imports the other: both take the formula from
pkm_msgs_py.control_law. This test, in the composition root, checks that the integrator's
torque function composes it as the controller does (reference moving in time, feed-forward),
bit for bit on random inputs.
"""


import numpy as np

from pkm_controller.pd import pd_torque
from pkm_plant import integrators as itg


def test_controller_and_actuator_take_the_one_law():
    assert itg.servo_torque is pd_torque


def test_integrator_torques_in_pd_mode_are_the_pd_law_about_the_moving_reference():
    rng = np.random.default_rng(5)
    for _ in range(300):
        kp, kd = tuple(rng.uniform(0, 100, 2)), tuple(rng.uniform(0, 5, 2))
        tau_max = tuple(rng.uniform(0.5, 20, 2))
        ref, slope, ff = rng.normal(0, 1, 2), rng.normal(0, 1, 2), rng.normal(0, 0.5, 2)
        t_ref, t = rng.uniform(0, 1), rng.uniform(0, 2)
        c = itg.make_control(kp=kp, kd=kd, tau_max=tau_max, ref=tuple(ref), ref_slope=tuple(slope),
                             ref_time=t_ref, tau=tuple(ff), pd=True)
        x = rng.normal(0, 1, 8)
        t1, t2, s1, s2 = itg.torques(t, x, c)
        for i, (tau, sat, j) in enumerate(((t1, s1, 0), (t2, s2, 2))):
            want, want_sat = pd_torque(kp[i], kd[i], tau_max[i], ref[i] + slope[i] * (t - t_ref), slope[i],
                                       x[j], x[4 + j])
            assert tau == want + ff[i] and sat == want_sat
