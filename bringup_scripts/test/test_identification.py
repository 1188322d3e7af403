"""Identification core (bringup_scripts.identification.identify): the regressor against the
plant's dynamics, the identifiable set, exact recovery from a noise-free recording, the
tuned-robot convention, the free-decay fit on known modes, and the refusals."""

import math
import shutil

import numpy as np
import pytest

from bringup_scripts.identification import decays as dec
from bringup_scripts.identification import estimate as est
from bringup_scripts.identification import identify as idn
from bringup_scripts.identification import recordings as idrec
from bringup_scripts.identification import regressor as reg
from bringup_scripts.identification.calibration import (excitation_plan, random_robot, run_offline,
                                                        write_recording)
from pkm_msgs_py.robot import load_preset
from pkm_plant.dynamics import accel, coriolis, friction_forces, mass_matrix
from pkm_plant.kinematics import consistent_velocity, inverse_kinematics

PAPER = load_preset("paper")


def _states(robot, n=20, seed=3):
    """Consistent (q, qd, qdd, tau) samples: q on the loop, qd in B's null space, qdd from accel."""
    rng = np.random.default_rng(seed)
    p = robot.params_array()
    out = []
    for _ in range(n):
        pt = (rng.uniform(0.3, 0.6), rng.uniform(0.9, 1.15))
        q = inverse_kinematics(robot, pt)
        qd = consistent_velocity(robot, q, rng.normal(0, 1.0, 2))
        tau = rng.normal(0, 2.0, 2)
        acc = np.zeros(6)
        accel(q, qd, tau[0], tau[1], p, 0.0, 0.0, acc)
        out.append((q, qd, acc[:4].copy(), tau))
    return [np.array(v) for v in zip(*out)]


def test_full_regressor_is_the_plants_mass_matrix_centrifugal_terms_and_friction():
    robot = random_robot(PAPER, 5)
    p = robot.params_array()
    rng = np.random.default_rng(0)
    for _ in range(10):
        q, qd, qdd = rng.normal(size=4), rng.normal(size=4), rng.normal(size=4)
        want = mass_matrix(q, p) @ qdd + coriolis(q, qd, p) - friction_forces(qd, p)
        got = reg.regressor(robot, q, qd, qdd)[0] @ reg.full_parameters(robot)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_projected_equations_hold_on_the_robots_motions_with_the_base_parameters():
    robot = random_robot(PAPER, 6)
    q, qd, qdd, tau = _states(robot)
    R, N, _ = reg.base_regressor(robot, q, qd, qdd)
    tau_full = np.zeros((len(q), 4))
    tau_full[:, 0], tau_full[:, 2] = tau[:, 0], tau[:, 1]
    rhs = np.einsum("nia,ni->na", N, tau_full)
    np.testing.assert_allclose(R @ reg.base_parameters(robot), rhs, atol=1e-10)
    # N is an orthonormal basis of B's null space
    from pkm_plant.dynamics import constraint_jacobian
    for qi, Ni in zip(q, N):
        np.testing.assert_allclose(constraint_jacobian(qi, robot.params_array()) @ Ni, 0, atol=1e-12)
        np.testing.assert_allclose(Ni.T @ Ni, np.eye(2), atol=1e-12)


def test_a_mass_moved_from_chain_1s_tip_to_chain_2s_changes_nothing_so_mp_is_not_identifiable():
    # null direction of the projected full regressor: (a_theta, a_phi, k, mp) += x (L1^2, L2^2, L1 L2, -2)
    robot = PAPER
    q, qd, qdd, _ = _states(robot)
    N, _ = reg.nullspace_basis(robot, q)
    Yr = np.einsum("nia,nip->nap", N, reg.regressor(robot, q, qd, qdd))
    n = np.zeros(13)
    n[:4] = robot.L1**2, robot.L2**2, robot.L1 * robot.L2, -2.0
    assert np.abs(Yr @ n).max() < 1e-12
    # ... and the base regressor has no such direction: 12 columns of full rank on a plan's data
    s = run_offline(excitation_plan(robot, moves=6, decay_s=1.5), robot, control_rate=None)
    W, y, _ = est.equations(robot, s, reg.IdentificationSettings(), None)
    sv = np.linalg.svd(W / np.linalg.norm(W, axis=0), compute_uv=False)
    assert sv[-1] / sv[0] > 1e-3


def test_tuned_robot_reproduces_the_identified_combinations_and_keeps_a_matching_nominal():
    tuned, how = est.tuned_robot(PAPER, reg.base_parameters(PAPER))
    for k in ("m1", "m2", "J1", "J2", "mp", "platform_inertia"):
        assert getattr(tuned, k) == pytest.approx(getattr(PAPER, k), rel=1e-14)
    for seed in range(5):
        true = random_robot(PAPER, seed)
        beta = reg.base_parameters(true)
        tuned, how = est.tuned_robot(PAPER, beta)
        np.testing.assert_allclose(reg.base_parameters(tuned), beta, rtol=1e-12)
        assert all(v >= 0 for v in (tuned.m1, tuned.m2, tuned.J1, tuned.J2, tuned.mp))
        assert how["m1"].startswith("closest to nominal")


def test_noise_free_recording_of_the_paper_preset_gives_the_presets_values(tmp_path):
    """The whole path: an offline recording (continuous PD, no sensor effects), `pkm identify`,
    the tuned file read back: every mass, inertia and base parameter to 1e-6 relative, the
    friction and the platform inertia (zero in the preset) below 1e-6 of their scale."""
    from bringup_scripts.cli import main
    from pkm_msgs_py.robot import load_params_file

    s = run_offline(excitation_plan(PAPER, moves=12, decay_s=2.0), PAPER, control_rate=None)
    rec = write_recording(s, tmp_path / "rec", PAPER)
    out = tmp_path / "tuned.yaml"
    assert main(["identify", str(rec), "--out", str(out), "--report", str(tmp_path / "report")]) == 0
    tuned = load_params_file(out)
    for k in ("m1", "m2", "J1", "J2", "mp"):
        assert getattr(tuned, k) == pytest.approx(getattr(PAPER, k), rel=1e-6), k
    scale = reg.base_parameters(PAPER)[:3].max()
    assert abs(tuned.platform_inertia) < 1e-6 * scale
    assert max(tuned.friction_viscous) < 1e-6 and max(tuned.friction_coulomb) < 1e-6
    assert (tuned.L1, tuned.kp, tuned.home) == (PAPER.L1, PAPER.kp, PAPER.home)
    text = out.read_text()
    assert "Tuned by `pkm identify`" in text and "a_theta" in text and "shaper:" in text
    for f in ("report.md", "report.json", "poles.png"):
        assert (tmp_path / "report" / f).stat().st_size > 0


def test_decay_fit_recovers_known_modes():
    dt = 0.02
    t = np.arange(0, 4.0, dt)
    modes = [(0.8, 0.05), (2.7, 0.15)]
    y = np.zeros((len(t), 3))
    rng = np.random.default_rng(1)
    for f, z in modes:
        wn = 2 * math.pi * f
        wd = wn * math.sqrt(1 - z * z)
        shape = rng.normal(size=3)
        y += np.exp(-z * wn * t)[:, None] * np.cos(wd * t + rng.uniform(0, 6))[:, None] * shape[None]
    poles, fit = dec.decay_modes(dt, y)
    got = dec.oscillatory(poles)
    assert len(got) == 2 and fit < 1e-6
    for (f, z), (fg, zg) in zip(modes, got):
        assert fg == pytest.approx(f, rel=1e-6) and zg == pytest.approx(z, rel=1e-6)


def test_a_robot_at_rest_is_not_exciting_enough_and_a_short_series_too_short():
    n = 2000
    t = np.arange(n) * 1e-3
    q = np.tile(inverse_kinematics(PAPER, PAPER.home), (n, 1))
    rest = reg.JointSeries(t=t, q=q, effort=np.zeros((n, 2)))
    with pytest.raises(reg.IdentificationError, match="too short|not exciting enough"):
        idn.identify([rest], PAPER, reg.IdentificationSettings(min_joint_speed=0.0))
    with pytest.raises(reg.IdentificationError, match="not exciting enough: the recording does not move"):
        est.estimate(np.zeros((400, 12)), np.zeros(400))
    short = reg.JointSeries(t=t[:40], q=q[:40], effort=np.zeros((40, 2)))
    with pytest.raises(reg.IdentificationError, match="too short"):
        idn.identify([short], PAPER)


def test_too_little_motion_is_told_apart_from_too_little_time():
    """8 s of a robot at rest: long enough, but no joint turns (issue: it said 'too short');
    0.2 s of a moving one: the guards at the ends take every sample."""
    n = 8000
    t = np.arange(n) * 1e-3
    q = np.tile(inverse_kinematics(PAPER, PAPER.home), (n, 1))
    with pytest.raises(idn.IdentificationError) as info:
        idn.identify([idn.JointSeries(t=t, q=q, effort=np.zeros((n, 2)))], PAPER)
    text = str(info.value)
    assert text.startswith("too little motion: 0 usable samples of 8000 in 8 s of joint states (need 24)")
    assert "0 have every joint turning faster than min_joint_speed 0.03 rad/s" in text and "\n" not in text
    with pytest.raises(idn.IdentificationError, match=r"^too short: 0 usable samples of 40 in 0.039 s .* "
                       "the guards at the ends and around each move start leave 0"):
        idn.identify([idn.JointSeries(t=t[:40], q=q[:40], effort=np.zeros((40, 2)))], PAPER)


def test_collinear_columns_are_named():
    rng = np.random.default_rng(0)
    W = rng.normal(size=(1000, 12))
    W[:, 3] = 2.0 * W[:, 0]                       # platform_inertia's column a copy of a_theta's
    with pytest.raises(reg.IdentificationError, match="cannot separate .*a_theta.*platform_inertia|"
                                                      "cannot separate .*platform_inertia.*a_theta"):
        est.estimate(W, W @ np.ones(12))


def test_excitation_plan_spreads_over_the_workspace_within_the_margins():
    from pkm_plant.singularity import measures

    plan = excitation_plan(PAPER, moves=24, decay_s=2.5, seed=0)
    assert plan == excitation_plan(PAPER, moves=24, decay_s=2.5, seed=0)
    g = np.asarray((plan.start,) + plan.goals)
    steps = np.linalg.norm(np.diff(g, axis=0), axis=1)
    assert len(set(np.round(steps, 3))) >= 3                          # several sizes
    angles = np.degrees(np.arctan2(*np.diff(g, axis=0).T[::-1]))
    assert len(set(np.round(angles))) >= 6                             # several directions
    assert np.ptp(g[:, 0]) > 0.3 and np.ptp(g[:, 1]) > 0.2             # spread over the workspace
    q = inverse_kinematics(PAPER, plan.start)
    for p in plan.goals:
        q = inverse_kinematics(PAPER, p, near=q)
        m = measures(PAPER, q)
        assert m.parallel > 0.25 and min(m.serial) > 0.25


def test_recording_without_efforts_is_refused_in_one_line(tmp_path):
    from bringup_scripts.recording.bag import BagWriter
    from pkm_msgs_py import convert as cv

    d = tmp_path / "noeffort"
    with BagWriter(d) as bag:
        bag.add_topic("/pkm/joint_states", "sensor_msgs/msg/JointState")
        for k in range(5):
            m = cv.joint_state_msg(cv.step_stamp(k, 1e-3), np.zeros(8), (0.0, 0.0, 0.0, 0.0))
            m.effort = []
            bag.write("/pkm/joint_states", m, k * 1_000_000)
    with pytest.raises(reg.IdentificationError, match="no effort"):
        idrec.series_from_recording(d)
    shutil.rmtree(d)


def test_fast_joint_state_reader_matches_the_generic_reader(tmp_path):
    """The one-pass reader (numpy CDR decode) against reports.recording_report.load_recording (mcap-ros2)
    on a `pkm simulate --record` recording, and on messages of two layouts (other frame, names)."""
    from bringup_scripts.reports.recording import load_recording
    from bringup_scripts.simulation.move import simulate_move
    from bringup_scripts.recording.bag import BagWriter
    from bringup_scripts.simulation.offline_recording import record_run
    from bringup_scripts.simulation.runner import Scenario
    from pkm_msgs_py import convert as cv

    out = simulate_move(PAPER, Scenario((0.6, 1.15), (0.65, 1.12), duration=1.0))
    rec = record_run(out, tmp_path / "sim")
    (s,) = idrec.series_from_recording(rec)
    js = load_recording(rec).joint_states
    np.testing.assert_array_equal(s.q, js.data["position"])
    np.testing.assert_array_equal(s.qd, js.data["velocity"])
    np.testing.assert_array_equal(s.effort, js.data["effort"][:, [0, 2]])
    np.testing.assert_array_equal(s.t, js.t)
    assert s.effort_timing == "sampled" and s.move_starts == (0.0,)      # continuous PD: torque at the stamp
    d = tmp_path / "layouts"
    rng = np.random.default_rng(0)
    with BagWriter(d) as bag:
        bag.add_topic("/pkm/joint_states", "sensor_msgs/msg/JointState")
        for k in range(50):
            m = cv.joint_state_msg(cv.step_stamp(k, 1e-3), rng.normal(size=8), tuple(rng.normal(size=4)))
            if k % 2:
                m.header.frame_id = "a_longer_frame"
                m.name = ["j1", "joint_two", "j3", "the_fourth_joint"]
            bag.write("/pkm/joint_states", m, k * 1_000_000)
    (s,) = idrec.series_from_recording(d)
    js = load_recording(d).joint_states
    np.testing.assert_array_equal(s.q, js.data["position"])
    np.testing.assert_array_equal(s.effort, js.data["effort"][:, [0, 2]])
    assert s.effort_timing == "held"
