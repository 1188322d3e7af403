"""One node parameter as data: :class:`ParamSpec` (typed default, description with unit, range,
choices). Importable without rclpy or numpy, so that a command line can show a node's defaults
in its ``--help`` (pkm_msgs_py.convert.declare_parameters declares specs on a node)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pkm_msgs_py.errors import ParameterError

__all__ = ["ParamSpec"]


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter: typed default, description (with unit), range, read-only flag.

    ``range`` (lo, hi) becomes a FloatingPointRange (float default) or IntegerRange (int
    default), so rclpy itself rejects values outside it; ``choices`` (strings) is checked
    here at declaration and by the node's set-parameters callback at run time;
    :meth:`value` checks all of it without a node.
    """

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None = None
    read_only: bool = True
    choices: tuple[str, ...] | None = None

    def descriptor(self):
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
        d = ParameterDescriptor(name=self.name, read_only=self.read_only,
                                description=self.description + (
                                    f" (one of: {', '.join(self.choices)})" if self.choices else ""))
        if self.range is not None:
            lo, hi = self.range
            if isinstance(self.default, bool) or not isinstance(self.default, (int, float)):
                raise TypeError(f"{self.name}: a range needs a numeric default")
            if isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
            else:
                d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi))]
        return d

    def check(self, value) -> None:
        """ParameterError if a string value is not one of the choices."""
        if self.choices is not None and value not in self.choices:
            raise ParameterError(f"{self.name} = {value!r}: expected one of {', '.join(self.choices)}")

    def value(self, value) -> Any:
        """``value`` as this parameter takes it, checked as rclpy and :meth:`check` would
        (the default's type, an integer where a float is declared taken as that float, the
        range, the choices); ParameterError names the parameter and the value."""
        d = self.default
        if isinstance(d, bool):
            ok = isinstance(value, bool)
        elif isinstance(d, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(d, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            value = float(value) if ok else value
        elif isinstance(d, str):
            ok = isinstance(value, str)
        else:                                  # a list of numbers (rclpy may give an array)
            ok = hasattr(value, "__iter__") and not isinstance(value, (str, bytes, dict)) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            value = [float(v) for v in value] if ok else value
        if not ok:
            raise ParameterError(f"{self.name} = {value!r}: expected a {type(d).__name__} "
                                 f"({self.description})")
        if self.range is not None:
            lo, hi = self.range
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ParameterError(f"{self.name} = {value!r}: outside [{lo:g}, {hi:g}] "
                                     f"({self.description})")
        self.check(value)
        return value
