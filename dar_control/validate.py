"""Argument checks shared by the core. One place says what a bad input is.

Every check raises a :class:`~dar_control.errors.DomainError` (or its
:class:`~dar_control.errors.DimensionError` subclass) whose message names the
argument, what was given and what is allowed.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .errors import DimensionError, DomainError


def finite_array(name: str, value, shape: Sequence[int] | None = None) -> np.ndarray:
    """Return ``value`` as a float64 array, checked finite and (optionally) of ``shape``.

    A ``-1`` in ``shape`` matches any length on that axis.
    """
    arr = np.asarray(value, dtype=float)
    if shape is not None:
        shape = tuple(shape)
        if arr.ndim != len(shape) or any(s not in (-1, a) for s, a in zip(shape, arr.shape)):
            want = "x".join("N" if s == -1 else str(s) for s in shape) or "scalar"
            got = "x".join(map(str, arr.shape)) or "scalar"
            raise DimensionError(f"{name} has the wrong shape; expected {want}, got {got}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise DomainError(f"{name} must be finite; it has {bad} NaN/Inf value(s)")
    return arr


def in_range(name: str, value, lo: float | None = None, hi: float | None = None,
             *, lo_open: bool = False, hi_open: bool = False) -> float:
    """Return ``float(value)`` checked finite and in [lo, hi] (open ends when asked)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DomainError(f"{name} must be a number, got {value!r}") from None
    bad = not math.isfinite(v)
    if lo is not None:
        bad |= v <= lo if lo_open else v < lo
    if hi is not None:
        bad |= v >= hi if hi_open else v > hi
    if bad:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        raise DomainError(f"{name} = {value!r} is out of range; allowed {left}{lo_s}, {hi_s}{right}")
    return v


def positive(name: str, value) -> float:
    """A finite number > 0 (time steps, gains, lengths)."""
    return in_range(name, value, 0.0, None, lo_open=True)


def odd_integer(name: str, value, minimum: int = 1) -> int:
    """An odd integer >= ``minimum`` (the exponent zeta2 of e^zeta2, eq. 37)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DomainError(f"{name} must be an odd integer >= {minimum}, got {value!r}") from None
    if not math.isfinite(v) or v != int(v) or int(v) % 2 != 1 or int(v) < minimum:
        raise DomainError(f"{name} = {value!r} must be an odd integer >= {minimum}")
    return int(v)
