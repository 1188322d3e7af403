"""``pkm poles X Y``: the configuration and both modes of the linearised closed loop at a point."""

from __future__ import annotations

import argparse

import sys

from bringup_scripts.commands.common import add_point_args, add_robot_args, emit, load_robot

NAME = "poles"
HELP = "poles of the linearised closed loop at a point"
PARSER = {
    "description": "Configuration (IK in the working mode) and both modes of the "
    "PD closed loop linearised at E = (X, Y)."
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_point_args(p, "E")
    add_robot_args(p)
    p.add_argument(
        "--method",
        choices=("reduced", "descriptor"),
        default="reduced",
        help="null-space reduction (default) or the descriptor pencil with the multipliers",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.formatting import fmt
    from pkm_msgs_py.jit import interpreted
    from pkm_plant.singularity import measures
    from pkm_shaper.modal import modes_at_point

    from pkm_plant.kinematics import inverse_kinematics

    with interpreted():    # one point: the kernels as Python are faster than loading the compiler
        return _run(args, fmt, measures, modes_at_point, inverse_kinematics)


def _run(args, fmt, measures, modes_at_point, inverse_kinematics) -> int:
    robot = load_robot(args)
    q = inverse_kinematics(robot, (args.x, args.y))
    meas = measures(robot, q)
    where = f"E = ({args.x:g}, {args.y:g}) m"
    if meas.parallel < robot.min_parallel_sin:
        warning = (f"{where} is at a parallel singularity: |sin(φ1-φ2)| = {meas.parallel:.3g} < margin "
                   f"{robot.min_parallel_sin:g}; the linearised loop degenerates there, its poles are not "
                   "meaningful")
    else:
        warning = None
    try:
        q, ms = modes_at_point(robot, (args.x, args.y), method=args.method)
    except ValueError:
        if warning is None:
            raise
        raise ValueError(f"{warning} (there it has no two oscillatory modes)") from None
    if warning:
        print(f"pkm poles: warning: {warning}", file=sys.stderr)
    doc = {
        "point": [args.x, args.y],
        "q": q.tolist(),
        "working_mode": list(robot.working_mode),
        "modes": [m.to_dict() for m in ms],
        "conditioning": meas.to_dict(),
        "warning": warning,
    }
    text = [
        f"E = ({args.x:g}, {args.y:g}) m, working mode {robot.working_mode}, preset {robot.name}",
        "  q = [θ1, φ1, θ2, φ2] = [" + ", ".join(f"{v:.6f}" for v in q) + "] rad",
    ]
    for m in ms:
        text.append(
            f"  {m.label:4s} f = {m.f_hz:.6f} Hz  ζ = {m.zeta:.6f}  ω_n = {m.omega_n:.4f} rad/s"
            f"  pole {m.pole.real:.4f} ± {m.pole.imag:.4f}j"
        )
    text.append(
        f"  |sin(φ1-φ2)| = {meas.parallel:.4f}, |sin(θj-φj)| = {fmt(list(meas.serial), 4)}, "
        f"σmin/σmax = {meas.jacobian_ratio:.4f}"
    )
    emit(args, doc, "\n".join(text))
    return 0
