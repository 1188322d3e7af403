"""Offline recordings (``pkm simulate --record``) and their reports.

An offline run is written as the graph would have published it and read back by two
independent readers (``rosbags`` with the Jazzy type store, ``mcap`` + ``mcap-ros2-support``):
topic types, counts, monotonic log times = header stamps = simulated time, decoded fields
equal to the run's arrays. The report of such a recording must give the offline metrics of
the same scenario (``outcome.result["metrics"]``) to 1e-9; the baseline digest must give
``comparison_metrics`` exactly what the whole unshaped run gives.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from bringup_scripts.simulation.metrics import comparison_metrics
from bringup_scripts.reports.recording_report import compare_recordings, write_report
from bringup_scripts.reports.moves import recording_metrics
from bringup_scripts.reports.recording import load_recording, robot_of
from bringup_scripts.simulation.baseline import baseline_digest, digest_run
from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.simulation.offline_recording import record_run
from bringup_scripts.simulation.runner import Scenario
from pkm_msgs_py.robot import load_preset
from pkm_plant.integrators import IntegratorSettings
from pkm_shaper.planning import ShaperConfig

STORE = get_typestore(Stores.ROS2_JAZZY)
ROBOT = load_preset("paper")
B = ((0.6, 1.15), (0.7, 1.15))
CONFIGS = {
    "unshaped": None,
    "zv-mean": ShaperConfig("zv", "all", "mean"),
    "zv-scheduled": ShaperConfig("zv", "all", "scheduled"),
    "zvd-low-ramp": ShaperConfig("zvd", "low", "initial", profile="ramp:0.3"),
}
_cache: dict = {}


def outcome(name: str, control_rate=None, duration=1.5):
    key = (name, control_rate, duration)
    if key not in _cache:
        sc = Scenario(
            *B,
            duration=duration,
            control_rate=control_rate,
            integrator=IntegratorSettings("rk4", 1e-3) if control_rate is None else IntegratorSettings(),
        )
        _cache[key] = simulate_move(ROBOT, sc, CONFIGS[name])
    return _cache[key]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """name -> (outcome, bag directory) for every configuration."""
    out = {}
    for name in CONFIGS:
        d = tmp_path_factory.mktemp("offline") / name
        o = outcome(name)
        record_run(o, d)
        out[name] = (o, d)
    return out


def _assert_same(expected, got, path="metrics"):
    """Equal structure; floats to 1e-9 (relative above 1, absolute below)."""
    if isinstance(expected, dict):
        assert set(got) == set(expected), (path, set(got) ^ set(expected))
        for k in expected:
            _assert_same(expected[k], got[k], f"{path}.{k}")
    elif isinstance(expected, (list, tuple)):
        assert len(got) == len(expected), path
        for i, (a, b) in enumerate(zip(expected, got)):
            _assert_same(a, b, f"{path}[{i}]")
    elif isinstance(expected, float) and not isinstance(expected, bool):
        assert isinstance(got, float), (path, got)
        assert abs(got - expected) <= 1e-9 * max(1.0, abs(expected)), (path, expected, got)
    else:
        assert got == expected, (path, expected, got)


# ----------------------------------------------------------------------------- reading back
def test_rosbags_reads_the_offline_recording(recorded):
    o, d = recorded["zv-mean"]
    run = o.main
    n = len(run.t)
    expected_types = {
        "/pkm/joint_states": "sensor_msgs/msg/JointState",
        "/pkm/end_effector": "geometry_msgs/msg/PointStamped",
        "/pkm/reference": "sensor_msgs/msg/JointState",
        "/pkm/effort_command": "sensor_msgs/msg/JointState",
        "/pkm/constraint_forces": "geometry_msgs/msg/Vector3Stamped",
        "/pkm/goal": "geometry_msgs/msg/PointStamped",
        "/pkm/goal/status": "diagnostic_msgs/msg/DiagnosticStatus",
        "/pkm/shaper/status": "diagnostic_msgs/msg/DiagnosticStatus",
        "/pkm/singularity": "diagnostic_msgs/msg/DiagnosticStatus",
        "/pkm/energy": "std_msgs/msg/Float64",
        "/pkm/markers": "visualization_msgs/msg/MarkerArray",
        "/clock": "rosgraph_msgs/msg/Clock",
    }
    with Reader(d) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == expected_types
        counts = {c.topic: c.msgcount for c in reader.connections}
        for t in (
            "/pkm/joint_states",
            "/pkm/end_effector",
            "/pkm/reference",
            "/pkm/effort_command",
            "/pkm/constraint_forces",
            "/pkm/energy",
            "/clock",
        ):
            assert counts[t] == n, t
        assert (
            counts["/pkm/goal"] == 1 and counts["/pkm/goal/status"] == 3 and counts["/pkm/singularity"] == 0
        )
        rows = {t: [] for t in types}
        last = -1
        for conn, log_ns, raw in reader.messages():
            assert log_ns >= last
            last = log_ns
            rows[conn.topic].append((log_ns, STORE.deserialize_cdr(raw, conn.msgtype)))
    js = rows["/pkm/joint_states"]
    for i in (0, 1, n // 2, n - 1):
        log_ns, msg = js[i]
        assert log_ns == round(run.t[i] * 1e9) == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        assert list(msg.name) == ["theta1", "phi1", "theta2", "phi2"]
        assert msg.position.tolist() == run.q[i].tolist() and msg.velocity.tolist() == run.qd[i].tolist()
        assert msg.effort.tolist() == [run.tau[i, 0], 0.0, run.tau[i, 1], 0.0]
        ref = rows["/pkm/reference"][i][1]
        assert list(ref.name) == ["theta1", "theta2"] and ref.position.tolist() == run.ref[i].tolist()
        ee = rows["/pkm/end_effector"][i][1]
        assert (ee.point.x, ee.point.y) == tuple(run.ee[i]) and ee.header.frame_id == "world"
        assert rows["/pkm/energy"][i][1].data == run.energy[i]
        assert rows["/clock"][i][1].clock.nanosec == msg.header.stamp.nanosec
    goal = rows["/pkm/goal"][0][1]
    assert rows["/pkm/goal"][0][0] == 0 and (goal.point.x, goal.point.y) == B[1]
    states = [{kv.key: kv.value for kv in m.values}["state"] for _, m in rows["/pkm/goal/status"]]
    assert states == ["accepted", "started", "done"]
    first = {
        kv.key: json.loads(kv.value)
        for kv in rows["/pkm/shaper/status"][0][1].values
        if kv.key not in ("family", "modes", "design", "profile")
    }
    assert first["impulses"]["times_s"] == o.result["shaper"]["times_s"]
    assert first["impulses"]["amplitudes"] == o.result["shaper"]["amplitudes"]
    assert first["poles"] == json.loads(json.dumps(o.result["shaper"]["poles"][0][-1]))
    assert rows["/pkm/shaper/status"][0][1].hardware_id == "pkm_shaper"


def test_mcap_reader_decodes_the_same_messages(recorded):
    o, d = recorded["zv-scheduled"]
    run = o.main
    with open(next(d.glob("*.mcap")), "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary.statistics.message_count == sum(
            item["message_count"]
            for item in yaml.safe_load((d / "metadata.yaml").read_text())["rosbag2_bagfile_information"][
                "topics_with_message_count"
            ]
        )
        got = [
            (m.log_time, msg) for _, ch, m, msg in reader.iter_decoded_messages(topics=["/pkm/joint_states"])
        ]
    assert [t for t, _ in got] == [round(t * 1e9) for t in run.t]
    np.testing.assert_array_equal(np.array([list(m.position) for _, m in got]), run.q)


def test_scheduled_status_publishes_every_new_pole_set(recorded):
    o, d = recorded["zv-scheduled"]
    rec = load_recording(d)
    poles = o.result["shaper"]["poles"][0]
    moving = [s for s in rec.shaper_status if s["values"]["moving"]]
    assert len(moving) == len(poles) - 1  # one per impulse placed before the last
    assert [s["values"]["poles"] for s in moving] == json.loads(json.dumps(poles[:-1]))
    assert all(s["values"]["impulses"]["times_s"] is None for s in moving)
    t_imp = o.result["shaper"]["times_s"]
    assert [s["log_ns"] for s in moving] == [round(t * 1e9) for t in t_imp[:-1]]


def test_custom_data_marks_the_recording_offline(recorded):
    o, d = recorded["zv-mean"]
    info = yaml.safe_load((d / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    custom = {k: json.loads(v) for k, v in info["custom_data"].items()}
    assert custom["pkm.source"] == "offline" and custom["pkm.namespace"] == "/pkm"
    assert custom["pkm.scenario"]["start"] == list(B[0]) and custom["pkm.scenario"]["goal"] == list(B[1])
    assert custom["pkm.robot"]["preset"] == "paper" and custom["pkm.robot"]["params"]["robot.L1"] == ROBOT.L1
    assert custom["pkm.metrics"] == json.loads(json.dumps(o.result["metrics"]))
    assert custom["pkm.baseline"]["metrics"] == json.loads(json.dumps(o.result["metrics"]["unshaped"]))
    assert len(custom["pkm.baseline"]["t"]) <= 10
    assert info["starting_time"]["nanoseconds_since_epoch"] == 0
    from bringup_scripts.recording.metadata import CUSTOM_KEYS, custom_key
    assert set(custom) <= set(map(custom_key, CUSTOM_KEYS))       # the one definition of the keys


# ----------------------------------------------------------------------------- report = offline metrics
@pytest.mark.parametrize("name", list(CONFIGS))
def test_report_of_an_offline_recording_equals_the_offline_metrics(recorded, name):
    o, d = recorded[name]
    rec = load_recording(d)
    metrics, run, _ = recording_metrics(rec, robot_of(rec))
    _assert_same(json.loads(json.dumps(o.result["metrics"])), json.loads(json.dumps(metrics)))
    np.testing.assert_array_equal(run.energy, o.main.energy)


def test_report_of_a_sampled_run_equals_the_offline_metrics(tmp_path):
    o = outcome("zv-mean", control_rate=1000.0, duration=1.5)
    record_run(o, tmp_path / "bag", markers_rate=None)
    rec = load_recording(tmp_path / "bag")
    metrics, _, _ = recording_metrics(rec, robot_of(rec))
    _assert_same(json.loads(json.dumps(o.result["metrics"])), json.loads(json.dumps(metrics)))


def test_baseline_recording_gives_the_same_comparison_as_the_digest(recorded, tmp_path):
    o, d = recorded["zv-mean"]
    base = tmp_path / "unshaped"
    record_run(simulate_move(ROBOT, o.unshaped.scenario, None, unshaped=o.unshaped), base, markers_rate=None)
    doc = write_report(d, tmp_path / "report", baseline=base, plots=False)
    _assert_same(json.loads(json.dumps(o.result["metrics"])), json.loads(json.dumps(doc["metrics"])))


@pytest.mark.parametrize("t_s", [0.0, 0.0005, 0.3, 0.6076175797282234, 1.0, 1.9995, 2.0, 5.0])
def test_baseline_digest_gives_comparison_metrics_exactly(t_s):
    o = outcome("zv-mean")
    full = comparison_metrics(o.shaped, o.unshaped, t_s, common_time=1.0)
    digest = json.loads(json.dumps(baseline_digest(o.unshaped, t_s)))
    assert comparison_metrics(o.shaped, digest_run(digest), t_s, common_time=1.0) == full


def test_report_writes_markdown_json_and_plots(recorded, tmp_path):
    o, d = recorded["zv-scheduled"]
    doc = write_report(d, tmp_path / "r")
    names = sorted(p.name for p in (tmp_path / "r").iterdir())
    assert names == [
        "energy.png",
        "joints.png",
        "path.png",
        "report.json",
        "report.md",
        "shaper.png",
        "torques.png",
    ]
    md = (tmp_path / "r" / "report.md").read_text()
    assert "| PRE [%] |" in md and "unshaped baseline" in md
    assert json.loads((tmp_path / "r" / "report.json").read_text())["metrics"]["pre_pct"] == pytest.approx(
        o.result["metrics"]["pre_pct"], rel=1e-12
    )
    assert doc["source"] == "offline"


def test_compare_offline_recordings(recorded):
    (_, a), (_, b) = recorded["zv-mean"], recorded["zv-scheduled"]
    same = compare_recordings(a, a)
    assert same["max_abs_joint_difference_rad"] == 0.0 and same["max_end_effector_difference_m"] == 0.0
    diff = compare_recordings(a, b)
    assert 1e-6 < diff["max_abs_joint_difference_rad"] < 0.5 and diff["same_goal"]
    assert diff["common"]["samples"] == 1501
    assert math.isclose(
        diff["metrics"]["b"]["pre_pct"],
        recorded["zv-scheduled"][0].result["metrics"]["pre_pct"],
        rel_tol=1e-9,
    )


def test_singularity_crossings_survive_the_recording(tmp_path):
    """Unshaped step C swings through parallel singularities: the events are recorded and reported."""
    sc = Scenario((0.2, 0.6), (0.5, 1.15), duration=1.2, integrator=IntegratorSettings("rk4", 1e-3))
    o = simulate_move(ROBOT, sc, None)
    assert len(o.result["metrics"]["singularity_crossings"]) >= 2
    record_run(o, tmp_path / "c", markers_rate=None)
    rec = load_recording(tmp_path / "c")
    assert len(rec.singularity) == len(o.main.events)
    metrics, _, _ = recording_metrics(rec, robot_of(rec))
    _assert_same(json.loads(json.dumps(o.result["metrics"])), json.loads(json.dumps(metrics)))
