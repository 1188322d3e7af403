"""One scenario of a user-defined campaign: the unshaped step and every design, one row each.

The runs are :func:`bringup_scripts.simulation.move.simulate_move`'s, the same as
``pkm simulate``'s: the shapers are designed on the nominal robot (or on the drawn one,
``design_model: sampled``) and run on the drawn robot, so each row is reproduced by one
``pkm simulate`` command (:func:`bringup_scripts.studies.campaign_report.reproduce_command`).
"""

from __future__ import annotations

import os
import socket
import time
from dataclasses import dataclass
from typing import Any

from bringup_scripts.studies.campaign_common import NOMINAL_FILE, SPEC_FILE, plant_of
from pkm_msgs_py.robot import RobotDescription

__all__ = ["RunContext", "context_of", "plant_of", "run_scenarios", "scenario_rows",
           "run_campaign", "spec_summary", "estimate_steps", "METRICS", "SPEC_FILE", "NOMINAL_FILE"]

#: Files `pkm campaign run` writes beside the engine's manifest: what the report needs to
#: label the rows and rebuild each one's `pkm simulate` command, and the nominal robot.

#: Metrics of a row (from ``pkm simulate --json``'s metrics), besides its inputs.
METRICS = ("pre_pct", "prv_pct", "t_s", "settling_time_s", "settling_time_reduction_pct", "overshoot_pct",
           "peak_torque", "peak_torque_ratio", "final_error_m", "energy_at_common_time_J")


@dataclass(frozen=True)
class RunContext:
    """What every scenario of a campaign shares (sent to each worker once)."""

    nominal: RobotDescription
    designs: tuple[tuple[str, Any], ...]      # (label, pkm_shaper.planning.ShaperConfig)
    design_model: str
    integrator: str
    dt: float
    duration: float


def context_of(spec) -> RunContext:
    """The RunContext of a :class:`bringup_scripts.studies.campaign_spec.CampaignSpec`."""
    return RunContext(spec.nominal, spec.designs, spec.design_model, spec.integrator, spec.dt, spec.duration)


def scenario_rows(ctx: RunContext, sc: dict) -> list[dict]:
    """The rows of one scenario (see :func:`bringup_scripts.studies.campaign_spec.expand`): one per design."""
    from bringup_scripts.simulation.move import simulate_move
    from bringup_scripts.simulation.runner import Scenario, run
    from pkm_plant.integrators import IntegratorSettings

    if getattr(ctx.nominal, "kind", "five_bar") == "planar":
        from bringup_scripts.studies.planar_campaign import planar_scenario_rows

        return planar_scenario_rows(ctx, sc)
    plant = plant_of(ctx.nominal, sc["params"])
    model = ctx.nominal if ctx.design_model == "nominal" else plant
    inputs = {"scenario": sc["scenario"], "move": sc["move"], "start": sc["start"], "goal": sc["goal"],
              "control_rate": sc["control_rate"], "params": sc["params"]}
    where = f"{socket.gethostname()}:{os.getpid()}"
    scenario = Scenario(tuple(sc["start"]), tuple(sc["goal"]), ctx.duration, control_rate=sc["control_rate"],
                        integrator=IntegratorSettings(method=ctx.integrator, dt=ctx.dt))
    t0 = time.perf_counter()
    try:
        unshaped = run(plant, scenario)
        unshaped_error = None
    except ValueError as exc:
        unshaped, unshaped_error = None, str(exc).splitlines()[0] or type(exc).__name__
    t_unshaped = time.perf_counter() - t0
    rows = []
    for label, cfg in ctx.designs:
        row: dict = {**inputs, "design": label, "error": unshaped_error}
        t0 = time.perf_counter()
        if unshaped is not None:
            try:
                out = simulate_move(model, scenario, cfg, unshaped=unshaped, plant_robot=plant)
                m = out.result["metrics"]
                row.update({k: m.get(k) for k in METRICS})
                row["crossings"] = len(m["singularity_crossings"])
                # where the drawn robot's platform ended: no figure above is a success without it
                row["outcome"], row["outcome_why"] = out.outcome["verdict"], out.outcome["why"]
                row["unshaped_settling_time_s"] = m["unshaped"]["settling_time_s"]
                row["unshaped_overshoot_pct"] = m["unshaped"]["overshoot_pct"]
                row["impulses"] = len(out.result["shaper"]["times_s"])
                ref = out.result["shaper"].get("refinement")
                row["design_status"] = ref.get("status") if isinstance(ref, dict) else None
            except ValueError as exc:
                row["error"] = str(exc).splitlines()[0] or type(exc).__name__
        row["timing"] = {"unshaped_s": t_unshaped, "run_s": time.perf_counter() - t0, "worker": where}
        rows.append(row)
    return rows


def run_scenarios(ctx: RunContext, scenarios: list[dict]) -> list[list[dict]]:
    """The engine's task: the rows of each scenario of a chunk."""
    return [scenario_rows(ctx, sc) for sc in scenarios]


def spec_summary(spec) -> dict:
    """What the report needs of a spec (SPEC_FILE): labels, robot source, design model, timing."""
    planar = {"kind": "planar"} if getattr(spec.nominal, "kind", "five_bar") == "planar" else {}
    return {"name": spec.name, "seed": spec.seed, "scenarios": spec.scenarios, **planar,
            "robot_source": spec.robot_source,
            "design_model": spec.design_model, "designs": [label for label, _ in spec.designs],
            "parameters": [d.key for d in spec.parameters], "integrator": spec.integrator, "dt": spec.dt,
            "duration": spec.duration, "fingerprint": spec.fingerprint, "spec": spec.doc}


def estimate_steps(spec) -> tuple[float, str]:
    """Integrator steps of a campaign (runs x duration / dt; the refined design's predictions aside)."""
    runs = spec.scenarios * (1 + len(spec.designs))
    return runs * spec.duration / spec.dt, (f"{spec.scenarios} scenarios x {1 + len(spec.designs)} runs x "
                                            f"{spec.duration:g} s / dt {spec.dt:g} s")


def run_campaign(spec, out_dir, execution=None, progress=None):
    """Draw and check every scenario of ``spec``, then run them into ``out_dir`` (resumable).

    Returns the engine's CampaignResult (``results``: every row of the directory).
    """
    import json

    from bringup_scripts.params_yaml import robot_params_text
    from bringup_scripts.studies.engine import map_items
    from bringup_scripts.studies.campaign_spec import expand
    from pkm_msgs_py.json_values import finite_or_none

    scenarios = expand(spec)            # every check before any run
    files = {SPEC_FILE: json.dumps(finite_or_none(spec_summary(spec)), indent=1),
             NOMINAL_FILE: robot_params_text(spec.nominal)}
    return map_items(run_scenarios, scenarios, context_of(spec), execution, out_dir=out_dir,
                     fingerprint=spec.fingerprint, description={"campaign": spec.name, "runs": spec.runs},
                     files=files, progress=progress)
