"""The live view's ROS-free half (bringup_scripts.graph.foxglove_view): the scene from joint values,
the decimation of the plot channels, goal answers as log lines, the shaper's modes, and the
scene encoded as a foxglove.SceneUpdate read back from its bytes."""

import math

import numpy as np
import pytest

from bringup_scripts.graph import foxglove_view as fv
from pkm_msgs_py.markers import mechanism_points, planar_mechanism_points
from pkm_msgs_py.robot import load_preset
from pkm_plant.kinematics import inverse_kinematics

PAPER = load_preset("paper")
NAMES = ["theta1", "phi1", "theta2", "phi2"]


def q_at(x, y):
    return np.asarray(inverse_kinematics(PAPER, (x, y)), float)


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_five_bar_scene_puts_links_joints_and_platform_where_the_kinematics_do():
    q = q_at(0.7, 1.15)
    s = fv.scene_entities(PAPER, q, goal=(0.6, 1.1))
    ents = {e["id"]: e for e in s["entities"]}
    assert set(ents) == {"links", "joints", "platform", "path", "goal"}
    pts = mechanism_points(PAPER, q)
    for j, line in enumerate(ents["links"]["lines"]):
        np.testing.assert_allclose(line["points"], [pts["bases"][j], pts["elbows"][j], pts["tips"][j]])
    np.testing.assert_allclose(s["platform"], (0.7, 1.15), atol=1e-9)
    np.testing.assert_allclose(ents["goal"]["spheres"][0]["p"], (0.6, 1.1))
    assert s["measure"] == pytest.approx(abs(math.sin(q[1] - q[3])))
    assert s["margin"] == PAPER.min_parallel_sin
    # far from the parallel singularity: the chains' own colours (chain 1 blue, chain 2 orange)
    assert ents["links"]["lines"][0]["colours"][0] != ents["links"]["lines"][1]["colours"][0]


def test_links_turn_orange_then_red_as_the_singularity_margin_nears():
    m = PAPER.min_parallel_sin
    q = q_at(0.7, 1.15)
    cols = lambda q: {c for ln in fv.scene_entities(PAPER, q)["entities"][0]["lines"]  # noqa: E731
                      for c in ln["colours"]}
    near = q.copy()
    near[3] = near[1] - math.asin(1.5 * m)           # |sin(phi1 - phi2)| = 1.5 margin
    below = q.copy()
    below[3] = below[1] - math.asin(0.5 * m)
    assert cols(near) == {(1.0, 0.6, 0.0, 1.0)}
    assert cols(below) == {(0.85, 0.1, 0.1, 1.0)}
    assert len(cols(q)) == 4                         # two chains x proximal/distal shades


def test_planar_scene_follows_planar_mechanism_points():
    desc = load_preset("3rrr")
    w = np.linspace(0.2, 1.4, desc.n_joints)          # any joint values: the drawing is open-chain kinematics
    pts = planar_mechanism_points(desc, w)
    s = fv.scene_entities(desc, w)
    lines = s["entities"][0]["lines"]
    assert len(lines) == len(desc.chains)
    for line, chain in zip(lines, pts["chains"]):
        np.testing.assert_allclose(line["points"], chain)
    np.testing.assert_allclose(s["platform"], pts["pose"][:2])
    assert s["measure"] is None


def test_planar_links_are_coloured_by_the_type2_ratio_of_pkm_plant():
    from pkm_plant.planar_model import PlanarModel
    desc = load_preset("3rrr")
    model = PlanarModel(desc)
    q = model.rest_state(desc.home)[:model.n]
    w = model.joint_values(q)
    pm = fv.PlanarMeasure(desc)
    assert pm(w) == pytest.approx(model.measures(q)["A_sigma_ratio"], rel=1e-9)
    s = fv.scene_entities(desc, w, planar_measure=pm)
    assert s["measure"] == pm(w) and s["margin"] == desc.min_type2_ratio
    cols = {c for ln in s["entities"][0]["lines"] for c in ln["colours"]}
    assert s["measure"] >= 2 * s["margin"] and len(cols) == 6     # home: far from it, the chains' shades
    pm.margin = 2 * s["measure"]                     # the same pose against a margin above it: red
    red = fv.scene_entities(desc, w, planar_measure=pm)
    assert {c for ln in red["entities"][0]["lines"] for c in ln["colours"]} == {(0.85, 0.1, 0.1, 1.0)}


def test_plot_channels_are_decimated_to_100_hz_of_graph_time():
    vm = fv.ViewModel(PAPER, clock=Clock())
    q = q_at(0.7, 1.15)
    out = [vm.on_joint_state(k * 1e-3, NAMES, q, [0.0] * 4, [0.1] * 4) for k in range(1000)]
    sent = [o for o in out if o is not None]
    assert len(sent) == 100                          # 1 s at 1 kHz -> 100 samples
    assert sent[1]["t"] - sent[0]["t"] == pytest.approx(0.01)
    assert sent[0]["position"]["phi2"] == pytest.approx(q[3]) and sent[0]["effort"]["theta1"] == 0.1
    refs = [vm.on_reference(k * 1e-3, ["theta1", "theta2"], q[[0, 2]], [0, 0]) for k in range(50)]
    assert sum(r is not None for r in refs) == 5
    # a graph restarted (time back to 0) is followed at once
    assert vm.on_joint_state(0.0, NAMES, q) is not None


def test_energy_is_kinetic_plus_the_gains_potential_against_the_reference():
    vm = fv.ViewModel(PAPER, clock=Clock())
    q = q_at(0.7, 1.15)
    vm.on_joint_state(0.0, NAMES, q, [0.0] * 4)
    assert vm.energy(0.0) is None                   # no reference yet
    vm.on_joint_state(0.0, NAMES, q + np.nan, [0.0] * 4)     # a non-finite sample is not drawn
    vm.on_reference(0.0, ["theta1", "theta2"], q[[0, 2]] + [0.01, -0.02])
    e = vm.energy(0.0)
    kp = np.asarray(PAPER.kp, float)
    assert e["kinetic_J"] == 0.0
    assert e["energy_J"] == pytest.approx(0.5 * (kp[0] * 0.01 ** 2 + kp[1] * 0.02 ** 2))
    vm.on_joint_state(0.02, NAMES, q, [0.5, 0.0, 0.0, 0.0])
    assert vm.energy(0.02)["kinetic_J"] > 0


def test_planar_energy_uses_the_model_coordinates_behind_the_joint_values():
    from pkm_plant.planar_model import PlanarModel
    desc = load_preset("3rrr")
    model = PlanarModel(desc)
    q = model.rest_state(desc.home)[:model.n]
    qd = np.linspace(0.1, 0.3, model.n)
    w, wd = model.joint_values(q), model.T @ qd
    vm = fv.ViewModel(desc, clock=Clock())
    vm.on_joint_state(0.0, desc.joint_names, w, wd)
    r = model.actuated(q) + np.array([0.01, -0.02, 0.03])
    vm.on_reference(0.0, [desc.joint_names[i] for i in model.act], r)
    e = vm.energy(0.0)
    kinetic = 0.5 * qd @ model.mass_matrix(q) @ qd
    assert e["kinetic_J"] == pytest.approx(kinetic, rel=1e-9) and kinetic > 0
    kp = np.asarray(desc.kp, float)
    potential = 0.5 * float(kp @ np.array([0.01, 0.02, 0.03]) ** 2)
    assert e["energy_J"] == pytest.approx(kinetic + potential, rel=1e-9)


def test_scene_rate_is_bounded_and_the_path_grows_with_the_platform():
    clock = Clock()
    vm = fv.ViewModel(PAPER, clock=clock)
    assert vm.scene() is None                        # nothing seen yet
    vm.on_goal_status({"state": "accepted", "goal_id": 1, "x": 0.75, "y": 1.15})
    scenes = []
    for k in range(300):                             # 0.3 s of 1 kHz states, E moving in x
        clock.t = k * 1e-3
        vm.on_joint_state(k * 1e-3, NAMES, q_at(0.7 + 0.05 * k / 300, 1.15))
        s = vm.scene()
        if s is not None:
            scenes.append(s)
    assert 8 <= len(scenes) <= 10                    # <= 30 Hz of wall time
    assert vm.scene() is None                        # nothing new: no scene
    ids = [{e["id"] for e in s["entities"]} for s in scenes]
    assert ids[0] == {"links", "joints", "platform", "path", "goal"}
    assert all("goal" not in i for i in ids[1:])     # sent again when it changes or after FULL_EVERY_S
    last = {e["id"]: e for e in scenes[-1]["entities"]}
    path = last["path"]["lines"][0]["points"]        # E moved 5 cm: one point per 2 mm
    assert len(path) == len(scenes) and path[0][0] == pytest.approx(0.7, abs=1e-6)
    assert np.all(np.diff(path[:, 0]) >= fv.PATH_STEP_M - 1e-9)
    np.testing.assert_allclose(scenes[0]["entities"][4]["spheres"][0]["p"], (0.75, 1.15))
    for k in range(2):                               # at rest: no new path point, no path entity
        clock.t += 0.1
        vm.on_joint_state(0.4 + 0.1 * k, NAMES, q_at(0.7 + 0.05 * 299 / 300, 1.15))
        assert {e["id"] for e in vm.scene()["entities"]} == {"links", "joints", "platform"}
    clock.t += fv.FULL_EVERY_S
    vm.on_joint_state(1.5, NAMES, q_at(0.7 + 0.05 * 299 / 300, 1.15))
    assert {e["id"] for e in vm.scene()["entities"]} == set(ids[0])
    vm.on_goal_status({"state": "accepted", "goal_id": 2, "x": 0.7, "y": 1.15})
    assert len(vm.path) == 0                         # a new goal starts a new path


def test_goal_answers_become_log_lines_and_bad_joint_names_one_line():
    vm = fv.ViewModel(PAPER)
    assert vm.on_goal_status({"state": "accepted", "goal_id": 3, "x": 0.7, "y": 1.15}) == {
        "level": "info", "message": "goal 3 (0.7, 1.15) accepted"}
    rej = vm.on_goal_status({"state": "rejected", "goal_id": 4, "x": 0.6, "y": 2.0, "reason": "unreachable"})
    assert rej["level"] == "warning" and rej["message"].endswith("rejected: unreachable")
    assert vm.on_goal_status({"state": "failed", "goal_id": 5})["level"] == "error"
    with pytest.raises(ValueError, match="no joint 'phi2'"):
        vm.on_joint_state(0.0, ["theta1", "phi1", "theta2"], [0.0, 0.0, 0.0])
    vm.on_joint_state(0.001, ["theta1", "phi1", "theta2"], [0.0, 0.0, 0.0])   # kept, not converted yet
    with pytest.raises(ValueError, match="no joint 'phi2'"):
        vm.scene()


def test_shaper_modes_are_plottable_by_label():
    vm = fv.ViewModel(PAPER)
    # as the shaper's status carries them: (label, f_hz, zeta[, f_min, f_max]) per mode
    doc = vm.on_shaper_status({"moving": True, "poles": [["low", 2.5, 0.05], ["high", 7.1, 0.02, 7.0, 7.3]],
                               "last_design": {"status": "final", "pre_pct": 1.2, "residual_energy_J": 1e-4}})
    assert doc["f_hz"] == {"low": 2.5, "high": 7.1} and doc["zeta"]["high"] == 0.02
    assert doc["moving"] and doc["design"]["pre_pct"] == 1.2
    assert vm.on_shaper_status({})["modes"] == []
    rest = vm.on_shaper_status({"goal_modes": [{"label": "low", "f_hz": 2.4, "zeta": 0.04}],
                                "poles": [["low", 9, 9]]})
    assert rest["f_hz"] == {"low": 2.4}                # where the reference rests, first
    assert vm.on_shaper_status({"poles": [["given", None, None]]})["modes"] == []    # a given shaper


def test_scene_update_encodes_the_points_it_is_given():
    pytest.importorskip("foxglove")
    q = q_at(0.7, 1.15)
    s = fv.scene_entities(PAPER, q, goal=(0.6, 1.1), path=[(0.6, 1.15), (0.65, 1.15), (0.7, 1.15)])
    payload = fv.scene_update(s, 1_500_000_000).encode()
    lines = fv.scene_lines(payload)
    assert set(lines) == {"links", "joints", "platform", "path", "goal"}
    pts = mechanism_points(PAPER, q)
    # LINE_LIST: each segment's two ends
    np.testing.assert_allclose(lines["links"][0], [pts["bases"][0], pts["elbows"][0],
                                                   pts["elbows"][0], pts["tips"][0]])
    np.testing.assert_allclose(lines["path"][0][[0, -1]], [(0.6, 1.15), (0.7, 1.15)])
    log = fv.log_message({"level": "warning", "message": "goal 4 rejected"}, 5, "/pkm/goal").encode()
    assert b"goal 4 rejected" in log


def test_decode_protobuf_reads_varints_doubles_and_nested_bytes():
    import struct
    msg = bytes([0x08, 0x96, 0x01]) + bytes([0x11]) + struct.pack("<d", 1.25) + bytes([0x1a, 0x02]) + b"hi"
    assert fv.decode_protobuf(msg) == {1: [150], 2: [1.25], 3: [b"hi"]}
    with pytest.raises(ValueError, match="wire type 7"):
        fv.decode_protobuf(bytes([0x0f]))


def test_the_live_layout_plots_fields_the_channels_carry():
    import json
    from pathlib import Path
    layout = json.loads((Path(__file__).resolve().parents[2] / "docs" / "foxglove_live.json").read_text())
    config = layout["configById"]
    topics = fv.channel_topics("/pkm")
    assert set(config["3D!live"]["topics"]) == {topics["scene"]}
    assert config["Log!goals"]["topicToRender"] == topics["goals"]
    vm = fv.ViewModel(PAPER)
    q = q_at(0.7, 1.15)
    payloads = {topics["joints"]: vm.on_joint_state(0.0, NAMES, q, [0.0] * 4, [0.0] * 4),
                topics["reference"]: vm.on_reference(0.0, ["theta1", "theta2"], q[[0, 2]], [0, 0]),
                topics["effort"]: vm.on_effort(0.0, ["theta1", "theta2"], [0.1, 0.2]),
                topics["energy"]: vm.energy(0.0),
                topics["modes"]: vm.on_shaper_status({"poles": [["low", 2.5, 0.05], ["high", 7.1, 0.02]]})}
    paths = [p["value"] for k, panel in config.items() if k.startswith("Plot!") for p in panel["paths"]]
    assert len(paths) >= 10
    for path in paths:
        topic, *fields = path.split(".")
        value = payloads[topic]
        for f in fields:
            value = value[f]
        assert isinstance(value, float), path


def test_the_docs_picture_is_drawn_from_the_scene_bytes(tmp_path):
    pytest.importorskip("foxglove")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    q = q_at(0.7, 1.15)
    payload = fv.scene_update(fv.scene_entities(PAPER, q, goal=(0.6, 1.1)), 0).encode()
    spheres = fv.scene_spheres(payload)
    assert spheres["goal"][0][:3] == pytest.approx((0.6, 1.1, 0.06))
    np.testing.assert_allclose(spheres["platform"][0][:2], (0.7, 1.15), atol=1e-9)
    fig, ax = plt.subplots()
    fv.draw_scene(payload, ax)
    assert len(ax.lines) == 4                        # two chains x (proximal, distal)
    np.testing.assert_allclose(ax.lines[1].get_xydata()[-1], (0.7, 1.15), atol=1e-9)     # chain 1's tip: E
    assert len(ax.patches) == sum(len(v) for v in spheres.values())
    plt.close(fig)
    fv.picture(tmp_path / "scene.png")
    assert (tmp_path / "scene.png").stat().st_size > 10_000


def test_pkm_up_foxglove_and_pkm_view_addresses_parse_or_fail_in_one_line(capsys):
    from bringup_scripts import cli
    ap = cli.build_parser("up")
    assert ap.parse_args(["up", "--foxglove"]).foxglove == ("127.0.0.1", 8765)
    assert ap.parse_args(["up", "--foxglove", "0.0.0.0:9000"]).foxglove == ("0.0.0.0", 9000)
    assert ap.parse_args(["up", "--foxglove", ":0"]).foxglove == ("127.0.0.1", 0)
    assert ap.parse_args(["up"]).foxglove is None
    for bad in ("8765", "host:port", "127.0.0.1:70000"):
        with pytest.raises(SystemExit):
            ap.parse_args(["up", "--foxglove", bad])
        assert f"{bad!r} is not HOST:PORT" in capsys.readouterr().err
    view = cli.build_parser("view")
    args = view.parse_args(["view"])
    assert (args.host, args.port, args.preset, args.params) == ("127.0.0.1", 8765, None, None)
    with pytest.raises(SystemExit):
        view.parse_args(["view", "--port", "70000"])
    assert "a TCP port is 0..65535" in capsys.readouterr().err
