"""Seeing the robot: RViz/Foxglove markers of the five-bar and of any planar robot, and a URDF
of the five-bar's two chains.

Any planar robot (``robot.kind: planar``): :func:`planar_mechanism_markers` draws it from its
description and its joint values (as on joint_states, chain by chain); the body positions are
the chains' kinematics, :func:`planar_mechanism_points` (links, joints, the platform).

:func:`mechanism_markers` turns a configuration q = [theta1, phi1, theta2, phi2] (absolute
angles, rad) into a ``visualization_msgs/MarkerArray`` in the ``world`` frame (z = 0):

=========  ====  ===========================  =============================================
namespace  id    type                         what
=========  ====  ===========================  =============================================
links      0     LINE_LIST                    proximal and distal links (chain 1 blue,
                                              chain 2 orange)
joints     1     SPHERE_LIST                  base joints (dark) and elbows (light)
platform   2     SPHERE                       E, chain 1's distal tip (the point mass)
platform   3     SPHERE                       chain 2's distal tip (small: it sits on E
                                              while the loop is closed)
goal       4     SPHERE                       the goal (translucent red); see :func:`goal_marker`
warning    5     TEXT_VIEW_FACING             |sin(phi1 - phi2)| when it is within
                                              ``WARN_FACTOR`` x the margin; DELETE otherwise
=========  ====  ===========================  =============================================

The positions are the chains' forward kinematics, e_j = b_j + L1 (cos theta_j, sin theta_j),
h_j = e_j + L2 (cos phi_j, sin phi_j): the same formulas as ``pkm_plant.kinematics``, written
out here because this package sits below pkm_plant (a test checks that both agree).

:func:`robot_urdf` writes a URDF of the two chains for robot_state_publisher. Our phi_j are
*absolute* angles, while a URDF child joint turns relative to its parent link. The URDF
therefore hangs each distal link from a frame at the elbow that does not rotate: a mimic
joint ``elbow{j}_unwind`` = -1 x theta_j undoes the proximal rotation, and the revolute joint
``phi{j}`` turns the distal link from there. The plant's joint_states (names theta1, phi1,
theta2, phi2, absolute) then drive robot_state_publisher as they are, with no converter. The
closed loop cannot be a URDF tree: chain 2's tip is its own link ``tip2`` that coincides
with ``platform`` (E) while the constraint holds.
"""

from __future__ import annotations

import math
from typing import Sequence
from xml.sax.saxutils import quoteattr

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from pkm_msgs_py.planar import PlanarDescription
from pkm_msgs_py.robot import RobotDescription
from pkm_msgs_py.topics import JOINT_NAMES, STREAM_QOS, WORLD_FRAME

__all__ = [
    "MARKERS",
    "MARKERS_TYPE",
    "MARKERS_QOS",
    "WARN_FACTOR",
    "mechanism_points",
    "warning_colour",
    "goal_marker",
    "mechanism_markers",
    "robot_urdf",
    "planar_mechanism_points",
    "planar_mechanism_markers",
]

#: Topic of the mechanism markers (relative, like every graph topic: /pkm/markers).
MARKERS = "markers"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"
MARKERS_QOS = STREAM_QOS
#: The singularity warning appears when |sin(phi1 - phi2)| < WARN_FACTOR x margin.
WARN_FACTOR = 2.0

_CHAIN_RGBA = ((0.12, 0.47, 0.71, 1.0), (1.0, 0.50, 0.05, 1.0))
_LINK_WIDTH = 0.02  # m
_JOINT_DIAMETER = 0.045  # m
_PLATFORM_DIAMETER = 0.07
_GOAL_DIAMETER = 0.06


def mechanism_points(robot: RobotDescription, q) -> dict[str, np.ndarray]:
    """Base joints, elbows and distal tips of both chains at q, each (2, 2) in m (row j = chain j+1).

    Parameters
    ----------
    robot : RobotDescription
        Geometry (bases, L1, L2).
    q : array_like, shape (4,)
        [theta1, phi1, theta2, phi2], absolute angles from +x in rad.

    Returns
    -------
    dict
        ``bases``, ``elbows``, ``tips``; ``tips[0]`` is E.
    """
    q = np.asarray(q, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q = {np.asarray(q).tolist()}: expected four finite angles in rad")
    bases = robot.bases
    theta, phi = q[[0, 2]], q[[1, 3]]
    elbows = bases + robot.L1 * np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    tips = elbows + robot.L2 * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    return {"bases": bases, "elbows": elbows, "tips": tips}


def _rgba(r: float, g: float, b: float, a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=float(r), g=float(g), b=float(b), a=float(a))


def _point(p) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=0.0)


def _marker(ns: str, mid: int, kind: int, stamp: Time, frame: str) -> Marker:
    m = Marker(ns=ns, id=mid, type=kind, action=Marker.ADD)
    m.header.stamp = stamp
    m.header.frame_id = frame
    m.pose.orientation.w = 1.0
    m.lifetime = Duration(sec=0, nanosec=0)
    return m


def _delete(ns: str, mid: int, stamp: Time, frame: str) -> Marker:
    m = _marker(ns, mid, Marker.SPHERE, stamp, frame)
    m.action = Marker.DELETE
    return m


def _sphere(ns: str, mid: int, p, diameter: float, rgba, stamp: Time, frame: str) -> Marker:
    m = _marker(ns, mid, Marker.SPHERE, stamp, frame)
    m.pose.position = _point(p)
    m.scale.x = m.scale.y = m.scale.z = float(diameter)
    m.color = _rgba(*rgba)
    return m


def warning_colour(measure: float, margin: float) -> tuple[float, float, float, float]:
    """Red below the margin, orange up to WARN_FACTOR x margin (where the warning shows)."""
    return (0.85, 0.1, 0.1, 1.0) if measure < margin else (1.0, 0.6, 0.0, 1.0)


def goal_marker(goal, stamp: Time, frame: str = WORLD_FRAME) -> Marker:
    """The goal marker (namespace ``goal``, id 4): a translucent red sphere at ``goal`` (x, y)
    in m, or DELETE for None. ValueError if the goal is not two finite numbers."""
    if goal is None:
        return _delete("goal", 4, stamp, frame)
    g = np.asarray(goal, dtype=float)
    if g.shape != (2,) or not np.all(np.isfinite(g)):
        raise ValueError(f"goal = {np.asarray(goal).tolist()}: expected two finite numbers in m")
    return _sphere("goal", 4, g, _GOAL_DIAMETER, (0.9, 0.1, 0.1, 0.45), stamp, frame)


def mechanism_markers(
    robot: RobotDescription, q, stamp: Time, goal=None, frame: str = WORLD_FRAME, margin: float | None = None
) -> MarkerArray:
    """The five-bar at q as a MarkerArray (links, joints, platform, goal, singularity warning).

    Parameters
    ----------
    robot : RobotDescription
        Geometry and the default singularity margin (``min_parallel_sin``).
    q : array_like, shape (4,)
        [theta1, phi1, theta2, phi2], absolute angles in rad.
    stamp : builtin_interfaces/Time
        Header stamp of every marker (the state's stamp).
    goal : (x, y), False or None
        Goal of E in m (a goal marker is added); False deletes a goal marker shown before;
        None leaves the goal alone (no goal marker in the array), so that another node (the
        shaper, which knows the goal) can publish it with :func:`goal_marker`.
    frame : str
        Frame id of every marker (default ``world``).
    margin : float, optional
        Parallel-singularity margin on |sin(phi1 - phi2)|; default ``robot.min_parallel_sin``.

    Returns
    -------
    visualization_msgs.msg.MarkerArray
        Five or six markers with fixed namespaces and ids (see the module docstring), so
        that each message replaces the previous one.

    Raises
    ------
    ValueError
        If q is not four finite numbers or the goal is not two finite numbers.
    """
    pts = mechanism_points(robot, q)
    margin = robot.min_parallel_sin if margin is None else float(margin)
    out = MarkerArray()

    links = _marker("links", 0, Marker.LINE_LIST, stamp, frame)
    links.scale.x = _LINK_WIDTH
    links.color = _rgba(*_CHAIN_RGBA[0])
    for j in range(2):
        shade = _CHAIN_RGBA[j]
        light = tuple(0.55 * c + 0.45 for c in shade[:3]) + (1.0,)
        segments = ((pts["bases"][j], pts["elbows"][j], shade), (pts["elbows"][j], pts["tips"][j], light))
        for a, b, rgba in segments:
            links.points += [_point(a), _point(b)]
            links.colors += [_rgba(*rgba), _rgba(*rgba)]
    out.markers.append(links)

    joints = _marker("joints", 1, Marker.SPHERE_LIST, stamp, frame)
    joints.scale.x = joints.scale.y = joints.scale.z = _JOINT_DIAMETER
    joints.color = _rgba(0.2, 0.2, 0.2)
    for p, rgba in (
        (pts["bases"][0], (0.15, 0.15, 0.15, 1.0)),
        (pts["bases"][1], (0.15, 0.15, 0.15, 1.0)),
        (pts["elbows"][0], (0.6, 0.6, 0.6, 1.0)),
        (pts["elbows"][1], (0.6, 0.6, 0.6, 1.0)),
    ):
        joints.points.append(_point(p))
        joints.colors.append(_rgba(*rgba))
    out.markers.append(joints)

    out.markers.append(
        _sphere("platform", 2, pts["tips"][0], _PLATFORM_DIAMETER, (0.17, 0.63, 0.17, 1.0), stamp, frame)
    )
    out.markers.append(
        _sphere("platform", 3, pts["tips"][1], 0.5 * _PLATFORM_DIAMETER, _CHAIN_RGBA[1], stamp, frame)
    )

    if goal is not None:
        out.markers.append(goal_marker(None if goal is False else goal, stamp, frame))

    q = np.asarray(q, dtype=float)
    measure = abs(math.sin(q[1] - q[3]))
    if measure < WARN_FACTOR * margin:
        text = _marker("warning", 5, Marker.TEXT_VIEW_FACING, stamp, frame)
        text.pose.position = _point(pts["tips"][0] + np.array([0.0, 0.08]))
        text.scale.z = 0.05
        text.color = _rgba(*warning_colour(measure, margin))
        state = "below" if measure < margin else "near"
        text.text = f"|sin(phi1-phi2)| = {measure:.3f} ({state} margin {margin:g})"
        out.markers.append(text)
    else:
        out.markers.append(_delete("warning", 5, stamp, frame))
    return out


# ---------------------------------------------------------------------------- any planar robot
_PLANAR_RGBA = ((0.12, 0.47, 0.71, 1.0), (1.0, 0.50, 0.05, 1.0), (0.58, 0.40, 0.74, 1.0),
                (0.55, 0.34, 0.29, 1.0), (0.89, 0.47, 0.76, 1.0), (0.74, 0.74, 0.13, 1.0))


def planar_mechanism_points(desc: PlanarDescription, joints) -> dict:
    """Where every body of a planar robot is, from its joint values (chain kinematics).

    Parameters
    ----------
    desc : PlanarDescription
        The robot (bases, base angles, lengths, attachments).
    joints : array_like, shape (n_joints,)
        Every joint's value chain by chain (``desc.joint_names``): a revolute's angle against
        the body before it (the first against ``base_angle``), rad; a prismatic joint's travel, m.

    Returns
    -------
    dict
        ``chains``: per chain a (k, 2) polyline in m: the base, each joint (a prismatic joint
        also its slid point), the platform joint last; ``platform_joints`` (n_chains, 2): each
        chain's platform joint; ``pose`` (3,): the platform's x, y (m) and phi (rad; 0 for dof 2),
        its frame placed from chain 1 (``attach``).

    Body k is carried by joint k: a revolute turns it, a prismatic joint slides it along the
    rail (the previous body's x axis) without turning it; the next joint sits ``lengths[k]``
    along the body's x axis (pkm_msgs_py.planar). The same positions as pkm_plant's model
    (this package cannot import it; a test checks that both agree).
    """
    w = np.asarray(joints, dtype=float)
    if w.shape != (desc.n_joints,) or not np.all(np.isfinite(w)):
        raise ValueError(f"joints = {np.asarray(joints).tolist()}: expected {desc.n_joints} finite joint "
                         f"values ({', '.join(desc.joint_names)})")
    chains, tips = [], []
    phi = 0.0
    j0 = 0
    for ci, c in enumerate(desc.chains):
        p = np.array(c.base, dtype=float)
        ang = float(c.base_angle)
        line = [p.copy()]
        n_bodies = len(c.joints) - (1 if desc.dof == 3 else 0)
        for k in range(n_bodies):
            v = float(w[j0 + k])
            if c.joints[k] == "R":
                ang += v
            else:
                p = p + v * np.array([math.cos(ang), math.sin(ang)])
                line.append(p.copy())
            p = p + c.lengths[k] * np.array([math.cos(ang), math.sin(ang)])
            line.append(p.copy())
        if desc.dof == 3 and ci == 0:
            phi = ang + float(w[j0 + len(c.joints) - 1])
        chains.append(np.array(line))
        tips.append(p)
        j0 += len(c.joints)
    tips_a = np.array(tips)
    if desc.dof == 3:
        ax, ay = desc.chains[0].attach
        cp, sp = math.cos(phi), math.sin(phi)
        origin = tips_a[0] - np.array([cp * ax - sp * ay, sp * ax + cp * ay])
    else:
        origin = tips_a[0]
    return {"chains": chains, "platform_joints": tips_a, "pose": np.array([origin[0], origin[1], phi])}


def planar_mechanism_markers(desc: PlanarDescription, joints, stamp: Time, goal=None,
                             frame: str = WORLD_FRAME) -> MarkerArray:
    """A planar robot at its joint values as a MarkerArray (fixed namespaces and ids, so each
    message replaces the previous one): ``links`` 0 (LINE_LIST, a colour per chain, the
    distal bodies lighter), ``joints`` 1 (SPHERE_LIST: bases dark, the other joints light),
    ``platform`` 2 (SPHERE at the platform's origin) and, for dof 3, ``platform`` 3 (LINE_STRIP:
    the platform's outline through its joints, closed), ``goal`` 4 as :func:`goal_marker`
    (``goal``: (x, y[, phi]) — the marker shows x, y —, False deletes it, None leaves it out).
    ValueError for joint values that do not fit the description (count, finite)."""
    pts = planar_mechanism_points(desc, joints)
    out = MarkerArray()
    links = _marker("links", 0, Marker.LINE_LIST, stamp, frame)
    links.scale.x = _LINK_WIDTH
    links.color = _rgba(*_PLANAR_RGBA[0])
    jm = _marker("joints", 1, Marker.SPHERE_LIST, stamp, frame)
    jm.scale.x = jm.scale.y = jm.scale.z = _JOINT_DIAMETER
    jm.color = _rgba(0.2, 0.2, 0.2)
    for ci, line in enumerate(pts["chains"]):
        shade = _PLANAR_RGBA[ci % len(_PLANAR_RGBA)]
        light = tuple(0.55 * c + 0.45 for c in shade[:3]) + (1.0,)
        for k in range(len(line) - 1):
            rgba = shade if k == 0 else light
            links.points += [_point(line[k]), _point(line[k + 1])]
            links.colors += [_rgba(*rgba), _rgba(*rgba)]
        for k, p in enumerate(line[:-1] if desc.dof == 2 else line):
            jm.points.append(_point(p))
            jm.colors.append(_rgba(*((0.15, 0.15, 0.15, 1.0) if k == 0 else (0.6, 0.6, 0.6, 1.0))))
    out.markers += [links, jm]
    out.markers.append(_sphere("platform", 2, pts["pose"][:2], _PLATFORM_DIAMETER, (0.17, 0.63, 0.17, 1.0),
                               stamp, frame))
    if desc.dof == 3:
        outline = _marker("platform", 3, Marker.LINE_STRIP, stamp, frame)
        outline.scale.x = _LINK_WIDTH
        outline.color = _rgba(0.17, 0.63, 0.17, 1.0)
        pj = pts["platform_joints"]
        outline.points = [_point(p) for p in [*pj, pj[0]]]
        out.markers.append(outline)
    if goal is not None:
        out.markers.append(goal_marker(None if goal is False else np.asarray(goal, float)[:2], stamp, frame))
    return out


# ---------------------------------------------------------------------------- URDF
def _f(v: float) -> str:
    return repr(float(v))


def _xyz(*v: float) -> str:
    return " ".join(_f(x) for x in v)


def _inertial(mass: float, com_x: float, izz: float) -> list[str]:
    # Planar model: only izz matters; the other moments get a small positive value so that
    # tools that check positive definiteness accept the link.
    small = max(izz, 1e-6) * 1e-3
    return [
        "    <inertial>",
        f'      <origin xyz="{_xyz(com_x, 0.0, 0.0)}" rpy="0 0 0"/>',
        f'      <mass value="{_f(max(mass, 1e-6))}"/>',
        f'      <inertia ixx="{_f(small)}" ixy="0" ixz="0" iyy="{_f(small)}" iyz="0" '
        f'izz="{_f(max(izz, 1e-9))}"/>',
        "    </inertial>",
    ]


def _link_bar(
    name: str, length: float, radius: float, material: str, mass: float, com: float, inertia: float
) -> list[str]:
    return [
        f"  <link name={quoteattr(name)}>",
        "    <visual>",
        f'      <origin xyz="{_xyz(length / 2, 0.0, 0.0)}" rpy="0 {_f(math.pi / 2)} 0"/>',
        f'      <geometry><cylinder length="{_f(length)}" radius="{_f(radius)}"/></geometry>',
        f"      <material name={quoteattr(material)}/>",
        "    </visual>",
        *_inertial(mass, com, inertia),
        "  </link>",
    ]


def _joint(
    name: str, kind: str, parent: str, child: str, xyz: Sequence[float], mimic: str | None = None
) -> list[str]:
    lines = [
        f"  <joint name={quoteattr(name)} type={quoteattr(kind)}>",
        f"    <parent link={quoteattr(parent)}/>",
        f"    <child link={quoteattr(child)}/>",
        f'    <origin xyz="{_xyz(*xyz)}" rpy="0 0 0"/>',
    ]
    if kind != "fixed":
        lines.append('    <axis xyz="0 0 1"/>')
    if mimic is not None:
        lines.append(f'    <mimic joint={quoteattr(mimic)} multiplier="-1" offset="0"/>')
    lines.append("  </joint>")
    return lines


def robot_urdf(robot: RobotDescription, name: str = "fivebar") -> str:
    """URDF (XML text) of the five-bar's two chains for robot_state_publisher.

    Joints ``theta1``, ``phi1``, ``theta2``, ``phi2`` take the plant's joint_states as they
    are (absolute angles, see the module docstring); ``elbow1_unwind`` / ``elbow2_unwind``
    are mimic joints (-1 x theta_j) that keep the elbow frames parallel to ``world``.
    Links: ``world``, ``base{j}``, ``proximal{j}``, ``elbow{j}``, ``distal{j}``,
    ``platform`` (E, chain 1's tip, with the platform mass) and ``tip2``.

    Parameters
    ----------
    robot : RobotDescription
        Geometry and inertia (lengths in m, masses in kg, inertias in kg m^2).
    name : str
        The robot's name attribute.

    Returns
    -------
    str
        The URDF document, deterministic for a given description.
    """
    if tuple(JOINT_NAMES) != ("theta1", "phi1", "theta2", "phi2"):
        raise RuntimeError(f"joint names changed to {JOINT_NAMES}; update robot_urdf")
    out = [
        '<?xml version="1.0"?>',
        f"<!-- Generated by pkm_msgs_py.markers.robot_urdf from robot description "
        f"{robot.name!r}; do not edit. -->",
        "<!-- phi1, phi2 are ABSOLUTE angles (as the plant publishes them): each distal link hangs "
        "from a non-rotating elbow frame (mimic joint elbowJ_unwind = -thetaJ). -->",
        f"<robot name={quoteattr(name)}>",
        '  <material name="chain1"><color rgba="0.12 0.47 0.71 1"/></material>',
        '  <material name="chain2"><color rgba="1.0 0.5 0.05 1"/></material>',
        '  <material name="joint"><color rgba="0.2 0.2 0.2 1"/></material>',
        '  <material name="platform"><color rgba="0.17 0.63 0.17 1"/></material>',
        '  <link name="world"/>',
    ]
    for j, (base, theta, phi) in enumerate(
        ((robot.base1, "theta1", "phi1"), (robot.base2, "theta2", "phi2")), start=1
    ):
        mat = f"chain{j}"
        out += [
            f'  <link name="base{j}">',
            "    <visual>",
            '      <geometry><cylinder length="0.02" radius="0.03"/></geometry>',
            '      <material name="joint"/>',
            "    </visual>",
            "  </link>",
        ]
        out += _joint(f"base{j}_mount", "fixed", "world", f"base{j}", (base[0], base[1], 0.0))
        out += _link_bar(f"proximal{j}", robot.L1, 0.012, mat, robot.m1, robot.lc1, robot.J1)
        out += _joint(theta, "continuous", f"base{j}", f"proximal{j}", (0.0, 0.0, 0.0))
        out += [f'  <link name="elbow{j}"/>']
        out += _joint(
            f"elbow{j}_unwind", "continuous", f"proximal{j}", f"elbow{j}", (robot.L1, 0.0, 0.0), mimic=theta
        )
        out += _link_bar(f"distal{j}", robot.L2, 0.01, mat, robot.m2, robot.lc2, robot.J2)
        out += _joint(phi, "continuous", f"elbow{j}", f"distal{j}", (0.0, 0.0, 0.0))
    out += [
        '  <link name="platform">',
        "    <visual>",
        f'      <geometry><sphere radius="{_f(_PLATFORM_DIAMETER / 2)}"/></geometry>',
        '      <material name="platform"/>',
        "    </visual>",
        *_inertial(robot.mp, 0.0, robot.platform_inertia),
        "  </link>",
    ]
    out += _joint("platform_mount", "fixed", "distal1", "platform", (robot.L2, 0.0, 0.0))
    out += ['  <link name="tip2"/>']
    out += _joint("tip2_mount", "fixed", "distal2", "tip2", (robot.L2, 0.0, 0.0))
    out.append("</robot>")
    return "\n".join(out) + "\n"
