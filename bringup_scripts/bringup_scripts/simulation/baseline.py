"""The unshaped baseline a shaped recording carries (custom_data ``pkm.baseline``): the few samples
of the unshaped run that comparison_metrics reads, so that a report gives the same PRE, PRV and
ratios from the digest as from the whole run."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from bringup_scripts.simulation.metrics import move_metrics


# ----------------------------------------------------------------------------- baselines
def baseline_digest(run, t_s: float, metrics: dict | None = None) -> dict:
    """The samples of an unshaped run that ``comparison_metrics`` reads for the unshaped side.

    ``comparison_metrics(shaped, digest_run(d), t_s)`` equals
    ``comparison_metrics(shaped, run, t_s)`` exactly: the interpolation of the energy at t_s
    uses the two samples around t_s; the residual vibration after t_s its largest sample;
    the peak torques their peak samples; the settling time the last sample outside the
    band and the one after it (every later sample being inside); the first and last
    samples keep the ends. Kept in time order, they are what those functions meet.

    Returns
    -------
    dict
        JSON-ready: ``t_s``, ``start``, ``goal``, ``t``, ``energy``, ``ee``, ``tau``,
        ``metrics`` (``metrics``, default ``move_metrics`` of the run).
    """
    t = np.asarray(run.t, float)
    n = len(t)
    keep = {0, n - 1}
    j = int(np.searchsorted(t, t_s, side="right")) - 1
    keep.update(k for k in (j, j + 1) if 0 <= k < n)
    after = np.nonzero(t >= t_s - 1e-12)[0]
    if after.size:
        dev = np.linalg.norm(run.ee[after] - np.asarray(run.goal)[None], axis=1)
        keep.add(int(after[int(np.argmax(dev))]))
    keep.update(int(k) for k in np.argmax(np.abs(run.tau), axis=0))
    dist = np.linalg.norm(run.ee - np.asarray(run.goal)[None], axis=1)
    tol = 0.02 * float(np.linalg.norm(np.asarray(run.goal, float) - np.asarray(run.start, float)))
    out = np.nonzero(dist > tol)[0]
    if out.size:
        keep.update(k for k in (int(out[-1]), int(out[-1]) + 1) if k < n)
    idx = sorted(keep)
    return {
        "t_s": float(t_s),
        "start": np.asarray(run.start, float).tolist(),
        "goal": np.asarray(run.goal, float).tolist(),
        "t": t[idx].tolist(),
        "energy": np.asarray(run.energy)[idx].tolist(),
        "ee": np.asarray(run.ee)[idx].tolist(),
        "tau": np.asarray(run.tau)[idx].tolist(),
        "metrics": move_metrics(run) if metrics is None else metrics,
    }


def planar_baseline_digest(run, t_s: float) -> dict:
    """:func:`baseline_digest` of a planar run (a PlanarRunResult): ``ee`` the platform position,
    ``tau`` the actuator efforts (one column per chain), ``metrics`` planar_move_metrics."""
    from bringup_scripts.simulation.planar_metrics import metrics_view, planar_move_metrics

    return baseline_digest(metrics_view(run), t_s, metrics=planar_move_metrics(run))


def digest_run(digest: dict) -> SimpleNamespace:
    """A stand-in run of a :func:`baseline_digest` for ``comparison_metrics``."""
    return SimpleNamespace(
        t=np.asarray(digest["t"], float),
        energy=np.asarray(digest["energy"], float),
        ee=np.asarray(digest["ee"], float).reshape(-1, 2),
        tau=np.asarray(digest["tau"], float).reshape(len(digest["t"]), -1),
        start=np.asarray(digest["start"], float),
        goal=np.asarray(digest["goal"], float),
    )
