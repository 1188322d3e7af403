"""Description of any planar parallel manipulator (``robot.kind: planar``): chains of R and P
joints from the ground to a platform, one actuated joint per chain.

A chain is data (:class:`ChainSpec`): its joints base to platform, which one is actuated, where
its first joint sits, and one body per joint (the platform's joint excepted for ``dof: 3``) with
its length, mass centre, mass and inertia. Body k is carried by joint k: a revolute turns it
about the joint, a prismatic joint slides it by the joint value along the rail (the previous
body's x axis, or ``base_angle`` for the first joint) and keeps its orientation. The body frame's
origin is the joint for R, the slid point for P; the next joint sits at ``lengths[k]`` along the
body's x axis, the mass centre at ``com[k]``.

* ``dof: 2``: a platform point (x, y) where the chains' tips meet (two chains of two joints);
  the platform's mass rides on chain 1's tip, its inertia on chain 1's last body (the five-bar's
  convention).
* ``dof: 3``: a rigid platform (x, y, phi), three chains of three joints, each ending in a
  revolute on the platform at ``attach`` (platform frame, whose origin is the platform's mass
  centre).

Joint values are relative (a revolute's angle against the body before it, a prismatic joint's
travel); friction coefficients and sensor settings come one per joint, chain by chain, in the
order of ``chains`` and ``joints``. Every check names the key and the value
(:class:`pkm_msgs_py.errors.RobotDescriptionError`, also ``pkm_msgs_py.robot``'s). The five-bar's
own description (``pkm_msgs_py.robot.RobotDescription``) converts with :func:`five_bar_as_planar`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from pkm_msgs_py.errors import RobotDescriptionError

__all__ = ["ChainSpec", "PlanarDescription", "planar_from_flat", "five_bar_as_planar", "chain_reach",
           "CHAIN_KEYS",
           "unreachable_reason"]

CHAIN_KEYS = ("joints", "actuated", "base", "base_angle", "lengths", "com", "masses", "inertias", "attach",
              "working_mode", "travel")
_ROBOT_KEYS = ("kind", "dof", "chains", "platform.mass", "platform.inertia", "home", "friction_viscous",
               "friction_coulomb", "friction_velocity_eps")
_CONTROL_KEYS = ("kp", "kd", "tau_max")
_LIMIT_KEYS = ("min_type2_ratio", "min_type1")


def _error(msg: str) -> Exception:
    return RobotDescriptionError(msg)


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class ChainSpec:
    """One chain, base to platform (lengths in m, angles in rad, masses in kg, inertias in kg m^2
    about the body's mass centre). ``travel``: (min, max) of each P joint's value, in the order of
    its P joints (m; unbounded by default)."""

    name: str
    joints: tuple[str, ...]
    actuated: int
    base: tuple[float, float]
    base_angle: float
    lengths: tuple[float, ...]
    com: tuple[float, ...]
    masses: tuple[float, ...]
    inertias: tuple[float, ...]
    attach: tuple[float, float] = (0.0, 0.0)
    working_mode: int = 1
    travel: tuple[tuple[float, float], ...] = ()

    @property
    def kinds(self) -> str:
        """The chain's type as a word, e.g. ``RRR``, ``PRR``."""
        return "".join(self.joints)

    def joint_names(self) -> list[str]:
        """``<chain>_<k><R|P>`` for each joint, e.g. ``c1_0R``."""
        return [f"{self.name}_{k}{j}" for k, j in enumerate(self.joints)]

    def p_travel(self, k: int) -> tuple[float, float]:
        """(min, max) of joint k (a P joint)."""
        i = [m for m, j in enumerate(self.joints) if j == "P"].index(k)
        return self.travel[i] if i < len(self.travel) else (-math.inf, math.inf)


@dataclass(frozen=True)
class PlanarDescription:
    """A planar parallel manipulator (``robot.kind: planar``); see the module docstring.

    Gains (``kp``, ``kd``, ``tau_max``) one per chain's actuated joint: N m/rad, N m s/rad, N m for
    a revolute, N/m, N s/m, N for a prismatic joint. ``home``: (x, y) or (x, y, phi) (m, rad).
    Friction one value per joint chain by chain (viscous N m s/rad or N s/m, Coulomb N m or N,
    smoothed as F_c tanh(w / friction_velocity_eps)). Limits: goals need the type-2 measure
    (sigma ratio of the homogenised A) above ``min_type2_ratio`` and every chain's normalised
    |b_i| above ``min_type1``.
    """

    dof: int
    chains: tuple[ChainSpec, ...]
    platform_mass: float
    platform_inertia: float
    home: tuple[float, ...]
    kp: tuple[float, ...]
    kd: tuple[float, ...]
    tau_max: tuple[float, ...] = ()
    friction_viscous: tuple[float, ...] = ()
    friction_coulomb: tuple[float, ...] = ()
    friction_velocity_eps: float = 1e-3
    min_type2_ratio: float = 0.05
    min_type1: float = 0.05
    name: str = field(default="custom", compare=False)

    kind = "planar"

    def __post_init__(self) -> None:
        nj = sum(len(c.joints) for c in self.chains)
        if not self.tau_max:
            object.__setattr__(self, "tau_max", (math.inf,) * len(self.chains))
        for key in ("friction_viscous", "friction_coulomb"):
            if not getattr(self, key):
                object.__setattr__(self, key, (0.0,) * nj)
        _validate(self)

    # ------------------------------------------------------------------ views
    @property
    def n_joints(self) -> int:
        return sum(len(c.joints) for c in self.chains)

    @property
    def joint_names(self) -> list[str]:
        """Every joint, chain by chain (the order of friction, sensors and joint_states)."""
        return [n for c in self.chains for n in c.joint_names()]

    @property
    def actuated_names(self) -> list[str]:
        return [c.joint_names()[c.actuated] for c in self.chains]

    @property
    def actuated_kinds(self) -> str:
        """R or P per actuated joint (its units: rad / m)."""
        return "".join(c.joints[c.actuated] for c in self.chains)

    @property
    def platform_radius(self) -> float:
        """Largest distance of a platform joint from the platform frame's origin (m): the length
        that homogenises the platform's rotation in the type-2 measure (1 for ``dof: 2``)."""
        r = max(math.hypot(*c.attach) for c in self.chains)
        return r if self.dof == 3 and r > 0 else 1.0

    @property
    def has_friction(self) -> bool:
        return any(self.friction_viscous) or any(self.friction_coulomb)

    def replace(self, **changes: Any) -> "PlanarDescription":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def replace_chain(self, index: int, **changes: Any) -> "PlanarDescription":
        """A copy with chain ``index``'s fields changed (validated again)."""
        chains = list(self.chains)
        chains[index] = dataclasses.replace(chains[index], **changes)
        return self.replace(chains=tuple(chains))

    def to_flat(self) -> dict[str, Any]:
        """The ROS parameter mapping (``robot.c1.joints``, ``control.kp`` ...)."""
        out: dict[str, Any] = {"robot.kind": "planar", "robot.dof": self.dof,
                               "robot.chains": [c.name for c in self.chains]}
        for c in self.chains:
            for key in CHAIN_KEYS:
                v = getattr(c, key)
                if key == "travel":
                    if not v:
                        continue
                    v = [list(t) for t in v]
                out[f"robot.{c.name}.{key}"] = list(v) if isinstance(v, tuple) else v
        out.update({"robot.platform.mass": self.platform_mass,
                    "robot.platform.inertia": self.platform_inertia,
                    "robot.home": list(self.home), "robot.friction_viscous": list(self.friction_viscous),
                    "robot.friction_coulomb": list(self.friction_coulomb),
                    "robot.friction_velocity_eps": self.friction_velocity_eps,
                    "control.kp": list(self.kp), "control.kd": list(self.kd),
                    "control.tau_max": list(self.tau_max),
                    "limits.min_type2_ratio": self.min_type2_ratio, "limits.min_type1": self.min_type1})
        return out


def chain_reach(c: ChainSpec, dof: int) -> tuple[str, float, float]:
    """(type, a, b) of the chain's first two joints, which place its platform joint:

    * ``RR``: the platform joint lies at distance in [|a - b|, a + b] from the base (a, b the two
      bodies' lengths);
    * ``PR``: within b of the rail (a: the slider body's length, added to the travel);
    * ``RP``: anywhere; a the fixed length along the leg (both bodies' lengths).
    """
    kinds = "".join(c.joints[:2])
    L0, L1 = c.lengths[0], c.lengths[1]
    if kinds == "RR":
        return kinds, L0, L1
    if kinds == "PR":
        return kinds, L0, L1
    return kinds, L0 + L1, 0.0


# ------------------------------------------------------------------------------ validation
def _validate(d: PlanarDescription) -> None:
    def bad(key: str, value: Any, why: str) -> Exception:
        return _error(f"{key} = {value!r}: {why}")

    if d.dof not in (2, 3):
        raise bad("robot.dof", d.dof, "expected 2 (a platform point) or 3 (a rigid platform)")
    names = [c.name for c in d.chains]
    if len(d.chains) != d.dof:
        raise bad("robot.chains", names, f"a fully actuated dof-{d.dof} robot has {d.dof} chains "
                  "(one actuated joint each)")
    if len(set(names)) != len(names):
        raise bad("robot.chains", names, "chain names must be distinct")
    nj_chain = d.dof      # dof 2: two joints to the meeting point; dof 3: two + the platform's R
    for c in d.chains:
        k = f"robot.{c.name}"
        if len(c.joints) != nj_chain or any(j not in ("R", "P") for j in c.joints):
            raise bad(f"{k}.joints", list(c.joints), f"expected {nj_chain} joints, each R or P, base to "
                      "platform"
                      + (" (the last, on the platform, an R)" if d.dof == 3 else ""))
        if d.dof == 3 and c.joints[-1] != "R":
            raise bad(f"{k}.joints", list(c.joints), "a chain ends in a revolute on the platform (dof 3)")
        if c.joints[0] == "P" and c.joints[1] == "P":
            raise bad(f"{k}.joints", list(c.joints), "two prismatic joints in a row slide along one line "
                      "(a P joint's rail is the previous body's x axis)")
        last = len(c.joints) - (2 if d.dof == 3 else 1)
        if not (isinstance(c.actuated, int) and 0 <= c.actuated <= last):
            raise bad(f"{k}.actuated", c.actuated, f"index of the actuated joint out of range 0..{last}"
                      + (" (the platform joint cannot be actuated)" if d.dof == 3 else ""))
        for key in ("base", "attach"):
            v = getattr(c, key)
            if len(v) != 2 or not all(_finite(x) for x in v):
                raise bad(f"{k}.{key}", list(v), "expected two finite numbers [x, y] in m")
        if d.dof == 2 and any(c.attach):
            raise bad(f"{k}.attach", list(c.attach), "a dof-2 platform is a point: attach must be [0, 0]")
        if not _finite(c.base_angle):
            raise bad(f"{k}.base_angle", c.base_angle, "expected a finite angle in rad")
        nb = 2
        for key in ("lengths", "com", "masses", "inertias"):
            v = getattr(c, key)
            if len(v) != nb:
                raise bad(f"{k}.{key}", list(v), f"expected {nb} values, one per body ({c.kinds}: "
                          f"{nb} bodies{' before the platform' if d.dof == 3 else ''})")
            if not all(_finite(x) for x in v):
                raise bad(f"{k}.{key}", list(v), "expected finite numbers")
        if any(x < 0 for x in c.lengths):
            raise bad(f"{k}.lengths", list(c.lengths), "lengths must be >= 0 m")
        if any(x < 0 for x in c.masses) or any(x < 0 for x in c.inertias):
            raise bad(f"{k}.masses" if any(x < 0 for x in c.masses) else f"{k}.inertias",
                      list(c.masses if any(x < 0 for x in c.masses) else c.inertias),
                      "masses and inertias must be >= 0")
        if c.working_mode not in (-1, 1):
            raise bad(f"{k}.working_mode", c.working_mode, "expected -1 or +1")
        n_p = c.joints.count("P")
        if len(c.travel) > n_p:
            raise bad(f"{k}.travel", [list(t) for t in c.travel], f"expected at most {n_p} [min, max] pairs, "
                      "one per P joint")
        for t in c.travel:
            if len(t) != 2 or any(not (isinstance(x, (int, float)) and not math.isnan(x)) for x in t):
                raise bad(f"{k}.travel", [list(t) for t in c.travel], "expected [min, max] pairs in m")
            if not t[1] > t[0]:
                raise bad(f"{k}.travel", [list(t) for t in c.travel], "a P joint's rail of zero length "
                          "(max must exceed min)")
        kinds, a, b = chain_reach(c, d.dof)
        if kinds == "RR" and a == 0 and b == 0:
            raise bad(f"{k}.lengths", list(c.lengths), "an RR chain of zero length cannot move its tip")
        if kinds == "PR" and b == 0:
            raise bad(f"{k}.lengths", list(c.lengths),
                      "a PR chain needs a link of length > 0 to leave its rail")
    for key, v in (("robot.platform.mass", d.platform_mass), ("robot.platform.inertia", d.platform_inertia)):
        if not (_finite(v) and v >= 0):
            raise bad(key, v, "masses and inertias must be finite and >= 0")
    if len(d.home) != d.dof or not all(_finite(x) for x in d.home):
        raise bad("robot.home", list(d.home), f"expected {d.dof} finite numbers "
                  + ("[x, y] in m" if d.dof == 2 else "[x, y, phi] in m, m, rad"))
    n = len(d.chains)
    for key in ("kp", "kd"):
        v = getattr(d, key)
        if len(v) != n:
            raise bad(f"control.{key}", list(v), f"expected {n} gains, one per chain's actuated joint")
        if not all(_finite(x) and x >= 0 for x in v):
            raise bad(f"control.{key}", list(v), "gains must be finite and >= 0")
    if len(d.tau_max) != n or not all(isinstance(x, (int, float)) and x > 0 for x in d.tau_max):
        raise bad("control.tau_max", list(d.tau_max), f"expected {n} effort limits > 0 (.inf for none)")
    nj = d.n_joints
    for key in ("friction_viscous", "friction_coulomb"):
        v = getattr(d, key)
        if len(v) != nj or not all(_finite(x) and x >= 0 for x in v):
            raise bad(f"robot.{key}", list(v), f"expected {nj} finite coefficients >= 0, one per joint "
                      f"chain by chain ({', '.join(d.joint_names)})")
    if not (_finite(d.friction_velocity_eps) and d.friction_velocity_eps > 0):
        raise bad("robot.friction_velocity_eps", d.friction_velocity_eps,
                  "the Coulomb smoothing velocity must be a finite number > 0")
    for key in _LIMIT_KEYS:
        v = getattr(d, key)
        if not (_finite(v) and 0 <= v < 1):
            raise bad(f"limits.{key}", v, "a singularity margin must lie in [0, 1)")
    # home: every chain reaches its platform joint there (and stays on its rails)
    x, y = d.home[0], d.home[1]
    phi = d.home[2] if d.dof == 3 else 0.0
    cph, sph = math.cos(phi), math.sin(phi)
    for c in d.chains:
        cx = x + cph * c.attach[0] - sph * c.attach[1]
        cy = y + sph * c.attach[0] + cph * c.attach[1]
        why = unreachable_reason(c, d.dof, cx, cy)
        if why:
            raise bad("robot.home", list(d.home), f"chain {c.name} cannot reach its platform joint "
                      f"({cx:.6g}, {cy:.6g}): {why}")


def unreachable_reason(c: ChainSpec, dof: int, cx: float, cy: float) -> str:
    """Why chain c cannot put its platform joint at (cx, cy) in its working mode ('' if it can)."""
    kinds, a, b = chain_reach(c, dof)
    dx, dy = cx - c.base[0], cy - c.base[1]
    if kinds == "RR":
        r = math.hypot(dx, dy)
        if not abs(a - b) <= r <= a + b:
            return f"distance {r:.6g} m from its base, reach [{abs(a - b):.6g}, {a + b:.6g}] m"
        return ""
    ux, uy = math.cos(c.base_angle), math.sin(c.base_angle)
    if kinds == "PR":
        dist = abs(-uy * dx + ux * dy)
        if dist > b:
            return f"{dist:.6g} m from its rail, link {b:.6g} m"
        s = ux * dx + uy * dy + c.working_mode * math.sqrt(max(b * b - dist * dist, 0.0)) - a
        lo, hi = c.p_travel(0)
        if not lo <= s <= hi:
            return f"slider at {s:.6g} m, travel [{lo:.6g}, {hi:.6g}] m"
        return ""
    r = math.hypot(dx, dy)
    rho = c.working_mode * r - a
    lo, hi = c.p_travel(1)
    if not lo <= rho <= hi:
        return f"leg travel {rho:.6g} m, travel [{lo:.6g}, {hi:.6g}] m"
    return ""


# ------------------------------------------------------------------------------ loading
def _numbers(key: str, v: Any, n: int | None = None, what: str = "numbers") -> tuple[float, ...]:
    if isinstance(v, (str, bytes, dict)) or not isinstance(v, Sequence) or (n is not None and len(v) != n):
        count = f"{n} " if n is not None else ""
        raise _error(f"{key} = {v!r}: expected a list of {count}{what}")
    try:
        if any(isinstance(x, (bool, str)) for x in v):
            raise ValueError
        return tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise _error(f"{key} = {v!r}: expected a list of {what}") from None


def _number(key: str, v: Any) -> float:
    if isinstance(v, (bool, str, list, tuple, dict)) or v is None:
        raise _error(f"{key} = {v!r}: expected a number")
    try:
        return float(v)
    except (TypeError, ValueError):
        raise _error(f"{key} = {v!r}: expected a number") from None


def _integer(key: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or float(v) != int(v):
        raise _error(f"{key} = {v!r}: expected an integer")
    return int(v)


def planar_from_flat(flat: Mapping[str, Any], name: str = "custom") -> PlanarDescription:
    """Build from dotted keys (``robot.kind``, ``robot.c1.joints``, ``control.kp`` ...) of a
    params file's ``robot``, ``control`` and ``limits`` sections; unknown keys are an error."""
    flat = dict(flat)
    chains_v = flat.pop("robot.chains", None)
    if chains_v is None:
        raise _error("robot.chains: missing (the names of the chain sections, in order)")
    if isinstance(chains_v, (str, bytes)) or not isinstance(chains_v, Sequence) or \
            not all(isinstance(c, str) and c for c in chains_v):
        raise _error(f"robot.chains = {chains_v!r}: expected a list of chain section names")
    if "robot.dof" not in flat:
        raise _error("robot.dof: missing (2: a platform point, 3: a rigid platform)")
    dof = _integer("robot.dof", flat.pop("robot.dof"))
    kind = flat.pop("robot.kind", "planar")
    if kind != "planar":
        raise _error(f"robot.kind = {kind!r}: expected 'planar' here")
    chains = []
    for cname in chains_v:
        pre = f"robot.{cname}."
        sec = {k[len(pre):]: flat.pop(k) for k in [k for k in flat if k.startswith(pre)]}
        if not sec:
            raise _error(f"robot.{cname}: missing chain section (robot.chains names it)")
        for key in ("joints", "actuated", "base", "lengths", "com", "masses", "inertias"):
            if key not in sec:
                raise _error(f"robot.{cname}.{key}: missing (every chain needs "
                             "joints, actuated, base, lengths, com, masses, inertias)")
        unknown = sorted(set(sec) - set(CHAIN_KEYS))
        if unknown:
            raise _error(f"robot.{cname}.{unknown[0]} = {sec[unknown[0]]!r}: unknown chain key (known: "
                         + ", ".join(CHAIN_KEYS) + ")")
        joints = sec["joints"]
        if isinstance(joints, (str, bytes)) or not isinstance(joints, Sequence) or \
                not all(isinstance(j, str) for j in joints):
            raise _error(f"robot.{cname}.joints = {joints!r}: expected a list of R and P")
        travel: tuple[tuple[float, float], ...] = ()
        if "travel" in sec:
            tv = sec["travel"]
            if isinstance(tv, Sequence) and len(tv) == 2 and all(isinstance(x, (int, float)) for x in tv):
                tv = [tv]
            if isinstance(tv, (str, bytes)) or not isinstance(tv, Sequence):
                raise _error(f"robot.{cname}.travel = {tv!r}: expected [min, max] pairs in m, "
                             "one per P joint")
            travel = tuple(_numbers(f"robot.{cname}.travel", t, 2) for t in tv)    # type: ignore[misc]
        chains.append(ChainSpec(
            name=cname, joints=tuple(str(j).upper() for j in joints),
            actuated=_integer(f"robot.{cname}.actuated", sec["actuated"]),
            base=_numbers(f"robot.{cname}.base", sec["base"], 2),                # type: ignore[arg-type]
            base_angle=_number(f"robot.{cname}.base_angle", sec.get("base_angle", 0.0)),
            lengths=_numbers(f"robot.{cname}.lengths", sec["lengths"]),
            com=_numbers(f"robot.{cname}.com", sec["com"]),
            masses=_numbers(f"robot.{cname}.masses", sec["masses"]),
            inertias=_numbers(f"robot.{cname}.inertias", sec["inertias"]),
            attach=_numbers(f"robot.{cname}.attach", sec.get("attach", [0.0, 0.0]), 2),  # type: ignore[arg-type]
            working_mode=_integer(f"robot.{cname}.working_mode", sec.get("working_mode", 1)),
            travel=travel))
    if "robot.platform.mass" not in flat:
        raise _error("robot.platform: missing body (the platform's mass and inertia: platform: "
                     "{mass: .., inertia: ..})")
    kw: dict[str, Any] = {
        "platform_mass": _number("robot.platform.mass", flat.pop("robot.platform.mass")),
        "platform_inertia": _number("robot.platform.inertia", flat.pop("robot.platform.inertia", 0.0))}
    if "robot.home" not in flat:
        raise _error("robot.home: missing (the platform's initial pose)")
    kw["home"] = _numbers("robot.home", flat.pop("robot.home"))
    for key in ("kp", "kd"):
        if f"control.{key}" not in flat:
            raise _error(f"control.{key}: missing (one gain per chain's actuated joint)")
        kw[key] = _numbers(f"control.{key}", flat.pop(f"control.{key}"))
    if "control.tau_max" in flat:
        kw["tau_max"] = _numbers("control.tau_max", flat.pop("control.tau_max"))
    for key in ("friction_viscous", "friction_coulomb"):
        if f"robot.{key}" in flat:
            kw[key] = _numbers(f"robot.{key}", flat.pop(f"robot.{key}"))
    if "robot.friction_velocity_eps" in flat:
        kw["friction_velocity_eps"] = _number("robot.friction_velocity_eps",
                                              flat.pop("robot.friction_velocity_eps"))
    for key in _LIMIT_KEYS:
        if f"limits.{key}" in flat:
            kw[key] = _number(f"limits.{key}", flat.pop(f"limits.{key}"))
    if flat:
        key = sorted(flat)[0]
        sec = key.split(".")
        if len(sec) == 3 and sec[0] == "robot" and sec[1] != "platform":
            raise _error(f"robot.{sec[1]}: a chain section that robot.chains = {list(chains_v)!r} "
                         "does not list")
        raise _error(f"{key} = {flat[key]!r}: unknown parameter of a planar robot (known: robot."
                     + ", robot.".join(_ROBOT_KEYS) + ", robot.<chain>.{" + ", ".join(CHAIN_KEYS)
                     + "}, control."
                     + ", control.".join(_CONTROL_KEYS) + ", limits." + ", limits.".join(_LIMIT_KEYS) + ")")
    return PlanarDescription(dof=dof, chains=tuple(chains), name=name, **kw)


def five_bar_as_planar(robot: Any, name: str | None = None) -> PlanarDescription:
    """The five-bar (``pkm_msgs_py.robot.RobotDescription``) as ``kind: planar``: dof 2, chains
    [R, R] actuated at the base, the platform a point mass at the tips (its inertia on chain 1's
    distal link, as the five-bar's ``platform_inertia``). Same coordinates, same results."""
    chains = tuple(ChainSpec(name=f"c{j + 1}", joints=("R", "R"), actuated=0, base=tuple(b), base_angle=0.0,
                             lengths=(robot.L1, robot.L2), com=(robot.lc1, robot.lc2),
                             masses=(robot.m1, robot.m2), inertias=(robot.J1, robot.J2),
                             working_mode=int(robot.working_mode[j]))
                   for j, b in enumerate((robot.base1, robot.base2)))
    return PlanarDescription(dof=2, chains=chains, platform_mass=robot.mp,
                             platform_inertia=robot.platform_inertia,
                             home=tuple(robot.home), kp=tuple(robot.kp), kd=tuple(robot.kd),
                             tau_max=tuple(robot.tau_max), friction_viscous=tuple(robot.friction_viscous),
                             friction_coulomb=tuple(robot.friction_coulomb),
                             friction_velocity_eps=robot.friction_velocity_eps,
                             name=name or f"{robot.name}-planar")
