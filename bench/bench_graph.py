#!/usr/bin/env python3
"""Benchmark of the ROS 2 node graph (docs/graph.md quotes its output).

1. Lockstep real-time factor at 1 kHz with the real plant integration (ode3, 1e-4 s), for
   both executors (rclpy SingleThreadedExecutor and rclpy.experimental EventsExecutor):
   (a) three node processes (``pkm up``), (b) one process (``pkm up --single-process``).
   RTF = simulated time / wall time over a window of ``--window`` s, while the graph runs
   moves B back and forth (ZV, all modes, mean design), read from the plant's own step
   count in /diagnostics.
2. Realtime mode at 1 kHz for ``--realtime`` s (default 60) on three processes: achieved
   rate, period jitter of the plant's timer (|interval - 1 ms|: p50, p99, max), missed
   periods (periods integrated without a state going out in between, as a share of all),
   control-loop latency (state out -> its effort in, p50/p99) and goal-to-first-reference
   latency (goal published -> first reference that moves, as the probe sees it).

    .venv/bin/python bench/bench_graph.py [--quick] [--json out.json] [--executors events,single]

Each graph runs in a domain and namespace of its own; every process started is stopped by
pid (SIGINT, then SIGKILL after 5 s).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PKM = str(Path(sys.executable).parent / "pkm")
B = ((0.6, 1.15), (0.7, 1.15))


class Probe:
    """A node of its own context: records plant diagnostics and references, sends goals."""

    def __init__(self, domain: int, ns: str, refs: bool):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState

        from pkm_msgs_py import convert as cv
        from pkm_msgs_py import topics as tp
        self.cv, self.ns = cv, ns
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("bench_probe", namespace=ns, context=self.ctx)
        self.diag, self.refs = [], []
        self.node.create_subscription(DiagnosticArray, tp.DIAGNOSTICS, self._diag, tp.EVENTS_QOS)
        if refs:                  # only for the latency of realtime runs: one more reader per step
            self.node.create_subscription(JointState, tp.REFERENCE,
                                          lambda m: self.refs.append((time.monotonic(), tuple(m.position))),
                                          tp.STREAM_QOS)
        self.goal = self.node.create_publisher(PointStamped, tp.GOAL, tp.GOAL_QOS)
        self.ex = EventsExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while not self.stop and self.ctx.ok():
            self.ex.spin_once(timeout_sec=0.05)

    def _diag(self, msg):
        for st in msg.status:
            if st.name == f"{self.ns}/plant":
                self.diag.append((time.monotonic(), self.cv.status_values(st)))

    def plant(self):
        return self.diag[-1][1] if self.diag else None

    def wait(self, cond, timeout, what):
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise RuntimeError(f"timed out waiting for {what}")
            time.sleep(0.02)

    def send(self, p):
        self.goal.publish(self.cv.point_msg(self.cv.ns_stamp(time.time_ns()), p))

    def close(self):
        self.stop = True
        self.thread.join(2)
        self.node.destroy_node()
        self.ctx.try_shutdown()


_n = [0]


def start_up(*args, refs=False):
    _n[0] += 1
    domain = 1 + (os.getpid() * 7 + 13 * _n[0]) % 100
    ns = f"/bench_{os.getpid()}_{_n[0]}"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.Popen([PKM, "up", "--namespace", ns, "--quiet", "--shaper", "zv", "--design", "mean",
                             *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            stdin=subprocess.DEVNULL, cwd=ROOT, start_new_session=True)
    return proc, Probe(domain, ns, refs)


def stop(proc, probe):
    probe.close()
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def lockstep_rtf(single: bool, executor: str, window: float) -> dict:
    load = os.getloadavg()[0]
    proc, pr = start_up("--executor", executor, *(["--single-process"] if single else []))
    try:
        pr.wait(lambda: (pr.plant() or {}).get("step", 0) > 500 and pr.goal.get_subscription_count(), 90,
                "the graph")
        t0, s0 = pr.diag[-1][0], pr.plant()["step"]
        t_goal, i = time.monotonic(), 0
        while time.monotonic() - t0 < window:
            if time.monotonic() >= t_goal:                      # moves B back and forth
                pr.send(B[1] if i % 2 == 0 else B[0])
                t_goal, i = time.monotonic() + 2.0, i + 1
            time.sleep(0.05)
        pr.wait(lambda: pr.diag[-1][0] > t0 + window, 5, "diagnostics")
        t1, s1 = pr.diag[-1][0], pr.plant()["step"]
        lat = pr.plant()["latency_us_p50"]
        return {"processes": 1 if single else 3, "executor": executor, "load_before": load,
                "rtf": (s1 - s0) * 1e-3 / (t1 - t0),
                "steps": s1 - s0, "wall_s": t1 - t0, "loop_latency_us_p50": lat}
    finally:
        stop(proc, pr)


def realtime(executor: str, duration: float, priority: int = 0) -> dict:
    load = os.getloadavg()[0]
    proc, pr = start_up("--executor", executor, "--mode", "realtime", "--realtime-priority", str(priority),
                        refs=True)
    try:
        pr.wait(lambda: ((pr.plant() or {}).get("stats_since_s") or 0) > 0.5
                and pr.goal.get_subscription_count() and pr.refs, 90, "the graph")
        t0, v0 = pr.diag[-1][0], pr.plant()
        lat, i = [], 0
        while time.monotonic() - t0 < duration:
            n = len(pr.refs)
            before = pr.refs[-1][1]
            t_send = time.monotonic()
            pr.send(B[1] if i % 2 == 0 else B[0])
            i += 1
            deadline = t_send + 2.0
            while time.monotonic() < deadline:
                moved = next((t for t, r in pr.refs[n:]
                              if max(abs(a - b) for a, b in zip(r, before)) > 1e-12), None)
                if moved is not None:
                    lat.append(moved - t_send)
                    break
                time.sleep(0.0005)
            time.sleep(max(0.0, t_send + 3.0 - time.monotonic()))
        pr.wait(lambda: pr.diag[-1][0] > t0 + duration, 5, "diagnostics")
        t1, v1 = pr.diag[-1][0], pr.plant()
        steps, wall = v1["step"] - v0["step"], t1 - t0
        periods = steps
        return {"executor": executor, "priority": priority, "load_before": load, "duration_s": wall,
                "achieved_rate_hz": steps / wall,
                "jitter_us_p50": v1["jitter_us_p50"], "jitter_us_p99": v1["jitter_us_p99"],
                "jitter_us_max": v1["jitter_us_max"],
                "missed_periods": v1["missed_periods"] - v0["missed_periods"],
                "missed_pct": 100.0 * (v1["missed_periods"] - v0["missed_periods"]) / max(periods, 1),
                "loop_latency_us_p50": v1["latency_us_p50"], "loop_latency_us_p99": v1["latency_us_p99"],
                "goal_to_reference_ms": {"n": len(lat), "p50": 1e3 * float(np.median(lat)) if lat else None,
                                         "max": 1e3 * float(np.max(lat)) if lat else None}}
    finally:
        stop(proc, pr)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="10 s windows, 15 s realtime run")
    ap.add_argument("--window", type=float, default=20.0, help="lockstep measuring window in s (default 20)")
    ap.add_argument("--realtime", type=float, default=60.0, help="realtime run in s (default 60)")
    ap.add_argument("--executors", default="events,single", help="comma-separated (default events,single)")
    ap.add_argument("--repeat", type=int, default=1, help="lockstep runs per case; the median is shown")
    ap.add_argument("--skip-realtime", action="store_true", help="lockstep only")
    ap.add_argument("--priority", type=int, default=50,
                    help="also run realtime with the plant at this SCHED_FIFO priority (0: skip; default 50)")
    ap.add_argument("--json", help="also write the results as JSON")
    args = ap.parse_args(argv)
    if args.quick:
        args.window, args.realtime = 10.0, 15.0
    exs = [e.strip() for e in args.executors.split(",")]
    print(f"# bench_graph: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}, load average {os.getloadavg()[0]:.2f}", flush=True)
    res = {"lockstep": [], "realtime": []}
    print("\n| lockstep, 1 kHz, ode3 1e-4 s | executor | RTF | target | state->effort p50 | load before |")
    print("|---|---|---|---|---|---|")
    for single in (False, True):
        for ex in exs:
            runs = sorted((lockstep_rtf(single, ex, args.window) for _ in range(args.repeat)),
                          key=lambda r: r["rtf"])
            r = dict(runs[len(runs) // 2], all_rtf=[x["rtf"] for x in runs])
            res["lockstep"].append(r)
            target = 3.0 if single else 1.0
            print(f"| {'one process' if single else 'three processes'} | {ex} | {r['rtf']:.2f}x | "
                  f">= {target:g}x {'ok' if r['rtf'] >= target else 'MISSED'} | "
                  f"{r['loop_latency_us_p50']:.0f} us | {r['load_before']:.2f} |"
                  + (f" runs: {', '.join(f'{x:.2f}' for x in r['all_rtf'])}" if args.repeat > 1 else ""),
                  flush=True)
    print(f"\n| realtime, 1 kHz, three processes, {args.realtime:g} s | executor | plant priority | rate | "
          "jitter p50/p99/max | missed | loop latency p50/p99 | goal -> first reference p50/max | "
          "load before |")
    print("|---|---|---|---|---|---|---|---|---|")
    for ex in ([] if args.skip_realtime else exs):
        for prio in sorted({0, args.priority}):
            r = realtime(ex, args.realtime, prio)
            res["realtime"].append(r)
            g = r["goal_to_reference_ms"]
            sched = f"SCHED_FIFO {prio}" if prio else "normal"
            print(f"| | {ex} | {sched} | {r['achieved_rate_hz']:.1f} Hz | "
                  f"{r['jitter_us_p50']:.0f} / {r['jitter_us_p99']:.0f} / {r['jitter_us_max']:.0f} us | "
                  f"{r['missed_periods']} ({r['missed_pct']:.2f} %, target < 0.5 %) | "
                  f"{r['loop_latency_us_p50']:.0f} / {r['loop_latency_us_p99']:.0f} us | "
                  f"{g['p50']:.1f} / {g['max']:.1f} ms (n = {g['n']}) | {r['load_before']:.2f} |", flush=True)
    print(f"\nload average at the end: {os.getloadavg()[0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
