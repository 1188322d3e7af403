"""The plant node: the params file's robot (the five-bar or a planar one), in lockstep or realtime.

A shell around :class:`pkm_plant.plant_loop.PlantLoop` (ROS-free, unit tested: stepping, the
realtime tick and safe stop, the status figures, the lockstep protocol's plant side through
:class:`pkm_msgs_py.protocol.Lockstep`). docs/graph.md has the protocol.
"""

import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray

from pkm_msgs_py import convert as cv
from pkm_msgs_py import markers as mk
from pkm_msgs_py import topics as tp
from pkm_plant.plant_loop import PlantConfig, PlantLoop
from pkm_plant.plant_params import parameters

STEADY = Clock(clock_type=ClockType.STEADY_TIME)


class PlantNode(Node):
    """The plant: publishes joint_states (and E, λ, /clock, markers; a planar robot's platform_pose),
    integrates one control period per effort_command (lockstep) or per timer period (realtime)."""

    def __init__(self, **kwargs):
        super().__init__("plant", **kwargs)
        robot = self.robot = cv.declare_robot(self)
        self.planar = getattr(robot, "kind", "five_bar") == "planar"
        self.cfg = cfg = PlantConfig.from_values(robot, cv.declare_parameters(self, parameters(robot)))
        self.loop, self.msg = PlantLoop(robot, cfg, time.monotonic()), None
        pub, self.drop_log = self.create_publisher, cv.DropLog(self.get_logger())
        self.pub_state = pub(JointState, tp.JOINT_STATES, tp.STREAM_QOS)
        self.pub_ee = pub(PointStamped, tp.END_EFFECTOR, tp.STREAM_QOS)
        self.pub_pose = pub(PoseStamped, tp.PLATFORM_POSE, tp.STREAM_QOS) if self.planar else None
        self.pub_lam = pub(*((Float64MultiArray, tp.CONSTRAINT_MULTIPLIERS) if self.planar else
                             (Vector3Stamped, tp.CONSTRAINT_FORCES)), tp.STREAM_QOS)
        self.pub_clock = pub(ClockMsg, tp.CLOCK, tp.STREAM_QOS)
        self.pub_event = pub(DiagnosticStatus, tp.SINGULARITY, tp.EVENTS_QOS)
        self.pub_status = pub(DiagnosticStatus, tp.PLANT_STATUS, tp.LATCHED_QOS)
        self.pub_diag = pub(DiagnosticArray, tp.DIAGNOSTICS, tp.EVENTS_QOS)
        self.pub_markers = pub(MarkerArray, mk.MARKERS, mk.MARKERS_QOS)
        self.create_subscription(JointState, tp.EFFORT_COMMAND, self.on_effort, tp.STREAM_QOS)
        self.timers_ = [self.create_timer(1.0, self.publish_diagnostics, clock=STEADY)]
        if self.loop.realtime:
            self.timers_.append(self.create_timer(cfg.h, self.tick, clock=STEADY))
            if cfg.realtime_priority:
                tp.set_realtime_priority(cfg.realtime_priority, self.get_logger())
        else:
            self.create_subscription(KeyValue, tp.RECORDER_ACK, self.on_ack, tp.ACK_QOS)
            self.timers_.append(self.create_timer(0.02, self.watchdog, clock=STEADY))
        self.get_logger().info(cfg.describe(robot))

    def publish_state(self):
        loop = self.loop
        k, tau, stamp = loop.k, loop.tau, cv.step_stamp(loop.k, self.cfg.h)
        self.msg = cv.joint_state_msg(stamp, loop.reading(), loop.joint_efforts(), self.msg, loop.layout)
        self.pub_state.publish(self.msg)
        loop.sent(time.monotonic())
        if k % self.cfg.publish_every == 0:
            body, lam = loop.body, loop.body.constraint_forces(tau)
            self.pub_ee.publish(cv.point_msg(stamp, body.end_effector()))
            if self.planar:
                self.pub_pose.publish(cv.pose_msg(stamp, body.pose()))
            self.pub_lam.publish(cv.array_msg(lam) if self.planar else cv.vector_msg(stamp, lam))
            self.pub_clock.publish(ClockMsg(clock=stamp))
        if (every := self.cfg.markers_every) and k % every == 0 and self.pub_markers.get_subscription_count():
            draw = mk.planar_mechanism_markers if self.planar else mk.mechanism_markers
            self.pub_markers.publish(draw(self.robot, loop.body.configuration(), stamp))

    def flush(self):
        """Log the loop's lines, publish its singularity events and, when due, the status."""
        lines, events, status_due = self.loop.drain()
        for level, text in lines:
            cv.log_at(self.get_logger(), level, text)
        for ev in events:
            self.pub_event.publish(cv.status_msg("plant/singularity", cv.WARN, ev.kind, ev.to_dict()))
        for t in self.timers_[1:] if self.loop.fault else ():
            t.cancel()
        if status_due:
            self.publish_diagnostics()

    def on_effort(self, msg):
        try:
            k, tau = cv.step_index(msg.header.stamp, self.cfg.h), cv.effort_from_msg(msg, self.loop.layout)
        except cv.MessageError as exc:
            return self.drop_log(f"dropped a message: {exc}")
        self.loop.command(k, tau, time.monotonic())
        self.advance()

    def on_ack(self, msg):                     # a recorder's acknowledgement (tp.RECORDER_ACK)
        try:
            name, ack = msg.key, tp.parse_ack(msg.value, self.cfg.h)
        except ValueError as exc:
            return self.drop_log(f"dropped a message: {tp.RECORDER_ACK}: {exc}")
        recorders = self.loop.lock.recorders
        if ack is None:
            recorders.leave(name)
        elif recorders.ack(name, ack[0], ack[1], time.monotonic()):
            self.get_logger().info(f"recorder {name} caught up: waiting for it again")
        self.advance()

    def advance(self):
        """Lockstep: step while the held answer may be applied (the recorders' window allows it)."""
        while (tau := self.loop.take(time.monotonic())) and self.loop.step(tau):
            self.publish_state()
        for name in self.loop.lock.dropped:
            self.get_logger().warn(f"recorder {name} has not acknowledged for "
                                   f"{self.loop.lock.recorders.timeout:g} s: stepping on without it")
        self.flush()

    def watchdog(self):
        lock, k = self.loop.lock, self.loop.k
        peers = bool(self.pub_state.get_subscription_count() and self.count_publishers(tp.EFFORT_COMMAND))
        action = None if self.loop.fault else lock.poll(time.monotonic(), peers)
        if action == "start":
            self.get_logger().info("lockstep: peers found, publishing step 0 (again until it is answered)")
        elif action == "republish":
            self.get_logger().warn(f"lockstep: no effort_command for step {k} (t = {k * self.cfg.h:.4f} s) "
                                   f"after {lock.timeout:g} s; re-publishing the state")
        if action:
            self.publish_state()
        self.advance()

    def tick(self):
        if self.loop.tick(time.monotonic()):
            self.publish_state()
        self.flush()

    def publish_diagnostics(self):
        self.drop_log.flush()
        level, text, values = self.loop.status(time.monotonic(), self.drop_log.total)
        st = cv.status_msg(self.get_fully_qualified_name(), level, text, values, "pkm_plant")
        self.pub_status.publish(st)
        self.pub_diag.publish(cv.diagnostics(self.get_clock().now().to_msg(), st))


def main(args=None):
    return tp.run_node(PlantNode, "plant", args)


if __name__ == "__main__":
    sys.exit(main())
