"""pkm animate: runs read from traces and recordings, and the animation written (frames, size, motion)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from bringup_scripts.simulation.planar_runner import PlanarScenario, run_planar, write_planar_trace
from bringup_scripts.studies import animation as an
from pkm_msgs_py.robot import load_preset
from pkm_plant.planar_model import PlanarModel

PKM = [sys.executable, "-m", "bringup_scripts.cli"]
GOAL = (0.04, 0.03, math.radians(6.0))


@pytest.fixture(scope="module")
def rrr_trace(tmp_path_factory) -> Path:
    robot = load_preset("3rrr")
    r = run_planar(robot, PlanarScenario(start=(0.0, 0.0, 0.0), goal=GOAL, duration=1.0, trace_rate=200.0))
    return write_planar_trace(r, tmp_path_factory.mktemp("anim") / "rrr.csv")


def test_a_planar_trace_reads_back_as_the_configurations_of_its_poses(rrr_trace):
    robot = load_preset("3rrr")
    run = an.load_run(rrr_trace, robot, "unshaped")
    m = PlanarModel(robot)
    poses = np.array([m.pose(q) for q in run.q])
    # every joint's value (relative angles, wrapped) back to the model's coordinates: the pose of
    # each is the trace's own x, y, phi column
    assert np.abs(poses - run.path).max() < 1e-9
    assert np.allclose(m.joint_values(run.q[-1]) % (2 * np.pi),
                       np.loadtxt(rrr_trace, delimiter=",", skiprows=1)[-1, 1:10] % (2 * np.pi), atol=1e-9)
    assert run.goal == pytest.approx(GOAL, abs=1e-9)        # the pose of the last reference
    assert run.energy is not None and run.energy[0] > 10 * run.energy[-1]      # 1 s of an unshaped step


def test_pkm_animate_writes_a_gif_of_the_runs_moving(rrr_trace, tmp_path):
    out = tmp_path / "move.gif"
    p = subprocess.run([*PKM, "animate", f"a={rrr_trace}", f"b={rrr_trace}", "--preset", "3rrr",
                        "--out", str(out), "--fps", "10", "--duration", "0.5", "--quiet"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "wrote" in p.stdout and "2 runs" in p.stdout
    im = Image.open(out)
    assert im.format == "GIF" and im.n_frames == 6            # t = 0, 0.1, ..., 0.5 s
    frames = []
    for k in (0, 5):
        im.seek(k)
        frames.append(np.asarray(im.convert("RGB"), dtype=int))
    w, h = im.size
    assert w > h                                             # two panels side by side
    assert np.abs(frames[0] - frames[1]).sum() > 0           # the robot moved between first and last
    assert list(tmp_path.iterdir()) == [out]                 # nothing else left behind


def test_bad_runs_and_formats_are_refused_in_one_line_and_write_nothing(rrr_trace, tmp_path):
    cases = [
        (["animate", str(rrr_trace), "--out", str(tmp_path / "x.gif")], "not a trace of the robot 'paper'"),
        (["animate", str(tmp_path / "none.csv"), "--out", str(tmp_path / "x.gif")], "no such file"),
        (["animate", str(rrr_trace), "--preset", "3rrr", "--out", str(tmp_path / "x.avi")], "unknown format"),
    ]
    if an.ffmpeg() is None:
        cases.append((["animate", str(rrr_trace), "--preset", "3rrr", "--out", str(tmp_path / "x.mp4")],
                      "needs ffmpeg"))
    for argv, why in cases:
        p = subprocess.run([*PKM, *argv], capture_output=True, text=True, timeout=60)
        one_line = len(p.stderr.strip().splitlines()) == 1
        assert p.returncode == 1 and why in p.stderr and one_line, (argv, p.stderr)
    assert list(tmp_path.iterdir()) == []


def test_a_five_bar_recording_is_drawn_from_its_joint_states(tmp_path):
    rec, gif = tmp_path / "rec", tmp_path / "sim.gif"
    p = subprocess.run([*PKM, "simulate", "--start", "0.6,1.15", "--goal", "0.65,1.15", "--duration", "0.6",
                        "--shaper", "zv", "--design", "mean", "--record", str(rec), "--animate", str(gif)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert f"wrote {gif}" in p.stdout
    sim = Image.open(gif)                                 # pkm simulate --animate: unshaped | shaped
    assert sim.format == "GIF" and sim.size[0] > 1.3 * sim.size[1] and sim.n_frames >= 10
    run = an.load_run(rec)
    assert run.goal == pytest.approx((0.65, 1.15))
    assert run.path[-1] == pytest.approx((0.65, 1.15), abs=0.01)
    m = PlanarModel(an.as_planar(run.robot))
    assert np.abs(np.array([m.pose(q)[:2] for q in run.q[::50]]) - run.path[::50]).max() < 1e-9
    out = an.animate([run], tmp_path / "one.gif", fps=10, duration=0.3)
    assert Image.open(out).n_frames == 4
