"""Recordings that lose nothing and goals that always arrive (issue 9), with real processes.

* lockstep under load: a recorder process records a three-process lockstep graph while two
  CPU-burning processes load the machine; the recording holds every step of every stream
  topic (the plant runs at most ``protocol.RECORDER_WINDOW`` steps ahead of the recorder's
  acknowledgement);
* realtime with a stalled recorder: SIGSTOP for 1 s, then SIGCONT; the recording's
  custom_data and ``pkm info`` say how many messages it lost per topic, and that equals what
  the test's own subscriber (which loses nothing) received but the recording lacks;
* goals with a recorder subscribed, in lockstep and realtime: goals published once as
  ``ros2 topic pub --once --keep-alive 5`` does (reliable, transient local; it publishes when
  its first subscriber matches, which is the shaper: the recorder keeps the goals from the
  shaper's answers and does not subscribe to ``goal``) and exits after the keep-alive -- each
  one its own rclpy context and node, in threads -- and goals sent with ``pkm goal``: every one
  reaches the shaper (it answers it), and every answer the recording.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from pkm_msgs_py.convert import stamp_ns

sys.path.insert(0, str(Path(__file__).parent))
from rosutil import (H, ROOT, Graph, GraphProbe, answers, goal_msg, last_step, start_graph,  # noqa: E402
                     wait_for)

pytestmark = pytest.mark.ros
PKM = str(Path(sys.executable).parent / "pkm")
STREAMS = ("joint_states", "reference", "effort_command", "end_effector", "constraint_forces")


def _recorder(g: Graph, bag: Path, *extra: str):
    rec = g.spawn("recorder", [sys.executable, "-m", "bringup_scripts.commands.record", str(bag),
                               "--namespace", g.ns, *extra])
    wait_for(lambda: "recording to" in rec.log(), 60, what="the recorder to start")
    return rec


def _stamps(bag: Path, topics) -> dict[str, list[int]]:
    from bringup_scripts.recording import BagReader
    out: dict[str, list[int]] = {t: [] for t in topics}
    for topic, _, _, msg in BagReader(bag).messages(list(topics)):
        out[topic].append(stamp_ns(msg.clock if topic == "/clock" else msg.header.stamp))
    return out


def _steps(stamps) -> set[int]:
    return {round(s / 1e6) for s in stamps}


def _pkm_info(g: Graph, bag: Path) -> dict:
    p = subprocess.run([PKM, "info", str(bag), "--json"], env=g.env, capture_output=True, text=True,
                       timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


# ---------------------------------------------------------------------------- lockstep, loaded
# ~30 s of a loaded lockstep graph (slow); make test: test_record_live holds exactly what was published
@pytest.mark.slow
@pytest.mark.parametrize("steps", [pytest.param(1500, id="1500-steps"),
                                   pytest.param(12000, id="12000-steps", marks=pytest.mark.slow)])
def test_lockstep_recording_under_load_holds_every_step(tmp_path, steps):
    bag = tmp_path / "bag"
    with Graph(tmp_path) as g:
        rec = _recorder(g, bag, "--clock")
        for i in range(2):
            g.spawn(f"burn{i}", [sys.executable, "-c", "while True: pass"])
        with GraphProbe(g) as pr:
            from diagnostic_msgs.msg import DiagnosticArray

            from pkm_msgs_py import topics as tp
            from pkm_msgs_py.convert import status_values
            diags = pr.record(tp.DIAGNOSTICS, DiagnosticArray, tp.EVENTS_QOS)
            procs = {"plant": g.start("plant")}
            # the plant must know the recorder before it can step (a recorder it has not yet
            # discovered when it publishes step 0 is not waited for: docs/recording.md)
            wait_for(lambda: any(st.name == f"{g.ns}/plant" and status_values(st).get("recorders") == 1
                                 for _, m in list(diags) for st in m.status), 60,
                     what="the plant to see the recorder")
            procs.update(controller=g.start("controller"), shaper=g.start("shaper"))
            pr.wait_running()
            pr.reply(pr.send_goal(0.7, 1.15))             # a move, so that the streams change
            pr.wait_step(steps, timeout=600)
            procs["plant"].stop()                           # the streams end at the plant's last step
            time.sleep(0.5)
            k_last = last_step(pr.states)
        assert rec.stop() == 0, rec.log()
        plant_log = procs["plant"].log()
    assert "re-publishing" not in plant_log and "WARN" not in plant_log, plant_log
    got = _stamps(bag, [f"{g.ns}/{t}" for t in STREAMS] + ["/clock"])
    js = got[f"{g.ns}/joint_states"]
    assert _steps(js) == set(range(k_last + 1)), "joint_states: not every step of the plant was recorded"
    for t in ("reference", "effort_command"):
        s = _steps(got[f"{g.ns}/{t}"])
        assert s == set(range(max(s) + 1)) and max(s) >= k_last - 1, t
    every10 = {k for k in range(k_last + 1) if k % 10 == 0}
    for t in (f"{g.ns}/end_effector", f"{g.ns}/constraint_forces", "/clock"):
        assert _steps(got[t]) == every10, t
    info = _pkm_info(g, bag)
    assert info["losses"]["lost_total"] == 0 and info["custom_data"]["pkm.losses"]
    assert "/pkm/energy" not in info["topics"] and f"{g.ns}/energy" not in info["topics"]


# ---------------------------------------------------------------------------- realtime, stalled
def _stalled_recording(tmp_path, stall_s: float):
    """A realtime graph recorded by `pkm record`, whose recorder is stopped (SIGSTOP) for
    ``stall_s`` s and continued; (the graph, the bag, the steps the probe got, the steps
    recorded, the span of the recording the probe covers, how many of those the recording lacks)."""
    bag = tmp_path / "bag"
    with Graph(tmp_path) as g:
        rec = _recorder(g, bag)
        with GraphProbe(g) as pr:       # before the graph: it sees every state from step 0
            from diagnostic_msgs.msg import KeyValue

            from pkm_msgs_py import topics as tp
            acks = pr.record(tp.RECORDER_ACK, KeyValue, tp.ACK_QOS)
            wait_for(lambda: pr.node.count_publishers(f"{g.ns}/recorder/ack"), 30, what="the recorder")
            start_graph(g, plant=["-p", "plant.mode:=realtime"], controller=["-p", "plant.mode:=realtime"],
                        shaper=["-p", "plant.mode:=realtime"])
            pr.wait_running()
            k0 = last_step(pr.states)
            wait_for(lambda: last_step(pr.states) > k0 + 1500, 60, what="1.5 s of realtime steps")

            def recorder_step() -> int:          # the last step the recorder holds on every stream
                held = [tp.parse_ack(m.value, H) for _, m in list(acks) if m.value != "bye"]
                return max((k for k, _ in held), default=-1)
            # the stall must hit a recorder that is recording (its stream subscriptions match a
            # little after the graph starts)
            wait_for(lambda: recorder_step() > k0 + 500, 60, what="the recorder to hold 0.5 s of steps")
            rec.send(signal.SIGSTOP)
            time.sleep(stall_s)
            rec.send(signal.SIGCONT)
            k1 = last_step(pr.states)
            wait_for(lambda: last_step(pr.states) > k1 + 1500, 60, what="1.5 s more")
            assert rec.stop() == 0, rec.log()
            time.sleep(0.5)
            probe_steps = {s for s in (round(stamp_ns(m.header.stamp) / 1e6) for _, m in list(pr.states))}
    js = f"{g.ns}/joint_states"
    recorded = _steps(_stamps(bag, [js])[js])
    # published (the probe, which loses nothing, got them) and not recorded; where the probe matched
    # the plant later than the recorder, the recording's own gaps are the plant's skips (no stall yet)
    span = {k for k in probe_steps if min(recorded) <= k <= max(recorded)}
    return g, bag, probe_steps, recorded, span, len(span - recorded)


def test_realtime_recorder_stalled_for_a_second_reports_its_losses_per_topic(tmp_path):
    # On 2 cores what a stall costs is not always the recorder's: now and then the plant, starved
    # while the continued recorder catches up, skips the very periods the recorder missed, and the
    # recorder then lost nothing the plant published (the test would prove nothing). Then the
    # stall is made again, 2 s, on a new graph.
    tried = []
    for k, stall_s in enumerate((1.0, 2.0)):
        (tmp_path / f"try{k}").mkdir()
        g, bag, probe_steps, recorded, span, truth = _stalled_recording(tmp_path / f"try{k}", stall_s)
        tried.append((stall_s, truth))
        if truth > 50:
            break
    assert truth > 50, f"the stalls lost only {tried} (stall s, joint_states): the test proves nothing"
    js = f"{g.ns}/joint_states"
    skipped_by_plant = len(set(range(max(min(recorded), min(span)), max(recorded) + 1)) - span)
    info = _pkm_info(g, bag)
    losses = info["losses"]
    # the recorder's running gap count is exactly what the bag lacks between its first and last step
    assert losses["missing"][js] == len(set(range(min(recorded), max(recorded) + 1)) - recorded), losses
    # the plant's skips are known once a second (plant/status): an estimate, within its own
    # uncertainty and a quarter of the loss (the exact part, the gaps, is asserted above)
    slack = losses["plant_skipped_uncertainty"] + max(20, 0.25 * truth)
    print(f"\nstall {tried[-1][0]:g} s (attempts {tried}): joint_states lost {truth} (probe), "
          f"reported {losses['lost'][js]} (missing "
          f"{losses['missing'][js]}, plant skipped {skipped_by_plant}, estimated {losses['plant_skipped']} ± "
          f"{losses['plant_skipped_uncertainty']}); per topic {losses['lost']}")
    assert losses["lost"][js] == pytest.approx(truth, abs=slack), (truth, skipped_by_plant, losses)
    # per topic too: each stream's count is exactly what the bag lacks of it between its first and
    # last step (how much of the stall each stream lost depends on the transports' timing: one CI
    # run lost 48 references and 665 effort commands beside 668 states)
    streams = _stamps(bag, [f"{g.ns}/{t}" for t in ("reference", "effort_command")])
    for t, stamps in streams.items():
        steps = _steps(stamps)
        assert losses["missing"][t] == len(set(range(min(steps), max(steps) + 1)) - steps), (t, losses)
    assert sum(losses["missing"][t] for t in streams) > 0, losses
    text = subprocess.run([PKM, "info", str(bag)], env=g.env, capture_output=True, text=True,
                          timeout=120, cwd=ROOT).stdout
    # pkm info lists each topic that lost messages with its count, and no line for one that lost
    # none (a loaded machine can leave joint_states at 0 once the plant's skips are taken off)
    for t, n in losses["lost"].items():
        assert (f"{t}: {n} lost" in text) == (n > 0), (t, n, text)


# ---------------------------------------------------------------------------- goals
#: ros2 topic pub --once --keep-alive 5 --qos-reliability reliable
#: --qos-durability transient_local (depth: the minimum, 1).
def _readme_qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _publish_once(domain: int, topic: str, x: float, y: float, stamp: int, keep_alive: float,
                  out: dict, wait_for: int = 1) -> None:
    """What `ros2 topic pub --once --keep-alive N` does: its own node (and context here), wait
    for the first matching subscriber (the shaper: a recorder does not read ``goal``), publish
    once, stay N s, exit."""
    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node(f"pub_once_{stamp}", context=ctx)
        pub = node.create_publisher(PointStamped, topic, _readme_qos())
        deadline = time.monotonic() + 60
        while pub.get_subscription_count() < wait_for and time.monotonic() < deadline:
            time.sleep(0.1)
        out[stamp] = pub.get_subscription_count()         # subscribers matched when it published
        pub.publish(goal_msg(x, y, stamp_ns=stamp))
        time.sleep(keep_alive)
        node.destroy_node()
    finally:
        ctx.try_shutdown()


POINTS = ((0.7, 1.15), (0.6, 1.15))


def _stamp(answer: dict) -> int | None:
    """The goal stamp an answer (or ``pkm goal --json``) names, whichever key its shaper used."""
    v = answer.get("stamp", answer.get("goal_stamp_ns"))
    return int(v) if isinstance(v, int) else None


def _recorder_matched(acks, topic: str, pid: int) -> bool:
    """Whether the recorder of process ``pid`` says (recorder/ack ``matched``) that its ``topic``
    reader has a publisher."""
    return any(m.key.endswith(f"pkm_recorder_{pid}") and topic in json.loads(m.value).get("matched", [])
               for _, m in list(acks) if m.value != "bye")


# make test keeps lockstep 3+3; the realtime graph and 10+10 repeat it under more load (slow)
@pytest.fixture(scope="module", params=["lockstep", pytest.param("realtime", marks=pytest.mark.slow)])
def goal_graph(request, tmp_path_factory):
    """A running graph in ``mode`` (lockstep, realtime) for the goal tests of that mode, its probe
    (recording recorder/ack too); started once per mode, each test records it anew."""
    from diagnostic_msgs.msg import KeyValue

    from pkm_msgs_py import topics as tp
    mode = request.param
    with Graph(tmp_path_factory.mktemp(f"goals_{mode}")) as g:
        mode_args = ["-p", f"plant.mode:={mode}"]
        start_graph(g, plant=mode_args, controller=mode_args, shaper=mode_args)
        with GraphProbe(g) as pr:
            acks = pr.record(tp.RECORDER_ACK, KeyValue, tp.ACK_QOS)
            pr.wait_running()
            yield mode, g, pr, acks


def _publish_once_in_batches(domain: int, topic: str, stamps: list[int], matched: dict) -> None:
    """A publish-once node per stamp (points alternating), five at a time: the next five start once
    the last ones have published (each then stays its keep-alive, 5 s), so that no burst exceeds
    the shaper's goal rate; joined at the end."""
    threads = []
    for batch in range(0, len(stamps), 5):
        ts = [threading.Thread(target=_publish_once, args=(domain, topic, *POINTS[i % 2], stamps[i], 5.0,
                                                           matched))
              for i in range(batch, min(len(stamps), batch + 5))]
        for t in ts:
            t.start()
        threads += ts
        wait_for(lambda: all(st in matched for st in stamps[batch:batch + 5]), 90,
                 what="a batch of publish-once goals to go out")
        time.sleep(0.6)                              # the shaper's rate: at most 10 goals a second
    for t in threads:
        t.join(timeout=90)


@pytest.mark.parametrize("n", [pytest.param(3, id="3+3"),
                               pytest.param(10, id="10+10", marks=pytest.mark.slow)])
def test_goals_published_once_or_by_pkm_goal_all_arrive_with_a_recorder_subscribed(goal_graph, tmp_path, n):
    """Every goal the shaper answers is in the recording: the recorder keeps every answer on
    goal/status (reliable, keep all), and the accepted ones carry the goal, so a goal whose
    publisher (a ``pkm goal`` process, a publish-once node) came and went before the recorder
    matched it is still there -- where the report and ``pkm replay --goals-only`` read it."""
    from bringup_scripts.recording import BagReader
    from bringup_scripts.recording.goals import answer_of, recorded_goals
    from pkm_msgs_py import topics as tp
    from pkm_msgs_py.convert import status_values
    mode, g, pr, acks = goal_graph
    bag = tmp_path / "bag"
    rec = _recorder(g, bag)
    try:
        # the recorder's side of discovery of the shaper's answers, before the first goal
        wait_for(lambda: _recorder_matched(acks, f"{g.ns}/{tp.GOAL_STATUS}", rec.pid), 60,
                 what="the recorder to match the shaper's goal/status")
        # 1. pkm goal, a process each (a few at a time)
        sent_cli, cli_states = [], {}
        for batch in range(0, n, 5):
            ps = [subprocess.Popen([PKM, "goal", *map(str, POINTS[i % 2]), "--namespace", g.ns, "--json",
                                    "--timeout", "60"], env=g.env, stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True, cwd=ROOT)
                  for i in range(batch, min(n, batch + 5))]
            for p in ps:
                out, err = p.communicate(timeout=120)
                doc = json.loads(out.strip().splitlines()[-1])
                assert p.returncode in (0, 1) and _stamp(doc) is not None, (p.returncode, out, err)
                sent_cli.append(_stamp(doc))
                cli_states[_stamp(doc)] = doc.get("state")
        # 2. publish-once publishers, separate contexts and nodes (stamps of this test alone)
        stamps = [10_000 * n + i for i in range(n)]
        matched: dict[int, int] = {}
        _publish_once_in_batches(g.domain, f"{g.ns}/goal", stamps, matched)
        wait_for(lambda: set(stamps) <= {_stamp(a) for a in answers(pr.status)}, 30,
                 what="an answer to every published-once goal")
        time.sleep(0.5)                       # the last answers in flight to the recorder
        seen = [a for a in answers(pr.status) if _stamp(a) in set(sent_cli) | set(stamps)]
        accepted = {_stamp(a) for a in seen if a.get("state") == "accepted"}
        others = [(a.get("state"), a.get("reason")) for a in seen if _stamp(a) in set(sent_cli) - accepted]
        print(f"\n{mode}: pkm goal {len(set(sent_cli) & accepted)} of {n} accepted ({others} otherwise); "
              f"published once {len(set(stamps) & {_stamp(a) for a in seen})} of {n} reached "
              f"the shaper; subscribers at publish {sorted(matched.values())}")
    finally:
        assert rec.stop() == 0, rec.log()
    answered_cli = {_stamp(a) for a in seen if a.get("state") in ("accepted", "rejected")}
    assert set(sent_cli) <= answered_cli, "pkm goal: every goal answered"
    if mode == "lockstep":          # realtime on 2 loaded cores may truthfully reject a goal (its mode)
        assert set(sent_cli) <= accepted, f"pkm goal: every goal answered accepted (not: {others})"
    # every answer the shaper gave is in the recording, and every accepted goal among its goals
    reader = BagReader(bag)
    in_bag = [status_values(m) for _, _, _, m in reader.messages([f"{g.ns}/{tp.GOAL_STATUS}"])]
    key = lambda a: (_stamp(a), a.get("state"), answer_of(a).goal_id)  # noqa: E731
    missing = sorted({key(a) for a in seen} - {key(a) for a in in_bag}, key=str)
    assert not missing, f"answers the shaper gave and the recording lacks: {missing}"
    goals = recorded_goals(reader, g.ns)
    assert {gl.source for gl in goals} == {"goal/status"}
    assert accepted <= {gl.stamp_ns for gl in goals}, "every accepted goal among the recording's goals"
    by_stamp = {gl.stamp_ns: gl.point for gl in goals}
    for i, st in enumerate(stamps):
        if st in accepted:
            assert by_stamp[st] == pytest.approx(POINTS[i % 2])
    assert set(stamps) <= {_stamp(a) for a in seen}, "published once: every goal reached the shaper"


# ---------------------------------------------------------------------------- two graphs, one domain
@pytest.mark.slow   # two graphs at once (~20 s)
def test_one_of_two_graphs_in_a_domain_is_recorded_alone_with_no_losses(tmp_path):
    """Two lockstep graphs in one domain (namespaces of their own), one of them recorded with
    /clock: the recording holds that namespace's topics and its nodes' /diagnostics only, and no
    losses -- the two plants' interleaved /clock is listed as not counted, not as gaps."""
    from bringup_scripts.recording import BagReader
    bag = tmp_path / "bag"
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    with Graph(tmp_path / "a") as a, Graph(tmp_path / "b", domain=a.domain) as b:
        rec = a.spawn("recorder", [sys.executable, "-m", "bringup_scripts.commands.record", str(bag),
                                   "--namespace", a.ns, "--clock"])
        wait_for(lambda: "recording to" in rec.log(), 60, what="the recorder to start")
        with GraphProbe(a) as pa, GraphProbe(b) as pb:
            procs = start_graph(a)
            start_graph(b)
            pa.wait_running()
            pb.wait_running()
            k_a, k_b = last_step(pa.states), last_step(pb.states)
            wait_for(lambda: last_step(pa.states) > k_a + 500 and last_step(pb.states) > k_b + 500, 120,
                     what="both graphs to run 500 steps more")
            procs["plant"].stop()                   # /a's streams end at its plant's last step
            time.sleep(0.5)
        assert rec.stop() == 0, rec.log()
    info = _pkm_info(a, bag)
    topics = set(info["topics"])
    assert topics and all(t.startswith(a.ns + "/") for t in topics - {"/diagnostics", "/clock"}), topics
    assert not any(t.startswith(b.ns) for t in topics), topics
    statuses = {st.name for _, _, _, m in BagReader(bag).messages(["/diagnostics"]) for st in m.status}
    assert statuses and all(s.startswith(a.ns + "/") for s in statuses), statuses
    assert json.loads(info["custom_data"]["pkm.left_out"])["/diagnostics"] > 0   # /b's came and were left out
    losses = info["losses"]
    assert losses["lost_total"] == 0, losses
    assert set(losses["not_counted"]) == {"/clock"}, losses
    assert losses["not_counted"]["/clock"]["nodes"] == sorted([f"{a.ns}/plant", f"{b.ns}/plant"]), losses
    assert all(losses["missing"][f"{a.ns}/{t}"] == 0 for t in STREAMS), losses
    text = subprocess.run([PKM, "info", str(bag)], env=a.env, capture_output=True, text=True, timeout=120,
                          cwd=ROOT).stdout
    assert "losses: none" in text and "/clock: not counted (2 publishers at once" in text, text
