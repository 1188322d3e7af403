"""``pkm identify RECORDING... --out TUNED.yaml``: masses, inertias and friction from recordings
(the five-bar), or from ``pkm simulate --trace`` CSVs of any planar description."""

from __future__ import annotations

import argparse

from bringup_scripts.commands.common import add_robot_args, emit, positive

NAME = "identify"
HELP = "identify masses, inertias and friction from recordings; write a tuned params file"
PARSER = {
    "description": "Estimate the robot's inertial parameters and joint friction from recordings "
    "(joint_states with position and effort) by linear least squares on the constrained dynamics, "
    "fit the modes of each move's free decay, and write a params file with the tuned values "
    "(the nominal file's keys; geometry and gains stay nominal). A planar robot (robot.kind: planar, "
    "e.g. --preset 3rrr) is identified from trace CSVs of `pkm simulate --trace` (columns t, every "
    "joint by name, ..., ref_<joint>, effort_<joint>) or its recordings (joint_states with every "
    "joint by name; without --params/--preset the model is the recording's own description): its "
    "identifiable combinations are found numerically and printed by name. docs/identification.md."
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recordings", nargs="+", metavar="RECORDING",
                   help="recordings (bag directories or .mcap); for a planar robot trace CSVs")
    p.add_argument("--out", required=True, metavar="TUNED.yaml", help="params file to write (atomically)")
    add_robot_args(p)
    p.add_argument("--namespace", default=None, metavar="NS",
                   help="the graph's namespace in the recordings (default: found from joint_states)")
    p.add_argument("--report", metavar="DIR", default=None,
                   help="also write report.md, report.json and poles.png into DIR")
    p.add_argument("--cutoff", type=positive, default=None, metavar="HZ",
                   help="low-pass of the differentiation (default: none for noise-free positions, "
                   "else 25 Hz)")
    p.add_argument("--effort-timing", choices=("held", "sampled"), default=None,
                   help="planar traces: 'held' (each row's effort held over the period ending at it: a "
                   "run with --control-rate) or 'sampled' (the effort at the row: continuous PD, the "
                   "default of pkm simulate); default: sampled")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _recorded_planar_model(paths):
    """The planar description a recording carries (custom_data ``model``: the shaper's, else
    ``robot``: the plant's) when no robot was named on the command line; None if none does."""
    from bringup_scripts.identification.recordings import planar_robot_of, recording_custom

    for p in paths:
        if str(p).lower().endswith(".csv"):
            continue
        try:
            custom = recording_custom(p)
        except (ValueError, OSError):
            return None                 # the five-bar's reader says what is wrong with it
        return planar_robot_of(custom, "model") or planar_robot_of(custom, "robot")
    return None


def _planar(args: argparse.Namespace, nominal) -> int:
    """A planar description identified from trace CSVs."""
    from pathlib import Path

    from bringup_scripts.commands.common import emit
    from bringup_scripts.identification import planar_identify as pid
    from bringup_scripts.identification.regressor import IdentificationError
    from pkm_msgs_py.json_values import finite_or_none

    from bringup_scripts.identification.recordings import planar_series_from_recording

    paths = [Path(r) for r in args.recordings]
    timing = args.effort_timing or "sampled"
    series = []
    for p in paths:
        if p.suffix.lower() == ".csv":
            series.append(pid.series_from_trace(p, nominal, effort_timing=timing))
        else:
            series += planar_series_from_recording(p, nominal, args.namespace)
    if not series:
        raise IdentificationError("no joint series in " + ", ".join(map(str, paths)))
    ident = pid.identify_planar(series, nominal, cutoff_hz=args.cutoff, name=f"{nominal.name}-tuned")
    source = args.params or (f"preset {args.preset}" if nominal.name == args.preset else
                             f"{nominal.name}, the recording's description")
    out = pid.write_planar_params(ident, args.out, args.params, source)
    files = [str(out)]
    doc = ident.to_dict()
    doc["files"] = files
    if args.report:
        files += pid.write_report_folder(args.report, finite_or_none(doc), "Identification", ident.lines())
    emit(args, finite_or_none(doc), "\n".join(ident.lines() + [f"  wrote {f}" for f in files]))
    return 0


def summary_lines(ident, files) -> list[str]:
    """The text summary of an identification (also what `pkm calibrate` prints)."""
    from bringup_scripts.identification.regressor import PARAMETERS

    e = ident.estimate
    lines = [f"identified from {ident.duration_s:.1f} s of joint states ({e.samples} samples, "
             f"position noise {ident.noise_rad:.2g} rad, low-pass "
             + (f"{ident.cutoff_hz:g} Hz" if ident.cutoff_hz else "none") + ")",
             f"  fit residual {e.residual_rms:.3g} N m rms of {e.torque_rms:.3g} N m "
             f"({100 * e.residual_rms / max(e.torque_rms, 1e-300):.2f} %), condition {e.condition:.3g}"]
    for row, (name, unit) in zip(ident.parameter_table(), PARAMETERS):
        held = "  (held at 0)" if row["held_at_zero"] else ""
        lines.append(f"  {name:26s} {row['estimate']:11.5g} ± {row['ci95']:.2g} {unit:10s} "
                     f"nominal {row['nominal']:.5g}{held}")
    lines.append("  tuned: " + ", ".join(f"{k} {getattr(ident.tuned, k):.4g}"
                                         for k in ("m1", "m2", "J1", "J2", "mp", "platform_inertia")))
    lines += [f"  wrote {f}" for f in files]
    return lines


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.identification.identify import identify_recordings
    from bringup_scripts.identification.regressor import IdentificationSettings
    from bringup_scripts.commands.common import load_robot

    nominal = load_robot(args)
    if getattr(nominal, "kind", "five_bar") != "planar" and not args.params and args.preset == "paper":
        recorded = _recorded_planar_model(args.recordings)
        if recorded is not None:
            nominal = recorded
    if getattr(nominal, "kind", "five_bar") == "planar":
        return _planar(args, nominal)
    csvs = [r for r in args.recordings if str(r).lower().endswith(".csv")]
    if csvs:
        raise ValueError(f"{csvs[0]}: a trace CSV is identified with a planar description (robot.kind: "
                         "planar, e.g. --preset 3rrr); the five-bar's identification reads recordings")
    ident, doc = identify_recordings(args.recordings, nominal, args.out, nominal_path=args.params,
                                     report_dir=args.report, namespace=args.namespace,
                                     settings=IdentificationSettings(cutoff_hz=args.cutoff))
    from pkm_msgs_py.json_values import finite_or_none

    emit(args, finite_or_none(doc), "\n".join(summary_lines(ident, doc["files"])))
    return 0
