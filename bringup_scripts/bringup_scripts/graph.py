"""`pkm up` and `pkm goal`: run the node graph and send it goals (docs/graph.md).

``pkm up`` starts the plant, the controller and the shaper as three child processes
(``python -m <pkg>.<node>_node``, each in its own session so that only ``pkm up`` sees a
terminal's Ctrl-C; they also get SIGTERM if ``pkm up`` dies) or, with ``--single-process``,
composes the three node classes on one executor in this process, like
rclpy/executors/composed.py. It prints the nodes' state from /diagnostics and every goal
answer, and on SIGINT/SIGTERM stops them all: SIGINT to each child, a bounded wait, then
SIGKILL; no child outlives it.

``pkm goal X Y`` publishes one goal, prints the shaper's answer (accepted or rejected with
the reason) and with ``--wait`` records the move until it has settled and prints its
metrics, with the unshaped baseline and the offline prediction of the same move.

:func:`run_scenario` runs one move through a single-process lockstep graph in this process
(what ``pkm demo`` calls) and returns it as a runner.RunResult with its metrics.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from bringup_scripts.processes import die_with_parent

from bringup_scripts.commands.common import emit, load_robot
from bringup_scripts.formatting import fmt

__all__ = ["cmd_up", "cmd_goal", "call_trigger", "compose", "ros_arguments", "run_scenario", "NODE_MODULES"]

NODE_MODULES = {"plant": "pkm_plant.plant_node", "controller": "pkm_controller.controller_node",
                "shaper": "pkm_shaper.shaper_node"}
STOP_GRACE_S = 1.5          # SIGINT -> SIGKILL of a child that does not stop


# ----------------------------------------------------------------------------- arguments
def _yaml_value(v) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_yaml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return ".inf" if v == math.inf else "-.inf" if v == -math.inf else repr(v)
    return str(v).lower() if isinstance(v, bool) else str(v)


def ros_arguments(params_file, namespace: str = "/pkm", overrides: dict | None = None) -> list[str]:
    """``--ros-args --params-file F -r __ns:=NS -p name:=value ...`` for every node."""
    out = ["--ros-args", "--params-file", str(params_file), "-r", f"__ns:={namespace}"]
    for k, v in (overrides or {}).items():
        out += ["-p", f"{k}:={_yaml_value(v)}"]
    return out


def _overrides(args) -> dict:
    o = {"plant.mode": args.mode} if args.mode else {}
    for opt, name in (("shaper", "shaper.family"), ("modes", "shaper.modes"), ("design", "shaper.design"),
                      ("profile", "shaper.profile"), ("control_rate", "graph.control_rate")):
        if getattr(args, opt, None) is not None:
            o[name] = getattr(args, opt)
    if args.initial_position is not None:
        o["plant.initial_position"] = list(args.initial_position)
    if args.realtime_priority:
        o["plant.realtime_priority"] = args.realtime_priority
    if getattr(args, "rviz", False):
        o["shaper.rviz_topics"] = True
    return o


def _params_file(args) -> Path:
    from pkm_msgs_py.robot import preset_path
    from pkm_plant.sensor import load_sensor_settings
    load_robot(args)                          # a bad file fails here, naming the key
    path = Path(args.params) if args.params else preset_path(args.preset)
    load_sensor_settings(path)                # and its plant's sensor section
    unknown = unknown_parameters(path)
    if unknown:
        raise ValueError(f"{path}: {unknown[0]}: not a parameter of any node (unknown: {', '.join(unknown)})")
    return path


def known_parameters(robot=None) -> set[str]:
    """Every parameter name a node of the graph declares (the robot's and each node's own)."""
    from pkm_controller.controller_node import PARAMETERS
    from pkm_msgs_py import convert as cv
    from pkm_msgs_py.robot import load_preset
    from pkm_plant.plant_params import parameters as plant_parameters
    from pkm_shaper.shaper_params import parameters as shaper_parameters
    robot = robot or load_preset("paper")
    specs = (*cv.ROBOT_PARAMS, *PARAMETERS, *plant_parameters(robot), *shaper_parameters(robot))
    return {s.name for s in specs} | {"use_sim_time"}


def unknown_parameters(params_file) -> list[str]:
    """Keys of a params file that no node of the graph declares (what the nodes would refuse),
    in the sections the graph reads (robot, control, limits, graph, plant, sensor, controller, shaper)."""
    from pkm_msgs_py.topics import SHARED_SECTIONS
    doc = yaml.safe_load(Path(params_file).read_text()) or {}
    keys: set[str] = set()
    for section in doc.values() if isinstance(doc, dict) else ():
        params = (section or {}).get("ros__parameters", {}) if isinstance(section, dict) else {}

        def walk(prefix, value):
            if isinstance(value, dict):
                for k, v in value.items():
                    walk(f"{prefix}.{k}" if prefix else str(k), v)
            else:
                keys.add(prefix)
        walk("", params)
    ours = SHARED_SECTIONS + ("plant", "sensor", "controller", "shaper")
    known = known_parameters()
    return sorted(k for k in keys if k.split(".", 1)[0] in ours and k not in known)


# ----------------------------------------------------------------------------- composition
def compose(ros_args: list[str], executor: str = "events", domain_id: int | None = None):
    """The three node classes in one new rclpy context on one executor: (context, executor, nodes)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from pkm_controller.controller_node import ControllerNode
    from pkm_msgs_py.topics import make_executor
    from pkm_plant.plant_node import PlantNode
    from pkm_shaper.shaper_node import ShaperNode
    ctx = Context()
    rclpy.init(args=["pkm", *ros_args], context=ctx, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    try:
        for cls in (PlantNode, ControllerNode, ShaperNode):
            nodes.append(cls(context=ctx))
        ex = make_executor(executor, context=ctx)
    except BaseException:
        for n in nodes:
            n.destroy_node()
        ctx.try_shutdown()
        raise
    for n in nodes:
        ex.add_node(n)
    return ctx, ex, nodes


class _Monitor:
    """Prints the graph's state (its nodes' /diagnostics) and every goal answer."""

    def __init__(self, context, namespace: str, period: float, quiet: bool = False):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from rclpy.clock import Clock, ClockType

        from pkm_msgs_py import convert as cv
        from pkm_msgs_py import topics as tp
        self.cv, self.ns, self.quiet, self.latest = cv, namespace.rstrip("/"), quiet, {}
        import rclpy
        self.node = rclpy.create_node(f"pkm_up_{os.getpid()}", namespace=namespace, context=context)
        self.node.create_subscription(DiagnosticArray, tp.DIAGNOSTICS, self.on_diag, tp.EVENTS_QOS)
        self.node.create_subscription(DiagnosticStatus, tp.GOAL_STATUS, self.on_goal, tp.GOAL_STATUS_QOS)
        self.node.create_timer(period, self.show, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def on_diag(self, msg):
        for st in msg.status:
            if st.name.rsplit("/", 1)[0] == self.ns:
                self.latest[st.name.rsplit("/", 1)[1]] = (st, self.cv.status_values(st), time.monotonic())

    def on_goal(self, msg):
        if not self.quiet:
            print(f"[pkm up] {msg.message}", flush=True)

    def line(self) -> str:
        parts = []
        for name in NODE_MODULES:
            if name not in self.latest:
                parts.append(f"{name}: starting")
                continue
            st, v, t = self.latest[name]
            stale = " (silent %.0f s)" % (time.monotonic() - t) if time.monotonic() - t > 3 else ""
            if name == "plant":
                parts.append(f"plant: {v.get('mode')} t={v.get('sim_time_s', 0):.3f} s "
                             f"rtf={v.get('rtf', 0):.2f}"
                             + (f" FAULT {v['fault']}" if v.get("fault") else "") + stale)
            elif name == "controller":
                parts.append(f"controller: {st.message}{stale}")
            else:
                g = v.get("goals", {})
                parts.append(f"shaper: {v.get('family')}/{v.get('modes')}/{v.get('design')} "
                             f"{'moving' if v.get('moving') else 'idle'}, "
                             f"goals {g.get('accepted', 0)} accepted "
                             f"{g.get('rejected', 0)} rejected{stale}")
        return " | ".join(parts)

    def show(self):
        if not self.quiet:
            print(f"[pkm up] {self.line()}", flush=True)


# ----------------------------------------------------------------------------- pkm up
def _stop_children(children: dict) -> dict:
    for p in children.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + STOP_GRACE_S
    for name, p in children.items():
        try:
            p.wait(timeout=max(deadline - time.monotonic(), 0.01))
        except subprocess.TimeoutExpired:
            print(f"[pkm up] {name} (pid {p.pid}) did not stop within {STOP_GRACE_S:g} s: SIGKILL",
                  flush=True)
            p.kill()
            p.wait(timeout=5)
    return {name: p.returncode for name, p in children.items()}


def cmd_up(args) -> int:
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from pkm_msgs_py import topics as tp
    if args.record and Path(args.record).exists() and (not Path(args.record).is_dir()
                                                       or any(Path(args.record).iterdir())):
        print(f"pkm up: --record {args.record}: exists and is not empty; refusing to overwrite it "
              "(nothing was started)", file=sys.stderr)
        return 2
    ros_args = ros_arguments(_params_file(args), args.namespace, _overrides(args))
    plant_args = ros_args
    if args.plant_params:
        if args.single_process:
            print("pkm up: --plant-params needs the nodes in their own processes (drop --single-process)",
                  file=sys.stderr)
            return 2
        from pkm_msgs_py.robot import load_params_file
        from pkm_plant.sensor import load_sensor_settings
        try:
            load_params_file(args.plant_params)
            load_sensor_settings(args.plant_params)
        except (OSError, ValueError) as exc:
            print(f"pkm up: --plant-params {args.plant_params}: {exc}", file=sys.stderr)
            return 2
        plant_args = ros_arguments(Path(args.plant_params), args.namespace, _overrides(args))
    tp.stop_on_signals()
    deadline = time.monotonic() + args.duration if args.duration else math.inf
    print(f"[pkm up] {args.mode or 'params-file mode'} graph in {args.namespace}"
          + (f", domain {args.domain_id}" if args.domain_id is not None else "")
          + (", one process" if args.single_process else ", three processes")
          + f", {args.executor} executor", flush=True)
    if args.single_process:
        ctx, ex, nodes = compose(ros_args, args.executor, args.domain_id)
        children = {}
    else:
        env = dict(os.environ)
        if args.domain_id is not None:
            env["ROS_DOMAIN_ID"] = str(args.domain_id)
        children = {}
        for name, mod in NODE_MODULES.items():
            argv = [sys.executable, "-m", mod, "--executor", args.executor,
                    *(plant_args if name == "plant" else ros_args)]
            children[name] = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, start_new_session=True,
                                              preexec_fn=die_with_parent)
            print(f"[pkm up] started {name} (pid {children[name].pid})", flush=True)
        from rclpy.context import Context
        ctx, nodes = Context(), []
        rclpy.init(context=ctx, domain_id=args.domain_id, signal_handler_options=SignalHandlerOptions.NO)
        ex = tp.make_executor("single", context=ctx)
    rc, recorder = 0, None
    try:
        mon = _Monitor(ctx, args.namespace, args.status_period, args.quiet)
        ex.add_node(mon.node)
        if args.record:
            from bringup_scripts.logs.recorder import start_recorder
            recorder = start_recorder(args.record, namespace=args.namespace, executor=ex, context=ctx,
                                      process=not args.single_process,
                                      env={**os.environ, **({"ROS_DOMAIN_ID": str(args.domain_id)}
                                                           if args.domain_id is not None else {})})
            print(f"[pkm up] recording to {args.record}", flush=True)
        while ctx.ok() and not tp._stop_requested and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
            dead = {n: p.returncode for n, p in children.items() if p.poll() is not None}
            if dead:
                print("[pkm up] " + ", ".join(f"{n} exited with status {c}" for n, c in dead.items())
                      + ": stopping the graph", flush=True)
                rc = 1
                break
        why = {signal.SIGINT: "SIGINT", signal.SIGTERM: "SIGTERM"}.get(
            tp._stop_requested[0] if tp._stop_requested else None,
            "a node exited" if rc else "the end of --duration")
        print(f"[pkm up] stopping ({why}); last state: {mon.line()}", flush=True)
    finally:
        if recorder is not None:
            counts = recorder.stop()
            print(f"[pkm up] recording finished: {sum(counts.values())} messages", flush=True)
        codes = _stop_children(children)
        if ctx.ok():
            tp.flush_publishers(*nodes)         # an outside recorder gets the last step too
        for n in nodes:
            n.destroy_node()
        ctx.try_shutdown()
    if codes:
        print("[pkm up] stopped: " + ", ".join(f"{n} {c}" for n, c in codes.items()), flush=True)
        if rc == 0 and any(c not in (0, None) for c in codes.values()):
            rc = 1
    return rc


# ----------------------------------------------------------------------------- pkm goal
class _GoalClient:
    """Publishes goals into a graph and records its answers (and, for --wait, its states)."""

    def __init__(self, namespace: str, domain_id: int | None, record_states: bool):
        self.t_created = time.monotonic()
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import PointStamped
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
        self.pub = self.node.create_publisher(PointStamped, tp.GOAL, tp.GOAL_QOS)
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
            if time.monotonic() > deadline or self.tp._stop_requested:
                if self.tp._stop_requested:
                    raise TimeoutError("interrupted")
                raise TimeoutError(f"no {what() if callable(what) else what} before the timeout")
            self.ex.spin_once(timeout_sec=0.05)

    def send(self, p, frame: str, stamp: int | None = None) -> int:
        stamp = time.time_ns() if stamp is None else stamp
        self.sent = True
        self.pub.publish(self.cv.point_msg(self.cv.ns_stamp(stamp), p, frame))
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


def _states_arrays(states, h: float):
    from pkm_msgs_py import convert as cv
    ks, x, eff = [], [], []
    for m in states:
        try:
            k, xx = cv.step_index(m.header.stamp, h), cv.state_from_msg(m)
        except ValueError:
            continue
        ks.append(k)
        x.append(xx)
        eff.append(np.asarray(m.effort, float)[[0, 2]] if len(m.effort) == 4 else np.zeros(2))
    ks = np.asarray(ks)
    keep = np.concatenate([np.diff(ks) > 0, [True]]) if len(ks) else np.zeros(0, bool)   # last of duplicates
    return ks[keep], np.asarray(x)[keep], np.asarray(eff)[keep]


def graph_run_result(robot, ks, x, eff, k_start: int, h: float, goal, config=None):
    """A runner.RunResult of a graph recording from step k_start on (t = 0 at the move start)."""
    from bringup_scripts.runner import RunResult, Scenario, energy_series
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


def move_report(robot, ks, x, eff, started: dict, goal, h: float, shaper: dict | None) -> dict:
    """Metrics of a graph move, its unshaped baseline and the offline prediction (same calls)."""
    from bringup_scripts.analysis.metrics import comparison_metrics, move_metrics
    from bringup_scripts.analysis.simulation import simulate_move
    from pkm_shaper.planning import ShaperConfig
    k0 = int(started["step"])
    run = graph_run_result(robot, ks, x, eff, k0, h, goal)
    cfg = ShaperConfig(**{k: shaper[k] for k in ("family", "modes", "design", "profile", "options")}) \
        if shaper else ShaperConfig("none")
    from bringup_scripts.runner import Scenario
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


def cmd_goal(args) -> int:
    from pkm_msgs_py import topics as tp
    robot = load_robot(args) if args.wait else None
    tp.stop_on_signals()
    gc = _GoalClient(args.namespace, args.domain_id, args.wait)
    deadline = time.monotonic() + args.timeout
    where = f"goal ({args.x:g}, {args.y:g})"
    try:
        gc.spin_until(gc.shaper_matched, deadline, gc.waiting_for)
        if args.wait:
            gc.spin_until(lambda: gc.states, deadline, f"joint_states on {args.namespace}")
        stamp = gc.send((args.x, args.y), args.frame)
        answered = lambda: gc.answer(stamp, "accepted") or gc.answer(stamp, "rejected")  # noqa: E731
        while True:          # no answer at all: the goal did not arrive; sent again (same stamp)
            try:
                gc.spin_until(answered, min(deadline, time.monotonic() + RESEND_S),
                              f"answer on {args.namespace}/goal/status to the goal sent (stamp {stamp})")
                break
            except TimeoutError:
                if time.monotonic() >= deadline or tp._stop_requested:
                    raise
                gc.send((args.x, args.y), args.frame, stamp)
        a = gc.answer(stamp, "accepted")
        if a is None:
            r = gc.answer(stamp, "rejected")
            emit(args, r, f"{where} rejected: {r['reason']}: {r.get('why', '')}")
            return 1
        gid = a.get("goal_id", a.get("id"))
        if not args.wait:
            emit(args, a, f"{where} accepted (id {gid})")
            return 0
        print(f"{where} accepted (id {gid}); waiting for it to settle ...",
              file=sys.stderr if args.json else sys.stdout, flush=True)
        gc.spin_until(lambda: gc.ended(stamp, gid) or gc.answer(stamp, "started"), deadline,
                      "start of the move")
        end = gc.ended(stamp, gid)
        if end is not None and end.get("reason") == "already_there":
            emit(args, {**end, "ok": True}, f"{where} done: already there: {end.get('why', '')}")
            return 0
        gc.spin_until(lambda: gc.ended(stamp, gid), deadline,
                      "end of the move (done, failed, cancelled or superseded)")
        end = gc.ended(stamp, gid)
        if end["state"] != "done":        # failed (off its goal, another mode), cancelled (stop), superseded
            why = f"{end['state']}: {end.get('reason')}: {end.get('why', '')}"
            emit(args, {**end, "error": why}, f"{where} {why}")
            return 1
        started = [x for x in gc.answers if x.get("stamp") == stamp and x.get("state") == "started"][-1]
        h = 1.0 / float((gc.shaper or {}).get("control_rate", 1000.0))
        settle = _settled(robot, gc.states, (args.x, args.y), started, h, args.settle)
        gc.spin_until(settle, deadline, f"settling (2 % band held {args.settle:g} s)")
        ks, x, eff = _states_arrays(list(gc.states), h)
        shaper = started.get("plan") and {**{k: started["plan"][k] for k in ("family", "modes", "design",
                                                                               "profile")},
                                          "options": (gc.shaper or {}).get("options", {})}
        doc = move_report(robot, ks, x, eff, started, (args.x, args.y), h, shaper)
        doc["goal_id"] = end.get("goal_id")
        designed = gc.answer(stamp, "designed", end.get("goal_id"))
        if designed is not None:          # the model-based design: goal receipt -> final sequence
            doc["design_ms"] = designed.get("design_ms")
            doc["design"] = {k: designed["design"].get(k) for k in
                             ("status", "reason", "evaluations", "pre_pct", "pre_seed_pct", "solve_ms")}
        doc["task_space"] = task_space_check(robot, ks, x, int(started["step"]), (args.x, args.y))
        ok = doc["task_space"]["ok"]
        if not ok:
            doc["error"] = f"failed: {doc['task_space']['why']}"
        emit(args, doc, _report_text(doc))
        return 0 if ok else 1
    except TimeoutError as exc:
        why = f"{exc}" + ("" if tp._stop_requested else f" ({args.timeout:g} s)")
        if args.json:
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


def _settled(robot, states, goal, started, h, hold):
    from pkm_msgs_py import convert as cv
    from pkm_plant.kinematics import end_effector
    k0 = int(started["step"])
    start = None
    band = [None]

    def check():
        nonlocal start
        if not states:
            return False
        m = states[-1]
        k = cv.step_index(m.header.stamp, h)
        p = end_effector(robot, np.asarray(m.position, float))
        if start is None:
            first = next((s for s in states if cv.step_index(s.header.stamp, h) >= k0), None)
            if first is None:
                return False
            start = end_effector(robot, np.asarray(first.position, float))
            band[0] = (0.02 * float(np.linalg.norm(np.asarray(goal) - start)), None)
        tol, since = band[0]
        if np.linalg.norm(p - np.asarray(goal)) > max(tol, 1e-9):
            band[0] = (tol, None)
            return False
        band[0] = (tol, since if since is not None else k)
        return (k - band[0][1]) * h >= hold
    return check


def _report_text(doc) -> str:
    m = doc["metrics"]
    lines = [f"move {tuple(round(v, 4) for v in doc['start'])} -> {tuple(doc['goal'])} started at t = "
             f"{doc['t_start']:.3f} s, recorded {doc['duration_s']:.3f} s",
             f"  overshoot θ1, θ2   {fmt(m['overshoot_pct'], 2)} %",
             f"  settling time (2%) {fmt(m['settling_time_s'])} s",
             f"  peak torque        {fmt(m['peak_torque'])} N m",
             f"  final error        {m['final_error_m']:.2e} m"]
    ts = doc.get("task_space")
    if ts is not None:
        lines.append(f"  task space         E at ({ts['final'][0]:.4f}, {ts['final'][1]:.4f}) m, "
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


# ----------------------------------------------------------------------------- run_scenario
def _params_file_of(robot, directory) -> Path:
    nested: dict = {}
    for k, v in robot.to_flat().items():
        sec, key = k.split(".", 1)
        nested.setdefault(sec, {})[key] = v
    path = Path(directory) / "robot.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": nested}}))
    return path


def run_scenario(robot, start, goal, family: str = "zv", design: str = "mean", duration: float = 6.0,
                 record_dir=None, *, modes: str = "all", profile: str = "step", control_rate: float = 1000.0,
                 executor: str = "events", timeout: float = 600.0):
    """One move through a lockstep graph composed in this process: (RunResult, metrics).

    The goal is sent once the graph runs; the result starts (t = 0) at the sample where the
    shaper applied it and lasts ``duration`` s. ``record_dir``: also record the graph
    (bringup_scripts.logs.recorder), if given.
    """
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PointStamped
    from sensor_msgs.msg import JointState

    from pkm_msgs_py import convert as cv
    from pkm_msgs_py import topics as tp
    ns = "/pkm"
    with tempfile.TemporaryDirectory() as tmp:
        ros_args = ros_arguments(_params_file_of(robot, tmp), ns, {
            "plant.mode": "lockstep", "plant.initial_position": list(start),
            "graph.control_rate": control_rate, "shaper.family": family, "shaper.modes": modes,
            "shaper.design": design, "shaper.profile": profile})
        ctx, ex, nodes = compose(ros_args, executor, domain_id=_private_domain())
    import rclpy
    from rclpy.logging import LoggingSeverity
    for n in nodes:                                      # the caller prints its own progress
        n.get_logger().set_level(LoggingSeverity.WARN)
    h = 1.0 / control_rate
    drv = rclpy.create_node("pkm_scenario", namespace=ns, context=ctx)
    states, answers, recorder = [], [], None
    drv.create_subscription(JointState, tp.JOINT_STATES, states.append, tp.STREAM_QOS)
    drv.create_subscription(DiagnosticStatus, tp.GOAL_STATUS, lambda m: answers.append(cv.status_values(m)),
                            tp.GOAL_STATUS_QOS)
    pub = drv.create_publisher(PointStamped, tp.GOAL, tp.GOAL_QOS)
    ex.add_node(drv)
    deadline = time.monotonic() + timeout
    try:
        if record_dir is not None:
            from bringup_scripts.logs.recorder import start_recorder
            recorder = start_recorder(record_dir, namespace=ns, executor=ex, context=ctx)

        def spin_until(cond, what):
            while not cond():
                if time.monotonic() > deadline:
                    raise RuntimeError(f"run_scenario: no {what} within {timeout:g} s")
                ex.spin_once(timeout_sec=0.1)
        spin_until(lambda: states and _shaper_listens(drv, pub), "running graph")
        pub.publish(cv.point_msg(cv.ns_stamp(1), goal))
        spin_until(lambda: any(a["state"] in ("started", "rejected") for a in answers), "answer to the goal")
        started = next(a for a in answers if a["state"] in ("started", "rejected"))
        if started["state"] == "rejected":
            raise ValueError(f"goal {tuple(goal)} rejected: {started['reason']}: {started.get('why')}")
        k_end = int(started["step"]) + int(round(duration / h))
        spin_until(lambda: cv.step_index(states[-1].header.stamp, h) >= k_end, "end of the run")
    finally:
        if recorder is not None:
            # let the recorder take the last states too (it is another subscriber), bounded
            end = time.monotonic() + 1.0
            topic = f"{ns}/{tp.JOINT_STATES}"
            while (recorder.node is not None and time.monotonic() < end
                   and recorder.node.writer.message_counts.get(topic, 0) < len(states)):
                ex.spin_once(timeout_sec=0.05)
            recorder.stop()
        for n in nodes + [drv]:
            n.destroy_node()
        ctx.try_shutdown()
    ks, x, eff = _states_arrays(states, h)
    sel = ks <= k_end
    shaper = {"family": family, "modes": modes, "design": design, "profile": profile, "options": {}}
    doc = move_report(robot, ks[sel], x[sel], eff[sel], started, goal, h,
                      shaper if family != "none" else None)
    run = graph_run_result(robot, ks[sel], x[sel], eff[sel], int(started["step"]), h, goal)
    run.shaper = started.get("plan")
    return run, doc["metrics"]


def _shaper_listens(node, pub) -> bool:
    """The shaper node subscribes to the goal topic and ``pub`` has matched every goal reader
    discovery shows (a recorder too): a goal published now reaches the shaper."""
    infos = node.get_subscriptions_info_by_topic(pub.topic_name)
    return (any(i.node_name == _GoalClient.SHAPER for i in infos)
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
            if time.monotonic() > deadline or tp._stop_requested:
                raise TimeoutError(f"no service {name} (std_srvs/srv/Trigger) before the timeout: is "
                                   "`pkm up` running, same namespace and domain?")
            ex.spin_once(timeout_sec=0.05)
        fut = cli.call_async(Trigger.Request())
        while not fut.done():
            if time.monotonic() > deadline or tp._stop_requested:
                raise TimeoutError(f"no answer from {name} before the timeout")
            ex.spin_once(timeout_sec=0.05)
        res = fut.result()
        return bool(res.success), res.message
    finally:
        node.destroy_node()
        ctx.try_shutdown()


def _private_domain() -> int:
    """A domain id for an in-process graph nobody else should see (from this pid)."""
    env = os.environ.get("ROS_DOMAIN_ID")
    return int(env) if env and env.isdigit() else 1 + os.getpid() % 100
