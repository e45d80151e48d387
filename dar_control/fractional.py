"""Fractional operators of Tuan & Ha (2024), Sec. 2: Caputo derivatives,
Riemann-Liouville integrals and the Mittag-Leffler function (eq. 1-3).

Two forms of each operator:

* batch functions over uniform samples ``x[k] = x(k dt)`` from ``t = 0``
  (:func:`caputo_derivative`, :func:`fractional_integral`), for analysis and
  tests;
* streaming banks with explicit state and O(1) work per tick
  (:class:`CaputoBank`, :class:`FractionalIntegralBank`), for the controller
  and the plant: C channels, one (C x K+1) state array (K SOE histories and
  the last interval), ``step()`` the only mutator, ``reset()`` back to the
  initial state.

Both use the fast L1 / product-trapezoid schemes with a sum-of-exponentials
(SOE) history (Jiang et al. 2017); the batch functions run the same
recurrences with :func:`scipy.signal.lfilter`, so they agree with the banks
to rounding. :class:`FullMemoryGL` is the plain O(N)-per-tick Grünwald-Letnikov
reference. Method, accuracy and cost figures: ``docs/numerics.md``.

Conventions: Caputo derivatives with lower limit 0 (``D^r c = 0``); fractional
integrals are Riemann-Liouville with lower limit 0; the output at t = 0 is 0.

Bad input (an order outside its range, ``dt <= 0``, NaN/Inf, a wrong shape)
raises :class:`~dar_control.errors.DomainError` or
:class:`~dar_control.errors.DimensionError` naming the argument.

References
----------
.. [1] L. A. Tuan, Q. P. Ha, "Adaptive fractional-order integral fast terminal
   sliding mode and fault-tolerant control of dual-arm robots", Robotica 42
   (2024) 1476-1499, doi:10.1017/S0263574724000328; Sec. 2, eq. 1-3.
.. [2] S. Jiang, J. Zhang, Q. Zhang, Z. Zhang, "Fast evaluation of the Caputo
   fractional derivative and its applications to fractional diffusion
   equations", Commun. Comput. Phys. 21 (2017) 650-678, arXiv:1511.03453.
.. [3] R. Garrappa, "Numerical evaluation of two and three parameter
   Mittag-Leffler functions", SIAM J. Numer. Anal. 53 (2015) 1350-1369.
.. [4] R. Garrappa, "Numerical solution of fractional differential equations:
   a survey and a software tutorial", Mathematics 6 (2018) 16.
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
from numpy.polynomial.legendre import leggauss
from numpy.typing import ArrayLike, NDArray
from scipy.signal import lfilter
from scipy.special import gamma as _gamma
from scipy.special import gammainccinv, roots_jacobi

from ._soe import caputo_factors, integral_factors

from . import validate as _v
from .errors import DimensionError, DomainError

__all__ = [
    "SoeKernel", "sum_of_exponentials", "mittag_leffler",
    "caputo_derivative", "fractional_integral",
    "CaputoBank", "FractionalIntegralBank", "FullMemoryGL",
]

FloatArray = NDArray[np.float64]

#: Default SOE horizon [s] and relative tolerance of the kernel fit.
DEFAULT_HORIZON = 1e5
DEFAULT_TOL = 1e-9
#: Default shortest step covered by the SOE, as a fraction of the nominal dt.
DT_MIN_FRACTION = 0.5
# State entries below _TINY are zeroed every _FLUSH_EVERY ticks: a history that
# decays (exactly constant input) would otherwise pass through the denormal
# range, where every tick is ~10x slower. 64 ticks at a decay factor e^-2 per
# tick take 1e-250 to 1e-306, so only nodes that cross the denormal range
# within ~18 ticks can touch it, once.
_FLUSH_EVERY = 64
_TINY = 1e-250


# --------------------------------------------------------------------------- checks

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


# --------------------------------------------------------------------------- SOE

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


class _SoeBank:
    """Shared machinery of the streaming banks.

    The state is one (C x K+1) array: K padded SOE histories per channel plus
    one column (decay 0) that carries the last-interval term, so a tick is
    ``Y *= E; Y += B * input; out = sum(Y, axis=1)``. With ``U_n`` the SOE
    states after the update, ``sum_j E_j U_{n-1,j} + c x_n = sum_j U_{n,j} +
    (c - sum_j B_j) x_n``: the extra column holds the second term.
    """

    def __init__(self, betas: FloatArray, scale: FloatArray, dt: float, horizon: float, tol: float,
                 dt_min: float | None) -> None:
        self.dt, self.horizon, self.tol, self.dt_min = _soe_settings(dt, horizon, tol, dt_min)
        self.channels = c = int(betas.size)
        kernels = [None if b == 0.0 else sum_of_exponentials(float(b), self.dt_min, self.horizon, self.tol)
                   for b in betas]
        kmax = max([k.size for k in kernels if k is not None], default=0)
        self._k = np.array([0 if k is None else k.size for k in kernels], dtype=int)
        s = np.ones((c, kmax))                       # padding: s = 1 with weight 0 (its state stays 0)
        w = np.zeros((c, kmax))
        for i, k in enumerate(kernels):
            if k is not None:
                s[i, :k.size] = k.exponents
                w[i, :k.size] = k.weights * scale[i]
        self._s, self._w = s, w
        self._Y = np.zeros((c, kmax + 1))
        self._tmp = np.empty((c, kmax + 1))
        self._mask = np.empty((c, kmax + 1), dtype=bool)
        self._v = np.empty(c)
        self._zeros = np.zeros(c)
        self._cache: dict[float, tuple] = {}

    @property
    def nodes_per_channel(self) -> NDArray[np.int_]:
        """K, the number of SOE exponentials of each channel (0: no memory)."""
        return self._k.copy()

    @property
    def state_shape(self) -> tuple[int, int]:
        """Shape (C, K+1) of the fused state (K = max over channels, +1 for the last interval)."""
        return self._Y.shape

    def _factors(self, tau: float) -> tuple:
        raise NotImplementedError

    def _set(self, f: tuple) -> None:
        raise NotImplementedError

    def reset(self) -> None:
        """Forget the history and return to the nominal step."""
        self._Y.fill(0.0)
        self._started = False
        self._ticks = 0
        self._tau = self.dt
        self._set(self._nominal)

    def _prepare(self, dt: float | None, out: FloatArray | None) -> FloatArray:
        """Set the factors for ``dt`` (None: keep) and return the output array."""
        if dt is not None and dt != self._tau:
            self._use_step(float(dt))
        if out is None:
            return np.empty(self.channels)
        self._check_out(out)
        return out

    def _kernel_tick(self, first: bool, dt: float | None) -> None:
        """kernel_arrays' bookkeeping: restart on ``first``, else set the factors for ``dt``."""
        if first:
            self.reset()
            self._started = True
        else:
            self._use_step(float(dt))

    def _use_step(self, dt: float) -> None:
        if dt != self._tau:
            _v.positive("dt", dt)
            f = self._cache.get(dt)
            if f is None:
                if len(self._cache) >= 8:
                    self._cache.clear()
                f = self._cache[dt] = self._factors(dt)
            self._tau = dt
            self._set(f)

    def _load(self, name: str, value: ArrayLike, buf: FloatArray) -> None:
        """Copy ``value`` into ``buf``, checked shape (C,) and finite."""
        if type(value) is np.ndarray and value.shape == buf.shape:
            np.copyto(buf, value)
        else:
            arr = np.asarray(value, dtype=float)
            if arr.shape != buf.shape:
                got = "x".join(map(str, arr.shape)) or "scalar"
                raise DimensionError(f"{name} has the wrong shape; expected {buf.size}, got {got}")
            np.copyto(buf, arr)
        if np.dot(buf, self._zeros) != 0.0:          # 0 * NaN or 0 * Inf (numpy warns on the Inf)
            bad = int(buf.size - np.count_nonzero(np.isfinite(buf)))
            raise DomainError(f"{name} must be finite; it has {bad} NaN/Inf value(s)")

    def _check_out(self, out: object) -> None:
        if type(out) is not np.ndarray or out.shape != (self.channels,) or out.dtype != np.float64:
            raise DimensionError(f"out must be a float64 array of shape ({self.channels},)")

    def _flush(self) -> None:
        np.abs(self._Y, out=self._tmp)
        np.less(self._tmp, _TINY, out=self._mask)
        np.copyto(self._Y, 0.0, where=self._mask)


# --------------------------------------------------------------------------- Caputo bank

class CaputoBank(_SoeBank):
    r"""Streaming Caputo derivatives ``D^{r_c} x_c`` of C channels (fast L1 + SOE).

    Parameters
    ----------
    orders : array_like, shape (C,)
        Order of each channel, in (0, 1) or (1, 2).
    dt : float
        Nominal time step [s], > 0.
    horizon : float, optional
        Longest memory [s] covered to ``tol`` (default 1e5 s, >= 10 dt);
        accuracy degrades slowly beyond it.
    tol : float, optional
        Relative tolerance of the SOE kernel fit (default 1e-9).
    dt_min : float, optional
        Shortest step covered to ``tol`` (default ``dt/2``). Shorter steps are
        accepted; the kernel error on the previous interval then grows.

    Notes
    -----
    Caputo derivative (Sec. 2 of [1]_, the operator of eq. 1),
    ``D^r x(t) = Gamma(1-r)^-1 int_0^t x'(s) (t-s)^-r ds`` for ``0 < r < 1``.
    L1 scheme on the (possibly non-uniform) grid ``t_n``,
    ``tau_n = t_n - t_{n-1}``: ``x'`` piecewise constant, the last interval
    exact, ``(x_n - x_{n-1}) tau_n^-r / Gamma(2-r)``, the history by the SOE
    ``t^-r ~= sum_j w_j e^{-s_j t}`` [2]_:
    ``U_n = e^{-s tau_n} U_{n-1} + (x_n - x_{n-1}) (1 - e^{-s tau_n})/(s tau_n)``,
    history at ``t_n`` = ``Gamma(1-r)^-1 sum_j w_j e^{-s_j tau_n} U_{n-1,j}``.
    For ``1 < r < 2``, ``D^r x = D^{r-1} x'`` (Caputo), so the order ``r-1``
    operator is applied to the supplied derivative samples ``xdot``.
    Error ``O(dt^{2-r})`` on smooth data (``O(dt^{3-r})`` for ``r > 1`` with
    exact ``xdot``). A new step size costs one recomputation of the decay
    factors (the last 8 step sizes are cached).
    """

    def __init__(self, orders: ArrayLike, dt: float, *, horizon: float = DEFAULT_HORIZON,
                 tol: float = DEFAULT_TOL, dt_min: float | None = None) -> None:
        self.orders = _derivative_orders("orders", orders)
        self._high = self.orders > 1.0
        self._has_high = bool(self._high.any())
        self._beta = self.orders - self._high
        super().__init__(self._beta, 1.0 / _gamma(1.0 - self._beta), dt, horizon, tol, dt_min)
        self._g2 = _gamma(2.0 - self._beta)
        self._prev = np.empty(self.channels)
        self._xd = np.empty(self.channels)
        self._d = np.empty(self.channels)
        self._dcol = self._d[:, None]
        self._nominal = self._factors(self.dt)
        self.reset()

    def _factors(self, tau: float) -> tuple:
        e, b = np.empty(self._Y.shape), np.empty(self._Y.shape)
        caputo_factors(self._s, self._w, self._beta, self._g2, float(tau), e, b)
        return e, b

    def _set(self, f: tuple) -> None:
        self._E, self._B = f

    def step(self, x: ArrayLike, xdot: ArrayLike | None = None, dt: float | None = None, *,
             out: FloatArray | None = None) -> FloatArray:
        """Advance one sample and return ``D^{r_c} x_c`` at it, shape (C,).

        Parameters
        ----------
        x : array_like, shape (C,)
            The new sample (finite).
        xdot : array_like, shape (C,), optional
            Its time derivative (e.g. measured velocity); required when a
            channel has order in (1, 2), used only by those channels.
        dt : float, optional
            Time since the previous sample, > 0 (default: the nominal dt).
            Ignored by the first call, which stores x(0) and returns zeros.
        out : ndarray, optional
            float64 array of shape (C,) to write the result into (default: a
            new array).

        Raises
        ------
        DimensionError
            x, xdot or out of the wrong shape.
        DomainError
            NaN/Inf in x or xdot, xdot missing, dt <= 0 or not finite. The
            state is unchanged when it raises.
        """
        v = self._v
        if type(x) is np.ndarray and x.shape == v.shape and not self._has_high:
            np.copyto(v, x)                            # fast path of _load
            if np.dot(v, self._zeros) != 0.0:
                self._load("x", x, v)                  # raises with the message
        else:
            self._load("x", x, v)
        if self._has_high:
            if xdot is None:
                raise DomainError("xdot is required: channels "
                                  f"{np.flatnonzero(self._high).tolist()} have order in (1, 2)")
            self._load("xdot", xdot, self._xd)
            np.copyto(v, self._xd, where=self._high)
        out = self._prepare(dt, out)
        self._v, self._prev = self._prev, v
        if not self._started:
            self._started = True
            out.fill(0.0)
            return out
        Y = self._Y
        np.subtract(v, self._v, out=self._d)
        np.multiply(Y, self._E, out=Y)
        np.multiply(self._B, self._dcol, out=self._tmp)
        np.add(Y, self._tmp, out=Y)
        np.add.reduce(Y, axis=1, out=out)
        self._ticks += 1
        if not self._ticks % _FLUSH_EVERY:
            self._flush()
        return out

    def run(self, x: ArrayLike, xdot: ArrayLike | None = None, dt: float | None = None) -> FloatArray:
        """Step through a block of samples, shape (N, C), keeping the state:
        consecutive blocks give the same result as one block (``lfilter``
        with ``zi``). Returns the N outputs, shape (N, C)."""
        xs = _v.finite_array("x", x, (-1, self.channels))
        xds = None if xdot is None else _v.finite_array("xdot", xdot, xs.shape)
        out = np.empty_like(xs)
        for k in range(xs.shape[0]):
            self.step(xs[k], None if xds is None else xds[k], dt, out=out[k])
        return out


    def kernel_arrays(self, dt: float, first: bool) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """State for a compiled caller: ``(Y, E, B, prev)`` of :func:`dar_control._soe.caputo_tick`.

        For callers whose whole tick is one numba kernel (the controller). With
        ``first`` the bank restarts and the caller stores x(0) into ``prev``
        and outputs zeros; otherwise the decay factors are set for ``dt`` and
        the caller runs ``caputo_tick(Y, E, B, x, prev, out)``. A bank driven
        this way must not also be stepped with :meth:`step`; the kernels flush
        denormals themselves. Orders in (1, 2)
        are not supported here (apply the order r-1 bank to the derivative).
        """
        if self._has_high:
            raise DomainError("kernel_arrays supports orders in (0, 1) only")
        self._kernel_tick(first, dt)
        return self._Y, self._E, self._B, self._prev


# --------------------------------------------------------------------------- integral bank

class FractionalIntegralBank(_SoeBank):
    r"""Streaming Riemann-Liouville integrals ``I^{r_c} x_c`` of C channels.

    Parameters
    ----------
    orders : array_like, shape (C,)
        Order of each channel, > 0 (integers allowed).
    dt, horizon, tol, dt_min
        As for :class:`CaputoBank`.

    Notes
    -----
    ``I^r x(t) = Gamma(r)^-1 int_0^t (t-s)^{r-1} x(s) ds``. With ``r = m + f``
    (``m`` integer, ``0 <= f < 1``): ``y = I^m x`` by m running trapezoid
    integrals, then ``I^f y`` by the product-trapezoid rule [4]_ (``y``
    piecewise linear, kernel integrated exactly): the last interval gives
    ``tau^f (y_n + f y_{n-1}) / Gamma(f+2)``, the history the SOE of
    ``t^{f-1}`` with
    ``V_n = e^{-s tau} V_{n-1} + tau phi2(s tau) y_{n-1} + tau (phi1 - phi2)(s tau) y_n``,
    ``phi1(z) = (1 - e^-z)/z``, ``phi2(z) = (1 - e^-z (1+z))/z^2``.
    Error ``O(dt^2)`` on smooth data. A Caputo derivative of order
    ``0 < r < 1`` follows as ``D^r x = I^{1-r} x'``.
    """

    def __init__(self, orders: ArrayLike, dt: float, *, horizon: float = DEFAULT_HORIZON,
                 tol: float = DEFAULT_TOL, dt_min: float | None = None) -> None:
        self.orders = _integral_orders("orders", orders)
        m = np.floor(self.orders)
        self._m = m.astype(int)
        self._f = self.orders - m
        self._fpos = self._f > 0.0
        beta = np.where(self._fpos, 1.0 - self._f, 0.0)
        scale = 1.0 / _gamma(np.where(self._fpos, self._f, 1.0))
        super().__init__(beta, scale, dt, horizon, tol, dt_min)
        self._g2 = _gamma(self._f + 2.0)
        # integer part: two (m+1, C) buffers of running integrals, current/previous by parity
        self._levels = int(self._m.max()) + 1
        self._bufs = (np.zeros((self._levels, self.channels)), np.zeros((self._levels, self.channels)))
        self._rows = tuple([b[k] for k in range(self._levels)] for b in self._bufs)
        self._pick = self._m * self.channels + np.arange(self.channels)
        same = bool(np.all(self._m == self._m[0]))
        self._mcols = tuple(b[int(self._m[0])][:, None] for b in self._bufs) if same else None
        self._yn = np.empty(self.channels)
        self._yp = np.empty(self.channels)             # previous y (= x when there is no integer part)
        self._yn_col, self._yp_col = self._yn[:, None], self._yp[:, None]
        self._v_col = self._v[:, None]
        self._tmp2 = np.empty_like(self._tmp)
        self._nominal = self._factors(self.dt)
        self.reset()

    def _factors(self, tau: float) -> tuple:
        e, wa, wb = (np.empty(self._Y.shape) for _ in range(3))
        integral_factors(self._s, self._w, self._f, self._fpos, self._g2, float(tau), e, wa, wb)
        return e, wa, wb, 0.5 * tau

    def _set(self, f: tuple) -> None:
        self._E, self._WA, self._WB, self._h2 = f

    def reset(self) -> None:
        """Forget the history and return to the nominal step."""
        super().reset()
        for b in self._bufs:
            b.fill(0.0)
        self._parity = 0

    def step(self, x: ArrayLike, dt: float | None = None, *, out: FloatArray | None = None) -> FloatArray:
        """Advance one sample and return ``I^{r_c} x_c`` at it, shape (C,).

        ``x`` has shape (C,) and is finite; ``dt`` (> 0, default nominal) is the
        time since the previous sample; ``out`` as for :meth:`CaputoBank.step`.
        The first call stores x(0) and returns zeros. Raises like
        :meth:`CaputoBank.step`; the state is unchanged when it raises.
        """
        self._load("x", x, self._v)
        res = self._prepare(dt, out)
        p = self._parity
        Y = self._Y
        if not self._started:
            self._bufs[p].fill(0.0)
            np.copyto(self._rows[p][0], self._v)
            np.copyto(self._yp, self._v)
            self._parity = 1 - p
            self._started = True
            res.fill(0.0)
            return res
        if self._levels == 1:                          # no integer part: y = x
            yn_col, yp_col = self._v_col, self._yp_col
        else:
            cur, prv = self._rows[p], self._rows[1 - p]
            np.copyto(cur[0], self._v)
            h2 = self._h2
            for k in range(1, self._levels):           # running trapezoid integrals
                np.add(cur[k - 1], prv[k - 1], out=cur[k])
                np.multiply(cur[k], h2, out=cur[k])
                np.add(prv[k], cur[k], out=cur[k])
            if self._mcols is not None:
                yn_col, yp_col = self._mcols[p], self._mcols[1 - p]
            else:
                np.take(self._bufs[p].reshape(-1), self._pick, out=self._yn)
                np.take(self._bufs[1 - p].reshape(-1), self._pick, out=self._yp)
                yn_col, yp_col = self._yn_col, self._yp_col
            self._parity = 1 - p
        np.multiply(Y, self._E, out=Y)
        np.multiply(self._WB, yn_col, out=self._tmp)
        np.multiply(self._WA, yp_col, out=self._tmp2)
        np.add(self._tmp, self._tmp2, out=self._tmp)
        np.add(Y, self._tmp, out=Y)
        np.add.reduce(Y, axis=1, out=res)
        if self._levels == 1:
            np.copyto(self._yp, self._v)
        self._ticks += 1
        if not self._ticks % _FLUSH_EVERY:
            self._flush()
        return res

    def run(self, x: ArrayLike, dt: float | None = None) -> FloatArray:
        """Step through a block of samples, shape (N, C), keeping the state
        (see :meth:`CaputoBank.run`). Returns shape (N, C)."""
        xs = _v.finite_array("x", x, (-1, self.channels))
        out = np.empty_like(xs)
        for k in range(xs.shape[0]):
            self.step(xs[k], dt, out=out[k])
        return out


    def kernel_arrays(self, dt: float, first: bool) -> tuple[FloatArray, ...]:
        """State for a compiled caller: ``(Y, E, WA, WB, yp)`` of
        :func:`dar_control._soe.integral_tick` / :func:`~dar_control._soe.integral_affine`.

        Orders in (0, 1) only (no integer part). With ``first`` the bank
        restarts and the caller stores x(0) into ``yp`` and outputs zeros;
        otherwise the factors are set for ``dt`` and the caller runs
        ``integral_tick(Y, E, WA, WB, x, yp, out)`` then copies x into ``yp``.
        A bank driven this way must not also be stepped with :meth:`step`.
        """
        if np.any(self._m != 0):
            raise DomainError("kernel_arrays supports orders in (0, 1) only")
        self._kernel_tick(first, dt)
        return self._Y, self._E, self._WA, self._WB, self._yp


# --------------------------------------------------------------------------- full-memory reference

class FullMemoryGL:
    """Full-memory Grünwald-Letnikov Caputo derivative: the O(N)-per-tick reference.

    ``D^r x(t_n) ~= dt^-r sum_{k=0}^n g_k (x_{n-k} - x_0)``, ``g_k = (-1)^k C(r, k)``;
    subtracting ``x_0`` is the Caputo correction (without it the sum is the
    Riemann-Liouville derivative). Channels with order in (1, 2) apply order
    ``r - 1`` to ``xdot``, like :class:`CaputoBank`. First order in dt.
    Uniform step only; keeps every sample and coefficient (memory grows by
    16 C bytes per tick).

    Parameters
    ----------
    orders : array_like, shape (C,)
        In (0, 1) or (1, 2).
    dt : float
        Time step [s], > 0.
    capacity : int, optional
        Samples to preallocate (grows by doubling).
    """

    def __init__(self, orders: ArrayLike, dt: float, *, capacity: int = 1024) -> None:
        self.orders = _derivative_orders("orders", orders)
        self.dt = _v.positive("dt", dt)
        cap = int(_v.in_range("capacity", capacity, 1, None))
        self._high = self.orders > 1.0
        self._beta = self.orders - self._high
        self.channels = self.orders.size
        self._scale = self.dt ** (-self._beta)
        self._g = np.zeros((self.channels, 0))
        self._h = np.zeros((self.channels, cap))
        self._grow_g(cap)
        self.reset()

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the history and coefficient arrays."""
        return int(self._h.nbytes + self._g.nbytes)

    def _grow_g(self, n: int) -> None:
        old = self._g.shape[1]
        if n <= old:
            return
        g = np.empty((self.channels, n))
        g[:, :old] = self._g
        k = np.arange(max(old, 1), n)
        if old == 0:
            g[:, 0] = 1.0
        # g_k = g_{k-1} (1 - (r + 1)/k): a cumulative product, continued from g_{old-1}
        ratio = 1.0 - (self._beta[:, None] + 1.0) / k[None, :]
        start = g[:, max(old, 1) - 1:max(old, 1)]
        g[:, max(old, 1):] = start * np.cumprod(ratio, axis=1)
        self._g = g

    def reset(self) -> None:
        """Forget the history."""
        self._n = 0

    def step(self, x: ArrayLike, xdot: ArrayLike | None = None) -> FloatArray:
        """Append one sample and return ``D^{r_c} x_c`` at it, shape (C,)."""
        v = _v.finite_array("x", x, (self.channels,)).copy()
        if self._high.any():
            if xdot is None:
                raise DomainError("xdot is required: channels "
                                  f"{np.flatnonzero(self._high).tolist()} have order in (1, 2)")
            xd = _v.finite_array("xdot", xdot, (self.channels,))
            v[self._high] = xd[self._high]
        n = self._n
        if n == 0:
            self._x0 = v
        if n >= self._h.shape[1]:                      # grow by doubling
            h = np.zeros((self.channels, 2 * self._h.shape[1]))
            h[:, :n] = self._h[:, :n]
            self._h = h
            self._grow_g(h.shape[1])
        self._h[:, n] = v - self._x0
        self._n = n + 1
        acc = np.einsum("ck,ck->c", self._g[:, n::-1] if n else self._g[:, :1], self._h[:, :n + 1])
        return self._scale * acc


# --------------------------------------------------------------------------- batch functions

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


# --------------------------------------------------------------------------- Mittag-Leffler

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
