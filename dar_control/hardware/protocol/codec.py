"""One frame to bytes and back (§3): encode, decode_frame, and a JSON-able form for test vectors."""
from __future__ import annotations

from dataclasses import fields
from typing import Any

from ...errors import DomainError
from .constants import _U16, HEADER_SIZE, MAX_PAYLOAD, OVERHEAD, SYNC, FrameDecodeError, MsgType
from .messages import (_BY_NAME, _BY_TYPE, _SIZE_BY_TYPE, MESSAGE_CLASSES, Frame, LinkConfig, Message, _int_in,
                       crc16_ccitt_false)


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
