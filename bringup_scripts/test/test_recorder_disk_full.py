"""A full disk while recording (issue 10): the writer stops at once with one line and leaves a
valid file of everything up to its last checkpoint; ``pkm record`` exits 1 with that line.

A tiny filesystem needs root here, so the disk is simulated: an injected raw file that takes
``room`` bytes and then fails as a full disk does (the part that fits is written, the next
write raises OSError(ENOSPC)).
"""

from __future__ import annotations

import errno
import os
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from bringup_scripts.recording import bag as bag_module
from bringup_scripts.recording.bag import BagWriteError, BagWriter
from bringup_scripts.recording.recover import recover
from bringup_scripts.recording.reader import BagReader

TOPIC = "/pkm/joint_states"


class DiskFull:
    """A raw binary file on a disk with ``room`` bytes left."""

    def __init__(self, path: Path, room: int):
        self.f, self.room = open(path, "xb", buffering=0), room

    def write(self, data) -> int:
        left = self.room - self.f.tell()
        if left <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self.f.write(bytes(data[:left]))

    def tell(self) -> int:
        return self.f.tell()

    def fileno(self) -> int:
        return self.f.fileno()

    def close(self) -> None:
        self.f.close()


def _state(k: int) -> bytes:
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
    m.name = ["theta1", "phi1", "theta2", "phi2"]
    m.position, m.velocity, m.effort = [0.1 * k] * 4, [0.0] * 4, [0.0] * 4
    return serialize_message(m)


def _fill(writer: BagWriter, n: int, batch: int = 50) -> BagWriteError:
    with pytest.raises(BagWriteError) as info:
        for k in range(0, n, batch):
            writer.write_batch([(TOPIC, _state(j), 10**9 + j * 10**6) for j in range(k, k + batch)])
    return info.value


@pytest.mark.parametrize("room", [2_000, 150_000, 190_000])
def test_a_full_disk_stops_the_writer_at_once_leaving_a_valid_file_of_its_last_checkpoint(tmp_path, room):
    d = tmp_path / "bag"
    w = BagWriter(d, chunk_size=16 * 1024, checkpoint_messages=200, open_file=lambda p: DiskFull(p, room))
    w.add_topic(TOPIC, "sensor_msgs/msg/JointState")
    err = _fill(w, 100_000)
    assert "No space left on device" in str(err) and "recording stopped" in str(err)
    assert "\n" not in str(err) and w.finished and w.failure == str(err)
    with pytest.raises(bag_module.BagError):
        w.write_batch([(TOPIC, _state(0), 1)])                      # nothing more is written
    w.finish()                                                      # idempotent, no second error
    kept = w.message_counts[TOPIC]
    assert f"the {kept} messages of its last checkpoint" in str(err)
    assert kept < 100_000 and os.path.getsize(w.mcap_path) <= room + 50
    if room > 100_000:
        assert kept >= 600                                           # several checkpoints' worth
    reader = BagReader(d)
    assert not reader.truncated                                      # a valid, closed MCAP
    meta = yaml.safe_load((d / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == kept
    stamps = [m.log_time_ns for m in reader.messages()] if kept else []
    assert stamps == [10**9 + j * 10**6 for j in range(kept)]       # every message up to it, in order
    assert recover(d) == ({TOPIC: kept} if kept else {})            # nothing to repair


def test_the_writer_fails_the_same_way_when_the_summary_does_not_fit(tmp_path):
    d = tmp_path / "bag"
    holder = {}

    def opener(p):
        holder["f"] = DiskFull(p, 10**9)
        return holder["f"]
    w = BagWriter(d, chunk_size=16 * 1024, checkpoint_messages=200, open_file=opener)
    w.add_topic(TOPIC, "sensor_msgs/msg/JointState")
    for k in range(0, 450, 50):                                     # checkpoints at 200 and 400
        w.write_batch([(TOPIC, _state(j), 10**9 + j * 10**6) for j in range(k, k + 50)])
    holder["f"].room = holder["f"].tell()                           # the disk is full now
    with pytest.raises(BagWriteError, match="keeps the 400 messages"):
        w.finish()
    reader = BagReader(d)
    assert not reader.truncated and reader.topics[TOPIC].count == 400


def test_pkm_record_exits_1_with_one_line_on_a_full_disk(tmp_path, monkeypatch, capfd):
    """The recorder process's own loop (recorder_process.record): a publisher floods joint_states;
    the writer's disk fills; the recorder stops within a second with exit status 1 and one line
    on stderr."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
    from rosutil import RUN_TOKEN, Probe, new_domain

    from bringup_scripts.graph import recorder_process as recorder
    domain, ns = new_domain(), f"/disk_{os.getpid()}_{RUN_TOKEN}"
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    real_open = recorder.open_writer

    def small_disk(directory, namespace="/pkm", compression=None, **kw):
        return real_open(directory, namespace, compression, open_file=lambda p: DiskFull(p, 120_000), **kw)
    monkeypatch.setattr(recorder, "open_writer", small_disk)
    stop = threading.Event()
    with Probe(domain, ns) as pr:
        pub = pr.publisher("joint_states", JointState, _stream_qos())

        def flood():
            k = 0
            while not stop.is_set():
                m = JointState()
                m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
                m.name, m.position = ["theta1", "phi1", "theta2", "phi2"], [0.0] * 4
                m.velocity, m.effort = [0.0] * 4, [0.0] * 4
                pub.publish(m)
                k += 1
                time.sleep(0.0005)
        t = threading.Thread(target=flood, daemon=True)
        t.start()
        t0 = time.monotonic()
        try:
            rc = recorder.record(str(tmp_path / "rec"), namespace=ns, duration=60.0, quiet=True)
        finally:
            stop.set()
            t.join(timeout=5)
        elapsed = time.monotonic() - t0
    err = capfd.readouterr().err.strip().splitlines()
    assert rc == 1 and elapsed < 10, (rc, elapsed)           # not the 60 s of --duration
    assert len(err) == 1 and err[0].startswith("pkm record: ") and "No space left on device" in err[0], err
    assert not BagReader(tmp_path / "rec").truncated


def _stream_qos():
    from pkm_msgs_py import topics as tp
    return tp.STREAM_QOS

