"""The metrics of a move (docs/design-notes.md, Metrics), defined once and used everywhere.

For a move from start to goal with actuated step d_i = theta_i,goal - theta_i,start:

* overshoot Mp_i = 100 max_t(sign(d_i)(theta_i(t) - theta_i,goal)) / |d_i|, clamped at 0 (%);
* peak torque per actuator (N m) and its ratio to the unshaped run's;
* settling time Ts: last time |p_E(t) - p_goal| exceeds 2 % of |p_goal - p_start|, found
  by linear interpolation between samples; None if still outside at the end of the run;
* residual energy E(t) = 1/2 qd^T M qd + 1/2 e^T Kp e about the goal;
  PRE = 100 E_shaped(t_s) / E_unshaped(t_s), t_s = the shaped command's last impulse;
* PRV = 100 max_{t >= t_s}|p_E - p_goal| shaped / the same unshaped;
* residual energy at a common time T_c (for designs of different length);
* the move delay the shaper adds (its duration);
* the outcome, in task space (pkm_plant.outcome.task_space_outcome): E within the move's
  band of the goal and the robot in the goal's modes, else ``failed`` (or ``not_settled``
  while still moving about the goal when the run ends). No figure above is a success without it.

The paper's PRE = sum tau_i thetadot_i^2 is not an energy and is not used.
"""

from __future__ import annotations

import math

import numpy as np

from pkm_plant.health import modes_of
from pkm_plant.outcome import tail_motion_m, task_space_outcome

__all__ = ["overshoot_pct", "settling_time", "peak_torque", "value_at", "residual_vibration_m",
           "move_metrics", "comparison_metrics", "run_outcome", "task_space_outcome"]


def overshoot_pct(theta: np.ndarray, theta_start, theta_goal) -> list[float]:
    """Mp_i (%) per actuated joint, >= 0; 0 for a joint that does not move."""
    theta = np.asarray(theta, float)
    d = np.asarray(theta_goal, float) - np.asarray(theta_start, float)
    out = []
    for i in range(theta.shape[1]):
        if abs(d[i]) < 1e-12:
            out.append(0.0)
            continue
        mp = 100.0 * np.max(np.sign(d[i]) * (theta[:, i] - theta_goal[i])) / abs(d[i])
        out.append(float(max(mp, 0.0)))
    return out


def settling_time(t: np.ndarray, ee: np.ndarray, start, goal, band: float = 0.02) -> float | None:
    """Last time (s) the distance of E from the goal exceeds ``band`` |goal - start|."""
    t = np.asarray(t, float)
    dist = np.linalg.norm(np.asarray(ee, float) - np.asarray(goal, float)[None], axis=1)
    tol = band * float(np.linalg.norm(np.asarray(goal, float) - np.asarray(start, float)))
    out = np.nonzero(dist > tol)[0]
    if out.size == 0:
        return 0.0
    k = int(out[-1])
    if k == len(t) - 1:
        return None
    d0, d1 = dist[k] - tol, dist[k + 1] - tol
    return float(t[k] + (t[k + 1] - t[k]) * d0 / (d0 - d1))


def peak_torque(tau: np.ndarray) -> list[float]:
    """max_t |tau_i| per actuator (N m)."""
    return [float(v) for v in np.max(np.abs(np.asarray(tau, float)), axis=0)]


def value_at(t: np.ndarray, y: np.ndarray, t_query: float) -> float:
    """y interpolated linearly at t_query (held at the ends)."""
    return float(np.interp(t_query, t, y))


def residual_vibration_m(t: np.ndarray, ee: np.ndarray, goal, t_from: float) -> float:
    """max_{t >= t_from} |p_E(t) - p_goal| (m)."""
    m = np.asarray(t) >= t_from - 1e-12
    if not m.any():
        return float("nan")
    return float(np.max(np.linalg.norm(np.asarray(ee)[m] - np.asarray(goal)[None], axis=1)))


def run_outcome(run) -> dict:
    """task_space_outcome of a run (a RunResult): its robot's E at the last sample against the
    goal, the modes of the goal's inverse kinematics, the motion over the last second."""
    return task_space_outcome(run.robot, run.q[-1], run.goal, run.start, modes_of(run.q_goal),
                              tail_motion=tail_motion_m(run.t, run.ee))


def move_metrics(run) -> dict:
    """Metrics of one run (a bringup_scripts.simulation.runner.RunResult or anything with its fields)."""
    theta = run.q[:, [0, 2]]
    ts = settling_time(run.t, run.ee, run.start, run.goal)
    return {
        "overshoot_pct": overshoot_pct(theta, run.q_start[[0, 2]], run.q_goal[[0, 2]]),
        "settling_time_s": ts,
        "peak_torque": peak_torque(run.tau),
        "max_constraint_residual_m": float(max(np.max(run.residual), run.max_drift)),
        "final_error_m": float(np.linalg.norm(run.ee[-1] - run.goal)),
        "saturated_fraction": [float(v) for v in np.mean(run.saturated, axis=0)],
        "singularity_crossings": [e.to_dict() for e in run.events],
        "outcome": run_outcome(run),
    }


def comparison_metrics(shaped, unshaped, t_s: float, common_time: float | None = None) -> dict:
    """Metrics of a shaped run against the unshaped run of the same move.

    t_s: time of the shaped command's last impulse (s); common_time: T_c for the
    common-time residual energy (default t_s).
    """
    e_sh = value_at(shaped.t, shaped.energy, t_s)
    e_un = value_at(unshaped.t, unshaped.energy, t_s)
    v_sh = residual_vibration_m(shaped.t, shaped.ee, shaped.goal, t_s)
    v_un = residual_vibration_m(unshaped.t, unshaped.ee, unshaped.goal, t_s)
    pk_sh, pk_un = peak_torque(shaped.tau), peak_torque(unshaped.tau)
    ts_sh = settling_time(shaped.t, shaped.ee, shaped.start, shaped.goal)
    ts_un = settling_time(unshaped.t, unshaped.ee, unshaped.start, unshaped.goal)
    tc = t_s if common_time is None else common_time
    out = {
        "pre_pct": 100.0 * e_sh / e_un if e_un > 0 else float("nan"),
        "prv_pct": 100.0 * v_sh / v_un if v_un > 0 else float("nan"),
        "t_s": t_s,
        "energy_shaped_at_t_s_J": e_sh,
        "energy_unshaped_at_t_s_J": e_un,
        "common_time_s": tc,
        "energy_at_common_time_J": value_at(shaped.t, shaped.energy, tc),
        "peak_torque_ratio": [a / b if b > 0 else float("nan") for a, b in zip(pk_sh, pk_un)],
        "settling_time_reduction_pct": (100.0 * (ts_un - ts_sh) / ts_un
                                        if ts_sh is not None and ts_un not in (None, 0.0) else None),
        "shaper_duration_s": t_s,
    }
    for k, v in out.items():
        if isinstance(v, float) and not math.isfinite(v):
            out[k] = None
    return out
