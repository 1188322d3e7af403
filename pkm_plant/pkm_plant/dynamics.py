"""Constrained dynamics of the five-bar in all four coordinates (paper eqs. 6, 12-18).

    M(q) qdd + H(q, qd) = tau - B(q)^T lambda,      B(q) qdd = -Bdot(q, qd) qd   (C(q) = 0)

M is block diagonal (each chain a double pendulum in absolute angles; the platform point
mass m_p rides on chain 1's distal tip, a rigid platform adds ``platform_inertia`` to
phi1), H the centrifugal terms, C(q) = H^2(q) - H^1(q) the loop closure, B = dC/dq.
The KKT system is solved in closed form (2 x 2 blocks), so one evaluation is a few
hundred flops; the kernels are compiled with numba (cached on disk) and also run as plain
Python when numba is disabled (``NUMBA_DISABLE_JIT=1``).

Drift control: Baumgarte terms (alpha, beta) in the constraint acceleration, and
:func:`project` onto C = 0, B qd = 0 after a step.

Joint friction (off by default): viscous and smoothed Coulomb torques at the two base joints
(on theta_j) and the two elbows (on phi_j - theta_j), entering the generalised forces; see
:func:`friction_forces` and docs/plant-effects.md.

Parameter vector: ``RobotDescription.params_array()`` (indices ``P_*`` in pkm_msgs_py.robot).
"""

from __future__ import annotations

import math

import numpy as np
from pkm_msgs_py.jit import njit

from pkm_msgs_py.robot import (P_B1X, P_B1Y, P_B2X, P_B2Y, P_FC, P_FEPS, P_FV, P_IP, P_J1, P_J2, P_L1,
                               P_L2, P_LC1, P_LC2, P_M1, P_M2, P_MP)

__all__ = ["mass_matrix", "coriolis", "constraint", "constraint_jacobian", "constraint_bdot_qd",
           "accel", "project", "kinetic_energy", "platform_position", "joint_velocities",
           "friction_forces", "friction_power", "friction_regressor", "JOINT_MAP"]

# Joint-relative velocities w = JOINT_MAP qd of the four frictional joints: the base joints
# turn by theta_j (against the ground), the elbows by phi_j - theta_j (distal against
# proximal link). A joint torque t_i acts on the link beyond the joint with its reaction
# on the link before it, so the generalised forces are JOINT_MAP^T t.
JOINT_MAP = np.array([[1.0, 0.0, 0.0, 0.0], [-1.0, 1.0, 0.0, 0.0],
                      [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, -1.0, 1.0]])


@njit
def _blocks(q, p):
    """Entries of the two 2x2 mass-matrix blocks and the centrifugal coefficients."""
    L1, L2, lc1, lc2 = p[P_L1], p[P_L2], p[P_LC1], p[P_LC2]
    m1, m2, J1, J2, mp = p[P_M1], p[P_M2], p[P_J1], p[P_J2], p[P_MP]
    a_theta = m1 * lc1 * lc1 + J1 + m2 * L1 * L1        # eq. (12) M11 (m2 L1^2: the elbow carries m2)
    a_phi = m2 * lc2 * lc2 + J2                         # eq. (12) M22
    k = m2 * L1 * lc2                                   # eq. (12) M12 / cos(theta - phi)
    d1 = q[0] - q[1]
    d2 = q[2] - q[3]
    c1, s1, c2, s2 = math.cos(d1), math.sin(d1), math.cos(d2), math.sin(d2)
    k1 = k + mp * L1 * L2                               # eq. (15): platform on chain 1
    A11 = a_theta + mp * L1 * L1
    A22 = a_phi + mp * L2 * L2 + p[P_IP]
    A12 = k1 * c1
    C11 = a_theta
    C22 = a_phi
    C12 = k * c2
    return A11, A12, A22, C11, C12, C22, k1 * s1, k * s2


@njit
def mass_matrix(q, p):
    """M(q), (4, 4), eq. (14)."""
    A11, A12, A22, C11, C12, C22, _, _ = _blocks(q, p)
    M = np.zeros((4, 4))
    M[0, 0], M[0, 1], M[1, 0], M[1, 1] = A11, A12, A12, A22
    M[2, 2], M[2, 3], M[3, 2], M[3, 3] = C11, C12, C12, C22
    return M


@njit
def coriolis(q, qd, p):
    """H(q, qd), (4,), eqs. (13), (16), (18)."""
    _, _, _, _, _, _, h1, h2 = _blocks(q, p)
    return np.array([h1 * qd[1] ** 2, -h1 * qd[0] ** 2, h2 * qd[3] ** 2, -h2 * qd[2] ** 2])


@njit
def constraint(q, p):
    """C(q) = H^2(q) - H^1(q), (2,), in m."""
    L1, L2 = p[P_L1], p[P_L2]
    cx = (p[P_B2X] + L1 * math.cos(q[2]) + L2 * math.cos(q[3])
          - p[P_B1X] - L1 * math.cos(q[0]) - L2 * math.cos(q[1]))
    cy = (p[P_B2Y] + L1 * math.sin(q[2]) + L2 * math.sin(q[3])
          - p[P_B1Y] - L1 * math.sin(q[0]) - L2 * math.sin(q[1]))
    return np.array([cx, cy])


@njit
def platform_position(q, p):
    """Position of E (chain 1's distal tip), (2,), in m."""
    L1, L2 = p[P_L1], p[P_L2]
    return np.array([p[P_B1X] + L1 * math.cos(q[0]) + L2 * math.cos(q[1]),
                     p[P_B1Y] + L1 * math.sin(q[0]) + L2 * math.sin(q[1])])


@njit
def constraint_jacobian(q, p):
    """B(q) = dC/dq, (2, 4), eq. (4)."""
    L1, L2 = p[P_L1], p[P_L2]
    B = np.empty((2, 4))
    B[0, 0], B[1, 0] = L1 * math.sin(q[0]), -L1 * math.cos(q[0])
    B[0, 1], B[1, 1] = L2 * math.sin(q[1]), -L2 * math.cos(q[1])
    B[0, 2], B[1, 2] = -L1 * math.sin(q[2]), L1 * math.cos(q[2])
    B[0, 3], B[1, 3] = -L2 * math.sin(q[3]), L2 * math.cos(q[3])
    return B


@njit
def constraint_bdot_qd(q, qd, p):
    """Bdot(q, qd) qd, (2,): the velocity-product part of C''."""
    L1, L2 = p[P_L1], p[P_L2]
    w0, w1, w2, w3 = qd[0] ** 2, qd[1] ** 2, qd[2] ** 2, qd[3] ** 2
    gx = (L1 * math.cos(q[0]) * w0 + L2 * math.cos(q[1]) * w1
          - L1 * math.cos(q[2]) * w2 - L2 * math.cos(q[3]) * w3)
    gy = (L1 * math.sin(q[0]) * w0 + L2 * math.sin(q[1]) * w1
          - L1 * math.sin(q[2]) * w2 - L2 * math.sin(q[3]) * w3)
    return np.array([gx, gy])


@njit
def _joint_friction(w, fv, fc, eps):
    """Friction torque (N m) of one joint at relative velocity w (rad/s): -fv w - fc tanh(w/eps)."""
    t = -fv * w
    if fc != 0.0:
        t -= fc * math.tanh(w / eps)
    return t


@njit
def joint_velocities(qd):
    """w (4,) = JOINT_MAP qd: base joints theta_j', elbows phi_j' - theta_j' (rad/s)."""
    return np.array([qd[0], qd[1] - qd[0], qd[2], qd[3] - qd[2]])


@njit
def friction_forces(qd, p):
    """Generalised friction forces Q_f (4,) in q's coordinates (N m): JOINT_MAP^T t(w)."""
    eps = p[P_FEPS]
    t0 = _joint_friction(qd[0], p[P_FV], p[P_FC], eps)
    t1 = _joint_friction(qd[1] - qd[0], p[P_FV + 1], p[P_FC + 1], eps)
    t2 = _joint_friction(qd[2], p[P_FV + 2], p[P_FC + 2], eps)
    t3 = _joint_friction(qd[3] - qd[2], p[P_FV + 3], p[P_FC + 3], eps)
    return np.array([t0 - t1, t1, t2 - t3, t3])


@njit
def friction_power(qd, p):
    """Power of the friction forces, Q_f . qd = t . w <= 0 (W): minus the dissipated power."""
    Q = friction_forces(qd, p)
    return Q[0] * qd[0] + Q[1] * qd[1] + Q[2] * qd[2] + Q[3] * qd[3]


@njit
def accel(q, qd, tau1, tau2, p, alpha, beta, out):
    """Constrained accelerations: fills ``out[0:4]`` = qdd and ``out[4:6]`` = lambda.

    Solves M qdd + H = tau - B^T lambda with B qdd = -Bdot qd - 2 alpha B qd - beta^2 C
    (Baumgarte; alpha = beta = 0 gives the exact index-1 form) by block elimination:
    lambda = W^-1 (B M^-1 (tau - H) - gamma), W = B M^-1 B^T. tau acts on theta1, theta2;
    the joint friction (:func:`friction_forces`, zero in the ideal plant) adds to tau - H.
    """
    A11, A12, A22, C11, C12, C22, h1, h2 = _blocks(q, p)
    eps = p[P_FEPS]
    t0 = _joint_friction(qd[0], p[P_FV], p[P_FC], eps)
    t1 = _joint_friction(qd[1] - qd[0], p[P_FV + 1], p[P_FC + 1], eps)
    t2 = _joint_friction(qd[2], p[P_FV + 2], p[P_FC + 2], eps)
    t3 = _joint_friction(qd[3] - qd[2], p[P_FV + 3], p[P_FC + 3], eps)
    f0 = tau1 - h1 * qd[1] ** 2 + (t0 - t1)
    f1 = h1 * qd[0] ** 2 + t1
    f2 = tau2 - h2 * qd[3] ** 2 + (t2 - t3)
    f3 = h2 * qd[2] ** 2 + t3
    # inverses of the two 2x2 blocks
    da = A11 * A22 - A12 * A12
    dc = C11 * C22 - C12 * C12
    ia11, ia12, ia22 = A22 / da, -A12 / da, A11 / da
    ic11, ic12, ic22 = C22 / dc, -C12 / dc, C11 / dc
    L1, L2 = p[P_L1], p[P_L2]
    s0, c0 = math.sin(q[0]), math.cos(q[0])
    s1, c1 = math.sin(q[1]), math.cos(q[1])
    s2, c2 = math.sin(q[2]), math.cos(q[2])
    s3, c3 = math.sin(q[3]), math.cos(q[3])
    b00, b01, b02, b03 = L1 * s0, L2 * s1, -L1 * s2, -L2 * s3
    b10, b11, b12, b13 = -L1 * c0, -L2 * c1, L1 * c2, L2 * c3
    # unconstrained accelerations u = M^-1 f
    u0 = ia11 * f0 + ia12 * f1
    u1 = ia12 * f0 + ia22 * f1
    u2 = ic11 * f2 + ic12 * f3
    u3 = ic12 * f2 + ic22 * f3
    # X = M^-1 B^T (4 x 2)
    x00 = ia11 * b00 + ia12 * b01
    x10 = ia12 * b00 + ia22 * b01
    x20 = ic11 * b02 + ic12 * b03
    x30 = ic12 * b02 + ic22 * b03
    x01 = ia11 * b10 + ia12 * b11
    x11 = ia12 * b10 + ia22 * b11
    x21 = ic11 * b12 + ic12 * b13
    x31 = ic12 * b12 + ic22 * b13
    w00 = b00 * x00 + b01 * x10 + b02 * x20 + b03 * x30
    w01 = b00 * x01 + b01 * x11 + b02 * x21 + b03 * x31
    w11 = b10 * x01 + b11 * x11 + b12 * x21 + b13 * x31
    # gamma = -Bdot qd - 2 alpha B qd - beta^2 C
    w0, w1, w2, w3 = qd[0] ** 2, qd[1] ** 2, qd[2] ** 2, qd[3] ** 2
    g0 = -(L1 * c0 * w0 + L2 * c1 * w1 - L1 * c2 * w2 - L2 * c3 * w3)
    g1 = -(L1 * s0 * w0 + L2 * s1 * w1 - L1 * s2 * w2 - L2 * s3 * w3)
    if alpha != 0.0 or beta != 0.0:
        v0 = b00 * qd[0] + b01 * qd[1] + b02 * qd[2] + b03 * qd[3]
        v1 = b10 * qd[0] + b11 * qd[1] + b12 * qd[2] + b13 * qd[3]
        C0 = p[P_B2X] + L1 * c2 + L2 * c3 - p[P_B1X] - L1 * c0 - L2 * c1
        C1 = p[P_B2Y] + L1 * s2 + L2 * s3 - p[P_B1Y] - L1 * s0 - L2 * s1
        g0 -= 2.0 * alpha * v0 + beta * beta * C0
        g1 -= 2.0 * alpha * v1 + beta * beta * C1
    r0 = b00 * u0 + b01 * u1 + b02 * u2 + b03 * u3 - g0
    r1 = b10 * u0 + b11 * u1 + b12 * u2 + b13 * u3 - g1
    dw = w00 * w11 - w01 * w01
    lam0 = (w11 * r0 - w01 * r1) / dw
    lam1 = (w00 * r1 - w01 * r0) / dw
    out[0] = u0 - x00 * lam0 - x01 * lam1
    out[1] = u1 - x10 * lam0 - x11 * lam1
    out[2] = u2 - x20 * lam0 - x21 * lam1
    out[3] = u3 - x30 * lam0 - x31 * lam1
    out[4] = lam0
    out[5] = lam1


@njit
def _b_rows(x, L1, L2):
    """Entries of B(q) (2 x 4) as scalars: row 0 then row 1."""
    s0, c0 = math.sin(x[0]), math.cos(x[0])
    s1, c1 = math.sin(x[1]), math.cos(x[1])
    s2, c2 = math.sin(x[2]), math.cos(x[2])
    s3, c3 = math.sin(x[3]), math.cos(x[3])
    return (L1 * s0, L2 * s1, -L1 * s2, -L2 * s3, -L1 * c0, -L2 * c1, L1 * c2, L2 * c3,
            L1 * c0 + L2 * c1, L1 * s0 + L2 * s1, L1 * c2 + L2 * c3, L1 * s2 + L2 * s3)


@njit
def _min_norm_correction(x, off, b, r0, r1):
    """x[off:off+4] -= B^T (B B^T)^-1 r, with B given by its 8 entries b."""
    g00 = b[0] * b[0] + b[1] * b[1] + b[2] * b[2] + b[3] * b[3]
    g01 = b[0] * b[4] + b[1] * b[5] + b[2] * b[6] + b[3] * b[7]
    g11 = b[4] * b[4] + b[5] * b[5] + b[6] * b[6] + b[7] * b[7]
    det = g00 * g11 - g01 * g01
    y0 = (g11 * r0 - g01 * r1) / det
    y1 = (g00 * r1 - g01 * r0) / det
    for i in range(4):
        x[off + i] -= b[i] * y0 + b[4 + i] * y1


@njit
def project(x, p, iterations):
    """Project x = [q, qd] onto C(q) = 0 (Gauss-Newton, minimum-norm) and B(q) qd = 0.

    Returns the largest |C| seen before the position correction (the drift of the step).
    Scalar code, no allocation: it runs after every integrator step.
    """
    L1, L2 = p[P_L1], p[P_L2]
    dx, dy = p[P_B2X] - p[P_B1X], p[P_B2Y] - p[P_B1Y]
    drift = 0.0
    b = _b_rows(x, L1, L2)
    for it in range(iterations):
        C0 = dx + b[10] - b[8]
        C1 = dy + b[11] - b[9]
        n = max(abs(C0), abs(C1))
        if it == 0:
            drift = n
        if n < 1e-15:
            break
        _min_norm_correction(x, 0, b, C0, C1)
        b = _b_rows(x, L1, L2)
    v0 = b[0] * x[4] + b[1] * x[5] + b[2] * x[6] + b[3] * x[7]
    v1 = b[4] * x[4] + b[5] * x[5] + b[6] * x[6] + b[7] * x[7]
    _min_norm_correction(x, 4, b, v0, v1)
    return drift


@njit
def kinetic_energy(q, qd, p):
    """T = 1/2 qd^T M(q) qd, in J."""
    A11, A12, A22, C11, C12, C22, _, _ = _blocks(q, p)
    return 0.5 * (A11 * qd[0] ** 2 + 2 * A12 * qd[0] * qd[1] + A22 * qd[1] ** 2
                  + C11 * qd[2] ** 2 + 2 * C12 * qd[2] * qd[3] + C22 * qd[3] ** 2)


def friction_regressor(qd, eps: float) -> np.ndarray:
    """Y (..., 4, 8) with Q_f = Y @ [fv (4), fc (4)]: the friction model, linear in its
    coefficients for a given smoothing velocity eps (rad/s); qd (..., 4) in rad/s.

    Y = JOINT_MAP^T [-diag(w), -diag(tanh(w / eps))], w = JOINT_MAP qd (what identification
    regresses on; :func:`friction_forces` is the same model for one state).
    """
    w = np.asarray(qd, float) @ JOINT_MAP.T
    cols = np.concatenate([-w, -np.tanh(w / eps)], axis=-1)          # (..., 8): t_i per unit coefficient
    Y = np.zeros(w.shape[:-1] + (4, 8))
    for i in range(8):
        Y[..., :, i] = JOINT_MAP[i % 4] * cols[..., i, None]         # column i of Q = T^T t
    return Y
