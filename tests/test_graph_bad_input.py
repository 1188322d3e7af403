"""Bad goals, goal floods, malformed messages and run-time settings, against a live graph.

Every bad goal gets a ``rejected`` answer on goal/status with its reason; the reference
stays at the last good goal; no node dies. Malformed messages are dropped with a log line.
"""

import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState

from pkm_msgs_py import convert as cv
from pkm_msgs_py import topics as tp
from pkm_msgs_py.robot import load_preset
from pkm_plant.kinematics import inverse_kinematics
from pkm_shaper.planning import GoalRejected, ShapedReference, ShaperConfig

sys.path.insert(0, str(Path(__file__).parent))
from rosutil import Graph, GraphProbe, answers, last_step, start_graph, wait_for  # noqa: E402

pytestmark = pytest.mark.ros
GOOD = (0.65, 1.15)
SINGULAR = (1.0, 1.3498)          # chain 1 nearly stretched: |sin(theta1 - phi1)| = 0.034 < 0.05
BAD_GOALS = [
    ("nan", dict(x=math.nan, y=1.15)),
    ("nan", dict(x=0.6, y=math.inf)),
    ("nan", dict(x=0.6, y=1.15, z=math.nan)),
    ("unreachable", dict(x=0.6, y=2.0)),
    ("singular", dict(x=SINGULAR[0], y=SINGULAR[1])),
    ("frame", dict(x=0.7, y=1.15, frame="map")),
    ("frame", dict(x=0.7, y=1.15, frame="")),
    ("out_of_range", dict(x=100.0, y=-100.0)),
]


def test_singular_example_is_singular_for_the_core():
    r = load_preset("paper")
    ref = ShapedReference(r, ShaperConfig(), inverse_kinematics(r, (0.6, 1.15)))
    with pytest.raises(GoalRejected) as info:
        ref.validate_goal(SINGULAR)
    assert info.value.reason == "singular"


def _alive(g):
    dead = {p.name: p.popen.returncode for p in g.procs if not p.alive()}
    assert not dead, f"nodes died: {dead}\n{g.logs()}"


def test_bad_goals_are_rejected_with_their_reason_and_the_last_good_reference_is_kept(tmp_path):
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        start_graph(g)
        pr.wait_running()
        good = pr.send_goal(*GOOD)
        assert pr.reply(good)["state"] == "accepted"
        pr.answer(good, "done", timeout=60)
        for reason, kw in BAD_GOALS:
            a = pr.reply(pr.send_goal(**kw))
            assert (a["state"], a["reason"]) == ("rejected", reason), a
            assert a["why"]
        k = last_step(pr.states)
        pr.wait_step(k + 200)
        _alive(g)
        q_good = inverse_kinematics(load_preset("paper"), GOOD, near=np.array(pr.states[0][1].position))
        last_ref = np.array(pr.refs[-1][1].position)
        np.testing.assert_allclose(last_ref, q_good[[0, 2]], atol=1e-12)
        assert not answers(pr.status, "started")[1:], "a bad goal started a move"
        log = g.procs[2].log()
        for reason, _ in BAD_GOALS:
            assert f"rejected: {reason}:" in log


def test_goal_flood_is_rate_limited_with_reason_flood(tmp_path):
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        start_graph(g)
        pr.wait_running()
        t0 = time.monotonic()
        sent = [pr.send_goal(*(GOOD if i % 2 else (0.7, 1.15)), stamp_ns=10**9 + i) for i in range(1000)]
        elapsed = time.monotonic() - t0
        assert elapsed < 1.5
        wait_for(lambda: len({a["goal_stamp_ns"] for a in answers(pr.status)
                              if a["state"] in ("accepted", "rejected")}) >= 900, 30,
                 what="answers to the flood")
        got = {a["goal_stamp_ns"]: a for a in answers(pr.status) if a["state"] in ("accepted", "rejected")}
        accepted = [s for s in sent if s in got and got[s]["state"] == "accepted"]
        flood = [s for s in sent if s in got and got[s].get("reason") == "flood"]
        times = [t for t, m in list(pr.status) if cv.status_values(m).get("goal_stamp_ns") in got]
        span = max(times) - min(times)                 # how long the shaper took to answer them all
        assert 1 <= len(accepted) <= 10 + 10 * (span + 0.5), (len(accepted), span)   # 10/s, burst 10
        assert len(flood) >= 850
        # the graph keeps stepping and ends on the last accepted goal
        last = got[accepted[-1]]
        wait_for(lambda: len(answers(pr.status, "done")) >= 1 and not _moving(pr), 60,
                 what="the moves to end")
        np.testing.assert_allclose(np.array(pr.refs[-1][1].position), np.array(last["q_goal"])[[0, 2]],
                                   atol=1e-9)
        _alive(g)
        assert "more goals rejected in the last second" in g.procs[2].log()


def _moving(pr):
    started = {a["goal_id"] for a in answers(pr.status, "started")}
    ended = {a["goal_id"] for a in answers(pr.status)
             if a["state"] in ("done", "failed", "cancelled", "superseded")}
    return bool(started - ended)


def test_malformed_messages_are_dropped_with_a_log_line(tmp_path):
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        start_graph(g)
        pr.wait_running()
        js = pr.publisher(tp.JOINT_STATES, JointState, tp.STREAM_QOS)
        eff = pr.publisher(tp.EFFORT_COMMAND, JointState, tp.STREAM_QOS)
        ref = pr.publisher(tp.REFERENCE, JointState, tp.STREAM_QOS)
        for p in (js, eff, ref):
            pr.wait_matched(p)
        stamp = cv.step_stamp(last_step(pr.states) + 5, 1e-3)
        js.publish(JointState(header=cv.header(stamp), name=["a", "b", "c", "d"], position=[0.0] * 4,
                              velocity=[0.0] * 4, effort=[0.0] * 4))
        js.publish(JointState(header=cv.header(stamp), name=list(tp.JOINT_NAMES), position=[0.0] * 3,
                              velocity=[0.0] * 4))
        js.publish(JointState(header=cv.header(stamp), name=list(tp.JOINT_NAMES), position=[math.nan] * 4,
                              velocity=[0.0] * 4))
        eff.publish(JointState(header=cv.header(stamp), name=list(tp.ACTUATED_JOINTS),
                               effort=[math.nan, 0.0]))
        eff.publish(JointState(header=cv.header(stamp), name=["theta1"], effort=[1.0]))
        ref.publish(JointState(header=cv.header(stamp), name=list(tp.ACTUATED_JOINTS), position=[0.0],
                               velocity=[0.0, 0.0]))
        off_grid = cv.ns_stamp(cv.stamp_ns(stamp) + 123_456)
        eff.publish(JointState(header=cv.header(off_grid), name=list(tp.ACTUATED_JOINTS), effort=[0.0, 0.0]))
        logs = {p.name: p for p in g.procs}
        wait_for(lambda: "dropped a message: joint_states:" in logs["shaper"].log()
                 and "dropped a message: joint_states:" in logs["controller"].log()
                 and "dropped a message: reference:" in logs["controller"].log()
                 and "dropped a message: effort_command:" in logs["plant"].log(), 20,
                 what="the drop log lines")
        k = last_step(pr.states)
        pr.wait_step(k + 200)
        _alive(g)
        assert "joint names ['a', 'b', 'c', 'd']" in logs["shaper"].log()
        plant_log = logs["plant"].log()
        assert "effort [nan, 0.0] is not finite" in plant_log and "joint names ['theta1']" in plant_log
        assert "not on the 0.001 s control grid" in plant_log
        assert "position has 3 entries, expected 4" in logs["shaper"].log()


def _set(client, node, name, value):
    v = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value) if isinstance(value, str) \
        else ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
    fut = client.call_async(SetParameters.Request(parameters=[Parameter(name=name, value=v)]))
    wait_for(fut.done, 10, what=f"set {name}")
    return fut.result().results[0]


def test_shaper_settings_change_at_run_time_and_bad_ones_are_refused(tmp_path):
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        start_graph(g)
        pr.wait_running()
        client = pr.node.create_client(SetParameters, f"{g.ns}/shaper/set_parameters")
        assert client.wait_for_service(timeout_sec=20)
        ok = _set(client, pr.node, "shaper.family", "zvd")
        assert ok.successful, ok.reason
        bad = _set(client, pr.node, "shaper.family", "bogus")
        assert not bad.successful and "bogus" in bad.reason
        bad = _set(client, pr.node, "shaper.profile", "ramp:-1")
        assert not bad.successful and "profile" in bad.reason
        bad = _set(client, pr.node, "shaper.v_tol", 5.0)
        assert not bad.successful
        ro = _set(client, pr.node, "robot.L1", 1.0)
        assert not ro.successful and "read-only" in ro.reason.lower().replace("read only", "read-only")
        assert _set(client, pr.node, "shaper.design", "final").successful
        a = pr.answer(pr.send_goal(0.7, 1.15), "started")
        assert (a["plan"]["family"], a["plan"]["design"]) == ("zvd", "final")
        assert len(a["plan"]["moves"][0]["times_s"]) == 9          # ZVD (3) on each of two modes
        _alive(g)
