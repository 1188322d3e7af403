"""The model-based (``refined``) design: a linear shaper adjusted on the nonlinear model.

A linear design (the selected family and modes at the move's Cartesian mid-point: mean ZV
by default) is the seed. Its first impulse is applied at once, so the move starts on the
sample that applies the goal; the times and amplitudes of the later impulses are then
adjusted so that the *predicted* nonlinear closed loop, started from the *measured* state
(q, q_dot: a goal may arrive mid-move), is at rest on the goal when the command ends.

Method (chosen for speed): a bounded Levenberg-Marquardt least-squares solve on the end
state. The residual is

    rho = [sqrt(Kp) (theta_goal - theta), L^T q_dot]  at T_end,   M(q) = L L^T,

so that |rho|^2 / 2 is the residual energy E(T_end) of docs/design-notes.md (Metrics), scaled by the
unshaped move's energy at the seed's end (|rho|^2 is then PRE as a fraction). Variables:
the later impulses' times (>= ``lead_s`` after the move start, the time the design has
before its first adjusted impulse) and all but the last amplitude (A > 0, sum = 1; the
first amplitude stays the seed's). One forward-difference Jacobian, then Broyden updates
on accepted steps (one prediction each), a fresh Jacobian after two rejected steps.
Every prediction is one compiled call (:func:`pkm_shaper.prediction.predict_kernel`).

Budget: at most ``max_evaluations`` predictions of candidate sequences (deterministic:
what the offline runner and the lockstep graph use) and, where given, ``budget_ms`` of
wall time (the real-time graph). A solve that fails, or ends on its budget without
improving on the seed, falls back to the linear design (``status = "fallback"``); one that
ends on its budget having improved keeps its best sequence (``status = "partial"``).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from pkm_msgs_py.robot import RobotDescription
from pkm_plant import integrators as itg
from pkm_plant.dynamics import kinetic_energy, mass_matrix
from pkm_shaper.prediction import STATUS_OK, predict_kernel
from pkm_shaper.shapers import ImpulseSequence, ShaperError
from pkm_shaper.signals import PiecewiseLinear

__all__ = ["RefineSettings", "DesignProblem", "DesignResult", "refine", "predict_states", "predictor_for"]

A_MIN = 1e-3          # smallest amplitude the solve may give an impulse
FD_TIME_S = 1e-4      # forward-difference steps: impulse times (s) ...
FD_AMPLITUDE = 1e-4   # ... and amplitudes
STALL = 0.3  # stage 1 gives way to stage 2 when an accepted step gains less than this fraction
REGULARISATION = 0.01  # weight of the pull towards the seed (per unit amplitude, per sequence length)


class RefineError(ShaperError):
    """Bad settings of the model-based design; the message names the value."""


@dataclass(frozen=True)
class RefineSettings:
    """Budget and prediction settings of the model-based design.

    max_evaluations : predictions of candidate sequences allowed per goal (>= 1).
    budget_ms : wall-time budget per goal (None: none; the real-time graph sets one).
    lead_s : earliest time after the move start of an adjusted impulse (s); the design must
        be final by then (the real-time graph takes it equal to the time budget).
    target_pre_pct : the solve stops once the predicted PRE is below this (%).
    dt : prediction step (s) with continuous PD; sampled PD: one step per control period
        when the period is shorter.
    method : prediction integrator, ``rk4`` or ``ode3``.
    """

    max_evaluations: int = 60
    budget_ms: float | None = None
    lead_s: float = 0.04
    target_pre_pct: float = 0.05
    dt: float = 1e-3
    method: str = "rk4"

    def __post_init__(self) -> None:
        if not (isinstance(self.max_evaluations, int) and 1 <= self.max_evaluations <= 10000):
            raise RefineError(f"max_evaluations = {self.max_evaluations!r}: expected an integer 1..10000")
        if self.budget_ms is not None and not (math.isfinite(self.budget_ms) and self.budget_ms > 0):
            raise RefineError(f"budget_ms = {self.budget_ms!r}: expected a time > 0 ms (or None)")
        if not (math.isfinite(self.lead_s) and 0 <= self.lead_s <= 10):
            raise RefineError(f"lead_s = {self.lead_s!r}: expected 0..10 s")
        if not (math.isfinite(self.target_pre_pct) and self.target_pre_pct > 0):
            raise RefineError(f"target_pre_pct = {self.target_pre_pct!r}: expected > 0")
        if not (math.isfinite(self.dt) and 1e-5 <= self.dt <= 0.01):
            raise RefineError(f"dt = {self.dt!r}: expected a prediction step in [1e-5, 0.01] s")
        if self.method not in ("rk4", "ode3"):
            raise RefineError(f"method = {self.method!r}: expected rk4 or ode3")


@dataclass
class DesignProblem:
    """Everything the design needs, taken when the goal is applied.

    robot : the model (a RobotDescription, or a pkm_plant.planar_model.PlanarModel).
    x0 : measured state [q, q_dot] (8,; 2n for a planar model) at t0, the sample that applies the goal.
    base : the reference in force without the new move (the earlier moves' shaped commands).
    delta : the new move's increment of the actuated angles (2,; dof); ramp_s > 0 for a ramp.
    theta_goal : actuated angles of the goal (2,; dof); seed : the linear design (times from 0).
    control_rate : None for continuous PD, else the sampled PD rate (Hz).
    """

    robot: RobotDescription
    x0: np.ndarray
    t0: float
    base: PiecewiseLinear
    delta: np.ndarray
    theta_goal: np.ndarray
    seed: ImpulseSequence
    control_rate: float | None = None
    ramp_s: float = 0.0
    factors: list | None = None     # the single-mode sequences whose convolution is the seed


@dataclass
class DesignResult:
    """The sequence to use (times from the move start) and how it was found."""

    sequence: ImpulseSequence
    status: str                 # "refined" (converged), "partial" (budget, improved) or "fallback"
    reason: str                 # converged, evaluations, time, no_improvement, or the failure
    evaluations: int
    design_ms: float
    pre_pct: float              # predicted PRE of ``sequence`` (%)
    pre_seed_pct: float         # predicted PRE of the linear design (%)
    residual_energy_J: float    # predicted E at the end of ``sequence``'s command
    seed: ImpulseSequence

    @property
    def fallback(self) -> bool:
        return self.status == "fallback"

    def to_dict(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k not in ("sequence", "seed")}
        d.update(self.sequence.to_dict())
        d["seed"] = self.seed.to_dict()
        for k in ("design_ms", "pre_pct", "pre_seed_pct", "residual_energy_J"):
            v = d[k]
            d[k] = float(f"{v:.6g}") if math.isfinite(v) else None
        return d


class Predictor:
    """The compiled prediction with the problem's fixed arrays bound."""

    def __init__(self, problem: DesignProblem, settings: RefineSettings):
        r = problem.robot
        self.problem = problem
        self.p = r.params_array()
        self.gains = np.array([*r.kp, *r.kd, *r.tau_max], float)
        self.h = 0.0 if problem.control_rate is None else 1.0 / float(problem.control_rate)
        self.dt = settings.dt if self.h == 0.0 else min(settings.dt, self.h)
        self.method = itg.METHODS[settings.method]
        b = problem.base
        self.base = (np.ascontiguousarray(b.t, float), np.ascontiguousarray(b.r0, float),
                     np.ascontiguousarray(b.v, float), np.ascontiguousarray(b.initial, float))
        self.base_end = float(b.t[-1]) if b.t.size else -math.inf
        self.delta = np.asarray(problem.delta, float)
        self.sqrt_kp = np.sqrt(np.asarray(r.kp, float))
        self.no_rec = np.zeros(0)
        self.no_out = np.zeros((0, 8))

    def end_time(self, times_rel: np.ndarray) -> float:
        t_end = max(self.problem.t0 + float(np.max(times_rel)) + float(self.problem.ramp_s), self.base_end)
        if self.h > 0.0:      # the first sample at or after the command's end
            t0 = self.problem.t0
            t_end = t0 + math.ceil((t_end - t0) / self.h - 1e-9) * self.h
        return t_end

    def run(self, times_rel, amps, t_end, smooth=True, rec_t=None) -> tuple[np.ndarray, np.ndarray]:
        x = np.array(self.problem.x0, float)
        rec = self.no_rec if rec_t is None else np.ascontiguousarray(rec_t, float)
        out = self.no_out if rec_t is None else np.zeros((len(rec), 8))
        status = predict_kernel(x, self.problem.t0, t_end, *self.base,
                                self.problem.t0 + np.asarray(times_rel, float), np.asarray(amps, float),
                                self.delta, float(self.problem.ramp_s), self.p, self.gains, self.h,
                                smooth, self.dt, self.method, 2, rec, out)
        if status != STATUS_OK:
            raise ArithmeticError("the predicted closed loop diverged or lost the loop closure")
        return x, out

    def residual(self, x) -> np.ndarray:
        e = self.sqrt_kp * (np.asarray(self.problem.theta_goal) - x[[0, 2]])
        L = np.linalg.cholesky(mass_matrix(x[:4], self.p))
        return np.concatenate([e, L.T @ x[4:]])

    def energy(self, x) -> float:
        e = np.asarray(self.problem.theta_goal) - x[[0, 2]]
        return float(kinetic_energy(x[:4], x[4:], self.p) + 0.5 * np.sum(self.sqrt_kp**2 * e**2))


def predictor_for(problem: DesignProblem, settings: RefineSettings):
    """The problem's prediction: :class:`Predictor` (the five-bar) or, for a planar model
    (``problem.robot`` a pkm_plant.planar_model.PlanarModel), pkm_shaper.planar_prediction's."""
    if isinstance(problem.robot, RobotDescription):
        return Predictor(problem, settings)
    from pkm_shaper.planar_prediction import PlanarPredictor

    return PlanarPredictor(problem, settings)


def predict_states(problem: DesignProblem, seq: ImpulseSequence, times,
                   settings: RefineSettings | None = None) -> np.ndarray:
    """Predicted states (len(times), 2n: 8 for the five-bar) at absolute ``times`` under ``seq``
    (for plots and tests)."""
    pr = predictor_for(problem, settings or RefineSettings())
    times = np.asarray(times, float)
    _, out = pr.run(seq.times, seq.amplitudes, float(times[-1]), smooth=False, rec_t=times)
    return out


class _Parameters:
    """Variables of the solve: for each factor sequence, its later impulses' times, then all
    its amplitudes but the last (which takes 1 - sum, so each factor and the convolution
    of the factors sum to one). The sequence is the factors' convolution, started at ``lead``."""

    def __init__(self, factors: list[ImpulseSequence], lead: float):
        self.lead, self.sizes = lead, [len(f) for f in factors]
        z, lo, hi, is_time, self.groups = [], [], [], [], []
        for f in factors:
            nf = len(f)
            tf = np.asarray(f.times, float) - float(f.times[0])
            span = max(float(tf[-1]), 1e-3)
            self.groups.append(np.arange(len(z) + nf - 1, len(z) + 2 * (nf - 1)))
            z += list(tf[1:]) + list(f.amplitudes[:-1])
            lo += [1e-3] * (nf - 1) + [A_MIN] * (nf - 1)
            hi += [1.5 * span + 0.05] * (nf - 1) + [1.0] * (nf - 1)
            is_time += [True] * (nf - 1) + [False] * (nf - 1)
        self.lo, self.hi, self.is_time = np.array(lo), np.array(hi), np.array(is_time, bool)
        self.z0 = np.clip(np.array(z), self.lo, self.hi)
        span = max(float(sum(float(f.times[-1] - f.times[0]) for f in factors)), 1e-3)
        self.w_reg = np.where(self.is_time, REGULARISATION / span, REGULARISATION)

    def decode(self, z) -> tuple[np.ndarray, np.ndarray]:
        times, amps, k = np.array([self.lead]), np.ones(1), 0
        for nf in self.sizes:
            tf = np.concatenate([[0.0], z[k:k + nf - 1]])
            af = z[k + nf - 1:k + 2 * (nf - 1)]
            times = np.add.outer(times, tf).ravel()
            amps = np.multiply.outer(amps, np.concatenate([af, [1.0 - af.sum()]])).ravel()
            k += 2 * (nf - 1)
        return times, amps

    def feasible(self, z, dz) -> np.ndarray:
        zn = np.clip(z + dz, self.lo, self.hi)
        room = 1.0 - A_MIN
        for g in self.groups:
            d = zn[g] - z[g]
            if zn[g].sum() > room and d.sum() > 0:
                zn[g] = z[g] + max(0.0, (room - z[g].sum()) / d.sum()) * d
        return zn


class _Budget(Exception):
    """The solve ran out of evaluations or time (``reason``)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def _levenberg_marquardt(prm: _Parameters, residual, r0: np.ndarray, target: float, stall: float | None):
    """Minimise |residual(z)|^2 (+ the pull to the seed) from prm.z0 with residual(z0) = r0.

    A forward-difference Jacobian, Broyden updates on accepted steps, a fresh Jacobian after
    two rejected ones. Returns (best cost, best z, reason). ``stall``: give up (reason
    ``stalled``) when an accepted step reduces the cost by less than this fraction.
    residual raises _Budget when the budget is spent.
    """
    z, r = prm.z0, r0
    cost = float(r @ r)
    best = (cost, z)
    reg = prm.w_reg
    mu, jac, rejects = 1e-3, None, 0
    try:
        while cost > target:
            if z.size == 0:
                return best + ("no_variables",)
            if jac is None or rejects >= 2:
                jac = np.empty((r.size, z.size))
                for j in range(z.size):
                    zj = z.copy()
                    step = FD_TIME_S if prm.is_time[j] else FD_AMPLITUDE
                    zj[j] = zj[j] + step if zj[j] + step <= prm.hi[j] else zj[j] - step
                    jac[:, j] = (residual(zj) - r) / (zj[j] - z[j])
                rejects = 0
            jtj = jac.T @ jac + np.diag(reg**2)
            g = jac.T @ r + reg**2 * (z - prm.z0)
            zn = prm.feasible(z, np.linalg.solve(jtj + mu * np.diag(np.diag(jtj)), -g))
            rn = residual(zn)
            cn = float(rn @ rn)
            step = zn - z
            pull_n, pull = float(np.sum((reg * (zn - prm.z0)) ** 2)), float(np.sum((reg * (z - prm.z0)) ** 2))
            if cn + pull_n < cost + pull:
                if step @ step > 0:        # Broyden's update of the Jacobian
                    jac = jac + np.outer(rn - r - jac @ step, step) / (step @ step)
                gain = (cost - cn) / cost if cost > 0 else 0.0
                z, r, cost = zn, rn, cn
                if cost < best[0]:
                    best = (cost, z)
                mu, rejects = max(mu / 3.0, 1e-9), 0
                if stall is not None and gain < stall and cost > target:
                    return best + ("stalled",)
            else:
                mu *= 4.0
                rejects += 1
                if mu > 1e8:
                    return best + ("no_improvement",)
    except _Budget as exc:
        return best + (exc.reason,)
    return best + ("converged",)


def refine(problem: DesignProblem, settings: RefineSettings | None = None) -> DesignResult:
    """The model-based design of ``problem`` (see the module docstring); never raises on a
    failed solve (it falls back to the seed and says why).

    Two stages: first the structure of the linear design is kept (each mode's shaper keeps
    its own impulses; their times and amplitudes move: four variables for ZV on two
    modes); if that stalls, every impulse of the best sequence so far moves on its own.
    """
    s = settings or RefineSettings()
    t_begin = time.perf_counter()
    seed, lead = problem.seed, s.lead_s
    pr = predictor_for(problem, s)
    count = [0]

    def spent_ms() -> float:
        return (time.perf_counter() - t_begin) * 1e3

    def check_budget() -> None:
        if count[0] >= s.max_evaluations:
            raise _Budget("evaluations")
        if s.budget_ms is not None and count[0] and spent_ms() * (1.0 + 1.0 / count[0]) > s.budget_ms:
            raise _Budget("time")

    def end_state(times, amps):
        t_end = pr.end_time(times)
        x, _ = pr.run(times, amps, t_end)
        return x, t_end

    def unshaped_energy(t_end: float) -> float:
        x, _ = pr.run(np.array([lead]), np.ones(1), t_end, smooth=False)
        return pr.energy(x)

    seed0 = seed.shifted(lead - float(seed.times[0]))
    try:
        count[0] += 1
        x, t_end_seed = end_state(seed0.times, seed0.amplitudes)
        e_un_seed = unshaped_energy(t_end_seed)
        scale = 1.0 / math.sqrt(max(2.0 * e_un_seed, 1e-300))
        cost_seed = float(np.sum((pr.residual(x) * scale) ** 2))
        target = s.target_pre_pct / 100.0
        best_cost, best_seq, reason = cost_seed, seed0, "converged"
        stages = [(problem.factors or [seed], STALL), (None, None)] if problem.factors else [([seed], None)]
        for factors, stall in stages:
            if best_cost <= target:
                break
            if factors is None:         # every impulse on its own, from the best so far
                factors = [best_seq.shifted(-lead)]
            prm = _Parameters(factors, lead)

            def residual(z, prm=prm):
                check_budget()
                count[0] += 1
                times, amps = prm.decode(z)
                return pr.residual(end_state(times, amps)[0]) * scale

            times, amps = prm.decode(prm.z0)
            r0 = pr.residual(end_state(times, amps)[0]) * scale
            cost, z, reason = _levenberg_marquardt(prm, residual, r0, target, stall)
            if cost < best_cost:
                times, amps = prm.decode(z)
                order = np.argsort(times, kind="stable")
                best_cost, best_seq = cost, ImpulseSequence(amps[order] / amps.sum(), times[order])
            if reason in ("evaluations", "time"):
                break
    except (ArithmeticError, np.linalg.LinAlgError, ValueError) as exc:
        return DesignResult(seed0, "fallback", f"failed: {exc}", count[0], spent_ms(),
                            math.nan, math.nan, math.nan, seed0)
    if best_cost >= cost_seed:
        status, reason = "fallback", (reason if reason != "converged" else "no_improvement")
    else:
        status = "refined" if best_cost <= target else "partial"
    t_end = pr.end_time(best_seq.times)
    e_un = e_un_seed if t_end == t_end_seed else unshaped_energy(t_end)
    e_res = best_cost / scale**2 / 2.0
    pre_seed = 100.0 * cost_seed / scale**2 / 2.0 / e_un_seed if e_un_seed > 0 else math.nan
    return DesignResult(best_seq, status, reason, count[0], spent_ms(),
                        100.0 * e_res / e_un if e_un > 0 else math.nan, pre_seed, e_res, seed0)
