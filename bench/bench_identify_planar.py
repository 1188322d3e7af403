#!/usr/bin/env python3
"""Planar identification benchmark: 60 s of a 3-RRR at 1 kHz identified, against the five-bar's
identification of 60 s in the same run.

* 3-RRR: the preset as the model, the robot planar_identify.perturbed(3rrr, 1) (masses,
  inertias, mass centres x U(0.8, 1.2), viscous and Coulomb friction U(0, 0.03) per joint),
  24 unshaped steps of 2.4 s (planar_identify.excitation_plan: every pose and move with both
  singularity measures above 0.2), PD sampled at 1 kHz, joints read with noise 2e-5 and
  quantisation 2 pi / 2^18; the identification (numerical base set, filtered derivatives, least
  squares, tuned description) from the series in memory, and from its trace CSV (read + identify).
* Five-bar: calibration.random_robot(paper, 1), its 24-move plan of 2.5 s, the sensor model;
  identification.identify of the series (least squares + the decay fits).

Best of ``--repeat`` (wall and CPU); the ratio planar / five-bar of the wall times; the tuned
3-RRR's poles against the true robot's at 6 spread poses.

    python bench/bench_identify_planar.py [--repeat 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from benchutil import use_workspace, write_json

TARGET_S = 3.0          # 60 s of a 3-RRR at 1 kHz identified in under 3 s


def _timed(fn, repeat: int):
    best_w = best_c = float("inf")
    out = None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best_w = min(best_w, time.perf_counter() - w0)
        best_c = min(best_c, time.process_time() - c0)
    return out, best_w, best_c


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    use_workspace()

    from bringup_scripts.identification import calibration as cal
    from bringup_scripts.identification import identify as idn
    from bringup_scripts.identification import planar_identify as pid
    from pkm_msgs_py.robot import load_preset
    from pkm_plant.sensor import SensorSettings

    load0 = os.getloadavg()[0]
    # the 3-RRR
    nominal = load_preset("3rrr")
    true = pid.perturbed(nominal, 1)
    plan = pid.excitation_plan(nominal, moves=24, decay_s=2.4)
    w0 = time.perf_counter()
    series, run = pid.run_excitation(plan, true, nominal, control_rate=1000.0)
    sim_s = time.perf_counter() - w0
    pid.identify_planar([series], nominal)                                  # warm (imports)
    ident, p_w, p_c = _timed(lambda: pid.identify_planar([series], nominal), args.repeat)
    with tempfile.TemporaryDirectory() as tmp:
        trace = pid.write_series_csv(series, nominal, Path(tmp) / "excitation.csv")
        _, pt_w, pt_c = _timed(lambda: pid.identify_planar([pid.series_from_trace(trace, nominal)], nominal),
                               args.repeat)
    poses = pid.spread_poses(nominal, 6)
    err = pid.pole_errors(ident.tuned, true, poses)
    err0 = pid.pole_errors(nominal, true, poses)
    # the five-bar
    paper = load_preset("paper")
    ftrue = cal.random_robot(paper, 1)
    sensor = SensorSettings(position_noise_std=2e-5, encoder_resolution=2 * np.pi / 2**18, seed=1)
    fplan = cal.excitation_plan(paper, moves=24, decay_s=2.5)
    fseries = cal.run_offline(fplan, ftrue, sensor=sensor)
    idn.identify([fseries], paper)
    _, f_w, f_c = _timed(lambda: idn.identify([fseries], paper), args.repeat)
    load1 = os.getloadavg()[0]

    cpu = "unknown"
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    p_s = float(series.t[-1] - series.t[0])
    f_s = float(fseries.t[-1] - fseries.t[0])
    print(f"Machine: {os.cpu_count()} CPU(s), {cpu}; Python {platform.python_version()}, "
          f"numpy {np.__version__}; 1-min load average {load0:.2f} at start, {load1:.2f} at end. "
          f"Best of {args.repeat}.\n")
    print("| robot | recorded | samples | parameters -> combinations | identify (wall) | CPU "
          "| per recorded s |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    print(f"| 3-RRR (planar_identify) | {p_s:.1f} s | {len(series.t)} | {len(ident.base.names)} -> "
          f"{ident.base.rank} | {p_w:.3f} s | {p_c:.3f} s | {1e3 * p_w / p_s:.1f} ms |")
    print(f"| 3-RRR from its trace CSV (read + identify) | {p_s:.1f} s | {len(series.t)} | | {pt_w:.3f} s "
          f"| {pt_c:.3f} s | {1e3 * pt_w / p_s:.1f} ms |")
    print(f"| five-bar (identification.identify) | {f_s:.1f} s | {len(fseries.t)} | 12 (hand-derived) "
          f"| {f_w:.3f} s | {f_c:.3f} s | {1e3 * f_w / f_s:.1f} ms |")
    status = "met" if p_w < TARGET_S else "missed"
    print(f"\nratio 3-RRR / five-bar (wall): {p_w / f_w:.2f}x (CPU {p_c / f_c:.2f}x); the 3-RRR's "
          f"excitation run itself {sim_s:.1f} s wall ({p_s:.0f} s simulated; smallest type-2 ratio along it "
          f"{run.min_type2_ratio:.3f}).")
    print(f"tuned 3-RRR poles at {len(poses)} poses against the true robot's: f within "
          f"{100 * err['max_df']:.3g} %, zeta within {100 * err['max_dzeta']:.3g} % (nominal model: "
          f"{100 * err0['max_df']:.3g} %, {100 * err0['max_dzeta']:.3g} %).")
    print(f"\n| target | measured | wanted | status |\n|---|---:|---:|---|\n| 60 s of a 3-RRR at 1 kHz "
          f"identified (wall) | {p_w:.2f} s | < {TARGET_S:g} s | {status} |")
    write_json(args.json, {"planar": {"recorded_s": p_s, "samples": len(series.t), "wall_s": p_w,
                                      "cpu_s": p_c, "trace_wall_s": pt_w, "rank": ident.base.rank,
                                      "pole_df": err["max_df"], "pole_dzeta": err["max_dzeta"]},
                           "five_bar": {"recorded_s": f_s, "wall_s": f_w, "cpu_s": f_c},
                           "ratio_wall": p_w / f_w, "load": [load0, load1]})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
