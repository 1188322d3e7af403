"""What the robot's joint sensors report: position noise and encoder quantisation.

The plant's state is the truth; a real five-bar publishes what its encoders read. A
:class:`SensorModel` turns the true (q, qd) at a sample time into the measured (q_meas,
qd_meas) that the plant node publishes on joint_states and that the offline runner's
sampled controller and shaper read. It never changes the plant's state. Every effect is
off by default (:class:`SensorSettings` all zero): the measurement is then the state itself.

Per sample at time t_k, on every joint (the five-bar's four [theta1, phi1, theta2, phi2]; a
planar robot's ``PlanarDescription.joint_names``, chain by chain, in the joint's unit: rad for
R, m for P):

* position noise: q + n_k, n_k ~ N(0, ``position_noise_std``^2) independent per joint and
  sample, from ``numpy.random.default_rng(seed)`` drawn in sample order, one normal per joint
  (the same seed and the same sample times give the same readings, in the graph and offline);
* encoder quantisation (``encoder_resolution`` r > 0): q_meas = r round((q + n_k) / r), on
  the encoder's grid (the noise acts before the encoder, as shaft vibration or electrical
  jitter of the count would);
* velocity: with quantisation on, the backward difference of the quantised positions over
  the sample interval, qd_meas,k = (q_meas,k - q_meas,k-1) / (t_k - t_k-1) (what a drive
  computes from encoder counts at its publish period; half a period late, in steps of r/h);
  0 at the first sample. With quantisation off, qd_meas = qd (the drive's own velocity, no
  noise model).

``position_noise_std`` and ``encoder_resolution`` are one number for every joint, or a list of
one per joint (chain by chain: nine for a 3-RRR; a 3-PRR's sliders in m beside its revolutes in
rad); :class:`SensorModel` takes the joint count and checks a list against it.

A sample time equal to the previous one returns the previous reading (a lockstep state
published again is the same message). The settings live in the plant's params file,
section ``sensor`` (:func:`load_sensor_settings`); the plant node declares them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from pkm_msgs_py.robot import RobotDescriptionError, load_flat_params

__all__ = ["SensorSettings", "SensorModel", "SensorError", "load_sensor_settings", "SENSOR_KEYS"]

SENSOR_KEYS = ("position_noise_std", "encoder_resolution", "seed")


class SensorError(RobotDescriptionError):
    """A sensor setting is bad or unknown; the message names the key and value."""


def _bad_value(v: Any) -> bool:
    return isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0)


@dataclass(frozen=True)
class SensorSettings:
    """Joint sensor effects. position_noise_std and encoder_resolution in the joint's unit (rad,
    m for a prismatic joint; 0: none): one number for every joint, or a tuple of one per joint."""

    position_noise_std: float | tuple[float, ...] = 0.0
    encoder_resolution: float | tuple[float, ...] = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for key in ("position_noise_std", "encoder_resolution"):
            v = getattr(self, key)
            if isinstance(v, (list, tuple)):
                if not v or any(_bad_value(x) for x in v):
                    raise SensorError(f"sensor.{key} = {list(v)!r}: expected finite numbers >= 0 "
                                      "(rad or m), one per joint chain by chain")
                object.__setattr__(self, key, tuple(float(x) for x in v))
            elif _bad_value(v):
                raise SensorError(f"sensor.{key} = {v!r}: expected a finite number >= 0 rad (0: none)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise SensorError(f"sensor.seed = {self.seed!r}: expected an integer >= 0")

    @property
    def enabled(self) -> bool:
        """True when the readings differ from the state (noise or quantisation on)."""
        return bool(np.any(np.asarray(self.position_noise_std) > 0)
                    or np.any(np.asarray(self.encoder_resolution) > 0))

    def per_joint(self, n_joints: int) -> tuple[np.ndarray, np.ndarray]:
        """(noise std, resolution), each (n_joints,); SensorError naming the key when a list
        does not have one value per joint."""
        out = []
        for key in ("position_noise_std", "encoder_resolution"):
            v = getattr(self, key)
            if isinstance(v, tuple) and len(v) != n_joints:
                raise SensorError(f"sensor.{key} = {list(v)!r}: expected {n_joints} values, one per joint "
                                  "chain by chain (or one number for all)")
            out.append(np.broadcast_to(np.asarray(v, dtype=float), (n_joints,)).copy())
        return out[0], out[1]

    @classmethod
    def from_flat(cls, flat: Mapping[str, Any]) -> "SensorSettings":
        """From dotted keys ``sensor.position_noise_std`` ...; other sections are ignored,
        an unknown ``sensor.*`` key is an error."""
        kwargs: dict[str, Any] = {}
        for key, value in flat.items():
            section, _, short = key.partition(".")
            if section != "sensor":
                continue
            if short not in SENSOR_KEYS:
                raise SensorError(f"{key} = {value!r}: unknown parameter (known: "
                                  + ", ".join(f"sensor.{k}" for k in SENSOR_KEYS) + ")")
            if short == "seed":
                if isinstance(value, bool) or not isinstance(value, int):
                    raise SensorError(f"{key} = {value!r}: expected an integer >= 0")
                kwargs[short] = value
            elif isinstance(value, (list, tuple)):
                if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in value):
                    raise SensorError(f"{key} = {value!r}: expected numbers (rad or m), one per joint")
                kwargs[short] = tuple(float(x) for x in value)
            else:
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise SensorError(f"{key} = {value!r}: expected a number (rad)")
                kwargs[short] = float(value)
        return cls(**kwargs)

    def to_flat(self) -> dict[str, Any]:
        return {f"sensor.{k}": list(v) if isinstance(v := getattr(self, k), tuple) else v
                for k in SENSOR_KEYS}


def load_sensor_settings(path: str | Path) -> SensorSettings:
    """The ``sensor`` section of a plant params file (defaults where it has none)."""
    return SensorSettings.from_flat(load_flat_params(path))


class SensorModel:
    """The joint sensors of one robot: ``measure(t, q, qd) -> (q_meas, qd_meas)`` per sample.

    ``n_joints``: how many joints the robot reports (the five-bar's 4, a planar robot's
    ``n_joints``). Samples must come in increasing time (a repeated time returns the last reading).
    """

    def __init__(self, settings: SensorSettings | None = None, n_joints: int = 4):
        self.settings = settings or SensorSettings()
        self.n = int(n_joints)
        self._std, self._res = self.settings.per_joint(self.n)
        self.reset()

    def reset(self) -> None:
        """Back to before the first sample (the noise sequence restarts from the seed)."""
        self._rng = np.random.default_rng(self.settings.seed)
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None
        self._z, self._i = np.zeros(0), 0      # standard normals drawn ahead, in blocks

    def _normals(self) -> np.ndarray:
        """The next n_joints standard normals of the seeded stream (drawn 1024 at a time, a
        block's rest carried over: the same stream as drawing n_joints at a time)."""
        n = self.n
        if self._i + n > self._z.size:
            self._z, self._i = np.concatenate([self._z[self._i:], self._rng.standard_normal(1024)]), 0
        self._i += n
        return self._z[self._i - n:self._i]

    def measure(self, t: float, q, qd) -> tuple[np.ndarray, np.ndarray]:
        """The readings (q_meas (n_joints,), qd_meas (n_joints,); rad, rad/s or m, m/s per joint)
        of the true joint values q, rates qd at time t (s)."""
        s = self.settings
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        if not s.enabled:
            return q.copy(), qd.copy()
        last = self._last
        if last is not None:
            if t == last[0]:
                return last[1].copy(), last[2].copy()
            if not t > last[0]:
                raise SensorError(f"sample time t = {t!r} s is before the previous sample {last[0]!r} s")
        std, r = self._std, self._res
        qm = q + std * self._normals() if np.any(std > 0) else q.copy()
        on = r > 0
        if np.any(on):
            qm = np.where(on, r * np.round(qm / np.where(on, r, 1.0)), qm)
            qdm = np.where(on, np.zeros(self.n) if last is None else (qm - last[1]) / (t - last[0]), qd)
        else:
            qdm = qd.copy()
        self._last = (float(t), qm, qdm)
        return qm.copy(), qdm.copy()

    def measure_state(self, t: float, x) -> np.ndarray:
        """The measured state [q_meas, qd_meas] (2 n_joints,) of x = [q, qd]."""
        n = self.n
        qm, qdm = self.measure(t, x[:n], x[n:2 * n])
        return np.concatenate([qm, qdm])
