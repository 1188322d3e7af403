"""Every node, and `pkm up`, exits cleanly (status 0) within 2 s of SIGINT and of SIGTERM,
with either executor, and leaves no child process behind."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from rosutil import PRESET, ROOT, Graph, GraphProbe, start_graph, wait_for  # noqa: E402

pytestmark = pytest.mark.ros
LIMIT_S = 2.0
SIGNALS = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM}


def _exit_time(popen, sig):
    t0 = time.monotonic()
    popen.send_signal(sig)
    try:
        rc = popen.wait(timeout=10)
    except subprocess.TimeoutExpired:
        popen.kill()
        popen.wait()
        return None, 10.0
    return rc, time.monotonic() - t0


@pytest.mark.parametrize("executor", ["events", pytest.param("single", marks=pytest.mark.slow)])
@pytest.mark.parametrize("signame", list(SIGNALS))
def test_each_node_exits_cleanly_within_2_s_of_the_signal(tmp_path, signame, executor):
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        procs = start_graph(g, executor)
        pr.wait_running()
        results = {}
        for name, p in procs.items():            # one at a time: the others are busy meanwhile
            results[name] = _exit_time(p.popen, SIGNALS[signame])
        for name, (rc, dt) in results.items():
            log = procs[name].log()
            assert rc == 0 and dt <= LIMIT_S, f"{name}: status {rc} after {dt:.2f} s\n{log}"
            assert "Traceback" not in log and "Exception" not in log, log


def _children_of(pid):
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


UP_CASES = [("SIGINT", "events", False), ("SIGTERM", "events", False), ("SIGINT", "single", True),
            ("SIGTERM", "single", True), ("SIGINT", "single", False), ("SIGTERM", "single", False),
            ("SIGINT", "events", True), ("SIGTERM", "events", True)]


@pytest.mark.parametrize("signame, executor, single", [
    pytest.param(*c, marks=[pytest.mark.slow] if i >= 4 else [],
                 id=f"{c[0]}-{c[1]}-{'one' if c[2] else 'three'}")
    for i, c in enumerate(UP_CASES)])
def test_pkm_up_exits_cleanly_within_2_s_and_leaves_no_child(tmp_path, signame, executor, single):
    g = Graph(tmp_path)
    argv = [str(Path(sys.executable).parent / "pkm"), "up", "--params", str(PRESET), "--namespace", g.ns,
            "--executor", executor, "--status-period", "1"] + (["--single-process"] if single else [])
    up = g.spawn("pkm_up", argv)
    try:
        with GraphProbe(g) as pr:
            pr.wait_running()
        children = _children_of(up.pid)
        pids = [int(p) for p in re.findall(r"started \w+ \(pid (\d+)\)", up.log())]
        assert len(pids) == (0 if single else 3) and set(pids) <= set(children)
        rc, dt = _exit_time(up.popen, SIGNALS[signame])
        log = up.log()
        assert rc == 0 and dt <= LIMIT_S, f"pkm up: status {rc} after {dt:.2f} s\n{log}"
        assert "Traceback" not in log, log
        assert signame in log and ("stopped: plant 0, controller 0, shaper 0" in log or single), log
        wait_for(lambda: not any(_alive(c) for c in children), 2.0, what="no child left")
    finally:
        g.stop_all(signal.SIGKILL)
        for c in _children_of(up.pid):
            os.kill(c, signal.SIGKILL)


def test_pkm_up_refuses_a_bad_robot_description_before_starting_anything(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(PRESET.read_text().replace("mp: 0.5 ", "mp: -0.5 "))
    up = subprocess.run([str(Path(sys.executable).parent / "pkm"), "up", "--params", str(bad)],
                        capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert up.returncode == 2 and "robot.mp" in up.stderr and "started" not in up.stdout, up


def test_pkm_up_stops_the_graph_when_a_node_exits(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(PRESET.read_text() + "    plant:\n      dt: -1.0\n")
    g = Graph(tmp_path)
    up = g.spawn("pkm_up", [str(Path(sys.executable).parent / "pkm"), "up", "--params", str(bad),
                            "--namespace", g.ns])
    try:
        assert up.wait(30) == 1, up.log()
        log = up.log()
        assert "plant exited with status 2" in log and "plant.dt = -1.0" in log, log
        assert "stopped: plant 2, controller 0, shaper 0" in log, log
    finally:
        g.stop_all(signal.SIGKILL)
