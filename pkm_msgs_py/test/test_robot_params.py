"""The robot description from a node's parameters (declare_robot) and the joints of its messages."""

import math
import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from pkm_msgs_py import convert as cv  # noqa: E402
from pkm_msgs_py.planar import PlanarDescription  # noqa: E402
from pkm_msgs_py.robot import RobotDescription, load_preset, preset_path  # noqa: E402
from pkm_msgs_py.robot_params import (FIVE_BAR_LAYOUT, layout_of, planar_flat_for_ros,  # noqa: E402
                                      planar_parameter_names)


@pytest.fixture(scope="module")
def context():
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx, domain_id=99)
    yield ctx
    ctx.try_shutdown()


_count = [0]


def _node(context, params_file=None, overrides=None):
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    _count[0] += 1
    args = ["--ros-args", "--params-file", str(params_file)] if params_file else None
    return Node(f"robot_params_{_count[0]}", context=context, cli_args=args,
                parameter_overrides=[Parameter(k, value=v) for k, v in (overrides or {}).items()])


def _yaml_file(tmp_path, flat):
    """A params file of a flat mapping (nested sections, as a user writes it)."""
    import yaml
    doc: dict = {}
    for k, v in flat.items():
        *secs, last = k.split(".")
        d = doc
        for s in secs:
            d = d.setdefault(s, {})
        d[last] = v
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": doc}}))
    return path


def test_five_bar_is_the_default_kind_and_unchanged(context):
    node = _node(context)
    try:
        robot = cv.declare_robot(node)
        assert isinstance(robot, RobotDescription) and robot == RobotDescription()
        assert node.get_parameter("robot.kind").value == "five_bar"
        assert layout_of(robot) == FIVE_BAR_LAYOUT
    finally:
        node.destroy_node()


@pytest.mark.parametrize("preset", ["3rrr", "3prr", "3rpr"])
def test_planar_preset_file_gives_the_preset(context, preset):
    node = _node(context, preset_path(preset))
    try:
        robot = cv.declare_robot(node)
        assert isinstance(robot, PlanarDescription)
        assert robot == load_preset(preset)
        names = {n for n in node._parameters if n.startswith(("robot.", "control.", "limits."))}
        assert names <= planar_parameter_names([c.name for c in robot.chains])
        assert "robot.c3.lengths" in names
    finally:
        node.destroy_node()


def test_travel_is_flat_in_ros_and_read_back_as_pairs(context, tmp_path):
    robot = load_preset("3prr")
    robot = robot.replace_chain(0, travel=((-0.5, 0.6),))
    flat = planar_flat_for_ros(robot.to_flat())
    assert flat["robot.c1.travel"] == [-0.5, 0.6]
    node = _node(context, _yaml_file(tmp_path, flat))
    try:
        got = cv.declare_robot(node)
        assert got == robot and got.chains[0].travel == ((-0.5, 0.6),)
    finally:
        node.destroy_node()


@pytest.mark.parametrize("key, value, match", [
    ("robot.c2.lengths", [0.3], r"robot\.c2\.lengths = \[0\.3\]"),
    ("robot.c1.actuated", 2, r"robot\.c1\.actuated = 2"),
    ("control.kp", [16.0, 16.0], r"control\.kp = \[16\.0, 16\.0\]"),
    ("robot.c1.joints", ["R", "X", "R"], r"robot\.c1\.joints"),
    ("robot.c1.lengths", "long", r"robot\.c1\.lengths = 'long'"),
])
def test_a_bad_planar_value_is_one_line_naming_the_key(context, key, value, match):
    flat = dict(load_preset("3rrr").to_flat(), **{key: value})
    node = _node(context, overrides=flat)
    try:
        with pytest.raises(cv.ParameterError, match=match) as exc:
            cv.declare_robot(node)
        assert "\n" not in str(exc.value)
    finally:
        node.destroy_node()


def test_planar_without_chains_says_so(context):
    node = _node(context, overrides={"robot.kind": "planar", "robot.dof": 3})
    try:
        with pytest.raises(cv.ParameterError, match="robot.chains: missing"):
            cv.declare_robot(node)
    finally:
        node.destroy_node()


def test_an_integer_for_a_float_key_is_taken_as_that_float(context, tmp_path):
    path = tmp_path / "r.yaml"
    text = preset_path("3rrr").read_text().replace("base_angle: 0.0", "base_angle: 0").replace(
        "platform: {mass: 0.6,", "platform: {mass: 1,")
    path.write_text(text)
    node = _node(context, path)
    try:
        robot = cv.declare_robot(node)
        assert robot.platform_mass == 1.0 and robot.chains[0].base_angle == 0.0
    finally:
        node.destroy_node()


# ---------------------------------------------------------------------------- messages
def test_five_bar_messages_are_todays():
    stamp = cv.step_stamp(7, 1e-3)
    x = np.arange(8.0) / 10
    m = cv.joint_state_msg(stamp, x, (1.0, 0.0, 2.0, 0.0))
    assert list(m.name) == ["theta1", "phi1", "theta2", "phi2"] and m.header.frame_id == "world"
    assert list(m.position) == x[:4].tolist() and list(m.velocity) == x[4:].tolist()
    np.testing.assert_array_equal(cv.state_from_msg(m), x)
    r = cv.reference_msg(stamp, (0.1, 0.2), (0.0, 0.3))
    assert list(r.name) == ["theta1", "theta2"]
    e = cv.effort_msg(stamp, (1.5, -2.0))
    assert list(e.name) == ["theta1", "theta2"] and list(cv.effort_from_msg(e)) == [1.5, -2.0]


def test_planar_messages_carry_every_joint_and_the_actuated_ones():
    robot = load_preset("3prr")
    lay = layout_of(robot)
    assert lay.names == ("c1_0P", "c1_1R", "c1_2R", "c2_0P", "c2_1R", "c2_2R", "c3_0P", "c3_1R", "c3_2R")
    assert lay.actuated == ("c1_0P", "c2_0P", "c3_0P") and lay.actuated_index == (0, 3, 6)
    stamp = cv.step_stamp(3, 1e-3)
    x = np.linspace(-1, 1, 18)
    m = cv.joint_state_msg(stamp, x, np.arange(9.0), layout=lay)
    np.testing.assert_array_equal(cv.state_from_msg(m, lay), x)
    r, rd = cv.reference_from_msg(cv.reference_msg(stamp, [1, 2, 3], [4, 5, 6], layout=lay), lay)
    assert r.tolist() == [1, 2, 3] and rd.tolist() == [4, 5, 6]
    assert cv.effort_from_msg(cv.effort_msg(stamp, [7, 8, 9], layout=lay), lay).tolist() == [7, 8, 9]
    # a five-bar message to a planar reader, and the other way round: refused, naming both
    with pytest.raises(cv.MessageError, match=r"joint names \['theta1', 'phi1'"):
        cv.state_from_msg(cv.joint_state_msg(stamp, np.zeros(8), np.zeros(4)), lay)
    with pytest.raises(cv.MessageError, match="position has 2 entries, expected 3"):
        cv.reference_from_msg(_short_reference(stamp, lay), lay)
    line = layout_of(load_preset("3rrr")).mismatch(["theta1", "phi1", "theta2", "phi2"])
    assert line == ("joint_states: joint names ['theta1', 'phi1', 'theta2', 'phi2'], the description "
                    "(3rrr) has ['c1_0R', 'c1_1R', 'c1_2R', 'c2_0R', 'c2_1R', 'c2_2R', 'c3_0R', 'c3_1R', "
                    "'c3_2R']")
    assert layout_of(robot).mismatch(lay.names) is None


def _short_reference(stamp, lay):
    from sensor_msgs.msg import JointState
    m = JointState(name=list(lay.actuated), position=[1.0, 2.0], velocity=[0.0, 0.0, 0.0])
    m.header.stamp = stamp
    return m


def test_platform_pose_is_the_yaw_quaternion():
    m = cv.pose_msg(cv.step_stamp(1, 1e-3), (0.1, -0.2, 0.3))
    q = m.pose.orientation
    assert (m.pose.position.x, m.pose.position.y, m.pose.position.z) == (0.1, -0.2, 0.0)
    assert q.x == 0 and q.y == 0 and math.isclose(2 * math.atan2(q.z, q.w), 0.3, abs_tol=1e-15)
    assert cv.pose_msg(cv.step_stamp(1, 1e-3), (0.1, 0.2)).pose.orientation.w == 1.0


def test_planar_topics_are_named():
    from pkm_msgs_py import topics as tp
    assert tp.PLATFORM_POSE == "platform_pose" and tp.GOAL_POSE == "goal_pose"
    assert tp.PLANAR_TOPICS[tp.PLATFORM_POSE][0] == "geometry_msgs/msg/PoseStamped"



def test_mismatch_watch_refuses_another_robot_logs_once_and_reports_error():
    from diagnostic_msgs.msg import DiagnosticStatus
    logged = []
    w = cv.MismatchWatch(layout_of(load_preset("3rrr")), logged.append)
    assert not w.refuses([f"{c}_{k}R" for c in ("c1", "c2", "c3") for k in range(3)])
    assert w.status(DiagnosticStatus.OK, "following") == (DiagnosticStatus.OK, "following")
    assert w.refuses(["theta1", "phi1", "theta2", "phi2"]) and w.refuses(["theta1", "theta2"], "reference")
    assert w.count == 2 and len(logged) == 1 and logged[0].startswith("joint_states: joint names ['theta1'")
    level, text = w.status(DiagnosticStatus.OK, "following")
    assert level == 2 and text == w.line
    cv.status_msg("c", level, text)                     # a level the status message takes
