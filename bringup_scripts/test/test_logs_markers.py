"""Seeing the robot: mechanism markers, the URDF of the two chains, the Foxglove layout.

The markers must agree with pkm_plant's forward kinematics (markers.py writes the same
formulas out, below pkm_plant in the package order), survive a CDR round trip, and warn
near a parallel singularity. The URDF, evaluated as robot_state_publisher would (joint
transforms chained from ``world``, mimic joints = multiplier x their joint), must put the
elbows, tips and E where the kinematics put them for the plant's absolute angles. The
shipped URDF must be the generated one of the paper preset; the Foxglove layout must be
valid JSON that names only topics the graph or its recordings have.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import Marker, MarkerArray

import bringup_scripts
from bringup_scripts.recording.recorder_core import default_topics, extra_topics
from pkm_msgs_py import markers as mk
from pkm_msgs_py.robot import load_preset
from pkm_plant.kinematics import elbows, end_effector, inverse_kinematics

ROOT = Path(bringup_scripts.__file__).resolve().parents[1]
ROBOT = load_preset("paper")
POINTS = [(0.6, 1.15), (0.7, 1.15), (0.5, 0.5), (0.2, 0.6), (0.5, 1.15)]


def _by_ns(arr: MarkerArray) -> dict[tuple[str, int], Marker]:
    return {(m.ns, m.id): m for m in arr.markers}


@pytest.mark.parametrize("point", POINTS)
def test_mechanism_points_match_the_plant_kinematics(point):
    q = inverse_kinematics(ROBOT, point)
    pts = mk.mechanism_points(ROBOT, q)
    np.testing.assert_allclose(pts["elbows"], elbows(ROBOT, q), atol=1e-14)
    np.testing.assert_allclose(pts["tips"][0], end_effector(ROBOT, q), atol=1e-14)
    np.testing.assert_allclose(pts["tips"][1], point, atol=1e-9)  # the loop is closed
    np.testing.assert_allclose(pts["bases"], ROBOT.bases)


def test_markers_build_and_survive_a_cdr_round_trip():
    q = inverse_kinematics(ROBOT, (0.6, 1.15))
    arr = mk.mechanism_markers(ROBOT, q, Time(sec=3, nanosec=5), goal=(0.7, 1.15))
    back = deserialize_message(serialize_message(arr), MarkerArray)
    assert [(m.ns, m.id, m.type, m.action) for m in back.markers] == [
        (m.ns, m.id, m.type, m.action) for m in arr.markers
    ]
    m = _by_ns(back)
    links = m[("links", 0)]
    assert links.type == Marker.LINE_LIST and len(links.points) == 8 and len(links.colors) == 8
    assert all(
        x.header.frame_id == "world" and x.header.stamp.sec == 3 and x.header.stamp.nanosec == 5
        for x in back.markers
    )
    e = end_effector(ROBOT, q)
    platform = m[("platform", 2)]
    assert platform.type == Marker.SPHERE
    assert (platform.pose.position.x, platform.pose.position.y) == pytest.approx(tuple(e), abs=1e-12)
    goal = m[("goal", 4)]
    assert goal.action == Marker.ADD and (goal.pose.position.x, goal.pose.position.y) == (0.7, 1.15)
    assert m[("warning", 5)].action == Marker.DELETE  # far from a parallel singularity
    assert all(x.pose.orientation.w == 1.0 for x in back.markers)


def test_goal_marker_added_deleted_or_left_alone():
    q = inverse_kinematics(ROBOT, (0.6, 1.15))
    assert _by_ns(mk.mechanism_markers(ROBOT, q, Time(), goal=False))[("goal", 4)].action == Marker.DELETE
    assert ("goal", 4) not in _by_ns(mk.mechanism_markers(ROBOT, q, Time()))
    assert mk.goal_marker((0.7, 1.15), Time()).action == Marker.ADD
    with pytest.raises(ValueError, match="two finite numbers"):
        mk.goal_marker((0.7, math.inf), Time())


@pytest.mark.parametrize("measure, colour", [(0.02, (0.85, 0.1, 0.1)), (0.08, (1.0, 0.6, 0.0)), (0.5, None)])
def test_singularity_warning_appears_near_the_margin(measure, colour):
    # phi2 set so that |sin(phi1 - phi2)| = measure (markers need not be on the manifold)
    q = np.array([1.0, 2.0, 2.5, 2.0 - math.asin(measure)])
    text = _by_ns(mk.mechanism_markers(ROBOT, q, Time(), margin=0.05))[("warning", 5)]
    if colour is None:
        assert text.action == Marker.DELETE
    else:
        assert text.action == Marker.ADD and text.type == Marker.TEXT_VIEW_FACING
        assert (text.color.r, text.color.g, text.color.b) == pytest.approx(colour)
        assert f"{measure:.3f}" in text.text


@pytest.mark.parametrize("bad", [[0.0, 1.0, 2.0], [0.0, math.nan, 1.0, 2.0]])
def test_bad_configuration_is_a_value_error(bad):
    with pytest.raises(ValueError, match="four finite angles"):
        mk.mechanism_markers(ROBOT, bad, Time())


# ----------------------------------------------------------------------------- URDF
def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _link_poses(urdf: str, positions: dict[str, float]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World pose (R, p) of every link, chaining the joints as robot_state_publisher does."""
    root = ET.fromstring(urdf)
    joints = {}
    for j in root.findall("joint"):
        xyz = np.array([float(v) for v in j.find("origin").get("xyz").split()])
        mimic = j.find("mimic")
        joints[j.find("child").get("link")] = (
            j.get("name"),
            j.get("type"),
            j.find("parent").get("link"),
            xyz,
            None if mimic is None else (mimic.get("joint"), float(mimic.get("multiplier"))),
        )
    poses = {"world": (np.eye(3), np.zeros(3))}

    def pose(link):
        if link not in poses:
            name, kind, parent, xyz, mimic = joints[link]
            rp, pp = pose(parent)
            angle = 0.0
            if kind != "fixed":
                angle = positions[mimic[0]] * mimic[1] if mimic else positions[name]
            poses[link] = (rp @ _rot(angle), pp + rp @ xyz)
        return poses[link]

    for link in joints:
        pose(link)
    return poses


@pytest.mark.parametrize("point", POINTS)
def test_urdf_takes_the_plants_absolute_angles(point):
    q = inverse_kinematics(ROBOT, point)
    poses = _link_poses(mk.robot_urdf(ROBOT), dict(zip(("theta1", "phi1", "theta2", "phi2"), q)))
    e = elbows(ROBOT, q)
    np.testing.assert_allclose(poses["elbow1"][1][:2], e[0], atol=1e-12)
    np.testing.assert_allclose(poses["elbow2"][1][:2], e[1], atol=1e-12)
    np.testing.assert_allclose(poses["platform"][1][:2], end_effector(ROBOT, q), atol=1e-12)
    np.testing.assert_allclose(poses["tip2"][1][:2], point, atol=1e-9)
    for j in (1, 2):  # the elbow frames do not rotate: the distal links turn by absolute phi
        np.testing.assert_allclose(poses[f"elbow{j}"][0], np.eye(3), atol=1e-12)


def test_urdf_structure():
    root = ET.fromstring(mk.robot_urdf(ROBOT))
    joints = {j.get("name"): j for j in root.findall("joint")}
    movable = {n for n, j in joints.items() if j.get("type") != "fixed" and j.find("mimic") is None}
    assert movable == {"theta1", "phi1", "theta2", "phi2"}
    assert {n: joints[n].find("mimic").get("joint") for n in ("elbow1_unwind", "elbow2_unwind")} == {
        "elbow1_unwind": "theta1",
        "elbow2_unwind": "theta2",
    }
    links = {link.get("name") for link in root.findall("link")}
    assert {"world", "platform", "tip2", "proximal1", "distal2"} <= links
    assert len(links) == len(joints) + 1  # a tree rooted at world
    mass = {
        link.get("name"): float(link.find("inertial/mass").get("value"))
        for link in root.findall("link")
        if link.find("inertial") is not None
    }
    assert mass["platform"] == ROBOT.mp and mass["proximal1"] == ROBOT.m1 and mass["distal2"] == ROBOT.m2


def test_shipped_urdf_is_the_generated_one_of_the_paper_preset():
    shipped = (ROOT / "urdf" / "fivebar.urdf").read_text()
    assert shipped == mk.robot_urdf(load_preset("paper")), (
        "regenerate it: pkm urdf -o bringup_scripts/urdf/fivebar.urdf"
    )


# ----------------------------------------------------------------------------- Foxglove
def test_foxglove_layout_names_existing_topics_and_panels():
    layout = json.loads((ROOT / "foxglove" / "pkm_layout.json").read_text())
    config = layout["configById"]
    assert {k.split("!")[0] for k in config} >= {"3D", "Plot", "Tab"}
    # live topics, and those only offline recordings carry (energy)
    known = set(default_topics("/pkm")) | {f"/pkm/{t}" for t in extra_topics()}
    assert set(config["3D!pkm"]["topics"]) <= known
    for key, panel in config.items():
        for path in panel.get("paths", []):
            assert path["value"].split(".")[0] in known, (key, path["value"])
    panels = set()

    def walk(node):
        if isinstance(node, str):
            panels.add(node)
        elif isinstance(node, dict):
            walk(node["first"])
            walk(node["second"])

    walk(layout["layout"])
    for tab in config["Tab!plots"]["tabs"]:
        walk(tab["layout"])
    assert panels <= set(config), panels - set(config)


def test_pkm_urdf_writes_the_description_s_urdf(tmp_path, capsys):
    from bringup_scripts.cli import main

    from bringup_scripts.identification.calibration import write_params_file
    from pkm_msgs_py.robot import load_params_file

    params = write_params_file(tmp_path / "heavier.yaml", load_preset("paper").replace(mp=0.8))
    assert main(["urdf", "--params", str(params), "-o", str(tmp_path / "h.urdf")]) == 0
    heavier = load_params_file(params)
    assert heavier.mp == 0.8
    assert (tmp_path / "h.urdf").read_text() == mk.robot_urdf(heavier)
    assert main(["urdf"]) == 0
    assert capsys.readouterr().out == (ROOT / "urdf" / "fivebar.urdf").read_text()
