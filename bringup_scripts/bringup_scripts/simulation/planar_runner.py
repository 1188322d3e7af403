"""The offline runner of a planar parallel manipulator (``robot.kind: planar``): plant + PD + a
reference source in one process, no ROS; and one move, unshaped and shaped, with its metrics.

The five-bar's runner (:mod:`bringup_scripts.simulation.runner`) for any
:class:`pkm_msgs_py.planar.PlanarDescription`: the same :class:`PlanarScenario` (a
runner.Scenario whose start and goal are platform poses (x, y) or (x, y, phi), m and rad), the
same reference-source interface (``segment(t, x)`` for continuous PD, ``sample(t, x)`` for PD
sampled at the control rate and held), in the reference's channels the dof actuated joint
values. Each interval is one call of the closed-loop step of :mod:`pkm_plant.planar_loop`, the
one the shaper's model-based design predicts with (pkm_shaper.planar_prediction).

:func:`simulate_planar_move` is :func:`bringup_scripts.simulation.move.simulate_move` for a
planar robot: the unshaped step, the shaped move by pkm_shaper.planar_planning's
PlanarShapedReference (every family and design), the metrics of
:mod:`bringup_scripts.simulation.planar_metrics`, and the ``pkm simulate --json`` document.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bringup_scripts.simulation.planar_metrics import planar_comparison_metrics, planar_move_metrics
from bringup_scripts.simulation.runner import RunnerError, Scenario, SignalReference, output_times
from pkm_msgs_py.planar import PlanarDescription
from pkm_plant import planar_dynamics as pdyn
from pkm_plant import planar_stepping as pstep
from pkm_plant import planar_loop
from pkm_plant.closed_loop import interval_stops
from pkm_plant.integrators import METHODS
from pkm_plant.plant import PlantFault
from pkm_plant.planar_model import PlanarModel
from pkm_plant.planar_plant import make_control
from pkm_plant.sensor import SensorModel, SensorSettings
from pkm_shaper.signals import PiecewiseLinear

__all__ = ["PlanarScenario", "PlanarRunResult", "PlanarMoveOutcome", "run_planar", "simulate_planar_move",
           "write_planar_trace", "trace_columns", "as_model", "coordinates_of_joints"]


def as_model(robot: PlanarModel | PlanarDescription) -> PlanarModel:
    return robot if isinstance(robot, PlanarModel) else PlanarModel(robot)


@dataclass(frozen=True)
class PlanarScenario(Scenario):
    """runner.Scenario with ``start``, ``goal`` platform poses: (x, y) for dof 2, (x, y, phi)
    for dof 3 (m, rad)."""

    def _check_points(self) -> None:
        n = len(self.start)
        for name in ("start", "goal"):
            v = tuple(getattr(self, name))
            if len(v) not in (2, 3) or len(v) != n or not all(math.isfinite(float(c)) for c in v):
                raise RunnerError(f"{name} = {v!r}: expected x, y (m) or x, y, phi (m, rad), finite, "
                                  "start and goal alike")


@dataclass
class PlanarRunResult:
    """Time series of a planar run (rows = output samples)."""

    t: np.ndarray          # (N,) s
    x: np.ndarray          # (N, 2n) [q, qd] in the model's coordinates
    pose: np.ndarray       # (N, 3) platform x, y (m), phi (rad; 0 for dof 2), continuous
    joints: np.ndarray     # (N, nj) every joint's value w = T q + w0 (rad or m): revolute ones in
    #                        [-pi, pi) at t = 0, continuous from there
    qa: np.ndarray         # (N, dof) actuated joint values
    efforts: np.ndarray    # (N, dof) actuator efforts (N m or N)
    ref: np.ndarray        # (N, dof) reference of the actuated joints
    ref_dot: np.ndarray    # (N, dof)
    residual: np.ndarray   # (N,) |C(q)|_inf (m)
    energy: np.ndarray     # (N,) J, residual energy about the goal
    q_start: np.ndarray
    q_goal: np.ndarray
    qa_start: np.ndarray
    qa_goal: np.ndarray
    start: np.ndarray      # (3,) pose (phi 0 for dof 2)
    goal: np.ndarray
    max_drift: float
    min_type2_ratio: float  # smallest type-2 sigma ratio along the run (every 10 ms)
    model: PlanarModel
    scenario: Scenario
    shaper: dict | None = None
    # sampled timing with joint sensors (pkm_plant.sensor): what the controller and shaper read
    # at each control instant t_k, every joint in the run's ``joints`` convention
    measured_t: np.ndarray | None = None     # (K,) s
    measured_w: np.ndarray | None = None     # (K, nj) joint readings (rad or m) of w = T q + w0
    measured_wd: np.ndarray | None = None    # (K, nj) their rates

    @property
    def q(self) -> np.ndarray:
        return self.x[:, :self.model.n]

    @property
    def qd(self) -> np.ndarray:
        return self.x[:, self.model.n:]


def _pose3(p) -> np.ndarray:
    p = np.asarray(p, float)
    return np.concatenate([p, [0.0]]) if p.size == 2 else p.copy()


def run_planar(robot: PlanarModel | PlanarDescription, scenario: Scenario, reference=None,
               sensor: SensorSettings | None = None) -> PlanarRunResult:
    """Simulate ``scenario`` (start at rest at IK(start)); ``reference`` (a reference source in the
    actuated joint values) defaults to the unshaped step to IK(goal) at ``goal_time``.

    ``sensor``: the robot's joint sensors (pkm_plant.sensor, every joint chain by chain). In
    sampled timing the reference source and the PD law read the joints as measured at each t_k
    (the model's state solved from the readings, :func:`coordinates_of_joints`), the PD effort
    held over the period, as the graph's controller does; the run keeps the readings
    (``measured_*``). Continuous PD reads the true state: sensor effects there are refused.

    Raises PlantFault (diverged, lost the loop closure), PlanarKinematicsError (a pose out of reach)."""
    m = as_model(robot)
    if len(scenario.start) != m.dof:
        raise RunnerError(f"start {tuple(scenario.start)!r}: the {m.desc.name} robot has dof {m.dof}")
    s = scenario.integrator
    if s.method == "adaptive":
        raise RunnerError("integrator = 'adaptive': the planar plant has the fixed-step methods "
                          "(ode3, rk4, ode5)")
    sampled = scenario.control_rate is not None
    meter = SensorModel(sensor, n_joints=m.desc.n_joints) if sensor is not None and sensor.enabled else None
    if meter is not None and not sampled:
        raise RunnerError("sensor effects (noise, quantisation) act on the joints a sampled controller "
                          "reads; continuous PD reads the true state: set a control rate")
    x = m.rest_state(scenario.start)
    q_start = x[:m.n].copy()
    q_goal = m.ik(scenario.goal, near=q_start)
    qa0, qa1 = m.actuated(q_start), m.actuated(q_goal)
    if reference is None:
        reference = SignalReference(PiecewiseLinear.step(scenario.goal_time, qa0, qa1))
    T = scenario.duration
    t_out = output_times(scenario)
    n = t_out.size + 1
    n2 = 2 * m.n
    t_all = np.empty(n)
    x_all = np.empty((n, n2))
    aux = np.empty((n, pdyn.N_AUX))
    ref = np.empty((n, m.dof))
    ref_dot = np.empty((n, m.dof))
    t_all[0] = 0.0
    x_all[0] = x
    c = make_control(m, mode="pd")
    wk, loop = pstep.make_loop_work(m.mdl, m.n)
    stops = np.empty(t_out.size + 2)
    flags = np.zeros(t_out.size + 2, dtype=np.bool_)
    state = np.array([0.0, 0.0, 1.0, 0.0])          # [-, max drift, rows written, t_fail]
    method = METHODS[s.method]
    args = (c, m.mdl, float(s.dt), method, float(s.alpha), float(s.beta), int(s.projection_iterations), x_all,
            aux, state, wk, loop)
    t, i_out = 0.0, 0
    revolute = np.array([j == "R" for c in m.desc.chains for j in c.joints])
    # the trace's joints: revolute ones from [-pi, pi) at t = 0 on, continuous (``joints`` below)
    shift = np.where(revolute, 2 * np.pi * np.floor((m.joint_values(q_start) + np.pi) / (2 * np.pi)), 0.0)
    seen: list[tuple[float, np.ndarray, np.ndarray]] = []

    def read(t_k: float, xk: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(the state as read at t_k, joint readings, rates) through the sensors, which read the
        joint values as joint_states carries them (w = T q + w0, the model's, not wrapped)."""
        w, wd = meter.measure(t_k, m.joint_values(xk[:m.n]), m.T @ xk[m.n:])
        if not seen or seen[-1][0] != t_k:
            seen.append((t_k, w, wd))
        q, qd = coordinates_of_joints(m, w[None, :], wd[None, :])
        return np.concatenate([q[0], qd[0]]), w, wd

    if sampled:
        r, v = reference.sample(0.0, x if meter is None else read(0.0, x)[0])
    else:
        _, r, v, _ = reference.segment(0.0, x)
    ref[0], ref_dot[0] = r, v
    h = 1.0 / scenario.control_rate if sampled else 0.0
    n_periods = int(round(T * scenario.control_rate)) if sampled else 0
    k = 0
    no_sample = np.zeros(t_out.size + 2, dtype=np.bool_)
    e0 = None
    while t < T - 1e-12:
        if sampled:
            if meter is not None:
                x_seen, w_m, wd_m = read(t, x)
                r, v = reference.sample(t, x_seen)
                r, v = np.asarray(r, float), np.asarray(v, float)
                # the PD law on the readings (pkm_msgs_py.control_law), held over the period
                tau = np.clip(m.kp * (r - w_m[m.act]) + m.kd * (v - wd_m[m.act]), -m.tau_max, m.tau_max)
                e0 = tau if e0 is None else e0
            else:
                r, v = reference.sample(t, x)
                r, v = np.asarray(r, float), np.asarray(v, float)
            t_end = min((k + 1) * h, T) if k + 1 < n_periods else T
            k += 1
        else:
            t_ref, r, v, t_next = reference.segment(t, x)
            r, v = np.asarray(r, float), np.asarray(v, float)
            t_end = min(float(t_next), T)
            if not t_end > t:
                raise RunnerError(f"reference segment at t = {t!r} does not advance (next {t_next!r})")
        m_st, i_out_next = interval_stops(t, t_end, t_out, i_out, stops, flags)
        row0 = int(state[2])
        if meter is not None:
            planar_loop.set_reference(c, pdyn.MODE_HOLD, t, r, v)
            for a in range(m.dof):
                c[pdyn.CTL_ACT + pdyn.CTL_STRIDE * a + 5] = tau[a]
            st, _ = pstep.integrate_work(x, t, stops[:m_st], flags[:m_st], no_sample[:m_st], *args[2:4],
                                         m.mdl, c, *args[4:7], x_all, aux, state, wk, loop)
        elif sampled:
            st, _ = planar_loop.hold_period(x, t, stops[:m_st], flags[:m_st], r, v, *args)
        else:
            st, _ = planar_loop.servo_segment(x, t, stops[:m_st], flags[:m_st], t_ref, r, v, *args)
        if st != pdyn.STATUS_OK:
            why = ("the state became non-finite (diverged)" if st == pdyn.STATUS_NONFINITE else
                   f"a step drifted off the loop closure by more than {pdyn.CONSTRAINT_LIMIT_M:g} m")
            raise PlantFault(f"plant stopped at t = {state[3]:.6f} s: {why}")
        row1 = int(state[2])
        tt = stops[:m_st][flags[:m_st]][:row1 - row0]
        t_all[row0:row1] = tt
        if sampled:
            ref[row0:row1], ref_dot[row0:row1] = r[None, :], v[None, :]
        else:
            ref[row0:row1] = r[None, :] + v[None, :] * (tt[:, None] - t_ref)
            ref_dot[row0:row1] = v[None, :]
        i_out = i_out_next
        t = t_end
    if meter is not None:
        read(t, x)          # the reading at the end, which joint_states would carry
    rows = int(state[2])
    t_all, x_all, aux, ref, ref_dot = t_all[:rows], x_all[:rows], aux[:rows], ref[:rows], ref_dot[:rows]
    # row 0: the state at rest at t = 0 and the efforts the law answers it with
    p0 = m.pose(q_start)
    aux[0, pdyn.AUX_X:pdyn.AUX_PHI + 1] = p0
    c0 = m.constraint(q_start)[0]
    aux[0, pdyn.AUX_RESIDUAL] = float(np.max(np.abs(c0))) if c0.size else 0.0
    aux[0, pdyn.AUX_KINETIC] = 0.0
    if e0 is None:
        e0 = np.clip(m.kp * (ref[0] - qa0) + m.kd * ref_dot[0], -m.tau_max, m.tau_max)
    aux[0, pdyn.AUX_TAU:pdyn.AUX_TAU + 3] = np.concatenate([e0, np.zeros(3 - m.dof)])
    q = x_all[:, :m.n]
    qa = m.actuated(q)
    # revolute joints start in [-pi, pi) and stay continuous (the body angles' IK wraps each body)
    joints = m.joint_values(q) - shift[None, :]
    energy = aux[:, pdyn.AUX_KINETIC] + 0.5 * ((qa1[None, :] - qa) ** 2 * m.kp[None, :]).sum(axis=1)
    step = max(1, int(round(0.01 * scenario.trace_rate)))
    ratios = [m.measures(q[i])["A_sigma_ratio"] for i in [*range(0, rows, step), rows - 1]]
    return PlanarRunResult(
        t=t_all, x=x_all, pose=aux[:, pdyn.AUX_X:pdyn.AUX_PHI + 1].copy(), joints=joints, qa=qa,
        efforts=aux[:, pdyn.AUX_TAU:pdyn.AUX_TAU + m.dof].copy(), ref=ref, ref_dot=ref_dot,
        residual=aux[:, pdyn.AUX_RESIDUAL].copy(), energy=energy, q_start=q_start, q_goal=q_goal,
        qa_start=qa0,
        qa_goal=qa1, start=_pose3(scenario.start), goal=_pose3(m.pose(q_goal)[:m.dof] if m.dof == 3 else
                                                                 scenario.goal),
        max_drift=float(state[1]), min_type2_ratio=float(min(ratios)), model=m, scenario=scenario,
        measured_t=np.array([r_[0] for r_ in seen]) if seen else None,
        measured_w=np.array([r_[1] for r_ in seen]) if seen else None,
        measured_wd=np.array([r_[2] for r_ in seen]) if seen else None)


def coordinates_of_joints(m: PlanarModel, w: np.ndarray, wd: np.ndarray, *,
                          wrap_phi: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The model's coordinates q, qd (N, n) from every joint's value and rate (N, n_joints).

    Each coordinate is solved from the joint that defines it (w = T q + w0 on those rows, a
    triangular system), so a revolute joint recorded 2 pi off only turns its coordinates by
    2 pi; with ``wrap_phi`` the platform angle is then taken into [-pi, pi] at the first sample
    (the offline runner's start convention)."""
    offset = np.cumsum([0] + [len(c.joints) for c in m.desc.chains])
    rows = [int(offset[c.chain] + c.joint) for c in m.coords]
    A = m.T[rows]
    q = np.linalg.solve(A, (w[:, rows] - m.w0[rows][None, :]).T).T
    qd = np.linalg.solve(A, wd[:, rows].T).T
    if wrap_phi and m.phi_index >= 0:
        q[:, m.phi_index] -= 2 * np.pi * np.round(q[0, m.phi_index] / (2 * np.pi))
    return q, qd


# ----------------------------------------------------------------------------- a move
@dataclass
class PlanarMoveOutcome:
    shaped: PlanarRunResult | None
    unshaped: PlanarRunResult
    reference: object | None          # the PlanarShapedReference of a shaped move
    result: dict                      # the JSON document of ``pkm simulate --json``

    @property
    def outcome(self) -> dict:
        return self.result["outcome"]

    @property
    def main(self) -> PlanarRunResult:
        return self.shaped if self.shaped is not None else self.unshaped


def _final(r: PlanarRunResult) -> dict:
    dof = r.model.dof
    return {"t": float(r.t[-1]), "pose": r.pose[-1, :dof].tolist(), "q": r.q[-1].tolist(),
            "qd": r.qd[-1].tolist(),
            "joints": dict(zip(r.model.desc.joint_names, r.joints[-1].tolist())), "qa": r.qa[-1].tolist()}


def simulate_planar_move(robot: PlanarModel | PlanarDescription, scenario: Scenario, config=None,
                         unshaped: PlanarRunResult | None = None, common_time: float | None = None, *,
                         refine_settings=None, plant: PlanarModel | PlanarDescription | None = None,
                         sensor: SensorSettings | None = None) -> PlanarMoveOutcome:
    """The unshaped step (the baseline) and, if ``config`` (a planning.ShaperConfig) shapes, the
    shaped move; the metrics and the ``pkm simulate --json`` document. Goals are unwrapped to
    within pi of the start.

    ``robot`` is the model the shaper designs with (and the reference's goal: its IK); ``plant``
    the robot simulated (default the same; ``--plant-params``), of the same joints; ``sensor``
    its joint sensors (sampled timing, :func:`run_planar`). The unshaped step goes from where
    the plant rests to the model's IK of the goal, as the graph's controller would command it.

    Raises ValueError for a pose out of reach or within a singularity margin (start or goal), a
    plant of other joints, a bad setting; PlantFault for a run that diverged."""
    from pkm_shaper.planar_planning import PlanarShapedReference, check_pose_configuration

    m = as_model(robot)
    p = m if plant is None else as_model(plant)
    if p.desc.joint_names != m.desc.joint_names or p.desc.actuated_names != m.desc.actuated_names:
        raise ValueError(f"the plant's robot {p.desc.name} has the joints {p.desc.joint_names} "
                         f"(actuated {p.desc.actuated_names}), the model {m.desc.name} "
                         f"{m.desc.joint_names} (actuated {m.desc.actuated_names}): they must match")
    q0 = m.ik(scenario.start)
    check_pose_configuration(m, q0, "start (" + ", ".join(f"{v:.4g}" for v in scenario.start) + ")")
    if unshaped is None:
        step = None
        if p is not m:
            qp0 = p.ik(scenario.start)
            step = SignalReference(PiecewiseLinear.step(scenario.goal_time, p.actuated(qp0),
                                                        m.actuated(m.ik(scenario.goal, near=q0))))
        unshaped = run_planar(p, scenario, step, sensor=sensor)
    doc = {"preset": m.desc.name, "kind": "planar", "dof": m.dof, "start": list(scenario.start),
           "goal": unshaped.goal[:m.dof].tolist(), "duration_s": scenario.duration,
           "control": "continuous" if scenario.control_rate is None else f"{scenario.control_rate:g} Hz",
           "integrator": {"method": scenario.integrator.method, "dt": scenario.integrator.dt},
           "joint_names": m.desc.joint_names, "actuated": m.desc.actuated_names}
    if p is not m:
        doc["plant"] = p.desc.name
    if sensor is not None and sensor.enabled:
        doc["sensor"] = sensor.to_flat()
    if config is None or not config.shaped:
        doc["shaper"] = {"family": "none", "times_s": [0.0], "amplitudes": [1.0], "poles": []}
        doc["final"] = _final(unshaped)
        doc["metrics"] = planar_move_metrics(unshaped)
        doc["outcome"] = doc["metrics"]["outcome"]
        return PlanarMoveOutcome(None, unshaped, None, doc)
    # the shaper holds the start as first read (with the plant's sensors: its first reading)
    q_hold = unshaped.q_start
    if unshaped.measured_w is not None:
        q_hold = coordinates_of_joints(p, unshaped.measured_w[:1], unshaped.measured_wd[:1])[0][0]
    ref = PlanarShapedReference(m, config, q_hold, control_rate=scenario.control_rate,
                                refine_settings=refine_settings)
    ref.queue_goal(scenario.goal_time, scenario.goal)
    shaped = run_planar(p, scenario, ref, sensor=sensor)
    t_s = ref.last_impulse_time()
    shaped.shaper = ref.summary()
    doc["shaper"] = shaped.shaper
    doc["final"] = _final(shaped)
    met = planar_move_metrics(shaped)
    met.update(planar_comparison_metrics(shaped, unshaped, t_s, common_time))
    met["unshaped"] = planar_move_metrics(unshaped)
    doc["metrics"] = met
    doc["outcome"] = met["outcome"]
    return PlanarMoveOutcome(shaped, unshaped, ref, doc)


# ----------------------------------------------------------------------------- trace
def trace_columns(model: PlanarModel) -> list[str]:
    """``t``, every joint by name (chain by chain, :attr:`PlanarDescription.joint_names`), ``x``,
    ``y``, ``phi`` (dof 3), then the actuated joints' references ``ref_<joint>``, efforts
    ``effort_<joint>``, the loop-closure residual ``residual_m`` and the energy ``energy_J``."""
    d = model.desc
    cols = ["t", *d.joint_names, "x", "y"] + (["phi"] if model.dof == 3 else [])
    return cols + [f"ref_{a}" for a in d.actuated_names] + [f"effort_{a}" for a in d.actuated_names] + \
        ["residual_m", "energy_J"]


def write_planar_trace(r: PlanarRunResult, path: str | Path) -> Path:
    """CSV of a planar run (columns :func:`trace_columns`; angles rad, lengths m); atomic."""
    from bringup_scripts.files import atomic_path

    path = Path(path)
    dof = r.model.dof
    cols = np.column_stack([r.t, r.joints, r.pose[:, :dof if dof == 3 else 2], r.ref, r.efforts, r.residual,
                            r.energy])
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(trace_columns(r.model))
        for row in cols:
            w.writerow([f"{v:.17g}" for v in row])
    return path
