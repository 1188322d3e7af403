"""Figures of a planar manipulator drawn from its description (links, joints, platform), at one
configuration or at a few instants of a move.

    python -m bringup_scripts.studies.robot_figure [--step] [PRESET ...]

writes docs/img/robot_<preset>.png (default: the three planar presets), the robot at its
home pose: chains in their working mode, revolutes as circles, prismatic joints as squares with
their rail, the platform as the polygon of its joints, the base centre and the home pose marked.
With ``--step``: docs/img/step_<preset>.png, :func:`mechanism_snapshots` of the unshaped step
:data:`STEP_MOVES` (pkm_plant.planar_plant.simulate_step).

:func:`draw_robot` draws one configuration on an axes, :func:`mechanism_snapshots` a move
(time, coordinates in the model's order) as fading snapshots with the path of the platform
origin, :func:`save_robot_figure` / :func:`save_mechanism_snapshots` write them to a file.
Each takes a ``PlanarDescription`` or the five-bar's ``RobotDescription`` (drawn as its
``kind: planar`` form, whose coordinates are the five-bar kernel's [θ1, φ1, θ2, φ2]).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pkm_msgs_py.planar import PlanarDescription, five_bar_as_planar
from pkm_msgs_py.robot import PLANAR_PRESETS, load_preset
from pkm_plant.planar_model import PlanarModel

__all__ = ["as_planar", "draw_robot", "joint_marks", "mechanism_snapshots", "save_robot_figure",
           "save_mechanism_snapshots", "snapshot_times", "STEP_MOVES", "main"]

#: The unshaped steps of the docs' figures (x, y in m, phi in rad): the independent reference's
#: "large" moves (0.14 m, 14 deg), whose sign of the rotation keeps the overshoot away from a
#: type-2 singularity.
STEP_MOVES = {
    "3rrr": ((-0.05, -0.05, math.radians(-7.0)), (0.05, 0.05, math.radians(7.0))),
    "3prr": ((-0.05, -0.05, math.radians(7.0)), (0.05, 0.05, math.radians(-7.0))),
    "3rpr": ((-0.05, 0.05, math.radians(-7.0)), (0.05, -0.05, math.radians(7.0))),
}


def as_planar(desc) -> PlanarDescription:
    """``desc`` as a PlanarDescription (the five-bar converted)."""
    return desc if getattr(desc, "kind", "five_bar") == "planar" else five_bar_as_planar(desc)


def joint_marks(chain, pts) -> list[tuple[np.ndarray, str]]:
    """(location, "R" | "P") of each joint of a chain drawn as the polyline ``pts``
    (PlanarModel.drawing: each joint's location, a P joint's slid origin after it)."""
    marks = []
    i = 0
    for j in chain.joints[:len(pts)]:
        if i >= len(pts):
            break
        if j == "P":
            marks.append((pts[min(i + 1, len(pts) - 1)], "P"))
            i += 2
        else:
            marks.append((pts[i], "R"))
            i += 1
    return marks


def draw_robot(ax, desc, q=None, title: str | None = None, *, model: PlanarModel | None = None,
               color="C0", platform_color="C1", alpha: float = 1.0, label: bool = True) -> None:
    """Draw the robot at configuration q (default: IK of its home pose) on a matplotlib axes.

    ``model``: the PlanarModel of ``desc`` if already built; ``color`` / ``platform_color`` /
    ``alpha`` the links' and platform's colours (a snapshot of a move fades); ``label``: name
    the chains, set the title, labels and aspect."""
    desc = as_planar(desc)
    m = model or PlanarModel(desc)
    q = m.ik(desc.home) if q is None else np.asarray(q, float)
    chains, plat = m.drawing(q)
    for c, pts in zip(desc.chains, chains):
        if c.joints[0] == "P":
            u = np.array([math.cos(c.base_angle), math.sin(c.base_angle)])
            rail = np.array([np.array(c.base) - 0.15 * u, pts[1] + 0.15 * u])
            ax.plot(rail[:, 0], rail[:, 1], color="0.6", lw=1, ls="--", alpha=alpha)
        ax.plot(pts[:, 0], pts[:, 1], "-", color=color, lw=2.5, solid_capstyle="round", alpha=alpha)
        for (p, j) in joint_marks(c, pts):
            ax.plot(*p, marker="s" if j == "P" else "o", ms=7, mfc="white", mec="k", zorder=3, alpha=alpha)
        ax.plot(*pts[0], marker="^", ms=10, color="k", zorder=2)
        if label:
            ax.annotate(c.name, pts[0], textcoords="offset points", xytext=(6, 6), fontsize=8)
    if desc.dof == 3:
        poly = np.vstack([plat, plat[:1]])
        ax.fill(poly[:, 0], poly[:, 1], color=platform_color, alpha=0.3 * alpha if alpha < 1 else 0.35)
        ax.plot(poly[:, 0], poly[:, 1], color=platform_color, lw=1.5, alpha=alpha)
    x, y = m.pose(q)[:2]
    ax.plot(x, y, "+", color="C3", ms=10, mew=2, alpha=alpha)
    if label:
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(title or f"{desc.name}: {'-'.join(c.kinds for c in desc.chains)}", fontsize=10)


def snapshot_times(t, path, instants: int = 5, band: float = 0.02) -> np.ndarray:
    """``instants`` times from t[0] to the time the move comes to rest (the last sample where the
    platform position is outside ``band`` x its displacement around its final value, and the
    angle likewise if it turns; t[-1] if it never settles or does not move), spaced
    quadratically (t_rest (k / (instants - 1))^2): a step moves fastest at its start."""
    t = np.asarray(t, float)
    p = np.asarray(path, float)
    end = len(t) - 1
    last = 0
    for cols in ((0, 1), (2,)) if p.shape[1] > 2 else ((0, 1),):
        d = np.linalg.norm(p[:, cols] - p[-1, cols], axis=1)
        size = float(d[0])
        if size <= 1e-12:
            continue
        out = np.nonzero(d > band * size)[0]
        if len(out):
            last = max(last, int(out[-1]) + 1)
    t_rest = t[min(last, end)] if last > 0 else t[end]
    return t[0] + (t_rest - t[0]) * np.linspace(0.0, 1.0, max(int(instants), 1)) ** 2


def mechanism_snapshots(desc, t, q, path=None, instants: int | Sequence[float] = 5, *, ax=None,
                        title: str | None = None, cmap: str = "viridis"):
    """The mechanism at a few instants of a move, fading from light (start) to dark (rest), with
    the path of the platform origin; returns the matplotlib Figure.

    desc: PlanarDescription or the five-bar's RobotDescription; t (N,) s; q (N, n) the model's
    coordinates (pkm_plant.planar_model.PlanarModel.coords; for the five-bar [θ1, φ1, θ2, φ2]);
    path (N, 2 | 3) the platform pose (x, y[, phi]) (default: from q); instants: a number of
    snapshots from t[0] to rest (:func:`snapshot_times`) or the times themselves (each drawn
    at the nearest sample); ax: draw on this axes instead of a new figure."""
    import matplotlib.pyplot as plt

    desc = as_planar(desc)
    m = PlanarModel(desc)
    t = np.asarray(t, float)
    q = np.asarray(q, float)
    if q.ndim != 2 or q.shape != (len(t), m.n):
        raise ValueError(f"q has shape {q.shape}: expected ({len(t)}, {m.n}), one row of the model's "
                         f"{m.n} coordinates per time")
    path = np.array([m.pose(r) for r in q]) if path is None else np.asarray(path, float)
    times = (snapshot_times(t, path, instants) if np.ndim(instants) == 0
             else np.asarray(instants, float))
    idx = [int(np.argmin(np.abs(t - ti))) for ti in times]
    if ax is None:
        fig, ax = plt.subplots(figsize=(5.0, 5.0))
    else:
        fig = ax.figure
    colors = plt.get_cmap(cmap)
    k = len(idx)
    ax.plot(path[:, 0], path[:, 1], "-", color="C3", lw=1.2, label="path of the platform origin", zorder=4)
    for j, i in enumerate(idx):
        f = j / (k - 1) if k > 1 else 1.0
        col = colors(0.85 - 0.75 * f)
        draw_robot(ax, desc, q[i], model=m, color=col, platform_color=col, alpha=0.3 + 0.7 * f,
                   label=j == k - 1)
        ax.plot(path[i, 0], path[i, 1], "o", ms=5, color=col, mec="k", zorder=5,
                label=f"t = {t[i]:.2f} s")
    ax.set_title(title or f"{desc.name}: {k} instants of the move", fontsize=10)
    ax.legend(fontsize=7, loc="best", framealpha=0.8)
    return fig


def save_robot_figure(file, desc, q=None, title: str | None = None) -> Path:
    """:func:`draw_robot` into a PNG (or any matplotlib format by the suffix)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save

    fig, ax = plt.subplots(figsize=(4.6, 4.6))
    draw_robot(ax, desc, q, title=title)
    return save(fig, file)


def save_mechanism_snapshots(file, desc, t, q, path=None, instants: int | Sequence[float] = 5,
                             title: str | None = None) -> Path:
    """:func:`mechanism_snapshots` into a PNG (or any matplotlib format by the suffix)."""
    import matplotlib

    matplotlib.use("Agg")
    from bringup_scripts.plots import save

    return save(mechanism_snapshots(desc, t, q, path, instants, title=title), file)


def save_move_mechanisms(file, desc, runs: dict, instants: int = 5, title: str | None = None) -> Path:
    """One :func:`mechanism_snapshots` panel per run, side by side on the same axes limits
    (``runs``: label -> (t, q, path), e.g. the unshaped and the shaped move); a PNG (or any
    matplotlib format by the suffix)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save

    if not runs:
        raise ValueError("no run to draw")
    fig, axes = plt.subplots(1, len(runs), figsize=(4.8 * len(runs), 4.9), squeeze=False)
    for ax, (label, (t, q, path)) in zip(axes[0], runs.items()):
        mechanism_snapshots(desc, t, q, path, instants, ax=ax, title=label)
    lims = [ax.get_xlim() + ax.get_ylim() for ax in axes[0]]
    x0, x1 = min(v[0] for v in lims), max(v[1] for v in lims)
    y0, y1 = min(v[2] for v in lims), max(v[3] for v in lims)
    for ax in axes[0]:
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    if title:
        fig.suptitle(title, fontsize=10)
    return save(fig, file)


def step_figure(name: str, file) -> Path:
    """docs' figure of preset ``name``: :func:`mechanism_snapshots` of its unshaped step
    :data:`STEP_MOVES` (ode5 at 10 ms, within 1e-6 of the reference; 100 Hz samples)."""
    from pkm_plant.integrators import IntegratorSettings
    from pkm_plant.planar_plant import simulate_step

    desc = load_preset(name)
    start, goal = STEP_MOVES[name]
    res = simulate_step(desc, start, goal, 4.0, IntegratorSettings("ode5", dt=0.01), trace_rate=100.0)
    n = PlanarModel(desc).n
    title = (f"{name}: unshaped step ({start[0]:g}, {start[1]:g}, {math.degrees(start[2]):g}°) -> "
             f"({goal[0]:g}, {goal[1]:g}, {math.degrees(goal[2]):g}°)")
    return save_mechanism_snapshots(file, desc, res.t, res.x[:, :n], res.pose, 5, title=title)


def main(argv=None) -> int:
    """Write the figures of the presets named in argv (default: every planar preset) into docs/img;
    ``--step``: the snapshots of :data:`STEP_MOVES` instead."""
    args = list(sys.argv[1:] if argv is None else argv)
    step = "--step" in args
    names = [a for a in args if a != "--step"] or list(PLANAR_PRESETS)
    for name in names:
        if name.startswith("-") or name not in PLANAR_PRESETS:
            print(f"robot_figure: error: {name!r} is not one of --step, {', '.join(PLANAR_PRESETS)}",
                  file=sys.stderr)
            return 2
    out_dir = Path(__file__).resolve().parents[3] / "docs" / "img"
    for name in names:
        if step:
            out = step_figure(name, out_dir / f"step_{name}.png")
        else:
            out = save_robot_figure(out_dir / f"robot_{name}.png", load_preset(name))
        print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
