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
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from bringup_scripts.formatting import plural

from .msgdefs import BagError

__all__ = [
    "ClockTick",
    "schedule",
    "due_offset_ns",
    "due_times",
    "merge_clock",
    "Player",
    "ReplayStats",
    "run",
]


#: Seconds to wait after the subscribers appeared, before the first message (see
#: :meth:`Player.wait_for_subscribers`).
SETTLE_S = 0.5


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
        context=None,
    ):
        from bringup_scripts.analysis.report import open_bag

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
        if goals_only:
            chosen = [
                t for t, ty in types.items() if t.endswith("/goal") and ty == "geometry_msgs/msg/PointStamped"
            ]
            if not chosen:
                raise BagError(
                    f"{path}: no goal topic (geometry_msgs/msg/PointStamped named .../goal) to replay"
                )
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
            goal_times = [
                m.log_time_ns
                for m in self.reader.messages(chosen, raw=True)
                if m.log_time_ns >= self.first_ns
            ]
            if not goal_times:
                raise BagError(f"{path}: no goal after {start:g} s")
            self.first_ns = min(goal_times)
        self.goals_only = goals_only
        self.publishers: dict[str, object] = {}
        self.clock_pub = None
        self.node = None
        self.status_topics: dict[str, str] = {}
        self.answered: set[int] = set()  # goal stamps the shaper answered on goal/status
        self.first_goal_tries = 0
        self._stop = False

    def _recorded_namespace(self, types: dict[str, str]) -> str:
        custom = (self.reader.metadata or {}).get("custom_data") or {}
        raw = custom.get("pkm.namespace")
        if isinstance(raw, str):
            try:
                value = json.loads(raw)
            except ValueError:
                value = raw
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
        for kv in msg.values:
            if kv.key == "goal_stamp_ns":
                try:
                    self.answered.add(int(kv.value))
                except ValueError:
                    pass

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
        from .recorder import _message_class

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
                cls = _message_class(self.types[topic])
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
                status = self.out_name[topic] + "/status"
                self.status_topics[topic] = status
                node.create_subscription(DiagnosticStatus, status, self._on_goal_status, tp.EVENTS_QOS)

    def wait_for_subscribers(self, timeout: float, required: bool = False, settle: float = SETTLE_S) -> bool:
        """Wait (steady clock) until every replayed topic has a subscriber; False if ``timeout`` passed.

        Once they have, wait ``settle`` s more: a publisher sees a subscription before the
        subscriber has matched the publisher, and a volatile reader loses (or, reliable,
        gets late) what is sent in between -- the first goal of ``--goals-only``, say.
        """
        deadline = time.monotonic() + timeout
        while not self._stop:
            missing = [t for t, p in self.publishers.items() if p.get_subscription_count() == 0]
            if not missing:
                end = time.monotonic() + settle
                while not self._stop and time.monotonic() < end:
                    time.sleep(0.01)
                return True
            if time.monotonic() >= deadline:
                if required:
                    raise BagError(
                        f"nobody subscribes to {', '.join(self.out_name[t] for t in missing)} "
                        f"after {timeout:g} s; is the graph running (same namespace/domain)?"
                    )
                return False
            time.sleep(0.02)
        return False

    def _stream(self):
        messages = (m for m in self.reader.messages(self.topics, raw=True) if m.log_time_ns >= self.first_ns)
        return merge_clock(messages, self.first_ns, self.clock_period)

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


def run(args) -> int:
    """Replay until the end or SIGINT/SIGTERM; print a summary."""
    stop: list[int] = []
    player = None

    def request(signum, frame):
        stop.append(signum)
        if player is not None:
            player.stop()

    previous = {s: signal.signal(s, request) for s in (signal.SIGINT, signal.SIGTERM)}
    context = node = None
    try:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        player = Player(
            args.directory,
            rate=args.rate,
            topics=args.topics,
            start=args.start,
            loop=args.loop,
            clock=args.clock,
            goals_only=args.goals_only,
            namespace=args.namespace,
        )
        if stop:
            player.stop()
        context = Context()
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(f"pkm_replay_{os.getpid()}", context=context, start_parameter_services=False)
        player.create_publishers(node)
        wait = args.wait if args.wait is not None else (10.0 if args.goals_only else 2.0)
        player.wait_for_subscribers(wait, required=args.goals_only)
        if getattr(args, "start_paused", False):
            resume = threading.Event()
            signal.signal(signal.SIGUSR1, lambda signum, frame: resume.set())
            print(f"paused: kill -USR1 {os.getpid()} to start", flush=True)
            while not resume.is_set() and not stop:
                resume.wait(0.1)
        stats = player.play()
        player.flush()
    finally:
        if node is not None:
            node.destroy_node()
        if context is not None:
            context.try_shutdown()
        for s, old in previous.items():
            signal.signal(s, old)
        signal.signal(signal.SIGUSR1, signal.SIG_DFL)
    late = stats.lateness_us()
    doc = {
        "recording": str(args.directory),
        "published": stats.published,
        "total": stats.total,
        "first_goal_tries": player.first_goal_tries if args.goals_only else None,
        "wall_s": stats.wall_s,
        "loops": stats.loops,
        "rate": args.rate if math.isfinite(args.rate) else "max",
        "messages_per_s": stats.total / stats.wall_s if stats.wall_s > 0 else None,
        "lateness_us": late,
        "stopped_by": signal.Signals(stop[0]).name if stop else None,
    }
    if args.json:
        print(json.dumps(doc))
    else:
        lat = (
            f"; publish lateness median {late['median']:.0f} us, p95 {late['p95']:.0f} us"
            if late["median"] is not None
            else ""
        )
        print(
            f"replayed {plural(stats.total, 'message')} on "
            f"{plural(sum(1 for n in stats.published.values() if n), 'topic')} in "
            f"{stats.wall_s:.2f} s ({doc['messages_per_s'] or 0:.0f} msg/s){lat}"
        )
    return 0
