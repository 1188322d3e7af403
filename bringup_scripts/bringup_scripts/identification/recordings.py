"""Joint series from recordings: the JointState CDR decoded straight from the MCAP (numpy only),
the recording's metadata read for the namespace and the control period."""

from __future__ import annotations

import struct

import numpy as np

from bringup_scripts.identification.regressor import IdentificationError, JointSeries


# ----------------------------------------------------------------------------- recordings

def _effort_timing(custom: dict) -> str:
    """How a recording's efforts relate to its states: ``sampled`` for an offline run of the
    continuous PD (no control rate), ``held`` (zero-order hold of the graph) otherwise."""
    sc = custom.get("scenario") if custom.get("source") == "offline" else None
    return "sampled" if isinstance(sc, dict) and sc.get("control_rate") is None else "held"


def _contiguous(t: np.ndarray) -> list[slice]:
    """The runs of ``t`` without a gap wider than 1.5 median steps (a recording's moves apart)."""
    dt = float(np.median(np.diff(t)))
    cuts = np.flatnonzero(np.diff(t) > 1.5 * dt) + 1
    return [slice(int(a), int(b)) for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(t)])]

def _cdr_layout(buf: bytes):
    """Offsets of a sensor_msgs/JointState in CDR (little-endian, XCDR1 as rosbag2 stores it):
    ([(offset, count) of position, velocity, effort], names)."""
    if len(buf) < 8 or buf[1] != 1:
        raise IdentificationError("joint_states: not little-endian CDR")
    o = 4

    def align(o, n):
        return o + (-(o - 4)) % n

    def u32(o):
        return struct.unpack_from("<I", buf, o)[0]

    o = 12
    o += 4 + u32(12)                                       # frame_id
    o = align(o, 4)
    n_names = u32(o)
    o += 4
    names = []
    for _ in range(n_names):
        o = align(o, 4)
        ln = u32(o)
        names.append(bytes(buf[o + 4:o + 4 + ln - 1]).decode("utf-8", "replace"))
        o += 4 + ln
    arrays = []
    for _ in range(3):
        o = align(o, 4)
        cnt = u32(o)
        o += 4
        if cnt:
            o = align(o, 8)
        arrays.append((o, cnt))
        o += 8 * cnt
    if o > len(buf):
        raise IdentificationError("joint_states: a message is shorter than its own layout")
    return arrays, names


def _joint_state_arrays(raws: list[bytes], joints: int = 4, names_out: list | None = None):
    """(stamp ns (n,), position (n, J), velocity (n, J), effort (n, J)) of raw JointState
    messages of ``joints`` = J joints, decoded with numpy: messages of one length share one
    layout (checked: same names). ``names_out`` (a list) receives the first layout's names."""
    by_len: dict[int, list[int]] = {}
    for i, b in enumerate(raws):
        by_len.setdefault(len(b), []).append(i)
    n = len(raws)
    ns = np.zeros(n, np.int64)
    cols = {k: np.full((n, joints), np.nan) for k in ("position", "velocity", "effort")}
    ok = np.zeros(n, bool)
    for length, idx in by_len.items():
        block = np.frombuffer(b"".join(raws[i] for i in idx), np.uint8).reshape(len(idx), length)
        try:
            arrays, names = _cdr_layout(raws[idx[0]])
        except struct.error:
            raise IdentificationError(f"joint_states: a message of {length} bytes is not a JointState "
                                      "(cut CDR)") from None
        if names_out is not None and not names_out:
            names_out.extend(names)
        head = arrays[0][0] - 8 if arrays[0][1] else length
        same = (block[:, 12:head] == block[0, 12:head]).all(axis=1)       # frame_id, names: the same bytes
        sec = block[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
        nsec = block[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
        ns[idx] = sec * 1_000_000_000 + nsec
        for key, (off, cnt) in zip(("position", "velocity", "effort"), arrays):
            if cnt == joints:
                cols[key][idx] = block[:, off:off + 8 * joints].copy().view("<f8")
        ok[idx] = same & (arrays[0][1] == joints)
    return ns[ok], cols["position"][ok], cols["velocity"][ok], cols["effort"][ok]


def _read_recording(path, namespace: str | None, joints: int = 4, names_out: list | None = None):
    """(namespace, custom, joint_states arrays, moves) of a recording, in one pass over it.

    The integrity check every report makes (recording.integrity.check: each chunk's CRC, the
    refusal of a damaged or cut recording with report.open_bag's message) keeps the intact
    messages; joint_states are decoded from their CDR with numpy, the few goal/status
    messages with mcap-ros2 (no ROS needed)."""
    from mcap_ros2.decoder import DecoderFactory

    from bringup_scripts.recording.metadata import custom_of
    from bringup_scripts.reports.recording import ReportError
    from bringup_scripts.recording.integrity import check, damage_line
    from bringup_scripts.recording.msgdefs import BagError
    from pkm_msgs_py.convert import stamp_ns, status_values

    result = check(path, keep_messages=True)
    if result.damaged:
        raise BagError(damage_line(result, path))
    if result.truncated:
        raise BagError(f"{path}: the recording is truncated; `pkm salvage {path}` salvages the complete part "
                       "into a new recording")
    custom = custom_of(result.metadata)
    by_topic: dict[str, list] = {}
    types: dict[str, str] = {}
    decode: dict[str, object] = {}
    factory = DecoderFactory()
    for fc in result.files:
        for m in fc.messages:
            ch = fc.channel(m.channel_id)
            if ch is None:
                continue
            if ch.topic not in types:
                sch = fc.schema(ch.schema_id)
                types[ch.topic] = sch.name if sch is not None else ""
                decode[ch.topic] = factory.decoder_for(ch.message_encoding, sch) if sch is not None else None
            by_topic.setdefault(ch.topic, []).append(m)

    def decoded(topic):
        fn = decode.get(topic)
        return [fn(bytes(m.data)) for m in by_topic.get(topic, [])] if fn is not None else []
    if namespace is not None:
        ns = namespace.rstrip("/")
    elif isinstance(custom.get("namespace"), str):
        ns = custom["namespace"].rstrip("/")
    else:
        js_type = "sensor_msgs/msg/JointState"
        found = [t for t, ty in types.items() if t.endswith("/joint_states") and ty == js_type]
        if not found:
            raise ReportError(f"{path}: no joint_states topic ({js_type}) among {sorted(types)}")
        ns = found[0][: -len("/joint_states")]
    js_topic = f"{ns}/joint_states"
    if js_topic not in by_topic:
        raise ReportError(f"{path}: no {js_topic} in the recording (topics: {sorted(types)})")
    if types[js_topic] != "sensor_msgs/msg/JointState":
        raise ReportError(f"{path}: {js_topic} is a {types[js_topic] or 'schema-less'} topic, "
                          "not sensor_msgs/msg/JointState")
    raws = [bytes(m.data) for m in by_topic[js_topic]]
    stamps, pos, vel, eff = _joint_state_arrays(raws, joints, names_out)
    order = np.argsort(stamps, kind="stable")
    stamps, pos, vel, eff = stamps[order], pos[order], vel[order], eff[order]
    keep = np.r_[np.diff(stamps) != 0, True] if len(stamps) else np.zeros(0, bool)
    moves = []
    from bringup_scripts.recording.goals import answer_of

    for msg in decoded(f"{ns}/goal/status"):
        v = status_values(msg)
        a = answer_of(v)
        if a is not None and a.state == "started" and "t_start" in v and a.point is not None:
            moves.append({"t0": float(v["t_start"]), "goal": a.point})
    if not moves:
        for g in decoded(f"{ns}/goal"):
            moves.append({"t0": stamp_ns(g.header.stamp) / 1e9, "goal": (g.point.x, g.point.y)})
    moves.sort(key=lambda mv: mv["t0"])
    return ns, custom, stamps[keep], pos[keep], vel[keep], eff[keep], moves


def series_from_recording(path, namespace: str | None = None) -> list[JointSeries]:
    """The joint-state series of a recording (split at gaps), with its moves and torque timing.

    joint_states must carry the four positions and the actuators' efforts ([tau1, 0, tau2, 0],
    as the plant publishes them); the moves come from goal/status ``started`` (else from the
    goal messages). The torque is ``sampled`` in an offline recording with continuous PD,
    ``held`` otherwise (the graph's plant publishes the torque it held over the period ending
    at the state's stamp).
    """
    ns, custom, stamps, pos, vel, eff, mv = _read_recording(path, namespace)
    if len(stamps) and np.isnan(eff).all():
        raise IdentificationError(f"{path}: {ns}/joint_states has no effort for the four joints "
                                  "(identification needs the applied torques)")
    good = np.isfinite(pos).all(axis=1) & np.isfinite(eff).all(axis=1)
    t, pos, eff = stamps[good] / 1e9, pos[good], eff[good]
    vel = vel[good]
    if len(t) < 2:
        raise IdentificationError(f"{path}: too short: {len(t)} joint_states message(s) with positions "
                                  "and efforts")
    timing = _effort_timing(custom)
    out = []
    for seg in _contiguous(t):
        ts = t[seg]
        inside = [m for m in mv if ts[0] - 1e-9 <= m["t0"] <= ts[-1]]
        v = vel[seg]
        out.append(JointSeries(t=ts.copy(), q=pos[seg].copy(), effort=eff[seg][:, [0, 2]].copy(),
                               qd=v.copy() if np.isfinite(v).all() else None, effort_timing=timing,
                               move_starts=tuple(float(m["t0"]) for m in inside),
                               goals=tuple(tuple(m["goal"]) for m in inside), source=str(path)))
    return out


# ----------------------------------------------------------------------------- planar recordings
def recording_custom(path) -> dict:
    """A recording's decoded ``pkm.`` custom_data entries (recording.metadata.custom_of)."""
    from bringup_scripts.recording.integrity import check
    from bringup_scripts.recording.metadata import custom_of

    return dict(custom_of(check(path, keep_messages=False).metadata))


def planar_robot_of(custom: dict, key: str = "robot"):
    """The planar description in custom_data ``key`` (``robot``: the plant's, ``model``: the
    shaper's when the plant ran another one): ``{"preset", "kind": "planar", "params": flat}``,
    read with pkm_msgs_py.planar.planar_from_flat; None if there is none or it is the five-bar's."""
    from pkm_msgs_py.planar import planar_from_flat

    doc = custom.get(key)
    if not isinstance(doc, dict) or not isinstance(doc.get("params"), dict):
        return None
    if doc["params"].get("robot.kind") != "planar":
        return None
    return planar_from_flat(dict(doc["params"]), name=str(doc.get("preset", "recording")))


def planar_series_from_recording(path, desc, namespace: str | None = None):
    """The joint series (planar_identify.PlanarSeries, split at gaps) of a planar robot's
    recording: joint_states with every joint of ``desc`` by name (chain by chain), the actuated
    joints' efforts; the moves and the effort timing as :func:`series_from_recording`'s.
    IdentificationError if the recording's joints are not ``desc``'s."""
    from bringup_scripts.identification.planar_identify import PlanarSeries

    names: list[str] = []
    nj = desc.n_joints
    ns, custom, stamps, pos, vel, eff, mv = _read_recording(path, namespace, nj, names)
    if names and list(names) != list(desc.joint_names):
        raise IdentificationError(f"{path}: {ns}/joint_states has the joints {names}, the {desc.name} robot "
                                  f"{desc.joint_names}: a recording of another robot")
    if not len(stamps):
        raise IdentificationError(f"{path}: no {ns}/joint_states message with {nj} joints ("
                                  f"{', '.join(desc.joint_names)})")
    act = [desc.joint_names.index(a) for a in desc.actuated_names]
    good = np.isfinite(pos).all(axis=1) & np.isfinite(eff[:, act]).all(axis=1)
    t, pos, eff = stamps[good] / 1e9, pos[good], eff[good][:, act]
    if len(t) < 2:
        raise IdentificationError(f"{path}: too short: {len(t)} joint_states message(s) with positions "
                                  "and efforts")
    timing = _effort_timing(custom)
    out = []
    for seg in _contiguous(t):
        ts = t[seg]
        inside = [m["t0"] for m in mv if ts[0] - 1e-9 <= m["t0"] <= ts[-1]]
        out.append(PlanarSeries(t=ts.copy(), joints=pos[seg].copy(), effort=eff[seg].copy(),
                                effort_timing=timing, move_starts=tuple(float(v) for v in inside),
                                source=str(path)))
    return out
