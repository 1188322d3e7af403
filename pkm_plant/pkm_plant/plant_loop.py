"""The plant node's loop without ROS: its settings, stepping, the realtime tick and its status.

:class:`PlantLoop` owns the robot's body (:class:`FiveBarBody`, the
:class:`~pkm_plant.plant.Plant` of the five-bar, or :class:`pkm_plant.planar_plant.PlanarNodeBody`
for ``robot.kind: planar``), the step counter k (t_k = k h,
as the offline runner), the torques in force, the lockstep protocol's plant side
(:class:`pkm_msgs_py.protocol.Lockstep`), the realtime timer (:class:`~pkm_msgs_py.protocol.TickClock`)
and the plant's health (:class:`pkm_plant.health.Health`). The node feeds it effort_commands
and timer ticks, publishes the states it produces and, after each call, drains
:meth:`PlantLoop.drain`: the lines to log (severity, text), the singularity events to
publish, and whether plant/status should go out now.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pkm_msgs_py import protocol as pr
from pkm_msgs_py.errors import ParameterError
from pkm_msgs_py.robot import RobotDescription
from pkm_msgs_py.robot_params import FIVE_BAR_LAYOUT, layout_of
from pkm_plant import integrators as itg
from pkm_plant.health import ERROR, INFO, WARN, Health, modes_of, safe_stop_control
from pkm_plant.plant import Plant, PlantFault, SingularityEvent
from pkm_plant.plant_params import sensor_settings
from pkm_plant.sensor import SensorModel, SensorSettings
from pkm_plant.singularity import check_configuration

__all__ = ["PlantConfig", "PlantLoop", "FiveBarBody", "body_of"]


def _planar(robot) -> bool:
    return getattr(robot, "kind", "five_bar") == "planar"


class FiveBarBody:
    """The five-bar's :class:`~pkm_plant.plant.Plant` as the loop steps it (the interface of
    :class:`pkm_plant.planar_plant.PlanarNodeBody`): control vectors, joint values, modes."""

    check_every = 1

    def __init__(self, robot: RobotDescription, settings: itg.IntegratorSettings, x0, h: float):
        self.robot, self.n_act, self.tau_max = robot, 2, np.asarray(robot.tau_max)
        self.plant = Plant(robot, settings, x0=x0)
        Plant(robot, settings, x0=x0).step_hold((0.0, 0.0), h)   # load the kernels now

    @property
    def x(self) -> np.ndarray:
        return self.plant.x

    @property
    def events(self) -> list:
        return self.plant.events

    def modes(self, q=None) -> tuple[int, ...]:
        return modes_of(self.plant.x[:4] if q is None else q)

    def check(self, t: float) -> None:
        """Singularity crossings are the integrator's own events here."""

    def advance(self, t_end: float, control) -> None:
        self.plant.advance(t_end, control)

    def hold(self, tau) -> np.ndarray:
        return itg.make_control(tau=(tau[0], tau[1]), tau_max=self.robot.tau_max)

    def safe_stop(self, policy: str, last_tau, damping: float) -> np.ndarray:
        return safe_stop_control(policy, self.plant.x, last_tau, damping, self.robot.tau_max)

    def applied(self, control, t: float) -> np.ndarray:
        return np.asarray(itg.torques(t, self.plant.x, control)[:2])

    def joint_efforts(self, tau) -> tuple[float, ...]:
        return (tau[0], 0.0, tau[1], 0.0)

    def joints(self) -> np.ndarray:
        return self.plant.x

    def configuration(self) -> np.ndarray:
        """What the mechanism markers draw: q = [theta1, phi1, theta2, phi2]."""
        return self.plant.x[:4]

    def end_effector(self) -> np.ndarray:
        return self.plant.end_effector()

    def constraint_forces(self, tau) -> np.ndarray:
        return self.plant.constraint_forces(tau)


def body_of(robot, config: "PlantConfig"):
    """The loop's body of ``robot``: FiveBarBody or PlanarNodeBody."""
    if _planar(robot):
        from pkm_plant.planar_plant import PlanarNodeBody
        return PlanarNodeBody(robot, config.settings, config.x0, config.publish_every)
    return FiveBarBody(robot, config.settings, config.x0, config.h)


@dataclass(frozen=True)
class PlantConfig:
    """The plant node's settings, checked, from its parameter values (pkm_plant.plant_params)."""

    h: float                      # control period (s)
    mode: str                     # "lockstep" or "realtime"
    settings: itg.IntegratorSettings
    x0: np.ndarray                # initial state, at rest
    initial_position: tuple
    publish_every: int
    command_timeout: float
    on_timeout: str
    brake_damping: float
    lockstep_timeout: float
    recorder_timeout: float
    markers_every: int            # steps between mechanism markers (0: off)
    realtime_priority: int
    sensor: SensorSettings        # what joint_states reports of the state (pkm_plant.sensor)

    @classmethod
    def from_values(cls, robot, p: dict) -> PlantConfig:
        """ParameterError names the parameter and the bad value."""
        h = 1.0 / p["graph.control_rate"]
        try:
            settings = itg.IntegratorSettings(method=p["plant.integrator"], dt=p["plant.dt"])
            if _planar(robot) and settings.method == "adaptive":
                raise ValueError("integrator = 'adaptive': a planar robot's plant has the fixed-step methods "
                                 "(ode3, rk4, ode5)")
        except ValueError as exc:
            raise ParameterError(f"plant.integrator/plant.dt: {exc}") from None
        at = tuple(p["plant.initial_position"])
        try:
            x0 = _planar_rest(robot, at) if _planar(robot) else Plant.rest_state(robot, at)
            if not _planar(robot):
                check_configuration(robot, x0[:4], "the initial position")
        except ValueError as exc:
            raise ParameterError(f"plant.initial_position = {list(at)}: {exc}") from None
        rate = p["plant.markers_rate"]
        return cls(h, p["plant.mode"], settings, x0, at, p["plant.publish_every"], p["plant.command_timeout"],
                   p["plant.on_timeout"], p["plant.brake_damping"], p["plant.lockstep_timeout"],
                   p["plant.recorder_timeout"], max(1, round(1.0 / (rate * h))) if rate > 0 else 0,
                   p["plant.realtime_priority"], sensor_settings(p))

    def describe(self, robot) -> str:
        """The start-up line, with the non-ideal effects in force (friction, sensors)."""
        where = (f"the {robot.name} platform at rest at {self.initial_position}" if _planar(robot)
                 else f"E at rest at {self.initial_position}")
        parts = [f"{self.mode} at {1 / self.h:g} Hz, {where}, {self.settings.method} "
                 f"dt={self.settings.dt:g} s"]
        if _planar(robot) and robot.has_friction:
            parts.append(f"friction viscous {list(robot.friction_viscous)}, Coulomb "
                         f"{list(robot.friction_coulomb)} (per joint, N m (s/rad) or N (s/m))")
        elif robot.has_friction:
            parts.append(f"friction viscous {list(robot.friction_viscous)} N m s/rad, Coulomb "
                         f"{list(robot.friction_coulomb)} N m")
        if self.sensor.enabled:
            parts.append(f"sensor noise {self.sensor.position_noise_std:g} rad, resolution "
                         f"{self.sensor.encoder_resolution:g} rad, seed {self.sensor.seed}")
        return "; ".join(parts)


def _planar_rest(robot, at) -> np.ndarray:
    """[q, 0] of a planar robot at rest at ``at`` ((x, y) or (x, y, phi); phi of home if only x, y
    are given to a dof-3 robot), outside the description's singularity margins."""
    from pkm_plant.planar_model import PlanarModel
    m = PlanarModel(robot)
    pose = tuple(float(v) for v in at)
    if m.dof == 3 and len(pose) == 2:
        pose = pose + (float(robot.home[2]),)
    if len(pose) != m.dof:
        raise ValueError(f"expected x, y{', phi' if m.dof == 3 else ''} (m{', rad' if m.dof == 3 else ''})")
    x0 = m.rest_state(pose)
    ms = m.measures(x0[:m.n])
    if ms["A_sigma_ratio"] < robot.min_type2_ratio:
        raise ValueError(f"near a type-2 singularity: sigma ratio {ms['A_sigma_ratio']:.4g} < margin "
                         f"{robot.min_type2_ratio:g}")
    if ms["B_min_abs_normalised"] < robot.min_type1:
        raise ValueError(f"near a type-1 singularity: min |b_i| {ms['B_min_abs_normalised']:.4g} < margin "
                         f"{robot.min_type1:g}")
    return x0


class PlantLoop:
    """Steps the plant one control period at a time and keeps what plant/status reports."""

    def __init__(self, robot, config: PlantConfig, now: float = 0.0):
        self.robot, self.config, self.h = robot, config, config.h
        self.body = body_of(robot, config)
        self.plant = self.body.plant
        self.layout = layout_of(robot) if _planar(robot) else FIVE_BAR_LAYOUT
        self.lock = pr.Lockstep(config.lockstep_timeout, recorder_timeout=config.recorder_timeout)
        self.clock, self.latency = pr.TickClock(self.h), pr.LatencyLog()
        self.health = Health(self.body.modes(), config.command_timeout, modes_fn=self.body.modes)
        self.sensor = SensorModel(config.sensor, n_joints=self.layout.n)   # what joint_states reports
        n = self.body.n_act
        self.k, self.tau, self.fault, self.skipped = 0, np.zeros(n), None, 0
        self.tau_cmd, self.cmd_at, self.last_tick = np.zeros(n), None, None
        self.window = (now, 0)                       # (time, step) of the last status
        self._lines: list[tuple[int, str]] = []
        self._events: list[SingularityEvent] = []
        self._n_events, self._status_due = 0, False

    @property
    def realtime(self) -> bool:
        return self.config.mode == "realtime"

    def drain(self) -> tuple[list[tuple[int, str]], list[SingularityEvent], bool]:
        """(lines to log as (INFO/WARN/ERROR, text), new singularity events, status due) since
        the last call."""
        out = (self._lines, self._events, self._status_due)
        self._lines, self._events, self._status_due = [], [], False
        return out

    # ------------------------------------------------------------------ stepping
    def step(self, tau, control=None) -> bool:
        """One control period under torques tau (or a control vector: a safe stop); False when
        the plant has faulted (it is then halted for good)."""
        body = self.body
        c = body.hold(tau) if control is None else control
        try:
            body.advance((self.k + 1) * self.h, c)   # t_{k+1} = (k+1) h exactly, as the runner
        except PlantFault as exc:
            self.fault = str(exc)
            self._lines.append((ERROR, f"{exc} (step {self.k}); the plant is halted"))
            self._status_due = True
            return False
        self.k += 1
        if tau is None:                       # a safe stop: the torques it applies now
            tau = body.applied(c, self.k * self.h)
        self.tau = np.clip(tau, -body.tau_max, body.tau_max)
        if self.k % body.check_every:
            return True
        body.check(self.k * self.h)
        n = len(self.plant.x) // 2
        if self.health.state(self.plant.x[:n] if _planar(self.robot) else self.plant.x[:4], self.k * self.h,
                             self.plant.x[n:]):
            fault = self.health.mode_fault
            self._lines.append((ERROR, f"{fault}: the robot is not where the model thinks; goals are refused "
                                "until it is back (docs/faults.md)") if fault
                               else (INFO, "back in the configured assembly and working modes"))
            self._status_due = True
        for ev in body.events[self._n_events:]:
            self._lines.append((WARN, f"singularity crossing ({ev.kind}) at t = {ev.time:.6f} s, measure "
                                f"before {ev.value_before:.3g}"))
            self._events.append(ev)
        self._n_events = len(body.events)
        return True

    def reading(self) -> np.ndarray:
        """The joint state as the sensors report it at t_k (pkm_plant.sensor; the state itself
        when the sensors are ideal): [w, w_dot] of every joint of the layout."""
        return self.sensor.measure_state(self.k * self.h, self.body.joints())

    def joint_efforts(self) -> np.ndarray:
        """The efforts in force per joint of the layout (the actuated ones' slots)."""
        return np.asarray(self.body.joint_efforts(self.tau), float)

    def sent(self, now: float) -> None:
        """The state of step k has gone out."""
        self.latency.sent(self.k, now)
        self.lock.sent(self.k, now)

    def command(self, k: int, tau, now: float) -> None:
        """An effort_command stamped t_k: held for lockstep (:meth:`take`), in force in realtime."""
        self.latency.answered(k, self.k, now)
        if self.fault or self.realtime:
            self.tau_cmd, self.cmd_at = np.asarray(tau, float), now
        elif self.lock.answer(k, tau) == "resumed":
            self._lines.append((INFO, f"lockstep resumed at step {k}"))

    def take(self, now: float):
        """Lockstep: the torques of the next step if it may be taken now, else None."""
        if self.fault or self.realtime:
            return None
        return self.lock.take(now)

    def tick(self, now: float) -> bool:
        """One realtime timer tick: integrate the periods due (under the command in force, or
        the safe stop once it is older than the command timeout); True when a state is to go out."""
        cfg = self.config
        due = self.clock.due(now, self.k)
        fresh = self.cmd_at is not None and now - self.cmd_at <= cfg.command_timeout
        self.health.tick(0.0 if self.last_tick is None else now - self.last_tick, due, now)
        self.last_tick = now
        line = None if self.cmd_at is None else self.health.command(fresh, cfg.on_timeout, now - self.cmd_at)
        if line:
            self._lines.append((INFO if fresh else WARN, line))
            self._status_due = True
        if fresh and self.clock.closed(now):
            self.latency.latency = pr.Percentiles()
        self.skipped += max(due - 1, 0)            # states integrated but never published
        for _ in range(due):
            stop = None if fresh or self.cmd_at is None else self.body.safe_stop(
                cfg.on_timeout, self.tau_cmd, cfg.brake_damping)
            if not self.step(self.tau_cmd if stop is None else None, stop):
                return False
        return bool(due or self.k == 0)

    # ------------------------------------------------------------------ status
    def status(self, now: float, dropped: int = 0) -> tuple[int, str, dict]:
        """(level, text, values) of plant/status; starts a new statistics window."""
        (t_w, k_w), c = self.window, self.clock
        self.window = (now, self.k)
        lat, jit = self.latency.latency.summary_us(), c.jitter.summary_us()
        values = {"mode": self.config.mode, "step": self.k, "sim_time_s": self.k * self.h,
                  "rtf": (self.k - k_w) * self.h / max(now - t_w, 1e-9),
                  "lockstep_timeouts": self.lock.timeouts,
                  "recorders": len(self.lock.recorders.live()), "missed_periods": c.missed,
                  "states_skipped": self.skipped, "ticks": jit["n"],
                  "stats_since_s": None if c.stats_since is None else now - c.stats_since,
                  "latency_us_p50": lat["p50"], "latency_us_p99": lat["p99"], "jitter_us_p50": jit["p50"],
                  "jitter_us_p99": jit["p99"], "jitter_us_max": jit["max"],
                  "singularity_events": len(self.body.events), "dropped": dropped, "fault": self.fault or ""}
        if _planar(self.robot):              # the singularity measures at the last check
            values["singularity_measures"] = dict(self.body.last_measures)
        self.health.close_window(now)
        level, text, health = self.health.level(now)
        values.update(health)
        if self.fault:
            level, text = ERROR, f"stopped: {self.fault}"
        return level, text, values
