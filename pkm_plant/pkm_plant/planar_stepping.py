"""The stepping of the generic planar model: the actuators' efforts (held, sampled or the
saturated PD law), the fixed-step explicit Runge-Kutta integration of x = [q, qd] through a list
of stops with the projection onto the loop closures after every step, and the records.

The dynamics it steps (:func:`pkm_plant.planar_dynamics.accel`, ``project``) are in
:mod:`pkm_plant.planar_dynamics`; the closed loop around it (the PD law under zero-order hold,
the servo segments) in :mod:`pkm_plant.planar_loop`; the Butcher tableaux are
:mod:`pkm_plant.integrators`'. Compiled with numba (``pkm_msgs_py.jit``).
"""

from __future__ import annotations

import math

import numpy as np
from pkm_msgs_py.jit import njit

from pkm_plant.integrators import BS3_A, BS3_B, BS3_C, DP5_A, DP5_B, DP5_C, RK4_A, RK4_B, RK4_C
from pkm_plant.planar_dynamics import (
    AUX_KINETIC, AUX_PHI, AUX_RESIDUAL, AUX_TAU, AUX_X, AUX_Y, CONSTRAINT_LIMIT_M, CTL_ACT,
    CTL_MODE, CTL_STRIDE, CTL_TR, MDL_ACT, MDL_CONS, MDL_T, MDL_TERMS, MDL_W0, MODE_HOLD, MODE_PD,
    MODE_SAMPLED, STATUS_CONSTRAINT, STATUS_NONFINITE, STATUS_OK, constraint_rows, accel,
    kinetic_terms, make_work, pose, project,
)

__all__ = ["make_loop_work", "integrate", "integrate_work"]


@njit(_nrt=False)
def _efforts(mdl, t, q, qd, c, hold, tau):
    """Actuator efforts into tau (dof): held (MODE_HOLD: c's feed-forward; MODE_SAMPLED: hold)
    or the saturated PD about r(t) = r0 + v (t - t_ref) at (q, qd), plus the feed-forward."""
    act = mdl[MDL_ACT]
    T, w0 = mdl[MDL_T], mdl[MDL_W0]
    mode = c[CTL_MODE]
    n = q.shape[0]
    for a in range(act.shape[0]):
        o = CTL_ACT + CTL_STRIDE * a
        tmax = c[o + 2]
        if mode == MODE_HOLD:
            tau[a] = min(max(c[o + 5], -tmax), tmax)
        elif mode == MODE_SAMPLED:
            tau[a] = hold[a]
        else:
            j = act[a]
            w, wd = w0[j], 0.0
            for i in range(n):
                w += T[j, i] * q[i]
                wd += T[j, i] * qd[i]
            v = c[o + 4]
            e = c[o] * (c[o + 3] + v * (t - c[CTL_TR]) - w) + c[o + 1] * (v - wd)
            tau[a] = min(max(e, -tmax), tmax) + c[o + 5]


@njit(_nrt=False)
def _sample_hold(mdl, t, q, qd, c, hold):
    """The sampled PD: hold <- sat(kp (r(t) - w) + kd (v - wd)) + feed-forward at this state."""
    mode = c[CTL_MODE]
    c[CTL_MODE] = MODE_PD
    _efforts(mdl, t, q, qd, c, hold, hold)
    c[CTL_MODE] = mode


@njit
def make_loop_work(mdl, n):
    """The work of :func:`integrate_work` for a model of n coordinates: (wk, loop), wk the
    evaluation's (:func:`make_work`), loop = (K, y, qdd, tau, hold) of the stepping."""
    nd = mdl[MDL_ACT].shape[0]
    wk = make_work(n, mdl[MDL_TERMS].shape[0], mdl[MDL_CONS].shape[0])
    return wk, (np.empty((7, 2 * n)), np.empty(2 * n), np.empty(n), np.zeros(nd), np.zeros(nd))


@njit
def integrate(x, t0, stops, record, sample, dt, method, mdl, c, alpha, beta, iters, out_x, out_aux, state):
    """:func:`integrate_work` with its work arrays allocated for this call."""
    wk, loop = make_loop_work(mdl, x.shape[0] // 2)
    return integrate_work(x, t0, stops, record, sample, dt, method, mdl, c, alpha, beta, iters, out_x,
                          out_aux, state, wk, loop)


@njit
def integrate_work(x, t0, stops, record, sample, dt, method, mdl, c, alpha, beta, iters, out_x, out_aux,
                   state, wk, loop):
    """Integrate x = [q, qd] (2n) in place from t0 through each time in ``stops``.

    Intervals between stops are divided into ceil(length / dt) equal steps of the fixed-step
    method (0 ode3, 1 rk4, 3 ode5, pkm_plant.integrators.METHODS), each followed by the
    projection (``iters`` Gauss-Newton iterations; 0: none). After stop i with ``record[i]`` the
    state goes to the next row of out_x and the AUX_* values to out_aux; in MODE_SAMPLED the
    held efforts are recomputed from the state at t0 and at every stop with ``sample[i]``.
    ``state`` (4,): [unused, max drift, n records, t_fail] in and out. ``wk``, ``loop``: the
    work arrays (:func:`make_loop_work`; a caller that steps many times, the closed loop of
    :mod:`pkm_plant.planar_loop`, allocates them once). Returns (status, t).
    """
    if method == 0:
        A, b, cn = BS3_A, BS3_B, BS3_C
    elif method == 1:
        A, b, cn = RK4_A, RK4_B, RK4_C
    else:
        A, b, cn = DP5_A, DP5_B, DP5_C
    ns = b.shape[0]
    n2 = x.shape[0]
    n = n2 // 2
    nd = mdl[MDL_ACT].shape[0]
    K, y, qdd, tau, hold = loop[0], loop[1], loop[2], loop[3], loop[4]
    if c[CTL_MODE] == MODE_SAMPLED:
        _sample_hold(mdl, t0, x[:n], x[n:], c, hold)
    drift_max = state[1]
    nrec = int(state[2])
    t = t0
    at_x = False            # wk holds the terms at x's q (after a step's projection)
    for i_stop in range(stops.shape[0]):
        t_end = stops[i_stop]
        span = t_end - t
        if span > 0.0:
            nstep = int(math.ceil(span / dt - 1e-9))
            if nstep < 1:
                nstep = 1
            h = span / nstep
            for j in range(nstep):
                tj = t + j * h
                hj = (t_end - tj) if j == nstep - 1 else h
                for i in range(ns):
                    if i == 0:
                        for m in range(n2):
                            y[m] = x[m]
                    else:
                        for m in range(n2):
                            acc = 0.0
                            for k in range(i):
                                a = A[i, k]
                                if a != 0.0:
                                    acc += a * K[k, m]
                            y[m] = x[m] + hj * acc
                    yq, yv = y[:n], y[n:]
                    _efforts(mdl, tj + cn[i] * hj, yq, yv, c, hold, tau)
                    reuse = i == 0 and at_x
                    if not accel(mdl, yq, yv, tau, alpha, beta, wk, qdd, reuse):
                        state[1] = drift_max
                        state[2] = nrec
                        state[3] = tj
                        return STATUS_NONFINITE, tj
                    for m in range(n):
                        K[i, m] = y[n + m]
                        K[i, n + m] = qdd[m]
                for m in range(n2):
                    acc = 0.0
                    for i in range(ns):
                        a = b[i]
                        if a != 0.0:
                            acc += a * K[i, m]
                    x[m] += hj * acc
                if iters > 0:
                    d = project(mdl, x[:n], x[n:], iters, wk)
                else:
                    d = constraint_rows(mdl, x[:n], wk, True)
                at_x = True
                if d > drift_max:
                    drift_max = d
                ok = True
                for m in range(n2):
                    if not math.isfinite(x[m]):
                        ok = False
                if not ok or d > CONSTRAINT_LIMIT_M:
                    state[1] = drift_max
                    state[2] = nrec
                    state[3] = tj + hj
                    return (STATUS_NONFINITE if not ok else STATUS_CONSTRAINT), tj
            t = t_end
        if record[i_stop]:
            xq, xv = x[:n], x[n:]
            _efforts(mdl, t, xq, xv, c, hold, tau)
            if not at_x:
                constraint_rows(mdl, xq, wk, True)
                at_x = True
            res = 0.0
            for r in range(wk[9].shape[0]):
                res = max(res, abs(wk[9][r]))
            px, py, pphi = pose(mdl, xq, wk)
            for m in range(n2):
                out_x[nrec, m] = x[m]
            out_aux[nrec, AUX_X] = px
            out_aux[nrec, AUX_Y] = py
            out_aux[nrec, AUX_PHI] = pphi
            out_aux[nrec, AUX_RESIDUAL] = res
            out_aux[nrec, AUX_KINETIC] = kinetic_terms(mdl, xv, wk)
            for a in range(3):
                out_aux[nrec, AUX_TAU + a] = tau[a] if a < nd else 0.0
            nrec += 1
        if sample[i_stop] and c[CTL_MODE] == MODE_SAMPLED:
            _sample_hold(mdl, t, x[:n], x[n:], c, hold)
    state[1] = drift_max
    state[2] = nrec
    return STATUS_OK, t
