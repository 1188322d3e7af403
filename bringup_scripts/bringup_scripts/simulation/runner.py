"""The offline runner: plant + PD + a reference source in one process, no ROS.

It makes the same calls as the lockstep graph, in the same order, when run with a
control rate (``sampled`` timing: the reference is sampled at t_k, the PD torque computed
from the state at t_k and held over the period); with ``control_rate=None`` the PD law is
evaluated inside the integrator at every stage about a reference that is piecewise
linear in time (``continuous`` timing, the paper's Simulink setting), and each integrator
step is split exactly at the reference's breakpoints (shaper impulse times).

A reference source is any object with

* ``segment(t, x) -> (t_ref, r_ref, slope, t_next)``: on [t, t_next) the reference is
  r_ref + slope (t' - t_ref) (continuous timing; x is the measured state at t), and
* ``sample(t, x) -> (r, r_dot)`` (sampled timing).

:class:`SignalReference` wraps a known piecewise-linear signal; pkm_shaper.planning adds
scheduled sources that place impulses from the measured state while the move runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
from pkm_msgs_py.jit import fixed_tuple, njit

from pkm_controller.pd import PDController, PDGains
from pkm_msgs_py.robot import N_PARAMS, RobotDescription
from pkm_plant import closed_loop
from pkm_plant import integrators as itg
from pkm_plant.integrators import N_CTL
from pkm_plant.dynamics import kinetic_energy, sincos4
from pkm_plant.kinematics import constraint_residual, inverse_kinematics
from pkm_plant.outcome import tail_motion_m
from pkm_plant.plant import Plant, SingularityEvent
from pkm_plant.sensor import SensorModel, SensorSettings

from bringup_scripts.simulation.metrics import move_metrics, residual_vibration_m, value_at

__all__ = ["Scenario", "RunResult", "output_times",
           "SignalReference", "run", "run_batch", "BATCH_METRICS", "energy_series",
           "RunnerError"]


class RunnerError(ValueError):
    """A scenario value is bad (duration, rates, points); the message names it."""


@dataclass(frozen=True)
class Scenario:
    """A move of E from ``start`` to ``goal`` (m), simulated for ``duration`` s.

    control_rate : None for continuous PD (inside the integrator), else the sampled PD
        rate in Hz (zero-order hold of the torque over each period, as in the graph).
    trace_rate : output sample rate in Hz (default 1 kHz).
    trace_times : extra output sample times in s (0 < t <= duration), e.g. the shapers' last
        impulses, so that a value at them is a sample rather than an interpolation between two.
        The runner steps exactly to every sample, so they cut the integration step there.
    """

    start: tuple[float, float]
    goal: tuple[float, float]
    duration: float = 6.0
    control_rate: float | None = None
    integrator: itg.IntegratorSettings = field(default_factory=itg.IntegratorSettings)
    trace_rate: float = 1000.0
    goal_time: float = 0.0
    trace_times: tuple[float, ...] = ()

    def _check_points(self) -> None:
        for name in ("start", "goal"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(float(c)) for c in v):
                raise RunnerError(f"{name} = {tuple(v)!r}: expected two finite coordinates in m")

    def __post_init__(self) -> None:
        self._check_points()
        if not (math.isfinite(self.duration) and 0 < self.duration <= 3600):
            raise RunnerError(f"duration = {self.duration!r}: expected 0 < duration <= 3600 s")
        if self.control_rate is not None and not (
            math.isfinite(self.control_rate) and 1 <= self.control_rate <= 1e5
        ):
            raise RunnerError(f"control_rate = {self.control_rate!r}: expected 1..100000 Hz (or continuous)")
        if not (math.isfinite(self.goal_time) and 0 <= self.goal_time < self.duration):
            raise RunnerError(f"goal_time = {self.goal_time!r}: expected 0 <= goal_time < duration")
        if not (math.isfinite(self.trace_rate) and 1 <= self.trace_rate <= 1e5):
            raise RunnerError(f"trace_rate = {self.trace_rate!r}: expected 1..100000 Hz")
        times = tuple(float(t) for t in self.trace_times)
        for t in times:
            if not (math.isfinite(t) and 0 < t <= self.duration):
                raise RunnerError(f"trace_times: {t!r} is not a time in (0, duration = {self.duration!r}] s")
        object.__setattr__(self, "trace_times", times)


class SignalReference:
    """A reference known in advance: a piecewise-linear signal (pkm_shaper.signals.PiecewiseLinear)."""

    def __init__(self, signal):
        self.signal = signal

    def segment(self, t, x):
        k, t_k, r0, v, t_next = self.signal.segment_at(t)
        if not math.isfinite(t_k):  # before the first knot: constant, anchor at t
            t_k = t
        return t_k, np.asarray(r0, float), np.asarray(v, float), t_next

    def sample(self, t, x):
        return np.asarray(self.signal.value(t), float), np.asarray(self.signal.slope(t), float)


class _Step:
    """``PiecewiseLinear.step(t0, start, goal)``, the default reference of :func:`run`: the same
    segments, values and slopes, without a general signal's validation (start and goal come
    from the IK, t0 from a validated Scenario; building and checking a PiecewiseLinear was a
    tenth of a short run)."""

    __slots__ = ("t0", "start", "goal")

    def __init__(self, t0: float, start, goal):
        self.t0, self.start, self.goal = float(t0), np.array(start, float), np.array(goal, float)

    def segment_at(self, t: float):
        if t >= self.t0:
            return 0, self.t0, self.goal.copy(), np.zeros(2), math.inf
        return -1, -math.inf, self.start.copy(), np.zeros(2), self.t0

    def value(self, t):
        tt = np.asarray(t, dtype=float)
        out = np.broadcast_to(self.goal, tt.shape + (2,)).copy()
        out[tt < self.t0] = self.start
        return out

    def slope(self, t):
        return np.zeros(np.shape(t) + (2,))


@dataclass
class RunResult:
    """Time series of a run (rows = output samples) and what happened."""

    t: np.ndarray  # (N,) s
    q: np.ndarray  # (N, 4) rad
    qd: np.ndarray  # (N, 4) rad/s
    tau: np.ndarray  # (N, 2) N m
    ref: np.ndarray  # (N, 2) rad, reference of theta1, theta2
    ref_dot: np.ndarray  # (N, 2) rad/s
    ee: np.ndarray  # (N, 2) m, position of E
    lam: np.ndarray  # (N, 2) N, constraint forces
    residual: np.ndarray  # (N,) m, |C(q)|_inf
    saturated: np.ndarray  # (N, 2) bool
    energy: np.ndarray  # (N,) J, residual energy about the goal (design 7)
    q_start: np.ndarray
    q_goal: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    events: list[SingularityEvent]
    max_drift: float
    robot: RobotDescription
    scenario: Scenario
    shaper: dict | None = None
    # sampled timing with a sensor model: what the controller and shaper read at each control
    # instant t_k (the joint_states a robot publishes), and the torque that answered it
    measured_t: np.ndarray | None = None     # (K,) s
    measured_x: np.ndarray | None = None     # (K, 8) [q_meas, qd_meas]
    measured_tau: np.ndarray | None = None   # (K, 2) N m, held over [t_k, t_k+1)

    @property
    def theta(self) -> np.ndarray:
        return self.q[:, [0, 2]]


@njit
def _kinetic_series(q, qd, p):
    out = np.empty(q.shape[0])
    for i in range(q.shape[0]):
        out[i] = kinetic_energy(q[i], qd[i], p)
    return out


def energy_series(robot: RobotDescription, q, qd, theta_goal) -> np.ndarray:
    """E(t) = 1/2 qd^T M(q) qd + 1/2 e^T Kp e, e = theta_goal - theta (design 7), in J."""
    q = np.ascontiguousarray(q, float)
    qd = np.ascontiguousarray(qd, float)
    e = np.asarray(theta_goal, float)[None, :] - q[:, [0, 2]]
    kp = np.asarray(robot.kp, float)
    return _kinetic_series(q, qd, robot.params_array()) + 0.5 * (e**2 * kp).sum(axis=1)


def _output_times(scenario: Scenario) -> np.ndarray:
    """The output sample times after t = 0: k / trace_rate up to the duration, the duration, and
    the scenario's trace_times (a time within 1e-9 s of a grid sample is that sample)."""
    T = scenario.duration
    n_out = int(math.floor(T * scenario.trace_rate + 1e-9))
    t_out = np.arange(1, n_out + 1) / scenario.trace_rate
    if t_out.size == 0 or t_out[-1] < T - 1e-12:
        t_out = np.append(t_out, T)
    if scenario.trace_times:
        extra = np.asarray(scenario.trace_times, float)
        k = np.searchsorted(t_out, extra)
        near = np.minimum(np.abs(t_out[np.clip(k, 0, t_out.size - 1)] - extra),
                          np.abs(t_out[np.clip(k - 1, 0, t_out.size - 1)] - extra))
        t_out = np.union1d(t_out, extra[near > 1e-9])
    return t_out


#: The output sample times of a scenario (the planar runner's too).
output_times = _output_times


def run(robot: RobotDescription, scenario: Scenario, reference=None, progress=None,
        sensor: SensorSettings | None = None) -> RunResult:
    """Simulate ``scenario``; ``reference`` defaults to the unshaped step start -> goal at t = 0.

    progress : optional callable(fraction) called now and then on long runs.
    sensor : the robot's joint sensors (pkm_plant.sensor). In sampled timing the reference
        and the PD law read the measured state at each t_k, as in the graph, and the run
        keeps it (``measured_*``); continuous PD is the ideal servo inside the integrator and
        reads the true state, so sensor effects there are refused (RunnerError).
    """
    meter = SensorModel(sensor) if sensor is not None else None
    if meter is not None and sensor.enabled and scenario.control_rate is None:
        raise RunnerError("sensor effects (noise, quantisation) act on the state a sampled controller reads; "
                          "continuous PD reads the true state: give a control rate")
    plant = Plant(robot, scenario.integrator, x0=Plant.rest_state(robot, scenario.start))
    q_start = plant.q.copy()
    q_goal = inverse_kinematics(robot, scenario.goal, near=q_start)
    x_seen = plant.x if meter is None else meter.measure_state(0.0, plant.x)
    if reference is None:    # held at the start as measured (the graph's shaper holds its first reading)
        reference = SignalReference(_Step(scenario.goal_time, x_seen[[0, 2]], q_goal[[0, 2]]))
    T = scenario.duration
    t_out = _output_times(scenario)
    # the whole series, preallocated: row 0 is t = 0, the kernel writes rows 1.. in place
    n = t_out.size + 1
    t_all = np.empty(n)
    t_all[0] = 0.0
    x_all = np.empty((n, 8))
    aux = np.empty((n, itg.N_AUX))
    ref = np.empty((n, 2))
    ref_dot = np.empty((n, 2))
    x_all[0] = plant.x
    r0, rd0 = (
        reference.sample(0.0, x_seen) if scenario.control_rate else reference.segment(0.0, plant.x)[1:3]
    )
    gains = PDGains.from_robot(robot)
    pd0 = PDController(gains)
    tau0 = pd0.compute(r0, rd0, plant.x[[0, 2]], plant.x[[4, 6]])
    c0 = itg.make_control(tau=(tau0[0], tau0[1]), tau_max=(math.inf, math.inf))
    itg.record_row(0.0, plant.x, sincos4(*plant.x[:4]), plant.p, c0, plant.settings.vector(), aux, 0)
    aux[0, itg.AUX_LAM1:itg.AUX_LAM2 + 1] = plant.constraint_forces(tau0)
    aux[0, itg.AUX_RESIDUAL] = float(np.abs(constraint_residual(robot, plant.q)).max())
    aux[0, itg.AUX_SAT1:itg.AUX_SAT2 + 1] = pd0.saturated
    ref[0] = r0
    ref_dot[0] = rd0
    row = 1
    if scenario.control_rate is None:
        t = 0.0
        base = itg.make_control(kp=robot.kp, kd=robot.kd, tau_max=robot.tau_max, pd=True)
        while t < T - 1e-12:
            t_ref, r, v, t_next = reference.segment(t, plant.x)
            t_end = min(float(t_next), T)
            if not t_end > t:
                raise RunnerError(f"reference segment at t = {t!r} does not advance (next {t_next!r})")
            c = base.copy()
            c[itg.CTL_R1], c[itg.CTL_R2] = r
            c[itg.CTL_V1], c[itg.CTL_V2] = v
            c[itg.CTL_TR] = t_ref
            i0, i1 = np.searchsorted(t_out, [t + 1e-12, t_end + 1e-12])
            tt, _, _ = plant.advance(t_end, c, t_out[i0:i1], out=(x_all[row:], aux[row:]))
            k = row + len(tt)
            t_all[row:k] = tt
            ref[row:k] = r[None, :] + v[None, :] * (tt[:, None] - t_ref)
            ref_dot[row:k] = v[None, :]
            row = k
            t = t_end
            if progress:
                progress(t / T)
    elif (meter is None and progress is None and type(reference) is SignalReference
          and scenario.integrator.method != "adaptive"):
        # a known signal and the true state: the whole sampled loop in one compiled call
        row = _run_sampled_compiled(plant, robot, scenario, reference.signal, t_out, t_all, x_all, aux, ref,
                                    ref_dot)
        seen = []
    else:
        pd = PDController(gains)
        h = 1.0 / scenario.control_rate
        n_periods = int(round(T * scenario.control_rate))
        c = itg.make_control(tau_max=robot.tau_max)
        seen = []
        for k_period in range(n_periods):
            t_k = k_period * h
            x_k = plant.x if meter is None else meter.measure_state(t_k, plant.x)
            r, rd = reference.sample(t_k, x_k)
            tau = pd.compute(r, rd, x_k[[0, 2]], x_k[[4, 6]])
            if meter is not None:
                seen.append((t_k, x_k, tau[0], tau[1]))
            c[itg.CTL_TAU1], c[itg.CTL_TAU2] = tau[0], tau[1]
            t_next = (k_period + 1) * h
            i0, i1 = np.searchsorted(t_out, [t_k + 1e-12, t_next + 1e-12])
            tt, _, _ = plant.advance(t_next, c, t_out[i0:i1], out=(x_all[row:], aux[row:]))
            k = row + len(tt)
            t_all[row:k] = tt
            ref[row:k] = r
            ref_dot[row:k] = rd
            row = k
            if progress and k_period % 500 == 0:
                progress(t_next / T)
    measured = {}
    if meter is not None and scenario.control_rate is not None:
        measured = dict(measured_t=np.array([m[0] for m in seen]), measured_x=np.array([m[1] for m in seen]),
                        measured_tau=np.array([m[2:] for m in seen], dtype=float))
    t_all, x_all, aux, ref, ref_dot = t_all[:row], x_all[:row], aux[:row], ref[:row], ref_dot[:row]
    q, qd = x_all[:, :4], x_all[:, 4:]
    e = q_goal[[0, 2]][None, :] - q[:, [0, 2]]
    return RunResult(
        t=t_all,
        q=q,
        qd=qd,
        tau=aux[:, :2],
        ref=ref,
        ref_dot=ref_dot,
        ee=aux[:, itg.AUX_EE_X:itg.AUX_EE_Y + 1],
        lam=aux[:, 2:4],
        residual=aux[:, 4],
        saturated=aux[:, 5:7] > 0.5,
        energy=aux[:, itg.AUX_KINETIC] + 0.5 * (e**2 * np.asarray(robot.kp, float)).sum(axis=1),
        q_start=q_start,
        q_goal=q_goal,
        start=np.asarray(scenario.start, float),
        goal=np.asarray(scenario.goal, float),
        events=list(plant.events),
        max_drift=plant.max_drift,
        robot=robot,
        scenario=scenario,
        **measured,
    )


# ----------------------------------------------------------------------------- sampled, compiled
@njit
def _sampled_kernel(x, h, n_periods, r_k, rd_k, gains, t_out, dt, method, p, s, out_x, out_aux, events, state,
                    t_rows, ref, ref_dot):
    """The runner's sampled loop for a known reference: at each t_k = k h one closed-loop period
    (pkm_plant.closed_loop.hold_period: the PD law from the state and (r_k[k], rd_k[k]), the
    torque held), output rows from state[2] on. Returns (status, periods done); status 3: a
    non-finite reference or state reached the PD law."""
    n_out = t_out.shape[0]
    stops = np.empty(n_out + 1)
    flags = np.zeros(n_out + 1, dtype=np.bool_)
    K = np.empty((itg.MAX_STAGES, 8))
    y = np.empty(8)
    c = np.zeros(N_CTL)
    i_out = 0
    # the samples at or before t = 0 are the runner's row 0
    while i_out < n_out and t_out[i_out] < 1e-12:
        i_out += 1
    for k in range(n_periods):
        t_k = k * h
        t_next = (k + 1) * h
        for v in (r_k[k, 0], r_k[k, 1], rd_k[k, 0], rd_k[k, 1], x[0], x[2], x[4], x[6]):
            if not math.isfinite(v):
                return 3, k
        m, i_out = closed_loop.interval_stops(t_k, t_next, t_out, i_out, stops, flags)
        n0 = int(state[2])
        st, _ = closed_loop.hold_period(x, t_k, stops[:m], flags[:m], r_k[k, 0], r_k[k, 1], rd_k[k, 0],
                                        rd_k[k, 1], gains, dt, method, p, c, s, out_x, out_aux, events, state,
                                        K, y)
        j = n0
        for i in range(m):
            if flags[i] and j < int(state[2]):
                t_rows[j] = stops[i]
                ref[j, 0], ref[j, 1] = r_k[k, 0], r_k[k, 1]
                ref_dot[j, 0], ref_dot[j, 1] = rd_k[k, 0], rd_k[k, 1]
                j += 1
        if st != itg.STATUS_OK:
            return st, k
    return itg.STATUS_OK, n_periods


def _run_sampled_compiled(plant, robot, scenario, signal, t_out, t_all, x_all, aux, ref, ref_dot) -> int:
    """The sampled loop of :func:`run` for a SignalReference in one compiled call (the same
    calls in the same order as the Python loop: the same series bit for bit). Returns the
    number of rows written (row 0 included)."""
    from pkm_controller.pd import ControllerError

    h = 1.0 / scenario.control_rate
    n_periods = int(round(scenario.duration * scenario.control_rate))
    t_k = np.arange(n_periods) * h
    r_k = np.ascontiguousarray(signal.value(t_k), float).reshape(n_periods, 2)
    rd_k = np.ascontiguousarray(signal.slope(t_k), float).reshape(n_periods, 2)
    gains = np.array([*robot.kp, *robot.kd, *robot.tau_max], float)
    state = np.array([0.0, plant.max_drift, 1.0, 0.0])
    events = np.zeros((16 * itg.MAX_EVENTS, 3))      # the Python loop keeps MAX_EVENTS per period
    method = itg.METHODS[plant.settings.method]
    status, k = _sampled_kernel(plant.x, h, n_periods, r_k, rd_k, gains, t_out, plant.settings.dt, method,
                                plant.p, plant.settings.vector(), x_all, aux, events, state, t_all, ref,
                                ref_dot)
    plant.collect_events(events, int(state[0]))
    plant.max_drift = float(state[1])
    if status == 3:
        raise ControllerError(f"ref, ref_dot or the state at t = {k * h:g} s: not finite")
    if status != itg.STATUS_OK:
        plant.t = float(state[3])
        raise plant.fault(status)
    plant.t = float(scenario.duration)
    return int(state[2])


# ----------------------------------------------------------------------------- batch
#: Columns of run_batch's "gains" input: kp1, kp2, kd1, kd2, tau_max1, tau_max2.
BATCH_METRICS = ("status", "t_fail", "final_x", "q_start", "q_goal", "overshoot_pct", "settling_time_s",
                 "peak_torque", "max_constraint_residual_m", "final_error_m", "saturated_fraction",
                 "singularity_crossings", "energy_at_query_J", "residual_vibration_m", "query_time_s",
                 "tail_motion_m")


@njit(nogil=True)
def _continuous_kernel(x, p, gains, knot_t, knot_r0, knot_v, nk, initial, t_out, duration, dt, method, s,
                       out_x, out_aux, t_rows, state):
    """One run of :func:`run_batch`: the runner's continuous loop (segments of the piecewise-linear
    reference, each one closed-loop segment of pkm_plant.closed_loop.servo_segment; output
    samples at t_out) from x (in place). Rows 0..state[2]-1 of out_x, out_aux and t_rows are
    written (row 0: t = 0); state = [n_events, max drift, n_records, t_fail] as integrate_stops'.
    Returns the status."""
    n_out = t_out.shape[0]
    cap = n_out + 1
    stops = np.empty(cap)
    flags = np.empty(cap, dtype=np.bool_)
    events = np.empty((itg.MAX_EVENTS, 3))
    K = np.empty((itg.MAX_STAGES, 8))
    y = np.empty(8)
    c = np.zeros(itg.N_CTL)
    kp1, kp2, kd1, kd2, tm1, tm2 = gains[0], gains[1], gains[2], gains[3], gains[4], gains[5]
    # the segment at t = 0 (SignalReference.segment): knots <= 0 decide
    k0 = -1
    while k0 + 1 < nk and knot_t[k0 + 1] <= 0.0:
        k0 += 1
    if k0 < 0:
        r1, r2, v1, v2 = initial[0], initial[1], 0.0, 0.0
    else:
        r1, r2, v1, v2 = knot_r0[k0, 0], knot_r0[k0, 1], knot_v[k0, 0], knot_v[k0, 1]
    # row 0 (t = 0): the PD torque from the state at rest, as the runner's first sample
    tau1, s1 = itg.servo_torque(kp1, kd1, tm1, r1, v1, x[0], x[4])
    tau2, s2 = itg.servo_torque(kp2, kd2, tm2, r2, v2, x[2], x[6])
    c[itg.CTL_TAU1], c[itg.CTL_TAU2] = tau1, tau2
    c[itg.CTL_TMAX1], c[itg.CTL_TMAX2] = np.inf, np.inf
    tr = sincos4(x[0], x[1], x[2], x[3])
    v0 = itg.record_values(0.0, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], tr,
                           fixed_tuple(p, N_PARAMS), fixed_tuple(c, N_CTL), False, 0.0, 0.0)
    for k in range(8):
        out_x[0, k] = x[k]
    for k in range(itg.N_AUX):
        out_aux[0, k] = v0[k]
    out_aux[0, itg.AUX_SAT1] = 1.0 if s1 else 0.0
    out_aux[0, itg.AUX_SAT2] = 1.0 if s2 else 0.0
    t_rows[0] = 0.0
    c[:] = 0.0
    state[0], state[1], state[2], state[3] = 0.0, 0.0, 1.0, 0.0
    t = 0.0
    i_out = 0
    while i_out < n_out and t_out[i_out] < 1e-12:      # the samples at t = 0 are row 0
        i_out += 1
    st = itg.STATUS_OK
    kseg = k0
    while t < duration - 1e-12:
        if kseg < 0:
            t_ref, c1, c2, w1, w2 = t, initial[0], initial[1], 0.0, 0.0
        else:
            t_ref = knot_t[kseg]
            c1, c2 = knot_r0[kseg, 0], knot_r0[kseg, 1]
            w1, w2 = knot_v[kseg, 0], knot_v[kseg, 1]
        t_next = knot_t[kseg + 1] if kseg + 1 < nk else np.inf
        t_end = min(t_next, duration)
        m, i_out = closed_loop.interval_stops(t, t_end, t_out, i_out, stops, flags)
        n0 = int(state[2])
        st, _ = closed_loop.servo_segment(x, t, stops[:m], flags[:m], t_ref, c1, c2, w1, w2, gains, dt,
                                          method, p, c, s, out_x, out_aux, events, state, K, y)
        nrec = int(state[2])
        j = n0
        for k in range(m):
            if flags[k] and j < nrec:
                t_rows[j] = stops[k]
                j += 1
        if st != itg.STATUS_OK:
            break
        t = t_end
        kseg += 1
    return st


def _batch_row_metrics(out: dict, r: int, series, t_query, with_move_metrics: bool) -> None:
    """Row r of run_batch's metrics from one run's series, by simulation.metrics as for :func:`run`."""
    failed = out["status"][r] != itg.STATUS_OK
    if with_move_metrics:
        m = move_metrics(series)
        out["overshoot_pct"][r] = m["overshoot_pct"]
        out["peak_torque"][r] = m["peak_torque"]
        out["saturated_fraction"][r] = m["saturated_fraction"]
        ts = m["settling_time_s"]
        out["settling_time_s"][r] = np.nan if ts is None or failed else ts
        out["max_constraint_residual_m"][r] = np.nan if failed else m["max_constraint_residual_m"]
        out["final_error_m"][r] = np.nan if failed else m["final_error_m"]
    if failed:
        out["energy_at_query_J"][r] = out["residual_vibration_m"][r] = out["tail_motion_m"][r] = np.nan
        return
    out["tail_motion_m"][r] = tail_motion_m(series.t, series.ee)
    for j, tq in enumerate(t_query):
        finite = math.isfinite(tq)
        out["energy_at_query_J"][r, j] = value_at(series.t, series.energy, tq) if finite else np.nan
        out["residual_vibration_m"][r, j] = (residual_vibration_m(series.t, series.ee, series.goal, tq)
                                             if finite else np.nan)


def run_batch(robots, scenarios, references=None, query_times=None,
              with_move_metrics: bool = True) -> dict[str, np.ndarray]:
    """Many continuous-PD runs, compiled; their metrics as arrays (one row per run).

    robots : a RobotDescription or a sequence of them (one per run); scenarios : a Scenario or a
    sequence. Every scenario must use continuous PD (``control_rate=None``) with the same
    duration, trace rate and integrator (one call shares them). references : None or, per run,
    None (the unshaped step at ``goal_time``, as :func:`run`) or a piecewise-linear signal of the
    actuated angles (pkm_shaper.signals.PiecewiseLinear, what :class:`SignalReference` wraps).
    query_times : per run, a time (s) for ``energy_at_query_J`` (E interpolated there, as
    metrics.value_at) and ``residual_vibration_m`` (max |p_E - p_goal| from then on), e.g. the
    shaper's last impulse for PRE and PRV; NaN (default) skips them. An (N, K) array gives K
    times per run, and both metrics are then (N, K). Put them in the scenarios' ``trace_times``
    to have E there as a sample rather than interpolated. with_move_metrics=False leaves the
    move metrics (overshoot ... final error) NaN, for a Monte Carlo that reads only the final
    states and the query metrics (they cost a third of a short run).

    Each run is one compiled call that releases the GIL (batches on several threads run in
    parallel); its metrics are simulation.metrics' (move_metrics, value_at, residual_vibration_m),
    as for :func:`run`.

    Returns a dict of arrays (BATCH_METRICS): status (0 ok, else the plant fault; the metrics of a
    failed run are NaN), t_fail, final_x (N, 8), q_start, q_goal (N, 4), and the move metrics of
    bringup_scripts.simulation.metrics: overshoot_pct (N, 2), settling_time_s (NaN: not settled),
    peak_torque (N, 2), max_constraint_residual_m, final_error_m, saturated_fraction (N, 2),
    singularity_crossings (counts), tail_motion_m (pkm_plant.outcome.tail_motion_m: what
    task_space_outcome needs, with final_x, to tell a run still moving; kept with
    with_move_metrics=False). Each run equals :func:`run` of the same robot, scenario and
    reference (same samples, same metrics to round-off).
    """
    from pkm_shaper.signals import PiecewiseLinear

    many = (list, tuple)
    n = len(robots) if isinstance(robots, many) else (len(scenarios) if isinstance(scenarios, many) else 1)
    robots = list(robots) if isinstance(robots, (list, tuple)) else [robots] * n
    scenarios = list(scenarios) if isinstance(scenarios, (list, tuple)) else [scenarios] * n
    references = [None] * n if references is None else list(references)
    for name, seq in (("robots", robots), ("scenarios", scenarios), ("references", references)):
        if len(seq) != n:
            raise RunnerError(f"{name}: {len(seq)} given for {n} runs")
    sc0 = scenarios[0]
    for i, sc in enumerate(scenarios):
        if sc.control_rate is not None:
            raise RunnerError(f"scenarios[{i}].control_rate = {sc.control_rate!r}: run_batch runs "
                              "continuous PD (use run for sampled timing)")
        for key in ("duration", "trace_rate", "trace_times", "integrator"):
            if getattr(sc, key) != getattr(sc0, key):
                raise RunnerError(f"scenarios[{i}].{key} = {getattr(sc, key)!r}: every run of a batch shares "
                                  f"scenarios[0]'s ({getattr(sc0, key)!r})")
    if sc0.integrator.method == "adaptive":
        raise RunnerError("integrator = 'adaptive': run_batch runs the fixed-step methods")
    tq = np.full(n, np.nan) if query_times is None else np.asarray(query_times, float)
    if tq.ndim == 0:
        tq = np.full(n, float(tq))
    one_query = tq.ndim <= 1
    if tq.size == 0 or tq.shape[0] != n or tq.ndim > 2:
        raise RunnerError(f"query_times: shape {tq.shape} for {n} runs; expected ({n},) or ({n}, K)")
    tq = np.ascontiguousarray(tq.reshape(n, -1))
    X0 = np.empty((n, 8))
    q_goal = np.empty((n, 4))
    P = np.empty((n, len(robots[0].params_array())))
    G = np.empty((n, 6))
    ik = {}      # the IK of a move depends on the geometry only (a Monte Carlo over inertias shares it)
    for i, (rb, sc) in enumerate(zip(robots, scenarios)):
        key = (rb.base1, rb.base2, rb.L1, rb.L2, rb.working_mode, tuple(sc.start), tuple(sc.goal))
        if key not in ik:
            x0 = Plant.rest_state(rb, sc.start)
            ik[key] = (x0, inverse_kinematics(rb, sc.goal, near=x0[:4]))
        X0[i], q_goal[i] = ik[key]
        P[i] = rb.params_array()
        G[i] = (*rb.kp, *rb.kd, *rb.tau_max)
    for i, ref in enumerate(references):
        if ref is not None and (not isinstance(ref, PiecewiseLinear) or ref.n_channels != 2):
            raise RunnerError(f"references[{i}]: expected a PiecewiseLinear of (theta1, theta2) or None")
    kmax = max([1] + [ref.t.size for ref in references if ref is not None])
    knot_t = np.full((n, kmax), np.inf)
    knot_r0 = np.zeros((n, kmax, 2))
    knot_v = np.zeros((n, kmax, 2))
    n_knots = np.ones(n, dtype=np.int64)
    initial = np.empty((n, 2))
    for i, (sc, ref) in enumerate(zip(scenarios, references)):
        if ref is None:       # run's default: PiecewiseLinear.step(goal_time, theta_start, theta_goal)
            knot_t[i, 0], knot_r0[i, 0], initial[i] = sc.goal_time, q_goal[i, [0, 2]], X0[i, [0, 2]]
            continue
        k = ref.t.size
        knot_t[i, :k], knot_r0[i, :k], knot_v[i, :k], n_knots[i] = ref.t, ref.r0, ref.v, k
        initial[i] = ref.initial
    out = {"status": np.zeros(n, dtype=np.int64), "t_fail": np.empty(n), "final_x": np.empty((n, 8)),
           "overshoot_pct": np.full((n, 2), np.nan), "settling_time_s": np.full(n, np.nan),
           "peak_torque": np.full((n, 2), np.nan), "max_constraint_residual_m": np.full(n, np.nan),
           "final_error_m": np.full(n, np.nan), "saturated_fraction": np.full((n, 2), np.nan),
           "singularity_crossings": np.zeros(n, dtype=np.int64),
           "energy_at_query_J": np.empty(tq.shape), "residual_vibration_m": np.empty(tq.shape),
           "tail_motion_m": np.empty(n)}
    starts = np.array([sc.start for sc in scenarios], float)
    goals = np.array([sc.goal for sc in scenarios], float)
    theta_goal = np.ascontiguousarray(q_goal[:, [0, 2]])
    t_out = _output_times(sc0)
    cap = t_out.size + 1
    out_x, out_aux, t_rows = np.empty((cap, 8)), np.empty((cap, itg.N_AUX)), np.empty(cap)
    state = np.empty(4)
    method, dt, s = itg.METHODS[sc0.integrator.method], float(sc0.integrator.dt), sc0.integrator.vector()
    for r in range(n):
        x = X0[r].copy()
        st = _continuous_kernel(x, P[r], G[r], knot_t[r], knot_r0[r], knot_v[r], n_knots[r], initial[r],
                                t_out, float(sc0.duration), dt, method, s, out_x, out_aux, t_rows, state)
        rows = int(state[2])
        out["status"][r], out["t_fail"][r] = st, (state[3] if st != itg.STATUS_OK else np.nan)
        out["final_x"][r], out["singularity_crossings"][r] = x, int(state[0])
        q, aux = out_x[:rows, :4], out_aux[:rows]
        e = theta_goal[r][None, :] - q[:, [0, 2]]
        series = SimpleNamespace(
            t=t_rows[:rows], q=q, tau=aux[:, :2], ee=aux[:, itg.AUX_EE_X:itg.AUX_EE_Y + 1],
            residual=aux[:, itg.AUX_RESIDUAL], saturated=aux[:, itg.AUX_SAT1:itg.AUX_SAT2 + 1] > 0.5,
            energy=aux[:, itg.AUX_KINETIC] + 0.5 * (e**2 * G[r, :2]).sum(axis=1), max_drift=float(state[1]),
            q_start=X0[r, :4], q_goal=q_goal[r], start=starts[r], goal=goals[r], events=(), robot=robots[r])
        _batch_row_metrics(out, r, series, tq[r], with_move_metrics)
    if one_query:
        for key in ("energy_at_query_J", "residual_vibration_m"):
            out[key] = out[key][:, 0]
    out.update(q_start=X0[:, :4].copy(), q_goal=q_goal, query_time_s=tq[:, 0] if one_query else tq)
    return out
