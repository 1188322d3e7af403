"""`pkm simulate` / `pkm poles` as a user runs them: the JSON contract, the trace, the plot,
and one clear line with a non-zero exit for every bad argument."""

import csv
import json
import subprocess
import sys

import pytest

from bringup_scripts.cli import main

PKM = [sys.executable, "-m", "bringup_scripts.cli"]


def run_cli(*args, timeout=120):
    return subprocess.run(PKM + list(args), capture_output=True, text=True, timeout=timeout)


def test_simulate_json_has_the_contract_fields(tmp_path, capsys):
    trace = tmp_path / "b.csv"
    assert (
        main(
            [
                "simulate",
                "--start",
                "0.6,1.15",
                "--goal",
                "0.7,1.15",
                "--duration",
                "2",
                "--json",
                "--trace",
                str(trace),
                "--shaper",
                "zv",
            ]
        )
        == 0
    )
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["final"]["q"]) == 4 and len(doc["final"]["qd"]) == 4 and len(doc["final"]["ee"]) == 2
    m = doc["metrics"]
    for key in ("overshoot_pct", "peak_torque"):
        assert len(m[key]) == 2
    assert "settling_time_s" in m and m["max_constraint_residual_m"] < 1e-10
    for key in ("pre_pct", "prv_pct", "shaper_duration_s"):
        assert isinstance(m[key], float)
    assert set(doc["shaper"]) >= {"times_s", "amplitudes", "poles"}
    with open(trace) as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:15] == [
        "t",
        "theta1",
        "phi1",
        "theta2",
        "phi2",
        "dtheta1",
        "dphi1",
        "dtheta2",
        "dphi2",
        "tau1",
        "tau2",
        "ref1",
        "ref2",
        "x",
        "y",
    ]
    assert len(rows) == 2002 and float(rows[-1][0]) == pytest.approx(2.0)


def test_simulate_text_output_and_plot(tmp_path, capsys):
    png = tmp_path / "c.png"
    assert (
        main(
            [
                "simulate",
                "--start",
                "0.2,0.6",
                "--goal",
                "0.5,1.15",
                "--duration",
                "1.5",
                "--plot",
                str(png),
                "--integrator",
                "rk4",
                "--dt",
                "1e-3",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "singularity crossings:" in out and "parallel at 0.26" in out and "parallel at 0.81" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_poles_json_sorted_by_frequency(capsys):
    assert main(["poles", "0.65", "1.15", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    f = [m["f_hz"] for m in doc["modes"]]
    assert f == sorted(f) and abs(f[0] - 1.196981) < 1e-6 and len(doc["q"]) == 4


@pytest.mark.parametrize(
    "args,needle",
    [
        (["simulate", "--start", "5,5", "--goal", "0.7,1.15"], "out of reach of chain"),
        (["simulate", "--start", "0.6,1.15", "--goal", "nan,1.15"], "must be finite"),
        (["simulate", "--start", "0.6,1.15", "--goal", "0.7"], "is not a point X,Y"),
        (
            ["simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15", "--params", "/nonexistent.yaml"],
            "nonexistent",
        ),
        (["simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15", "--control-rate", "fast"], "continuous"),
        (
            ["simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15", "--profile", "zigzag"],
            "profile = 'zigzag'",
        ),
        (
            ["simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15", "--duration", "-2"],
            "expected a finite number > 0",
        ),
        (["poles", "9", "9"], "out of reach"),
    ],
)
def test_bad_arguments_exit_nonzero_with_one_line(args, needle):
    p = run_cli(*args)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.strip().splitlines() if ln]
    assert "Traceback" not in p.stderr
    assert needle in p.stderr, p.stderr
    assert len([ln for ln in lines if "error" in ln]) == 1


def test_singular_start_is_refused(tmp_path):
    # a point on the parallel-singularity locus of the working mode: |sin(phi1 - phi2)| ~ 0
    import numpy as np
    from pkm_msgs_py.robot import load_preset
    from pkm_shaper.modal import modes_many

    r = load_preset()
    xs, ys = np.meshgrid(np.linspace(0.0, 1.2, 121), np.linspace(0.0, 1.6, 161))
    q = modes_many(r, np.stack([xs, ys], -1))["q"]
    s = np.abs(np.sin(q[..., 1] - q[..., 3]))
    i = np.nanargmin(np.where(np.isfinite(s), s, np.inf))
    x, y = xs.flat[i], ys.flat[i]
    p = run_cli("simulate", "--start", f"{x},{y}", "--goal", "0.6,1.15", "--duration", "0.5")
    assert p.returncode == 2 and "singularity" in p.stderr and "Traceback" not in p.stderr


def test_help_on_every_subcommand():
    for sub in (["simulate"], ["poles"], ["study", "table"], ["study", "map"]):
        p = run_cli(*sub, "--help", timeout=60)
        assert p.returncode == 0 and "usage: pkm" in p.stdout


def test_simulate_refined_with_plant_params(tmp_path, capsys):
    """--design refined at --control-rate 1000 reports its design; --plant-params runs another
    robot than the model (the design is the same, the outcome is not)."""
    from bringup_scripts.graph.scenario import params_file_of
    from pkm_msgs_py.robot import load_preset

    robot = load_preset("paper")
    plant = params_file_of(robot.replace(mp=0.6), tmp_path)
    base = ["simulate", "--start", "0.2,0.6", "--goal", "0.5,1.15", "--duration", "2", "--shaper", "zv",
            "--design", "refined", "--control-rate", "1000", "--integrator", "rk4", "--dt", "1e-3", "--json"]
    docs = []
    for extra in ([], ["--plant-params", str(plant)]):
        assert main(base + extra) == 0
        docs.append(json.loads(capsys.readouterr().out))
    same, other = docs
    assert same["shaper"]["refinement"]["status"] in ("refined", "partial")
    assert same["shaper"]["times_s"] == other["shaper"]["times_s"]
    assert same["metrics"]["pre_pct"] <= 1.0
    assert other["metrics"]["pre_pct"] != same["metrics"]["pre_pct"]
    r = run_cli("simulate", "--start", "0.2,0.6", "--goal", "0.5,1.15",
                "--plant-params", str(tmp_path / "no.yaml"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "no.yaml" in r.stderr


def test_a_move_that_ends_in_the_other_assembly_mode_fails_and_prints_no_pre(capsys):
    """(1.5, 0.2) -> (0.5, 0): the actuated joints reach their goal, the platform ends on the other
    branch, 1.38 m away; the residual energy (about the actuated goal) is tiny, so only the
    task-space outcome tells: exit 1, the reason, and PRE printed as no success."""
    args = ["simulate", "--start", "1.5,0.2", "--goal", "0.5,0", "--shaper", "zv", "--modes", "all",
            "--design", "refined", "--duration", "3", "--integrator", "rk4", "--dt", "1e-3"]
    assert main(args) == 1
    text = capsys.readouterr().out
    assert "outcome            FAILED: ended in the other assembly mode" in text
    assert "PRE — (failed: ended in the other assembly mode" in text and "PRE 0." not in text
    assert main(args + ["--json"]) == 1
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    oc = doc["outcome"]
    assert oc["failed"] and not oc["mode_ok"] and oc["final_error_m"] > 1.0
    assert doc["metrics"]["outcome"] == oc and "the move failed: ended in the other assembly mode" in cap.err


def test_a_normal_move_ends_ok_on_its_goal(capsys):
    assert main(["simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15", "--shaper", "zv", "--design",
                 "refined", "--integrator", "rk4", "--dt", "1e-3", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["outcome"]["ok"] and doc["outcome"]["final_error_m"] < 1e-4
    assert doc["outcome"]["final_error_m"] == doc["metrics"]["final_error_m"]


def test_a_move_still_ringing_when_the_run_ends_is_not_settled_not_failed(capsys):
    """A under mean ZV has not settled after 6 s (Ts None): said so, exit 0 (the run was too short
    to tell where it comes to rest), its PRE marked."""
    assert main(["simulate", "--start", "0.5,0.5", "--goal", "0.5,0.6", "--shaper", "zv",
                 "--integrator", "rk4", "--dt", "1e-3"]) == 0
    text = capsys.readouterr().out
    assert "outcome            not settled: E 9.89 mm from the goal" in text and "(not settled)" in text


def test_simulate_takes_the_shaper_nodes_settings_where_no_option_says_otherwise():
    """Derived, not copied: `pkm simulate`'s budget, tolerance, modes and profile are the shaper
    node's defaults (pkm_shaper.shaper_params); only the family and the design are offline's own."""
    from bringup_scripts.cli import build_parser
    from bringup_scripts.commands.common import shaper_settings
    from pkm_msgs_py.robot import load_preset
    from pkm_shaper.shaper_params import ShaperSettings

    robot, ap = load_preset("paper"), build_parser("simulate")
    base = ["simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15"]
    node = ShaperSettings.from_values(robot, {})
    offline = shaper_settings(ap.parse_args(base + ["--shaper", "ei"]), robot)
    assert offline.refine == node.refine and dict(offline.values, **{
        "shaper.family": "zv", "shaper.design": "refined"}) == dict(node.values)
    assert offline.config.options == {"v_tol": node.values["shaper.v_tol"]}
    budget = ["--design-evaluations", "7", "--design-lead", "0.1"]
    given = shaper_settings(ap.parse_args(base + budget), robot)
    assert (given.refine.max_evaluations, given.refine.lead_s, given.refine.budget_ms) == (7, 0.1, None)
    with pytest.raises(ValueError, match=r"^--v-tol: shaper.v_tol = 0.9: outside"):
        shaper_settings(ap.parse_args(base + ["--v-tol", "0.9"]), robot)
