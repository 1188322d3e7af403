"""A lockstep graph whose plant has joint friction and joint sensors (its own params file) is
the offline runner with the same plant, to round-off, readings included.

The plant node publishes on joint_states what its encoders read (pkm_plant.sensor); the
controller and the shaper, on the frictionless preset, act on those readings. The offline
runner with the same plant robot and sensor settings must give the same readings at every
step (1e-9 rad; the noise sequence is the same because both sample t_k = k h in order).
"""

import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.simulation.runner import Scenario
from pkm_msgs_py.robot import load_preset
from pkm_plant.sensor import SensorSettings, load_sensor_settings
from pkm_shaper.planning import ShaperConfig

sys.path.insert(0, str(Path(__file__).parent))
from rosutil import H, one_move_with_plant_file  # noqa: E402

pytestmark = pytest.mark.ros
TOL_RAD = 1e-9


def test_plant_with_friction_and_sensors_is_the_offline_runner(tmp_path):
    from bringup_scripts.graph.scenario import params_file_of
    nominal = load_preset("paper")
    true = nominal.replace(friction_viscous=(0.02, 0.01, 0.03, 0.01),
                           friction_coulomb=(0.01, 0.005, 0.01, 0.005))
    sensor = SensorSettings(position_noise_std=2e-5, encoder_resolution=2 * np.pi / 2**18, seed=11)
    (tmp_path / "true").mkdir()
    plant_file = params_file_of(true, tmp_path / "true")
    doc = yaml.safe_load(plant_file.read_text())
    doc["/**"]["ros__parameters"]["sensor"] = {k.split(".", 1)[1]: v for k, v in sensor.to_flat().items()}
    plant_file.write_text(yaml.safe_dump(doc))
    assert load_sensor_settings(plant_file) == sensor
    start, goal = (0.6, 1.15), (0.7, 1.15)
    move = one_move_with_plant_file(tmp_path, plant_file, start, goal, 1000)
    started, k_end = move["started"], move["k_end"]
    states = {k: np.array(x) for k, x in move["states"].items()}
    sc = Scenario(start, goal, duration=(k_end + 1) * H, control_rate=1000.0, goal_time=started["t_start"])
    out = simulate_move(nominal, sc, ShaperConfig("zv", "all", "refined"), plant_robot=true,
                        plant_sensor=sensor)
    run = out.shaped
    ks = np.array(sorted(k for k in states if k <= k_end))
    assert len(ks) > 0.9 * (k_end + 1 - started["step"])
    graph = np.array([states[k] for k in ks])
    offline = run.measured_x[ks]
    err_q = np.abs(graph[:, :4] - offline[:, :4]).max()
    assert err_q <= TOL_RAD, f"graph vs offline readings: max |dq| = {err_q:.3e} rad"
    # velocities are differences of counts over h: round-off in q is amplified by 1/h at most
    assert np.abs(graph[:, 4:] - offline[:, 4:]).max() <= TOL_RAD / H
    res = sensor.encoder_resolution
    assert np.array_equal(np.round(graph[:, :4] / res) * res, graph[:, :4])     # encoder counts
    assert np.abs(graph[:, :4] - run.q[ks]).max() > res / 4                      # not the true state
    assert out.result["metrics"]["pre_pct"] < 1.0
