"""``pkm recover DIR``: re-index a recording whose recorder was killed (SIGKILL, power cut)."""

from __future__ import annotations

import argparse

NAME = "recover"
HELP = "re-index a recording whose recorder was killed"
PARSER = {
    "description": "Rewrite a footer-less MCAP (SIGKILL, power cut) with summary and index and "
    "metadata.yaml with the true counts; a complete recording is left as it is."
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("directory", metavar="DIR")


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.logs import BagReader, recover

    before = BagReader(args.directory)
    was_truncated = before.truncated
    counts = recover(args.directory)
    what = "re-indexed" if was_truncated else "already complete, left unchanged:"
    print(f"{args.directory}: {what} {sum(counts.values())} messages on {len(counts)} topics")
    return 0
