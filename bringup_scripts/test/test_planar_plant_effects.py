"""A planar robot the model does not know, offline: the joint sensors (pkm_plant.sensor on every
joint) read by the sampled PD law and the shaper, and a plant of its own description
(``pkm simulate --plant-params``), into the run, the recording and the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from bringup_scripts.cli import main
from bringup_scripts.simulation.planar_runner import PlanarScenario, run_planar, simulate_planar_move
from pkm_msgs_py.robot import load_preset, preset_path
from pkm_plant.integrators import IntegratorSettings
from pkm_plant.planar_model import PlanarModel
from pkm_plant.sensor import SensorModel, SensorSettings

SC = PlanarScenario(start=(0.0, 0.0, 0.0), goal=(0.04, 0.02, math.radians(6.0)), duration=0.4,
                    control_rate=1000.0, integrator=IntegratorSettings("ode3", 2e-4))


@pytest.fixture(scope="module")
def prr():
    return PlanarModel(load_preset("3prr"))


def test_readings_equal_to_the_state_give_the_plain_sampled_run(prr):
    """Noise of 1e-300 (enabled, but below every joint's ulp): the readings are the state, so the
    held PD of the readings is the sampled PD of the plant's loop, to the last bit."""
    plain = run_planar(prr, SC)
    read = run_planar(prr, SC, sensor=SensorSettings(position_noise_std=1e-300, seed=1))
    assert plain.measured_t is None and read.measured_w.shape == (401, 9)   # 1 kHz and the end
    np.testing.assert_array_equal(read.x, plain.x)
    np.testing.assert_array_equal(read.efforts, plain.efforts)


def test_the_pd_law_reads_the_sensors_call_for_call(prr):
    """Per joint settings (the sliders in m, the revolutes in rad): the run's readings are the
    SensorModel's of the true joints at the control instants, and each period's held effort is
    the PD law of those readings."""
    desc = prr.desc
    res = [1e-6 if j == "P" else 2 * np.pi / 2**18 for c in desc.chains for j in c.joints]
    settings = SensorSettings(position_noise_std=2e-5, encoder_resolution=res, seed=4)
    r = run_planar(prr, SC, sensor=settings)
    k = np.searchsorted(r.t, r.measured_t)
    assert np.array_equal(r.t[k], r.measured_t)
    meter = SensorModel(settings, n_joints=9)
    w_true = prr.joint_values(r.q)
    again = [meter.measure(t, w_true[i], prr.T @ r.qd[i]) for t, i in zip(r.measured_t, k)]
    np.testing.assert_array_equal(np.array([a for a, _ in again]), r.measured_w)
    np.testing.assert_array_equal(np.array([b for _, b in again]), r.measured_wd)
    err = r.measured_w - w_true[k]
    assert 0.5 * 2e-5 < err.std() and np.abs(err).max() < 6 * 2e-5 + max(res)
    # period j from t_j: the PD of t_j's readings about its reference, held; a row at t_j+1 carries
    # the period's reference and effort (the sampled runs' rows, the plain path's too)
    w_a, wd_a = np.array([a for a, _ in again])[:, prr.act], np.array([b for _, b in again])[:, prr.act]
    nxt = k[1:]
    tau = np.clip(prr.kp * (r.ref[nxt] - w_a[:-1]) + prr.kd * (r.ref_dot[nxt] - wd_a[:-1]), -prr.tau_max,
                  prr.tau_max)
    np.testing.assert_allclose(r.efforts[nxt], tau, rtol=0, atol=1e-12)
    assert not np.allclose(r.efforts, run_planar(prr, SC).efforts, atol=1e-6)


def test_a_continuous_pd_with_sensors_and_a_plant_of_other_joints_are_refused(prr):
    from bringup_scripts.simulation.runner import RunnerError

    with pytest.raises(RunnerError, match="continuous PD reads the true state"):
        run_planar(prr, PlanarScenario(start=SC.start, goal=SC.goal, duration=0.1),
                   sensor=SensorSettings(position_noise_std=1e-5))
    with pytest.raises(ValueError, match="the plant's robot 3rrr has the joints"):
        simulate_planar_move(prr, SC, None, plant=PlanarModel(load_preset("3rrr")))


def _true_file(tmp_path):
    """The 3-RRR with its masses and platform 15 % heavier, and joint sensors."""
    doc = yaml.safe_load(preset_path("3rrr").read_text())
    p = doc["/**"]["ros__parameters"]
    for c in p["robot"]["chains"]:
        p["robot"][c]["masses"] = [1.15 * m for m in p["robot"][c]["masses"]]
    p["robot"]["platform"]["mass"] *= 1.15
    p["sensor"] = {"position_noise_std": 2.0e-5, "encoder_resolution": 2.4e-5, "seed": 3}
    f = tmp_path / "true.yaml"
    f.write_text(yaml.safe_dump(doc))
    return f


def test_simulate_plant_params_and_sensors_into_the_recording(tmp_path, capsys):
    from bringup_scripts.recording import BagReader
    from bringup_scripts.recording.metadata import custom_of
    from bringup_scripts.recording.metadata import planar_robot_of_custom
    from pkm_msgs_py.robot import load_params_file

    true = _true_file(tmp_path)
    bag = tmp_path / "run"
    args = ["simulate", "--preset", "3rrr", "--plant-params", str(true), "--start=0,0,0",
            "--goal=0.04,0.02,6", "--duration", "0.3", "--control-rate", "1000", "--integrator", "ode3",
            "--dt", "2e-4", "--json", "--record", str(bag)]
    assert main(args) in (0, 1)
    doc = json.loads(capsys.readouterr().out)
    assert doc["plant"] == "true" and doc["sensor"]["sensor.encoder_resolution"] == 2.4e-5
    custom = custom_of(BagReader(bag).metadata)
    assert planar_robot_of_custom(custom["robot"]) == load_params_file(true)       # the plant's robot
    assert planar_robot_of_custom(custom["model"]) == load_preset("3rrr")          # the shaper's
    assert custom["sensor"]["sensor.seed"] == 3
    pos = np.array([m.position for _, _, _, m in BagReader(bag).messages(["/pkm/joint_states"])])
    assert np.all(np.abs(np.round(pos / 2.4e-5) * 2.4e-5 - pos) < 1e-12)   # every joint on the encoder grid
    # the plant is not the model: the same command ends elsewhere than with the model as the plant
    model_run = simulate_planar_move(PlanarModel(load_preset("3rrr")), PlanarScenario(
        start=(0.0, 0.0, 0.0), goal=(0.04, 0.02, math.radians(6.0)), duration=0.3, control_rate=1000.0,
        integrator=IntegratorSettings("ode3", 2e-4)))
    assert np.abs(np.array(doc["final"]["q"]) - model_run.main.q[-1]).max() > 1e-4


def test_simulate_refuses_sensors_without_a_control_rate(tmp_path, capsys):
    true = _true_file(tmp_path)
    move = ["simulate", "--params", str(true), "--start=0,0,0", "--goal=0.04,0.02,6", "--duration", "0.1"]
    assert main(move) == 2
    err = capsys.readouterr().err
    assert "add --control-rate HZ" in err and len(err.strip().splitlines()) == 1
    doc = yaml.safe_load(true.read_text())
    doc["/**"]["ros__parameters"]["sensor"]["position_noise_std"] = [1e-5] * 4
    true.write_text(yaml.safe_dump(doc))
    assert main([*move, "--control-rate", "1000"]) == 2
    err = capsys.readouterr().err
    assert "sensor.position_noise_std = [1e-05, 1e-05, 1e-05, 1e-05]: expected 9 values" in err


def test_a_plant_file_of_the_other_kind_is_one_line(capsys):
    three, paper = str(preset_path("3rrr")), str(preset_path("paper"))
    assert main(["simulate", "--start=0.6,1.15", "--goal=0.7,1.15", "--plant-params", three,
                 "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "a planar robot's file (robot.kind: planar); the model paper is the five-bar" in err
    assert main(["simulate", "--preset", "3rrr", "--start=0,0,0", "--goal=0.01,0,1", "--plant-params", paper,
                 "--duration", "0.1"]) == 2
    assert "a five-bar's file; the model 3rrr is a planar robot" in capsys.readouterr().err
