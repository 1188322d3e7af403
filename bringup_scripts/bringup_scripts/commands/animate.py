"""``pkm animate RUN... --out FILE.gif|.mp4``: the mechanism moving, one or more runs side by side
or overlaid, with the time, the residual energy and the goal."""

from __future__ import annotations

import argparse
import sys

from bringup_scripts.commands.common import add_recording_robot_args, move_index, positive, robot_or_none

NAME = "animate"
HELP = "an animation (GIF, MP4) of the mechanism moving in one or more runs"
PARSER = {
    "description": "Draw the robot (links, joints, platform, from its description) moving through "
    "each run, side by side (--layout side, the default) or on one panel (--layout overlay), with "
    "the time, the path of the platform, the goal (x) and the residual energy of every run below. "
    "A run is a recording (pkm record, pkm simulate --record: its robot is read from it) or the "
    "trace CSV of pkm simulate --trace (of the robot --preset/--params names; default paper). "
    "Name a run LABEL=PATH to label it. GIF is written with Pillow; MP4 needs ffmpeg on PATH.",
    "epilog": "example:\n  pkm simulate --start 0.6,1.15 --goal 0.7,1.15 --trace un.csv\n"
    "  pkm simulate --start 0.6,1.15 --goal 0.7,1.15 --shaper zv --design refined --trace ref.csv\n"
    "  pkm animate unshaped=un.csv refined=ref.csv --out move.gif",
    "formatter_class": argparse.RawDescriptionHelpFormatter,
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", metavar="RUN", help="recording folder, .mcap file or trace .csv "
                   "(LABEL=PATH to label it)")
    p.add_argument("--out", required=True, metavar="FILE", help="the animation to write: .gif or .mp4")
    p.add_argument("--layout", choices=("side", "overlay"), default="side",
                   help="a panel per run (side, default) or all runs on one panel (overlay)")
    p.add_argument("--fps", type=positive, default=20.0, help="frames per second (default 20)")
    p.add_argument("--speed", type=positive, default=1.0,
                   help="run seconds per second of the animation (default 1: real time; 0.5: slow motion)")
    p.add_argument("--duration", type=positive, default=None, metavar="S",
                   help="run time to show (s; default: until the last run rests, plus 0.5 s)")
    p.add_argument("--move", type=move_index, default=0, metavar="N|last",
                   help="which move of a recording (numbered from 1; default 1)")
    p.add_argument("--title", default=None, help="a title over the animation")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    add_recording_robot_args(p)


def _label_path(text: str) -> tuple[str | None, str]:
    label, sep, path = text.partition("=")
    return (label, path) if sep and label and "/" not in label else (None, text)


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.studies.animation import AnimationError, animate, check_format, load_run
    from pathlib import Path

    robot = robot_or_none(args)
    try:
        check_format(Path(args.out))
        runs = []
        for text in args.runs:
            label, path = _label_path(text)
            runs.append(load_run(path, robot, label, args.move))

        shown = [-1]

        def progress(k: int, n: int) -> None:
            step = max(n // 10, 1)
            if not args.quiet and (k == n or k // step != shown[0]):
                shown[0] = k // step
                tty = sys.stderr.isatty()
                print(f"{chr(13) if tty else ''}pkm animate: frame {k}/{n}",
                      end="\n" if k == n or not tty else "", file=sys.stderr, flush=True)

        out = animate(runs, args.out, layout=args.layout, fps=args.fps, speed=args.speed,
                      duration=args.duration, title=args.title, progress=progress)
    except AnimationError as exc:
        print(f"pkm animate: error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {out} ({len(runs)} run{'s' if len(runs) > 1 else ''}, {args.layout})")
    return 0
