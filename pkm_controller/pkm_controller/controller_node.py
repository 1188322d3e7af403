"""The controller node: the saturated PD law on the reference and the measured state.

State k (joint_states) is answered with the effort_command stamped t_k as soon as the
reference stamped t_k is held; in realtime mode (``plant.mode``) at once, with the newest
reference, as a drive would (the reference generator runs on its own). When no reference
comes for ``controller.timeout`` s the node holds the last one (at zero velocity) and
answers every state at once, saying so; a fresh reference ends the hold. Before the first
reference there is nothing to hold: states wait quietly (one info line; in lockstep the
plant re-publishes them until the shaper is there). No joint_states for ``controller.timeout``
s is a warning once the plant steps; before its second step (its start-up) only after
``state_watch.STARTUP_GRACE_S`` (:class:`pkm_controller.state_watch.StateWatch`). The hold
decision is :class:`pkm_msgs_py.protocol.ReferenceHold`; the law is
:class:`pkm_controller.pd.PDController` on the actuated joints (by name) of the params file's
robot (``cv.declare_robot``); another robot's messages are not answered (``cv.MismatchWatch``).
"""

import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from pkm_controller.pd import ControllerError, PDController, PDGains
from pkm_controller.state_watch import STARTUP_GRACE_S, StateWatch
from pkm_msgs_py import convert as cv
from pkm_msgs_py import protocol as pr
from pkm_msgs_py import topics as tp

STEADY = Clock(clock_type=ClockType.STEADY_TIME)
PARAMETERS = (
    cv.ParamSpec("graph.control_rate", 1000.0, "control rate of the graph (Hz)", (1.0, 1e4)),
    cv.ParamSpec("plant.mode", "lockstep", "the plant's stepping: in realtime each state is answered at "
                 "once with the newest reference", choices=("lockstep", "realtime")),
    cv.ParamSpec("controller.timeout", 1.0, "hold the last reference after this long without one, "
                 f"warn after this long without joint_states (s; during the plant's start-up, before "
                 f"its second step, after {STARTUP_GRACE_S:g} s)", (0.01, 60.0)))


class ControllerNode(Node):
    """The PD controller: answers each joint_states message with an effort_command stamped
    with it, from the reference of the same step (lockstep) or the newest one (realtime)."""

    def __init__(self, **kwargs):
        super().__init__("controller", **kwargs)
        robot = cv.declare_robot(self)
        self.layout = lay = cv.layout_of(robot)
        self.mismatch = cv.MismatchWatch(lay, self.get_logger().error)
        p = cv.declare_parameters(self, PARAMETERS)
        self.h, self.timeout = 1.0 / p["graph.control_rate"], p["controller.timeout"]
        self.realtime, self.ref_at = p["plant.mode"] == "realtime", 0.0
        self.pd = PDController(PDGains.from_robot(robot))
        PDController(self.pd.gains).compute(*np.zeros((4, lay.n_actuated)))     # load the law now
        self.ref = self.pending = None    # newest reference (k, r, r_dot); unanswered state (k, x, arrival)
        self.hold = pr.ReferenceHold(self.timeout)
        self.watch = StateWatch(self.timeout)
        self.answered, self.dropped = 0, 0
        self.drop_log, self.msg = cv.DropLog(self.get_logger()), None
        self.pub = self.create_publisher(JointState, tp.EFFORT_COMMAND, tp.STREAM_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, tp.DIAGNOSTICS, tp.EVENTS_QOS)
        self.create_subscription(JointState, tp.JOINT_STATES, self.on_state, tp.STREAM_QOS)
        self.create_subscription(JointState, tp.REFERENCE, self.on_reference, tp.STREAM_QOS)
        self.create_timer(min(0.02, self.timeout / 4), self.watchdog, clock=STEADY)
        self.create_timer(1.0, self.publish_diagnostics, clock=STEADY)
        self.get_logger().info(f"PD kp={robot.kp} kd={robot.kd} tau_max={robot.tau_max} at {1 / self.h:g} Hz "
                               f"({lay.robot})")

    def _drop(self, what, exc):
        self.dropped += 1
        self.drop_log(f"dropped {what}: {exc}")

    def on_state(self, msg):
        if self.mismatch.refuses(msg.name, "joint_states"):
            return
        try:
            k, x = cv.step_index(msg.header.stamp, self.h), cv.state_from_msg(msg, self.layout)
        except cv.MessageError as exc:
            return self._drop("a message", exc)
        now = time.monotonic()
        line = self.watch.state(k, now)
        if line:
            self.get_logger().info(line)
        since = self.pending[2] if self.pending is not None and self.pending[0] == k else now
        self.pending = (k, x, since)                    # a re-published state keeps its first arrival
        if self.hold.holding or (self.ref is not None and (self.realtime or self.ref[0] == k)):
            self.answer()

    def on_reference(self, msg):
        if self.mismatch.refuses(msg.name, "reference"):
            return
        try:
            k, (r, rd) = cv.step_index(msg.header.stamp, self.h), cv.reference_from_msg(msg, self.layout)
        except cv.MessageError as exc:
            return self._drop("a message", exc)
        self.ref, self.ref_at = (k, r, rd), time.monotonic()
        if self.hold.reference():
            self.get_logger().info(f"reference back at step {k}: following it again")
        if self.pending is not None and self.pending[0] == k:
            self.answer()

    def answer(self):
        k, x, _ = self.pending
        self.pending = None
        r, rd = (self.ref[1], np.zeros(self.pd.n)) if self.hold.holding else (self.ref[1], self.ref[2])
        try:
            tau = self.pd.compute(r, rd, *self.layout.actuated_of(x))
        except ControllerError as exc:
            return self._drop("a state", exc)
        if self.pd.saturated.any():
            self.get_logger().warn(f"torque saturated at step {k}: {self.pd.saturated.tolist()}",
                                   throttle_duration_sec=1.0)
        self.msg = cv.effort_msg(cv.step_stamp(k, self.h), tau, self.msg, self.layout)
        self.pub.publish(self.msg)
        self.answered += 1

    def watchdog(self):
        now = time.monotonic()
        action = self.hold.check(now, self.pending[2] if self.pending is not None else None, self.ref_at,
                                 self.ref is not None, self.realtime)
        if action == "wait":
            self.get_logger().info(f"state {self.pending[0]} waits for the shaper's first reference")
        elif action == "hold":
            self.get_logger().warn(f"no reference for {self.timeout:g} s: holding the last one (step "
                                   f"{self.ref[0]})")
            if self.pending is not None:
                self.answer()
        gap = self.watch.missing(now)
        if gap is not None:
            self.get_logger().warn(f"no joint_states for {gap:.1f} s", throttle_duration_sec=5.0)

    def publish_diagnostics(self):
        self.drop_log.flush()
        holding = self.hold.holding
        values = {"answered": self.answered, "holding": holding, "dropped": self.dropped,
                  "saturations": self.pd.saturation_count,
                  "last_reference_step": self.ref[0] if self.ref else None, "mismatched": self.mismatch.count}
        level, text = self.mismatch.status(cv.WARN if holding else cv.OK,
                                           "holding the last reference" if holding else "following")
        st = cv.status_msg(self.get_fully_qualified_name(), level, text, values, "pkm_controller")
        self.pub_diag.publish(cv.diagnostics(self.get_clock().now().to_msg(), st))


def main(args=None):
    return tp.run_node(ControllerNode, "controller", args)


if __name__ == "__main__":
    sys.exit(main())
