"""AIFO-FTSMC: the integral fractional-order (fast) terminal sliding mode
controllers of Tuan & Ha (2024), robust and adaptive.

Scheme 1 (eq. 22-23, adaptive eq. 52)::

    s = ∫ (D^α e + β e) dt
    T = M {q̈_d − D^{2−α}[β(e + s) + λ sig(s)^ζ1 + K sat(s/ε)]} + C q̇ + G − Û

Scheme 2 (eq. 36-37, adaptive eq. 53; "q̇_d" in (53) read as q̈_d)::

    s = ∫ (D^α e + β e + γ e^ζ2) dt
    T = M {q̈_d − D^{2−α}[β e + γ e^ζ2 + β s + K sat(s/ε)]} + C q̇ + G − Û

with e = q − q_d, sig(s)^ζ1 = |s|^ζ1 sgn(s), sgn replaced by the boundary
layer sat(s/ε) (Table III: ε = 0.05), and Û the three-in-one estimate of
U = ηφ − B(D^η q) D^η q + J^T F + D (eq. 18-19) updated by one reading of eq.
54 (:mod:`dar_control.adaptation`). Û = 0 gives the robust schemes.

Numerics (docs/numerics.md): D^{2−α} w of the bracket w is computed as the
Caputo derivative of order 1 − α of its analytic time derivative ẇ (built
from the measured velocity), never by differencing w twice; s is the
trapezoid integral of ṡ = D^α e + β e (+ γ e^ζ2). Inside the boundary layer
|s| < ε the term sig(s)^ζ1, whose slope is unbounded at s = 0, is replaced
by its chord ε^{ζ1−1} s (continuous at |s| = ε).

Degenerate inputs: NaN/Inf or a wrong shape raises
:class:`~dar_control.errors.DomainError`; ``dt < 0`` raises; ``dt == 0``
returns the last torque unchanged (no state change).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from . import validate as v
from .adaptation import DEFAULT_READING, check_reading
from .errors import ConfigError, DomainError
from .fractional import CaputoBank, FractionalIntegralBank
from .model import DualArmModel
from .params import N_JOINTS, _known

import os
_C_INT = float(os.environ.get("DAR_CINT", "1.0"))
CONTROLLERS = ("scheme1-robust", "scheme1-adaptive", "scheme2-robust", "scheme2-adaptive")
DEFAULT_CONTROLLER = "scheme2-adaptive"


def _gain(name: str, value, *, positive: bool = True) -> np.ndarray:
    arr = v.finite_array(name, value, (N_JOINTS,))
    if positive and np.any(arr <= 0):
        raise ConfigError(f"{name} = {arr.tolist()} is out of range; allowed > 0 element-wise")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Gains:
    """Table III gains of one scheme. Vectors are per joint (q1..q4)."""

    beta: np.ndarray
    K: np.ndarray
    Upsilon: np.ndarray
    epsilon: float = 0.05
    # scheme 1 only
    lam: np.ndarray | None = None
    zeta1: float = 0.8
    # scheme 2 only
    gamma: np.ndarray | None = None
    zeta2: int = 3

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "beta", _gain("beta", self.beta))
        set_(self, "K", _gain("K", self.K))
        set_(self, "Upsilon", _gain("Upsilon", self.Upsilon))
        set_(self, "epsilon", v.in_range("epsilon", self.epsilon, 0.0, None, lo_open=True))
        if self.lam is not None:
            set_(self, "lam", _gain("lambda", self.lam))
        if self.gamma is not None:
            set_(self, "gamma", _gain("gamma", self.gamma))
        set_(self, "zeta1", v.in_range("zeta1", self.zeta1, 0.0, 1.0, lo_open=True, hi_open=True))
        set_(self, "zeta2", v.odd_integer("zeta2", self.zeta2))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], section: str = "gains") -> "Gains":
        d = dict(d)
        if "lambda" in d:
            d["lam"] = d.pop("lambda")
        return cls(**_known(cls, d, section))


@dataclass(frozen=True)
class ControllerConfig:
    """Which controller, its order α, gains and limits."""

    scheme: int
    gains: Gains
    alpha: float = 0.95
    adaptation: str = DEFAULT_READING      # ignored (forced 'none') for robust controllers
    torque_limit: np.ndarray = dataclasses.field(default_factory=lambda: np.full(N_JOINTS, 5.0))
    dt: float = 1e-3                       # nominal control period [s]
    horizon: float = 1e5                   # fractional memory covered exactly [s]

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if self.scheme not in (1, 2):
            raise ConfigError(f"scheme = {self.scheme!r} is out of range; allowed 1 or 2")
        set_(self, "alpha", v.in_range("alpha", self.alpha, 0.0, 1.0, lo_open=True, hi_open=True))
        set_(self, "adaptation", check_reading(self.adaptation))
        set_(self, "torque_limit", _gain("torque_limit", self.torque_limit))
        set_(self, "dt", v.positive("dt", self.dt))
        set_(self, "horizon", v.positive("horizon", self.horizon))
        if self.scheme == 1 and self.gains.lam is None:
            raise ConfigError("scheme 1 needs the gain lambda")
        if self.scheme == 2 and self.gains.gamma is None:
            raise ConfigError("scheme 2 needs the gain gamma")

    @property
    def name(self) -> str:
        return f"scheme{self.scheme}-{'robust' if self.adaptation == 'none' else 'adaptive'}"

    @classmethod
    def from_scenario(cls, scenario: Mapping[str, Any], controller: str = DEFAULT_CONTROLLER, *,
                      alpha: float | None = None, adaptation: str | None = None,
                      dt: float | None = None) -> "ControllerConfig":
        """Build from a scenario mapping (``config/paper.yaml``) and a controller name."""
        if controller not in CONTROLLERS:
            raise ConfigError(f"controller = {controller!r} is unknown; allowed {list(CONTROLLERS)}")
        scheme = int(controller[6])
        robust = controller.endswith("robust")
        c = scenario.get("controller", {})
        gains = Gains.from_dict(scenario["gains"][f"scheme{scheme}"], f"gains.scheme{scheme}")
        reading = "none" if robust else (adaptation or c.get("adaptation", DEFAULT_READING))
        if not robust and reading == "none":
            raise ConfigError(f"controller {controller} is adaptive; adaptation 'none' is the robust one")
        return cls(scheme=scheme, gains=gains,
                   alpha=c.get("alpha", 0.95) if alpha is None else alpha,
                   adaptation=reading,
                   torque_limit=c.get("torque_limit", [5.0] * N_JOINTS),
                   dt=scenario.get("sim", {}).get("dt", 1e-3) if dt is None else dt)


@dataclass
class ControllerOutput:
    """What one step produced (published on /dar/controller_state)."""

    torque: np.ndarray       # saturated command [N m]
    e: np.ndarray            # q - q_d [rad]
    s: np.ndarray            # sliding variable [rad s^(1-alpha)] (eq. 23/37)
    U_hat: np.ndarray        # estimate of U [N m]
    saturated: np.ndarray    # bool per joint


class AifoFtsmc:
    """One controller instance: fixed config + model, explicit mutable state.

    ``step`` is the only mutator; ``reset`` returns to t = 0.
    """

    def __init__(self, model: DualArmModel, config: ControllerConfig):
        self.model = model
        self.config = config
        g = config.gains
        a = config.alpha
        self._beta = np.array(g.beta)
        self._K_eps = g.K / g.epsilon
        self._inv_ups = 1.0 / g.Upsilon
        self._lim = np.array(config.torque_limit)
        self._reading = config.adaptation
        # D^α e (4) and D^{1-α} of [w_dot, s_dot] (8): two fused banks (the
        # second needs s_dot, which needs the first).
        self._bank_e = CaputoBank(np.full(N_JOINTS, a), config.dt, horizon=config.horizon)
        self._bank_w = CaputoBank(np.full(2 * N_JOINTS, 1.0 - a), config.dt, horizon=config.horizon)
        self._bank_i = (FractionalIntegralBank(np.full(N_JOINTS, 2.0 - a), config.dt, horizon=config.horizon)
                        if self._reading == "literal_integral" else None)
        self._wbuf = np.zeros(2 * N_JOINTS)
        self.reset()

    def reset(self) -> None:
        self._bank_e.reset()
        self._bank_w.reset()
        if self._bank_i is not None:
            self._bank_i.reset()
        self._first = True
        self.s = np.zeros(N_JOINTS)
        self._sdot_prev = np.zeros(N_JOINTS)
        self.U_hat = np.zeros(N_JOINTS)
        self.last = ControllerOutput(np.zeros(N_JOINTS), np.zeros(N_JOINTS), np.zeros(N_JOINTS),
                                     np.zeros(N_JOINTS), np.zeros(N_JOINTS, dtype=bool))

    def step(self, q, qdot, q_d, qdot_d, qddot_d, dt: float | None = None) -> np.ndarray:
        """Torque command for the measured state and the reference point.

        Parameters are (4,) arrays [rad, rad/s, rad/s²]; ``dt`` [s] is the time
        since the previous call (None: the nominal period).
        """
        dt = self.config.dt if dt is None else float(dt)
        if not dt >= 0.0:
            raise DomainError(f"dt = {dt!r} is out of range; allowed [0, inf) s")
        q = v.finite_array("q", q, (N_JOINTS,))
        qdot = v.finite_array("qdot", qdot, (N_JOINTS,))
        q_d = v.finite_array("q_d", q_d, (N_JOINTS,))
        qdot_d = v.finite_array("qdot_d", qdot_d, (N_JOINTS,))
        qddot_d = v.finite_array("qddot_d", qddot_d, (N_JOINTS,))
        if dt == 0.0 and not self._first:
            return self.last.torque
        return self._step(q, qdot, q_d, qdot_d, qddot_d, dt)

    def _step(self, q, qdot, q_d, qdot_d, qddot_d, dt):
        g = self.config.gains
        beta = self._beta
        e = q - q_d
        ed = qdot - qdot_d
        first = self._first
        da_e = self._bank_e.step(e, dt=None if first else dt)
        sdot = da_e + beta * e
        if self.config.scheme == 2:
            e_pow = e ** (g.zeta2 - 1)
            sdot += g.gamma * e_pow * e
        if first:
            s = np.zeros(N_JOINTS)
        else:
            s = self.s + 0.5 * dt * (sdot + self._sdot_prev)
        inside = np.abs(s) < g.epsilon
        # d/dt of the bracket w of eq. 22/36, analytic in e_dot and s_dot.
        layer = np.where(inside, self._K_eps, 0.0)
        if self.config.scheme == 2:
            w_dot = beta * ed + (g.zeta2 * g.gamma * e_pow) * ed + (beta + layer) * sdot
        else:
            abs_s = np.maximum(np.abs(s), g.epsilon)
            slope = np.where(inside, g.epsilon ** (g.zeta1 - 1.0), g.zeta1 * abs_s ** (g.zeta1 - 1.0))
            w_dot = beta * ed + (beta + g.lam * slope + layer) * sdot
        self._wbuf[:N_JOINTS] = w_dot
        self._wbuf[N_JOINTS:] = sdot
        d = self._bank_w.step(self._wbuf, dt=None if first else dt)
        d2a_w = d[:N_JOINTS]          # D^{2-α} w
        d2a_s = d[N_JOINTS:]          # D^{2-α} s
        M, C, G = self.model.terms(q, qdot)
        if self._reading != "none" and not first:
            if self._reading == "derivative":
                drive = d2a_s
            elif self._reading == "literal":
                drive = s
            elif self._reading == "derivative_integral":
                drive = d2a_s + _C_INT * beta * s
            else:
                drive = self._bank_i.step(s, dt=dt)
            u_dot = self._inv_ups * _solve_blocks(M, drive)
            # conditional integration: no adaptation on a saturated joint
            self.U_hat = self.U_hat + dt * np.where(self.last.saturated, 0.0, u_dot)
        elif self._reading == "literal_integral":
            self._bank_i.step(s)
        tau = M @ (qddot_d - d2a_w) + C @ qdot + G - self.U_hat
        sat = np.abs(tau) > self._lim
        tau = np.clip(tau, -self._lim, self._lim)
        self.s = s
        self._sdot_prev = sdot
        self._first = False
        self.last = ControllerOutput(tau, e, s, self.U_hat.copy(), sat)
        return tau


def _solve_blocks(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    """M^{-1} x for the block-diagonal (2x2, 2x2) inertia matrix."""
    out = np.empty(N_JOINTS)
    for i in (0, 2):
        a, b, c, d = M[i, i], M[i, i + 1], M[i + 1, i], M[i + 1, i + 1]
        det = a * d - b * c
        out[i] = (d * x[i] - b * x[i + 1]) / det
        out[i + 1] = (a * x[i + 1] - c * x[i]) / det
    return out
