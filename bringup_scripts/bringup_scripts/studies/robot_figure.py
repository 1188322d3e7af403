"""A figure of a planar manipulator drawn from its description (links, joints, platform).

    python -m bringup_scripts.studies.robot_figure [PRESET ...]

writes docs/img/robot_<preset>.png (default: the three planar presets), the robot at its
home pose: chains in their working mode, revolutes as circles, prismatic joints as squares with
their rail, the platform as the polygon of its joints, the base centre and the home pose marked.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from pkm_msgs_py.planar import PlanarDescription
from pkm_msgs_py.robot import PLANAR_PRESETS, load_preset
from pkm_plant.planar_model import PlanarModel

__all__ = ["draw_robot", "main"]


def draw_robot(ax, desc: PlanarDescription, q=None, title: str | None = None) -> None:
    """Draw the robot at configuration q (default: IK of its home pose) on a matplotlib axes."""
    m = PlanarModel(desc)
    q = m.ik(desc.home) if q is None else np.asarray(q, float)
    chains, plat = m.drawing(q)
    for c, pts in zip(desc.chains, chains):
        if c.joints[0] == "P":
            u = np.array([math.cos(c.base_angle), math.sin(c.base_angle)])
            rail = np.array([np.array(c.base) - 0.15 * u, pts[1] + 0.15 * u])
            ax.plot(rail[:, 0], rail[:, 1], color="0.6", lw=1, ls="--")
        ax.plot(pts[:, 0], pts[:, 1], "-", color="C0", lw=2.5, solid_capstyle="round")
        marks = []                       # pts: each joint's location, a P joint's slid origin after it
        i = 0
        for j in c.joints[:len(pts)]:
            if i >= len(pts):
                break
            if j == "P":
                marks.append((pts[min(i + 1, len(pts) - 1)], "P"))
                i += 2
            else:
                marks.append((pts[i], "R"))
                i += 1
        for (p, j) in marks:
            ax.plot(*p, marker="s" if j == "P" else "o", ms=7, mfc="white", mec="k", zorder=3)
        ax.plot(*pts[0], marker="^", ms=10, color="k", zorder=2)
        ax.annotate(c.name, pts[0], textcoords="offset points", xytext=(6, 6), fontsize=8)
    if desc.dof == 3:
        poly = np.vstack([plat, plat[:1]])
        ax.fill(poly[:, 0], poly[:, 1], color="C1", alpha=0.35)
        ax.plot(poly[:, 0], poly[:, 1], color="C1", lw=1.5)
    x, y = m.pose(q)[:2]
    ax.plot(x, y, "+", color="C3", ms=10, mew=2)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"{desc.name}: {'-'.join(c.kinds for c in desc.chains)}", fontsize=10)


def main(argv=None) -> int:
    """Write the figures of the presets named in argv (default: every planar preset) into docs/img."""
    names = list(sys.argv[1:] if argv is None else argv) or list(PLANAR_PRESETS)
    out_dir = Path(__file__).resolve().parents[3] / "docs" / "img"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for name in names:
        fig, ax = plt.subplots(figsize=(4.2, 4.2))
        draw_robot(ax, load_preset(name))
        fig.tight_layout()
        out = out_dir / f"robot_{name}.png"
        fig.savefig(out, dpi=110)
        plt.close(fig)
        print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
