"""The planar description (robot.kind: planar): the presets hold the public values, a params
file with only robot and control loads, and each bad value is named in one line."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from pkm_msgs_py.planar import PlanarDescription, five_bar_as_planar, planar_from_flat
from pkm_msgs_py.robot import (PLANAR_PRESETS, RobotDescription, RobotDescriptionError, from_flat,
                               load_flat_params, load_params_file, load_preset, preset_path)

REFERENCE = Path(__file__).resolve().parents[2] / "tests" / "data" / "reference" / "planar"


@pytest.mark.parametrize("name", PLANAR_PRESETS)
def test_preset_matches_the_reference_params_file(name):
    """Each preset loads as a PlanarDescription equal to the reference's own params file."""
    d = load_preset(name)
    ref = load_params_file(REFERENCE / f"{name}.yaml")
    assert isinstance(d, PlanarDescription) and d.name == name and d.dof == 3
    assert [c.name for c in d.chains] == ["c1", "c2", "c3"]
    for c, r in zip(d.chains, ref.chains):
        assert (c.joints, c.actuated, c.working_mode) == (r.joints, r.actuated, r.working_mode)
        for key in ("base", "attach", "lengths", "com", "masses", "inertias"):
            assert getattr(c, key) == pytest.approx(getattr(r, key), abs=1e-11), (c.name, key)
        assert math.remainder(c.base_angle - r.base_angle, 2 * math.pi) == pytest.approx(0, abs=1e-12)
    assert (d.platform_mass, d.platform_inertia, d.home) == (0.6, 0.004, (0.0, 0.0, 0.0))
    assert (d.kp, d.kd) == (ref.kp, ref.kd)
    assert d.n_joints == 9 and len(d.friction_viscous) == 9 and not d.has_friction
    assert d.platform_radius == pytest.approx(0.125)


def test_preset_values_are_the_design_ones():
    r = load_preset("3rrr")
    assert r.kp == (16.0,) * 3 and r.kd == (0.16,) * 3
    c = r.chains[1]
    assert c.base == pytest.approx((0.5 * math.cos(math.radians(210)), 0.5 * math.sin(math.radians(210))))
    assert (c.lengths, c.com) == ((0.3, 0.3), (0.15, 0.15))
    assert (c.masses, c.inertias) == ((0.3, 0.2), (0.00225, 0.0015))
    p = load_preset("3prr")
    assert [math.degrees(c.base_angle) % 360 for c in p.chains] == pytest.approx([180, 300, 60])
    assert p.kp == (200.0,) * 3 and p.actuated_kinds == "PPP"
    s = load_preset("3rpr")
    assert s.chains[0].com == (0.15, -0.15) and s.actuated_kinds == "PPP" and s.kp == (180.0,) * 3
    assert [math.degrees(math.atan2(c.attach[1], c.attach[0])) % 360 for c in s.chains] == \
        pytest.approx([130, 250, 10])


def test_five_bar_files_unchanged():
    r = load_preset("paper")
    assert isinstance(r, RobotDescription) and r.kind == "five_bar" and load_preset("3rrr").kind == "planar"
    assert "robot.kind" not in r.to_flat()
    assert from_flat({**r.to_flat(), "robot.kind": "five_bar"}) == r


def test_params_file_with_only_robot_and_control(tmp_path):
    doc = yaml.safe_load(preset_path("3rrr").read_text())
    body = doc["/**"]["ros__parameters"]
    assert set(body) == {"robot", "control"}
    f = tmp_path / "mine.yaml"
    f.write_text(yaml.safe_dump({"robot": body["robot"], "control": body["control"],
                                 "shaper": {"family": "zv"}}))
    d = load_params_file(f)
    assert isinstance(d, PlanarDescription) and d.name == "mine"
    assert d == load_preset("3rrr")


@pytest.mark.parametrize("name", PLANAR_PRESETS)
def test_flat_round_trip(name):
    d = load_preset(name)
    assert from_flat(d.to_flat()) == d


def test_five_bar_as_planar():
    r = load_preset("paper")
    d = five_bar_as_planar(r)
    assert d.dof == 2 and [c.joints for c in d.chains] == [("R", "R")] * 2
    assert d.platform_mass == r.mp and d.home == r.home and d.n_joints == 4


def _flat(name="3rrr"):
    return load_flat_params(preset_path(name))


@pytest.mark.parametrize("key,value,match", [
    ("robot.dof", 4, r"robot.dof = 4: expected 2"),
    ("robot.chains", ["c1", "c2"], r"robot.c3: a chain section that robot.chains = \['c1', 'c2'\] "
                                   r"does not list"),
    ("robot.chains", ["c1", "c2", "c4"], r"robot.c4: missing chain section"),
    ("robot.c2.joints", ["R", "R"], r"robot.c2.joints = \['R', 'R'\]: expected 3 joints"),
    ("robot.c2.joints", ["R", "X", "R"], r"robot.c2.joints = \['R', 'X', 'R'\]: expected 3 joints, each R"),
    ("robot.c1.joints", ["R", "R", "P"], r"robot.c1.joints = .*ends in a revolute"),
    ("robot.c3.actuated", 3, r"robot.c3.actuated = 3: index of the actuated joint out of range 0..1"),
    ("robot.c3.actuated", 2, r"robot.c3.actuated = 2: .*the platform joint cannot be actuated"),
    ("robot.c1.masses", [0.3], r"robot.c1.masses = \[0.3\]: expected 2 values, one per body"),
    ("robot.c1.lengths", [0.3, -0.3], r"robot.c1.lengths = \[0.3, -0.3\]: lengths must be >= 0"),
    ("robot.c1.inertias", [0.1, -1.0], r"robot.c1.inertias = .*masses and inertias must be >= 0"),
    ("robot.c1.lengths", [0.1, 0.1], r"robot.home = \[0.0, 0.0, 0.0\]: chain c1 cannot reach its "
                                     r"platform joint \(0, 0.125\): distance 0.375 m from its base, "
                                     r"reach \[0, 0.2\] m"),
    ("robot.c2.working_mode", 0, r"robot.c2.working_mode = 0: expected -1 or \+1"),
    ("robot.c2.base", [0.0], r"robot.c2.base = \[0.0\]: expected a list of 2 numbers"),
    ("robot.c2.travel", [0.1, 0.1], r"robot.c2.travel = .*at most 0"),
    ("robot.home", [0.0, 0.0], r"robot.home = \[0.0, 0.0\]: expected 3 finite numbers"),
    ("robot.home", [2.0, 0.0, 0.0], r"robot.home = .*chain c1 cannot reach"),
    ("robot.platform.mass", -1.0, r"robot.platform.mass = -1.0: masses and inertias"),
    ("control.kp", [16.0, 16.0], r"control.kp = \[16.0, 16.0\]: expected 3 gains, one per chain's actuated"),
    ("control.kd", [0.1, 0.1, -0.1], r"control.kd = .*gains must be finite and >= 0"),
    ("control.tau_max", [1.0, 1.0, 0.0], r"control.tau_max = .*effort limits > 0"),
    ("robot.friction_viscous", [0.0] * 4, r"robot.friction_viscous = .*expected 9 finite coefficients"),
    ("robot.c1.bogus", 1.0, r"robot.c1.bogus = 1.0: unknown chain key"),
    ("robot.foo", 1.0, r"robot.foo = 1.0: unknown parameter of a planar robot"),
    ("robot.kind", "delta", r"robot.kind = 'delta': expected five_bar or planar"),
    ("limits.min_type1", 1.5, r"limits.min_type1 = 1.5: a singularity margin"),
])
def test_bad_values_are_named(key, value, match):
    flat = _flat()
    flat[key] = value
    with pytest.raises(RobotDescriptionError, match=match):
        from_flat(flat)


@pytest.mark.parametrize("key,match", [
    ("robot.platform.mass", r"robot.platform: missing body"),
    ("robot.c2.masses", r"robot.c2.masses: missing"),
    ("control.kp", r"control.kp: missing"),
    ("robot.home", r"robot.home: missing"),
])
def test_missing_keys_are_named(key, match):
    flat = _flat()
    del flat[key]
    with pytest.raises(RobotDescriptionError, match=match):
        planar_from_flat(flat)


def test_prismatic_rails_and_travel():
    flat = _flat("3prr")
    flat["robot.c1.travel"] = [[0.0, 0.0]]
    with pytest.raises(RobotDescriptionError,
                       match=r"robot.c1.travel = \[\[0.0, 0.0\]\]: a P joint's rail of zero length"):
        from_flat(flat)
    flat["robot.c1.travel"] = [-0.05, 0.05]      # the slider sits at 0.468 m at home: off its rail
    with pytest.raises(RobotDescriptionError, match=r"robot.home = .*chain c1 .*slider at 0.468375 m, "
                                                    r"travel \[-0.05, 0.05\]"):
        from_flat(flat)
    flat["robot.c1.travel"] = [0.0, 0.6]
    assert from_flat(flat).chains[0].p_travel(0) == (0.0, 0.6)
    flat["robot.c1.joints"] = ["P", "P", "R"]
    with pytest.raises(RobotDescriptionError, match=r"robot.c1.joints = \['P', 'P', 'R'\]: two prismatic"):
        from_flat(flat)


def test_dof2_point_platform():
    d = five_bar_as_planar(load_preset("paper"))
    with pytest.raises(RobotDescriptionError,
                       match=r"robot.c1.attach = \[0.1, 0.0\]: a dof-2 platform is a point"):
        d.replace_chain(0, attach=(0.1, 0.0))
    with pytest.raises(RobotDescriptionError, match=r"robot.home = \[5.0, 5.0\]: chain c1 cannot reach"):
        d.replace(home=(5.0, 5.0))
