"""`pkm goal`: a goal client on a running graph (send a goal, follow its answers on goal/status,
measure the move from the joint states), the report of a move, and the shaper's Trigger services
(`pkm stop` / `pkm recover`).

A goal with an orientation (``phi``, rad) is a ``goal_pose`` (PoseStamped, the quaternion of a
rotation about z); without, a ``goal`` (PointStamped): a robot of dof 3 then keeps the
orientation commanded last, and the accepted answer's ``goal`` (x, y, phi) is what the move is
measured against. A planar robot's move is measured from its joint_states (every joint, chain
by chain) with the planar metrics (pkm_shaper.goal_kinematics, simulation.planar_metrics)."""

from __future__ import annotations

import json
import math
import os
import sys
import time

import numpy as np


from bringup_scripts.formatting import fmt


# ----------------------------------------------------------------------------- pkm goal
class GoalClient:
    """Publishes goals into a graph and records its answers (and, for --wait, its states)."""

    def __init__(self, namespace: str, domain_id: int | None, record_states: bool, pose: bool = False):
        self.t_created = time.monotonic()
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import PointStamped, PoseStamped
        from rclpy.context import Context
        from rclpy.qos import QoSProfile
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState

        from pkm_msgs_py import convert as cv
        from pkm_msgs_py import topics as tp
        self.cv, self.tp = cv, tp
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f"pkm_goal_{os.getpid()}", namespace=namespace, context=self.ctx)
        self.ex = tp.make_executor("events", context=self.ctx)     # keeps up with 1 kHz states
        self.ex.add_node(self.node)
        self.answers, self.states, self.shaper = [], [], None
        on_answer = lambda m: self.answers.append(cv.status_values(m))  # noqa: E731
        self.status_sub = self.node.create_subscription(DiagnosticStatus, tp.GOAL_STATUS, on_answer,
                                                        tp.GOAL_STATUS_QOS)
        self.node.create_subscription(DiagnosticStatus, tp.SHAPER_STATUS,
                                      lambda m: setattr(self, "shaper", cv.status_values(m)), tp.LATCHED_QOS)
        if record_states:
            deep = QoSProfile(depth=10000, reliability=tp.STREAM_QOS.reliability)
            self.node.create_subscription(JointState, tp.JOINT_STATES, self.states.append, deep)
        self.pose = pose                # goals on goal_pose (with an orientation), else on goal
        self.pub = (self.node.create_publisher(PoseStamped, tp.GOAL_POSE, tp.GOAL_QOS) if pose else
                    self.node.create_publisher(PointStamped, tp.GOAL, tp.GOAL_QOS))
        self._since = None

    SHAPER = "shaper"           # the shaper node's name (pkm_shaper.shaper_node)
    GRACE_S = 3.0               # after the shaper is matched: at most this long for other goal readers

    def _endpoints(self):
        ns = self.node.get_namespace()
        subs = self.node.get_subscriptions_info_by_topic(self.pub.topic_name)
        pubs = self.node.get_publishers_info_by_topic(self.status_sub.topic_name)
        mine = lambda infos: any(i.node_name == self.SHAPER and i.node_namespace == ns for i in infos)  # noqa: E731
        return subs, pubs, mine(subs), mine(pubs)

    def shaper_matched(self) -> bool:
        """The shaper node itself (by name: a recorder or a bridge may subscribe first) subscribes
        to goal and publishes goal/status, our goal writer and goal/status reader have matched at
        least one endpoint each, and every other endpoint discovery shows (a recorder) or
        GRACE_S has passed since: a goal published now reaches the shaper's reliable reader, and
        its answer reaches us. Stale or incompatible endpoints cannot make it wait for ever."""
        subs, pubs, in_subs, in_pubs = self._endpoints()
        n_sub, n_pub = self.pub.get_subscription_count(), self.status_sub.get_publisher_count()
        if not (in_subs and in_pubs and n_sub >= 1 and n_pub >= 1):
            self._since = None
            return False
        self._since = getattr(self, "_since", None) or time.monotonic()
        return (n_sub >= len(subs) and n_pub >= len(pubs)) or time.monotonic() - self._since > self.GRACE_S

    def waiting_for(self) -> str:
        """What :meth:`shaper_matched` still waits for, in words (the give-up message)."""
        subs, pubs, in_subs, in_pubs = self._endpoints()
        ns = self.node.get_namespace().rstrip("/")
        names = lambda infos: ", ".join(sorted({f"{i.node_namespace.rstrip('/')}/{i.node_name}"  # noqa: E731
                                                 for i in infos})) or "none"
        seen = lambda b: "seen" if b else "not seen"  # noqa: E731
        return (f"shaper node {ns}/{self.SHAPER} subscribed to {self.pub.topic_name} ({seen(in_subs)};"
                f" goal subscribers discovered: {names(subs)}, matched by our writer: "
                f"{self.pub.get_subscription_count()}) and publishing {self.status_sub.topic_name} "
                f"({seen(in_pubs)}; matched: {self.status_sub.get_publisher_count()}); "
                "is `pkm up` running, same namespace and domain?")

    def spin_until(self, cond, deadline: float, what):
        while not cond():
            if time.monotonic() > deadline or self.tp.stop_requested():
                if self.tp.stop_requested():
                    raise TimeoutError("interrupted")
                raise TimeoutError(f"no {what() if callable(what) else what} before the timeout")
            self.ex.spin_once(timeout_sec=0.05)

    def send(self, p, frame: str, stamp: int | None = None) -> int:
        stamp = time.time_ns() if stamp is None else stamp
        self.sent = True
        self.pub.publish(self.cv.pose_msg(self.cv.ns_stamp(stamp), p, frame) if self.pose else
                         self.cv.point_msg(self.cv.ns_stamp(stamp), p, frame))
        return stamp

    def answer(self, stamp: int, state: str, gid: int | None = None):
        """The first answer in ``state`` to our goal (header stamp ``stamp``; goal id ``gid`` once known)."""
        return next((a for a in self.answers if a.get("stamp") == stamp and a.get("state") == state
                     and (gid is None or a.get("goal_id") == gid)), None)

    def ended(self, stamp: int, gid: int):
        """The answer that ends goal ``gid``: done, failed, cancelled or superseded (None yet). A
        goal superseded by our own resend (the same stamp) is followed to that one."""
        for a in self.answers:
            if a.get("goal_id") == gid and a.get("state") in ("done", "failed", "cancelled", "superseded"):
                if a["state"] == "superseded" and self.answer(stamp, "accepted", a.get("by")) is not None:
                    return self.ended(stamp, a["by"])
                return a
        return None

    def close(self):
        """Before leaving, let every goal subscriber discovery shows (a recorder, a bridge) get the
        goal (bounded: at most 3 s)."""
        if getattr(self, "sent", False):
            from rclpy.duration import Duration
            self.pub.wait_for_all_acked(Duration(seconds=3.0))
        self.node.destroy_node()
        self.ctx.try_shutdown()


def _planar(robot) -> bool:
    return getattr(robot, "kind", "five_bar") == "planar"


def _joint_reader(robot):
    """msg -> the measured joint vector [positions, velocities] and the actuated efforts of a
    joint_states message of the robot (ValueError if it is not)."""
    from pkm_msgs_py import convert as cv
    layout = cv.layout_of(robot) if robot is not None else cv.FIVE_BAR_LAYOUT
    act = list(layout.actuated_index)

    def read(m):
        e = np.asarray(m.effort, float)
        return cv.state_from_msg(m, layout), (e[act] if len(e) == layout.n else np.zeros(len(act)))
    return read


def states_arrays(states, h: float, robot=None):
    from pkm_msgs_py import convert as cv
    read = _joint_reader(robot)
    ks, x, eff = [], [], []
    for m in states:
        try:
            k = cv.step_index(m.header.stamp, h)
            xx, ee = read(m)
        except ValueError:
            continue
        ks.append(k)
        x.append(xx)
        eff.append(ee)
    ks = np.asarray(ks)
    keep = np.concatenate([np.diff(ks) > 0, [True]]) if len(ks) else np.zeros(0, bool)   # last of duplicates
    return ks[keep], np.asarray(x)[keep], np.asarray(eff)[keep]


def graph_run_result(robot, ks, x, eff, k_start: int, h: float, goal, config=None):
    """A runner.RunResult of a graph recording from step k_start on (t = 0 at the move start)."""
    from bringup_scripts.simulation.runner import RunResult, Scenario, energy_series
    from pkm_plant.kinematics import constraint_residual, end_effector, inverse_kinematics
    sel = ks >= k_start
    ks, x, eff = ks[sel], x[sel], eff[sel]
    q, qd = x[:, :4], x[:, 4:]
    q_goal = inverse_kinematics(robot, goal, near=q[0])
    ee = np.array([end_effector(robot, qq) for qq in q])
    t = (ks - k_start) * h
    return RunResult(
        t=t, q=q, qd=qd, tau=eff, ref=np.full((len(t), 2), np.nan), ref_dot=np.full((len(t), 2), np.nan),
        ee=ee, lam=np.zeros((len(t), 2)), residual=np.array([np.abs(constraint_residual(robot, qq)).max()
                                                              for qq in q]),
        saturated=np.zeros((len(t), 2), bool), energy=energy_series(robot, q, qd, q_goal[[0, 2]]),
        q_start=q[0].copy(), q_goal=q_goal, start=ee[0].copy(), goal=np.asarray(goal, float), events=[],
        max_drift=0.0, robot=robot, scenario=Scenario(tuple(ee[0]), tuple(goal), max(float(t[-1]), 1e-3),
                                                      control_rate=1.0 / h), shaper=config)


def planar_graph_run(robot, ks, x, eff, k_start: int, h: float, goal):
    """A planar_runner.PlanarRunResult of a graph recording (x: joint vectors) from step k_start
    on (t = 0 at the move start)."""
    from bringup_scripts.simulation.planar_runner import PlanarRunResult, PlanarScenario
    from pkm_shaper.goal_kinematics import PlanarKinematics
    kin = PlanarKinematics(robot)
    m = kin.model
    sel = ks >= k_start
    ks, x, eff = ks[sel], x[sel], eff[sel]
    X = np.array([kin.coordinates(v) for v in x])
    q, qd = X[:, :m.n], X[:, m.n:]
    pose = np.array([m.pose(qq) for qq in q])
    pose[:, 2] = np.unwrap(pose[:, 2])
    goal = np.asarray(goal, float)
    q_goal = m.ik(goal, near=q[0])
    qa, qa1 = m.actuated(q), m.actuated(q_goal)
    kinetic = np.array([0.5 * v @ m.mass_matrix(qq) @ v for qq, v in zip(q, qd)])
    energy = kinetic + 0.5 * ((qa1[None, :] - qa) ** 2 * m.kp[None, :]).sum(axis=1)
    t = (ks - k_start) * h
    pad = lambda p: np.concatenate([p, np.zeros(3 - len(p))])  # noqa: E731
    every = max(1, int(round(0.01 / h)))
    ratios = [m.measures(q[i])["A_sigma_ratio"] for i in [*range(0, len(q), every), len(q) - 1]]
    residual = np.array([float(np.max(np.abs(m.constraint(qq)[0]))) for qq in q[::every]])
    sc = PlanarScenario(tuple(pose[0, :m.dof]), tuple(goal), max(float(t[-1]), 1e-3), control_rate=1.0 / h)
    nan = np.full((len(t), m.dof), np.nan)
    return PlanarRunResult(t=t, x=X, pose=pose, joints=x[:, :kin.n_joints], qa=qa, efforts=eff, ref=nan,
                           ref_dot=nan, residual=np.repeat(residual, every)[:len(t)], energy=energy,
                           q_start=q[0].copy(), q_goal=q_goal, qa_start=qa[0].copy(), qa_goal=qa1,
                           start=pad(pose[0, :m.dof]), goal=pad(goal), max_drift=float(residual.max()),
                           min_type2_ratio=float(min(ratios)), model=m, scenario=sc)


def planar_move_report(robot, ks, x, eff, started: dict, goal, h: float, shaper: dict | None) -> dict:
    """:func:`move_report` of a planar robot: the planar metrics of the graph's move, PRE against
    the offline unshaped move, the offline shaped move beside it (max |dq|, angles wrapped)."""
    from bringup_scripts.simulation.planar_metrics import planar_comparison_metrics, planar_move_metrics
    from bringup_scripts.simulation.planar_runner import PlanarScenario, simulate_planar_move
    from pkm_shaper.planning import ShaperConfig
    k0 = int(started["step"])
    run = planar_graph_run(robot, ks, x, eff, k0, h, goal)
    dof = run.model.dof
    cfg = ShaperConfig(**{k: shaper[k] for k in ("family", "modes", "design", "profile", "options")}) \
        if shaper else ShaperConfig("none")
    doc = {"goal": list(goal), "start": run.start[:dof].tolist(), "t_start": started["t_start"],
           "duration_s": float(run.t[-1]), "shaper": shaper and {k: shaper[k] for k in
                                                                  ("family", "modes", "design", "profile")}}
    met = planar_move_metrics(run)
    at_rest = float(np.abs(x[ks == k0][0, len(x[0]) // 2:]).max()) if np.any(ks == k0) else math.inf
    sc = PlanarScenario(tuple(run.start[:dof]), tuple(goal), duration=max(float(run.t[-1]), 2 * h),
                        control_rate=1.0 / h)
    try:
        off = simulate_planar_move(run.model, sc, cfg)
    except ValueError as exc:
        doc["offline"] = f"not computed: {exc}"
    else:
        t_s = off.reference.last_impulse_time() if off.reference is not None else 0.0
        if cfg.shaped:
            met.update(planar_comparison_metrics(run, off.unshaped, t_s))
        rows = np.rint(run.t / h).astype(int)
        ok = rows < len(off.main.t)
        d = off.main.q[rows[ok]] - run.q[ok]
        d = np.where(run.model.is_angle[None, :], (d + np.pi) % (2 * np.pi) - np.pi, d)
        doc["offline"] = {"max_abs_dq_rad": float(np.abs(d).max()) if ok.any() else None,
                          "graph_was_at_rest": at_rest < 1e-9, "samples_compared": int(ok.sum()),
                          "metrics": off.result["metrics"]}
    doc["metrics"] = {"overshoot_pct": met["overshoot_pct"], "settling_time_s": met["settling_time_s"],
                      "peak_torque": met["peak_effort"], **met}
    doc["task_space"] = {**met["outcome"], "final": run.pose[-1, :dof].tolist()}
    return doc


def move_report(robot, ks, x, eff, started: dict, goal, h: float, shaper: dict | None) -> dict:
    """Metrics of a graph move, its unshaped baseline and the offline prediction (same calls)."""
    if _planar(robot):
        return planar_move_report(robot, ks, x, eff, started, goal, h, shaper)
    from bringup_scripts.simulation.metrics import comparison_metrics, move_metrics
    from bringup_scripts.simulation.move import simulate_move
    from pkm_shaper.planning import ShaperConfig
    k0 = int(started["step"])
    run = graph_run_result(robot, ks, x, eff, k0, h, goal)
    cfg = ShaperConfig(**{k: shaper[k] for k in ("family", "modes", "design", "profile", "options")}) \
        if shaper else ShaperConfig("none")
    from bringup_scripts.simulation.runner import Scenario
    sc = Scenario(tuple(run.start), tuple(goal), duration=max(float(run.t[-1]), 2 * h), control_rate=1.0 / h)
    doc = {"goal": list(goal), "start": run.start.tolist(), "t_start": started["t_start"],
           "duration_s": float(run.t[-1]), "shaper": shaper and {k: shaper[k] for k in
                                                                  ("family", "modes", "design", "profile")}}
    m = move_metrics(run)
    at_rest = float(np.abs(x[ks == k0][0, 4:]).max()) if np.any(ks == k0) else math.inf
    try:
        off = simulate_move(robot, sc, cfg)
    except ValueError as exc:
        doc["offline"] = f"not computed: {exc}"
    else:
        t_s = (off.reference.last_impulse_time() if off.reference is not None else 0.0)
        if cfg.shaped:
            m.update(comparison_metrics(run, off.unshaped, t_s))
        rows = np.rint(run.t / h).astype(int)          # the offline trace has a row per period
        ok = rows < len(off.main.t)
        dq = float(np.abs(off.main.q[rows[ok]] - run.q[ok]).max()) if ok.any() else None
        doc["offline"] = {"max_abs_dq_rad": dq, "graph_was_at_rest": at_rest < 1e-9,
                          "samples_compared": int(ok.sum()), "metrics": off.result["metrics"]}
    doc["metrics"] = m
    return doc


RESEND_S = 5.0      # no answer at all this long after a goal was sent: it is sent again (same stamp)


def send_goal(x: float, y: float, *, phi: float | None = None, frame: str = "world", namespace: str = "/pkm",
              domain_id: int | None = None, robot=None, timeout: float = 30.0, settle: float = 0.5,
              emit=None, json_out: bool = False) -> int:
    """``pkm goal``: send the goal (x, y) in ``frame`` to the graph's shaper and follow its answers;
    with ``phi`` (rad) the goal is a goal_pose (x, y, phi).

    With ``robot`` (the model: ``pkm goal --wait``) wait for the move to end and settle (the
    2 % band held ``settle`` s) and report it; without, return once the goal is accepted or
    rejected. ``emit(doc, text)`` shows an outcome (``json_out``: progress lines go to stderr,
    a timeout is a JSON object). Returns the exit status (1: rejected, failed or timed out).
    """
    from pkm_msgs_py import topics as tp

    emit = emit or (lambda doc, text: print(json.dumps(doc) if json_out else text))
    wait = robot is not None
    tp.stop_on_signals()
    gc = GoalClient(namespace, domain_id, wait, pose=phi is not None)
    deadline = time.monotonic() + timeout
    goal = (float(x), float(y)) + ((float(phi),) if phi is not None else ())   # x: the states further down
    where = f"goal ({x:g}, {y:g}" + (f", {math.degrees(phi):g} deg)" if phi is not None else ")")
    try:
        gc.spin_until(gc.shaper_matched, deadline, gc.waiting_for)
        if wait:
            gc.spin_until(lambda: gc.states, deadline, f"joint_states on {namespace}")
        stamp = gc.send(goal, frame)
        answered = lambda: gc.answer(stamp, "accepted") or gc.answer(stamp, "rejected")  # noqa: E731
        while True:          # no answer at all: the goal did not arrive; sent again (same stamp)
            try:
                gc.spin_until(answered, min(deadline, time.monotonic() + RESEND_S),
                              f"answer on {namespace}/goal/status to the goal sent (stamp {stamp})")
                break
            except TimeoutError:
                if time.monotonic() >= deadline or tp.stop_requested():
                    raise
                gc.send(goal, frame, stamp)
        a = gc.answer(stamp, "accepted")
        if a is None:
            r = gc.answer(stamp, "rejected")
            emit(r, f"{where} rejected: {r['reason']}: {r.get('why', '')}")
            return 1
        gid = a.get("goal_id", a.get("id"))
        if wait:            # what the shaper took: the orientation kept, or none (a five-bar ignores phi)
            dof = robot.dof if _planar(robot) else 2
            goal = tuple(float(v) for v in a.get("goal", goal))[:dof]
        if not wait:
            emit(a, f"{where} accepted (id {gid})")
            return 0
        print(f"{where} accepted (id {gid}); waiting for it to settle ...",
              file=sys.stderr if json_out else sys.stdout, flush=True)
        gc.spin_until(lambda: gc.ended(stamp, gid) or gc.answer(stamp, "started"), deadline,
                      "start of the move")
        end = gc.ended(stamp, gid)
        if end is not None and end.get("reason") == "already_there":
            emit({**end, "ok": True}, f"{where} done: already there: {end.get('why', '')}")
            return 0
        gc.spin_until(lambda: gc.ended(stamp, gid), deadline,
                      "end of the move (done, failed, cancelled or superseded)")
        end = gc.ended(stamp, gid)
        if end["state"] != "done":        # failed (off its goal, another mode), cancelled (stop), superseded
            why = f"{end['state']}: {end.get('reason')}: {end.get('why', '')}"
            emit({**end, "error": why}, f"{where} {why}")
            return 1
        started = [x for x in gc.answers if x.get("stamp") == stamp and x.get("state") == "started"][-1]
        h = 1.0 / float((gc.shaper or {}).get("control_rate", 1000.0))
        settled = _settled(robot, gc.states, goal, started, h, settle)
        gc.spin_until(settled, deadline, f"settling (2 % band held {settle:g} s)")
        ks, x, eff = states_arrays(list(gc.states), h, robot)
        shaper = started.get("plan") and {**{k: started["plan"][k] for k in ("family", "modes", "design",
                                                                               "profile")},
                                          "options": (gc.shaper or {}).get("options", {})}
        doc = move_report(robot, ks, x, eff, started, goal, h, shaper)
        doc["goal_id"] = end.get("goal_id")
        designed = gc.answer(stamp, "designed", end.get("goal_id"))
        if designed is not None:          # the model-based design: goal receipt -> final sequence
            doc["design_ms"] = designed.get("design_ms")
            doc["design"] = {k: designed["design"].get(k) for k in
                             ("status", "reason", "evaluations", "pre_pct", "pre_seed_pct", "solve_ms")}
        if "task_space" not in doc:
            doc["task_space"] = task_space_check(robot, ks, x, int(started["step"]), goal)
        ok = doc["task_space"]["ok"]
        if not ok:
            doc["error"] = f"failed: {doc['task_space']['why']}"
        emit(doc, _report_text(doc))
        return 0 if ok else 1
    except TimeoutError as exc:
        why = f"{exc}" + ("" if tp.stop_requested() else f" ({timeout:g} s)")
        if json_out:
            print(json.dumps({"state": "timeout", "error": why}))
        else:
            print(f"pkm goal: {why}", file=sys.stderr)
        return 1
    finally:
        gc.close()


def task_space_check(robot, ks, x, k_start: int, goal) -> dict:
    """Where the platform ended (pkm_plant.outcome.task_space_outcome): E's final distance to
    the goal against the goal band, its modes against those it started the move in."""
    from pkm_plant.health import modes_of
    from pkm_plant.kinematics import end_effector
    from pkm_plant.outcome import task_space_outcome
    sel = ks >= k_start
    q0, q1 = x[sel][0, :4], x[sel][-1, :4]
    out = task_space_outcome(robot, q1, goal, end_effector(robot, q0), modes_of(q0))
    return {**out, "final": end_effector(robot, q1).tolist()}


def _pose_reader(robot):
    """joint_states message -> E (x, y), or the platform's pose (x, y[, phi]) of a planar robot."""
    if not _planar(robot):
        from pkm_plant.kinematics import end_effector
        return lambda m: end_effector(robot, np.asarray(m.position, float))
    from pkm_shaper.goal_kinematics import PlanarKinematics
    kin, read = PlanarKinematics(robot), _joint_reader(robot)
    return lambda m: kin.pose(kin.coordinates(read(m)[0]))


def _settled(robot, states, goal, started, h, hold):
    """Settled: E within 2 % of the move of the goal (an orientation within 2 % of its turn, at
    least 1 mrad) for ``hold`` s of graph time."""
    from pkm_msgs_py import convert as cv
    pose_of = _pose_reader(robot)
    k0 = int(started["step"])
    start = None
    band = [None]
    goal = np.asarray(goal, float)

    def check():
        nonlocal start
        if not states:
            return False
        m = states[-1]
        k = cv.step_index(m.header.stamp, h)
        try:
            p = pose_of(m)
        except ValueError:
            return False
        if start is None:
            first = next((s for s in states if cv.step_index(s.header.stamp, h) >= k0), None)
            if first is None:
                return False
            start = pose_of(first)
            turn = max(1e-3, 0.02 * abs(goal[2] - start[2])) if len(goal) > 2 else math.inf
            band[0] = (0.02 * float(np.linalg.norm(goal[:2] - start[:2])), None, turn)
        tol, since, turn = band[0]
        off_phi = abs((p[2] - goal[2] + math.pi) % (2 * math.pi) - math.pi) if len(goal) > 2 else 0.0
        if np.linalg.norm(p[:2] - goal[:2]) > max(tol, 1e-9) or off_phi > turn:
            band[0] = (tol, None, turn)
            return False
        band[0] = (tol, since if since is not None else k, turn)
        return (k - band[0][1]) * h >= hold
    return check


def _report_text(doc) -> str:
    m = doc["metrics"]
    lines = [f"move {tuple(round(v, 4) for v in doc['start'])} -> {tuple(round(v, 6) for v in doc['goal'])} "
             f"started at t = {doc['t_start']:.3f} s, recorded {doc['duration_s']:.3f} s",
             f"  overshoot {'actuated' if len(doc['goal']) > 2 else 'θ1, θ2  '} "
             f"{fmt(m['overshoot_pct'], 2)} %",
             f"  settling time (2%) {fmt(m['settling_time_s'])} s",
             f"  peak torque        {fmt(m['peak_torque'])} N m",
             f"  final error        {m['final_error_m']:.2e} m"]
    ts = doc.get("task_space")
    if ts is not None:
        at = f"({ts['final'][0]:.4f}, {ts['final'][1]:.4f}) m" + (
            f", {math.degrees(ts['final'][2]):.3f} deg" if len(ts["final"]) > 2 else "")
        lines.append(f"  task space         E at {at}, "
                     f"{ts['final_error_m']:.2e} m from the goal (band {ts['band_m']:.1e} m), "
                     + ("on its goal" if ts["ok"] else f"FAILED: {ts['why']}"))
    if "pre_pct" in m:
        lines.append(f"  PRE {fmt(m['pre_pct'])} %   PRV {fmt(m['prv_pct'], 2)} %   shaper "
                     f"{fmt(m['shaper_duration_s'])} s  (against the unshaped move, offline)")
    if doc.get("design"):
        d = doc["design"]
        lines.append(f"  design {d['status']} ({d['reason']}, {d['evaluations']} predictions): "
                     f"{fmt(doc.get('design_ms'), 1)} ms from the goal, "
                     f"PRE predicted {fmt(d['pre_pct'], 4)} %")
    off = doc.get("offline")
    if isinstance(off, dict) and off["max_abs_dq_rad"] is not None:
        lines.append(f"  offline runner, same move: max |Δq| = {off['max_abs_dq_rad']:.2e} rad"
                     + ("" if off["graph_was_at_rest"] else " (the graph was not at rest at the start)"))
    return "\n".join(lines)


def shaper_listens(node, pub) -> bool:
    """The shaper node subscribes to the goal topic and ``pub`` has matched every goal reader
    discovery shows (a recorder too): a goal published now reaches the shaper."""
    infos = node.get_subscriptions_info_by_topic(pub.topic_name)
    return (any(i.node_name == GoalClient.SHAPER for i in infos)
            and pub.get_subscription_count() >= len(infos))


def call_trigger(namespace: str, domain_id: int | None, service: str, timeout: float) -> tuple[bool, str]:
    """Call the shaper's std_srvs/Trigger ``service`` (stop, recover): (success, message);
    TimeoutError naming what it waited for (the service, its answer)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions
    from std_srvs.srv import Trigger

    from pkm_msgs_py import topics as tp
    tp.stop_on_signals()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f"pkm_{service}_{os.getpid()}", namespace=namespace, context=ctx)
    ex = tp.make_executor("single", context=ctx)
    ex.add_node(node)
    name = f"{namespace.rstrip('/')}/{service}"
    try:
        cli = node.create_client(Trigger, service)
        deadline = time.monotonic() + timeout
        while not cli.service_is_ready():
            if time.monotonic() > deadline or tp.stop_requested():
                raise TimeoutError(f"no service {name} (std_srvs/srv/Trigger) before the timeout: is "
                                   "`pkm up` running, same namespace and domain?")
            ex.spin_once(timeout_sec=0.05)
        fut = cli.call_async(Trigger.Request())
        while not fut.done():
            if time.monotonic() > deadline or tp.stop_requested():
                raise TimeoutError(f"no answer from {name} before the timeout")
            ex.spin_once(timeout_sec=0.05)
        res = fut.result()
        return bool(res.success), res.message
    finally:
        node.destroy_node()
        ctx.try_shutdown()
