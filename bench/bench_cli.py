#!/usr/bin/env python3
"""CLI start-up benchmark: wall time of `pkm --help` and `pkm poles 0.6 1.15` against
`python -c pass` (the interpreter's own start-up) and `python -c "import numpy"` in the same run.

Each command runs N times as a fresh process (best and median wall time are reported); the
targets are absolute (what a user waits for): `pkm --help` < 0.3 s, `pkm poles` < 0.5 s. The
1-minute load average is printed: on a shared machine the baseline rows show how much of a
figure is the machine.

    python bench/bench_cli.py [--runs 15] [--json out.json]
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
from pathlib import Path

from benchutil import run_timed, runs_parser, target_status, write_json

ROOT = Path(__file__).resolve().parents[1]
VENV = ROOT / ".venv" / "bin"
PYTHON = str(VENV / "python") if (VENV / "python").exists() else sys.executable
PKM = str(VENV / "pkm") if (VENV / "pkm").exists() else None

CASES = [
    ("python -c pass", [PYTHON, "-c", "pass"], None),
    ("python -c 'import numpy'", [PYTHON, "-c", "import numpy"], None),
    ("pkm --help", [PKM, "--help"] if PKM else [PYTHON, "-m", "bringup_scripts.cli", "--help"], 0.3),
    ("pkm poles 0.6 1.15", [PKM, "poles", "0.6", "1.15"] if PKM else
     [PYTHON, "-m", "bringup_scripts.cli", "poles", "0.6", "1.15"], 0.5),
]


def wall_times(cmd: list[str], runs: int) -> list[float]:
    return [run_timed(cmd)[0] for _ in range(runs)]


def main(argv=None) -> int:
    args = runs_parser(__doc__, 15, "processes per command").parse_args(argv)
    load0 = os.getloadavg()[0]
    for _, cmd, _ in CASES:          # warm the page cache (and numba's, which these must not need)
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    rows = []
    for name, cmd, target in CASES:
        ts = wall_times(cmd, args.runs)
        rows.append({"command": name, "best_s": min(ts), "median_s": statistics.median(ts),
                     "target_s": target})
    base = rows[0]["best_s"]
    print(f"{args.runs} runs of each command as a fresh process; 1-min load average {load0:.2f} at start, "
          f"{os.getloadavg()[0]:.2f} at end; {os.cpu_count()} CPU(s).")
    print()
    print("| command | best wall time | median | minus `python -c pass` (best) | target | status |")
    print("|---|---:|---:|---:|---:|---|")
    for r in rows:
        tgt, st = target_status(r["best_s"], r["median_s"], r["target_s"])
        print(f"| `{r['command']}` | {1e3 * r['best_s']:.0f} ms | {1e3 * r['median_s']:.0f} ms | "
              f"{1e3 * (r['best_s'] - base):.0f} ms | {tgt} | {st} |")
    write_json(args.json, {"load_average": load0, "runs": args.runs, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
