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

import numpy as np
from pkm_msgs_py.jit import njit

from pkm_controller.pd import PDController, PDGains
from pkm_msgs_py.robot import RobotDescription
from pkm_plant import integrators as itg
from pkm_plant.dynamics import kinetic_energy, platform_position
from pkm_plant.kinematics import constraint_residual, inverse_kinematics
from pkm_plant.plant import Plant, SingularityEvent
from pkm_plant.sensor import SensorModel, SensorSettings

__all__ = ["Scenario", "RunResult", "SignalReference", "run", "energy_series", "RunnerError"]


class RunnerError(ValueError):
    """A scenario value is bad (duration, rates, points); the message names it."""


@dataclass(frozen=True)
class Scenario:
    """A move of E from ``start`` to ``goal`` (m), simulated for ``duration`` s.

    control_rate : None for continuous PD (inside the integrator), else the sampled PD
        rate in Hz (zero-order hold of the torque over each period, as in the graph).
    trace_rate : output sample rate in Hz (default 1 kHz).
    """

    start: tuple[float, float]
    goal: tuple[float, float]
    duration: float = 6.0
    control_rate: float | None = None
    integrator: itg.IntegratorSettings = field(default_factory=itg.IntegratorSettings)
    trace_rate: float = 1000.0
    goal_time: float = 0.0

    def __post_init__(self) -> None:
        for name in ("start", "goal"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(float(c)) for c in v):
                raise RunnerError(f"{name} = {tuple(v)!r}: expected two finite coordinates in m")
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


@njit
def _ee_series(q, p):
    out = np.empty((q.shape[0], 2))
    for i in range(q.shape[0]):
        out[i] = platform_position(q[i], p)
    return out


def energy_series(robot: RobotDescription, q, qd, theta_goal) -> np.ndarray:
    """E(t) = 1/2 qd^T M(q) qd + 1/2 e^T Kp e, e = theta_goal - theta (design 7), in J."""
    q = np.ascontiguousarray(q, float)
    qd = np.ascontiguousarray(qd, float)
    e = np.asarray(theta_goal, float)[None, :] - q[:, [0, 2]]
    kp = np.asarray(robot.kp, float)
    return _kinetic_series(q, qd, robot.params_array()) + 0.5 * (e**2 * kp).sum(axis=1)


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
        from pkm_shaper.signals import PiecewiseLinear

        reference = SignalReference(PiecewiseLinear.step(scenario.goal_time, x_seen[[0, 2]], q_goal[[0, 2]]))
    T = scenario.duration
    n_out = int(math.floor(T * scenario.trace_rate + 1e-9))
    t_out = np.arange(1, n_out + 1) / scenario.trace_rate
    if t_out.size == 0 or t_out[-1] < T - 1e-12:
        t_out = np.append(t_out, T)
    ts, xs, auxs, refs, refds = [np.zeros(1)], [plant.x[None].copy()], [], [], []
    r0, rd0 = (
        reference.sample(0.0, x_seen) if scenario.control_rate else reference.segment(0.0, plant.x)[1:3]
    )
    gains = PDGains.from_robot(robot)
    pd0 = PDController(gains)
    tau0 = pd0.compute(r0, rd0, plant.x[[0, 2]], plant.x[[4, 6]])
    lam0 = plant.constraint_forces(tau0)
    res0 = float(np.abs(constraint_residual(robot, plant.q)).max())
    auxs.append(np.array([[tau0[0], tau0[1], lam0[0], lam0[1], res0, *pd0.saturated]], dtype=float))
    refs.append(np.asarray(r0, float)[None])
    refds.append(np.asarray(rd0, float)[None])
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
            rec = t_out[i0:i1]
            tt, xx, aa = plant.advance(t_end, c, rec)
            ts.append(tt)
            xs.append(xx)
            auxs.append(aa)
            refs.append(r[None, :] + v[None, :] * (tt[:, None] - t_ref))
            refds.append(np.repeat(v[None, :], len(tt), axis=0))
            t = t_end
            if progress:
                progress(t / T)
    else:
        pd = PDController(gains)
        h = 1.0 / scenario.control_rate
        n = int(round(T * scenario.control_rate))
        seen = []
        for k in range(n):
            t_k = k * h
            x_k = plant.x if meter is None else meter.measure_state(t_k, plant.x)
            r, rd = reference.sample(t_k, x_k)
            tau = pd.compute(r, rd, x_k[[0, 2]], x_k[[4, 6]])
            if meter is not None:
                seen.append((t_k, x_k, tau[0], tau[1]))
            c = itg.make_control(tau=(tau[0], tau[1]), tau_max=robot.tau_max)
            t_next = (k + 1) * h
            i0, i1 = np.searchsorted(t_out, [t_k + 1e-12, t_next + 1e-12])
            rec = t_out[i0:i1]
            tt, xx, aa = plant.advance(t_next, c, rec)
            ts.append(tt)
            xs.append(xx)
            auxs.append(aa)
            refs.append(np.repeat(np.asarray(r, float)[None], len(tt), axis=0))
            refds.append(np.repeat(np.asarray(rd, float)[None], len(tt), axis=0))
            if progress and k % 500 == 0:
                progress(t_next / T)
    measured = {}
    if meter is not None and scenario.control_rate is not None:
        measured = dict(measured_t=np.array([m[0] for m in seen]), measured_x=np.array([m[1] for m in seen]),
                        measured_tau=np.array([m[2:] for m in seen], dtype=float))
    t = np.concatenate(ts)
    x = np.concatenate(xs)
    aux = np.concatenate(auxs)
    q, qd = x[:, :4], x[:, 4:]
    p = robot.params_array()
    return RunResult(
        t=t,
        q=q,
        qd=qd,
        tau=aux[:, :2],
        ref=np.concatenate(refs),
        ref_dot=np.concatenate(refds),
        ee=_ee_series(np.ascontiguousarray(q), p),
        lam=aux[:, 2:4],
        residual=aux[:, 4],
        saturated=aux[:, 5:7] > 0.5,
        energy=energy_series(robot, q, qd, q_goal[[0, 2]]),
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
