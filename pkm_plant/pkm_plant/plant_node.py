"""The plant node: the five-bar, stepped in lockstep with its peers or on a wall-clock timer.

lockstep: publish the state of step k (stamp t_k = k h), wait for the effort_command
stamped t_k, integrate one period, publish step k+1. A missing answer is waited for
``plant.lockstep_timeout`` s, then the state is re-published (and again), with a log line;
the loop resumes when a peer answers. realtime: a steady timer integrates each period with
the latest command held; torques go to zero after ``plant.command_timeout`` s without one.
"""

import os
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from pkm_msgs_py import convert as cv
from pkm_msgs_py import markers as mk
from pkm_msgs_py import topics as tp
from pkm_plant import integrators as itg
from pkm_plant.plant import Plant, PlantFault
from pkm_plant.singularity import check_configuration

STEADY = Clock(clock_type=ClockType.STEADY_TIME)


def parameters(robot):
    P = cv.ParamSpec
    return (P("graph.control_rate", 1000.0, "control rate of the graph (Hz)", (1.0, 1e4)),
            P("plant.mode", "lockstep", "stepping", choices=("lockstep", "realtime")),
            P("plant.initial_position", list(robot.home), "start point of E, at rest [x, y] (m)"),
            P("plant.integrator", "ode3", "integration method", choices=tuple(itg.METHODS)),
            P("plant.dt", 1e-4, "integrator step (s)", (1e-7, 0.05)),
            P("plant.lockstep_timeout", 1.0, "re-publish a state unanswered for this long (s)",
              (0.01, 60.0)),
            P("plant.command_timeout", 0.1, "realtime: zero the torques after this long without "
              "an effort_command (s)", (0.001, 60.0)),
            P("plant.publish_every", 10, "end_effector, constraint_forces, /clock every N steps",
              (1, 10000)),
            P("plant.realtime_priority", 0, "realtime: SCHED_FIFO priority of the process (0: normal "
              "scheduling)", (0, 99)),
            P("plant.markers_rate", 30.0, "mechanism markers on 'markers' (Hz of sim time, 0: off)",
              (0.0, 1000.0)))


class PlantNode(Node):
    def __init__(self, **kwargs):
        super().__init__("plant", **kwargs)
        self.robot = cv.robot_from_parameters(cv.declare_parameters(self, cv.ROBOT_PARAMS))
        p = cv.declare_parameters(self, parameters(self.robot))
        self.h, self.mode = 1.0 / p["graph.control_rate"], p["plant.mode"]
        self.every = p["plant.publish_every"]
        self.timeout, self.cmd_timeout = p["plant.lockstep_timeout"], p["plant.command_timeout"]
        try:
            settings = itg.IntegratorSettings(method=p["plant.integrator"], dt=p["plant.dt"])
        except ValueError as exc:
            raise cv.ParameterError(f"plant.integrator/plant.dt: {exc}") from None
        try:
            x0 = Plant.rest_state(self.robot, p["plant.initial_position"])
            check_configuration(self.robot, x0[:4], "the initial position")
        except ValueError as exc:
            raise cv.ParameterError(f"plant.initial_position = {list(p['plant.initial_position'])}: "
                                    f"{exc}") from None
        self.plant = Plant(self.robot, settings, x0=x0)
        Plant(self.robot, settings, x0=x0).step_hold((0.0, 0.0), self.h)   # load the compiled kernels now
        self.k, self.tau, self.fault, self.started = 0, np.zeros(2), None, False
        self.tau_cmd, self.cmd_at, self.zeroed = np.zeros(2), None, True
        self.sent_at, self.last_sent, self.waits, self.waiting = np.zeros(256), 0.0, 0, False
        self.latency, self.jitter = cv.Percentiles(), cv.Percentiles()
        self.missed, self.t0, self.msg, self.stats_at = 0, None, None, None
        self.n_events, self.window, self.drop_log = 0, (time.monotonic(), 0), cv.DropLog(self.get_logger())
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
                self.set_priority(p["plant.realtime_priority"])
        else:
            self.timers_.append(self.create_timer(min(0.02, self.timeout / 4), self.watchdog, clock=STEADY))
        at = tuple(p["plant.initial_position"])
        self.get_logger().info(f"{self.mode} at {1 / self.h:g} Hz, E at rest at {at},"
                               f" {settings.method} dt={settings.dt:g} s")

    def set_priority(self, prio):
        """SCHED_FIFO for every thread of this process (those made later inherit it)."""
        try:
            for tid in os.listdir("/proc/self/task"):
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(prio))
            self.get_logger().info(f"realtime scheduling: SCHED_FIFO priority {prio}")
        except (OSError, AttributeError) as exc:
            self.get_logger().warn(f"plant.realtime_priority = {prio}: not permitted here ({exc}); "
                                   "normal scheduling")

    # ------------------------------------------------------------------ stepping
    def step(self, tau) -> bool:
        c = itg.make_control(tau=(tau[0], tau[1]), tau_max=self.robot.tau_max)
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
        self.tau = np.clip(tau, -np.asarray(self.robot.tau_max), self.robot.tau_max)
        for ev in self.plant.events[self.n_events:]:
            self.get_logger().warn(f"singularity crossing ({ev.kind}) at t = {ev.time:.6f} s, "
                                   f"measure before {ev.value_before:.3g}")
            self.pub_event.publish(cv.status_msg("plant/singularity", cv.WARN, ev.kind, ev.to_dict()))
        self.n_events = len(self.plant.events)
        return True

    def publish_state(self):
        stamp, now = cv.step_stamp(self.k, self.h), time.monotonic()
        self.msg = cv.joint_state_msg(stamp, self.plant.x, (self.tau[0], 0.0, self.tau[1], 0.0), self.msg)
        self.pub_state.publish(self.msg)
        self.sent_at[self.k % 256], self.last_sent, self.started = now, now, True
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
            self.drop_log(f"dropped a message: {exc}")
            return
        now = time.monotonic()
        if 0 <= self.k - k < 256:
            self.latency.add(now - self.sent_at[k % 256])
        if self.fault or self.mode == "realtime":
            self.tau_cmd, self.cmd_at = tau, now
        elif k == self.k:
            if self.waiting:
                self.get_logger().info(f"lockstep resumed at step {k}")
                self.waiting = False
            if self.step(tau):
                self.publish_state()

    def watchdog(self):
        if self.fault:
            return
        if not self.started:
            if self.pub_state.get_subscription_count() and self.count_publishers(tp.EFFORT_COMMAND):
                self.started = True
                self.get_logger().info("lockstep: peers found, publishing step 0")
                self.publish_state()
        elif time.monotonic() - self.last_sent > self.timeout:
            self.waits += 1
            self.waiting = True
            self.get_logger().warn(f"lockstep: no effort_command for step {self.k} (t = "
                                   f"{self.k * self.h:.4f} s) after {self.timeout:g} s; re-publishing the "
                                   "state")
            self.publish_state()

    def tick(self):
        now = time.monotonic()
        if self.t0 is None:
            self.t0, self.k0 = now, self.k
        else:
            self.jitter.add(abs(now - self.last_tick - self.h))
        self.last_tick = now
        due = self.k0 + round((now - self.t0) / self.h) - self.k     # periods due, to the nearest
        if due > 10:                       # far behind: let simulated time slip, do not spiral
            self.t0 += (due - 10) * self.h
            self.missed, due = self.missed + due - 10, 10
        self.missed += max(due - 1, 0)
        fresh = self.cmd_at is not None and now - self.cmd_at <= self.cmd_timeout
        if fresh and self.zeroed:
            self.get_logger().info("effort_command received: applying it")
        elif not fresh and not self.zeroed:
            self.get_logger().warn(f"no effort_command for {self.cmd_timeout:g} s: torques zeroed")
        self.zeroed = not fresh
        if fresh and self.stats_at is None:         # timing statistics from 1 s after the loop closed
            self.stats_at = now + 1.0
        elif self.stats_at is not None and 0 < self.stats_at <= now:
            self.jitter, self.latency = cv.Percentiles(), cv.Percentiles()
            self.missed, self.stats_at = 0, -now                      # < 0: reset at -stats_at
        tau = self.tau_cmd if fresh else np.zeros(2)
        for _ in range(due):
            if not self.step(tau):
                return
        if due or self.k == 0:
            self.publish_state()

    # ------------------------------------------------------------------ status
    def publish_diagnostics(self):
        self.drop_log.flush()
        now, (t_w, k_w) = time.monotonic(), self.window
        self.window = (now, self.k)
        lat, jit = self.latency.summary_us(), self.jitter.summary_us()
        values = {"mode": self.mode, "step": self.k, "sim_time_s": self.k * self.h,
                  "rtf": (self.k - k_w) * self.h / max(now - t_w, 1e-9), "lockstep_timeouts": self.waits,
                  "missed_periods": self.missed, "ticks": jit["n"],
                  "stats_since_s": now + self.stats_at if (self.stats_at or 0) < 0 else None,
                  "latency_us_p50": lat["p50"], "latency_us_p99": lat["p99"],
                  "jitter_us_p50": jit["p50"], "jitter_us_p99": jit["p99"], "jitter_us_max": jit["max"],
                  "singularity_events": len(self.plant.events), "dropped": self.drop_log.total,
                  "fault": self.fault or ""}
        level, text = (cv.ERROR, f"stopped: {self.fault}") if self.fault else (cv.OK, "running")
        st = cv.status_msg(self.get_fully_qualified_name(), level, text, values, "pkm_plant")
        self.pub_status.publish(st)
        self.pub_diag.publish(cv.diagnostics(self.get_clock().now().to_msg(), st))


def main(args=None):
    return tp.run_node(PlantNode, "plant", args)


if __name__ == "__main__":
    sys.exit(main())
