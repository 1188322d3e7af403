"""`pkm study table`: the paper's Table II reproduced and extended.

Every design x modes x shaper family on trajectories A, B and C plus the unshaped baseline,
on the campaign engine (bringup_scripts.studies.engine: a Dask LocalCluster, an existing
scheduler or this process); writes table.md, table.csv, table.json and response plots.
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import json
import math
import time
from dataclasses import replace
from pathlib import Path


from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.studies.workspace import PRE_TARGET, STUDY_SETTINGS, Progress
from bringup_scripts.simulation.trajectories import TRAJECTORIES
from bringup_scripts.simulation.runner import Scenario, run
from pkm_msgs_py.robot import RobotDescription, load_preset
from pkm_plant.integrators import IntegratorSettings
from pkm_shaper.planning import DESIGNS, MODE_SETS, ShapedReference, ShaperConfig
from pkm_shaper.shapers import SHAPERS, design_cache, seed_design_cache

__all__ = ["run_table", "design_label"]

LINEAR_DESIGNS = tuple(d for d in DESIGNS if d != "refined")   # the table adds refined ZV on its own


def _table_task(job):
    robot, settings, move, cfg, duration, common_time = job
    start, goal = TRAJECTORIES[move]
    sc = Scenario(start, goal, duration, integrator=settings)
    unshaped = _table_task.cache.get((move, duration))
    if unshaped is None:
        unshaped = run(robot, sc)
        _table_task.cache[(move, duration)] = unshaped
    row = {"move": move, "family": cfg.family, "modes": cfg.modes, "design": cfg.design,
           "profile": cfg.profile}
    t0 = time.perf_counter()
    try:
        out = simulate_move(robot, sc, cfg, unshaped=unshaped, common_time=common_time)
    except ValueError as exc:
        return {**row, "error": str(exc)}
    m = out.result["metrics"]
    return {
        **row,
        **_outcome_fields(out.outcome),
        "n_impulses": len(out.result["shaper"]["times_s"]),
        "delay_s": m["shaper_duration_s"],
        "overshoot_pct": m["overshoot_pct"],
        "peak_torque_ratio": m["peak_torque_ratio"],
        "settling_time_s": m["settling_time_s"],
        "settling_reduction_pct": m["settling_time_reduction_pct"],
        "pre_pct": m["pre_pct"],
        "prv_pct": m["prv_pct"],
        "energy_common_J": m["energy_at_common_time_J"],
        "wall_s": time.perf_counter() - t0,
    }


def _outcome_fields(oc: dict) -> dict:
    """A row's task-space outcome: where E ended and whether that is on the goal, in its modes."""
    return {"final_error_m": oc["final_error_m"], "outcome": oc["verdict"], "why": oc["why"]}


_table_task.cache = {}
#: Table jobs per chunk by default (the costly ones come first, so that workers finish together).
TABLE_CHUNK = 4


def _table_chunk(context, jobs) -> list[dict]:
    """The campaign engine's task: the rows of a chunk of table jobs.

    ``context["designs"]`` is the main process's design cache (pkm_shaper.shapers.design_cache,
    made while it found the designs' durations): a worker looks those designs up instead of
    solving them again, and gets them bit for bit."""
    if context:
        seed_design_cache(context["designs"])
    return [_table_task(j) for j in jobs]


def _warm_worker() -> None:
    """Run once on each Dask worker while the main process designs: import the table's modules
    and load the runner's compiled kernels (a 10 ms run)."""
    start, goal = TRAJECTORIES["B"]
    run(load_preset("paper"), Scenario(start, goal, 0.01, integrator=STUDY_SETTINGS))


def _baseline(robot, settings, move, duration, common_time):
    start, goal = TRAJECTORIES[move]
    r = run(robot, Scenario(start, goal, duration, integrator=settings))
    from bringup_scripts.simulation.metrics import move_metrics, value_at

    m = move_metrics(r)
    return {
        **_outcome_fields(m["outcome"]),
        "move": move,
        "family": "none",
        "modes": "-",
        "design": "-",
        "profile": "step",
        "n_impulses": 1,
        "delay_s": 0.0,
        "overshoot_pct": m["overshoot_pct"],
        "peak_torque_ratio": [1.0, 1.0],
        "settling_time_s": m["settling_time_s"],
        "settling_reduction_pct": 0.0,
        "pre_pct": 100.0,
        "prv_pct": 100.0,
        "energy_common_J": value_at(r.t, r.energy, common_time),
        "peak_torque": m["peak_torque"],
        "crossings": len(m["singularity_crossings"]),
    }


def _durations(robot, move, configs):
    """Shaper durations of the static designs (scheduled: its initial design), for T_c."""
    from pkm_plant.kinematics import inverse_kinematics

    start, goal = TRAJECTORIES[move]
    q0 = inverse_kinematics(robot, start)
    out = []
    for cfg in configs:
        c = cfg if cfg.design not in ("scheduled", "refined") else replace(cfg, design="initial")
        try:
            ref = ShapedReference(robot, c, q0)
            ref.add_goal(0.0, goal)
            out.append(ref.last_impulse_time())
        except ValueError:
            out.append(0.0)
    return out


def _no_sigint() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)      # Ctrl-C is the table's; it ends this process


@contextlib.contextmanager
def _plots_beside(where: str | None, robot, settings, moves, out_dir):
    """Yields a function that returns the response plots' paths, drawn meanwhile ``where``:
    "process" (a spawned second process: about 2 s of CPU of plotting and 1 s of imports off an
    in-process table's critical path), "thread" (of this process, while a cluster runs the
    table), or None (by the function itself, when called)."""
    if where is None:
        yield lambda: _response_plots(robot, settings, moves, out_dir)
        return
    from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

    if where == "process":
        import multiprocessing

        pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=_no_sigint)
    else:
        pool = ThreadPoolExecutor(1, thread_name_prefix="table-plots")
    try:
        yield pool.submit(_response_plots, robot, settings, moves, out_dir).result
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _plots_where(plots: bool, session) -> str | None:
    """Where the response plots are drawn while the table runs (see _plots_beside)."""
    from bringup_scripts.cpus import usable_cpus

    if not plots:
        return None
    if not session.execution.in_process:
        return "thread"               # this process only waits for the workers
    return "process" if usable_cpus() >= 2 else None


def _durations_task(robot, groups) -> list[tuple[list[float], dict]]:
    """The engine's task of the table's first stage: per (move, configs) group the durations of
    its designs, and the worker's design cache afterwards (what the second stage is sent)."""
    return [(_durations(robot, mv, cfgs), design_cache()) for mv, cfgs in groups]


def _all_durations(robot, moves, configs, session) -> tuple[dict, dict | None]:
    """{move: [duration of each config]} of the static designs, and the context of the jobs.

    In this process: a loop (the jobs find the designs in this process's cache). On a cluster:
    one item per (move, family), the heaviest first, on the session's workers; their design
    caches are merged here and sent with the jobs, so no design is solved twice."""
    from bringup_scripts.studies.engine import Execution, map_items

    families = sorted({c.family for c in configs}, key=lambda f: (f not in ("si", "ei3", "ei2"), f))
    index = [(mv, [i for i, c in enumerate(configs) if c.family == f]) for f in families for mv in moves]
    groups = [(mv, [configs[i] for i in idx]) for mv, idx in index]
    if session.execution.in_process:
        found = [_durations(robot, mv, cfgs) for mv, cfgs in groups]
        context = None
    else:
        res = map_items(_durations_task, groups, robot, Execution(chunk_size=1), session=session)
        found = []
        for durs, snapshot in res.results:
            found.append(durs)
            seed_design_cache(snapshot)
        context = {"designs": design_cache()}
    out = {mv: [0.0] * len(configs) for mv in moves}
    for (mv, idx), durs in zip(index, found):
        for i, d in zip(idx, durs):
            out[mv][i] = d
    return out, context


def run_table(
    robot: RobotDescription,
    out_dir: Path,
    moves=("A", "B", "C"),
    families=None,
    designs=LINEAR_DESIGNS,
    modes=MODE_SETS,
    profiles=("step",),
    settings: IntegratorSettings | None = None,
    workers: int | None = 1,
    plots: bool = True,
    quiet: bool = False,
    refined: bool = True,
    scheduler: str | None = None,
    chunk_size: int | None = None,
) -> dict:
    """Every design x modes x family (x profile) on each move, plus the unshaped baseline.

    The runs go through the campaign engine: ``workers`` processes of a Dask LocalCluster (1,
    the default: this process; None: $DASK_SCHEDULER_ADDRESS or the usable CPUs) or the Dask
    ``scheduler`` at that address, ``chunk_size`` jobs per chunk (default TABLE_CHUNK). The
    whole table is ~8 s of CPU; a LocalCluster's start-up and its workers' first imports
    (2-4 s of CPU each) pay back only with more than two CPUs (docs/performance.md). On a
    cluster the static designs are made once, on the workers, and sent with the jobs."""
    from bringup_scripts.studies.engine import Execution, Session, map_items

    t_study = time.perf_counter()
    settings = settings or STUDY_SETTINGS
    families = families or tuple(SHAPERS)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    # SI re-solved at every impulse (scheduled) costs ~1 s per impulse and is not what SI is for:
    # it is a static design over a band (see the swept design), so that pair is left out.
    configs = [
        ShaperConfig(f, m, d, p)
        for f, m, d, p in itertools.product(families, modes, designs, profiles)
        if not (f == "si" and d == "scheduled")
    ]
    # the model-based design (mean ZV adjusted on the nonlinear model, pkm_shaper.model_based)
    if "zv" in families and "all" in modes and "step" in profiles and refined:
        configs.append(ShaperConfig("zv", "all", "refined", "step"))
    # costly jobs first, so that two workers finish together
    configs.sort(
        key=lambda c: (c.design != "refined", c.design != "scheduled", c.family not in ("si", "ei3", "ei2"))
    )
    jobs, meta = [], {}
    execution = Execution(workers, scheduler, chunk_size or TABLE_CHUNK)
    with Session(execution, warm=_warm_worker) as session, \
            _plots_beside(_plots_where(plots, session), robot, settings, moves, out_dir) as beside:
        # 1. every static design once, for T_c; on a cluster the (move, family) groups are
        # designed on the workers and their designs come back to be sent with the jobs
        durations, context = _all_durations(robot, moves, configs, session)
        for mv in moves:
            t_c = max(durations[mv])
            duration = max(6.0, math.ceil(t_c * 1.1 + 2.0))
            meta[mv] = {"common_time_s": t_c, "duration_s": duration}
            jobs += [(robot, settings, mv, cfg, duration, t_c) for cfg in configs]
        # the bar counts every run: the shaped jobs, then each move's unshaped baseline
        bar = Progress(len(jobs) + len(moves), "study table",
                       stream=open("/dev/null", "w") if quiet else None)

        res = map_items(_table_chunk, jobs, context, execution, session=session,
                        progress=lambda done, total: bar.update(done - bar.n) if done > bar.n else None)
        rows = list(res.results)
        t_base = time.perf_counter()
        for mv in moves:
            rows.append(_baseline(robot, settings, mv, meta[mv]["duration_s"], meta[mv]["common_time_s"]))
            bar.update(1)
        wall = res.wall_s + time.perf_counter() - t_base
        plot_paths = beside() if plots else None
    key = {f: i for i, f in enumerate(("none",) + tuple(families))}
    rows.sort(key=lambda r: (r["move"], key.get(r["family"], 99), r["modes"], r["design"], r["profile"]))
    summary = _summarise(rows, moves, meta)
    doc = {
        "preset": robot.name,
        "integrator": {"method": settings.method, "dt": settings.dt},
        "runs": len(jobs) + len(moves),
        "wall_s": wall,
        "study_wall_s": time.perf_counter() - t_study,
        "execution": res.execution,
        "moves": meta,
        "summary": summary,
        "rows": rows,
    }
    from bringup_scripts.files import write_text_atomic

    write_text_atomic(out_dir / "table.json", json.dumps(doc, indent=1))
    _write_csv(rows, out_dir / "table.csv")
    write_text_atomic(out_dir / "table.md", report_markdown(doc))
    if plot_paths is not None:
        doc["plots"] = [str(p) for p in plot_paths]
    return doc


def _ok(v):
    return v is not None and isinstance(v, (int, float)) and math.isfinite(v)


def _failed(r: dict) -> bool:
    """The row's move ended off its goal or in other modes: none of its figures is a success."""
    return r.get("outcome") == "failed"


def _summarise(rows, moves, meta):
    out = {}
    for mv in moves:
        # a move that ended off its goal or in other modes is neither ranked nor a candidate
        rs = [r for r in rows
              if r["move"] == mv and "error" not in r and r["family"] != "none" and not _failed(r)]
        base = next(r for r in rows if r["move"] == mv and r["family"] == "none")
        mean_zv = next(
            (
                r
                for r in rs
                if (r["family"], r["modes"], r["design"], r["profile"]) == ("zv", "all", "mean", "step")
            ),
            None,
        )
        ranked = sorted((r for r in rs if _ok(r["energy_common_J"])), key=lambda r: r["energy_common_J"])
        meets = [
            r
            for r in rs
            if _ok(r["pre_pct"])
            and r.get("outcome") == "ok"
            and r["pre_pct"] <= PRE_TARGET
            and mean_zv is not None
            and r["energy_common_J"] < mean_zv["energy_common_J"]
        ]
        best = min(meets, key=lambda r: r["delay_s"]) if meets else None
        lowest_pre = min((r for r in rs if _ok(r["pre_pct"])), key=lambda r: r["pre_pct"], default=None)
        out[mv] = {
            "common_time_s": meta[mv]["common_time_s"],
            "unshaped": base,
            "mean_zv": mean_zv,
            "best_by_common_energy": ranked[:10],
            "target_met": best is not None,
            "best_meeting_target": best,
            "lowest_pre": lowest_pre,
        }
    return out


def design_label(r: dict) -> str:
    """family/modes/design[/profile] of a table row."""
    return f"{r['family']}/{r['modes']}/{r['design']}" + (
        "" if r["profile"] == "step" else f"/{r['profile']}"
    )


def _end_md(r) -> str:
    """The row's end: E's distance from the goal, 'moving' if not settled, the reason if failed."""
    if "outcome" not in r:
        return "—"
    if _failed(r):
        return f"✗ {r['why']}"
    from pkm_plant.outcome import distance_text

    return distance_text(r["final_error_m"]) + (", moving" if r["outcome"] == "not_settled" else "")


def _row_md(r):
    f = lambda v, nd=2: "—" if not _ok(v) else f"{v:.{nd}f}"  # noqa: E731
    ov = ", ".join(f(v, 1) for v in r["overshoot_pct"])
    tq = ", ".join(f(v * 100, 0) for v in r["peak_torque_ratio"])
    pre, prv = ("✗", "✗") if _failed(r) else (f(r["pre_pct"]), f(r["prv_pct"], 1))
    return (
        f"| {design_label(r)} | {ov} | {tq} | {f(r['settling_time_s'])} | "
        f"{f(r['settling_reduction_pct'], 0)} | "
        f"{pre} | {prv} | {r['energy_common_J']:.2e} | {f(r['delay_s'], 3)} | {_end_md(r)} |"
    )


HEADER = (
    "| design | Mp θ1, θ2 [%] | τ peak / unshaped [%] | Ts [s] | Ts reduction [%] | PRE [%] | PRV [%] "
    "| E(T_c) [J] | delay [s] | E at the end |\n|---|---|---|---|---|---|---|---|---|---|"
)


def report_markdown(doc) -> str:
    lines = [
        f"# Shaper study (preset `{doc['preset']}`, {doc['integrator']['method']} dt = "
        f"{doc['integrator']['dt']:g} s, continuous PD)",
        "",
        f"{doc['runs']} runs ({doc['runs'] - len(doc['moves'])} shaped, {len(doc['moves'])} unshaped "
        f"baselines) in {doc['wall_s']:.1f} s ({doc['execution']}; the whole study with its "
        f"designs and plots {doc['study_wall_s']:.1f} s). PRE = 100 E_shaped(t_s)/E_unshaped(t_s) at each "
        "design's own end t_s; E(T_c) = residual energy at one common time T_c (the end of the longest "
        "design) ranks designs of different length. Delay = time the shaper adds.",
        "",
    ]
    for mv, s in doc["summary"].items():
        a, b = TRAJECTORIES[mv]
        lines += [
            f"## Trajectory {mv}: {a} → {b} (T_c = {s['common_time_s']:.3f} s)",
            "",
            HEADER,
            _row_md(s["unshaped"]),
        ]
        paper = [
            r
            for r in doc["rows"]
            if r["move"] == mv
            and r["family"] == "zv"
            and r["profile"] == "step"
            and r["design"] in ("initial", "mean", "final")
            and "error" not in r
        ]
        lines += [_row_md(r) for r in paper]
        lines += ["", f"Best ten by E(T_c) on {mv}:", "", HEADER] + [
            _row_md(r) for r in s["best_by_common_energy"]
        ]
        if s["target_met"]:
            r = s["best_meeting_target"]
            lines += [
                "",
                f"**Target met on {mv}:** {design_label(r)} leaves PRE = {r['pre_pct']:.2f} % and "
                f"E(T_c) = {r['energy_common_J']:.2e} J (mean ZV: {s['mean_zv']['energy_common_J']:.2e} J) "
                f"with {r['delay_s']:.3f} s added, the least of the designs that meet it.",
            ]
        elif s["lowest_pre"] is not None:
            r = s["lowest_pre"]
            lines += [
                "",
                f"**Target not met on {mv}:** the lowest PRE found is {r['pre_pct']:.2f} % "
                f"({design_label(r)}, {r['delay_s']:.3f} s added).",
            ]
        else:
            lines += ["", f"**Target not met on {mv}:** no design ended on the goal."]
        lines.append("")
    failed = [r for r in doc["rows"] if _failed(r)]
    if failed:
        lines += ["Moves that ended off their goal or in other modes (their PRE and PRV are no success; "
                  "left out of the rankings):", ""] + [
            f"- {design_label(r)} on {r['move']}: {r['why']}" for r in failed] + [""]
    errs = [r for r in doc["rows"] if "error" in r]
    if errs:
        lines += ["Designs that could not be made:", ""] + [
            f"- {design_label(r)} on {r['move']}: {r['error']}" for r in errs
        ]
    return "\n".join(lines) + "\n"


def _write_csv(rows, path):
    cols = [
        "move",
        "family",
        "modes",
        "design",
        "profile",
        "n_impulses",
        "delay_s",
        "overshoot1_pct",
        "overshoot2_pct",
        "torque_ratio1",
        "torque_ratio2",
        "settling_time_s",
        "settling_reduction_pct",
        "pre_pct",
        "prv_pct",
        "energy_common_J",
        "error",
        "final_error_m",
        "outcome",
    ]
    from bringup_scripts.files import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            ov = r.get("overshoot_pct") or [None, None]
            tr = r.get("peak_torque_ratio") or [None, None]
            w.writerow(
                [
                    r["move"],
                    r["family"],
                    r["modes"],
                    r["design"],
                    r["profile"],
                    r.get("n_impulses"),
                    r.get("delay_s"),
                    ov[0],
                    ov[1],
                    tr[0],
                    tr[1],
                    r.get("settling_time_s"),
                    r.get("settling_reduction_pct"),
                    r.get("pre_pct"),
                    r.get("prv_pct"),
                    r.get("energy_common_J"),
                    r.get("error", ""),
                    r.get("final_error_m"),
                    r.get("outcome", ""),
                ]
            )


def _response_plots(robot, settings, moves, out_dir):
    """Fig. 6/7-style responses: unshaped against mean ZV on the low, high and both modes."""
    from bringup_scripts.plots import plot_run

    paths = []
    for mv in moves:
        start, goal = TRAJECTORIES[mv]
        sc = Scenario(start, goal, 6.0, integrator=settings)
        un = run(robot, sc)
        runs = {"unshaped": un}
        for modes in ("low", "high", "all"):
            o = simulate_move(robot, sc, ShaperConfig("zv", modes, "mean"), unshaped=un)
            runs[f"mean ZV {modes}"] = o.shaped
        paths.append(
            plot_run(
                runs,
                out_dir / f"response_{mv}.png",
                title=f"Trajectory {mv}: {start} → {goal}, mean-value ZV shapers",
            )
        )
    return paths
