"""``pkm record DIR``: record the graph's topics to a rosbag2/MCAP directory
(graph.recorder_process.record).

Also a process of its own with the same options: ``python -m bringup_scripts.commands.record DIR ...``.
"""

from __future__ import annotations

import argparse
import sys

from bringup_scripts.commands.common import add_recording_arg, add_topics_arg, process_main

NAME = "record"
HELP = "record the graph's topics to a rosbag2/MCAP directory"
EPILOG = """examples:
  pkm record runs/b1                       # the graph's topics in /pkm and its nodes' /diagnostics
  pkm record runs/b1 --clock               # and the global /clock
  pkm record runs/all --all                # and every other topic that appears
  pkm record runs/js --topics joint_states effort_command --duration 10
"""
PARSER = {
    "description": "Record the node graph's topics (raw CDR, receive time) into a new "
    "rosbag2-compatible directory (metadata.yaml + MCAP). SIGINT or SIGTERM "
    "finish the file (indexed, exact counts); an existing non-empty DIR is "
    "refused.",
    "epilog": EPILOG,
    "formatter_class": argparse.RawDescriptionHelpFormatter,
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The recorder's options (``pkm record`` and ``python -m bringup_scripts.commands.record``)."""
    add_recording_arg(p, "bag directory to create (must not exist or be empty)")
    add_topics_arg(p, "record these topics (relative names in the namespace) instead of the graph's")
    p.add_argument(
        "--all",
        action="store_true",
        dest="all_topics",
        help="also record every other topic that appears (types from the graph), and every node's "
        "/diagnostics, not only the namespace's",
    )
    p.add_argument("--namespace", default="/pkm", metavar="NS", help="namespace of the graph (default /pkm)")
    p.add_argument(
        "--clock",
        action="store_true",
        help="also record the global /clock (every graph of the domain publishes it: with two, both "
        "clocks interleave, and its losses are not counted)",
    )
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--compression", choices=("zstd", "lz4"), default=None, help="MCAP chunk compression")
    p.add_argument(
        "--executor",
        choices=("events", "single"),
        default="events",
        help="events (default, fastest) or single: log/publish times from the middleware's "
        "receive/source timestamps",
    )
    p.add_argument("--quiet", action="store_true", help="print only the ready line and the summary line")


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.graph.recorder_process import record

    return record(args.directory, namespace=args.namespace, topics=args.topics, all_topics=args.all_topics,
                  clock=args.clock,
                  duration=args.duration, compression=args.compression, executor=args.executor,
                  quiet=args.quiet)


def main(argv: list[str] | None = None) -> int:
    """The recorder as a process of its own (one error line and exit status 2 on a bad DIR)."""
    return process_main(argv, "python -m bringup_scripts.commands.record",
                        "Record the graph's topics to a rosbag2/MCAP directory.", add_arguments, run,
                        "record")


if __name__ == "__main__":
    sys.exit(main())
