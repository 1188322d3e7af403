"""Integrators for the constrained equations in all four coordinates.

Fixed-step Bogacki-Shampine (``ode3``, the paper's Simulink solver), classical RK4 and the
fifth-order Dormand-Prince solution (``ode5``, Simulink's fixed-step ode5) run in one compiled
kernel, :func:`integrate_kernel`, from their Butcher tableaux; ``adaptive`` uses scipy's DOP853
on the same right-hand side. Every integrator steps exactly to each *stop* time it is given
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
from pkm_msgs_py.jit import fixed_tuple
from pkm_msgs_py.robot import N_PARAMS
from pkm_plant.dynamics import (accel_trig, constraint_norm_trig, kinetic_trig, platform_trig, project_scalar,
                                sincos4)

__all__ = ["IntegratorSettings", "IntegratorError", "make_control", "integrate_kernel", "integrate_stops",
           "record_row", "record_values", "torques", "torques_scalar", "MAX_STAGES", "FIXED_STEP", "rhs",
           "METHODS", "MODE_HOLD", "MODE_PD", "servo_torque", "STATUS_OK", "STATUS_NONFINITE",
           "STATUS_CONSTRAINT", "N_AUX", "AUX_TAU1", "AUX_TAU2", "AUX_LAM1", "AUX_LAM2", "AUX_RESIDUAL",
           "AUX_SAT1", "AUX_SAT2", "AUX_EE_X", "AUX_EE_Y", "AUX_KINETIC",
           "EVENT_PARALLEL", "EVENT_SERIAL1", "EVENT_SERIAL2", "EVENT_NAMES"]

METHODS = {"ode3": 0, "rk4": 1, "adaptive": 2, "ode5": 3}
MODE_HOLD, MODE_PD = 0.0, 1.0
(CTL_MODE, CTL_KP1, CTL_KP2, CTL_KD1, CTL_KD2, CTL_TMAX1, CTL_TMAX2, CTL_R1, CTL_R2, CTL_V1,
 CTL_V2, CTL_TR, CTL_TAU1, CTL_TAU2) = range(14)
N_CTL = 14
# How to integrate, apart from what drives the plant: IntegratorSettings.vector().
SET_ALPHA, SET_BETA, SET_PROJ, SET_LAMBDA = range(4)
N_SET = 4
STATUS_OK, STATUS_NONFINITE, STATUS_CONSTRAINT = 0, 1, 2
# Columns of a recorded sample's aux row (integrate_kernel's out_aux): torques (N m), constraint
# forces (N; NaN when not recorded), |C|_inf (m), saturation flags (0/1), E (m), kinetic energy (J).
(AUX_TAU1, AUX_TAU2, AUX_LAM1, AUX_LAM2, AUX_RESIDUAL, AUX_SAT1, AUX_SAT2, AUX_EE_X, AUX_EE_Y,
 AUX_KINETIC) = range(10)
N_AUX = 10
EVENT_PARALLEL, EVENT_SERIAL1, EVENT_SERIAL2 = 0, 1, 2
EVENT_NAMES = {EVENT_PARALLEL: "parallel", EVENT_SERIAL1: "serial_chain1", EVENT_SERIAL2: "serial_chain2"}
MAX_EVENTS = 256
CONSTRAINT_LIMIT_M = 1e-3   # a step that drifts further than this has lost the loop closure


class IntegratorError(ValueError):
    """Bad integrator settings (method, step, tolerances); the message names the value."""


@dataclass(frozen=True)
class IntegratorSettings:
    """How the plant is integrated.

    method : ``ode3`` (Bogacki-Shampine, fixed step), ``rk4`` (fixed step), ``ode5``
        (Dormand-Prince 5, fixed step) or ``adaptive`` (scipy DOP853 with ``rtol``/``atol``).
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
def torques_scalar(t, th1, thd1, th2, thd2, ct):
    """Actuator torques (tau1, tau2, saturated1, saturated2) at time t; ct = the control vector
    as a tuple (CTL_* indices), th/thd the actuated angles and rates."""
    if ct[CTL_MODE] == MODE_HOLD:
        t1 = min(max(ct[CTL_TAU1], -ct[CTL_TMAX1]), ct[CTL_TMAX1])
        t2 = min(max(ct[CTL_TAU2], -ct[CTL_TMAX2]), ct[CTL_TMAX2])
        return t1, t2, t1 != ct[CTL_TAU1], t2 != ct[CTL_TAU2]
    dt = t - ct[CTL_TR]
    t1, s1 = servo_torque(ct[CTL_KP1], ct[CTL_KD1], ct[CTL_TMAX1], ct[CTL_R1] + ct[CTL_V1] * dt, ct[CTL_V1],
                          th1, thd1)
    t2, s2 = servo_torque(ct[CTL_KP2], ct[CTL_KD2], ct[CTL_TMAX2], ct[CTL_R2] + ct[CTL_V2] * dt, ct[CTL_V2],
                          th2, thd2)
    return t1 + ct[CTL_TAU1], t2 + ct[CTL_TAU2], s1, s2


@njit
def torques(t, x, c):
    """Actuator torques (tau1, tau2, saturated1, saturated2) at time t and state x."""
    return torques_scalar(t, x[0], x[4], x[2], x[6], fixed_tuple(c, N_CTL))


@njit
def rhs(t, x, p, c, s):
    """xdot for x = [q, qd] (allocating; for scipy's adaptive solvers); s: settings vector."""
    pt = fixed_tuple(p, N_PARAMS)
    tau1, tau2, _, _ = torques_scalar(t, x[0], x[4], x[2], x[6], fixed_tuple(c, N_CTL))
    a = accel_trig(x[4], x[5], x[6], x[7], sincos4(x[0], x[1], x[2], x[3]), tau1, tau2, pt,
                   s[SET_ALPHA], s[SET_BETA])
    return np.array([x[4], x[5], x[6], x[7], a[0], a[1], a[2], a[3]])


# Butcher tableaux of the fixed-step methods (A strictly lower triangular, weights b, nodes c),
# by METHODS index: Bogacki-Shampine 3(2) used at a fixed step (ode3), classical RK4, and the
# fifth-order solution of Dormand-Prince 5(4) (Simulink's fixed-step ode5; its seventh stage only
# estimates the error and is not needed).
BS3_A = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.75, 0.0]])
BS3_B = np.array([2.0 / 9.0, 1.0 / 3.0, 4.0 / 9.0])
BS3_C = np.array([0.0, 0.5, 0.75])
RK4_A = np.array([[0.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.0, 0.0], [0.0, 0.5, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
RK4_B = np.array([1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0])
RK4_C = np.array([0.0, 0.5, 0.5, 1.0])
DP5_A = np.array([
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0, 0.0, 0.0],
    [9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0, 0.0]])
DP5_B = np.array([35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0])
DP5_C = np.array([0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0])
#: Most stages of a fixed-step method (rows of advance_steps' work array).
MAX_STAGES = 6
#: Fixed-step methods by METHODS index: (stages, order).
FIXED_STEP = {0: (3, 3), 1: (4, 4), 3: (6, 5)}


@njit
def _measures(tr):
    """sin(phi1 - phi2), sin(theta1 - phi1), sin(theta2 - phi2) from sincos4."""
    s0, c0, s1, c1, s2, c2, s3, c3 = tr
    return s1 * c3 - c1 * s3, s0 * c1 - c0 * s1, s2 * c3 - c2 * s3


@njit
def record_values(t, x0, x1, x2, x3, x4, x5, x6, x7, tr, pt, ct, lam, alpha, beta):
    """The AUX_* columns of a recorded state (x0..x7 = [q, qd], tr = sincos4(q)), as a tuple.

    pt, ct: parameter and control vectors as tuples; lam: compute the constraint forces
    (else NaN)."""
    tau1, tau2, s1, s2 = torques_scalar(t, x0, x4, x2, x6, ct)
    if lam:
        a = accel_trig(x4, x5, x6, x7, tr, tau1, tau2, pt, alpha, beta)
        lam1, lam2 = a[4], a[5]
    else:
        lam1, lam2 = np.nan, np.nan
    xe, ye = platform_trig(tr, pt)
    return (tau1, tau2, lam1, lam2, constraint_norm_trig(tr, pt), 1.0 if s1 else 0.0, 1.0 if s2 else 0.0,
            xe, ye, kinetic_trig(x4, x5, x6, x7, tr, pt))


@njit
def record_row(t, x, tr, p, c, s, out_aux, row):
    """The aux columns (AUX_*) of the state x at t into out_aux[row]; tr = sincos4(x[:4])."""
    v = record_values(t, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], tr, fixed_tuple(p, N_PARAMS),
                      fixed_tuple(c, N_CTL), s[SET_LAMBDA] != 0.0, s[SET_ALPHA], s[SET_BETA])
    for k in range(N_AUX):
        out_aux[row, k] = v[k]


@njit
def integrate_stops(x, t0, stops, record, dt, method, p, c, s, out_x, out_aux, events, state, K, y):
    """:func:`integrate_kernel` with its work arrays K (MAX_STAGES, 8) and y (8,) given.

    The whole loop (stops, steps, stages, projection, singularity checks, records) is in this
    one function's body, on scalars, tuples and its own arrays: a call of a compiled helper
    that takes arrays costs reference counting, which would be paid per stage.
    """
    if method == 0:
        A, b, cn = BS3_A, BS3_B, BS3_C
    elif method == 1:
        A, b, cn = RK4_A, RK4_B, RK4_C
    else:
        A, b, cn = DP5_A, DP5_B, DP5_C
    ns = b.shape[0]
    pt = fixed_tuple(p, N_PARAMS)
    ct = fixed_tuple(c, N_CTL)
    alpha, beta, iters, lam = s[SET_ALPHA], s[SET_BETA], int(s[SET_PROJ]), s[SET_LAMBDA] != 0.0
    nev = int(state[0])
    drift_max = state[1]
    nrec = int(state[2])
    tr = sincos4(x[0], x[1], x[2], x[3])
    m_prev = _measures(tr)
    t = t0
    for i_stop in range(stops.shape[0]):
        t_end = stops[i_stop]
        span = t_end - t
        if span > 0.0:
            n = int(math.ceil(span / dt - 1e-9))
            if n < 1:
                n = 1
            h = span / n
            for j in range(n):
                tj = t + j * h
                hj = (t_end - tj) if j == n - 1 else h
                for i in range(ns):
                    if i == 0:
                        trig = tr
                        for m in range(8):
                            y[m] = x[m]
                    else:
                        for m in range(8):
                            acc = 0.0
                            for k in range(i):
                                a = A[i, k]
                                if a != 0.0:
                                    acc += a * K[k, m]
                            y[m] = x[m] + hj * acc
                        trig = sincos4(y[0], y[1], y[2], y[3])
                    tau1, tau2, _, _ = torques_scalar(tj + cn[i] * hj, y[0], y[4], y[2], y[6], ct)
                    a0, a1, a2, a3, _, _ = accel_trig(y[4], y[5], y[6], y[7], trig, tau1, tau2, pt, alpha,
                                                      beta)
                    K[i, 0], K[i, 1], K[i, 2], K[i, 3] = y[4], y[5], y[6], y[7]
                    K[i, 4], K[i, 5], K[i, 6], K[i, 7] = a0, a1, a2, a3
                for m in range(8):
                    acc = 0.0
                    for i in range(ns):
                        a = b[i]
                        if a != 0.0:
                            acc += a * K[i, m]
                    x[m] += hj * acc
                if iters > 0:
                    d, xn, tr = project_scalar(x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], pt, iters)
                    for m in range(8):
                        x[m] = xn[m]
                else:
                    tr = sincos4(x[0], x[1], x[2], x[3])
                    d = constraint_norm_trig(tr, pt)
                if d > drift_max:
                    drift_max = d
                ok = True
                for m in range(8):
                    if not math.isfinite(x[m]):
                        ok = False
                if not ok or d > CONSTRAINT_LIMIT_M:
                    state[0] = nev
                    state[1] = drift_max
                    state[2] = nrec
                    state[3] = tj + hj
                    return (STATUS_NONFINITE if not ok else STATUS_CONSTRAINT), tj
                m_new = _measures(tr)
                for kind in range(3):
                    a, bb = m_prev[kind], m_new[kind]
                    if (a > 0.0 and bb <= 0.0) or (a < 0.0 and bb >= 0.0):
                        if nev < events.shape[0]:
                            frac = a / (a - bb) if a != bb else 1.0
                            events[nev, 0] = tj + frac * hj
                            events[nev, 1] = kind
                            events[nev, 2] = a
                        nev += 1
                m_prev = m_new
            t = t_end
        if record[i_stop]:
            v = record_values(t, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], tr, pt, ct, lam, alpha, beta)
            for k in range(8):
                out_x[nrec, k] = x[k]
            for k in range(N_AUX):
                out_aux[nrec, k] = v[k]
            nrec += 1
    state[0] = nev
    state[1] = drift_max
    state[2] = nrec
    return STATUS_OK, t


@njit
def integrate_kernel(x, t0, stops, record, dt, method, p, c, s, out_x, out_aux, events, state):
    """Integrate x = [q, qd] in place from t0 through each time in ``stops``.

    After reaching stop i with ``record[i]`` true, the state is written to the next row of
    ``out_x`` and the AUX_* columns (torques, lambda, |C|_inf, saturation, E, kinetic energy)
    to ``out_aux`` (N_AUX columns). ``events`` (MAX_EVENTS, 3) receives [time, kind,
    value-before] of sign changes of the singularity measures. ``state`` (4,) carries
    [n_events, max drift, n_records, t_fail] in and out. Returns a status (0 ok, 1
    non-finite, 2 constraint lost) and the time reached.
    """
    return integrate_stops(x, t0, stops, record, dt, method, p, c, s, out_x, out_aux, events, state,
                           np.empty((MAX_STAGES, 8)), np.empty(8))
