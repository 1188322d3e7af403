"""The shaper node's logic without ROS: goals in, one reference per joint state, events out.

:class:`ShaperCore` takes goals (checked for rate, bounds, reach and singularity margins)
and the measured joint states, answers each state k with the shaped reference for
t_k = k h, and returns the goal events the node publishes on goal/status:

* ``accepted`` / ``rejected`` (with the reason) when a goal arrives;
* ``started`` when the move is applied at a sample (its time t_start and plan);
* ``designed`` when the model-based design of a move is final (status, predicted PRE,
  design time; ``fallback`` when it fell back to the linear design);
* ``done`` once the shaped command has ended and E has stayed inside the goal band
  (2 % of the move, at least ``shaper.goal_tolerance``) for ``shaper.settle_time``;
  ``failed`` (with the reason) if it has not within ``shaper.move_timeout`` after the
  command's end, or if the measured assembly or working mode changed during the move.

Robots: the five-bar (a RobotDescription) or any planar description (``robot.kind: planar``,
:mod:`pkm_shaper.goal_kinematics`): the measured state is every joint of the description, goals
are (x, y), or (x, y, phi) for a robot of dof 3 (an (x, y) goal keeps the orientation commanded
last, at first the measured one; done and already-there then also need the orientation within
the band divided by the platform radius), the reference is the actuated joints' values.

Modes: the core tracks the assembly mode (five-bar: sign of sin(phi1 - phi2); planar: sign of
det A) and the working mode (sign of sin(theta_j - phi_j) per chain; planar: the branch each
chain's inverse kinematics takes) of the measured state against the expected ones:
those of the first state it saw (or of the state a plant restarted in), then of each goal
reached. A robot at rest in other modes (it coasted through a singularity, or came back in
another branch; a crossing at speed during a move is not a fault) puts the shaper in fault
(``fault`` in its status, ERROR on shaper/status): goals are rejected with the reason
``assembly_mode`` (or ``working_mode``) until the measured modes are the expected ones
again (a plant restarted at a known configuration, or a real robot put back by hand),
docs/faults.md. A goal in the other assembly mode than the robot's is rejected too: no
joint-space move can take the robot through the parallel singularity between them.

The ``refined`` design runs on ``submit`` (the node: a worker thread) while the core keeps
answering states; the planner (:class:`pkm_shaper.planning.ShapedReference`) waits for it
only at the sample where its first impulse is due. Its settings are a
:class:`pkm_shaper.shaper_params.ShaperSettings` (checked, every error naming the parameter).
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from pkm_msgs_py.planar import PlanarDescription
from pkm_msgs_py.protocol import TokenBucket
from pkm_msgs_py.robot import RobotDescription
from pkm_plant.kinematics import KinematicsError
from pkm_shaper.goal_kinematics import kinematics_for, wrap_angle
from pkm_shaper.planning import GoalRejected, ShapedReference, run_now
from pkm_shaper.shaper_params import ShaperSettings, describe

__all__ = ["ShaperCore", "GoalEvent", "pose_from_quaternion", "pose_text"]

REST_SPEED = 0.05    # rad/s: below this on every joint the robot is at rest (mode checks)
NOT_READY_S = 5.0    # s a goal that came before the first joint_states waits for it
WORLD_FRAME = "world"   # pkm_msgs_py.topics.WORLD_FRAME (the core imports no ROS)
STOP_ID = 0          # the id of a stop's own move (goal ids count from 1); its events are not answers


QUATERNION_TOL = 1e-3   # |norm - 1| and |(qx, qy)| of a goal_pose orientation taken as a yaw


def pose_from_quaternion(qx: float, qy: float, qz: float, qw: float) -> float:
    """The yaw (rad, in [-pi, pi)) of a goal_pose orientation: a unit quaternion of a rotation
    about z. GoalRejected ``orientation`` when it is not a unit quaternion (|norm - 1| >
    QUATERNION_TOL: an orientation left all zeros too) or not a rotation about z (|(qx, qy)| >
    QUATERNION_TOL: a planar platform turns about z only), ``nan`` when it is not finite."""
    v = (float(qx), float(qy), float(qz), float(qw))
    text = "(" + ", ".join(f"{c:.6g}" for c in v) + ")"
    if not all(math.isfinite(c) for c in v):
        raise GoalRejected("nan", f"goal orientation (x, y, z, w) = {text} is not finite")
    norm = math.sqrt(sum(c * c for c in v))
    if abs(norm - 1.0) > QUATERNION_TOL:
        raise GoalRejected("orientation", f"goal orientation (x, y, z, w) = {text} is not a unit quaternion "
                           f"(norm {norm:.6g})")
    if math.hypot(v[0], v[1]) > QUATERNION_TOL:
        raise GoalRejected("orientation", f"goal orientation (x, y, z, w) = {text} is not a rotation about z "
                           f"(|(x, y)| = {math.hypot(v[0], v[1]):.3g} > {QUATERNION_TOL:g}): the platform "
                           "turns in the plane only")
    return wrap_angle(2.0 * math.atan2(v[2], v[3]))


@dataclass
class GoalEvent:
    """One goal/status answer: level (0 OK, 1 WARN, 2 ERROR), state, goal id, point, the goal
    message's header stamp and frame, values (``reason`` and ``why`` where there is one)."""

    level: int
    state: str
    gid: int
    point: list
    stamp_ns: int
    values: dict = field(default_factory=dict)
    frame_id: str = WORLD_FRAME

    @property
    def text(self) -> str:
        t = f"goal {self.gid} {pose_text(self.point)} {self.state}"
        return t + (f": {self.values['reason']}: {self.values['why']}" if "why" in self.values else "")

    @property
    def log_text(self) -> str:
        """The node's log line (a WARN ``designed`` says why the design fell back)."""
        why = self.values.get("reason_design") if self.level else None
        return self.text + (f" ({why})" if why else "")

    def answer(self) -> dict:
        """The key/values of its goal/status message: the interface (goal_id, state, x, y,
        frame_id, stamp, reason), the same under the names older readers use (id, goal,
        goal_stamp_ns), then the state's own values. A goal with an orientation has ``phi``
        (rad) too, and ``goal`` is [x, y, phi]."""
        x, y = (float(v) for v in self.point[:2])
        pose = {"phi": float(self.point[2])} if len(self.point) > 2 else {}
        return dict(goal_id=self.gid, state=self.state, x=x, y=y, **pose, frame_id=self.frame_id,
                    stamp=self.stamp_ns, id=self.gid, goal=[float(v) for v in self.point],
                    goal_stamp_ns=self.stamp_ns, **self.values)


def pose_text(p) -> str:
    """(x, y) or (x, y, phi rad) of a goal, 4 significant digits."""
    xy = f"({p[0]:.4g}, {p[1]:.4g}"
    return xy + (f", {p[2]:.4g} rad)" if len(p) > 2 else ")")


def _at(p) -> str:
    """Where E (a platform) is: ``(x, y) m`` or ``(x, y) m, phi a rad``, 4 decimals."""
    return f"({p[0]:.4f}, {p[1]:.4f}) m" + (f", phi {p[2]:.4f} rad" if len(p) > 2 else "")


@dataclass
class _Goal:
    """A goal message as the core keeps it: its id, point, header stamp and frame, arrival."""

    gid: int
    point: list
    stamp: int
    frame: str = WORLD_FRAME
    t_recv: float = 0.0
    note: str | None = None


class ShaperCore:
    """Goals, the shaped reference and the goal events of one shaper (no ROS)."""

    def __init__(self, robot: RobotDescription | PlanarDescription, settings: ShaperSettings, submit=None,
                 clock=time.monotonic):
        self.robot, self.settings, self.clock = robot, settings, clock
        self.kin = kinematics_for(robot)
        self.phi_cmd: float | None = None      # dof 3: the orientation commanded last (None: the measured)
        self.xm = None                          # the measured joint vector [w, w_dot] of step k
        self._modes_at: tuple | None = None     # (q_goal bytes, every mode there) for the status
        self.h = settings.h
        self.tolerance, self.settle_s = settings.goal_tolerance, settings.settle_time
        self.timeout_s = settings.move_timeout
        self.config, self.refine_settings = settings.config, settings.refine
        self.bucket = TokenBucket(settings.max_goal_rate, settings.max_goal_rate)
        self._submit_fn = submit
        self.queued: deque[_Goal] = deque()   # accepted, not applied yet
        self.active: list[_Goal] = []         # applied, not ended: the latest goal (or a stop's move)
        self.awaiting: deque[_Goal] = deque()  # goals whose model-based design is not announced yet
        self.designs: deque = deque()    # futures of designs not yet announced
        self.ref, self.k, self.x, self.r = None, -1, None, None
        self.pending, self.next_id, self.n_designs = None, 1, 0
        self.stats: dict[str, int] = {}
        self.last_design: dict | None = None
        self.modes_expected: tuple | None = None      # from the first state seen
        self.fault: str | None = None
        self.settle: dict = {}           # gid -> time E entered (and stayed in) its band
        self.lengths: dict = {}          # gid -> distance of E to the goal when the move started
        self.fault_reason = "assembly_mode"
        self.early: list[_Goal] = []     # goals before the first state
        self.safe_stop: str | None = None      # the realtime plant's safe stop, as plant/status says
        self.rest_on_return = False            # a stop came during it: hold where the robot is after

    # ------------------------------------------------------------------ settings
    def check(self, changes: dict) -> ShaperSettings:
        """The settings the changed values would give; ParameterError names the parameter."""
        return self.settings.changed(self.robot, changes)

    def change(self, changes: dict) -> None:
        """Take new settings: the planner's from the next goal on (once no move is placing
        impulses), the mode check at once."""
        self.settings = self.check(changes)
        self.pending = (self.settings.config, self.settings.refine)

    # ------------------------------------------------------------------ the planner
    def new_reference(self, q) -> ShapedReference:
        """The robot's shaped reference (ShapedReference, PlanarShapedReference) resting at q."""
        return self.kin.reference(self.config, q, control_rate=1.0 / self.h,
                                  refine_settings=self.refine_settings, submit=self._submit)

    def _submit(self, fn, *args):
        """Run a design on the node's worker (or here); remember when its goal arrived."""
        t_recv = self.queued[0].t_recv if self.queued else self.clock()
        if self._submit_fn is None:
            fut = run_now(fn, *args)
            fut.t_done = self.clock()                 # on the core's clock, as t_recv
        else:
            fut = self._submit_fn(fn, *args)          # a concurrent.futures.Future: when it is done
            fut.add_done_callback(lambda f: setattr(f, "t_done", self.clock()))
        fut.t_recv = t_recv
        self.designs.append(fut)
        return fut

    def warm_up(self) -> None:
        """Plan and sample one small move (and its design, and a prediction) now, so that the
        first goal does not wait for the compiled kernels to load."""
        x = self.kin.home_state()
        ref = self.new_reference(x[:self.kin.n])
        try:
            goal = self.kin.home + np.eye(self.kin.pose_size)[0] * 0.01
            ref.predict_goal(0.0, goal, x)
            ref.queue_goal(0.0, goal)
            for k in range(0, 2000, 5):
                ref.sample(k * 1e-3, x)
        except (ValueError, ArithmeticError):
            pass
        self.designs.clear()

    # ------------------------------------------------------------------ goals
    def receive(self, point, stamp_ns: int, frame_id: str = WORLD_FRAME, note: str | None = None,
                error: tuple[str, str] | None = None) -> list[GoalEvent]:
        """One goal message: a new goal id and its answers now (``accepted`` or ``rejected``;
        ``accepted`` then ``done`` with reason ``already_there`` for a goal where the robot
        rests). ``error`` = (reason, why) of a message that is not a goal (frame, nan). Before
        the first joint_states a goal is held and decided at that state (or rejected
        ``not_ready`` by :meth:`expire`): [] then, the answer comes later.

        ``point``: (x, y), or (x, y, phi) (rad) for a robot of dof 3 (a robot without an
        orientation takes the first two); an (x, y) goal on a dof-3 robot keeps the orientation
        commanded last (at first the measured one), its answers say so in ``note``."""
        size = self.kin.pose_size
        g = _Goal(self.next_id, [float(v) for v in point][:size], int(stamp_ns), frame_id, self.clock(), note)
        self.next_id += 1
        try:
            if error is not None:
                raise GoalRejected(*error)
            if not self.bucket.take(g.t_recv):
                raise GoalRejected("flood", f"more than {self.bucket.rate:g} goals per second")
            x0, y0, x1, y1 = self.settings.goal_bounds
            p = np.asarray(g.point, float)
            if np.all(np.isfinite(p)) and not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
                raise GoalRejected("out_of_range", f"goal ({p[0]:.4g}, {p[1]:.4g}) is outside the "
                                   f"bounds [{x0:g}, {y0:g}, {x1:g}, {y1:g}] m")
        except GoalRejected as exc:
            return [self._rejected(g, exc.reason, str(exc))]
        if self.ref is None:
            self.early.append(g)
            return []
        return self._decide(g)

    def goal(self, point, stamp_ns: int) -> GoalEvent | None:
        """:meth:`receive`'s first answer (None: held for the first joint_states)."""
        events = self.receive(point, stamp_ns)
        return events[0] if events else None

    def _phi_now(self) -> float:
        """The orientation an (x, y) goal keeps: the one commanded last, else where the
        reference rests (the measured platform angle of the first state)."""
        if self.phi_cmd is not None:
            return self.phi_cmd
        return float(self.kin.pose(self.ref.q_goal)[2])

    def _complete(self, g: _Goal) -> np.ndarray:
        """The goal's pose: an (x, y) goal on a dof-3 robot takes the orientation kept (noted)."""
        if self.kin.pose_size == 3 and len(g.point) == 2 and all(math.isfinite(v) for v in g.point):
            g.point.append(self._phi_now())
            g.note = (f"orientation kept: phi = {g.point[2]:.6g} rad, the last commanded"
                      + (f"; {g.note}" if g.note else ""))
        return np.asarray(g.point, float)

    def _errors(self, p) -> tuple[float, float]:
        """(|E - p| m, |phi - p_phi| rad wrapped; 0 without an orientation) of the measured state."""
        e = self.kin.pose(self.x[:self.kin.n])
        d_phi = abs(wrap_angle(e[2] - p[2])) if len(p) > 2 else 0.0
        return float(np.linalg.norm(e[:2] - np.asarray(p[:2], float))), d_phi

    def _decide(self, g: _Goal) -> list[GoalEvent]:
        """Accept or reject a goal against the measured state (modes, reach, singularities, the
        model's prediction of the move); a goal where the robot rests is done at once."""
        p = self._complete(g)
        try:
            if self.fault is not None:
                raise GoalRejected(self.fault_reason, f"{self.fault}; goals are refused until the robot "
                                   "is back in its expected modes (pkm recover, docs/faults.md)")
            q = self.ref.validate_goal(p)
            want = self.modes_expected
            if want is not None and self.kin.other_assembly(self.kin.modes(q), want):
                raise GoalRejected("assembly_mode", f"goal {pose_text(p)} is in the other assembly "
                                   "mode: the move would cross a parallel singularity")
            there = self._already_there(p)
            if there is not None:
                self._commanded(p)
                err, d_phi = there
                turn = (f" and {math.degrees(d_phi):.3f} deg" if len(p) > 2 else "")
                return [self._event(0, "accepted", g, q_goal=q),
                        self._event(0, "done", g, t_done=self.k * self.h, error_m=round(err, 9),
                                    **({"error_rad": round(d_phi, 9)} if len(p) > 2 else {}),
                                    reason="already_there",
                                    why=f"E rests {err * 1e3:.2f} mm{turn} from the goal, "
                                    f"inside the goal band ({self.tolerance * 1e3:.2f} mm"
                                    + (f", {math.degrees(self._angle_band(self.tolerance)):.3f} deg"
                                       if len(p) > 2 else "") + "): no move")]
            if self.settings.check_modes:
                self._predict_modes(p)
            q = self.ref.queue_goal((self.k + 1) * self.h, p)
        except GoalRejected as exc:
            return [self._rejected(g, exc.reason, str(exc))]
        self._commanded(p)
        self.queued.append(g)
        return [self._event(0, "accepted", g, q_goal=q)]

    def _commanded(self, p) -> None:
        if len(p) > 2:
            self.phi_cmd = float(p[2])

    def _angle_band(self, band_m: float) -> float:
        """The orientation band (rad) of a position band: band / platform radius."""
        return band_m / self.kin.radius

    def _speed(self) -> float:
        """max |joint velocity| of the measured joints (rad/s, m/s of a P joint)."""
        if self.xm is None:
            return math.inf
        return float(np.abs(self.xm[self.kin.n_joints:]).max())

    def _already_there(self, p) -> tuple[float, float] | None:
        """(position, orientation error) if the robot rests (no move, every joint slower than
        REST_SPEED) within shaper.goal_tolerance of p (and the orientation within
        goal_tolerance / platform radius), else None."""
        if self.x is None or self.queued or self.active or self.ref.moving or self._speed() > REST_SPEED:
            return None
        err, d_phi = self._errors(p)
        ok = err <= self.tolerance and d_phi <= self._angle_band(self.tolerance)
        return (err, d_phi) if ok else None

    def _predict_modes(self, p) -> None:
        """GoalRejected ``mode_change`` when the model predicts that the move ends (1.5 s after
        its command, over the last 0.5 s) in other modes than the expected ones."""
        if self.x is None or self.modes_expected is None:
            return
        try:
            states = self.ref.predict_goal((self.k + 1) * self.h, p, self.x)
        except ArithmeticError:
            return                        # the model cannot tell: the measured modes will
        n = self.kin.n
        want, ends = self.modes_expected, [self.kin.modes(s[:n]) for s in states]
        if all(m != want for m in ends):
            e, m = self.kin.pose(states[-1][:n]), ends[-1]
            at = f"({e[0]:.3f}, {e[1]:.3f}) m" + (f", phi {e[2]:.3f} rad" if len(e) > 2 else "")
            raise GoalRejected("mode_change", f"the model predicts that the move to {pose_text(p)} "
                               f"ends at E = {at} in {self.kin.mode_text(m)}; the robot is in "
                               f"{self.kin.mode_text(want)}: the move would cross a singularity "
                               "and not come back")

    def expire(self) -> list[GoalEvent]:
        """Held goals still without a first joint_states after NOT_READY_S: rejected ``not_ready``."""
        now, held = self.clock(), self.early
        self.early = [g for g in held if now - g.t_recv <= NOT_READY_S]
        why = f"no joint_states received within {NOT_READY_S:g} s of the goal"
        return [self._rejected(g, "not_ready", why)
                for g in held if now - g.t_recv > NOT_READY_S]

    def rejected(self, point, stamp_ns: int, reason: str, why: str, frame_id: str = WORLD_FRAME) -> GoalEvent:
        """A goal message refused before it is a goal (a bad frame, NaN): its id and answer."""
        return self.receive(point, stamp_ns, frame_id, error=(reason, why))[0]

    def _rejected(self, g: _Goal, reason: str, why: str) -> GoalEvent:
        return self._event(1, "rejected", g, reason=reason, why=why)

    def _event(self, level, state, g: _Goal, **values) -> GoalEvent:
        self.stats[state] = self.stats.get(state, 0) + 1
        if g.note and state in ("accepted", "rejected"):
            values["note"] = g.note
        return GoalEvent(level, state, g.gid, list(g.point), g.stamp, values, g.frame)

    # ------------------------------------------------------------------ stop and recover
    def stop(self) -> tuple[bool, str, list[GoalEvent]]:
        """Stop (the ``stop`` service): queued goals and the move in progress are answered
        ``cancelled``; the move ends at rest in a shaped stop, a move to where the reference
        stands now (E of its actuated angles, in the measured assembly mode) designed from the
        measured state like a goal. While the realtime plant applies its safe stop the plant
        brings the robot to rest: nothing is planned against it, and the reference is set to
        where the robot is once the plant takes commands again. (success, message, events)."""
        if self.ref is None or self.x is None:
            return True, "nothing to stop: no joint_states yet", []
        goals = [g for g in list(self.queued) + self.active if g.gid != STOP_ID]
        e = self.kin.pose(self.x[:self.kin.n])
        if not goals and not self.ref.moving:
            return True, f"nothing to stop: no move in progress; E at {_at(e)}", []
        events = [self._event(0, "cancelled", g, reason="stopped", why="stop requested") for g in goals]
        self.ref.drop_queued()
        self.queued, self.active, self.awaiting, self.settle = deque(), [], deque(), {}
        ids = ", ".join(str(g.gid) for g in goals) or "none"
        if self.safe_stop is not None:
            self.rest_on_return = True
            return True, (f"the plant is applying its safe stop ({self.safe_stop}) and brings the robot to "
                          f"rest itself (E now at {_at(e)}); nothing planned against it; "
                          f"goals cancelled: {ids}; the reference holds where the robot is once the plant "
                          "takes commands again"), events
        p = self._stop_point()
        t = (self.k + 1) * self.h
        try:
            self.ref.queue_goal(t, p)
        except GoalRejected:
            p = e
            self.ref.queue_goal(t, p)
        self.queued.append(_Goal(STOP_ID, [float(v) for v in p], 0, WORLD_FRAME, self.clock()))
        self._commanded(p)
        return True, (f"stopping: goals cancelled: {ids}; a shaped stop designed from the state measured now "
                      f"brings the robot to rest at {_at(p)} (E now at {_at(e)})"), events

    def _stop_point(self) -> np.ndarray:
        """The pose where the reference's actuated values put the robot, in the measured
        assembly mode (E of the five-bar; the platform's pose of a planar robot)."""
        q = self.x[:self.kin.n]
        try:
            return self.kin.pose_of_actuated(self.r, q)
        except (KinematicsError, TypeError, IndexError):
            return self.kin.pose(q)

    def recover(self) -> tuple[bool, str]:
        """Take the measured modes as the expected ones (the ``recover`` service), at rest only;
        the next goals are solved in the measured branch. (success, message)."""
        if self.ref is None or self.x is None:
            return False, "no joint_states yet: nothing measured to recover from"
        speed = self._speed()
        if self.queued or self.active or self.ref.moving or speed > REST_SPEED:
            return False, (f"the robot is not at rest (max |joint speed| {speed:.3f} rad/s"
                           f"{', a move in progress' if self.active or self.ref.moving else ''}): "
                           "recover takes "
                           "the measured modes at rest only; stop (pkm stop) or wait, then recover")
        n = self.kin.n
        m, want = self.kin.modes(self.x[:n]), self.modes_expected
        e = self.kin.pose(self.x[:n])
        if m == want and self.fault is None:
            return True, ("nothing to recover: the measured modes are the expected ones "
                          f"({self.kin.mode_text(m)}); E at {_at(e)}")
        self.modes_expected, self.fault = m, None
        self.ref.rebase(self.x[:n])
        self.phi_cmd = None                  # an (x, y) goal keeps the orientation measured now
        return True, (f"took the measured modes as the expected ones: {self.kin.mode_text(m)} "
                      f"(were {self.kin.mode_text(want)}), at rest with E at "
                      f"{_at(e)}; goals reachable from there are accepted")

    # ------------------------------------------------------------------ the reference
    def step(self, k: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[GoalEvent], bool]:
        """The reference (r, r_dot) for state k, the goal events it caused, and whether the
        status changed (a new plan, new poles, a design, a move ended). Raises GoalRejected
        (scheduled design at a measured singular state: the caller holds the reference).

        x: the measured joint vector [positions, velocities] of every joint of the description
        (the five-bar's four angles; a planar robot's joints chain by chain); ValueError if it
        is not that long."""
        xm = np.asarray(x, float)
        x = self.kin.coordinates(xm)
        n = self.kin.n
        events: list[GoalEvent] = []
        restart = self.ref is not None and k < self.k
        if restart:                           # the plant restarted: what was asked for is gone
            events += [self._event(0, "cancelled", g, reason="plant_restarted", why="joint_states went "
                                   f"back from step {self.k} to {k}") for g in list(self.queued) + self.active
                       if g.gid != STOP_ID]
        back = self.rest_on_return and self.safe_stop is None
        if self.ref is None or restart or back:
            self.ref, self.queued, self.active = self.new_reference(x[:n]), deque(), []
            self.awaiting = deque()
            self.designs, self.n_designs, self.rest_on_return = deque(), 0, False
            self.phi_cmd = None
            if not back:
                self.modes_expected = self.kin.modes(x[:n])
            early, self.early = self.early, []
            self.x, self.xm = x, xm
            for g in early:                   # held for this state
                events += self._decide(g)
        if self.pending is not None and not self.ref.moving and not self.queued:
            self.config, self.refine_settings = self.pending
            self.ref.config, self.ref.refine_settings = self.pending
            self.pending = None
        if len(self.queued) > 1:              # goals that came together: the last one overtakes the others
            last = self.queued[-1]
            why = f"goal {last.gid} {pose_text(last.point)} replaced it"
            events += [self._event(0, "superseded", g, reason="superseded", by=last.gid, why=why)
                       for g in list(self.queued)[:-1] if g.gid != STOP_ID and last.gid != STOP_ID]
            self.ref.keep_last_queued()
            self.queued = deque([last])
        n, shown = len(self.ref.history), self._shown()
        r, rd = self.ref.sample(k * self.h, x)
        self.k, self.x, self.xm, self.r = k, x, xm, r
        for plan in self.ref.history[n:]:
            g = self.queued.popleft()
            events += [self._event(0, "superseded", old, reason="superseded", by=g.gid,
                                   why=f"goal {g.gid} {pose_text(g.point)} replaced it")
                       for old in self.active if old.gid != STOP_ID and g.gid != STOP_ID]
            if g.gid == STOP_ID:
                events += [self._event(0, "cancelled", old, reason="stopped", why="stop requested")
                           for old in self.active if old.gid != STOP_ID]
            self.active = [g]
            m0 = plan["moves"][0] if plan["moves"] else {}
            if "pending" in m0 or "design" in m0:
                self.awaiting.append(g)
            self.lengths = {g.gid: self._distance(g.point)}
            if g.gid != STOP_ID:
                events.append(self._event(0, "started", g, t_start=plan["t0"], step=k,
                                          wait_s=self.clock() - g.t_recv, plan=plan))
        while self.n_designs < len(self.ref.designs):
            events += self._designed(self.ref.designs[self.n_designs])
            self.n_designs += 1
        changed = bool(events) or self._shown() != shown
        fault = self._check_modes(x)
        if fault != self.fault:
            self.fault, changed = fault, True
            if fault is not None:
                events += [self._event(2, "failed", g, t_failed=k * self.h, reason="mode", why=fault)
                           for g in self.active if g.gid != STOP_ID]
                self.active, self.settle = [], {}
        if self.active and not self.ref.moving and k * self.h >= self.ref.last_impulse_time():
            events += self._settling(k, x)
            changed = changed or not self.active
        return r, rd, events, changed

    def _distance(self, p) -> float:
        """The measured pose's distance to p: |E - p| (m), with the orientation's error times
        the platform radius for a pose with an orientation (the homogenised move length)."""
        err, d_phi = self._errors(p)
        return float(math.hypot(err, d_phi * self.kin.radius))

    def _check_modes(self, x) -> str | None:
        """None while the measured modes are the expected ones (or the robot is crossing at
        speed during a move), else what changed; the fault, once raised, lasts until back."""
        m, want = self.kin.modes(x[:self.kin.n]), self.modes_expected
        if m == want:
            return None
        if self.fault is None and self.active and self._speed() > REST_SPEED:
            return None                        # a transient crossing while a move runs
        if self.kin.other_assembly(m, want):
            self.fault_reason = "assembly_mode"
            return f"assembly mode changed: {self.kin.assembly_text(m)}, expected {want[0]:+d}"
        self.fault_reason = "working_mode"
        return ("working mode changed: (" + ", ".join(f"{v:+d}" for v in m[1:]) + "), expected "
                f"{tuple(want[1:])}")

    def _settling(self, k: int, x) -> list[GoalEvent]:
        """The latest goal ends: done once E has stayed in its band for settle_time, failed
        after move_timeout (a stop's own move ends silently)."""
        t = k * self.h
        g = self.active[-1]
        band = max(self.tolerance, 0.02 * self.lengths.get(g.gid, 0.0))
        err, d_phi = self._errors(g.point)
        turn = len(g.point) > 2
        if err <= band and d_phi <= self._angle_band(band):
            self.settle.setdefault(g.gid, t)
            if t - self.settle[g.gid] < self.settle_s - 1e-12:
                return []
            out = [self._event(0, "done", g, t_done=t, error_m=round(err, 9),
                               **({"error_rad": round(d_phi, 9)} if turn else {}))]
            self.modes_expected = self.kin.modes(x[:self.kin.n])    # the robot at rest on its goal
        else:
            self.settle.pop(g.gid, None)
            if t - self.ref.last_impulse_time() <= self.timeout_s:
                return []
            why = (f"E is {err * 1e3:.2f} mm" + (f" and {math.degrees(d_phi):.3f} deg" if turn else "")
                   + f" from the goal {self.timeout_s:g} s after the command ended "
                   f"(band {band * 1e3:.2f} mm"
                   + (f", {math.degrees(self._angle_band(band)):.3f} deg" if turn else "") + ")")
            out = [self._event(2, "failed", g, t_failed=t, reason="not_settled", why=why)]
        self.active, self.settle = [], {}
        return [] if g.gid == STOP_ID else out

    def _shown(self):
        h = self.ref.history if self.ref is not None else []
        return len(h), len(h[-1]["moves"][-1]["poles"]) if h else 0

    def _designed(self, report: dict) -> list[GoalEvent]:
        """The ``designed`` answer of the goal whose design this is (none for a goal already
        ended, superseded or cancelled, nor for a stop's move)."""
        fut = self.designs.popleft() if self.designs else None
        t_done = getattr(fut, "t_done", None)
        design_ms = (t_done - fut.t_recv) * 1e3 if t_done is not None else report.get("design_ms")
        self.last_design = dict(report, design_ms=round(float(design_ms), 3),
                                solve_ms=report.get("design_ms"))
        g = self.awaiting.popleft() if self.awaiting else None
        if g is None or g.gid == STOP_ID or g not in self.active:
            return []
        fell_back = report["status"] == "fallback"
        return [self._event(1 if fell_back else 0, "designed", g, design=self.last_design,
                            design_ms=self.last_design["design_ms"], pre_predicted_pct=report["pre_pct"],
                            fallback=fell_back, reason_design=report["reason"])]

    # ------------------------------------------------------------------ status
    def level(self) -> tuple[int, str]:
        """(level, text) of shaper/status: ERROR with the fault, else OK with the settings."""
        return (2, f"fault: {self.fault}") if self.fault else (0, describe(self.config))

    def status(self) -> dict:
        last = self.ref.history[-1] if self.ref is not None and self.ref.history else None
        mv = last["moves"][-1] if last else {}
        c, rs = self.config, self.refine_settings
        values = {"family": c.family, "modes": c.modes, "design": c.design, "profile": c.profile,
                  "fault": self.fault, "modes_expected": self.modes_expected,
                  "options": c.options, "control_rate": 1.0 / self.h,
                  "moving": bool(self.ref and self.ref.moving), "step": self.k,
                  "poles": (mv.get("poles") or [[]])[-1],
                  "impulses": {k: mv.get(k) for k in ("t0", "times_s", "amplitudes")},
                  "goals": self.stats,
                  "design_budget": {"max_evaluations": rs.max_evaluations, "lead_s": rs.lead_s,
                                    "budget_ms": rs.budget_ms}}
        values["goal_modes"] = self._goal_modes()
        if self.phi_cmd is not None:
            values["phi_commanded"] = self.phi_cmd
        if self.last_design is not None:
            values["last_design"] = {k: self.last_design.get(k) for k in (
                "status", "reason", "evaluations", "design_ms", "solve_ms", "pre_pct", "pre_seed_pct",
                "residual_energy_J", "t0")}
        return values

    def _goal_modes(self) -> list[dict]:
        """Every mode of the robot where the reference rests (its last goal), by frequency:
        [{label, f_hz, zeta}] (the five-bar's two, a 3-RRR's three); [] near a singularity."""
        if self.ref is None:
            return []
        key = self.ref.q_goal.tobytes()
        if self._modes_at is None or self._modes_at[0] != key:
            try:
                ms = [{"label": m.label, "f_hz": float(m.f_hz), "zeta": float(m.zeta)}
                      for m in self.ref._modes(self.ref.q_goal)]
            except (ArithmeticError, ValueError):
                ms = []
            self._modes_at = (key, sorted(ms, key=lambda m: m["f_hz"]))
        return self._modes_at[1]
