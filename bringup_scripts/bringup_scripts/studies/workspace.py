"""What the studies share (the PRE target, the integrator settings, a progress bar; the
trajectories A, B, C are simulation.trajectories') and the workspace studies: `pkm study map`
and `pkm study geometry`.

The other studies have modules of their own (table.py, robustness.py, vs_trajectory.py);
each writes Markdown/CSV/JSON and PNG plots into ``--out``. This module imports no
simulation, so that every study (and the refined design) can use its trajectories."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from bringup_scripts.files import write_text_atomic
from pkm_msgs_py.robot import RobotDescription
from pkm_plant.integrators import IntegratorSettings
from bringup_scripts.simulation.trajectories import TRAJECTORIES

__all__ = ["PRE_TARGET", "STUDY_SETTINGS", "Progress", "run_map", "run_geometry"]

PRE_TARGET = 1.0
# Studies integrate with RK4 at 1e-3 s: < 1e-6 rad from ode3 at 1e-4 s on A, B and C (bench/,
# docs/performance.md) and PRE within 0.002 pp over the whole table; `--reference` switches back.
STUDY_SETTINGS = IntegratorSettings(method="rk4", dt=1e-3)


class Progress:
    """A text progress bar on stderr (quiet when stderr is not a terminal unless forced)."""

    def __init__(self, total: int, label: str, stream=None, width: int = 30):
        self.total, self.label, self.width = max(total, 1), label, width
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()
        self.n = 0
        self._last = -1.0

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.perf_counter()
        if now - self._last < 0.2 and self.n < self.total:
            return
        if (
            not getattr(self.stream, "isatty", lambda: False)()
            and self.n < self.total
            and int(10 * self.n / self.total) == int(10 * (self.n - n) / self.total)
        ):
            return
        self._last = now
        f = self.n / self.total
        bar = "#" * int(f * self.width) + "-" * (self.width - int(f * self.width))
        end = "\r" if getattr(self.stream, "isatty", lambda: False)() else ""
        self.stream.write(f"{end}{self.label} [{bar}] {self.n}/{self.total} {now - self.t0:5.1f} s")
        if self.n >= self.total or not end:
            self.stream.write("\n")
        self.stream.flush()


# ----------------------------------------------------------------------------- map
def _map_rows(robot: RobotDescription, rows: list) -> list[dict]:
    """The campaign engine's task of the map: modes and measures of grid rows (each (n, 2) points)."""
    from pkm_plant.singularity import measures_many
    from pkm_shaper.modal import modes_many

    out = []
    for pts in rows:
        mm = modes_many(robot, pts)
        me = measures_many(robot, mm["q"])
        out.append({"modes": mm, "jacobian_ratio": me["jacobian_ratio"], "parallel_sin": me["parallel_sin"]})
    return out


def run_map(robot: RobotDescription, out_dir: Path, n: int = 200, quiet: bool = False,
            execution=None) -> dict:
    """Modal map (f, zeta of both modes) over the workspace with singularity loci and conditioning.

    The grid's rows are computed on the campaign engine (``execution``: an
    bringup_scripts.studies.engine.Execution, default this process)."""
    import matplotlib.pyplot as plt
    from bringup_scripts.plots import save
    from bringup_scripts.studies.engine import Execution, map_items
    from pkm_shaper.modal import modes_many

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    b = robot.bases
    reach = robot.L1 + robot.L2
    lo = b.min(axis=0) - reach * 0.6
    hi = b.max(axis=0) + reach * 0.6
    xs, ys = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    X, Y = np.meshgrid(xs, ys)
    t0 = time.perf_counter()
    grid = np.stack([X, Y], -1)
    parts = map_items(_map_rows, list(grid), robot, execution or Execution(1)).results
    mm = {k: np.stack([p["modes"][k] for p in parts]) for k in parts[0]["modes"]}
    meas = {k: np.stack([p[k] for p in parts]) for k in ("jacobian_ratio", "parallel_sin")}
    wall = time.perf_counter() - t0
    q = mm["q"]
    s_par = np.sin(q[..., 1] - q[..., 3])
    # serial (type-1) singularities: chain j stretched or folded, |p - b_j| = L1 + L2 or |L1 - L2|.
    # In one working mode sin(theta_j - phi_j) keeps its sign wherever the IK exists, so these
    # loci are the circles that bound chain j's reach, not a contour of the grid.
    phi = np.linspace(0.0, 2 * np.pi, 721)
    serial = [[(b[j] + r * np.column_stack([np.cos(phi), np.sin(phi)])) for r in
               (robot.L1 + robot.L2, abs(robot.L1 - robot.L2)) if r > 1e-12] for j in range(2)]
    fig, axs = plt.subplots(2, 2, figsize=(13, 11))
    panels = [
        ("f_low", "low mode f [Hz]", "viridis"),
        ("f_high", "high mode f [Hz]", "viridis"),
        ("zeta_low", "low mode ζ", "magma"),
        (None, "conditioning σmin/σmax", "cividis"),
    ]
    for ax, (key, title, cmap) in zip(axs.flat, panels):
        data = meas["jacobian_ratio"] if key is None else mm[key]
        im = ax.pcolormesh(X, Y, data, cmap=cmap, shading="auto")
        fig.colorbar(im, ax=ax, shrink=0.85)
        ax.contour(X, Y, s_par, levels=[0], colors="red", linewidths=1.2)
        for j, color in enumerate(("deepskyblue", "orange")):
            for c in serial[j]:
                ax.plot(c[:, 0], c[:, 1], "--", color=color, lw=1.6, dashes=(4, 2))
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]))
        for name, (a, c) in TRAJECTORIES.items():
            ax.plot([a[0], c[0]], [a[1], c[1]], "w-", lw=2.5)
            ax.plot([a[0], c[0]], [a[1], c[1]], "k-", lw=1.2)
            ax.annotate(
                name, c, color="k", fontsize=11, weight="bold", xytext=(4, 4), textcoords="offset points"
            )
        ax.plot(*b.T, "ks", ms=7)
        ax.set(title=title, xlabel="x [m]", ylabel="y [m]", aspect="equal")
    fig.suptitle(
        f"Workspace of working mode {robot.working_mode} (preset {robot.name}): red = parallel "
        "singularity,\ndashed = serial singularities (the chain stretched or folded: the edge of its reach) "
        "of chain 1 (blue) / 2 (orange)"
    )
    png = save(fig, out_dir / "map.png")
    np.savez_compressed(
        out_dir / "map.npz",
        x=xs,
        y=ys,
        **{k: v for k, v in mm.items() if k != "q"},
        jacobian_ratio=meas["jacobian_ratio"],
        parallel_sin=meas["parallel_sin"],
    )
    lines = {}
    from pkm_plant.kinematics import inverse_kinematics_many
    from pkm_plant.singularity import measures_many as mmany

    for name, (a, c) in TRAJECTORIES.items():
        pts = np.asarray(a)[None] + np.linspace(0, 1, 101)[:, None] * (np.asarray(c) - np.asarray(a))[None]
        ml = modes_many(robot, pts)
        qq, _ = inverse_kinematics_many(robot, pts)
        me = mmany(robot, qq)
        lines[name] = {
            "f_low_range": [float(np.nanmin(ml["f_low"])), float(np.nanmax(ml["f_low"]))],
            "f_high_range": [float(np.nanmin(ml["f_high"])), float(np.nanmax(ml["f_high"]))],
            "zeta_low_range": [float(np.nanmin(ml["zeta_low"])), float(np.nanmax(ml["zeta_low"]))],
            "min_jacobian_ratio": float(np.nanmin(me["jacobian_ratio"])),
            "assembly_mode_constant": bool(
                np.all(np.sign(np.sin(qq[:, 1] - qq[:, 3])) == np.sign(np.sin(qq[0, 1] - qq[0, 3])))
            ),
        }
    doc = {"grid": n, "wall_s": wall, "png": str(png), "npz": str(out_dir / "map.npz"), "lines": lines}
    write_text_atomic(out_dir / "map.json", json.dumps(doc, indent=1))
    return doc


# ----------------------------------------------------------------------------- geometry
#: The four working modes (s1, s2) the geometry study sweeps.
WORKING_MODES = [(-1, 1), (1, -1), (1, 1), (-1, -1)]


def _geometry_rows(context: tuple, items: list) -> list[np.ndarray]:
    """The campaign engine's task of the geometry sweep: for each (working mode, L1) item, the
    worst conditioning along A, B, C for every L2 (NaN: unreachable or not a robot)."""
    from pkm_plant.kinematics import inverse_kinematics_many
    from pkm_plant.singularity import measures_many

    robot, ls, lines = context
    out = []
    for mode, L1 in items:
        row = np.full(len(ls), np.nan)
        for j, L2 in enumerate(ls):
            try:
                r = robot.replace(L1=float(L1), L2=float(L2), lc1=float(L1) / 2, lc2=float(L2) / 2,
                                  working_mode=tuple(mode), home=tuple(TRAJECTORIES["B"][0]))
            except ValueError:
                continue
            w = np.inf
            for pts in lines:
                q, ok = inverse_kinematics_many(r, pts)
                if not ok.all():
                    w = np.nan
                    break
                sp = np.sin(q[:, 1] - q[:, 3])
                if not (np.all(sp > 0) or np.all(sp < 0)):
                    w = 0.0
                    break
                w = min(w, float(np.nanmin(measures_many(r, q)["jacobian_ratio"])))
            row[j] = w
        out.append(row)
    return out


def run_geometry(
    robot: RobotDescription, out_dir: Path, n: int = 41, lo: float = 0.5, hi: float = 1.5, execution=None
) -> dict:
    """Sweep L1, L2 in [lo, hi] m and the four working modes: the worst conditioning
    (sigma_min/sigma_max of the platform Jacobian) along the lines of A, B and C, with each
    line required to stay in one assembly mode (sign of sin(phi1 - phi2) constant).

    One (working mode, L1) row a campaign item (``execution``: an
    bringup_scripts.studies.engine.Execution, default this process)."""
    import matplotlib.pyplot as plt
    from bringup_scripts.plots import save
    from bringup_scripts.studies.engine import Execution, map_items

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    s = np.linspace(0.0, 1.0, 101)[:, None]
    lines = [
        np.asarray(a)[None] + s * (np.asarray(b) - np.asarray(a))[None] for a, b in TRAJECTORIES.values()
    ]
    ls = np.linspace(lo, hi, n)
    modes = WORKING_MODES
    t0 = time.perf_counter()
    items = [(mode, float(L1)) for mode in modes for L1 in ls]
    rows = map_items(_geometry_rows, items, (robot, ls, lines), execution or Execution(1)).results
    worst = np.stack(rows).reshape(len(modes), n, n)
    wall = time.perf_counter() - t0
    best = {}
    for mi, mode in enumerate(modes):
        if np.all(np.isnan(worst[mi])):
            continue
        k = np.nanargmax(worst[mi])
        i, j = np.unravel_index(k, worst[mi].shape)
        best[str(mode)] = {
            "L1": float(ls[i]),
            "L2": float(ls[j]),
            "worst_jacobian_ratio": float(worst[mi, i, j]),
        }
    here = {}
    for mi, mode in enumerate(modes):
        i = int(np.argmin(np.abs(ls - robot.L1)))
        j = int(np.argmin(np.abs(ls - robot.L2)))
        here[str(mode)] = None if np.isnan(worst[mi, i, j]) else float(worst[mi, i, j])
    fig, axs = plt.subplots(1, 4, figsize=(20, 5), sharey=True)
    for ax, mode, W in zip(axs, modes, worst):
        im = ax.pcolormesh(ls, ls, W.T, vmin=0, vmax=np.nanmax(worst), cmap="viridis", shading="auto")
        ax.plot(robot.L1, robot.L2, "r*", ms=14, label=f"preset {robot.name}")
        ax.set(title=f"working mode {mode}", xlabel="L1 [m]", ylabel="L2 [m]" if mode == modes[0] else None)
        ax.legend(loc="upper right", fontsize=8)
    fig.colorbar(
        im, ax=axs, shrink=0.9, label="worst σmin/σmax along A, B, C (0: a line changes assembly mode)"
    )
    png = save(fig, out_dir / "geometry.png")
    doc = {
        "grid": n,
        "range_m": [lo, hi],
        "wall_s": wall,
        "best_per_mode": best,
        "preset": here,
        "png": str(png),
    }
    write_text_atomic(out_dir / "geometry.json", json.dumps(doc, indent=1))
    return doc
