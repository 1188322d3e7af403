"""The planner: designs, profiles, superposition of goals, rejection reasons."""

import numpy as np
import pytest

from pkm_msgs_py.robot import load_preset
from pkm_plant.kinematics import inverse_kinematics, inverse_kinematics_many
from pkm_shaper.modal import modes
from pkm_shaper.planning import GoalRejected, PlanningError, ShapedReference, ShaperConfig, parse_profile
from pkm_shaper.shapers import SHAPERS, ImpulseSequence
from pkm_shaper.signals import PiecewiseLinear, shape

ROBOT = load_preset("paper")
B0, B1, B2 = (0.6, 1.15), (0.7, 1.15), (0.65, 1.05)
Q0 = inverse_kinematics(ROBOT, B0)


def reference(design="mean", family="zv", modes_="all", profile="step"):
    return ShapedReference(ROBOT, ShaperConfig(family, modes_, design, profile), Q0)


def test_mean_design_uses_the_poles_at_the_cartesian_midpoint():
    ref = reference("mean")
    plan = ref.add_goal(0.0, B1)
    qm = inverse_kinematics(ROBOT, ((0.6 + 0.7) / 2, 1.15), near=Q0)
    ms = modes(ROBOT, qm)
    seq = (
        SHAPERS["zv"]
        .function(ms[0].omega_n, ms[0].zeta)
        .convolve(SHAPERS["zv"].function(ms[1].omega_n, ms[1].zeta))
    )
    np.testing.assert_allclose(plan["moves"][0]["times_s"], seq.times, atol=1e-15)
    np.testing.assert_allclose(plan["moves"][0]["amplitudes"], seq.amplitudes, atol=1e-15)


@pytest.mark.parametrize("design", ["initial", "mean", "final", "swept"])
def test_static_designs_end_on_the_goal_and_start_at_the_start(design):
    ref = reference(design)
    ref.add_goal(0.0, B1)
    qg = inverse_kinematics(ROBOT, B1, near=Q0)
    r0, _ = ref.sample(0.0 - 1e-9, None)
    np.testing.assert_allclose(r0, Q0[[0, 2]], atol=1e-15)
    r_end, v_end = ref.sample(ref.last_impulse_time() + 1e-9, None)
    np.testing.assert_allclose(r_end, qg[[0, 2]], atol=1e-13)
    np.testing.assert_allclose(v_end, 0.0)


def test_a_new_goal_during_a_move_is_superposed_not_a_restart():
    ref = reference("mean")
    ref.add_goal(0.0, B1)
    ref.add_goal(0.3, B2)  # while the first move's impulses are in flight
    q1 = inverse_kinematics(ROBOT, B1, near=Q0)
    q2 = inverse_kinematics(ROBOT, B2, near=q1)
    seq1 = ImpulseSequence(
        np.array(ref.history[0]["moves"][0]["amplitudes"]), np.array(ref.history[0]["moves"][0]["times_s"])
    )
    seq2 = ImpulseSequence(
        np.array(ref.history[1]["moves"][0]["amplitudes"]), np.array(ref.history[1]["moves"][0]["times_s"])
    )
    expected = (
        PiecewiseLinear.constant(Q0[[0, 2]])
        + shape(PiecewiseLinear.step(0.0, np.zeros(2), (q1 - Q0)[[0, 2]]), seq1)
        + shape(PiecewiseLinear.step(0.3, np.zeros(2), (q2 - q1)[[0, 2]]), seq2)
    )
    t = np.linspace(0, 2.5, 2501)
    got = np.array([ref.sample(tt, None)[0] for tt in t])
    np.testing.assert_allclose(got, expected.value(t), atol=1e-14)
    np.testing.assert_allclose(got[-1], q2[[0, 2]], atol=1e-13)
    assert np.abs(got[300:400] - q1[[0, 2]]).max() > 1e-3  # the second move started before the first ended


def test_queued_goal_applies_at_the_first_sample_at_or_after_its_time():
    ref = reference("mean")
    ref.queue_goal(0.0105, B1)
    x0 = np.concatenate([Q0, np.zeros(4)])
    assert np.array_equal(ref.sample(0.010, x0)[0], Q0[[0, 2]])
    ref.sample(0.011, x0)
    assert ref.history and ref.history[0]["t0"] == 0.011


def test_scheduled_uses_measured_states_and_amplitudes_sum_to_one():
    ref = reference("scheduled")
    x = np.concatenate([Q0, np.zeros(4)])
    ref.queue_goal(0.0, B1)
    t = 0.0
    other = np.concatenate([inverse_kinematics(ROBOT, (0.68, 1.15), near=Q0), np.zeros(4)])
    while t < 1.0:
        ref.sample(t, x if t < 0.1 else other)  # the "measured" state moves on
        t = round(t + 1e-3, 9)
    imp = ref.impulses()
    assert len(imp["times_s"]) == 4
    assert abs(sum(imp["amplitudes"]) - 1.0) < 1e-12
    poles = imp["poles"][0]
    assert len(poles) == 4 and poles[0] != poles[-1]  # redesigned from the other state
    qg = inverse_kinematics(ROBOT, B1, near=Q0)
    np.testing.assert_allclose(ref.sample(2.0, other)[0], qg[[0, 2]], atol=1e-13)


def test_multistep_substeps_are_equal_in_joint_distance():
    c0, c1 = (0.2, 0.6), (0.5, 1.15)
    q0 = inverse_kinematics(ROBOT, c0)
    ref = ShapedReference(ROBOT, ShaperConfig("zv", "all", "mean", "multistep:3"), q0)
    plan = ref.add_goal(0.0, c1)
    assert len(plan["moves"]) == 3
    starts = [m["t0"] for m in plan["moves"]]
    assert starts[0] == 0.0 and np.all(np.diff(starts) > 0)
    pts = ref._substep_points(np.array(c0), np.array(c1), 3)
    # joint-space arc length along the line (fine sampling), at the sub-step points
    s = np.linspace(0, 1, 4001)
    q, _ = inverse_kinematics_many(
        ROBOT, np.array(c0)[None] + s[:, None] * (np.array(c1) - np.array(c0))[None]
    )
    arc = np.concatenate(
        [[0], np.cumsum(np.linalg.norm(np.diff(np.unwrap(q[:, [0, 2]], axis=0), axis=0), axis=1))]
    )
    sk = [np.linalg.norm(p - np.array(c0)) / np.linalg.norm(np.array(c1) - np.array(c0)) for p in pts]
    np.testing.assert_allclose(np.interp(sk, s, arc) / arc[-1], [1 / 3, 2 / 3, 1.0], atol=2e-3)
    # and the Cartesian spacing is far from equal there (the reason for the rule)
    assert abs(sk[0] - 1 / 3) > 0.05


def test_ramp_profile_is_the_shaped_ramp():
    ref = reference("mean", profile="ramp:0.5")
    plan = ref.add_goal(0.0, B1)
    seq = ImpulseSequence(np.array(plan["moves"][0]["amplitudes"]), np.array(plan["moves"][0]["times_s"]))
    qg = inverse_kinematics(ROBOT, B1, near=Q0)
    expected = PiecewiseLinear.constant(Q0[[0, 2]]) + shape(
        PiecewiseLinear.ramp(0.0, np.zeros(2), (qg - Q0)[[0, 2]], 0.5), seq
    )
    t = np.linspace(0, 1.5, 151)
    np.testing.assert_allclose([ref.sample(tt, None)[0] for tt in t], expected.value(t), atol=1e-14)
    assert ref.last_impulse_time() == pytest.approx(0.5 + seq.duration)


def test_a_given_sequence_replaces_the_design():
    seq = ImpulseSequence(np.array([0.5, 0.5]), np.array([0.0, 0.25]))
    ref = reference("mean")
    ref.add_goal(0.0, B1, sequence=seq)
    assert ref.impulses()["times_s"] == [0.0, 0.25]


@pytest.mark.parametrize(
    "goal,reason",
    [
        ((float("nan"), 1.0), "nan"),
        ((float("inf"), 1.0), "nan"),
        ((5.0, 5.0), "unreachable"),
    ],
)
def test_bad_goals_are_rejected_with_a_reason_and_change_nothing(goal, reason):
    ref = reference("mean")
    with pytest.raises(GoalRejected) as exc:
        ref.queue_goal(0.0, goal)
    assert exc.value.reason == reason
    assert not ref.history and not ref._queued


def test_goal_near_a_singularity_is_rejected_as_singular():
    robot = ROBOT.replace(min_jacobian_ratio=0.9)  # every point is "too badly conditioned"
    ref = ShapedReference(robot, ShaperConfig(), Q0)
    with pytest.raises(GoalRejected) as exc:
        ref.queue_goal(0.0, B1)
    assert exc.value.reason == "singular" and "conditioned" in str(exc.value)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"family": "zz"}, "shaper = 'zz'"),
        ({"modes": "mid"}, "modes = 'mid'"),
        ({"design": "best"}, "design = 'best'"),
        ({"profile": "multistep:0"}, "profile = 'multistep:0'"),
    ],
)
def test_bad_settings_name_the_value(kwargs, match):
    with pytest.raises(PlanningError, match=match):
        ShaperConfig(**kwargs)


def test_parse_profile():
    assert parse_profile("step") == ("step", 0.0)
    assert parse_profile("multistep:4") == ("multistep", 4)
    assert parse_profile("ramp:0.8") == ("ramp", 0.8)
    for bad in ("ramp:-1", "ramp:x", "multistep:2.5", "step:3"):
        with pytest.raises(PlanningError):
            parse_profile(bad)


def test_command_is_the_reference_signal_known_ahead():
    ref = reference("mean")
    ref.add_goal(0.0, B1)
    cmd = ref.command()
    for t in np.linspace(-0.1, ref.last_impulse_time() + 0.5, 57):
        np.testing.assert_allclose(cmd.value(t), ref.sample(t, None)[0], atol=1e-15)
    sch = reference("scheduled")
    sch.add_goal(0.0, B1, np.concatenate([Q0, np.zeros(4)]))
    with pytest.raises(ValueError, match="scheduled move"):
        sch.command()


def test_the_plain_design_names_are_the_table_s():
    from pkm_shaper.names import DESIGNS
    from pkm_shaper.planning import DESIGN_TABLE

    assert DESIGNS == tuple(DESIGN_TABLE)
    assert all(d.needs and callable(d.plan) for d in DESIGN_TABLE.values())
    # a design's profiles are checked from its row
    with pytest.raises(PlanningError, match=r"the refined design takes a step or a ramp profile"):
        ShaperConfig("zv", "all", "refined", profile="multistep:3")
