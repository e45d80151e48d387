"""``rbf-smc``: sliding mode with an RBF-network estimate Û of the lumped
uncertainty U (the "Neural SMC" family of Table V). Equations and the
Lyapunov argument: docs/controllers.md.

With e = q − q_d, s = ė + Λ e, q̇_r = q̇_d − Λ e (so s = q̇ − q̇_r)::

    T  = sat_L( M q̈_r + C q̇_r + G − K_D s − K sat(s/φ) − Û )
    Û_i = Ŵ_iᵀ φ_i(q_i, q̇_i)                        (one network per joint)
    Ŵ̇_i = Γ_i (φ_i s_i − σ_i |s_i| Ŵ_i)             (e-modification)

with ‖Ŵ_i‖ ≤ W_max (projection onto the ball) and Ŵ_i frozen while joint i
saturates (anti-windup). φ_i are Gaussians on a grid of (q_i − q0_i, q̇_i)
plus an optional constant (bias) node. Because Ṁ − 2C is skew-symmetric, V
= ½ sᵀ M s + ½ Σ W̃_iᵀ Γ_i⁻¹ W̃_i gives V̇ = −sᵀ K_D s − sᵀ K sat(s/φ) +
sᵀ ε (network error ε) for σ = 0 (Slotine & Li 1987; Lewis et al. 1996).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from .. import validate as v
from ..errors import ConfigError
from ..model import dynamics_terms
from ._common import (E, N_COMMON_ROWS, S, SAT, UHAT, BaselineConfig, BaselineController, first_bad, saturate,
                      set_vectors)

_LAM, _KD, _K, _PHI, _GAMMA, _SIGMA, _WMAX, _Q0, _LIM = range(9)
_QDR, _QDDR, _ACC = range(N_COMMON_ROWS, N_COMMON_ROWS + 3)
# aux rows: 0-3 the weights Ŵ_i (one row per joint), then the basis layout
_CQ, _CQD, _AQ, _AQD, _PHIB = range(4, 9)


@dataclass(frozen=True)
class RbfSmcGains:
    """Gains and network layout of rbf-smc. Vectors are per joint (q1..q4)."""

    lam: np.ndarray        # surface slope Λ [1/s]
    Kd: np.ndarray         # linear gain on s [N m s/rad]
    K: np.ndarray          # switching gain [N m]
    phi: np.ndarray        # boundary-layer half-width [rad/s]
    Gamma: np.ndarray      # weight adaptation rate Γ [N m/rad]
    sigma: np.ndarray      # e-modification leakage σ [1/(N m)], >= 0
    W_max: np.ndarray      # bound of ‖Ŵ_i‖ [N m]
    q_span: float = 1.5    # centres at q0_i + linspace(-q_span, q_span, n_q) [rad]
    n_q: int = 5
    qdot_span: float = 1.2  # centres at linspace(-qdot_span, qdot_span, n_qdot) [rad/s]
    n_qdot: int = 3
    width: float = 1.0     # Gaussian width / centre spacing [-]
    bias: bool = True      # add a constant basis function

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_vectors(self, ("lam", "Kd", "K", "phi", "Gamma", "W_max"), prefix="rbf-smc")
        set_vectors(self, ("sigma",), prefix="rbf-smc", lo=0.0, lo_open=False)
        set_(self, "q_span", v.positive("rbf-smc.q_span", self.q_span))
        set_(self, "qdot_span", v.positive("rbf-smc.qdot_span", self.qdot_span))
        set_(self, "width", v.positive("rbf-smc.width", self.width))
        for name in ("n_q", "n_qdot"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or not 1 <= val <= 15:
                raise ConfigError(f"rbf-smc.{name} = {val!r} is out of range; allowed an integer in [1, 15]")
            set_(self, name, int(val))
        if not isinstance(self.bias, bool):
            raise ConfigError(f"rbf-smc.bias = {self.bias!r} must be true or false")

    def basis(self) -> np.ndarray:
        """(4, N) rows: centre offsets in q and q̇, and the Gaussians' 1/(2 b²) in each."""
        def axis(span, n):
            c = np.linspace(-span, span, n) if n > 1 else np.zeros(1)
            b = self.width * (c[1] - c[0] if n > 1 else span)
            return c, 1.0 / (2.0 * b * b)
        cq, aq = axis(self.q_span, self.n_q)
        cqd, aqd = axis(self.qdot_span, self.n_qdot)
        gq, gqd = np.meshgrid(cq, cqd, indexing="ij")
        rows = [gq.ravel(), gqd.ravel(), np.full(gq.size, aq), np.full(gq.size, aqd)]
        if self.bias:            # exp(0) = 1: the constant node
            rows = [np.append(r, 0.0) for r in rows]
        return np.array(rows)

    @property
    def n_basis(self) -> int:
        return self.n_q * self.n_qdot + int(self.bias)


class RbfSmc(BaselineController):
    """``rbf-smc`` (module docstring)."""

    EXTRA_ROWS = 3
    LIM_ROW = _LIM

    def _pack(self, config: BaselineConfig):
        g = config.gains
        if not isinstance(g, RbfSmcGains):
            raise ConfigError(f"rbf-smc needs RbfSmcGains, got {type(g).__name__}")
        par = np.zeros((9, 4))
        par[_LAM], par[_KD], par[_K], par[_PHI] = g.lam, g.Kd, g.K, g.phi
        par[_GAMMA], par[_SIGMA], par[_WMAX] = g.Gamma, g.sigma, g.W_max
        par[_Q0] = self.model.robot.q0
        par[_LIM] = config.torque_limit
        aux = np.zeros((9, g.n_basis))
        aux[_CQ:_PHIB] = g.basis()
        return par, aux

    @property
    def weights(self) -> np.ndarray:
        """Ŵ, (4, N) [N m]: row i the weights of joint i's network (a view)."""
        return self._aux[0:4]


@numba.njit(cache=True)
def _tick(P, par, st, aux, mcg, q, qdot, q_d, qdot_d, qddot_d, dt, first):
    bad = first_bad(q, qdot, q_d, qdot_d, qddot_d)
    if bad >= 0:
        return bad
    n = q.shape[0]
    nb = aux.shape[1]
    M, C, G = mcg[0:4], mcg[4:8], mcg[8]
    dynamics_terms(P, q, qdot, M, C, G)
    cq, cqd, aq, aqd, phib = aux[_CQ], aux[_CQD], aux[_AQ], aux[_AQD], aux[_PHIB]
    qdr, qddr, acc = st[_QDR], st[_QDDR], st[_ACC]
    for i in range(n):
        lam = par[_LAM, i]
        e = q[i] - q_d[i]
        ed = qdot[i] - qdot_d[i]
        s = ed + lam * e
        st[E, i] = e
        st[S, i] = s
        qdr[i] = qdot_d[i] - lam * e
        qddr[i] = qddot_d[i] - lam * ed
        dq = q[i] - par[_Q0, i]
        for j in range(nb):
            x, y = dq - cq[j], qdot[i] - cqd[j]
            phib[j] = math.exp(-aq[j] * x * x - aqd[j] * y * y)
        W = aux[i]
        if not first and st[SAT, i] == 0.0:                  # SAT: the previous tick's flag
            g, lk = dt * par[_GAMMA, i], par[_SIGMA, i] * abs(s)
            norm2 = 0.0
            for j in range(nb):
                W[j] += g * (phib[j] * s - lk * W[j])
                norm2 += W[j] * W[j]
            wmax = par[_WMAX, i]
            if norm2 > wmax * wmax:                          # projection onto ‖Ŵ_i‖ <= W_max
                f = wmax / math.sqrt(norm2)
                for j in range(nb):
                    W[j] *= f
        u = 0.0
        for j in range(nb):
            u += W[j] * phib[j]
        st[UHAT, i] = u
    for i in range(n):
        s = st[S, i]
        x = s / par[_PHI, i]
        a = G[i] - par[_KD, i] * s - par[_K, i] * min(max(x, -1.0), 1.0) - st[UHAT, i]
        for j in range(n):
            a += M[i, j] * qddr[j] + C[i, j] * qdr[j]
        acc[i] = a
    saturate(st, par[_LIM], acc)
    return -1


RbfSmc.KERNEL = _tick
