"""An independent MuJoCo model of the five-bar, for cross-checks and benchmarks.

Used by tests/test_mujoco_crosscheck.py and bench/bench_integrators.py (test code: it is not
part of the installed packages; ``pip install mujoco`` to run it).

The model is generated (MJCF text) from a :class:`RobotDescription`; it shares no code with
``pkm_plant.dynamics``: MuJoCo builds the mass matrix, the bias forces and the loop-closure
constraint itself from bodies, hinges and an equality. Use it to catch errors in the
hand-written equations (eqs. 12-18) and as the speed baseline of ``bench/bench_integrators.py``.

Model
-----
* Two kinematic trees, one per chain: base hinge (theta_j, about z) -> proximal link
  (mass m1, inertia J1 about its mass centre at lc1) -> elbow hinge -> distal link (m2, J2
  at lc2). MuJoCo hinge angles are *relative* to the parent body, so
  qpos = [theta1, phi1 - theta1, theta2, phi2 - theta2]; :func:`q_from_qpos` converts back.
* The platform point mass m_p is a joint-less body welded to chain 1's distal tip (a tiny
  rotational inertia, plus ``platform_inertia`` if the description has one).
* Loop closure: an equality ``connect`` between a site on chain 2's distal tip and a site at
  the platform, made stiff (solref 2e-4 s, solimp 0.9999): MuJoCo's default connect is soft
  (~1e-3 rad of error on these moves); this one stays within ~1e-7 rad.
* PD: ``general`` actuators on the two base hinges, force = Kp ctrl - Kp theta - Kd thetadot
  with ctrl = theta_goal: the continuous PD law (evaluated at every RK4 stage). A finite
  ``tau_max`` becomes the actuator's ``forcerange``.
* Horizontal plane: no gravity, no contacts (contype/conaffinity 0), no joint damping,
  friction or armature; RK4 at 1e-4 s by default.

MuJoCo is an optional (test/bench) dependency: it is imported only when a model is built.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from pkm_msgs_py.robot import RobotDescription
from pkm_plant.kinematics import inverse_kinematics

__all__ = [
    "mjcf",
    "build_model",
    "qpos_from_q",
    "q_from_qpos",
    "MujocoRun",
    "simulate",
    "mass_matrix_absolute",
    "STIFF_SOLREF",
    "STIFF_SOLIMP",
]

STIFF_SOLREF = (2e-4, 1.0)
STIFF_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)
TINY_INERTIA = 1e-12  # kg m^2: MuJoCo wants a positive inertia on every body


def _f(x: float) -> str:
    return repr(float(x))


def mjcf(
    robot: RobotDescription,
    *,
    timestep: float = 1e-4,
    integrator: str = "RK4",
    solref=STIFF_SOLREF,
    solimp=STIFF_SOLIMP,
    visual: bool = True,
) -> str:
    """MJCF text of the five-bar described by ``robot`` (see the module docstring)."""
    r = robot
    L1, L2 = r.L1, r.L2

    def inertial(pos: float, mass: float, izz: float) -> str:
        izz = max(izz, TINY_INERTIA)
        # Only Izz acts (hinges about z); Ixx = Iyy = Izz satisfies MuJoCo's triangle check.
        return (
            f'<inertial pos="{_f(pos)} 0 0" mass="{_f(mass)}" diaginertia="{_f(izz)} {_f(izz)} {_f(izz)}"/>'
        )

    def geom(length: float, rgba: str) -> str:
        if not visual:
            return ""
        return (
            f'<geom type="capsule" fromto="0 0 0 {_f(length)} 0 0" size="0.015" mass="0" '
            f'contype="0" conaffinity="0" rgba="{rgba}"/>'
        )

    def chain(j: int, base, extra: str) -> str:
        return f"""
    <body name="proximal{j}" pos="{_f(base[0])} {_f(base[1])} 0">
      <joint name="theta{j}" type="hinge" axis="0 0 1"/>
      {inertial(r.lc1, r.m1, r.J1)}
      {geom(L1, "0.2 0.4 0.8 1")}
      <body name="distal{j}" pos="{_f(L1)} 0 0">
        <joint name="phi{j}_rel" type="hinge" axis="0 0 1"/>
        {inertial(r.lc2, r.m2, r.J2)}
        {geom(L2, "0.8 0.4 0.2 1")}
        <site name="tip{j}" pos="{_f(L2)} 0 0" size="0.01"/>{extra}
      </body>
    </body>"""

    ip = _f(max(r.platform_inertia, TINY_INERTIA))
    platform = f"""
        <body name="platform" pos="{_f(L2)} 0 0">
          <inertial pos="0 0 0" mass="{_f(r.mp)}" diaginertia="{ip} {ip} {ip}"/>
          <site name="platform" pos="0 0 0" size="0.02"/>
        </body>"""

    def actuator(j: int) -> str:
        kp, kd, tmax = r.kp[j - 1], r.kd[j - 1], r.tau_max[j - 1]
        limit = (
            f' forcelimited="true" forcerange="{_f(-tmax)} {_f(tmax)}"'
            if math.isfinite(tmax)
            else ' forcelimited="false"'
        )
        return (
            f'<general name="pd{j}" joint="theta{j}" ctrllimited="false"{limit} '
            f'gainprm="{_f(kp)}" biasprm="0 {_f(-kp)} {_f(-kd)}" biastype="affine" gaintype="fixed"/>'
        )

    sr = " ".join(_f(v) for v in solref)
    si = " ".join(_f(v) for v in solimp)
    return f"""<mujoco model="five_bar_{r.name}">
  <compiler angle="radian" inertiafromgeom="false" autolimits="false"/>
  <option timestep="{_f(timestep)}" integrator="{integrator}" gravity="0 0 0">
    <flag contact="disable" gravity="disable" frictionloss="disable" limit="disable"
          spring="disable" damper="disable" clampctrl="disable"/>
  </option>
  <default>
    <joint damping="0" armature="0" frictionloss="0" stiffness="0" limited="false"/>
  </default>
  <worldbody>{chain(1, r.base1, platform)}{chain(2, r.base2, "")}
  </worldbody>
  <equality>
    <connect name="loop" site1="tip2" site2="platform" solref="{sr}" solimp="{si}"/>
  </equality>
  <actuator>
    {actuator(1)}
    {actuator(2)}
  </actuator>
</mujoco>
"""


def build_model(robot: RobotDescription, **kwargs):
    """``mujoco.MjModel`` of ``robot`` (keyword arguments as for :func:`mjcf`)."""
    import mujoco

    return mujoco.MjModel.from_xml_string(mjcf(robot, **kwargs))


def qpos_from_q(q) -> np.ndarray:
    """MuJoCo qpos (relative hinge angles) from q = [theta1, phi1, theta2, phi2] (absolute)."""
    q = np.asarray(q, float)
    return np.array([q[0], q[1] - q[0], q[2], q[3] - q[2]])


def q_from_qpos(qpos) -> np.ndarray:
    """q = [theta1, phi1, theta2, phi2] (absolute, ..., 4) from qpos rows (..., 4)."""
    qp = np.asarray(qpos, float)
    out = qp.copy()
    out[..., 1] = qp[..., 0] + qp[..., 1]
    out[..., 3] = qp[..., 2] + qp[..., 3]
    return out


@dataclass
class MujocoRun:
    """A MuJoCo run sampled at ``trace_rate``: t (N,), q, qd (N, 4) absolute, tau (N, 2),
    residual (N,) = |tip2 - platform| (m), wall (s) spent stepping."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    residual: np.ndarray
    wall: float
    q_start: np.ndarray
    q_goal: np.ndarray


def simulate(
    robot: RobotDescription,
    start,
    goal,
    duration: float = 6.0,
    *,
    timestep: float = 1e-4,
    integrator: str = "RK4",
    trace_rate: float = 1000.0,
    model=None,
) -> MujocoRun:
    """The unshaped PD step start -> goal at t = 0 (continuous PD), from rest at ``start``.

    ``model``: a model from :func:`build_model` to reuse (its timestep wins). The record
    interval 1/trace_rate must be a whole number of steps.
    """
    import mujoco

    m = model if model is not None else build_model(robot, timestep=timestep, integrator=integrator)
    dt = float(m.opt.timestep)
    per = int(round(1.0 / (trace_rate * dt)))
    if per < 1 or abs(per * dt * trace_rate - 1.0) > 1e-9:
        raise ValueError(f"trace interval 1/{trace_rate:g} s is not a whole number of {dt:g} s steps")
    n_out = int(round(duration * trace_rate))
    q0 = inverse_kinematics(robot, start)
    qg = inverse_kinematics(robot, goal, near=q0)
    d = mujoco.MjData(m)
    d.qpos[:] = qpos_from_q(q0)
    d.qvel[:] = 0.0
    d.ctrl[:] = (qg[0], qg[2])
    mujoco.mj_forward(m, d)
    s1, s2 = m.site("tip2").id, m.site("platform").id
    qpos = np.empty((n_out + 1, 4))
    qvel = np.empty((n_out + 1, 4))
    res = np.empty(n_out + 1)

    def record(i):
        qpos[i] = d.qpos
        qvel[i] = d.qvel
        res[i] = np.linalg.norm(d.site_xpos[s1] - d.site_xpos[s2])

    record(0)
    w0 = time.perf_counter()
    for i in range(1, n_out + 1):
        mujoco.mj_step(m, d, nstep=per)
        record(i)
    wall = time.perf_counter() - w0
    t = np.arange(n_out + 1) / trace_rate
    # Torque of the recorded state (d.actuator_force after an RK4 step belongs to a stage).
    return MujocoRun(
        t=t,
        q=q_from_qpos(qpos),
        qd=q_from_qpos(qvel),
        tau=_pd_tau(robot, qpos, qvel, qg),
        residual=res,
        wall=wall,
        q_start=q0,
        q_goal=qg,
    )


def mass_matrix_absolute(model, q) -> np.ndarray:
    """MuJoCo's joint-space mass matrix at q (absolute angles), in absolute coordinates.

    qpos = T^-1 q with q = T qpos, so M_abs = T^-T M_rel T^-1 (compare with
    ``pkm_plant.dynamics.mass_matrix``).
    """
    import mujoco

    d = mujoco.MjData(model)
    d.qpos[:] = qpos_from_q(q)
    mujoco.mj_forward(model, d)
    M = np.zeros((model.nv, model.nv))
    if hasattr(d, "qM"):  # MuJoCo 3: mj_fullM(m, dst, qM)
        mujoco.mj_fullM(model, M, d.qM)
    else:  # MuJoCo 4: mj_fullM(m, d, dst)
        mujoco.mj_fullM(model, d, M)
    T = np.array([[1, 0, 0, 0], [1, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]], float)
    Ti = np.linalg.inv(T)
    return Ti.T @ M @ Ti


def _pd_tau(robot, qpos, qvel, qg):
    kp = np.asarray(robot.kp, float)
    kd = np.asarray(robot.kd, float)
    tmax = np.asarray(robot.tau_max, float)
    th = qpos[:, [0, 2]]
    thd = qvel[:, [0, 2]]
    return np.clip(kp * (qg[[0, 2]] - th) - kd * thd, -tmax, tmax)
