"""``pkm simulate``: one move offline (unshaped or shaped), its metrics, trace, plot, recording."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys

from bringup_scripts.commands.common import (STAGES, add_budget_args, add_sim_args, check_budget, emit,
                                             load_robot, point_or_pose, positive, scenario_from,
                                             shaper_settings)

NAME = "simulate"
HELP = "simulate one move offline (unshaped or shaped)"
PARSER = {
    "description": "Simulate a move of E (the five-bar) or of the platform (a planar robot, robot.kind: "
    "planar) from --start to --goal with PD control, optionally shaped; print metrics, write a trace/plot. "
    "A planar robot's pose is X,Y (dof 2) or X,Y,PHI (dof 3) with PHI in DEGREES on the command line "
    "(radians in the trace, the JSON and messages); write a negative first value as --start=-0.05,0,-10."
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--start", type=point_or_pose, required=True, metavar="X,Y[,PHI]",
                   help="start point of E (m), or a planar robot's platform pose X,Y (dof 2) or X,Y,PHI "
                   "(dof 3; m, m, PHI in degrees)")
    p.add_argument("--goal", type=point_or_pose, required=True, metavar="X,Y[,PHI]",
                   help="goal point or pose, as --start")
    add_sim_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--trace", metavar="FILE.csv",
                   help="write the time series as CSV (a planar robot: t, every joint by name, x, y, phi "
                   "in rad; docs/robots.md)")
    p.add_argument("--trace-rate", type=positive, default=1000.0, metavar="HZ",
                   help="sample rate of the trace in Hz (default 1000)")
    p.add_argument("--plot", metavar="FILE.png", help="write a PNG of angles, path, torques, energy")
    p.add_argument("--mechanism", metavar="FILE.png",
                   help="write a PNG that draws the mechanism (links, joints, platform, the path) at a few "
                   "instants of the move, one panel per run (unshaped, shaped)")
    p.add_argument("--record", metavar="DIR", help="also write the run as a rosbag2/MCAP recording")
    p.add_argument("--animate", metavar="FILE.gif",
                   help="write an animation of the mechanism moving (.gif; .mp4 where ffmpeg is installed): "
                   "the unshaped and the shaped run side by side with the residual energy (pkm animate)")
    add_budget_args(p)


def _write_mechanism(file: str, desc, unshaped, shaped, shaped_label: str, title: str) -> None:
    """--mechanism: the unshaped run and the shaped one, each drawn at a few instants."""
    from bringup_scripts.studies.robot_figure import save_move_mechanisms

    def series(r):
        if hasattr(r, "pose"):                      # a planar run: the model's coordinates
            return r.t, r.q, r.pose
        return r.t, r.q, r.ee                       # the five-bar: [θ1, φ1, θ2, φ2] and E

    runs = {"unshaped": series(unshaped)}
    if shaped is not None:
        runs[shaped_label] = series(shaped)
    save_move_mechanisms(file, desc, runs, title=title)


def _write_animation(file: str, desc, unshaped, shaped, shaped_label: str, title: str) -> None:
    """--animate: the unshaped run and the shaped one moving side by side."""
    from bringup_scripts.studies.animation import animate, run_from_result

    runs = [run_from_result(unshaped, "unshaped", desc)]
    if shaped is not None:
        runs.append(run_from_result(shaped, shaped_label, desc))
    animate(runs, file, title=title)


def _check_animation(args: argparse.Namespace) -> None:
    """--animate's format, before the run (an MP4 without ffmpeg is refused at once)."""
    if getattr(args, "animate", None):
        from pathlib import Path

        from bringup_scripts.studies.animation import check_format

        check_format(Path(args.animate))


def estimate_steps(args: argparse.Namespace) -> tuple[float, str]:
    """Integrator steps of the run (a shaped move also runs its unshaped baseline) and how."""
    import math

    runs = 1 if args.shaper == "none" else 2
    per_run = math.ceil(args.duration / args.dt)
    plural = "s" if runs > 1 else ""
    return runs * per_run, (f"{runs} run{plural} x {args.duration:g} s / dt {args.dt:g} s; "
                            f"{args.integrator}, {STAGES[args.integrator]} stages a step")


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.simulation.move import simulate_move, write_trace
    from bringup_scripts.formatting import fmt

    from pkm_msgs_py.robot import load_params_file
    from pkm_plant.sensor import load_sensor_settings

    check_budget(args, *estimate_steps(args))
    _check_animation(args)
    robot = load_robot(args)
    if getattr(robot, "kind", "five_bar") == "planar":
        return run_planar_command(args, robot)
    for name in ("start", "goal"):
        if len(getattr(args, name)) != 2:
            raise ValueError(f"--{name} {','.join(f'{v:g}' for v in getattr(args, name))}: the five-bar's "
                             "point E takes X,Y (m); X,Y,PHI is a planar robot's pose (robot.kind: planar)")
    plant = load_params_file(args.plant_params) if args.plant_params else robot
    if getattr(plant, "kind", "five_bar") == "planar":
        raise ValueError(f"--plant-params {args.plant_params}: a planar robot's file (robot.kind: planar); "
                         f"the model {robot.name} is the five-bar")
    plant_file = args.plant_params or args.params          # the plant's joint sensors: its file's sensor.*
    sensor = load_sensor_settings(plant_file) if plant_file else None
    sc = scenario_from(args, args.start, args.goal)
    if sensor is not None and sensor.enabled and sc.control_rate is None:
        raise ValueError(f"{plant_file}: sensor noise/quantisation act on the state a sampled controller "
                         "reads; continuous PD reads the true state: add --control-rate HZ")
    settings = shaper_settings(args, robot)
    cfg = settings.config
    out = simulate_move(robot, sc, cfg, plant_robot=plant, refine_settings=settings.refine,
                        plant_sensor=sensor)
    r = out.main
    if args.trace:
        write_trace(r, args.trace)
    if args.plot:
        from bringup_scripts.plots import plot_run

        runs = {"unshaped": out.unshaped}
        if out.shaped is not None:
            runs[f"{cfg.family} ({cfg.modes}, {cfg.design})"] = out.shaped
        plot_run(runs, args.plot, title=f"{args.start} → {args.goal}, preset {robot.name}")
    if args.mechanism:
        _write_mechanism(args.mechanism, robot, out.unshaped, out.shaped,
                         f"{cfg.family} ({cfg.modes}, {cfg.design})",
                         f"{args.start} → {args.goal}, preset {robot.name}")
    if args.animate:
        _write_animation(args.animate, robot, out.unshaped, out.shaped,
                         f"{cfg.family} ({cfg.modes}, {cfg.design})",
                         f"{args.start} → {args.goal}, preset {robot.name}")
    if getattr(args, "record", None):
        from bringup_scripts.simulation.offline_recording import record_run

        record_run(out, args.record)
    m = out.result["metrics"]
    lines = [
        f"move {args.start} -> {args.goal}  ({robot.name}, {out.result['control']} PD, "
        f"{sc.integrator.method} dt={sc.integrator.dt:g} s, {sc.duration:g} s)",
        f"  final E            {fmt(r.ee[-1].tolist(), 5)} m (error {m['final_error_m']:.2e} m)",
        f"  overshoot θ1, θ2   {fmt(m['overshoot_pct'], 2)} %",
        f"  settling time (2%) {fmt(m['settling_time_s'])} s",
        f"  peak torque        {fmt(m['peak_torque'])} N m",
        f"  max |C(q)|         {m['max_constraint_residual_m']:.2e} m",
    ]
    if m["singularity_crossings"]:
        lines.append(
            "  singularity crossings: "
            + ", ".join(f"{e['kind']} at {e['t']:.4f} s" for e in m["singularity_crossings"])
        )
    return _finish(args, out, cfg, lines,
                   (args.trace, args.plot, args.mechanism, args.animate, getattr(args, "record", None)))


def _finish(args: argparse.Namespace, out, cfg, lines: list[str], files) -> int:
    """The outcome and shaper lines after a move's own (five-bar or planar), the files written,
    then the text or JSON; exit status 1 for a failed move."""
    from bringup_scripts.formatting import fmt

    m, oc = out.result["metrics"], out.outcome
    verdict = {"ok": "ok", "not_settled": "not settled", "failed": "FAILED"}[oc["verdict"]]
    lines = [*lines, f"  outcome            {verdict}: {oc['why']}"]
    if out.shaped is not None:
        sh = out.result["shaper"]
        # a PRE is a success only where the move ended on its goal: a failed one prints none
        pre = (f"PRE — (failed: {oc['why']})" if oc["failed"] else
               f"PRE {m['pre_pct']:.3f} %   PRV {fmt(m['prv_pct'], 2)} %"
               + (" (not settled)" if oc["verdict"] == "not_settled" else ""))
        lines += [
            f"  shaper {cfg.family}/{cfg.modes}/{cfg.design}/{cfg.profile}: {len(sh['times_s'])} impulses, "
            f"duration {m['shaper_duration_s']:.4f} s",
            f"  {pre}   unshaped overshoot {fmt(m['unshaped']['overshoot_pct'], 2)} %, "
            f"settling {fmt(m['unshaped']['settling_time_s'])} s",
        ]
    lines += [f"  wrote {f}" for f in files if f]
    emit(args, out.result, "\n".join(lines))
    if oc["failed"] and args.json:       # the text says it on its outcome line
        print(f"pkm simulate: the move failed: {oc['why']}", file=sys.stderr)
    return 1 if oc["failed"] else 0


# ----------------------------------------------------------------------------- a planar robot
def pose_from_args(values: tuple[float, ...], dof: int, name: str) -> tuple[float, ...]:
    """A command line's X,Y or X,Y,PHI (PHI in degrees) as the pose in m and rad; a ValueError
    naming the option when the count does not fit the robot's dof."""
    shown = ",".join(f"{v:g}" for v in values)
    if len(values) != dof:
        want = "X,Y (m)" if dof == 2 else "X,Y,PHI (m, m, degrees)"
        raise ValueError(f"--{name} {shown}: this robot has dof {dof}; give {want}")
    return tuple(values[:2]) + ((math.radians(values[2]),) if dof == 3 else ())


def _planar_plant_and_sensor(args: argparse.Namespace, desc):
    """The robot the plant simulates (--plant-params, a planar file of the same joints; default the
    model) and its joint sensors (sensor.* of the plant's file, one value or one per joint);
    one-line ValueErrors for the adaptive integrator, a five-bar plant file, sensors without a
    control rate."""
    from pkm_msgs_py.robot import load_params_file
    from pkm_plant.sensor import load_sensor_settings

    if args.integrator == "adaptive":
        raise ValueError("--integrator adaptive: the planar plant has the fixed-step methods "
                         "(ode3, rk4, ode5)")
    plant = None
    if args.plant_params:
        plant = load_params_file(args.plant_params)
        if getattr(plant, "kind", None) != "planar":
            raise ValueError(f"--plant-params {args.plant_params}: a five-bar's file; the model "
                             f"{desc.name} is a planar robot (robot.kind: planar)")
    plant_file = args.plant_params or args.params          # the plant's joint sensors: its file's sensor.*
    sensor = load_sensor_settings(plant_file) if plant_file else None
    if sensor is not None and sensor.enabled:
        sensor.per_joint(desc.n_joints)                    # one value, or one per joint: named if not
        if args.control_rate is None:
            raise ValueError(f"{plant_file}: sensor noise/quantisation act on the state a sampled controller "
                             "reads; continuous PD reads the true state: add --control-rate HZ")
    return plant, sensor


def _pose_text(p, dof: int) -> str:
    xy = f"({p[0]:.5g}, {p[1]:.5g}"
    return xy + (f", {math.degrees(p[2]):.4g}°)" if dof == 3 else ")")


def run_planar_command(args: argparse.Namespace, desc) -> int:
    from bringup_scripts.formatting import fmt
    from bringup_scripts.simulation.planar_runner import (PlanarScenario, simulate_planar_move,
                                                          write_planar_trace)
    from bringup_scripts.simulation.runner import Scenario
    from pkm_plant.planar_model import PlanarModel
    from pkm_shaper.planar_prediction import PLANAR_PREDICT_DT

    plant, sensor = _planar_plant_and_sensor(args, desc)
    model = PlanarModel(desc)
    start = pose_from_args(args.start, model.dof, "start")
    goal = pose_from_args(args.goal, model.dof, "goal")
    base: Scenario = scenario_from(args, start[:2], goal[:2])
    sc = PlanarScenario(start=start, goal=goal, duration=base.duration, control_rate=base.control_rate,
                        integrator=base.integrator, trace_rate=base.trace_rate)
    settings = shaper_settings(args, desc)
    cfg = settings.config
    refine_settings = dataclasses.replace(settings.refine, dt=PLANAR_PREDICT_DT)
    out = simulate_planar_move(model, sc, cfg, refine_settings=refine_settings, plant=plant, sensor=sensor)
    r = out.main
    dof = model.dof
    if args.trace:
        write_planar_trace(r, args.trace)
    if args.plot:
        from bringup_scripts.plots import plot_planar_run

        runs = {"unshaped": out.unshaped}
        if out.shaped is not None:
            runs[f"{cfg.family} ({cfg.modes}, {cfg.design})"] = out.shaped
        title = f"{_pose_text(start, dof)} → {_pose_text(goal, dof)}, {desc.name}"
        plot_planar_run(runs, args.plot, title=title)
    if args.mechanism:
        _write_mechanism(args.mechanism, desc, out.unshaped, out.shaped,
                         f"{cfg.family} ({cfg.modes}, {cfg.design})",
                         f"{_pose_text(start, dof)} → {_pose_text(goal, dof)}, {desc.name}")
    if args.animate:
        _write_animation(args.animate, desc, out.unshaped, out.shaped,
                         f"{cfg.family} ({cfg.modes}, {cfg.design})",
                         f"{_pose_text(start, dof)} → {_pose_text(goal, dof)}, {desc.name}")
    if getattr(args, "record", None):
        from bringup_scripts.simulation.planar_recording import record_planar_run

        record_planar_run(out, args.record, robot=desc,
                          sensor_flat=sensor.to_flat() if sensor is not None and sensor.enabled else None)
    m = out.result["metrics"]
    units = "/".join("N m" if k == "R" else "N" for k in desc.actuated_kinds)
    names = ", ".join(desc.actuated_names)
    final = r.pose[-1]
    err = f"error {m['final_error_m']:.2e} m" + (f", {m['final_phi_error_rad']:.2e} rad" if dof == 3 else "")
    ts = f"{fmt(m['settling_time_s'])} s" + (f" (φ {fmt(m['settling_time_phi_s'])} s)" if dof == 3 else "")
    lines = [
        f"move {_pose_text(start, dof)} -> {_pose_text(goal, dof)}  ({desc.name}, dof {dof}, "
        f"{out.result['control']} PD, {sc.integrator.method} dt={sc.integrator.dt:g} s, {sc.duration:g} s)",
        f"  final pose         {_pose_text(final, dof)} ({err})",
        f"  overshoot          {fmt(m['overshoot_pct'], 2)} % ({names})",
        f"  settling time (2%) {ts}",
        f"  peak effort        {fmt(m['peak_effort'])} ({units})",
        f"  max |C(q)|         {m['max_constraint_residual_m']:.2e} m",
        f"  min type-2 ratio   {m['min_type2_ratio']:.3f} (sigma ratio of A along the run)",
    ]
    return _finish(args, out, cfg, lines,
                   (args.trace, args.plot, args.mechanism, args.animate, getattr(args, "record", None)))
