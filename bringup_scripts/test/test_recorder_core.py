"""recording.recorder_core.RecorderCore: the recorder without ROS (no node, no executor).

Messages go in as CDR bytes with a receive time, as the node's raw subscriptions hand them
over; what comes out is the recording (read back), the losses from the stamps' gaps, the
back-pressure ack of the lockstep plant, and one line for a write error.
"""

import json

from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from bringup_scripts.recording import BagReader
from bringup_scripts.recording.bag import BagWriteError, BagWriter
from bringup_scripts.recording.recorder_core import RecorderCore
from pkm_msgs_py import topics as tp

NS = "/core"
JS = f"{NS}/joint_states"


def _js(k: int) -> bytes:
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
    m.name, m.position = ["theta1", "phi1", "theta2", "phi2"], [0.1 * k, 0.0, 0.0, 0.0]
    return serialize_message(m)


def _core(tmp_path, write_batch=None, **kw):
    writer = BagWriter(tmp_path / "bag")
    if write_batch is not None:          # before the core's writer thread takes the method
        writer.write_batch = write_batch
    lines = []
    core = RecorderCore(writer, NS, log=lambda level, text: lines.append((level, text)), **kw)
    writer.add_topic(JS, "sensor_msgs/msg/JointState", core.wanted[JS][1])
    return core, writer, lines


def test_messages_are_written_and_the_gaps_of_their_stamps_are_the_losses(tmp_path):
    core, writer, lines = _core(tmp_path)
    sent = [k for k in range(1, 101) if k not in (40, 41, 42, 70)]      # steps 40-42 and 70 lost
    due = [core.put(JS, _js(k), 1_000 + k) for k in sent]
    assert sum(due) == len(sent) // 10                                  # an ack every 10 states
    assert core.close() == {JS: len(sent)} and core.close() == {JS: len(sent)}     # idempotent
    losses = json.loads(BagReader(tmp_path / "bag").metadata["custom_data"]["pkm.losses"])
    assert losses["missing_steps_total"] == 4
    assert losses["gaps"][JS]["gaps"] == 2 and losses["gaps"][JS]["longest"] == 3
    got = [m.log_time_ns for m in BagReader(tmp_path / "bag").messages()]
    assert got == [1_000 + k for k in sent] and lines == []


def test_the_ack_holds_the_last_stamp_on_every_matched_loop_topic(tmp_path):
    core, writer, _ = _core(tmp_path)
    assert json.loads(core.ack()) == {"step_ns": None, "ready": False, "matched": []}
    ref = f"{NS}/reference"
    core.matched = [JS, ref]
    core.put(JS, _js(5), 1)
    assert json.loads(core.ack())["step_ns"] is None                    # nothing held on reference yet
    core.last[ref] = 3_000_000
    assert json.loads(core.ack())["step_ns"] == 3_000_000
    assert not json.loads(core.ack())["ready"]                          # effort_command unmatched
    core.matched = list(core.loop_topics)
    core.goals_matched = [f"{NS}/goal/status"]
    core.last[f"{NS}/effort_command"] = 4_000_000
    assert json.loads(core.ack()) == {"step_ns": 3_000_000, "ready": True, "matched": [f"{NS}/goal/status"]}
    core.close()
    assert core.ack() is None                                           # finished: no more acks


def test_a_write_error_stops_the_recording_with_one_line(tmp_path):
    def full_disk(batch):
        raise BagWriteError("bag: No space left on device")

    core, writer, lines = _core(tmp_path, full_disk)
    for k in range(1, 50):
        core.put(JS, _js(k), k)
    core.close()
    assert core.failure == "bag: No space left on device"
    assert lines == [("error", "bag: No space left on device")]
    quiet, _, quiet_lines = _core(tmp_path / "q", full_disk, log_failure=False)
    quiet.put(JS, _js(1), 1)
    quiet.close()
    assert quiet.failure and quiet_lines == []


def test_what_it_records(tmp_path):
    core, _, _ = _core(tmp_path)
    assert set(core.wanted) >= {f"{NS}/{t}" for t in (tp.JOINT_STATES, tp.REFERENCE, tp.EFFORT_COMMAND)}
    assert "/clock" not in core.wanted and core.diagnostics == "/diagnostics"    # /clock only when asked
    assert f"{NS}/goal/status" in core.keep_all
    assert core.records(JS) and not core.records("/other/joint_states")
    core.close()
    every, _, _ = _core(tmp_path / "all", all_topics=True)
    assert every.records("/other/joint_states") and not every.records("/other/_hidden")
    every.close()
    some, _, _ = _core(tmp_path / "some", topics=["joint_states", "/abs"])
    assert set(some.wanted) == {JS, "/abs"} and some.wanted["/abs"] is None
    some.close()


def test_streams_with_several_publishers_are_not_counted_and_left_out_messages_are(tmp_path):
    core, writer, _ = _core(tmp_path, clock=True)
    assert "/clock" in core.wanted
    core.note_publishers(JS, ["/core/plant"])                           # one: counted
    for k in (1, 2, 4):
        core.put(JS, _js(k), k)
    assert core.losses()["missing_steps_total"] == 1 and "not_counted" not in core.losses()
    core.note_publishers(JS, ["/core/plant", "/other/plant"])           # two at once: not counted
    core.leave_out("/diagnostics")
    core.close()
    custom = BagReader(tmp_path / "bag").metadata["custom_data"]
    losses = json.loads(custom["pkm.losses"])
    assert JS not in losses["gaps"] and losses["not_counted"][JS]["publishers"] == 2
    assert json.loads(custom["pkm.left_out"]) == {"/diagnostics": 1}


def test_a_live_recording_carries_the_graphs_robot_when_given(tmp_path):
    """open_writer(robot=robot_doc(desc)): the readers take a planar robot (or the five-bar) from
    a live recording; without it, no robot entry (as before)."""
    from bringup_scripts.recording.metadata import custom_of
    from bringup_scripts.recording.recorder_core import open_writer, robot_doc
    from bringup_scripts.recording.metadata import planar_robot_of_custom
    from pkm_msgs_py.robot import from_flat, load_preset

    for name in ("3rpr", "paper"):
        desc = load_preset(name)
        open_writer(tmp_path / name, NS, robot=robot_doc(desc)).finish()
        custom = custom_of(BagReader(tmp_path / name).metadata)
        assert custom["source"] == "live"
        back = planar_robot_of_custom(custom["robot"]) if name != "paper" else \
            from_flat(custom["robot"]["params"], name=custom["robot"]["preset"])
        assert back == desc
    open_writer(tmp_path / "none", NS).finish()
    assert "robot" not in custom_of(BagReader(tmp_path / "none").metadata)


def test_a_planar_graph_also_records_the_platform_pose_and_multipliers():
    from bringup_scripts.graph.bag_replay import robot_topics
    from bringup_scripts.recording.recorder_core import default_topics

    five, planar = default_topics("/x"), default_topics("/x", planar=True)
    assert set(planar) - set(five) == {"/x/platform_pose", "/x/constraint_multipliers"}
    assert planar["/x/platform_pose"][0] == "geometry_msgs/msg/PoseStamped"
    assert "/x/platform_pose" in robot_topics(["/x/platform_pose", "/x/goal_pose"], "/x")
    assert "/x/goal_pose" not in robot_topics(["/x/platform_pose", "/x/goal_pose"], "/x")
