"""Robustness of the shaped move of a planar description (``robot.kind: planar``) to model error:
the simulated part of ``pkm study robustness --refined`` for planar robots.

The five-bar's :mod:`bringup_scripts.studies.refine` for any planar description: mean ZV and the
refined ZV (all modes) are designed ONCE on the NOMINAL model for one move (start at rest), as
``pkm simulate`` designs them, and their commands are played on ``n_runs`` robots whose bodies'
masses and inertias and the platform's are each multiplied by an independent factor
U(1 - p, 1 + p) (numpy ``default_rng(seed)``, drawn at once, the draws of the modes' Monte Carlo
of :mod:`bringup_scripts.studies.planar_robustness`). Per robot: the unshaped step and each
command (:func:`bringup_scripts.simulation.planar_runner.run_planar`), PRE and PRV (of the platform
position) against that robot's unshaped step at the command's end t_s, and where the platform
ended. On the campaign engine.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pkm_msgs_py.planar import PlanarDescription
from pkm_plant.integrators import IntegratorSettings

__all__ = ["planar_refined_monte_carlo", "PLANAR_MC_SETTINGS", "DESIGNS"]

#: The Monte Carlo's integrator (as the five-bar's refined Monte Carlo).
PLANAR_MC_SETTINGS = IntegratorSettings(method="rk4", dt=1e-3)
#: Row name -> design of the ZV (all modes) command.
DESIGNS = {"refined": "refined", "mean_zv": "mean"}


def _command(model, sc, design: str, settings):
    """The shaped command designed on the nominal ``model``: (signal, its end t_s, design report)."""
    from pkm_shaper.planar_planning import PlanarShapedReference
    from pkm_shaper.planning import ShaperConfig

    x0 = model.rest_state(sc.start)
    ref = PlanarShapedReference(model, ShaperConfig("zv", "all", design), x0[:model.n],
                                control_rate=sc.control_rate, refine_settings=settings)
    ref.add_goal(sc.goal_time, sc.goal, x0)
    return ref.command(), ref.last_impulse_time(), (ref.designs[-1] if ref.designs else {})


def _sample_rows(context: tuple, factors: list) -> list[dict]:
    """The campaign engine's task: PRE of every command on each perturbed robot of a chunk."""
    from bringup_scripts.simulation.planar_metrics import planar_comparison_metrics, planar_outcome
    from bringup_scripts.simulation.planar_runner import run_planar
    from bringup_scripts.simulation.runner import SignalReference
    from bringup_scripts.studies.planar_robustness import scaled
    from pkm_plant.planar_model import PlanarModel

    desc, names, sc, commands = context
    out = []
    for f in factors:
        m = PlanarModel(scaled(desc, dict(zip(names, f))))
        un = run_planar(m, sc)
        row = {}
        for name, (signal, t_s, _) in commands.items():
            r = run_planar(m, sc, SignalReference(signal))
            oc = planar_outcome(r)
            cm = planar_comparison_metrics(r, un, t_s)
            row[name] = {"pre_pct": cm["pre_pct"], "prv_pct": cm["prv_pct"], "outcome": oc["verdict"]}
        out.append(row)
    return out


def _stats(v: Sequence[float]) -> dict:
    x = np.asarray([p for p in v if p is not None and math.isfinite(p)], float)
    if x.size == 0:
        return {"median_pre_pct": None, "p90_pre_pct": None, "max_pre_pct": None}
    return {"median_pre_pct": float(np.median(x)), "p90_pre_pct": float(np.percentile(x, 90)),
            "max_pre_pct": float(x.max())}


def planar_refined_monte_carlo(desc: PlanarDescription, start, goal, n_runs: int = 50, seed: int = 0,
                               perturbation: float = 0.1, control_rate: float | None = None,
                               duration: float = 4.0, execution=None) -> dict:
    """The study of the module docstring: {"refined": {...}, "mean_zv": {...}, ...} with the
    PRE percentiles, the nominal PRE and the failed runs of each design; ``start``, ``goal`` poses
    (m, rad); ``execution`` an engine.Execution (default this process)."""
    import time

    from bringup_scripts.simulation.planar_metrics import planar_comparison_metrics
    from bringup_scripts.simulation.planar_runner import PlanarScenario, run_planar
    from bringup_scripts.simulation.runner import SignalReference
    from bringup_scripts.studies.engine import Execution, map_items
    from bringup_scripts.studies.planar_robustness import inertial_parameters
    from bringup_scripts.studies.planar_table import planar_refine_settings
    from pkm_plant.planar_model import PlanarModel

    if not 1 <= n_runs <= 100_000:
        raise ValueError(f"--move-runs {n_runs}: expected 1..100000 perturbed robots")
    if not 0 < perturbation < 1:
        raise ValueError(f"--perturbation {perturbation:g}: expected a half-width in (0, 1)")
    t0 = time.perf_counter()
    model = PlanarModel(desc)
    sc = PlanarScenario(start=tuple(start), goal=tuple(goal), duration=duration, control_rate=control_rate,
                        integrator=PLANAR_MC_SETTINGS)
    nominal_unshaped = run_planar(model, sc)          # a pose out of reach fails here, before any design
    settings = planar_refine_settings()
    commands = {name: _command(model, sc, design, settings) for name, design in DESIGNS.items()}
    names = inertial_parameters(desc)
    rng = np.random.default_rng(seed)
    factors = 1.0 + rng.uniform(-perturbation, perturbation, size=(n_runs, len(names)))
    res = map_items(_sample_rows, factors.tolist(), (desc, names, sc, commands), execution or Execution(1))
    rows = list(res.results)
    out = {"robot": desc.name, "start": list(sc.start), "goal": list(sc.goal), "n_runs": n_runs, "seed": seed,
           "perturbation": perturbation, "perturbed": names, "duration_s": duration,
           "integrator": {"method": PLANAR_MC_SETTINGS.method, "dt": PLANAR_MC_SETTINGS.dt},
           "control": "continuous" if control_rate is None else f"{control_rate:g} Hz",
           "refinement": commands["refined"][2], "execution": res.execution}
    for name, (signal, t_s, _) in commands.items():
        nominal = planar_comparison_metrics(run_planar(model, sc, SignalReference(signal)), nominal_unshaped,
                                            t_s)["pre_pct"]
        kept = [r[name] for r in rows if r[name]["outcome"] != "failed"]
        prv = np.asarray([r["prv_pct"] for r in kept if r["prv_pct"] is not None], float)
        out[name] = {**_stats([r["pre_pct"] for r in kept]), "nominal_pre_pct": nominal, "t_s": t_s,
                     "median_prv_pct": float(np.median(prv)) if prv.size else None,
                     "max_prv_pct": float(prv.max()) if prv.size else None,
                     "failed": sum(r[name]["outcome"] == "failed" for r in rows)}
    out["samples"] = rows
    out["wall_s"] = time.perf_counter() - t0
    return out
