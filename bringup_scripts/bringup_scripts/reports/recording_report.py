"""Reports of recordings: the metrics of docs/design-notes.md (Metrics) and PNG plots from a rosbag2/MCAP bag.

A recording made by ``pkm record`` (live graph), ``pkm simulate --record`` (offline) or
``ros2 bag record`` of the same topics is read into a :class:`Recording` (time series keyed
by header stamps, i.e. simulated time), one move of it is turned back into a
:class:`~bringup_scripts.simulation.runner.RunResult` (:func:`recorded_run`) and measured with
:mod:`bringup_scripts.simulation.metrics` -- the same functions the offline runner's
results go through, so the report of an offline recording equals the offline metrics.

Which move: the moves of a recording start where the shaper applied a goal (goal/status
``started``, its ``t_start``), else at the goal messages, else at the scenario of an
offline recording; each runs until the next one starts. Times in the report are relative
to the move's start. The robot (needed for the goal configuration and the energy) comes
from the recording's ``custom_data`` (offline recordings carry it) or ``--preset/--params``.

PRE and PRV need the unshaped run of the same move: either another recording
(``--baseline DIR``) or the digest an offline recording carries in ``custom_data``
(``pkm.baseline``): the unshaped run's metrics and the few samples of it that
:func:`~bringup_scripts.simulation.metrics.comparison_metrics` reads (the two samples around
t_s, the torque peaks, the largest deviation after t_s, the last excursion out of the
settling band and its successor, the first and last sample). Those functions give the same
numbers on the digest as on the whole run (see :func:`baseline_digest`), so no formula is
repeated here.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bringup_scripts.files import write_text_atomic
from pkm_msgs_py.json_values import json_default
from bringup_scripts.reports.recording import (ReportError, load_recording,
                                               robot_of)
from bringup_scripts.reports.moves import (pick_move, baseline_missing, moves, recording_metrics, shaper_end)
from bringup_scripts.reports.render import report_markdown, report_plots, metrics_table

__all__ = ["write_report", "compare_recordings", "compare_markdown"]


# ----------------------------------------------------------------------------- entry point
def write_report(
    path,
    out=None,
    robot=None,
    baseline=None,
    move: int | None = 0,
    namespace: str | None = None,
    plots: bool = True,
) -> dict:
    """Report of a recording: ``report.md``, ``report.json`` and PNG plots in ``out``.

    Parameters
    ----------
    path : str or Path
        Recording (bag directory or .mcap).
    out : str or Path, optional
        Output folder (default ``<recording>_report`` beside it).
    robot : RobotDescription, optional
        Overrides the recording's robot.
    baseline : str or Path, optional
        Recording of the unshaped run of the same move (for PRE/PRV).
    move : int or None
        Which move (0 = first, None = last).
    namespace : str, optional
        The graph's namespace in the recording(s).
    plots : bool
        Write the PNGs.

    Returns
    -------
    dict
        The report document (also in report.json).
    """
    rec = load_recording(path, namespace, _planar(robot))
    rob = robot_of(rec, robot)
    base = load_recording(baseline, namespace, _planar(robot)) if baseline is not None else None
    base_robot = robot_of(base, robot) if base is not None else None
    if _planar(rob) or _planar(base_robot):
        from bringup_scripts.reports.planar_report import write_planar_report

        _same_kind(path, rob, baseline, base_robot)
        return write_planar_report(rec, rob, path, out, base, base_robot, move, plots)
    m, run, base_run = recording_metrics(rec, rob, move, base, base_robot)
    ms = moves(rec)
    idx = pick_move(ms, move, rec.path)[0]
    t_s = m.get("t_s")
    src = Path(path)
    out = Path(out) if out is not None else src.with_name(src.name.removesuffix(".mcap") + "_report")
    out.mkdir(parents=True, exist_ok=True)
    doc = {
        "recording": str(src),
        "source": "offline" if rec.offline else "live",
        "robot": rob.name,
        "namespace": rec.namespace,
        "move": {
            "index": idx,
            "number": idx + 1,
            "count": len(ms),
            "t0": ms[idx]["t0"],
            "start": run.start.tolist(),
            "goal": run.goal.tolist(),
            "samples": len(run.t),
            "duration_s": float(run.t[-1] - run.t[0]),
        },
        "shaper": run.shaper,
        "baseline": (
            str(baseline)
            if baseline is not None
            else "custom_data digest of the offline unshaped run"
            if "unshaped" in m
            else None
        ),
        "baseline_missing": None if "unshaped" in m else baseline_missing(rec, shaper_end(rec, run, move)),
        "metrics": m,
        "plots": [],
    }
    if plots:
        title = (f"{src.name}: move {idx + 1} of {len(ms)}, ({run.start[0]:.3g}, {run.start[1]:.3g}) → "
                 f"({run.goal[0]:.3g}, {run.goal[1]:.3g}) m, robot {rob.name}")
        doc["plots"] = [str(p) for p in report_plots(rec, run, base_run, t_s, rob, out, title)]
    write_text_atomic(out / "report.json", json.dumps(doc, indent=1, default=json_default) + "\n")
    write_text_atomic(out / "report.md", report_markdown(doc))
    doc["out"] = str(out)
    return doc


# ----------------------------------------------------------------------------- comparing two recordings
def compare_recordings(a, b, robot=None, move: int | None = 0, namespace: str | None = None) -> dict:
    """How two recordings of a move differ: joints over their common times, and their metrics.

    B is interpolated linearly onto A's samples inside the common time span (times
    relative to each move's start). Returns a JSON-ready dict with the largest
    differences (joint angles in rad, E in m, torques in N m) and both metric sets.
    """
    rec_a, rec_b = load_recording(a, namespace, _planar(robot)), load_recording(b, namespace, _planar(robot))
    rob_a, rob_b = robot_of(rec_a, robot), robot_of(rec_b, robot)
    if _planar(rob_a) or _planar(rob_b):
        from bringup_scripts.reports.planar_report import compare_planar

        _same_kind(a, rob_a, b, rob_b)
        return compare_planar(rec_a, rob_a, rec_b, rob_b, move)
    m_a, run_a, _ = recording_metrics(rec_a, rob_a, move)
    m_b, run_b, _ = recording_metrics(rec_b, rob_b, move)
    lo, hi = max(run_a.t[0], run_b.t[0]), min(run_a.t[-1], run_b.t[-1])
    sel = (run_a.t >= lo - 1e-12) & (run_a.t <= hi + 1e-12)
    if hi < lo or sel.sum() == 0:
        raise ReportError(
            f"{a} and {b} have no common time span ({run_a.t[0]:.3f}-{run_a.t[-1]:.3f} s vs "
            f"{run_b.t[0]:.3f}-{run_b.t[-1]:.3f} s)"
        )
    t = run_a.t[sel]

    def on_a(run, arr):
        return np.column_stack([np.interp(t, run.t, arr[:, k]) for k in range(arr.shape[1])])

    dq = np.abs(run_a.q[sel] - on_a(run_b, run_b.q))
    dee = np.linalg.norm(run_a.ee[sel] - on_a(run_b, run_b.ee), axis=1)
    dtau = np.abs(run_a.tau[sel] - on_a(run_b, run_b.tau))
    k = int(np.argmax(dq.max(axis=1)))
    return {
        "a": str(a),
        "b": str(b),
        "robots": [rob_a.name, rob_b.name],
        "common": {"t_from_s": float(lo), "t_to_s": float(hi), "samples": int(sel.sum())},
        "max_joint_difference_rad": dq.max(axis=0).tolist(),
        "max_abs_joint_difference_rad": float(dq.max()),
        "at_time_s": float(t[k]),
        "max_end_effector_difference_m": float(dee.max()),
        "max_torque_difference_Nm": dtau.max(axis=0).tolist(),
        "same_goal": bool(np.allclose(run_a.goal, run_b.goal, atol=1e-9)),
        "metrics": {"a": m_a, "b": m_b},
    }


def _planar(robot) -> bool:
    return getattr(robot, "kind", None) == "planar"


def _same_kind(a, rob_a, b, rob_b) -> None:
    if b is not None and _planar(rob_a) != _planar(rob_b):
        kinds = ["a planar robot" if _planar(r) else "the five-bar" for r in (rob_a, rob_b)]
        raise ReportError(f"{a} is a recording of {kinds[0]}, {b} of {kinds[1]}: not the same robot")


def compare_markdown(doc: dict) -> str:
    """Markdown of :func:`compare_recordings`: the differences, then the metrics side by side."""
    if doc.get("kind") == "planar":
        from bringup_scripts.reports.planar_report import compare_planar_markdown

        return compare_planar_markdown(doc)
    dq = doc["max_joint_difference_rad"]
    c = doc["common"]
    lines = [
        f"# `{doc['a']}` (A) vs `{doc['b']}` (B)",
        "",
        f"Common time span {c['t_from_s']:.4f}-{c['t_to_s']:.4f} s from each move's start "
        f"({c['samples']} samples of A, B interpolated onto them)"
        + ("" if doc["same_goal"] else "; **the goals differ**")
        + ".",
        "",
        "| largest difference | value |",
        "|---|---|",
        f"| θ1, φ1, θ2, φ2 [rad] | {', '.join(f'{v:.3e}' for v in dq)} |",
        f"| any joint [rad] | {doc['max_abs_joint_difference_rad']:.3e} (t = {doc['at_time_s']:.4f} s) |",
        f"| E [m] | {doc['max_end_effector_difference_m']:.3e} |",
        f"| τ1, τ2 [N m] | {', '.join(f'{v:.3e}' for v in doc['max_torque_difference_Nm'])} |",
        "",
        metrics_table({"A": doc["metrics"]["a"], "B": doc["metrics"]["b"]}),
        "",
    ]
    return "\n".join(lines)
