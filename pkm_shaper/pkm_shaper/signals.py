"""Piecewise-linear reference signals in R^n and their exact shaping.

The unshaped references of docs/design-notes.md (Shaping) (a step, several steps, a ramp or another
velocity-level profile) are all piecewise linear in time, and so is their convolution with
an impulse sequence: ``shape(signal, seq) = sum_i A_i signal(t - t_i)`` has its knots at
every original knot plus every impulse time. :func:`shape` computes that result exactly, so
a planner can hand the controller a closed-form shaped reference (value and slope at any
time) instead of a sampled one.

Conventions: times in s, values in the joint units (rad for the two actuated joints),
slopes in units per s. A signal is right-continuous: at a knot it takes the new segment's
value, so a step at t0 already has the goal value at t0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .shapers import ImpulseSequence, ShaperError

__all__ = ["PiecewiseLinear", "shape"]


def _vector(name: str, value: ArrayLike) -> np.ndarray:
    v = np.array(value, dtype=float)
    if v.ndim == 0:
        v = v[None]
    if v.ndim != 1 or not np.all(np.isfinite(v)):
        raise ShaperError(f"{name} = {value!r}: needs a finite vector of shape (n,)")
    return v


@dataclass(frozen=True, eq=False)
class PiecewiseLinear:
    """A piecewise-linear signal r(t) in R^n with K knots; steps allowed at knots.

    Parameters
    ----------
    t : array_like, shape (K,)
        Knot times, s, strictly increasing (K may be 0: a constant signal).
    r0 : array_like, shape (K, n)
        Value at the start of each segment, r(t_k).
    v : array_like, shape (K, n)
        Slope on each segment, units/s.
    initial : array_like, shape (n,)
        Value before the first knot (slope zero there).

    Notes
    -----
    For t_k <= t < t_{k+1}: r(t) = r0[k] + v[k] (t - t_k); the last segment extends to
    +inf; for t < t_0: r(t) = initial. The arrays are copied and made read-only.

    Raises
    ------
    ShaperError
        On shapes that do not match, values that are not finite or knots not increasing.
    """

    t: np.ndarray
    r0: np.ndarray
    v: np.ndarray
    initial: np.ndarray

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=float).reshape(-1)
        init = _vector("initial", self.initial)
        n = init.size
        r0 = np.array(self.r0, dtype=float)
        v = np.array(self.v, dtype=float)
        if t.size == 1 and r0.ndim == 1 and v.ndim == 1:  # one knot given as vectors
            r0, v = r0[None, :], v[None, :]
        if r0.shape != (t.size, n) or v.shape != (t.size, n):
            raise ShaperError(
                f"r0 shape {r0.shape}, v shape {v.shape}: with {t.size} knots and "
                f"{n} channels both must be ({t.size}, {n})")
        for name, arr in (("t", t), ("r0", r0), ("v", v)):
            if not np.all(np.isfinite(arr)):
                raise ShaperError(f"{name} = {arr.tolist()}: all values must be finite")
        if np.any(np.diff(t) <= 0):
            raise ShaperError(f"t = {t.tolist()} s: knot times must be strictly increasing")
        for name, arr in (("t", t), ("r0", r0), ("v", v), ("initial", init)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    # ------------------------------------------------------------------ construction
    @classmethod
    def constant(cls, value: ArrayLike) -> PiecewiseLinear:
        """The constant signal r(t) = value for all t (no knots)."""
        init = _vector("value", value)
        return cls(np.zeros(0), np.zeros((0, init.size)), np.zeros((0, init.size)), init)

    @classmethod
    def step(cls, t0: float, start: ArrayLike, goal: ArrayLike) -> PiecewiseLinear:
        """Step from ``start`` to ``goal`` at time ``t0`` s (goal from t0 on)."""
        a, b = _vector("start", start), _vector("goal", goal)
        if a.shape != b.shape:
            raise ShaperError(f"start {a.tolist()} and goal {b.tolist()}: sizes differ")
        return cls(np.array([t0], dtype=float), b[None, :], np.zeros((1, a.size)), a)

    @classmethod
    def ramp(cls, t0: float, start: ArrayLike, goal: ArrayLike,
             duration: float) -> PiecewiseLinear:
        """Ramp from ``start`` at ``t0`` s to ``goal`` at ``t0 + duration`` s, then hold."""
        a, b = _vector("start", start), _vector("goal", goal)
        if a.shape != b.shape:
            raise ShaperError(f"start {a.tolist()} and goal {b.tolist()}: sizes differ")
        duration = float(duration)
        if not (duration > 0.0 and np.isfinite(duration)):
            raise ShaperError(f"duration = {duration!r} s: a ramp needs a finite duration > 0 "
                              f"(use step for a jump)")
        return cls(np.array([t0, t0 + duration], dtype=float), np.stack((a, b)),
                   np.stack(((b - a) / duration, np.zeros_like(a))), a)

    # ------------------------------------------------------------------ evaluation
    @property
    def n_channels(self) -> int:
        """Dimension n of the signal."""
        return int(self.initial.size)

    def _index(self, t: np.ndarray) -> np.ndarray:
        return np.searchsorted(self.t, t, side="right") - 1

    def value(self, t: ArrayLike) -> np.ndarray:
        """r(t): shape (n,) for a scalar t, (N, n) for t of shape (N,)."""
        tt = np.asarray(t, dtype=float)
        k = self._index(tt)
        kc = np.maximum(k, 0)
        if self.t.size == 0:
            out = np.broadcast_to(self.initial, tt.shape + (self.n_channels,)).copy()
        else:
            out = self.r0[kc] + self.v[kc] * (tt - self.t[kc])[..., None]
            out[k < 0] = self.initial
        return out

    def slope(self, t: ArrayLike) -> np.ndarray:
        """dr/dt (right derivative), same shapes as :meth:`value`; 0 before the first knot."""
        tt = np.asarray(t, dtype=float)
        k = self._index(tt)
        if self.t.size == 0:
            return np.zeros(tt.shape + (self.n_channels,))
        out = self.v[np.maximum(k, 0)].copy()
        out[k < 0] = 0.0
        return out

    def segment_at(self, t: float) -> tuple[int, float, np.ndarray, np.ndarray, float]:
        """The segment containing time ``t`` s.

        Returns
        -------
        k : int
            Segment index, -1 before the first knot.
        t_k : float
            Its start time, -inf for k = -1.
        r0_k, v_k : numpy.ndarray, shape (n,)
            Its start value and slope (``initial`` and 0 for k = -1).
        t_next : float
            Start of the next segment, +inf on the last one.
        """
        k = int(self._index(np.asarray(float(t))))
        t_next = float(self.t[k + 1]) if k + 1 < self.t.size else float("inf")
        if k < 0:
            return -1, float("-inf"), self.initial.copy(), np.zeros(self.n_channels), t_next
        return k, float(self.t[k]), self.r0[k].copy(), self.v[k].copy(), t_next

    def breakpoints(self) -> np.ndarray:
        """Knot times, s (a copy)."""
        return self.t.copy()

    # ------------------------------------------------------------------ algebra
    def shifted(self, dt: float) -> PiecewiseLinear:
        """r(t - dt): the signal delayed by ``dt`` s."""
        return PiecewiseLinear(self.t + float(dt), self.r0, self.v, self.initial)

    def scaled(self, a: ArrayLike) -> PiecewiseLinear:
        """a * r(t) for a scalar or per-channel factor ``a`` (shape (n,))."""
        f = np.asarray(a, dtype=float)
        return PiecewiseLinear(self.t, self.r0 * f, self.v * f, self.initial * f)

    def __add__(self, other: PiecewiseLinear) -> PiecewiseLinear:
        """Sum of two signals; the knots are the union of both sets."""
        if not isinstance(other, PiecewiseLinear):
            return NotImplemented
        if other.n_channels != self.n_channels:
            raise ShaperError(f"cannot add signals of {self.n_channels} and "
                              f"{other.n_channels} channels")
        t = np.union1d(self.t, other.t)
        return PiecewiseLinear(t, self.value(t) + other.value(t),
                               self.slope(t) + other.slope(t), self.initial + other.initial)

    def __radd__(self, other: object) -> PiecewiseLinear:
        if isinstance(other, (int, float)) and other == 0:  # sum() starts from 0
            return self
        return NotImplemented


def shape(signal: PiecewiseLinear, seq: ImpulseSequence) -> PiecewiseLinear:
    """Exact shaping of a piecewise-linear signal: sum_i A_i signal(t - t_i).

    Parameters
    ----------
    signal : PiecewiseLinear
        The unshaped reference.
    seq : ImpulseSequence
        The shaper.

    Returns
    -------
    PiecewiseLinear
        Knots at every t_k + t_i (duplicates removed); values and slopes from the sum.
        The initial value is sum(A_i) * signal.initial.

    Notes
    -----
    Vectorised: with K knots and M impulses the cost is O(K M log(K M) + K M^2) array
    work (a 3-step signal and a 16-impulse sequence: 48 knots, well under a millisecond).
    Which segment of the i-th delayed copy a new knot falls in is decided by comparing the
    knot with the same floating-point sums t_k + t_i it was made of, so a knot that
    coincides with a step of a copy gets the value after the step, never the one before.
    """
    a, ti = seq.amplitudes, seq.times
    if signal.t.size == 0:
        return PiecewiseLinear.constant(a.sum() * signal.initial)
    shifted = signal.t[None, :] + ti[:, None]  # (M, K); row i = knots of copy i
    knots = np.unique(shifted)
    r0 = np.zeros((knots.size, signal.n_channels))
    v = np.zeros_like(r0)
    for i in range(ti.size):
        k = np.searchsorted(shifted[i], knots, side="right") - 1
        kc = np.maximum(k, 0)
        val = signal.r0[kc] + signal.v[kc] * (knots - shifted[i, kc])[:, None]
        slo = signal.v[kc].copy()
        before = k < 0
        val[before] = signal.initial
        slo[before] = 0.0
        r0 += a[i] * val
        v += a[i] * slo
    return PiecewiseLinear(knots, r0, v, a.sum() * signal.initial)
