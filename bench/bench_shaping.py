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

from bringup_scripts.simulation.runner import Scenario, run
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
    ap.add_argument("--model-based-only", action="store_true", help="only the model-based design's rows")
    a = ap.parse_args()
    reps = 3 if a.quick else 7
    robot = load_preset()
    rows = []
    model_based(robot, rows, reps)
    if a.model_based_only:
        return report(rows)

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
        from bringup_scripts.studies.table import run_table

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
            from bringup_scripts.studies.robustness import run_robustness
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

    return report(rows)


def model_based(robot, rows, reps) -> None:
    """Design time per goal of the refined design beside the linear (mean) design, on A, B, C,
    from rest and mid-move, continuous and at 1 kHz; the PRE reached at each budget."""
    from bringup_scripts.simulation.trajectories import TRAJECTORIES
    from pkm_shaper.model_based import RefineSettings

    def design_ms(design, start, goal, rate, x=None, settings=None):
        q0 = inverse_kinematics(robot, start)
        ref = ShapedReference(robot, ShaperConfig("zv", "all", design), q0, control_rate=rate,
                              refine_settings=settings)
        t0 = time.perf_counter()
        ref.add_goal(0.0, goal, x if x is not None else np.concatenate([q0, np.zeros(4)]))
        ref.command()                                              # the design finished
        return (time.perf_counter() - t0) * 1e3, ref

    design_ms("refined", *TRAJECTORIES["C"], 1000.0)              # compiled kernels loaded
    times, lin = [], []
    for name, (start, goal) in TRAJECTORIES.items():
        for rate in (None, 1000.0):
            ts = [design_ms("refined", start, goal, rate)[0] for _ in range(reps)]
            times += ts
            lin += [design_ms("mean", start, goal, rate)[0] for _ in range(reps)]
            _, ref = design_ms("refined", start, goal, rate)
            d = ref.designs[-1]
            rows.append((f"refined design of {name}, {'continuous' if rate is None else '1 kHz'}",
                         f"{np.median(ts):.1f} ms median, {max(ts):.1f} max, {d['evaluations']} predictions, "
                         f"PRE {d['pre_pct']:.3g} % predicted",
                         f"mean ZV {np.median(lin[-reps:]):.2f} ms",
                         f"{np.median(ts) / np.median(lin[-reps:]):.0f}x",
                         "<= 30 ms median", np.median(ts) <= 30))
    rows.append(("refined design, A, B, C, both timings",
                 f"{np.median(times):.1f} ms median, {max(times):.1f} ms worst",
                 f"mean ZV {np.median(lin):.2f} ms", "", "<= 30 / <= 100 ms (stretch 10)",
                 np.median(times) <= 30 and max(times) <= 100))
    # mid-move: a goal 0.3 s into B, designed from the state the runner measured then
    start, goal = TRAJECTORIES["B"]
    r = run(robot, Scenario(start, goal, 0.3, control_rate=1000.0))
    x_mid = np.concatenate([r.q[-1], r.qd[-1]])
    ts = [design_ms("refined", start, (0.62, 1.0), 1000.0, x=x_mid)[0] for _ in range(reps)]
    rows.append(("refined design, goal mid-move (B + 0.3 s)", f"{np.median(ts):.1f} ms median",
                 "", "", "", True))
    # the PRE reached at each budget (predicted, move C at 1 kHz)
    out = []
    for n in (1, 5, 10, 20, 40, 60, 120):
        ms, ref = design_ms("refined", *TRAJECTORIES["C"], 1000.0, settings=RefineSettings(max_evaluations=n))
        d = ref.designs[-1]
        out.append(f"{n}: {d['pre_pct']:.3g} % ({ms:.0f} ms)")
    rows.append(("PRE predicted at each budget (C, 1 kHz): evaluations: PRE", "; ".join(out),
                 "", "", "", True))


def report(rows) -> int:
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
