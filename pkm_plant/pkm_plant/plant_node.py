"""The plant node: the five-bar, stepped in lockstep with its peers or on a wall-clock timer.

A shell: the protocol decisions are :class:`pkm_msgs_py.protocol.Lockstep` (pairing,
watchdog, recorders' window) and :class:`~pkm_msgs_py.protocol.TickClock` (realtime periods,
jitter, missed periods); the physics is :class:`pkm_plant.plant.Plant`. docs/graph.md has
the protocol.
"""

import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from pkm_msgs_py import convert as cv
from pkm_msgs_py import markers as mk
from pkm_msgs_py import protocol as pr
from pkm_msgs_py import topics as tp
from pkm_plant import integrators as itg
from pkm_plant.health import Health, modes_of, safe_stop_control
from pkm_plant.plant_params import parameters, sensor_settings
from pkm_plant.plant import Plant, PlantFault
from pkm_plant.sensor import SensorModel
from pkm_plant.singularity import check_configuration

STEADY = Clock(clock_type=ClockType.STEADY_TIME)


class PlantNode(Node):
    """The five-bar plant: publishes joint_states (and E, λ, /clock, markers), integrates one
    control period per effort_command (lockstep) or per timer period (realtime)."""

    def __init__(self, **kwargs):
        super().__init__("plant", **kwargs)
        self.robot = cv.robot_from_parameters(cv.declare_parameters(self, cv.ROBOT_PARAMS))
        p = cv.declare_parameters(self, parameters(self.robot))
        self.h, self.mode = 1.0 / p["graph.control_rate"], p["plant.mode"]
        self.every, self.cmd_timeout = p["plant.publish_every"], p["plant.command_timeout"]
        try:
            settings = itg.IntegratorSettings(method=p["plant.integrator"], dt=p["plant.dt"])
        except ValueError as exc:
            raise cv.ParameterError(f"plant.integrator/plant.dt: {exc}") from None
        try:
            x0 = Plant.rest_state(self.robot, p["plant.initial_position"])
            check_configuration(self.robot, x0[:4], "the initial position")
        except ValueError as exc:
            at = list(p["plant.initial_position"])
            raise cv.ParameterError(f"plant.initial_position = {at}: {exc}") from None
        self.plant = Plant(self.robot, settings, x0=x0)
        self.sensor = SensorModel(sensor_settings(p))       # what joint_states reports of the state
        Plant(self.robot, settings, x0=x0).step_hold((0.0, 0.0), self.h)   # load the compiled kernels now
        self.lock = pr.Lockstep(p["plant.lockstep_timeout"], recorder_timeout=p["plant.recorder_timeout"])
        self.clock, self.latency = pr.TickClock(self.h), pr.LatencyLog()
        self.k, self.tau, self.fault, self.msg, self.n_events, self.skipped = 0, np.zeros(2), None, None, 0, 0
        self.tau_cmd, self.cmd_at, self.last_tick = np.zeros(2), None, None
        self.on_timeout, self.brake = p["plant.on_timeout"], p["plant.brake_damping"]
        self.health = Health(modes_of(x0[:4]), self.cmd_timeout)
        self.window, self.drop_log = (time.monotonic(), 0), cv.DropLog(self.get_logger())
        pub = self.create_publisher
        self.pub_state = pub(JointState, tp.JOINT_STATES, tp.STREAM_QOS)
        self.pub_ee = pub(PointStamped, tp.END_EFFECTOR, tp.STREAM_QOS)
        self.pub_lam = pub(Vector3Stamped, tp.CONSTRAINT_FORCES, tp.STREAM_QOS)
        self.pub_clock = pub(ClockMsg, tp.CLOCK, tp.STREAM_QOS)
        self.pub_event = pub(DiagnosticStatus, tp.SINGULARITY, tp.EVENTS_QOS)
        self.pub_status = pub(DiagnosticStatus, tp.PLANT_STATUS, tp.LATCHED_QOS)
        self.pub_diag = pub(DiagnosticArray, tp.DIAGNOSTICS, tp.EVENTS_QOS)
        self.pub_markers = pub(MarkerArray, mk.MARKERS, mk.MARKERS_QOS)
        rate = p["plant.markers_rate"]
        self.markers_every = max(1, round(1.0 / (rate * self.h))) if rate > 0 else 0
        self.create_subscription(JointState, tp.EFFORT_COMMAND, self.on_effort, tp.STREAM_QOS)
        self.timers_ = [self.create_timer(1.0, self.publish_diagnostics, clock=STEADY)]
        if self.mode == "realtime":
            self.timers_.append(self.create_timer(self.h, self.tick, clock=STEADY))
            if p["plant.realtime_priority"]:
                tp.set_realtime_priority(p["plant.realtime_priority"], self.get_logger())
        else:
            self.create_subscription(KeyValue, tp.RECORDER_ACK, self.on_ack, tp.ACK_QOS)
            self.timers_.append(self.create_timer(0.02, self.watchdog, clock=STEADY))
        at = tuple(p["plant.initial_position"])
        self.get_logger().info(f"{self.mode} at {1 / self.h:g} Hz, E at rest at {at}, {settings.method} "
                               f"dt={settings.dt:g} s" + _effects(self.robot, self.sensor.settings))

    def step(self, tau, c=None) -> bool:
        c = itg.make_control(tau=(tau[0], tau[1]), tau_max=self.robot.tau_max) if c is None else c
        try:
            self.plant.advance((self.k + 1) * self.h, c)   # t_{k+1} = (k+1) h exactly, as the runner
        except PlantFault as exc:
            self.fault = str(exc)
            self.get_logger().error(f"{exc} (step {self.k}); the plant is halted")
            for t in self.timers_[1:]:
                t.cancel()
            self.publish_diagnostics()
            return False
        self.k += 1
        if tau is None:                       # a safe stop: the torques it applies now
            tau = np.asarray(itg.torques(self.k * self.h, self.plant.x, c)[:2])
        self.tau = np.clip(tau, -np.asarray(self.robot.tau_max), self.robot.tau_max)
        if self.health.state(self.plant.x[:4], self.k * self.h, self.plant.x[4:]):
            if self.health.mode_fault:
                self.get_logger().error(f"{self.health.mode_fault}: the robot is not where the model "
                                        "thinks; goals are refused until it is back (docs/faults.md)")
            else:
                self.get_logger().info("back in the configured assembly and working modes")
            self.publish_diagnostics()
        for ev in self.plant.events[self.n_events:]:
            self.get_logger().warn(f"singularity crossing ({ev.kind}) at t = {ev.time:.6f} s, "
                                   f"measure before {ev.value_before:.3g}")
            self.pub_event.publish(cv.status_msg("plant/singularity", cv.WARN, ev.kind, ev.to_dict()))
        self.n_events = len(self.plant.events)
        return True

    def publish_state(self):
        stamp, now = cv.step_stamp(self.k, self.h), time.monotonic()
        seen = self.sensor.measure_state(self.k * self.h, self.plant.x)
        self.msg = cv.joint_state_msg(stamp, seen, (self.tau[0], 0.0, self.tau[1], 0.0), self.msg)
        self.pub_state.publish(self.msg)
        self.latency.sent(self.k, now)
        self.lock.sent(self.k, now)
        if self.k % self.every == 0:
            self.pub_ee.publish(cv.point_msg(stamp, self.plant.end_effector()))
            self.pub_lam.publish(cv.vector_msg(stamp, self.plant.constraint_forces(self.tau)))
            self.pub_clock.publish(ClockMsg(clock=stamp))
        markers_due = self.markers_every and self.k % self.markers_every == 0
        if markers_due and self.pub_markers.get_subscription_count():
            self.pub_markers.publish(mk.mechanism_markers(self.robot, self.plant.x[:4], stamp))

    def on_effort(self, msg):
        try:
            k, tau = cv.step_index(msg.header.stamp, self.h), cv.effort_from_msg(msg)
        except cv.MessageError as exc:
            return self.drop_log(f"dropped a message: {exc}")
        now = time.monotonic()
        self.latency.answered(k, self.k, now)
        if self.fault or self.mode == "realtime":
            self.tau_cmd, self.cmd_at = tau, now
        elif self.lock.answer(k, tau) == "resumed":
            self.get_logger().info(f"lockstep resumed at step {k}")
        self.advance()

    def on_ack(self, msg):
        """A recorder's acknowledgement (pkm_msgs_py.topics.RECORDER_ACK)."""
        try:
            name, ack = msg.key, tp.parse_ack(msg.value, self.h)
        except ValueError as exc:
            return self.drop_log(f"dropped a message: {tp.RECORDER_ACK}: {exc}")
        if ack is None:
            self.lock.recorders.leave(name)
        elif self.lock.recorders.ack(name, ack[0], ack[1], time.monotonic()):
            self.get_logger().info(f"recorder {name} caught up: waiting for it again")
        self.advance()

    def advance(self):
        """Step while the held answer may be applied (the recorders' window allows it)."""
        while not self.fault and self.mode == "lockstep" and (tau := self.lock.take(time.monotonic())):
            if not self.step(np.asarray(tau)):
                return
            self.publish_state()
        for name in self.lock.dropped:
            self.get_logger().warn(f"recorder {name} has not acknowledged for "
                                   f"{self.lock.recorders.timeout:g} s: stepping on without it")

    def watchdog(self):
        if self.fault:
            return
        peers = bool(self.pub_state.get_subscription_count() and self.count_publishers(tp.EFFORT_COMMAND))
        action = self.lock.poll(time.monotonic(), peers)
        if action == "start":
            self.get_logger().info("lockstep: peers found, publishing step 0 (again until it is answered)")
        elif action == "republish":
            self.get_logger().warn(f"lockstep: no effort_command for step {self.k} (t = {self.k * self.h:.4f}"
                                   f" s) after {self.lock.timeout:g} s; re-publishing the state")
        if action:
            self.publish_state()
        self.advance()

    def tick(self):
        now = time.monotonic()
        due = self.clock.due(now, self.k)
        fresh = self.cmd_at is not None and now - self.cmd_at <= self.cmd_timeout
        self.health.tick(0.0 if self.last_tick is None else now - self.last_tick, due, now)
        self.last_tick = now
        line = self.health.command(fresh, self.on_timeout, now - self.cmd_at) if self.cmd_at else None
        if line:
            if fresh:
                self.get_logger().info(line)
            else:
                self.get_logger().warn(line)
            self.publish_diagnostics()
        if fresh and self.clock.closed(now):
            self.latency.latency = pr.Percentiles()
        self.skipped += max(due - 1, 0)            # states integrated but never published
        for _ in range(due):
            stop = None if fresh or self.cmd_at is None else \
                safe_stop_control(self.on_timeout, self.plant.x, self.tau_cmd, self.brake, self.robot.tau_max)
            if not self.step(self.tau_cmd if stop is None else None, stop):
                return
        if due or self.k == 0:
            self.publish_state()

    def publish_diagnostics(self):
        self.drop_log.flush()
        now, (t_w, k_w), c = time.monotonic(), self.window, self.clock
        self.window = (now, self.k)
        lat, jit = self.latency.latency.summary_us(), c.jitter.summary_us()
        values = {"mode": self.mode, "step": self.k, "sim_time_s": self.k * self.h,
                  "rtf": (self.k - k_w) * self.h / max(now - t_w, 1e-9),
                  "lockstep_timeouts": self.lock.timeouts,
                  "recorders": len(self.lock.recorders.live()), "missed_periods": c.missed,
                  "states_skipped": self.skipped, "ticks": jit["n"],
                  "stats_since_s": None if c.stats_since is None else now - c.stats_since,
                  "latency_us_p50": lat["p50"], "latency_us_p99": lat["p99"], "jitter_us_p50": jit["p50"],
                  "jitter_us_p99": jit["p99"], "jitter_us_max": jit["max"],
                  "singularity_events": len(self.plant.events), "dropped": self.drop_log.total,
                  "fault": self.fault or ""}
        self.health.close_window(now)
        level, text, health = self.health.level(now)
        values.update(health)
        if self.fault:
            level, text = cv.ERROR, f"stopped: {self.fault}"
        st = cv.status_msg(self.get_fully_qualified_name(), level, text, values, "pkm_plant")
        self.pub_status.publish(st)
        self.pub_diag.publish(cv.diagnostics(self.get_clock().now().to_msg(), st))


def _effects(robot, sensor) -> str:
    """The non-ideal effects in force, for the start-up line ('' for the ideal plant)."""
    parts = []
    if robot.has_friction:
        parts.append(f"friction viscous {list(robot.friction_viscous)} N m s/rad, Coulomb "
                     f"{list(robot.friction_coulomb)} N m")
    if sensor.enabled:
        parts.append(f"sensor noise {sensor.position_noise_std:g} rad, resolution "
                     f"{sensor.encoder_resolution:g} rad, seed {sensor.seed}")
    return "".join(f"; {p}" for p in parts)


def main(args=None):
    return tp.run_node(PlantNode, "plant", args)


if __name__ == "__main__":
    sys.exit(main())
