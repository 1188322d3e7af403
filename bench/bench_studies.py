#!/usr/bin/env python3
"""Study wall-time benchmark: `pkm study robustness` and `pkm study table` as a user runs them
(fresh processes, default options), beside the other ways to run them in the same invocation.

Each command runs N times, alternating, as a fresh process writing to a temporary folder;
best and median wall time and the CPU time of the process and its children are reported.
Targets (absolute, what a user waits for): robustness < 5 s, table < 10 s, on the default
execution. The other rows are the same study run elsewhere (robustness on one thread; the
table on a LocalCluster of 2 workers), so that the ratio of the default to them is measured on
the same machine at the same time; the 1-minute load average is printed (a shared machine).

    python bench/bench_studies.py [--runs 3] [--json out.json]
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
from pathlib import Path

from benchutil import run_timed, runs_parser, target_status, write_json

ROOT = Path(__file__).resolve().parents[1]
VENV = ROOT / ".venv" / "bin"
PKM = [str(VENV / "pkm")] if (VENV / "pkm").exists() else [sys.executable, "-m", "bringup_scripts.cli"]

#: (label, arguments after `pkm study`, target in s or None)
CASES = [
    ("pkm study robustness (default: threads of one process)", ["robustness"], 5.0),
    ("pkm study robustness --workers 1 (one thread)", ["robustness", "--workers", "1"], None),
    ("pkm study table (default: one process)", ["table"], 10.0),
    ("pkm study table --workers 2 (LocalCluster)", ["table", "--workers", "2"], None),
]


def timed(args: list[str]) -> tuple[float, float]:
    """(wall, CPU of the children) of one `pkm study ...` in a fresh folder."""
    with tempfile.TemporaryDirectory() as out:
        return run_timed(PKM + ["study", *args, "--out", out])


def main(argv=None) -> int:
    args = runs_parser(__doc__, 3, "runs of each command").parse_args(argv)
    load0 = os.getloadavg()[0]
    timed(["robustness", "--runs", "20"])            # warm the page cache and numba's disk cache
    samples: dict[str, list[tuple[float, float]]] = {name: [] for name, _, _ in CASES}
    for _ in range(args.runs):                         # alternating: the machine's load hits all
        for name, study_args, _ in CASES:
            samples[name].append(timed(study_args))
    rows = []
    for name, study_args, target in CASES:
        walls = [w for w, _ in samples[name]]
        cpus = [c for _, c in samples[name]]
        rows.append({"command": name, "args": study_args, "best_s": min(walls),
                     "median_s": statistics.median(walls), "cpu_median_s": statistics.median(cpus),
                     "target_s": target})
    print(f"{args.runs} runs of each command (alternating, fresh processes); 1-min load average "
          f"{load0:.2f} at start, {os.getloadavg()[0]:.2f} at end; {os.cpu_count()} CPU(s).")
    print()
    print("| command | best wall time | median | CPU (median) | target | status |")
    print("|---|---:|---:|---:|---:|---|")
    for r in rows:
        tgt, st = target_status(r["best_s"], r["median_s"], r["target_s"])
        print(f"| `{r['command']}` | {r['best_s']:.2f} s | {r['median_s']:.2f} s | "
              f"{r['cpu_median_s']:.2f} s | {tgt} | {st} |")
    by = {r["command"]: r for r in rows}
    print()
    for a, b in ((CASES[0][0], CASES[1][0]), (CASES[2][0], CASES[3][0])):
        print(f"{a}: {by[b]['median_s'] / by[a]['median_s']:.2f}x faster than {b.split(' (')[0]} (medians)")
    write_json(args.json, {"load_average": load0, "runs": args.runs, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
