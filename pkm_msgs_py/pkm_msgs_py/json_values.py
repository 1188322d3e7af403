"""numpy values as JSON: the one ``default=`` hook of every ``json.dumps`` in the workspace
(status key/values, ``--json`` outputs, report and study documents), and strict JSON
without NaN/inf."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["json_default", "finite_or_none", "json_value"]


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


def finite_or_none(o: Any, round_ns: bool = False) -> Any:
    """A copy of a JSON document with non-finite floats as None (strict JSON has no inf/NaN).

    round_ns: a float that is a time on the ns grid up to float noise is rounded to 9
    decimals (106.35300000000001 -> 106.353; only values within 1e-12 relative of the
    rounded one change, so nothing else does)."""
    if isinstance(o, Mapping):
        return {str(k): finite_or_none(v, round_ns) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [finite_or_none(v, round_ns) for v in o]
    if isinstance(o, np.ndarray):
        return finite_or_none(o.tolist(), round_ns)
    if isinstance(o, (float, np.floating)):
        f = float(o)
        if not math.isfinite(f):
            return None
        if round_ns:
            r = round(f, 9)
            return r if abs(r - f) <= 1e-12 * abs(f) else f
        return f
    return o


def json_value(v: Any) -> str:
    """Strict JSON of a status value: NaN and +-Infinity as null (RFC 8259 has neither),
    times on the ns grid without float noise (:func:`finite_or_none` with round_ns)."""
    return json.dumps(finite_or_none(v, True), default=lambda o: finite_or_none(json_default(o), True),
                      allow_nan=False)
