"""`pkm simulate` for planar robots (robot.kind: planar): the unshaped step's trace against the
independent reference (tests/data/reference/planar), the JSON and trace contract, the refined
design's PRE on each preset (continuous, and sampled at 1 kHz on one), and the one-line errors.
Each run is made once per module and asserted on several ways."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from bringup_scripts.cli import main
from bringup_scripts.simulation.planar_runner import PlanarScenario, simulate_planar_move
from pkm_msgs_py.robot import load_preset
from pkm_plant.planar_model import PlanarModel
from pkm_shaper.model_based import RefineSettings
from pkm_shaper.planar_prediction import PLANAR_PREDICT_DT
from pkm_shaper.planning import ShaperConfig

DATA = Path(__file__).resolve().parents[2] / "tests" / "data" / "reference" / "planar"
CASES = json.loads((DATA / "public_cases.json").read_text())["sets"]
SETS = {"3rrr": "RRR_pub", "3prr": "PRR_pub", "3rpr": "RPR_pub"}


def _move(preset: str, name: str) -> dict:
    return next(m for m in CASES[SETS[preset]]["moves"] if m["name"] == name)


def _deg(p) -> str:
    return f"{p[0]:.9g},{p[1]:.9g},{math.degrees(p[2]):.9g}"


@pytest.fixture(scope="module")
def cli_step(tmp_path_factory):
    """`pkm simulate` of the reference's small 3-RPR move, unshaped, 4 s, with --trace and --json."""
    mv = _move("3rpr", "small")
    trace = tmp_path_factory.mktemp("planar") / "step.csv"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["simulate", "--params", str(DATA / "3rpr.yaml"), f"--start={_deg(mv['P0'])}",
                   f"--goal={_deg(mv['P1'])}", "--shaper", "none", "--duration", "4", "--trace", str(trace),
                   "--json"])
    return rc, json.loads(buf.getvalue()), list(csv.DictReader(open(trace))), mv


def test_cli_step_matches_the_reference_trace_and_has_the_contract(cli_step):
    rc, doc, rows, mv = cli_step
    assert rc == 0
    ref = np.load(DATA / mv["trace_file"])
    t = np.array([float(r["t"]) for r in rows])
    pose = np.array([[float(r["x"]), float(r["y"]), float(r["phi"])] for r in rows])
    assert t.size == 4001 and abs(t[-1] - 4.0) < 1e-12
    assert np.max(np.abs(pose - ref["pose"])) < 1e-6          # the reference's DAE, 1 ms samples
    names = load_preset("3rpr").joint_names
    assert list(rows[0])[:len(names) + 4] == ["t", *names, "x", "y", "phi"]
    assert doc["final"]["pose"] == pytest.approx(ref["pose"][-1], abs=1e-6)
    assert set(doc["final"]["joints"]) == set(names)
    assert doc["outcome"]["verdict"] == "ok" and doc["metrics"]["settling_time_s"] > 0
    assert len(doc["metrics"]["overshoot_pct"]) == 3 and doc["dof"] == 3
    # the reference's unshaped metrics: the 2 % settling time of the position (interpolated), the
    # overshoot of each actuated coordinate (the reference's is literal, ours clamped at 0)
    assert doc["metrics"]["settling_time_s"] == pytest.approx(mv["settling_time_2pct_pos_interp_s"], abs=1e-4)
    assert doc["metrics"]["overshoot_pct"] == pytest.approx(np.maximum(mv["overshoot_pct"], 0.0), abs=1e-3)


@pytest.fixture(scope="module")
def refined():
    """The refined ZV design on all modes for each preset's large move (continuous), and the 3-RRR's
    sampled at 1 kHz; 1 s (PRE is taken at the end of the command, ~0.65 s)."""
    out = {}
    cfg = ShaperConfig(family="zv", modes="all", design="refined")
    for preset, rate in (("3rrr", None), ("3prr", None), ("3rpr", None), ("3rrr", 1000.0)):
        mv = _move(preset, "large")
        model = PlanarModel(load_preset(preset))
        sc = PlanarScenario(start=tuple(mv["P0"]), goal=tuple(mv["P1"]), duration=1.0, control_rate=rate)
        out[preset, rate] = simulate_planar_move(model, sc, cfg,
                                                 refine_settings=RefineSettings(dt=PLANAR_PREDICT_DT))
    return out


@pytest.mark.parametrize("key", [("3rrr", None), ("3prr", None), ("3rpr", None), ("3rrr", 1000.0)])
def test_refined_design_leaves_under_a_tenth_of_a_percent(refined, key):
    o = refined[key]
    m = o.result["metrics"]
    assert o.outcome["verdict"] == "ok", o.outcome["why"]
    assert m["pre_pct"] <= 0.1, (key, m["pre_pct"])
    assert max(m["overshoot_pct"]) < 0.2 * max(m["unshaped"]["overshoot_pct"])
    rep = o.result["shaper"]["refinement"]
    assert rep["pre_pct"] == pytest.approx(m["pre_pct"], abs=0.03)      # the prediction is the plant's loop
    assert abs(sum(o.result["shaper"]["amplitudes"]) - 1.0) < 1e-9
    # the reference ends on the goal's actuated values
    assert o.shaped.ref[-1] == pytest.approx(o.shaped.qa_goal, abs=1e-12)


@pytest.mark.parametrize("args,needle", [
    (["--params", str(DATA / "3rrr.yaml"), "--start=0,0,0", "--goal=0.05,0.02"], "this robot has dof 3"),
    (["--start=0.6,1.15,5", "--goal=0.7,1.15"], "the five-bar's point E takes X,Y"),
    (["--params", str(DATA / "3rrr.yaml"), "--start=0,0,0", "--goal=0.05,0,5", "--integrator", "adaptive"],
     "the planar plant has the fixed-step methods"),
    (["--params", str(DATA / "3rrr.yaml"), "--start=0,0,0", "--goal=3,0,5"], "out of reach of chain"),
])
def test_bad_planar_arguments_are_one_line(capsys, args, needle):
    assert main(["simulate", *args, "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1, err


def test_sampled_runner_is_the_plants_zero_order_hold():
    """run_planar at 1 kHz (planar_loop.hold_period per period) against PlanarPlant's own sampled PD
    (simulate_step): the same held efforts, the same states to round-off."""
    from bringup_scripts.simulation.planar_runner import run_planar
    from pkm_plant.planar_plant import simulate_step

    model = PlanarModel(load_preset("3prr"))
    p0, p1 = (0.0, 0.0, 0.0), (0.03, -0.02, 0.08)
    r = run_planar(model, PlanarScenario(start=p0, goal=p1, duration=0.5, control_rate=1000.0))
    ref = simulate_step(model, p0, p1, duration=0.5, control_rate=1000.0)
    assert r.t.shape == ref.t.shape
    assert np.max(np.abs(r.x - ref.x)) < 1e-12 and np.max(np.abs(r.efforts[1:] - ref.efforts[1:])) < 1e-9


@pytest.mark.parametrize("args, panels", [
    (["--preset", "3rrr", "--start=0,0,0", "--goal=0.03,0.02,5", "--shaper", "zv", "--modes", "all"], 2),
    (["--start", "0.6,1.1", "--goal", "0.65,1.12"], 1),                       # the five-bar, unshaped only
])
def test_mechanism_figure_draws_one_panel_per_run(tmp_path, capsys, args, panels):
    import matplotlib.image as mpimg

    png = tmp_path / "mechanism.png"
    assert main(["simulate", *args, "--duration", "1.0", "--mechanism", str(png)]) == 0
    assert f"wrote {png}" in capsys.readouterr().out
    h, w = mpimg.imread(png).shape[:2]
    assert (w / h > 1.5) if panels == 2 else (w / h < 1.2)                 # the panels side by side


def test_scheduled_multi_mode_design_from_a_symmetric_pose_keeps_its_plan(capsys):
    """At the 3-RRR's symmetric home the two translation modes coincide and the three-mode ZV
    merges into 6 impulses; further on they split into 8. The scheduled design must not take
    impulse i of a re-design with another structure (it left 10 % of the energy so)."""
    def pre(design):
        assert main(["simulate", "--preset", "3rrr", "--start=0,0,0", "--goal=-0.08,-0.04,10",
                     "--shaper", "zv",
                     "--modes", "all", "--design", design, "--duration", "2", "--json"]) == 0
        return json.loads(capsys.readouterr().out)["metrics"]["pre_pct"]

    scheduled, initial = pre("scheduled"), pre("initial")
    assert scheduled < 0.2 and scheduled == pytest.approx(initial, rel=0.05)
