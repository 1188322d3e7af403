"""The graph's protocols without ROS: what the nodes decide, as plain classes with unit tests.

Both sides of each protocol use these, so they live in the interface package:

* :class:`Lockstep` -- the plant's side of lockstep: which state is outstanding, which
  effort_command answers it, when to re-publish (quietly while the loop has never closed,
  with a warning after), and the recorders' window (:class:`RecorderWindow`);
* :class:`RecorderWindow` -- a recorder acknowledges the last step it holds on every
  stream topic; the plant does not run more than ``window`` steps ahead of the slowest
  live recorder (one that stops acknowledging for ``timeout`` s is left behind, and
  rejoins with its next acknowledgement);
* :class:`TickClock` -- the realtime plant's timer: periods due per tick, missed periods,
  jitter and the 1 s settling before the statistics count;
* :class:`LatencyLog` -- state out -> its effort_command in, per step;
* :class:`ReferenceHold` -- the controller's watchdog: hold the last reference after a
  timeout, wait quietly before the first one;
* :class:`TokenBucket` -- the goal-rate limiter;
* :class:`StreamGaps` -- steps missing from a recorded stream (gaps in the stamp sequence);
* :class:`Percentiles` -- O(1) running p50/p99/max of durations.

Times are plain floats in seconds from a monotonic clock, passed in (``now``), so every
class is deterministic under test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Percentiles", "TokenBucket", "LatencyLog", "TickClock", "RecorderWindow", "Lockstep",
           "ReferenceHold", "StreamGaps", "RECORDER_WINDOW"]

#: Steps the lockstep plant may run ahead of a recorder's acknowledgement. Below the stream
#: topics' publisher history (100), so that no sample a recorder has not taken is overwritten.
RECORDER_WINDOW = 50


class Percentiles:
    """Running p50/p99/max of durations (s) in O(1) per sample, for 1 kHz loops: a histogram of
    400 log-spaced bins from 1 us to 10 s (3.5 % wide), no per-sample Python objects kept."""

    LO, DECADES, BINS = 1e-6, 7.0, 400

    def __init__(self) -> None:
        self.counts, self.n, self.max = np.zeros(self.BINS + 1, dtype=np.int64), 0, 0.0
        self._scale = self.BINS / (self.DECADES * math.log(10.0))

    def add(self, seconds: float) -> None:
        i = int(math.log(seconds / self.LO) * self._scale) if seconds > self.LO else 0
        self.counts[min(max(i, 0), self.BINS)] += 1
        self.n += 1
        self.max = max(self.max, seconds)

    def quantile(self, q: float) -> float | None:
        """The q-quantile (0..1), as the upper edge of its bin, in s; None before any sample."""
        if not self.n:
            return None
        i = int(np.searchsorted(np.cumsum(self.counts), q * self.n))
        return min(self.LO * 10.0 ** ((i + 1) * self.DECADES / self.BINS), self.max)

    def summary_us(self) -> dict:
        """{"p50", "p99", "max"} in us (None before any sample) and the count "n"."""
        us = [None if v is None else 1e6 * v for v in (self.quantile(0.5), self.quantile(0.99),
                                                       self.max if self.n else None)]
        return {"p50": us[0], "p99": us[1], "max": us[2], "n": self.n}


class TokenBucket:
    """At most ``rate`` events per second on average, bursts of up to ``burst`` (default rate).

    ``take(now)`` spends one token if there is one (True) and refills at ``rate`` tokens/s
    up to ``burst``; the bucket starts full.
    """

    def __init__(self, rate: float, burst: float | None = None) -> None:
        if not rate > 0:
            raise ValueError(f"rate = {rate!r}: expected > 0")
        self.rate = float(rate)
        self.burst = float(rate if burst is None else burst)
        if not self.burst >= 1:
            raise ValueError(f"burst = {burst!r}: expected >= 1")
        self.tokens, self.last = self.burst, None

    def take(self, now: float) -> bool:
        if self.last is not None and now > self.last:
            self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now if self.last is None else max(self.last, now)
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


class LatencyLog:
    """Time from a state going out to the effort_command stamped with it coming in."""

    SIZE = 256

    def __init__(self) -> None:
        self.sent_at = np.zeros(self.SIZE)
        self.latency = Percentiles()

    def sent(self, k: int, now: float) -> None:
        self.sent_at[k % self.SIZE] = now

    def answered(self, k: int, k_now: int, now: float) -> None:
        """An effort_command for step k arrived while the plant is at step k_now."""
        if 0 <= k_now - k < self.SIZE:
            self.latency.add(now - self.sent_at[k % self.SIZE])


class TickClock:
    """The realtime plant's timer: how many periods of h are due at each tick.

    Due periods are counted from the first tick to the nearest period; after a late tick
    more than one is due (each extra one is a *missed period*); beyond ``max_due`` simulated
    time slips instead of spiralling. Jitter is |interval - h|. ``closed(now)`` tells the
    clock that the loop has closed (a fresh effort_command): the statistics restart 1 s later
    so that start-up and discovery do not count; ``stats_since`` is then that moment.
    """

    def __init__(self, h: float, max_due: int = 10, settle: float = 1.0) -> None:
        self.h, self.max_due, self.settle = h, max_due, settle
        self.t0: float | None = None
        self.k0 = 0
        self.last_tick = 0.0
        self.missed = 0
        self.jitter = Percentiles()
        self.reset_at: float | None = None       # when the statistics restart
        self.stats_since: float | None = None    # when they did

    def due(self, now: float, k: int) -> int:
        """Periods to integrate at this tick, the plant being at step k."""
        if self.t0 is None:
            self.t0, self.k0 = now, k
        else:
            self.jitter.add(abs(now - self.last_tick - self.h))
        self.last_tick = now
        n = self.k0 + round((now - self.t0) / self.h) - k
        if n > self.max_due:
            self.t0 += (n - self.max_due) * self.h
            self.missed += n - self.max_due
            n = self.max_due
        self.missed += max(n - 1, 0)
        return max(n, 0)

    def closed(self, now: float) -> bool:
        """The loop is closed at ``now``; True when the statistics have just been reset."""
        if self.reset_at is None and self.stats_since is None:
            self.reset_at = now + self.settle
        elif self.reset_at is not None and self.reset_at <= now:
            self.jitter, self.missed = Percentiles(), 0
            self.reset_at, self.stats_since = None, now
            return True
        return False


@dataclass
class _Recorder:
    step: int              # last step held on every stream topic (-1: none yet)
    ready: bool            # its joint_states subscription has matched the plant
    blocked_since: float | None = None


@dataclass
class RecorderWindow:
    """Recorders' acknowledgements and the window the plant may run ahead of them.

    ``ack(name, step, ready, now)`` records the last step a recorder holds on every stream
    topic (-1: none yet); ``allows(k, now)`` says whether the plant may publish step k: every
    live recorder has acknowledged k - window or later. A recorder that blocks for
    ``timeout`` s is *stale* (left behind, reported by ``allows``' second value) until its
    acknowledgement moves again; ``leave(name)`` forgets one that said goodbye.
    """

    window: int = RECORDER_WINDOW
    timeout: float = 5.0
    recorders: dict[str, _Recorder] = field(default_factory=dict)
    stale: set[str] = field(default_factory=set)

    def ack(self, name: str, step: int, ready: bool, now: float) -> bool:
        """Record an acknowledgement; True if a stale recorder has come back."""
        r = self.recorders.get(name)
        if r is None:
            self.recorders[name] = _Recorder(step, ready)
            return False
        moved = step > r.step
        r.step, r.ready = max(r.step, step), ready
        if moved:
            r.blocked_since = None
            if name in self.stale:
                self.stale.discard(name)
                return True
        return False

    def leave(self, name: str) -> None:
        self.recorders.pop(name, None)
        self.stale.discard(name)

    def live(self) -> list[str]:
        return [n for n in self.recorders if n not in self.stale]

    def ready(self, now: float) -> tuple[bool, list[str]]:
        """(every live recorder has matched joint_states, recorders just left behind)."""
        waiting = [n for n in self.live() if not self.recorders[n].ready]
        return self._block(waiting, now)

    def allows(self, k: int, now: float) -> tuple[bool, list[str]]:
        """(may the plant publish step k, recorders just left behind because they blocked it).

        Every live recorder must hold step max(k - window, 0): step 0 first of all, so that a
        recorder whose match came after the first publication gets it (re-published) too."""
        need = max(k - self.window, 0)
        blocking = [n for n in self.live() if self.recorders[n].step < need]
        return self._block(blocking, now)

    def _block(self, names: list[str], now: float) -> tuple[bool, list[str]]:
        dropped = []
        for n in names:
            r = self.recorders[n]
            if r.blocked_since is None:
                r.blocked_since = now
            elif now - r.blocked_since >= self.timeout:
                self.stale.add(n)
                r.blocked_since = None
                dropped.append(n)
        return len(names) == len(dropped), dropped


class Lockstep:
    """The plant's side of the lockstep protocol (docs/graph.md, Lockstep protocol).

    The plant publishes step k (``sent``), an effort_command stamped t_k answers it
    (``answer``), and ``take`` hands out that command once the recorders' window allows step
    k + 1. ``poll`` is the watchdog: ``"start"`` when the peers are there, ``"republish"``
    when the state went unanswered for ``timeout`` s (a warning: the loop had run), and
    ``"retry"`` for the quiet re-publishing of step 0 every ``startup_period`` s while the
    loop has never closed (a peer that starts late, e.g. the shaper, is waited for) or a
    recorder has not acknowledged it.
    """

    def __init__(self, timeout: float, window: int = RECORDER_WINDOW, recorder_timeout: float = 5.0,
                 startup_period: float = 0.2) -> None:
        self.timeout, self.startup_period = timeout, min(startup_period, timeout)
        self.recorders = RecorderWindow(window, recorder_timeout)
        self.k = 0
        self.started = False     # step 0 has gone out
        self.closed = False      # an effort_command has answered a state
        self.waiting = False     # a state timed out (since the last answer)
        self.timeouts = 0
        self.pending: tuple[float, ...] | None = None     # the answer to step k, held back
        self.last_sent = 0.0
        self.dropped: list[str] = []                      # recorders just left behind

    def sent(self, k: int, now: float) -> None:
        self.k, self.last_sent, self.started = k, now, True

    def answer(self, k: int, tau) -> str | None:
        """An effort_command stamped t_k: "resumed"/"answered" if it answers the outstanding
        state (held until :meth:`take`), None if it is stale, early or a duplicate."""
        if not self.started or k != self.k or self.pending is not None:
            return None
        self.pending = tuple(float(v) for v in tau)      # every actuator's (two on the five-bar)
        self.closed = True
        resumed, self.waiting = self.waiting, False
        return "resumed" if resumed else "answered"

    def take(self, now: float) -> tuple[float, ...] | None:
        """The held answer, once the recorders allow step k + 1 (None: not yet, or none)."""
        if self.pending is None:
            return None
        ok, self.dropped = self.recorders.allows(self.k + 1, now)
        if not ok:
            return None
        tau, self.pending = self.pending, None
        return tau

    def poll(self, now: float, peers: bool) -> str | None:
        """The watchdog's decision: "start", "retry", "republish" or None."""
        if not self.started:
            if not peers:
                return None
            ok, self.dropped = self.recorders.ready(now)
            return "start" if ok else None
        idle = now - self.last_sent
        if self.pending is not None:          # answered; waiting for a recorder (take() decides)
            # step 0 again for a recorder that has not got it (its match came after the publish)
            return "retry" if self.k == 0 and idle > self.startup_period else None
        if not self.closed:
            return "retry" if idle > self.startup_period else None
        if idle > self.timeout:
            self.timeouts += 1
            self.waiting = True
            return "republish"
        return None


class ReferenceHold:
    """The controller's watchdog: hold the last reference when none comes for ``timeout`` s.

    ``check(now, pending_since, ref_at, have_ref, realtime)`` -> "hold" (start holding),
    "wait" (a state waits and there is no reference yet: the shaper has not answered; said
    once, at info level), or None. ``reference()`` ends a hold (True if one was ended).
    """

    def __init__(self, timeout: float) -> None:
        self.timeout = timeout
        self.holding = False
        self.said_waiting = False

    def check(self, now: float, pending_since: float | None, ref_at: float, have_ref: bool,
              realtime: bool) -> str | None:
        waiting = pending_since is not None and now - pending_since > self.timeout
        stale = realtime and have_ref and now - ref_at > self.timeout
        if self.holding or not (waiting or stale):
            return None
        if not have_ref:
            if self.said_waiting:
                return None
            self.said_waiting = True
            return "wait"
        self.holding = True
        return "hold"

    def reference(self) -> bool:
        was, self.holding = self.holding, False
        return was


class StreamGaps:
    """Steps missing from one recorded stream: gaps in its sequence of header stamps (ns).

    The stream's period is the smallest positive stamp difference seen (1 ms for
    joint_states at 1 kHz, 10 ms for end_effector with ``publish_every`` 10); a repeated
    stamp (a lockstep re-publication) is not a step; a stamp going back (a restarted plant)
    starts a new segment. ``missing`` = steps expected between the first and last stamp of
    each segment minus those received; ``gaps`` the number of holes, ``longest`` the largest.
    """

    def __init__(self) -> None:
        self.period: int | None = None
        self.first: int | None = None
        self.last: int | None = None
        self.unique = 0
        self.closed_missing = 0          # from earlier segments
        self.deltas: dict[int, int] = {}  # stamp difference larger than the period -> how often
        self.regular = 0                  # differences equal to the period

    def add(self, stamp_ns: int) -> None:
        if self.last is None or stamp_ns < self.last:
            if self.last is not None:
                self.closed_missing += self._segment_missing()
            self.first = self.last = stamp_ns
            self.unique = 1
            return
        d = stamp_ns - self.last
        if d == self.period:                     # the common case, kept cheap (1 kHz per topic)
            self.regular += 1
        elif d == 0:
            return
        elif self.period is None or d < self.period:
            if self.period is not None:          # what looked regular was a hole
                self.deltas[self.period] = self.deltas.get(self.period, 0) + self.regular
            self.period, self.regular = d, 1
        else:
            self.deltas[d] = self.deltas.get(d, 0) + 1
        self.last = stamp_ns
        self.unique += 1

    def _segment_missing(self) -> int:
        if self.period is None or self.first is None or self.last is None:
            return 0
        return max(round((self.last - self.first) / self.period) + 1 - self.unique, 0)

    @property
    def missing(self) -> int:
        return self.closed_missing + self._segment_missing()

    def summary(self) -> dict:
        holes = {d: n for d, n in self.deltas.items() if self.period and d > self.period}
        longest = max((round(d / self.period) - 1 for d in holes), default=0) if self.period else 0
        return {"missing": self.missing, "gaps": sum(holes.values()), "longest": longest}
