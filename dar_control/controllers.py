"""AIFO-FTSMC: the integral fractional-order (fast) terminal sliding mode
controllers of Tuan & Ha (2024), robust and adaptive.

Scheme 1 (eq. 22-23, adaptive eq. 52)::

    s = ∫ (D^α e + β e) dt
    T = M {q̈_d − D^{2−α}[β(e + s) + λ sig(s)^ζ1 + K sat(s/ε)]} + C q̇ + G − Û

Scheme 2 (eq. 36-37, adaptive eq. 53; "q̇_d" in (53) read as q̈_d)::

    s = ∫ (D^α e + β e + γ e^ζ2) dt
    T = M {q̈_d − D^{2−α}[β e + γ e^ζ2 + β s + K sat(s/ε)]} + C q̇ + G − Û

with e = q − q_d, sig(s)^ζ1 = |s|^ζ1 sgn(s), sgn replaced by the boundary
layer sat(s/ε) (Table III: ε = 0.05) or, with ``switching = 'smooth'``, by the
C¹ s/(|s| + ε) (same slope 1/ε at s = 0, no kink at |s| = ε, so no jump in
the bracket's derivative for D^{2−α} to turn into a torque spike), and Û the three-in-one estimate of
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
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numba
import numpy as np

from . import validate as v
from .adaptation import DEFAULT_READING, DEFAULT_SWITCHING, ORACLE, SWITCHINGS, check_reading, check_switching
from .errors import ConfigError, DomainError
from ._soe import caputo_tick
from .fractional import CaputoBank, FractionalIntegralBank
from .model import DualArmModel, dynamics_terms
from .params import N_JOINTS, _known

CONTROLLERS = ("scheme1-robust", "scheme1-adaptive", "scheme2-robust", "scheme2-adaptive")
#: Simulation only: Û is handed the true U (the offline loop); no node runs them.
ORACLE_CONTROLLERS = ("scheme1-oracle", "scheme2-oracle")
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
    integral_gain: float = 1.0             # c of the derivative_integral reading, [0, 50]
    adaptation_gain: float = 4000.0        # g of the torque_space readings: Γ = g / Upsilon [1/s²], (0, 1e6]
    torque_integral_gain: float = 1.0      # c of the torque_space readings, [0, 50]
    switching: str = DEFAULT_SWITCHING     # sgn(s) replaced by 'sat' (sat(s/ε)) or 'smooth' (s/(|s|+ε))
    torque_limit: np.ndarray = dataclasses.field(default_factory=lambda: np.full(N_JOINTS, 5.0))
    dt: float = 1e-3                       # nominal control period [s]
    horizon: float = 1e5                   # fractional memory covered exactly [s]

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if self.scheme not in (1, 2):
            raise ConfigError(f"scheme = {self.scheme!r} is out of range; allowed 1 or 2")
        set_(self, "alpha", v.in_range("alpha", self.alpha, 0.0, 1.0, lo_open=True, hi_open=True))
        set_(self, "adaptation", check_reading(self.adaptation))
        set_(self, "integral_gain", v.in_range("integral_gain", self.integral_gain, 0.0, 50.0))
        set_(self, "adaptation_gain", v.in_range("adaptation_gain", self.adaptation_gain, 0.0, 1e6, lo_open=True))
        set_(self, "torque_integral_gain", v.in_range("torque_integral_gain", self.torque_integral_gain, 0.0, 50.0))
        set_(self, "switching", check_switching(self.switching))
        set_(self, "torque_limit", _gain("torque_limit", self.torque_limit))
        set_(self, "dt", v.positive("dt", self.dt))
        set_(self, "horizon", v.positive("horizon", self.horizon))
        if self.scheme == 1 and self.gains.lam is None:
            raise ConfigError("scheme 1 needs the gain lambda")
        if self.scheme == 2 and self.gains.gamma is None:
            raise ConfigError("scheme 2 needs the gain gamma")

    @property
    def name(self) -> str:
        kind = {"none": "robust", ORACLE: "oracle"}.get(self.adaptation, "adaptive")
        return f"scheme{self.scheme}-{kind}"

    @classmethod
    def from_scenario(cls, scenario: Mapping[str, Any], controller: str = DEFAULT_CONTROLLER, *,
                      alpha: float | None = None, adaptation: str | None = None,
                      dt: float | None = None, integral_gain: float | None = None,
                      adaptation_gain: float | None = None, torque_integral_gain: float | None = None,
                      switching: str | None = None) -> "ControllerConfig":
        """Build from a scenario mapping (``config/paper.yaml``) and a controller name.

        A None (or, for ``adaptation`` and ``switching``, empty) option takes the
        scenario's value. ``scheme{1,2}-oracle`` (simulation only) is handed Û
        from outside (:meth:`AifoFtsmc.set_estimate`)."""
        if controller not in CONTROLLERS + ORACLE_CONTROLLERS:
            raise ConfigError(f"controller = {controller!r} is unknown; allowed "
                              f"{list(CONTROLLERS + ORACLE_CONTROLLERS)}")
        scheme = int(controller[6])
        robust = controller.endswith("robust")
        c = scenario.get("controller", {})
        gains = Gains.from_dict(scenario["gains"][f"scheme{scheme}"], f"gains.scheme{scheme}")
        if controller.endswith("oracle"):
            reading = ORACLE
        else:
            reading = "none" if robust else (adaptation or c.get("adaptation", DEFAULT_READING))
            if not robust and reading in ("none", ORACLE):
                raise ConfigError(f"controller {controller} is adaptive; adaptation {reading!r} is not an "
                                  f"adaptation law (use {'the robust' if reading == 'none' else 'the oracle'} controller)")
        return cls(scheme=scheme, gains=gains,
                   alpha=c.get("alpha", 0.95) if alpha is None else alpha,
                   adaptation=reading,
                   integral_gain=c.get("integral_gain", 1.0) if integral_gain is None else integral_gain,
                   adaptation_gain=c.get("adaptation_gain", 4000.0) if adaptation_gain is None else adaptation_gain,
                   torque_integral_gain=(c.get("torque_integral_gain", 1.0) if torque_integral_gain is None
                                         else torque_integral_gain),
                   switching=switching or c.get("switching", DEFAULT_SWITCHING),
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


_READING_CODE = {"none": 0, "derivative": 1, "derivative_integral": 2, "literal": 3, "literal_integral": 4,
                 "torque_space": 5, ORACLE: 6, "torque_space_plain": 7}
_SWITCH_CODE = {name: i for i, name in enumerate(SWITCHINGS)}
_ARG_NAMES = ("q", "qdot", "q_d", "qdot_d", "qddot_d")

#: Û integrates at most this many nominal periods in one step [-] (a longer step is a gap)
ADAPT_MAX_STEPS = 5

# Rows of the packed parameter matrix (4 columns, one per joint) ...
_BETA, _GAMMA, _LAM, _KEPS, _INVUPS, _LIM, _KI, _GADAPT, _DTA = range(9)
# ... and of the packed state (8 columns; joint rows use the first 4).
_S, _SDOT, _UHAT, _TAU, _E, _SAT, _PREV_E, _PREV_W, _WBUF, _DOUT, _DAE, _DRIVE = range(12)


class AifoFtsmc:
    """One controller instance: fixed config + model, explicit mutable state.

    ``step`` is the only mutator; ``reset`` returns to t = 0. A tick is one
    compiled kernel (:func:`_tick`) over packed arrays: the parameters
    ``_par`` (rows beta, gamma, lambda, K/eps, 1/Upsilon, torque limit,
    c beta, g/Upsilon), the scalars ``_sc`` (scheme, reading code, zeta1,
    zeta2, eps, switching code) and
    the state ``_st`` (rows s, s_dot, Û, T, e, saturated, the banks' last
    inputs and scratch), plus the two SOE banks' arrays.
    """

    def __init__(self, model: DualArmModel, config: ControllerConfig):
        self.model = model
        self.config = config
        g = config.gains
        a = config.alpha
        n = N_JOINTS
        self._P = model.P
        self._par = np.zeros((9, n))
        self._par[_BETA] = g.beta
        self._par[_GAMMA] = 0.0 if g.gamma is None else g.gamma
        self._par[_LAM] = 0.0 if g.lam is None else g.lam
        self._par[_KEPS] = g.K / g.epsilon
        self._par[_INVUPS] = 1.0 / g.Upsilon
        self._par[_LIM] = config.torque_limit
        torque = config.adaptation in ("torque_space", "torque_space_plain")
        self._par[_KI] = (config.torque_integral_gain if torque else config.integral_gain) * g.beta
        self._par[_GADAPT] = config.adaptation_gain / g.Upsilon
        self._par[_DTA] = ADAPT_MAX_STEPS * config.dt
        self._sc = np.array([config.scheme, _READING_CODE[config.adaptation], g.zeta1, g.zeta2, g.epsilon,
                             _SWITCH_CODE[config.switching]], dtype=float)
        # D^alpha e (4 channels) and D^{1-alpha} of [w_dot, s_dot] (8): two fused
        # banks, the second needs s_dot, which needs the first.
        self._bank_e = CaputoBank(np.full(n, a), config.dt, horizon=config.horizon)
        self._bank_w = CaputoBank(np.full(2 * n, 1.0 - a), config.dt, horizon=config.horizon)
        self._bank_i = (FractionalIntegralBank(np.full(n, 2.0 - a), config.dt, horizon=config.horizon)
                        if config.adaptation == "literal_integral" else None)
        self._mcg = np.zeros((9, n))          # rows 0-3 M, 4-7 C, 8 G
        self._st = np.zeros((12, 2 * n))
        self.reset()

    def reset(self) -> None:
        n = N_JOINTS
        if self._bank_i is not None:
            self._bank_i.reset()
        self._st.fill(0.0)
        self._first = True
        self._dt_k = None
        st = self._st
        self.s, self.U_hat, self._tau, self._e = st[_S, :n], st[_UHAT, :n], st[_TAU, :n], st[_E, :n]
        self._sat_row = st[_SAT, :n]
        self.last = ControllerOutput(self._tau, self._e, self.s, self.U_hat, self._sat_row)

    def warm_up(self) -> None:
        """Load (or compile) the tick's kernels on a throw-away twin; this
        controller's state is untouched. Nodes call it before they spin: the
        first load costs 0.1-0.3 s, a stall the realtime loop cannot absorb."""
        twin = AifoFtsmc(self.model, self.config)
        q0, z = np.array(self.model.robot.q0, dtype=float), np.zeros(N_JOINTS)
        for dt in (0.0, self.config.dt, 0.9 * self.config.dt):
            twin.step(q0, z, q0, z, z, dt)

    def set_estimate(self, U_hat) -> None:
        """Oracle controllers only: Û [N m] (4,) used from the next step on
        (the offline loop hands in the true U; dar_sim/offline.py)."""
        if self.config.adaptation != ORACLE:
            raise ConfigError(f"set_estimate is for the oracle controllers; this is {self.config.name}")
        self.U_hat[:] = v.finite_array("U_hat", U_hat, (N_JOINTS,))

    def set_torque_limit(self, limit) -> None:
        """Change the saturation [N m] per joint (a runtime parameter of the node)."""
        self._par[_LIM] = _gain("torque_limit", limit)

    def step(self, q, qdot, q_d, qdot_d, qddot_d, dt: float | None = None) -> np.ndarray:
        """Torque command for the measured state and the reference point.

        Parameters are (4,) arrays [rad, rad/s, rad/s²]; ``dt`` [s] is the time
        since the previous call (None: the nominal period). Returns the
        saturated torque [N m]; :attr:`last` holds e, s, Û and the saturation
        flags (1.0 = saturated) of this step: views of the controller's state,
        overwritten by the next step (copy them to keep them).
        """
        dt = self.config.dt if dt is None else float(dt)
        if not dt >= 0.0 or dt == math.inf:
            raise DomainError(f"dt = {dt!r} is out of range; allowed [0, inf) s")
        nd = np.ndarray
        if not (type(q) is nd and type(qdot) is nd and type(q_d) is nd and type(qdot_d) is nd
                and type(qddot_d) is nd and q.shape == qdot.shape == q_d.shape == qdot_d.shape
                == qddot_d.shape == _SHAPE and q.dtype == qdot.dtype == q_d.dtype == qdot_d.dtype
                == qddot_d.dtype == _F8):
            q, qdot, q_d, qdot_d, qddot_d = (v.finite_array(name, x, (N_JOINTS,)) for name, x in
                                             zip(_ARG_NAMES, (q, qdot, q_d, qdot_d, qddot_d)))
        if dt == 0.0 and not self._first:
            return self._tau
        first = self._first
        if first or dt != self._dt_k:     # decay factors follow the step size
            self._ke = self._bank_e.kernel_arrays(dt, first)
            self._kw = self._bank_w.kernel_arrays(dt, first)
            self._dt_k = dt
        (Ye, Ee, Be, _), (Yw, Ew, Bw, _) = self._ke, self._kw
        if self._bank_i is None:
            bad = _tick(self._P, self._par, self._sc, self._st, self._mcg, q, qdot, q_d, qdot_d, qddot_d,
                        Ye, Ee, Be, Yw, Ew, Bw, dt, first)
        else:   # literal_integral: I^{2-alpha} s from the (Python) integral bank
            bad = _surface(self._par, self._sc, self._st, q, qdot, q_d, qdot_d, Ye, Ee, Be, Yw, Ew, Bw, dt, first)
            if bad < 0:
                self._st[_DRIVE, :N_JOINTS] = self._bank_i.step(self.s, dt=None if first else dt)
                _torque(self._P, self._par, self._sc, self._st, self._mcg, q, qdot, qddot_d, dt, first)
        if bad >= 0:
            raise DomainError(f"{_ARG_NAMES[bad]} must be finite; got "
                              f"{np.asarray((q, qdot, q_d, qdot_d, qddot_d)[bad]).tolist()}")
        self._first = False
        return self._tau


_SHAPE = (N_JOINTS,)
_F8 = np.dtype(np.float64)


@numba.njit(cache=True)
def _tick(P, par, sc, st, mcg, q, qdot, q_d, qdot_d, qddot_d, Ye, Ee, Be, Yw, Ew, Bw, dt, first):
    """One controller tick. Returns -1, or the index of the first non-finite input."""
    bad = _surface(par, sc, st, q, qdot, q_d, qdot_d, Ye, Ee, Be, Yw, Ew, Bw, dt, first)
    if bad < 0:
        for i in range(qddot_d.shape[0]):
            if not math.isfinite(qddot_d[i]):
                return 4
        _torque(P, par, sc, st, mcg, q, qdot, qddot_d, dt, first)
    return bad


@numba.njit(cache=True)
def _surface(par, sc, st, q, qdot, q_d, qdot_d, Ye, Ee, Be, Yw, Ew, Bw, dt, first):
    """e, s (eq. 23/37) and the fractional terms D^{2-α} w, D^{2-α} s of one tick.

    ``w`` is the bracket of eq. 22/36; its derivative is analytic in e_dot and
    s_dot, so D^{2-α} w = D^{1-α} w_dot needs no differencing of w.
    """
    n = q.shape[0]
    for k, x in enumerate((q, qdot, q_d, qdot_d)):
        for i in range(n):
            if not math.isfinite(x[i]):
                return k
    scheme, code, zeta1, zeta2, eps, smooth = sc[0], sc[1], sc[2], sc[3], sc[4], sc[5] == 1.0
    e, dae, pe = st[_E, :n], st[_DAE, :n], st[_PREV_E, :n]
    wbuf, dout, pw = st[_WBUF], st[_DOUT], st[_PREV_W]
    for i in range(n):
        e[i] = q[i] - q_d[i]
    if first:
        for i in range(n):
            pe[i] = e[i]
            dae[i] = 0.0
    else:
        caputo_tick(Ye, Ee, Be, e, pe, dae)
    for i in range(n):
        beta, gamma, lam, keps = par[_BETA, i], par[_GAMMA, i], par[_LAM, i], par[_KEPS, i]
        ed = qdot[i] - qdot_d[i]
        sdot = dae[i] + beta * e[i]
        e_pow = 0.0
        if scheme == 2.0:
            e_pow = e[i] ** (zeta2 - 1.0)
            sdot += gamma * e_pow * e[i]
        si = 0.0 if first else st[_S, i] + 0.5 * dt * (sdot + st[_SDOT, i])
        inside = abs(si) < eps
        if smooth:      # d/ds K s/(|s|+ε) = K ε/(|s|+ε)²: continuous, K/ε at s = 0
            r = eps / (abs(si) + eps)
            layer = keps * r * r
        else:           # d/ds K sat(s/ε): K/ε inside the layer, 0 outside
            layer = keps if inside else 0.0
        if scheme == 2.0:
            w_dot = beta * ed + zeta2 * gamma * e_pow * ed + (beta + layer) * sdot
        else:
            slope = eps ** (zeta1 - 1.0) if inside else zeta1 * abs(si) ** (zeta1 - 1.0)
            w_dot = beta * ed + (beta + lam * slope + layer) * sdot
        wbuf[i] = w_dot
        # second group: D^{1-α} of s_dot (= D^{2-α} s), or (torque_space) of s_dot + c β ε sw(s/ε)
        # with the switching function sw: c β s inside the layer, bounded outside it, where the
        # loop has lost the gain K/ε and an integral of s would make it unstable (docs/paper_readings.md)
        if code == 5.0:
            if smooth:
                sw = eps * si / (abs(si) + eps)
            else:
                sw = si if inside else math.copysign(eps, si)
            wbuf[n + i] = sdot + par[_KI, i] * sw
        else:
            wbuf[n + i] = sdot
        st[_S, i] = si
        st[_SDOT, i] = sdot
    if first:
        for i in range(2 * n):
            pw[i] = wbuf[i]
            dout[i] = 0.0
    else:
        caputo_tick(Yw, Ew, Bw, wbuf, pw, dout)
    return -1


@numba.njit(cache=True)
def _torque(P, par, sc, st, mcg, q, qdot, qddot_d, dt, first):
    """Û update (one reading of eq. 54) and the torque of eq. 22/36 (52/53), saturated.

    While a joint is saturated its Û is not integrated (conditional integration);
    over a step longer than ADAPT_MAX_STEPS periods (a gap: the loop did not
    run) Û integrates one of that length only, not the drive extrapolated.
    Reading codes: 1-4 integrate Υ⁻¹ M⁻¹ drive, 5 and 7 (torque_space) Γ M drive,
    6 (oracle) leaves Û as handed in.
    """
    n = q.shape[0]
    M, C, G = mcg[0:4], mcg[4:8], mcg[8]
    dynamics_terms(P, q, qdot, M, C, G)
    code = sc[1]
    dout = st[_DOUT]
    dta = min(dt, par[_DTA, 0])
    drive = st[_DRIVE, :n]
    U_hat = st[_UHAT, :n]
    sat = st[_SAT, :n]
    if (code == 5.0 or code == 7.0) and not first:
        for i in range(n):                                      # 5: D^{1-α}(s_dot + cβs), filled by _surface
            drive[i] = dout[n + i] if code == 5.0 else dout[n + i] + par[_KI, i] * st[_S, i]
        for a in (0, 2):                                        # Γ M drive, 2x2 blocks
            x1 = M[a, a] * drive[a] + M[a, a + 1] * drive[a + 1]
            x2 = M[a + 1, a] * drive[a] + M[a + 1, a + 1] * drive[a + 1]
            if sat[a] == 0.0:
                U_hat[a] += dta * par[_GADAPT, a] * x1
            if sat[a + 1] == 0.0:
                U_hat[a + 1] += dta * par[_GADAPT, a + 1] * x2
    elif code != 0.0 and code != 6.0 and not first:
        for i in range(n):
            if code == 1.0:
                drive[i] = dout[n + i]                          # D^{2-α} s
            elif code == 2.0:
                drive[i] = dout[n + i] + par[_KI, i] * st[_S, i]
            elif code == 3.0:
                drive[i] = st[_S, i]
            # code 4: I^{2-α} s, filled in by the caller
        for a in (0, 2):                                        # M^{-1} drive, 2x2 blocks
            m11, m12, m21, m22 = M[a, a], M[a, a + 1], M[a + 1, a], M[a + 1, a + 1]
            det = m11 * m22 - m12 * m21
            x1 = (m22 * drive[a] - m12 * drive[a + 1]) / det
            x2 = (m11 * drive[a + 1] - m21 * drive[a]) / det
            if sat[a] == 0.0:
                U_hat[a] += dta * par[_INVUPS, a] * x1
            if sat[a + 1] == 0.0:
                U_hat[a + 1] += dta * par[_INVUPS, a + 1] * x2
    for i in range(n):
        acc = G[i] - U_hat[i]
        for j in range(n):
            acc += M[i, j] * (qddot_d[j] - dout[j]) + C[i, j] * qdot[j]
        lim = par[_LIM, i]
        sat[i] = 1.0 if abs(acc) > lim else 0.0
        st[_TAU, i] = min(max(acc, -lim), lim)
