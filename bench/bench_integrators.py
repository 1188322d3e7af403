#!/usr/bin/env python3
"""Integrator benchmark: speed and accuracy of the plant's integrators against MuJoCo.

One invocation measures, on the unshaped step C (0.2, 0.6) -> (0.5, 1.15), 6 s, continuous PD
(it swings through two parallel singularities):

* the runner with ode3 at 1e-4 s (the reference setting) and RK4 at 1e-4 s;
* a search for the fastest fixed-step setting whose max angle error is < 1e-6 rad
  (ode5 at 5e-3 ... 2e-3 s, RK4 at 5e-3 ... 1e-3 s, ode3 at 1e-3 ... 2.5e-4 s);
* MuJoCo RK4 at 1e-4 s on the MJCF generated from the same preset
  (tests/mujoco_model.py), recording at 1 kHz like the runner, and its bare
  C stepping loop (no recording) as the fairest MuJoCo figure;

each timed end to end (best of N repetitions after a warm-up that loads or compiles the
numba kernels), with real-time factor, max angle error against a converged reference
(scipy DOP853, rtol 1e-12, atol 1e-14) and speed-up against MuJoCo. Then a batch of 1000
runs of move B with link masses and inertias perturbed by +-10 % (seeded): with the fastest
setting and with the studies' setting (RK4 1 ms, 1 kHz), as a loop of ``runner.run`` and as
``runner.run_batch`` (one compiled call per chunk, metrics in the kernel), in 1 process and on
all CPUs; and a profile of where a run's time goes.

The runner splits every step at the output samples, so a step longer than the trace
interval is impossible: a setting with dt > 1 ms runs with trace_rate = 1/dt and its error is
measured at those samples (the converged reference is sampled at 4 kHz, which contains every
candidate's sample times).

    python bench/bench_integrators.py [--quick] [--json out.json] [--batch 1000]
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import platform
import sys
import time
from pathlib import Path

from dataclasses import replace

import numpy as np

from benchutil import use_workspace, write_json  # noqa: E402

use_workspace()

from bringup_scripts.simulation.runner import Scenario, run, run_batch  # noqa: E402
from pkm_msgs_py.robot import load_preset  # noqa: E402
from pkm_plant.integrators import IntegratorSettings  # noqa: E402
from pkm_plant.plant import PlantFault  # noqa: E402

MOVE_C = ((0.2, 0.6), (0.5, 1.15))
MOVE_B = ((0.6, 1.15), (0.7, 1.15))
DURATION = 6.0
TOL_RAD = 1e-6
REF_RATE = 4000.0          # converged reference sampled at 4 kHz: holds every candidate's samples
CANDIDATES = [("ode5", 5e-3), ("ode5", 4e-3), ("ode5", 2.5e-3), ("ode5", 2e-3),
              ("rk4", 5e-3), ("rk4", 2.5e-3), ("rk4", 2e-3), ("rk4", 1.25e-3), ("rk4", 1e-3),
              ("ode3", 1e-3), ("ode3", 5e-4), ("ode3", 2.5e-4)]
#: The studies' setting (studies.robustness.FAST, studies.workspace.STUDY_SETTINGS).
STUDY = ("rk4", 1e-3)
BASELINES = [("ode3", 1e-4), ("rk4", 1e-4)]


def best_of(fn, reps: int) -> tuple[float, object]:
    """(best wall time, result); best_of.cpu holds the best process CPU time of the same runs."""
    best, best_cpu, out = math.inf, math.inf, None
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    best_of.cpu = best_cpu
    return best, out


def scenario(move, method: str, dt: float, trace_rate: float | None = None) -> Scenario:
    tr = trace_rate if trace_rate is not None else min(1000.0, 1.0 / dt)
    return Scenario(move[0], move[1], duration=DURATION, control_rate=None,
                    integrator=IntegratorSettings(method=method, dt=dt), trace_rate=tr)


def angle_error(q, t, ref) -> float:
    """max |q - q_ref| over the samples of q (ref sampled at REF_RATE)."""
    idx = np.rint(t * REF_RATE).astype(int)
    if not np.allclose(ref.t[idx], t, atol=1e-9):
        raise RuntimeError("sample times do not line up with the reference")
    return float(np.abs(q - ref.q[idx]).max())


def _loadavg() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def machine() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        cpu = platform.processor() or "unknown"
    import numba
    info = {"nproc": os.cpu_count(), "cpu": cpu, "python": platform.python_version(),
            "numpy": np.__version__, "numba": numba.__version__, "loadavg_start": _loadavg()}
    try:
        import mujoco
        info["mujoco"] = mujoco.__version__
    except ImportError:
        info["mujoco"] = None
    return info


# ----------------------------------------------------------------------------- batch
def _perturbed(robot, n: int, seed: int):
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.9, 1.1, size=(n, 4))
    return [robot.replace(m1=robot.m1 * a, m2=robot.m2 * b, J1=robot.J1 * c, J2=robot.J2 * d)
            for a, b, c, d in f]


def _batch_scenario(method: str, dt: float) -> Scenario:
    # the robustness study's workload: it reads states and energy, never the multipliers
    sc = scenario(MOVE_B, method, dt)
    return replace(sc, integrator=replace(sc.integrator, record_constraint_forces=False))


def _batch_chunk(args):
    robots, method, dt, api = args
    sc = _batch_scenario(method, dt)
    if api == "run_batch":
        return run_batch(robots, sc)["final_x"][:, :4]
    out = np.empty((len(robots), 4))
    for i, r in enumerate(robots):
        out[i] = run(r, sc).q[-1]
    return out


def batch(robot, n: int, method: str, dt: float, seed: int, workers: int, api: str = "run") -> tuple:
    """(wall s, CPU s of this process, final q (n, 4)) of n perturbed runs of B."""
    robots = _perturbed(robot, n, seed)
    t0 = time.perf_counter()
    c0 = time.process_time()
    if workers <= 1:
        q_end = _batch_chunk((robots, method, dt, api))
    else:
        chunks = [robots[k::workers] for k in range(workers)]
        with mp.get_context("fork").Pool(workers) as pool:
            parts = pool.map(_batch_chunk, [(c, method, dt, api) for c in chunks])
        q_end = np.empty((n, 4))
        for k, part in enumerate(parts):
            q_end[k::workers] = part
    return time.perf_counter() - t0, time.process_time() - c0, q_end


def _kernel_call(robot, move, method: str, dt: float, trace_rate: float, **kw):
    """A closure making the one integrate_kernel call that run() makes for the unshaped step of
    ``move`` (a single reference segment): the same inputs, called directly."""
    from pkm_plant import integrators as itg
    from pkm_plant.kinematics import inverse_kinematics
    from pkm_plant.plant import Plant

    x0 = Plant.rest_state(robot, move[0])
    goal = inverse_kinematics(robot, move[1], near=x0[:4])
    c = itg.make_control(kp=robot.kp, kd=robot.kd, tau_max=robot.tau_max, pd=True, ref=goal[[0, 2]])
    s = IntegratorSettings(method=method, dt=dt, **kw).vector()
    stops = np.arange(1, int(round(DURATION * trace_rate)) + 1) / trace_rate
    flags = np.ones(len(stops), dtype=np.bool_)
    p = robot.params_array()

    def call():
        out_x, out_aux = np.empty((len(stops), 8)), np.empty((len(stops), itg.N_AUX))
        itg.integrate_kernel(x0.copy(), 0.0, stops, flags, dt, itg.METHODS[method], p, c, s, out_x, out_aux,
                             np.zeros((itg.MAX_EVENTS, 3)), np.zeros(4))
    return call


def profile_runs(robot, method: str, dt: float, reps: int = 21) -> dict:
    """Where one run of C goes (diagnostic), in process CPU time, best of ``reps`` taken in turns
    (so that every variant sees the same machine): the whole run, its kernel call, and the
    kernel's parts from variants (no per-step projection; output every 100 ms, not every 1 ms)."""
    sc = Scenario(MOVE_C[0], MOVE_C[1], duration=DURATION,
                  integrator=IntegratorSettings(method=method, dt=dt))
    variants = {"run": lambda: run(robot, sc),
                "kernel": _kernel_call(robot, MOVE_C, method, dt, 1000.0),
                "noproj": _kernel_call(robot, MOVE_C, method, dt, 1000.0, projection_iterations=0),
                "sparse": _kernel_call(robot, MOVE_C, method, dt, 10.0),
                "bare": _kernel_call(robot, MOVE_C, method, dt, 10.0, projection_iterations=0)}
    best = dict.fromkeys(variants, math.inf)
    for _ in range(reps):
        for name, fn in variants.items():
            c0 = time.process_time()
            fn()
            best[name] = min(best[name], 1e3 * (time.process_time() - c0))
    from pkm_plant.integrators import FIXED_STEP, METHODS
    evals = round(DURATION / dt) * FIXED_STEP[METHODS[method]][0]
    k = best["kernel"]
    return {"reps": reps, "setting": f"{method} {dt:g} s", "run_ms": best["run"], "kernel_ms": k,
            "python_ms": best["run"] - k, "projection_ms": k - best["noproj"],
            "records_ms": k - best["sparse"],
            "stages_ms": best["noproj"] + best["sparse"] - k, "evaluations": evals,
            "us_per_evaluation": 1e3 * best["bare"] / evals}


# ----------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 repetitions instead of 5, batch of 200")
    ap.add_argument("--json", metavar="PATH", help="also write the results as JSON ('-' = stdout)")
    ap.add_argument("--batch", type=int, default=None, help="runs in the perturbed batch (default 1000)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="processes for the parallel batch (default: all CPUs; 1 skips it)")
    ap.add_argument("--seed", type=int, default=20240601, help="RNG seed of the batch perturbations")
    args = ap.parse_args(argv)
    reps = 3 if args.quick else 5
    n_batch = args.batch if args.batch is not None else (200 if args.quick else 1000)
    robot = load_preset("paper")
    info = machine()
    if info["loadavg_start"] and info["loadavg_start"] > 0.5:
        print(f"warning: load average {info['loadavg_start']} before the start: timings will be noisy",
              file=sys.stderr)

    # warm-up: load/compile every numba kernel (both methods, projection on and off)
    for method in ("ode3", "rk4"):
        run(robot, scenario(MOVE_C, method, 1e-3))
    run(robot, Scenario(MOVE_B[0], MOVE_B[1], duration=0.1,
                        integrator=IntegratorSettings("rk4", 1e-3, projection_iterations=0)))
    run_batch([robot, robot], _batch_scenario("rk4", 1e-3))

    t0 = time.perf_counter()
    ref = run(robot, Scenario(MOVE_C[0], MOVE_C[1], duration=DURATION,
                              integrator=IntegratorSettings(method="adaptive", rtol=1e-12, atol=1e-14),
                              trace_rate=REF_RATE))
    ref_wall = time.perf_counter() - t0
    print(f"converged reference (DOP853 rtol 1e-12 atol 1e-14): {ref_wall:.2f} s", file=sys.stderr)

    rows = []

    def add(label, method, dt, wall, q, t, trace_rate, kind="runner"):
        err = angle_error(q, t, ref) if q is not None else None
        rows.append({"setting": label, "kind": kind, "method": method, "dt": dt,
                     "trace_rate": trace_rate, "steps": int(round(DURATION / dt)), "wall_s": wall,
                     "cpu_s": best_of.cpu, "rtf": DURATION / wall, "max_err_rad": err})
        return rows[-1]

    for method, dt in BASELINES:
        sc = scenario(MOVE_C, method, dt)
        wall, res = best_of(lambda: run(robot, sc), reps)
        add(f"runner {method} {dt:g} s", method, dt, wall, res.q, res.t, sc.trace_rate)

    candidates = []
    for method, dt in CANDIDATES:
        sc = scenario(MOVE_C, method, dt)
        try:
            wall, res = best_of(lambda: run(robot, sc), reps)
        except PlantFault as e:
            print(f"{method} {dt:g}: {e}", file=sys.stderr)
            continue
        candidates.append(add(f"runner {method} {dt:g} s", method, dt, wall, res.q, res.t, sc.trace_rate,
                              kind="candidate"))
    ok = [c for c in candidates if c["max_err_rad"] < TOL_RAD]
    fastest = min(ok, key=lambda c: c["wall_s"]) if ok else None
    if fastest:
        fastest["kind"] = "fastest"

    mj = mj_c = None
    try:
        import mujoco

        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        import mujoco_model as mm
        model = mm.build_model(robot, timestep=1e-4, integrator="RK4")
        mm.simulate(robot, *MOVE_C, DURATION, model=model)                       # warm-up
        wall, mres = best_of(lambda: mm.simulate(robot, *MOVE_C, DURATION, model=model), reps)
        mj = add("MuJoCo RK4 1e-4 s (1 kHz trace)", "mujoco-rk4", 1e-4, wall, mres.q, mres.t,
                 1000.0, kind="mujoco")

        def bare():
            d = mujoco.MjData(model)
            d.qpos[:] = mm.qpos_from_q(mres.q_start)
            d.ctrl[:] = mres.q_goal[[0, 2]]
            mujoco.mj_step(model, d, nstep=int(round(DURATION / 1e-4)))
            return mm.q_from_qpos(d.qpos)

        wall_c, q_end = best_of(bare, reps)
        mj_c = add("MuJoCo RK4 1e-4 s (bare mj_step loop, final state)", "mujoco-rk4", 1e-4, wall_c,
                   q_end[None], np.array([DURATION]), 0.0, kind="mujoco")
    except ImportError:
        print("mujoco not installed: MuJoCo rows skipped", file=sys.stderr)

    mj_best = min((r for r in (mj, mj_c) if r), key=lambda r: r["wall_s"], default=None)
    mj_best_cpu = min((r for r in (mj, mj_c) if r), key=lambda r: r["cpu_s"], default=None)
    for r in rows:
        r["speedup_vs_mujoco"] = (mj_best["wall_s"] / r["wall_s"]) if mj_best else None
        r["speedup_cpu_vs_mujoco"] = (mj_best_cpu["cpu_s"] / r["cpu_s"]) if mj_best_cpu else None

    # ------------------------------------------------------------------ batch
    bres = {}
    if fastest and n_batch > 0:
        settings = [(fastest["method"], fastest["dt"]), STUDY]
        bres = {"runs": n_batch, "workers": args.workers, "cases": []}
        for m, dt in settings:
            q_ref = None
            for api in ("run", "run_batch"):
                for workers in ((1, args.workers) if args.workers > 1 else (1,)):
                    if api == "run" and workers > 1:
                        continue
                    wall, cpu, q = batch(robot, n_batch, m, dt, args.seed, workers, api)
                    if q_ref is None:
                        q_ref = q
                    elif not np.array_equal(q, q_ref):
                        raise RuntimeError(f"{api} on {workers} processes differs from the run loop")
                    bres["cases"].append({"setting": f"{m} {dt:g} s", "trace_rate": min(1000.0, 1.0 / dt),
                                          "api": api, "workers": workers, "wall_s": wall,
                                          "cpu_s": cpu if workers == 1 else None,
                                          "per_run_ms": 1e3 * wall / n_batch})
            bres.setdefault("spread_theta_rad", float(np.ptp(q_ref[:, [0, 2]], axis=0).max()))
        bres["profile"] = profile_runs(robot, *STUDY)

    # ------------------------------------------------------------------ report
    info["loadavg_end"] = _loadavg()
    print()
    print(f"Machine: {info['nproc']} CPU(s), {info['cpu']}; Python {info['python']}, numpy {info['numpy']}, "
          f"numba {info['numba']}, mujoco {info['mujoco']}; 1-min load average {info['loadavg_start']} at "
          f"start, {info['loadavg_end']} at end.")
    print(f"Unshaped step C {MOVE_C[0]} -> {MOVE_C[1]}, {DURATION:g} s simulated, continuous PD; "
          f"wall time best of {reps} after warm-up.")
    print()
    print("| setting | steps | trace | wall time | CPU time | real-time factor | max angle error "
          "| < 1e-6 rad | speed-up vs MuJoCo (wall / CPU) |")
    print("|---|---:|---:|---:|---:|---:|---:|:---:|---:|")
    for r in rows:
        name = r["setting"] + (" **(fastest < 1e-6)**" if r["kind"] == "fastest" else "")
        err = r["max_err_rad"]
        tr = f"{r['trace_rate']:g} Hz" if r["trace_rate"] else "end only"
        sp = (f"{r['speedup_vs_mujoco']:.1f}x / {r['speedup_cpu_vs_mujoco']:.1f}x" if r["speedup_vs_mujoco"]
              else "-")
        print(f"| {name} | {r['steps']} | {tr} | {1e3 * r['wall_s']:.2f} ms | {1e3 * r['cpu_s']:.2f} ms | "
              f"{r['rtf']:.0f}x | {err:.2e} rad | {'yes' if err < TOL_RAD else 'no'} | {sp} |")
    print()
    targets = []
    if fastest and mj_best:
        sp = mj_best["wall_s"] / fastest["wall_s"]
        sc_ = mj_best_cpu["cpu_s"] / fastest["cpu_s"]
        status = ("NOT met" if sp < 300 else "met, stretch met" if sp >= 400 else "met, stretch not met")
        targets.append((f"fastest < 1e-6 rad ({fastest['setting']}) vs MuJoCo RK4 1e-4 s (faster figure), "
                        "wall time", f"{sp:.0f}x (CPU time: {sc_:.0f}x)", ">= 300x (stretch 400x)", status))
    base = rows[0]
    targets.append(("ode3 1e-4 s real-time factor", f"{base['rtf']:.0f}x", ">= 10x",
                    "met" if base["rtf"] >= 10 else "NOT met"))
    if bres:
        limit = 2.0 * bres["runs"] / 1000
        wanted = "< 2 s" if bres["runs"] == 1000 else f"< {limit:g} s (pro rata)"
        for c in bres["cases"]:
            if c["api"] == "run_batch":
                procs = f"{c['workers']} process{'es' if c['workers'] > 1 else ''}"
                targets.append((f"Monte Carlo {bres['runs']} x B ({c['setting']}, run_batch), {procs}",
                                f"{c['wall_s']:.2f} s", wanted, "met" if c["wall_s"] < limit else "NOT met"))
    print("| target | measured | wanted | status |")
    print("|---|---:|---:|---|")
    for t in targets:
        print("| " + " | ".join(t) + " |")
    if bres:
        pf = bres["profile"]
        print()
        print(f"Monte Carlo: {bres['runs']} runs of B, m1, m2, J1, J2 each x U(0.9, 1.1) (seed {args.seed}); "
              f"every variant gives the same final states bit for bit; spread of the final theta over the "
              f"batch {bres['spread_theta_rad']:.2e} rad.")
        print()
        print("| setting | trace | API | processes | wall time | CPU time (1 process) | per run |")
        print("|---|---:|---|---:|---:|---:|---:|")
        for c in bres["cases"]:
            cpu = f"{c['cpu_s']:.2f} s" if c["cpu_s"] is not None else "-"
            print(f"| {c['setting']} | {c['trace_rate']:g} Hz | `{c['api']}` | {c['workers']} | "
                  f"{c['wall_s']:.2f} s | {cpu} | {c['per_run_ms']:.2f} ms |")
        print()
        print(f"Where one run's time goes (C, {pf['setting']}, 1 kHz trace; process CPU time, best of "
              f"{pf['reps']}):")
        print()
        print("| part | ms/run | how measured |")
        print("|---|---:|---|")
        print(f"| whole `run()` | {pf['run_ms']:.2f} | |")
        print(f"| runner Python outside the kernel (Plant, IK, reference, output series) | "
              f"{pf['python_ms']:.2f} | run - kernel |")
        print(f"| compiled kernel (`integrate_kernel`, the run's one call) | {pf['kernel_ms']:.2f} | "
              "called directly with the run's inputs |")
        print(f"| - projection onto C = 0, B qd = 0 after each step | {pf['projection_ms']:.2f} | "
              f"kernel - kernel(projection_iterations=0) |")
        print(f"| - 6000 output records (torques, lambda, E, energy) | {pf['records_ms']:.2f} | "
              f"kernel - kernel(trace 10 Hz) |")
        print(f"| - RK stages, PD, singularity checks | {pf['stages_ms']:.2f} | the rest |")
        print(f"| per right-hand-side evaluation (with the step's bookkeeping) | "
              f"{1e3 * pf['us_per_evaluation']:.0f} ns | kernel(trace 10 Hz, no projection) / "
              f"{pf['evaluations']} evaluations |")
    doc = {"machine": info, "reps": reps,
           "move": {"start": MOVE_C[0], "goal": MOVE_C[1], "duration": DURATION},
           "reference_wall_s": ref_wall, "rows": rows,
           "fastest": fastest["setting"] if fastest else None, "batch": bres,
           "targets": [dict(zip(("target", "measured", "wanted", "status"), t)) for t in targets]}
    write_json(args.json, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
