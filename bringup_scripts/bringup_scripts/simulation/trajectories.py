"""The paper's moves A, B and C of the platform point E (start, goal in m), shared by the studies,
the demo and calibration."""

from __future__ import annotations

__all__ = ["TRAJECTORIES"]

TRAJECTORIES = {
    "A": ((0.5, 0.5), (0.5, 0.6)),
    "B": ((0.6, 1.15), (0.7, 1.15)),
    "C": ((0.2, 0.6), (0.5, 1.15)),
}
