"""A campaign (``pkm campaign run SPEC.yaml``) of a planar description (``robot.kind: planar``):
its moves in x, y[, phi], its rows, and the ``pkm simulate`` command that reproduces a row.

The spec is the five-bar's (:mod:`bringup_scripts.studies.campaign_spec`) with a planar robot
(``robot: {preset: 3rrr}`` or ``{params: FILE}``); what differs:

* ``parameters``: any number (or list) key of the planar params file (``robot.c1.masses``,
  ``robot.platform.mass``, ``control.kp``, ...). A planar robot's ``pkm simulate`` designs on
  the robot it simulates, so drawn parameters need ``design_model: sampled`` (the shapers are
  designed on the drawn robot, and the row's command is ``pkm simulate --params DRAWN.yaml``).
* ``moves.random``: ``{distance: [lo, hi]`` (m, the platform's travel), ``rotation: [lo, hi]``
  (rad, |dphi| of a dof-3 robot, sign drawn; default [0, 0]), ``box: [[x0, y0], [x1, y1]]``
  (the starts' x, y; default home +- 0.05 m), ``angle: [lo, hi]`` (rad, the starts' phi;
  default home's phi +- 0.1), ``points: N}`` (default 11): a start uniform in the box, a uniform
  direction, distance and rotation; kept if every one of N poses of the line (x, y, phi
  linear) is reachable in the robot's working mode, in one assembly mode (the sign of det A)
  and clear of the singularities by the robot's limits (``limits.min_type2_ratio``,
  ``min_type1``). ``moves.choice``: ``[{start: [x, y(, phi)], goal: [...], name: N}, ...]``
  (phi in rad, as in every file).
* each row is :func:`bringup_scripts.simulation.planar_runner.simulate_planar_move` (the run of
  ``pkm simulate``); ``peak_torque`` is the peak actuator effort (N m or N), ``crossings`` is 0
  and ``min_type2_ratio`` the smallest type-2 ratio along the run.
"""

from __future__ import annotations

import math
import os
import socket
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["PlanarRandomMoves", "PlanarNamedMove", "planar_moves", "check_planar_spec", "draw_planar_move",
           "planar_scenario_rows", "planar_reproduce_command", "line_ok", "RANDOM_KEYS", "MOVE_TRIES"]

RANDOM_KEYS = ("distance", "rotation", "box", "angle", "points")
#: Candidate moves drawn per scenario before its draw is given up.
MOVE_TRIES = 2000


@dataclass(frozen=True)
class PlanarNamedMove:
    label: str
    start: tuple[float, ...]
    goal: tuple[float, ...]


@dataclass(frozen=True)
class PlanarRandomMoves:
    distance: tuple[float, float]
    rotation: tuple[float, float]
    box: tuple[tuple[float, float], tuple[float, float]]
    angle: tuple[float, float]
    points: int


def _error():
    from bringup_scripts.studies.campaign_common import SpecError

    return SpecError


def _floats(v: Any, key: str, n: int | tuple[int, ...]) -> tuple[float, ...]:
    sizes = (n,) if isinstance(n, int) else n
    ok = isinstance(v, (list, tuple)) and len(v) in sizes
    try:
        out = tuple(float(x) for x in v) if ok else ()
    except (TypeError, ValueError):
        out = ()
    if not out or not all(math.isfinite(x) for x in out):
        want = " or ".join(str(s) for s in sizes)
        raise _error()(f"{key} = {v!r}: expected {want} finite numbers")
    return out


def _range(v: Any, key: str, lo_min: float | None = None) -> tuple[float, float]:
    a, b = _floats(v, key, 2)
    if b < a or (lo_min is not None and a < lo_min):
        raise _error()(f"{key} = {[a, b]}: expected [low, high] with " + (
            f"{lo_min:g} <= low <= high" if lo_min is not None else "low <= high"))
    return a, b


def line_ok(model, start, goal, points: int) -> bool:
    """Every one of ``points`` poses of the line reachable, clear of the singularities, one
    assembly mode."""
    from pkm_shaper.planar_planning import check_pose_configuration

    q, sign = None, None
    for s in np.linspace(0.0, 1.0, points):
        p = tuple((1 - s) * np.asarray(start) + s * np.asarray(goal))
        try:
            q = model.ik(p, near=q)
            m = check_pose_configuration(model, q, "pose")
        except ValueError:
            return False
        sg = np.sign(m["det_A"])
        if sign is not None and sg != sign:
            return False
        sign = sg
    return True


def draw_planar_move(moves: PlanarRandomMoves, desc, rng: np.random.Generator):
    """(start, goal) poses (lists, m and rad) of one random move of ``desc``, or None."""
    from pkm_plant.planar_model import PlanarModel

    model = PlanarModel(desc)
    (x0, y0), (x1, y1) = moves.box
    for _ in range(MOVE_TRIES):
        start = [rng.uniform(x0, x1), rng.uniform(y0, y1)]
        d, a = rng.uniform(*moves.distance), rng.uniform(0.0, 2 * math.pi)
        goal = [start[0] + d * math.cos(a), start[1] + d * math.sin(a)]
        if desc.dof == 3:
            start.append(rng.uniform(*moves.angle))
            goal.append(start[2] + rng.choice((-1.0, 1.0)) * rng.uniform(*moves.rotation))
        if line_ok(model, start, goal, moves.points):
            return [float(v) for v in start], [float(v) for v in goal]
    return None


def planar_moves(v: dict, desc) -> tuple[PlanarNamedMove, ...] | PlanarRandomMoves:
    """The ``moves`` section (one of choice, random; checked) of a planar robot's spec."""
    from pkm_plant.planar_model import PlanarModel

    E = _error()
    dof = desc.dof
    if "choice" in v:
        c = v["choice"]
        if not isinstance(c, (list, tuple)) or not c:
            raise E(f"moves.choice = {c!r}: empty choice (expected a non-empty list of moves)")
        model = PlanarModel(desc)
        out = []
        for k, m in enumerate(c):
            key = f"moves.choice[{k}]"
            if not isinstance(m, dict) or {"start", "goal"} - set(m) or set(m) - {"start", "goal", "name"}:
                phi = ", phi" if dof == 3 else ""
                raise E(f"{key} = {m!r}: a planar robot's move is {{start: [x, y{phi}], goal: [...], "
                        "name: N} (the trajectories A, B, C are the five-bar's)")
            a, b = _floats(m["start"], f"{key}.start", dof), _floats(m["goal"], f"{key}.goal", dof)
            if a == b:
                raise E(f"{key}: start and goal are the same pose {list(a)}")
            if not line_ok(model, a, b, 11):
                raise E(f"{key}: the line {list(a)} -> {list(b)} leaves the reach, crosses an assembly mode "
                        "or comes within the robot's singularity limits")
            out.append(PlanarNamedMove(str(m.get("name", f"line{k}")), a, b))
        return tuple(out)
    r = v["random"]
    if not isinstance(r, dict):
        raise E(f"moves.random = {r!r}: expected a mapping ({', '.join(RANDOM_KEYS)})")
    unknown = set(r) - set(RANDOM_KEYS)
    if unknown:
        raise E(f"moves.random.{sorted(unknown)[0]}: unknown key for a planar robot (known: "
                f"{', '.join(RANDOM_KEYS)})")
    if "distance" not in r:
        raise E("moves.random.distance: missing ([low, high] in m, the platform's travel)")
    dist = _range(r["distance"], "moves.random.distance", 0.0)
    rot = _range(r.get("rotation", [0.0, 0.0]), "moves.random.rotation", 0.0)
    if dof == 2 and rot != (0.0, 0.0):
        raise E(f"moves.random.rotation = {list(rot)}: robot {desc.name!r} has dof 2 (no platform angle)")
    if dist[1] <= 0 and rot[1] <= 0:
        raise E(f"moves.random.distance = {list(dist)}: a move must go somewhere (distance or rotation > 0)")
    h = desc.home
    box = r.get("box", [[h[0] - 0.05, h[1] - 0.05], [h[0] + 0.05, h[1] + 0.05]])
    if not isinstance(box, (list, tuple)) or len(box) != 2:
        raise E(f"moves.random.box = {box!r}: expected [[x_min, y_min], [x_max, y_max]]")
    lo, hi = _floats(box[0], "moves.random.box[0]", 2), _floats(box[1], "moves.random.box[1]", 2)
    if not (lo[0] < hi[0] and lo[1] < hi[1]):
        raise E(f"moves.random.box = {[list(lo), list(hi)]}: empty range (expected x_min < x_max, "
                "y_min < y_max)")
    if dof == 2 and "angle" in r:
        raise E(f"moves.random.angle: robot {desc.name!r} has dof 2 (no platform angle)")
    angle = _range(r.get("angle", [h[2] - 0.1, h[2] + 0.1] if dof == 3 else [0.0, 0.0]), "moves.random.angle")
    points = r.get("points", 11)
    if not isinstance(points, int) or isinstance(points, bool) or not 2 <= points <= 1001:
        raise E(f"moves.random.points = {points!r}: expected an integer 2..1001")
    return PlanarRandomMoves(dist, rot, (lo, hi), angle, points)


def check_planar_spec(design_model: str, parameters, timing: dict) -> None:
    """What a planar spec may not hold (one SpecError line): drawn parameters with shapers
    designed on the nominal robot, the adaptive integrator."""
    E = _error()
    if parameters and design_model != "sampled":
        raise E(f"robot.design_model = {design_model!r}: a planar robot's drawn parameters "
                f"({', '.join(d.key for d in parameters)}) need design_model: sampled (pkm simulate of a "
                "planar robot designs on the robot it simulates)")
    if timing["integrator"] == "adaptive":
        raise E("timing.integrator = 'adaptive': the planar plant has the fixed-step methods (ode3, rk4)")


def planar_scenario_rows(ctx, sc: dict) -> list[dict]:
    """The rows of one scenario of a planar campaign (campaign_runs.scenario_rows's keys)."""
    from bringup_scripts.simulation.planar_runner import PlanarScenario, simulate_planar_move
    from bringup_scripts.studies.campaign_common import plant_of
    from bringup_scripts.studies.planar_table import planar_refine_settings
    from pkm_plant.integrators import IntegratorSettings
    from pkm_plant.planar_model import PlanarModel

    plant = PlanarModel(plant_of(ctx.nominal, sc["params"]))
    inputs = {"scenario": sc["scenario"], "move": sc["move"], "start": sc["start"], "goal": sc["goal"],
              "control_rate": sc["control_rate"], "params": sc["params"]}
    where = f"{socket.gethostname()}:{os.getpid()}"
    scenario = PlanarScenario(start=tuple(sc["start"]), goal=tuple(sc["goal"]), duration=ctx.duration,
                              control_rate=sc["control_rate"],
                              integrator=IntegratorSettings(method=ctx.integrator, dt=ctx.dt))
    t0 = time.perf_counter()
    try:
        unshaped, unshaped_error = simulate_planar_move(plant, scenario).unshaped, None
    except ValueError as exc:
        unshaped, unshaped_error = None, str(exc).splitlines()[0] or type(exc).__name__
    t_unshaped = time.perf_counter() - t0
    rows = []
    for label, cfg in ctx.designs:
        row: dict = {**inputs, "design": label, "error": unshaped_error}
        t0 = time.perf_counter()
        if unshaped is not None:
            try:
                out = simulate_planar_move(plant, scenario, cfg, unshaped=unshaped,
                                           refine_settings=planar_refine_settings())
                m = out.result["metrics"]
                row.update({"pre_pct": m["pre_pct"], "prv_pct": m["prv_pct"], "t_s": m.get("t_s"),
                            "settling_time_s": m["settling_time_s"],
                            "settling_time_reduction_pct": m["settling_time_reduction_pct"],
                            "overshoot_pct": m["overshoot_pct"], "peak_torque": m["peak_effort"],
                            "peak_torque_ratio": m["peak_effort_ratio"], "final_error_m": m["final_error_m"],
                            "energy_at_common_time_J": m.get("energy_at_common_time_J"), "crossings": 0,
                            "min_type2_ratio": m["min_type2_ratio"]})
                row["outcome"], row["outcome_why"] = out.outcome["verdict"], out.outcome["why"]
                row["unshaped_settling_time_s"] = m["unshaped"]["settling_time_s"]
                row["unshaped_overshoot_pct"] = m["unshaped"]["overshoot_pct"]
                row["impulses"] = len(out.result["shaper"]["times_s"])
                ref = out.result["shaper"].get("refinement")
                row["design_status"] = ref.get("status") if isinstance(ref, dict) else None
            except ValueError as exc:
                row["error"] = str(exc).splitlines()[0] or type(exc).__name__
        row["timing"] = {"unshaped_s": t_unshaped, "run_s": time.perf_counter() - t0, "worker": where}
        rows.append(row)
    return rows


def _num(x: float) -> str:
    return repr(float(x))


def _pose_arg(p) -> str:
    """A pose as ``pkm simulate`` takes it: x, y in m, phi in DEGREES (shortest round trip)."""
    return ",".join([_num(p[0]), _num(p[1])] + ([_num(math.degrees(p[2]))] if len(p) == 3 else []))


def planar_reproduce_command(row: dict, spec: dict, campaign_dir, plant_file=None) -> str:
    """The ``pkm simulate`` command of a planar campaign's row (its drawn robot: ``plant_file``)."""
    import shlex
    from pathlib import Path

    from bringup_scripts.studies.campaign_common import NOMINAL_FILE

    family, modes, design, *profile = row["design"].split("/")
    src = spec["robot_source"]
    if plant_file is not None:
        robot = ["--params", str(plant_file)]
    elif "preset" in src:
        robot = ["--preset", src["preset"]]
    else:
        robot = ["--params", str(Path(campaign_dir) / NOMINAL_FILE)]
    cmd = ["pkm", "simulate", *robot, f"--start={_pose_arg(row['start'])}",
           f"--goal={_pose_arg(row['goal'])}", "--shaper", family, "--modes", modes, "--design", design]
    if profile:
        cmd += ["--profile", profile[0]]
    cmd += ["--integrator", spec["integrator"], "--dt", _num(spec["dt"]),
            "--duration", _num(spec["duration"])]
    if row["control_rate"] is not None:
        cmd += ["--control-rate", _num(row["control_rate"])]
    return shlex.join(cmd)
