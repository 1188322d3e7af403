"""`pkm up` / `pkm goal` as a user runs them, side-by-side graphs, sim time, realtime mode,
and the launch file (which cannot run here: no ros2 launch)."""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped

from pkm_msgs_py import topics as tp
from pkm_msgs_py.convert import stamp_ns, status_values

sys.path.insert(0, str(Path(__file__).parent))
from rosutil import (PRESET, ROOT, Graph, GraphProbe, goal_msg, last_step, start_graph,  # noqa: E402
                     wait_for)

pytestmark = pytest.mark.ros
PKM = str(Path(sys.executable).parent / "pkm")
LAUNCH = ROOT / "bringup_scripts" / "bringup_scripts" / "launch" / "pkm.launch.py"


def _pkm(g, *args, timeout=120):
    return subprocess.run([PKM, *args], env=g.env, capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def _pkm_started(g, started, *args):
    """`pkm goal` as a child process, not waited for (appended to ``started``, to be killed if a
    test fails first): each one stays >= 3 s (its goal's keep-alive, graph/bringup.py GoalClient.close),
    so the independent ones run side by side."""
    p = subprocess.Popen([PKM, *args], env=g.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         cwd=ROOT)
    started.append(p)
    return p


def _finished(p, timeout=120):
    out, err = p.communicate(timeout=timeout)
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def test_pkm_goal_wait_prints_the_metrics_of_the_move(tmp_path):
    g, started = Graph(tmp_path), []
    # no graph in /nobody_here: runs its 3 s timeout while the graph starts
    nobody = _pkm_started(g, started, "goal", "0.6", "1.1", "--namespace", "/nobody_here", "--timeout", "3")
    g.spawn("pkm_up", [PKM, "up", "--namespace", g.ns, "--shaper", "zv", "--design", "mean"])
    try:
        with GraphProbe(g) as pr:
            pr.wait_running()
        done = _pkm(g, "goal", "0.7", "1.15", "--wait", "--json", "--namespace", g.ns)
        assert done.returncode == 0, done.stderr
        doc = json.loads(done.stdout)
        m = doc["metrics"]
        assert m["settling_time_s"] is not None and 0 < m["settling_time_s"] < 5
        assert m["pre_pct"] is not None and m["pre_pct"] < 5          # shaped: little residual energy
        assert doc["offline"]["max_abs_dq_rad"] <= 1e-9 and doc["offline"]["graph_was_at_rest"]
        text = _pkm_started(g, started, "goal", "0.65", "1.15", "--wait", "--namespace", g.ns)
        # meanwhile two goals the shaper rejects (they leave the move and the reference as they are)
        bad = _pkm_started(g, started, "goal", "0.6", "2.0", "--namespace", g.ns)
        frame = _pkm_started(g, started, "goal", "0.6", "1.1", "--frame", "map", "--namespace", g.ns)
        text, bad, frame = _finished(text), _finished(bad), _finished(frame)
        assert text.returncode == 0 and "settling time" in text.stdout and "PRE" in text.stdout, text
        assert bad.returncode == 1 and "rejected: unreachable" in bad.stdout, bad
        assert frame.returncode == 1 and "rejected: frame" in frame.stdout, frame
        nobody = _finished(nobody)
        assert nobody.returncode == 1 and "is `pkm up` running" in nobody.stderr, nobody
    finally:
        for p in started:
            if p.poll() is None:
                p.kill()
                p.wait(10)
        codes = g.stop_all()
    assert codes["pkm_up"] == 0, g.logs()
    log = g.procs[0].log()
    assert "goal 1 (0.7, 1.15) accepted" in log and "rejected: unreachable" in log


def test_two_graphs_side_by_side_in_two_namespaces_answer_their_own_goals(tmp_path):
    a, b = Graph(tmp_path), Graph(tmp_path)
    b.domain, b.env = a.domain, a.env                                   # one domain, two namespaces
    for gr in (a, b):
        gr.spawn("pkm_up", [PKM, "up", "--namespace", gr.ns, "--single-process", "--quiet"])
    try:
        with GraphProbe(a) as pa, GraphProbe(b) as pb:
            pa.wait_running()
            pb.wait_running()
            sa = pa.send_goal(0.7, 1.15)
            sb = pb.send_goal(0.6, 1.0)
            assert pa.answer(sa, "started")["goal"] == [0.7, 1.15]
            assert pb.answer(sb, "started")["goal"] == [0.6, 1.0]
            assert all(x.get("goal_stamp_ns") != sb for x in map(status_values, (m for _, m in pa.status)))
            assert all(x.get("goal_stamp_ns") != sa for x in map(status_values, (m for _, m in pb.status)))
    finally:
        ca, cb = a.stop_all(), b.stop_all()
    assert ca["pkm_up"] == 0 and cb["pkm_up"] == 0


def test_goal_topic_is_remappable(tmp_path):
    with Graph(tmp_path) as g:
        clicked = f"/clicked_point{g.ns.replace('/', '_')}"
        start_graph(g, shaper=["-r", f"goal:={clicked}"])
        with GraphProbe(g) as pr:
            pub = pr.node.create_publisher(PointStamped, clicked, tp.EVENTS_QOS)
            pr.wait_matched(pub)
            wait_for(lambda: last_step(pr.states) > 10, 60, what="the graph to run")
            pub.publish(goal_msg(0.7, 1.15, stamp_ns=42))
            assert pr.answer(42, "accepted")["goal"] == [0.7, 1.15]
            assert pr.goal_pub.get_subscription_count() == 0          # nobody on <ns>/goal any more


def test_use_sim_time_nodes_follow_the_plant_clock(tmp_path):
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        diags = pr.record(tp.DIAGNOSTICS, DiagnosticArray, tp.EVENTS_QOS)
        start_graph(g, controller=["-p", "use_sim_time:=true"], shaper=["-p", "use_sim_time:=true"])
        pr.wait_running()
        name = f"{g.ns}/controller"            # waited for: a diagnostic stamped in sim time (1 s timer)
        arr = wait_for(lambda: [m for _, m in list(diags) if m.status[0].name == name
                                and 0 < stamp_ns(m.header.stamp) < 10**12], 20, what="sim-time diagnostics")
        t_diag = stamp_ns(arr[-1].header.stamp) * 1e-9
        assert 0 < t_diag <= last_step(pr.states) * 1e-3 + 1e-9          # sim time, not wall time


def test_realtime_mode_steps_on_the_wall_clock_and_reports_its_timing(tmp_path):
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        diags = pr.record(tp.DIAGNOSTICS, DiagnosticArray, tp.EVENTS_QOS)
        start_graph(g, plant=["-p", "plant.mode:=realtime"], controller=["-p", "plant.mode:=realtime"])
        pr.wait_running()
        a = pr.answer(pr.send_goal(0.7, 1.15), "started")
        assert a["wait_s"] < 0.5                 # applied at one of the next states
        pr.wait_step(last_step(pr.states) + 2000, timeout=30)
        name = f"{g.ns}/plant"
        v = wait_for(lambda: [status_values(m.status[0]) for _, m in list(diags)
                              if m.status[0].name == name and status_values(m.status[0])["ticks"] > 1000
                              and status_values(m.status[0])["latency_us_p50"] is not None],
                     30, what="realtime statistics with the loop closed")[-1]
        assert v["mode"] == "realtime" and v["jitter_us_p50"] is not None and v["latency_us_p50"] is not None
        assert 0.5 < v["rtf"] < 1.2           # simulated time follows the wall clock (loaded CI: >= 0.5)


def test_launch_file_parses_and_declares_the_graph():
    tree = ast.parse(LAUNCH.read_text(), filename=str(LAUNCH))
    names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in names
    text = LAUNCH.read_text()
    for exe in ("plant", "controller", "shaper"):
        assert f'"{exe}")' in text
    try:
        import launch  # noqa: F401
        import launch_ros  # noqa: F401
    except ImportError:
        pytest.skip("launch / launch_ros are not installed (no ros2 launch here): parsed only")
    import importlib.util
    spec = importlib.util.spec_from_file_location("pkm_launch", LAUNCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.generate_launch_description().entities


def test_pkm_up_and_goal_help():
    for cmd in ("up", "goal"):
        out = subprocess.run([PKM, cmd, "--help"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0 and "--namespace" in out.stdout
    assert PRESET.is_file()
