"""The shaped reference of a planar parallel manipulator (``robot.kind: planar``).

:class:`PlanarShapedReference` is :class:`pkm_shaper.planning.ShapedReference` (every family,
design and profile, goals superposed, the same reference-source interface the offline runner
reads) about a :class:`pkm_plant.planar_model.PlanarModel`: goals are platform poses (x, y) or
(x, y, phi) (m, rad), the reference's channels are the dof actuated joint values (rad or m),
the poles are :func:`pkm_shaper.planar_modal.planar_modes` (dof modes, ``low``/``mid``/
``high`` by frequency; ``--modes all`` shapes every one), a goal is refused within the
description's singularity margins (type-2 sigma ratio ``min_type2_ratio``, type-1
``min_type1``), and the ``refined`` design predicts with pkm_shaper.planar_prediction.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from pkm_msgs_py.planar import PlanarDescription
from pkm_plant.kinematics import KinematicsError
from pkm_plant.planar_model import PlanarKinematicsError, PlanarModel
from pkm_plant.singularity import SingularityError

from pkm_shaper.model_based import DesignResult, RefineSettings, refine
from pkm_shaper.planar_modal import mode_labels, modes_grid, planar_modes
from pkm_shaper.planar_prediction import PLANAR_PREDICT_DT
from pkm_shaper.planning import ShapedReference

__all__ = ["PlanarShapedReference", "check_pose_configuration", "det_a", "planar_modes_of", "refine_planar"]


def check_pose_configuration(model: PlanarModel, q, what: str) -> dict:
    """The singularity measures at q; SingularityError naming the measure and its margin when q
    is within one (type 2: the homogenised A's sigma ratio; type 1: min normalised |b_i|)."""
    m = model.measures(q)
    d = model.desc
    if not np.isfinite(m["A_sigma_ratio"]) or m["A_sigma_ratio"] < d.min_type2_ratio:
        raise SingularityError(f"{what} is near a type-2 (parallel) singularity: sigma ratio of A "
                               f"{m['A_sigma_ratio']:.3g} < robot.min_type2_ratio {d.min_type2_ratio:g}")
    if m["B_min_abs_normalised"] < d.min_type1:
        raise SingularityError(f"{what} is near a type-1 (serial) singularity: min |b_i| "
                               f"{m['B_min_abs_normalised']:.3g} < robot.min_type1 {d.min_type1:g}")
    return m


def refine_planar(problem, settings=None):
    """The ``refined`` design of a planar move: :func:`pkm_shaper.model_based.refine`.

    With sampled PD (``problem.control_rate``) the solve runs in two passes, because a sampled
    prediction steps once per control period (~10x the cost of a prediction of the continuous
    loop at pkm_shaper.planar_prediction.PLANAR_PREDICT_DT): first the design of the same problem with the
    continuous loop (the sampled loop differs from it by O(omega h), 1-2 % of a mode's phase at
    1 kHz), then that sequence as the seed of the design on the sampled loop, predicted from the
    measured state with the runner's own step: it is kept as it is when its predicted PRE is
    under the target (two sampled predictions), else adjusted impulse by impulse on the sampled
    loop within what is left of the budget. The result reports both passes (``evaluations`` and
    ``design_ms`` summed, ``pre_seed_pct`` the linear seed's by the continuous loop). A seed that
    meets the target on both loops as it is is ``refined`` (reason ``seed_at_target``), not a
    fallback: the shaper's ``designed`` answer is then OK, not WARN."""
    s = settings or RefineSettings()
    if problem.control_rate is None:
        return refine(problem, s)
    t0 = time.perf_counter()
    coarse = refine(dataclasses.replace(problem, control_rate=None), s)
    if coarse.fallback and not coarse.reason.startswith("no_improvement"):
        return refine(problem, s)                    # the continuous pass failed: the sampled solve alone
    left = {"max_evaluations": max(2, s.max_evaluations - coarse.evaluations)}
    if s.budget_ms is not None:
        left["budget_ms"] = max(1e-3, s.budget_ms - coarse.design_ms)
    fine = refine(dataclasses.replace(problem, seed=coarse.sequence.shifted(-s.lead_s), factors=None),
                  dataclasses.replace(s, **left))
    ms = (time.perf_counter() - t0) * 1e3
    n = coarse.evaluations + fine.evaluations
    if fine.status == "fallback" and fine.reason in ("no_improvement", "converged", "evaluations", "time") \
            and math.isfinite(fine.pre_pct):
        # the continuous design kept on the sampled loop: its status is the first pass's when the
        # sampled prediction confirms it is under the target
        ok = fine.pre_pct <= s.target_pre_pct
        status = coarse.status if ok else ("partial" if fine.pre_pct < coarse.pre_seed_pct else "fallback")
        reason = (coarse.reason if ok else "sampled_check") + "; checked on the sampled loop"
        if ok and coarse.reason == "no_improvement" and coarse.pre_seed_pct <= s.target_pre_pct:
            # the mean seed already meets the target on both loops: a design, not a fallback
            status, reason = "refined", "seed_at_target; checked on the sampled loop"
        return DesignResult(fine.sequence, status, reason, n, ms, fine.pre_pct, coarse.pre_seed_pct,
                            fine.residual_energy_J, coarse.seed)
    return DesignResult(fine.sequence, fine.status, fine.reason + " (second pass, sampled loop)", n, ms,
                        fine.pre_pct, coarse.pre_seed_pct, fine.residual_energy_J, coarse.seed)


class PlanarShapedReference(ShapedReference):
    """ShapedReference of a planar model; ``robot`` a PlanarModel (or its description)."""

    _refine = staticmethod(refine_planar)
    predict_dt = PLANAR_PREDICT_DT    # the mode check's prediction: the refined design's continuous step

    def __init__(self, robot: PlanarModel | PlanarDescription, config, q_initial, t0: float = 0.0, **kw):
        model = robot if isinstance(robot, PlanarModel) else PlanarModel(robot)
        self.model = model
        self.n_actuated = model.dof
        self.point_size = model.dof
        self.mode_labels = mode_labels(model.dof)
        super().__init__(model, config, q_initial, t0, **kw)

    def _act(self, q) -> np.ndarray:
        return self.model.actuated(q)

    def _q_of(self, x) -> np.ndarray:
        return np.asarray(x[:self.model.n], float)

    def _ik(self, point, near) -> np.ndarray:
        try:
            return self.model.ik(point, self.working_mode, near=near)
        except PlanarKinematicsError as exc:
            raise KinematicsError(str(exc)) from None

    def _check(self, q, what: str) -> None:
        check_pose_configuration(self.model, q, what)

    def _point(self, q) -> np.ndarray:
        return self.model.pose(q)[:self.model.dof]

    def _ik_many(self, points) -> tuple[np.ndarray, np.ndarray]:
        return self.model.ik_many(points, self.working_mode)

    def _modes(self, q):
        return planar_modes(self.model, q, shapes=False)

    def _modes_many(self, points) -> dict:
        return modes_grid(self.model, np.asarray(points, float))

    def _goal_text(self, p) -> str:
        return "goal (" + ", ".join(f"{v:.4g}" for v in p) + ")"

    def rebase(self, q_measured) -> None:
        """Continue from the measured branch (a recovery): the next goals are solved in the
        measured working modes, from the configuration the actuated targets give in the
        measured assembly mode (the reference is kept)."""
        q = np.asarray(q_measured, float)[:self.model.n]
        self.working_mode = planar_modes_of(self.model, q)[1:]
        try:
            self.q_goal = self.model.fk(self._act(self.q_goal), q)
        except PlanarKinematicsError:
            self.q_goal = q.copy()
        self.point_goal = self._point(self.q_goal)


def planar_modes_of(model: PlanarModel, q) -> tuple[int, ...]:
    """(assembly mode, working mode of each chain) of configuration q, signs +-1: the sign of
    det A (the type-2 matrix; :meth:`PlanarModel.fk` keeps it) and the sign each chain's inverse
    kinematics takes (an RR chain: sign(sin(v0 - v1)) of its two absolute body angles; a PR
    chain: -sign(cos(v1 - base_angle)); an RP chain: the sign of its travel from the base along
    the line to the platform joint, v1 + L0 + L1)."""
    q = np.asarray(q, float)[:model.n].tolist()          # scalar arithmetic below: floats, not numpy
    out = [1 if det_a(model, q) >= 0 else -1]
    for ci, c in enumerate(model.desc.chains):
        i0, i1 = model.chain_coords[ci][:2]
        kind = c.joints[0] + c.joints[1]
        if kind == "RR":
            v = math.sin(q[i0] - q[i1])
        elif kind == "PR":
            v = -math.cos(q[i1] - c.base_angle)
        else:
            v = q[i1] + c.lengths[0] + c.lengths[1]
        out.append(1 if v >= 0 else -1)
    return tuple(out)


def det_a(model: PlanarModel, q) -> float:
    """det A of :meth:`PlanarModel.measures` (its sign is the assembly mode) in scalar arithmetic
    from the chains' geometry (~50x faster: the shaper checks the modes at every state). Row i
    is n_i = (Jp_y, -Jp_x) / |Jp| (Jp: the platform joint's velocity per unit rate of the
    chain's passive joint) and, for dof 3, r_i x n_i (r_i the platform joint about the platform
    origin)."""
    d = model.desc
    rows = []
    phi = float(q[model.phi_index]) if model.dof == 3 else 0.0
    cph, sph = math.cos(phi), math.sin(phi)
    for ci, c in enumerate(d.chains):
        i0, i1 = model.chain_coords[ci][:2]
        a, b = float(q[i0]), float(q[i1])
        bx, by = c.base
        kind = c.joints[0] + c.joints[1]
        L0, L1 = c.lengths
        if kind == "RR":
            ex, ey = bx + L0 * math.cos(a), by + L0 * math.sin(a)
            cx, cy = ex + L1 * math.cos(b), ey + L1 * math.sin(b)
            px, py = (ex, ey) if c.actuated == 0 else (bx, by)     # the passive joint's centre
            jx, jy = -(cy - py), cx - px
        elif kind == "PR":
            ux, uy = math.cos(c.base_angle), math.sin(c.base_angle)
            sx, sy = bx + (a + L0) * ux, by + (a + L0) * uy
            cx, cy = sx + L1 * math.cos(b), sy + L1 * math.sin(b)
            jx, jy = (-(cy - sy), cx - sx) if c.actuated == 0 else (ux, uy)
        else:                                                      # RP
            ux, uy = math.cos(a), math.sin(a)
            r = L0 + L1 + b
            cx, cy = bx + r * ux, by + r * uy
            jx, jy = (ux, uy) if c.actuated == 0 else (-(cy - by), cx - bx)
        nrm = math.hypot(jx, jy)
        nx, ny = jy / nrm, -jx / nrm
        if model.dof == 3:
            rx = cph * c.attach[0] - sph * c.attach[1]
            ry = sph * c.attach[0] + cph * c.attach[1]
            rows.append((nx, ny, rx * ny - ry * nx))
        else:
            rows.append((nx, ny))
    if model.dof == 2:
        (a1, a2), (b1, b2) = rows
        return a1 * b2 - a2 * b1
    (a1, a2, a3), (b1, b2, b3), (c1, c2, c3) = rows
    return a1 * (b2 * c3 - b3 * c2) - a2 * (b1 * c3 - b3 * c1) + a3 * (b1 * c2 - b2 * c1)
