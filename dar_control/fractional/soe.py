"""Sum-of-exponentials (SOE) fit of the kernel ``t^-beta`` (Jiang et al. 2017 [2]_),
the memory of every fast operator of :mod:`dar_control.fractional`, and the
``phi1``/``phi2`` weight functions of the product rules.

References
----------
.. [2] S. Jiang, J. Zhang, Q. Zhang, Z. Zhang, "Fast evaluation of the Caputo
   fractional derivative and its applications to fractional diffusion
   equations", Commun. Comput. Phys. 21 (2017) 650-678, arXiv:1511.03453.
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
from numpy.polynomial.legendre import leggauss
from scipy.special import gamma as _gamma
from scipy.special import gammainccinv, roots_jacobi

from .. import validate as _v
from ..errors import DomainError
from ._checks import DEFAULT_HORIZON, DEFAULT_TOL, FloatArray

class SoeKernel(NamedTuple):
    """``t^-beta ~= sum_j weights[j] exp(-exponents[j] t)`` on ``[delta, horizon]``."""
    exponents: FloatArray
    weights: FloatArray
    beta: float
    delta: float
    horizon: float
    tol: float
    max_rel_error: float     # measured on a dense logarithmic grid of [delta, horizon]

    @property
    def size(self) -> int:
        """K, the number of exponentials."""
        return int(self.exponents.size)


@functools.lru_cache(maxsize=256)
def _gauss_legendre(n: int) -> tuple[FloatArray, FloatArray]:
    return leggauss(n)


@functools.lru_cache(maxsize=256)
def _gauss_jacobi(n: int, b: float) -> tuple[FloatArray, FloatArray]:
    return roots_jacobi(n, 0.0, b)


def _soe_nodes(beta: float, delta: float, horizon: float, tol: float,
               n0: int, npan: int, npp: int) -> tuple[FloatArray, FloatArray]:
    # t^-beta = 1/Gamma(beta) int_0^inf s^(beta-1) exp(-s t) ds.
    s0 = 8.0 / horizon                                   # e^(-s t) smooth on [0, s0] for t <= horizon
    smax = float(gammainccinv(beta, tol / 8.0)) / delta  # tail Q(beta, smax t) <= tol/8 for t >= delta
    x, w = _gauss_jacobi(n0, beta - 1.0)                 # weight s^(beta-1) on [0, s0]
    s_parts = [0.5 * s0 * (1.0 + x)]
    w_parts = [(0.5 * s0) ** beta * w]
    edges = np.linspace(math.log(s0), math.log(smax), npan + 1)
    gx, gw = _gauss_legendre(npp)                        # u = ln s: s^(beta-1) ds = e^(beta u) du
    for a, b in zip(edges[:-1], edges[1:]):
        u = 0.5 * (a + b) + 0.5 * (b - a) * gx
        s_parts.append(np.exp(u))
        w_parts.append(0.5 * (b - a) * gw * np.exp(beta * u))
    return np.concatenate(s_parts), np.concatenate(w_parts) / _gamma(beta)


def _soe_error(beta: float, s: FloatArray, w: FloatArray, t: FloatArray) -> float:
    return float(np.max(np.abs((np.exp(-np.outer(t, s)) @ w) * t ** beta - 1.0)))


@functools.lru_cache(maxsize=128)
def _soe_build(beta: float, delta: float, horizon: float, tol: float) -> SoeKernel:
    span = math.log(horizon / delta)
    grid = np.geomspace(delta, horizon, max(200, int(40 * span)))
    length = math.log(float(gammainccinv(beta, tol / 8.0)) / delta * horizon / 8.0)
    best: tuple[int, int, int, int] | None = None
    panels = sorted({max(1, round(length / 10.0)), max(1, round(length / 7.0))})
    while best is None:
        for npan in panels:
            for n0 in (8, 10, 12):
                def ok(npp: int) -> bool:
                    return _soe_error(beta, *_soe_nodes(beta, delta, horizon, tol, n0, npan, npp), grid) <= 0.5 * tol
                lo, hi = 2, 96
                if not ok(hi):
                    continue
                while hi - lo > 1:                       # smallest passing npp (the error falls with npp)
                    mid = (lo + hi) // 2
                    lo, hi = (lo, mid) if ok(mid) else (mid, hi)
                k = n0 + npan * hi
                if best is None or k < best[0]:
                    best = (k, n0, npan, hi)
        panels = [2 * p for p in panels]
        if best is None and panels[0] > 256:
            raise DomainError(f"tol = {tol!r} cannot be met for beta = {beta!r} on [{delta!r}, {horizon!r}]")
    _, n0, npan, npp = best
    fine = np.geomspace(delta, horizon, 4 * grid.size)   # check between the search grid's points
    for _ in range(32):
        s, w = _soe_nodes(beta, delta, horizon, tol, n0, npan, npp)
        err = _soe_error(beta, s, w, fine)
        if err <= tol:
            break
        npp += 1
    order = np.argsort(s)
    s, w = s[order], w[order]
    s.flags.writeable = False
    w.flags.writeable = False
    return SoeKernel(s, w, beta, delta, horizon, tol, err)


def sum_of_exponentials(beta: float, delta: float, horizon: float = DEFAULT_HORIZON,
                        tol: float = DEFAULT_TOL) -> SoeKernel:
    """Sum-of-exponentials fit of the kernel ``t^-beta`` on ``[delta, horizon]``.

    Parameters
    ----------
    beta : float
        Kernel exponent, ``0 < beta < 1``.
    delta, horizon : float
        Range of ``t`` covered, ``0 < delta``, ``horizon >= 10 delta``.
    tol : float
        Relative tolerance, ``1e-13 <= tol <= 0.1``.

    Returns
    -------
    SoeKernel
        Exponents ``s_j > 0`` and weights ``w_j > 0`` (sorted by ``s_j``) with
        ``max |sum_j w_j exp(-s_j t) t^beta - 1| <= tol`` measured on a dense
        logarithmic grid of ``[delta, horizon]``. Cached: equal arguments return
        the same (read-only) arrays.

    Notes
    -----
    ``t^-beta = Gamma(beta)^-1 int_0^inf s^(beta-1) e^(-s t) ds`` is discretised
    by Gauss-Jacobi on ``[0, 8/horizon]`` (weight ``s^(beta-1)``) and
    Gauss-Legendre panels in ``ln s`` up to ``Q^-1(beta, tol/8)/delta``; the
    node counts are the smallest found to meet ``tol`` [2]_.

    References
    ----------
    .. [2] Jiang et al., arXiv:1511.03453 (2017), Sec. 2.
    """
    beta = _v.in_range("beta", beta, 0.0, 1.0, lo_open=True, hi_open=True)
    delta = _v.positive("delta", delta)
    horizon = _v.in_range("horizon", horizon, 10.0 * delta, None)
    tol = _v.in_range("tol", tol, 1e-13, 0.1)
    return _soe_build(beta, delta, horizon, tol)


def _phi1(x: FloatArray) -> FloatArray:
    """(1 - e^-x) / x for x > 0."""
    return -np.expm1(-x) / x


def _phi2(x: FloatArray) -> FloatArray:
    """(1 - e^-x (1 + x)) / x^2 for x > 0 (series below 0.5: no cancellation)."""
    out = np.empty_like(x)
    small = x < 0.5
    xs = x[small]
    acc = np.zeros_like(xs)
    for k in range(17, -1, -1):                       # sum (-1)^k (k+1) x^k / (k+2)!
        acc = acc * xs + (-1) ** k * (k + 1) / math.factorial(k + 2)
    out[small] = acc
    xl = x[~small]
    out[~small] = (-np.expm1(-xl) - xl * np.exp(-xl)) / (xl * xl)
    return out
