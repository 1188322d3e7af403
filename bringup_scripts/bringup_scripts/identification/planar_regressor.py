"""The regressor of any planar parallel manipulator (``robot.kind: planar``) and its base
parameters, numerically (docs/identification.md, "Planar robots").

The constrained dynamics of pkm_plant.planar_dynamics,

    M(q) qdd + h(q, qd) - T^T Q_f(T qd) = T_a^T tau - B(q)^T lambda,

are linear in every body's barycentric parameters (m, m c, J_o: the mass, the first moment
along the body's x axis, the inertia about the body frame's origin J_c + m c^2), in the
platform's (m, J about its mass centre) and in each joint's friction (viscous fv, Coulomb fc on
tanh(w / eps)). A body's mass centre is p = O + c e (O the body frame's origin, e its x axis
turning with the body's angle coordinate theta, w = theta', e_perp = R(90 deg) e), so its share
of the generalised forces is

    m J_O^T a_O + (m c) [J_O^T (e_perp w' - e w^2) + g (e_perp . a_O)] + J_o g w'

(a_O = J_O qdd + Jdot_O qd the origin's acceleration, g the unit row of theta): the three
columns of :meth:`PlanarRegressor.full`, evaluated for every sample at once (numpy). With N(q)
an orthonormal basis of the null space of B, N^T B^T lambda = 0 and

    N^T Y(q, qd, qdd) pi = N^T T_a^T tau        (:meth:`PlanarRegressor.reduced`),

``dof`` equations per sample. :func:`base_set` finds the identifiable combinations from Y stacked
at random consistent states (Gautier-Khalil: the rank, and each dependent column as a
combination of the independent ones).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from pkm_msgs_py.planar import PlanarDescription
from pkm_plant import planar_dynamics as pdyn
from pkm_plant.planar_model import PlanarModel

__all__ = ["PlanarParameter", "PlanarRegressor", "BaseSet", "base_set", "random_states"]


@dataclass(frozen=True)
class PlanarParameter:
    """One column of the regressor: ``name`` (``c1.body0.J_o``, ``platform.m``,
    ``friction_viscous.c1_0R`` ...), ``unit``, ``kind`` (m, mc, J_o, J, fv, fc), the body
    (index in :attr:`PlanarRegressor.bodies`) or joint it belongs to."""

    name: str
    unit: str
    kind: str
    index: int


@dataclass(frozen=True)
class _Body:
    name: str                 # c1.body0, platform
    chain: int                # -1: the platform
    joint: int                # body k of the chain (-1: the platform)
    origin: np.ndarray        # terms (k, 6) [a, cos d, sin d, c0, c1, s] of the frame's origin
    angle: int                # coordinate of its angle (-1: fixed)
    delta: float              # its x axis: e(q[angle] + delta) (delta alone if fixed)
    has_moment: bool          # False for the platform (frame at its mass centre)


def _fixed_term(a: int, delta: float, length: float, c1: float = 0.0, s: int = 0) -> tuple:
    return (float(a), math.cos(delta), math.sin(delta), float(length), float(c1), float(s))


def _bodies(model: PlanarModel) -> list[_Body]:
    """The bodies with their frame origins as term lists, in the coordinates of ``model``
    (the construction of pkm_plant.planar_model.PlanarModel, which keeps only the mass centres)."""
    d = model.desc
    out: list[_Body] = []
    chain0_tip: list[tuple] = []
    chain0_last_angle = (-1, 0.0)
    for ci, c in enumerate(d.chains):
        cur: list[tuple] = []
        ang: tuple[int, float] = (-1, c.base_angle)
        coords = iter(model.chain_coords[ci])
        for k, j in enumerate(c.joints):
            if d.dof == 3 and k == len(c.joints) - 1:
                if ci == 0:
                    ax, ay = c.attach
                    r, dl = math.hypot(ax, ay), math.atan2(-ay, -ax)
                    origin = cur + ([_fixed_term(model.phi_index, dl, r)] if r > 0 else [])
                    out.append(_Body("platform", -1, -1, np.array(origin, float).reshape(-1, 6),
                                     model.phi_index, 0.0, False))
                break
            idx = next(coords)
            if j == "R":
                ang = (idx, 0.0)
                origin = list(cur)
            else:
                origin = cur + [_fixed_term(ang[0], ang[1] if ang[0] < 0 else 0.0, 0.0, 1.0, idx)]
            out.append(_Body(f"{c.name}.body{k}", ci, k, np.array(origin, float).reshape(-1, 6), ang[0],
                             ang[1] if ang[0] < 0 else 0.0, True))
            cur = origin + [_fixed_term(ang[0], ang[1] if ang[0] < 0 else 0.0, c.lengths[k])]
        if ci == 0:
            chain0_tip, chain0_last_angle = cur, ang
    if d.dof == 2:       # the platform point rides on chain 1's tip, its inertia on chain 1's last body
        a, dl = chain0_last_angle
        out.append(_Body("platform", -1, -1, np.array(chain0_tip, float).reshape(-1, 6), a,
                         dl if a < 0 else 0.0, False))
    return out


def _kinematics(terms: np.ndarray, q, qd, qdd):
    """Per sample (N,) of the point sum of ``terms``: acceleration (N, 2), and per term the
    direction e (N, k, 2), length l (N, k) for J^T products (:func:`_jt`)."""
    N = q.shape[0]
    k = terms.shape[0]
    acc = np.zeros((N, 2))
    if k == 0:
        return acc, np.zeros((N, 0, 2)), np.zeros((N, 0))
    a = terms[:, 0].astype(np.int64)
    cd, sd, c0, c1 = terms[:, 1], terms[:, 2], terms[:, 3], terms[:, 4]
    s = terms[:, 5].astype(np.int64)
    rot = a >= 0
    th = np.where(rot, q[:, np.maximum(a, 0)], 0.0)
    c, sn = np.cos(th), np.sin(th)
    ex = np.where(rot, c * cd - sn * sd, cd)
    ey = np.where(rot, sn * cd + c * sd, sd)
    ln = c0 + c1 * q[:, s]
    w = np.where(rot, qd[:, np.maximum(a, 0)], 0.0)
    wd = np.where(rot, qdd[:, np.maximum(a, 0)], 0.0)
    ld, ldd = c1 * qd[:, s], c1 * qdd[:, s]
    # a = sum ldd e + 2 ld w e_perp + l wd e_perp - l w^2 e,  e_perp = (-ey, ex)
    ce = ldd - ln * w * w
    cp = 2.0 * ld * w + ln * wd
    acc[:, 0] = np.sum(ce * ex - cp * ey, axis=1)
    acc[:, 1] = np.sum(ce * ey + cp * ex, axis=1)
    return acc, np.stack([ex, ey], -1), ln


def _jt(terms: np.ndarray, e: np.ndarray, ln: np.ndarray, v: np.ndarray, n: int) -> np.ndarray:
    """J^T v (N, n) of the point of ``terms`` for a force v (N, 2) per sample."""
    out = np.zeros((v.shape[0], n))
    for t in range(terms.shape[0]):
        a, c1, s = int(terms[t, 0]), terms[t, 4], int(terms[t, 5])
        if a >= 0:        # d/dq_a: l e_perp
            out[:, a] += ln[:, t] * (-e[:, t, 1] * v[:, 0] + e[:, t, 0] * v[:, 1])
        if c1 != 0.0:     # d/dq_s: c1 e
            out[:, s] += c1 * (e[:, t, 0] * v[:, 0] + e[:, t, 1] * v[:, 1])
    return out


def _point_jacobian(terms: np.ndarray, q, n: int) -> np.ndarray:
    """J (N, 2, n) of the point of ``terms``."""
    N = q.shape[0]
    J = np.zeros((N, 2, n))
    a = terms[:, 0].astype(np.int64)
    cd, sd, c0, c1 = terms[:, 1], terms[:, 2], terms[:, 3], terms[:, 4]
    s = terms[:, 5].astype(np.int64)
    rot = a >= 0
    th = np.where(rot, q[:, np.maximum(a, 0)], 0.0)
    c, sn = np.cos(th), np.sin(th)
    ex = np.where(rot, c * cd - sn * sd, cd)
    ey = np.where(rot, sn * cd + c * sd, sd)
    ln = c0 + c1 * q[:, s]
    for t in range(terms.shape[0]):
        if a[t] >= 0:
            J[:, 0, a[t]] -= ln[:, t] * ey[:, t]
            J[:, 1, a[t]] += ln[:, t] * ex[:, t]
        if c1[t] != 0.0:
            J[:, 0, s[t]] += c1[t] * ex[:, t]
            J[:, 1, s[t]] += c1[t] * ey[:, t]
    return J


class PlanarRegressor:
    """The regressor of one description's dynamics, linear in :attr:`parameters`."""

    def __init__(self, desc: PlanarDescription | PlanarModel):
        self.model = desc if isinstance(desc, PlanarModel) else PlanarModel(desc)
        self.desc = self.model.desc
        self.n = self.model.n
        self.bodies = _bodies(self.model)
        params: list[PlanarParameter] = []
        for b, body in enumerate(self.bodies):
            if body.has_moment:
                params += [PlanarParameter(f"{body.name}.m", "kg", "m", b),
                           PlanarParameter(f"{body.name}.mc", "kg m", "mc", b),
                           PlanarParameter(f"{body.name}.J_o", "kg m^2", "J_o", b)]
            else:
                params += [PlanarParameter("platform.m", "kg", "m", b),
                           PlanarParameter("platform.J", "kg m^2", "J", b)]
        kinds = "".join(c.kinds for c in self.desc.chains)
        for j, name in enumerate(self.desc.joint_names):
            unit = "N s/m" if kinds[j] == "P" else "N m s/rad"
            params.append(PlanarParameter(f"friction_viscous.{name}", unit, "fv", j))
        for j, name in enumerate(self.desc.joint_names):
            unit = "N" if kinds[j] == "P" else "N m"
            params.append(PlanarParameter(f"friction_coulomb.{name}", unit, "fc", j))
        self.parameters = tuple(params)
        self.names = tuple(p.name for p in params)
        mdl = self.model.mdl
        cons = mdl[pdyn.MDL_CONS]
        pts, terms = mdl[pdyn.MDL_POINTS], mdl[pdyn.MDL_TERMS]
        self._cons_terms = [terms[pts[k, 0]:pts[k, 1]] for k in cons]
        self.T = self.model.T
        self.Ta = self.model.T[self.model.act]

    @property
    def p(self) -> int:
        return len(self.parameters)

    # ------------------------------------------------------------------ parameters of a description
    def values(self, desc: PlanarDescription | None = None) -> np.ndarray:
        """pi (p,) of ``desc`` (default the regressor's own; the same geometry)."""
        d = desc or self.desc
        out = []
        for b in self.bodies:
            if b.has_moment:
                c = d.chains[b.chain]
                m, cc, J = c.masses[b.joint], c.com[b.joint], c.inertias[b.joint]
                out += [m, m * cc, J + m * cc * cc]
            else:
                out += [d.platform_mass, d.platform_inertia]
        out += list(d.friction_viscous) + list(d.friction_coulomb)
        return np.array(out, float)

    def description(self, pi: np.ndarray, name: str = "tuned") -> PlanarDescription:
        """The description with the regressor's geometry and the parameters pi (m > 0 bodies:
        com = mc / m, inertia = J_o - mc^2 / m; a massless body keeps its com and gets J_o).
        Raises pkm_msgs_py.errors.RobotDescriptionError naming a value that comes out negative."""
        pi = np.asarray(pi, float)
        d = self.desc
        chains = [dict(masses=list(c.masses), com=list(c.com), inertias=list(c.inertias)) for c in d.chains]
        pm = pj = 0.0
        i = 0
        for b in self.bodies:
            if b.has_moment:
                m, mc, Jo = pi[i:i + 3]
                i += 3
                ch = chains[b.chain]
                if m > 0:
                    ch["masses"][b.joint], ch["com"][b.joint] = float(m), float(mc / m)
                    ch["inertias"][b.joint] = float(Jo - mc * mc / m)
                else:
                    ch["masses"][b.joint] = float(m)
                    ch["inertias"][b.joint] = float(Jo)
            else:
                pm, pj = float(pi[i]), float(pi[i + 1])
                i += 2
        nj = d.n_joints
        out = d.replace(chains=tuple(dataclasses.replace(c, masses=tuple(ch["masses"]), com=tuple(ch["com"]),
                                                         inertias=tuple(ch["inertias"]))
                                     for c, ch in zip(d.chains, chains)),
                        platform_mass=pm, platform_inertia=pj,
                        friction_viscous=tuple(float(v) for v in pi[i:i + nj]),
                        friction_coulomb=tuple(float(v) for v in pi[i + nj:i + 2 * nj]))
        object.__setattr__(out, "name", name)
        return out

    # ------------------------------------------------------------------ the regressor
    def full(self, q, qd, qdd) -> np.ndarray:
        """Y (N, n, p): M qdd + h - T^T Q_f = Y pi at every sample (rows of q, qd, qdd)."""
        q, qd, qdd = (np.atleast_2d(np.asarray(v, float)) for v in (q, qd, qdd))
        N, n = q.shape
        Y = np.zeros((N, n, self.p))
        col = 0
        for b in self.bodies:
            acc, e, ln = _kinematics(b.origin, q, qd, qdd)
            Y[:, :, col] = _jt(b.origin, e, ln, acc, n)
            if b.angle >= 0:
                th = q[:, b.angle] + b.delta
                w, wd = qd[:, b.angle], qdd[:, b.angle]
                ex, ey = np.cos(th), np.sin(th)
            if b.has_moment:
                if b.angle >= 0:
                    v = np.stack([-ey * wd - ex * w * w, ex * wd - ey * w * w], -1)
                    Y[:, :, col + 1] = _jt(b.origin, e, ln, v, n)
                    Y[:, b.angle, col + 1] += -ey * acc[:, 0] + ex * acc[:, 1]
                    Y[:, b.angle, col + 2] = wd
                col += 3
            else:
                if b.angle >= 0:
                    Y[:, b.angle, col + 1] = wd
                col += 2
        w = qd @ self.T.T                                            # joint velocities (N, nj)
        eps = self.desc.friction_velocity_eps
        nj = self.T.shape[0]
        Y[:, :, col:col + nj] = w[:, None, :] * self.T.T[None, :, :]
        Y[:, :, col + nj:col + 2 * nj] = np.tanh(w / eps)[:, None, :] * self.T.T[None, :, :]
        return Y

    def constraint_jacobian(self, q) -> np.ndarray:
        """B (N, m, n) at every row of q."""
        q = np.atleast_2d(np.asarray(q, float))
        if not self._cons_terms:
            return np.zeros((q.shape[0], 0, self.n))
        return np.concatenate([_point_jacobian(t, q, self.n) for t in self._cons_terms], axis=1)

    def constraint_bias(self, q, qd) -> np.ndarray:
        """Bdot qd (N, m): the constraints' acceleration at qdd = 0."""
        q, qd = np.atleast_2d(q), np.atleast_2d(qd)
        z = np.zeros_like(q)
        if not self._cons_terms:
            return np.zeros((q.shape[0], 0))
        return np.concatenate([_kinematics(t, q, qd, z)[0] for t in self._cons_terms], axis=1)

    def nullspace(self, q) -> np.ndarray:
        """N (N, n, dof): an orthonormal basis of the null space of B at every row of q."""
        B = self.constraint_jacobian(q)
        if B.shape[1] == 0:
            return np.broadcast_to(np.eye(self.n), (B.shape[0], self.n, self.n)).copy()
        Q, _ = np.linalg.qr(np.swapaxes(B, 1, 2), mode="complete")      # B^T = Q R: Q's last columns
        return Q[:, :, B.shape[1]:]

    def reduced(self, q, qd, qdd, N: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(N^T Y (S, dof, p), N (S, n, dof)): the equations without the multipliers."""
        if N is None:
            N = self.nullspace(q)
        return np.einsum("sia,sip->sap", N, self.full(q, qd, qdd)), N

    def reduced_effort(self, N: np.ndarray, tau) -> np.ndarray:
        """N^T T_a^T tau (S, dof) of the actuator efforts tau (S, dof)."""
        return np.einsum("sia,si->sa", N, np.asarray(tau, float) @ self.Ta)


# ----------------------------------------------------------------------------- base parameters
def random_states(reg: PlanarRegressor, count: int, seed: int = 0, span: float = 0.6,
                  speed: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, qd, qdd) (count, n) at random reachable, non-singular poses near home (within
    ``span`` of the home-to-singularity reach; the working modes of the description) with
    velocities and accelerations that satisfy the constraints (B qd = 0, B qdd = -Bdot qd)."""
    m = reg.model
    d = reg.desc
    rng = np.random.default_rng(seed)
    home = np.array(d.home, float)
    reach = min(max(c.lengths) for c in d.chains)
    qs = np.zeros((0, m.n))
    for _ in range(50):
        p = np.tile(home, (4 * count, 1))
        p[:, :2] += rng.uniform(-1, 1, (4 * count, 2)) * span * reach
        if d.dof == 3:
            p[:, 2] += rng.uniform(-1, 1, 4 * count) * span * 0.5
        q, ok = m.ik_many(p)
        ms = m.measures_many(q)
        with np.errstate(invalid="ignore"):
            ok &= (ms["A_sigma_ratio"] > max(d.min_type2_ratio, 0.1)) & \
                (ms["B_min_abs_normalised"] > max(d.min_type1, 0.1))
        qs = np.vstack([qs, q[ok]])
        if len(qs) >= count:
            break
    else:
        raise ValueError(f"random_states: found {len(qs)} of {count} regular poses near home")
    q = qs[:count]
    N = reg.nullspace(q)
    qd = np.einsum("sia,sa->si", N, rng.normal(0, speed, (count, N.shape[2])))
    B = reg.constraint_jacobian(q)
    bias = reg.constraint_bias(q, qd)
    part = np.einsum("sij,sj->si", np.linalg.pinv(B), -bias) if B.shape[1] else np.zeros_like(q)
    qdd = part + np.einsum("sia,sa->si", N, rng.normal(0, 10 * speed, (count, N.shape[2])))
    return q, qd, qdd


@dataclass
class BaseSet:
    """The identifiable combinations of a regressor's parameters.

    ``base`` indices of the parameters that stand for a combination, ``combination`` (r, p):
    base value i = combination[i] @ pi (1 at its own parameter, the coefficients of the
    parameters it absorbs), ``dependent`` the parameters that are not identifiable on their own
    (each lumps into some base ones), ``inert`` the parameters with no effect at all (a zero
    column: e.g. the mass of a body turning about a fixed pivot), ``rank``."""

    names: tuple[str, ...]
    base: list[int]
    combination: np.ndarray
    dependent: list[int]
    inert: list[int]
    rank: int
    singular_values: np.ndarray

    @property
    def base_names(self) -> list[str]:
        return [self.names[i] for i in self.base]

    def describe(self, i: int, digits: int = 4) -> str:
        """Base parameter i as its combination, e.g. ``c1.body0.J_o + 0.09 c1.body1.m``."""
        row = self.combination[i]
        out = self.names[self.base[i]]
        for j in np.flatnonzero(np.abs(row) > 1e-10):
            if j == self.base[i]:
                continue
            c = row[j]
            out += f" {'+' if c > 0 else '-'} {abs(c):.{digits}g} {self.names[j]}"
        return out

    def lines(self) -> list[str]:
        out = [f"{self.rank} identifiable combinations of {len(self.names)} parameters:"]
        out += [f"  {self.describe(i)}" for i in range(self.rank)]
        if self.dependent:
            out.append("not identifiable on their own (they lump into the combinations above): "
                       + ", ".join(self.names[j] for j in self.dependent))
        if self.inert:
            out.append("no effect on the motion: " + ", ".join(self.names[j] for j in self.inert))
        return out

    def to_dict(self) -> dict:
        return {"rank": self.rank, "parameters": len(self.names),
                "identifiable": [self.describe(i) for i in range(self.rank)],
                "base": self.base_names,
                "not_identifiable": [self.names[j] for j in self.dependent],
                "no_effect": [self.names[j] for j in self.inert]}


#: Which parameter of a combination stands for it (first the friction, then the inertias about
#: the joints, the platform's, the first moments, the masses): the tuned description changes
#: that one and keeps the others at the model's values.
_PRIORITY = {"fv": 0, "fc": 0, "J_o": 1, "J": 2, "mc": 3, "m": 4}


def base_set(reg: PlanarRegressor, samples: int = 120, seed: int = 0, rtol: float = 1e-9,
             weights: np.ndarray | None = None) -> BaseSet:
    """The base parameters of ``reg`` (Gautier-Khalil, numerically).

    The reduced regressor stacked at ``samples`` random consistent states (:func:`random_states`),
    its columns scaled to unit norm; a column is *inert* when its norm is below ``rtol`` of the
    largest; the others are taken in the order of ``_PRIORITY`` (then the regressor's order),
    each kept if it is independent of those kept before (QR of the kept columns: the residual
    of the new column above ``rtol``); every other column is a combination of the kept ones
    (least squares, exact to round-off), which gives the combination each kept one stands for."""
    q, qd, qdd = random_states(reg, samples, seed)
    W = reg.reduced(q, qd, qdd)[0].reshape(-1, reg.p)
    if weights is not None:
        W = W * weights
    scale = np.linalg.norm(W, axis=0)
    big = float(scale.max())
    inert = [j for j in range(reg.p) if scale[j] <= rtol * big]
    Ws = W / np.where(scale > 0, scale, 1.0)
    order = sorted((j for j in range(reg.p) if j not in inert),
                   key=lambda j: (_PRIORITY[reg.parameters[j].kind], j))
    kept: list[int] = []
    Qb = np.zeros((W.shape[0], 0))
    for j in order:
        v = Ws[:, j] - Qb @ (Qb.T @ Ws[:, j])
        v -= Qb @ (Qb.T @ v)
        nv = float(np.linalg.norm(v))
        if nv > 1e-7:
            kept.append(j)
            Qb = np.column_stack([Qb, v / nv])
    dep = [j for j in order if j not in kept]
    r = len(kept)
    comb = np.zeros((r, reg.p))
    comb[np.arange(r), kept] = 1.0
    if dep:
        coef, *_ = np.linalg.lstsq(W[:, kept], W[:, dep], rcond=None)       # W_dep = W_kept coef
        comb[:, dep] = coef
        comb[np.abs(comb) < 1e-10 * np.abs(comb).max()] = 0.0
    sv = np.linalg.svd(Ws[:, kept], compute_uv=False)
    return BaseSet(names=reg.names, base=kept, combination=comb, dependent=dep, inert=inert, rank=r,
                   singular_values=sv)
