"""``pkm salvage DIR`` (formerly ``pkm recover DIR``): salvage every intact message of a damaged
or truncated recording into a NEW recording (the input is only read)."""

from __future__ import annotations

import argparse
import json

from bringup_scripts.commands.common import add_recording_arg

NAME = "salvage"
HELP = "salvage the intact part of a damaged or truncated recording into a new one"
PARSER = {
    "description": "Check every chunk's CRC; copy every intact message (intact chunks, the complete "
    "beginning of a chunk cut off by the end of the file, messages outside chunks) into a new "
    "rosbag2 directory with an indexed MCAP and metadata.yaml (default DIR_recovered, written in a "
    "temporary directory and renamed when complete; DIR is never modified). Prints the messages "
    "recovered and lost per topic. An intact recording is left alone (exit 0, nothing written)."
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_recording_arg(p)
    p.add_argument("--out", metavar="OUT", default=None,
                   help="the new recording (default DIR_recovered beside DIR; must not exist)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.recording.integrity import check
    from bringup_scripts.recording.recover import salvage

    first = check(args.directory)
    if first.ok:
        counts = first.topic_counts()
        doc = {"path": args.directory, "ok": True, "output": None, "recovered": counts, "lost": {}}
        text = (f"{args.directory}: intact (every CRC holds, summary and footer present), "
                f"{sum(counts.values())} messages on {len(counts)} topics; nothing to recover")
        print(json.dumps(doc) if args.json else text)
        return 0
    res = salvage(args.directory, args.out)
    got, lost = sum(res.recovered.values()), sum(res.lost.values())
    approx = "" if res.lost_exact else " known (more may have gone with the cut end)"
    doc = {"path": args.directory, "ok": False, "output": str(res.output), "recovered": res.recovered,
           "lost": res.lost, "lost_exact": res.lost_exact, "problems": res.check.problems()}
    if args.json:
        print(json.dumps(doc))
        return 0
    lines = [f"{args.directory}: recovered {got} messages into {res.output}, {lost} lost{approx}"]
    lines += [f"  damaged: {p}" for p in res.check.problems()]
    names = list(res.recovered) + [t for t in res.lost if t not in res.recovered]
    width = max((len(n) for n in names), default=10)
    lines.append(f"  {'topic':<{width}}  {'recovered':>9}  {'lost':>6}")
    for name in names:
        lines.append(f"  {name:<{width}}  {res.recovered.get(name, 0):9d}  {res.lost.get(name, 0):6d}")
    print("\n".join(lines))
    return 0
