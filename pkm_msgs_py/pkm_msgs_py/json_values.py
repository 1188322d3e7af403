"""numpy values as JSON: the one ``default=`` hook of every ``json.dumps`` in the workspace
(status key/values, ``--json`` outputs, report and study documents), and strict JSON
without NaN/inf."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["json_default", "finite_or_none"]


def json_default(o: Any) -> Any:
    """``json.dumps(..., default=json_default)``: arrays as lists, numpy scalars as Python
    numbers, a complex number as [real, imag]; anything else raises TypeError."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, complex):
        return [o.real, o.imag]
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def finite_or_none(o: Any) -> Any:
    """A copy of a JSON document with non-finite floats as None (strict JSON has no inf/NaN)."""
    if isinstance(o, dict):
        return {k: finite_or_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [finite_or_none(v) for v in o]
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    return o
