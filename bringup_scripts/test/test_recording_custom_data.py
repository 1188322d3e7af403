"""The recording's custom_data, defined once (recording.metadata: CUSTOM_KEYS, to_custom_data,
from_custom_data): every writer writes keys of the table, a reader reads only keys of it, and a
recording written before reads as it did."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bringup_scripts.recording.bag import BagWriter
from bringup_scripts.recording.metadata import (CUSTOM_KEYS, custom_key, custom_of, from_custom_data,
                                                read_metadata, to_custom_data)
from bringup_scripts.recording.msgdefs import BagError

#: custom_data as the writers wrote it before recording.metadata defined it (json.dumps per
#: key), with a value that is not JSON and a key of another tool.
BEFORE = {
    "pkm.source": '"offline"',
    "pkm.namespace": '"/pkm"',
    "pkm.robot": json.dumps({"preset": "paper", "params": {"robot.L1": 0.65}}),
    "pkm.t_s": "0.4165",
    "pkm.losses": json.dumps({"gaps": {}, "not_counted": {}}),
    "pkm.recovered_from": "/somewhere/not json",
    "other.tool": "kept out",
}


def test_the_encoding_is_the_writers_json_of_before_with_numpy_as_lists():
    values = {"source": "live", "namespace": "/pkm", "t_s": None, "calibration": True,
              "scenario": {"start": (0.6, 1.15), "control_rate": 1000.0}}
    assert to_custom_data(values) == {f"pkm.{k}": json.dumps(v) for k, v in values.items()}
    arr = to_custom_data({"robot": {"params": {"robot.base1": np.array([0.0, 0.5])}, "n": np.int64(3)}})
    assert json.loads(arr["pkm.robot"]) == {"params": {"robot.base1": [0.0, 0.5]}, "n": 3}


def test_a_key_not_in_the_table_is_refused_when_written_and_when_read():
    with pytest.raises(BagError, match="custom_data 'sorce': not a key of recording.metadata.CUSTOM_KEYS"):
        to_custom_data({"sorce": "live"})
    custom = from_custom_data(BEFORE)
    with pytest.raises(BagError, match="'sorce'"):
        custom.get("sorce")
    assert custom_key("baseline") == "pkm.baseline" and all(CUSTOM_KEYS.values())


def test_a_recording_written_before_reads_back_the_same(tmp_path):
    with BagWriter(tmp_path / "old", custom_data=BEFORE) as bag:
        bag.add_topic("/pkm/x", "std_msgs/msg/String")
    custom = custom_of(read_metadata(tmp_path / "old"))
    assert custom == {"source": "offline", "namespace": "/pkm", "robot": {"preset": "paper",
                      "params": {"robot.L1": 0.65}}, "t_s": 0.4165, "losses": {"gaps": {}, "not_counted": {}},
                      "recovered_from": "/somewhere/not json"}
    assert custom["source"] == "offline" and custom.get("baseline") is None
    assert custom_of(None) == {} and from_custom_data({"pkm.t_s": None}) == {"t_s": None}


def test_the_live_and_the_calibration_writers_write_keys_of_the_table(tmp_path):
    from bringup_scripts.identification.calibration import write_recording
    from bringup_scripts.identification.regressor import JointSeries
    from bringup_scripts.recording.recorder_core import open_writer
    from pkm_msgs_py.robot import load_preset

    live = open_writer(tmp_path / "live", "/pkm")
    live.finish()
    t = np.arange(5) * 1e-3
    series = JointSeries(t=t, q=np.zeros((5, 4)), effort=np.zeros((5, 2)), effort_timing="held",
                         move_starts=[0.0], goals=[(0.6, 1.15)])
    write_recording(series, tmp_path / "cal", load_preset("paper"))
    for d, source in (("live", "live"), ("cal", "offline")):
        raw = read_metadata(tmp_path / d)["custom_data"]
        assert set(raw) <= set(map(custom_key, CUSTOM_KEYS)), raw
        assert custom_of(read_metadata(tmp_path / d))["source"] == source
