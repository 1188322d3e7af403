"""An independent MuJoCo model of any planar parallel manipulator, generated from its description.

What it is
----------
A test helper (``import planar_mujoco`` from a test in ``tests/``, like ``rosutil``) that reads a
planar robot description (the ``robot: kind: planar`` section of a params file: chains of R and P
joints, bodies with mass, mass centre and inertia, a platform, working modes; ``control: kp, kd``)
and builds a MuJoCo model of it, so the project's own planar model can be checked against a
simulator that shares no kinematics or dynamics code with it:

* :func:`load_description` -- the description (a YAML file, its ROS-parameter form, or dicts) as a
  plain, validated dict;
* :func:`build_model` / :func:`mjcf` -- the MJCF and the ``mujoco.MjModel``;
* :func:`inverse_kinematics` -- each chain's joint values for a platform pose (closed form for the
  two-joint sub-chains RR, PR, RP that reach the platform joint; Newton otherwise);
* :func:`simulate_step` -- the unshaped PD step between two poses (continuous PD, RK4, 1 kHz
  output); :func:`simulate` -- the same from any state (e.g. free motion for energy checks);
* :func:`poles` -- the closed-loop modes at rest at a pose, by central finite differences of
  MuJoCo's continuous dynamics (``mj_forward``), the loop-closure poles dropped.

How independent it is
---------------------
It imports nothing from the project (no ``pkm_*``, no ``bringup_scripts``): only numpy, PyYAML
and MuJoCo. Its own code is the description's geometry (forward kinematics of a chain, the
closed-form inverse kinematics, the MJCF layout); MuJoCo derives the mass matrix, the bias forces
and the loop-closure forces from bodies, joints and equality constraints. It was validated against
the independent reference of the three public presets (``tests/data/reference/planar``: a
constrained-Lagrangian DAE by other authors) in ``tests/test_planar_mujoco_reference.py``.

Model (as the reference built its MuJoCo model)
-----------------------------------------------
* One kinematic tree per chain, in the description's relative joint coordinates (qpos = joint
  values, qpos0 = 0): body k of a chain carries joint k (R: a hinge about z at the body origin;
  P: a slide along the parent's x axis, the body origin moving with it); body 0 sits at ``base``
  turned by ``base_angle``; body k+1 sits at ``lengths[k]`` along body k's x axis. The mass
  centre is at ``com[k]`` on the body's x axis, the inertia about it is ``inertias[k]``.
* dof 3: chain 1 carries the platform (its last joint is the platform hinge, at ``attach`` in the
  platform frame; the platform body frame is the platform frame, its origin the mass centre). The
  other chains stop at their last joint's point (site ``tip_<chain>``), closed on the platform
  site at their ``attach`` by a ``connect`` equality (a point coincidence = that revolute).
  dof 2: the platform is a point mass welded at chain 1's tip (its ``inertia``, if any, turns
  with chain 1's last body); the other chains' tips are connected to it.
* The ``connect`` equalities are stiff: solref (2e-4, 1), solimp (0.9999, 0.9999, 0.001, 0.5, 2).
  MuJoCo's default softness is off by ~5e-3 on these moves. Newton solver, tolerance 1e-14;
  RK4 at 1e-4 s.
* PD: a ``general`` actuator on each chain's actuated joint, force Kp ctrl - Kp q - Kd qdot
  with ctrl = the goal's actuated value (the continuous PD law at every RK4 stage). A finite
  ``control.tau_max`` becomes the actuator's force range.
* Viscous joint friction (``robot.friction_viscous``, one per joint, chain by chain): joint
  ``damping``; on the platform revolute of a closing chain (no MuJoCo joint) a fixed tendon
  with the relative angle as its length and that damping. Coulomb friction is NOT modelled
  (MuJoCo's ``frictionloss`` is a constraint, not the project's smoothed tanh law): a non-zero
  ``robot.friction_coulomb`` is refused.
* Horizontal plane: no gravity, no contacts, no limits, springs or armature.

Joint names are ``<chain>_j<k>`` (``c1_j0``, ...: every physical joint, chain by chain); R values
in rad, P values in m.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = [
    "STIFF_SOLREF",
    "STIFF_SOLIMP",
    "DescriptionError",
    "load_description",
    "joint_names",
    "chain_frames",
    "inverse_kinematics",
    "mjcf",
    "build_model",
    "qpos_from_joints",
    "joints_from_qpos",
    "platform_pose",
    "connect_residual",
    "simulate",
    "simulate_step",
    "state_matrix",
    "poles",
]

STIFF_SOLREF = (2e-4, 1.0)
STIFF_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)
TINY_INERTIA = 1e-12  # kg m^2: MuJoCo wants a positive inertia on every moving body
POLE_CUTOFF = 1000.0  # rad/s: |s| above this is a loop-closure (constraint) pole, dropped
_BODY_KEYS = ("lengths", "com", "masses", "inertias")


class DescriptionError(ValueError):
    """A planar description this helper cannot build (the message names the key)."""


# --------------------------------------------------------------------------------------------
# The description
# --------------------------------------------------------------------------------------------

def _floats(value, key: str, n: int | None = None) -> list[float]:
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError):
        raise DescriptionError(f"{key}: expected a list of numbers, got {value!r}") from None
    if n is not None and len(out) != n:
        raise DescriptionError(f"{key}: expected {n} values, got {len(out)} ({value!r})")
    if not all(math.isfinite(v) or key.endswith("tau_max") for v in out):
        raise DescriptionError(f"{key}: not finite: {value!r}")
    return out


def load_description(src: str | Path | Mapping[str, Any]) -> dict:
    """The planar description ``src`` as a validated plain dict.

    ``src``: a YAML file (path), or its parsed content: the ROS-parameter form
    (``/**: ros__parameters: {robot, control}``), ``{robot, control}``, or an already loaded
    description (returned as is).

    Returns a dict with ``dof``; ``chains`` (a list of dicts: ``name``, ``joints``, ``actuated``,
    ``base``, ``base_angle``, ``lengths``, ``com``, ``masses``, ``inertias``, ``attach``,
    ``working_mode``); ``platform`` (``mass``, ``inertia``); ``home``; ``kp``, ``kd``,
    ``tau_max`` (per actuator); ``viscous`` (per joint, chain by chain).

    Raises :class:`DescriptionError` (a ``ValueError``) naming the key.
    """
    if isinstance(src, Mapping) and src.get("_planar_mujoco"):
        return dict(src)
    if isinstance(src, (str, Path)):
        import yaml

        with open(src, encoding="utf-8") as fh:
            src = yaml.safe_load(fh)
    if not isinstance(src, Mapping):
        raise DescriptionError(f"description: expected a mapping, got {type(src).__name__}")
    if "robot" not in src:  # ROS-parameter form: {node pattern: {ros__parameters: {...}}}
        for v in src.values():
            if isinstance(v, Mapping) and "ros__parameters" in v:
                src = v["ros__parameters"]
                break
    robot = src.get("robot")
    if not isinstance(robot, Mapping):
        raise DescriptionError("robot: missing (expected the robot section of a params file)")
    control = src.get("control") or {}
    if robot.get("kind") != "planar":
        raise DescriptionError(f"robot.kind: expected 'planar', got {robot.get('kind')!r}")
    dof = robot.get("dof")
    if dof not in (2, 3):
        raise DescriptionError(f"robot.dof: expected 2 or 3, got {dof!r}")
    names = robot.get("chains")
    if not isinstance(names, (list, tuple)) or len(names) < 2:
        raise DescriptionError(f"robot.chains: expected a list of at least 2 chain names, got {names!r}")
    if len(names) != dof:
        raise DescriptionError(f"robot.chains: {len(names)} chains for dof {dof} (one actuator per chain)")
    chains = []
    for name in names:
        sec = robot.get(name)
        key = f"robot.{name}"
        if not isinstance(sec, Mapping):
            raise DescriptionError(f"{key}: missing chain section")
        joints = sec.get("joints")
        if not isinstance(joints, (list, tuple)) or not joints or any(j not in ("R", "P") for j in joints):
            raise DescriptionError(f"{key}.joints: expected a list of 'R' / 'P', got {joints!r}")
        n_bodies = len(joints) - 1 if dof == 3 else len(joints)
        if dof == 3 and joints[-1] != "R":
            raise DescriptionError(f"{key}.joints: a dof-3 chain must end in a revolute on the platform")
        if n_bodies < 1:
            raise DescriptionError(f"{key}.joints: no body between base and platform")
        ch = {"name": str(name), "joints": list(joints)}
        for bk in _BODY_KEYS:
            if bk not in sec:
                raise DescriptionError(f"{key}.{bk}: missing")
            ch[bk] = _floats(sec[bk], f"{key}.{bk}", n_bodies)
        if any(m <= 0 for m in ch["masses"]):
            raise DescriptionError(f"{key}.masses: every body needs a positive mass, got {ch['masses']}")
        if any(i < 0 for i in ch["inertias"]):
            raise DescriptionError(f"{key}.inertias: negative inertia {ch['inertias']}")
        a = sec.get("actuated")
        if not isinstance(a, int) or not 0 <= a < len(joints):
            raise DescriptionError(f"{key}.actuated: index {a!r} out of range 0..{len(joints) - 1}")
        ch["actuated"] = a
        ch["base"] = _floats(sec.get("base"), f"{key}.base", 2)
        ch["base_angle"] = float(sec.get("base_angle", 0.0))
        ch["attach"] = _floats(sec.get("attach", [0.0, 0.0]), f"{key}.attach", 2)
        if dof == 2 and any(ch["attach"]):
            raise DescriptionError(f"{key}.attach: a dof-2 platform is a point, expected [0, 0], got "
                                   f"{ch['attach']}")
        wm = sec.get("working_mode", 1)
        if wm not in (1, -1):
            raise DescriptionError(f"{key}.working_mode: expected +1 or -1, got {wm!r}")
        ch["working_mode"] = int(wm)
        chains.append(ch)
    # Mobility: chain 1 moves the platform freely, each other chain closes on it.
    closure = 3 if dof == 3 else 2
    mobility = len(chains[0]["joints"]) + sum(len(c["joints"]) - closure for c in chains[1:])
    if mobility != dof:
        raise DescriptionError(f"robot.chains: the joints give {mobility} degrees of freedom, not dof {dof}")
    for c in chains[1:]:
        if dof == 3 and c["actuated"] == len(c["joints"]) - 1:
            raise DescriptionError(f"robot.{c['name']}.actuated: the platform revolute of a closing chain "
                                   "cannot be actuated here")
    plat = robot.get("platform") or {}
    if "mass" not in plat:
        raise DescriptionError("robot.platform.mass: missing")
    platform = {"mass": float(plat["mass"]), "inertia": float(plat.get("inertia", 0.0))}
    if platform["mass"] <= 0 or platform["inertia"] < 0:
        raise DescriptionError(f"robot.platform: mass must be > 0 and inertia >= 0, got {dict(plat)}")
    home = _floats(robot.get("home", [0.0] * dof), "robot.home", dof)
    n = len(chains)
    kp = _floats(control.get("kp", []), "control.kp", n)
    kd = _floats(control.get("kd", []), "control.kd", n)
    tau_max = _floats(control.get("tau_max", [math.inf] * n), "control.tau_max", n)
    n_joints = sum(len(c["joints"]) for c in chains)
    viscous = _floats(robot.get("friction_viscous", [0.0] * n_joints), "robot.friction_viscous", n_joints)
    coulomb = _floats(robot.get("friction_coulomb", [0.0] * n_joints), "robot.friction_coulomb", n_joints)
    if any(coulomb):
        raise DescriptionError("robot.friction_coulomb: Coulomb friction is not modelled by planar_mujoco "
                               f"(MuJoCo's frictionloss is another law), got {coulomb}")
    return {"_planar_mujoco": True, "dof": dof, "chains": chains, "platform": platform, "home": home,
            "kp": kp, "kd": kd, "tau_max": tau_max, "viscous": viscous}


def joint_names(desc) -> list[str]:
    """Every physical joint, chain by chain: ``<chain>_j<k>``."""
    desc = load_description(desc)
    return [f"{c['name']}_j{k}" for c in desc["chains"] for k in range(len(c["joints"]))]


# --------------------------------------------------------------------------------------------
# Geometry of the description (forward and inverse kinematics of a chain)
# --------------------------------------------------------------------------------------------

def _u(a: float) -> np.ndarray:
    return np.array([math.cos(a), math.sin(a)])


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def chain_frames(ch: dict, q) -> tuple[list[tuple[np.ndarray, float]], np.ndarray, float]:
    """Body frames of a chain at joint values ``q`` (its bodies' joints).

    Returns ``(frames, end, angle)``: ``frames[k] = (origin, angle)`` of body k, ``end`` the
    point at ``lengths[-1]`` along the last body (the next joint, or the tip) and the last
    body's angle.
    """
    pos = np.asarray(ch["base"], float)
    ang = ch["base_angle"]
    frames = []
    for k, L in enumerate(ch["lengths"]):
        if ch["joints"][k] == "R":
            ang = ang + q[k]
            origin = pos
        else:
            origin = pos + q[k] * _u(ang)
        frames.append((origin, ang))
        pos = origin + L * _u(ang)
    return frames, pos, ang


def _closed_form(ch: dict, target: np.ndarray) -> np.ndarray | None:
    """Closed-form IK of a two-body sub-chain reaching ``target`` with its end (or None)."""
    kinds = "".join(ch["joints"][:2])
    if len(ch["lengths"]) != 2 or kinds not in ("RR", "PR", "RP"):
        return None
    (L0, L1), s, g = ch["lengths"], ch["working_mode"], ch["base_angle"]
    w = target - np.asarray(ch["base"], float)
    r = math.hypot(w[0], w[1])
    name = ch["name"]
    if kinds == "RR":
        c = (L0 * L0 + r * r - L1 * L1) / (2 * L0 * r) if L0 > 0 and r > 0 else math.inf
        if abs(c) > 1:
            raise DescriptionError(f"robot.{name}: cannot reach {target.tolist()} (|cos| = {abs(c):.6g} > 1)")
        a0 = math.atan2(w[1], w[0]) + s * math.acos(c)  # s = +1: elbow left of base -> target
        elbow = np.asarray(ch["base"], float) + L0 * _u(a0)
        a1 = math.atan2(*(target - elbow)[::-1])
        return np.array([_wrap(a0 - g), _wrap(a1 - a0)])
    if kinds == "PR":
        u = _u(g)
        along, h = float(u @ w), float(u[0] * w[1] - u[1] * w[0])
        if abs(h) > L1:
            raise DescriptionError(f"robot.{name}: cannot reach {target.tolist()} (distance {abs(h):.6g} "
                                   f"from the rail > link {L1:.6g})")
        slide = along + s * math.sqrt(L1 * L1 - h * h)  # s = +1: beyond the foot, in +u
        S = np.asarray(ch["base"], float) + slide * u
        a1 = math.atan2(*(target - S)[::-1])
        return np.array([slide - L0, _wrap(a1 - g)])
    # RP: the leg points at the target (s = -1: the other way, a negative extension)
    a0 = math.atan2(w[1], w[0]) + (0.0 if s > 0 else math.pi)
    return np.array([_wrap(a0 - g), s * r - L0 - L1])


def _newton(ch: dict, target: np.ndarray, guess, tol: float = 1e-13, iters: int = 100) -> np.ndarray:
    """Gauss-Newton (pseudo-inverse, numerical Jacobian) IK of a sub-chain reaching ``target``."""
    q = np.array(guess, float)
    h = 1e-7
    for _ in range(iters):
        r = chain_frames(ch, q)[1] - target
        if np.linalg.norm(r) < tol:
            return q
        J = np.empty((2, q.size))
        for k in range(q.size):
            dq = np.zeros(q.size)
            dq[k] = h
            J[:, k] = (chain_frames(ch, q + dq)[1] - chain_frames(ch, q - dq)[1]) / (2 * h)
        q = q - np.linalg.pinv(J) @ r
    raise DescriptionError(f"robot.{ch['name']}: Newton IK did not reach {target.tolist()} "
                           f"(residual {np.linalg.norm(r):.3g} m)")


def inverse_kinematics(desc, pose, *, near: list | None = None, method: str = "auto") -> list[np.ndarray]:
    """Joint values of every chain (one array per chain, all its joints) at platform ``pose``.

    ``pose``: (x, y, phi) for dof 3, (x, y) for dof 2. Each chain's bodies are solved for the
    point where the chain meets the platform (closed form for RR / PR / RP sub-chains in the
    chain's working mode, ``method='newton'`` or any other sub-chain: Newton from ``near`` or
    zeros); a dof-3 chain's last (platform) revolute takes phi minus its last body's angle.
    Revolute values are wrapped to [-pi, pi), or unwrapped to within pi of ``near``.
    """
    desc = load_description(desc)
    pose = np.asarray(pose, float)
    dof = desc["dof"]
    if pose.shape != (dof,):
        raise DescriptionError(f"pose: expected {dof} values, got {pose.tolist()}")
    phi = pose[2] if dof == 3 else 0.0
    out = []
    for i, ch in enumerate(desc["chains"]):
        c = np.asarray(ch["attach"], float)
        rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
        target = pose[:2] + (rot @ c if dof == 3 else 0.0)
        nb = len(ch["lengths"])
        qb = None if method == "newton" else _closed_form(ch, target)
        if qb is None:
            guess = near[i][:nb] if near is not None else np.full(nb, 0.1)
            qb = _newton(ch, target, guess)
        res = np.linalg.norm(chain_frames(ch, qb)[1] - target)
        if res > 1e-10:
            raise DescriptionError(f"robot.{ch['name']}: IK residual {res:.3g} m at pose {pose.tolist()}")
        q = list(qb)
        if dof == 3:
            q.append(_wrap(phi - chain_frames(ch, qb)[2]))
        q = np.array(q, float)
        isR = np.array([j == "R" for j in ch["joints"]])
        if near is not None:
            ref = np.asarray(near[i], float)
            q[isR] = ref[isR] + _wrap(q[isR] - ref[isR])
        out.append(q)
    return out


# --------------------------------------------------------------------------------------------
# The MuJoCo model
# --------------------------------------------------------------------------------------------

def _f(x: float) -> str:
    return repr(float(x))


def _mj_joints(desc: dict) -> list[tuple[int, int]]:
    """(chain index, joint index) of every MuJoCo joint, in qpos order."""
    out = []
    for i, ch in enumerate(desc["chains"]):
        n = len(ch["joints"])
        if desc["dof"] == 3 and i > 0:
            n -= 1  # the platform revolute is the connect equality
        out.extend((i, k) for k in range(n))
    return out


def mjcf(desc, *, timestep: float = 1e-4, integrator: str = "RK4", solref=STIFF_SOLREF,
         solimp=STIFF_SOLIMP, kp=None, kd=None) -> str:
    """MJCF text of the robot ``desc`` (see the module docstring). ``kp``, ``kd`` override the
    description's gains (per actuator)."""
    desc = load_description(desc)
    dof, chains = desc["dof"], desc["chains"]
    kp = desc["kp"] if kp is None else list(kp)
    kd = desc["kd"] if kd is None else list(kd)
    visc = iter(desc["viscous"])
    damping: dict[str, float] = {}
    tendon_damping: dict[int, float] = {}
    for i, ch in enumerate(chains):
        for k in range(len(ch["joints"])):
            b = next(visc)
            if dof == 3 and i > 0 and k == len(ch["joints"]) - 1:
                tendon_damping[i] = b
            else:
                damping[f"{ch['name']}_j{k}"] = b

    def inertial(pos: float, mass: float, izz: float) -> str:
        izz = _f(max(izz, TINY_INERTIA))  # only Izz acts (hinges about z); Ixx = Iyy = Izz
        return f'<inertial pos="{_f(pos)} 0 0" mass="{_f(mass)}" diaginertia="{izz} {izz} {izz}"/>'

    def joint(name: str, kind: str, pos: str = "0 0 0") -> str:
        typ, axis = ("hinge", "0 0 1") if kind == "R" else ("slide", "1 0 0")
        return f'<joint name="{name}" type="{typ}" axis="{axis}" pos="{pos}" damping="{_f(damping[name])}"/>'

    def platform_xml(parent_len: float, ch0: dict) -> str:
        pm, pi = desc["platform"]["mass"], desc["platform"]["inertia"]
        sites = "".join(f'<site name="pc_{c["name"]}" pos="{_f(c["attach"][0])} {_f(c["attach"][1])} 0" '
                        'size="0.005"/>' for c in chains)
        if dof == 2:
            return (f'<body name="platform" pos="{_f(parent_len)} 0 0">{inertial(0.0, pm, pi)}'
                    f'<site name="pc" pos="0 0 0" size="0.005"/></body>')
        cx, cy = ch0["attach"]
        name = f"{ch0['name']}_j{len(ch0['joints']) - 1}"
        return (f'<body name="platform" pos="{_f(parent_len - cx)} {_f(-cy)} 0">'
                f'{joint(name, "R", f"{_f(cx)} {_f(cy)} 0")}{inertial(0.0, pm, pi)}{sites}</body>')

    def chain_xml(i: int, ch: dict) -> str:
        nb = len(ch["lengths"])
        xml = ""
        for k in reversed(range(nb)):
            pos = (f'{_f(ch["base"][0])} {_f(ch["base"][1])} 0' if k == 0
                   else f'{_f(ch["lengths"][k - 1])} 0 0')
            euler = f' euler="0 0 {_f(ch["base_angle"])}"' if k == 0 else ""
            inner = xml
            if k == nb - 1:
                end = ch["lengths"][k]
                inner = (platform_xml(end, ch) if i == 0
                         else f'<site name="tip_{ch["name"]}" pos="{_f(end)} 0 0" size="0.005"/>')
            jname = f"{ch['name']}_j{k}"
            xml = (f'<body name="{ch["name"]}_b{k}" pos="{pos}"{euler}>'
                   f'{joint(jname, ch["joints"][k])}'
                   f'{inertial(ch["com"][k], ch["masses"][k], ch["inertias"][k])}{inner}</body>')
        return xml

    sr = " ".join(_f(v) for v in solref)
    si = " ".join(_f(v) for v in solimp)
    connects = "".join(
        f'<connect name="loop_{c["name"]}" site1="tip_{c["name"]}" '
        f'site2="{"pc_" + c["name"] if dof == 3 else "pc"}" solref="{sr}" solimp="{si}"/>'
        for c in chains[1:])
    tendons = ""
    for i, b in tendon_damping.items():
        if b == 0.0:
            continue
        coef = [(f"{c['name']}_j{k}", sign) for sign, c in ((1, chains[0]), (-1, chains[i]))
                for k in range(len(c["joints"]) - (1 if sign < 0 else 0)) if c["joints"][k] == "R"]
        body = "".join(f'<joint joint="{j}" coef="{s}"/>' for j, s in coef)
        tendons += f'<fixed name="platform_{chains[i]["name"]}" damping="{_f(b)}">{body}</fixed>'
    acts = ""
    for i, ch in enumerate(chains):
        tmax = desc["tau_max"][i]
        limit = (f' forcelimited="true" forcerange="{_f(-tmax)} {_f(tmax)}"' if math.isfinite(tmax)
                 else ' forcelimited="false"')
        acts += (f'<general name="pd_{ch["name"]}" joint="{ch["name"]}_j{ch["actuated"]}" ctrllimited="false"'
                 f'{limit} gaintype="fixed" gainprm="{_f(kp[i])}" biastype="affine" '
                 f'biasprm="0 {_f(-kp[i])} {_f(-kd[i])}"/>')
    return f"""<mujoco model="planar_dof{dof}">
  <compiler angle="radian" inertiafromgeom="false" autolimits="false"/>
  <option timestep="{_f(timestep)}" integrator="{integrator}" gravity="0 0 0" solver="Newton"
          tolerance="1e-14" iterations="200" ls_iterations="100">
    <flag contact="disable" gravity="disable" frictionloss="disable" limit="disable"
          spring="disable" clampctrl="disable" energy="enable"/>
  </option>
  <default><joint armature="0" frictionloss="0" stiffness="0" limited="false"/></default>
  <worldbody>{"".join(chain_xml(i, c) for i, c in enumerate(chains))}</worldbody>
  <equality>{connects}</equality>
  <tendon>{tendons}</tendon>
  <actuator>{acts}</actuator>
</mujoco>
"""


def build_model(desc, **kwargs):
    """``mujoco.MjModel`` of the robot ``desc`` (keyword arguments as for :func:`mjcf`)."""
    import mujoco

    return mujoco.MjModel.from_xml_string(mjcf(desc, **kwargs))


def qpos_from_joints(desc, q_chains) -> np.ndarray:
    """MuJoCo qpos from per-chain joint values (as :func:`inverse_kinematics` gives them)."""
    desc = load_description(desc)
    return np.array([q_chains[i][k] for i, k in _mj_joints(desc)], float)


def joints_from_qpos(desc, qpos) -> np.ndarray:
    """Every physical joint's value (..., n_joints), chain by chain, from qpos rows (..., nq).

    A closing chain's platform revolute (dof 3) is phi minus its last body's angle, both sums
    of revolute values: continuous, never wrapped.
    """
    desc = load_description(desc)
    qpos = np.asarray(qpos, float)
    col = {jk: n for n, jk in enumerate(_mj_joints(desc))}
    chains = desc["chains"]
    phi = _phi(desc, qpos) if desc["dof"] == 3 else None
    cols = []
    for i, ch in enumerate(chains):
        for k in range(len(ch["joints"])):
            if (i, k) in col:
                cols.append(qpos[..., col[(i, k)]])
            else:  # dof 3, closing chain's platform revolute
                ang = ch["base_angle"] + sum(qpos[..., col[(i, j)]] for j in range(k)
                                             if ch["joints"][j] == "R")
                cols.append(phi - ang)
    return np.stack(cols, axis=-1)


def _phi(desc: dict, qpos: np.ndarray):
    ch = desc["chains"][0]
    return ch["base_angle"] + sum(qpos[..., k] for k in range(len(ch["joints"])) if ch["joints"][k] == "R")


def _kinematics_rows(desc: dict, model, qpos) -> tuple[np.ndarray, np.ndarray]:
    """(platform body (x, y), largest loop-closure gap) per qpos row, after ``mj_kinematics``."""
    import mujoco

    d = mujoco.MjData(model)
    bid = model.body("platform").id
    pairs = [(model.site(f"tip_{c['name']}").id,
              model.site(f"pc_{c['name']}" if desc["dof"] == 3 else "pc").id) for c in desc["chains"][1:]]
    xy = np.empty((len(qpos), 2))
    gap = np.empty(len(qpos))
    for n, row in enumerate(qpos):
        d.qpos[:] = row
        mujoco.mj_kinematics(model, d)
        xy[n] = d.xpos[bid][:2]
        gap[n] = max(np.linalg.norm(d.site_xpos[a] - d.site_xpos[b]) for a, b in pairs)
    return xy, gap


def platform_pose(desc, model, qpos) -> np.ndarray:
    """Platform pose rows (N, dof) from qpos rows: (x, y) of the platform body after
    ``mj_kinematics`` and, for dof 3, phi as the sum of chain 1's revolute values (continuous
    along a trace; equal to the pose's angle modulo 2 pi)."""
    desc = load_description(desc)
    qpos = np.atleast_2d(np.asarray(qpos, float))
    xy = _kinematics_rows(desc, model, qpos)[0]
    return xy if desc["dof"] == 2 else np.column_stack([xy, _phi(desc, qpos)])


def connect_residual(desc, model, qpos) -> np.ndarray:
    """max over the loop closures of |tip - platform joint| (m), per qpos row (N,)."""
    desc = load_description(desc)
    return _kinematics_rows(desc, model, np.atleast_2d(np.asarray(qpos, float)))[1]


# --------------------------------------------------------------------------------------------
# Simulation and poles
# --------------------------------------------------------------------------------------------

def simulate(model, qpos0, qvel0, ctrl, T: float = 4.0, *, rate: float = 1000.0,
             energy: bool = True) -> dict:
    """Integrate ``model`` from (qpos0, qvel0) with constant ``ctrl`` for ``T`` s.

    Returns a dict: ``t`` (N,), ``qpos``, ``qvel`` (N, nq) every 1/rate s, ``energy`` (N,)
    (kinetic + potential of each recorded state, MuJoCo's ``d.energy``; None unless
    ``energy``), ``wall_s`` (stepping only).
    """
    import mujoco

    dt = float(model.opt.timestep)
    per = int(round(1.0 / (rate * dt)))
    if per < 1 or abs(per * dt * rate - 1.0) > 1e-9:
        raise ValueError(f"output interval 1/{rate:g} s is not a whole number of {dt:g} s steps")
    n_out = int(round(T * rate))
    d = mujoco.MjData(model)
    d.qpos[:] = qpos0
    d.qvel[:] = qvel0
    d.ctrl[:] = ctrl
    mujoco.mj_forward(model, d)
    qpos = np.empty((n_out + 1, model.nq))
    qvel = np.empty((n_out + 1, model.nv))
    qpos[0], qvel[0] = d.qpos, d.qvel
    w0 = time.perf_counter()
    for n in range(1, n_out + 1):
        mujoco.mj_step(model, d, nstep=per)
        qpos[n], qvel[n] = d.qpos, d.qvel
    wall = time.perf_counter() - w0
    E = None
    if energy:  # d.energy after an RK4 step belongs to a stage: evaluate each recorded state
        E = np.empty(n_out + 1)
        for n in range(n_out + 1):
            d.qpos[:], d.qvel[:] = qpos[n], qvel[n]
            mujoco.mj_forward(model, d)
            E[n] = d.energy.sum()
    return {"t": np.arange(n_out + 1) / rate, "qpos": qpos, "qvel": qvel, "energy": E, "wall_s": wall}


def _actuated_values(desc: dict, q_chains) -> np.ndarray:
    return np.array([q_chains[i][c["actuated"]] for i, c in enumerate(desc["chains"])])


def simulate_step(desc, pose0, pose1, T: float = 4.0, dt: float = 1e-4, *, rate: float = 1000.0,
                  model=None) -> dict:
    """The unshaped PD step: at rest at IK(pose0), the reference jumps to IK(pose1) at t = 0.

    Returns a dict: ``t`` (N,); ``joint_names``; ``joints`` {name: (N,)} and ``q`` (N, n_joints)
    in that order (rad / m); ``pose`` (N, dof) and ``x``, ``y`` (, ``phi``); ``residual`` (N,)
    the largest loop-closure gap (m); ``qa_start``, ``qa_goal``; ``wall_s`` (stepping).
    ``model``: one from :func:`build_model` to reuse (its timestep wins over ``dt``).
    """
    desc = load_description(desc)
    m = model if model is not None else build_model(desc, timestep=dt)
    q0 = inverse_kinematics(desc, pose0)
    q1 = inverse_kinematics(desc, pose1, near=q0)
    qa1 = _actuated_values(desc, q1)
    run = simulate(m, qpos_from_joints(desc, q0), np.zeros(m.nv), qa1, T, rate=rate, energy=False)
    names = joint_names(desc)
    q = joints_from_qpos(desc, run["qpos"])
    xy, gap = _kinematics_rows(desc, m, run["qpos"])
    pose = xy if desc["dof"] == 2 else np.column_stack([xy, _phi(desc, run["qpos"])])
    # Sums of revolute values are angles modulo 2 pi: start them at the IK's values.
    isR = np.array([j == "R" for c in desc["chains"] for j in c["joints"]])
    q[:, isR] += 2 * np.pi * np.round((np.concatenate(q0)[isR] - q[0, isR]) / (2 * np.pi))
    if desc["dof"] == 3:
        pose[:, 2] += 2 * np.pi * np.round((float(pose0[2]) - pose[0, 2]) / (2 * np.pi))
    out = {"t": run["t"], "joint_names": names, "joints": {n: q[:, j] for j, n in enumerate(names)}, "q": q,
           "pose": pose, "x": pose[:, 0], "y": pose[:, 1],
           "residual": gap,
           "qa_start": _actuated_values(desc, q0), "qa_goal": qa1, "wall_s": run["wall_s"]}
    if desc["dof"] == 3:
        out["phi"] = pose[:, 2]
    return out


def state_matrix(desc, pose, *, eps: float = 1e-6, model=None) -> np.ndarray:
    """Continuous closed-loop state matrix d(qvel, qacc)/d(qpos, qvel) at rest at IK(pose)
    (ctrl = the actuated values there), by central differences of ``mj_forward``."""
    import mujoco

    desc = load_description(desc)
    m = model if model is not None else build_model(desc)
    q = inverse_kinematics(desc, pose)
    qpos0 = qpos_from_joints(desc, q)
    d = mujoco.MjData(m)
    d.ctrl[:] = _actuated_values(desc, q)
    nv = m.nv

    def qacc(qpos, qvel):
        d.qpos[:], d.qvel[:] = qpos, qvel
        d.qacc_warmstart[:] = 0.0
        mujoco.mj_forward(m, d)
        return d.qacc.copy()

    A = np.zeros((2 * nv, 2 * nv))
    A[:nv, nv:] = np.eye(nv)
    z = np.zeros(nv)
    for k in range(nv):
        e = np.zeros(nv)
        e[k] = eps
        A[nv:, k] = (qacc(qpos0 + e, z) - qacc(qpos0 - e, z)) / (2 * eps)
        A[nv:, nv + k] = (qacc(qpos0, e) - qacc(qpos0, -e)) / (2 * eps)
    return A


def poles(desc, pose, *, eps: float = 1e-6, cutoff: float = POLE_CUTOFF,
          model=None) -> list[tuple[float, float]]:
    """The closed-loop modes at rest at ``pose``: [(f_hz, zeta)] sorted by f, one per task
    coordinate (f = |s| / 2 pi, zeta = -Re s / |s|; an overdamped real pair s1, s2 as
    f = sqrt(s1 s2) / 2 pi, zeta = -(s1 + s2) / (2 sqrt(s1 s2))). Eigenvalues with
    |s| > ``cutoff`` rad/s are the stiff loop closures' and are dropped."""
    desc = load_description(desc)
    s = np.linalg.eigvals(state_matrix(desc, pose, eps=eps, model=model))
    s = s[np.abs(s) < cutoff]
    if len(s) != 2 * desc["dof"]:
        raise RuntimeError(f"{len(s)} eigenvalues below {cutoff:g} rad/s, expected {2 * desc['dof']}: {s}")
    modes = [(abs(v) / (2 * math.pi), -v.real / abs(v)) for v in s if v.imag > 1e-9 * abs(v)]
    real = np.sort(s[np.abs(s.imag) <= 1e-9 * np.abs(s)].real)
    for a, b in zip(real[::2], real[1::2]):
        wn = math.sqrt(a * b)
        modes.append((wn / (2 * math.pi), -(a + b) / (2 * wn)))
    return sorted(modes)
