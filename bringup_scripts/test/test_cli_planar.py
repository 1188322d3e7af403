"""`pkm poles`, `pkm study map` and the mechanism figure on planar descriptions: the poles, joints
and singularity measures of every pose of the independent reference (tests/data/reference/planar),
the errors of a platform angle given to a dof-2 robot or a pose out of reach, the map's slices
(files, masked cells, the angles) and the snapshots of a move."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from bringup_scripts import cli

DATA = Path(__file__).resolve().parents[2] / "tests" / "data" / "reference" / "planar"
SETS = {"RRR_pub": "3rrr.yaml", "PRR_pub": "3prr.yaml", "RPR_pub": "3rpr.yaml"}


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(argv))
    return code, out.getvalue(), err.getvalue()


def wrapped(a) -> np.ndarray:
    return (np.asarray(a, float) + np.pi) % (2 * np.pi) - np.pi


# ----------------------------------------------------------------------------- pkm poles
@pytest.fixture(scope="module")
def reference_poles():
    """`pkm poles X Y PHI --params F --json` at every pose of the three reference sets."""
    sets = json.loads((DATA / "public_cases.json").read_text())["sets"]
    out = []
    for name, f in SETS.items():
        s = sets[name]
        for pose in s["poses"]:
            x, y, phi = pose["pose"]
            code, text, err = run("poles", f"{x:.12g}", f"{y:.12g}", f"{math.degrees(phi):.12g}",
                                  "--params", str(DATA / f), "--json")
            out.append((name, s, pose, code, json.loads(text) if code == 0 else None, err))
    return out


def test_poles_of_every_reference_pose(reference_poles):
    assert len(reference_poles) == 18
    for name, s, pose, code, doc, err in reference_poles:
        where = f"{name} {pose['name']}"
        assert code == 0 and err == "", (where, err)
        want = sorted(pose["poles"]["analytic"], key=lambda m: m["f_hz"])
        got = doc["modes"]
        assert [m["f_hz"] for m in got] == sorted(m["f_hz"] for m in got), where
        assert [m["label"] for m in got] == ["low", "mid", "high"]
        assert len(got) == 3
        for g, w in zip(got, want):
            assert g["f_hz"] == pytest.approx(w["f_hz"], rel=1e-4), where
            assert g["zeta"] == pytest.approx(w["zeta"], rel=1e-4), where
        assert doc["pose"] == pytest.approx(pose["pose"], abs=1e-12)
        assert doc["dof"] == 3 and doc["kind"] == "planar" and doc["warning"] is None


def test_poles_joints_by_name_and_singularity_measures(reference_poles):
    for name, s, pose, code, doc, err in reference_poles:
        ik = pose["ik"][pose["nominal_mode"]]
        joints = np.array(list(doc["joints"].values()))
        first = {"RRR_pub": "R", "PRR_pub": "P", "RPR_pub": "R"}[name]
        assert len(joints) == 9 and list(doc["joints"])[:3] == [f"c1_0{first}", "c1_1" + name[1], "c1_2R"]
        kinds = "".join(k[-1] for k in doc["joints"])
        ang = np.array([k == "R" for k in kinds])
        ref = np.array(ik["joints"])
        assert np.abs(wrapped(joints[ang] - ref[ang])).max() < 1e-9, name
        assert np.all(np.abs(joints[~ang] - ref[~ang]) < 1e-12), name
        assert np.all(np.abs(joints[ang]) <= np.pi)                 # relative angles wrapped
        act = {"RRR_pub": "0R", "PRR_pub": "0P", "RPR_pub": "1P"}[name]
        assert list(doc["actuated"]) == [f"c{i}_{act}" for i in (1, 2, 3)]
        assert [doc["joints"][k] for k in doc["actuated"]] == list(doc["actuated"].values())
        sing = doc["singularity"]
        for key in ("A_sigma_ratio", "A_raw_sigma_ratio", "det_A", "B_min_abs_normalised", "B_sigma_ratio"):
            assert sing[key] == pytest.approx(ik["sing"][key], rel=1e-9, abs=1e-12), (name, key)
        assert sing["limits"] == {"min_type2_ratio": 0.05, "min_type1": 0.05}


def test_poles_text_and_the_home_angle_by_default():
    code, text, err = run("poles", "0", "0.05", "--preset", "3rrr")
    assert code == 0 and err == ""
    lines = text.splitlines()
    assert lines[0].startswith("pose (x, y) = (0, 0.05) m, φ = 0 deg, working mode (1, 1, 1), robot 3rrr")
    assert "c1_0R* = " in lines[1] and "c3_2R = " in lines[1]
    assert [ln.split()[0] for ln in lines[2:5]] == ["low", "mid", "high"]
    assert "type 2: σmin/σmax(A_h) = " in lines[5] and "type 1: min|b_i| = " in lines[5]
    code, js, _ = run("poles", "0", "0.05", "0", "--preset", "3rrr", "--json")
    doc = json.loads(js)
    for ln, m in zip(lines[2:5], doc["modes"]):
        assert f"f = {m['f_hz']:.6f} Hz" in ln and f"ζ = {m['zeta']:.6f}" in ln
    code, js, _ = run("poles", "0", "0.05", "--preset", "3rrr", "--json", "--method", "descriptor")
    desc = json.loads(js)
    assert code == 0 and desc["method"] == "descriptor"
    for a, b in zip(desc["modes"], doc["modes"]):
        assert a["f_hz"] == pytest.approx(b["f_hz"], rel=1e-9)
        assert a["zeta"] == pytest.approx(b["zeta"], rel=1e-9)


def test_poles_warns_near_a_type2_singularity():
    code, js, err = run("poles", "0.2645", "-0.1627", "0", "--preset", "3rrr", "--json")
    assert code == 0
    (line,) = err.strip().splitlines()
    assert line.startswith("pkm poles: warning: pose (x, y) = (0.2645, -0.1627) m, φ = 0 deg is near a "
                           "singularity: type-2")
    doc = json.loads(js)
    assert doc["warning"] and doc["singularity"]["A_sigma_ratio"] < 0.05 and len(doc["modes"]) == 3


def test_poles_errors_in_one_line(tmp_path):
    code, _, err = run("poles", "0.6", "1.15", "5")                    # the five-bar: dof 2
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("pkm poles: error: PHI = 5 deg: robot 'paper' is a five-bar of dof 2")
    code, _, err = run("poles", "0.4", "0.05", "--preset", "3rrr")        # out of reach
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("pkm poles: error: pose (x, y) = (0.4, 0.05) m, φ = 0 deg is out of reach of "
                          "chain c2 (RRR, working mode +1): distance ")
    # the five-bar written as kind: planar (dof 2): its poles are the five-bar's, and a PHI is refused
    from pkm_msgs_py.planar import five_bar_as_planar
    from pkm_msgs_py.robot import load_preset

    nested: dict = {}
    for key, v in five_bar_as_planar(load_preset("paper")).to_flat().items():
        if key == "control.tau_max":
            continue
        *path, last = key.split(".")
        d = nested
        for p in path:
            d = d.setdefault(p, {})
        d[last] = v
    f = tmp_path / "five_bar_planar.yaml"
    f.write_text(yaml.safe_dump({"/**": {"ros__parameters": nested}}))
    code, _, err = run("poles", "0.6", "1.15", "10", "--params", str(f))
    assert code == 2 and err.startswith("pkm poles: error: PHI = 10 deg: robot ") and "has dof 2" in err
    code, js, err = run("poles", "0.6", "1.15", "--params", str(f), "--json")
    assert code == 0, err
    code, js5, _ = run("poles", "0.6", "1.15", "--json")
    got, want = json.loads(js)["modes"], json.loads(js5)["modes"]
    assert len(got) == 2
    for g, w in zip(got, want):
        assert g["f_hz"] == pytest.approx(w["f_hz"], rel=1e-9)
        assert g["zeta"] == pytest.approx(w["zeta"], rel=1e-9)


def test_poles_figure(tmp_path):
    png = tmp_path / "pose.png"
    code, _, err = run("poles", "0.02", "-0.01", "3", "--preset", "3prr", "--figure", str(png))
    assert code == 0, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ----------------------------------------------------------------------------- pkm study map
@pytest.fixture(scope="module")
def planar_map(tmp_path_factory):
    out = tmp_path_factory.mktemp("map")
    code, text, err = run("study", "map", "--preset", "3rrr", "--grid", "24", "--phi", "0", "12",
                          "--out", str(out))
    return out, code, text, err


def test_map_slices_files_and_masked_cells(planar_map):
    out, code, text, err = planar_map
    assert code == 0, err
    assert "study map: slices" in err                                   # progress
    assert text.startswith("24x24 x 2 slices in ") and "φ = 12 deg: " in text
    assert {p.name for p in out.iterdir()} >= {"map.png", "map.npz", "map.csv", "map.json"}
    doc = json.loads((out / "map.json").read_text())
    assert doc["phis_deg"] == [0.0, 12.0] and doc["grid"] == 24 and doc["modes"] == ["low", "mid", "high"]
    z = np.load(out / "map.npz")
    assert z["f_low"].shape == (2, 24, 24) and list(z["phi_deg"]) == [0.0, 12.0]
    reach = z["reachable"]
    assert 0 < reach.sum() < reach.size                                 # some cells out of reach
    assert np.all(np.isnan(z["f_low"][~reach])) and np.all(np.isnan(z["A_sigma_ratio"][~reach]))
    for i, s in enumerate(doc["slices"]):
        assert s["unreachable_cells"] == int((~reach[i]).sum()) > 0
    with open(out / "map.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 24 * 24 and {r["phi_deg"] for r in rows} == {"0", "12"}
    masked = [r for r in rows if r["reachable"] == "0"]
    assert masked and all(r["f_low"] == "" and r["A_sigma_ratio"] == "" for r in masked)


def test_map_cells_equal_the_per_pose_modes_and_measures(planar_map):
    from pkm_msgs_py.robot import load_preset
    from pkm_plant.planar_model import PlanarModel
    from pkm_shaper.planar_modal import modes_at_pose

    out = planar_map[0]
    z = np.load(out / "map.npz")
    m = PlanarModel(load_preset("3rrr"))
    X, Y = np.meshgrid(z["x"], z["y"])
    good = np.argwhere(np.isfinite(z["f_low"][1]))
    for i, j in good[:: max(1, len(good) // 6)]:
        q, modes = modes_at_pose(m, (X[i, j], Y[i, j], math.radians(12.0)))
        assert z["f_low"][1, i, j] == pytest.approx(modes[0].f_hz, rel=1e-9)
        assert z["zeta_high"][1, i, j] == pytest.approx(modes[2].zeta, rel=1e-9)
        me = m.measures(q)
        for key in ("A_sigma_ratio", "det_A", "B_min_abs_normalised"):
            assert z[key][1, i, j] == pytest.approx(me[key], rel=1e-9, abs=1e-12)


def test_map_phi_on_the_five_bar_is_an_error(tmp_path):
    code, _, err = run("study", "map", "--phi", "5", "--out", str(tmp_path))
    assert code == 2 and err.startswith("pkm study: error: --phi: robot 'paper' is the five-bar")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- mechanism figure
def test_mechanism_snapshots_of_a_move(tmp_path):
    from bringup_scripts.studies.robot_figure import save_mechanism_snapshots, snapshot_times
    from pkm_msgs_py.robot import load_preset
    from pkm_plant.planar_model import PlanarModel

    desc = load_preset("3rpr")
    m = PlanarModel(desc)
    t = np.linspace(0.0, 3.0, 301)
    a = 1.0 - np.exp(-2.0 * t) * np.cos(9.0 * t)                # a decaying oscillation to the goal
    start, goal = np.array([-0.05, 0.05, -0.1]), np.array([0.05, -0.05, 0.1])
    pose = start + a[:, None] * (goal - start)
    q = np.array([m.ik(p) for p in pose])
    times = snapshot_times(t, pose, 5)
    assert len(times) == 5 and times[0] == 0.0 and np.all(np.diff(times) > 0)
    settled = np.abs(a - a[-1]) <= 0.02 * abs(a[0] - a[-1])     # the band around the final pose
    t_rest = t[np.nonzero(~settled)[0][-1] + 1]
    assert times[-1] == pytest.approx(t_rest)
    png = save_mechanism_snapshots(tmp_path / "step.png", desc, t, q, pose, 5)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match=r"q has shape \(301, 5\): expected \(301, 7\)"):
        save_mechanism_snapshots(tmp_path / "bad.png", desc, t, q[:, :5])


# ----------------------------------------------------------------------------- pkm study robustness
def test_robustness_of_the_modes(tmp_path):
    code, js, err = run("study", "robustness", "--preset", "3rrr", "--pose", "0.02,-0.01,3", "--runs", "30",
                        "--families", "zv,zvd", "--out", str(tmp_path), "--json")
    assert code == 0, err
    doc = json.loads(js)
    _, pj, _ = run("poles", "0.02", "-0.01", "3", "--preset", "3rrr", "--json")
    for got, want in zip(doc["nominal_modes"], json.loads(pj)["modes"]):
        assert got["f_hz"] == pytest.approx(want["f_hz"], rel=1e-12) and got["label"] == want["label"]
    # every mass and inertia scaled by l scales M by l: f and zeta as l^-1/2, so the elasticities
    # over the inertial parameters sum to -1/2 for every mode
    inertial = doc["config"]["perturbed"]
    assert len(inertial) == 3 * 2 * 2 + 2
    for key in ("f", "zeta"):
        total = np.sum([doc["elasticities"][p][key] for p in inertial], axis=0)
        assert np.allclose(total, -0.5, atol=1e-4), (key, total)
    assert all(abs(v) < 1e-3 for p in ("control.kd[0]", "control.kd[1]", "control.kd[2]")
               for v in doc["elasticities"][p]["f"])            # f = |s|: kd moves zeta, omega_n hardly
    assert all(abs(v) > 0.05 for p in ("control.kd[0]", "control.kd[1]", "control.kd[2]")
               for v in doc["elasticities"][p]["zeta"][:1])
    with open(tmp_path / "robustness_samples.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 30
    fac = np.array([[float(r[p]) for p in inertial] for r in rows])
    assert fac.min() >= 0.9 and fac.max() <= 1.1
    f_low = np.array([float(r["f_low_hz"]) for r in rows]) / doc["nominal_modes"][0]["f_hz"] - 1
    assert np.all(np.abs(f_low) <= 0.9 ** -0.5 - 1 + 1e-9)
    assert max(float(r["V_zv_worst"]) for r in rows) == pytest.approx(doc["summary"]["zv"]["worst_V"]["max"],
                                                                     rel=1e-5)
    assert {p.name for p in tmp_path.iterdir()} >= {"robustness.json", "robustness.md", "robustness.png"}
    code, _, err = run("study", "robustness", "--preset", "3rrr", "--move", "B", "--out", str(tmp_path))
    assert code == 2 and "--move B: the trajectories A, B, C are the five-bar's" in err
