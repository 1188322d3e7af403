"""The shaper node: goals in, the shaped reference out, one answer per joint state.

A goal (PointStamped in ``world``) is checked (frame, NaN, rate, bounds, reach,
singularity margins) and answered on goal/status: ``accepted`` or ``rejected`` with its
reason, then ``started`` when the move is applied at a sample (with that sample's time
t_start and the plan), ``designed`` when the model-based design is final (its status,
predicted PRE and design time; WARN when it fell back to the linear design) and ``done``
once the shaped reference is at rest at the goal. Each joint_states message k is answered
with the reference for t_k = k h, stamped like it; the ``scheduled`` design recomputes the
poles from these measured states, the ``refined`` design (the default) predicts from the
state measured when the goal is applied, on a worker thread, while the node answers on.
"""

import sys
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from pkm_msgs_py import convert as cv
from pkm_msgs_py import topics as tp
from pkm_plant.kinematics import inverse_kinematics
from pkm_shaper.model_based import RefineSettings
from pkm_shaper.planning import (DESIGNS, FAMILIES, MODE_SETS, GoalRejected, PlanningError,
                                 ShapedReference, ShaperConfig, parse_profile)
from pkm_shaper.shapers import SHAPERS

STEADY = Clock(clock_type=ClockType.STEADY_TIME)
SETTINGS = ("shaper.family", "shaper.modes", "shaper.design", "shaper.profile", "shaper.v_tol",
            "shaper.design_max_evaluations", "shaper.design_budget_ms")


def parameters(robot):
    P, reach = cv.ParamSpec, robot.L1 + robot.L2
    b = robot.bases
    box = [float(b[:, 0].min() - reach), float(b[:, 1].min() - reach),
           float(b[:, 0].max() + reach), float(b[:, 1].max() + reach)]
    return (P("graph.control_rate", 1000.0, "control rate of the graph (Hz)", (1.0, 1e4)),
            P("shaper.family", "zv", "shaper family", read_only=False, choices=FAMILIES),
            P("shaper.modes", "all", "modes to cancel", read_only=False, choices=MODE_SETS),
            P("plant.mode", "lockstep", "stepping of the graph: the design's wall-clock budget "
              "applies in realtime", choices=("lockstep", "realtime")),
            P("shaper.design", "refined", "where the poles come from (refined: the mean design "
              "adjusted on the model from the measured state)", read_only=False, choices=DESIGNS),
            P("shaper.design_max_evaluations", 60, "refined design: predictions per goal at most "
              "(deterministic)", (1, 10000), read_only=False),
            P("shaper.design_budget_ms", 40.0, "refined design: time from the goal to its first "
              "impulse (ms of the graph's time); in realtime also its wall-clock limit",
              (1.0, 2000.0), read_only=False),
            P("shaper.profile", "step", "unshaped reference: step, multistep:N or ramp:T", read_only=False),
            P("shaper.v_tol", 0.05, "tolerable residual vibration of EI and SI", (1e-4, 0.5),
              read_only=False),
            P("shaper.max_goal_rate", 10.0, "goals accepted per second; more are a flood", (0.1, 1000.0)),
            P("shaper.goal_bounds", box, "goals outside [xmin, ymin, xmax, ymax] are out of range (m)"))


def config_of(v) -> ShaperConfig:
    """The planner's settings from the parameter values; ParameterError names the parameter."""
    for name, choices in (("shaper.family", FAMILIES), ("shaper.modes", MODE_SETS),
                          ("shaper.design", DESIGNS)):
        ok = v[name] in choices
        if not ok:
            raise cv.ParameterError(f"{name} = {v[name]!r}: expected one of {', '.join(choices)}")
    fam = v["shaper.family"]
    takes_v_tol = fam in SHAPERS and SHAPERS[fam].takes_v_tol
    try:
        parse_profile(v["shaper.profile"])
        return ShaperConfig(family=fam, modes=v["shaper.modes"], design=v["shaper.design"],
                            profile=v["shaper.profile"],
                            options={"v_tol": v["shaper.v_tol"]} if takes_v_tol else {})
    except PlanningError as exc:
        raise cv.ParameterError(f"shaper.profile: {exc}") from None


def refine_settings_of(v) -> RefineSettings:
    budget = float(v["shaper.design_budget_ms"])
    return RefineSettings(max_evaluations=int(v["shaper.design_max_evaluations"]), lead_s=budget / 1e3,
                          budget_ms=budget if v["plant.mode"] == "realtime" else None)


class ShaperNode(Node):
    def __init__(self, **kwargs):
        super().__init__("shaper", **kwargs)
        self.robot = cv.robot_from_parameters(cv.declare_parameters(self, cv.ROBOT_PARAMS))
        self.values = cv.declare_parameters(self, parameters(self.robot))
        self.h, self.rate = 1.0 / self.values["graph.control_rate"], self.values["shaper.max_goal_rate"]
        self.bounds = self.values["shaper.goal_bounds"]
        if len(self.bounds) != 4 or not (self.bounds[0] < self.bounds[2] and self.bounds[1] < self.bounds[3]):
            raise cv.ParameterError(f"shaper.goal_bounds = {list(self.bounds)}: expected [xmin, ymin, xmax, "
                                    "ymax] with xmin < xmax, ymin < ymax")
        self.config, self.refine_settings = config_of(self.values), refine_settings_of(self.values)
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="design")
        self.queued, self.active = deque(), []       # accepted, not applied; applied, not done
        self.designs, self.last_design = deque(), None   # futures of the designs not yet announced
        self.warm_up()
        self.designs, self.n_designs = deque(), 0
        self.ref, self.k, self.cache, self.pending_config, self.shown = None, -1, None, None, None
        self.tokens, self.t_tokens, self.n_goals, self.stats = self.rate, time.monotonic(), 0, {}
        self.reject_log, self.drop_log = cv.DropLog(self.get_logger()), cv.DropLog(self.get_logger())
        self.pub_ref = self.create_publisher(JointState, tp.REFERENCE, tp.STREAM_QOS)
        self.pub_goal = self.create_publisher(DiagnosticStatus, tp.GOAL_STATUS, tp.EVENTS_QOS)
        self.pub_status = self.create_publisher(DiagnosticStatus, tp.SHAPER_STATUS, tp.LATCHED_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, tp.DIAGNOSTICS, tp.EVENTS_QOS)
        self.create_subscription(JointState, tp.JOINT_STATES, self.on_state, tp.STREAM_QOS)
        self.create_subscription(PointStamped, tp.GOAL, self.on_goal, tp.EVENTS_QOS)
        self.add_on_set_parameters_callback(self.check_settings)
        self.add_post_set_parameters_callback(self.apply_settings)
        self.create_timer(1.0, self.publish_diagnostics, clock=STEADY)
        self.get_logger().info(f"{self.describe(self.config)} at {1 / self.h:g} Hz")

    def warm_up(self):
        """Plan and sample one small move now, so that the first goal does not wait for the
        compiled kernels to load (a slow answer would make the controller hold)."""
        x = np.concatenate([inverse_kinematics(self.robot, self.robot.home), np.zeros(4)])
        ref = self.new_reference(x[:4])
        try:
            ref.queue_goal(0.0, np.asarray(self.robot.home) + (0.01, 0.0))
            for k in range(0, 2000, 5):
                ref.sample(k * 1e-3, x)
        except ValueError:
            pass

    def new_reference(self, q) -> ShapedReference:
        return ShapedReference(self.robot, self.config, q, control_rate=1.0 / self.h,
                               refine_settings=self.refine_settings, submit=self.submit)

    def submit(self, fn, *args):
        """Run a design on the worker thread; the future remembers when its goal arrived."""
        fut = self.pool.submit(fn, *args)
        fut.t_recv = self.queued[0][3] if self.queued else time.monotonic()
        fut.add_done_callback(lambda f: setattr(f, "t_done", time.monotonic()))
        self.designs.append(fut)
        return fut

    @staticmethod
    def describe(c):
        return f"shaper {c.family}, modes {c.modes}, design {c.design}, profile {c.profile}"

    # ------------------------------------------------------------------ settings at run time
    def check_settings(self, params):
        v = dict(self.values, **{p.name: p.value for p in params if p.name in SETTINGS})
        try:
            self.candidate = (config_of(v), refine_settings_of(v))
        except (cv.ParameterError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def apply_settings(self, params):
        changed = {p.name: p.value for p in params if p.name in SETTINGS}
        if not changed:
            return
        self.values.update(changed)
        self.pending_config = self.candidate
        self.get_logger().info(f"new settings ({self.describe(self.candidate[0])}): from the next goal")

    # ------------------------------------------------------------------ goals
    def on_goal(self, msg):
        stamp = cv.stamp_ns(msg.header.stamp)
        now = time.monotonic()
        self.tokens = min(self.rate, self.tokens + (now - self.t_tokens) * self.rate)
        self.t_tokens = now
        try:
            p = cv.goal_from_msg(msg)
            if self.tokens < 1.0:
                raise GoalRejected("flood", f"more than {self.rate:g} goals per second")
            self.tokens -= 1.0
            x0, y0, x1, y1 = self.bounds
            if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
                raise GoalRejected("out_of_range", f"goal ({p[0]:.4g}, {p[1]:.4g}) is outside the "
                                   f"bounds [{x0:g}, {y0:g}, {x1:g}, {y1:g}] m")
            if self.ref is None:
                raise GoalRejected("not_ready", "no joint_states received yet")
            q = self.ref.queue_goal((self.k + 1) * self.h, p)
        except (cv.MessageError, GoalRejected) as exc:
            pt = [msg.point.x, msg.point.y]
            return self.goal_status(cv.WARN, "rejected", None, pt, stamp, reason=exc.reason, why=str(exc))
        self.n_goals += 1
        self.queued.append((self.n_goals, p.tolist(), stamp, now))
        self.goal_status(cv.OK, "accepted", self.n_goals, p.tolist(), stamp, q_goal=q)

    def goal_status(self, level, state, gid, point, stamp, **values):
        self.stats[state] = self.stats.get(state, 0) + 1
        text = f"goal {gid or ''} ({point[0]:.4g}, {point[1]:.4g}) {state}"
        text += f": {values['reason']}: {values['why']}" if "why" in values else ""
        if state != "rejected":
            self.get_logger().info(text)
        else:
            self.reject_log(text)
        self.pub_goal.publish(cv.status_msg("goal", level, text, dict(
            state=state, id=gid, goal=point, goal_stamp_ns=stamp, **values)))

    # ------------------------------------------------------------------ the reference
    def on_state(self, msg):
        try:
            k, x = cv.step_index(msg.header.stamp, self.h), cv.state_from_msg(msg)
        except cv.MessageError as exc:
            self.stats["dropped"] = self.stats.get("dropped", 0) + 1
            return self.drop_log(f"dropped a message: {exc}")
        if k == self.k and self.cache is not None:             # a re-published state
            return self.pub_ref.publish(self.cache)
        if self.ref is None or k < self.k:
            if self.ref is not None:
                self.get_logger().warn(f"joint_states went back from step {self.k} to {k} (plant "
                                       "restarted): new reference at the measured configuration")
            self.ref, self.queued, self.active = self.new_reference(x[:4]), deque(), []
            self.designs, self.n_designs = deque(), 0
        if self.pending_config is not None and not self.ref.moving and not self.queued:
            self.config, self.refine_settings = self.pending_config
            self.ref.config, self.ref.refine_settings = self.pending_config
            self.pending_config = None
        n = len(self.ref.history)
        try:
            r, rd = self.ref.sample(k * self.h, x)
        except GoalRejected as exc:           # scheduled design at a measured singular state
            self.get_logger().error(f"step {k}: {exc}; holding the reference", throttle_duration_sec=1.0)
            return
        self.k, self.cache = k, cv.reference_msg(msg.header.stamp, r, rd, self.cache)
        self.pub_ref.publish(self.cache)
        for plan in self.ref.history[n:]:
            gid, pt, stamp, t_recv = self.queued.popleft()
            self.active.append((gid, pt, stamp, plan["t0"]))
            self.goal_status(cv.OK, "started", gid, pt, stamp, t_start=plan["t0"], step=k,
                             wait_s=time.monotonic() - t_recv, plan=plan)
        while self.n_designs < len(self.ref.designs):
            self.announce_design(self.ref.designs[self.n_designs])
            self.n_designs += 1
        h = self.ref.history
        shown = (len(h), len(h[-1]["moves"][-1]["poles"]) if h else 0)
        if shown != self.shown:                 # a new plan, or new poles of a scheduled move
            self.shown = shown
            self.publish_status()
        if self.active and not self.ref.moving and k * self.h >= self.ref.last_impulse_time():
            for gid, pt, stamp, _ in self.active:
                self.goal_status(cv.OK, "done", gid, pt, stamp, t_done=k * self.h)
            self.active = []
            self.publish_status()

    def announce_design(self, report: dict) -> None:
        """goal/status ``designed``: the model-based design of a started goal is final."""
        fut = self.designs.popleft() if self.designs else None
        design_ms = ((fut.t_done - fut.t_recv) * 1e3 if fut is not None and hasattr(fut, "t_done")
                     else report.get("design_ms"))
        self.last_design = dict(report, design_ms=round(design_ms, 3), solve_ms=report.get("design_ms"))
        gid, pt, stamp = next(((g, p, st) for g, p, st, t0 in self.active if t0 == report["t0"]),
                              (None, [float("nan")] * 2, 0))
        fell_back = report["status"] == "fallback"
        if fell_back:
            self.get_logger().warn(f"goal {gid}: model-based design fell back to the linear design "
                                   f"({report['reason']}); predicted PRE {report['pre_seed_pct']} %")
        self.goal_status(cv.WARN if fell_back else cv.OK, "designed", gid, pt, stamp,
                         design=self.last_design, design_ms=self.last_design["design_ms"],
                         pre_predicted_pct=report["pre_pct"], fallback=fell_back,
                         reason_design=report["reason"])
        self.publish_status()

    # ------------------------------------------------------------------ status
    def status(self):
        last = self.ref.history[-1] if self.ref is not None and self.ref.history else None
        mv = last["moves"][-1] if last else {}
        c = self.config
        values = {"family": c.family, "modes": c.modes, "design": c.design, "profile": c.profile,
                  "options": c.options, "control_rate": 1.0 / self.h,
                  "moving": bool(self.ref and self.ref.moving), "step": self.k,
                  "poles": (mv.get("poles") or [[]])[-1],
                  "impulses": {k: mv.get(k) for k in ("t0", "times_s", "amplitudes")},
                  "goals": self.stats,
                  "design_budget": {"max_evaluations": self.refine_settings.max_evaluations,
                                    "lead_s": self.refine_settings.lead_s,
                                    "budget_ms": self.refine_settings.budget_ms}}
        if self.last_design is not None:
            d = self.last_design
            values["last_design"] = {k: d.get(k) for k in ("status", "reason", "evaluations", "design_ms",
                                                           "solve_ms", "pre_pct", "pre_seed_pct",
                                                           "residual_energy_J", "t0")}
        return cv.status_msg(self.get_fully_qualified_name(), cv.OK, self.describe(c), values, "pkm_shaper")

    def publish_status(self):
        self.pub_status.publish(self.status())

    def destroy_node(self):
        self.pool.shutdown(wait=False, cancel_futures=True)
        return super().destroy_node()

    def publish_diagnostics(self):
        self.reject_log.flush("goals rejected")
        self.drop_log.flush()
        st = self.status()
        self.pub_status.publish(st)
        self.pub_diag.publish(cv.diagnostics(self.get_clock().now().to_msg(), st))


def main(args=None):
    return tp.run_node(ShaperNode, "shaper", args)


if __name__ == "__main__":
    sys.exit(main())
