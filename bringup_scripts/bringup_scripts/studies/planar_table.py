"""`pkm study table` of a planar description (``robot.kind: planar``): every shaper family x
modes x design on one user's move, plus the unshaped baseline.

The five-bar's table (:mod:`bringup_scripts.studies.table`) for one move of the platform, from
``start`` to ``goal`` (x, y[, phi]; m, rad), each row one
:func:`bringup_scripts.simulation.planar_runner.simulate_planar_move` (the run of ``pkm simulate
--preset 3rrr``), on the same campaign engine (this process, threads, a Dask LocalCluster or a
scheduler). Columns, where the five-bar's make sense for a planar robot: impulses, the delay
the shaper adds, overshoot per actuated coordinate, the peak effort against the unshaped, the 2 %
settling time of the platform position (and of phi for dof 3), PRE, PRV, the residual energy at
the common time T_c (the end of the longest static design), the design time (ms of this
process's CPU: the static design once in the main process; the refined design's own time) and
where the platform ended. Writes table.md, table.csv, table.json and response.png in ``out_dir``.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from bringup_scripts.studies.workspace import PRE_TARGET
from pkm_msgs_py.planar import PlanarDescription
from pkm_plant.integrators import IntegratorSettings

__all__ = ["run_planar_table", "default_move", "planar_refine_settings", "label", "markdown",
           "PLANAR_TABLE_SETTINGS", "DEFAULT_STEP"]

#: The default move: from home by (dx, dy, dphi) (m, m, degrees; dphi for dof 3 only).
DEFAULT_STEP = (0.05, 0.03, 8.0)
#: RK4 at 1 ms: the planar table's integrator (as the five-bar's study setting).
PLANAR_TABLE_SETTINGS = IntegratorSettings(method="rk4", dt=1e-3)


def default_move(desc: PlanarDescription) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(start, goal): the home pose and home moved by :data:`DEFAULT_STEP` (m, rad)."""
    h = tuple(float(v) for v in desc.home)
    goal = (h[0] + DEFAULT_STEP[0], h[1] + DEFAULT_STEP[1])
    if desc.dof == 3:
        goal += (h[2] + math.radians(DEFAULT_STEP[2]),)
    return h, goal


def _configs(families, modes, designs, profiles, refined: bool) -> list:
    from pkm_shaper.planning import ShaperConfig

    grid = itertools.product(families, modes, designs, profiles)
    # SI re-solved at every impulse is left out, as in the five-bar's table
    configs = [ShaperConfig(f, m, d, p) for f, m, d, p in grid if not (f == "si" and d == "scheduled")]
    if refined and "zv" in families and "all" in modes and "step" in profiles:
        configs.append(ShaperConfig("zv", "all", "refined", "step"))
    return configs


def _static_designs(desc, start, configs, goal, control_rate) -> list[tuple[float, float | None]]:
    """(shaper duration s, design ms) of each config's static design (scheduled: its initial
    one; refined: its mean seed, the time left to the row), made in this process."""
    from pkm_plant.planar_model import PlanarModel
    from pkm_shaper.planar_planning import PlanarShapedReference

    m = PlanarModel(desc)
    q0 = m.ik(start)
    out = []
    for cfg in configs:
        seed = {"scheduled": "initial", "refined": "mean"}
        c = replace(cfg, design=seed[cfg.design]) if cfg.design in seed else cfg
        t0 = time.perf_counter()
        try:
            ref = PlanarShapedReference(m, c, q0, control_rate=control_rate)
            ref.add_goal(0.0, goal)
            out.append((ref.last_impulse_time(), 1e3 * (time.perf_counter() - t0)))
        except ValueError:
            out.append((0.0, None))
    return out


def planar_refine_settings():
    """The refined design's settings of ``pkm simulate`` on a planar robot (its prediction step)."""
    from pkm_shaper.model_based import RefineSettings
    from pkm_shaper.planar_prediction import PLANAR_PREDICT_DT

    return RefineSettings(dt=PLANAR_PREDICT_DT)


def _row_task(context, jobs) -> list[dict]:
    """The engine's task: the rows of a chunk of (config, design_ms) jobs."""
    from bringup_scripts.simulation.planar_runner import simulate_planar_move
    from pkm_plant.planar_model import PlanarModel

    desc, sc = context["desc"], context["scenario"]
    # a worker's chunks share one model and one unshaped run per context (keyed by its scenario)
    cache = _row_task.cache
    if cache.get("key") != (desc, sc):
        model = PlanarModel(desc)
        cache.update(key=(desc, sc), model=model, unshaped=simulate_planar_move(model, sc).unshaped)
    model, unshaped = cache["model"], cache["unshaped"]
    rows = []
    for cfg, design_ms in jobs:
        row: dict[str, Any] = {"family": cfg.family, "modes": cfg.modes, "design": cfg.design,
                               "profile": cfg.profile}
        t0 = time.perf_counter()
        try:
            out = simulate_planar_move(model, sc, cfg, unshaped=unshaped, common_time=context["common_time"],
                                       refine_settings=planar_refine_settings())
        except ValueError as exc:
            rows.append({**row, "error": str(exc).splitlines()[0]})
            continue
        m = out.result["metrics"]
        refinement = out.result["shaper"].get("refinement")
        if isinstance(refinement, dict):
            design_ms = refinement.get("design_ms")
        oc = out.outcome
        rows.append({
            **row, "n_impulses": len(out.result["shaper"]["times_s"]), "delay_s": m["shaper_duration_s"],
            "overshoot_pct": m["overshoot_pct"], "peak_effort_ratio": m["peak_effort_ratio"],
            "settling_time_s": m["settling_time_s"], "settling_time_phi_s": m.get("settling_time_phi_s"),
            "settling_reduction_pct": m["settling_time_reduction_pct"], "pre_pct": m["pre_pct"],
            "prv_pct": m["prv_pct"], "energy_common_J": m["energy_at_common_time_J"], "design_ms": design_ms,
            "final_error_m": oc["final_error_m"], "outcome": oc["verdict"], "why": oc["why"],
            "wall_s": time.perf_counter() - t0})
    return rows


_row_task.cache = {}


def _baseline(unshaped, model, common_time: float) -> dict:
    from bringup_scripts.simulation.metrics import value_at
    from bringup_scripts.simulation.planar_metrics import planar_move_metrics

    m = planar_move_metrics(unshaped)
    oc = m["outcome"]
    return {"family": "none", "modes": "-", "design": "-", "profile": "step", "n_impulses": 1, "delay_s": 0.0,
            "overshoot_pct": m["overshoot_pct"], "peak_effort_ratio": [1.0] * model.dof,
            "settling_time_s": m["settling_time_s"], "settling_time_phi_s": m.get("settling_time_phi_s"),
            "settling_reduction_pct": 0.0, "pre_pct": 100.0, "prv_pct": 100.0,
            "energy_common_J": value_at(unshaped.t, unshaped.energy, common_time), "design_ms": None,
            "final_error_m": oc["final_error_m"], "outcome": oc["verdict"], "why": oc["why"]}


def run_planar_table(desc: PlanarDescription, out_dir, start=None, goal=None, families=None,
                     designs=None, modes=None, profiles=("step",), settings: IntegratorSettings | None = None,
                     control_rate: float | None = None, duration: float | None = None, execution=None,
                     plots: bool = True, refined: bool = True) -> dict:
    """The table of the module docstring; returns the document written to table.json.

    ``start``, ``goal``: poses (m, rad; default :func:`default_move`); ``duration``: simulated
    seconds of every run (default max(4, ceil(1.1 T_c + 2))); ``execution``: an
    engine.Execution (default this process)."""
    from bringup_scripts.simulation.planar_runner import PlanarScenario, simulate_planar_move
    from bringup_scripts.studies.engine import Execution, map_items
    from bringup_scripts.studies.table import LINEAR_DESIGNS
    from pkm_plant.planar_model import PlanarModel
    from pkm_shaper.planning import MODE_SETS
    from pkm_shaper.shapers import SHAPERS

    t_study = time.perf_counter()
    settings = settings or PLANAR_TABLE_SETTINGS
    families = tuple(families or SHAPERS)
    designs = tuple(designs or LINEAR_DESIGNS)
    modes = tuple(modes or MODE_SETS)
    if start is None and goal is None:
        start, goal = default_move(desc)
    elif start is None:
        start = tuple(desc.home)
    elif goal is None:
        raise ValueError("--goal: missing (give --start and --goal, or neither for the default move)")
    start, goal = tuple(float(v) for v in start), tuple(float(v) for v in goal)
    model = PlanarModel(desc)
    for name, p in (("start", start), ("goal", goal)):
        if len(p) != desc.dof:
            raise ValueError(f"--{name} {p}: robot {desc.name!r} has dof {desc.dof}")
    configs = _configs(families, modes, designs, profiles, refined)
    static = _static_designs(desc, start, configs, goal, control_rate)
    t_c = max((d for d, _ in static), default=0.0)
    duration = duration or float(max(4.0, math.ceil(t_c * 1.1 + 2.0)))
    sc = PlanarScenario(start=start, goal=goal, duration=duration, control_rate=control_rate,
                        integrator=settings)
    unshaped = simulate_planar_move(model, sc).unshaped     # a bad pose fails here, before any job
    order = sorted(range(len(configs)), key=lambda i: (configs[i].design != "refined",
                                                       configs[i].design != "scheduled"))
    jobs = [(configs[i], static[i][1]) for i in order]
    context = {"desc": desc, "scenario": sc, "common_time": t_c}
    res = map_items(_row_task, jobs, context, execution or Execution(workers=1))
    rows = list(res.results)
    base = _baseline(unshaped, model, t_c)
    key = {f: i for i, f in enumerate(("none",) + families)}
    rows.append(base)
    rows.sort(key=lambda r: (key.get(r["family"], 99), r["modes"], r["design"], r["profile"]))
    ok = [r for r in rows if "error" not in r and r["family"] != "none" and r["outcome"] != "failed"]
    lowest = min(ok, key=lambda r: r["pre_pct"], default=None)
    meets = [r for r in ok if r["outcome"] == "ok" and r["pre_pct"] <= PRE_TARGET]
    best = min(meets, key=lambda r: r["delay_s"], default=None)
    pick = {(r["family"], r["modes"], r["design"]): r for r in ok if r["profile"] == "step"}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {
        "preset": desc.name, "kind": "planar", "dof": desc.dof, "start": list(start), "goal": list(goal),
        "actuated": list(desc.actuated_names),
        "integrator": {"method": settings.method, "dt": settings.dt},
        "control": "continuous" if control_rate is None else f"{control_rate:g} Hz",
        "duration_s": duration, "common_time_s": t_c, "runs": len(jobs) + 1, "wall_s": res.wall_s,
        "execution": res.execution,
        "summary": {"pre_target_pct": PRE_TARGET, "target_met": best is not None, "best_meeting_target": best,
                    "lowest_pre": lowest, "mean_zv": pick.get(("zv", "all", "mean")),
                    "refined_zv": pick.get(("zv", "all", "refined"))},
        "rows": rows,
    }
    from bringup_scripts.files import write_text_atomic

    _write_csv(rows, desc, out_dir / "table.csv")
    files = {"json": str(out_dir / "table.json"), "csv": str(out_dir / "table.csv"),
             "markdown": str(out_dir / "table.md")}
    if plots:
        files["png"] = str(_response_plot(model, sc, unshaped, out_dir / "response.png"))
    doc["files"] = files
    doc["study_wall_s"] = time.perf_counter() - t_study
    write_text_atomic(out_dir / "table.md", markdown(doc))
    write_text_atomic(out_dir / "table.json", json.dumps(doc, indent=1))
    return doc


def label(r: dict) -> str:
    tail = "" if r["profile"] == "step" else f"/{r['profile']}"
    return f"{r['family']}/{r['modes']}/{r['design']}{tail}"


def _f(v, nd: int = 2) -> str:
    return "—" if v is None or not isinstance(v, (int, float)) or not math.isfinite(v) else f"{v:.{nd}f}"


def markdown(doc: dict) -> str:
    dof = doc["dof"]
    names = ", ".join(doc["actuated"])
    head = (f"| design | Mp {names} [%] | effort peak / unshaped [%] | Ts [s] | "
            + ("Ts φ [s] | " if dof == 3 else "")
            + "PRE [%] | PRV [%] | E(T_c) [J] | delay [s] | design [ms] | end |")
    sep = "|" + "---|" * (head.count("|") - 1)
    pose = lambda p: "(" + ", ".join(f"{v:.4g}" for v in p[:2]) + (  # noqa: E731
        f", {math.degrees(p[2]):.3g}°" if dof == 3 else "") + ")"
    lines = [f"# Shaper table: {doc['preset']} (planar, dof {dof}), move {pose(doc['start'])} → "
             f"{pose(doc['goal'])}", "",
             f"{doc['runs']} runs ({doc['integrator']['method']} dt = {doc['integrator']['dt']:g} s, "
             f"{doc['control']} PD, {doc['duration_s']:g} s each) in {doc['wall_s']:.1f} s "
             f"({doc['execution']}). "
             "PRE = 100 E_shaped(t_s)/E_unshaped(t_s) at each design's end t_s; Ts: 2 % settling of the "
             f"platform position; E(T_c) at T_c = {doc['common_time_s']:.3f} s.", "", head, sep]
    for r in doc["rows"]:
        if "error" in r:
            continue
        failed = r["outcome"] == "failed"
        cells = [label(r), ", ".join(_f(v, 1) for v in r["overshoot_pct"]),
                 ", ".join(_f(100 * v, 0) for v in r["peak_effort_ratio"]), _f(r["settling_time_s"])]
        if dof == 3:
            cells.append(_f(r["settling_time_phi_s"]))
        cells += ["✗" if failed else _f(r["pre_pct"], 3), "✗" if failed else _f(r["prv_pct"], 1),
                  "—" if r["energy_common_J"] is None else f"{r['energy_common_J']:.2e}", _f(r["delay_s"], 3),
                  _f(r["design_ms"], 1), r["why"] if failed else r["outcome"]]
        lines.append("| " + " | ".join(cells) + " |")
    s = doc["summary"]
    if s["target_met"]:
        r = s["best_meeting_target"]
        lines += ["", f"**Target met:** {label(r)} leaves PRE = {r['pre_pct']:.3f} % "
                  f"(<= {s['pre_target_pct']:g} %) with {r['delay_s']:.3f} s added, the least delay of those "
                  "that meet it."]
    elif s["lowest_pre"] is not None:
        r = s["lowest_pre"]
        lines += ["", f"**Target not met:** the lowest PRE is {r['pre_pct']:.3f} % ({label(r)})."]
    errs = [r for r in doc["rows"] if "error" in r]
    if errs:
        lines += ["", "Designs that could not be made:", ""] + [f"- {label(r)}: {r['error']}" for r in errs]
    return "\n".join(lines) + "\n"


def _write_csv(rows, desc, path) -> None:
    from bringup_scripts.files import atomic_path

    acts = list(desc.actuated_names)
    cols = (["family", "modes", "design", "profile", "n_impulses", "delay_s"]
            + [f"overshoot_{a}_pct" for a in acts] + [f"effort_ratio_{a}" for a in acts]
            + ["settling_time_s"] + (["settling_time_phi_s"] if desc.dof == 3 else [])
            + ["settling_reduction_pct", "pre_pct", "prv_pct", "energy_common_J", "design_ms", "error",
               "final_error_m", "outcome"])
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            ov = r.get("overshoot_pct") or [None] * len(acts)
            er = r.get("peak_effort_ratio") or [None] * len(acts)
            w.writerow([r["family"], r["modes"], r["design"], r["profile"], r.get("n_impulses"),
                        r.get("delay_s"), *ov, *er, r.get("settling_time_s")]
                       + ([r.get("settling_time_phi_s")] if desc.dof == 3 else [])
                       + [r.get("settling_reduction_pct"), r.get("pre_pct"), r.get("prv_pct"),
                          r.get("energy_common_J"), r.get("design_ms"), r.get("error", ""),
                          r.get("final_error_m"), r.get("outcome", "")])


def _response_plot(model, sc, unshaped, path) -> Path:
    """The unshaped move against mean ZV (all modes) and the refined ZV."""
    from bringup_scripts.plots import plot_planar_run
    from bringup_scripts.simulation.planar_runner import simulate_planar_move
    from pkm_shaper.planning import ShaperConfig

    runs = {"unshaped": unshaped}
    for design in ("mean", "refined"):
        try:
            runs[f"ZV all {design}"] = simulate_planar_move(model, sc, ShaperConfig("zv", "all", design),
                                                            unshaped=unshaped,
                                                            refine_settings=planar_refine_settings()).shaped
        except ValueError:
            pass
    return Path(plot_planar_run(runs, path, title=f"{model.desc.name}: unshaped, mean and refined ZV"))
