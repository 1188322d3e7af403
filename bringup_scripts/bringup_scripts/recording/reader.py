"""Read rosbag2 MCAP recordings, decoding messages with ``mcap-ros2-support``.

:class:`BagReader` opens a bag directory (``metadata.yaml`` + ``*.mcap``) or a single
``.mcap`` file. Every fault is a :class:`~bringup_scripts.recording.msgdefs.BagError` whose
one-line message names the file and what is wrong; nothing from inside ``mcap`` escapes.

A file without footer (its writer was killed) is read in non-seeking mode up to the last
complete record; ``truncated`` is then True and ``warning`` says how far the file could
be read. Only a record that extends past the end of the file counts as truncation: bad
bytes inside the file (a checksum mismatch, an unparsable record) raise ``BagError``.
"""

from __future__ import annotations

import io
import os
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path, PurePath
from typing import Any, BinaryIO, NamedTuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import breakup_chunk
from mcap_ros2.decoder import DecoderFactory

from bringup_scripts.recording.msgdefs import BagError, undefined_types

__all__ = ["BagMessage", "BagReader", "TopicInfo", "Scan", "opcode_name"]

_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_SIZE = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, crc
_RECORD_HEAD = struct.Struct("<BQ")


class TopicInfo(NamedTuple):
    """One topic of a recording."""

    type_name: str
    """Message type, e.g. ``"sensor_msgs/msg/JointState"``."""
    count: int
    """Messages readable in the file(s)."""


class BagMessage(NamedTuple):
    """One recorded message; unpacks as ``topic, type_name, log_time_ns, message``."""

    topic: str
    type_name: str
    log_time_ns: int
    message: Any
    """Decoded message (attribute access like an rclpy message), or CDR bytes with ``raw=True``."""


def opcode_name(opcode: int) -> str:
    """An MCAP record opcode as its name (for messages)."""
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"opcode 0x{opcode:02x}"


def _describe(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _open_mcap(path: Path) -> tuple[BinaryIO, int]:
    """An MCAP file opened for reading with its size, its leading magic checked (BagError)."""
    try:
        handle = open(path, "rb")
    except OSError as exc:
        raise BagError(f"{path}: cannot open: {exc.strerror}") from None
    try:
        size = os.fstat(handle.fileno()).st_size
        _check_magic(path, handle, size)
    except BaseException:
        handle.close()
        raise
    return handle, size


def _check_magic(path: Path, handle: io.BufferedReader, size: int) -> None:
    """Raise BagError unless the file starts with the MCAP magic."""
    head = handle.read(len(_MAGIC))
    if size == 0:
        raise BagError(f"{path}: file is empty (the writer was killed before it wrote anything)")
    if head != _MAGIC:
        if len(head) < len(_MAGIC) and _MAGIC.startswith(head):
            raise BagError(f"{path}: truncated inside the MCAP magic ({size} bytes); nothing to read")
        raise BagError(f"{path}: not an MCAP file (bad magic {head[:8]!r})")


def _has_footer(handle: io.BufferedReader, size: int) -> bool:
    """True if the file ends with a Footer record and the closing magic."""
    if size < 2 * len(_MAGIC) + _FOOTER_SIZE:
        return False
    handle.seek(size - _FOOTER_SIZE - len(_MAGIC))
    tail = handle.read(_FOOTER_SIZE + len(_MAGIC))
    opcode, length = _RECORD_HEAD.unpack_from(tail)
    return tail[-len(_MAGIC) :] == _MAGIC and opcode == Opcode.FOOTER and length == 20


class Scan:
    """Linear pass over an MCAP file's records that tolerates a cut-off end.

    Iterating yields ``(schemas, channels, message)`` for every complete message, where
    ``schemas`` and ``channels`` map ids to the records seen so far. After iteration,
    ``truncated_at`` is None if a footer was reached, else the byte offset where
    readable data ends, and ``reason`` says why reading stopped.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.truncated_at: int | None = None
        self.reason = ""
        self.profile: str | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}

    def __iter__(self) -> Iterator[tuple[dict[int, Schema], dict[int, Channel], Message]]:
        path = self.path
        schemas = self.schemas = {}
        channels = self.channels = {}
        handle, size = _open_mcap(path)
        try:
            position = len(_MAGIC)
            while True:
                head = handle.read(_RECORD_HEAD.size)
                if len(head) < _RECORD_HEAD.size:
                    self.truncated_at = position
                    self.reason = (
                        "the file ends without footer" if not head else "the file ends inside a record"
                    )
                    return
                opcode, length = _RECORD_HEAD.unpack(head)
                if length > size - position - _RECORD_HEAD.size:
                    self.truncated_at = position
                    self.reason = (
                        f"the {opcode_name(opcode)} record at byte {position} "
                        f"needs {length} bytes, "
                        f"only {size - position - _RECORD_HEAD.size} remain"
                    )
                    return
                body = handle.read(length)
                try:
                    records = self._parse(opcode, body)
                except Exception as exc:  # every parse fault of a complete record is corruption
                    raise BagError(
                        f"{path}: corrupt {opcode_name(opcode)} record at byte {position}: {_describe(exc)}"
                    ) from None
                position += _RECORD_HEAD.size + length
                for record in records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        if record.schema_id and record.schema_id not in schemas:
                            raise BagError(
                                f"{path}: channel {record.topic} refers to missing schema {record.schema_id}"
                            )
                        channels[record.id] = record
                    elif isinstance(record, Message):
                        if record.channel_id not in channels:
                            raise BagError(
                                f"{path}: message at byte {position} refers to "
                                f"missing channel {record.channel_id}"
                            )
                        yield schemas, channels, record
                    elif isinstance(record, Footer):
                        return
        finally:
            handle.close()

    def _parse(self, opcode: int, body: bytes) -> list[Any]:
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == Opcode.HEADER:
            self.profile = stream.read_prefixed_string()
            return []
        if opcode == Opcode.SCHEMA:
            return [Schema.read(stream)]
        if opcode == Opcode.CHANNEL:
            return [Channel.read(stream)]
        if opcode == Opcode.MESSAGE:
            return [Message.read(stream, len(body))]
        if opcode == Opcode.CHUNK:
            return breakup_chunk(Chunk.read(stream), validate_crc=True)
        if opcode == Opcode.FOOTER:
            return [Footer.read(stream)]
        return []  # indexes, statistics, metadata, attachments: not needed to read messages


class _BadMetadata(Exception):
    """What is wrong with a metadata.yaml (the text of the one line)."""


def _metadata_yaml(path: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a metadata.yaml; _BadMetadata says why not."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise _BadMetadata(f"unreadable ({getattr(exc, 'strerror', None) or _describe(exc)})") from None
    if not text.strip():
        raise _BadMetadata("is empty")
    return _information(text)


def _information(text: str) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` of a YAML text (metadata.yaml, or a metadata record's
    ``serialized_metadata``, which rosbag2 writes with or without that top-level key)."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise _BadMetadata(f"is not YAML{where} ({getattr(exc, 'problem', None) or 'unparsable'})") from None
    if isinstance(doc, dict) and isinstance(doc.get("rosbag2_bagfile_information"), dict):
        return doc["rosbag2_bagfile_information"]
    if isinstance(doc, dict) and "topics_with_message_count" in doc:
        return doc
    raise _BadMetadata("has no rosbag2_bagfile_information mapping "
                       f"(found {type(doc).__name__ if not isinstance(doc, dict) else sorted(doc)[:5]})")


def _metadata_record(path: Path) -> dict[str, Any] | None:
    """The rosbag2 metadata record of an indexed MCAP file (``rosbag2`` /
    ``serialized_metadata``), None when it has none or it does not read."""
    try:
        with open(path, "rb") as handle:
            for record in SeekingReader(handle, validate_crcs=True).iter_metadata():
                if record.name == "rosbag2" and "serialized_metadata" in record.metadata:
                    return _information(record.metadata["serialized_metadata"])
    except (_BadMetadata, Exception):  # noqa: BLE001  (a record that does not read: as if absent)
        return None
    return None


class _File:
    """What the reader knows about one MCAP file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.indexed = False
        self.truncated_reason: str | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.counts: dict[int, int] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.decoders: dict[int, Any] = {}
        self.scanned_messages = 0


class BagReader:
    """Read a rosbag2 MCAP recording.

    Parameters
    ----------
    path : str or os.PathLike
        A bag directory (with or without ``metadata.yaml``) or a ``.mcap`` file.

    Attributes
    ----------
    files : list of pathlib.Path
        The MCAP files, in reading order.
    metadata : dict or None
        The ``rosbag2_bagfile_information`` of ``metadata.yaml``; without one (a bare ``.mcap``
        path, a missing metadata.yaml), that of the ``rosbag2`` metadata record the writer
        stores in a finished MCAP file; None if neither exists.
    metadata_source : str or None
        Where ``metadata`` was read from.
    truncated : bool
        True if a file has no footer (writer killed); its complete records were read.
    warning : str or None
        One line per problem that did not prevent reading (truncation, metadata.yaml
        counts that differ from the file), else None.

    Raises
    ------
    BagError
        Missing path, no MCAP file, not an MCAP file, corrupt index or records, a
        channel whose schema is missing, not ``ros2msg`` or unparsable, or whose
        message encoding is not ``cdr``; a damaged or empty metadata.yaml in a directory
        whose MCAP files carry no rosbag2 metadata record.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.metadata: dict[str, Any] | None = None
        self.metadata_source: str | None = None
        self.metadata_problem: str | None = None
        warnings: list[str] = []
        self.files = self._find_files(warnings)
        self._files = [self._open(file) for file in self.files]
        if self.metadata is None:
            self._metadata_from_files(warnings)
        for file in self._files:
            if file.truncated_reason is not None:
                warnings.append(
                    f"{file.path}: truncated ({file.truncated_reason}); "
                    f"read {file.scanned_messages} messages in non-seeking mode"
                )
        self.truncated = any(file.truncated_reason is not None for file in self._files)
        self._topics = self._collect_topics()
        self._check_metadata_counts(warnings)
        self.warning: str | None = "\n".join(warnings) if warnings else None

    # ------------------------------------------------------------------ opening
    def _find_files(self, warnings: list[str]) -> list[Path]:
        path = self.path
        if not path.exists():
            raise BagError(f"{path}: no such bag directory or MCAP file")
        if path.is_file():
            return [path]
        if not path.is_dir():
            raise BagError(f"{path}: neither a directory nor a file")
        metadata_path = path / "metadata.yaml"
        if metadata_path.exists():
            try:
                information = _metadata_yaml(metadata_path)
                storage = information.get("storage_identifier", "mcap")
                names = [PurePath(str(name)).name for name in information.get("relative_file_paths") or []]
            except _BadMetadata as exc:
                self.metadata_problem = f"{metadata_path}: {exc}"
            else:
                if storage != "mcap":
                    raise BagError(f"{metadata_path}: storage {storage!r} is not supported, only 'mcap'")
                if information.get("compression_mode", "") not in ("", "none", "None", None):
                    raise BagError(
                        f"{metadata_path}: rosbag2 file/message compression "
                        f"({information.get('compression_mode')}) is not supported"
                    )
                missing = [name for name in names if not (path / name).is_file()]
                if missing:
                    raise BagError(f"{metadata_path}: lists {missing} but they are not in {path}")
                self.metadata = information
                self.metadata_source = str(metadata_path)
                if names:
                    return [path / name for name in names]
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise BagError(f"{path}: no .mcap file in the bag directory")
        return files

    def _metadata_from_files(self, warnings: list[str]) -> None:
        """Without a readable metadata.yaml: the ``rosbag2`` metadata record the writer (rosbag2,
        BagWriter) stores in each finished MCAP file. A bag directory whose metadata.yaml is
        damaged and whose files carry no such record is refused (BagError, one line)."""
        for file in self._files:
            information = _metadata_record(file.path) if file.indexed else None
            if information is not None:
                self.metadata, self.metadata_source = information, f"{file.path} (rosbag2 metadata record)"
                if self.metadata_problem:
                    warnings.append(f"{self.metadata_problem}; read the rosbag2 metadata record of "
                                    f"{file.path.name} instead")
                return
        if self.metadata_problem:
            raise BagError(f"{self.metadata_problem}, and {', '.join(f.path.name for f in self._files)} "
                           "carries no rosbag2 metadata record to read instead (a writer that was killed "
                           "never wrote one); `pkm salvage` rebuilds the recording from its messages")

    def _open(self, path: Path) -> _File:
        file = _File(path)
        handle, size = _open_mcap(path)
        try:
            if _has_footer(handle, size):
                handle.seek(0)
                try:
                    summary = SeekingReader(handle, validate_crcs=True).get_summary()
                except Exception as exc:
                    raise BagError(f"{path}: corrupt MCAP summary: {_describe(exc)}") from None
                if summary is not None and summary.statistics is not None:
                    file.indexed = True
                    file.schemas = dict(summary.schemas)
                    file.channels = dict(summary.channels)
                    file.counts = dict(summary.statistics.channel_message_counts)
                    if summary.statistics.message_count:
                        file.start_ns = summary.statistics.message_start_time
                        file.end_ns = summary.statistics.message_end_time
        finally:
            handle.close()
        if not file.indexed:
            self._scan_counts(file)
        self._make_decoders(file)
        return file

    def _scan_counts(self, file: _File) -> None:
        """Fill a file's channels and counts by reading it linearly."""
        scan = Scan(file.path)
        for _, _, message in scan:
            file.counts[message.channel_id] = file.counts.get(message.channel_id, 0) + 1
            file.scanned_messages += 1
            time = message.log_time
            file.start_ns = time if file.start_ns is None else min(file.start_ns, time)
            file.end_ns = time if file.end_ns is None else max(file.end_ns, time)
        file.schemas = dict(scan.schemas)
        file.channels = dict(scan.channels)
        if scan.truncated_at is not None:
            file.truncated_reason = f"{scan.reason}; readable up to byte {scan.truncated_at}"

    def _make_decoders(self, file: _File) -> None:
        factory = DecoderFactory()
        for channel in file.channels.values():
            where = f"{file.path}: topic {channel.topic}"
            schema = file.schemas.get(channel.schema_id)
            if schema is None:
                raise BagError(f"{where} has no schema (id {channel.schema_id}); cannot decode it")
            if channel.message_encoding != "cdr":
                raise BagError(f"{where}: message encoding {channel.message_encoding!r} is not 'cdr'")
            if schema.encoding != "ros2msg":
                raise BagError(
                    f"{where}: schema {schema.name!r} has encoding {schema.encoding!r}; "
                    "only 'ros2msg' is supported"
                )
            try:
                missing = undefined_types(schema.name, schema.data.decode("utf-8"))
                decoder = factory.decoder_for("cdr", schema)
            except Exception as exc:
                raise BagError(
                    f"{where}: unknown or unparsable schema {schema.name!r}: {_describe(exc)}"
                ) from None
            if missing:
                raise BagError(f"{where}: schema {schema.name!r} uses types it does not define: {missing}")
            if decoder is None:
                raise BagError(f"{where}: no decoder for schema {schema.name!r}")
            file.decoders[channel.id] = decoder

    def _collect_topics(self) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        for file in self._files:
            for channel_id, channel in file.channels.items():
                type_name = file.schemas[channel.schema_id].name
                count = file.counts.get(channel_id, 0)
                known = topics.get(channel.topic)
                if known is not None and known.type_name != type_name:
                    raise BagError(
                        f"{file.path}: topic {channel.topic} is recorded as both "
                        f"{known.type_name} and {type_name}"
                    )
                topics[channel.topic] = TopicInfo(type_name, count + (known.count if known else 0))
        return topics

    def _check_metadata_counts(self, warnings: list[str]) -> None:
        if self.metadata is None:
            return
        try:
            listed = {
                item["topic_metadata"]["name"]: int(item["message_count"])
                for item in self.metadata["topics_with_message_count"]
            }
        except (KeyError, TypeError, ValueError) as exc:
            warnings.append(
                f"{self.path / 'metadata.yaml'}: bad topics_with_message_count ({_describe(exc)})"
            )
            return
        differ = [
            f"{name} {listed.get(name, 0)} vs {info.count}"
            for name, info in sorted(self._topics.items())
            if listed.get(name, 0) != info.count
        ]
        if differ:
            warnings.append(
                f"{self.path / 'metadata.yaml'}: message counts differ from the MCAP file "
                f"(metadata vs file: {', '.join(differ)}); recover() rewrites them"
            )

    # --------------------------------------------------------------- properties
    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Topic name -> (type name, message count), in the order the topics appear."""
        return dict(self._topics)

    @property
    def message_count(self) -> int:
        """Total number of readable messages."""
        return sum(info.count for info in self._topics.values())

    @property
    def start_ns(self) -> int | None:
        """Earliest log time in ns, None for an empty bag."""
        times = [file.start_ns for file in self._files if file.start_ns is not None]
        return min(times) if times else None

    @property
    def end_ns(self) -> int | None:
        """Latest log time in ns (inclusive), None for an empty bag."""
        times = [file.end_ns for file in self._files if file.end_ns is not None]
        return max(times) if times else None

    # ----------------------------------------------------------------- messages
    def messages(
        self, topics: str | Iterable[str] | None = None, *, raw: bool = False
    ) -> Iterator[BagMessage]:
        """Iterate over the recorded messages.

        Parameters
        ----------
        topics : str or iterable of str, optional
            Only these topics; all when None.
        raw : bool
            Yield the CDR bytes instead of decoded messages (e.g. for
            ``rclpy.serialization.deserialize_message`` when replaying).

        Yields
        ------
        BagMessage
            ``(topic, type_name, log_time_ns, message)``; in log-time order within a complete
            file, in file order (the write order) within a truncated one; files one after
            another.

        Raises
        ------
        BagError
            An unknown topic name, or corrupt data met while reading.
        """
        wanted: set[str] | None
        if topics is None:
            wanted = None
        else:
            wanted = {topics} if isinstance(topics, str) else set(topics)
            unknown = sorted(wanted - set(self._topics))
            if unknown:
                raise BagError(f"{self.path}: no topic {unknown} in the bag; it has {sorted(self._topics)}")
        for file in self._files:
            for channel, message in self._file_messages(file, wanted):
                type_name = file.schemas[channel.schema_id].name
                if raw:
                    yield BagMessage(channel.topic, type_name, message.log_time, message.data)
                    continue
                try:
                    decoded = file.decoders[channel.id](message.data)
                except Exception as exc:
                    raise BagError(
                        f"{file.path}: cannot decode the {type_name} message on {channel.topic} "
                        f"at {message.log_time} ns: {_describe(exc)}"
                    ) from None
                yield BagMessage(channel.topic, type_name, message.log_time, decoded)

    def _file_messages(self, file: _File, wanted: set[str] | None) -> Iterator[tuple[Channel, Message]]:
        if not file.indexed:
            limit = file.scanned_messages
            for count, (_, channels, message) in enumerate(Scan(file.path), start=1):
                if count > limit:  # the file grew since it was opened
                    return
                channel = channels[message.channel_id]
                if wanted is None or channel.topic in wanted:
                    yield channel, message
            return
        try:
            handle = open(file.path, "rb")
        except OSError as exc:
            raise BagError(f"{file.path}: cannot open: {exc.strerror}") from None
        try:
            iterator = SeekingReader(handle, validate_crcs=True).iter_messages(
                topics=None if wanted is None else sorted(wanted), log_time_order=True
            )
            while True:
                try:
                    _, channel, message = next(iterator)
                except StopIteration:
                    return
                except Exception as exc:
                    raise BagError(f"{file.path}: corrupt MCAP data: {_describe(exc)}") from None
                yield channel, message
        finally:
            handle.close()

    def __repr__(self) -> str:
        state = ", truncated" if self.truncated else ""
        counts = f"{len(self._topics)} topics, {self.message_count} messages{state}"
        return f"BagReader({str(self.path)!r}, {counts})"
