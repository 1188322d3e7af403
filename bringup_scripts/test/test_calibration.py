"""Calibration on robots the model does not know (seeded): masses and inertias off by up to
±25 %, payload 0.3-0.8 kg, viscous friction up to 0.05 N m s/rad and Coulomb friction up to
0.05 N m on every joint, position noise 2e-5 rad and encoder quantisation 2π/2^18 on what the
plant publishes. Identified from the offline runner's excitation run, the tuned model's poles
match the true robot's at 12 well-spread points (1 % in frequency, 10 % in damping ratio) and
the default design reaches PRE <= 1 % on A, B and C with the tuned model, where the nominal
model does not; `pkm calibrate --offline` writes a file `pkm up` and `pkm simulate` take."""

import json

import numpy as np
import pytest

from bringup_scripts.identification import identify as idn, regressor as reg
from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.simulation.trajectories import TRAJECTORIES
from bringup_scripts.identification.calibration import (excitation_plan, random_robot, run_offline,
                                                        spread_points, write_params_file)
from bringup_scripts.simulation.runner import Scenario
from pkm_msgs_py.robot import load_params_file, load_preset
from pkm_plant.sensor import SensorSettings
from pkm_shaper.modal import modes_at_point
from pkm_shaper.planning import ShaperConfig

PAPER = load_preset("paper")
RESOLUTION = 2 * np.pi / 2**18


def _sensor(seed):
    return SensorSettings(position_noise_std=2e-5, encoder_resolution=RESOLUTION, seed=seed)


def _identified(seed, moves=16, decay_s=2.5):
    true = random_robot(PAPER, seed)
    series = run_offline(excitation_plan(PAPER, moves=moves, decay_s=decay_s), true, sensor=_sensor(seed))
    return true, idn.identify([series], PAPER)


def _check_poles(true, tuned):
    worst_f = worst_z = 0.0
    nominal_f = 0.0
    for p in spread_points(PAPER, 12):
        _, mt = modes_at_point(true, p)
        _, mm = modes_at_point(tuned, p)
        _, mn = modes_at_point(PAPER, p)
        for a, b, c in zip(mt, mm, mn):
            worst_f = max(worst_f, abs(b.f_hz / a.f_hz - 1))
            worst_z = max(worst_z, abs(b.zeta / a.zeta - 1))
            nominal_f = max(nominal_f, abs(c.f_hz / a.f_hz - 1))
    assert worst_f < 0.01 and worst_z < 0.10, (worst_f, worst_z)
    return worst_f, worst_z, nominal_f


_BASELINES: dict = {}


def _pre(model, true, sensor):
    """PRE of the default design made on ``model``, run on the true robot (its sensors too)."""
    out = {}
    for name, (a, b) in TRAJECTORIES.items():
        sc = Scenario(a, b, 6.0, control_rate=1000.0)
        key = (id(true), name)
        res = simulate_move(model, sc, ShaperConfig("zv", "all", "refined"), plant_robot=true,
                            plant_sensor=sensor, unshaped=_BASELINES.get(key))
        _BASELINES[key] = res.unshaped                 # the same unshaped run for both models
        out[name] = res.result["metrics"]["pre_pct"]
    return out


@pytest.fixture(scope="module")
def calibrated_1():
    return _identified(1)


def _calibrated_robot_check(seed, identified=None):
    true, ident = identified or _identified(seed)
    worst_f, worst_z, nominal_f = _check_poles(true, ident.tuned)
    assert nominal_f > 0.02                        # the nominal model is really off
    tuned = _pre(ident.tuned, true, _sensor(seed))
    nominal = _pre(PAPER, true, _sensor(seed))
    assert max(tuned.values()) <= 1.0, tuned
    assert max(nominal.values()) > 1.0, nominal    # with the nominal model the design misses
    return tuned, nominal


def test_calibrated_model_matches_the_true_robot_and_its_design_reaches_pre_1pct(calibrated_1):
    _calibrated_robot_check(1, calibrated_1)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 3, 4])
def test_calibrated_model_on_more_robots(seed):
    _calibrated_robot_check(seed)


def test_identified_friction_and_inertia_lie_near_the_truth(calibrated_1):
    true, ident = calibrated_1
    beta, est = reg.base_parameters(true), ident.estimate
    np.testing.assert_allclose(est.values[:3], beta[:3], rtol=2e-3)
    # viscous within 0.01 N m s/rad, Coulomb within 0.01 N m (the filter's bias, docs/identification.md)
    np.testing.assert_allclose(est.values[4:8], beta[4:8], atol=0.01)
    np.testing.assert_allclose(est.values[8:12], beta[8:12], atol=0.01)
    assert est.residual_rms < 0.02 * est.torque_rms


def test_pkm_calibrate_offline_writes_a_file_that_up_and_simulate_take(tmp_path, capsys):
    from bringup_scripts.cli import main
    from bringup_scripts.graph.bringup import unknown_parameters

    true = random_robot(PAPER, 11)
    true_file = write_params_file(tmp_path / "true.yaml", true, _sensor(11))
    out = tmp_path / "tuned.yaml"
    rc = main(["calibrate", "--offline", "--plant-params", str(true_file), "--out", str(out), "--moves", "8",
               "--decay", "2", "--no-compare", "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    doc = json.loads(cap.out)
    assert doc["files"][0] == str(out) and (tmp_path / "tuned_recording" / "metadata.yaml").exists()
    assert cap.err.count("[pkm calibrate] move ") == 8                 # a progress line per move
    tuned = load_params_file(out)
    _check_poles(true, tuned)
    assert unknown_parameters(out) == []                               # every node takes the file
    rc = main(["simulate", "--params", str(out), "--plant-params", str(true_file), "--start", "0.6,1.15",
               "--goal", "0.7,1.15", "--shaper", "zv", "--design", "refined", "--control-rate", "1000",
               "--json"])
    sim = json.loads(capsys.readouterr().out)
    assert rc == 0 and sim["preset"] == "tuned" and sim["metrics"]["pre_pct"] < 1.0     # the tuned model
    # a second run into the same recording folder is refused, nothing overwritten
    rc = main(["calibrate", "--offline", "--plant-params", str(true_file), "--out", str(out), "--moves", "8"])
    assert rc == 2 and "refusing to overwrite" in capsys.readouterr().err


def test_pkm_identify_errors_are_one_line(tmp_path, capsys):
    from bringup_scripts.cli import main
    from bringup_scripts.recording.bag import BagWriter

    assert main(["identify", str(tmp_path / "missing"), "--out", str(tmp_path / "t.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pkm identify: error:" in err
    d = tmp_path / "clock_only"
    from rosgraph_msgs.msg import Clock

    from pkm_msgs_py import convert as cv
    with BagWriter(d) as bag:
        bag.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        bag.write("/clock", Clock(clock=cv.ns_stamp(1)), 1)
    assert main(["identify", str(d), "--out", str(tmp_path / "t.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no joint_states" in err
    assert not (tmp_path / "t.yaml").exists()
