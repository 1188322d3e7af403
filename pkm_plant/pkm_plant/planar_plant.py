"""The plant of a planar parallel manipulator: state, stepping and step moves (no ROS).

:class:`PlanarPlant` is pkm_plant.plant.Plant for any description: a state x = [q, qd] (2n) in
the coordinates of :mod:`pkm_plant.planar_dynamics`, advanced by the compiled kernel under a
control vector (:func:`make_control`: continuous PD about a reference linear in time, held
efforts, or a PD sampled at a rate and held, the zero-order hold of the graph).
:func:`simulate_step` runs the unshaped step of the reference (start at rest at IK(P0), the
reference jumps to IK(P1) at t = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pkm_msgs_py.planar import PlanarDescription

from pkm_plant import planar_dynamics as pdyn
from pkm_plant import planar_stepping as pstep
from pkm_plant.integrators import METHODS, IntegratorError, IntegratorSettings
from pkm_plant.plant import PlantFault
from pkm_plant.planar_model import PlanarModel

__all__ = ["PlanarPlant", "StepResult", "make_control", "simulate_step", "joint_state", "state_of_joints"]


def joint_state(model: PlanarModel, x) -> np.ndarray:
    """[w, w_dot] (2 nj) of the state x = [q, qd]: every joint's value w = T q + w0 (rad or m, not
    wrapped: the values the model's actuated joints and a reference to them are in) and rate,
    chain by chain: what joint_states carries."""
    x = np.asarray(x, float)
    n = model.n
    return np.concatenate([model.joint_values(x[:n]), model.T @ x[n:]])


def state_of_joints(model: PlanarModel, xw) -> np.ndarray:
    """x = [q, qd] (2 n) of the joint values and rates [w, w_dot] (2 nj) of a joint_states
    message (the least-squares inverse of :func:`joint_state`: exact for a state on the model)."""
    xw = np.asarray(xw, float)
    nj = model.T.shape[0]
    pinv = np.linalg.pinv(model.T)
    return np.concatenate([pinv @ (xw[:nj] - model.w0), pinv @ xw[nj:]])


def make_control(model: PlanarModel, *, mode: str = "pd", ref=None, ref_slope=None, ref_time: float = 0.0,
                 effort=None, kp=None, kd=None) -> np.ndarray:
    """Control vector of :func:`pkm_plant.planar_stepping.integrate`.

    mode ``pd`` (continuous PD at every stage about r(t) = ref + ref_slope (t - ref_time), in
    actuated joint values), ``sampled`` (the same PD evaluated at the sample stops and held),
    ``hold`` (the efforts ``effort`` held). Gains default to the description's; efforts are
    limited by its ``tau_max``; ``effort`` is a feed-forward added to the PD.
    """
    d = model.dof
    c = np.zeros(pdyn.CTL_ACT + pdyn.CTL_STRIDE * d)
    c[pdyn.CTL_MODE] = {"hold": pdyn.MODE_HOLD, "pd": pdyn.MODE_PD, "sampled": pdyn.MODE_SAMPLED}[mode]
    c[pdyn.CTL_TR] = ref_time
    kp = model.kp if kp is None else np.asarray(kp, float)
    kd = model.kd if kd is None else np.asarray(kd, float)
    ref = np.zeros(d) if ref is None else np.asarray(ref, float)
    slope = np.zeros(d) if ref_slope is None else np.asarray(ref_slope, float)
    eff = np.zeros(d) if effort is None else np.asarray(effort, float)
    for a in range(d):
        o = pdyn.CTL_ACT + pdyn.CTL_STRIDE * a
        c[o:o + 6] = kp[a], kd[a], model.tau_max[a], ref[a], slope[a], eff[a]
    return c


class PlanarPlant:
    """State x = [q, qd] of a planar manipulator at time t, and how it is advanced."""

    def __init__(self, model: PlanarModel | PlanarDescription, settings: IntegratorSettings | None = None,
                 x0=None, t0: float = 0.0):
        self.model = model if isinstance(model, PlanarModel) else PlanarModel(model)
        self.settings = settings or IntegratorSettings()
        if self.settings.method == "adaptive":
            raise IntegratorError("integrator = 'adaptive': the planar plant has the fixed-step methods "
                                  "(ode3, rk4, ode5)")
        m = self.model
        self.x = np.array(x0, float) if x0 is not None else m.rest_state(m.desc.home)
        self.t = float(t0)
        self.max_drift = 0.0
        self._state = np.zeros(4)

    @property
    def q(self) -> np.ndarray:
        return self.x[:self.model.n]

    @property
    def qd(self) -> np.ndarray:
        return self.x[self.model.n:]

    def accelerations(self, tau) -> tuple[np.ndarray, np.ndarray]:
        """(qdd (n,), lambda (2 (chains - 1),)) at the current state under actuator efforts tau:
        the constrained accelerations and the loop-closure multipliers (N; the force of constraint
        i on chain 1's platform side is -B^T lambda)."""
        m = self.model
        wk = pdyn.make_work(m.n, m.mdl[pdyn.MDL_TERMS].shape[0], m.mdl[pdyn.MDL_CONS].shape[0])
        qdd = np.empty(m.n)
        if not pdyn.accel(m.mdl, self.q.copy(), self.qd.copy(), np.asarray(tau, float), self.settings.alpha,
                          self.settings.beta, wk, qdd):
            raise PlantFault(f"plant at t = {self.t:.6f} s: the mass matrix or the constraint's W is "
                             "singular")
        return qdd, wk[pdyn.Work.LAM].copy()

    def advance(self, t_end: float, control: np.ndarray, record_times=None, sample_times=None):
        """Integrate to ``t_end``; returns (t (N,), x (N, 2n), aux (N, N_AUX)) at ``record_times``
        (increasing, in (t, t_end]); ``sample_times``: the sampled PD's instants in (t, t_end).

        Raises PlantFault on a non-finite state or a drift off the loop closure > 1 mm."""
        if not t_end >= self.t:
            raise ValueError(f"t_end = {t_end!r} is before the plant time {self.t!r}")
        tol = 1e-12 * max(1.0, abs(t_end))
        rec = np.asarray(record_times if record_times is not None else [], float)
        smp = np.asarray(sample_times if sample_times is not None else [], float)
        rec = rec[(rec > self.t + tol) & (rec <= t_end + tol)]
        smp = smp[(smp > self.t + tol) & (smp < t_end - tol)]
        stops = np.union1d(np.union1d(rec, smp), [t_end])
        stops = stops[np.concatenate([[True], np.diff(stops) > tol])]
        rflag = np.zeros(len(stops), dtype=np.bool_)
        sflag = np.zeros(len(stops), dtype=np.bool_)
        rflag[np.minimum(np.searchsorted(stops, rec - tol), len(stops) - 1)] = True
        sflag[np.minimum(np.searchsorted(stops, smp - tol), len(stops) - 1)] = True
        nrec = int(rflag.sum())
        out_x = np.empty((nrec, 2 * self.model.n))
        out_aux = np.empty((nrec, pdyn.N_AUX))
        self._state[:] = (0.0, self.max_drift, 0.0, 0.0)
        s = self.settings
        status, _ = pstep.integrate(self.x, self.t, stops, rflag, sflag, s.dt, METHODS[s.method],
                                   self.model.mdl, control, s.alpha, s.beta, s.projection_iterations,
                                   out_x, out_aux, self._state)
        self._finish(status, t_end)
        k = int(self._state[2])
        return stops[rflag][:k], out_x[:k], out_aux[:k]

    def advance_to(self, t_end: float, control: np.ndarray) -> None:
        """:meth:`advance` to ``t_end`` without records or samples (one control period of the
        plant node), the same integration without its per-call bookkeeping."""
        if not t_end >= self.t:
            raise ValueError(f"t_end = {t_end!r} is before the plant time {self.t!r}")
        if not hasattr(self, "_one"):
            self._one = (np.empty(1), np.zeros(1, dtype=np.bool_), np.empty((0, 2 * self.model.n)),
                         np.empty((0, pdyn.N_AUX)))
        stops, flags, out_x, out_aux = self._one
        stops[0] = t_end
        self._state[:] = (0.0, self.max_drift, 0.0, 0.0)
        s = self.settings
        status, _ = pstep.integrate(self.x, self.t, stops, flags, flags, s.dt, METHODS[s.method],
                                   self.model.mdl, control, s.alpha, s.beta, s.projection_iterations,
                                   out_x, out_aux, self._state)
        self._finish(status, t_end)

    def _finish(self, status: int, t_end: float) -> None:
        self.max_drift = float(self._state[1])
        if status != pdyn.STATUS_OK:
            self.t = float(self._state[3])
            why = ("the state became non-finite (diverged)" if status == pdyn.STATUS_NONFINITE else
                   f"a step drifted off the loop closure by more than {pdyn.CONSTRAINT_LIMIT_M:g} m")
            raise PlantFault(f"plant stopped at t = {self.t:.6f} s: {why}")
        self.t = float(t_end)


@dataclass(frozen=True)
class StepResult:
    """A step move: samples t (N,), x (N, 2n) = [q, qd], pose (N, 3), efforts (N, dof), the
    actuated start and goal, the goal configuration, and the largest drift off the closure."""

    t: np.ndarray
    x: np.ndarray
    pose: np.ndarray
    efforts: np.ndarray
    residual: np.ndarray
    qa_start: np.ndarray
    qa_goal: np.ndarray
    q_goal: np.ndarray
    max_drift: float


def simulate_step(model: PlanarModel | PlanarDescription, start, goal, duration: float = 4.0,
                  settings: IntegratorSettings | None = None, control_rate: float | None = None,
                  trace_rate: float = 1000.0) -> StepResult:
    """The unshaped step from rest at IK(start) to the reference IK(goal) (unwrapped to within
    pi of the start), continuous PD (``control_rate`` None) or sampled at ``control_rate`` Hz
    and held; samples every 1 / trace_rate s from t = 0 (included) to ``duration``."""
    m = model if isinstance(model, PlanarModel) else PlanarModel(model)
    q0 = m.ik(start)
    q_goal = m.ik(goal, near=q0)
    qa0, qa1 = m.actuated(q0), m.actuated(q_goal)
    plant = PlanarPlant(m, settings, np.concatenate([q0, np.zeros(m.n)]))
    n_out = int(round(duration * trace_rate))
    t_out = np.arange(1, n_out + 1) / trace_rate
    if control_rate is None:
        c = make_control(m, mode="pd", ref=qa1)
        samples = None
    else:
        c = make_control(m, mode="sampled", ref=qa1)
        k = int(math.floor(duration * control_rate + 1e-9))
        samples = np.arange(1, k + 1) / control_rate
    t, x, aux = plant.advance(float(duration), c, t_out, samples)
    x0 = np.concatenate([q0, np.zeros(m.n)])
    p0 = m.pose(q0)
    e0 = np.clip(m.kp * (qa1 - qa0), -m.tau_max, m.tau_max)
    return StepResult(t=np.concatenate([[0.0], t]), x=np.vstack([x0, x]),
                      pose=np.vstack([p0, aux[:, pdyn.AUX_X:pdyn.AUX_PHI + 1]]),
                      efforts=np.vstack([e0, aux[:, pdyn.AUX_TAU:pdyn.AUX_TAU + m.dof]]),
                      residual=np.concatenate([[0.0], aux[:, pdyn.AUX_RESIDUAL]]),
                      qa_start=qa0, qa_goal=qa1, q_goal=q_goal, max_drift=plant.max_drift)


class PlanarNodeBody:
    """A planar robot as the plant node's loop (pkm_plant.plant_loop.PlantLoop) steps it: the
    :class:`PlanarPlant`, the control vectors of held efforts and of a safe stop, the joint
    values joint_states carries, and the mode and singularity watch.

    The modes are the signs of det A (the assembly mode; 0 at a type-2 singularity) and of each
    chain's b_i (its working mode; 0 at a type-1 singularity) of
    :meth:`pkm_plant.planar_model.PlanarModel.measures`. They cost ~0.1-0.7 ms a configuration,
    so the loop checks them every ``check_every`` steps (the node: ``plant.publish_every``); a
    sign change between two checks is a :class:`pkm_plant.plant.SingularityEvent` of kind
    ``type2`` or ``type1_<chain>`` at the later check's time.
    """

    def __init__(self, desc: PlanarDescription, settings: IntegratorSettings, x0, check_every: int = 10):
        self.model = m = PlanarModel(desc)
        self.plant = PlanarPlant(m, settings, x0)
        self.n_act = m.dof
        self.tau_max = m.tau_max
        self.check_every = max(1, int(check_every))
        self.events: list = []
        self._hold = make_control(m, mode="hold")
        self._signs, self._values = self._measure(self.plant.q)
        self._checked: np.ndarray | None = None
        PlanarPlant(m, settings, self.plant.x).advance(1e-3, self._hold)   # compile / load the kernel now

    def _measure(self, q) -> tuple[tuple[int, ...], tuple[float, ...]]:
        ms = self.model.measures(q)
        self.last_measures = {"type2_ratio": ms["A_sigma_ratio"], "type1_min": ms["B_min_abs_normalised"],
                              "det_A": ms["det_A"]}
        b = ms["B_diag"]
        signs = (int(np.sign(ms["det_A"])), *(int(np.sign(v)) for v in b))
        return signs, (ms["A_sigma_ratio"], *(abs(v) for v in b))

    @property
    def x(self) -> np.ndarray:
        return self.plant.x

    def modes(self, q=None) -> tuple[int, ...]:
        """(assembly mode, working mode of each chain) of the configuration q (default: the
        state's): the signs of det A and of each b_i (those of the last :meth:`check` when q is
        the configuration it checked)."""
        q = self.plant.q if q is None else np.asarray(q, float)
        if self._checked is not None and np.array_equal(q, self._checked):
            return self._signs
        return self._measure(q)[0]

    def advance(self, t_end: float, control: np.ndarray) -> None:
        self.plant.advance_to(t_end, control)

    def check(self, t: float) -> None:
        """The singularity watch at the current state (t its time): events for sign changes."""
        self._checked = self.plant.q.copy()
        signs, values = self._measure(self._checked)
        names = ["type2"] + [f"type1_{c.name}" for c in self.model.desc.chains]
        from pkm_plant.plant import SingularityEvent
        for i, (a, b) in enumerate(zip(self._signs, signs)):
            if a != b:
                self.events.append(SingularityEvent(t, names[i], float(self._values[i])))
        self._signs, self._values = signs, values

    def hold(self, tau) -> np.ndarray:
        """Control vector of the efforts tau (dof,) held (limited by tau_max)."""
        c = self._hold.copy()
        for a in range(self.n_act):
            c[pdyn.CTL_ACT + pdyn.CTL_STRIDE * a + 5] = float(tau[a])
        return c

    def safe_stop(self, policy: str, last_tau, damping: float) -> np.ndarray:
        """``brake``: e = -damping w_dot on each actuated joint (a PD with kp 0 about the current
        values); ``zero`` efforts; ``hold`` the last command."""
        m = self.model
        if policy == "brake":
            return make_control(m, mode="pd", ref=m.actuated(self.plant.q), kp=np.zeros(m.dof),
                                kd=np.full(m.dof, float(damping)))
        return self.hold(np.zeros(m.dof) if policy == "zero" else last_tau)

    def applied(self, control: np.ndarray, t: float = 0.0) -> np.ndarray:
        """The efforts ``control`` (held, or a PD about a constant reference) applies at the
        current state (dof,)."""
        m = self.model
        mode = control[pdyn.CTL_MODE]
        wd = (self.plant.qd @ m.T.T)[m.act]
        out = np.empty(m.dof)
        for a in range(m.dof):
            o = pdyn.CTL_ACT + pdyn.CTL_STRIDE * a
            e = control[o + 5] if mode == pdyn.MODE_HOLD else control[o] * (control[o + 3] - m.actuated(
                self.plant.q)[a]) + control[o + 1] * (control[o + 4] - wd[a])
            out[a] = min(max(e, -control[o + 2]), control[o + 2])
        return out

    def joint_efforts(self, tau) -> np.ndarray:
        """Efforts per joint (nj,): tau in the actuated joints' slots, 0 elsewhere."""
        out = np.zeros(self.model.T.shape[0])
        out[self.model.act] = tau
        return out

    def joints(self) -> np.ndarray:
        """[w, w_dot] of the state (joint_states' positions and velocities)."""
        return joint_state(self.model, self.plant.x)

    def configuration(self) -> np.ndarray:
        """What the mechanism markers draw: every joint's value w (nj,)."""
        return self.model.joint_values(self.plant.q)

    def pose(self) -> np.ndarray:
        """Platform pose (x, y, phi) (m, rad; phi 0 for dof 2)."""
        return self.model.pose(self.plant.q)

    def end_effector(self) -> np.ndarray:
        return self.pose()[:2]

    def constraint_forces(self, tau) -> np.ndarray:
        """The loop-closure multipliers (2 (chains - 1),) (N) under the efforts tau."""
        return self.plant.accelerations(tau)[1]
