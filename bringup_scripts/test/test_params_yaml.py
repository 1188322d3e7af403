"""bringup_scripts.params_yaml, the one writer of params files: what it writes reads back as written."""

import math

import numpy as np
import pytest
import yaml

from bringup_scripts.params_yaml import params_text, yaml_value


def test_values_read_back_as_they_were():
    values = [0.1, 1e-300, 2.5e-5, math.inf, -math.inf, True, False, 3, "zv", "true", "1.5", [1.0, -2.5],
              (-1, 1), np.float64(0.325), np.int64(7)]
    for v in values:
        back = yaml.safe_load(f"x: {yaml_value(v)}")["x"]
        want = list(v) if isinstance(v, tuple) else v
        assert back == want and type(back) is type(want if not isinstance(v, np.generic) else v.item()), v
    assert yaml_value([1.0, 2.0], sep=",") == "[1.0,2.0]"            # pkm up's -p key:=value form
    assert yaml_value(math.inf) == ".inf" and yaml_value(0.1) == "0.1"


def test_a_params_file_of_nested_sections_with_notes():
    sections = {"robot": {"m1": 0.1, "home": [0.6, 1.15]}, "shaper": {"family": "zv", "limits": {"a": 1}}}
    text = params_text(sections, header=["made here", ""], notes={"robot": {"m1": "kg, nominal"}})
    assert text.startswith("# made here\n#\n/**:\n  ros__parameters:\n    robot:\n")
    assert "      m1: 0.1" in text and text.split("m1: 0.1")[1].lstrip().startswith("# kg, nominal")
    doc = yaml.safe_load(text)["/**"]["ros__parameters"]
    assert doc == sections


@pytest.mark.parametrize("preset", ["paper", "3rrr", "3prr", "3rpr"])
def test_a_robots_params_file_reads_back_exactly_with_its_sensors(tmp_path, preset):
    """robot_params_text: the one writer of a robot's file (calibration, campaigns, the graph)."""
    from bringup_scripts.params_yaml import robot_params_text
    from pkm_msgs_py.robot import load_params_file, load_preset
    from pkm_plant.sensor import SensorSettings, load_sensor_settings

    robot = load_preset(preset)
    if preset == "paper":
        robot = robot.replace(mp=0.1 + 0.2, friction_viscous=(1e-05, 0.0, 0.02, 0.0))
    sensor = SensorSettings(2e-5, 1.0 / 3, 7)
    f = tmp_path / "r.yaml"
    f.write_text(robot_params_text(robot, sensor))
    assert load_params_file(f).to_flat() == robot.to_flat()
    assert load_sensor_settings(f) == sensor
