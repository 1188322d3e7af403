"""Identification of the five-bar's inertial parameters, joint friction and modes from recordings.

The constrained dynamics (pkm_plant.dynamics, paper eqs. 12-18, joint friction from DESIGN §11)

    M(q) q'' + H(q, q') - Q_f(q') = tau - B(q)^T lambda

are linear in the dynamics' own parameters once the geometry (L1, L2, lc1, lc2, bases) is known:

    pi = [a_theta, a_phi, k, m_p, I_p, fv_1..4, fc_1..4]          (full_parameters)
    a_theta = m1 lc1^2 + J1 + m2 L1^2,   a_phi = m2 lc2^2 + J2,   k = m2 L1 lc2,

so that M q'' + H - Q_f = Y(q, q', q'') pi (:func:`regressor`). The multipliers lambda are
eliminated with an orthonormal basis N(q) of the null space of B (B N = 0): N^T B^T = 0, so

    N(q)^T Y(q, q', q'') pi = N(q)^T tau_full,        tau_full = [tau1, 0, tau2, 0],

two equations per sample, linear in pi. On the robot's motions one direction of pi is
invisible: the platform mass on chain 1's tip is also on chain 2's (the loop is closed
there) and the chains share their link parameters. The *base parameters* (PARAMETERS,
:func:`base_parameters`) drop it: a_theta, a_phi, k each with half of m_p on each chain, I_p,
and the eight friction coefficients -- 12 columns of full rank, an ordinary least-squares
problem (:func:`estimate`). m1, m2, J1, J2 and m_p are not identifiable one by one (five
parameters, three combinations): :func:`tuned_robot` takes the values closest to the
nominal ones that reproduce the combinations. Joint velocities and accelerations come from
zero-phase filtered differentiation (:func:`derivatives`: a Butterworth low-pass run
forwards and backwards, scipy.signal.filtfilt, then a Savitzky-Golay derivative); the
torques pass through the same filter.

The modes of each move's free decay (the unshaped step's response once the reference stands
still) come from the eigenvalues of a shift-invariant Hankel realisation of the joint
velocities (the eigensystem realisation algorithm, :func:`decay_modes`) and are set against
the poles of a model at the goal (pkm_shaper.modal).

No ROS and no argparse: ``pkm identify`` and ``pkm calibrate`` (bringup_scripts.commands) call
:func:`identify_recordings`; recordings are read by :func:`series_from_recording` (mcap and
numpy only). docs/identification.md has the method and its accuracy.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pkm_msgs_py.robot import RobotDescription
from pkm_plant.dynamics import JOINT_MAP, friction_regressor

__all__ = [
    "IdentificationError",
    "JointSeries",
    "IdentificationSettings",
    "Estimate",
    "DecayModes",
    "Identification",
    "PARAMETERS",
    "JOINTS",
    "IDENTIFIABLE",
    "base_parameters",
    "full_parameters",
    "regressor",
    "base_regressor",
    "nullspace_basis",
    "position_noise",
    "derivatives",
    "estimate",
    "tuned_robot",
    "decay_modes",
    "identify",
    "identify_recordings",
    "series_from_recording",
    "params_yaml",
    "write_report",
]

JOINTS = ("theta1", "phi1", "theta2", "phi2")
#: The base parameters (the regressor's columns) with their units: every combination of the
#: inertial parameters the constrained dynamics depend on, and the joint friction.
PARAMETERS = (
    ("a_theta", "kg m^2"),             # m1 lc1^2 + J1 + (m2 + mp/2) L1^2
    ("a_phi", "kg m^2"),               # m2 lc2^2 + J2 + mp L2^2 / 2
    ("k", "kg m^2"),                   # (m2 lc2 + mp L2 / 2) L1
    ("platform_inertia", "kg m^2"),
    *((f"friction_viscous.{j}", "N m s/rad") for j in JOINTS),
    *((f"friction_coulomb.{j}", "N m") for j in JOINTS),
)
N_BASE = len(PARAMETERS)
_NAMES = tuple(n for n, _ in PARAMETERS)
#: Low-pass cut-off (Hz) of the differentiation filter when the positions are noisy.
DEFAULT_CUTOFF_HZ = 25.0


class IdentificationError(ValueError):
    """A recording cannot be identified from (too short, no motion, not exciting); one line."""


# ----------------------------------------------------------------------------- data
@dataclass(frozen=True)
class JointSeries:
    """One contiguous stretch of joint states (a recording, or a part of one between gaps).

    t : (n,) s, equally spaced; q : (n, 4) rad, [theta1, phi1, theta2, phi2] as published;
    effort : (n, 2) N m, the actuator torques as published with each state;
    effort_timing : ``"held"`` (each sample's torque is the one held over the period that
    ends at its stamp: the graph's plant and the sampled offline runner) or ``"sampled"``
    (the torque at the stamp itself: the continuous-PD offline runner, a drive that reports
    its present torque); move_starts : times (s) at which a goal (a reference step) was
    applied; goals : the goal points (m) of those moves; qd : (n, 4) rad/s, the published
    velocities (kept for the record; identification differentiates q itself).
    """

    t: np.ndarray
    q: np.ndarray
    effort: np.ndarray
    effort_timing: str = "held"
    move_starts: tuple[float, ...] = ()
    goals: tuple[tuple[float, float], ...] = ()
    source: str = ""
    qd: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.effort_timing not in ("held", "sampled"):
            raise IdentificationError(f"effort_timing = {self.effort_timing!r}: expected 'held' or 'sampled'")
        n = len(self.t)
        if np.shape(self.q) != (n, 4) or np.shape(self.effort) != (n, 2):
            raise IdentificationError(
                f"{self.source or 'series'}: q {np.shape(self.q)} and effort {np.shape(self.effort)} do not "
                f"match t ({n},): need (n, 4) positions and (n, 2) torques")

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0


@dataclass(frozen=True)
class IdentificationSettings:
    """How :func:`identify` treats the data.

    cutoff_hz : low-pass cut-off of the differentiation filter (Hz); None: none for
        noise-free positions (detected), else DEFAULT_CUTOFF_HZ.
    guard_s : samples this close (s) to a move start (a reference step: the torque jumps) or
        to a gap are left out of the fit; None: 3 / cutoff (0 s plus the stencil when unfiltered).
    min_parallel_sin : samples nearer a parallel singularity are left out (N ill-defined).
    decay_skip_s : the first part of each move left out of the decay fit (the large, nonlinear
        transient), s; decay_rate_hz : the decay fit's sample rate.
    condition_limit : a scaled regressor with a condition number above this is "not
        exciting enough" (IdentificationError naming the weakest combination).
    nonnegative : hold inertias and friction coefficients that come out negative at 0.
    min_joint_speed : samples where a joint turns slower than this (rad/s) are left out: there
        Coulomb friction sticks (its torque is whatever holds the joint, not F_c sign(w)) and
        the sign of a velocity that small is not measurable.
    """

    cutoff_hz: float | None = None
    guard_s: float | None = None
    min_parallel_sin: float = 0.05
    decay_skip_s: float = 0.4
    decay_rate_hz: float = 25.0
    condition_limit: float = 1e7
    nonnegative: bool = True
    min_joint_speed: float = 0.03

    def __post_init__(self) -> None:
        if self.cutoff_hz is not None and not (math.isfinite(self.cutoff_hz) and self.cutoff_hz > 0):
            raise IdentificationError(f"cutoff_hz = {self.cutoff_hz!r}: expected a frequency > 0 Hz")


# ----------------------------------------------------------------------------- the model, linear in pi
#: The dynamics' own inertial parameters, as pkm_plant.dynamics._blocks combines them.
FULL_PARAMETERS = ("a_theta", "a_phi", "k", "mp", "platform_inertia")


def full_parameters(robot: RobotDescription) -> np.ndarray:
    """[m1 lc1^2 + J1 + m2 L1^2, m2 lc2^2 + J2, m2 L1 lc2, mp, I_p, fv (4), fc (4)] (13,)."""
    r = robot
    fv = getattr(r, "friction_viscous", (0.0,) * 4)
    fc = getattr(r, "friction_coulomb", (0.0,) * 4)
    return np.array([r.m1 * r.lc1**2 + r.J1 + r.m2 * r.L1**2, r.m2 * r.lc2**2 + r.J2, r.m2 * r.L1 * r.lc2,
                     r.mp, r.platform_inertia, *fv, *fc], dtype=float)


def base_parameters(robot: RobotDescription) -> np.ndarray:
    """The base parameters (N_BASE,) of a robot description (PARAMETERS).

    The platform point mass m_p on chain 1's tip E is also on chain 2's tip (the loop is
    closed there), and both chains share their link parameters: moving a mass x from chain
    1's tip to chain 2's changes nothing, i.e. (a_theta, a_phi, k, m_p) and
    (a_theta + x L1^2, a_phi + x L2^2, k + x L1 L2, m_p - 2x) give the same constrained
    motion. The invariant combinations put half of m_p on each chain.
    """
    f = full_parameters(robot)
    L1, L2 = robot.L1, robot.L2
    mp = f[3]
    return np.array([f[0] + 0.5 * mp * L1 * L1, f[1] + 0.5 * mp * L2 * L2, f[2] + 0.5 * mp * L1 * L2, f[4],
                     *f[5:]])


def _smoothing_velocity(robot: RobotDescription) -> float:
    return float(getattr(robot, "friction_velocity_eps", 1e-3))


def regressor(robot: RobotDescription, q, qd, qdd) -> np.ndarray:
    """Y (n, 4, 13) with Y full_parameters(robot) = M(q) q'' + H(q, q') - Q_f(q'), sample by sample.

    Same terms as pkm_plant.dynamics._blocks / coriolis / friction_forces: chain j a double
    pendulum in absolute angles, the platform mass on chain 1's distal tip, friction on the
    joint-relative velocities (Coulomb smoothed as tanh(w / eps), eps the robot's
    ``friction_velocity_eps``).
    """
    q, qd, qdd = (np.atleast_2d(np.asarray(a, float)) for a in (q, qd, qdd))
    n = q.shape[0]
    L1, L2 = robot.L1, robot.L2
    d1, d2 = q[:, 0] - q[:, 1], q[:, 2] - q[:, 3]
    c1, s1, c2, s2 = np.cos(d1), np.sin(d1), np.cos(d2), np.sin(d2)
    Y = np.zeros((n, 4, 13))
    Y[:, 0, 0], Y[:, 2, 0] = qdd[:, 0], qdd[:, 2]
    Y[:, 1, 1], Y[:, 3, 1] = qdd[:, 1], qdd[:, 3]
    k0 = c1 * qdd[:, 1] + s1 * qd[:, 1] ** 2          # chain 1, row theta1: d/dk of A12 phi1'' + h1 phi1'^2
    k1 = c1 * qdd[:, 0] - s1 * qd[:, 0] ** 2          # chain 1, row phi1
    Y[:, 0, 2], Y[:, 1, 2] = k0, k1
    Y[:, 2, 2] = c2 * qdd[:, 3] + s2 * qd[:, 3] ** 2
    Y[:, 3, 2] = c2 * qdd[:, 2] - s2 * qd[:, 2] ** 2
    Y[:, 0, 3] = L1 * L1 * qdd[:, 0] + L1 * L2 * k0   # the point mass at E, on chain 1
    Y[:, 1, 3] = L2 * L2 * qdd[:, 1] + L1 * L2 * k1
    Y[:, 1, 4] = qdd[:, 1]
    Y[:, :, 5:] = -friction_regressor(qd, _smoothing_velocity(robot))   # -Q_f = -Y_f [fv, fc]
    return Y


#: Columns of the full regressor that make the base regressor (m_p's is dropped: see
#: base_parameters; with m_p = 0 the other columns carry the half-masses).
_BASE_COLUMNS = [0, 1, 2, 4, *range(5, 13)]


def base_regressor(robot: RobotDescription, q, qd, qdd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N^T Y_base (n, 2, N_BASE), N (n, 4, 2), |sin(phi1 - phi2)| (n,)): the reduced equations'
    regressor, N^T Y_base base_parameters(robot) = N^T tau_full on the robot's motions."""
    N, par = nullspace_basis(robot, q)
    Y = regressor(robot, q, qd, qdd)[:, :, _BASE_COLUMNS]
    return np.einsum("nia,nip->nap", N, Y), N, par


def nullspace_basis(robot: RobotDescription, q) -> tuple[np.ndarray, np.ndarray]:
    """(N (n, 4, 2) orthonormal with B(q) N = 0, |sin(phi1 - phi2)| (n,)) for every sample."""
    q = np.atleast_2d(np.asarray(q, float))
    L1, L2 = robot.L1, robot.L2
    th1, ph1, th2, ph2 = q.T
    b00, b01, b02, b03 = L1 * np.sin(th1), L2 * np.sin(ph1), -L1 * np.sin(th2), -L2 * np.sin(ph2)
    b10, b11, b12, b13 = -L1 * np.cos(th1), -L2 * np.cos(ph1), L1 * np.cos(th2), L2 * np.cos(ph2)
    det = b01 * b13 - b03 * b11
    safe = np.where(np.abs(det) > 1e-12, det, 1.0)
    N = np.zeros((len(q), 4, 2))
    N[:, 0, 0] = 1.0
    N[:, 2, 1] = 1.0
    for k, (a0, a1) in enumerate(((b00, b10), (b02, b12))):      # phi = -Bp^-1 Ba theta
        N[:, 1, k] = -(b13 * a0 - b03 * a1) / safe
        N[:, 3, k] = -(-b11 * a0 + b01 * a1) / safe
    Q, _ = np.linalg.qr(N)                                       # orthonormal, same column space
    return Q, np.abs(np.sin(ph1 - ph2))


# ----------------------------------------------------------------------------- derivatives
def position_noise(q: np.ndarray) -> float:
    """Rough std (rad) of what does not look smooth in q: the residual of a local sextic fit
    (a Savitzky-Golay filter of 15 samples), scaled to the noise of one sample; robust (the
    median absolute residual) so that the few kinks at reference steps do not count."""
    from scipy.signal import savgol_filter

    if len(q) < 31:
        return 0.0
    r = q - savgol_filter(q, 15, 6, axis=0)
    # a white sequence keeps 1 - h0 of its variance through (1 - SG); h0 = SG's centre weight
    h0 = savgol_filter(np.eye(31)[15], 15, 6)[15]
    mad = np.median(np.abs(r[8:-8] - np.median(r[8:-8], axis=0)), axis=0)
    return float(1.4826 * mad.max() / math.sqrt(max(1.0 - h0, 1e-9)))


def derivatives(dt: float, q: np.ndarray, tau: np.ndarray | None = None, cutoff_hz: float | None = None):
    """(q, q', q'', tau) smoothed alike: zero-phase Butterworth low-pass (order 4, filtfilt)
    at ``cutoff_hz`` (None: no low-pass) of q and tau, then Savitzky-Golay derivatives of
    the filtered q (9 samples, degree 6: exact to (omega dt)^5 on the smooth signal)."""
    from scipy.signal import butter, filtfilt, savgol_filter

    q = np.asarray(q, float)
    if cutoff_hz is not None:
        nyq = 0.5 / dt
        if not cutoff_hz < 0.9 * nyq:
            raise IdentificationError(f"cutoff_hz = {cutoff_hz:g}: must be below 0.9 x the Nyquist "
                                      f"frequency {nyq:g} Hz of the recording")
        b, a = butter(4, cutoff_hz / nyq)
        pad = min(len(q) - 1, 3 * max(len(a), len(b)) + int(2.0 / (cutoff_hz * dt)))
        q = filtfilt(b, a, q, axis=0, padtype="odd", padlen=pad)
        if tau is not None:
            tau = filtfilt(b, a, np.asarray(tau, float), axis=0, padtype="odd", padlen=pad)
    qf = savgol_filter(q, 9, 6, axis=0)
    qd = savgol_filter(q, 9, 6, deriv=1, delta=dt, axis=0)
    qdd = savgol_filter(q, 9, 6, deriv=2, delta=dt, axis=0)
    return qf, qd, qdd, tau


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


def _equations(robot: RobotDescription, s: JointSeries, settings: IdentificationSettings, cutoff,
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
        names = ", ".join(_NAMES[i] for i in np.flatnonzero(dead))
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
        combo = " ".join(f"{v[i] / np.abs(v[big[0]]):+.2f} {_NAMES[i]}" for i in big if abs(v[i]) > 0.05)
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
        bounded = [_NAMES[i] for i in np.flatnonzero(res.active_mask != 0)]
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


# ----------------------------------------------------------------------------- free decays
@dataclass
class DecayModes:
    """Modes seen in one move's free decay: goal, window, (f_hz, zeta) sorted by frequency."""

    index: int
    goal: tuple[float, float]
    t0: float
    t1: float
    f_hz: list[float]
    zeta: list[float]
    fit_pct: float | None = None
    model: dict = field(default_factory=dict)
    note: str = ""

    def to_dict(self) -> dict:
        return {"move": self.index, "goal": list(self.goal), "window_s": [self.t0, self.t1],
                "identified": [{"f_hz": f, "zeta": z} for f, z in zip(self.f_hz, self.zeta)],
                "fit_pct": self.fit_pct, "model": self.model, "note": self.note}


def decay_modes(dt: float, y: np.ndarray, order: int = 4,
                rows: int | None = None) -> tuple[np.ndarray, float]:
    """Continuous-time poles (1/s) of a free response y (n, channels) sampled every dt s.

    The eigensystem realisation algorithm on the response itself (a free response of
    x' = A x, y = C x is y_k = C A^k x_0): the block Hankel matrix H0 = [y_{i+j}] and its shift
    H1, the rank-``order`` SVD H0 = U S V^T, A = S^-1/2 U^T H1 V S^-1/2, s = log(eig A) / dt.
    Returns (poles, fit %: the rms of what the realisation leaves of y, in % of y's rms).
    """
    y = np.asarray(y, float)
    if y.ndim == 1:
        y = y[:, None]
    n, m = y.shape
    rows = rows or max(order + 2, min(n // 3, 16))
    cols = n - rows
    if cols < order + 2:
        raise IdentificationError(f"free decay too short: {n} samples for a model of order {order}")
    H = np.empty((rows * m, cols + 1))
    for i in range(rows):
        H[i * m:(i + 1) * m] = y[i:i + cols + 1].T
    H0, H1 = H[:, :-1], H[:, 1:]
    U, sv, Vt = np.linalg.svd(H0, full_matrices=False)
    U, sv, V = U[:, :order], sv[:order], Vt[:order].T
    sq = 1.0 / np.sqrt(sv)
    A = (sq[:, None] * (U.T @ H1 @ V)) * sq[None, :]
    z = np.linalg.eigvals(A)
    s = np.log(z.astype(complex)) / dt
    # how much of y the realisation reproduces: y_k = C A^k x0 with C, x0 from the SVD factors
    C = U[:m] * np.sqrt(sv)[None, :]
    x = np.sqrt(sv) * V[0]
    pred = np.empty_like(y)
    for k in range(n):
        pred[k] = C @ x
        x = A @ x
    fit = 100.0 * float(np.sqrt(np.mean((y - pred) ** 2)) / max(np.sqrt(np.mean(y**2)), 1e-300))
    return s, fit


def _oscillatory(s: np.ndarray) -> list[tuple[float, float]]:
    up = sorted((p for p in s if p.imag > 1e-6), key=abs)
    return [(abs(p) / (2 * math.pi), -p.real / abs(p)) for p in up]


def _model_modes(robot: RobotDescription, goal, q_near) -> list[tuple[float, float]] | None:
    from pkm_shaper.modal import ModalError, modes
    from pkm_plant.kinematics import inverse_kinematics

    try:
        q = inverse_kinematics(robot, goal, near=q_near)
        return [(m.f_hz, m.zeta) for m in modes(robot, q, shapes=False)]
    except (ModalError, ValueError):
        return None


# ----------------------------------------------------------------------------- the whole job
@dataclass
class Identification:
    """What :func:`identify` found: the estimate, the tuned robot, the decays, the data used."""

    nominal: RobotDescription
    tuned: RobotDescription
    estimate: Estimate
    how: dict
    decays: list[DecayModes]
    cutoff_hz: float | None
    noise_rad: float
    duration_s: float
    sources: list[str]

    def parameter_table(self) -> list[dict]:
        """Rows: physical parameter, nominal, tuned, and the base parameter it comes from."""
        rows = []
        e = self.estimate
        for i, (name, unit) in enumerate(PARAMETERS):
            nom = float(base_parameters(self.nominal)[i])
            rows.append({"name": name, "unit": unit, "nominal": nom, "estimate": float(e.values[i]),
                         "ci95": float(e.ci95[i]),
                         "held_at_zero": name in e.bounded})
        return rows

    def to_dict(self) -> dict:
        phys = {k: {"nominal": getattr(self.nominal, k), "tuned": getattr(self.tuned, k),
                    "how": self.how.get(k)}
                for k in ("m1", "m2", "J1", "J2", "mp", "platform_inertia", "friction_viscous",
                          "friction_coulomb") if hasattr(self.nominal, k)}
        return {"base_parameters": self.estimate.to_dict(), "robot": phys,
                "identifiable": IDENTIFIABLE, "cutoff_hz": self.cutoff_hz,
                "position_noise_rad": self.noise_rad,
                "duration_s": self.duration_s, "sources": self.sources,
                "decays": [d.to_dict() for d in self.decays]}


#: What the recordings determine, in words (docs/identification.md has the derivation).
IDENTIFIABLE = {
    "individually": ["platform_inertia", "friction_viscous (4 joints)", "friction_coulomb (4 joints)"],
    "combinations": ["a_theta = m1 lc1^2 + J1 + (m2 + mp/2) L1^2", "a_phi = m2 lc2^2 + J2 + mp L2^2/2",
                     "k = (m2 lc2 + mp L2/2) L1"],
    "not identifiable": "m1, m2, J1, J2, mp one by one (5 parameters, 3 combinations): the tuned file "
                        "holds the values closest to the nominal ones that reproduce the combinations",
}


def identify(series: list[JointSeries], nominal: RobotDescription,
             settings: IdentificationSettings | None = None, name: str = "tuned") -> Identification:
    """Estimate the base parameters from ``series`` and build the tuned robot; fit every move's
    free decay and put the tuned and nominal model's poles at its goal beside it."""
    settings = settings or IdentificationSettings()
    series = [s for s in series if len(s.t) > 0]
    if not series:
        raise IdentificationError("no joint states to identify from")
    dts = [float(np.median(np.diff(s.t))) for s in series if len(s.t) > 1]
    if not dts:
        raise IdentificationError("too short: every series has a single sample")
    noise = max(position_noise(s.q) for s in series)
    cutoff = settings.cutoff_hz
    if cutoff is None and noise > 1e-9:
        cutoff = DEFAULT_CUTOFF_HZ
    Ws, ys, derived = [], [], []
    counts: dict[str, int] = {}
    for s in series:
        if len(s.t) < 64:
            continue
        W, y, d = _equations(nominal, s, settings, cutoff, counts)
        Ws.append(W)
        ys.append(y)
        derived.append((s, d))
    total = sum(s.duration for s in series)
    usable = sum(len(y) for y in ys) // 2
    if usable < 2 * N_BASE:
        counts["samples"] = sum(len(s.t) for s in series)       # the short series skipped too
        raise IdentificationError(_unusable(counts, total, usable, settings))
    est = estimate(np.vstack(Ws), np.concatenate(ys), settings)
    tuned, how = tuned_robot(nominal, est.values, name=name)
    decays = _decays(derived, tuned, nominal, settings)
    return Identification(nominal=nominal, tuned=tuned, estimate=est, how=how, decays=decays,
                          cutoff_hz=cutoff, noise_rad=noise, duration_s=total,
                          sources=sorted({s.source for s in series if s.source}))


def _unusable(counts: dict[str, int], total_s: float, usable: int, settings: IdentificationSettings) -> str:
    """Why the series leave fewer usable samples than the fit needs (2 per parameter), in one line:
    too little time (the guards at the ends and around the move starts take it all), too little
    motion (the joints stand still or turn slower than ``min_joint_speed``), or too near a
    parallel singularity."""
    need = 2 * N_BASE
    timed, regular, moving = (counts.get(k, 0) for k in ("timed", "regular", "moving"))
    head = (f"{usable} usable samples of {counts.get('samples', 0)} in {total_s:.3g} s of joint states "
            f"(need {need})")
    if timed < need:
        return (f"too short: {head}: the guards at the ends and around each move start leave {timed} "
                "(record at least a few seconds of moves)")
    if regular < need:
        return (f"too near a parallel singularity: {head}: {timed - regular} of the {timed} samples away "
                f"from the ends have |sin(φ1 − φ2)| <= min_parallel_sin {settings.min_parallel_sin:g} "
                "(record moves away from it)")
    return (f"too little motion: {head}: of the {regular} samples away from the ends, {moving} have every "
            f"joint turning faster than min_joint_speed {settings.min_joint_speed:g} rad/s (the robot "
            "barely moves or stands still; record moves of several sizes)")


def _decays(derived, tuned, nominal, settings) -> list[DecayModes]:
    out: list[DecayModes] = []
    for s, (q, qd, _, _, _, dt) in derived:
        starts = list(s.move_starts)
        for i, t0 in enumerate(starts):
            t1 = starts[i + 1] if i + 1 < len(starts) else float(s.t[-1])
            goal = s.goals[i] if i < len(s.goals) else None
            a = int(np.searchsorted(s.t, t0 + settings.decay_skip_s))
            b = int(np.searchsorted(s.t, t1 - 0.05))
            step = max(int(round(1.0 / (settings.decay_rate_hz * dt))), 1)
            idx = np.arange(a, b, step)
            rec = DecayModes(index=len(out), goal=tuple(goal) if goal is not None else (math.nan, math.nan),
                             t0=float(t0 + settings.decay_skip_s), t1=float(t1), f_hz=[], zeta=[])
            if len(idx) < 24:
                rec.note = "too short to fit"
                out.append(rec)
                continue
            try:
                poles, fit = decay_modes(dt * step, qd[idx])
            except (IdentificationError, np.linalg.LinAlgError) as exc:
                rec.note = str(exc)
                out.append(rec)
                continue
            modes = _oscillatory(poles)
            rec.f_hz, rec.zeta, rec.fit_pct = [m[0] for m in modes], [m[1] for m in modes], fit
            if goal is not None:
                for label, robot in (("tuned", tuned), ("nominal", nominal)):
                    mm = _model_modes(robot, goal, q[idx[-1]])
                    if mm is not None:
                        rec.model[label] = [{"f_hz": f, "zeta": z} for f, z in mm]
            out.append(rec)
    return out


# ----------------------------------------------------------------------------- recordings
def _cdr_layout(buf: bytes):
    """Offsets of a sensor_msgs/JointState in CDR (little-endian, XCDR1 as rosbag2 stores it):
    ([(offset, count) of position, velocity, effort], names)."""
    if len(buf) < 8 or buf[1] != 1:
        raise IdentificationError("joint_states: not little-endian CDR")
    o = 4

    def align(o, n):
        return o + (-(o - 4)) % n

    def u32(o):
        return struct.unpack_from("<I", buf, o)[0]

    o = 12
    o += 4 + u32(12)                                       # frame_id
    o = align(o, 4)
    n_names = u32(o)
    o += 4
    names = []
    for _ in range(n_names):
        o = align(o, 4)
        ln = u32(o)
        names.append(bytes(buf[o + 4:o + 4 + ln - 1]).decode("utf-8", "replace"))
        o += 4 + ln
    arrays = []
    for _ in range(3):
        o = align(o, 4)
        cnt = u32(o)
        o += 4
        if cnt:
            o = align(o, 8)
        arrays.append((o, cnt))
        o += 8 * cnt
    if o > len(buf):
        raise IdentificationError("joint_states: a message is shorter than its own layout")
    return arrays, names


def _joint_state_arrays(raws: list[bytes]):
    """(stamp ns (n,), position (n, 4), velocity (n, 4), effort (n, 4)) of raw JointState
    messages, decoded with numpy: messages of one length share one layout (checked: same names)."""
    by_len: dict[int, list[int]] = {}
    for i, b in enumerate(raws):
        by_len.setdefault(len(b), []).append(i)
    n = len(raws)
    ns = np.zeros(n, np.int64)
    cols = {k: np.full((n, 4), np.nan) for k in ("position", "velocity", "effort")}
    ok = np.zeros(n, bool)
    for length, idx in by_len.items():
        block = np.frombuffer(b"".join(raws[i] for i in idx), np.uint8).reshape(len(idx), length)
        try:
            arrays, names = _cdr_layout(raws[idx[0]])
        except struct.error:
            raise IdentificationError(f"joint_states: a message of {length} bytes is not a JointState "
                                      "(cut CDR)") from None
        head = arrays[0][0] - 8 if arrays[0][1] else length
        same = (block[:, 12:head] == block[0, 12:head]).all(axis=1)       # frame_id, names: the same bytes
        sec = block[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
        nsec = block[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
        ns[idx] = sec * 1_000_000_000 + nsec
        for key, (off, cnt) in zip(("position", "velocity", "effort"), arrays):
            if cnt == 4:
                cols[key][idx] = block[:, off:off + 32].copy().view("<f8")
        ok[idx] = same & (arrays[0][1] == 4)
    return ns[ok], cols["position"][ok], cols["velocity"][ok], cols["effort"][ok]


def _read_recording(path, namespace: str | None):
    """(namespace, custom, joint_states arrays, moves) of a recording, in one pass over it.

    The integrity check every report makes (logs.integrity.check: each chunk's CRC, the
    refusal of a damaged or cut recording with report.open_bag's message) keeps the intact
    messages; joint_states are decoded from their CDR with numpy, the few goal/status
    messages with mcap-ros2 (no ROS needed)."""
    from mcap_ros2.decoder import DecoderFactory

    from bringup_scripts.analysis.report import CUSTOM_PREFIX, ReportError
    from bringup_scripts.logs.integrity import check, damage_line
    from bringup_scripts.logs.msgdefs import BagError
    from pkm_msgs_py.convert import stamp_ns, status_values

    result = check(path, keep_messages=True)
    if result.damaged:
        raise BagError(damage_line(result, path))
    if result.truncated:
        raise BagError(f"{path}: the recording is truncated; `pkm salvage {path}` salvages the complete part "
                       "into a new recording")
    custom = {}
    for key, value in ((result.metadata or {}).get("custom_data") or {}).items():
        if str(key).startswith(CUSTOM_PREFIX):
            try:
                custom[str(key)[len(CUSTOM_PREFIX):]] = json.loads(value)
            except (TypeError, ValueError):
                custom[str(key)[len(CUSTOM_PREFIX):]] = value
    by_topic: dict[str, list] = {}
    types: dict[str, str] = {}
    decode: dict[str, object] = {}
    factory = DecoderFactory()
    for fc in result.files:
        for m in fc.messages:
            ch = fc.channel(m.channel_id)
            if ch is None:
                continue
            if ch.topic not in types:
                sch = fc.schema(ch.schema_id)
                types[ch.topic] = sch.name if sch is not None else ""
                decode[ch.topic] = factory.decoder_for(ch.message_encoding, sch) if sch is not None else None
            by_topic.setdefault(ch.topic, []).append(m)

    def decoded(topic):
        fn = decode.get(topic)
        return [fn(bytes(m.data)) for m in by_topic.get(topic, [])] if fn is not None else []
    if namespace is not None:
        ns = namespace.rstrip("/")
    elif isinstance(custom.get("namespace"), str):
        ns = custom["namespace"].rstrip("/")
    else:
        js_type = "sensor_msgs/msg/JointState"
        found = [t for t, ty in types.items() if t.endswith("/joint_states") and ty == js_type]
        if not found:
            raise ReportError(f"{path}: no joint_states topic ({js_type}) among {sorted(types)}")
        ns = found[0][: -len("/joint_states")]
    js_topic = f"{ns}/joint_states"
    if js_topic not in by_topic:
        raise ReportError(f"{path}: no {js_topic} in the recording (topics: {sorted(types)})")
    if types[js_topic] != "sensor_msgs/msg/JointState":
        raise ReportError(f"{path}: {js_topic} is a {types[js_topic] or 'schema-less'} topic, "
                          "not sensor_msgs/msg/JointState")
    stamps, pos, vel, eff = _joint_state_arrays([bytes(m.data) for m in by_topic[js_topic]])
    order = np.argsort(stamps, kind="stable")
    stamps, pos, vel, eff = stamps[order], pos[order], vel[order], eff[order]
    keep = np.r_[np.diff(stamps) != 0, True] if len(stamps) else np.zeros(0, bool)
    moves = []
    from bringup_scripts.logs.goals import answer_of

    for msg in decoded(f"{ns}/goal/status"):
        v = status_values(msg)
        a = answer_of(v)
        if a is not None and a.state == "started" and "t_start" in v and a.point is not None:
            moves.append({"t0": float(v["t_start"]), "goal": a.point})
    if not moves:
        for g in decoded(f"{ns}/goal"):
            moves.append({"t0": stamp_ns(g.header.stamp) / 1e9, "goal": (g.point.x, g.point.y)})
    moves.sort(key=lambda mv: mv["t0"])
    return ns, custom, stamps[keep], pos[keep], vel[keep], eff[keep], moves


def series_from_recording(path, namespace: str | None = None) -> list[JointSeries]:
    """The joint-state series of a recording (split at gaps), with its moves and torque timing.

    joint_states must carry the four positions and the actuators' efforts ([tau1, 0, tau2, 0],
    as the plant publishes them); the moves come from goal/status ``started`` (else from the
    goal messages). The torque is ``sampled`` in an offline recording with continuous PD,
    ``held`` otherwise (the graph's plant publishes the torque it held over the period ending
    at the state's stamp).
    """
    ns, custom, stamps, pos, vel, eff, mv = _read_recording(path, namespace)
    if len(stamps) and np.isnan(eff).all():
        raise IdentificationError(f"{path}: {ns}/joint_states has no effort for the four joints "
                                  "(identification needs the applied torques)")
    good = np.isfinite(pos).all(axis=1) & np.isfinite(eff).all(axis=1)
    t, pos, eff = stamps[good] / 1e9, pos[good], eff[good]
    vel = vel[good]
    if len(t) < 2:
        raise IdentificationError(f"{path}: too short: {len(t)} joint_states message(s) with positions "
                                  "and efforts")
    sc = custom.get("scenario") if custom.get("source") == "offline" else None
    timing = "sampled" if isinstance(sc, dict) and sc.get("control_rate") is None else "held"
    dt = float(np.median(np.diff(t)))
    cuts = np.flatnonzero(np.diff(t) > 1.5 * dt) + 1
    out = []
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(t)]):
        seg = slice(int(a), int(b))
        ts = t[seg]
        inside = [m for m in mv if ts[0] - 1e-9 <= m["t0"] <= ts[-1]]
        v = vel[seg]
        out.append(JointSeries(t=ts.copy(), q=pos[seg].copy(), effort=eff[seg][:, [0, 2]].copy(),
                               qd=v.copy() if np.isfinite(v).all() else None, effort_timing=timing,
                               move_starts=tuple(float(m["t0"]) for m in inside),
                               goals=tuple(tuple(m["goal"]) for m in inside), source=str(path)))
    return out


# ----------------------------------------------------------------------------- output files
_UNITS = {"base1": "m", "base2": "m", "L1": "m", "L2": "m", "lc1": "m", "lc2": "m", "m1": "kg", "m2": "kg",
          "J1": "kg m^2", "J2": "kg m^2", "mp": "kg", "platform_inertia": "kg m^2", "working_mode": "",
          "home": "m", "friction_viscous": "N m s/rad", "friction_coulomb": "N m",
          "friction_velocity_eps": "rad/s", "kp": "N m/rad", "kd": "N m s/rad", "tau_max": "N m"}


def _yaml_scalar(v) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_yaml_scalar(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return ".inf" if v == math.inf else "-.inf" if v == -math.inf else repr(float(v))
    return str(v)


def params_yaml(ident: Identification, nominal_source: str, extra_sections: dict | None = None,
                when: str | None = None) -> str:
    """The tuned params file: the preset's keys, tuned values, comments saying where each came from.

    ``extra_sections``: the nominal file's other sections (shaper, plant, sensor ...), kept as
    they are.
    """
    import yaml

    e, t, nom = ident.estimate, ident.tuned, ident.nominal
    ci = {n: (float(v), float(c)) for n, v, c in zip(_NAMES, e.values, e.ci95)}
    lines = [
        f"# Tuned by `pkm identify`{' on ' + when if when else ''}: {len(ident.sources) or 1} recording(s), "
        f"{ident.duration_s:.1f} s of joint states, {e.samples} samples fitted.",
        f"# Nominal model: {nominal_source}. Geometry, gains, limits and working mode are the nominal ones;",
        "# the masses, inertias and friction below come from linear least squares on the constrained",
        "# dynamics (docs/identification.md). Identified base parameters (95 % intervals):",
    ]
    for name, unit in PARAMETERS[:4]:
        v, c = ci[name]
        lines.append(f"#   {name:18s} = {v:.6g} ± {c:.2g} {unit}")
    lines += [f"# fit residual {e.residual_rms:.3g} N m rms of {e.torque_rms:.3g} N m; position noise "
              f"{ident.noise_rad:.2g} rad; differentiation low-pass "
              + (f"{ident.cutoff_hz:g} Hz" if ident.cutoff_hz else "none (noise-free positions)") + ".",
              "/**:", "  ros__parameters:"]
    flat = t.to_flat()
    sections: dict[str, list[tuple[str, object]]] = {}
    for key, v in flat.items():
        sec, short = key.split(".", 1)
        sections.setdefault(sec, []).append((short, v))
    for sec, items in sections.items():
        lines.append(f"    {sec}:")
        for short, v in items:
            unit = _UNITS.get(short, "")
            if short in INERTIAL:
                note = ident.how.get(short, "")
                note = f"{note} (nominal {getattr(nom, short):.6g})"
            elif short == "platform_inertia":
                v0, c = ci["platform_inertia"]
                note = f"identified, ± {c:.2g}" + (" (held at 0: the estimate was negative)"
                                                 if "platform_inertia" in e.bounded else "")
            elif short in ("friction_viscous", "friction_coulomb"):
                cis = [ci[f"{short}.{j}"][1] for j in JOINTS]
                held = [j for j in JOINTS if f"{short}.{j}" in e.bounded]
                note = "identified, ± [" + ", ".join(f"{c:.2g}" for c in cis) + "]" + \
                    (f" (held at 0: {', '.join(held)})" if held else "")
            else:
                note = "nominal"
            text = f"      {short}: {_yaml_scalar(v)}"
            lines.append(f"{text:44s} # {unit + ', ' if unit else ''}{note}")
    for sec, body in (extra_sections or {}).items():
        if sec in sections or not isinstance(body, dict):
            continue
        lines.append(f"    {sec}:                                    # as in the nominal file")
        dumped = yaml.safe_dump(body, default_flow_style=False, sort_keys=False).rstrip().splitlines()
        lines += ["      " + ln for ln in dumped]
    return "\n".join(lines) + "\n"


def nominal_sections(path) -> dict:
    """Sections of a params file other than robot, control and limits (node settings), nested."""
    from pkm_msgs_py.robot import load_flat_params

    out: dict = {}
    for key, v in load_flat_params(path).items():
        parts = key.split(".")
        if parts[0] in ("robot", "control", "limits") or len(parts) < 2:
            continue
        d = out
        for part in parts[:-1]:
            d = d.setdefault(part, {})
        d[parts[-1]] = v
    return out


def pole_rows(ident: Identification) -> list[dict]:
    """One row per move and mode: identified (free decay) vs tuned and nominal model poles."""
    rows = []
    for d in ident.decays:
        tuned = d.model.get("tuned") or []
        nominal = d.model.get("nominal") or []
        for i, label in enumerate(("low", "high")):
            row = {"move": d.index, "goal": list(d.goal), "mode": label,
                   "identified_f_hz": d.f_hz[i] if i < len(d.f_hz) else None,
                   "identified_zeta": d.zeta[i] if i < len(d.zeta) else None,
                   "tuned_f_hz": tuned[i]["f_hz"] if i < len(tuned) else None,
                   "tuned_zeta": tuned[i]["zeta"] if i < len(tuned) else None,
                   "nominal_f_hz": nominal[i]["f_hz"] if i < len(nominal) else None,
                   "nominal_zeta": nominal[i]["zeta"] if i < len(nominal) else None,
                   "fit_pct": d.fit_pct, "note": d.note}
            rows.append(row)
    return rows


def _num(v, fmt: str = ".4g") -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def report_markdown(ident: Identification) -> str:
    e = ident.estimate
    lines = ["# Identification", "",
             f"{len(ident.sources) or 1} recording(s), {ident.duration_s:.1f} s of joint states, {e.samples} "
             f"samples fitted; position noise {ident.noise_rad:.2g} rad; low-pass "
             + (f"{ident.cutoff_hz:g} Hz" if ident.cutoff_hz else "none") + ".", "",
             "## Base parameters (linear least squares, 95 % intervals)", "",
             "| parameter | nominal | estimate | ± 95 % | unit |", "|---|---:|---:|---:|---|"]
    for row in ident.parameter_table():
        held = " (held at 0)" if row["held_at_zero"] else ""
        lines.append(f"| {row['name']} | {_num(row['nominal'], '.6g')} | "
                     f"{_num(row['estimate'], '.6g')}{held} | "
                     f"{_num(row['ci95'], '.2g')} | {row['unit']} |")
    lines += ["", f"Fit residual {e.residual_rms:.3g} N m rms against {e.torque_rms:.3g} N m rms of the "
              f"projected torques ({100 * e.residual_rms / max(e.torque_rms, 1e-300):.2f} %); condition "
              f"number of the scaled regressor {e.condition:.3g}; residual correlation length "
              f"{e.correlation_length:.1f} samples (the intervals account for it).", "",
              "## The tuned robot", "", "| parameter | nominal | tuned | how |", "|---|---:|---:|---|"]
    for k in ("m1", "m2", "J1", "J2", "mp", "platform_inertia", "friction_viscous", "friction_coulomb"):
        if not hasattr(ident.nominal, k):
            continue
        a, b = getattr(ident.nominal, k), getattr(ident.tuned, k)
        fa = ", ".join(f"{x:.4g}" for x in a) if isinstance(a, tuple) else f"{a:.6g}"
        fb = ", ".join(f"{x:.4g}" for x in b) if isinstance(b, tuple) else f"{b:.6g}"
        lines.append(f"| {k} | {fa} | {fb} | {ident.how.get(k, '')} |")
    lines += ["", "Identifiable: " + "; ".join(IDENTIFIABLE["combinations"]) + "; "
              + ", ".join(IDENTIFIABLE["individually"]) + ". " + IDENTIFIABLE["not identifiable"] + ".", "",
              "## Free decays: identified modes vs the model's poles at the goal", "",
              "| move | goal | mode | identified f [Hz] | ζ | tuned f [Hz] | ζ | nominal f [Hz] | ζ |",
              "|---:|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in pole_rows(ident):
        g = f"({r['goal'][0]:.3f}, {r['goal'][1]:.3f})"
        lines.append(f"| {r['move']} | {g} | {r['mode']} | {_num(r['identified_f_hz'])} | "
                     f"{_num(r['identified_zeta'], '.3f')} | {_num(r['tuned_f_hz'])} | "
                     f"{_num(r['tuned_zeta'], '.3f')} | "
                     f"{_num(r['nominal_f_hz'])} | {_num(r['nominal_zeta'], '.3f')} |")
    lines += ["", "The decay's damping includes the Coulomb friction's, which the linearised model "
              "leaves out (it is not linearisable at rest): with Coulomb friction the identified ζ is "
              "above the model's."]
    return "\n".join(lines) + "\n"


def plot_poles(ident: Identification, path) -> Path:
    """Identified (free decay) vs tuned and nominal model modes, per move: f and ζ."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bringup_scripts.analysis.plots import save

    rows = pole_rows(ident)
    fig, axs = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, key, label in ((axs[0], "f_hz", "f [Hz]"), (axs[1], "zeta", "ζ")):
        for src, marker, color in (("identified", "o", "k"), ("tuned", "x", "tab:blue"),
                                   ("nominal", "+", "tab:red")):
            for mode, ls in (("low", "-"), ("high", "--")):
                pts = [(r["move"], r[f"{src}_{key}"]) for r in rows if r["mode"] == mode
                       and r[f"{src}_{key}"] is not None]
                if pts:
                    x, y = zip(*pts)
                    ax.plot(x, y, marker=marker, ls="none", color=color,
                            label=f"{src} ({mode})", alpha=0.9 if mode == "low" else 0.6)
        ax.set(xlabel="move", ylabel=label)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8, ncol=3)
    fig.suptitle("Free decays after each move: identified modes vs the tuned and nominal models' "
                 "poles at the goal")
    return save(fig, Path(path))


def write_report(ident: Identification, out_dir) -> list[Path]:
    """report.md, report.json and poles.png in ``out_dir`` (created), each written atomically."""
    import json

    from bringup_scripts.files import write_text_atomic
    from pkm_msgs_py.json_values import finite_or_none, json_default

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"{out}: cannot create the report folder: {exc.strerror or exc}") from None
    md = write_text_atomic(out / "report.md", report_markdown(ident))
    doc = finite_or_none(json.loads(json.dumps(ident.to_dict(), default=json_default)))
    js = write_text_atomic(out / "report.json", json.dumps(doc, indent=1))
    png = plot_poles(ident, out / "poles.png")
    return [md, js, png]


def identify_recordings(paths, nominal: RobotDescription, out, *, nominal_path=None, report_dir=None,
                        settings: IdentificationSettings | None = None, namespace: str | None = None,
                        name: str | None = None) -> tuple[Identification, dict]:
    """What ``pkm identify`` does: read the recordings, identify, write the tuned params file
    (atomically; the nominal file's other sections are kept) and, if asked, the report.

    Returns (the identification, a JSON-able summary with the files written)."""
    import datetime

    series: list[JointSeries] = []
    for p in paths:
        series += series_from_recording(p, namespace)
    ident = identify(series, nominal, settings, name=name or Path(out).stem)
    source = str(nominal_path) if nominal_path else f"preset {nominal.name}"
    if nominal_path:
        extra = nominal_sections(nominal_path)
    else:
        from pkm_msgs_py.robot import preset_path

        extra = nominal_sections(preset_path(nominal.name)) if nominal.name in ("paper",) else {}
    when = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    text = params_yaml(ident, source, extra, when)
    from bringup_scripts.files import atomic_path
    from pkm_msgs_py.robot import load_params_file

    with atomic_path(out) as tmp:
        tmp.write_text(text)
        # the file must read back as the tuned robot (a check: never a half-right file)
        back = load_params_file(tmp, name=ident.tuned.name)
        if back != ident.tuned:
            raise IdentificationError(f"{out}: the tuned file would not read back as the tuned robot")
    files = [str(out)]
    if report_dir is not None:
        files += [str(f) for f in write_report(ident, report_dir)]
    doc = ident.to_dict()
    doc["files"] = files
    return ident, doc
