"""`pkm calibrate` against a live lockstep graph whose plant runs a robot the model does not
know (`pkm up --plant-params TRUE.yaml`: other masses, payload, friction, sensor noise and
quantisation), end to end: the excitation moves through the graph, the recording, the
identification, the tuned file; the shaper's family is set back afterwards."""

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from rosutil import ROOT, Graph  # noqa: E402

# the live calibration takes ~45 s of graph time; make test keeps the offline calibration (slow)
pytestmark = [pytest.mark.ros, pytest.mark.slow]
PKM = str(Path(sys.executable).parent / "pkm")


def test_pkm_calibrate_identifies_the_robot_behind_a_live_graph(tmp_path):
    from bringup_scripts.identification.calibration import random_robot, spread_points, write_params_file
    from pkm_msgs_py.robot import load_params_file, load_preset
    from pkm_plant.sensor import SensorSettings
    from pkm_shaper.modal import modes_at_point

    paper = load_preset("paper")
    true = random_robot(paper, 21)
    true_file = write_params_file(tmp_path / "true.yaml", true,
                                  SensorSettings(2e-5, 2 * np.pi / 2**18, 21))
    out = tmp_path / "tuned.yaml"
    t0 = time.monotonic()
    g = Graph(tmp_path)
    g.spawn("pkm_up", [PKM, "up", "--namespace", g.ns, "--mode", "lockstep", "--plant-params", str(true_file),
                       "--quiet"])
    try:
        done = subprocess.run([PKM, "calibrate", "--namespace", g.ns, "--out", str(out), "--moves", "5",
                               "--decay", "1.5", "--no-compare", "--json", "--timeout", "150"],
                              env=g.env, capture_output=True, text=True, timeout=170, cwd=ROOT)
    finally:
        codes = g.stop_all()
    wall = time.monotonic() - t0
    assert done.returncode == 0, done.stderr + g.logs()
    assert done.stderr.count("[pkm calibrate] move ") == 5
    doc = json.loads(done.stdout)
    assert len(doc["plan"]["goals"]) == 5 and Path(doc["recording"]).is_dir()
    tuned = load_params_file(out)
    for p in spread_points(paper, 12):
        for a, b in zip(modes_at_point(true, p)[1], modes_at_point(tuned, p)[1]):
            assert abs(b.f_hz / a.f_hz - 1) < 0.01 and abs(b.zeta / a.zeta - 1) < 0.10
    assert codes["pkm_up"] == 0, g.logs()
    log = g.procs[0].log()
    assert "goals 5 accepted 0 rejected" in log or "rejected" not in log, log
    shaper_log = log.split("new settings (shaper none")[-1]
    assert "new settings (shaper zv" in shaper_log, log                # the family is set back
    assert wall < 180, wall
