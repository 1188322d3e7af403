"""Identification of any planar description (docs/identification.md, "Planar robots"): the
regressor against the compiled dynamics, the base set (five-bar rank), a perturbed 3-RRR
identified from a noisy run (tuned poles), `pkm identify` on a planar trace."""

from __future__ import annotations

import numpy as np
import pytest

from bringup_scripts.cli import main
from bringup_scripts.identification import planar_identify as pid
from bringup_scripts.identification.planar_regressor import PlanarRegressor, base_set, random_states
from bringup_scripts.identification.regressor import N_BASE, IdentificationError
from pkm_msgs_py.planar import five_bar_as_planar
from pkm_msgs_py.robot import load_params_file, load_preset
from pkm_plant import planar_dynamics as pdyn


def _model_lhs(reg: PlanarRegressor, q, qd, qdd) -> np.ndarray:
    """M qdd + h - T^T Q_f of the compiled kernels (pkm_plant.planar_dynamics), per sample."""
    m = reg.model
    wk = pdyn.make_work(m.n, m.mdl[pdyn.MDL_TERMS].shape[0], m.mdl[pdyn.MDL_CONS].shape[0])
    out = []
    for i in range(len(q)):
        pdyn.dynamics_terms(m.mdl, q[i].copy(), qd[i].copy(), wk)
        M = wk[pdyn.Work.M].copy()
        pdyn._forces(m.mdl, qd[i].copy(), np.zeros(m.dof), wk)          # F = -h + T^T Q_f
        out.append(M @ qdd[i] - wk[pdyn.Work.F])
    return np.array(out)


def _odd(desc, seed):
    """desc with every mass, inertia and mass centre changed (mass centres off the link middle,
    one on a body's far side) and friction on every joint: no column can hide behind a zero."""
    d = pid.perturbed(desc, seed, spread=0.4, friction=0.05)
    c = d.chains[0]
    return d.replace_chain(0, com=(c.com[0] * 0.5, c.lengths[1] * 1.3))


@pytest.mark.parametrize("preset", ["3rrr", "3prr", "3rpr", "paper"])
def test_regressor_times_parameters_is_the_compiled_dynamics(preset):
    d = load_preset(preset)
    d = five_bar_as_planar(d) if preset == "paper" else d
    d = _odd(d, 3)
    reg = PlanarRegressor(d)
    q, qd, qdd = random_states(reg, 20, seed=5)
    ref = _model_lhs(reg, q, qd, qdd)
    Y = reg.full(q, qd, qdd)
    assert np.abs(np.einsum("snp,p->sn", Y, reg.values()) - ref).max() < 1e-12 * max(1.0, np.abs(ref).max())
    # each column on its own: the dynamics of the description with one parameter changed
    pi = reg.values()
    tested = 0
    for j in np.random.default_rng(0).choice(reg.p, 8, replace=False):
        pj = pi.copy()
        pj[j] += 0.01 * max(abs(pi[j]), 1e-2)
        try:
            dj = reg.description(pj)
        except ValueError:
            continue
        diff = _model_lhs(PlanarRegressor(dj), q, qd, qdd) - ref
        assert np.abs(diff - Y[:, :, j] * (pj[j] - pi[j])).max() < 1e-11, reg.names[j]
        tested += 1
    assert tested >= 5
    # the projected equations: N^T B^T = 0, so N^T (M qdd + h - Q_f) is free of the multipliers
    R, N = reg.reduced(q, qd, qdd)
    B = reg.constraint_jacobian(q)
    assert np.abs(np.einsum("smi,sia->sma", B, N)).max() < 1e-12
    assert np.abs(np.einsum("sap,p->sa", R, pi) - np.einsum("sia,si->sa", N, ref)).max() < 1e-12


def test_the_five_bar_as_planar_has_the_hand_derived_base_set_and_one_more_for_unequal_chains():
    five = load_preset("paper")
    reg = PlanarRegressor(five_bar_as_planar(five))
    bs = base_set(reg)
    # the planar description lets chain 2's links differ from chain 1's: one more combination
    # (chain 2's own a_theta, a_phi, k against chain 1's, less the platform mass both tips share)
    assert bs.rank == N_BASE + 1
    # with the five-bar's parameters (m1, m2, J1, J2 shared by both chains, mp, I_p, friction)
    # the rank is today's hand-derived N_BASE
    names = reg.names
    P = np.zeros((reg.p, 6 + 8))
    for c in ("c1", "c2"):
        for k, (m, J, lc) in enumerate(((0, 2, five.lc1), (1, 3, five.lc2))):
            P[names.index(f"{c}.body{k}.m"), m] = 1.0
            P[names.index(f"{c}.body{k}.mc"), m] = lc
            P[names.index(f"{c}.body{k}.J_o"), [m, J]] = [lc * lc, 1.0]
    P[names.index("platform.m"), 4] = 1.0
    P[names.index("platform.J"), 5] = 1.0
    for j in range(8):
        P[reg.p - 8 + j, 6 + j] = 1.0
    q, qd, qdd = random_states(reg, 80, seed=2)
    W = reg.reduced(q, qd, qdd)[0].reshape(-1, reg.p) @ P
    W /= np.linalg.norm(W, axis=0)
    sv = np.linalg.svd(W, compute_uv=False)
    assert int((sv > 1e-9 * sv[0]).sum()) == N_BASE
    assert "platform.m" in [names[j] for j in bs.dependent]
    assert {"c1.body0.m", "c2.body0.mc"} <= {names[j] for j in bs.inert}     # bodies on a fixed pivot


def test_base_set_of_a_3rrr_names_its_combinations():
    reg = PlanarRegressor(load_preset("3rrr"))
    bs = base_set(reg)
    assert bs.rank == 28 and len(bs.inert) == 6                 # 18 friction + 10 inertial combinations
    text = "\n".join(bs.lines())
    assert "c1.body0.J_o + 0.09 c1.body1.m + 0.03 platform.m" in text
    assert "platform.J - 0.01562 platform.m" in text or "platform.J - 0.01563 platform.m" in text
    # the combinations reproduce the dynamics of any parameters
    q, qd, qdd = random_states(reg, 30, seed=9)
    W = reg.reduced(q, qd, qdd)[0].reshape(-1, reg.p)
    pi = reg.values(pid.perturbed(load_preset("3rrr"), 4))
    assert np.abs(W[:, bs.base] @ (bs.combination @ pi) - W @ pi).max() < 1e-12


@pytest.fixture(scope="module")
def noisy_3rrr():
    """A 3-RRR whose masses, inertias and mass centres differ from the preset by up to 20 % and
    with friction on every joint, 8 steps of 1.2 s (continuous PD), its joints read with noise
    2e-5 and quantisation 2 pi / 2^18; identified on the preset."""
    nominal = load_preset("3rrr")
    true = pid.perturbed(nominal, 1)
    plan = pid.excitation_plan(nominal, moves=8, decay_s=1.2)
    series, run = pid.run_excitation(plan, true, nominal, control_rate=None)
    return nominal, true, plan, series, run, pid.identify_planar([series], nominal)


def test_a_perturbed_3rrr_is_identified_to_its_poles(noisy_3rrr):
    nominal, true, plan, series, run, ident = noisy_3rrr
    assert run.min_type2_ratio > 0.15                        # the plan kept away from singularities
    assert ident.base.rank == 28 and ident.cutoff_hz == 25.0
    poses = pid.spread_poses(nominal, 6)
    assert len(poses) == 6
    before = pid.pole_errors(nominal, true, poses)
    after = pid.pole_errors(ident.tuned, true, poses)
    assert before["max_df"] > 0.02 and before["max_dzeta"] > 0.2       # the model is off
    assert after["max_df"] < 0.01 and after["max_dzeta"] < 0.10, (after["max_df"], after["max_dzeta"])
    # the tuned description carries the identified combinations
    reg = PlanarRegressor(nominal)
    got = ident.base.combination @ reg.values(ident.tuned)
    assert got == pytest.approx(ident.values, rel=1e-9, abs=1e-12)


def test_pkm_identify_on_a_planar_trace_writes_a_tuned_params_file(noisy_3rrr, tmp_path, capsys):
    from bringup_scripts.simulation.planar_runner import write_planar_trace

    nominal, true, plan, series, run, _ = noisy_3rrr
    trace = write_planar_trace(run, tmp_path / "run.csv")              # the true joints, no noise
    out = tmp_path / "tuned.yaml"
    args = ["identify", str(trace), "--preset", "3rrr", "--out", str(out), "--effort-timing", "sampled"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "28 identifiable combinations of 38 parameters" in text and "c1.body1.mc + 0.1 platform.m" in text
    tuned = load_params_file(out)
    assert tuned.kind == "planar" and tuned.joint_names == nominal.joint_names
    reg = PlanarRegressor(nominal)
    bs = base_set(reg)
    got, want = bs.combination @ reg.values(tuned), bs.combination @ reg.values(true)
    # noise-free: the true robot's, to the differentiation's accuracy where Coulomb friction
    # switches (measured 1.1e-4 relative, 2e-5 N m; 1e-9 on the same run without it)
    fric = np.array([reg.parameters[j].kind in ("fv", "fc") for j in bs.base])
    assert np.abs(got - want)[fric].max() < 1e-4
    assert np.abs(got / want - 1)[~fric].max() < 5e-4


def test_a_trace_of_another_robot_is_refused_naming_the_column(noisy_3rrr, tmp_path, capsys):
    from bringup_scripts.simulation.planar_runner import write_planar_trace

    trace = write_planar_trace(noisy_3rrr[4], tmp_path / "run.csv")
    assert main(["identify", str(trace), "--preset", "3prr", "--out", str(tmp_path / "t.yaml")]) == 2
    assert "no column 'c1_0P'" in capsys.readouterr().err
    with pytest.raises(IdentificationError, match="too short"):
        s = noisy_3rrr[3]
        pid.identify_planar([pid.PlanarSeries(s.t[:200], s.joints[:200], s.effort[:200])], noisy_3rrr[0])


def test_a_planar_recording_reads_back_and_names_another_robots_joints(noisy_3rrr, tmp_path, capsys):
    from bringup_scripts.identification.recordings import (planar_robot_of, planar_series_from_recording,
                                                           recording_custom)

    nominal, true, plan, series, run, _ = noisy_3rrr
    k = 1500                                                  # 1.5 s: the first move and its start
    part = pid.PlanarSeries(series.t[:k], series.joints[:k], series.effort[:k], effort_timing="sampled",
                            move_starts=series.move_starts[:1])
    rec = pid.write_planar_recording(part, tmp_path / "rec", true, goals=plan.goals[:1])
    (back,) = planar_series_from_recording(rec, nominal)
    assert np.array_equal(back.t, part.t) and np.array_equal(back.joints, part.joints)
    assert np.array_equal(back.effort, part.effort) and back.effort_timing == "sampled"
    assert back.move_starts == pytest.approx(part.move_starts, abs=1e-9)
    assert planar_robot_of(recording_custom(rec)) == true                 # custom_data robot, planar
    assert main(["identify", str(rec), "--preset", "3prr", "--out", str(tmp_path / "t.yaml")]) == 2
    assert "a recording of another robot" in capsys.readouterr().err


@pytest.mark.slow
def test_pkm_identify_on_a_planar_recording_takes_its_description(noisy_3rrr, tmp_path, capsys):
    """Slow (the recording of 10.8 s is written message by message: ~5 s): `pkm identify REC`
    with no robot named identifies on the recording's own description."""
    nominal, true, plan, series, run, _ = noisy_3rrr
    rec = pid.write_planar_recording(series, tmp_path / "rec", nominal, goals=plan.goals)
    out = tmp_path / "tuned.yaml"
    assert main(["identify", str(rec), "--out", str(out)]) == 0
    assert "28 identifiable combinations" in capsys.readouterr().out
    poses = pid.spread_poses(nominal, 6)
    err = pid.pole_errors(load_params_file(out), true, poses)
    assert err["max_df"] < 0.01 and err["max_dzeta"] < 0.10


@pytest.mark.slow
def test_pkm_calibrate_offline_of_a_3rrr_brings_the_refined_design_under_a_quarter_percent(tmp_path, capsys):
    """Slow (15-60 s: 8 excitation moves sampled at 1 kHz, six refined designs and their runs): the
    true robot differs by up to 20 % with viscous friction, noise and quantisation (Coulomb
    friction leaves a dead band that no model's design removes: docs/identification.md)."""
    import json
    import math

    from bringup_scripts.params_yaml import robot_params_text
    from pkm_plant.sensor import SensorSettings

    nominal = load_preset("3rrr")
    true = pid.perturbed(nominal, 2)
    true = true.replace(friction_coulomb=(0.0,) * true.n_joints)
    plant = tmp_path / "true.yaml"
    plant.write_text(robot_params_text(true, SensorSettings(position_noise_std=2e-5,
                                                            encoder_resolution=2 * math.pi / 2**18, seed=2)))
    out = tmp_path / "tuned.yaml"
    args = ["calibrate", "--offline", "--plant-params", str(plant), "--preset", "3rrr", "--out", str(out),
            "--moves", "8", "--decay", "1.5", "--json"]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["poles"]["tuned"]["max_df"] < 0.01 and doc["poles"]["tuned"]["max_dzeta"] < 0.10
    assert all(row["pre_pct_tuned"] <= 0.25 for row in doc["compare"]), doc["compare"]
    assert (tmp_path / "tuned_recording" / "excitation.csv").is_file()
    err = pid.pole_errors(load_params_file(out), true, pid.spread_poses(nominal, 6))
    assert err["max_df"] == pytest.approx(doc["poles"]["tuned"]["max_df"], rel=1e-6)


def test_pkm_calibrate_of_a_planar_robot_is_offline_only_for_now(tmp_path, capsys):
    assert main(["calibrate", "--preset", "3rrr", "--out", str(tmp_path / "t.yaml")]) == 2
    err = capsys.readouterr().err
    assert "--offline --plant-params TRUE.yaml only for now" in err and len(err.strip().splitlines()) == 1
    five = tmp_path / "five.yaml"
    from bringup_scripts.params_yaml import robot_params_text

    five.write_text(robot_params_text(load_preset("paper")))
    assert main(["calibrate", "--offline", "--plant-params", str(five), "--preset", "3rrr",
                 "--out", str(tmp_path / "t.yaml")]) == 2
    assert "not the same robot as the model" in capsys.readouterr().err
