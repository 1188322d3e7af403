"""`pkm study table`, `pkm study robustness --refined` and `pkm campaign` on planar descriptions:
the table's rows of a 3-RRR move (refined ZV within the PRE target, mean ZV above it), its rows
equal to `pkm simulate`'s, the robustness of mean and refined ZV on perturbed robots, a campaign of
a few runs with the `pkm simulate` command that reproduces each worst run, and the one-line errors
(a platform angle for a dof-2 robot, the five-bar's options on a planar robot and back)."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import shlex

import pytest

from bringup_scripts import cli

#: A 3-RRR move from home where mean ZV leaves PRE > 0.1 % and the refined design < 0.1 %.
GOAL_DEG = (-0.08, -0.04, 10.0)
GOAL = (-0.08, -0.04, math.radians(10.0))


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(argv))
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    from bringup_scripts.studies.planar_table import run_planar_table
    from pkm_msgs_py.robot import load_preset

    out = tmp_path_factory.mktemp("planar_table")
    doc = run_planar_table(load_preset("3rrr"), out, goal=GOAL, families=("zv",),
                           designs=("initial", "mean"), modes=("all",), duration=3.0, plots=False)
    return doc, out


def test_table_rows_of_a_3rrr_move(table):
    doc, out = table
    rows = {f"{r['family']}/{r['modes']}/{r['design']}": r for r in doc["rows"]}
    assert set(rows) == {"none/-/-", "zv/all/initial", "zv/all/mean", "zv/all/refined"}
    assert all(r["outcome"] == "ok" for r in rows.values()), [r["why"] for r in rows.values()]
    refined, mean = rows["zv/all/refined"], rows["zv/all/mean"]
    assert refined["pre_pct"] <= 0.1 < mean["pre_pct"]          # the target, mean ZV beside it
    assert doc["summary"]["refined_zv"] is refined and doc["summary"]["mean_zv"] is mean
    assert refined["design_ms"] > 0 and mean["design_ms"] > 0
    assert len(mean["overshoot_pct"]) == 3 and rows["none/-/-"]["pre_pct"] == 100.0
    assert max(mean["overshoot_pct"]) < max(rows["none/-/-"]["overshoot_pct"]) / 10
    assert doc["common_time_s"] == pytest.approx(max(rows["zv/all/initial"]["delay_s"], mean["delay_s"]))
    with open(out / "table.csv") as fh:
        csv_rows = list(csv.DictReader(fh))
    assert [r["design"] for r in csv_rows] == ["-", "initial", "mean", "refined"]
    assert {"overshoot_c1_0R_pct", "overshoot_c3_0R_pct", "settling_time_phi_s",
            "design_ms"} <= set(csv_rows[0])
    assert float(csv_rows[3]["pre_pct"]) == refined["pre_pct"]
    assert "zv/all/refined" in (out / "table.md").read_text()


def test_table_row_is_pkm_simulate(table):
    doc, _ = table
    refined = next(r for r in doc["rows"] if r["design"] == "refined")
    code, js, err = run("simulate", "--preset", "3rrr", "--start=0,0,0",
                        "--goal=" + ",".join(map(str, GOAL_DEG)), "--shaper", "zv", "--modes", "all",
                        "--design", "refined", "--integrator", "rk4", "--dt", "1e-3", "--duration", "3",
                        "--json")
    assert code == 0, err
    assert json.loads(js)["metrics"]["pre_pct"] == pytest.approx(refined["pre_pct"], rel=1e-9)


def test_robustness_of_mean_and_refined_zv_on_perturbed_robots(tmp_path):
    from bringup_scripts.studies.planar_refine import planar_refined_monte_carlo
    from pkm_msgs_py.robot import load_preset

    # the command: the modes' study and, with --refined, the move's Monte Carlo, in one JSON
    code, js, err = run("study", "robustness", "--preset", "3rrr", "--runs", "5", "--families", "zv",
                        "--refined", "--goal=" + ",".join(map(str, GOAL_DEG)), "--move-runs", "2",
                        "--seed", "1", "--workers", "1", "--out", str(tmp_path), "--json")
    assert code == 0, err
    doc = json.loads(js)
    assert doc["nominal_modes"] and doc["refined"]["n_runs"] == 2 and "samples" not in doc["refined"]
    res = json.loads((tmp_path / "refined.json").read_text())
    assert (tmp_path / "refined.md").read_text().count("\n") == 5
    assert res["refined"]["nominal_pre_pct"] <= 0.1 < res["mean_zv"]["nominal_pre_pct"]
    assert res["refined"]["failed"] == res["mean_zv"]["failed"] == 0 and len(res["samples"]) == 2
    assert res["goal"] == pytest.approx(GOAL, abs=1e-15) and res["perturbed"] == doc["config"]["perturbed"]
    # the perturbed robots leave other PREs than the nominal, the refined design stays the lower
    pre = [s["refined"]["pre_pct"] for s in res["samples"]]
    assert all(p != res["refined"]["nominal_pre_pct"] for p in pre)
    assert res["refined"]["max_pre_pct"] < res["mean_zv"]["median_pre_pct"]
    assert 0 < res["refined"]["max_prv_pct"] == max(s["refined"]["prv_pct"] for s in res["samples"])
    # a tiny perturbation gives the nominal PRE
    desc = load_preset("3rrr")
    tiny = planar_refined_monte_carlo(desc, desc.home, GOAL, n_runs=1, seed=1, perturbation=1e-9,
                                      duration=3.0)
    assert tiny["samples"][0]["mean_zv"]["pre_pct"] == pytest.approx(tiny["mean_zv"]["nominal_pre_pct"],
                                                                     rel=1e-5)


def test_campaign_of_planar_runs_and_their_pkm_simulate_commands(tmp_path):
    from bringup_scripts.studies.campaign_report import campaign_report
    from bringup_scripts.studies.campaign_runs import run_campaign
    from bringup_scripts.studies.campaign_spec import parse_spec
    from bringup_scripts.studies.engine import Execution

    spec = parse_spec({"name": "planar", "seed": 4, "scenarios": 2,
                       "robot": {"preset": "3rrr", "design_model": "sampled"},
                       "parameters": {"robot.platform.mass": {"uniform": [-0.1, 0.1], "relative": True}},
                       "moves": {"random": {"distance": [0.03, 0.06], "rotation": [0.05, 0.15]}},
                       "designs": ["zv/all/refined"], "timing": {"duration": 2.0}})
    res = run_campaign(spec, tmp_path / "c", Execution(workers=1))
    rows = res.results
    assert len(rows) == 2 and all(r["error"] is None and r["outcome"] == "ok" for r in rows)
    for r in rows:
        assert len(r["start"]) == 3 and 0.03 <= math.dist(r["start"][:2], r["goal"][:2]) <= 0.06
        assert 0.05 <= abs(r["goal"][2] - r["start"][2]) <= 0.15
        assert r["pre_pct"] < 1.0
    doc = campaign_report(tmp_path / "c", tmp_path / "report", worst=1, plots=False)
    worst = doc["designs"]["zv/all/refined"]["worst"][0]
    assert worst["pre_pct"] == max(r["pre_pct"] for r in rows)
    argv = shlex.split(worst["command"])
    assert argv[:3] == ["pkm", "simulate", "--params"]
    phi_deg = float(next(a for a in argv if a.startswith("--goal=")).split(",")[2])
    assert phi_deg == pytest.approx(math.degrees(worst["goal"][2]))        # degrees on the command line
    code, js, err = run(*argv[1:], "--json")
    assert code == 0, err
    assert json.loads(js)["metrics"]["pre_pct"] == pytest.approx(worst["pre_pct"], rel=1e-9)


def test_planar_studies_errors_in_one_line(tmp_path):
    from bringup_scripts.params_yaml import robot_params_text
    from bringup_scripts.studies.campaign_spec import SpecError, parse_spec
    from pkm_msgs_py.planar import five_bar_as_planar
    from pkm_msgs_py.robot import load_preset

    dof2 = tmp_path / "five_bar_planar.yaml"
    dof2.write_text(robot_params_text(five_bar_as_planar(load_preset("paper"), name="fb2")))
    out = str(tmp_path / "out")
    cases = [
        (("study", "table", "--params", str(dof2), "--goal=0.1,0.3,5"),
         "--goal 0.1,0.3,5: robot 'five_bar_planar' has dof 2: expected X,Y (m)"),
        (("study", "table", "--preset", "3rrr", "--moves", "A"),
         "--moves A: the trajectories A, B, C are the five-bar's"),
        (("study", "table", "--start", "0.1,0.2"), "--start: robot 'paper' is the five-bar"),
        (("study", "robustness", "--preset", "3rrr", "--refined", "--goal", "0.1,0.1"),
         "--goal 0.1,0.1: robot '3rrr' has dof 3: expected X,Y,PHI_DEG"),
        (("study", "robustness", "--preset", "3rrr", "--goal", "0.1,0.1,3"),
         "--goal: the simulated move of a planar robot's study comes with --refined"),
    ]
    for argv, want in cases:
        code, _, err = run(*argv, "--out", out)
        assert code == 2 and err.startswith(f"pkm study: error: {want}") and err.count("\n") == 1, err
    base = {"scenarios": 1, "robot": {"preset": "3rrr"}, "designs": ["zv/all/mean"]}
    for doc, want in (
        ({"moves": {"random": {"distance": [0.02, 0.05]}},
          "parameters": {"robot.platform.mass": {"uniform": [-0.1, 0.1], "relative": True}}},
         "robot.design_model = 'nominal': a planar robot's drawn parameters"),
        ({"moves": {"choice": [{"start": [0, 0], "goal": [0.05, 0]}]}},
         "moves.choice[0].start = [0, 0]: expected 3"),
        ({"moves": {"choice": ["A"]}}, "moves.choice[0] = 'A': a planar robot's move is {start: [x, y, phi]"),
        ({"moves": {"random": {"distance": [0.02, 0.05], "margins": {}}}},
         "moves.random.margins: unknown key"),
    ):
        with pytest.raises(SpecError) as exc:
            parse_spec({**base, **doc})
        assert str(exc.value).startswith(want) and "\n" not in str(exc.value)
    assert not (tmp_path / "out").exists()


def test_the_docs_planar_campaign_spec_parses():
    from pathlib import Path

    from bringup_scripts.studies.campaign_spec import load_spec
    from bringup_scripts.studies.planar_campaign import PlanarRandomMoves

    spec = load_spec(Path(__file__).resolve().parents[2] / "docs" / "campaigns" / "planar.yaml")
    assert spec.nominal.name == "3rrr" and spec.runs == 40 and isinstance(spec.moves, PlanarRandomMoves)
    assert spec.moves.rotation == (0.05, 0.2) and spec.design_model == "sampled"
