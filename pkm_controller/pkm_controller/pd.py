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
    """Gains and limits of the actuated joints, one each (N m/rad, N m s/rad, N m for a revolute;
    N/m, N s/m, N for a prismatic joint): the five-bar's two by default, a planar robot's dof."""

    kp: tuple[float, ...] = (50.0, 50.0)
    kd: tuple[float, ...] = (1.0, 1.0)
    tau_max: tuple[float, ...] = (math.inf, math.inf)

    def __post_init__(self) -> None:
        n = len(self.kp)
        if n < 1:
            raise ControllerError(f"kp = {self.kp!r}: expected one gain per actuated joint")
        if not len(self.kd) == len(self.tau_max) == n:
            raise ControllerError(f"kp = {self.kp!r}, kd = {self.kd!r}, tau_max = {self.tau_max!r}: "
                                  f"expected one of each per actuated joint (got {n}, {len(self.kd)}, "
                                  f"{len(self.tau_max)})")
        for name in ("kp", "kd"):
            v = getattr(self, name)
            if not all(math.isfinite(x) and x >= 0 for x in v):
                raise ControllerError(f"{name} = {v!r}: expected {n} finite gains >= 0")
        if not all(x > 0 and not math.isnan(x) for x in self.tau_max):
            raise ControllerError(f"tau_max = {self.tau_max!r}: expected {n} limits > 0 (inf: none)")

    @property
    def n(self) -> int:
        """The number of actuated joints."""
        return len(self.kp)

    @classmethod
    def from_robot(cls, robot) -> "PDGains":
        return cls(tuple(robot.kp), tuple(robot.kd), tuple(robot.tau_max))


class PDController:
    """The PD law on the n actuated joints (n = len(gains.kp)), with saturation bookkeeping.

    ``compute`` takes the reference (position, velocity) and the measured actuated joint
    values and rates (n each), returns the efforts (n,) and remembers which joints saturated.
    """

    def __init__(self, gains: PDGains):
        self.gains = gains
        self.n = gains.n
        self.saturated = np.zeros(self.n, dtype=bool)
        self.saturation_count = 0

    def compute(self, ref, ref_dot, theta, theta_dot) -> np.ndarray:
        g, n = self.gains, self.n
        vals = (ref, ref_dot, theta, theta_dot)
        f = [tuple(float(x) for x in v) for v in vals]          # plain floats: cheap checks
        for name, v in zip(("ref", "ref_dot", "theta", "theta_dot"), f):
            if len(v) != n:
                raise ControllerError(f"{name} = {list(v)}: expected {n} values, one per actuated joint")
            if not all(math.isfinite(x) for x in v):
                raise ControllerError(f"{name} = {list(v)}: not finite")
        tau = np.empty(n)
        for i in range(n):
            tau[i], self.saturated[i] = _pd_torque_py(g.kp[i], g.kd[i], g.tau_max[i], f[0][i], f[1][i],
                                                      f[2][i], f[3][i])
        if self.saturated.any():
            self.saturation_count += 1
        return tau
