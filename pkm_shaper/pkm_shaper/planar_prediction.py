"""Prediction of a planar manipulator's closed loop under a shaped reference, in one compiled call.

The planar sibling of :mod:`pkm_shaper.prediction`: :func:`predict_planar_kernel` runs the
closed-loop step of :mod:`pkm_plant.planar_loop` (the generic model's integration with the PD
law, the offline runner's own) on the reference of the actuated joint values

    r(t) = base(t) + sum_i A_i delta u(t - t_i)          (dof channels)

with the same two timings (continuous: the PD law at every stage, steps split at every
breakpoint of r; sampled at h: r and r_dot sampled at t0 + k h, the torque held, ``smooth``
interpolating an impulse between two samples). :class:`PlanarPredictor` binds a
:class:`pkm_shaper.model_based.DesignProblem` whose ``robot`` is a
:class:`pkm_plant.planar_model.PlanarModel` and is what :func:`pkm_shaper.model_based.refine`
uses for it.
"""

from __future__ import annotations

import math

import numpy as np
from pkm_msgs_py.jit import njit

from pkm_plant import planar_dynamics as pdyn
from pkm_plant import planar_stepping as pstep
from pkm_plant import planar_loop
from pkm_plant.integrators import METHODS

__all__ = ["predict_planar_kernel", "PlanarPredictor", "STATUS_OK", "STATUS_FAILED", "PLANAR_PREDICT_DT"]

STATUS_OK, STATUS_FAILED = 0, 1
#: s: the refined design's prediction step for a planar robot with continuous PD (RK4; the modes
#: are 2-3 Hz, omega h ~ 0.2: the predicted end state within ~1e-5 of a 1 ms step, at a tenth
#: of the cost; sampled PD steps once a control period whatever this is)
PLANAR_PREDICT_DT = 0.01


@njit(nogil=True)
def _reference(t, base_t, base_r0, base_v, base_init, imp_t, imp_a, delta, ramp_s, h_smooth, r, v):
    """r(t) into r, r_dot(t) into v (dof channels)."""
    nd = r.shape[0]
    k = -1
    for j in range(base_t.shape[0]):
        if base_t[j] <= t:
            k = j
        else:
            break
    for a in range(nd):
        if k < 0:
            r[a], v[a] = base_init[a], 0.0
        else:
            r[a] = base_r0[k, a] + base_v[k, a] * (t - base_t[k])
            v[a] = base_v[k, a]
    for i in range(imp_t.shape[0]):
        s = t - imp_t[i]
        slope = 0.0
        if h_smooth > 0.0 and ramp_s <= 0.0:
            w = min(max(s / h_smooth + 1.0, 0.0), 1.0)
        elif ramp_s <= 0.0:
            w = 1.0 if s >= 0.0 else 0.0
        elif s < 0.0:
            w = 0.0
        elif s >= ramp_s:
            w = 1.0
        else:
            w, slope = s / ramp_s, 1.0 / ramp_s
        for a in range(nd):
            r[a] += imp_a[i] * delta[a] * w
            v[a] += imp_a[i] * delta[a] * slope


@njit(nogil=True)
def predict_planar_kernel(x, t0, t_end, base_t, base_r0, base_v, base_init, imp_t, imp_a, delta, ramp_s, mdl,
                          c, h, smooth, dt, method, alpha, beta, iters, rec_t, out_x):
    """Integrate x = [q, qd] (2n, in place) from t0 to t_end under the PD loop and reference r.

    c: the control vector with every actuator's gains and limits (planar_plant.make_control);
    h: control period (0: continuous). rec_t: increasing times in (t0, t_end] at which the state
    is copied into out_x rows (sampled: at the first sample at or after each). Returns a status.
    """
    n2 = x.shape[0]
    nd = delta.shape[0]
    wk, loop = pstep.make_loop_work(mdl, n2 // 2)
    stop = np.empty(1)
    rec = np.zeros(1, dtype=np.bool_)
    ox = np.empty((0, n2))
    oa = np.empty((0, pdyn.N_AUX))
    state = np.zeros(4)
    r = np.empty(nd)
    v = np.empty(nd)
    irec = 0
    if h > 0.0:
        h_smooth = h if smooth else 0.0
        n = int(math.ceil((t_end - t0) / h - 1e-9))
        for k in range(n):
            tk = t0 + k * h
            _reference(tk, base_t, base_r0, base_v, base_init, imp_t, imp_a, delta, ramp_s, h_smooth, r, v)
            stop[0] = tk + h
            st, _ = planar_loop.hold_period(x, tk, stop, rec, r, v, c, mdl, dt, method, alpha, beta, iters,
                                            ox, oa, state, wk, loop)
            if st != pdyn.STATUS_OK:
                return STATUS_FAILED
            while irec < rec_t.shape[0] and rec_t[irec] <= tk + h + 1e-12:
                for i in range(n2):
                    out_x[irec, i] = x[i]
                irec += 1
        return STATUS_OK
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
            _reference(t, base_t, base_r0, base_v, base_init, imp_t, imp_a, delta, ramp_s, 0.0, r, v)
            stop[0] = te
            st, _ = planar_loop.servo_segment(x, t, stop, rec, t, r, v, c, mdl, dt, method, alpha, beta,
                                              iters, ox, oa, state, wk, loop)
            if st != pdyn.STATUS_OK:
                return STATUS_FAILED
            t = te
        while irec < rec_t.shape[0] and rec_t[irec] <= t + 1e-12:
            for i in range(n2):
                out_x[irec, i] = x[i]
            irec += 1
    return STATUS_OK


class PlanarPredictor:
    """:class:`pkm_shaper.model_based.Predictor` for a planar model: the compiled prediction with
    the problem's fixed arrays bound (x = [q, qd], 2n; references in the dof actuated values)."""

    def __init__(self, problem, settings):
        from pkm_plant.planar_plant import make_control

        m = problem.robot
        self.model = m
        self.problem = problem
        self.c = make_control(m, mode="pd")
        self.h = 0.0 if problem.control_rate is None else 1.0 / float(problem.control_rate)
        self.dt = settings.dt if self.h == 0.0 else min(settings.dt, self.h)
        self.method = METHODS[settings.method]
        b = problem.base
        self.base = (np.ascontiguousarray(b.t, float), np.ascontiguousarray(b.r0, float),
                     np.ascontiguousarray(b.v, float), np.ascontiguousarray(b.initial, float))
        self.base_end = float(b.t[-1]) if b.t.size else -math.inf
        self.delta = np.ascontiguousarray(problem.delta, float)
        self.sqrt_kp = np.sqrt(m.kp)
        self.Ta, self.wa0 = m.T[m.act], m.w0[m.act]
        self.n = m.n
        self.no_rec = np.zeros(0)
        self.no_out = np.zeros((0, 2 * m.n))

    def end_time(self, times_rel: np.ndarray) -> float:
        t_end = max(self.problem.t0 + float(np.max(times_rel)) + float(self.problem.ramp_s), self.base_end)
        if self.h > 0.0:
            t0 = self.problem.t0
            t_end = t0 + math.ceil((t_end - t0) / self.h - 1e-9) * self.h
        return t_end

    def run(self, times_rel, amps, t_end, smooth=True, rec_t=None) -> tuple[np.ndarray, np.ndarray]:
        x = np.array(self.problem.x0, float)
        rec = self.no_rec if rec_t is None else np.ascontiguousarray(rec_t, float)
        out = self.no_out if rec_t is None else np.zeros((len(rec), 2 * self.n))
        imp_t = self.problem.t0 + np.asarray(times_rel, float)
        status = predict_planar_kernel(x, self.problem.t0, t_end, *self.base, imp_t, np.asarray(amps, float),
                                       self.delta, float(self.problem.ramp_s), self.model.mdl, self.c.copy(),
                                       self.h, smooth, self.dt, self.method, 0.0, 0.0, 2, rec, out)
        if status != STATUS_OK:
            raise ArithmeticError("the predicted closed loop diverged or lost the loop closure")
        return x, out

    def _error(self, x) -> np.ndarray:
        return np.asarray(self.problem.theta_goal, float) - (self.Ta @ x[:self.n] + self.wa0)

    def residual(self, x) -> np.ndarray:
        L = np.linalg.cholesky(self.model.mass_matrix(x[:self.n]))
        return np.concatenate([self.sqrt_kp * self._error(x), L.T @ x[self.n:]])

    def energy(self, x) -> float:
        qd = x[self.n:]
        e = self._error(x)
        kinetic = 0.5 * qd @ self.model.mass_matrix(x[:self.n]) @ qd
        return float(kinetic + 0.5 * np.sum(self.sqrt_kp**2 * e**2))

