"""The live recorder (``pkm record``) against real publisher processes.

A synthetic publisher process plays the graph's topics (three 1 kHz streams, 100 Hz end
effector and /clock, a latched status published before anyone listens, goals, and one topic
outside the interface table); it waits until every recorder has subscribed, publishes a
known number of messages and writes what it sent to a file. Recordings are read back with
``rosbags`` (Jazzy type store) and must hold exactly what was published, in order, with
monotonic log times. Then recorders are stopped with SIGINT or SIGTERM at seeded-random
moments, 20 times, four at a time: every one must exit 0 and leave an indexed MCAP whose
metadata.yaml counts match its contents. Every process gets its own ROS domain and
localhost discovery, and is killed by pid in ``finally``.
"""

from __future__ import annotations

import itertools
import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from rosutil import RUN_TOKEN, Proc, new_domain, ros_env, wait_for

from bringup_scripts.recording import BagReader

pytestmark = pytest.mark.ros
STORE = get_typestore(Stores.ROS2_JAZZY)
RECORDER = [sys.executable, "-m", "bringup_scripts.commands.record"]
_namespaces = itertools.count()

PUBLISHER = textwrap.dedent(
    """
    import json, os, sys, time
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from geometry_msgs.msg import PointStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from diagnostic_msgs.msg import DiagnosticStatus
    from pkm_msgs_py import convert as cv, topics as tp

    n, out, ns, go = int(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("synthetic_graph", namespace=ns)
    pub = {t: node.create_publisher(JointState, t, tp.STREAM_QOS)
           for t in ("joint_states", "reference", "effort_command")}
    pub["end_effector"] = node.create_publisher(PointStamped, "end_effector", tp.STREAM_QOS)
    pub["/clock"] = node.create_publisher(Clock, "/clock", tp.CLOCK_QOS)
    pub["goal"] = node.create_publisher(PointStamped, "goal", tp.EVENTS_QOS)
    status = node.create_publisher(DiagnosticStatus, "shaper/status", tp.LATCHED_QOS)
    extra = node.create_publisher(String, "extra", 10)
    status.publish(cv.status_msg(ns + "/shaper", cv.OK, "latched before anyone listens", {"k": 1}))
    sent = {ns + "/" + t if not t.startswith("/") else t: 0 for t in pub}
    sent[ns + "/shaper/status"] = 1
    sent[ns + "/extra"] = 0
    # Warm-up until the test says go (it has seen every topic in the recorders' bags): DDS
    # discovery completes on the publisher's side first, and what is sent before the recorder's
    # side has matched is lost to it (volatile). Warm-up messages say so in their frame id.
    deadline = time.monotonic() + 60
    warm = cv.ns_stamp(999_000_000_000)
    while go and not os.path.exists(go):
        if time.monotonic() > deadline:
            sys.exit("no go from the test")
        for t in ("joint_states", "reference", "effort_command", "end_effector", "goal"):
            msg = cv.point_msg(warm, [0, 0]) if t in ("end_effector", "goal") else cv.effort_msg(warm, [0, 0])
            msg.header.frame_id = "warmup"
            pub[t].publish(msg)
        pub["/clock"].publish(Clock(clock=warm))
        extra.publish(String(data="warmup"))
        time.sleep(0.05)
    print("publishing", flush=True)
    t0, k = time.monotonic(), 0
    while n < 0 or k < n:
        st = cv.step_stamp(k, 0.001)
        pub["joint_states"].publish(cv.joint_state_msg(st, [k, 1, 2, 3, 4, 5, 6, 7], [0, 0, 0, 0]))
        pub["reference"].publish(cv.reference_msg(st, [k, -k], [0, 0]))
        pub["effort_command"].publish(cv.effort_msg(st, [k, 0.5]))
        for t in ("joint_states", "reference", "effort_command"):
            sent[ns + "/" + t] += 1
        if k % 10 == 0:
            pub["end_effector"].publish(cv.point_msg(st, [k, 1.0]))
            pub["/clock"].publish(Clock(clock=st))
            extra.publish(String(data=f"extra {k}"))
            sent[ns + "/end_effector"] += 1
            sent["/clock"] += 1
            sent[ns + "/extra"] += 1
        if k % 200 == 0:
            pub["goal"].publish(cv.point_msg(st, [0.6 + k * 1e-5, 1.15]))
            sent[ns + "/goal"] += 1
        k += 1
        pause = t0 + k / 1000.0 - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    with open(out + ".tmp", "w") as fh:
        json.dump(sent, fh)
    os.replace(out + ".tmp", out)
    while True:
        time.sleep(1)
    """
)


def _read(bag: Path):
    """(topic -> type, topic -> [(log_ns, publish_ns?, message)], metadata counts) via rosbags."""
    out: dict[str, list] = {}
    with Reader(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, log_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((log_ns, STORE.deserialize_cdr(raw, conn.msgtype)))
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    return types, out, counts, info


def _unique_namespace() -> str:
    """A namespace of this test alone: a test run sharing the ROS domain never mixes in."""
    return f"/rec_{os.getpid()}_{RUN_TOKEN}_{next(_namespaces)}"


def _spawn(name: str, argv: list[str], env: dict, tmp: Path) -> Proc:
    return Proc(name, argv, env, tmp / f"{name}.log")


def _stop(procs) -> None:
    for p in procs:
        if p is not None and p.alive():
            p.stop(signal.SIGINT, timeout=5)


def _is_warmup(topic: str, msg) -> bool:
    if topic == "/clock":
        return msg.clock.sec == 999
    if topic.endswith("/extra"):
        return msg.data == "warmup"
    header = getattr(msg, "header", None)
    return header is not None and header.frame_id == "warmup"


def _metadata_counts(bag: Path) -> dict[str, int]:
    try:
        info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    except (OSError, TypeError, KeyError, yaml.YAMLError):
        return {}
    return {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}


def _wait_until_caught_up(topics: list, *bags: Path, quiet_s: float = 2.5, timeout: float = 60.0) -> None:
    """Wait (bounded) until the recorders' checkpointed counts of ``topics`` stop growing for ``quiet_s``
    (they checkpoint metadata.yaml at least once a second): a recorder behind on a loaded
    machine is still taking the last messages in flight when the publisher is done."""
    last, since = None, time.monotonic()

    def quiet():
        nonlocal last, since
        now = [{t: c for t, c in _metadata_counts(b).items() if t in topics} for b in bags]
        if now != last:
            last, since = now, time.monotonic()
        return time.monotonic() - since >= quiet_s

    wait_for(quiet, timeout, 0.1, what="the recorders to take the last messages in flight")


def test_recorder_holds_exactly_what_was_published(tmp_path):
    env, ns = ros_env(new_domain()), _unique_namespace()
    n = 600
    counts_file, go = tmp_path / "sent.json", tmp_path / "go"
    streams = [f"{ns}/{t}" for t in ("joint_states", "reference", "effort_command", "end_effector", "goal")]
    streams.append("/clock")
    goal = f"{ns}/goal"
    procs = []
    try:
        procs.append(
            # /clock is global: recorded when asked (--clock), or with --all; the goal topic is
            # not in the default set (the shaper's answers carry the goals), --all takes it
            _spawn("rec_default", RECORDER + [str(tmp_path / "default"), "--namespace", ns, "--clock"], env,
                   tmp_path)
        )
        procs.append(
            _spawn(
                "rec_all",
                RECORDER + [str(tmp_path / "all"), "--namespace", ns, "--all", "--executor", "single"],
                env,
                tmp_path,
            )
        )
        procs.append(
            _spawn(
                "publisher",
                [sys.executable, "-c", PUBLISHER, str(n), str(counts_file), ns, str(go)],
                env,
                tmp_path,
            )
        )

        def warmed_up():
            a, b = _metadata_counts(tmp_path / "default"), _metadata_counts(tmp_path / "all")
            return (all(a.get(t, 0) > 0 for t in streams if t != goal)
                    and all(b.get(t, 0) > 0 for t in streams) and b.get(f"{ns}/extra", 0) > 0)

        wait_for(warmed_up, 60, 0.05, what="every topic in both recordings (warm-up)")
        go.touch()
        wait_for(counts_file.exists, 60, what="the publisher to finish")
        sent = json.loads(counts_file.read_text())
        _wait_until_caught_up(list(sent), tmp_path / "default", tmp_path / "all")
        for p in procs[:2]:
            p.send(signal.SIGINT)
        assert [p.wait(15) for p in procs[:2]] == [0, 0], "\n".join(p.log() for p in procs)
    finally:
        _stop(procs)
    for name, extra in (("default", False), ("all", True)):
        types, msgs, counts, info = _read(tmp_path / name)
        assert {t: counts[t] for t in msgs} == {t: len(m) for t, m in msgs.items()}  # metadata.yaml agrees
        counted = {t: [(log, m) for log, m in rows if not _is_warmup(t, m)] for t, rows in msgs.items()}
        expected = {t: c for t, c in sent.items() if extra or t not in (f"{ns}/extra", goal)}
        assert (goal in types) == extra, "the goal topic: recorded with --all, not by default"
        got = {t: len(counted.get(t, [])) for t in expected}
        missing = sorted(
            set(range(n)) - {int(m.position[0]) for _, m in counted.get(f"{ns}/joint_states", [])}
        )
        assert got == expected, (name, got, expected, "joint_states missing", missing[:20], len(missing))
        assert types[f"{ns}/joint_states"] == "sensor_msgs/msg/JointState"
        assert types[f"{ns}/shaper/status"] == "diagnostic_msgs/msg/DiagnosticStatus"
        assert (f"{ns}/extra" in types) == extra
        if extra:
            assert types[f"{ns}/extra"] == "std_msgs/msg/String"
        for topic, rows in msgs.items():
            logs = [log for log, _ in rows]
            assert logs == sorted(logs), topic
        assert [int(m.position[0]) for _, m in counted[f"{ns}/joint_states"]] == list(range(n))
        assert [list(m.position) for _, m in counted[f"{ns}/reference"]][:3] == [
            [0.0, 0.0],
            [1.0, -1.0],
            [2.0, -2.0],
        ]
        assert counted[f"{ns}/shaper/status"][0][1].message == "latched before anyone listens"
        assert json.loads(info["custom_data"]["pkm.source"]) == "live"
        reader = BagReader(tmp_path / name)
        assert not reader.truncated and reader.warning is None


def _check_bag(bag: Path) -> dict[str, int]:
    reader = BagReader(bag)
    assert not reader.truncated and reader.warning is None, reader.warning
    types, msgs, counts, info = _read(bag)
    read = {t: len(msgs.get(t, [])) for t in counts}
    assert read == counts
    assert info["message_count"] == sum(counts.values())
    return counts


@pytest.mark.slow   # make test: the writer's random-moment signals (test_bag_signals) and a clean stop here
@pytest.mark.timeout(240)
def test_sigint_and_sigterm_at_random_moments_leave_valid_bags(tmp_path):
    rng = random.Random(20240505)
    # the runs' signals and delays, drawn in run order as when they ran in batches of four
    plan = []
    for run in range(20):
        sig = rng.choice([signal.SIGINT, signal.SIGTERM])
        # even runs: from when the bag exists (the handler is installed before that):
        # subscribing, discovering; odd runs: from the ready line, while recording
        delay = rng.uniform(0.0, 0.6) if run % 2 == 0 else rng.uniform(0.3, 1.5)
        plan.append((run, sig, delay))
    env, ns = ros_env(new_domain()), _unique_namespace()
    publisher = _spawn(
        "publisher", [sys.executable, "-c", PUBLISHER, "-1", str(tmp_path / "x"), ns, ""], env, tmp_path
    )
    recorders: list[Proc] = []
    lock = threading.Lock()

    def one(run, sig, delay):
        """Recorder ``run``: started, signalled ``delay`` s after it started, its bag checked;
        (run, signal name, delay, messages)."""
        bag = tmp_path / f"bag{run:02d}"
        proc = _spawn(f"rec{run:02d}", RECORDER + [str(bag), "--quiet", "--namespace", ns], env, tmp_path)
        with lock:
            recorders.append(proc)
        if run % 2 == 0:
            started = lambda: (bag / "metadata.yaml").exists()  # noqa: E731
        else:
            started = lambda: "recording to" in proc.log()  # noqa: E731
        wait_for(lambda: started() or not proc.alive(), 30, 0.002, what=f"recorder {run} to start")
        time.sleep(delay)
        proc.send(sig)
        rc = proc.wait(20)
        assert rc == 0, f"recorder {run} ({sig.name} after {delay:.3f} s): exit {rc}\n{proc.log()}"
        counts = _check_bag(bag)
        return run, sig.name, round(delay, 3), sum(counts.values())

    try:
        # four at a time, the next one started as soon as one is done (no batch waits for its slowest)
        with ThreadPoolExecutor(max_workers=4) as pool:
            futures = [pool.submit(one, *p) for p in plan]
            results = [f.result(timeout=120) for f in futures]
    finally:
        for p in [publisher] + recorders:
            if p.alive():
                p.stop(signal.SIGKILL)
    assert len(results) == 20
    assert {r[1] for r in results} == {"SIGINT", "SIGTERM"}
    print("run, signal, delay (s), messages:", results)
    # the odd runs were stopped while recording (unless discovery took longer than the delay)
    assert sum(1 for r in results if r[0] % 2 and r[3] > 0) >= 4, results


def test_start_recorder_in_process_and_as_a_child(tmp_path):
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    from bringup_scripts.graph.recorder_process import start_recorder
    from pkm_msgs_py import convert as cv
    from pkm_msgs_py import topics as tp

    domain, ns = new_domain(), _unique_namespace()
    context = Context()
    rclpy.init(context=context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    executor = EventsExecutor(context=context)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    node = rclpy.create_node("graph", namespace=ns, context=context)
    child = None
    try:
        inproc = start_recorder(tmp_path / "inproc", namespace=ns, executor=executor, context=context)
        child = start_recorder(tmp_path / "child", namespace=ns, process=True, env=ros_env(domain))
        spinner.start()
        pub = node.create_publisher(JointState, "joint_states", tp.STREAM_QOS)
        topic = f"{ns}/joint_states"

        def warmed_up():  # see the PUBLISHER: the subscribers' side of discovery may lag
            warm = cv.joint_state_msg(cv.ns_stamp(999_000_000_000), [-1] * 8, [0] * 4)
            warm.header.frame_id = "warmup"
            pub.publish(warm)
            return (
                inproc.node.writer.message_counts.get(topic, 0) > 0
                and _metadata_counts(tmp_path / "child").get(topic, 0) > 0
            )

        wait_for(warmed_up, 30, 0.05, what="both recorders")
        for k in range(200):
            pub.publish(cv.joint_state_msg(cv.step_stamp(k, 1e-3), [k] * 8, [0] * 4))
            time.sleep(0.001)
        time.sleep(0.5)
        assert child.stop()[topic] > 200
        assert child.returncode == 0
    finally:
        stop.set()
        if spinner.is_alive():
            spinner.join(5)
        counts = inproc.stop()
        if child is not None and child.process.poll() is None:
            child.process.kill()
        node.destroy_node()
        executor.shutdown(1.0)
        context.try_shutdown()
    assert counts[f"{ns}/joint_states"] > 200 and sum(counts.values()) == counts[f"{ns}/joint_states"]
    for name in ("inproc", "child"):
        _, msgs, bag_counts, _ = _read(tmp_path / name)
        counted = [int(m.position[0]) for _, m in msgs[f"{ns}/joint_states"] if m.header.frame_id != "warmup"]
        assert counted == list(range(200))


def test_pkm_record_prints_and_stops_on_duration(tmp_path):
    env, ns = ros_env(new_domain()), _unique_namespace()
    p = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from bringup_scripts.cli import main; sys.exit(main())",
            "record",
            str(tmp_path / "bag"),
            "--duration",
            "0.5",
            "--topics",
            "joint_states",
            "--namespace",
            ns,
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("recording to ") and "(duration reached)" in p.stdout
    assert _check_bag(tmp_path / "bag") == {f"{ns}/joint_states": 0}
