"""The shaper node: goals in, the shaped reference out, one answer per joint state.

A thin rclpy shell around :class:`pkm_shaper.shaper_core.ShaperCore` (ROS-free, unit
tested): goal messages become core goals and every answer goes out on goal/status
(``accepted``/``rejected``, ``started``, ``designed``, ``done``); each joint_states message
k is answered with the reference for t_k = k h, stamped like it. The model-based design
(``refined``, the default) runs on a worker thread of this node while it answers on.
"""

import sys
import time
from concurrent.futures import ThreadPoolExecutor

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from pkm_msgs_py import convert as cv
from pkm_msgs_py import topics as tp
from pkm_shaper.planning import GoalRejected
from pkm_shaper.shaper_core import SETTINGS, ShaperCore, describe
from pkm_shaper.shaper_params import parameters

STEADY = Clock(clock_type=ClockType.STEADY_TIME)


class ShaperNode(Node):
    """Subscribes goal and joint_states; publishes reference, goal/status, shaper/status and
    /diagnostics. Parameters: graph.control_rate, plant.mode and the shaper.* of
    :func:`parameters` (family, modes, design, profile, v_tol and the design budget can be
    set at run time and apply from the next goal)."""

    def __init__(self, **kwargs):
        super().__init__("shaper", **kwargs)
        robot = cv.robot_from_parameters(cv.declare_parameters(self, cv.ROBOT_PARAMS))
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="design")
        self.core = ShaperCore(robot, cv.declare_parameters(self, parameters(robot)), submit=self.submit)
        self.core.warm_up()
        self.cache, self.k, self.candidate = None, -1, None
        self.reject_log, self.drop_log = cv.DropLog(self.get_logger()), cv.DropLog(self.get_logger())
        self.pub_ref = self.create_publisher(JointState, tp.REFERENCE, tp.STREAM_QOS)
        self.pub_goal = self.create_publisher(DiagnosticStatus, tp.GOAL_STATUS, tp.EVENTS_QOS)
        self.pub_status = self.create_publisher(DiagnosticStatus, tp.SHAPER_STATUS, tp.LATCHED_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, tp.DIAGNOSTICS, tp.EVENTS_QOS)
        self.create_subscription(JointState, tp.JOINT_STATES, self.on_state, tp.STREAM_QOS)
        # goals: transient-local (a goal published once reaches a shaper that matched late) and
        # volatile (RViz, Foxglove, default QoS), keep all; a goal both deliver counts once
        for qos in tp.GOAL_READER_QOS:
            self.create_subscription(PointStamped, tp.GOAL, self.on_goal, qos)
        self.add_on_set_parameters_callback(self.check_settings)
        self.add_post_set_parameters_callback(self.apply_settings)
        self.create_timer(1.0, self.publish_diagnostics, clock=STEADY)
        self.get_logger().info(f"{describe(self.core.config)} at {1 / self.core.h:g} Hz")

    def submit(self, fn, *args):
        fut = self.pool.submit(fn, *args)
        fut.add_done_callback(lambda f: setattr(f, "t_done", time.monotonic()))
        return fut

    def check_settings(self, params):
        try:
            self.candidate = {p.name: p.value for p in params if p.name in SETTINGS}
            self.core.check(self.candidate)
        except (cv.ParameterError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def apply_settings(self, params):
        if self.candidate:
            self.core.change(self.candidate)
            self.get_logger().info(f"new settings ({describe(self.core.pending[0])}): from the next goal")

    def on_goal(self, msg):
        stamp = cv.stamp_ns(msg.header.stamp)
        if self.core.duplicate((stamp, msg.header.frame_id, msg.point.x, msg.point.y, msg.point.z)):
            return
        try:
            ev = self.core.goal(cv.goal_from_msg(msg), stamp)
        except cv.MessageError as exc:
            ev = self.core.rejected([msg.point.x, msg.point.y], stamp, exc.reason, str(exc))
        self.publish_event(ev)

    def on_state(self, msg):
        try:
            k, x = cv.step_index(msg.header.stamp, self.core.h), cv.state_from_msg(msg)
        except cv.MessageError as exc:
            self.core.stats["dropped"] = self.core.stats.get("dropped", 0) + 1
            return self.drop_log(f"dropped a message: {exc}")
        if k == self.k and self.cache is not None:             # a re-published state
            return self.pub_ref.publish(self.cache)
        if 0 <= k < self.k:
            self.get_logger().warn(f"joint_states went back from step {self.k} to {k} (plant restarted): "
                                   "new reference at the measured configuration")
        try:
            r, rd, events, changed = self.core.step(k, x)
        except GoalRejected as exc:           # scheduled design at a measured singular state
            self.get_logger().error(f"step {k}: {exc}; holding the reference", throttle_duration_sec=1.0)
            return
        self.k, self.cache = k, cv.reference_msg(msg.header.stamp, r, rd, self.cache)
        self.pub_ref.publish(self.cache)
        for ev in events:
            self.publish_event(ev)
        if changed:
            if self.core.fault:
                self.get_logger().error(f"{self.core.fault}: goals are refused (docs/faults.md)",
                                        throttle_duration_sec=1.0)
            self.pub_status.publish(self.status())

    def publish_event(self, ev):
        if ev is None:                   # a goal held for the first joint_states: answered then
            return
        if ev.state == "rejected":
            self.reject_log(ev.text)
        elif ev.level >= 2:              # ERROR: a move failed
            self.get_logger().error(ev.text)
        elif ev.level:
            self.get_logger().warn(ev.text + f" ({ev.values.get('reason_design', '')})")
        else:
            self.get_logger().info(ev.text)
        self.pub_goal.publish(cv.status_msg("goal", ev.level, ev.text, dict(
            state=ev.state, id=ev.gid, goal=ev.point, goal_stamp_ns=ev.stamp_ns, **ev.values)))

    def status(self):
        name = self.get_fully_qualified_name()
        return cv.status_msg(name, *self.core.level(), self.core.status(), "pkm_shaper")

    def publish_diagnostics(self):
        for ev in self.core.expire():        # goals that waited in vain for a first joint_states
            self.publish_event(ev)
        self.reject_log.flush("goals rejected")
        self.drop_log.flush()
        st = self.status()
        self.pub_status.publish(st)
        self.pub_diag.publish(cv.diagnostics(self.get_clock().now().to_msg(), st))

    def destroy_node(self):
        self.pool.shutdown(wait=False, cancel_futures=True)
        return super().destroy_node()


def main(args=None):
    return tp.run_node(ShaperNode, "shaper", args)


if __name__ == "__main__":
    sys.exit(main())
