"""`pkm study robustness` of a planar description: how its modes move with its parameters, and
what that does to shapers designed on the nominal model (the poles part; no simulation).

At one pose (default: home), with the multi-mode shaper of each family designed on the NOMINAL
modes (the product of one shaper per mode, as pkm_shaper.planning's ``--modes all``):

(a) elasticities: d ln f_i / d ln p and d ln zeta_i / d ln p of every mode i for every parameter p
    (each body's mass and inertia chain by chain, the platform's mass and inertia, each
    actuator's kp and kd), by central differences of +-1 %;
(b) Monte Carlo: n samples of every body's mass and inertia and the platform's (an independent
    factor 1 + u each, u ~ U(-p, +p), numpy ``default_rng(seed)``, drawn at once); per sample the
    modes at the pose (the geometry, so the configuration, is unchanged) and, per family, the
    residual vibration V of the nominal shaper at each of the sample's modes
    (pkm_shaper.sensitivity.residual_vibration), its worst over the modes, and whether every
    mode stays within V <= v_tol;
(c) per family and mode, the band of frequency ratios within +-30 % of the nominal where V <= v_tol
    (on a grid of 0.001; an edge at 0.7 or 1.3 means the band reaches past the grid).

The simulated part (PRE of mean and refined ZV, designed on the nominal model, on perturbed
robots' moves) is :mod:`bringup_scripts.studies.planar_refine` (``pkm study robustness
--refined``). Files in ``out_dir``: ``robustness.json``,
``robustness.md``, ``robustness_samples.csv`` and ``robustness.png``.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from bringup_scripts.files import write_text_atomic
from pkm_msgs_py.planar import PlanarDescription
from pkm_plant.planar_model import PlanarModel

__all__ = ["inertial_parameters", "scaled", "elasticities", "run_planar_robustness", "RATIOS"]

#: Frequency ratios (perturbed / nominal) of the insensitivity bands (c).
RATIOS = np.round(np.arange(0.7, 1.3 + 5e-4, 1e-3), 6)


def inertial_parameters(desc: PlanarDescription) -> list[str]:
    """Names of the perturbed parameters: ``c1.masses[0]``, ``c1.inertias[0]``, ... chain by chain,
    then ``platform.mass``, ``platform.inertia``."""
    out = []
    for c in desc.chains:
        for k in range(len(c.masses)):
            out += [f"{c.name}.masses[{k}]", f"{c.name}.inertias[{k}]"]
    return out + ["platform.mass", "platform.inertia"]


def _all_parameters(desc: PlanarDescription) -> list[str]:
    return inertial_parameters(desc) + [f"control.{g}[{a}]" for g in ("kp", "kd") for a in range(desc.dof)]


def scaled(desc: PlanarDescription, factors: dict[str, float]) -> PlanarDescription:
    """``desc`` with the named parameters (:func:`inertial_parameters`, ``control.kp[a]``,
    ``control.kd[a]``) multiplied by their factors (validated again)."""
    chains = {c.name: {"masses": list(c.masses), "inertias": list(c.inertias)} for c in desc.chains}
    top = {"platform_mass": desc.platform_mass, "platform_inertia": desc.platform_inertia,
           "kp": list(desc.kp), "kd": list(desc.kd)}
    for name, f in factors.items():
        if name == "platform.mass":
            top["platform_mass"] *= f
        elif name == "platform.inertia":
            top["platform_inertia"] *= f
        elif name.startswith("control."):
            key, idx = name[len("control."):].rstrip("]").split("[")
            top[key][int(idx)] *= f
        else:
            chain, rest = name.split(".", 1)
            key, idx = rest.rstrip("]").split("[")
            chains[chain][key][int(idx)] *= f
    new = tuple(dataclasses.replace(c, masses=tuple(chains[c.name]["masses"]),
                                    inertias=tuple(chains[c.name]["inertias"])) for c in desc.chains)
    return desc.replace(chains=new, platform_mass=top["platform_mass"],
                        platform_inertia=top["platform_inertia"], kp=tuple(top["kp"]), kd=tuple(top["kd"]))


def _modes(desc: PlanarDescription, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from pkm_shaper.planar_modal import planar_modes

    ms = planar_modes(PlanarModel(desc), q, shapes=False)
    return np.array([m.omega_n for m in ms]), np.array([m.zeta for m in ms])


def elasticities(desc: PlanarDescription, q, step: float = 0.01) -> dict[str, dict[str, list[float]]]:
    """{parameter: {"f": [d ln f_i / d ln p], "zeta": [...]}} at configuration q (central
    differences of the factors 1 +- step)."""
    out = {}
    for name in _all_parameters(desc):
        wp, zp = _modes(scaled(desc, {name: 1 + step}), q)
        wm, zm = _modes(scaled(desc, {name: 1 - step}), q)
        d = math.log((1 + step) / (1 - step))
        out[name] = {"f": (np.log(wp / wm) / d).tolist(), "zeta": (np.log(zp / zm) / d).tolist()}
    return out


def _nominal_shapers(w: np.ndarray, z: np.ndarray, families: Sequence[str]) -> dict:
    from pkm_shaper.shapers import SHAPERS

    out = {}
    for fam in families:
        seqs = [SHAPERS[fam].function(float(wi), float(zi)) for wi, zi in zip(w, z)]
        multi = seqs[0]
        for s in seqs[1:]:
            multi = multi.convolve(s)
        out[fam] = multi
    return out


def _stats(x: np.ndarray) -> dict:
    return {"min": float(np.min(x)), "median": float(np.median(x)), "p90": float(np.percentile(x, 90)),
            "max": float(np.max(x))}


def run_planar_robustness(desc: PlanarDescription, out_dir, pose: Sequence[float] | None = None,
                          n_runs: int = 1000, seed: int = 0, perturbation: float = 0.1,
                          families: Sequence[str] = ("zv", "zvd", "ei", "ei2", "si"), v_tol: float = 0.05,
                          progress: Callable[[int, int], None] | None = None) -> dict:
    """The study of the module docstring; returns the document written to robustness.json.
    ``pose``: (x, y[, phi]) m, rad (default the home pose); ``progress(done, total)`` before the
    first sample and every 5 % of them."""
    from pkm_shaper.sensitivity import residual_vibration
    from pkm_shaper.shapers import SHAPERS

    for fam in families:
        if fam not in SHAPERS:
            raise ValueError(f"--families: {fam!r} is not one of {', '.join(SHAPERS)}")
    if not 1 <= n_runs <= 1_000_000:
        raise ValueError(f"--runs {n_runs}: expected 1..1000000 samples")
    if not 0 < perturbation < 1:
        raise ValueError(f"--perturbation {perturbation:g}: expected a half-width in (0, 1)")
    t0 = time.perf_counter()
    model = PlanarModel(desc)
    pose = tuple(desc.home) if pose is None else tuple(float(v) for v in pose)
    q = model.ik(pose)
    w0, z0 = _modes(desc, q)
    labels = ("low", "high") if desc.dof == 2 else ("low", "mid", "high")
    el = elasticities(desc, q)
    shapers = _nominal_shapers(w0, z0, families)
    names = inertial_parameters(desc)
    rng = np.random.default_rng(seed)
    factors = 1.0 + rng.uniform(-perturbation, perturbation, size=(n_runs, len(names)))
    if progress:
        progress(0, n_runs)
    W = np.empty((n_runs, desc.dof))
    Z = np.empty((n_runs, desc.dof))
    for k in range(n_runs):
        W[k], Z[k] = _modes(scaled(desc, dict(zip(names, factors[k]))), q)
        if progress and (k + 1 == n_runs or (k + 1) % max(1, n_runs // 20) == 0):
            progress(k + 1, n_runs)
    V = {fam: np.array([[float(residual_vibration(seq, W[k, i], float(Z[k, i]))) for i in range(desc.dof)]
                        for k in range(n_runs)]) for fam, seq in shapers.items()}
    bands = {}
    for fam, seq in shapers.items():
        bands[fam] = {}
        for i, lab in enumerate(labels):
            v = residual_vibration(seq, RATIOS * w0[i], float(z0[i]))
            inside = v <= v_tol
            c = int(np.argmin(np.abs(RATIOS - 1.0)))
            if not inside[c]:
                bands[fam][lab] = None
                continue
            lo = c
            while lo > 0 and inside[lo - 1]:
                lo -= 1
            hi = c
            while hi < len(RATIOS) - 1 and inside[hi + 1]:
                hi += 1
            bands[fam][lab] = [float(RATIOS[lo]), float(RATIOS[hi])]
    rel_f = W / w0 - 1.0
    summary = {fam: {"worst_V": _stats(V[fam].max(axis=1)),
                     "within_v_tol_pct": float(100.0 * np.mean(np.all(V[fam] <= v_tol, axis=1))),
                     "per_mode_V_max": V[fam].max(axis=0).tolist(),
                     "duration_s": float(shapers[fam].times[-1] - shapers[fam].times[0])}
               for fam in families}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"json": str(out_dir / "robustness.json"), "markdown": str(out_dir / "robustness.md"),
             "samples": str(out_dir / "robustness_samples.csv"), "png": str(out_dir / "robustness.png")}
    doc = {
        "robot": desc.name, "kind": "planar", "pose": list(pose), "q": q.tolist(),
        "config": {"n_runs": n_runs, "seed": seed, "perturbation": perturbation, "families": list(families),
                   "v_tol": v_tol, "perturbed": names},
        "nominal_modes": [{"label": lab, "f_hz": float(w / (2 * math.pi)), "omega_n": float(w),
                           "zeta": float(z)} for lab, w, z in zip(labels, w0, z0)],
        "elasticities": el,
        "monte_carlo": {"f_rel_change": {lab: _stats(rel_f[:, i]) for i, lab in enumerate(labels)},
                        "zeta": {lab: _stats(Z[:, i]) for i, lab in enumerate(labels)}},
        "summary": summary, "bands": bands, "files": files,
        "not_done": "simulated moves of the perturbed robots (PRE of mean and refined ZV: --refined)",
    }
    with open(out_dir / "robustness_samples.csv.tmp", "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(names + [f"f_{lab}_hz" for lab in labels] + [f"zeta_{lab}" for lab in labels]
                    + [f"V_{fam}_worst" for fam in families])
        for k in range(n_runs):
            wr.writerow([f"{v:.9g}" for v in factors[k]] + [f"{v / (2 * math.pi):.9g}" for v in W[k]]
                        + [f"{v:.9g}" for v in Z[k]] + [f"{V[fam][k].max():.6g}" for fam in families])
    (out_dir / "robustness_samples.csv.tmp").replace(out_dir / "robustness_samples.csv")
    _plot(Path(files["png"]), desc, labels, rel_f, V, families, perturbation, v_tol)
    doc["wall_s"] = time.perf_counter() - t0
    write_text_atomic(out_dir / "robustness.md", _markdown(doc, labels))
    write_text_atomic(out_dir / "robustness.json", json.dumps(doc, indent=1))
    return doc


def _markdown(doc: dict, labels) -> str:
    c = doc["config"]
    lines = [f"# Robustness of the modes: {doc['robot']} at pose {[round(v, 6) for v in doc['pose']]}", "",
             "Nominal modes: " + ", ".join(f"{m['label']} {m['f_hz']:.4f} Hz, ζ {m['zeta']:.4f}"
                                           for m in doc["nominal_modes"]), "",
             "## Elasticities d ln f / d ln p", "",
             "| parameter | " + " | ".join(f"f {lab}" for lab in labels) + " | "
             + " | ".join(f"ζ {lab}" for lab in labels) + " |",
             "|---|" + "---|" * (2 * len(labels))]
    for name, e in doc["elasticities"].items():
        lines.append(f"| {name} | " + " | ".join(f"{v:+.4f}" for v in e["f"]) + " | "
                     + " | ".join(f"{v:+.4f}" for v in e["zeta"]) + " |")
    p = c["perturbation"]
    lines += ["", f"## Monte Carlo: {c['n_runs']} samples, every mass and inertia x U(1 - {p:g}, 1 + {p:g}), "
              f"seed {c['seed']}", "",
              "| mode | f change min | median | p90 | max |", "|---|---|---|---|---|"]
    for lab, s in doc["monte_carlo"]["f_rel_change"].items():
        cells = [f"{100 * s[k]:+.2f} %" for k in ("min", "median", "p90", "max")]
        lines.append("| " + " | ".join([lab] + cells) + " |")
    lines += ["", f"Multi-mode shapers designed on the nominal modes; V at the sample's modes (worst mode); "
              f"band: frequency ratios with V <= {c['v_tol']:g} (grid 0.7-1.3)", "",
              "| family | duration [s] | V median | p90 | max | samples within V tol | " + " | ".join(
                  f"band {lab}" for lab in labels) + " |", "|---|---|---|---|---|---|" + "---|" * len(labels)]
    for fam, s in doc["summary"].items():
        b = doc["bands"][fam]
        v = s["worst_V"]
        band = ["-" if b[lab] is None else f"{b[lab][0]:.3f}-{b[lab][1]:.3f}" for lab in labels]
        cells = [f"{s['duration_s']:.3f}"] + [f"{v[k]:.4f}" for k in ("median", "p90", "max")]
        lines.append(f"| {fam} | " + " | ".join(cells) + f" | {s['within_v_tol_pct']:.1f} % | "
                     + " | ".join(band) + " |")
    lines += ["", f"Not done here: {doc['not_done']}."]
    return "\n".join(lines) + "\n"


def _plot(path: Path, desc, labels, rel_f, V, families, perturbation, v_tol) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for i, lab in enumerate(labels):
        a.hist(100 * rel_f[:, i], bins=40, alpha=0.55, label=f"{lab} mode")
    a.set(xlabel="f change [%]", ylabel="samples",
          title=f"{desc.name}: modes under ±{100 * perturbation:g} % masses and inertias")
    a.legend()
    b.boxplot([V[f].max(axis=1) for f in families], tick_labels=list(families))
    b.axhline(v_tol, color="r", ls="--", lw=1, label=f"V = {v_tol:g}")
    b.set(ylabel="residual vibration V (worst mode)",
          title="nominal multi-mode shapers at the perturbed modes")
    b.legend()
    fig.tight_layout()
    return save(fig, path, crop=False)
