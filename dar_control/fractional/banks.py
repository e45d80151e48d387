"""Streaming fractional operators with explicit state and O(1) work per tick:
:class:`CaputoBank` (fast L1 Caputo derivatives) and
:class:`FractionalIntegralBank` (product-trapezoid Riemann-Liouville
integrals), C channels each, one (C x K+1) state array (K SOE histories and
the last interval), ``step()`` the only mutator, ``reset()`` back to the
initial state. The decay factors come from the compiled kernels of
:mod:`dar_control._soe`.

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

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import gamma as _gamma

from .._soe import caputo_factors, integral_factors
from .. import validate as _v
from ..errors import DimensionError, DomainError
from ._checks import (DEFAULT_HORIZON, DEFAULT_TOL, FloatArray, _derivative_orders, _integral_orders,
                      _soe_settings)
from .soe import sum_of_exponentials

# State entries below _TINY are zeroed every _FLUSH_EVERY ticks: a history that
# decays (exactly constant input) would otherwise pass through the denormal
# range, where every tick is ~10x slower. 64 ticks at a decay factor e^-2 per
# tick take 1e-250 to 1e-306, so only nodes that cross the denormal range
# within ~18 ticks can touch it, once.
_FLUSH_EVERY = 64
_TINY = 1e-250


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
