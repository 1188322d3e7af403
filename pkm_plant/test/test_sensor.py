"""Joint sensor effects: quantisation onto the encoder grid, seeded Gaussian noise, velocity
from the quantised positions; the readings never touch the plant's state."""

import numpy as np
import pytest

from pkm_msgs_py.robot import load_preset
from pkm_plant.plant_params import parameters, sensor_settings
from pkm_plant.sensor import SensorError, SensorModel, SensorSettings, load_sensor_settings

RES = 2 * np.pi / 2**18
ROBOT = load_preset("paper")


def _states(n):
    t = np.arange(n) * 1e-3
    q = np.array([1.0, 2.0, -0.5, 0.3]) + 0.2 * np.sin(np.outer(t, [3.0, 5.0, 7.0, 11.0]))
    qd = 0.2 * np.array([3.0, 5.0, 7.0, 11.0]) * np.cos(np.outer(t, [3.0, 5.0, 7.0, 11.0]))
    return t, q, qd


def test_without_effects_the_reading_is_the_state():
    m = SensorModel()
    q, qd = np.array([0.1, 0.2, 0.3, 0.4]), np.array([1.0, -2.0, 3.0, -4.0])
    qm, qdm = m.measure(0.0, q, qd)
    assert np.array_equal(qm, q) and np.array_equal(qdm, qd) and qm is not q
    assert not SensorSettings().enabled
    defaults = {s.name: s.default for s in parameters(ROBOT)}
    assert sensor_settings(defaults) == SensorSettings()      # the plant node's defaults: no effects


def test_quantisation_is_onto_the_encoder_grid_and_velocity_is_its_backward_difference():
    m = SensorModel(SensorSettings(encoder_resolution=RES))
    t, q, qd = _states(500)
    out = np.array([np.concatenate(m.measure(tk, qk, qdk)) for tk, qk, qdk in zip(t, q, qd)])
    qm, qdm = out[:, :4], out[:, 4:]
    counts = np.round(qm / RES)
    assert np.array_equal(counts * RES, qm)                   # exactly on the grid
    assert np.abs(qm - q).max() <= RES / 2 * (1 + 1e-9)       # the nearest grid point
    assert np.array_equal(qdm[0], np.zeros(4))
    np.testing.assert_array_equal(qdm[1:], (qm[1:] - qm[:-1]) / (t[1:] - t[:-1])[:, None])
    qdd_max = 0.2 * 11.0**2
    assert np.abs(qdm[1:] - qd[1:]).max() <= RES / 1e-3 + 0.5 * 1e-3 * qdd_max   # r/h + half a period lag
    assert len(np.unique(np.round(qdm[1:, 3] / (RES / 1e-3)))) > 3          # in steps of r/h


def test_noise_has_its_standard_deviation_and_is_reproducible_with_the_seed():
    sigma = 2e-5
    q = np.array([1.0, 2.0, -0.5, 0.3])

    def readings(seed, n=20000):
        m = SensorModel(SensorSettings(position_noise_std=sigma, seed=seed))
        return np.array([m.measure(k * 1e-3, q, np.zeros(4))[0] for k in range(n)]) - q

    e = readings(5)
    n = e.shape[0]
    # sample std: relative standard error 1/sqrt(2n) = 0.5 %; 4 sigma bounds
    np.testing.assert_allclose(e.std(axis=0), sigma, rtol=4 / np.sqrt(2 * n))
    assert np.abs(e.mean(axis=0)).max() < 4 * sigma / np.sqrt(n)
    assert np.abs(np.corrcoef(e.T) - np.eye(4)).max() < 4 / np.sqrt(n)      # independent joints
    assert np.array_equal(readings(5, 100), e[:100])                        # same seed, same readings
    assert not np.array_equal(readings(6, 100), e[:100])


def test_a_repeated_sample_time_gives_the_same_reading_and_time_must_advance():
    m = SensorModel(SensorSettings(position_noise_std=1e-3, encoder_resolution=1e-4, seed=1))
    q = np.zeros(4)
    a = m.measure(0.001, q, q)
    b = m.measure(0.001, q, q)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    with pytest.raises(SensorError, match="sample time t = 0.0 s is before"):
        m.measure(0.0, q, q)


def test_the_state_is_not_touched():
    x = np.array([1.0, 2.0, -0.5, 0.3, 0.1, 0.2, 0.3, 0.4])
    keep = x.copy()
    m = SensorModel(SensorSettings(position_noise_std=1e-3, encoder_resolution=1e-4))
    seen = m.measure_state(0.0, x)
    assert np.array_equal(x, keep) and not np.array_equal(seen[:4], x[:4])


@pytest.mark.parametrize("flat,match", [
    ({"sensor.position_noise_std": -1e-5}, r"sensor.position_noise_std = -1e-05: expected a finite number"),
    ({"sensor.encoder_resolution": float("nan")}, r"sensor.encoder_resolution = nan"),
    ({"sensor.seed": -1}, r"sensor.seed = -1: expected an integer >= 0"),
    ({"sensor.seed": 1.5}, r"sensor.seed = 1.5: expected an integer"),
    ({"sensor.noise": 1e-5}, r"sensor.noise = 1e-05: unknown parameter \(known: sensor.position_noise_std"),
    ({"sensor.encoder_resolution": "fine"}, r"sensor.encoder_resolution = 'fine': expected a number"),
])
def test_bad_sensor_settings_are_named(flat, match):
    with pytest.raises(SensorError, match=match):
        SensorSettings.from_flat(flat)


def test_sensor_section_of_a_plant_params_file(tmp_path):
    f = tmp_path / "true.yaml"
    f.write_text("/**:\n  ros__parameters:\n    robot:\n      mp: 0.7\n    sensor:\n"
                 "      position_noise_std: 2.0e-5\n      encoder_resolution: 2.4e-5\n      seed: 4\n")
    assert load_sensor_settings(f) == SensorSettings(2e-5, 2.4e-5, 4)
    f.write_text("/**:\n  ros__parameters:\n    robot:\n      mp: 0.7\n")
    assert load_sensor_settings(f) == SensorSettings()


# ----------------------------------------------------------------------------- any joint count
def test_nine_joints_draw_nine_normals_a_sample_in_the_seeded_stream():
    """A 3-RRR's nine joints: the noise is the seeded stream read nine at a time (across the
    1024-blocks), the same readings as drawing it whole."""
    z = np.random.default_rng(5).standard_normal(9 * 300).reshape(300, 9)
    m = SensorModel(SensorSettings(position_noise_std=2e-5, seed=5), n_joints=9)
    q = np.linspace(-1.0, 1.0, 9)
    got = np.array([m.measure(k * 1e-3, q, np.ones(9))[0] for k in range(300)])
    np.testing.assert_array_equal(got, q[None, :] + 2e-5 * z)


def test_one_value_per_joint_and_a_slider_in_metres():
    """Per joint settings (a 3-PRR's chain: slider in m, revolutes in rad): each joint on its own
    grid, the velocity a backward difference where quantised, the drive's own where not."""
    res = (1e-6, 2e-5, 0.0) * 3
    m = SensorModel(SensorSettings(encoder_resolution=res), n_joints=9)
    q0, qd = np.full(9, 0.1234567), np.full(9, 0.5)
    a, da = m.measure(0.0, q0, qd)
    b, db = m.measure(1e-3, q0 + 1e-3 * qd, qd)
    r = np.array(res)
    on = r > 0
    np.testing.assert_array_equal(a[on], r[on] * np.round(q0[on] / r[on]))
    np.testing.assert_array_equal(a[~on], q0[~on])
    np.testing.assert_array_equal(db[on], (b[on] - a[on]) / 1e-3)
    np.testing.assert_array_equal(db[~on], qd[~on])
    assert np.all(da[on] == 0.0)


def test_a_list_of_the_wrong_length_is_named():
    with pytest.raises(SensorError, match=r"sensor.position_noise_std = \[1e-05, 1e-05\]: expected 9 values"):
        SensorModel(SensorSettings(position_noise_std=[1e-5, 1e-5]), n_joints=9)
    with pytest.raises(SensorError, match=r"sensor.encoder_resolution = \[1e-05, -1.0\]: expected finite"):
        SensorSettings(encoder_resolution=[1e-5, -1.0])
    s = SensorSettings.from_flat({"sensor.position_noise_std": [1e-5] * 9, "sensor.seed": 2})
    assert s.position_noise_std == (1e-5,) * 9 and s.enabled
    assert s.to_flat()["sensor.position_noise_std"] == [1e-5] * 9
