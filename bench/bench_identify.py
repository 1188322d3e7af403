#!/usr/bin/env python3
"""Identification benchmark: how long `pkm identify` takes per recorded second, and `pkm
calibrate --offline` end to end.

1. **Identify**: recordings of the excitation plan played by a seeded robot the model does not
   know (calibration.random_robot(paper, 1): masses ±25 %, payload, friction; sensor noise
   2e-5 rad and quantisation 2π/2^18), 1 kHz joint states, 15, 30 and 60 s long (6, 12 and 24
   moves of 2.5 s). Per recording: reading it (one pass: the integrity check, joint_states
   decoded from CDR with numpy) and identifying (least squares + the decay fits), best of
   ``--repeat``, wall and CPU time. Baseline in the same invocation: reading the same
   recording with the reports' generic reader (reports.recording_report.load_recording, every topic
   decoded message by message), the way a first version did.
2. **Calibrate offline**: the whole `pkm calibrate --offline --plant-params TRUE.yaml`
   (24 moves x 2.5 s: excitation run, recording, identification, tuned file, before/after
   poles and the PRE of the default design on A, B, C on both models), once, with its parts.

3. **Sweep** (``--sweep``, for docs/identification.md): what noise and friction do to the
   estimates. Seeds 1..N of random_robot (16 moves x 2.5 s each), four conditions: ideal
   sensors without friction, friction only, sensor effects only, both; per condition the
   largest error over the seeds of the inertial base parameters (relative), the platform
   inertia (absolute), viscous and Coulomb friction (absolute), and of the tuned model's
   poles against the true robot's at 12 spread points.

    python bench/bench_identify.py [--repeat 3] [--quick] [--sweep [N]] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TARGET_S = 2.0          # identify a 60 s recording in under 2 s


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
    ap.add_argument("--quick", action="store_true",
                    help="the 60 s recording only, 1 repetition, no calibrate")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--sweep", type=int, nargs="?", const=5, default=0, metavar="N",
                    help="only the noise/friction sweep over N seeds (default 5)")
    args = ap.parse_args(argv)
    if args.sweep:
        return sweep(args.sweep)
    repeat = 1 if args.quick else args.repeat

    from bringup_scripts.identification import calibration as cal
    from bringup_scripts.identification import identify as idn, recordings as idrec
    from bringup_scripts.reports.recording import load_recording
    from bringup_scripts.cli import main as pkm
    from pkm_msgs_py.robot import load_preset
    from pkm_plant.sensor import SensorSettings

    paper = load_preset("paper")
    true = cal.random_robot(paper, 1)
    sensor = SensorSettings(position_noise_std=2e-5, encoder_resolution=2 * np.pi / 2**18, seed=1)
    tmp = Path(tempfile.mkdtemp(prefix="bench_identify_"))
    load0 = os.getloadavg()[0]
    rows = []
    try:
        lengths = (24,) if args.quick else (6, 12, 24)
        for moves in lengths:
            plan = cal.excitation_plan(paper, moves=moves, decay_s=2.5)
            series = cal.run_offline(plan, true, sensor=sensor)
            rec = cal.write_recording(series, tmp / f"rec_{moves}", true, sensor=sensor)
            idrec.series_from_recording(rec)                                # warm (imports, page cache)
            got, read_w, read_c = _timed(lambda: idrec.series_from_recording(rec), repeat)
            ident, id_w, id_c = _timed(lambda: idn.identify(got, paper), repeat)
            _, base_w, base_c = _timed(lambda: load_recording(rec), 1)
            seconds = float(series.t[-1] - series.t[0])
            rows.append({"recorded_s": seconds, "samples": len(series.t), "read_s": read_w,
                         "read_cpu_s": read_c,
                         "identify_s": id_w, "identify_cpu_s": id_c, "total_s": read_w + id_w,
                         "total_cpu_s": read_c + id_c, "per_recorded_s_ms": 1e3 * (read_w + id_w) / seconds,
                         "baseline_read_s": base_w, "baseline_read_cpu_s": base_c,
                         "read_speedup": base_w / read_w})
        calib = None
        if not args.quick:
            true_file = cal.write_params_file(tmp / "true.yaml", true, sensor)
            w0, c0 = time.perf_counter(), time.process_time()
            import contextlib
            import io
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                rc = pkm(["calibrate", "--offline", "--plant-params", str(true_file), "--out",
                          str(tmp / "tuned.yaml"), "--json"])
            calib = {"rc": rc, "wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0}
            # its parts, separately
            plan = cal.excitation_plan(paper, moves=24, decay_s=2.5)
            _, calib["excitation_run_s"], _ = _timed(lambda: cal.run_offline(plan, true, sensor=sensor), 1)
            tuned = idn.identify(idrec.series_from_recording(tmp / "rec_24"), paper).tuned
            _, calib["before_after_s"], _ = _timed(
                lambda: cal.before_after(paper, tuned, cal.thin_points(plan.goals, 12), true=true,
                                         sensor=sensor), 1)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    load1 = os.getloadavg()[0]

    cpu = "unknown"
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"Machine: {os.cpu_count()} CPU(s), {cpu}; Python {platform.python_version()}, "
          f"numpy {np.__version__}; "
          f"1-min load average {load0:.2f} at start, {load1:.2f} at end.")
    print(f"Recordings: excitation plan on calibration.random_robot(paper, 1) with noise 2e-5 rad and "
          f"quantisation 2π/2^18, 1 kHz joint states; best of {repeat}.\n")
    print("| recorded | samples | read | identify | total | per recorded s | CPU total "
          "| generic reader (baseline) | read speed-up |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['recorded_s']:.1f} s | {r['samples']} | {r['read_s']:.3f} s | {r['identify_s']:.3f} s | "
              f"{r['total_s']:.3f} s | {r['per_recorded_s_ms']:.1f} ms | {r['total_cpu_s']:.3f} s | "
              f"{r['baseline_read_s']:.2f} s | {r['read_speedup']:.1f}x |")
    last = rows[-1]
    status = "met" if last["total_s"] < TARGET_S else "missed"
    print(f"\n| target | measured | wanted | status |\n|---|---:|---:|---|\n| identify a 60 s recording "
          f"(read + identify, wall) | {last['total_s']:.2f} s | < {TARGET_S:g} s | {status} |")
    if calib is not None:
        print(f"\n`pkm calibrate --offline` (24 moves x 2.5 s, compare on A, B, C): "
              f"{calib['wall_s']:.1f} s wall "
              f"({calib['cpu_s']:.1f} s CPU), exit {calib['rc']}; of which the excitation run "
              f"{calib['excitation_run_s']:.1f} s (60.5 s simulated, sampled PD at 1 kHz with the sensor "
              "model) "
              f"and the before/after {calib['before_after_s']:.1f} s (12 runs of the refined design).")
    if args.json:
        doc = {"rows": rows, "calibrate": calib, "load": [load0, load1]}
        Path(args.json).write_text(json.dumps(doc, indent=1))
    return 0


def sweep(n_seeds: int) -> int:
    from bringup_scripts.identification import calibration as cal
    from bringup_scripts.identification import identify as idn, regressor as reg
    from pkm_msgs_py.robot import load_preset
    from pkm_plant.sensor import SensorSettings
    from pkm_shaper.modal import modes_at_point

    paper = load_preset("paper")
    plan = cal.excitation_plan(paper, moves=16, decay_s=2.5)
    points = cal.spread_points(paper, 12)
    conditions = {"ideal sensors, no friction": (False, False), "friction, ideal sensors": (True, False),
                  "noise + quantisation, no friction": (False, True),
                  "friction + noise + quantisation": (True, True)}
    print(f"Sweep: seeds 1..{n_seeds} of calibration.random_robot(paper, seed), 16 moves x 2.5 s, sampled PD "
          "at 1 kHz; the largest error over the seeds.\n")
    print("| condition | a_theta, a_phi, k | platform_inertia | viscous | Coulomb | pole f | pole ζ |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for label, (friction, noisy) in conditions.items():
        worst = np.zeros(6)
        for seed in range(1, n_seeds + 1):
            true = cal.random_robot(paper, seed)
            if not friction:
                true = true.replace(friction_viscous=(0.0,) * 4, friction_coulomb=(0.0,) * 4)
            sensor = SensorSettings(2e-5, 2 * np.pi / 2**18, seed) if noisy else SensorSettings()
            ident = idn.identify([cal.run_offline(plan, true, sensor=sensor)], paper)
            b, e = reg.base_parameters(true), ident.estimate.values
            fz = [0.0, 0.0]
            for p in points:
                for a, c in zip(modes_at_point(true, p)[1], modes_at_point(ident.tuned, p)[1]):
                    fz = [max(fz[0], abs(c.f_hz / a.f_hz - 1)), max(fz[1], abs(c.zeta / a.zeta - 1))]
            worst = np.maximum(worst, [np.max(np.abs(e[:3] / b[:3] - 1)), abs(e[3] - b[3]),
                                       np.max(np.abs(e[4:8] - b[4:8])), np.max(np.abs(e[8:12] - b[8:12])),
                                       fz[0], fz[1]])
        print(f"| {label} | {100 * worst[0]:.2g} % | {worst[1]:.2g} kg m² | {worst[2]:.2g} N m s/rad | "
              f"{worst[3]:.2g} N m | {100 * worst[4]:.2g} % | {100 * worst[5]:.2g} % |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
