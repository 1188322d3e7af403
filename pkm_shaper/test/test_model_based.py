"""The model-based (refined) design: at rest on the goal, from any measured state, in budget.

Checked against the offline runner (the plant core, not the design's own prediction), with
the PRE and common-time energy of docs/design-notes.md (Metrics).
"""

from __future__ import annotations

import numpy as np
import pytest

from bringup_scripts.simulation.metrics import comparison_metrics, value_at
from bringup_scripts.studies.refine import refined_monte_carlo
from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.simulation.runner import Scenario, SignalReference, run
from pkm_msgs_py.robot import load_preset
from pkm_plant.integrators import IntegratorSettings
from pkm_plant.kinematics import inverse_kinematics
from pkm_shaper.model_based import DesignProblem, RefineSettings, predict_states, refine
from pkm_shaper.planning import PlanningError, ShapedReference, ShaperConfig
from pkm_shaper.shapers import SHAPERS
from pkm_shaper.signals import PiecewiseLinear, shape

ROBOT = load_preset("paper")
MOVES = {"A": ((0.5, 0.5), (0.5, 0.6)), "B": ((0.6, 1.15), (0.7, 1.15)), "C": ((0.2, 0.6), (0.5, 1.15))}
FAST = IntegratorSettings(method="rk4", dt=1e-3)


def _problem(move, control_rate=None, family="zv"):
    start, goal = MOVES[move]
    q0 = inverse_kinematics(ROBOT, start)
    qg = inverse_kinematics(ROBOT, goal, near=q0)
    ref = ShapedReference(ROBOT, ShaperConfig(family, "all", "refined"), q0)
    factors, _ = ref._factors(inverse_kinematics(ROBOT, (np.add(start, goal)) / 2, near=q0))
    seed = factors[0]
    for f in factors[1:]:
        seed = seed.convolve(f)
    return DesignProblem(ROBOT, np.concatenate([q0, np.zeros(4)]), 0.0, PiecewiseLinear.constant(q0[[0, 2]]),
                         (qg - q0)[[0, 2]], qg[[0, 2]], seed, control_rate, factors=factors)


@pytest.mark.parametrize("control_rate", [None, 1000.0])
@pytest.mark.parametrize("move", ["A", "B", "C"])
def test_refined_ends_at_rest_and_beats_mean_zv_at_the_common_time(move, control_rate):
    start, goal = MOVES[move]
    sc = Scenario(start, goal, 4.0, control_rate=control_rate)
    mean = simulate_move(ROBOT, sc, ShaperConfig("zv", "all", "mean"))
    refined = simulate_move(ROBOT, sc, ShaperConfig("zv", "all", "refined"), unshaped=mean.unshaped)
    m = refined.result["metrics"]
    assert m["pre_pct"] <= 1.0, m["pre_pct"]
    t_c = max(mean.reference.last_impulse_time(), refined.reference.last_impulse_time())
    e_ref = value_at(refined.shaped.t, refined.shaped.energy, t_c)
    e_mean = value_at(mean.shaped.t, mean.shaped.energy, t_c)
    assert e_ref < e_mean
    # the delay it adds over mean ZV (the design's lead included)
    assert refined.reference.last_impulse_time() - mean.reference.last_impulse_time() <= 0.15
    d = refined.reference.designs[-1]
    assert d["status"] in ("refined", "partial") and d["evaluations"] <= RefineSettings().max_evaluations
    assert sum(d["amplitudes"]) == pytest.approx(1.0, abs=1e-12) and min(d["amplitudes"]) > 0
    assert min(d["times_s"]) >= RefineSettings().lead_s - 1e-12


@pytest.mark.parametrize("control_rate", [None, 1000.0])
def test_prediction_is_the_runner_to_round_off(control_rate):
    """The compiled prediction is the plant core: same step, same PD, same splits."""
    prob = _problem("C", control_rate)
    seq = prob.seed.shifted(0.04)
    t = np.arange(1, 801) * 1e-3
    x = predict_states(prob, seq, t, RefineSettings(dt=1e-3))
    start, goal = MOVES["C"]
    q0 = prob.x0[:4]
    step = PiecewiseLinear.step(0.0, q0[[0, 2]], q0[[0, 2]] + prob.delta)
    r = run(ROBOT, Scenario(start, goal, 0.8, control_rate=control_rate, integrator=FAST),
            SignalReference(shape(step, seq)))
    assert np.abs(x[:, :4] - r.q[1:]).max() < 1e-9
    assert np.abs(x[:, 4:] - r.qd[1:]).max() < 1e-7


def test_goal_received_mid_move_ends_at_rest_on_the_new_goal():
    """A second goal 0.3 s into move B (the robot moving fast): designed from the measured
    state, its command ends with the robot at rest on the new goal."""
    (start, g1), g2, t2 = MOVES["B"], (0.62, 1.0), 0.3
    q0 = inverse_kinematics(ROBOT, start)
    sc = Scenario(start, g2, 3.0, control_rate=1000.0)
    ref = ShapedReference(ROBOT, ShaperConfig("zv", "all", "refined"), q0, control_rate=1000.0)
    ref.queue_goal(0.0, g1)
    ref.queue_goal(t2, g2)
    sh = run(ROBOT, sc, ref)
    assert len(ref.designs) == 2 and ref.designs[1]["t0"] == pytest.approx(t2)
    k2 = int(round(t2 * 1000))
    assert np.abs(sh.qd[k2]).max() > 0.1, "the second goal should arrive mid-move"
    # baseline: the same first command, then an unshaped step to the new goal at t2
    first = ShapedReference(ROBOT, ShaperConfig("zv", "all", "refined"), q0, control_rate=1000.0)
    first.add_goal(0.0, g1, np.concatenate([q0, np.zeros(4)]))
    first_command = first.command()
    qg1 = inverse_kinematics(ROBOT, g1, near=q0)
    qg2 = inverse_kinematics(ROBOT, g2, near=qg1)
    base = run(ROBOT, sc, SignalReference(first_command + PiecewiseLinear.step(t2, np.zeros(2),
                                                                                (qg2 - qg1)[[0, 2]])))
    np.testing.assert_allclose(base.q[: k2 + 1], sh.q[: k2 + 1], atol=1e-12)    # the same state at t2
    t_end = ref.last_impulse_time()
    assert value_at(sh.t, sh.energy, t_end) < 0.01 * value_at(base.t, base.energy, t_end)
    err, err_base = (float(np.abs(r.ee[sc_rows(r, t_end)] - np.asarray(g2)).max()) for r in (sh, base))
    assert err < 0.1 * err_base, (err, err_base)      # residual vibration of E after the command


def sc_rows(r, t_end):
    return r.t >= t_end


def test_fallback_with_a_budget_of_one_evaluation_is_the_linear_design_and_says_so():
    prob = _problem("C", 1000.0)
    res = refine(prob, RefineSettings(max_evaluations=1))
    assert res.status == "fallback" and res.fallback and res.reason == "evaluations"
    assert res.evaluations == 1
    assert res.sequence == prob.seed.shifted(RefineSettings().lead_s)
    assert res.pre_pct == pytest.approx(res.pre_seed_pct) and res.pre_seed_pct > 5.0
    # through the planner: the plan says fallback, the command is the linear design
    start, goal = MOVES["C"]
    out = simulate_move(ROBOT, Scenario(start, goal, 2.0, control_rate=1000.0, integrator=FAST),
                        ShaperConfig("zv", "all", "refined"),
                        refine_settings=RefineSettings(max_evaluations=1))
    d = out.reference.designs[-1]
    assert d["status"] == "fallback" and d["times_s"] == res.sequence.times.tolist()


def test_design_respects_its_budgets_and_is_deterministic():
    prob = _problem("B", 1000.0)
    for n in (3, 9, 20):
        res = refine(prob, RefineSettings(max_evaluations=n, target_pre_pct=1e-9))
        assert res.evaluations <= n
    a = refine(prob)
    b = refine(prob)
    assert a.sequence == b.sequence and a.evaluations == b.evaluations
    refine(prob, RefineSettings(budget_ms=2.0, target_pre_pct=1e-9, max_evaluations=10000))   # warm
    res = refine(prob, RefineSettings(budget_ms=5.0, target_pre_pct=1e-9, max_evaluations=10000))
    assert res.reason == "time"
    per_eval = res.design_ms / max(res.evaluations, 1)
    assert res.design_ms <= 5.0 + 3 * per_eval + 5.0


@pytest.mark.parametrize("family", ["zvd", "mzv", "ei"])
def test_refines_other_families(family):
    prob = _problem("C", None, family)
    res = refine(prob, RefineSettings(max_evaluations=120))
    assert res.pre_pct < 0.2 * res.pre_seed_pct and res.status != "fallback"
    assert SHAPERS[family].n_impulses in (None, len(prob.seed.times) ** 0 * len(prob.factors[0]))


def test_refined_takes_no_multistep_profile():
    with pytest.raises(PlanningError, match="profile = 'multistep:3'"):
        ShaperConfig("zv", "all", "refined", "multistep:3")


@pytest.mark.parametrize("move", ["B", "C"])
def test_model_error_of_ten_percent_on_masses_and_inertias(move):
    """Designed on the nominal model, run on 50 robots with m1, m2, J1, J2, mp off by up to
    +-10 % (seeded): PRE max <= 2 %, median <= 0.5 %."""
    res = refined_monte_carlo(ROBOT, move, 50, seed=0, perturbation=0.1)
    assert res["refined"]["max_pre_pct"] <= 2.0
    assert res["refined"]["median_pre_pct"] <= 0.5
    assert res["refined"]["median_pre_pct"] < res["mean_zv"]["median_pre_pct"]


def test_ramp_profile_is_refined_too():
    start, goal = MOVES["C"]
    sc = Scenario(start, goal, 3.0, integrator=FAST)
    out = simulate_move(ROBOT, sc, ShaperConfig("zv", "all", "refined", "ramp:0.2"))
    lin = simulate_move(ROBOT, sc, ShaperConfig("zv", "all", "mean", "ramp:0.2"), unshaped=out.unshaped)
    assert out.result["metrics"]["pre_pct"] < 0.2 * lin.result["metrics"]["pre_pct"]
    assert comparison_metrics(out.shaped, out.unshaped, out.reference.last_impulse_time())["pre_pct"] <= 1.0
