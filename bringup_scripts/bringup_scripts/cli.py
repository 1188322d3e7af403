"""`pkm`: the command line of the five-bar input-shaping package.

Every subcommand has ``--help``. Errors in what you pass (an unreachable point, a NaN, a
singular start, a bad file) end with one line on stderr naming the bad value and exit
status 2; nothing half-written is left behind.

This module only builds the parser from :data:`COMMANDS` (one module per subcommand in
bringup_scripts.commands, in the order of ``pkm --help``) and dispatches; nothing imports it.
A command's own options are added only when it is the one run (or for :func:`build_parser`
with no argument), so that ``pkm --help`` imports no numerical or ROS library.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from types import ModuleType

from bringup_scripts.commands import (compare, demo, goal, info, poles, record, recover, replay, report,
                                      simulate, study, up)
from bringup_scripts.commands.common import error_line

__all__ = ["main", "build_parser", "COMMANDS"]

#: The subcommands, in the order ``pkm --help`` lists them.
COMMANDS: tuple[ModuleType, ...] = (simulate, poles, study, up, goal, record, replay, report, compare, info,
                                    recover, demo)

EPILOG = """examples:
  pkm simulate --start 0.6,1.15 --goal 0.7,1.15 --plot b.png
  pkm simulate --start 0.6,1.15 --goal 0.7,1.15 --shaper zv --modes all --design mean --json
  pkm poles 0.65 1.15
  pkm demo
"""


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``pkm`` parser: every subcommand, with the options of ``command`` (all if None)."""
    ap = argparse.ArgumentParser(
        prog="pkm",
        description="Five-bar (2-RR) parallel manipulator: "
        "simulation, PD control and input shaping; ROS 2 graph tools.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in COMMANDS:
        p = sub.add_parser(module.NAME, help=module.HELP, **module.PARSER)
        if command is None or command == module.NAME:
            module.add_arguments(p)
        p.set_defaults(func=module.run)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser(argv[0] if argv and not argv[0].startswith("-") else "")
    args = ap.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"pkm {args.command}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError, RuntimeError) as exc:
        print(f"pkm {args.command}: error: {error_line(exc)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
