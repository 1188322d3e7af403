"""``pkm up``: start the node graph (plant, controller, shaper); the run is graph.bringup.bring_up."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from bringup_scripts.commands.common import add_graph_args, add_robot_args, point_or_pose, positive

NAME = "up"
HELP = "start the ROS 2 node graph (plant, controller, shaper)"
PARSER = {
    "description": "Start the plant, controller and shaper nodes (three processes, or one "
    "with --single-process), print their state, stop them all on Ctrl-C "
    "or SIGTERM."
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    from pkm_msgs_py.topics import EXECUTORS
    from pkm_shaper.names import DESIGNS, FAMILIES, MODE_SETS

    p.add_argument("--mode", choices=("lockstep", "realtime"), default=None,
                   help="lockstep: the plant waits for each effort_command (deterministic, = offline "
                        "runner); realtime: the plant steps on a wall-clock timer (default: the params "
                        "file's plant.mode, else lockstep)")
    add_robot_args(p)
    p.add_argument("--plant-params", metavar="FILE", default=None,
                   help="params file of the plant node only: the simulated robot differs from the model "
                        "the controller and shaper use (--params / --preset)")
    add_graph_args(p)
    p.add_argument("--single-process", action="store_true", help="compose the three nodes on one executor")
    p.add_argument("--executor", choices=EXECUTORS, default=EXECUTORS[0],
                   help="events (rclpy.experimental.EventsExecutor, default: ~4x less overhead per message) "
                        "or single (SingleThreadedExecutor)")
    p.add_argument("--shaper", type=str.lower, choices=FAMILIES, default=None,
                   help="shaper family (default: params)")
    p.add_argument("--modes", choices=MODE_SETS, default=None, help="modes to cancel")
    p.add_argument("--design", choices=DESIGNS, default=None, help="where the poles come from")
    p.add_argument("--profile", default=None, help="step, multistep:N or ramp:T")
    p.add_argument("--control-rate", type=positive, default=None, metavar="HZ",
                   help="graph rate (default 1000)")
    p.add_argument("--initial-position", type=point_or_pose, default=None, metavar="X,Y[,PHI]",
                   help="start of E, or of a planar robot's platform (m; PHI in degrees, dof-3 robots; "
                        "default home)")
    p.add_argument("--realtime-priority", type=int, choices=range(0, 100), default=0, metavar="0..99",
                   help="realtime mode: run the plant with SCHED_FIFO at this priority (default 0: normal)")
    p.add_argument("--rviz", action="store_true",
                   help="the shaper also takes goals from RViz's /clicked_point (Publish Point) and "
                        "/goal_pose "
                        "(2D Goal Pose); frame world (shaper.rviz_topics)")
    p.add_argument("--foxglove", nargs="?", const="127.0.0.1:8765", default=None, type=host_port,
                   metavar="HOST:PORT",
                   help="also serve the graph live to Foxglove (`pkm view` as a child process, stopped with "
                        "the graph; default 127.0.0.1:8765; 0.0.0.0:PORT exposes it to every network)")
    p.add_argument("--record", metavar="DIR", default=None,
                   help="also record the graph to a rosbag2/MCAP DIR")
    p.add_argument("--status-period", type=positive, default=5.0, metavar="S",
                   help="print the state every S s")
    p.add_argument("--duration", type=positive, default=None, metavar="S", help="stop after S s (wall clock)")
    p.add_argument("--quiet", action="store_true", help="print only start and stop")


def host_port(text: str) -> tuple[str, int]:
    """'HOST:PORT' (or ':PORT', HOST 127.0.0.1) of --foxglove."""
    host, sep, port = text.rpartition(":")
    try:
        if not sep:
            raise ValueError
        value = int(port)
        if not 0 <= value <= 65535:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT (a port 0..65535)") from None
    return (host or "127.0.0.1", value)


def _overrides(args: argparse.Namespace) -> dict:
    """The ``-p name:=value`` overrides of pkm up's options."""
    o = {"plant.mode": args.mode} if args.mode else {}
    for opt, name in (("shaper", "shaper.family"), ("modes", "shaper.modes"), ("design", "shaper.design"),
                      ("profile", "shaper.profile"), ("control_rate", "graph.control_rate")):
        if getattr(args, opt, None) is not None:
            o[name] = getattr(args, opt)
    if args.initial_position is not None:
        p = list(args.initial_position)
        o["plant.initial_position"] = p[:2] + [math.radians(v) for v in p[2:]]     # the node's phi in rad
    if args.realtime_priority:
        o["plant.realtime_priority"] = args.realtime_priority
    if getattr(args, "rviz", False):
        o["shaper.rviz_topics"] = True
    return o


def _params_file(args: argparse.Namespace) -> Path:
    """The params file of --params or --preset, read once and checked as the nodes will (robot,
    sensors, names): graph.bringup.read_params_file."""
    from bringup_scripts.graph.bringup import read_params_file
    from pkm_msgs_py.robot import preset_path
    return read_params_file(Path(args.params) if args.params else preset_path(args.preset)).path


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.graph.bringup import bring_up

    return bring_up(_params_file(args), _overrides(args), namespace=args.namespace,
                    domain_id=args.domain_id, executor=args.executor, single_process=args.single_process,
                    plant_params=args.plant_params, record=args.record, duration=args.duration,
                    status_period=args.status_period, quiet=args.quiet, mode=args.mode,
                    foxglove=getattr(args, "foxglove", None))
