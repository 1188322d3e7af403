"""``pkm replay`` against a subscriber in this process that measures arrival times.

A recording with irregular intervals (1-15 ms, 400 messages) is replayed by a child
process at rate 1 and rate 5; the probe's arrival times must reproduce the recorded
intervals (divided by the rate): median and 95th percentile of the interval error below
1 ms and 5 ms (measured on this 2-core machine: median 0.1-0.2 ms, p95 0.3-0.7 ms when it is
idle, p95 up to 3 ms while other test runs share it; see docs/recording.md), the whole
playback proportional to 1/rate. ``--goals-only`` must
re-send exactly the recorded goals with their relative timing, ``--clock`` publish /clock
from the log times, ``--namespace`` move the topics.
"""

from __future__ import annotations

import itertools
import json
import os
import random
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from rosutil import RUN_TOKEN, Probe, Proc, new_domain, ros_env, wait_for
from sensor_msgs.msg import JointState

from bringup_scripts.recording import BagWriter
from pkm_msgs_py import convert as cv
from pkm_msgs_py import topics as tp

pytestmark = pytest.mark.ros
# The probe's own queue: deep enough that a probe thread held up by this busy 2-core machine
# (other test runs, benchmarks) loses nothing; the replayer offers the recorded QoS (depth 100).
DEEP = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
REPLAY = [sys.executable, "-m", "bringup_scripts.commands.replay"]
T_FIRST = 5_000_000_000
_namespaces = itertools.count()
N = 400


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> tuple[Path, list[int]]:
    """N joint states at irregular intervals, three goals, and a recorded /clock."""
    d = tmp_path_factory.mktemp("replay") / "irregular"
    rng = random.Random(7)
    t, logs = T_FIRST, []
    with BagWriter(d, custom_data={"pkm.namespace": '"/pkm"'}) as w:
        w.add_topic("/pkm/joint_states", "sensor_msgs/msg/JointState", tp.STREAM_QOS)
        w.add_topic("/pkm/goal", "geometry_msgs/msg/PointStamped", tp.EVENTS_QOS)
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock", tp.CLOCK_QOS)
        for k in range(N):
            logs.append(t)
            w.write("/pkm/joint_states", cv.joint_state_msg(cv.ns_stamp(t), [k] * 8, [0] * 4), t)
            if k in (50, 120, 300):
                w.write("/pkm/goal", cv.point_msg(cv.ns_stamp(t), (0.6 + k * 1e-4, 1.15)), t)
            if k % 20 == 0:
                w.write("/clock", Clock(clock=cv.ns_stamp(t)), t)
            t += rng.randint(1_000_000, 15_000_000)
    return d, logs


def _replay(tmp: Path, domain: int, *args: str) -> Proc:
    return Proc(
        "replay", REPLAY + [*map(str, args)], ros_env(domain), tmp / f"replay{len(list(tmp.iterdir()))}.log"
    )


def _unique_namespace() -> str:
    """A namespace no other test run uses, so that traffic of a run sharing the domain never mixes in."""
    return f"/replay_{os.getpid()}_{RUN_TOKEN}_{next(_namespaces)}"


def _matched(probe: Probe, n: int = 1) -> None:
    """Wait until the probe's subscriptions have matched the replayer's publishers (the subscriber's
    side of discovery; it can finish seconds after the publisher's on a loaded machine)."""
    subs = list(probe.node.subscriptions)
    wait_for(lambda: all(s.get_publisher_count() >= n for s in subs), 30, what="the replayer's publishers")


def _run(tmp_path, bag_dir, topic, msg_type, qos, expected, *args):
    domain, ns = new_domain(), _unique_namespace()
    with Probe(domain, namespace=ns) as probe:
        got = probe.record(topic, msg_type, qos)
        proc = _replay(tmp_path, domain, bag_dir, *args, "--namespace", ns, "--start-paused", "--wait", 30)
        try:
            _matched(probe)
            wait_for(lambda: "paused" in proc.log(), 30, what="the replayer to pause")
            proc.send(signal.SIGUSR1)
            try:
                wait_for(lambda: len(got) >= expected, 30, what=f"{expected} messages on {topic}")
            except AssertionError:
                seen = [int(m.position[0]) for _, m in got] if msg_type is JointState else []
                missing = sorted(set(range(expected)) - set(seen))
                raise AssertionError(
                    f"{len(got)} of {expected} messages on {topic}; missing {missing[:30]} "
                    f"(replay: {proc.log().strip()})"
                ) from None
            assert proc.wait(20) == 0, proc.log()
        finally:
            if proc.alive():
                proc.stop()
        return list(got), proc.log()


@pytest.mark.parametrize("rate", [1.0, pytest.param(5.0, marks=pytest.mark.slow)])
def test_replay_reproduces_the_recorded_intervals(tmp_path, bag, rate):
    bag_dir, logs = bag
    got, log = _run(
        tmp_path, bag_dir, "joint_states", JointState, DEEP, N, "--rate", rate, "--topics", "joint_states"
    )
    assert [int(m.position[0]) for _, m in got] == list(range(N))
    arrival = np.array([t for t, _ in got])
    recorded = (np.array(logs) - logs[0]) / 1e9 / rate
    err = np.abs(np.diff(arrival) - np.diff(recorded)) * 1e3  # ms
    median, p95 = float(np.median(err)), float(np.percentile(err, 95))
    print(
        f"rate {rate:g}: interval error median {median:.3f} ms, p95 {p95:.3f} ms, max {err.max():.3f} ms; "
        f"{log.strip().splitlines()[-1]}"
    )
    assert median < 1.0 and p95 < 5.0
    span = arrival[-1] - arrival[0]
    # proportional to 1 / rate; at 5x the whole replay lasts 0.6 s, so a few late wake-ups on a
    # loaded 2-core machine (a CI run once saw +11 %) stretch it: 15 % bound
    assert span == pytest.approx(recorded[-1], rel=0.15, abs=0.005)


def test_goals_only_resends_the_goals_with_their_timing(tmp_path, bag):
    """No pause here: the replayer's own first-goal handshake (answer on goal/status) must do."""
    from diagnostic_msgs.msg import DiagnosticStatus

    bag_dir, logs = bag
    domain, ns = new_domain(), _unique_namespace()
    with Probe(domain, namespace=ns) as probe:
        status = probe.publisher("goal/status", DiagnosticStatus, tp.EVENTS_QOS)
        got = []

        def shaper(msg):  # answers every goal, as the shaper node does
            got.append((time.monotonic(), msg))
            status.publish(
                cv.status_msg(
                    "goal",
                    cv.OK,
                    "accepted",
                    {"state": "accepted", "goal_stamp_ns": cv.stamp_ns(msg.header.stamp)},
                )
            )

        probe.node.create_subscription(PointStamped, f"{ns}/goal", shaper, tp.EVENTS_QOS)
        proc = _replay(tmp_path, domain, bag_dir, "--goals-only", "--namespace", ns, "--json")
        try:
            wait_for(lambda: len(got) >= 3, 60, what="three goals")
            assert proc.wait(20) == 0, proc.log()
        finally:
            if proc.alive():
                proc.stop()
    doc = json.loads(proc.log().strip().splitlines()[-1])
    assert doc["published"] == {f"{ns}/goal": 3} and doc["first_goal_tries"] >= 1
    xs = [m.point.x for _, m in got]
    assert xs == pytest.approx([0.605, 0.612, 0.63])
    sent = np.array([logs[50], logs[120], logs[300]]) / 1e9
    np.testing.assert_allclose(np.diff([t for t, _ in got]), np.diff(sent), atol=10e-3)


def test_clock_from_log_times_and_namespace(tmp_path, bag):
    bag_dir, logs = bag
    hz = 50.0
    ticks = int((logs[-1] - logs[0]) / (1e9 / hz)) + 1
    domain, ns = new_domain(), _unique_namespace()
    with Probe(domain) as probe:
        clock = probe.record("/clock", Clock, tp.CLOCK_QOS)
        js = probe.record(f"{ns}/joint_states", JointState, DEEP)
        proc = _replay(
            tmp_path,
            domain,
            bag_dir,
            "--clock",
            hz,
            "--rate",
            4,
            "--namespace",
            ns,
            "--topics",
            "joint_states",
            "/clock",
            "--wait",
            30,
            "--start-paused",
        )
        try:
            _matched(probe)
            wait_for(lambda: "paused" in proc.log(), 30, what="the replayer to pause")
            proc.send(signal.SIGUSR1)
            wait_for(lambda: len(js) >= N and not proc.alive(), 60, what=f"joint states in {ns}")
            assert proc.wait(20) == 0, proc.log()
            time.sleep(0.2)
        finally:
            if proc.alive():
                proc.stop()
    assert [int(m.position[0]) for _, m in js] == list(range(N))
    # /clock is best effort (as rclpy's time source subscribes): a tick may be dropped, none may be wrong
    values = [cv.stamp_ns(m.clock) for _, m in clock]
    expected = [logs[0] + k * 20_000_000 for k in range(ticks)]  # ticks, not the recorded /clock
    assert values == sorted(values) and set(values) <= set(expected) and len(values) >= 0.8 * ticks


def test_a_replay_into_a_running_graph_is_refused_and_the_robot_does_not_move(tmp_path):
    """An offline recording replayed into the namespace of a running lockstep graph: refused in one
    line naming the robot's topics and the graph's nodes, before anything is published (the
    robot stays where it rests, no state goes back); its goals alone (--goals-only, taken from
    the shaper's accepted answers) are sent and answered."""
    from bringup_scripts.simulation.move import simulate_move
    from bringup_scripts.simulation.offline_recording import record_run
    from bringup_scripts.simulation.runner import Scenario
    from pkm_msgs_py.robot import load_preset
    from pkm_plant.integrators import IntegratorSettings
    from rosutil import Graph, GraphProbe, answers, last_step, start_graph

    bag_dir = tmp_path / "offline"
    sc = Scenario((0.6, 1.15), (0.7, 1.15), duration=0.5, integrator=IntegratorSettings("rk4", 1e-3),
                  goal_time=0.2)
    record_run(simulate_move(load_preset(), sc, None), bag_dir, markers_rate=None)
    with Graph(tmp_path) as g:
        procs = start_graph(g)
        with GraphProbe(g) as pr:
            pr.wait_running()
            k0 = last_step(pr.states)
            proc = _replay(tmp_path, g.domain, bag_dir, "--namespace", g.ns, "--rate", "max")
            assert proc.wait(60) == 2, proc.log()
            lines = [ln for ln in proc.log().splitlines() if ln.strip()]
            assert len(lines) == 1 and lines[0].startswith(
                f"replay: error: refusing to publish {g.ns}/joint_states, {g.ns}/reference, "
                f"{g.ns}/effort_command, "), lines
            # the graph's nodes it names (discovery may not have told all three yet)
            named = lines[0].split(f"into {g.ns}, where ", 1)[1].split(" run", 1)[0].split(", ")
            assert named and set(named) <= {f"{g.ns}/{n}" for n in ("plant", "controller", "shaper")}, lines
            wait_for(lambda: last_step(pr.states) > k0 + 300, 60, what="300 steps more")
            states = list(pr.states)
            steps = [cv.step_index(m.header.stamp, 1e-3) for _, m in states]
            q = np.array([m.position for _, m in states])
            assert steps == sorted(steps), "a state went back: something published joint_states"
            np.testing.assert_allclose(q, q[:1].repeat(len(q), axis=0), atol=1e-9)   # at rest, unmoved
            # the goals alone are allowed: the recorded one comes from the accepted answer
            proc = _replay(tmp_path, g.domain, bag_dir, "--namespace", g.ns, "--goals-only", "--json")
            assert proc.wait(60) == 0, proc.log()
            doc = json.loads(proc.log().strip().splitlines()[-1])
            assert doc["published"] == {f"{g.ns}/goal": 1}
            wait_for(lambda: any(a.get("state") == "accepted" for a in answers(pr.status)), 30,
                     what="the shaper to accept the replayed goal")
        shaper_log = procs["shaper"].log()
    assert "went back" not in shaper_log, shaper_log
    got = [a for a in answers(pr.status) if a.get("state") == "accepted"]
    point = got[0].get("goal") or [got[0].get("x"), got[0].get("y")]
    assert point == pytest.approx([0.7, 1.15])
