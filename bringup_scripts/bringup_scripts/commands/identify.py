"""``pkm identify RECORDING... --out TUNED.yaml``: masses, inertias and friction from recordings."""

from __future__ import annotations

import argparse

from bringup_scripts.commands.common import add_robot_args, emit, positive

NAME = "identify"
HELP = "identify masses, inertias and friction from recordings; write a tuned params file"
PARSER = {
    "description": "Estimate the robot's inertial parameters and joint friction from recordings "
    "(joint_states with position and effort) by linear least squares on the constrained dynamics, "
    "fit the modes of each move's free decay, and write a params file with the tuned values "
    "(the nominal file's keys; geometry and gains stay nominal). docs/identification.md."
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recordings", nargs="+", metavar="RECORDING", help="recordings (bag directories or .mcap)")
    p.add_argument("--out", required=True, metavar="TUNED.yaml", help="params file to write (atomically)")
    add_robot_args(p)
    p.add_argument("--namespace", default=None, metavar="NS",
                   help="the graph's namespace in the recordings (default: found from joint_states)")
    p.add_argument("--report", metavar="DIR", default=None,
                   help="also write report.md, report.json and poles.png into DIR")
    p.add_argument("--cutoff", type=positive, default=None, metavar="HZ",
                   help="low-pass of the differentiation (default: none for noise-free positions, "
                   "else 25 Hz)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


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
    ident, doc = identify_recordings(args.recordings, nominal, args.out, nominal_path=args.params,
                                     report_dir=args.report, namespace=args.namespace,
                                     settings=IdentificationSettings(cutoff_hz=args.cutoff))
    from pkm_msgs_py.json_values import finite_or_none

    emit(args, finite_or_none(doc), "\n".join(summary_lines(ident, doc["files"])))
    return 0
