"""The goals of a recording (recording.goals): the shaper's accepted answers, whichever key names the
shaper used, else the goal messages; the report's moves from them."""

from __future__ import annotations

import pytest

from bringup_scripts.reports.moves import moves

from bringup_scripts.reports.recording import load_recording
from bringup_scripts.recording import BagReader, BagWriter
from bringup_scripts.recording.goals import answer_of, recorded_goals
from pkm_msgs_py import convert as cv
from pkm_msgs_py import topics as tp

H = 1_000_000     # 1 ms in ns


@pytest.mark.parametrize("values, want", [
    ({"state": "accepted", "goal_id": 4, "x": 0.7, "y": 1.15, "frame_id": "world", "stamp": 9},
     ("accepted", 4, (0.7, 1.15), 9, "world", None)),
    ({"state": "rejected", "goal_id": 5, "x": 3.0, "y": 0.0, "frame_id": "map", "stamp": 10,
      "reason": "frame"}, ("rejected", 5, (3.0, 0.0), 10, "map", "frame")),
    ({"state": "accepted", "id": 2, "goal": [0.6, 1.15], "goal_stamp_ns": 8},        # older shapers
     ("accepted", 2, (0.6, 1.15), 8, "world", None)),
    ({"state": "rejected", "id": None, "goal": [0.6, 1.15], "goal_stamp_ns": 8, "reason": "flood"},
     ("rejected", None, (0.6, 1.15), 8, "world", "flood")),
])
def test_an_answer_reads_either_key_names(values, want):
    a = answer_of(values)
    assert (a.state, a.goal_id, a.point, a.stamp_ns, a.frame_id, a.reason) == want


def test_a_status_without_state_is_no_answer():
    assert answer_of({"goals": {"accepted": 3}}) is None


def _recording(tmp_path, answers, goals=()):
    """1 s of joint states at 1 kHz (log time = stamp), answers and goal messages at log times (ns)."""
    d = tmp_path / "rec"
    with BagWriter(d, custom_data={"pkm.namespace": '"/pkm"', "pkm.source": '"live"'}) as w:
        w.add_topic("/pkm/joint_states", "sensor_msgs/msg/JointState", tp.STREAM_QOS)
        w.add_topic("/pkm/goal/status", "diagnostic_msgs/msg/DiagnosticStatus", tp.EVENTS_QOS)
        w.add_topic("/pkm/goal", "geometry_msgs/msg/PointStamped", tp.GOAL_QOS)
        items = [(k * H, "/pkm/joint_states", cv.joint_state_msg(cv.ns_stamp(k * H), [0.1] * 8, [0] * 4))
                 for k in range(1000)]
        items += [(t, "/pkm/goal/status", cv.status_msg("goal", cv.OK, v["state"], v)) for t, v in answers]
        items += [(t, "/pkm/goal", cv.point_msg(cv.ns_stamp(t), p)) for t, p in goals]
        for t, topic, msg in sorted(items, key=lambda i: i[0]):
            w.write(topic, msg, t)
    return d


ACCEPTED = [(200 * H + 1, {"state": "accepted", "goal_id": 1, "x": 0.7, "y": 1.15, "frame_id": "world",
                           "stamp": 11}),
            (300 * H + 1, {"state": "rejected", "goal_id": 2, "x": 5.0, "y": 5.0, "frame_id": "world",
                           "stamp": 12, "reason": "unreachable"}),
            (600 * H + 1, {"state": "accepted", "goal_id": 3, "x": 0.6, "y": 1.15, "frame_id": "world",
                           "stamp": 13})]


def test_the_goals_are_the_accepted_answers_when_the_goal_messages_were_missed(tmp_path):
    d = _recording(tmp_path, ACCEPTED, goals=[(200 * H, (0.7, 1.15))])     # the second message missed
    goals = recorded_goals(BagReader(d), "/pkm")
    assert [(g.goal_id, g.point, g.stamp_ns, g.source) for g in goals] == [
        (1, (0.7, 1.15), 11, "goal/status"), (3, (0.6, 1.15), 13, "goal/status")]
    rec = load_recording(d)
    assert [(round(m["t0"], 3), m["goal"], m["id"]) for m in moves(rec)] == [(0.201, (0.7, 1.15), 1),
                                                                            (0.601, (0.6, 1.15), 3)]


def test_started_answers_say_where_each_move_starts(tmp_path):
    started = ACCEPTED + [(250 * H, {"state": "started", "goal_id": 1, "x": 0.7, "y": 1.15, "t_start": 0.25})]
    assert [(m["t0"], m["id"]) for m in moves(load_recording(_recording(tmp_path, started)))] == [(0.25, 1)]


def test_older_recordings_without_answers_take_the_goal_messages(tmp_path):
    d = _recording(tmp_path, [], goals=[(100 * H, (0.65, 1.15)), (700 * H, (0.6, 1.15))])
    goals = recorded_goals(BagReader(d), "/pkm")
    assert [(g.point, g.source, g.goal_id) for g in goals] == [((0.65, 1.15), "goal", None),
                                                               ((0.6, 1.15), "goal", None)]
    assert [(round(m["t0"], 3), m["goal"]) for m in moves(load_recording(d))] == [(0.1, (0.65, 1.15)),
                                                                                 (0.7, (0.6, 1.15))]
