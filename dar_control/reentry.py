"""Bumpless re-entry after a gap in a realtime loop (issue 13).

After the controller has been without feedback (its joint states stale, or
its own process stopped) the arms are wherever the physics took them under
zero torque: a 300 ms gap lets arm 2 fall ~0.5 rad under gravity. Resuming on
the planned reference from there is a step of that size in the error, and
the controller saturates and winds up (offline, 300 ms at t = 3 s: 700-940°
of error; with the core reset: 40-160°). :class:`Reentry` instead starts a
quintic offset δ(τ) from the measured state to the path,

    δ(0) = q - q_d,  δ'(0) = q̇ - q̇_d,  δ''(0) = a0,  δ(T) = δ'(T) = δ''(T) = 0,

so the reference the controller sees at the re-entry equals the state (e = ė
= 0, no torque step) and joins the path after ``T`` s (a0 = 0). When only the
reference source changes (a held reference replaced by a fresh one, or a hold
begun) with the feedback continuous, the controller starts δ from the
reference it followed last instead (q, q̇, a0 = its position, velocity and
acceleration minus the new point's): the reference stays C² and e does not
step at all (a step of e, even 0.01°, is a one-tick torque spike through the
fractional derivative: 1 N·m measured with the state as the start).
Numbers carry SI units (rad, rad/s, rad/s², s).
"""
from __future__ import annotations

import math

import numpy as np

from .errors import DomainError


class Reentry:
    """The offset δ(τ) added to the reference for ``duration_s`` after a gap."""

    def __init__(self, duration_s: float):
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise DomainError(f"duration_s = {duration_s!r} is out of range; allowed (0, inf) s")
        self.duration_s = float(duration_s)
        self._d0: np.ndarray | None = None
        self._v0: np.ndarray | None = None
        self._a0: np.ndarray | None = None
        self._t0_ns = 0

    @property
    def active(self) -> bool:
        return self._d0 is not None

    def start(self, stamp_ns: int, q, qdot, q_d, qdot_d, qddot=None, qddot_d=None) -> None:
        """Begin at ``stamp_ns`` from (q, q̇[, q̈]) (the measured state, or the
        reference followed last) to the path point (q_d, q̇_d[, q̈_d]); without
        accelerations δ''(0) = 0."""
        self._d0 = np.asarray(q, dtype=float) - np.asarray(q_d, dtype=float)
        self._v0 = np.asarray(qdot, dtype=float) - np.asarray(qdot_d, dtype=float)
        self._a0 = (None if qddot is None else
                    np.asarray(qddot, dtype=float) - (0.0 if qddot_d is None else np.asarray(qddot_d, dtype=float)))
        self._t0_ns = int(stamp_ns)

    def remaining_s(self, stamp_ns: int) -> float:
        """Time left of the re-entry at ``stamp_ns`` [s] (0 when not active)."""
        if self._d0 is None:
            return 0.0
        return max(0.0, self.duration_s - (stamp_ns - self._t0_ns) * 1e-9)

    def cancel(self) -> None:
        self._d0 = self._v0 = self._a0 = None

    def apply(self, stamp_ns: int, q_d, qdot_d, qddot_d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The reference moved by δ at ``stamp_ns`` (unchanged when not active; the
        re-entry ends by itself after ``duration_s``)."""
        if self._d0 is None:
            return q_d, qdot_d, qddot_d
        T = self.duration_s
        s = (stamp_ns - self._t0_ns) * 1e-9 / T
        if s >= 1.0:
            self.cancel()
            return q_d, qdot_d, qddot_d
        s = max(s, 0.0)
        s2 = s * s
        s3 = s2 * s
        # δ0 (1 - 10s³ + 15s⁴ - 6s⁵) + v0 T (s - 6s³ + 8s⁴ - 3s⁵) and their τ-derivatives
        g = 1.0 - s3 * (10.0 - s * (15.0 - 6.0 * s))
        g1 = -30.0 * s2 * (1.0 - s) ** 2 / T
        g2 = -60.0 * s * (1.0 - s * (3.0 - 2.0 * s)) / (T * T)
        f = T * (s - s3 * (6.0 - s * (8.0 - 3.0 * s)))
        f1 = 1.0 - s2 * (18.0 - s * (32.0 - 15.0 * s))
        f2 = (-36.0 * s + s2 * (96.0 - 60.0 * s)) / T
        d0, v0 = self._d0, self._v0
        p, v, a = q_d + g * d0 + f * v0, qdot_d + g1 * d0 + f1 * v0, qddot_d + g2 * d0 + f2 * v0
        if self._a0 is not None:
            # a0 T² (s²/2 - 3s³/2 + 3s⁴/2 - s⁵/2): value and slope 0 at both ends, curvature 1 -> 0
            h = T * T * s2 * (0.5 - s * (1.5 - s * (1.5 - 0.5 * s)))
            h1 = T * s * (1.0 - s * (4.5 - s * (6.0 - 2.5 * s)))
            h2 = 1.0 - s * (9.0 - s * (18.0 - 10.0 * s))
            p, v, a = p + h * self._a0, v + h1 * self._a0, a + h2 * self._a0
        return p, v, a
