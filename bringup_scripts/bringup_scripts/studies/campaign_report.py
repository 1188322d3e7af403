"""``pkm campaign report DIR``: the distributions of a campaign and its worst cases.

Per design: PRE percentiles (p50/p95/p99/max), a histogram and CDF of PRE, PRE over the
workspace (each move at its mid-point), the runs that failed (the platform ended off its goal
or in other modes: counted apart, left out of the PRE figures and listed first among the
worst), and the worst runs, each with the single
``pkm simulate`` command that reproduces it (its drawn robot written as a params file
under ``report/robots/``). Writes ``report/report.md``, ``report/report.json``,
``report/rows.csv``, ``report/pre_distribution.png`` and ``report/pre_workspace.png``.
"""

from __future__ import annotations

import csv
import json
import math
import shlex
from pathlib import Path

import numpy as np

from bringup_scripts.studies.engine import EngineError, read_manifest, read_rows
from bringup_scripts.studies.campaign_common import NOMINAL_FILE, SPEC_FILE

__all__ = ["campaign_report", "reproduce_command", "write_params_file", "pre_stats", "markdown", "SPEC_FILE",
           "NOMINAL_FILE"]

PERCENTILES = (50, 95, 99)


def write_params_file(robot, path) -> Path:
    """``robot`` as a ROS 2 params file (robot/control/limits sections), atomically."""
    from bringup_scripts.files import write_text_atomic
    from bringup_scripts.params_yaml import robot_params_text

    return write_text_atomic(path, robot_params_text(robot))


def _num(x: float) -> str:
    """A float as the shortest text that reads back as the same float."""
    return repr(float(x))


def reproduce_command(row: dict, spec: dict, campaign_dir, plant_file=None) -> str:
    """The ``pkm simulate`` command that runs the row's move on its robot with its design.

    spec : the campaign's spec.json (robot source, design model, timing). plant_file: the
    drawn robot's params file (None when the row's robot is the nominal).
    """
    if spec.get("kind") == "planar":
        from bringup_scripts.studies.planar_campaign import planar_reproduce_command

        return planar_reproduce_command(row, spec, campaign_dir, plant_file)
    family, modes, design, *profile = row["design"].split("/")
    campaign_dir = Path(campaign_dir)
    src = spec["robot_source"]
    model = (["--preset", src["preset"]] if "preset" in src
             else ["--params", str(campaign_dir / NOMINAL_FILE)])
    if spec["design_model"] == "sampled" and plant_file is not None:
        robot = ["--params", str(plant_file)]
    else:
        robot = model + (["--plant-params", str(plant_file)] if plant_file is not None else [])
    cmd = ["pkm", "simulate", *robot,
           "--start", f"{_num(row['start'][0])},{_num(row['start'][1])}",
           "--goal", f"{_num(row['goal'][0])},{_num(row['goal'][1])}",
           "--shaper", family, "--modes", modes, "--design", design]
    if profile:
        cmd += ["--profile", profile[0]]
    cmd += ["--integrator", spec["integrator"], "--dt", _num(spec["dt"]),
            "--duration", _num(spec["duration"])]
    if row["control_rate"] is not None:
        cmd += ["--control-rate", _num(row["control_rate"])]
    return shlex.join(cmd)


def pre_stats(values) -> dict:
    """n, mean, p50/p95/p99 and max of the finite values."""
    x = np.asarray([v for v in values if v is not None], float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0, "mean": None, **{f"p{p}": None for p in PERCENTILES}, "max": None}
    return {"n": int(x.size), "mean": float(x.mean()),
            **{f"p{p}": float(np.percentile(x, p)) for p in PERCENTILES}, "max": float(x.max())}


def report_plots(rows_by_design: dict, out: Path, title: str) -> list[Path]:
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save

    rows_by_design = {k: [r for r in rs if not _failed(r)] for k, rs in rows_by_design.items()}

    paths = []
    fig, (ah, ac) = plt.subplots(1, 2, figsize=(14, 5))
    finite = [r["pre_pct"] for rs in rows_by_design.values() for r in rs
              if r.get("pre_pct") is not None and r["pre_pct"] > 0]
    lo, hi = (min(finite), max(finite)) if finite else (1e-3, 1e2)
    bins = np.logspace(math.floor(math.log10(lo)), math.ceil(math.log10(hi)), 60)
    for label, rs in rows_by_design.items():
        pre = np.sort([r["pre_pct"] for r in rs if r.get("pre_pct") is not None and r["pre_pct"] > 0])
        if pre.size == 0:
            continue
        ah.hist(pre, bins=bins, histtype="step", lw=1.5, label=f"{label} (n = {pre.size})")
        ac.plot(pre, np.arange(1, pre.size + 1) / pre.size, lw=1.5, label=label)
    for a in (ah, ac):
        a.set_xscale("log")
        a.grid(alpha=0.3, which="both")
        a.set_xlabel("PRE [%] (residual energy at the end of the command / unshaped)")
        a.legend(fontsize=8)
    ah.set(ylabel="runs", title="PRE histogram per design")
    ac.set(ylabel="fraction of runs ≤ PRE", title="PRE CDF per design")
    fig.suptitle(title)
    fig.tight_layout()
    paths.append(save(fig, out / "pre_distribution.png"))

    n = len(rows_by_design)
    fig, axs = plt.subplots(1, n, figsize=(6.5 * n, 5.5), squeeze=False)
    for ax, (label, rs) in zip(axs[0], rows_by_design.items()):
        ok = [r for r in rs if r.get("pre_pct") is not None and r["pre_pct"] > 0]
        if ok:
            mid = np.array([(np.asarray(r["start"]) + np.asarray(r["goal"])) / 2 for r in ok])
            sc = ax.scatter(mid[:, 0], mid[:, 1], c=np.log10([r["pre_pct"] for r in ok]), s=6, cmap="viridis",
                            vmin=math.log10(lo), vmax=math.log10(hi))
            fig.colorbar(sc, ax=ax, shrink=0.85, label="log10 PRE [%]")
        ax.set(title=label, xlabel="x [m]", ylabel="y [m]", aspect="equal")
        ax.grid(alpha=0.3)
    fig.suptitle(f"{title}: PRE over the workspace (each move at its mid-point)")
    fig.tight_layout()
    paths.append(save(fig, out / "pre_workspace.png"))
    return paths


def _write_csv(rows: list[dict], path: Path) -> None:
    from bringup_scripts.files import atomic_path

    params = sorted({k for r in rows for k in r.get("params", {})})
    scalar = ["item", "scenario", "design", "move", "start_x", "start_y", "goal_x", "goal_y", "control_rate",
              *params, "pre_pct", "prv_pct", "t_s", "settling_time_s", "unshaped_settling_time_s",
              "final_error_m", "crossings", "design_status", "error", "unshaped_s", "run_s", "outcome",
              "outcome_why"]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(scalar)
        for r in rows:
            t = r.get("timing", {})
            p = r.get("params", {})
            w.writerow([r["item"], r["scenario"], r["design"], r["move"], *r["start"], *r["goal"],
                        r["control_rate"] if r["control_rate"] is not None else "continuous",
                        *[json.dumps(p[k]) if isinstance(p.get(k), list) else p.get(k) for k in params],
                        r.get("pre_pct"), r.get("prv_pct"), r.get("t_s"), r.get("settling_time_s"),
                        r.get("unshaped_settling_time_s"), r.get("final_error_m"), r.get("crossings"),
                        r.get("design_status"), r.get("error") or "", t.get("unshaped_s"), t.get("run_s"),
                        r.get("outcome") or "", r.get("outcome_why") or ""])


def campaign_report(campaign_dir, out_dir=None, worst: int = 5, plots: bool = True) -> dict:
    """Summarise a campaign directory; write the report files into ``out_dir`` (DIR/report).

    Returns the JSON document (also report.json): per design the PRE statistics and the
    worst runs with their reproducing commands; how complete the campaign is.
    """
    from bringup_scripts.studies.campaign_common import plant_of
    from bringup_scripts.files import write_text_atomic
    from pkm_msgs_py.robot import load_params_file, load_preset

    campaign_dir = Path(campaign_dir)
    manifest = read_manifest(campaign_dir)
    spec_path = campaign_dir / SPEC_FILE
    if manifest is None or not spec_path.exists():
        raise EngineError(f"{campaign_dir}: not a campaign directory (no {SPEC_FILE} / campaign.json; "
                          "make one with pkm campaign run)")
    if int(worst) != worst or worst < 0:
        raise EngineError(f"worst = {worst!r}: expected an integer >= 0")
    spec = json.loads(spec_path.read_text())
    rows = read_rows(campaign_dir)
    out = Path(out_dir) if out_dir is not None else campaign_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    src = spec["robot_source"]
    nominal = load_preset(src["preset"]) if "preset" in src else load_params_file(campaign_dir / NOMINAL_FILE)
    by_design: dict[str, list[dict]] = {label: [] for label in spec["designs"]}
    for r in rows:
        by_design.setdefault(r["design"], []).append(r)
    summary = {}
    for label, rs in by_design.items():
        # a run that ended off its goal or in other modes is the worst there is, and its PRE no
        # success: such runs come first among the worst and stay out of the PRE statistics
        failed = [r for r in rs if _failed(r)]
        kept = [r for r in rs if not _failed(r)]
        ranked = failed + sorted((r for r in kept if r.get("pre_pct") is not None),
                                 key=lambda r: -r["pre_pct"])
        cases = []
        for r in ranked[:worst]:
            plant_file = None
            if r["params"]:
                plant_file = out / "robots" / f"scenario_{r['scenario']:07d}.yaml"
                plant_file.parent.mkdir(parents=True, exist_ok=True)
                write_params_file(plant_of(nominal, r["params"]), plant_file)
            cases.append({"item": r["item"], "scenario": r["scenario"], "pre_pct": r["pre_pct"],
                          "outcome": r.get("outcome"), "why": r.get("outcome_why"),
                          "move": r["move"], "start": r["start"], "goal": r["goal"], "params": r["params"],
                          "control_rate": r["control_rate"],
                          "command": reproduce_command(r, spec, campaign_dir, plant_file)})
        errors = [r for r in rs if r.get("error")]
        summary[label] = {"runs": len(rs), "errors": len(errors), "failed": len(failed),
                          "first_errors": [f"scenario {r['scenario']}: {r['error']}" for r in errors[:3]],
                          "pre_pct": pre_stats(r.get("pre_pct") for r in kept),
                          "settling_time_s": pre_stats(r.get("settling_time_s") for r in kept),
                          "worst": cases}
    last = manifest.get("last_run", {})
    doc = {"campaign": spec["name"], "dir": str(campaign_dir), "scenarios": manifest["items"],
           "rows": len(rows), "expected_rows": manifest["items"] * len(spec["designs"]),
           "complete": bool(manifest.get("complete")), "last_run": last, "designs": summary,
           "files": {}}
    _write_csv(rows, out / "rows.csv")
    doc["files"]["csv"] = str(out / "rows.csv")
    if plots and rows:
        doc["files"]["png"] = [str(p) for p in report_plots(by_design, out, f"campaign {spec['name']}")]
    write_text_atomic(out / "report.md", markdown(doc))
    write_text_atomic(out / "report.json", json.dumps(doc, indent=1))
    doc["files"]["markdown"], doc["files"]["json"] = str(out / "report.md"), str(out / "report.json")
    return doc


def _failed(r: dict) -> bool:
    """The run ended off its goal or in other modes (its row's outcome, pkm_plant.outcome)."""
    return r.get("outcome") == "failed"


def _f(v, nd=4) -> str:
    return "—" if v is None else f"{v:.{nd}g}"


def markdown(doc: dict) -> str:
    """The report as Markdown (also what `pkm campaign report` prints, without the header)."""
    lines = [f"# Campaign `{doc['campaign']}`", "",
             f"{doc['rows']} of {doc['expected_rows']} runs ({doc['scenarios']} scenarios)"
             + ("" if doc["complete"] else
                " — **incomplete**: run the same `pkm campaign run` again to finish"),
             ""]
    last = doc.get("last_run") or {}
    if last:
        lines += [f"Last run: {last.get('items_run')} scenarios on {last.get('execution')} in "
                  f"{_f(last.get('wall_s'), 4)} s (+ {_f(last.get('startup_s'), 3)} s start-up), chunks of "
                  f"{last.get('chunk_size')}.", ""]
    lines += ["| design | runs | errors | failed | PRE mean [%] | p50 | p95 | p99 | max "
              "| settling p50 / p95 [s] |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for label, s in doc["designs"].items():
        p, ts = s["pre_pct"], s["settling_time_s"]
        lines.append(f"| {label} | {s['runs']} | {s['errors']} | {s.get('failed', 0)} | {_f(p['mean'])} "
                     f"| {_f(p['p50'])} "
                     f"| {_f(p['p95'])} | {_f(p['p99'])} | {_f(p['max'])} "
                     f"| {_f(ts['p50'], 3)} / {_f(ts['p95'], 3)} |")
    for label, s in doc["designs"].items():
        if not s["worst"]:
            continue
        lines += ["", f"## Worst {len(s['worst'])} of {label}", ""]
        for c in s["worst"]:
            params = ", ".join(f"{k} = {_f(v, 5) if not isinstance(v, list) else v}"
                               for k, v in c["params"].items())
            pre = (f"failed ({c['why']})" if c.get("outcome") == "failed" else f"PRE {_f(c['pre_pct'])} %")
            lines += [f"- scenario {c['scenario']}: {pre}, move {c['move']} "
                      f"({c['start'][0]:.4f}, {c['start'][1]:.4f}) → ({c['goal'][0]:.4f}, {c['goal'][1]:.4f})"
                      + (f", {params}" if params else ""),
                      f"  `{c['command']}`"]
        for e in s["first_errors"]:
            lines.append(f"- error: {e}")
    return "\n".join(lines) + "\n"
