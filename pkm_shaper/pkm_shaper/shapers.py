"""Input-shaper families: impulse sequences that cancel a lightly damped second-order mode.

A shaper is an :class:`ImpulseSequence` (A_i, t_i) with sum(A_i) = 1 (docs/design-notes.md, Shaping);
shaping is the convolution of the unshaped reference with it (:mod:`pkm_shaper.signals`,
:mod:`pkm_shaper.shaping`). Each family is one small pure function
``family(omega_n, zeta, **options) -> ImpulseSequence`` of the mode's undamped natural
frequency omega_n (rad/s) and damping ratio zeta, and :data:`SHAPERS` is the one registry
table that carries each family's valid zeta range, in the manner of Klipper's
``shaper_defs.py``. Multi-mode shapers are convolutions of single-mode ones
(:func:`multi_mode`).

Normalisation, stated once: every family returns amplitudes that sum to 1 and a first
impulse at t = 0; T_d = 2 pi / omega_d is the damped period, omega_d = omega_n sqrt(1 - zeta^2)
and K = exp(-zeta pi / sqrt(1 - zeta^2)).

Closed forms are used where they are exact (ZV, ZVD, ZVDD, MZV). The extra-insensitive
family (EI, 2-hump EI, 3-hump EI) has closed forms only at zeta = 0; the published damped
formulas are curve fits (the 3-hump fit's side humps are off by 10 % of V_tol at zeta = 0.1),
so here the defining constraints are solved numerically, continued in zeta from the undamped
closed form, and hold to 1e-12. The specified-insensitivity (SI) design is an optimisation.
"""

from __future__ import annotations

import functools
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "ImpulseSequence",
    "ShaperError",
    "ShaperFamily",
    "SHAPERS",
    "design",
    "from_pole",
    "get_family",
    "multi_mode",
    "residual_phasor",
    "zv",
    "zvd",
    "zvdd",
    "mzv",
    "ei",
    "ei2",
    "ei3",
    "si",
    "design_cache",
    "seed_design_cache",
]

#: Impulses of a convolution whose times differ by at most this (s) are merged into one.
MERGE_TOL_S = 1e-12
#: Allowed deviation of sum(A_i) from 1 in a normalised sequence.
SUM_TOL = 1e-9
#: Largest residual of the defining equations accepted from the numerical EI designs.
EI_EQUATION_TOL = 1e-12


class ShaperError(ValueError):
    """A shaper cannot be built or used as asked; the message names the offending value."""


# --------------------------------------------------------------------------- sequence
@dataclass(frozen=True, eq=False)
class ImpulseSequence:
    """An impulse sequence (A_i, t_i): the shaper's amplitudes and times.

    Parameters
    ----------
    amplitudes : array_like, shape (N,)
        Impulse amplitudes A_i (dimensionless), finite.
    times : array_like, shape (N,)
        Impulse times t_i in s, finite and sorted ascending (equal times are allowed).
    normalised : bool, optional
        If True (default) the amplitudes must sum to 1 within :data:`SUM_TOL`, so that the
        shaped command reaches the unshaped command's final value.

    Raises
    ------
    ShaperError
        If the arrays are empty, of different lengths, not 1-D, not finite, the times are not
        sorted, or (``normalised=True``) the amplitudes do not sum to 1.

    Notes
    -----
    The arrays are copied and made read-only, so a sequence is immutable and hashable.
    """

    amplitudes: np.ndarray
    times: np.ndarray
    normalised: bool = True

    def __post_init__(self) -> None:
        a = np.array(self.amplitudes, dtype=float)
        t = np.array(self.times, dtype=float)
        if a.ndim != 1 or t.ndim != 1:
            raise ShaperError(
                f"amplitudes shape {a.shape}, times shape {t.shape}: both must be 1-D")
        if a.size == 0:
            raise ShaperError("no impulses: an ImpulseSequence needs at least one")
        if a.size != t.size:
            raise ShaperError(
                f"{a.size} amplitudes but {t.size} times: the lengths must be equal")
        if not np.all(np.isfinite(a)):
            raise ShaperError(f"amplitudes = {a.tolist()}: all must be finite")
        if not np.all(np.isfinite(t)):
            raise ShaperError(f"times = {t.tolist()} s: all must be finite")
        if np.any(np.diff(t) < 0):
            raise ShaperError(f"times = {t.tolist()} s: must be sorted ascending")
        if self.normalised and abs(a.sum() - 1.0) > SUM_TOL:
            raise ShaperError(
                f"amplitudes sum to {float(a.sum())!r}: a normalised sequence needs sum = 1 within "
                f"{SUM_TOL:g} (pass normalised=False for an unnormalised one)")
        a.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "amplitudes", a)
        object.__setattr__(self, "times", t)

    @property
    def duration(self) -> float:
        """Time from the first to the last impulse, s (the delay the shaper adds to a move)."""
        return float(self.times[-1] - self.times[0])

    def __len__(self) -> int:
        return int(self.amplitudes.size)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ImpulseSequence):
            return NotImplemented
        return (self.normalised == other.normalised
                and np.array_equal(self.amplitudes, other.amplitudes)
                and np.array_equal(self.times, other.times))

    def __hash__(self) -> int:
        return hash((self.amplitudes.tobytes(), self.times.tobytes(), self.normalised))

    def convolve(self, other: ImpulseSequence) -> ImpulseSequence:
        """Convolution with another sequence (the multi-mode shaper of the two).

        Parameters
        ----------
        other : ImpulseSequence
            The second shaper.

        Returns
        -------
        ImpulseSequence
            Impulses A_i B_j at t_i + s_j for all pairs, sorted by time; impulses whose times
            differ by at most :data:`MERGE_TOL_S` (chained) are merged at the earliest of
            their times with the sum of their amplitudes. Normalised if both inputs are.
        """
        t = np.add.outer(self.times, other.times).ravel()
        a = np.multiply.outer(self.amplitudes, other.amplitudes).ravel()
        order = np.argsort(t, kind="stable")
        t, a = t[order], a[order]
        starts = np.concatenate(([True], np.diff(t) > MERGE_TOL_S))
        group = np.cumsum(starts) - 1
        return ImpulseSequence(np.bincount(group, weights=a), t[starts],
                               normalised=self.normalised and other.normalised)

    def shifted(self, dt: float) -> ImpulseSequence:
        """The same sequence delayed by ``dt`` s (negative ``dt`` advances it)."""
        if not math.isfinite(dt):
            raise ShaperError(f"dt = {dt!r} s: the shift must be finite")
        return ImpulseSequence(self.amplitudes, self.times + dt, normalised=self.normalised)

    def to_dict(self) -> dict[str, list[float]]:
        """Plain-Python form ``{"times_s": [...], "amplitudes": [...]}`` for JSON and logs."""
        return {"times_s": self.times.tolist(), "amplitudes": self.amplitudes.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], normalised: bool = True) -> ImpulseSequence:
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(d["amplitudes"], d["times_s"], normalised=normalised)
        except KeyError as exc:
            raise ShaperError(f"impulse dict has no {exc.args[0]!r} key") from None


class _Memo:
    """A bounded, thread-safe memo of a pure design function (as functools.lru_cache) whose
    entries can be read out and seeded into another process (:func:`design_cache`)."""

    def __init__(self, fn: Callable, maxsize: int):
        self._fn, self._maxsize = fn, maxsize
        self._entries: OrderedDict = OrderedDict()
        self._lock = threading.Lock()
        functools.update_wrapper(self, fn)

    def __call__(self, *args):
        with self._lock:
            if args in self._entries:
                self._entries.move_to_end(args)
                return self._entries[args]
        value = self._fn(*args)
        self._store({args: value})
        return value

    def _store(self, entries: Mapping) -> None:
        with self._lock:
            for key, value in entries.items():
                self._entries[key] = value
                self._entries.move_to_end(key)
            while len(self._entries) > self._maxsize:
                self._entries.popitem(last=False)

    def cache_clear(self) -> None:
        with self._lock:
            self._entries.clear()

    def entries(self) -> dict:
        with self._lock:
            return dict(self._entries)


def _memo(maxsize: int):
    return lambda fn: _Memo(fn, maxsize)


def residual_phasor(amplitudes: ArrayLike, times: ArrayLike, omega: ArrayLike,
                    zeta: float) -> np.ndarray:
    """Complex residual vibration of a damped mode after an impulse sequence.

    Z(omega) = sum_i A_i exp(-zeta omega (t_N - t_i)) exp(j omega_d t_i), with
    omega_d = omega sqrt(1 - zeta^2) and t_N the last impulse time. Its modulus is the
    residual vibration V of :func:`pkm_shaper.sensitivity.residual_vibration`; this is the one
    place the formula is written.

    Parameters
    ----------
    amplitudes, times : array_like, shape (N,)
        Impulse amplitudes and times (s), times sorted ascending.
    omega : array_like
        Undamped natural frequencies of the mode, rad/s, any shape.
    zeta : float
        Damping ratio of the mode, 0 <= zeta < 1 (not checked here).

    Returns
    -------
    numpy.ndarray, complex, shape of ``omega``
    """
    a = np.asarray(amplitudes, dtype=float)
    t = np.asarray(times, dtype=float)
    w = np.asarray(omega, dtype=float)
    p = complex(-zeta, math.sqrt(1.0 - zeta * zeta))
    # exp(w (zeta (t_i - t_N) + j sqrt(1-zeta^2) t_i)): magnitude <= 1 for t_i <= t_N.
    expo = w[..., None] * (p.real * (t[-1] - t) + 1j * p.imag * t)
    return np.exp(expo) @ a


# --------------------------------------------------------------------------- helpers
def _check_pole(key: str, omega_n: float, zeta: float) -> tuple[float, float]:
    """Validate (omega_n, zeta) against the family's registry entry; return them as floats."""
    fam = SHAPERS[key]
    try:
        omega_n = float(omega_n)
        zeta = float(zeta)
    except (TypeError, ValueError):
        raise ShaperError(
            f"omega_n = {omega_n!r}, zeta = {zeta!r}: {fam.label} needs real numbers") from None
    if not (math.isfinite(omega_n) and omega_n > 0.0):
        raise ShaperError(f"omega_n = {omega_n!r} rad/s: {fam.label} needs a finite omega_n > 0")
    lo, hi = fam.zeta_range
    if not (lo <= zeta < hi):  # also rejects NaN
        raise ShaperError(f"zeta = {zeta!r}: {fam.label} needs {lo:g} <= zeta < {hi:g}")
    return omega_n, zeta


def _check_v_tol(label: str, v_tol: float, hi: float) -> float:
    v_tol = float(v_tol)
    if not (0.0 < v_tol <= hi):
        raise ShaperError(f"v_tol = {v_tol!r}: {label} needs 0 < v_tol <= {hi:g}")
    return v_tol


def _binomial(omega_n: float, zeta: float, order: int) -> ImpulseSequence:
    """ZV (order 1), ZVD (2), ZVDD (3): coefficients of (1 + K z)^order at T_d/2 spacing."""
    sq = math.sqrt(1.0 - zeta * zeta)
    k = math.exp(-zeta * math.pi / sq)
    a = np.array([math.comb(order, i) * k**i for i in range(order + 1)])
    t = np.arange(order + 1) * (math.pi / (omega_n * sq))
    return ImpulseSequence(a / a.sum(), t)


# --------------------------------------------------------------------------- families
def zv(omega_n: float, zeta: float) -> ImpulseSequence:
    """Zero-vibration (ZV) shaper: two impulses, V = 0 at the design pole.

    Parameters
    ----------
    omega_n : float
        Undamped natural frequency of the mode, rad/s, > 0.
    zeta : float
        Damping ratio, 0 <= zeta < 1.

    Returns
    -------
    ImpulseSequence
        A = [1, K] / (1 + K) at t = [0, pi / omega_d] s.

    Raises
    ------
    ShaperError
        If omega_n or zeta is out of range or not finite.

    Notes
    -----
    The paper's eq. (11) is wrong twice: it gives T1 = zeta pi / sqrt(1 - zeta^2), which is
    the exponent -ln K and not a time, and it swaps the amplitudes
    (A0 = K/(1+K), A1 = 1/(1+K)), which leaves a residual vibration of 1 - K (27 % at
    zeta = 0.1). The correct form (Singer and Seering 1990) is used here; at zeta = 0.1,
    A = [0.5783, 0.4217] (docs/design-notes.md, the paper's errors).

    References
    ----------
    N. C. Singer and W. P. Seering, "Preshaping command inputs to reduce system vibration",
    J. Dyn. Sys., Meas., Control 112(1), 1990.
    """
    omega_n, zeta = _check_pole("zv", omega_n, zeta)
    return _binomial(omega_n, zeta, 1)


def zvd(omega_n: float, zeta: float) -> ImpulseSequence:
    """Zero-vibration-and-derivative (ZVD) shaper: V = 0 and dV/domega = 0 at the pole.

    Parameters, errors and references as :func:`zv`; returns A = [1, 2K, K^2] / (1 + K)^2
    at t = [0, T_d/2, T_d] s.
    """
    omega_n, zeta = _check_pole("zvd", omega_n, zeta)
    return _binomial(omega_n, zeta, 2)


def zvdd(omega_n: float, zeta: float) -> ImpulseSequence:
    """ZVDD shaper: V and its first two frequency derivatives vanish at the pole.

    Parameters and errors as :func:`zv`; returns A = [1, 3K, 3K^2, K^3] / (1 + K)^3 at
    t = [0, T_d/2, T_d, 3T_d/2] s (the ZV shaper convolved with itself three times).
    """
    omega_n, zeta = _check_pole("zvdd", omega_n, zeta)
    return _binomial(omega_n, zeta, 3)


def mzv(omega_n: float, zeta: float, spacing: float = 0.375) -> ImpulseSequence:
    """Modified ZV (MZV) shaper: three impulses closer than T_d/2, V = 0 at the pole.

    Parameters
    ----------
    omega_n, zeta : float
        The pole, as for :func:`zv`.
    spacing : float, optional
        Time between consecutive impulses as a fraction s of the damped period T_d,
        1/4 < s <= 1/2. The default 3/8 is the MZV of Klipper (duration 3 T_d / 4);
        s = 1/3 gives three equal impulses at T_d/3 spacing (undamped), s = 1/2 is ZVD.

    Returns
    -------
    ImpulseSequence
        With psi = 2 pi s and K_s = exp(-2 pi s zeta / sqrt(1 - zeta^2)):
        A proportional to [1, -2 cos(psi) K_s, K_s^2] at t = [0, s T_d, 2 s T_d] s.

    Raises
    ------
    ShaperError
        If omega_n, zeta or spacing is out of range.

    Notes
    -----
    In the vector-diagram picture (Singhose et al. 1990) the impulses are vectors of
    length A_i exp(zeta omega_n t_i) at angle omega_d t_i; the K_s weighting makes those
    lengths [1, -2 cos psi, 1], whose sum at angles [0, psi, 2 psi] is zero for any psi. V
    at the design pole is therefore zero exactly, for every zeta. The robustness lies
    between ZV and ZVD and the duration is 2 s T_d.

    References
    ----------
    W. Singhose, W. Seering, N. Singer, "Shaping inputs to reduce vibration: a vector
    diagram approach", IEEE ICRA 1990. D. Butyugin, Klipper ``shaper_defs.py`` (MZV).
    """
    omega_n, zeta = _check_pole("mzv", omega_n, zeta)
    spacing = float(spacing)
    if not (0.25 < spacing <= 0.5):
        raise ShaperError(f"spacing = {spacing!r}: MZV needs 1/4 < spacing <= 1/2 (of T_d)")
    sq = math.sqrt(1.0 - zeta * zeta)
    ks = math.exp(-2.0 * math.pi * spacing * zeta / sq)
    a = np.array([1.0, -2.0 * math.cos(2.0 * math.pi * spacing) * ks, ks * ks])
    t = np.arange(3) * (spacing * 2.0 * math.pi / (omega_n * sq))
    return ImpulseSequence(a / a.sum(), t)


# ---- extra-insensitive family: defining constraints, solved in normalised time
# Each spec: number of impulses, hump ratios (1.0 = fixed at the design frequency, None =
# free unknown), zero ratios (likewise). At a hump V = V_tol and dV/domega = 0; at a zero
# the complex residual vanishes (2 real equations). The counts make the system square.
_EI_SPECS: dict[str, tuple[int, tuple[float | None, ...], tuple[float | None, ...]]] = {
    "ei": (3, (1.0,), (None, None)),
    "ei2": (4, (None, None), (None, 1.0, None)),
    "ei3": (5, (None, 1.0, None), (None, None, None, None)),
}


def _ei_undamped(kind: str, v: float) -> np.ndarray:
    """Closed-form undamped EI amplitudes (impulses at multiples of T/2)."""
    if kind == "ei":
        return np.array([(1 + v) / 4, (1 - v) / 2, (1 + v) / 4])
    if kind == "ei2":
        x = (v * v * (math.sqrt(1 - v * v) + 1)) ** (1.0 / 3.0)
        a1 = (3 * x * x + 2 * x + 3 * v * v) / (16 * x)
        return np.array([a1, 0.5 - a1, 0.5 - a1, a1])
    a1 = (1 + 3 * v + 2 * math.sqrt(2 * v * (v + 1))) / 16
    a2 = (1 - v) / 4
    return np.array([a1, a2, 1 - 2 * (a1 + a2), a2, a1])


def _ei_residual(x: np.ndarray, kind: str, zeta: float, v_tol: float) -> np.ndarray:
    """The EI-family equations at x = [A_1..A_n, tau_2..tau_n, free hump ratios, free zero
    ratios] (omega_n = 1): sum A - 1; per hump V - V_tol and dV/dr; per zero Re Z, Im Z.

    Z(r) as :func:`residual_phasor` writes it, for every hump and zero ratio in one array
    operation (the root finder calls this a few thousand times per design)."""
    n, humps, zeros = _EI_SPECS[kind]
    a = x[:n]
    tau = np.concatenate(([0.0], x[n:2 * n - 1]))
    k = 2 * n - 1
    r = np.empty(len(humps) + len(zeros))
    for i, fixed in enumerate(humps + zeros):
        if fixed is None:
            r[i], k = x[k], k + 1
        else:
            r[i] = fixed
    g = -zeta * (tau[-1] - tau) + 1j * math.sqrt(1.0 - zeta * zeta) * tau
    terms = np.exp(r[:, None] * g[None, :]) * a[None, :]
    z = terms.sum(axis=1)
    nh = len(humps)
    dz = (terms[:nh] * g[None, :]).sum(axis=1)
    mag = np.abs(z[:nh])
    res = np.empty(1 + 2 * len(r))
    res[0] = a.sum() - 1.0
    res[1:1 + 2 * nh:2] = mag - v_tol                              # V - V_tol
    res[2:2 + 2 * nh:2] = (z[:nh].conjugate() * dz).real / mag     # dV/dr
    res[1 + 2 * nh::2] = z[nh:].real
    res[2 + 2 * nh::2] = z[nh:].imag
    return res


def _local_extrema(a: np.ndarray, tau: np.ndarray, zeta: float,
                   r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grid ratios of the interior local minima and maxima of V."""
    v = np.abs(residual_phasor(a, tau, r, zeta))
    mins = np.flatnonzero((v[1:-1] <= v[:-2]) & (v[1:-1] < v[2:])) + 1
    maxs = np.flatnonzero((v[1:-1] >= v[:-2]) & (v[1:-1] > v[2:])) + 1
    return r[mins], r[maxs]


_EI_STEP = 0.02
_EI_PATHS: dict[tuple[str, float], list] = {}   # (kind, v_tol) -> [(zeta_j, x_j or None)]
_EI_LOCK = threading.Lock()


def _ei_continuation(x0: np.ndarray, zeta: float, solve) -> tuple[np.ndarray | None, float]:
    """Continuation in zeta from 0 with steps of at most _EI_STEP, halved when Newton fails."""
    z_done, step = 0.0, _EI_STEP
    x = solve(x0, 0.0)
    while x is not None and z_done < zeta:
        z_next = min(zeta, z_done + step)
        x_next = solve(x, z_next)
        if x_next is not None:
            x, z_done, step = x_next, z_next, min(2.0 * step, _EI_STEP)
        elif step > 1e-4:
            step /= 2.0
        else:
            break
    return x, z_done


def _ei_regular_path(kind: str, zeta: float, v_tol: float, x0: np.ndarray,
                     solve) -> tuple[np.ndarray | None, float]:
    """What _ei_continuation gives when none of its steps fails, from the kept regular path
    (zeta_j = zeta_(j-1) + _EI_STEP, the same floats the continuation adds up); (None, 0) when a
    step fails, for the caller to run the full continuation."""
    with _EI_LOCK:
        path = _EI_PATHS.setdefault((kind, v_tol), [])
        if not path:
            path.append((0.0, solve(x0, 0.0)))
        while path[-1][1] is not None and path[-1][0] + _EI_STEP < zeta:
            z_last, x_last = path[-1]
            z_next = z_last + _EI_STEP
            path.append((z_next, solve(x_last, z_next)))
        j = 0
        while j + 1 < len(path) and path[j + 1][0] < zeta:
            j += 1
        if any(x is None for _, x in path[:j + 1]):
            return None, 0.0
        z_j, x_j = path[j]
    if z_j >= zeta:                      # zeta = 0: the undamped solution itself
        return x_j, z_j
    x = solve(x_j, zeta)
    return (x, zeta) if x is not None else (None, 0.0)


@functools.lru_cache(maxsize=64)
def _ei_problem(kind: str, v_tol: float):
    """The EI-family equations for omega_n = 1: the undamped start x0, ``solve(x, zeta)`` (Newton
    from x; None when it loses the branch) and ``plausible(x)``."""
    n, humps, zeros = _EI_SPECS[kind]
    a0 = _ei_undamped(kind, v_tol)
    tau0 = np.arange(n) * math.pi
    mins, maxs = _local_extrema(a0, tau0, 0.0, np.linspace(0.2, 1.8, 16001))

    def nearest(cands: np.ndarray, count: int) -> list[float]:
        cands = cands[np.abs(cands - 1.0) > 1e-3]
        return sorted(cands[np.argsort(np.abs(cands - 1.0))][:count].tolist())

    x0 = np.concatenate((a0, tau0[1:], nearest(maxs, humps.count(None)), nearest(mins, zeros.count(None))))

    def plausible(x: np.ndarray) -> bool:
        return bool(np.all(np.isfinite(x)) and np.all(x[:n] > 0) and np.all(x[2 * n - 1:] > 0)
                    and np.all(np.diff(np.concatenate(([0.0], x[n:2 * n - 1]))) > 0))

    def solve(x: np.ndarray, z: float) -> np.ndarray | None:
        from scipy.optimize import root

        sol = root(_ei_residual, x, args=(kind, z, v_tol), method="hybr",
                   options={"xtol": 1e-14})
        ok = plausible(sol.x) and np.max(np.abs(_ei_residual(sol.x, kind, z, v_tol))) <= 1e-10
        return sol.x if ok else None

    return x0, solve, plausible


@_memo(maxsize=512)
def _ei_normalised(kind: str, zeta: float, v_tol: float) -> tuple[tuple[float, ...], ...]:
    """EI-family design for omega_n = 1: (amplitudes, times, free hump/zero ratios)."""
    n = _EI_SPECS[kind][0]
    x0, solve, plausible = _ei_problem(kind, v_tol)
    label = SHAPERS[kind].label

    # Continuation in zeta from the (polished) undamped closed form; the step is halved
    # whenever Newton loses the branch. Its regular path (steps of 0.02 from 0) is the same for
    # every zeta, so it is kept (_ei_regular_path) and a design solves only its last step; where
    # that path fails, the full continuation runs. Either way the result is the one the full
    # continuation gives, bit for bit, whatever was designed before.
    with np.errstate(over="ignore", invalid="ignore"):
        x, z_done = _ei_regular_path(kind, zeta, v_tol, x0, solve)
        if x is None:
            x, z_done = _ei_continuation(x0, zeta, solve)
    if x is None:
        raise ShaperError(f"v_tol = {v_tol!r}: the undamped {label} constraints have no "
                          f"solution; use a smaller v_tol")
    res = np.max(np.abs(_ei_residual(x, kind, zeta, v_tol)))
    a, tau = x[:n], np.concatenate(([0.0], x[n:2 * n - 1]))
    if not (z_done == zeta and res <= EI_EQUATION_TOL and plausible(x)):
        raise ShaperError(
            f"zeta = {zeta!r}, v_tol = {v_tol!r}: the {label} constraints could not be solved "
            f"(continuation stopped at zeta = {z_done:.4g}); use a smaller zeta or v_tol")
    return tuple(a.tolist()), tuple(tau.tolist()), tuple(x[2 * n - 1:].tolist())


def _ei_design(kind: str, omega_n: float, zeta: float, v_tol: float) -> ImpulseSequence:
    omega_n, zeta = _check_pole(kind, omega_n, zeta)
    v_tol = _check_v_tol(SHAPERS[kind].label, v_tol, 0.2)
    a, tau, _ = _ei_normalised(kind, zeta, v_tol)
    return ImpulseSequence(a, np.asarray(tau) / omega_n)


def ei(omega_n: float, zeta: float, v_tol: float = 0.05) -> ImpulseSequence:
    """Extra-insensitive (EI) shaper: three impulses, V <= V_tol over a wide band.

    Parameters
    ----------
    omega_n : float
        Undamped natural frequency, rad/s, > 0.
    zeta : float
        Damping ratio, 0 <= zeta < 0.5 (for v_tol <= 0.15; v_tol = 0.2: zeta <= 0.45).
    v_tol : float, optional
        Tolerable residual vibration V_tol as a fraction (0.05 = 5 %), 0 < v_tol <= 0.2.

    Returns
    -------
    ImpulseSequence
        Three impulses, t_1 = 0.

    Raises
    ------
    ShaperError
        If an argument is out of range or the constraints cannot be solved (the continuation
        loses the solution branch: where a free zero runs off to high frequency the design
        stops existing; the message says at which zeta).

    Notes
    -----
    Defining constraints (Singhose et al. 1996): sum A = 1; at the design frequency
    V(omega_n) = V_tol and dV/domega = 0 (the hump); V = 0 at two frequencies, one on each
    side. V is therefore *not* zero at omega_n: it equals V_tol there and stays below V_tol
    between the two zeros. At zeta = 0 the solution is the closed form
    A = [(1 + V)/4, (1 - V)/2, (1 + V)/4] at [0, T/2, T]; for zeta > 0 the constraints are
    solved with scipy.optimize.root (Powell hybrid), continued in zeta from that closed form
    with an adaptive step, to 1e-12 (:data:`EI_EQUATION_TOL`); designs are cached per
    (zeta, v_tol), a first design costs 10-150 ms. The result agrees with Singhose's damped
    curve fit (as used in Klipper) to the fit's accuracy. 5 % insensitivity width at
    zeta = 0: 0.40 omega_n.

    References
    ----------
    W. Singhose, S. Derezinski, N. Singer, "Extra-insensitive input shapers for controlling
    flexible spacecraft", J. Guid. Control Dyn. 19(2), 1996.
    """
    return _ei_design("ei", omega_n, zeta, v_tol)


def ei2(omega_n: float, zeta: float, v_tol: float = 0.05) -> ImpulseSequence:
    """Two-hump extra-insensitive shaper: four impulses.

    Parameters
    ----------
    omega_n, v_tol : float
        As for :func:`ei`.
    zeta : float
        Damping ratio, 0 <= zeta < 0.35 (for v_tol <= 0.05; the design ceases to exist
        above zeta = 0.29 for v_tol = 0.1 and above 0.2 for v_tol = 0.2).

    Returns
    -------
    ImpulseSequence
        Four impulses, t_1 = 0.

    Raises
    ------
    ShaperError
        If an argument is out of range or the constraints cannot be solved.

    Notes
    -----
    Defining constraints: sum A = 1; V(omega_n) = 0 at the design frequency; two humps
    (frequencies free) with V = V_tol and dV/domega = 0; V = 0 at one frequency outside each
    hump. Undamped closed form: X = (V^2 (sqrt(1 - V^2) + 1))^(1/3),
    A_1 = A_4 = (3X^2 + 2X + 3V^2)/(16 X), A_2 = A_3 = 1/2 - A_1 at [0, T/2, T, 3T/2]; damped
    by continuation as in :func:`ei`. 5 % width at zeta = 0: 0.73 omega_n.

    References
    ----------
    W. Singhose, L. Porter, T. Tuttle, N. Singer, "Vibration reduction using multi-hump
    input shapers", J. Dyn. Sys., Meas., Control 119(2), 1997.
    """
    return _ei_design("ei2", omega_n, zeta, v_tol)


def ei3(omega_n: float, zeta: float, v_tol: float = 0.05) -> ImpulseSequence:
    """Three-hump extra-insensitive shaper: five impulses (t_1 = 0).

    Arguments and errors as :func:`ei2`, but 0 <= zeta < 0.25 (for v_tol <= 0.05; above
    zeta = 0.2 for v_tol = 0.1 and above 0.13 for v_tol = 0.2 the design ceases to exist).

    Notes
    -----
    Defining constraints: sum A = 1; the middle hump at the design frequency,
    V(omega_n) = V_tol and dV/domega = 0; two side humps (free) with V = V_tol and
    dV/domega = 0; V = 0 at four frequencies, one on each side of every hump. Undamped
    closed form: A_1 = A_5 = (1 + 3V + 2 sqrt(2V(V + 1)))/16, A_2 = A_4 = (1 - V)/4,
    A_3 = 1 - 2(A_1 + A_2) at multiples of T/2; damped by continuation as in :func:`ei`.
    5 % width at zeta = 0: 0.96 omega_n.

    References
    ----------
    Singhose, Porter, Tuttle and Singer 1997 (see :func:`ei2`).
    """
    return _ei_design("ei3", omega_n, zeta, v_tol)


# ---- specified insensitivity
def _band_peak(a: np.ndarray, tau: np.ndarray, zeta: float, lo: float,
               hi: float) -> tuple[float, np.ndarray]:
    """Max of V over [lo, hi] (omega_n = 1) and the ratios of the local maxima (refined)."""
    from scipy.optimize import minimize_scalar       # scipy: only where a design needs it

    r = np.linspace(lo, hi, 4001)
    v = np.abs(residual_phasor(a, tau, r, zeta))
    inner = np.flatnonzero((v[1:-1] >= v[:-2]) & (v[1:-1] >= v[2:])) + 1
    peaks = [(v[0], lo), (v[-1], hi)]
    for i in inner:
        res = minimize_scalar(lambda x: -abs(residual_phasor(a, tau, np.array([x]), zeta)[0]),
                              bounds=(r[i - 1], r[i + 1]), method="bounded",
                              options={"xatol": 1e-13})
        peaks.append((max(-res.fun, v[i]), res.x if -res.fun >= v[i] else r[i]))
    vals = np.array([p[0] for p in peaks])
    return float(vals.max()), np.array([p[1] for p in peaks])


def _si_lp(zeta: float, r: np.ndarray, m: int, dtau: float,
           n_dir: int = 16) -> tuple[np.ndarray, float]:
    """Amplitudes on the grid j dtau, j = 0..m, minimising max V over r (polygon bound)."""
    tau = np.arange(m + 1) * dtau
    sq = math.sqrt(1.0 - zeta * zeta)
    e = np.exp(r[:, None] * (-zeta * (tau[-1] - tau) + 1j * sq * tau)[None, :])
    phis = np.exp(-2j * math.pi * np.arange(n_dir) / n_dir)
    rows = (e[:, None, :] * phis[None, :, None]).real.reshape(-1, m + 1)
    a_ub = np.hstack((rows, -np.ones((rows.shape[0], 1))))
    a_eq = np.concatenate((np.ones(m + 1), [0.0]))[None, :]
    c = np.zeros(m + 2)
    c[-1] = 1.0
    from scipy.optimize import linprog

    res = linprog(c, A_ub=a_ub, b_ub=np.zeros(rows.shape[0]), A_eq=a_eq, b_eq=[1.0],
                  bounds=[(0.0, None)] * (m + 2), method="highs")
    if res.status != 0:
        return np.zeros(m + 1), math.inf
    return res.x[:-1], float(res.x[-1]) / math.cos(math.pi / n_dir)


def _resize(a: np.ndarray, tau: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Merge the closest pair (weighted mean time) or split the largest impulse in two
    (at the same time) until there are ``n`` impulses."""
    amps, times = a.tolist(), tau.tolist()
    while len(amps) > n:
        i = int(np.argmin(np.diff(times)))
        total = amps[i] + amps[i + 1]
        times[i] = (amps[i] * times[i] + amps[i + 1] * times[i + 1]) / total
        amps[i] = total
        del amps[i + 1], times[i + 1]
    while len(amps) < n:
        i = int(np.argmax(amps))
        amps[i] /= 2.0
        amps.insert(i + 1, amps[i])
        times.insert(i + 1, times[i])
    t = np.array(times)
    return np.array(amps) / np.sum(amps), t - t[0]


def _si_slsqp(a0: np.ndarray, tau0: np.ndarray, zeta: float, r_con: np.ndarray,
              v_bound: float) -> tuple[np.ndarray, np.ndarray]:
    """One SLSQP run: minimise the last impulse time s.t. V(r_con) <= v_bound (omega_n = 1)."""
    n = a0.size
    sq = math.sqrt(1.0 - zeta * zeta)
    rr = r_con[:, None]

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return x[:n], np.concatenate(([0.0], x[n:]))

    def v_con(x: np.ndarray) -> np.ndarray:
        z = residual_phasor(*unpack(x), r_con, zeta)
        return 1.0 - (z.real**2 + z.imag**2) / v_bound**2

    def v_jac(x: np.ndarray) -> np.ndarray:
        a, tau = unpack(x)
        e = np.exp(rr * (-zeta * (tau[-1] - tau) + 1j * sq * tau)[None, :])  # dZ/dA
        z = e @ a
        dz_dt = (a[None, :] * rr * complex(zeta, sq)) * e
        dz_dt[:, -1] -= zeta * r_con * z  # every term carries exp(-zeta r tau_N)
        dz = np.hstack((e, dz_dt[:, 1:]))
        return -2.0 * (z.conjugate()[:, None] * dz).real / v_bound**2

    order = np.zeros((n - 1, 2 * n - 1))  # tau_{i+1} - tau_i >= 0
    for i in range(n - 1):
        order[i, n + i] = 1.0
        if i > 0:
            order[i, n + i - 1] = -1.0
    ones = np.concatenate((np.ones(n), np.zeros(n - 1)))[None, :]
    grad = np.zeros(2 * n - 1)
    grad[-1] = 1.0
    cons = [
        {"type": "eq", "fun": lambda x: np.array([x[:n].sum() - 1.0]), "jac": lambda x: ones},
        {"type": "ineq", "fun": lambda x: order @ x, "jac": lambda x: order},
        {"type": "ineq", "fun": v_con, "jac": v_jac},
    ]
    from scipy.optimize import minimize

    res = minimize(lambda x: x[-1], np.concatenate((a0, tau0[1:])), jac=lambda x: grad,
                   method="SLSQP", bounds=[(0.0, 1.0)] * n + [(0.0, None)] * (n - 1),
                   constraints=cons, options={"maxiter": 200, "ftol": 1e-13})
    a, tau = unpack(res.x)
    a = np.clip(a, 0.0, None)
    tau = np.maximum.accumulate(np.clip(tau, 0.0, None))  # round-off of tied times
    return a / a.sum(), tau


def _si_refine(a: np.ndarray, tau: np.ndarray, zeta: float, lo: float, hi: float,
               v_tol: float, merge: bool) -> tuple[np.ndarray, np.ndarray] | None:
    """Exchange loop: SLSQP on a set of ratios, add the band's peaks of V, repeat.

    With ``merge``, impulses that vanish (A < 1e-10) or coincide (times within 1e-6 / omega_n)
    are merged between rounds: they make the problem degenerate and SLSQP slow.
    """
    r_con = np.linspace(lo, hi, 41)
    for _ in range(10):
        # A 1e-7 relative margin absorbs SLSQP's constraint tolerance.
        a, tau = _si_slsqp(a, tau, zeta, r_con, v_tol * (1.0 - 1e-7))
        if merge:
            keep = a >= 1e-10
            a, tau = a[keep], tau[keep] - tau[keep][0]
            group = np.cumsum(np.concatenate(([True], np.diff(tau) > 1e-6))) - 1
            w = np.bincount(group, weights=a)
            a, tau = w / w.sum(), np.bincount(group, weights=a * tau) / w
        vmax, peaks = _band_peak(a, tau, zeta, lo, hi)
        if vmax <= v_tol:
            return a, tau
        r_con = np.union1d(r_con, peaks)
    return None


#: The shortest feasible grid of the SI designs made, by (band low, band high, v_tol, zeta): the
#: next design's search starts at the nearest one's (a nearby band and damping need the same
#: grid or a neighbour).
_SI_GRID_GUESS: dict[tuple[float, float, float, float], int] = {}
#: Longest grid searched: 40 damped periods of 32 steps.
_SI_MAX_GRID = 32 * 40


def _si_shortest_grid(ok, guess: int, lo: float, hi: float, v_tol: float, step: int = 1) -> int:
    """The smallest m >= 1 with ok(m) (the LP on the grid j T_d/32, j = 0..m, meets v_tol).

    ok is monotone (a longer grid holds every shorter grid's sequences), so the answer does
    not depend on ``guess``, only the number of LPs does: gallop from the guess (first step
    ``step``, doubling) to a bracket (ok(hi) and not ok(lo), lo = 0 standing for "known
    infeasible"), then bisect.
    """
    g = min(max(int(guess), 1), _SI_MAX_GRID)
    first = max(int(step), 1)
    if ok(g):
        m_hi, step = g, first
        while True:
            m_lo = max(m_hi - step, 0)
            if m_lo == 0 or not ok(m_lo):
                break
            m_hi, step = m_lo, 2 * step
    else:
        m_lo, step = g, first
        while True:
            m_hi = min(m_lo + step, _SI_MAX_GRID)
            if ok(m_hi):
                break
            if m_hi >= _SI_MAX_GRID:
                raise ShaperError(
                    f"band = ({lo:g}, {hi:g}), v_tol = {v_tol!r}: no SI shaper shorter than "
                    f"40 damped periods keeps V <= v_tol over the band")
            m_lo, step = m_hi, 2 * step
    while m_hi - m_lo > 1:
        mid = (m_lo + m_hi) // 2
        m_lo, m_hi = (m_lo, mid) if ok(mid) else (mid, m_hi)
    return m_hi


@_memo(maxsize=256)
def _si_normalised(zeta: float, lo: float, hi: float, v_tol: float,
                   n_impulses: int | None) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """SI design for omega_n = 1: (amplitudes, times)."""
    sq = math.sqrt(1.0 - zeta * zeta)
    dtau = 2.0 * math.pi / sq / 32.0  # T_d / 32
    r_lp = np.linspace(lo, hi, 64)
    feasible = {}

    def ok(m: int) -> bool:
        if m not in feasible:
            feasible[m] = _si_lp(zeta, r_lp, m, dtau)
        return feasible[m][1] <= v_tol

    near = [(abs(k[0] - lo) + abs(k[1] - hi) + abs(k[3] - zeta), m) for k, m in _SI_GRID_GUESS.items()
            if k[2] == v_tol]
    m_hi = (_si_shortest_grid(ok, min(near)[1], lo, hi, v_tol) if near
            else _si_shortest_grid(ok, 16, lo, hi, v_tol, step=16))
    _SI_GRID_GUESS[(lo, hi, v_tol, zeta)] = m_hi
    a_grid = feasible[m_hi][0]
    nz = np.flatnonzero(a_grid > 1e-9 * a_grid.max())
    refined = _si_refine(a_grid[nz] / a_grid[nz].sum(), (nz - nz[0]) * dtau, zeta, lo, hi,
                         v_tol, merge=True)
    if refined is not None and n_impulses is not None and n_impulses != refined[0].size:
        refined = _si_refine(*_resize(*refined, n_impulses), zeta, lo, hi, v_tol, merge=False)
    if refined is None:
        raise ShaperError(
            f"band = ({lo:g}, {hi:g}), v_tol = {v_tol!r}, n_impulses = {n_impulses!r}: the SI "
            f"optimisation found no sequence with V <= v_tol over the band")
    a, tau = refined
    return tuple(a.tolist()), tuple(tau.tolist())


def si(omega_n: float, zeta: float, band: tuple[float, float] = (0.7, 1.3),
       v_tol: float = 0.05, n_impulses: int | None = None) -> ImpulseSequence:
    """Specified-insensitivity (SI) shaper: shortest sequence with V <= V_tol over a band.

    Parameters
    ----------
    omega_n : float
        Nominal undamped natural frequency, rad/s, > 0.
    zeta : float
        Damping ratio assumed over the whole band, 0 <= zeta < 0.5.
    band : tuple of float, optional
        (low, high) frequency band as ratios of omega_n, 0 < low < high.
    v_tol : float, optional
        Tolerable residual vibration (fraction), 0 < v_tol < 1.
    n_impulses : int, optional
        Number of impulses; by default as many as the optimum needs. Asking for more than
        that gives coincident impulses (they cannot shorten the design); asking for fewer
        raises ShaperError if no such sequence covers the band.

    Returns
    -------
    ImpulseSequence
        Non-negative amplitudes summing to 1, t_1 = 0, and V(omega) <= v_tol for every
        omega in the band (checked on a 4001-point grid with each local maximum refined by a
        bounded scalar search to 1e-13).

    Raises
    ------
    ShaperError
        If an argument is out of range or no sequence satisfying the bound is found.

    Notes
    -----
    Two stages, in time normalised by omega_n. (1) Linear programme (HiGHS) on a time grid
    of T_d/32: minimise max V over 64 band frequencies, with |Z| bounded through an
    inscribed 16-gon, and bisect on the grid duration for the shortest feasible one.
    (2) Each nonzero grid amplitude becomes an impulse, and SLSQP minimises the last
    impulse time over free amplitudes (>= 0, sum 1) and times (ordered), subject to
    V^2 <= (V_tol (1 - 1e-7))^2 on 41 band frequencies; impulses that vanish or coincide are
    merged, the band's local maxima of V are added to the constraint set, and SLSQP runs
    again until the whole band satisfies the bound (an exchange method for the
    semi-infinite constraint). The result is a local optimum of duration; it is not
    unique, e.g. at zeta = 0 over (0.7, 1.3) it is a time-compressed 2-hump EI. A first
    design costs 0.1-0.5 s; designs are cached per (zeta, band, v_tol, n_impulses).

    References
    ----------
    W. Singhose, W. Seering, N. Singer, "Input shaping for vibration reduction with
    specified insensitivity to modeling errors", Japan-USA Symp. on Flexible Automation, 1996.
    """
    omega_n, zeta = _check_pole("si", omega_n, zeta)
    try:
        lo, hi = (float(b) for b in band)
    except (TypeError, ValueError):
        raise ShaperError(f"band = {band!r}: SI needs a (low, high) pair of ratios") from None
    if not (0.0 < lo < hi and math.isfinite(hi)):
        raise ShaperError(f"band = {band!r}: SI needs 0 < low < high (ratios of omega_n)")
    v_tol = float(v_tol)
    if not (0.0 < v_tol < 1.0):
        raise ShaperError(f"v_tol = {v_tol!r}: SI needs 0 < v_tol < 1")
    if n_impulses is not None and (int(n_impulses) != n_impulses or n_impulses < 2):
        raise ShaperError(f"n_impulses = {n_impulses!r}: SI needs an integer >= 2 or None")
    a, tau = _si_normalised(zeta, lo, hi, v_tol,
                            None if n_impulses is None else int(n_impulses))
    return ImpulseSequence(a, np.asarray(tau) / omega_n)


# --------------------------------------------------------------------------- registry
@dataclass(frozen=True)
class ShaperFamily:
    """Registry entry of a shaper family.

    Attributes
    ----------
    name : str
        Registry key (``"zv"``, ...).
    label : str
        Display name used in messages (``"ZV"``, ``"2-hump EI"``).
    function : callable
        ``function(omega_n, zeta, **options) -> ImpulseSequence``.
    zeta_range : tuple of float
        Damping ratios (lo, hi) where the design is valid: lo <= zeta < hi.
    description : str
        One line for help texts.
    n_impulses : int or None
        Number of impulses, or None where the options decide (SI).
    takes_v_tol : bool
        Whether ``function`` takes ``v_tol`` (EI family, SI).
    """

    name: str
    label: str
    function: Callable[..., ImpulseSequence]
    zeta_range: tuple[float, float]
    description: str
    n_impulses: int | None
    takes_v_tol: bool = False    # the design takes the tolerable residual vibration v_tol

    def design(self, omega_n: float, zeta: float, **options: Any) -> ImpulseSequence:
        """Shorthand for ``self.function(omega_n, zeta, **options)``."""
        return self.function(omega_n, zeta, **options)


SHAPERS: dict[str, ShaperFamily] = {
    f.name: f for f in (
        ShaperFamily("zv", "ZV", zv, (0.0, 1.0),
                     "zero vibration at the pole; shortest (T_d/2), least robust", 2),
        ShaperFamily("zvd", "ZVD", zvd, (0.0, 1.0),
                     "zero vibration and slope at the pole; duration T_d", 3),
        ShaperFamily("zvdd", "ZVDD", zvdd, (0.0, 1.0),
                     "zero vibration, slope and curvature at the pole; duration 3T_d/2", 4),
        ShaperFamily("mzv", "MZV", mzv, (0.0, 1.0),
                     "modified ZV, three impulses at 3T_d/8 spacing; between ZV and ZVD", 3),
        ShaperFamily("ei", "EI", ei, (0.0, 0.5),
                     "extra-insensitive: V <= V_tol over ~0.4 omega_n; duration ~T_d", 3, True),
        ShaperFamily("ei2", "2-hump EI", ei2, (0.0, 0.35),
                     "two-hump EI: V <= V_tol over ~0.73 omega_n; duration ~3T_d/2", 4, True),
        ShaperFamily("ei3", "3-hump EI", ei3, (0.0, 0.25),
                     "three-hump EI: V <= V_tol over ~0.96 omega_n; duration ~2T_d", 5, True),
        ShaperFamily("si", "SI", si, (0.0, 0.5),
                     "specified insensitivity: shortest with V <= V_tol over a band", None, True),
    )
}


def design_cache() -> dict:
    """What this process has solved of the numerical designs (SI, the EI family), as a picklable
    snapshot for :func:`seed_design_cache` in another process (a study's workers): they then
    look those designs up instead of solving them again, and get them bit for bit."""
    with _EI_LOCK:
        paths = {k: list(v) for k, v in _EI_PATHS.items()}
    return {"si": _si_normalised.entries(), "ei": _ei_normalised.entries(), "ei_paths": paths,
            "si_grids": dict(_SI_GRID_GUESS)}


def seed_design_cache(snapshot: Mapping[str, Any]) -> None:
    """Add a :func:`design_cache` snapshot to this process's designs (idempotent: the designs are
    pure functions of their arguments, so an entry made here equals the one given)."""
    _si_normalised._store(snapshot.get("si", {}))
    _ei_normalised._store(snapshot.get("ei", {}))
    _SI_GRID_GUESS.update(snapshot.get("si_grids", {}))
    with _EI_LOCK:
        for key, path in snapshot.get("ei_paths", {}).items():
            if len(path) > len(_EI_PATHS.get(key, ())):      # a longer run of the same steps
                _EI_PATHS[key] = list(path)


def get_family(name: str | ShaperFamily) -> ShaperFamily:
    """The registry entry for ``name`` (case-insensitive); ShaperError if unknown."""
    if isinstance(name, ShaperFamily):
        return name
    try:
        return SHAPERS[str(name).lower()]
    except KeyError:
        raise ShaperError(
            f"shaper = {name!r}: unknown; choose one of {', '.join(SHAPERS)}") from None


def design(name: str | ShaperFamily, omega_n: float, zeta: float,
           **options: Any) -> ImpulseSequence:
    """Design a single-mode shaper of family ``name`` for (omega_n [rad/s], zeta)."""
    return get_family(name).design(omega_n, zeta, **options)


def from_pole(s: complex) -> tuple[float, float]:
    """Natural frequency and damping ratio of a complex pole.

    Parameters
    ----------
    s : complex
        Pole -zeta omega_n +/- j omega_n sqrt(1 - zeta^2), rad/s (either sign of the
        imaginary part).

    Returns
    -------
    omega_n : float
        |s|, rad/s.
    zeta : float
        -Re(s) / |s| (negative for an unstable pole; the families reject it).

    Raises
    ------
    ShaperError
        If ``s`` is zero or not finite.
    """
    s = complex(s)
    if not (math.isfinite(s.real) and math.isfinite(s.imag)) or s == 0:
        raise ShaperError(f"pole s = {s!r}: needs a finite, nonzero complex number")
    w = abs(s)
    return w, -s.real / w


def multi_mode(family: str | ShaperFamily,
               poles_list: Iterable[complex | tuple[float, float]],
               **options: Any) -> ImpulseSequence:
    """Multi-mode shaper: convolution of one single-mode shaper per pole.

    Parameters
    ----------
    family : str or ShaperFamily
        Family key (``"zv"``, ...) or registry entry, used for every mode.
    poles_list : iterable
        Modes, each an ``(omega_n [rad/s], zeta)`` pair or a complex pole (see
        :func:`from_pole`).
    **options
        Passed to the family function for every mode.

    Returns
    -------
    ImpulseSequence
        The convolution (see :meth:`ImpulseSequence.convolve`); V is zero (or <= V_tol, for
        the EI/SI families) at every mode, since V of a convolution is the product of the
        factors' V.

    Raises
    ------
    ShaperError
        If the list is empty or a mode is invalid for the family.
    """
    fam = get_family(family)
    seqs = []
    for pole in poles_list:
        if isinstance(pole, (complex, np.complexfloating)):
            omega_n, zeta = from_pole(pole)
        else:
            try:
                omega_n, zeta = pole
            except (TypeError, ValueError):
                raise ShaperError(
                    f"pole {pole!r}: needs (omega_n, zeta) or a complex pole") from None
        seqs.append(fam.design(omega_n, zeta, **options))
    if not seqs:
        raise ShaperError("poles_list is empty: a multi-mode shaper needs at least one mode")
    return functools.reduce(ImpulseSequence.convolve, seqs)
