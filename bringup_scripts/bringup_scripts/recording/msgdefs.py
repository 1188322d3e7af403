"""ROS 2 message definitions in the form rosbag2 stores them in a recording.

A recording carries, for every topic type, the *complete* message definition: the
type's own ``.msg`` text followed by the text of every type it uses, each preceded by a
line of 80 ``=`` and a line ``MSG: pkg/Type``. rosbag2 builds this text in
``rosbag2_cpp::LocalMessageDefinitionSource::get_full_text``; this module rebuilds it
the same way, byte for byte, from the ``.msg`` files installed in the ament share
directories, so that ``rosbags``, ``mcap-ros2-support`` and Foxglove parse it.

The module also reads the RIHS01 type hash that ``rosidl_generator_type_description``
installs next to each ``.msg`` file (the ``type_description_hash`` of a rosbag2 topic).

Nothing here imports rclpy.
"""

from __future__ import annotations

import functools
import json
import os
import re
import struct
import sys
from typing import Any

__all__ = [
    "BagError",
    "MAX_RECURSION_DEPTH",
    "cdr_length",
    "check_cdr_layout",
    "exact_cdr",
    "full_definition",
    "share_directory",
    "type_description_hash",
    "undefined_types",
]

#: Depth limit of the dependency walk, as in rosbag2
#: (``ROSBAG2_CPP_LOCAL_MESSAGE_DEFINITION_SOURCE_MAX_RECURSION_DEPTH``).
MAX_RECURSION_DEPTH = 50

_DELIMITER = "=" * 80 + "\n"

# The field-type pattern of rosbag2's MSG_FIELD_TYPE_REGEX: the first word of a line,
# optionally followed by an array suffix, then whitespace. Comment lines start with '#'
# and never match; constants match with their primitive type.
_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")

_PRIMITIVE_TYPES = frozenset(
    {
        "bool", "byte", "char", "float32", "float64", "int8", "uint8",
        "int16", "uint16", "int32", "uint32", "int64", "uint64", "string",
    }
)  # fmt: skip

_ROS_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_RE = re.compile(rf"^({_ROS_NAME})/(?:({_ROS_NAME})/)?({_ROS_NAME})$")


class BagError(ValueError):
    """A recording cannot be written or read; the message names the file and the fault.

    Defined in this lowest-level module so that :mod:`.msgdefs`, :mod:`.bag` and
    :mod:`.reader` share one error type without an import cycle; import it from
    ``bringup_scripts.recording``.
    """


def _split_type(type_name: str) -> tuple[str, str, str]:
    """Split ``pkg/msg/Type`` or ``pkg/Type`` into (package, namespace, name).

    Parameters
    ----------
    type_name : str
        ROS 2 interface name.

    Returns
    -------
    tuple of str
        Package, namespace (``"msg"`` when omitted) and type name.

    Raises
    ------
    BagError
        If the name is not of either form.
    """
    match = _TYPE_RE.match(type_name)
    if match is None:
        raise BagError(f"invalid message type name {type_name!r}: expected 'pkg/msg/Type' or 'pkg/Type'")
    package, namespace, name = match.groups()
    return package, namespace or "msg", name


@functools.lru_cache(maxsize=None)
def share_directory(package: str) -> str:
    """Return the ament share directory of a package.

    Looks the package up in the ament index (``AMENT_PREFIX_PATH``) and falls back to
    ``<sys.prefix>/share/<package>``, where the ROS 2 wheels of a virtualenv install it.

    Parameters
    ----------
    package : str
        ROS 2 package name, e.g. ``"sensor_msgs"``.

    Returns
    -------
    str
        Absolute path of the package's share directory.

    Raises
    ------
    BagError
        If the package is found in neither place.
    """
    try:
        from ament_index_python.packages import get_package_share_directory

        return get_package_share_directory(package)
    except (ImportError, LookupError, OSError, ValueError):
        pass
    fallback = os.path.join(sys.prefix, "share", package)
    if os.path.isdir(fallback):
        return fallback
    raise BagError(
        f"ROS package {package!r} not found in the ament index (AMENT_PREFIX_PATH) nor in {fallback}"
    )


@functools.lru_cache(maxsize=None)
def _load_msg(package: str, namespace: str, name: str) -> tuple[str, tuple[str, ...]]:
    """Read one ``.msg`` file and list the non-primitive types it uses.

    Parameters
    ----------
    package, namespace, name : str
        Parts of the interface name.

    Returns
    -------
    text : str
        The file's contents, unchanged (line endings included).
    dependencies : tuple of str
        ``pkg/Type`` names of the field types, sorted and unique (rosbag2 keeps them in
        a ``std::set``, so the order of the full text is lexicographic, not field order).

    Raises
    ------
    BagError
        If the file does not exist or cannot be read.
    """
    path = os.path.join(share_directory(package), namespace, name + ".msg")
    try:
        with open(path, encoding="utf-8", newline="") as handle:
            text = handle.read()
    except OSError as exc:
        raise BagError(
            f"no .msg definition for {package}/{namespace}/{name}: {path}: {exc.strerror}"
        ) from None
    dependencies = set()
    for match in _FIELD_TYPE_RE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVE_TYPES:
            continue
        dependencies.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return text, tuple(sorted(dependencies))


@functools.lru_cache(maxsize=None)
def full_definition(type_name: str) -> str:
    """Return the complete ``ros2msg`` definition of a message type, as rosbag2 writes it.

    The text is the type's ``.msg`` file, then, for each type it depends on (depth
    first, each type once, dependencies of one file in lexicographic order), a newline,
    80 ``=`` characters, a line ``MSG: pkg/Type`` and that type's ``.msg`` file.

    Parameters
    ----------
    type_name : str
        Interface name, ``"sensor_msgs/msg/JointState"`` (or ``"sensor_msgs/JointState"``).

    Returns
    -------
    str
        The schema data for an MCAP schema record with encoding ``"ros2msg"``.

    Raises
    ------
    BagError
        If the name is malformed, a ``.msg`` file is missing, or the nesting exceeds
        :data:`MAX_RECURSION_DEPTH`.

    Notes
    -----
    Results are cached per name. Types defined only in ``.idl`` (rosbag2 then falls back
    to ``ros2idl``) are not supported.

    References
    ----------
    rosbag2 ``docs/message_definition_encoding.md``, and
    ``rosbag2_cpp/src/rosbag2_cpp/message_definitions/local_message_definition_source.cpp``.
    """
    seen: set[str] = set()

    def append_recursive(name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f"reached max recursion depth resolving the definition of {type_name}")
        text, dependencies = _load_msg(*_split_type(name))
        parts = [text]
        for dependency in dependencies:
            if dependency not in seen:
                seen.add(dependency)
                parts.append("\n" + _DELIMITER + "MSG: " + dependency + "\n")
                parts.append(append_recursive(dependency, depth - 1))
        return "".join(parts)

    return append_recursive(type_name, MAX_RECURSION_DEPTH)


@functools.lru_cache(maxsize=None)
def type_description_hash(type_name: str) -> str:
    """Return the RIHS01 type hash of a message type, or ``""`` if none is installed.

    The hash is read from the ``<Type>.json`` file that ``rosidl_generator_type_description``
    installs beside ``<Type>.msg``; rosbag2 records it as ``type_description_hash``.

    Parameters
    ----------
    type_name : str
        Interface name, ``"sensor_msgs/msg/JointState"``.

    Returns
    -------
    str
        ``"RIHS01_<64 hex digits>"``, or ``""`` when the JSON file is missing or unreadable
        (rosbag2 readers accept an empty hash).

    Raises
    ------
    BagError
        If the name is malformed or its package is not installed.
    """
    package, namespace, name = _split_type(type_name)
    path = os.path.join(share_directory(package), namespace, name + ".json")
    full_name = f"{package}/{namespace}/{name}"
    try:
        with open(path, encoding="utf-8") as handle:
            hashes = json.load(handle)["type_hashes"]
        return next(str(item["hash_string"]) for item in hashes if item["type_name"] == full_name)
    except (OSError, ValueError, KeyError, TypeError, StopIteration):
        return ""


# ---------------------------------------------------------------------------- CDR extent
# Sizes of the primitive types in (XCDR1) CDR; each is aligned to its own size, counted
# from the end of the 4-byte encapsulation header.
_PRIMITIVE_SIZES = {
    "bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
    "int32": 4, "uint32": 4, "float32": 4, "int64": 8, "uint64": 8, "float64": 8,
}  # fmt: skip
_STRING = 0  # field kinds of a layout
_PRIMITIVE = 1
_MESSAGE = 2
_SEQUENCE = -1  # array "count" of an unbounded or bounded sequence
_CONSTANT_RE = re.compile(r"^\S+\s+\w+\s*=")
_BASE_TYPE_RE = re.compile(r"^([a-zA-Z0-9_/]+)(?:<=\d+)?(?:\[(<=)?(\d*)\])?$")


def _parse_fields(text: str, package: str, where: str) -> list[tuple[int, Any, int | None]]:
    """Fields of one ``.msg`` text: one (kind, size or ``pkg/Type``, count) per field.

    ``count`` is None for a single value, :data:`_SEQUENCE` for a sequence (a uint32
    element count comes first) and N for a fixed array of N elements. Constants and
    comments are skipped; a type without package is in ``package``.
    """
    fields: list[tuple[int, Any, int | None]] = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or _CONSTANT_RE.match(line):
            continue
        match = _BASE_TYPE_RE.match(line.split()[0])
        if match is None:
            raise BagError(f"{where}: cannot parse field line {line!r}")
        base, bounded, size = match.groups()
        if size is None:
            count: int | None = None
        elif bounded or not size:
            count = _SEQUENCE
        else:
            count = int(size)
        if base == "string":
            fields.append((_STRING, 0, count))
        elif base in _PRIMITIVE_SIZES:
            fields.append((_PRIMITIVE, _PRIMITIVE_SIZES[base], count))
        elif base == "wstring":
            raise BagError(f"{where}: wstring fields are not supported (nor by mcap-ros2-support)")
        else:
            nested = base if "/" in base else f"{package}/{base}"
            fields.append((_MESSAGE, nested, count))
    if not fields:
        # rosidl gives an empty message one uint8 member (structure_needs_at_least_one_member).
        fields.append((_PRIMITIVE, 1, None))
    return fields


@functools.lru_cache(maxsize=None)
def _layout(type_name: str) -> tuple[tuple[int, Any, int | None], ...]:
    """CDR layout of an installed message type (see :func:`_parse_fields`)."""
    package, namespace, name = _split_type(type_name)
    text, _ = _load_msg(package, namespace, name)
    fields = _parse_fields(text, package, type_name)
    for kind, nested, _ in fields:
        if kind == _MESSAGE:
            _layout(nested)  # resolve (and check) nested types now, not mid-message
    return tuple(fields)


def _short(type_name: str) -> str:
    """``pkg/msg/Type`` -> ``pkg/Type``, the form .msg fields and ``MSG:`` lines use."""
    parts = type_name.split("/")
    return f"{parts[0]}/{parts[-1]}" if len(parts) == 3 and parts[1] == "msg" else type_name


def undefined_types(type_name: str, definition: str) -> list[str]:
    """List the field types a complete ``ros2msg`` definition uses but does not contain.

    Parameters
    ----------
    type_name : str
        Root type of the definition (an MCAP schema name).
    definition : str
        Concatenated definition, as :func:`full_definition` makes it.

    Returns
    -------
    list of str
        ``pkg/Type`` names used by a field and defined in no section; empty when the
        definition is complete.

    Raises
    ------
    BagError
        If a section has no ``MSG:`` line or a field line cannot be parsed.
    """
    sections = re.split(r"^=+[ \t]*\r?\n", definition, flags=re.MULTILINE)
    texts = {_short(type_name): sections[0]}
    for section in sections[1:]:
        head, _, body = section.lstrip("\r\n").partition("\n")
        if not head.startswith("MSG:"):
            raise BagError(f"{type_name}: definition section without a 'MSG: pkg/Type' line")
        texts[_short(head[len("MSG:") :].strip())] = body
    missing: list[str] = []
    for name, text in texts.items():
        for kind, nested, _ in _parse_fields(text, name.split("/")[0], type_name):
            if kind == _MESSAGE and _short(nested) not in texts and nested not in missing:
                missing.append(nested)
    return missing


def check_cdr_layout(type_name: str) -> None:
    """Check that :func:`cdr_length` can measure messages of a type.

    Parameters
    ----------
    type_name : str
        Message type, ``"sensor_msgs/msg/JointState"``.

    Raises
    ------
    BagError
        If a ``.msg`` file is missing or unparsable, or the type has ``wstring`` fields
        (which neither this module nor ``mcap-ros2-support`` handles).
    """
    _layout(_canonical(type_name))


#: (type, length, endianness) -> [(the length fields the walk read as (offset, value), result)]:
#: the walk's path depends only on the data's size and the values of the length fields it
#: reads, so a message of the same size with the same values there has the same result.
#: A recorder at 1 kHz sees the same few shapes over and over; checking ~10 length fields
#: costs a fraction of the walk.
_MEASURED: dict[tuple[str, int, int], list[tuple[tuple[tuple[int, int], ...], tuple]]] = {}
_MEASURED_PER_KEY = 4


def _measure(type_name: str, data: bytes) -> tuple[int, list[tuple[int, int]]]:
    """Walk a CDR serialization: its length and its alignment gaps as (start, size)."""
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        raise BagError(f"{type_name}: not a plain CDR encapsulation header: {bytes(data[:4])!r}")
    key = (type_name, len(data), data[1])
    known = _MEASURED.get(key)
    if known:
        unpack = (_UINT32_LE if data[1] else _UINT32_BE).unpack_from
        for trace, result in known:
            if all(unpack(data, 4 + offset)[0] == value for offset, value in trace):
                return result
    result, trace = _walk_cdr(type_name, data)
    entries = _MEASURED.setdefault(key, [])
    if len(entries) >= _MEASURED_PER_KEY:
        entries.pop(0)
    entries.append((trace, result))
    return result


_UINT32_LE, _UINT32_BE = struct.Struct("<I"), struct.Struct(">I")


def _walk_cdr(type_name: str, data: bytes) -> tuple[tuple, tuple[tuple[int, int], ...]]:
    """:func:`_measure` by walking the layout: ((length, gaps), the length fields read)."""
    uint32 = struct.Struct("<I" if data[1] else ">I")
    body = memoryview(data)[4:]
    size = len(body)
    gaps: list[tuple[int, int]] = []
    reads: list[tuple[int, int]] = []

    def align(offset: int, alignment: int) -> int:
        pad = -offset % alignment
        if pad:
            gaps.append((4 + offset, pad))
        return offset + pad

    def count_at(offset: int) -> tuple[int, int]:
        offset = align(offset, 4)
        if offset + 4 > size:
            raise BagError(f"{type_name}: CDR data ends at byte {size + 4} inside a length field")
        value = uint32.unpack_from(body, offset)[0]
        reads.append((offset, value))
        return value, offset + 4

    def walk(layout: tuple[tuple[int, Any, int | None], ...], offset: int) -> int:
        for kind, arg, count in layout:
            if count is None:
                n = 1
            elif count == _SEQUENCE:
                n, offset = count_at(offset)
            else:
                n = count
            if kind == _PRIMITIVE:
                if n:  # Fast CDR aligns an array only when it has elements
                    offset = align(offset, arg) + n * arg
            elif kind == _STRING:
                for _ in range(n):
                    length, offset = count_at(offset)
                    offset += length
            else:
                nested = _layout(arg)
                for _ in range(n):
                    offset = walk(nested, offset)
            if offset > size:
                raise BagError(f"{type_name}: CDR data ends at byte {size + 4}, before the message")
        return offset

    length = 4 + walk(_layout(_canonical(type_name)), 0)
    return (length, tuple(gaps)), tuple(reads)


def cdr_length(type_name: str, data: bytes) -> int:
    """Return the length in bytes of the CDR serialization at the start of ``data``.

    Parameters
    ----------
    type_name : str
        Message type of the serialization, ``"sensor_msgs/msg/JointState"``.
    data : bytes
        CDR bytes: a 4-byte encapsulation header (``00 01`` little endian or ``00 00``
        big endian, then 2 option bytes) and the XCDR1 body, which aligns each primitive
        to its size counted from the end of the header.

    Returns
    -------
    int
        Header plus body length; ``data[:cdr_length(...)]`` is the whole message.

    Raises
    ------
    BagError
        If the header is not plain CDR, the bytes end before the message does, or the
        type cannot be laid out (unknown type, ``wstring`` fields).
    """
    return _measure(type_name, data)[0]


def exact_cdr(type_name: str, data: bytes) -> bytes:
    """Return ``data`` cut to its CDR message, with the alignment padding set to zero.

    rmw_fastrtps on Jazzy (``rclpy.serialization.serialize_message``) returns its
    *estimated* size and leaves padding bytes uninitialised, so the buffer can end in
    stray bytes that strict readers (``rosbags``) reject, and the same message gives
    different bytes each time. The result is the exact payload, the same for equal
    messages (rosbags serializes identical bytes).

    Parameters
    ----------
    type_name : str
        Message type of the serialization.
    data : bytes
        CDR bytes, as for :func:`cdr_length`.

    Returns
    -------
    bytes
        The exact, deterministic serialization.

    Raises
    ------
    BagError
        As :func:`cdr_length`.
    """
    length, gaps = _measure(type_name, data)
    out = bytearray(data[:length])
    for start, pad in gaps:
        out[start : start + pad] = bytes(pad)
    return bytes(out)


def _canonical(type_name: str) -> str:
    package, namespace, name = _split_type(type_name)
    return f"{package}/{namespace}/{name}"


def message_class(type_name: str):
    """The Python message class of a ROS type name (``sensor_msgs/msg/JointState``); ImportError or
    AttributeError if it is not installed."""
    import importlib

    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)
