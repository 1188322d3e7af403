"""``pkm record | replay | report | compare | info | recover``: recordings from the command line.

Registered into the ``pkm`` CLI by :func:`register` (cli.py finds it). A missing, corrupt
or truncated recording ends with one line on stderr and exit status 2, like every ``pkm``
error; ``pkm recover`` repairs a recording whose recorder was killed (SIGKILL, power cut).
"""

from __future__ import annotations

import json
import math

__all__ = ["register"]

RECORD_EPILOG = """examples:
  pkm record runs/b1                       # the graph's topics in /pkm, /clock, /diagnostics
  pkm record runs/all --all                # and every other topic that appears
  pkm record runs/js --topics joint_states effort_command --duration 10
"""
REPLAY_EPILOG = """examples:
  pkm replay runs/b1                       # original timing
  pkm replay runs/b1 --rate 5 --clock      # five times faster, with /clock from the log times
  pkm replay runs/b1 --goals-only          # re-send the goals into a running graph (re-run it)
  pkm replay runs/b1 --namespace /sim2 --topics joint_states
"""


def _robot_or_none(args):
    from bringup_scripts.cli import load_robot

    return load_robot(args) if (args.params or args.preset) else None


def _robot_args(p) -> None:
    from bringup_scripts.cli import add_robot_args

    add_robot_args(p)
    p.set_defaults(preset=None)  # default: the recording's robot (custom_data), else paper


def _move(text: str) -> int | None:
    import argparse

    if text == "last":
        return None
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a move index (0, 1, ...) or 'last'") from None
    if v < -1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a move index >= 0 or 'last'")
    return v


def cmd_record(args) -> int:
    from bringup_scripts.logs.recorder import run

    return run(args)


def cmd_replay(args) -> int:
    from bringup_scripts.logs.replay import run

    return run(args)


def cmd_report(args) -> int:
    from bringup_scripts.analysis.report import write_report

    doc = write_report(
        args.directory,
        args.out,
        robot=_robot_or_none(args),
        baseline=args.baseline,
        move=args.move,
        namespace=args.namespace,
        plots=not args.no_plots,
    )
    m = doc["metrics"]
    from bringup_scripts.logs import BagReader
    from bringup_scripts.logs.losses import loss_lines, recording_losses

    doc["losses"] = recording_losses(BagReader(args.directory))
    if args.json:
        print(json.dumps(doc, default=_default))
        return 0
    mv = doc["move"]
    lines = [
        f"{doc['recording']}: {doc['source']} recording, move {mv['index']} of {mv['count']} to "
        f"({mv['goal'][0]:.4g}, {mv['goal'][1]:.4g}) m, {mv['samples']} samples",
        f"  overshoot θ1, θ2   {_fmt(m['overshoot_pct'], 2)} %",
        f"  settling time (2%) {_fmt(m['settling_time_s'])} s",
        f"  peak torque        {_fmt(m['peak_torque'])} N m",
    ]
    if "pre_pct" in m:
        lines.append(
            f"  PRE {_fmt(m['pre_pct'])} %   PRV {_fmt(m['prv_pct'], 2)} %   "
            f"t_s {_fmt(m['t_s'], 4)} s   torque ratio {_fmt(m['peak_torque_ratio'])}"
        )
    else:
        lines.append("  PRE/PRV: no unshaped baseline (pass --baseline DIR)")
    lines += loss_lines(doc["losses"])
    lines.append(
        f"  wrote {doc['out']}/report.md, report.json"
        + ("" if args.no_plots else f" and {len(doc['plots'])} PNG plots")
    )
    print("\n".join(lines))
    return 0


def cmd_compare(args) -> int:
    from bringup_scripts.analysis.report import compare_markdown, compare_recordings

    doc = compare_recordings(
        args.a, args.b, robot=_robot_or_none(args), move=args.move, namespace=args.namespace
    )
    print(json.dumps(doc, default=_default) if args.json else compare_markdown(doc))
    return 0


def cmd_info(args) -> int:
    from bringup_scripts.logs import BagReader

    reader = BagReader(args.directory)
    custom = (reader.metadata or {}).get("custom_data") or {}
    start, end = reader.start_ns, reader.end_ns
    doc = {
        "path": str(args.directory),
        "files": [str(f) for f in reader.files],
        "truncated": reader.truncated,
        "warning": reader.warning,
        "messages": reader.message_count,
        "start_ns": start,
        "duration_s": (end - start) / 1e9 if start is not None else 0.0,
        "topics": {
            name: {"type": info.type_name, "count": info.count} for name, info in reader.topics.items()
        },
        "custom_data": dict(custom),
    }
    from bringup_scripts.logs.losses import loss_lines, recording_losses

    doc["losses"] = recording_losses(reader)
    if args.json:
        print(json.dumps(doc))
        return 0
    lines = [
        f"{args.directory}: {reader.message_count} messages, {doc['duration_s']:.3f} s"
        + (" (TRUNCATED: run `pkm recover`)" if reader.truncated else "")
    ]
    if reader.warning:
        lines += [f"  warning: {w}" for w in reader.warning.splitlines()]
    width = max((len(n) for n in reader.topics), default=10)
    for name, info in reader.topics.items():
        lines.append(f"  {name:<{width}}  {info.count:8d}  {info.type_name}")
    for key in ("pkm.source", "pkm.scenario", "pkm.shaper"):
        if key in custom:
            text = str(custom[key])
            lines.append(f"  {key}: {text if len(text) < 200 else text[:197] + '...'}")
    lines += loss_lines(doc["losses"])
    print("\n".join(lines))
    return 0


def cmd_recover(args) -> int:
    from bringup_scripts.logs import BagReader, recover

    before = BagReader(args.directory)
    was_truncated = before.truncated
    counts = recover(args.directory)
    what = "re-indexed" if was_truncated else "already complete, left unchanged:"
    print(f"{args.directory}: {what} {sum(counts.values())} messages on {len(counts)} topics")
    return 0


def _default(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(type(o).__name__)


def _fmt(v, nd=3):
    if v is None:
        return "—"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x, nd) for x in v)
    if isinstance(v, float) and not math.isfinite(v):
        return "—"
    return f"{v:.{nd}f}"


def register(sub) -> None:
    """Add the recording subcommands to the ``pkm`` parser."""
    import argparse

    from bringup_scripts.logs import recorder, replay

    raw = argparse.RawDescriptionHelpFormatter

    p = sub.add_parser(
        "record",
        help="record the graph's topics to a rosbag2/MCAP directory",
        description="Record the node graph's topics (raw CDR, receive time) into a new "
        "rosbag2-compatible directory (metadata.yaml + MCAP). SIGINT or SIGTERM "
        "finish the file (indexed, exact counts); an existing non-empty DIR is "
        "refused.",
        epilog=RECORD_EPILOG,
        formatter_class=raw,
    )
    recorder.add_arguments(p)
    p.set_defaults(func=cmd_record)

    p = sub.add_parser(
        "replay",
        help="republish a recording with its original timing",
        description="Republish a recording's raw messages at their recorded times (rate "
        "factor, topic selection, start offset, loop, /clock), or only its goals "
        "into a running graph.",
        epilog=REPLAY_EPILOG,
        formatter_class=raw,
    )
    replay.add_arguments(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser(
        "report",
        help="metrics (Markdown + JSON) and PNG plots of a recording",
        description="Turn a recording (pkm record, pkm simulate --record or any rosbag2 MCAP "
        "with the graph's topics) into design section 7's metrics and plots: "
        "joints with the shaped reference, the path of E on the workspace map, "
        "torques, residual energy, poles and impulses.",
    )
    p.add_argument("directory", metavar="DIR", help="recording (bag directory or .mcap file)")
    p.add_argument("--out", metavar="OUT", help="output folder (default DIR_report beside DIR)")
    p.add_argument(
        "--baseline",
        metavar="DIR2",
        help="recording of the unshaped run of the same move (PRE, "
        "PRV, torque ratios); offline recordings carry it",
    )
    p.add_argument(
        "--move", type=_move, default=0, metavar="N|last", help="which move (default 0, the first)"
    )
    p.add_argument("--namespace", default=None, metavar="NS", help="the graph's namespace in the recording")
    _robot_args(p)
    p.add_argument("--no-plots", action="store_true", help="metrics only")
    p.add_argument("--json", action="store_true", help="print the report document as JSON")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser(
        "compare",
        help="how two recordings differ (joints, metrics)",
        description="Largest joint, E and torque differences over the common times (B "
        "interpolated onto A) and the metrics side by side, as Markdown or JSON.",
    )
    p.add_argument("a", metavar="A", help="first recording")
    p.add_argument("b", metavar="B", help="second recording")
    p.add_argument("--move", type=_move, default=0, metavar="N|last", help="which move of each (default 0)")
    p.add_argument("--namespace", default=None, metavar="NS", help="the graph's namespace in the recordings")
    _robot_args(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of Markdown")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser(
        "info",
        help="topics, counts and duration of a recording",
        description="What a recording holds (reads truncated files too, and says so).",
    )
    p.add_argument("directory", metavar="DIR")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser(
        "recover",
        help="re-index a recording whose recorder was killed",
        description="Rewrite a footer-less MCAP (SIGKILL, power cut) with summary and index and "
        "metadata.yaml with the true counts; a complete recording is left as it is.",
    )
    p.add_argument("directory", metavar="DIR")
    p.set_defaults(func=cmd_recover)
