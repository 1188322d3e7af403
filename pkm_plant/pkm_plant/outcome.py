"""Where a move ended, in task space: the one test of success every metric and study applies.

A move succeeded when the platform point E ends within the move's settling band of the goal
(2 % of |goal - start|, at least ``tolerance``: the shaper's ``done`` band) **and** the robot
is in the assembly and working modes the goal was asked in. The energy and overshoot
metrics are taken about the actuated joints' goal; they are blind to the assembly mode (the
actuated joints on target, the platform on the other branch, 1.4 m away), so no figure of
merit is a success without this test.

A run that ends outside the band while still moving about its goal (E moved, over the run's
last second, more than a tenth of its distance to the goal) is ``not_settled``: the run was
too short to say where the robot comes to rest (its settling time is None). A run that ends
outside the band at rest, or in other modes, is ``failed``.
"""

from __future__ import annotations

import math

import numpy as np

from pkm_msgs_py.robot import RobotDescription
from pkm_plant.health import modes_of
from pkm_plant.kinematics import end_effector, inverse_kinematics

__all__ = ["GOAL_TOLERANCE_M", "SETTLING_BAND", "TAIL_S", "task_space_outcome", "goal_band_m",
           "tail_motion_m", "distance_text"]

GOAL_TOLERANCE_M = 5e-4     # m: the least band, shaper.goal_tolerance's default
SETTLING_BAND = 0.02        # of |goal - start|, the 2 % band of the settling time
TAIL_S = 1.0                # s: the end of a run over which "still moving" is judged


def goal_band_m(goal_point, start_point, tolerance: float = GOAL_TOLERANCE_M,
                band: float = SETTLING_BAND) -> float:
    """max(tolerance, band |goal - start|) in m."""
    d = float(np.linalg.norm(np.asarray(goal_point, float) - np.asarray(start_point, float)))
    return max(float(tolerance), band * d)


def tail_motion_m(t, ee, window: float = TAIL_S) -> float:
    """max |p_E(t) - p_E(T)| over the last ``window`` s of a run (m): how far E still moves."""
    t = np.asarray(t, float)
    ee = np.asarray(ee, float)
    m = t >= t[-1] - window - 1e-12
    return float(np.max(np.linalg.norm(ee[m] - ee[-1][None], axis=1)))


def distance_text(d: float) -> str:
    """A distance for a sentence: '1.38 m', '9.89 mm', '0.039 mm'."""
    if not math.isfinite(d):
        return "an unknown distance"
    return f"{d:.3g} m" if d >= 0.1 else f"{d * 1e3:.3g} mm"


def _mode_text(got, want) -> str:
    parts = []
    if got[0] != want[0]:
        parts.append("the other assembly mode")
    chains = [str(j) for j in (1, 2) if got[j] != want[j]]
    if chains:
        parts.append(f"another working mode (chain{'s' if len(chains) > 1 else ''} {', '.join(chains)})")
    return " and ".join(parts)


def task_space_outcome(robot: RobotDescription, q_final, goal_point, start_point, modes_expected=None, *,
                       tolerance: float = GOAL_TOLERANCE_M, band: float = SETTLING_BAND,
                       tail_motion: float | None = None) -> dict:
    """Did a move end on its goal, in its modes? Judged in task space.

    Parameters
    ----------
    robot : the robot whose platform is judged (the simulated plant, not the shaper's model).
    q_final : (4,) configuration at the end [theta1, phi1, theta2, phi2] (rad).
    goal_point, start_point : (2,) points of E (m); the band is max(tolerance, band |goal - start|).
    modes_expected : (assembly, working 1, working 2) signs the move must end in (what
        pkm_plant.health.modes_of gives); None: those of the goal's inverse kinematics.
    tail_motion : how far E moved over the run's last second (tail_motion_m), m; None if
        unknown (a predicted end state): a run off its goal then counts as ended there.

    Returns
    -------
    dict with ``final_error_m`` (|p_E - goal|, m), ``band_m``, ``in_band``, ``modes`` and
    ``modes_expected`` (lists), ``mode_ok``, ``moving``, ``verdict`` (``ok``, ``not_settled``
    or ``failed``), ``ok`` (verdict ok), ``failed`` (verdict failed) and ``why`` (one phrase,
    e.g. "ended in the other assembly mode, 1.38 m from the goal").
    """
    q = np.asarray(q_final, float).reshape(4)
    goal = np.asarray(goal_point, float).reshape(2)
    if modes_expected is None:
        modes_expected = modes_of(inverse_kinematics(robot, goal))
    want = tuple(int(v) for v in modes_expected)
    finite = bool(np.all(np.isfinite(q)))
    err = float(np.linalg.norm(end_effector(robot, q) - goal)) if finite else math.inf
    got = modes_of(q) if finite else want
    tol = goal_band_m(goal, start_point, tolerance, band)
    in_band = err <= tol
    mode_ok = finite and got == want
    moving = tail_motion is not None and math.isfinite(tail_motion) and tail_motion > max(0.1 * err, 1e-9)
    where = f"{distance_text(err)} from the goal"
    if not finite:
        verdict, why = "failed", "the run ended without a finite state"
    elif not mode_ok:
        verdict, why = "failed", f"ended in {_mode_text(got, want)}, {where}"
    elif in_band:
        verdict, why = "ok", f"E {where} (band {distance_text(tol)})"
    elif moving:
        verdict = "not_settled"
        why = f"E {where} at the end of the run, still moving (band {distance_text(tol)})"
    else:
        verdict, why = "failed", f"ended {where}, outside its {distance_text(tol)} band"
    return {"final_error_m": err, "band_m": tol, "in_band": bool(in_band), "modes": list(got),
            "modes_expected": list(want), "mode_ok": bool(mode_ok), "moving": bool(moving),
            "verdict": verdict, "ok": verdict == "ok", "failed": verdict == "failed", "why": why}
