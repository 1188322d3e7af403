"""PNG plots a person can read: run responses, comparisons, maps (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_run", "plot_planar_run", "save"]


def save(fig, path: str | Path, crop: bool = True) -> Path:
    """Write a figure atomically (temp file + rename) and close it.

    crop: cut the margins to what is drawn (``bbox_inches="tight"``, one more layout pass);
    False for a figure laid out by ``tight_layout`` already (the same picture, 0.1-0.2 s less)."""
    from bringup_scripts.files import atomic_path

    path = Path(path)
    try:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OSError(f"{path}: cannot create its folder: {exc.strerror or exc}") from None
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, bbox_inches="tight" if crop else None,
                        format=path.suffix.lstrip(".").lower() or "png")
    finally:
        plt.close(fig)
    return path


def plot_run(runs: dict, path: str | Path, title: str = "") -> Path:
    """Joint angles with reference, E path, torques and residual energy of one or more runs.

    runs: label -> RunResult (the first is drawn as the baseline, dashed grey).
    """
    fig, ax = plt.subplots(2, 2, figsize=(12, 8))
    colors = ["0.45", "tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"]
    first = next(iter(runs.values()))
    for i, (label, r) in enumerate(runs.items()):
        c = colors[i % len(colors)]
        ls = "--" if i == 0 and len(runs) > 1 else "-"
        for j, name in enumerate(("θ1", "θ2")):
            ax[0, 0].plot(r.t, r.q[:, 2 * j], ls, color=c, lw=1.2 if j == 0 else 0.9,
                          label=f"{label} {name}")
            # the reference on top of the angles, dotted thick enough to be seen beside them
            ax[0, 0].plot(r.t, r.ref[:, j], color=c, lw=2.0, ls=(0, (1, 1.6)), zorder=3, alpha=0.95,
                          dash_capstyle="round")
        ax[0, 1].plot(r.ee[:, 0], r.ee[:, 1], ls, color=c, lw=1.0, label=label)
        for j in range(2):
            ax[1, 0].plot(r.t, r.tau[:, j], ls, color=c, lw=1.0 if j == 0 else 0.8,
                          label=f"{label} τ{j + 1}")
        ax[1, 1].semilogy(r.t, np.maximum(r.energy, 1e-12), ls, color=c, lw=1.0, label=label)
    ax[0, 0].axhline(first.q_goal[0], color="k", lw=0.5)
    ax[0, 0].axhline(first.q_goal[2], color="k", lw=0.5)
    ax[0, 0].set(xlabel="t [s]", ylabel="angle [rad]", title="actuated joints (dotted: reference)")
    ax[0, 1].plot(*first.start, "go", label="start")
    ax[0, 1].plot(*first.goal, "r*", ms=12, label="goal")
    ax[0, 1].set(xlabel="x [m]", ylabel="y [m]", title="path of E")
    ax[0, 1].axis("equal")
    ax[1, 0].set(xlabel="t [s]", ylabel="torque [N m]", title="actuator torques")
    ax[1, 1].set(xlabel="t [s]", ylabel="E [J]", title="residual energy about the goal")
    for a in ax.flat:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save(fig, path, crop=False)


def plot_planar_run(runs: dict, path: str | Path, title: str = "") -> Path:
    """A planar robot's run(s): platform position (x, y against t, and the path), its angle phi
    (dof 3), the actuated joint values with their reference, the actuator efforts and the residual
    energy. runs: label -> bringup_scripts.simulation.planar_runner.PlanarRunResult (the first
    is the baseline, dashed grey)."""
    fig, ax = plt.subplots(2, 3, figsize=(15, 8))
    colors = ["0.45", "tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"]
    first = next(iter(runs.values()))
    names = first.model.desc.actuated_names
    for i, (label, r) in enumerate(runs.items()):
        c = colors[i % len(colors)]
        ls = "--" if i == 0 and len(runs) > 1 else "-"
        ax[0, 0].plot(r.t, r.pose[:, 0], ls, color=c, lw=1.1, label=f"{label} x")
        ax[0, 0].plot(r.t, r.pose[:, 1], ls, color=c, lw=0.8, alpha=0.7, label=f"{label} y")
        ax[0, 1].plot(r.pose[:, 0], r.pose[:, 1], ls, color=c, lw=1.0, label=label)
        if r.model.dof == 3:
            ax[0, 2].plot(r.t, np.degrees(r.pose[:, 2]), ls, color=c, lw=1.0, label=label)
        for j, name in enumerate(names):
            ax[1, 0].plot(r.t, r.qa[:, j], ls, color=c, lw=1.0, label=f"{label} {name}")
            ax[1, 0].plot(r.t, r.ref[:, j], color=c, lw=1.6, ls=(0, (1, 1.6)), alpha=0.9)
            ax[1, 1].plot(r.t, r.efforts[:, j], ls, color=c, lw=0.9, label=f"{label} {name}")
        ax[1, 2].semilogy(r.t, np.maximum(r.energy, 1e-12), ls, color=c, lw=1.0, label=label)
    for k in range(2):
        ax[0, 0].axhline(first.goal[k], color="k", lw=0.5)
    ax[0, 0].set(xlabel="t [s]", ylabel="[m]", title="platform position")
    ax[0, 1].plot(first.start[0], first.start[1], "go", label="start")
    ax[0, 1].plot(first.goal[0], first.goal[1], "r*", ms=12, label="goal")
    ax[0, 1].set(xlabel="x [m]", ylabel="y [m]", title="path of the platform")
    ax[0, 1].axis("equal")
    if first.model.dof == 3:
        ax[0, 2].axhline(np.degrees(first.goal[2]), color="k", lw=0.5)
        ax[0, 2].set(xlabel="t [s]", ylabel="φ [deg]", title="platform angle")
    else:
        ax[0, 2].set_axis_off()
    ax[1, 0].set(xlabel="t [s]", ylabel="[rad] or [m]", title="actuated joints (dotted: reference)")
    ax[1, 1].set(xlabel="t [s]", ylabel="[N m] or [N]", title="actuator efforts")
    ax[1, 2].set(xlabel="t [s]", ylabel="E [J]", title="residual energy about the goal")
    for a in ax.flat:
        if a.axison:
            a.grid(alpha=0.3)
            a.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save(fig, path, crop=False)
