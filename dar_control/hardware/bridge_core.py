"""The myRIO bridge's core: calibration, torque -> PWM map, and the host side
of the link (session state machine, reconnect back-off). No ROS, no port.

Used by the ``myrio_bridge`` node (through :mod:`.transport`, which owns the
serial port) and, inverted, by the myRIO emulator (``dar_sim.myrio.emulator``),
so the two ends always agree on the calibration.

Angles (DESIGN §8). Channel i (0..3) carries encoder counts c_i. The joint-
side shaft angle of the channel, positive where counts increase, is

    φ_i = 2π c_i / (counts_per_rev_i · gear_ratio_i)                 [rad]

The Magician joint angle is J_i = encoder_sign_i · φ_i + zero_offset_i, and
convention A follows from the Magician linkage (``joint_mapping: magician``),
per arm (a, b) = (1, 2), (3, 4), channels (2k, 2k+1) = (J2, J3):

    q_a = π/2 − J_a,    q_a + q_b = J_b

(``direct``: q = J). Overall q = T φ + c with T = A·diag(sign). Torques map
by virtual work: τ_φ = Tᵀ τ_q (channel torque at the joint shaft, positive in
the count direction), rates by φ̇ = T⁻¹ q̇.

Torque -> PWM (the paper's PWM -> speed -> torque blocks, Sec. 6.2; a DC
motor at duty d and shaft rate ω gives τ = K (d − k_b ω)), per channel:

    τ_m = τ_φ + f · sat(ω / ω_f)                 (Coulomb friction feed-forward)
    x   = τ_m / K + k_b ω                        (stall torque K at 100 %, back-EMF)
    d   = x + d_0 · sat(x / w)                   (deadband d_0, blended over |x| < w)
    duty = round(10000 · pwm_sign · clip(d, ±duty_limit))

:meth:`TorquePwmMap.torque` is the exact inverse (used by the emulator as its
motor model and by the bridge to report the torque actually commanded).
Calibration procedure: docs/hardware_bringup.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import Any, Mapping

import numba
import numpy as np

from .. import validate as v
from ..errors import ConfigError, DomainError

N = 4
DUTY_SCALE = 10_000
MAPPINGS = ("magician", "direct")
NODE_NAME = "myrio_bridge"


def _vec(name: str, value: Any, *, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False) -> np.ndarray:
    a = v.finite_array(name, value, (N,)).copy()
    for i, x in enumerate(a):
        v.in_range(f"{name}[{i}]", x, lo, hi, lo_open=lo_open)
    a.flags.writeable = False
    return a


def _freeze(obj: object, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


# ------------------------------------------------- torque map kernels
# The 1 kHz path of the bridge (a command per effort) and of the emulator (a
# torque per tick): numba kernels over the map's arrays, ~2 us against 74 us
# for the same numpy expressions on 4 elements (timeit here). One
# implementation: TorquePwmMap.duty/torque and Actuator call these.
@numba.njit(cache=True)
def _sat1(x: float) -> float:
    return min(max(x, -1.0), 1.0)


@numba.njit(cache=True)
def _duty_kernel(tau, w, K, d0, blend, f, wf, kb, sign, limit):
    n = tau.shape[0]
    duty = np.empty(n, np.int64)
    sat = np.empty(n, np.bool_)
    for i in range(n):
        tau_m = tau[i] + f[i] * _sat1(w[i] / wf)
        x = tau_m / K[i] + kb[i] * w[i]
        d = x + d0[i] * _sat1(x / blend)
        sat[i] = abs(d) > limit[i]
        d = min(max(d, -limit[i]), limit[i])
        duty[i] = np.int64(np.rint((DUTY_SCALE * sign[i]) * d))
    return duty, sat


@numba.njit(cache=True)
def _torque_kernel(duty, w, K, d0, blend, f, wf, kb, sign):
    n = duty.shape[0]
    out = np.empty(n)
    for i in range(n):
        d = sign[i] * duty[i] * (1.0 / DUTY_SCALE)
        if abs(d) <= blend + d0[i]:
            x = d / (1.0 + d0[i] / blend)
        else:
            x = d - math.copysign(d0[i], d)
        out[i] = K[i] * (x - kb[i] * w[i]) - f[i] * _sat1(w[i] / wf)
    return out


@numba.njit(cache=True)
def _command_kernel(tau_q, qdot, torque_limit, T, T_inv, K, d0, blend, f, wf, kb, sign, limit):
    """Joint torques -> (duties, convention-A torque they produce, any limit hit)."""
    lim = np.minimum(np.maximum(tau_q, -torque_limit), torque_limit)
    rate = T_inv @ qdot
    duty, sat = _duty_kernel(T.T @ lim, rate, K, d0, blend, f, wf, kb, sign, limit)
    applied = T_inv.T @ _torque_kernel(duty.astype(np.float64), rate, K, d0, blend, f, wf, kb, sign)
    return duty, applied, sat.any() or (lim != tau_q).any()


@numba.njit(cache=True)
def _applied_kernel(duty, qdot, T_inv, K, d0, blend, f, wf, kb, sign):
    return T_inv.T @ _torque_kernel(duty, T_inv @ qdot, K, d0, blend, f, wf, kb, sign)


# ------------------------------------------------------------ calibration
@dataclass(frozen=True)
class JointCalibration:
    """Encoder counts <-> convention-A joint angles (module docstring)."""

    counts_per_rev: tuple[int, ...] = (4096, 4096, 4096, 4096)
    gear_ratio: np.ndarray = field(default_factory=lambda: np.ones(N))
    encoder_sign: np.ndarray = field(default_factory=lambda: np.array([1.0, 1.0, -1.0, -1.0]))
    zero_offset: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, math.pi]))
    joint_mapping: str = "magician"

    def __post_init__(self) -> None:
        cpr = tuple(self.counts_per_rev)
        if len(cpr) != N or any(isinstance(c, bool) or int(c) != c or c < 1 for c in cpr):
            raise ConfigError(f"calibration.counts_per_rev = {list(cpr)!r}; expected {N} integers >= 1")
        _freeze(self, "counts_per_rev", tuple(int(c) for c in cpr))
        _freeze(self, "gear_ratio", _vec("calibration.gear_ratio", self.gear_ratio, lo=0.0, lo_open=True))
        sign = _vec("calibration.encoder_sign", self.encoder_sign)
        if not np.all(np.abs(sign) == 1.0):
            raise ConfigError(f"calibration.encoder_sign = {sign.tolist()}; each must be +1 or -1")
        _freeze(self, "encoder_sign", sign)
        _freeze(self, "zero_offset", _vec("calibration.zero_offset", self.zero_offset))
        if self.joint_mapping not in MAPPINGS:
            raise ConfigError(f"calibration.joint_mapping = {self.joint_mapping!r}; allowed {list(MAPPINGS)}")
        A, b = np.eye(N), np.zeros(N)
        if self.joint_mapping == "magician":
            for a in (0, 2):  # q_a = π/2 − J_a; q_b = J_b − q_a = J_b + J_a − π/2
                A[a:a + 2, a:a + 2] = [[-1.0, 0.0], [1.0, 1.0]]
                b[a:a + 2] = [math.pi / 2, -math.pi / 2]
        T = A @ np.diag(self.encoder_sign)
        for name, val in (("T", T), ("T_inv", np.linalg.inv(T)),
                          ("c", A @ self.zero_offset + b),
                          ("rad_per_count", 2.0 * math.pi / (np.array(cpr, float) * self.gear_ratio))):
            val.flags.writeable = False
            _freeze(self, name, val)

    # angles
    def counts_to_q(self, counts: Any) -> np.ndarray:
        """Raw counts (4,) -> q [rad]."""
        c = np.asarray(counts, dtype=np.float64)
        if c.shape != (N,):
            raise DomainError(f"counts has the wrong shape; expected {N}, got {c.shape}")
        return self.T @ (c * self.rad_per_count) + self.c

    def q_to_counts(self, q: Any) -> np.ndarray:
        """q [rad] (4,) -> nearest integer counts (int64)."""
        q = v.finite_array("q", q, (N,))
        return np.rint(self.T_inv @ (q - self.c) / self.rad_per_count).astype(np.int64)

    # rates and torques
    def channel_rate(self, qdot: Any) -> np.ndarray:
        return self.T_inv @ np.asarray(qdot, dtype=np.float64)

    def channel_torque(self, tau_q: Any) -> np.ndarray:
        """τ_φ = Tᵀ τ_q: joint torques -> torques at the channels' joint shafts."""
        return self.T.T @ np.asarray(tau_q, dtype=np.float64)

    def joint_torque(self, tau_ch: Any) -> np.ndarray:
        return self.T_inv.T @ np.asarray(tau_ch, dtype=np.float64)


@dataclass(frozen=True)
class TorquePwmMap:
    """Per-channel torque <-> PWM duty (module docstring; units SI, duty as a fraction)."""

    torque_per_duty: np.ndarray = field(default_factory=lambda: np.full(N, 6.0))   # K [N m at 100 %]
    deadband: np.ndarray = field(default_factory=lambda: np.full(N, 0.03))         # d_0 [fraction]
    deadband_blend: float = 0.005                                                   # w [fraction]
    friction_offset: np.ndarray = field(default_factory=lambda: np.zeros(N))       # f [N m]
    friction_velocity_band: float = 0.05                                            # ω_f [rad/s]
    back_emf: np.ndarray = field(default_factory=lambda: np.zeros(N))              # k_b [1/(rad/s)]
    pwm_sign: np.ndarray = field(default_factory=lambda: np.ones(N))
    duty_limit: np.ndarray = field(default_factory=lambda: np.ones(N))             # [fraction]

    def __post_init__(self) -> None:
        p = "torque_map."
        _freeze(self, "torque_per_duty", _vec(p + "torque_per_duty", self.torque_per_duty, lo=0.0, lo_open=True))
        _freeze(self, "deadband", _vec(p + "deadband", self.deadband, lo=0.0, hi=0.5))
        _freeze(self, "deadband_blend", v.in_range(p + "deadband_blend", self.deadband_blend, 0.0, 0.5, lo_open=True))
        _freeze(self, "friction_offset", _vec(p + "friction_offset", self.friction_offset, lo=0.0))
        _freeze(self, "friction_velocity_band", v.positive(p + "friction_velocity_band", self.friction_velocity_band))
        _freeze(self, "back_emf", _vec(p + "back_emf", self.back_emf, lo=0.0))
        sign = _vec(p + "pwm_sign", self.pwm_sign)
        if not np.all(np.abs(sign) == 1.0):
            raise ConfigError(f"{p}pwm_sign = {sign.tolist()}; each must be +1 or -1")
        _freeze(self, "pwm_sign", sign)
        _freeze(self, "duty_limit", _vec(p + "duty_limit", self.duty_limit, lo=0.0, hi=1.0, lo_open=True))

    def duty(self, tau_ch: Any, rate_ch: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Channel torques [N m] (and shaft rates [rad/s]) -> (duties in 1/100 %
        as int64, saturated flags). Raises DomainError on non-finite input."""
        tau = v.finite_array("tau_ch", tau_ch, (N,))
        w = np.zeros(N) if rate_ch is None else v.finite_array("rate_ch", rate_ch, (N,))
        return self._duty(tau, w)

    def _duty(self, tau: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _duty_kernel(tau, w, *self.kernel_args, self.duty_limit)

    def torque(self, duty: Any, rate_ch: Any = None) -> np.ndarray:
        """Inverse of :meth:`duty` (without the clipping): duties [1/100 %] -> τ_φ [N m]."""
        w = np.zeros(N) if rate_ch is None else np.asarray(rate_ch, dtype=np.float64)
        return _torque_kernel(np.asarray(duty, dtype=np.float64), w, *self.kernel_args)

    @property
    def kernel_args(self) -> tuple:
        """(K, d_0, w, f, ω_f, k_b, pwm_sign): the map as the kernels take it."""
        return (self.torque_per_duty, self.deadband, float(self.deadband_blend), self.friction_offset,
                float(self.friction_velocity_band), self.back_emf, self.pwm_sign)


def _checked(name: str, value: Any) -> np.ndarray:
    """finite_array's check with a fast path for the 1 kHz loop (same errors)."""
    a = np.asarray(value, dtype=np.float64)
    if a.shape == (N,) and np.isfinite(a).all():
        return a
    return v.finite_array(name, value, (N,))


@dataclass(frozen=True)
class Actuation:
    duties: tuple[int, int, int, int]
    applied: np.ndarray          # convention-A torque the duties produce (model) [N m]
    saturated: bool              # torque limit or duty limit hit


@dataclass(frozen=True)
class Actuator:
    """Joint torque limit (convention A) + calibration + torque map."""

    calibration: JointCalibration = field(default_factory=JointCalibration)
    torque_map: TorquePwmMap = field(default_factory=TorquePwmMap)
    torque_limit: np.ndarray = field(default_factory=lambda: np.full(N, 5.0))

    def __post_init__(self) -> None:
        _freeze(self, "torque_limit", _vec("torque_limit", self.torque_limit, lo=0.0))

    def command(self, tau_q: Any, qdot: Any = None) -> Actuation:
        """Torque command (4,) [N m] and joint rates -> duties. DomainError on NaN/shape."""
        tau = _checked("tau_q", tau_q)
        rate = np.zeros(N) if qdot is None else _checked("qdot", qdot)
        cal, tmap = self.calibration, self.torque_map
        duty, applied, sat = _command_kernel(tau, rate, self.torque_limit, cal.T, cal.T_inv, *tmap.kernel_args,
                                             tmap.duty_limit)
        return Actuation(tuple(duty.tolist()), applied, bool(sat))  # type: ignore[arg-type]

    def warm_up(self) -> "Actuator":
        """Load the kernels now (numba compiles or reads its cache on first
        call), not at the first 1 kHz command."""
        self.applied(self.command(np.zeros(N), np.zeros(N)).duties, np.zeros(N))
        return self

    def applied(self, duties: Any, qdot: Any = None) -> np.ndarray:
        """Duties -> the convention-A torque they produce (the emulator's motors)."""
        rate = np.zeros(N) if qdot is None else np.asarray(qdot, dtype=np.float64)
        return _applied_kernel(np.asarray(duties, dtype=np.float64), rate, self.calibration.T_inv,
                               *self.torque_map.kernel_args)


# ----------------------------------------------------- hardware.yaml loading
def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, val in d.items():
        if isinstance(val, Mapping):
            out.update(_flatten(val, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = val
    return out


#: free-text calibration metadata, kept in the file and ignored by the maps
CALIBRATION_METADATA = ("calibrated_on",)


def _dataclass_kwargs(cls: type, flat: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    names = {f.name for f in fields(cls)}
    mine = {k[len(prefix):]: val for k, val in flat.items()
            if k.startswith(prefix) and k[len(prefix):] not in CALIBRATION_METADATA}
    unknown = sorted(set(mine) - names)
    if unknown:
        raise ConfigError(f"unknown parameter(s) {[prefix + u for u in unknown]}; "
                          f"allowed {sorted(prefix + n for n in names)}")
    return mine


def actuator_from_params(flat: Mapping[str, Any]) -> Actuator:
    """Build the :class:`Actuator` from flat (dotted) parameter names:
    ``calibration.*``, ``torque_map.*``, ``torque_limit``; other keys ignored."""
    cal = JointCalibration(**_dataclass_kwargs(JointCalibration, flat, "calibration."))
    tmap = TorquePwmMap(**_dataclass_kwargs(TorquePwmMap, flat, "torque_map."))
    kw = {"torque_limit": flat["torque_limit"]} if "torque_limit" in flat else {}
    return Actuator(cal, tmap, **kw)


def load_hardware_yaml(path: Any = None, node: str = NODE_NAME) -> dict[str, Any]:
    """Flat ``{dotted name: value}`` of ``node``'s ``ros__parameters`` in a
    ROS parameter file (default: the packaged config/hardware.yaml)."""
    from ..params import config_dir, load_yaml
    p = config_dir() / "hardware.yaml" if path is None else path
    data = load_yaml(p)
    try:
        params = data[node]["ros__parameters"]
    except (KeyError, TypeError):
        raise ConfigError(f"hardware file {p} has no '{node}: ros__parameters:' section") from None
    return _flatten(params)


# ------------------------------------------------------------ link policies
class LinkState(IntEnum):
    """Bridge link state (published in /dar/bridge_status ``state``)."""
    DISCONNECTED = 0  #: no port (absent, unplugged, failed to open); retrying with back-off
    CONNECTED = 1     #: port open: handshaking, or configured with outputs disabled
    ACTIVE = 2        #: configured, state fresh, enabled, commands fresh: driving the motors


class Backoff:
    """Exponential reconnect delay: ``initial_s``, ×``factor`` per failure, at
    most ``max_s``; :meth:`reset` after a successful handshake."""

    def __init__(self, initial_s: float = 0.05, max_s: float = 2.0, factor: float = 2.0):
        self.initial_s = v.positive("initial_s", initial_s)
        self.max_s = v.in_range("max_s", max_s, self.initial_s, None)
        self.factor = v.in_range("factor", factor, 1.0, None)
        self.reset()

    def reset(self) -> None:
        self.failures = 0

    def next_delay(self) -> float:
        """The delay before the next attempt; counts one more failure."""
        d = min(self.max_s, self.initial_s * self.factor ** min(self.failures, 64))
        self.failures += 1
        return d


class ClockSync:
    """Map the myRIO clock (unwrapped µs) to host time [ns].

    The offset host − device tends to its running minimum (the sample that
    waited least in buffers), allowed to grow by ``drift_ppm`` of the elapsed
    device time so a slowly drifting clock is followed. A smaller offset is
    slewed in at ``slew`` of the elapsed device time, never stepped: stamp
    differences stay within [1 − slew, 1 + drift] of the device's, and
    stamps never go backwards. (Stepping to each new minimum made the bridge's
    stamps jump back by up to 7 ms once a sample came through faster than the
    first ones: the controller rejected those states and its dt jumped.)
    Until the first correction is slewed in, a stamp may lie later than the
    receive time by the first samples' extra delay.
    """

    def __init__(self, drift_ppm: float = 200.0, slew: float = 0.01):
        self.drift = v.in_range("drift_ppm", drift_ppm, 0.0, 1e5) * 1e-6
        self.slew = v.in_range("slew", slew, 0.0, 0.5, lo_open=True)
        self.reset()

    def reset(self) -> None:
        self.offset_ns: float | None = None
        self._last_dev_ns = 0

    def update(self, device_us: int, host_ns: int) -> int:
        dev_ns = int(device_us) * 1000
        cand = host_ns - dev_ns
        if self.offset_ns is None:
            self.offset_ns = cand
        else:
            elapsed = max(dev_ns - self._last_dev_ns, 0)
            self.offset_ns = min(self.offset_ns + self.drift * elapsed, max(cand, self.offset_ns - self.slew * elapsed))
        self._last_dev_ns = dev_ns
        return int(dev_ns + self.offset_ns)


BRIDGE_STATUS_FIELDS: tuple[str, ...] = (
    "stamp",              # ROS time of the snapshot [s]
    "state",              # LinkState: 0 disconnected, 1 connected, 2 active
    "configured",         # 1 after an accepted HELLO_ACK
    "stale",              # 1: no fresh STATE for stale_ms (joint_states not published)
    "enabled",            # the `enabled` parameter
    "estop",              # the `estop` parameter
    "device_status",      # StatusFlags of the last STATE
    "link_quality",       # good frames / (good + lost + CRC errors) over the window, 0 when stale
    "state_rate_hz",      # STATE frames received per second (window)
    "command_rate_hz",    # COMMAND frames sent per second (window)
    "rtt_us_p50",         # COMMAND -> STATE acknowledging it (last_cmd_seq) [µs] (window)
    "rtt_us_p99",
    "rtt_us_max",
    "crc_errors",         # host receiver, cumulative since start
    "resyncs",
    "bytes_discarded",
    "seq_lost",           # myRIO frames missing by SEQ
    "device_crc_errors",  # from the myRIO's HEARTBEAT
    "device_seq_lost",    # host frames the myRIO missed
    "nacks",
    "watchdog_trips",     # rising edges of the myRIO's WATCHDOG latch
    "stale_events",
    "reconnects",         # port (re)opened
    "handshakes",         # accepted HELLO_ACKs
    "saturated_commands",
    "rejected_efforts",   # /dar/effort_applied messages refused (node)
)
