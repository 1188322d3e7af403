"""The recording commands of ``pkm`` on bad input: one line on stderr, exit status 2, no traceback.

A truncated, corrupted or foreign file given to ``pkm report``, ``pkm replay`` or ``pkm
compare`` must be refused with one line naming the file; ``pkm record`` refuses a directory
that holds anything. The in-process runs (``cli.main``) check every combination; one real
``pkm`` process per command checks that nothing else reaches the terminal.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bringup_scripts import cli
from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.simulation.offline_recording import record_run
from bringup_scripts.simulation.runner import Scenario
from pkm_msgs_py.robot import load_preset
from pkm_plant.integrators import IntegratorSettings
from pkm_shaper.planning import ShaperConfig

PKM = [sys.executable, "-c", "import sys; from bringup_scripts.cli import main; sys.exit(main())"]


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("cli") / "good"
    sc = Scenario((0.6, 1.15), (0.7, 1.15), duration=1.0, integrator=IntegratorSettings("rk4", 1e-3))
    record_run(simulate_move(load_preset(), sc, ShaperConfig("zv", "all", "mean")), d, markers_rate=None)
    return d


def _damage(good: Path, tmp: Path, how: str, keep: float = 0.6) -> Path:
    d = shutil.copytree(good, tmp / how)
    mcap = next(d.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    if how == "truncated":
        mcap.write_bytes(bytes(data[: int(len(data) * keep)]))
    elif how == "corrupt":
        mid = len(data) // 3
        data[mid : mid + 64] = b"\xff" * 64
        mcap.write_bytes(bytes(data))
    elif how == "foreign":
        mcap.write_bytes(b"this is not an MCAP file\n" * 10)
    elif how == "empty":
        mcap.write_bytes(b"")
    return d


def _argv(command: str, bag: Path, good: Path, tmp: Path) -> list[str]:
    if command == "report":
        return ["report", str(bag), "--out", str(tmp / "out"), "--no-plots"]
    if command == "compare":
        return ["compare", str(good), str(bag)]
    return ["replay", str(bag), "--rate", "max", "--wait", "0"]


def _one_error_line(err: str, command: str, bag: Path) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"pkm {command}: error: ") and "Traceback" not in err
    assert str(bag) in lines[0] or bag.name in lines[0]
    return lines[0]


@pytest.mark.parametrize("how", ["truncated", "corrupt", "foreign", "empty"])
@pytest.mark.parametrize("command", ["report", "compare", "replay"])
def test_damaged_recording_is_one_line_and_exit_2(good, tmp_path, capsys, command, how):
    bag = _damage(good, tmp_path, how)
    assert cli.main(_argv(command, bag, good, tmp_path)) == 2
    line = _one_error_line(capsys.readouterr().err, command, bag)
    if how == "truncated":
        assert "truncated" in line and "pkm salvage" in line


@pytest.mark.parametrize("command", ["report", "compare", "replay"])
def test_truncated_recording_in_a_real_process(good, tmp_path, command):
    bag = _damage(good, tmp_path, "truncated")
    p = subprocess.run(PKM + _argv(command, bag, good, tmp_path), capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    _one_error_line(p.stderr, command, bag)
    assert p.stdout == ""


def test_recover_then_report(good, tmp_path, capsys):
    bag = _damage(good, tmp_path, "truncated", keep=0.97)  # the summary and footer cut off
    before = bag.joinpath(next(bag.glob("*.mcap")).name).read_bytes()
    out = tmp_path / "recovered"
    assert cli.main(["salvage", str(bag), "--out", str(out)]) == 0
    assert f"into {out}" in capsys.readouterr().out
    assert next(bag.glob("*.mcap")).read_bytes() == before  # the input is never rewritten
    assert cli.main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["ok"] and not info["truncated"] and 0 < info["messages"]
    assert cli.main(["report", str(out), "--out", str(tmp_path / "r"), "--no-plots"]) == 0


def test_missing_recording(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path / "nowhere")]) == 2
    _one_error_line(capsys.readouterr().err, "report", tmp_path / "nowhere")


def test_record_refuses_a_non_empty_directory(tmp_path, capsys):
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "notes.txt").write_text("keep me")
    assert cli.main(["record", str(tmp_path / "used"), "--duration", "1"]) == 2
    line = _one_error_line(capsys.readouterr().err, "record", tmp_path / "used")
    assert "not empty" in line
    assert sorted(p.name for p in (tmp_path / "used").iterdir()) == ["notes.txt"]


def test_report_and_compare_commands(good, tmp_path, capsys):
    assert cli.main(["report", str(good), "--out", str(tmp_path / "r"), "--no-plots", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["source"] == "offline" and "pre_pct" in doc["metrics"]
    assert cli.main(["compare", str(good), str(good)]) == 0
    out = capsys.readouterr().out
    assert "| PRE [%] |" in out and "0.000e+00" in out
    assert cli.main(["report", str(good), "--move", "3", "--no-plots", "--out", str(tmp_path / "r2")]) == 2
    assert "move 3" in capsys.readouterr().err


@pytest.mark.parametrize("how", ["empty metadata.yaml", "bare .mcap path"])
def test_a_report_without_metadata_yaml_keeps_its_baseline_from_the_mcap_record(good, tmp_path, capsys, how):
    d = shutil.copytree(good, tmp_path / "copy")
    if how == "empty metadata.yaml":
        (d / "metadata.yaml").write_text("")
        path = d
    else:
        path = next(d.glob("*.mcap"))
    assert cli.main(["report", str(path), "--out", str(tmp_path / "r"), "--no-plots", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["source"] == "offline" and "pre_pct" in doc["metrics"]
    assert doc["baseline_missing"] is None
    assert cli.main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "NoneType" not in out and "pkm.source" in out


def test_a_report_without_a_baseline_says_why(good, tmp_path, capsys):
    """An offline recording whose custom_data was stripped (written by another tool): the report
    says that nothing gives it the unshaped run, and how to give one."""
    import yaml
    d = shutil.copytree(good, tmp_path / "bare")
    meta = yaml.safe_load((d / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["custom_data"] = {}
    (d / "metadata.yaml").write_text(yaml.safe_dump(meta))
    assert cli.main(["report", str(d), "--out", str(tmp_path / "r"), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "PRE/PRV: no unshaped baseline: its metadata" in out and "has no pkm custom_data" in out
    assert "pass --baseline DIR" in out
    assert "move 1 of 1, (0.6, 1.15) → (0.7, 1.15) m" in out
    assert "No unshaped baseline: its metadata" in (tmp_path / "r" / "report.md").read_text()


def test_moves_are_numbered_from_1(good, tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["report", str(good), "--move", "0", "--no-plots", "--out", str(tmp_path / "r")])
    assert "moves are numbered from 1" in capsys.readouterr().err
    assert cli.main(["report", str(good), "--move", "1", "--no-plots", "--out", str(tmp_path / "r"),
                     "--json"]) == 0
    mv = json.loads(capsys.readouterr().out)["move"]
    assert mv["number"] == 1 and mv["count"] == 1
