"""Faults that reach the CLI (docs/faults.md), through real ``pkm`` processes where the
contract is what a user sees: exit status, one line on stderr, nothing left behind.

Recordings: one real offline recording (``pkm simulate ... --record``) is damaged in seeded
ways — bits flipped inside a chunk's data, the file cut inside a chunk, the footer cut, a
bit flipped in the summary. ``pkm info`` must exit 1 naming the chunk, ``pkm salvage`` must
give back exactly the messages of the intact chunks (computed here with the ``mcap``
library's own stream reader, read back with ``rosbags``) without touching the input, and
``pkm report`` must refuse in one line that points to ``pkm salvage``.

Also: the step budget and the worker cap, temporary files after failed writes, ``pkm poles``
at a singularity and at 1e300, negative coordinates, ``pkm goal --json`` without a graph.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from bringup_scripts import cli
from bringup_scripts.commands import common

_SCRIPT = Path(sys.executable).with_name("pkm")
PKM = [str(_SCRIPT)] if _SCRIPT.exists() else [
    sys.executable, "-c", "import sys; from bringup_scripts.cli import main; sys.exit(main())"]
SEED = 20261216


def pkm(*argv: str, env: dict | None = None, timeout: float = 120,
        preexec=None) -> subprocess.CompletedProcess:
    return subprocess.run(PKM + list(argv), capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})}, preexec_fn=preexec)


def one_error_line(p: subprocess.CompletedProcess, command: str) -> str:
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert "Traceback" not in p.stderr and "Warning" not in p.stderr, p.stderr
    assert len(lines) == 1 and lines[0].startswith(f"pkm {command}: error: "), p.stderr
    return lines[0]


# ----------------------------------------------------------------------------- the recording
@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("adv") / "good"
    p = pkm("simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15", "--shaper", "zv", "--duration", "2",
            "--integrator", "rk4", "--dt", "1e-3", "--record", str(d))
    assert p.returncode == 0, p.stderr
    return d


def _mcap(d: Path) -> Path:
    return next(d.glob("*.mcap"))


def chunks_of(d: Path) -> list[tuple[int, int, list[Message], dict[int, str]]]:
    """(offset, record length, messages, channel topics) of every chunk, by mcap's StreamReader."""
    out, topics = [], {}
    data = _mcap(d).read_bytes()
    offsets = []
    pos = 8
    while pos < len(data) - 8:   # the offsets of the chunk records, walking the record headers
        opcode, length = data[pos], int.from_bytes(data[pos + 1:pos + 9], "little")
        if opcode == 0x06:
            offsets.append((pos, length))
        pos += 9 + length
    with open(_mcap(d), "rb") as fh:
        records = [r for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(records) == len(offsets) >= 3
    for (off, length), ch in zip(offsets, records):
        inner = breakup_chunk(ch, validate_crc=True)
        topics.update({r.id: r.topic for r in inner if hasattr(r, "topic")})
        out.append((off, length, [r for r in inner if isinstance(r, Message)], dict(topics)))
    return out


def message_set(chunks, keep) -> set[tuple[str, int, bytes]]:
    return {(c[3][m.channel_id], m.log_time, bytes(m.data)) for i, c in enumerate(chunks) if keep(i)
            for m in c[2]}


def read_rosbags(d: Path) -> set[tuple[str, int, bytes]]:
    """Every message of a recording as the independent ``rosbags`` library reads (and decodes) it."""
    from rosbags.highlevel import AnyReader

    out = set()
    with AnyReader([d]) as reader:
        for conn, t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            out.add((conn.topic, t, bytes(raw)))
    return out


def damaged_copy(good: Path, tmp: Path, name: str, change) -> Path:
    d = shutil.copytree(good, tmp / name)
    f = _mcap(d)
    data = bytearray(f.read_bytes())
    data = change(data)
    f.write_bytes(bytes(data))
    return d


def digest(d: Path) -> str:
    return hashlib.sha256(b"".join(p.read_bytes() for p in sorted(d.iterdir()))).hexdigest()


@pytest.mark.parametrize("case", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_flipped_bits_in_a_chunk(good, tmp_path, capsys, case):
    rng = random.Random(SEED + case)
    chunks = chunks_of(good)
    k = rng.randrange(len(chunks) - 1)          # the last chunk is small; damage a big one
    off, length, _, _ = chunks[k]
    positions = [rng.randrange(off + 9 + 40, off + 9 + length) for _ in range(3)]

    def flip(data):
        for p in positions:
            data[p] ^= 1 << rng.randrange(8)
        return data

    bag = damaged_copy(good, tmp_path, "flipped", flip)
    before = digest(bag)
    info = pkm("info", str(bag))
    assert info.returncode == 1, info.stderr
    assert f"chunk {k} at byte {off}" in info.stdout and "messages lost" in info.stdout
    assert "Traceback" not in info.stderr
    assert cli.main(["info", str(bag), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["damaged"] and [c["index"] for c in doc["integrity"]["files"][0]["damaged_chunks"]] == [k]

    out = tmp_path / "rec"
    rec = pkm("salvage", str(bag), "--out", str(out), "--json")
    assert rec.returncode == 0, rec.stderr
    res = json.loads(rec.stdout)
    expected = message_set(chunks, lambda i: i != k)
    got = read_rosbags(out)
    assert got == expected
    lost = {}
    for m in chunks[k][2]:
        topic = chunks[k][3][m.channel_id]
        lost[topic] = lost.get(topic, 0) + 1
    assert res["lost"] == lost and sum(res["recovered"].values()) == len(expected)
    assert digest(bag) == before                  # the input is only read
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]   # no temporary left
    assert cli.main(["info", str(out)]) == 0  # the new recording is intact

    rep = pkm("report", str(bag), "--no-plots", "--out", str(tmp_path / "r"))
    assert rep.returncode == 2
    line = one_error_line(rep, "report")
    assert f"chunk {k}" in line and f"pkm salvage {bag}" in line
    assert cli.main(["report", str(out), "--no-plots", "--out", str(tmp_path / "r2")]) == 0


def test_file_cut_inside_a_chunk(good, tmp_path):
    chunks = chunks_of(good)
    off, length, _, _ = chunks[1]
    bag = damaged_copy(good, tmp_path, "cut", lambda data: data[: off + length // 2])
    info = pkm("info", str(bag))
    assert info.returncode == 1 and "truncated" in info.stdout and "chunk 1" in info.stdout
    out = tmp_path / "rec"
    rec = pkm("salvage", str(bag), "--out", str(out), "--json")
    assert rec.returncode == 0, rec.stderr
    got = read_rosbags(out)
    first = message_set(chunks, lambda i: i == 0)
    assert first < got <= message_set(chunks, lambda i: True)   # chunk 0 and a complete prefix of 1
    prefix = got - first
    assert 0.3 * len(chunks[1][2]) < len(prefix) < len(chunks[1][2])
    assert not json.loads(rec.stdout)["lost_exact"]
    rep = pkm("compare", str(good), str(bag))
    assert rep.returncode == 2 and "pkm salvage" in one_error_line(rep, "compare")


def test_footer_cut_recovers_everything(good, tmp_path):
    bag = damaged_copy(good, tmp_path, "nofooter", lambda data: data[:-200])
    assert pkm("info", str(bag)).returncode == 1
    out = tmp_path / "rec"
    assert pkm("salvage", str(bag), "--out", str(out)).returncode == 0
    assert read_rosbags(out) == message_set(chunks_of(good), lambda i: True)


def test_flipped_bit_in_the_summary(good, tmp_path):
    def flip(data):
        data[-300] ^= 0x04
        return data

    bag = damaged_copy(good, tmp_path, "summary", flip)
    info = pkm("info", str(bag))
    assert info.returncode == 1 and "summary" in info.stdout and "CRC" in info.stdout, info.stdout
    out = tmp_path / "rec"
    assert pkm("salvage", str(bag), "--out", str(out)).returncode == 0
    assert read_rosbags(out) == message_set(chunks_of(good), lambda i: True)


def test_intact_recording_and_refused_targets(good, tmp_path):
    assert pkm("info", str(good)).returncode == 0
    p = pkm("salvage", str(good), "--out", str(tmp_path / "never"))
    assert p.returncode == 0 and "nothing to recover" in p.stdout and not (tmp_path / "never").exists()
    bag = damaged_copy(good, tmp_path, "cut", lambda data: data[:-200])
    (tmp_path / "taken").mkdir()
    p = pkm("salvage", str(bag), "--out", str(tmp_path / "taken"))
    assert p.returncode == 2 and "already exists" in one_error_line(p, "salvage")
    # a write that fails midway (a 100 kB file-size limit: a full disk) leaves nothing behind
    p = pkm("salvage", str(bag), "--out", str(tmp_path / "full"), preexec=_file_limit(100_000))
    assert p.returncode == 2 and "cannot write" in one_error_line(p, "salvage")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["cut", "taken"]


# ----------------------------------------------------------------------------- budgets
def test_step_budget_refuses_with_the_estimate(monkeypatch, capsys):
    p = pkm("simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15", "--dt", "1e-7", "--duration", "3600",
            timeout=30)
    assert p.returncode == 2
    line = one_error_line(p, "simulate")
    assert "3.6e+10 integrator steps" in line and "--max-steps" in line and "PKM_MAX_STEPS" in line
    small = ("simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15", "--duration", "0.1", "--dt", "1e-3",
             "--integrator", "rk4")
    monkeypatch.setenv("PKM_MAX_STEPS", "50")
    assert cli.main(list(small)) == 2
    assert "over $PKM_MAX_STEPS of 50" in capsys.readouterr().err
    assert cli.main([*small, "--max-steps", "200"]) == 0      # the option overrides the variable


def test_workers_are_capped_at_the_cpus(monkeypatch, capsys):
    p = pkm("study", "robustness", "--workers", "10000", "--max-steps", "1", timeout=60)
    cpus = len(os.sched_getaffinity(0))
    assert p.returncode == 2
    note, err = p.stderr.strip().splitlines()
    assert note == (f"pkm study robustness: note: --workers 10000: capped at {cpus}, "
                    "the CPUs this process may use")
    assert "integrator steps" in err
    seen = {}

    def fake_table(robot, out, moves, fams, **kw):
        seen.update(kw)
        raise RuntimeError("stop here")

    import bringup_scripts.studies.table as table

    monkeypatch.setattr(table, "run_table", fake_table)
    assert cli.main(["study", "table", "--workers", "10000", "--moves", "A", "--families", "zv"]) == 2
    assert seen["workers"] == cpus == common.usable_cpus()
    assert cli.main(["study", "table", "--workers", "0"]) == 2
    assert "--workers 0: expected a number of processes >= 1" in capsys.readouterr().err


# ----------------------------------------------------------------------------- temporary files
def _file_limit(nbytes: int):
    def set_limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return set_limit


SHORT = ("simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15", "--duration", "0.5", "--dt", "1e-3",
         "--integrator", "rk4")


@pytest.mark.parametrize("option", ["--plot", "--trace"])
def test_no_temporary_file_survives_a_failed_write(tmp_path, capsys, option):
    target = tmp_path / "a_directory"
    target.mkdir()
    assert cli.main([*SHORT, option, str(target)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"pkm simulate: error: {target}: is a directory; name a file to write"
    assert list(tmp_path.rglob("*")) == [target]
    name = tmp_path / ("t.png" if option == "--plot" else "t.csv")
    p = pkm(*SHORT, option, str(name), preexec=_file_limit(20_000))   # the write fails midway
    assert p.returncode == 2 and str(name) in one_error_line(p, "simulate")
    assert list(tmp_path.rglob("*")) == [target]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders; the file-size "
                    "limit case above fails the write instead")
def test_read_only_target_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        p = pkm(*SHORT, "--trace", str(ro / "t.csv"))
        assert p.returncode == 2 and str(ro / "t.csv") in one_error_line(p, "simulate")
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


# ----------------------------------------------------------------------------- inputs at the edge
def test_poles_at_a_parallel_singularity_warns():
    p = pkm("poles", "0.41", "0.69", "--json")
    assert p.returncode == 0
    assert json.loads(p.stdout)["warning"]
    (line,) = p.stderr.strip().splitlines()
    assert line.startswith("pkm poles: warning:") and "|sin(φ1-φ2)|" in line and "not meaningful" in line

def test_poles_warning_only_near_the_singularity(capsys):
    assert cli.main(["poles", "0.7", "1.15"]) == 0
    assert capsys.readouterr().err == ""
    assert cli.main(["poles", "0.41", "0.6897723545897103"]) == 2   # on the locus: no oscillatory modes
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pkm poles: error: ") and "parallel singularity" in err[0]


@pytest.mark.parametrize("xy", [("1e300", "1e300"), ("0.5", "-1e300"), ("-2e3", "0.5")])
def test_poles_refuses_non_physical_coordinates(xy):
    p = pkm("poles", *xy)
    assert p.returncode == 2
    assert "RuntimeWarning" not in p.stderr and "overflow" not in p.stderr and "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines()[-1].endswith("not a physical coordinate (|v| <= 1000 m)")


def test_negative_coordinates_after_an_option():
    argv = ["simulate", "--goal", "-0.285,0.05", "--start", "-2e-1,0.6", "--json"]
    assert cli.join_negative_values(argv) == ["simulate", "--goal=-0.285,0.05", "--start=-2e-1,0.6", "--json"]
    assert cli.join_negative_values(["poles", "-0.3", "0.6"]) == ["poles", "-0.3", "0.6"]   # argparse's own
    assert cli.join_negative_values(["x", "--", "--goal", "-1,2"]) == ["x", "--", "--goal", "-1,2"]
    p = pkm("simulate", "--start", "-0.2,0.6", "--goal", "-0.1,0.6", "--duration", "0.05", "--dt", "1e-3",
            "--integrator", "rk4", "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["start"] == [-0.2, 0.6] and doc["goal"] == [-0.1, 0.6]


def test_goal_json_without_a_graph_is_one_json_object():
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(150 + os.getpid() % 50)}
    p = pkm("goal", "0.7", "1.15", "--json", "--timeout", "1", "--namespace", f"/adv{os.getpid()}", env=env,
            timeout=60)
    assert p.returncode == 1
    lines = p.stdout.strip().splitlines()
    assert len(lines) == 1
    doc = json.loads(lines[0])
    assert doc["ok"] is False and "before the timeout" in doc["error"] and doc["goal"] == [0.7, 1.15]
    assert "pkm goal:" not in p.stderr
