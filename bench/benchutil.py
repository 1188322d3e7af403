"""What the benchmark scripts share: the workspace on sys.path and the --json output."""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pkm_msgs_py", "pkm_plant", "pkm_controller", "pkm_shaper", "bringup_scripts")


def use_workspace() -> None:
    """Put the workspace's packages first on sys.path (a script run without the venv's install)."""
    for pkg in PACKAGES:
        if str(ROOT / pkg) not in sys.path:
            sys.path.insert(0, str(ROOT / pkg))


def write_json(target: str | None, doc: Any, indent: int = 2) -> None:
    """The --json option: nothing for None, stdout for '-', else the file."""
    if not target:
        return
    text = json.dumps(doc, indent=indent)
    if target == "-":
        print(text)
    else:
        Path(target).write_text(text + "\n")


def runs_parser(doc: str, runs: int, what: str) -> argparse.ArgumentParser:
    """The options of a script timing fresh processes: --runs N, --json PATH."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=runs, help=f"{what} (default {runs})")
    ap.add_argument("--json", metavar="PATH", help="also write the results as JSON ('-' = stdout)")
    return ap


def run_timed(cmd: list[str]) -> tuple[float, float]:
    """(wall time, CPU time of it and its children) of one fresh process, its output discarded."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def target_status(best_s: float, median_s: float, target_s: float | None) -> tuple[str, str]:
    """(``< T s`` or ``-``, status) of a timing against an absolute target: met when the median
    is under it, "met (best; median not)" when only the best run is, else NOT met."""
    if not target_s:
        return "-", "-"
    status = ("met" if median_s < target_s
              else "met (best; median not)" if best_s < target_s else "NOT met")
    return f"< {target_s:g} s", status
