"""``pkm report DIR``: metrics (Markdown + JSON) and PNG plots of one move of a recording."""

from __future__ import annotations

import argparse
import json

from bringup_scripts.commands.common import (add_recording_arg, add_recording_robot_args, move_index,
                                             robot_or_none)

NAME = "report"
HELP = "metrics (Markdown + JSON) and PNG plots of a recording"
PARSER = {
    "description": "Turn a recording (pkm record, pkm simulate --record or any rosbag2 MCAP "
    "with the graph's topics) into the metrics (docs/design-notes.md) and plots: "
    "joints with the shaped reference, the path of E on the workspace map, "
    "torques, residual energy, poles and impulses."
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_recording_arg(p)
    p.add_argument("--out", metavar="OUT", help="output folder (default DIR_report beside DIR)")
    p.add_argument("--baseline", metavar="DIR2", help="recording of the unshaped run of the same move "
                   "(PRE, PRV, torque ratios); offline recordings carry it")
    p.add_argument(
        "--move", type=move_index, default=0, metavar="N|last",
        help="which move (numbered from 1; default 1, the first)"
    )
    p.add_argument("--namespace", default=None, metavar="NS", help="the graph's namespace in the recording")
    add_recording_robot_args(p)
    p.add_argument("--no-plots", action="store_true", help="metrics only")
    p.add_argument("--json", action="store_true", help="print the report document as JSON")


def run(args: argparse.Namespace) -> int:
    from bringup_scripts.reports.recording_report import write_report
    from bringup_scripts.formatting import fmt
    from pkm_msgs_py.json_values import json_default

    doc = write_report(
        args.directory,
        args.out,
        robot=robot_or_none(args),
        baseline=args.baseline,
        move=args.move,
        namespace=args.namespace,
        plots=not args.no_plots,
    )
    m = doc["metrics"]
    from bringup_scripts.recording import BagReader
    from bringup_scripts.recording.losses import loss_lines, recording_losses

    doc["losses"] = recording_losses(BagReader(args.directory))
    if args.json:
        print(json.dumps(doc, default=json_default))
        return 0
    mv = doc["move"]
    if doc.get("kind") == "planar":
        print("\n".join(_planar_lines(doc, args.no_plots) + loss_lines(doc["losses"])))
        return 0
    lines = [
        f"{doc['recording']}: {doc['source']} recording, move {mv['number']} of {mv['count']}, "
        f"({mv['start'][0]:.4g}, {mv['start'][1]:.4g}) → ({mv['goal'][0]:.4g}, {mv['goal'][1]:.4g}) m, "
        f"{mv['samples']} samples",
        f"  overshoot θ1, θ2   {fmt(m['overshoot_pct'], 2)} %",
        f"  settling time (2%) {fmt(m['settling_time_s'])} s",
        f"  peak torque        {fmt(m['peak_torque'])} N m",
    ]
    if "pre_pct" in m:
        lines.append(
            f"  PRE {fmt(m['pre_pct'])} %   PRV {fmt(m['prv_pct'], 2)} %   "
            f"t_s {fmt(m['t_s'], 4)} s   torque ratio {fmt(m['peak_torque_ratio'])}"
        )
    else:
        lines.append(f"  PRE/PRV: no unshaped baseline: {doc['baseline_missing']}")
    lines += loss_lines(doc["losses"])
    lines.append(
        f"  wrote {doc['out']}/report.md, report.json"
        + ("" if args.no_plots else f" and {len(doc['plots'])} PNG plots")
    )
    print("\n".join(lines))
    return 0


def _planar_lines(doc: dict, no_plots: bool) -> list[str]:
    """The text of a planar robot's report (its platform pose, the actuated joints by name)."""
    import math

    from bringup_scripts.formatting import fmt

    m, mv, dof = doc["metrics"], doc["move"], doc["dof"]

    def pose(p):
        return f"({p[0]:.4g}, {p[1]:.4g}" + (f", {math.degrees(p[2]):.4g}°)" if dof == 3 else ") m")

    ts = f"{fmt(m['settling_time_s'])} s"
    if dof == 3:
        ts += f" (φ {fmt(m.get('settling_time_phi_s'))} s)"
    lines = [
        f"{doc['recording']}: {doc['source']} recording of {doc['robot']} (planar, dof {dof}), move "
        f"{mv['number']} of {mv['count']}, {pose(mv['start'])} → {pose(mv['goal'])}, {mv['samples']} samples",
        f"  overshoot          {fmt(m['overshoot_pct'], 2)} % ({', '.join(doc['actuated'])})",
        f"  settling time (2%) {ts}",
        f"  peak effort        {fmt(m['peak_effort'])}",
        f"  outcome            {m['outcome']['verdict']}: {m['outcome']['why']}",
    ]
    if "pre_pct" in m:
        lines.append(f"  PRE {fmt(m['pre_pct'])} %   PRV {fmt(m['prv_pct'], 2)} %   "
                     f"t_s {fmt(m['t_s'], 4)} s   effort ratio {fmt(m['peak_effort_ratio'])}")
    else:
        lines.append(f"  PRE/PRV: no unshaped baseline: {doc['baseline_missing']}")
    lines.append(f"  wrote {doc['out']}/report.md, report.json" + ("" if no_plots else
                                                                    f" and {len(doc['plots'])} PNG plot(s)"))
    return lines
