"""``pkm urdf``: the five-bar's URDF (for robot_state_publisher / RViz) of a preset or params file."""

from __future__ import annotations

import argparse
import sys

from bringup_scripts.commands.common import add_robot_args, load_robot

NAME = "urdf"
HELP = "the URDF of a robot (robot_state_publisher, RViz)"
PARSER = {
    "description": "Write the five-bar URDF of a preset or params file: links with the description's "
    "masses and inertias, joints named as joint_states (theta1, phi1, theta2, phi2, absolute angles). "
    "bringup_scripts/urdf/fivebar.urdf is `pkm urdf -o` of the paper preset."
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_robot_args(p)
    p.add_argument("-o", "--output", metavar="FILE", help="write FILE (default: stdout)")


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.files import write_text_atomic
    from pkm_msgs_py.markers import robot_urdf

    text = robot_urdf(load_robot(args))
    if args.output:
        write_text_atomic(args.output, text)
    else:
        sys.stdout.write(text)
    return 0
