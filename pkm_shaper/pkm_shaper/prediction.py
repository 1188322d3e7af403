"""Prediction of the closed loop under a shaped reference, in one compiled call.

The model-based design (:mod:`pkm_shaper.model_based`) asks "where is the robot when this
command ends?" tens of times per goal. :func:`predict_kernel` answers it without Python in
the loop: it runs the plant's closed-loop step (:mod:`pkm_plant.closed_loop`: the plant's
integration step and projection with the saturated PD law, the runner's own) on a reference

    r(t) = base(t) + sum_i A_i delta u(t - t_i),

``base`` a piecewise-linear signal (the command already in force), ``delta`` the new move's
increment of the actuated angles and u the unit step (or a unit ramp of length
``ramp_s``). This is prediction inside the shaper, not the plant: the shaper node still
reads only joint_states.

Two control timings, as in the runner:

* continuous (``h = 0``): the PD law inside every integrator stage, steps split at every
  breakpoint of r;
* sampled (``h > 0``): r and r_dot sampled at t0 + k h, the torque held over the period.
  With ``smooth`` set, an impulse between two samples contributes the linear
  interpolation of "at the sample before" and "at the sample after" (exact on the grid),
  so the predicted end state is a continuous function of the impulse times and a
  least-squares solver can take derivatives; the real sampled command quantises them
  to the grid, which changes the residual by O((omega h)^2).
"""

from __future__ import annotations

import math

import numpy as np
from pkm_msgs_py.jit import njit

from pkm_plant import closed_loop
from pkm_plant import integrators as itg

__all__ = ["predict_kernel", "STATUS_OK", "STATUS_FAILED"]

STATUS_OK, STATUS_FAILED = 0, 1


@njit(nogil=True)
def _unit(s, ramp_s):
    """u(s): unit step (ramp_s = 0) or unit ramp over ramp_s; and its right derivative."""
    if ramp_s <= 0.0:
        return (1.0 if s >= 0.0 else 0.0), 0.0
    if s < 0.0:
        return 0.0, 0.0
    if s >= ramp_s:
        return 1.0, 0.0
    return s / ramp_s, 1.0 / ramp_s


@njit(nogil=True)
def _reference(t, base_t, base_r0, base_v, base_init, imp_t, imp_a, delta, ramp_s, h_smooth, out):
    """r(t), r_dot(t) into out[0:2], out[2:4]."""
    k = -1
    for j in range(base_t.shape[0]):
        if base_t[j] <= t:
            k = j
        else:
            break
    if k < 0:
        out[0], out[1], out[2], out[3] = base_init[0], base_init[1], 0.0, 0.0
    else:
        dt = t - base_t[k]
        out[0] = base_r0[k, 0] + base_v[k, 0] * dt
        out[1] = base_r0[k, 1] + base_v[k, 1] * dt
        out[2], out[3] = base_v[k, 0], base_v[k, 1]
    for i in range(imp_t.shape[0]):
        s = t - imp_t[i]
        if h_smooth > 0.0 and ramp_s <= 0.0:
            w = min(max(s / h_smooth + 1.0, 0.0), 1.0)
            slope = 0.0
        else:
            w, slope = _unit(s, ramp_s)
        out[0] += imp_a[i] * delta[0] * w
        out[1] += imp_a[i] * delta[1] * w
        out[2] += imp_a[i] * delta[0] * slope
        out[3] += imp_a[i] * delta[1] * slope


@njit(nogil=True)
def _hold(x, tk, h, ref, gains, dt, method, p, c, s, work):
    """One control period [tk, tk + h] of the sampled loop (closed_loop.hold_period); False on failure.

    work: (stops, record flags, out_x, out_aux, events, state, K, y) of the plant's step."""
    stops, record, out_x, out_aux, events, state, K, y = work
    stops[0] = tk + h
    state[0], state[1], state[2] = 0.0, 0.0, 0.0
    status, _ = closed_loop.hold_period(x, tk, stops, record, ref[0], ref[1], ref[2], ref[3], gains, dt,
                                        method, p, c, s, out_x, out_aux, events, state, K, y)
    return status == itg.STATUS_OK


@njit(nogil=True)
def _servo(x, t, t_end, ref, gains, dt, method, p, c, s, work):
    """The continuous loop from t to t_end about r + r_dot (t' - t) (closed_loop.servo_segment);
    False on failure."""
    stops, record, out_x, out_aux, events, state, K, y = work
    stops[0] = t_end
    state[0], state[1], state[2] = 0.0, 0.0, 0.0
    status, _ = closed_loop.servo_segment(x, t, stops, record, t, ref[0], ref[1], ref[2], ref[3], gains, dt,
                                          method, p, c, s, out_x, out_aux, events, state, K, y)
    return status == itg.STATUS_OK


@njit(nogil=True)
def predict_kernel(x, t0, t_end, base_t, base_r0, base_v, base_init, imp_t, imp_a, delta, ramp_s,
                   p, gains, h, smooth, dt, method, iters, rec_t, out_x):
    """Integrate x = [q, qd] (in place) from t0 to t_end under the PD loop and reference r.

    gains: [kp1, kp2, kd1, kd2, tau_max1, tau_max2]. h: control period (0: continuous).
    rec_t: increasing times in (t0, t_end] at which the state is copied into out_x rows
    (sampled timing: taken at the first sample at or after each). Returns a status.
    """
    # integrate_stops' arrays: one stop per call, nothing recorded, crossings not reported
    work = (np.empty(1), np.zeros(1, dtype=np.bool_), np.empty((0, 8)), np.empty((0, itg.N_AUX)),
            np.empty((0, 3)), np.zeros(4), np.empty((itg.MAX_STAGES, 8)), np.empty(8))
    ref = np.empty(4)
    c = np.zeros(itg.N_CTL)
    s = np.zeros(itg.N_SET)              # no Baumgarte terms; projection after each step
    s[itg.SET_PROJ] = iters
    irec = 0
    if h > 0.0:
        h_smooth = h if smooth else 0.0
        n = int(math.ceil((t_end - t0) / h - 1e-9))
        for k in range(n):
            tk = t0 + k * h
            _reference(tk, base_t, base_r0, base_v, base_init, imp_t, imp_a, delta, ramp_s, h_smooth, ref)
            if not _hold(x, tk, h, ref, gains, dt, method, p, c, s, work):
                return STATUS_FAILED
            while irec < rec_t.shape[0] and rec_t[irec] <= tk + h + 1e-12:
                for i in range(8):
                    out_x[irec, i] = x[i]
                irec += 1
        return STATUS_OK
    # Breakpoints of r after t0: base knots, impulse times (and ramp ends), record times.
    nb = base_t.shape[0] + imp_t.shape[0] * (2 if ramp_s > 0.0 else 1) + rec_t.shape[0] + 1
    stops = np.empty(nb)
    m = 0
    for j in range(base_t.shape[0]):
        stops[m] = base_t[j]
        m += 1
    for i in range(imp_t.shape[0]):
        stops[m] = imp_t[i]
        m += 1
        if ramp_s > 0.0:
            stops[m] = imp_t[i] + ramp_s
            m += 1
    for j in range(rec_t.shape[0]):
        stops[m] = rec_t[j]
        m += 1
    stops[m] = t_end
    m += 1
    stops = np.sort(stops[:m])
    t = t0
    for j in range(m):
        te = min(stops[j], t_end)
        if te > t + 1e-12:
            _reference(t, base_t, base_r0, base_v, base_init, imp_t, imp_a, delta, ramp_s, 0.0, ref)
            if not _servo(x, t, te, ref, gains, dt, method, p, c, s, work):
                return STATUS_FAILED
            t = te
        while irec < rec_t.shape[0] and rec_t[irec] <= t + 1e-12:
            for i in range(8):
                out_x[irec, i] = x[i]
            irec += 1
    return STATUS_OK
