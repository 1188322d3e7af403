"""Constrained dynamics of any planar parallel manipulator (``robot.kind: planar``), compiled.

Coordinates q (n): one per joint of every chain, chain by chain, except the platform joints of
chains 2.. of a rigid platform: a revolute's coordinate is the *absolute* angle of the body it
turns (rad, from +x), a prismatic joint's its travel (m). Chain 1 carries the platform (its
platform joint's coordinate is the platform angle phi; for ``dof: 2`` the platform point mass
rides on chain 1's tip), and every other chain closes on it:

    M(q) qdd + h(q, qd) = T^T tau_joint - B(q)^T lambda,    B(q) qdd = -Bdot(q, qd) qd   (C(q) = 0)

with C_i(q) = tip_i(q) - (the platform joint i of chain 1's platform), i = 2..; for the
five-bar these are exactly the four absolute angles and C = H^2 - H^1 of pkm_plant.dynamics.
Every point of the mechanism is a sum of *terms* l e(theta_a + delta): a length l = c0 + c1
q_s (constant, or a P joint's travel) along a direction that turns with coordinate a (or is
fixed), so positions, Jacobians and the velocity-product terms Jdot qd follow from one table
(:class:`pkm_plant.planar_model.PlanarModel` builds it from the description):

    M = sum_b m_b J_b^T J_b + I_b g_b g_b^T,    h = sum_b m_b J_b^T (Jdot_b qd)

(J_b the Jacobian of body b's mass centre, g_b the unit row of the coordinate of its angle).
Joint values are affine in q, w = T q + w0 (relative angles, travels); actuator efforts and
joint friction act through T^T. The KKT system is solved by Cholesky factors of M and of
W = B M^-1 B^T (n and 2 (chains - 1) unknowns).

Model tuple (``mdl``, the arrays of PlanarModel, indices ``MDL_*``): terms (nt, 6) [a, cos delta,
sin delta, c0, c1, s], points (npt, 2) [first term, end], point bases (npt, 2), bodies (nb, 4)
[point, angle coordinate or -1, mass, inertia], constraints (nk,) [point], T (nj, n), w0 (nj,),
actuated joints (dof,), friction (nj, 2) [viscous, Coulomb], scalars [eps, pose point, phi
coordinate or -1, platform radius].

The integrators are the five-bar's (Bogacki-Shampine ``ode3``, RK4, Dormand-Prince ``ode5``,
fixed step, stepping to every stop), with the same projection onto C = 0, B qd = 0 after each
step; the actuators a continuous PD at every stage (``MODE_PD``), held efforts (``MODE_HOLD``)
or a PD sampled at the stops flagged in ``sample`` and held in between (``MODE_SAMPLED``).
"""

from __future__ import annotations

import math

import numpy as np
from pkm_msgs_py.jit import njit

__all__ = ["MDL_TERMS", "MDL_POINTS", "MDL_PBASE", "MDL_BODIES", "MDL_CONS", "MDL_T", "MDL_W0", "MDL_ACT",
           "MDL_FRIC", "MDL_SCAL", "MDL_PCOLS", "MDL_TCOL", "MDL_IND", "MDL_DEP", "SC_NT_CONS", "SC_NT_DYN",
           "Work", "make_work",
           "eval_terms", "point_jacobian", "point_position",
           "mass_matrix", "dynamics_terms", "constraint_rows", "accel", "accel_kkt", "project", "pose",
           "kinetic",
           "kinetic_terms",
           "MODE_HOLD", "MODE_PD", "MODE_SAMPLED", "N_AUX", "AUX_X", "AUX_Y", "AUX_PHI", "AUX_RESIDUAL",
           "AUX_KINETIC", "AUX_TAU", "CTL_MODE", "CTL_TR", "CTL_ACT", "CTL_STRIDE", "STATUS_OK",
           "STATUS_NONFINITE", "STATUS_CONSTRAINT", "CONSTRAINT_LIMIT_M"]

(MDL_TERMS, MDL_POINTS, MDL_PBASE, MDL_BODIES, MDL_CONS, MDL_T, MDL_W0, MDL_ACT, MDL_FRIC,
 MDL_SCAL, MDL_PCOLS, MDL_TCOL, MDL_IND, MDL_DEP) = range(14)
# scalars (MDL_SCAL): friction eps, pose point, phi coordinate, platform radius, the number of terms
# the constraints use (the table's first) and the dynamics use (constraints' and bodies'), 1 if
# some joint has friction
SC_EPS, SC_POSE, SC_PHI, SC_RADIUS, SC_NT_CONS, SC_NT_DYN, SC_FRICTION = range(7)
MODE_HOLD, MODE_PD, MODE_SAMPLED = 0.0, 1.0, 2.0
# control vector: [mode, t_ref, then per actuator i at CTL_ACT + CTL_STRIDE i: kp, kd, effort
# limit, reference at t_ref, reference slope, feed-forward (MODE_HOLD: the held effort)]
CTL_MODE, CTL_TR, CTL_ACT, CTL_STRIDE = 0, 1, 2, 6
# recorded aux columns: platform pose, |C|_inf (m), kinetic energy (J), actuator efforts
AUX_X, AUX_Y, AUX_PHI, AUX_RESIDUAL, AUX_KINETIC, AUX_TAU = range(6)
N_AUX = AUX_TAU + 3
STATUS_OK, STATUS_NONFINITE, STATUS_CONSTRAINT = 0, 1, 2
CONSTRAINT_LIMIT_M = 1e-3


@njit
def make_work(n, nt, nk):
    """Work arrays of one evaluation (a tuple; ``Work`` names the fields)."""
    m = 2 * nk
    d = n - m
    return (np.empty(n), np.empty(n), np.empty((nt, 2)), np.empty(nt), np.empty((n, n)), np.empty(n),
            np.empty((2, n)), np.empty((m, n)), np.empty(m), np.empty(m), np.empty((n, m)), np.empty((m, m)),
            np.empty(n), np.empty(m), np.empty(n), np.zeros(n, dtype=np.int64), np.empty((nt, 4)),
            np.empty((nt, 2)), np.zeros((n, d)), np.empty((n, d)), np.empty((d, d)), np.empty(n), np.empty(d))


class Work:
    """Field indices of :func:`make_work`'s tuple: cos q, sin q, term directions, term lengths,
    M, h, a point Jacobian, B, gamma, C, X = M^-1 B^T, W, f / u, lambda, scratch, column list,
    the terms' Jacobian entries [d/dq_a x, y, d/dq_s x, y] and their Jdot qd; the null-space
    solve's G (n, dof) (the rows of the closing chains' coordinates), M G (unused), Mr = G^T M G,
    the particular acceleration p and the reduced right-hand side."""

    COS, SIN, TE, TL, M, H, J, B, GAM, C, X, W, F, LAM, TMP, COLS, TJ, TB, G, MG, MR, P, RHS = range(23)


@njit(_nrt=False)
def _eval_terms(terms, q, qd, cq, sq, te, tl, tj, tb, nt=-1, trig=False):
    """The first nt terms (all: -1) at (q, qd): direction te, length tl, Jacobian entries tj
    (along its angle coordinate a: l e_perp; along its travel s: c1 e) and velocity product tb
    (Jdot qd). ``trig``: cq, sq already hold cos q, sin q."""
    if not trig:
        for i in range(q.shape[0]):
            cq[i] = math.cos(q[i])
            sq[i] = math.sin(q[i])
    for t in range(terms.shape[0] if nt < 0 else nt):
        a = int(terms[t, 0])
        cd, sd = terms[t, 1], terms[t, 2]
        if a >= 0:
            c, s = cq[a], sq[a]
            ex = c * cd - s * sd
            ey = s * cd + c * sd
        else:
            ex, ey = cd, sd
        c1 = terms[t, 4]
        si = int(terms[t, 5])
        ln = terms[t, 3] + c1 * q[si] if c1 != 0.0 else terms[t, 3]
        te[t, 0], te[t, 1] = ex, ey
        tl[t] = ln
        tj[t, 0], tj[t, 1] = -ln * ey, ln * ex
        tj[t, 2], tj[t, 3] = c1 * ex, c1 * ey
        bx, by = 0.0, 0.0
        if a >= 0:
            w = qd[a]
            bx = -ln * w * w * ex
            by = -ln * w * w * ey
            if c1 != 0.0:
                ld = c1 * qd[si]
                bx += -2.0 * ld * w * ey
                by += 2.0 * ld * w * ex
        tb[t, 0], tb[t, 1] = bx, by


@njit
def eval_terms(mdl, q, wk):
    """:func:`_eval_terms` at (q, 0) into wk (positions and Jacobians)."""
    _eval_terms(mdl[MDL_TERMS], q, np.zeros(q.shape[0]), wk[0], wk[1], wk[2], wk[3], wk[16], wk[17])


@njit(_nrt=False)
def point_position(mdl, k, wk):
    """(x, y) of point k from the evaluated terms."""
    te, tl = wk[2], wk[3]
    pts = mdl[MDL_POINTS]
    x, y = mdl[MDL_PBASE][k, 0], mdl[MDL_PBASE][k, 1]
    for t in range(pts[k, 0], pts[k, 1]):
        x += tl[t] * te[t, 0]
        y += tl[t] * te[t, 1]
    return x, y


@njit(_nrt=False)
def point_jacobian(mdl, k, wk, J, row):
    """Rows row, row+1 of J (zeroed by the caller) += d point_k / dq, from the evaluated terms."""
    terms, pts, tj = mdl[MDL_TERMS], mdl[MDL_POINTS], wk[16]
    for t in range(pts[k, 0], pts[k, 1]):
        a = int(terms[t, 0])
        if a >= 0:
            J[row, a] += tj[t, 0]
            J[row + 1, a] += tj[t, 1]
        if terms[t, 4] != 0.0:
            s = int(terms[t, 5])
            J[row, s] += tj[t, 2]
            J[row + 1, s] += tj[t, 3]


@njit(_nrt=False)
def _cholesky(A, n):
    """In-place lower Cholesky factor of A[:n, :n]; False if not positive definite."""
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        A[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    return True


@njit(_nrt=False)
def _chol_solve(L, n, x):
    """x <- A^-1 x with L the Cholesky factor of A."""
    for i in range(n):
        s = x[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@njit(_nrt=False)
def _point_sum(mdl, k, tl, te, tj, tb, Jc):
    """Point k from the evaluated terms: (x, y, bias_x, bias_y, number of columns), its Jacobian
    in Jc[:, :nc] over the columns mdl[MDL_PCOLS][k, :nc]."""
    pts, tcol = mdl[MDL_POINTS], mdl[MDL_TCOL]
    x, y = mdl[MDL_PBASE][k, 0], mdl[MDL_PBASE][k, 1]
    bx, by = 0.0, 0.0
    pc = mdl[MDL_PCOLS]
    nc = 0
    while nc < pc.shape[1] and pc[k, nc] >= 0:
        Jc[0, nc] = 0.0
        Jc[1, nc] = 0.0
        nc += 1
    for t in range(pts[k, 0], pts[k, 1]):
        x += tl[t] * te[t, 0]
        y += tl[t] * te[t, 1]
        bx += tb[t, 0]
        by += tb[t, 1]
        ca = tcol[t, 0]
        if ca >= 0:
            Jc[0, ca] += tj[t, 0]
            Jc[1, ca] += tj[t, 1]
        cs = tcol[t, 1]
        if cs >= 0:
            Jc[0, cs] += tj[t, 2]
            Jc[1, cs] += tj[t, 3]
    return x, y, bx, by, nc


@njit(_nrt=False)
def _constraint_terms(mdl, wk):
    """B (wk.B), gamma = -Bdot qd (wk.GAM) and C (wk.C) from the evaluated terms; returns |C|_inf."""
    cons, pc = mdl[MDL_CONS], mdl[MDL_PCOLS]
    tl, te, tj, tb, J, B, gam, C = wk[3], wk[2], wk[16], wk[17], wk[6], wk[7], wk[8], wk[9]
    n = B.shape[1]
    cmax = 0.0
    for k in range(cons.shape[0]):
        r = 2 * k
        for i in range(n):
            B[r, i] = 0.0
            B[r + 1, i] = 0.0
        x, y, bx, by, nc = _point_sum(mdl, cons[k], tl, te, tj, tb, J)
        for i in range(nc):
            col = pc[cons[k], i]
            B[r, col] = J[0, i]
            B[r + 1, col] = J[1, i]
        gam[r] = -bx
        gam[r + 1] = -by
        C[r] = x
        C[r + 1] = y
        cmax = max(cmax, abs(x), abs(y))
    return cmax


@njit(_nrt=False)
def dynamics_terms(mdl, q, qd, wk, trig=False):
    """M (wk.M), h (wk.H), B (wk.B), gamma = -Bdot qd (wk.GAM) and C (wk.C) at (q, qd).

    Only the terms of the constraint and body points are evaluated (the table's first
    SC_NT_DYN); each body's Jacobian is accumulated over its own columns (MDL_PCOLS).
    ``trig``: wk.COS, wk.SIN already hold cos q, sin q (the projection's, at the same q)."""
    terms, bodies, pc = mdl[MDL_TERMS], mdl[MDL_BODIES], mdl[MDL_PCOLS]
    cq, sq, te, tl, M, h, J = wk[0], wk[1], wk[2], wk[3], wk[4], wk[5], wk[6]
    tj, tb = wk[16], wk[17]
    _eval_terms(terms, q, qd, cq, sq, te, tl, tj, tb, int(mdl[MDL_SCAL][SC_NT_DYN]), trig)
    n = q.shape[0]
    for i in range(n):
        h[i] = 0.0
        for j in range(n):
            M[i, j] = 0.0
    for b in range(bodies.shape[0]):
        m = bodies[b, 2]
        a = int(bodies[b, 1])
        if a >= 0:
            M[a, a] += bodies[b, 3]
        if m == 0.0:
            continue
        k = int(bodies[b, 0])
        _, _, bx, by, nc = _point_sum(mdl, k, tl, te, tj, tb, J)
        for ii in range(nc):
            i = pc[k, ii]
            jx, jy = m * J[0, ii], m * J[1, ii]
            h[i] += jx * bx + jy * by
            for jj in range(nc):
                M[i, pc[k, jj]] += jx * J[0, jj] + jy * J[1, jj]
    _constraint_terms(mdl, wk)


@njit(_nrt=False)
def _joint_effort(w, fv, fc, eps):
    t = -fv * w
    if fc != 0.0:
        t -= fc * math.tanh(w / eps)
    return t


@njit(_nrt=False)
def _generalised_forces(T, fr, act, eps, friction, qd, tau, f):
    """f += T^T (actuator efforts tau at the actuated joints + joint friction at T qd, if
    ``friction``: some joint has a coefficient)."""
    nj, n = T.shape[0], T.shape[1]
    for a in range(act.shape[0]):
        j = act[a]
        e = tau[a]
        if e != 0.0:
            for i in range(n):
                if T[j, i] != 0.0:
                    f[i] += T[j, i] * e
    if not friction:
        return
    for j in range(nj):
        if fr[j, 0] != 0.0 or fr[j, 1] != 0.0:
            w = 0.0
            for i in range(n):
                w += T[j, i] * qd[i]
            e = _joint_effort(w, fr[j, 0], fr[j, 1], eps)
            for i in range(n):
                if T[j, i] != 0.0:
                    f[i] += T[j, i] * e


@njit(_nrt=False)
def _forces(mdl, qd, tau, wk):
    """wk.F = -h + T^T (actuator efforts + joint friction)."""
    h, f = wk[5], wk[12]
    for i in range(qd.shape[0]):
        f[i] = -h[i]
    sc = mdl[MDL_SCAL]
    _generalised_forces(mdl[MDL_T], mdl[MDL_FRIC], mdl[MDL_ACT], sc[SC_EPS], sc[SC_FRICTION] != 0.0, qd, tau,
                        f)


@njit(_nrt=False)
def _accel_kkt(qd, alpha, beta, wk, qdd):
    """The saddle-point solve from wk's M, B, gamma, C, F (M overwritten by its factor):
    u = M^-1 f, X = M^-1 B^T, lambda = W^-1 (B u - g), qdd = u - X lambda; False if M or W does
    not factor."""
    n = qd.shape[0]
    M, B, gam, C, X, W, f, lam = wk[4], wk[7], wk[8], wk[9], wk[10], wk[11], wk[12], wk[13]
    tmp = wk[14]
    m = B.shape[0]
    if not _cholesky(M, n):
        return False
    _chol_solve(M, n, f)
    for r in range(m):
        for i in range(n):
            tmp[i] = B[r, i]
        _chol_solve(M, n, tmp)
        for i in range(n):
            X[i, r] = tmp[i]
    for r in range(m):
        for c in range(r + 1):
            s = 0.0
            for i in range(n):
                s += B[r, i] * X[i, c]
            W[r, c] = s
            W[c, r] = s
        g = gam[r]
        if alpha != 0.0 or beta != 0.0:
            v = 0.0
            for i in range(n):
                v += B[r, i] * qd[i]
            g -= 2.0 * alpha * v + beta * beta * C[r]
        s = 0.0
        for i in range(n):
            s += B[r, i] * f[i]
        lam[r] = s - g
    if m > 0:
        if not _cholesky(W, m):
            return False
        _chol_solve(W, m, lam)
    for i in range(n):
        s = f[i]
        for r in range(m):
            s -= X[i, r] * lam[r]
        qdd[i] = s
    return True


#: |det| of a closing chain's 2 x 2 block of B below this times its largest entry squared: the
#: null-space solve gives way to the saddle-point one (the chain is near its own singularity).
DEP_DET_MIN = 1e-6


@njit(_nrt=False)
def _accel_nullspace(mdl, qd, alpha, beta, wk, qdd):
    """The constrained accelerations by the null space of B, from wk's M, B, gamma, C, F.

    Chain 1's coordinates (and phi) are independent (``MDL_IND``, d of them), each closing chain
    k's two (``MDL_DEP``) follow from its constraint pair alone: D_k qdd_k + E_k qdd_ind = g_k
    with D_k = B_k,dep (2 x 2) and E_k = B_k,ind. So qdd_k = G_k y + p_k, G_k = -D_k^-1 E_k,
    p_k = D_k^-1 g_k, y = qdd_ind, and since M is block-diagonal over these groups (a body moves
    with one chain's coordinates; chain 1 carries the platform)

        (M_ind + sum_k G_k^T M_kk G_k) y = f_ind + sum_k G_k^T (f_k - M_kk p_k),

    solved by Cholesky (d x d); lambda_k from D_k^T lambda_k = f_k - M_kk qdd_k. Returns False
    (qdd not written) where a D_k is nearly singular or the reduced matrix does not factor."""
    n = qd.shape[0]
    M, B, gam, C, f, lam = wk[4], wk[7], wk[8], wk[9], wk[12], wk[13]
    G, Mr, p, rhs = wk[18], wk[20], wk[21], wk[22]
    ind, dep = mdl[MDL_IND], mdl[MDL_DEP]
    nd = ind.shape[0]
    for a in range(nd):
        ia = ind[a]
        rhs[a] = f[ia]
        for b in range(nd):
            Mr[a, b] = M[ia, ind[b]]
    for k in range(dep.shape[0]):
        r = 2 * k
        i0, i1 = dep[k, 0], dep[k, 1]
        a, b, c, d = B[r, i0], B[r, i1], B[r + 1, i0], B[r + 1, i1]
        det = a * d - b * c
        big = max(abs(a), abs(b), abs(c), abs(d))
        if not abs(det) > DEP_DET_MIN * big * big:
            return False
        g0, g1 = gam[r], gam[r + 1]
        if alpha != 0.0 or beta != 0.0:
            v0, v1 = 0.0, 0.0
            for i in range(n):
                v0 += B[r, i] * qd[i]
                v1 += B[r + 1, i] * qd[i]
            g0 -= 2.0 * alpha * v0 + beta * beta * C[r]
            g1 -= 2.0 * alpha * v1 + beta * beta * C[r + 1]
        inv = 1.0 / det
        p0 = (d * g0 - b * g1) * inv
        p1 = (a * g1 - c * g0) * inv
        p[i0] = p0
        p[i1] = p1
        m00, m01, m11 = M[i0, i0], M[i0, i1], M[i1, i1]
        e0 = f[i0] - m00 * p0 - m01 * p1      # f_k - M_kk p_k
        e1 = f[i1] - m01 * p0 - m11 * p1
        for j in range(nd):
            col = ind[j]
            u0, u1 = B[r, col], B[r + 1, col]
            gj0 = -(d * u0 - b * u1) * inv
            gj1 = -(a * u1 - c * u0) * inv
            G[i0, j] = gj0
            G[i1, j] = gj1
            rhs[j] += gj0 * e0 + gj1 * e1
        for j in range(nd):                    # Mr += G_k^T M_kk G_k
            mg0 = m00 * G[i0, j] + m01 * G[i1, j]
            mg1 = m01 * G[i0, j] + m11 * G[i1, j]
            for jj in range(j + 1):
                v = G[i0, jj] * mg0 + G[i1, jj] * mg1
                Mr[j, jj] += v
                if jj != j:
                    Mr[jj, j] += v
    if not _cholesky(Mr, nd):
        return False
    _chol_solve(Mr, nd, rhs)
    for a in range(nd):
        qdd[ind[a]] = rhs[a]
    for k in range(dep.shape[0]):
        r = 2 * k
        i0, i1 = dep[k, 0], dep[k, 1]
        s0, s1 = p[i0], p[i1]
        for j in range(nd):
            s0 += G[i0, j] * rhs[j]
            s1 += G[i1, j] * rhs[j]
        qdd[i0] = s0
        qdd[i1] = s1
        e0 = f[i0] - M[i0, i0] * s0 - M[i0, i1] * s1
        e1 = f[i1] - M[i0, i1] * s0 - M[i1, i1] * s1
        a, b, c, d = B[r, i0], B[r, i1], B[r + 1, i0], B[r + 1, i1]
        det = a * d - b * c                   # [a c; b d] [l0; l1] = [e0; e1]
        lam[r] = (d * e0 - c * e1) / det
        lam[r + 1] = (a * e1 - b * e0) / det
    return True


@njit(_nrt=False)
def accel(mdl, q, qd, tau, alpha, beta, wk, qdd, trig=False):
    """Constrained accelerations into qdd (n,) (lambda into wk.LAM); True if the system solves.

    M qdd + h = f - B^T lambda, B qdd = gamma - 2 alpha B qd - beta^2 C (Baumgarte; 0, 0 the
    exact index-1 form). By the null space of B (:func:`_accel_nullspace`), or where a closing
    chain is near its own singularity by the saddle-point system (:func:`_accel_kkt`): the
    same accelerations to round-off. ``trig``: as for :func:`dynamics_terms`.
    """
    dynamics_terms(mdl, q, qd, wk, trig)
    _forces(mdl, qd, tau, wk)
    if _accel_nullspace(mdl, qd, alpha, beta, wk, qdd):
        return True
    return _accel_kkt(qd, alpha, beta, wk, qdd)


@njit(_nrt=False)
def accel_kkt(mdl, q, qd, tau, alpha, beta, wk, qdd):
    """:func:`accel` by the saddle-point system always (the check of the null-space solve)."""
    dynamics_terms(mdl, q, qd, wk)
    _forces(mdl, qd, tau, wk)
    return _accel_kkt(qd, alpha, beta, wk, qdd)


@njit(_nrt=False)
def constraint_rows(mdl, q, wk, bodies=False):
    """B (wk.B) and C (wk.C) at q; returns |C|_inf. Only the constraint points' terms are
    evaluated, or with ``bodies`` the bodies' too (at qd = 0: positions and Jacobians, for
    :func:`kinetic_terms` and :func:`pose`)."""
    zero = wk[14]
    n = q.shape[0]
    for i in range(n):
        zero[i] = 0.0
    sc = mdl[MDL_SCAL]
    _eval_terms(mdl[MDL_TERMS], q, zero, wk[0], wk[1], wk[2], wk[3], wk[16], wk[17],
                int(sc[SC_NT_DYN] if bodies else sc[SC_NT_CONS]))
    return _constraint_terms(mdl, wk)


@njit(_nrt=False)
def _min_norm_correction(B, W, r, out, n):
    """out (n) = B^T (B B^T)^-1 r (r overwritten)."""
    m = B.shape[0]
    for a in range(m):
        for b in range(a + 1):
            s = 0.0
            for i in range(n):
                s += B[a, i] * B[b, i]
            W[a, b] = s
            W[b, a] = s
    _cholesky(W, m)
    _chol_solve(W, m, r)
    for i in range(n):
        s = 0.0
        for a in range(m):
            s += B[a, i] * r[a]
        out[i] = s


@njit(_nrt=False)
def project(mdl, q, qd, iterations, wk):
    """Project (q, qd) in place onto C(q) = 0 (Gauss-Newton, minimum norm) and B(q) qd = 0, as the
    five-bar's pkm_plant.dynamics.project. Returns |C|_inf before the correction (the drift).
    On return wk holds the terms at the projected q (cos, sin, positions, Jacobians; C, B)."""
    n = q.shape[0]
    m = mdl[MDL_CONS].shape[0] * 2
    if m == 0:
        return 0.0
    B, C, W, lam, tmp = wk[7], wk[9], wk[11], wk[13], wk[14]
    drift = constraint_rows(mdl, q, wk, True)
    cm = drift
    for it in range(iterations):
        if cm < 1e-15:
            break
        for r in range(m):
            lam[r] = C[r]
        _min_norm_correction(B, W, lam, tmp, n)
        for i in range(n):
            q[i] -= tmp[i]
        cm = constraint_rows(mdl, q, wk, True)
    for r in range(m):
        s = 0.0
        for i in range(n):
            s += B[r, i] * qd[i]
        lam[r] = s
    _min_norm_correction(B, W, lam, tmp, n)
    for i in range(n):
        qd[i] -= tmp[i]
    return drift


@njit
def mass_matrix(mdl, q):
    """M(q) (n, n) (a copy)."""
    n = q.shape[0]
    wk = make_work(n, mdl[MDL_TERMS].shape[0], mdl[MDL_CONS].shape[0])
    dynamics_terms(mdl, q, np.zeros(n), wk)
    return wk[4].copy()


@njit(_nrt=False)
def pose(mdl, q, wk):
    """Platform pose (x, y, phi) from the evaluated terms at q (phi: the platform's coordinate,
    continuous, never wrapped; 0 for a point platform)."""
    sc = mdl[MDL_SCAL]
    x, y = point_position(mdl, int(sc[1]), wk)
    a = int(sc[2])
    return x, y, (0.0 if a < 0 else q[a])


@njit(_nrt=False)
def kinetic_terms(mdl, qd, wk):
    """1/2 sum_b (m_b |J_b qd|^2 + I_b w_b^2) from the evaluated Jacobians (wk.TJ): the kinetic
    energy without M."""
    bodies, pc = mdl[MDL_BODIES], mdl[MDL_PCOLS]
    J = wk[6]
    s = 0.0
    for b in range(bodies.shape[0]):
        a = int(bodies[b, 1])
        if a >= 0:
            s += bodies[b, 3] * qd[a] * qd[a]
        m = bodies[b, 2]
        if m == 0.0:
            continue
        k = int(bodies[b, 0])
        _, _, _, _, nc = _point_sum(mdl, k, wk[3], wk[2], wk[16], wk[17], J)
        vx, vy = 0.0, 0.0
        for i in range(nc):
            v = qd[pc[k, i]]
            vx += J[0, i] * v
            vy += J[1, i] * v
        s += m * (vx * vx + vy * vy)
    return 0.5 * s


@njit(_nrt=False)
def kinetic(mdl, qd, wk):
    """1/2 qd^T M qd from wk.M (before factorisation)."""
    n = qd.shape[0]
    M = wk[4]
    s = 0.0
    for i in range(n):
        for j in range(n):
            s += qd[i] * M[i, j] * qd[j]
    return 0.5 * s
