"""``pkm goal X Y``: send a goal to a running graph; the run is graph.cmd_goal."""

from __future__ import annotations

import argparse

from bringup_scripts.commands.common import add_point_args, add_robot_args, domain_id, positive, ros_namespace

NAME = "goal"
HELP = "send a goal to a running graph"
PARSER = {
    "description": "Publish one goal for E, print the shaper's answer; with --wait block "
    "until the move has settled and print its metrics."
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    from pkm_msgs_py.topics import DEFAULT_NAMESPACE

    add_point_args(p, "the goal")
    p.add_argument("--wait", action="store_true", help="wait until the move settles, print its metrics")
    p.add_argument("--timeout", type=positive, default=60.0, metavar="S",
                   help="give up after S s (default 60)")
    p.add_argument("--settle", type=positive, default=0.5, metavar="S",
                   help="settled = inside the 2 %% band for S s of graph time (default 0.5)")
    p.add_argument("--namespace", type=ros_namespace, default=DEFAULT_NAMESPACE,
                   help="namespace (default /pkm)")
    p.add_argument("--domain-id", type=domain_id, default=None,
                   help="ROS_DOMAIN_ID of the graph (default: env)")
    p.add_argument("--frame", default="world", help=argparse.SUPPRESS)
    add_robot_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.graph import cmd_goal

    return cmd_goal(args)
