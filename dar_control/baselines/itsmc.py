"""``itsmc``: the integer-order counterpart of schemes 1 and 2 (α = 1), run
through AIFO-FTSMC's own compiled tick.

Why not ``ControllerConfig(alpha=1)``: the config takes α in (0, 1) open, and
the SOE banks behind D^α and D^{1−α} cannot take the orders 1 and 0 (their
kernel t^{−r}/Γ(1−r) vanishes at r = 1, 1/Γ(0) = 0, and is the constant 1 at
r = 0, which a sum of decaying exponentials does not fit). What the L1
scheme becomes at those orders is exact and tiny, so :class:`IntegerOrderBank`
supplies it through the banks' ``kernel_arrays`` protocol and the tick
(:func:`dar_control.controllers._tick`) is unchanged:

- order 1 (D^α e at α = 1): the L1 last-interval weight τ^{−1}/Γ(1) = 1/τ,
  no history: D¹e_k = (e_k − e_{k−1})/τ, the backward difference;
- order 0 (D^{1−α} at α = 1): the L1 history with a kernel 1 that never
  decays: D⁰x_k = x_k − x_0 (Caputo's D⁰ x = I¹ ẋ), so D^{2−α}w = ẇ − ẇ(0)
  and D^{2−α}s = ṡ − ṡ(0) (zero offsets on a run that starts on the path).

So the control law is eq. 22/36 (52/53) with D^α = d/dt, D^{2−α} = d/dt: for
scheme 2, ṡ = ė + β e + γ e^ζ2 and T = M{q̈_d − d/dt[β e + γ e^ζ2 + β s +
K sat(s/ε)]} + C q̇ + G − Û, with Û updated by the same reading of eq. 54.
test/test_baselines.py checks one tick against that formula written out by
hand and the continuity α → 1 of AIFO-FTSMC.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..controllers import AifoFtsmc, ControllerConfig
from ..errors import ConfigError
from ..fractional import FractionalIntegralBank
from ..model import DualArmModel
from ..params import N_JOINTS


class IntegerOrderBank:
    """The L1 operator of order 1 or 0 in the ``kernel_arrays`` form of
    :class:`~dar_control.fractional.CaputoBank`: ``(Y, E, B, prev)`` for
    :func:`~dar_control._soe.caputo_tick` (``Y = E*Y + B*(x − prev)``,
    output the row sums)."""

    def __init__(self, order: int, channels: int):
        if order not in (0, 1):
            raise ConfigError(f"order = {order!r} is out of range; allowed 0 or 1")
        self.order = order
        self._Y = np.zeros((channels, 1))
        self._E = np.full((channels, 1), 0.0 if order == 1 else 1.0)   # order 0: the history never decays
        self._B = np.ones((channels, 1))
        self._prev = np.zeros(channels)

    def kernel_arrays(self, dt: float, first: bool):
        if first:
            self._Y.fill(0.0)
        if self.order == 1 and dt > 0.0:
            self._B.fill(1.0 / dt)
        return self._Y, self._E, self._B, self._prev

    def reset(self) -> None:
        self._Y.fill(0.0)


@dataclass(frozen=True)
class ItsmcConfig(ControllerConfig):
    """A :class:`~dar_control.controllers.ControllerConfig` with α = 1 exactly.

    Every other field is checked by the parent's rules (its α check is given
    a stand-in order, then α is put back to 1)."""

    alpha: float = 1.0

    def __post_init__(self) -> None:
        if self.alpha != 1.0:
            raise ConfigError(f"itsmc: alpha = {self.alpha!r} is out of range; allowed exactly 1 "
                              "(AIFO-FTSMC takes alpha in (0, 1))")
        object.__setattr__(self, "alpha", 0.5)
        try:
            super().__post_init__()
        finally:
            object.__setattr__(self, "alpha", 1.0)

    @property
    def name(self) -> str:
        return "itsmc"

    def stand_in(self) -> ControllerConfig:
        """The same config at a stand-in α (0.5) that AifoFtsmc can build."""
        return ControllerConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(ControllerConfig)}
                                | {"alpha": 0.5})


class Itsmc(AifoFtsmc):
    """AIFO-FTSMC's tick with the operators of integer order (module docstring)."""

    def __init__(self, model: DualArmModel, config: ItsmcConfig):
        if not isinstance(config, ItsmcConfig):
            raise ConfigError(f"Itsmc needs an ItsmcConfig, got {type(config).__name__}")
        super().__init__(model, config.stand_in())
        self.config = config
        self._bank_e = IntegerOrderBank(1, N_JOINTS)
        self._bank_w = IntegerOrderBank(0, 2 * N_JOINTS)
        if self._bank_i is not None:      # literal_integral: I^{2-α} s = I¹ s, a trapezoid integral
            self._bank_i = FractionalIntegralBank(np.ones(N_JOINTS), config.dt, horizon=config.horizon)
        self.reset()

    def warm_up(self) -> None:
        twin = Itsmc(self.model, self.config)
        q0, z = np.array(self.model.robot.q0, dtype=float), np.zeros(N_JOINTS)
        for dt in (0.0, self.config.dt, 0.9 * self.config.dt):
            twin.step(q0, z, q0, z, z, dt)
