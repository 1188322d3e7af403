#!/usr/bin/env python3
"""Plant effects benchmark: what joint friction and joint sensors cost, and how accurately the
fixed-step integrators follow the smoothed Coulomb friction.

One invocation measures (best of N after a warm-up that loads the compiled kernels):

* the unshaped step C (0.2, 0.6) -> (0.5, 1.15), 6 s, continuous PD, ode3 at 1e-4 s, on the
  preset (no friction) and with viscous + Coulomb friction on all four joints: wall time and
  the ratio friction / none;
* move B at 1 kHz sampled PD, 6 s, without and with the joint sensors (noise 2e-5 rad,
  2 pi / 2^18 quantisation): wall time and ratio;
* move B, 3 s, continuous PD, f_v = f_c = 0.05 on every joint: max |dq| of ode3 at 1e-4 s and
  rk4 at 1e-3 s against DOP853 (rtol 1e-11, atol 1e-12), for friction_velocity_eps 1e-3
  (the default) and 1e-4 rad/s (docs/plant-effects.md quotes the table).

    python bench/bench_plant_effects.py [--quick] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from benchutil import use_workspace  # noqa: E402

use_workspace()

from bringup_scripts.simulation.runner import Scenario, run  # noqa: E402
from pkm_msgs_py.robot import load_preset  # noqa: E402
from pkm_plant import integrators as itg  # noqa: E402
from pkm_plant.kinematics import inverse_kinematics  # noqa: E402
from pkm_plant.plant import Plant  # noqa: E402
from pkm_plant.sensor import SensorSettings  # noqa: E402

MOVE_B = ((0.6, 1.15), (0.7, 1.15))
MOVE_C = ((0.2, 0.6), (0.5, 1.15))
FRICTION = dict(friction_viscous=(0.02, 0.01, 0.02, 0.01), friction_coulomb=(0.01, 0.01, 0.01, 0.01))
SENSOR = SensorSettings(position_noise_std=2e-5, encoder_resolution=2 * np.pi / 2**18, seed=1)


def best_of(n, fn):
    fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def accuracy(eps: float) -> dict:
    robot = load_preset("paper").replace(friction_viscous=(0.05,) * 4, friction_coulomb=(0.05,) * 4,
                                         friction_velocity_eps=eps)
    q0 = inverse_kinematics(robot, MOVE_B[0])
    qg = inverse_kinematics(robot, MOVE_B[1], near=q0)
    c = itg.make_control(kp=robot.kp, kd=robot.kd, tau_max=robot.tau_max, ref=(qg[0], qg[2]), pd=True)
    rec = np.arange(1, 3001) * 1e-3
    out = {}
    for name, s in (("ode3_1e-4", itg.IntegratorSettings(method="ode3", dt=1e-4)),
                    ("rk4_1e-3", itg.IntegratorSettings(method="rk4", dt=1e-3)),
                    ("dop853", itg.IntegratorSettings(method="adaptive", rtol=1e-11, atol=1e-12))):
        out[name] = Plant(robot, s, x0=Plant.rest_state(robot, MOVE_B[0])).advance(3.0, c, rec)[1][:, :4]
    ref = out.pop("dop853")
    return {k: float(np.abs(v - ref).max()) for k, v in out.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    a = ap.parse_args(argv)
    n = 3 if a.quick else 10
    preset = load_preset("paper")
    rough = preset.replace(**FRICTION)
    sc_c = Scenario(*MOVE_C, 6.0)
    sc_b = Scenario(*MOVE_B, 6.0, control_rate=1000.0)
    doc = {
        "friction_off_s": best_of(n, lambda: run(preset, sc_c)),
        "friction_on_s": best_of(n, lambda: run(rough, sc_c)),
        "sensor_off_s": best_of(n, lambda: run(preset, sc_b)),
        "sensor_on_s": best_of(n, lambda: run(preset, sc_b, sensor=SENSOR)),
        "accuracy_rad": {f"{eps:g}": accuracy(eps) for eps in (1e-3, 1e-4)},
    }
    print(f"step C, 6 s, continuous PD, ode3 1e-4 s: no friction {doc['friction_off_s'] * 1e3:.1f} ms, "
          f"friction on {doc['friction_on_s'] * 1e3:.1f} ms "
          f"(ratio {doc['friction_on_s'] / doc['friction_off_s']:.2f})")
    print(f"move B, 6 s, 1 kHz sampled PD: no sensors {doc['sensor_off_s'] * 1e3:.1f} ms, sensors on "
          f"{doc['sensor_on_s'] * 1e3:.1f} ms (ratio {doc['sensor_on_s'] / doc['sensor_off_s']:.2f})")
    print("smoothed Coulomb, move B 3 s, fv = fc = 0.05 on every joint, max |dq| against DOP853:")
    for eps, acc in doc["accuracy_rad"].items():
        print(f"  eps {eps} rad/s: ode3 1e-4 s {acc['ode3_1e-4']:.2e} rad, "
              f"rk4 1e-3 s {acc['rk4_1e-3']:.2e} rad")
    if a.json:
        Path(a.json).write_text(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
