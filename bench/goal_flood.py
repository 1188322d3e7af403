#!/usr/bin/env python3
"""Measure a goal flood (docs/faults.md quotes its output): N goals as fast as one rclpy
publisher can write them, against a live lockstep graph, and where each one ended.

The publisher uses rclpy's default QoS (``create_publisher(..., 10)``: reliable, volatile,
keep last 10), as a user's script would, or the graph's GOAL_QOS (``--qos goal``). Each goal
carries its number in the header stamp (ns). Counted:

* answered: goals whose ``accepted``/``rejected`` answer the probe saw on goal/status;
* shaper answered: the shaper's own count of goals answered (shaper/status ``goals``);
* unaccounted: goals the shaper never saw (lost in DDS before its subscription: Fast DDS
  reports no message-lost event for a reliable reader, and rclpy's EventsExecutor does not
  pass the writers' sequence numbers to a callback, so the shaper cannot count them).

    .venv/bin/python bench/goal_flood.py [--goals 2000] [--qos default|goal] [--json out.json]

Every process started is stopped by pid.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from rosutil import Graph, GraphProbe, answers, goal_msg, start_graph, wait_for  # noqa: E402


def flood(n: int, qos_name: str, settle: float) -> dict:
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PointStamped

    from pkm_msgs_py import topics as tp
    from pkm_msgs_py.convert import status_values
    with tempfile.TemporaryDirectory() as tmp, Graph(Path(tmp)) as g, GraphProbe(g) as pr:
        start_graph(g)
        shaper_status = pr.record(tp.SHAPER_STATUS, DiagnosticStatus, tp.LATCHED_QOS)
        pub = pr.publisher(tp.GOAL, PointStamped, 10 if qos_name == "default" else tp.GOAL_QOS)
        pr.wait_running()
        wait_for(lambda: pub.get_subscription_count() >= 1, 20, what="the shaper on goal")
        base = 10**9
        t0 = time.monotonic()
        for i in range(n):
            pub.publish(goal_msg(0.65 if i % 2 else 0.7, 1.15, stamp_ns=base + i))
        publish_s = time.monotonic() - t0

        def answered():
            return {a["goal_stamp_ns"] for a in answers(pr.status)
                    if a.get("state") in ("accepted", "rejected")}
        deadline = time.monotonic() + settle
        last, still = -1, time.monotonic()
        while time.monotonic() < deadline:           # until the answers stop coming for 3 s
            got = len(answered())
            if got != last:
                last, still = got, time.monotonic()
            elif time.monotonic() - still > 3.0 or got >= n:
                break
            time.sleep(0.1)
        time.sleep(1.5)                              # one more shaper/status (1 Hz)
        got = answered()
        st = status_values(shaper_status[-1][1]) if shaper_status else {}
        goals = st.get("goals", {})
        seen = goals.get("accepted", 0) + goals.get("rejected", 0)
        return {"goals": n, "qos": qos_name, "publish_s": round(publish_s, 3),
                "answered_seen_by_probe": len(got), "no_answer_seen": n - len(got),
                "shaper_answered": seen, "accepted": goals.get("accepted", 0), "unaccounted": n - seen}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goals", type=int, default=2000)
    ap.add_argument("--qos", choices=("default", "goal"), default="default")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--settle", type=float, default=60.0, help="longest wait for the answers (s)")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    out = []
    for _ in range(a.runs):
        r = flood(a.goals, a.qos, a.settle)
        print(json.dumps(r))
        out.append(r)
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
