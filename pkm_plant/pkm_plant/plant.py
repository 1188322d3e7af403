"""The plant core: state of the five-bar, stepping, records and singularity events.

One :class:`Plant` serves the plant node (one control period at a time with held torques)
and the offline runner (long intervals with the PD law inside the integrator). No ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pkm_msgs_py.robot import RobotDescription
from pkm_plant import integrators as itg
from pkm_plant.dynamics import accel, kinetic_energy, platform_position, project, sincos4
from pkm_plant.kinematics import inverse_kinematics

__all__ = ["Plant", "PlantFault", "SingularityEvent"]


class PlantFault(RuntimeError):
    """The integration diverged or left the constraint manifold; the message says when and why."""


@dataclass(frozen=True)
class SingularityEvent:
    """A crossing of a singularity during a transient: time (s), kind, measure before it."""

    time: float
    kind: str            # "parallel" (sin(phi1 - phi2) = 0) or "serial_chain1/2" (sin(theta_j - phi_j) = 0)
    value_before: float

    def to_dict(self) -> dict:
        return {"t": self.time, "kind": self.kind, "value_before": self.value_before}


class Plant:
    """State x = [q, qd] of the five-bar at time t, and how it is advanced."""

    def __init__(self, robot: RobotDescription, settings: itg.IntegratorSettings | None = None,
                 x0: np.ndarray | None = None, t0: float = 0.0):
        self.robot = robot
        self.settings = settings or itg.IntegratorSettings()
        self._s = self.settings.vector()
        self.p = robot.params_array()
        self.x = np.array(x0, dtype=float) if x0 is not None else self.rest_state(robot, robot.home)
        self.t = float(t0)
        self.events: list[SingularityEvent] = []
        self.max_drift = 0.0
        self._state = np.zeros(4)
        self._events = np.zeros((itg.MAX_EVENTS, 3))
        self._acc = np.zeros(6)
        self.last_tau = np.zeros(2)

    # --------------------------------------------------------------- construction
    @staticmethod
    def rest_state(robot: RobotDescription, point, near=None) -> np.ndarray:
        """[q, 0] at rest with E at ``point``, on the constraint manifold (IK, working mode)."""
        q = inverse_kinematics(robot, point, near=near)
        return np.concatenate([q, np.zeros(4)])

    # --------------------------------------------------------------- views
    @property
    def q(self) -> np.ndarray:
        return self.x[:4]

    @property
    def qd(self) -> np.ndarray:
        return self.x[4:]

    def end_effector(self) -> np.ndarray:
        return platform_position(self.x[:4], self.p)

    def kinetic_energy(self) -> float:
        return kinetic_energy(self.x[:4], self.x[4:], self.p)

    def constraint_forces(self, tau) -> np.ndarray:
        """lambda (2,) at the current state under torques tau (N)."""
        accel(self.x[:4], self.x[4:], float(tau[0]), float(tau[1]), self.p, self.settings.alpha,
              self.settings.beta, self._acc)
        return self._acc[4:].copy()

    # --------------------------------------------------------------- stepping
    def advance(self, t_end: float, control: np.ndarray, record_times=None, out=None) -> tuple:
        """Integrate to ``t_end`` under the control vector (see :func:`integrators.make_control`).

        record_times: increasing times in (t, t_end] at which to record the state.
        Returns (t (N,), x (N, 8), aux (N, N_AUX)) of the recorded samples (aux columns:
        ``integrators.AUX_*``). ``out``: optional (x, aux) arrays with room for the samples,
        written in place and returned as views (the runner's preallocated series).

        Raises
        ------
        PlantFault
            On a non-finite state or when a step drifts off the constraint by more than 1 mm.
        """
        if not t_end >= self.t:
            raise ValueError(f"t_end = {t_end!r} is before the plant time {self.t!r}")
        rec = np.asarray(record_times if record_times is not None else [], dtype=float)
        if self.settings.method == "adaptive":
            tt, xx, aa = self._advance_adaptive(t_end, control, rec)
            if out is None:
                return tt, xx, aa
            out[0][:len(tt)] = xx
            out[1][:len(tt)] = aa
            return tt, out[0][:len(tt)], out[1][:len(tt)]
        tol = 1e-12 * max(1.0, abs(t_end))
        rec = rec[(rec > self.t + tol) & (rec < t_end - tol)]
        stops = np.append(rec, t_end)
        flags = np.ones(len(stops), dtype=np.bool_)
        flags[-1] = record_times is not None and len(record_times) > 0 and \
            abs(float(np.asarray(record_times)[-1]) - t_end) <= tol
        n = int(flags.sum())
        if out is None:
            out_x, out_aux = np.empty((n, 8)), np.empty((n, itg.N_AUX))
        else:
            out_x, out_aux = out
            if out_x.shape[0] < n or out_aux.shape[0] < n:
                raise ValueError(f"out arrays hold {out_x.shape[0]} rows, {n} samples to record")
        self._state[:] = (0.0, self.max_drift, 0.0, 0.0)
        status, t_reached = itg.integrate_kernel(self.x, self.t, stops, flags, self.settings.dt,
                                                 itg.METHODS[self.settings.method], self.p, control, self._s,
                                                 out_x, out_aux, self._events, self._state)
        self.collect_events(self._events, int(self._state[0]))
        self.max_drift = float(self._state[1])
        nrec = int(self._state[2])
        t_out = stops[flags][:nrec]
        if status != itg.STATUS_OK:
            self.t = float(self._state[3])
            raise self.fault(status)
        self.t = float(t_end)
        return t_out, out_x[:nrec], out_aux[:nrec]

    def step_hold(self, tau, period: float) -> None:
        """One control period with torques tau (2,) held (zero-order hold), as in the graph."""
        self.last_tau = np.asarray(tau, dtype=float).copy()
        c = itg.make_control(tau=(float(tau[0]), float(tau[1])),
                             tau_max=self.robot.tau_max)
        self.advance(self.t + period, c)

    def fault(self, status: int) -> PlantFault:
        """The PlantFault of a kernel status (at the plant's time, which the caller has set)."""
        why = ("the state became non-finite (diverged)" if status == itg.STATUS_NONFINITE else
               f"a step drifted off the loop closure by more than {itg.CONSTRAINT_LIMIT_M:g} m")
        return PlantFault(f"plant stopped at t = {self.t:.6f} s: {why}")

    def collect_events(self, events: np.ndarray, n: int) -> None:
        """Append the first n rows [time, kind, value before] of a kernel's events array."""
        for k in range(min(n, events.shape[0])):
            t, kind, v = events[k]
            self.events.append(SingularityEvent(float(t), itg.EVENT_NAMES[int(kind)], float(v)))

    def _advance_adaptive(self, t_end, control, rec):
        s = self.settings
        p = self.p
        x0 = self.x.copy()
        tol = 1e-12 * max(1.0, abs(t_end))
        rec = rec[(rec > self.t + tol) & (rec <= t_end + tol)]
        if t_end - self.t <= 0:
            return np.zeros(0), np.zeros((0, 8)), np.zeros((0, 7))
        from scipy.integrate import solve_ivp     # here: scipy.integrate is 0.3 s of a node's start

        sol = solve_ivp(lambda t, x: itg.rhs(t, x, p, control, self._s), (self.t, t_end), x0, method="DOP853",
                        rtol=s.rtol, atol=s.atol, t_eval=rec if len(rec) else None)
        if not sol.success or not np.all(np.isfinite(sol.y)):
            raise PlantFault(f"plant stopped at t = {self.t:.6f} s: adaptive solver failed ({sol.message})")
        xs = sol.y.T.copy()
        xe = sol.y[:, -1].copy()
        drift = project(xe, p, max(s.projection_iterations, 1))
        self.max_drift = max(self.max_drift, drift)
        meas_prev = np.array([math.sin(self.x[1] - self.x[3]), math.sin(self.x[0] - self.x[1]),
                              math.sin(self.x[2] - self.x[3])])
        for k in range(len(xs)):
            m = np.array([math.sin(xs[k, 1] - xs[k, 3]), math.sin(xs[k, 0] - xs[k, 1]),
                          math.sin(xs[k, 2] - xs[k, 3])])
            for kind in range(3):
                if meas_prev[kind] * m[kind] < 0:
                    self.events.append(SingularityEvent(float(sol.t[k]), itg.EVENT_NAMES[kind],
                                                        float(meas_prev[kind])))
            meas_prev = m
        self.x = xe
        self.t = float(t_end)
        aux = np.zeros((len(rec), itg.N_AUX))
        out_x = xs if len(rec) else np.zeros((0, 8))
        for k in range(len(rec)):
            xk = out_x[k]
            itg.record_row(rec[k], xk, sincos4(xk[0], xk[1], xk[2], xk[3]), p, control, self._s, aux, k)
        return (sol.t.copy() if len(rec) else np.zeros(0)), out_x, aux
