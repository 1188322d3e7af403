"""Write-then-read round trips of BagWriter, read back by independent readers.

The bag is written with the five message types of the node graph (docs/graph.md),
with integer-nanosecond times, and read back with ``rosbags`` (its own rosbag2 parser and
CDR deserializer for the Jazzy type store), with ``mcap``'s reader plus
``mcap-ros2-support``'s decoder, and with :class:`BagReader`.
"""

from __future__ import annotations

import array
import dataclasses
import types

import pytest
import yaml
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PointStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.qos import qos_profile_sensor_data
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.interfaces import QosReliability
from rosbags.rosbag2 import Reader, StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from bringup_scripts.recording import BagError, BagReader, BagWriter, full_definition, type_description_hash
from bringup_scripts.recording.msgdefs import exact_cdr

T0 = 1_700_000_000_123_456_789  # ns; not representable as a float, so times must stay ints
PERIOD = 1_000_000  # 1 ms
N = 40

TYPES = {
    "/pkm/joint_states": "sensor_msgs/msg/JointState",
    "/pkm/end_effector": "geometry_msgs/msg/PointStamped",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/pkm/shaper/markers": "visualization_msgs/msg/MarkerArray",
    "/pkm/shaper/status": "diagnostic_msgs/msg/DiagnosticArray",
}
COUNTS = {
    "/pkm/joint_states": N,
    "/pkm/end_effector": N,
    "/clock": N,
    "/pkm/shaper/markers": 3,
    "/pkm/shaper/status": 5,
}


def _stamp(t_ns: int) -> Time:
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def _message(topic: str, k: int, t_ns: int):
    """The k-th message of a topic, with values that identify it."""
    header = Header(stamp=_stamp(t_ns), frame_id="world")
    if topic == "/pkm/joint_states":
        return JointState(
            header=header,
            name=["theta1", "phi1", "theta2", "phi2"],
            position=[0.1 * k, -0.2 * k, 1.0 + k, 2.5],
            velocity=[1e-3 * k, 0.0, -1e-3 * k, 7.0],
            effort=[] if k % 2 else [0.5, -0.5, 0.25, 0.0],
        )
    if topic == "/pkm/end_effector":
        return PointStamped(header=header, point=Point(x=0.6 + 1e-3 * k, y=1.15, z=0.0))
    if topic == "/clock":
        return Clock(clock=_stamp(t_ns))
    if topic == "/pkm/shaper/markers":
        marker = Marker(
            header=header,
            ns="poles",
            id=k,
            type=Marker.LINE_STRIP,
            color=ColorRGBA(r=0.5, g=0.25, b=1.0, a=1.0),
            lifetime=Duration(sec=1, nanosec=500),
            frame_locked=bool(k % 2),
            points=[Point(x=float(i), y=float(k), z=-1.0) for i in range(k + 2)],
            text=f"mode {k}",
        )
        marker.scale.x = 0.01
        return MarkerArray(markers=[marker, Marker(ns="empty", action=Marker.DELETEALL)])
    if topic == "/pkm/shaper/status":
        return DiagnosticArray(
            header=header,
            status=[
                DiagnosticStatus(
                    level=DiagnosticStatus.WARN if k % 2 else DiagnosticStatus.OK,
                    name="shaper",
                    message=f"ZV shaper, k={k}",
                    hardware_id="pkm",
                    values=[
                        KeyValue(key="f1_hz", value=f"{3.5 + k}"),
                        KeyValue(key="zeta1", value="0.05"),
                    ],
                )
            ],
        )
    raise AssertionError(topic)


def _schedule() -> list[tuple[str, int, int]]:
    """(topic, k, log time) in write order: interleaved topics, strictly increasing times."""
    items = []
    t = T0
    for k in range(N):
        for topic in TYPES:
            if k < COUNTS[topic]:
                items.append((topic, k, t))
                t += PERIOD
    return items


def _plain(value):
    """Message (rclpy, rosbags or mcap_ros2) -> nested dicts and lists of Python scalars."""
    if hasattr(value, "get_fields_and_field_types"):  # rclpy
        out = {}
        for name, kind in value.get_fields_and_field_types().items():
            field = getattr(value, name)
            out[name] = int.from_bytes(field, "little") if kind == "octet" else _plain(field)
        return out
    if dataclasses.is_dataclass(value):  # rosbags
        return {
            f.name: _plain(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if not f.name.startswith("__") and not f.name.isupper()  # constants
        }
    if isinstance(value, types.SimpleNamespace):  # mcap_ros2
        return {name: _plain(getattr(value, name)) for name in type(value).__slots__}
    if isinstance(value, (bytes, bytearray, array.array, list, tuple)):
        return [_plain(item) for item in value]
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return _plain(value.tolist())
    return value


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """A bag of all five types; every third message handed over as CDR bytes."""
    directory = tmp_path_factory.mktemp("roundtrip") / "run"
    written = {topic: [] for topic in TYPES}
    with BagWriter(directory, chunk_size=4096) as writer:
        for topic, type_name in TYPES.items():
            writer.add_topic(topic, type_name)
        for index, (topic, k, t) in enumerate(_schedule()):
            message = _message(topic, k, t)
            writer.write(topic, serialize_message(message) if index % 3 == 0 else message, t)
            written[topic].append((t, message))
    return directory, written


def test_rosbags_reads_topic_types_and_counts(bag):
    directory, _ = bag
    with Reader(directory) as reader:
        topics = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        assert topics == {topic: (TYPES[topic], COUNTS[topic]) for topic in TYPES}
        assert reader.message_count == sum(COUNTS.values())
        seen = {topic: 0 for topic in TYPES}
        for connection, _, _ in reader.messages():
            seen[connection.topic] += 1
        assert seen == COUNTS
        assert reader.start_time == T0
        assert reader.end_time == _schedule()[-1][2] + 1  # rosbags: end is exclusive


def test_rosbags_deserializes_equal_field_values_at_monotonic_times(bag):
    directory, written = bag
    store = get_typestore(Stores.ROS2_JAZZY)
    read = {topic: [] for topic in TYPES}
    with Reader(directory) as reader:
        times = []
        for connection, t, data in reader.messages():
            assert isinstance(t, int)
            times.append(t)
            read[connection.topic].append((t, store.deserialize_cdr(data, connection.msgtype)))
    assert times == sorted(times) and len(set(times)) == len(times)
    for topic in TYPES:
        assert [t for t, _ in read[topic]] == [t for t, _ in written[topic]]
        assert [_plain(m) for _, m in read[topic]] == [_plain(m) for _, m in written[topic]]


def test_rosbags_gets_the_full_definitions_from_the_mcap_schemas(bag):
    directory, _ = bag
    with Reader(directory) as reader:
        for connection in reader.connections:
            assert connection.msgdef.data == full_definition(connection.msgtype)
            assert connection.digest == type_description_hash(connection.msgtype)
            assert connection.digest.startswith("RIHS01_")


def test_mcap_reader_decodes_ros2_channels(bag):
    directory, written = bag
    with open(directory / "run_0.mcap", "rb") as stream:
        reader = make_reader(stream, validate_crcs=True, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        counts = {
            summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()
        }
        assert counts == COUNTS
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert (schema.name, schema.encoding) == (TYPES[channel.topic], "ros2msg")
            assert channel.message_encoding == "cdr"
            qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])
            assert qos[0]["reliability"] == "reliable" and qos[0]["depth"] == 10
        read = {topic: [] for topic in TYPES}
        for _, channel, message, decoded in reader.iter_decoded_messages():
            read[channel.topic].append((message.log_time, _plain(decoded)))
    for topic in TYPES:
        assert read[topic] == [(t, _plain(m)) for t, m in written[topic]]


def test_bag_reader_reads_back_what_was_written(bag):
    directory, written = bag
    reader = BagReader(directory)
    assert reader.warning is None and not reader.truncated
    assert {name: tuple(info) for name, info in reader.topics.items()} == {
        topic: (TYPES[topic], COUNTS[topic]) for topic in TYPES
    }
    assert (reader.start_ns, reader.end_ns) == (T0, _schedule()[-1][2])
    items = list(reader.messages())
    assert [t for _, _, t, _ in items] == [t for _, _, t in _schedule()]
    for topic in TYPES:
        got = [(t, _plain(m)) for name, _, t, m in items if name == topic]
        assert got == [(t, _plain(m)) for t, m in written[topic]]
    clocks = list(reader.messages("/clock"))
    assert len(clocks) == N and clocks[3].message.clock.nanosec == written["/clock"][3][1].clock.nanosec


def test_bag_reader_raw_bytes_deserialize_with_rclpy(bag):
    directory, written = bag
    raw = list(BagReader(directory).messages(["/pkm/joint_states"], raw=True))
    assert len(raw) == N
    for (topic, type_name, t, data), (t_written, message) in zip(raw, written["/pkm/joint_states"]):
        assert t == t_written and type_name == TYPES[topic]
        assert deserialize_message(data, JointState) == message


def test_bag_reader_refuses_an_unknown_topic_filter(bag):
    directory, _ = bag
    with pytest.raises(BagError, match="/pkm/nope"):
        list(BagReader(directory).messages(["/pkm/nope"]))


def test_metadata_yaml_has_the_keys_rosbag2_expects(bag):
    directory, _ = bag
    document = yaml.safe_load((directory / "metadata.yaml").read_text())
    info = document["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["run_0.mcap"]
    assert info["ros_distro"] == "jazzy"
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    assert isinstance(info["custom_data"], dict)
    last = _schedule()[-1][2]
    assert info["starting_time"] == {"nanoseconds_since_epoch": T0}
    assert info["duration"] == {"nanoseconds": last - T0}
    assert info["message_count"] == sum(COUNTS.values())
    assert info["files"] == [
        {
            "path": "run_0.mcap",
            "starting_time": {"nanoseconds_since_epoch": T0},
            "duration": {"nanoseconds": last - T0},
            "message_count": sum(COUNTS.values()),
        }
    ]
    topics = {item["topic_metadata"]["name"]: item for item in info["topics_with_message_count"]}
    assert set(topics) == set(TYPES)
    for name, item in topics.items():
        meta = item["topic_metadata"]
        assert set(meta) == {
            "name",
            "type",
            "serialization_format",
            "offered_qos_profiles",
            "type_description_hash",
        }
        assert meta["type"] == TYPES[name] and meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"] == type_description_hash(TYPES[name])
        assert item["message_count"] == COUNTS[name]
        (profile,) = meta["offered_qos_profiles"]
        assert profile["history"] == "keep_last" and profile["durability"] == "volatile"
        assert profile["deadline"] == {"sec": 9223372036, "nsec": 854775807}


@pytest.mark.parametrize("compression", [None, "zstd", "lz4"])
def test_chunk_compression_is_read_by_rosbags_and_bag_reader(tmp_path, compression):
    directory = tmp_path / "compressed"
    with BagWriter(directory, compression=compression, chunk_size=1024) as writer:
        writer.add_topic("/pkm/joint_states", "sensor_msgs/msg/JointState")
        for k in range(200):
            writer.write("/pkm/joint_states", _message("/pkm/joint_states", k, T0 + k), T0 + k)
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(directory) as reader:
        positions = [store.deserialize_cdr(data, c.msgtype).position[0] for c, _, data in reader.messages()]
    assert positions == [0.1 * k for k in range(200)]
    assert BagReader(directory).topics["/pkm/joint_states"].count == 200


def test_qos_profile_from_rclpy_is_recorded(tmp_path):
    directory = tmp_path / "qos"
    with BagWriter(directory) as writer:
        writer.add_topic("/pkm/joint_states", "sensor_msgs/msg/JointState", qos_profile_sensor_data)
        writer.write("/pkm/joint_states", JointState(), T0)
    with Reader(directory) as reader:  # rosbags matches metadata.yaml QoS against the channel's
        (connection,) = reader.connections
        (qos,) = connection.ext.offered_qos_profiles
        assert qos.reliability == QosReliability.BEST_EFFORT and qos.depth == 5
        assert len(list(reader.messages())) == 1


def test_empty_bag_opens_everywhere(tmp_path):
    directory = tmp_path / "empty"
    with BagWriter(directory) as writer:
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    with Reader(directory) as reader:
        assert reader.message_count == 0 and [c.topic for c in reader.connections] == ["/clock"]
    reader = BagReader(directory)
    assert reader.topics == {"/clock": ("rosgraph_msgs/msg/Clock", 0)}
    assert reader.start_ns is None and list(reader.messages()) == []


def test_refuses_an_existing_non_empty_directory(tmp_path):
    directory = tmp_path / "taken"
    directory.mkdir()
    (directory / "notes.txt").write_text("keep me")
    with pytest.raises(BagError, match="not empty") as info:
        BagWriter(directory)
    assert str(directory) in str(info.value)
    assert [p.name for p in directory.iterdir()] == ["notes.txt"]
    assert (directory / "notes.txt").read_text() == "keep me"


def test_refuses_a_finished_bag_and_a_file(tmp_path):
    BagWriter(tmp_path / "once").finish()
    with pytest.raises(BagError, match="not empty"):
        BagWriter(tmp_path / "once")
    (tmp_path / "file").write_text("x")
    with pytest.raises(BagError, match="not a directory"):
        BagWriter(tmp_path / "file")


def test_accepts_an_existing_empty_directory(tmp_path):
    (tmp_path / "fresh").mkdir()
    with BagWriter(tmp_path / "fresh") as writer:
        assert writer.mcap_path == tmp_path / "fresh" / "fresh_0.mcap"
    assert sorted(p.name for p in (tmp_path / "fresh").iterdir()) == ["fresh_0.mcap", "metadata.yaml"]


def test_finish_is_idempotent_and_closes_the_writer(tmp_path):
    writer = BagWriter(tmp_path / "bag")
    writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    writer.write("/clock", Clock(), T0)
    writer.finish()
    size = writer.mcap_path.stat().st_size
    writer.finish()
    assert writer.finished and writer.mcap_path.stat().st_size == size
    with pytest.raises(BagError, match="finished"):
        writer.write("/clock", Clock(), T0 + 1)
    with pytest.raises(BagError, match="finished"):
        writer.add_topic("/goal", "geometry_msgs/msg/PointStamped")
    assert BagReader(tmp_path / "bag").topics["/clock"].count == 1


def test_context_manager_finishes_on_an_exception(tmp_path):
    with pytest.raises(RuntimeError):
        with BagWriter(tmp_path / "bag") as writer:
            writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
            writer.write("/clock", Clock(), T0)
            raise RuntimeError("node crashed")
    with Reader(tmp_path / "bag") as reader:
        assert reader.message_count == 1


@pytest.mark.parametrize(
    ("topic", "message", "time", "match"),
    [
        ("/nope", Clock(), T0, "not added"),
        ("/clock", Clock(), 1.5e9, "integer"),
        ("/clock", Clock(), -1, r"\[0, 2\*\*63\)"),
        ("/clock", JointState(), T0, "rosgraph_msgs/msg/Clock"),
        ("/clock", b"\x01\x02\x03\x04\x05", T0, "CDR"),
        ("/clock", b"\x00\x01\x00\x00\x05", T0, "ends"),
    ],
    ids=["unknown-topic", "float-time", "negative-time", "wrong-type", "not-cdr", "short-cdr"],
)
def test_write_rejects_bad_input_with_bag_error(tmp_path, topic, message, time, match):
    with BagWriter(tmp_path / "bag") as writer:
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        with pytest.raises(BagError, match=match):
            writer.write(topic, message, time)
        assert writer.message_counts == {"/clock": 0}


@pytest.mark.parametrize(
    ("name", "type_name", "match"),
    [
        ("pkm/goal", "geometry_msgs/msg/PointStamped", "absolute"),
        ("/goal", "geometry_msgs/msg/NoSuchType", "no .msg definition"),
        ("/goal", "no_such_pkg/msg/Type", "not found"),
        ("/goal", "PointStamped", "invalid message type name"),
    ],
)
def test_add_topic_rejects_bad_names_and_types(tmp_path, name, type_name, match):
    with BagWriter(tmp_path / "bag") as writer:
        with pytest.raises(BagError, match=match):
            writer.add_topic(name, type_name)


def test_add_topic_twice_same_type_is_a_no_op_other_type_is_refused(tmp_path):
    with BagWriter(tmp_path / "bag") as writer:
        writer.add_topic("/goal", "geometry_msgs/PointStamped")  # short form accepted
        writer.add_topic("/goal", "geometry_msgs/msg/PointStamped")
        with pytest.raises(BagError, match="already recorded"):
            writer.add_topic("/goal", "sensor_msgs/msg/JointState")
    assert BagReader(tmp_path / "bag").topics == {"/goal": ("geometry_msgs/msg/PointStamped", 0)}


def test_bag_reader_reads_a_bag_written_by_rosbags(tmp_path):
    # An independent rosbag2 writer (its own definitions, without comments).
    store = get_typestore(Stores.ROS2_JAZZY)
    directory = tmp_path / "by_rosbags"
    with RosbagsWriter(directory, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection("/pkm/goal", "geometry_msgs/msg/PointStamped", typestore=store)
        for k in range(5):
            message = _message("/pkm/end_effector", k, T0 + k)
            data = store.serialize_cdr(
                store.deserialize_cdr(
                    exact_cdr(TYPES["/pkm/end_effector"], serialize_message(message)), connection.msgtype
                ),
                connection.msgtype,
            )
            writer.write(connection, T0 + k, data)
    reader = BagReader(directory)
    assert reader.warning is None
    assert reader.topics == {"/pkm/goal": ("geometry_msgs/msg/PointStamped", 5)}
    got = [(t, m.point.x, m.header.frame_id) for _, _, t, m in reader.messages()]
    assert got == [(T0 + k, 0.6 + 1e-3 * k, "world") for k in range(5)]


def test_qos_mappings_are_validated_and_recorded(tmp_path):
    with BagWriter(tmp_path / "bag") as writer:
        writer.add_topic(
            "/pkm/goal",
            "geometry_msgs/msg/PointStamped",
            [{"reliability": "best_effort", "depth": 1}, {"durability": "transient_local"}],
        )
        with pytest.raises(BagError, match="unknown QoS keys"):
            writer.add_topic("/a", "std_msgs/msg/Empty", {"reliabilty": "reliable"})
        with pytest.raises(BagError, match="QoS reliability 'fast'"):
            writer.add_topic("/b", "std_msgs/msg/Empty", {"reliability": "fast"})
    with Reader(tmp_path / "bag") as reader:
        (connection,) = reader.connections
        first, second = connection.ext.offered_qos_profiles
        assert (first.reliability, first.depth) == (QosReliability.BEST_EFFORT, 1)
        assert second.durability.name == "TRANSIENT_LOCAL" and second.depth == 10
