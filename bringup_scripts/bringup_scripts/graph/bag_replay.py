"""Replay: republish a recording's raw CDR messages with their recorded timing.

Message i is published when the steady clock reaches t0 + (log_i - first) / rate, t0 being
the moment playback starts and ``first`` the log time playback starts from (the bag's
first message, plus ``--start`` seconds); the payload is the recorded bytes, never
deserialized. The scheduling is a pure function (:func:`schedule`, :func:`merge_clock`,
:func:`due_times`) tested on its own; the player only sleeps until each due time.

Options: ``rate`` (``max``: no waiting), ``topics``, ``start``, ``loop``, ``clock`` (publish
``/clock`` at ``clock`` Hz of bag time with the log time as the clock value, in place of a
recorded /clock), ``goals_only`` (only the recorded goals, timed relative to the first one,
into a live graph, so that the graph re-runs the recorded scenario: the first goal goes out
once a shaper listens, again every 0.5 s until the shaper answers it on goal/status, since
the subscriber's side of discovery may finish after the publisher's) and ``namespace``
(republish the recording's namespace under another one). ``--start-paused`` waits for
SIGUSR1 before the first message (for tools that must see the publishers first).

The goals of ``goals_only`` are those the shaper accepted (goal/status answers carry the goal),
else the recorded goal messages (recording.goals). A replay never moves a live robot by surprise:
it refuses, in one line naming them, to publish the graph's own topics (joint_states,
reference, effort_command, the statuses, /clock, ...) into a namespace where a plant,
controller or shaper runs or another node publishes the robot's topics
(:func:`live_graph_refusal`); ``goals_only`` is allowed, and ``into_live_graph`` is for those
who mean it.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from bringup_scripts.recording.metadata import custom_of
from bringup_scripts.recording.msgdefs import BagError

__all__ = [
    "ClockTick",
    "schedule",
    "due_offset_ns",
    "due_times",
    "merge_clock",
    "Player",
    "ReplayStats",
    "live_graph_refusal",
    "GRAPH_NODES",
]


#: Seconds to wait after the subscribers appeared, before the first message (see
#: :meth:`Player.wait_for_subscribers`).
SETTLE_S = 0.5
#: Seconds a replay of the graph's own topics watches the graph before it publishes (and it
#: checks again every CHECK_EVERY_S while it plays): a running graph is discovered within that.
DISCOVERY_S = 3.0
CHECK_EVERY_S = 0.25


# ----------------------------------------------------------------------------- pure scheduling
def due_offset_ns(log_time_ns: int, first_ns: int, rate: float) -> int:
    """Offset from the start of playback (ns) at which a message logged at ``log_time_ns`` is due.

    round((log - first) / rate): the difference is taken in exact integers, only the
    division by the rate rounds; 0 for ``rate = inf`` (no waiting); negative for a log
    time before ``first``.
    """
    rel = int(log_time_ns) - int(first_ns)
    if math.isinf(rate):
        return 0
    return rel if rate == 1.0 else int(round(rel / rate))


def due_times(log_times_ns: Sequence[int], rate: float, first_ns: int | None = None) -> np.ndarray:
    """Offsets (ns, int64) from the start of playback at which each message is due.

    Parameters
    ----------
    log_times_ns : sequence of int
        Recorded log times in ns, in playback order.
    rate : float
        Playback rate factor (> 0); ``math.inf`` makes every offset 0.
    first_ns : int, optional
        Log time that maps to offset 0 (default: the first log time).

    Returns
    -------
    numpy.ndarray of int64
        :func:`due_offset_ns` of each log time.
    """
    if not rate > 0:
        raise ValueError(f"rate = {rate!r}: expected a number > 0 (or inf)")
    logs = [int(v) for v in log_times_ns]
    if not logs:
        return np.zeros(0, dtype=np.int64)
    first = logs[0] if first_ns is None else int(first_ns)
    return np.array([due_offset_ns(v, first, rate) for v in logs], dtype=np.int64)


def schedule(log_times_ns: Sequence[int], rate: float, t0_ns: int, first_ns: int | None = None) -> np.ndarray:
    """Absolute steady-clock due times (ns): t0 + due_times(...)."""
    return int(t0_ns) + due_times(log_times_ns, rate, first_ns)


@dataclass(frozen=True)
class ClockTick:
    """A /clock message to publish in the stream; ``log_time_ns`` is also its clock value."""

    log_time_ns: int


def merge_clock(messages: Iterable, first_ns: int, period_ns: int | None) -> Iterator:
    """Interleave :class:`ClockTick` items every ``period_ns`` of log time from ``first_ns``.

    ``messages`` yield objects with a ``log_time_ns`` attribute, in log-time order. A tick
    due at the same time as a message comes first. Ticks stop with the last message.
    With ``period_ns`` None the messages pass unchanged.
    """
    if period_ns is None:
        yield from messages
        return
    if period_ns <= 0:
        raise ValueError(f"clock period {period_ns} ns: expected > 0")
    tick = int(first_ns)
    for m in messages:
        while tick <= m.log_time_ns:
            yield ClockTick(tick)
            tick += period_ns
        yield m


# ----------------------------------------------------------------------------- a live graph
#: Node names of a running graph (the plant, controller and shaper nodes' own names).
GRAPH_NODES = ("plant", "controller", "shaper")
#: rmw's node namespace of an endpoint whose node discovery has not told yet.
_UNKNOWN = "_NODE_NAMESPACE_UNKNOWN_"
#: What the graph's nodes take for the robot: a replayed message on one of these moves it.
_ROBOT_INPUTS = ("joint_states", "reference", "effort_command")


def _fqn(name: str, namespace: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


def robot_topics(out_topics: Sequence[str], namespace: str) -> list[str]:
    """The replayed topics a live graph in ``namespace`` would take for its own: every topic of the
    interface table there (the goal topics excepted: sending goals is what a user does) and markers,
    and the global /clock (every graph's nodes run on it); joint_states, reference and
    effort_command first."""
    from pkm_msgs_py import markers as mk
    from pkm_msgs_py import topics as tp

    ns = namespace.rstrip("/")
    goals = (tp.GOAL, getattr(tp, "GOAL_POSE", "goal_pose"))     # what users send (PointStamped, PoseStamped)
    from bringup_scripts.recording.recorder_core import planar_topics

    outputs = (*tp.TOPICS, mk.MARKERS, *planar_topics())    # a planar robot's plant: platform_pose ...
    own = {rel if rel.startswith("/") else f"{ns}/{rel}" for rel in outputs if rel not in goals}
    own.discard(tp.DIAGNOSTICS)          # every node's diagnostics: nobody acts on them
    first = {f"{ns}/{t}": i for i, t in enumerate(_ROBOT_INPUTS)}
    return sorted((t for t in out_topics if t in own), key=lambda t: (first.get(t, len(first)), t))


def live_graph_refusal(
    out_topics: Sequence[str],
    namespace: str,
    nodes: Sequence[tuple[str, str]],
    publishers: dict[str, Sequence[str]],
) -> str | None:
    """Why a replay must not publish ``out_topics`` (absolute names) into ``namespace``, or None.

    Parameters
    ----------
    out_topics : the topics the replay would publish.
    namespace : the namespace it publishes into.
    nodes : (name, namespace) of every node in the graph, but the replayer itself.
    publishers : for each robot input topic (joint_states, reference, effort_command in the
        namespace), the nodes (fully qualified) other than the replayer that publish it.

    A plant, controller or shaper running in the namespace, or anyone else publishing the robot's
    inputs there, makes a replay of the namespace's robot topics a motion nobody commanded; a
    replayed /clock reaches the graphs of every namespace.
    """
    ns = namespace.rstrip("/")
    robot = robot_topics(out_topics, namespace)
    if not robot:
        return None
    here = [_fqn(n, s) for n, s in nodes if n in GRAPH_NODES and s.rstrip("/") == ns]
    here += sorted({p for t, ps in publishers.items() if t.startswith(ns + "/") for p in ps} - set(here))
    anywhere = [_fqn(n, s) for n, s in nodes if n in GRAPH_NODES and s.rstrip("/") != ns]
    if not here and not ("/clock" in robot and anywhere):
        return None
    if not here:                         # only the global /clock reaches a graph elsewhere
        who = ", ".join(anywhere) + (" runs" if len(anywhere) == 1 else " run")
        return (f"refusing to publish /clock into the domain, where {who}"
                " on /clock: it would take the replay's clock for its own; leave /clock out (name the topics "
                "with --topics, no --clock), or pass --into-live-graph if that is what you mean")
    shown = ", ".join(robot[:4]) + (f" and {len(robot) - 4} more" if len(robot) > 4 else "")
    return (f"refusing to publish {shown} into {ns or '/'}, where {', '.join(here)} "
            f"{'runs' if len(here) == 1 else 'run'}: the graph would take them for the robot's and move it; "
            "replay into another namespace (--namespace NS), only the goals (--goals-only), or pass "
            "--into-live-graph if that is what you mean")


# ----------------------------------------------------------------------------- the player
@dataclass
class ReplayStats:
    """What a playback did: messages per topic, its wall duration, lateness of the publish calls."""

    published: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    loops: int = 0
    late_ns: list[int] = field(default_factory=list)

    @property
    def total(self) -> int:
        return sum(self.published.values())

    def lateness_us(self) -> dict[str, float | None]:
        a = np.asarray(self.late_ns, float) / 1e3
        if a.size == 0:
            return {"median": None, "p95": None, "max": None}
        return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def _qos_of(profile: dict | None, fallback):
    """An rclpy QoSProfile from a rosbag2 offered_qos_profiles entry."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    if not isinstance(profile, dict):
        return fallback
    reliability = (
        ReliabilityPolicy.BEST_EFFORT
        if str(profile.get("reliability")) == "best_effort"
        else ReliabilityPolicy.RELIABLE
    )
    durability = (
        DurabilityPolicy.TRANSIENT_LOCAL
        if str(profile.get("durability")) == "transient_local"
        else DurabilityPolicy.VOLATILE
    )
    depth = int(profile.get("depth") or 0)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(depth, 1) if depth else 100,
        reliability=reliability,
        durability=durability,
    )


class Player:
    """Replays one recording; build it, then :meth:`play` (returns a :class:`ReplayStats`).

    Parameters
    ----------
    path : str or Path
        Recording (bag directory or .mcap).
    rate : float
        Rate factor (math.inf: as fast as possible).
    topics : list of str, optional
        Only these topics (absolute, or relative to the recording's namespace).
    start : float
        Skip the first ``start`` seconds of log time.
    loop : bool
        Start again at the end (until stopped).
    clock : float, optional
        Publish /clock at this rate (Hz of log time) from the log times; a recorded
        /clock is then not replayed.
    goals_only : bool
        Only the goal topic(s); time 0 = the first goal.
    namespace : str, optional
        Republish topics of the recording's namespace in this one.
    into_live_graph : bool
        Publish the graph's topics even where a graph runs (see :func:`live_graph_refusal`).
    context : rclpy Context
        An initialised context to publish in.
    """

    def __init__(
        self,
        path,
        *,
        rate: float = 1.0,
        topics=None,
        start: float = 0.0,
        loop: bool = False,
        clock: float | None = None,
        goals_only: bool = False,
        namespace: str | None = None,
        into_live_graph: bool = False,
        context=None,
    ):
        from bringup_scripts.reports.recording import open_bag

        if not rate > 0:
            raise ValueError(f"rate = {rate!r}: expected > 0")
        if not (math.isfinite(start) and start >= 0):
            raise ValueError(f"start = {start!r}: expected a number of seconds >= 0")
        if clock is not None and not (math.isfinite(clock) and clock > 0):
            raise ValueError(f"clock = {clock!r}: expected a rate in Hz > 0")
        self.path, self.rate, self.loop, self.context = path, float(rate), loop, context
        self.clock_period = None if clock is None else max(1, int(round(1e9 / clock)))
        self.reader = open_bag(path)
        if self.reader.start_ns is None:
            raise BagError(f"{path}: the recording has no messages")
        types = {name: info.type_name for name, info in self.reader.topics.items()}
        self.source_ns = self._recorded_namespace(types)
        self.goal_items: list = []
        if goals_only:
            chosen = [self._goals(path, types, start)]
        elif topics:
            chosen = []
            for t in topics:
                name = t if t.startswith("/") else f"{self.source_ns}/{t}"
                if name not in types:
                    raise BagError(f"{path}: no topic {name} in the recording; it has {sorted(types)}")
                chosen.append(name)
        else:
            chosen = list(types)
        if self.clock_period is not None:
            chosen = [t for t in chosen if t != "/clock"]
        self.topics = chosen
        self.types = types
        target = None if namespace is None else ("/" + namespace.strip("/") if namespace.strip("/") else "")
        self.out_name = {t: self._remap(t, target) for t in chosen}
        self.first_ns = self.reader.start_ns + int(round(start * 1e9))
        if goals_only:
            self.first_ns = self.goal_items[0].log_time_ns
        self.into_live_graph = into_live_graph
        self.target_ns = self.source_ns if target is None else target
        self.goals_only = goals_only
        self.publishers: dict[str, object] = {}
        self.clock_pub = None
        self.node = None
        self.node_for_checks = None      # the node whose graph view check_live_graph reads
        self.status_topics: dict[str, str] = {}
        self.answered: set[int] = set()  # goal stamps the shaper answered on goal/status
        self.first_goal_tries = 0
        self._stop = False

    def _goals(self, path, types: dict[str, str], start: float) -> str:
        """The goals to re-send (recording.goals: the shaper's accepted answers, else the goal messages),
        from ``start`` s on, as PointStamped bytes on the namespace's goal topic, or, when the
        answers carry a platform angle (a planar robot), PoseStamped on goal_pose; its name."""
        from dataclasses import replace

        from rclpy.serialization import serialize_message

        from bringup_scripts.recording.goals import goal_message, recorded_goals
        from bringup_scripts.recording.reader import BagMessage

        from_ns = self.reader.start_ns + int(round(start * 1e9))
        goals = [g for g in recorded_goals(self.reader, self.source_ns) if g.log_ns >= from_ns]
        topic, type_name = f"{self.source_ns}/goal", "geometry_msgs/msg/PointStamped"
        if not goals:
            raise BagError(f"{path}: no goal to replay after {start:g} s (no accepted answer on "
                           f"{topic}/status, no message on {topic})")
        if any(g.phi is not None for g in goals):      # a planar robot's poses: goal_pose
            topic, type_name = f"{self.source_ns}/goal_pose", "geometry_msgs/msg/PoseStamped"
            goals = [g if g.phi is not None else replace(g, phi=0.0) for g in goals]
        if types.get(topic, type_name) != type_name:
            raise BagError(f"{path}: {topic} is a {types[topic]}, not {type_name}")
        self.goal_items = [BagMessage(topic, type_name, g.log_ns, serialize_message(goal_message(g)))
                           for g in goals]
        types[topic] = type_name
        return topic

    def _recorded_namespace(self, types: dict[str, str]) -> str:
        value = custom_of(self.reader.metadata).get("namespace")
        if isinstance(value, str):
            return value.rstrip("/")
        for name, ty in types.items():
            if name.endswith("/joint_states") and ty == "sensor_msgs/msg/JointState":
                return name[: -len("/joint_states")]
        return ""

    def _remap(self, topic: str, target: str | None) -> str:
        if target is None:
            return topic
        src = self.source_ns
        if src and topic.startswith(src + "/"):
            return target + topic[len(src) :]
        if not src and topic not in (
            "/clock",
            "/diagnostics",
            "/rosout",
            "/parameter_events",
            "/tf",
            "/tf_static",
        ):
            return target + topic
        return topic

    def stop(self) -> None:
        """Ask :meth:`play` to return (safe from a signal handler)."""
        self._stop = True

    def _on_goal_status(self, msg) -> None:
        from pkm_msgs_py.convert import status_values

        from bringup_scripts.recording.goals import answer_of

        a = answer_of(status_values(msg))
        if a is not None and a.stamp_ns is not None:
            self.answered.add(a.stamp_ns)

    def _send_first_goal(self, topic: str, data: bytes, tries: int = 10, wait: float = 0.5) -> int:
        """Publish the first goal until the shaper answers it on goal/status (if a shaper publishes there).

        The publisher's side of discovery can finish before the subscriber's: a goal sent in
        between is lost to a volatile reader. The shaper answers every goal (accepted or
        rejected, with its stamp), so the first one is sent again every ``wait`` s until it
        is answered; later goals follow with their recorded intervals from the send that was
        answered. Returns the steady-clock time (ns) of that send.
        """
        from geometry_msgs.msg import PointStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.serialization import deserialize_message

        from pkm_msgs_py.convert import stamp_ns

        stamp = stamp_ns(deserialize_message(data, PointStamped).header.stamp)
        status = self.status_topics.get(topic)
        executor = SingleThreadedExecutor(context=self.node.context)
        executor.add_node(self.node)
        try:
            sent = time.monotonic_ns()
            for attempt in range(1, tries + 1):
                self.first_goal_tries = attempt
                sent = time.monotonic_ns()
                self.publishers[topic].publish(data)
                if status is None or self.node.count_publishers(status) == 0:
                    return sent  # nobody answers goals here (no shaper): nothing to wait for
                end = time.monotonic() + wait
                while time.monotonic() < end and not self._stop:
                    executor.spin_once(timeout_sec=0.01)
                    if stamp in self.answered:
                        return sent
                if self._stop:
                    return sent
            print(
                f"replay: the first goal on {self.out_name[topic]} got no answer on {status} after {tries} "
                "tries; going on",
                file=sys.stderr,
            )
            return sent
        finally:
            executor.remove_node(self.node)
            executor.shutdown(timeout_sec=0.1)

    def flush(self, timeout: float = 2.0) -> None:
        """Wait (bounded) until reliable subscribers have acknowledged what was published:
        destroying the node right after the last write can drop the messages still in flight."""
        from rclpy.duration import Duration
        deadline = time.monotonic() + timeout
        for pub in list(self.publishers.values()) + ([self.clock_pub] if self.clock_pub else []):
            left = deadline - time.monotonic()
            if left <= 0:
                break
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))

    def create_publishers(self, node) -> None:
        """One publisher per replayed topic with the recorded offered QoS (and /clock if asked)."""
        from pkm_msgs_py import topics as tp
        from bringup_scripts.recording.msgdefs import message_class

        self.node_for_checks = node
        profiles = {}
        for item in (self.reader.metadata or {}).get("topics_with_message_count", []):
            meta = item.get("topic_metadata", {})
            offered = meta.get("offered_qos_profiles")
            if isinstance(offered, list) and offered:
                profiles[meta.get("name")] = offered[0]
        known = {
            ("/" + rel.lstrip("/")) if rel.startswith("/") else f"{self.source_ns}/{rel}": q
            for rel, (_, q) in tp.TOPICS.items()
        }
        for topic in list(self.topics):
            try:
                cls = message_class(self.types[topic])
            except (ImportError, AttributeError, ValueError):
                print(f"replay: skipping {topic}: type {self.types[topic]} is not installed", file=sys.stderr)
                self.topics.remove(topic)
                continue
            qos = _qos_of(profiles.get(topic), known.get(topic, tp.EVENTS_QOS))
            self.publishers[topic] = node.create_publisher(cls, self.out_name[topic], qos)
        if self.clock_period is not None:
            from rosgraph_msgs.msg import Clock

            self.clock_pub = node.create_publisher(Clock, "/clock", tp.CLOCK_QOS)
        if self.goals_only:
            from diagnostic_msgs.msg import DiagnosticStatus

            self.node = node
            for topic in self.topics:
                # goal and goal_pose are both answered on goal/status
                status = self.out_name[topic].removesuffix("_pose") + "/status"
                self.status_topics[topic] = status
                node.create_subscription(DiagnosticStatus, status, self._on_goal_status, tp.EVENTS_QOS)

    def wait_for_subscribers(self, timeout: float, required: bool = False, settle: float = SETTLE_S) -> bool:
        """Wait (steady clock) until every replayed topic has a subscriber; False if ``timeout`` passed.

        Once they have, wait ``settle`` s more: a publisher sees a subscription before the
        subscriber has matched the publisher, and a volatile reader loses (or, reliable,
        gets late) what is sent in between -- the first goal of ``--goals-only``, say.
        A replay of the graph's own topics also watches the graph for :data:`DISCOVERY_S` s at
        least (discovery of a running graph takes seconds on a loaded machine) and ends with
        BagError if a plant, controller or shaper runs where it would publish
        (:meth:`check_live_graph`).
        """
        start = time.monotonic()
        deadline = start + timeout
        node = self.node_for_checks
        watch = node is not None and self.publishes_robot_topics()
        observe_until = start + (DISCOVERY_S if watch else 0.0)
        result: bool | None = None
        while not self._stop:
            if watch:
                self.check_live_graph(node)
            if result is None:
                missing = [t for t, p in self.publishers.items() if p.get_subscription_count() == 0]
                if not missing:
                    end = time.monotonic() + settle
                    while not self._stop and time.monotonic() < end:
                        time.sleep(0.01)
                    result = True
                elif time.monotonic() >= deadline:
                    if required:
                        raise BagError(
                            f"nobody subscribes to {', '.join(self.out_name[t] for t in missing)} "
                            f"after {timeout:g} s; is the graph running (same namespace/domain)?"
                        )
                    result = False
            if result is not None and time.monotonic() >= observe_until:
                if watch:
                    self.check_live_graph(node)
                return result
            time.sleep(0.02)
        return False

    def publishes_robot_topics(self) -> bool:
        """Whether this replay publishes topics a live graph would take for its own (and is not
        told to: ``goals_only``, ``into_live_graph``)."""
        if self.goals_only or self.into_live_graph:
            return False
        out = [self.out_name[t] for t in self.topics] + (["/clock"] if self.clock_pub is not None else [])
        return bool(robot_topics(out, self.target_ns or ""))

    def _stream(self):
        if self.goals_only:
            messages = iter(self.goal_items)
        else:
            messages = (m for m in self.reader.messages(self.topics, raw=True)
                        if m.log_time_ns >= self.first_ns)
        return merge_clock(messages, self.first_ns, self.clock_period)

    def check_live_graph(self, node, names_within: float = 3.0) -> None:
        """BagError (one line) if this replay would publish the graph's topics where a graph runs
        (:func:`live_graph_refusal`); nothing with ``goals_only`` or ``into_live_graph``.

        Discovery tells a publisher before its node's name, and one node of a graph before the
        others: a refusal waits up to ``names_within`` s for the names (until they stop
        changing for 0.5 s), to say who runs there."""
        if self.goals_only or self.into_live_graph:
            return
        why = self._live_graph(node)
        if why is None:
            return
        deadline, stable_since = time.monotonic() + names_within, time.monotonic()
        while time.monotonic() < deadline:
            time.sleep(0.05)
            again = self._live_graph(node) or why
            if again != why:
                why, stable_since = again, time.monotonic()
            elif _UNKNOWN not in why and time.monotonic() - stable_since >= 0.5:
                break
        raise BagError(why.replace(f"{_UNKNOWN}/{_UNKNOWN.replace('NAMESPACE', 'NAME')}",
                                   "a node (its name not discovered yet)"))

    def _live_graph(self, node) -> str | None:
        me = (node.get_name(), node.get_namespace())
        nodes = [n for n in node.get_node_names_and_namespaces() if n != me]
        ns = (self.target_ns or "").rstrip("/")
        publishers = {}
        for t in (f"{ns}/{rel}" for rel in _ROBOT_INPUTS):
            others = [_fqn(i.node_name, i.node_namespace) for i in node.get_publishers_info_by_topic(t)
                      if (i.node_name, i.node_namespace) != me]
            if others:
                publishers[t] = others
        out = [self.out_name[t] for t in self.topics] + (["/clock"] if self.clock_pub is not None else [])
        return live_graph_refusal(out, ns, nodes, publishers)

    def play(self) -> ReplayStats:
        """Publish until the end (or forever with ``loop``) or :meth:`stop`; the stats."""
        from rosgraph_msgs.msg import Clock
        from pkm_msgs_py.convert import ns_stamp

        stats = ReplayStats(published={self.out_name[t]: 0 for t in self.topics})
        if self.clock_pub is not None:
            stats.published["/clock"] = 0
        rate, first = self.rate, self.first_ns
        unpaced = math.isinf(rate)
        wall0 = time.monotonic()
        node = self.node_for_checks if self.publishes_robot_topics() else None
        checked = wall0
        while not self._stop:
            t0 = None
            first_goal = self.goals_only and stats.loops == 0
            for item in self._stream():
                if self._stop:
                    break
                if t0 is None:  # the clock starts with the first message read, not before the
                    t0 = time.monotonic_ns()  # reader has skipped what --start leaves out
                if first_goal and not isinstance(item, ClockTick):
                    first_goal = False
                    sent = self._send_first_goal(item.topic, item.message)
                    t0 = sent - due_offset_ns(item.log_time_ns, first, rate) if not unpaced else t0
                    stats.published[self.out_name[item.topic]] += 1
                    continue
                if not unpaced:
                    due = t0 + due_offset_ns(item.log_time_ns, first, rate)
                    while True:
                        wait = due - time.monotonic_ns()
                        if wait <= 0 or self._stop:
                            break
                        time.sleep(min(wait, 100_000_000) / 1e9)
                    stats.late_ns.append(time.monotonic_ns() - due)
                if node is not None and time.monotonic() - checked >= CHECK_EVERY_S:
                    self.check_live_graph(node)         # a graph that started (or was found) meanwhile
                    checked = time.monotonic()
                if isinstance(item, ClockTick):
                    self.clock_pub.publish(Clock(clock=ns_stamp(item.log_time_ns)))
                    stats.published["/clock"] += 1
                else:
                    self.publishers[item.topic].publish(item.message)
                    stats.published[self.out_name[item.topic]] += 1
            stats.loops += 1
            if not self.loop:
                break
        stats.wall_s = time.monotonic() - wall0
        return stats


