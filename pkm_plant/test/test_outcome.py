"""task_space_outcome: a move's success judged where the platform is, in the goal's modes."""

import numpy as np
import pytest

from pkm_msgs_py.robot import load_preset
from pkm_plant.health import modes_of
from pkm_plant.kinematics import forward_kinematics, inverse_kinematics
from pkm_plant.outcome import GOAL_TOLERANCE_M, goal_band_m, tail_motion_m, task_space_outcome

ROBOT = load_preset("paper")
START, GOAL = (0.6, 1.15), (0.7, 1.15)           # trajectory B: band 2 mm


def test_on_the_goal_in_its_modes_is_ok():
    q = inverse_kinematics(ROBOT, GOAL)
    oc = task_space_outcome(ROBOT, q, GOAL, START)
    assert oc["ok"] and oc["verdict"] == "ok" and not oc["failed"] and oc["mode_ok"] and oc["in_band"]
    assert oc["final_error_m"] < 1e-12 and oc["band_m"] == pytest.approx(0.002)
    assert oc["modes"] == oc["modes_expected"] == list(modes_of(q))


def test_the_actuated_joints_on_target_in_the_other_assembly_mode_is_failed_with_the_distance():
    """What the residual energy cannot see: same actuated angles, the platform on the other branch."""
    q = inverse_kinematics(ROBOT, GOAL)
    other = forward_kinematics(ROBOT, q[0], q[2], -int(modes_of(q)[0]))
    oc = task_space_outcome(ROBOT, other, GOAL, START, modes_of(q), tail_motion=0.0)
    assert oc["failed"] and not oc["ok"] and not oc["mode_ok"]
    assert oc["final_error_m"] > 0.1
    assert oc["why"].startswith("ended in the other assembly mode") and " m from the goal" in oc["why"]


@pytest.mark.parametrize("moving, verdict", [(None, "failed"), (0.0, "failed"), (0.004, "not_settled")])
def test_off_the_goal_in_its_modes_is_failed_at_rest_and_not_settled_while_moving(moving, verdict):
    off = (GOAL[0] + 0.003, GOAL[1])            # 3 mm off, outside the 2 mm band
    q = inverse_kinematics(ROBOT, off)
    oc = task_space_outcome(ROBOT, q, GOAL, START, tail_motion=moving)
    assert oc["mode_ok"] and not oc["in_band"] and not oc["ok"]
    assert oc["verdict"] == verdict and oc["final_error_m"] == pytest.approx(0.003, abs=1e-9)
    assert "3 mm from the goal" in oc["why"]


def test_a_tiny_move_has_the_absolute_tolerance_as_its_band():
    start = (GOAL[0] - 0.001, GOAL[1])          # 1 mm move: 2 % would be 20 µm
    assert goal_band_m(GOAL, start) == GOAL_TOLERANCE_M
    q = inverse_kinematics(ROBOT, (GOAL[0] + 0.0004, GOAL[1]))
    assert task_space_outcome(ROBOT, q, GOAL, start)["ok"]


def test_tail_motion_is_the_largest_distance_from_the_last_sample_over_the_last_second():
    t = np.linspace(0.0, 3.0, 301)
    ee = np.column_stack([np.where(t < 1.5, 1.0, 0.0) + 0.01 * (3.0 - t), np.zeros_like(t)])
    assert tail_motion_m(t, ee) == pytest.approx(0.01)
