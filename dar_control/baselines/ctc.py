"""Model-based baselines on the nominal model: computed torque with a PD outer
loop (``pd-ctc``), classical sliding mode (``smc``) and sliding mode with an
adaptive switching gain (``asmc``). Equations: docs/controllers.md.

All three are one law with e = q − q_d, ė = q̇ − q̇_d::

    s = ė + Λ e                                   (smc, asmc; pd-ctc: s = 0)
    T = sat_L( M(q) [q̈_d − K_d ė − K_p e − K̂ sat(s/φ)] + C(q, q̇) q̇ + G(q) )

pd-ctc: K_p, K_d, no switching; smc: K_p = 0, K_d = Λ, K̂ = K fixed; asmc:
K̂ adapted per joint by the law of Plestan et al. (2010) with the boundary
layer: K̂̇ = γ |s| sgn(|s| − δ), kept in [K_min, K_max] (projection), and not
integrated while the joint's torque saturates (anti-windup). M, C, G are the
controller's nominal rigid-body model (no object, no friction, no faults),
the same model AIFO-FTSMC uses.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ..errors import ConfigError
from ..model import dynamics_terms
from ._common import (E, N_COMMON_ROWS, S, SAT, BaselineConfig, BaselineController, first_bad, saturate,
                      set_vectors)

# parameter rows
_KP, _KD, _LAM, _K0, _PHI, _GAM, _DELTA, _KMIN, _KMAX, _LIM = range(10)
# extra state rows: the switching gain K̂ [rad/s²], the outer-loop acceleration, the unsaturated torque
_KHAT, _V, _ACC = range(N_COMMON_ROWS, N_COMMON_ROWS + 3)


@dataclass(frozen=True)
class PdCtcGains:
    """Computed torque, PD outer loop. Per joint (q1..q4)."""

    kp: np.ndarray         # position gain K_p [1/s²] (= ω_n²)
    kd: np.ndarray         # velocity gain K_d [1/s] (= 2 ζ ω_n)

    def __post_init__(self) -> None:
        set_vectors(self, ("kp", "kd"), prefix="pd-ctc")


@dataclass(frozen=True)
class SmcGains:
    """Classical SMC, linear surface s = ė + Λ e, boundary layer φ."""

    lam: np.ndarray        # surface slope Λ [1/s]
    K: np.ndarray          # switching gain [rad/s²] (multiplied by M: torque M K)
    phi: np.ndarray        # boundary-layer half-width [rad/s]

    def __post_init__(self) -> None:
        set_vectors(self, ("lam", "K", "phi"), prefix="smc")


@dataclass(frozen=True)
class AsmcGains:
    """SMC with the adaptive switching gain K̂ of Plestan et al. (2010)."""

    lam: np.ndarray        # surface slope Λ [1/s]
    K0: np.ndarray         # K̂ at t = 0 [rad/s²], in [K_min, K_max]
    K_min: np.ndarray      # lower bound of K̂ [rad/s²], > 0
    K_max: np.ndarray      # upper bound of K̂ [rad/s²]
    gamma: np.ndarray      # adaptation rate γ [1/s²]: K̂̇ = γ |s| sgn(|s| − δ)
    delta: np.ndarray      # |s| below which K̂ decreases [rad/s], in (0, φ)
    phi: np.ndarray        # boundary-layer half-width [rad/s]

    def __post_init__(self) -> None:
        set_vectors(self, ("lam", "K0", "K_min", "K_max", "gamma", "delta", "phi"), prefix="asmc")
        if np.any(self.K_min > self.K_max):
            raise ConfigError(f"asmc.K_min = {self.K_min.tolist()} must be <= asmc.K_max = {self.K_max.tolist()}")
        if np.any(self.K0 < self.K_min) or np.any(self.K0 > self.K_max):
            raise ConfigError(f"asmc.K0 = {self.K0.tolist()} is out of range; allowed [K_min, K_max] = "
                              f"[{self.K_min.tolist()}, {self.K_max.tolist()}] element-wise")
        if np.any(self.delta >= self.phi):
            raise ConfigError(f"asmc.delta = {self.delta.tolist()} is out of range; allowed (0, phi) = "
                              f"(0, {self.phi.tolist()}) element-wise")


class _CtcFamily(BaselineController):
    """The shared law; subclasses fill the parameter rows from their gains."""

    EXTRA_ROWS = 3
    LIM_ROW = _LIM
    GAINS: type = object
    SURFACE = True
    ADAPTIVE = False

    def _pack(self, config: BaselineConfig):
        if not isinstance(config.gains, self.GAINS):
            raise ConfigError(f"{config.controller} needs {self.GAINS.__name__}, got {type(config.gains).__name__}")
        par = np.zeros((10, 4))
        self._rows(config.gains, par)
        par[_LIM] = config.torque_limit
        return par, np.array([[1.0 if self.SURFACE else 0.0, 1.0 if self.ADAPTIVE else 0.0]])

    def _rows(self, g, par: np.ndarray) -> None:
        raise NotImplementedError

    def _init_state(self) -> None:
        self._st[_KHAT] = self._par[_K0]

    @property
    def switching_gain(self) -> np.ndarray:
        """K̂ per joint [rad/s²] (a view; fixed K for smc, 0 for pd-ctc)."""
        return self._st[_KHAT]


class PdCtc(_CtcFamily):
    """``pd-ctc``: T = M (q̈_d − K_d ė − K_p e) + C q̇ + G, saturated."""

    GAINS = PdCtcGains
    SURFACE = False

    def _rows(self, g: PdCtcGains, par) -> None:
        par[_KP], par[_KD], par[_PHI] = g.kp, g.kd, 1.0


class Smc(_CtcFamily):
    """``smc``: T = M (q̈_d − Λ ė − K sat(s/φ)) + C q̇ + G, s = ė + Λ e."""

    GAINS = SmcGains

    def _rows(self, g: SmcGains, par) -> None:
        par[_KD], par[_LAM], par[_K0], par[_PHI] = g.lam, g.lam, g.K, g.phi


class AdaptiveGainSmc(_CtcFamily):
    """``asmc``: smc with K̂̇ = γ |s| sgn(|s| − δ), K̂ in [K_min, K_max]."""

    GAINS = AsmcGains
    ADAPTIVE = True

    def _rows(self, g: AsmcGains, par) -> None:
        par[_KD], par[_LAM], par[_K0], par[_PHI] = g.lam, g.lam, g.K0, g.phi
        par[_GAM], par[_DELTA], par[_KMIN], par[_KMAX] = g.gamma, g.delta, g.K_min, g.K_max


@numba.njit(cache=True)
def _tick(P, par, st, aux, mcg, q, qdot, q_d, qdot_d, qddot_d, dt, first):
    bad = first_bad(q, qdot, q_d, qdot_d, qddot_d)
    if bad >= 0:
        return bad
    n = q.shape[0]
    M, C, G = mcg[0:4], mcg[4:8], mcg[8]
    dynamics_terms(P, q, qdot, M, C, G)
    surface, adaptive = aux[0, 0] != 0.0, aux[0, 1] != 0.0
    vacc, acc = st[_V], st[_ACC]
    for i in range(n):
        e = q[i] - q_d[i]
        ed = qdot[i] - qdot_d[i]
        st[E, i] = e
        s = ed + par[_LAM, i] * e if surface else 0.0
        st[S, i] = s
        if adaptive and not first and st[SAT, i] == 0.0:     # SAT: the previous tick's flag
            a = abs(s)
            k = st[_KHAT, i] + dt * par[_GAM, i] * (a if a > par[_DELTA, i] else -a)
            st[_KHAT, i] = min(max(k, par[_KMIN, i]), par[_KMAX, i])
        sw = 0.0
        if surface:
            x = s / par[_PHI, i]
            sw = st[_KHAT, i] * min(max(x, -1.0), 1.0)
        vacc[i] = qddot_d[i] - par[_KD, i] * ed - par[_KP, i] * e - sw
    for i in range(n):
        a = G[i]
        for j in range(n):
            a += M[i, j] * vacc[j] + C[i, j] * qdot[j]
        acc[i] = a
    saturate(st, par[_LIM], acc)
    return -1


for _cls in (PdCtc, Smc, AdaptiveGainSmc):
    _cls.KERNEL = _tick
del _cls
