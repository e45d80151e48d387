"""Joint measurement: ideal, or the paper rig's 4096-count encoders with
noise and the low-pass filter it used (Sec. 6.2)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dar_control import validate as v
from dar_control.filters import LowPass, VelocityEstimator
from dar_control.params import N_JOINTS


@dataclass(frozen=True)
class SensorConfig:
    """``counts_per_rev = 0`` disables quantisation; ``cutoff_hz = inf`` the filter."""

    counts_per_rev: int = 0          # encoder resolution [counts/rev]; 4096 on the rig
    noise_std: float = 0.0           # white noise on the angle [rad]
    cutoff_hz: float = math.inf      # low-pass of angle and velocity [Hz]
    ideal_velocity: bool = True      # True: report the true velocity (simulation only)

    def __post_init__(self) -> None:
        if int(self.counts_per_rev) != self.counts_per_rev or self.counts_per_rev < 0:
            raise v.DomainError(f"counts_per_rev = {self.counts_per_rev!r} is out of range; allowed integer >= 0")
        v.in_range("noise_std", self.noise_std, 0.0, 1.0)

    @property
    def ideal(self) -> bool:
        return self.counts_per_rev == 0 and self.noise_std == 0.0 and math.isinf(self.cutoff_hz) and self.ideal_velocity


class JointSensor:
    def __init__(self, config: SensorConfig, dt: float, seed: int = 0):
        self.config = config
        self._rng = np.random.default_rng(seed)
        self._lp = LowPass(N_JOINTS, config.cutoff_hz, dt)
        self._vel = VelocityEstimator(N_JOINTS, config.cutoff_hz, dt)
        self._res = 2.0 * math.pi / config.counts_per_rev if config.counts_per_rev else 0.0

    def reset(self) -> None:
        self._lp.reset()
        self._vel.reset()

    def measure(self, q: np.ndarray, qdot: np.ndarray, dt: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        if self.config.ideal:
            return q, qdot
        y = q
        if self.config.noise_std:
            y = y + self._rng.normal(0.0, self.config.noise_std, N_JOINTS)
        if self._res:
            y = np.round(y / self._res) * self._res
        vel = self._vel.step(y, dt)
        y = self._lp.step(y)
        return y, (qdot if self.config.ideal_velocity else vel)
