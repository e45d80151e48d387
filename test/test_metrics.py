"""Metrics against closed forms (dar_control.analysis)."""
from __future__ import annotations

import csv
import io
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.optimize import brentq

from dar_control.analysis import (RunData, fault_deviation, iae, itae, max_abs, peak_abs,
                                  recovery_band, recovery_time, rms, run_metrics, step_metrics,
                                  total_variation)
from dar_control.analysis.metrics import RECOVERY_FLOOR
from dar_control.analysis.table import (PAPER_PAIRS, PAPER_TABLE_V, PHASE_ROWS, RUN_ROWS,
                                        format_comparison, format_table, format_text, paper_metrics,
                                        row_label)
from dar_control.errors import DimensionError, DomainError

TABLES_YAML = Path("/work/shared/paper/tables.yaml")


# ----------------------------------------------------------- closed forms
def first_order(t, tau):
    return 1.0 - np.exp(-np.asarray(t) / tau)


def second_order(t, zeta, wn):
    """Unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), 0 < zeta < 1."""
    t = np.asarray(t, dtype=float)
    wd = wn * math.sqrt(1 - zeta * zeta)
    return 1.0 - np.exp(-zeta * wn * t) / math.sqrt(1 - zeta * zeta) * np.sin(wd * t + math.acos(zeta))


def exact_settling(f, y_final, band, t_end, dt=1e-5):
    """Last time |f(t) - y_final| = band: dense scan of the closed form, then brentq."""
    tt = np.arange(0.0, t_end, dt)
    out = np.nonzero(np.abs(f(tt) - y_final) > band)[0]
    if out.size == 0:
        return 0.0
    k = out[-1]
    g = lambda s: abs(float(f(s)) - y_final) - band  # noqa: E731
    return brentq(g, tt[k], tt[k + 1], xtol=1e-14)


def rel(a, b):
    return abs(a - b) / abs(b)


# ------------------------------------------------------------ step metrics
@pytest.mark.parametrize("tau", [0.05, 0.3, 1.0])
@pytest.mark.parametrize("y0, yf", [(0.0, 1.0), (0.5, 2.0), (1.0, -2.0), (0.0, -0.3)])
def test_first_order_step(tau, y0, yf):
    t = np.linspace(0.0, 12 * tau, 6001)
    y = y0 + (yf - y0) * first_order(t, tau)
    m = step_metrics(t, y, y0, yf, band_floor=0.0)
    assert rel(m.settling_time, tau * math.log(50)) < 1e-4
    assert rel(m.rise_time, tau * math.log(9)) < 1e-4
    assert m.overshoot == 0.0 and m.overshoot_pct == 0.0 and m.peak_time is None
    assert m.moved and m.band == pytest.approx(0.02 * abs(yf - y0))
    # tail = last 10 % of [0, 12 tau]; mean of |delta| e^{-t/tau} over it
    d = abs(yf - y0)
    expect = d * tau * (math.exp(-10.8) - math.exp(-12)) / (1.2 * tau)
    assert m.steady_state_error == pytest.approx(expect, rel=1e-3)


@pytest.mark.parametrize("zeta, wn", [(0.2, 5.0), (0.5, 2.0), (0.7, 10.0), (0.35, 1.0)])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_second_order_step(zeta, wn, sign):
    t_end = 12.0 / (zeta * wn)
    t = np.linspace(0.0, t_end, 20001)
    y = sign * second_order(t, zeta, wn)
    m = step_metrics(t, y, 0.0, sign, band_floor=0.0)
    os_exact = math.exp(-zeta * math.pi / math.sqrt(1 - zeta * zeta))
    assert rel(m.overshoot, os_exact) < 1e-4
    assert rel(m.overshoot_pct, 100 * os_exact) < 1e-4
    assert rel(m.peak_time, math.pi / (wn * math.sqrt(1 - zeta * zeta))) < 1e-3
    ts = exact_settling(lambda s: second_order(s, zeta, wn), 1.0, 0.02, t_end)
    assert rel(m.settling_time, ts) < 1e-3


def test_second_order_settling_coarse_nonuniform():
    zeta, wn = 0.4, 3.0
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.5e-3, 5e-3, 4000))
    t -= t[0]
    m = step_metrics(t, second_order(t, zeta, wn), 0.0, 1.0, band_floor=0.0)
    ts = exact_settling(lambda s: second_order(s, zeta, wn), 1.0, 0.02, t[-1])
    assert rel(m.settling_time, ts) < 1e-2


def test_settling_counts_from_t0():
    t = np.linspace(0, 10, 10001)
    y = np.where(t < 2, 0.0, first_order(t - 2, 0.5))
    m = step_metrics(t, y, 0.0, 1.0, t0=2.0, band_floor=0.0)
    assert rel(m.settling_time, 0.5 * math.log(50)) < 1e-4
    assert rel(m.rise_time, 0.5 * math.log(9)) < 1e-4


def test_steady_state_error_constant_offset():
    t = np.linspace(0, 5, 5001)
    c = 0.013
    y = 1.0 + c - (1.0 + c) * np.exp(-t / 0.1)
    m = step_metrics(t, y, 0.0, 1.0)
    assert m.steady_state_error == pytest.approx(c, rel=1e-9)
    m2 = step_metrics(t, y, 0.0, 1.0, ss_window=0.2, y_ref=np.ones_like(t))
    assert m2.steady_state_error == pytest.approx(c, rel=1e-9)
    # the offset is inside the 2 % band: settles when (1+c) e^{-t/tau} - c = 0.02
    assert rel(m.settling_time, 0.1 * math.log((1 + c) / (0.02 + c))) < 1e-4


def test_joint_that_does_not_move():
    t = np.linspace(0, 2, 2001)
    y = np.full_like(t, 0.7)
    m = step_metrics(t, y, 0.7, 0.7)
    assert m.settling_time == 0.0 and m.steady_state_error == 0.0
    assert not m.moved and m.overshoot is None and m.overshoot_pct is None
    assert m.rise_time is None and m.peak_time is None
    # a tiny move (below the floor) with noise inside the floor: settled at once
    small = 0.7 + 1e-4 * np.sin(40 * t)
    m = step_metrics(t, small, 0.7, 0.7 + 5e-4, band_floor=math.radians(0.1))
    assert m.band == pytest.approx(math.radians(0.1)) and not m.moved
    assert m.settling_time == 0.0
    # the floor decides when the move is tiny: settling of 0.7 + e^{-t} tail
    y = 0.7 + 0.01 * np.exp(-t / 0.1)
    m = step_metrics(t, y, 0.71, 0.7, band_floor=0.001)
    assert rel(m.settling_time, 0.1 * math.log(10)) < 1e-4


def test_never_settling_and_never_rising():
    t = np.linspace(0, 10, 10001)
    osc = 1.0 + 0.1 * np.sin(3 * t)
    m = step_metrics(t, osc, 0.0, 1.0)
    assert m.settling_time is None
    ramp = 0.05 * t  # reaches 0.5 of a unit move
    m = step_metrics(t, ramp, 0.0, 1.0)
    assert m.settling_time is None and m.rise_time is None and m.overshoot == 0.0


def test_step_metrics_rejects_bad_input():
    t = np.linspace(0, 1, 11)
    with pytest.raises(DimensionError):
        step_metrics(t, np.zeros(10), 0, 1)
    with pytest.raises(DomainError):
        step_metrics(t[::-1], np.zeros(11), 0, 1)
    with pytest.raises(DomainError):
        step_metrics(t, np.full(11, np.nan), 0, 1)
    with pytest.raises(DomainError):
        step_metrics(t, np.zeros(11), 0, 1, band=0.0)
    with pytest.raises(DomainError):
        step_metrics(t, np.zeros(11), 0, 1, t0=1.0)


@settings(max_examples=60, deadline=None)
@given(a=st.floats(-50, 50).filter(lambda x: abs(x) > 1e-2), b=st.floats(-10, 10),
       zeta=st.floats(0.15, 0.9))
def test_step_metrics_affine_invariance(a, b, zeta):
    """y -> a y + b (a < 0 reverses the move): times unchanged, amplitudes x |a|."""
    t = np.linspace(0, 40 / zeta, 4001)
    y = second_order(t, zeta, 1.0)
    ref = step_metrics(t, y, 0.0, 1.0, band_floor=0.0)
    m = step_metrics(t, a * y + b, b, a + b, band_floor=0.0)
    assert m.settling_time == pytest.approx(ref.settling_time, rel=1e-6, abs=1e-9)
    assert m.rise_time == pytest.approx(ref.rise_time, rel=1e-6)
    assert m.overshoot == pytest.approx(abs(a) * ref.overshoot, rel=1e-6, abs=1e-12)
    assert m.overshoot_pct == pytest.approx(ref.overshoot_pct, rel=1e-6, abs=1e-9)


# ----------------------------------------------------------- error metrics
@pytest.mark.parametrize("uniform", [True, False])
def test_iae_itae_rms_closed_form(uniform):
    T = 5.0
    if uniform:
        t = np.linspace(0, T, 5001)
    else:
        t = np.sort(np.concatenate([[0, T], np.random.default_rng(2).uniform(0, T, 6000)]))
    e = np.exp(-t)
    assert rel(iae(t, e), 1 - math.exp(-T)) < 1e-5
    assert rel(itae(t, e), 1 - (1 + T) * math.exp(-T)) < 1e-5
    assert rel(rms(t, e), math.sqrt((1 - math.exp(-2 * T)) / (2 * T))) < 1e-5
    assert max_abs(-e) == 1.0


def test_iae_sign_changes_and_itae_origin():
    t = np.linspace(0, 2 * math.pi, 2001)
    e = np.sin(t)
    assert rel(iae(t, e), 4.0) < 1e-5
    assert rel(itae(t, e), 4 * math.pi) < 1e-5
    assert rel(rms(t, e), 1 / math.sqrt(2)) < 1e-5
    # exact for a piecewise-linear signal crossing zero between samples
    assert iae([0.0, 1.0], [1.0, -1.0]) == pytest.approx(0.5, abs=1e-15)
    assert iae([0.0, 1.0, 3.0], [0.0, 2.0, -2.0]) == pytest.approx(1.0 + 2.0, abs=1e-15)
    # ITAE with t counted from t0 = 1 for e = 1 on [1, 3]: ∫_0^2 s ds = 2
    assert itae([1.0, 2.0, 3.0], [1.0, 1.0, 1.0]) == pytest.approx(2.0, abs=1e-15)
    assert rms([0.0, 0.5, 3.0], [-2.0, -2.0, -2.0]) == pytest.approx(2.0, abs=1e-15)


def test_total_variation_square_wave():
    A, f = 1.5, 2.0
    t = np.arange(0, 3.0, 1e-3) + 0.25e-3  # no sample on a zero of the sine
    u = A * np.sign(np.sin(2 * math.pi * f * t))
    transitions = 2 * f * 3.0 - 1  # edges at k / (2 f), k = 1 .. 11
    assert total_variation(u) == pytest.approx(2 * A * transitions, abs=1e-12)
    assert peak_abs(u) == A
    assert total_variation(np.linspace(0, 3, 100)) == pytest.approx(3.0)  # monotone: |end - start|


# ----------------------------------------------------------- fault metrics
def test_fault_deviation_and_recovery_closed_form():
    t = np.arange(0, 8, 1e-3)
    onset, a0, A, tau = 4.0, 1e-3, 0.05, 0.2
    e = np.where(t < onset, a0, a0 + A * np.exp(-(t - onset) / tau))
    assert fault_deviation(t, e, onset) == pytest.approx(a0 + A, rel=1e-12)
    assert recovery_band(t, e, onset) == pytest.approx(2 * a0)
    # |e| <= 2 a0 when A e^{-s/tau} = a0
    assert rel(recovery_time(t, e, onset), tau * math.log(A / a0)) < 1e-4
    # no pre-fault error: the floor is the band
    e0 = np.where(t < onset, 0.0, A * np.exp(-(t - onset) / tau))
    assert recovery_band(t, e0, onset) == RECOVERY_FLOOR
    assert rel(recovery_time(t, e0, onset), tau * math.log(A / RECOVERY_FLOOR)) < 1e-4


def test_recovery_degenerate_cases():
    t = np.linspace(0, 6, 6001)
    calm = 1e-3 * np.sin(7 * t)
    assert recovery_time(t, calm, 4.0) == 0.0
    drift = np.where(t < 4.0, 0.0, 0.01 * (t - 4.0))
    assert recovery_time(t, drift, 4.0) is None
    assert fault_deviation(t, drift, 7.0) is None and recovery_time(t, drift, 7.0) is None


# ------------------------------------------------------------------ RunData
def _arrays(n=101):
    t = np.linspace(0, 1, n)
    z = np.zeros((n, 4))
    return dict(t=t, q=z, q_ref=z, torque_cmd=z)


def test_rundata_validation():
    run = RunData.from_arrays(**_arrays())
    assert run.U_true is None and run.U_hat is None and run.s is None
    assert run.joint_names == ("q1", "q2", "q3", "q4") and run.e.shape == (101, 4)
    with pytest.raises(DimensionError, match="q_ref"):
        RunData.from_arrays(**{**_arrays(), "q_ref": np.zeros((101, 3))})
    with pytest.raises(DomainError, match="strictly increasing"):
        RunData.from_arrays(**{**_arrays(), "t": np.r_[0, 0, np.linspace(0.1, 1, 99)]})
    q = np.zeros((101, 4))
    q[3, 2] = np.nan
    with pytest.raises(DomainError, match="q must be finite"):
        RunData.from_arrays(**{**_arrays(), "q": q})
    RunData.from_arrays(**_arrays(), U_hat=q)  # optional: NaN = not recorded
    with pytest.raises(DomainError):
        RunData.from_arrays(**_arrays(), U_hat=np.full((101, 4), np.inf))
    with pytest.raises(TypeError, match="unknown"):
        RunData.from_arrays(**_arrays(), torque=1)
    with pytest.raises(TypeError, match="missing"):
        RunData.from_arrays(t=np.arange(3.0))
    with pytest.raises(DomainError, match="overlapping"):
        RunData.from_arrays(**_arrays(), segments=(("a", 0, 0.6), ("b", 0.5, 1)))


def test_rundata_copies_and_windows():
    src = _arrays()
    src["q"] = np.tile(src["t"][:, None], (1, 4))
    run = RunData.from_arrays(**src, segments={"phase1": (0, 0.5), "grasp": (0.5, 1.0)},
                              fault_onsets=(0.8, 0.3), saturated=np.zeros((101, 4), bool))
    src["q"][:] = 99.0
    assert run.q[10, 0] == pytest.approx(0.1)
    with pytest.raises(ValueError):
        run.q[0, 0] = 1.0
    assert run.fault_onsets == (0.3, 0.8) and run.saturated.dtype == float
    w = run.window(0.4, 0.7)
    assert w.t[0] == pytest.approx(0.4) and w.t[-1] == pytest.approx(0.7) and w.n_samples == 31
    assert w.segments == run.segments and w.fault_onsets == run.fault_onsets  # schedule kept
    assert run.segment_window("grasp").t[0] == pytest.approx(0.5)
    with pytest.raises(DomainError):
        run.segment_window("hold")


# -------------------------------------------------------------- run_metrics
TAU1, ZETA, WN, TAU_F = 0.1, 0.5, 20.0, 0.05
SEG = (("phase1", 0.0, 1.5), ("grasp", 1.5, 2.0), ("phase2", 2.0, 4.5), ("hold", 4.5, 7.0))
T2 = 2.0
Y0 = np.radians([0.0, 150.0, 180.0, -150.0])
D1 = np.radians([30.0, -25.0, 0.0, 10.0])     # q3 does not move in phase 1
D2 = np.radians([20.0, -15.0, 12.0, 8.0])
C4 = math.radians(0.05)                       # q4 keeps a constant offset
FAULT = {0: (4.0, math.radians(0.2)), 1: (4.0, math.radians(0.1)), 2: (4.5, math.radians(0.15))}


def _q_ref(t, j):
    y1 = Y0[j] + D1[j]
    return np.where(t <= 0.0, Y0[j], np.where(t <= T2, y1, y1 + D2[j]))


def _q(t, j):
    t = np.asarray(t, dtype=float)
    off = C4 if j == 3 else 0.0
    p1 = Y0[j] + (D1[j] + off) * first_order(t, TAU1)
    p2 = Y0[j] + D1[j] + off + D2[j] * second_order(np.maximum(t - T2, 0.0), ZETA, WN)
    q = np.where(t < T2, p1, p2)
    if j in FAULT:
        t_f, a = FAULT[j]
        q = q + np.where(t >= t_f, a * np.exp(-(t - t_f) / TAU_F), 0.0)
    return q


@pytest.fixture(scope="module")
def synthetic_run():
    t = np.arange(0.0, 7.0, 1e-4)
    q = np.stack([_q(t, j) for j in range(4)], axis=1)
    q_ref = np.stack([_q_ref(t, j) for j in range(4)], axis=1)
    u = 0.5 * np.sign(np.sin(2 * math.pi * (t + 0.05e-3)))[:, None] * np.array([1.0, 2.0, 3.0, 4.0])
    return RunData.from_arrays(t=t, q=q, q_ref=q_ref, torque_cmd=u, torque_applied=u, segments=SEG,
                               fault_onsets=(4.5, 4.0), meta={"controller": "synthetic"})


def _quad_abs_e(j, a, b, weight=lambda s: 1.0, power=1):
    f = lambda s: weight(s) * abs(float(_q(s, j)) - float(_q_ref(np.array(s), j))) ** power  # noqa: E731
    pts = [x for x in (T2, 4.0, 4.5) if a < x < b]
    return quad(f, a, b, points=pts or None, limit=800, epsabs=1e-13)[0]


def test_run_metrics_synthetic(synthetic_run):
    m = run_metrics(synthetic_run)
    json.dumps(m, allow_nan=False)
    # the grasp (0.5 s) is shorter than the 1 s steady window: said, and the window shortened
    assert m["warnings"] == ["phase1: the rest after the move is 0.5 s, shorter than the steady window (1 s); "
                             "steady figures over 0.5 s"]
    assert m["joints"] == ["q1", "q2", "q3", "q4"]
    p1, p2 = m["phases"]["phase1"], m["phases"]["phase2"]
    band_floor = math.radians(0.1)
    for j in range(4):
        off = C4 if j == 3 else 0.0
        # phase 1: first-order moves from t = 0, window [0, 2]
        if D1[j] == 0.0:
            assert p1["settling_time_s"][j] == 0.0 and p1["overshoot_deg"][j] is None
        else:
            b = 0.02 * abs(D1[j])
            ts = exact_settling(lambda s: _q(s, j), Y0[j] + D1[j], b, 1.5)
            assert rel(p1["settling_time_s"][j], ts) < 1e-2
            if j != 3:
                assert rel(ts, TAU1 * math.log(50)) < 1e-6
                assert rel(p1["rise_time_s"][j], TAU1 * math.log(9)) < 1e-2
                assert p1["overshoot_deg"][j] == 0.0
            else:
                assert p1["overshoot_deg"][j] == pytest.approx(math.degrees(C4), rel=1e-6)
        # tail [1.8, 2] s: the first-order residue e^{-18} |D1| < 1e-6 deg
        assert p1["steady_state_error_deg"][j] == pytest.approx(math.degrees(off), abs=1e-6)
        for key, kw in (("iae_deg_s", {}), ("itae_deg_s2", {"weight": lambda s: s}),
                        ("rms_error_deg", {"power": 2})):
            expect = _quad_abs_e(j, 0.0, 2.0, **kw)
            if key == "rms_error_deg":
                expect = math.sqrt(expect / 2.0)
            got = p1[key][j]
            if expect == 0.0:
                assert got == 0.0
            else:
                assert rel(math.radians(got), expect) < 1e-2, (key, j)
        # phase 2: second-order moves from t = 2, window [2, 7]; the fault bumps stay in the band
        b2 = max(0.02 * abs(D2[j]), band_floor)
        ts2 = exact_settling(lambda s: _q(s + T2, j), Y0[j] + D1[j] + D2[j], b2, 5.0)
        assert rel(p2["settling_time_s"][j], ts2) < 1e-2
        os_exact = abs(D2[j]) * math.exp(-ZETA * math.pi / math.sqrt(1 - ZETA ** 2)) + off * np.sign(D2[j])
        assert rel(p2["overshoot_deg"][j], math.degrees(os_exact)) < 1e-2
        assert rel(p2["peak_time_s"][j], math.pi / (WN * math.sqrt(1 - ZETA ** 2))) < 1e-2
        assert p2["steady_state_error_deg"][j] == pytest.approx(math.degrees(off), abs=1e-6)
        assert rel(math.radians(p2["iae_deg_s"][j]), _quad_abs_e(j, 2.0, 7.0)) < 1e-2
        assert p2["move_deg"][j] == pytest.approx(math.degrees(D2[j]))
    # faults: first onset (4.0 s) for every joint; band = 0.01 deg floor (pre-fault error ~ 0)
    fl = RECOVERY_FLOOR
    for j, (t_f, a) in FAULT.items():
        assert m["fault_deviation_deg"][j] == pytest.approx(math.degrees(a), rel=1e-6)
        assert rel(m["recovery_time_s"][j], (t_f - 4.0) + TAU_F * math.log(a / fl)) < 1e-2
    assert m["fault_deviation_deg"][3] == pytest.approx(math.degrees(C4), rel=1e-6)
    assert m["recovery_time_s"][3] == 0.0
    # torques: 0.5 k * square wave of 1 Hz over 7 s -> 13 edges of height k
    for j in range(4):
        assert m["peak_torque_nm"][j] == pytest.approx(0.5 * (j + 1))
        assert m["torque_total_variation"][j] == pytest.approx(13 * (j + 1), rel=1e-12)
        expect = math.sqrt(_quad_abs_e(j, 0.0, 7.0, power=2) / 7.0)
        assert rel(math.radians(m["rms_error_deg"][j]), expect) < 1e-2
    assert m["fault_onsets_s"] == [4.0, 4.5]
    # settled-error figures: phase 1 over [1.5, 2] (the grasp), phase 2 over [6, 7] / [5, 7]
    # (the data end one sample short of 7 s, at t_end)
    t_end = float(synthetic_run.t[-1])
    assert p1["steady_window_s"] == [1.5, 2.0] and p1["residual_window_s"] == [1.5, 2.0]
    assert p2["steady_window_s"] == [6.0, t_end] and p2["residual_window_s"] == [5.0, t_end]
    assert p2["settle_from_s"] == 4.5
    for j in range(4):
        off = math.degrees(C4) if j == 3 else 0.0   # the residues e^{-15}, e^{-10 t} are < 1e-4 deg
        for p in (p1, p2):
            assert p["steady_max_error_deg"][j] == pytest.approx(off, abs=1e-4)
            assert p["steady_rms_error_deg"][j] == pytest.approx(off, abs=1e-4)
            assert p["residual_p2p_deg"][j] == pytest.approx(0.0, abs=1e-4)   # an offset is no oscillation
        assert p2["settling_time_q_s"][j] == p2["settling_time_s"][j]
        # a step (its first sample is still at the old value): inside within one sample
        assert 0.0 < p2["settling_time_ref_s"][j] <= 1e-4
        assert p2["settling_lag_s"][j] == pytest.approx(p2["settling_time_s"][j] - p2["settling_time_ref_s"][j])
    # q3's fault (0.15 deg at 4.5 s, tau 0.05 s) leaves the 0.05 deg band after 0.05 ln 3 s
    assert rel(p2["settling_time_e_s"][2], TAU_F * math.log(0.15 / 0.05)) < 1e-2
    assert p2["settling_time_e_s"][0] == 0.0 and p2["error_settled"] == [True] * 4
    # q4's constant 0.05 deg offset does not settle in a 0.04 deg band
    tight = run_metrics(synthetic_run, error_band_deg=0.04)["phases"]["phase2"]
    assert tight["settling_time_e_s"][3] is None and tight["error_settled"][3] is False
    assert m["residual_p2p_deg"] == pytest.approx([0.0] * 4, abs=1e-4)


def test_run_metrics_truncated(synthetic_run):
    m = run_metrics(synthetic_run.window(0.0, 3.0))  # stops inside phase 2
    json.dumps(m, allow_nan=False)
    assert any("phase2 reference move ends" in w for w in m["warnings"])
    assert any("phase2 window" in w for w in m["warnings"])
    assert any("fault onset" in w for w in m["warnings"])
    p2 = m["phases"]["phase2"]
    assert p2["settling_time_s"] == [None] * 4 and p2["overshoot_deg"] == [None] * 4
    assert all(x is not None for x in p2["rms_error_deg"])
    assert m["fault_deviation_deg"] == [None] * 4
    assert m["phases"]["phase1"]["settling_time_s"][0] is not None

    m = run_metrics(synthetic_run.window(0.0, 1.0))  # stops inside phase 1
    assert m["phases"]["phase1"]["settling_time_s"] == [None] * 4
    assert m["phases"]["phase2"]["rms_error_deg"] == [None] * 4
    assert m["phases"]["phase2"]["window_s"] is None
    assert any("phase2 starts at 2 s, after the data ends" in w for w in m["warnings"])


def test_run_metrics_missing_segments(synthetic_run):
    arrays = {k: getattr(synthetic_run, k) for k in ("t", "q", "q_ref", "torque_cmd")}
    run = RunData.from_arrays(**arrays, segments=SEG[:1] + SEG[2:3])  # no grasp, no hold
    m = run_metrics(run)
    assert sum("missing" in w for w in m["warnings"]) == 2
    assert m["phases"]["phase1"]["window_s"] == [0.0, 1.5]
    assert m["fault_deviation_deg"] == [None] * 4  # no onsets given: not an error
    run = RunData.from_arrays(**arrays)
    m = run_metrics(run)
    assert m["phases"]["phase1"]["settling_time_s"] == [None] * 4 and len(m["warnings"]) == 2
    assert m["rms_error_deg"][0] is not None


# --------------------------------------------------------------------- tables
@pytest.mark.parametrize("fmt", ["text", "markdown", "csv"])
def test_table_formats_have_every_row(synthetic_run, fmt):
    m = run_metrics(synthetic_run)
    txt = format_table(m, fmt)
    for j in ("q1", "q2", "q3", "q4"):
        assert j in txt
    if fmt == "csv":
        rows = list(csv.DictReader(io.StringIO(txt)))
        assert len(rows) == 2 * len(PHASE_ROWS)
        assert {(r["phase"], r["metric"]) for r in rows} == {
            (p, k) for p in ("phase1", "phase2") for k, _, _ in PHASE_ROWS}
        r = next(r for r in rows if r["phase"] == "phase2" and r["metric"] == "settling_time_q_s")
        assert float(r["q1"]) == m["phases"]["phase2"]["settling_time_s"][0]
        r = next(r for r in rows if r["phase"] == "phase2" and r["metric"] == "steady_max_error_deg")
        assert float(r["q4"]) == m["phases"]["phase2"]["steady_max_error_deg"][3]
    else:
        assert "First phase" in txt and "Second phase" in txt
        for _, label, _ in PHASE_ROWS:
            lab = row_label(label, m["settings"])
            assert txt.count(lab.replace("|", "\\|") if fmt == "markdown" else lab) == 2, lab
        assert f"{m['phases']['phase1']['settling_time_s'][0]:.3f}" in txt
        # the printed steady error is the max-based one; the old mean is not a row
        assert "Steady max |e|, last 1 s" in txt.replace("\\|", "|") and "Steady error (°)" not in txt


def test_row_labels_follow_the_settings(synthetic_run):
    m = run_metrics(synthetic_run, steady_window=0.25, residual_window=1.5, error_band_deg=0.02)
    txt = format_text(m)
    assert "last 0.25 s" in txt and "last 1.5 s" in txt and "±0.02°" in txt
    assert m["phases"]["phase2"]["steady_window_s"][0] == 6.75     # hold.end - 0.25 s


@pytest.mark.parametrize("fmt", ["text", "markdown", "csv"])
def test_comparison_and_paper_rows(synthetic_run, fmt):
    m = run_metrics(synthetic_run)
    txt = format_comparison({"alpha=0.95": m, "alpha=0.8": m}, fmt, paper=True, whole_run=True)
    for label in ("alpha=0.95", "alpha=0.8", "Table V"):
        assert label in txt
    assert "1.090" in txt or "1.09" in txt  # paper phase-1 settling of q3
    if fmt == "csv":
        rows = list(csv.DictReader(io.StringIO(txt)))
        assert len(rows) == (2 * len(PHASE_ROWS) + len(RUN_ROWS)) * 3
        paper = {(r["phase"], r["metric"]): r for r in rows if r["run"].startswith("Table V")}
        assert float(paper[("phase2", "steady_max_error_deg")]["q2"]) == 2.78       # Table V steady error
        assert float(paper[("phase1", "settling_time_q_s")]["q3"]) == 1.09
        assert paper[("phase1", "residual_p2p_deg")]["q1"] == ""                    # not in Table V
    else:
        # every paired row is marked and every note says whether the figures compare
        for key, (_, mark) in PAPER_PAIRS.items():
            assert txt.count(f"[{mark}]") >= 3, key                    # 2 phases + the note
        assert txt.count("NOT COMPARABLE") == 2 and "COMPARABLE IN NAME ONLY" in txt
    single = format_table(m, fmt, paper=True)
    if fmt == "csv":
        assert sum(r.startswith("phase") and "Table V" in r for r in single.splitlines()) == 6
        assert "NOT COMPARABLE" not in single
    else:
        rows = [ln for ln in single.splitlines() if ln.lstrip("| ").startswith("Table V [")]
        assert len(rows) == 6  # settling, overshoot, steady error x 2 phases
        assert "1.800" in single and "NOT COMPARABLE" in single
        assert "Peer columns" not in single and "Peer columns" in format_table(m, fmt, paper="MRAC-SMC [19]")
    with pytest.raises(DomainError):
        format_table(m, "html")
    with pytest.raises(DomainError):
        format_comparison({"a": m, "b": {**m, "joints": ["a", "b", "c", "d"]}})


def test_format_text_title_and_whole_run(synthetic_run):
    txt = format_text(run_metrics(synthetic_run), title="synthetic, alpha = 0.95")
    assert txt.splitlines()[0] == "synthetic, alpha = 0.95"
    assert "Whole run" in txt and "Recovery time (s)" in txt and "Torque TV (N m)" in txt
    assert "Residual e p-p, last 2 s of the run" in txt


def test_none_prints_as_dash():
    m = paper_metrics("Fuzzy SMC [32]")
    assert "-" in format_table(m).split("Overshoot")[1].splitlines()[0]
    rows = list(csv.DictReader(io.StringIO(format_table(m, "csv"))))
    assert next(r for r in rows if r["metric"] == "overshoot_deg")["q1"] == ""
    # a paper dict has no flags: its missing settling figures are "-", not "never"
    assert "never" not in format_table(m)


@pytest.mark.skipif(not TABLES_YAML.exists(), reason="shared paper tables not available")
def test_paper_constant_matches_tables_yaml():
    yaml = pytest.importorskip("yaml")
    src = yaml.safe_load(TABLES_YAML.read_text())["table_V"]
    names = {"AIFO-FTSMC": "AIFO-FTSMC (FO=0.95)", "Fuzzy-SMC-ref32": "Fuzzy SMC [32]",
             "Neural-SMC-ref20": "Neural SMC [20]", "MRAC-SMC-ref19": "MRAC-SMC [19]"}
    keys = {"settling_s": "settling_time_s", "overshoot_deg": "overshoot_deg",
            "steady_error_deg": "steady_state_error_deg"}
    for ysrc, mine in names.items():
        for phase in ("phase1", "phase2"):
            for yk, mk in keys.items():
                val = src[ysrc][phase][yk]
                want = [None] * 4 if val == "X" else [float(x) for x in val]
                assert PAPER_TABLE_V[mine][phase][mk] == want, (ysrc, phase, yk)


def test_analysis_imports_without_rclpy():
    code = "import sys; sys.modules['rclpy'] = None; import dar_control.analysis.table, dar_control.analysis"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1])


# ------------------------------------------------- windowed figures (windowed.py)
from dar_control.analysis.windowed import (error_settling_time, interval_max_abs,  # noqa: E402
                                           interval_peak_to_peak, interval_rms, residual_peak_to_peak,
                                           tail_max_abs, window_max_abs, window_peak_to_peak, window_rms)


def test_decaying_oscillation_max_in_last_second():
    """e = A e^{-σt} cos 2πt on [0, T], T integer: |e| <= A e^{-σt} and e(T-1) = A e^{-σ(T-1)},
    so max |e| over [T-1, T] is exactly A e^{-σ(T-1)} (at the window's left end)."""
    A, sig, T = math.radians(0.43), 0.45, 10.0
    t = np.arange(0.0, T + 5e-4, 1e-3)
    e = A * np.exp(-sig * t) * np.cos(2 * math.pi * t)
    assert interval_max_abs(t, e, T - 1, T) == pytest.approx(A * math.exp(-sig * (T - 1)), rel=1e-9)
    # over [T-2, T]: max e at T-2; min e where tan 2πt = -σ/2π, just before T-1.5
    ts = T - 1.5 - math.atan(sig / (2 * math.pi)) / (2 * math.pi)
    expect = A * math.exp(-sig * (T - 2)) - A * math.exp(-sig * ts) * math.cos(2 * math.pi * ts)
    assert interval_peak_to_peak(t, e, T - 2, T) == pytest.approx(expect, rel=1e-5)   # 1 ms sampling of the trough


def test_offset_oscillation_max_rms_peak_to_peak():
    """e = c + A sin 2πf t over whole periods: max |e| = |c| + A, RMS = sqrt(c² + A²/2),
    peak-to-peak = 2A whatever the offset."""
    c, A, f = -0.002, 0.003, 2.0
    t = np.linspace(0.0, 3.0, 30001)
    e = c + A * np.sin(2 * math.pi * f * t)
    assert interval_max_abs(t, e, 1.0, 2.0) == pytest.approx(abs(c) + A, rel=1e-8)
    assert interval_rms(t, e, 1.0, 2.0) == pytest.approx(math.sqrt(c * c + A * A / 2), rel=1e-7)
    assert interval_peak_to_peak(t, e, 1.0, 3.0) == pytest.approx(2 * A, rel=1e-8)
    assert interval_peak_to_peak(t, np.full_like(t, c), 0.0, 3.0) == 0.0


def test_window_ends_are_interpolated_and_clipped():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    e = np.array([0.0, 1.0, -1.0, 0.0])
    # [0.25, 0.75] holds no sample: the interpolant is 0.25..0.75 there
    assert interval_max_abs(t, e, 0.25, 0.75) == pytest.approx(0.75)
    assert interval_peak_to_peak(t, e, 0.25, 0.75) == pytest.approx(0.5)
    assert interval_peak_to_peak(t, e, 0.5, 2.5) == pytest.approx(2.0)
    assert interval_max_abs(t, e, 2.5, 9.0) == pytest.approx(0.5)       # clipped to the data's end
    assert interval_rms(t, e, 1.5, 1.5) == 0.0                           # a point: |e| there
    assert interval_rms([0.0, 2.0], [3.0, 3.0], 0.5, 1.5) == pytest.approx(3.0)
    with pytest.raises(DomainError, match="misses the data"):
        interval_max_abs(t, e, 4.0, 5.0)
    with pytest.raises(DomainError, match="before t0"):
        interval_max_abs(t, e, 2.0, 1.0)
    with pytest.raises(DimensionError):
        interval_max_abs(t, e[:3], 0.0, 1.0)


def test_error_settling_decay_never_and_dwell():
    tm, E0, tau, band = 2.0, math.radians(0.5), 0.3, math.radians(0.05)
    t = np.arange(0.0, 8.0, 1e-3)
    e = np.where(t < tm, E0, E0 * np.exp(-(t - tm) / tau))
    # |e| = band when E0 e^{-s/τ} = band
    assert error_settling_time(t, e, tm, band) == pytest.approx(tau * math.log(E0 / band), rel=1e-5)
    assert error_settling_time(t, -e, tm, band) == pytest.approx(tau * math.log(E0 / band), rel=1e-5)
    assert error_settling_time(t, 0.5 * band * np.ones_like(t), tm, band) == 0.0
    # a ring of 0.1 deg, 4.4 s period: never settles in a 0.05 deg band
    ring = math.radians(0.1) * np.sin(2 * math.pi * t / 4.4)
    assert error_settling_time(t, ring, tm, band) is None
    # the same ring crossing zero 0.05 s before the end: in the band for < dwell -> still None;
    # only with dwell = 0 does it read as "settled" at the last entry into the band
    tz = t[-1] - 0.05
    ring = math.radians(0.1) * np.sin(2 * math.pi * (t - tz) / 4.4)
    assert error_settling_time(t, ring, tm, band) is None
    s_in = tz - 4.4 / (2 * math.pi) * math.asin(0.5) - tm
    assert error_settling_time(t, ring, tm, band, dwell=0.0) == pytest.approx(s_in, abs=1e-6)
    # a window shorter than the dwell cannot tell
    assert error_settling_time(t, e, 7.8, band) is None
    with pytest.raises(DomainError, match="band"):
        error_settling_time(t, e, tm, 0.0)


def test_window_wrappers_per_joint():
    t = np.linspace(0.0, 4.0, 4001)
    amp = np.array([1.0, 2.0, 3.0, 4.0]) * 1e-3
    e = np.sin(2 * math.pi * t)[:, None] * amp
    z = np.zeros((t.size, 4))
    run = RunData.from_arrays(t=t, q=e, q_ref=z, torque_cmd=z)
    np.testing.assert_allclose(window_max_abs(run, 3.0, 4.0), amp, rtol=1e-6)
    np.testing.assert_allclose(tail_max_abs(run), amp, rtol=1e-6)
    np.testing.assert_allclose(window_rms(run, 2.0, 4.0), amp / math.sqrt(2), rtol=1e-6)
    np.testing.assert_allclose(residual_peak_to_peak(run), 2 * amp, rtol=1e-6)
    np.testing.assert_allclose(residual_peak_to_peak(run, last_s=0.25), amp, rtol=1e-6)   # [3.75, 4]: -A..0
    np.testing.assert_allclose(window_peak_to_peak(run, 0.0, 1.0, x=3 * e), 6 * amp, rtol=1e-6)
    with pytest.raises(DimensionError, match="x has the wrong shape"):
        window_max_abs(run, 0.0, 1.0, x=e[:10])
    with pytest.raises(DomainError, match="last_s"):
        residual_peak_to_peak(run, last_s=0.0)


def _quintic(x):
    x = np.clip(x, 0.0, 1.0)
    return x ** 3 * (10 - 15 * x + 6 * x * x)


def test_error_settling_differs_from_the_references():
    """Phase 1: q_d is a 2 s quintic to D = 30 deg; q = (D - E0) s(t/2) lags it by E0 s(t/2), then
    the lag decays, e = -E0 e^{-(t-2)/tau}. Closed forms (band 2 % of D for q, 0.05 deg for e):
    T_s(q_d) = 2 x* with 1 - s(x*) = 0.02; T_s(q) = 2 + tau ln(E0 / 0.02 D);
    T_s(e) = tau ln(E0 / 0.05 deg) from the move's end. Phase 2: no move, e rings at 0.2 deg with a
    4.4 s period from 4 s on: never settles; max |e| over [7, 8] = 0.2 deg (a peak at 7.7 s)."""
    D, E0, tau = math.radians(30.0), math.radians(1.0), 0.4
    A, w = math.radians(0.2), 2 * math.pi / 4.4
    t = np.arange(0.0, 8.0 + 5e-5, 1e-4)
    ref = D * _quintic(t / 2.0)
    e = np.where(t < 2.0, -E0 * _quintic(t / 2.0), -E0 * np.exp(-(t - 2.0) / tau))
    e = np.where(t < 4.0, e, e + A * np.sin(w * (t - 4.0)))
    z = np.zeros((t.size, 4))
    run = RunData.from_arrays(t=t, q=(ref + e)[:, None] + z, q_ref=ref[:, None] + z, torque_cmd=z,
                              segments=(("phase1", 0.0, 2.0), ("grasp", 2.0, 4.0), ("phase2", 4.0, 5.0),
                                        ("hold", 5.0, 8.0)))
    m = run_metrics(run)
    assert m["warnings"] == []
    p1, p2 = m["phases"]["phase1"], m["phases"]["phase2"]
    x_star = brentq(lambda x: 1 - _quintic(x) - 0.02, 0.5, 1.0, xtol=1e-14)
    ts_ref, ts_q = 2 * x_star, 2 + tau * math.log(E0 / (0.02 * D))
    ts_e = tau * math.log(E0 / math.radians(0.05))
    assert p1["settling_time_ref_s"][0] == pytest.approx(ts_ref, abs=1e-4)
    assert p1["settling_time_q_s"][0] == pytest.approx(ts_q, abs=1e-4)
    assert p1["settling_lag_s"][0] == pytest.approx(ts_q - ts_ref, abs=2e-4)
    assert p1["settling_time_e_s"][0] == pytest.approx(ts_e, abs=1e-4) and p1["error_settled"][0] is True
    # steady window [3, 4]: |e| = E0 e^{-(t-2)/tau}, largest at 3 s
    assert p1["steady_max_error_deg"][0] == pytest.approx(math.degrees(E0 * math.exp(-1 / tau)), rel=1e-6)
    assert p1["residual_p2p_deg"][0] == pytest.approx(math.degrees(E0 * (1 - math.exp(-2 / tau))), rel=1e-6)
    # phase 2: the ring (the decay's e^{-5} E0 residue is < 0.007 deg at 4 s, e^{-7.5} E0 at 5 s)
    assert p2["error_settled"] == [False] * 4 and p2["settling_time_e_s"] == [None] * 4
    assert p2["steady_max_error_deg"][0] == pytest.approx(0.2, abs=1e-3)
    # [6, 8]: sin w(t-4) runs from sin 2w (max) down through -1 (at 4 + 3.3 s): p-p = A (1 + sin 2w)
    assert p2["residual_p2p_deg"][0] == pytest.approx(0.2 * (1 + math.sin(2 * w)), abs=1e-3)
    assert m["residual_p2p_deg"][0] == pytest.approx(p2["residual_p2p_deg"][0], abs=1e-12)
    assert m["final_max_error_deg"][0] == pytest.approx(p2["steady_max_error_deg"][0], abs=1e-12)
    # the run goes on 4 s past the hold (a 12 s run of an 8 s schedule): the whole-run figures
    # follow the data, the phase windows the schedule. Last 1 s [11, 12]: the ring peaks at 11.7 s
    t2 = np.arange(0.0, 12.0 + 5e-5, 1e-4)
    e2 = A * np.sin(w * (t2 - 4.0))
    z2 = np.zeros((t2.size, 4))
    long = RunData.from_arrays(t=t2, q=e2[:, None] + z2, q_ref=z2, torque_cmd=z2, segments=run.segments)
    ml = run_metrics(long)
    assert ml["final_window_s"] == [11.0, pytest.approx(12.0)] and ml["phases"]["phase2"]["window_s"][1] == 8.0
    assert ml["final_max_error_deg"][0] == pytest.approx(0.2, abs=1e-6)
    # [10, 12]: w(t-4) from 8.57 to 11.42 rad: max sin 8.57 (at 10 s), min -1 (at 11.7 s)
    assert ml["residual_p2p_deg"][0] == pytest.approx(0.2 * (1 + math.sin(6 * w)), abs=1e-6)
    txt = format_text(m)
    assert "never" in txt.split("Second phase")[1].split("Whole run")[0]
