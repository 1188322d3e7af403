"""Offline runs written as recordings: what the graph would have published, in the same format.

:func:`record_run` turns a :class:`~bringup_scripts.simulation.move.MoveOutcome` (what
``pkm simulate`` computes) into a rosbag2/MCAP recording with the graph's topics and
message layouts (pkm_msgs_py.convert), so that ``pkm report``, ``pkm compare``,
``pkm replay``, Foxglove and ``ros2 bag`` treat an offline run like a live one. Log time =
header stamp = simulated time in integer ns (round(t 1e9)); the recording starts at 0.

Topics (under the namespace, default ``/pkm``), at every sample of the run (its trace rate):
``joint_states`` (q, q̇, effort [τ1, 0, τ2, 0] as the plant publishes it; with the plant's
joint sensors, pkm_plant.sensor, the readings at the control instants), ``end_effector``,
``reference``, ``effort_command``, ``constraint_forces`` and ``/clock``; ``goal`` (one
PointStamped at the scenario's goal time); ``goal/status`` (accepted, started with the plan,
done) and ``shaper/status`` (the shaper node's DiagnosticStatus key/values: at the start of
the move, at every impulse a scheduled design places, when the shaped command is done, and
every second), ``singularity`` (one status per crossing, at its time), ``energy``
(std_msgs/Float64: the residual energy of docs/design-notes.md (Metrics), J, at every sample; no node
publishes it live) and ``markers`` (pkm_msgs_py.markers, at ``markers_rate``).

``custom_data`` (metadata.yaml) marks the recording as offline and carries, each as JSON
under a ``pkm.`` key: ``source`` ("offline"), ``namespace``, ``scenario``, ``robot``
(preset name and the flat parameters), ``shaper`` (the design and its impulses),
``t_s`` (end of the shaped command), ``max_drift`` (the plant's internal constraint
drift), ``metrics`` (the offline metrics, as ``pkm simulate --json`` prints them) and, for
a shaped run, ``baseline``: the unshaped run's metrics and the few of its samples PRE,
PRV and the torque and settling ratios need (simulation.baseline.baseline_digest). The
unshaped run itself is not written.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from bringup_scripts.recording.bag import BagWriter
from bringup_scripts.recording.metadata import to_custom_data
from pkm_msgs_py.json_values import json_default
from bringup_scripts.recording.recorder_core import extra_topics

__all__ = ["record_run", "OFFLINE_TOPICS"]

#: Relative topic names an offline recording holds (besides the absolute /clock).
OFFLINE_TOPICS = (
    "joint_states",
    "end_effector",
    "reference",
    "effort_command",
    "constraint_forces",
    "goal",
    "goal/status",
    "shaper/status",
    "singularity",
    "markers",
    "energy",
)


def ns_of(t: float) -> int:
    return int(round(float(t) * 1e9))


def scenario_doc(sc) -> dict:
    return {
        "start": list(map(float, sc.start)),
        "goal": list(map(float, sc.goal)),
        "duration": sc.duration,
        "control_rate": sc.control_rate,
        "trace_rate": sc.trace_rate,
        "goal_time": sc.goal_time,
        "integrator": {"method": sc.integrator.method, "dt": sc.integrator.dt},
    }


def status_events(outcome, run, h: float, t_end: float) -> tuple[list, list]:
    """(shaper/status, goal/status) messages as (t, text, values) lists, as the shaper node sends them."""
    ref = outcome.reference
    cfg_doc = outcome.result["shaper"]
    family = cfg_doc.get("family", "none")
    base = {
        "family": family,
        "modes": cfg_doc.get("modes", "all"),
        "design": cfg_doc.get("design", "mean"),
        "profile": cfg_doc.get("profile", "step"),
        "options": {},
    }
    sc = run.scenario
    goal = [float(v) for v in sc.goal]
    t_goal = float(sc.goal_time)
    t_start = float(run.t[int(np.searchsorted(run.t, t_goal - 1e-12))])
    if ref is not None and ref.history:
        plan = ref.history[-1]
        t_start = float(plan["t0"])
        moves = plan["moves"]
        t_done = float(ref.last_impulse_time())
    else:
        plan = {
            "t0": t_start,
            "goal": goal,
            "q_goal": run.q_goal.tolist(),
            "design": base["design"],
            "family": "none",
            "modes": base["modes"],
            "profile": base["profile"],
            "moves": [{"t0": t_start, "times_s": [0.0], "amplitudes": [1.0], "poles": []}],
        }
        moves = plan["moves"]
        t_done = t_start
    last = moves[-1]
    scheduled = bool(last.get("scheduled"))
    poles_seq = last.get("poles") or []
    full_imp = {"t0": last["t0"], "times_s": last.get("times_s"), "amplitudes": last.get("amplitudes")}

    def step(t):
        return int(round(t / h))

    events: list[tuple[float, dict]] = []
    stats: dict[str, int] = {"accepted": 1, "started": 1}
    if scheduled:
        times = [last["t0"] + x for x in last["times_s"]]
        for i, ti in enumerate(times):
            final = i == len(times) - 1
            imp = full_imp if final else {"t0": last["t0"], "times_s": None, "amplitudes": None}
            events.append(
                (ti, dict(base, moving=not final, poles=poles_seq[min(i, len(poles_seq) - 1)], impulses=imp))
            )
    else:
        events.append((t_start, dict(base, moving=False, poles=(poles_seq or [[]])[-1], impulses=full_imp)))
    done_sample = run.t[min(int(np.searchsorted(run.t, t_done - 1e-12)), len(run.t) - 1)]
    final_values = dict(events[-1][1], moving=False, poles=(poles_seq or [[]])[-1], impulses=full_imp)
    events.append((float(done_sample), final_values))
    out = []
    for t, v in events:
        if t <= t_end + 1e-12:
            s = dict(stats, done=1) if t >= done_sample - 1e-12 else dict(stats)
            out.append((t, dict(v, step=step(t), goals=s)))
    # the node's 1 s diagnostics timer republishes the current status
    for k in range(1, int(math.floor(t_end + 1e-9)) + 1):
        current = [v for t, v in out if t <= k + 1e-12]
        if current:
            v = dict(current[-1], step=step(k))
            v["goals"] = dict(stats, done=1) if k >= done_sample - 1e-12 else dict(stats)
            out.append((float(k), v))
    out.sort(key=lambda tv: tv[0])
    shaper = [
        (t, f"shaper {v['family']}, modes {v['modes']}, design {v['design']}, profile {v['profile']}", v)
        for t, v in out
    ]

    start_plan = json.loads(json.dumps(plan, default=json_default))   # a copy, numpy as lists
    if scheduled:  # as the node sees it at the start: only the first design is known
        for mv in start_plan["moves"]:
            if mv.get("scheduled"):
                mv.pop("times_s", None)
                mv.pop("amplitudes", None)
                mv["poles"] = mv["poles"][:1]
    text = f"({goal[0]:.4g}, {goal[1]:.4g})"
    goal_stamp = ns_of(t_goal)
    # the goal protocol's keys (goal_id, x, y, frame_id, stamp), and the older ones (id, goal,
    # goal_stamp_ns) that earlier readers take; a planar robot's pose also its phi (rad)
    same = {"goal_id": 1, "x": goal[0], "y": goal[1], "frame_id": "world", "stamp": goal_stamp}
    if len(goal) == 3:
        same["phi"] = goal[2]
        text = f"({goal[0]:.4g}, {goal[1]:.4g}, {math.degrees(goal[2]):.4g} deg)"
    gstat = [
        (
            t_goal,
            f"goal 1 {text} accepted",
            {
                "state": "accepted",
                **same,
                "id": 1,
                "goal": goal,
                "goal_stamp_ns": goal_stamp,
                "q_goal": run.q_goal.tolist(),
            },
        ),
        (
            t_start,
            f"goal 1 {text} started",
            {
                "state": "started",
                **same,
                "id": 1,
                "goal": goal,
                "goal_stamp_ns": goal_stamp,
                "t_start": t_start,
                "step": step(t_start),
                "wait_s": 0.0,
                "plan": start_plan,
            },
        ),
    ]
    if done_sample <= t_end + 1e-12:
        gstat.append(
            (
                float(done_sample),
                f"goal 1 {text} done",
                {
                    "state": "done",
                    **same,
                    "id": 1,
                    "goal": goal,
                    "goal_stamp_ns": goal_stamp,
                    "t_done": float(done_sample),
                },
            )
        )
    return shaper, gstat


def record_run(
    outcome,
    directory,
    *,
    namespace: str = "/pkm",
    markers_rate: float | None = 25.0,
    compression: str | None = None,
) -> Path:
    """Write the main run of ``outcome`` (the shaped one, else the unshaped) as a recording.

    Parameters
    ----------
    outcome : MoveOutcome
        Result of :func:`bringup_scripts.simulation.move.simulate_move`.
    directory : str or Path
        Bag directory to create (refused if it exists and is not empty).
    namespace : str
        Namespace of the graph topics (default ``/pkm``).
    markers_rate : float or None
        Rate (Hz of simulated time) of the ``markers`` topic; None leaves it out.
    compression : {None, "zstd", "lz4"}
        MCAP chunk compression.

    Returns
    -------
    Path
        The bag directory.

    Raises
    ------
    BagError
        If the directory cannot be written.
    """
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PointStamped, Vector3Stamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from visualization_msgs.msg import MarkerArray

    from bringup_scripts.simulation.baseline import baseline_digest
    from pkm_msgs_py import convert as cv
    from pkm_msgs_py import markers as mk
    from pkm_msgs_py import topics as tp

    run = outcome.main
    robot, sc = run.robot, run.scenario
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    t_s = float(outcome.reference.last_impulse_time()) if outcome.reference is not None else None
    custom = {
        "source": "offline",
        "namespace": ns,
        "scenario": scenario_doc(sc),
        "robot": {"preset": robot.name, "params": robot.to_flat()},
        "shaper": outcome.result["shaper"],
        "t_s": t_s,
        "max_drift": float(run.max_drift),
        "metrics": outcome.result["metrics"],
    }
    if outcome.shaped is not None:
        custom["baseline"] = baseline_digest(outcome.unshaped, t_s)
    types = {
        "joint_states": JointState,
        "end_effector": PointStamped,
        "reference": JointState,
        "effort_command": JointState,
        "constraint_forces": Vector3Stamped,
        "goal": PointStamped,
        "goal/status": DiagnosticStatus,
        "shaper/status": DiagnosticStatus,
        "singularity": DiagnosticStatus,
        "energy": Float64,
    }
    h = 1.0 / sc.control_rate if sc.control_rate else 1.0 / sc.trace_rate
    t_end = float(run.t[-1])
    msgs: list[tuple[int, int, str, object]] = []  # (log ns, order, topic, message)

    def add(t_ns: int, rel: str, msg) -> None:
        msgs.append((t_ns, len(msgs), rel, msg))

    seen = {} if run.measured_x is None else {ns_of(t): x for t, x in zip(run.measured_t, run.measured_x)}
    for i, t in enumerate(run.t):
        k_ns = ns_of(t)
        stamp = cv.ns_stamp(k_ns)
        x = seen.get(k_ns)
        x = np.concatenate([run.q[i], run.qd[i]]) if x is None else x
        add(k_ns, "joint_states", cv.joint_state_msg(stamp, x, (run.tau[i, 0], 0.0, run.tau[i, 1], 0.0)))
        add(k_ns, "end_effector", cv.point_msg(stamp, run.ee[i]))
        add(k_ns, "reference", cv.reference_msg(stamp, run.ref[i], run.ref_dot[i]))
        add(k_ns, "effort_command", cv.effort_msg(stamp, run.tau[i]))
        add(k_ns, "constraint_forces", cv.vector_msg(stamp, run.lam[i]))
        add(k_ns, "energy", Float64(data=float(run.energy[i])))
        add(k_ns, tp.CLOCK, Clock(clock=stamp))
    g_ns = ns_of(sc.goal_time)
    add(g_ns, "goal", cv.point_msg(cv.ns_stamp(g_ns), sc.goal))
    shaper, goal_status = status_events(outcome, run, h, t_end)
    for t, text, values in shaper:
        add(ns_of(t), "shaper/status", cv.status_msg(f"{ns}/shaper", cv.OK, text, values, "pkm_shaper"))
    for t, text, values in goal_status:
        add(ns_of(t), "goal/status", cv.status_msg("goal", cv.OK, text, values))
    for ev in run.events:
        add(ns_of(ev.time), "singularity", cv.status_msg("plant/singularity", cv.WARN, ev.kind, ev.to_dict()))
    if markers_rate:
        types["markers"] = MarkerArray
        period = 1.0 / float(markers_rate)
        last = -math.inf
        for i, t in enumerate(run.t):
            if t >= last + period - 1e-9 or i == len(run.t) - 1:
                last = t
                add(
                    ns_of(t),
                    "markers",
                    mk.mechanism_markers(robot, run.q[i], cv.ns_stamp(ns_of(t)), goal=sc.goal),
                )
    msgs.sort(key=lambda m: (m[0], m[1]))

    qos = {rel: q for rel, (_, q) in dict(tp.TOPICS, **extra_topics()).items()}
    data = {k: (f"{ns}/{k}", v) for k, v in types.items()}
    data[tp.CLOCK] = (tp.CLOCK, Clock)
    with BagWriter(
        directory,
        compression=compression,
        checkpoint_period_s=3600.0,
        checkpoint_messages=10**9,
        custom_data=to_custom_data(custom),
    ) as bag:
        for rel, (name, cls) in data.items():
            type_name = f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"
            bag.add_topic(name, type_name, qos.get(rel))
        for t_ns, _, rel, msg in msgs:
            bag.write(data[rel][0], msg, t_ns)
    return Path(directory)
