"""The recorder: an rclpy node that writes the graph's topics to a rosbag2/MCAP recording.

Subscriptions are raw (the CDR bytes go to :class:`~bringup_scripts.logs.bag.BagWriter`
as they arrive, nothing is deserialized); the log time is the receive time, the system
clock in integer ns (with ``--executor single`` the middleware's receive and source
timestamps of each message, which the EventsExecutor of Jazzy cannot deliver).

Topics: by default every topic of the interface table (pkm_msgs_py.topics.TOPICS) in the
namespace, ``markers`` and ``/diagnostics`` -- the namespace's own: the global ``/diagnostics``
keeps only the statuses of nodes in the namespace, and the global ``/clock`` is recorded only
when asked (``--clock``), since two graphs in one domain both publish it. ``--topics`` names
others (relative names resolve in the namespace); ``--all`` adds every topic the graph shows,
as it appears. Topics of the table are subscribed at once with the table's QoS (so nothing
published after discovery is missed, even before a publisher exists), others when
discovered, with a QoS that matches every publisher (reliable if all of them are,
transient-local if all of them are), like ``ros2 bag record``. The offered QoS written to
the bag is the table's, or the publishers' own.

Stopping: SIGINT or SIGTERM at any moment end the spin loop (the handler only sets a flag,
it never raises inside a write), and ``finally`` finishes the writer: the MCAP gets its
summary and footer, metadata.yaml its exact counts. In the meantime the writer's
checkpoints (every second) bound what a SIGKILL can lose; ``pkm salvage`` repairs that.
A write that fails (a full disk) stops the recorder at once: the writer cuts the file back
to its last checkpoint and closes it (:class:`~bringup_scripts.logs.bag.BagWriteError`),
the node's ``failure`` is that one line, ``pkm record`` prints it and exits 1.

Use :func:`start_recorder` to record from another program (``pkm up --record``), in its
process on its executor or as a child process.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from bringup_scripts.formatting import plural

from .bag import BagWriter, BagWriteError
from .msgdefs import BagError

__all__ = [
    "ENERGY",
    "extra_topics",
    "recorder_node",
    "RecorderHandle",
    "default_topics",
    "start_recorder",
    "open_writer",
    "run",
]

#: History depth of every recorder subscription: the recorder must never be the reader
#: whose queue overflows while it writes a chunk or the machine is busy (10000 = 1.4 s of a
#: 7 kHz stream, a few MB).
DEPTH = 10000
READY = "recording to"
#: Relative name of the residual-energy topic (std_msgs/Float64, J).
ENERGY = "energy"


def _resolve(name: str, namespace: str) -> str:
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return name if name.startswith("/") else f"{ns}/{name}"


def extra_topics() -> dict[str, tuple[str, object]]:
    """Topics outside the interface table that recordings carry when someone publishes them:
    ``markers`` (pkm_msgs_py.markers) and ``energy`` (std_msgs/Float64, the residual energy in J;
    offline recordings have it)."""
    from pkm_msgs_py import markers as mk
    from pkm_msgs_py import topics as tp

    return {mk.MARKERS: (mk.MARKERS_TYPE, mk.MARKERS_QOS), ENERGY: ("std_msgs/msg/Float64", tp.STREAM_QOS)}


def default_topics(namespace: str = "/pkm", clock: bool = False) -> dict[str, tuple[str, object]]:
    """Absolute name -> (type, QoS) of the live graph's topics in ``namespace``: the interface
    table and markers, ``/diagnostics`` (filtered to the namespace's nodes by the recorder) and,
    with ``clock``, ``/clock``. Not ``energy``: no node publishes it (offline recordings carry
    it), and a live recording should not list a topic that nothing sends."""
    from pkm_msgs_py import topics as tp

    table = dict(tp.TOPICS, **extra_topics())
    table.pop(ENERGY)
    if not clock:
        table.pop(tp.CLOCK)
    return {_resolve(rel, namespace): (type_name, qos) for rel, (type_name, qos) in table.items()}


def in_namespace(name: str, namespace: str) -> bool:
    """Whether a node or status name (``/pkm/plant``, ``/pkm/plant: motors``) is in ``namespace``."""
    ns = _resolve("", namespace).rstrip("/")
    return not ns or name == ns or name.startswith(ns + "/")


#: Topics whose every message the recorder must keep, however many arrive before it writes:
#: the goals and the shaper's answer to each (history KEEP_ALL).
KEEP_ALL_TOPICS = ("goal", "goal_pose", "goal/status")


def open_writer(
    directory, namespace: str = "/pkm", compression: str | None = None, custom: dict | None = None,
    open_file=None,
) -> BagWriter:
    """A BagWriter for a live recording (custom_data: source live, namespace); BagError if DIR
    is used. ``open_file``: see :class:`BagWriter` (tests inject a full disk)."""
    data = {
        "pkm.source": json.dumps("live"),
        "pkm.namespace": json.dumps(_resolve("", namespace).rstrip("/")),
        "pkm.recorder": json.dumps(
            {"host": os.uname().nodename, "pid": os.getpid(), "started_ns": time.time_ns()}
        ),
    }
    data.update({f"pkm.{k}": json.dumps(v) for k, v in (custom or {}).items()})
    return BagWriter(directory, compression=compression, custom_data=data, open_file=open_file)


def _subscription_qos(offered: list, hint, keep_all: bool = False):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    if offered:
        reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
        latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    else:
        reliable = hint is None or hint.reliability != ReliabilityPolicy.BEST_EFFORT
        latched = hint is not None and hint.durability == DurabilityPolicy.TRANSIENT_LOCAL
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
        depth=DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def _message_class(type_name: str):
    import importlib

    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def recorder_node(
    writer: BagWriter,
    *,
    namespace: str = "/pkm",
    topics=None,
    all_topics: bool = False,
    clock: bool = False,
    message_info: bool = False,
    context=None,
    name: str | None = None,
    log_failure: bool = True,
):
    """The recorder node (an rclpy Node) writing to ``writer``; its ``close()`` finishes the bag.

    Built by a function so that importing this module does not import rclpy (the ``pkm``
    CLI imports it for every command).

    Parameters
    ----------
    writer : BagWriter
        Open recording.
    namespace : str
        The graph's namespace; relative topic names resolve in it.
    topics : list of str, optional
        Record these instead of the graph's topics.
    all_topics : bool
        Also record every other (non-hidden) topic that appears, and ``/diagnostics`` whole.
    clock : bool
        Also record ``/clock`` (global: every graph of the domain publishes it).
    message_info : bool
        Take log and publish times from the middleware's receive and source timestamps
        (needs a SingleThreadedExecutor: the Jazzy EventsExecutor fails on such callbacks).
    context : rclpy Context, optional
    name : str, optional
        Node name (default ``pkm_recorder_<pid>``).
    log_failure : bool
        Log a write error (its one line) at once; :func:`run` prints it itself instead.
    """
    import queue
    import struct

    from diagnostic_msgs.msg import DiagnosticArray, KeyValue
    from rclpy.clock import Clock, ClockType
    from rclpy.event_handler import SubscriptionEventCallbacks
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message, serialize_message

    from pkm_msgs_py import protocol as pr
    from pkm_msgs_py import topics as tp

    stamp_of = struct.Struct("<iI").unpack_from

    class _Recorder(Node):
        """Raw subscriptions to the wanted topics; each message is queued with its receive time
        and written by a writer thread, so that the executor only takes messages.

        Lockstep back-pressure: every 10 joint_states and every 0.1 s the recorder publishes on
        ``recorder/ack`` the last stamp it holds on every stream topic of the control loop
        (joint_states, reference, effort_command, among those with a matched publisher), and
        whether all three have matched (and, for tests and tools, which of the goal topics have
        a matched publisher); the lockstep plant runs at most ``protocol.RECORDER_WINDOW`` steps
        ahead of it. Losses: the gaps in each stream's stamp sequence, in custom_data
        ``pkm.losses`` (every second and at the end), counted only for a stream of one
        publisher: a topic that had several at once (two plants, a replay into the graph) is
        listed as not counted, since their stamps interleave.
        """

        def __init__(self):
            super().__init__(
                name or f"pkm_recorder_{os.getpid()}", context=context, start_parameter_services=False
            )
            self.writer = writer
            self.namespace = namespace
            self.all_topics = all_topics
            self.message_info = message_info
            known = default_topics(namespace, clock=True)   # a /clock named in --topics: the table's QoS
            if topics:
                self.wanted = {_resolve(t, namespace): known.get(_resolve(t, namespace)) for t in topics}
            else:
                self.wanted = default_topics(namespace, clock=clock)
            self.subs: dict[str, object] = {}
            self.resubscribe: set[str] = set()
            self.rejected: dict[str, int] = {}
            self.warned: set[str] = set()
            self.failure: str | None = None       # the write error that stopped the recording
            self.queue: queue.SimpleQueue = queue.SimpleQueue()
            stream = [tp.JOINT_STATES, tp.REFERENCE, tp.EFFORT_COMMAND, tp.END_EFFECTOR,
                      tp.CONSTRAINT_FORCES, tp.CLOCK]
            self.gaps = {_resolve(t, namespace): pr.StreamGaps() for t in stream}
            self.shared: dict[str, dict] = {}    # stream topic -> {publishers, nodes}: several at once
            self.discoveries = 0
            self.keep_all = {_resolve(t, namespace) for t in KEEP_ALL_TOPICS}
            self.goal_topics = [_resolve(t, namespace) for t in KEEP_ALL_TOPICS]
            # the global /diagnostics: only the statuses of the namespace's nodes (unless --all)
            self.diagnostics = None if all_topics else tp.DIAGNOSTICS
            self.left_out: dict[str, int] = {}
            self.loop_topics = [_resolve(t, namespace) for t in stream[:3]]
            self.last: dict[str, int] = {}
            self.matched: list[str] = []
            self.goals_matched: list[str] = []
            self.js_topic, self.js_count = self.loop_topics[0], 0
            self.writer_thread = threading.Thread(target=self._drain, name="bag-writer", daemon=True)
            self.writer_thread.start()
            for topic, spec in self.wanted.items():
                if spec is not None:
                    self._subscribe(topic, spec[0], spec[1], offered=None)
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            self.pub_ack = None
            if self.js_topic in self.wanted:
                ack_topic = _resolve(tp.RECORDER_ACK, namespace)
                self.pub_ack = self.create_publisher(KeyValue, ack_topic, tp.ACK_QOS)
                self.ack_timer = self.create_timer(0.1, self._heartbeat, clock=steady)
            self.timer = self.create_timer(0.2, self.discover, clock=steady)
            self.loss_timer = self.create_timer(1.0, self._store_losses, clock=steady)
            self.discover()

        # -------------------------------------------------------------- writing
        def _drain(self) -> None:
            """The writer thread: write queued messages until the sentinel None."""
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
                        self._reject(topic, exc)
                except BagWriteError as exc:      # a full disk: stop at once, say it once
                    self.failure = str(exc)
                    if log_failure:
                        self.get_logger().error(self.failure)
                    return self._discard()
                except BagError as exc:           # finished: nothing more can be written
                    self._reject(batch[0][0] if batch[0] else "", exc)
                if done:
                    return

        def _discard(self) -> None:
            """After a write error: take what is still queued (nothing is written) until the sentinel."""
            while self.queue.get() is not None:
                pass

        # -------------------------------------------------------------- back-pressure, losses
        def _ack(self) -> None:
            if self.pub_ack is None or self.writer.finished:
                return
            held = [self.last.get(t) for t in self.matched]
            step_ns = None if not held or None in held else min(held)
            # ready once every control-loop topic it records has a matched publisher: a topic
            # matched late (a shaper started last) would otherwise lose its first steps
            ready = all(t in self.matched for t in self.loop_topics if t in self.wanted)
            doc = json.loads(tp.ack_value(step_ns, ready))
            doc["matched"] = self.goals_matched
            self.pub_ack.publish(KeyValue(key=self.get_fully_qualified_name(), value=json.dumps(doc)))

        def _heartbeat(self) -> None:
            subs = self.subs
            self.matched = [t for t in self.loop_topics if t in subs and subs[t].get_publisher_count()]
            self.goals_matched = [t for t in self.goal_topics if t in subs and subs[t].get_publisher_count()]
            self._ack()

        def losses(self) -> dict:
            """``gaps`` per stream topic of one publisher ({missing, gaps, longest} steps, from the
            stamps), ``missing_steps_total``, and ``not_counted``: the stream topics that had
            several publishers at once (their names). In realtime a state the plant never
            published (a missed period) is missing too; ``logs.losses`` tells the two apart with
            plant/status."""
            gaps = {t: g.summary() for t, g in self.gaps.items()
                    if g.last is not None and t not in self.shared}
            doc = {"gaps": gaps, "missing_steps_total": sum(g["missing"] for g in gaps.values())}
            if self.shared:
                doc["not_counted"] = {t: dict(v) for t, v in self.shared.items()}
            return doc

        def _store_losses(self) -> None:
            self.writer.set_custom_data("pkm.losses", json.dumps(self.losses()))
            if self.left_out:
                self.writer.set_custom_data("pkm.left_out", json.dumps(self.left_out))

        def _count_publishers(self) -> None:
            """Note every stream topic that has several publishers at once: how many, and their nodes."""
            for topic in self.gaps:
                if topic not in self.subs:
                    continue
                infos = self.get_publishers_info_by_topic(topic)
                if len(infos) > 1:
                    seen = self.shared.setdefault(topic, {"publishers": 0, "nodes": []})
                    seen["publishers"] = max(seen["publishers"], len(infos))
                    seen["nodes"] = sorted(set(seen["nodes"]) | {_resolve(i.node_name, i.node_namespace)
                                                                 for i in infos})

        # -------------------------------------------------------------- subscriptions
        def _subscribe(self, topic: str, type_name: str, hint, offered) -> None:
            try:
                cls = _message_class(type_name)
                self.writer.add_topic(topic, type_name, offered if offered else hint)
            except (BagError, ImportError, AttributeError, ValueError) as exc:
                if topic not in self.warned:
                    self.warned.add(topic)
                    self.get_logger().warn(f"not recording {topic} ({type_name}): {exc}")
                return
            qos = _subscription_qos(offered or [], hint, keep_all=topic in self.keep_all)
            # No message_lost callback: with the EventsExecutor it deadlocks rmw_fastrtps in Jazzy
            # (take_event vs on_sample_lost lock-order inversion, ros2/rmw_fastrtps#890).
            events = SubscriptionEventCallbacks(incompatible_qos=lambda ev, t=topic: self._incompatible(t))
            self.subs[topic] = self.create_subscription(
                cls, topic, self._callback(topic), qos, raw=True, event_callbacks=events
            )

        def _incompatible(self, topic: str) -> None:
            if topic not in self.resubscribe:
                self.get_logger().warn(
                    f"{topic}: a publisher's QoS is incompatible with the table's; "
                    "subscribing again with a QoS that matches every publisher"
                )
                self.resubscribe.add(topic)

        def _callback(self, topic: str):
            put, now_ns = self.queue.put, time.time_ns
            gaps = self.gaps.get(topic)
            loop = topic in self.loop_topics
            is_js = topic == self.js_topic

            def account(data) -> None:
                if len(data) < 12 or data[1] != 1:      # not little-endian CDR with a stamp first
                    return
                sec, nsec = stamp_of(data, 4)
                ns = sec * 1_000_000_000 + nsec
                gaps.add(ns)
                if loop:
                    self.last[topic] = ns
                    if is_js:
                        self.js_count += 1
                        if self.js_count % 10 == 0:
                            self._ack()

            def on_message(data) -> None:
                put((topic, data, now_ns()))
                if gaps is not None:
                    account(data)

            def on_message_info(data, info) -> None:
                received = info.get("received_timestamp") or now_ns()
                source = info.get("source_timestamp") or received
                put((topic, data, int(received), int(source)))
                if gaps is not None:
                    account(data)

            if topic == self.diagnostics:
                keep = self._namespace_diagnostics

                def on_diagnostics(data, *info) -> None:
                    data = keep(data)
                    if data is not None:
                        (on_message_info if info else on_message)(data, *info)

                return on_diagnostics
            return on_message_info if self.message_info else on_message

        def _namespace_diagnostics(self, data: bytes) -> bytes | None:
            """A /diagnostics message with only the statuses of the namespace's nodes: the bytes as
            they came when all are, re-serialized when some are, None (left out) when none is."""
            try:
                msg = deserialize_message(data, DiagnosticArray)
            except Exception:  # noqa: BLE001  (not ours to judge: the writer checks the CDR)
                return data
            mine = [st for st in msg.status if in_namespace(st.name, self.namespace)]
            if len(mine) == len(msg.status) and mine:
                return data
            if not mine:
                self.left_out[self.diagnostics] = self.left_out.get(self.diagnostics, 0) + 1
                return None
            msg.status = mine
            return serialize_message(msg)

        def _reject(self, topic: str, exc: BagError) -> None:
            if self.writer.finished:
                return
            self.rejected[topic] = self.rejected.get(topic, 0) + 1
            self.get_logger().warn(f"dropped a message on {topic}: {exc}", throttle_duration_sec=1.0)

        def discover(self) -> None:
            """Subscribe to wanted topics that appeared; re-subscribe after a QoS mismatch; note
            stream topics with several publishers."""
            if self.writer.finished:
                return
            self.discoveries += 1
            if self.discoveries % 5 == 1:         # once a second: graph queries on the executor's thread
                self._count_publishers()
            for topic, types in self.get_topic_names_and_types():
                if topic in self.subs and topic not in self.resubscribe:
                    continue
                if topic not in self.wanted and not (self.all_topics and "/_" not in topic):
                    continue
                infos = self.get_publishers_info_by_topic(topic)
                if not infos:
                    continue
                spec = self.wanted.get(topic)
                type_name = spec[0] if spec else types[0]
                if len(types) > 1 and topic not in self.warned:
                    self.warned.add(topic)
                    self.get_logger().warn(f"{topic} has several types {types}; recording {type_name}")
                offered = [i.qos_profile for i in infos if i.topic_type == type_name]
                if topic in self.resubscribe:
                    self.resubscribe.discard(topic)
                    self.destroy_subscription(self.subs.pop(topic))
                    self._subscribe(topic, type_name, None, offered)
                else:
                    self._subscribe(topic, type_name, spec[1] if spec else None, offered)

        def close(self) -> dict[str, int]:
            """Finish the recording (idempotent): say goodbye to the plant, write what is
            queued, store the losses, finish the bag; the messages written per topic."""
            self.timer.cancel()
            self.loss_timer.cancel()
            if self.pub_ack is not None and not self.ack_timer.is_canceled():   # a failed one says it too
                self.ack_timer.cancel()
                self.pub_ack.publish(KeyValue(key=self.get_fully_qualified_name(), value="bye"))
            if self.writer_thread.is_alive():
                self.queue.put(None)
                self.writer_thread.join()
            if not self.writer.finished:
                self._store_losses()
            self.writer.finish()
            return self.writer.message_counts

    return _Recorder()


# ----------------------------------------------------------------------------- running it
class RecorderHandle:
    """A recorder started by :func:`start_recorder`; ``stop()`` finishes it (idempotent)."""

    def __init__(self, directory: Path, node=None, executor=None, process: subprocess.Popen | None = None):
        self.directory = directory
        self.node, self.executor, self.process = node, executor, process
        self.counts: dict[str, int] | None = None
        self.returncode: int | None = None

    @property
    def in_process(self) -> bool:
        return self.node is not None

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        """Finish the recording: in process, finish the writer and destroy the node; a child
        gets SIGINT (SIGKILL after ``timeout`` s, then the bag is repaired with ``recover``).

        Returns the messages recorded per topic.
        """
        if self.counts is not None:
            return self.counts
        if self.node is not None:
            if self.executor is not None:
                self.executor.remove_node(self.node)
            try:
                self.counts = self.node.close()
            finally:
                self.node.destroy_node()
            return self.counts
        proc = self.process
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        self.returncode = proc.returncode
        if proc.stdout is not None:
            proc.stdout.close()
        from .bag import recover

        self.counts = recover(self.directory)
        return self.counts


def start_recorder(
    directory,
    *,
    namespace: str = "/pkm",
    topics=None,
    all_topics: bool = False,
    clock: bool = False,
    executor=None,
    context=None,
    process: bool = False,
    env=None,
    compression: str | None = None,
    ready_timeout: float = 20.0,
) -> RecorderHandle:
    """Start recording the graph into ``directory``; the handle's ``stop()`` finishes the bag.

    Parameters
    ----------
    directory : str or Path
        New (or empty) bag directory; BagError if it holds anything.
    namespace, topics, all_topics, clock
        What to record (see ``pkm record --help``).
    executor : rclpy executor, optional
        In process (``process=False``): the recorder node is added to this executor, which
        the caller spins (e.g. the single-process graph's); required then.
    context : rclpy Context, optional
        Context of the in-process node (default: the global one).
    process : bool
        Run the recorder as a child process (``python -m bringup_scripts.commands.record``)
        instead; returns once it has subscribed (within ``ready_timeout`` s).
    env : dict, optional
        Environment of the child (ROS_DOMAIN_ID etc.; default: this process's).

    Returns
    -------
    RecorderHandle

    Raises
    ------
    BagError
        The directory is in use, or the child did not start.
    """
    directory = Path(directory).absolute()
    if not process:
        if executor is None:
            raise ValueError("start_recorder(process=False) needs the executor that spins the graph")
        writer = open_writer(directory, namespace, compression)
        try:
            node = recorder_node(
                writer, namespace=namespace, topics=topics, all_topics=all_topics, clock=clock,
                context=context,
            )
        except BaseException:
            writer.finish()
            raise
        executor.add_node(node)
        return RecorderHandle(directory, node=node, executor=executor)
    if directory.exists() and (not directory.is_dir() or any(directory.iterdir())):
        raise BagError(f"{directory}: bag directory exists and is not empty; refusing to overwrite it")
    argv = [sys.executable, "-m", "bringup_scripts.commands.record", str(directory), "--namespace", namespace]
    if topics:
        argv += ["--topics", *topics]
    if all_topics:
        argv.append("--all")
    if clock:
        argv.append("--clock")
    if compression:
        argv += ["--compression", compression]
    from bringup_scripts.processes import die_with_parent
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                            preexec_fn=die_with_parent)     # SIGTERM (closes the file) if we die
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(ready_timeout)
    if not line or not line[0].startswith(READY):
        proc.kill()
        proc.wait(timeout=10)
        raise BagError(
            f"{directory}: the recorder process did not start within {ready_timeout:g} s "
            f"(exit status {proc.returncode})"
        )
    return RecorderHandle(directory, process=proc)


def run(args) -> int:
    """Record until SIGINT/SIGTERM (or ``--duration``); the writer is finished in ``finally``."""
    stop: list[int] = []

    def request(signum, frame):
        stop.append(signum)

    previous = {s: signal.signal(s, request) for s in (signal.SIGINT, signal.SIGTERM)}
    writer = node = executor = None
    context = None
    counts: dict[str, int] = {}
    t0 = time.monotonic()
    try:
        if args.duration is not None and not args.duration > 0:
            raise ValueError(f"--duration {args.duration}: expected a number of seconds > 0")
        writer = open_writer(args.directory, args.namespace, args.compression)
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        context = Context()
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = recorder_node(
            writer,
            namespace=args.namespace,
            topics=args.topics,
            all_topics=args.all_topics,
            clock=getattr(args, "clock", False),
            message_info=args.executor == "single",
            context=context,
            log_failure=False,
        )
        if args.executor == "events":
            from rclpy.experimental import EventsExecutor

            executor = EventsExecutor(context=context)
        else:
            from rclpy.executors import SingleThreadedExecutor

            executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        print(
            f"{READY} {writer.directory}: {plural(len(node.subs), 'topic')} now (namespace {args.namespace}"
            f"{', and every topic that appears' if args.all_topics else ''}); Ctrl-C to stop",
            flush=True,
        )
        deadline = None if args.duration is None else t0 + args.duration
        while not stop and context.ok() and node.failure is None:
            if deadline is not None and time.monotonic() >= deadline:
                break
            executor.spin_once(timeout_sec=0.1)
    finally:
        if node is not None:
            counts = node.close()
        elif writer is not None:
            writer.finish()
            counts = writer.message_counts
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        if context is not None:
            context.try_shutdown()
        if writer is None or not writer.finished:
            for s, old in previous.items():
                signal.signal(s, old)
    if node is not None and node.failure is not None:
        print(f"pkm record: {node.failure}", file=sys.stderr, flush=True)
        for s, old in previous.items():
            signal.signal(s, old)
        return 1
    try:
        total = sum(counts.values())
        if not args.quiet:
            for topic, n in counts.items():
                print(f"  {n:8d}  {topic}")
        why = f"signal {signal.Signals(stop[0]).name}" if stop else "duration reached"
        print(
            f"recorded {plural(total, 'message')} on "
            f"{plural(sum(1 for n in counts.values() if n), 'topic')} in "
            f"{time.monotonic() - t0:.1f} s to {writer.directory} ({why})",
            flush=True,
        )
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
    return 0
