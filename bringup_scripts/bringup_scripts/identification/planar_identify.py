"""Identification and calibration of any planar parallel manipulator (``robot.kind: planar``)
from (t, every joint's value, the actuator efforts): docs/identification.md, "Planar robots".

* :class:`PlanarSeries` the data, :func:`series_from_trace` from ``pkm simulate --trace``'s CSV;
* :func:`excitation_plan` poses that keep every chain away from its singularities (the planar
  singularity measures along every move), :func:`run_excitation` one run of the offline runner
  through them (unshaped steps, each left to decay; PD sampled at 1 kHz) with joint sensor noise
  and quantisation applied here (:func:`measured`);
* :func:`identify_planar` filtered derivatives (regressor.derivatives, as the five-bar's), the
  reduced equations of :class:`~bringup_scripts.identification.planar_regressor.PlanarRegressor`
  on the base set, least squares, the tuned description;
* :func:`planar_params_text` the tuned params file in the description's keys;
* :func:`pole_errors` and :func:`refined_pre` the checks: tuned vs true poles, the refined design
  made on the tuned model run on the true robot.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bringup_scripts.identification.planar_regressor import BaseSet, PlanarRegressor, base_set
from bringup_scripts.identification.regressor import (DEFAULT_CUTOFF_HZ, IdentificationError,
                                                      derivatives, position_noise)
from pkm_msgs_py.errors import RobotDescriptionError
from pkm_msgs_py.planar import PlanarDescription
from pkm_plant.planar_model import PlanarModel

__all__ = ["PlanarSeries", "PlanarIdentification", "coordinates_from_joints", "series_from_trace",
           "write_series_csv", "write_planar_recording",
           "excitation_plan", "run_excitation", "measured", "identify_planar", "tuned_description",
           "planar_params_text", "pole_errors", "refined_pre", "spread_poses", "perturbed"]


# ----------------------------------------------------------------------------- data
@dataclass(frozen=True)
class PlanarSeries:
    """t (S,) s equally spaced; joints (S, nj) every joint's value chain by chain (rad or m);
    effort (S, dof) the actuator efforts; ``effort_timing`` as regressor.JointSeries (``held``:
    the effort held over the period that ends at the sample, the sampled PD; ``sampled``: the
    effort at the sample); ``move_starts`` the reference steps' times (s)."""

    t: np.ndarray
    joints: np.ndarray
    effort: np.ndarray
    effort_timing: str = "held"
    move_starts: tuple[float, ...] = ()
    source: str = ""

    def __post_init__(self) -> None:
        n = len(self.t)
        if self.effort_timing not in ("held", "sampled"):
            raise IdentificationError(f"effort_timing = {self.effort_timing!r}: expected 'held' or 'sampled'")
        if np.ndim(self.joints) != 2 or np.shape(self.joints)[0] != n or np.ndim(self.effort) != 2 or \
                np.shape(self.effort)[0] != n:
            raise IdentificationError(f"{self.source or 'series'}: joints {np.shape(self.joints)} and effort "
                                      f"{np.shape(self.effort)} do not match t ({n},)")

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0


def coordinates_from_joints(model: PlanarModel, joints) -> np.ndarray:
    """The model's coordinates q (S, n) of joint values w (S, nj) = T q + w0, from the joints
    that define them (all but the platform joints of chains 2..: those are redundant, and a
    revolute's value may differ from the model's by a turn)."""
    w = np.asarray(joints, float)
    nj = model.T.shape[0]
    if w.shape[-1] != nj:
        raise IdentificationError(f"{w.shape[-1]} joint values per sample: the {model.desc.name} robot has "
                                  f"{nj} joints ({', '.join(model.desc.joint_names)})")
    rows = []
    j0 = 0
    for ci, c in enumerate(model.desc.chains):
        for k in range(len(c.joints)):
            if not (model.dof == 3 and ci > 0 and k == len(c.joints) - 1):
                rows.append(j0 + k)
        j0 += len(c.joints)
    Ts = model.T[rows]
    return np.linalg.solve(Ts, (w[..., rows] - model.w0[rows]).T).T if w.ndim == 2 else \
        np.linalg.solve(Ts, w[rows] - model.w0[rows])


def series_from_trace(path, desc: PlanarDescription, effort_timing: str = "held") -> PlanarSeries:
    """A ``pkm simulate --trace`` CSV (columns ``t``, every joint by name, ..., ``ref_<joint>``,
    ``effort_<joint>``): the joints and efforts of ``desc``, the reference steps' times from the
    ``ref_`` columns. A missing column is an IdentificationError naming it."""
    path = Path(path)
    with open(path, newline="") as fh:
        header = next(csv.reader(fh), None)
    if not header:
        raise IdentificationError(f"{path}: empty trace (expected a CSV header t, <joints>, ...)")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    col = {h: i for i, h in enumerate(header)}
    need = ["t", *desc.joint_names, *(f"effort_{a}" for a in desc.actuated_names)]
    missing = [c for c in need if c not in col]
    if missing:
        raise IdentificationError(f"{path}: no column {missing[0]!r} (the {desc.name} robot's trace has "
                                  + ", ".join(need) + "): is it a trace of this robot?")
    refs = [f"ref_{a}" for a in desc.actuated_names]
    starts: tuple[float, ...] = ()
    if "move" in col:
        starts = tuple(float(v) for v in data[data[:, col["move"]] > 0.5, col["t"]])
    elif all(r in col for r in refs):
        R = data[:, [col[r] for r in refs]]
        jump = np.flatnonzero(np.any(np.abs(np.diff(R, axis=0)) > 1e-9, axis=1))
        starts = tuple(float(data[k + 1, col["t"]]) for k in jump)
    return PlanarSeries(t=data[:, col["t"]], joints=data[:, [col[j] for j in desc.joint_names]],
                        effort=data[:, [col[f"effort_{a}"] for a in desc.actuated_names]],
                        effort_timing=effort_timing, move_starts=starts, source=str(path))


def write_series_csv(series: PlanarSeries, desc: PlanarDescription, path) -> Path:
    """The series as a trace CSV that :func:`series_from_trace` reads back: ``t``, every joint by
    name, ``effort_<joint>`` of the actuated ones, ``move`` (1 at a reference step)."""
    from bringup_scripts.files import atomic_path

    path = Path(path)
    starts = np.zeros(len(series.t))
    for t0 in series.move_starts:
        starts[min(int(np.searchsorted(series.t, t0 - 1e-9)), len(series.t) - 1)] = 1.0
    cols = np.column_stack([series.t, series.joints, series.effort, starts])
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", *desc.joint_names, *(f"effort_{a}" for a in desc.actuated_names), "move"])
        for row in cols:
            w.writerow([f"{v:.17g}" for v in row])
    return path


def write_planar_recording(series: PlanarSeries, directory, desc: PlanarDescription, goals=(),
                           namespace: str = "/pkm", sensor=None) -> Path:
    """The series as a rosbag2/MCAP recording of a planar robot's topics: ``joint_states`` with
    every joint by name (position, velocity by central differences, the actuators' efforts on the
    actuated joints and 0 elsewhere), ``goal`` (PointStamped: the platform's x, y) at each move
    start, ``/clock``; custom_data as a planar offline recording's (``robot`` the simulated
    robot ``{"preset", "kind": "planar", "params"}``, ``sensor``, ``scenario.control_rate`` from
    the effort timing)."""
    from geometry_msgs.msg import Point, PointStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header

    from bringup_scripts.recording.bag import BagWriter
    from bringup_scripts.recording.metadata import to_custom_data
    from pkm_msgs_py import convert as cv
    from pkm_msgs_py import topics as tp

    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    h = float(np.median(np.diff(series.t)))
    rate = None if series.effort_timing == "sampled" else 1.0 / h

    def doc(d):
        return {"preset": d.name, "kind": "planar", "params": d.to_flat()}

    custom = {"source": "offline", "namespace": ns, "calibration": True,
              "scenario": {"control_rate": rate, "trace_rate": 1.0 / h, "start": None, "goal": None},
              "robot": doc(desc)}
    if sensor is not None:
        custom["sensor"] = sensor.to_flat()
    names = list(desc.joint_names)
    act = [names.index(a) for a in desc.actuated_names]
    vel = np.gradient(series.joints, series.t, axis=0)
    eff = np.zeros_like(series.joints)
    eff[:, act] = series.effort
    topics = {"joint_states": JointState, "goal": PointStamped, tp.CLOCK: Clock}
    full = {rel: (rel if rel.startswith("/") else f"{ns}/{rel}") for rel in topics}
    qos = dict(tp.TOPICS)
    with BagWriter(directory, checkpoint_period_s=3600.0, checkpoint_messages=10**9,
                   custom_data=to_custom_data(custom)) as bag:
        for rel, cls in topics.items():
            entry = qos.get(rel)
            bag.add_topic(full[rel], f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}",
                          entry[1] if entry else None)
        starts = list(zip(series.move_starts, goals)) if goals else []
        k = 0
        for i, t in enumerate(series.t):
            t_ns = int(round(float(t) * 1e9))
            stamp = cv.ns_stamp(t_ns)
            while k < len(starts) and int(round(starts[k][0] * 1e9)) <= t_ns:
                s_ns = int(round(starts[k][0] * 1e9))
                g = starts[k][1]
                bag.write(full["goal"], PointStamped(header=Header(stamp=cv.ns_stamp(s_ns), frame_id="world"),
                                                     point=Point(x=float(g[0]), y=float(g[1]))), s_ns)
                k += 1
            msg = JointState(header=Header(stamp=stamp), name=names, position=series.joints[i].tolist(),
                             velocity=vel[i].tolist(), effort=eff[i].tolist())
            bag.write(full["joint_states"], msg, t_ns)
            bag.write(full[tp.CLOCK], Clock(clock=stamp), t_ns)
    return Path(directory)


def measured(joints: np.ndarray, noise_std: float = 2e-5, resolution: float = 2 * math.pi / 2**18,
             seed: int = 0) -> np.ndarray:
    """Joint readings of the true values (S, nj): white noise of ``noise_std`` (rad or m) then
    quantisation to ``resolution``, as pkm_plant.sensor does for the five-bar's four joints."""
    rng = np.random.default_rng(seed)
    w = np.asarray(joints, float)
    if noise_std > 0:
        w = w + noise_std * rng.standard_normal(w.shape)
    return resolution * np.round(w / resolution) if resolution > 0 else w


# ----------------------------------------------------------------------------- excitation
def _regular(model: PlanarModel, poses: np.ndarray, margin: float) -> np.ndarray:
    """True where every pose of (k, dof) is reachable and both singularity measures exceed
    ``margin`` (type 2: sigma ratio of the homogenised A; type 1: min normalised |b_i|)."""
    q, ok = model.ik_many(poses)
    ms = model.measures_many(q)
    with np.errstate(invalid="ignore"):
        return ok & (ms["A_sigma_ratio"] > margin) & (ms["B_min_abs_normalised"] > margin)


@dataclass(frozen=True)
class PlanarExcitation:
    """Unshaped steps from ``start`` through ``goals`` (poses), one every ``decay_s``."""

    start: tuple[float, ...]
    goals: tuple[tuple[float, ...], ...]
    decay_s: float

    @property
    def duration_s(self) -> float:
        return self.decay_s * (len(self.goals) + 1)

    def move_times(self) -> np.ndarray:
        return self.decay_s * (1 + np.arange(len(self.goals)))


def excitation_plan(desc: PlanarDescription, moves: int = 24, decay_s: float = 2.5, seed: int = 0,
                    step: tuple[float, float] = (0.02, 0.1), turn_deg: tuple[float, float] = (3.0, 15.0),
                    radius: float = 0.12, margin: float = 0.2, simulate: bool = True) -> PlanarExcitation:
    """``moves`` steps of ``step`` m (and for dof 3 ``turn_deg`` of platform turn, either sign)
    in random directions from home, every pose within ``radius`` m (and 20 deg) of home, with
    both singularity measures above ``margin`` at every pose and along every move: the straight
    line to the goal in the task space and, since an unshaped step moves the actuated joints
    rather than the platform in a straight line, the configurations of the actuated joints'
    straight line (forward kinematics in the assembly mode), both 30 % beyond the goal (the
    overshoot). With ``simulate`` (the default) each move is also run on the model (an unshaped
    step from rest, continuous PD, its first 0.6 s: the largest swings) and kept only if its path
    stays above half the margin: the transient of a step can swing the platform far from both lines (a
    3-RPR's turns by 25 deg more than its goal's). Raises IdentificationError if the workspace
    near home leaves no such move."""
    m = PlanarModel(desc)
    rng = np.random.default_rng(seed)
    home = np.array(desc.home, float)
    cur = home.copy()
    q_cur = m.ik(cur)
    goals: list[tuple[float, ...]] = []
    s = np.linspace(0.0, 1.3, 27)[:, None]
    for _ in range(moves):
        for _attempt in range(400):
            g = cur.copy()
            a = rng.uniform(0, 2 * math.pi)
            d = rng.uniform(*step)
            g[:2] += d * np.array([math.cos(a), math.sin(a)])
            if desc.dof == 3:
                g[2] += math.radians(rng.uniform(*turn_deg)) * rng.choice([-1.0, 1.0])
                if abs(g[2] - home[2]) > math.radians(20):
                    continue
            if np.hypot(*(g[:2] - home[:2])) > radius:
                continue
            if not _regular(m, cur + s * (g - cur), margin).all():
                continue
            q_goal = _joint_path(m, q_cur, g, margin)
            if q_goal is not None and (not simulate or _simulated_ok(m, cur, g, min(decay_s, 0.6),
                                                                   0.5 * margin)):
                break
        else:
            raise IdentificationError(f"excitation_plan: no regular move of {step[0]:g}-{step[1]:g} m from "
                                      f"{np.round(cur, 4).tolist()} within {radius:g} m of home (margin "
                                      f"{margin:g}); lower the margin or the step")
        goals.append(tuple(float(v) for v in g))
        cur, q_cur = g, q_goal
    return PlanarExcitation(start=tuple(float(v) for v in home), goals=tuple(goals), decay_s=decay_s)


def _joint_path(m: PlanarModel, q0: np.ndarray, goal, margin: float, samples: int = 14) -> np.ndarray | None:
    """The goal's configuration (IK near q0) if every configuration on the actuated joints'
    straight line from q0 to it, and 30 % beyond, assembles (forward kinematics from the previous
    one, the assembly mode kept) with both singularity measures above ``margin``; else None."""
    from pkm_plant.planar_model import PlanarKinematicsError

    try:
        q1 = m.ik(goal, near=q0)
    except PlanarKinematicsError:
        return None
    a0, a1 = m.actuated(q0), m.actuated(q1)
    q = q0
    for s in np.linspace(1.3 / samples, 1.3, samples):
        try:
            q = m.fk(a0 + s * (a1 - a0), q)
        except PlanarKinematicsError:
            return None
        ms = m.measures(q)
        if not (ms["A_sigma_ratio"] > margin and ms["B_min_abs_normalised"] > margin):
            return None
    return q1


def _simulated_ok(m: PlanarModel, start, goal, duration: float, margin: float) -> bool:
    """True if the unshaped step start -> goal on the model (from rest, continuous PD) keeps both
    singularity measures above ``margin`` (every 20 ms)."""
    from bringup_scripts.simulation.planar_runner import PlanarScenario, run_planar
    from pkm_plant.plant import PlantFault

    try:
        run = run_planar(m, PlanarScenario(start=tuple(start), goal=tuple(goal), duration=duration,
                                           trace_rate=50.0))
    except (PlantFault, ValueError):
        return False
    ms = m.measures_many(run.q)
    with np.errstate(invalid="ignore"):
        return bool(np.all(ms["A_sigma_ratio"] > margin) and np.all(ms["B_min_abs_normalised"] > margin))


class _Steps:
    """A reference of steps (the runner's reference-source interface, ``sample`` and ``segment``):
    ``initial`` before the first knot, ``values[k]`` from ``knots[k]`` on; the same values as a
    PiecewiseLinear of zero slopes, without its per-call cost (a thousand calls per second of a
    sampled run)."""

    def __init__(self, knots, values, initial):
        self.knots = [float(t) for t in knots]
        self.values = [np.asarray(initial, float)] + [np.asarray(v, float) for v in values]
        self.zero = np.zeros(self.values[0].size)

    def _at(self, t: float) -> int:
        import bisect

        return bisect.bisect_right(self.knots, t)

    def sample(self, t, x):
        return self.values[self._at(t)].copy(), self.zero.copy()

    def segment(self, t, x):
        k = self._at(t)
        t_next = self.knots[k] if k < len(self.knots) else math.inf
        return t, self.values[k].copy(), self.zero.copy(), t_next


def run_excitation(plan: PlanarExcitation, true: PlanarDescription, nominal: PlanarDescription | None = None,
                   control_rate: float | None = 1000.0, noise_std: float = 2e-5,
                   resolution: float = 2 * math.pi / 2**18, seed: int = 0, sensor=None):
    """(PlanarSeries of the readings, the run) of the true robot through the plan: the reference
    the actuated joint values of the nominal model's IK at each goal (the geometry is the
    same). The readings: with ``sensor`` (pkm_plant.sensor.SensorSettings, a sampled run) the
    runner's joint sensors, which the PD law reads as the graph's controller does (the series
    holds the readings at the control instants and the effort held over each period); else
    noise_std and resolution applied to the true joints afterwards (:func:`measured`)."""
    from bringup_scripts.simulation.planar_runner import PlanarScenario, run_planar

    nom = PlanarModel(nominal or true)
    q = nom.ik(plan.start)
    knots, vals = [], []
    for tk, g in zip(plan.move_times(), plan.goals):
        q = nom.ik(g, near=q)
        knots.append(tk)
        vals.append(nom.actuated(q))
    qa0 = nom.actuated(nom.ik(plan.start))
    ref = _Steps(knots, vals, qa0)
    sc = PlanarScenario(start=plan.start, goal=plan.start, duration=plan.duration_s,
                        control_rate=control_rate)
    timing = "held" if control_rate is not None else "sampled"
    starts = tuple(float(t) for t in knots)
    if sensor is not None and sensor.enabled and control_rate is not None:
        run = run_planar(true, sc, ref, sensor=sensor)
        k = np.searchsorted(run.t, run.measured_t - 1e-9)
        k = np.minimum(k, len(run.t) - 1)
        if np.abs(run.t[k] - run.measured_t).max() > 1e-9:
            raise IdentificationError("run_excitation: the sensor readings are not at the output samples")
        series = PlanarSeries(t=run.measured_t.copy(), joints=run.measured_w.copy(), effort=run.efforts[k],
                              effort_timing=timing, move_starts=starts, source="excitation run")
        return series, run
    run = run_planar(true, sc, ref)
    w = measured(run.joints, noise_std, resolution, seed)
    return PlanarSeries(t=run.t, joints=w, effort=run.efforts, effort_timing=timing, move_starts=starts,
                        source="excitation run"), run


# ----------------------------------------------------------------------------- identification
@dataclass
class PlanarIdentification:
    """What :func:`identify_planar` found: the base set, the estimates of its combinations
    (``values``, ``std``), the nominal's, the tuned description and how its values were set."""

    base: BaseSet
    values: np.ndarray
    std: np.ndarray
    nominal_values: np.ndarray
    tuned: PlanarDescription
    how: str
    samples: int
    duration_s: float
    noise: float
    cutoff_hz: float | None
    residual_rms: float
    effort_rms: float
    condition: float
    seconds: float
    held_at_zero: list[str] = field(default_factory=list)

    def rows(self) -> list[dict]:
        return [{"combination": self.base.describe(i), "estimate": float(self.values[i]),
                 "ci95": float(1.96 * self.std[i]), "nominal": float(self.nominal_values[i])}
                for i in range(self.base.rank)]

    def lines(self) -> list[str]:
        lp = f"{self.cutoff_hz:g} Hz" if self.cutoff_hz else "none"
        out = [f"identified {self.tuned.name} from {self.duration_s:.1f} s ({self.samples} samples, "
               f"position noise {self.noise:.2g}, low-pass {lp}) in {self.seconds:.2f} s",
               f"  fit residual {self.residual_rms:.3g} of {self.effort_rms:.3g} rms "
               f"({100 * self.residual_rms / max(self.effort_rms, 1e-300):.2f} %), "
               f"condition {self.condition:.3g}",
               f"  {self.base.rank} identifiable combinations of {len(self.base.names)} parameters:"]
        for r in self.rows():
            out.append(f"    {r['estimate']:11.5g} ± {r['ci95']:.2g}  (nominal {r['nominal']:.5g})  "
                       f"{r['combination']}")
        if self.base.dependent:
            out.append("  not identifiable on their own (kept at the model's values): "
                       + ", ".join(self.base.names[j] for j in self.base.dependent))
        if self.base.inert:
            out.append("  no effect on the motion (kept): "
                       + ", ".join(self.base.names[j] for j in self.base.inert))
        if self.held_at_zero:
            out.append("  held at 0: " + ", ".join(self.held_at_zero))
        out.append(f"  tuned description: {self.how}")
        return out

    def to_dict(self) -> dict:
        return {"robot": self.tuned.name, "duration_s": self.duration_s, "samples": self.samples,
                "noise": self.noise, "cutoff_hz": self.cutoff_hz, "residual_rms": self.residual_rms,
                "effort_rms": self.effort_rms, "condition": self.condition, "seconds": self.seconds,
                "base": self.base.to_dict(), "estimates": self.rows(), "held_at_zero": self.held_at_zero,
                "tuned_how": self.how}


#: Half the width of regressor.derivatives' Savitzky-Golay stencil (9 samples), and one more.
_STENCIL_HALF = 5


def _equations(reg: PlanarRegressor, s: PlanarSeries, cols: list[int], cutoff, guard_s, margin: float,
               min_speed: float, chunk: int = 8000):
    """(W (k dof, r), y (k dof,)) of one series on the base columns ``cols``."""
    m = reg.model
    n = len(s.t)
    dt = float(np.median(np.diff(s.t)))
    tau = np.asarray(s.effort, float)
    if s.effort_timing == "held":
        tau = np.vstack([0.5 * (tau[:-1] + tau[1:]), tau[-1:]])
    qm = coordinates_from_joints(m, s.joints)
    q, qd, qdd, tau_f = derivatives(dt, qm, tau, cutoff)
    guard = guard_s if guard_s is not None else (3.0 / cutoff if cutoff else 0.0)
    g = max(int(math.ceil(guard / dt)), 0) + 5
    use = np.ones(n, bool)
    use[:g] = use[n - g:] = False
    if s.effort_timing == "held":
        use[-g - 1:] = False
    for t0 in s.move_starts:
        k = int(np.searchsorted(s.t, t0 - 1e-9))
        use[max(k - g - 1, 0):k + g + 1] = False
    ms = m.measures_many(q[::10])
    reg_ok = np.repeat((ms["A_sigma_ratio"] > margin) & (ms["B_min_abs_normalised"] > margin), 10)[:n]
    use &= reg_ok
    if min_speed > 0:
        # a joint slower than min_speed: Coulomb friction may be switching there, and the
        # differentiation stencil (9 samples) carries that kink to its neighbours: they go too
        slow = ~(np.abs(qd @ m.T.T) >= min_speed).all(axis=1)
        use &= ~(np.convolve(slow.astype(float), np.ones(2 * _STENCIL_HALF + 1), "same") > 0)
    idx = np.flatnonzero(use)
    Ws, ys = [], []
    for a in range(0, idx.size, chunk):
        k = idx[a:a + chunk]
        R, N = reg.reduced(q[k], qd[k], qdd[k])
        Ws.append(R[:, :, cols].reshape(-1, len(cols)))
        ys.append(reg.reduced_effort(N, tau_f[k]).reshape(-1))
    if not Ws:
        return np.zeros((0, len(cols))), np.zeros(0)
    return np.vstack(Ws), np.concatenate(ys)


def tuned_description(reg: PlanarRegressor, bs: BaseSet, beta: np.ndarray, nominal: PlanarDescription,
                      name: str = "tuned") -> tuple[PlanarDescription, str]:
    """The description that reproduces the identified combinations ``beta``: every parameter that
    is not identifiable on its own (or has no effect) at the model's value, each combination put
    in the parameter that stands for it (``base``). If that gives a body a negative mass or
    inertia about its mass centre, the values closest to the model's in relative terms
    (the minimum of sum(((pi - pi_nom) / s)^2) subject to combination @ pi = beta, s the nominal
    value or a tenth of the largest of its kind) instead."""
    pi0 = reg.values(nominal)
    C = bs.combination
    pi = pi0.copy()
    pi[bs.base] = beta - (C @ pi0 - pi0[bs.base])
    try:
        return reg.description(pi, name), "each combination in its first parameter, the rest the model's"
    except RobotDescriptionError:
        pass
    kinds = np.array([p.kind for p in reg.parameters])
    s = np.abs(pi0).copy()
    for k in set(kinds):
        sel = kinds == k
        s[sel & (s <= 0)] = max(float(np.abs(pi0[sel]).max()), 1e-3) * 0.1
    D2 = np.diag(s ** 2)
    pi = pi0 + D2 @ C.T @ np.linalg.solve(C @ D2 @ C.T, beta - C @ pi0)
    try:
        return reg.description(pi, name), "the values closest to the model's reproducing the combinations"
    except RobotDescriptionError as exc:
        raise IdentificationError(f"the identified combinations fit no robot with non-negative masses and "
                                  f"inertias ({exc}); check the efforts' units") from None


def identify_planar(series: list[PlanarSeries], nominal: PlanarDescription, cutoff_hz: float | None = None,
                    guard_s: float | None = None, margin: float = 0.05, min_speed: float = 0.03,
                    condition_limit: float = 1e7, name: str | None = None) -> PlanarIdentification:
    """Identify the base combinations of ``nominal``'s parameters from the series; the tuned
    description (:func:`tuned_description`). The cut-off as the five-bar's (none for noise-free
    positions, else 25 Hz); the friction combinations held >= 0 (a bounded solve)."""
    t0 = time.perf_counter()
    reg = PlanarRegressor(nominal)
    bs = base_set(reg)
    noise = max((position_noise(coordinates_from_joints(reg.model, s.joints)) for s in series), default=0.0)
    cutoff = cutoff_hz if cutoff_hz is not None else (None if noise < 1e-9 else DEFAULT_CUTOFF_HZ)
    parts = [_equations(reg, s, bs.base, cutoff, guard_s, margin, min_speed) for s in series]
    W = np.vstack([p[0] for p in parts])
    y = np.concatenate([p[1] for p in parts])
    r = bs.rank
    if W.shape[0] < 4 * r:
        raise IdentificationError(f"too short: {W.shape[0] // reg.model.dof} usable samples for {r} "
                                  f"combinations (need {4 * r // reg.model.dof}; record longer moves away "
                                  "from singularities)")
    scale = np.linalg.norm(W, axis=0)
    if (scale <= 1e-12 * scale.max()).any():
        dead = [bs.describe(i) for i in np.flatnonzero(scale <= 1e-12 * scale.max())]
        raise IdentificationError(f"not exciting enough: the data does not move {dead[0]} (record moves of "
                                  "several sizes)")
    Wsc = W / scale
    G = Wsc.T @ Wsc
    ev, V = np.linalg.eigh(G)
    cond = float(math.sqrt(max(ev[-1], 0.0) / ev[0])) if ev[0] > 0 else math.inf
    if not cond < condition_limit:
        v = V[:, 0]
        big = np.argsort(-np.abs(v))[:3]
        combo = " ".join(f"{v[i] / abs(v[big[0]]):+.2f} [{bs.describe(i)}]" for i in big if abs(v[i]) > 0.05)
        raise IdentificationError(f"not exciting enough: the data cannot separate {combo} (condition "
                                  f"number {cond:.3g} > {condition_limit:.3g}); add moves of other sizes "
                                  "and directions")
    L = np.linalg.cholesky(G)
    z = np.linalg.solve(L, Wsc.T @ y)
    xs = np.linalg.solve(L.T, z)
    fric = np.array([reg.parameters[j].kind in ("fv", "fc") for j in bs.base])
    held: list[str] = []
    if (xs[fric] < 0).any():
        from scipy.optimize import lsq_linear

        lo = np.where(fric, 0.0, -np.inf)
        res = lsq_linear(L.T, z, bounds=(lo, np.full(r, np.inf)), method="bvls")
        xs = res.x
        held = [bs.describe(i) for i in np.flatnonzero((res.active_mask != 0) & fric)]
    beta = xs / scale
    res_v = y - W @ beta
    sigma2 = float(res_v @ res_v) / max(len(y) - r, 1)
    std = np.sqrt(np.clip(np.diag(np.linalg.inv(G)) * sigma2, 0, None)) / scale
    tuned, how = tuned_description(reg, bs, beta, nominal, name or f"{nominal.name}-tuned")
    return PlanarIdentification(
        base=bs, values=beta, std=std, nominal_values=bs.combination @ reg.values(nominal), tuned=tuned,
        how=how,
        samples=len(y) // reg.model.dof, duration_s=float(sum(s.duration for s in series)), noise=noise,
        cutoff_hz=cutoff, residual_rms=float(np.sqrt(np.mean(res_v ** 2))),
        effort_rms=float(np.sqrt(np.mean(y ** 2))), condition=cond, seconds=time.perf_counter() - t0,
        held_at_zero=held)


# ----------------------------------------------------------------------------- the params file
def planar_params_text(ident: PlanarIdentification, nominal_sections: dict | None = None,
                       source: str = "") -> str:
    """The tuned description as a params file in the description's keys (robot, control, limits
    from it; every other section of the nominal file as it was), with the identified
    combinations and their 95 % intervals in the header."""
    from bringup_scripts.params_yaml import params_text, robot_sections

    sections = dict(nominal_sections or {})
    for k, v in robot_sections(ident.tuned).items():
        sections[k] = v
    header = [f"tuned by pkm identify from {ident.duration_s:.1f} s of joint states"
              + (f" (nominal {source})" if source else ""),
              f"{ident.base.rank} identifiable combinations (estimate, 95 % interval):"]
    header += [f"  {r['estimate']:.6g} +- {r['ci95']:.2g}: {r['combination']}" for r in ident.rows()]
    header.append(f"masses, mass centres and inertias: {ident.how}")
    return params_text(sections, header=header)


def write_planar_params(ident: PlanarIdentification, out, nominal_file=None, source: str = ""):
    """:func:`planar_params_text` into ``out`` (atomic), keeping the node settings of the nominal
    params file ``nominal_file`` (``params_file.nominal_sections``) if there is one; the path."""
    from pathlib import Path

    from bringup_scripts.files import atomic_path
    from bringup_scripts.identification.params_file import nominal_sections

    sections = nominal_sections(nominal_file) if nominal_file else {}
    out = Path(out)
    with atomic_path(out) as tmp:
        Path(tmp).write_text(planar_params_text(ident, sections, source))
    return out


def write_report_folder(folder, doc: dict, title: str, lines) -> list[str]:
    """``folder``/report.json (``doc``) and report.md (``title``, the text ``lines``), each written
    atomically (the folder created); their paths."""
    import json
    from pathlib import Path

    from bringup_scripts.files import write_text_atomic

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    js = write_text_atomic(folder / "report.json", json.dumps(doc, indent=1))
    md = write_text_atomic(folder / "report.md", f"# {title}\n\n```\n" + "\n".join(lines) + "\n```\n")
    return [str(js), str(md)]


# ----------------------------------------------------------------------------- checks
def perturbed(desc: PlanarDescription, seed: int, spread: float = 0.2, friction: float = 0.03,
              com: bool = True) -> PlanarDescription:
    """A robot that differs from ``desc``: every mass, inertia (and mass centre) x U(1 - spread,
    1 + spread), the platform's too, friction per joint viscous and Coulomb ~ U(0, friction)."""
    rng = np.random.default_rng(seed)

    def f(v):
        return tuple(float(x * rng.uniform(1 - spread, 1 + spread)) for x in v)

    chains = []
    import dataclasses

    for c in desc.chains:
        chains.append(dataclasses.replace(c, masses=f(c.masses), inertias=f(c.inertias),
                                          com=f(c.com) if com else c.com))
    nj = desc.n_joints
    out = desc.replace(chains=tuple(chains), platform_mass=f([desc.platform_mass])[0],
                       platform_inertia=f([desc.platform_inertia])[0],
                       friction_viscous=tuple(rng.uniform(0, friction, nj)),
                       friction_coulomb=tuple(rng.uniform(0, friction, nj)))
    object.__setattr__(out, "name", f"{desc.name}-true{seed}")
    return out


def spread_poses(desc: PlanarDescription, n: int = 6, radius: float = 0.1, margin: float = 0.2,
                 seed: int = 1) -> list[tuple[float, ...]]:
    """n regular poses spread over the workspace near home (farthest-point picks from a random
    set within ``radius`` m and 15 deg of home, both singularity measures above ``margin``)."""
    m = PlanarModel(desc)
    rng = np.random.default_rng(seed)
    home = np.array(desc.home, float)
    cand = np.tile(home, (600, 1))
    cand[:, :2] += rng.uniform(-radius, radius, (600, 2))
    if desc.dof == 3:
        cand[:, 2] += np.radians(rng.uniform(-15, 15, 600))
    cand = cand[_regular(m, cand, margin) & (np.hypot(*(cand[:, :2] - home[:2]).T) <= radius)]
    pick = [0]
    d = np.linalg.norm(cand[:, :2] - cand[0, :2], axis=1)
    while len(pick) < min(n, len(cand)):
        k = int(np.argmax(d))
        pick.append(k)
        d = np.minimum(d, np.linalg.norm(cand[:, :2] - cand[k, :2], axis=1))
    return [tuple(float(v) for v in cand[k]) for k in pick]


def pole_errors(tuned: PlanarDescription, true: PlanarDescription, poses) -> dict:
    """Per pose and mode the tuned model's pole against the true robot's: the largest relative
    error in frequency and in damping ratio (pkm_shaper.planar_modal, viscous friction in)."""
    from pkm_shaper.planar_modal import planar_modes

    mt, mu = PlanarModel(true), PlanarModel(tuned)
    rows = []
    for p in poses:
        q = mt.ik(p)
        a, b = planar_modes(mu, q, shapes=False), planar_modes(mt, q, shapes=False)
        for x, y in zip(a, b):
            rows.append({"pose": list(p), "mode": y.label, "f_true": y.f_hz, "f_tuned": x.f_hz,
                         "zeta_true": y.zeta, "zeta_tuned": x.zeta,
                         "df": abs(x.f_hz / y.f_hz - 1.0), "dzeta": abs(x.zeta / y.zeta - 1.0)})
    return {"rows": rows, "max_df": max(r["df"] for r in rows), "max_dzeta": max(r["dzeta"] for r in rows)}


def refined_pre(design_on: PlanarDescription, true: PlanarDescription, start, goal, duration: float = 1.5,
                control_rate: float | None = 1000.0, design: str = "refined") -> dict:
    """PRE (%) on the true robot of the ZV (all modes) design made on ``design_on`` for the move
    start -> goal (the unshaped step on the true robot the baseline)."""
    from bringup_scripts.simulation.planar_metrics import planar_comparison_metrics
    from bringup_scripts.simulation.planar_runner import PlanarScenario, run_planar
    from pkm_shaper.planar_planning import PlanarShapedReference
    from pkm_shaper.planning import ShaperConfig

    sc = PlanarScenario(start=tuple(start), goal=tuple(goal), duration=duration, control_rate=control_rate)
    model = PlanarModel(design_on)
    x0 = model.rest_state(sc.start)
    # the reference runs live in the loop, as the graph's shaper and simulate_planar_move: the
    # goal taken at its time, the refined design from the state it reads there
    ref = PlanarShapedReference(model, ShaperConfig("zv", "all", design), x0[:model.n],
                                control_rate=control_rate)
    ref.queue_goal(sc.goal_time, sc.goal)
    sh = run_planar(true, sc, ref)
    t_s = ref.last_impulse_time()      # after the run: read right after add_goal it was the seed's
    un = run_planar(true, sc)
    met = planar_comparison_metrics(sh, un, t_s)
    return {"pre_pct": float(met["pre_pct"]), "t_s": float(t_s), "design": design}
