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
    recovered: dict[str, int] = {}
    lost: dict[str, int] = {}
    try:
        topics: dict[str, tuple[str, str, list[dict[str, Any]], str]] = {}
        start_ns = end_ns = None
        with open(tmp / mcap_name, "wb") as stream:
            out = Writer(stream, compression=CompressionType.NONE)
            out.start(profile="ros2", library=LIBRARY)
            schema_ids: dict[tuple[str, bytes], int] = {}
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
                key = (schema.name, schema.data)
                if key not in schema_ids:
                    schema_ids[key] = out.register_schema(schema.name, schema.encoding, schema.data)
                oid = out.register_channel(ch.topic, ch.message_encoding, schema_ids[key], dict(ch.metadata))
                channel_ids[ch.topic] = oid
                profiles = yaml.safe_load(ch.metadata.get("offered_qos_profiles") or "[]") or []
                topics[ch.topic] = (ch.topic, schema.name, profiles, ch.metadata.get("topic_type_hash", ""))
                topic_of[oid] = ch.topic
                recovered.setdefault(ch.topic, 0)
                return channel_ids[ch.topic]

            for fc in result.files:
                for cid in sorted(set(fc.channels) | set(fc.summary_channels)):
                    out_channel(fc, cid)
                for m in sorted(fc.messages, key=lambda m: m.log_time):
                    oid = out_channel(fc, m.channel_id)
                    if oid is None:
                        name = f"channel {m.channel_id} (no channel record survived)"
                        lost[name] = lost.get(name, 0) + 1
                        continue
                    out.add_message(oid, m.log_time, m.data, m.publish_time, m.sequence)
                    recovered[topic_of[oid]] += 1
                    start_ns = m.log_time if start_ns is None else min(start_ns, m.log_time)
                    end_ns = m.log_time if end_ns is None else max(end_ns, m.log_time)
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
            information = bag_information(mcap_name, list(topics.values()), recovered, start_ns, end_ns,
                                           custom)
            out.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(information)})
            out.finish()
            stream.flush()
            os.fsync(stream.fileno())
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
    counts: dict[str, int] = {}
    topics: dict[str, tuple[str, str, list[dict[str, Any]], str]] = {}
    start_ns: int | None = None
    end_ns: int | None = None
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    try:
        with open(temporary, "wb") as stream:
            out = Writer(stream, compression=CompressionType.NONE)
            out.start(profile="ros2", library=LIBRARY)
            for schemas, channels, message in Scan(path):
                channel = channels[message.channel_id]
                if channel.id not in channel_ids:
                    schema = schemas[channel.schema_id]
                    if schema.id not in schema_ids:
                        schema_ids[schema.id] = out.register_schema(schema.name, schema.encoding, schema.data)
                    channel_ids[channel.id] = out.register_channel(
                        channel.topic,
                        channel.message_encoding,
                        schema_ids[schema.id],
                        dict(channel.metadata),
                    )
                    profiles = yaml.safe_load(channel.metadata.get("offered_qos_profiles") or "[]")
                    type_hash = channel.metadata.get("topic_type_hash", "")
                    topics[channel.topic] = (channel.topic, schema.name, profiles, type_hash)
                out.add_message(
                    channel_ids[channel.id],
                    message.log_time,
                    message.data,
                    message.publish_time,
                    message.sequence,
                )
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                start_ns = message.log_time if start_ns is None else min(start_ns, message.log_time)
                end_ns = message.log_time if end_ns is None else max(end_ns, message.log_time)
            information = bag_information(
                path.name, list(topics.values()), counts, start_ns, end_ns, custom_data
            )
            out.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(information)})
            out.finish()
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except OSError as exc:
        raise BagError(f"{path}: cannot rewrite: {exc.strerror}") from None
    finally:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
    write_metadata(path.parent, information, fsync=True)
    return counts
