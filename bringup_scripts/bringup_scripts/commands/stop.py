"""``pkm stop``: end the move in progress at rest and cancel queued goals (the shaper's stop service)."""

from __future__ import annotations

import argparse
import json
import sys

from bringup_scripts.commands.common import add_graph_args, positive

NAME = "stop"
HELP = "stop the move in progress at rest, cancel queued goals"
PARSER = {"description": "Call the shaper's std_srvs/Trigger service `stop`: the move in progress ends at "
          "rest in a shaped stop designed from the state measured then, queued goals are answered cancelled; "
          "prints where the robot comes to rest. With nothing moving it changes nothing (exit 0)."}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_trigger_arguments(p)


def run(args: argparse.Namespace) -> int:
    return run_trigger(args, "stop")


# ----------------------------------------------------------------------- shared with pkm recover
def add_trigger_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `pkm stop` and `pkm recover` (a shaper's Trigger service)."""
    add_graph_args(p)
    p.add_argument("--timeout", type=positive, default=30.0, metavar="S",
                   help="give up after S s (default 30)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run_trigger(args: argparse.Namespace, service: str) -> int:
    """Call the shaper's Trigger ``service``; exit 0 when it says success, 1 when it refuses or
    does not answer in time."""
    from bringup_scripts.graph.goal_client import call_trigger

    name = f"{args.namespace.rstrip('/')}/{service}"
    try:
        ok, message = call_trigger(args.namespace, args.domain_id, service, args.timeout)
    except TimeoutError as exc:
        ok, message = False, f"{exc} ({args.timeout:g} s)"
        if not args.json:
            print(f"pkm {service}: {message}", file=sys.stderr)
            return 1
    if args.json:
        print(json.dumps({"service": name, "ok": ok, "message": message}))
    else:
        print(message if ok else f"{name} refused: {message}")
    return 0 if ok else 1

