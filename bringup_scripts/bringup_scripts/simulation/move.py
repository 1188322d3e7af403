"""One simulated move, unshaped and shaped, with its metrics: what `pkm simulate` and the
studies run. Pure (no ROS); the graph runs the same cores."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bringup_scripts.simulation.metrics import comparison_metrics, move_metrics
from bringup_scripts.simulation.runner import RunResult, Scenario, run
from pkm_msgs_py.robot import RobotDescription
from pkm_plant.kinematics import inverse_kinematics
from pkm_plant.sensor import SensorSettings
from pkm_plant.singularity import check_configuration
from pkm_shaper.model_based import RefineSettings
from pkm_shaper.planning import ShapedReference, ShaperConfig

__all__ = ["MoveOutcome", "simulate_move", "write_trace", "TRACE_COLUMNS"]

TRACE_COLUMNS = ["t", "theta1", "phi1", "theta2", "phi2", "dtheta1", "dphi1", "dtheta2", "dphi2",
                 "tau1", "tau2", "ref1", "ref2", "x", "y", "lambda1", "lambda2", "residual_m", "energy_J"]


@dataclass
class MoveOutcome:
    shaped: RunResult | None
    unshaped: RunResult
    reference: ShapedReference | None
    result: dict           # the JSON document of `pkm simulate --json`

    @property
    def outcome(self) -> dict:
        """The main run's task-space outcome (bringup_scripts.simulation.metrics.run_outcome)."""
        return self.result["outcome"]

    @property
    def main(self) -> RunResult:
        return self.shaped if self.shaped is not None else self.unshaped


def _final(r: RunResult) -> dict:
    return {"t": float(r.t[-1]), "q": r.q[-1].tolist(), "qd": r.qd[-1].tolist(), "ee": r.ee[-1].tolist()}


def simulate_move(robot: RobotDescription, scenario: Scenario, config: ShaperConfig | None = None,
                  unshaped: RunResult | None = None, common_time: float | None = None, *,
                  plant_robot: RobotDescription | None = None,
                  refine_settings: RefineSettings | None = None,
                  plant_sensor: SensorSettings | None = None) -> MoveOutcome:
    """Run the unshaped step (the baseline) and, if ``config`` shapes, the shaped move.

    robot: the model the shaper designs with; plant_robot: the robot simulated (default the
    same). refine_settings: the budget of the ``refined`` design. plant_sensor: the simulated
    robot's joint sensors (what the sampled controller and shaper read; runner.run).
    Raises the cores' ValueErrors (unreachable or singular start/goal, bad settings).
    """
    plant_robot = plant_robot or robot
    q0 = inverse_kinematics(robot, scenario.start)
    check_configuration(robot, q0, f"start ({scenario.start[0]:.4g}, {scenario.start[1]:.4g})")
    if unshaped is None:
        unshaped = run(plant_robot, scenario, sensor=plant_sensor)
    doc = {"preset": robot.name, "start": list(scenario.start), "goal": list(scenario.goal),
           "duration_s": scenario.duration,
           "control": "continuous" if scenario.control_rate is None else f"{scenario.control_rate:g} Hz",
           "integrator": {"method": scenario.integrator.method, "dt": scenario.integrator.dt}}
    if config is None or not config.shaped:
        doc["shaper"] = {"family": "none", "times_s": [0.0], "amplitudes": [1.0], "poles": []}
        doc["final"] = _final(unshaped)
        doc["metrics"] = move_metrics(unshaped)
        doc["outcome"] = doc["metrics"]["outcome"]
        return MoveOutcome(None, unshaped, None, doc)
    # the shaper holds the start as first measured (with the plant's sensors: its first reading)
    q_hold = unshaped.q_start if unshaped.measured_x is None else unshaped.measured_x[0, :4]
    ref = ShapedReference(robot, config, q_hold, control_rate=scenario.control_rate,
                          refine_settings=refine_settings)
    ref.queue_goal(scenario.goal_time, scenario.goal)
    shaped = run(plant_robot, scenario, ref, sensor=plant_sensor)
    t_s = ref.last_impulse_time()
    shaped.shaper = ref.summary()
    doc["shaper"] = shaped.shaper
    doc["final"] = _final(shaped)
    m = move_metrics(shaped)
    m.update(comparison_metrics(shaped, unshaped, t_s, common_time))
    m["unshaped"] = move_metrics(unshaped)
    doc["metrics"] = m
    doc["outcome"] = m["outcome"]
    return MoveOutcome(shaped, unshaped, ref, doc)


def write_trace(r: RunResult, path: str | Path, rate: float | None = None) -> Path:
    """CSV of a run (columns TRACE_COLUMNS), resampled to ``rate`` Hz if given; atomic."""
    path = Path(path)
    cols = np.column_stack([r.t, r.q, r.qd, r.tau, r.ref, r.ee, r.lam, r.residual, r.energy])
    if rate is not None and abs(rate - r.scenario.trace_rate) > 1e-9:
        step = r.scenario.trace_rate / rate
        # every step-th row is a sample of the new rate only on a uniform grid (no trace_times)
        if abs(step - round(step)) < 1e-9 and step >= 1 and not r.scenario.trace_times:
            cols = cols[:: int(round(step))]
        else:
            tq = np.arange(0.0, r.t[-1] + 1e-12, 1.0 / rate)
            cols = np.column_stack([tq] + [np.interp(tq, r.t, cols[:, k]) for k in range(1, cols.shape[1])])
    from bringup_scripts.files import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRACE_COLUMNS)
        for row in cols:
            w.writerow([f"{v:.17g}" for v in row])
    return path
