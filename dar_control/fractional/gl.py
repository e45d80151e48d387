"""Full-memory Grünwald-Letnikov Caputo derivative (:class:`FullMemoryGL`):
the plain O(N)-per-tick reference the fast banks are checked against.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .. import validate as _v
from ..errors import DomainError
from ._checks import FloatArray, _derivative_orders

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
