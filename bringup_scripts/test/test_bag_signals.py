"""Crash safety of BagWriter: SIGINT/SIGTERM at random moments, SIGKILL, threads.

A child process records in a tight loop (with checkpoints as often as every message, so
signals also land inside chunk flushes and metadata rewrites) and is signalled at a
seeded-random moment. Every run must exit 0 and leave a bag that ``rosbags`` opens, whose
metadata.yaml counts equal the messages in the MCAP file, and whose messages are exactly
the first ones written.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import yaml
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock

import bringup_scripts
from bringup_scripts.recording import BagError, BagReader, BagWriter, install_signal_handlers, recover

T0 = 1_700_000_000_000_000_000
PACKAGE_ROOT = Path(bringup_scripts.__file__).resolve().parents[1]
STORE = get_typestore(Stores.ROS2_JAZZY)

CHILD = textwrap.dedent(
    """
    import random, sys, time
    from pathlib import Path
    from rosgraph_msgs.msg import Clock
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from bringup_scripts.recording import BagWriter, install_signal_handlers

    directory, ready, seed = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])
    rng = random.Random(seed)
    writer = BagWriter(
        directory,
        compression=rng.choice([None, "zstd"]),
        chunk_size=rng.choice([256, 4096, 1 << 20]),
        checkpoint_messages=rng.choice([1, 10, 100, 5000]),
        checkpoint_period_s=rng.choice([0.01, 1.0]),
    )
    install_signal_handlers(writer)
    writer.add_topic("/pkm/joint_states", "sensor_msgs/msg/JointState")
    writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    k = 0
    while True:
        t = T0 + 1000 * k
        state = JointState(name=["theta1", "phi1", "theta2", "phi2"], position=[float(k)] * 4)
        writer.write("/pkm/joint_states", state, t)
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = divmod(k, 1000)
        writer.write("/clock", serialize_message(clock) if k % 2 else clock, t + 1)
        if k == 20:
            ready.touch()
        k += 1
    """
).replace("T0", str(T0))


def _wait_for(condition, timeout: float, process: subprocess.Popen | None = None) -> bool:
    """Poll ``condition`` until it holds or a steady-clock deadline passes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        if process is not None and process.poll() is not None:
            return condition()
        time.sleep(0.005)
    return condition()


def _start_child(tmp_path: Path, seed: int) -> tuple[subprocess.Popen, Path]:
    script = tmp_path / "record.py"
    script.write_text(CHILD)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(PACKAGE_ROOT), os.environ.get("PYTHONPATH", "")]))
    directory = tmp_path / "bag"
    ready = tmp_path / "ready"
    process = subprocess.Popen(
        [sys.executable, str(script), str(directory), str(ready), str(seed)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    if not _wait_for(ready.exists, 30.0, process):
        process.kill()
        _, err = process.communicate(timeout=10)
        pytest.fail(f"recorder did not start (rc {process.returncode}): {err.decode()[-2000:]}")
    return process, directory


def _stop(process: subprocess.Popen, sig: int, timeout: float = 20.0) -> tuple[int, str]:
    process.send_signal(sig)
    _, err = process.communicate(timeout=timeout)
    return process.returncode, err.decode()


def _read_with_rosbags(directory: Path) -> tuple[dict[str, int], dict[str, int], dict[str, list]]:
    """(counts in metadata.yaml, messages in the file, identifying values) via rosbags."""
    with Reader(directory) as reader:
        claimed = {c.topic: c.msgcount for c in reader.connections}
        values: dict[str, list] = {c.topic: [] for c in reader.connections}
        for connection, _, data in reader.messages():
            message = STORE.deserialize_cdr(data, connection.msgtype)
            if connection.msgtype == "rosgraph_msgs/msg/Clock":
                values[connection.topic].append(message.clock.sec * 1000 + message.clock.nanosec)
            else:
                values[connection.topic].append(message.position[0])
    return claimed, {topic: len(v) for topic, v in values.items()}, values


def _check_written_prefix(values: dict[str, list]) -> None:
    """The messages are exactly the first ones written, none damaged or duplicated."""
    states, clocks = values["/pkm/joint_states"], values["/clock"]
    assert states == [float(k) for k in range(len(states))]
    assert clocks == list(range(len(clocks)))
    assert len(states) - len(clocks) in (0, 1)  # the state of step k is written before its clock


def _metadata_count(directory: Path) -> int:
    try:
        info = yaml.safe_load((directory / "metadata.yaml").read_text())
        return info["rosbag2_bagfile_information"]["message_count"]
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return 0


def _signal_runs():
    rng = random.Random(20240613)
    return [
        pytest.param(
            seed := rng.randrange(2**31),
            sig := rng.choice([signal.SIGINT, signal.SIGTERM]),
            round(rng.uniform(0.0, 0.25), 3),
            id=f"{i:02d}-{sig.name}-{seed}",
            marks=[pytest.mark.slow] if i >= 6 else [],         # 6 random moments in make test, 20 in all
        )
        for i in range(20)
    ]


@pytest.mark.parametrize(("seed", "sig", "delay"), _signal_runs())
def test_sigint_or_sigterm_at_a_random_moment_leaves_a_valid_bag(tmp_path, seed, sig, delay):
    process, directory = _start_child(tmp_path, seed)
    try:
        time.sleep(delay)
        returncode, err = _stop(process, sig)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10)
    assert returncode == 0, err[-2000:]
    claimed, found, values = _read_with_rosbags(directory)
    assert claimed == found and found["/pkm/joint_states"] > 20
    _check_written_prefix(values)
    reader = BagReader(directory)
    assert reader.warning is None and not reader.truncated
    info = yaml.safe_load((directory / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == sum(found.values())
    assert not [p.name for p in directory.iterdir() if p.name.endswith(".tmp")]


def test_sigkill_leaves_a_bag_that_reads_truncated_and_recovers(tmp_path):
    process, directory = _start_child(tmp_path, seed=11)
    try:
        # Kill once a checkpoint has put messages in the file, a little later.
        assert _wait_for(lambda: _metadata_count(directory) > 0, 20.0, process)
        time.sleep(0.05)
        returncode, _ = _stop(process, signal.SIGKILL)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10)
    assert returncode == -signal.SIGKILL
    with pytest.raises(ReaderError):  # no footer: rosbags refuses the file as it is
        with Reader(directory):
            pass
    reader = BagReader(directory)
    assert reader.truncated and "truncated" in reader.warning
    info = yaml.safe_load((directory / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    claimed = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    readable = {name: topic.count for name, topic in reader.topics.items()}
    # The last checkpoint's counts are a lower bound of what the file holds.
    assert all(claimed[name] <= readable.get(name, 0) for name in claimed)
    assert sum(claimed.values()) > 0
    counts = recover(directory)
    assert counts == readable
    claimed, found, values = _read_with_rosbags(directory)
    assert claimed == found == counts
    _check_written_prefix(values)
    assert BagReader(directory).warning is None


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_during_a_write_takes_effect_after_the_write(tmp_path, sig):
    writer = BagWriter(tmp_path / "bag")
    writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    writer.write("/clock", Clock(), T0)
    restore = install_signal_handlers(writer, exit_code=3)
    real_add_message = writer._mcap.add_message

    def add_message_signalled_midway(*args, **kwargs):
        os.kill(os.getpid(), sig)  # the Python handler runs here, inside the write
        _wait_for(lambda: writer._pending_exit is not None, 5.0)
        assert not writer.finished
        real_add_message(*args, **kwargs)

    writer._mcap.add_message = add_message_signalled_midway
    try:
        with pytest.raises(SystemExit) as info:
            writer.write("/clock", Clock(), T0 + 1)
    finally:
        restore()
    assert info.value.code == 3 and writer.finished
    claimed, found, _ = _read_with_rosbags(tmp_path / "bag")
    assert claimed == found == {"/clock": 2}


def test_signal_between_writes_finishes_at_once(tmp_path):
    writer = BagWriter(tmp_path / "bag")
    writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    writer.write("/clock", Clock(), T0)
    restore = install_signal_handlers(writer)
    try:
        with pytest.raises(SystemExit) as info:
            os.kill(os.getpid(), signal.SIGINT)
            _wait_for(lambda: False, 5.0)  # interrupted by the handler's SystemExit
    finally:
        restore()
    assert info.value.code == 0 and writer.finished
    assert _read_with_rosbags(tmp_path / "bag")[1] == {"/clock": 1}


def test_install_signal_handlers_needs_the_main_thread(tmp_path):
    writer = BagWriter(tmp_path / "bag")
    errors = []

    def install():
        try:
            install_signal_handlers(writer)
        except BagError as exc:
            errors.append(exc)

    thread = threading.Thread(target=install)
    thread.start()
    thread.join(timeout=10)
    writer.finish()
    assert len(errors) == 1 and "main thread" in str(errors[0])


def test_concurrent_writers_keep_exact_counts(tmp_path):
    writer = BagWriter(tmp_path / "bag", checkpoint_messages=50, chunk_size=512)
    topics = [f"/pkm/t{i}" for i in range(4)]
    for topic in topics:
        writer.add_topic(topic, "rosgraph_msgs/msg/Clock")

    def record(topic: str) -> None:
        for k in range(300):
            clock = Clock()
            clock.clock.nanosec = k
            writer.write(topic, clock, T0 + k)

    threads = [threading.Thread(target=record, args=(topic,)) for topic in topics]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    assert not any(thread.is_alive() for thread in threads)
    writer.finish()
    claimed, found, values = _read_with_rosbags(tmp_path / "bag")
    assert claimed == found == {topic: 300 for topic in topics}
    assert all(sorted(v) == list(range(300)) for v in values.values())
