"""Write rosbag2-compatible recordings (a directory with ``metadata.yaml`` and one MCAP file).

The writer needs no ROS graph and imports rclpy only when it is handed an rclpy message
to serialize; it also accepts already-serialized CDR bytes. The layout is what
``ros2 bag record -s mcap`` writes on Jazzy::

    <directory>/
        metadata.yaml              rosbag2_bagfile_information, version 9
        <directory name>_0.mcap    profile "ros2", ros2msg schemas, cdr channels

Payloads go through :func:`~bringup_scripts.recording.msgdefs.exact_cdr`: rclpy's
``serialize_message`` on Jazzy returns a buffer with stray bytes after the message (and
uninitialised padding), which ``rosbags`` rejects; the recorded bytes are the exact
message, identical for identical messages.

Crash behaviour
---------------
* ``finish()`` (also run by the context manager and by the handlers of
  :func:`install_signal_handlers`) writes the MCAP summary and footer, fsyncs, then
  replaces ``metadata.yaml`` atomically (temporary file + ``os.replace``). Per-topic
  counts are exact: a signal that arrives while a message is being written is handled
  after that write completes.
* Without those handlers a ``KeyboardInterrupt`` can land anywhere, also inside the
  ``mcap`` library in the middle of a write; the context manager still finishes the
  file, but the interrupted message may be lost or the last chunk damaged. Use
  :func:`install_signal_handlers` in scripts; in a node, finish in ``main()``'s
  ``finally`` (rclpy handles SIGINT itself).
* Every ``checkpoint_period_s`` seconds or ``checkpoint_messages`` messages the writer
  closes the current MCAP chunk, hands it to the operating system (no fsync) and
  atomically rewrites ``metadata.yaml`` with the counts of the messages now in the file.
* After SIGKILL the MCAP file has no summary and no footer; ``metadata.yaml`` is that of
  the last checkpoint, so its counts are a lower bound of what the file holds (chunks
  completed after it are in the file too; the chunk being filled is lost). ``rosbags``
  refuses such a file; :class:`~bringup_scripts.recording.reader.BagReader` reads every
  complete record in non-seeking mode and reports ``truncated``; :func:`recover`
  rewrites the MCAP with summary and footer and the metadata with the true counts,
  after which every reader accepts the bag. A power cut can lose what the operating
  system had not yet written back since the last fsync.
"""

from __future__ import annotations

import contextlib
import operator
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

from mcap.writer import CompressionType, Writer

from bringup_scripts.recording.metadata import (DEFAULT_QOS, INT64_MAX, LIBRARY, METADATA_VERSION,
                                                bag_information, canonical_type, dump_yaml, qos_profiles,
                                                write_metadata)
from bringup_scripts.recording.msgdefs import (BagError, check_cdr_layout, exact_cdr, full_definition,
                                               type_description_hash)

__all__ = [
    "BagError",
    "BagWriteError",
    "BagWriter",
    "DEFAULT_QOS",
    "METADATA_VERSION",
    "install_signal_handlers",
]


_COMPRESSION = {
    None: CompressionType.NONE,
    "none": CompressionType.NONE,
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
}


class BagWriteError(BagError):
    """The file could not be written (a full disk: ENOSPC, an I/O error): the recording was
    ended at its last checkpoint, a valid file (see :meth:`BagWriter.fail`)."""


#: Data End (opcode 0x0F, data section CRC 0 = not computed), Footer (opcode 0x02: no
#: summary) and the closing magic: what ends an MCAP file without a summary section.
_END_WITHOUT_SUMMARY = (bytes([0x0F]) + (4).to_bytes(8, "little") + bytes(4)
                        + bytes([0x02]) + (20).to_bytes(8, "little") + bytes(20) + b"\x89MCAP0\r\n")


class _Sink:
    """The MCAP file, unbuffered: mcap's Writer hands it whole records (a chunk at a time),
    and every write either completes or raises OSError, with no buffer left behind it, so a
    failed file can be cut back to its last checkpoint."""

    def __init__(self, raw) -> None:
        self.raw = raw

    def write(self, data) -> int:
        view, done = memoryview(data), 0
        while done < len(view):
            done += self.raw.write(view[done:])
        return done

    def tell(self) -> int:
        return self.raw.tell()

    def flush(self) -> None:
        pass

    def fileno(self) -> int:
        return self.raw.fileno()

    def close(self) -> None:
        self.raw.close()


class _Topic:
    """Book-keeping of one recorded topic."""

    __slots__ = (
        "name",
        "type_name",
        "profiles",
        "type_hash",
        "channel_id",
        "count",
        "module",
        "cls",
    )

    def __init__(self, name: str, type_name: str, profiles: list[dict[str, Any]], type_hash: str) -> None:
        self.name = name
        self.type_name = type_name
        self.profiles = profiles
        self.type_hash = type_hash
        self.channel_id = 0
        self.count = 0
        package, _, cls = type_name.split("/")
        self.module = f"{package}.msg"
        self.cls = cls


class BagWriter:
    """Write a rosbag2 recording (metadata.yaml + MCAP) from rclpy messages or CDR bytes.

    Parameters
    ----------
    directory : str or os.PathLike
        Bag directory to create. It may exist if it is empty; an existing non-empty
        directory or a file is refused, never overwritten.
    compression : {None, "zstd", "lz4"}
        MCAP chunk compression (rosbag2's MCAP storage presets; ``metadata.yaml`` then
        still says ``compression_mode: ""``, as rosbag2 does).
    chunk_size : int
        Uncompressed chunk size in bytes after which a chunk is written.
    checkpoint_period_s : float
        Wall-clock seconds between checkpoints (chunk flushed, metadata.yaml rewritten).
    checkpoint_messages : int
        Messages between checkpoints, whichever comes first.
    custom_data : mapping of str to str, optional
        Stored as ``custom_data`` in metadata.yaml.
    open_file : callable, optional
        ``open_file(path)`` returns the raw binary file the MCAP is written to (default an
        unbuffered new file); tests inject one that fails after N bytes.

    A write that fails (a full disk) ends the recording at once at its last checkpoint
    (:meth:`fail`): :class:`BagWriteError` says so; the file then holds every message of
    that checkpoint, metadata.yaml their exact counts.

    Raises
    ------
    BagError
        If the directory exists and is not empty, the compression is unknown, or the
        files cannot be created.

    Examples
    --------
    >>> with BagWriter("/tmp/run1") as bag:                         # doctest: +SKIP
    ...     bag.add_topic("/pkm/joint_states", "sensor_msgs/msg/JointState")
    ...     bag.write("/pkm/joint_states", msg, log_time_ns=1_000_000_000)
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        *,
        compression: str | None = None,
        chunk_size: int = 768 * 1024,
        checkpoint_period_s: float = 1.0,
        checkpoint_messages: int = 5000,
        custom_data: Mapping[str, str] | None = None,
        open_file: Callable[[Path], Any] | None = None,
    ) -> None:
        if compression not in _COMPRESSION:
            raise BagError(f"unknown compression {compression!r}; expected one of None, 'zstd', 'lz4'")
        if checkpoint_period_s <= 0 or checkpoint_messages < 1:
            raise BagError(
                f"checkpoint_period_s ({checkpoint_period_s}) and checkpoint_messages "
                f"({checkpoint_messages}) must be positive"
            )
        self._directory = Path(directory).absolute()
        self._mcap_name = f"{self._directory.name}_0.mcap"
        self._custom_data = dict(custom_data or {})
        self._checkpoint_period_s = float(checkpoint_period_s)
        self._checkpoint_messages = int(checkpoint_messages)

        self._lock = threading.RLock()
        self._busy_thread: int | None = None
        self._pending_exit: int | None = None
        self._finished = False
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._since_checkpoint = 0
        self._last_checkpoint = time.monotonic()
        self._good: tuple[int, dict] = (0, {})    # file offset and counts of the last checkpoint
        self.failure: str | None = None

        self._create_directory()
        try:
            path = self._directory / self._mcap_name
            self._stream = _Sink(open_file(path) if open_file else open(path, "xb", buffering=0))
        except OSError as exc:
            raise BagError(f"{self._directory / self._mcap_name}: cannot create: {exc.strerror}") from None
        try:
            self._mcap = Writer(self._stream, chunk_size=chunk_size, compression=_COMPRESSION[compression])
            self._mcap.start(profile="ros2", library=LIBRARY)
            self._write_metadata()
            self._good = (self._stream.tell(), {})
        except Exception as exc:
            self._stream.close()
            raise BagError(f"{self._directory / self._mcap_name}: cannot start recording: {exc}") from None

    def _create_directory(self) -> None:
        """Create the bag directory, refusing anything that would overwrite data."""
        path = self._directory
        if path.exists() or path.is_symlink():
            if not path.is_dir():
                raise BagError(f"{path}: exists and is not a directory; refusing to overwrite it")
            if any(path.iterdir()):
                raise BagError(f"{path}: bag directory exists and is not empty; refusing to overwrite it")
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f"{path}: cannot create bag directory: {exc.strerror}") from None

    # ----------------------------------------------------------------- properties
    @property
    def directory(self) -> Path:
        """Absolute path of the bag directory."""
        return self._directory

    @property
    def mcap_path(self) -> Path:
        """Absolute path of the MCAP storage file."""
        return self._directory / self._mcap_name

    @property
    def finished(self) -> bool:
        """True once :meth:`finish` has run."""
        return self._finished

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far, per topic name (after a failed write: those the file kept)."""
        if self.failure is not None:
            return {name: self._good[1].get(name, 0) for name in self._topics}
        return {name: topic.count for name, topic in self._topics.items()}

    # ------------------------------------------------------------ critical section
    @contextlib.contextmanager
    def _critical(self) -> Iterator[None]:
        """Run a file mutation to its end; a signal arriving meanwhile is acted on afterwards."""
        with self._lock:
            outer = self._busy_thread
            self._busy_thread = threading.get_ident()
            try:
                yield
            finally:
                self._busy_thread = outer
        if outer is None and self._pending_exit is not None:
            code, self._pending_exit = self._pending_exit, None
            self.finish()
            raise SystemExit(code)

    def _on_signal(self, exit_code: int) -> None:
        """Finish the recording and exit; deferred if this thread is inside a write."""
        if self._busy_thread == threading.get_ident():
            self._pending_exit = exit_code
            return
        self.finish()
        raise SystemExit(exit_code)

    def _check_open(self) -> None:
        if self._finished:
            raise BagError(f"{self._directory}: recording is finished; no more topics or messages")

    # --------------------------------------------------------------------- public
    def add_topic(self, name: str, type_name: str, qos: Any = None) -> None:
        """Declare a topic; required before writing to it.

        Parameters
        ----------
        name : str
            Absolute topic name, e.g. ``"/pkm/joint_states"``.
        type_name : str
            Message type, ``"sensor_msgs/msg/JointState"`` (``"sensor_msgs/JointState"`` is
            accepted and stored in the long form).
        qos : None, mapping, rclpy QoSProfile, or a list of those
            Offered QoS of the publisher(s), stored in the channel and metadata.yaml as
            rosbag2 v9 does. None records :data:`DEFAULT_QOS`. Mappings use rosbag2 keys
            (``history``, ``depth``, ``reliability``, ...), missing keys take the default.

        Raises
        ------
        BagError
            If the name is not absolute, the topic exists with another type, the type's
            definition cannot be found, or the recording is finished.
        """
        if not isinstance(name, str) or not name.startswith("/") or len(name) < 2:
            raise BagError(f"topic name must be an absolute ROS name like '/pkm/goal', got {name!r}")
        type_name = canonical_type(type_name)
        definition = full_definition(type_name)
        check_cdr_layout(type_name)
        profiles = qos_profiles(qos)
        with self._critical():
            self._check_open()
            existing = self._topics.get(name)
            if existing is not None:
                if existing.type_name != type_name:
                    raise BagError(f"topic {name} already recorded as {existing.type_name}, not {type_name}")
                return
            topic = _Topic(name, type_name, profiles, type_description_hash(type_name))
            schema_id = self._schemas.get(type_name)
            if schema_id is None:
                schema_id = self._mcap.register_schema(type_name, "ros2msg", definition.encode("utf-8"))
                self._schemas[type_name] = schema_id
            topic.channel_id = self._mcap.register_channel(
                name,
                "cdr",
                schema_id,
                {
                    "offered_qos_profiles": dump_yaml(profiles).strip(),
                    "topic_type_hash": topic.type_hash,
                },
            )
            self._topics[name] = topic

    def write(
        self,
        topic: str,
        message: Any,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Record one message.

        Parameters
        ----------
        topic : str
            A topic declared with :meth:`add_topic`.
        message : rclpy message or bytes-like
            An rclpy message of the topic's type (serialized here with
            ``rclpy.serialization.serialize_message``) or its CDR serialization.
        log_time_ns : int
            Receive time in integer nanoseconds (floats are refused, to keep times exact).
        publish_time_ns : int, optional
            Publish time in ns; defaults to ``log_time_ns``.

        Raises
        ------
        BagError
            Unknown topic, wrong message type, non-CDR bytes, bad time, finished writer.
        """
        entry = self._topics.get(topic)
        if entry is None:
            raise BagError(f"topic {topic!r} was not added; known topics: {sorted(self._topics)}")
        log_time = _check_time(log_time_ns, "log_time_ns")
        publish_time = (
            log_time if publish_time_ns is None else _check_time(publish_time_ns, "publish_time_ns")
        )
        data = _serialize(entry, message)
        with self._critical():
            self._check_open()
            try:
                self._mcap.add_message(
                    entry.channel_id, log_time, data, publish_time, sequence=entry.count & 0xFFFFFFFF
                )
            except OSError as exc:
                self.fail(exc)
            entry.count += 1
            self._start_ns = log_time if self._start_ns is None else min(self._start_ns, log_time)
            self._end_ns = log_time if self._end_ns is None else max(self._end_ns, log_time)
            self._since_checkpoint += 1
            if (
                self._since_checkpoint >= self._checkpoint_messages
                or time.monotonic() - self._last_checkpoint >= self._checkpoint_period_s
            ):
                self._checkpoint()

    def write_batch(self, items) -> list[tuple[str, BagError]]:
        """Record several messages, each ``(topic, message, log_time_ns[, publish_time_ns])`` as
        for :meth:`write`, in one critical section (what a recorder's writer thread drains from
        its queue). A bad item is skipped; the (topic, error) of each is returned."""
        errors: list[tuple[str, BagError]] = []
        with self._critical():
            self._check_open()
            add, topics = self._mcap.add_message, self._topics
            for item in items:
                topic, message, log_ns = item[0], item[1], item[2]
                try:
                    entry = topics.get(topic)
                    if entry is None:
                        raise BagError(f"topic {topic!r} was not added; known topics: {sorted(topics)}")
                    log_time = _check_time(log_ns, "log_time_ns")
                    publish_time = log_time if len(item) < 4 else _check_time(item[3], "publish_time_ns")
                    data = _serialize(entry, message)
                except BagError as exc:
                    errors.append((topic, exc))
                    continue
                try:
                    add(entry.channel_id, log_time, data, publish_time, sequence=entry.count & 0xFFFFFFFF)
                except OSError as exc:
                    self.fail(exc)
                entry.count += 1
                if self._start_ns is None or log_time < self._start_ns:
                    self._start_ns = log_time
                if self._end_ns is None or log_time > self._end_ns:
                    self._end_ns = log_time
                self._since_checkpoint += 1
            if (
                self._since_checkpoint >= self._checkpoint_messages
                or time.monotonic() - self._last_checkpoint >= self._checkpoint_period_s
            ):
                self._checkpoint()
        return errors

    def checkpoint(self) -> None:
        """Flush the current chunk to the file and rewrite metadata.yaml with the current counts.

        Runs automatically (see the class parameters); call it to bound what a SIGKILL
        can lose at a moment of your choice.
        """
        with self._critical():
            self._check_open()
            self._checkpoint()

    def _checkpoint(self) -> None:
        # mcap's Writer.flush() closes the chunk in progress and flushes the stream; older
        # mcap releases have only the private chunk finaliser it wraps.
        flush = getattr(self._mcap, "flush", None) or getattr(self._mcap, "_Writer__finalize_chunk")
        try:
            flush()
            write_metadata(self._directory, self._information(), raw=True)
        except OSError as exc:
            self.fail(exc)
        self._good = (self._stream.tell(), self.message_counts)
        self._since_checkpoint = 0
        self._last_checkpoint = time.monotonic()

    def fail(self, exc: OSError) -> None:
        """End the recording after a failed write, at once: the file is cut back to the last
        checkpoint (whose metadata.yaml holds its exact counts) and closed with a data end and
        a footer (no summary: readers scan it; ``pkm salvage`` indexes it); nothing more is
        written. Raises :class:`BagWriteError` with one line saying what is kept."""
        self._finished = True
        offset, counts = self._good
        kept, closed = sum(counts.values()), True
        try:
            os.ftruncate(self._stream.fileno(), offset)
            os.pwrite(self._stream.fileno(), _END_WITHOUT_SUMMARY, offset)
        except OSError:
            closed = False
        finally:
            with contextlib.suppress(OSError):
                self._stream.close()
        why = exc.strerror or str(exc)
        self.failure = (f"{self.mcap_path}: write failed ({why}); recording stopped, the file keeps the "
                        f"{kept} messages of its last checkpoint"
                        + ("" if closed else " (not closed: run pkm salvage)"))
        raise BagWriteError(self.failure) from None

    def set_custom_data(self, key: str, value: str) -> None:
        """Set one ``custom_data`` entry (a string); written with the next metadata.yaml
        (each checkpoint and :meth:`finish`). Ignored once finished."""
        with self._lock:
            if not self._finished:
                self._custom_data[str(key)] = str(value)

    def _information(self) -> dict[str, Any]:
        topics = [(t.name, t.type_name, t.profiles, t.type_hash) for t in self._topics.values()]
        return bag_information(
            self._mcap_name,
            topics,
            self.message_counts,
            self._start_ns,
            self._end_ns,
            self._custom_data,
        )

    def _write_metadata(self, *, fsync: bool = False) -> None:
        write_metadata(self._directory, self._information(), fsync=fsync)

    def finish(self) -> None:
        """Write the MCAP summary and footer, close the file and write the final metadata.yaml.

        Idempotent; after it, :meth:`add_topic` and :meth:`write` raise :class:`BagError`.

        Raises
        ------
        BagError
            If the files cannot be written (the first call only).
        """
        with self._critical():
            if self._finished:
                return
            self._finished = True
            try:
                information = self._information()
                self._mcap.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(information)})
                self._mcap.finish()
                os.fsync(self._stream.fileno())
            except OSError as exc:
                self.fail(exc)
            finally:
                self._stream.close()
            write_metadata(self._directory, information, fsync=True)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.finish()

    def __repr__(self) -> str:
        state = "finished" if self._finished else "open"
        return f"BagWriter({str(self._directory)!r}, {len(self._topics)} topics, {state})"


def _check_time(value: Any, name: str) -> int:
    """Validate an integer nanosecond timestamp (0 <= t < 2**63)."""
    if isinstance(value, bool):
        raise BagError(f"{name} must be an integer number of nanoseconds, got {value!r}")
    try:
        nanoseconds = operator.index(value)
    except TypeError:
        raise BagError(f"{name} must be an integer number of nanoseconds, got {value!r}") from None
    if not 0 <= nanoseconds <= INT64_MAX:
        raise BagError(f"{name} must be in [0, 2**63), got {nanoseconds}")
    return nanoseconds


def _serialize(topic: _Topic, message: Any) -> bytes:
    """Exact CDR bytes of ``message``: bytes-like are checked, rclpy messages serialized.

    Both go through :func:`~bringup_scripts.recording.msgdefs.exact_cdr`, which cuts off the
    stray bytes rclpy's ``serialize_message`` leaves at the end on Jazzy and zeroes the
    padding, so that equal messages are recorded as equal bytes.
    """
    if isinstance(message, (bytes, bytearray, memoryview)):
        data = bytes(message)
    else:
        cls = type(message)
        if cls.__name__ != topic.cls or not cls.__module__.startswith(topic.module):
            raise BagError(
                f"topic {topic.name} records {topic.type_name}, got {cls.__module__}.{cls.__name__}"
            )
        try:
            from rclpy.serialization import serialize_message
        except ImportError:
            raise BagError(
                "rclpy is not importable; pass serialized CDR bytes instead of a message"
            ) from None
        try:
            data = serialize_message(message)
        except (TypeError, ValueError, AttributeError) as exc:
            raise BagError(f"topic {topic.name}: cannot serialize {topic.type_name}: {exc}") from None
    try:
        return exact_cdr(topic.type_name, data)
    except BagError as exc:
        raise BagError(f"topic {topic.name}: bad CDR bytes: {exc}") from None


def install_signal_handlers(
    writer: BagWriter,
    *,
    signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM),
    exit_code: int = 0,
) -> Callable[[], None]:
    """Make SIGINT/SIGTERM finish ``writer`` and exit the process with ``exit_code``.

    The handler finishes the recording (deferred to the end of a write in progress, so
    the counts stay exact) and raises ``SystemExit(exit_code)``, so ``finally`` blocks and
    context managers still run.

    Parameters
    ----------
    writer : BagWriter
        The recording to finish.
    signals : sequence of int
        Signals to handle.
    exit_code : int
        Status the process exits with.

    Returns
    -------
    callable
        Call it to restore the previous handlers.

    Raises
    ------
    BagError
        If not called from the main thread (Python only runs signal handlers there).

    Notes
    -----
    For plain scripts. A node under ``rclpy.spin`` should rather finish the writer in
    ``main()``'s ``finally`` block: rclpy turns SIGINT into ``KeyboardInterrupt`` or
    ``ExternalShutdownException`` itself, and these handlers would replace rclpy's.
    """

    def handler(signum: int, frame: FrameType | None) -> None:
        writer._on_signal(exit_code)

    previous: dict[int, Any] = {}
    try:
        for signum in signals:
            previous[signum] = signal.signal(signum, handler)
    except ValueError as exc:
        for signum, old in previous.items():
            signal.signal(signum, old)
        raise BagError(f"cannot install signal handlers: {exc}") from None

    def restore() -> None:
        for signum, old in previous.items():
            signal.signal(signum, old)

    return restore


