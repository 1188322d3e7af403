"""What every part of a campaign shares: the spec's error, the files of a campaign directory
and the drawn robot. The lowest of the campaign modules (spec, runs, report, the planar moves
import it; it imports none of them)."""

from __future__ import annotations

from pkm_msgs_py.robot import RobotDescription, from_flat

__all__ = ["SpecError", "SPEC_FILE", "NOMINAL_FILE", "plant_of"]

SPEC_FILE = "spec.json"
NOMINAL_FILE = "nominal.yaml"


class SpecError(ValueError):
    """A campaign spec is malformed; the message names the key."""


def plant_of(nominal: RobotDescription, params: dict) -> RobotDescription:
    """The drawn robot: the nominal with the scenario's parameter values."""
    if not params:
        return nominal
    return from_flat({**nominal.to_flat(), **params}, name=f"{nominal.name}-drawn")
