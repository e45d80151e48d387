"""Streaming filters for measured joint signals (the paper's rig low-pass
filters its encoder feedback, Sec. 6.2). Used by the simulated encoder and
by the myRIO bridge: one implementation.
"""
from __future__ import annotations

import math

import numpy as np

from . import validate as v
from .errors import DomainError


class LowPass:
    """Second-order Butterworth low-pass per channel (bilinear transform,
    cut-off pre-warped), direct form II transposed; state explicit.

    ``cutoff_hz = inf`` passes the signal through unchanged. The first
    sample initialises the state to steady state (no start-up transient).
    """

    def __init__(self, n: int, cutoff_hz: float, dt: float):
        self.n = int(n)
        self.dt = v.positive("dt", dt)
        self.cutoff_hz = float(cutoff_hz)
        if not (self.cutoff_hz == math.inf):
            v.in_range("cutoff_hz", cutoff_hz, 0.0, None, lo_open=True)
        if math.isinf(self.cutoff_hz):
            self._b = self._a = None
        else:
            nyq = 0.5 / self.dt
            if self.cutoff_hz >= nyq:
                raise DomainError(f"cutoff_hz = {cutoff_hz} is out of range; allowed (0, {nyq:g}) Hz at dt = {dt} s")
            k = math.tan(math.pi * self.cutoff_hz * self.dt)
            q = math.sqrt(2.0)
            norm = 1.0 / (1.0 + q * k + k * k)
            b0 = k * k * norm
            self._b = (b0, 2.0 * b0, b0)
            self._a = (2.0 * (k * k - 1.0) * norm, (1.0 - q * k + k * k) * norm)
        self.reset()

    def reset(self) -> None:
        self._z1 = np.zeros(self.n)
        self._z2 = np.zeros(self.n)
        self._primed = False

    def step(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if self._b is None:
            return x.copy()
        b0, b1, b2 = self._b
        a1, a2 = self._a
        if not self._primed:  # steady state for a constant input x
            self._z1 = (b1 + b2 - (a1 + a2)) * x
            self._z2 = (b2 - a2) * x
            self._primed = True
        y = b0 * x + self._z1
        self._z1 = b1 * x - a1 * y + self._z2
        self._z2 = b2 * x - a2 * y
        return y


class VelocityEstimator:
    """Velocity from sampled positions: backward difference, then low-pass."""

    def __init__(self, n: int, cutoff_hz: float, dt: float):
        self._lp = LowPass(n, cutoff_hz, dt)
        self.dt = self._lp.dt
        self.reset()

    def reset(self) -> None:
        self._lp.reset()
        self._prev = None

    def step(self, q, dt: float | None = None) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        dt = self.dt if dt is None else v.positive("dt", dt)
        raw = np.zeros_like(q) if self._prev is None else (q - self._prev) / dt
        self._prev = q.copy()
        return self._lp.step(raw)


class TrackingFilter:
    """Position and velocity from quantised positions with no steady-state lag
    on a constant-acceleration motion: the critically damped α-β-γ (g-h-k)
    tracker, the steady-state fading-memory filter of E. Brookner,
    *Tracking and Kalman Filtering Made Easy* (Wiley 1998), §1.3:

        g = 1 − θ³,  h = 1.5 (1 − θ)² (1 + θ),  k = 0.5 (1 − θ)³,
        θ = exp(−dt / time_constant)

    predict x⁻ = x + v dt + a dt²/2, v⁻ = v + a dt; correct with r = z − x⁻:
    x = x⁻ + g r, v = v⁻ + h r / dt, a = a + 2 k r / dt².

    A Butterworth low-pass of the same smoothing lags a moving joint by its
    group delay (√2 / ω_c = 4.5 ms at 50 Hz), which the control loop sees as
    extra dead time; this filter's estimate is unbiased along the path.
    ``step`` accepts a varying ``dt`` (the gains follow it).

    With ``accel`` (the acceleration a model predicts from the torque being
    applied, e.g. M⁻¹(τ − C q̇ − G)) the filter is an observer: the predictor
    uses accel + a, and ``a`` becomes the acceleration the model misses
    (object, friction, faults). The prediction then carries the motion, so a
    longer memory (smoother estimate) costs no lag: on 4096-count encoders
    with 4-8 ms of loop delay it kept the paper's scenario at the ideal
    sensor's errors where the model-free filter diverged (docs/hardware_bringup.md).
    """

    def __init__(self, n: int, time_constant_s: float, dt: float):
        self.n = int(n)
        self.dt = v.positive("dt", dt)
        self.time_constant_s = v.positive("time_constant_s", time_constant_s)
        self._gains_dt = None
        self.reset()

    def reset(self) -> None:
        self._x = np.zeros(self.n)
        self._v = np.zeros(self.n)
        self._a = np.zeros(self.n)
        self._primed = False

    def _gains(self, dt: float) -> tuple[float, float, float]:
        if dt != self._gains_dt:
            th = math.exp(-dt / self.time_constant_s)
            self._g = (1.0 - th**3, 1.5 * (1.0 - th) ** 2 * (1.0 + th), 0.5 * (1.0 - th) ** 3)
            self._gains_dt = dt
        return self._g

    @property
    def velocity(self) -> np.ndarray:
        return self._v

    @property
    def position(self) -> np.ndarray:
        return self._x

    def step(self, z, dt: float | None = None, accel=None) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity) estimates after the measurement ``z`` (n,);
        ``accel`` (n,): the model's acceleration over the last step, or None."""
        z = np.asarray(z, dtype=float)
        if not self._primed:               # at rest where first seen
            self._x[:] = z
            self._v.fill(0.0)
            self._a.fill(0.0)
            self._primed = True
            return self._x.copy(), self._v.copy()
        dt = self.dt if dt is None else v.positive("dt", dt)
        g, h, k = self._gains(dt)
        a = self._a if accel is None else self._a + np.asarray(accel, dtype=float)
        xp = self._x + dt * (self._v + 0.5 * dt * a)
        vp = self._v + dt * a
        r = z - xp
        self._x = xp + g * r
        self._v = vp + (h / dt) * r
        self._a = self._a + (2.0 * k / (dt * dt)) * r
        return self._x.copy(), self._v.copy()


#: How encoder positions become (q, q̇), on the rig (the myRIO bridge) and in
#: the simulated encoder: ``observer``: TrackingFilter driven by a model's
#: acceleration under the torque being applied; ``tracking``: the same filter
#: without a model; ``lowpass``: Butterworth on q and on the backward
#: difference, the paper's kind of filter (Sec. 6.2), which lags a moving joint.
FEEDBACK_FILTERS = ("observer", "tracking", "lowpass")


class FeedbackFilter:
    """Encoder positions -> (q, q̇) by one of :data:`FEEDBACK_FILTERS`.

    ``lowpass``: ``position_cutoff_hz`` / ``velocity_cutoff_hz`` (inf: none);
    ``tracking`` / ``observer``: ``time_constant_s``; ``observer`` uses
    ``accel_model(q, q̇, τ) -> q̈`` (the nominal model's forward dynamics)
    whenever :meth:`step` is given the torque applied over the last step;
    without a torque (or a model) the step is the model-free tracker's.
    """

    def __init__(self, n: int, kind: str, dt: float, *, position_cutoff_hz: float = math.inf,
                 velocity_cutoff_hz: float = math.inf, time_constant_s: float = 0.02, accel_model=None):
        if kind not in FEEDBACK_FILTERS:
            raise DomainError(f"feedback filter {kind!r} is unknown; allowed {list(FEEDBACK_FILTERS)}")
        self.kind = kind
        self._model = accel_model if kind == "observer" else None
        self._lp = LowPass(n, position_cutoff_hz, dt)
        self._vel = VelocityEstimator(n, velocity_cutoff_hz, dt)
        self._track = TrackingFilter(n, time_constant_s, dt) if kind != "lowpass" else None

    def reset(self) -> None:
        self._lp.reset()
        self._vel.reset()
        if self._track is not None:
            self._track.reset()

    def step(self, z, dt: float | None = None, torque=None) -> tuple[np.ndarray, np.ndarray]:
        """(q, q̇) after the measured positions ``z``; ``torque``: the torque
        applied over the last step (observer only; None: no model this step)."""
        if self._track is None:
            qd = self._vel.step(z, dt)
            return self._lp.step(z), qd
        accel = None
        if self._model is not None and torque is not None:
            accel = self._model(self._track.position, self._track.velocity, torque)
        return self._track.step(z, dt, accel)
