"""One scenario on a graph composed in this process (its own ROS domain): a move to a goal,
recorded if asked, its metrics against the offline runner's (the demo, the graph tests)."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from bringup_scripts.graph.bringup import compose, ros_arguments
from bringup_scripts.graph.goal_client import (graph_run_result, move_report, planar_graph_run,
                                               shaper_listens, states_arrays)
from bringup_scripts.params_yaml import robot_params_text


# ----------------------------------------------------------------------------- run_scenario
def params_file_of(robot, directory) -> Path:
    """``robot`` as the params file ``robot.yaml`` in ``directory`` (what the composed nodes read)."""
    path = Path(directory) / "robot.yaml"
    path.write_text(robot_params_text(robot))
    return path


def run_scenario(robot, start, goal, family: str = "zv", design: str = "mean", duration: float = 6.0,
                 record_dir=None, *, modes: str = "all", profile: str = "step", control_rate: float = 1000.0,
                 executor: str = "events", timeout: float = 600.0):
    """One move through a lockstep graph composed in this process: (RunResult, metrics).

    The goal is sent once the graph runs; the result starts (t = 0) at the sample where the
    shaper applied it and lasts ``duration`` s. ``record_dir``: also record the graph
    (bringup_scripts.graph.recorder_node), if given. A planar robot (``robot.kind: planar``):
    start and goal are poses (x, y[, phi], m and rad), the goal goes out on goal_pose and the
    result is a planar_runner.PlanarRunResult.
    """
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PointStamped, PoseStamped
    from sensor_msgs.msg import JointState

    from pkm_msgs_py import convert as cv
    from pkm_msgs_py import topics as tp
    ns = "/pkm"
    with tempfile.TemporaryDirectory() as tmp:
        ros_args = ros_arguments(params_file_of(robot, tmp), ns, {
            "plant.mode": "lockstep", "plant.initial_position": list(start),
            "graph.control_rate": control_rate, "shaper.family": family, "shaper.modes": modes,
            "shaper.design": design, "shaper.profile": profile})
        ctx, ex, nodes = compose(ros_args, executor, domain_id=_private_domain())
    import rclpy
    from rclpy.logging import LoggingSeverity
    for n in nodes:                                      # the caller prints its own progress
        n.get_logger().set_level(LoggingSeverity.WARN)
    h = 1.0 / control_rate
    drv = rclpy.create_node("pkm_scenario", namespace=ns, context=ctx)
    states, answers, recorder = [], [], None
    drv.create_subscription(JointState, tp.JOINT_STATES, states.append, tp.STREAM_QOS)
    drv.create_subscription(DiagnosticStatus, tp.GOAL_STATUS, lambda m: answers.append(cv.status_values(m)),
                            tp.GOAL_STATUS_QOS)
    planar = getattr(robot, "kind", "five_bar") == "planar"
    pub = (drv.create_publisher(PoseStamped, tp.GOAL_POSE, tp.GOAL_QOS) if planar else
           drv.create_publisher(PointStamped, tp.GOAL, tp.GOAL_QOS))
    ex.add_node(drv)
    deadline = time.monotonic() + timeout
    try:
        if record_dir is not None:
            from bringup_scripts.graph.recorder_process import start_recorder
            recorder = start_recorder(record_dir, namespace=ns, executor=ex, context=ctx, robot=robot)

        def spin_until(cond, what):
            while not cond():
                if time.monotonic() > deadline:
                    raise RuntimeError(f"run_scenario: no {what} within {timeout:g} s")
                ex.spin_once(timeout_sec=0.1)
        spin_until(lambda: states and shaper_listens(drv, pub), "running graph")
        pub.publish(cv.pose_msg(cv.ns_stamp(1), goal) if planar else cv.point_msg(cv.ns_stamp(1), goal))
        spin_until(lambda: any(a["state"] in ("started", "rejected") for a in answers), "answer to the goal")
        started = next(a for a in answers if a["state"] in ("started", "rejected"))
        if started["state"] == "rejected":
            raise ValueError(f"goal {tuple(goal)} rejected: {started['reason']}: {started.get('why')}")
        k_end = int(started["step"]) + int(round(duration / h))
        spin_until(lambda: cv.step_index(states[-1].header.stamp, h) >= k_end, "end of the run")
    finally:
        if recorder is not None:
            # let the recorder take the last states too (it is another subscriber), bounded
            end = time.monotonic() + 1.0
            topic = f"{ns}/{tp.JOINT_STATES}"
            while (recorder.node is not None and time.monotonic() < end
                   and recorder.node.writer.message_counts.get(topic, 0) < len(states)):
                ex.spin_once(timeout_sec=0.05)
            recorder.stop()
        for n in nodes + [drv]:
            n.destroy_node()
        ctx.try_shutdown()
    ks, x, eff = states_arrays(states, h, robot)
    sel = ks <= k_end
    shaper = {"family": family, "modes": modes, "design": design, "profile": profile, "options": {}}
    doc = move_report(robot, ks[sel], x[sel], eff[sel], started, goal, h,
                      shaper if family != "none" else None)
    run = (planar_graph_run if planar else graph_run_result)(robot, ks[sel], x[sel], eff[sel],
                                                             int(started["step"]), h, goal)
    run.shaper = started.get("plan")
    return run, doc["metrics"]


def _private_domain() -> int:
    """A domain id for an in-process graph nobody else should see (from this pid)."""
    env = os.environ.get("ROS_DOMAIN_ID")
    return int(env) if env and env.isdigit() else 1 + os.getpid() % 100
