"""The plant node's loop without ROS: its settings, stepping, the realtime tick and its status.

:class:`PlantLoop` owns the :class:`~pkm_plant.plant.Plant`, the step counter k (t_k = k h,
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
from pkm_plant import integrators as itg
from pkm_plant.health import ERROR, INFO, WARN, Health, modes_of, safe_stop_control
from pkm_plant.plant import Plant, PlantFault, SingularityEvent
from pkm_plant.plant_params import sensor_settings
from pkm_plant.sensor import SensorModel, SensorSettings
from pkm_plant.singularity import check_configuration

__all__ = ["PlantConfig", "PlantLoop"]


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
    def from_values(cls, robot: RobotDescription, p: dict) -> PlantConfig:
        """ParameterError names the parameter and the bad value."""
        h = 1.0 / p["graph.control_rate"]
        try:
            settings = itg.IntegratorSettings(method=p["plant.integrator"], dt=p["plant.dt"])
        except ValueError as exc:
            raise ParameterError(f"plant.integrator/plant.dt: {exc}") from None
        at = tuple(p["plant.initial_position"])
        try:
            x0 = Plant.rest_state(robot, at)
            check_configuration(robot, x0[:4], "the initial position")
        except ValueError as exc:
            raise ParameterError(f"plant.initial_position = {list(at)}: {exc}") from None
        rate = p["plant.markers_rate"]
        return cls(h, p["plant.mode"], settings, x0, at, p["plant.publish_every"], p["plant.command_timeout"],
                   p["plant.on_timeout"], p["plant.brake_damping"], p["plant.lockstep_timeout"],
                   p["plant.recorder_timeout"], max(1, round(1.0 / (rate * h))) if rate > 0 else 0,
                   p["plant.realtime_priority"], sensor_settings(p))

    def describe(self, robot: RobotDescription) -> str:
        """The start-up line, with the non-ideal effects in force (friction, sensors)."""
        parts = [f"{self.mode} at {1 / self.h:g} Hz, E at rest at {self.initial_position}, "
                 f"{self.settings.method} dt={self.settings.dt:g} s"]
        if robot.has_friction:
            parts.append(f"friction viscous {list(robot.friction_viscous)} N m s/rad, Coulomb "
                         f"{list(robot.friction_coulomb)} N m")
        if self.sensor.enabled:
            parts.append(f"sensor noise {self.sensor.position_noise_std:g} rad, resolution "
                         f"{self.sensor.encoder_resolution:g} rad, seed {self.sensor.seed}")
        return "; ".join(parts)


class PlantLoop:
    """Steps the plant one control period at a time and keeps what plant/status reports."""

    def __init__(self, robot: RobotDescription, config: PlantConfig, now: float = 0.0):
        self.robot, self.config, self.h = robot, config, config.h
        self.plant = Plant(robot, config.settings, x0=config.x0)
        Plant(robot, config.settings, x0=config.x0).step_hold((0.0, 0.0), self.h)   # load the kernels now
        self.lock = pr.Lockstep(config.lockstep_timeout, recorder_timeout=config.recorder_timeout)
        self.clock, self.latency = pr.TickClock(self.h), pr.LatencyLog()
        self.health = Health(modes_of(config.x0[:4]), config.command_timeout)
        self.sensor = SensorModel(config.sensor)   # what joint_states reports of the state
        self.k, self.tau, self.fault, self.skipped = 0, np.zeros(2), None, 0
        self.tau_cmd, self.cmd_at, self.last_tick = np.zeros(2), None, None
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
        c = itg.make_control(tau=(tau[0], tau[1]), tau_max=self.robot.tau_max) if control is None else control
        try:
            self.plant.advance((self.k + 1) * self.h, c)   # t_{k+1} = (k+1) h exactly, as the runner
        except PlantFault as exc:
            self.fault = str(exc)
            self._lines.append((ERROR, f"{exc} (step {self.k}); the plant is halted"))
            self._status_due = True
            return False
        self.k += 1
        if tau is None:                       # a safe stop: the torques it applies now
            tau = np.asarray(itg.torques(self.k * self.h, self.plant.x, c)[:2])
        self.tau = np.clip(tau, -np.asarray(self.robot.tau_max), self.robot.tau_max)
        if self.health.state(self.plant.x[:4], self.k * self.h, self.plant.x[4:]):
            fault = self.health.mode_fault
            self._lines.append((ERROR, f"{fault}: the robot is not where the model thinks; goals are refused "
                                "until it is back (docs/faults.md)") if fault
                               else (INFO, "back in the configured assembly and working modes"))
            self._status_due = True
        for ev in self.plant.events[self._n_events:]:
            self._lines.append((WARN, f"singularity crossing ({ev.kind}) at t = {ev.time:.6f} s, measure "
                                f"before {ev.value_before:.3g}"))
            self._events.append(ev)
        self._n_events = len(self.plant.events)
        return True

    def reading(self) -> np.ndarray:
        """The joint state as the sensors report it at t_k (pkm_plant.sensor; the state itself
        when the sensors are ideal)."""
        return self.sensor.measure_state(self.k * self.h, self.plant.x)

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
            stop = None if fresh or self.cmd_at is None else safe_stop_control(
                cfg.on_timeout, self.plant.x, self.tau_cmd, cfg.brake_damping, self.robot.tau_max)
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
                  "singularity_events": len(self.plant.events), "dropped": dropped, "fault": self.fault or ""}
        self.health.close_window(now)
        level, text, health = self.health.level(now)
        values.update(health)
        if self.fault:
            level, text = ERROR, f"stopped: {self.fault}"
        return level, text, values
