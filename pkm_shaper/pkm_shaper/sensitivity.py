"""Residual vibration and sensitivity curves of impulse sequences.

V(omega, zeta) is the amplitude of the vibration a second-order mode (undamped natural
frequency omega in rad/s, damping ratio zeta) is left with after the last impulse of a
unit-sum sequence, relative to the vibration a single unit impulse leaves (the "percentage
residual vibration" of Singer and Seering 1990, here as a fraction: 0.05 is 5 %):

    V = exp(-zeta omega t_N) sqrt(C^2 + S^2),
    C = sum_i A_i exp(zeta omega t_i) cos(omega_d t_i),
    S = sum_i A_i exp(zeta omega t_i) sin(omega_d t_i),

with omega_d = omega sqrt(1 - zeta^2) and t_N the last impulse time. The formula itself is
written once, in :func:`pkm_shaper.shapers.residual_phasor` (V = |Z|), in the numerically
safe form exp(-zeta omega (t_N - t_i)).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import brentq

from .shapers import ImpulseSequence, ShaperError, residual_phasor

__all__ = [
    "residual_vibration",
    "sensitivity_curve",
    "insensitivity_band",
    "insensitivity_width",
]

#: Points of V <= v_tol + BAND_SLACK count as inside a band, so that a hump that touches
#: v_tol by design (EI shapers) does not split the band on round-off.
BAND_SLACK = 1e-9


def _check_zeta(zeta: float) -> float:
    zeta = float(zeta)
    if not (0.0 <= zeta < 1.0):
        raise ShaperError(f"zeta = {zeta!r}: residual vibration needs 0 <= zeta < 1")
    return zeta


def residual_vibration(seq: ImpulseSequence, omega: ArrayLike, zeta: float) -> np.ndarray:
    """Residual vibration V of a mode after the impulse sequence.

    Parameters
    ----------
    seq : ImpulseSequence
        The shaper.
    omega : array_like
        Undamped natural frequency (or frequencies) of the mode, rad/s, >= 0, any shape.
    zeta : float
        Damping ratio of the mode, 0 <= zeta < 1.

    Returns
    -------
    numpy.ndarray
        V, same shape as ``omega`` (a 0-d array for a scalar), as a fraction of the
        vibration of an unshaped unit step; 0 means the mode is cancelled.

    Raises
    ------
    ShaperError
        If zeta is out of range or omega is negative or not finite.

    Notes
    -----
    V does not change if the sequence is shifted in time.
    """
    zeta = _check_zeta(zeta)
    w = np.asarray(omega, dtype=float)
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ShaperError(f"omega = {omega!r}: needs finite frequencies >= 0 rad/s")
    return np.abs(residual_phasor(seq.amplitudes, seq.times - seq.times[0], w, zeta))


def sensitivity_curve(seq: ImpulseSequence, omega_n: float, zeta: float,
                      ratios: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sensitivity curve: V against the ratio of actual to design frequency.

    Parameters
    ----------
    seq : ImpulseSequence
        The shaper.
    omega_n : float
        Design (nominal) natural frequency, rad/s, > 0.
    zeta : float
        Damping ratio of the mode, 0 <= zeta < 1.
    ratios : array_like, optional
        omega / omega_n values; default ``np.linspace(0.5, 1.5, 501)``.

    Returns
    -------
    ratios : numpy.ndarray
        The ratios used.
    v : numpy.ndarray
        V(ratios * omega_n, zeta).
    """
    omega_n = _check_omega_n(omega_n)
    r = np.linspace(0.5, 1.5, 501) if ratios is None else np.asarray(ratios, dtype=float)
    return r, residual_vibration(seq, r * omega_n, zeta)


def _check_omega_n(omega_n: float) -> float:
    omega_n = float(omega_n)
    if not (math.isfinite(omega_n) and omega_n > 0.0):
        raise ShaperError(f"omega_n = {omega_n!r} rad/s: needs a finite omega_n > 0")
    return omega_n


def insensitivity_band(seq: ImpulseSequence, omega_n: float, zeta: float,
                       v_tol: float = 0.05) -> tuple[float, float]:
    """Edges of the contiguous band around omega_n where V <= v_tol, as ratios of omega_n.

    Parameters
    ----------
    seq : ImpulseSequence
        The shaper.
    omega_n : float
        Design natural frequency, rad/s, > 0.
    zeta : float
        Damping ratio of the mode, 0 <= zeta < 1.
    v_tol : float, optional
        Vibration limit (fraction), 0 < v_tol < 1.

    Returns
    -------
    (low, high) : tuple of float
        Ratios omega / omega_n of the band edges, (1.0, 1.0) if V(omega_n) > v_tol.

    Notes
    -----
    The band is found on a grid of ratios (spacing small against the sequence's own
    frequency scale, extended until the upper edge is found) as the run of points with
    V <= v_tol + :data:`BAND_SLACK` that contains the point nearest omega_n; each edge is then
    located with brentq on V - v_tol (or on V - v_tol - BAND_SLACK where a hump touches v_tol)
    to 1e-13.
    """
    omega_n = _check_omega_n(omega_n)
    zeta = _check_zeta(zeta)
    v_tol = float(v_tol)
    if not (0.0 < v_tol < 1.0):
        raise ShaperError(f"v_tol = {v_tol!r}: needs 0 < v_tol < 1")
    t = seq.times - seq.times[0]

    def v_of(r: float) -> float:
        return float(np.abs(residual_phasor(seq.amplitudes, t, np.array([r * omega_n]),
                                            zeta))[0])

    if v_of(1.0) > v_tol + BAND_SLACK:
        return 1.0, 1.0
    # V varies on the ratio scale 2 pi / (omega_n t_N); take >= 1000 points per such period.
    per_unit = 1000 * math.ceil(max(omega_n * t[-1] / (2.0 * math.pi), 1.0))
    r_max = 4
    while True:
        r = np.arange(r_max * per_unit + 1) / per_unit  # r[per_unit] == 1.0 exactly
        inside = np.abs(residual_phasor(seq.amplitudes, t, r * omega_n, zeta)) \
            <= v_tol + BAND_SLACK
        i0 = per_unit
        outside = np.flatnonzero(~inside)
        below = outside[outside < i0]
        above = outside[outside > i0]
        if above.size or r_max >= 1024:
            break
        r_max *= 4
    # V(0) = |sum A_i| = 1 for a normalised sequence, so the lower edge always exists.
    lo = _edge(v_of, r[below[-1]], r[below[-1] + 1], v_tol) if below.size else 0.0
    hi = _edge(v_of, r[above[0]], r[above[0] - 1], v_tol) if above.size else float(r_max)
    return lo, hi


def _edge(v_of: Callable[[float], float], r_out: float, r_in: float, v_tol: float) -> float:
    """Root of V - v_tol between an outside and an inside grid point."""
    level = v_tol if v_of(r_in) <= v_tol else v_tol + BAND_SLACK
    return float(brentq(lambda x: v_of(x) - level, min(r_in, r_out), max(r_in, r_out),
                        xtol=1e-13, rtol=4 * np.finfo(float).eps))


def insensitivity_width(seq: ImpulseSequence, omega_n: float, zeta: float,
                        v_tol: float = 0.05) -> float:
    """Width of the band around omega_n where V <= v_tol, as a fraction of omega_n.

    Parameters
    ----------
    seq, omega_n, zeta, v_tol
        As :func:`insensitivity_band` (v_tol default 0.05).

    Returns
    -------
    float
        (omega_high - omega_low) / omega_n; 0 if V(omega_n) > v_tol. At zeta = 0 and 5 %:
        ZV 0.064, ZVD 0.29, EI 0.40, 2-hump EI 0.73, 3-hump EI 0.96.

    See Also
    --------
    insensitivity_band : the edges themselves.
    """
    lo, hi = insensitivity_band(seq, omega_n, zeta, v_tol)
    return hi - lo
