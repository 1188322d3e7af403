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
import re
import sys
from collections.abc import Sequence
from types import ModuleType

from bringup_scripts.commands import (animate, calibrate, campaign, compare, demo, goal, identify, info,
                                      poles, record, recover, replay, report, salvage, simulate, stop,
                                      study, up, urdf, view)
from bringup_scripts.commands.common import error_line

__all__ = ["main", "build_parser", "parse_args", "COMMANDS"]

#: The subcommands, in the order ``pkm --help`` lists them.
COMMANDS: tuple[ModuleType, ...] = (simulate, poles, study, campaign, up, goal, view, stop, recover, record,
                                    replay, report, compare, animate, info, salvage, identify, calibrate,
                                    urdf, demo)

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
        # argparse takes '-1e-3' (a negative number with an exponent) for an option; no pkm option
        # looks like a number, so every negative number is a value (`pkm poles 0.5 -1e-3`)
        p._negative_number_matcher = _NEGATIVE_NUMBER
        if command is None or command == module.NAME:
            module.add_arguments(p)
        p.set_defaults(func=module.run)
    return ap


#: A negative number, also with an exponent.
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")
#: A value that starts with '-' and is a list of numbers ("-0.285,0.05", "-1e-3,0.6").
_NEGATIVE_LIST = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*,")


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--goal -0.285,0.05`` -> ``--goal=-0.285,0.05``: argparse takes a token that starts with
    '-' and is not a plain negative number for an option, so a point with a negative x after
    an option would be "expected one argument". Only a long option without '=' followed by a
    negative number list is joined; everything after ``--`` is left alone."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--":
            return out + list(argv[i:])
        if (tok.startswith("--") and "=" not in tok and i + 1 < len(argv)
                and _NEGATIVE_LIST.match(argv[i + 1])):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def single_threaded_blas() -> None:
    """One BLAS thread for this process and its children, unless the user set one.

    Every matrix here is small (2x2 to 12x12), where one thread is the faster; and a result
    must not depend on the number of cores: Dask's workers run with OMP_NUM_THREADS=1, and a
    multi-threaded OpenBLAS rounds some solves (the SI design's SLSQP) differently, so a study
    in this process and on a cluster would differ in the 9th digit. Effective only before
    numpy is imported, which the commands do lazily.
    """
    import os

    if "numpy" not in sys.modules:
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")


def parse_args(ap: argparse.ArgumentParser, argv: Sequence[str]) -> argparse.Namespace:
    """``ap.parse_args(argv)``, except that an option the subcommand does not know (``pkm goal
    0.7 1.15 --wiat``) is refused with that subcommand's usage, not ``pkm``'s: argparse leaves
    unknown arguments to the top-level parser, whose usage lists only the commands."""
    args, extra = ap.parse_known_args(argv)
    if extra:
        _innermost(ap, args).error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def _innermost(ap: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The parser of the (sub)command that ran: down the subparsers by the names chosen
    (``pkm study table``: study's parser, then table's)."""
    while True:
        subs = [a for a in ap._actions if isinstance(a, argparse._SubParsersAction)]
        name = getattr(args, subs[0].dest, None) if subs else None
        if name not in (subs[0].choices if subs else {}):
            return ap
        ap = subs[0].choices[name]


def main(argv: Sequence[str] | None = None) -> int:
    single_threaded_blas()
    argv = join_negative_values(sys.argv[1:] if argv is None else argv)
    ap = build_parser(argv[0] if argv and not argv[0].startswith("-") else "")
    args = parse_args(ap, argv)
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:   # the reader of stdout went away (`pkm info DIR | head`): not an error
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print(f"pkm {args.command}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError, RuntimeError) as exc:
        print(f"pkm {args.command}: error: {error_line(exc)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
