"""`pkm study ...`: the paper's studies reproduced and extended (table, map, robustness,
shaping against a jerk-limited trajectory). Each writes Markdown/CSV/JSON and PNG plots
into ``--out`` and prints where they are."""

from __future__ import annotations

import csv
import itertools
import json
import math
import multiprocessing as mp
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bringup_scripts.analysis.simulation import simulate_move
from bringup_scripts.runner import Scenario, run
from pkm_msgs_py.robot import RobotDescription
from pkm_plant.integrators import IntegratorSettings
from pkm_shaper.planning import DESIGNS, MODE_SETS, ShapedReference, ShaperConfig
from pkm_shaper.shapers import SHAPERS

__all__ = ["TRAJECTORIES", "run_table", "run_map", "run_geometry", "design_label", "Progress"]

TRAJECTORIES = {
    "A": ((0.5, 0.5), (0.5, 0.6)),
    "B": ((0.6, 1.15), (0.7, 1.15)),
    "C": ((0.2, 0.6), (0.5, 1.15)),
}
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


# ----------------------------------------------------------------------------- table
def _table_task(job):
    robot, settings, move, cfg, duration, common_time = job
    start, goal = TRAJECTORIES[move]
    sc = Scenario(start, goal, duration, integrator=settings)
    unshaped = _table_task.cache.get((move, duration))
    if unshaped is None:
        unshaped = run(robot, sc)
        _table_task.cache[(move, duration)] = unshaped
    t0 = time.perf_counter()
    try:
        out = simulate_move(robot, sc, cfg, unshaped=unshaped, common_time=common_time)
    except ValueError as exc:
        return {
            "move": move,
            "family": cfg.family,
            "modes": cfg.modes,
            "design": cfg.design,
            "profile": cfg.profile,
            "error": str(exc),
        }
    m = out.result["metrics"]
    return {
        "move": move,
        "family": cfg.family,
        "modes": cfg.modes,
        "design": cfg.design,
        "profile": cfg.profile,
        "n_impulses": len(out.result["shaper"]["times_s"]),
        "delay_s": m["shaper_duration_s"],
        "overshoot_pct": m["overshoot_pct"],
        "peak_torque_ratio": m["peak_torque_ratio"],
        "settling_time_s": m["settling_time_s"],
        "settling_reduction_pct": m["settling_time_reduction_pct"],
        "pre_pct": m["pre_pct"],
        "prv_pct": m["prv_pct"],
        "energy_common_J": m["energy_at_common_time_J"],
        "wall_s": time.perf_counter() - t0,
    }


_table_task.cache = {}


def _baseline(robot, settings, move, duration, common_time):
    start, goal = TRAJECTORIES[move]
    r = run(robot, Scenario(start, goal, duration, integrator=settings))
    from bringup_scripts.analysis.metrics import move_metrics, value_at

    m = move_metrics(r)
    return {
        "move": move,
        "family": "none",
        "modes": "-",
        "design": "-",
        "profile": "step",
        "n_impulses": 1,
        "delay_s": 0.0,
        "overshoot_pct": m["overshoot_pct"],
        "peak_torque_ratio": [1.0, 1.0],
        "settling_time_s": m["settling_time_s"],
        "settling_reduction_pct": 0.0,
        "pre_pct": 100.0,
        "prv_pct": 100.0,
        "energy_common_J": value_at(r.t, r.energy, common_time),
        "peak_torque": m["peak_torque"],
        "crossings": len(m["singularity_crossings"]),
    }


def _durations(robot, move, configs):
    """Shaper durations of the static designs (scheduled: its initial design), for T_c."""
    from pkm_plant.kinematics import inverse_kinematics

    start, goal = TRAJECTORIES[move]
    q0 = inverse_kinematics(robot, start)
    out = []
    for cfg in configs:
        c = cfg if cfg.design not in ("scheduled", "refined") else replace(cfg, design="initial")
        try:
            ref = ShapedReference(robot, c, q0)
            ref.add_goal(0.0, goal)
            out.append(ref.last_impulse_time())
        except ValueError:
            out.append(0.0)
    return out


def run_table(
    robot: RobotDescription,
    out_dir: Path,
    moves=("A", "B", "C"),
    families=None,
    designs=DESIGNS,
    modes=MODE_SETS,
    profiles=("step",),
    settings: IntegratorSettings | None = None,
    workers: int = 2,
    plots: bool = True,
    quiet: bool = False,
    refined: bool = True,
) -> dict:
    """Every design x modes x family (x profile) on each move, plus the unshaped baseline."""
    settings = settings or STUDY_SETTINGS
    families = families or tuple(SHAPERS)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    # SI re-solved at every impulse (scheduled) costs ~1 s per impulse and is not what SI is for:
    # it is a static design over a band (see the swept design), so that pair is left out.
    configs = [
        ShaperConfig(f, m, d, p)
        for f, m, d, p in itertools.product(families, modes, designs, profiles)
        if not (f == "si" and d == "scheduled")
    ]
    # the refined design (mean ZV adjusted on the nonlinear model, analysis/refine.py) on each move
    if "zv" in families and "all" in modes and "step" in profiles and refined:
        configs.append(ShaperConfig("zv", "all", "refined", "step"))
    # costly jobs first, so that two workers finish together
    configs.sort(
        key=lambda c: (c.design != "refined", c.design != "scheduled", c.family not in ("si", "ei3", "ei2"))
    )
    jobs, meta = [], {}
    for mv in moves:
        durs = _durations(robot, mv, configs)
        t_c = max(durs)
        duration = max(6.0, math.ceil(t_c * 1.1 + 2.0))
        meta[mv] = {"common_time_s": t_c, "duration_s": duration}
        jobs += [(robot, settings, mv, cfg, duration, t_c) for cfg in configs]
    bar = Progress(len(jobs), "study table", stream=open("/dev/null", "w") if quiet else None)
    rows = []
    t0 = time.perf_counter()
    if workers > 1:
        ctx = mp.get_context("fork")
        with ctx.Pool(workers) as pool:
            for r in pool.imap_unordered(_table_task, jobs, chunksize=4):
                rows.append(r)
                bar.update()
    else:
        for j in jobs:
            rows.append(_table_task(j))
            bar.update()
    wall = time.perf_counter() - t0
    for mv in moves:
        rows.append(_baseline(robot, settings, mv, meta[mv]["duration_s"], meta[mv]["common_time_s"]))
    key = {f: i for i, f in enumerate(("none",) + tuple(families))}
    rows.sort(key=lambda r: (r["move"], key.get(r["family"], 99), r["modes"], r["design"], r["profile"]))
    summary = _summarise(rows, moves, meta)
    doc = {
        "preset": robot.name,
        "integrator": {"method": settings.method, "dt": settings.dt},
        "runs": len(jobs) + len(moves),
        "wall_s": wall,
        "moves": meta,
        "summary": summary,
        "rows": rows,
    }
    (out_dir / "table.json").write_text(json.dumps(doc, indent=1))
    _write_csv(rows, out_dir / "table.csv")
    (out_dir / "table.md").write_text(_markdown(doc))
    if plots:
        doc["plots"] = [str(p) for p in _response_plots(robot, settings, moves, out_dir)]
    return doc


def _ok(v):
    return v is not None and isinstance(v, (int, float)) and math.isfinite(v)


def _summarise(rows, moves, meta):
    out = {}
    for mv in moves:
        rs = [r for r in rows if r["move"] == mv and "error" not in r and r["family"] != "none"]
        base = next(r for r in rows if r["move"] == mv and r["family"] == "none")
        mean_zv = next(
            (
                r
                for r in rs
                if (r["family"], r["modes"], r["design"], r["profile"]) == ("zv", "all", "mean", "step")
            ),
            None,
        )
        ranked = sorted((r for r in rs if _ok(r["energy_common_J"])), key=lambda r: r["energy_common_J"])
        meets = [
            r
            for r in rs
            if _ok(r["pre_pct"])
            and r["pre_pct"] <= PRE_TARGET
            and mean_zv is not None
            and r["energy_common_J"] < mean_zv["energy_common_J"]
        ]
        best = min(meets, key=lambda r: r["delay_s"]) if meets else None
        lowest_pre = min((r for r in rs if _ok(r["pre_pct"])), key=lambda r: r["pre_pct"])
        out[mv] = {
            "common_time_s": meta[mv]["common_time_s"],
            "unshaped": base,
            "mean_zv": mean_zv,
            "best_by_common_energy": ranked[:10],
            "target_met": best is not None,
            "best_meeting_target": best,
            "lowest_pre": lowest_pre,
        }
    return out


def design_label(r: dict) -> str:
    """family/modes/design[/profile] of a table row."""
    return f"{r['family']}/{r['modes']}/{r['design']}" + (
        "" if r["profile"] == "step" else f"/{r['profile']}"
    )


def _row_md(r):
    f = lambda v, nd=2: "—" if not _ok(v) else f"{v:.{nd}f}"  # noqa: E731
    ov = ", ".join(f(v, 1) for v in r["overshoot_pct"])
    tq = ", ".join(f(v * 100, 0) for v in r["peak_torque_ratio"])
    return (
        f"| {design_label(r)} | {ov} | {tq} | {f(r['settling_time_s'])} | "
        f"{f(r['settling_reduction_pct'], 0)} | "
        f"{f(r['pre_pct'])} | {f(r['prv_pct'], 1)} | {r['energy_common_J']:.2e} | {f(r['delay_s'], 3)} |"
    )


HEADER = (
    "| design | Mp θ1, θ2 [%] | τ peak / unshaped [%] | Ts [s] | Ts reduction [%] | PRE [%] | PRV [%] "
    "| E(T_c) [J] | delay [s] |\n|---|---|---|---|---|---|---|---|---|"
)


def _markdown(doc) -> str:
    lines = [
        f"# Shaper study (preset `{doc['preset']}`, {doc['integrator']['method']} dt = "
        f"{doc['integrator']['dt']:g} s, continuous PD)",
        "",
        f"{doc['runs']} runs in {doc['wall_s']:.1f} s. PRE = 100 E_shaped(t_s)/E_unshaped(t_s) at each "
        "design's own end t_s; E(T_c) = residual energy at one common time T_c (the end of the longest "
        "design) ranks designs of different length. Delay = time the shaper adds.",
        "",
    ]
    for mv, s in doc["summary"].items():
        a, b = TRAJECTORIES[mv]
        lines += [
            f"## Trajectory {mv}: {a} → {b} (T_c = {s['common_time_s']:.3f} s)",
            "",
            HEADER,
            _row_md(s["unshaped"]),
        ]
        paper = [
            r
            for r in doc["rows"]
            if r["move"] == mv
            and r["family"] == "zv"
            and r["profile"] == "step"
            and r["design"] in ("initial", "mean", "final")
            and "error" not in r
        ]
        lines += [_row_md(r) for r in paper]
        lines += ["", f"Best ten by E(T_c) on {mv}:", "", HEADER] + [
            _row_md(r) for r in s["best_by_common_energy"]
        ]
        if s["target_met"]:
            r = s["best_meeting_target"]
            lines += [
                "",
                f"**Target met on {mv}:** {design_label(r)} leaves PRE = {r['pre_pct']:.2f} % and "
                f"E(T_c) = {r['energy_common_J']:.2e} J (mean ZV: {s['mean_zv']['energy_common_J']:.2e} J) "
                f"with {r['delay_s']:.3f} s added, the least of the designs that meet it.",
            ]
        else:
            r = s["lowest_pre"]
            lines += [
                "",
                f"**Target not met on {mv}:** the lowest PRE found is {r['pre_pct']:.2f} % "
                f"({design_label(r)}, {r['delay_s']:.3f} s added).",
            ]
        lines.append("")
    errs = [r for r in doc["rows"] if "error" in r]
    if errs:
        lines += ["Designs that could not be made:", ""] + [
            f"- {design_label(r)} on {r['move']}: {r['error']}" for r in errs
        ]
    return "\n".join(lines) + "\n"


def _write_csv(rows, path):
    cols = [
        "move",
        "family",
        "modes",
        "design",
        "profile",
        "n_impulses",
        "delay_s",
        "overshoot1_pct",
        "overshoot2_pct",
        "torque_ratio1",
        "torque_ratio2",
        "settling_time_s",
        "settling_reduction_pct",
        "pre_pct",
        "prv_pct",
        "energy_common_J",
        "error",
    ]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            ov = r.get("overshoot_pct") or [None, None]
            tr = r.get("peak_torque_ratio") or [None, None]
            w.writerow(
                [
                    r["move"],
                    r["family"],
                    r["modes"],
                    r["design"],
                    r["profile"],
                    r.get("n_impulses"),
                    r.get("delay_s"),
                    ov[0],
                    ov[1],
                    tr[0],
                    tr[1],
                    r.get("settling_time_s"),
                    r.get("settling_reduction_pct"),
                    r.get("pre_pct"),
                    r.get("prv_pct"),
                    r.get("energy_common_J"),
                    r.get("error", ""),
                ]
            )


def _response_plots(robot, settings, moves, out_dir):
    """Fig. 6/7-style responses: unshaped against mean ZV on the low, high and both modes."""
    from bringup_scripts.analysis.plots import plot_run

    paths = []
    for mv in moves:
        start, goal = TRAJECTORIES[mv]
        sc = Scenario(start, goal, 6.0, integrator=settings)
        un = run(robot, sc)
        runs = {"unshaped": un}
        for modes in ("low", "high", "all"):
            o = simulate_move(robot, sc, ShaperConfig("zv", modes, "mean"), unshaped=un)
            runs[f"mean ZV {modes}"] = o.shaped
        paths.append(
            plot_run(
                runs,
                out_dir / f"response_{mv}.png",
                title=f"Trajectory {mv}: {start} → {goal}, mean-value ZV shapers",
            )
        )
    return paths


# ----------------------------------------------------------------------------- map
def run_map(robot: RobotDescription, out_dir: Path, n: int = 200, quiet: bool = False) -> dict:
    """Modal map (f, zeta of both modes) over the workspace with singularity loci and conditioning."""
    import matplotlib.pyplot as plt
    from bringup_scripts.analysis.plots import save
    from pkm_plant.singularity import measures_many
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
    mm = modes_many(robot, np.stack([X, Y], -1))
    meas = measures_many(robot, mm["q"])
    wall = time.perf_counter() - t0
    q = mm["q"]
    s_par = np.sin(q[..., 1] - q[..., 3])
    s1, s2 = np.sin(q[..., 0] - q[..., 1]), np.sin(q[..., 2] - q[..., 3])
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
        ax.contour(X, Y, s1, levels=[0], colors="white", linewidths=0.8, linestyles="--")
        ax.contour(X, Y, s2, levels=[0], colors="orange", linewidths=0.8, linestyles="--")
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
        "singularity, dashed = serial singularities of chain 1 (white) / 2 (orange)"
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
    (out_dir / "map.json").write_text(json.dumps(doc, indent=1))
    return doc


# ----------------------------------------------------------------------------- geometry
def run_geometry(
    robot: RobotDescription, out_dir: Path, n: int = 41, lo: float = 0.5, hi: float = 1.5
) -> dict:
    """Sweep L1, L2 in [lo, hi] m and the four working modes: the worst conditioning
    (sigma_min/sigma_max of the platform Jacobian) along the lines of A, B and C, with each
    line required to stay in one assembly mode (sign of sin(phi1 - phi2) constant)."""
    import matplotlib.pyplot as plt
    from bringup_scripts.analysis.plots import save
    from pkm_plant.kinematics import inverse_kinematics_many
    from pkm_plant.singularity import measures_many

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    s = np.linspace(0.0, 1.0, 101)[:, None]
    lines = [
        np.asarray(a)[None] + s * (np.asarray(b) - np.asarray(a))[None] for a, b in TRAJECTORIES.values()
    ]
    ls = np.linspace(lo, hi, n)
    modes = [(-1, 1), (1, -1), (1, 1), (-1, -1)]
    worst = np.full((len(modes), n, n), np.nan)
    t0 = time.perf_counter()
    for mi, mode in enumerate(modes):
        for i, L1 in enumerate(ls):
            for j, L2 in enumerate(ls):
                try:
                    r = robot.replace(
                        L1=float(L1),
                        L2=float(L2),
                        lc1=float(L1) / 2,
                        lc2=float(L2) / 2,
                        working_mode=mode,
                        home=tuple(TRAJECTORIES["B"][0]),
                    )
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
                worst[mi, i, j] = w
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
    (out_dir / "geometry.json").write_text(json.dumps(doc, indent=1))
    return doc
