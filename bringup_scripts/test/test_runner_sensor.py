"""The offline runner with the robot's joint sensors: the sampled controller reads the
measured state, and the measurement is the plant core's SensorModel, call for call."""

import numpy as np
import pytest

from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.simulation.runner import RunnerError, Scenario, run
from pkm_msgs_py.robot import load_preset
from pkm_plant.sensor import SensorModel, SensorSettings
from pkm_shaper.planning import ShaperConfig

ROBOT = load_preset("paper")
B = ((0.6, 1.15), (0.7, 1.15))
NOISY = SensorSettings(position_noise_std=2e-5, encoder_resolution=2 * np.pi / 2**18, seed=9)


def test_sensor_without_effects_changes_nothing():
    sc = Scenario(*B, duration=0.5, control_rate=1000.0)
    a, b = run(ROBOT, sc), run(ROBOT, sc, sensor=SensorSettings())
    assert np.array_equal(a.q, b.q) and np.array_equal(a.tau, b.tau)
    assert a.measured_x is None
    np.testing.assert_array_equal(b.measured_x, np.column_stack([b.q, b.qd])[:-1])   # truth at each t_k


def test_sampled_controller_reads_what_the_sensor_model_reports():
    sc = Scenario(*B, duration=1.0, control_rate=1000.0)
    r = run(ROBOT, sc, sensor=NOISY)
    n = len(r.measured_t)
    assert n == 1000
    np.testing.assert_allclose(r.measured_t, r.t[:n], rtol=0, atol=1e-15)   # trace row k is t_k here
    # a node-free use of the same class on the run's true states at t_k gives the same readings
    m = SensorModel(NOISY)
    truth = np.column_stack([r.q, r.qd])
    again = np.array([m.measure_state(tk, truth[k]) for k, tk in enumerate(r.measured_t)])
    np.testing.assert_array_equal(again, r.measured_x)
    # the torque is the PD law of the reading, not of the state
    th, thd = r.measured_x[:, [0, 2]], r.measured_x[:, [4, 6]]
    kp, kd = np.array(ROBOT.kp), np.array(ROBOT.kd)
    want = kp * (r.ref[:n] - th) + kd * (r.ref_dot[:n] - thd)
    np.testing.assert_allclose(r.measured_tau, want, rtol=0, atol=1e-12)
    truth = kp * (r.ref[:n] - r.q[:n][:, [0, 2]]) + kd * (r.ref_dot[:n] - r.qd[:n][:, [0, 2]])
    assert np.abs(r.measured_tau - truth).max() > 1e-3           # the sensor made a difference
    err = r.measured_x[:, :4] - r.q[:n]
    assert np.abs(err).max() < 6 * NOISY.position_noise_std + NOISY.encoder_resolution
    assert err.std() > 0.5 * NOISY.position_noise_std


def test_shaped_move_with_friction_and_sensors_still_ends_near_rest():
    """Friction on the true robot and its encoders: the graph's default design, offline, from
    readings; the model knows neither (PRE 0.11 %)."""
    true = ROBOT.replace(friction_viscous=(0.02, 0.01, 0.02, 0.01), friction_coulomb=(0.01,) * 4)
    sc = Scenario(*B, duration=2.0, control_rate=1000.0)
    out = simulate_move(ROBOT, sc, ShaperConfig("zv", "all", "refined"), plant_robot=true, plant_sensor=NOISY)
    assert out.shaped.measured_x is not None and out.unshaped.measured_x is not None
    assert out.result["metrics"]["pre_pct"] < 1.0


def test_continuous_pd_with_sensor_effects_is_refused():
    with pytest.raises(RunnerError, match="give a control rate"):
        run(ROBOT, Scenario(*B, duration=0.1), sensor=NOISY)


def test_offline_recording_carries_the_readings(tmp_path):
    """pkm simulate --record with the plant's sensors: joint_states are what the encoders read."""
    from bringup_scripts.simulation.offline_recording import record_run
    from bringup_scripts.recording.reader import BagReader
    sc = Scenario(*B, duration=0.2, control_rate=1000.0)
    out = simulate_move(ROBOT, sc, None, plant_sensor=NOISY)
    record_run(out, tmp_path / "bag", markers_rate=None)
    msgs = [m.message for m in BagReader(tmp_path / "bag").messages("/pkm/joint_states")]
    x = np.array([list(m.position) + list(m.velocity) for m in msgs])
    r = out.main
    k = len(r.measured_t)
    assert x.shape == (k + 1, 8)
    np.testing.assert_array_equal(x[:k], r.measured_x)
    assert np.abs(x[:k, :4] - r.q[:k]).max() > 0


def test_simulate_reads_the_plants_friction_and_sensors_and_names_bad_ones(tmp_path, capsys):
    """pkm simulate --plant-params: friction and sensor.* are the plant's; sensor effects need
    a control rate; a bad sensor value is one line naming it, exit 2."""
    import json

    import yaml

    from bringup_scripts.cli import main
    from bringup_scripts.graph.scenario import params_file_of
    true = ROBOT.replace(friction_viscous=(0.02, 0.01, 0.02, 0.01))
    f = params_file_of(true, tmp_path)
    doc = yaml.safe_load(f.read_text())
    doc["/**"]["ros__parameters"]["sensor"] = {"position_noise_std": 2e-5, "encoder_resolution": 2.4e-5}
    f.write_text(yaml.safe_dump(doc))
    base = ["simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15", "--duration", "1", "--json"]
    assert main(base + ["--control-rate", "1000"]) == 0
    ideal = json.loads(capsys.readouterr().out)
    assert main(base + ["--control-rate", "1000", "--plant-params", str(f)]) == 0
    rough = json.loads(capsys.readouterr().out)
    assert rough["final"]["q"] != ideal["final"]["q"]
    assert main(base + ["--plant-params", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--control-rate" in err[0] and str(f) in err[0]
    doc["/**"]["ros__parameters"]["sensor"]["encoder_resolution"] = -1.0
    f.write_text(yaml.safe_dump(doc))
    assert main(base + ["--control-rate", "1000", "--plant-params", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sensor.encoder_resolution = -1.0" in err[0]
