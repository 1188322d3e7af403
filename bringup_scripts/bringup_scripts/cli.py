"""`pkm`: the command line of the five-bar input-shaping package.

Every subcommand has ``--help``. Errors in what you pass (an unreachable point, a NaN, a
singular start, a bad file) end with one line on stderr naming the bad value and exit
status 2; nothing half-written is left behind.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

__all__ = ["main", "build_parser"]

EPILOG = """examples:
  pkm simulate --start 0.6,1.15 --goal 0.7,1.15 --plot b.png
  pkm simulate --start 0.6,1.15 --goal 0.7,1.15 --shaper zv --modes all --design mean --json
  pkm poles 0.65 1.15
  pkm demo
"""


class CliError(Exception):
    """A usage error found after parsing; printed as one line, exit status 2."""


# ----------------------------------------------------------------------------- helpers
def error_line(exc: BaseException) -> str:
    """The one line a command prints for an error: the message's first line, or the type."""
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def point(text: str) -> tuple[float, float]:
    """Parse 'X,Y' (m)."""
    parts = text.replace(" ", "").split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a point X,Y (two numbers in m)") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"{text!r}: coordinates must be finite")
    return (x, y)


def control_rate(text: str) -> float | None:
    if text == "continuous":
        return None
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected 'continuous' or a rate in Hz") from None
    if not (math.isfinite(v) and 1 <= v <= 1e5):
        raise argparse.ArgumentTypeError(f"{text!r}: a control rate must be 1..100000 Hz")
    return v


def positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number > 0")
    return v


def add_robot_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", default="paper", help="robot preset (default: paper)")
    g.add_argument("--params", metavar="FILE", help="ROS 2 params file with robot/control/limits sections")


def load_robot(args):
    from pkm_msgs_py.robot import load_params_file, load_preset

    return load_params_file(args.params) if args.params else load_preset(args.preset)


def add_sim_args(p: argparse.ArgumentParser, with_shaper: bool = True) -> None:
    from pkm_shaper.planning import DESIGNS, FAMILIES, MODE_SETS

    add_robot_args(p)
    p.add_argument("--duration", type=positive, default=6.0, help="simulated time in s (default 6)")
    p.add_argument("--dt", type=positive, default=1e-4, help="integrator step in s (default 1e-4)")
    p.add_argument(
        "--integrator",
        choices=("ode3", "rk4", "adaptive"),
        default="ode3",
        help="ode3 = Bogacki-Shampine fixed step (the paper's), rk4, or adaptive DOP853",
    )
    p.add_argument(
        "--control-rate",
        type=control_rate,
        default=None,
        metavar="continuous|HZ",
        help="continuous PD inside the integrator (default, as the paper) or sampled PD "
        "at HZ with zero-order hold (as the ROS graph)",
    )
    if with_shaper:
        p.add_argument("--shaper", choices=FAMILIES, default="none", help="shaper family (default none)")
        p.add_argument("--modes", choices=MODE_SETS, default="all", help="modes to cancel (default all)")
        p.add_argument(
            "--design",
            choices=DESIGNS,
            default="mean",
            help="where the poles come from: initial/mean/final configuration of the move, "
            "scheduled from the measured state while it runs, swept along the whole line; "
            "or refined: the mean design adjusted on the nonlinear model from the measured state "
            "so that the robot is at rest on the goal when the command ends, as the graph's "
            "shaper does by default (default mean)",
        )
        p.add_argument(
            "--design-evaluations", type=int, default=None, metavar="N",
            help="refined design: at most N predictions per goal (default 60, as the shaper node)",
        )
        p.add_argument(
            "--design-lead", type=float, default=None, metavar="S",
            help="refined design: its first impulse S s after the goal, the time the design has "
            "(default 0.04, the shaper node's shaper.design_budget_ms)",
        )
        p.add_argument(
            "--plant-params", metavar="FILE", default=None,
            help="params file of the simulated robot when it differs from the model the shaper "
            "designs with (--params / --preset)",
        )
        p.add_argument(
            "--profile", default="step", help="unshaped reference: step, multistep:N or ramp:T (default step)"
        )
        p.add_argument(
            "--v-tol",
            type=float,
            default=None,
            help="tolerable residual vibration of the EI family and SI (default 0.05)",
        )


def scenario_from(args, start, goal):
    from bringup_scripts.runner import Scenario
    from pkm_plant.integrators import IntegratorSettings

    return Scenario(
        start=start,
        goal=goal,
        duration=args.duration,
        control_rate=args.control_rate,
        integrator=IntegratorSettings(method=args.integrator, dt=args.dt),
        trace_rate=getattr(args, "trace_rate", 1000.0),
    )


def shaper_config(args):
    from pkm_shaper.planning import ShaperConfig

    opts = (
        {"v_tol": args.v_tol} if args.v_tol is not None and args.shaper in ("ei", "ei2", "ei3", "si") else {}
    )
    return ShaperConfig(
        family=args.shaper, modes=args.modes, design=args.design, profile=args.profile, options=opts
    )


def emit(args, doc: dict, text: str) -> None:
    if getattr(args, "json", False):
        print(json.dumps(doc, indent=None, default=_json_default))
    else:
        print(text)


def _json_default(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, complex):
        return [o.real, o.imag]
    raise TypeError(type(o).__name__)


def _fmt(v, nd=3):
    if v is None:
        return "—"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x, nd) for x in v)
    return f"{v:.{nd}f}"


# ----------------------------------------------------------------------------- commands
def cmd_simulate(args) -> int:
    from bringup_scripts.analysis.simulation import simulate_move, write_trace

    from pkm_msgs_py.robot import load_params_file
    from pkm_shaper.model_based import RefineSettings

    robot = load_robot(args)
    plant = load_params_file(args.plant_params) if args.plant_params else robot
    sc = scenario_from(args, args.start, args.goal)
    cfg = shaper_config(args)
    budget = {k: v for k, v in (("max_evaluations", args.design_evaluations),
                                ("lead_s", args.design_lead)) if v is not None}
    out = simulate_move(robot, sc, cfg, plant_robot=plant, refine_settings=RefineSettings(**budget))
    r = out.main
    if args.trace:
        write_trace(r, args.trace)
    if args.plot:
        from bringup_scripts.analysis.plots import plot_run

        runs = {"unshaped": out.unshaped}
        if out.shaped is not None:
            runs[f"{cfg.family} ({cfg.modes}, {cfg.design})"] = out.shaped
        plot_run(runs, args.plot, title=f"{args.start} → {args.goal}, preset {robot.name}")
    if getattr(args, "record", None):
        from bringup_scripts.logs.offline import record_run

        record_run(out, args.record)
    m = out.result["metrics"]
    lines = [
        f"move {args.start} -> {args.goal}  ({robot.name}, {out.result['control']} PD, "
        f"{sc.integrator.method} dt={sc.integrator.dt:g} s, {sc.duration:g} s)",
        f"  final E            {_fmt(r.ee[-1].tolist(), 5)} m (error {m['final_error_m']:.2e} m)",
        f"  overshoot θ1, θ2   {_fmt(m['overshoot_pct'], 2)} %",
        f"  settling time (2%) {_fmt(m['settling_time_s'])} s",
        f"  peak torque        {_fmt(m['peak_torque'])} N m",
        f"  max |C(q)|         {m['max_constraint_residual_m']:.2e} m",
    ]
    if m["singularity_crossings"]:
        lines.append(
            "  singularity crossings: "
            + ", ".join(f"{e['kind']} at {e['t']:.4f} s" for e in m["singularity_crossings"])
        )
    if out.shaped is not None:
        sh = out.result["shaper"]
        lines += [
            f"  shaper {cfg.family}/{cfg.modes}/{cfg.design}/{cfg.profile}: {len(sh['times_s'])} impulses, "
            f"duration {m['shaper_duration_s']:.4f} s",
            f"  PRE {m['pre_pct']:.3f} %   PRV {_fmt(m['prv_pct'], 2)} %   "
            f"unshaped overshoot {_fmt(m['unshaped']['overshoot_pct'], 2)} %, "
            f"settling {_fmt(m['unshaped']['settling_time_s'])} s",
        ]
    for f in (args.trace, args.plot, getattr(args, "record", None)):
        if f:
            lines.append(f"  wrote {f}")
    emit(args, out.result, "\n".join(lines))
    return 0


def cmd_poles(args) -> int:
    from pkm_plant.singularity import measures
    from pkm_shaper.modal import modes_at_point

    robot = load_robot(args)
    q, ms = modes_at_point(robot, (args.x, args.y), method=args.method)
    meas = measures(robot, q)
    doc = {
        "point": [args.x, args.y],
        "q": q.tolist(),
        "working_mode": list(robot.working_mode),
        "modes": [m.to_dict() for m in ms],
        "conditioning": meas.to_dict(),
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
        f"  |sin(φ1-φ2)| = {meas.parallel:.4f}, |sin(θj-φj)| = {_fmt(list(meas.serial), 4)}, "
        f"σmin/σmax = {meas.jacobian_ratio:.4f}"
    )
    emit(args, doc, "\n".join(text))
    return 0


def _number(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: must be finite")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="pkm",
        description="Five-bar (2-RR) parallel manipulator: "
        "simulation, PD control and input shaping; ROS 2 graph tools.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser(
        "simulate",
        help="simulate one move offline (unshaped or shaped)",
        description="Simulate a move of E from --start to --goal with PD control, "
        "optionally shaped; print metrics, write a trace/plot.",
    )
    p.add_argument("--start", type=point, required=True, metavar="X,Y", help="start point of E (m)")
    p.add_argument("--goal", type=point, required=True, metavar="X,Y", help="goal point of E (m)")
    add_sim_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--trace", metavar="FILE.csv", help="write the time series as CSV")
    p.add_argument(
        "--trace-rate",
        type=positive,
        default=1000.0,
        metavar="HZ",
        help="sample rate of the trace in Hz (default 1000)",
    )
    p.add_argument("--plot", metavar="FILE.png", help="write a PNG of angles, path, torques, energy")
    p.add_argument("--record", metavar="DIR", help="also write the run as a rosbag2/MCAP recording")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser(
        "poles",
        help="poles of the linearised closed loop at a point",
        description="Configuration (IK in the working mode) and both modes of the "
        "PD closed loop linearised at E = (X, Y).",
    )
    p.add_argument("x", type=_number, help="x of E (m)")
    p.add_argument("y", type=_number, help="y of E (m)")
    add_robot_args(p)
    p.add_argument(
        "--method",
        choices=("reduced", "descriptor"),
        default="reduced",
        help="null-space reduction (default) or the descriptor pencil with the multipliers",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_poles)

    for register in _extra_commands():
        register(sub)
    return ap


def _extra_commands():
    """Subcommands that live in other modules (studies, graph, logs, demo)."""
    out = []
    for mod in (
        "bringup_scripts.analysis.studies",
        "bringup_scripts.graph",
        "bringup_scripts.logs.commands",
        "bringup_scripts.demo",
    ):
        try:
            m = __import__(mod, fromlist=["register"])
        except ImportError as exc:
            if exc.name and exc.name.startswith("bringup_scripts"):
                continue
            raise
        out.append(m.register)
    return out


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"pkm {args.command}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError, RuntimeError) as exc:
        msg = error_line(exc)
        print(f"pkm {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
