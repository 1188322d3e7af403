"""The least-squares estimate of the base parameters (with their confidence intervals) and the
tuned robot closest to the nominal one that reproduces them."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pkm_msgs_py.robot import RobotDescription
from pkm_plant.dynamics import JOINT_MAP
from bringup_scripts.identification.regressor import (IdentificationError, IdentificationSettings,
                                                      JointSeries, N_BASE, PARAMETERS, BASE_NAMES,
                                                      base_regressor, derivatives)


# ----------------------------------------------------------------------------- least squares
@dataclass
class Estimate:
    """Least-squares estimate of pi with its statistics.

    values, std : (N_BASE,); ci95 : 1.96 std; residual_rms (N m) of the reduced equations and
    rms of the torques they fit; samples used; singular values of the column-scaled
    regressor and its condition number; bounded: parameters held at their lower bound 0.
    """

    values: np.ndarray
    std: np.ndarray
    residual_rms: float
    torque_rms: float
    samples: int
    singular_values: np.ndarray
    condition: float
    correlation_length: float
    bounded: list[str] = field(default_factory=list)

    @property
    def ci95(self) -> np.ndarray:
        return 1.96 * self.std

    def to_dict(self) -> dict:
        return {
            "parameters": {n: {"value": float(v), "std": float(s), "ci95": float(1.96 * s), "unit": u}
                           for (n, u), v, s in zip(PARAMETERS, self.values, self.std)},
            "residual_rms_Nm": self.residual_rms,
            "torque_rms_Nm": self.torque_rms,
            "fit_pct": 100.0 * self.residual_rms / self.torque_rms if self.torque_rms > 0 else None,
            "samples": self.samples,
            "condition": self.condition,
            "correlation_length_samples": self.correlation_length,
            "held_at_zero": list(self.bounded),
        }


def equations(robot: RobotDescription, s: JointSeries, settings: IdentificationSettings, cutoff,
               counts: dict | None = None):
    """(W (2m, N_BASE), y (2m,), derivative series) of one series: the reduced equations.

    ``counts`` (optional) adds up the samples each filter leaves: ``samples``, ``timed`` (away
    from the ends and the move starts), ``regular`` (and away from parallel singularities),
    ``moving`` (and every joint faster than ``min_joint_speed``), for :func:`_unusable`."""
    n = len(s.t)
    dt = float(np.median(np.diff(s.t)))
    tau = np.asarray(s.effort, float)
    if s.effort_timing == "held":      # effort[k] held over (t_{k-1}, t_k]: the torque at t_k is the
        tau = np.vstack([0.5 * (tau[:-1] + tau[1:]), tau[-1:]])    # mean of both sides
    q, qd, qdd, tau_f = derivatives(dt, s.q, tau, cutoff)
    guard = settings.guard_s if settings.guard_s is not None else (3.0 / cutoff if cutoff else 0.0)
    g = max(int(math.ceil(guard / dt)), 0) + 5          # + the stencil's half width (+1)
    use = np.ones(n, bool)
    use[:g] = use[n - g:] = False
    if s.effort_timing == "held":
        use[-g - 1:] = False
    for t0 in s.move_starts:
        k = int(np.searchsorted(s.t, t0 - 1e-9))
        use[max(k - g - 1, 0):k + g + 1] = False
    timed = int(use.sum())
    par = np.abs(np.sin(q[:, 1] - q[:, 3]))
    use &= par > settings.min_parallel_sin
    regular = int(use.sum())
    if settings.min_joint_speed > 0:
        use &= (np.abs(qd @ JOINT_MAP.T) >= settings.min_joint_speed).all(axis=1)
    if counts is not None:
        for key, v in (("samples", n), ("timed", timed), ("regular", regular), ("moving", int(use.sum()))):
            counts[key] = counts.get(key, 0) + v
    R, Nu, _ = base_regressor(robot, q[use], qd[use], qdd[use])
    tau_full = np.zeros((int(use.sum()), 4))
    tau_full[:, 0], tau_full[:, 2] = tau_f[use, 0], tau_f[use, 1]
    W = R.reshape(-1, N_BASE)
    y = np.einsum("nia,ni->na", Nu, tau_full).reshape(-1)
    return W, y, (q, qd, qdd, tau_f, use, dt)


def _correlation_length(r: np.ndarray, max_lag: int = 400) -> float:
    """1 + 2 sum of the residuals' autocorrelation up to its first zero (>= 1): how many
    samples one independent sample is worth (the filter correlates neighbours)."""
    r = r - r.mean()
    n = len(r)
    if n < 8 or not float(r @ r) > 0:
        return 1.0
    f = np.fft.rfft(r, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[: min(max_lag, n // 4)]
    rho = ac / ac[0]
    neg = np.flatnonzero(rho[1:] <= 0)
    end = int(neg[0]) + 1 if len(neg) else len(rho)
    return float(1.0 + 2.0 * rho[1:end].sum())


def estimate(W: np.ndarray, y: np.ndarray, settings: IdentificationSettings | None = None,
             stride: int = 2) -> Estimate:
    """Least-squares pi of W pi = y (rows in pairs: the two reduced equations of a sample).

    The columns are scaled to unit norm; the solve goes through the normal equations'
    Cholesky factor (12 x 12: the long W is read twice, never decomposed). A condition number
    of the scaled W above ``settings.condition_limit`` is an IdentificationError naming the
    combination of parameters the data cannot tell apart. With ``settings.nonnegative`` (the
    default) inertias and friction coefficients that come out negative are held at 0 (a
    bounded solve, scipy.optimize.lsq_linear, on the same factor) and listed in ``bounded``.
    The covariance is sigma^2 (W^T W)^-1, sigma^2 from the residuals, times their correlation
    length (neighbouring samples of a filtered signal are not independent).
    """
    from scipy.optimize import lsq_linear

    settings = settings or IdentificationSettings()
    m, p = W.shape
    if m < 4 * p:
        raise IdentificationError(f"too short: {m // stride} usable samples for {p} parameters "
                                  f"(need at least {2 * p}; record longer moves)")
    scale = np.linalg.norm(W, axis=0)
    dead = scale <= 1e-12 * max(scale.max(), 1e-300)
    if dead.any():
        names = ", ".join(BASE_NAMES[i] for i in np.flatnonzero(dead))
        raise IdentificationError(f"not exciting enough: the recording does not move what {names} act on "
                                  "(no motion: record moves of several sizes)")
    Ws = W / scale
    G = Ws.T @ Ws
    b = Ws.T @ y
    ev, V = np.linalg.eigh(G)
    sv = np.sqrt(np.clip(ev[::-1], 0, None))
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if not cond < settings.condition_limit:
        v = V[:, 0]
        big = np.argsort(-np.abs(v))[:3]
        combo = " ".join(f"{v[i] / np.abs(v[big[0]]):+.2f} {BASE_NAMES[i]}" for i in big if abs(v[i]) > 0.05)
        raise IdentificationError(
            f"not exciting enough: the data cannot separate {combo} (condition number {cond:.3g} > "
            f"{settings.condition_limit:.3g}); add moves of other sizes and directions")
    L = np.linalg.cholesky(G)
    z = np.linalg.solve(L, b)                       # min |Ws x - y|  <=>  min |L^T x - z| (+ const)
    xs = np.linalg.solve(L.T, z)
    bounded: list[str] = []
    if settings.nonnegative and (xs < 0).any():
        res = lsq_linear(L.T, z, bounds=(np.zeros(p), np.full(p, np.inf)), method="bvls")
        xs = res.x
        bounded = [BASE_NAMES[i] for i in np.flatnonzero(res.active_mask != 0)]
    x = xs / scale
    r = y - W @ x
    dof = max(m - p, 1)
    sigma2 = float(r @ r) / dof
    corr = _correlation_length(r[0::stride]) if stride else 1.0
    Gi = np.linalg.inv(G)
    std = np.sqrt(np.clip(np.diag(Gi) * sigma2 * corr, 0, None)) / scale
    return Estimate(values=x, std=std, residual_rms=float(np.sqrt(np.mean(r**2))),
                    torque_rms=float(np.sqrt(np.mean(y**2))), samples=m // stride, singular_values=sv,
                    condition=cond, correlation_length=corr, bounded=bounded)


# ----------------------------------------------------------------------------- the tuned robot
#: The physical inertial parameters the base parameters a_theta, a_phi, k combine.
INERTIAL = ("m1", "m2", "J1", "J2", "mp")


def _combination_matrix(robot: RobotDescription) -> np.ndarray:
    """T (3, 5): [a_theta, a_phi, k] = T [m1, m2, J1, J2, mp] (base_parameters)."""
    L1, L2, lc1, lc2 = robot.L1, robot.L2, robot.lc1, robot.lc2
    return np.array([[lc1 * lc1, L1 * L1, 1.0, 0.0, 0.5 * L1 * L1],
                     [0.0, lc2 * lc2, 0.0, 1.0, 0.5 * L2 * L2],
                     [0.0, L1 * lc2, 0.0, 0.0, 0.5 * L1 * L2]])


def tuned_robot(nominal: RobotDescription, beta: np.ndarray,
                name: str = "tuned") -> tuple[RobotDescription, dict]:
    """The robot description with the identified base parameters, and how each value was set.

    The five masses and inertias m1, m2, J1, J2, m_p enter the dynamics only through the three
    combinations a_theta, a_phi, k (two directions are not identifiable). The tuned values
    are the ones closest to the nominal values that reproduce the identified combinations:
    the minimum of sum(((p_i - p_nom,i) / p_nom,i)^2) subject to T p = [a_theta, a_phi, k]
    (a closed form; a parameter that would come out negative is held at 0 and the rest solved
    again). So a robot equal to its nominal model is returned unchanged, and a change of
    payload is spread over m2, J2, J1 and m_p the way that changes each least. I_p and the
    friction are identified one by one. Lengths, bases, gains, limits as in ``nominal``.
    """
    r = nominal
    T = _combination_matrix(r)
    target = np.asarray(beta[:3], float)
    p0 = np.array([getattr(r, k) for k in INERTIAL], float)
    scale = np.where(p0 > 0, p0, max(float(p0.max()), 1e-3) * 0.1)
    free = np.ones(5, bool)
    p = p0.copy()
    for _ in range(5):
        D2 = np.diag(scale[free] ** 2)
        Tf = T[:, free]
        rhs = target - T[:, ~free] @ np.zeros((~free).sum())
        p = np.zeros(5)
        p[free] = p0[free] + D2 @ Tf.T @ np.linalg.solve(Tf @ D2 @ Tf.T, rhs - Tf @ p0[free])
        if (p >= 0).all():
            break
        free &= p > 0
        if free.sum() < 3:
            raise IdentificationError("the identified a_theta, a_phi, k = "
                                      f"{', '.join(f'{v:.4g}' for v in target)} kg m^2 fit no robot with "
                                      "non-negative masses and inertias (check the recording's torques "
                                      "and units)")
    how = {k: ("held at 0 (the closest values would be negative)" if not free[i] else
               "closest to nominal reproducing a_theta, a_phi, k") for i, k in enumerate(INERTIAL)}
    ip = float(beta[3])
    if ip < 0:
        raise IdentificationError(f"robot.platform_inertia = {ip:.4g}: the identified value is negative")
    kw = {k: float(v) for k, v in zip(INERTIAL, p)}
    kw["platform_inertia"] = ip
    how["platform_inertia"] = "identified"
    if hasattr(r, "friction_viscous"):
        kw["friction_viscous"] = tuple(float(v) for v in beta[4:8])
        kw["friction_coulomb"] = tuple(float(v) for v in beta[8:12])
        how["friction_viscous"] = how["friction_coulomb"] = "identified"
    tuned = r.replace(**kw)
    object.__setattr__(tuned, "name", name)
    return tuned, how
