"""Compiled tick kernels of the sum-of-exponentials (SOE) operator banks.

The banks of :mod:`dar_control.fractional` keep one (C x K+1) state array Y
per bank; a tick is ``Y = E*Y + B*input`` and the output the row sums. These
kernels do that in one pass, so a controller or plant tick compiled with
numba can call them without leaving compiled code.
"""
from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, fastmath=False)
def caputo_tick(Y, E, B, x, prev, out):
    """Fast L1 tick: d = x - prev; Y = E*Y + B*d; out = sum(Y, axis=1); prev = x."""
    C, K = Y.shape
    for c in range(C):
        d = x[c] - prev[c]
        acc = 0.0
        for j in range(K):
            y = Y[c, j] * E[c, j] + B[c, j] * d
            if abs(y) < 1e-280:     # a history decaying through the denormals: ~20x slower
                y = 0.0
            Y[c, j] = y
            acc += y
        out[c] = acc
        prev[c] = x[c]


@numba.njit(cache=True, fastmath=False)
def integral_tick(Y, E, WA, WB, yn, yp, out):
    """Product-trapezoid tick: Y = E*Y + WA*yp + WB*yn; out = sum(Y, axis=1)."""
    C, K = Y.shape
    for c in range(C):
        a = yp[c]
        b = yn[c]
        acc = 0.0
        for j in range(K):
            y = Y[c, j] * E[c, j] + WA[c, j] * a + WB[c, j] * b
            if abs(y) < 1e-280:
                y = 0.0
            Y[c, j] = y
            acc += y
        out[c] = acc


@numba.njit(cache=True, fastmath=False)
def integral_affine(Y, E, WA, WB, yp, hist, gain):
    """The next integral value as ``hist + gain * yn`` without touching Y.

    Used by implicit integrators that must solve for the new sample.
    """
    C, K = Y.shape
    for c in range(C):
        h = 0.0
        g = 0.0
        for j in range(K):
            h += Y[c, j] * E[c, j] + WA[c, j] * yp[c]
            g += WB[c, j]
        hist[c] = h
        gain[c] = g


# ------------------------------------------------------------ step-size factors
# The decay factors and weights of a bank for a step tau. A realtime loop has
# a new tau at every tick; in numpy these cost ~100 µs (the phi2 series), a
# fifth of the controller's and plant's CPU at 1 kHz (py-spy); here a few µs.
_PHI2_SERIES = np.array([(-1) ** k * (k + 1) / math.factorial(k + 2) for k in range(17, -1, -1)])


@numba.njit(cache=True)
def _phi1(x):
    """(1 - e^-x) / x for x > 0."""
    return -math.expm1(-x) / x


@numba.njit(cache=True)
def _phi2(x):
    """(1 - e^-x (1 + x)) / x^2 for x > 0 (series below 0.5: no cancellation)."""
    if x < 0.5:
        acc = 0.0
        for c in _PHI2_SERIES:
            acc = acc * x + c
        return acc
    return (-math.expm1(-x) - x * math.exp(-x)) / (x * x)


@numba.njit(cache=True)
def caputo_factors(s, w, beta, g2, tau, E, B):
    """L1 bank for step tau: E = e^{-s tau}, B = w phi1(s tau); last column the local term."""
    C, K = s.shape
    for c in range(C):
        acc = 0.0
        for j in range(K):
            st = s[c, j] * tau
            E[c, j] = math.exp(-st)
            b = w[c, j] * _phi1(st)
            B[c, j] = b
            acc += b
        E[c, K] = 0.0
        B[c, K] = tau ** (-beta[c]) / g2[c] - acc


@numba.njit(cache=True)
def integral_factors(s, w, f, fpos, g2, tau, E, WA, WB):
    """Product-trapezoid bank for step tau (FractionalIntegralBank._factors)."""
    C, K = s.shape
    for c in range(C):
        acc_a = 0.0
        acc_b = 0.0
        for j in range(K):
            st = s[c, j] * tau
            E[c, j] = math.exp(-st)
            p2 = _phi2(st)
            a = w[c, j] * (tau * p2)
            b = w[c, j] * (tau * (_phi1(st) - p2))
            WA[c, j] = a
            WB[c, j] = b
            acc_a += a
            acc_b += b
        E[c, K] = 0.0
        tf = tau ** f[c] / g2[c]
        WB[c, K] = (tf if fpos[c] else 1.0) - acc_b
        WA[c, K] = (f[c] * tf if fpos[c] else 0.0) - acc_a
