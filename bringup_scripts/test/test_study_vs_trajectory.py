"""Input shaping against a jerk-limited (ruckig S-curve) trajectory of the same duration."""

import argparse
import json

import numpy as np
import pytest

from bringup_scripts.studies import vs_trajectory as vt
from bringup_scripts.studies.robustness import FAST
from bringup_scripts.commands import study
from pkm_msgs_py.robot import load_preset
from pkm_plant.kinematics import inverse_kinematics


@pytest.fixture(scope="module")
def robot():
    return load_preset("paper")


@pytest.fixture(scope="module")
def joints_b(robot):
    q0 = inverse_kinematics(robot, (0.6, 1.15))
    q1 = inverse_kinematics(robot, (0.7, 1.15), near=q0)
    return q0[[0, 2]], q1[[0, 2]]


@pytest.mark.parametrize("duration", [0.25, 0.6076175797282239, 1.2152351594564479, 2.3971])
def test_s_curve_is_rest_to_rest_at_the_exact_angles_with_the_requested_duration(joints_b, duration):
    qa, qb = joints_b
    tr = vt.jerk_limited_trajectory(qa, qb, duration)
    assert abs(tr.duration - duration) < 1e-3          # the requirement
    assert abs(tr.duration - duration) < 1e-9          # what ruckig delivers
    assert tr.t[0] == 0.0 and tr.t[-1] == duration and np.all(np.diff(tr.t) > 0)
    np.testing.assert_allclose(tr.p[0], qa, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.p[-1], qb, rtol=0, atol=1e-12)
    for x in (tr.v[0], tr.v[-1], tr.a[0], tr.a[-1]):
        np.testing.assert_allclose(x, 0.0, rtol=0, atol=1e-9)
    ref = vt.to_reference(tr)
    np.testing.assert_array_equal(ref.value(0.0), qa)
    np.testing.assert_array_equal(ref.value(-1.0), qa)
    np.testing.assert_array_equal(ref.value(duration), qb)
    np.testing.assert_array_equal(ref.value(duration + 5.0), qb)
    np.testing.assert_array_equal(ref.slope(duration), [0.0, 0.0])
    assert np.abs(ref.slope(0.0)).max() < 1e-3 * np.abs(tr.v).max()


def test_s_curve_respects_its_jerk_acceleration_and_velocity_limits(joints_b):
    qa, qb = joints_b
    T = 0.6076175797282239
    tr = vt.jerk_limited_trajectory(qa, qb, T, rate=20000.0)
    h = np.diff(tr.t)
    jerk = np.diff(tr.a, axis=0) / h[:, None]
    assert np.all(np.abs(jerk) <= tr.j_max * (1 + 1e-6) + 1e-9)
    assert np.all(np.abs(tr.a) <= tr.a_max * (1 + 1e-9))
    assert np.all(np.abs(tr.v) <= tr.v_max * (1 + 1e-9))
    # a real S-curve: the jerk limit is reached, seven phases of the planned lengths
    assert np.all(np.abs(jerk).max(axis=0) > 0.99 * tr.j_max)
    np.testing.assert_allclose(tr.phase_times.sum(axis=0), [T, T], rtol=1e-12)
    np.testing.assert_allclose(tr.phase_times[:, 0], T * np.array([1, 1, 1, 2, 1, 1, 1]) / 8, rtol=1e-6)
    # the 1 kHz reference's slope is the derivative of its position and ruckig's mid-segment velocity
    ref = vt.to_reference(vt.jerk_limited_trajectory(qa, qb, T))
    mid = (ref.t[:-1] + ref.t[1:]) / 2
    tr_mid = vt.jerk_limited_trajectory(qa, qb, T, rate=2000.0)   # contains every 1 kHz mid-point
    k = np.rint(mid[:-1] * 2000.0).astype(int)
    np.testing.assert_allclose(tr_mid.t[k], mid[:-1], atol=1e-12)
    assert np.abs(ref.slope(mid[:-1]) - tr_mid.v[k]).max() <= tr.j_max.max() * 1e-6 / 24 * (1 + 1e-6) + 1e-12


def test_a_joint_that_does_not_move_stays_put():
    tr = vt.jerk_limited_trajectory([0.1, 0.2], [0.5, 0.2], 0.8)
    assert abs(tr.duration - 0.8) < 1e-9
    np.testing.assert_allclose(tr.p[:, 1], 0.2, rtol=0, atol=1e-12)


@pytest.mark.parametrize("args", [(0.0,), (float("nan"),), (-1.0,)])
def test_bad_duration_is_rejected(args):
    with pytest.raises(vt.TrajectoryError, match="duration"):
        vt.jerk_limited_trajectory([0, 0], [1, 1], *args)


def test_shaped_and_s_curve_runs_of_b_converge_to_the_goal(robot):
    res = vt.compare_move(robot, "B", FAST, duration=6.0)
    labels = [r["label"] for r in res["rows"]]
    assert labels[0] == "step (unshaped)" and len(labels) == 5
    rows = {r["label"]: r for r in res["rows"]}
    for fam in ("ZV", "ZVD"):
        shaper, scurve = rows[f"{fam} (mean, all modes)"], rows[f"S-curve, T = T_{fam}"]
        assert abs(shaper["move_time_s"] - scurve["move_time_s"]) < 1e-3
        for row in (shaper, scurve):
            r = res["runs"][row["label"]]
            np.testing.assert_array_equal(r.ref[-1], r.q_goal[[0, 2]])
            d = np.linalg.norm(r.ee - r.goal[None], axis=1)
            late = r.t >= r.t[-1] - 1.0
            assert d[late].max() < 0.015 * 0.1          # within 1.5 % of the 0.1 m move in the last second
            assert r.energy[-1] < 0.2 * np.interp(row["move_time_s"], r.t, r.energy)
            assert row["residual_vibration_m"] < rows["step (unshaped)"]["residual_vibration_m"]
    assert res["common_time_s"] == pytest.approx(rows["ZVD (mean, all modes)"]["move_time_s"] + 0.5)


def test_cli_main_writes_report_and_json(robot, tmp_path, capsys):
    p = argparse.ArgumentParser()
    study.add_vs_trajectory_arguments(p)
    args = p.parse_args(["--out", str(tmp_path), "--moves", "B", "--fast", "--json"])
    assert study.vs_trajectory_study(args, robot) == 0
    doc = json.loads(capsys.readouterr().out)
    assert list(doc["moves"]) == ["B"] and len(doc["moves"]["B"]["rows"]) == 5
    for name in ("vs_trajectory.md", "vs_trajectory.json", "vs_trajectory_B.png"):
        assert (tmp_path / name).stat().st_size > 0
