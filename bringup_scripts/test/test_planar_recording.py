"""A planar robot's offline run as a recording (pkm simulate --record on a 3-RRR), and its readers:
the recorded description reads back exactly, every joint by name, the platform pose, rosbags opens
it, pkm report gives the offline metrics exactly, compare and replay work on it; the planar
markers put every chain's platform joint where the platform pose says."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bringup_scripts.simulation.planar_recording import quaternion_yaw, record_planar_run
from bringup_scripts.simulation.planar_runner import PlanarScenario, simulate_planar_move
from pkm_msgs_py.robot import load_preset
from pkm_plant.integrators import IntegratorSettings
from pkm_plant.planar_model import PlanarModel
from pkm_shaper.planning import ShaperConfig

GOAL = (0.04, 0.02, math.radians(8.0))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A 3-RRR move (0, 0, 0) -> GOAL, 0.8 s sampled at 500 Hz, unshaped and ZV (mean), each recorded."""
    d = tmp_path_factory.mktemp("planar_rec")
    model = PlanarModel(load_preset("3rrr"))
    sc = PlanarScenario(start=(0.0, 0.0, 0.0), goal=GOAL, duration=0.8,
                        integrator=IntegratorSettings("ode3", 2e-4), trace_rate=500.0)
    shaped = simulate_planar_move(model, sc, ShaperConfig(family="zv", modes="all", design="mean"))
    unshaped = simulate_planar_move(model, sc, None, unshaped=shaped.unshaped)
    return {"model": model, "shaped": shaped, "unshaped": unshaped,
            "shaped_bag": record_planar_run(shaped, d / "zvd"),
            "unshaped_bag": record_planar_run(unshaped, d / "un", markers_rate=None)}


def _messages(bag, topic):
    from bringup_scripts.recording import BagReader

    return [(log, msg) for _, _, log, msg in BagReader(bag).messages([topic])]


def test_the_recording_carries_the_description_and_every_joint(runs):
    from bringup_scripts.recording import BagReader
    from bringup_scripts.recording.metadata import custom_of
    from bringup_scripts.recording.metadata import planar_robot_of_custom

    bag, run, desc = runs["shaped_bag"], runs["shaped"].main, runs["model"].desc
    custom = custom_of(BagReader(bag).metadata)
    assert custom["robot"]["kind"] == "planar" and custom["robot"]["preset"] == "3rrr"
    back = planar_robot_of_custom(custom["robot"])
    assert back == desc and back.to_flat() == desc.to_flat()     # exactly, tau_max inf included
    js = _messages(bag, "/pkm/joint_states")
    assert len(js) == len(run.t)
    assert all(list(m.name) == desc.joint_names for _, m in js)
    pos = np.array([m.position for _, m in js])
    vel = np.array([m.velocity for _, m in js])
    eff = np.array([m.effort for _, m in js])
    np.testing.assert_array_equal(pos, runs["model"].joint_values(run.q))     # w = T q + w0, as the graph
    np.testing.assert_allclose(vel, run.qd @ runs["model"].T.T, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(eff[:, runs["model"].act], run.efforts)
    assert not np.any(np.delete(eff, runs["model"].act, axis=1))
    ref = _messages(bag, "/pkm/reference")
    assert list(ref[0][1].name) == desc.actuated_names == ["c1_0R", "c2_0R", "c3_0R"]
    np.testing.assert_array_equal(np.array([m.position for _, m in ref]), run.ref)
    pp = _messages(bag, "/pkm/platform_pose")
    yaw = np.array([quaternion_yaw(m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                                   m.pose.orientation.w) for _, m in pp])
    np.testing.assert_allclose(yaw, run.pose[:, 2], atol=1e-12)
    np.testing.assert_array_equal(np.array([[m.pose.position.x, m.pose.position.y] for _, m in pp]),
                                  run.pose[:, :2])
    (_, gp), = _messages(bag, "/pkm/goal_pose")
    yaw_goal = quaternion_yaw(0, 0, gp.pose.orientation.z, gp.pose.orientation.w)
    assert yaw_goal == pytest.approx(GOAL[2], abs=1e-12)
    ans = [m for _, m in _messages(bag, "/pkm/goal/status")]
    assert [m.message.split()[-1] for m in ans] == ["accepted", "started", "done"]
    mk = _messages(bag, "/pkm/markers")
    assert len(mk) == 21                # 25 Hz over 0.8 s, the last sample included


def test_rosbags_reads_every_message(runs):
    from rosbags.highlevel import AnyReader

    n, topics = 0, set()
    with AnyReader([runs["shaped_bag"]]) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/pkm/joint_states" and n == 0:
                assert list(msg.name) == runs["model"].desc.joint_names
            n += 1
            topics.add(conn.topic)
    assert "/pkm/platform_pose" in topics and "/pkm/markers" in topics
    assert n == sum(1 for _ in _all(runs["shaped_bag"]))


def _all(bag):
    from bringup_scripts.recording import BagReader

    return BagReader(bag).messages()


def _same(a, b, path=""):
    """Every number of two metric documents equal (1e-12 relative), every other value equal."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-12, abs=1e-15), path
    else:
        assert a == b, path


def test_report_gives_the_offline_metrics(runs, tmp_path):
    from bringup_scripts.reports.recording_report import write_report

    doc = write_report(runs["shaped_bag"], tmp_path / "rep", plots=False)
    offline = runs["shaped"].result["metrics"]
    assert doc["kind"] == "planar" and doc["robot"] == "3rrr"
    assert doc["move"]["goal"] == pytest.approx(list(GOAL), abs=1e-12)
    _same(doc["metrics"], offline)
    assert offline["pre_pct"] < 0.05 and offline["outcome"]["verdict"] == "ok"
    un = write_report(runs["unshaped_bag"], tmp_path / "un", plots=False)
    _same(un["metrics"], runs["unshaped"].result["metrics"])
    assert "pre_pct" not in un["metrics"] and "unshaped" in un["baseline_missing"]
    # the unshaped recording as the baseline: the same PRE as the digest gives
    with_base = write_report(runs["shaped_bag"], tmp_path / "rep2", baseline=runs["unshaped_bag"],
                             plots=False)
    assert with_base["metrics"]["pre_pct"] == pytest.approx(offline["pre_pct"], rel=1e-12)


def test_compare_two_planar_recordings(runs):
    from bringup_scripts.reports.recording_report import compare_markdown, compare_recordings

    doc = compare_recordings(runs["unshaped_bag"], runs["shaped_bag"])
    a, b = runs["unshaped"].main, runs["shaped"].main
    assert doc["kind"] == "planar" and doc["same_goal"]
    assert list(doc["max_joint_difference"]) == runs["model"].desc.joint_names
    want = float(np.abs(a.joints - b.joints).max())
    assert doc["max_abs_joint_difference"] == pytest.approx(want, rel=1e-12)
    assert doc["max_phi_difference_rad"] == pytest.approx(float(np.abs(a.pose[:, 2] - b.pose[:, 2]).max()),
                                                          rel=1e-12)
    assert doc["metrics"]["b"]["pre_pct"] == pytest.approx(runs["shaped"].result["metrics"]["pre_pct"])
    assert "c3_2R" in compare_markdown(doc)
    same = compare_recordings(runs["shaped_bag"], runs["shaped_bag"])
    assert same["max_abs_joint_difference"] == 0.0 and same["max_platform_difference_m"] == 0.0


def test_report_refuses_a_robot_with_other_joints(runs, tmp_path):
    from bringup_scripts.reports.recording import ReportError
    from bringup_scripts.reports.recording_report import write_report

    from pkm_msgs_py.planar import five_bar_as_planar

    other = five_bar_as_planar(load_preset("paper"), name="fb")     # a planar description of 4 joints
    with pytest.raises(ReportError, match="joint_states carry 9 joints, the robot fb has 4"):
        write_report(runs["unshaped_bag"], tmp_path / "x", robot=other, plots=False)
    with pytest.raises(ReportError, match="not the same robot"):
        from bringup_scripts.reports.recording_report import compare_recordings
        from bringup_scripts.simulation.offline_recording import record_run
        from bringup_scripts.simulation.move import simulate_move
        from bringup_scripts.simulation.runner import Scenario

        five = record_run(simulate_move(load_preset(), Scenario((0.6, 1.15), (0.62, 1.15), duration=0.05,
                                                                integrator=IntegratorSettings("rk4", 1e-3)),
                                        None), tmp_path / "five", markers_rate=None)
        compare_recordings(five, runs["unshaped_bag"])


def test_replay_publishes_every_joint_and_the_goal_pose(runs):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from bringup_scripts.graph.bag_replay import Player

    p = Player(runs["shaped_bag"], topics=["joint_states", "platform_pose"], rate=math.inf)
    got = []

    class Pub:
        def publish(self, data):
            got.append(data)

    p.publishers = {t: Pub() for t in p.topics}
    stats = p.play()
    n = len(runs["shaped"].main.t)
    assert stats.total == 2 * n
    js = [deserialize_message(b, JointState) for b in got[::2]]
    assert list(js[0].name) == runs["model"].desc.joint_names
    np.testing.assert_array_equal(np.array([m.position for m in js]),
                                  runs["model"].joint_values(runs["shaped"].main.q))
    g = Player(runs["shaped_bag"], goals_only=True)
    assert g.topics == ["/pkm/goal_pose"] and g.first_ns == 0
    from geometry_msgs.msg import PoseStamped

    (item,) = list(g._stream())
    msg = deserialize_message(item.message, PoseStamped)
    o = msg.pose.orientation
    assert (msg.pose.position.x, msg.pose.position.y) == pytest.approx(GOAL[:2], abs=1e-12)
    assert quaternion_yaw(o.x, o.y, o.z, o.w) == pytest.approx(GOAL[2], abs=1e-12)


def test_info_names_the_planar_robot(runs, capsys):
    from bringup_scripts.cli import main

    assert main(["info", str(runs["shaped_bag"])]) == 0
    out = capsys.readouterr().out
    assert "robot: 3rrr (planar, dof 3, 3 chains RRR/RRR/RRR; joints c1_0R" in out
    assert "/pkm/platform_pose" in out


# ----------------------------------------------------------------------------- markers
@pytest.mark.parametrize("preset", ["3rrr", "3prr", "3rpr"])
def test_markers_put_each_platform_joint_where_the_pose_says(preset):
    from builtin_interfaces.msg import Time
    from visualization_msgs.msg import Marker

    from pkm_msgs_py.markers import planar_mechanism_markers, planar_mechanism_points

    model = PlanarModel(load_preset(preset))
    desc = model.desc
    rng = np.random.default_rng(3)
    for _ in range(3):
        pose = (rng.uniform(-0.04, 0.04), rng.uniform(-0.04, 0.04), rng.uniform(-0.2, 0.2))
        q = model.ik(pose)
        w = model.joint_values(q)
        pts = planar_mechanism_points(desc, w)
        np.testing.assert_allclose(pts["pose"], pose, atol=1e-9)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        for ci, chain in enumerate(desc.chains):
            ax, ay = chain.attach
            want = np.array([pose[0] + c * ax - s * ay, pose[1] + s * ax + c * ay])
            np.testing.assert_allclose(pts["platform_joints"][ci], want, atol=1e-9)
        lines, plat = model.drawing(q)                   # pkm_plant's own positions of every body
        for ci in range(len(desc.chains)):
            np.testing.assert_allclose(pts["chains"][ci], lines[ci], atol=1e-12)
        np.testing.assert_allclose(pts["platform_joints"], plat, atol=1e-12)
    arr = planar_mechanism_markers(desc, w, Time(sec=1), goal=pose)
    by = {(m.ns, m.id): m for m in arr.markers}
    assert set(by) == {("links", 0), ("joints", 1), ("platform", 2), ("platform", 3), ("goal", 4)}
    outline = by["platform", 3]
    assert outline.type == Marker.LINE_STRIP and len(outline.points) == 4
    np.testing.assert_allclose([[p.x, p.y] for p in outline.points[:3]], pts["platform_joints"], atol=1e-12)
    assert len(by["links", 0].points) == 2 * sum(len(x) - 1 for x in pts["chains"])
    with pytest.raises(ValueError, match="expected 9 finite joint values"):
        planar_mechanism_points(desc, w[:-1])


def test_a_recording_without_the_description_takes_it_from_params(runs, tmp_path):
    """A recording whose metadata does not name the robot (a live one's): refused as not the
    five-bar's without --params, reported with the 3-RRR given."""
    import shutil

    import yaml

    from bringup_scripts.reports.recording import ReportError
    from bringup_scripts.reports.recording_report import write_report

    d = Path(shutil.copytree(runs["unshaped_bag"], tmp_path / "bare"))
    meta = yaml.safe_load((d / "metadata.yaml").read_text())
    custom = meta["rosbag2_bagfile_information"]["custom_data"]
    for key in ("pkm.robot", "pkm.source", "pkm.metrics", "pkm.scenario"):
        custom.pop(key)
    (d / "metadata.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(ReportError, match="has no messages with four joint positions"):
        write_report(d, tmp_path / "r0", plots=False)
    doc = write_report(d, tmp_path / "r1", robot=load_preset("3rrr"), plots=True)
    m = runs["unshaped"].result["metrics"]
    assert doc["source"] == "live" and doc["metrics"]["overshoot_pct"] == pytest.approx(m["overshoot_pct"])
    assert [Path(p).name for p in doc["plots"]] == ["platform.png"] and Path(doc["plots"][0]).stat().st_size
