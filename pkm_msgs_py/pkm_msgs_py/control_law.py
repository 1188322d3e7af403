"""The saturated PD law, the one definition both sides of the effort interface use.

    tau = sat(Kp (r - theta) + Kd (r_dot - theta_dot)),  |tau| <= tau_max

The controller (``pkm_controller.pd``) computes it at each sample from the measured state;
the plant (``pkm_plant.integrators``) evaluates it at every integrator stage as its
position-servo actuator for the continuous control timing (the paper's Simulink setting).
Neither package imports the other; both import this formula from the contract they share.
"""

from __future__ import annotations

from pkm_msgs_py.jit import njit

__all__ = ["saturated_pd"]


@njit
def saturated_pd(kp, kd, tau_max, ref, ref_dot, theta, theta_dot):
    """Saturated PD torque of one joint (N m); returns (tau, saturated)."""
    tau = kp * (ref - theta) + kd * (ref_dot - theta_dot)
    if tau > tau_max:
        return tau_max, True
    if tau < -tau_max:
        return -tau_max, True
    return tau, False
