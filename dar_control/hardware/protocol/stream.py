"""Frames out of a byte stream (§7), sequence tracking and wrapping clocks (§6)."""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

from ...errors import DomainError
from .codec import _payload
from .constants import _U8, _U16, CRC_SIZE, HEADER_SIZE, MAX_PAYLOAD, SEQ_MODULO, SYNC, FrameDecodeError, NackCode
from .messages import _SIZE_BY_TYPE, Frame, Rejected, _int_in, crc16_ccitt_false, payload_fault, wrap_delta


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
