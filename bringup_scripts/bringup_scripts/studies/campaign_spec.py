"""The YAML of a user-defined campaign (``pkm campaign run SPEC.yaml``) and its scenarios.

A spec says what varies and how (docs/campaigns.md has the reference and an example)::

    name: showcase
    seed: 12                  # every draw of scenario i comes from SeedSequence(seed).spawn(...)[i]
    scenarios: 5000           # robots x moves drawn; each runs the unshaped step and every design
    robot:
      preset: paper           # or params: FILE (relative to the spec)
      design_model: nominal   # shapers designed on the nominal robot; sampled: on the drawn robot
    parameters:               # any scalar (or pair) key of a params file: robot.*, control.*, limits.*
      robot.J1: {uniform: [-0.2, 0.2], relative: true}     # J1 x (1 + U(-0.2, 0.2))
      robot.mp: {uniform: [0.3, 0.8]}                      # kg
      control.kp: {normal: [50, 2]}                        # N m/rad, both joints
    moves:                    # one of
      random: {distance: [0.05, 0.3], margins: {parallel_sin: 0.2, serial_sin: 0.1, jacobian_ratio: 0.1}}
      # choice: [A, B, C, {start: [0.5, 0.5], goal: [0.55, 0.7]}]
    designs: [zv/all/mean, zv/all/refined]                 # family/modes/design[/profile]
    timing: {control_rate: continuous, integrator: rk4, dt: 0.001, duration: 4.0}

Distributions: ``uniform: [low, high]``, ``normal: [mean, std]``, ``choice: [v, ...]``,
``value: v``; ``relative: true`` makes the draw x a relative deviation (value = nominal
(1 + x)). A list key (``control.kp``, ``robot.friction_viscous``) gets the same draw on every
entry, or one draw per entry with ``independent: true``. Random moves start
uniformly in a box (default: the bounding box of the two chains' common reach), go a uniform
distance in a uniform direction, and are kept only if every one of ``points`` samples of
the line is reachable, in one assembly mode and at least ``margins`` away from the
singularities (measured on the drawn robot; the margins default to, and may not be below,
the robot's own ``limits.*``).

Every check happens before any run: an unknown key, an empty range, a move out of reach, a
drawn robot that is not a robot, each is one :class:`SpecError` line naming the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bringup_scripts.studies.campaign_common import SpecError
from bringup_scripts.studies.engine import fingerprint_of, item_rng
from pkm_msgs_py.robot import (RobotDescription, RobotDescriptionError, from_flat, load_params_file,
                               load_preset)

__all__ = ["SpecError", "Distribution", "RandomMoves", "NamedMove", "CampaignSpec", "load_spec", "parse_spec",
           "expand", "design_label", "TRAJECTORY_NAMES", "DEFAULT_TIMING"]

TOP_KEYS = ("name", "seed", "scenarios", "robot", "parameters", "moves", "designs", "timing")
ROBOT_KEYS = ("preset", "params", "design_model")
DESIGN_MODELS = ("nominal", "sampled")
DIST_KINDS = ("uniform", "normal", "choice", "value")
RANDOM_KEYS = ("distance", "margins", "box", "points")
#: Spec margin name -> the robot's limit it may not go below.
MARGINS = {"parallel_sin": "min_parallel_sin", "serial_sin": "min_serial_sin",
           "jacobian_ratio": "min_jacobian_ratio"}
TIMING_KEYS = ("control_rate", "integrator", "dt", "duration")
DEFAULT_TIMING = {"control_rate": "continuous", "integrator": "rk4", "dt": 1e-3, "duration": 4.0}
INTEGRATORS = ("ode3", "rk4", "adaptive")
DESIGN_KEYS = ("shaper", "modes", "design", "profile")
#: The paper's trajectories A, B, C (bringup_scripts.simulation.trajectories.TRAJECTORIES).
TRAJECTORY_NAMES = ("A", "B", "C")
MAX_SCENARIOS = 10_000_000
#: Random moves: candidates drawn per batch, batches before a scenario's draw is given up.
MOVE_BATCH = 8
MOVE_BATCHES = 1200
#: Keys whose change moves the workspace (a named move is then checked on every drawn robot).
GEOMETRY_KEYS = ("robot.base1", "robot.base2", "robot.L1", "robot.L2", "robot.working_mode",
                 "limits.min_parallel_sin", "limits.min_serial_sin", "limits.min_jacobian_ratio")


# ----------------------------------------------------------------------------- small parsers
def _mapping(v: Any, key: str, known: tuple[str, ...]) -> dict:
    if not isinstance(v, dict):
        raise SpecError(f"{key}: expected a mapping, got {type(v).__name__} {v!r}")
    for k in v:
        if k not in known:
            raise SpecError(f"{key}.{k}: unknown key (known: {', '.join(known)})" if key else
                            f"{k}: unknown key (known: {', '.join(known)})")
    return v


def _number(v: Any, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise SpecError(f"{key} = {v!r}: expected a finite number")
    return float(v)


def _integer(v: Any, key: str, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise SpecError(f"{key} = {v!r}: expected an integer {lo}..{hi}")
    return int(v)


def _range(v: Any, key: str) -> tuple[float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise SpecError(f"{key} = {v!r}: expected [low, high]")
    lo, hi = _number(v[0], f"{key}[0]"), _number(v[1], f"{key}[1]")
    if not lo < hi:
        raise SpecError(f"{key} = {[lo, hi]}: empty range (expected low < high; a fixed value is value: X)")
    return lo, hi


def _point(v: Any, key: str) -> tuple[float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise SpecError(f"{key} = {v!r}: expected a point [x, y] in m")
    return _number(v[0], f"{key}[0]"), _number(v[1], f"{key}[1]")


# ----------------------------------------------------------------------------- distributions
@dataclass(frozen=True)
class Distribution:
    """How one robot parameter is drawn: kind (uniform, normal, choice, value) and its args."""

    key: str
    kind: str
    args: tuple
    relative: bool = False
    independent: bool = False     # a vector key: one draw per entry instead of one for all

    def draw(self, rng: np.random.Generator, nominal: Any) -> Any:
        """The parameter's value for one scenario (a float, or a list for a vector key)."""
        if not isinstance(nominal, (list, tuple)):
            return self._one(rng, nominal)
        if self.independent:
            return [self._one(rng, v) for v in nominal]
        x = self._sample(rng)
        if self.relative:
            return [float(v) * (1.0 + x) for v in nominal]
        return list(x) if isinstance(x, (list, tuple)) else [x] * len(nominal)

    def _sample(self, rng: np.random.Generator) -> Any:
        if self.kind == "uniform":
            return float(rng.uniform(*self.args))
        if self.kind == "normal":
            return float(rng.normal(*self.args))
        if self.kind == "choice":
            return self.args[int(rng.integers(len(self.args)))]
        return self.args[0]

    def _one(self, rng: np.random.Generator, nominal: Any) -> Any:
        x = self._sample(rng)
        return float(nominal) * (1.0 + x) if self.relative else x


def _distribution(key: str, v: Any, nominal: Any) -> Distribution:
    where = f"parameters.{key}"
    v = _mapping(v, where, DIST_KINDS + ("relative", "independent"))
    kinds = [k for k in DIST_KINDS if k in v]
    if len(kinds) != 1:
        raise SpecError(f"{where}: give exactly one of {', '.join(DIST_KINDS)} (got {kinds or 'none'})")
    kind = kinds[0]
    relative = v.get("relative", False)
    if not isinstance(relative, bool):
        raise SpecError(f"{where}.relative = {relative!r}: expected true or false")
    pair = isinstance(nominal, (list, tuple))
    size = len(nominal) if pair else 1
    independent = v.get("independent", False)
    if not isinstance(independent, bool):
        raise SpecError(f"{where}.independent = {independent!r}: expected true or false")
    if independent and not pair:
        raise SpecError(f"{where}.independent: {key} is a single number (independent draws are per entry "
                        "of a list key)")
    if relative and isinstance(nominal, str):
        raise SpecError(f"{where}.relative: {key} is not a number")
    arg = v[kind]
    if kind == "uniform":
        args: tuple = _range(arg, f"{where}.uniform")
    elif kind == "normal":
        if not isinstance(arg, (list, tuple)) or len(arg) != 2:
            raise SpecError(f"{where}.normal = {arg!r}: expected [mean, std]")
        mean, std = _number(arg[0], f"{where}.normal[0]"), _number(arg[1], f"{where}.normal[1]")
        if not std > 0:
            raise SpecError(f"{where}.normal = {[mean, std]}: empty range (std must be > 0; a fixed value is "
                            "value: X)")
        args = (mean, std)
    elif kind == "choice":
        if not isinstance(arg, (list, tuple)) or not arg:
            raise SpecError(f"{where}.choice = {arg!r}: empty choice (expected a non-empty list)")
        vals = []
        for k, c in enumerate(arg):
            if pair and isinstance(c, (list, tuple)) and not relative and not independent:
                if len(c) != size:
                    raise SpecError(f"{where}.choice[{k}] = {c!r}: expected a number or a list of {size}")
                vals.append([_number(c[j], f"{where}.choice[{k}][{j}]") for j in range(size)])
            else:
                vals.append(_number(c, f"{where}.choice[{k}]"))
        args = tuple(vals)
    else:
        c = arg
        if pair and isinstance(c, (list, tuple)) and not relative and len(c) == size:
            args = ([_number(c[j], f"{where}.value[{j}]") for j in range(size)],)
        else:
            args = (_number(c, f"{where}.value"),)
    return Distribution(key, kind, args, relative, independent)


# ----------------------------------------------------------------------------- moves
@dataclass(frozen=True)
class NamedMove:
    """A move given by name (A, B, C) or by its two points."""

    label: str
    start: tuple[float, float]
    goal: tuple[float, float]


@dataclass(frozen=True)
class RandomMoves:
    """Random straight moves over the workspace, kept at ``margins`` from the singularities."""

    distance: tuple[float, float]
    margins: dict
    box: tuple[tuple[float, float], tuple[float, float]] | None = None
    points: int = 41

    def reach_box(self, robot: RobotDescription) -> tuple[np.ndarray, np.ndarray]:
        """The box starts are drawn in: the spec's, else around the chains' common reach."""
        if self.box is not None:
            return np.asarray(self.box[0], float), np.asarray(self.box[1], float)
        r = robot.L1 + robot.L2
        b = robot.bases
        return b.max(axis=0) - r, b.min(axis=0) + r

    def draw(self, robot: RobotDescription, rng: np.random.Generator) -> tuple[list, list] | None:
        """(start, goal) of one move on ``robot``, or None if no candidate meets the margins."""
        from pkm_plant.kinematics import inverse_kinematics_many
        from pkm_plant.singularity import measures_many

        lo, hi = self.reach_box(robot)
        frac = np.linspace(0.0, 1.0, self.points)
        for _ in range(MOVE_BATCHES):
            s = rng.uniform(lo, hi, size=(MOVE_BATCH, 2))
            ang = rng.uniform(0.0, 2 * math.pi, size=MOVE_BATCH)
            d = rng.uniform(*self.distance, size=MOVE_BATCH)
            g = s + d[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
            pts = s[:, None, :] + frac[None, :, None] * (g - s)[:, None, :]
            q, ok = inverse_kinematics_many(robot, pts)
            m = measures_many(robot, q)
            with np.errstate(invalid="ignore"):
                good = ok.all(axis=1)
                good &= np.all(m["parallel_sin"] >= self.margins["parallel_sin"], axis=1)
                serial = np.minimum(m["serial1_sin"], m["serial2_sin"])
                good &= np.all(serial >= self.margins["serial_sin"], axis=1)
                good &= np.all(m["jacobian_ratio"] >= self.margins["jacobian_ratio"], axis=1)
                side = np.sign(np.sin(q[..., 1] - q[..., 3]))
                good &= np.all(side == side[:, :1], axis=1)
            hits = np.flatnonzero(good)
            if hits.size:
                k = int(hits[0])
                return [float(s[k, 0]), float(s[k, 1])], [float(g[k, 0]), float(g[k, 1])]
        return None


def _named_moves(v: Any) -> tuple[NamedMove, ...]:
    from bringup_scripts.simulation.trajectories import TRAJECTORIES

    if not isinstance(v, (list, tuple)) or not v:
        raise SpecError(f"moves.choice = {v!r}: empty choice (expected a non-empty list of moves)")
    out = []
    for k, m in enumerate(v):
        key = f"moves.choice[{k}]"
        if isinstance(m, str):
            if m not in TRAJECTORIES:
                raise SpecError(f"{key} = {m!r}: not a named move (known: {', '.join(TRAJECTORIES)}; or "
                                "{start: [x, y], goal: [x, y]})")
            a, b = TRAJECTORIES[m]
            out.append(NamedMove(m, tuple(a), tuple(b)))
        else:
            m = _mapping(m, key, ("start", "goal", "name"))
            if "start" not in m or "goal" not in m:
                raise SpecError(f"{key}: a move needs start and goal")
            a, b = _point(m["start"], f"{key}.start"), _point(m["goal"], f"{key}.goal")
            if a == b:
                raise SpecError(f"{key}: start and goal are the same point {a}")
            name = m.get("name", f"line{k}")
            if not isinstance(name, str) or not name or name in TRAJECTORIES:
                raise SpecError(f"{key}.name = {name!r}: expected a name other than "
                                f"{', '.join(TRAJECTORIES)}")
            out.append(NamedMove(name, a, b))
    return tuple(out)


def _random_moves(v: Any, robot: RobotDescription) -> RandomMoves:
    v = _mapping(v, "moves.random", RANDOM_KEYS)
    if "distance" not in v:
        raise SpecError("moves.random.distance: missing ([low, high] in m, the length of each move)")
    d = _range(v["distance"], "moves.random.distance")
    if d[0] <= 0:
        raise SpecError(f"moves.random.distance = {list(d)}: a move must be longer than 0 m")
    margins = {k: getattr(robot, lim) for k, lim in MARGINS.items()}
    given = _mapping(v.get("margins", {}), "moves.random.margins", tuple(MARGINS))
    for k, x in given.items():
        x = _number(x, f"moves.random.margins.{k}")
        if not 0 <= x < 1:
            raise SpecError(f"moves.random.margins.{k} = {x!r}: expected 0 <= margin < 1")
        if x < margins[k]:
            raise SpecError(f"moves.random.margins.{k} = {x!r}: below the robot's limits.{MARGINS[k]} = "
                            f"{margins[k]:g} (the shaper refuses goals there)")
        margins[k] = x
    box = None
    if "box" in v:
        b = v["box"]
        if not isinstance(b, (list, tuple)) or len(b) != 2:
            raise SpecError(f"moves.random.box = {b!r}: expected [[x_min, y_min], [x_max, y_max]]")
        lo, hi = _point(b[0], "moves.random.box[0]"), _point(b[1], "moves.random.box[1]")
        if not (lo[0] < hi[0] and lo[1] < hi[1]):
            raise SpecError(f"moves.random.box = {[list(lo), list(hi)]}: empty range (expected x_min < x_max "
                            "and y_min < y_max)")
        box = (lo, hi)
    points = _integer(v.get("points", 41), "moves.random.points", 2, 1001)
    return RandomMoves(d, margins, box, points)


def _check_move(robot: RobotDescription, m: NamedMove, key: str) -> None:
    from pkm_plant.kinematics import inverse_kinematics
    from pkm_plant.singularity import check_configuration

    for what, p in (("start", m.start), ("goal", m.goal)):
        try:
            q = inverse_kinematics(robot, p)
        except ValueError as exc:
            raise SpecError(f"{key} = {m.label}: {what}: {str(exc).splitlines()[0]}") from None
        try:
            check_configuration(robot, q, f"{what} ({p[0]:.4g}, {p[1]:.4g})")
        except ValueError as exc:
            raise SpecError(f"{key} = {m.label}: {str(exc).splitlines()[0]}") from None


# ----------------------------------------------------------------------------- designs
def design_label(family: str, modes: str, design: str, profile: str = "step") -> str:
    """family/modes/design[/profile], as the table study labels its rows."""
    return f"{family}/{modes}/{design}" + ("" if profile == "step" else f"/{profile}")


def _designs(v: Any) -> tuple[tuple[str, Any], ...]:
    from pkm_shaper.planning import ShaperConfig

    if not isinstance(v, (list, tuple)) or not v:
        raise SpecError(f"designs = {v!r}: expected a non-empty list (e.g. [zv/all/mean, zv/all/refined])")
    out: list[tuple[str, Any]] = []
    for k, d in enumerate(v):
        key = f"designs[{k}]"
        if isinstance(d, str):
            parts = d.split("/")
            if not 3 <= len(parts) <= 4:
                raise SpecError(f"{key} = {d!r}: expected family/modes/design[/profile]")
            d = dict(zip(DESIGN_KEYS, parts))
        d = _mapping(d, key, DESIGN_KEYS)
        if d.get("shaper", "zv") == "none":
            raise SpecError(f"{key}: none is the unshaped step, which every scenario runs anyway")
        try:
            cfg = ShaperConfig(family=d.get("shaper", "zv"), modes=d.get("modes", "all"),
                               design=d.get("design", "refined"), profile=d.get("profile", "step"))
        except ValueError as exc:
            raise SpecError(f"{key}: {str(exc).splitlines()[0]}") from None
        label = design_label(cfg.family, cfg.modes, cfg.design, cfg.profile)
        if label in (lab for lab, _ in out):
            raise SpecError(f"{key} = {label}: listed twice")
        out.append((label, cfg))
    return tuple(out)


# ----------------------------------------------------------------------------- timing
def _control_rates(v: Any) -> tuple[float | None, ...]:
    def one(x, key):
        if x == "continuous" or x is None:
            return None
        x = _number(x, key)
        if not 1 <= x <= 1e5:
            raise SpecError(f"{key} = {x!r}: expected continuous or 1..100000 Hz")
        return x

    if isinstance(v, dict):
        v = _mapping(v, "timing.control_rate", ("choice",))
        c = v.get("choice")
        if not isinstance(c, (list, tuple)) or not c:
            raise SpecError(f"timing.control_rate.choice = {c!r}: empty choice (expected a non-empty list)")
        return tuple(one(x, f"timing.control_rate.choice[{k}]") for k, x in enumerate(c))
    return (one(v, "timing.control_rate"),)


# ----------------------------------------------------------------------------- the spec
@dataclass(frozen=True)
class CampaignSpec:
    """A parsed, checked campaign spec (see the module doc)."""

    name: str
    seed: int
    scenarios: int
    nominal: RobotDescription
    robot_source: dict            # {"preset": NAME} or {"params": absolute path}
    design_model: str
    parameters: tuple[Distribution, ...]
    moves: Any                    # tuple[NamedMove, ...] | RandomMoves (planar: planar_campaign's)
    designs: tuple[tuple[str, Any], ...]     # (label, ShaperConfig)
    control_rates: tuple[float | None, ...]
    integrator: str
    dt: float
    duration: float
    doc: dict                     # the spec as read (paths absolute), for the fingerprint

    @property
    def fingerprint(self) -> str:
        """What a campaign directory holds the result of: the spec and the nominal robot."""
        return fingerprint_of({"spec": self.doc, "nominal": self.nominal.to_flat()})

    @property
    def runs(self) -> int:
        """Rows of the campaign: one per scenario and design."""
        return self.scenarios * len(self.designs)


def load_spec(path) -> CampaignSpec:
    """Read and check a campaign spec file (SpecError / OSError with one line naming what is wrong)."""
    from pkm_msgs_py.robot import load_yaml

    path = Path(path)
    return parse_spec(load_yaml(path, str(path), SpecError), path.parent)


def parse_spec(doc: Any, base_dir=".") -> CampaignSpec:
    """Check a spec document (a mapping as read from YAML); ``base_dir`` resolves robot.params."""
    doc = _mapping(doc, "", TOP_KEYS)
    for k in ("scenarios", "moves", "designs"):
        if k not in doc:
            raise SpecError(f"{k}: missing (a spec needs scenarios, moves and designs)")
    name = doc.get("name", "campaign")
    if not isinstance(name, str) or not name:
        raise SpecError(f"name = {name!r}: expected a non-empty string")
    seed = _integer(doc.get("seed", 0), "seed", 0, 2**63 - 1)
    scenarios = _integer(doc["scenarios"], "scenarios", 1, MAX_SCENARIOS)
    rb = _mapping(doc.get("robot", {}) or {}, "robot", ROBOT_KEYS)
    if "preset" in rb and "params" in rb:
        raise SpecError("robot: give preset or params, not both")
    norm = dict(doc)
    try:
        if "params" in rb:
            p = Path(base_dir) / str(rb["params"])
            nominal = load_params_file(p)
            source = {"params": str(p.resolve())}
            norm["robot"] = {**rb, "params": source["params"]}
        else:
            nominal = load_preset(str(rb.get("preset", "paper")))
            source = {"preset": nominal.name}
    except RobotDescriptionError as exc:
        which = "params" if "params" in rb else "preset"
        raise SpecError(f"robot.{which}: {str(exc).splitlines()[0]}") from None
    design_model = rb.get("design_model", "nominal")
    if design_model not in DESIGN_MODELS:
        raise SpecError(f"robot.design_model = {design_model!r}: expected one of {', '.join(DESIGN_MODELS)}")
    flat = nominal.to_flat()
    params = doc.get("parameters", {}) or {}
    if not isinstance(params, dict):
        raise SpecError(f"parameters: expected a mapping of parameter keys, got {params!r}")
    dists = []
    for key, v in params.items():
        if key not in flat:
            raise SpecError(f"parameters.{key}: unknown robot parameter (known: {', '.join(flat)})")
        if isinstance(flat[key], str):
            raise SpecError(f"parameters.{key}: not a number")
        dists.append(_distribution(key, v, flat[key]))
    mv = _mapping(doc["moves"], "moves", ("choice", "random"))
    if len(mv) != 1:
        raise SpecError(f"moves: give exactly one of choice, random (got {list(mv) or 'none'})")
    planar = getattr(nominal, "kind", "five_bar") == "planar"
    if planar:          # moves in x, y[, phi] (bringup_scripts.studies.planar_campaign)
        from bringup_scripts.studies.planar_campaign import planar_moves

        moves = planar_moves(mv, nominal)
    elif "choice" in mv:
        moves: tuple[NamedMove, ...] | RandomMoves = _named_moves(mv["choice"])
        for k, m in enumerate(moves):
            _check_move(nominal, m, f"moves.choice[{k}]")
    else:
        moves = _random_moves(mv["random"], nominal)
    designs = _designs(doc["designs"])
    tm = {**DEFAULT_TIMING, **_mapping(doc.get("timing", {}) or {}, "timing", TIMING_KEYS)}
    if planar:
        from bringup_scripts.studies.planar_campaign import check_planar_spec

        check_planar_spec(design_model, dists, tm)
    rates = _control_rates(tm["control_rate"])
    if tm["integrator"] not in INTEGRATORS:
        raise SpecError(f"timing.integrator = {tm['integrator']!r}: expected one of {', '.join(INTEGRATORS)}")
    dt = _number(tm["dt"], "timing.dt")
    duration = _number(tm["duration"], "timing.duration")
    if not 0 < dt <= 0.1:
        raise SpecError(f"timing.dt = {dt!r}: expected 0 < dt <= 0.1 s")
    if not (0 < duration <= 3600 and duration >= 10 * dt):
        raise SpecError(f"timing.duration = {duration!r}: expected 10 dt <= duration <= 3600 s")
    return CampaignSpec(name=name, seed=seed, scenarios=scenarios, nominal=nominal, robot_source=source,
                        design_model=design_model, parameters=tuple(dists), moves=moves, designs=designs,
                        control_rates=rates, integrator=str(tm["integrator"]), dt=dt, duration=duration,
                        doc=norm)


# ----------------------------------------------------------------------------- scenarios
def expand(spec: CampaignSpec, first: int = 0, stop: int | None = None) -> list[dict]:
    """The scenarios ``first..stop-1`` (default all) drawn and checked: JSON-able dicts

    ``{"scenario": i, "params": {key: value}, "control_rate": Hz or None, "move": label,
    "start": [x, y], "goal": [x, y]}``. Scenario i's draws come from :func:`item_rng` (seed,
    i) in this order: the parameters as listed, the control rate (if a choice), the move.
    SpecError naming the key if a drawn robot is invalid or a move cannot be made.
    """
    stop = spec.scenarios if stop is None else stop
    flat = spec.nominal.to_flat()
    geometry = any(d.key in GEOMETRY_KEYS for d in spec.parameters)
    out = []
    for i in range(first, stop):
        rng = item_rng(spec.seed, i)
        values = {d.key: d.draw(rng, flat[d.key]) for d in spec.parameters}
        robot = spec.nominal
        if values:
            try:
                robot = from_flat({**flat, **values}, name=f"{spec.nominal.name}-scenario-{i}")
            except RobotDescriptionError as exc:
                raise SpecError(f"parameters: scenario {i} draws {str(exc).splitlines()[0]}") from None
        rate = spec.control_rates[int(rng.integers(len(spec.control_rates)))] \
            if len(spec.control_rates) > 1 else spec.control_rates[0]
        if getattr(robot, "kind", "five_bar") == "planar":
            label, start, goal = _planar_move(spec, robot, rng, i)
        elif isinstance(spec.moves, RandomMoves):
            mv = spec.moves.draw(robot, rng)
            if mv is None:
                raise SpecError(f"moves.random: scenario {i}: no move of length {list(spec.moves.distance)} "
                                f"m in {MOVE_BATCH * MOVE_BATCHES} draws meets the margins "
                                f"{spec.moves.margins}")
            label, (start, goal) = "random", mv
        else:
            k = int(rng.integers(len(spec.moves))) if len(spec.moves) > 1 else 0
            m = spec.moves[k]
            if geometry:
                _check_move(robot, m, f"moves.choice[{k}] (scenario {i})")
            label, start, goal = m.label, list(m.start), list(m.goal)
        out.append({"scenario": i, "params": values, "control_rate": rate, "move": label,
                    "start": list(start), "goal": list(goal)})
    return out


def _planar_move(spec: CampaignSpec, robot, rng: np.random.Generator, i: int) -> tuple[str, list, list]:
    """(label, start, goal) of scenario i of a planar robot's campaign (poses in m, rad)."""
    from bringup_scripts.studies.planar_campaign import (MOVE_TRIES, PlanarRandomMoves, draw_planar_move,
                                                         line_ok)
    from pkm_plant.planar_model import PlanarModel

    if isinstance(spec.moves, PlanarRandomMoves):
        mv = draw_planar_move(spec.moves, robot, rng)
        if mv is None:
            raise SpecError(f"moves.random: scenario {i}: no move of distance {list(spec.moves.distance)} m "
                            f"from the box {[list(b) for b in spec.moves.box]} in {MOVE_TRIES} draws stays "
                            "reachable and clear of the singularities")
        return "random", mv[0], mv[1]
    k = int(rng.integers(len(spec.moves))) if len(spec.moves) > 1 else 0
    m = spec.moves[k]
    if spec.parameters and not line_ok(PlanarModel(robot), m.start, m.goal, 11):
        raise SpecError(f"moves.choice[{k}] (scenario {i}): the drawn robot cannot make this move")
    return m.label, list(m.start), list(m.goal)
