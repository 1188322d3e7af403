"""Peers that die, come back or are misconfigured; a plant that diverges.

* lockstep: the controller killed mid-move -> the plant waits (bounded), re-publishes the
  state and says so; a new controller resumes the loop, and the run is still the offline
  runner's to round-off (lockstep only pauses);
* lockstep: the shaper killed -> the controller holds the last reference and says so;
* realtime: the controller killed -> the plant zeroes the torques after its timeout;
* a bad params file -> each node exits non-zero naming the parameter;
* a torque that makes the integration diverge -> the plant stops with the reason.
"""

import signal
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState

from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.simulation.runner import Scenario
from pkm_msgs_py import convert as cv
from pkm_msgs_py import topics as tp
from pkm_msgs_py.robot import load_preset
from pkm_shaper.planning import ShaperConfig

sys.path.insert(0, str(Path(__file__).parent))
from rosutil import (H, PRESET, Graph, GraphProbe, answers, last_step, start_graph, step,  # noqa: E402
                     wait_for)

pytestmark = pytest.mark.ros


def test_lockstep_controller_killed_mid_move_plant_waits_and_a_new_controller_resumes(tmp_path):
    start, goal = (0.6, 1.15), (0.7, 1.15)
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        procs = start_graph(g, plant=["-p", "plant.lockstep_timeout:=0.3"])
        pr.wait_running()
        stamp = pr.send_goal(*goal)
        started = pr.answer(stamp, "started")
        pr.wait_step(started["step"] + 200)
        procs["controller"].popen.kill()                          # SIGKILL: no goodbye
        procs["controller"].wait(5)
        wait_for(lambda: "no effort_command for step" in procs["plant"].log(), 10,
                 what="the plant's wait log")
        k_stuck = last_step(pr.states)
        wait_for(lambda: procs["plant"].log().count("re-publishing the state") >= 2, 10, what="re-publishing")
        assert last_step(pr.states) == k_stuck, "the plant stepped without a controller"
        again = g.start("controller", name="controller2")
        wait_for(lambda: "lockstep resumed at step" in procs["plant"].log(), 30, what="resumption")
        k_end = k_stuck + 600
        pr.wait_step(k_end)
        states = {step(m): np.array(m.position) for _, m in list(pr.states)}
        assert procs["plant"].alive() and procs["shaper"].alive() and again.alive()
    sc = Scenario(start, goal, duration=(k_end + 1) * H, control_rate=1000.0, goal_time=started["t_start"])
    out = simulate_move(load_preset("paper"), sc, ShaperConfig("zv", "all", "refined"))
    ks = [k for k in states if started["step"] <= k <= k_end]
    assert len(ks) >= 0.99 * (k_end + 1 - started["step"])
    err = max(np.abs(states[k] - out.shaped.q[k]).max() for k in ks)
    assert err <= 1e-9, f"paused lockstep run differs from the offline run by {err:.3e} rad"


def test_lockstep_shaper_killed_controller_holds_the_last_reference(tmp_path):
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        procs = start_graph(g, controller=["-p", "controller.timeout:=0.3"])
        pr.wait_running()
        last_ref = None
        wait_for(lambda: pr.refs, 10, what="a reference")
        procs["shaper"].popen.kill()
        procs["shaper"].wait(5)
        last_ref = np.array(pr.refs[-1][1].position)
        wait_for(lambda: "holding the last one" in procs["controller"].log(), 10, what="the hold log line")
        k = last_step(pr.states)
        pr.wait_step(k + 300, timeout=30)                          # the loop goes on without a shaper
        q = np.array(pr.states[-1][1].position)
        np.testing.assert_allclose(q[[0, 2]], last_ref, atol=1e-6)
        assert procs["plant"].alive() and procs["controller"].alive()


# in make test again: its first goal, sent as soon as the shaper is on the goal topic, was now and
# then rejected not_ready (the shaper had no joint_states yet); such a goal is now held for the
# first state (3 of 3 runs under two CPU burners passed)
def test_realtime_controller_killed_plant_zeroes_the_torques_and_says_so(tmp_path):
    """plant.on_timeout = zero: the torques go to zero, the plant says so, a new controller resumes."""
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        rt = ["-p", "plant.mode:=realtime"]
        zero = ["-p", "plant.command_timeout:=0.2", "-p", "plant.on_timeout:=zero"]
        procs = start_graph(g, plant=rt + zero, controller=rt)
        pr.wait_running()
        wait_for(lambda: "joint_states received" in procs["controller"].log(), 20, what="the closed loop")
        wait_for(lambda: pr.goal_pub.get_subscription_count() >= 1, 30, what="the shaper on the goal topic")
        stamp = pr.send_goal(0.7, 1.15)
        pr.answer(stamp, "started")
        wait_for(lambda: np.abs(pr.states[-1][1].effort).max() > 0, 30, what="the loop closed (torques)")
        pr.wait_step(last_step(pr.states) + 100)
        procs["controller"].popen.kill()
        procs["controller"].wait(5)
        wait_for(lambda: "safe stop (zero)" in procs["plant"].log(), 10, what="the safe-stop log line")
        k = last_step(pr.states)
        pr.wait_step(k + 50)
        assert np.all(np.array(pr.states[-1][1].effort) == 0.0)
        g.start("controller", *rt, name="controller2")
        wait_for(lambda: "effort_command received" in procs["plant"].log(), 30, what="commands again")
        assert procs["plant"].alive() and procs["shaper"].alive()


BAD_FILES = [
    ("robot.L1", {"robot": {"L1": -0.5}}, "outside"),
    ("robot.L2", {"robot": {"L2": "long"}}, "expecting type"),
    ("control.kp", {"control": {"kp": [50.0]}}, "two"),
    ("limits.min_parallel_sin", {"limits": {"min_parallel_sin": 1.5}}, "outside"),
    ("robot.home", {"robot": {"home": [5.0, 5.0]}}, "not reachable"),
]


def _params(tmp_path, name, sections):
    doc = yaml.safe_load(PRESET.read_text())
    body = doc["/**"]["ros__parameters"]
    for sec, vals in sections.items():
        body.setdefault(sec, {}).update(vals)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize("param, sections, words", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_params_file_every_node_exits_nonzero_naming_the_parameter(tmp_path, param, sections, words):
    g = Graph(tmp_path)
    try:
        procs = start_graph(g, params=_params(tmp_path, param, sections))
        codes = {n: p.wait(30) for n, p in procs.items()}
        for name, p in procs.items():
            assert codes[name] == 2, f"{name} exit status {codes[name]}\n{p.log()}"
            lines = [ln for ln in p.log().splitlines() if param in ln]
            assert len(lines) == 1 and "bad parameter" in lines[0] and words in lines[0], p.log()
            assert "Traceback" not in p.log()
    finally:
        g.stop_all()


NODE_BAD = [("plant", "plant.mode", "sideways"), ("plant", "plant.dt", "-1.0"),
            ("plant", "plant.initial_position", "[0.6,2.5]"), ("controller", "controller.timeout", "0.0"),
            ("shaper", "shaper.family", "zzz"), ("shaper", "shaper.profile", "ramp:0"),
            ("shaper", "graph.control_rate", "0.0")]


@pytest.mark.parametrize("node, param, value", NODE_BAD, ids=[b[1] for b in NODE_BAD])
def test_bad_node_parameter_exits_nonzero_naming_it(tmp_path, node, param, value):
    g = Graph(tmp_path)
    try:
        p = g.start(node, "-p", f"{param}:={value}")
        assert p.wait(30) == 2, p.log()
        assert any(param in ln and "bad parameter" in ln for ln in p.log().splitlines()), p.log()
    finally:
        g.stop_all()


def test_plant_that_diverges_stops_itself_with_the_reason(tmp_path):
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        plant = g.start("plant")
        status = pr.record(tp.PLANT_STATUS, DiagnosticStatus, tp.LATCHED_QOS)
        eff = pr.publisher(tp.EFFORT_COMMAND, JointState, tp.STREAM_QOS)
        pr.wait_matched(eff)
        wait_for(lambda: pr.states, 30, what="state 0")
        for _ in range(50):                                        # a huge torque, step after step
            k = last_step(pr.states)
            eff.publish(cv.effort_msg(cv.step_stamp(k, H), (1e9, -1e9)))
            if "plant stopped" in plant.log():
                break
            wait_for(lambda: last_step(pr.states) > k or "plant stopped" in plant.log(), 10, what="a step")
        wait_for(lambda: any(m.level == cv.ERROR for _, m in status), 10, what="an ERROR plant/status")
        err = next(m for _, m in status if m.level == cv.ERROR)
        assert "stopped" in err.message and ("diverged" in err.message or "loop closure" in err.message)
        assert plant.alive()
        assert plant.stop(signal.SIGINT) == 0


# slow (make test-all): realtime runs of 15 s each. Under two CPU burners 2 of 24 runs timed out
# waiting for the answer to the goal after the outage although the shaper had answered it: the
# probe had stopped recording anything (its last state thousands of steps old); the timeout
# message now says when the probe last spun. The first-goal timeouts (not_ready) are fixed.
@pytest.mark.slow
@pytest.mark.parametrize("at_s", [0.2, 0.4, 0.8])
def test_realtime_controller_outage_mid_move_safe_stop_then_the_next_goal_ends_on_it(tmp_path, at_s):
    """Realtime, the controller stopped (SIGSTOP) for 3 s during a move: the plant brakes the
    joints (plant/status WARN, safe stop) instead of letting the mechanism coast; after SIGCONT
    the next goal either ends with E on it (done) or, if the robot left its assembly mode, the
    fault is on the statuses and the goal is refused."""
    import signal
    import time

    from diagnostic_msgs.msg import DiagnosticStatus

    from pkm_plant.kinematics import end_effector
    robot = load_preset("paper")
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        plant_status = pr.record(tp.PLANT_STATUS, DiagnosticStatus, tp.LATCHED_QOS)
        rt = ["-p", "plant.mode:=realtime"]
        procs = start_graph(g, plant=rt, controller=rt, shaper=rt)
        pr.wait_running()
        wait_for(lambda: "joint_states received" in procs["controller"].log(), 30, what="the closed loop")
        wait_for(lambda: pr.goal_pub.get_subscription_count() >= 1, 30, what="the shaper on the goal topic")
        pr.answer(pr.send_goal(0.7, 1.15), "started")
        wait_for(lambda: np.abs(pr.states[-1][1].effort).max() > 0, 30, what="the loop closed (torques)")
        time.sleep(at_s)
        procs["controller"].send(signal.SIGSTOP)
        try:
            wait_for(lambda: any(cv.status_values(m).get("safe_stop") == "brake"
                                 for _, m in list(plant_status)), 10, what="the safe stop on plant/status")
            braking = [m for _, m in list(plant_status) if cv.status_values(m).get("safe_stop") == "brake"]
            time.sleep(2.5)
        finally:
            procs["controller"].send(signal.SIGCONT)
        # at least WARN while braking (ERROR when a stall of the loaded machine is reported with it)
        assert all(int.from_bytes(m.level, "little") >= 1 for m in braking), [m.level for m in braking]
        time.sleep(1.0)
        stamp = pr.send_goal(0.6, 1.15)
        a = pr.reply(stamp)
        if a["state"] == "accepted":
            end = wait_for(lambda: next((x for x in answers(pr.status) if x.get("goal_stamp_ns") == stamp
                                         and x.get("state") in ("done", "failed")), None), 30,
                           what="done or failed")
            x_last = np.array(list(pr.states)[-1][1].position)
            if end["state"] == "done":
                assert np.linalg.norm(end_effector(robot, x_last) - (0.6, 1.15)) < 5e-3
            else:
                assert end["reason"] in ("mode", "not_settled")
        else:
            # the robot coasted into other modes (a fault), or the model predicts the move from the
            # state it is in (still swinging there) would end in them
            assert a["reason"] in ("assembly_mode", "working_mode", "mode_change"), a
        assert all(p.alive() for p in procs.values())
