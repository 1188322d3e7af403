"""`pkm view` on a running graph, seen by a real WebSocket client speaking the Foxglove protocol
(subprotocol foxglove.sdk.v1, the `websockets` package): serverInfo and advertise, subscribe to
the scene, a plot channel and the goal log, receive their messageData frames for a move,
unsubscribe and see them stop; and a client that subscribes and never reads does not slow the
graph nor the view."""

import json
import os
import re
import socket
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from rosutil import Graph, GraphProbe, last_step, wait_for  # noqa: E402

pytestmark = pytest.mark.ros
websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")
from websockets.sync.client import connect  # noqa: E402

from bringup_scripts.graph.foxglove_view import decode_protobuf, scene_lines  # noqa: E402

PKM = str(Path(sys.executable).parent / "pkm")
SUBPROTOCOL = "foxglove.sdk.v1"


class Client:
    """A Foxglove WebSocket client: the advertised channels, and every binary frame received
    (monotonic time, subscription id, payload) from a reader thread."""

    def __init__(self, port: int):
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=10)
        assert self.ws.subprotocol == SUBPROTOCOL
        self.info, self.channels = None, {}
        deadline = time.monotonic() + 10
        while not (self.info and self.channels):
            doc = json.loads(self.ws.recv(timeout=max(deadline - time.monotonic(), 0.01)))
            if doc["op"] == "serverInfo":
                self.info = doc
            elif doc["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in doc["channels"]})
        self.frames, self.lock, self._stop = [], threading.Lock(), False
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self):
        while not self._stop:
            try:
                m = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except websockets.ConnectionClosed:
                return
            if isinstance(m, bytes) and m[0] == 1:                      # messageData
                sid = struct.unpack_from("<I", m, 1)[0]
                with self.lock:
                    self.frames.append((time.monotonic(), sid, m[13:]))

    def subscribe(self, subs: dict[int, str]):
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": self.channels[topic]["id"]} for sid, topic in subs.items()]}))

    def unsubscribe(self, sids):
        self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": list(sids)}))

    def of(self, sid: int, since: float = 0.0) -> list:
        with self.lock:
            return [(t, p) for t, s, p in self.frames if s == sid and t >= since]

    def close(self):
        self._stop = True
        self.thread.join(timeout=2)
        self.ws.close()


def stuck_client(port: int, channel_ids: list[int]) -> socket.socket:
    """A client that upgrades, subscribes to ``channel_ids`` and then never reads (a 4 KiB receive
    buffer, so that the server's writes to it back up within a second)."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.settimeout(10)
    s.connect(("127.0.0.1", port))
    s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
               f"Sec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n").encode())
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    assert b" 101 " in head.split(b"\r\n", 1)[0], head
    body = json.dumps({"op": "subscribe", "subscriptions": [
        {"id": 100 + i, "channelId": c} for i, c in enumerate(channel_ids)]}).encode()
    mask = os.urandom(4)
    n = len(body)
    hdr = bytes([0x81, 0x80 | 126]) + struct.pack(">H", n) if n > 125 else bytes([0x81, 0x80 | n])
    s.sendall(hdr + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(body)))
    return s


def send_queue(local_port: int, remote_port: int) -> int | None:
    """Bytes a local TCP socket (127.0.0.1:local_port -> remote_port) has not got off its hands
    (/proc/net/tcp's tx_queue), None if there is no such socket."""
    want = (f"0100007F:{local_port:04X}", f"0100007F:{remote_port:04X}")
    for row in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = row.split()
        if (f[1], f[2]) == want:
            return int(f[4].split(":")[0], 16)
    return None


def cpu_s(pid: int) -> float:
    """User + system CPU time of a process (s)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def scene_x(payload: bytes) -> float:
    """x of chain 1's distal tip (E) in an encoded scene: the last vertex of its link lines."""
    return float(scene_lines(payload)["links"][0][-1, 0])


def test_a_foxglove_client_sees_the_move_and_a_client_that_never_reads_slows_nothing(tmp_path):
    with Graph(tmp_path) as g, GraphProbe(g) as probe:
        up = g.spawn("pkm_up", [PKM, "up", "--namespace", g.ns, "--foxglove", "127.0.0.1:0"])
        served = r"pkm view: \S+ on ws://127\.0\.0\.1:(\d+) \(robot from (.*?)\);"
        line = wait_for(lambda: re.search(served, up.log()), 60, what="pkm up --foxglove's view address")
        port, source = int(line.group(1)), line.group(2)
        view_pid = int(re.search(r"started the Foxglove view \(pid (\d+)\)", up.log()).group(1))
        assert source.startswith("--params ") and source.endswith("paper.yaml")
        probe.wait_running()
        c = Client(port)
        topics = {k: f"{g.ns}/{k}" for k in ("scene", "plot/joints", "plot/energy", "goals")}
        assert set(topics.values()) <= set(c.channels), c.channels
        assert c.channels[topics["scene"]]["schemaName"] == "foxglove.SceneUpdate"
        assert c.channels[topics["goals"]]["schemaName"] == "foxglove.Log"
        assert c.channels[topics["plot/joints"]]["encoding"] == "json"
        SCENE, JOINTS, ENERGY, GOALS = 1, 2, 3, 4
        c.subscribe({SCENE: topics["scene"], JOINTS: topics["plot/joints"], ENERGY: topics["plot/energy"],
                     GOALS: topics["goals"]})
        wait_for(lambda: c.of(SCENE) and c.of(JOINTS), 15, what="the first scene and joint sample")
        x0 = scene_x(c.of(SCENE)[-1][1])
        assert x0 == pytest.approx(0.6, abs=1e-3)                       # at home

        # -- a move: the links' points move, the joints channel follows, the goal log answers
        stamp = probe.send_goal(0.7, 1.15)
        assert probe.reply(stamp)["state"] == "accepted"
        wait_for(lambda: scene_x(c.of(SCENE)[-1][1]) > 0.69, 30, what="E drawn near x = 0.7")
        xs = [scene_x(p) for _, p in c.of(SCENE)]
        assert min(xs) < 0.601 and max(xs) > 0.69                      # the links' points moved
        logs = wait_for(lambda: [decode_protobuf(p) for _, p in c.of(GOALS)], 10, what="a goal log line")
        texts = [d[3][0].decode() for d in logs]
        assert any(t.endswith("(0.7, 1.15) accepted") for t in texts), texts
        samples = [json.loads(p) for _, p in c.of(JOINTS)]
        ts = np.array([s["t"] for s in samples])
        assert np.all(np.diff(ts) >= 0.01 - 1e-9)                       # <= 100 Hz of graph time
        assert {"theta1", "phi1", "theta2", "phi2"} <= set(samples[-1]["position"])
        assert any(abs(s["velocity"]["theta1"]) > 1e-3 for s in samples)
        # the way there, 100 samples a second of graph time (the scenes are 30 a wall second: a
        # fast graph crosses in a few)
        th = np.array([s["position"]["theta1"] for s in samples])
        th0, th1 = th[0], th[-1]
        assert np.sum((th - th0) * (th - th1) < 0) >= 10, th
        assert all(json.loads(p)["energy_J"] >= 0 for _, p in c.of(ENERGY)) and c.of(ENERGY)

        # -- a client that subscribes to everything and never reads: nothing slows down. The
        # plant's step rate and the scenes the reading client gets, with it connected against
        # the windows just before and after (the machine's load drifts; one window is noise)
        def rates(window: float):
            t0, k0, n0, cpu0 = time.monotonic(), last_step(probe.states), len(c.of(SCENE)), cpu_s(view_pid)
            time.sleep(window)
            dt = time.monotonic() - t0
            return ((last_step(probe.states) - k0) / dt, (len(c.of(SCENE)) - n0) / dt,
                    (cpu_s(view_pid) - cpu0) / dt)
        before = rates(1.5)
        stuck = stuck_client(port, [ch["id"] for ch in c.channels.values()])
        try:
            time.sleep(1.0)                                              # its buffers fill
            during = rates(2.0)
            assert up.alive() and Path(f"/proc/{view_pid}").exists()
            backlog = send_queue(port, stuck.getsockname()[1])
            # the server's socket to it is full: its writes to that client wait, nothing else does
            assert backlog is not None and backlog > 0, backlog
        finally:
            stuck.close()
        after = rates(1.5)
        print("plant steps/s, scenes/s, view CPU s/s: before {:.0f} {:.1f} {:.2f}, with a client that never "
              "reads {:.0f} {:.1f} {:.2f} ({} bytes unsent to it), after {:.0f} {:.1f} {:.2f}".format(
                  *before, *during, backlog, *after))
        assert max(before[1], during[1], after[1]) <= 31                 # <= 30 Hz
        for i, what in ((0, "plant steps/s"), (1, "scenes/s")):
            ref = 0.5 * (before[i] + after[i])
            assert during[i] >= 0.5 * ref, f"{what}: {during[i]:.1f} with the stuck client, {ref:.1f} without"
        # nor does the view work harder for it (a server that retried or copied per client would)
        assert during[2] <= 1.5 * max(before[2], after[2]) + 0.05, (before, during, after)

        # -- unsubscribe: the frames stop (those in flight within 0.5 s)
        c.unsubscribe([SCENE, JOINTS, ENERGY, GOALS])
        time.sleep(0.5)
        quiet = time.monotonic()
        time.sleep(1.0)
        assert not any(c.of(s, since=quiet) for s in (SCENE, JOINTS, ENERGY, GOALS))
        c.close()

        # -- pkm view on its own, without --params: the robot from the running plant's parameters
        view = g.spawn("view", [PKM, "view", "--namespace", g.ns, "--port", "0"])
        line = wait_for(lambda: re.search(r"on ws://127\.0\.0\.1:(\d+) \(robot from (.*?)\);", view.log()),
                        30, what=f"pkm view's address; log:\n{view.log()}")
        assert line.group(2) == f"{g.ns}/plant's parameters"
        assert view.stop() == 0, view.log()
        assert "pkm view: stopped (SIGINT)" in view.log()
        # pkm up stops its view with the graph
        assert up.stop() == 0, up.log()
        assert re.search(r"stopped: .*foxglove 0", up.log()), up.log()
        gone = not Path(f"/proc/{view_pid}").exists()
        assert gone or "zombie" in Path(f"/proc/{view_pid}/status").read_text()
