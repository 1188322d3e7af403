"""`pkm calibrate`: an excitation plan, run on a live graph or offline, identified, compared.

The plan (:func:`excitation_plan`) is a walk of unshaped steps of E over the part of the
workspace that holds the robot's assembly and working modes with a margin from every
singularity: each step has a size and a direction of its own and goes where the walk has
been least, so that the goals spread over the region; each is left to decay for
``decay_s`` s (the free decay whose modes identification fits).

:func:`run_offline` plays the plan on the offline runner (a robot of its own params file,
the sampled PD at the graph's rate, the plant's sensor effects on what is recorded) and
returns the joint-state series a recording of the graph would hold; :func:`write_recording`
writes them as one. :func:`run_live` sends the plan to a running graph (its shaper set to
``none`` for the duration, then restored) while recording it. :func:`before_after` sets the
nominal model against the tuned one: poles at the visited goals, and the PRE of the default
design on A, B and C.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bringup_scripts.analysis.identification import JointSeries
from pkm_msgs_py.robot import RobotDescription

__all__ = ["ExcitationPlan", "excitation_plan", "run_offline", "write_recording", "run_live", "before_after",
           "spread_points", "CalibrationError"]


class CalibrationError(ValueError):
    """The plan cannot be made or run (no room to move, a goal refused); the message says why."""


@dataclass(frozen=True)
class ExcitationPlan:
    """Start point and goals of E (m), each goal held ``decay_s`` s (unshaped steps)."""

    start: tuple[float, float]
    goals: tuple[tuple[float, float], ...]
    decay_s: float

    @property
    def duration_s(self) -> float:
        return len(self.goals) * self.decay_s

    def move_times(self, t_first: float = 0.0) -> np.ndarray:
        return t_first + self.decay_s * np.arange(len(self.goals))


# ----------------------------------------------------------------------------- where to go
def _good(robot: RobotDescription, pts: np.ndarray, mode_sign: float, margin: float) -> np.ndarray:
    """Points reachable in the working mode, in the given assembly mode, well away from singularities."""
    from pkm_plant.kinematics import inverse_kinematics_many
    from pkm_plant.singularity import measures_many

    q, ok = inverse_kinematics_many(robot, pts)
    m = measures_many(robot, np.where(ok[:, None], q, 0.0))
    with np.errstate(invalid="ignore"):
        good = (ok & (m["parallel_sin"] > max(margin, robot.min_parallel_sin))
                & (m["serial1_sin"] > max(margin, robot.min_serial_sin))
                & (m["serial2_sin"] > max(margin, robot.min_serial_sin))
                & (m["jacobian_ratio"] > max(margin / 2, robot.min_jacobian_ratio))
                & (np.sign(np.sin(q[:, 1] - q[:, 3])) == mode_sign))
    return good


def _mode_sign(robot: RobotDescription, point) -> float:
    from pkm_plant.kinematics import inverse_kinematics

    q = inverse_kinematics(robot, point)
    return float(np.sign(np.sin(q[1] - q[3])))


def _line_good(robot, a, b, mode_sign, margin, overshoot: float = 0.6) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    s = np.linspace(-0.1, 1.0 + overshoot, 24)
    return bool(_good(robot, a[None] + s[:, None] * (b - a)[None], mode_sign, margin).all())


def excitation_plan(robot: RobotDescription, start=None, moves: int = 24, decay_s: float = 2.5,
                    sizes=(0.03, 0.05, 0.08, 0.11), margin: float = 0.25, seed: int = 0) -> ExcitationPlan:
    """A walk of ``moves`` unshaped steps from ``start`` (default the robot's home).

    Each step is one of ``sizes`` (m) in one of 16 directions; of the steps whose line (with
    60 % overshoot beyond the goal) stays in ``start``'s assembly mode with every
    singularity measure above ``margin``, the walk takes the one whose goal is farthest from
    every goal so far (ties broken by a seeded draw) and uses the sizes in turn.
    """
    start = tuple(float(v) for v in (start if start is not None else robot.home))
    sign = _mode_sign(robot, start)
    if not _good(robot, np.asarray([start]), sign, margin * 0.5)[0]:
        raise CalibrationError(f"start {start}: too near a singularity to excite the robot from there "
                               f"(every measure must exceed {margin * 0.5:g})")
    rng = np.random.default_rng(seed)
    angles = np.arange(16) * (2 * math.pi / 16)
    dirs = np.stack([np.cos(angles), np.sin(angles)], -1)
    here = np.asarray(start)
    visited = [here.copy()]
    goals: list[tuple[float, float]] = []
    for i in range(moves):
        best, best_score = None, -math.inf
        order = list(range(len(sizes)))
        order = order[i % len(sizes):] + order[:i % len(sizes)]
        for j, si in enumerate(order):              # this move's size first, the others if it cannot go
            cands = here[None] + sizes[si] * dirs
            for c in cands[rng.permutation(len(cands))]:
                if not _line_good(robot, here, c, sign, margin):
                    continue
                score = float(np.min(np.linalg.norm(np.asarray(visited) - c, axis=1))) - 10.0 * j
                score += 1e-6 * rng.random()
                if score > best_score:
                    best, best_score = c, score
            if best is not None:
                break
        if best is None:
            raise CalibrationError(f"no room to move from ({here[0]:.4g}, {here[1]:.4g}) with steps of "
                                   f"{', '.join(f'{s:g}' for s in sizes)} m within the singularity margins")
        goals.append((float(best[0]), float(best[1])))
        visited.append(best)
        here = best
    return ExcitationPlan(start=start, goals=tuple(goals), decay_s=float(decay_s))


def spread_points(robot: RobotDescription, n: int = 12, start=None, margin: float = 0.25,
                  spacing: float = 0.02) -> np.ndarray:
    """``n`` well-spread points (farthest-point sampling, from ``start``) of the good region."""
    start = np.asarray(start if start is not None else robot.home, float)
    sign = _mode_sign(robot, start)
    reach = robot.L1 + robot.L2
    b = robot.bases
    lo, hi = b.min(axis=0) - reach, b.max(axis=0) + reach
    xs, ys = np.arange(lo[0], hi[0], spacing), np.arange(lo[1], hi[1], spacing)
    pts = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    pts = pts[_good(robot, pts, sign, margin)]
    if len(pts) < n:
        raise CalibrationError(f"only {len(pts)} points of the workspace are within the margins")
    chosen = [int(np.argmin(np.linalg.norm(pts - start, axis=1)))]
    d = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    while len(chosen) < n:
        k = int(np.argmax(d))
        chosen.append(k)
        d = np.minimum(d, np.linalg.norm(pts - pts[k], axis=1))
    return pts[chosen]


# ----------------------------------------------------------------------------- offline
def run_offline(plan: ExcitationPlan, robot: RobotDescription, control_rate: float | None = 1000.0,
                sensor=None, t_first: float = 0.5, trace_rate: float = 1000.0) -> JointSeries:
    """The plan played on the offline runner by ``robot`` (the robot, not the model).

    Sampled PD at ``control_rate`` (zero-order hold, as the graph; None: continuous PD with
    the torque at each sample's time, no sensor effects), the goal i at ``t_first`` +
    i decay_s. The series holds what the plant node would publish on joint_states: the
    readings of the joint sensors (``sensor``: pkm_plant.sensor.SensorSettings) at each
    control instant and, with each, the torque held over the period that ended there.
    """
    from bringup_scripts.runner import Scenario, SignalReference, run
    from pkm_plant.kinematics import inverse_kinematics
    from pkm_plant.sensor import SensorSettings
    from pkm_shaper.signals import PiecewiseLinear

    q = inverse_kinematics(robot, plan.start)
    th0 = q[[0, 2]]
    refs = []
    for g in plan.goals:
        q = inverse_kinematics(robot, g, near=q)
        refs.append(q[[0, 2]])
    times = plan.move_times(t_first)
    sig = PiecewiseLinear(times, np.asarray(refs), np.zeros((len(refs), 2)), th0)
    T = t_first + plan.duration_s
    sc = Scenario(plan.start, plan.goals[-1], duration=T, control_rate=control_rate,
                  trace_rate=control_rate or trace_rate)
    common = dict(move_starts=tuple(float(t) for t in times), goals=plan.goals, source="offline")
    if control_rate is None:
        r = run(robot, sc, SignalReference(sig))
        return JointSeries(t=r.t.copy(), q=r.q.copy(), effort=r.tau.copy(), effort_timing="sampled", **common)
    r = run(robot, sc, SignalReference(sig), sensor=sensor or SensorSettings())
    effort = np.vstack([np.zeros((1, 2)), r.measured_tau[:-1]])   # state k carries the torque of (t_k-1, t_k]
    return JointSeries(t=r.measured_t.copy(), q=r.measured_x[:, :4].copy(), effort=effort,
                       effort_timing="held", **common)
