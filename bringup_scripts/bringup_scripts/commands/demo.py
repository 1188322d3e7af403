"""``pkm demo``: A, B, C and a 3-RRR move unshaped and shaped through the graph, recorded, reported
(demo.run_demo)."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "demo"
HELP = "the main job: A, B, C and a 3-RRR move unshaped and shaped through the graph, recorded, reported"
PARSER: dict = {}  # the description is bringup_scripts.demo_runs's docstring (add_arguments)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from bringup_scripts import demo_runs as demo

    p.description = demo.__doc__
    p.add_argument("--out", default="results/demo", help="output folder (default results/demo)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
    p.add_argument("--offline", action="store_true", help="use the offline runner instead of the ROS graph")
    p.add_argument("--shaper", default="zv", help="shaper family (default zv)")
    p.add_argument("--design", default="refined",
                   help="design shown beside unshaped and mean ZV (default refined: the model-based "
                   "design, the shaper node's default)")
    p.add_argument("--duration", type=float, default=6.0, help="simulated seconds per run (default 6)")
    p.add_argument("--moves", default=",".join(demo.MOVES),
                   help=f"comma-separated moves: the five-bar's trajectories A, B, C and the 3-RRR's 3RRR "
                   f"(default {','.join(demo.MOVES)})")


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.simulation.trajectories import TRAJECTORIES
    from bringup_scripts.demo_runs import PLANAR_MOVES, run_demo
    from pkm_shaper.planning import ShaperConfig

    ShaperConfig(args.shaper, "all", args.design)  # validates, names a bad value
    moves = tuple(m.strip() for m in args.moves.split(","))
    for m in moves:
        if m not in TRAJECTORIES and m not in PLANAR_MOVES:
            raise ValueError(f"--moves: {m!r} is not one of {', '.join([*TRAJECTORIES, *PLANAR_MOVES])}")
    run_demo(Path(args.out), args.offline, args.shaper, args.design, args.duration, moves, args.overwrite)
    return 0
