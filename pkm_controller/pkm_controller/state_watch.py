"""When the controller says joint_states are missing: the watch of the state stream, ROS-free.

A gap of ``timeout`` s between states is worth a warning once the plant is stepping; before
it has sent a second step it is starting up (in lockstep the first step waits for the whole
loop and the plant's first integration loads its compiled kernels: seconds on a loaded
machine, with the plant alive and re-publishing nothing new). So until the stream has moved
past its first step the watch waits ``grace`` s before it warns.
"""

from __future__ import annotations

__all__ = ["StateWatch", "STARTUP_GRACE_S"]

STARTUP_GRACE_S = 30.0     # s without a second step before the start-up counts as a gap


class StateWatch:
    """``state(k, now)`` for each joint_states message (returns an info line or None);
    ``missing(now)`` in the watchdog: the seconds without a state when that deserves a
    warning, else None."""

    def __init__(self, timeout: float, grace: float = STARTUP_GRACE_S) -> None:
        self.timeout, self.grace = float(timeout), max(float(grace), float(timeout))
        self.last: float | None = None      # monotonic time of the newest state
        self.first_k: int | None = None
        self.stepping = False               # a step other than the first one has come

    def state(self, k: int, now: float) -> str | None:
        gap = None if self.last is None else now - self.last
        was_stepping = self.stepping
        if self.first_k is None:
            self.first_k = k
        elif k != self.first_k:
            self.stepping = True
        self.last = now
        if gap is None:
            return f"joint_states received at step {k}"
        if gap > self.timeout:
            return (f"joint_states back at step {k} after {gap:.1f} s" if was_stepping else
                    f"joint_states at step {k} after {gap:.1f} s of the plant's start-up")
        return None

    def missing(self, now: float) -> float | None:
        if self.last is None:
            return None
        gap = now - self.last
        return gap if gap > (self.timeout if self.stepping else self.grace) else None
