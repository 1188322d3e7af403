"""The model of a planar parallel manipulator from its description: coordinates, the term
tables of pkm_plant.planar_dynamics, inverse and forward kinematics, singularity measures.

Coordinates (:mod:`pkm_plant.planar_dynamics`): per chain, per joint, the absolute angle of the
body a revolute turns or a prismatic joint's travel; chain 1 also carries the platform angle
phi (``dof: 3``), the platform joints of chains 2.. are not coordinates (their values follow,
w = T q + w0). For the five-bar (``five_bar_as_planar``) q = [theta1, phi1, theta2, phi2], the
five-bar kernel's own coordinates.

Inverse kinematics per chain in closed form (the platform joint C_i = (x, y) + R(phi) c_i placed
by the chain's first two joints):

* RR: theta_0 = atan2(C - A) + s acos((L0^2 + r^2 - L1^2) / (2 L0 r)), s = +1 the elbow to the
  left of A -> C;
* PR: the slider's travel u.(C - P) + s sqrt(L1^2 - d^2) - L0 (d the distance of C from the
  rail), s = +1 beyond the foot of the perpendicular in the rail's direction;
* RP: alpha = atan2(C - A) (+ pi for s = -1), the travel s |C - A| - L0 - L1.

Forward kinematics by Newton on [C(q); T_a q + w0_a - w_a] = 0 from a configuration of the
assembly mode wanted (the mode is kept: Newton from a nearby configuration, the sign of det A
checked). Singularity measures as the velocity relation A Xdot + B qa_dot = 0 (rows A_i = [n_i^T,
(R(phi) c_i) x n_i], n_i the unit normal of the passive joint's tip velocity, b_i = -n_i . J_a,i),
A homogenised by the platform radius.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from pkm_msgs_py.planar import PlanarDescription, unreachable_reason

from pkm_plant import planar_dynamics as pdyn

__all__ = ["PlanarModel", "PlanarKinematicsError", "Coordinate"]


class PlanarKinematicsError(ValueError):
    """A pose is out of reach, or a configuration does not close; the message says which."""


@dataclass(frozen=True)
class Coordinate:
    """One coordinate: ``R`` an absolute body angle (rad) or ``P`` a travel (m); chain, joint."""

    kind: str
    chain: int
    joint: int
    name: str


def _term(a: int, offset: tuple[float, float] | float, c1: float = 0.0, s: int = 0) -> tuple:
    """A term row: length c0 + c1 q_s along e(theta_a + delta); offset a length along the body's x
    axis (float) or a 2-vector in the body frame; a = -1 with delta the fixed direction."""
    if isinstance(offset, tuple):
        c0, delta = math.hypot(*offset), math.atan2(offset[1], offset[0])
    else:
        c0, delta = float(offset), 0.0
    return (a, delta, c0, c1, s)


def _fixed(a_angle: tuple[int, float], length: float, c1: float = 0.0, s: int = 0) -> tuple:
    a, beta = a_angle
    return (a, beta if a < 0 else 0.0, length, c1, s)


def _terms_np(mdl, q: np.ndarray) -> tuple[np.ndarray, ...]:
    """Every term at q with numpy (the kinematics' path, no compiler): directions (ex, ey),
    lengths, angle columns, travel columns and c1; the same arithmetic as
    pkm_plant.planar_dynamics._eval_terms."""
    terms = mdl[pdyn.MDL_TERMS]
    a = terms[:, 0].astype(np.int64)
    s = terms[:, 5].astype(np.int64)
    cd, sd, c0, c1 = terms[:, 1], terms[:, 2], terms[:, 3], terms[:, 4]
    rot = a >= 0
    th = np.where(rot, q[np.maximum(a, 0)], 0.0)
    c, sn = np.cos(th), np.sin(th)
    ex = np.where(rot, c * cd - sn * sd, cd)
    ey = np.where(rot, sn * cd + c * sd, sd)
    ln = np.where(c1 != 0.0, c0 + c1 * q[s], c0)
    return ex, ey, ln, a, s, c1


def _point_np(mdl, k: int, ev: tuple[np.ndarray, ...], n: int) -> tuple[float, float, np.ndarray]:
    """(x, y, J (2, n)) of point k from :func:`_terms_np`'s evaluation."""
    ex, ey, ln, a, s, c1 = ev
    t0, t1 = mdl[pdyn.MDL_POINTS][k]
    x, y = mdl[pdyn.MDL_PBASE][k]
    J = np.zeros((2, n))
    for t in range(t0, t1):
        x += ln[t] * ex[t]
        y += ln[t] * ey[t]
        if a[t] >= 0:
            J[0, a[t]] += -ln[t] * ey[t]
            J[1, a[t]] += ln[t] * ex[t]
        if c1[t] != 0.0:
            J[0, s[t]] += c1[t] * ex[t]
            J[1, s[t]] += c1[t] * ey[t]
    return float(x), float(y), J


def _dynamics_tables(terms: list[tuple], points: list[tuple], body_points: list[int],
                     cons: list[int]) -> dict:
    """The term table ordered for the compiled kernels, and each point's Jacobian columns.

    The constraint points' terms come first (``nt_cons`` of them: all the projection evaluates),
    then the bodies' (``nt_dyn`` in all: all the dynamics evaluates), then the drawing points'.
    ``pcols`` (npt, n_max) lists each point's Jacobian columns in order of first appearance
    (padded with -1), ``tcol`` (nt, 2) gives, per term, the index in its point's list of its
    angle column and of its travel column (-1: none)."""
    order: list[int] = []
    for k in list(cons) + [b for b in body_points if b not in cons]:
        if k not in order:
            order.append(k)
    n_dyn = len(order)
    order += [k for k in range(len(points)) if k not in order]
    new_terms: list[tuple] = []
    ranges = [(0, 0)] * len(points)
    counts = {"nt_cons": 0, "nt_dyn": 0}
    for i, k in enumerate(order):
        t0, t1 = points[k][:2]
        ranges[k] = (len(new_terms), len(new_terms) + t1 - t0)
        new_terms += terms[t0:t1]
        if i < len(cons):
            counts["nt_cons"] = len(new_terms)
        if i < n_dyn:
            counts["nt_dyn"] = len(new_terms)
    width = max([1] + [2 * (t1 - t0) for (t0, t1) in ranges])
    pcols = np.full((len(points), width), -1, dtype=np.int64)
    tcol = np.full((len(new_terms), 2), -1, dtype=np.int64)
    for k, (t0, t1) in enumerate(ranges):
        cols: list[int] = []
        for t in range(t0, t1):
            a, c1, s = int(new_terms[t][0]), new_terms[t][4], int(new_terms[t][5])
            for slot, col in ((0, a), (1, s if c1 != 0.0 else -1)):
                if col < 0:
                    continue
                if col not in cols:
                    cols.append(col)
                tcol[t, slot] = cols.index(col)
        pcols[k, :len(cols)] = cols
    return {"terms": np.array(new_terms, dtype=float).reshape(-1, 6),
            "points": np.array(ranges, dtype=np.int64).reshape(-1, 2), "pcols": pcols, "tcol": tcol,
            **counts}


class PlanarModel:
    """The compiled model's tables and the kinematics of one :class:`PlanarDescription`.

    Attributes: ``n`` coordinates, ``dof``, ``coords`` (:class:`Coordinate` each), ``T``, ``w0``
    (joint values w = T q + w0, one row per joint chain by chain), ``act`` (the actuated joints'
    rows), ``mdl`` (the tuple the kernels take).
    """

    def __init__(self, desc: PlanarDescription):
        self.desc = desc
        self.dof = desc.dof
        coords: list[Coordinate] = []
        terms: list[tuple] = []
        points: list[tuple[int, int, float, float]] = []
        bodies: list[list[float]] = []
        t_rows: list[tuple[dict[int, float], float]] = []

        def point(base, tl) -> int:
            bx, by = float(base[0]), float(base[1])
            start = len(terms)
            for (a, delta, c0, c1, s) in tl:
                if c0 == 0.0 and c1 == 0.0:
                    continue
                if a < 0 and c1 == 0.0:                 # fixed direction, fixed length: into the base
                    bx += c0 * math.cos(delta)
                    by += c0 * math.sin(delta)
                    continue
                terms.append((float(a), math.cos(delta), math.sin(delta), c0, c1, float(s)))
            points.append((start, len(terms), bx, by))
            return len(points) - 1

        def neg(tl):
            return [(a, d, -c0, -c1, s) for (a, d, c0, c1, s) in tl]

        def angle_row(a: int, prev: tuple[int, float]) -> tuple[dict[int, float], float]:
            row = {a: 1.0}
            if prev[0] >= 0:
                row[prev[0]] = row.get(prev[0], 0.0) - 1.0
                return row, 0.0
            return row, -prev[1]

        tips: list[list[tuple]] = []
        chain_coords: list[list[int]] = []
        self.chain_points: list[list[int]] = []     # per chain: each joint and body origin, then the tip
        self.phi_index = -1
        platform_point = -1
        last_body_of_chain0 = -1
        for ci, c in enumerate(desc.chains):
            cur: list[tuple] = []
            ang: tuple[int, float] = (-1, c.base_angle)
            cc: list[int] = []
            drawn: list[int] = []
            for k, j in enumerate(c.joints):
                drawn.append(point(c.base, cur))
                if desc.dof == 3 and k == len(c.joints) - 1:           # the platform joint
                    if ci == 0:
                        self.phi_index = len(coords)
                        coords.append(Coordinate("R", ci, k, "phi"))
                        t_rows.append(angle_row(self.phi_index, ang))
                        ax, ay = c.attach
                        platform_point = point(c.base, cur + [_term(self.phi_index, (-ax, -ay))])
                        bodies.append([platform_point, self.phi_index, desc.platform_mass,
                                       desc.platform_inertia])
                    else:
                        t_rows.append(angle_row(self.phi_index, ang))
                    break
                idx = len(coords)
                cc.append(idx)
                coords.append(Coordinate(j, ci, k, f"{c.name}_{k}{j}"))
                if j == "R":
                    t_rows.append(angle_row(idx, ang))
                    ang = (idx, 0.0)
                    origin = list(cur)
                else:
                    t_rows.append(({idx: 1.0}, 0.0))
                    origin = cur + [_fixed(ang, 0.0, 1.0, idx)]
                if j == "P":
                    drawn.append(point(c.base, origin))
                com_pt = point(c.base, origin + [_fixed(ang, c.com[k])])
                bodies.append([com_pt, ang[0], c.masses[k], c.inertias[k]])
                if ci == 0:
                    last_body_of_chain0 = len(bodies) - 1
                cur = origin + [_fixed(ang, c.lengths[k])]
            if desc.dof == 2:
                drawn.append(point(c.base, cur))
            tips.append(cur)
            chain_coords.append(cc)
            self.chain_points.append(drawn)
        c0 = desc.chains[0]
        cons: list[int] = []
        if desc.dof == 2:
            platform_point = point(c0.base, tips[0])
            bodies.append([platform_point, -1, desc.platform_mass, 0.0])
            bodies[last_body_of_chain0][3] += desc.platform_inertia
            for ci in range(1, len(desc.chains)):
                b = np.subtract(desc.chains[ci].base, c0.base)
                cons.append(point(b, tips[ci] + neg(tips[0])))
        else:
            for ci in range(1, len(desc.chains)):
                c = desc.chains[ci]
                off = (c.attach[0] - c0.attach[0], c.attach[1] - c0.attach[1])
                b = np.subtract(c.base, c0.base)
                cons.append(point(b, tips[ci] + neg(tips[0] + [_term(self.phi_index, off)])))
        self.target_points = [point(c.base, tips[ci]) for ci, c in enumerate(desc.chains)]
        n = len(coords)
        nj = desc.n_joints
        T = np.zeros((nj, n))
        w0 = np.zeros(nj)
        for j, (row, off) in enumerate(t_rows):
            for a, v in row.items():
                T[j, a] = v
            w0[j] = off
        act = []
        j0 = 0
        for c in desc.chains:
            act.append(j0 + c.actuated)
            j0 += len(c.joints)
        self.n = n
        self.coords = coords
        self.chain_coords = chain_coords
        self.T, self.w0 = T, w0
        self.act = np.array(act, dtype=np.int64)
        self.platform_point = platform_point
        fric = np.column_stack([desc.friction_viscous, desc.friction_coulomb]).astype(float)
        scal = np.array([desc.friction_velocity_eps, float(platform_point), float(self.phi_index),
                         desc.platform_radius])
        tables = _dynamics_tables(terms, points, [int(b[0]) for b in bodies], cons)
        scal = np.concatenate([scal, [float(tables["nt_cons"]), float(tables["nt_dyn"]),
                                      1.0 if np.any(fric != 0.0) else 0.0]])
        ind = list(chain_coords[0]) + ([self.phi_index] if desc.dof == 3 else [])
        dep = [chain_coords[ci] for ci in range(1, len(desc.chains))]
        if sorted(ind + [i for d2 in dep for i in d2]) != list(range(len(coords))) or \
                any(len(d2) != 2 for d2 in dep):          # the schema guarantees it: a check of the tables
            raise ValueError(f"{len(coords)} coordinates do not split into chain 1's and two per closing "
                             "chain")
        self.mdl = (tables["terms"], tables["points"],
                    np.array([p[2:] for p in points], dtype=float).reshape(-1, 2),
                    np.array(bodies, dtype=float).reshape(-1, 4),
                    np.array(cons, dtype=np.int64),
                    T, w0, self.act, fric, scal, tables["pcols"], tables["tcol"],
                    np.array(ind, dtype=np.int64), np.array(dep, dtype=np.int64).reshape(-1, 2))
        self.kp = np.array(desc.kp, float)
        self.kd = np.array(desc.kd, float)
        self.tau_max = np.array(desc.tau_max, float)
        self.is_angle = np.array([c.kind == "R" for c in coords])

    # ------------------------------------------------------------------ views
    def joint_values(self, q) -> np.ndarray:
        """w (..., nj) = T q + w0: every joint's value (relative angle rad, travel m)."""
        return np.asarray(q, float) @ self.T.T + self.w0

    def actuated(self, q) -> np.ndarray:
        """The actuated joints' values (..., dof)."""
        return self.joint_values(q)[..., self.act]

    def pose(self, q) -> np.ndarray:
        """Platform pose (x, y, phi) (3,) (phi = 0 for a point platform; not wrapped)."""
        q = np.asarray(q, float)
        x, y, _ = _point_np(self.mdl, self.platform_point, _terms_np(self.mdl, q), self.n)
        return np.array([x, y, q[self.phi_index] if self.phi_index >= 0 else 0.0])

    def constraint(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(C (m,), B (m, n)) at q: the loop closures (m) and their Jacobian."""
        q = np.asarray(q, float)
        ev = _terms_np(self.mdl, q)
        cons = self.mdl[pdyn.MDL_CONS]
        C = np.empty(2 * len(cons))
        B = np.empty((2 * len(cons), self.n))
        for i, k in enumerate(cons):
            C[2 * i], C[2 * i + 1], B[2 * i:2 * i + 2] = _point_np(self.mdl, int(k), ev, self.n)
        return C, B

    def mass_matrix(self, q) -> np.ndarray:
        return pdyn.mass_matrix(self.mdl, np.asarray(q, float))

    def wrap_like(self, q, ref) -> np.ndarray:
        """q with each angle coordinate shifted by multiples of 2 pi to within pi of ref."""
        q = np.array(q, float)
        d = np.where(self.is_angle, np.round((q - ref) / (2 * np.pi)), 0.0)
        return q - 2 * np.pi * d

    # ------------------------------------------------------------------ kinematics
    def _pose_array(self, poses) -> np.ndarray:
        p = np.asarray(poses, float)
        if p.shape[-1] != self.dof:
            raise PlanarKinematicsError(f"pose {p.tolist()}: expected {self.dof} values "
                                        + ("(x, y)" if self.dof == 2 else "(x, y, phi)"))
        return p

    def ik_many(self, poses, working_mode=None) -> tuple[np.ndarray, np.ndarray]:
        """Inverse kinematics of an (..., dof) array of poses: (q (..., n), reachable (...)).

        ``working_mode``: one sign per chain (default the description's). Body angles in
        [-pi, pi), the platform angle as given. Unreachable poses give NaN rows."""
        p = self._pose_array(poses)
        d = self.desc
        modes = working_mode if working_mode is not None else [c.working_mode for c in d.chains]
        x, y = p[..., 0], p[..., 1]
        phi = p[..., 2] if self.dof == 3 else np.zeros_like(x)
        cph, sph = np.cos(phi), np.sin(phi)
        q = np.full(p.shape[:-1] + (self.n,), np.nan)
        ok = np.all(np.isfinite(p), axis=-1)
        for ci, c in enumerate(d.chains):
            s = modes[ci]
            cx = x + cph * c.attach[0] - sph * c.attach[1]
            cy = y + sph * c.attach[0] + cph * c.attach[1]
            dx, dy = cx - c.base[0], cy - c.base[1]
            i0, i1 = self.chain_coords[ci][:2]
            kinds = "".join(c.joints[:2])
            L0, L1 = c.lengths
            with np.errstate(invalid="ignore", divide="ignore"):
                if kinds == "RR":
                    r = np.hypot(dx, dy)
                    cosg = (L0 * L0 + r * r - L1 * L1) / (2 * L0 * r)
                    good = np.isfinite(cosg) & (np.abs(cosg) <= 1.0)
                    th0 = np.arctan2(dy, dx) + s * np.arccos(np.clip(cosg, -1.0, 1.0))
                    ex, ey = c.base[0] + L0 * np.cos(th0), c.base[1] + L0 * np.sin(th0)
                    q[..., i0], q[..., i1] = th0, np.arctan2(cy - ey, cx - ex)
                elif kinds == "PR":
                    ux, uy = math.cos(c.base_angle), math.sin(c.base_angle)
                    along = ux * dx + uy * dy
                    dist = -uy * dx + ux * dy
                    root = L1 * L1 - dist * dist
                    good = root >= 0
                    sl = along + s * np.sqrt(np.maximum(root, 0.0)) - L0
                    jx, jy = c.base[0] + (sl + L0) * ux, c.base[1] + (sl + L0) * uy
                    lo, hi = c.p_travel(0)
                    good &= (sl >= lo) & (sl <= hi)
                    q[..., i0], q[..., i1] = sl, np.arctan2(cy - jy, cx - jx)
                else:                                                     # RP
                    r = np.hypot(dx, dy)
                    al = np.arctan2(dy, dx) + (0.0 if s > 0 else np.pi)
                    rho = s * r - L0 - L1
                    lo, hi = c.p_travel(1)
                    good = (rho >= lo) & (rho <= hi) & (r > 0)
                    q[..., i0], q[..., i1] = al, rho
            ok &= good
        ang = self.is_angle.copy()
        if self.dof == 3:
            ang[self.phi_index] = False
        q[..., ang] = (q[..., ang] + np.pi) % (2 * np.pi) - np.pi     # body angles in [-pi, pi)
        if self.dof == 3:
            q[..., self.phi_index] = phi                                # the platform's as given
        q[~ok] = np.nan
        return q, ok

    def _ik_one(self, p: np.ndarray, working_mode=None) -> tuple[np.ndarray, bool]:
        """:meth:`ik_many` of one pose in scalar arithmetic (the same formulas; ~20x faster
        than the array code on one pose)."""
        d = self.desc
        modes = working_mode if working_mode is not None else [c.working_mode for c in d.chains]
        x, y = float(p[0]), float(p[1])
        phi = float(p[2]) if self.dof == 3 else 0.0
        q = [math.nan] * self.n
        if not all(math.isfinite(v) for v in p):
            return np.array(q), False
        cph, sph = math.cos(phi), math.sin(phi)
        ok = True
        two_pi = 2.0 * math.pi
        for ci, c in enumerate(d.chains):
            s = modes[ci]
            cx = x + cph * c.attach[0] - sph * c.attach[1]
            cy = y + sph * c.attach[0] + cph * c.attach[1]
            dx, dy = cx - c.base[0], cy - c.base[1]
            i0, i1 = self.chain_coords[ci][:2]
            kinds = c.joints[0] + c.joints[1]
            L0, L1 = c.lengths
            if kinds == "RR":
                r = math.hypot(dx, dy)
                if not (r > 0.0 and L0 > 0.0):
                    return np.full(self.n, math.nan), False
                cosg = (L0 * L0 + r * r - L1 * L1) / (2 * L0 * r)
                good = abs(cosg) <= 1.0
                th0 = math.atan2(dy, dx) + s * math.acos(min(max(cosg, -1.0), 1.0))
                ex, ey = c.base[0] + L0 * math.cos(th0), c.base[1] + L0 * math.sin(th0)
                v0, v1 = th0, math.atan2(cy - ey, cx - ex)
                w0, w1 = True, True
            elif kinds == "PR":
                ux, uy = math.cos(c.base_angle), math.sin(c.base_angle)
                along = ux * dx + uy * dy
                dist = -uy * dx + ux * dy
                root = L1 * L1 - dist * dist
                sl = along + s * math.sqrt(max(root, 0.0)) - L0
                jx, jy = c.base[0] + (sl + L0) * ux, c.base[1] + (sl + L0) * uy
                lo, hi = c.p_travel(0)
                good = root >= 0 and lo <= sl <= hi
                v0, v1 = sl, math.atan2(cy - jy, cx - jx)
                w0, w1 = False, True
            else:                                                     # RP
                r = math.hypot(dx, dy)
                v0 = math.atan2(dy, dx) + (0.0 if s > 0 else math.pi)
                v1 = s * r - L0 - L1
                lo, hi = c.p_travel(1)
                good = lo <= v1 <= hi and r > 0
                w0, w1 = True, False
            ok = ok and good
            q[i0] = (v0 + math.pi) % two_pi - math.pi if w0 else v0     # body angles in [-pi, pi)
            q[i1] = (v1 + math.pi) % two_pi - math.pi if w1 else v1
        if self.dof == 3:
            q[self.phi_index] = phi                                    # the platform's as given
        return (np.array(q), True) if ok else (np.full(self.n, math.nan), False)

    def ik(self, pose, working_mode=None, near=None) -> np.ndarray:
        """Coordinates q (n,) with the platform at ``pose`` in the working mode (default the
        description's); angles shifted by 2 pi multiples to within pi of ``near`` if given.

        Raises PlanarKinematicsError naming the chain that cannot reach."""
        p = self._pose_array(pose).reshape(self.dof)
        q, ok = self._ik_one(p, working_mode)
        if not ok:
            for ci, c in enumerate(self.desc.chains):
                _, okc = self._chain_ok(p, ci, working_mode)
                if not okc:
                    raise PlanarKinematicsError(f"pose {np.round(p, 6).tolist()} is out of reach of chain "
                                                f"{c.name} ({c.kinds})")
            raise PlanarKinematicsError(f"pose {np.round(p, 6).tolist()} is out of reach")
        if self.dof == 3:
            q[self.phi_index] = p[2]
        return self.wrap_like(q, near) if near is not None else q

    def _chain_ok(self, p, ci, working_mode):
        c = self.desc.chains[ci]
        phi = p[2] if self.dof == 3 else 0.0
        cx = p[0] + math.cos(phi) * c.attach[0] - math.sin(phi) * c.attach[1]
        cy = p[1] + math.sin(phi) * c.attach[0] + math.cos(phi) * c.attach[1]
        s = working_mode[ci] if working_mode is not None else c.working_mode
        return None, not unreachable_reason(dataclasses.replace(c, working_mode=int(s)), self.dof, cx, cy)

    def rest_state(self, pose, near=None) -> np.ndarray:
        """[q, 0] (2n,) at rest with the platform at ``pose``."""
        return np.concatenate([self.ik(pose, near=near), np.zeros(self.n)])

    def fk(self, qa, guess, tol: float = 1e-13, max_iter: int = 30) -> np.ndarray:
        """q (n,) with the actuated joint values ``qa`` and C(q) = 0, by Newton from ``guess``
        (a configuration of the assembly mode wanted); the mode is checked (sign of det A).

        Raises PlanarKinematicsError if Newton does not converge or the mode changed."""
        q = np.array(guess, float)
        qa = np.asarray(qa, float)
        Ta, wa0 = self.T[self.act], self.w0[self.act]
        sign0 = np.sign(self.measures(q)["det_A"])
        for _ in range(max_iter):
            C, B = self.constraint(q)
            F = np.concatenate([C, Ta @ q + wa0 - qa])
            if np.max(np.abs(F)) < tol:
                break
            try:
                q = q - np.linalg.solve(np.vstack([B, Ta]), F)
            except np.linalg.LinAlgError:
                raise PlanarKinematicsError(f"qa = {np.round(qa, 6).tolist()}: singular configuration, "
                                            "no forward kinematics") from None
        else:
            raise PlanarKinematicsError(f"qa = {np.round(qa, 6).tolist()}: forward kinematics did not "
                                        f"converge from the guess (|residual| {np.max(np.abs(F)):.3g})")
        if np.sign(self.measures(q)["det_A"]) != sign0:
            raise PlanarKinematicsError(f"qa = {np.round(qa, 6).tolist()}: Newton left the assembly mode "
                                        "of the guess (det A changed sign)")
        return q

    def drawing(self, q) -> tuple[list[np.ndarray], np.ndarray]:
        """(chains, platform): per chain the (k, 2) polyline base -> joints -> platform joint (m),
        and the platform joints in order (dof 3; the platform point for dof 2)."""
        q = np.asarray(q, float)
        ev = _terms_np(self.mdl, q)
        chains = [np.array([_point_np(self.mdl, k, ev, self.n)[:2] for k in pts])
                  for pts in self.chain_points]
        plat = np.array([_point_np(self.mdl, k, ev, self.n)[:2] for k in self.target_points])
        return chains, plat

    # ------------------------------------------------------------------ singularities
    def chain_jacobians(self, q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(J_a, J_p, J_a_coord) (dof, 2): per chain the velocity of its platform joint per unit
        rate of the actuated and of the passive joint (the other joint held), and per unit rate of
        the actuated joint's coordinate (the other coordinate held: the normalising length)."""
        q = np.asarray(q, float)
        Ja, Jp, Jc = (np.zeros((self.dof, 2)) for _ in range(3))
        ev = _terms_np(self.mdl, q)
        for ci, c in enumerate(self.desc.chains):
            _, _, J = _point_np(self.mdl, self.target_points[ci], ev, self.n)
            idx = self.chain_coords[ci][:2]
            j0 = sum(len(cc.joints) for cc in self.desc.chains[:ci])
            Tc = self.T[j0:j0 + 2][:, idx]                  # joint values of the chain's first two joints
            Jw = J[:, idx] @ np.linalg.inv(Tc)
            a = c.actuated
            Ja[ci], Jp[ci], Jc[ci] = Jw[:, a], Jw[:, 1 - a], J[:, idx[a]]
        return Ja, Jp, Jc

    def measures(self, q) -> dict:
        """Singularity measures at q (the independent reference's definitions).

        ``A_sigma_ratio`` sigma_min / sigma_max of A_h = A diag(1, 1, 1 / r_p) (type 2; r_p the
        platform radius), ``A_sigma_min``, ``A_sigma_max``, ``A_raw_sigma_ratio`` (A unscaled),
        ``det_A`` (raw A: its sign is the assembly mode), ``B_diag`` b_i = -n_i . J_a,i,
        ``B_sigma_ratio`` min |b| / max |b|, ``B_min_abs_normalised`` min_i |b_i| / |J_a,i|
        (type 1: 0 where chain i's actuated joint loses control)."""
        q = np.asarray(q, float)
        Ja, Jp, Jc = self.chain_jacobians(q)
        nrm = np.hypot(Jp[:, 0], Jp[:, 1])
        n_i = np.column_stack([Jp[:, 1], -Jp[:, 0]]) / nrm[:, None]
        b = -np.sum(n_i * Ja, axis=1)
        if self.dof == 3:
            phi = q[self.phi_index]
            cph, sph = math.cos(phi), math.sin(phi)
            rc = np.array([[cph * c.attach[0] - sph * c.attach[1], sph * c.attach[0] + cph * c.attach[1]]
                           for c in self.desc.chains])
            A = np.column_stack([n_i, rc[:, 0] * n_i[:, 1] - rc[:, 1] * n_i[:, 0]])
            Ah = A * np.array([1.0, 1.0, 1.0 / self.desc.platform_radius])
        else:
            A = n_i
            Ah = A
        s = np.linalg.svd(Ah, compute_uv=False)
        sr = np.linalg.svd(A, compute_uv=False)
        ab = np.abs(b)
        return {"A_sigma_ratio": float(s[-1] / s[0]), "A_sigma_min": float(s[-1]), "A_sigma_max": float(s[0]),
                "A_raw_sigma_ratio": float(sr[-1] / sr[0]), "det_A": float(np.linalg.det(A)),
                "B_diag": b.tolist(), "B_sigma_ratio": float(ab.min() / ab.max()) if ab.max() > 0 else 0.0,
                "B_min_abs_normalised": float(np.min(ab / np.hypot(Jc[:, 0], Jc[:, 1])))}

    def measures_many(self, Q) -> dict[str, np.ndarray]:
        """:meth:`measures` of an (..., n) array of configurations, vectorised (a map slice of
        10^4 poses in ~10 ms): ``A_sigma_ratio``, ``A_sigma_min``, ``A_sigma_max``, ``det_A``,
        ``B_min_abs_normalised`` (...,); NaN where a row of Q is not finite (unreachable)."""
        Q = np.asarray(Q, float)
        shape = Q.shape[:-1]
        q = Q.reshape(-1, self.n)
        good = np.all(np.isfinite(q), axis=1)
        q = np.where(good[:, None], q, 0.0)
        N = q.shape[0]
        terms = self.mdl[pdyn.MDL_TERMS]
        a = terms[:, 0].astype(np.int64)
        s = terms[:, 5].astype(np.int64)
        cd, sd, c0, c1 = terms[:, 1], terms[:, 2], terms[:, 3], terms[:, 4]
        rot = a >= 0
        th = np.where(rot, q[:, np.maximum(a, 0)], 0.0)
        c, sn = np.cos(th), np.sin(th)
        ex = np.where(rot, c * cd - sn * sd, cd)
        ey = np.where(rot, sn * cd + c * sd, sd)
        ln = np.where(c1 != 0.0, c0 + c1 * q[:, s], c0)
        nd = self.dof
        Ja, Jp, Jc = (np.zeros((N, nd, 2)) for _ in range(3))
        for ci, ch in enumerate(self.desc.chains):
            t0, t1 = self.mdl[pdyn.MDL_POINTS][self.target_points[ci]]
            J = np.zeros((N, 2, self.n))
            for t in range(t0, t1):
                if a[t] >= 0:
                    J[:, 0, a[t]] += -ln[:, t] * ey[:, t]
                    J[:, 1, a[t]] += ln[:, t] * ex[:, t]
                if c1[t] != 0.0:
                    J[:, 0, s[t]] += c1[t] * ex[:, t]
                    J[:, 1, s[t]] += c1[t] * ey[:, t]
            idx = self.chain_coords[ci][:2]
            j0 = sum(len(cc.joints) for cc in self.desc.chains[:ci])
            Jw = J[:, :, idx] @ np.linalg.inv(self.T[j0:j0 + 2][:, idx])
            k = ch.actuated
            Ja[:, ci], Jp[:, ci], Jc[:, ci] = Jw[:, :, k], Jw[:, :, 1 - k], J[:, :, idx[k]]
        nrm = np.hypot(Jp[..., 0], Jp[..., 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            n_i = np.stack([Jp[..., 1], -Jp[..., 0]], -1) / nrm[..., None]
            b = -np.sum(n_i * Ja, axis=-1)
            b1 = np.min(np.abs(b) / np.hypot(Jc[..., 0], Jc[..., 1]), axis=-1)
        if nd == 3:
            phi = q[:, self.phi_index]
            cph, sph = np.cos(phi)[:, None], np.sin(phi)[:, None]
            att = np.array([ch.attach for ch in self.desc.chains], float)
            rx, ry = cph * att[:, 0] - sph * att[:, 1], sph * att[:, 0] + cph * att[:, 1]
            A = np.concatenate([n_i, (rx * n_i[..., 1] - ry * n_i[..., 0])[..., None]], -1)
            Ah = A * np.array([1.0, 1.0, 1.0 / self.desc.platform_radius])
        else:
            A = Ah = n_i
        ok = good & np.all(np.isfinite(Ah), axis=(1, 2))
        Ah = np.where(ok[:, None, None], Ah, np.eye(nd))
        sv = np.linalg.svd(Ah, compute_uv=False)
        det = np.linalg.det(np.where(ok[:, None, None], A, np.eye(nd)))

        def out(v):
            return np.where(ok, v, np.nan).reshape(shape)

        return {"A_sigma_ratio": out(sv[:, -1] / sv[:, 0]), "A_sigma_min": out(sv[:, -1]),
                "A_sigma_max": out(sv[:, 0]), "det_A": out(det), "B_min_abs_normalised": out(b1)}
