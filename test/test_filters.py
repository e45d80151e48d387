"""Feedback filters: the Butterworth low-pass (the paper's kind) and the
tracking filter the myRIO bridge uses by default."""
import math

import numpy as np
import pytest

from dar_control.errors import DomainError
from dar_control.filters import LowPass, TrackingFilter, VelocityEstimator

DT = 1e-3
QUANTUM = 2 * math.pi / 4096          # one count of the rig's encoders [rad]


def _run(filt, z, dts=None):
    out = [filt.step(z[k], None if dts is None else dts[k]) for k in range(len(z))]
    return np.array([o[0] for o in out]), np.array([o[1] for o in out])


@pytest.mark.parametrize("accel", [0.0, 3.0])
def test_tracking_filter_has_no_lag_on_constant_velocity_or_acceleration(accel):
    t = np.arange(3000) * DT
    z = (0.2 + 1.5 * t + 0.5 * accel * t**2)[:, None] * np.ones(4)
    q, qd = _run(TrackingFilter(4, 6e-3, DT), z)
    np.testing.assert_allclose(q[-500:], z[-500:], atol=1e-9)
    np.testing.assert_allclose(qd[-500:], (1.5 + accel * t[-500:])[:, None] * np.ones(4), atol=1e-6)


def test_tracking_filter_on_quantised_counts_beats_the_lowpass_lag():
    """A joint moving at 1 rad/s through 4096-count encoders: the tracker's
    position is unbiased, the 50 Hz Butterworth lags by its group delay
    (√2/ω_c = 4.5 ms → 4.5 mrad); both velocities are far below the raw
    backward difference's one-count-per-ms noise."""
    t = np.arange(4000) * DT
    true = 0.3 + 1.0 * t
    z = (np.round(true / QUANTUM) * QUANTUM)[:, None] * np.ones(2)
    q_t, v_t = _run(TrackingFilter(2, 6e-3, DT), z)
    lp, ve = LowPass(2, 50.0, DT), VelocityEstimator(2, 50.0, DT)
    q_l = np.array([lp.step(x) for x in z])
    v_l = np.array([ve.step(x) for x in z])
    tail = slice(1000, None)
    bias_t = np.mean(q_t[tail, 0] - true[tail])
    bias_l = np.mean(q_l[tail, 0] - true[tail])
    assert abs(bias_t) < 0.1 * QUANTUM
    assert bias_l == pytest.approx(-math.sqrt(2) / (2 * math.pi * 50.0), rel=0.05)
    assert np.std(v_t[tail, 0] - 1.0) < 0.2 and np.std(v_l[tail, 0] - 1.0) < 0.2
    raw = np.diff(z[:, 0]) / DT
    assert np.std(raw[tail] - 1.0) > 0.5


def test_tracking_filter_follows_a_varying_step_and_resets():
    rng = np.random.default_rng(1)
    dts = rng.uniform(0.5e-3, 1.5e-3, 3000)
    t = np.cumsum(dts)
    z = (0.7 * t)[:, None] * np.ones(3)
    f = TrackingFilter(3, 6e-3, DT)
    q, qd = _run(f, z, dts)
    np.testing.assert_allclose(qd[-200:], 0.7, atol=0.02)
    np.testing.assert_allclose(q[-200:], z[-200:], atol=1e-4)
    f.reset()
    q0, v0 = f.step(np.full(3, 5.0))        # at rest where first seen after a reset
    np.testing.assert_array_equal(q0, 5.0)
    np.testing.assert_array_equal(v0, 0.0)


def test_tracking_filter_refuses_bad_parameters():
    with pytest.raises(DomainError, match="time_constant_s"):
        TrackingFilter(4, 0.0, DT)
    with pytest.raises(DomainError, match="dt"):
        TrackingFilter(4, 6e-3, -1.0)
