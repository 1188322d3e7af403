#!/usr/bin/env python3
"""Planar shaping benchmark: the refined design's PRE and design time on the planar presets.

One invocation, after a warm-up that loads or compiles the kernels, runs for each preset (3rrr,
3prr, 3rpr, the independent reference's robots) four moves of 0.02-0.14 m and 3-15 deg (the
reference's small and large moves, half the large one, and a fourth direction with the
rotation sign of the large one), each continuous PD and sampled at 1 kHz (ode3 at 1e-4 s, 4 s):
the ``mean`` ZV design on all modes and the ``refined`` one (pkm_simulate's defaults: 60
predictions at most, the first adjusted impulse 40 ms after the goal). It prints PRE of both,
the refined design's time (its own report: the wall time of the solve) and status, then per
timing the worst refined PRE (target <= 0.1 %) and the median design time (target <= 50 ms).
Then the refined design of every move again, 3 times: the median of a warm solve in wall time
and in the process's CPU time (on a loaded machine the wall time counts the other processes'
share of the cores too). With sampled PD the design is refine_planar's two passes.

    python bench/bench_planar_shaping.py [--json out.json]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

from benchutil import ROOT, use_workspace, write_json

use_workspace()

from bringup_scripts.simulation.planar_runner import PlanarScenario, simulate_planar_move  # noqa: E402
from pkm_msgs_py.robot import load_preset  # noqa: E402
from pkm_plant.planar_model import PlanarModel  # noqa: E402
from pkm_shaper.model_based import RefineSettings  # noqa: E402
from pkm_shaper.planar_planning import PlanarShapedReference  # noqa: E402
from pkm_shaper.planar_planning import refine_planar  # noqa: E402
from pkm_shaper.planar_prediction import PLANAR_PREDICT_DT  # noqa: E402
from pkm_shaper.planning import ShaperConfig  # noqa: E402

DEG = math.pi / 180


def moves(preset: str) -> list[tuple[str, tuple, tuple]]:
    """The reference's two moves of the preset, half the large one, and one more direction."""
    import json

    cases = json.loads((ROOT / "tests/data/reference/planar/public_cases.json").read_text())["sets"]
    name = {"3rrr": "RRR_pub", "3prr": "PRR_pub", "3rpr": "RPR_pub"}[preset]
    mv = {m["name"]: m for m in cases[name]["moves"]}
    p0, p1 = np.array(mv["large"]["P0"]), np.array(mv["large"]["P1"])
    sign = np.sign(p1[2] - p0[2])
    return [("small", tuple(mv["small"]["P0"]), tuple(mv["small"]["P1"])),
            ("large", tuple(p0), tuple(p1)),
            ("half", tuple(p0), tuple(p0 + 0.5 * (p1 - p0))),
            ("other", (0.03, -0.03, 0.0), (-0.05, 0.03, sign * 9 * DEG))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="PATH", help="also write the results as JSON ('-' = stdout)")
    a = ap.parse_args()
    settings = RefineSettings(dt=PLANAR_PREDICT_DT)
    mean = ShaperConfig(family="zv", modes="all", design="mean")
    refined = ShaperConfig(family="zv", modes="all", design="refined")
    warm = PlanarModel(load_preset("3rrr"))
    sc = PlanarScenario(start=(0, 0, 0), goal=(0.02, 0, 0.05), duration=1.0)
    simulate_planar_move(warm, sc, refined, refine_settings=settings)
    simulate_planar_move(warm, PlanarScenario(start=(0, 0, 0), goal=(0.02, 0, 0.05), duration=1.0,
                                              control_rate=1000.0), refined, refine_settings=settings)
    rows = []
    print(f"{'preset':6s} {'move':6s} {'control':10s} {'|dp| m':>7s} {'dphi':>6s} {'PRE mean %':>10s} "
          f"{'PRE refined %':>13s} {'design ms':>9s} status")
    for preset in ("3rrr", "3prr", "3rpr"):
        model = PlanarModel(load_preset(preset))
        for label, p0, p1 in moves(preset):
            for rate in (None, 1000.0):
                sc = PlanarScenario(start=p0, goal=p1, duration=4.0, control_rate=rate)
                o_mean = simulate_planar_move(model, sc, mean)
                o_ref = simulate_planar_move(model, sc, refined, unshaped=o_mean.unshaped,
                                             refine_settings=settings)
                rep = o_ref.result["shaper"]["refinement"]
                row = {"preset": preset, "move": label, "control": "continuous" if rate is None else "1 kHz",
                       "distance_m": float(np.hypot(p1[0] - p0[0], p1[1] - p0[1])),
                       "dphi_deg": float((p1[2] - p0[2]) / DEG),
                       "pre_mean_pct": o_mean.result["metrics"]["pre_pct"],
                       "pre_refined_pct": o_ref.result["metrics"]["pre_pct"],
                       "design_ms": rep["design_ms"], "status": rep["status"],
                       "evaluations": rep["evaluations"],
                       "outcome": o_ref.outcome["verdict"]}
                rows.append(row)
                print(f"{preset:6s} {label:6s} {row['control']:10s} {row['distance_m']:7.3f} "
                      f"{row['dphi_deg']:6.1f} "
                      f"{row['pre_mean_pct']:10.4f} {row['pre_refined_pct']:13.4f} {row['design_ms']:9.1f} "
                      f"{row['status']} ({row['evaluations']} predictions, {row['outcome']})")
    summary = {}
    for ctl in ("continuous", "1 kHz"):
        sel = [r for r in rows if r["control"] == ctl]
        summary[ctl] = {"worst_pre_refined_pct": max(r["pre_refined_pct"] for r in sel),
                        "worst_pre_mean_pct": max(r["pre_mean_pct"] for r in sel),
                        "median_design_ms": statistics.median(r["design_ms"] for r in sel),
                        "max_design_ms": max(r["design_ms"] for r in sel)}
        s = summary[ctl]
        print(f"{ctl:10s}: refined PRE worst {s['worst_pre_refined_pct']:.4f} % (target <= 0.1; mean design "
              f"worst {s['worst_pre_mean_pct']:.4f} %), design time median {s['median_design_ms']:.1f} ms, "
              f"max {s['max_design_ms']:.1f} ms (target median <= 50)")
    # a warm solve of each move's problem, repeated: the design time without the runs around it,
    # in wall time and in this process's CPU time
    warm_rows = []
    for preset in ("3rrr", "3prr", "3rpr"):
        model = PlanarModel(load_preset(preset))
        for label, p0, p1 in moves(preset):
            for rate in (None, 1000.0):
                got = {}

                def submit(fn, problem, s, got=got):
                    got["problem"] = problem
                    return type("Done", (), {"result": lambda self, timeout=None: fn(problem, s),
                                             "done": lambda self: True})()

                ref = PlanarShapedReference(model, refined, model.ik(p0), control_rate=rate,
                                            refine_settings=settings, submit=submit)
                ref.add_goal(0.0, p1)
                times, cpu = [], []
                for _ in range(3):
                    t0, c0 = time.perf_counter(), time.process_time()
                    res = refine_planar(got["problem"], settings)
                    times.append((time.perf_counter() - t0) * 1e3)
                    cpu.append((time.process_time() - c0) * 1e3)
                warm_rows.append({"preset": preset, "move": label,
                                  "control": "continuous" if rate is None else "1 kHz",
                                  "median_ms": statistics.median(times),
                                  "median_cpu_ms": statistics.median(cpu),
                                  "evaluations": res.evaluations, "status": res.status})
                print(f"warm refine {preset} {label:6s} {warm_rows[-1]['control']:10s}: "
                      f"median of 3 {statistics.median(times):6.1f} ms wall, "
                      f"{statistics.median(cpu):5.1f} ms CPU "
                      f"({res.evaluations} predictions, {res.status})")
    for ctl in ("continuous", "1 kHz"):
        sel = [r for r in warm_rows if r["control"] == ctl]
        summary[ctl]["warm_median_cpu_ms"] = statistics.median(r["median_cpu_ms"] for r in sel)
        summary[ctl]["warm_median_wall_ms"] = statistics.median(r["median_ms"] for r in sel)
        summary[ctl]["warm_max_cpu_ms"] = max(r["median_cpu_ms"] for r in sel)
        print(f"{ctl:10s}: warm design time median {summary[ctl]['warm_median_cpu_ms']:.1f} ms CPU "
              f"({summary[ctl]['warm_median_wall_ms']:.1f} ms wall), "
              f"max {summary[ctl]['warm_max_cpu_ms']:.1f} ms "
              "CPU (target median <= 50)")
    write_json(a.json, {"rows": rows, "summary": summary, "warm": warm_rows,
                        "prediction_dt_s": PLANAR_PREDICT_DT})


if __name__ == "__main__":
    main()
