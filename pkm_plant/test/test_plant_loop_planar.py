"""The plant node's loop for a planar robot (pkm_plant.plant_loop with PlanarNodeBody), ROS-free:
one control period with the efforts held is the offline runner's sampled step, the joint values
it reports, the safe stop, the mode watch and a bad initial pose."""

import numpy as np
import pytest

from pkm_msgs_py.control_law import saturated_pd
from pkm_msgs_py.errors import ParameterError
from pkm_msgs_py.robot import load_preset
from pkm_plant.health import WARN
from pkm_plant.planar_model import PlanarModel
from pkm_plant.planar_plant import joint_state, state_of_joints
from pkm_plant.plant_loop import PlantConfig, PlantLoop

pd = getattr(saturated_pd, "py_func", saturated_pd)


def values(robot, **changes):
    v = {"graph.control_rate": 1000.0, "plant.mode": "lockstep", "plant.initial_position": list(robot.home),
         "plant.integrator": "ode3", "plant.dt": 1e-4, "plant.lockstep_timeout": 1.0,
         "plant.command_timeout": 0.1, "plant.on_timeout": "brake", "plant.brake_damping": 2.0,
         "plant.recorder_timeout": 5.0, "plant.publish_every": 10, "plant.realtime_priority": 0,
         "plant.markers_rate": 30.0, "sensor.position_noise_std": 0.0, "sensor.encoder_resolution": 0.0,
         "sensor.seed": 0}
    v.update({k.replace("__", "."): x for k, x in changes.items()})
    return v


def efforts(robot, lay_idx, xw, r, rd):
    """The controller's law on joint_states' actuated joints (pkm_controller.pd does this)."""
    nj = len(xw) // 2
    return np.array([pd(robot.kp[a], robot.kd[a], robot.tau_max[a], r[a], rd[a], xw[j], xw[nj + j])[0]
                     for a, j in enumerate(lay_idx)])


@pytest.mark.parametrize("preset, start, goal", [("3rrr", (0.0, 0.0, 0.0), (0.03, -0.02, 0.12)),
                                                 ("3prr", (0.0, 0.0, 0.0), (0.02, 0.01, -0.05))])
def test_loop_with_the_pd_on_joint_states_is_the_runner_sampled(preset, start, goal):
    from bringup_scripts.simulation.planar_runner import PlanarScenario, run_planar
    robot = load_preset(preset)
    lp = PlantLoop(robot, PlantConfig.from_values(robot, values(robot, plant__initial_position=list(start))))
    m = PlanarModel(robot)
    q_goal = m.ik(goal, near=lp.plant.q)
    r, rd = m.actuated(q_goal), np.zeros(m.dof)
    idx = lp.layout.actuated_index
    n = 300
    got = [lp.reading()]
    for _ in range(n):
        assert lp.step(efforts(robot, idx, got[-1], r, rd))
        got.append(lp.reading())
    sc = PlanarScenario(start, goal, duration=n * 1e-3, control_rate=1000.0, goal_time=0.0)
    run = run_planar(robot, sc)
    w_run = np.array([joint_state(m, x) for x in run.x])
    err = np.abs(np.array(got) - w_run[:n + 1]).max()
    assert err <= 1e-12, err
    assert np.abs(w_run[-1, :9] - w_run[0, :9]).max() > 0.01        # it moved
    np.testing.assert_allclose(state_of_joints(m, got[-1]), run.x[n], atol=1e-12)
    # efforts in the actuated slots of joint_states, the pose and the multipliers beside
    e = lp.joint_efforts()
    assert np.count_nonzero(e) == 3 and list(np.nonzero(e)[0]) == list(idx)
    np.testing.assert_allclose(lp.body.pose(), run.pose[n], atol=1e-12)
    assert lp.body.constraint_forces(lp.tau).shape == (4,)


def test_loop_with_joint_sensors_is_the_runner_with_the_same_sensors():
    """Noise and quantisation on joint_states (pkm_plant.sensor, every joint): the PD on the
    readings is run_planar's with the same sensor settings, state and readings."""
    from bringup_scripts.simulation.planar_runner import PlanarScenario, run_planar
    from pkm_plant.sensor import SensorSettings
    robot = load_preset("3rrr")
    start, goal, n = (0.0, 0.0, 0.0), (0.02, 0.01, 0.05), 200
    sens = {"sensor.position_noise_std": 2e-5, "sensor.encoder_resolution": 1e-5, "sensor.seed": 7}
    lp = PlantLoop(robot, PlantConfig.from_values(robot, dict(values(robot), **sens)))
    m = PlanarModel(robot)
    r = m.actuated(m.ik(goal, near=lp.plant.q))
    got = [lp.reading()]
    for _ in range(n):
        assert lp.step(efforts(robot, lp.layout.actuated_index, got[-1], r, np.zeros(3)))
        got.append(lp.reading())
    sc = PlanarScenario(start, goal, duration=n * 1e-3, control_rate=1000.0, goal_time=0.0)
    run = run_planar(robot, sc, sensor=SensorSettings(2e-5, 1e-5, 7))
    got = np.array(got)
    assert 1e-7 < np.abs(got[-1, :9] - joint_state(m, lp.plant.x)[:9]).max() < 1e-4   # read, not the state
    np.testing.assert_allclose(lp.plant.x, run.x[n], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[:, :9], run.measured_w[:n + 1], rtol=0, atol=1e-12)


def test_bad_initial_pose_names_the_parameter():
    robot = load_preset("3rrr")
    with pytest.raises(ParameterError, match=r"plant.initial_position = \[0.5, 0.5, 0.0\]: .*out of reach"):
        PlantConfig.from_values(robot, values(robot, plant__initial_position=[0.5, 0.5, 0.0]))
    cfg = PlantConfig.from_values(robot, values(robot, plant__initial_position=[0.01, 0.02]))
    assert cfg.x0.shape == (14,)      # x, y given: phi of home


def test_realtime_safe_stop_brakes_the_actuated_joints():
    robot = load_preset("3rrr")
    lp = PlantLoop(robot, PlantConfig.from_values(robot, values(robot, plant__mode="realtime")))
    assert lp.tick(0.0)
    lp.command(0, (0.05, 0.05, 0.05), 0.0)
    now = 0.0
    for _ in range(50):
        now += 1e-3
        assert lp.tick(now)
    np.testing.assert_array_equal(lp.tau, [0.05, 0.05, 0.05])
    for _ in range(60):
        now += 1e-3
        lp.tick(now)
    lines, _, due = lp.drain()
    assert due and lines[0][0] == WARN and "safe stop (brake)" in lines[0][1]
    xw = lp.reading()
    wd = xw[9:][list(lp.layout.actuated_index)]
    np.testing.assert_allclose(lp.tau, -2.0 * wd, rtol=1e-9)
    st = lp.status(now)[2]
    assert st["safe_stop"] == "brake"
    sm = st["singularity_measures"]
    assert 0.05 < sm["type2_ratio"] <= 1 and sm["type1_min"] > 0


def test_modes_are_watched_and_a_crossing_is_an_event():
    robot = load_preset("3rrr")
    lp = PlantLoop(robot, PlantConfig.from_values(robot, values(robot)))
    body = lp.body
    assert body.modes() == lp.health.modes_configured and len(body.modes()) == 4
    m = body.model
    flipped = m.ik(robot.home, working_mode=(-1, 1, 1))       # chain c1's elbow on the other side
    assert body.modes(flipped)[1] == -body.modes()[1]
    body.plant.x[:m.n] = flipped
    body.check(0.01)
    kinds = [e.kind for e in body.events]       # c1's distal link turned: its b_1 and det A change sign
    assert "type1_c1" in kinds and "type1_c2" not in kinds and "type1_c3" not in kinds
    assert lp.health.state(flipped, 0.01, np.zeros(m.n)) and "mode changed" in lp.health.mode_fault
