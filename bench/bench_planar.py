#!/usr/bin/env python3
"""Planar-model benchmark: the generic kernel against the five-bar's, poles and map slices.

One invocation measures (best of N after a warm-up that loads or compiles the kernels):

* the five-bar's unshaped step C (6 s, continuous PD) with the five-bar kernel (pkm_plant.plant)
  and with the generic planar kernel on the same robot written as ``kind: planar`` (ode5 at 4 ms
  and ode3 at 1e-4 s; trace at 1 / dt): steps per second of each and their ratio (the generic
  against the fast path), and their largest difference (round-off);
* per planar preset (3rrr, 3prr, 3rpr), the unshaped 4 s steps of the independent reference
  (tests/data/reference/planar): a search for the fastest fixed-step setting whose largest
  error against the reference trace (rad, m; every 10 ms) stays within 1e-6, with its time
  (the whole ``simulate_step``: IK of start and goal, the integration, a 100 Hz trace) and
  steps per second; and the same step in MuJoCo (tests/planar_mujoco.py, the independent model
  generated from the description: RK4 at 1e-4 s, stiff connect equalities; the bare
  ``mj_step`` loop to the final state, no trace), timed in the same run: the ratio
  MuJoCo / planar (target >= 200);
* poles at a configuration (the compiled reduction, from Python) against the 50 us target, and a
  100 x 100 map slice at a fixed platform angle (IK + poles; and with the singularity measures,
  ``pkm study map``'s slice) against the 1 s target.

    python bench/bench_planar.py [--repeat 5] [--clock wall|cpu] [--json out.json]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time

import numpy as np

from benchutil import ROOT, use_workspace, write_json

use_workspace()

from pkm_msgs_py.planar import five_bar_as_planar  # noqa: E402
from pkm_msgs_py.robot import load_preset  # noqa: E402
from pkm_plant.integrators import IntegratorSettings, make_control  # noqa: E402
from pkm_plant.kinematics import inverse_kinematics  # noqa: E402
from pkm_plant.plant import Plant  # noqa: E402
from pkm_plant.planar_model import PlanarModel  # noqa: E402
from pkm_plant.planar_plant import simulate_step  # noqa: E402
from pkm_shaper.planar_modal import PlanarPoleSolver, modes_grid  # noqa: E402
from bringup_scripts.studies.planar_map import map_slice  # noqa: E402

DATA = ROOT / "tests" / "data" / "reference" / "planar"
SETS = {"RRR_pub": "3rrr", "PRR_pub": "3prr", "RPR_pub": "3rpr"}
MOVE_C = ((0.2, 0.6), (0.5, 1.15))
CANDIDATES = [("ode5", 1e-2), ("ode5", 5e-3), ("rk4", 5e-3), ("ode5", 2.5e-3), ("rk4", 2.5e-3),
              ("ode3", 2e-3), ("ode3", 1e-3)]
TOL = 1e-6


#: "wall" (perf_counter) or "cpu" (process_time: this process's CPU time, less sensitive to a
#: machine shared with other jobs); set by --clock.
CLOCK = {"fn": time.perf_counter}


def best_of(fn, repeat: int) -> float:
    fn()
    clock = CLOCK["fn"]
    times = []
    for _ in range(repeat):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return min(times)


def five_bar_pair(repeat: int) -> list[dict]:
    r = load_preset("paper")
    m = PlanarModel(five_bar_as_planar(r))
    start, goal = MOVE_C
    rows = []
    for method, dt in (("ode5", 4e-3), ("ode3", 1e-4)):
        s = IntegratorSettings(method=method, dt=dt)
        rate = min(1000.0, 1.0 / dt)
        q0 = m.ik(start)
        qg = inverse_kinematics(r, goal, near=q0)
        t_out = np.arange(1, int(round(6.0 * rate)) + 1) / rate
        c = make_control(kp=r.kp, kd=r.kd, tau_max=r.tau_max, ref=(qg[0], qg[2]), pd=True)
        out = {}

        def fast():
            out["fast"] = Plant(r, s, np.concatenate([q0, np.zeros(4)])).advance(6.0, c, t_out)[1]

        def generic():
            out["generic"] = simulate_step(m, start, goal, 6.0, s, trace_rate=rate).x[1:]

        tf, tg = best_of(fast, repeat), best_of(generic, repeat)
        steps = 6.0 / dt
        rows.append({"setting": f"{method} {dt:g} s", "five_bar_s": tf, "planar_s": tg,
                     "five_bar_steps_per_s": steps / tf, "planar_steps_per_s": steps / tg,
                     "generic_over_fast": tg / tf,
                     "max_abs_diff_rad": float(np.abs(out["fast"][:, :4] - out["generic"][:, :4]).max())})
    return rows


def _planar_mujoco():
    """tests/planar_mujoco.py (imported by path; None if MuJoCo is not installed)."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return None
    spec = importlib.util.spec_from_file_location("planar_mujoco", ROOT / "tests" / "planar_mujoco.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def mujoco_step_time(pm, preset: str, mv: dict, repeat: int) -> float:
    """Best time of MuJoCo RK4 1e-4 s over the 4 s step (the bare mj_step loop from rest at
    IK(P0) with the PD about IK(P1)); the model is built once, outside the timing."""
    import mujoco

    desc = pm.load_description(DATA / f"{preset}.yaml")
    model = pm.build_model(desc, timestep=1e-4, integrator="RK4")
    q0 = pm.inverse_kinematics(desc, mv["P0"])
    q1 = pm.inverse_kinematics(desc, mv["P1"], near=q0)
    qpos0 = pm.qpos_from_joints(desc, q0)
    ctrl = np.array([q1[i][c["actuated"]] for i, c in enumerate(desc["chains"])])
    nstep = int(round(4.0 / 1e-4))

    def bare():
        d = mujoco.MjData(model)
        d.qpos[:] = qpos0
        d.ctrl[:] = ctrl
        mujoco.mj_step(model, d, nstep=nstep)

    return best_of(bare, max(1, min(repeat, 3)))


def reference_q(m: PlanarModel, x: np.ndarray, pose: np.ndarray) -> np.ndarray:
    q = x[:, :m.n]
    last = [cc[1] if m.coords[cc[1]].kind == "R" else cc[0] for cc in m.chain_coords]
    return np.column_stack([m.actuated(q), q[:, last], pose])


def presets(repeat: int) -> list[dict]:
    cases = json.loads((DATA / "public_cases.json").read_text())["sets"]
    pm = _planar_mujoco()
    rows = []
    for name, preset in SETS.items():
        m = PlanarModel(load_preset(preset))
        for mv in cases[name]["moves"]:
            tr = np.load(DATA / mv["trace_file"])
            found = None
            for method, dt in CANDIDATES:
                s = IntegratorSettings(method=method, dt=dt)
                res = simulate_step(m, mv["P0"], mv["P1"], 4.0, s, trace_rate=100.0)
                d = reference_q(m, res.x, res.pose) - tr["q"][::10]       # the 1 kHz trace every 10 ms
                d[:, 3:6] = (d[:, 3:6] + np.pi) % (2 * np.pi) - np.pi
                err = float(np.abs(d).max())
                if err <= TOL:
                    t = best_of(lambda: simulate_step(m, mv["P0"], mv["P1"], 4.0, s, trace_rate=100.0),
                                repeat)
                    found = {"set": name, "move": mv["name"], "setting": f"{method} {dt:g} s", "max_err": err,
                             "time_s": t, "steps_per_s": 4.0 / dt / t}
                    if pm is not None:
                        tm = mujoco_step_time(pm, preset, mv, repeat)
                        found.update(mujoco_rk4_s=tm, over_mujoco=tm / t)
                    break
            rows.append(found or {"set": name, "move": mv["name"], "setting": None})
        q = m.ik([0.02, -0.01, 0.05])
        solver = PlanarPoleSolver(m)
        n = 2000
        t_poles = best_of(lambda: [solver(q) for _ in range(n)], max(1, repeat // 2)) / n
        xs = np.linspace(-0.1, 0.1, 100)
        X, Y = np.meshgrid(xs, xs)
        P = np.stack([X, Y, np.full_like(X, np.radians(5.0))], -1)
        t_map = best_of(lambda: modes_grid(m, P), max(1, repeat // 2))
        t_slice = best_of(lambda: map_slice(m, X, Y, np.radians(5.0)), max(1, repeat // 2))
        rows[-1]["poles_us"] = t_poles * 1e6
        rows[-1]["map_100x100_s"] = t_map
        rows[-1]["map_slice_100x100_s"] = t_slice
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed repetitions (best of; default 5)")
    ap.add_argument("--json", metavar="PATH", help="also write the results as JSON ('-' = stdout)")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="time by the wall clock (default) or by this process's CPU time (a loaded machine)")
    a = ap.parse_args()
    CLOCK["fn"] = time.perf_counter if a.clock == "wall" else time.process_time
    print(f"clock: {a.clock}")
    fb = five_bar_pair(a.repeat)
    print("five-bar step C, 6 s: five-bar kernel vs generic planar kernel on the same robot")
    for r in fb:
        print(f"  {r['setting']:>12}: five-bar {r['five_bar_s'] * 1e3:7.1f} ms "
              f"({r['five_bar_steps_per_s']:9.0f} steps/s), planar {r['planar_s'] * 1e3:7.1f} ms "
              f"({r['planar_steps_per_s']:9.0f} steps/s): "
              f"generic / fast = {r['generic_over_fast']:.2f}x, max |dq| {r['max_abs_diff_rad']:.1e} rad")
    pr = presets(a.repeat)
    print(f"planar presets, unshaped 4 s steps: fastest fixed step within {TOL:g} of the reference")
    for r in pr:
        if r["setting"] is None:
            print(f"  {r['set']} {r['move']}: no candidate within {TOL:g}")
            continue
        extra = (f"; poles {r['poles_us']:.1f} us/config (target 50), 100x100 map slice "
                 f"{r['map_100x100_s'] * 1e3:.0f} ms, with the singularity measures (pkm study map's "
                 f"slice) {r['map_slice_100x100_s'] * 1e3:.0f} ms (target 1000)") if "poles_us" in r else ""
        mj = (f"; MuJoCo RK4 1e-4 s {r['mujoco_rk4_s'] * 1e3:.0f} ms: {r['over_mujoco']:.0f}x (target 200)"
              if "over_mujoco" in r else "; MuJoCo not installed")
        print(f"  {r['set']} {r['move']:>5}: {r['setting']} err {r['max_err']:.1e}, "
              f"{r['time_s'] * 1e3:.1f} ms ({r['steps_per_s']:.0f} steps/s){mj}{extra}")
    write_json(a.json, {"clock": a.clock, "five_bar": fb, "presets": pr})


if __name__ == "__main__":
    main()
