"""The recorder node's ROS helpers: the QoS of a subscription that matches every publisher, and
the global /diagnostics cut down to the statuses of the recorded namespace's nodes."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from bringup_scripts.recording.recorder_core import DEPTH, in_namespace

__all__ = ["subscription_qos", "namespace_diagnostics", "diagnostics_callback"]


def subscription_qos(offered: list, hint, keep_all: bool = False) -> QoSProfile:
    """A QoS that matches every offered one (or the table's ``hint`` before any publisher);
    ``keep_all``: history KEEP_ALL (the goals and their answers: none may be dropped)."""
    if offered:
        reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
        latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    else:
        reliable = hint is None or hint.reliability != ReliabilityPolicy.BEST_EFFORT
        latched = hint is not None and hint.durability == DurabilityPolicy.TRANSIENT_LOCAL
    return QoSProfile(history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST, depth=DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def namespace_diagnostics(data: bytes, namespace: str) -> bytes | None:
    """A /diagnostics message with only the statuses of the namespace's nodes: the bytes as they
    came when all are, re-serialized when some are, None (left out) when none is."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message, serialize_message

    try:
        msg = deserialize_message(data, DiagnosticArray)
    except Exception:  # noqa: BLE001  (not ours to judge: the writer checks the CDR)
        return data
    mine = [st for st in msg.status if in_namespace(st.name, namespace)]
    if len(mine) == len(msg.status) and mine:
        return data
    if not mine:
        return None
    msg.status = mine
    return serialize_message(msg)


def diagnostics_callback(core, topic: str, namespace: str):
    """The raw subscription callback of the global /diagnostics: the namespace's statuses to the
    core's queue (with the middleware's timestamps when given), the rest counted as left out."""
    import time

    def on_diagnostics(data, *info) -> None:
        data = namespace_diagnostics(data, namespace)
        if data is None:
            core.leave_out(topic)
        elif info:
            received = info[0].get("received_timestamp") or time.time_ns()
            core.put(topic, data, int(received), int(info[0].get("source_timestamp") or received))
        else:
            core.put(topic, data, time.time_ns())
    return on_diagnostics
