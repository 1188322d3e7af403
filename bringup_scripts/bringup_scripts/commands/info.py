"""``pkm info DIR``: topics, counts and duration of a recording (truncated ones too)."""

from __future__ import annotations

import argparse
import json

NAME = "info"
HELP = "topics, counts and duration of a recording"
PARSER = {"description": "What a recording holds (reads truncated files too, and says so)."}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("directory", metavar="DIR")
    p.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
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
