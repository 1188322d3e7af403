"""What the plant says about itself on plant/status, without ROS: a truthful level and reason.

* **Modes.** The assembly mode (sign of sin(phi1 - phi2)) and the working mode (sign of
  sin(theta_j - phi_j) per chain) of the state against those of the initial state: the
  mechanism at rest in another branch (it coasted through a singularity) is an ERROR for as
  long as it lasts; a crossing at speed is reported as a singularity event only. A planar
  robot's modes are the signs of det A and of each chain's b_i (``Health.modes_fn``:
  pkm_plant.planar_plant.PlanarNodeBody.modes).
* **Safe stop.** In realtime, no effort_command for ``plant.command_timeout`` engages the
  configured safe stop (``plant.on_timeout``: ``brake``, a damping brake on the actuated
  joints as a drive's dynamic braking, the default; ``zero`` torque; ``hold`` the last
  command): WARN while engaged.
* **Realtime health.** Missed periods over the last status window (WARN above 1 %) and stalls
  of the plant's own loop longer than the command timeout (ERROR), with the figures; each
  stays on the status for ``hold_s`` after it happened, so a 1 Hz status shows it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from pkm_plant import integrators as itg

__all__ = ["Health", "SAFE_STOPS", "OK", "INFO", "WARN", "ERROR", "modes_of", "safe_stop_control"]

SAFE_STOPS = ("brake", "zero", "hold")
REST_SPEED = 0.05    # rad/s on every joint: at rest
OK, WARN, ERROR = 0, 1, 2   # the levels of DiagnosticStatus
INFO = OK                   # a log line's severity, beside WARN and ERROR


def modes_of(q) -> tuple[int, int, int]:
    """(assembly mode, working mode of chain 1, of chain 2): signs of the configuration q."""
    return (1 if math.sin(q[1] - q[3]) >= 0 else -1, 1 if math.sin(q[0] - q[1]) >= 0 else -1,
            1 if math.sin(q[2] - q[3]) >= 0 else -1)


def safe_stop_control(policy: str, x, last_tau, damping: float, tau_max) -> np.ndarray:
    """The control vector of a safe stop: the brake is tau = -b theta_dot on each actuated
    joint (the plant's servo actuator with Kp = 0 about the current angles)."""
    if policy == "brake":
        return itg.make_control(kd=(damping, damping), tau_max=tuple(tau_max), ref=(x[0], x[2]), pd=True)
    tau = (0.0, 0.0) if policy == "zero" else (float(last_tau[0]), float(last_tau[1]))
    return itg.make_control(tau=tau, tau_max=tuple(tau_max))


@dataclass
class Health:
    """The plant's level (OK/WARN/ERROR), reason and figures, from what the node tells it."""

    modes_configured: tuple[int, int, int]
    command_timeout: float
    hold_s: float = 5.0
    mode_fault: str | None = None
    safe_stop: str | None = None
    safe_stops: int = 0
    stall_s: float = 0.0
    _stall_at: float = -math.inf
    _missed: tuple[int, int, float] = (0, 0, -math.inf)      # missed, periods, when
    _window: list = field(default_factory=lambda: [0, 0])     # missed, periods since the last status
    #: the modes of a configuration: the five-bar's :func:`modes_of` or a planar robot's
    #: (pkm_plant.planar_plant.PlanarNodeBody.modes: sign of det A, then each chain's b_i)
    modes_fn: Callable = modes_of

    def state(self, q, t: float, qd=None) -> bool:
        """Check the modes of a new state; True when the mode fault changed. A crossing at
        speed (a transient through a singularity, |q_dot| > REST_SPEED) is not yet a fault:
        the robot at rest in other modes is."""
        m = tuple(self.modes_fn(q))
        fault = self.mode_fault if m != self.modes_configured else None
        moving = qd is not None and float(np.max(np.abs(qd))) > REST_SPEED
        if m != self.modes_configured and self.mode_fault is None and not moving:
            fault = (f"{'assembly' if m[0] != self.modes_configured[0] else 'working'} mode changed at "
                     f"t = {t:.3f} s: modes {m}, configured {self.modes_configured}")
        if (fault is None) != (self.mode_fault is None):
            self.mode_fault = fault
            return True
        return False

    def command(self, fresh: bool, policy: str, since: float) -> str | None:
        """The command is fresh or not; returns the log line when the safe stop engages/ends."""
        if not fresh and self.safe_stop is None:
            self.safe_stop, self.safe_stops = policy, self.safe_stops + 1
            return f"no effort_command for {since:.3f} s: safe stop ({policy})"
        if fresh and self.safe_stop is not None:
            self.safe_stop = None
            return "effort_command received: applying it"
        return None

    def tick(self, interval: float, due: int, now: float) -> None:
        """One realtime tick: the wall time since the last one, the periods it integrates."""
        self._window[0] += max(due - 1, 0)
        self._window[1] += max(due, 1)
        if interval > self.command_timeout:
            self.stall_s, self._stall_at = interval, now

    def close_window(self, now: float) -> None:
        missed, periods = self._window
        if periods and missed / periods > 0.01:
            self._missed = (missed, periods, now)
        self._window = [0, 0]

    def level(self, now: float) -> tuple[int, str, dict]:
        """(level, text, values) for plant/status."""
        values = {"mode_fault": self.mode_fault, "safe_stop": self.safe_stop, "safe_stops": self.safe_stops,
                  "stall_ms": None, "missed_recent": None}
        level, texts = OK, []
        if self.mode_fault:
            level = ERROR
            texts.append(self.mode_fault)
        if now - self._stall_at <= self.hold_s:
            level = ERROR
            values["stall_ms"] = round(self.stall_s * 1e3, 3)
            texts.append(f"the plant loop stalled {self.stall_s * 1e3:.0f} ms (> command timeout "
                         f"{self.command_timeout * 1e3:.0f} ms)")
        missed, periods, at = self._missed
        if now - at <= self.hold_s:
            level = max(level, WARN)
            values["missed_recent"] = [missed, periods]
            texts.append(f"missed {missed} of {periods} periods ({100 * missed / periods:.1f} %)")
        if self.safe_stop:
            level = max(level, WARN)
            texts.append(f"safe stop engaged ({self.safe_stop}): no effort_command")
        return level, "; ".join(texts) or "running", values
