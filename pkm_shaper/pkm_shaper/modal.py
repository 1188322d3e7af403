"""Poles of the PD closed loop linearised about a configuration (paper eqs. 7-10).

About an equilibrium q0 (at rest, lambda0 = 0, so the centrifugal terms and d(B^T lambda)/dq
vanish) the closed loop is

    M(q0) dq'' + D dq' + Kp~ dq + B(q0)^T dlambda = 0,    B(q0) dq = 0,

with Kp~ = diag(kp1, 0, kp2, 0) and D = Kd~ + Dv, Kd~ = diag(kd1, 0, kd2, 0) the PD damping
and Dv = T^T diag(fv) T the joints' viscous friction (:func:`damping_matrix`; T =
pkm_plant.dynamics.JOINT_MAP maps qd to the joint velocities theta_j', phi_j' - theta_j', so
an elbow's friction couples theta_j and phi_j). Coulomb friction is not linearised: it is
zero at rest and its smoothed slope F_c / eps there is an artefact of the smoothing, not a
damping of the oscillation (docs/plant-effects.md). Two ways to the poles, which must agree:

(a) :func:`poles_descriptor`: the descriptor pencil of eq. (9)/(10) in x = [dq, dq', dlambda]
    (10 states), solved as a generalised eigenproblem; the 6 infinite eigenvalues of the
    constraint rows are discarded.
(b) :func:`poles_reduced`: reduction to the actuated coordinates through the null space
    N of B(q0) (dq = N dtheta): Mr = N^T M N, Dr = N^T D N, Kp on a 2-DOF system; its 4
    poles are the roots of det(Mr s^2 + Dr s + Kp) = 0 (compiled, a few microseconds;
    vectorised over many configurations by :func:`modes_many`).

Modes are sorted by natural frequency: ``low`` then ``high``. f_hz = omega_n / (2 pi).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from pkm_msgs_py.jit import njit

from pkm_msgs_py.robot import P_FV, RobotDescription
from pkm_plant.dynamics import JOINT_MAP, constraint_jacobian, mass_matrix
from pkm_plant.kinematics import inverse_kinematics, inverse_kinematics_many

__all__ = [
    "Mode",
    "ModalError",
    "PoleSolver",
    "poles_descriptor",
    "poles_reduced",
    "modes",
    "modes_at_point",
    "modes_many",
    "reduced_matrices",
    "reduced_state_space",
    "damping_matrix",
    "MODE_LABELS",
]

MODE_LABELS = ("low", "high")


class ModalError(ValueError):
    """The linearisation is undefined at this configuration (singular, unstable, overdamped)."""


@dataclass(frozen=True)
class Mode:
    """One oscillatory mode of the linearised closed loop.

    pole : the eigenvalue with positive imaginary part, s = -zeta omega_n + i omega_d (1/s).
    omega_n, omega_d : natural and damped frequency (rad/s); zeta : damping ratio;
    f_hz = omega_n / (2 pi); shape : complex mode shape in (theta1, theta2), unit norm.
    """

    label: str
    pole: complex
    omega_n: float
    zeta: float
    omega_d: float
    f_hz: float
    shape: tuple[complex, complex] = (1.0 + 0j, 0j)

    def to_dict(self) -> dict:
        return {
            "label": self.label,
            "f_hz": self.f_hz,
            "zeta": self.zeta,
            "omega_n": self.omega_n,
            "omega_d": self.omega_d,
            "pole": [self.pole.real, self.pole.imag],
            "shape": [[c.real, c.imag] for c in self.shape],
        }


def _gains(robot: RobotDescription):
    return np.asarray(robot.kp, float), np.asarray(robot.kd, float)


def damping_matrix(robot: RobotDescription) -> np.ndarray:
    """D (4, 4) = diag(kd1, 0, kd2, 0) + T^T diag(fv) T: PD damping and viscous joint friction
    in q's coordinates (N m s/rad); T = JOINT_MAP (base joints theta_j, elbows phi_j - theta_j)."""
    kd = np.asarray(robot.kd, float)
    return np.diag([kd[0], 0.0, kd[1], 0.0]) + JOINT_MAP.T @ np.diag(robot.friction_viscous) @ JOINT_MAP


@njit
def _reduced_damping(N, p, kd1, kd2):
    """Dr = N^T D N (2, 2) with D of :func:`damping_matrix`, N's actuated rows the identity.

    Per unit actuated velocity the base joints turn by the rows of the identity, elbow j by
    u_j = N[2j+1] - N[2j], so Dr = diag(kd1 + fv_theta1, kd2 + fv_theta2) + sum_j fv_phij u_j^T u_j.
    """
    Dr = np.zeros((2, 2))
    Dr[0, 0] = kd1 + p[P_FV]
    Dr[1, 1] = kd2 + p[P_FV + 2]
    for j in range(2):
        b = p[P_FV + 2 * j + 1]
        u0, u1 = N[2 * j + 1, 0] - N[2 * j, 0], N[2 * j + 1, 1] - N[2 * j, 1]
        Dr[0, 0] += b * u0 * u0
        Dr[0, 1] += b * u0 * u1
        Dr[1, 1] += b * u1 * u1
    Dr[1, 0] = Dr[0, 1]
    return Dr


@njit
def _nullspace(B):
    """N (4, 2) with B N = 0 and N's actuated rows (0, 2) the identity."""
    bp00, bp01, bp10, bp11 = B[0, 1], B[0, 3], B[1, 1], B[1, 3]
    det = bp00 * bp11 - bp01 * bp10
    N = np.zeros((4, 2))
    N[0, 0] = 1.0
    N[2, 1] = 1.0
    if abs(det) <= 1e-12:  # parallel singularity: no reduction (callers check det)
        return N, det
    for k in range(2):
        a0, a1 = B[0, 2 * k], B[1, 2 * k]  # column of theta_{k+1}
        # phi = -Bp^-1 Ba
        N[1, k] = -(bp11 * a0 - bp01 * a1) / det
        N[3, k] = -(-bp10 * a0 + bp00 * a1) / det
    return N, det


@njit
def _reduced_mass(q, p):
    M = mass_matrix(q, p)
    B = constraint_jacobian(q, p)
    N, det = _nullspace(B)
    return N.T @ M @ N, N, det


@njit
def _poles_reduced_kernel(q, p, kp1, kp2, kd1, kd2):
    Mr, N, det = _reduced_mass(q, p)
    if abs(det) <= 1e-12:
        return np.zeros(4, dtype=np.complex128), Mr, det
    # det(Mr s^2 + Dr s + K) = a4 s^4 + a3 s^3 + a2 s^2 + a1 s + a0 (Dr symmetric, K diagonal)
    Dr = _reduced_damping(N, p, kd1, kd2)
    m11, m12, m22 = Mr[0, 0], Mr[0, 1], Mr[1, 1]
    d11, d12, d22 = Dr[0, 0], Dr[0, 1], Dr[1, 1]
    a4 = m11 * m22 - m12 * m12
    a3 = m11 * d22 + m22 * d11 - 2.0 * m12 * d12
    a2 = m11 * kp2 + m22 * kp1 + d11 * d22 - d12 * d12
    a1 = d11 * kp2 + d22 * kp1
    a0 = kp1 * kp2
    comp = np.zeros((4, 4))
    comp[0, 0] = -a3 / a4
    comp[0, 1] = -a2 / a4
    comp[0, 2] = -a1 / a4
    comp[0, 3] = -a0 / a4
    comp[1, 0] = 1.0
    comp[2, 1] = 1.0
    comp[3, 2] = 1.0
    return np.linalg.eigvals(comp.astype(np.complex128)), Mr, det


def reduced_matrices(robot: RobotDescription, q) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(Mr, Dr, Kp, N): the 2-DOF closed loop in the actuated coordinates at q (Dr = N^T D N:
    PD damping and viscous joint friction)."""
    p = robot.params_array()
    Mr, N, det = _reduced_mass(np.asarray(q, float), p)
    if not abs(det) > 1e-12:
        raise ModalError(
            f"q = {np.round(q, 6).tolist()}: B's passive columns are singular "
            "(parallel singularity), no reduction to the actuated coordinates"
        )
    kp, kd = _gains(robot)
    return Mr, _reduced_damping(N, p, float(kd[0]), float(kd[1])), np.diag(kp), N


def reduced_state_space(robot: RobotDescription, q) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the reduced closed loop, state [dtheta, dtheta'], input the reference theta_ref."""
    Mr, D, K, _ = reduced_matrices(robot, q)
    Mi = np.linalg.inv(Mr)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Mi @ K, -Mi @ D]])
    Bm = np.vstack([np.zeros((2, 2)), Mi @ K])
    return A, Bm


class PoleSolver:
    """Method (b) for one robot with its parameters prepared once: ``solver(q)`` -> 4 poles.

    This is what the shaper node and the scheduled design call at every impulse.
    """

    def __init__(self, robot: RobotDescription):
        self.p = robot.params_array()
        kp, kd = _gains(robot)
        self.gains = (float(kp[0]), float(kp[1]), float(kd[0]), float(kd[1]))

    def __call__(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        ev, _, det = _poles_reduced_kernel(q, self.p, *self.gains)
        if not abs(det) > 1e-12:
            raise ModalError(f"q = {np.round(q, 6).tolist()}: parallel singularity, poles undefined")
        return ev


def poles_reduced(robot: RobotDescription, q) -> np.ndarray:
    """The 4 closed-loop poles (complex, 1/s) by method (b), the null space of B(q0)."""
    return PoleSolver(robot)(q)


def poles_descriptor(robot: RobotDescription, q) -> np.ndarray:
    """The finite closed-loop poles (complex, 1/s) by method (a), the descriptor pencil.

    E x' = A x with x = [dq, dv, dlambda], E = diag(I, M, 0),
    A = [[0, I, 0], [-Kp~, -D, -B^T], [B, 0, 0]] (D: :func:`damping_matrix`). The pencil has
    exactly 4 finite eigenvalues (2 degrees of freedom) and 6 infinite ones in Jordan chains of
    the index-3 constraint; in floating point those come out as huge (|s| ~ 1e5..1e8 1/s) or
    infinite values (with passive-joint damping they are perturbed most), so the 4 smallest
    in magnitude are the poles.
    """
    q = np.asarray(q, float)
    p = robot.params_array()
    M = mass_matrix(q, p)
    B = constraint_jacobian(q, p)
    kp, _ = _gains(robot)
    Kp = np.diag([kp[0], 0, kp[1], 0])
    Kd = damping_matrix(robot)
    Z = np.zeros
    A = np.block([[Z((4, 4)), np.eye(4), Z((4, 2))], [-Kp, -Kd, -B.T], [B, Z((2, 4)), Z((2, 2))]])
    E = np.block([[np.eye(4), Z((4, 4)), Z((4, 2))], [Z((4, 4)), M, Z((4, 2))], [Z((2, 10))]])
    alpha, beta = scipy.linalg.eig(A, E, right=False, homogeneous_eigvals=True)
    # |s| = |alpha / beta| through the chordal ratio |beta| / (|alpha| + |beta|), which is 0 for s = inf
    finite = np.argsort(-np.abs(beta) / (np.abs(alpha) + np.abs(beta)), kind="stable")[:4]
    ev = alpha[finite] / beta[finite]
    return ev[np.argsort(np.abs(ev))]


def _to_modes(ev: np.ndarray, q, robot: RobotDescription | None = None) -> list[Mode]:
    upper = [s for s in ev if s.imag > 1e-9]
    if len(upper) != 2:
        raise ModalError(
            f"q = {np.round(np.asarray(q), 6).tolist()}: expected two oscillatory modes, "
            f"got poles {np.round(ev, 6).tolist()} (overdamped or singular configuration)"
        )
    out = []
    for s in sorted(upper, key=abs):
        wn = abs(s)
        zeta = -s.real / wn
        out.append((s, wn, zeta))
    shapes = [(1.0 + 0j, 0j), (0j, 1.0 + 0j)]
    if robot is not None:
        Mr, D, K, _ = reduced_matrices(robot, q)
        shapes = []
        for s, _, _ in out:
            Q = Mr * s**2 + D * s + K
            # null vector of the 2x2 singular matrix Q
            v = np.array([-Q[0, 1], Q[0, 0]]) if abs(Q[0, 0]) + abs(Q[0, 1]) > 0 else np.array([1, 0])
            v = v / np.linalg.norm(v)
            k = int(np.argmax(np.abs(v)))
            v = v * abs(v[k]) / v[k]
            shapes.append((complex(v[0]), complex(v[1])))
    return [
        Mode(
            MODE_LABELS[i],
            complex(s),
            float(wn),
            float(z),
            float(s.imag),
            float(wn / (2 * math.pi)),
            shapes[i],
        )
        for i, (s, wn, z) in enumerate(out)
    ]


def modes(robot: RobotDescription, q, method: str = "reduced", shapes: bool = True) -> list[Mode]:
    """Both modes (low, high) at configuration q; method ``reduced`` or ``descriptor``."""
    if method == "reduced":
        ev = poles_reduced(robot, q)
    elif method == "descriptor":
        ev = poles_descriptor(robot, q)
    else:
        raise ModalError(f"method = {method!r}: expected 'reduced' or 'descriptor'")
    return _to_modes(ev, q, robot if shapes else None)


def modes_at_point(
    robot: RobotDescription, point, near=None, method: str = "reduced"
) -> tuple[np.ndarray, list[Mode]]:
    """(q, modes) with E at ``point`` in the robot's working mode."""
    q = inverse_kinematics(robot, point, near=near)
    return q, modes(robot, q, method)


def modes_many(robot: RobotDescription, points: np.ndarray) -> dict[str, np.ndarray]:
    """Vectorised modal map over an (..., 2) array of points.

    Returns arrays of shape (...,): ``f_low``, ``zeta_low``, ``f_high``, ``zeta_high``
    (NaN where unreachable or not two oscillatory modes) and ``q`` (..., 4).
    """
    pts = np.asarray(points, float)
    shape = pts.shape[:-1]
    q, ok = inverse_kinematics_many(robot, pts.reshape(-1, 2))
    n = q.shape[0]
    qq = np.where(ok[:, None], q, 0.0)
    p = robot.params_array()
    L1, L2 = robot.L1, robot.L2
    th1, ph1, th2, ph2 = qq.T
    # N (n, 4, 2) from B's columns, vectorised
    B = np.stack(
        [
            np.stack([L1 * np.sin(th1), L2 * np.sin(ph1), -L1 * np.sin(th2), -L2 * np.sin(ph2)], -1),
            np.stack([-L1 * np.cos(th1), -L2 * np.cos(ph1), L1 * np.cos(th2), L2 * np.cos(ph2)], -1),
        ],
        -2,
    )
    Bp = B[:, :, [1, 3]]
    Ba = B[:, :, [0, 2]]
    det = Bp[:, 0, 0] * Bp[:, 1, 1] - Bp[:, 0, 1] * Bp[:, 1, 0]
    good = ok & (np.abs(det) > 1e-9)
    Bp_safe = np.where(good[:, None, None], Bp, np.eye(2))
    Np = -np.linalg.solve(Bp_safe, Ba)  # (n, 2, 2): passive rows
    N = np.zeros((n, 4, 2))
    N[:, 0, 0] = 1.0
    N[:, 2, 1] = 1.0
    N[:, 1, :] = Np[:, 0, :]
    N[:, 3, :] = Np[:, 1, :]
    # block-diagonal M, vectorised (same entries as pkm_plant.dynamics._blocks)
    m1, m2, J1, J2, mp, Ip = robot.m1, robot.m2, robot.J1, robot.J2, robot.mp, robot.platform_inertia
    a_theta = m1 * robot.lc1**2 + J1 + m2 * L1**2
    a_phi = m2 * robot.lc2**2 + J2
    k = m2 * L1 * robot.lc2
    M = np.zeros((n, 4, 4))
    M[:, 0, 0] = a_theta + mp * L1**2
    M[:, 1, 1] = a_phi + mp * L2**2 + Ip
    M[:, 0, 1] = M[:, 1, 0] = (k + mp * L1 * L2) * np.cos(th1 - ph1)
    M[:, 2, 2] = a_theta
    M[:, 3, 3] = a_phi
    M[:, 2, 3] = M[:, 3, 2] = k * np.cos(th2 - ph2)
    del p
    Mr = np.einsum("nia,nij,njb->nab", N, M, N)
    Dr = np.einsum("nia,ij,njb->nab", N, damping_matrix(robot), N)
    kp, _ = _gains(robot)
    m11, m12, m22 = Mr[:, 0, 0], Mr[:, 0, 1], Mr[:, 1, 1]
    d11, d12, d22 = Dr[:, 0, 0], Dr[:, 0, 1], Dr[:, 1, 1]
    a4 = m11 * m22 - m12**2
    a4 = np.where(good, a4, 1.0)
    comp = np.zeros((n, 4, 4))
    comp[:, 0, 0] = -(m11 * d22 + m22 * d11 - 2 * m12 * d12) / a4
    comp[:, 0, 1] = -(m11 * kp[1] + m22 * kp[0] + d11 * d22 - d12**2) / a4
    comp[:, 0, 2] = -(d11 * kp[1] + d22 * kp[0]) / a4
    comp[:, 0, 3] = -(kp[0] * kp[1]) / a4
    comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
    ev = np.linalg.eigvals(comp)
    ev = np.where(ev.imag > 1e-9, ev, np.nan + 0j)
    wn = np.abs(ev)
    order = np.argsort(np.where(np.isnan(wn), np.inf, wn), axis=1)
    wn = np.take_along_axis(wn, order, 1)[:, :2]
    evs = np.take_along_axis(ev, order, 1)[:, :2]
    zeta = -evs.real / wn
    two = np.isfinite(wn).all(axis=1) & good
    out = {}
    for i, lab in enumerate(MODE_LABELS):
        out[f"f_{lab}"] = np.where(two, wn[:, i] / (2 * np.pi), np.nan).reshape(shape)
        out[f"zeta_{lab}"] = np.where(two, zeta[:, i], np.nan).reshape(shape)
    out["q"] = q.reshape(shape + (4,))
    return out
