"""The metrics of a planar manipulator's move: the definitions of
:mod:`bringup_scripts.simulation.metrics` (its functions, applied here) on the platform.

For a move from pose P0 to P1 with actuated step d = qa_goal - qa_start (rad or m per joint):

* overshoot per actuated coordinate, 100 max_t(sign(d_j)(qa_j - qa_goal,j)) / |d_j|, >= 0 (%);
* 2 % settling time of the platform *position* (x, y): the last time |p(t) - p_goal| exceeds
  0.02 |p_goal - p_start| (None: not settled); for dof 3 the same of phi as an extra;
* residual energy E = 1/2 qd^T M(q) qd + 1/2 e_a^T Kp e_a about the goal (e_a = qa_goal - qa);
  PRE = 100 E_shaped(t_s) / E_unshaped(t_s), t_s the shaped command's end; PRV of the platform
  position (metrics.comparison_metrics);
* peak actuator effort (N m or N), the loop closure's residual;
* the outcome: the platform within the move's band of the goal (position: 2 % of the distance,
  at least 0.5 mm; angle: 2 % of |dphi|, at least 1 mrad) in the goal's assembly mode (the sign
  of det A), else ``failed`` (``not_settled`` while still moving when the run ends).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from bringup_scripts.simulation.metrics import (comparison_metrics, overshoot_pct, peak_torque, settling_time)
from pkm_plant.outcome import GOAL_TOLERANCE_M, SETTLING_BAND, distance_text, goal_band_m, tail_motion_m

__all__ = ["planar_move_metrics", "planar_comparison_metrics", "planar_outcome", "PHI_TOLERANCE_RAD"]

PHI_TOLERANCE_RAD = 1e-3     # the least band of the platform angle


def planar_outcome(run) -> dict:
    """Where a planar run ended (a PlanarRunResult): the platform against the goal's band, the
    assembly mode against the goal's; the keys of pkm_plant.outcome.task_space_outcome."""
    model = run.model
    dof = model.dof
    final = run.pose[-1]
    finite = bool(np.all(np.isfinite(run.x[-1])))
    err = float(np.linalg.norm(final[:2] - run.goal[:2])) if finite else math.inf
    tol = goal_band_m(run.goal[:2], run.start[:2], GOAL_TOLERANCE_M, SETTLING_BAND)
    phi_err = float(abs(final[2] - run.goal[2])) if dof == 3 and finite else 0.0
    phi_tol = (max(PHI_TOLERANCE_RAD, SETTLING_BAND * abs(run.goal[2] - run.start[2])) if dof == 3
               else math.inf)
    in_band = err <= tol and phi_err <= phi_tol
    want = int(np.sign(model.measures(run.q_goal)["det_A"]))
    got = int(np.sign(model.measures(run.q[-1])["det_A"])) if finite else want
    mode_ok = finite and got == want
    tail = tail_motion_m(run.t, run.pose[:, :2])
    moving = math.isfinite(tail) and tail > max(0.1 * err, 1e-9)
    where = f"{distance_text(err)} from the goal" + (f", phi {phi_err:.3g} rad off" if dof == 3 else "")
    band = f"band {distance_text(tol)}" + (f", {phi_tol:.3g} rad" if dof == 3 else "")
    if not finite:
        verdict, why = "failed", "the run ended without a finite state"
    elif not mode_ok:
        verdict, why = "failed", f"ended in another assembly mode (det A changed sign), {where}"
    elif in_band:
        verdict, why = "ok", f"platform {where} ({band})"
    elif moving:
        verdict, why = "not_settled", f"platform {where} at the end of the run, still moving ({band})"
    else:
        verdict, why = "failed", f"ended {where}, outside its {band}"
    return {"final_error_m": err, "final_phi_error_rad": phi_err, "band_m": tol,
            "band_phi_rad": phi_tol if dof == 3 else None, "in_band": bool(in_band),
            "assembly_mode": got, "assembly_mode_expected": want, "mode_ok": bool(mode_ok),
            "moving": bool(moving), "verdict": verdict, "ok": verdict == "ok", "failed": verdict == "failed",
            "why": why}


def planar_move_metrics(run) -> dict:
    """Metrics of one planar run (bringup_scripts.simulation.planar_runner.PlanarRunResult)."""
    pos = run.pose[:, :2]
    out = {
        "overshoot_pct": overshoot_pct(run.qa, run.qa_start, run.qa_goal),
        "settling_time_s": settling_time(run.t, pos, run.start[:2], run.goal[:2]),
        "peak_effort": peak_torque(run.efforts),
        "max_constraint_residual_m": float(max(np.max(run.residual), run.max_drift)),
        "final_error_m": float(np.linalg.norm(pos[-1] - run.goal[:2])),
    }
    if run.model.dof == 3:
        out["settling_time_phi_s"] = settling_time(run.t, run.pose[:, 2:3], run.start[2:3], run.goal[2:3])
        out["final_phi_error_rad"] = float(abs(run.pose[-1, 2] - run.goal[2]))
    out["min_type2_ratio"] = run.min_type2_ratio
    out["outcome"] = planar_outcome(run)
    return out


def metrics_view(run) -> SimpleNamespace:
    """The fields metrics.comparison_metrics reads, with E the platform position."""
    return SimpleNamespace(t=run.t, energy=run.energy, ee=run.pose[:, :2], goal=run.goal[:2],
                           start=run.start[:2],
                           tau=run.efforts)


def planar_comparison_metrics(shaped, unshaped, t_s: float, common_time: float | None = None) -> dict:
    """PRE, PRV (platform position), peak effort ratio, settling time reduction, ... of a shaped
    planar run against the unshaped run of the same move (metrics.comparison_metrics)."""
    out = comparison_metrics(metrics_view(shaped), metrics_view(unshaped), t_s, common_time)
    out["peak_effort_ratio"] = out.pop("peak_torque_ratio")
    return out
