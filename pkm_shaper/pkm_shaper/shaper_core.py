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

Modes: the core tracks the assembly mode (sign of sin(phi1 - phi2)) and the working mode
(sign of sin(theta_j - phi_j) per chain) of the measured state against the expected ones:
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
only at the sample where its first impulse is due. Settings are validated with the full
parameter name in every error.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from pkm_msgs_py.errors import ParameterError
from pkm_msgs_py.protocol import TokenBucket
from pkm_msgs_py.robot import RobotDescription
from pkm_plant.health import modes_of
from pkm_plant.kinematics import end_effector, inverse_kinematics
from pkm_shaper.model_based import RefineSettings
from pkm_shaper.planning import DESIGNS, FAMILIES, MODE_SETS, GoalRejected, PlanningError, ShapedReference, \
    ShaperConfig, parse_profile, run_now
from pkm_shaper.shapers import SHAPERS

__all__ = ["ShaperCore", "GoalEvent", "SETTINGS", "config_of", "refine_settings_of", "describe"]

REST_SPEED = 0.05    # rad/s: below this on every joint the robot is at rest (mode checks)
NOT_READY_S = 5.0    # s a goal that came before the first joint_states waits for it
# Parameters that can change while the graph runs (from the next goal on).
SETTINGS = ("shaper.family", "shaper.modes", "shaper.design", "shaper.profile", "shaper.v_tol",
            "shaper.design_max_evaluations", "shaper.design_budget_ms")


@dataclass
class GoalEvent:
    """One goal/status answer: level (0 OK, 1 WARN), state, goal id, point, stamp, values."""

    level: int
    state: str
    gid: int | None
    point: list
    stamp_ns: int
    values: dict = field(default_factory=dict)

    @property
    def text(self) -> str:
        t = f"goal {self.gid or ''} ({self.point[0]:.4g}, {self.point[1]:.4g}) {self.state}"
        return t + (f": {self.values['reason']}: {self.values['why']}" if "why" in self.values else "")


def config_of(v) -> ShaperConfig:
    """The planner's settings from the parameter values; ParameterError names the parameter."""
    for name, choices in (("shaper.family", FAMILIES), ("shaper.modes", MODE_SETS),
                          ("shaper.design", DESIGNS)):
        if v[name] not in choices:
            raise ParameterError(f"{name} = {v[name]!r}: expected one of {', '.join(choices)}")
    fam = v["shaper.family"]
    takes_v_tol = fam in SHAPERS and SHAPERS[fam].takes_v_tol
    try:
        parse_profile(v["shaper.profile"])
        return ShaperConfig(family=fam, modes=v["shaper.modes"], design=v["shaper.design"],
                            profile=v["shaper.profile"],
                            options={"v_tol": v["shaper.v_tol"]} if takes_v_tol else {})
    except PlanningError as exc:
        raise ParameterError(f"shaper.profile: {exc}") from None


def refine_settings_of(v) -> RefineSettings:
    """The model-based design's budget: the lead is design_budget_ms in both modes (so that
    lockstep and offline agree); the wall-clock limit applies in realtime only."""
    budget = float(v["shaper.design_budget_ms"])
    try:
        return RefineSettings(max_evaluations=int(v["shaper.design_max_evaluations"]), lead_s=budget / 1e3,
                              budget_ms=budget if v.get("plant.mode") == "realtime" else None)
    except ValueError as exc:
        raise ParameterError(f"shaper.design_max_evaluations / shaper.design_budget_ms: {exc}") from None


def describe(c: ShaperConfig) -> str:
    return f"shaper {c.family}, modes {c.modes}, design {c.design}, profile {c.profile}"


class ShaperCore:
    """Goals, the shaped reference and the goal events of one shaper (no ROS)."""

    def __init__(self, robot: RobotDescription, values: dict, submit=None, clock=time.monotonic):
        self.robot, self.values, self.clock = robot, dict(values), clock
        self.h = 1.0 / float(values["graph.control_rate"])
        self.bounds = list(values["shaper.goal_bounds"])
        b = self.bounds
        if len(b) != 4 or not (b[0] < b[2] and b[1] < b[3]):
            raise ParameterError(f"shaper.goal_bounds = {b}: expected [xmin, ymin, xmax, ymax] with "
                                 "xmin < xmax, ymin < ymax")
        self.config, self.refine_settings = config_of(self.values), refine_settings_of(self.values)
        rate = float(values["shaper.max_goal_rate"])
        self.bucket = TokenBucket(rate, rate)
        self._submit_fn = submit
        self.queued: deque = deque()     # accepted, not applied: (gid, point, stamp, t_recv)
        self.active: list = []           # applied, not done: (gid, point, stamp, t0)
        self.designs: deque = deque()    # futures of designs not yet announced
        self.ref, self.k, self.pending, self.n_goals, self.n_designs = None, -1, None, 0, 0
        self.stats: dict[str, int] = {}
        self.last_design: dict | None = None
        self.tolerance = float(values.get("shaper.goal_tolerance", 5e-4))
        self.settle_s = float(values.get("shaper.settle_time", 0.2))
        self.timeout_s = float(values.get("shaper.move_timeout", 10.0))
        self.modes_expected: tuple | None = None      # from the first state seen
        self.fault: str | None = None
        self.settle: dict = {}           # gid -> time E entered (and stayed in) its band
        self.lengths: dict = {}          # gid -> distance of E to the goal when the move started
        self.fault_reason = "assembly_mode"
        self._seen: deque = deque(maxlen=4096)      # keys of the goals taken (both subscriptions)
        self.early: list = []                       # goals before the first state: (point, stamp, t_recv)

    # ------------------------------------------------------------------ settings
    def check(self, changes: dict) -> tuple:
        """The (config, refine settings) the changed values would give; ParameterError."""
        v = dict(self.values, **changes)
        return config_of(v), refine_settings_of(v)

    def change(self, changes: dict) -> None:
        """Take new settings from the next goal on (once no move is placing impulses)."""
        self.pending = self.check(changes)
        self.values.update(changes)

    # ------------------------------------------------------------------ the planner
    def new_reference(self, q) -> ShapedReference:
        return ShapedReference(self.robot, self.config, q, control_rate=1.0 / self.h,
                               refine_settings=self.refine_settings, submit=self._submit)

    def _submit(self, fn, *args):
        """Run a design on the node's worker (or here); remember when its goal arrived."""
        t_recv = self.queued[0][3] if self.queued else self.clock()
        if self._submit_fn is None:
            fut = run_now(fn, *args)
        else:
            fut = self._submit_fn(fn, *args)
        fut.t_recv = t_recv
        self.designs.append(fut)
        return fut

    def warm_up(self) -> None:
        """Plan and sample one small move (and its design) now, so that the first goal does
        not wait for the compiled kernels to load."""
        x = np.concatenate([inverse_kinematics(self.robot, self.robot.home), np.zeros(4)])
        ref = self.new_reference(x[:4])
        try:
            ref.queue_goal(0.0, np.asarray(self.robot.home) + (0.01, 0.0))
            for k in range(0, 2000, 5):
                ref.sample(k * 1e-3, x)
        except ValueError:
            pass
        self.designs.clear()

    # ------------------------------------------------------------------ goals
    def duplicate(self, key) -> bool:
        """True when a goal with this key (stamp, frame, point) came already: a goal published
        to both goal subscriptions (transient-local and volatile) counts once."""
        if key in self._seen:
            return True
        self._seen.append(key)
        return False

    def goal(self, point, stamp_ns: int) -> GoalEvent | None:
        """Check a goal (point: two floats); accepted goals are applied at the next state. A
        goal that arrives before the first joint_states (a realtime plant's states reach the
        shaper a moment after its goal subscription is up) is held and decided at the first
        state, or rejected ``not_ready`` by :meth:`expire`: None then, the answer comes later."""
        now = self.clock()
        pt = [float(v) for v in point]
        try:
            if not self.bucket.take(now):
                raise GoalRejected("flood", f"more than {self.bucket.rate:g} goals per second")
            x0, y0, x1, y1 = self.bounds
            p = np.asarray(pt, float)
            if np.all(np.isfinite(p)) and not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
                raise GoalRejected("out_of_range", f"goal ({p[0]:.4g}, {p[1]:.4g}) is outside the "
                                   f"bounds [{x0:g}, {y0:g}, {x1:g}, {y1:g}] m")
        except GoalRejected as exc:
            return self.rejected(pt, stamp_ns, exc.reason, str(exc))
        if self.ref is None:
            self.early.append((pt, stamp_ns, now))
            return None
        return self._decide(pt, stamp_ns, now)

    def _decide(self, pt: list, stamp_ns: int, t_recv: float) -> GoalEvent:
        """Accept or reject a goal against the measured state (modes, reach, singularities)."""
        p = np.asarray(pt, float)
        try:
            if self.fault is not None:
                raise GoalRejected(self.fault_reason, f"{self.fault}; goals are refused until the robot "
                                   "is back in its expected modes (docs/faults.md)")
            asm = modes_of(self.ref.validate_goal(p))[0]
            if self.modes_expected is not None and asm != self.modes_expected[0]:
                raise GoalRejected("assembly_mode", f"goal ({p[0]:.4g}, {p[1]:.4g}) is in the other assembly "
                                   "mode: the move would cross a parallel singularity")
            q = self.ref.queue_goal((self.k + 1) * self.h, p)
        except GoalRejected as exc:
            return self.rejected(pt, stamp_ns, exc.reason, str(exc))
        self.n_goals += 1
        self.queued.append((self.n_goals, pt, stamp_ns, t_recv))
        return self._event(0, "accepted", self.n_goals, pt, stamp_ns, q_goal=q)

    def expire(self) -> list[GoalEvent]:
        """Held goals still without a first joint_states after NOT_READY_S: rejected ``not_ready``."""
        now, held = self.clock(), self.early
        self.early = [g for g in held if now - g[2] <= NOT_READY_S]
        return [self.rejected(pt, stamp, "not_ready", f"no joint_states received within {NOT_READY_S:g} s "
                              "of the goal") for pt, stamp, t in held if now - t > NOT_READY_S]

    def rejected(self, point, stamp_ns: int, reason: str, why: str) -> GoalEvent:
        return self._event(1, "rejected", None, list(point), stamp_ns, reason=reason, why=why)

    def _event(self, level, state, gid, point, stamp, **values) -> GoalEvent:
        self.stats[state] = self.stats.get(state, 0) + 1
        return GoalEvent(level, state, gid, point, stamp, values)

    # ------------------------------------------------------------------ the reference
    def step(self, k: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[GoalEvent], bool]:
        """The reference (r, r_dot) for state k, the goal events it caused, and whether the
        status changed (a new plan, new poles, a design, a move done). Raises GoalRejected
        (scheduled design at a measured singular state: the caller holds the reference)."""
        events: list[GoalEvent] = []
        if self.ref is None or k < self.k:
            self.ref, self.queued, self.active = self.new_reference(x[:4]), deque(), []
            self.designs, self.n_designs = deque(), 0
            self.modes_expected = modes_of(x[:4])
            early, self.early = self.early, []
            events += [self._decide(pt, stamp, t) for pt, stamp, t in early]     # held for this state
        if self.pending is not None and not self.ref.moving and not self.queued:
            self.config, self.refine_settings = self.pending
            self.ref.config, self.ref.refine_settings = self.pending
            self.pending = None
        n, shown = len(self.ref.history), self._shown()
        r, rd = self.ref.sample(k * self.h, x)
        self.k = k
        for plan in self.ref.history[n:]:
            gid, pt, stamp, t_recv = self.queued.popleft()
            self.active.append((gid, pt, stamp, plan["t0"]))
            self.lengths[gid] = float(np.linalg.norm(np.asarray(pt) - end_effector(self.robot, x[:4])))
            events.append(self._event(0, "started", gid, pt, stamp, t_start=plan["t0"], step=k,
                                      wait_s=self.clock() - t_recv, plan=plan))
        while self.n_designs < len(self.ref.designs):
            events.append(self._designed(self.ref.designs[self.n_designs]))
            self.n_designs += 1
        changed = bool(events) or self._shown() != shown
        fault = self._check_modes(x)
        if fault != self.fault:
            self.fault, changed = fault, True
            if fault is not None:
                events += [self._event(2, "failed", gid, pt, stamp, t_failed=k * self.h, reason="mode",
                                       why=fault) for gid, pt, stamp, _ in self.active]
                self.active, self.settle = [], {}
        if self.active and not self.ref.moving and k * self.h >= self.ref.last_impulse_time():
            events += self._settling(k, x)
            changed = changed or not self.active
        return r, rd, events, changed

    def _check_modes(self, x) -> str | None:
        """None while the measured modes are the expected ones (or the robot is crossing at
        speed during a move), else what changed; the fault, once raised, lasts until back."""
        m, want = modes_of(x[:4]), self.modes_expected
        if m == want:
            return None
        if self.fault is None and self.active and float(np.abs(x[4:]).max()) > REST_SPEED:
            return None                        # a transient crossing while a move runs
        if m[0] != want[0]:
            self.fault_reason = "assembly_mode"
            return f"assembly mode changed: sign(sin(phi1 - phi2)) = {m[0]:+d}, expected {want[0]:+d}"
        self.fault_reason = "working_mode"
        return f"working mode changed: ({m[1]:+d}, {m[2]:+d}), expected {want[1:]}"

    def _settling(self, k: int, x) -> list[GoalEvent]:
        """All active goals end with the last one (superposed moves end together): done once E
        has stayed in the last goal's band for settle_time, failed after move_timeout."""
        t = k * self.h
        gid_last, pt_last = self.active[-1][0], self.active[-1][1]
        band = max(self.tolerance, 0.02 * self.lengths.get(gid_last, 0.0))
        err = float(np.linalg.norm(end_effector(self.robot, x[:4]) - np.asarray(pt_last, float)))
        if err <= band:
            self.settle.setdefault(gid_last, t)
            if t - self.settle[gid_last] < self.settle_s - 1e-12:
                return []
            out = [self._event(0, "done", gid, pt, stamp, t_done=t, error_m=round(err, 9))
                   for gid, pt, stamp, _ in self.active]
            self.modes_expected = modes_of(x[:4])          # the robot at rest on its goal
        else:
            self.settle.pop(gid_last, None)
            if t - self.ref.last_impulse_time() <= self.timeout_s:
                return []
            why = (f"E is {err * 1e3:.2f} mm from the goal {self.timeout_s:g} s after the command ended "
                   f"(band {band * 1e3:.2f} mm)")
            out = [self._event(2, "failed", gid, pt, stamp, t_failed=t, reason="not_settled", why=why)
                   for gid, pt, stamp, _ in self.active]
        self.active, self.settle = [], {}
        return out

    def _shown(self):
        h = self.ref.history if self.ref is not None else []
        return len(h), len(h[-1]["moves"][-1]["poles"]) if h else 0

    def _designed(self, report: dict) -> GoalEvent:
        fut = self.designs.popleft() if self.designs else None
        t_done = getattr(fut, "t_done", None)
        design_ms = (t_done - fut.t_recv) * 1e3 if t_done is not None else report.get("design_ms")
        self.last_design = dict(report, design_ms=round(float(design_ms), 3),
                                solve_ms=report.get("design_ms"))
        gid, pt, stamp = next(((g, p, st) for g, p, st, t0 in self.active if t0 == report["t0"]),
                              (None, [float("nan")] * 2, 0))
        fell_back = report["status"] == "fallback"
        return self._event(1 if fell_back else 0, "designed", gid, pt, stamp, design=self.last_design,
                           design_ms=self.last_design["design_ms"], pre_predicted_pct=report["pre_pct"],
                           fallback=fell_back, reason_design=report["reason"])

    # ------------------------------------------------------------------ status
    def level(self) -> tuple[int, str]:
        """(level, text) of shaper/status: ERROR with the fault, else OK with the settings."""
        return (2, f"fault: {self.fault}") if self.fault else (0, describe(self.config))

    def status(self) -> dict:
        last = self.ref.history[-1] if self.ref is not None and self.ref.history else None
        mv = last["moves"][-1] if last else {}
        c, rs = self.config, self.refine_settings
        values = {"family": c.family, "modes": c.modes, "design": c.design, "profile": c.profile,
                  "fault": self.fault,
                  "options": c.options, "control_rate": 1.0 / self.h,
                  "moving": bool(self.ref and self.ref.moving), "step": self.k,
                  "poles": (mv.get("poles") or [[]])[-1],
                  "impulses": {k: mv.get(k) for k in ("t0", "times_s", "amplitudes")},
                  "goals": self.stats,
                  "design_budget": {"max_evaluations": rs.max_evaluations, "lead_s": rs.lead_s,
                                    "budget_ms": rs.budget_ms}}
        if self.last_design is not None:
            values["last_design"] = {k: self.last_design.get(k) for k in (
                "status", "reason", "evaluations", "design_ms", "solve_ms", "pre_pct", "pre_seed_pct",
                "residual_energy_J", "t0")}
        return values
