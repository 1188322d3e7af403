"""``pkm info DIR``: topics, counts and duration of a recording, and whether it is intact.

Every chunk's CRC is checked (and the data section's and summary's where the writer stored
them): a damaged or truncated recording is listed as far as it reads, its damaged chunks
named (index, byte offset, log-time range, messages lost), and the exit status is 1.
"""

from __future__ import annotations

import argparse
import json

from bringup_scripts.commands.common import add_recording_arg, error_line

NAME = "info"
HELP = "topics, counts and duration of a recording; checks every CRC"
PARSER = {"description": "What a recording holds and whether it is intact: every chunk's CRC is "
          "checked; a damaged or truncated recording is listed as far as it reads, its damaged chunks "
          "named, and the exit status is 1 (`pkm salvage DIR` salvages the intact part)."}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_recording_arg(p)
    p.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.formatting import plural
    from bringup_scripts.recording import BagError, BagReader
    from bringup_scripts.recording.integrity import check

    result = check(args.directory)          # BagError (exit 2) only when nothing can be read
    reader, read_error = None, None
    try:
        reader = BagReader(args.directory)
    except BagError as exc:
        read_error = error_line(exc)
    intact = result.topic_counts()
    if reader is not None and result.ok:
        topics = {name: {"type": info.type_name, "count": info.count} for name, info in reader.topics.items()}
        start, end = reader.start_ns, reader.end_ns
    else:   # what the byte-by-byte check read: the intact messages only
        types = result.topic_types()
        names = list(types) + [n for n in intact if n not in types]
        topics = {name: {"type": types.get(name), "count": intact.get(name, 0)} for name in names}
        start, end = result.start_ns, result.end_ns
    metadata = reader.metadata if reader is not None else result.metadata
    custom = (metadata or {}).get("custom_data") or {}
    files = [str(f) for f in reader.files] if reader is not None else [str(f.path) for f in result.files]
    messages = sum(t["count"] for t in topics.values())
    problems = result.problems()
    doc = {
        "path": str(args.directory),
        "files": files,
        "ok": result.ok,
        "truncated": result.truncated,
        "damaged": result.damaged,
        "warning": reader.warning if reader is not None else read_error,
        "messages": messages,
        "start_ns": start,
        "duration_s": (end - start) / 1e9 if start is not None and end is not None else 0.0,
        "topics": topics,
        "integrity": result.to_dict(),
        "custom_data": dict(custom),
    }
    from bringup_scripts.recording.losses import loss_lines, recording_losses

    doc["losses"] = recording_losses(reader) if reader is not None else None
    status = 0 if result.ok else 1
    if args.json:
        print(json.dumps(doc))
        return status
    state = "" if result.ok else (" (DAMAGED" if result.damaged else " (TRUNCATED") + \
        f": counts are the intact messages; `pkm salvage {args.directory}` salvages them)"
    lines = [f"{args.directory}: {plural(messages, 'message')} on {plural(len(topics), 'topic')}, "
             f"{doc['duration_s']:.3f} s{state}"]
    if read_error:
        lines.append(f"  warning: {read_error}")
    elif reader.warning:
        lines += [f"  warning: {w}" for w in reader.warning.splitlines()]
    lines += [f"  damaged: {p}" for p in problems]
    width = max((len(n) for n in topics), default=10)
    for name, t in topics.items():
        lines.append(f"  {name:<{width}}  {t['count']:8d}  {t['type'] or '?'}")
    from bringup_scripts.recording.metadata import custom_key

    for key in map(custom_key, ("source", "namespace", "scenario", "shaper", "recovered_from", "left_out")):
        if key in custom:
            text = str(custom[key])
            lines.append(f"  {key}: {text if len(text) < 200 else text[:197] + '...'}")
    robot = _planar_robot_line(custom)
    if robot:
        at = next((i for i, line in enumerate(lines) if line.startswith("  pkm.")), len(lines))
        lines.insert(at, robot)
    lines += loss_lines(doc["losses"])
    print("\n".join(lines))
    return status


def _planar_robot_line(custom) -> str | None:
    """``  robot: 3rrr (planar, dof 3; joints ..; actuated ..)`` for a planar robot's recording."""
    from bringup_scripts.recording.metadata import from_custom_data
    from bringup_scripts.recording.metadata import planar_robot_of_custom

    try:
        desc = planar_robot_of_custom(from_custom_data(custom).get("robot"))
    except ValueError as exc:
        return f"  robot: planar, but its description does not load: {exc}"
    if desc is None:
        return None
    return (f"  robot: {desc.name} (planar, dof {desc.dof}, {len(desc.chains)} chains "
            f"{'/'.join(c.kinds for c in desc.chains)}; joints {', '.join(desc.joint_names)}; "
            f"actuated {', '.join(desc.actuated_names)})")
