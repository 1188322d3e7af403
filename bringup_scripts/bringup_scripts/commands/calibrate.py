"""``pkm calibrate --out TUNED.yaml``: excite the robot, record it, identify it, show what changed."""

from __future__ import annotations

import argparse

from bringup_scripts.commands.common import add_graph_args, add_robot_args, emit, integer, positive

NAME = "calibrate"
HELP = "excite a live graph (or the offline runner), identify the robot, write a tuned params file"
PARSER = {
    "description": "Drive the graph through an excitation plan (unshaped steps of several sizes and "
    "directions over the workspace, each left to decay), record it, run `pkm identify` on the "
    "recording and print the nominal vs the tuned model: poles at the visited points and the PRE "
    "of the default design on A, B and C. --offline --plant-params TRUE.yaml plays the robot "
    "with the offline runner instead. A planar robot (robot.kind: planar, e.g. --preset 3rrr): "
    "--offline only for now (the live graph of any description is being built); the excitation "
    "keeps every chain away from its singularities, the tuned file has the description's keys, "
    "and the refined design's PRE on the true robot is shown for the nominal and the tuned model. "
    "docs/identification.md."
}


#: Moves of a calibration plan.
_count = integer(4, 1000, "the plan needs 4..1000 moves")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="TUNED.yaml", help="params file to write (atomically)")
    add_robot_args(p)
    add_graph_args(p)
    p.add_argument("--offline", action="store_true", help="play the robot with the offline runner (no ROS)")
    p.add_argument("--plant-params", metavar="TRUE.yaml", default=None,
                   help="--offline: params file of the simulated robot (its robot and sensor sections)")
    p.add_argument("--moves", type=_count, default=24, help="excitation moves (default 24)")
    p.add_argument("--decay", type=positive, default=2.5, metavar="S",
                   help="graph time each move is left to decay, s (default 2.5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the plan's tie-breaks (default 0)")
    p.add_argument("--record", metavar="DIR", default=None,
                   help="where the recording goes (default: OUT's name + _recording beside it; must be new)")
    p.add_argument("--report", metavar="DIR", default=None,
                   help="also write the identification report into DIR")
    p.add_argument("--no-compare", action="store_true", help="skip the before/after PRE runs (poles only)")
    p.add_argument("--timeout", type=positive, default=900.0, metavar="S",
                   help="live: give up after S s of wall time (default 900)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from bringup_scripts.graph.calibration_live import run_live
    from bringup_scripts.identification import calibration as cal
    from bringup_scripts.identification.identify import identify_recordings
    from bringup_scripts.commands.common import load_robot
    from bringup_scripts.commands.identify import summary_lines

    out = Path(args.out)
    record = Path(args.record) if args.record else out.with_name(out.stem + "_recording")
    if record.exists() and (not record.is_dir() or any(record.iterdir())):
        raise ValueError(f"--record {record}: exists and is not empty; refusing to overwrite it")
    if args.plant_params and not args.offline:
        raise ValueError("--plant-params is for --offline (a live graph's plant has its own params file)")
    if args.offline and not args.plant_params:
        raise ValueError("--offline needs --plant-params TRUE.yaml: the robot the offline runner plays")
    nominal = load_robot(args)
    stream = sys.stderr if args.json else sys.stdout
    if getattr(nominal, "kind", "five_bar") == "planar":
        return _planar_offline(args, nominal, record, stream)

    def progress(i, n, goal):
        print(f"[pkm calibrate] move {i + 1}/{n}: unshaped step to ({goal[0]:.4f}, {goal[1]:.4f}), "
              f"{args.decay:g} s to decay", file=stream, flush=True)

    options = {"moves": args.moves, "decay_s": args.decay, "seed": args.seed}
    true = sensor = None
    if args.offline:
        from bringup_scripts.graph.bringup import read_params_file

        plant = read_params_file(args.plant_params, check_names=False)     # one parse: robot and sensors
        true, sensor = plant.robot, plant.sensor
        plan = cal.excitation_plan(nominal, **options)
        series = cal.run_offline(plan, true, sensor=sensor, progress=progress)
        cal.write_recording(series, record, true, namespace=args.namespace, sensor=sensor)
    else:
        plan, _ = run_live(nominal, record, options, namespace=args.namespace, domain_id=args.domain_id,
                               timeout_s=args.timeout, progress=progress,
                               say=lambda s: print(s, file=stream, flush=True))
    print(f"[pkm calibrate] recorded {plan.duration_s:g} s of excitation to {record}; identifying ...",
          file=stream, flush=True)
    ident, doc = identify_recordings([record], nominal, out, nominal_path=args.params, report_dir=args.report,
                                     namespace=args.namespace)
    points = cal.thin_points(plan.goals, 12)
    if args.no_compare:
        compare = cal.before_after(nominal, ident.tuned, points, true=true, sensor=sensor, trajectories={})
    else:
        compare = cal.before_after(nominal, ident.tuned, points, true=true, sensor=sensor,
                                   config=cal.default_design(args.params))
    doc.update({"plan": {"start": plan.start, "goals": plan.goals, "decay_s": plan.decay_s},
                "recording": str(record), "compare": compare})
    lines = summary_lines(ident, doc["files"]) + cal.before_after_lines(compare)
    lines.append(f"next: pkm up --params {out}" + (f"   or   pkm simulate --params {out} --plant-params "
                                                   f"{args.plant_params} ..." if args.plant_params else ""))
    from pkm_msgs_py.json_values import finite_or_none

    emit(args, finite_or_none(doc), "\n".join(lines))
    return 0


#: The moves the planar before/after measures the refined design's PRE on (start, goal; m, m,
#: rad) relative to the robot's home: a small and a large one (the public reference's).
PLANAR_COMPARE_MOVES = (((0.0, 0.0, 0.0), (0.02, -0.01, 0.05235987755982989)),
                        ((-0.05, -0.05, -0.12217304763960307), (0.05, 0.05, 0.12217304763960307)))


def _pose_text(p) -> str:
    import math

    xy = f"{p[0]:.3g}, {p[1]:.3g}"
    return f"({xy}, {math.degrees(p[2]):.3g} deg)" if len(p) == 3 else f"({xy})"


def _planar_offline(args: argparse.Namespace, nominal, record, stream) -> int:
    """`pkm calibrate --offline --plant-params TRUE.yaml` of a planar description."""
    from pathlib import Path

    from bringup_scripts.identification import planar_identify as pid
    from pkm_msgs_py.json_values import finite_or_none
    from pkm_msgs_py.robot import load_params_file
    from pkm_plant.sensor import load_sensor_settings

    if not args.offline:
        raise ValueError("pkm calibrate of a planar robot: --offline --plant-params TRUE.yaml only for now "
                         "(the live graph of any description is not there yet)")
    true = load_params_file(args.plant_params)
    if getattr(true, "kind", "five_bar") != "planar" or true.joint_names != nominal.joint_names:
        raise ValueError(f"--plant-params {args.plant_params}: not the same robot as the model (joints "
                         f"{getattr(true, 'joint_names', 'of a five-bar')} vs {nominal.joint_names})")
    sensor = load_sensor_settings(args.plant_params)
    plan = pid.excitation_plan(nominal, moves=args.moves, decay_s=args.decay, seed=args.seed)
    print(f"[pkm calibrate] {len(plan.goals)} unshaped steps of {nominal.name}, {args.decay:g} s each, on "
          f"{true.name} (its sensor.* settings: {sensor.to_flat()}) ...", file=stream, flush=True)
    series, run = pid.run_excitation(plan, true, nominal, control_rate=1000.0, sensor=sensor)
    record = Path(record)
    record.mkdir(parents=True, exist_ok=True)
    trace = record / "excitation.csv"
    pid.write_series_csv(series, nominal, trace)
    print(f"[pkm calibrate] recorded {plan.duration_s:g} s of excitation to {trace}; identifying ...",
          file=stream, flush=True)
    ident = pid.identify_planar([series], nominal, name=f"{nominal.name}-tuned")
    out = pid.write_planar_params(ident, args.out, args.params, args.params or f"preset {args.preset}")
    poses = pid.spread_poses(nominal, 6)
    before, after = pid.pole_errors(nominal, true, poses), pid.pole_errors(ident.tuned, true, poses)
    lines = ident.lines() + [
        f"poles at {len(poses)} poses, against the true robot's: nominal model f "
        f"{100 * before['max_df']:.3g} %, zeta {100 * before['max_dzeta']:.3g} %; tuned model f "
        f"{100 * after['max_df']:.3g} %, "
        f"zeta {100 * after['max_dzeta']:.3g} % (largest relative errors)"]
    compare = []
    if not args.no_compare:
        home = nominal.home
        for a, b in PLANAR_COMPARE_MOVES:
            start = tuple(h + v for h, v in zip(home, a[:nominal.dof]))
            goal = tuple(h + v for h, v in zip(home, b[:nominal.dof]))
            row = {"start": start, "goal": goal}
            for key, model in (("nominal", nominal), ("tuned", ident.tuned), ("true", true)):
                row[f"pre_pct_{key}"] = pid.refined_pre(model, true, start, goal)["pre_pct"]
            compare.append(row)
            lines.append(f"  refined design on the true robot, move {_pose_text(start)} -> "
                         f"{_pose_text(goal)}: PRE designed on the nominal model "
                         f"{row['pre_pct_nominal']:.3g} %, on the tuned model {row['pre_pct_tuned']:.3g} % "
                         f"(on the true robot's own description {row['pre_pct_true']:.3g} %)")
    doc = ident.to_dict()
    doc.update({"files": [str(out), str(trace)], "plan": {"start": plan.start, "goals": plan.goals,
                                                           "decay_s": plan.decay_s},
                "poles": {"poses": poses, "nominal": before, "tuned": after}, "compare": compare})
    if args.report:
        doc["files"] += pid.write_report_folder(args.report, finite_or_none(doc), "Calibration", lines)
    lines += [f"  wrote {f}" for f in doc["files"]] + [f"next: pkm simulate --params {out} ..."]
    from bringup_scripts.commands.common import emit as _emit

    _emit(args, finite_or_none(doc), "\n".join(lines))
    return 0
