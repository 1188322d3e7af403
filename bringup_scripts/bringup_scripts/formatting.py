"""Numbers as text for the command outputs and the Markdown of reports and studies."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["fmt", "plural"]


def fmt(v: Any, nd: int = 3, scale: float = 1.0) -> str:
    """``v * scale`` with ``nd`` decimals; a list or tuple comma-separated; '—' for no value
    (None, NaN, inf)."""
    if v is None:
        return "—"
    if isinstance(v, (list, tuple)):
        return ", ".join(fmt(x, nd, scale) for x in v)
    if isinstance(v, float) and not math.isfinite(v):
        return "—"
    return f"{v * scale:.{nd}f}"


def plural(n: int, word: str) -> str:
    """``n`` and ``word``, with an s unless n is 1: "1 topic", "2 topics", "0 messages"."""
    return f"{n} {word}{'' if n == 1 else 's'}"
