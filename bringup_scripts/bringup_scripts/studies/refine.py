"""Robustness of the model-based (``refined``) design to model error.

The design itself lives in the shaper core (:mod:`pkm_shaper.model_based`; the shaper
node, `pkm simulate --design refined` and the studies share it). Here it is designed on
the NOMINAL model, once per move, and run on robots whose link masses and inertias are
perturbed (the robustness study's seeded sampling), beside mean ZV on the same robots.
"""

from __future__ import annotations

import numpy as np

from bringup_scripts.simulation.metrics import comparison_metrics
from bringup_scripts.simulation.runner import Scenario, SignalReference, run
from pkm_msgs_py.robot import RobotDescription
from pkm_plant.integrators import IntegratorSettings
from pkm_shaper.model_based import RefineSettings
from pkm_shaper.planning import ShapedReference, ShaperConfig
from pkm_shaper.signals import PiecewiseLinear

__all__ = ["refined_monte_carlo", "MC_SETTINGS"]

MC_SETTINGS = IntegratorSettings(method="rk4", dt=1e-3, record_constraint_forces=False)


def _command(robot, sc: Scenario, design: str,
             settings: RefineSettings) -> tuple[PiecewiseLinear, float, dict]:
    """The shaped command designed on ``robot`` (nominal): signal, its end t_s, the design report."""
    from pkm_plant.kinematics import inverse_kinematics

    q0 = inverse_kinematics(robot, sc.start)
    ref = ShapedReference(robot, ShaperConfig("zv", "all", design), q0, control_rate=sc.control_rate,
                          refine_settings=settings)
    ref.add_goal(0.0, sc.goal, np.concatenate([q0, np.zeros(4)]))
    command = ref.command()
    return command, ref.last_impulse_time(), (ref.designs[-1] if ref.designs else {})


def _sample_pre(context: tuple, factors: list) -> list[dict]:
    """The campaign engine's task: PRE of every command on each perturbed robot of a chunk."""
    from bringup_scripts.studies.robustness import perturbed_robot

    robot, sc, commands = context
    out = []
    for f in factors:
        rp = perturbed_robot(robot, f)
        un = run(rp, sc)
        out.append({name: comparison_metrics(run(rp, sc, SignalReference(signal)), un, t_s)["pre_pct"]
                    for name, (signal, t_s, _) in commands.items()})
    return out


def refined_monte_carlo(robot: RobotDescription, move: str = "C", n_runs: int = 200, seed: int = 0,
                        perturbation: float = 0.1, control_rate: float | None = None,
                        settings: RefineSettings | None = None, execution=None) -> dict:
    """PRE of the refined ZV and of mean ZV, both designed on the nominal model, on
    ``n_runs`` robots with m1, m2, J1, J2, mp each off by U(-p, +p) (seeded), on the
    campaign engine (``execution``: a bringup_scripts.studies.engine.Execution, default
    this process)."""
    from bringup_scripts.studies.robustness import sample_factors
    from bringup_scripts.simulation.trajectories import TRAJECTORIES
    from bringup_scripts.studies.engine import Execution, map_items

    start, goal = TRAJECTORIES[move]
    sc = Scenario(start, goal, 4.0, control_rate=control_rate, integrator=MC_SETTINGS)
    settings = settings or RefineSettings()
    commands = {name: _command(robot, sc, design, settings) for name, design in
                (("refined", "refined"), ("mean_zv", "mean"))}
    rows = map_items(_sample_pre, list(sample_factors(n_runs, perturbation, seed)), (robot, sc, commands),
                     execution or Execution(1)).results
    pre = {name: [r[name] for r in rows] for name in commands}
    out = {"move": move, "n_runs": n_runs, "seed": seed, "perturbation": perturbation,
           "control": "continuous" if control_rate is None else f"{control_rate:g} Hz",
           "refinement": commands["refined"][2]}
    for name, v in pre.items():
        v = np.asarray(v, float)
        out[name] = {"median_pre_pct": float(np.median(v)), "p90_pre_pct": float(np.percentile(v, 90)),
                     "max_pre_pct": float(v.max()), "t_s": commands[name][1]}
    return out
