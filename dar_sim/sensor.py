"""Joint measurement: ideal, or 4096-count encoders with noise, read through
one of the rig's feedback filters (dar_control.filters.FeedbackFilter: the
bridge's observer, or the paper's low-pass of Sec. 6.2)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dar_control import validate as v
from dar_control.filters import FEEDBACK_FILTERS, FeedbackFilter
from dar_control.params import N_JOINTS


@dataclass(frozen=True)
class SensorConfig:
    """``counts_per_rev = 0`` disables quantisation; ``filter = "lowpass"``
    with ``cutoff_hz = inf`` (the default) passes the positions through."""

    counts_per_rev: int = 0          # encoder resolution [counts/rev]; 4096 on the rig
    noise_std: float = 0.0           # white noise on the angle [rad]
    cutoff_hz: float = math.inf      # lowpass: cut-off of angle and velocity [Hz]
    ideal_velocity: bool = True      # True: report the true velocity (simulation only)
    filter: str = "lowpass"          # FEEDBACK_FILTERS; observer / tracking report their own velocity
    time_constant_ms: float = 20.0   # observer / tracking: memory [ms] (the bridge's defaults: 20 / 6)

    def __post_init__(self) -> None:
        if int(self.counts_per_rev) != self.counts_per_rev or self.counts_per_rev < 0:
            raise v.DomainError(f"counts_per_rev = {self.counts_per_rev!r} is out of range; allowed integer >= 0")
        v.in_range("noise_std", self.noise_std, 0.0, 1.0)
        if self.filter not in FEEDBACK_FILTERS:
            raise v.DomainError(f"sensor filter = {self.filter!r} is unknown; allowed {list(FEEDBACK_FILTERS)}")
        v.in_range("time_constant_ms", self.time_constant_ms, 0.5, 1000.0)

    @property
    def ideal(self) -> bool:
        return (self.counts_per_rev == 0 and self.noise_std == 0.0 and self.filter == "lowpass"
                and math.isinf(self.cutoff_hz) and self.ideal_velocity)


class JointSensor:
    """``accel_model(q, q̇, τ) -> q̈``: the observer's nominal forward dynamics
    (filter ``observer``); :meth:`measure` then takes the torque commanded over
    the last step (what the host knows: not the faulted torque the motors gave)."""

    def __init__(self, config: SensorConfig, dt: float, seed: int = 0, accel_model=None):
        self.config = config
        self._rng = np.random.default_rng(seed)
        self._filter = FeedbackFilter(N_JOINTS, config.filter, dt, position_cutoff_hz=config.cutoff_hz,
                                      velocity_cutoff_hz=config.cutoff_hz,
                                      time_constant_s=config.time_constant_ms * 1e-3, accel_model=accel_model)
        self._res = 2.0 * math.pi / config.counts_per_rev if config.counts_per_rev else 0.0

    def reset(self) -> None:
        self._filter.reset()

    def measure(self, q: np.ndarray, qdot: np.ndarray, dt: float | None = None,
                torque: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        if self.config.ideal:
            return q, qdot
        y = q
        if self.config.noise_std:
            y = y + self._rng.normal(0.0, self.config.noise_std, N_JOINTS)
        if self._res:
            y = np.round(y / self._res) * self._res
        y, vel = self._filter.step(y, dt, torque)
        return y, (qdot if self.config.ideal_velocity else vel)


def rig_encoder(filter: str = "observer") -> SensorConfig:
    """``dar-sim --encoder``: the rig's 4096-count encoders read through the
    bridge's ``filter`` with the bridge's memory (SessionConfig defaults), or
    ``lowpass``: the paper's 100 Hz Butterworth (Sec. 6.2)."""
    from dar_control.hardware.session import SessionConfig

    bridge = SessionConfig()
    memory = bridge.tracking_time_constant_ms if filter == "tracking" else bridge.observer_time_constant_ms
    return SensorConfig(counts_per_rev=4096, cutoff_hz=100.0, ideal_velocity=False, filter=filter,
                        time_constant_ms=memory)

