"""A recording's moves (from the shaper's accepted answers or the goal messages), one move as a
runner.RunResult, the shaper in force, and its metrics against a baseline."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bringup_scripts.simulation.metrics import comparison_metrics, move_metrics
from bringup_scripts.recording.goals import answer_of
from bringup_scripts.simulation.baseline import digest_run
from bringup_scripts.reports.recording import Recording, ReportError, Series


# ----------------------------------------------------------------------------- moves
def moves(rec: Recording) -> list[dict]:
    """The moves of a recording: [{"t0" (s, sim time), "goal" (x, y), "id"}], in order.

    Where the shaper applied a goal (goal/status ``started``, its ``t_start``); else at the
    first state after each goal the shaper accepted (goal/status ``accepted``: the answer
    carries the goal, so a goal message the recorder missed is not a missed move); else
    after each goal message (older recordings, no shaper); else the offline scenario's goal.
    """
    started, accepted = [], []
    for s in rec.goal_status:
        a = answer_of(s["values"])
        if a is None or a.point is None:
            continue
        t_start = s["values"].get("t_start")
        if a.state == "started" and isinstance(t_start, (int, float)) and not isinstance(t_start, bool):
            started.append({"t0": float(t_start), "goal": a.point, "id": a.goal_id})
        elif a.state == "accepted":
            accepted.append({"log_ns": s["log_ns"], "point": a.point, "id": a.goal_id})
    if started:
        return started
    goals = accepted or [dict(g, id=None) for g in rec.goals]
    if goals:
        # the shaper applies a goal at the first state after it arrived
        t_goal = rec.sim_time([g["log_ns"] for g in goals])
        t = rec.joint_states.t
        out = []
        for g, tg in zip(goals, t_goal):
            k = min(int(np.searchsorted(t, tg - 1e-12)), len(t) - 1)
            out.append({"t0": float(t[k]), "goal": tuple(g["point"]), "id": g["id"]})
        return out
    sc = rec.custom.get("scenario")
    if isinstance(sc, dict):
        return [{"t0": float(sc.get("goal_time", 0.0)), "goal": tuple(sc["goal"]), "id": 1}]
    raise ReportError(
        f"{rec.path}: no goal, goal/status or scenario in the recording; "
        "nothing says where the robot was sent"
    )


def pick_move(moves_: list[dict], move: int | None, path) -> tuple[int, dict, float]:
    """(index, move, end time) of move ``move`` (0-based; None or -1: the last)."""
    if not moves_:
        raise ReportError(f"{path}: the recording has no move")
    idx = len(moves_) - 1 if move is None or move == -1 else move
    if not 0 <= idx < len(moves_):
        raise ReportError(
            f"{path}: move {move + 1} requested, the recording has "
            + (f"{len(moves_)} (1..{len(moves_)})" if len(moves_) > 1 else "one (1)")
        )
    end = moves_[idx + 1]["t0"] if idx + 1 < len(moves_) else math.inf
    return idx, moves_[idx], end


def series_on(series: Series | None, ns: np.ndarray, key: str, cols: int) -> np.ndarray:
    """Column values of a series at the stamps ns (exact where the stamps match, else linear)."""
    if series is None or len(series) == 0:
        return np.full((len(ns), cols), np.nan)
    data = series.data[key]
    if data.ndim != 2 or data.shape[1] != cols:
        return np.full((len(ns), cols), np.nan)
    idx = np.searchsorted(series.ns, ns)
    idx_c = np.minimum(idx, len(series) - 1)
    exact = series.ns[idx_c] == ns
    out = np.empty((len(ns), cols))
    for c in range(cols):
        out[:, c] = np.interp(ns.astype(float), series.ns.astype(float), data[:, c])
    out[exact] = data[idx_c[exact]]
    return out


def recorded_run(rec: Recording, robot, move: int | None = 0):
    """One move of a recording as a RunResult (times relative to the move's start).

    Parameters
    ----------
    rec : Recording
    robot : RobotDescription
        Geometry, gains and limits of the recorded robot.
    move : int or None
        Index of the move (0 = first; None or -1 = last).

    Returns
    -------
    RunResult
        ``t`` from the joint_states stamps; q, qd and the applied torques (joint_states
        effort of theta1, theta2) from joint_states; E from end_effector where it has a
        message for every state, else by forward kinematics of q; the energy by
        ``runner.energy_series``; the events from the singularity topic. ``shaper`` holds
        the recorded design (custom_data) or the last shaper/status of the move.
    """
    from bringup_scripts.simulation.runner import RunResult, Scenario, energy_series
    from pkm_plant.dynamics import platform_position
    from pkm_plant.kinematics import constraint_residual, inverse_kinematics
    from pkm_plant.plant import SingularityEvent

    idx, mv, t_end = pick_move(moves(rec), move, rec.path)
    js = rec.joint_states
    t0 = mv["t0"]
    t0_ns = round(t0 * 1e9)
    end_ns = math.inf if math.isinf(t_end) else round(t_end * 1e9)
    sel = (js.ns >= t0_ns) & (js.ns < end_ns)
    if sel.sum() < 2:
        raise ReportError(
            f"{rec.path}: move {idx} has {int(sel.sum())} joint_states samples; need two or more"
        )
    ns = js.ns[sel]
    t = (ns - t0_ns) / 1e9 if t0_ns else ns / 1e9
    q = np.ascontiguousarray(js.data["position"][sel])
    qd = np.ascontiguousarray(js.data["velocity"][sel])
    effort = (
        js.data["effort"][sel] if js.data["effort"].ndim == 2 and js.data["effort"].shape[1] == 4 else None
    )
    tau = effort[:, [0, 2]] if effort is not None else series_on(rec.effort_command, ns, "effort", 2)
    ref = series_on(rec.reference, ns, "position", 2)
    ref_dot = series_on(rec.reference, ns, "velocity", 2)
    lam = series_on(rec.constraint_forces, ns, "lam", 2)
    p = robot.params_array()
    if rec.end_effector is not None and np.isin(ns, rec.end_effector.ns).all():
        ee = series_on(rec.end_effector, ns, "p", 2)
    else:
        ee = np.array([platform_position(qi, p) for qi in q])
    q_start = q[0].copy()
    goal = np.asarray(mv["goal"], float)
    q_goal = inverse_kinematics(robot, goal, near=q_start)
    sc = rec.custom.get("scenario") if rec.offline and idx == 0 else None
    start = (
        np.asarray(sc["start"], float) if isinstance(sc, dict) else np.asarray(platform_position(q_start, p))
    )
    residual = np.abs(constraint_residual(robot, q)).max(axis=1)
    saturated = np.abs(tau) >= np.asarray(robot.tau_max, float)[None, :]
    energy = energy_series(robot, q, qd, q_goal[[0, 2]])
    events = []
    for s in rec.singularity:
        v = s["values"]
        try:
            te = float(v["t"])
        except (KeyError, TypeError, ValueError):
            continue
        if t0 - 1e-12 <= te < t_end:
            events.append(
                SingularityEvent(
                    te - t0, str(v.get("kind", s["message"])), float(v.get("value_before", math.nan))
                )
            )
    max_drift = float(rec.custom.get("max_drift", 0.0)) if rec.offline else 0.0
    scenario = None
    try:
        if isinstance(sc, dict):
            from pkm_plant.integrators import IntegratorSettings

            integ = sc.get("integrator") or {}
            scenario = Scenario(
                start=tuple(sc["start"]),
                goal=tuple(sc["goal"]),
                duration=float(sc["duration"]),
                control_rate=sc.get("control_rate"),
                trace_rate=float(sc.get("trace_rate", 1000.0)),
                goal_time=float(sc.get("goal_time", 0.0)),
                integrator=IntegratorSettings(
                    method=integ.get("method", "ode3"), dt=float(integ.get("dt", 1e-4))
                ),
            )
        else:
            h = float(np.median(np.diff(t))) if len(t) > 1 else 1e-3
            scenario = Scenario(
                start=tuple(start),
                goal=tuple(goal),
                duration=max(float(t[-1]), h),
                control_rate=min(max(1.0 / h, 1.0), 1e5),
                trace_rate=min(max(1.0 / h, 1.0), 1e5),
            )
    except (ValueError, KeyError, TypeError):
        scenario = None
    run = RunResult(
        t=t,
        q=q,
        qd=qd,
        tau=np.ascontiguousarray(tau),
        ref=ref,
        ref_dot=ref_dot,
        ee=ee,
        lam=lam,
        residual=residual,
        saturated=saturated,
        energy=energy,
        q_start=q_start,
        q_goal=q_goal,
        start=start,
        goal=goal,
        events=events,
        max_drift=max_drift,
        robot=robot,
        scenario=scenario,
    )
    run.shaper = shaper_of(rec, idx, t0, t_end)
    run.origin = t0  # sim time of the run's t = 0
    return run


def shaper_of(rec: Recording, idx: int, t0: float, t_end: float) -> dict | None:
    if rec.offline and idx == 0 and isinstance(rec.custom.get("shaper"), dict):
        return dict(rec.custom["shaper"])
    if not rec.shaper_status:
        return None
    ts = rec.sim_time([s["log_ns"] for s in rec.shaper_status])
    last = None
    for s, ti in zip(rec.shaper_status, ts):
        if ti < t0 - 1e-9 or ti >= t_end:
            continue
        imp = s["values"].get("impulses") or {}
        if imp.get("times_s") is not None and imp.get("t0") is not None and abs(float(imp["t0"]) - t0) < 1e-6:
            last = s["values"]
    if last is None:
        return None
    imp = last["impulses"]
    return {
        "family": last.get("family"),
        "modes": last.get("modes"),
        "design": last.get("design"),
        "profile": last.get("profile"),
        "times_s": [float(imp["t0"]) - t0 + x for x in imp["times_s"]],
        "amplitudes": list(imp["amplitudes"]),
        "poles": [last.get("poles")],
    }


def shaper_end(rec: Recording, run, move: int | None = 0) -> float | None:
    """t_s (s, relative to the move start): the end of the shaped command, or None if unshaped.

    From custom_data (offline: ``ShapedReference.last_impulse_time()``), else for a step
    profile the last impulse of the recorded design, else the first sample from which the
    recorded reference stays constant (within one sample of the exact value).
    """
    idx = pick_move(moves(rec), move, rec.path)[0]
    if rec.offline and idx == 0 and "t_s" in rec.custom:
        return None if rec.custom["t_s"] is None else float(rec.custom["t_s"])
    sh = run.shaper
    if sh is not None and sh.get("family") in (None, "none"):
        return None
    if sh is not None and sh.get("profile", "step") == "step" and sh.get("times_s"):
        return float(max(sh["times_s"]))
    ref = run.ref
    if not np.all(np.isfinite(ref)):
        return None
    moving = np.nonzero(np.any(ref != ref[-1][None, :], axis=1))[0]
    return float(run.t[moving[-1] + 1]) if moving.size and moving[-1] + 1 < len(run.t) else float(run.t[0])


# ----------------------------------------------------------------------------- metrics
def recording_metrics(
    rec: Recording, robot, move: int | None = 0, baseline: Recording | None = None, baseline_robot=None
) -> tuple[dict, Any, Any]:
    """The metrics (docs/design-notes.md) of one move of a recording.

    Returns
    -------
    (metrics, run, baseline_run)
        ``metrics`` has the keys of ``pkm simulate --json``'s metrics: ``move_metrics``,
        and with a baseline (``baseline`` recording, else custom_data's digest) the
        ``comparison_metrics`` and ``unshaped``; ``baseline_run`` is the RunResult of
        the baseline recording (None with a digest or without baseline).
    """
    run = recorded_run(rec, robot, move)
    m = move_metrics(run)
    t_s = shaper_end(rec, run, move)
    base_run = None
    if baseline is not None:
        base_run = recorded_run(baseline, baseline_robot or robot, 0)
        if t_s is None:
            t_s = 0.0
        m.update(comparison_metrics(run, base_run, t_s))
        m["unshaped"] = move_metrics(base_run)
    elif rec.offline and isinstance(rec.custom.get("baseline"), dict) and t_s is not None:
        digest = rec.custom["baseline"]
        if abs(float(digest["t_s"]) - t_s) > 1e-12:
            raise ReportError(
                f"{rec.path}: custom_data baseline is for t_s = {digest['t_s']}, the run's is {t_s}"
            )
        m.update(comparison_metrics(run, digest_run(digest), t_s))
        m["unshaped"] = digest["metrics"]
    return m, run, base_run


def baseline_missing(rec: Recording, t_s: float | None) -> str:
    """Why a report of ``rec`` (without ``--baseline``) has no PRE and PRV, in one phrase."""
    hint = "pass --baseline DIR, a recording of the same move unshaped"
    if rec.metadata_source is None:
        return (f"the recording has no metadata (no metadata.yaml, and its MCAP file no rosbag2 metadata "
                f"record), so nothing says it is an offline run with its unshaped digest; {hint}")
    if not rec.custom:
        return f"its metadata ({rec.metadata_source}) has no pkm custom_data, so no unshaped digest; {hint}"
    if rec.offline and t_s is None:
        return "the run is unshaped: PRE and PRV compare a shaped run with the unshaped one"
    if rec.offline:
        return f"the offline recording carries no unshaped digest (custom_data pkm.baseline); {hint}"
    return f"a {rec.custom.get('source', 'live')} recording holds no unshaped run of its moves; {hint}"
