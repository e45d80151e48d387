"""The protocol's messages (HELLO, HELLO_ACK, COMMAND, STATE, HEARTBEAT, NACK) and their payload checks (§4, §7)."""
from __future__ import annotations

import binascii
import operator
import struct
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Iterable, NamedTuple, Union

from ...errors import DomainError
from ...validate import positive
from .constants import (_I16, _I32, _U8, _U16, _U32, COMMAND_FLAGS_MASK, DEFAULT_ENCODER_CPR, DEFAULT_PWM_FREQ_HZ,
                        DEFAULT_STATE_RATE_HZ, DEFAULT_WATCHDOG_MS, DUTY_FULL_SCALE, N_CHANNELS, PROTOCOL_VERSION,
                        CommandFlags, CommandMode, HelloResult, MsgType, NackCode, StatusFlags)


def _int_in(name: str, value: Any, lo: int, hi: int) -> int:
    try:
        v = operator.index(value)
    except TypeError:
        raise DomainError(f"{name} must be an integer, got {value!r}") from None
    if not lo <= v <= hi:
        raise DomainError(f"{name} = {v} is out of range; allowed [{lo}, {hi}]")
    return v


def _ints_in(name: str, values: Any, lo: int, hi: int) -> tuple[int, ...]:
    try:
        seq = tuple(values)
    except TypeError:
        raise DomainError(f"{name} must be a sequence of {N_CHANNELS} integers, got {values!r}") from None
    if len(seq) != N_CHANNELS:
        raise DomainError(f"{name} has the wrong length; expected {N_CHANNELS}, got {len(seq)}")
    return tuple(_int_in(f"{name}[{i}]", v, lo, hi) for i, v in enumerate(seq))


def _set(obj: object, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


def crc16_ccitt_false(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0.

    ``crc16_ccitt_false(b"123456789") == 0x29B1``. Pass a previous result as
    ``crc`` to continue over several pieces.
    """
    return binascii.crc_hqx(data, crc)


def wrap_delta(new: int, old: int, bits: int = 16) -> int:
    """Signed difference ``new - old`` of two ``bits``-wide wrapping counters,
    in ``[-2**(bits-1), 2**(bits-1))``."""
    mod = 1 << bits
    d = (new - old) % mod
    return d - mod if d >= mod // 2 else d


def max_frame_rate(baud: float, frame_size: int, bits_per_byte: int = 10) -> float:
    """Frames per second one direction of a UART carries at 100 % load
    (8N1 = 10 bits per byte)."""
    positive("baud", baud)
    _int_in("frame_size", frame_size, 1, 1 << 20)
    _int_in("bits_per_byte", bits_per_byte, 1, 64)
    return baud / (bits_per_byte * frame_size)


# --- messages --------------------------------------------------------------
@dataclass(frozen=True)
class LinkConfig:
    """Link configuration proposed in HELLO and echoed (as applied) in HELLO_ACK."""
    encoder_cpr: int = DEFAULT_ENCODER_CPR      #: counts per revolution as reported (after x4 decoding)
    pwm_freq_hz: int = DEFAULT_PWM_FREQ_HZ
    watchdog_ms: int = DEFAULT_WATCHDOG_MS      #: >= 1: the watchdog cannot be disabled
    state_rate_hz: int = DEFAULT_STATE_RATE_HZ

    def __post_init__(self) -> None:
        for name, hi in (("encoder_cpr", _U32), ("pwm_freq_hz", _U32),
                         ("watchdog_ms", _U16), ("state_rate_hz", _U16)):
            _set(self, name, _int_in(name, getattr(self, name), 1, hi))

    def wire(self) -> tuple[int, int, int, int]:
        return (self.encoder_cpr, self.pwm_freq_hz, self.watchdog_ms, self.state_rate_hz)


def _config(value: Any) -> LinkConfig:
    if not isinstance(value, LinkConfig):
        raise DomainError(f"config must be a LinkConfig, got {type(value).__name__}")
    return value


@dataclass(frozen=True)
class Hello:
    """Host -> myRIO: start (or restart) a session with this configuration."""
    TYPE: ClassVar[MsgType] = MsgType.HELLO
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BBIIHH")
    config: LinkConfig = field(default_factory=LinkConfig)
    version_major: int = PROTOCOL_VERSION[0]
    version_minor: int = PROTOCOL_VERSION[1]

    def __post_init__(self) -> None:
        _config(self.config)
        _set(self, "version_major", _int_in("version_major", self.version_major, 0, _U8))
        _set(self, "version_minor", _int_in("version_minor", self.version_minor, 0, _U8))

    def wire_values(self) -> tuple[int, ...]:
        return (self.version_major, self.version_minor, *self.config.wire())

    @classmethod
    def from_wire(cls, v: tuple[int, ...]) -> "Hello":
        return cls(LinkConfig(*v[2:6]), v[0], v[1])


@dataclass(frozen=True)
class HelloAck:
    """myRIO -> host: answer to the HELLO whose SEQ is ``hello_seq``; ``config``
    is what the myRIO applied (always its current configuration)."""
    TYPE: ClassVar[MsgType] = MsgType.HELLO_ACK
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BBBBHIIHH")
    result: int
    hello_seq: int
    config: LinkConfig = field(default_factory=LinkConfig)
    capabilities: int = 0
    version_major: int = PROTOCOL_VERSION[0]
    version_minor: int = PROTOCOL_VERSION[1]

    def __post_init__(self) -> None:
        _config(self.config)
        for name, hi in (("result", _U8), ("hello_seq", _U16), ("capabilities", _U8),
                         ("version_major", _U8), ("version_minor", _U8)):
            _set(self, name, _int_in(name, getattr(self, name), 0, hi))

    @property
    def accepted(self) -> bool:
        return self.result in (HelloResult.OK, HelloResult.ADJUSTED)

    def wire_values(self) -> tuple[int, ...]:
        return (self.version_major, self.version_minor, self.result, self.capabilities,
                self.hello_seq, *self.config.wire())

    @classmethod
    def from_wire(cls, v: tuple[int, ...]) -> "HelloAck":
        return cls(result=v[2], hello_seq=v[4], config=LinkConfig(*v[5:9]),
                   capabilities=v[3], version_major=v[0], version_minor=v[1])


@dataclass(frozen=True)
class Command:
    """Host -> myRIO: the four actuator set-points (PWM duty or torque)."""
    TYPE: ClassVar[MsgType] = MsgType.COMMAND
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BB4h")
    mode: int
    flags: int
    values: tuple[int, int, int, int]

    def __post_init__(self) -> None:
        mode = _int_in("mode", self.mode, 0, _U8)
        if mode not in CommandMode._value2member_map_:
            raise DomainError(f"mode = {mode} is not a command mode; allowed "
                              f"{', '.join(f'{m.value} ({m.name})' for m in CommandMode)}")
        flags = _int_in("flags", self.flags, 0, _U8)
        if flags & ~COMMAND_FLAGS_MASK:
            raise DomainError(f"flags = 0x{flags:02x} sets reserved bits; allowed mask 0x{COMMAND_FLAGS_MASK:02x}")
        lim = (-DUTY_FULL_SCALE, DUTY_FULL_SCALE) if mode == CommandMode.PWM else _I16
        _set(self, "mode", mode)
        _set(self, "flags", flags)
        _set(self, "values", _ints_in("values", self.values, *lim))

    @classmethod
    def pwm(cls, duties: Iterable[int], *, enable: bool = True) -> "Command":
        """Duties in 1/100 % (+/-10000 = +/-100 %)."""
        return cls(CommandMode.PWM, CommandFlags.ENABLE if enable else 0, tuple(duties))  # type: ignore[arg-type]

    @classmethod
    def torque(cls, torques_mnm: Iterable[int], *, enable: bool = True) -> "Command":
        return cls(CommandMode.TORQUE, CommandFlags.ENABLE if enable else 0, tuple(torques_mnm))  # type: ignore[arg-type]

    @classmethod
    def disable(cls, *, clear_faults: bool = False) -> "Command":
        """All outputs zero; with ``clear_faults`` also re-arms the WATCHDOG/ESTOP latches."""
        return cls(CommandMode.PWM, CommandFlags.CLEAR_FAULTS if clear_faults else 0, (0, 0, 0, 0))

    @classmethod
    def estop(cls) -> "Command":
        return cls(CommandMode.PWM, CommandFlags.ESTOP, (0, 0, 0, 0))

    @property
    def enabled(self) -> bool:
        return bool(self.flags & CommandFlags.ENABLE)

    def wire_values(self) -> tuple[int, ...]:
        return (self.mode, self.flags, *self.values)

    @classmethod
    def from_wire(cls, v: tuple[int, ...]) -> "Command":
        return cls(v[0], v[1], v[2:6])  # type: ignore[arg-type]


@dataclass(frozen=True)
class State:
    """myRIO -> host: encoder counts latched at ``t_us`` (myRIO clock, wraps at 2**32)."""
    TYPE: ClassVar[MsgType] = MsgType.STATE
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<I4iHH")
    t_us: int
    encoders: tuple[int, int, int, int]
    status: int = 0          #: StatusFlags bits; unknown bits are kept
    last_cmd_seq: int = 0    #: SEQ of the last COMMAND applied

    def __post_init__(self) -> None:
        _set(self, "t_us", _int_in("t_us", self.t_us, 0, _U32))
        _set(self, "encoders", _ints_in("encoders", self.encoders, *_I32))
        _set(self, "status", _int_in("status", self.status, 0, _U16))
        _set(self, "last_cmd_seq", _int_in("last_cmd_seq", self.last_cmd_seq, 0, _U16))

    @property
    def flags(self) -> StatusFlags:
        return StatusFlags(self.status)

    def wire_values(self) -> tuple[int, ...]:
        return (self.t_us, *self.encoders, self.status, self.last_cmd_seq)

    @classmethod
    def from_wire(cls, v: tuple[int, ...]) -> "State":
        # every field's range is its wire width ("<I4iHH"), so the checks of
        # __post_init__ cannot fail here: skipped on the host's 1 kHz path
        st = object.__new__(cls)
        _set(st, "t_us", v[0])
        _set(st, "encoders", v[1:5])
        _set(st, "status", v[5])
        _set(st, "last_cmd_seq", v[6])
        return st


@dataclass(frozen=True)
class Heartbeat:
    """Either direction, every HEARTBEAT_PERIOD_MS: liveness and the sender's
    receive counters (wrapping). It does not feed the command watchdog."""
    TYPE: ClassVar[MsgType] = MsgType.HEARTBEAT
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<IIHHHH")
    uptime_ms: int = 0
    rx_frames_ok: int = 0
    rx_crc_errors: int = 0
    rx_resyncs: int = 0
    rx_seq_lost: int = 0
    rx_seq_late: int = 0

    def __post_init__(self) -> None:
        for name, hi in (("uptime_ms", _U32), ("rx_frames_ok", _U32), ("rx_crc_errors", _U16),
                         ("rx_resyncs", _U16), ("rx_seq_lost", _U16), ("rx_seq_late", _U16)):
            _set(self, name, _int_in(name, getattr(self, name), 0, hi))

    def wire_values(self) -> tuple[int, ...]:
        return tuple(getattr(self, f.name) for f in fields(self))

    @classmethod
    def from_wire(cls, v: tuple[int, ...]) -> "Heartbeat":
        return cls(*v)


@dataclass(frozen=True)
class Nack:
    """A refused frame: ``code`` (NackCode), the TYPE and SEQ refused, a detail
    (e.g. the channel index out of range)."""
    TYPE: ClassVar[MsgType] = MsgType.NACK
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BBHH")
    code: int
    rejected_type: int
    rejected_seq: int
    detail: int = 0

    def __post_init__(self) -> None:
        for name, hi in (("code", _U8), ("rejected_type", _U8), ("rejected_seq", _U16), ("detail", _U16)):
            _set(self, name, _int_in(name, getattr(self, name), 0, hi))

    def wire_values(self) -> tuple[int, ...]:
        return (self.code, self.rejected_type, self.rejected_seq, self.detail)

    @classmethod
    def from_wire(cls, v: tuple[int, ...]) -> "Nack":
        return cls(*v)


Message = Union[Hello, HelloAck, Command, State, Heartbeat, Nack]
MESSAGE_CLASSES: tuple[type, ...] = (Hello, HelloAck, Command, State, Heartbeat, Nack)
_BY_TYPE: dict[int, Any] = {int(c.TYPE): c for c in MESSAGE_CLASSES}
_BY_NAME: dict[str, Any] = {c.TYPE.name: c for c in MESSAGE_CLASSES}
PAYLOAD_SIZE: dict[MsgType, int] = {c.TYPE: c.STRUCT.size for c in MESSAGE_CLASSES}
_SIZE_BY_TYPE: dict[int, int] = {int(t): s for t, s in PAYLOAD_SIZE.items()}


class Frame(NamedTuple):
    """A decoded frame: the message and the sender's sequence number."""
    msg: Message
    seq: int


class Rejected(NamedTuple):
    """A CRC-valid frame the receiver does not deliver (§7 step 7): an unknown TYPE
    or a field out of range; ``code``/``detail`` are what a NACK answers (§4.7)."""
    type: int
    seq: int
    code: NackCode
    detail: int
    payload: bytes


def payload_fault(typ: int, payload: bytes) -> tuple[NackCode, int] | None:
    """Why a CRC-valid payload of TYPE ``typ`` cannot be delivered, as ``(NACK code, detail)``,
    or None if it is valid. The checks and their order are ``dar_validate``'s in C: config
    fields zero (BAD_CONFIG, detail = field index 0 cpr .. 3 rate, the first zero one); COMMAND
    mode (BAD_MODE, detail = mode), then flags (BAD_FLAGS, detail = flags), then PWM duties
    (OUT_OF_RANGE, detail = the lowest channel beyond +/-10000)."""
    cls = _BY_TYPE.get(typ)
    if cls is None:
        return NackCode.UNKNOWN_TYPE, 0
    v = cls.STRUCT.unpack(payload)
    if cls is Hello or cls is HelloAck:
        for i, x in enumerate(v[2:6] if cls is Hello else v[5:9]):
            if x == 0:
                return NackCode.BAD_CONFIG, i
    elif cls is Command:
        mode, flags = v[0], v[1]
        if mode not in CommandMode._value2member_map_:
            return NackCode.BAD_MODE, mode
        if flags & ~COMMAND_FLAGS_MASK:
            return NackCode.BAD_FLAGS, flags
        if mode == CommandMode.PWM:
            for i, x in enumerate(v[2:6]):
                if not -DUTY_FULL_SCALE <= x <= DUTY_FULL_SCALE:
                    return NackCode.OUT_OF_RANGE, i
    return None
