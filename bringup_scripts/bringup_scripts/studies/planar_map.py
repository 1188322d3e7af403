"""`pkm study map` of a planar description (``robot.kind: planar``): modal maps in slices.

A slice is the platform's (x, y) on an n x n grid at one fixed platform angle (``dof: 3``; a
``dof: 2`` robot has one slice, its point). Per cell: the inverse kinematics in the working mode
(cells out of reach are masked), the modes of the linearised closed loop
(pkm_shaper.planar_modal.modes_grid: f and zeta per mode, sorted by frequency) and the
singularity measures (pkm_plant.planar_model.PlanarModel.measures_many): the type-2 sigma ratio
of the Jacobian A homogenised by the platform radius, det A (its sign the assembly mode) and the
type-1 margin min_i |b_i| (normalised). The figure draws, per slice, the lowest mode's frequency,
its damping and the type-2 ratio, with the loci: the type-2 ratio at ``limits.min_type2_ratio``
(red), det A = 0 (red dashed, the type-2 singularity itself) and the type-1 margin at
``limits.min_type1`` (orange dashed); grey is out of reach.

Files in ``out_dir``: ``map.png``, ``map.npz`` (x, y, phi_deg and every field, shape (slices,
n, n), NaN where masked), ``map.csv`` (one row per cell: phi_deg, x, y, reachable, f and zeta
per mode, the measures; empty where masked) and ``map.json`` (the grid, the box, the slice
angles, per slice what was reachable, the mode ranges and the cells below the limits).
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from bringup_scripts.files import write_text_atomic
from pkm_msgs_py.planar import PlanarDescription
from pkm_plant.planar_model import PlanarModel

__all__ = ["DEFAULT_PHIS_DEG", "DEFAULT_GRID", "map_slice", "auto_box", "run_planar_map", "MEASURES"]

#: Slices of a 3-dof robot when ``--phi`` is not given (deg).
DEFAULT_PHIS_DEG = (-10.0, 0.0, 10.0)
#: Grid points per axis when ``--grid`` is not given (a 100 x 100 slice: ~0.2 s).
DEFAULT_GRID = 100
#: The singularity measures of each cell (PlanarModel.measures_many's keys).
MEASURES = ("A_sigma_ratio", "det_A", "B_min_abs_normalised")


def _poses(model: PlanarModel, X: np.ndarray, Y: np.ndarray, phi: float | None) -> np.ndarray:
    P = np.stack([X, Y] + ([np.full_like(X, phi)] if model.dof == 3 else []), -1)
    return P


def map_slice(model: PlanarModel, X: np.ndarray, Y: np.ndarray, phi: float | None = None) -> dict:
    """Modes and singularity measures over the grid (X, Y) (m) at the platform angle ``phi``
    (rad; None for ``dof: 2``): ``f_<label>``, ``zeta_<label>`` per mode, the :data:`MEASURES`,
    ``reachable`` (bool), each of X's shape (NaN where out of reach or singular)."""
    from pkm_shaper.planar_modal import modes_grid

    mg = modes_grid(model, _poses(model, X, Y, phi))
    q = mg.pop("q")
    reach = np.all(np.isfinite(q), axis=-1)
    me = model.measures_many(q)
    return {**mg, **{k: me[k] for k in MEASURES}, "reachable": reach}


def auto_box(model: PlanarModel, phis: Sequence[float | None], n: int = 81) -> tuple[float, ...]:
    """(x0, x1, y0, y1) m: the bounding box of the poses reachable at any of ``phis`` (rad), from a
    coarse n x n search around the bases, one coarse cell of margin. ValueError if none is."""
    d = model.desc
    bases = np.array([c.base for c in d.chains], float)
    centre = bases.mean(axis=0)
    spread = float(np.max(np.linalg.norm(bases - centre, axis=1)))
    reach = 0.0
    for c in d.chains:
        travel = [abs(v) for tr in c.travel for v in tr if math.isfinite(v)]
        reach = max(reach, sum(abs(v) for v in c.lengths) + max(travel, default=0.0))
    half = spread + reach + (d.platform_radius if d.dof == 3 else 0.0)
    half = half if half > 0 else 1.0
    xs = np.linspace(centre[0] - half, centre[0] + half, n)
    ys = np.linspace(centre[1] - half, centre[1] + half, n)
    X, Y = np.meshgrid(xs, ys)
    any_ok = np.zeros(X.shape, bool)
    for phi in phis:
        _, ok = model.ik_many(_poses(model, X, Y, phi))
        any_ok |= ok
    if not any_ok.any():
        angles = ", ".join("-" if p is None else f"{math.degrees(p):g}" for p in phis)
        raise ValueError(f"robot {d.name!r}: no pose within {half:.3g} m of the bases' centre is "
                         f"reachable at phi = {angles} deg")
    iy, ix = np.nonzero(any_ok)
    step = xs[1] - xs[0]
    return (float(xs[ix.min()] - step), float(xs[ix.max()] + step),
            float(ys[iy.min()] - step), float(ys[iy.max()] + step))


def run_planar_map(desc: PlanarDescription, out_dir: Path, n: int = DEFAULT_GRID,
                   phis_deg: Sequence[float] | None = None, box: Sequence[float] | None = None,
                   progress: Callable[[int, int], None] | None = None, plot: bool = True) -> dict:
    """Modal map slices of ``desc`` into ``out_dir`` (see the module docstring); returns the
    document written to map.json. ``phis_deg``: the slices' platform angles (deg; default
    :data:`DEFAULT_PHIS_DEG`; must be None for ``dof: 2``); ``box``: (x0, x1, y0, y1) m
    (default :func:`auto_box`); ``progress(done, total)`` before the first slice and after each.
    ``wall_s`` (per slice and in all) is the time of the slices, the kernels loaded."""
    model = PlanarModel(desc)
    if desc.dof == 2:
        if phis_deg:
            angles = " ".join(f"{p:g}" for p in phis_deg)
            raise ValueError(f"--phi {angles}: robot {desc.name!r} has dof 2 (a platform point), no "
                             "platform angle to slice at")
        phis: list[float | None] = [None]
    else:
        given = [float(p) for p in (phis_deg if phis_deg else DEFAULT_PHIS_DEG)]
        phis = [math.radians(p) for p in given]
    if box is None:
        box = auto_box(model, phis)
    x0, x1, y0, y1 = (float(v) for v in box)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"box {list(box)}: expected x0 < x1 and y0 < y1 (m)")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    xs, ys = np.linspace(x0, x1, n), np.linspace(y0, y1, n)
    X, Y = np.meshgrid(xs, ys)
    slices, walls = [], []
    map_slice(model, X[:2, :2], Y[:2, :2], phis[0])      # load (or compile) the kernels: not a slice's time
    if progress:
        progress(0, len(phis))
    for i, phi in enumerate(phis):
        t0 = time.perf_counter()
        slices.append(map_slice(model, X, Y, phi))
        walls.append(time.perf_counter() - t0)
        if progress:
            progress(i + 1, len(phis))
    fields = {k: np.stack([s[k] for s in slices]) for k in slices[0]}
    labels = [k[2:] for k in fields if k.startswith("f_")]
    phi_deg: list[float | None] = [None] if desc.dof == 2 else given       # as given, not via radians
    files = {k: str(out_dir / f"map.{k}") for k in ("npz", "csv", "json")}
    np.savez_compressed(out_dir / "map.npz", x=xs, y=ys,
                        phi_deg=np.array([np.nan if p is None else p for p in phi_deg]), **fields)
    _write_csv(out_dir / "map.csv", X, Y, phi_deg, fields, labels)
    summary = []
    for i, p in enumerate(phi_deg):
        s = slices[i]
        reach = s["reachable"]
        good = np.isfinite(s[f"f_{labels[0]}"])

        def rng(key, s=s, good=good):
            v = s[key][good]
            return [float(v.min()), float(v.max())] if v.size else None

        row = {"phi_deg": p, "wall_s": walls[i], "cells": int(reach.size),
               "reachable_cells": int(reach.sum()), "unreachable_cells": int((~reach).sum()),
               "singular_or_overdamped_cells": int((reach & ~good).sum()),
               "type2_below_limit_cells": int(np.sum(s["A_sigma_ratio"] < desc.min_type2_ratio)),
               "type1_below_limit_cells": int(np.sum(s["B_min_abs_normalised"] < desc.min_type1)),
               "det_A_sign_changes": bool(np.nanmax(s["det_A"]) > 0 > np.nanmin(s["det_A"]))
               if reach.any() else False,
               "min_A_sigma_ratio": _nanmin(s["A_sigma_ratio"]),
               "min_B_min_abs_normalised": _nanmin(s["B_min_abs_normalised"])}
        for lab in labels:
            row[f"f_{lab}_range"] = rng(f"f_{lab}")
            row[f"zeta_{lab}_range"] = rng(f"zeta_{lab}")
        summary.append(row)
    if plot:
        files["png"] = str(_plot(out_dir / "map.png", desc, model, X, Y, phi_deg, slices, labels[0]))
    doc = {"robot": desc.name, "kind": "planar", "dof": desc.dof, "grid": n, "box_m": [x0, x1, y0, y1],
           "phis_deg": phi_deg, "modes": labels,
           "limits": {"min_type2_ratio": desc.min_type2_ratio, "min_type1": desc.min_type1},
           "wall_s": float(sum(walls)), "slices": summary, "files": files,
           "png": files.get("png"), "npz": files["npz"]}
    write_text_atomic(out_dir / "map.json", json.dumps(doc, indent=1))
    return doc


def _nanmin(v: np.ndarray) -> float | None:
    fin = v[np.isfinite(v)]
    return float(fin.min()) if fin.size else None


def _write_csv(path: Path, X, Y, phi_deg, fields: dict, labels: list[str]) -> None:
    cols = [c for lab in labels for c in (f"f_{lab}", f"zeta_{lab}")] + list(MEASURES)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["phi_deg", "x", "y", "reachable"] + cols)
        x, y = X.ravel(), Y.ravel()
        for i, p in enumerate(phi_deg):
            data = np.column_stack([fields[c][i].ravel() for c in cols])
            reach = fields["reachable"][i].ravel()
            pd = "" if p is None else f"{p:.9g}"
            for k in range(len(x)):
                w.writerow([pd, f"{x[k]:.9g}", f"{y[k]:.9g}", int(reach[k])]
                           + ["" if not math.isfinite(v) else f"{v:.9g}" for v in data[k]])
    tmp.replace(path)


def _plot(path: Path, desc, model: PlanarModel, X, Y, phi_deg, slices, low: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save

    panels = ((f"f_{low}", f"{low} mode f [Hz]", "viridis"), (f"zeta_{low}", f"{low} mode ζ", "magma"),
              ("A_sigma_ratio", "type-2 σ ratio", "cividis"))
    ns = len(slices)
    fig, axs = plt.subplots(ns, 3, figsize=(13, 3.9 * ns + 0.6), squeeze=False)
    bases = np.array([c.base for c in desc.chains])
    home = desc.home
    for i, s in enumerate(slices):
        for j, (key, title, cmap) in enumerate(panels):
            ax = axs[i, j]
            ax.set_facecolor("0.85")                         # out of reach: the masked background
            data = np.ma.masked_invalid(s[key])
            if data.count():
                im = ax.pcolormesh(X, Y, data, cmap=cmap, shading="auto")
                fig.colorbar(im, ax=ax, shrink=0.85)
            for field, level, color, ls in (("A_sigma_ratio", desc.min_type2_ratio, "red", "-"),
                                            ("det_A", 0.0, "red", "--"),
                                            ("B_min_abs_normalised", desc.min_type1, "orange", "--")):
                v = s[field]
                fin = v[np.isfinite(v)]
                if fin.size and fin.min() < level < fin.max():
                    ax.contour(X, Y, np.ma.masked_invalid(v), levels=[level], colors=color, linewidths=1.3,
                               linestyles=ls)
            ax.plot(*bases.T, "k^", ms=6)
            ax.plot(home[0], home[1], "+", color="C3", ms=9, mew=2)
            angle = "" if phi_deg[i] is None else f", φ = {phi_deg[i]:g}°"
            ax.set(title=f"{title}{angle}", xlabel="x [m]", ylabel="y [m]", aspect="equal",
                   xlim=(X.min(), X.max()), ylim=(Y.min(), Y.max()))
    fig.suptitle(f"{desc.name} ({'-'.join(c.kinds for c in desc.chains)}), working mode "
                 f"{tuple(c.working_mode for c in desc.chains)}: red = type-2 ratio "
                 f"{desc.min_type2_ratio:g}, red dashed = det A = 0 (type-2 singularity),\n"
                 f"orange dashed = type-1 margin {desc.min_type1:g}; grey = out of reach; ▲ bases, + home")
    fig.tight_layout()
    return save(fig, path, crop=False)
