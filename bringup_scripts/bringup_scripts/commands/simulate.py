"""``pkm simulate``: one move offline (unshaped or shaped), its metrics, trace, plot, recording."""

from __future__ import annotations

import argparse

from bringup_scripts.commands.common import (STAGES, add_budget_args, add_sim_args, check_budget, emit,
                                             load_robot, point, positive, scenario_from, shaper_settings)

NAME = "simulate"
HELP = "simulate one move offline (unshaped or shaped)"
PARSER = {
    "description": "Simulate a move of E from --start to --goal with PD control, "
    "optionally shaped; print metrics, write a trace/plot."
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--start", type=point, required=True, metavar="X,Y", help="start point of E (m)")
    p.add_argument("--goal", type=point, required=True, metavar="X,Y", help="goal point of E (m)")
    add_sim_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--trace", metavar="FILE.csv", help="write the time series as CSV")
    p.add_argument("--trace-rate", type=positive, default=1000.0, metavar="HZ",
                   help="sample rate of the trace in Hz (default 1000)")
    p.add_argument("--plot", metavar="FILE.png", help="write a PNG of angles, path, torques, energy")
    p.add_argument("--record", metavar="DIR", help="also write the run as a rosbag2/MCAP recording")
    add_budget_args(p)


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
    robot = load_robot(args)
    plant = load_params_file(args.plant_params) if args.plant_params else robot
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
    oc = out.outcome
    verdict = {"ok": "ok", "not_settled": "not settled", "failed": "FAILED"}[oc["verdict"]]
    lines.append(f"  outcome            {verdict}: {oc['why']}")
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
    for f in (args.trace, args.plot, getattr(args, "record", None)):
        if f:
            lines.append(f"  wrote {f}")
    emit(args, out.result, "\n".join(lines))
    if oc["failed"] and args.json:       # the text says it on its outcome line
        import sys

        print(f"pkm simulate: the move failed: {oc['why']}", file=sys.stderr)
    return 1 if oc["failed"] else 0
