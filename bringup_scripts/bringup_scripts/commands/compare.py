"""``pkm compare A B``: how two recordings differ (joints, E, torques, metrics)."""

from __future__ import annotations

import argparse
import json

from bringup_scripts.commands.common import add_recording_robot_args, move_index, robot_or_none

NAME = "compare"
HELP = "how two recordings differ (joints, metrics)"
PARSER = {
    "description": "Largest joint, E and torque differences over the common times (B "
    "interpolated onto A) and the metrics side by side, as Markdown or JSON."
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("a", metavar="A", help="first recording")
    p.add_argument("b", metavar="B", help="second recording")
    p.add_argument("--move", type=move_index, default=0, metavar="N|last",
                   help="which move of each (numbered from 1; default 1)")
    p.add_argument("--namespace", default=None, metavar="NS", help="the graph's namespace in the recordings")
    add_recording_robot_args(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of Markdown")


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.reports.recording_report import compare_markdown, compare_recordings
    from pkm_msgs_py.json_values import json_default

    doc = compare_recordings(
        args.a, args.b, robot=robot_or_none(args), move=args.move, namespace=args.namespace
    )
    print(json.dumps(doc, default=json_default) if args.json else compare_markdown(doc))
    return 0
