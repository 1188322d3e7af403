"""Joint-space PD law with per-joint saturation.

    tau_i = sat_i( Kp_i (theta_ref_i - theta_i) + Kd_i (thetadot_ref_i - thetadot_i) )

:func:`pd_torque` is the controller's law: the controller node and the sampled offline
loop call it through :class:`PDController`. The plant's integrator evaluates the same law
at every stage for the *continuous* control timing (the paper's Simulink setting) as its
position-servo actuator (``pkm_plant.integrators.servo_torque``): one formula,
``pkm_msgs_py.control_law.saturated_pd``, which both packages import (neither imports the
other).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pkm_msgs_py.control_law import saturated_pd

__all__ = ["pd_torque", "PDController", "PDGains", "ControllerError"]


class ControllerError(ValueError):
    """Bad gains, limits or inputs to the PD law; the message names the value."""


# The law itself: pkm_msgs_py.control_law (the plant's servo actuator evaluates the same one).
pd_torque = saturated_pd
#: The same law as plain Python for one evaluation at a time (the node, the runner's sampled
#: loop): cheaper per call than a compiled call from Python (2.7 against 4.7 µs), and the
#: controller node does not load numba for it.
_pd_torque_py = getattr(saturated_pd, "py_func", saturated_pd)


@dataclass(frozen=True)
class PDGains:
    """Gains and limits of the two actuated joints (N m/rad, N m s/rad, N m)."""

    kp: tuple[float, float] = (50.0, 50.0)
    kd: tuple[float, float] = (1.0, 1.0)
    tau_max: tuple[float, float] = (math.inf, math.inf)

    def __post_init__(self) -> None:
        for name in ("kp", "kd"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(x) and x >= 0 for x in v):
                raise ControllerError(f"{name} = {v!r}: expected two finite gains >= 0")
        if len(self.tau_max) != 2 or not all(x > 0 and not math.isnan(x) for x in self.tau_max):
            raise ControllerError(f"tau_max = {self.tau_max!r}: expected two limits > 0 (inf: none)")

    @classmethod
    def from_robot(cls, robot) -> "PDGains":
        return cls(tuple(robot.kp), tuple(robot.kd), tuple(robot.tau_max))


class PDController:
    """The PD law on the two actuated joints, with saturation bookkeeping.

    ``compute`` takes the reference (position, velocity) and the measured actuated
    angles and rates, returns the torques (2,) and remembers which joints saturated.
    """

    def __init__(self, gains: PDGains):
        self.gains = gains
        self.saturated = np.zeros(2, dtype=bool)
        self.saturation_count = 0

    def compute(self, ref, ref_dot, theta, theta_dot) -> np.ndarray:
        g = self.gains
        vals = (ref, ref_dot, theta, theta_dot)
        f = [(float(v[0]), float(v[1])) for v in vals]          # plain floats: cheap checks
        for name, (a, b) in zip(("ref", "ref_dot", "theta", "theta_dot"), f):
            if not (math.isfinite(a) and math.isfinite(b)):
                raise ControllerError(f"{name} = {[a, b]}: not finite")
        tau = np.empty(2)
        for i in range(2):
            tau[i], self.saturated[i] = _pd_torque_py(g.kp[i], g.kd[i], g.tau_max[i], f[0][i], f[1][i],
                                                      f[2][i], f[3][i])
        if self.saturated.any():
            self.saturation_count += 1
        return tau
