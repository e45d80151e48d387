"""The two-parameter Mittag-Leffler function :func:`mittag_leffler` (eq. 3 of
[1]_), by Garrappa's inverse-Laplace method on an optimal parabolic contour [3]_.

References
----------
.. [1] L. A. Tuan, Q. P. Ha, "Adaptive fractional-order integral fast terminal
   sliding mode and fault-tolerant control of dual-arm robots", Robotica 42
   (2024) 1476-1499, doi:10.1017/S0263574724000328; Sec. 2, eq. 1-3.
.. [3] R. Garrappa, "Numerical evaluation of two and three parameter
   Mittag-Leffler functions", SIAM J. Numer. Anal. 53 (2015) 1350-1369.
"""
from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import gamma as _gamma

from .. import validate as _v
from ..errors import DomainError
from ._checks import FloatArray

_LOG_EPS = math.log(1e-15)
_LOG_MACH = math.log(np.finfo(float).eps)


def _param_ru(phi: float, p: float, log_eps: float) -> tuple[float, float, float]:
    """Optimal parabolic contour for an unbounded region right of ``phi`` (t = 1) [3]_."""
    sq_phi = math.sqrt(phi)
    phibar = phi * 1.01 if phi > 0 else 0.01
    sq_phibar = math.sqrt(phibar)
    f_min, f_max, f_tar = 1.0, 10.0, 5.0
    for _ in range(100):
        log_eps_phi = log_eps / phibar
        n = math.ceil(phibar / math.pi * (1 - 1.5 * log_eps_phi + math.sqrt(1 - 2 * log_eps_phi)))
        a = math.pi * n / phibar
        sq_mu = sq_phibar * abs(4 - a) / abs(7 - math.sqrt(1 + 12 * a))
        fbar = ((sq_phibar - sq_phi) / sq_mu) ** (-p)
        if p < 1e-14 or f_min < fbar < f_max:
            break
        sq_phibar = f_tar ** (-1 / p) * sq_mu + sq_phi
        phibar = sq_phibar ** 2
    mu = sq_mu ** 2
    h = (-3 * a - 2 + 2 * math.sqrt(1 + 12 * a)) / (4 - a) / n
    threshold = log_eps - _LOG_MACH
    if mu > threshold:
        q = 0.0 if abs(p) < 1e-14 else f_tar ** (-1 / p) * math.sqrt(mu)
        phibar = (q + sq_phi) ** 2
        if phibar < threshold:
            w = math.sqrt(_LOG_MACH / (_LOG_MACH - log_eps))
            u = math.sqrt(-phibar / _LOG_MACH)
            mu = threshold
            n = math.ceil(w * log_eps / 2 / math.pi / (u * w - 1))
            h = w / n
        else:
            return 0.0, 0.0, math.inf
    return mu, h, n


def _param_rb(phi_j: float, phi_j1: float, p: float, q: float, log_eps: float) -> tuple[float, float, float]:
    """Optimal parabolic contour for the region between ``phi_j`` and ``phi_j1`` (t = 1) [3]_."""
    fac = 1.01
    f_max = math.exp(log_eps - _LOG_MACH)
    sq_j = math.sqrt(phi_j)
    threshold = 2 * math.sqrt(log_eps - _LOG_MACH)
    sq_j1 = min(math.sqrt(phi_j1), threshold - sq_j)
    if p < 1e-14:
        f_min = fac * (sq_j / (sq_j1 - sq_j)) ** q if sq_j > 0 else fac
        if f_min >= f_max:
            return 0.0, 0.0, math.inf
        f_bar = f_min + f_min / f_max * (f_max - f_min)
        fq = f_bar ** (-1 / q)
        sqb_j = sq_j
        sqb_j1 = (2 * sq_j1 - fq * sq_j) / (2 + fq)
    else:
        f_min = fac * (sq_j + sq_j1) / (sq_j1 - sq_j) ** max(p, q)
        if f_min >= f_max:
            return 0.0, 0.0, math.inf
        f_min = max(f_min, 1.5)
        f_bar = f_min + f_min / f_max * (f_max - f_min)
        fp, fq = f_bar ** (-1 / p), f_bar ** (-1 / q)
        w = -phi_j1 / log_eps
        den = 2 + w - (1 + w) * fp + fq
        sqb_j = ((2 + w + fq) * sq_j + fp * sq_j1) / den
        sqb_j1 = (-(1 + w) * fq * sq_j + (2 + w - (1 + w) * fp) * sq_j1) / den
    log_eps -= math.log(f_bar)
    w = -sqb_j1 ** 2 / log_eps
    mu = (((1 + w) * sqb_j + sqb_j1) / (2 + w)) ** 2
    h = -2 * math.pi / log_eps * (sqb_j1 - sqb_j) / ((1 + w) * sqb_j + sqb_j1)
    n = math.ceil(math.sqrt(1 - log_eps / mu) / h)
    return mu, h, n


def _contour(mu: float, h: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    u = h * np.arange(-n, n + 1)
    return mu * (1j * u + 1) ** 2, 2 * mu * (1j - u)


@functools.lru_cache(maxsize=64)
def _left_plane_nodes(alpha: float, beta: float) -> tuple[np.ndarray, np.ndarray]:
    """Contour nodes for z < 0, alpha <= 1: no pole on the principal sheet, so
    the optimal contour does not depend on z."""
    log_eps = _LOG_EPS
    while True:                                       # Garrappa: relax the target if N > 200
        mu, h, n = _param_ru(0.0, max(0.0, 2 * (beta - alpha - 1)), log_eps)
        if n <= 200:
            break
        log_eps += math.log(10)
    s, ds = _contour(mu, h, int(n))
    g = np.exp(s) * s ** (alpha - beta) * ds * (h / (2j * math.pi))
    return g, s ** alpha


def _ml_scalar(lam: float, alpha: float, beta: float) -> float:
    """E_{alpha,beta}(lam) by Garrappa's inverse-Laplace method [3]_ (t = 1)."""
    log_eps = _LOG_EPS
    theta = math.pi if lam < 0 else 0.0
    k = np.arange(math.ceil(-alpha / 2 - theta / (2 * math.pi)), math.floor(alpha / 2 - theta / (2 * math.pi)) + 1)
    s_star = abs(lam) ** (1 / alpha) * np.exp(1j * (theta + 2 * k * math.pi) / alpha)
    phi = (s_star.real + np.abs(s_star)) / 2
    idx = np.argsort(phi, kind="stable")
    s_star, phi = s_star[idx], phi[idx]
    keep = phi > 1e-15
    s_star = np.concatenate([[0.0], s_star[keep]])
    phi = np.concatenate([[0.0], phi[keep], [math.inf]])
    j1 = s_star.size
    p = [max(0.0, 2 * (beta - alpha - 1))] + [1.0] * (j1 - 1)
    q = [1.0] * (j1 - 1) + [math.inf]
    regions = [j for j in range(j1) if phi[j] < log_eps - _LOG_MACH and phi[j] < phi[j + 1]]
    while True:
        params = {}
        for j in regions:
            params[j] = (_param_rb(phi[j], phi[j + 1], p[j], q[j], log_eps) if j < j1 - 1
                         else _param_ru(phi[j], p[j], log_eps))
        best = min(params, key=lambda j: params[j][2])
        if params[best][2] <= 200:
            break
        log_eps += math.log(10)
    mu, h, n = params[best]
    s, ds = _contour(mu, h, int(n))
    integral = np.sum(np.exp(s) * s ** (alpha - beta) / (s ** alpha - lam) * ds) * h / (2j * math.pi)
    poles = s_star[best + 1:]
    residues = np.sum(poles ** (1 - beta) * np.exp(poles)) / alpha
    val = float((integral + residues).real)
    return val if math.isfinite(val) else math.inf     # overflow (z > 0 only, where E > 0)


def mittag_leffler(z: ArrayLike, alpha: float, beta: float = 1.0) -> FloatArray | float:
    r"""Two-parameter Mittag-Leffler function ``E_{alpha,beta}(z)`` of real ``z``.

    Parameters
    ----------
    z : array_like
        Real arguments (finite).
    alpha : float
        ``0 < alpha <= 2`` (eq. 3 of [1]_ uses ``0 < alpha < 1``).
    beta : float, optional
        ``beta > 0`` (default 1: the one-parameter function of eq. 3).

    Returns
    -------
    ndarray or float
        ``E_{alpha,beta}(z) = sum_k z^k / Gamma(alpha k + beta)``, shape of z;
        ``inf`` where it overflows.

    Notes
    -----
    Eq. 3 of [1]_ (the decay of eq. 2). Evaluated by inverting its Laplace
    transform ``s^(alpha-beta)/(s^alpha - z)`` on Garrappa's optimal parabolic
    contour plus the residues of the poles left of it [3]_ (target 1e-15;
    about 1e-13 relative measured, see ``docs/numerics.md``). For ``z < 0``
    and ``alpha <= 1`` the contour does not depend on z and the evaluation is
    vectorised; other arguments are evaluated one at a time (~0.1 ms each).
    ``E_{1,1}(z) = exp(z)`` exactly.
    """
    alpha = _v.in_range("alpha", alpha, 0.0, 2.0, lo_open=True)
    beta = _v.in_range("beta", beta, 0.0, None, lo_open=True)
    if np.iscomplexobj(z):
        raise DomainError("z must be real; complex arguments are not supported")
    zz = _v.finite_array("z", z)
    flat = zz.reshape(-1)
    out = np.empty_like(flat)
    if alpha == 1.0 and beta == 1.0:
        out[:] = np.exp(flat)
    else:
        tiny = np.abs(flat) < 1e-15
        out[tiny] = 1.0 / _gamma(beta)
        left = (flat < 0) & ~tiny if alpha <= 1.0 else np.zeros_like(tiny)
        if left.any():
            g, sa = _left_plane_nodes(alpha, beta)
            where = np.flatnonzero(left)
            for i in range(0, where.size, 4096):     # bounded temporary
                blk = flat[where[i:i + 4096]]
                out[where[i:i + 4096]] = (g[None, :] / (sa[None, :] - blk[:, None])).sum(axis=1).real
        with np.errstate(over="ignore", invalid="ignore"):
            for i in np.flatnonzero(~tiny & ~left):
                out[i] = _ml_scalar(float(flat[i]), alpha, beta)
    if zz.ndim == 0:
        return float(out[0])
    return out.reshape(zz.shape)
