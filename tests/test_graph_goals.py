"""The goal protocol against a running lockstep graph: every goal message is one goal with one
answer trail, whatever its publisher's QoS; floods, bursts, a goal where the robot rests, stop,
the predicted mode change and the way back (recover), `pkm goal` right after the graph starts.

Answers are counted exactly: by goal id, on goal/status (docs/graph.md, "Goals and answers")."""

import json
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from pkm_msgs_py import topics as tp
from pkm_msgs_py.robot import load_preset
from pkm_plant.kinematics import end_effector

sys.path.insert(0, str(Path(__file__).parent))
from rosutil import (ROOT, Graph, GraphProbe, answers, goal_msg, last_step, start_graph, step,  # noqa: E402
                     wait_for)

pytestmark = pytest.mark.ros
PKM = str(Path(sys.executable).parent / "pkm")
ROBOT = load_preset("paper")
DEFAULT_QOS = 10                                    # what rclpy's create_publisher(..., 10) gives
TRANSIENT_LOCAL = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
KEEP_ALL_TL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
TERMINAL = ("done", "failed", "cancelled", "superseded", "rejected")


def _pkm(g, *args, timeout=120):
    return subprocess.run([PKM, *args], env=g.env, capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def _trails(pr, after: int = 0) -> dict:
    """goal_id -> the states answered to it, in order (goals with an id > ``after``)."""
    out = defaultdict(list)
    for a in answers(pr.status):
        if a["goal_id"] > after:
            out[a["goal_id"]].append(a)
    return out


def _last_id(pr) -> int:
    return max((a["goal_id"] for a in answers(pr.status)), default=0)


def _e_now(pr):
    return end_effector(ROBOT, np.array(pr.states[-1][1].position))


def _at_rest(pr, hold_steps: int = 200):
    """Wait until the robot has been still (every joint rate < 1e-3 rad/s) for ``hold_steps``
    steps: a goal ends ``done`` in its band, with the residual vibration still dying out."""
    still_since = [None]

    def still():
        if not pr.states:
            return False
        k, m = last_step(pr.states), pr.states[-1][1]
        if np.abs(np.array(m.velocity)).max() >= 1e-3:
            still_since[0] = None
            return False
        still_since[0] = k if still_since[0] is None else still_since[0]
        return k - still_since[0] >= hold_steps
    wait_for(still, 120, what="the robot at rest")


def _settled(pr, trail_of_last):
    wait_for(lambda: any(a["state"] in TERMINAL for a in trail_of_last()), 120, what="the last goal to end")


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    with Graph(tmp_path_factory.mktemp("goals")) as g, GraphProbe(g) as pr:
        start_graph(g)
        pr.wait_running()
        yield g, pr


@pytest.mark.parametrize("qos", [DEFAULT_QOS, TRANSIENT_LOCAL], ids=["default_qos", "transient_local"])
def test_a_b_a_with_zero_stamps_three_answers_three_moves_no_qos_warning(graph, qos):
    g, pr = graph
    pub = pr.publisher(tp.GOAL, PointStamped, qos)
    pr.wait_matched(pub)
    before = _last_id(pr)
    a, b = (0.7, 0.65) if abs(_e_now(pr)[0] - 0.65) < 0.01 else (0.65, 0.7)   # A away from where E is
    for x in (a, b, a):                               # A, B, A: the same message content twice
        n = _last_id(pr)
        pub.publish(goal_msg(x, 1.15, stamp_ns=0))   # `ros2 topic pub` leaves the stamp at zero
        wait_for(lambda: any(a["state"] in TERMINAL for t in _trails(pr, n).values() for a in t), 60,
                 what=f"goal ({x}, 1.15) to end")
    trails = _trails(pr, before)
    assert len(trails) == 3, {k: [a["state"] for a in v] for k, v in trails.items()}
    for gid, trail in trails.items():
        states = [a["state"] for a in trail]
        assert states[0] == "accepted" and states[1] == "started" and states[-1] == "done", states
        assert states.count("accepted") == 1 and states.count("done") == 1
        assert {a["stamp"] for a in trail} == {0} and {a["frame_id"] for a in trail} == {"world"}
    assert [trail[0]["x"] for trail in trails.values()] == [a, b, a]
    pr.node.destroy_publisher(pub)
    assert "incompatible QoS" not in g.logs()


@pytest.mark.parametrize("qos", [KEEP_ALL, KEEP_ALL_TL],
                         ids=["keep_all_volatile", "keep_all_transient_local"])
def test_2000_goals_over_three_points_get_2000_answers(graph, qos):
    g, pr = graph
    pub = pr.publisher(tp.GOAL, PointStamped, qos)
    pr.wait_matched(pub)
    before = _last_id(pr)
    points = [(0.65, 1.15), (0.7, 1.15), (0.62, 1.1)]
    t0 = time.monotonic()
    for i in range(2000):
        pub.publish(goal_msg(*points[i % 3], stamp_ns=0))
    wait_for(lambda: len(_trails(pr, before)) >= 2000, 150, what="2000 answered goals")
    took = time.monotonic() - t0
    trails = _trails(pr, before)
    assert len(trails) == 2000 and max(trails) == before + 2000, (len(trails), took)
    first = [t[0]["state"] for t in trails.values()]
    assert set(first) <= {"accepted", "rejected"} and first.count("accepted") >= 1
    assert all(t[0].get("reason") == "flood" for t in trails.values() if t[0]["state"] == "rejected")
    last = max(gid for gid, t in trails.items() if t[0]["state"] == "accepted")
    _settled(pr, lambda: _trails(pr, before)[last])
    trails = _trails(pr, before)
    for gid, trail in trails.items():                # each answered once, and truly
        ends = [a for a in trail if a["state"] in TERMINAL]
        assert len(ends) == 1, (gid, [a["state"] for a in trail])
        moved_there = ends[0]["state"] == "done" and ends[0].get("reason") != "already_there"
        assert moved_there == (gid == last), (gid, last, ends)     # done: the last, or where the robot rested
    pr.node.destroy_publisher(pub)
    print(f"2000 goals answered in {took:.1f} s")


def test_an_alternating_burst_of_100_goals_in_1_s_every_answer_true(graph):
    g, pr = graph
    before = _last_id(pr)
    for i in range(100):
        pr.goal_pub.publish(goal_msg(0.65 if i % 2 else 0.7, 1.15, stamp_ns=i + 1))
        time.sleep(0.01)
    wait_for(lambda: len(_trails(pr, before)) >= 100, 60, what="100 answered goals")
    accepted = sorted(gid for gid, t in _trails(pr, before).items() if t[0]["state"] == "accepted")
    _settled(pr, lambda: _trails(pr, before)[accepted[-1]])
    trails = _trails(pr, before)
    by_step = {step(m): m for _, m in list(pr.states)}
    for gid, trail in trails.items():
        ends = [a for a in trail if a["state"] in TERMINAL]
        assert len(ends) == 1, [a["state"] for a in trail]
        end = ends[0]
        overtaken = gid != accepted[-1] and end.get("reason") != "already_there"
        assert end["state"] != "done" or not overtaken, f"an overtaken goal answered done: {trail}"
        if end["state"] == "done":                   # E was in the goal's band then
            m = by_step[round(end["t_done"] / 1e-3)]
            e = end_effector(ROBOT, np.array(m.position))
            assert np.linalg.norm(e - [end["x"], end["y"]]) <= max(5e-4, 0.02 * 0.05) + 1e-9
        if end["state"] == "superseded":
            assert end["by"] > gid
    moved = [t[-1]["state"] for t in trails.values() if t[-1].get("reason") != "already_there"]
    assert moved.count("done") == 1


def test_a_goal_where_the_robot_rests_is_done_already_there_no_move(graph):
    g, pr = graph
    _at_rest(pr)                                     # the module's earlier goals ended in their band
    # ... and the last of them answered: a robot still for 0.2 s can be a goal still in its 0.2 s
    # settle time, which makes the next goal a move (the race one run in the whole suite lost)
    last = _last_id(pr)
    wait_for(lambda: any(a["state"] in ("done", "failed", "cancelled", "superseded", "rejected")
                         for a in _trails(pr, last - 1).get(last, [])), 30, what=f"goal {last}'s end")
    e = _e_now(pr)
    res = _pkm(g, "goal", f"{e[0]:.6f}", f"{e[1]:.6f}", "--wait", "--json", "--namespace", g.ns)
    assert res.returncode == 0, res.stdout + res.stderr
    doc = json.loads(res.stdout)
    assert (doc.get("state"), doc.get("reason")) == ("done", "already_there"), doc
    assert "pre_pct" not in json.dumps(doc)
    trail = _trails(pr, doc["goal_id"] - 1)[doc["goal_id"]]
    assert [a["state"] for a in trail] == ["accepted", "done"]


def test_stop_mid_move_ends_at_rest_and_cancels_the_goals(graph):
    from std_srvs.srv import Trigger
    g, pr = graph
    res = _pkm(g, "stop", "--json", "--namespace", g.ns)        # nothing moving: succeeds, changes nothing
    doc = json.loads(res.stdout)
    assert res.returncode == 0 and doc["ok"] and "nothing to stop" in doc["message"], res
    cli = pr.node.create_client(Trigger, f"{g.ns}/{tp.STOP_SERVICE}")
    wait_for(cli.service_is_ready, 20, what="the stop service")
    _set_param(pr, f"{g.ns}/shaper", "shaper.profile", "ramp:2")    # a move of 2 s: the stop lands in it
    _at_rest(pr)
    e0 = _e_now(pr)
    before = _last_id(pr)
    goal = e0 + [-0.15, 0.0]
    pr.goal_pub.publish(goal_msg(*goal, stamp_ns=11))
    wait_for(lambda: any(a["state"] == "started" for t in _trails(pr, before).values() for a in t), 30,
             what="the move to start")
    pr.goal_pub.publish(goal_msg(*(e0 + [-0.1, 0.05]), stamp_ns=12))   # one more behind it
    fut = cli.call_async(Trigger.Request())
    wait_for(fut.done, 20, what="the stop answer")
    res = fut.result()
    assert res.success and res.message.startswith("stopping"), res.message
    import re
    rest = np.array([float(v) for v in re.search(r"rest at \(([-\d.]+), ([-\d.]+)\)", res.message).groups()])
    wait_for(lambda: len(pr.states) and np.abs(np.array(pr.states[-1][1].velocity)).max() < 1e-3
             and last_step(pr.states) > 0, 30, what="the robot at rest")
    k = last_step(pr.states)
    pr.wait_step(k + 500)                             # and staying there
    e = _e_now(pr)
    assert np.linalg.norm(e - rest) < 2e-3, (e, rest)
    assert np.linalg.norm(e - goal) > 0.01 and np.linalg.norm(e - (e0 + [-0.1, 0.05])) > 0.01   # short
    trails = _trails(pr, before)
    assert len(trails) == 2
    ends = {gid: [a["state"] for a in t if a["state"] in TERMINAL] for gid, t in trails.items()}
    assert all(len(v) == 1 and v[0] in ("cancelled", "superseded") for v in ends.values()), ends
    assert sum(v == ["cancelled"] for v in ends.values()) >= 1
    _set_param(pr, f"{g.ns}/shaper", "shaper.profile", "step")


def _at_rest(pr, n: int = 500, speed: float = 0.05) -> bool:
    """Every joint slower than ``speed`` over the last ``n`` states (0.5 s)."""
    last = [m for _, m in list(pr.states)[-n:]]
    return len(last) == n and max(np.abs(np.array(m.velocity)).max() for m in last) < speed


def _set_param(pr, node: str, name: str, value: bool | str):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    cli = pr.node.create_client(SetParameters, f"{node}/set_parameters")
    wait_for(cli.service_is_ready, 20, what="set_parameters")
    pv = (ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value) if isinstance(value, bool)
          else ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value))
    fut = cli.call_async(SetParameters.Request(parameters=[Parameter(name=name, value=pv)]))
    wait_for(fut.done, 20, what="set_parameters answer")
    assert fut.result().results[0].successful, fut.result().results[0].reason


def _pose(x, y, frame="world", stamp_ns=1):
    from geometry_msgs.msg import PoseStamped

    from pkm_msgs_py.convert import ns_stamp
    m = PoseStamped()
    m.header.stamp, m.header.frame_id = ns_stamp(stamp_ns), frame
    m.pose.position.x, m.pose.position.y = float(x), float(y)
    m.pose.orientation.z, m.pose.orientation.w = 0.7071, 0.7071       # a yaw RViz's arrow gives
    return m


def test_goal_pose_and_rviz_topics_when_asked_for(tmp_path):
    from geometry_msgs.msg import PoseStamped
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        start_graph(g, shaper=("-p", "shaper.rviz_topics:=true"))
        pr.wait_running()
        pose = pr.publisher(tp.GOAL_POSE, PoseStamped, DEFAULT_QOS)
        clicked = pr.publisher("/clicked_point", PointStamped, DEFAULT_QOS)
        rviz_pose = pr.publisher("/goal_pose", PoseStamped, DEFAULT_QOS)
        for pub in (pose, clicked, rviz_pose):
            pr.wait_matched(pub)
        pose.publish(_pose(0.65, 1.15, stamp_ns=1))
        assert pr.answer(1, "done", timeout=60)["x"] == 0.65
        accepted = pr.answer(1, "accepted")
        assert "orientation ignored" in accepted["note"], accepted
        clicked.publish(goal_msg(0.7, 1.15, stamp_ns=2))              # RViz's Publish Point
        assert pr.answer(2, "done", timeout=60)["x"] == 0.7
        rviz_pose.publish(_pose(0.65, 1.15, frame="map", stamp_ns=3))    # RViz's fixed frame is not world
        r = pr.reply(3)
        assert (r["state"], r["reason"]) == ("rejected", "frame") and r["frame_id"] == "map", r
        assert len({a["goal_id"] for a in answers(pr.status)}) == 3       # one goal per message
        assert "/clicked_point" in g.procs[2].log() and "incompatible QoS" not in g.logs()


def _mode_change_graph(g, pr):
    # mean ZV: the move ends 1.38 m from its goal, the platform in the other assembly mode
    start_graph(g, plant=("-p", "plant.initial_position:=[1.5,0.2]"), shaper=("-p", "shaper.design:=mean"))
    pr.wait_running()
    a = pr.reply(pr.send_goal(0.5, 0.0))
    assert (a["state"], a["reason"]) == ("rejected", "mode_change") and "ends at E = (" in a["why"], a
    assert a["goal_id"] == 1 and len([x for x in answers(pr.status) if x["goal_id"] == 1]) == 1


def test_a_move_predicted_to_leave_the_assembly_mode_is_refused_saying_where_it_would_end(tmp_path):
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        _mode_change_graph(g, pr)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_after_a_forced_mode_change_recover_makes_the_next_reachable_goal_succeed(tmp_path):
    """The lightly damped platform swings in its new assembly mode for ~40 s of graph time
    before it is at rest (recover takes the measured modes at rest only): slow."""
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        _mode_change_graph(g, pr)
        _set_param(pr, f"{g.ns}/shaper", "shaper.check_modes", False)     # force the move through
        stamp = pr.send_goal(0.5, 0.0)
        assert pr.reply(stamp)["state"] == "accepted"
        failed = pr.answer(stamp, "failed", timeout=300)
        assert failed["reason"] in ("mode", "not_settled"), failed     # off its goal, in another mode
        e = _e_now(pr)
        r = pr.reply(pr.send_goal(e[0] + 0.02, e[1]))
        assert r["state"] == "rejected" and r["reason"] in ("assembly_mode", "working_mode"), r
        rec = _pkm(g, "recover", "--json", "--namespace", g.ns)       # still swinging: refused
        assert rec.returncode == 1 and "not at rest" in json.loads(rec.stdout)["message"], rec
        wait_for(lambda: _at_rest(pr), 400, what="the robot at rest")
        rec = _pkm(g, "recover", "--json", "--namespace", g.ns)
        doc = json.loads(rec.stdout)
        assert rec.returncode == 0 and doc["ok"] and "took the measured modes" in doc["message"], rec
        _set_param(pr, f"{g.ns}/shaper", "shaper.check_modes", True)
        # what is left of the swing (0.05 rad/s is ~1 cm of E) must die out before a goal band holds
        wait_for(lambda: _at_rest(pr, speed=0.003), 400, what="the swing to die out")
        e = _e_now(pr)
        for dx, dy in ((0.1, 0.0), (-0.1, 0.0), (0.0, 0.1), (0.0, -0.1)):   # reachable from there
            stamp = pr.send_goal(e[0] + dx, e[1] + dy)
            if pr.reply(stamp)["state"] == "accepted":
                break
        else:
            raise AssertionError(f"no goal next to {e} accepted after recover: {answers(pr.status)[-4:]}")
        assert pr.answer(stamp, "done", timeout=120)["state"] == "done"


@pytest.mark.slow
def test_pkm_goal_right_after_the_graph_starts_20_times_every_one_answered(tmp_path):
    with Graph(tmp_path) as g:
        start_graph(g)
        codes = []
        for i in range(20):
            res = _pkm(g, "goal", "0.65" if i % 2 else "0.7", "1.15", "--namespace", g.ns, "--timeout", "90",
                       "--json")
            codes.append((res.returncode, res.stdout.strip()[-200:], res.stderr.strip()[-300:]))
        assert all(c == 0 for c, _, _ in codes), codes
