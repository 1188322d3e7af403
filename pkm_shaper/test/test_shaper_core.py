"""The shaper node's logic without ROS (pkm_shaper.shaper_core): goals, events, settings."""

from __future__ import annotations

import numpy as np
import pytest

from pkm_msgs_py.errors import ParameterError
from pkm_msgs_py.robot import load_preset
from pkm_plant.kinematics import inverse_kinematics
from pkm_shaper.shaper_core import ShaperCore
from pkm_shaper.shaper_params import ShaperSettings

ROBOT = load_preset("paper")
VALUES = {"shaper.goal_bounds": [-1.0, -1.0, 2.0, 2.0]}    # the rest: the table's defaults


def _settings(**changes) -> ShaperSettings:
    return ShaperSettings.from_values(ROBOT, dict(VALUES, **changes))


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _core(**changes):
    clock = Clock()
    return ShaperCore(ROBOT, _settings(**changes), clock=clock), clock


def _rest(point):
    return np.concatenate([inverse_kinematics(ROBOT, point), np.zeros(4)])


def _moving():
    """A core at rest at (0.6, 1.15) with the goal (0.7, 1.15) applied at step 1."""
    core, _ = _core()
    x = _rest((0.6, 1.15))
    core.step(0, x)
    core.goal((0.7, 1.15), 1)
    core.step(1, x)
    return core, x


def test_goal_events_in_order_and_the_design_is_announced():
    core, clock = _core()
    events, _ = _simulated(core, _rest((0.6, 1.15)), (0.7, 1.15), 1500)
    names = [e.state for _, e in events]
    assert names == ["started", "designed", "done"], names
    (k_start, started), (k_design, designed), (k_done, done) = events
    assert k_start == 1 and started.values["t_start"] == pytest.approx(1e-3)
    assert k_design == 1 + 40           # the first impulse is design_budget_ms after the goal is applied
    assert designed.level == 0 and designed.values["fallback"] is False
    assert designed.values["design"]["status"] in ("refined", "partial")
    assert done.values["error_m"] < 2e-3 and k_done * 1e-3 >= core.ref.last_impulse_time() + 0.2 - 1e-9
    st = core.status()
    assert st["last_design"]["evaluations"] <= 60 and st["goals"]["accepted"] == 1 and st["fault"] is None


def test_a_budget_of_one_evaluation_falls_back_and_says_so_at_warn():
    core, _ = _core(**{"shaper.design_max_evaluations": 1})
    x = _rest((0.2, 0.6))
    core.step(0, x)
    core.goal((0.5, 1.15), 1)
    events = [e for k in range(1, 100) for e in core.step(k, x)[2]]
    designed = next(e for e in events if e.state == "designed")
    assert designed.level == 1 and designed.values["fallback"] is True
    assert designed.values["reason_design"] == "evaluations" and designed.values["pre_predicted_pct"] > 5


def test_flood_out_of_range_and_unreachable_goals_are_rejected_with_their_reason():
    core, clock = _core(**{"shaper.max_goal_rate": 2.0})
    core.step(0, _rest((0.6, 1.15)))
    assert core.goal((5.0, 5.0), 1).values["reason"] == "out_of_range"
    assert core.goal((1.9, 1.9), 2).values["reason"] == "unreachable"
    assert core.goal((0.61, 1.15), 3).values["reason"] == "flood"      # 2 tokens spent above
    clock.t += 1.0
    assert core.goal((0.61, 1.15), 4).state == "accepted"


@pytest.mark.parametrize("key,value", [("shaper.family", "zz"), ("shaper.modes", "both"),
                                       ("shaper.design", "best"), ("shaper.profile", "multistep:x")])
def test_bad_settings_name_the_full_parameter(key, value):
    core, _ = _core()
    with pytest.raises(ParameterError, match=key.replace(".", r"\.")):
        core.check({key: value})
    with pytest.raises(ParameterError, match=key.replace(".", r"\.")):
        _settings(**{key: value})


def test_new_settings_apply_from_the_next_goal():
    core, x = _moving()
    core.change({"shaper.family": "zvd", "shaper.design": "mean"})
    for k in range(2, 30):
        core.step(k, x)
    assert core.config.design == "refined"            # the refined move's design is still pending
    for k in range(30, 60):
        core.step(k, x)
    assert (core.config.family, core.config.design) == ("zvd", "mean")
    core.goal((0.65, 1.15), 2)
    core.step(60, x)
    assert core.ref.history[0]["family"] == "zv" and core.ref.history[-1]["family"] == "zvd"

def _simulated(core, x0, goal, n, control_rate=1000.0):
    """Step the core against the offline plant (sampled PD), the way the lockstep graph does."""
    from pkm_controller.pd import PDController, PDGains
    from pkm_plant import integrators as itg
    from pkm_plant.plant import Plant

    plant = Plant(ROBOT, itg.IntegratorSettings(method="rk4", dt=1e-3), x0=x0)
    pd, h, events = PDController(PDGains.from_robot(ROBOT)), 1.0 / control_rate, []
    for k in range(n):
        r, rd, ev, _ = core.step(k, plant.x.copy())
        events += [(k, e) for e in ev]
        if k == 0 and goal is not None:
            core.goal(goal, 7)
        tau = pd.compute(r, rd, plant.x[[0, 2]], plant.x[[4, 6]])
        plant.step_hold(tau, h)
    return events, plant


def test_done_only_once_e_is_in_the_goal_band_and_failed_when_it_never_gets_there():
    core, _ = _core()
    events, plant = _simulated(core, _rest((0.2, 0.6)), (0.5, 1.15), 1200)
    done = [(k, e) for k, e in events if e.state == "done"]
    assert len(done) == 1
    k_done, ev = done[0]
    assert ev.values["error_m"] <= max(5e-4, 0.02 * np.hypot(0.3, 0.55))
    t_end = core.ref.last_impulse_time()
    assert k_done * 1e-3 >= t_end + 0.2 - 1e-9           # held in the band for settle_time
    # a robot whose torques cannot reach (saturated at 0.05 N m): never in the band -> failed
    weak = ROBOT.replace(tau_max=(0.05, 0.05))
    core = ShaperCore(weak, ShaperSettings.from_values(weak, dict(VALUES, **{"shaper.move_timeout": 0.5,
                                                                            "shaper.design": "mean"})))
    global_robot = ROBOT
    try:
        globals()["ROBOT"] = weak
        events, _ = _simulated(core, _rest((0.6, 1.15)), (0.7, 1.15), 2000)
    finally:
        globals()["ROBOT"] = global_robot
    failed = [e for _, e in events if e.state == "failed"]
    assert failed and failed[0].level == 2 and failed[0].values["reason"] == "not_settled"
    assert "mm from the goal" in failed[0].values["why"]
    assert not [e for _, e in events if e.state == "done"]


def test_other_assembly_mode_is_a_fault_goals_are_refused_and_it_clears_when_back():
    core, x = _moving()
    from pkm_plant.kinematics import forward_kinematics
    other = forward_kinematics(ROBOT, x[0], x[2], -int(np.sign(np.sin(x[1] - x[3]))))
    _, _, events, changed = core.step(2, np.concatenate([other, np.zeros(4)]))
    assert changed and core.fault is not None and "assembly mode" in core.fault
    failed = [e for e in events if e.state == "failed"]
    assert failed and failed[0].values["reason"] == "mode"
    ev = core.goal((0.65, 1.15), 2)
    assert ev.state == "rejected" and ev.values["reason"] == "assembly_mode"
    assert core.status()["fault"] == core.fault
    # back in the configured mode (a plant restarted at a known configuration): goals again
    core.step(0, x)
    assert core.fault is None
    assert core.goal((0.65, 1.15), 3).state == "accepted"


def test_expected_modes_are_those_of_the_first_state_not_of_home():
    """Trajectory A starts at (0.5, 0.5), in the other assembly mode than home: no fault, and
    its goal is taken (the demo's first move)."""
    x = _rest((0.5, 0.5))
    from pkm_plant.health import modes_of
    assert modes_of(x[:4])[0] != modes_of(_rest(ROBOT.home)[:4])[0]
    core, _ = _core()
    core.step(0, x)
    assert core.fault is None
    assert core.goal((0.5, 0.6), 1).state == "accepted"


def test_a_goal_in_the_other_assembly_mode_is_rejected():
    core, _ = _core()
    core.step(0, _rest((0.6, 1.15)))
    ev = core.goal((0.5, 0.5), 1)                   # reachable, but across a parallel singularity
    assert ev.state == "rejected" and ev.values["reason"] == "assembly_mode", ev.values


def test_every_goal_message_is_a_goal_of_its_own_and_the_level_says_the_fault():
    core, _ = _core()
    core.step(0, _rest((0.6, 1.15)))
    a = core.receive((0.7, 1.15), 0)
    b = core.receive((0.7, 1.15), 0)                  # the same content, stamp 0 (ros2 topic pub): a new goal
    assert [e.state for e in a + b] == ["accepted", "accepted"] and a[0].gid == 1 and b[0].gid == 2
    ans = b[0].answer()
    assert {k: ans[k] for k in ("goal_id", "state", "x", "y", "frame_id", "stamp")} == {
        "goal_id": 2, "state": "accepted", "x": 0.7, "y": 1.15, "frame_id": "world", "stamp": 0}
    bad = core.rejected((0.7, 1.15), 5, "frame", "goal frame_id 'map', expected 'world'", "map")
    assert (bad.gid, bad.answer()["reason"], bad.frame_id) == (3, "frame", "map")
    assert core.level() == (0, "shaper zv, modes all, design refined, profile step")
    core.fault = "assembly mode changed"
    assert core.level() == (2, "fault: assembly mode changed")


def test_a_goal_before_the_first_state_is_decided_at_it_or_rejected_not_ready_after_5_s():
    core, clock = _core()
    assert core.goal((0.7, 1.15), 7) is None                       # held: no joint_states yet
    assert core.goal((5.0, 5.0), 8).values["reason"] == "out_of_range"   # what needs no state, at once
    clock.t += 1.0
    assert core.expire() == []
    _, _, events, _ = core.step(3000, _rest((0.6, 1.15)))         # a realtime plant already at step 3000
    assert [(e.state, e.stamp_ns) for e in events] == [("accepted", 7), ("started", 7)]
    assert events[1].values["t_start"] == pytest.approx(3.0)
    assert events[1].values["wait_s"] == pytest.approx(1.0)       # from its arrival
    lonely, clock = _core()
    assert lonely.goal((0.7, 1.15), 9) is None
    clock.t += 5.5                                                 # no plant publishes
    [ev] = lonely.expire()
    assert (ev.state, ev.values["reason"], ev.stamp_ns) == ("rejected", "not_ready", 9)
    assert lonely.expire() == [] and lonely.step(0, _rest((0.6, 1.15)))[2] == []    # answered once


def test_a_goal_overtaken_by_a_later_one_is_superseded_never_done():
    core, _ = _core()
    from pkm_controller.pd import PDController, PDGains
    from pkm_plant import integrators as itg
    from pkm_plant.plant import Plant
    plant = Plant(ROBOT, itg.IntegratorSettings(method="rk4", dt=1e-3), x0=_rest((0.6, 1.15)))
    pd, events = PDController(PDGains.from_robot(ROBOT)), []
    for k in range(2500):
        if k in (5, 6, 200):                           # two goals between two samples, one mid-move
            events += core.receive((0.7, 1.15) if k != 6 else (0.65, 1.15), k)
        r, rd, ev, _ = core.step(k, plant.x.copy())
        events += ev
        plant.step_hold(pd.compute(r, rd, plant.x[[0, 2]], plant.x[[4, 6]]), 1e-3)
    by_id = {}
    for e in events:
        by_id.setdefault(e.gid, []).append(e.state)
    assert by_id[1] == ["accepted", "started", "superseded"], by_id
    assert by_id[2][0] == "accepted" and by_id[2][-1] == "superseded" and "done" not in by_id[2]
    assert by_id[3][0] == "accepted" and by_id[3][-1] == "done", by_id
    sup = next(e for e in events if e.gid == 2 and e.state == "superseded")
    assert sup.values["by"] == 3 and sup.values["reason"] == "superseded"


def test_a_goal_where_the_robot_rests_is_done_at_once_already_there():
    core, _ = _core()
    core.step(0, _rest((0.6, 1.15)))
    events = core.receive((0.6002, 1.15), 1)                     # 0.2 mm: inside the 0.5 mm band
    assert [e.state for e in events] == ["accepted", "done"]
    assert events[1].values["reason"] == "already_there" and events[1].values["error_m"] < 5e-4
    assert not core.ref.history and not core.queued             # no move
    assert "pre_predicted_pct" not in events[1].values
    assert [e.state for e in core.receive((0.61, 1.15), 2)] == ["accepted"]     # 10 mm: a move


def test_stop_mid_move_cancels_the_goals_and_ends_at_rest_where_it_says():
    core, _ = _core()
    from pkm_controller.pd import PDController, PDGains
    from pkm_plant import integrators as itg
    from pkm_plant.kinematics import end_effector
    from pkm_plant.plant import Plant
    ok, msg, ev = core.stop()
    assert ok and ev == [] and "nothing to stop" in msg
    plant = Plant(ROBOT, itg.IntegratorSettings(method="rk4", dt=1e-3), x0=_rest((0.6, 1.15)))
    pd, events, answer = PDController(PDGains.from_robot(ROBOT)), [], None
    for k in range(3000):
        if k == 2:
            events += core.receive((0.7, 1.15), 1)
        r, rd, ev, _ = core.step(k, plant.x.copy())
        events += ev
        if k == 150:                                   # mid-move, a goal queued behind it
            events += core.receive((0.65, 1.15), 2)
            answer = core.stop()
            events += answer[2]
        plant.step_hold(pd.compute(r, rd, plant.x[[0, 2]], plant.x[[4, 6]]), 1e-3)
    ok, msg, _ = answer
    assert ok and "stopping" in msg, msg
    states = {(e.gid, e.state) for e in events}
    assert {(1, "cancelled"), (2, "cancelled")} <= states and not {(1, "done"), (2, "done")} & states
    import re
    rest = np.array([float(v) for v in re.search(r"rest at \(([-\d.]+), ([-\d.]+)\)", msg).groups()])
    e_end = end_effector(ROBOT, plant.x[:4])
    assert np.abs(plant.x[4:]).max() < 1e-3 and np.linalg.norm(e_end - rest) < 2e-3, (e_end, rest)
    assert 0.6 < e_end[0] < 0.7                        # it stopped short of the goal
    ok, msg, ev = core.stop()                          # at rest: nothing changes
    assert ok and ev == [] and "nothing to stop" in msg


def test_a_move_predicted_to_leave_the_assembly_mode_is_refused_and_recover_takes_the_measured_modes():
    core, _ = _core(**{"shaper.goal_bounds": [-1.0, -1.0, 2.0, 2.0]})
    core.step(0, _rest((1.5, 0.2)))
    [ev] = core.receive((0.5, 0.0), 1)
    assert ev.state == "rejected" and ev.values["reason"] == "mode_change", ev.values
    assert "ends at E = (" in ev.values["why"]
    # a robot at rest in the other assembly mode (it came back in another branch): a fault ...
    from pkm_plant.kinematics import forward_kinematics
    x = _rest((0.6, 1.15))
    core.step(1, x)
    other = np.concatenate([forward_kinematics(ROBOT, x[0], x[2], -int(np.sign(np.sin(x[1] - x[3])))),
                            np.zeros(4)])
    core.step(2, other)
    assert core.fault is not None and core.goal((0.61, 1.15), 2).values["reason"] == "assembly_mode"
    moving = other.copy()
    moving[4] = 0.3
    core.step(3, moving)
    assert core.recover()[0] is False                 # not at rest
    core.step(4, other)
    ok, msg = core.recover()
    assert ok and "took the measured modes" in msg and core.fault is None
    from pkm_plant.kinematics import end_effector
    e = end_effector(ROBOT, other[:4])
    ev = core.goal((e[0] + 0.01, e[1]), 3)           # reachable from there, in its branch
    assert ev.state == "accepted", ev.values


def test_a_stop_during_the_plants_safe_stop_is_reported_not_fought():
    core, x = _moving()                                 # a move applied at step 1
    core.safe_stop = "brake"                            # plant/status: no effort_command, braking
    ok, msg, events = core.stop()
    assert ok and "safe stop (brake)" in msg and [e.state for e in events] == ["cancelled"]
    assert not core.queued and not core.ref._queued    # no shaped stop planned against the brake
    x_braked = _rest((0.63, 1.15))
    r, _, _, _ = core.step(2, x_braked)                 # still braking: the reference is left alone
    assert not np.allclose(r, x_braked[[0, 2]])
    core.safe_stop = None                               # commands reach the plant again
    r, _, events, _ = core.step(3, x_braked)
    np.testing.assert_allclose(r, x_braked[[0, 2]], atol=1e-12)     # held where the robot is
    assert events == [] and not core.ref.moving
