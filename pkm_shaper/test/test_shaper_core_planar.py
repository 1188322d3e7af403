"""The shaper core on planar robots (3-RRR, 3-PRR): goals with an orientation, the orientation
kept by an (x, y) goal, rejections with their reasons, modes, stop, the status's modes; and the
joint vector <-> state conversion and the mode signs it rests on."""

from __future__ import annotations

import itertools
import math
import re
import time

import numpy as np
import pytest

from bringup_scripts.simulation.planar_metrics import planar_comparison_metrics
from bringup_scripts.simulation.planar_runner import PlanarScenario, run_planar
from pkm_msgs_py.robot import load_preset
from pkm_shaper.goal_kinematics import PlanarKinematics
from pkm_shaper.planar_planning import det_a, planar_modes_of
from pkm_shaper.shaper_core import ShaperCore, pose_from_quaternion
from pkm_shaper.planning import GoalRejected
from pkm_shaper.shaper_params import ShaperSettings

PRESETS = {name: load_preset(name) for name in ("3rrr", "3prr")}
MOVE = (0.05, 0.0, math.radians(8.0))        # from home (0, 0, 0): 0.05 m and 8 deg


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _core(name="3rrr", clock=None, **changes):
    robot = PRESETS[name]
    return ShaperCore(robot, ShaperSettings.from_values(robot, changes), clock=clock or Clock())


class CoreSource:
    """The core as the reference source of the offline planar runner (sampled PD at 1 kHz):
    each period it gets the joint vector (what joint_states carries), the way the lockstep
    graph drives the shaper; ``goals`` {step: [pose, ...]} are received after that step."""

    def __init__(self, core: ShaperCore, goals: dict):
        self.core, self.goals, self.k, self.events, self.out = core, goals, None, [], None
        self.kin = core.kin

    def sample(self, t, x):
        k = int(round(t / self.core.h))
        if k != self.k:
            r, rd, ev, _ = self.core.step(k, self.kin.joints(x))
            self.events += [(k, e) for e in ev]
            for g in self.goals.get(k, []):
                self.events += [(k, e) for e in self.core.receive(g, k)]
            self.k, self.out = k, (r, rd)
        return self.out


def _run(core, start, goals, duration, goal_for_metrics):
    src = CoreSource(core, goals)
    sc = PlanarScenario(start=tuple(start), goal=tuple(goal_for_metrics), duration=duration,
                        control_rate=1000.0)
    return run_planar(core.kin.model, sc, src), src.events, sc


# ----------------------------------------------------------------------------- kinematics
@pytest.mark.parametrize("name", ["3rrr", "3prr", "3rpr"])
def test_joint_vector_gives_the_state_and_the_modes_are_the_ik_branches(name):
    desc = load_preset(name)
    rng = np.random.default_rng(3)
    for actuated in (0, 1):
        d = desc
        for ci in range(3):
            d = d.replace_chain(ci, actuated=actuated)
        kin = PlanarKinematics(d)
        m = kin.model
        seen = 0
        for wm in itertools.product((1, -1), repeat=3):
            for _ in range(6):
                p = np.asarray(d.home) + rng.uniform(-1, 1, 3) * (0.06, 0.06, 0.3)
                try:
                    q = m.ik(p, working_mode=wm)
                except ValueError:
                    continue
                seen += 1
                assert planar_modes_of(m, q)[1:] == wm
                assert det_a(m, q) == pytest.approx(m.measures(q)["det_A"], abs=1e-12)
                x = np.concatenate([q, rng.normal(size=m.n)])
                w = kin.joints(x)
                np.testing.assert_allclose(kin.coordinates(w), x, atol=1e-12)
                w[: kin.n_joints] += 2 * np.pi * (np.array([j == "R" for c in d.chains for j in c.joints]))
                back = kin.coordinates(w)   # every revolute joint 2 pi on: the same pose and actuated values
                np.testing.assert_allclose(kin.pose(back), kin.pose(x), atol=1e-12)
                np.testing.assert_allclose(m.actuated(back[:m.n]) % (2 * np.pi),
                                           m.actuated(x[:m.n]) % (2 * np.pi), atol=1e-12)
        assert seen > 20
    with pytest.raises(ValueError, match="expected 18: positions and velocities of"):
        PlanarKinematics(desc).coordinates(np.zeros(14))


def test_a_quaternion_is_a_yaw_or_refused_with_the_reason():
    yaw = 0.3
    assert pose_from_quaternion(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)) == pytest.approx(yaw)
    assert pose_from_quaternion(0.0, 0.0, -math.sin(yaw / 2), -math.cos(yaw / 2)) == pytest.approx(yaw)
    with pytest.raises(GoalRejected, match="not a rotation about z") as exc:
        pose_from_quaternion(0.1, 0.0, math.sin(yaw / 2), math.cos(yaw / 2) * 0.995)
    assert exc.value.reason == "orientation"
    with pytest.raises(GoalRejected, match="not a unit quaternion") as exc:
        pose_from_quaternion(0.0, 0.0, 0.0, 0.0)                 # an orientation left unset
    assert exc.value.reason == "orientation"
    with pytest.raises(GoalRejected) as exc:
        pose_from_quaternion(0.0, 0.0, math.nan, 1.0)
    assert exc.value.reason == "nan"


# ----------------------------------------------------------------------------- goals
@pytest.mark.parametrize("name", ["3rrr", "3prr"])
def test_a_goal_with_an_orientation_is_designed_and_its_reference_ends_at_the_ik(name):
    core = _core(name, clock=time.monotonic)          # design_ms: goal receipt -> design, wall clock
    core.warm_up()                                    # as the node does: the kernels compiled
    run, events, sc = _run(core, (0.0, 0.0, 0.0), {0: [MOVE]}, 1.6, MOVE)
    states = [(k, e.state) for k, e in events]
    assert [s for _, s in states] == ["accepted", "started", "designed", "done"], states
    acc, started, designed, done = (e for _, e in events)
    assert acc.answer()["phi"] == pytest.approx(MOVE[2]) and acc.answer()["goal"] == pytest.approx(list(MOVE))
    d = designed.values["design"]
    # refined (or the mean design kept because it already met the target: seed_at_target), at OK
    assert d["status"] in ("refined", "partial") and designed.level == 0, d
    assert not d["reason"].startswith("seed_at_target") or d["pre_seed_pct"] <= 0.05, d
    assert designed.values["pre_predicted_pct"] <= 0.1 and 0 < designed.values["design_ms"] < 2e3
    m = core.kin.model
    q_goal = m.ik(MOVE, near=run.q_start)
    np.testing.assert_allclose(core.ref.command().value(10.0), m.actuated(q_goal), atol=1e-12)
    assert done.values["error_m"] <= 1e-3 and done.values["error_rad"] <= 1e-3 / m.desc.platform_radius
    unshaped = run_planar(m, sc)
    met = planar_comparison_metrics(run, unshaped, core.ref.last_impulse_time())
    print(f"{name}: PRE {met['pre_pct']:.4f} % (predicted {designed.values['pre_predicted_pct']:.4f} %), "
          f"design {designed.values['design_ms']:.1f} ms, {d['status']} ({d['reason']})")
    assert met["pre_pct"] <= 0.1, met
    assert np.linalg.norm(run.pose[-1, :2] - MOVE[:2]) < 2e-4 and abs(run.pose[-1, 2] - MOVE[2]) < 1e-3
    st = core.status()
    assert [md["label"] for md in st["goal_modes"]] == ["low", "mid", "high"]
    assert all(md["f_hz"] > 0 and 0 < md["zeta"] < 1 for md in st["goal_modes"])
    assert st["phi_commanded"] == pytest.approx(MOVE[2]) and len(st["poles"]) == 3


def test_an_xy_goal_keeps_the_orientation_commanded_last():
    core = _core("3rrr", **{"shaper.design": "mean"})
    kin = core.kin
    x0 = np.concatenate([kin.model.ik((0.0, 0.0, 0.05)), np.zeros(kin.n)])
    core.step(0, kin.joints(x0))
    [a] = core.receive((0.02, 0.0), 1)           # no orientation asked yet: the measured one
    assert a.state == "accepted" and a.point[2] == pytest.approx(0.05)
    assert "orientation kept: phi = 0.05 rad" in a.values["note"]
    [b] = core.receive((0.02, 0.01, -0.1), 2)
    [c] = core.receive((0.03, 0.01), 3)           # the same step: it keeps b's, not the measured
    assert (b.state, c.state) == ("accepted", "accepted") and c.point[2] == pytest.approx(-0.1)
    assert c.answer()["phi"] == pytest.approx(-0.1) and "(0.03, 0.01, -0.1 rad)" in c.text
    core.step(1, kin.joints(x0))
    assert core.ref.point_goal == pytest.approx([0.03, 0.01, -0.1])
    bad = core.receive((0.03, 0.01, math.radians(150)), 4)[0]  # rejected: the orientation kept is c's
    assert bad.state == "rejected" and bad.values["reason"] == "unreachable"
    assert core.receive((0.02, 0.0), 5)[0].point[2] == pytest.approx(-0.1)
    # the five-bar's goals stay (x, y): a pose's angle is dropped
    paper = load_preset("paper")
    five = ShaperCore(paper, ShaperSettings.from_values(paper, {}), clock=Clock())
    from pkm_plant.kinematics import inverse_kinematics
    five.step(0, np.concatenate([inverse_kinematics(five.robot, (0.6, 1.15)), np.zeros(4)]))
    [f] = five.receive((0.62, 1.15, 0.7), 1)
    assert f.state == "accepted" and f.point == [0.62, 1.15] and "phi" not in f.answer()


def test_rejections_have_their_reasons_on_a_3rrr():
    core = _core("3rrr", **{"shaper.max_goal_rate": 100.0})
    kin = core.kin
    core.step(0, kin.joints(kin.home_state()))
    why = {}
    for goal in [(5.0, 0.0, 0.0), (0.5, 0.5, 0.0), (0.0, 0.0, math.nan), (-0.2, -0.175, -0.5),
                 (0.0, -0.225, 0.0)]:
        [ev] = core.receive(goal, 1)
        assert ev.state == "rejected"
        why.setdefault(ev.values["reason"], []).append(ev.values["why"])
    assert set(why) == {"out_of_range", "unreachable", "nan", "singular"}, why
    assert "out of reach of chain c2" in why["unreachable"][0]
    type2, type1 = why["singular"]
    assert "type-2 (parallel) singularity" in type2 and "type-1 (serial) singularity" in type1
    assert "not three finite numbers" in why["nan"][0]
    ev = core.rejected((0.01, 0.0, 0.0), 2, "frame", "goal frame_id 'map', expected 'world'", "map")
    assert ev.values["reason"] == "frame" and ev.answer()["phi"] == 0.0
    # already there, orientation included: 0.2 mm and 0.1 deg inside the band; 1 deg is a move
    there = core.receive((0.0002, 0.0, math.radians(0.1)), 3)
    assert [e.state for e in there] == ["accepted", "done"] and there[1].values["reason"] == "already_there"
    assert "deg from the goal" in there[1].values["why"]
    assert [e.state for e in core.receive((0.0, 0.0, math.radians(1.0)), 4)] == ["accepted"]


def test_another_working_mode_at_rest_is_a_fault_and_recover_takes_it():
    core = _core("3prr")
    kin, m = core.kin, core.kin.model
    core.step(0, kin.joints(kin.home_state()))
    other = np.concatenate([m.ik((0.0, 0.0, 0.0), working_mode=(1, -1, 1)), np.zeros(kin.n)])
    core.step(1, kin.joints(other))
    assert core.fault is not None and "working mode changed" in core.fault
    ev = core.receive((0.01, 0.0, 0.0), 1)[0]
    assert ev.values["reason"] == "working_mode"
    ok, msg = core.recover()
    assert ok and "took the measured modes" in msg and "working mode (+1, -1, +1)" in msg
    assert core.ref.working_mode == (1, -1, 1)
    ev = core.receive((0.01, 0.0, 0.0), 2)[0]
    assert ev.state == "accepted", ev.values
    np.testing.assert_allclose(planar_modes_of(m, core.ref.validate_goal((0.01, 0.0, 0.0)))[1:], (1, -1, 1))


def test_stop_mid_move_ends_at_rest_at_the_pose_it_says():
    core = _core("3rrr", **{"shaper.design": "mean"})
    src = CoreSource(core, {1: [MOVE]})
    answer = {}

    class Stopper(CoreSource):
        def sample(self, t, x):
            out = src.sample(t, x)
            if src.k == 120 and "msg" not in answer:
                answer["msg"] = core.stop()
            return out

    m = core.kin.model
    sc = PlanarScenario(start=(0.0, 0.0, 0.0), goal=MOVE, duration=2.0, control_rate=1000.0)
    run = run_planar(m, sc, Stopper(core, {}))
    ok, msg, events = answer["msg"]
    assert ok and "stopping" in msg and [e.state for e in events] == ["cancelled"], msg
    g = re.search(r"rest at \(([-\d.]+), ([-\d.]+)\) m, phi ([-\d.]+) rad", msg)
    rest = np.array([float(v) for v in g.groups()])
    assert np.abs(run.x[-1, m.n:]).max() < 5e-3             # at rest (REST_SPEED / 10), 1.9 s on
    np.testing.assert_allclose(run.pose[-1], rest, atol=1e-3)
    assert 0.0 < rest[0] < MOVE[0] and 0.0 < rest[2] < MOVE[2]          # short of the goal
    assert core.phi_cmd == pytest.approx(rest[2], abs=1e-4)


def test_a_move_the_model_predicts_to_end_in_the_other_assembly_mode_is_refused():
    """From home, a 3-RRR goal turned -29 deg is reachable and clear of the singularity margins,
    but the PD move to it crosses a type-2 singularity and comes to rest in the other assembly
    mode (the offline run of the same move ends there: phi -0.75 rad, det A < 0)."""
    core = _core("3rrr", **{"shaper.design": "mean"})
    core.step(0, core.kin.joints(core.kin.home_state()))
    [ev] = core.receive((0.008, -0.015, -0.512), 1)
    assert (ev.state, ev.values["reason"]) == ("rejected", "mode_change"), ev.values
    want = "in assembly mode -1, working mode (+1, +1, +1); the robot is in assembly mode +1"
    assert want in ev.values["why"], ev.values["why"]
    lenient = _core("3rrr", **{"shaper.design": "mean", "shaper.check_modes": False})
    lenient.step(0, lenient.kin.joints(lenient.kin.home_state()))
    assert lenient.receive((0.008, -0.015, -0.512), 1)[0].state == "accepted"
