"""The modes of free decays (the eigensystem realisation algorithm on the joint velocities) and
the model's poles they are set against."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pkm_msgs_py.robot import RobotDescription
from bringup_scripts.identification.regressor import IdentificationError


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


def oscillatory(s: np.ndarray) -> list[tuple[float, float]]:
    up = sorted((p for p in s if p.imag > 1e-6), key=abs)
    return [(abs(p) / (2 * math.pi), -p.real / abs(p)) for p in up]


def model_modes(robot: RobotDescription, goal, q_near) -> list[tuple[float, float]] | None:
    from pkm_shaper.modal import ModalError, modes
    from pkm_plant.kinematics import inverse_kinematics

    try:
        q = inverse_kinematics(robot, goal, near=q_near)
        return [(m.f_hz, m.zeta) for m in modes(robot, q, shapes=False)]
    except (ModalError, ValueError):
        return None
