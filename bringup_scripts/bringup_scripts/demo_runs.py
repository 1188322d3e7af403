"""`pkm demo`: the project's main job, end to end.

Starts the graph (lockstep; the three nodes in one process), runs the five-bar's trajectories
A, B and C and a 3-RRR move (0.14 m and 14 deg across its home) unshaped, with mean multi-mode ZV
and with the model-based design, records each run to MCAP (rosbag2 layout), writes the report of
every recording, one summary table with plots and an animation per move, and says where
everything is. ``--offline`` does the same with the offline runner (no ROS), which makes the same
calls in the same order.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

__all__ = ["run_demo", "move_of", "MOVES", "PLANAR_MOVES"]

#: A planar robot's demo move: (preset, start pose, goal pose) (m, m, rad).
PLANAR_MOVES = {
    "3RRR": ("3rrr", (-0.05, -0.05, math.radians(-7.0)), (0.05, 0.05, math.radians(7.0))),
}
MOVES = ("A", "B", "C", "3RRR")


def move_of(name: str) -> tuple:
    """(robot, start, goal) of a demo move: a five-bar trajectory (the paper preset) or a planar one."""
    from bringup_scripts.simulation.trajectories import TRAJECTORIES
    from pkm_msgs_py.robot import load_preset

    if name in PLANAR_MOVES:
        preset, start, goal = PLANAR_MOVES[name]
        return load_preset(preset), start, goal
    start, goal = TRAJECTORIES[name]
    return load_preset("paper"), start, goal


def _planar(robot) -> bool:
    return getattr(robot, "kind", "five_bar") == "planar"


def _shown(p) -> str:
    """A point (x, y) or a pose (x, y, phi in degrees) for the progress lines and titles."""
    v = (*p[:2], round(math.degrees(p[2]), 2)) if len(p) == 3 else tuple(p)
    return "(" + ", ".join(f"{c:g}" for c in v) + ")"


def _say(msg: str) -> None:
    print(msg, flush=True)


def _offline_run(robot, name, start, goal, family, design, duration, rec_dir):
    from bringup_scripts.simulation.move import simulate_move
    from bringup_scripts.simulation.runner import Scenario
    from pkm_shaper.planning import ShaperConfig

    if _planar(robot):
        from bringup_scripts.simulation.planar_recording import record_planar_run
        from bringup_scripts.simulation.planar_runner import PlanarScenario, simulate_planar_move

        out = simulate_planar_move(robot, PlanarScenario(start, goal, duration, control_rate=1000.0),
                                   ShaperConfig(family, "all", design))
        record_planar_run(out, rec_dir, robot=robot)
        return out
    sc = Scenario(start, goal, duration, control_rate=1000.0)
    out = simulate_move(robot, sc, ShaperConfig(family, "all", design))
    try:
        from bringup_scripts.simulation.offline_recording import record_run
    except ImportError:
        record_run = None
    if record_run is not None:
        record_run(out, rec_dir)
    return out


def _fill_reference(run, robot, start, goal, family, design, duration) -> None:
    """A graph run carries no reference (its joint_states have none): the offline runner's, which
    makes the same calls (the two agree to 1e-9 rad), at the run's samples, for the plot."""
    import numpy as np

    from bringup_scripts.simulation.move import simulate_move
    from bringup_scripts.simulation.runner import Scenario
    from pkm_shaper.planning import ShaperConfig

    if not np.isnan(run.ref).all():
        return
    try:
        if _planar(robot):
            from bringup_scripts.simulation.planar_runner import PlanarScenario, simulate_planar_move

            off = simulate_planar_move(robot, PlanarScenario(start, goal, duration, control_rate=1000.0),
                                       ShaperConfig(family, "all", design)).main
        else:
            off = simulate_move(robot, Scenario(start, goal, duration, control_rate=1000.0),
                                ShaperConfig(family, "all", design)).main
    except ValueError:
        return
    run.ref = np.column_stack([np.interp(run.t, off.t, off.ref[:, j]) for j in range(off.ref.shape[1])])


def run_demo(
    out_dir: Path,
    offline: bool = False,
    family: str = "zv",
    design: str = "refined",
    duration: float = 6.0,
    moves=MOVES,
    keep: bool = False,
) -> dict:
    from bringup_scripts.plots import plot_planar_run, plot_run

    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        if not keep:
            raise FileExistsError(f"{out_dir} exists and is not empty: pass --out NEW_DIR, or --overwrite")
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    graph = None
    if not offline:
        try:
            from bringup_scripts.graph.scenario import run_scenario as graph_run  # noqa: F401

            graph = graph_run
        except ImportError as exc:
            _say(f"[demo] the ROS graph is not available ({exc}); running offline")
            offline = True
    t_all = time.perf_counter()
    rows, plots, animations = [], [], []
    for i, name in enumerate(moves):
        robot, start, goal = move_of(name)
        runs = {}
        # unshaped, the paper's MVS-M (mean multi-mode ZV) and the design asked for (default:
        # the model-based design, the graph's default)
        kinds = [("unshaped", "none", "mean"), ("mean", "zv", "mean"), ("shaped", family, design)]
        if (family, design) == ("zv", "mean"):
            kinds = kinds[:2]
        for j, (kind, fam, des) in enumerate(kinds):
            rec = out_dir / "recordings" / f"{name}_{kind}"
            t0 = time.perf_counter()
            _say(
                f"[demo {len(kinds) * i + j + 1}/{len(kinds) * len(moves)}] "
                f"{'move' if _planar(robot) else 'trajectory'} {name} "
                f"{_shown(start)} -> {_shown(goal)}, "
                f"{'unshaped' if fam == 'none' else f'{fam}/all/{des}'} "
                f"({'offline' if offline else 'lockstep graph'}) ..."
            )
            if offline:
                res = _offline_run(robot, name, start, goal, fam, des, duration, rec)
                run, metrics = res.main, res.result["metrics"]
                if kind != "unshaped":
                    runs["unshaped"] = res.unshaped
            else:
                run, metrics = graph(robot, start, goal, fam, des, duration, rec)
                _fill_reference(run, robot, start, goal, fam, des, duration)
            runs["unshaped" if kind == "unshaped" else f"{fam} all {des}"] = run
            rows.append(
                {
                    "move": name,
                    "kind": kind,
                    "design": "—" if fam == "none" else f"{fam}/all/{des}",
                    **{
                        k: metrics.get(k)
                        for k in (
                            "overshoot_pct",
                            "settling_time_s",
                            "pre_pct",
                            "prv_pct",
                            "shaper_duration_s",
                        )
                    },
                    "peak_torque": metrics.get("peak_torque", metrics.get("peak_effort")),
                    "robot": robot.name,
                    "outcome": (metrics.get("outcome") or {}).get("verdict"),
                    "final_error_m": (metrics.get("outcome") or {}).get("final_error_m"),
                    "why": (metrics.get("outcome") or {}).get("why"),
                    "recording": str(rec) if rec.exists() else None,
                    "wall_s": time.perf_counter() - t0,
                }
            )
            ts = metrics["settling_time_s"]
            ov = ", ".join(f"{v:.1f}" for v in metrics["overshoot_pct"])
            failed = rows[-1]["outcome"] == "failed"
            _say(
                f"          done in {time.perf_counter() - t0:.1f} s: overshoot {ov} %, settling "
                + ("—" if ts is None else f"{ts:.2f} s")
                + (f", PRE — (failed: {rows[-1]['why']})" if failed else
                   f", PRE {metrics['pre_pct']:.3g} %" if metrics.get("pre_pct") is not None else "")
            )
        what = (f"{robot.name} move {_shown(start)} → {_shown(goal)} (m, m, deg)" if _planar(robot)
                else f"Trajectory {name}: {start} → {goal}")
        plots.append((plot_planar_run if _planar(robot) else plot_run)(
            runs, out_dir / f"demo_{name}.png",
            title=f"{what}, unshaped vs mean ZV vs {family}/all/{design}"))
        animations.append(_animation(runs, robot, out_dir / f"demo_{name}.gif",
                                     f"{what}: unshaped, mean ZV, {family}/all/{design}"))
    reports = _reports(out_dir, rows)
    table = _table(rows)
    (out_dir / "summary.md").write_text("# pkm demo\n\n" + table + "\n")
    (out_dir / "summary.json").write_text(json.dumps(rows, indent=1, default=str))
    wall = time.perf_counter() - t_all
    _say("")
    _say(table)
    _say(f"\n[demo] finished in {wall:.1f} s. Results in {out_dir}/:")
    _say("  summary.md, summary.json      the table above")
    for p in plots:
        _say(f"  {p.name:30s}angles, path, torques, energy")
    for p in animations:
        if p is not None:
            _say(f"  {p.name:30s}the mechanism moving (pkm animate)")
    if any(r["recording"] for r in rows):
        _say(
            "  recordings/<move>_<kind>/     rosbag2 MCAP (open in Foxglove; "
            "`pkm report DIR`, `pkm replay DIR`)"
        )
    for r in reports:
        _say(f"  {r}")
    return {"rows": rows, "plots": [str(p) for p in plots], "wall_s": wall, "offline": offline,
            "animations": [str(p) for p in animations if p is not None]}


def _animation(runs: dict, robot, out: Path, title: str) -> Path | None:
    """The move's runs drawn moving side by side (bringup_scripts.studies.animation); None, said,
    when it cannot be drawn (the table and plots stand without it)."""
    from bringup_scripts.studies.animation import AnimationError, animate, run_from_result

    try:
        return animate([run_from_result(r, label, robot) for label, r in runs.items()], out, fps=15.0,
                       title=title)
    except (AnimationError, ValueError) as exc:
        _say(f"[demo] no animation of {out.stem}: {exc}")
        return None


def _reports(out_dir: Path, rows) -> list[str]:
    try:
        from bringup_scripts.reports.recording_report import write_report
    except ImportError:
        return []
    out = []
    for r in rows:
        if r["recording"]:
            dest = out_dir / "reports" / Path(r["recording"]).name
            try:
                write_report(Path(r["recording"]), dest)
                out.append(f"reports/{dest.name}/")
            except (ValueError, OSError) as exc:
                out.append(f"reports/{dest.name}: failed ({exc})")
    if out:
        out = [f"{'reports/<move>_<kind>/':30s}report of each recording (metrics + plots)"]
    return out


def _table(rows) -> str:
    f = lambda v, nd=2: "—" if v is None else f"{v:.{nd}f}"  # noqa: E731
    lines = [
        "| move | reference | Mp per actuator [%] | Ts (2 %) [s] | peak effort [N m, N] | PRE [%] "
        "| shaper [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    failed = [r for r in rows if r.get("outcome") == "failed"]
    for r in rows:
        # a move that ended off its goal or in other modes shows no PRE (its figure is no success)
        pre = "✗ failed" if r in failed else f(r["pre_pct"], 3)
        lines.append(
            f"| {r['move']} | {r['design']} | {', '.join(f(v, 1) for v in r['overshoot_pct'])} | "
            f"{f(r['settling_time_s'])} | {', '.join(f(v) for v in r['peak_torque'])} | "
            f"{pre} | {f(r['shaper_duration_s'], 3)} |"
        )
    lines += [f"\n✗ {r['move']} {r['design']}: {r['why']}" for r in failed]
    return "\n".join(lines)
