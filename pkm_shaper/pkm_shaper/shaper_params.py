"""The shaper node's parameters (besides the robot description every node declares)."""

from pkm_msgs_py import convert as cv
from pkm_shaper.planning import DESIGNS, FAMILIES, MODE_SETS


def parameters(robot):
    P, reach = cv.ParamSpec, robot.L1 + robot.L2
    b = robot.bases
    box = [float(b[:, 0].min() - reach), float(b[:, 1].min() - reach),
           float(b[:, 0].max() + reach), float(b[:, 1].max() + reach)]
    return (P("graph.control_rate", 1000.0, "control rate of the graph (Hz)", (1.0, 1e4)),
            P("plant.mode", "lockstep", "stepping of the graph: the design's wall-clock budget "
              "applies in realtime", choices=("lockstep", "realtime")),
            P("shaper.family", "zv", "shaper family", read_only=False, choices=FAMILIES),
            P("shaper.modes", "all", "modes to cancel", read_only=False, choices=MODE_SETS),
            P("shaper.design", "refined", "where the poles come from (refined: the mean design "
              "adjusted on the model from the measured state)", read_only=False, choices=DESIGNS),
            P("shaper.design_max_evaluations", 60, "refined design: predictions per goal at most "
              "(deterministic)", (1, 10000), read_only=False),
            P("shaper.design_budget_ms", 40.0, "refined design: time from the goal to its first "
              "impulse (ms of the graph's time); in realtime also its wall-clock limit",
              (1.0, 2000.0), read_only=False),
            P("shaper.profile", "step", "unshaped reference: step, multistep:N or ramp:T", read_only=False),
            P("shaper.v_tol", 0.05, "tolerable residual vibration of EI and SI", (1e-4, 0.5),
              read_only=False),
            P("shaper.max_goal_rate", 10.0, "goals accepted per second; more are a flood", (0.1, 1000.0)),
            P("shaper.goal_tolerance", 5e-4, "done: E within max(this, 2 % of the move) of the goal (m)",
              (1e-6, 1.0)),
            P("shaper.settle_time", 0.2, "done: E in the goal band for this long (s)", (0.0, 60.0)),
            P("shaper.move_timeout", 10.0, "failed: E not settled this long after the command ended (s)",
              (0.1, 3600.0)),
            P("shaper.goal_bounds", box, "goals outside [xmin, ymin, xmax, ymax] are out of range (m)"),
            P("shaper.check_modes", True, "refuse a goal (mode_change) whose move the model predicts to end "
              "in another assembly or working mode", read_only=False),
            P("shaper.rviz_topics", False, "also take goals from RViz's /clicked_point (Publish Point) and "
              "/goal_pose (2D Goal Pose)"))
