"""The offline runner on the paper's trajectories, against the issue's self-checks and the
independent reference traces."""

from pathlib import Path

import numpy as np
import pytest

from bringup_scripts.simulation.metrics import move_metrics, overshoot_pct, settling_time
from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.simulation.runner import RunnerError, Scenario, run
from pkm_msgs_py.robot import load_preset
from pkm_plant.integrators import IntegratorSettings
from pkm_shaper.planning import ShaperConfig

ROBOT = load_preset("paper")
MOVES = {"A": ((0.5, 0.5), (0.5, 0.6)), "B": ((0.6, 1.15), (0.7, 1.15)), "C": ((0.2, 0.6), (0.5, 1.15))}
# The independent reference figures (tests/data/reference/README.md).
REF = Path(__file__).resolve().parents[2] / "tests" / "data" / "reference"


@pytest.fixture(scope="module")
def unshaped():
    return {k: run(ROBOT, Scenario(a, b, 6.0)) for k, (a, b) in MOVES.items()}


def test_unshaped_steps_converge_and_b_c_settle_but_a_does_not(unshaped):
    for name, r in unshaped.items():
        m = move_metrics(r)
        d = np.linalg.norm(r.ee - r.goal, axis=1)
        assert d[r.t >= 5.0].max() < 0.75 * d[(r.t >= 1.0) & (r.t < 2.0)].max(), name   # decaying
        assert m["max_constraint_residual_m"] < 1e-10, name
    for name in "BC":
        r = unshaped[name]
        assert move_metrics(r)["final_error_m"] < 0.02 * np.linalg.norm(r.goal - r.start), name
    assert move_metrics(unshaped["A"])["settling_time_s"] is None       # zeta ~ 0.03 slow mode
    assert 5.7 < move_metrics(unshaped["B"])["settling_time_s"] < 5.9
    assert move_metrics(unshaped["C"])["settling_time_s"] < 6.0


def test_unshaped_c_passes_through_two_parallel_singularities(unshaped):
    par = [e.time for e in unshaped["C"].events if e.kind == "parallel"]
    assert len(par) == 2
    np.testing.assert_allclose(par, [0.26, 0.81], atol=0.01)
    assert unshaped["C"].residual.max() < 1e-10
    assert not [e for e in unshaped["B"].events if e.kind == "parallel"]


@pytest.mark.parametrize("name", ["A", "B", "C"])
def test_trajectories_match_the_independent_reference(unshaped, name):
    z = np.load(REF / f"trace_{name}.npz")
    r = unshaped[name]
    np.testing.assert_allclose(r.t, z["t"], atol=1e-12)
    assert np.abs(r.q - z["q"]).max() < (1e-6 if name != "C" else 1e-5)


def test_mean_multi_mode_zv_on_b_reproduces_the_self_check(unshaped):
    sc = Scenario(*MOVES["B"], 6.0)
    out = simulate_move(ROBOT, sc, ShaperConfig("zv", "all", "mean"), unshaped=unshaped["B"])
    m = out.result["metrics"]
    assert abs(m["pre_pct"] - 0.50) < 0.02
    assert abs(m["settling_time_s"] - 2.55) < 0.02
    assert abs(m["unshaped"]["settling_time_s"] - 5.83) < 0.02
    assert abs(m["overshoot_pct"][1] - 0.5) < 0.05 and abs(m["unshaped"]["overshoot_pct"][1] - 58.9) < 0.05
    np.testing.assert_allclose(out.result["shaper"]["times_s"], [0, 0.188714, 0.418904, 0.607618], atol=1e-6)
    assert abs(sum(out.result["shaper"]["amplitudes"]) - 1) < 1e-12


@pytest.mark.parametrize("name,pre", [("A", 8.4), ("C", 16.1)])
def test_mean_zv_leaves_far_more_on_a_and_c(unshaped, name, pre):
    out = simulate_move(ROBOT, Scenario(*MOVES[name], 6.0), ShaperConfig("zv", "all", "mean"),
                        unshaped=unshaped[name])
    assert abs(out.result["metrics"]["pre_pct"] - pre) < 0.3


def test_scheduled_design_places_impulses_that_sum_to_one(unshaped):
    out = simulate_move(ROBOT, Scenario(*MOVES["C"], 6.0), ShaperConfig("zv", "all", "scheduled"),
                        unshaped=unshaped["C"])
    sh = out.result["shaper"]
    assert len(sh["times_s"]) == 4 and abs(sum(sh["amplitudes"]) - 1) < 1e-12
    assert np.all(np.diff(sh["times_s"]) > 0)
    assert len(sh["poles"][0]) == 4            # the poles were recomputed at every impulse
    np.testing.assert_allclose(out.shaped.ref[-1], out.shaped.q_goal[[0, 2]], atol=1e-12)


def test_sampled_control_is_close_to_continuous_but_not_equal():
    a, b = MOVES["B"]
    cont = run(ROBOT, Scenario(a, b, 2.0))
    samp = run(ROBOT, Scenario(a, b, 2.0, control_rate=1000.0))
    d = np.abs(cont.q - samp.q).max()
    assert 1e-6 < d < 5e-2


def test_goal_time_delays_the_move_and_the_robot_waits_at_rest():
    a, b = MOVES["B"]
    r = run(ROBOT, Scenario(a, b, 1.0, goal_time=0.3))
    still = r.t < 0.3 - 1e-9
    assert np.abs(r.q[still] - r.q[0]).max() == 0.0
    assert np.abs(r.q[-1] - r.q[0]).max() > 0.05


def test_metric_definitions_on_a_hand_made_series():
    t = np.linspace(0, 1, 11)
    theta = np.column_stack([np.r_[0, 0.5, 1.2, 1.0, 1.0, 1, 1, 1, 1, 1, 1], np.zeros(11)])
    assert overshoot_pct(theta, [0, 0], [1, 0]) == pytest.approx([20.0, 0.0])
    ee = np.column_stack([np.r_[0, 0.5, 0.9, 0.97, 1.01, 1, 1, 1, 1, 1, 1], np.zeros(11)])
    # 2 % of |goal - start| = 0.02: last outside at t=0.3 (0.03), inside at t=0.4 (0.01)
    assert settling_time(t, ee, [0, 0], [1, 0]) == pytest.approx(0.35)
    ee[-1, 0] = 1.5
    assert settling_time(t, ee, [0, 0], [1, 0]) is None


def test_bad_scenarios_name_the_value():
    with pytest.raises(RunnerError, match="duration = -1"):
        Scenario((0.6, 1.15), (0.7, 1.15), -1.0)
    with pytest.raises(RunnerError, match="goal = "):
        Scenario((0.6, 1.15), (float("nan"), 1.15))
    with pytest.raises(RunnerError, match="control_rate"):
        Scenario((0.6, 1.15), (0.7, 1.15), control_rate=0.0)


def test_rk4_at_1ms_is_within_1e6_rad_of_the_paper_setting(unshaped):
    a, b = MOVES["C"]
    fast = run(ROBOT, Scenario(a, b, 6.0, integrator=IntegratorSettings(method="rk4", dt=1e-3)))
    assert np.abs(fast.q - unshaped["C"].q).max() < 1e-6
