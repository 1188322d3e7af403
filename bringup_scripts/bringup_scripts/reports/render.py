"""A report rendered: the metrics table (Markdown), the report's text, and its PNG plots (joint
angles, the path of E on the workspace map, torques, energy, the shaper's impulses)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bringup_scripts.formatting import fmt
from bringup_scripts.reports.recording import Recording


# ----------------------------------------------------------------------------- text
def _cell(v, nd: int = 3) -> str:
    """A metrics-table cell: formatting.fmt, except that an empty list is '—', a float far
    from 1 (below 10^-nd or from 1e6) is in scientific notation, and anything that is not a
    float (bool, int, str) is printed as it is."""
    if isinstance(v, (list, tuple)):
        return ", ".join(_cell(x, nd) for x in v) if v else "—"
    if not isinstance(v, float):
        return "—" if v is None else str(v)
    if math.isfinite(v) and v != 0 and (abs(v) < 10**-nd or abs(v) >= 1e6):
        return f"{v:.{nd}e}"
    return fmt(v, nd)


ROWS = (
    ("overshoot θ1, θ2 [%]", "overshoot_pct", 2),
    ("settling time (2 %) [s]", "settling_time_s", 3),
    ("peak torque τ1, τ2 [N m]", "peak_torque", 3),
    ("peak torque / unshaped", "peak_torque_ratio", 3),
    ("final error [m]", "final_error_m", 4),
    ("max \\|C(q)\\| [m]", "max_constraint_residual_m", 2),
    ("t_s, end of the shaped command [s]", "t_s", 4),
    ("residual energy at t_s [J]", "energy_shaped_at_t_s_J", 3),
    ("unshaped energy at t_s [J]", "energy_unshaped_at_t_s_J", 3),
    ("PRE [%]", "pre_pct", 3),
    ("PRV [%]", "prv_pct", 2),
    ("settling time reduction [%]", "settling_time_reduction_pct", 1),
    ("shaper duration (delay) [s]", "shaper_duration_s", 4),
)


def metrics_table(columns: dict[str, dict], rows=ROWS) -> str:
    """A Markdown table: one row per metric, one column per run (label -> metrics dict)."""
    head = "| metric | " + " | ".join(columns) + " |"
    lines = [head, "|---|" + "---|" * len(columns)]
    for label, key, nd in rows:
        if not any(key in m for m in columns.values()):
            continue
        lines.append(f"| {label} | " + " | ".join(_cell(m.get(key), nd) for m in columns.values()) + " |")
    crossings = [m.get("singularity_crossings") for m in columns.values()]
    if any(crossings):
        lines.append(
            "| singularity crossings | "
            + " | ".join(
                ", ".join(f"{e['kind']} at {e['t']:.4f} s" for e in c) if c else "none" for c in crossings
            )
            + " |"
        )
    return "\n".join(lines)


def report_markdown(doc: dict) -> str:
    m = doc["metrics"]
    cols = {"this recording": m}
    if isinstance(m.get("unshaped"), dict):
        cols["unshaped baseline"] = m["unshaped"]
    mv = doc["move"]
    sh = doc.get("shaper") or {}
    lines = [
        f"# Report of `{doc['recording']}`",
        "",
        f"{doc['source']} recording, robot `{doc['robot']}`, move {mv['number']} of {mv['count']}: "
        f"E from ({mv['start'][0]:.4g}, {mv['start'][1]:.4g}) "
        f"to ({mv['goal'][0]:.4g}, {mv['goal'][1]:.4g}) m, "
        f"started at t = {mv['t0']:.4f} s (times below from there), {mv['samples']} joint states over "
        f"{mv['duration_s']:.3f} s.",
        "",
    ]
    if sh:
        n = len(sh.get("times_s") or [])
        lines += [
            f"Shaper: {sh.get('family')} / {sh.get('modes')} / {sh.get('design')} / {sh.get('profile')}, "
            f"{n} impulses.",
            "",
        ]
    base = doc.get("baseline")
    lines += [
        metrics_table(cols),
        "",
        "PRE = 100 E_shaped(t_s)/E_unshaped(t_s), PRV = 100 max_{t>=t_s}|p_E - p_goal| shaped / unshaped, "
        "E = ½ q̇ᵀMq̇ + ½ eᵀKp e about the goal (docs/design-notes.md, Metrics)."
        + (f" Baseline: {base}." if base else f" No unshaped baseline: {doc['baseline_missing']}."),
        "",
    ]
    if doc.get("plots"):
        lines += ["Plots:", ""] + [f"- [{Path(p).name}]({Path(p).name})" for p in doc["plots"]]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- plots
def report_plots(rec: Recording, run, base_run, t_s, robot, out: Path, title: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save

    paths = []
    base_c, c = "0.55", ("tab:blue", "tab:orange")

    def mark_ts(ax):
        if t_s is not None:
            ax.axvline(t_s, color="k", lw=0.6, ls=":", label=f"t_s = {t_s:.3f} s")

    fig, axs = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for j, name in enumerate(("θ1", "θ2")):
        axs[0].plot(run.t, run.q[:, 2 * j], color=c[j], lw=1.3, label=name)
        if np.all(np.isfinite(run.ref[:, j])):
            axs[0].plot(run.t, run.ref[:, j], "--", color=c[j], lw=0.9, label=f"{name} shaped reference")
        axs[0].axhline(run.q_goal[2 * j], color=c[j], lw=0.5, alpha=0.6)
        axs[1].plot(run.t, run.q[:, 2 * j + 1], color=c[j], lw=1.1, label=f"φ{j + 1} (passive)")
    if base_run is not None:
        for j in range(2):
            axs[0].plot(
                base_run.t, base_run.q[:, 2 * j], color=base_c, lw=0.8, label="unshaped" if j == 0 else None
            )
    mark_ts(axs[0])
    axs[0].set(ylabel="actuated angle [rad]", title="actuated joints and the reference (thin: goal)")
    axs[1].set(xlabel="t [s]", ylabel="passive angle [rad]", title="passive joints")
    for a in axs:
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="best")
    fig.suptitle(title)
    paths.append(save(fig, out / "joints.png"))

    paths.append(_path_plot(run, base_run, robot, out / "path.png", title))

    fig, ax = plt.subplots(figsize=(10, 4.5))
    for j in range(2):
        ax.plot(run.t, run.tau[:, j], color=c[j], lw=1.0, label=f"τ{j + 1}")
        if base_run is not None:
            ax.plot(
                base_run.t, base_run.tau[:, j], color=base_c, lw=0.7, label="unshaped" if j == 0 else None
            )
    mark_ts(ax)
    ax.set(xlabel="t [s]", ylabel="torque [N m]", title="actuator torques (applied, from joint_states)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(title)
    paths.append(save(fig, out / "torques.png"))

    fig, ax = plt.subplots(figsize=(10, 4.5))
    ax.semilogy(run.t, np.maximum(run.energy, 1e-12), color="tab:blue", lw=1.2, label="this recording")
    if base_run is not None:
        ax.semilogy(base_run.t, np.maximum(base_run.energy, 1e-12), color=base_c, lw=0.9, label="unshaped")
    mark_ts(ax)
    ax.set(xlabel="t [s]", ylabel="E [J]", title="residual energy about the goal, ½ q̇ᵀMq̇ + ½ eᵀKp e")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.suptitle(title)
    paths.append(save(fig, out / "energy.png"))

    p = _shaper_plot(rec, run, out / "shaper.png", title)
    if p is not None:
        paths.append(p)
    return paths


PATH_TITLE = "path of E on the workspace\n(red: parallel singularity, dashed: serial; mechanism at start/end)"


def _map_panel(ax, fig, robot, run, base_run, lo, hi, n: int, colorbar: bool):
    """One panel: conditioning of the working mode, singularity loci, mechanism, path of E."""
    from pkm_msgs_py.markers import mechanism_points
    from pkm_plant.singularity import measures_many
    from pkm_shaper.modal import modes_many

    X, Y = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    q = modes_many(robot, np.stack([X, Y], -1))["q"]
    im = ax.pcolormesh(
        X, Y, measures_many(robot, q)["jacobian_ratio"], cmap="cividis", shading="auto", vmin=0
    )
    if colorbar:
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03, label="conditioning σmin/σmax")
    with np.errstate(invalid="ignore"):
        ax.contour(X, Y, np.sin(q[..., 1] - q[..., 3]), levels=[0], colors="red", linewidths=1.2)
        for k, colour in ((0, "white"), (2, "orange")):
            ax.contour(X, Y, np.sin(q[..., k] - q[..., k + 1]), levels=[0], colors=colour, linewidths=0.8,
                       linestyles="--")  # fmt: skip
    for qq, alpha in ((run.q[0], 0.35), (run.q[-1], 0.85)):
        mp = mechanism_points(robot, qq)
        for j in range(2):
            chain = np.array([mp["bases"][j], mp["elbows"][j], mp["tips"][j]])
            ax.plot(chain[:, 0], chain[:, 1], "-o", color="w", lw=1.5, ms=3, alpha=alpha)
    if base_run is not None:
        ax.plot(base_run.ee[:, 0], base_run.ee[:, 1], color="0.85", lw=1.0, label="unshaped")
    sc = ax.scatter(run.ee[:, 0], run.ee[:, 1], c=run.t, s=3, cmap="plasma", zorder=3)
    ax.plot(*run.start, "go", ms=8, label="start")
    ax.plot(*run.goal, "r*", ms=14, label="goal")
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), aspect="equal", xlabel="x [m]", ylabel="y [m]")
    return sc


def _path_plot(run, base_run, robot, path: Path, title: str) -> Path:
    """The workspace around the mechanism (left) and around the path (right)."""
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save

    fig, (whole, zoom) = plt.subplots(1, 2, figsize=(15, 6.8))
    reach = robot.L1 + robot.L2
    b = robot.bases
    _map_panel(whole, fig, robot, run, base_run, b.min(axis=0) - 0.55 * reach, b.max(axis=0) + 0.55 * reach,
               160, colorbar=False)  # fmt: skip
    whole.set_title("workspace of the working mode, mechanism at start (faint) and end")
    pts = np.concatenate(
        [run.ee, run.start[None], run.goal[None]] + ([base_run.ee] if base_run is not None else [])
    )
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = max(0.05, 0.25 * float(np.max(hi - lo)))
    sc = _map_panel(zoom, fig, robot, run, base_run, lo - pad, hi + pad, 120, colorbar=True)
    fig.colorbar(sc, ax=zoom, orientation="horizontal", fraction=0.05, pad=0.12, label="t [s]")
    zoom.set_title("path of E (colour: time)")
    zoom.legend(fontsize=8, loc="best")
    fig.suptitle(f"{title}\n{PATH_TITLE.splitlines()[1]}")
    fig.tight_layout()
    return save(fig, path)


def _shaper_plot(rec: Recording, run, path: Path, title: str) -> Path | None:
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save

    sh = run.shaper or {}
    statuses = rec.shaper_status
    if not statuses and not sh.get("times_s"):
        return None
    fig, axs = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    series: dict[str, list] = {}
    origin = float(getattr(run, "origin", 0.0))
    if statuses:
        ts = rec.sim_time([s["log_ns"] for s in statuses]) - origin
        for s, ti in zip(statuses, ts):
            for pole in s["values"].get("poles") or []:
                if isinstance(pole, (list, tuple)) and len(pole) >= 3 and pole[1] is not None:
                    series.setdefault(str(pole[0]), []).append((ti, float(pole[1]), float(pole[2])))
    for i, (label, rows) in enumerate(sorted(series.items())):
        a = np.array(rows)
        axs[0].step(a[:, 0], a[:, 1], where="post", marker="o", ms=3, color=f"C{i}", label=f"{label} mode")
        axs[1].step(a[:, 0], a[:, 2], where="post", marker="o", ms=3, color=f"C{i}", label=f"{label} mode")
    axs[0].set(ylabel="f [Hz]", title="poles the shaper designs with (shaper/status, one dot per message)")
    axs[1].set(ylabel="ζ")
    for ax in axs[:2]:
        ax.grid(alpha=0.3)
        if series:
            ax.legend(fontsize=8, loc="best")
    axs = [axs[0], axs[2]]
    if sh.get("times_s"):
        axs[1].stem(sh["times_s"], sh["amplitudes"], basefmt="k-")
        axs[1].set(
            title=f"impulse sequence: {sh.get('family')} / {sh.get('modes')} / {sh.get('design')} "
            f"(Σ A = {sum(sh['amplitudes']):.6f})"
        )
    else:
        axs[1].set(title="no impulse sequence recorded (unshaped)")
    axs[1].set(xlabel="t [s] (from the move's start)", ylabel="amplitude A_i")
    axs[1].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return save(fig, path)
