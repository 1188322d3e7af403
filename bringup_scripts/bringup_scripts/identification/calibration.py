"""`pkm calibrate`: an excitation plan, run on a live graph or offline, identified, compared.

The plan (:func:`excitation_plan`) is a walk of unshaped steps of E over the part of the
workspace that holds the robot's assembly and working modes with a margin from every
singularity: each step has a size and a direction of its own and goes where the walk has
been least, so that the goals spread over the region; each is left to decay for
``decay_s`` s (the free decay whose modes identification fits).

:func:`run_offline` plays the plan on the offline runner (a robot of its own params file,
the sampled PD at the graph's rate, the plant's sensor effects on what is recorded) and
returns the joint-state series a recording of the graph would hold; :func:`write_recording`
writes them as one. bringup_scripts.graph.calibration_live sends the plan to a running graph
(its shaper set to ``none`` for the duration, then restored) while recording it.
:func:`before_after` sets the nominal model against the tuned one: poles at the visited goals,
and the PRE of the default design on A, B and C.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bringup_scripts.identification.regressor import JointSeries
from pkm_msgs_py.robot import RobotDescription

__all__ = ["ExcitationPlan", "excitation_plan", "run_offline", "write_recording", "before_after",
           "spread_points", "farthest_points", "CalibrationError"]


class CalibrationError(ValueError):
    """The plan cannot be made or run (no room to move, a goal refused); the message says why."""


@dataclass(frozen=True)
class ExcitationPlan:
    """Start point and goals of E (m), each goal held ``decay_s`` s (unshaped steps)."""

    start: tuple[float, float]
    goals: tuple[tuple[float, float], ...]
    decay_s: float

    @property
    def duration_s(self) -> float:
        return len(self.goals) * self.decay_s

    def move_times(self, t_first: float = 0.0) -> np.ndarray:
        return t_first + self.decay_s * np.arange(len(self.goals))


# ----------------------------------------------------------------------------- where to go
def _good(robot: RobotDescription, pts: np.ndarray, mode_sign: float, margin: float) -> np.ndarray:
    """Points reachable in the working mode, in the given assembly mode, well away from singularities."""
    from pkm_plant.kinematics import inverse_kinematics_many
    from pkm_plant.singularity import measures_many

    q, ok = inverse_kinematics_many(robot, pts)
    m = measures_many(robot, np.where(ok[:, None], q, 0.0))
    with np.errstate(invalid="ignore"):
        good = (ok & (m["parallel_sin"] > max(margin, robot.min_parallel_sin))
                & (m["serial1_sin"] > max(margin, robot.min_serial_sin))
                & (m["serial2_sin"] > max(margin, robot.min_serial_sin))
                & (m["jacobian_ratio"] > max(margin / 2, robot.min_jacobian_ratio))
                & (np.sign(np.sin(q[:, 1] - q[:, 3])) == mode_sign))
    return good


def _mode_sign(robot: RobotDescription, point) -> float:
    from pkm_plant.kinematics import inverse_kinematics

    q = inverse_kinematics(robot, point)
    return float(np.sign(np.sin(q[1] - q[3])))


def _line_good(robot, a, b, mode_sign, margin, overshoot: float = 0.6) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    s = np.linspace(-0.1, 1.0 + overshoot, 24)
    return bool(_good(robot, a[None] + s[:, None] * (b - a)[None], mode_sign, margin).all())


def excitation_plan(robot: RobotDescription, start=None, moves: int = 24, decay_s: float = 2.5,
                    sizes=(0.03, 0.05, 0.08, 0.11), margin: float = 0.25, seed: int = 0) -> ExcitationPlan:
    """A walk of ``moves`` unshaped steps from ``start`` (default the robot's home).

    Each step is one of ``sizes`` (m) in one of 16 directions; of the steps whose line (with
    60 % overshoot beyond the goal) stays in ``start``'s assembly mode with every
    singularity measure above ``margin``, the walk takes the one whose goal is farthest from
    every goal so far (ties broken by a seeded draw) and uses the sizes in turn.
    """
    start = tuple(float(v) for v in (start if start is not None else robot.home))
    sign = _mode_sign(robot, start)
    if not _good(robot, np.asarray([start]), sign, margin * 0.5)[0]:
        raise CalibrationError(f"start {start}: too near a singularity to excite the robot from there "
                               f"(every measure must exceed {margin * 0.5:g})")
    rng = np.random.default_rng(seed)
    angles = np.arange(16) * (2 * math.pi / 16)
    dirs = np.stack([np.cos(angles), np.sin(angles)], -1)
    here = np.asarray(start)
    visited = [here.copy()]
    goals: list[tuple[float, float]] = []
    for i in range(moves):
        best, best_score = None, -math.inf
        order = list(range(len(sizes)))
        order = order[i % len(sizes):] + order[:i % len(sizes)]
        for j, si in enumerate(order):              # this move's size first, the others if it cannot go
            cands = here[None] + sizes[si] * dirs
            for c in cands[rng.permutation(len(cands))]:
                if not _line_good(robot, here, c, sign, margin):
                    continue
                score = float(np.min(np.linalg.norm(np.asarray(visited) - c, axis=1))) - 10.0 * j
                score += 1e-6 * rng.random()
                if score > best_score:
                    best, best_score = c, score
            if best is not None:
                break
        if best is None:
            raise CalibrationError(f"no room to move from ({here[0]:.4g}, {here[1]:.4g}) with steps of "
                                   f"{', '.join(f'{s:g}' for s in sizes)} m within the singularity margins")
        goals.append((float(best[0]), float(best[1])))
        visited.append(best)
        here = best
    return ExcitationPlan(start=start, goals=tuple(goals), decay_s=float(decay_s))


def spread_points(robot: RobotDescription, n: int = 12, start=None, margin: float = 0.25,
                  spacing: float = 0.02) -> np.ndarray:
    """``n`` well-spread points (farthest-point sampling, from ``start``) of the good region."""
    start = np.asarray(start if start is not None else robot.home, float)
    sign = _mode_sign(robot, start)
    reach = robot.L1 + robot.L2
    b = robot.bases
    lo, hi = b.min(axis=0) - reach, b.max(axis=0) + reach
    xs, ys = np.arange(lo[0], hi[0], spacing), np.arange(lo[1], hi[1], spacing)
    pts = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    pts = pts[_good(robot, pts, sign, margin)]
    if len(pts) < n:
        raise CalibrationError(f"only {len(pts)} points of the workspace are within the margins")
    return pts[farthest_points(pts, n, int(np.argmin(np.linalg.norm(pts - start, axis=1))))]


def farthest_points(pts: np.ndarray, n: int, first: int = 0) -> list[int]:
    """Indices of ``n`` of the points ``pts`` (m, 2) in farthest-point order from ``pts[first]``:
    each next one the farthest from those chosen."""
    chosen = [first]
    d = np.linalg.norm(pts - pts[first], axis=1)
    while len(chosen) < n:
        k = int(np.argmax(d))
        chosen.append(k)
        d = np.minimum(d, np.linalg.norm(pts - pts[k], axis=1))
    return chosen


# ----------------------------------------------------------------------------- offline
def run_offline(plan: ExcitationPlan, robot: RobotDescription, control_rate: float | None = 1000.0,
                sensor=None, t_first: float = 0.5, trace_rate: float = 1000.0, progress=None) -> JointSeries:
    """The plan played on the offline runner by ``robot`` (the robot, not the model).

    Sampled PD at ``control_rate`` (zero-order hold, as the graph; None: continuous PD with
    the torque at each sample's time, no sensor effects), the goal i at ``t_first`` +
    i decay_s. The series holds what the plant node would publish on joint_states: the
    readings of the joint sensors (``sensor``: pkm_plant.sensor.SensorSettings) at each
    control instant and, with each, the torque held over the period that ended there.
    ``progress(i, n, goal)`` is called as the run reaches move i.
    """
    from bringup_scripts.simulation.runner import Scenario, SignalReference, run
    from pkm_plant.kinematics import inverse_kinematics
    from pkm_plant.sensor import SensorSettings
    from pkm_shaper.signals import PiecewiseLinear

    q = inverse_kinematics(robot, plan.start)
    th0 = q[[0, 2]]
    refs = []
    for g in plan.goals:
        q = inverse_kinematics(robot, g, near=q)
        refs.append(q[[0, 2]])
    times = plan.move_times(t_first)
    sig = PiecewiseLinear(times, np.asarray(refs), np.zeros((len(refs), 2)), th0)
    T = t_first + plan.duration_s
    sc = Scenario(plan.start, plan.goals[-1], duration=T, control_rate=control_rate,
                  trace_rate=control_rate or trace_rate)
    common = dict(move_starts=tuple(float(t) for t in times), goals=plan.goals, source="offline")
    reached = [0]

    def fraction(f):
        while progress and reached[0] < len(times) and f * T >= times[reached[0]] - 1e-9:
            progress(reached[0], len(times), plan.goals[reached[0]])
            reached[0] += 1

    if control_rate is None:
        r = run(robot, sc, SignalReference(sig), progress=fraction)
        return JointSeries(t=r.t.copy(), q=r.q.copy(), effort=r.tau.copy(), effort_timing="sampled",
                           qd=r.qd.copy(), **common)
    r = run(robot, sc, SignalReference(sig), sensor=sensor or SensorSettings(), progress=fraction)
    effort = np.vstack([np.zeros((1, 2)), r.measured_tau[:-1]])   # state k carries the torque of (t_k-1, t_k]
    return JointSeries(t=r.measured_t.copy(), q=r.measured_x[:, :4].copy(), effort=effort,
                       effort_timing="held", qd=r.measured_x[:, 4:].copy(), **common)


def write_recording(series: JointSeries, directory, robot: RobotDescription, namespace: str = "/pkm",
                    sensor=None) -> Path:
    """The series as a rosbag2/MCAP recording of the graph's topics (joint_states with the
    efforts as the plant publishes them, goal and goal/status ``started`` per move, /clock),
    marked offline in custom_data with the simulated robot and its sensors."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PointStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from bringup_scripts.recording.bag import BagWriter
    from bringup_scripts.recording.metadata import to_custom_data
    from pkm_msgs_py import convert as cv
    from pkm_msgs_py import topics as tp

    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    h = float(np.median(np.diff(series.t)))
    rate = None if series.effort_timing == "sampled" else 1.0 / h
    custom = {"source": "offline", "namespace": ns, "calibration": True,
              "scenario": {"control_rate": rate, "trace_rate": 1.0 / h, "start": None, "goal": None},
              "robot": {"preset": robot.name, "params": robot.to_flat()}}
    if sensor is not None:
        custom["sensor"] = sensor.to_flat()
    qos = dict(tp.TOPICS)
    msgs = []
    qd = series.qd if series.qd is not None else np.gradient(series.q, series.t, axis=0)
    for i, t in enumerate(series.t):
        k_ns = int(round(float(t) * 1e9))
        stamp = cv.ns_stamp(k_ns)
        x = np.concatenate([series.q[i], qd[i]])
        e = series.effort[i]
        msgs.append((k_ns, 1, "joint_states", cv.joint_state_msg(stamp, x, (e[0], 0.0, e[1], 0.0))))
        msgs.append((k_ns, 2, tp.CLOCK, Clock(clock=stamp)))
    for i, (t0, g) in enumerate(zip(series.move_starts, series.goals), start=1):
        k_ns = int(round(t0 * 1e9))
        msgs.append((k_ns, 0, "goal", cv.point_msg(cv.ns_stamp(k_ns), g)))
        text = f"goal {i} ({g[0]:.4g}, {g[1]:.4g}) started"
        values = {"state": "started", "id": i, "goal": list(g), "goal_stamp_ns": k_ns, "t_start": float(t0),
                  "step": int(round(t0 / h)), "wait_s": 0.0, "plan": {"family": "none", "design": "mean",
                                                                        "modes": "all", "profile": "step"}}
        msgs.append((k_ns, 0, "goal/status", cv.status_msg("goal", cv.OK, text, values)))
    msgs.sort(key=lambda m: (m[0], m[1]))
    types = {"joint_states": JointState, "goal": PointStamped, "goal/status": DiagnosticStatus,
             tp.CLOCK: Clock}
    names = {rel: (rel if rel.startswith("/") else f"{ns}/{rel}") for rel in types}
    with BagWriter(directory, checkpoint_period_s=3600.0, checkpoint_messages=10**9,
                   custom_data=to_custom_data(custom)) as bag:
        for rel, cls in types.items():
            entry = qos.get(rel)
            bag.add_topic(names[rel], f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}",
                          entry[1] if entry else None)
        for t_ns, _, rel, msg in msgs:
            bag.write(names[rel], msg, t_ns)
    return Path(directory)


# ----------------------------------------------------------------------------- before / after
def before_after(nominal: RobotDescription, tuned: RobotDescription, points,
                 true: RobotDescription | None = None, sensor=None, config=None,
                 control_rate: float = 1000.0, trajectories=None) -> dict:
    """Nominal vs tuned model: both modes at ``points`` (and the true robot's, if known), and
    the PRE of the default design (``config``, default the refined design) on A, B and C,
    designed on each model, simulated on the tuned model (the prediction) and, if known, on
    the true robot."""
    from bringup_scripts.simulation.move import simulate_move
    from bringup_scripts.simulation.trajectories import TRAJECTORIES
    from bringup_scripts.simulation.runner import Scenario
    from pkm_shaper.modal import ModalError, modes_at_point
    from pkm_shaper.planning import ShaperConfig

    config = config or ShaperConfig("zv", "all", "refined")
    models = {"nominal": nominal, "tuned": tuned, **({"true": true} if true is not None else {})}
    pole_rows = []
    for p in points:
        row = {"point": [float(p[0]), float(p[1])]}
        for label, r in models.items():
            try:
                _, mm = modes_at_point(r, p)
                row[label] = [{"f_hz": m.f_hz, "zeta": m.zeta} for m in mm]
            except (ModalError, ValueError) as exc:
                row[label] = str(exc)
        pole_rows.append(row)
    plants = {"tuned model": tuned, **({"true robot": true} if true is not None else {})}
    pre = []
    for name, (a, b) in (trajectories if trajectories is not None else TRAJECTORIES).items():
        baselines: dict = {}                       # one unshaped run per plant serves both designs
        for design_label, design_robot in (("nominal", nominal), ("tuned", tuned)):
            for plant_label, plant in plants.items():
                sc = Scenario(a, b, 6.0, control_rate=control_rate)
                try:
                    out = simulate_move(design_robot, sc, config, plant_robot=plant,
                                        plant_sensor=sensor if plant is true else None,
                                        unshaped=baselines.get(plant_label))
                    baselines[plant_label] = out.unshaped
                    v = float(out.result["metrics"]["pre_pct"])
                except ValueError as exc:
                    v = str(exc)
                pre.append({"trajectory": name, "designed_on": design_label, "run_on": plant_label,
                            "pre_pct": v})
    return {"poles": pole_rows, "pre": pre, "design": {"family": config.family, "modes": config.modes,
                                                       "design": config.design}}


def before_after_lines(doc: dict) -> list[str]:
    """The before/after as text: a pole table and a PRE table."""
    lines = ["poles at the visited points (f [Hz] / ζ, low and high mode):"]
    labels = [k for k in ("nominal", "tuned", "true") if k in doc["poles"][0]] if doc["poles"] else []
    lines.append("  point            " + "".join(f"{lab:>30s}" for lab in labels))
    for row in doc["poles"]:
        cells = []
        for lab in labels:
            v = row[lab]
            text = f"{v[0]['f_hz']:7.4f}/{v[0]['zeta']:.4f} {v[1]['f_hz']:7.4f}/{v[1]['zeta']:.4f}" \
                if not isinstance(v, str) else "—"
            cells.append(text.rjust(30))
        lines.append(f"  ({row['point'][0]:.3f}, {row['point'][1]:.3f})   " + "".join(cells))
    d = doc["design"]
    if not doc["pre"]:
        return lines
    lines.append(f"PRE of the default design ({d['family']}/{d['modes']}/{d['design']}) "
                 "designed on each model:")
    by = {}
    for r in doc["pre"]:
        by.setdefault(r["trajectory"], {})[(r["designed_on"], r["run_on"])] = r["pre_pct"]
    cols = sorted({(r["designed_on"], r["run_on"]) for r in doc["pre"]}, key=lambda c: (c[1], c[0]))
    lines.append("  traj " + "".join(f"{f'{a} model on {b}':>30s}" for a, b in cols))
    for name, vals in by.items():
        cells = "".join((f"{vals[c]:29.3f}%" if isinstance(vals.get(c), float) else f"{'—':>30s}")
                        for c in cols)
        lines.append(f"  {name:4s} " + cells)
    return lines


def thin_points(points, n: int) -> list[tuple[float, float]]:
    """At most ``n`` of ``points``, spread (farthest-point order from the first)."""
    pts = np.asarray(points, float)
    if len(pts) <= n:
        return [tuple(map(float, p)) for p in pts]
    return [tuple(map(float, pts[k])) for k in sorted(farthest_points(pts, n))]


def default_design(params_path=None):
    """The shaper node's design of a params file (its shaper section; the preset's by default)."""
    from pkm_msgs_py.robot import load_flat_params, preset_path
    from pkm_shaper.planning import ShaperConfig
    from pkm_shaper.shaper_params import DEFAULTS

    flat = {**DEFAULTS, **load_flat_params(params_path or preset_path("paper"))}
    family = str(flat["shaper.family"])
    return ShaperConfig(family if family != "none" else str(DEFAULTS["shaper.family"]),
                        str(flat["shaper.modes"]), str(flat["shaper.design"]))


def write_params_file(path, robot: RobotDescription, sensor=None) -> Path:
    """A ROS 2 params file of ``robot`` (its robot, control and limits sections) and, if given,
    its joint sensors (``sensor`` section): the kind of file ``--plant-params`` takes. Atomic."""
    from bringup_scripts.files import write_text_atomic
    from bringup_scripts.params_yaml import robot_params_text

    return write_text_atomic(path, robot_params_text(robot, sensor))


def random_robot(nominal: RobotDescription, seed: int, spread: float = 0.25, payload=(0.3, 0.8),
                 viscous: float = 0.05, coulomb: float = 0.05) -> RobotDescription:
    """A robot the model does not know (tests, benchmarks, the docs' sweep): m1, m2, J1, J2 each
    scaled by U(1 - spread, 1 + spread), payload mp ~ U(payload), viscous and Coulomb friction
    per joint ~ U(0, viscous), U(0, coulomb); seeded (numpy default_rng(seed))."""
    rng = np.random.default_rng(seed)

    def f(v):
        return float(v * rng.uniform(1 - spread, 1 + spread))

    return nominal.replace(m1=f(nominal.m1), m2=f(nominal.m2), J1=f(nominal.J1), J2=f(nominal.J2),
                           mp=float(rng.uniform(*payload)),
                           friction_viscous=tuple(float(v) for v in rng.uniform(0, viscous, 4)),
                           friction_coulomb=tuple(float(v) for v in rng.uniform(0, coulomb, 4)))
