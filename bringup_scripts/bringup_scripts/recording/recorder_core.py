"""The recorder's ROS-free core: which topics a recording carries (the interface table, markers,
energy), the writer of a live recording and its custom data, and the recorder's bookkeeping."""

from __future__ import annotations

import json
import os
import time

from bringup_scripts.recording.bag import BagWriter


__all__ = ["DEPTH", "READY", "ENERGY", "resolve_name", "extra_topics", "default_topics", "open_writer"]

#: History depth of every recorder subscription: the recorder must never be the reader
#: whose queue overflows while it writes a chunk or the machine is busy (10000 = 1.4 s of a
#: 7 kHz stream, a few MB).
DEPTH = 10000
READY = "recording to"
#: Relative name of the residual-energy topic (std_msgs/Float64, J).
ENERGY = "energy"


def resolve_name(name: str, namespace: str) -> str:
    """A topic name resolved in ``namespace`` (absolute names as they are)."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return name if name.startswith("/") else f"{ns}/{name}"


def extra_topics() -> dict[str, tuple[str, object]]:
    """Topics outside the interface table that recordings carry when someone publishes them:
    ``markers`` (pkm_msgs_py.markers) and ``energy`` (std_msgs/Float64, the residual energy in J;
    offline recordings have it)."""
    from pkm_msgs_py import markers as mk
    from pkm_msgs_py import topics as tp

    return {mk.MARKERS: (mk.MARKERS_TYPE, mk.MARKERS_QOS), ENERGY: ("std_msgs/msg/Float64", tp.STREAM_QOS)}


def default_topics(namespace: str = "/pkm") -> dict[str, tuple[str, object]]:
    """Absolute name -> (type, QoS) of the live graph's topics in ``namespace``: the interface
    table and markers. Not ``energy``: no node publishes it (offline recordings carry it), and a
    live recording should not list a topic that nothing sends."""
    from pkm_msgs_py import topics as tp

    table = dict(tp.TOPICS, **extra_topics())
    table.pop(ENERGY)
    return {resolve_name(rel, namespace): (type_name, qos) for rel, (type_name, qos) in table.items()}


def open_writer(
    directory, namespace: str = "/pkm", compression: str | None = None, custom: dict | None = None,
    open_file=None,
) -> BagWriter:
    """A BagWriter for a live recording (custom_data: source live, namespace); BagError if DIR
    is used. ``open_file``: see :class:`BagWriter` (tests inject a full disk)."""
    data = {
        "pkm.source": json.dumps("live"),
        "pkm.namespace": json.dumps(resolve_name("", namespace).rstrip("/")),
        "pkm.recorder": json.dumps(
            {"host": os.uname().nodename, "pid": os.getpid(), "started_ns": time.time_ns()}
        ),
    }
    data.update({f"pkm.{k}": json.dumps(v) for k, v in (custom or {}).items()})
    return BagWriter(directory, compression=compression, custom_data=data, open_file=open_file)
