"""The goals of a recording: what the shaper accepted (goal/status), else the goal messages.

The shaper answers every goal sample on ``goal/status`` (diagnostic_msgs/DiagnosticStatus,
reliable, deep history; the recorder keeps every answer). An ``accepted`` answer carries the
goal itself, so a recording that missed a goal *message* (its publisher, a ``pkm goal``
process, came and went before the recorder had matched it) still has the goal the robot was
sent. Reports (``reports.moves.moves``) and ``pkm replay --goals-only`` read the goals from
here: the accepted answers when the recording has any, else the ``goal`` topic (recordings
made before the shaper answered with the goal's content, or without a shaper).

Key/values of an answer, as the shaper writes them: ``goal_id`` (an integer per goal
sample), ``state``, ``x``, ``y``, ``frame_id``, ``stamp`` (the goal's header stamp, ns) and
``reason``. Older shapers wrote ``id``, ``goal`` ([x, y]) and ``goal_stamp_ns``, and no frame
(their goals were in ``world``): both are read.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["Answer", "RecordedGoal", "answer_of", "recorded_goals", "goal_message"]


@dataclass(frozen=True)
class Answer:
    """One answer on goal/status, whichever key names its shaper used."""

    state: str
    goal_id: int | None
    point: tuple[float, float] | None
    stamp_ns: int | None
    frame_id: str
    reason: str | None
    phi: float | None = None
    """A planar robot's goal angle (rad; the answer's ``phi``), None for a point goal."""


@dataclass(frozen=True)
class RecordedGoal:
    """A goal of a recording: when it was logged, where it sent the robot, and from which topic."""

    log_ns: int
    point: tuple[float, float]
    stamp_ns: int
    frame_id: str
    goal_id: int | None
    source: str
    """``"goal/status"`` (an accepted answer) or ``"goal"`` (a goal message)."""
    phi: float | None = None
    """The goal's platform angle (rad) when the answer carried one (a planar robot's pose)."""


def _int(v: Any) -> int | None:
    if isinstance(v, bool):
        return None
    if isinstance(v, int):
        return v
    if isinstance(v, float) and v.is_integer():
        return int(v)
    if isinstance(v, str):
        try:
            return int(v)
        except ValueError:
            return None
    return None


def _float(v: Any) -> float | None:
    if isinstance(v, bool):
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def answer_of(values: dict[str, Any]) -> Answer | None:
    """The answer of a goal/status message's key/values (JSON-decoded, ``convert.status_values``);
    None when it has no ``state``."""
    state = values.get("state")
    if not isinstance(state, str):
        return None
    gid = _int(values.get("goal_id", values.get("id")))
    x, y = _float(values.get("x")), _float(values.get("y"))
    point = (x, y) if x is not None and y is not None else None
    if point is None:
        old = values.get("goal")
        if isinstance(old, (list, tuple)) and len(old) >= 2:
            gx, gy = _float(old[0]), _float(old[1])
            point = (gx, gy) if gx is not None and gy is not None else None
    stamp = _int(values.get("stamp", values.get("goal_stamp_ns")))
    frame = values.get("frame_id")
    reason = values.get("reason")
    return Answer(state, gid, point, stamp, frame if isinstance(frame, str) else "world",
                  reason if isinstance(reason, str) else None, _float(values.get("phi")))


def recorded_goals(reader, namespace: str) -> list[RecordedGoal]:
    """The goals of a recording in log-time order: every ``accepted`` answer on
    ``{namespace}/goal/status`` that names its point, else every message on ``{namespace}/goal``.

    ``reader`` is a :class:`~bringup_scripts.recording.BagReader`.
    """
    from pkm_msgs_py.convert import stamp_ns, status_values

    ns = namespace.rstrip("/")
    topics = reader.topics
    status_topic, goal_topic = f"{ns}/goal/status", f"{ns}/goal"
    out: list[RecordedGoal] = []
    if status_topic in topics:
        for _, _, log_ns, msg in reader.messages([status_topic]):
            a = answer_of(status_values(msg))
            if a is None or a.state != "accepted" or a.point is None:
                continue
            out.append(RecordedGoal(int(log_ns), a.point, a.stamp_ns or 0, a.frame_id, a.goal_id,
                                    "goal/status", a.phi))
    if out:
        return sorted(out, key=lambda g: g.log_ns)
    if goal_topic in topics:
        for _, _, log_ns, msg in reader.messages([goal_topic]):
            out.append(RecordedGoal(int(log_ns), (float(msg.point.x), float(msg.point.y)),
                                    stamp_ns(msg.header.stamp), msg.header.frame_id, None, "goal"))
    return sorted(out, key=lambda g: g.log_ns)


def goal_message(goal: RecordedGoal):
    """The message that sends ``goal`` again (its stamp, frame and point): a
    geometry_msgs/PointStamped, or for a goal with an angle (``phi``) a PoseStamped whose
    orientation is the yaw phi."""
    from pkm_msgs_py.convert import ns_stamp, point_msg, pose_msg

    if goal.phi is not None:
        return pose_msg(ns_stamp(int(goal.stamp_ns)), (*goal.point, goal.phi), goal.frame_id)
    return point_msg(ns_stamp(int(goal.stamp_ns)), goal.point, goal.frame_id)
