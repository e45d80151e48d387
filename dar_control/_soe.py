"""Compiled tick kernels of the sum-of-exponentials (SOE) operator banks.

The banks of :mod:`dar_control.fractional` keep one (C x K+1) state array Y
per bank; a tick is ``Y = E*Y + B*input`` and the output the row sums. These
kernels do that in one pass, so a controller or plant tick compiled with
numba can call them without leaving compiled code.
"""
from __future__ import annotations

import numba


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
