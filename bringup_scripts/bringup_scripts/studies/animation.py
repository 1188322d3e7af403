"""Animations of the mechanism moving: one or more runs (a recording, or the trace CSV of
``pkm simulate --trace``) side by side or overlaid, with the time, the residual energy and the
goal (``pkm animate``, ``pkm simulate --animate``, the demo's GIFs).

:func:`load_run` reads one run into an :class:`AnimatedRun` (the robot, the time, the model's
coordinates, the platform pose, the residual energy, the goal); :func:`animate` writes the
animation: GIF through Pillow, MP4 through ffmpeg where matplotlib finds it (:func:`writer_for`
says why not otherwise). The mechanism is drawn by :func:`bringup_scripts.studies.robot_figure.draw_robot`
from the description, so any planar robot is drawn as its ``robot.kind: planar`` sections say,
and the five-bar as its planar form.
"""

from __future__ import annotations

import csv
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bringup_scripts.studies.robot_figure import as_planar, joint_marks, snapshot_times
from pkm_plant.planar_model import PlanarModel

__all__ = ["AnimatedRun", "AnimationError", "load_run", "run_from_trace", "run_from_recording",
           "run_from_result", "animate", "check_format", "ffmpeg", "frame_times", "LAYOUTS", "FORMATS"]

LAYOUTS = ("side", "overlay")
FORMATS = (".gif", ".mp4")


class AnimationError(ValueError):
    """A run that cannot be animated or an output that cannot be written; the message names it."""


@dataclass
class AnimatedRun:
    """One run to draw. ``q`` (N, n): the coordinates of ``PlanarModel(robot as planar)`` (the
    five-bar's [θ1, φ1, θ2, φ2]); ``path`` (N, 2 | 3) the platform pose (x, y[, phi]);
    ``energy`` (N,) the residual energy about the goal (J) or None; ``goal`` the goal pose."""

    label: str
    robot: object
    t: np.ndarray
    q: np.ndarray
    path: np.ndarray
    energy: np.ndarray | None = None
    goal: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, float)
        self.q = np.asarray(self.q, float)
        self.path = np.asarray(self.path, float)
        n = len(self.t)
        if n < 2 or self.q.shape[0] != n or self.path.shape[0] != n:
            raise AnimationError(f"{self.label}: {n} samples ({self.q.shape[0]} configurations, "
                                 f"{self.path.shape[0]} poses): need two or more, one of each per time")
        if not (np.all(np.isfinite(self.t)) and np.all(np.diff(self.t) > 0)):
            raise AnimationError(f"{self.label}: the times are not finite and increasing")

    @property
    def rest_time(self) -> float:
        """When the platform comes to rest (2 % band of its displacement; the last time if never)."""
        return float(snapshot_times(self.t, self.path, 2)[-1])


def _is_planar(robot) -> bool:
    return getattr(robot, "kind", "five_bar") == "planar"


def _coords_of_joints(robot, joints: np.ndarray) -> np.ndarray:
    """The model's coordinates from every joint's value (the five-bar's joint_states already are)."""
    if not _is_planar(robot):
        return joints
    from bringup_scripts.simulation.planar_runner import coordinates_of_joints

    joints = np.asarray(joints, float)
    return coordinates_of_joints(PlanarModel(robot), joints, np.zeros_like(joints), wrap_phi=True)[0]


def run_from_result(result, label: str, robot=None) -> AnimatedRun:
    """An AnimatedRun of an offline run: the five-bar's runner.RunResult or a planar
    PlanarRunResult (its ``model`` and ``joints``)."""
    if hasattr(result, "model") and hasattr(result, "joints"):
        m = result.model
        q = _coords_of_joints(m.desc, np.asarray(result.joints, float))
        dof = m.dof
        path = np.asarray(result.pose, float)[:, :3 if dof == 3 else 2]
        goal = getattr(result, "goal", None)
        return AnimatedRun(label, m.desc, result.t, q, path, getattr(result, "energy", None),
                           None if goal is None else np.asarray(goal, float)[:path.shape[1]])
    robot = robot if robot is not None else result.robot
    return AnimatedRun(label, robot, result.t, result.q, result.ee, result.energy,
                       np.asarray(result.goal, float))


def run_from_trace(path, robot, label: str | None = None) -> AnimatedRun:
    """An AnimatedRun of a ``pkm simulate --trace`` CSV of ``robot`` (the five-bar's columns
    theta1..phi2, x, y, energy_J, ref1, ref2; a planar robot's every joint by name, x, y[, phi],
    ref_<joint>, energy_J). The goal: the pose of the last reference."""
    path = Path(path)
    label = label or path.stem
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise AnimationError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if len(rows) < 3:
        raise AnimationError(f"{path}: {max(len(rows) - 1, 0)} rows; a trace has a header and two or "
                             "more rows")
    head = rows[0]
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:] if r], float)
    except ValueError as exc:
        raise AnimationError(f"{path}: not a trace of numbers ({exc})") from None
    if data.ndim != 2 or data.shape[1] != len(head):
        raise AnimationError(f"{path}: rows of {data.shape[-1] if data.ndim == 2 else '?'} values under "
                             f"{len(head)} columns")
    col = {name: k for k, name in enumerate(head)}
    desc = as_planar(robot)
    joints = desc.joint_names if _is_planar(robot) else ["theta1", "phi1", "theta2", "phi2"]
    pose_cols = ["x", "y"] + (["phi"] if desc.dof == 3 else [])
    missing = [c for c in ["t", *joints, *pose_cols] if c not in col]
    if missing:
        raise AnimationError(f"{path}: no column {', '.join(missing)}: not a trace of the robot "
                             f"{getattr(robot, 'name', '')!r} (pass its --preset or --params)")
    t = data[:, col["t"]]
    q = _coords_of_joints(robot, data[:, [col[j] for j in joints]])
    pose = data[:, [col[c] for c in pose_cols]]
    energy = data[:, col["energy_J"]] if "energy_J" in col else None
    return AnimatedRun(label, robot, t, q, pose, energy, _goal_of_reference(robot, data, col, q[-1]))


def _goal_of_reference(robot, data, col, q_last) -> np.ndarray | None:
    """The platform pose where the last reference of the actuated joints puts the robot."""
    try:
        if _is_planar(robot):
            m = PlanarModel(robot)
            refs = [f"ref_{a}" for a in robot.actuated_names]
            if not all(r in col for r in refs):
                return None
            q = m.wrap_like(m.fk(np.array([data[-1, col[r]] for r in refs]), q_last), q_last)
            return m.pose(q)[:3 if m.dof == 3 else 2]
        if not all(r in col for r in ("ref1", "ref2")):
            return None
        from pkm_plant.dynamics import platform_position
        from pkm_plant.kinematics import forward_kinematics

        th1, th2 = data[-1, col["ref1"]], data[-1, col["ref2"]]
        qs = [forward_kinematics(robot, th1, th2, a) for a in (1, -1)]     # the assembly mode run in
        q = min(qs, key=lambda c: float(np.abs(c - q_last).max()))
        return np.asarray(platform_position(q, robot.params_array()), float)
    except (ValueError, ArithmeticError):
        return None                      # no pose for that reference: drawn without a goal


def run_from_recording(path, robot=None, label: str | None = None, move: int | None = 0,
                       namespace: str | None = None) -> AnimatedRun:
    """An AnimatedRun of one move of a recording, as ``pkm report`` reads it (the five-bar's
    reports.moves.recorded_run, a planar robot's reports.planar_report.planar_recorded_run: the
    joints, the platform pose, the residual energy and the goal)."""
    from bringup_scripts.reports.moves import recorded_run
    from bringup_scripts.reports.planar_report import planar_recorded_run
    from bringup_scripts.reports.recording import load_recording, robot_of

    path = Path(path)
    rec = load_recording(path, namespace)
    robot = robot_of(rec, robot)
    run = (planar_recorded_run if _is_planar(robot) else recorded_run)(rec, robot, move)
    return run_from_result(run, label or path.name, robot)


def load_run(path, robot=None, label: str | None = None, move: int | None = 0) -> AnimatedRun:
    """A recording (a folder or an .mcap file) or a trace CSV (which needs ``robot``: the paper
    preset if None)."""
    p = Path(path)
    if not p.exists():
        raise AnimationError(f"{p}: no such file or folder")
    if p.suffix.lower() == ".csv":
        if robot is None:
            from pkm_msgs_py.robot import load_preset

            robot = load_preset("paper")
        return run_from_trace(p, robot, label)
    return run_from_recording(p, robot, label, move)


# ----------------------------------------------------------------------------- writing
def ffmpeg() -> str | None:
    """The ffmpeg program matplotlib would use (its ``animation.ffmpeg_path``), if present."""
    import matplotlib

    return shutil.which(matplotlib.rcParams["animation.ffmpeg_path"])


def check_format(out: Path) -> str:
    """``out``'s suffix if this machine can write it: .gif (Pillow), .mp4 (ffmpeg, when present)."""
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise AnimationError(f"{out}: unknown format {out.suffix or '(no suffix)'!r}; "
                             f"expected one of {', '.join(FORMATS)}")
    if suffix == ".mp4" and ffmpeg() is None:
        raise AnimationError(f"{out}: an MP4 needs ffmpeg, which is not installed here (not on PATH); "
                             "write a .gif instead")
    return suffix


def _write_frames(frames, out: Path, fps: float, size: tuple[int, int]) -> None:
    """Encode RGBA frames (arrays (h, w, 4)): a looping GIF with Pillow, an H.264 MP4 by piping
    raw frames to ffmpeg."""
    if out.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(f[..., :3]).quantize(colors=128, method=Image.Quantize.MEDIANCUT)
                  for f in frames]
        images[0].save(out, format="GIF", save_all=True, append_images=images[1:],
                       duration=max(int(round(1000 / fps)), 20), loop=0, optimize=False)
        return
    import subprocess

    w, h = size
    cmd = [ffmpeg(), "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgba", "-s", f"{w}x{h}",
           "-r", f"{fps:g}", "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p",
           "-c:v", "libx264", "-f", "mp4", str(out)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        for f in frames:
            proc.stdin.write(np.ascontiguousarray(f).tobytes())
        proc.stdin.close()
        err = proc.stderr.read().decode(errors="replace").strip()
        if proc.wait(timeout=600) != 0:
            raise AnimationError(f"{out}: ffmpeg failed: {err.splitlines()[-1] if err else proc.returncode}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def frame_times(runs: Sequence[AnimatedRun], fps: float, speed: float = 1.0,
                duration: float | None = None) -> np.ndarray:
    """The run times of the frames: from 0 to ``duration`` (default: the latest rest of the runs
    plus 0.5 s, at most their end) at ``fps`` frames per second of the animation, ``speed`` run
    seconds per animation second."""
    end = min(max(r.t[-1] for r in runs), max(r.rest_time for r in runs) + 0.5) if duration is None \
        else float(duration)
    n = max(int(math.floor(end * fps / speed + 1e-9)) + 1, 2)
    return np.linspace(0.0, end, n)


def _limits(runs: Sequence[AnimatedRun], models, times) -> tuple[tuple[float, float], tuple[float, float]]:
    pts = []
    for r, m in zip(runs, models):
        for ti in times[:: max(len(times) // 40, 1)]:
            k = _index(r, ti)
            chains, plat = m.drawing(r.q[k])
            pts.extend(chains)
            pts.append(plat)
        pts.append(r.path[:, :2])
    a = np.vstack(pts)
    lo, hi = a.min(axis=0), a.max(axis=0)
    pad = 0.08 * float(max(hi - lo)) + 1e-3
    return (lo[0] - pad, hi[0] + pad), (lo[1] - pad, hi[1] + pad)


def _index(r: AnimatedRun, ti: float) -> int:
    return int(min(np.searchsorted(r.t, ti - 1e-12), len(r.t) - 1))


class _MechanismArtists:
    """The artists of one run on a panel (links, joints, rails, platform, path, goal), moved to
    each frame's configuration: no artist is made after the first frame."""

    def __init__(self, ax, run: AnimatedRun, model: PlanarModel, color, platform_color, path_color):
        from matplotlib.patches import Polygon

        self.run, self.model = run, model
        self.desc = as_planar(run.robot)
        chains, plat = model.drawing(run.q[0])
        self.links = [ax.plot([], [], "-", color=color, lw=2.5, solid_capstyle="round")[0] for _ in chains]
        self.revolutes = ax.plot([], [], "o", ms=6, mfc="white", mec="k", ls="none", zorder=3)[0]
        self.prismatics = ax.plot([], [], "s", ms=6, mfc="white", mec="k", ls="none", zorder=3)[0]
        slid = ([model.drawing(q)[0] for q in run.q[:: max(len(run.q) // 50, 1)]]
                if any(c.joints[0] == "P" for c in self.desc.chains) else [])
        for ci, (c, pts) in enumerate(zip(self.desc.chains, chains)):
            ax.plot(*pts[0], marker="^", ms=9, color="k", zorder=2)
            if c.joints[0] == "P":                        # the rail, over the run's whole travel
                u = np.array([math.cos(c.base_angle), math.sin(c.base_angle)])
                s = [float(np.dot(d[ci][1] - np.array(c.base), u)) for d in slid]
                ends = np.array([np.array(c.base) + (min(min(s), 0.0) - 0.15) * u,
                                 np.array(c.base) + (max(s) + 0.15) * u])
                ax.plot(ends[:, 0], ends[:, 1], color="0.6", lw=1, ls="--")
        self.platform = None
        if self.desc.dof == 3:
            self.platform = Polygon(plat, closed=True, fc=platform_color, ec=platform_color, alpha=0.4,
                                    lw=1.5)
            ax.add_patch(self.platform)
        self.path = ax.plot([], [], "-", color=path_color, lw=1.0)[0]
        self.origin = ax.plot([], [], "+", color="C3", ms=9, mew=2, zorder=5)[0]
        if run.goal is not None:
            ax.plot(run.goal[0], run.goal[1], "x", color="k", ms=9, mew=2, zorder=6)
        self.artists = [*self.links, self.revolutes, self.prismatics, self.path, self.origin] + \
            ([self.platform] if self.platform is not None else [])

    def update(self, t: float) -> None:
        r = self.run
        i = _index(r, t)
        chains, plat = self.model.drawing(r.q[i])
        rev, pri = [], []
        for line, c, pts in zip(self.links, self.desc.chains, chains):
            line.set_data(pts[:, 0], pts[:, 1])
            for p, kind in joint_marks(c, pts):
                (pri if kind == "P" else rev).append(p)
        for line, pts in ((self.revolutes, rev), (self.prismatics, pri)):
            a = np.array(pts).reshape(-1, 2)
            line.set_data(a[:, 0], a[:, 1])
        if self.platform is not None:
            self.platform.set_xy(plat)
        self.path.set_data(r.path[:i + 1, 0], r.path[:i + 1, 1])
        self.origin.set_data([r.path[i, 0]], [r.path[i, 1]])


def animate(runs: Sequence[AnimatedRun], out, *, layout: str = "side", fps: float = 20.0, speed: float = 1.0,
            duration: float | None = None, title: str | None = None,
            progress: Callable[[int, int], None] | None = None, dpi: int = 80) -> Path:
    """Write the animation of ``runs`` to ``out`` (.gif or .mp4; atomic: nothing is left behind
    on an error). ``layout``: ``side`` (a panel per run, same limits) or ``overlay`` (one panel,
    a colour per run). Below the mechanism: the residual energy of every run against time
    (log scale) with the current time marked. ``progress(k, n)`` after each frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    if not runs:
        raise AnimationError("no run to animate")
    if layout not in LAYOUTS:
        raise AnimationError(f"layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    for name, v in (("fps", fps), ("speed", speed)):
        if not (math.isfinite(v) and v > 0):
            raise AnimationError(f"{name} = {v!r}: expected a number > 0")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise AnimationError(f"duration = {duration!r}: expected a number of seconds > 0")
    check_format(out)
    if not out.parent.is_dir():
        raise AnimationError(f"{out}: folder {out.parent} does not exist")
    models = [PlanarModel(as_planar(r.robot)) for r in runs]
    times = frame_times(runs, fps, speed, duration)
    xlim, ylim = _limits(runs, models, times)
    panels = len(runs) if layout == "side" else 1
    fig = plt.figure(figsize=(max(3.6 * panels + 0.6, 5.0), 5.2), dpi=dpi)
    grid = fig.add_gridspec(2, panels, height_ratios=(3.2, 1.0), hspace=0.35,
                            left=0.16 if panels == 1 else 0.1)
    axes = [fig.add_subplot(grid[0, k]) for k in range(panels)]
    ax_e = fig.add_subplot(grid[1, :])
    colors = [f"C{k}" for k in range(len(runs))]
    with_energy = [r for r in runs if r.energy is not None and np.any(r.energy > 0)]
    for r, c in zip(runs, colors):
        if r.energy is not None and np.any(r.energy > 0):
            ax_e.semilogy(r.t, np.maximum(r.energy, 1e-12), color=c, lw=1.2, label=r.label)
    if with_energy:
        e_all = np.concatenate([r.energy[r.energy > 0] for r in with_energy])
        ax_e.set_ylim(max(float(np.min(e_all)), float(np.max(e_all)) * 1e-8), float(np.max(e_all)) * 3)
        ax_e.legend(fontsize=7, loc="upper right")
    else:
        ax_e.text(0.5, 0.5, "no residual energy in these runs", ha="center", va="center",
                  transform=ax_e.transAxes, fontsize=8)
    ax_e.set_xlim(0.0, times[-1])
    ax_e.set_xlabel("t (s)")
    ax_e.set_ylabel("residual energy (J)", fontsize=8)
    ax_e.grid(alpha=0.3)
    cursor = ax_e.axvline(0.0, color="k", lw=1)
    if title:
        fig.suptitle(title, fontsize=10)

    artists = [_MechanismArtists(axes[j if layout == "side" else 0], r, m,
                                 colors[j] if layout == "overlay" else "C0",
                                 colors[j] if layout == "overlay" else "C1",
                                 "C3" if layout == "side" else colors[j])
               for j, (r, m) in enumerate(zip(runs, models))]
    for j, (ax, r) in enumerate(zip(axes, runs)):
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        ax.set_xlabel("x (m)", fontsize=8)
        if layout == "side":
            ax.set_title(r.label, fontsize=8)
    if layout == "overlay":
        axes[0].legend([plt.Line2D([], [], color=c, lw=2.5) for c in colors], [r.label for r in runs],
                       fontsize=7, loc="lower right")
    clock = axes[0].text(0.02, 0.97, "", transform=axes[0].transAxes, va="top", fontsize=9,
                         family="monospace")

    moving = [clock, cursor] + [a for m in artists for a in m.artists]
    for a in moving:
        a.set_animated(True)      # drawn per frame over the background, which is drawn once
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)

    def frames():
        for k, ti in enumerate(times):
            for a in artists:
                a.update(ti)
            clock.set_text(f"t = {ti:5.2f} s")
            cursor.set_xdata([ti, ti])
            canvas.restore_region(background)
            for a in moving:
                a.axes.draw_artist(a)
            yield np.array(canvas.buffer_rgba())
            if progress:
                progress(k + 1, len(times))

    tmpdir = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        tmp = tmpdir / out.name
        _write_frames(frames(), tmp, fps, canvas.get_width_height())
        os.replace(tmp, out)
    finally:
        plt.close(fig)
        shutil.rmtree(tmpdir, ignore_errors=True)
    return out
