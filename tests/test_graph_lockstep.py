"""A lockstep graph run (three node processes) is the offline runner's run, to round-off.

The plant, controller and shaper run as processes; the test's probe sends the goal, reads
on goal/status the sample time t_start at which the shaper applied it, and records every
joint_states message. The offline runner (simulate_move with control_rate = 1000 Hz and
goal_time = t_start) must give the same joint trajectory to 1e-9 rad.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
from rosgraph_msgs.msg import Clock

from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.simulation.runner import Scenario
from pkm_msgs_py import topics as tp
from pkm_msgs_py.robot import load_preset
from pkm_shaper.planning import ShaperConfig

sys.path.insert(0, str(Path(__file__).parent))
from rosutil import H, Graph, GraphProbe, one_move_with_plant_file, start_graph, step  # noqa: E402

pytestmark = pytest.mark.ros
TOL_RAD = 1e-9
RECORD_S = 1.5           # graph time recorded after the goal is applied


def _graph_move(tmp_path, start, goal, design, executor="events", record_s=RECORD_S, answers=None):
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        clock = pr.record(tp.CLOCK, Clock, tp.CLOCK_QOS)
        start_graph(g, executor, plant=["-p", f"plant.initial_position:=[{start[0]},{start[1]}]"],
                    shaper=["-p", "shaper.family:=zv", "-p", "shaper.modes:=all",
                            "-p", f"shaper.design:={design}"])
        pr.wait_running()
        stamp = pr.send_goal(*goal)
        started = pr.answer(stamp, "started")
        k_end = int(started["step"]) + int(round(record_s / H))
        pr.wait_step(k_end)
        if answers is not None:
            answers.update(designed=pr.answer(stamp, "designed") if design == "refined" else None,
                           done=pr.answer(stamp, "done"))
        states = {step(m): np.array(m.position) for _, m in list(pr.states)}
        clocks = [c.clock for _, c in list(clock)]
        alive = {p.name: p.alive() for p in g.procs}
    assert all(alive.values()), alive
    return states, started, k_end, clocks


def _compare(states, started, k_end, start, goal, design):
    t_start = started["t_start"]
    assert t_start == pytest.approx(started["step"] * H, abs=1e-15)
    sc = Scenario(start, goal, duration=(k_end + 1) * H, control_rate=1000.0, goal_time=t_start)
    out = simulate_move(load_preset("paper"), sc, ShaperConfig("zv", "all", design))
    run = out.shaped
    ks = np.array(sorted(k for k in states if k <= k_end))
    n_move = sum(started["step"] <= k <= k_end for k in states)     # the probe may join late, not lose
    assert n_move >= 0.99 * (k_end + 1 - started["step"]), f"only {n_move} states of the move recorded"
    idx = np.rint(ks).astype(int)                       # the offline trace is at 1 kHz: row k is t = k h
    np.testing.assert_allclose(run.t[idx], ks * H, atol=1e-12)
    graph_q = np.array([states[k] for k in ks])
    err = np.abs(graph_q - run.q[idx]).max()
    assert err <= TOL_RAD, f"graph vs offline: max |dq| = {err:.3e} rad"
    # the plan the shaper announced is the offline one
    off = out.reference.history[-1]["moves"][-1]
    plan = started["plan"]["moves"][-1]
    if "times_s" in plan:
        np.testing.assert_allclose(plan["times_s"], off["times_s"], rtol=0, atol=1e-12)
    moved = np.abs(run.q[idx[-1]] - run.q[0]).max()
    assert moved > 0.01, "the move did not happen"
    return err, out


@pytest.mark.slow   # make test: move C refined, the same graph = runner check with the richest design
def test_lockstep_move_b_mean_zv_matches_offline_runner(tmp_path):
    start, goal = (0.6, 1.15), (0.7, 1.15)
    states, started, k_end, clocks = _graph_move(tmp_path, start, goal, "mean")
    _compare(states, started, k_end, start, goal, "mean")
    # /clock carries the simulated time t_k = k h (every plant.publish_every steps)
    assert clocks, "no /clock"
    ns = [c.sec * 10**9 + c.nanosec for c in clocks]
    assert all(n % 1_000_000 == 0 for n in ns) and ns == sorted(ns)


@pytest.mark.slow   # make test: move C refined (above)
def test_lockstep_move_c_scheduled_zv_matches_offline_runner(tmp_path):
    start, goal = (0.2, 0.6), (0.5, 1.15)
    states, started, k_end, _ = _graph_move(tmp_path, start, goal, "scheduled")
    _compare(states, started, k_end, start, goal, "scheduled")


@pytest.mark.slow
def test_lockstep_move_b_with_single_threaded_executor_matches_offline_runner(tmp_path):
    start, goal = (0.6, 1.15), (0.7, 1.15)
    states, started, k_end, _ = _graph_move(tmp_path, start, goal, "mean", executor="single", record_s=0.8)
    _compare(states, started, k_end, start, goal, "mean")


def test_lockstep_move_c_refined_matches_offline_runner_and_ends_at_rest(tmp_path):
    """The default (model-based) design: the node designs on its worker thread while the
    lockstep loop runs on; the sequence and the trajectory are the offline runner's, and
    the robot is at rest on the goal when the command ends (PRE <= 1 %)."""
    start, goal = (0.2, 0.6), (0.5, 1.15)
    got = {}
    states, started, k_end, _ = _graph_move(tmp_path, start, goal, "refined", record_s=2.0, answers=got)
    err, out = _compare(states, started, k_end, start, goal, "refined")   # the offline run of this move
    assert err <= TOL_RAD
    d = got["designed"]
    assert d["fallback"] is False and d["design"]["status"] in ("refined", "partial"), d
    assert d["design_ms"] > 0
    off = out.reference.designs[-1]
    np.testing.assert_allclose(d["design"]["times_s"], off["times_s"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(d["design"]["amplitudes"], off["amplitudes"], rtol=0, atol=1e-12)
    assert out.result["metrics"]["pre_pct"] <= 1.0


def test_plant_params_file_sets_the_robot_apart_from_the_model(tmp_path):
    """The plant node runs a robot with a heavier platform and arms (its own params file);
    controller and shaper design on the nominal preset. The graph is the offline runner with
    --plant-params, and the model-based design still ends near rest (PRE <= 2 %)."""
    from bringup_scripts.graph.scenario import params_file_of
    nominal = load_preset("paper")
    true = nominal.replace(mp=nominal.mp * 1.1, m1=nominal.m1 * 0.92, J2=nominal.J2 * 1.08)
    (tmp_path / "true").mkdir()
    plant_file = params_file_of(true, tmp_path / "true")
    start, goal = (0.6, 1.15), (0.7, 1.15)
    move = one_move_with_plant_file(tmp_path, plant_file, start, goal, 1500)
    started, designed, k_end = move["started"], move["designed"], move["k_end"]
    states = {k: np.array(x[:4]) for k, x in move["states"].items()}
    sc = Scenario(start, goal, duration=(k_end + 1) * H, control_rate=1000.0, goal_time=started["t_start"])
    out = simulate_move(nominal, sc, ShaperConfig("zv", "all", "refined"), plant_robot=true)
    ks = np.array(sorted(k for k in states if started["step"] <= k <= k_end))
    err = np.abs(np.array([states[k] for k in ks]) - out.shaped.q[ks]).max()
    assert err <= TOL_RAD, err
    assert designed["design"]["times_s"] == out.reference.designs[-1]["times_s"]
    assert out.result["metrics"]["pre_pct"] <= 2.0
    # and the model does not know it: the same design on the true robot would differ
    own = simulate_move(true, sc, ShaperConfig("zv", "all", "refined"))
    assert own.reference.designs[-1]["times_s"] != out.reference.designs[-1]["times_s"]
