"""The pure scheduling core of ``pkm replay``: due times, /clock ticks, topic selection.

Message i is due at t0 + round((log_i - first) / rate): integer differences, one rounding,
proportional to 1/rate, 0 for an unpaced replay. The player's topic selection, namespace
remapping and goals-only start are checked on an offline recording without a ROS graph.
"""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.recording import BagError
from bringup_scripts.simulation.offline_recording import record_run
from bringup_scripts.graph.bag_replay import (ClockTick, Player, due_offset_ns, due_times, merge_clock,
                                              schedule)
from bringup_scripts.simulation.runner import Scenario
from pkm_msgs_py.robot import load_preset
from pkm_plant.integrators import IntegratorSettings

T0 = 1_700_000_000_123_456_789


def test_due_times_at_rate_one_are_the_recorded_intervals():
    logs = [T0, T0 + 1, T0 + 1_000_000, T0 + 7_654_321_987]
    assert due_times(logs, 1.0).tolist() == [0, 1, 1_000_000, 7_654_321_987]
    assert schedule(logs, 1.0, t0_ns=42).tolist() == [42, 43, 1_000_042, 7_654_322_029]


@pytest.mark.parametrize("rate", [0.5, 2.0, 5.0, 10.0, 1 / 3])
def test_due_times_are_proportional_to_one_over_rate(rate):
    rng = np.random.default_rng(3)
    logs = (T0 + np.cumsum(rng.integers(1, 20_000_000, 500))).tolist()
    due = due_times(logs, rate)
    exact = (np.array(logs, dtype=object) - logs[0]) / rate
    assert np.max(np.abs(due - exact.astype(float))) <= 0.5
    assert np.all(np.diff(due) >= 0)


def test_unpaced_and_start_offset():
    logs = [T0, T0 + 5, T0 + 10]
    assert due_times(logs, math.inf).tolist() == [0, 0, 0]
    assert due_times(logs, 1.0, first_ns=T0 + 5).tolist() == [-5, 0, 5]
    assert due_offset_ns(T0 + 10, T0, 2.0) == 5
    assert due_times([], 2.0).tolist() == []
    with pytest.raises(ValueError):
        due_times(logs, 0.0)


def test_merge_clock_ticks_every_period_before_due_messages():
    msgs = [SimpleNamespace(log_time_ns=t, topic="/x") for t in (0, 3, 10, 25)]
    out = list(merge_clock(iter(msgs), first_ns=0, period_ns=10))
    kinds = [("tick", o.log_time_ns) if isinstance(o, ClockTick) else ("msg", o.log_time_ns) for o in out]
    assert kinds == [
        ("tick", 0),
        ("msg", 0),
        ("msg", 3),
        ("tick", 10),
        ("msg", 10),
        ("tick", 20),
        ("msg", 25),
    ]
    assert list(merge_clock(iter(msgs), 0, None)) == msgs
    with pytest.raises(ValueError):
        list(merge_clock(iter(msgs), 0, 0))


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay") / "run"
    sc = Scenario(
        (0.6, 1.15), (0.7, 1.15), duration=0.5, integrator=IntegratorSettings("rk4", 1e-3), goal_time=0.2
    )
    record_run(simulate_move(load_preset(), sc, None), d, markers_rate=None)
    return d


def test_player_selects_and_remaps_topics(bag):
    p = Player(bag, topics=["joint_states", "/clock"], namespace="/sim2")
    assert p.topics == ["/pkm/joint_states", "/clock"]
    assert p.out_name == {"/pkm/joint_states": "/sim2/joint_states", "/clock": "/clock"}
    assert p.first_ns == 0
    with pytest.raises(BagError, match="no topic /pkm/nothing"):
        Player(bag, topics=["nothing"])


def test_player_goals_only_starts_at_the_first_goal(bag):
    p = Player(bag, goals_only=True)
    assert p.topics == ["/pkm/goal"] and p.first_ns == 200_000_000
    items = list(p._stream())
    assert [m.log_time_ns for m in items] == [200_000_000]


def test_player_clock_replaces_the_recorded_clock(bag):
    p = Player(bag, clock=100.0, start=0.1)
    assert "/clock" not in p.topics and p.first_ns == 100_000_000
    ticks = [i.log_time_ns for i in p._stream() if isinstance(i, ClockTick)]
    assert ticks == list(range(100_000_000, 500_000_001, 10_000_000))


class _Publisher:
    """Stands in for an rclpy publisher: keeps what it got, stops the player after ``limit``."""

    def __init__(self, player, limit):
        self.player, self.limit, self.got = player, limit, []

    def publish(self, data):
        self.got.append(data)
        if len(self.got) >= self.limit:
            self.player.stop()


def test_play_loops_in_order_until_stopped(bag):
    p = Player(bag, topics=["joint_states"], rate=math.inf, loop=True)
    n = sum(1 for _ in p._stream())
    pub = _Publisher(p, 2 * n + 5)
    p.publishers = {"/pkm/joint_states": pub}
    stats = p.play()
    assert stats.loops == 3 and stats.total == 2 * n + 5 and stats.late_ns == []
    assert pub.got[:n] == pub.got[n : 2 * n] and all(isinstance(b, bytes) for b in pub.got)


def test_play_keeps_the_recorded_timing(bag):
    p = Player(bag, topics=["joint_states"], rate=10.0, start=0.4)
    stamps = []

    class Timed(_Publisher):
        def publish(self, data):
            stamps.append(time.monotonic_ns())
            super().publish(data)

    p.publishers = {"/pkm/joint_states": Timed(p, 10**9)}
    stats = p.play()
    assert stats.total == 101 and stats.loops == 1  # 0.4 .. 0.5 s at 1 kHz
    span = (stamps[-1] - stamps[0]) / 1e9
    assert span == pytest.approx(0.1 / 10.0, abs=3e-3)
    # never early; late by less than the span's tolerance (on a loaded machine one stall of a few
    # ms at the start makes the following messages late until the player has caught up)
    assert min(stats.late_ns) >= 0 and np.median(stats.late_ns) < 3e6


# ----------------------------------------------------------------------------- goals, live graphs
def _status_bag(tmp_path, answers, goals=()):
    """A recording with goal/status answers (key/values) and goal messages, at the given log times."""
    from bringup_scripts.recording import BagWriter
    from pkm_msgs_py import convert as cv
    from pkm_msgs_py import topics as tp

    d = tmp_path / "answers"
    with BagWriter(d, custom_data={"pkm.namespace": '"/pkm"'}) as w:
        w.add_topic("/pkm/joint_states", "sensor_msgs/msg/JointState", tp.STREAM_QOS)
        w.add_topic("/pkm/goal/status", "diagnostic_msgs/msg/DiagnosticStatus", tp.EVENTS_QOS)
        w.add_topic("/pkm/goal", "geometry_msgs/msg/PointStamped", tp.GOAL_QOS)
        w.write("/pkm/joint_states", cv.joint_state_msg(cv.ns_stamp(0), [0] * 8, [0] * 4), 10)
        for t, values in answers:
            w.write("/pkm/goal/status", cv.status_msg("goal", cv.OK, values["state"], values), t)
        for t, (x, y) in goals:
            w.write("/pkm/goal", cv.point_msg(cv.ns_stamp(t), (x, y)), t)
    return d


def test_goals_only_sends_the_goals_the_shaper_accepted_even_without_their_messages(tmp_path):
    from geometry_msgs.msg import PointStamped
    from rclpy.serialization import deserialize_message

    answers = [
        (1_000, {"state": "accepted", "goal_id": 1, "x": 0.7, "y": 1.15, "frame_id": "world", "stamp": 5}),
        (1_500, {"state": "rejected", "goal_id": 2, "x": 9.0, "y": 9.0, "frame_id": "world", "stamp": 6,
                 "reason": "unreachable"}),
        (2_000, {"state": "started", "goal_id": 1, "x": 0.7, "y": 1.15, "t_start": 0.1}),
        (3_000, {"state": "accepted", "id": 3, "goal": [0.6, 1.15], "goal_stamp_ns": 7}),   # older keys
    ]
    # the goal topic holds one message only (the recorder missed the others): the answers win
    p = Player(_status_bag(tmp_path, answers, goals=[(1_000, (0.7, 1.15))]), goals_only=True)
    assert p.topics == ["/pkm/goal"] and p.first_ns == 1_000
    sent = [(m.log_time_ns, deserialize_message(m.message, PointStamped)) for m in p._stream()]
    assert [(t, g.point.x, g.point.y, g.header.stamp.nanosec, g.header.frame_id) for t, g in sent] == [
        (1_000, 0.7, 1.15, 5, "world"), (3_000, 0.6, 1.15, 7, "world")]


def test_goals_only_falls_back_to_the_goal_messages_of_older_recordings(tmp_path):
    bag = _status_bag(tmp_path, [], goals=[(2_000, (0.65, 1.15)), (4_000, (0.6, 1.15))])
    p = Player(bag, goals_only=True)
    assert p.first_ns == 2_000 and [m.log_time_ns for m in p._stream()] == [2_000, 4_000]
    with pytest.raises(BagError, match="no goal to replay"):
        Player(_status_bag(tmp_path / "x", []), goals_only=True)


GRAPH = [("plant", "/pkm"), ("controller", "/pkm"), ("shaper", "/pkm"), ("probe", "/")]
ALL = ["/pkm/markers", "/pkm/shaper/status", "/pkm/effort_command", "/pkm/joint_states", "/pkm/reference",
       "/pkm/goal", "/clock", "/diagnostics"]


def test_a_replay_of_the_robots_topics_into_a_live_graph_is_refused_naming_them():
    from bringup_scripts.graph.bag_replay import live_graph_refusal
    why = live_graph_refusal(ALL, "/pkm", GRAPH, {"/pkm/joint_states": ["/pkm/plant"]})
    assert "\n" not in why
    assert why.startswith("refusing to publish /pkm/joint_states, /pkm/reference, /pkm/effort_command, "
                          "/clock and 2 more into /pkm, where /pkm/plant, /pkm/controller, /pkm/shaper run")
    assert "--goals-only" in why and "--into-live-graph" in why
    # a robot driver of another name publishing the robot's inputs is a live graph too
    assert "/pkm/driver" in live_graph_refusal(["/pkm/joint_states"], "/pkm", [("driver", "/pkm")],
                                               {"/pkm/joint_states": ["/pkm/driver"]})


@pytest.mark.parametrize("out, ns, nodes", [
    (["/pkm/goal", "/pkm/goal_pose"], "/pkm", GRAPH),                        # goals: what a user sends
    (["/pkm/goal", "/pkm/extra", "/diagnostics"], "/pkm", GRAPH),            # nothing a node acts on
    (ALL, "/pkm", [("probe", "/"), ("recorder", "/pkm")]),                   # no graph there
    ([t.replace("/pkm/", "/sim2/") for t in ALL if t != "/clock"], "/sim2", GRAPH),   # another namespace
])
def test_a_replay_where_no_graph_takes_it_for_the_robot_is_allowed(out, ns, nodes):
    from bringup_scripts.graph.bag_replay import live_graph_refusal
    assert live_graph_refusal(out, ns, nodes, {}) is None


def test_a_replayed_clock_is_refused_where_any_graph_of_the_domain_runs():
    from bringup_scripts.graph.bag_replay import live_graph_refusal
    why = live_graph_refusal(["/sim2/joint_states", "/clock"], "/sim2", GRAPH, {})
    assert why.startswith("refusing to publish /clock into the domain, where /pkm/plant, /pkm/controller, "
                          "/pkm/shaper run on /clock")
