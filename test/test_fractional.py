"""Tests of dar_control.fractional against hand-derived closed forms.

Closed forms (Caputo, lower limit 0; RL integrals):
    D^r t^2 = 2 t^(2-r) / Gamma(3-r),  D^r t^3 = 6 t^(3-r) / Gamma(4-r)      (0 < r < 2)
    D^r sin t = t^(1-r) E_{2,2-r}(-t^2)                                      (0 < r < 1)
              = t^(1-r) [E_{2,2-r}(-t^2) - 1/Gamma(2-r)]                     (1 < r < 2; the
                bracket's second term is the Caputo correction x'(0) t^(1-r)/Gamma(2-r))
    D^r E_a(-t^a) = -t^(a-r) E_{a,a+1-r}(-t^a)                               (0 < r < 1)
    I^r t^2 = 2 t^(2+r) / Gamma(3+r),  I^r sin t = t^(1+r) E_{2,2+r}(-t^2),
    I^r E_a(-t^a) = t^r E_{a,r+1}(-t^a).
E_a(-t^a) ~ 1 - t^a/Gamma(a+1) has an unbounded derivative at 0, so its
Caputo derivative of order in (1, 2) (= D^(r-1) of x', x' ~ t^(a-1)) is not
computable from samples; those orders are tested on t^2, t^3 and sin t.

Run as a script (``python test/test_fractional.py``) to print the figures
quoted in docs/numerics.md.
"""
from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.signal import fftconvolve
from scipy.special import erfcx, gamma

from dar_control.errors import DimensionError, DomainError
from dar_control.fractional import (CaputoBank, FractionalIntegralBank, FullMemoryGL, caputo_derivative,
                                    fractional_integral, mittag_leffler, sum_of_exponentials)

# every order the controller and the plant use
DERIV_LOW = [0.8, 0.9, 0.95, 0.2, 0.1, 0.05, 0.65, 0.35]
DERIV_HIGH = [1.2, 1.1, 1.05]                  # 2 - alpha
INTEGRAL = [0.2, 0.1, 0.05, 0.35, 1.2, 1.1, 1.05, 1.0]
DT = 1e-3
T_END = 10.0
TOL_SCALED = 5e-4
ML_A = (0.5, 0.95)                             # a of the test signal E_a(-t^a)


def grid(dt: float = DT, t_end: float = T_END) -> np.ndarray:
    return np.arange(int(round(t_end / dt)) + 1) * dt


def scaled_error(num: np.ndarray, exact: np.ndarray, sel) -> float:
    return float(np.max(np.abs(num[sel] - exact[sel])) / np.max(np.abs(exact[sel])))


# --------------------------------------------------------------------------- closed forms

def exact_derivative(name: str, r: float, t: np.ndarray, a: float = 0.5) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        if name == "t2":
            return 2 * t ** (2 - r) / gamma(3 - r)
        if name == "t3":
            return 6 * t ** (3 - r) / gamma(4 - r)
        if name == "sin":
            corr = 1 / gamma(2 - r) if r > 1 else 0.0
            return t ** (1 - r) * (mittag_leffler(-t ** 2, 2.0, 2 - r) - corr)
        if name == "ml":
            return -t ** (a - r) * mittag_leffler(-t ** a, a, a + 1 - r)
    raise ValueError(name)


def exact_integral(name: str, r: float, t: np.ndarray, a: float = 0.5) -> np.ndarray:
    if name == "t2":
        return 2 * t ** (2 + r) / gamma(3 + r)
    if name == "sin":
        return t ** (1 + r) * mittag_leffler(-t ** 2, 2.0, 2 + r)
    if name == "ml":
        return t ** r * mittag_leffler(-t ** a, a, r + 1)
    raise ValueError(name)


def signal(name: str, t: np.ndarray, a: float = 0.5) -> np.ndarray:
    return {"t2": lambda: t ** 2, "t3": lambda: t ** 3, "sin": lambda: np.sin(t),
            "ml": lambda: mittag_leffler(-t ** a, a)}[name]()


def _cases_low():
    for r in DERIV_LOW:
        yield "t2", r, None
        yield "sin", r, None
        for a in ML_A:
            yield "ml", r, a


def _cases_high():
    for r in DERIV_HIGH:
        for name in ("t2", "t3", "sin"):
            yield name, r, None


def _cases_int():
    for r in INTEGRAL:
        yield "t2", r, None
        yield "sin", r, None
        for a in ML_A:
            yield "ml", r, a


def derivative_error(name: str, r: float, a: float | None, dt: float = DT) -> float:
    t = grid(dt)
    num = caputo_derivative(signal(name, t, a or 0.5), r, dt)
    # the alpha = 2 Mittag-Leffler (sin) is evaluated point by point: every 5th sample
    sel = np.flatnonzero(t >= 1.0)[:: 5 if name == "sin" else 1]
    return scaled_error(num[sel], exact_derivative(name, r, t[sel], a or 0.5), slice(None))


def integral_error(name: str, r: float, a: float | None, dt: float = DT) -> float:
    t = grid(dt)
    num = fractional_integral(signal(name, t, a or 0.5), r, dt)
    sel = np.flatnonzero(t >= 1.0)[:: 5 if name == "sin" else 1]
    return scaled_error(num[sel], exact_integral(name, r, t[sel], a or 0.5), slice(None))


@pytest.mark.parametrize("name,r,a", list(_cases_low()) + list(_cases_high()))
def test_derivative_matches_closed_form(name, r, a):
    assert derivative_error(name, r, a) <= TOL_SCALED


@pytest.mark.parametrize("name,r,a", list(_cases_int()))
def test_integral_matches_closed_form(name, r, a):
    assert integral_error(name, r, a) <= TOL_SCALED


# --------------------------------------------------------------------------- convergence

def observed_order(fn, dts) -> tuple[list[float], list[float]]:
    errs = [fn(dt) for dt in dts]
    return errs, [math.log2(e0 / e1) for e0, e1 in zip(errs[:-1], errs[1:])]


def _l1_t2(r):
    def err(dt):
        t = grid(dt, 2.0)
        return scaled_error(caputo_derivative(t ** 2, r, dt), exact_derivative("t2", r, t), t >= 1.0)
    return err


def _high_t3(r):
    def err(dt):
        t = grid(dt, 2.0)
        return scaled_error(caputo_derivative(t ** 3, r, dt), exact_derivative("t3", r, t), t >= 1.0)
    return err


def _pt_sin(r):
    def err(dt):
        t = grid(dt, 2.0)
        sel = np.flatnonzero(t >= 1.0)[::25]
        num = fractional_integral(np.sin(t), r, dt)[sel]
        return scaled_error(num, exact_integral("sin", r, t[sel]), slice(None))
    return err


CONVERGENCE = [            # (label, error(dt), theoretical order)
    ("L1 D^0.5 t^2", _l1_t2(0.5), 1.5),
    ("L1 D^0.95 t^2", _l1_t2(0.95), 1.05),
    ("L1 D^0.2 t^2", _l1_t2(0.2), 1.8),
    ("L1 D^1.5 t^3 (gradient)", _high_t3(1.5), 1.5),
    ("product trapezoid I^0.5 sin", _pt_sin(0.5), 2.0),
]
CONV_DTS = [4e-3, 2e-3, 1e-3, 5e-4]


@pytest.mark.parametrize("label,fn,theory", CONVERGENCE, ids=[c[0] for c in CONVERGENCE])
def test_convergence_order(label, fn, theory):
    _, orders = observed_order(fn, CONV_DTS)
    assert min(orders) >= theory - 0.15, orders


# --------------------------------------------------------------------------- streaming

def _smooth(n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) * dt
    x = np.c_[np.sin(t) + t, np.cos(3 * t) * t, t ** 2, np.exp(-t)]
    return x, np.gradient(x, dt, axis=0, edge_order=2)


def test_caputo_stream_equals_batch():
    orders = [0.95, 0.05, 1.05, 1.2]
    x, xd = _smooth(5001, DT)
    out = CaputoBank(orders, DT).run(x, xd)
    for c, r in enumerate(orders):
        batch = caputo_derivative(x[:, c], r, DT)
        assert np.max(np.abs(out[:, c] - batch)) <= 1e-12 * np.max(np.abs(batch))


@pytest.mark.parametrize("orders", [[0.05, 1.05, 1.0, 2.35], [1.2, 1.05, 1.1, 1.5], [0.35] * 4],
                         ids=["mixed-integer-parts", "one-integer-part", "no-integer-part"])
def test_integral_stream_equals_batch(orders):
    x, _ = _smooth(5001, DT)
    out = FractionalIntegralBank(orders, DT).run(x)
    for c, r in enumerate(orders):
        batch = fractional_integral(x[:, c], r, DT)
        assert np.max(np.abs(out[:, c] - batch)) <= 1e-12 * np.max(np.abs(batch))


def test_batch_2d_equals_per_column():
    x, _ = _smooth(2001, DT)
    both = caputo_derivative(x, 0.65, DT)
    assert both.shape == x.shape
    for c in range(x.shape[1]):
        np.testing.assert_allclose(both[:, c], caputo_derivative(x[:, c], 0.65, DT), rtol=0, atol=1e-13)
    both = fractional_integral(x, 1.2, DT)
    for c in range(x.shape[1]):
        np.testing.assert_allclose(both[:, c], fractional_integral(x[:, c], 1.2, DT), rtol=0, atol=1e-13)


@pytest.mark.parametrize("bank", ["caputo", "integral"])
def test_chunked_equals_one_pass(bank):
    x, xd = _smooth(3001, DT)
    make = ((lambda: CaputoBank([0.9, 0.1, 1.1, 0.5], DT)) if bank == "caputo"
            else (lambda: FractionalIntegralBank([0.9, 0.1, 1.1, 2.0], DT)))
    run = ((lambda b, sl: b.run(x[sl], xd[sl])) if bank == "caputo" else (lambda b, sl: b.run(x[sl])))
    one = run(make(), slice(None))
    b = make()
    cuts = [0, 1, 2, 700, 701, 1999, 3001]
    chunked = np.concatenate([run(b, slice(i, j)) for i, j in zip(cuts[:-1], cuts[1:])])
    np.testing.assert_array_equal(chunked, one)
    b.reset()                                  # reset() returns to the initial state
    np.testing.assert_array_equal(run(b, slice(None)), one)


def test_step_out_and_fresh_arrays():
    b = CaputoBank([0.5, 0.7], DT)
    r0 = b.step([1.0, 2.0])
    np.testing.assert_array_equal(r0, 0.0)
    r1 = b.step([1.1, 2.0])
    r1_copy = r1.copy()
    r1 += 100.0                                # the caller owns the returned array
    buf = np.empty(2)
    b2 = CaputoBank([0.5, 0.7], DT)
    b2.step([1.0, 2.0])
    assert b2.step([1.1, 2.0], out=buf) is buf
    np.testing.assert_array_equal(buf, r1_copy)
    np.testing.assert_array_equal(b.step([1.2, 2.0]), b2.step([1.2, 2.0]))


def l1_direct(x: np.ndarray, r: float, dt: float) -> np.ndarray:
    """Full-memory L1 on a uniform grid (the full convolution sum, by FFT)."""
    d = np.diff(x)
    j = np.arange(d.size, dtype=float)
    out = np.zeros_like(x)
    out[1:] = fftconvolve(d, (j + 1) ** (1 - r) - j ** (1 - r))[:d.size] * dt ** (-r) / gamma(2 - r)
    return out


def l1_direct_nonuniform(t: np.ndarray, x: np.ndarray, r: float) -> np.ndarray:
    out = np.zeros_like(x)
    slope = np.diff(x) / np.diff(t)
    for n in range(1, t.size):
        k = np.arange(1, n + 1)
        out[n] = np.sum(slope[k - 1] * ((t[n] - t[k - 1]) ** (1 - r) - (t[n] - t[k]) ** (1 - r)))
    return out / gamma(2 - r)


def product_trapezoid_direct(y: np.ndarray, f: float, dt: float) -> np.ndarray:
    """Full-memory product-trapezoid I^f on a uniform grid (Diethelm's weights)."""
    n = np.arange(y.size, dtype=float)
    m = np.arange(1, y.size, dtype=float)
    c = (m + 1) ** (f + 1) - 2 * m ** (f + 1) + (m - 1) ** (f + 1)      # weight of y_{n-m}, 1 <= m < n
    out = np.zeros_like(y)
    conv = fftconvolve(y[1:], np.concatenate([[1.0], c]))[: y.size - 1]   # y_n (weight 1) + sum c_m y_{n-m}
    # the y_0 term: its convolution weight c_n is replaced by (n-1)^(f+1) - (n-f-1) n^f
    nn = n[1:]
    w0 = (nn - 1) ** (f + 1) - (nn - f - 1) * nn ** f
    out[1:] = conv + w0 * y[0]
    return out * dt ** f / gamma(f + 2)


@pytest.mark.parametrize("r", [0.95, 0.05, 0.65, 1.05])
def test_soe_agrees_with_full_memory_l1(r):
    n = 20001
    x, xd = _smooth(n, DT)
    sig = x[:, 0] if r < 1 else xd[:, 0]
    bank = CaputoBank([r], DT)
    out = bank.run(x[:, :1], xd[:, :1])[:, 0]
    ref = l1_direct(sig, r - (r > 1), DT)
    assert np.max(np.abs(out - ref)) <= 1e-9 * np.max(np.abs(ref))


@pytest.mark.parametrize("r", [0.05, 0.35, 1.2])
def test_soe_agrees_with_full_memory_product_trapezoid(r):
    n = 20001
    t = np.arange(n) * DT
    x = np.cos(t) + 0.5                       # x(0) != 0: exercises the initial interval
    out = FractionalIntegralBank([r], DT).run(x[:, None])[:, 0]
    y = x if r < 1 else np.concatenate([[0.0], np.cumsum(0.5 * DT * (x[1:] + x[:-1]))])
    ref = product_trapezoid_direct(y, r % 1.0, DT)
    assert np.max(np.abs(out - ref)) <= 1e-9 * np.max(np.abs(ref))


def test_full_memory_gl_is_caputo_and_first_order():
    t = grid(DT, 2.0)
    gl = FullMemoryGL([0.5, 0.5, 0.95], DT)
    out = np.array([gl.step([1.0, tk ** 2 + 3.0, tk ** 2]) for tk in t])
    np.testing.assert_allclose(out[:, 0], 0.0, atol=1e-12)           # D^r const = 0 (Caputo)
    sel = t >= 1.0
    for c, r in ((1, 0.5), (2, 0.95)):
        exact = exact_derivative("t2", r, t)
        e1 = scaled_error(out[:, c], exact, sel)
        assert e1 <= 5e-3
        soe = caputo_derivative(t ** 2, r, DT)
        assert scaled_error(soe, exact, sel) < e1                    # L1 beats first-order GL
    gl2 = FullMemoryGL([0.5], DT / 2)
    t2 = grid(DT / 2, 2.0)
    out2 = np.array([gl2.step([tk ** 2])[0] for tk in t2])
    e2 = scaled_error(out2, exact_derivative("t2", 0.5, t2), t2 >= 1.0)
    e1 = scaled_error(out[:, 1], exact_derivative("t2", 0.5, t), sel)
    assert 1.8 <= e1 / e2 <= 2.2                                      # O(dt)


def test_full_memory_gl_high_order_uses_xdot():
    t = grid(DT, 2.0)
    gl = FullMemoryGL([1.5], DT, capacity=8)                         # grows past its capacity
    out = np.array([gl.step([tk ** 3], [3 * tk ** 2])[0] for tk in t])
    assert scaled_error(out, exact_derivative("t3", 1.5, t), t >= 1.0) <= 5e-3
    assert gl.memory_bytes >= 8 * t.size


def test_varying_step_matches_closed_form_and_direct_l1():
    steps = np.where(np.arange(2 * 10000 // 3 * 2) % 2 == 0, 1e-3, 5e-4)   # alternating 1 ms / 0.5 ms
    t = np.concatenate([[0.0], np.cumsum(steps)])
    sel = t >= 1.0
    for r in (0.95, 0.05, 0.65):
        b = CaputoBank([r], DT)
        out = np.array([b.step([t[0] ** 2])[0]] + [b.step([tk ** 2], dt=h)[0] for tk, h in zip(t[1:], steps)])
        assert scaled_error(out, exact_derivative("t2", r, t), sel) <= TOL_SCALED
        k = 3001
        ref = l1_direct_nonuniform(t[:k], t[:k] ** 2, r)
        assert np.max(np.abs(out[:k] - ref)) <= 1e-9 * np.max(np.abs(ref))
    b = CaputoBank([1.1], DT)
    out = np.array([b.step([0.0], [1.0])[0]] + [b.step([np.sin(tk)], [np.cos(tk)], dt=h)[0]
                                                 for tk, h in zip(t[1:], steps)])
    s = np.flatnonzero(sel)[::5]
    assert scaled_error(out[s], exact_derivative("sin", 1.1, t[s]), slice(None)) <= TOL_SCALED
    ib = FractionalIntegralBank([0.35, 1.05], DT)
    out = np.array([ib.step([0.0, 0.0])] + [ib.step([tk ** 2] * 2, dt=h) for tk, h in zip(t[1:], steps)])
    for c, r in enumerate((0.35, 1.05)):
        assert scaled_error(out[:, c], exact_integral("t2", r, t), sel) <= TOL_SCALED


def test_state_flush_keeps_results():
    # a ramp then an exactly constant signal: the history decays for > 4096 ticks
    n = 9000
    x = np.minimum(np.arange(n) * DT, 1.0)
    out = CaputoBank([0.5, 0.95], DT).run(np.c_[x, x])
    for c, r in enumerate((0.5, 0.95)):
        ref = l1_direct(x, r, DT)
        assert np.max(np.abs(out[:, c] - ref)) <= 1e-9 * np.max(np.abs(ref))


def test_linearity_and_mixed_bank_channels_independent():
    x, xd = _smooth(1001, DT)
    mixed = CaputoBank([0.3, 1.7, 0.3, 0.99], DT).run(x, xd)
    alone = CaputoBank([0.3], DT).run(x[:, :1])
    np.testing.assert_allclose(mixed[:, 0], alone[:, 0], rtol=0, atol=1e-14)
    lin = CaputoBank([0.3, 0.3], DT).run(np.c_[x[:, 0], 2 * x[:, 0] - 3 * x[:, 2]])
    np.testing.assert_allclose(lin[:, 1], 2 * lin[:, 0] - 3 * mixed[:, 2], rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- SOE kernel

@pytest.mark.parametrize("beta", [0.05, 0.35, 0.65, 0.95])
def test_soe_kernel_relative_error(beta):
    k = sum_of_exponentials(beta, 5e-4, 1e5, 1e-9)
    t = np.geomspace(5e-4, 1e5, 5003)                              # not the build grid
    rel = np.abs(np.exp(-np.outer(t, k.exponents)) @ k.weights * t ** beta - 1.0)
    assert rel.max() <= 1e-9
    assert np.all(k.weights > 0) and np.all(k.exponents > 0)
    assert 50 <= k.size <= 100
    assert sum_of_exponentials(beta, 5e-4, 1e5, 1e-9) is k                # cached
    with pytest.raises(ValueError):
        k.exponents[0] = 1.0                                          # shared, read-only


def test_nodes_per_channel():
    b = CaputoBank([0.95, 0.05, 1.05], DT)
    k = b.nodes_per_channel
    assert k.tolist() == [sum_of_exponentials(r, DT / 2).size for r in (0.95, 0.05, 0.05)]
    assert b.state_shape == (3, k.max() + 1)
    assert FractionalIntegralBank([1.0, 0.5], DT).nodes_per_channel[0] == 0


# --------------------------------------------------------------------------- Mittag-Leffler

def test_design_independent_values():
    assert mittag_leffler(-1.0, 0.5) == pytest.approx(math.e * math.erfc(1.0), rel=1e-14)
    assert mittag_leffler(-1.0, 0.5) == pytest.approx(0.42758357615580705, rel=1e-14)
    assert mittag_leffler(-1.0, 0.65) == pytest.approx(0.4063751283021176, rel=1e-13)
    assert mittag_leffler(-1.0, 0.95) == pytest.approx(0.37157362003067873, rel=1e-13)
    dt = 1e-5                                  # L1 error ~ dt^1.35: 1.4e-6 at 1e-4, 6e-8 at 1e-5
    t = grid(dt, 1.0)
    assert caputo_derivative(t ** 2, 0.65, dt)[-1] == pytest.approx(1.6624351503221633, rel=2e-7)
    assert 2 / gamma(2.35) == pytest.approx(1.6624351503221633, rel=1e-15)


def test_ml_half_is_erfcx():
    z = np.concatenate([-np.geomspace(1e-8, 1e3, 400), np.geomspace(1e-8, 20, 60)])
    np.testing.assert_allclose(mittag_leffler(z, 0.5), erfcx(-z), rtol=1e-13, atol=0)


def test_ml_elementary_cases():
    z = np.linspace(-50, 20, 141)
    z = z[z != 0]
    np.testing.assert_allclose(mittag_leffler(z, 1.0), np.exp(z), rtol=1e-15)
    np.testing.assert_allclose(mittag_leffler(z, 1.0, 2.0), np.expm1(z) / z, rtol=1e-13)
    x = np.linspace(0.01, 20, 80)
    np.testing.assert_allclose(mittag_leffler(-x ** 2, 2.0), np.cos(x), rtol=0, atol=1e-13)
    np.testing.assert_allclose(mittag_leffler(-x ** 2, 2.0, 2.0), np.sin(x) / x, rtol=0, atol=1e-13)
    np.testing.assert_allclose(mittag_leffler(x[:30] ** 2, 2.0), np.cosh(x[:30]), rtol=1e-13)
    assert mittag_leffler(0.0, 0.7, 1.3) == pytest.approx(1 / gamma(1.3), rel=1e-15)
    assert mittag_leffler(np.zeros((2, 3)), 0.7).shape == (2, 3)
    assert mittag_leffler(1e3, 0.5) == math.inf


def _ml_integral_rep(a: float, x: float) -> float:
    """E_a(-x), 0 < a < 1, by its real integral representation (complete monotonicity)."""
    f = lambda r: math.exp(-r ** (1 / a)) / (r * r + 2 * r * x * math.cos(math.pi * a) + x * x)
    v, _ = quad(f, 0, np.inf, epsabs=0, epsrel=1e-13, limit=400)
    return x * math.sin(math.pi * a) / (a * math.pi) * v


@pytest.mark.parametrize("a", [0.05, 0.2, 0.35, 0.65, 0.8, 0.9, 0.95])
def test_ml_against_integral_representation(a):
    xs = [1e-3, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 1000.0]
    got = mittag_leffler(-np.array(xs), a)
    ref = np.array([_ml_integral_rep(a, x) for x in xs])
    np.testing.assert_allclose(got, ref, rtol=1e-12)


@pytest.mark.parametrize("a", [0.3, 0.9, 1.5, 2.0])
@pytest.mark.parametrize("b", [0.5, 1.7, 2.5])
def test_ml_recurrence(a, b):
    # E_{a,b}(z) = 1/Gamma(b) + z E_{a,a+b}(z)
    z = np.array([-20.0, -3.0, -0.5, 0.5, 2.0])
    np.testing.assert_allclose(mittag_leffler(z, a, b), 1 / gamma(b) + z * mittag_leffler(z, a, a + b),
                               rtol=1e-12)


def test_ml_small_z_series():
    z = np.linspace(-0.9, 0.9, 37)
    for a, b in ((0.05, 1.0), (0.65, 1.3), (0.95, 2.05), (1.7, 0.6)):
        k = np.arange(400)
        series = np.array([np.sum(zz ** k / gamma(a * k + b)) for zz in z])
        np.testing.assert_allclose(mittag_leffler(z, a, b), series, rtol=1e-13)


def test_ml_alpha2_against_quadrature():
    # RL D^r sin t = t^(1-r) E_{2,2-r}(-t^2) = Gamma(1-r)^-1 int_0^t cos(s) (t-s)^-r ds for 0 < r < 1
    for r in (0.05, 0.5, 0.95):
        for t in (0.5, 3.0, 9.0):
            v, _ = quad(np.cos, 0, t, weight="alg", wvar=(0, -r), epsabs=1e-14, epsrel=1e-12, limit=200)
            assert t ** (1 - r) * mittag_leffler(-t * t, 2.0, 2 - r) == pytest.approx(v / gamma(1 - r), rel=1e-11,
                                                                                   abs=1e-13)


# --------------------------------------------------------------------------- bad input

BAD = [
    (lambda: CaputoBank([0.5, 2.0], DT), DomainError, ["orders", "2.0", "(0, 1) or (1, 2)"]),
    (lambda: CaputoBank([1.0], DT), DomainError, ["orders", "(0, 1) or (1, 2)"]),
    (lambda: CaputoBank([0.0], DT), DomainError, ["orders"]),
    (lambda: CaputoBank([np.nan], DT), DomainError, ["orders", "finite"]),
    (lambda: CaputoBank([[0.5]], DT), DimensionError, ["orders"]),
    (lambda: CaputoBank([], DT), DimensionError, ["orders"]),
    (lambda: CaputoBank([0.5], 0.0), DomainError, ["dt", "(0, inf"]),
    (lambda: CaputoBank([0.5], -1e-3), DomainError, ["dt"]),
    (lambda: CaputoBank([0.5], np.inf), DomainError, ["dt"]),
    (lambda: CaputoBank([0.5], DT, horizon=1e-3), DomainError, ["horizon"]),
    (lambda: CaputoBank([0.5], DT, tol=0.0), DomainError, ["tol"]),
    (lambda: CaputoBank([0.5], DT, dt_min=2 * DT), DomainError, ["dt_min"]),
    (lambda: FractionalIntegralBank([0.5, -0.1], DT), DomainError, ["orders", "-0.1", "(0, inf)"]),
    (lambda: FractionalIntegralBank([0.5], np.nan), DomainError, ["dt"]),
    (lambda: FullMemoryGL([2.5], DT), DomainError, ["orders"]),
    (lambda: FullMemoryGL([0.5], 0.0), DomainError, ["dt"]),
    (lambda: caputo_derivative(np.ones(5), 2.0, DT), DomainError, ["order", "(0, 1) or (1, 2)"]),
    (lambda: caputo_derivative(np.ones(5), 0.5, 0.0), DomainError, ["dt"]),
    (lambda: caputo_derivative(np.ones((2, 2, 2)), 0.5, DT), DimensionError, ["x"]),
    (lambda: caputo_derivative(np.ones(0), 0.5, DT), DimensionError, ["x"]),
    (lambda: caputo_derivative([1.0, np.nan], 0.5, DT), DomainError, ["x", "NaN"]),
    (lambda: caputo_derivative(np.ones(5), [0.5, 0.6], DT), DimensionError, ["order"]),
    (lambda: fractional_integral(np.ones(5), 0.0, DT), DomainError, ["order", "(0, inf)"]),
    (lambda: fractional_integral(np.ones(5), 0.5, -DT), DomainError, ["dt"]),
    (lambda: fractional_integral([np.inf], 0.5, DT), DomainError, ["x"]),
    (lambda: mittag_leffler(1.0, 0.0), DomainError, ["alpha"]),
    (lambda: mittag_leffler(1.0, 2.5), DomainError, ["alpha"]),
    (lambda: mittag_leffler(1.0, 0.5, 0.0), DomainError, ["beta"]),
    (lambda: mittag_leffler([np.nan], 0.5), DomainError, ["z"]),
    (lambda: mittag_leffler([1j], 0.5), DomainError, ["z"]),
    (lambda: sum_of_exponentials(1.0, 1e-3), DomainError, ["beta"]),
    (lambda: sum_of_exponentials(0.5, 0.0), DomainError, ["delta"]),
]


@pytest.mark.parametrize("call,err,words", BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_bad_input_raises_with_the_argument_name(call, err, words):
    with pytest.raises(err) as info:
        call()
    for w in words:
        assert w in str(info.value)


def _started(bank_cls, orders, *args):
    b = bank_cls(orders, DT)
    b.step(*args)
    return b


STEP_BAD = [
    (lambda b: b.step([1.0, 2.0, 3.0], [0.0] * 3), DimensionError, ["x", "expected 2"]),
    (lambda b: b.step(1.0, [0.0] * 2), DimensionError, ["x"]),
    (lambda b: b.step([np.nan, 1.0], [0.0] * 2), DomainError, ["x", "NaN"]),
    (lambda b: b.step([1.0, 1.0]), DomainError, ["xdot", "(1, 2)"]),
    (lambda b: b.step([1.0, 1.0], [np.inf, 0.0]), DomainError, ["xdot"]),
    (lambda b: b.step([1.0, 1.0], [0.0]), DimensionError, ["xdot"]),
    (lambda b: b.step([1.0, 1.0], [0.0] * 2, dt=0.0), DomainError, ["dt", "(0, inf"]),
    (lambda b: b.step([1.0, 1.0], [0.0] * 2, dt=-1e-3), DomainError, ["dt"]),
    (lambda b: b.step([1.0, 1.0], [0.0] * 2, dt=np.nan), DomainError, ["dt"]),
    (lambda b: b.step([1.0, 1.0], [0.0] * 2, out=np.empty(3)), DimensionError, ["out"]),
]


@pytest.mark.filterwarnings("ignore:invalid value encountered in dot:RuntimeWarning")
@pytest.mark.parametrize("call,err,words", STEP_BAD, ids=[f"step{i}" for i in range(len(STEP_BAD))])
def test_bad_step_raises_and_keeps_state(call, err, words):
    b = _started(CaputoBank, [0.5, 1.5], [0.0, 0.0], [0.0, 0.0])
    ref = _started(CaputoBank, [0.5, 1.5], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(err) as info:
        call(b)
    for w in words:
        assert w in str(info.value)
    np.testing.assert_array_equal(b.step([0.1, 0.2], [1.0, 2.0]), ref.step([0.1, 0.2], [1.0, 2.0]))


@pytest.mark.filterwarnings("ignore:invalid value encountered in dot:RuntimeWarning")
def test_bad_integral_step():
    b = _started(FractionalIntegralBank, [0.5], [0.0])
    with pytest.raises(DimensionError, match="x"):
        b.step([1.0, 2.0])
    with pytest.raises(DomainError, match="dt"):
        b.step([1.0], dt=0.0)
    with pytest.raises(DomainError, match="x"):
        b.step([np.nan])


def test_core_does_not_import_rclpy():
    code = ("import sys; sys.modules['rclpy'] = None; import dar_control.fractional as f; "
            "assert 'rclpy' not in [m for m in sys.modules if sys.modules[m] is not None]")
    subprocess.run([sys.executable, "-c", code], check=True)


# --------------------------------------------------------------------------- figures for docs/numerics.md

def _report() -> None:  # pragma: no cover - run by hand
    print("max scaled error over t in [1, 10] s at dt = 1e-3")
    for name, r, a in list(_cases_low()) + list(_cases_high()):
        print(f"  D^{r:<5} {name}{'' if a is None else f'(a={a})':8s} {derivative_error(name, r, a):.2e}")
    for name, r, a in _cases_int():
        print(f"  I^{r:<5} {name}{'' if a is None else f'(a={a})':8s} {integral_error(name, r, a):.2e}")
    print("convergence (dt = " + ", ".join(f"{d:g}" for d in CONV_DTS) + ")")
    for label, fn, theory in CONVERGENCE:
        errs, orders = observed_order(fn, CONV_DTS)
        print(f"  {label:30s} errors {' '.join(f'{e:.2e}' for e in errs)}  orders "
              f"{' '.join(f'{o:.2f}' for o in orders)}  (theory {theory})")
    print("SOE size K at dt_min = 5e-4 s, horizon 1e5 s, tol 1e-9")
    for beta in (0.05, 0.1, 0.2, 0.35, 0.65, 0.8, 0.9, 0.95):
        k = sum_of_exponentials(beta, 5e-4)
        print(f"  beta {beta:<5} K = {k.size:3d}  max rel error {k.max_rel_error:.1e}")
    xs = np.random.default_rng(0).standard_normal((4096, 12))

    def cost(bank, width, n=100_000, reps=5):
        """Best-of-reps CPU time per step (thread_time: excludes preemption by other processes)."""
        bank.step(xs[0, :width])
        best = math.inf
        for _ in range(reps):
            t0 = time.thread_time()
            for k in range(n):
                bank.step(xs[k & 4095, :width])
            best = min(best, (time.thread_time() - t0) / n)
        return best * 1e6

    print(f"CaputoBank(4 x 0.95 + 8 x 0.05).step: {cost(CaputoBank([0.95] * 4 + [0.05] * 8, 1e-3), 12):.1f} us")
    print(f"CaputoBank(4 x 0.95).step:            {cost(CaputoBank([0.95] * 4, 1e-3), 4):.1f} us")
    print(f"FractionalIntegralBank(4 x 1.05).step: {cost(FractionalIntegralBank([1.05] * 4, 1e-3), 4):.1f} us")
    print(f"FractionalIntegralBank(4 x 0.35).step: {cost(FractionalIntegralBank([0.35] * 4, 1e-3), 4):.1f} us")


if __name__ == "__main__":  # pragma: no cover
    _report()
