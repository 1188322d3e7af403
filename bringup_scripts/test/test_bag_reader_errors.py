"""BagReader on damaged input: one-line BagError for faults, a warning for truncation.

Also checks :func:`recover`, which turns a footer-less MCAP back into a bag that every
reader accepts.
"""

from __future__ import annotations

import shutil

import pytest
import yaml
from mcap.writer import CompressionType, Writer
from rosbags.rosbag2 import Reader, ReaderError
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from bringup_scripts.recording import BagError, BagReader, BagWriter, full_definition, recover

T0 = 1_000_000_000
N = 120


def _joint_state(k: int) -> JointState:
    return JointState(name=["theta1", "theta2"], position=[float(k), -float(k)])


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A finished bag of N JointStates and N Clocks in many small chunks."""
    directory = tmp_path_factory.mktemp("source") / "run"
    with BagWriter(directory, chunk_size=600) as writer:
        writer.add_topic("/pkm/joint_states", "sensor_msgs/msg/JointState")
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        for k in range(N):
            writer.write("/pkm/joint_states", _joint_state(k), T0 + 2 * k)
            clock = Clock()
            clock.clock.nanosec = k
            writer.write("/clock", clock, T0 + 2 * k + 1)
    return directory


@pytest.fixture
def bag(source, tmp_path):
    """A fresh copy of the source bag, to damage."""
    return shutil.copytree(source, tmp_path / "run")


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text and isinstance(exc, ValueError)
    return text


def test_missing_directory(tmp_path):
    with pytest.raises(BagError) as info:
        BagReader(tmp_path / "nowhere")
    assert str(tmp_path / "nowhere") in _one_line(info.value)


def test_directory_without_mcap(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "notes.txt").write_text("no bag here")
    with pytest.raises(BagError, match="no .mcap file") as info:
        BagReader(tmp_path / "run")
    assert str(tmp_path / "run") in _one_line(info.value)


def test_metadata_listing_a_missing_file(bag):
    (bag / "run_0.mcap").unlink()
    with pytest.raises(BagError, match="run_0.mcap") as info:
        BagReader(bag)
    assert "metadata.yaml" in _one_line(info.value)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"", "empty"),
        (b"\x89MCA", "truncated inside the MCAP magic"),
        (b"PK\x03\x04 definitely a zip file, not a recording", "not an MCAP file"),
    ],
    ids=["empty", "cut-magic", "foreign"],
)
def test_not_an_mcap_file(tmp_path, content, match):
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    with pytest.raises(BagError, match=match) as info:
        BagReader(path)
    assert str(path) in _one_line(info.value)


def _written(k_max: int):
    """(topic, log time, identifying value) of the messages in write order."""
    items = []
    for k in range(k_max):
        items.append(("/pkm/joint_states", T0 + 2 * k, float(k)))
        items.append(("/clock", T0 + 2 * k + 1, k))
    return items


def _identify(topic, message):
    return message.position[0] if topic == "/pkm/joint_states" else message.clock.nanosec


@pytest.mark.parametrize("fraction", [0.15, 0.5, 0.8])
def test_truncated_file_reads_a_prefix_and_warns(bag, fraction):
    path = bag / "run_0.mcap"
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])
    reader = BagReader(bag)
    assert reader.truncated
    assert "truncated" in reader.warning and str(path) in reader.warning
    assert "metadata.yaml" in reader.warning  # it still claims the full counts
    got = [(topic, t, _identify(topic, m)) for topic, _, t, m in reader.messages()]
    assert 0 < len(got) < 2 * N
    assert got == _written(N)[: len(got)]  # exactly the first messages, none damaged
    assert sum(info.count for info in reader.topics.values()) == len(got)
    assert (reader.start_ns, reader.end_ns) == (T0, got[-1][1])


def test_file_cut_in_the_summary_keeps_every_message(bag):
    path = bag / "run_0.mcap"
    data = path.read_bytes()
    summary_start = int.from_bytes(data[-37 + 9 : -37 + 17], "little")
    path.write_bytes(data[: summary_start + (len(data) - summary_start) // 2])
    reader = BagReader(bag)
    assert reader.truncated and "truncated" in reader.warning
    assert "metadata.yaml" not in reader.warning  # the counts agree: nothing was lost
    assert [(topic, t) for topic, _, t, _ in reader.messages()] == [(topic, t) for topic, t, _ in _written(N)]


def test_truncated_file_without_any_complete_chunk(bag):
    path = bag / "run_0.mcap"
    path.write_bytes(path.read_bytes()[:100])
    reader = BagReader(bag)
    assert reader.truncated and reader.topics == {} and list(reader.messages()) == []
    assert reader.start_ns is None


def test_rosbags_refuses_a_truncated_file_and_accepts_it_after_recover(bag):
    path = bag / "run_0.mcap"
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(ReaderError):
        with Reader(bag):
            pass
    readable = BagReader(bag).message_count
    counts = recover(bag)
    assert sum(counts.values()) == readable
    with Reader(bag) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == counts
        seen = {}
        for connection, _, _ in reader.messages():
            seen[connection.topic] = seen.get(connection.topic, 0) + 1
        assert seen == counts
    after = BagReader(bag)
    assert after.warning is None and not after.truncated
    assert [(topic, t) for topic, _, t, _ in after.messages()] == [
        (topic, t) for topic, t, _ in _written(N)[:readable]
    ]
    assert recover(bag) == counts  # a complete bag is left as it is


def _flip(path, offset: int, count: int = 8) -> None:
    data = bytearray(path.read_bytes())
    for i in range(offset, offset + count):
        data[i] ^= 0x5A
    path.write_bytes(bytes(data))


def test_corrupt_chunk_raises_bag_error_while_reading(bag):
    path = bag / "run_0.mcap"
    _flip(path, path.stat().st_size // 3)
    with pytest.raises(BagError, match="corrupt") as info:
        list(BagReader(bag).messages())
    assert str(path) in _one_line(info.value)


def test_corrupt_chunk_in_a_truncated_file_raises_bag_error(bag):
    path = bag / "run_0.mcap"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 3 // 4])
    _flip(path, len(data) // 3)
    with pytest.raises(BagError, match="corrupt") as info:
        BagReader(bag)
    assert str(path) in _one_line(info.value)


def test_corrupt_summary_raises_bag_error_on_open(bag):
    path = bag / "run_0.mcap"
    data = bytearray(path.read_bytes())
    summary_start = int.from_bytes(data[-37 + 9 : -37 + 17], "little")
    data[summary_start : summary_start + 9] = b"\xff" * 9  # unknown opcode, absurd length
    path.write_bytes(bytes(data))
    with pytest.raises(BagError, match="corrupt MCAP summary") as info:
        BagReader(bag)
    assert str(path) in _one_line(info.value)


def _custom_mcap(path, schema_name, encoding, definition, message_encoding="cdr"):
    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.NONE)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema(schema_name, encoding, definition.encode())
        channel = writer.register_channel("/pkm/odd", message_encoding, schema)
        writer.add_message(channel, T0, b"\x00\x01\x00\x00\x00\x00\x00\x00", T0)
        writer.finish()


@pytest.mark.parametrize(
    ("schema_name", "encoding", "definition", "message_encoding", "match"),
    [
        ("pkm_msgs/msg/Odd", "ros2idl", "module pkm_msgs { };", "cdr", "encoding 'ros2idl'"),
        ("pkm_msgs/msg/Odd", "jsonschema", "{}", "cdr", "encoding 'jsonschema'"),
        ("pkm_msgs/msg/Odd", "ros2msg", "this is not ! a msg", "cdr", "unparsable schema"),
        (
            "pkm_msgs/msg/Odd",
            "ros2msg",
            "pkm_msgs/Missing field\n",
            "cdr",
            r"does not define: \['pkm_msgs/Missing'\]",
        ),
        (
            "rosgraph_msgs/msg/Clock",
            "ros2msg",
            full_definition("rosgraph_msgs/msg/Clock"),
            "json",
            "message encoding 'json'",
        ),
    ],
    ids=["idl", "jsonschema", "garbage", "missing-nested", "json-messages"],
)
def test_unknown_schema_raises_bag_error_naming_the_topic(
    tmp_path, schema_name, encoding, definition, message_encoding, match
):
    path = tmp_path / "odd.mcap"
    _custom_mcap(path, schema_name, encoding, definition, message_encoding)
    with pytest.raises(BagError, match=match) as info:
        BagReader(path)
    text = _one_line(info.value)
    assert str(path) in text and "/pkm/odd" in text


def test_undecodable_message_raises_bag_error(tmp_path):
    path = tmp_path / "short.mcap"
    definition = full_definition("sensor_msgs/msg/JointState")
    _custom_mcap(path, "sensor_msgs/msg/JointState", "ros2msg", definition)  # 4 zero bytes
    reader = BagReader(path)
    with pytest.raises(BagError, match="cannot decode") as info:
        list(reader.messages())
    assert "/pkm/odd" in _one_line(info.value)
    assert len(list(reader.messages(raw=True))) == 1  # the bytes themselves are readable


@pytest.mark.parametrize(("content", "why"), [
    ("", "is empty"),
    ("rosbag2_bagfile_information: [unclosed\n", "is not YAML at line 2"),
    ("- a list\n", "has no rosbag2_bagfile_information mapping"),
])
def test_damaged_metadata_is_read_from_the_mcap_files_own_rosbag2_record(bag, content, why):
    kept = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    (bag / "metadata.yaml").write_text(content)
    reader = BagReader(bag)
    assert reader.metadata == kept and "rosbag2 metadata record" in reader.metadata_source
    assert f"metadata.yaml: {why}" in reader.warning
    assert reader.warning.endswith("; read the rosbag2 metadata record of run_0.mcap instead")
    assert reader.message_count == 2 * N and "NoneType" not in reader.warning


def test_a_bare_mcap_path_reads_the_files_rosbag2_record(bag):
    reader = BagReader(bag / "run_0.mcap")
    assert reader.metadata["custom_data"] == BagReader(bag).metadata["custom_data"]
    assert reader.metadata_source.endswith("run_0.mcap (rosbag2 metadata record)") and reader.warning is None


def test_damaged_metadata_without_a_rosbag2_record_is_refused_in_one_line(bag):
    data = (bag / "run_0.mcap").read_bytes()
    (bag / "run_0.mcap").write_bytes(data[: len(data) // 2])     # cut: no summary, no record
    (bag / "metadata.yaml").write_text("")
    with pytest.raises(BagError) as info:
        BagReader(bag)
    line = _one_line(info.value)
    assert "metadata.yaml: is empty, and run_0.mcap carries no rosbag2 metadata record" in line
    assert "NoneType" not in line


def test_metadata_counts_that_differ_from_the_file_are_reported(bag):
    document = yaml.safe_load((bag / "metadata.yaml").read_text())
    document["rosbag2_bagfile_information"]["topics_with_message_count"][0]["message_count"] = 7
    (bag / "metadata.yaml").write_text(yaml.safe_dump(document))
    reader = BagReader(bag)
    assert not reader.truncated
    assert "/pkm/joint_states 7 vs 120" in reader.warning
