"""Reference planning: unshaped references, where the poles come from, and the shaped
reference source that the shaper node and the offline runner share.

A *move* takes E from the previous goal to a new goal. Its unshaped reference (in the
actuated angles) is a ``step`` (P2P), a ``multistep:N`` (Mu-St: N sub-steps to IK points on
the Cartesian line spaced equally in actuated-joint distance, each issued when the previous
one's shaper has finished, each shaped with the poles of its own sub-move) or a ``ramp:T``
(velocity-level: the joint targets ramp linearly over T s). Its shaper is the product
(convolution) of one single-mode shaper per selected mode (``low``, ``high`` or ``all``),
designed from the poles at a configuration:

* ``initial`` (IVS): the move's start point; ``mean`` (MVS): the Cartesian mid-point of the
  move (not an average of pole sets); ``final`` (FVS): the goal point;
* ``swept``: the poles sampled at 21 points along the whole Cartesian line; each mode's
  shaper is designed at the geometric mean of the frequencies it sweeps with the lowest
  damping seen, and an SI shaper covers the swept band (widened by ``band_margin``,
  default 1.05) so that V <= v_tol wherever the move takes the poles;
* ``scheduled``: recomputed from the measured configuration while the move runs. The first
  impulse is placed at the move's start with the design of the measured state then; when
  the time of impulse i is reached, the design is recomputed from the state measured at
  that moment, impulse i takes that design's amplitude A_i, and impulse i+1 is scheduled
  after that design's spacing t_{i+1} - t_i. **Amplitudes:** the last impulse takes
  1 - sum(A_0 .. A_{n-2}), so the amplitudes sum to one exactly and the reference ends
  on the goal whatever the poles did in between.

New goals during a move are superposed (the shaped reference is linear in the step), not
restarts: each move contributes sum_i A_i u(t - t_i) of its own unshaped increment u.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pkm_msgs_py.robot import RobotDescription
from pkm_plant.kinematics import KinematicsError, end_effector, inverse_kinematics, inverse_kinematics_many
from pkm_plant.singularity import SingularityError, check_configuration
from pkm_shaper.modal import MODE_LABELS, ModalError, modes, modes_many
from pkm_shaper.model_based import DesignProblem, DesignResult, RefineSettings, refine
from pkm_shaper.names import DESIGNS, FAMILIES, MODE_SETS
from pkm_shaper.shapers import SHAPERS, ImpulseSequence, ShaperError
from pkm_shaper.signals import PiecewiseLinear, shape

__all__ = [
    "ShaperError",
    "ShaperConfig",
    "PlanningError",
    "GoalRejected",
    "ShapedReference",
    "Design",
    "DESIGN_TABLE",
    "parse_profile",
    "DESIGNS",
    "MODE_SETS",
    "FAMILIES",
]


PREDICT_DT = 2e-3    # s: the step of the prediction that checks a goal's modes (predict_goal)


class PlanningError(ValueError):
    """A bad planning setting (family, modes, design, profile); the message names it."""


class GoalRejected(ValueError):
    """A goal the planner will not accept; ``reason`` is one of unreachable, singular, nan,
    out_of_range, frame; the message says why."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def parse_profile(profile: str) -> tuple[str, float]:
    """``step`` -> ("step", 0); ``multistep:N`` -> ("multistep", N); ``ramp:T`` -> ("ramp", T)."""
    kind, _, arg = profile.partition(":")
    if kind == "step" and not arg:
        return "step", 0.0
    try:
        val = float(arg)
    except ValueError:
        val = float("nan")
    if kind == "multistep" and math.isfinite(val) and val == int(val) and 1 <= val <= 50:
        return "multistep", int(val)
    if kind == "ramp" and math.isfinite(val) and 0 < val <= 60:
        return "ramp", val
    raise PlanningError(
        f"profile = {profile!r}: expected step, multistep:N (N = 1..50) or ramp:T (0 < T <= 60 s)"
    )


@dataclass(frozen=True)
class ShaperConfig:
    """Which shaper, from which poles, on which unshaped reference."""

    family: str = "zv"
    modes: str = "all"
    design: str = "mean"
    profile: str = "step"
    options: dict = field(default_factory=dict)  # family options, e.g. {"v_tol": 0.05}

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise PlanningError(f"shaper = {self.family!r}: expected one of {', '.join(FAMILIES)}")
        if self.modes not in MODE_SETS:
            raise PlanningError(f"modes = {self.modes!r}: expected one of {', '.join(MODE_SETS)}")
        if self.design not in DESIGNS:
            raise PlanningError(f"design = {self.design!r}: expected one of {', '.join(DESIGNS)}")
        kind, _ = parse_profile(self.profile)
        allowed = DESIGN_TABLE[self.design].profiles
        if kind not in allowed:
            raise PlanningError(f"profile = {self.profile!r}: the {self.design} design takes a "
                                f"{' or a '.join(allowed)} profile")

    @property
    def shaped(self) -> bool:
        return self.family != "none"


def _selected(ms, which: str):
    return [m for m in ms if which == "all" or m.label == which]


class _Move:
    """One move's contribution: its unshaped increment and its (static or scheduled) shaper."""

    def __init__(
        self,
        t0: float,
        increment: PiecewiseLinear,
        seq: ImpulseSequence | None,
        scheduled_n: int = 0,
        design_q=None,
        poles=None,
    ):
        self.t0 = t0
        self.u = increment
        self.seq = seq
        self.scheduled_n = scheduled_n  # impulses still to place (scheduled design)
        self.placed_t: list[float] = []
        self.placed_a: list[float] = []
        self.next_t = t0
        self.poles = poles or []
        self.design_q = design_q
        self.pending: _Pending | None = None


class _Pending:
    """A refined move whose impulses are being designed: applied at ``t_resolve`` at the latest."""

    def __init__(self, t0: float, increment: PiecewiseLinear, t_resolve: float, duration: float, future,
                 seed: ImpulseSequence | None = None):
        self.t0, self.increment, self.t_resolve, self.duration = t0, increment, t_resolve, duration
        self.future, self.seed = future, seed
        self.plan: dict | None = None


class _Done:
    """A future that is already done (the design ran in the caller's thread), and when."""

    def __init__(self, value):
        self._value, self.t_done = value, time.monotonic()

    def result(self, timeout=None):
        return self._value

    def done(self) -> bool:
        return True


def run_now(fn, *args):
    """The default ``submit`` of :class:`ShapedReference`: run the design here, now."""
    return _Done(fn(*args))


class ShapedReference:
    """The shaped reference of the actuated angles, built goal by goal.

    The same object answers the offline runner (``segment`` / ``sample``) and the shaper
    node (``add_goal``, ``sample``, ``status``), so graph and offline runs agree.
    """

    def __init__(self, robot: RobotDescription, config: ShaperConfig, q_initial, t0: float = 0.0, *,
                 control_rate: float | None = None, refine_settings: RefineSettings | None = None,
                 submit=None):
        """control_rate: the control timing the ``refined`` design predicts (None: continuous
        PD); refine_settings: its budget; submit(fn, problem) -> a future (``result()``)
        runs the design elsewhere (the shaper node: a worker thread); default: here, now."""
        self.robot = robot
        self.config = config
        self.control_rate = control_rate
        self.refine_settings = refine_settings or RefineSettings()
        self._submit = submit or run_now
        self._pending: list[_Pending] = []  # refined moves whose design is not final yet
        self.designs: list[dict] = []  # every model-based design made: its report
        self.q_goal = np.asarray(q_initial, float).copy()
        self.point_goal = None
        self._base = PiecewiseLinear.constant(self._act(self.q_goal))
        self._static = self._base  # sum of every fully known contribution
        self._moves: list[_Move] = []  # moves with impulses still to place
        self.history: list[dict] = []  # every move planned: times, amplitudes, poles
        self._queued: list[tuple[float, np.ndarray]] = []  # goals accepted, applied at a sample
        self.working_mode: tuple[int, int] | None = None  # IK branch of the goals (None: the robot's)

    # ------------------------------------------------------------------ the robot's kinematics
    # The five-bar's; a planar model's subclass (pkm_shaper.planar_planning) overrides these.
    n_actuated = 2                 # channels of the reference
    _refine = staticmethod(refine)  # the model-based design's solve (problem, settings) -> DesignResult
    point_size = 2                 # numbers of a goal
    predict_dt = PREDICT_DT        # s: the step of predict_goal's prediction
    mode_labels = MODE_LABELS

    def _act(self, q) -> np.ndarray:
        """The actuated joint values of configuration q (..., 4) (the channels of the reference)."""
        return np.asarray(q, float)[..., [0, 2]]

    def _q_of(self, x) -> np.ndarray:
        """The configuration of a state x = [q, qd]."""
        return np.asarray(x[:4], float)

    def _ik(self, point, near) -> np.ndarray:
        """IK of a point in the goals' working mode, continuous with ``near``."""
        return inverse_kinematics(self.robot, point, self.working_mode, near=near)

    def _check(self, q, what: str) -> None:
        check_configuration(self.robot, q, what)

    def _point(self, q) -> np.ndarray:
        return end_effector(self.robot, q)

    def _ik_many(self, points) -> tuple[np.ndarray, np.ndarray]:
        return inverse_kinematics_many(self.robot, points, self.working_mode)

    def _modes(self, q):
        return modes(self.robot, q, shapes=False)

    def _modes_many(self, points) -> dict:
        return modes_many(self.robot, points)

    def _goal_text(self, p) -> str:
        return f"goal ({p[0]:.4g}, {p[1]:.4g})"

    # ------------------------------------------------------------------ goals
    def validate_goal(self, point) -> np.ndarray:
        """IK of the goal continuous with the last goal; GoalRejected with the reason."""
        p = np.asarray(point, float)
        n = self.point_size
        if p.shape != (n,) or not np.all(np.isfinite(p)):
            count = {2: "two", 3: "three"}.get(n, str(n))
            raise GoalRejected("nan", f"goal {np.asarray(point).tolist()} is not {count} finite numbers")
        try:
            q = self._ik(p, self.q_goal)
        except KinematicsError as exc:
            raise GoalRejected("unreachable", str(exc)) from None
        try:
            self._check(q, self._goal_text(p))
        except SingularityError as exc:
            raise GoalRejected("singular", str(exc)) from None
        return q

    def queue_goal(self, t: float, point) -> np.ndarray:
        """Validate a goal now and apply it at the first sample at or after time t.

        This is what the shaper node does with a goal message (the move starts at the next
        joint state it answers) and what the offline runner does with ``goal_time``.
        Returns the goal's joint configuration; raises GoalRejected.
        """
        q = self.validate_goal(point)
        self._queued.append((float(t), np.asarray(point, float)))
        return q

    def _apply_queued(self, t: float, x) -> None:
        while self._queued and self._queued[0][0] <= t + 1e-12:
            _, pt = self._queued.pop(0)
            self.add_goal(t, pt, x)

    def _design_swept(self, p_a, p_b) -> tuple[ImpulseSequence, list]:
        pts = (
            np.asarray(p_a, float)[None]
            + np.linspace(0.0, 1.0, 21)[:, None] * (np.asarray(p_b, float) - np.asarray(p_a, float))[None]
        )
        mm = self._modes_many(pts)
        opts = dict(self.config.options)
        margin = float(opts.pop("band_margin", 1.05))
        fam = SHAPERS[self.config.family]
        seq, poles = None, []
        for lab in self.mode_labels:
            if self.config.modes not in ("all", lab):
                continue
            f, z = mm[f"f_{lab}"], mm[f"zeta_{lab}"]
            if not np.all(np.isfinite(f)):
                raise GoalRejected(
                    "singular",
                    "the line to the goal crosses a configuration without "
                    "all its oscillatory modes; no swept design",
                )
            fc = float(np.sqrt(f.min() * f.max()))
            kw = dict(opts)
            if self.config.family == "si":
                kw["band"] = (float(f.min()) / fc / margin, float(f.max()) / fc * margin)
            s = fam.function(2 * np.pi * fc, float(z.min()), **kw)
            seq = s if seq is None else seq.convolve(s)
            poles.append((lab, fc, float(z.min()), float(f.min()), float(f.max())))
        return seq, poles

    def _design(self, q) -> tuple[ImpulseSequence, list]:
        factors, poles = self._factors(q)
        seq = factors[0]
        for s in factors[1:]:
            seq = seq.convolve(s)
        return seq, poles

    def _factors(self, q) -> tuple[list[ImpulseSequence], list]:
        """One single-mode sequence per selected mode at configuration q, and the poles."""
        try:
            ms = _selected(self._modes(q), self.config.modes)
        except ModalError as exc:
            raise GoalRejected("singular", str(exc)) from None
        fam = SHAPERS[self.config.family]
        return ([fam.function(m.omega_n, m.zeta, **self.config.options) for m in ms],
                [(m.label, m.f_hz, m.zeta) for m in ms])

    def add_goal(self, t: float, point, x_measured=None, sequence: ImpulseSequence | None = None) -> dict:
        """Plan a move to ``point`` starting at time t; returns its plan (times, amplitudes, poles).

        sequence: an impulse sequence to use instead of designing one (e.g. a sequence
        refined offline on the model); it shapes the whole move (step or ramp profile).
        Raises GoalRejected (reason, message) for a bad goal; nothing changes then.
        """
        q_goal = self.validate_goal(point)
        p_goal = np.asarray(point, float)
        q_from = self.q_goal.copy()
        p_from = self.point_goal if self.point_goal is not None else self._point(q_from)
        kind, arg = parse_profile(self.config.profile)
        cfg = self.config
        plans = []
        if kind == "multistep":
            pts = self._substep_points(p_from, p_goal, int(arg))
            qs = []
            qprev = q_from
            for pt in pts:
                qn = self._ik(pt, qprev)
                self._check(qn, "sub-step point")
                qs.append(qn)
                qprev = qn
            t_k, q_a, p_a = t, q_from, p_from
            new_moves = []
            for pt, qn in zip(pts, qs):
                inc = PiecewiseLinear.step(t_k, np.zeros(self.n_actuated), self._act(qn) - self._act(q_a))
                mv = self._plan_one(t_k, inc, q_a, qn, p_a, pt, x_measured if t_k == t else None)
                new_moves.append(mv)
                dur = mv.seq.duration if mv.seq is not None else 0.0
                t_k, q_a, p_a = t_k + dur, qn, pt
            plans = new_moves
        else:
            d_act = self._act(q_goal) - self._act(q_from)
            if kind == "ramp":
                inc = PiecewiseLinear.ramp(t, np.zeros(self.n_actuated), d_act, arg)
            else:
                inc = PiecewiseLinear.step(t, np.zeros(self.n_actuated), d_act)
            if sequence is not None:
                plans = [_Move(t, inc, sequence, design_q=q_from, poles=[[("given", None, None)]])]
            else:
                plans = [self._plan_one(t, inc, q_from, q_goal, p_from, p_goal, x_measured,
                                        arg if kind == "ramp" else 0.0)]
        for mv in plans:
            if mv.pending is not None:
                self._pending.append(mv.pending)
            elif mv.scheduled_n:
                self._moves.append(mv)
            else:
                self._static = self._static + (shape(mv.u, mv.seq) if mv.seq is not None else mv.u)
        self.q_goal = q_goal
        self.point_goal = p_goal
        plan = {
            "t0": t,
            "goal": p_goal.tolist(),
            "q_goal": q_goal.tolist(),
            "design": cfg.design,
            "family": cfg.family,
            "modes": cfg.modes,
            "profile": cfg.profile,
            "moves": [self._describe(m) for m in plans],
        }
        self.history.append(plan)
        for mv in plans:
            if mv.pending is not None:
                mv.pending.plan = plan["moves"][0]
        if x_measured is not None:
            self._advance(t, x_measured)
        return plan

    def _plan_refined(self, t, inc, q_a, q_b, p_a, p_b, x_measured, ramp_s: float) -> _Move:
        """The model-based design: seeded with the family's mean design, solved (now or on the
        submitted worker) from the measured state; its impulses start ``lead_s`` after t."""
        self._resolve_all()            # the earlier moves' commands must be final first
        where = (np.asarray(p_a) + np.asarray(p_b)) / 2
        factors, poles = self._factors(self._ik(where, q_a))
        seed = factors[0]
        for f in factors[1:]:
            seed = seed.convolve(f)
        x0 = (np.asarray(x_measured, float) if x_measured is not None
              else np.concatenate([q_a, np.zeros(len(q_a))]))
        problem = DesignProblem(self.robot, x0.copy(), float(t), self._static,
                                self._act(q_b) - self._act(q_a), self._act(q_b), seed, self.control_rate,
                                ramp_s, factors)
        mv = _Move(t, inc, None, design_q=q_a, poles=[poles])
        lead = self.refine_settings.lead_s
        mv.pending = _Pending(t, inc, t + lead, seed.duration + lead + ramp_s,
                              self._submit(self._refine, problem, self.refine_settings),
                              seed.shifted(lead - float(seed.times[0])))
        return mv

    def _resolve(self, pend: _Pending) -> None:
        result: DesignResult = pend.future.result()
        seq = result.sequence
        self._static = self._static + shape(pend.increment, seq)
        report = result.to_dict()
        report["t0"] = pend.t0
        if pend.plan is not None:
            pend.plan.update(times_s=seq.times.tolist(), amplitudes=seq.amplitudes.tolist(),
                             design=report)
            pend.plan.pop("pending", None)
        self.designs.append(report)
        self._pending.remove(pend)

    def _resolve_all(self) -> None:
        for pend in list(self._pending):
            self._resolve(pend)

    def command(self) -> PiecewiseLinear:
        """The shaped command of every goal added so far, as one signal r(t), for offline use
        (a study, a benchmark): pending model-based designs are finished first (waiting for
        them). A scheduled design places its impulses while it is sampled, so its moves have
        no command known ahead: ValueError then."""
        if self._moves:
            raise ValueError(f"{len(self._moves)} scheduled move(s): their impulses are placed as the "
                             "reference is sampled; there is no command known ahead")
        self._resolve_all()
        return self._static

    def drop_queued(self) -> int:
        """Forget the goals queued and not applied yet (a stop); how many there were."""
        n, self._queued = len(self._queued), []
        return n

    def keep_last_queued(self) -> int:
        """Of the goals queued and not applied yet keep the last one only (the others would be
        overtaken at the sample that applies them); how many were dropped."""
        n, self._queued = max(len(self._queued) - 1, 0), self._queued[-1:]
        return n

    def rebase(self, q_measured) -> None:
        """Continue from the measured branch: the next goals are solved in the measured working
        mode and continuous with the measured passive angles, from the measured E (a recovery:
        the actuated targets, hence the reference, are kept)."""
        q = np.asarray(q_measured, float)
        self.working_mode = (1 if math.sin(q[0] - q[1]) >= 0 else -1, 1 if math.sin(q[2] - q[3]) >= 0 else -1)
        self.q_goal = np.array([self.q_goal[0], q[1], self.q_goal[2], q[3]])
        self.point_goal = end_effector(self.robot, q)

    def in_force(self) -> PiecewiseLinear:
        """The command as far as it is known now, without waiting: pending model-based designs
        by their result if it has come, else by their seed, scheduled moves by their nominal
        impulses."""
        cmd = self._static
        for pend in self._pending:
            seq = pend.future.result().sequence if pend.future.done() else pend.seed
            if seq is not None:
                cmd = cmd + shape(pend.increment, seq)
        for mv in self._moves:
            for i in range(len(mv.placed_t), len(mv.seq)):
                cmd = cmd + mv.u.shifted(float(mv.seq.times[i])).scaled(float(mv.seq.amplitudes[i]))
        return cmd

    def predict_goal(self, t: float, point, x_measured, settle_s: float = 1.5,
                     window_s: float = 0.5) -> np.ndarray:
        """The model's states over the last ``window_s`` of ``settle_s`` after the command ends
        (11 rows, the last at its end) if the goal ``point`` were applied
        at t from the measured state: the closed loop (continuous
        PD, ``predict_dt`` steps) predicted with the model-based design's kernel. A linear design stands
        for the refined and scheduled ones (their seed: the same family at the move's mid-point).
        ArithmeticError when the prediction diverges; GoalRejected for a bad goal."""
        from dataclasses import replace

        from pkm_shaper.model_based import predictor_for
        linear = self.config.design if self.config.design not in ("refined", "scheduled") else "mean"
        probe = type(self)(self.robot, replace(self.config, design=linear), self.q_goal,
                           control_rate=self.control_rate)
        probe.working_mode, probe.point_goal = self.working_mode, self.point_goal
        probe._static = self.in_force()
        probe.add_goal(t, point)          # goals queued before it are left out: it overtakes them
        cmd = probe._static
        bp = cmd.breakpoints()
        t_end = max(float(np.max(bp)) if len(bp) else t, t) + settle_s
        # continuous PD at 2 ms steps: a few ms a goal, close enough to the sampled loop to tell a mode
        problem = DesignProblem(self.robot, np.asarray(x_measured, float).copy(), float(t), cmd,
                                np.zeros(self.n_actuated), self._act(probe.q_goal),
                                ImpulseSequence(np.ones(1), np.zeros(1)), None)
        rec = np.linspace(t_end - window_s, t_end, 11)
        settings = RefineSettings(dt=self.predict_dt, method=self.refine_settings.method)
        _, out = predictor_for(problem, settings).run(np.zeros(1), np.zeros(1), t_end, smooth=False,
                                                      rec_t=rec)
        return out

    def _substep_points(self, p_a, p_b, n: int) -> list[np.ndarray]:
        """N sub-step points on the Cartesian line, equally spaced in actuated-joint distance.

        Equal Cartesian sub-steps can be very unequal in joint space (on trajectory C the
        first half of the line is a third of the joint motion), so the line is sampled, the
        cumulative |d theta| computed, and the points taken at equal fractions of it.
        """
        p_a, p_b = np.asarray(p_a, float), np.asarray(p_b, float)
        s = np.linspace(0.0, 1.0, 201)
        q, ok = self._ik_many(p_a[None] + s[:, None] * (p_b - p_a)[None])
        if not ok.all():
            raise GoalRejected("unreachable", "the line to the goal leaves the workspace")
        th = np.unwrap(self._act(q), axis=0)
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(th, axis=0), axis=1))])
        if cum[-1] <= 0:
            return [p_b] * n
        sk = np.interp(np.arange(1, n + 1) / n * cum[-1], cum, s)
        sk[-1] = 1.0
        return [p_a + (p_b - p_a) * v for v in sk]

    def _plan_one(self, t, inc, q_a, q_b, p_a, p_b, x_measured, ramp_s: float = 0.0) -> _Move:
        """One move from (q_a, p_a) to (q_b, p_b) by the configured design (DESIGN_TABLE)."""
        if not self.config.shaped:
            return _Move(t, inc, None)
        return DESIGN_TABLE[self.config.design].plan(self, t, inc, q_a, q_b, p_a, p_b, x_measured, ramp_s)

    def _plan_at(self, t, inc, q_design) -> _Move:
        """A static design from the poles at the configuration q_design."""
        seq, poles = self._design(q_design)
        return _Move(t, inc, seq, design_q=q_design, poles=[poles])

    @staticmethod
    def _describe(mv: _Move) -> dict:
        if mv.seq is None and mv.pending is None:
            return {"t0": mv.t0, "times_s": [0.0], "amplitudes": [1.0], "poles": []}
        if mv.pending is not None:
            return {"t0": mv.t0, "pending": True, "poles": mv.poles}
        if mv.scheduled_n:
            return {"t0": mv.t0, "scheduled": True, "poles": mv.poles}
        return {
            "t0": mv.t0,
            "times_s": mv.seq.times.tolist(),
            "amplitudes": mv.seq.amplitudes.tolist(),
            "poles": mv.poles,
        }

    # ------------------------------------------------------------------ scheduling
    def _advance(self, t: float, x) -> None:
        """Apply queued goals and place every scheduled impulse whose time has come, from x."""
        if self._queued:
            self._apply_queued(t, x)
        for pend in list(self._pending):
            if pend.t_resolve <= t + 1e-12:
                self._resolve(pend)
        done = []
        for mv in self._moves:
            while mv.scheduled_n and mv.next_t <= t + 1e-12:
                i = len(mv.placed_t)
                if i == 0:
                    seq = mv.seq
                else:
                    seq, poles = self._design(self._q_of(x))
                    mv.poles.append(poles)
                    if len(seq) != len(mv.seq):
                        # a multi-mode sequence whose impulses merged or split since the start
                        # (near-degenerate modes, e.g. a symmetric 3-RRR's two translations):
                        # impulse i of the new design is not the i-th planned, keep the plan
                        seq = mv.seq
                a = (1.0 - float(np.sum(mv.placed_a))) if mv.scheduled_n == 1 else float(seq.amplitudes[i])
                mv.placed_t.append(mv.next_t)
                mv.placed_a.append(a)
                self._static = self._static + mv.u.shifted(mv.next_t - mv.t0).scaled(a)
                mv.scheduled_n -= 1
                if mv.scheduled_n:
                    k = min(i + 1, len(seq) - 1)
                    mv.next_t = mv.next_t + float(seq.times[k] - seq.times[i])
            if not mv.scheduled_n:
                done.append(mv)
                for h in self.history:
                    for d in h["moves"]:
                        if d.get("scheduled") and d["t0"] == mv.t0 and "times_s" not in d:
                            d["times_s"] = [tt - mv.t0 for tt in mv.placed_t]
                            d["amplitudes"] = list(mv.placed_a)
                            d["poles"] = mv.poles
                            break
        for mv in done:
            self._moves.remove(mv)

    def _next_pending(self) -> float:
        return min([mv.next_t for mv in self._moves] + [q[0] for q in self._queued]
                   + [p.t_resolve for p in self._pending], default=math.inf)

    # ------------------------------------------------------------------ reference source
    def segment(self, t: float, x):
        """(t_ref, r_ref, slope, t_next): the reference on [t, t_next) (offline continuous timing)."""
        self._advance(t, x)
        k, t_k, r0, v, t_next = self._static.segment_at(t)
        if not math.isfinite(t_k):  # before the first knot: constant, anchor at t
            t_k = t
        return t_k, np.asarray(r0, float), np.asarray(v, float), min(float(t_next), self._next_pending())

    def sample(self, t: float, x):
        """(r, r_dot) at time t (sampled timing: the node and the sampled offline loop)."""
        self._advance(t, x)
        return np.asarray(self._static.value(t), float), np.asarray(self._static.slope(t), float)

    # ------------------------------------------------------------------ status
    @property
    def moving(self) -> bool:
        return bool(self._moves) or bool(self._pending)

    def last_impulse_time(self) -> float:
        """End of the shaped command (s): its last breakpoint, after which it is constant.

        For a step this is the time of the last impulse; for a ramp or a multi-step move it
        is the end of the last shaped piece. PRE and PRV are measured from this time.
        """
        bp = self._static.breakpoints()
        last = float(np.max(bp)) if len(bp) else 0.0
        last = max(last, max((p.t0 + p.duration for p in self._pending), default=0.0))
        return max(last, max((mv.next_t for mv in self._moves), default=0.0))

    def impulses(self) -> dict:
        """The impulse list of all moves as absolute times: {"times_s", "amplitudes", "poles"}."""
        ts, amps, poles = [], [], []
        for h in self.history:
            for d in h["moves"]:
                if "times_s" in d:
                    ts += [d["t0"] + x for x in d["times_s"]]
                    amps += list(d["amplitudes"])
                    poles.append(d["poles"])
        return {"times_s": ts, "amplitudes": amps, "poles": poles}

    def summary(self) -> dict:
        """What shaped a run: family, modes, design, profile, :meth:`impulses` and the last
        refinement (a run's ``shaper`` record, offline and in the recordings)."""
        c = self.config
        out = {"family": c.family, "modes": c.modes, "design": c.design, "profile": c.profile,
               **self.impulses()}
        if self.designs:
            out["refinement"] = self.designs[-1]
        return out


# ----------------------------------------------------------------------------- the designs
def _plan_initial(ref: ShapedReference, t, inc, q_a, q_b, p_a, p_b, x_measured, ramp_s) -> _Move:
    return ref._plan_at(t, inc, q_a)


def _plan_final(ref: ShapedReference, t, inc, q_a, q_b, p_a, p_b, x_measured, ramp_s) -> _Move:
    return ref._plan_at(t, inc, q_b)


def _plan_mean(ref: ShapedReference, t, inc, q_a, q_b, p_a, p_b, x_measured, ramp_s) -> _Move:
    where = (np.asarray(p_a) + np.asarray(p_b)) / 2
    return ref._plan_at(t, inc, ref._ik(where, q_a))


def _plan_scheduled(ref: ShapedReference, t, inc, q_a, q_b, p_a, p_b, x_measured, ramp_s) -> _Move:
    q_now = ref._q_of(x_measured) if x_measured is not None else q_a
    seq, poles = ref._design(q_now)
    return _Move(t, inc, seq, scheduled_n=len(seq), design_q=q_now, poles=[poles])


def _plan_swept(ref: ShapedReference, t, inc, q_a, q_b, p_a, p_b, x_measured, ramp_s) -> _Move:
    seq, poles = ref._design_swept(p_a, p_b)
    return _Move(t, inc, seq, design_q=q_a, poles=[poles])


def _plan_refined(ref: ShapedReference, t, inc, q_a, q_b, p_a, p_b, x_measured, ramp_s) -> _Move:
    return ref._plan_refined(t, inc, q_a, q_b, p_a, p_b, x_measured, ramp_s)


@dataclass(frozen=True)
class Design:
    """Where a move's shaper comes from: a row of :data:`DESIGN_TABLE`.

    needs : what the design reads (said in ``pkm simulate --help`` terms); plan(reference, t,
    increment, q_a, q_b, p_a, p_b, x_measured, ramp_s) -> the move's contribution;
    profiles : the unshaped profiles it shapes (parse_profile's kinds).
    """

    name: str
    label: str
    needs: str
    plan: Callable
    profiles: tuple[str, ...] = ("step", "multistep", "ramp")


#: The designs, in the order of names.DESIGNS (the CLI's choices; pkm_shaper/test/test_planning.py
#: checks that the two agree). A new design: one plan function and one row here.
DESIGN_TABLE: dict[str, Design] = {d.name: d for d in (
    Design("initial", "IVS", "the poles at the move's start point", _plan_initial),
    Design("mean", "MVS", "the poles at the Cartesian mid-point of the move", _plan_mean),
    Design("final", "FVS", "the poles at the goal", _plan_final),
    Design("scheduled", "scheduled", "the poles at the state measured at each impulse time", _plan_scheduled),
    Design("swept", "swept", "the poles at 21 points along the Cartesian line", _plan_swept),
    Design("refined", "model-based",
           "the measured state, the nonlinear model's prediction, the mean design as the seed",
           _plan_refined, profiles=("step", "ramp")),
)}
