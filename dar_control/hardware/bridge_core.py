"""The myRIO bridge's core: calibration, torque -> PWM map, and the host side
of the link (session state machine, reconnect back-off). No ROS, no port.

Used by the ``myrio_bridge`` node (through :mod:`.transport`, which owns the
serial port) and, inverted, by the myRIO emulator (``dar_sim.myrio_emulator``),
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


def _sat(x: np.ndarray) -> np.ndarray:
    return np.clip(x, -1.0, 1.0)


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
        tau_m = tau + self.friction_offset * _sat(w / self.friction_velocity_band)
        x = tau_m / self.torque_per_duty + self.back_emf * w
        d = x + self.deadband * _sat(x / self.deadband_blend)
        sat = np.abs(d) > self.duty_limit
        d = np.clip(d, -self.duty_limit, self.duty_limit)
        return np.rint(DUTY_SCALE * self.pwm_sign * d).astype(np.int64), sat

    def torque(self, duty: Any, rate_ch: Any = None) -> np.ndarray:
        """Inverse of :meth:`duty` (without the clipping): duties [1/100 %] -> τ_φ [N m]."""
        d = self.pwm_sign * np.asarray(duty, dtype=np.float64) / DUTY_SCALE
        w = np.zeros(N) if rate_ch is None else np.asarray(rate_ch, dtype=np.float64)
        knee = self.deadband_blend + self.deadband
        inner = np.abs(d) <= knee
        x = np.where(inner, d / (1.0 + self.deadband / self.deadband_blend), d - np.sign(d) * self.deadband)
        tau_m = self.torque_per_duty * (x - self.back_emf * w)
        return tau_m - self.friction_offset * _sat(w / self.friction_velocity_band)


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
        tau = v.finite_array("tau_q", tau_q, (N,))
        lim = np.clip(tau, -self.torque_limit, self.torque_limit)
        rate = None if qdot is None else self.calibration.channel_rate(v.finite_array("qdot", qdot, (N,)))
        duty, sat = self.torque_map.duty(self.calibration.channel_torque(lim), rate)
        applied = self.calibration.joint_torque(self.torque_map.torque(duty, rate))
        return Actuation(tuple(int(x) for x in duty), applied,  # type: ignore[arg-type]
                         bool(np.any(sat) or np.any(lim != tau)))

    def applied(self, duties: Any, qdot: Any = None) -> np.ndarray:
        """Duties -> the convention-A torque they produce (the emulator's motors)."""
        rate = None if qdot is None else self.calibration.channel_rate(qdot)
        return self.calibration.joint_torque(self.torque_map.torque(duties, rate))


# ----------------------------------------------------- hardware.yaml loading
def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, val in d.items():
        if isinstance(val, Mapping):
            out.update(_flatten(val, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = val
    return out


def _dataclass_kwargs(cls: type, flat: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    names = {f.name for f in fields(cls)}
    mine = {k[len(prefix):]: val for k, val in flat.items() if k.startswith(prefix)}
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
    import yaml  # local: a dependency of the package, not of the codec
    from ..params import config_dir
    p = config_dir() / "hardware.yaml" if path is None else path
    try:
        with open(p, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise ConfigError(f"cannot read hardware file {p}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"hardware file {p} is not valid YAML: {exc}") from None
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

    The offset host − device is tracked as its running minimum (the sample
    that waited least in buffers), allowed to grow by ``drift_ppm`` of the
    elapsed device time so a slowly drifting clock is followed. Stamps are
    jitter-free and never later than the receive time.
    """

    def __init__(self, drift_ppm: float = 200.0):
        self.drift = v.in_range("drift_ppm", drift_ppm, 0.0, 1e5) * 1e-6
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
            self.offset_ns = min(self.offset_ns + self.drift * max(dev_ns - self._last_dev_ns, 0), cand)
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


# ------------------------------------------------------------ host session
from collections import deque  # noqa: E402  (kept beside its only user)

from ..filters import LowPass, VelocityEstimator  # noqa: E402
from . import protocol as P  # noqa: E402

_MS = 1_000_000  # ns per ms


@dataclass(frozen=True)
class SessionConfig:
    """Timing of the host side (docs/myrio_protocol.md §5); times in ms."""

    link: P.LinkConfig = field(default_factory=P.LinkConfig)   # requested in HELLO
    stale_ms: float = P.DEFAULT_STALE_MS
    link_timeout_ms: float = P.DEFAULT_LINK_TIMEOUT_MS
    handshake_timeout_ms: float = 2000.0
    hello_retry_ms: float = P.HELLO_RETRY_MS
    command_timeout_ms: float = 50.0       # an effort older than this is stale: outputs disabled
    keepalive_ms: float = 10.0             # re-send the command at least this often while driving
    idle_command_ms: float = 20.0          # disable commands this often while not driving
    heartbeat_ms: float = P.HEARTBEAT_PERIOD_MS
    position_cutoff_hz: float = 0.0        # 0: no low-pass on q
    velocity_cutoff_hz: float = 50.0       # 0: raw backward difference
    rearm_after_watchdog: bool = True      # clear a WATCHDOG latch by itself while enabled

    def __post_init__(self) -> None:
        if not isinstance(self.link, P.LinkConfig):
            raise ConfigError(f"link must be a LinkConfig, got {type(self.link).__name__}")
        for f in fields(self):
            if f.name.endswith("_ms"):
                v.positive(f.name, getattr(self, f.name))
        for name in ("position_cutoff_hz", "velocity_cutoff_hz"):
            v.in_range(name, getattr(self, name), 0.0, None)
        if self.stale_ms >= self.link_timeout_ms:
            raise ConfigError(f"stale_ms = {self.stale_ms} must be below link_timeout_ms = {self.link_timeout_ms}")


@dataclass(frozen=True)
class JointSample:
    """One fresh STATE, calibrated and filtered."""

    stamp_ns: int                  # sample time on the host clock the session was fed (ClockSync)
    rx_ns: int                     # receive time, same clock
    device_us: int                 # unwrapped myRIO time
    counts: tuple[int, ...]
    position: np.ndarray           # q [rad] (low-passed if position_cutoff_hz > 0)
    velocity: np.ndarray           # q̇ [rad/s] (estimated)
    effort: np.ndarray             # torque being applied per the last command [N m], 0 when disabled
    status: int


class HostSession:
    """Host end of the protocol as a pure state machine.

    The transport calls :meth:`opened`, :meth:`receive` (bytes read),
    :meth:`idle` (a read timed out: flush the decoder), :meth:`closed`; the
    node calls :meth:`set_torque`, :meth:`set_enabled`, :meth:`set_estop`.
    Every call takes the current time ``now`` [ns, monotonic] and may queue
    frames; :meth:`take_output` hands them to the writer. Fresh STATE frames
    reach ``on_sample(JointSample)``; state changes reach ``on_event(level, text)``.
    ``reopen_requested`` asks the transport to close the port (the handshake
    failed or was refused) and retry after its back-off.

    Degenerate input: any byte content is counted, never raised; a torque with
    NaN or the wrong length raises DomainError before anything changes.
    """

    def __init__(self, config: SessionConfig | None = None, actuator: Actuator | None = None,
                 on_sample: Any = None, on_event: Any = None):
        self.config = config or SessionConfig()
        self.actuator = actuator or Actuator()
        self.on_sample = on_sample or (lambda s: None)
        self.on_event = on_event or (lambda level, text: None)
        self.decoder = P.StreamDecoder()
        self.rx_seq = P.SeqTracker()
        self._unwrap = P.Unwrapper(32)
        self._clock = ClockSync()
        self._tx_seq = 0
        self._out: list[bytes] = []
        self._tx_times: dict[int, int] = {}
        self._tx_order: deque[int] = deque()
        self.enabled = False
        self.estop = False
        self._torque = np.zeros(N)
        self._torque_ns: int | None = None
        self._applied = np.zeros(N)
        self._clear_pending = False
        self._clear_seq: int | None = None
        self.counts = {k: 0 for k in ("nacks", "watchdog_trips", "stale_events", "reconnects", "handshakes",
                                      "saturated_commands", "commands", "states", "ignored")}
        self._totals = P.StreamStats()     # decoder counters of closed connections
        self._lost_total = 0
        self.device_hb: P.Heartbeat | None = None
        self._win = self._new_window(0)
        self._reset_link(0)
        self.state = LinkState.DISCONNECTED

    # ------------------------------------------------------------ plumbing
    @staticmethod
    def _new_window(now: int) -> dict[str, Any]:
        return {"t0": now, "states": 0, "commands": 0, "frames": 0, "lost": 0, "crc": 0, "rtt": []}

    def _reset_link(self, now: int) -> None:
        self.configured = False
        self.stale = True
        self.reopen_requested = False
        self.device_status = 0
        self.link_config: P.LinkConfig | None = None
        self._hello_seq: int | None = None
        self._hello_start = self._hello_tx = now
        self._last_rx = self._last_state = self._last_cmd = self._last_hb = now
        self._last_cmd_seq: int | None = None
        self._prev_t_us: int | None = None
        self._clear_seq = None

    def _send(self, msg: P.Message, now: int) -> int:
        seq = self._tx_seq
        self._tx_seq = (seq + 1) % P.SEQ_MODULO
        self._out.append(P.encode(msg, seq))
        return seq

    def take_output(self) -> list[bytes]:
        out, self._out = self._out, []
        return out

    def _set_state(self, state: LinkState) -> None:
        if state != self.state:
            level = "warn" if state < self.state else "info"
            self.on_event(level, f"link {self.state.name.lower()} -> {state.name.lower()}")
            self.state = state

    @property
    def stats(self) -> P.StreamStats:
        """Receiver counters since construction (all connections)."""
        cur, tot = self.decoder.stats, self._totals
        return P.StreamStats(**{f.name: getattr(cur, f.name) + getattr(tot, f.name) for f in fields(P.StreamStats)})

    # ------------------------------------------------------ transport events
    def opened(self, now: int) -> None:
        """The port was (re)opened: fresh decoder, start the handshake."""
        self.decoder.reset()
        self.counts["reconnects"] += 1
        self._reset_link(now)
        self._set_state(LinkState.CONNECTED)
        self._start_handshake(now)

    def closed(self, now: int) -> None:
        self._totals = self.stats
        self.decoder.reset()
        self._lost_total += self.rx_seq.lost
        self.rx_seq.reset()
        self._reset_link(now)
        self._applied = np.zeros(N)
        self._set_state(LinkState.DISCONNECTED)

    def receive(self, data: bytes, now: int) -> None:
        for frame in self.decoder.feed(data):
            self._handle(frame, now)
        self.poll(now)

    def idle(self, now: int) -> None:
        for frame in self.decoder.flush():
            self._handle(frame, now)
        self.poll(now)

    def shutdown_frames(self) -> list[bytes]:
        """What to write before closing the port for good: outputs off."""
        self._send(P.Command.disable(), 0)
        self._applied = np.zeros(N)
        return self.take_output()

    # ------------------------------------------------------- node requests
    def set_torque(self, tau_q: Any, now: int) -> None:
        """The latest applied-effort command [N m]; sent at once while driving."""
        tau = v.finite_array("tau_q", tau_q, (N,))
        self._torque, self._torque_ns = tau, now
        if self._drive_wanted(now):
            self._command(now)

    def set_enabled(self, flag: bool, now: int) -> None:
        if flag and not self.enabled:
            self._clear_pending = True     # a rising edge of `enabled` re-arms the latches
        self.enabled = bool(flag)
        if self.configured:
            self._command(now)

    def set_estop(self, flag: bool, now: int) -> None:
        self.estop = bool(flag)
        if self.configured:
            self._command(now)

    # ----------------------------------------------------------- handshake
    def _start_handshake(self, now: int) -> None:
        self.configured = False
        self.stale = True
        self._hello_start = now
        self._send_hello(now)

    def _send_hello(self, now: int) -> None:
        self._hello_seq = self._send(P.Hello(self.config.link), now)
        self._hello_tx = now

    def _accept(self, ack: P.HelloAck, seq: int, now: int) -> None:
        want = self.config.link
        got = ack.config
        problems = []
        if not ack.accepted:
            problems.append(f"HELLO refused: result {P.HelloResult(ack.result).name if ack.result < 4 else ack.result}")
        if ack.version_major != P.PROTOCOL_VERSION[0]:
            problems.append(f"protocol version {ack.version_major}.{ack.version_minor} != {P.PROTOCOL_VERSION[0]}.x")
        cprs = set(self.actuator.calibration.counts_per_rev)
        if len(cprs) == 1 and got.encoder_cpr not in cprs:
            problems.append(f"myRIO encoder_cpr {got.encoder_cpr} != calibration counts_per_rev {cprs.pop()}")
        if got.watchdog_ms > want.watchdog_ms:
            problems.append(f"myRIO watchdog_ms {got.watchdog_ms} > requested {want.watchdog_ms}")
        if problems:
            self.on_event("error", "handshake refused: " + "; ".join(problems))
            self.reopen_requested = True
            return
        self.link_config = got
        if ack.result == P.HelloResult.ADJUSTED:
            self.on_event("warn", f"myRIO adjusted the link configuration: {got}")
        rate = got.state_rate_hz
        self._stale_ns = int(max(self.config.stale_ms, 5000.0 / rate) * _MS)
        dt = 1.0 / rate
        nyq = 0.45 * rate

        def cut(hz: float) -> float:
            return math.inf if hz <= 0 else min(hz, nyq)
        self._lp = LowPass(N, cut(self.config.position_cutoff_hz), dt)
        self._vel = VelocityEstimator(N, cut(self.config.velocity_cutoff_hz), dt)
        self._dt_nominal = dt
        self._lost_total += self.rx_seq.lost
        self.rx_seq.reset()
        self.rx_seq.update(seq)
        self._unwrap = P.Unwrapper(32)
        self._clock.reset()
        self._prev_t_us = None
        self.configured = True
        self.stale = True
        self._last_rx = self._last_state = now
        self.counts["handshakes"] += 1
        self.on_event("info", f"handshake accepted: {got.state_rate_hz} Hz state, watchdog {got.watchdog_ms} ms, "
                              f"{got.encoder_cpr} counts/rev")
        self._command(now)

    # -------------------------------------------------------------- frames
    def _handle(self, frame: P.Frame, now: int) -> None:
        msg = frame.msg
        if isinstance(msg, P.HelloAck):
            if not self.configured and msg.hello_seq == self._hello_seq:
                self._accept(msg, frame.seq, now)
            else:
                self.counts["ignored"] += 1
            return
        if not self.configured:
            self.counts["ignored"] += 1     # a stream from an earlier session: wait for our ACK
            return
        upd = self.rx_seq.update(frame.seq)
        self._last_rx = now
        self._win["frames"] += 1
        self._win["lost"] += upd.lost
        if not upd.fresh:
            return
        if isinstance(msg, P.State):
            self._on_state(msg, now)
        elif isinstance(msg, P.Heartbeat):
            self.device_hb = msg
        elif isinstance(msg, P.Nack):
            self.counts["nacks"] += 1
            if self.counts["nacks"] <= 3 or self.counts["nacks"] % 100 == 0:
                code = P.NackCode(msg.code).name if msg.code in P.NackCode._value2member_map_ else msg.code
                self.on_event("warn", f"myRIO NACK {code} of type 0x{msg.rejected_type:02x} seq "
                                      f"{msg.rejected_seq} (detail {msg.detail}); {self.counts['nacks']} so far")
        else:
            self.counts["ignored"] += 1

    def _on_state(self, st: P.State, now: int) -> None:
        prev = self.device_status
        self.device_status = st.status
        wd = P.StatusFlags.WATCHDOG
        if st.status & wd and not prev & wd:
            self.counts["watchdog_trips"] += 1
            self.on_event("warn", "myRIO watchdog latched (no command for watchdog_ms)")
        if not st.status & (wd | P.StatusFlags.ESTOP):
            self._clear_pending = False
            self._clear_seq = None
        if st.last_cmd_seq != self._last_cmd_seq:
            self._last_cmd_seq = st.last_cmd_seq
            t_tx = self._tx_times.pop(st.last_cmd_seq, None)
            if t_tx is not None:
                self._win["rtt"].append((now - t_tx) / 1000.0)
        t_us = self._unwrap.update(st.t_us)
        dt = self._dt_nominal
        if self._prev_t_us is not None and t_us > self._prev_t_us:
            dt = (t_us - self._prev_t_us) * 1e-6
        self._prev_t_us = t_us
        if self.stale:
            self._lp.reset()
            self._vel.reset()
        q_raw = self.actuator.calibration.counts_to_q(st.encoders)
        qd = self._vel.step(q_raw, dt)
        q = self._lp.step(q_raw)
        self._qdot = qd
        self._last_state = now
        self.counts["states"] += 1
        self._win["states"] += 1
        if self.stale:
            self.stale = False
            self.on_event("info", "joint state fresh")
        effort = self._applied if st.status & P.StatusFlags.ENABLED else np.zeros(N)
        self.on_sample(JointSample(self._clock.update(t_us, now), now, t_us, st.encoders, q, qd,
                                   effort.copy(), st.status))
        self._update_state(now)

    # --------------------------------------------------------------- timers
    def poll(self, now: int) -> None:
        """Timers: HELLO retries, handshake timeout, link loss, staleness,
        heartbeat and command keep-alive."""
        if self.state == LinkState.DISCONNECTED or self.reopen_requested:
            return
        c = self.config
        if not self.configured:
            if now - self._hello_start >= c.handshake_timeout_ms * _MS:
                self.on_event("warn", f"no HELLO_ACK within {c.handshake_timeout_ms:g} ms; reopening the port")
                self.reopen_requested = True
            elif now - self._hello_tx >= c.hello_retry_ms * _MS:
                self._send_hello(now)
            return
        if now - self._last_rx >= c.link_timeout_ms * _MS:
            self.on_event("warn", f"no valid frame for {c.link_timeout_ms:g} ms: link lost, re-handshaking")
            self._send(P.Command.disable(), now)
            self._applied = np.zeros(N)
            self._update_state(now, force=LinkState.CONNECTED)
            self._start_handshake(now)
            return
        if not self.stale and now - self._last_state >= self._stale_ns:
            self.stale = True
            self.counts["stale_events"] += 1
            self.on_event("warn", f"no STATE for {self._stale_ns / _MS:g} ms: joint state stale, outputs disabled")
            self._command(now)
        if now - self._last_hb >= c.heartbeat_ms * _MS:
            self._heartbeat(now)
        period = c.keepalive_ms if self._drive_wanted(now) else c.idle_command_ms
        if now - self._last_cmd >= period * _MS:
            self._command(now)
        self._update_state(now)

    def _heartbeat(self, now: int) -> None:
        s, t = self.stats, self.rx_seq
        self._send(P.Heartbeat(uptime_ms=(now // _MS) & 0xFFFF_FFFF, rx_frames_ok=s.frames_ok & 0xFFFF_FFFF,
                               rx_crc_errors=s.crc_errors & 0xFFFF, rx_resyncs=s.resyncs & 0xFFFF,
                               rx_seq_lost=(self._lost_total + t.lost) & 0xFFFF,
                               rx_seq_late=(t.duplicates + t.late) & 0xFFFF), now)
        self._last_hb = now

    def _latched(self) -> int:
        return self.device_status & (P.StatusFlags.WATCHDOG | P.StatusFlags.ESTOP)

    def _drive_wanted(self, now: int) -> bool:
        return (self.configured and not self.stale and self.enabled and not self.estop
                and self._torque_ns is not None
                and now - self._torque_ns <= self.config.command_timeout_ms * _MS
                and not self._latched())

    def _command(self, now: int) -> None:
        latched = self._latched()
        applied = np.zeros(N)
        if self.estop:
            cmd = P.Command.estop()
        elif latched and self.enabled and not self.stale:
            may_clear = self._clear_pending or (latched == P.StatusFlags.WATCHDOG and self.config.rearm_after_watchdog)
            resend = self._clear_seq is None or self._last_cmd_seq == self._clear_seq
            cmd = P.Command.disable(clear_faults=bool(may_clear and resend))
        elif self._drive_wanted(now):
            act = self.actuator.command(self._torque, getattr(self, "_qdot", None))
            cmd = P.Command.pwm(act.duties)
            applied = act.applied
            if act.saturated:
                self.counts["saturated_commands"] += 1
        else:
            cmd = P.Command.disable()
        seq = self._send(cmd, now)
        if cmd.flags & P.CommandFlags.CLEAR_FAULTS:
            self._clear_seq = seq
        self._applied = applied
        self._last_cmd = now
        self.counts["commands"] += 1
        self._win["commands"] += 1
        self._tx_times[seq] = now
        self._tx_order.append(seq)
        while len(self._tx_order) > 256:
            self._tx_times.pop(self._tx_order.popleft(), None)

    def _update_state(self, now: int, force: LinkState | None = None) -> None:
        if force is not None:
            self._set_state(force)
        elif self.state != LinkState.DISCONNECTED:
            driving = self._drive_wanted(now) and bool(self.device_status & P.StatusFlags.ENABLED)
            self._set_state(LinkState.ACTIVE if driving else LinkState.CONNECTED)

    # ---------------------------------------------------------- diagnostics
    def diagnostics(self, now: int) -> dict[str, float]:
        """The BRIDGE_STATUS_FIELDS (without ``stamp`` and ``rejected_efforts``)
        over the window since the previous call, which starts a new one."""
        w, self._win = self._win, self._new_window(now)
        s = self.stats
        span = max((now - w["t0"]) / 1e9, 1e-9)
        crc = s.crc_errors - getattr(self, "_crc_at_window", 0)
        self._crc_at_window = s.crc_errors
        denom = w["frames"] + w["lost"] + crc
        quality = 0.0 if (self.stale or not self.configured or denom == 0) else w["frames"] / denom
        rtt = np.array(w["rtt"]) if w["rtt"] else None
        hb = self.device_hb
        return {
            "state": float(self.state), "configured": float(self.configured), "stale": float(self.stale),
            "enabled": float(self.enabled), "estop": float(self.estop), "device_status": float(self.device_status),
            "link_quality": quality, "state_rate_hz": w["states"] / span, "command_rate_hz": w["commands"] / span,
            "rtt_us_p50": float(np.median(rtt)) if rtt is not None else math.nan,
            "rtt_us_max": float(rtt.max()) if rtt is not None else math.nan,
            "crc_errors": float(s.crc_errors), "resyncs": float(s.resyncs), "bytes_discarded": float(s.bytes_discarded),
            "seq_lost": float(self._lost_total + self.rx_seq.lost),
            "device_crc_errors": float(hb.rx_crc_errors) if hb else 0.0,
            "device_seq_lost": float(hb.rx_seq_lost) if hb else 0.0,
            **{k: float(self.counts[k]) for k in ("nacks", "watchdog_trips", "stale_events", "reconnects",
                                                  "handshakes", "saturated_commands")},
        }
