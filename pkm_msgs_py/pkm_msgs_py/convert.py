"""Message <-> numpy conversion for the node graph, and the nodes' parameter declarations.

Every ``*_from_msg`` function validates what it reads (joint names and their order, array
lengths, finite numbers, the frame of a goal) and raises :class:`MessageError` (a
ValueError) with a message that says what was wrong; a node logs that line and drops the
message. Times: the graph runs on a grid of control periods h; sample k has the time
t_k = k h (s), sent as the header stamp round(k h 1e9) ns. A receiver recovers k by
rounding stamp / h to the nearest integer (:func:`step_index`) and recomputes t_k = k h, so
that every node and the offline runner use the same float t_k whatever the ns rounding.

Status topics (goal/status, shaper/status, plant/status, singularity) are
diagnostic_msgs/DiagnosticStatus: ``level`` OK/WARN/ERROR, ``name``, a one-line
``message`` and key/value pairs whose values are JSON (numbers, lists, objects) or plain
strings; :func:`status_values` reads them back.
"""

from __future__ import annotations

import json
import math
from typing import Any, Iterable, Mapping

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from pkm_msgs_py.errors import MessageError, ParameterError
from pkm_msgs_py.json_values import json_value
from pkm_msgs_py.param_spec import ParamSpec
from pkm_msgs_py.protocol import Percentiles
from pkm_msgs_py.robot import RobotDescription, RobotDescriptionError, from_flat
from pkm_msgs_py.robot_params import (FIVE_BAR_LAYOUT, KIND_SPEC, JointLayout, MismatchWatch, declare_planar,
                                      layout_of)
from pkm_msgs_py.topics import WORLD_FRAME

__all__ = ["MessageError", "ParameterError", "DropLog", "Percentiles", "ParamSpec", "stamp_ns", "ns_stamp",
           "step_stamp",
           "step_index", "joint_state_msg", "state_from_msg", "reference_msg", "reference_from_msg",
           "effort_msg", "effort_from_msg", "point_msg", "vector_msg", "goal_from_msg", "status_msg",
           "status_values", "json_value", "diagnostics", "header", "declare_parameters", "ROBOT_PARAMS",
           "robot_from_parameters", "declare_robot", "JointLayout", "FIVE_BAR_LAYOUT", "layout_of",
           "MismatchWatch", "pose_msg", "array_msg",
           "OK", "WARN", "ERROR", "STALE"]

OK, WARN, ERROR, STALE = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
                          DiagnosticStatus.STALE)


class DropLog:
    """Log lines about dropped or rejected input: each one, up to ``limit`` per second, then a
    count (``flush()``, from a node's 1 s timer), so that a flood cannot flood the log."""

    def __init__(self, logger, limit: int = 10):
        self.logger, self.limit, self.logged, self.unlogged, self.total = logger, limit, 0, 0, 0

    def __call__(self, text: str) -> None:
        self.total += 1
        if self.logged < self.limit:
            self.logger.warn(text)
            self.logged += 1
        else:
            self.unlogged += 1

    def flush(self, what: str = "messages dropped") -> None:
        if self.unlogged:
            self.logger.warn(f"{self.unlogged} more {what} in the last second (not logged one by one)")
        self.logged = self.unlogged = 0


# ---------------------------------------------------------------------------- time
def stamp_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_stamp(ns: int) -> Time:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


def step_stamp(k: int, period: float) -> Time:
    """The stamp of sample k: round(k h 1e9) ns."""
    return ns_stamp(round(k * period * 1e9))


def step_index(stamp: Time, period: float) -> int:
    """k of a stamp on the grid of period h (s); MessageError if it is off the grid."""
    ns = stamp_ns(stamp)
    k = round(ns / (period * 1e9))
    if abs(ns - round(k * period * 1e9)) > max(1, 1e-6 * period * 1e9):
        raise MessageError(f"stamp {ns} ns is not on the {period:g} s control grid")
    return int(k)


# ---------------------------------------------------------------------------- joint states
# The *_msg builders take ``out=``: a message to fill in place (its header, names, frame stay),
# which a 1 kHz publisher reuses; publishing serializes at once, so the object is free again.
def _finite(name: str, what: str, values, n: int) -> np.ndarray:
    if len(values) != n:
        raise MessageError(f"{name}: {what} has {len(values)} entries, expected {n}")
    if not all(math.isfinite(v) for v in values):
        raise MessageError(f"{name}: {what} {list(values)} is not finite")
    return np.array(values, dtype=float)


def _names(name: str, msg: JointState, expected: list[str]) -> None:
    if msg.name != expected:
        raise MessageError(f"{name}: joint names {list(msg.name)}, expected {expected}")


def _joint_msg(stamp: Time, names: list[str], out: JointState | None) -> JointState:
    if out is None:
        out = JointState(name=list(names))
        out.header.frame_id = WORLD_FRAME
    out.header.stamp = stamp
    return out


def joint_state_msg(stamp: Time, x, effort, out: JointState | None = None,
                    layout: JointLayout = FIVE_BAR_LAYOUT) -> JointState:
    """joint_states: every joint of ``layout``, position, velocity (x = [w, w_dot], 2 n) and
    effort (n,); the five-bar's q = [theta1, phi1, theta2, phi2] by default."""
    m = _joint_msg(stamp, list(layout.names), out)
    x = np.asarray(x, float)
    n = layout.n
    m.position, m.velocity, m.effort = x[:n].tolist(), x[n:2 * n].tolist(), np.asarray(effort, float).tolist()
    return m


def state_from_msg(msg: JointState, layout: JointLayout = FIVE_BAR_LAYOUT) -> np.ndarray:
    """x (2 n,) = [w, w_dot] of a joint_states message (the five-bar's [q, qd] by default)."""
    _names("joint_states", msg, list(layout.names))
    n = layout.n
    return np.concatenate([_finite("joint_states", "position", msg.position, n),
                           _finite("joint_states", "velocity", msg.velocity, n)])


def reference_msg(stamp: Time, r, r_dot, out: JointState | None = None,
                  layout: JointLayout = FIVE_BAR_LAYOUT) -> JointState:
    """reference: the actuated joints' position r (rad or m) and velocity r_dot (rad/s or m/s)."""
    m = _joint_msg(stamp, list(layout.actuated), out)
    m.position, m.velocity = np.asarray(r, float).tolist(), np.asarray(r_dot, float).tolist()
    return m


def reference_from_msg(msg: JointState,
                       layout: JointLayout = FIVE_BAR_LAYOUT) -> tuple[np.ndarray, np.ndarray]:
    _names("reference", msg, list(layout.actuated))
    n = layout.n_actuated
    return (_finite("reference", "position", msg.position, n),
            _finite("reference", "velocity", msg.velocity, n))


def effort_msg(stamp: Time, tau, out: JointState | None = None,
               layout: JointLayout = FIVE_BAR_LAYOUT) -> JointState:
    """effort_command: the actuated joints' efforts (N m or N), stamped with the state they answer."""
    m = _joint_msg(stamp, list(layout.actuated), out)
    m.effort = np.asarray(tau, float).tolist()
    return m


def effort_from_msg(msg: JointState, layout: JointLayout = FIVE_BAR_LAYOUT) -> np.ndarray:
    _names("effort_command", msg, list(layout.actuated))
    return _finite("effort_command", "effort", msg.effort, layout.n_actuated)


# ---------------------------------------------------------------------------- points
def point_msg(stamp: Time, p, frame: str = WORLD_FRAME) -> PointStamped:
    msg = PointStamped(header=header(stamp, frame))
    msg.point.x, msg.point.y = float(p[0]), float(p[1])
    return msg


def vector_msg(stamp: Time, v, frame: str = WORLD_FRAME) -> Vector3Stamped:
    """A planar vector (x, y) in ``frame``, z = 0 (the constraint forces lambda, N)."""
    msg = Vector3Stamped(header=header(stamp, frame))
    msg.vector.x, msg.vector.y = float(v[0]), float(v[1])
    return msg


def pose_msg(stamp: Time, pose, frame: str = WORLD_FRAME) -> PoseStamped:
    """platform_pose: position (x, y) and the yaw phi (rad; 0 if ``pose`` has two values) as the
    quaternion (0, 0, sin(phi / 2), cos(phi / 2))."""
    msg = PoseStamped(header=header(stamp, frame))
    msg.pose.position.x, msg.pose.position.y = float(pose[0]), float(pose[1])
    phi = float(pose[2]) if len(pose) > 2 else 0.0
    msg.pose.orientation.z, msg.pose.orientation.w = math.sin(phi / 2), math.cos(phi / 2)
    return msg


def array_msg(values):
    """A std_msgs/Float64MultiArray of ``values`` (the constraint multipliers of a planar robot)."""
    from std_msgs.msg import Float64MultiArray
    return Float64MultiArray(data=[float(v) for v in values])


#: The note a PoseStamped goal's answers carry: the five-bar sets the position of E only.
POSE_NOTE = "orientation ignored: the robot sets the position of E, it has no orientation"


def goal_position(msg) -> tuple[float, float, float]:
    """(x, y, z) of a goal message: a PointStamped's point or a PoseStamped's position."""
    p = msg.pose.position if hasattr(msg, "pose") else msg.point
    return float(p.x), float(p.y), float(p.z)


def goal_from_msg(msg, frame: str = WORLD_FRAME) -> np.ndarray:
    """(x, y) of a goal (PointStamped or PoseStamped); MessageError with reason ``frame`` or ``nan``."""
    p = goal_position(msg)
    if msg.header.frame_id != frame:
        raise MessageError(f"goal frame_id {msg.header.frame_id!r}, expected {frame!r}", "frame")
    if not all(math.isfinite(v) for v in p):
        raise MessageError(f"goal ({p[0]}, {p[1]}, {p[2]}) is not finite", "nan")
    return np.array(p[:2])


def header(stamp: Time, frame: str = WORLD_FRAME) -> Header:
    return Header(stamp=stamp, frame_id=frame)


# ---------------------------------------------------------------------------- status
def log_at(logger, level: int, text: str) -> None:
    """Log ``text`` at a DiagnosticStatus level (0 info, 1 warn, 2 error): one call site per
    severity, as rclpy's logger requires."""
    if level >= 2:
        logger.error(text)
    elif level == 1:
        logger.warn(text)
    else:
        logger.info(text)


def status_msg(name: str, level: int, message: str, values: Mapping[str, Any] | None = None,
               hardware_id: str = "") -> DiagnosticStatus:
    """DiagnosticStatus; strings are sent as they are, every other value as strict JSON
    (:func:`json_value`: no NaN or Infinity, floats on the ns grid without float noise)."""
    kv = [KeyValue(key=str(k), value=v if isinstance(v, str) else json_value(v))
          for k, v in (values or {}).items()]
    return DiagnosticStatus(level=bytes([level]) if isinstance(level, int) else level, name=name,
                            message=message, hardware_id=hardware_id, values=kv)


def diagnostics(stamp: Time, *status: DiagnosticStatus):
    """A /diagnostics message (diagnostic_msgs/DiagnosticArray) of one node's status."""
    from diagnostic_msgs.msg import DiagnosticArray
    return DiagnosticArray(header=Header(stamp=stamp), status=list(status))


def status_values(msg: DiagnosticStatus) -> dict[str, Any]:
    """The key/values of a status, JSON decoded where they are JSON."""
    out: dict[str, Any] = {}
    for kv in msg.values:
        try:
            out[kv.key] = json.loads(kv.value)
        except ValueError:
            out[kv.key] = kv.value
    return out


# ---------------------------------------------------------------------------- parameters
def _integers_as_floats(node, spec: ParamSpec) -> None:
    """A params file's ``m1: 1`` or ``base1: [1, 0]`` for a parameter declared as a float
    (list): take it as that float, as a user means it (rclpy would refuse the type)."""
    from rclpy.parameter import Parameter
    given = node._parameter_overrides.get(spec.name)
    if given is None or isinstance(spec.default, bool):
        return
    if isinstance(spec.default, float) and given.type_ == Parameter.Type.INTEGER:
        node._parameter_overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE,
                                                         float(given.value))
    elif (given.type_ == Parameter.Type.INTEGER_ARRAY and isinstance(spec.default, (list, tuple))
          and spec.default and all(isinstance(v, float) for v in spec.default)):
        node._parameter_overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE_ARRAY,
                                                         [float(v) for v in given.value])


def declare_parameters(node, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Declare each spec on ``node``; their values (params file or default) by name.

    Raises ParameterError naming the first bad parameter (type, range, choices).
    """
    from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                                  ParameterException)
    out: dict[str, Any] = {}
    for s in specs:
        _integers_as_floats(node, s)
        try:
            value = node.declare_parameter(s.name, s.default, s.descriptor()).value
        except InvalidParameterValueException:
            bad = node._parameter_overrides.get(s.name)
            v = bad.value if bad is not None else "?"
            raise ParameterError(f"{s.name} = {v!r}: outside [{s.range[0]:g}, {s.range[1]:g}] "
                                 f"({s.description})") from None
        except (InvalidParameterTypeException, ParameterException) as exc:
            msg = str(exc).rsplit(": " + s.name, 1)[0]
            raise ParameterError(f"{s.name}: {msg}") from None
        s.check(value)
        out[s.name] = value
    return out


_ROBOT_DOC = {
    "robot.base1": ("base joint of chain 1 [x, y] (m)", None),
    "robot.base2": ("base joint of chain 2 [x, y] (m)", None),
    "robot.L1": ("proximal (actuated) link length, both chains (m)", (1e-3, 100.0)),
    "robot.L2": ("distal (passive) link length, both chains (m)", (1e-3, 100.0)),
    "robot.lc1": ("base joint -> proximal link mass centre (m)", (0.0, 100.0)),
    "robot.lc2": ("elbow -> distal link mass centre (m)", (0.0, 100.0)),
    "robot.m1": ("proximal link mass (kg)", (0.0, 1e4)),
    "robot.m2": ("distal link mass (kg)", (0.0, 1e4)),
    "robot.J1": ("proximal link inertia about its mass centre (kg m^2)", (0.0, 1e4)),
    "robot.J2": ("distal link inertia about its mass centre (kg m^2)", (0.0, 1e4)),
    "robot.mp": ("platform point mass at chain 1's distal tip (kg)", (0.0, 1e4)),
    "robot.platform_inertia": ("rigid platform inertia on chain 1's distal link (kg m^2)", (0.0, 1e4)),
    "robot.working_mode": ("elbow branch s1, s2 of each chain's inverse kinematics (-1 or +1)", None),
    "robot.home": ("home position of E [x, y] (m)", None),
    "robot.friction_viscous": ("viscous friction per joint [theta1, phi1, theta2, phi2] (N m s/rad; "
                               "the elbows' on phi_j - theta_j)", None),
    "robot.friction_coulomb": ("Coulomb friction per joint [theta1, phi1, theta2, phi2] (N m; "
                               "the elbows' on phi_j - theta_j)", None),
    "robot.friction_velocity_eps": ("Coulomb smoothing: F_c tanh(w / eps), eps in rad/s", (1e-9, 1e3)),
    "control.kp": ("PD stiffness per actuated joint (N m/rad)", None),
    "control.kd": ("PD damping per actuated joint (N m s/rad)", None),
    "control.tau_max": ("|tau| limit per actuator (N m, .inf: none)", None),
    "limits.min_parallel_sin": ("goals need |sin(phi1 - phi2)| above this", (0.0, 1.0)),
    "limits.min_serial_sin": ("goals need |sin(theta_j - phi_j)| above this", (0.0, 1.0)),
    "limits.min_jacobian_ratio": ("goals need sigma_min/sigma_max of the platform Jacobian above this",
                                  (0.0, 1.0)),
}


def _robot_specs() -> tuple[ParamSpec, ...]:
    flat = RobotDescription().to_flat()
    if set(flat) != set(_ROBOT_DOC):
        raise RuntimeError(f"robot parameters changed: {sorted(set(flat) ^ set(_ROBOT_DOC))}")
    return tuple(ParamSpec(k, flat[k], *_ROBOT_DOC[k]) for k in flat)


# The robot description every node declares (read-only), defaults = preset paper.
ROBOT_PARAMS = _robot_specs()


def robot_from_parameters(values: Mapping[str, Any], name: str = "ros") -> RobotDescription:
    """RobotDescription from declared values; ParameterError naming the bad key."""
    try:
        return from_flat({s.name: values[s.name] for s in ROBOT_PARAMS}, name=name)
    except RobotDescriptionError as exc:
        raise ParameterError(str(exc)) from None


def declare_robot(node, name: str | None = None):
    """Declare the robot description's parameters on ``node`` (read-only) and return it:
    ``robot.kind`` five_bar (default; :data:`ROBOT_PARAMS`, the paper preset's defaults) or planar
    (pkm_msgs_py.robot_params.declare_planar: ``robot.chains`` from the overrides, then every key
    of every chain). ``name`` (default: ``five_bar``, or a planar robot's chain type such as
    ``3rrr`` when every chain is of one type, else ``planar``) is what the lines about another
    robot's messages call it.

    Raises ParameterError with one line naming the key and the value."""
    if declare_parameters(node, (KIND_SPEC,))[KIND_SPEC.name] == "planar":
        robot = declare_planar(node)
        if name is None:
            kinds = {c.kinds for c in robot.chains}
            name = f"{len(robot.chains)}{kinds.pop().lower()}" if len(kinds) == 1 else "planar"
        return robot.replace(name=name)
    return robot_from_parameters(declare_parameters(node, ROBOT_PARAMS), name=name or "five_bar")
