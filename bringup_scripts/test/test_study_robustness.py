"""Robustness study: sensitivity curves and the Monte Carlo over link masses and inertias."""

import argparse
import json

import numpy as np
import pytest

from bringup_scripts.studies import robustness as rb
from bringup_scripts.simulation.metrics import comparison_metrics, residual_vibration_m
from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.commands import study
from bringup_scripts.simulation.runner import SignalReference, run
from pkm_msgs_py.robot import load_preset
from pkm_shaper.planning import ShaperConfig
from pkm_shaper.sensitivity import residual_vibration


@pytest.fixture(scope="module")
def robot():
    return load_preset("paper")


@pytest.fixture(scope="module")
def design(robot):
    return rb.design_shapers(robot, "B", ("zv", "zvd", "ei"))


def test_sample_factors_are_seeded_uniform_and_zero_perturbation_gives_ones():
    a = rb.sample_factors(500, 0.1, seed=7)
    assert a.shape == (500, len(rb.PERTURBED))
    np.testing.assert_array_equal(a, rb.sample_factors(500, 0.1, seed=7))
    assert not np.array_equal(a, rb.sample_factors(500, 0.1, seed=8))
    assert a.min() >= 0.9 and a.max() <= 1.1 and a.min() < 0.91 and a.max() > 1.09
    np.testing.assert_array_equal(rb.sample_factors(20, 0.0, seed=3), np.ones((20, len(rb.PERTURBED))))


def test_perturbed_robot_scales_exactly_the_five_inertial_parameters(robot):
    f = [1.1, 0.9, 1.05, 0.95, 1.01]
    p = rb.perturbed_robot(robot, f)
    for k, fk in zip(rb.PERTURBED, f):
        assert getattr(p, k) == getattr(robot, k) * fk
    for k in ("L1", "L2", "lc1", "lc2", "kp", "kd", "platform_inertia"):
        assert getattr(p, k) == getattr(robot, k)


def test_nominal_design_and_pre_match_pkm_simulate(robot, design):
    """The study's nominal run is the `pkm simulate --design mean --modes all` run (its batch
    equals the runner's to round-off), on the Monte Carlo's scenario: ode5 at 4 ms, sampled at
    every step and at each shaper's last impulse t_s."""
    mc = rb.run_monte_carlo(robot, design, "B", np.ones((0, 5)), workers=1)
    sc = rb.monte_carlo_scenario(robot, design, "B")[0]
    assert sc.duration == mc["scenario"]["duration_s"] and sc.integrator == rb.FAST
    assert sc.trace_rate == 250.0 and sorted(mc["t_s"].values()) == list(sc.trace_times)
    for fam in ("zv", "zvd", "ei"):
        ref = simulate_move(robot, sc, ShaperConfig(fam, "all", "mean", "step"))
        assert mc["nominal"]["families"][fam]["pre_pct"] == pytest.approx(ref.result["metrics"]["pre_pct"],
                                                                          rel=1e-9)
        assert mc["t_s"][fam] == ref.result["metrics"]["t_s"]
        # t_s is a sample of the trace: E there is the state's, not an interpolation
        assert np.min(np.abs(ref.shaped.t - mc["t_s"][fam])) == 0.0


def test_monte_carlo_without_perturbation_reproduces_the_nominal_pre_for_every_sample(robot, design):
    factors = rb.sample_factors(8, 0.0, seed=11)
    mc = rb.run_monte_carlo(robot, design, "B", factors, workers=1)
    assert len(mc["samples"]) == 8 and mc["runs"] == 8 * 4
    for s in mc["samples"]:
        for fam, m in s["families"].items():
            nom = mc["nominal"]["families"][fam]
            assert m["pre_pct"] == nom["pre_pct"]
            assert m["rv_m"] == nom["rv_m"]
        assert s["f_ratio"] == [1.0, 1.0]


def test_seeded_monte_carlo_is_reproducible_and_independent_of_workers(robot, design):
    factors = rb.sample_factors(10, 0.1, seed=5)
    seen, seen_threads = [], []
    one = rb.run_monte_carlo(robot, design, "B", factors, workers=1)
    two = rb.run_monte_carlo(robot, design, "B", rb.sample_factors(10, 0.1, seed=5), workers=2,
                             progress=lambda done, total: seen.append((done, total)))
    threads = rb.run_monte_carlo(robot, design, "B", factors, threads=3, chunk_size=3,
                                 progress=lambda done, total: seen_threads.append((done, total)))
    assert one["samples"] == two["samples"] == threads["samples"]
    assert one["execution"] == "this process (no Dask)"
    assert two["execution"] == "Dask LocalCluster of 2 processes"
    assert threads["execution"] == "this process, 3 threads (no Dask)"
    assert seen[0] == (0, 10) and seen[-1] == (10, 10)
    assert seen_threads[0] == (0, 10) and seen_threads[-1] == (10, 10) and len(seen_threads) == 5
    # the perturbation is real: PRE moves away from the nominal and the frequencies change
    pre = [s["families"]["zv"]["pre_pct"] for s in one["samples"]]
    assert np.ptp(pre) > 0.01 and all(p != one["nominal"]["families"]["zv"]["pre_pct"] for p in pre)
    assert all(s["f_ratio"] != [1.0, 1.0] for s in one["samples"])


def test_perturbed_samples_run_the_nominal_shaper(robot, design):
    """Each sample is the perturbed plant driven by the shaper of the NOMINAL model (not redesigned)."""
    factors = np.array([[1.1, 0.9, 1.08, 0.92, 1.1]])
    mc = rb.run_monte_carlo(robot, design, "B", factors, workers=1)
    sample = mc["samples"][0]["families"]["zv"]
    p = rb.perturbed_robot(robot, factors[0])
    sc = rb.monte_carlo_scenario(robot, design, "B")[0]
    un = run(p, sc)
    nominal_seq = design["shapers"]["zv"]["multi"]
    sh = run(p, sc, SignalReference(rb.shaped_reference(un.q_start, un.q_goal, nominal_seq)))
    t_s = float(design["shapers"]["zv"]["multi"].times[-1])
    m = comparison_metrics(sh, un, t_s)
    assert sample["pre_pct"] == pytest.approx(m["pre_pct"], rel=1e-9)
    assert sample["prv_pct"] == pytest.approx(m["prv_pct"], rel=1e-12)
    assert sample["rv_m"] == pytest.approx(residual_vibration_m(sh.t, sh.ee, sh.goal, t_s), rel=1e-12)
    rv_unshaped = residual_vibration_m(un.t, un.ee, un.goal, t_s)
    assert sample["rv_unshaped_m"] == pytest.approx(rv_unshaped, rel=1e-12)
    redesigned = simulate_move(p, sc, ShaperConfig("zv", "all", "mean", "step"), unshaped=un)
    assert abs(redesigned.result["metrics"]["pre_pct"] - sample["pre_pct"]) > 1e-3


def test_zv_sensitivity_is_zero_at_the_pole_and_zvd_is_wider(design):
    sens = rb.sensitivity_study(design, ratios=[0.9, 1.0, 1.1])
    for case in ("single_low", "multi_low", "multi_high"):
        assert sens["curves"]["zv"][case][1] < 1e-12
        assert sens["curves"]["zv"][case][0] > 0.05 and sens["curves"]["zv"][case][2] > 0.05
        assert sens["widths"]["zvd"][case] > sens["widths"]["zv"][case] > 0
        assert sens["widths"]["ei"]["single_low"] > sens["widths"]["zvd"]["single_low"]
    # the undamped textbook widths are ZV 0.064, ZVD 0.29; the low mode (zeta 0.075) is close
    assert 0.06 < sens["widths"]["zv"]["single_low"] < 0.08
    assert 0.28 < sens["widths"]["zvd"]["single_low"] < 0.36


def test_unbounded_band_has_no_upper_edge(robot):
    """2-hump EI multi-mode at the damped high pole: V -> A_N < 5 %, so the band never closes."""
    d = rb.design_shapers(robot, "B", ("ei2",))
    seq, high = d["shapers"]["ei2"]["multi"], d["modes"][1]
    lo, hi = rb._band(seq, high["omega_n"], high["zeta"], 0.05)
    assert hi == float("inf") and 0 < lo < 1
    r = np.linspace(lo + 1e-6, 50.0, 200001)
    assert residual_vibration(seq, r * high["omega_n"], high["zeta"]).max() <= 0.05 + 1e-9
    assert residual_vibration(seq, (lo - 1e-3) * high["omega_n"], high["zeta"]) > 0.05


def test_run_robustness_writes_its_files_and_checks_the_integrator(robot, tmp_path):
    seen = []
    doc = rb.run_robustness(robot, tmp_path, n_runs=6, seed=2, families=("zv", "zvd"), workers=2,
                            progress=lambda d, n: seen.append((d, n)))
    for f in doc["files"].values():
        assert (tmp_path / f.split("/")[-1]).stat().st_size > 0
    on_disk = json.loads((tmp_path / "robustness.json").read_text(),
                         parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    assert on_disk["config"]["n_runs"] == 6 and on_disk["monte_carlo"]["runs"] == 18
    ic = doc["integrator_check"]
    assert ic["fast"] == {"method": "ode5", "dt": 5e-3, "trace_rate_hz": 200.0}      # B: the 5 ms step
    assert doc["step_test"]["steps_tried"][0]["passed"] and on_disk["step_test"] == doc["step_test"]
    assert ic["reference"]["trace_rate_hz"] == 1000.0
    # the Monte Carlo's setting against ode3 at 0.1 ms, in what the study reports
    assert ic["max_angle_error_rad"] < 1e-6
    assert ic["max_pre_difference_pp"] < 1e-3
    assert ic["max_rv_relative_difference"] < 2e-3
    assert len(ic["cases"]) == 2 * 3
    assert seen[-1] == (6, 6)
    s = doc["summary"]["zvd"]["pre_pct"]
    assert s["n"] == 6 and s["median"] <= s["p90"] <= s["max"]
    assert (tmp_path / "robustness_samples.csv").read_text().count("\n") == 7


def test_the_monte_carlo_takes_5_ms_only_where_step_doubling_says_so(robot):
    """B passes the step-doubling test at 5 ms; C (two parallel singularities, 3.7e-6 rad from the
    reference at 5 ms) does not and runs FAST, 4 ms. A test that failed to reject C would show."""
    settings, info = rb.monte_carlo_settings(robot, rb.design_shapers(robot, "B", ("zv", "ei")), "B", 0.1)
    assert settings.dt == 5e-3 and settings.method == "ode5" and info["steps_tried"][0]["passed"]
    assert info["steps_tried"][0]["final_angle_difference_rad"] < rb.STEP_TOL_RAD
    settings, info = rb.monte_carlo_settings(robot, rb.design_shapers(robot, "C", ("zv", "ei")), "C", 0.1)
    assert settings == rb.FAST and not info["steps_tried"][0]["passed"]
    tried = info["steps_tried"][0]
    assert tried["final_angle_difference_rad"] > rb.STEP_TOL_RAD or tried["energy_relative_difference"] > \
        rb.STEP_TOL_ENERGY


def test_cli_main_prints_json(robot, tmp_path, capsys):
    p = argparse.ArgumentParser()
    study.add_robustness_arguments(p)
    args = p.parse_args(["--out", str(tmp_path), "--runs", "3", "--families", "zv", "--workers", "1",
                         "--no-integrator-check", "--json"])
    assert study.robustness_study(args, robot) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["config"]["families"] == ["zv"] and doc["monte_carlo"]["runs"] == 6


@pytest.mark.parametrize("kw, match", [({"families": ("nope",)}, "'nope'"), ({"move": "D"}, "'D'"),
                                       ({"n_runs": 0}, "n_runs = 0"), ({"perturbation": 1.5}, "1.5"),
                                       ({"workers": 0}, "workers = 0"), ({"threads": 0}, "threads = 0")])
def test_bad_settings_are_rejected_with_the_value_named(robot, tmp_path, kw, match):
    with pytest.raises(rb.RobustnessError, match=match):
        rb.run_robustness(robot, tmp_path, **kw)
