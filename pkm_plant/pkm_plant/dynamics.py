"""Constrained dynamics of the five-bar in all four coordinates (paper eqs. 6, 12-18).

    M(q) qdd + H(q, qd) = tau - B(q)^T lambda,      B(q) qdd = -Bdot(q, qd) qd   (C(q) = 0)

M is block diagonal (each chain a double pendulum in absolute angles; the platform point
mass m_p rides on chain 1's distal tip, a rigid platform adds ``platform_inertia`` to
phi1), H the centrifugal terms, C(q) = H^2(q) - H^1(q) the loop closure, B = dC/dq.
The KKT system is solved in closed form (2 x 2 blocks), so one evaluation is a few
hundred flops and eight transcendental calls (:func:`sincos4`: the sines and cosines of the
four angles; those of theta_j - phi_j follow from them). The ``*_trig`` / ``*_scalar`` kernels
take those eight numbers and scalars, so an integrator computes them once per state and calls
no helper with an array argument in its inner loop; ``accel``, ``project`` etc. are the array
entry points. The parameter vector may be an array or a tuple (``p[P_*]`` either way). The
kernels are compiled with numba (cached on disk) and also run as plain Python when numba is
disabled (``NUMBA_DISABLE_JIT=1``).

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

__all__ = ["mass_matrix", "coriolis", "constraint", "constraint_jacobian",
           "accel", "project", "kinetic_energy", "platform_position",
           "friction_forces", "friction_power", "friction_regressor", "JOINT_MAP", "sincos4", "accel_trig",
           "project_trig", "project_scalar", "constraint_norm_trig", "platform_trig", "kinetic_trig"]

# Joint-relative velocities w = JOINT_MAP qd of the four frictional joints: the base joints
# turn by theta_j (against the ground), the elbows by phi_j - theta_j (distal against
# proximal link). A joint torque t_i acts on the link beyond the joint with its reaction
# on the link before it, so the generalised forces are JOINT_MAP^T t.
JOINT_MAP = np.array([[1.0, 0.0, 0.0, 0.0], [-1.0, 1.0, 0.0, 0.0],
                      [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, -1.0, 1.0]])


@njit
def sincos4(q0, q1, q2, q3):
    """(sin q0, cos q0, ..., sin q3, cos q3): the only transcendental calls of one evaluation.

    Every kernel below takes these eight numbers (``tr``) instead of the angles, so that an
    integrator evaluates them once per state (the projection's last ones serve the next step's
    first stage, the singularity check and the output record)."""
    return (math.sin(q0), math.cos(q0), math.sin(q1), math.cos(q1),
            math.sin(q2), math.cos(q2), math.sin(q3), math.cos(q3))


@njit
def _blocks_trig(tr, p):
    """Entries of the two 2x2 mass-matrix blocks and the centrifugal coefficients, from sincos4."""
    s0, c0, s1, c1, s2, c2, s3, c3 = tr
    L1, L2, lc1, lc2 = p[P_L1], p[P_L2], p[P_LC1], p[P_LC2]
    m1, m2, J1, J2, mp = p[P_M1], p[P_M2], p[P_J1], p[P_J2], p[P_MP]
    a_theta = m1 * lc1 * lc1 + J1 + m2 * L1 * L1        # eq. (12) M11 (m2 L1^2: the elbow carries m2)
    a_phi = m2 * lc2 * lc2 + J2                         # eq. (12) M22
    k = m2 * L1 * lc2                                   # eq. (12) M12 / cos(theta - phi)
    # cos, sin of theta_j - phi_j by the angle-difference identities
    cd1, sd1 = c0 * c1 + s0 * s1, s0 * c1 - c0 * s1
    cd2, sd2 = c2 * c3 + s2 * s3, s2 * c3 - c2 * s3
    k1 = k + mp * L1 * L2                               # eq. (15): platform on chain 1
    A11 = a_theta + mp * L1 * L1
    A22 = a_phi + mp * L2 * L2 + p[P_IP]
    A12 = k1 * cd1
    C11 = a_theta
    C22 = a_phi
    C12 = k * cd2
    return A11, A12, A22, C11, C12, C22, k1 * sd1, k * sd2


@njit
def _blocks(q, p):
    return _blocks_trig(sincos4(q[0], q[1], q[2], q[3]), p)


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
    xe, ye = platform_trig(sincos4(q[0], q[1], q[2], q[3]), p)
    return np.array([xe, ye])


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
def _joint_friction(w, fv, fc, eps):
    """Friction torque (N m) of one joint at relative velocity w (rad/s): -fv w - fc tanh(w/eps)."""
    t = -fv * w
    if fc != 0.0:
        t -= fc * math.tanh(w / eps)
    return t


@njit
def _friction_scalar(qd0, qd1, qd2, qd3, p):
    """Generalised friction forces Q_f = JOINT_MAP^T t(w) as four scalars (N m)."""
    eps = p[P_FEPS]
    t0 = _joint_friction(qd0, p[P_FV], p[P_FC], eps)
    t1 = _joint_friction(qd1 - qd0, p[P_FV + 1], p[P_FC + 1], eps)
    t2 = _joint_friction(qd2, p[P_FV + 2], p[P_FC + 2], eps)
    t3 = _joint_friction(qd3 - qd2, p[P_FV + 3], p[P_FC + 3], eps)
    return t0 - t1, t1, t2 - t3, t3


@njit
def friction_forces(qd, p):
    """Generalised friction forces Q_f (4,) in q's coordinates (N m): JOINT_MAP^T t(w)."""
    f0, f1, f2, f3 = _friction_scalar(qd[0], qd[1], qd[2], qd[3], p)
    return np.array([f0, f1, f2, f3])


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
    The formulas are :func:`accel_trig`'s (the integrators call it directly).
    """
    a = accel_trig(qd[0], qd[1], qd[2], qd[3], sincos4(q[0], q[1], q[2], q[3]), tau1, tau2, p, alpha, beta)
    for i in range(6):
        out[i] = a[i]


@njit
def accel_trig(qd0, qd1, qd2, qd3, tr, tau1, tau2, p, alpha, beta):
    """:func:`accel` on scalars: joint rates qd0..qd3 and ``tr`` = sincos4(q); returns
    (qdd0, qdd1, qdd2, qdd3, lambda1, lambda2). Scalar code, no array in or out: the
    integrators' right-hand side."""
    s0, c0, s1, c1, s2, c2, s3, c3 = tr
    A11, A12, A22, C11, C12, C22, h1, h2 = _blocks_trig(tr, p)
    # generalised forces f = tau - H + Q_f (tau on theta1, theta2; Q_f the joint friction)
    q0f, q1f, q2f, q3f = _friction_scalar(qd0, qd1, qd2, qd3, p)
    f0 = tau1 - h1 * qd1 * qd1 + q0f
    f1 = h1 * qd0 * qd0 + q1f
    f2 = tau2 - h2 * qd3 * qd3 + q2f
    f3 = h2 * qd2 * qd2 + q3f
    # inverses of the two 2x2 blocks
    da = A11 * A22 - A12 * A12
    dc = C11 * C22 - C12 * C12
    ia11, ia12, ia22 = A22 / da, -A12 / da, A11 / da
    ic11, ic12, ic22 = C22 / dc, -C12 / dc, C11 / dc
    L1, L2 = p[P_L1], p[P_L2]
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
    w0, w1, w2, w3 = qd0 * qd0, qd1 * qd1, qd2 * qd2, qd3 * qd3
    g0 = -(L1 * c0 * w0 + L2 * c1 * w1 - L1 * c2 * w2 - L2 * c3 * w3)
    g1 = -(L1 * s0 * w0 + L2 * s1 * w1 - L1 * s2 * w2 - L2 * s3 * w3)
    if alpha != 0.0 or beta != 0.0:
        v0 = b00 * qd0 + b01 * qd1 + b02 * qd2 + b03 * qd3
        v1 = b10 * qd0 + b11 * qd1 + b12 * qd2 + b13 * qd3
        C0 = p[P_B2X] + L1 * c2 + L2 * c3 - p[P_B1X] - L1 * c0 - L2 * c1
        C1 = p[P_B2Y] + L1 * s2 + L2 * s3 - p[P_B1Y] - L1 * s0 - L2 * s1
        g0 -= 2.0 * alpha * v0 + beta * beta * C0
        g1 -= 2.0 * alpha * v1 + beta * beta * C1
    r0 = b00 * u0 + b01 * u1 + b02 * u2 + b03 * u3 - g0
    r1 = b10 * u0 + b11 * u1 + b12 * u2 + b13 * u3 - g1
    dw = w00 * w11 - w01 * w01
    lam0 = (w11 * r0 - w01 * r1) / dw
    lam1 = (w00 * r1 - w01 * r0) / dw
    return (u0 - x00 * lam0 - x01 * lam1, u1 - x10 * lam0 - x11 * lam1,
            u2 - x20 * lam0 - x21 * lam1, u3 - x30 * lam0 - x31 * lam1, lam0, lam1)


@njit
def _b_rows(tr, L1, L2):
    """Entries of B(q) (2 x 4) as scalars, row 0 then row 1, and the two chains' tip offsets."""
    s0, c0, s1, c1, s2, c2, s3, c3 = tr
    return (L1 * s0, L2 * s1, -L1 * s2, -L2 * s3, -L1 * c0, -L2 * c1, L1 * c2, L2 * c3,
            L1 * c0 + L2 * c1, L1 * s0 + L2 * s1, L1 * c2 + L2 * c3, L1 * s2 + L2 * s3)


@njit
def _min_norm_delta(b, r0, r1):
    """B^T (B B^T)^-1 r (4 values), with B given by its 8 entries b: the minimum-norm correction."""
    g00 = b[0] * b[0] + b[1] * b[1] + b[2] * b[2] + b[3] * b[3]
    g01 = b[0] * b[4] + b[1] * b[5] + b[2] * b[6] + b[3] * b[7]
    g11 = b[4] * b[4] + b[5] * b[5] + b[6] * b[6] + b[7] * b[7]
    det = g00 * g11 - g01 * g01
    y0 = (g11 * r0 - g01 * r1) / det
    y1 = (g00 * r1 - g01 * r0) / det
    return (b[0] * y0 + b[4] * y1, b[1] * y0 + b[5] * y1, b[2] * y0 + b[6] * y1, b[3] * y0 + b[7] * y1)


@njit
def project(x, p, iterations):
    """Project x = [q, qd] onto C(q) = 0 (Gauss-Newton, minimum-norm) and B(q) qd = 0.

    Returns the largest |C| seen before the position correction (the drift of the step).
    """
    return project_trig(x, p, iterations)[0]


@njit
def project_trig(x, p, iterations):
    """:func:`project`, returning (drift, sincos4 of the projected q) for the next evaluation."""
    drift, xn, tr = project_scalar(x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], p, iterations)
    for i in range(8):
        x[i] = xn[i]
    return drift, tr


@njit
def project_scalar(q0, q1, q2, q3, w0, w1, w2, w3, p, iterations):
    """:func:`project` on scalars (q, qd); returns (drift, the projected 8 values, their sincos4).

    Scalar code, no array: it runs after every integrator step."""
    L1, L2 = p[P_L1], p[P_L2]
    dx, dy = p[P_B2X] - p[P_B1X], p[P_B2Y] - p[P_B1Y]
    drift = 0.0
    tr = sincos4(q0, q1, q2, q3)
    b = _b_rows(tr, L1, L2)
    for it in range(iterations):
        C0 = dx + b[10] - b[8]
        C1 = dy + b[11] - b[9]
        n = max(abs(C0), abs(C1))
        if it == 0:
            drift = n
        if n < 1e-15:
            break
        d0, d1, d2, d3 = _min_norm_delta(b, C0, C1)
        q0 -= d0
        q1 -= d1
        q2 -= d2
        q3 -= d3
        tr = sincos4(q0, q1, q2, q3)
        b = _b_rows(tr, L1, L2)
    v0 = b[0] * w0 + b[1] * w1 + b[2] * w2 + b[3] * w3
    v1 = b[4] * w0 + b[5] * w1 + b[6] * w2 + b[7] * w3
    d0, d1, d2, d3 = _min_norm_delta(b, v0, v1)
    return drift, (q0, q1, q2, q3, w0 - d0, w1 - d1, w2 - d2, w3 - d3), tr


@njit
def constraint_norm_trig(tr, p):
    """|C(q)|_inf from sincos4(q), in m."""
    s0, c0, s1, c1, s2, c2, s3, c3 = tr
    L1, L2 = p[P_L1], p[P_L2]
    cx = p[P_B2X] + L1 * c2 + L2 * c3 - p[P_B1X] - L1 * c0 - L2 * c1
    cy = p[P_B2Y] + L1 * s2 + L2 * s3 - p[P_B1Y] - L1 * s0 - L2 * s1
    return max(abs(cx), abs(cy))


@njit
def platform_trig(tr, p):
    """Position of E (chain 1's distal tip), (x, y) in m, from sincos4(q)."""
    s0, c0, s1, c1 = tr[0], tr[1], tr[2], tr[3]
    L1, L2 = p[P_L1], p[P_L2]
    return p[P_B1X] + L1 * c0 + L2 * c1, p[P_B1Y] + L1 * s0 + L2 * s1


@njit
def kinetic_trig(qd0, qd1, qd2, qd3, tr, p):
    """T = 1/2 qd^T M(q) qd (J) from the rates and sincos4(q)."""
    A11, A12, A22, C11, C12, C22, _, _ = _blocks_trig(tr, p)
    return 0.5 * (A11 * qd0 ** 2 + 2 * A12 * qd0 * qd1 + A22 * qd1 ** 2
                  + C11 * qd2 ** 2 + 2 * C12 * qd2 * qd3 + C22 * qd3 ** 2)


@njit
def kinetic_energy(q, qd, p):
    """T = 1/2 qd^T M(q) qd, in J."""
    return kinetic_trig(qd[0], qd[1], qd[2], qd[3], sincos4(q[0], q[1], q[2], q[3]), p)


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
