"""``pkm replay DIR``: republish a recording with its original timing (graph.replay_process.replay).

Also a process of its own: ``python -m bringup_scripts.commands.replay DIR ...``.
"""

from __future__ import annotations

import argparse
import math
import sys

from bringup_scripts.commands.common import add_recording_arg, add_topics_arg, process_main

NAME = "replay"
HELP = "republish a recording with its original timing"
EPILOG = """examples:
  pkm replay runs/b1                       # original timing
  pkm replay runs/b1 --rate 5 --clock      # five times faster, with /clock from the log times
  pkm replay runs/b1 --goals-only          # re-send the goals into a running graph (re-run it)
  pkm replay runs/b1 --namespace /sim2 --topics joint_states
  (into a namespace where a graph runs, only --goals-only: the robot's topics are refused there)
"""
PARSER = {
    "description": "Republish a recording's raw messages at their recorded times (rate "
    "factor, topic selection, start offset, loop, /clock), or only its goals "
    "into a running graph.",
    "epilog": EPILOG,
    "formatter_class": argparse.RawDescriptionHelpFormatter,
}


def parse_rate(text: str) -> float:
    """``max`` (math.inf: no waiting) or a rate factor > 0."""
    if text.strip().lower() in ("max", "inf"):
        return math.inf
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a rate factor > 0 or 'max'") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a rate factor > 0 or 'max'")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The player's options (``pkm replay`` and ``python -m bringup_scripts.commands.replay``)."""
    add_recording_arg(p)
    p.add_argument("--rate", type=parse_rate, default=1.0, metavar="R",
                   help="rate factor (default 1; 'max' publishes as fast as possible)")
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    add_topics_arg(p, "only these topics (absolute, or relative to the recording's namespace)")
    p.add_argument("--start", type=float, default=0.0, metavar="S", help="skip the first S seconds")
    p.add_argument(
        "--clock",
        nargs="?",
        type=float,
        const=100.0,
        default=None,
        metavar="HZ",
        help="publish /clock from the log times at HZ (default 100) instead of a recorded /clock",
    )
    p.add_argument(
        "--goals-only",
        action="store_true",
        help="re-send only the recorded goals (those the shaper accepted, else the goal messages; same "
        "relative timing) into a running graph",
    )
    p.add_argument(
        "--into-live-graph",
        action="store_true",
        help="publish the robot's topics (joint_states, reference, effort_command, ...) even into a "
        "namespace where a plant, controller or shaper runs: they take the replay for the robot and "
        "move it (refused without this option)",
    )
    p.add_argument(
        "--namespace",
        default=None,
        metavar="NS",
        help="republish the recording's namespace under NS (default: as recorded)",
    )
    p.add_argument(
        "--wait",
        type=float,
        default=None,
        metavar="S",
        help="wait up to S s for subscribers before starting (default 2; 10 and required with --goals-only)",
    )
    p.add_argument(
        "--start-paused",
        action="store_true",
        help="wait for SIGUSR1 (kill -USR1 PID) before playing, once the publishers exist",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.graph.replay_process import replay

    return replay(args.directory, rate=args.rate, topics=args.topics, start=args.start, loop=args.loop,
                  clock=args.clock, goals_only=args.goals_only, namespace=args.namespace,
                  into_live_graph=getattr(args, "into_live_graph", False), wait=args.wait,
                  start_paused=getattr(args, "start_paused", False), json_out=args.json)


def main(argv: list[str] | None = None) -> int:
    """The player as a process of its own (one error line and exit status 2 on a bad recording)."""
    from bringup_scripts.graph import bag_replay as replay

    return process_main(argv, "python -m bringup_scripts.commands.replay", replay.__doc__.splitlines()[0],
                        add_arguments, run, "replay")


if __name__ == "__main__":
    sys.exit(main())
