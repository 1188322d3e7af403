"""The shaper's settings: one table of its parameters (:func:`parameters`: typed default, range,
description) and the typed object built from their values (:class:`ShaperSettings`).

The node declares :func:`parameters` (besides the robot description every node declares) and
gives the values to :class:`pkm_shaper.shaper_core.ShaperCore`, which builds its
:class:`ShaperSettings`; the command line (``pkm simulate``) builds the same object from its
options and shows the defaults of :data:`DEFAULTS` in its help. This module imports neither
numpy nor rclpy (the CLI's ``--help`` reads it); the planner's types are imported when the
settings are built.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from pkm_msgs_py.errors import ParameterError
from pkm_msgs_py.param_spec import ParamSpec as P
from pkm_shaper.names import DESIGNS, FAMILIES, MODE_SETS

if TYPE_CHECKING:
    from pkm_msgs_py.robot import RobotDescription
    from pkm_shaper.model_based import RefineSettings
    from pkm_shaper.planning import ShaperConfig

__all__ = ["parameters", "goal_box", "DEFAULTS", "SETTINGS", "ShaperSettings", "describe"]

#: Every parameter but ``shaper.goal_bounds`` (whose default is the robot's reach box).
_TABLE = (
    P("graph.control_rate", 1000.0, "control rate of the graph (Hz)", (1.0, 1e4)),
    P("plant.mode", "lockstep", "stepping of the graph: the design's wall-clock budget "
      "applies in realtime", choices=("lockstep", "realtime")),
    P("shaper.family", "zv", "shaper family", read_only=False, choices=FAMILIES),
    P("shaper.modes", "all", "modes to cancel", read_only=False, choices=MODE_SETS),
    P("shaper.design", "refined", "where the poles come from (refined: the mean design "
      "adjusted on the model from the measured state)", read_only=False, choices=DESIGNS),
    P("shaper.design_max_evaluations", 60, "refined design: predictions per goal at most "
      "(deterministic)", (1, 10000), read_only=False),
    P("shaper.design_budget_ms", 40.0, "refined design: time from the goal to its first "
      "impulse (ms of the graph's time); in realtime also its wall-clock limit",
      (1.0, 2000.0), read_only=False),
    P("shaper.profile", "step", "unshaped reference: step, multistep:N or ramp:T", read_only=False),
    P("shaper.v_tol", 0.05, "tolerable residual vibration of EI and SI", (1e-4, 0.5),
      read_only=False),
    P("shaper.max_goal_rate", 10.0, "goals accepted per second; more are a flood", (0.1, 1000.0)),
    P("shaper.goal_tolerance", 5e-4, "done: E within max(this, 2 % of the move) of the goal (m)",
      (1e-6, 1.0)),
    P("shaper.settle_time", 0.2, "done: E in the goal band for this long (s)", (0.0, 60.0)),
    P("shaper.move_timeout", 10.0, "failed: E not settled this long after the command ended (s)",
      (0.1, 3600.0)),
    P("shaper.check_modes", True, "refuse a goal (mode_change) whose move the model predicts to end "
      "in another assembly or working mode", read_only=False),
    P("shaper.rviz_topics", False, "also take goals from RViz's /clicked_point (Publish Point) and "
      "/goal_pose (2D Goal Pose)"),
)
_BOUNDS = "shaper.goal_bounds"
#: The defaults of every parameter but shaper.goal_bounds, by name.
DEFAULTS: dict[str, Any] = {s.name: s.default for s in _TABLE}
#: Parameters that can change while the graph runs (from the next goal on).
SETTINGS = tuple(s.name for s in _TABLE if not s.read_only)


def goal_box(robot: RobotDescription) -> list[float]:
    """[xmin, ymin, xmax, ymax] (m): the bases' box grown by the reach L1 + L2 (a planar
    description's: its chains' bases grown by the longest chain's lengths, platform attachment
    and finite P travel)."""
    if getattr(robot, "kind", "five_bar") == "planar":
        import math

        def travel(c) -> float:
            return sum(max(abs(lo), abs(hi)) for lo, hi in c.travel
                       if math.isfinite(lo) and math.isfinite(hi))

        reach = max(sum(c.lengths) + math.hypot(*c.attach) + travel(c) for c in robot.chains)
        xs, ys = [c.base[0] for c in robot.chains], [c.base[1] for c in robot.chains]
    else:
        reach = robot.L1 + robot.L2
        xs, ys = robot.bases[:, 0].tolist(), robot.bases[:, 1].tolist()
    return [float(min(xs) - reach), float(min(ys) - reach), float(max(xs) + reach), float(max(ys) + reach)]


def parameters(robot: RobotDescription) -> tuple[P, ...]:
    """The shaper node's parameters, as it declares them (``shaper.goal_bounds`` from the robot)."""
    bounds = P(_BOUNDS, goal_box(robot), "goals outside [xmin, ymin, xmax, ymax] are out of range (m)")
    return (*_TABLE[:-2], bounds, *_TABLE[-2:])


@dataclass(frozen=True)
class ShaperSettings:
    """The shaper's settings, checked, from its parameter values (:meth:`from_values`).

    ``values`` keeps every value by parameter name (a change is checked against them,
    :meth:`changed`); ``config`` is what the planner shapes with, ``refine`` the refined
    design's budget (its wall-clock limit in realtime only, its lead design_budget_ms in both
    modes, so that lockstep and offline agree).
    """

    values: Mapping[str, Any]
    h: float                          # control period (s)
    config: ShaperConfig
    refine: RefineSettings
    max_goal_rate: float              # goals per second
    goal_tolerance: float             # m
    settle_time: float                # s
    move_timeout: float               # s
    goal_bounds: tuple[float, float, float, float]
    check_modes: bool
    rviz_topics: bool

    @classmethod
    def from_values(cls, robot: RobotDescription, values: Mapping[str, Any]) -> ShaperSettings:
        """The settings of ``values`` (parameter name -> value; a missing one takes its default).

        Raises ParameterError naming the parameter and the bad value (an unknown name, a
        wrong type, outside its range, not one of its choices, a profile or bounds that do
        not parse, a design that does not take the profile).
        """
        from pkm_shaper.model_based import RefineSettings
        from pkm_shaper.planning import PlanningError, ShaperConfig, parse_profile
        from pkm_shaper.shapers import SHAPERS

        specs = {s.name: s for s in parameters(robot)}
        unknown = sorted(set(values) - set(specs))
        if unknown:
            raise ParameterError(f"{unknown[0]} = {values[unknown[0]]!r}: not a parameter of the shaper "
                                 f"(its parameters: {', '.join(specs)})")
        v = {name: s.value(values[name]) if name in values else s.default for name, s in specs.items()}
        b = v[_BOUNDS]
        if len(b) != 4 or not (b[0] < b[2] and b[1] < b[3]):
            raise ParameterError(f"{_BOUNDS} = {b}: expected [xmin, ymin, xmax, ymax] with "
                                 "xmin < xmax, ymin < ymax")
        fam = v["shaper.family"]
        try:
            parse_profile(v["shaper.profile"])
            config = ShaperConfig(family=fam, modes=v["shaper.modes"], design=v["shaper.design"],
                                  profile=v["shaper.profile"], options={"v_tol": v["shaper.v_tol"]}
                                  if fam in SHAPERS and SHAPERS[fam].takes_v_tol else {})
        except PlanningError as exc:            # a profile that does not parse, or not for this design
            raise ParameterError(f"shaper.profile: {exc}") from None
        budget = v["shaper.design_budget_ms"]
        refine = RefineSettings(max_evaluations=v["shaper.design_max_evaluations"], lead_s=budget / 1e3,
                                budget_ms=budget if v["plant.mode"] == "realtime" else None)
        return cls(MappingProxyType(v), 1.0 / v["graph.control_rate"], config, refine,
                   v["shaper.max_goal_rate"], v["shaper.goal_tolerance"], v["shaper.settle_time"],
                   v["shaper.move_timeout"], tuple(b), v["shaper.check_modes"], v["shaper.rviz_topics"])

    def changed(self, robot: RobotDescription, changes: Mapping[str, Any]) -> ShaperSettings:
        """These settings with ``changes`` (parameter name -> value), checked as :meth:`from_values`."""
        return self.from_values(robot, {**self.values, **changes})


def describe(c: ShaperConfig) -> str:
    """The node's one line about what it shapes."""
    return f"shaper {c.family}, modes {c.modes}, design {c.design}, profile {c.profile}"
