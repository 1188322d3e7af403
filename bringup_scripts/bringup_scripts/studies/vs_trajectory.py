"""Input shaping against a jerk-limited joint trajectory of the same duration, on moves A, B, C.

For each move, the mean-value multi-mode ZV and ZVD shapers of a step (docs/design-notes.md, Shaping)
are compared with a jerk-limited (7-segment S-curve) trajectory of the actuated joints that
takes exactly as long as the shaper, computed offline by ruckig (time-optimal under per-joint
velocity, acceleration and jerk limits chosen so that the optimum is the shaper's duration),
sampled at 1 kHz into a piecewise-linear reference and run through the same runner and PD.
Reported per command: move time (when the command ends), residual vibration of E after it
ends, residual energy at a common time (end of the longest command + 0.5 s), PRE, peak
torque, overshoot and settling time; ``vs_trajectory.md``/``.json`` and one PNG per move.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bringup_scripts.simulation.metrics import (comparison_metrics, move_metrics, residual_vibration_m,
                                                value_at)
from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.simulation.trajectories import TRAJECTORIES
from bringup_scripts.formatting import fmt
from bringup_scripts.simulation.runner import RunResult, Scenario, SignalReference, run
from pkm_msgs_py.json_values import finite_or_none
from pkm_msgs_py.robot import RobotDescription
from pkm_plant.integrators import IntegratorSettings
from pkm_shaper.planning import ShaperConfig
from pkm_shaper.signals import PiecewiseLinear

__all__ = ["JointTrajectory", "TrajectoryError", "jerk_limited_trajectory", "to_reference", "compare_move",
           "run_vs_trajectory", "JERK_FRACTION", "ACCEL_FRACTION", "COMMON_MARGIN_S"]

#: Shape of the S-curve as fractions of its duration T: each of the four jerk phases lasts
#: JERK_FRACTION T, each of the two constant-acceleration phases ACCEL_FRACTION T, and the
#: cruise the rest (T/4).
JERK_FRACTION = 1.0 / 8.0
ACCEL_FRACTION = 1.0 / 8.0
#: The common time for residual energy: end of the longest command plus this, s.
COMMON_MARGIN_S = 0.5
#: Duration tolerance of the ruckig solution, s (it hits the target to ~1e-15 s).
DURATION_TOL_S = 1e-9
SHAPERS_COMPARED = ("zv", "zvd")


class TrajectoryError(ValueError):
    """A jerk-limited trajectory cannot be made as asked; the message names the value."""


@dataclass(frozen=True)
class JointTrajectory:
    """A rest-to-rest jerk-limited trajectory of the actuated joints, sampled.

    t : (N,) s, 0 ... duration at ``rate`` plus the end time itself; p, v, a : (N, 2) rad,
    rad/s, rad/s^2 from ruckig at those times; v_max, a_max, j_max : (2,) the per-joint
    limits used; jerk : (7, 2) rad/s^3 jerk of each of the seven phases and phase_times
    (7, 2) s their lengths, per joint; start, goal : (2,) rad.
    """

    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    duration: float
    start: np.ndarray
    goal: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray
    jerk: np.ndarray
    phase_times: np.ndarray


def _limits(delta: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-joint (v, a, j) limits whose time-optimal rest-to-rest S-curve lasts ``duration``.

    With jerk phases t_j, acceleration phases t_a and cruise t_v (4 t_j + 2 t_a + t_v = T),
    a = j t_j, v = a (t_j + t_a), and the distance D = v (T - 2 t_j - t_a). Limits
    proportional to |D_i| give every joint the same normalised profile, so the synchronised
    duration is T for both. A joint that does not move gets a tiny floor (ruckig needs > 0).
    """
    tj, ta = JERK_FRACTION * duration, ACCEL_FRACTION * duration
    d = np.maximum(np.abs(delta), 1e-12)
    v = d / (duration - 2 * tj - ta)
    a = v / (tj + ta)
    return v, a, a / tj


def jerk_limited_trajectory(start, goal, duration: float, rate: float = 1000.0) -> JointTrajectory:
    """Offline ruckig trajectory of the two actuated joints from rest at ``start`` to rest at ``goal``.

    Parameters
    ----------
    start, goal : array_like, shape (2,)
        Actuated angles (theta1, theta2), rad.
    duration : float
        Required duration, s, > 0.
    rate : float
        Sample rate of the returned samples, Hz.

    Returns
    -------
    JointTrajectory
        Time-optimal under the limits of :func:`_limits`, so its duration is ``duration``
        (checked to DURATION_TOL_S; if ruckig is off by more, the limits are time-scaled by the
        exact rest-to-rest law v ~ 1/T, a ~ 1/T^2, j ~ 1/T^3 once and the result checked again).

    Raises
    ------
    TrajectoryError
        On a bad duration or rate, or if ruckig fails or misses the duration.
    """
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    start, goal = np.asarray(start, float).reshape(2), np.asarray(goal, float).reshape(2)
    duration, rate = float(duration), float(rate)
    if not (math.isfinite(duration) and 0 < duration <= 600):
        raise TrajectoryError(f"duration = {duration!r}: expected 0 < duration <= 600 s")
    if not (math.isfinite(rate) and 1 <= rate <= 1e5):
        raise TrajectoryError(f"rate = {rate!r}: expected 1..100000 Hz")
    if not (np.all(np.isfinite(start)) and np.all(np.isfinite(goal))):
        raise TrajectoryError(f"start {start.tolist()}, goal {goal.tolist()}: must be finite")
    v, a, j = _limits(goal - start, duration)

    def solve(v, a, j):
        inp = InputParameter(2)
        inp.current_position, inp.target_position = start.tolist(), goal.tolist()
        inp.current_velocity = inp.current_acceleration = [0.0, 0.0]
        inp.target_velocity = inp.target_acceleration = [0.0, 0.0]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = v.tolist(), a.tolist(), j.tolist()
        traj = Trajectory(2)
        res = Ruckig(2).calculate(inp, traj)
        if res not in (Result.Working, Result.Finished):
            raise TrajectoryError(f"ruckig: {res} for {start.tolist()} -> {goal.tolist()} in {duration} s")
        return traj

    traj = solve(v, a, j)
    if abs(traj.duration - duration) > DURATION_TOL_S:
        s = traj.duration / duration
        v, a, j = v * s, a * s**2, j * s**3
        traj = solve(v, a, j)
    if abs(traj.duration - duration) > DURATION_TOL_S:
        raise TrajectoryError(f"ruckig duration {traj.duration!r} s: misses the required {duration!r} s")
    t = np.arange(0.0, duration, 1.0 / rate)
    if duration - t[-1] < 1e-9:
        t = t[:-1]
    t = np.append(t, duration)
    samples = [traj.at_time(float(tk)) for tk in t]
    p = np.array([s[0] for s in samples], float)
    vel = np.array([s[1] for s in samples], float)
    acc = np.array([s[2] for s in samples], float)
    jerk = np.array([pr.j for pr in traj.profiles[0]], float).T
    phase = np.array([pr.t for pr in traj.profiles[0]], float).T
    return JointTrajectory(t=t, p=p, v=vel, a=acc, duration=float(traj.duration), start=start, goal=goal,
                           v_max=v, a_max=a, j_max=j, jerk=jerk, phase_times=phase)


def to_reference(traj: JointTrajectory) -> PiecewiseLinear:
    """The trajectory as a 1 kHz piecewise-linear reference (knots at its sample times).

    Position at each knot is ruckig's; the slope on [t_k, t_k+1) is the secant
    (p_k+1 - p_k) / (t_k+1 - t_k), so the reference is continuous and its slope (the PD's
    velocity reference) is the derivative of its position: the secant equals ruckig's velocity
    at the segment's mid-point to within j_max h^2 / 24 (4e-6 rad/s on B's ZV-length S-curve). The
    reference starts at exactly ``start`` and holds exactly ``goal`` from t = duration on.
    """
    t, p = traj.t, traj.p.copy()
    p[0], p[-1] = traj.start, traj.goal
    slope = np.zeros_like(p)
    slope[:-1] = np.diff(p, axis=0) / np.diff(t)[:, None]
    return PiecewiseLinear(t, p, slope, traj.start)


# ----------------------------------------------------------------------------- study
def _row(label: str, kind: str, r: RunResult, t_end: float, unshaped: RunResult, common_time: float) -> dict:
    m = move_metrics(r)
    c = comparison_metrics(r, unshaped, t_end, common_time) if kind != "step" else None
    return {"label": label, "kind": kind, "move_time_s": t_end,
            "residual_vibration_m": residual_vibration_m(r.t, r.ee, r.goal, t_end),
            "energy_at_common_time_J": value_at(r.t, r.energy, common_time),
            "pre_pct": 100.0 if c is None else c["pre_pct"],
            "peak_torque": m["peak_torque"], "overshoot_pct": m["overshoot_pct"],
            "settling_time_s": m["settling_time_s"], "final_error_m": m["final_error_m"],
            "outcome": m["outcome"]["verdict"], "why": m["outcome"]["why"],
            "singularity_crossings": len(m["singularity_crossings"])}


def compare_move(robot: RobotDescription, move: str, settings: IntegratorSettings | None = None,
                 duration: float = 6.0, shapers=SHAPERS_COMPARED) -> dict:
    """The unshaped step, each mean multi-mode shaper and an S-curve of each shaper's duration.

    Returns {"move", "common_time_s", "rows": [...], "runs": {label: RunResult},
    "trajectories": {label: JointTrajectory}}.
    """
    settings = settings or IntegratorSettings()
    start, goal = TRAJECTORIES[move]
    sc = Scenario(start, goal, duration=duration, integrator=settings)
    unshaped = run(robot, sc)
    shaped, t_end = {}, {}
    for fam in shapers:
        o = simulate_move(robot, sc, ShaperConfig(fam, "all", "mean", "step"), unshaped=unshaped)
        label = f"{fam.upper()} (mean, all modes)"
        shaped[label], t_end[label] = o.shaped, float(o.result["metrics"]["t_s"])
    qa, qb = unshaped.q_start[[0, 2]], unshaped.q_goal[[0, 2]]
    scurves, trajs = {}, {}
    for fam, (label, t_s) in zip(shapers, list(t_end.items())):
        tr = jerk_limited_trajectory(qa, qb, t_s)
        lab = f"S-curve, T = T_{fam.upper()}"
        trajs[lab] = tr
        scurves[lab] = run(robot, sc, SignalReference(to_reference(tr)))
        t_end[lab] = tr.duration
    common = max(t_end.values()) + COMMON_MARGIN_S
    runs = {"step (unshaped)": unshaped}
    rows = [_row("step (unshaped)", "step", unshaped, 0.0, unshaped, common)]
    for fam, (sl, sh_run), (cl, c_run) in zip(shapers, shaped.items(), scurves.items()):
        rows.append(_row(sl, "shaper", sh_run, t_end[sl], unshaped, common))
        rows.append(_row(cl, "s-curve", c_run, t_end[cl], unshaped, common))
        runs[sl], runs[cl] = sh_run, c_run
    return {"move": move, "start": list(start), "goal": list(goal), "common_time_s": common, "rows": rows,
            "runs": runs, "trajectories": trajs,
            "limits": {k: {"v_max": tr.v_max.tolist(), "a_max": tr.a_max.tolist(), "j_max": tr.j_max.tolist(),
                           "duration_s": tr.duration} for k, tr in trajs.items()}}


def _plot_move(res: dict, path: Path) -> Path:
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save
    styles = {"step (unshaped)": ("0.5", "-")}
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red"]
    fig, axs = plt.subplots(3, 1, figsize=(11, 11), sharex=True)
    t_max = min(res["common_time_s"] + 2.0, res["runs"]["step (unshaped)"].t[-1])
    for i, row in enumerate(res["rows"]):
        lab = row["label"]
        pair = colors[((i - 1) // 2) % len(colors)]
        c, ls = styles.get(lab, (pair, "-" if row["kind"] == "shaper" else "--"))
        r = res["runs"][lab]
        d = np.linalg.norm(r.ee - r.goal[None], axis=1)
        axs[0].semilogy(r.t, np.maximum(d, 1e-9), ls, color=c, lw=1.2,
                        label=f"{lab}: ends {row['move_time_s']:.3f} s, "
                              f"residual {1e3 * row['residual_vibration_m']:.3f} mm")
        for j in range(2):
            axs[1 + j].plot(r.t, r.tau[:, j], ls, color=c, lw=1.0, label=lab)
        if row["kind"] != "step":
            for a in axs:
                a.axvline(row["move_time_s"], color=c, lw=0.6, ls=":")
    axs[0].axvline(res["common_time_s"], color="k", lw=0.8, ls="-.",
                   label=f"common time {res['common_time_s']:.3f} s")
    axs[0].set(ylabel="|p_E − p_goal| [m]", title="distance of E from the goal (dotted: end of each command)")
    axs[0].set_ylim(1e-6, None)
    axs[1].set(ylabel="τ1 [N m]", title="actuator 1 torque")
    axs[2].set(ylabel="τ2 [N m]", title="actuator 2 torque", xlabel="t [s]", xlim=(0, t_max))
    for a in axs:
        a.grid(alpha=0.3, which="both")
    axs[0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axs[1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle(f"Trajectory {res['move']}: {tuple(res['start'])} → {tuple(res['goal'])}: "
                 "input shaping vs jerk-limited trajectory of the same duration")
    fig.tight_layout()
    return save(fig, path)


def report_markdown(doc: dict) -> str:
    st = doc["integrator"]
    lines = ["# Input shaping vs a jerk-limited trajectory of the same duration "
             f"(preset `{doc['preset']}`)", "",
             f"{st['method']} dt = {st['dt']:g} s, continuous PD, {doc['duration_s']:g} s simulated per run; "
             f"{doc['runs']} runs in {doc['wall_s']:.1f} s. S-curves: ruckig 7-segment, jerk phases T/8, "
             "constant-acceleration phases T/8, cruise T/4, sampled at 1 kHz into a piecewise-linear "
             "reference.",
             "", "Move time = end of the command (last impulse / end of the S-curve); residual vibration = "
             "max |p_E − p_goal| after it; E(T_c) = residual energy at the common time T_c = end of the "
             "longest command + 0.5 s; PRE = 100 E(t_end)/E_unshaped(t_end).", ""]
    for mv, res in doc["moves"].items():
        lines += [f"## Trajectory {mv}: {tuple(res['start'])} → {tuple(res['goal'])} "
                  f"(T_c = {res['common_time_s']:.3f} s)", "",
                  "| command | move time [s] | residual vib. [mm] | E(T_c) [J] | PRE [%] | peak τ1, τ2 [N m] "
                  "| overshoot θ1, θ2 [%] | Ts (2 %) [s] | singularity crossings | E at the end [mm] |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in res["rows"]:
            # a command whose move ended off its goal or in other modes shows no PRE
            failed = r.get("outcome") == "failed"
            pre = "✗" if failed else fmt(r["pre_pct"], 3)
            end = f"✗ {r['why']}" if failed else fmt(r["final_error_m"], 3, 1e3) + (
                ", moving" if r.get("outcome") == "not_settled" else "")
            lines.append(f"| {r['label']} | {r['move_time_s']:.4f} "
                         f"| {fmt(r['residual_vibration_m'], 4, 1e3)} "
                         f"| {r['energy_at_common_time_J']:.3e} | {pre} "
                         f"| {fmt(r['peak_torque'], 3)} | {fmt(r['overshoot_pct'], 2)} "
                         f"| {fmt(r['settling_time_s'], 3)} | {r['singularity_crossings']} | {end} |")
        lines.append("")
    return "\n".join(lines)


def _compare_moves(context: tuple, moves: list) -> list[dict]:
    """The campaign engine's task: compare_move of each move of a chunk."""
    robot, settings, duration = context
    return [compare_move(robot, mv, settings, duration) for mv in moves]


def run_vs_trajectory(robot: RobotDescription, out_dir, moves=("A", "B", "C"), progress=None,
                      settings: IntegratorSettings | None = None, duration: float = 6.0,
                      execution=None) -> dict:
    """The study on ``moves``; writes vs_trajectory.md, vs_trajectory.json, vs_trajectory_<move>.png.

    progress : callable(done, total), called after each move. execution : where the moves run
    (a bringup_scripts.studies.engine.Execution, one move a chunk; default this process).
    Returns the JSON document plus, under "results", each move's compare_move() output (runs
    and trajectories; not in the JSON).
    """
    from bringup_scripts.studies.engine import Execution, map_items

    for mv in moves:
        if mv not in TRAJECTORIES:
            raise TrajectoryError(f"move {mv!r}: not one of {', '.join(TRAJECTORIES)}")
    settings = settings or IntegratorSettings()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ex = execution or Execution(1)
    ex = Execution(ex.workers, ex.scheduler, ex.chunk_size or 1)
    parts = map_items(_compare_moves, list(moves), (robot, settings, duration), ex, progress=progress).results
    results = dict(zip(moves, parts))
    pngs = {mv: str(_plot_move(results[mv], out_dir / f"vs_trajectory_{mv}.png")) for mv in moves}
    doc = {"preset": robot.name, "integrator": {"method": settings.method, "dt": settings.dt},
           "duration_s": duration, "runs": sum(len(r["runs"]) for r in results.values()),
           "wall_s": time.perf_counter() - t0,
           "moves": {mv: {k: v for k, v in r.items() if k not in ("runs", "trajectories")}
                     for mv, r in results.items()},
           "files": {"markdown": str(out_dir / "vs_trajectory.md"),
                     "json": str(out_dir / "vs_trajectory.json"), "png": pngs}}
    from bringup_scripts.files import write_text_atomic

    for path, text in ((out_dir / "vs_trajectory.md", report_markdown(doc)),
                       (out_dir / "vs_trajectory.json", json.dumps(finite_or_none(doc), indent=1))):
        write_text_atomic(path, text)
    doc["results"] = results
    return doc
