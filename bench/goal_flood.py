#!/usr/bin/env python3
"""Measure a goal flood (docs/faults.md quotes its output): N goals over three points, all with
header stamp 0 (as `ros2 topic pub` sends them), as fast as one rclpy publisher writes them, into
a live lockstep graph; how many the shaper answered and how long it took.

Publisher kinds (``--qos``): ``default`` (rclpy's ``create_publisher(..., 10)``: reliable,
volatile, keep last 10, as a user's script), ``keep_all`` (reliable, volatile, keep all),
``transient_local`` (reliable, transient local, keep last 1000: the README's old flags) and
``keep_all_tl`` (reliable, transient local, keep all). Counted by goal id (every goal message
gets one, docs/graph.md):

* answered: goals whose ``accepted``/``rejected`` answer the probe saw on goal/status;
* shaper answered: the shaper's own count (shaper/status ``goals``);
* unaccounted: goals the shaper never saw (lost before its reader: a writer's history that
  overwrote samples its reader had not acknowledged yet).

    .venv/bin/python bench/goal_flood.py [--goals 2000] [--qos default|keep_all|transient_local|keep_all_tl]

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


def _qos(name: str):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    if name == "default":
        return 10
    keep = dict(history=HistoryPolicy.KEEP_ALL) if name.startswith("keep_all") else dict(
        history=HistoryPolicy.KEEP_LAST, depth=1000)
    tl = name in ("transient_local", "keep_all_tl")
    dur = DurabilityPolicy.TRANSIENT_LOCAL if tl else DurabilityPolicy.VOLATILE
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=dur, **keep)


QOS_NAMES = ("default", "keep_all", "transient_local", "keep_all_tl")
POINTS = ((0.65, 1.15), (0.7, 1.15), (0.62, 1.1))


def flood(n: int, qos_name: str, settle: float) -> dict:
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PointStamped

    from pkm_msgs_py import topics as tp
    from pkm_msgs_py.convert import status_values
    with tempfile.TemporaryDirectory() as tmp, Graph(Path(tmp)) as g, GraphProbe(g) as pr:
        start_graph(g)
        shaper_status = pr.record(tp.SHAPER_STATUS, DiagnosticStatus, tp.LATCHED_QOS)
        pub = pr.publisher(tp.GOAL, PointStamped, _qos(qos_name))
        pr.wait_running()
        wait_for(lambda: pub.get_subscription_count() >= 1, 20, what="the shaper on goal")
        t0 = time.monotonic()
        for i in range(n):
            pub.publish(goal_msg(*POINTS[i % 3], stamp_ns=0))
        publish_s = time.monotonic() - t0

        def answered():
            return {a["goal_id"] for a in answers(pr.status) if a.get("state") in ("accepted", "rejected")}
        deadline = time.monotonic() + settle
        last, still, t_all = -1, time.monotonic(), None
        while time.monotonic() < deadline:           # until all are answered or none came for 5 s
            got = len(answered())
            if got >= n:
                t_all = time.monotonic() - t0
                break
            if got != last:
                last, still = got, time.monotonic()
            elif time.monotonic() - still > 5.0:
                break
            time.sleep(0.1)
        time.sleep(1.5)                              # one more shaper/status (1 Hz)
        got = answered()
        st = status_values(shaper_status[-1][1]) if shaper_status else {}
        goals = st.get("goals", {})
        seen = goals.get("accepted", 0) + goals.get("rejected", 0)
        return {"goals": n, "qos": qos_name, "publish_s": round(publish_s, 3),
                "answered_seen_by_probe": len(got), "all_answered_after_s": t_all and round(t_all, 1),
                "shaper_answered": seen, "accepted": goals.get("accepted", 0), "unaccounted": n - seen}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goals", type=int, default=2000)
    ap.add_argument("--qos", choices=QOS_NAMES + ("all",), default="all")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--settle", type=float, default=150.0, help="longest wait for the answers (s)")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    out = []
    for _ in range(a.runs):
        for q in QOS_NAMES if a.qos == "all" else (a.qos,):
            r = flood(a.goals, q, a.settle)
            print(json.dumps(r), flush=True)
            out.append(r)
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
