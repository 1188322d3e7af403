"""The demo's moves through the lockstep graph with the default (model-based) design.

Trajectory A starts at (0.5, 0.5), in the other assembly mode than the preset's home: the
shaper takes the modes of the state it measures, so its goal is accepted, and the refined
design brings it to rest on the goal (PRE <= 1 %), as `pkm demo` shows.
"""

import pytest

from bringup_scripts.graph import scenario as graph
from bringup_scripts.simulation.trajectories import TRAJECTORIES
from pkm_msgs_py.robot import load_preset

pytestmark = pytest.mark.ros


def test_trajectory_a_from_its_own_assembly_mode_ends_at_rest_with_the_default_design():
    run, metrics = graph.run_scenario(load_preset("paper"), *TRAJECTORIES["A"], "zv", "refined", duration=1.6)
    assert metrics["pre_pct"] <= 1.0, metrics
    assert run.shaper["design"] == "refined"
