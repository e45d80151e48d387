"""Host <-> myRIO-1900 serial protocol: a pure codec (bytes in, frames out).

The wire format is specified in ``docs/myrio_protocol.md``; that document is
the reference and its test vectors are checked against this module and
against the C implementation in ``hardware/c/``. This module never touches a
serial port and never imports ROS (STYLE §1, §8): the bridge node owns the
port and feeds the bytes it reads to a :class:`StreamDecoder`.

Frame (all multi-byte fields little-endian)::

    A5 5A | LEN u8 | TYPE u8 | SEQ u16 | PAYLOAD (LEN bytes) | CRC u16
    CRC-16/CCITT-FALSE over every byte before the CRC (sync included).

The package: ``constants`` (wire constants, enumerations), ``messages``
(the six messages and their payload checks), ``codec`` (one frame),
``stream`` (frames out of a byte stream, sequence numbers, clocks).
"""
from __future__ import annotations

from .constants import (
    COMMAND_FLAGS_MASK, CRC_SIZE, DEFAULT_ENCODER_CPR, DEFAULT_LINK_TIMEOUT_MS, DEFAULT_PWM_FREQ_HZ,
    DEFAULT_STALE_MS, DEFAULT_STATE_RATE_HZ, DEFAULT_WATCHDOG_MS, DUTY_FULL_SCALE, HEADER_SIZE,
    HEARTBEAT_PERIOD_MS, HELLO_RETRY_MS, MAX_FRAME_SIZE, MAX_PAYLOAD, N_CHANNELS, OVERHEAD, PROTOCOL_VERSION,
    RECOMMENDED_BAUD, SEQ_MODULO, SYNC, Capability, CommandFlags, CommandMode, FrameDecodeError, HelloResult,
    MsgType, NackCode, StatusFlags)
from .messages import (
    MESSAGE_CLASSES, PAYLOAD_SIZE, Command, Frame, Heartbeat, Hello, HelloAck, LinkConfig, Message, Nack,
    Rejected, State, crc16_ccitt_false, max_frame_rate, payload_fault, wrap_delta)
from .codec import (
    decode_frame, encode, frame_from_dict, frame_to_dict)
from .stream import (
    SeqKind, SeqTracker, SeqUpdate, StreamDecoder, StreamStats, Unwrapper)

__all__ = [
    'PROTOCOL_VERSION', 'SYNC', 'HEADER_SIZE', 'CRC_SIZE', 'OVERHEAD', 'MAX_PAYLOAD', 'MAX_FRAME_SIZE',
    'N_CHANNELS', 'DUTY_FULL_SCALE', 'SEQ_MODULO', 'DEFAULT_ENCODER_CPR', 'DEFAULT_PWM_FREQ_HZ',
    'DEFAULT_WATCHDOG_MS', 'DEFAULT_STATE_RATE_HZ', 'DEFAULT_STALE_MS', 'DEFAULT_LINK_TIMEOUT_MS',
    'HEARTBEAT_PERIOD_MS', 'HELLO_RETRY_MS', 'RECOMMENDED_BAUD', 'MsgType', 'CommandMode', 'CommandFlags',
    'COMMAND_FLAGS_MASK', 'StatusFlags', 'Capability', 'HelloResult', 'NackCode', 'FrameDecodeError',
    'crc16_ccitt_false', 'wrap_delta', 'max_frame_rate', 'LinkConfig', 'Hello', 'HelloAck', 'Command', 'State',
    'Heartbeat', 'Nack', 'MESSAGE_CLASSES', 'PAYLOAD_SIZE', 'Frame', 'Rejected', 'payload_fault', 'encode',
    'decode_frame', 'frame_to_dict', 'frame_from_dict', 'StreamStats', 'StreamDecoder', 'SeqKind', 'SeqUpdate',
    'SeqTracker', 'Unwrapper', 'Message',
]
