"""The plant node's loop without ROS (pkm_plant.plant_loop): settings, lockstep pairing, the
realtime tick with its safe stop, a plant fault, the mode check and the status figures."""

import numpy as np
import pytest

from pkm_msgs_py.errors import ParameterError
from pkm_msgs_py.robot import load_preset
from pkm_plant.health import ERROR, INFO, OK, WARN
from pkm_plant.kinematics import forward_kinematics
from pkm_plant.plant import PlantFault
from pkm_plant.plant_loop import PlantConfig, PlantLoop

ROBOT = load_preset("paper")


def values(**changes):
    v = {"graph.control_rate": 1000.0, "plant.mode": "lockstep", "plant.initial_position": list(ROBOT.home),
         "plant.integrator": "ode3", "plant.dt": 1e-4, "plant.lockstep_timeout": 1.0,
         "plant.command_timeout": 0.1, "plant.on_timeout": "brake", "plant.brake_damping": 2.0,
         "plant.recorder_timeout": 5.0, "plant.publish_every": 10, "plant.realtime_priority": 0,
         "plant.markers_rate": 30.0}
    v.update({k.replace("__", "."): x for k, x in changes.items()})
    return v


def loop(**changes) -> PlantLoop:
    return PlantLoop(ROBOT, PlantConfig.from_values(ROBOT, values(**changes)))


def test_bad_settings_name_the_parameter_and_the_value():
    with pytest.raises(ParameterError, match=r"plant.integrator/plant.dt: .*bogus"):
        PlantConfig.from_values(ROBOT, values(plant__integrator="bogus"))
    with pytest.raises(ParameterError, match=r"plant.initial_position = \[5.0, 5.0\]"):
        PlantConfig.from_values(ROBOT, values(plant__initial_position=[5.0, 5.0]))
    cfg = PlantConfig.from_values(ROBOT, values(plant__markers_rate=0.0))
    assert cfg.markers_every == 0 and PlantConfig.from_values(ROBOT, values()).markers_every == 33
    assert cfg.describe(ROBOT) == f"lockstep at 1000 Hz, E at rest at {tuple(ROBOT.home)}, ode3 dt=0.0001 s"


def test_lockstep_applies_the_answer_to_the_outstanding_state_only():
    lp = loop()
    lp.command(0, (0.1, -0.1), 0.0)                     # before step 0 went out: not an answer
    assert lp.take(0.0) is None
    lp.sent(0.0)
    lp.command(1, (0.1, -0.1), 0.0)                     # early: not the outstanding state
    assert lp.take(0.0) is None
    lp.command(0, (0.1, -0.1), 0.0)
    tau = lp.take(0.0)
    assert tau == (0.1, -0.1) and lp.take(0.0) is None  # handed out once
    x0 = lp.plant.x.copy()
    assert lp.step(tau) and lp.k == 1 and lp.plant.t == pytest.approx(1e-3)
    assert np.array_equal(lp.tau, [0.1, -0.1])
    assert lp.plant.x[4] > x0[4] and lp.plant.x[6] < x0[6]      # the torques' signs move the joints
    assert lp.drain() == ([], [], False)


def test_realtime_tick_brakes_after_the_command_timeout_and_says_so():
    lp = loop(plant__mode="realtime")
    assert lp.tick(0.0) and lp.k == 0                   # the first tick: step 0 goes out
    lp.command(0, (0.5, 0.5), 0.0)
    assert lp.take(0.0) is None                         # realtime: no lockstep hand-out
    now = 0.0
    for _ in range(50):                                 # 50 ms under the command
        now += 1e-3
        assert lp.tick(now)
    assert lp.k == 50 and np.array_equal(lp.tau, [0.5, 0.5]) and lp.drain()[0] == []
    speed = lp.plant.x[[4, 6]].copy()
    assert np.all(speed > 0)
    for _ in range(60):                                 # past the 0.1 s command timeout
        now += 1e-3
        lp.tick(now)
    lines, _, status_due = lp.drain()
    assert status_due and lines[0][0] == WARN and "safe stop (brake)" in lines[0][1]
    w = lp.plant.x[[4, 6]]
    assert np.all(np.sign(lp.tau) == -np.sign(w)) and np.allclose(lp.tau, -2.0 * w, rtol=1e-9)
    level, text, st = lp.status(now)
    assert level == WARN and st["safe_stop"] == "brake" and st["step"] == lp.k == 110
    lp.command(lp.k, (0.0, 0.0), now)
    lp.tick(now + 1e-3)
    assert lp.drain()[0] == [(INFO, "effort_command received: applying it")]
    assert lp.status(now + 1e-3)[0] == OK


def test_a_late_tick_integrates_every_period_due_and_counts_the_skipped_states():
    lp = loop(plant__mode="realtime")
    lp.tick(0.0)
    lp.tick(0.005)                                      # 5 periods due in one tick
    assert lp.k == 5 and lp.skipped == 4 and lp.clock.missed == 4
    assert lp.status(0.005)[2]["states_skipped"] == 4


def test_a_plant_fault_halts_the_loop_with_an_error(monkeypatch):
    lp = loop()

    def diverge(*_):
        raise PlantFault("plant stopped at t = 0.000000 s: the state became non-finite (diverged)")
    monkeypatch.setattr(lp.plant, "advance", diverge)
    lp.sent(0.0)
    lp.command(0, (0.0, 0.0), 0.0)
    assert not lp.step(lp.take(0.0)) and lp.fault and lp.k == 0
    lines, _, due = lp.drain()
    assert due and lines == [(ERROR, lp.fault + " (step 0); the plant is halted")]
    lp.command(0, (0.0, 0.0), 0.0)
    assert lp.take(0.0) is None                         # halted for good
    level, text, st = lp.status(1.0)
    assert level == ERROR and text.startswith("stopped: plant stopped") and st["fault"] == lp.fault


def test_a_robot_at_rest_in_the_other_assembly_mode_is_an_error_line():
    lp = loop()
    q = lp.plant.x[:4]
    m = 1 if np.sin(q[1] - q[3]) >= 0 else -1
    lp.plant.x[:4] = forward_kinematics(ROBOT, q[0], q[2], -m)
    assert lp.step((0.0, 0.0))
    lines, _, due = lp.drain()
    assert due and lines[0][0] == ERROR and "assembly mode changed" in lines[0][1]
    assert lp.status(0.0)[0] == ERROR


def test_status_figures_count_steps_and_the_real_time_factor():
    lp = loop()
    lp.status(10.0)                                     # opens a window at step 0
    for _ in range(100):
        lp.step((0.0, 0.0))
    level, text, st = lp.status(10.2)                   # 0.1 s simulated in 0.2 s
    assert level == OK and text == "running" and st["step"] == 100
    assert st["rtf"] == pytest.approx(0.5) and st["sim_time_s"] == pytest.approx(0.1)
