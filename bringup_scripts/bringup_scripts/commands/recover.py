"""``pkm recover``: take the robot's measured modes as the expected ones (the shaper's recover service)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bringup_scripts.commands.stop import add_trigger_arguments, run_trigger

NAME = "recover"
HELP = "after a mode change at rest: take the measured modes as the expected ones"
PARSER = {"description": "Call the shaper's std_srvs/Trigger service `recover`: with the robot at rest, its "
          "measured assembly and working modes become the expected ones, so goals reachable from there are "
          "accepted again (docs/faults.md). Refused while the robot moves (exit 1). To salvage a damaged "
          "recording use `pkm salvage DIR`."}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", nargs="?", default=None, help=argparse.SUPPRESS)   # the old `pkm recover DIR`
    add_trigger_arguments(p)


def run(args: argparse.Namespace) -> int:
    if args.path is not None:
        hint = (f"{args.path} is a recording: `pkm salvage {args.path}` salvages it"
                if Path(args.path).exists() else f"unexpected argument {args.path!r}")
        print(f"pkm recover: {hint}; `pkm recover` (no argument) calls the shaper's recover service",
              file=sys.stderr)
        return 2
    return run_trigger(args, "recover")
