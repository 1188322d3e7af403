"""`pkm up` reads its params file once on the way in (graph.bringup.read_params_file): the
robot, the sensors and the parameter names are checked from that one parse, and the path
is what the nodes get (they read it themselves, --params-file)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from bringup_scripts.cli import build_parser
from pkm_msgs_py.robot import preset_path


@pytest.fixture
def parses(monkeypatch):
    """Every YAML parse and every read of a file's text, as they happen."""
    seen: dict[str, list] = {"parses": [], "reads": []}
    read, load = Path.read_text, yaml.safe_load
    monkeypatch.setattr(Path, "read_text",
                        lambda self, *a, **k: seen["reads"].append(str(self)) or read(self, *a, **k))
    monkeypatch.setattr(yaml, "safe_load", lambda *a, **k: seen["parses"].append(a) or load(*a, **k))
    return seen


@pytest.fixture
def started(monkeypatch):
    """What bring_up was called with (no node is started)."""
    import bringup_scripts.graph.bringup as bringup
    calls: list = []
    monkeypatch.setattr(bringup, "bring_up", lambda *a, **k: calls.append((a, k)) or 0)
    return calls


def _up(*argv) -> int:
    args = build_parser("up").parse_args(["up", *argv])
    return args.func(args)


@pytest.mark.parametrize("given", ["params", "preset"])
def test_pkm_up_parses_its_params_file_once_and_passes_its_path_on(tmp_path, parses, started, given):
    f = tmp_path / "mine.yaml"
    f.write_text(preset_path("paper").read_text())
    parses["reads"].clear()
    argv = ["--params", str(f)] if given == "params" else ["--preset", "paper"]
    assert _up(*argv, "--shaper", "zvd") == 0
    path = f if given == "params" else preset_path("paper")
    assert parses["reads"] == [str(path)] and len(parses["parses"]) == 1
    (params_file, overrides), _ = started[0]
    assert params_file == path and overrides == {"shaper.family": "zvd"}


def test_a_key_no_node_takes_is_one_line_from_the_same_single_parse(tmp_path, parses, started):
    doc = yaml.safe_load(preset_path("paper").read_text())
    doc["/**"]["ros__parameters"]["shaper"]["famly"] = "zv"
    f = tmp_path / "typo.yaml"
    f.write_text(yaml.safe_dump(doc))
    parses["parses"].clear()
    with pytest.raises(ValueError, match=r"typo.yaml: shaper.famly: not a parameter of any node"):
        _up("--params", str(f))
    assert len(parses["parses"]) == 1 and not started


def test_bad_plant_params_are_refused_after_one_parse_before_anything_starts(tmp_path, parses, capsys):
    from bringup_scripts.graph.bringup import bring_up

    doc = yaml.safe_load(preset_path("paper").read_text())
    doc["/**"]["ros__parameters"]["sensor"] = {"position_noise_std": -1.0}
    plant = tmp_path / "plant.yaml"
    plant.write_text(yaml.safe_dump(doc))
    parses["parses"].clear()
    assert bring_up(preset_path("paper"), plant_params=plant) == 2
    err = capsys.readouterr().err
    assert f"--plant-params {plant}" in err and "position_noise_std" in err and len(err.splitlines()) == 1
    assert len(parses["parses"]) == 1
