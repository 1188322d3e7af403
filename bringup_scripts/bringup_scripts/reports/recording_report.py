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
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bringup_scripts.simulation.metrics import comparison_metrics, move_metrics
from bringup_scripts.files import write_text_atomic
from bringup_scripts.formatting import fmt
from bringup_scripts.recording import BagError, BagReader
from bringup_scripts.recording.goals import answer_of
from pkm_msgs_py.convert import stamp_ns, status_values
from pkm_msgs_py.json_values import json_default
from bringup_scripts.simulation.baseline import digest_run

__all__ = [
    "Recording",
    "ReportError",
    "load_recording",
    "recorded_run",
    "recording_metrics",
    "baseline_missing",
    "robot_of",
    "write_report",
    "metrics_table",
    "moves",
    "shaper_end",
    "open_bag",
    "compare_recordings",
    "compare_markdown",
    "CUSTOM_PREFIX",
]

CUSTOM_PREFIX = "pkm."


class ReportError(ValueError):
    """A recording lacks what a report needs (topics, a goal, the robot); the message says what."""


# ----------------------------------------------------------------------------- reading
def open_bag(path) -> BagReader:
    """A BagReader of a complete, intact recording; BagError (one line, pointing to ``pkm
    recover``) for a missing, damaged (a chunk's CRC fails) or cut file.

    Every chunk's CRC is checked first (recording.integrity.check), so a report is never made of a
    recording with damaged bytes, and a damaged one is refused before any of it is decoded.
    """
    from bringup_scripts.recording.integrity import check, damage_line

    result = check(path)
    if result.damaged:
        raise BagError(damage_line(result, path))
    reader = BagReader(path)
    if reader.truncated or result.truncated:
        why = (reader.warning or "no footer").splitlines()[0]
        raise BagError(
            f"{path}: the recording is truncated ({why}); `pkm salvage {path}` salvages the complete "
            "part into a new recording"
        )
    return reader


@dataclass
class Series:
    """Messages of one topic sorted by header stamp: ``ns`` (int64), ``t`` (s) and columns."""

    ns: np.ndarray
    log_ns: np.ndarray
    data: dict[str, np.ndarray]

    @property
    def t(self) -> np.ndarray:
        return self.ns / 1e9

    def __len__(self) -> int:
        return len(self.ns)


def _series(rows: list[tuple[int, int, dict[str, Any]]]) -> Series:
    """Sort (stamp ns, log ns, values) by stamp; keep the last message of a repeated stamp."""
    rows = sorted(rows, key=lambda r: (r[0], r[1]))
    keep = [i for i in range(len(rows)) if i + 1 == len(rows) or rows[i + 1][0] != rows[i][0]]
    rows = [rows[i] for i in keep]
    keys = rows[0][2].keys() if rows else ()
    return Series(
        np.array([r[0] for r in rows], dtype=np.int64),
        np.array([r[1] for r in rows], dtype=np.int64),
        {k: np.array([r[2][k] for r in rows], dtype=float) for k in keys},
    )


@dataclass
class Recording:
    """What a report reads from a bag: the graph's topics as arrays and lists."""

    path: Path
    namespace: str
    custom: dict[str, Any]
    topics: dict[str, str]
    metadata_source: str | None
    """Where custom_data came from: metadata.yaml, the MCAP's rosbag2 metadata record, or None."""
    joint_states: Series
    reference: Series | None
    effort_command: Series | None
    end_effector: Series | None
    constraint_forces: Series | None
    goals: list[dict] = field(default_factory=list)
    goal_status: list[dict] = field(default_factory=list)
    shaper_status: list[dict] = field(default_factory=list)
    singularity: list[dict] = field(default_factory=list)

    @property
    def offline(self) -> bool:
        return self.custom.get("source") == "offline"

    def sim_time(self, log_ns) -> np.ndarray:
        """Simulated time (s) of log times (ns), interpolated on the joint_states' (log, stamp) pairs."""
        js = self.joint_states
        order = np.argsort(js.log_ns, kind="stable")
        return np.interp(np.asarray(log_ns, dtype=float), js.log_ns[order].astype(float), js.t[order])


def _detect_namespace(topics: dict[str, str], custom: dict[str, Any]) -> str:
    if isinstance(custom.get("namespace"), str):
        return custom["namespace"].rstrip("/")
    for name, type_name in topics.items():
        if name.endswith("/joint_states") and type_name == "sensor_msgs/msg/JointState":
            return name[: -len("/joint_states")]
    raise ReportError(f"no joint_states topic (sensor_msgs/msg/JointState) among {sorted(topics)}")


def _custom(reader: BagReader) -> dict[str, Any]:
    raw = (reader.metadata or {}).get("custom_data") or {}
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if not str(key).startswith(CUSTOM_PREFIX):
            continue
        try:
            out[str(key)[len(CUSTOM_PREFIX) :]] = json.loads(value)
        except (TypeError, ValueError):
            out[str(key)[len(CUSTOM_PREFIX) :]] = value
    return out


def load_recording(path, namespace: str | None = None) -> Recording:
    """Read the graph's topics of a recording (any rosbag2 MCAP with them).

    Parameters
    ----------
    path : str or Path
        Bag directory or .mcap file.
    namespace : str, optional
        The graph's namespace in the recording (default: from custom_data, else the
        namespace of its joint_states topic).

    Raises
    ------
    BagError
        Missing, corrupt or truncated recording.
    ReportError
        No joint_states in the recording.
    """
    reader = open_bag(path)
    topics = {name: info.type_name for name, info in reader.topics.items()}
    custom = _custom(reader)
    ns = namespace.rstrip("/") if namespace is not None else _detect_namespace(topics, custom)

    def name(rel: str) -> str:
        return f"{ns}/{rel}"

    wanted = {
        name(t)
        for t in (
            "joint_states",
            "reference",
            "effort_command",
            "end_effector",
            "constraint_forces",
            "goal",
            "goal/status",
            "shaper/status",
            "singularity",
        )
    }
    present = sorted(wanted & set(topics))
    if name("joint_states") not in topics:
        raise ReportError(f"{path}: no {name('joint_states')} in the recording (topics: {sorted(topics)})")
    rows: dict[str, list] = {t: [] for t in present}
    for topic, _, log_ns, msg in reader.messages(present):
        rel = topic[len(ns) + 1 :]
        if rel in ("joint_states", "reference", "effort_command"):
            rows[topic].append(
                (
                    stamp_ns(msg.header.stamp),
                    log_ns,
                    {
                        "position": list(msg.position),
                        "velocity": list(msg.velocity),
                        "effort": list(msg.effort),
                    },
                )
            )
        elif rel == "end_effector":
            rows[topic].append((stamp_ns(msg.header.stamp), log_ns, {"p": [msg.point.x, msg.point.y]}))
        elif rel == "constraint_forces":
            rows[topic].append((stamp_ns(msg.header.stamp), log_ns, {"lam": [msg.vector.x, msg.vector.y]}))
        elif rel == "goal":
            rows[topic].append(
                {
                    "log_ns": log_ns,
                    "stamp_ns": stamp_ns(msg.header.stamp),
                    "point": (float(msg.point.x), float(msg.point.y)),
                    "frame": msg.header.frame_id,
                }
            )
        else:
            level = msg.level[0] if isinstance(msg.level, (bytes, bytearray)) else int(msg.level)
            rows[topic].append(
                {"log_ns": log_ns, "level": level, "message": msg.message, "values": status_values(msg)}
            )

    def series(rel: str) -> Series | None:
        got = rows.get(name(rel))
        if not got:
            return None
        got = [r for r in got if all(len(r[2][f]) == len(got[0][2][f]) for f in got[0][2])]
        return _series(got)

    js = series("joint_states")
    if js is None or js.data["position"].ndim != 2 or js.data["position"].shape[1] != 4:
        raise ReportError(f"{path}: {name('joint_states')} has no messages with four joint positions")
    return Recording(
        path=Path(path),
        namespace=ns,
        custom=custom,
        topics=topics,
        metadata_source=reader.metadata_source,
        joint_states=js,
        reference=series("reference"),
        effort_command=series("effort_command"),
        end_effector=series("end_effector"),
        constraint_forces=series("constraint_forces"),
        goals=rows.get(name("goal"), []),
        goal_status=rows.get(name("goal/status"), []),
        shaper_status=rows.get(name("shaper/status"), []),
        singularity=rows.get(name("singularity"), []),
    )


# ----------------------------------------------------------------------------- the robot
def robot_of(rec: Recording, override=None):
    """The robot of a recording: ``override`` if given, else custom_data's, else the paper preset."""
    from pkm_msgs_py.robot import from_flat, load_preset

    if override is not None:
        return override
    desc = rec.custom.get("robot")
    if isinstance(desc, dict) and isinstance(desc.get("params"), dict):
        return from_flat(desc["params"], name=str(desc.get("preset", "recording")))
    return load_preset("paper")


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


def _pick(moves_: list[dict], move: int | None, path) -> tuple[int, dict, float]:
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


def _on(series: Series | None, ns: np.ndarray, key: str, cols: int) -> np.ndarray:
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

    idx, mv, t_end = _pick(moves(rec), move, rec.path)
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
    tau = effort[:, [0, 2]] if effort is not None else _on(rec.effort_command, ns, "effort", 2)
    ref = _on(rec.reference, ns, "position", 2)
    ref_dot = _on(rec.reference, ns, "velocity", 2)
    lam = _on(rec.constraint_forces, ns, "lam", 2)
    p = robot.params_array()
    if rec.end_effector is not None and np.isin(ns, rec.end_effector.ns).all():
        ee = _on(rec.end_effector, ns, "p", 2)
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
    run.shaper = _shaper_of(rec, idx, t0, t_end)
    run.origin = t0  # sim time of the run's t = 0
    return run


def _shaper_of(rec: Recording, idx: int, t0: float, t_end: float) -> dict | None:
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
    idx = _pick(moves(rec), move, rec.path)[0]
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


# ----------------------------------------------------------------------------- text
def _cell(v, nd: int = 3) -> str:
    """A metrics-table cell: formatting.fmt, except that an empty list is '—', a float far
    from 1 (below 10^-nd or from 1e6) is in scientific notation, and anything that is not a
    float (bool, int, str) is printed as it is."""
    if isinstance(v, (list, tuple)):
        return ", ".join(_cell(x, nd) for x in v) if v else "—"
    if not isinstance(v, float):
        return "—" if v is None else str(v)
    if math.isfinite(v) and v != 0 and (abs(v) < 10**-nd or abs(v) >= 1e6):
        return f"{v:.{nd}e}"
    return fmt(v, nd)


ROWS = (
    ("overshoot θ1, θ2 [%]", "overshoot_pct", 2),
    ("settling time (2 %) [s]", "settling_time_s", 3),
    ("peak torque τ1, τ2 [N m]", "peak_torque", 3),
    ("peak torque / unshaped", "peak_torque_ratio", 3),
    ("final error [m]", "final_error_m", 4),
    ("max \\|C(q)\\| [m]", "max_constraint_residual_m", 2),
    ("t_s, end of the shaped command [s]", "t_s", 4),
    ("residual energy at t_s [J]", "energy_shaped_at_t_s_J", 3),
    ("unshaped energy at t_s [J]", "energy_unshaped_at_t_s_J", 3),
    ("PRE [%]", "pre_pct", 3),
    ("PRV [%]", "prv_pct", 2),
    ("settling time reduction [%]", "settling_time_reduction_pct", 1),
    ("shaper duration (delay) [s]", "shaper_duration_s", 4),
)


def metrics_table(columns: dict[str, dict], rows=ROWS) -> str:
    """A Markdown table: one row per metric, one column per run (label -> metrics dict)."""
    head = "| metric | " + " | ".join(columns) + " |"
    lines = [head, "|---|" + "---|" * len(columns)]
    for label, key, nd in rows:
        if not any(key in m for m in columns.values()):
            continue
        lines.append(f"| {label} | " + " | ".join(_cell(m.get(key), nd) for m in columns.values()) + " |")
    crossings = [m.get("singularity_crossings") for m in columns.values()]
    if any(crossings):
        lines.append(
            "| singularity crossings | "
            + " | ".join(
                ", ".join(f"{e['kind']} at {e['t']:.4f} s" for e in c) if c else "none" for c in crossings
            )
            + " |"
        )
    return "\n".join(lines)


def _markdown(doc: dict) -> str:
    m = doc["metrics"]
    cols = {"this recording": m}
    if isinstance(m.get("unshaped"), dict):
        cols["unshaped baseline"] = m["unshaped"]
    mv = doc["move"]
    sh = doc.get("shaper") or {}
    lines = [
        f"# Report of `{doc['recording']}`",
        "",
        f"{doc['source']} recording, robot `{doc['robot']}`, move {mv['number']} of {mv['count']}: "
        f"E from ({mv['start'][0]:.4g}, {mv['start'][1]:.4g}) "
        f"to ({mv['goal'][0]:.4g}, {mv['goal'][1]:.4g}) m, "
        f"started at t = {mv['t0']:.4f} s (times below from there), {mv['samples']} joint states over "
        f"{mv['duration_s']:.3f} s.",
        "",
    ]
    if sh:
        n = len(sh.get("times_s") or [])
        lines += [
            f"Shaper: {sh.get('family')} / {sh.get('modes')} / {sh.get('design')} / {sh.get('profile')}, "
            f"{n} impulses.",
            "",
        ]
    base = doc.get("baseline")
    lines += [
        metrics_table(cols),
        "",
        "PRE = 100 E_shaped(t_s)/E_unshaped(t_s), PRV = 100 max_{t>=t_s}|p_E - p_goal| shaped / unshaped, "
        "E = ½ q̇ᵀMq̇ + ½ eᵀKp e about the goal (docs/design-notes.md, Metrics)."
        + (f" Baseline: {base}." if base else f" No unshaped baseline: {doc['baseline_missing']}."),
        "",
    ]
    if doc.get("plots"):
        lines += ["Plots:", ""] + [f"- [{Path(p).name}]({Path(p).name})" for p in doc["plots"]]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- plots
def _plots(rec: Recording, run, base_run, t_s, robot, out: Path, title: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save

    paths = []
    base_c, c = "0.55", ("tab:blue", "tab:orange")

    def mark_ts(ax):
        if t_s is not None:
            ax.axvline(t_s, color="k", lw=0.6, ls=":", label=f"t_s = {t_s:.3f} s")

    fig, axs = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for j, name in enumerate(("θ1", "θ2")):
        axs[0].plot(run.t, run.q[:, 2 * j], color=c[j], lw=1.3, label=name)
        if np.all(np.isfinite(run.ref[:, j])):
            axs[0].plot(run.t, run.ref[:, j], "--", color=c[j], lw=0.9, label=f"{name} shaped reference")
        axs[0].axhline(run.q_goal[2 * j], color=c[j], lw=0.5, alpha=0.6)
        axs[1].plot(run.t, run.q[:, 2 * j + 1], color=c[j], lw=1.1, label=f"φ{j + 1} (passive)")
    if base_run is not None:
        for j in range(2):
            axs[0].plot(
                base_run.t, base_run.q[:, 2 * j], color=base_c, lw=0.8, label="unshaped" if j == 0 else None
            )
    mark_ts(axs[0])
    axs[0].set(ylabel="actuated angle [rad]", title="actuated joints and the reference (thin: goal)")
    axs[1].set(xlabel="t [s]", ylabel="passive angle [rad]", title="passive joints")
    for a in axs:
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="best")
    fig.suptitle(title)
    paths.append(save(fig, out / "joints.png"))

    paths.append(_path_plot(run, base_run, robot, out / "path.png", title))

    fig, ax = plt.subplots(figsize=(10, 4.5))
    for j in range(2):
        ax.plot(run.t, run.tau[:, j], color=c[j], lw=1.0, label=f"τ{j + 1}")
        if base_run is not None:
            ax.plot(
                base_run.t, base_run.tau[:, j], color=base_c, lw=0.7, label="unshaped" if j == 0 else None
            )
    mark_ts(ax)
    ax.set(xlabel="t [s]", ylabel="torque [N m]", title="actuator torques (applied, from joint_states)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(title)
    paths.append(save(fig, out / "torques.png"))

    fig, ax = plt.subplots(figsize=(10, 4.5))
    ax.semilogy(run.t, np.maximum(run.energy, 1e-12), color="tab:blue", lw=1.2, label="this recording")
    if base_run is not None:
        ax.semilogy(base_run.t, np.maximum(base_run.energy, 1e-12), color=base_c, lw=0.9, label="unshaped")
    mark_ts(ax)
    ax.set(xlabel="t [s]", ylabel="E [J]", title="residual energy about the goal, ½ q̇ᵀMq̇ + ½ eᵀKp e")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.suptitle(title)
    paths.append(save(fig, out / "energy.png"))

    p = _shaper_plot(rec, run, out / "shaper.png", title)
    if p is not None:
        paths.append(p)
    return paths


PATH_TITLE = "path of E on the workspace\n(red: parallel singularity, dashed: serial; mechanism at start/end)"


def _map_panel(ax, fig, robot, run, base_run, lo, hi, n: int, colorbar: bool):
    """One panel: conditioning of the working mode, singularity loci, mechanism, path of E."""
    from pkm_msgs_py.markers import mechanism_points
    from pkm_plant.singularity import measures_many
    from pkm_shaper.modal import modes_many

    X, Y = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    q = modes_many(robot, np.stack([X, Y], -1))["q"]
    im = ax.pcolormesh(
        X, Y, measures_many(robot, q)["jacobian_ratio"], cmap="cividis", shading="auto", vmin=0
    )
    if colorbar:
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03, label="conditioning σmin/σmax")
    with np.errstate(invalid="ignore"):
        ax.contour(X, Y, np.sin(q[..., 1] - q[..., 3]), levels=[0], colors="red", linewidths=1.2)
        for k, colour in ((0, "white"), (2, "orange")):
            ax.contour(X, Y, np.sin(q[..., k] - q[..., k + 1]), levels=[0], colors=colour, linewidths=0.8,
                       linestyles="--")  # fmt: skip
    for qq, alpha in ((run.q[0], 0.35), (run.q[-1], 0.85)):
        mp = mechanism_points(robot, qq)
        for j in range(2):
            chain = np.array([mp["bases"][j], mp["elbows"][j], mp["tips"][j]])
            ax.plot(chain[:, 0], chain[:, 1], "-o", color="w", lw=1.5, ms=3, alpha=alpha)
    if base_run is not None:
        ax.plot(base_run.ee[:, 0], base_run.ee[:, 1], color="0.85", lw=1.0, label="unshaped")
    sc = ax.scatter(run.ee[:, 0], run.ee[:, 1], c=run.t, s=3, cmap="plasma", zorder=3)
    ax.plot(*run.start, "go", ms=8, label="start")
    ax.plot(*run.goal, "r*", ms=14, label="goal")
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), aspect="equal", xlabel="x [m]", ylabel="y [m]")
    return sc


def _path_plot(run, base_run, robot, path: Path, title: str) -> Path:
    """The workspace around the mechanism (left) and around the path (right)."""
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save

    fig, (whole, zoom) = plt.subplots(1, 2, figsize=(15, 6.8))
    reach = robot.L1 + robot.L2
    b = robot.bases
    _map_panel(whole, fig, robot, run, base_run, b.min(axis=0) - 0.55 * reach, b.max(axis=0) + 0.55 * reach,
               160, colorbar=False)  # fmt: skip
    whole.set_title("workspace of the working mode, mechanism at start (faint) and end")
    pts = np.concatenate(
        [run.ee, run.start[None], run.goal[None]] + ([base_run.ee] if base_run is not None else [])
    )
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = max(0.05, 0.25 * float(np.max(hi - lo)))
    sc = _map_panel(zoom, fig, robot, run, base_run, lo - pad, hi + pad, 120, colorbar=True)
    fig.colorbar(sc, ax=zoom, orientation="horizontal", fraction=0.05, pad=0.12, label="t [s]")
    zoom.set_title("path of E (colour: time)")
    zoom.legend(fontsize=8, loc="best")
    fig.suptitle(f"{title}\n{PATH_TITLE.splitlines()[1]}")
    fig.tight_layout()
    return save(fig, path)


def _shaper_plot(rec: Recording, run, path: Path, title: str) -> Path | None:
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save

    sh = run.shaper or {}
    statuses = rec.shaper_status
    if not statuses and not sh.get("times_s"):
        return None
    fig, axs = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    series: dict[str, list] = {}
    origin = float(getattr(run, "origin", 0.0))
    if statuses:
        ts = rec.sim_time([s["log_ns"] for s in statuses]) - origin
        for s, ti in zip(statuses, ts):
            for pole in s["values"].get("poles") or []:
                if isinstance(pole, (list, tuple)) and len(pole) >= 3 and pole[1] is not None:
                    series.setdefault(str(pole[0]), []).append((ti, float(pole[1]), float(pole[2])))
    for i, (label, rows) in enumerate(sorted(series.items())):
        a = np.array(rows)
        axs[0].step(a[:, 0], a[:, 1], where="post", marker="o", ms=3, color=f"C{i}", label=f"{label} mode")
        axs[1].step(a[:, 0], a[:, 2], where="post", marker="o", ms=3, color=f"C{i}", label=f"{label} mode")
    axs[0].set(ylabel="f [Hz]", title="poles the shaper designs with (shaper/status, one dot per message)")
    axs[1].set(ylabel="ζ")
    for ax in axs[:2]:
        ax.grid(alpha=0.3)
        if series:
            ax.legend(fontsize=8, loc="best")
    axs = [axs[0], axs[2]]
    if sh.get("times_s"):
        axs[1].stem(sh["times_s"], sh["amplitudes"], basefmt="k-")
        axs[1].set(
            title=f"impulse sequence: {sh.get('family')} / {sh.get('modes')} / {sh.get('design')} "
            f"(Σ A = {sum(sh['amplitudes']):.6f})"
        )
    else:
        axs[1].set(title="no impulse sequence recorded (unshaped)")
    axs[1].set(xlabel="t [s] (from the move's start)", ylabel="amplitude A_i")
    axs[1].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return save(fig, path)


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
    rec = load_recording(path, namespace)
    rob = robot_of(rec, robot)
    base = load_recording(baseline, namespace) if baseline is not None else None
    base_robot = robot_of(base, robot) if base is not None else None
    m, run, base_run = recording_metrics(rec, rob, move, base, base_robot)
    ms = moves(rec)
    idx = _pick(ms, move, rec.path)[0]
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
        doc["plots"] = [str(p) for p in _plots(rec, run, base_run, t_s, rob, out, title)]
    write_text_atomic(out / "report.json", json.dumps(doc, indent=1, default=json_default) + "\n")
    write_text_atomic(out / "report.md", _markdown(doc))
    doc["out"] = str(out)
    return doc


# ----------------------------------------------------------------------------- comparing two recordings
def compare_recordings(a, b, robot=None, move: int | None = 0, namespace: str | None = None) -> dict:
    """How two recordings of a move differ: joints over their common times, and their metrics.

    B is interpolated linearly onto A's samples inside the common time span (times
    relative to each move's start). Returns a JSON-ready dict with the largest
    differences (joint angles in rad, E in m, torques in N m) and both metric sets.
    """
    rec_a, rec_b = load_recording(a, namespace), load_recording(b, namespace)
    rob_a, rob_b = robot_of(rec_a, robot), robot_of(rec_b, robot)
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


def compare_markdown(doc: dict) -> str:
    """Markdown of :func:`compare_recordings`: the differences, then the metrics side by side."""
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
