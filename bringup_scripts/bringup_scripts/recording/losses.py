"""What a live recording lost: its recorder's gap counts, told apart from the plant's own skips.

The recorder (``graph.recorder_node``) stores custom_data ``pkm.losses``: per stream topic the
steps missing between its first and last stamp (``missing``), the number of holes and the
longest. In lockstep the plant publishes every step, so missing = lost by the recorder. In
realtime a late tick integrates several periods and publishes only the last state, so those
steps are missing from every subscriber; the plant counts them (plant/status
``states_skipped``, cumulative). For joint_states, reference and effort_command (one message
per published state) the recorder's own loss is ``missing`` minus the plant's skips over the
recorded span (``states_skipped`` interpolated at the span's first and last step).
"""

from __future__ import annotations


import numpy as np

from bringup_scripts.formatting import plural
from bringup_scripts.recording.metadata import custom_of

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

    Returns ``{"missing": {topic: steps}, "plant_skipped": steps or None,
    "plant_skipped_uncertainty": steps or None, "lost": {topic: steps}, "lost_total": steps,
    "longest": {topic: steps}}``; ``lost`` has the control-loop topics with the plant's skips
    taken off (an estimate in realtime, to within the uncertainty: plant/status comes once a
    second), and every other stream topic as missing.
    """
    custom = custom_of(reader.metadata)
    if "losses" not in custom:
        return None
    doc = custom["losses"]
    gaps = doc.get("gaps", {})
    namespace = custom.get("namespace", "/pkm")
    skips, h = _plant_skips(reader, namespace)
    js = f"{namespace}/joint_states"
    span = uncertain = None
    if js in reader.topics and skips and h and gaps.get(js, {}).get("missing"):
        steps = [(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec) * 1e-9 / h
                 for _, _, _, m in reader.messages([js])]
        span, uncertain = _skipped_between(skips, min(steps), max(steps)) if steps else (None, None)
    skipped = None if span is None else int(round(span))
    lost = {}
    for topic, g in gaps.items():
        loop = any(topic == f"{namespace}/{t}" for t in _LOOP)
        lost[topic] = max(g["missing"] - (skipped or 0), 0) if loop else g["missing"]
    return {"missing": {t: g["missing"] for t, g in gaps.items()}, "plant_skipped": skipped,
            "plant_skipped_uncertainty": None if uncertain is None else int(round(uncertain)), "lost": lost,
            "lost_total": sum(lost.values()), "longest": {t: g["longest"] for t, g in gaps.items()},
            "not_counted": doc.get("not_counted", {})}


def _skipped_between(skips: list[tuple[int, int]], k_a: float, k_b: float) -> tuple[float, float]:
    """States the plant skipped between steps k_a and k_b: the cumulative count (0 at step 0)
    interpolated between plant/status samples, extrapolated past the last one with the last
    interval's rate; and the extrapolated part (its uncertainty)."""
    k, s = np.array([(0, 0)] + [p for p in skips if p[0] > 0], dtype=float).T

    def at(x: float) -> tuple[float, float]:
        if x <= k[-1] or len(k) < 2:
            return float(np.interp(x, k, s)), 0.0
        rate = (s[-1] - s[-2]) / max(k[-1] - k[-2], 1.0)
        return float(s[-1] + rate * (x - k[-1])), float(rate * (x - k[-1]))

    (a, ua), (b, ub) = at(k_a), at(k_b)
    return b - a, ua + ub


def loss_lines(doc: dict | None) -> list[str]:
    """Lines for ``pkm info`` / ``pkm report``: one summary, then one per topic with losses,
    and one per topic whose losses could not be counted (several publishers)."""
    if doc is None:
        return []
    shared = [f"    {topic}: not counted ({v['publishers']} publishers at once: {', '.join(v['nodes'])})"
              for topic, v in (doc.get("not_counted") or {}).items()]
    if not doc["lost_total"]:
        extra = (f" (the plant skipped {doc['plant_skipped']} states in realtime)"
                 if doc.get("plant_skipped") else "")
        what = "every step of every stream topic" + (" of one publisher" if shared else "")
        return [f"  losses: none ({what} is in the recording{extra})"] + shared
    lines = [f"  losses: {plural(doc['lost_total'], 'message')} lost by the recorder"
             + (f" (besides {doc['plant_skipped']} ± {doc['plant_skipped_uncertainty']} states the plant "
                "skipped in realtime)" if doc.get("plant_skipped") else "")]
    for topic, n in doc["lost"].items():
        if n:
            lines.append(f"    {topic}: {n} lost (longest gap {plural(doc['longest'][topic], 'step')})")
    return lines + shared
