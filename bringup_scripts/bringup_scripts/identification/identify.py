"""Identification of the five-bar's inertial parameters, joint friction and modes from recordings.

The constrained dynamics (pkm_plant.dynamics, paper eqs. 12-18, joint friction: docs/plant-effects.md)

    M(q) q'' + H(q, q') - Q_f(q') = tau - B(q)^T lambda

are linear in the dynamics' own parameters once the geometry (L1, L2, lc1, lc2, bases) is known:

    pi = [a_theta, a_phi, k, m_p, I_p, fv_1..4, fc_1..4]          (full_parameters)
    a_theta = m1 lc1^2 + J1 + m2 L1^2,   a_phi = m2 lc2^2 + J2,   k = m2 L1 lc2,

so that M q'' + H - Q_f = Y(q, q', q'') pi (:func:`regressor`). The multipliers lambda are
eliminated with an orthonormal basis N(q) of the null space of B (B N = 0): N^T B^T = 0, so

    N(q)^T Y(q, q', q'') pi = N(q)^T tau_full,        tau_full = [tau1, 0, tau2, 0],

two equations per sample, linear in pi. On the robot's motions one direction of pi is
invisible: the platform mass on chain 1's tip is also on chain 2's (the loop is closed
there) and the chains share their link parameters. The *base parameters* (PARAMETERS,
:func:`base_parameters`) drop it: a_theta, a_phi, k each with half of m_p on each chain, I_p,
and the eight friction coefficients -- 12 columns of full rank, an ordinary least-squares
problem (:func:`estimate`). m1, m2, J1, J2 and m_p are not identifiable one by one (five
parameters, three combinations): :func:`tuned_robot` takes the values closest to the
nominal ones that reproduce the combinations. Joint velocities and accelerations come from
zero-phase filtered differentiation (:func:`derivatives`: a Butterworth low-pass run
forwards and backwards, scipy.signal.filtfilt, then a Savitzky-Golay derivative); the
torques pass through the same filter.

The modes of each move's free decay (the unshaped step's response once the reference stands
still) come from the eigenvalues of a shift-invariant Hankel realisation of the joint
velocities (the eigensystem realisation algorithm, :func:`decay_modes`) and are set against
the poles of a model at the goal (pkm_shaper.modal).

No ROS and no argparse: ``pkm identify`` and ``pkm calibrate`` (bringup_scripts.commands) call
:func:`identify_recordings`; recordings are read by :func:`series_from_recording` (mcap and
numpy only). docs/identification.md has the method and its accuracy.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pkm_msgs_py.robot import RobotDescription
from bringup_scripts.identification.regressor import (N_BASE, DEFAULT_CUTOFF_HZ, IdentificationError,
                                                      IdentificationSettings, JointSeries, position_noise)
from bringup_scripts.identification.estimate import equations, estimate, tuned_robot
from bringup_scripts.identification.decays import DecayModes, model_modes, oscillatory, decay_modes
from bringup_scripts.identification.recordings import series_from_recording
from bringup_scripts.identification.params_file import nominal_sections, params_yaml
from bringup_scripts.identification.summary import write_report
from bringup_scripts.identification.result import Identification

__all__ = ["identify", "identify_recordings"]


def identify(series: list[JointSeries], nominal: RobotDescription,
             settings: IdentificationSettings | None = None, name: str = "tuned") -> Identification:
    """Estimate the base parameters from ``series`` and build the tuned robot; fit every move's
    free decay and put the tuned and nominal model's poles at its goal beside it."""
    settings = settings or IdentificationSettings()
    series = [s for s in series if len(s.t) > 0]
    if not series:
        raise IdentificationError("no joint states to identify from")
    dts = [float(np.median(np.diff(s.t))) for s in series if len(s.t) > 1]
    if not dts:
        raise IdentificationError("too short: every series has a single sample")
    noise = max(position_noise(s.q) for s in series)
    cutoff = settings.cutoff_hz
    if cutoff is None and noise > 1e-9:
        cutoff = DEFAULT_CUTOFF_HZ
    Ws, ys, derived = [], [], []
    counts: dict[str, int] = {}
    for s in series:
        if len(s.t) < 64:
            continue
        W, y, d = equations(nominal, s, settings, cutoff, counts)
        Ws.append(W)
        ys.append(y)
        derived.append((s, d))
    total = sum(s.duration for s in series)
    usable = sum(len(y) for y in ys) // 2
    if usable < 2 * N_BASE:
        counts["samples"] = sum(len(s.t) for s in series)       # the short series skipped too
        raise IdentificationError(_unusable(counts, total, usable, settings))
    est = estimate(np.vstack(Ws), np.concatenate(ys), settings)
    tuned, how = tuned_robot(nominal, est.values, name=name)
    decays = _decays(derived, tuned, nominal, settings)
    return Identification(nominal=nominal, tuned=tuned, estimate=est, how=how, decays=decays,
                          cutoff_hz=cutoff, noise_rad=noise, duration_s=total,
                          sources=sorted({s.source for s in series if s.source}))


def _unusable(counts: dict[str, int], total_s: float, usable: int, settings: IdentificationSettings) -> str:
    """Why the series leave fewer usable samples than the fit needs (2 per parameter), in one line:
    too little time (the guards at the ends and around the move starts take it all), too little
    motion (the joints stand still or turn slower than ``min_joint_speed``), or too near a
    parallel singularity."""
    need = 2 * N_BASE
    timed, regular, moving = (counts.get(k, 0) for k in ("timed", "regular", "moving"))
    head = (f"{usable} usable samples of {counts.get('samples', 0)} in {total_s:.3g} s of joint states "
            f"(need {need})")
    if timed < need:
        return (f"too short: {head}: the guards at the ends and around each move start leave {timed} "
                "(record at least a few seconds of moves)")
    if regular < need:
        return (f"too near a parallel singularity: {head}: {timed - regular} of the {timed} samples away "
                f"from the ends have |sin(φ1 − φ2)| <= min_parallel_sin {settings.min_parallel_sin:g} "
                "(record moves away from it)")
    return (f"too little motion: {head}: of the {regular} samples away from the ends, {moving} have every "
            f"joint turning faster than min_joint_speed {settings.min_joint_speed:g} rad/s (the robot "
            "barely moves or stands still; record moves of several sizes)")


def _decays(derived, tuned, nominal, settings) -> list[DecayModes]:
    out: list[DecayModes] = []
    for s, (q, qd, _, _, _, dt) in derived:
        starts = list(s.move_starts)
        for i, t0 in enumerate(starts):
            t1 = starts[i + 1] if i + 1 < len(starts) else float(s.t[-1])
            goal = s.goals[i] if i < len(s.goals) else None
            a = int(np.searchsorted(s.t, t0 + settings.decay_skip_s))
            b = int(np.searchsorted(s.t, t1 - 0.05))
            step = max(int(round(1.0 / (settings.decay_rate_hz * dt))), 1)
            idx = np.arange(a, b, step)
            rec = DecayModes(index=len(out), goal=tuple(goal) if goal is not None else (math.nan, math.nan),
                             t0=float(t0 + settings.decay_skip_s), t1=float(t1), f_hz=[], zeta=[])
            if len(idx) < 24:
                rec.note = "too short to fit"
                out.append(rec)
                continue
            try:
                poles, fit = decay_modes(dt * step, qd[idx])
            except (IdentificationError, np.linalg.LinAlgError) as exc:
                rec.note = str(exc)
                out.append(rec)
                continue
            modes = oscillatory(poles)
            rec.f_hz, rec.zeta, rec.fit_pct = [m[0] for m in modes], [m[1] for m in modes], fit
            if goal is not None:
                for label, robot in (("tuned", tuned), ("nominal", nominal)):
                    mm = model_modes(robot, goal, q[idx[-1]])
                    if mm is not None:
                        rec.model[label] = [{"f_hz": f, "zeta": z} for f, z in mm]
            out.append(rec)
    return out


def identify_recordings(paths, nominal: RobotDescription, out, *, nominal_path=None, report_dir=None,
                        settings: IdentificationSettings | None = None, namespace: str | None = None,
                        name: str | None = None) -> tuple[Identification, dict]:
    """What ``pkm identify`` does: read the recordings, identify, write the tuned params file
    (atomically; the nominal file's other sections are kept) and, if asked, the report.

    Returns (the identification, a JSON-able summary with the files written)."""
    import datetime

    series: list[JointSeries] = []
    for p in paths:
        series += series_from_recording(p, namespace)
    ident = identify(series, nominal, settings, name=name or Path(out).stem)
    source = str(nominal_path) if nominal_path else f"preset {nominal.name}"
    if nominal_path:
        extra = nominal_sections(nominal_path)
    else:
        from pkm_msgs_py.robot import preset_path

        extra = nominal_sections(preset_path(nominal.name)) if nominal.name in ("paper",) else {}
    when = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    text = params_yaml(ident, source, extra, when)
    from bringup_scripts.files import atomic_path
    from pkm_msgs_py.robot import load_params_file

    with atomic_path(out) as tmp:
        tmp.write_text(text)
        # the file must read back as the tuned robot (a check: never a half-right file)
        back = load_params_file(tmp, name=ident.tuned.name)
        if back != ident.tuned:
            raise IdentificationError(f"{out}: the tuned file would not read back as the tuned robot")
    files = [str(out)]
    if report_dir is not None:
        files += [str(f) for f in write_report(ident, report_dir)]
    doc = ident.to_dict()
    doc["files"] = files
    return ident, doc
