"""``pkm poles X Y [PHI]``: the configuration and every mode of the linearised closed loop at a pose.

The five-bar (``paper`` and its params files): E = (X, Y), its two modes and conditioning, as
always. A planar description (``robot.kind: planar``, e.g. ``--preset 3rrr``): the platform at
(X, Y) and, for ``dof: 3``, the platform angle PHI in degrees (default: the home angle, 0 for
the presets); every mode (one per task coordinate, sorted by frequency), the joint values by
name and the singularity measures of pkm_plant.planar_model.PlanarModel.measures, with a
warning below the description's limits (type 2: ``limits.min_type2_ratio``, sigma_min /
sigma_max of the Jacobian A homogenised by the platform radius; type 1: ``limits.min_type1``,
the smallest normalised |b_i|; both 0.05 by default, the limits goals are checked against).
"""

from __future__ import annotations

import argparse
import math
import sys

from bringup_scripts.commands.common import add_point_args, add_robot_args, emit, load_robot, number

NAME = "poles"
HELP = "poles of the linearised closed loop at a point"
PARSER = {
    "description": "Configuration (IK in the working mode) and every mode of the PD closed loop "
    "linearised at rest at a pose: E = (X, Y) for the five-bar, the platform at (X, Y) and angle "
    "PHI (degrees) for a 3-dof planar robot (--preset 3rrr, 3prr, 3rpr or --params FILE with "
    "robot.kind: planar). A planar robot's text and JSON also give its joint values by name and "
    "its singularity measures, with a warning below the robot's limits.min_type2_ratio (the "
    "homogenised type-2 sigma ratio) or limits.min_type1 (the type-1 margin), 0.05 by default."
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_point_args(p, "E (five-bar) or of the platform origin (planar)")
    p.add_argument("phi", nargs="?", type=number, default=None, metavar="PHI",
                   help="platform angle in DEGREES, for a 3-dof planar robot only (default: the "
                   "robot's home angle, 0 for the presets); in the JSON it is in rad")
    add_robot_args(p)
    p.add_argument(
        "--method",
        choices=("reduced", "descriptor"),
        default="reduced",
        help="null-space reduction (default) or the descriptor pencil with the multipliers",
    )
    p.add_argument("--figure", metavar="FILE.png", default=None,
                   help="also draw the robot at this configuration into FILE.png")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from pkm_msgs_py.jit import interpreted

    robot = load_robot(args)
    with interpreted():    # one point: the kernels as Python are faster than loading the compiler
        if getattr(robot, "kind", "five_bar") == "planar":
            return _run_planar(args, robot)
        if args.phi is not None:
            raise ValueError(f"PHI = {args.phi:g} deg: robot {robot.name!r} is a five-bar of dof 2, whose "
                             "point E = (X, Y) has no platform angle; pass X Y only")
        return _run_five_bar(args, robot)


def _run_five_bar(args, robot) -> int:
    from bringup_scripts.formatting import fmt
    from pkm_plant.kinematics import inverse_kinematics
    from pkm_plant.singularity import measures
    from pkm_shaper.modal import modes_at_point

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
    if args.figure:
        from pkm_msgs_py.planar import five_bar_as_planar

        _figure(args.figure, five_bar_as_planar(robot), q, f"{robot.name} at E = ({args.x:g}, {args.y:g}) m, "
                f"low {ms[0].f_hz:.3f} Hz")
    emit(args, doc, "\n".join(text))
    return 0


def planar_warning(desc, meas: dict, where: str) -> str | None:
    """The warning of a pose whose singularity measures are below the description's limits."""
    low = []
    if meas["A_sigma_ratio"] < desc.min_type2_ratio:
        low.append(f"type-2 (parallel) σmin/σmax of the homogenised A = {meas['A_sigma_ratio']:.3g} < "
                   f"limits.min_type2_ratio {desc.min_type2_ratio:g}")
    if meas["B_min_abs_normalised"] < desc.min_type1:
        low.append(f"type-1 (serial) margin min|b_i| = {meas['B_min_abs_normalised']:.3g} < limits.min_type1 "
                   f"{desc.min_type1:g}")
    if not low:
        return None
    return f"{where} is near a singularity: {'; '.join(low)}; the linearised loop degenerates there"


def _pose_text(desc, pose) -> str:
    if desc.dof == 2:
        return f"({pose[0]:g}, {pose[1]:g}) m"
    return f"(x, y) = ({pose[0]:g}, {pose[1]:g}) m, φ = {math.degrees(pose[2]):g} deg"


def _run_planar(args, desc) -> int:
    from pkm_msgs_py.planar import unreachable_reason
    from pkm_plant.planar_model import PlanarKinematicsError, PlanarModel
    from pkm_shaper.modal import ModalError
    from pkm_shaper.planar_modal import planar_modes

    if desc.dof == 2:
        if args.phi is not None:
            raise ValueError(f"PHI = {args.phi:g} deg: robot {desc.name!r} has dof 2 (a platform point "
                             "(x, y)), no platform angle; pass X Y only")
        pose = (args.x, args.y)
    else:
        phi = math.radians(args.phi) if args.phi is not None else float(desc.home[2])
        pose = (args.x, args.y, phi)
    where = f"pose {_pose_text(desc, pose)}"
    m = PlanarModel(desc)
    try:
        q = m.ik(pose)
    except PlanarKinematicsError:
        phi = pose[2] if desc.dof == 3 else 0.0
        for c in desc.chains:
            cx = pose[0] + math.cos(phi) * c.attach[0] - math.sin(phi) * c.attach[1]
            cy = pose[1] + math.sin(phi) * c.attach[0] + math.cos(phi) * c.attach[1]
            why = unreachable_reason(c, desc.dof, cx, cy)
            if why:
                raise ValueError(f"{where} is out of reach of chain {c.name} ({c.kinds}, working mode "
                                 f"{c.working_mode:+d}): {why}") from None
        raise ValueError(f"{where} is out of reach") from None
    meas = m.measures(q)
    warning = planar_warning(desc, meas, where)
    try:
        ms = planar_modes(m, q, args.method)
    except (ModalError, ValueError) as exc:
        if warning is None:
            raise
        raise ValueError(f"{warning} (there it has no {desc.dof} oscillatory modes: {exc})") from None
    if warning:
        print(f"pkm poles: warning: {warning}", file=sys.stderr)
    kinds = [j for c in desc.chains for j in c.joints]
    w = m.joint_values(q)      # relative angles wrapped to [-pi, pi), travels as they are
    w = [(v + math.pi) % (2 * math.pi) - math.pi if k == "R" else float(v) for v, k in zip(w, kinds)]
    names = desc.joint_names
    act = set(desc.actuated_names)
    doc = {
        "robot": desc.name,
        "kind": "planar",
        "dof": desc.dof,
        "pose": [float(v) for v in pose],
        "working_mode": [c.working_mode for c in desc.chains],
        "q": q.tolist(),
        "coordinates": [c.name for c in m.coords],
        "joints": {n: float(v) for n, v in zip(names, w)},
        "actuated": {n: float(v) for n, v in zip(names, w) if n in act},
        "modes": [mo.to_dict() for mo in ms],
        "singularity": {**meas, "limits": {"min_type2_ratio": desc.min_type2_ratio,
                                           "min_type1": desc.min_type1}},
        "warning": warning,
        "method": args.method,
    }
    text = [f"{where}, working mode {tuple(doc['working_mode'])}, robot {desc.name} "
            f"({'-'.join(c.kinds for c in desc.chains)})"]
    unit = {"R": "rad", "P": "m"}
    text.append("  joints: " + ", ".join(f"{n}{'*' if n in act else ''} = {v:.6f} {unit[k]}"
                                         for n, v, k in zip(names, w, kinds)))
    for mo in ms:
        text.append(f"  {mo.label:4s} f = {mo.f_hz:.6f} Hz  ζ = {mo.zeta:.6f}  ω_n = {mo.omega_n:.4f} rad/s"
                    f"  pole {mo.pole.real:.4f} ± {mo.pole.imag:.4f}j")
    text.append(f"  type 2: σmin/σmax(A_h) = {meas['A_sigma_ratio']:.4f} (limit {desc.min_type2_ratio:g}), "
                f"det A = {meas['det_A']:.4g}; type 1: min|b_i| = {meas['B_min_abs_normalised']:.4f} "
                f"(limit {desc.min_type1:g}), b = [" + ", ".join(f"{b:.4f}" for b in meas["B_diag"]) + "]")
    text.append("  (* actuated)")
    if args.figure:
        _figure(args.figure, desc, q, f"{desc.name} at {_pose_text(desc, pose)}\nlow mode "
                f"{ms[0].f_hz:.3f} Hz, ζ {ms[0].zeta:.3f}; σ-ratio {meas['A_sigma_ratio']:.2f}")
    emit(args, doc, "\n".join(text))
    return 0


def _figure(path: str, desc, q, title: str) -> None:
    from bringup_scripts.studies.robot_figure import save_robot_figure

    save_robot_figure(path, desc, q, title=title)
