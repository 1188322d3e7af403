"""``pkm view``: serve a running graph live to Foxglove (the Foxglove SDK's WebSocket server)."""

from __future__ import annotations

import argparse
import os

from bringup_scripts.commands.common import add_graph_args, integer, positive

NAME = "view"
HELP = "serve a running graph live to Foxglove (scene, plots, goal log; no bridge)"
PARSER = {"description": "Attach to a running graph and serve it on a Foxglove WebSocket (open "
          "ws://HOST:PORT in Foxglove; docs/foxglove_live.json arranges the panels): the mechanism as "
          "a scene (links coloured by singularity margin, joints, platform, goal, the path so far) at "
          "<= 30 Hz, "
          "joint states, reference, efforts, energy and the shaper's modes as JSON channels at <= 100 Hz, "
          "goal answers as a log. The robot: --params/--preset, else the running plant's parameters, else "
          "the paper preset. Stops on SIGINT/SIGTERM."}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_graph_args(p)
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1, this machine only; 0.0.0.0 exposes the "
                        "view, unauthenticated, to every network this machine is on)")
    p.add_argument("--port", type=integer(0, 65535, "a TCP port is 0..65535"), default=8765,
                   help="TCP port (default 8765, Foxglove's default; 0: any free port, printed)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", default=None, help="robot preset (default: the running plant's description)")
    g.add_argument("--params", metavar="FILE", help="ROS 2 params file with robot/control/limits sections")
    p.add_argument("--robot-timeout", type=positive, default=5.0, metavar="S",
                   help="wait at most S s for the plant's parameters (default 5)")


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.graph.foxglove_view import serve
    from pkm_msgs_py.robot import load_params_file, load_preset

    robot = (load_params_file(args.params) if args.params else load_preset(args.preset) if args.preset
             else None)
    if args.domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    source = f"--params {args.params}" if args.params else f"--preset {args.preset}"
    return serve(args.namespace, robot, host=args.host, port=args.port, robot_timeout_s=args.robot_timeout,
                 source=source)
