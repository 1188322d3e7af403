#!/usr/bin/env python3
"""Recording benchmark: does the recorder keep up with a 1 kHz graph, how fast is replay?

1. **Recorder at 1 kHz** (synthetic): a publisher process plays the graph's topics at the
   rates of a realtime 1 kHz run -- joint_states, reference and effort_command at 1 kHz,
   end_effector, constraint_forces and /clock at 100 Hz (the plant's ``publish_every`` 10),
   plant/status, shaper/status and /diagnostics at 1 Hz -- for ``--duration`` s, after a
   warm-up that ends when the recorder's bag shows every topic (DDS discovery). The recorder
   (``python -m bringup_scripts.commands.record``, a separate process, EventsExecutor) must
   hold every message of the counted phase: messages lost = sent - recorded. Its CPU share
   = (utime + stime) / wall over the counted phase, from /proc/<pid>/stat (100 % = one core).
2. **Recorder on the real graph** (skip with ``--no-graph``): ``pkm up --mode realtime``
   for ``--duration`` s, once recording plant/status alone (baseline) and once with
   ``--record DIR`` (every topic; three node processes plus the recorder child): messages
   per second recorded, the recorder's CPU share, and the plant's own steps and missed
   periods per second (from plant/status) -- what recording everything costs the graph.
3. **Replay at maximum rate**: a 60 s recording with the same topic mix (built with
   BagWriter, 198 k messages) replayed with ``--rate max``, once with nobody subscribed and
   once into a recorder (messages lost on the way); then its last 10 s at rate 1 into a
   recorder (lost, and how late the publish calls were).
4. **Offline**: ``record_run`` of a 6 s shaped run (messages written per second) and
   ``pkm report`` of it.

    python bench/bench_recording.py [--duration 30] [--no-graph] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
TICK = os.sysconf("SC_CLK_TCK")

PUBLISHER = textwrap.dedent(
    """
    import json, os, sys, time
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from geometry_msgs.msg import PointStamped, Vector3Stamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from pkm_msgs_py import convert as cv, topics as tp

    seconds, out, ns, go = float(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("synthetic_graph", namespace=ns)
    fast = {t: node.create_publisher(JointState, t, tp.STREAM_QOS) for t in ("joint_states", "reference",
                                                                             "effort_command")}
    ee = node.create_publisher(PointStamped, "end_effector", tp.STREAM_QOS)
    lam = node.create_publisher(Vector3Stamped, "constraint_forces", tp.STREAM_QOS)
    clock = node.create_publisher(Clock, "/clock", tp.STREAM_QOS)
    status = {t: node.create_publisher(DiagnosticStatus, t, tp.TOPICS[t][1]) for t in ("plant/status",
                                                                                         "shaper/status")}
    diag = node.create_publisher(DiagnosticArray, "/diagnostics", tp.EVENTS_QOS)
    names = [ns + "/" + t for t in ("joint_states", "reference", "effort_command", "end_effector",
                                    "constraint_forces", "plant/status", "shaper/status")]
    names += ["/clock", "/diagnostics"]
    sent = dict.fromkeys(names, 0)
    x = [0.1, 2.3, 2.7, -0.2, 0.0, 0.0, 0.0, 0.0]

    def publish(k, count):
        st = cv.step_stamp(k, 0.001)
        fast["joint_states"].publish(cv.joint_state_msg(st, x, [0.5, 0.0, -0.5, 0.0]))
        fast["reference"].publish(cv.reference_msg(st, [0.1, 2.7], [0.0, 0.0]))
        fast["effort_command"].publish(cv.effort_msg(st, [0.5, -0.5]))
        if count:
            for t in ("joint_states", "reference", "effort_command"):
                sent[ns + "/" + t] += 1
        if k % 10 == 0:
            ee.publish(cv.point_msg(st, [0.6, 1.15]))
            lam.publish(cv.vector_msg(st, [0.01, -0.02]))
            clock.publish(Clock(clock=st))
            if count:
                for t in (ns + "/end_effector", ns + "/constraint_forces", "/clock"):
                    sent[t] += 1
        if k % 1000 == 0:
            for t, p in status.items():
                s = cv.status_msg(ns + "/" + t, cv.OK, "running", {"step": k, "rtf": 1.0})
                p.publish(s)
                diag.publish(DiagnosticArray(header=cv.header(st, ""), status=[s]))
                if count:
                    sent[ns + "/" + t] += 1
                    sent["/diagnostics"] += 1

    k, t0 = 0, time.monotonic()
    while not os.path.exists(go):               # warm-up (not counted) until the bench says go
        publish(k, False)
        k += 1
        time.sleep(0.001)
        if time.monotonic() - t0 > 60:
            sys.exit("no go")
    k0, t0 = k, time.monotonic()
    late = 0
    while k - k0 < int(seconds * 1000):
        publish(k, True)
        k += 1
        pause = t0 + (k - k0) / 1000.0 - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        elif pause < -0.002:
            late += 1
    wall = time.monotonic() - t0
    with open(out + ".tmp", "w") as fh:
        json.dump({"sent": sent, "wall_s": wall, "late_periods": late, "first_k": k0}, fh)
    os.replace(out + ".tmp", out)
    time.sleep(30)
    """
)


def env_for(domain: int) -> dict:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    return env


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK  # utime, stime


def metadata_counts(bag: Path) -> dict:
    import yaml

    try:
        info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    except (OSError, TypeError, KeyError, yaml.YAMLError):
        return {}
    return {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}


def wait_until(cond, timeout: float, what: str):
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(0.05)


def stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 20.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    return proc.returncode


BLASTER = textwrap.dedent(
    """
    import json, os, sys, time
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    from pkm_msgs_py import convert as cv, topics as tp

    steps, rate, out, ns = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3], sys.argv[4]
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("blaster", namespace=ns)
    topics = ("joint_states", "reference", "effort_command")
    pubs = [node.create_publisher(JointState, t, tp.STREAM_QOS) for t in topics]
    end = time.monotonic() + 60
    while any(p.get_subscription_count() < 1 for p in pubs) and time.monotonic() < end:
        time.sleep(0.05)
    time.sleep(1.0)                        # the subscriber's side of discovery
    x = [0.1, 2.3, 2.7, -0.2, 0.0, 0.0, 0.0, 0.0]
    t0 = time.monotonic()
    for k in range(steps):
        m = cv.joint_state_msg(cv.step_stamp(k, 0.001), x, [0.5, 0.0, -0.5, 0.0])
        for p in pubs:
            p.publish(m)
        pause = t0 + (k + 1) / rate - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    wall = time.monotonic() - t0
    with open(out + ".tmp", "w") as fh:
        json.dump({"sent": 3 * steps, "wall_s": wall}, fh)
    os.replace(out + ".tmp", out)
    time.sleep(30)
    """
)


def bench_throughput(tmp: Path, rate: float, seconds: float, domain: int) -> dict:
    """The recorder (a separate process) against a publisher of joint_states, reference and
    effort_command at ``rate`` steps/s each (3 x rate msg/s) for ``seconds``: what it recorded,
    what it lost (sent - recorded) and what it reports lost (custom_data pkm.losses)."""
    import yaml

    n = len(list(tmp.glob("throughput_*")))
    ns, bag, out = "/pkm", tmp / f"throughput_{n}_{rate:g}", tmp / f"blast_{n}_{rate:g}.json"
    env = env_for(domain)
    argv = [PY, "-m", "bringup_scripts.commands.record", str(bag), "--namespace", ns, "--quiet"]
    rec = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, text=True)
    steps = int(rate * seconds)
    pub = None
    try:
        rec.stdout.readline()
        c0 = cpu_seconds(rec.pid)
        pub = subprocess.Popen([PY, "-c", BLASTER, str(steps), str(rate), str(out), ns], env=env)
        wait_until(out.exists, seconds * 3 + 90, "the publisher")
        try:  # the recorder's metadata.yaml is rewritten every second
            wait_until(lambda: sum(metadata_counts(bag).values()) >= 3 * steps, 5.0, "the last messages")
        except RuntimeError:
            pass
        c1 = cpu_seconds(rec.pid)
        rc = stop(rec)
    finally:
        if pub is not None:
            stop(pub, signal.SIGKILL)
        if rec.poll() is None:
            stop(rec)
    doc = json.loads(out.read_text())
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    recorded = sum(counts.get(f"{ns}/{t}", 0) for t in ("joint_states", "reference", "effort_command"))
    losses = json.loads(info["custom_data"].get("pkm.losses", "{}"))
    return {
        "target_msg_per_s": 3 * rate,
        "sent": doc["sent"],
        "sent_per_s": doc["sent"] / doc["wall_s"],
        "recorded": recorded,
        "recorded_per_s": recorded / doc["wall_s"],
        "lost": doc["sent"] - recorded,
        "reported_missing_steps": losses.get("missing_steps_total"),
        "reported_gaps": losses.get("gaps"),
        "recorder_cpu_pct": 100 * (c1 - c0) / doc["wall_s"],
        "recorder_exit": rc,
        "load_1min": os.getloadavg()[0],
    }


def bench_synthetic(tmp: Path, seconds: float, domain: int) -> dict:
    from bringup_scripts.recording import BagReader

    ns, bag, out, go = "/pkm", tmp / "synthetic", tmp / "sent.json", tmp / "go"
    env = env_for(domain)
    rec = subprocess.Popen(
        [PY, "-m", "bringup_scripts.commands.record", str(bag), "--namespace", ns, "--quiet"],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    pub = subprocess.Popen([PY, "-c", PUBLISHER, str(seconds), str(out), ns, str(go)], env=env)
    try:
        streams = [
            f"{ns}/{t}"
            for t in ("joint_states", "reference", "effort_command", "end_effector", "constraint_forces")
        ] + ["/clock"]
        wait_until(lambda: all(metadata_counts(bag).get(t, 0) > 0 for t in streams), 60, "warm-up")
        c0, w0 = cpu_seconds(rec.pid), time.monotonic()
        p0 = cpu_seconds(pub.pid)
        go.touch()
        wait_until(out.exists, seconds + 60, "the publisher")
        c1, w1 = cpu_seconds(rec.pid), time.monotonic()
        p1 = cpu_seconds(pub.pid)
        time.sleep(1.0)
        rc = stop(rec)
    finally:
        stop(pub, signal.SIGKILL)
        if rec.poll() is None:
            stop(rec)
    doc = json.loads(out.read_text())
    sent = doc["sent"]
    reader = BagReader(bag)
    first_k = doc["first_k"]
    recorded: dict[str, int] = {}
    for topic, _, _, msg in reader.messages(list(sent)):
        stamp = getattr(msg, "header", None)
        ns_t = (
            (msg.clock.sec * 10**9 + msg.clock.nanosec)
            if topic == "/clock"
            else (stamp.stamp.sec * 10**9 + stamp.stamp.nanosec if stamp is not None else None)
        )
        if topic.endswith("/status"):
            counted = any(kv.key == "step" and int(kv.value) >= first_k for kv in msg.values)
        elif topic == "/diagnostics":
            counted = any(
                kv.key == "step" and int(kv.value) >= first_k for s in msg.status for kv in s.values
            )
        else:
            counted = ns_t is not None and ns_t >= first_k * 1_000_000
        recorded[topic] = recorded.get(topic, 0) + int(counted)
    lost = {t: sent[t] - recorded.get(t, 0) for t in sent}
    total = sum(sent.values())
    return {
        "seconds": seconds,
        "sent": total,
        "sent_per_s": total / doc["wall_s"],
        "lost": sum(lost.values()),
        "lost_per_topic": lost,
        "recorder_exit": rc,
        "recorder_cpu_pct": 100 * (c1 - c0) / (w1 - w0),
        "publisher_cpu_pct": 100 * (p1 - p0) / (w1 - w0),
        "publisher_late_periods": doc["late_periods"],
        "bag_bytes": sum(f.stat().st_size for f in bag.iterdir()),
    }


def _find_recorder(bag: Path) -> int | None:
    """pid of the recorder process writing ``bag`` (the child ``pkm up --record`` starts)."""
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"bringup_scripts.commands.record" in cmd and str(bag).encode() in cmd:
                return int(d.name)
    return None


def bench_graph(tmp: Path, seconds: float, domain: int, record_all: bool) -> dict:
    """``pkm up --mode realtime`` for ``seconds``: with ``--record`` (every topic) or with a
    recorder of plant/status alone (the baseline: what the graph does without the load of
    recording everything). The plant's missed periods come from its plant/status (1 Hz)."""
    from bringup_scripts.recording import BagReader

    bag = tmp / ("graph_all" if record_all else "graph_status")
    env = env_for(domain)
    argv = [PY, "-c", "import sys; from bringup_scripts.cli import main; sys.exit(main())", "up",
            "--mode", "realtime", "--quiet", "--namespace", "/pkm"]  # fmt: skip
    side = None
    if record_all:
        argv += ["--record", str(bag)]
    else:
        side = subprocess.Popen(
            [PY, "-m", "bringup_scripts.commands.record", str(bag), "--topics", "plant/status", "--quiet"],
            env=env, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        side.stdout.readline()
    up = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          start_new_session=True)  # fmt: skip
    try:
        if record_all:
            wait_until(lambda: _find_recorder(bag) is not None, 60, "the recorder child")
        rec_pid = _find_recorder(bag)
        wait_until(lambda: metadata_counts(bag).get("/pkm/plant/status", 0) > 0, 60, "plant/status")
        time.sleep(1.0)
        n0, c0, w0 = sum(metadata_counts(bag).values()), cpu_seconds(rec_pid), time.monotonic()
        time.sleep(seconds)
        n1, c1, w1 = sum(metadata_counts(bag).values()), cpu_seconds(rec_pid), time.monotonic()
    finally:
        rc = stop(up, timeout=30)
        if side is not None:
            stop(side)
    log = up.stdout.read() if up.stdout else ""
    reader = BagReader(bag)
    steps, status = [], []
    topics = [t for t in ("/pkm/joint_states", "/pkm/plant/status") if t in reader.topics]
    for topic, _, log_ns, msg in reader.messages(topics):
        if topic.endswith("joint_states"):
            steps.append(round((msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec) / 1e6))
        else:
            values = {kv.key: kv.value for kv in msg.values}
            if "missed_periods" in values and "step" in values:
                status.append((log_ns, int(values["missed_periods"]), int(values["step"])))
    status = status[2:]  # skip the start-up seconds
    missed = steps_done = None
    if len(status) >= 2:
        (ta, ma, ka), (tb, mb, kb) = status[0], status[-1]
        missed, steps_done = (mb - ma) / ((tb - ta) / 1e9), (kb - ka) / ((tb - ta) / 1e9)
    gaps = sum(1 for a, b in zip(steps, steps[1:]) if b - a > 1)
    return {
        "recording": "every topic (pkm up --record)" if record_all else "plant/status only",
        "seconds": w1 - w0,
        "recorded_per_s": (n1 - n0) / (w1 - w0),
        "recorder_cpu_pct": 100 * (c1 - c0) / (w1 - w0),
        "joint_states": len(steps),
        "joint_state_steps_skipped": gaps,
        "plant_missed_periods_per_s": missed,
        "plant_steps_per_s": steps_done,
        "counts": {t: i.count for t, i in reader.topics.items()},
        "pkm_up_exit": rc,
        "log_tail": log.strip().splitlines()[-3:],
    }


def make_long_bag(path: Path, seconds: float) -> int:
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    from rclpy.serialization import serialize_message

    from bringup_scripts.recording import BagWriter
    from bringup_scripts.recording.msgdefs import exact_cdr
    from pkm_msgs_py import convert as cv
    from pkm_msgs_py import topics as tp

    x = [0.1, 2.3, 2.7, -0.2, 0.0, 0.0, 0.0, 0.0]
    n = 0
    with BagWriter(path) as w:
        types = {
            "joint_states": "sensor_msgs/msg/JointState",
            "reference": "sensor_msgs/msg/JointState",
            "effort_command": "sensor_msgs/msg/JointState",
            "end_effector": "geometry_msgs/msg/PointStamped",
            "constraint_forces": "geometry_msgs/msg/Vector3Stamped",
            "/clock": "rosgraph_msgs/msg/Clock",
            "shaper/status": "diagnostic_msgs/msg/DiagnosticStatus",
            "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
        }
        name = {t: t if t.startswith("/") else f"/pkm/{t}" for t in types}
        for t, ty in types.items():
            w.add_topic(name[t], ty, tp.TOPICS[t][1])
        for k in range(int(seconds * 1000)):
            st = cv.step_stamp(k, 0.001)
            log = k * 1_000_000
            msgs = [
                ("joint_states", cv.joint_state_msg(st, x, [0.5, 0, -0.5, 0])),
                ("reference", cv.reference_msg(st, [0.1, 2.7], [0, 0])),
                ("effort_command", cv.effort_msg(st, [1, 2])),
            ]
            if k % 10 == 0:
                msgs += [
                    ("end_effector", cv.point_msg(st, [0.6, 1.15])),
                    ("constraint_forces", cv.vector_msg(st, [0, 0])),
                    ("/clock", Clock(clock=st)),
                ]
            if k % 1000 == 0:
                s = cv.status_msg("/pkm/shaper", cv.OK, "zv", {"step": k})
                msgs += [
                    ("shaper/status", s),
                    ("/diagnostics", DiagnosticArray(header=cv.header(st, ""), status=[s])),
                ]
            for t, m in msgs:
                w.write(name[t], exact_cdr(types[t], bytes(serialize_message(m))), log)
                n += 1
    return n


def bench_replay(tmp: Path, seconds: float, domain: int) -> dict:
    bag = tmp / "long"
    t0 = time.perf_counter()
    n = make_long_bag(bag, seconds)
    build = time.perf_counter() - t0
    env = env_for(domain)
    out = {
        "recording_s": seconds,
        "messages": n,
        "bag_bytes": sum(f.stat().st_size for f in bag.iterdir()),
        "build_s": build,
    }
    p = subprocess.run(
        [PY, "-m", "bringup_scripts.commands.replay", str(bag), "--rate", "max", "--wait", "0", "--json"],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    doc = json.loads(p.stdout.strip().splitlines()[-1])
    out["no_subscriber"] = {
        "messages_per_s": doc["messages_per_s"],
        "wall_s": doc["wall_s"],
        "total": doc["total"],
    }
    for key, rate, start in (
        ("into_recorder", "max", 0.0),
        ("into_recorder_rate1_last10s", "1", seconds - 10),
    ):
        rec_bag = tmp / key
        rec = subprocess.Popen(
            [PY, "-m", "bringup_scripts.commands.record", str(rec_bag), "--quiet"],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            rec.stdout.readline()
            p = subprocess.run(
                [
                    PY,
                    "-m",
                    "bringup_scripts.commands.replay",
                    str(bag),
                    "--rate",
                    rate,
                    "--wait",
                    "10",
                    "--start",
                    str(max(start, 0.0)),
                    "--json",
                ],
                env=env,
                capture_output=True,
                text=True,
                timeout=600,
            )
            doc = json.loads(p.stdout.strip().splitlines()[-1])
            time.sleep(2.0)
        finally:
            stop(rec)
        recorded = metadata_counts(rec_bag)
        got = sum(recorded.values())
        lost_per_topic = {
            t: n - recorded.get(t, 0) for t, n in doc["published"].items() if n != recorded.get(t, 0)
        }
        out[key] = {
            "messages_per_s": doc["messages_per_s"],
            "wall_s": doc["wall_s"],
            "total": doc["total"],
            "recorded": got,
            "lost": doc["total"] - got,
            "lost_per_topic": lost_per_topic,
            "lateness_us": doc["lateness_us"],
        }
    return out


def bench_offline(tmp: Path) -> dict:
    from bringup_scripts.reports.recording_report import write_report
    from bringup_scripts.simulation.move import simulate_move
    from bringup_scripts.recording import BagReader
    from bringup_scripts.simulation.offline_recording import record_run
    from bringup_scripts.simulation.runner import Scenario
    from pkm_msgs_py.robot import load_preset
    from pkm_shaper.planning import ShaperConfig

    o = simulate_move(
        load_preset(), Scenario((0.6, 1.15), (0.7, 1.15), 6.0), ShaperConfig("zv", "all", "mean")
    )
    t0 = time.perf_counter()
    record_run(o, tmp / "offline")
    t_rec = time.perf_counter() - t0
    n = BagReader(tmp / "offline").message_count
    t0 = time.perf_counter()
    write_report(tmp / "offline", tmp / "offline_report")
    t_rep = time.perf_counter() - t0
    return {"messages": n, "record_s": t_rec, "messages_per_s": n / t_rec, "report_s": t_rep}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds of 1 kHz recording (default 30)")
    ap.add_argument("--replay-seconds", type=float, default=60.0, help="length of the replayed recording")
    ap.add_argument("--no-graph", action="store_true", help="skip the realtime graph run")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    ap.add_argument("--throughput-rates", type=float, nargs="*", default=[7000.0], metavar="STEPS_PER_S",
                    help="recorder throughput cases: steps/s of each of 3 stream topics (default 7000)")
    ap.add_argument("--throughput-seconds", type=float, default=10.0, help="length of each throughput case")
    ap.add_argument("--throughput-only", action="store_true", help="run only the throughput cases")
    args = ap.parse_args(argv)
    base = 60 + os.getpid() % 30
    tmp = Path(tempfile.mkdtemp(prefix="bench_recording_"))
    doc = {
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "platform": platform.platform(),
            "load_1min_at_start": os.getloadavg()[0],
        }
    }
    try:
        for rate in args.throughput_rates:
            print(f"recorder throughput: 3 stream topics at {rate:g} steps/s each, "
                  f"{args.throughput_seconds:g} s ...", flush=True)  # fmt: skip
            t = bench_throughput(tmp, rate, args.throughput_seconds, base + 3)
            doc.setdefault("throughput", []).append(t)
            print(f"  sent {t['sent']} ({t['sent_per_s']:.0f} msg/s), recorded {t['recorded']} "
                  f"({t['recorded_per_s']:.0f} msg/s), lost {t['lost']} (the recorder reports "
                  f"{t['reported_missing_steps']} missing steps, longest gap "
                  f"{max((g['longest'] for g in (t['reported_gaps'] or {}).values()), default=0)}); "
                  f"recorder CPU {t['recorder_cpu_pct']:.0f} %, load {t['load_1min']:.2f}",
                  flush=True)  # fmt: skip
        if args.throughput_only:
            return 0
        print(f"recorder vs a synthetic 1 kHz graph, {args.duration:g} s ...", flush=True)
        doc["synthetic"] = s = bench_synthetic(tmp, args.duration, base)
        print(
            f"  sent {s['sent']} messages ({s['sent_per_s']:.0f}/s), lost {s['lost']}, recorder CPU "
            f"{s['recorder_cpu_pct']:.1f} % of a core (publisher {s['publisher_cpu_pct']:.1f} %), "
            f"bag {s['bag_bytes'] / 1e6:.1f} MB",
            flush=True,
        )
        if not args.no_graph:
            for record_all in (False, True):
                what = "every topic" if record_all else "plant/status only"
                print(f"realtime graph (pkm up --mode realtime), recording {what}, {args.duration:g} s ...",
                      flush=True)  # fmt: skip
                g = bench_graph(tmp, args.duration, base + 1 + record_all, record_all)
                doc["graph_all" if record_all else "graph_baseline"] = g
                print(f"  recorded {g['recorded_per_s']:.0f} messages/s, recorder CPU "
                      f"{g['recorder_cpu_pct']:.1f} %; plant {g['plant_steps_per_s'] or 0:.0f} steps/s, "
                      f"missed {g['plant_missed_periods_per_s'] or 0:.0f} periods/s", flush=True)  # fmt: skip
        print(f"replay of a {args.replay_seconds:g} s recording at maximum rate ...", flush=True)
        doc["replay"] = r = bench_replay(tmp, args.replay_seconds, base + 2)
        one = r["into_recorder_rate1_last10s"]
        print(
            f"  {r['messages']} messages: {r['no_subscriber']['messages_per_s']:.0f} msg/s with no "
            f"subscriber ({r['no_subscriber']['wall_s']:.1f} s), {r['into_recorder']['messages_per_s']:.0f} "
            "msg/s into a "
            f"recorder ({r['into_recorder']['lost']} lost); the last 10 s at rate 1 into a recorder: "
            f"{one['total']} messages, {one['lost']} lost {one['lost_per_topic'] or ''}, publish lateness "
            "median "
            f"{one['lateness_us']['median']:.0f} us, p95 {one['lateness_us']['p95']:.0f} us",
            flush=True,
        )
        print("offline record_run + report of a 6 s run ...", flush=True)
        doc["offline"] = o = bench_offline(tmp)
        print(
            f"  {o['messages']} messages written in {o['record_s']:.2f} s ({o['messages_per_s']:.0f}/s), "
            f"report with plots {o['report_s']:.2f} s",
            flush=True,
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
