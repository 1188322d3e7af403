"""A recording read for the reports: every topic as time series (numpy), the custom data the
recorder or the offline runner wrote, the namespace, the robot it was made with."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bringup_scripts.recording import BagError, BagReader
from bringup_scripts.recording.metadata import custom_of
from pkm_msgs_py.convert import stamp_ns, status_values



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


def load_recording(path, namespace: str | None = None, any_joints: bool = False) -> Recording:
    """Read the graph's topics of a recording (any rosbag2 MCAP with them).

    Parameters
    ----------
    path : str or Path
        Bag directory or .mcap file.
    namespace : str, optional
        The graph's namespace in the recording (default: from custom_data, else the
        namespace of its joint_states topic).
    any_joints : bool
        Take joint_states of any joint count (the report's robot is a planar one given with
        ``--params``, which checks its own count: reports.planar_report); else four (the
        five-bar's) unless custom_data's robot is a planar one.

    Raises
    ------
    BagError
        Missing, corrupt or truncated recording.
    ReportError
        No joint_states in the recording.
    """
    reader = open_bag(path)
    topics = {name: info.type_name for name, info in reader.topics.items()}
    custom = custom_of(reader.metadata)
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
    robot = custom.get("robot")
    planar = isinstance(robot, dict) and isinstance(robot.get("params"), dict) and \
        robot["params"].get("robot.kind") == "planar"
    four = not (planar or any_joints)   # a planar robot's count: checked against its description
    if js is None or js.data["position"].ndim != 2 or (four and js.data["position"].shape[1] != 4):
        raise ReportError(f"{path}: {name('joint_states')} has no messages with "
                          + ("four joint positions" if four else "joint positions"))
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
    """The robot of a recording: ``override`` if given, else custom_data's (a five-bar's
    RobotDescription or a planar robot's PlanarDescription), else the paper preset."""
    from bringup_scripts.recording.metadata import planar_robot_of_custom
    from pkm_msgs_py.robot import from_flat, load_preset

    if override is not None:
        return override
    desc = rec.custom.get("robot")
    planar = planar_robot_of_custom(desc)
    if planar is not None:
        return planar
    if isinstance(desc, dict) and isinstance(desc.get("params"), dict):
        return from_flat(desc["params"], name=str(desc.get("preset", "recording")))
    return load_preset("paper")
