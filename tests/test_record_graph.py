"""A recording of the live lockstep graph, reported and compared with the offline runner.

The graph (plant, controller and shaper composed in this process, bringup_scripts.graph.scenario.
run_scenario) runs trajectory B shaped and unshaped while the recorder (start_recorder,
in process) records it. The report of the shaped recording, with the unshaped one as
baseline, must give the offline sampled-PD metrics of the same scenario, and ``pkm
compare`` must find the graph's joints equal to the offline run's to round-off (design
section 3: a lockstep graph run and an offline run agree).
"""

from __future__ import annotations

import pytest

from bringup_scripts.reports.recording_report import compare_recordings, write_report
from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.simulation.offline_recording import record_run
from bringup_scripts.simulation.runner import Scenario
from pkm_msgs_py.robot import load_preset
from pkm_shaper.planning import ShaperConfig

graph = pytest.importorskip("bringup_scripts.graph.scenario")
pytestmark = pytest.mark.ros
B = ((0.6, 1.15), (0.7, 1.15))


def test_report_of_a_graph_recording_equals_the_offline_metrics(tmp_path):
    robot = load_preset("paper")
    graph.run_scenario(robot, *B, "zv", "mean", duration=1.5, record_dir=tmp_path / "shaped")
    graph.run_scenario(robot, *B, "none", "mean", duration=1.5, record_dir=tmp_path / "unshaped")
    offline = simulate_move(robot, Scenario(*B, 1.5, control_rate=1000.0), ShaperConfig("zv", "all", "mean"))
    record_run(offline, tmp_path / "offline", markers_rate=None)

    doc = write_report(tmp_path / "shaped", tmp_path / "report", baseline=tmp_path / "unshaped", plots=False)
    assert doc["source"] == "live" and doc["move"]["count"] == 1
    m, expected = doc["metrics"], offline.result["metrics"]
    assert m["t_s"] == pytest.approx(expected["t_s"], abs=1e-12)  # from the shaper/status impulses
    for key in ("pre_pct", "prv_pct", "energy_shaped_at_t_s_J", "energy_unshaped_at_t_s_J"):
        assert m[key] == pytest.approx(expected[key], rel=1e-6), key
    assert m["overshoot_pct"] == pytest.approx(expected["overshoot_pct"], rel=1e-9)
    assert m["peak_torque"] == pytest.approx(expected["peak_torque"], rel=1e-9)
    assert m["unshaped"]["overshoot_pct"] == pytest.approx(expected["unshaped"]["overshoot_pct"], rel=1e-9)

    diff = compare_recordings(tmp_path / "offline", tmp_path / "shaped")
    assert diff["same_goal"] and diff["common"]["samples"] >= 1400
    assert diff["max_abs_joint_difference_rad"] < 1e-9
