"""``pkm study table|map|geometry|robustness|vs-trajectory``: the paper's studies and ours.

Each study is a function of bringup_scripts.studies; this module holds their options and
what they print.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from bringup_scripts.commands.common import (add_budget_args, add_engine_args, add_robot_args, cap_workers,
                                             check_budget, execution_from, load_robot, point_or_pose)

NAME = "study"
HELP = "the paper's studies: table, map, robustness, vs-trajectory"
PARSER = {"description": "Reproduce and extend the paper's studies; results go to --out."}


def _docstring(study: str) -> str:
    """The docstring of the study module studies/<study>.py, read without importing it (or its
    package: scipy and numba take seconds)."""
    import ast

    import bringup_scripts

    path = Path(bringup_scripts.__file__).parent / "studies" / f"{study}.py"
    return ast.get_docstring(ast.parse(path.read_text())) or ""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from pkm_shaper.names import FAMILIES

    SHAPERS = FAMILIES[1:]              # the shaper table's names, without importing it

    ss = p.add_subparsers(dest="study", metavar="STUDY")
    ss.required = True

    t = _study_parser(
        ss,
        "table",
        "Table II: every design x modes x family on A, B, C",
        "Every design (initial/mean/final/scheduled/swept) x modes (low/high/all) x "
        "shaper family on trajectories A, B and C, plus the unshaped baseline: "
        "overshoot, torque ratio, settling, PRE, PRV, common-time energy, delay.",
    )
    t.add_argument("--moves", default=None,
                   help="comma-separated trajectories (default A,B,C; the five-bar's)")
    t.add_argument("--start", type=point_or_pose, default=None, metavar="X,Y[,PHI_DEG]",
                   help="planar robots: the move's start pose, x, y in m and the platform angle in DEGREES "
                   "(default: home); the five-bar takes --moves")
    t.add_argument("--goal", type=point_or_pose, default=None, metavar="X,Y[,PHI_DEG]",
                   help="planar robots: the move's goal pose, as --start (default: home moved by 0.05 m, "
                   "0.03 m and 8 degrees)")
    t.add_argument("--duration", type=_positive, default=None, metavar="S",
                   help="planar robots: simulated seconds of every run (default max(4, 1.1 T_c + 2))")
    t.add_argument("--families", default=",".join(SHAPERS), help="comma-separated shaper families")
    t.add_argument("--profiles", default="step", help="comma-separated profiles (step, multistep:N, ramp:T)")
    t.add_argument(
        "--reference",
        action="store_true",
        help="integrate with the paper's ode3 at 1e-4 s instead of RK4 at 1e-3 s (the default "
        "here: < 1e-6 rad from it, PRE within 0.002 pp, about 6x faster)",
    )
    add_engine_args(t, default_workers=1)
    add_budget_args(t)
    t.add_argument("--no-plots", action="store_true", help="skip the response plots")
    t.add_argument("--json", action="store_true", help="print the summary as JSON")

    for name, help_, description, grid, grid_help in (
        ("map", "modal map of the workspace (Fig. 5) with singularity loci",
         "Natural frequency and damping of both modes over the workspace of the "
         "working mode, singularity loci, conditioning, and trajectories A, B, C. A planar robot "
         "(robot.kind: planar, e.g. --preset 3rrr): slices of the platform's (x, y) at fixed platform "
         "angles (--phi, degrees), each with the lowest mode's frequency and damping and the type-2 "
         "ratio, the singularity loci (type-2 ratio and type-1 margin at the robot's limits, det A = 0) "
         "and the cells out of reach masked; map.png, map.npz, map.csv, map.json in --out.",
         None, "grid points per axis (default 200; a planar robot's slices 100)"),
        ("geometry", "sweep link lengths and working modes: conditioning along A, B, C",
         "Why the preset's lengths and working mode: for L1, L2 in [0.5, 1.5] m and all "
         "four working modes, the worst sigma_min/sigma_max of the platform Jacobian "
         "along the lines of A, B and C (0 where a line changes assembly mode).",
         41, "lengths per axis (default 41)"),
    ):
        g = _study_parser(ss, name, help_, description)
        g.add_argument("--grid", type=int, default=grid, help=grid_help)
        if name == "map":
            g.add_argument("--phi", type=_number, nargs="+", default=None, metavar="DEG",
                           help="planar robots of dof 3: the slices' platform angles in DEGREES "
                           "(default -10 0 10)")
            g.add_argument("--box", type=_box, default=None, metavar="X0,X1,Y0,Y1",
                           help="planar robots: the slices' x, y range in m (default: the bounding box of "
                           "the poses reachable at any of the angles)")
        add_engine_args(g, default_workers=1)
        g.add_argument("--json", action="store_true", help="print the summary as JSON")

    doc = _docstring("robustness").strip()
    r = ss.add_parser("robustness", help=doc.splitlines()[0], description=doc)
    add_robot_args(r)
    add_robustness_arguments(r)
    r.set_defaults(move=None)          # B for the five-bar; a planar robot takes --pose instead
    r.add_argument("--pose", type=point_or_pose, default=None, metavar="X,Y[,PHI_DEG]",
                   help="planar robots: the pose whose modes are studied, x, y in m and the platform angle "
                   "in DEGREES (default: the home pose); the five-bar takes --move")
    r.add_argument(
        "--refined",
        action="store_true",
        help="also: the refined ZV (designed on the nominal model) against mean ZV on "
        "the perturbed robots of trajectories B and C (200 samples each); a planar robot: on its move "
        "--start/--goal (--move-runs samples)",
    )
    r.add_argument("--start", type=point_or_pose, default=None, metavar="X,Y[,PHI_DEG]",
                   help="planar robots, --refined: the move's start pose, x, y in m and the platform "
                   "angle in DEGREES (default: home)")
    r.add_argument("--goal", type=point_or_pose, default=None, metavar="X,Y[,PHI_DEG]",
                   help="planar robots, --refined: the goal pose, as --start (default: home moved by 0.05 m, "
                   "0.03 m and 8 degrees)")
    r.add_argument("--move-runs", type=int, default=50, metavar="N",
                   help="planar robots, --refined: perturbed robots the move is simulated on (default 50)")

    doc = _docstring("vs_trajectory").strip()
    v = ss.add_parser("vs-trajectory", help=doc.splitlines()[0], description=doc)
    add_robot_args(v)
    add_vs_trajectory_arguments(v)


def _study_parser(ss, name: str, help_: str, description: str) -> argparse.ArgumentParser:
    """A study's parser with the robot options and --out (default results/NAME)."""
    p = ss.add_parser(name, help=help_, description=description)
    add_robot_args(p)
    p.add_argument("--out", default=f"results/{name}", help=f"output folder (default results/{name})")
    return p


def run(args: argparse.Namespace) -> int:
    """Run the study named on the command line."""
    studies = {"table": run_table, "map": run_map, "geometry": run_geometry, "robustness": run_robustness,
               "vs-trajectory": run_vs_trajectory}
    return studies[args.study](args)


# ----------------------------------------------------------------------------- table, map, geometry
def run_table(args: argparse.Namespace) -> int:
    from bringup_scripts.studies.workspace import STUDY_SETTINGS
    from bringup_scripts.simulation.trajectories import TRAJECTORIES
    from bringup_scripts.studies.table import design_label
    from bringup_scripts.studies.table import run_table as table
    from pkm_plant.integrators import IntegratorSettings
    from pkm_shaper.shapers import SHAPERS

    robot = load_robot(args)
    if getattr(robot, "kind", "five_bar") == "planar":
        return run_planar_table(args, robot)
    for opt in ("start", "goal", "duration"):
        if getattr(args, opt) is not None:
            raise ValueError(f"--{opt}: robot {robot.name!r} is the five-bar; its table runs the "
                             "trajectories of --moves A,B,C")
    moves = tuple(m.strip() for m in (args.moves or "A,B,C").split(","))
    for m in moves:
        if m not in TRAJECTORIES:
            raise ValueError(f"--moves: {m!r} is not one of {', '.join(TRAJECTORIES)}")
    fams = tuple(f.strip() for f in args.families.split(","))
    for f in fams:
        if f not in SHAPERS:
            raise ValueError(f"--families: {f!r} is not one of {', '.join(SHAPERS)}")
    settings = IntegratorSettings() if args.reference else STUDY_SETTINGS
    profiles = tuple(args.profiles.split(","))
    ex = execution_from(args)
    check_budget(args, *table_estimate(len(moves), len(fams), len(profiles), settings.dt))
    doc = table(
        robot,
        Path(args.out),
        moves,
        fams,
        profiles=profiles,
        settings=settings,
        workers=ex.workers,
        scheduler=ex.scheduler,
        chunk_size=ex.chunk_size,
        plots=not args.no_plots,
    )
    if args.json:
        print(json.dumps(doc["summary"], default=str))
    else:
        print(f"{doc['runs']} runs ({doc['runs'] - len(moves)} shaped, {len(moves)} unshaped baselines) "
              f"in {doc['wall_s']:.1f} s")
        for mv, s in doc["summary"].items():
            r = s["best_meeting_target"] if s["target_met"] else s["lowest_pre"]
            if r is None:
                print(f"  {mv}: target not met: no design ended on the goal")
                continue
            tag = "target met" if s["target_met"] else "target not met; lowest PRE"
            print(f"  {mv}: {tag}: {design_label(r)} PRE {r['pre_pct']:.2f} %, delay {r['delay_s']:.3f} s")
        failed = [r for r in doc["rows"] if r.get("outcome") == "failed"]
        if failed:
            names = ", ".join(f"{design_label(r)} on {r['move']}" for r in failed[:5])
            print(f"  {len(failed)} move{'s' if len(failed) > 1 else ''} ended off the goal or in other "
                  f"modes (no success; listed in table.md): {names}" + (", ..." if len(failed) > 5 else ""))
        print(
            f"wrote {args.out}/table.md, table.csv, table.json"
            + ("" if args.no_plots else ", response_*.png")
        )
    return 0


def _positive(text: str) -> float:
    from bringup_scripts.commands.common import positive

    return positive(text)


def pose_option(values: tuple[float, ...] | None, dof: int, name: str,
                robot: str) -> tuple[float, ...] | None:
    """A command line's X,Y[,PHI_DEG] as a pose in m and rad; ValueError naming the option when the
    count does not fit the robot's dof."""
    if values is None:
        return None
    if len(values) != dof:
        raise ValueError(f"--{name} {','.join(f'{v:g}' for v in values)}: robot {robot!r} has dof {dof}: "
                         "expected " + ("X,Y (m)" if dof == 2 else "X,Y,PHI_DEG (m, m, degrees)"))
    return tuple(values[:2]) + ((math.radians(values[2]),) if dof == 3 else ())


def run_planar_table(args: argparse.Namespace, robot) -> int:
    """``pkm study table`` of a planar description: every family x modes x design on one move."""
    from bringup_scripts.studies.planar_table import label, run_planar_table as planar_table
    from pkm_plant.integrators import IntegratorSettings
    from pkm_shaper.shapers import SHAPERS

    if args.moves is not None:
        raise ValueError(f"--moves {args.moves}: the trajectories A, B, C are the five-bar's; a planar robot "
                         "takes --start X,Y[,PHI_DEG] --goal X,Y[,PHI_DEG]")
    start = pose_option(args.start, robot.dof, "start", robot.name)
    goal = pose_option(args.goal, robot.dof, "goal", robot.name)
    fams = tuple(f.strip() for f in args.families.split(","))
    for f in fams:
        if f not in SHAPERS:
            raise ValueError(f"--families: {f!r} is not one of {', '.join(SHAPERS)}")
    profiles = tuple(args.profiles.split(","))
    settings = IntegratorSettings() if args.reference else None      # the paper's ode3 at 1e-4 s
    check_budget(args, *table_estimate(1, len(fams), len(profiles), 1e-4 if args.reference else 1e-3))
    doc = planar_table(robot, Path(args.out), start, goal, fams, profiles=profiles, settings=settings,
                       duration=args.duration, execution=execution_from(args), plots=not args.no_plots)
    if args.json:
        print(json.dumps(doc["summary"], default=str))
        return 0
    print(f"{doc['runs']} runs of {robot.name} in {doc['wall_s']:.1f} s ({doc['execution']})")
    s = doc["summary"]
    for name in ("mean_zv", "refined_zv"):
        r = s[name]
        if r is not None:
            print(f"  {label(r)}: PRE {r['pre_pct']:.3f} %, delay {r['delay_s']:.3f} s, {r['outcome']}")
    r = s["best_meeting_target"] if s["target_met"] else s["lowest_pre"]
    if r is not None:
        tag = "target met" if s["target_met"] else "target not met; lowest PRE"
        print(f"  {tag}: {label(r)} PRE {r['pre_pct']:.3f} %, delay {r['delay_s']:.3f} s")
    print("wrote " + ", ".join(doc["files"].values()))
    return 0


#: Simulated seconds per run the estimates assume: a table run lasts max(6, 1.1 T_c + 2) s,
#: a robustness run the longest shaper + 2 s; 10 s bounds both for the paper's moves.
RUN_SECONDS = 10.0


def table_estimate(moves: int, families: int, profiles: int, dt: float) -> tuple[float, str]:
    """Integrator steps of the table study (an upper estimate) and how it is made."""
    from bringup_scripts.studies.table import LINEAR_DESIGNS
    from pkm_shaper.planning import MODE_SETS

    runs = moves * (families * len(MODE_SETS) * len(LINEAR_DESIGNS) * profiles + 2)
    return runs * RUN_SECONDS / dt, f"{runs} runs x up to {RUN_SECONDS:g} s / dt {dt:g} s"


def robustness_estimate(runs: int, families: int, dt: float) -> tuple[float, str]:
    """Integrator steps of the robustness study's Monte Carlo (an upper estimate) and how."""
    n = runs * (1 + families)
    return n * RUN_SECONDS / dt, (f"{runs} samples x {1 + families} runs x up to {RUN_SECONDS:g} s "
                                  f"/ dt {dt:g} s")


def _grid_study(args: argparse.Namespace, study, lo: int, hi: int) -> dict | None:
    """Run a study on a grid of --grid points per axis (lo..hi); with --json print its
    document and return None, else return the document."""
    if not lo <= args.grid <= hi:
        raise ValueError(f"--grid {args.grid}: expected {lo}..{hi}")
    doc = study(load_robot(args), Path(args.out), args.grid, execution=execution_from(args))
    if args.json:
        print(json.dumps(doc))
        return None
    return doc


def _number(text: str) -> float:
    from bringup_scripts.commands.common import number

    return number(text)


def _box(text: str) -> tuple[float, float, float, float]:
    parts = text.replace(" ", "").split(",")
    try:
        if len(parts) != 4:
            raise ValueError
        box = tuple(float(v) for v in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a box X0,X1,Y0,Y1 (four numbers in m)") from None
    if not all(math.isfinite(v) for v in box) or not (box[1] > box[0] and box[3] > box[2]):
        raise argparse.ArgumentTypeError(f"{text!r}: expected finite X0 < X1 and Y0 < Y1 (m)")
    return box


def run_planar_map(args: argparse.Namespace, robot) -> int:
    """``pkm study map`` of a planar description: slices at fixed platform angles."""
    from bringup_scripts.studies.planar_map import DEFAULT_GRID, run_planar_map as planar_map
    from bringup_scripts.studies.workspace import Progress

    n = DEFAULT_GRID if args.grid is None else args.grid
    if not 10 <= n <= 2000:
        raise ValueError(f"--grid {n}: expected 10..2000")
    bar = None

    def progress(done, total):
        nonlocal bar
        if bar is None:
            bar = Progress(total, "study map: slices")
        if done:
            bar.update(done - bar.n)

    doc = planar_map(robot, Path(args.out), n, args.phi, args.box, progress=progress)
    if args.json:
        print(json.dumps(doc))
        return 0
    box, ns = doc["box_m"], len(doc["slices"])
    print(f"{n}x{n} x {ns} slice{'s' if ns > 1 else ''} in {doc['wall_s']:.2f} s over "
          f"x {box[0]:.3f}..{box[1]:.3f}, y {box[2]:.3f}..{box[3]:.3f} m")
    lim = doc["limits"]
    for s in doc["slices"]:
        angle = "" if s["phi_deg"] is None else f"φ = {s['phi_deg']:g} deg: "
        if not s["reachable_cells"]:
            print(f"  {angle}no cell reachable")
            continue
        fl, zl = s[f"f_{doc['modes'][0]}_range"], s[f"zeta_{doc['modes'][0]}_range"]
        modes = (f"lowest mode {fl[0]:.3f}-{fl[1]:.3f} Hz, ζ {zl[0]:.4f}-{zl[1]:.4f}" if fl else
                 "no cell with every mode")
        print(f"  {angle}{s['reachable_cells']}/{s['cells']} cells reachable, {modes}; type-2 ratio min "
              f"{s['min_A_sigma_ratio']:.3g} ({s['type2_below_limit_cells']} cells < "
              f"{lim['min_type2_ratio']:g}), type-1 margin min {s['min_B_min_abs_normalised']:.3g} "
              f"({s['type1_below_limit_cells']} cells < {lim['min_type1']:g})")
    print("wrote " + ", ".join(doc["files"].values()))
    return 0


def run_map(args: argparse.Namespace) -> int:
    from bringup_scripts.studies.workspace import run_map as modal_map

    robot = load_robot(args)
    if getattr(robot, "kind", "five_bar") == "planar":
        return run_planar_map(args, robot)
    for opt, v in (("--phi", args.phi), ("--box", args.box)):
        if v is not None:
            raise ValueError(f"{opt}: robot {robot.name!r} is the five-bar; {opt} slices a planar robot "
                             "(robot.kind: planar)")
    if args.grid is None:
        args.grid = 200
    doc = _grid_study(args, modal_map, 10, 2000)
    if doc is not None:
        print(f"{args.grid}x{args.grid} map in {doc['wall_s']:.2f} s -> {doc['png']}")
        for name, ln in doc["lines"].items():
            print(
                f"  {name}: low mode {ln['f_low_range'][0]:.3f}-{ln['f_low_range'][1]:.3f} Hz, high "
                f"{ln['f_high_range'][0]:.3f}-{ln['f_high_range'][1]:.3f} Hz, min σmin/σmax "
                f"{ln['min_jacobian_ratio']:.3f}, one assembly mode: {ln['assembly_mode_constant']}"
            )
    return 0


def run_geometry(args: argparse.Namespace) -> int:
    from bringup_scripts.studies.workspace import run_geometry as geometry

    doc = _grid_study(args, geometry, 3, 201)
    if doc is not None:
        print(
            f"{args.grid}x{args.grid} lengths x 4 working modes in {doc['wall_s']:.1f} s -> {doc['png']}"
        )
        for mode, b in doc["best_per_mode"].items():
            print(
                f"  mode {mode}: best L1 = {b['L1']:.3f}, L2 = {b['L2']:.3f} m, worst σmin/σmax "
                f"{b['worst_jacobian_ratio']:.3f}; preset lengths: {doc['preset'][mode]}"
            )
    return 0


# ----------------------------------------------------------------------------- robustness
def add_robustness_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``pkm study robustness`` (the robot options --preset/--params are the caller's)."""
    from bringup_scripts.studies.robustness import DEFAULT_FAMILIES
    from bringup_scripts.simulation.trajectories import TRAJECTORIES

    parser.add_argument("--out", default="results/robustness",
                        help="output folder (default results/robustness)")
    parser.add_argument("--runs", type=int, default=1000, help="Monte Carlo samples (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the samples (default 0)")
    parser.add_argument("--families", default=",".join(DEFAULT_FAMILIES),
                        help=f"comma-separated shaper families (default {','.join(DEFAULT_FAMILIES)})")
    parser.add_argument("--move", default="B", choices=tuple(TRAJECTORIES), help="trajectory (default B)")
    parser.add_argument("--perturbation", type=float, default=0.1,
                        help="half-width p of the factor U(1-p, 1+p) on m1, m2, J1, J2, mp (default 0.1)")
    add_engine_args(parser, threads=True)
    add_budget_args(parser)
    parser.add_argument("--no-integrator-check", action="store_true",
                        help="skip the check of the Monte Carlo's ode5 step against ode3 at 0.1 ms")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def robustness_study(args: argparse.Namespace, robot) -> int:
    """Run the robustness study from parsed ``args``; prints a summary (or JSON); the exit status."""
    from bringup_scripts.studies.robustness import band_width_text, run_robustness as robustness
    from bringup_scripts.studies.workspace import Progress
    from bringup_scripts.formatting import fmt
    from pkm_msgs_py.json_values import finite_or_none, json_default
    from pkm_shaper.shapers import SHAPERS

    from bringup_scripts.studies.robustness import FAST

    families = tuple(f.strip() for f in args.families.split(",") if f.strip())
    ex = execution_from(args)
    if 1 <= args.runs <= 1_000_000:   # outside, the study's own check names the bad value
        check_budget(args, *robustness_estimate(args.runs, len(families), FAST.dt))
    bar = None

    def progress(done, total):
        nonlocal bar
        if bar is None:
            bar = Progress(total, "study robustness")
        bar.update(done - bar.n)

    doc = robustness(robot, args.out, n_runs=args.runs, seed=args.seed, families=families, move=args.move,
                     perturbation=args.perturbation, progress=progress, workers=ex.workers,
                     scheduler=ex.scheduler, chunk_size=ex.chunk_size, threads=ex.threads,
                     check_integrator=not args.no_integrator_check)
    if args.json:
        out = {k: v for k, v in doc.items() if k not in ("samples", "factors")}
        print(json.dumps(finite_or_none(out), default=json_default))
        return 0
    mc, ic = doc["monte_carlo"], doc["integrator_check"]
    print(f"{doc['config']['n_runs']} samples, {mc['runs']} runs ({mc['integrator']['method']} "
          f"dt={mc['integrator']['dt']:g} s) in {mc['wall_s']:.1f} s; study {doc['wall_s']:.1f} s; "
          f"integrator check max {ic['max_angle_error_rad']:.1e} rad")
    for fam in doc["config"]["families"]:
        s, w = doc["summary"][fam], doc["sensitivity"]["widths"][fam]
        print(f"  {SHAPERS[fam].label:10s} width(5%) {band_width_text(w['multi_low']):>5s} % | PRE nominal "
              f"{fmt(s['nominal']['pre_pct'], 3)} median {fmt(s['pre_pct']['median'], 3)} p90 "
              f"{fmt(s['pre_pct']['p90'], 3)} max {fmt(s['pre_pct']['max'], 3)} % | residual vib. max "
              f"{fmt(s['rv_m']['max'], 3, 1e3)} mm")
    print("wrote " + ", ".join(doc["files"].values()))
    return 0


def run_planar_robustness(args: argparse.Namespace, robot) -> int:
    """``pkm study robustness`` of a planar description: the modes' sensitivity (no simulation)."""
    from bringup_scripts.studies.planar_robustness import run_planar_robustness as planar_robustness
    from bringup_scripts.studies.workspace import Progress

    if args.move is not None:
        raise ValueError(f"--move {args.move}: the trajectories A, B, C are the five-bar's; a planar robot "
                         "takes --pose X,Y[,PHI_DEG] (its modes) and --refined --start/--goal X,Y[,PHI_DEG] "
                         "(its simulated move)")
    if not args.refined:
        for opt in ("start", "goal"):
            if getattr(args, opt) is not None:
                raise ValueError(f"--{opt}: the simulated move of a planar robot's study comes with "
                                 "--refined")
    start = pose_option(args.start, robot.dof, "start", robot.name)
    goal = pose_option(args.goal, robot.dof, "goal", robot.name)
    pose = None
    if args.pose is not None:
        if len(args.pose) != robot.dof:
            raise ValueError(f"--pose {','.join(f'{v:g}' for v in args.pose)}: robot {robot.name!r} has dof "
                             f"{robot.dof}: expected " + ("X,Y" if robot.dof == 2 else "X,Y,PHI_DEG"))
        pose = args.pose[:2] + ((math.radians(args.pose[2]),) if robot.dof == 3 else ())
    families = tuple(f.strip() for f in args.families.split(",") if f.strip())
    bar = None

    def progress(done, total):
        nonlocal bar
        if bar is None:
            bar = Progress(total, "study robustness: samples")
        if done:
            bar.update(done - bar.n)

    doc = planar_robustness(robot, args.out, pose, n_runs=args.runs, seed=args.seed,
                            perturbation=args.perturbation, families=families, progress=progress)
    if args.json:           # one object: the modes' document and, with --refined, "refined"
        if args.refined:
            res = planar_refined(args, robot, start, goal, quiet=True)
            doc["refined"] = {k: v for k, v in res.items() if k != "samples"}
        print(json.dumps(doc))
        return 0
    print(f"{robot.name} at pose {[round(v, 6) for v in doc['pose']]}: {doc['config']['n_runs']} samples in "
          f"{doc['wall_s']:.1f} s; nominal " + ", ".join(f"{m['label']} {m['f_hz']:.4f} Hz ζ {m['zeta']:.4f}"
                                                         for m in doc["nominal_modes"]))
    for lab, st in doc["monte_carlo"]["f_rel_change"].items():
        print(f"  {lab:4s} f change {100 * st['min']:+.2f} .. {100 * st['max']:+.2f} % "
              f"(±{100 * args.perturbation:g} % on every mass and inertia)")
    for fam, st in doc["summary"].items():
        v = st["worst_V"]
        print(f"  {fam:4s} nominal multi-mode shaper: V at the perturbed modes median {v['median']:.4f}, "
              f"max {v['max']:.4f}; {st['within_v_tol_pct']:.1f} % of samples within V <= "
              f"{doc['config']['v_tol']:g}")
    if not args.refined:
        print(f"  not done without --refined: {doc['not_done']}")
    print("wrote " + ", ".join(doc["files"].values()))
    if args.refined:
        planar_refined(args, robot, start, goal)
    return 0


def planar_refined(args: argparse.Namespace, robot, start, goal, quiet: bool = False) -> dict:
    """``--refined`` of a planar robot: mean and refined ZV designed on the nominal model, run on
    perturbed robots (bringup_scripts.studies.planar_refine); writes refined.json, refined.md,
    prints the table unless ``quiet``; returns the result."""
    from bringup_scripts.studies.planar_refine import planar_refined_monte_carlo
    from bringup_scripts.studies.planar_table import default_move

    if start is None and goal is None:
        start, goal = default_move(robot)
    elif start is None:
        start = tuple(robot.home)
    elif goal is None:
        raise ValueError("--goal: missing (give --start and --goal, --goal alone, or neither for the "
                         "default move)")
    ex = execution_from(args)
    if ex.threads:      # the refined design and the runs' Python loop hold the GIL: processes
        from bringup_scripts.studies.engine import Execution

        ex = Execution(workers=cap_workers(args, 2), chunk_size=ex.chunk_size)
    res = planar_refined_monte_carlo(robot, start, goal, args.move_runs, args.seed, args.perturbation,
                                     execution=ex)
    out_dir = Path(args.out)
    (out_dir / "refined.json").write_text(json.dumps(res, indent=1))
    fmt = lambda v: "—" if v is None else f"{v:.3f}"  # noqa: E731
    lines = [f"{robot.name}: {res['n_runs']} robots (±{100 * args.perturbation:g} % on every mass and "
             f"inertia, seed {args.seed}) in {res['wall_s']:.1f} s",
             "| design | nominal PRE [%] | median PRE [%] | p90 [%] | max [%] | PRV median / max [%] "
             "| failed |",
             "|---|---|---|---|---|---|---|"]
    for name in ("refined", "mean_zv"):
        r = res[name]
        lines.append(f"| {name} | {fmt(r['nominal_pre_pct'])} | {fmt(r['median_pre_pct'])} | "
                     f"{fmt(r['p90_pre_pct'])} | {fmt(r['max_pre_pct'])} | {fmt(r['median_prv_pct'])} / "
                     f"{fmt(r['max_prv_pct'])} | {r['failed']} |")
    (out_dir / "refined.md").write_text("\n".join(lines) + "\n")
    if not quiet:
        print("\n".join(lines))
    return res


def run_robustness(args: argparse.Namespace) -> int:
    """``pkm study robustness [--refined]``."""
    robot = load_robot(args)
    if getattr(robot, "kind", "five_bar") == "planar":
        return run_planar_robustness(args, robot)
    if args.pose is not None:
        raise ValueError(f"--pose: robot {robot.name!r} is the five-bar; it takes --move A|B|C")
    if args.move is None:
        args.move = "B"
    rc = robustness_study(args, robot)
    if rc or not args.refined:
        return rc
    from bringup_scripts.studies.refine import refined_monte_carlo

    out_dir = Path(args.out)
    ex = execution_from(args)
    if ex.threads:      # the refined designs are Python (the GIL): processes, as the other studies
        from bringup_scripts.studies.engine import Execution

        ex = Execution(workers=cap_workers(args, 2), chunk_size=ex.chunk_size)
    res = {mv: refined_monte_carlo(robot, mv, 200, args.seed, args.perturbation, execution=ex)
           for mv in ("B", "C")}
    (out_dir / "refined.json").write_text(json.dumps(res, indent=1))
    lines = ["| move | design | median PRE [%] | p90 [%] | max [%] |", "|---|---|---|---|---|"]
    for mv, r in res.items():
        for name in ("refined", "mean_zv"):
            lines.append(
                f"| {mv} | {name} | {r[name]['median_pre_pct']:.3f} | {r[name]['p90_pre_pct']:.3f} | "
                f"{r[name]['max_pre_pct']:.3f} |"
            )
    (out_dir / "refined.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


# ----------------------------------------------------------------------------- vs-trajectory
def add_vs_trajectory_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``pkm study vs-trajectory`` (the robot options are the caller's)."""
    parser.add_argument("--out", default="results/vs_trajectory",
                        help="output folder (default results/vs_trajectory)")
    parser.add_argument("--moves", default="A,B,C", help="comma-separated trajectories (default A,B,C)")
    parser.add_argument("--fast", action="store_true", help="RK4 at 1e-3 s instead of ode3 at 1e-4 s")
    add_engine_args(parser, default_workers=1)
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")


def vs_trajectory_study(args: argparse.Namespace, robot) -> int:
    """Run the study from parsed ``args``; prints a table (or JSON); the exit status."""
    from bringup_scripts.studies.vs_trajectory import run_vs_trajectory as vs_trajectory
    from bringup_scripts.formatting import fmt
    from pkm_msgs_py.json_values import finite_or_none
    from pkm_plant.integrators import IntegratorSettings

    moves = tuple(m.strip() for m in args.moves.split(",") if m.strip())
    settings = IntegratorSettings(method="rk4", dt=1e-3) if args.fast else IntegratorSettings()
    doc = vs_trajectory(robot, args.out, moves, settings=settings, execution=execution_from(args))
    if args.json:
        print(json.dumps(finite_or_none({k: v for k, v in doc.items() if k != "results"})))
        return 0
    print(f"{doc['runs']} runs in {doc['wall_s']:.1f} s ({settings.method} dt={settings.dt:g} s)")
    for mv, res in doc["moves"].items():
        print(f"  {mv} (T_c = {res['common_time_s']:.3f} s)")
        for r in res["rows"]:
            print(f"    {r['label']:26s} ends {r['move_time_s']:.3f} s  "
                  f"residual {fmt(r['residual_vibration_m'], 3, 1e3):>8s} mm"
                  f"  E(T_c) {r['energy_at_common_time_J']:.2e} J  peak τ {fmt(r['peak_torque'], 2)} N m"
                  f"  Mp {fmt(r['overshoot_pct'], 2)} %")
    print(f"wrote {doc['files']['markdown']}, {doc['files']['json']}, "
          + ", ".join(doc["files"]["png"].values()))
    return 0


def run_vs_trajectory(args: argparse.Namespace) -> int:
    """``pkm study vs-trajectory``."""
    return vs_trajectory_study(args, load_robot(args))
