"""The interface contract of the node graph: topic names and types, QoS, joint names, frame.

Every name is relative, so that a node started in a namespace (``-r __ns:=/pkm``, the
default of ``pkm up`` and the launch file) finds its peers there; ``/clock`` and
``/diagnostics`` are absolute, as everywhere in ROS 2. See docs/graph.md for the protocol.

=====================  =================================  =====================  ============
topic                  type                               from -> to             QoS
=====================  =================================  =====================  ============
``goal``               geometry_msgs/PointStamped         user -> shaper         GOAL
``goal_pose``          geometry_msgs/PoseStamped          user -> shaper         GOAL
``joint_states``       sensor_msgs/JointState             plant -> all           STREAM
``end_effector``       geometry_msgs/PointStamped         plant                  STREAM
``constraint_forces``  geometry_msgs/Vector3Stamped       plant                  STREAM
``platform_pose``      geometry_msgs/PoseStamped          plant (planar)         STREAM
``constraint_multipliers`` std_msgs/Float64MultiArray     plant (planar)         STREAM
``reference``          sensor_msgs/JointState             shaper -> controller   STREAM
``effort_command``     sensor_msgs/JointState             controller -> plant    STREAM
``singularity``        diagnostic_msgs/DiagnosticStatus   plant                  EVENTS
``plant/status``       diagnostic_msgs/DiagnosticStatus   plant                  LATCHED
``shaper/status``      diagnostic_msgs/DiagnosticStatus   shaper                 LATCHED
``goal/status``        diagnostic_msgs/DiagnosticStatus   shaper                 GOAL_STATUS
``/clock``             rosgraph_msgs/Clock                plant                  CLOCK
``/diagnostics``       diagnostic_msgs/DiagnosticArray    every node             EVENTS
``recorder/ack``       diagnostic_msgs/KeyValue           recorder -> plant      ACK
=====================  =================================  =====================  ============

Services of the shaper (std_srvs/srv/Trigger): ``stop`` (end the move in progress at rest,
cancel queued goals) and ``recover`` (take the measured modes as the expected ones, at rest).
With ``shaper.rviz_topics`` the shaper also reads RViz's ``/clicked_point`` and ``/goal_pose``.

A planar robot's plant (``robot.kind: planar``) publishes ``platform_pose`` (x, y and the yaw phi as
a quaternion about z) beside ``end_effector`` and its loop-closure multipliers (2 (chains - 1)
values, N) on ``constraint_multipliers`` instead of ``constraint_forces`` (the five-bar's one
planar vector); both are in :data:`PLANAR_TOPICS`, not in :data:`TOPICS` (a five-bar graph has
neither).

``recorder/ack`` is not in :data:`TOPICS` (recorders do not record it): a recorder's
acknowledgement of the last step it holds, the lockstep plant's back-pressure (docs/graph.md).
"""

from __future__ import annotations

import sys

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["JOINT_NAMES", "ACTUATED_JOINTS", "WORLD_FRAME", "DEFAULT_NAMESPACE", "GOAL",
           "JOINT_STATES", "END_EFFECTOR", "CONSTRAINT_FORCES", "REFERENCE", "EFFORT_COMMAND",
           "SINGULARITY", "PLANT_STATUS", "SHAPER_STATUS", "GOAL_STATUS", "CLOCK", "DIAGNOSTICS",
           "RECORDER_ACK", "GOAL_POSE", "PLATFORM_POSE", "CONSTRAINT_MULTIPLIERS",
           "PLANAR_TOPICS", "RVIZ_GOALS", "STOP_SERVICE", "RECOVER_SERVICE", "STREAM_QOS",
           "EVENTS_QOS", "GOAL_QOS", "GOAL_STATUS_QOS", "LATCHED_QOS",
           "CLOCK_QOS", "ACK_QOS",
           "TOPICS", "EXECUTORS", "ack_value", "parse_ack", "set_realtime_priority",
           "make_executor", "executor_from_args", "stop_on_signals", "stop_requested", "spin", "run_node",
           "flush_publishers"]

# q = [theta1, phi1, theta2, phi2]: actuated base angle and passive distal angle per chain.
JOINT_NAMES = ("theta1", "phi1", "theta2", "phi2")
ACTUATED_JOINTS = ("theta1", "theta2")
WORLD_FRAME = "world"
DEFAULT_NAMESPACE = "/pkm"

GOAL = "goal"
GOAL_POSE = "goal_pose"
# RViz's Publish Point (PointStamped) and 2D Goal Pose (PoseStamped) tools
RVIZ_GOALS = ("/clicked_point", "/goal_pose")
STOP_SERVICE = "stop"
RECOVER_SERVICE = "recover"
JOINT_STATES = "joint_states"
END_EFFECTOR = "end_effector"
CONSTRAINT_FORCES = "constraint_forces"
PLATFORM_POSE = "platform_pose"
CONSTRAINT_MULTIPLIERS = "constraint_multipliers"
REFERENCE = "reference"
EFFORT_COMMAND = "effort_command"
SINGULARITY = "singularity"
PLANT_STATUS = "plant/status"
SHAPER_STATUS = "shaper/status"
GOAL_STATUS = "goal/status"
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"
RECORDER_ACK = "recorder/ack"

# The control loop: every sample matters in lockstep and to a recorder (reliable, 100
# samples = 0.1 s at 1 kHz of history, so that a recorder or plotter that falls behind for
# a moment loses nothing). The loop's own readers never queue more than one sample.
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# Goals, goal answers, singularity events and diagnostics: none may be lost in a burst (a
# flood of 1000 goals in a second is queued, and each one answered).
EVENTS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# Goals: one reader per goal topic, reliable, volatile, keep all. Volatile, because a
# transient-local reader is incompatible with every volatile writer (rclpy's default QoS, RViz,
# Foxglove, `ros2 topic pub` without flags) and both sides would warn on each publish; reliable,
# keep all, so that a burst is neither lost on the way nor overwritten in the reader's history.
# Every writer that is reliable matches it (a transient-local one too: its history is not
# replayed to a volatile reader, so a writer publishes once it has matched the shaper, as
# `pkm goal` and `ros2 topic pub --once` do). One reader: a sample is delivered once, no
# de-duplication. Fast DDS bounds a reader's history at 5000 samples (docs/faults.md).
GOAL_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
# Goal answers: one per goal event, none may be lost (a recorder keeps every one).
GOAL_STATUS_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
# Status a late joiner (``pkm goal``, a dashboard) must see at once: the last one is kept.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# What rclpy's TimeSource subscribes with; a reliable publisher serves it too.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT)

# A recorder's acknowledgements (a few per 10 steps): only the newest matters.
ACK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)

# name -> (message type "pkg/msg/Type", QoS); the table above, for tools and tests.
TOPICS = {
    GOAL: ("geometry_msgs/msg/PointStamped", GOAL_QOS),
    GOAL_POSE: ("geometry_msgs/msg/PoseStamped", GOAL_QOS),
    JOINT_STATES: ("sensor_msgs/msg/JointState", STREAM_QOS),
    END_EFFECTOR: ("geometry_msgs/msg/PointStamped", STREAM_QOS),
    CONSTRAINT_FORCES: ("geometry_msgs/msg/Vector3Stamped", STREAM_QOS),
    REFERENCE: ("sensor_msgs/msg/JointState", STREAM_QOS),
    EFFORT_COMMAND: ("sensor_msgs/msg/JointState", STREAM_QOS),
    SINGULARITY: ("diagnostic_msgs/msg/DiagnosticStatus", EVENTS_QOS),
    PLANT_STATUS: ("diagnostic_msgs/msg/DiagnosticStatus", LATCHED_QOS),
    SHAPER_STATUS: ("diagnostic_msgs/msg/DiagnosticStatus", LATCHED_QOS),
    GOAL_STATUS: ("diagnostic_msgs/msg/DiagnosticStatus", GOAL_STATUS_QOS),
    CLOCK: ("rosgraph_msgs/msg/Clock", CLOCK_QOS),
    DIAGNOSTICS: ("diagnostic_msgs/msg/DiagnosticArray", EVENTS_QOS),
}
# What a planar robot's plant publishes besides TOPICS (constraint_forces is the five-bar's only).
PLANAR_TOPICS = {
    PLATFORM_POSE: ("geometry_msgs/msg/PoseStamped", STREAM_QOS),
    CONSTRAINT_MULTIPLIERS: ("std_msgs/msg/Float64MultiArray", STREAM_QOS),
}



def ack_value(step_ns: int | None, ready: bool) -> str:
    """The value of a recorder's acknowledgement (a KeyValue; key = the recorder's node name):
    JSON ``{"step_ns": stamp of the last step held on every stream topic or null, "ready":
    its joint_states subscription has matched a publisher}``; ``"bye"`` when it stops."""
    import json
    return json.dumps({"step_ns": step_ns, "ready": bool(ready)})


def parse_ack(value: str, h: float) -> tuple[int, bool] | None:
    """(step k, ready) of an acknowledgement (k = -1: none yet), None for ``"bye"``; ValueError
    for anything else."""
    import json
    if value == "bye":
        return None
    try:
        doc = json.loads(value)
        ns, ready = doc["step_ns"], bool(doc["ready"])
        return (-1 if ns is None else round(int(ns) * 1e-9 / h)), ready
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"bad acknowledgement {value[:80]!r}: {exc}") from None


# ---------------------------------------------------------------------------- executors
# How a node process (or the single-process graph) is spun: part of the launch contract,
# since `pkm up --executor` and every node's `--executor` option take these names.
EXECUTORS = ("events", "single")


def make_executor(name: str = "events", context=None):
    """``events``: rclpy.experimental EventsExecutor (default, ~4x less overhead per
    callback); ``single``: rclpy.executors.SingleThreadedExecutor."""
    if name == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if name == "single":
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    raise ValueError(f"executor = {name!r}: expected one of {', '.join(EXECUTORS)}")


_stop_requested: list[int] = []


def stop_requested() -> int | None:
    """The signal (SIGINT, SIGTERM) that asked this process to stop (:func:`stop_on_signals`), or None."""
    return _stop_requested[0] if _stop_requested else None


def stop_on_signals() -> None:
    """SIGINT and SIGTERM ask :func:`spin` to return (instead of raising in a callback).

    Nodes call ``rclpy.init(..., signal_handler_options=SignalHandlerOptions.NO)`` and then
    this: rclpy's own handler would shut the context down *and* raise KeyboardInterrupt
    wherever Python happens to be, which the EventsExecutor reports as a failed callback.
    """
    import signal

    def request(signum, frame):
        _stop_requested.append(signum)
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, request)


def spin(executor, context=None) -> int | None:
    """Spin until SIGINT/SIGTERM (see :func:`stop_on_signals`) or the context shuts down;
    the signal number that stopped it, if any.

    The Jazzy EventsExecutor's ``spin()`` does not return after a shutdown, so both kinds
    are spun with bounded ``spin_once`` calls (a signal is handled within 0.1 s).
    """
    import gc

    import rclpy
    gc.collect()
    gc.freeze()               # start-up objects (modules, kernels) out of the collector's way
    while rclpy.ok(context=context) and not _stop_requested:
        executor.spin_once(timeout_sec=0.1)
    return _stop_requested[0] if _stop_requested else None


#: How long a stopping node waits, at most, for its readers to acknowledge what it published.
FLUSH_TIMEOUT_S = 0.5


def flush_publishers(*nodes, timeout_s: float = FLUSH_TIMEOUT_S) -> bool:
    """Wait (bounded by ``timeout_s`` in all) until every reader has acknowledged what the nodes'
    reliable publishers sent; True if all did. A node that stops right after publishing (the
    plant's last state) would otherwise take the message in flight with it, and a recorder
    subscribed to it would miss the last step."""
    import time

    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    done = True
    for pub in [p for node in nodes for p in node.publishers]:
        left = deadline - time.monotonic()
        try:
            done = pub.wait_for_all_acked(Duration(nanoseconds=max(int(left * 1e9), 0))) and done
        except Exception:  # noqa: BLE001  (a publisher already gone: nothing to wait for)
            continue
    return done


def run_node(node_class, name: str, args=None) -> int:
    """A node process's ``main()``, the Jazzy demos' way, shared by the three nodes.

    ``rclpy.init`` without rclpy's signal handler (see :func:`stop_on_signals`), build the
    node (a bad parameter: one fatal log line naming it, exit status 2), spin it on the
    executor named by ``--executor`` until SIGINT/SIGTERM, then let its readers acknowledge
    what it published (:func:`flush_publishers`), destroy it and shut down.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    from pkm_msgs_py.errors import ParameterError
    bad = params_file_problem(sys.argv if args is None else args)
    if bad:
        print(f"[FATAL] [{name}]: {bad}", file=sys.stderr, flush=True)
        return 2
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001  (rclpy's RCLError: a params file it cannot read)
        text = str(exc).split(", at /", 1)[0].replace("failed to initialize rcl: ", "")
        print(f"[FATAL] [{name}]: {text}", file=sys.stderr, flush=True)
        return 2
    stop_on_signals()
    try:
        node = node_class()
        unknown = undeclared_parameters(node, name)
        if unknown:
            node.destroy_node()
            raise ParameterError(f"{unknown[0]}: not a parameter of the {name} node (nor of the robot); "
                                 f"unknown: {', '.join(unknown)}")
    except ParameterError as exc:
        rclpy.logging.get_logger(name).fatal(f"bad parameter {exc}")
        rclpy.try_shutdown()
        return 2
    except KeyboardInterrupt:              # Ctrl-C while the node starts: one line, no traceback
        print(f"[{name}] interrupted while starting", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 130
    executor = executor_from_args(args)
    try:
        executor.add_node(node)
        spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if rclpy.ok():
            flush_publishers(node)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def params_file_problem(argv) -> str | None:
    """What is wrong with a ``--params-file`` of these arguments (missing, not YAML, not a
    mapping), in one line; None when each one reads. Checked before rclpy sees them."""
    import yaml
    for i, a in enumerate(argv):
        if a != "--params-file" or i + 1 >= len(argv):
            continue
        path = argv[i + 1]
        try:
            with open(path) as fh:
                doc = yaml.safe_load(fh)
        except OSError as exc:
            return f"--params-file {path}: {exc.strerror or exc}"
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" (line {mark.line + 1})" if mark is not None else ""
            return f"--params-file {path}: not YAML{where}: {getattr(exc, 'problem', None) or exc}"
        if not isinstance(doc, dict):
            return (f"--params-file {path}: expected a mapping of node names to ros__parameters, "
                    f"got a {type(doc).__name__}")
        mixed = _mixed_number_list(doc)
        if mixed:
            key, value = mixed
            return (f"--params-file {path}: {key} = {value}: integers and floats in one list (a ROS 2 "
                    "parameter list has one type; write 0.0 for 0)")
    return None


def _mixed_number_list(doc):
    """(dotted key, list) of the first parameter list mixing ints and floats (rcl refuses it), or None."""
    def walk(value, key):
        if isinstance(value, dict):
            for k, v in value.items():
                found = walk(v, f"{key}.{k}" if key else str(k))
                if found:
                    return found
        elif isinstance(value, list):
            kinds = {type(v) for v in value if isinstance(v, (int, float)) and not isinstance(v, bool)}
            if kinds == {int, float}:
                return key, value
        return None
    for body in doc.values():
        if isinstance(body, dict) and isinstance(body.get("ros__parameters"), dict):
            found = walk(body["ros__parameters"], "")
            if found:
                return found
    return None


# Sections every node reads (the robot description, the graph's rate); a node also owns its own
# (the one named after it, and the plant the ``sensor`` section of its joint sensors).
SHARED_SECTIONS = ("robot", "control", "limits", "graph")
OWN_SECTIONS = {"plant": ("plant", "sensor")}


def undeclared_parameters(node, own_section: str) -> list[str]:
    """Parameters given to ``node`` (params file, -p) in a shared section or its own section
    that it does not declare: misspelt or unknown keys, which would otherwise be ignored.
    Other nodes' sections are theirs to check (one params file feeds every node)."""
    sections = SHARED_SECTIONS + OWN_SECTIONS.get(own_section, (own_section,))
    return sorted(k for k in node._parameter_overrides
                  if k.split(".", 1)[0] in sections and not node.has_parameter(k))


def set_realtime_priority(prio: int, logger) -> bool:
    """SCHED_FIFO priority ``prio`` for every thread of this process (later ones inherit it);
    False (with a warning on ``logger``) where the system does not permit it."""
    import os
    try:
        for tid in os.listdir("/proc/self/task"):
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(prio))
    except (OSError, AttributeError) as exc:
        logger.warn(f"plant.realtime_priority = {prio}: not permitted here ({exc}); normal scheduling")
        return False
    logger.info(f"realtime scheduling: SCHED_FIFO priority {prio}")
    return True


def executor_from_args(args=None):
    """The executor named by ``--executor events|single`` among a node's non-ROS arguments."""
    import argparse
    import sys

    from rclpy.utilities import remove_ros_args
    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--executor", choices=EXECUTORS, default=EXECUTORS[0])
    ns, _ = ap.parse_known_args(remove_ros_args(args if args is not None else sys.argv)[1:])
    return make_executor(ns.executor)
