"""A planar robot's offline run (``pkm simulate --preset 3rrr --record DIR``) written as a
recording: the topics of a five-bar offline recording (:mod:`.offline_recording`) where they
make sense for any description, so that ``pkm info``, ``report``, ``compare`` and ``replay``,
Foxglove and ``ros2 bag`` read it like the five-bar's.

Topics (under the namespace, default ``/pkm``), at every sample of the run:

* ``joint_states``: every joint chain by chain (names ``PlanarDescription.joint_names``, e.g.
  ``c1_0R``), position = the joint's value w = T q + w0 (relative angle rad, travel m; the
  model's values, not wrapped, those of the reference and of the graph's plant), velocity its rate,
  effort the actuator's on the actuated joints and 0 elsewhere; with the plant's joint sensors
  (pkm_plant.sensor, ``sensor.*``) the readings at the control instants;
* ``reference`` and ``effort_command``: the actuated joints (``actuated_names``);
* ``end_effector`` (PointStamped: the platform's x, y) and ``platform_pose`` (PoseStamped: x, y
  and the yaw phi as a quaternion about z);
* ``energy`` (Float64, J), ``/clock``;
* ``goal`` (PointStamped) and ``goal_pose`` (PoseStamped) once at the goal time; ``goal/status``
  and ``shaper/status`` as the five-bar's (the answers also carry ``phi`` for dof 3);
* ``markers`` (pkm_msgs_py.markers.planar_mechanism_markers) at ``markers_rate``.

Not ``constraint_forces`` (a Vector3 holds the five-bar's two multipliers, not 2 (chains - 1))
nor ``singularity`` (the planar runner tracks the type-2 measure, not crossing events).

``custom_data``: as the five-bar's (``source`` offline, ``namespace``, ``scenario``, ``shaper``,
``t_s``, ``max_drift``, ``metrics``, ``baseline``), ``robot`` = ``{"preset": name, "kind":
"planar", "params": PlanarDescription.to_flat()}``, the robot the plant simulated, as the
five-bar's offline recordings carry it (``recording.metadata.planar_robot_of_custom`` reads it
back: the same description), ``sensor`` with the sensor settings where they act, and ``model`` (the shaper's
description, in the same form) when the plant ran another one (``--plant-params``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from bringup_scripts.recording.bag import BagWriter
from bringup_scripts.recording.metadata import planar_robot_doc, to_custom_data
from bringup_scripts.recording.recorder_core import extra_topics
from bringup_scripts.simulation.offline_recording import ns_of, scenario_doc, status_events
from pkm_msgs_py.planar import PlanarDescription

__all__ = ["record_planar_run", "PLANAR_OFFLINE_TOPICS", "quaternion_yaw"]

#: Relative topic names a planar offline recording holds (besides the absolute /clock).
PLANAR_OFFLINE_TOPICS = ("joint_states", "end_effector", "platform_pose", "reference", "effort_command",
                         "goal", "goal_pose", "goal/status", "shaper/status", "markers", "energy")

PLATFORM_POSE = "platform_pose"


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """The yaw (rad, in (-pi, pi]) of a quaternion about z (x, y ignored: a planar rotation)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _joint_msg(stamp, names, position, velocity, effort):
    from sensor_msgs.msg import JointState

    m = JointState()
    m.header.stamp = stamp
    m.header.frame_id = ""
    m.name = list(names)
    m.position = np.asarray(position, float).tolist()
    m.velocity = np.asarray(velocity, float).tolist()
    m.effort = np.asarray(effort, float).tolist()
    return m


def record_planar_run(outcome, directory, *, namespace: str = "/pkm", markers_rate: float | None = 25.0,
                      compression: str | None = None, sensor_flat: Mapping[str, Any] | None = None,
                      robot: PlanarDescription | None = None) -> Path:
    """Write the main run of a PlanarMoveOutcome (the shaped one, else the unshaped) as a recording.

    Parameters
    ----------
    outcome : PlanarMoveOutcome
        Result of :func:`bringup_scripts.simulation.planar_runner.simulate_planar_move`.
    directory : str or Path
        Bag directory to create (refused if it exists and is not empty).
    namespace : str
        Namespace of the graph topics (default ``/pkm``).
    markers_rate : float or None
        Rate (Hz of simulated time) of ``markers``; None leaves them out.
    compression : {None, "zstd", "lz4"}
        MCAP chunk compression.
    sensor_flat : mapping, optional
        The joint sensors' flat settings (custom_data ``sensor``) when they acted.
    robot : PlanarDescription, optional
        The model's description (the shaper's; custom_data ``model`` when it is not the one the
        plant ran, the run's, which is custom_data ``robot``).

    Returns
    -------
    Path
        The bag directory.
    """
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PointStamped, PoseStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from visualization_msgs.msg import MarkerArray

    from bringup_scripts.simulation.baseline import planar_baseline_digest
    from pkm_msgs_py import convert as cv
    from pkm_msgs_py import markers as mk
    from pkm_msgs_py import topics as tp

    run = outcome.main
    m = run.model
    desc = m.desc
    model = robot if robot is not None and robot != desc else None
    sc = run.scenario
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    t_s = float(outcome.reference.last_impulse_time()) if outcome.reference is not None else None
    custom: dict[str, Any] = {
        "source": "offline",
        "namespace": ns,
        "scenario": scenario_doc(sc),
        "robot": planar_robot_doc(desc),
        "shaper": outcome.result["shaper"],
        "t_s": t_s,
        "max_drift": float(run.max_drift),
        "metrics": outcome.result["metrics"],
    }
    if model is not None:
        custom["model"] = planar_robot_doc(model)
    if sensor_flat:
        custom["sensor"] = dict(sensor_flat)
    if outcome.shaped is not None:
        custom["baseline"] = planar_baseline_digest(outcome.unshaped, t_s)
    types = {
        "joint_states": JointState,
        "end_effector": PointStamped,
        PLATFORM_POSE: PoseStamped,
        "reference": JointState,
        "effort_command": JointState,
        "goal": PointStamped,
        "goal_pose": PoseStamped,
        "goal/status": DiagnosticStatus,
        "shaper/status": DiagnosticStatus,
        "energy": Float64,
    }
    h = 1.0 / sc.control_rate if sc.control_rate else 1.0 / sc.trace_rate
    t_end = float(run.t[-1])
    names, act_names = desc.joint_names, desc.actuated_names
    act = m.act
    wd = run.qd @ m.T.T                         # every joint's rate
    measured = {}                               # the sensors' readings at the control instants
    if run.measured_t is not None:
        measured = {ns_of(t): (w, v) for t, w, v in zip(run.measured_t, run.measured_w, run.measured_wd)}
    msgs: list[tuple[int, int, str, object]] = []

    def add(t_ns: int, rel: str, msg) -> None:
        msgs.append((t_ns, len(msgs), rel, msg))

    effort_full = np.zeros((len(run.t), desc.n_joints))
    effort_full[:, act] = run.efforts
    w_all = m.joint_values(run.q)               # joint_states' values (the trace's are wrapped)
    for i, t in enumerate(run.t):
        k_ns = ns_of(t)
        stamp = cv.ns_stamp(k_ns)
        pos, vel = w_all[i], wd[i]
        if k_ns in measured:
            pos, vel = measured[k_ns]
        add(k_ns, "joint_states", _joint_msg(stamp, names, pos, vel, effort_full[i]))
        add(k_ns, "end_effector", cv.point_msg(stamp, run.pose[i, :2]))
        add(k_ns, PLATFORM_POSE, cv.pose_msg(stamp, run.pose[i]))
        add(k_ns, "reference", _joint_msg(stamp, act_names, run.ref[i], run.ref_dot[i], []))
        add(k_ns, "effort_command", _joint_msg(stamp, act_names, [], [], run.efforts[i]))
        add(k_ns, "energy", Float64(data=float(run.energy[i])))
        add(k_ns, tp.CLOCK, Clock(clock=stamp))
    g_ns = ns_of(sc.goal_time)
    goal = run.goal if m.dof == 3 else np.asarray(sc.goal, float)
    add(g_ns, "goal", cv.point_msg(cv.ns_stamp(g_ns), goal[:2]))
    add(g_ns, "goal_pose", cv.pose_msg(cv.ns_stamp(g_ns), goal[:m.dof]))
    shaper, goal_status = status_events(outcome, run, h, t_end)
    for t, text, values in shaper:
        add(ns_of(t), "shaper/status", cv.status_msg(f"{ns}/shaper", cv.OK, text, values, "pkm_shaper"))
    for t, text, values in goal_status:
        add(ns_of(t), "goal/status", cv.status_msg("goal", cv.OK, text, values))
    if markers_rate:
        types["markers"] = MarkerArray
        period = 1.0 / float(markers_rate)
        last = -math.inf
        for i, t in enumerate(run.t):
            if t >= last + period - 1e-9 or i == len(run.t) - 1:
                last = t
                add(ns_of(t), "markers", mk.planar_mechanism_markers(desc, w_all[i], cv.ns_stamp(ns_of(t)),
                                                                   goal=goal))
    msgs.sort(key=lambda x: (x[0], x[1]))
    table = dict(tp.TOPICS, **extra_topics())
    qos = {rel: q for rel, (_, q) in table.items()}
    qos.setdefault(PLATFORM_POSE, tp.STREAM_QOS)
    qos.setdefault("goal_pose", tp.GOAL_QOS)
    data = {k: (f"{ns}/{k}", v) for k, v in types.items()}
    data[tp.CLOCK] = (tp.CLOCK, Clock)
    with BagWriter(directory, compression=compression, checkpoint_period_s=3600.0, checkpoint_messages=10**9,
                   custom_data=to_custom_data(custom)) as bag:
        for rel, (name, cls) in data.items():
            bag.add_topic(name, f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}", qos.get(rel))
        for t_ns, _, rel, msg in msgs:
            bag.write(data[rel][0], msg, t_ns)
    return Path(directory)
