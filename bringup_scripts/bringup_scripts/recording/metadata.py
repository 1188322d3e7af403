"""The recording's metadata, written in one place: metadata.yaml (rosbag2 v9 bagfile information),
the offered-QoS profiles, the MCAP library record; for the writer, recover and salvage. And the
one definition of this project's ``custom_data`` entries (:data:`CUSTOM_KEYS`): written by
:func:`to_custom_data` (the live recorder, offline runs, calibration recordings), read back by
:func:`from_custom_data` (the reports, identification, losses, replay)."""

from __future__ import annotations

import contextlib
import functools
import json
import operator
import os
import tempfile
import types
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from mcap.writer import LIBRARY_IDENTIFIER

from bringup_scripts.recording.msgdefs import BagError
from pkm_msgs_py.json_values import json_default

#: rosbag2 metadata format version written (Jazzy).
METADATA_VERSION = 9


# rmw's RMW_DURATION_INFINITE as rosbag2 serializes it.
_INFINITE = {"sec": 9223372036, "nsec": 854775807}


_POLICIES = {
    "history": {"system_default", "keep_last", "keep_all", "unknown"},
    "reliability": {"system_default", "reliable", "best_effort", "unknown", "best_available"},
    "durability": {"system_default", "transient_local", "volatile", "unknown", "best_available"},
    "liveliness": {
        "system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown", "best_available",
    },
}  # fmt: skip


#: The MCAP header's library field of every file written here.
LIBRARY = f"bringup_scripts.recording; {LIBRARY_IDENTIFIER}"

INT64_MAX = 2**63 - 1

#: Offered QoS recorded for a topic when ``add_topic`` gets none: the rclpy default
#: (reliable, keep last 10, volatile) with the infinite durations a Jazzy publisher reports.
DEFAULT_QOS: Mapping[str, Any] = types.MappingProxyType(
    {
        "history": "keep_last",
        "depth": 10,
        "reliability": "reliable",
        "durability": "volatile",
        "deadline": dict(_INFINITE),
        "lifespan": dict(_INFINITE),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(_INFINITE),
        "avoid_ros_namespace_conventions": False,
    }
)


def duration_dict(value: Any, field: str) -> dict[str, int]:
    """Convert an rclpy ``Duration``, a nanosecond count or a ``{sec, nsec}`` mapping."""
    if isinstance(value, Mapping):
        return {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
    nanoseconds = getattr(value, "nanoseconds", value)
    try:
        nanoseconds = operator.index(nanoseconds)
    except TypeError:
        raise BagError(
            f"QoS {field} must be a Duration, integer ns or {{sec, nsec}}, got {value!r}"
        ) from None
    if nanoseconds >= INT64_MAX:
        return dict(_INFINITE)
    sec, nsec = divmod(nanoseconds, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def policy_name(value: Any) -> str:
    """QoS policy name as rosbag2 v9 writes it (``HistoryPolicy.KEEP_LAST``: ``keep_last``)."""
    return str(getattr(value, "name", value)).lower()


def qos_profile(qos: Any) -> dict[str, Any]:
    """Turn one QoS description (mapping or rclpy ``QoSProfile``) into a rosbag2 v9 mapping."""
    profile = {key: (dict(val) if isinstance(val, Mapping) else val) for key, val in DEFAULT_QOS.items()}
    if isinstance(qos, Mapping):
        unknown = set(qos) - set(profile)
        if unknown:
            raise BagError(f"unknown QoS keys {sorted(unknown)}; expected some of {list(profile)}")
        source: Callable[[str], Any] = qos.__getitem__
        keys = list(qos)
    elif hasattr(qos, "history") and hasattr(qos, "reliability"):
        source = functools.partial(getattr, qos)
        keys = [key for key in profile if hasattr(qos, key)]
    else:
        raise BagError(f"QoS must be None, a mapping, an rclpy QoSProfile or a list of those, got {qos!r}")
    for key in keys:
        value = source(key)
        if key in ("deadline", "lifespan", "liveliness_lease_duration"):
            profile[key] = duration_dict(value, key)
        elif key == "depth":
            profile[key] = int(value)
        elif key == "avoid_ros_namespace_conventions":
            profile[key] = bool(value)
        else:
            name = policy_name(value)
            if name not in _POLICIES[key]:
                raise BagError(f"QoS {key} {value!r} is not one of {sorted(_POLICIES[key])}")
            profile[key] = name
    return profile


def qos_profiles(qos: Any) -> list[dict[str, Any]]:
    """Normalise ``add_topic``'s ``qos`` argument to a list of rosbag2 v9 QoS mappings."""
    if qos is None:
        return [qos_profile({})]
    if isinstance(qos, Sequence) and not isinstance(qos, (str, bytes)):
        return [qos_profile(item) for item in qos]
    return [qos_profile(qos)]


def dump_yaml(data: Any) -> str:
    """Dump YAML in block style, keys in insertion order, as rosbag2's yaml-cpp output reads."""
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False, width=2**16)


def canonical_type(type_name: str) -> str:
    """``pkg/Type`` -> ``pkg/msg/Type``; other forms unchanged."""
    parts = type_name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else type_name


def bag_information(
    mcap_name: str,
    topics: Sequence[tuple[str, str, list[dict[str, Any]], str]],
    counts: Mapping[str, int],
    start_ns: int | None,
    end_ns: int | None,
    custom_data: Mapping[str, str] | None,
) -> dict[str, Any]:
    """Build the ``rosbag2_bagfile_information`` mapping (rosbag2 metadata version 9).

    Parameters
    ----------
    mcap_name : str
        File name of the storage file, relative to the bag directory.
    topics : sequence of (name, type, qos profiles, type hash)
        Topics in the order they were added.
    counts : mapping of str to int
        Messages per topic name.
    start_ns, end_ns : int or None
        Earliest and latest log time in ns; None for an empty bag.
    custom_data : mapping of str to str or None
        Free-form key/value pairs.

    Returns
    -------
    dict
        The value of the top-level ``rosbag2_bagfile_information`` key.
    """
    total = sum(counts.values())
    if start_ns is None or end_ns is None:
        # rosbag2 leaves an empty bag's start at time_point::max().
        start, duration = INT64_MAX, 0
    else:
        start, duration = start_ns, end_ns - start_ns
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": total,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": name,
                    "type": type_name,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": profiles,
                    "type_description_hash": type_hash,
                },
                "message_count": counts.get(name, 0),
            }
            for name, type_name, profiles, type_hash in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [mcap_name],
        "files": [
            {
                "path": mcap_name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration},
                "message_count": total,
            }
        ],
        "custom_data": dict(custom_data or {}),
        "ros_distro": "jazzy",
    }


def replace_file(path: Path, text: str, *, fsync: bool) -> None:
    """Write ``text`` to ``path`` atomically (temporary file beside it, then ``os.replace``)."""
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as stream:
            stream.write(text)
            if fsync:
                stream.flush()
                os.fsync(stream.fileno())
        os.chmod(temporary, 0o644)
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise


def write_metadata(directory: Path, information: Mapping[str, Any], *, fsync: bool = False,
                    raw: bool = False) -> None:
    """Atomically (re)write ``<directory>/metadata.yaml``; ``raw``: a failed write raises its
    OSError as it is (the writer's checkpoint ends the recording on it), else a BagError."""
    try:
        replace_file(
            directory / "metadata.yaml",
            dump_yaml({"rosbag2_bagfile_information": information}),
            fsync=fsync,
        )
    except OSError as exc:
        if raw:
            raise
        raise BagError(f"{directory / 'metadata.yaml'}: cannot write metadata: {exc.strerror}") from None


def metadata_topics(metadata: dict[str, Any] | None) -> list[tuple[str, str]]:
    try:
        return [(t["topic_metadata"]["name"], t["topic_metadata"]["type"])
                for t in (metadata or {}).get("topics_with_message_count") or []]
    except (KeyError, TypeError):
        return []


def metadata_topic(metadata: dict[str, Any] | None, channel_id: int) -> str | None:
    topics = metadata_topics(metadata)
    return topics[channel_id - 1][0] if 0 < channel_id <= len(topics) else None


def read_metadata(directory: Path) -> dict[str, Any] | None:
    try:
        with open(directory / "metadata.yaml", encoding="utf-8") as fh:
            info = yaml.safe_load(fh)["rosbag2_bagfile_information"]
        return info if isinstance(info, dict) else None
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return None


# ----------------------------------------------------------------------------- custom_data
#: The prefix of this project's keys in a recording's ``custom_data``; each value is JSON.
CUSTOM_PREFIX = "pkm."

#: Every ``custom_data`` entry a recording here may carry (key without the prefix): what it
#: holds. Live recordings: source, namespace, recorder, losses, left_out; offline runs
#: (``pkm simulate --record``): source, namespace, scenario, robot, shaper, t_s, max_drift,
#: metrics, baseline (a planar robot's also sensor and model where they apply); calibration
#: recordings: source, namespace, calibration, scenario, robot, sensor; a recovered or
#: salvaged one also recovered_from.
CUSTOM_KEYS: Mapping[str, str] = types.MappingProxyType({
    "source": '"live" or "offline"',
    "namespace": "the graph's namespace (/pkm), '' for none",
    "recorder": "the live recorder's host, pid and start (ns since the epoch)",
    "losses": "per stream topic the stamps' gaps, as recording.losses reads them",
    "left_out": "the topics the recorder was asked for and did not record, with why",
    "scenario": "the offline run's start, goal, duration, control and trace rates, integrator",
    "robot": "the simulated robot: its preset name and flat parameters (a planar robot's also "
             "kind: planar)",
    "sensor": "the simulated joint sensors' flat settings (pkm_plant.sensor)",
    "model": "the shaper's model when the plant simulated another robot (--plant-params): as robot",
    "shaper": "the design and its impulses",
    "t_s": "the end of the shaped command (s; None unshaped)",
    "max_drift": "the plant's largest internal constraint drift (m)",
    "metrics": "the offline metrics, as pkm simulate --json prints them",
    "baseline": "the unshaped run's digest (simulation.baseline.baseline_digest)",
    "calibration": "true: a calibration run (identification.calibration)",
    "recovered_from": "the recording pkm recover / salvage made this one from (its path)",
})


def custom_key(key: str) -> str:
    """``pkm.KEY``, the entry's name in custom_data; BagError for a key not in :data:`CUSTOM_KEYS`."""
    if key not in CUSTOM_KEYS:
        raise BagError(f"custom_data {key!r}: not a key of recording.metadata.CUSTOM_KEYS "
                       f"({', '.join(CUSTOM_KEYS)})")
    return CUSTOM_PREFIX + key


def to_custom_data(values: Mapping[str, Any]) -> dict[str, str]:
    """The ``custom_data`` entries of ``values`` (key -> JSON-able value; numpy values as
    lists and numbers): each under ``pkm.KEY`` as JSON. BagError for a key not in
    :data:`CUSTOM_KEYS`."""
    return {custom_key(k): json.dumps(v, default=json_default) for k, v in values.items()}


class CustomData(dict):
    """A recording's ``custom_data`` entries of this project, decoded (key without the prefix ->
    value). Reading a key that is not in :data:`CUSTOM_KEYS` is a programming error (BagError);
    a recording may still carry other ``pkm.`` keys (a later version's), kept as read."""

    def __getitem__(self, key: str) -> Any:
        custom_key(key)
        return super().__getitem__(key)

    def get(self, key: str, default: Any = None) -> Any:
        custom_key(key)
        return super().get(key, default)


def from_custom_data(custom_data: Mapping[str, Any] | None) -> CustomData:
    """The ``pkm.`` entries of a ``custom_data`` mapping, JSON decoded; a value that is not JSON
    (an older recording's) as its string; other keys are left out."""
    out = CustomData()
    for key, value in (custom_data or {}).items() if isinstance(custom_data, Mapping) else ():
        if str(key).startswith(CUSTOM_PREFIX):
            try:
                decoded = json.loads(value)
            except (TypeError, ValueError):
                decoded = value
            dict.__setitem__(out, str(key)[len(CUSTOM_PREFIX):], decoded)
    return out


def custom_of(metadata: Mapping[str, Any] | None) -> CustomData:
    """:func:`from_custom_data` of a recording's metadata (metadata.yaml's information, a
    reader's ``metadata``; None: none)."""
    return from_custom_data((metadata or {}).get("custom_data") if isinstance(metadata, Mapping) else None)


# ----------------------------------------------------------------------------- the robot entry
def planar_robot_doc(desc) -> dict:
    """custom_data ``robot`` of a planar run: preset name, kind, the flat parameters."""
    return {"preset": desc.name, "kind": "planar", "params": desc.to_flat()}


def planar_robot_of_custom(robot: Any):
    """The PlanarDescription a recording's custom_data ``robot`` (or ``model``) entry carries,
    None if it is not a planar one (the five-bar's, none). Raises RobotDescriptionError for a
    planar entry whose parameters do not make a valid description."""
    from pkm_msgs_py.planar import planar_from_flat

    if not isinstance(robot, Mapping) or not isinstance(robot.get("params"), Mapping):
        return None
    params = robot["params"]
    if params.get("robot.kind") != "planar":
        return None
    return planar_from_flat(dict(params), name=str(robot.get("preset", "recording")))
