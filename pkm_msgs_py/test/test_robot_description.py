"""The robot description: the `paper` preset as the design fixes it, and validation that names
the bad key and value."""

import math

import pytest
import yaml

from pkm_msgs_py.robot import (RobotDescription, RobotDescriptionError, from_flat, load_params_file,
                               load_preset, preset_path)


def test_paper_preset_is_the_corrected_table_one():
    r = load_preset("paper")
    assert r.name == "paper"
    assert (r.L1, r.L2, r.lc1, r.lc2) == (0.65, 0.70, 0.325, 0.35)
    assert (r.m1, r.m2, r.J1, r.J2, r.mp, r.platform_inertia) == (0.1, 0.1, 0.04, 0.12, 0.5, 0.0)
    assert r.base1 == (1.0, 0.0) and r.base2 == (0.5, 0.87)
    assert r.kp == (50.0, 50.0) and r.kd == (1.0, 1.0)
    assert r.working_mode == (-1, 1) and r.home == (0.6, 1.15)
    assert all(math.isinf(t) for t in r.tau_max)


def test_preset_file_is_a_ros2_params_file():
    doc = yaml.safe_load(preset_path("paper").read_text())
    params = doc["/**"]["ros__parameters"]
    assert set(params) == {"robot", "control", "limits", "shaper"}
    assert params["shaper"]["design"] == "refined"      # the model-based design is the default


def test_flat_round_trip():
    r = load_preset()
    assert from_flat(r.to_flat()) == r


@pytest.mark.parametrize("key,value,match", [
    ("robot.m1", -0.1, r"robot.m1 = -0.1: masses and inertias"),
    ("robot.L1", 0.0, r"robot.L1 = 0.0: a link length"),
    ("robot.L2", float("nan"), r"robot.L2 = nan"),
    ("robot.lc1", 0.9, r"robot.lc1 = 0.9: the mass centre must lie on the link"),
    ("robot.base2", [4.0, 0.0], r"robot.base2 = \(4.0, 0.0\): the bases are 3 m apart"),
    ("robot.working_mode", [0, 1], r"robot.working_mode = \(0, 1\): each entry must be -1 or \+1"),
    ("robot.home", [3.0, 3.0], r"robot.home = \(3.0, 3.0\): not reachable by chain 1"),
    ("control.kp", [50.0], r"control.kp = \[50.0\]: expected a list of two numbers"),
    ("control.kd", [-1.0, 1.0], r"control.kd = \(-1.0, 1.0\): expected two finite gains"),
    ("control.tau_max", [0.0, 1.0], r"control.tau_max = \(0.0, 1.0\)"),
    ("limits.min_parallel_sin", 1.5, r"limits.min_parallel_sin = 1.5"),
    ("robot.foo", 1.0, r"robot.foo = 1.0: unknown parameter"),
    ("robot.m2", "heavy", r"robot.m2 = 'heavy': expected a number"),
])
def test_bad_values_are_named(key, value, match):
    flat = load_preset().to_flat()
    flat[key] = value
    with pytest.raises(RobotDescriptionError, match=match):
        from_flat(flat)


def test_params_file_errors_name_the_file(tmp_path):
    with pytest.raises(RobotDescriptionError, match="params file .*nope.yaml"):
        load_params_file(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: [unclosed\n")
    with pytest.raises(RobotDescriptionError, match="not valid YAML"):
        load_params_file(bad)
    ok = tmp_path / "light.yaml"
    ok.write_text("/**:\n  ros__parameters:\n    robot:\n      mp: 0.25\n    shaper:\n      family: zv\n")
    r = load_params_file(ok)
    assert r.mp == 0.25 and r.L1 == 0.65


def test_unknown_preset():
    with pytest.raises(RobotDescriptionError, match="preset = 'nope'"):
        load_preset("nope")


def test_description_is_validated_on_replace():
    with pytest.raises(RobotDescriptionError, match="mp"):
        RobotDescription().replace(mp=-1.0)


def test_params_file_with_friction_reads_and_a_mixed_list_is_named(tmp_path):
    """The friction keys pass the params-file loader; a list like [0.01, 0, 0.03, 0], which
    rcl refuses (one type per list), is named before rclpy sees it."""
    from pkm_msgs_py.topics import params_file_problem
    ok = tmp_path / "rough.yaml"
    ok.write_text("/**:\n  ros__parameters:\n    robot:\n      friction_viscous: [0.01, 0.02, 0.03, 0.04]\n"
                  "      friction_coulomb: [0.01, 0.0, 0.03, 0.0]\n      friction_velocity_eps: 0.002\n")
    r = load_params_file(ok)
    assert r.friction_viscous == (0.01, 0.02, 0.03, 0.04) and r.friction_coulomb == (0.01, 0.0, 0.03, 0.0)
    assert r.friction_velocity_eps == 0.002
    assert params_file_problem(["--params-file", str(ok)]) is None
    mixed = tmp_path / "mixed.yaml"
    mixed.write_text(ok.read_text().replace("[0.01, 0.0, 0.03, 0.0]", "[0.01, 0, 0.03, 0]"))
    assert load_params_file(mixed).friction_coulomb == (0.01, 0.0, 0.03, 0.0)
    assert params_file_problem(["--params-file", str(mixed)]) == (
        f"--params-file {mixed}: robot.friction_coulomb = [0.01, 0, 0.03, 0]: integers and floats in one "
        "list (a ROS 2 parameter list has one type; write 0.0 for 0)")
