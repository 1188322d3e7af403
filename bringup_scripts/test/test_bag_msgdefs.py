"""Complete message definitions and CDR extents, checked against independent parsers.

``rosbags`` parses our concatenated definitions and computes the RIHS01 type hash from
what it parsed; equality with the hash rosidl installed proves that every nested type is
present and complete. ``mcap-ros2-support`` must build a decoder from the same text.
"""

from __future__ import annotations

import dataclasses
import random
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PointStamped
from mcap_ros2._dynamic import generate_dynamic
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty
from trajectory_msgs.msg import JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from bringup_scripts.recording import BagError, full_definition, type_description_hash
from bringup_scripts.recording.msgdefs import cdr_length, exact_cdr, share_directory

DELIMITER = "=" * 80
MARKER = "visualization_msgs/msg/Marker"
GRAPH_TYPES = [
    "sensor_msgs/msg/JointState",
    "geometry_msgs/msg/PointStamped",
    "rosgraph_msgs/msg/Clock",
    "visualization_msgs/msg/MarkerArray",
    "diagnostic_msgs/msg/DiagnosticArray",
]
MORE_TYPES = [
    "std_msgs/msg/Empty",
    "trajectory_msgs/msg/JointTrajectory",
    "sensor_msgs/msg/CameraInfo",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
]


def _msg_file(type_name: str) -> str:
    package, namespace, name = type_name.split("/")
    path = Path(share_directory(package), namespace, name + ".msg")
    return path.read_text(encoding="utf-8")


@pytest.mark.parametrize("type_name", GRAPH_TYPES + MORE_TYPES)
def test_rosbags_parses_the_definition_to_the_installed_rihs01_hash(type_name):
    definition = full_definition(type_name)
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(definition, type_name))
    expected = type_description_hash(type_name)
    assert expected.startswith("RIHS01_") and len(expected) == 7 + 64
    assert store.hash_rihs01(type_name) == expected


@pytest.mark.parametrize("type_name", GRAPH_TYPES + MORE_TYPES)
def test_mcap_ros2_builds_a_decoder_from_the_definition(type_name):
    decoders = generate_dynamic(type_name, full_definition(type_name))
    assert type_name in decoders


def test_point_stamped_definition_is_laid_out_as_rosbag2_does():
    # Root text first; dependencies of each file in lexicographic order (rosbag2 keeps them
    # in a std::set), depth first, each preceded by "\n", 80 '=' and "MSG: pkg/Type".
    expected = _msg_file("geometry_msgs/msg/PointStamped")
    for dependency in ["geometry_msgs/Point", "std_msgs/Header", "builtin_interfaces/Time"]:
        package, name = dependency.split("/")
        expected += f"\n{DELIMITER}\nMSG: {dependency}\n" + _msg_file(f"{package}/msg/{name}")
    assert full_definition("geometry_msgs/msg/PointStamped") == expected


def test_marker_array_lists_every_nested_type_once():
    definition = full_definition("visualization_msgs/msg/MarkerArray")
    lines = definition.split("\n")
    names = [line[len("MSG: ") :] for line in lines if line.startswith("MSG: ")]
    assert len(names) == len(set(names))
    assert {"std_msgs/Header", "builtin_interfaces/Time", "visualization_msgs/Marker"} <= set(names)
    assert "builtin_interfaces/Duration" in names and "sensor_msgs/CompressedImage" in names
    separators = [i for i, line in enumerate(lines) if set(line) == {"="}]
    assert len(separators) == len(names)
    assert all(lines[i] == DELIMITER and lines[i + 1].startswith("MSG: ") for i in separators)


def test_clock_definition_has_no_comment_lines_mistaken_for_types():
    names = [
        line for line in full_definition("rosgraph_msgs/msg/Clock").split("\n") if line.startswith("MSG:")
    ]
    assert names == ["MSG: builtin_interfaces/Time"]


def test_short_names_give_the_same_text_and_results_are_cached():
    assert full_definition("sensor_msgs/JointState") == full_definition("sensor_msgs/msg/JointState")
    assert full_definition("sensor_msgs/msg/JointState") is full_definition("sensor_msgs/msg/JointState")


@pytest.mark.parametrize(
    ("type_name", "match"),
    [
        ("sensor_msgs/msg/NoSuchState", "no .msg definition for sensor_msgs/msg/NoSuchState"),
        ("not_a_package_xyz/msg/Foo", "not_a_package_xyz"),
        ("JointState", "invalid message type name"),
        ("sensor_msgs/msg/Joint State", "invalid message type name"),
    ],
)
def test_unknown_or_malformed_types_raise_bag_error(type_name, match):
    with pytest.raises(BagError, match=match) as info:
        full_definition(type_name)
    assert isinstance(info.value, ValueError) and "\n" not in str(info.value)


def _graph_messages():
    marker = Marker(ns="m", id=3, points=[Point(x=1.0), Point(y=2.0)], text="abc")
    return [
        (JointState(name=["a", "bb"], position=[1.0, 2.0]), "sensor_msgs/msg/JointState"),
        (JointState(), "sensor_msgs/msg/JointState"),
        (PointStamped(point=Point(x=0.6, y=1.15)), "geometry_msgs/msg/PointStamped"),
        (Clock(), "rosgraph_msgs/msg/Clock"),
        (MarkerArray(markers=[marker, Marker()]), "visualization_msgs/msg/MarkerArray"),
        (
            DiagnosticArray(status=[DiagnosticStatus(name="x", values=[KeyValue(key="k", value="v")])]),
            "diagnostic_msgs/msg/DiagnosticArray",
        ),
        (Empty(), "std_msgs/msg/Empty"),
        (JointTrajectoryPoint(positions=[1.0]), "trajectory_msgs/msg/JointTrajectoryPoint"),
    ]


@pytest.mark.parametrize(("message", "type_name"), _graph_messages())
def test_exact_cdr_of_rclpy_buffers_is_what_rosbags_serializes(message, type_name):
    data = serialize_message(message)
    store = get_typestore(Stores.ROS2_JAZZY)
    definition = store.get_msgdef(type_name)
    _, consumed = definition.deserialize_cdr_le(data[4:], 0, definition.cls, store)
    length = cdr_length(type_name, data)
    assert length == 4 + consumed <= len(data)
    exact = exact_cdr(type_name, data)
    decoded = store.deserialize_cdr(exact, type_name)  # strict about trailing bytes
    # Same bytes as rosbags' own serializer: cut to length and padding zeroed.
    assert store.serialize_cdr(decoded, type_name) == exact
    assert exact_cdr(type_name, serialize_message(message)) == exact


@pytest.mark.parametrize("little_endian", [True, False])
def test_cdr_length_equals_the_length_rosbags_serializes(little_endian):
    # Random JointStates and MarkerArrays: strings of every length mod 4, empty and
    # non-empty sequences, so every alignment case occurs.
    store = get_typestore(Stores.ROS2_JAZZY)
    rng = random.Random(7)
    joint_state = store.types["sensor_msgs/msg/JointState"]
    header = store.types["std_msgs/msg/Header"]
    stamp = store.types["builtin_interfaces/msg/Time"]
    for _ in range(50):
        n = rng.randrange(4)
        message = joint_state(
            header=header(stamp=stamp(sec=1, nanosec=2), frame_id="w" * rng.randrange(6)),
            name=["j" * rng.randrange(1, 6) for _ in range(n)],
            position=np.array([rng.random() for _ in range(rng.randrange(3))]),
            velocity=np.array([rng.random() for _ in range(n)]),
            effort=np.array([], dtype=float),
        )
        data = store.serialize_cdr(message, "sensor_msgs/msg/JointState", little_endian=little_endian)
        assert cdr_length("sensor_msgs/msg/JointState", data) == len(data)
    marker_array = store.types["visualization_msgs/msg/MarkerArray"]
    point = store.types["geometry_msgs/msg/Point"]
    empty = serialize_message(Marker())
    template = store.deserialize_cdr(empty[: cdr_length(MARKER, empty)], MARKER)
    for k in range(10):
        points = [point(x=float(i), y=0.0, z=0.0) for i in range(k)]
        message = marker_array(
            markers=[
                dataclasses.replace(template, ns="n" * k, points=points, text="t" * (k % 5))
                for _ in range(k % 3)
            ]
        )
        data = store.serialize_cdr(message, "visualization_msgs/msg/MarkerArray", little_endian=little_endian)
        assert cdr_length("visualization_msgs/msg/MarkerArray", data) == len(data)


def test_cdr_length_refuses_cut_off_and_non_cdr_bytes():
    data = serialize_message(JointState(name=["theta1", "phi1"], position=[1.0, 2.0]))
    exact = cdr_length("sensor_msgs/msg/JointState", data)
    for cut in (5, 12, exact - 1):
        with pytest.raises(BagError, match="ends"):
            cdr_length("sensor_msgs/msg/JointState", data[:cut])
    with pytest.raises(BagError, match="encapsulation"):
        cdr_length("sensor_msgs/msg/JointState", b"\x07\x01\x00\x00" + data[4:])


def test_measuring_is_memoized_only_for_messages_of_the_same_shape():
    """The walk is cached on (type, size, the length fields it read): a message of the same
    size whose length fields differ (names 'ab','c' vs 'a','bc'; a different frame) must be
    walked again and give its own, correct result."""
    from bringup_scripts.recording import msgdefs

    def js(names, frame=""):
        m = JointState(name=names, position=[0.5] * len(names))
        m.header.frame_id = frame
        return bytes(serialize_message(m))

    t = "sensor_msgs/msg/JointState"
    msgdefs._MEASURED.clear()
    a, b = js(["ab", "c"]), js(["a", "bc"])
    assert len(a) == len(b) and a != b
    fresh_a = msgdefs._walk_cdr(t, a)[0]
    fresh_b = msgdefs._walk_cdr(t, b)[0]
    assert exact_cdr(t, a) == exact_cdr(t, a)                       # second call from the cache
    assert msgdefs._measure(t, a) == fresh_a and msgdefs._measure(t, b) == fresh_b
    assert len(msgdefs._MEASURED[(t, len(a), a[1])]) == 2           # two shapes, two entries
    c, d = js(["abc"], "wxyz"), js(["abcdefg"], "")                 # same size, other layout
    if len(c) == len(d):
        assert msgdefs._measure(t, d) == msgdefs._walk_cdr(t, d)[0]
    for _ in range(10):                                             # bounded per key
        msgdefs._measure(t, js([random.choice("xyz") * random.randint(1, 3) for _ in range(2)]))
    assert all(len(v) <= msgdefs._MEASURED_PER_KEY for v in msgdefs._MEASURED.values())
    assert cdr_length(t, a + b"\0\0\0") == fresh_a[0]              # stray bytes: another size, walked
