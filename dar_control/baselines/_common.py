"""What every baseline controller shares: its validated config, the tick
interface of :class:`~dar_control.controllers.AifoFtsmc` and the checks of
degenerate inputs.

Interface (the same as AIFO-FTSMC, so every mode runs any controller):
``step(q, qdot, q_d, qdot_d, qddot_d, dt) -> torque``, ``reset()``,
``warm_up()``, ``set_torque_limit()`` and ``.last``, a
:class:`~dar_control.controllers.ControllerOutput` (torque, e, s, Û,
saturated) of views into the state, overwritten by the next step.

Degenerate inputs: NaN/Inf or a wrong shape raises
:class:`~dar_control.errors.DomainError` (a
:class:`~dar_control.errors.DimensionError` for the shape) naming the
argument; ``dt < 0`` raises; ``dt == 0`` after the first step returns the
last torque unchanged (no state change). A tick is one compiled kernel
``kernel(P, par, st, aux, mcg, q, qdot, q_d, qdot_d, qddot_d, dt, first)``
returning -1 or the index of the first non-finite argument.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numba
import numpy as np

from .. import validate as v
from ..controllers import ControllerOutput
from ..errors import ConfigError, DomainError
from ..model import DualArmModel
from ..params import N_JOINTS, _known

ARG_NAMES = ("q", "qdot", "q_d", "qdot_d", "qddot_d")
_SHAPE = (N_JOINTS,)
_F8 = np.dtype(np.float64)

# State rows common to every baseline (4 columns, one per joint); a family
# appends its own rows after these.
TAU, E, S, UHAT, SAT = range(5)
N_COMMON_ROWS = 5


def vec(name: str, value, *, lo: float | None = 0.0, lo_open: bool = True) -> np.ndarray:
    """A read-only (4,) gain vector checked finite and above ``lo`` element-wise."""
    arr = v.finite_array(name, value, _SHAPE)
    if lo is not None and np.any(arr <= lo if lo_open else arr < lo):
        raise ConfigError(f"{name} = {arr.tolist()} is out of range; allowed {'>' if lo_open else '>='} {lo:g} "
                          "element-wise")
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


def set_vectors(obj, names: tuple[str, ...], *, prefix: str, lo: float | None = 0.0, lo_open: bool = True) -> None:
    """Validate and freeze the named (4,) fields of a frozen dataclass in place."""
    for name in names:
        object.__setattr__(obj, name, vec(f"{prefix}.{name}", getattr(obj, name), lo=lo, lo_open=lo_open))


def gains_from_dict(cls, d: Mapping[str, Any], section: str):
    """A gains dataclass from a YAML mapping; an unknown key is an error."""
    return cls(**_known(cls, d, section))


@dataclass(frozen=True)
class BaselineConfig:
    """One baseline: its registry name, validated gains, limit and period.

    ``torque_limit`` [N m] per joint is the scenario's (the same for every
    controller: a fair comparison); ``dt`` [s] is the nominal period used when
    ``step`` gets ``dt=None``.
    """

    controller: str
    gains: Any
    torque_limit: np.ndarray = dataclasses.field(default_factory=lambda: np.full(N_JOINTS, 5.0))
    dt: float = 1e-3

    def __post_init__(self) -> None:
        if not dataclasses.is_dataclass(self.gains):
            raise ConfigError(f"gains of {self.controller} must be a gains dataclass, got {type(self.gains).__name__}")
        object.__setattr__(self, "torque_limit", vec("torque_limit", self.torque_limit))
        object.__setattr__(self, "dt", v.positive("dt", self.dt))

    # what describe() and the logs read of any controller config
    @property
    def name(self) -> str:
        return self.controller

    @property
    def adaptation(self) -> str:
        """What the controller adapts online ('none' for the fixed-gain ones)."""
        return ADAPTS.get(self.controller, "none")

    alpha = None          # no fractional order
    scheme = None


#: what each adaptive baseline adapts (BaselineConfig.adaptation)
ADAPTS = {"asmc": "switching_gain", "rbf-smc": "rbf_weights"}


class BaselineController:
    """Fixed config + model, explicit mutable state; ``step`` is the only mutator.

    Subclasses set ``KERNEL`` (a numba tick), ``EXTRA_ROWS`` (their state rows
    after the common ones) and implement :meth:`_pack` (parameter matrix and
    aux array) and optionally :meth:`_init_state` (state at t = 0).
    """

    KERNEL = None
    EXTRA_ROWS = 0
    LIM_ROW = 0            # row of the torque limit in the parameter matrix

    def __init__(self, model: DualArmModel, config: BaselineConfig):
        if not isinstance(config, BaselineConfig):
            raise ConfigError(f"{type(self).__name__} needs a BaselineConfig, got {type(config).__name__}")
        self.model = model
        self.config = config
        self._P = model.P
        self._par, self._aux = self._pack(config)
        self._aux0 = self._aux.copy()
        self._mcg = np.zeros((9, N_JOINTS))          # rows 0-3 M, 4-7 C, 8 G
        self._st = np.zeros((N_COMMON_ROWS + self.EXTRA_ROWS, N_JOINTS))
        self.reset()

    def _pack(self, config: BaselineConfig) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _init_state(self) -> None:
        """State rows beyond zeros at t = 0 (e.g. an adaptive gain's start value)."""

    def reset(self) -> None:
        st = self._st
        st.fill(0.0)
        self._aux[...] = self._aux0
        self._init_state()
        self._first = True
        self._tau, self._e, self.s, self.U_hat, self._sat_row = st[TAU], st[E], st[S], st[UHAT], st[SAT]
        self.last = ControllerOutput(self._tau, self._e, self.s, self.U_hat, self._sat_row)

    def warm_up(self) -> None:
        """Load (or compile) the tick's kernel on a throw-away twin; this
        controller's state is untouched (nodes call it before they spin)."""
        twin = type(self)(self.model, self.config)
        q0, z = np.array(self.model.robot.q0, dtype=float), np.zeros(N_JOINTS)
        for dt in (0.0, self.config.dt, 0.9 * self.config.dt):
            twin.step(q0, z, q0, z, z, dt)

    def set_torque_limit(self, limit) -> None:
        """Change the saturation [N m] per joint (a runtime parameter of the node)."""
        self._par[self.LIM_ROW] = vec("torque_limit", limit)

    def step(self, q, qdot, q_d, qdot_d, qddot_d, dt: float | None = None) -> np.ndarray:
        """Saturated torque [N m] for the measured state and the reference point.

        Arguments are (4,) arrays [rad, rad/s, rad/s²]; ``dt`` [s] is the time
        since the previous call (None: the nominal period).
        """
        dt = self.config.dt if dt is None else float(dt)
        if not dt >= 0.0 or dt == math.inf:
            raise DomainError(f"dt = {dt!r} is out of range; allowed [0, inf) s")
        nd = np.ndarray
        if not (type(q) is nd and type(qdot) is nd and type(q_d) is nd and type(qdot_d) is nd
                and type(qddot_d) is nd and q.shape == qdot.shape == q_d.shape == qdot_d.shape
                == qddot_d.shape == _SHAPE and q.dtype == qdot.dtype == q_d.dtype == qdot_d.dtype
                == qddot_d.dtype == _F8):
            q, qdot, q_d, qdot_d, qddot_d = (v.finite_array(name, x, _SHAPE) for name, x in
                                             zip(ARG_NAMES, (q, qdot, q_d, qdot_d, qddot_d)))
        if dt == 0.0 and not self._first:
            return self._tau
        bad = type(self).KERNEL(self._P, self._par, self._st, self._aux, self._mcg, q, qdot, q_d, qdot_d, qddot_d,
                                dt, self._first)
        if bad >= 0:
            raise DomainError(f"{ARG_NAMES[bad]} must be finite; got "
                              f"{np.asarray((q, qdot, q_d, qdot_d, qddot_d)[bad]).tolist()}")
        self._first = False
        return self._tau


@numba.njit(cache=True)
def first_bad(q, qdot, q_d, qdot_d, qddot_d):
    """-1, or the index (in ARG_NAMES order) of the first argument with a non-finite value."""
    for k, x in enumerate((q, qdot, q_d, qdot_d, qddot_d)):
        for i in range(x.shape[0]):
            if not math.isfinite(x[i]):
                return k
    return -1


@numba.njit(cache=True)
def saturate(st, lim, acc):
    """st[TAU] = clip(acc, ±lim) per joint; the flags (1.0 = clipped) into st[SAT]."""
    for i in range(acc.shape[0]):
        st[SAT, i] = 1.0 if abs(acc[i]) > lim[i] else 0.0
        st[TAU, i] = min(max(acc[i], -lim[i]), lim[i])
