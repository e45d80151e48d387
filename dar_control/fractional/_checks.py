"""Defaults and argument checks shared by the operators of :mod:`dar_control.fractional`:
the SOE defaults (horizon, tolerance, shortest step) and the checks of
derivative orders, integral orders and SOE settings (DomainError /
DimensionError naming the argument).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import validate as _v
from ..errors import DimensionError, DomainError

FloatArray = NDArray[np.float64]

#: Default SOE horizon [s] and relative tolerance of the kernel fit.
DEFAULT_HORIZON = 1e5
DEFAULT_TOL = 1e-9
#: Default shortest step covered by the SOE, as a fraction of the nominal dt.
DT_MIN_FRACTION = 0.5


def _derivative_orders(name: str, orders: ArrayLike) -> FloatArray:
    arr = _v.finite_array(name, np.atleast_1d(np.asarray(orders, dtype=float)))
    if arr.ndim != 1 or arr.size == 0:
        raise DimensionError(f"{name} must be a non-empty 1-D sequence, got shape {arr.shape}")
    bad = (arr <= 0.0) | (arr >= 2.0) | (arr == 1.0)
    if bad.any():
        where = f" (channel {int(np.argmax(bad))})" if arr.size > 1 else ""
        raise DomainError(f"{name} = {float(arr[bad][0])!r}{where} is out of range; allowed (0, 1) or (1, 2)")
    return arr


def _integral_orders(name: str, orders: ArrayLike) -> FloatArray:
    arr = _v.finite_array(name, np.atleast_1d(np.asarray(orders, dtype=float)))
    if arr.ndim != 1 or arr.size == 0:
        raise DimensionError(f"{name} must be a non-empty 1-D sequence, got shape {arr.shape}")
    bad = arr <= 0.0
    if bad.any():
        where = f" (channel {int(np.argmax(bad))})" if arr.size > 1 else ""
        raise DomainError(f"{name} = {float(arr[bad][0])!r}{where} is out of range; allowed (0, inf)")
    return arr


def _soe_settings(dt: float, horizon: float, tol: float, dt_min: float | None) -> tuple[float, float, float, float]:
    dt = _v.positive("dt", dt)
    tol = _v.in_range("tol", tol, 1e-13, 0.1)
    dmin = dt * DT_MIN_FRACTION if dt_min is None else _v.in_range("dt_min", dt_min, 0.0, dt, lo_open=True)
    horizon = _v.in_range("horizon", horizon, 10.0 * dt, None)
    return dt, horizon, tol, dmin
