"""Actuator faults, eq. 12 and 16 of Tuan & Ha (2024), and a small fault library.

A fault on motor i adds eta_i(t) * phi_i to the commanded torque::

    T_applied,i = T_i + eta_i(t - t_f) phi_i(q, q_dot, T)            (eq. 12)
    eta_i = 0 for t < t_f,  1 - exp(-a_i (t - t_f)) for t >= t_f      (eq. 16)

``a_i`` is the evolution rate: small for an incipient fault, large for an
abrupt one (``rate = inf`` is a step). The kinds:

``paper_phi1``
    eq. 63, phi = kappa (15 sin(q1 q2) + 2 cos(q1_dot q2) + 8 cos(q1_dot q2_dot)).
    The paper's scale 1e3 belongs to another unit system; kappa [N m] is a
    parameter (0.01 by default, 1 a stress case).
``loss_of_effectiveness``
    phi = -loss * T_i (eq. 64 with loss = 0.8: the motor keeps 20 %).
``bias``
    phi = bias [N m], a constant offset.
``stuck``
    the motor holds the torque it had at the onset: phi = T_stuck - T_i
    (with an infinite rate the applied torque freezes at once).
``drift``
    phi = slope (t - t_f) [N m/s · s]: an offset growing without bound until
    ``until`` (an incipient bias, e.g. a drifting current sensor).
``locked``
    lock-in-place: a jammed gear or a brake holds the joint where it was at
    the onset, T_applied = stiffness (q_lock - q) - damping q_dot replaces the
    motor's torque (phi = that - T_i). The defaults (200 N m/rad,
    5 N m s/rad) make a stiff, well-damped brake on these inertias at 1 ms.
    ``stuck`` is the other reading of a stuck motor (its torque frozen): on a
    gravity-loaded joint nothing then holds the link, whatever the law.

Each kind takes only its own parameters (kappa, loss, bias, slope, stiffness
and damping); giving
another kind's is an error, not silently ignored. A fault that asks more
torque than the limit can give (phi1 with kappa = 1 N m reaches 25 N m, a
bias or a drift beyond the limit) is legal; :func:`torque_demand_warnings`
says so (``dar-sim`` prints it).

The injector works on sampled signals (zero-order hold), like the fault
injector node between the controller and the plant or the myRIO bridge.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numba
import numpy as np
import yaml

from dar_control import validate as v
from dar_control.errors import ConfigError
from dar_control.params import N_JOINTS

KINDS = ("paper_phi1", "loss_of_effectiveness", "bias", "stuck", "drift", "locked")
#: the parameters each kind takes beside kind, joint, onset, rate, until
_OWN = {"paper_phi1": ("kappa",), "loss_of_effectiveness": ("loss",), "bias": ("bias",), "stuck": (),
        "drift": ("slope",), "locked": ("stiffness", "damping")}
_KIND_PARAMS = {"kappa", "loss", "bias", "slope", "stiffness", "damping"}
#: max |phi| of eq. 63 per unit kappa: 15 + 2 + 8
PHI1_BOUND = 25.0


@dataclass(frozen=True)
class Fault:
    """One actuator fault. ``joint`` is 1-based (motor 1..4), as in the paper."""

    kind: str
    joint: int
    onset: float                 # t_f [s]
    rate: float = math.inf       # a_i [1/s]; inf = abrupt step
    kappa: float = 0.01          # paper_phi1 scale [N m]
    loss: float = 0.8            # loss_of_effectiveness fraction [0, 1]
    bias: float = 0.0            # bias [N m]
    until: float = math.inf      # the fault clears at this time [s]
    slope: float = 0.0           # drift rate [N m/s], [-100, 100]
    stiffness: float = 200.0     # locked: brake stiffness [N m/rad], (0, 1e4]
    damping: float = 5.0         # locked: brake damping [N m s/rad], [0, 100]

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"fault kind {self.kind!r} is unknown; allowed {list(KINDS)}")
        if isinstance(self.joint, bool) or int(self.joint) != self.joint or not 1 <= int(self.joint) <= N_JOINTS:
            raise ConfigError(f"fault joint = {self.joint!r} is out of range; allowed 1..{N_JOINTS}")
        object.__setattr__(self, "joint", int(self.joint))
        object.__setattr__(self, "onset", v.in_range("fault onset", self.onset, 0.0, None))
        rate = float(self.rate)
        if not (rate > 0 or math.isinf(rate)) or math.isnan(rate):
            if rate != 0.0:
                raise ConfigError(f"fault rate = {self.rate!r} is out of range; allowed [0, inf]")
        object.__setattr__(self, "rate", rate)
        object.__setattr__(self, "kappa", v.in_range("fault kappa", self.kappa))
        object.__setattr__(self, "loss", v.in_range("fault loss", self.loss, 0.0, 1.0))
        object.__setattr__(self, "bias", v.in_range("fault bias", self.bias, -100.0, 100.0))
        object.__setattr__(self, "slope", v.in_range("fault slope", self.slope, -100.0, 100.0))
        object.__setattr__(self, "stiffness", v.in_range("fault stiffness", self.stiffness, 0.0, 1e4, lo_open=True))
        object.__setattr__(self, "damping", v.in_range("fault damping", self.damping, 0.0, 100.0))
        until = float(self.until)
        if math.isnan(until) or until <= self.onset:
            raise ConfigError(f"fault until = {self.until!r} must be after its onset {self.onset}")
        object.__setattr__(self, "until", until)

    def evolution(self, t: float) -> float:
        """eta_i(t - t_f) of eq. 16, in [0, 1]."""
        if t < self.onset or t >= self.until:
            return 0.0
        if math.isinf(self.rate):
            return 1.0
        return 1.0 - math.exp(-self.rate * (t - self.onset))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Fault":
        if not isinstance(d, Mapping):
            raise ConfigError(f"a fault must be a mapping, got {d!r}")
        names = {"kind", "joint", "onset", "rate", "until"} | _KIND_PARAMS
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"fault {dict(d)} has unknown key(s) {unknown}; allowed {sorted(names)}")
        if "kind" not in d or "joint" not in d or "onset" not in d:
            raise ConfigError(f"fault {dict(d)} needs kind, joint and onset")
        own = _OWN.get(d["kind"], ())
        foreign = sorted((set(d) & _KIND_PARAMS) - set(own))
        if d["kind"] in _OWN and foreign:
            raise ConfigError(f"fault {dict(d)}: kind {d['kind']!r} does not take {foreign}; its parameters: "
                              f"{list(own) or 'none'}")
        return cls(**{k: (math.inf if isinstance(val, str) and val.lower() in ("inf", ".inf") else val)
                      for k, val in d.items()})


_KIND_CODE = {k: i for i, k in enumerate(KINDS)}
# columns of the packed fault table
_F_KIND, _F_JOINT, _F_ONSET, _F_RATE, _F_KAPPA, _F_LOSS, _F_BIAS, _F_UNTIL, _F_SLOPE, _F_STIFF, _F_DAMP = range(11)


class FaultInjector:
    """Applies a list of :class:`Fault` to sampled torque commands.

    ``apply`` is the only mutator (a ``stuck`` fault remembers the torque at
    its onset); ``reset`` forgets it. ``enabled`` switches every fault off
    without forgetting the list (the fault injector node's runtime switch).
    The faults are packed into one table for a compiled kernel.
    """

    def __init__(self, faults=(), enabled: bool = True):
        self.faults = tuple(faults)
        self.enabled = bool(enabled)
        self._table = np.array([[_KIND_CODE[f.kind], f.joint - 1, f.onset, f.rate, f.kappa, f.loss, f.bias,
                                 f.until, f.slope, f.stiffness, f.damping] for f in self.faults],
                               dtype=float).reshape(-1, 11)
        self._held = np.full(len(self.faults), np.nan)
        self._applied = np.zeros(N_JOINTS)
        self._added = np.zeros(N_JOINTS)
        self._first_onset = min((f.onset for f in self.faults), default=math.inf)

    def reset(self) -> None:
        self._held.fill(np.nan)

    def warm_up(self) -> None:
        """Load (or compile) the fault kernel now, on scratch arrays. Without
        it the first call after the first onset loads it: a 289 ms stall of
        the realtime fault injector measured right at the paper's fault."""
        z = np.zeros(N_JOINTS)
        _apply(self._table, self._held.copy(), math.inf, z, z, z, np.zeros(N_JOINTS), np.zeros(N_JOINTS))

    def apply(self, t: float, q, qdot, torque) -> tuple[np.ndarray, np.ndarray]:
        """Return (applied torque, injected eta*phi), both (4,) [N m].

        The returned arrays belong to the injector and are overwritten by the
        next call.
        """
        nd = np.ndarray
        if not (type(q) is nd and type(qdot) is nd and type(torque) is nd
                and q.shape == qdot.shape == torque.shape == _SHAPE and q.dtype == qdot.dtype == torque.dtype == _F8):
            q, qdot, torque = (v.finite_array(n, x, (N_JOINTS,)) for n, x in
                               (("q", q), ("qdot", qdot), ("torque", torque)))
        if not self.enabled or t < self._first_onset:
            self._applied[:] = torque
            self._added.fill(0.0)
        else:
            _apply(self._table, self._held, float(t), q, qdot, torque, self._applied, self._added)
        return self._applied, self._added


_SHAPE = (N_JOINTS,)
_F8 = np.dtype(np.float64)


@numba.njit(cache=True)
def _apply(table, held, t, q, qdot, torque, applied, added):
    for i in range(added.shape[0]):
        added[i] = 0.0
    for k in range(table.shape[0]):
        kind = int(table[k, _F_KIND])
        i = int(table[k, _F_JOINT])
        onset, rate, until = table[k, _F_ONSET], table[k, _F_RATE], table[k, _F_UNTIL]
        if kind == 3 and t >= onset and math.isnan(held[k]):
            held[k] = torque[i]          # stuck: the torque at the onset
        elif kind == 5 and t >= onset and math.isnan(held[k]):
            held[k] = q[i]               # locked: the position at the onset
        if t < onset or t >= until:
            continue
        eta = 1.0 if math.isinf(rate) else 1.0 - math.exp(-rate * (t - onset))   # eq. 16
        if kind == 0:      # paper_phi1, eq. 63
            phi = table[k, _F_KAPPA] * (15.0 * math.sin(q[0] * q[1]) + 2.0 * math.cos(qdot[0] * q[1])
                                        + 8.0 * math.cos(qdot[0] * qdot[1]))
        elif kind == 1:    # loss of effectiveness, eq. 64
            phi = -table[k, _F_LOSS] * torque[i]
        elif kind == 2:    # bias
            phi = table[k, _F_BIAS]
        elif kind == 3:    # stuck
            phi = held[k] - torque[i]
        elif kind == 4:    # drift
            phi = table[k, _F_SLOPE] * (t - onset)
        else:              # locked: the brake's torque replaces the motor's
            phi = table[k, _F_STIFF] * (held[k] - q[i]) - table[k, _F_DAMP] * qdot[i] - torque[i]
        added[i] += eta * phi
    for i in range(added.shape[0]):
        applied[i] = torque[i] + added[i]


def load_faults(spec: str | Path | Iterable[Mapping] | None, *, kappa: float | None = None,
                scenario: Mapping | None = None) -> tuple[Fault, ...]:
    """Faults from ``'paper'`` (the scenario's list), ``'none'``, a YAML file or a list.

    A YAML file holds either a list of faults or a mapping with a ``faults:``
    list. ``kappa`` overrides the scale of every ``paper_phi1`` fault.
    """
    if spec is None or spec == "paper":
        if scenario is None:
            from dar_control.params import load_yaml

            scenario = load_yaml()
        items = scenario.get("faults", [])
    elif spec == "none":
        items = []
    elif isinstance(spec, (str, Path)):
        p = Path(spec)
        try:
            data = yaml.safe_load(p.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"--faults {p}: cannot read it ({exc.strerror}); allowed: paper, none or a YAML file") from None
        items = data.get("faults", []) if isinstance(data, Mapping) else data
    else:
        items = list(spec)
    if items is None:
        items = []
    if not isinstance(items, list):
        raise ConfigError(f"faults must be a list of mappings, got {type(items).__name__}")
    faults = [Fault.from_dict(d) for d in items]
    if kappa is not None:
        faults = [Fault(**{**f.__dict__, "kappa": kappa}) if f.kind == "paper_phi1" else f for f in faults]
    return tuple(faults)


def torque_demand_warnings(faults: Iterable[Fault], torque_limit) -> list[str]:
    """One line per fault whose injected torque can exceed what the motor's
    limit [N m] can cancel: the controller cannot compensate it, whatever its
    law (paper_phi1: max |phi| = 25 kappa; bias: |bias|; drift: |slope| times
    its duration). Loss of effectiveness and stuck motors scale with the
    command and get no line."""
    lim = v.finite_array("torque_limit", torque_limit, (N_JOINTS,))
    out = []
    for f in faults:
        L = float(lim[f.joint - 1])
        if f.kind == "paper_phi1":
            need, what = PHI1_BOUND * f.kappa, f"up to {PHI1_BOUND:g} kappa = {PHI1_BOUND * f.kappa:g} N m"
        elif f.kind == "bias":
            need, what = abs(f.bias), f"{f.bias:g} N m"
        elif f.kind == "drift":
            need = abs(f.slope) * (f.until - f.onset)
            what = (f"{abs(f.slope):g} N m/s for {f.until - f.onset:g} s = {need:g} N m" if math.isfinite(need)
                    else f"{f.slope:g} N m/s without end")
        else:
            continue
        if need > L:
            out.append(f"fault {f.kind} on motor {f.joint} (onset {f.onset:g} s) injects {what}, more than the "
                       f"{L:g} N m torque limit of that joint can cancel: expect saturation and a lasting error")
    return out
