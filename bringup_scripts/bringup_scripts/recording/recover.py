"""Repair of recordings: re-index a recording whose writer was killed (recover), salvage the intact
part of a damaged one into a new recording (salvage, ``pkm recover``)."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from mcap.records import Channel, Schema
from mcap.writer import CompressionType, Writer

from bringup_scripts.recording.integrity import FileCheck, RecordingCheck, check
from bringup_scripts.recording.metadata import (LIBRARY, bag_information, dump_yaml, metadata_topic,
                                                metadata_topics, to_custom_data, write_metadata)
from bringup_scripts.recording.msgdefs import BagError

__all__ = ["recover", "salvage", "SalvageResult"]


# ----------------------------------------------------------------------------- salvage
@dataclass
class SalvageResult:
    """What :func:`salvage` wrote."""

    output: Path
    recovered: dict[str, int]
    lost: dict[str, int]
    """Per topic: messages of damaged chunks (their message index) and, where the file's
    statistics or metadata.yaml count more than that, the difference."""
    lost_exact: bool
    """False when part of the loss is a lower bound (a truncated file: metadata.yaml is that of
    the writer's last checkpoint)."""
    check: RecordingCheck


class _Copy:
    """A new MCAP file written from another recording's records (salvage and recover): one
    schema per (name, definition), the channels the caller registers, the messages it adds, their
    counts per topic and span; :meth:`finish` ends it with the rosbag2 metadata record, synced."""

    def __init__(self, stream):
        self.stream = stream
        self.out = Writer(stream, compression=CompressionType.NONE)
        self.out.start(profile="ros2", library=LIBRARY)
        self.schema_ids: dict[tuple[str, bytes], int] = {}
        self.topics: dict[str, tuple[str, str, list[dict[str, Any]], str]] = {}
        self.counts: dict[str, int] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None

    def register(self, channel: Channel, schema: Schema) -> int:
        """A new channel like ``channel`` (its topic, encoding, metadata) of type ``schema``: its id."""
        key = (schema.name, schema.data)
        if key not in self.schema_ids:
            self.schema_ids[key] = self.out.register_schema(schema.name, schema.encoding, schema.data)
        oid = self.out.register_channel(channel.topic, channel.message_encoding, self.schema_ids[key],
                                        dict(channel.metadata))
        profiles = yaml.safe_load(channel.metadata.get("offered_qos_profiles") or "[]") or []
        self.topics[channel.topic] = (channel.topic, schema.name, profiles,
                                      channel.metadata.get("topic_type_hash", ""))
        self.counts.setdefault(channel.topic, 0)
        return oid

    def add(self, oid: int, topic: str, m) -> None:
        """Message ``m`` (an mcap Message record) on the channel ``oid`` of ``topic``."""
        self.out.add_message(oid, m.log_time, m.data, m.publish_time, m.sequence)
        self.counts[topic] += 1
        self.start_ns = m.log_time if self.start_ns is None else min(self.start_ns, m.log_time)
        self.end_ns = m.log_time if self.end_ns is None else max(self.end_ns, m.log_time)

    def finish(self, mcap_name: str, custom_data) -> dict[str, Any]:
        """End the file (the rosbag2 metadata record, summary, footer; flushed and synced); the
        bag information its metadata.yaml gets."""
        information = bag_information(mcap_name, list(self.topics.values()), self.counts, self.start_ns,
                                      self.end_ns, custom_data)
        self.out.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(information)})
        self.out.finish()
        self.stream.flush()
        os.fsync(self.stream.fileno())
        return information


def _schema_for(fc: FileCheck, channel: Channel, metadata) -> Schema | None:
    s = fc.schema(channel.schema_id) if channel.schema_id else None
    if s is not None:
        return s
    types = dict(metadata_topics(metadata))
    if channel.topic in types:
        from bringup_scripts.recording.msgdefs import full_definition

        try:
            return Schema(id=channel.schema_id, name=types[channel.topic], encoding="ros2msg",
                          data=full_definition(types[channel.topic]).encode("utf-8"))
        except BagError:
            return None
    return None


def _channel_for(fc: FileCheck, channel_id: int, metadata) -> Channel | None:
    ch = fc.channel(channel_id)
    if ch is not None:
        return ch
    topic = metadata_topic(metadata, channel_id)
    if topic is None:
        return None
    qos = ""
    for t in (metadata or {}).get("topics_with_message_count") or []:
        if t.get("topic_metadata", {}).get("name") == topic:
            profiles = t["topic_metadata"].get("offered_qos_profiles") or []
            qos = yaml.safe_dump(profiles, sort_keys=False).strip() if profiles else ""
            md = {"offered_qos_profiles": qos,
                  "topic_type_hash": t["topic_metadata"].get("type_description_hash", "")}
            # schema 0: the type metadata.yaml names (see _schema_for)
            return Channel(id=channel_id, topic=topic, message_encoding="cdr", schema_id=0, metadata=md)
    return None


def salvage(source: str | os.PathLike[str], target: str | os.PathLike[str] | None = None) -> SalvageResult:
    """Copy every intact message of ``source`` into the new recording ``target`` (default
    ``<source>_recovered``), atomically; ``source`` is only read.

    Raises BagError if there is nothing to read, ``target`` exists, or it cannot be written
    (nothing is left behind then).
    """

    src = Path(source)
    dst = Path(target) if target is not None else src.with_name(src.name.removesuffix(".mcap") + "_recovered")
    if dst.exists() or dst.is_symlink():
        raise BagError(f"{dst}: already exists; name a new directory with --out")
    if src.resolve() == dst.resolve():
        raise BagError(f"{dst}: the recovered recording must not overwrite the input")
    result = check(src, keep_messages=True)
    metadata = result.metadata
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.", suffix=".recovering", dir=dst.parent))
    except OSError as exc:
        raise BagError(f"{dst}: cannot create: {exc.strerror}") from None
    mcap_name = f"{dst.name}_0.mcap"
    lost: dict[str, int] = {}
    try:
        with open(tmp / mcap_name, "wb") as stream:
            copy = _Copy(stream)
            recovered = copy.counts
            channel_ids: dict[str, int] = {}
            topic_of: dict[int, str] = {}

            def out_channel(fc: FileCheck, channel_id: int) -> int | None:
                ch = _channel_for(fc, channel_id, metadata)
                if ch is None:
                    return None
                if ch.topic in channel_ids:
                    return channel_ids[ch.topic]
                schema = _schema_for(fc, ch, metadata)
                if schema is None:
                    return None
                oid = channel_ids[ch.topic] = copy.register(ch, schema)
                topic_of[oid] = ch.topic
                return oid

            for fc in result.files:
                for cid in sorted(set(fc.channels) | set(fc.summary_channels)):
                    out_channel(fc, cid)
                for m in sorted(fc.messages, key=lambda m: m.log_time):
                    oid = out_channel(fc, m.channel_id)
                    if oid is None:
                        name = f"channel {m.channel_id} (no channel record survived)"
                        lost[name] = lost.get(name, 0) + 1
                        continue
                    copy.add(oid, topic_of[oid], m)
                for c in fc.damaged_chunks:
                    for cid, n in c.lost_per_channel.items():
                        ch = _channel_for(fc, cid, metadata)
                        name = ch.topic if ch else f"channel {cid}"
                        lost[name] = lost.get(name, 0) + n
            exact = True
            expected = _expected_counts(result)
            if expected is not None:
                counts, is_exact = expected
                for topic, n in counts.items():
                    missing = n - recovered.get(topic, 0) - lost.get(topic, 0)
                    if missing > 0:
                        lost[topic] = lost.get(topic, 0) + missing
                        exact = exact and is_exact
            if result.truncated and expected is not None and not expected[1]:
                exact = False
            custom = (metadata or {}).get("custom_data") or {}
            custom = {**custom, **to_custom_data({"recovered_from": str(src.resolve())})}
            information = copy.finish(mcap_name, custom)
        write_metadata(tmp, information, fsync=True)
        os.rename(tmp, dst)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise BagError(f"{dst}: cannot write the recovered recording: {exc.strerror or exc}") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return SalvageResult(dst, recovered, {k: v for k, v in lost.items() if v}, exact, result)


def _expected_counts(result: RecordingCheck) -> tuple[dict[str, int], bool] | None:
    """Messages per topic the recording should hold: the summary statistics (exact) of every
    file, else metadata.yaml (the writer's last checkpoint: a lower bound)."""
    counts: dict[str, int] = {}
    complete = True
    for f in result.files:
        stats = f.statistics.channel_message_counts if f.statistics is not None else None
        if stats is None or any(f.channel(cid) is None for cid in stats):
            complete = False
            break
        for cid, n in stats.items():
            topic = f.channel(cid).topic  # type: ignore[union-attr]
            counts[topic] = counts.get(topic, 0) + n
    if complete:
        return counts, True
    with contextlib.suppress(KeyError, TypeError, ValueError):
        return ({t["topic_metadata"]["name"]: int(t["message_count"])
                 for t in (result.metadata or {}).get("topics_with_message_count") or []}, False)
    return None


def recover(directory: str | os.PathLike[str]) -> dict[str, int]:
    """Repair a recording whose writer was killed: re-index the MCAP and rewrite metadata.yaml.

    Reads every complete record of the footer-less MCAP file in non-seeking mode,
    writes them to a new MCAP with summary and footer, replaces the old file with it
    and rewrites metadata.yaml with the true counts. A bag whose file is complete is
    left untouched. Messages of a chunk the writer had not yet flushed are lost.

    Parameters
    ----------
    directory : str or os.PathLike
        Bag directory written by :class:`BagWriter`.

    Returns
    -------
    dict of str to int
        Messages per topic in the repaired bag (topics that never got a message in the
        file are dropped).

    Raises
    ------
    BagError
        If the directory holds no readable MCAP file, or it is corrupt.
    """
    from bringup_scripts.recording.reader import BagReader, Scan

    reader = BagReader(directory)
    for stray in Path(directory).glob(".metadata.yaml.*.tmp"):  # a rewrite cut by SIGKILL
        with contextlib.suppress(OSError):
            stray.unlink()
    if not reader.truncated:
        return {name: info.count for name, info in reader.topics.items()}
    if len(reader.files) != 1:
        raise BagError(f"{directory}: recover() handles single-file bags, found {len(reader.files)} files")
    path = reader.files[0]
    custom_data = (reader.metadata or {}).get("custom_data") or None
    temporary = path.with_name(f".{path.name}.recovering")
    channel_ids: dict[int, int] = {}
    try:
        with open(temporary, "wb") as stream:
            copy = _Copy(stream)
            for schemas, channels, message in Scan(path):
                channel = channels[message.channel_id]
                if channel.id not in channel_ids:
                    channel_ids[channel.id] = copy.register(channel, schemas[channel.schema_id])
                copy.add(channel_ids[channel.id], channel.topic, message)
            information = copy.finish(path.name, custom_data)
        os.replace(temporary, path)
    except OSError as exc:
        raise BagError(f"{path}: cannot rewrite: {exc.strerror}") from None
    finally:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
    write_metadata(path.parent, information, fsync=True)
    return copy.counts
