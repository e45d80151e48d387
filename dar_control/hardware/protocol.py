"""Host <-> myRIO-1900 serial protocol: a pure codec (bytes in, frames out).

The wire format is specified in ``docs/myrio_protocol.md``; that document is
the reference and its test vectors are checked against this module and
against the C implementation in ``hardware/c/``. This module never touches a
serial port and never imports ROS (STYLE §1, §8): the bridge node owns the
port and feeds the bytes it reads to a :class:`StreamDecoder`.

Frame (all multi-byte fields little-endian)::

    A5 5A | LEN u8 | TYPE u8 | SEQ u16 | PAYLOAD (LEN bytes) | CRC u16
    CRC-16/CCITT-FALSE over every byte before the CRC (sync included).
"""
from __future__ import annotations

import binascii
import operator
import struct
from dataclasses import dataclass, field, fields
from enum import IntEnum, IntFlag
from typing import Any, ClassVar, Iterable, NamedTuple, Union

from ..errors import DomainError, FrameError
from ..validate import positive

# --- constants -------------------------------------------------------------
PROTOCOL_VERSION: tuple[int, int] = (1, 0)
"""(major, minor). A major mismatch is incompatible; minors interoperate."""
SYNC = b"\xa5\x5a"
HEADER_SIZE = 6
CRC_SIZE = 2
OVERHEAD = HEADER_SIZE + CRC_SIZE
MAX_PAYLOAD = 64
MAX_FRAME_SIZE = OVERHEAD + MAX_PAYLOAD
N_CHANNELS = 4
DUTY_FULL_SCALE = 10_000
"""PWM duty unit: 1/100 %; +/-10000 is +/-100 %."""
SEQ_MODULO = 1 << 16

DEFAULT_ENCODER_CPR = 4096
DEFAULT_PWM_FREQ_HZ = 20_000
DEFAULT_WATCHDOG_MS = 50
DEFAULT_STATE_RATE_HZ = 1000
DEFAULT_STALE_MS = 20
"""Host: a STATE older than this is stale (not fed to the controller)."""
DEFAULT_LINK_TIMEOUT_MS = 500
"""Host: no valid frame for this long means the link is lost (re-handshake)."""
HEARTBEAT_PERIOD_MS = 100
HELLO_RETRY_MS = 200
RECOMMENDED_BAUD = 921_600

_U8, _U16, _U32 = 0xFF, 0xFFFF, 0xFFFF_FFFF
_I16 = (-(1 << 15), (1 << 15) - 1)
_I32 = (-(1 << 31), (1 << 31) - 1)


class MsgType(IntEnum):
    """TYPE byte of the frame header."""
    HELLO = 0x01
    HELLO_ACK = 0x02
    COMMAND = 0x10
    STATE = 0x20
    HEARTBEAT = 0x30
    NACK = 0x7F


class CommandMode(IntEnum):
    PWM = 0     #: values are duties, 1/100 %, |v| <= 10000
    TORQUE = 1  #: values are torques in mN*m (optional, see Capability)


class CommandFlags(IntFlag):
    ENABLE = 0x01        #: drive the outputs; clear -> all outputs zero
    ESTOP = 0x02         #: latch the e-stop (outputs zero until cleared)
    CLEAR_FAULTS = 0x04  #: clear WATCHDOG/ESTOP latches; honoured only without ENABLE/ESTOP


COMMAND_FLAGS_MASK = 0x07


class StatusFlags(IntFlag):
    ENABLED = 1 << 0
    WATCHDOG = 1 << 1
    ESTOP = 1 << 2
    CONFIGURED = 1 << 3
    LOOP_OVERRUN = 1 << 4
    ENCODER_FAULT = 1 << 5
    DRIVER_FAULT = 1 << 6
    RX_ERROR = 1 << 7
    SATURATED = 1 << 8
    TORQUE_MODE = 1 << 9


class Capability(IntFlag):
    TORQUE_MODE = 0x01


class HelloResult(IntEnum):
    OK = 0
    ADJUSTED = 1
    VERSION_MISMATCH = 2
    REJECTED = 3


class NackCode(IntEnum):
    VERSION = 1
    NOT_CONFIGURED = 2
    BAD_MODE = 3
    OUT_OF_RANGE = 4
    BAD_CONFIG = 5
    UNKNOWN_TYPE = 6
    LATCHED = 7
    BAD_FLAGS = 8


class FrameDecodeError(FrameError):
    """A frame that cannot be decoded; ``kind`` is one of ``short``, ``sync``,
    ``length``, ``crc``, ``type``, ``payload`` (the C codes of ``dar_err_name``)."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(f"{kind}: {message}")
        self.kind = kind


# --- helpers ---------------------------------------------------------------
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


# --- codec -----------------------------------------------------------------
def encode(msg: Message, seq: int) -> bytes:
    """Return the complete frame (sync .. CRC) carrying ``msg`` with SEQ ``seq``.

    Parameters
    ----------
    msg : Message
        One of Hello, HelloAck, Command, State, Heartbeat, Nack (validated
        when it was constructed).
    seq : int
        The sender's frame counter, 0 .. 65535.

    Returns
    -------
    bytes
        8 + PAYLOAD_SIZE[msg.TYPE] bytes.

    Raises
    ------
    DomainError
        ``msg`` is not a protocol message or ``seq`` is outside [0, 65535].
    """
    cls = type(msg)
    if cls not in MESSAGE_CLASSES:
        raise DomainError(f"msg must be one of {', '.join(c.__name__ for c in MESSAGE_CLASSES)}, "
                          f"got {cls.__name__}")
    seq = _int_in("seq", seq, 0, _U16)
    payload = msg.STRUCT.pack(*msg.wire_values())
    body = SYNC + bytes((len(payload), msg.TYPE)) + seq.to_bytes(2, "little") + payload
    return body + crc16_ccitt_false(body).to_bytes(2, "little")


def _payload(typ: int, payload: bytes) -> Message:
    cls = _BY_TYPE.get(typ)
    if cls is None:
        raise FrameDecodeError("type", f"unknown message type 0x{typ:02x}")
    try:
        return cls.from_wire(cls.STRUCT.unpack(payload))  # type: ignore[no-any-return]
    except DomainError as exc:
        raise FrameDecodeError("payload", f"{cls.TYPE.name} payload invalid: {exc}") from None


def decode_frame(data: bytes | bytearray | memoryview) -> Frame:
    """Decode exactly one complete frame.

    Checks, in this order: size >= 8 (``short``), sync bytes (``sync``), LEN
    <= 64, total size = 8 + LEN and LEN equal to the payload size of a known
    TYPE (``length``), CRC (``crc``), TYPE known (``type``), field ranges
    (``payload``).

    Parameters
    ----------
    data : bytes-like
        One frame, sync to CRC, nothing before or after.

    Returns
    -------
    Frame
        ``(msg, seq)``.

    Raises
    ------
    FrameDecodeError
        (a :class:`~dar_control.errors.FrameError`) naming what was wrong.
    """
    try:
        b = bytes(memoryview(data))
    except TypeError:
        raise FrameDecodeError("short", f"expected a bytes-like frame, got {type(data).__name__}") from None
    if len(b) < OVERHEAD:
        raise FrameDecodeError("short", f"frame is {len(b)} bytes; a frame has at least {OVERHEAD}")
    if b[:2] != SYNC:
        raise FrameDecodeError("sync", f"sync bytes are {b[:2].hex()}, expected {SYNC.hex()}")
    length, typ = b[2], b[3]
    if length > MAX_PAYLOAD:
        raise FrameDecodeError("length", f"LEN = {length} exceeds MAX_PAYLOAD = {MAX_PAYLOAD}")
    if len(b) != OVERHEAD + length:
        raise FrameDecodeError("length", f"frame is {len(b)} bytes but LEN = {length} implies {OVERHEAD + length}")
    expected = _SIZE_BY_TYPE.get(typ)
    if expected is not None and expected != length:
        raise FrameDecodeError("length", f"LEN = {length} but {MsgType(typ).name} payload is {expected} bytes")
    end = HEADER_SIZE + length
    got, want = int.from_bytes(b[end:], "little"), crc16_ccitt_false(b[:end])
    if got != want:
        raise FrameDecodeError("crc", f"CRC field 0x{got:04x} != computed 0x{want:04x}")
    return Frame(_payload(typ, b[HEADER_SIZE:end]), int.from_bytes(b[4:6], "little"))


def frame_to_dict(frame: Frame) -> dict[str, Any]:
    """JSON-ready dict: ``type`` (name), ``seq`` and the message fields (the
    layout the C CLI prints and the protocol document's test vectors use)."""
    msg = frame.msg
    d: dict[str, Any] = {"type": msg.TYPE.name, "seq": frame.seq}
    for f in fields(msg):
        v = getattr(msg, f.name)
        if isinstance(v, LinkConfig):
            v = {g.name: getattr(v, g.name) for g in fields(v)}
        elif isinstance(v, tuple):
            v = list(v)
        d[f.name] = v
    return d


def frame_from_dict(d: dict[str, Any]) -> Frame:
    """Inverse of :func:`frame_to_dict`. Raises DomainError on a bad dict."""
    try:
        cls = _BY_NAME[d["type"]]
        seq = _int_in("seq", d["seq"], 0, _U16)
        kw = {k: v for k, v in d.items() if k not in ("type", "seq")}
        if "config" in kw:
            kw["config"] = LinkConfig(**kw["config"])
        return Frame(cls(**kw), seq)
    except (KeyError, TypeError) as exc:
        raise DomainError(f"not a frame dict ({exc}): {d!r}") from None


# --- streaming -------------------------------------------------------------
@dataclass
class StreamStats:
    """Counters of a :class:`StreamDecoder` (cumulative since construction/reset)."""
    frames_ok: int = 0        #: decoded and returned
    crc_errors: int = 0       #: candidate frames whose CRC failed
    oversize: int = 0         #: candidates with LEN > MAX_PAYLOAD
    bad_length: int = 0       #: candidates whose LEN does not match their known TYPE
    unknown_type: int = 0     #: CRC-valid frames of an unknown TYPE (skipped)
    payload_errors: int = 0   #: CRC-valid frames with out-of-range fields (skipped)
    truncated: int = 0        #: flush() calls that found an unfinished candidate
    resyncs: int = 0          #: times sync was lost (each run of discarded bytes)
    bytes_discarded: int = 0  #: bytes not part of any CRC-valid frame


class StreamDecoder:
    """Packetizer-style decoder: ``feed(bytes) -> list[Frame]``.

    Never raises on any byte content; keeps fewer than MAX_FRAME_SIZE bytes
    between calls; the result does not depend on how the stream is split
    into chunks. On a rejected candidate (LEN too big, LEN wrong for TYPE,
    CRC) it drops only the first byte and searches again, so a valid frame
    hidden inside a corrupted or truncated one is still found. The algorithm
    (and so every counter) is identical to ``dar_parser_feed`` in C.

    A false or truncated header followed by silence holds back the frames
    after it until more bytes arrive; call :meth:`flush` when the line has
    been idle (docs/myrio_protocol.md §7) to resolve it.

    ``report_rejected=True``: CRC-valid frames of an unknown TYPE or with a
    field out of range come out as :class:`Rejected` among the frames, in
    stream order, so that a myRIO can NACK them (§5.3), as the C parser's
    callback gets them; otherwise they only count.
    """

    _CHUNK = 4096

    def __init__(self, report_rejected: bool = False) -> None:
        self._buf = bytearray()
        self._in_sync = True
        self.report_rejected = bool(report_rejected)
        self.stats = StreamStats()

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def reset(self) -> None:
        self._buf.clear()
        self._in_sync = True
        self.stats = StreamStats()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Add received bytes; return the frames they complete, in order.

        Parameters
        ----------
        data : bytes-like
            Any bytes, of any length (an empty chunk is fine).

        Returns
        -------
        list of Frame
            Decoded, CRC-checked, range-checked frames; rejected bytes only
            change :attr:`stats` (with ``report_rejected``, CRC-valid refused
            frames also come as :class:`Rejected`).

        Raises
        ------
        DomainError
            ``data`` is not bytes-like (never for any byte content).
        """
        try:
            raw = bytes(memoryview(data))
        except TypeError:
            raise DomainError(f"data must be bytes-like, got {type(data).__name__}") from None
        out: list[Frame] = []
        for i in range(0, len(raw), self._CHUNK):
            self._buf += raw[i:i + self._CHUNK]
            self._process(out)
        return out

    def flush(self) -> list[Frame]:
        """The line is idle: treat the pending candidate as truncated, drop
        its first byte and rescan until nothing is pending. Returns the
        frames this uncovers (same as ``dar_parser_flush`` in C)."""
        out: list[Frame] = []
        if self._buf:
            self.stats.truncated += 1
        while self._buf:
            self._discard(1)
            del self._buf[:1]
            self._process(out)
        return out

    def _discard(self, n: int) -> None:
        self.stats.bytes_discarded += n
        if self._in_sync:
            self.stats.resyncs += 1
            self._in_sync = False

    def _process(self, out: list[Frame]) -> None:
        buf, st, pos, n = self._buf, self.stats, 0, len(self._buf)
        s0, s1 = SYNC
        while pos < n:
            if buf[pos] != s0 or (pos + 1 < n and buf[pos + 1] != s1):
                nxt = buf.find(SYNC, pos + 1)
                if nxt < 0:
                    nxt = n - 1 if (n - 1 > pos and buf[n - 1] == s0) else n
                self._discard(nxt - pos)
                pos = nxt
                continue
            if n - pos < 4:
                break
            length, typ = buf[pos + 2], buf[pos + 3]
            if length > MAX_PAYLOAD:
                st.oversize += 1
                self._discard(1)
                pos += 1
                continue
            expected = _SIZE_BY_TYPE.get(typ)
            if expected is not None and expected != length:
                st.bad_length += 1
                self._discard(1)
                pos += 1
                continue
            end = pos + HEADER_SIZE + length
            if n < end + CRC_SIZE:
                break
            if crc16_ccitt_false(buf[pos:end]) != buf[end] | (buf[end + 1] << 8):
                st.crc_errors += 1
                self._discard(1)
                pos += 1
                continue
            seq = buf[pos + 4] | (buf[pos + 5] << 8)
            payload = bytes(buf[pos + HEADER_SIZE:end])
            pos = end + CRC_SIZE
            self._in_sync = True
            try:
                msg = _payload(typ, payload)
            except FrameDecodeError as exc:
                if exc.kind == "type":
                    st.unknown_type += 1
                else:
                    st.payload_errors += 1
                if self.report_rejected:
                    # payload_fault finds what _payload refused (test_protocol_spec checks they agree)
                    code, detail = payload_fault(typ, payload) or (NackCode.BAD_CONFIG, 0)
                    out.append(Rejected(typ, seq, code, detail, payload))  # type: ignore[arg-type]
                continue
            st.frames_ok += 1
            out.append(Frame(msg, seq))
        del buf[:pos]


# --- sequence numbers and wrapping clocks ------------------------------------
class SeqKind(IntEnum):
    """Verdict on a received SEQ (values equal the C ``dar_seq_kind_t``)."""
    FIRST = 0
    IN_ORDER = 1
    GAP = 2        #: newer than expected; ``lost`` frames were skipped
    DUPLICATE = 3
    LATE = 4       #: older than the last one (must not be applied)
    RESTART = 5    #: ``restart_after`` late frames in a row: the peer restarted


class SeqUpdate(NamedTuple):
    kind: SeqKind
    lost: int = 0

    @property
    def fresh(self) -> bool:
        """True when the frame is newer than everything seen and may be applied."""
        return self.kind in (SeqKind.FIRST, SeqKind.IN_ORDER, SeqKind.GAP, SeqKind.RESTART)


class SeqTracker:
    """Receiver-side tracking of the peer's u16 SEQ (wraps 65535 -> 0).

    ``d = (seq - last) mod 65536``: ``d == 1`` in order, ``d == 0`` duplicate,
    ``1 < d < 32768`` gap of ``d - 1``, otherwise late. Reset it on every
    HELLO / HELLO_ACK.
    """

    def __init__(self, restart_after: int = 3) -> None:
        self.restart_after = _int_in("restart_after", restart_after, 1, _U8)
        self.reset()

    def reset(self) -> None:
        self.last: int | None = None
        self._late_run = 0
        self.received = self.lost = self.duplicates = self.late = self.restarts = 0

    def update(self, seq: int) -> SeqUpdate:
        """Classify the SEQ of a received frame and update the counters.

        Returns
        -------
        SeqUpdate
            ``kind`` and, for a GAP, the number of frames ``lost``;
            ``.fresh`` says whether the frame may be applied.
        """
        seq = _int_in("seq", seq, 0, _U16)
        self.received += 1
        if self.last is None:
            self.last, self._late_run = seq, 0
            return SeqUpdate(SeqKind.FIRST)
        d = (seq - self.last) % SEQ_MODULO
        if d == 0:
            self._late_run = 0
            self.duplicates += 1
            return SeqUpdate(SeqKind.DUPLICATE)
        if d < SEQ_MODULO // 2:
            self.last, self._late_run = seq, 0
            self.lost += d - 1
            return SeqUpdate(SeqKind.IN_ORDER) if d == 1 else SeqUpdate(SeqKind.GAP, d - 1)
        self._late_run += 1
        if self._late_run >= self.restart_after:
            self.last, self._late_run = seq, 0
            self.restarts += 1
            return SeqUpdate(SeqKind.RESTART)
        self.late += 1
        return SeqUpdate(SeqKind.LATE)


class Unwrapper:
    """Extend a wrapping counter (e.g. STATE.t_us, u32 microseconds, 71.6 min
    period) to an unbounded integer. Steps must stay below half the period."""

    def __init__(self, bits: int = 32) -> None:
        self.bits = _int_in("bits", bits, 1, 64)
        self._last: int | None = None
        self.value = 0

    def update(self, raw: int) -> int:
        raw = _int_in("raw", raw, 0, (1 << self.bits) - 1)
        if self._last is None:
            self.value = raw
        else:
            self.value += wrap_delta(raw, self._last, self.bits)
        self._last = raw
        return self.value
