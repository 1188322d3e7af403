"""runner.run_batch: many runs in one compiled call give what run + simulation.metrics give."""

import numpy as np
import pytest

from bringup_scripts.simulation.metrics import move_metrics, residual_vibration_m, value_at
from bringup_scripts.studies.robustness import (design_shapers, perturbed_robot, sample_factors,
                                                shaped_reference)
from bringup_scripts.simulation.runner import RunnerError, Scenario, SignalReference, run, run_batch
from pkm_msgs_py.robot import load_preset
from pkm_plant.integrators import IntegratorSettings

ROBOT = load_preset("paper")
FAST = IntegratorSettings("rk4", 1e-3, record_constraint_forces=False)


def _compare(robots, scenarios, refs, tq):
    b = run_batch(robots, scenarios, refs, tq)
    for i, rb in enumerate(robots):
        sc = scenarios[i] if isinstance(scenarios, list) else scenarios
        r = run(rb, sc, None if refs[i] is None else SignalReference(refs[i]))
        m = move_metrics(r)
        assert b["status"][i] == 0
        # the same samples, so the same state bit for bit
        np.testing.assert_array_equal(b["final_x"][i], np.r_[r.q[-1], r.qd[-1]])
        np.testing.assert_array_equal(b["q_start"][i], r.q_start)
        np.testing.assert_array_equal(b["q_goal"][i], r.q_goal)
        np.testing.assert_allclose(b["overshoot_pct"][i], m["overshoot_pct"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(b["peak_torque"][i], m["peak_torque"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(b["saturated_fraction"][i], m["saturated_fraction"], rtol=0, atol=0)
        ts = m["settling_time_s"]
        if ts is None:
            assert np.isnan(b["settling_time_s"][i])
        else:
            assert b["settling_time_s"][i] == pytest.approx(ts, abs=1e-12)
        assert b["max_constraint_residual_m"][i] == pytest.approx(m["max_constraint_residual_m"], abs=1e-15)
        assert b["final_error_m"][i] == pytest.approx(m["final_error_m"], abs=1e-15)
        assert b["singularity_crossings"][i] == len(m["singularity_crossings"])
        if np.isfinite(tq[i]):
            e_run = value_at(r.t, r.energy, tq[i])
            rv_run = residual_vibration_m(r.t, r.ee, r.goal, tq[i])
            assert b["energy_at_query_J"][i] == pytest.approx(e_run, rel=1e-12, abs=1e-15)
            assert b["residual_vibration_m"][i] == pytest.approx(rv_run, abs=1e-15)
    return b


def test_batch_of_perturbed_robots_shaped_and_unshaped_equals_the_runner_and_its_metrics():
    robots = [perturbed_robot(ROBOT, f) for f in sample_factors(6, 0.2, 7)]
    sc = Scenario((0.6, 1.15), (0.7, 1.15), duration=4.0, integrator=FAST)
    seq = design_shapers(ROBOT, "B", ["zvd"])["shapers"]["zvd"]["multi"]
    q0 = run(ROBOT, Scenario(sc.start, sc.goal, duration=0.01)).q_start
    qg = run(ROBOT, Scenario(sc.start, sc.goal, duration=0.01)).q_goal
    refs = [None if i % 2 == 0 else shaped_reference(q0, qg, seq) for i in range(len(robots))]
    tq = np.array([np.nan if i == 0 else float(seq.times[-1]) for i in range(len(robots))])
    b = _compare(robots, sc, refs, tq)
    # the shaped runs ring less after the last impulse than the unshaped runs of the same robot
    assert np.all(b["residual_vibration_m"][3::2] < b["residual_vibration_m"][2::2])


def test_batch_through_parallel_singularities_and_different_moves_and_methods():
    # C crosses two parallel singularities; A starts in the other assembly mode's neighbourhood
    moves = [((0.2, 0.6), (0.5, 1.15)), ((0.5, 0.5), (0.5, 0.6)), ((0.6, 1.15), (0.7, 1.15))]
    for method, dt in (("ode5", 4e-3), ("ode3", 5e-4)):
        scs = [Scenario(s, g, duration=3.0, trace_rate=min(1000.0, 1 / dt),
                        integrator=IntegratorSettings(method, dt)) for s, g in moves]
        b = _compare([ROBOT] * 3, scs, [None] * 3, np.full(3, 1.0))
        assert b["singularity_crossings"][0] >= 2


def test_batch_refuses_what_one_call_cannot_share_naming_the_value():
    a = Scenario((0.6, 1.15), (0.7, 1.15), duration=2.0, integrator=FAST)
    with pytest.raises(RunnerError, match=r"scenarios\[1\]\.duration = 3\.0"):
        run_batch([ROBOT, ROBOT], [a, Scenario(a.start, a.goal, duration=3.0, integrator=FAST)])
    with pytest.raises(RunnerError, match=r"control_rate = 1000\.0"):
        run_batch(ROBOT, [Scenario(a.start, a.goal, control_rate=1000.0)])
    with pytest.raises(RunnerError, match="references: 1 given for 2 runs"):
        run_batch([ROBOT, ROBOT], a, [None])


@pytest.mark.parametrize("tau_max", [np.inf, 2.0])
def test_sampled_timing_compiled_loop_equals_the_python_loop(tau_max):
    """A known reference and the true state run the sampled loop in one compiled call; with a
    progress callback the runner takes its Python loop (the graph's calls): the same series."""
    robot = ROBOT.replace(tau_max=(tau_max, tau_max))
    seq = design_shapers(ROBOT, "B", ["zv"])["shapers"]["zv"]["multi"]
    base = run(robot, Scenario((0.2, 0.6), (0.5, 1.15), duration=0.01))
    for ref in (None, SignalReference(shaped_reference(base.q_start, base.q_goal, seq))):
        sc = Scenario((0.2, 0.6), (0.5, 1.15), duration=2.5, control_rate=500.0, trace_rate=1000.0,
                      integrator=IntegratorSettings("rk4", 1e-3))
        fast = run(robot, sc, ref)
        slow = run(robot, sc, ref, progress=lambda f: None)
        for name in ("t", "q", "qd", "tau", "ref", "ref_dot", "ee", "lam", "residual", "saturated", "energy"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)
        assert fast.events == slow.events and len(fast.events) >= 2
        assert fast.max_drift == slow.max_drift


def test_default_step_reference_is_piecewise_linear_step():
    from bringup_scripts.simulation.runner import _Step
    from pkm_shaper.signals import PiecewiseLinear

    a, b = np.array([1.25, -0.5]), np.array([2.0, 0.75])
    for t0 in (0.0, 0.3):
        fast, ref = _Step(t0, a, b), PiecewiseLinear.step(t0, a, b)
        ts = np.array([0.0, 0.1, t0, t0 + 1e-12, 0.3, 2.0])
        np.testing.assert_array_equal(fast.value(ts), ref.value(ts))
        np.testing.assert_array_equal(fast.slope(ts), ref.slope(ts))
        for t in ts:
            np.testing.assert_array_equal(fast.value(t), ref.value(t))
            np.testing.assert_array_equal(fast.slope(t), ref.slope(t))
            got, want = fast.segment_at(float(t)), ref.segment_at(float(t))
            assert got[0] == want[0] and got[1] == want[1] and got[4] == want[4]
            np.testing.assert_array_equal(got[2], want[2])
            np.testing.assert_array_equal(got[3], want[3])


def test_trace_times_are_samples_and_several_queries_per_run_read_them(tmp_path):
    """Scenario.trace_times adds output samples (a shaper's last impulse t_s): E at t_s is then the
    state's own, the runner and the batch agree on it, and K query times per run give (N, K)
    metrics equal to K single-query batches."""
    from dataclasses import replace

    d = design_shapers(ROBOT, "B", ["zv", "zvd"])["shapers"]
    t1, t2 = (float(d[f]["multi"].times[-1]) for f in ("zv", "zvd"))
    sc = Scenario((0.6, 1.15), (0.7, 1.15), duration=3.0, trace_rate=250.0, trace_times=(t2, t1),
                  integrator=IntegratorSettings("ode5", 4e-3, record_constraint_forces=False))
    assert sc.trace_times == (t2, t1)
    plain = run(ROBOT, replace(sc, trace_times=()))
    base = run(ROBOT, replace(sc, duration=0.01, trace_times=()))
    ref = shaped_reference(base.q_start, base.q_goal, d["zvd"]["multi"])
    r = run(ROBOT, sc, SignalReference(ref))
    assert r.t.size == plain.t.size + 2 and np.all(np.diff(r.t) > 0)
    for t in (t1, t2):
        assert np.count_nonzero(r.t == t) == 1
        # the state at t is a run's that ends there: the same steps up to t
        short = run(ROBOT, replace(sc, duration=t, trace_times=()), SignalReference(ref))
        np.testing.assert_array_equal(r.q[r.t == t][0], short.q[-1])
    tq = np.array([[t1, t2], [t1, t2]])
    b2 = run_batch([ROBOT, ROBOT], sc, [None, ref], tq)
    assert b2["energy_at_query_J"].shape == (2, 2) and b2["query_time_s"].shape == (2, 2)
    # without the move metrics: the same states and query metrics, the rest NaN
    lean = run_batch([ROBOT, ROBOT], sc, [None, ref], tq, with_move_metrics=False)
    for key in ("final_x", "energy_at_query_J", "residual_vibration_m", "status"):
        np.testing.assert_array_equal(lean[key], b2[key])
    assert np.isnan(lean["overshoot_pct"]).all() and np.isnan(lean["final_error_m"]).all()
    for j, t in enumerate((t1, t2)):
        b1 = run_batch([ROBOT, ROBOT], sc, [None, ref], tq[:, j])
        np.testing.assert_array_equal(b2["energy_at_query_J"][:, j], b1["energy_at_query_J"])
        np.testing.assert_array_equal(b2["residual_vibration_m"][:, j], b1["residual_vibration_m"])
        assert b2["energy_at_query_J"][1, j] == pytest.approx(r.energy[r.t == t][0], rel=1e-12)
        assert b2["residual_vibration_m"][1, j] == pytest.approx(residual_vibration_m(r.t, r.ee, r.goal, t),
                                                                 rel=1e-12)
    # a time within 1e-9 s of a grid sample is that sample (no second, almost equal row)
    near = run(ROBOT, replace(sc, trace_times=(1.0 + 1e-10,)))
    assert near.t.size == plain.t.size
    # a trace resampled to 50 Hz is on the 50 Hz grid although the rows are not uniform
    from bringup_scripts.simulation.move import write_trace

    rows = np.loadtxt(write_trace(r, tmp_path / "t.csv", rate=50.0), delimiter=",", skiprows=1)
    np.testing.assert_allclose(rows[:, 0], np.arange(151) / 50.0, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(rows[:, 1], np.interp(rows[:, 0], r.t, r.q[:, 0]))


def test_bad_trace_times_and_query_shapes_are_refused_naming_the_value():
    with pytest.raises(RunnerError, match=r"trace_times: 5\.0 is not a time in \(0, duration = 3\.0\]"):
        Scenario((0.6, 1.15), (0.7, 1.15), duration=3.0, trace_times=(1.0, 5.0))
    with pytest.raises(RunnerError, match=r"trace_times: nan"):
        Scenario((0.6, 1.15), (0.7, 1.15), duration=3.0, trace_times=(float("nan"),))
    a = Scenario((0.6, 1.15), (0.7, 1.15), duration=2.0, integrator=FAST, trace_times=(1.5,))
    with pytest.raises(RunnerError, match=r"scenarios\[1\]\.trace_times = \(\)"):
        run_batch([ROBOT, ROBOT], [a, Scenario(a.start, a.goal, duration=2.0, integrator=FAST)])
    with pytest.raises(RunnerError, match=r"query_times: shape \(3,\) for 2 runs"):
        run_batch([ROBOT, ROBOT], a, None, [1.0, 1.0, 1.0])
