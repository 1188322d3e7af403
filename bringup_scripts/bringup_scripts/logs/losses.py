"""What a live recording lost: its recorder's gap counts, told apart from the plant's own skips.

The recorder (``logs.recorder``) stores custom_data ``pkm.losses``: per stream topic the
steps missing between its first and last stamp (``missing``), the number of holes and the
longest. In lockstep the plant publishes every step, so missing = lost by the recorder. In
realtime a late tick integrates several periods and publishes only the last state, so those
steps are missing from every subscriber; the plant counts them (plant/status
``states_skipped``, cumulative). For joint_states, reference and effort_command (one message
per published state) the recorder's own loss is ``missing`` minus the plant's skips over the
recorded span (``states_skipped`` interpolated at the span's first and last step).
"""

from __future__ import annotations

import json

import numpy as np

__all__ = ["recording_losses", "loss_lines"]

_LOOP = ("joint_states", "reference", "effort_command")


def _plant_skips(reader, namespace: str) -> tuple[list[tuple[int, int]], float | None]:
    """[(step k, states_skipped)] from plant/status, and the control period h (s)."""
    topic = f"{namespace}/plant/status"
    if topic not in reader.topics:
        return [], None
    out, h = [], None
    for _, _, _, msg in reader.messages([topic]):
        values = {kv.key: kv.value for kv in msg.values}
        try:
            k, skipped = int(values["step"]), int(values["states_skipped"])
        except (KeyError, ValueError):
            continue
        out.append((k, skipped))
        if k > 0:
            h = float(values["sim_time_s"]) / k
    return sorted(out), h


def recording_losses(reader) -> dict | None:
    """The losses of a live recording (None when it has no ``pkm.losses``: offline, or older).

    Returns ``{"missing": {topic: steps}, "plant_skipped": steps or None, "lost": {topic:
    steps}, "lost_total": steps, "longest": {topic: steps}}``; ``lost`` has the control-loop
    topics with the plant's skips taken off, and every other stream topic as missing.
    """
    custom = (reader.metadata or {}).get("custom_data") or {}
    if "pkm.losses" not in custom:
        return None
    doc = json.loads(custom["pkm.losses"])
    gaps = doc.get("gaps", {})
    namespace = json.loads(custom.get("pkm.namespace", '"/pkm"'))
    skips, h = _plant_skips(reader, namespace)
    js = f"{namespace}/joint_states"
    span = None
    if js in reader.topics and skips and h and gaps.get(js, {}).get("missing"):
        steps = [(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec) * 1e-9 / h
                 for _, _, _, m in reader.messages([js])]
        k, s = np.array(skips, dtype=float).T
        span = float(np.interp(max(steps), k, s) - np.interp(min(steps), k, s)) if steps else None
    skipped = None if span is None else int(round(span))
    lost = {}
    for topic, g in gaps.items():
        loop = any(topic == f"{namespace}/{t}" for t in _LOOP)
        lost[topic] = max(g["missing"] - (skipped or 0), 0) if loop else g["missing"]
    return {"missing": {t: g["missing"] for t, g in gaps.items()}, "plant_skipped": skipped, "lost": lost,
            "lost_total": sum(lost.values()), "longest": {t: g["longest"] for t, g in gaps.items()}}


def loss_lines(doc: dict | None) -> list[str]:
    """Lines for ``pkm info`` / ``pkm report``: one summary, then one per topic with losses."""
    if doc is None:
        return []
    if not doc["lost_total"]:
        extra = (f" (the plant skipped {doc['plant_skipped']} states in realtime)"
                 if doc.get("plant_skipped") else "")
        return [f"  losses: none (every step of every stream topic is in the recording{extra})"]
    lines = [f"  losses: {doc['lost_total']} messages lost by the recorder"
             + (f" (besides {doc['plant_skipped']} states the plant skipped in realtime)"
                if doc.get("plant_skipped") else "")]
    for topic, n in doc["lost"].items():
        if n:
            lines.append(f"    {topic}: {n} lost (longest gap {doc['longest'][topic]} steps)")
    return lines
