"""Benchmarks of modal analysis and shaping (issue: shaping), each against a baseline run in
the same invocation. Prints a Markdown table (docs/performance.md quotes it).

    .venv/bin/python bench/bench_shaping.py [--quick] [--skip-studies]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time

import numpy as np

from bringup_scripts.runner import Scenario, run
from pkm_msgs_py.robot import load_preset
from pkm_plant.integrators import IntegratorSettings
from pkm_plant.kinematics import inverse_kinematics
from pkm_shaper.modal import PoleSolver, modes_many, poles_descriptor
from pkm_shaper.planning import ShapedReference, ShaperConfig


def best_of(fn, reps):
    best = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--skip-studies", action="store_true", help="skip the study table / robustness timings")
    a = ap.parse_args()
    reps = 3 if a.quick else 7
    robot = load_preset()
    rows = []

    # 1. poles of one configuration: compiled null-space reduction vs the descriptor pencil (scipy QZ)
    q = inverse_kinematics(robot, (0.65, 1.15))
    solver = PoleSolver(robot)
    solver(q)
    n = 20000
    t_fast = best_of(lambda: [solver(q) for _ in range(n)], reps) / n
    t_base = best_of(lambda: [poles_descriptor(robot, q) for _ in range(500)], reps) / 500
    rows.append(
        (
            "poles, one configuration",
            f"{t_fast * 1e6:.1f} µs",
            f"descriptor pencil {t_base * 1e6:.0f} µs",
            f"{t_base / t_fast:.0f}x",
            "< 20 µs",
            t_fast < 20e-6,
        )
    )

    # 2. 200 x 200 workspace map: vectorised vs a per-point loop of the fast solver
    xs, ys = np.meshgrid(np.linspace(-0.5, 1.5, 200), np.linspace(-0.4, 1.9, 200))
    pts = np.stack([xs, ys], -1)
    modes_many(robot, pts[:2, :2])
    t_map = best_of(lambda: modes_many(robot, pts), reps)
    sub = pts.reshape(-1, 2)[::40]

    def loop():
        for p in sub:
            try:
                solver(inverse_kinematics(robot, p))
            except ValueError:
                pass

    t_loop = best_of(loop, max(1, reps // 2)) * 40
    rows.append(
        (
            "workspace map 200 x 200",
            f"{t_map:.3f} s",
            f"per-point loop {t_loop:.2f} s",
            f"{t_loop / t_map:.1f}x",
            "< 0.5 s",
            t_map < 0.5,
        )
    )

    # 3. scheduled shaper, per sample at 1 kHz, fed the measured states of a run of C
    a0, b0 = (0.2, 0.6), (0.5, 1.15)
    r = run(robot, Scenario(a0, b0, 3.0, integrator=IntegratorSettings(method="rk4", dt=1e-3)))
    xs_run = np.hstack([r.q, r.qd])

    def sampled(design):
        ref = ShapedReference(robot, ShaperConfig("zv", "all", design), r.q_start)
        ref.queue_goal(0.0, b0)
        worst = 0.0
        t0 = time.perf_counter()
        for k in range(len(r.t)):
            s0 = time.perf_counter()
            ref.sample(r.t[k], xs_run[k])
            worst = max(worst, time.perf_counter() - s0)
        return (time.perf_counter() - t0) / len(r.t), worst

    sampled("scheduled")
    mean_s, worst_s = min((sampled("scheduled") for _ in range(reps)), key=lambda v: v[0])
    mean_m, _ = min((sampled("mean") for _ in range(reps)), key=lambda v: v[0])
    rows.append(
        (
            "scheduled ZV per sample (1 kHz)",
            f"{mean_s * 1e6:.1f} µs mean, {worst_s * 1e6:.0f} µs max",
            f"mean ZV {mean_m * 1e6:.1f} µs",
            f"{100 * mean_s / 1e-3:.2f} % of the period",
            "< 2 % of 1 ms",
            mean_s < 2e-5,
        )
    )

    if not a.skip_studies:
        from bringup_scripts.analysis.table import run_table

        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            doc = run_table(robot, d, plots=False, quiet=True)
            t_table = time.perf_counter() - t0
        one = best_of(
            lambda: run(robot, Scenario(a0, b0, 6.0, integrator=IntegratorSettings(method="rk4", dt=1e-3))),
            reps,
        )
        rows.append(
            (
                f"pkm study table ({doc['runs']} runs, 2 workers)",
                f"{t_table:.1f} s",
                f"one run {one * 1e3:.1f} ms",
                f"{doc['runs'] * one / t_table:.1f}x serial",
                "< 30 s",
                t_table < 30,
            )
        )
        try:
            from bringup_scripts.analysis.robustness import run_robustness
        except ImportError:
            run_robustness = None
        if run_robustness is not None:
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                run_robustness(robot, d, n_runs=1000, seed=0)
                t_rob = time.perf_counter() - t0
            rows.append(
                (
                    "pkm study robustness (1000 Monte Carlo)",
                    f"{t_rob:.1f} s",
                    f"one run {one * 1e3:.1f} ms",
                    "",
                    "< 60 s",
                    t_rob < 60,
                )
            )

    cpu = (
        next(
            (ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), "?"
        )
        if os.path.exists("/proc/cpuinfo")
        else platform.processor()
    )
    print(f"machine: {os.cpu_count()} cores, {cpu}, Python {sys.version.split()[0]}\n")
    print("| what | measured | baseline (same run) | ratio | target | met |\n|---|---|---|---|---|---|")
    for what, got, base, ratio, target, ok in rows:
        print(f"| {what} | {got} | {base} | {ratio} | {target} | {'yes' if ok else 'NO'} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
