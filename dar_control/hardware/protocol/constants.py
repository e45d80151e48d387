"""Wire constants, enumerations and the decode error of the myRIO protocol (docs/myrio_protocol.md §3-4)."""
from __future__ import annotations

from enum import IntEnum, IntFlag

from ...errors import FrameError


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
