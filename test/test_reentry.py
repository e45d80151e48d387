"""dar_control.reentry: the quintic that takes the reference from the measured
state back onto the path after a gap (issue 13). Hand-derived boundary values
and the derivatives checked against finite differences."""
import numpy as np
import pytest

from dar_control.errors import DomainError
from dar_control.reentry import Reentry

T = 0.5
T0 = 7_000_000_000          # [ns]
D0 = np.array([0.3, -0.2, 0.05, 0.0])
V0 = np.array([-2.0, 1.5, 0.0, 0.4])


def _at(r, tau, q_d=np.zeros(4), qd=np.zeros(4), qdd=np.zeros(4)):
    return r.apply(T0 + int(round(tau * 1e9)), q_d, qd, qdd)


def test_starts_on_the_state_and_ends_on_the_path():
    r = Reentry(T)
    q = np.array([1.0, 2.0, 3.0, 4.0])
    q_d, qd_d = q - D0, np.array([0.1, 0.2, 0.3, 0.4])
    r.start(T0, q, qd_d + V0, q_d, qd_d)
    p, v, a = r.apply(T0, q_d, qd_d, np.zeros(4))
    np.testing.assert_allclose(p, q, atol=1e-15)               # e = 0
    np.testing.assert_allclose(v, qd_d + V0, atol=1e-15)       # ė = 0
    np.testing.assert_allclose(a, 0.0, atol=1e-12)             # no acceleration step: no torque step
    for tau in (T - 1e-6,):                                    # the offset and its derivatives vanish at T
        p, v, a = _at(r, tau)
        assert np.abs(p).max() < 1e-12 and np.abs(v).max() < 1e-6 and np.abs(a).max() < 1e-3
    assert r.active
    out = _at(r, T, q_d, qd_d)
    assert out[0] is q_d and not r.active                      # done: the path itself


def test_derivatives_are_those_of_the_offset():
    r = Reentry(T)
    r.start(T0, D0, V0, np.zeros(4), np.zeros(4))
    h = 1e-6
    for tau in (0.05, 0.2, 0.37):
        p0, v0, a0 = _at(r, tau)
        p1, v1, _ = _at(r, tau + h)
        pm, vm, _ = _at(r, tau - h)
        np.testing.assert_allclose((p1 - pm) / (2 * h), v0, atol=1e-6)
        np.testing.assert_allclose((v1 - vm) / (2 * h), a0, atol=1e-4)


def test_not_started_passes_the_reference_through_and_bad_duration_is_refused():
    r = Reentry(T)
    ref = (np.ones(4), np.zeros(4), np.zeros(4))
    assert r.apply(T0, *ref) == ref
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(DomainError, match="duration_s"):
            Reentry(bad)


def test_from_a_reference_with_its_acceleration_stays_c2():
    """Started from the reference followed last (position, velocity and
    acceleration), the new reference equals it at the start and the path at T."""
    r = Reentry(T)
    p0, v0, a0 = np.array([0.1, 0.2, 0.3, 0.4]), np.array([1.0, -0.5, 0.2, 0.0]), np.array([3.0, -2.0, 0.5, 1.0])
    q_d, qd_d, qdd_d = np.zeros(4), np.full(4, 0.3), np.full(4, -1.0)
    r.start(T0, p0, v0, q_d, qd_d, a0, qdd_d)
    p, v, a = r.apply(T0, q_d, qd_d, qdd_d)
    np.testing.assert_allclose(p, p0, atol=1e-15)
    np.testing.assert_allclose(v, v0, atol=1e-15)
    np.testing.assert_allclose(a, a0, atol=1e-12)
    p, v, a = _at(r, T - 1e-7, q_d, qd_d, qdd_d)
    np.testing.assert_allclose(p, q_d, atol=1e-9)
    np.testing.assert_allclose(v, qd_d, atol=1e-6)
    np.testing.assert_allclose(a, qdd_d, atol=1e-4)
    h = 1e-5                                # the offset's velocity is its position's derivative
    (pa, va, _), (pb, vb, _) = _at(r, 0.2 - h), _at(r, 0.2 + h)
    _, v, a = _at(r, 0.2)
    np.testing.assert_allclose((pb - pa) / (2 * h), v, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose((vb - va) / (2 * h), a, rtol=1e-5, atol=1e-5)


def test_remaining_time_counts_down_and_is_zero_when_done():
    r = Reentry(T)
    assert r.remaining_s(T0) == 0.0
    r.start(T0, D0, V0, np.zeros(4), np.zeros(4))
    assert r.remaining_s(T0) == pytest.approx(T)
    assert r.remaining_s(T0 + 200_000_000) == pytest.approx(T - 0.2)
    _at(r, T + 1e-3)                        # applied past its end: over
    assert not r.active and r.remaining_s(T0 + 200_000_000) == 0.0
