"""Goals with an orientation through a running lockstep 3-RRR graph: a goal_pose with a quaternion
that is not a unit rotation about z is refused (reason ``orientation``), ``pkm goal X Y --phi DEG
--wait --json`` moves the platform 0.05 m and 8 deg with PRE <= 0.1 % (the default refined
design), a point goal keeps that orientation (docs/graph.md, "Goals with an orientation"), and
the shaper does not answer a five-bar's joint_states (one line, ``mismatched`` in its status)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState

from pkm_msgs_py import topics as tp

sys.path.insert(0, str(Path(__file__).parent))
from rosutil import ROOT, Graph, GraphProbe, start_graph, wait_for  # noqa: E402

pytestmark = pytest.mark.ros
PKM = str(Path(sys.executable).parent / "pkm")
PARAMS = ROOT / "pkm_msgs_py" / "pkm_msgs_py" / "presets" / "3rrr.yaml"


def _pkm(g, *args, timeout=150):
    return subprocess.run([PKM, *args, "--namespace", g.ns, "--timeout", "120"], env=g.env,
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def _pose(x, y, q, stamp_ns):
    from pkm_msgs_py import convert as cv
    msg = PoseStamped(header=cv.header(cv.ns_stamp(stamp_ns), "world"))
    msg.pose.position.x, msg.pose.position.y = x, y
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = q
    return msg


def test_goal_pose_on_a_3rrr_refused_when_not_planar_and_pkm_goal_phi_moves_with_pre_under_0_1_pct(tmp_path):
    with Graph(tmp_path) as g:
        start_graph(g, params=PARAMS)
        with GraphProbe(g) as pr:
            pr.wait_running()
            pub = pr.publisher(tp.GOAL_POSE, PoseStamped, tp.GOAL_QOS)
            pr.wait_matched(pub)
            tilted = (math.sin(0.1), 0.0, 0.0, math.cos(0.1))          # a rotation about x
            pub.publish(_pose(0.01, 0.0, tilted, 11))
            pub.publish(_pose(0.01, 0.0, (0.0, 0.0, 0.0, 0.0), 12))    # an orientation left unset
            for stamp, words in ((11, "not a rotation about z"), (12, "not a unit quaternion")):
                a = pr.reply(stamp, timeout=60)
                assert (a["state"], a["reason"]) == ("rejected", "orientation") and words in a["why"], a

            res = _pkm(g, "goal", "0.05", "0", "--phi", "8", "--wait", "--json", "--preset", "3rrr")
            assert res.returncode == 0, (res.stdout[-2000:], res.stderr[-2000:], g.logs()[-3000:])
            doc = json.loads(res.stdout)
            assert doc["goal"] == pytest.approx([0.05, 0.0, math.radians(8)])
            m = doc["metrics"]
            print(f"3-RRR graph: PRE {m['pre_pct']:.4f} %, design {doc['design_ms']:.1f} ms "
                  f"({doc['design']['status']}, {doc['design']['reason']}), offline max |dq| "
                  f"{doc['offline']['max_abs_dq_rad']:.2e}")
            assert m["pre_pct"] <= 0.1, m
            assert doc["task_space"]["ok"], doc["task_space"]
            assert abs(doc["task_space"]["final"][2] - math.radians(8)) < 2e-3
            assert doc["design_ms"] is not None and doc["design"]["pre_pct"] <= 0.1

            res = _pkm(g, "goal", "0.03", "0.02", "--json")                   # no --phi: 8 deg kept
            assert res.returncode == 0, (res.stdout[-2000:], res.stderr[-2000:])
            a = json.loads(res.stdout)
            assert a["state"] == "accepted" and a["phi"] == pytest.approx(math.radians(8))
            assert "orientation kept" in a["note"]

            status = pr.record(tp.SHAPER_STATUS, DiagnosticStatus, tp.LATCHED_QOS)
            from pkm_msgs_py import convert as cv
            five = pr.publisher(tp.JOINT_STATES, JointState, tp.STREAM_QOS)
            pr.wait_matched(five)
            five.publish(cv.joint_state_msg(cv.step_stamp(10**6, 1e-3), [0.0] * 8, [0.0] * 4))

            def refused():
                vals = [(m.level, m.message, cv.status_values(m)) for _, m in list(status)]
                return next((v for v in vals if v[2].get("mismatched")), None)
            level, line, _ = wait_for(refused, 30, what="shaper/status with mismatched joint_states")
            assert level == DiagnosticStatus.ERROR and "theta1" in line and "c1_0R" in line, line
