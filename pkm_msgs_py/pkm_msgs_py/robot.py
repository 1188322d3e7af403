"""Robot description of the five-bar (2-RR): parameters, presets and their validation; the
loader of every robot description (``robot.kind: planar``: :mod:`pkm_msgs_py.planar`).

The description is one frozen dataclass. It is loaded from a ROS 2 params file (the same
file the nodes take with ``--ros-args --params-file``), from a flat ``{"robot.L1": ..}``
mapping (what a node's declared parameters give), or from a preset name. Every check
names the bad key and value; the error type is :class:`RobotDescriptionError`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from pkm_msgs_py.errors import RobotDescriptionError     # defined there for pkm_msgs_py.planar too

__all__ = [
    "RobotDescription",
    "RobotDescriptionError",
    "PRESETS",
    "load_preset",
    "load_params_file",
    "load_yaml",
    "load_flat_params",
    "flat_params",
    "robot_from_params",
    "ROBOT_SECTIONS",
    "from_flat",
    "preset_path",
    "PLANAR_PRESETS",
]




def _pair(v: Any) -> tuple[float, float]:
    return (float(v[0]), float(v[1]))


def _quad(v: Any) -> tuple[float, float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]), float(v[3]))


@dataclass(frozen=True)
class RobotDescription:
    """Geometry, inertia, PD gains, limits and working mode of a planar five-bar.

    Lengths in m, masses in kg, inertias in kg m^2 (about the link's mass centre), gains
    in N m/rad and N m s/rad, torques in N m. Both chains share the link parameters.
    Coordinates q = [theta1, phi1, theta2, phi2] are absolute angles from +x.

    Joint friction (all zero by default: the ideal plant), one entry per joint in the order
    [theta1, phi1, theta2, phi2]: the base joint of chain j (its relative rotation is
    theta_j, against the ground) and the elbow of chain j (its relative rotation is
    phi_j - theta_j, between the proximal and the distal link; the reaction acts on the
    proximal link). ``friction_viscous`` in N m s/rad, ``friction_coulomb`` in N m, the
    Coulomb term smoothed as F_c tanh(w / friction_velocity_eps) (rad/s) about zero joint
    velocity w. docs/plant-effects.md has the model.
    """

    base1: tuple[float, float] = (1.0, 0.0)
    base2: tuple[float, float] = (0.5, 0.87)
    L1: float = 0.65
    L2: float = 0.70
    lc1: float = 0.325
    lc2: float = 0.35
    m1: float = 0.1
    m2: float = 0.1
    J1: float = 0.04
    J2: float = 0.12
    mp: float = 0.5
    platform_inertia: float = 0.0
    working_mode: tuple[int, int] = (-1, 1)
    home: tuple[float, float] = (0.6, 1.15)
    kp: tuple[float, float] = (50.0, 50.0)
    kd: tuple[float, float] = (1.0, 1.0)
    tau_max: tuple[float, float] = (math.inf, math.inf)
    min_parallel_sin: float = 0.05
    min_serial_sin: float = 0.05
    min_jacobian_ratio: float = 0.02
    friction_viscous: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    friction_coulomb: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    friction_velocity_eps: float = 1e-3
    name: str = field(default="custom", compare=False)

    #: ``robot.kind`` (a class attribute, not a field): PlanarDescription's is ``planar``.
    kind = "five_bar"

    def __post_init__(self) -> None:
        for key in _QUADS:              # lists and arrays (replace(friction_viscous=...)) as tuples
            v = getattr(self, key)
            if not isinstance(v, tuple):
                try:
                    object.__setattr__(self, key, tuple(float(x) for x in v))
                except (TypeError, ValueError):
                    raise RobotDescriptionError(f"robot.{key} = {v!r}: expected four numbers "
                                                "[theta1, phi1, theta2, phi2]") from None
        _validate(self)

    # ------------------------------------------------------------------ views
    @property
    def bases(self) -> np.ndarray:
        """(2, 2) array, row j = base joint of chain j+1 (m)."""
        return np.array([self.base1, self.base2], dtype=float)

    def params_array(self) -> np.ndarray:
        """The float64 parameter vector the compiled dynamics kernels take (see P_* indices)."""
        p = np.zeros(N_PARAMS)
        p[P_B1X], p[P_B1Y] = self.base1
        p[P_B2X], p[P_B2Y] = self.base2
        p[P_L1], p[P_L2], p[P_LC1], p[P_LC2] = self.L1, self.L2, self.lc1, self.lc2
        p[P_M1], p[P_M2], p[P_J1], p[P_J2] = self.m1, self.m2, self.J1, self.J2
        p[P_MP], p[P_IP] = self.mp, self.platform_inertia
        p[P_FV:P_FV + 4] = self.friction_viscous
        p[P_FC:P_FC + 4] = self.friction_coulomb
        p[P_FEPS] = self.friction_velocity_eps
        return p

    @property
    def has_friction(self) -> bool:
        """True when any joint has viscous or Coulomb friction."""
        return any(self.friction_viscous) or any(self.friction_coulomb)

    def replace(self, **changes: Any) -> "RobotDescription":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_flat(self) -> dict[str, Any]:
        """The ROS parameter mapping, e.g. ``{"robot.L1": 0.65, "control.kp": [50.0, 50.0]}``."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if f.name == "name":
                continue
            v = getattr(self, f.name)
            out[f"{_SECTION[f.name]}.{f.name}"] = list(v) if isinstance(v, tuple) else v
        return out


# Indices into params_array(): fixed so that compiled kernels can use them as constants.
P_B1X, P_B1Y, P_B2X, P_B2Y, P_L1, P_L2, P_LC1, P_LC2 = range(8)
P_M1, P_M2, P_J1, P_J2, P_MP, P_IP = range(8, 14)
# Joint friction, joints in the order [theta1, phi1, theta2, phi2] (see RobotDescription):
# viscous p[P_FV + i] (N m s/rad), Coulomb p[P_FC + i] (N m), smoothing velocity p[P_FEPS] (rad/s).
P_FV, P_FC, P_FEPS = 14, 18, 22
N_PARAMS = 23

_ROBOT_KEYS = ("base1", "base2", "L1", "L2", "lc1", "lc2", "m1", "m2", "J1", "J2", "mp",
               "platform_inertia", "working_mode", "home", "friction_viscous", "friction_coulomb",
               "friction_velocity_eps")
_CONTROL_KEYS = ("kp", "kd", "tau_max")
_LIMIT_KEYS = ("min_parallel_sin", "min_serial_sin", "min_jacobian_ratio")
_SECTION = {**{k: "robot" for k in _ROBOT_KEYS}, **{k: "control" for k in _CONTROL_KEYS},
            **{k: "limits" for k in _LIMIT_KEYS}}
_PAIRS = {"base1", "base2", "home", "kp", "kd", "tau_max", "working_mode"}
_QUADS = {"friction_viscous", "friction_coulomb"}


def _validate(r: RobotDescription) -> None:
    def bad(key: str, value: Any, why: str) -> RobotDescriptionError:
        return RobotDescriptionError(f"{_SECTION.get(key, '')}.{key} = {value!r}: {why}")

    for key in ("L1", "L2"):
        v = getattr(r, key)
        if not (math.isfinite(v) and v > 0):
            raise bad(key, v, "a link length must be a finite number > 0 m")
    for key, link in (("lc1", "L1"), ("lc2", "L2")):
        v = getattr(r, key)
        if not (math.isfinite(v) and 0 <= v <= getattr(r, link)):
            raise bad(key, v, f"the mass centre must lie on the link, 0 <= {key} <= {link}")
    for key in ("m1", "m2", "mp", "J1", "J2", "platform_inertia"):
        v = getattr(r, key)
        if not (math.isfinite(v) and v >= 0):
            raise bad(key, v, "masses and inertias must be finite and >= 0")
    if r.m1 * r.lc1**2 + r.J1 + (r.m2 + r.mp) * r.L1**2 <= 0 or r.m2 * r.lc2**2 + r.J2 + r.mp * r.L2**2 <= 0:
        raise bad("m1", r.m1, "the mass matrix would be singular (all masses and inertias zero)")
    for key in ("base1", "base2", "home"):
        v = getattr(r, key)
        if len(v) != 2 or not all(math.isfinite(x) for x in v):
            raise bad(key, v, "expected two finite numbers [x, y] in m")
    for key in ("kp", "kd"):
        v = getattr(r, key)
        if len(v) != 2 or not all(math.isfinite(x) and x >= 0 for x in v):
            raise bad(key, v, "expected two finite gains >= 0")
    if len(r.tau_max) != 2 or not all(x > 0 for x in r.tau_max) or any(math.isnan(x) for x in r.tau_max):
        raise bad("tau_max", r.tau_max, "expected two torque limits > 0 N m (.inf for none)")
    if len(r.working_mode) != 2 or any(s not in (-1, 1) for s in r.working_mode):
        raise bad("working_mode", r.working_mode, "each entry must be -1 or +1")
    for key in _QUADS:
        v = getattr(r, key)
        if len(v) != 4 or not all(math.isfinite(x) and x >= 0 for x in v):
            raise bad(key, v, "expected four finite friction coefficients >= 0 "
                      "[theta1, phi1, theta2, phi2]")
    if not (math.isfinite(r.friction_velocity_eps) and r.friction_velocity_eps > 0):
        raise bad("friction_velocity_eps", r.friction_velocity_eps,
                  "the Coulomb smoothing velocity must be a finite number > 0 rad/s")
    for key in _LIMIT_KEYS:
        v = getattr(r, key)
        if not (math.isfinite(v) and 0 <= v < 1):
            raise bad(key, v, "a singularity margin must lie in [0, 1)")
    d = math.dist(r.base1, r.base2)
    if d >= 2 * (r.L1 + r.L2):
        raise bad("base2", r.base2, f"the bases are {d:.4g} m apart; arms of reach L1 + L2 = "
                  f"{r.L1 + r.L2:.4g} m each can never meet")
    for j, b in enumerate((r.base1, r.base2), start=1):
        rr = math.dist(b, r.home)
        if not abs(r.L1 - r.L2) < rr < r.L1 + r.L2:
            raise bad("home", r.home, f"not reachable by chain {j} (distance {rr:.4g} m from its "
                      f"base, reach [{abs(r.L1 - r.L2):.4g}, {r.L1 + r.L2:.4g}] m)")


# ---------------------------------------------------------------------------- loading
PRESETS = ("paper", "3rrr", "3prr", "3rpr")
#: Presets of ``robot.kind: planar`` (pkm_msgs_py.planar.PlanarDescription).
PLANAR_PRESETS = ("3rrr", "3prr", "3rpr")


def preset_path(name: str) -> Path:
    """Path of a shipped preset's params file."""
    if name not in PRESETS:
        raise RobotDescriptionError(f"preset = {name!r}: unknown preset (known: {', '.join(PRESETS)})")
    return Path(str(resources.files("pkm_msgs_py") / "presets" / f"{name}.yaml"))


def load_preset(name: str = "paper") -> Any:
    """The robot description of a shipped preset: ``paper`` (a :class:`RobotDescription`) or
    ``3rrr``, ``3prr``, ``3rpr`` (a :class:`pkm_msgs_py.planar.PlanarDescription`)."""
    return load_params_file(preset_path(name), name=name)


def _ros_parameters(doc: Any, source: str) -> dict[str, Any]:
    """The ``ros__parameters`` mapping of a params file (any node key), or the document itself."""
    if not isinstance(doc, dict):
        raise RobotDescriptionError(f"{source}: expected a YAML mapping, got {type(doc).__name__}")
    for node_key, body in doc.items():
        if isinstance(body, dict) and "ros__parameters" in body:
            params = body["ros__parameters"]
            if not isinstance(params, dict):
                raise RobotDescriptionError(f"{source}: {node_key}.ros__parameters is not a mapping")
            return params
    return doc


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def load_yaml(path: str | Path, label: str, error: type[Exception] = ValueError) -> Any:
    """The YAML document of a file; ``error`` with one line ``LABEL: ...`` if it cannot be read
    or is not YAML (the params files here, campaign specs)."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise error(f"{label}: cannot read ({exc.strerror or exc})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f"{label}: not valid YAML ({str(exc).splitlines()[0]})") from None


#: The sections of a params file that describe the robot (the rest are node settings).
ROBOT_SECTIONS = ("robot", "control", "limits")


def flat_params(doc: Any, source: str) -> dict[str, Any]:
    """Every parameter of a params file's YAML document as dotted keys (``{"robot.L1": 0.65, ..}``);
    ``source`` names the file in an error."""
    return _flatten(_ros_parameters(doc, source))


def load_flat_params(path: str | Path) -> dict[str, Any]:
    """Every parameter of a ROS 2 params file as dotted keys (``{"robot.L1": 0.65, ..}``)."""
    return flat_params(load_yaml(path, f"params file {str(path)!r}", RobotDescriptionError), str(path))


def robot_from_params(flat: Mapping[str, Any], name: str = "custom",
                      ignore_unknown_sections: bool = True) -> Any:
    """The robot description of a params file's parameters (:func:`flat_params`): its
    :data:`ROBOT_SECTIONS` (with ``ignore_unknown_sections``, the other sections are left to the
    nodes), as :func:`load_params_file` reads it."""
    if ignore_unknown_sections:
        flat = {k: v for k, v in flat.items() if k.split(".", 1)[0] in ROBOT_SECTIONS}
    return from_flat(flat, name=name)


def load_params_file(path: str | Path, name: str | None = None,
                     ignore_unknown_sections: bool = True) -> Any:
    """Read a robot description from a ROS 2 params file.

    Only the ``robot``, ``control`` and ``limits`` sections are read; other top-level
    sections (node settings such as ``shaper.*``, the plant's ``sensor.*``) are left to
    the nodes when ``ignore_unknown_sections`` is true. Missing keys take the ``paper``
    preset's value. ``robot.kind: planar`` gives a :class:`pkm_msgs_py.planar.PlanarDescription`
    (its keys all required but friction and limits); ``kind: five_bar`` or none the five-bar.
    """
    path = Path(path)
    return robot_from_params(load_flat_params(path), name or path.stem, ignore_unknown_sections)


def from_flat(flat: Mapping[str, Any], name: str = "custom") -> Any:
    """Build from dotted keys (``robot.L1``, ``control.kp`` ...); unknown keys are an error.

    ``robot.kind``: ``five_bar`` (or absent) the five-bar's :class:`RobotDescription`,
    ``planar`` a :class:`pkm_msgs_py.planar.PlanarDescription`."""
    kind = flat.get("robot.kind", "five_bar")
    if kind == "planar":
        from pkm_msgs_py.planar import planar_from_flat

        return planar_from_flat(flat, name=name)
    if kind != "five_bar":
        raise RobotDescriptionError(f"robot.kind = {kind!r}: expected five_bar or planar")
    flat = {k: v for k, v in flat.items() if k != "robot.kind"}
    kwargs: dict[str, Any] = {}
    for key, value in flat.items():
        section, _, short = key.partition(".")
        if _SECTION.get(short) != section:
            raise RobotDescriptionError(
                f"{key} = {value!r}: unknown parameter (known: "
                + ", ".join(f"{_SECTION[k]}.{k}" for k in _SECTION) + ")")
        try:
            if short == "working_mode":
                if len(value) != 2 or any(float(s) != int(s) for s in value):
                    raise ValueError
                kwargs[short] = (int(value[0]), int(value[1]))
            elif short in _PAIRS:
                if isinstance(value, (str, bytes)) or len(value) != 2:
                    raise ValueError
                kwargs[short] = _pair(value)
            elif short in _QUADS:
                if isinstance(value, (str, bytes)) or len(value) != 4:
                    raise ValueError
                kwargs[short] = _quad(value)
            else:
                if isinstance(value, (bool, str, list, tuple, dict)) or value is None:
                    raise ValueError
                kwargs[short] = float(value)
        except (TypeError, ValueError):
            want = ("a list of two numbers" if short in _PAIRS else
                    "a list of four numbers [theta1, phi1, theta2, phi2]" if short in _QUADS else "a number")
            raise RobotDescriptionError(f"{key} = {value!r}: expected {want}") from None
    return RobotDescription(name=name, **kwargs)
