"""What the shaper core needs to know of its robot, for the five-bar and any planar description.

:func:`kinematics_for` gives a :class:`FiveBarKinematics` (a
:class:`pkm_msgs_py.robot.RobotDescription`) or a :class:`PlanarKinematics` (a
:class:`pkm_msgs_py.planar.PlanarDescription`). Both answer in the same terms:

* the measured state: ``joint_states`` carries every joint of the description (the five-bar's
  four angles; a planar description's joints chain by chain, in
  :attr:`PlanarDescription.joint_names` order, relative angles in rad and P travels in m), and
  :meth:`coordinates` turns that joint vector [w, w_dot] into the model's state [q, q_dot];
* poses: (x, y) for the five-bar and ``dof: 2``, (x, y, phi) for ``dof: 3`` (m, rad);
* modes: (assembly, working mode of each chain) as signs: the five-bar's
  :func:`pkm_plant.health.modes_of`, a planar model's
  :func:`pkm_shaper.planar_planning.planar_modes_of` (sign of det A, the sign each chain's
  inverse kinematics takes);
* the pose where actuated values put the robot (forward kinematics in the measured assembly
  mode: a stop's goal) and the shaped reference of the robot (ShapedReference or
  PlanarShapedReference).
"""

from __future__ import annotations

import math

import numpy as np

from pkm_msgs_py.planar import PlanarDescription
from pkm_msgs_py.robot import RobotDescription
from pkm_plant.health import modes_of
from pkm_plant.kinematics import KinematicsError, end_effector, forward_kinematics, inverse_kinematics

__all__ = ["kinematics_for", "FiveBarKinematics", "PlanarKinematics", "wrap_angle"]


def wrap_angle(a: float) -> float:
    """a in [-pi, pi)."""
    return (float(a) + math.pi) % (2 * math.pi) - math.pi


class FiveBarKinematics:
    """The five-bar: the state is its four absolute angles and their rates; E has no orientation."""

    kind = "five_bar"
    dof = 2
    pose_size = 2
    radius = 1.0                   # no orientation to homogenise

    def __init__(self, robot: RobotDescription):
        self.robot = robot
        self.n = 4
        self.n_joints = 4
        self.home = np.asarray(robot.home, float)

    def coordinates(self, x) -> np.ndarray:
        """[q, q_dot] (8,) of a measured joint vector (the same four angles)."""
        return np.asarray(x, float)

    def pose(self, q) -> np.ndarray:
        return end_effector(self.robot, q[:4])

    def modes(self, q) -> tuple[int, ...]:
        return modes_of(q[:4])

    def home_state(self) -> np.ndarray:
        return np.concatenate([inverse_kinematics(self.robot, self.robot.home), np.zeros(4)])

    def pose_of_actuated(self, qa, q_measured) -> np.ndarray:
        """E where the actuated angles qa put the robot in the measured assembly mode."""
        q = forward_kinematics(self.robot, float(qa[0]), float(qa[1]), modes_of(q_measured[:4])[0])
        return end_effector(self.robot, q)

    def reference(self, config, q, **kw):
        from pkm_shaper.planning import ShapedReference

        return ShapedReference(self.robot, config, q, **kw)

    def mode_text(self, m) -> str:
        return f"assembly mode {m[0]:+d}, working mode ({m[1]:+d}, {m[2]:+d})"

    @staticmethod
    def other_assembly(m, want) -> bool:
        """Modes m in the other assembly mode than want."""
        return m[0] != want[0]

    def assembly_text(self, m) -> str:
        return f"sign(sin(phi1 - phi2)) = {m[0]:+d}"


class PlanarKinematics:
    """A planar description: state from the joint vector, poses, modes, forward kinematics."""

    kind = "planar"

    def __init__(self, desc: PlanarDescription):
        from pkm_plant.planar_model import PlanarModel

        self.desc = desc
        self.model = PlanarModel(desc)
        m = self.model
        self.dof = self.pose_size = m.dof
        self.n, self.n_joints = m.n, desc.n_joints
        self.radius = desc.platform_radius if m.dof == 3 else 1.0
        self.home = np.asarray(desc.home, float)
        # the rows of w = T q + w0 that introduce each coordinate (chain by chain): a square
        # invertible system; the closing chains' platform joints are the loop closures, left out
        rows: list[int] = []
        for j in range(m.T.shape[0]):
            if np.linalg.matrix_rank(m.T[rows + [j]]) > len(rows):
                rows.append(j)
            if len(rows) == m.n:
                break
        if len(rows) != m.n:
            raise ValueError(f"robot {desc.name}: the joint values do not determine the {m.n} coordinates")
        self.rows = np.array(rows)
        self.T_inv = np.linalg.inv(m.T[self.rows])
        self.w0 = m.w0[self.rows]

    def coordinates(self, x) -> np.ndarray:
        """[q, q_dot] (2n,) of a measured joint vector [w, w_dot] (2 n_joints,): the coordinates
        from the joints that introduce them (a 2 pi on a relative angle is 2 pi on an absolute
        one: the kinematics do not see it, the actuated values stay the measured ones; the
        platform angle is taken in [-pi, pi))."""
        x = np.asarray(x, float)
        nj = self.n_joints
        if x.shape != (2 * nj,):
            raise ValueError(f"a state of {x.size} values for the {nj} joints of robot {self.desc.name} "
                             f"(expected {2 * nj}: positions and velocities of "
                             f"{', '.join(self.desc.joint_names)})")
        w, wd = x[:nj], x[nj:]
        q = self.T_inv @ (w[self.rows] - self.w0)
        if self.dof == 3:                      # the platform angle in [-pi, pi): no joint is it
            q[self.model.phi_index] = wrap_angle(q[self.model.phi_index])
        return np.concatenate([q, self.T_inv @ wd[self.rows]])

    def joints(self, xq) -> np.ndarray:
        """The joint vector [w, w_dot] of a state [q, q_dot] (what joint_states carries)."""
        xq = np.asarray(xq, float)
        q, qd = xq[:self.n], xq[self.n:]
        return np.concatenate([self.model.joint_values(q), qd @ self.model.T.T])

    def pose(self, q) -> np.ndarray:
        return self.model.pose(np.asarray(q, float)[:self.n])[:self.dof]

    def modes(self, q) -> tuple[int, ...]:
        """(assembly: sign det A, then each chain's working mode), :func:`planar_modes_of`."""
        from pkm_shaper.planar_planning import planar_modes_of

        return planar_modes_of(self.model, q)

    def home_state(self) -> np.ndarray:
        return self.model.rest_state(self.home)

    def pose_of_actuated(self, qa, q_measured) -> np.ndarray:
        """The pose where the actuated values qa put the robot (Newton from the measured
        configuration: its assembly mode)."""
        from pkm_plant.planar_model import PlanarKinematicsError

        try:
            return self.pose(self.model.fk(qa, q_measured[:self.n]))
        except PlanarKinematicsError as exc:
            raise KinematicsError(str(exc)) from None

    def reference(self, config, q, **kw):
        from pkm_shaper.planar_planning import PlanarShapedReference

        return PlanarShapedReference(self.model, config, q, **kw)

    def mode_text(self, m) -> str:
        return f"assembly mode {m[0]:+d}, working mode (" + ", ".join(f"{v:+d}" for v in m[1:]) + ")"

    def assembly_text(self, m) -> str:
        return f"sign(det A) = {m[0]:+d}"

    @staticmethod
    def other_assembly(m, want) -> bool:
        """Modes m in the other assembly mode than want: det A's sign compares within the same
        working modes only (a chain's other branch turns its row of A over)."""
        return tuple(m[1:]) == tuple(want[1:]) and m[0] != want[0]


def kinematics_for(robot) -> FiveBarKinematics | PlanarKinematics:
    if isinstance(robot, PlanarDescription):
        return PlanarKinematics(robot)
    if isinstance(robot, RobotDescription):
        return FiveBarKinematics(robot)
    raise TypeError(f"robot: a RobotDescription or a PlanarDescription, not {type(robot).__name__}")
