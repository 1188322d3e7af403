"""Helpers for tests that start the node graph as real processes.

* :func:`ros_env` gives a test its own ROS domain (1..100) on localhost discovery;
* :class:`Graph` starts node processes with the venv's python (``sys.executable -m``), logs
  each to a file and stops every one of them by pid (SIGINT, bounded wait, SIGKILL);
* :class:`Probe` is the test's own node, in its own rclpy context on that domain, spun in
  a background thread: it records topics and publishes goals and malformed messages;
* :func:`wait_for` polls a condition against a steady-clock deadline (no bare sleeps).
"""

from __future__ import annotations

import itertools
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PRESET = ROOT / "pkm_msgs_py" / "pkm_msgs_py" / "presets" / "paper.yaml"
NODES = {"plant": "pkm_plant.plant_node", "controller": "pkm_controller.controller_node",
         "shaper": "pkm_shaper.shaper_node"}
_domains = itertools.count()
#: This run's own token in every namespace: pids wrap (pid_max 32768 on the CI machine) and the
#: machine is shared, so "/pkm_<pid>_<n>" alone can meet a graph an earlier process left running.
RUN_TOKEN = secrets.token_hex(3)


def new_domain() -> int:
    """A ROS domain id in 1..100 for one test: this run's pid plus a counter."""
    return 1 + (os.getpid() * 37 + 11 * next(_domains)) % 100


def ros_env(domain: int, **extra) -> dict:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0",
               RCUTILS_COLORIZED_OUTPUT="0")
    env.update({k: str(v) for k, v in extra.items()})
    return env


def wait_for(condition, timeout: float, interval: float = 0.02, what: str = "condition"):
    """Poll ``condition()`` until it is truthy (returned) or ``timeout`` s pass (AssertionError)."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


class Proc:
    """One child process with its log file."""

    def __init__(self, name: str, argv: list[str], env: dict, log: Path):
        self.name, self.argv, self.log_path = name, argv, log
        self._fh = open(log, "wb")
        self.popen = subprocess.Popen(argv, env=env, stdout=self._fh, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, cwd=ROOT, start_new_session=True)
        self.pid = self.popen.pid

    def log(self) -> str:
        if not self._fh.closed:
            self._fh.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.popen.poll() is None

    def send(self, sig=signal.SIGINT) -> None:
        if sig is not None and self.alive():
            os.kill(self.pid, sig)

    def wait(self, timeout: float):
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, sig=signal.SIGINT, timeout: float = 5.0):
        """Signal, wait up to ``timeout`` s, then SIGKILL; the exit status."""
        self.send(sig)
        rc = self.wait(timeout)
        if rc is None:
            os.kill(self.pid, signal.SIGKILL)
            rc = self.popen.wait(timeout=10)
        self._fh.close()
        return rc


class Graph:
    """Node processes of one test on one domain; use as a context manager."""

    def __init__(self, tmp_path: Path, domain: int | None = None, namespace: str | None = None):
        # A namespace of its own too: another test run on the same domain cannot cross-talk.
        self.tmp, self.domain = Path(tmp_path), domain or new_domain()
        self.ns = namespace or f"/pkm_{os.getpid()}_{RUN_TOKEN}_{next(_domains)}"
        self.env = ros_env(self.domain)
        self.procs: list[Proc] = []

    def start(self, node: str, *ros_args: str, params: Path | str | None = PRESET,
              executor: str = "events", name: str | None = None) -> Proc:
        argv = [sys.executable, "-m", NODES[node], "--executor", executor, "--ros-args"]
        if params is not None:
            argv += ["--params-file", str(params)]
        argv += ["-r", f"__ns:={self.ns}", *ros_args]
        return self.spawn(name or node, argv)

    def spawn(self, name: str, argv: list[str]) -> Proc:
        n = sum(p.name == name for p in self.procs)
        p = Proc(name, argv, self.env, self.tmp / f"{name}{'' if n == 0 else n}.log")
        self.procs.append(p)
        return p

    def stop_all(self, sig=signal.SIGINT) -> dict:
        for p in self.procs:
            p.send(sig)
        return {p.name: p.stop(None) for p in self.procs}

    def logs(self) -> str:
        return "\n".join(f"----- {p.name} (pid {p.pid}) -----\n{p.log()}" for p in self.procs)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop_all()


class Probe:
    """The test's node: own context on the graph's domain, spun in a background thread."""

    def __init__(self, domain: int, namespace: str = "/pkm", name: str = "probe"):
        import rclpy
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor
        self.ns = namespace.rstrip("/")
        self.context = Context()
        from rclpy.signals import SignalHandlerOptions
        rclpy.init(context=self.context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.records: dict[str, list] = {}
        self.errors: list[str] = []
        self.last_spin = time.monotonic()          # when spin_once last returned
        self.lock = threading.Lock()
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        """Spin until closed. An exception while the context is still up does not end the
        thread (a probe that stopped taking messages would look like a graph that stopped
        answering); it is kept in ``errors`` and shown by the waits that time out."""
        while not self._stop and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
                self.last_spin = time.monotonic()
            except Exception as exc:
                if self._stop or not self.context.ok():      # context shut down while waiting
                    break
                self.errors.append(repr(exc))
                time.sleep(0.01)

    def name(self, topic: str) -> str:
        return topic if topic.startswith("/") else f"{self.ns}/{topic}"

    def record(self, topic: str, msg_type, qos, key: str | None = None) -> list:
        """Append (monotonic time, msg) of every message on ``topic``; the list.

        The reader keeps up to 10000 samples of a reliable topic, so that a busy test
        process (2 cores, 3 nodes) loses nothing the writer still holds."""
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        if qos.reliability == ReliabilityPolicy.RELIABLE:
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=qos.reliability,
                             durability=qos.durability)
        out = self.records.setdefault(key or topic, [])

        def cb(msg):
            with self.lock:
                out.append((time.monotonic(), msg))
        self.node.create_subscription(msg_type, self.name(topic), cb, qos)
        return out

    def publisher(self, topic: str, msg_type, qos):
        return self.node.create_publisher(msg_type, self.name(topic), qos)

    def wait_matched(self, pub, n: int = 1, timeout: float = 15.0):
        wait_for(lambda: pub.get_subscription_count() >= n, timeout,
                 what=f"{n} subscriber(s) of {pub.topic_name}")

    def close(self):
        self._stop = True
        self.thread.join(timeout=2)
        self.executor.shutdown(timeout_sec=1)
        self.node.destroy_node()
        self.context.try_shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---------------------------------------------------------------------------- graph helpers
H = 1e-3            # the preset's control period (graph.control_rate 1000 Hz)
START_TIMEOUT = 60.0


def start_graph(g: Graph, executor: str = "events", plant=(), controller=(), shaper=(),
                params=PRESET) -> dict:
    """plant, controller and shaper processes of a graph; {name: Proc}."""
    return {name: g.start(name, *extra, executor=executor, params=params)
            for name, extra in (("plant", plant), ("controller", controller), ("shaper", shaper))}


def step(msg, h: float = H) -> int:
    from pkm_msgs_py.convert import step_index
    return step_index(msg.header.stamp, h)


def last_step(records, h: float = H) -> int:
    return step(records[-1][1], h) if records else -1


def answers(records, state: str | None = None) -> list[dict]:
    """goal/status key/values, optionally only those in ``state`` (accepted, rejected, ...)."""
    from pkm_msgs_py.convert import status_values
    out = [status_values(m) for _, m in list(records)]
    return [a for a in out if state is None or a.get("state") == state]


def goal_msg(x, y, z=0.0, frame="world", stamp_ns=1):
    from geometry_msgs.msg import PointStamped

    from pkm_msgs_py.convert import ns_stamp
    m = PointStamped()
    m.header.stamp, m.header.frame_id = ns_stamp(stamp_ns), frame
    m.point.x, m.point.y, m.point.z = float(x), float(y), float(z)
    return m


class GraphProbe(Probe):
    """A probe that records joint_states, goal/status and reference and can send goals."""

    def __init__(self, graph_or_domain, namespace: str = "/pkm"):
        if isinstance(graph_or_domain, Graph):
            graph_or_domain, namespace = graph_or_domain.domain, graph_or_domain.ns
        super().__init__(graph_or_domain, namespace)
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import PointStamped
        from sensor_msgs.msg import JointState

        from pkm_msgs_py import topics as tp
        self.states = self.record(tp.JOINT_STATES, JointState, tp.STREAM_QOS)
        self.refs = self.record(tp.REFERENCE, JointState, tp.STREAM_QOS)
        self.status = self.record(tp.GOAL_STATUS, DiagnosticStatus, tp.GOAL_STATUS_QOS)
        self.goal_pub = self.publisher(tp.GOAL, PointStamped, tp.GOAL_QOS)

    def wait_running(self, timeout: float = START_TIMEOUT, steps: int = 20):
        wait_for(lambda: last_step(self.states) >= steps and self.goal_pub.get_subscription_count() > 0,
                 timeout, what="the graph to run (joint_states, a shaper on goal)")

    def send_goal(self, x, y, **kw) -> int:
        stamp = kw.pop("stamp_ns", None) or time.time_ns()
        self.goal_pub.publish(goal_msg(x, y, stamp_ns=stamp, **kw))
        return stamp

    def answer(self, stamp: int, state: str, timeout: float = 20.0) -> dict:
        return self._wait_answer(stamp, (state,), timeout, f"goal/status {state} of goal {stamp}")

    def reply(self, stamp: int, timeout: float = 20.0) -> dict:
        """The accepted or rejected answer to a goal."""
        return self._wait_answer(stamp, ("accepted", "rejected"), timeout, f"an answer to goal {stamp}")

    def _wait_answer(self, stamp: int, states: tuple, timeout: float, what: str) -> dict:
        try:
            return wait_for(lambda: next((a for a in answers(self.status) if a.get("goal_stamp_ns") == stamp
                                          and a.get("state") in states), None), timeout, what=what)
        except AssertionError as exc:
            seen = [(a.get("state"), a.get("reason")) for a in answers(self.status)
                    if a.get("goal_stamp_ns") == stamp]
            why = (f"{exc}; answers seen to it: {seen}; states recorded: {len(self.states)}, the last at "
                   f"step {last_step(self.states)}; probe errors: {self.errors[:3]}; its spin_once last "
                   f"returned {time.monotonic() - self.last_spin:.1f} s ago")
            raise AssertionError(why) from None

    def wait_step(self, k: int, timeout: float = 120.0):
        wait_for(lambda: last_step(self.states) >= k, timeout, what=f"step {k}")


def one_move_with_plant_file(tmp_path, plant_file, start, goal, steps: int) -> dict:
    """A lockstep graph whose plant runs its own params file (a robot apart from the model),
    started with E at ``start``; one goal, followed for ``steps`` steps after the move starts.

    Returns {"states": {step: [q, qd]}, "started": the goal's started answer, "designed": its
    designed answer, "k_end": the last step waited for}.
    """
    with Graph(tmp_path) as g, GraphProbe(g) as pr:
        g.start("plant", "-p", f"plant.initial_position:=[{start[0]},{start[1]}]", params=plant_file)
        g.start("controller")
        g.start("shaper")
        pr.wait_running()
        stamp = pr.send_goal(*goal)
        started = pr.answer(stamp, "started")
        k_end = int(started["step"]) + int(steps)
        pr.wait_step(k_end)
        states = {step(m): list(m.position) + list(m.velocity) for _, m in list(pr.states)}
        designed = pr.answer(stamp, "designed")
    return {"states": states, "started": started, "designed": designed, "k_end": k_end}
