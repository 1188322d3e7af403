"""The robot description from a node's ROS parameters, for any robot, and the joints of its messages.

``pkm_msgs_py.convert.declare_robot`` is what every node of the graph calls first (with
:func:`declare_planar` here for a planar robot): it declares ``robot.kind``
(``five_bar``, the default, or ``planar``) and then the description's keys, each with its type
and a description, and returns the description (``pkm_msgs_py.robot.RobotDescription`` or
``pkm_msgs_py.planar.PlanarDescription``). A planar robot's chain sections are named by
``robot.chains``, which is read from the node's parameter overrides (the params file, ``-p``)
before its chain keys are declared. A ROS parameter cannot be a list of lists: a P joint's
``travel`` is given flat, ``robot.<chain>.travel: [min, max]`` (pairs one after the other).

:class:`JointLayout` is the joints of ``joint_states`` (every joint, chain by chain) and of
``reference`` / ``effort_command`` (the actuated ones) for a description; the five-bar's
(:data:`FIVE_BAR_LAYOUT`) is today's four names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from pkm_msgs_py.errors import ParameterError, RobotDescriptionError
from pkm_msgs_py.param_spec import ParamSpec
from pkm_msgs_py.topics import ACTUATED_JOINTS, JOINT_NAMES

__all__ = ["KINDS", "KIND_SPEC", "JointLayout", "FIVE_BAR_LAYOUT", "layout_of", "declare_planar",
           "MismatchWatch", "planar_specs", "planar_parameter_names", "planar_flat_for_ros"]

KINDS = ("five_bar", "planar")
KIND_SPEC = ParamSpec("robot.kind", "five_bar", "the robot's kind: five_bar (robot.L1 ...) or planar "
                      "(robot.chains and a section per chain, docs/robots.md)", choices=KINDS)


# ---------------------------------------------------------------------------- joint layout
@dataclass(frozen=True)
class JointLayout:
    """The joints of a robot's messages: ``names`` every joint (joint_states, in order),
    ``actuated`` the actuated ones (reference, effort_command), ``robot`` the description's
    name (for the lines that say a message is of another robot)."""

    names: tuple[str, ...]
    actuated: tuple[str, ...]
    robot: str = "five_bar"

    @property
    def n(self) -> int:
        return len(self.names)

    @property
    def n_actuated(self) -> int:
        return len(self.actuated)

    @property
    def actuated_index(self) -> tuple[int, ...]:
        """Positions of the actuated joints in ``names``."""
        return tuple(self.names.index(a) for a in self.actuated)

    def actuated_of(self, x):
        """(values, rates) of the actuated joints in a joint state x = [w, w_dot] (2 n,)."""
        i = list(self.actuated_index)
        return x[i], x[[self.n + j for j in i]]

    def mismatch(self, names, topic: str = "joint_states") -> str | None:
        """One line naming the mismatch when a message's joint names are not this robot's, else None."""
        expected = self.actuated if topic in ("reference", "effort_command") else self.names
        got = list(names)
        if got == list(expected):
            return None
        return f"{topic}: joint names {got}, the description ({self.robot}) has {list(expected)}"


FIVE_BAR_LAYOUT = JointLayout(tuple(JOINT_NAMES), tuple(ACTUATED_JOINTS), "five_bar")


def layout_of(robot) -> JointLayout:
    """The joints of ``robot``'s messages: the five-bar's four (theta1, phi1, theta2, phi2;
    actuated theta1, theta2), a planar robot's ``<chain>_<k><R|P>`` chain by chain."""
    if getattr(robot, "kind", "five_bar") == "planar":
        return JointLayout(tuple(robot.joint_names), tuple(robot.actuated_names), robot.name)
    return JointLayout(FIVE_BAR_LAYOUT.names, FIVE_BAR_LAYOUT.actuated, getattr(robot, "name", "five_bar"))


# ---------------------------------------------------------------------------- planar parameters
_INF = math.inf
# key (in a chain section) -> (default or a type word for a key without default, description)
_CHAIN_DOC: dict[str, tuple[Any, str]] = {
    "joints": ("string_array", "the chain's joints base to platform, each R or P"),
    "actuated": ("integer", "index of the chain's actuated joint (0: at the base)"),
    "base": ("double_array", "the first joint's position [x, y] (m)"),
    "base_angle": (0.0, "direction of a first P joint's rail / zero of a first R joint (rad)"),
    "lengths": ("double_array", "length of each body: joint to next joint (m)"),
    "com": ("double_array", "mass centre of each body along it (m)"),
    "masses": ("double_array", "mass of each body (kg)"),
    "inertias": ("double_array", "inertia of each body about its mass centre (kg m^2)"),
    "attach": ([0.0, 0.0], "the platform joint in the platform frame [x, y] (m; dof 3)"),
    "working_mode": (1, "branch of the chain's inverse kinematics (-1 or +1)"),
    "travel": ("double_array", "[min, max] of each P joint's value, pairs flat (m)"),
}
_PLANAR_DOC: dict[str, tuple[Any, str]] = {
    "robot.dof": ("integer", "2: a platform point (x, y); 3: a rigid platform (x, y, phi)"),
    "robot.chains": ("string_array", "the chain sections' names, in order"),
    "robot.platform.mass": ("double", "platform mass (kg)"),
    "robot.platform.inertia": (0.0, "platform inertia about its mass centre (kg m^2)"),
    "robot.home": ("double_array", "home pose [x, y] or [x, y, phi] (m, rad)"),
    "robot.friction_viscous": ("double_array", "viscous friction per joint, chain by chain "
                               "(N m s/rad, N s/m)"),
    "robot.friction_coulomb": ("double_array", "Coulomb friction per joint, chain by chain (N m, N)"),
    "robot.friction_velocity_eps": (1e-3, "Coulomb smoothing: F_c tanh(w / eps), eps in rad/s or m/s"),
    "control.kp": ("double_array", "PD stiffness per actuated joint (N m/rad, N/m)"),
    "control.kd": ("double_array", "PD damping per actuated joint (N m s/rad, N s/m)"),
    "control.tau_max": ("double_array", "effort limit per actuated joint (N m, N; .inf: none)"),
    "limits.min_type2_ratio": (0.05, "goals need the type-2 sigma ratio above this"),
    "limits.min_type1": (0.05, "goals need every chain's normalised |b_i| above this"),
}


def planar_specs(chains) -> list[tuple[str, Any, str]]:
    """(name, default or a type word, description) of every parameter of a planar robot with
    these chain names."""
    out = [(k, d, doc) for k, (d, doc) in _PLANAR_DOC.items()]
    for c in chains:
        out += [(f"robot.{c}.{k}", d, doc) for k, (d, doc) in _CHAIN_DOC.items()]
    return out


def planar_parameter_names(chains) -> set[str]:
    """Every parameter name of a planar robot with these chain names (and robot.kind)."""
    return {n for n, _, _ in planar_specs(chains)} | {KIND_SPEC.name}


def planar_flat_for_ros(flat: Mapping[str, Any]) -> dict[str, Any]:
    """A planar description's flat mapping (PlanarDescription.to_flat) as ROS parameters take it:
    ``travel`` pairs flattened into one list."""
    out = dict(flat)
    for k, v in flat.items():
        if k.endswith(".travel"):
            out[k] = [float(x) for pair in v for x in pair]
    return out


def _type(word_or_default):
    from rclpy.parameter import Parameter
    return {"string_array": Parameter.Type.STRING_ARRAY, "integer": Parameter.Type.INTEGER,
            "double_array": Parameter.Type.DOUBLE_ARRAY, "double": Parameter.Type.DOUBLE}[word_or_default]


def _coerce(node, name: str, want) -> None:
    """An integer given for a float parameter (``mass: 1``, ``base: [0, 1]``) taken as that float."""
    from rclpy.parameter import Parameter
    given = node._parameter_overrides.get(name)
    if given is None:
        return
    if want == Parameter.Type.DOUBLE and given.type_ == Parameter.Type.INTEGER:
        node._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(given.value))
    elif want == Parameter.Type.DOUBLE_ARRAY and given.type_ == Parameter.Type.INTEGER_ARRAY:
        node._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE_ARRAY,
                                                    [float(v) for v in given.value])


def declare_planar(node, name: str = "planar") -> Any:
    """A planar description from ``node``'s parameters (``robot.chains`` from its overrides,
    then every chain key declared read-only with its type); ParameterError naming the key."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.exceptions import InvalidParameterTypeException, ParameterException
    from rclpy.parameter import Parameter

    chains = _chains(node)
    flat: dict[str, Any] = {"robot.kind": "planar"}
    for key, default, doc in planar_specs(chains):
        typed = isinstance(default, str)
        want = _type(default) if typed else Parameter.Type.from_parameter_value(default)
        _coerce(node, key, want)
        desc = ParameterDescriptor(name=key, read_only=True, description=doc)
        try:
            if typed:
                value = node.declare_parameter(key, want, desc).value
            else:
                value = node.declare_parameter(key, default, desc).value
        except (InvalidParameterTypeException, ParameterException, TypeError):
            given = node._parameter_overrides.get(key)
            raise ParameterError(f"{key} = {given.value if given is not None else '?'!r}: expected "
                                 f"{want.name.lower().replace('_', ' ')} ({doc})") from None
        if value is None:
            continue       # absent, no default: planar_from_flat says if it is needed
        if key.endswith(".travel"):
            v = list(value)
            if len(v) % 2:
                raise ParameterError(f"{key} = {v!r}: expected [min, max] pairs, flat (an even count)")
            value = [v[i:i + 2] for i in range(0, len(v), 2)]
            if not value:
                continue
        elif not isinstance(value, (str, int, float, bool)):
            value = list(value)
        flat[key] = value
    from pkm_msgs_py.planar import planar_from_flat
    try:
        return planar_from_flat(flat, name=name)
    except RobotDescriptionError as exc:
        raise ParameterError(str(exc)) from None


def _chains(node) -> list[str]:
    given = node._parameter_overrides.get("robot.chains")
    if given is None:
        raise ParameterError("robot.chains: missing (robot.kind planar: the names of the chain sections, "
                             "in order)")
    v = given.value
    if isinstance(v, (str, bytes)) or not all(isinstance(c, str) and c for c in (v or ())):
        raise ParameterError(f"robot.chains = {v!r}: expected a list of chain section names")
    bad = [c for c in v if not c.replace("_", "").isalnum()]
    if bad:
        raise ParameterError(f"robot.chains = {list(v)!r}: {bad[0]!r} is not a parameter name")
    return list(v)


class MismatchWatch:
    """Messages of another robot (joint names that are not the description's), ROS-free: a node
    does not answer them, logs the first line once and reports the count (``count``) and that
    line on its status at level ERROR (:meth:`status`)."""

    def __init__(self, layout: JointLayout, log=None):
        self.layout, self.log, self.count, self.line = layout, log, 0, None

    def refuses(self, names, topic: str = "joint_states") -> bool:
        """True for another robot's message (the first one's line goes to ``log``, once)."""
        line = self.layout.mismatch(names, topic)
        if line is None:
            return False
        self.count += 1
        if self.line is None:
            self.line = line
            if self.log is not None:
                self.log(f"{line}: not answering (another robot's graph or params file?)")
        return True

    def status(self, level, text: str) -> tuple:
        """(level, text) of the node's status: ERROR (2) with the line once a mismatch was seen,
        else the ones given (a DiagnosticStatus level, int or bytes)."""
        return (2, self.line) if self.count else (level, text)
