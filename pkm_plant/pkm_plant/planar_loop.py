"""The closed-loop step of a planar parallel manipulator: the PD law around the model's step.

The planar sibling of :mod:`pkm_plant.closed_loop` (which is the five-bar's, two actuators in
its own integrator's control vector): the offline runner (``bringup_scripts.simulation.
planar_runner``) and the shaper's model-based prediction (``pkm_shaper.planar_prediction``)
advance the same closed loop, :func:`pkm_plant.planar_stepping.integrate_work` (the generic
model's fixed-step integration and projection) driven by the saturated PD law on the actuated
joint values (``_efforts`` there: tau = sat(kp (r - w) + kd (r_dot - w_dot)) per actuator, the
law of pkm_msgs_py.control_law), in its two timings:

* :func:`servo_segment`: the continuous timing, the PD law inside every integrator stage about
  a reference linear in time over the segment, r(t') = r + v (t' - t_ref);
* :func:`hold_period`: zero-order hold, the sampled timing of the graph: the PD torque at the
  state at t_k about (r, r_dot) sampled there, held through the period.

Both take a control vector ``c`` built once (:func:`pkm_plant.planar_plant.make_control`: the
gains and effort limits of every actuator) and set its mode and reference; ``wk``, ``loop``
are :func:`pkm_plant.planar_stepping.make_loop_work`'s, allocated once by the caller. Compiled
once (numba, cached on disk).
"""

from __future__ import annotations

import numpy as np
from pkm_msgs_py.jit import njit

from pkm_plant import planar_dynamics as pdyn
from pkm_plant import planar_stepping as pstep

__all__ = ["set_reference", "servo_segment", "hold_period"]


@njit(nogil=True)
def set_reference(c, mode, t_ref, r, v):
    """c's mode (pdyn.MODE_PD or MODE_SAMPLED), t_ref and per actuator the reference r at t_ref
    and its slope v; feed-forward efforts zeroed."""
    c[pdyn.CTL_MODE] = mode
    c[pdyn.CTL_TR] = t_ref
    for a in range(r.shape[0]):
        o = pdyn.CTL_ACT + pdyn.CTL_STRIDE * a
        c[o + 3] = r[a]
        c[o + 4] = v[a]
        c[o + 5] = 0.0


@njit(nogil=True)
def servo_segment(x, t, stops, record, t_ref, r, v, c, mdl, dt, method, alpha, beta, iters, out_x, out_aux,
                  state, wk, loop):
    """The continuous loop from t through ``stops`` (recording after the flagged ones into
    out_x / out_aux, pstep.integrate_work's) about r(t') = r + v (t' - t_ref). Returns its
    (status, t)."""
    set_reference(c, pdyn.MODE_PD, t_ref, r, v)
    no_sample = np.zeros(stops.shape[0], dtype=np.bool_)
    return pstep.integrate_work(x, t, stops, record, no_sample, dt, method, mdl, c, alpha, beta, iters, out_x,
                               out_aux, state, wk, loop)


@njit(nogil=True)
def hold_period(x, t_k, stops, record, r, rd, c, mdl, dt, method, alpha, beta, iters, out_x, out_aux, state,
                wk, loop):
    """One control period under zero-order hold from t_k through ``stops`` (its last the next
    sample): the PD torque at x (t_k) about (r, rd), held. Returns pstep.integrate_work's
    (status, t)."""
    set_reference(c, pdyn.MODE_SAMPLED, t_k, r, rd)
    no_sample = np.zeros(stops.shape[0], dtype=np.bool_)
    return pstep.integrate_work(x, t_k, stops, record, no_sample, dt, method, mdl, c, alpha, beta, iters,
                               out_x, out_aux, state, wk, loop)
