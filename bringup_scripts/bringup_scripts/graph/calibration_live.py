"""`pkm calibrate` on a live graph: the excitation plan (identification.calibration) sent to a
running graph, its shaper set to ``none`` for the run, recorded by the project's recorder."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from bringup_scripts.identification.calibration import CalibrationError, ExcitationPlan, excitation_plan
from pkm_msgs_py.robot import RobotDescription

__all__ = ["run_live"]


def run_live(robot: RobotDescription, record_dir, plan_options: dict | None = None, namespace: str = "/pkm",
             domain_id: int | None = None, timeout_s: float = 600.0, progress=None,
             say=print) -> tuple[ExcitationPlan, Path]:
    """Drive a running graph through an excitation plan and record it.

    The plan (:func:`excitation_plan` on the model ``robot`` with ``plan_options``) starts
    where the robot is (E from its latest joint state). The shaper node's ``shaper.family``
    is set to ``none`` (unshaped steps) for the run and set back afterwards; each goal is
    sent once the previous one has decayed for ``decay_s`` s of graph time. The graph
    (joint_states, goal, goal/status ...) is recorded into ``record_dir`` by the project's
    recorder, in this process. ``progress(i, n, goal)`` before each move. CalibrationError
    if the graph does not answer, or refuses a goal.
    """
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters

    from bringup_scripts.graph.goal_client import GoalClient
    from bringup_scripts.graph.recorder_process import start_recorder
    from pkm_msgs_py import convert as cv
    from pkm_plant.kinematics import end_effector

    gc = GoalClient(namespace, domain_id, record_states=True)
    deadline = time.monotonic() + timeout_s
    recorder = None
    restore = None
    node = gc.node
    shaper = f"{namespace.rstrip('/')}/shaper"

    def call(srv_type, name, request, what):
        cli = node.create_client(srv_type, f"{shaper}/{name}")
        try:
            gc.spin_until(cli.service_is_ready, min(deadline, time.monotonic() + 30.0),
                          f"{shaper}/{name} service ({what})")
            fut = cli.call_async(request)
            gc.spin_until(fut.done, min(deadline, time.monotonic() + 30.0), f"answer of {shaper}/{name}")
            return fut.result()
        finally:
            node.destroy_client(cli)

    def set_family(value: str):
        req = SetParameters.Request(parameters=[Parameter(name="shaper.family", value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value=value))])
        res = call(SetParameters, "set_parameters", req, f"shaper.family := {value}")
        if not res.results or not res.results[0].successful:
            reason = res.results[0].reason if res.results else "no result"
            raise CalibrationError(f"the shaper refused shaper.family = {value!r}: {reason}")

    try:
        try:
            gc.spin_until(gc.shaper_matched, deadline, f"shaper node on {namespace}/goal (is `pkm up` "
                          "running, same namespace and domain?)")
            gc.spin_until(lambda: gc.states, deadline, f"joint_states on {namespace}")
            got = call(GetParameters, "get_parameters", GetParameters.Request(names=["shaper.family"]),
                       "shaper.family")
            restore = got.values[0].string_value if got.values else None
            set_family("none")
            recorder = start_recorder(record_dir, namespace=namespace, executor=gc.ex, context=gc.ctx)
            h = 1.0 / float((gc.shaper or {}).get("control_rate", 1000.0))
            here = end_effector(robot, np.asarray(gc.states[-1].position, float))
            plan = excitation_plan(robot, start=(float(here[0]), float(here[1])), **(plan_options or {}))
            for i, g in enumerate(plan.goals):
                if progress:
                    progress(i, len(plan.goals), g)
                stamp = gc.send(g, "world")
                gc.spin_until(lambda: gc.answer(stamp, "started") or gc.answer(stamp, "rejected"), deadline,
                              f"answer to goal {i + 1} ({g[0]:.4g}, {g[1]:.4g})")
                rej = gc.answer(stamp, "rejected")
                if rej is not None:
                    raise CalibrationError(f"goal {i + 1} ({g[0]:.4g}, {g[1]:.4g}) rejected: "
                                           f"{rej.get('reason')}: {rej.get('why', '')}")
                k_end = int(gc.answer(stamp, "started")["step"]) + int(round(plan.decay_s / h))
                gc.spin_until(lambda: cv.step_index(gc.states[-1].header.stamp, h) >= k_end, deadline,
                              f"decay after goal {i + 1}")
                del gc.states[:-10]                     # the recorder keeps them; bound our memory
        except TimeoutError as exc:
            raise CalibrationError(f"calibration stopped: {exc} ({timeout_s:g} s)") from None
    finally:
        if recorder is not None:
            recorder.stop()
        if restore is not None and restore != "none":
            try:
                set_family(restore)
            except (TimeoutError, CalibrationError) as exc:
                say(f"[pkm calibrate] could not set shaper.family back to {restore!r}: {exc}")
        gc.close()
    return plan, Path(record_dir)
