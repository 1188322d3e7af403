"""The recorder's ROS-free core: which topics a recording carries (the interface table, markers,
energy), the writer of a live recording and its custom data, and the recorder's bookkeeping."""

from __future__ import annotations

import json
import os
import struct
import threading
import time

from bringup_scripts.recording.bag import BagWriter, BagWriteError
from bringup_scripts.recording.metadata import to_custom_data
from bringup_scripts.recording.msgdefs import BagError


__all__ = ["DEPTH", "READY", "ENERGY", "KEEP_ALL_TOPICS", "GOAL_TOPICS", "resolve_name", "in_namespace",
           "extra_topics", "default_topics", "open_writer", "RecorderCore", "planar_topics", "robot_doc"]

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


def planar_topics() -> dict[str, tuple[str, object]]:
    """What a planar robot's plant publishes besides the interface table: ``platform_pose``
    (PoseStamped) and ``constraint_multipliers`` (Float64MultiArray) (topics.PLANAR_TOPICS)."""
    from pkm_msgs_py import topics as tp

    return dict(getattr(tp, "PLANAR_TOPICS", None) or {
        "platform_pose": ("geometry_msgs/msg/PoseStamped", tp.STREAM_QOS),
        "constraint_multipliers": ("std_msgs/msg/Float64MultiArray", tp.STREAM_QOS)})


def default_topics(namespace: str = "/pkm", clock: bool = False,
                   planar: bool = False) -> dict[str, tuple[str, object]]:
    """Absolute name -> (type, QoS) of the live graph's topics in ``namespace``: the interface
    table and markers, ``/diagnostics`` (filtered to the namespace's nodes by the recorder) and,
    with ``clock``, ``/clock``. Not ``energy``: no node publishes it (offline recordings carry
    it), and a live recording should not list a topic that nothing sends. Not the goal topics
    (``goal``, ``goal_pose``): the shaper's answers on ``goal/status`` carry every goal it took
    (id, point, frame, stamp), and a second reader of ``goal`` is a subscriber that
    ``ros2 topic pub --once`` may match, and publish to, before the shaper. Name them in
    ``topics`` (or record ``--all``) to keep the raw goal messages as well. ``planar``: a planar
    robot's graph, also :func:`planar_topics`."""
    from pkm_msgs_py import topics as tp

    table = dict(tp.TOPICS, **extra_topics(), **(planar_topics() if planar else {}))
    table.pop(ENERGY)
    for goal_topic in GOAL_TOPICS:
        table.pop(goal_topic, None)
    if not clock:
        table.pop(tp.CLOCK)
    return {resolve_name(rel, namespace): (type_name, qos) for rel, (type_name, qos) in table.items()}


def in_namespace(name: str, namespace: str) -> bool:
    """Whether a node or status name (``/pkm/plant``, ``/pkm/plant: motors``) is in ``namespace``."""
    ns = resolve_name("", namespace).rstrip("/")
    return not ns or name == ns or name.startswith(ns + "/")


#: Topics whose every message the recorder must keep, however many arrive before it writes:
#: the goals and the shaper's answer to each (history KEEP_ALL).
KEEP_ALL_TOPICS = ("goal", "goal_pose", "goal/status")
#: The goal topics themselves: recorded only when named (or with ``--all``), see default_topics.
GOAL_TOPICS = ("goal", "goal_pose")


def robot_doc(robot) -> dict | None:
    """custom_data ``robot`` of a robot description: ``{"preset", "params"}`` (the five-bar's, as
    offline recordings carry it), a planar robot's also ``"kind": "planar"``; None for None."""
    if robot is None:
        return None
    if getattr(robot, "kind", None) == "planar":
        from bringup_scripts.recording.metadata import planar_robot_doc

        return planar_robot_doc(robot)
    return {"preset": robot.name, "params": robot.to_flat()}


def open_writer(
    directory, namespace: str = "/pkm", compression: str | None = None, open_file=None,
    robot: dict | None = None,
) -> BagWriter:
    """A BagWriter for a live recording (custom_data: source live, namespace, recorder and, given
    ``robot`` (:func:`robot_doc`), the graph's robot, so that a report or an identification reads
    it from the recording); BagError if DIR is used. ``open_file``: see :class:`BagWriter` (tests
    inject a full disk)."""
    entries = {
        "source": "live",
        "namespace": resolve_name("", namespace).rstrip("/"),
        "recorder": {"host": os.uname().nodename, "pid": os.getpid(), "started_ns": time.time_ns()},
    }
    if robot is not None:
        entries["robot"] = robot
    data = to_custom_data(entries)
    return BagWriter(directory, compression=compression, custom_data=data, open_file=open_file)


class RecorderCore:
    """What the recorder does besides ROS (the node, graph/recorder_node.py, only subscribes,
    discovers and publishes): the topics it wants, the queue its callbacks fill and the writer
    thread that drains it into the BagWriter, the stamps' gaps of each stream topic, the
    back-pressure ack of the lockstep plant, and the losses written to custom_data.

    ``log(level, text)`` (level ``"warn"``, ``"dropped"`` (a dropped message: throttled) or
    ``"error"``) reports what the node would log;
    ``log_failure``: say a write error at once (``pkm record`` prints it itself).
    """

    def __init__(self, writer: BagWriter, namespace: str = "/pkm", topics=None, all_topics: bool = False,
                 log=None, log_failure: bool = True, clock: bool = False, planar: bool = False):
        import queue

        from pkm_msgs_py import protocol as pr
        from pkm_msgs_py import topics as tp

        self.writer, self.namespace, self.all_topics = writer, namespace, all_topics
        self.log = log or (lambda level, text: None)
        self.log_failure = log_failure
        if topics:
            known = default_topics(namespace, clock=True, planar=True)   # a /clock named: the table's QoS
            resolved = [resolve_name(t, namespace) for t in topics]
            self.wanted = {t: known.get(t) for t in resolved}
        else:
            self.wanted = default_topics(namespace, clock=clock, planar=planar)
        self.shared: dict[str, dict] = {}    # stream topic -> {publishers, nodes}: several at once
        self.keep_all = {resolve_name(t, namespace) for t in KEEP_ALL_TOPICS}
        self.goal_topics = [resolve_name(t, namespace) for t in KEEP_ALL_TOPICS]
        # the global /diagnostics: only the statuses of the namespace's nodes (unless all_topics)
        self.diagnostics = None if all_topics else tp.DIAGNOSTICS
        self.left_out: dict[str, int] = {}
        self.goals_matched: list[str] = []
        self.rejected: dict[str, int] = {}
        self.warned: set[str] = set()
        self.failure: str | None = None        # the write error that stopped the recording
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        stream = [tp.JOINT_STATES, tp.REFERENCE, tp.EFFORT_COMMAND, tp.END_EFFECTOR, tp.CONSTRAINT_FORCES,
                  tp.CLOCK]
        self.gaps = {resolve_name(t, namespace): pr.StreamGaps() for t in stream}
        self.loop_topics = [resolve_name(t, namespace) for t in stream[:3]]
        self.last: dict[str, int] = {}
        self.matched: list[str] = []
        self.js_topic, self.js_count = self.loop_topics[0], 0
        self.writer_thread = threading.Thread(target=self._drain, name="bag-writer", daemon=True)
        self.writer_thread.start()

    # -------------------------------------------------------------- what to record
    def records(self, topic: str) -> bool:
        """Whether a topic that appeared is recorded (wanted, or any visible one with all_topics)."""
        return topic in self.wanted or (self.all_topics and "/_" not in topic)

    def warn_once(self, topic: str, text: str) -> None:
        if topic not in self.warned:
            self.warned.add(topic)
            self.log("warn", text)

    # -------------------------------------------------------------- messages
    def put(self, topic: str, data, log_ns: int, publish_ns: int | None = None) -> bool:
        """Queue a message (its CDR bytes) for the writer; account its stamp. True when an ack
        is due (every 10th joint_states)."""
        self.queue.put((topic, data, log_ns) if publish_ns is None else (topic, data, log_ns, publish_ns))
        gaps = self.gaps.get(topic)
        if gaps is None or len(data) < 12 or data[1] != 1:   # not little-endian CDR with a stamp first
            return False
        sec, nsec = _STAMP(data, 4)
        ns = sec * 1_000_000_000 + nsec
        gaps.add(ns)
        if topic in self.loop_topics:
            self.last[topic] = ns
            if topic == self.js_topic:
                self.js_count += 1
                return self.js_count % 10 == 0
        return False

    def _drain(self) -> None:
        """The writer thread: write queued messages until the sentinel None."""
        import queue

        get, get_nowait, write = self.queue.get, self.queue.get_nowait, self.writer.write_batch
        while True:
            batch = [get()]
            try:
                while len(batch) < 500 and batch[-1] is not None:
                    batch.append(get_nowait())
            except queue.Empty:
                pass
            done = batch[-1] is None
            try:
                for topic, exc in write([b for b in batch if b is not None]):
                    self.reject(topic, exc)
            except BagWriteError as exc:      # a full disk: stop at once, say it once
                self.failure = str(exc)
                if self.log_failure:
                    self.log("error", self.failure)
                return None if done else self._discard()     # the sentinel may be in this batch
            except BagError as exc:           # finished: nothing more can be written
                self.reject(batch[0][0] if batch[0] else "", exc)
            if done:
                return

    def _discard(self) -> None:
        """After a write error: take what is still queued (nothing is written) until the sentinel."""
        while self.queue.get() is not None:
            pass

    def reject(self, topic: str, exc: BagError) -> None:
        if self.writer.finished:
            return
        self.rejected[topic] = self.rejected.get(topic, 0) + 1
        self.log("dropped", f"dropped a message on {topic}: {exc}")

    # -------------------------------------------------------------- back-pressure, losses
    def ack(self) -> str | None:
        """The recorder/ack value now (None once finished): the last stamp held on every matched
        control-loop topic, and whether every one it records has a matched publisher (a topic
        matched late, a shaper started last, would otherwise lose its first steps)."""
        if self.writer.finished:
            return None
        from pkm_msgs_py import topics as tp

        held = [self.last.get(t) for t in self.matched]
        step_ns = None if not held or None in held else min(held)
        ready = all(t in self.matched for t in self.loop_topics if t in self.wanted)
        doc = json.loads(tp.ack_value(step_ns, ready))
        doc["matched"] = self.goals_matched           # for tests and tools: the goal topics matched
        return json.dumps(doc)

    def losses(self) -> dict:
        """``gaps`` per stream topic of one publisher ({missing, gaps, longest} steps, from the
        stamps), ``missing_steps_total``, and ``not_counted``: the stream topics that had
        several publishers at once (their names). In realtime a state the plant never
        published (a missed period) is missing too; ``recording.losses`` tells the two apart
        with plant/status."""
        gaps = {t: g.summary() for t, g in self.gaps.items() if g.last is not None and t not in self.shared}
        doc = {"gaps": gaps, "missing_steps_total": sum(g["missing"] for g in gaps.values())}
        if self.shared:
            doc["not_counted"] = {t: dict(v) for t, v in self.shared.items()}
        return doc

    def note_publishers(self, topic: str, nodes: list[str]) -> None:
        """A stream topic's publishers now (their nodes): several at once are noted (their stamps
        interleave, so its losses are not counted)."""
        if topic in self.gaps and len(nodes) > 1:
            seen = self.shared.setdefault(topic, {"publishers": 0, "nodes": []})
            seen["publishers"] = max(seen["publishers"], len(nodes))
            seen["nodes"] = sorted(set(seen["nodes"]) | set(nodes))

    def leave_out(self, topic: str) -> None:
        """A message not recorded on purpose (a /diagnostics message of other namespaces' nodes)."""
        self.left_out[topic] = self.left_out.get(topic, 0) + 1

    def store_losses(self) -> None:
        entries = {"losses": self.losses(), **({"left_out": self.left_out} if self.left_out else {})}
        for key, value in to_custom_data(entries).items():
            self.writer.set_custom_data(key, value)

    def close(self) -> dict[str, int]:
        """Write what is queued, store the losses, finish the bag (idempotent); the messages
        written per topic."""
        if self.writer_thread.is_alive():
            self.queue.put(None)
            self.writer_thread.join()
        if not self.writer.finished:
            self.store_losses()
        self.writer.finish()
        return self.writer.message_counts


_STAMP = struct.Struct("<iI").unpack_from
