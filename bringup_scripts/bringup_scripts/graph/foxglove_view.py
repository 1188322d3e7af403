"""``pkm view``: a running graph served live to Foxglove through the Foxglove SDK's WebSocket
server (no foxglove_bridge).

Two halves:

* :class:`ViewModel` (no ROS node, no server): turns what the graph publishes (joint values,
  references, efforts, goal answers, the shaper's status) into the payloads of the channels
  below — the scene as plain data (:func:`scene_entities`: lines and spheres with colours), the
  plot channels as JSON objects — decimated: the scene at most :data:`SCENE_HZ`, each plot
  channel at most :data:`PLOT_HZ` in graph time. Unit-tested (bringup_scripts/test/test_foxglove_scene.py).
* :class:`ViewNode` + :func:`serve`: an rclpy node in the graph's namespace that feeds the
  model and logs its payloads to the SDK's channels (``foxglove.start_server``).

Channels (``NS`` = the graph's namespace, ``/pkm`` by default):

===================  ===========================  ==============================================
topic                schema / encoding            what
===================  ===========================  ==============================================
``NS/scene``         foxglove.SceneUpdate (pb)    links (lines), joints (spheres), the platform,
                                                  the goal, the path of E / the platform so far
``NS/plot/joints``   JSON                         every joint's position, velocity, effort
``NS/plot/reference`` JSON                        the actuated joints' reference r, r_dot
``NS/plot/effort``   JSON                         the controller's effort command
``NS/plot/energy``   JSON                         the energy against the reference (see below)
``NS/plot/modes``    JSON                         the shaper's modes (f_hz, zeta), its design
``NS/goals``         foxglove.Log (pb)            every goal answer, one line each
===================  ===========================  ==============================================

The energy is E = 1/2 qd^T M(q) qd + 1/2 sum Kp (r - theta)^2 with r the current reference
(the runner's ``energy_series`` with the reference for the goal): once the shaped command has
ended, r is the goal and E is the move's residual energy.
"""

from __future__ import annotations

import math
import struct
import time
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["SCENE_HZ", "PLOT_HZ", "PATH_POINTS", "PATH_STEP_M", "FULL_EVERY_S", "CHANNELS", "ViewModel",
           "scene_entities", "channel_topics", "scene_update", "log_message", "decode_protobuf",
           "scene_lines", "scene_spheres", "draw_scene", "picture", "PlanarMeasure", "margin_colour",
           "ViewNode", "open_channels", "robot_from_graph", "serve", "DEFAULT_HOST", "DEFAULT_PORT",
           "BACKLOG"]

SCENE_HZ = 30.0
PLOT_HZ = 100.0
#: The path so far keeps at most this many points (one per >= 2 mm of travel).
PATH_POINTS = 500
PATH_STEP_M = 2e-3
#: Every entity (the path, the goal too) is in a scene at least this often.
FULL_EVERY_S = 1.0
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
#: Outgoing messages the SDK's server buffers per client (its ``message_backlog_size``): when a
#: client does not read, the oldest data message is dropped; nothing waits on the client.
BACKLOG = 256

#: channel key -> topic relative to the namespace
CHANNELS = {"scene": "scene", "joints": "plot/joints", "reference": "plot/reference",
            "effort": "plot/effort", "energy": "plot/energy", "modes": "plot/modes", "goals": "goals"}

_CHAIN_RGBA = ((0.12, 0.47, 0.71, 1.0), (1.0, 0.50, 0.05, 1.0), (0.58, 0.40, 0.74, 1.0),
               (0.55, 0.34, 0.29, 1.0), (0.89, 0.47, 0.76, 1.0), (0.74, 0.74, 0.13, 1.0))
_LINK_M, _JOINT_M, _PLATFORM_M, _GOAL_M = 0.02, 0.045, 0.07, 0.06
_PATH_RGBA = (0.17, 0.63, 0.17, 0.8)
_GOAL_RGBA = (0.9, 0.1, 0.1, 0.45)


def channel_topics(namespace: str) -> dict[str, str]:
    """The channels' topics in ``namespace`` (``/pkm`` -> ``/pkm/scene`` ...)."""
    ns = namespace.rstrip("/")
    return {k: f"{ns}/{v}" for k, v in CHANNELS.items()}


def _light(rgba) -> tuple:
    return tuple(0.55 * c + 0.45 for c in rgba[:3]) + (1.0,)


def margin_colour(measure: float, margin: float) -> tuple[float, float, float, float] | None:
    """The links' colour for a singularity measure: None (the chains' own colours) from
    WARN_FACTOR x margin up, orange down to the margin, red below (as the markers' warning)."""
    from pkm_msgs_py.markers import WARN_FACTOR, warning_colour
    return None if measure >= WARN_FACTOR * margin else warning_colour(measure, margin)


class PlanarMeasure:
    """A planar robot's type-2 measure from its joint values: sigma_min / sigma_max of the
    homogenised platform matrix A (pkm_plant's ``PlanarModel.measures``, ``A_sigma_ratio``), the
    coordinates q recovered from the joint values w = T q + w0 by least squares."""

    def __init__(self, desc):
        from pkm_plant.planar_model import PlanarModel
        self.model = PlanarModel(desc)
        self.pinv = np.linalg.pinv(self.model.T)
        self.margin = float(desc.min_type2_ratio)

    def __call__(self, joints) -> float:
        q = self.pinv @ (np.asarray(joints, float) - self.model.w0)
        return float(self.model.measures(q)["A_sigma_ratio"])


def scene_entities(robot, joints, goal=None, path=(), planar_measure=None) -> dict[str, Any]:
    """The mechanism at its joint values as plain data, one entity per part.

    ``robot``: the five-bar's RobotDescription (joints = [theta1, phi1, theta2, phi2]) or a
    PlanarDescription (its joint values chain by chain). Returns ``{"entities": [{"id", "lines":
    [{"points": (n, 2) array, "colours": [rgba per segment], "thickness"}], "spheres": [{"p",
    "d", "rgba"}]}], "measure": the singularity measure or None, "margin": its limit or None,
    "platform": (x, y)}``. The five-bar's measure is |sin(phi1 - phi2)| against
    ``min_parallel_sin``, a planar robot's its type-2 ratio against ``min_type2_ratio`` when
    ``planar_measure`` (a :class:`PlanarMeasure`) is given; links turn orange then red as it
    nears the margin.
    """
    from pkm_msgs_py.markers import mechanism_points, planar_mechanism_points
    from pkm_msgs_py.planar import PlanarDescription

    measure = margin = None
    links, spheres = [], []
    if isinstance(robot, PlanarDescription):
        pts = planar_mechanism_points(robot, joints)
        warn = None
        if planar_measure is not None:
            measure, margin = planar_measure(joints), planar_measure.margin
            warn = margin_colour(measure, margin)
        for ci, line in enumerate(pts["chains"]):
            shade = _CHAIN_RGBA[ci % len(_CHAIN_RGBA)]
            cols = [warn or (shade if k == 0 else _light(shade)) for k in range(len(line) - 1)]
            links.append({"points": np.asarray(line), "colours": cols, "thickness": _LINK_M})
            for k, p in enumerate(line[:-1] if robot.dof == 2 else line):
                spheres.append({"p": p, "d": _JOINT_M,
                                "rgba": (0.15, 0.15, 0.15, 1.0) if k == 0 else (0.6, 0.6, 0.6, 1.0)})
        platform = pts["pose"][:2]
        plat = [{"p": platform, "d": _PLATFORM_M, "rgba": (0.17, 0.63, 0.17, 1.0)}]
        plat_lines = []
        if robot.dof == 3:
            pj = pts["platform_joints"]
            plat_lines = [{"points": np.vstack([pj, pj[:1]]), "colours": [(0.17, 0.63, 0.17, 1.0)] * len(pj),
                           "thickness": _LINK_M}]
    else:
        q = np.asarray(joints, float)
        pts = mechanism_points(robot, q)
        measure, margin = abs(math.sin(q[1] - q[3])), float(robot.min_parallel_sin)
        warn = margin_colour(measure, margin)
        for j in range(2):
            shade = _CHAIN_RGBA[j]
            line = np.array([pts["bases"][j], pts["elbows"][j], pts["tips"][j]])
            cols = [warn or shade, warn or _light(shade)]
            links.append({"points": line, "colours": cols, "thickness": _LINK_M})
            spheres.append({"p": pts["bases"][j], "d": _JOINT_M, "rgba": (0.15, 0.15, 0.15, 1.0)})
            spheres.append({"p": pts["elbows"][j], "d": _JOINT_M, "rgba": (0.6, 0.6, 0.6, 1.0)})
        platform = pts["tips"][0]
        plat = [{"p": platform, "d": _PLATFORM_M, "rgba": (0.17, 0.63, 0.17, 1.0)},
                {"p": pts["tips"][1], "d": 0.5 * _JOINT_M, "rgba": _CHAIN_RGBA[1]}]
        plat_lines = []
    entities = [{"id": "links", "lines": links, "spheres": []},
                {"id": "joints", "lines": [], "spheres": spheres},
                {"id": "platform", "lines": plat_lines, "spheres": plat}]
    entities.append(_path_entity(path))
    entities.append({"id": "goal", "lines": [], "spheres": [] if goal is None else [
        {"p": np.asarray(goal, float)[:2], "d": _GOAL_M, "rgba": _GOAL_RGBA}]})
    return {"entities": entities, "measure": measure, "margin": margin,
            "platform": (float(platform[0]), float(platform[1]))}


def _path_entity(path) -> dict:
    path = np.asarray(path, float).reshape(-1, 2)
    return {"id": "path", "spheres": [], "lines": [] if len(path) < 2 else [
        {"points": path, "colours": [_PATH_RGBA] * (len(path) - 1), "thickness": 0.5 * _LINK_M}]}


class _Decimator:
    """True at most once per ``1 / rate`` s of the given (graph) time; a time that goes back
    (a new graph, sim time reset) starts it again."""

    def __init__(self, rate: float):
        self.period, self.last = 1.0 / rate, None

    def due(self, t: float) -> bool:
        if self.last is not None and self.last <= t < self.last + self.period - 1e-9:
            return False
        self.last = t
        return True


class ViewModel:
    """What the view shows, from the graph's messages (plain values in, payloads out).

    Each ``on_*`` returns the JSON payload (a dict) to log now on its plot channel, or None
    when decimated away; :meth:`scene` returns the scene at most every 1 / SCENE_HZ s of wall
    time when the state changed since the last one.
    """

    def __init__(self, robot, clock=time.monotonic):
        from pkm_msgs_py.planar import PlanarDescription
        self.robot, self.clock = robot, clock
        self.planar = isinstance(robot, PlanarDescription)
        self.joint_names = list(robot.joint_names) if self.planar else ["theta1", "phi1", "theta2", "phi2"]
        self.joints: np.ndarray | None = None
        self.velocities: np.ndarray | None = None
        self._latest = self._ref_latest = None
        self.goal: tuple[float, ...] | None = None
        self.path: deque = deque(maxlen=PATH_POINTS)
        self._dec = {k: _Decimator(PLOT_HZ) for k in ("joints", "reference", "effort", "energy")}
        self._scene_t, self._full_t, self._dirty, self._goal_changed = None, None, False, False
        self._energy = self._measure = None
        self.counts = {"joint_states": 0, "scene": 0}

    # ---------------------------------------------------------------- inputs
    def on_joint_state(self, t: float, names: Sequence[str], position, velocity=(), effort=()):
        """joint_states at graph time ``t`` (s): the newest state for the scene; the joints payload
        ``{"t", "position": {name: v}, "velocity": {...}, "effort": {...}}`` when due. Only a
        sample that is due (or drawn) is converted: at 1 kHz most are only kept as they come."""
        self.counts["joint_states"] += 1
        self._latest, self._dirty = (names, position, velocity), True
        if not self._dec["joints"].due(t):
            return None
        self._take_state()
        return {"t": t, "position": {n: float(v) for n, v in zip(names, position)},
                "velocity": {n: float(v) for n, v in zip(names, velocity)},
                "effort": {n: float(v) for n, v in zip(names, effort)}}

    def _take_state(self) -> None:
        """The newest joint_states sample as ``joints`` / ``velocities`` (one with a non-finite
        value is skipped); ValueError for names that are not the robot's."""
        if self._latest is None:
            return
        names, position, velocity = self._latest
        self._latest = None
        pos = dict(zip(names, position))
        try:
            q = np.array([pos[n] for n in self.joint_names], float)
        except KeyError as exc:
            raise ValueError(f"joint_states names {list(names)}: no joint {exc.args[0]!r} of the robot "
                             f"({', '.join(self.joint_names)})") from None
        if not np.all(np.isfinite(q)):
            return
        vel = dict(zip(names, velocity))
        self.joints = q
        self.velocities = np.array([vel.get(n, 0.0) for n in self.joint_names], float)

    def on_reference(self, t: float, names: Sequence[str], position, velocity=()):
        self._ref_latest = position
        if not self._dec["reference"].due(t):
            return None
        return {"t": t, "r": {n: float(v) for n, v in zip(names, position)},
                "r_dot": {n: float(v) for n, v in zip(names, velocity)}}

    def on_effort(self, t: float, names: Sequence[str], effort):
        if not self._dec["effort"].due(t):
            return None
        return {"t": t, "tau": {n: float(v) for n, v in zip(names, effort)}}

    def energy(self, t: float):
        """The energy payload ``{"t", "energy_J", "kinetic_J"}`` when due (a state and a
        reference seen), else None: 1/2 qd^T M(q) qd + 1/2 sum Kp (r - theta_actuated)^2; a
        planar robot's q, qd from its joint values and rates (w = T q + w0, least squares) and
        pkm_plant's mass matrix, as the shaper's planar prediction computes it."""
        if self._ref_latest is None or not self._dec["energy"].due(t):
            return None
        self._take_state()
        if self.joints is None:
            return None
        r = np.asarray(self._ref_latest, float)
        if self.planar:
            if self._measure is None:
                self._measure = PlanarMeasure(self.robot)
            pm = self._measure
            q = pm.pinv @ (self.joints - pm.model.w0)
            qd = pm.pinv @ self.velocities
            kinetic = 0.5 * float(qd @ pm.model.mass_matrix(q) @ qd)
            e = r[:len(pm.model.kp)] - self.joints[pm.model.act]
            kp = pm.model.kp
        else:
            if self._energy is None:
                from pkm_plant.dynamics import kinetic_energy
                self._energy = (kinetic_energy, self.robot.params_array(), np.asarray(self.robot.kp, float))
            kin, p, kp = self._energy
            kinetic = float(kin(self.joints, self.velocities, p))
            e = r[:2] - self.joints[[0, 2]]
        return {"t": t, "energy_J": kinetic + 0.5 * float((kp * e * e).sum()), "kinetic_J": kinetic}

    def on_goal_status(self, values: Mapping[str, Any]) -> dict:
        """A goal answer: the Log payload ``{"level": info|warning|error, "message"}``; an
        accepted goal becomes the scene's goal and starts a new path."""
        state = str(values.get("state", "?"))
        gid = values.get("goal_id", values.get("id"))
        x, y = values.get("x"), values.get("y")
        if state == "accepted" and x is not None and y is not None:
            self.goal, self._dirty, self._goal_changed = (float(x), float(y)), True, True
            self.path.clear()
        where = f" ({float(x):.4g}, {float(y):.4g})" if x is not None and y is not None else ""
        reason = values.get("reason")
        level = {"rejected": "warning", "failed": "error", "superseded": "warning",
                 "cancelled": "warning"}.get(state, "info")
        return {"level": level, "message": f"goal {gid}{where} {state}" + (f": {reason}" if reason else "")}

    def on_shaper_status(self, values: Mapping[str, Any]) -> dict:
        """The shaper's status (its ``goal_modes``, else ``poles``: the last move's modes,
        ``[label, f_hz, zeta, ...]`` each): ``{"modes": [{"label", "f_hz", "zeta"}], "f_hz":
        {label: v}, "zeta": {...}, "moving", "design": {...}}`` (a Plot panel plots ``.f_hz.low``)."""
        modes = []
        # goal_modes: [{label, f_hz, zeta}] where the reference rests; else the last move's poles,
        # [label, f_hz, zeta, ...] each (a swept design adds its f range)
        for i, m in enumerate(values.get("goal_modes") or values.get("poles") or []):
            if isinstance(m, Mapping):
                m = [m.get("label", i), m.get("f_hz"), m.get("zeta")]
            if (isinstance(m, (list, tuple)) and len(m) >= 3 and isinstance(m[1], (int, float))
                    and isinstance(m[2], (int, float))):
                modes.append({"label": str(m[0]), "f_hz": float(m[1]), "zeta": float(m[2])})
        out = {"modes": modes, "f_hz": {m["label"]: m["f_hz"] for m in modes},
               "zeta": {m["label"]: m["zeta"] for m in modes}, "moving": bool(values.get("moving", False))}
        design = values.get("last_design")
        if isinstance(design, Mapping):
            keys = ("status", "pre_pct", "residual_energy_J", "design_ms")
            out["design"] = {k: design.get(k) for k in keys}
        return out

    # ---------------------------------------------------------------- the scene
    def scene(self) -> dict | None:
        """The scene when one is due (wall clock, <= SCENE_HZ) and the state changed; else None."""
        if not self._dirty:
            return None
        now, period = self.clock(), 1.0 / SCENE_HZ
        # a schedule, not a minimum gap: a 30 Hz timer's tick that comes a little early still
        # counts, and on average no more than SCENE_HZ scenes a second go out
        if self._scene_t is not None and now < self._scene_t - 0.2 * period:
            return None
        self._scene_t = period + (now if self._scene_t is None else max(self._scene_t, now - 0.2 * period))
        self._dirty = False
        self._take_state()
        if self.joints is None:
            return None
        if self.planar and self._measure is None:
            self._measure = PlanarMeasure(self.robot)
        out = scene_entities(self.robot, self.joints, self.goal, (), self._measure)
        p = np.asarray(out["platform"])
        grew = not self.path or np.hypot(*(p - self.path[-1])) >= PATH_STEP_M
        if grew:
            self.path.append(p)
        # the path and the goal only when they change, and all of it every FULL_EVERY_S (for a
        # client that subscribes later): an entity left out of a SceneUpdate stays as it was
        full = self._full_t is None or now - self._full_t >= FULL_EVERY_S
        if full:
            self._full_t = now
        keep = {"links", "joints", "platform"} | ({"path"} if grew or full else set()) | (
            {"goal"} if full or self._goal_changed else set())
        self._goal_changed = False
        out["entities"] = [_path_entity(np.array(self.path)) if e["id"] == "path" else e
                           for e in out["entities"] if e["id"] in keep]
        self.counts["scene"] += 1
        return out


# ------------------------------------------------------------------- Foxglove messages
def _colour(m, rgba):
    return m.Color(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


def _p3(m, p):
    return m.Point3(x=float(p[0]), y=float(p[1]), z=0.0)


def _timestamp(m, t_ns: int):
    return m.Timestamp(sec=int(t_ns // 1_000_000_000), nsec=int(t_ns % 1_000_000_000))


def scene_update(scene: Mapping[str, Any], t_ns: int, frame: str = "world"):
    """A foxglove.SceneUpdate of :func:`scene_entities`' data: a line of one colour as a
    LINE_STRIP, one of several as a LINE_LIST (a colour per vertex); spheres as SpherePrimitive."""
    from foxglove import messages as m

    ts = _timestamp(m, t_ns)
    ents = []
    for e in scene["entities"]:
        lines = []
        for ln in e["lines"]:
            pts = np.asarray(ln["points"], float)
            if len(set(ln["colours"])) <= 1:            # one colour (the path): a strip, one colour
                colour = _colour(m, ln["colours"][0]) if ln["colours"] else None
                lines.append(m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, color=colour,
                                             thickness=float(ln["thickness"]),
                                             points=[_p3(m, p) for p in pts]))
                continue
            seg_pts, cols = [], []
            for k in range(len(pts) - 1):
                seg_pts += [_p3(m, pts[k]), _p3(m, pts[k + 1])]
                c = _colour(m, ln["colours"][k])
                cols += [c, c]
            lines.append(m.LinePrimitive(type=m.LinePrimitiveLineType.LineList,
                                         thickness=float(ln["thickness"]), points=seg_pts, colors=cols,
                                         color=cols[0]))
        spheres = [m.SpherePrimitive(
            pose=m.Pose(position=m.Vector3(x=float(s["p"][0]), y=float(s["p"][1]), z=0.0),
                        orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
            size=m.Vector3(x=s["d"], y=s["d"], z=s["d"]), color=_colour(m, s["rgba"])) for s in e["spheres"]]
        ents.append(m.SceneEntity(timestamp=ts, frame_id=frame, id=e["id"], lines=lines, spheres=spheres))
    return m.SceneUpdate(entities=ents)


def log_message(entry: Mapping[str, str], t_ns: int, name: str):
    """A foxglove.Log of :meth:`ViewModel.on_goal_status`' payload."""
    from foxglove import messages as m
    levels = {"info": m.LogLevel.Info, "warning": m.LogLevel.Warning, "error": m.LogLevel.Error}
    level = levels[entry["level"]]
    return m.Log(timestamp=_timestamp(m, t_ns), level=level, message=entry["message"], name=name)


# ------------------------------------------------------------------- reading a scene back
def _varint(buf: bytes, i: int) -> tuple[int, int]:
    v = shift = 0
    while True:
        b = buf[i]
        i += 1
        v |= (b & 0x7F) << shift
        if not b & 0x80:
            return v, i
        shift += 7


def decode_protobuf(buf: bytes) -> dict[int, list]:
    """Protobuf wire format to ``{field number: [values]}`` (varints as int, fixed64 as float,
    length-delimited as bytes); enough to read a SceneUpdate back without its .proto."""
    out: dict[int, list] = {}
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            v, i = _varint(buf, i)
        elif wire == 1:
            v, i = struct.unpack_from("<d", buf, i)[0], i + 8
        elif wire == 2:
            n, i = _varint(buf, i)
            v, i = bytes(buf[i:i + n]), i + n
        elif wire == 5:
            v, i = struct.unpack_from("<f", buf, i)[0], i + 4
        else:
            raise ValueError(f"protobuf wire type {wire} at byte {i}: not a message")
        out.setdefault(field, []).append(v)
    return out


# foxglove.SceneUpdate.entities = 2; SceneEntity.id = 3, .spheres = 9, .lines = 11;
# LinePrimitive.points = 5; Point3 x, y = 1, 2; SpherePrimitive.pose = 1; Pose.position = 1.
def scene_lines(payload: bytes) -> dict[str, list[np.ndarray]]:
    """Entity id -> the (n, 2) vertices of each of its lines, from an encoded SceneUpdate."""
    out: dict[str, list[np.ndarray]] = {}
    for ent in decode_protobuf(payload).get(2, []):
        e = decode_protobuf(ent)
        eid = e.get(3, [b""])[0].decode()
        lines = []
        for ln in e.get(11, []):
            pts = [decode_protobuf(p) for p in decode_protobuf(ln).get(5, [])]
            lines.append(np.array([[p.get(1, [0.0])[0], p.get(2, [0.0])[0]] for p in pts]).reshape(-1, 2))
        out[eid] = lines
    return out


def scene_spheres(payload: bytes) -> dict[str, list[tuple[float, float, float, tuple]]]:
    """Entity id -> (x, y, diameter, rgba) of each sphere, from an encoded SceneUpdate
    (SpherePrimitive.pose = 1, .size = 2, .color = 3; Color r, g, b, a = 1..4)."""
    out: dict[str, list] = {}
    for ent in decode_protobuf(payload).get(2, []):
        e = decode_protobuf(ent)
        eid = e.get(3, [b""])[0].decode()
        for sp in e.get(9, []):
            f = decode_protobuf(sp)
            pos = decode_protobuf(decode_protobuf(f[1][0]).get(1, [b""])[0]) if 1 in f else {}
            size = decode_protobuf(f[2][0]) if 2 in f else {}
            col = decode_protobuf(f[3][0]) if 3 in f else {}
            out.setdefault(eid, []).append((pos.get(1, [0.0])[0], pos.get(2, [0.0])[0], size.get(1, [0.0])[0],
                                            tuple(col.get(k, [0.0])[0] for k in (1, 2, 3, 4))))
    return out


def draw_scene(payload: bytes, ax) -> None:
    """Draw an encoded SceneUpdate on a matplotlib Axes, from its bytes alone (the lines by
    their vertices, the spheres as discs): what a Foxglove 3D panel shows, seen from above."""
    from matplotlib.patches import Circle

    def rgba(buf):
        c = decode_protobuf(buf)
        return tuple(c.get(k, [0.0])[0] for k in (1, 2, 3, 4))
    for ent in decode_protobuf(payload).get(2, []):
        for ln in decode_protobuf(ent).get(11, []):   # LinePrimitive: type 1, points 5, color 6, colors 7
            f = decode_protobuf(ln)
            pts = np.array([[d.get(1, [0.0])[0], d.get(2, [0.0])[0]]
                            for d in map(decode_protobuf, f.get(5, []))])
            cols = [rgba(c) for c in f.get(7, [])]
            width = 1.5 if len(pts) > 8 else 4
            if f.get(1, [0])[0] == 2 and len(pts) >= 2:       # LINE_LIST: one segment per two vertices
                for k in range(0, len(pts) - 1, 2):
                    ax.plot(pts[k:k + 2, 0], pts[k:k + 2, 1], "-", lw=width, zorder=1,
                            color=cols[k][:3] if cols else rgba(f[6][0])[:3])
            elif len(pts) >= 2:
                ax.plot(pts[:, 0], pts[:, 1], "-", lw=width, zorder=1,
                        color=rgba(f[6][0])[:3] if 6 in f else "k")
    for eid, spheres in scene_spheres(payload).items():
        for x, y, d, rgba in spheres:
            ax.add_patch(Circle((x, y), d / 2, color=rgba[:3], alpha=rgba[3], zorder=2))
    ax.set_aspect("equal")


def picture(path) -> None:
    """docs/img/foxglove_scene.png: the scene channel's bytes drawn by :func:`draw_scene` — the
    five-bar on its way from (0.6, 1.15) to the goal (0.7, 1.15) with its path (states from the
    inverse kinematics, through a :class:`ViewModel`), and the 3-RRR at home with its platform."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pkm_msgs_py.robot import load_preset
    from pkm_plant.kinematics import inverse_kinematics
    from pkm_plant.planar_model import PlanarModel

    clock = [0.0]
    paper = load_preset("paper")
    vm = ViewModel(paper, clock=lambda: clock[0])
    vm.on_goal_status({"state": "accepted", "goal_id": 1, "x": 0.7, "y": 1.15})
    names = ["theta1", "phi1", "theta2", "phi2"]
    for k in range(61):                                  # E along a bowed line, 70 % of the way
        s = 0.7 * k / 60
        clock[0] = k / SCENE_HZ + (FULL_EVERY_S if k == 60 else 0.0)     # the last one is full
        vm.on_joint_state(k / SCENE_HZ, names,
                          inverse_kinematics(paper, (0.6 + 0.1 * s, 1.15 + 0.03 * math.sin(math.pi * s))))
        scene = vm.scene()
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.2))
    draw_scene(scene_update(scene, 0).encode(), axes[0])
    axes[0].set_title("five-bar on its way to the goal (path so far, goal)", fontsize=10)
    desc = load_preset("3rrr")
    model = PlanarModel(desc)
    vm3 = ViewModel(desc)
    vm3.on_joint_state(0.0, desc.joint_names, model.joint_values(model.rest_state(desc.home)[:model.n]))
    draw_scene(scene_update(vm3.scene(), 0).encode(), axes[1])
    axes[1].set_title("3-RRR at home (platform outline)", fontsize=10)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    fig.suptitle("pkm view's scene channel, drawn from its SceneUpdate bytes (foxglove_view.draw_scene)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ------------------------------------------------------------------- the node and the server
def _t(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


class ViewNode:
    """The rclpy node (made in ``context``) that feeds a :class:`ViewModel` and logs to the channels.

    Streams are read best-effort with a short history: the view never holds back a writer, and
    what it misses under load is only a frame or a plot sample."""

    def __init__(self, context, namespace: str, robot, channels: Mapping[str, Any]):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        from pkm_msgs_py import convert as cv
        from pkm_msgs_py import topics as tp

        self.cv, self.model, self.ch = cv, ViewModel(robot), channels
        self.namespace = namespace
        self.node = rclpy.create_node("pkm_view", namespace=namespace, context=context)
        lossy = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                           reliability=ReliabilityPolicy.BEST_EFFORT)
        sub = self.node.create_subscription
        sub(JointState, tp.JOINT_STATES, self._joints, lossy)
        sub(JointState, tp.REFERENCE, self._reference, lossy)
        sub(JointState, tp.EFFORT_COMMAND, self._effort, lossy)
        sub(DiagnosticStatus, tp.GOAL_STATUS, self._goal, tp.GOAL_STATUS_QOS)
        sub(DiagnosticStatus, tp.SHAPER_STATUS, self._shaper, tp.LATCHED_QOS)
        self.node.create_timer(1.0 / SCENE_HZ, self._scene)
        self.errors: list[str] = []

    def _log(self, key: str, payload, t_ns: int | None = None) -> None:
        if payload is not None:
            self.ch[key].log(payload, log_time=t_ns if t_ns is not None else time.time_ns())

    def _joints(self, msg) -> None:
        t = _t(msg.header.stamp)
        try:
            payload = self.model.on_joint_state(t, msg.name, msg.position, msg.velocity, msg.effort)
            if payload is not None:
                self._log("joints", payload)
                self._log("energy", self.model.energy(t))
        except ValueError as exc:
            self._error(exc)

    def _error(self, exc: Exception) -> None:
        """A message the view cannot draw (joint names not the robot's): logged once, counted."""
        if not self.errors:
            self.node.get_logger().error(f"{exc} (is the view's robot the graph's? --params/--preset)")
        self.errors.append(str(exc))

    def _reference(self, msg) -> None:
        t = _t(msg.header.stamp)
        self._log("reference", self.model.on_reference(t, msg.name, msg.position, msg.velocity))

    def _effort(self, msg) -> None:
        self._log("effort", self.model.on_effort(_t(msg.header.stamp), msg.name, msg.effort))

    def _goal(self, msg) -> None:
        entry = self.model.on_goal_status(self.cv.status_values(msg))
        now = time.time_ns()
        self.ch["goals"].log(log_message(entry, now, f"{self.namespace.rstrip('/')}/goal"), log_time=now)

    def _shaper(self, msg) -> None:
        self._log("modes", self.model.on_shaper_status(self.cv.status_values(msg)))

    def _scene(self) -> None:
        try:
            scene = self.model.scene()
        except ValueError as exc:
            self._error(exc)
            return
        if scene is not None:
            now = time.time_ns()
            self.ch["scene"].log(scene_update(scene, now), log_time=now)


def open_channels(namespace: str, context=None) -> dict[str, Any]:
    """The SDK channels of :data:`CHANNELS` (JSON for the plots; SceneUpdate, Log)."""
    import foxglove
    from foxglove.channels import LogChannel, SceneUpdateChannel
    topics = channel_topics(namespace)
    out: dict[str, Any] = {"scene": SceneUpdateChannel(topics["scene"], context=context),
                           "goals": LogChannel(topics["goals"], context=context)}
    for key in ("joints", "reference", "effort", "energy", "modes"):
        out[key] = foxglove.Channel(topics[key], message_encoding="json", context=context)
    return out


#: How long the view waits for the plant's parameter services once another node's are there.
PREFER_S = 1.0


def robot_from_graph(context, namespace: str, timeout_s: float, node_names=("plant", "shaper")):
    """The robot description the running graph's plant (else shaper) declares (its ``robot.*``,
    ``control.*`` and ``limits.*`` parameters), read through its parameter services within
    ``timeout_s`` s: (robot, the node's name), or None if no node answers."""
    import rclpy
    from rcl_interfaces.srv import GetParameters, ListParameters
    from rclpy.parameter import parameter_value_to_python

    from pkm_msgs_py.robot import from_flat
    from pkm_msgs_py.topics import make_executor

    node = rclpy.create_node("pkm_view_params", namespace=namespace, context=context)
    ex = make_executor("single", context=context)
    ex.add_node(node)
    deadline = time.monotonic() + timeout_s
    clients = {}
    for name in node_names:
        base = f"{namespace.rstrip('/')}/{name}"
        clients[base] = (node.create_client(ListParameters, f"{base}/list_parameters"),
                         node.create_client(GetParameters, f"{base}/get_parameters"))
    tried: set[str] = set()

    def read(base, lister, getter):
        req = ListParameters.Request(prefixes=["robot", "control", "limits"], depth=0)
        listed = _call(ex, lister, req, deadline)
        if listed is None:
            return None
        names = list(listed.result.names)
        got = _call(ex, getter, GetParameters.Request(names=names), deadline)
        if got is None:
            return None
        values = list(got.values)
        if len(values) != len(names):
            # rclpy answers nothing at all when one name has no value (a planar robot's optional
            # friction, tau_max, travel): ask one by one, leave those out
            values = []
            for n in names:
                one = _call(ex, getter, GetParameters.Request(names=[n]), deadline)
                if one is None:
                    return None
                values.append(one.values[0] if one.values else None)
        flat = {n: parameter_value_to_python(v) for n, v in zip(names, values) if v is not None}
        if not any(k.startswith("robot.") for k in flat):
            return None
        flat = {k: (list(v) if isinstance(v, (list, tuple, np.ndarray)) else v) for k, v in flat.items()}
        return from_flat(flat, name=f"{base} parameters")
    first_ready = None
    try:
        while time.monotonic() < deadline and len(tried) < len(clients):
            # the plant's (the robot the joint states are of) first: another node's only once the
            # plant's services have not shown up PREFER_S after it (discovery comes in any order)
            ready = [b for b, (lst, get) in clients.items()
                     if b not in tried and lst.service_is_ready() and get.service_is_ready()]
            first_ready = first_ready if first_ready is not None or not ready else time.monotonic()
            pick = next((b for b in clients if b not in tried), None)
            if pick not in ready:
                pick = ready[0] if ready and time.monotonic() - first_ready > PREFER_S else None
            if pick is None:
                ex.spin_once(timeout_sec=0.05)
                continue
            tried.add(pick)
            robot = read(pick, *clients[pick])
            if robot is not None:
                return robot, pick
        return None
    finally:
        node.destroy_node()


def _call(ex, client, request, deadline):
    fut = client.call_async(request)
    while not fut.done():
        if time.monotonic() > deadline:
            return None
        ex.spin_once(timeout_sec=0.05)
    return fut.result()


def serve(namespace: str, robot, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
          robot_timeout_s: float = 5.0, out=print, source: str = "the command line") -> int:
    """Attach to the graph in ``namespace`` and serve it on ws://host:port until SIGINT/SIGTERM.
    ``robot`` None: read it from the running graph (else the paper preset); ``source`` says where a
    given one comes from. Exit status 0."""
    import foxglove

    from bringup_scripts.graph.process_session import ProcessSession
    from pkm_msgs_py import topics as tp
    from pkm_msgs_py.robot import load_preset

    session = ProcessSession()
    view = None
    server = None
    try:
        context = session.ros_context()
        if robot is None:
            found = robot_from_graph(context, namespace, robot_timeout_s)
            if found is None:
                robot, source = load_preset("paper"), (f"the paper preset (no plant or shaper answered "
                                                       f"within {robot_timeout_s:g} s)")
            else:
                robot, source = found[0], f"{found[1]}'s parameters"
        if session.requests:
            return 0
        try:
            server = foxglove.start_server(name=f"pkm view {namespace}", host=host, port=port,
                                           message_backlog_size=BACKLOG)
        except RuntimeError as exc:        # FoxgloveError: the address is taken, not this machine's
            why = str(exc).replace("FoxgloveError: ", "")
            raise OSError(f"cannot serve on {host}:{port}: {why}") from None
        channels = open_channels(namespace)
        view = ViewNode(context, namespace, robot, channels)
        ex = tp.make_executor("events", context=context)
        ex.add_node(view.node)
        out(f"pkm view: {namespace} on ws://{host}:{server.port} (robot from {source}); "
            f"channels {', '.join(channel_topics(namespace).values())}", flush=True)
        while not session.requests and context.ok():
            ex.spin_once(timeout_sec=0.1)
        counts = view.model.counts
        out(f"pkm view: stopped ({session.stopped_by or 'context shut down'}); "
            f"{counts['joint_states']} joint states, {counts['scene']} scenes", flush=True)
        return 0
    finally:
        if server is not None:
            server.stop()
        session.shut_down(view.node if view is not None else None)
        session.restore()

