"""Start-up faults, as a user meets them: every one ends in one line per process and a
non-zero exit, nothing is started that must then be torn down, no process outlives `pkm up`.

Real processes, bounded waits, every process stopped by pid.
"""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

sys.path.insert(0, str(Path(__file__).parent))
from rosutil import NODES, ROOT, new_domain, ros_env, wait_for  # noqa: E402

pytestmark = pytest.mark.ros
PKM = [sys.executable, "-m", "bringup_scripts.cli"]


def _yaml(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def _node(node, params, *extra, timeout=60):
    env = ros_env(new_domain())
    argv = [sys.executable, "-m", NODES[node], "--ros-args", "--params-file", str(params), *extra]
    return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=timeout, cwd=ROOT)


@pytest.mark.parametrize("node,text,needle", [
    ("shaper", "/**:\n  ros__parameters:\n    shaper: {familly: zvd}\n", "shaper.familly"),
    ("plant", "/**:\n  ros__parameters:\n    plant: {bogus_key: 3.0}\n", "plant.bogus_key"),
    ("controller", "/**:\n  ros__parameters:\n    robot: {foo: 1.0}\n", "robot.foo"),
])
def test_a_node_started_alone_refuses_an_unknown_key_in_one_line(tmp_path, node, text, needle):
    r = _node(node, _yaml(tmp_path, "p.yaml", text))
    fatal = [ln for ln in (r.stdout + r.stderr).splitlines() if "FATAL" in ln]
    assert r.returncode == 2 and len(fatal) == 1 and needle in fatal[0], r.stdout + r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("text,needle", [
    ("/**:\n  ros__parameters:\n    robot: {m1: [1\n", "not YAML"),
    ("- 1\n- 2\n", "expected a mapping"),
    (None, "No such file"),
])
def test_a_params_file_it_cannot_read_is_one_line_and_exit_2(tmp_path, text, needle):
    path = _yaml(tmp_path, "p.yaml", text) if text is not None else tmp_path / "missing.yaml"
    r = _node("plant", path)
    out = (r.stdout + r.stderr).strip().splitlines()
    assert r.returncode == 2 and len(out) == 1 and needle in out[0] and "Traceback" not in r.stderr, out


def test_an_integer_where_a_float_is_declared_is_taken_as_the_float(tmp_path):
    """`m1: 1` and `base1: [1, 0]` are what a user writes: the node runs (until stopped)."""
    p = _yaml(tmp_path, "p.yaml", "/**:\n  ros__parameters:\n    robot: {m1: 1, base1: [1, 0]}\n")
    env = ros_env(new_domain())
    argv = [sys.executable, "-m", NODES["controller"], "--ros-args", "--params-file", str(p)]
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=ROOT)
    try:
        line = wait_for(lambda: proc.poll() is not None or proc.stdout.readline(), 60, what="the node's log")
        assert proc.poll() is None, line
        assert "PD kp" in line
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def test_pkm_up_checks_before_starting_anything(tmp_path):
    env = ros_env(new_domain())
    bad = _yaml(tmp_path, "bad.yaml", "/**:\n  ros__parameters:\n    shaper: {familly: zvd}\n")
    r = subprocess.run(PKM + ["up", "--params", str(bad), "--duration", "5"], env=env, capture_output=True,
                       text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "shaper.familly" in r.stderr and "started" not in r.stdout
    existing = tmp_path / "rec"
    existing.mkdir()
    (existing / "x").write_text("")
    r = subprocess.run(PKM + ["up", "--record", str(existing), "--duration", "5"], env=env,
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "nothing was started" in r.stderr and "started" not in r.stdout
    assert len(r.stderr.strip().splitlines()) == 1


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(v) for v in out.split()]


def test_sigkill_of_pkm_up_record_takes_the_nodes_and_the_recorder_with_it(tmp_path):
    """PR_SET_PDEATHSIG: the nodes and the recorder get SIGTERM when `pkm up` dies of SIGKILL;
    the recorder closes its file first, so the recording reads."""
    env = ros_env(new_domain())
    rec = tmp_path / "rec"
    proc = subprocess.Popen(PKM + ["up", "--record", str(rec), "--quiet"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=ROOT, start_new_session=True)
    kids: list[int] = []
    try:
        wait_for(lambda: "recording to" in (proc.stdout.readline() or ""), 120, what="the recorder")
        # a checkpoint (every second) that counted messages: the graph runs, whatever the load
        wait_for(lambda: _recorded(rec) > 0, 120, interval=0.2, what="a checkpoint with messages")
        kids = _children(proc.pid)
        assert len(kids) >= 4, kids                      # plant, controller, shaper, recorder
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        wait_for(lambda: not [k for k in kids if _alive(k)], 30, what="every child to exit")
    finally:
        for k in kids + [proc.pid]:
            if _alive(k):
                os.kill(k, signal.SIGKILL)
    from rosbags.highlevel import AnyReader
    with AnyReader([rec]) as reader:
        assert reader.message_count > 0


def _recorded(directory: Path) -> int:
    """Messages counted by the last checkpoint's metadata.yaml (0 before the first one)."""
    try:
        info = yaml.safe_load((directory / "metadata.yaml").read_text())
    except (OSError, yaml.YAMLError):
        return 0
    try:
        return int(info["rosbag2_bagfile_information"]["message_count"])
    except (TypeError, KeyError, ValueError):
        return 0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return stat.exists() and stat.read_text().split()[2] != "Z"
