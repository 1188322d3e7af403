"""Tables and reports never show a failed move's PRE as a success (the task-space outcome)."""

from pathlib import Path

import pytest

from bringup_scripts import demo_runs as demo
from bringup_scripts.studies import table
from bringup_scripts.studies.workspace import TRAJECTORIES
from bringup_scripts.studies.campaign_report import markdown
from pkm_msgs_py.robot import load_preset

WHY = "ended in the other assembly mode and another working mode (chain 2), 0.777 m from the goal"


def _demo_row(design, pre, outcome="ok", why="E 0.039 mm from the goal (band 2 mm)"):
    return {"move": "C", "kind": "shaped", "design": design, "overshoot_pct": [2.6, 0.1],
            "settling_time_s": 0.53, "peak_torque": [14.75, 41.61], "pre_pct": pre, "prv_pct": 0.2,
            "shaper_duration_s": 0.557,
            "outcome": outcome, "why": why}


def test_the_demo_table_is_unchanged_for_moves_on_their_goal_and_flags_a_failed_one():
    text = demo._table([_demo_row("zv/all/refined", 0.0141), _demo_row("zv/high/mean", 0.02, "failed", WHY)])
    lines = text.splitlines()
    # the README's row, unchanged
    assert lines[2] == "| C | zv/all/refined | 2.6, 0.1 | 0.53 | 14.75, 41.61 | 0.014 | 0.557 |"
    assert lines[3] == "| C | zv/high/mean | 2.6, 0.1 | 0.53 | 14.75, 41.61 | ✗ failed | 0.557 |"
    assert f"✗ C zv/high/mean: {WHY}" in text and "0.020" not in text


def _table_row(design, pre, energy, outcome, delay=0.5):
    return {"move": "B", "family": "zv", "modes": "all", "design": design, "profile": "step", "n_impulses": 4,
            "delay_s": delay, "overshoot_pct": [1.0, 1.0], "peak_torque_ratio": [0.4, 0.4],
            "settling_time_s": 0.5, "settling_reduction_pct": 90.0, "pre_pct": pre, "prv_pct": 1.0,
            "energy_common_J": energy, "final_error_m": 0.777 if outcome == "failed" else 4e-5,
            "outcome": outcome, "why": WHY if outcome == "failed" else "E 0.04 mm from the goal (band 2 mm)"}


def test_the_table_neither_ranks_nor_picks_a_failed_move_and_its_markdown_flags_it():
    base = {**_table_row("-", 100.0, 1e-3, "ok"), "family": "none", "modes": "-"}
    rows = [base, _table_row("mean", 0.5, 1e-4, "ok", 0.6), _table_row("refined", 0.01, 6e-7, "ok", 0.57),
            _table_row("final", 0.001, 1e-9, "failed", 0.1)]           # lowest PRE, energy and delay
    s = table._summarise(rows, ["B"], {"B": {"common_time_s": 2.67}})["B"]
    assert s["best_meeting_target"]["design"] == "refined" and s["lowest_pre"]["design"] == "refined"
    assert [r["design"] for r in s["best_by_common_energy"]] == ["refined", "mean"]
    md = table.report_markdown({"preset": "paper", "integrator": {"method": "rk4", "dt": 1e-3}, "runs": 4,
                          "moves": {"B": {}}, "wall_s": 1.0, "study_wall_s": 2.0, "execution": "here",
                          "summary": {"B": s}, "rows": rows})
    assert "4 runs (3 shaped, 1 unshaped baselines)" in md
    assert f"- zv/all/final on B: {WHY}" in md
    final = next(ln for ln in md.splitlines() if ln.startswith("| zv/all/final |"))   # among the paper's rows
    assert "| ✗ | ✗ |" in final and final.endswith(f"| ✗ {WHY} |") and "0.00" not in final
    refined = next(ln for ln in md.splitlines() if ln.startswith("| zv/all/refined |"))
    assert "| 0.01 | 1.0 |" in refined and refined.endswith("| 0.04 mm |")


def test_the_campaign_report_counts_failed_runs_apart_and_names_them_among_the_worst():
    case = {"item": 0, "scenario": 3, "pre_pct": 0.01, "outcome": "failed", "why": WHY, "move": "random",
            "start": [1.5, 0.2], "goal": [0.5, 0.0], "params": {}, "control_rate": None,
            "command": "pkm simulate"}
    stats = {"n": 1, "mean": 0.5, "p50": 0.5, "p95": 0.5, "p99": 0.5, "max": 0.5}
    doc = {"campaign": "c", "rows": 2, "expected_rows": 2, "scenarios": 2, "complete": True, "last_run": {},
           "designs": {"refined": {"runs": 2, "errors": 0, "failed": 1, "first_errors": [], "pre_pct": stats,
                                   "settling_time_s": stats, "worst": [case]}}}
    md = markdown(doc)
    assert "| refined | 2 | 0 | 1 | 0.5 |" in md
    assert f"- scenario 3: failed ({WHY}), move random" in md and "PRE 0.01" not in md


@pytest.mark.parametrize("move", ["B"])
def test_a_table_row_carries_its_final_error_and_outcome(move, tmp_path):
    doc = table.run_table(load_preset("paper"), Path(tmp_path), moves=(move,), families=("zv",),
                          designs=("mean",), modes=("all",), plots=False, quiet=True, refined=False)
    for r in doc["rows"]:
        assert r["outcome"] == "ok" and r["final_error_m"] < 0.02 * 0.1, r
    header = (tmp_path / "table.csv").read_text().splitlines()[0]
    assert header.endswith(",error,final_error_m,outcome") and TRAJECTORIES[move]
