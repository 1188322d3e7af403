"""Poles of the PD closed loop of any planar parallel manipulator, linearised about a pose.

At rest at q0 (reference = the actuated joint values, lambda0 = 0, so the velocity terms and
d(B^T lambda)/dq vanish) the closed loop in the coordinates of pkm_plant.planar_dynamics is

    M(q0) dq'' + D dq' + K dq + B(q0)^T dlambda = 0,    B(q0) dq = 0,

K = T_a^T Kp T_a, D = T_a^T Kd T_a + T^T diag(fv) T (PD on the actuated joint values w_a =
T_a q + w0_a, viscous friction on every joint; Coulomb friction is not linearised, as for the
five-bar: pkm_shaper.modal). Two ways to the poles, which must agree:

(a) :func:`poles_reduced`: q' = Z w_a' with [B; T_a] Z = [0; I] (the velocity null space of the
    constraints, parametrised by the actuated joint rates); Mr = Z^T M Z, Dr = Z^T D Z = Kd + ..,
    and the 2 dof eigenvalues of [[0, I], [-Mr^-1 Kp, -Mr^-1 Dr]] (compiled, by a real Hessenberg
    reduction and shifted QR, :func:`real_eigvals`, ~4x faster than LAPACK's complex solver on a
    6 x 6; :class:`PlanarPoleSolver` for one robot, :func:`modes_grid` over many poses);
(b) :func:`poles_descriptor`: the descriptor pencil E x' = A x in x = [dq, dq', dlambda]
    (2 n + m states), solved as a generalised eigenproblem; its 2 dof finite eigenvalues.

Modes: one per task coordinate (dof), sorted by natural frequency, f_hz = |s| / (2 pi),
zeta = -Re s / |s| (the independent reference's definitions), as pkm_shaper.modal.Mode with the
mode shape in the actuated joint values.
"""

from __future__ import annotations

import math

import numpy as np
from pkm_msgs_py.jit import njit
from pkm_msgs_py.planar import PlanarDescription
from pkm_plant import planar_dynamics as pdyn
from pkm_plant.planar_model import PlanarModel

from pkm_shaper.modal import ModalError, Mode

__all__ = ["real_eigvals", "PlanarPoleSolver", "poles_reduced", "poles_descriptor", "reduced_matrices",
           "planar_modes", "modes_at_pose", "modes_grid", "mode_labels"]


def mode_labels(dof: int) -> tuple[str, ...]:
    """``low``, ``high`` (dof 2) or ``low``, ``mid``, ``high`` (dof 3), by frequency."""
    return ("low", "high") if dof == 2 else ("low", "mid", "high")


@njit(_nrt=False)
def _sign(a, b):
    return abs(a) if b >= 0.0 else -abs(a)


@njit(_nrt=False)
def real_eigvals(a, n, wr, wi):
    """Eigenvalues of the real n x n matrix a[1:n+1, 1:n+1] (1-based, destroyed) into wr, wi
    [1:n+1]: reduction to Hessenberg form by elimination with pivoting, then the shifted QR
    iteration (Francis double shift). False if it did not converge in 30 iterations per value."""
    for m in range(2, n):                                   # elmhes
        x = 0.0
        i = m
        for j in range(m, n + 1):
            if abs(a[j, m - 1]) > abs(x):
                x = a[j, m - 1]
                i = j
        if i != m:
            for j in range(m - 1, n + 1):
                a[i, j], a[m, j] = a[m, j], a[i, j]
            for j in range(1, n + 1):
                a[j, i], a[j, m] = a[j, m], a[j, i]
        if x != 0.0:
            for i in range(m + 1, n + 1):
                y = a[i, m - 1]
                if y != 0.0:
                    y /= x
                    a[i, m - 1] = y
                    for j in range(m, n + 1):
                        a[i, j] -= y * a[m, j]
                    for j in range(1, n + 1):
                        a[j, m] += y * a[j, i]
    for i in range(3, n + 1):                               # below the subdiagonal: zero
        for j in range(1, i - 1):
            a[i, j] = 0.0
    anorm = 0.0
    for i in range(1, n + 1):
        for j in range(max(i - 1, 1), n + 1):
            anorm += abs(a[i, j])
    nn = n
    t = 0.0
    x = y = z = w = p = q = r = s = 0.0
    while nn >= 1:
        its = 0
        while True:
            lo = nn
            while lo >= 2:
                s = abs(a[lo - 1, lo - 1]) + abs(a[lo, lo])
                if s == 0.0:
                    s = anorm
                if abs(a[lo, lo - 1]) + s == s:
                    a[lo, lo - 1] = 0.0
                    break
                lo -= 1
            if lo < 1:
                lo = 1
            x = a[nn, nn]
            if lo == nn:
                wr[nn] = x + t
                wi[nn] = 0.0
                nn -= 1
                break
            y = a[nn - 1, nn - 1]
            w = a[nn, nn - 1] * a[nn - 1, nn]
            if lo == nn - 1:
                p = 0.5 * (y - x)
                q = p * p + w
                z = math.sqrt(abs(q))
                x += t
                if q >= 0.0:
                    z = p + _sign(z, p)
                    wr[nn - 1] = wr[nn] = x + z
                    if z != 0.0:
                        wr[nn] = x - w / z
                    wi[nn - 1] = wi[nn] = 0.0
                else:
                    wr[nn - 1] = wr[nn] = x + p
                    wi[nn - 1] = z
                    wi[nn] = -z
                nn -= 2
                break
            if its == 30:
                return False
            if its == 10 or its == 20:
                t += x
                for i in range(1, nn + 1):
                    a[i, i] -= x
                s = abs(a[nn, nn - 1]) + abs(a[nn - 1, nn - 2])
                x = y = 0.75 * s
                w = -0.4375 * s * s
            its += 1
            m = nn - 2
            while m >= lo:
                z = a[m, m]
                r = x - z
                s = y - z
                p = (r * s - w) / a[m + 1, m] + a[m, m + 1]
                q = a[m + 1, m + 1] - z - r - s
                r = a[m + 2, m + 1]
                s = abs(p) + abs(q) + abs(r)
                p /= s
                q /= s
                r /= s
                if m == lo:
                    break
                u = abs(a[m, m - 1]) * (abs(q) + abs(r))
                v = abs(p) * (abs(a[m - 1, m - 1]) + abs(z) + abs(a[m + 1, m + 1]))
                if u + v == v:
                    break
                m -= 1
            for i in range(m + 2, nn + 1):
                a[i, i - 2] = 0.0
                if i != m + 2:
                    a[i, i - 3] = 0.0
            for k in range(m, nn):
                if k != m:
                    p = a[k, k - 1]
                    q = a[k + 1, k - 1]
                    r = 0.0
                    if k != nn - 1:
                        r = a[k + 2, k - 1]
                    x = abs(p) + abs(q) + abs(r)
                    if x != 0.0:
                        p /= x
                        q /= x
                        r /= x
                s = _sign(math.sqrt(p * p + q * q + r * r), p)
                if s != 0.0:
                    if k == m:
                        if lo != m:
                            a[k, k - 1] = -a[k, k - 1]
                    else:
                        a[k, k - 1] = -s * x
                    p += s
                    x = p / s
                    y = q / s
                    z = r / s
                    q /= p
                    r /= p
                    for j in range(k, nn + 1):
                        p = a[k, j] + q * a[k + 1, j]
                        if k != nn - 1:
                            p += r * a[k + 2, j]
                            a[k + 2, j] -= p * z
                        a[k + 1, j] -= p * y
                        a[k, j] -= p * x
                    mmin = nn if nn < k + 3 else k + 3
                    for i in range(lo, mmin + 1):
                        p = x * a[i, k] + y * a[i, k + 1]
                        if k != nn - 1:
                            p += z * a[i, k + 2]
                            a[i, k + 2] -= p * r
                        a[i, k + 1] -= p * q
                        a[i, k] -= p
            if lo >= nn - 1:
                break
    return True


@njit
def _reduced_kernel(mdl, q, kp, kd, wk, S, R, Dq, Ac):
    """(ev (2 dof,) complex, Mr, Z, ok) at rest at q; Dq = T^T diag(fv) T (n, n) precomputed."""
    n = q.shape[0]
    nd = kp.shape[0]
    T, act = mdl[pdyn.MDL_T], mdl[pdyn.MDL_ACT]
    pdyn.dynamics_terms(mdl, q, np.zeros(n), wk)
    M, B = wk[4], wk[7]
    m = B.shape[0]
    for i in range(n):
        for r in range(m):
            S[r, i] = B[r, i]
        for a in range(nd):
            S[m + a, i] = T[act[a], i]
    for i in range(n):
        for a in range(nd):
            R[i, a] = 0.0
    for a in range(nd):
        R[m + a, a] = 1.0
    # Z = S^-1 R by Gaussian elimination with partial pivoting (S n x n, small)
    for col in range(n):
        piv = col
        big = abs(S[col, col])
        for r in range(col + 1, n):
            if abs(S[r, col]) > big:
                big, piv = abs(S[r, col]), r
        if not big > 1e-12:
            return np.zeros(2 * nd, dtype=np.complex128), np.zeros((nd, nd)), np.zeros((n, nd)), False
        if piv != col:
            for j in range(n):
                S[col, j], S[piv, j] = S[piv, j], S[col, j]
            for j in range(nd):
                R[col, j], R[piv, j] = R[piv, j], R[col, j]
        for r in range(col + 1, n):
            f = S[r, col] / S[col, col]
            if f != 0.0:
                for j in range(col, n):
                    S[r, j] -= f * S[col, j]
                for j in range(nd):
                    R[r, j] -= f * R[col, j]
    Z = np.empty((n, nd))
    for j in range(nd):
        for i in range(n - 1, -1, -1):
            v = R[i, j]
            for k in range(i + 1, n):
                v -= S[i, k] * Z[k, j]
            Z[i, j] = v / S[i, i]
    Mr = np.zeros((nd, nd))
    Dr = np.zeros((nd, nd))
    for a in range(nd):            # Mr = Z^T M Z, Dr = Z^T Dq Z + diag(kd), by loops (tiny: no BLAS calls)
        for b in range(a, nd):
            sm, sd = 0.0, 0.0
            for i in range(n):
                zi = Z[i, a]
                if zi == 0.0:
                    continue
                for j in range(n):
                    sm += zi * M[i, j] * Z[j, b]
                    sd += zi * Dq[i, j] * Z[j, b]
            Mr[a, b], Mr[b, a] = sm, sm
            Dr[a, b], Dr[b, a] = sd, sd
        Dr[a, a] += kd[a]
    Mi = np.linalg.inv(Mr)
    # the state matrix [[0, I], [-Mr^-1 Kp, -Mr^-1 Dr]] in the scaled state [dq, dq' / w0] (the
    # same eigenvalues, entries of one size: w0^2 the largest stiffness over mass), 1-based
    w2 = 0.0
    for a in range(nd):
        w2 = max(w2, abs(Mi[a, a] * kp[a]))
    w0 = math.sqrt(w2) if w2 > 0.0 else 1.0
    N = 2 * nd
    for i in range(N + 1):
        for j in range(N + 1):
            Ac[i, j] = 0.0
    for a in range(nd):
        Ac[1 + a, 1 + nd + a] = w0
        for b in range(nd):
            Ac[1 + nd + a, 1 + b] = -Mi[a, b] * kp[b] / w0
            s = 0.0
            for c in range(nd):
                s += Mi[a, c] * Dr[c, b]
            Ac[1 + nd + a, 1 + nd + b] = -s
    keep = Ac.copy()
    wr = np.zeros(N + 1)
    wi = np.zeros(N + 1)
    ev = np.empty(N, dtype=np.complex128)
    if real_eigvals(Ac, N, wr, wi):
        for i in range(N):
            ev[i] = complex(wr[1 + i], wi[1 + i])
        return ev, Mr, Z, True
    return np.linalg.eigvals(keep[1:, 1:].astype(np.complex128)), Mr, Z, True


@njit
def _poles_one(mdl, q, kp, kd, Dq):
    """_reduced_kernel with its work arrays made here (one call from Python: fewer arguments to
    unbox than the work tuple)."""
    n = q.shape[0]
    nd = kp.shape[0]
    wk = pdyn.make_work(n, mdl[pdyn.MDL_TERMS].shape[0], mdl[pdyn.MDL_CONS].shape[0])
    return _reduced_kernel(mdl, q, kp, kd, wk, np.empty((n, n)), np.empty((n, nd)), Dq,
                           np.empty((2 * nd + 1, 2 * nd + 1)))


@njit
def _grid_kernel(mdl, Q, kp, kd, Dq, out):
    """Reduced poles of every row of Q (N, n) (NaN rows skipped) into out (N, 2 dof) complex."""
    n = Q.shape[1]
    nd = kp.shape[0]
    wk = pdyn.make_work(n, mdl[pdyn.MDL_TERMS].shape[0], mdl[pdyn.MDL_CONS].shape[0])
    S = np.empty((n, n))
    R = np.empty((n, nd))
    Ac = np.empty((2 * nd + 1, 2 * nd + 1))
    for k in range(Q.shape[0]):
        if not math.isfinite(Q[k, 0]):
            for i in range(2 * nd):
                out[k, i] = np.nan
            continue
        ev, _, _, ok = _reduced_kernel(mdl, Q[k], kp, kd, wk, S, R, Dq, Ac)
        for i in range(2 * nd):
            out[k, i] = ev[i] if ok else np.nan


class PlanarPoleSolver:
    """Method (a) for one robot, prepared once: ``solver(q)`` -> the 2 dof poles (complex, 1/s)."""

    def __init__(self, model: PlanarModel | PlanarDescription):
        self.model = model if isinstance(model, PlanarModel) else PlanarModel(model)
        m = self.model
        d = m.desc
        self.kp = np.array(d.kp, float)
        self.kd = np.array(d.kd, float)
        self.Dq = m.T.T @ np.diag(np.array(d.friction_viscous, float)) @ m.T

    def reduced(self, q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(poles, Mr, Z) at q."""
        q = np.asarray(q, dtype=np.float64)
        ev, Mr, Z, ok = _poles_one(self.model.mdl, q, self.kp, self.kd, self.Dq)
        if not ok:
            raise ModalError(f"q = {np.round(q, 6).tolist()}: [B; T_a] is singular (a type-2 singularity), "
                             "no reduction to the actuated joints")
        return ev, Mr, Z

    def __call__(self, q) -> np.ndarray:
        return self.reduced(q)[0]


def reduced_matrices(model: PlanarModel, q) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(Mr, Dr, Kp, Z) of the reduced closed loop at q (actuated joint values)."""
    s = PlanarPoleSolver(model)
    _, Mr, Z = s.reduced(q)
    return Mr, Z.T @ s.Dq @ Z + np.diag(s.kd), np.diag(s.kp), Z


def poles_reduced(model: PlanarModel, q) -> np.ndarray:
    """The 2 dof closed-loop poles (complex, 1/s) by method (a)."""
    return PlanarPoleSolver(model)(q)


def poles_descriptor(model: PlanarModel, q) -> np.ndarray:
    """The 2 dof closed-loop poles (complex, 1/s) by method (b), the descriptor pencil.

    E = diag(I, M, 0), A = [[0, I, 0], [-K, -D, -B^T], [B, 0, 0]]; of its 2 n + m generalised
    eigenvalues the 2 dof smallest in chordal measure (the others are the constraint's infinite
    ones)."""
    q = np.asarray(q, float)
    M = model.mass_matrix(q)
    _, B = model.constraint(q)
    d = model.desc
    Ta = model.T[model.act]
    K = Ta.T @ np.diag(d.kp) @ Ta
    D = Ta.T @ np.diag(d.kd) @ Ta + model.T.T @ np.diag(np.array(d.friction_viscous, float)) @ model.T
    n, m = model.n, B.shape[0]
    Z = np.zeros
    A = np.block([[Z((n, n)), np.eye(n), Z((n, m))], [-K, -D, -B.T], [B, Z((m, n)), Z((m, m))]])
    E = np.block([[np.eye(n), Z((n, n)), Z((n, m))], [Z((n, n)), M, Z((n, m))], [Z((m, 2 * n + m))]])
    import scipy.linalg

    alpha, beta = scipy.linalg.eig(A, E, right=False, homogeneous_eigvals=True)
    finite = np.argsort(-np.abs(beta) / (np.abs(alpha) + np.abs(beta)), kind="stable")[:2 * model.dof]
    ev = alpha[finite] / beta[finite]
    return ev[np.argsort(np.abs(ev))]


def _to_modes(ev: np.ndarray, model: PlanarModel, q, Mr=None, Dr=None) -> list[Mode]:
    nd = model.dof
    upper = sorted([s for s in ev if s.imag > 1e-9], key=abs)
    if len(upper) != nd:
        raise ModalError(f"q = {np.round(np.asarray(q), 6).tolist()}: expected {nd} oscillatory modes, got "
                         f"poles {np.round(ev, 6).tolist()} (overdamped or singular configuration)")
    labels = mode_labels(nd)
    out = []
    for i, s in enumerate(upper):
        wn = abs(s)
        shape: tuple = tuple([0j] * nd)
        if Mr is not None:
            Q = Mr * s**2 + Dr * s + np.diag(model.desc.kp)
            _, _, vh = np.linalg.svd(Q)
            v = vh[-1].conj()
            k = int(np.argmax(np.abs(v)))
            v = v * abs(v[k]) / v[k]
            shape = tuple(complex(c) for c in v)
        out.append(Mode(labels[i], complex(s), float(wn), float(-s.real / wn), float(s.imag),
                        float(wn / (2 * math.pi)), shape))
    return out


def planar_modes(model: PlanarModel, q, method: str = "reduced", shapes: bool = True) -> list[Mode]:
    """The dof modes at configuration q, sorted by frequency; method ``reduced`` or ``descriptor``."""
    if method == "reduced":
        Mr, Dr, _, _ = reduced_matrices(model, q)
        ev = poles_reduced(model, q)
        return _to_modes(ev, model, q, Mr if shapes else None, Dr)
    if method == "descriptor":
        return _to_modes(poles_descriptor(model, q), model, q)
    raise ModalError(f"method = {method!r}: expected 'reduced' or 'descriptor'")


def modes_at_pose(model: PlanarModel, pose, near=None,
                  method: str = "reduced") -> tuple[np.ndarray, list[Mode]]:
    """(q, modes) with the platform at ``pose`` in the robot's working mode."""
    q = model.ik(pose, near=near)
    return q, planar_modes(model, q, method)


def modes_grid(model: PlanarModel, poses: np.ndarray) -> dict[str, np.ndarray]:
    """Modal map over an (..., dof) array of poses (e.g. a slice at a fixed platform angle).

    Returns ``f_<label>``, ``zeta_<label>`` (...,) per mode (NaN where unreachable, singular or
    not dof oscillatory modes) and ``q`` (..., n)."""
    p = np.asarray(poses, float)
    shape = p.shape[:-1]
    q, ok = model.ik_many(p.reshape(-1, model.dof))
    s = PlanarPoleSolver(model)
    ev = np.empty((q.shape[0], 2 * model.dof), dtype=np.complex128)
    _grid_kernel(model.mdl, np.ascontiguousarray(q), s.kp, s.kd, s.Dq, ev)
    ev = np.where(ev.imag > 1e-9, ev, np.nan + 0j)
    wn = np.abs(ev)
    order = np.argsort(np.where(np.isnan(wn), np.inf, wn), axis=1)
    wn = np.take_along_axis(wn, order, 1)[:, :model.dof]
    evs = np.take_along_axis(ev, order, 1)[:, :model.dof]
    good = np.isfinite(wn).all(axis=1) & ok
    out: dict[str, np.ndarray] = {}
    for i, lab in enumerate(mode_labels(model.dof)):
        out[f"f_{lab}"] = np.where(good, wn[:, i] / (2 * np.pi), np.nan).reshape(shape)
        out[f"zeta_{lab}"] = np.where(good, -evs[:, i].real / wn[:, i], np.nan).reshape(shape)
    out["q"] = q.reshape(shape + (model.n,))
    return out
