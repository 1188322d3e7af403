"""Integrators for the constrained equations in all four coordinates.

Fixed-step Bogacki-Shampine (``ode3``, the paper's Simulink solver) and classical RK4 run
in one compiled kernel, :func:`integrate_kernel`; ``adaptive`` uses scipy's DOP853 on the
same right-hand side. Every integrator steps exactly to each *stop* time it is given
(reference discontinuities, control-period boundaries, output samples): an interval
between two stops is divided into ``ceil(length / dt)`` equal steps, so nothing is
stepped over. After each step the state is projected onto C(q) = 0, B qd = 0.

Actuation over an interval is described by a control vector (``CTL_*`` indices, from
:func:`make_control`); how to integrate (Baumgarte gains, projection, constraint forces) by a
separate settings vector (``SET_*``, :meth:`IntegratorSettings.vector`):

* ``MODE_HOLD``: constant torques (zero-order hold; the sampled control timing, as in the
  graph and on hardware);
* ``MODE_PD``: a position-servo actuator, tau = sat(Kp (r - theta) + Kd (r_dot - theta_dot)),
  evaluated at every stage about a reference that is linear in time over the interval,
  r(t) = r0 + v (t - t_r) (the continuous control timing of the paper's Simulink model).
  Like a physics engine's position actuator (MuJoCo's ``<position kp kv>``), it is part of
  the simulated plant, with gains the caller composes from the controller's
  (``pkm_controller.pd.PDGains``); the plant does not import the controller: both take the
  law from ``pkm_msgs_py.control_law``.

Singularity crossings (sign changes of sin(phi1 - phi2) and sin(theta_j - phi_j)) are
detected step by step and reported with their time; they are not fatal. The kernel stops
with a status on non-finite states or loss of the constraint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pkm_msgs_py.jit import njit

from pkm_msgs_py.control_law import saturated_pd
from pkm_plant.dynamics import accel, constraint, project

__all__ = ["IntegratorSettings", "IntegratorError", "make_control", "integrate_kernel", "rhs",
           "METHODS", "MODE_HOLD", "MODE_PD", "servo_torque", "STATUS_OK", "STATUS_NONFINITE",
           "STATUS_CONSTRAINT",
           "EVENT_PARALLEL", "EVENT_SERIAL1", "EVENT_SERIAL2", "EVENT_NAMES"]

METHODS = {"ode3": 0, "rk4": 1, "adaptive": 2}
MODE_HOLD, MODE_PD = 0.0, 1.0
(CTL_MODE, CTL_KP1, CTL_KP2, CTL_KD1, CTL_KD2, CTL_TMAX1, CTL_TMAX2, CTL_R1, CTL_R2, CTL_V1,
 CTL_V2, CTL_TR, CTL_TAU1, CTL_TAU2) = range(14)
N_CTL = 14
# How to integrate, apart from what drives the plant: IntegratorSettings.vector().
SET_ALPHA, SET_BETA, SET_PROJ, SET_LAMBDA = range(4)
N_SET = 4
STATUS_OK, STATUS_NONFINITE, STATUS_CONSTRAINT = 0, 1, 2
EVENT_PARALLEL, EVENT_SERIAL1, EVENT_SERIAL2 = 0, 1, 2
EVENT_NAMES = {EVENT_PARALLEL: "parallel", EVENT_SERIAL1: "serial_chain1", EVENT_SERIAL2: "serial_chain2"}
MAX_EVENTS = 256
CONSTRAINT_LIMIT_M = 1e-3   # a step that drifts further than this has lost the loop closure


class IntegratorError(ValueError):
    """Bad integrator settings (method, step, tolerances); the message names the value."""


@dataclass(frozen=True)
class IntegratorSettings:
    """How the plant is integrated.

    method : ``ode3`` (Bogacki-Shampine, fixed step), ``rk4`` (fixed step) or ``adaptive``
        (scipy DOP853 with ``rtol``/``atol``).
    record_constraint_forces : compute lambda at every recorded sample (one more evaluation
        of the accelerations each); batch studies that never read it turn it off.
    dt : fixed step in s (the paper: 1e-4).
    alpha, beta : Baumgarte gains (1/s); projection_iterations: Gauss-Newton iterations
        of the position projection after each step (0 turns projection off).
    """

    method: str = "ode3"
    dt: float = 1e-4
    alpha: float = 0.0
    beta: float = 0.0
    projection_iterations: int = 2
    rtol: float = 1e-10
    atol: float = 1e-12
    record_constraint_forces: bool = True

    def vector(self) -> np.ndarray:
        """[alpha, beta, projection iterations, record lambda] for the compiled kernels."""
        return np.array([self.alpha, self.beta, float(self.projection_iterations),
                         1.0 if self.record_constraint_forces else 0.0])

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise IntegratorError(f"integrator = {self.method!r}: expected one of {', '.join(METHODS)}")
        if not (math.isfinite(self.dt) and 1e-7 <= self.dt <= 0.05):
            raise IntegratorError(f"dt = {self.dt!r}: expected a step in [1e-7, 0.05] s")
        for name in ("alpha", "beta"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise IntegratorError(f"{name} = {v!r}: Baumgarte gains must be finite and >= 0")
        if not (0 <= self.projection_iterations <= 20):
            raise IntegratorError(f"projection_iterations = {self.projection_iterations!r}: expected 0..20")
        if not (0 < self.rtol < 1 and 0 < self.atol < 1):
            raise IntegratorError(f"rtol, atol = {self.rtol!r}, {self.atol!r}: expected in (0, 1)")


def make_control(*, tau=(0.0, 0.0), kp=(0.0, 0.0), kd=(0.0, 0.0),
                 tau_max=(math.inf, math.inf), ref=(0.0, 0.0), ref_slope=(0.0, 0.0),
                 ref_time=0.0, pd: bool = False) -> np.ndarray:
    """Control vector for :func:`integrate_kernel` (held torque, or PD about a linear reference)."""
    c = np.zeros(N_CTL)
    c[CTL_MODE] = MODE_PD if pd else MODE_HOLD
    c[CTL_KP1], c[CTL_KP2] = kp
    c[CTL_KD1], c[CTL_KD2] = kd
    c[CTL_TMAX1], c[CTL_TMAX2] = tau_max
    c[CTL_R1], c[CTL_R2] = ref
    c[CTL_V1], c[CTL_V2] = ref_slope
    c[CTL_TR] = ref_time
    c[CTL_TAU1], c[CTL_TAU2] = tau
    return c


# Position-servo actuator of one joint: the saturated PD law of the effort interface.
servo_torque = saturated_pd


@njit
def torques(t, x, c):
    """Actuator torques (tau1, tau2, saturated1, saturated2) at time t and state x."""
    if c[CTL_MODE] == MODE_HOLD:
        t1 = min(max(c[CTL_TAU1], -c[CTL_TMAX1]), c[CTL_TMAX1])
        t2 = min(max(c[CTL_TAU2], -c[CTL_TMAX2]), c[CTL_TMAX2])
        return t1, t2, t1 != c[CTL_TAU1], t2 != c[CTL_TAU2]
    dt = t - c[CTL_TR]
    t1, s1 = servo_torque(c[CTL_KP1], c[CTL_KD1], c[CTL_TMAX1], c[CTL_R1] + c[CTL_V1] * dt, c[CTL_V1],
                          x[0], x[4])
    t2, s2 = servo_torque(c[CTL_KP2], c[CTL_KD2], c[CTL_TMAX2], c[CTL_R2] + c[CTL_V2] * dt, c[CTL_V2],
                          x[2], x[6])
    return t1 + c[CTL_TAU1], t2 + c[CTL_TAU2], s1, s2


@njit
def _deriv(t, x, p, c, s, out, acc):
    t1, t2, _, _ = torques(t, x, c)
    accel(x[:4], x[4:], t1, t2, p, s[SET_ALPHA], s[SET_BETA], acc)
    for i in range(4):
        out[i] = x[4 + i]
        out[4 + i] = acc[i]


@njit
def rhs(t, x, p, c, s):
    """xdot for x = [q, qd] (allocating; for scipy's adaptive solvers); s: settings vector."""
    out = np.empty(8)
    acc = np.empty(6)
    _deriv(t, x, p, c, s, out, acc)
    return out


@njit
def _step(method, t, h, x, p, c, s, k1, k2, k3, k4, y, acc):
    if method == 0:   # Bogacki-Shampine 3(2), used as a fixed-step 3rd-order method (ode3)
        _deriv(t, x, p, c, s, k1, acc)
        for i in range(8):
            y[i] = x[i] + 0.5 * h * k1[i]
        _deriv(t + 0.5 * h, y, p, c, s, k2, acc)
        for i in range(8):
            y[i] = x[i] + 0.75 * h * k2[i]
        _deriv(t + 0.75 * h, y, p, c, s, k3, acc)
        for i in range(8):
            x[i] += h * (2.0 / 9.0 * k1[i] + 1.0 / 3.0 * k2[i] + 4.0 / 9.0 * k3[i])
    else:             # classical RK4
        _deriv(t, x, p, c, s, k1, acc)
        for i in range(8):
            y[i] = x[i] + 0.5 * h * k1[i]
        _deriv(t + 0.5 * h, y, p, c, s, k2, acc)
        for i in range(8):
            y[i] = x[i] + 0.5 * h * k2[i]
        _deriv(t + 0.5 * h, y, p, c, s, k3, acc)
        for i in range(8):
            y[i] = x[i] + h * k3[i]
        _deriv(t + h, y, p, c, s, k4, acc)
        for i in range(8):
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit
def _measures(x):
    return math.sin(x[1] - x[3]), math.sin(x[0] - x[1]), math.sin(x[2] - x[3])


@njit
def integrate_kernel(x, t0, stops, record, dt, method, p, c, s, out_x, out_aux, events, state):
    """Integrate x = [q, qd] in place from t0 through each time in ``stops``.

    After reaching stop i with ``record[i]`` true, the state is written to the next row of
    ``out_x`` and [tau1, tau2, lambda1, lambda2, |C|_inf, sat1, sat2] to ``out_aux``.
    ``events`` (MAX_EVENTS, 3) receives [time, kind, value-before] of sign changes of the
    singularity measures. ``state`` (4,) carries [n_events, max drift, n_records, t_fail]
    in and out. Returns a status (0 ok, 1 non-finite, 2 constraint lost) and the time reached.
    """
    k1 = np.empty(8)
    k2 = np.empty(8)
    k3 = np.empty(8)
    k4 = np.empty(8)
    y = np.empty(8)
    acc = np.empty(6)
    iters = int(s[SET_PROJ])
    nev = int(state[0])
    drift_max = state[1]
    nrec = int(state[2])
    m_prev = _measures(x)
    t = t0
    for i in range(stops.shape[0]):
        t_end = stops[i]
        span = t_end - t
        if span > 0.0:
            n = int(math.ceil(span / dt - 1e-9))
            if n < 1:
                n = 1
            h = span / n
            ta = t
            for j in range(n):
                tj = ta + j * h
                hj = (t_end - tj) if j == n - 1 else h
                _step(method, tj, hj, x, p, c, s, k1, k2, k3, k4, y, acc)
                if iters > 0:
                    d = project(x, p, iters)
                else:
                    C = constraint(x[:4], p)
                    d = max(abs(C[0]), abs(C[1]))
                if d > drift_max:
                    drift_max = d
                ok = True
                for k in range(8):
                    if not math.isfinite(x[k]):
                        ok = False
                if not ok or d > CONSTRAINT_LIMIT_M:
                    state[0] = nev
                    state[1] = drift_max
                    state[2] = nrec
                    state[3] = tj + hj
                    return (1 if not ok else 2), tj
                m_new = _measures(x)
                for kind in range(3):
                    a, b = m_prev[kind], m_new[kind]
                    if (a > 0.0 and b <= 0.0) or (a < 0.0 and b >= 0.0):
                        if nev < events.shape[0]:
                            frac = a / (a - b) if a != b else 1.0
                            events[nev, 0] = tj + frac * hj
                            events[nev, 1] = kind
                            events[nev, 2] = a
                        nev += 1
                m_prev = m_new
            t = t_end
        if record[i]:
            tau1, tau2, s1, s2 = torques(t, x, c)
            if s[SET_LAMBDA] != 0.0:
                accel(x[:4], x[4:], tau1, tau2, p, s[SET_ALPHA], s[SET_BETA], acc)
            else:
                acc[4] = np.nan
                acc[5] = np.nan
            C = constraint(x[:4], p)
            for k in range(8):
                out_x[nrec, k] = x[k]
            out_aux[nrec, 0] = tau1
            out_aux[nrec, 1] = tau2
            out_aux[nrec, 2] = acc[4]
            out_aux[nrec, 3] = acc[5]
            out_aux[nrec, 4] = max(abs(C[0]), abs(C[1]))
            out_aux[nrec, 5] = 1.0 if s1 else 0.0
            out_aux[nrec, 6] = 1.0 if s2 else 0.0
            nrec += 1
    state[0] = nev
    state[1] = drift_max
    state[2] = nrec
    return 0, t
