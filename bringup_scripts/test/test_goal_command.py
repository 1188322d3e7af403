"""`pkm goal --phi DEG` (degrees on the command line, a goal_pose in rad) and the goal client's
report of a planar move measured from joint vectors (no ROS graph: the arrays a graph gives)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bringup_scripts import cli
from bringup_scripts.graph.goal_client import move_report
from pkm_msgs_py.convert import pose_msg
from bringup_scripts.simulation.planar_runner import PlanarScenario, simulate_planar_move
from pkm_msgs_py import convert as cv
from pkm_msgs_py.robot import load_preset
from pkm_plant.planar_plant import joint_state
from pkm_shaper.planning import ShaperConfig
from pkm_shaper.shaper_core import pose_from_quaternion


def test_phi_is_in_degrees_on_the_command_line_and_checked(capsys):
    args = cli.build_parser().parse_args(["goal", "0.05", "0", "--phi", "8"])
    assert args.phi == 8.0
    assert cli.build_parser().parse_args(["goal", "0.05", "0"]).phi is None
    with pytest.raises(SystemExit):
        cli.main(["goal", "--help"])
    assert "DEGREES" in " ".join(capsys.readouterr().out.split())
    for bad in ("400", "nan", "eight"):
        with pytest.raises(SystemExit) as exc:
            cli.main(["goal", "0.05", "0", "--phi", bad])
        assert exc.value.code == 2
        assert "platform angle in degrees" in capsys.readouterr().err


def test_the_goal_pose_message_carries_the_yaw():
    msg = pose_msg(cv.ns_stamp(5), (0.05, -0.01, math.radians(-170)))
    o = msg.pose.orientation
    assert (msg.pose.position.x, msg.pose.position.y, msg.header.frame_id) == (0.05, -0.01, "world")
    assert pose_from_quaternion(o.x, o.y, o.z, o.w) == pytest.approx(math.radians(-170))


def test_a_planar_move_report_from_joint_vectors_is_the_offline_runs():
    """The joint vectors of an offline shaped 3-RRR move, reported as the graph's: PRE, the
    outcome and the offline comparison (max |dq| 0: the same run) as the offline runner says."""
    robot = load_preset("3rrr")
    goal = (0.05, 0.0, math.radians(8))
    cfg = ShaperConfig("zv", "all", "mean", "step")
    sc = PlanarScenario((0.0, 0.0, 0.0), goal, duration=1.5, control_rate=1000.0)
    off = simulate_planar_move(robot, sc, cfg)
    run = off.shaped
    x = np.array([joint_state(run.model, xx) for xx in run.x])
    ks = np.rint(run.t * 1000.0).astype(int)
    eff = run.efforts
    shaper = {"family": "zv", "modes": "all", "design": "mean", "profile": "step", "options": {}}
    doc = move_report(robot, ks, x, eff, {"step": 0, "t_start": 0.0}, goal, 1e-3, shaper)
    want = off.result["metrics"]
    assert doc["metrics"]["pre_pct"] == pytest.approx(want["pre_pct"], rel=1e-6)
    assert doc["offline"]["max_abs_dq_rad"] < 1e-12 and doc["offline"]["graph_was_at_rest"]
    assert doc["task_space"]["ok"] and doc["task_space"]["final"] == pytest.approx(run.pose[-1], abs=1e-12)
    assert doc["goal"] == pytest.approx(list(goal))
