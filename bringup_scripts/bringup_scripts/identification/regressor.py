"""The identification's data and model: joint series, settings, the regressor linear in the
dynamics' parameters (full and base), the null-space basis that eliminates the multipliers, and the
filtered derivatives of the measured positions (docs/identification.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pkm_msgs_py.robot import RobotDescription
from pkm_plant.dynamics import friction_regressor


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


BASE_NAMES = tuple(n for n, _ in PARAMETERS)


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
