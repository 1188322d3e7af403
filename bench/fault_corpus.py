#!/usr/bin/env python3
"""The fault corpus counts of docs/faults.md: every adversarial case the test suite tries, by
category, and how many the product handled (the case's test passed).

Runs the fault test modules once with pytest (slow ones included: ``-m "slow or not slow"``),
reads the JUnit XML and tabulates. A *case* is one pytest item (one parametrisation); some
items try a list of faults each (the bad goals, the malformed messages, the nodes of a
shutdown case): ``faults`` counts those too (INNER below), handled only if the item passed.

    .venv/bin/python bench/fault_corpus.py [--markdown] [--xml FILE (reuse a run)]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODULES = ["bringup_scripts/test/test_adversarial_files.py",
           "bringup_scripts/test/test_recorder_disk_full.py",
           "tests/test_graph_bad_input.py", "tests/test_graph_faults.py",
           "tests/test_graph_startup_faults.py", "tests/test_graph_shutdown.py", "tests/test_record_live.py",
           "tests/test_record_lossless.py"]
# test name prefix -> category (first match wins)
CATEGORIES = [
    ("test_flipped_bit", "damaged recordings (info / recover / report)"),
    ("test_file_cut", "damaged recordings (info / recover / report)"),
    ("test_footer_cut", "damaged recordings (info / recover / report)"),
    ("test_intact_recording", "damaged recordings (info / recover / report)"),
    ("test_step_budget", "budgets (steps, workers)"),
    ("test_workers", "budgets (steps, workers)"),
    ("test_no_temporary", "failed writes (temporary files, full disk, read-only)"),
    ("test_read_only", "failed writes (temporary files, full disk, read-only)"),
    ("test_a_full_disk", "failed writes (temporary files, full disk, read-only)"),
    ("test_the_writer_fails", "failed writes (temporary files, full disk, read-only)"),
    ("test_pkm_record_exits_1", "failed writes (temporary files, full disk, read-only)"),
    ("test_poles", "CLI inputs at the edge"),
    ("test_negative", "CLI inputs at the edge"),
    ("test_goal_json", "CLI inputs at the edge"),
    ("test_bad_goals", "bad goals, floods, malformed messages"),
    ("test_goal_flood", "bad goals, floods, malformed messages"),
    ("test_malformed", "bad goals, floods, malformed messages"),
    ("test_shaper_settings", "bad goals, floods, malformed messages"),
    ("test_singular_example", "bad goals, floods, malformed messages"),
    ("test_lockstep_", "peers killed or stopped, outages, divergence"),
    ("test_realtime_controller", "peers killed or stopped, outages, divergence"),
    ("test_plant_that_diverges", "peers killed or stopped, outages, divergence"),
    ("test_bad_params", "parameters and start-up"),
    ("test_bad_node_parameter", "parameters and start-up"),
    ("test_a_node_started_alone", "parameters and start-up"),
    ("test_a_params_file", "parameters and start-up"),
    ("test_an_integer", "parameters and start-up"),
    ("test_pkm_up_checks", "parameters and start-up"),
    ("test_pkm_up_refuses", "parameters and start-up"),
    ("test_sigkill", "signals and process lifetime"),
    ("test_each_node_exits", "signals and process lifetime"),
    ("test_pkm_up_exits", "signals and process lifetime"),
    ("test_pkm_up_stops", "signals and process lifetime"),
    ("test_sigint_and_sigterm", "signals and process lifetime"),
    ("test_", "recordings under load, stalls and goals with a recorder"),
]
# items that try several faults each
INNER = {"test_bad_goals_are_rejected_with_their_reason_and_the_last_good_reference_is_kept": 8,   # BAD_GOALS
         "test_malformed_messages_are_dropped_with_a_log_line": 7,     # 4 joint_states, 2 effort, 1 reference
         "test_each_node_exits_cleanly_within_2_s_of_the_signal": 3}   # plant, controller, shaper


def category(name: str) -> str:
    return next(c for prefix, c in CATEGORIES if name.startswith(prefix))


def tabulate(xml: Path) -> list[dict]:
    rows: dict[str, dict] = {}
    for case in ET.parse(xml).getroot().iter("testcase"):
        name = case.get("name", "")
        base = name.split("[")[0]
        r = rows.setdefault(category(base), {"cases": 0, "handled": 0, "skipped": 0, "faults": 0,
                                              "faults_handled": 0})
        kids = {c.tag for c in case}
        if "skipped" in kids:
            r["skipped"] += 1
            continue
        n = INNER.get(base, 1)
        ok = not ({"failure", "error"} & kids)
        r["cases"] += 1
        r["faults"] += n
        r["handled"] += ok
        r["faults_handled"] += n if ok else 0
    return [dict(category=k, **v) for k, v in rows.items()]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--xml", type=Path, help="tabulate this JUnit XML instead of running the tests")
    ap.add_argument("--markdown", action="store_true")
    a = ap.parse_args()
    xml = a.xml or Path("/tmp") / "pkm_fault_corpus.xml"
    if a.xml is None:
        subprocess.run([sys.executable, "-m", "pytest", "-q", "-m", "slow or not slow", f"--junitxml={xml}",
                        *MODULES], cwd=ROOT)
    rows = tabulate(xml)
    total = {k: sum(r[k] for r in rows) for k in ("cases", "handled", "skipped", "faults", "faults_handled")}
    if a.markdown:
        print("| category | cases tried | handled | faults tried | handled |\n|---|---:|---:|---:|---:|")
        for r in rows + [dict(category="**total**", **total)]:
            print(f"| {r['category']} | {r['cases']} | {r['handled']} | {r['faults']} "
                  f"| {r['faults_handled']} |")
        if total["skipped"]:
            print(f"\n({total['skipped']} case(s) skipped on this machine)")
    else:
        for r in rows + [dict(category="total", **total)]:
            print(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
