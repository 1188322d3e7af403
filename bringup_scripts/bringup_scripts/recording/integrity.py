"""Check an MCAP recording byte by byte and salvage what is intact into a new recording.

:func:`check` walks every record of every MCAP file of a recording without trusting its
summary: each chunk's records are decompressed and checked against the chunk's
``uncompressed_crc``, the data section against ``DataEnd.data_section_crc`` and the summary
against ``Footer.summary_crc`` where the writer stored them (non-zero). A record that
cannot be parsed (a flipped length, garbage, a hole of zeros) does not end the walk: it
resumes at the next chunk the summary's chunk index names, else at the next offset where
a chunk with a valid CRC starts. A file cut off inside a chunk (its writer killed, a full
disk) gives back the complete records of that chunk's beginning when it is not
compressed (or zstd), since bytes that were written are not corrupt.

:func:`salvage` writes every intact message to a NEW rosbag2 directory (metadata.yaml +
one MCAP with summary and index, as :class:`~bringup_scripts.recording.bag.BagWriter` writes),
built in a temporary directory beside the target and renamed at the end; the input is
only read. It returns, per topic, the messages recovered and lost.

Schemas and channels come from the intact data, else from the file's summary (if its CRC
holds), else from metadata.yaml (topics in the order the writer registered them, their
definitions regenerated), so that the messages of intact chunks are not lost with the
chunk that held the channel records.
"""

from __future__ import annotations

import io
import mmap
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Footer, Message, MessageIndex, Schema, Statistics

from bringup_scripts.formatting import plural
from bringup_scripts.recording.msgdefs import BagError
from bringup_scripts.recording.reader import opcode_name
from bringup_scripts.recording.metadata import metadata_topic, metadata_topics, read_metadata

__all__ = ["ChunkCheck", "FileCheck", "RecordingCheck", "check", "damage_line"]

_MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")
_CHUNK_FIXED = struct.Struct("<QQQI")  # start, end, uncompressed size, crc
_MESSAGE = struct.Struct("<HIQQ")      # channel id, sequence, log time, publish time
_FOOTER_LEN = 20
_COMPRESSIONS = ("", "zstd", "lz4")


@dataclass
class ChunkCheck:
    """One chunk of a file."""

    index: int
    offset: int
    start_ns: int
    end_ns: int
    compression: str
    ok: bool
    problem: str = ""
    messages: int | None = None
    """Messages in the chunk: counted when it is intact, else from its message index (None: unknown)."""
    lost_per_channel: dict[int, int] = field(default_factory=dict)
    partial: int = 0
    """Messages read from the complete beginning of a chunk cut off by the end of the file."""

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "offset": self.offset, "start_ns": self.start_ns, "end_ns": self.end_ns,
                "compression": self.compression, "ok": self.ok, "problem": self.problem,
                "messages": self.messages, "partial": self.partial}


@dataclass
class FileCheck:
    """What :func:`check` found in one MCAP file."""

    path: Path
    size: int
    chunks: list[ChunkCheck] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    """Damage outside chunks: unparsable regions, CRC mismatches of the data section or summary."""
    truncated: str | None = None
    """Why the file ends early (no footer), or None."""
    footer: bool = False
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    summary_schemas: dict[int, Schema] = field(default_factory=dict)
    summary_channels: dict[int, Channel] = field(default_factory=dict)
    statistics: Statistics | None = None
    chunk_index: dict[int, ChunkIndex] = field(default_factory=dict)
    """The summary's chunk index by chunk offset (when the summary's CRC holds)."""
    messages: list[Message] = field(default_factory=list, repr=False)
    """Every intact message, in file order (only with ``keep_messages``)."""
    counts: dict[int, int] = field(default_factory=dict)
    """Intact messages per channel id."""
    start_ns: int | None = None
    end_ns: int | None = None
    """Log-time range of the intact messages."""

    @property
    def damaged_chunks(self) -> list[ChunkCheck]:
        return [c for c in self.chunks if not c.ok]

    @property
    def damaged(self) -> bool:
        return bool(self.damaged_chunks or self.problems)

    def channel(self, channel_id: int) -> Channel | None:
        return self.channels.get(channel_id) or self.summary_channels.get(channel_id)

    def schema(self, schema_id: int) -> Schema | None:
        return self.schemas.get(schema_id) or self.summary_schemas.get(schema_id)


@dataclass
class RecordingCheck:
    """:func:`check` of a recording: one FileCheck per MCAP file and the metadata.yaml topics."""

    path: Path
    files: list[FileCheck]
    metadata: dict[str, Any] | None

    @property
    def damaged(self) -> bool:
        return any(f.damaged for f in self.files)

    @property
    def truncated(self) -> bool:
        return any(f.truncated for f in self.files)

    @property
    def ok(self) -> bool:
        return not (self.damaged or self.truncated)

    def topic_counts(self) -> dict[str, int]:
        """Intact messages per topic (channels without a known topic as 'channel N')."""
        out: dict[str, int] = {}
        for f in self.files:
            for cid, n in f.counts.items():
                ch = f.channel(cid)
                name = ch.topic if ch else metadata_topic(self.metadata, cid) or f"channel {cid}"
                out[name] = out.get(name, 0) + n
        return out

    @property
    def start_ns(self) -> int | None:
        times = [f.start_ns for f in self.files if f.start_ns is not None]
        return min(times) if times else None

    @property
    def end_ns(self) -> int | None:
        times = [f.end_ns for f in self.files if f.end_ns is not None]
        return max(times) if times else None

    def topic_types(self) -> dict[str, str]:
        """Message type per topic, from the channel and schema records that survived."""
        out: dict[str, str] = {}
        for f in self.files:
            for ch in list(f.summary_channels.values()) + list(f.channels.values()):
                schema = f.schema(ch.schema_id)
                if schema is not None:
                    out.setdefault(ch.topic, schema.name)
        out.update({t: ty for t, ty in metadata_topics(self.metadata) if t not in out})
        return out

    def problems(self) -> list[str]:
        """One line per problem: damaged chunks (index, byte offset, time range, messages lost),
        damage outside chunks, truncation."""
        lines = []
        for f in self.files:
            for c in f.damaged_chunks:
                lost = "an unknown number of messages" if c.messages is None else \
                    plural(c.messages, "message")
                lines.append(f"{f.path.name}: chunk {c.index} at byte {c.offset} "
                             f"(log time {c.start_ns / 1e9:.6f}-{c.end_ns / 1e9:.6f} s): {c.problem}; "
                             f"{lost} lost")
            lines += [f"{f.path.name}: {p}" for p in f.problems]
            if f.truncated:
                lines.append(f"{f.path.name}: truncated: {f.truncated}")
        return lines

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "damaged": self.damaged, "truncated": self.truncated,
                "problems": self.problems(), "intact_messages": self.topic_counts(),
                "files": [{"path": str(f.path), "size": f.size, "footer": f.footer, "truncated": f.truncated,
                           "chunks": len(f.chunks), "damaged_chunks": [c.to_dict() for c in f.damaged_chunks],
                           "problems": f.problems} for f in self.files]}


def damage_line(result: RecordingCheck, path: os.PathLike[str] | str) -> str:
    """The one line a command refusing a damaged recording prints."""
    n = sum(len(f.damaged_chunks) for f in result.files)
    total = sum(len(f.chunks) for f in result.files)
    first = result.problems()[0] if result.problems() else "damaged"
    what = f"{n} of {total} chunks damaged" if n else "bytes outside chunks damaged"
    return (f"{path}: the recording is damaged ({what}; {first}); "
            f"`pkm salvage {path}` salvages the intact part into a new recording")


# ----------------------------------------------------------------------------- walking a file
def _read_summary(data: mmap.mmap | bytes, size: int, fc: FileCheck) -> list[int]:
    """Read the footer and summary if the file ends with them: fill fc's summary fields and
    return the chunk offsets of the chunk index (empty if there is none or it is damaged)."""
    if size < 2 * len(_MAGIC) + _HEAD.size + _FOOTER_LEN or data[size - 8:size] != _MAGIC:
        return []
    pos = size - 8 - _HEAD.size - _FOOTER_LEN
    opcode, length = _HEAD.unpack_from(data, pos)
    if opcode != Opcode.FOOTER or length != _FOOTER_LEN:
        return []
    fc.footer = True
    footer = Footer.read(ReadDataStream(io.BytesIO(data[pos + _HEAD.size:pos + _HEAD.size + _FOOTER_LEN])))
    if not footer.summary_start:
        return []
    if not 8 <= footer.summary_start <= pos:
        fc.problems.append(f"footer points at a summary at byte {footer.summary_start}, outside the file")
        return []
    if footer.summary_crc:
        crc = zlib.crc32(data[footer.summary_start:pos + _HEAD.size + 16])
        if crc != footer.summary_crc:
            fc.problems.append(f"summary (bytes {footer.summary_start}-{pos}) fails its CRC "
                               f"(0x{crc:08x}, expected 0x{footer.summary_crc:08x}); its index is not used")
            return []
    offsets = []
    at = footer.summary_start
    try:
        while at < pos:
            opcode, length = _HEAD.unpack_from(data, at)
            body = ReadDataStream(io.BytesIO(data[at + _HEAD.size:at + _HEAD.size + length]))
            if opcode == Opcode.SCHEMA:
                s = Schema.read(body)
                fc.summary_schemas[s.id] = s
            elif opcode == Opcode.CHANNEL:
                c = Channel.read(body)
                fc.summary_channels[c.id] = c
            elif opcode == Opcode.STATISTICS:
                fc.statistics = Statistics.read(body)
            elif opcode == Opcode.CHUNK_INDEX:
                ci = ChunkIndex.read(body)
                fc.chunk_index[ci.chunk_start_offset] = ci
                offsets.append(ci.chunk_start_offset)
            at += _HEAD.size + length
    except Exception as exc:  # noqa: BLE001 - a summary that does not parse is damage, not a crash
        fc.problems.append(f"summary does not parse at byte {at}: {type(exc).__name__}")
        fc.summary_schemas.clear()
        fc.summary_channels.clear()
        fc.statistics = None
        fc.chunk_index.clear()
        return []
    return sorted(offsets)


def _chunk_header(data, pos: int, size: int) -> tuple[int, int, int, int, str, int, int] | None:
    """(start, end, uncompressed size, crc, compression, records offset, records length) of a
    plausible chunk record at ``pos``, or None."""
    if pos + _HEAD.size + _CHUNK_FIXED.size + 4 > size:
        return None
    opcode, length = _HEAD.unpack_from(data, pos)
    if opcode != Opcode.CHUNK or length > size - pos - _HEAD.size:
        return None
    at = pos + _HEAD.size
    start, end, usize, crc = _CHUNK_FIXED.unpack_from(data, at)
    at += _CHUNK_FIXED.size
    (clen,) = struct.unpack_from("<I", data, at)
    if clen > 4 or at + 4 + clen + 8 > size:
        return None
    compression = bytes(data[at + 4:at + 4 + clen]).decode("ascii", "replace")
    if compression not in _COMPRESSIONS or start > end:
        return None
    at += 4 + clen
    (rlen,) = struct.unpack_from("<Q", data, at)
    if _CHUNK_FIXED.size + 4 + clen + 8 + rlen != length:
        return None
    return start, end, usize, crc, compression, at + 8, rlen


def _decompress(compression: str, blob: bytes, usize: int, partial: bool = False) -> bytes:
    if compression == "zstd":
        import zstandard

        if partial:
            return zstandard.ZstdDecompressor().decompressobj().decompress(blob)
        return zstandard.decompress(blob, usize)
    if compression == "lz4":
        import lz4.frame

        if partial:
            return lz4.frame.LZ4FrameDecompressor().decompress(blob)
        return lz4.frame.decompress(blob)
    return blob


def _chunk_records(raw: bytes, complete: bool) -> Iterator[Schema | Channel | Message]:
    """The schema, channel and message records of a chunk's uncompressed records; with
    ``complete=False`` stop quietly at a record cut off at the end."""
    at, n = 0, len(raw)
    while at < n:
        if at + _HEAD.size > n:
            if complete:
                raise ValueError(f"record header cut at byte {at} of {n}")
            return
        opcode, length = _HEAD.unpack_from(raw, at)
        if at + _HEAD.size + length > n:
            if complete:
                raise ValueError(f"record at byte {at} needs {length} bytes")
            return
        start = at + _HEAD.size
        if opcode == Opcode.MESSAGE:   # the bulk: unpacked directly (mcap's reader is 5x slower)
            if length < _MESSAGE.size:
                raise ValueError(f"message record at byte {at} is {length} bytes")
            channel_id, sequence, log_time, publish_time = _MESSAGE.unpack_from(raw, start)
            yield Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                          publish_time=publish_time, data=raw[start + _MESSAGE.size:start + length])
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            body = ReadDataStream(io.BytesIO(raw[start:start + length]))
            yield Schema.read(body) if opcode == Opcode.SCHEMA else Channel.read(body)
        at += _HEAD.size + length


def _next_chunk(data, pos: int, size: int, index_offsets: list[int]) -> int | None:
    """Where to resume after damage at ``pos``: the next chunk of the summary's index, else the
    next offset where a chunk header parses and its CRC holds."""
    later = [o for o in index_offsets if o > pos]
    if later:
        return later[0]
    at = pos + 1
    while True:
        at = data.find(b"\x06", at, size)
        if at < 0:
            return None
        head = _chunk_header(data, at, size)
        if head is not None:
            start, end, usize, crc, compression, roff, rlen = head
            try:
                raw = _decompress(compression, bytes(data[roff:roff + rlen]), usize)
                if crc and zlib.crc32(raw) == crc:
                    return at
            except Exception:  # noqa: BLE001, S110 - not a chunk after all
                pass
        at += 1


def _check_file(path: Path, keep_messages: bool) -> FileCheck:
    try:
        handle = open(path, "rb")
    except OSError as exc:
        raise BagError(f"{path}: cannot open: {exc.strerror}") from None
    with handle:
        size = os.fstat(handle.fileno()).st_size
        fc = FileCheck(path, size)
        if size == 0:
            raise BagError(f"{path}: file is empty (the writer was killed before it wrote anything)")
        data = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            if data[:8] != _MAGIC:
                if _MAGIC.startswith(data[:8]):
                    raise BagError(f"{path}: truncated inside the MCAP magic ({size} bytes); nothing to read")
                raise BagError(f"{path}: not an MCAP file (bad magic {bytes(data[:8])!r})")
            _walk(data, size, fc, _read_summary(data, size, fc), keep_messages)
        finally:
            data.close()
    return fc


def _walk(data, size: int, fc: FileCheck, index_offsets: list[int], keep: bool) -> None:
    pos = 8
    last_chunk: ChunkCheck | None = None
    in_summary = False

    def take(record, chunk: ChunkCheck | None) -> None:
        if isinstance(record, Schema):
            fc.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            fc.channels.setdefault(record.id, record)
        elif isinstance(record, Message):
            fc.counts[record.channel_id] = fc.counts.get(record.channel_id, 0) + 1
            t = record.log_time
            fc.start_ns = t if fc.start_ns is None or t < fc.start_ns else fc.start_ns
            fc.end_ns = t if fc.end_ns is None or t > fc.end_ns else fc.end_ns
            if keep:
                fc.messages.append(record)

    def resume(at: int, why: str) -> int | None:
        nxt = _next_chunk(data, at, size, index_offsets)
        end = nxt if nxt is not None else size
        ci = fc.chunk_index.get(at)
        if ci is not None:   # a chunk the index knows, its record header damaged
            fc.chunks.append(ChunkCheck(len(fc.chunks), at, ci.message_start_time, ci.message_end_time,
                                        ci.compression, False, problem=f"{why}; skipped to byte {end}"))
        else:
            fc.problems.append(f"bytes {at}-{end} do not parse ({why})"
                               + ("" if nxt is not None else "; nothing readable after them"))
        return nxt

    while pos < size:
        if pos + _HEAD.size > size:
            fc.truncated = f"the file ends inside a record header at byte {pos}"
            return
        opcode, length = _HEAD.unpack_from(data, pos)
        if length > size - pos - _HEAD.size:
            if opcode == Opcode.CHUNK and _partial_chunk(data, pos, size, fc, take):
                return
            if fc.footer and not in_summary:   # a length flipped inside a complete file
                nxt = resume(pos, f"a {opcode_name(opcode)} record claims {length} bytes")
                if nxt is None:
                    return
                pos = nxt
                continue
            fc.truncated = (f"the {opcode_name(opcode)} record at byte {pos} needs {length} bytes, "
                            f"{size - pos - _HEAD.size} remain")
            return
        body_at = pos + _HEAD.size
        end = body_at + length
        if opcode == Opcode.CHUNK:
            head = _chunk_header(data, pos, size)
            if head is None:
                nxt = resume(pos, "a chunk record whose header does not parse")
                if nxt is None:
                    return
                pos = nxt
                continue
            start, stop, usize, crc, compression, roff, rlen = head
            chunk = ChunkCheck(len(fc.chunks), pos, start, stop, compression, True)
            fc.chunks.append(chunk)
            last_chunk = chunk
            try:
                raw = _decompress(compression, bytes(data[roff:roff + rlen]), usize)
                got = zlib.crc32(raw)
                if crc and got != crc:
                    raise ValueError(f"CRC 0x{got:08x}, expected 0x{crc:08x}")
                records = list(_chunk_records(raw, complete=True))
            except Exception as exc:  # noqa: BLE001 - any fault inside a chunk is that chunk's damage
                chunk.ok = False
                chunk.problem = (str(exc) if str(exc).startswith("CRC") else
                                 f"{compression or 'uncompressed'} data do not read "
                                 f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})")
            else:
                chunk.messages = sum(isinstance(r, Message) for r in records)
                for r in records:
                    take(r, chunk)
        elif opcode == Opcode.MESSAGE_INDEX:
            try:
                mi = MessageIndex.read(ReadDataStream(io.BytesIO(data[body_at:end])))
            except Exception:  # noqa: BLE001 - an index that does not parse only costs the count
                mi = None
            if last_chunk is not None and not last_chunk.ok and mi is not None:
                last_chunk.lost_per_channel[mi.channel_id] = len(mi.records)
                last_chunk.messages = sum(last_chunk.lost_per_channel.values())
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE) and not in_summary:
            stream = ReadDataStream(io.BytesIO(data[body_at:end]))
            try:
                record = (Schema.read(stream) if opcode == Opcode.SCHEMA else Channel.read(stream)
                          if opcode == Opcode.CHANNEL else Message.read(stream, length))
            except Exception:  # noqa: BLE001
                nxt = resume(pos, f"a {opcode_name(opcode)} record that does not parse")
                if nxt is None:
                    return
                pos = nxt
                continue
            take(record, None)
        elif opcode == Opcode.DATA_END:
            (stored,) = struct.unpack_from("<I", data, body_at) if length >= 4 else (0,)
            if stored and not fc.problems and not fc.damaged_chunks:
                got = zlib.crc32(data[:pos])
                if got != stored:
                    fc.problems.append(f"data section fails its CRC (0x{got:08x}, expected 0x{stored:08x})")
            in_summary = True
            if fc.footer:   # the summary was read (and its CRC checked) by _read_summary
                return
        elif opcode == Opcode.FOOTER:
            return
        elif opcode == 0 or (Opcode.DATA_END < opcode < 0x80):
            nxt = resume(pos, f"unknown opcode 0x{opcode:02x}")
            if nxt is None:
                return
            pos = nxt
            continue
        pos = end
    if not fc.footer:
        fc.truncated = f"the file ends at byte {size} without summary and footer"


def _partial_chunk(data, pos: int, size: int, fc: FileCheck, take) -> bool:
    """A chunk cut off by the end of the file: take its complete leading records. True if it
    was one (the walk ends here)."""
    at = pos + _HEAD.size
    if at + _CHUNK_FIXED.size + 4 > size:
        return False
    start, stop, usize, crc = _CHUNK_FIXED.unpack_from(data, at)
    (clen,) = struct.unpack_from("<I", data, at + _CHUNK_FIXED.size)
    roff = at + _CHUNK_FIXED.size + 4 + clen + 8
    if clen > 4 or roff > size:
        return False
    compression = bytes(data[at + _CHUNK_FIXED.size + 4:roff - 8]).decode("ascii", "replace")
    if compression not in _COMPRESSIONS:
        return False
    chunk = ChunkCheck(len(fc.chunks), pos, start, stop, compression, True,
                       problem="cut off by the end of the file")
    try:
        raw = _decompress(compression, bytes(data[roff:size]), usize, partial=True)
        for r in _chunk_records(raw, complete=False):
            if isinstance(r, Message):
                chunk.partial += 1
            take(r, chunk)
    except Exception:  # noqa: BLE001 - what did not decompress is lost with the cut
        pass
    fc.chunks.append(chunk)
    fc.truncated = (f"the file ends inside chunk {chunk.index} (byte {pos}); {chunk.partial} messages "
                    "read from its complete beginning")
    return True


def _files_of(path: Path) -> tuple[list[Path], dict[str, Any] | None]:
    if not path.exists():
        raise BagError(f"{path}: no such bag directory or MCAP file")
    if path.is_file():
        return [path], None
    metadata = read_metadata(path)
    files = sorted(path.glob("*.mcap"))
    if metadata:
        listed = [path / Path(str(n)).name for n in metadata.get("relative_file_paths") or []]
        if listed and all(p.is_file() for p in listed):
            files = listed
    if not files:
        raise BagError(f"{path}: no .mcap file in the bag directory")
    return files, metadata


def check(path: str | os.PathLike[str], *, keep_messages: bool = False) -> RecordingCheck:
    """Walk every record of a recording (bag directory or .mcap file) and check its CRCs.

    Raises BagError only when there is nothing to check (missing path, no MCAP file, an
    empty file, not MCAP); damage is reported in the result.
    """
    p = Path(path)
    files, metadata = _files_of(p)
    return RecordingCheck(p, [_check_file(f, keep_messages) for f in files], metadata)


