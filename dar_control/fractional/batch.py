"""Batch fractional operators over uniform samples ``x[k] = x(k dt)`` from
``t = 0``, for analysis and tests: :func:`caputo_derivative` and
:func:`fractional_integral`. They run the recurrences of the streaming banks
with :func:`scipy.signal.lfilter`, so they agree with the banks to rounding.

References
----------
.. [1] L. A. Tuan, Q. P. Ha, "Adaptive fractional-order integral fast terminal
   sliding mode and fault-tolerant control of dual-arm robots", Robotica 42
   (2024) 1476-1499, doi:10.1017/S0263574724000328; Sec. 2, eq. 1-3.
.. [2] S. Jiang, J. Zhang, Q. Zhang, Z. Zhang, "Fast evaluation of the Caputo
   fractional derivative and its applications to fractional diffusion
   equations", Commun. Comput. Phys. 21 (2017) 650-678, arXiv:1511.03453.
.. [4] R. Garrappa, "Numerical solution of fractional differential equations:
   a survey and a software tutorial", Mathematics 6 (2018) 16.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy.signal import lfilter
from scipy.special import gamma as _gamma

from .. import validate as _v
from ..errors import DimensionError
from ._checks import (DEFAULT_HORIZON, DEFAULT_TOL, FloatArray, _derivative_orders, _integral_orders,
                      _soe_settings)
from .soe import _phi1, _phi2, sum_of_exponentials

def _batch_input(x: ArrayLike, dt: float) -> tuple[FloatArray, float, tuple[int, ...]]:
    arr = _v.finite_array("x", x)
    if arr.ndim not in (1, 2) or arr.shape[0] == 0:
        raise DimensionError(f"x has the wrong shape; expected N or NxC with N >= 1, got "
                             f"{'x'.join(map(str, arr.shape)) or 'scalar'}")
    return arr.reshape(arr.shape[0], -1), _v.positive("dt", dt), arr.shape


def caputo_derivative(x: ArrayLike, order: float, dt: float, *, horizon: float = DEFAULT_HORIZON,
                      tol: float = DEFAULT_TOL) -> FloatArray:
    r"""Caputo derivative ``D^r x`` of uniform samples ``x[k] = x(k dt)``, lower limit 0.

    Parameters
    ----------
    x : array_like, shape (N,) or (N, C)
        Samples from t = 0; channels along axis 1.
    order : float
        ``r`` in (0, 1) or (1, 2).
    dt : float
        Sample spacing [s], > 0.
    horizon, tol : float, optional
        SOE settings, as for :class:`CaputoBank` (the horizon is raised to
        ``N dt`` if shorter).

    Returns
    -------
    ndarray, same shape as x
        ``D^r x`` at every sample; ``out[0] = 0``.

    Notes
    -----
    Caputo derivative of Sec. 2 / eq. 1 of [1]_, by the fast L1 scheme [2]_
    (the recurrences of :class:`CaputoBank`, run with
    :func:`scipy.signal.lfilter`; equal to ``CaputoBank(...).step`` to
    rounding). For ``1 < r < 2`` the order ``r - 1`` operator is applied to
    ``numpy.gradient(x, dt, edge_order=2)`` (second-order accurate).
    """
    v, dt, shape = _batch_input(x, dt)
    r = float(_derivative_orders("order", order)[0]) if np.ndim(order) == 0 else None
    if r is None:
        raise DimensionError("order must be a scalar")
    n = v.shape[0]
    if r > 1.0:
        v = np.gradient(v, dt, axis=0, edge_order=2) if n >= 3 else (
            np.gradient(v, dt, axis=0) if n == 2 else np.zeros_like(v))
        beta = r - 1.0
    else:
        beta = r
    dt, horizon, tol, dmin = _soe_settings(dt, max(horizon, n * dt), tol, None)
    out = np.zeros_like(v)
    if n < 2:
        return out.reshape(shape)
    ker = sum_of_exponentials(beta, dmin, horizon, tol)
    st = ker.exponents * dt
    E = np.exp(-st)
    WB = ker.weights / _gamma(1.0 - beta) * _phi1(st)
    d = np.diff(v, axis=0)
    hist = np.zeros_like(d)
    for j in range(ker.size):
        Y = lfilter([WB[j]], [1.0, -E[j]], d, axis=0)
        hist[1:] += E[j] * Y[:-1]
    out[1:] = hist + dt ** (-beta) / _gamma(2.0 - beta) * d
    return out.reshape(shape)


def fractional_integral(x: ArrayLike, order: float, dt: float, *, horizon: float = DEFAULT_HORIZON,
                        tol: float = DEFAULT_TOL) -> FloatArray:
    r"""Riemann-Liouville integral ``I^r x`` of uniform samples, lower limit 0.

    Parameters
    ----------
    x : array_like, shape (N,) or (N, C)
        Samples ``x(k dt)`` from t = 0; channels along axis 1.
    order : float
        ``r > 0``.
    dt : float
        Sample spacing [s], > 0.
    horizon, tol : float, optional
        SOE settings, as for :class:`FractionalIntegralBank`.

    Returns
    -------
    ndarray, same shape as x
        ``I^r x`` at every sample; ``out[0] = 0``.

    Notes
    -----
    ``I^r x(t) = Gamma(r)^-1 int_0^t (t-s)^{r-1} x(s) ds``: integer part by
    cumulative trapezoid integrals, fractional part by the product-trapezoid
    rule with an SOE history [2]_, [4]_ (the recurrences of
    :class:`FractionalIntegralBank`; equal to its ``step`` to rounding).
    """
    v, dt, shape = _batch_input(x, dt)
    if np.ndim(order) != 0:
        raise DimensionError("order must be a scalar")
    r = float(_integral_orders("order", order)[0])
    n = v.shape[0]
    m = int(math.floor(r))
    f = r - m
    h2 = 0.5 * dt
    y = v
    for _ in range(m):
        nxt = np.zeros_like(y)
        nxt[1:] = np.cumsum(h2 * (y[1:] + y[:-1]), axis=0)
        y = nxt
    if f == 0.0 or n < 2:
        out = y.copy()
        out[0] = 0.0
        return out.reshape(shape)
    dt, horizon, tol, dmin = _soe_settings(dt, max(horizon, n * dt), tol, None)
    ker = sum_of_exponentials(1.0 - f, dmin, horizon, tol)
    st = ker.exponents * dt
    w = ker.weights / _gamma(f)
    p2 = _phi2(st)
    E, WA, WB = np.exp(-st), w * (dt * p2), w * (dt * (_phi1(st) - p2))
    hist = np.zeros((n - 1, y.shape[1]))
    for j in range(ker.size):
        # V_n = E V_{n-1} + WA y_{n-1} + WB y_n for n >= 1, V_0 = 0 (the initial state carries WA y_0)
        V, _ = lfilter([WB[j], WA[j]], [1.0, -E[j]], y[1:], axis=0, zi=WA[j] * y[:1])
        hist[1:] += E[j] * V[:-1]
    tf = dt ** f / _gamma(f + 2.0)
    out = np.zeros_like(y)
    out[1:] = hist + tf * y[1:] + (f * tf) * y[:-1]
    return out.reshape(shape)
