"""The shaper's settings as one typed object (pkm_shaper.shaper_params): its table of
parameters, the checks of ShaperSettings.from_values, and the node declaring the same table."""

from __future__ import annotations

import re

import pytest

from pkm_msgs_py.errors import ParameterError
from pkm_msgs_py.param_spec import ParamSpec
from pkm_msgs_py.robot import load_preset
from pkm_shaper.model_based import RefineSettings
from pkm_shaper.planning import ShaperConfig
from pkm_shaper.shaper_params import DEFAULTS, SETTINGS, ShaperSettings, goal_box, parameters

ROBOT = load_preset("paper")


@pytest.mark.parametrize("key,value,needle", [
    ("shaper.v_tol", 0.9, "shaper.v_tol = 0.9: outside [0.0001, 0.5]"),
    ("shaper.design_max_evaluations", 0, "shaper.design_max_evaluations = 0: outside [1, 10000]"),
    ("shaper.design_max_evaluations", 2.5, "shaper.design_max_evaluations = 2.5: expected a int"),
    ("shaper.design_budget_ms", float("nan"), "shaper.design_budget_ms = nan: outside"),
    ("shaper.family", "zz", "shaper.family = 'zz': expected one of none, zv"),
    ("shaper.check_modes", 1, "shaper.check_modes = 1: expected a bool"),
    ("graph.control_rate", "fast", "graph.control_rate = 'fast': expected a float"),
    ("shaper.goal_bounds", [1.0, 1.0, 0.0, 0.0], "shaper.goal_bounds = [1.0, 1.0, 0.0, 0.0]: expected"),
    ("shaper.profile", "ramp:x", "shaper.profile: profile = 'ramp:x'"),
    ("shaper.profile", "multistep:2", "shaper.profile: profile = 'multistep:2': the refined design takes"),
    ("shaper.bogus", 1, "shaper.bogus = 1: not a parameter of the shaper"),
])
def test_a_bad_value_is_one_error_naming_the_parameter_and_the_value(key, value, needle):
    with pytest.raises(ParameterError, match=re.escape(needle)) as info:
        ShaperSettings.from_values(ROBOT, {key: value})
    assert "\n" not in str(info.value)


def test_the_defaults_are_the_tables_and_build_the_planners_settings():
    s = ShaperSettings.from_values(ROBOT, {})
    assert dict(s.values) == {**DEFAULTS, "shaper.goal_bounds": goal_box(ROBOT)}
    assert s.config == ShaperConfig("zv", "all", "refined", "step")
    assert s.refine == RefineSettings(max_evaluations=60, lead_s=0.04, budget_ms=None)
    assert s.refine == RefineSettings()             # the planner's default budget is the node's
    assert s.h == 1e-3 and s.goal_bounds == tuple(goal_box(ROBOT)) and s.check_modes and not s.rviz_topics
    # the EI family and SI get the tolerance; realtime makes the budget a wall-clock limit too
    ei = ShaperSettings.from_values(ROBOT, {"shaper.family": "ei", "shaper.v_tol": 0.1,
                                            "plant.mode": "realtime", "shaper.design_budget_ms": 25})
    assert ei.config.options == {"v_tol": 0.1} and ei.refine.budget_ms == 25.0 and ei.refine.lead_s == 0.025


def test_a_change_keeps_the_other_values_and_is_checked():
    s = ShaperSettings.from_values(ROBOT, {"shaper.family": "zvd", "shaper.settle_time": 0.5})
    t = s.changed(ROBOT, {"shaper.design": "mean"})
    assert (t.config.family, t.config.design, t.settle_time) == ("zvd", "mean", 0.5)
    with pytest.raises(ParameterError, match="shaper.modes = 'both'"):
        s.changed(ROBOT, {"shaper.modes": "both"})
    assert s.config.design == "refined"                 # frozen: the old settings are unchanged


def test_the_table_gives_every_parameter_a_description_and_every_number_a_range():
    specs = parameters(ROBOT)
    assert len({s.name for s in specs}) == len(specs) == len(DEFAULTS) + 1
    for s in specs:
        assert s.description, s.name
        if isinstance(s.default, (int, float)) and not isinstance(s.default, bool):
            assert s.range is not None and s.range[0] <= s.default <= s.range[1], s.name
    assert set(SETTINGS) == {s.name for s in specs if not s.read_only}
    assert "shaper.family" in SETTINGS and "graph.control_rate" not in SETTINGS


def test_the_node_declares_the_same_table_and_gets_its_defaults():
    import rclpy
    from rclpy.context import Context

    from pkm_msgs_py import convert as cv
    ctx = Context()
    rclpy.init(args=[], context=ctx)
    try:
        node = rclpy.create_node("shaper_params_test", context=ctx)
        declared = cv.declare_parameters(node, parameters(ROBOT))
        assert ShaperSettings.from_values(ROBOT, declared) == ShaperSettings.from_values(ROBOT, {})
        d = node.describe_parameters(["shaper.v_tol"])[0]
        assert d.floating_point_range[0].to_value == 0.5 and "residual vibration" in d.description
        node.destroy_node()
    finally:
        ctx.try_shutdown()


def test_param_spec_value_takes_an_integer_for_a_float_and_refuses_a_bool_for_an_integer():
    f = ParamSpec("a.f", 1.0, "f", (0.0, 10.0))
    assert f.value(3) == 3.0 and isinstance(f.value(3), float)
    with pytest.raises(ParameterError, match="a.i = True: expected a int"):
        ParamSpec("a.i", 1, "i", (0, 10)).value(True)
    import array
    assert ParamSpec("a.l", [0.0, 1.0], "l").value([1, 2]) == [1.0, 2.0]
    assert ParamSpec("a.l", [0.0, 1.0], "l").value(array.array("d", [0.5, 2])) == [0.5, 2.0]
    with pytest.raises(ParameterError, match="a.l = 'ab': expected a list"):
        ParamSpec("a.l", [0.0, 1.0], "l").value("ab")
