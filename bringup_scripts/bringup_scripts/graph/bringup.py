"""`pkm up`: run the node graph (docs/graph.md); its parameters and the nodes that take them.

``pkm up`` (:func:`bring_up`) starts the plant, the controller and the shaper as three child processes
(``python -m <pkg>.<node>_node``, each in its own session so that only ``pkm up`` sees a
terminal's Ctrl-C; they also get SIGTERM if ``pkm up`` dies) or, with ``--single-process``,
composes the three node classes on one executor in this process, like
rclpy/executors/composed.py. It prints the nodes' state from /diagnostics and every goal
answer, and on SIGINT/SIGTERM stops them all: SIGINT to each child, a bounded wait, then
SIGKILL; no child outlives it.

Goals to a running graph: graph.goal_client (``pkm goal``); one move through a graph composed
in this process: graph.scenario.run_scenario (``pkm demo``, the graph tests).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bringup_scripts.params_yaml import yaml_value
from bringup_scripts.processes import die_with_parent

__all__ = ["bring_up", "compose", "ros_arguments", "known_parameters", "unknown_parameters", "ParamsFile",
           "read_params_file", "Monitor", "NODE_MODULES"]

NODE_MODULES = {"plant": "pkm_plant.plant_node", "controller": "pkm_controller.controller_node",
                "shaper": "pkm_shaper.shaper_node"}
# SIGINT -> SIGKILL of a child that does not stop: a node still loading its compiled kernels
# (a shaper warming up its prediction on a loaded 2-core machine) takes a few seconds to see it.
STOP_GRACE_S = 5.0


# ----------------------------------------------------------------------------- arguments
def ros_arguments(params_file, namespace: str = "/pkm", overrides: dict | None = None) -> list[str]:
    """``--ros-args --params-file F -r __ns:=NS -p name:=value ...`` for every node."""
    out = ["--ros-args", "--params-file", str(params_file), "-r", f"__ns:={namespace}"]
    for k, v in (overrides or {}).items():
        out += ["-p", f"{k}:={yaml_value(v, sep=',')}"]
    return out


def known_parameters(robot=None) -> set[str]:
    """Every parameter name a node of the graph declares (the robot's and each node's own): the
    five-bar's robot keys, or with a planar ``robot`` its keys (pkm_msgs_py.robot_params: every
    chain's); the nodes' own names are every robot's, ``robot`` gives their defaults."""
    from pkm_controller.controller_node import PARAMETERS
    from pkm_msgs_py import convert as cv
    from pkm_msgs_py.robot import RobotDescription
    from pkm_msgs_py.robot_params import KIND_SPEC, planar_parameter_names
    from pkm_plant.plant_params import parameters as plant_parameters
    from pkm_shaper.shaper_params import parameters as shaper_parameters
    robot = robot or RobotDescription()
    if getattr(robot, "kind", "five_bar") == "planar":
        own = planar_parameter_names([c.name for c in robot.chains])
        robot_for_defaults = RobotDescription()
    else:
        own = {s.name for s in cv.ROBOT_PARAMS} | {KIND_SPEC.name}
        robot_for_defaults = robot
    specs = (*PARAMETERS, *plant_parameters(robot_for_defaults), *shaper_parameters(robot_for_defaults))
    return {s.name for s in specs} | own | {"use_sim_time"}


@dataclass(frozen=True)
class ParamsFile:
    """A params file as ``pkm up`` reads it, once (:func:`read_params_file`): its YAML document,
    its parameters by dotted name, the robot and the joint sensors it describes. The nodes read
    the file themselves (``--params-file``); this is what the composition root checks first."""

    path: Path
    doc: Any
    flat: dict
    robot: Any                  # pkm_msgs_py.robot.RobotDescription or PlanarDescription
    sensor: Any                 # pkm_plant.sensor.SensorSettings


def read_params_file(path, check_names: bool = True) -> ParamsFile:
    """Read and check a params file as the nodes will (robot, sensors and, with
    ``check_names``, that every key of the graph's sections is a parameter of a node); one
    parse of the file. ValueError (RobotDescriptionError, SensorError) with one line naming
    the file and the bad key."""
    from pkm_msgs_py.robot import RobotDescriptionError, flat_params, load_yaml, robot_from_params
    from pkm_plant.sensor import SensorSettings
    path = Path(path)
    doc = load_yaml(path, f"params file {str(path)!r}", RobotDescriptionError)
    flat = flat_params(doc, str(path))
    params = ParamsFile(path, doc, flat, robot_from_params(flat, path.stem), SensorSettings.from_flat(flat))
    unknown = unknown_parameters(params) if check_names else []
    if unknown:
        raise ValueError(f"{path}: {unknown[0]}: not a parameter of any node (unknown: {', '.join(unknown)})")
    return params


def unknown_parameters(params_file) -> list[str]:
    """Keys of a params file (a path or a :class:`ParamsFile`) that no node of the graph declares
    (what the nodes would refuse), in the sections the graph reads (robot, control, limits, graph,
    plant, sensor, controller, shaper), in any node's section of the file."""
    from pkm_msgs_py.robot import load_yaml
    from pkm_msgs_py.topics import SHARED_SECTIONS
    doc = params_file.doc if isinstance(params_file, ParamsFile) else \
        load_yaml(params_file, f"params file {str(params_file)!r}")
    doc = doc or {}
    keys: set[str] = set()
    for section in doc.values() if isinstance(doc, dict) else ():
        params = (section or {}).get("ros__parameters", {}) if isinstance(section, dict) else {}

        def walk(prefix, value):
            if isinstance(value, dict):
                for k, v in value.items():
                    walk(f"{prefix}.{k}" if prefix else str(k), v)
            else:
                keys.add(prefix)
        walk("", params)
    ours = SHARED_SECTIONS + ("plant", "sensor", "controller", "shaper")
    if isinstance(params_file, ParamsFile):
        robot = params_file.robot
    else:
        from pkm_msgs_py.robot import flat_params, robot_from_params
        robot = robot_from_params(flat_params(doc, str(params_file)))
    known = known_parameters(robot)
    return sorted(k for k in keys if k.split(".", 1)[0] in ours and k not in known)


# ----------------------------------------------------------------------------- composition
def compose(ros_args: list[str], executor: str = "events", domain_id: int | None = None):
    """The three node classes in one new rclpy context on one executor: (context, executor, nodes)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from pkm_controller.controller_node import ControllerNode
    from pkm_msgs_py.topics import make_executor
    from pkm_plant.plant_node import PlantNode
    from pkm_shaper.shaper_node import ShaperNode
    ctx = Context()
    rclpy.init(args=["pkm", *ros_args], context=ctx, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    try:
        for cls in (PlantNode, ControllerNode, ShaperNode):
            nodes.append(cls(context=ctx))
        ex = make_executor(executor, context=ctx)
    except BaseException:
        for n in nodes:
            n.destroy_node()
        ctx.try_shutdown()
        raise
    for n in nodes:
        ex.add_node(n)
    return ctx, ex, nodes


class Monitor:
    """Prints the graph's state (its nodes' /diagnostics) and every goal answer."""

    def __init__(self, context, namespace: str, period: float, quiet: bool = False):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from rclpy.clock import Clock, ClockType

        from pkm_msgs_py import convert as cv
        from pkm_msgs_py import topics as tp
        self.cv, self.ns, self.quiet, self.latest = cv, namespace.rstrip("/"), quiet, {}
        import rclpy
        self.node = rclpy.create_node(f"pkm_up_{os.getpid()}", namespace=namespace, context=context)
        self.node.create_subscription(DiagnosticArray, tp.DIAGNOSTICS, self.on_diag, tp.EVENTS_QOS)
        self.node.create_subscription(DiagnosticStatus, tp.GOAL_STATUS, self.on_goal, tp.GOAL_STATUS_QOS)
        self.node.create_timer(period, self.show, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def on_diag(self, msg):
        for st in msg.status:
            if st.name.rsplit("/", 1)[0] == self.ns:
                self.latest[st.name.rsplit("/", 1)[1]] = (st, self.cv.status_values(st), time.monotonic())

    def on_goal(self, msg):
        if not self.quiet:
            print(f"[pkm up] {msg.message}", flush=True)

    def line(self) -> str:
        parts = []
        for name in NODE_MODULES:
            if name not in self.latest:
                parts.append(f"{name}: starting")
                continue
            st, v, t = self.latest[name]
            stale = " (silent %.0f s)" % (time.monotonic() - t) if time.monotonic() - t > 3 else ""
            if name == "plant":
                parts.append(f"plant: {v.get('mode')} t={v.get('sim_time_s', 0):.3f} s "
                             f"rtf={v.get('rtf', 0):.2f}"
                             + (f" FAULT {v['fault']}" if v.get("fault") else "") + stale)
            elif name == "controller":
                parts.append(f"controller: {st.message}{stale}")
            else:
                g = v.get("goals", {})
                parts.append(f"shaper: {v.get('family')}/{v.get('modes')}/{v.get('design')} "
                             f"{'moving' if v.get('moving') else 'idle'}, "
                             f"goals {g.get('accepted', 0)} accepted "
                             f"{g.get('rejected', 0)} rejected{stale}")
        return " | ".join(parts)

    def show(self):
        if not self.quiet:
            print(f"[pkm up] {self.line()}", flush=True)


# ----------------------------------------------------------------------------- pkm up
def _stop_children(children: dict) -> dict:
    for p in children.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + STOP_GRACE_S
    for name, p in children.items():
        try:
            p.wait(timeout=max(deadline - time.monotonic(), 0.01))
        except subprocess.TimeoutExpired:
            print(f"[pkm up] {name} (pid {p.pid}) did not stop within {STOP_GRACE_S:g} s: SIGKILL",
                  flush=True)
            p.kill()
            p.wait(timeout=5)
    return {name: p.returncode for name, p in children.items()}


def bring_up(params_file, overrides: dict | None = None, *, namespace: str = "/pkm",
             domain_id: int | None = None, executor: str = "events", single_process: bool = False,
             plant_params=None, record=None, duration: float | None = None, status_period: float = 5.0,
             quiet: bool = False, mode: str | None = None, foxglove: tuple[str, int] | None = None) -> int:
    """``pkm up``: start the graph (three processes, or composed in this one) on ``params_file``
    with ``overrides`` (``-p name:=value``); the plant on ``plant_params`` if given (a robot the
    model does not know); ``record`` a recording DIR; ``foxglove`` (host, port): `pkm view` as a
    child process like the nodes' (the plant's robot, stopped with them). Runs until SIGINT/SIGTERM
    or ``duration`` s; prints its state every ``status_period`` s. Returns the exit status."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from pkm_msgs_py import topics as tp
    if record and Path(record).exists() and (not Path(record).is_dir()
                                                       or any(Path(record).iterdir())):
        print(f"pkm up: --record {record}: exists and is not empty; refusing to overwrite it "
              "(nothing was started)", file=sys.stderr)
        return 2
    ros_args = ros_arguments(params_file, namespace, overrides)
    plant_args = ros_args
    if plant_params:
        if single_process:
            print("pkm up: --plant-params needs the nodes in their own processes (drop --single-process)",
                  file=sys.stderr)
            return 2
        try:
            read_params_file(plant_params, check_names=False)
        except (OSError, ValueError) as exc:
            print(f"pkm up: --plant-params {plant_params}: {exc}", file=sys.stderr)
            return 2
        plant_args = ros_arguments(Path(plant_params), namespace, overrides)
    tp.stop_on_signals()
    deadline = time.monotonic() + duration if duration else math.inf
    print(f"[pkm up] {mode or 'params-file mode'} graph in {namespace}"
          + (f", domain {domain_id}" if domain_id is not None else "")
          + (", one process" if single_process else ", three processes")
          + f", {executor} executor", flush=True)
    if single_process:
        ctx, ex, nodes = compose(ros_args, executor, domain_id)
        children = {}
    else:
        env = dict(os.environ)
        if domain_id is not None:
            env["ROS_DOMAIN_ID"] = str(domain_id)
        children = {}
        for name, mod in NODE_MODULES.items():
            argv = [sys.executable, "-m", mod, "--executor", executor,
                    *(plant_args if name == "plant" else ros_args)]
            children[name] = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, start_new_session=True,
                                              preexec_fn=die_with_parent)
            print(f"[pkm up] started {name} (pid {children[name].pid})", flush=True)
        from rclpy.context import Context
        ctx, nodes = Context(), []
        rclpy.init(context=ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        ex = tp.make_executor("single", context=ctx)
    if foxglove is not None:
        env = {**os.environ, **({"ROS_DOMAIN_ID": str(domain_id)} if domain_id is not None else {})}
        argv = [sys.executable, "-m", "bringup_scripts.cli", "view", "--namespace", namespace,
                "--host", foxglove[0], "--port", str(foxglove[1]),
                "--params", str(plant_params or params_file)]          # the robot the plant runs
        children["foxglove"] = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL,
                                                start_new_session=True, preexec_fn=die_with_parent)
        print(f"[pkm up] started the Foxglove view (pid {children['foxglove'].pid}) on "
              f"ws://{foxglove[0]}:{foxglove[1]}", flush=True)
    rc, recorder = 0, None
    try:
        mon = Monitor(ctx, namespace, status_period, quiet)
        ex.add_node(mon.node)
        if record:
            from bringup_scripts.graph.recorder_process import start_recorder
            simulated = read_params_file(plant_params or params_file, check_names=False).robot
            recorder = start_recorder(record, namespace=namespace, executor=ex, context=ctx,
                                      process=not single_process, robot=simulated,
                                      env={**os.environ, **({"ROS_DOMAIN_ID": str(domain_id)}
                                                           if domain_id is not None else {})})
            print(f"[pkm up] recording to {record}", flush=True)
        while ctx.ok() and not tp.stop_requested() and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
            dead = {n: p.returncode for n, p in children.items() if p.poll() is not None}
            if dead:
                print("[pkm up] " + ", ".join(f"{n} exited with status {c}" for n, c in dead.items())
                      + ": stopping the graph", flush=True)
                rc = 1
                break
        why = {signal.SIGINT: "SIGINT", signal.SIGTERM: "SIGTERM"}.get(
            tp.stop_requested(),
            "a node exited" if rc else "the end of --duration")
        print(f"[pkm up] stopping ({why}); last state: {mon.line()}", flush=True)
    finally:
        if recorder is not None:
            counts = recorder.stop()
            print(f"[pkm up] recording finished: {sum(counts.values())} messages", flush=True)
        codes = _stop_children(children)
        if ctx.ok():
            tp.flush_publishers(*nodes)         # an outside recorder gets the last step too
        for n in nodes:
            n.destroy_node()
        ctx.try_shutdown()
    if codes:
        print("[pkm up] stopped: " + ", ".join(f"{n} {c}" for n, c in codes.items()), flush=True)
        if rc == 0 and any(c not in (0, None) for c in codes.values()):
            rc = 1
    return rc


