"""Planar robots in the node graph: lockstep graphs of a 3-RRR and a 3-PRR equal the offline
runner (PD sampled at the control rate) to 1e-9 (rad, m). One graph per robot (module-scoped).

* 3-RRR: plant, controller and shaper (its defaults: ZV on all modes, refined design); a
  goal_pose (x, y and 8.6 deg) and the recorded joint_states equal simulate_planar_move's
  shaped run with the goal applied at the step the shaper reports (t_start). The graph also
  runs a controller with the five-bar's description, which refuses the 3-RRR's joint_states
  with one line and never answers.
* 3-PRR: plant and controller only; the test's probe is the reference source (the shaper's
  place): it answers each joint_states of step k with the reference stamped k, the actuated
  joints' values at the start up to step K0 and at the goal's inverse kinematics from then
  on, run_planar's unshaped step at t = K0 h.
"""

import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from pkm_msgs_py.robot import load_preset, preset_path

sys.path.insert(0, str(Path(__file__).parent))
from rosutil import H, PRESET, Graph, Probe, step, wait_for  # noqa: E402

pytestmark = pytest.mark.ros
TOL = 1e-9
K0 = 40                      # the reference steps to the goal at t = K0 h


class ReferenceProbe(Probe):
    """Records joint_states and answers each one with the reference of its step."""

    def __init__(self, graph, robot, start, goal):
        super().__init__(graph.domain, graph.ns)
        from sensor_msgs.msg import JointState

        from pkm_msgs_py import convert as cv
        from pkm_msgs_py import topics as tp
        from pkm_plant.planar_model import PlanarModel
        m = PlanarModel(robot)
        q0 = m.ik(start)
        self.r0, self.r1 = m.actuated(q0), m.actuated(m.ik(goal, near=q0))
        self.layout = cv.layout_of(robot)
        self.states: dict[int, np.ndarray] = {}
        self.efforts: dict[int, np.ndarray] = {}
        self.cv, self.lock_ = cv, threading.Lock()
        self.pub = self.publisher(tp.REFERENCE, JointState, tp.STREAM_QOS)
        self.node.create_subscription(JointState, self.name(tp.JOINT_STATES), self.on_state, tp.STREAM_QOS)
        self.node.create_subscription(JointState, self.name(tp.EFFORT_COMMAND), self.on_effort, tp.STREAM_QOS)

    def on_state(self, msg):
        k = step(msg)
        with self.lock_:
            self.states[k] = np.array(list(msg.position) + list(msg.velocity) + list(msg.effort))
        r = self.r1 if k >= K0 else self.r0
        msg = self.cv.reference_msg(self.cv.step_stamp(k, H), r, np.zeros(len(r)), layout=self.layout)
        self.pub.publish(msg)

    def on_effort(self, msg):
        with self.lock_:
            self.efforts[step(msg)] = np.array(msg.effort)


def _goal_pose(x, y, phi, stamp_ns):
    from geometry_msgs.msg import PoseStamped

    from pkm_msgs_py import convert as cv
    msg = PoseStamped(header=cv.header(cv.ns_stamp(stamp_ns), "world"))
    msg.pose.position.x, msg.pose.position.y = float(x), float(y)
    msg.pose.orientation.z, msg.pose.orientation.w = np.sin(phi / 2), np.cos(phi / 2)
    return msg


@pytest.fixture(scope="module")
def rrr(tmp_path_factory):
    """The 3-RRR graph with its shaper: one goal_pose, RECORD_S s of joint_states after its start."""
    import time

    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState

    from pkm_msgs_py import topics as tp
    from rosutil import GraphProbe, start_graph
    robot = load_preset("3rrr")
    params = preset_path("3rrr")
    goal = (0.04, -0.03, 0.15)
    with Graph(tmp_path_factory.mktemp("3rrr")) as g, GraphProbe(g) as pr:
        start_graph(g, params=params)
        g.start("controller", "-r", "__node:=controller_five_bar", params=PRESET,
                name="controller_five_bar")
        pr.wait_running()
        effort = pr.record(tp.EFFORT_COMMAND, JointState, tp.STREAM_QOS)
        pub = pr.publisher(tp.GOAL_POSE, PoseStamped, tp.GOAL_QOS)
        pr.wait_matched(pub)
        stamp = time.time_ns()
        pub.publish(_goal_pose(*goal, stamp))
        started = pr.answer(stamp, "started", timeout=60)
        k_end = int(started["step"]) + RRR_STEPS
        pr.wait_step(k_end)
        states = {step(m): np.array(list(m.position) + list(m.velocity) + list(m.effort))
                  for _, m in list(pr.states)}
        efforts = {step(m): np.array(m.effort) for _, m in list(effort)}
        alive = {p.name: p.alive() for p in g.procs}
        logs = {p.name: p.log() for p in g.procs}
    assert all(alive.values()), (alive, logs)
    return {"robot": robot, "states": states, "efforts": efforts, "logs": logs, "steps": k_end,
            "start": tuple(robot.home), "goal": goal, "t_start": started["t_start"],
            "k0": int(started["step"])}


RRR_STEPS = 900          # steps recorded after the goal's start (0.9 s: the shaped move and its end)


def _run(tmp_path_factory, preset, start, goal, steps):
    robot = load_preset(preset)
    tmp = tmp_path_factory.mktemp(preset)
    params = preset_path(preset)
    pose = ",".join(str(v) for v in start)
    with Graph(tmp) as g, ReferenceProbe(g, robot, start, goal) as pr:
        g.start("plant", "-p", f"plant.initial_position:=[{pose}]", params=params)
        g.start("controller", params=params)
        wait_for(lambda: max(pr.states, default=-1) >= steps, 180.0,
                 what=f"step {steps} of the {preset} graph")
        with pr.lock_:
            states, efforts = dict(pr.states), dict(pr.efforts)
        alive = {p.name: p.alive() for p in g.procs}
        logs = {p.name: p.log() for p in g.procs}
    assert all(alive.values()), (alive, logs)
    return {"robot": robot, "states": states, "efforts": efforts, "logs": logs, "steps": steps,
            "start": start, "goal": goal}


@pytest.fixture(scope="module")
def prr(tmp_path_factory):
    return _run(tmp_path_factory, "3prr", (0.0, 0.0, 0.0), (0.03, 0.02, -0.1), 400)


def _compare(run, shaped=False):
    from bringup_scripts.simulation.planar_runner import PlanarScenario, run_planar, simulate_planar_move
    from pkm_plant.planar_model import PlanarModel
    from pkm_plant.planar_plant import joint_state
    from pkm_shaper.planning import ShaperConfig
    robot, n = run["robot"], run["steps"]
    m = PlanarModel(robot)
    if shaped:
        sc = PlanarScenario(run["start"], run["goal"], duration=n * H, control_rate=1000.0,
                            goal_time=run["t_start"])
        off = simulate_planar_move(robot, sc, ShaperConfig("zv", "all", "refined")).shaped
    else:
        sc = PlanarScenario(run["start"], run["goal"], duration=n * H, control_rate=1000.0, goal_time=K0 * H)
        off = run_planar(robot, sc)
    k_first = run.get("k0", 0)
    ks = np.array(sorted(k for k in run["states"] if k_first <= k <= n))
    assert len(ks) >= 0.99 * (n + 1 - k_first), f"only {len(ks)} of {n + 1 - k_first} states recorded"
    np.testing.assert_allclose(off.t[ks], ks * H, atol=1e-12)
    w_off = np.array([joint_state(m, off.x[k]) for k in ks])
    w_graph = np.array([run["states"][k] for k in ks])
    nj = len(robot.joint_names)
    err = np.abs(w_graph[:, :nj] - w_off[:, :nj]).max()
    assert err <= TOL, f"graph vs offline: max |dw| = {err:.3e} (rad, m)"
    assert np.abs(w_off[-1, :nj] - w_off[0, :nj]).max() > 0.01, "the move did not happen"
    # the efforts in force at step k (the controller's answer to k - 1) in the actuated slots
    act = [robot.joint_names.index(a) for a in robot.actuated_names]
    pairs = [(run["states"][k][2 * nj:], run["efforts"][k - 1]) for k in ks[1:] if k - 1 in run["efforts"]]
    assert len(pairs) >= 0.9 * (n - k_first)
    for in_state, answer in pairs:
        np.testing.assert_array_equal(in_state[act], answer)
        assert not np.delete(in_state, act).any()
    assert max(np.abs(a).max() for _, a in pairs) > 0
    print(f"{robot.name}: lockstep graph vs run_planar max |dw| = {err:.2e} over {len(ks)} steps")
    return err


def test_3rrr_goal_pose_through_the_lockstep_graph_equals_the_offline_shaped_move(rrr):
    _compare(rrr, shaped=True)
    assert "the 3rrr platform at rest" in rrr["logs"]["plant"]


def test_3prr_lockstep_graph_equals_the_offline_runner(prr):
    _compare(prr)


def test_a_controller_of_another_robot_refuses_with_one_line(rrr):
    log = rrr["logs"]["controller_five_bar"]
    line = ("joint_states: joint names ['c1_0R', 'c1_1R', 'c1_2R', 'c2_0R', 'c2_1R', 'c2_2R', 'c3_0R', "
            "'c3_1R', 'c3_2R'], the description (five_bar) has ['theta1', 'phi1', 'theta2', 'phi2']")
    assert line in log, log
    assert log.count("the description (five_bar) has") == 1           # logged once
    # it never answered: every effort_command is the 3-RRR controller's (three actuators)
    assert rrr["efforts"] and all(len(e) == 3 for e in rrr["efforts"].values())


def test_pkm_up_checks_a_planar_params_file_by_its_chain_keys(tmp_path):
    """`pkm up` reads the file as the nodes will: every chain's keys are parameters, a misspelt one
    is refused with its name."""
    from bringup_scripts.graph.bringup import read_params_file
    for preset in ("3rrr", "3prr", "3rpr"):
        assert read_params_file(preset_path(preset)).robot.kind == "planar"
    text = preset_path("3rrr").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("        working_mode: 1\n      c2:", "        working_mod: 1\n      c2:", 1))
    with pytest.raises(ValueError, match="robot.c1.working_mod"):
        read_params_file(bad)


@pytest.mark.slow   # realtime: wall-clock paced (~30 s); the lockstep graphs above are in make test
def test_3rrr_realtime_graph_moves_then_brakes_when_its_controller_is_gone(tmp_path):
    """A realtime 3-RRR graph (plant, controller, shaper): a goal_pose moves the platform, plant/status
    carries the singularity measures; the controller killed, the plant brakes (safe stop, WARN)."""
    import time

    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PoseStamped

    from pkm_msgs_py import convert as cv
    from pkm_msgs_py import topics as tp
    from rosutil import GraphProbe, last_step, start_graph
    rt = ["-p", "plant.mode:=realtime"]
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        status = pr.record(tp.PLANT_STATUS, DiagnosticStatus, tp.LATCHED_QOS)
        procs = start_graph(g, plant=rt, controller=rt, shaper=rt, params=preset_path("3rrr"))
        pr.wait_running()
        pub = pr.publisher(tp.GOAL_POSE, PoseStamped, tp.GOAL_QOS)
        pr.wait_matched(pub)
        stamp = time.time_ns()
        pub.publish(_goal_pose(0.03, 0.02, 0.1, stamp))
        pr.answer(stamp, "started", timeout=60)
        pr.wait_step(last_step(pr.states) + 1500)
        w = np.array(pr.states[-1][1].position)
        assert np.abs(w - np.array(pr.states[0][1].position)).max() > 0.01, "the platform did not move"
        procs["controller"].popen.kill()
        procs["controller"].wait(5)
        wait_for(lambda: "safe stop (brake)" in procs["plant"].log(), 10, what="the safe-stop log line")
        wait_for(lambda: any(cv.status_values(m).get("safe_stop") == "brake" for _, m in list(status)), 10,
                 what="plant/status with the safe stop")
        last = cv.status_values(status[-1][1])
        assert last["mode"] == "realtime" and 0 < last["singularity_measures"]["type2_ratio"] <= 1
        assert procs["plant"].alive() and procs["shaper"].alive()


@pytest.mark.slow   # the whole command line on a 3-PRR (~30 s); the graphs above are in make test
def test_pkm_up_preset_3prr_runs_the_graph_and_pkm_goal_moves_it(tmp_path):
    """`pkm up --preset 3prr --initial-position X,Y,PHI` (PHI in degrees) starts the three nodes on
    the preset, `pkm goal X Y --phi DEG --wait --json` moves the platform there, SIGINT stops all."""
    import json
    import signal
    import subprocess

    from rosutil import ROOT
    pkm = str(Path(sys.executable).parent / "pkm")
    g = Graph(tmp_path)
    up = g.spawn("pkm_up", [pkm, "up", "--preset", "3prr", "--namespace", g.ns, "--initial-position=0.01,0,2",
                            "--status-period", "2"])
    try:
        wait_for(lambda: "lockstep: peers found" in up.log(), 120, what="the 3-PRR graph")
        argv = [pkm, "goal", "0.02", "0.01", "--phi", "-3", "--wait", "--json", "--preset", "3prr",
                "--namespace", g.ns, "--timeout", "120"]
        res = subprocess.run(argv, env=g.env, capture_output=True, text=True, timeout=150, cwd=ROOT)
        assert res.returncode == 0, (res.stdout[-2000:], res.stderr[-2000:], up.log()[-3000:])
        doc = json.loads(res.stdout)
        assert doc["start"] == pytest.approx([0.01, 0.0, np.radians(2)], abs=1e-9)
        assert doc["task_space"]["ok"] and doc["offline"]["max_abs_dq_rad"] <= TOL, doc["offline"]
        assert "the 3prr platform at rest at (0.01, 0.0, 0.0349" in up.log()
    finally:
        rc = up.stop(signal.SIGINT, timeout=15)
    assert rc == 0 and "stopped: plant 0, controller 0, shaper 0" in up.log(), up.log()[-3000:]
