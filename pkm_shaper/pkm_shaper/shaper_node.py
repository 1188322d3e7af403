"""The shaper node: a thin rclpy shell around :class:`pkm_shaper.shaper_core.ShaperCore` (ROS-free,
unit tested) for the params file's robot (``cv.declare_robot``, joints ``cv.layout_of``). Goals get
ids and answers on goal/status (a dof-3 goal_pose: x, y, yaw; ``pose_from_quaternion``); joint_states
k is answered with the reference of t_k = k h, another robot's dropped and counted (ERROR); Trigger
``stop`` / ``recover`` call the core's; the refined design runs on a worker thread (docs/graph.md)."""

import sys
from concurrent.futures import ThreadPoolExecutor
from functools import partial

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from pkm_msgs_py import convert as cv
from pkm_msgs_py import topics as tp
from pkm_shaper.planning import GoalRejected
from pkm_shaper.shaper_core import ShaperCore, pose_from_quaternion
from pkm_shaper.shaper_params import SETTINGS, ShaperSettings, describe, parameters

class ShaperNode(Node):
    """Reads goal, goal_pose (RViz's with shaper.rviz_topics), joint_states, plant/status; publishes
    reference, goal/status, shaper/status, /diagnostics; serves stop, recover (:func:`parameters`)."""

    def __init__(self, **kwargs):
        super().__init__("shaper", **kwargs)
        self.layout = cv.layout_of(robot := cv.declare_robot(self))
        self.mismatch = cv.MismatchWatch(self.layout)     # dropped with the drop line below, counted
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="design")
        settings = ShaperSettings.from_values(robot, cv.declare_parameters(self, parameters(robot)))
        self.core = ShaperCore(robot, settings, submit=self.pool.submit)
        self.core.warm_up()
        self.cache, self.k, self.candidate = None, -1, None
        self.reject_log, self.drop_log = cv.DropLog(self.get_logger()), cv.DropLog(self.get_logger())
        self.pub_ref = self.create_publisher(JointState, tp.REFERENCE, tp.STREAM_QOS)
        self.pub_goal = self.create_publisher(DiagnosticStatus, tp.GOAL_STATUS, tp.GOAL_STATUS_QOS)
        self.pub_status = self.create_publisher(DiagnosticStatus, tp.SHAPER_STATUS, tp.LATCHED_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, tp.DIAGNOSTICS, tp.EVENTS_QOS)
        self.create_subscription(JointState, tp.JOINT_STATES, self.on_state, tp.STREAM_QOS)
        self.create_subscription(DiagnosticStatus, tp.PLANT_STATUS, self.on_plant, tp.LATCHED_QOS)
        inputs = [(PointStamped, tp.GOAL), (PoseStamped, tp.GOAL_POSE)] + (
            list(zip((PointStamped, PoseStamped), tp.RVIZ_GOALS)) if self.core.settings.rviz_topics else [])
        self.goal_topics = {self.resolve_topic_name(t): ty for ty, t in inputs}   # one reader per name
        for name, ty in self.goal_topics.items():      # volatile keep-all readers (tp.GOAL_QOS)
            self.create_subscription(ty, name, self.on_goal, tp.GOAL_QOS)
        for name, call in ((tp.STOP_SERVICE, self.core.stop), (tp.RECOVER_SERVICE, self.core.recover)):
            self.create_service(Trigger, name, lambda rq, rs, call=call: self.serve(rs, *call()))
        self.add_on_set_parameters_callback(self.check_settings)
        self.add_post_set_parameters_callback(self.apply_settings)
        self.create_timer(1.0, self.publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"{describe(self.core.config)} at {1 / self.core.h:g} Hz, goals on "
                               + ", ".join(self.goal_topics))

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
        pose = isinstance(msg, PoseStamped)
        turns = pose and self.core.kin.pose_size == 3          # a goal_pose's yaw is the platform's
        args = (cv.stamp_ns(msg.header.stamp), msg.header.frame_id,
                cv.POSE_NOTE if pose and not turns else None)
        point, o = list(cv.goal_position(msg)[:2]), msg.pose.orientation if turns else None
        try:
            yaw = [pose_from_quaternion(o.x, o.y, o.z, o.w)] if turns else []
            point = list(cv.goal_from_msg(msg)) + yaw
            events = self.core.receive(point, *args)
        except (cv.MessageError, GoalRejected) as exc:
            events = self.core.receive(point, *args, (exc.reason, str(exc)))
        list(map(self.publish_event, events))

    def on_plant(self, msg):  # a stop during the realtime plant's safe stop is not fought
        self.core.safe_stop = cv.status_values(msg).get("safe_stop") or None

    def serve(self, response, success, message, events=()):
        list(map(self.publish_event, events))
        response.success, response.message = success, message
        self.get_logger().info(message)
        self.pub_status.publish(self.status())
        return response

    def on_state(self, msg):
        self.mismatch.refuses(msg.name)
        try:
            k, x = cv.step_index(msg.header.stamp, self.core.h), cv.state_from_msg(msg, self.layout)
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
            return self.get_logger().error(f"step {k}: {exc}; holding the reference",
                                           throttle_duration_sec=1.0)
        self.k, self.cache = k, cv.reference_msg(msg.header.stamp, r, rd, self.cache, self.layout)
        self.pub_ref.publish(self.cache)
        list(map(self.publish_event, events))
        if changed:
            if self.core.fault:
                self.get_logger().error(f"{self.core.fault}: goals are refused (pkm recover, docs/faults.md)",
                                        throttle_duration_sec=1.0)
            self.pub_status.publish(self.status())

    def publish_event(self, ev):
        log = self.reject_log if ev.state == "rejected" else partial(cv.log_at, self.get_logger(), ev.level)
        log(ev.log_text)
        self.pub_goal.publish(cv.status_msg("goal", ev.level, ev.text, ev.answer()))

    def status(self):
        level, text = self.mismatch.status(*self.core.level())
        values = {**self.core.status(), "mismatched": self.mismatch.count}
        return cv.status_msg(self.get_fully_qualified_name(), level, text, values, "pkm_shaper")

    def publish_diagnostics(self):
        list(map(self.publish_event, self.core.expire()))   # goals that waited in vain for joint_states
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
