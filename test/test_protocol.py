"""Host <-> myRIO protocol codec (dar_control.hardware.protocol).

The test vectors live in docs/myrio_protocol.md (one source of truth): they
are parsed out of the document and checked in both directions.
"""
from __future__ import annotations

import dataclasses
import json
import random
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dar_control.errors import DomainError, FrameError
from dar_control.hardware import protocol as P
from dar_control.hardware.protocol import (
    Command, CommandFlags, CommandMode, Frame, Heartbeat, Hello, HelloAck, LinkConfig,
    MsgType, Nack, SeqKind, SeqTracker, State, StatusFlags, StreamDecoder, Unwrapper,
    crc16_ccitt_false, decode_frame, encode, frame_from_dict, frame_to_dict, wrap_delta,
)

DOC = Path(__file__).resolve().parents[1] / "docs" / "myrio_protocol.md"
FUZZ = settings(max_examples=80, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])


def doc_table(marker: str) -> list[list[str]]:
    """Rows (cells, backticks stripped) of the table after ``<!-- marker -->``."""
    text = DOC.read_text(encoding="utf-8")
    m = re.search(rf"<!-- {re.escape(marker)} -->\n(.*?)\n<!-- /", text, re.S)
    assert m, f"marker {marker!r} not found in {DOC}"
    rows = [line for line in m.group(1).splitlines() if line.startswith("|")][2:]
    return [[c.strip().strip("`") for c in r.strip().strip("|").split("|")] for r in rows]


VALID = {name: (bytes.fromhex(h), json.loads(j)) for name, h, j in doc_table("vectors:valid")}
INVALID = {name: (bytes.fromhex(h), kind) for name, h, kind in doc_table("vectors:invalid")}


def bitwise_crc(data: bytes) -> int:
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


# --- CRC ---------------------------------------------------------------------
def test_crc_check_value():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert bitwise_crc(b"123456789") == 0x29B1


@given(st.binary(max_size=200))
@settings(max_examples=100, deadline=None)
def test_crc_matches_bitwise_reference(data):
    assert crc16_ccitt_false(data) == bitwise_crc(data)
    head, tail = data[: len(data) // 2], data[len(data) // 2:]
    assert crc16_ccitt_false(tail, crc16_ccitt_false(head)) == bitwise_crc(data)


# --- documented vectors ------------------------------------------------------
def test_doc_has_a_vector_for_every_type():
    assert {v[1]["type"] for v in VALID.values()} == {t.name for t in MsgType}
    assert len(INVALID) >= 8


@pytest.mark.parametrize("name", sorted(VALID))
def test_valid_vector_decodes_to_documented_content(name):
    raw, content = VALID[name]
    assert frame_to_dict(decode_frame(raw)) == content


@pytest.mark.parametrize("name", sorted(VALID))
def test_documented_content_encodes_to_vector(name):
    raw, content = VALID[name]
    frame = frame_from_dict(content)
    assert encode(frame.msg, frame.seq) == raw


@pytest.mark.parametrize("name", sorted(INVALID))
def test_invalid_vector_is_rejected_with_documented_reason(name):
    raw, kind = INVALID[name]
    with pytest.raises(P.FrameDecodeError) as info:
        decode_frame(raw)
    assert info.value.kind == kind
    assert isinstance(info.value, FrameError) and isinstance(info.value, ValueError)
    assert str(info.value).startswith(f"{kind}: ")


def test_stream_vector():
    (stream_hex, accepted, stats, pending), = doc_table("vectors:stream")
    parts = [bytes.fromhex(p) for p in stream_hex.split("/")]  # '/' = idle line, flush()
    want = [VALID[n.strip()][0] for n in accepted.split(",")]
    for chunk in (1, 3, 17, 4096):
        dec, got = StreamDecoder(), []
        for k, part in enumerate(parts):
            if k:
                got += dec.flush()
            got += [f for i in range(0, len(part), chunk) for f in dec.feed(part[i:i + chunk])]
        assert [encode(f.msg, f.seq) for f in got] == want
        assert dataclasses.asdict(dec.stats) == json.loads(stats)
        assert dec.pending == int(pending)


def test_doc_message_table_matches_codec():
    text = DOC.read_text(encoding="utf-8")
    rows = re.findall(r"^\| `0x([0-9A-F]{2})` \| (\w+) \| [^|]+ \| (\d+) \| (\d+) \|$", text, re.M)
    assert {(int(t, 16), n, int(ln), int(fs)) for t, n, ln, fs in rows} == {
        (int(t), t.name, P.PAYLOAD_SIZE[t], P.PAYLOAD_SIZE[t] + P.OVERHEAD) for t in MsgType}


def test_doc_baud_table_matches_formula():
    rows = doc_table("table:baud")
    header = DOC.read_text(encoding="utf-8").split("<!-- table:baud -->\n")[1].splitlines()[0]
    sizes = [int(s) for s in re.findall(r"(\d+) B \|", header)]
    assert 921600 in {int(r[0]) for r in rows}
    for r in rows:
        baud = int(r[0])
        assert int(r[1]) == baud // 10
        assert [int(c) for c in r[2:2 + len(sizes)]] == [int(P.max_frame_rate(baud, s)) for s in sizes]
    assert int(P.max_frame_rate(115200, 30)) == 384


# --- round trips and validation ---------------------------------------------
EXTREMES = [
    Hello(),
    Hello(LinkConfig(1, 1, 1, 1), 0, 0),
    Hello(LinkConfig(2**32 - 1, 2**32 - 1, 65535, 65535), 255, 255),
    HelloAck(0, 0), HelloAck(255, 65535, LinkConfig(2**32 - 1, 1, 1, 65535), 255, 255, 255),
    Command.pwm([10000, -10000, 0, 1]), Command.pwm([0, 0, 0, 0], enable=False),
    Command(CommandMode.TORQUE, 7, (-32768, 32767, -1, 0)), Command.disable(clear_faults=True),
    Command.estop(),
    State(0, (0, 0, 0, 0)), State(2**32 - 1, (-2**31, 2**31 - 1, -1, 1), 0xFFFF, 0xFFFF),
    Heartbeat(), Heartbeat(2**32 - 1, 2**32 - 1, 65535, 65535, 65535, 65535),
    Nack(0, 0, 0), Nack(255, 255, 65535, 65535),
]


@pytest.mark.parametrize("msg", EXTREMES, ids=lambda m: type(m).__name__)
@pytest.mark.parametrize("seq", [0, 1, 0x7FFF, 0xFFFF])
def test_round_trip_extremes(msg, seq):
    raw = encode(msg, seq)
    assert len(raw) == P.OVERHEAD + P.PAYLOAD_SIZE[msg.TYPE]
    assert decode_frame(raw) == Frame(msg, seq)
    assert frame_from_dict(json.loads(json.dumps(frame_to_dict(Frame(msg, seq))))) == Frame(msg, seq)


@pytest.mark.parametrize("make, field", [
    (lambda: Command.pwm([0, 10001, 0, 0]), "values[1]"),
    (lambda: Command.pwm([0, 0, 0]), "values has the wrong length"),
    (lambda: Command(2, 0, (0, 0, 0, 0)), "mode = 2"),
    (lambda: Command(0, 8, (0, 0, 0, 0)), "flags = 0x08"),
    (lambda: Command.torque([40000, 0, 0, 0]), "values[0]"),
    (lambda: Command.pwm([0.5, 0, 0, 0]), "values[0] must be an integer"),
    (lambda: LinkConfig(watchdog_ms=0), "watchdog_ms = 0"),
    (lambda: LinkConfig(encoder_cpr=2**32), "encoder_cpr"),
    (lambda: State(-1, (0, 0, 0, 0)), "t_us = -1"),
    (lambda: State(0, (2**31, 0, 0, 0)), "encoders[0]"),
    (lambda: Hello(config="fast"), "config must be a LinkConfig"),
    (lambda: encode(Heartbeat(), 65536), "seq = 65536"),
    (lambda: encode("COMMAND", 0), "msg must be one of"),
    (lambda: StreamDecoder().feed(5), "data must be bytes-like"),
    (lambda: frame_from_dict({"type": "STATE"}), "not a frame dict"),
])
def test_invalid_arguments_raise_domain_error_naming_the_field(make, field):
    with pytest.raises(DomainError, match=re.escape(field)):
        make()


def test_command_helpers_and_flags():
    assert Command.pwm([1, 2, 3, 4]).enabled
    assert not Command.disable().enabled
    assert Command.estop().flags == CommandFlags.ESTOP
    s = State(0, (0, 0, 0, 0), StatusFlags.ENABLED | StatusFlags.WATCHDOG | (1 << 15))
    assert StatusFlags.WATCHDOG in s.flags and decode_frame(encode(s, 0)).msg.status == s.status
    assert HelloAck(1, 0).accepted and not HelloAck(2, 0).accepted


def test_codec_imports_without_rclpy_or_serial():
    code = ("import sys; sys.modules['rclpy'] = None; "
            "import dar_control.hardware.protocol as p; "
            "assert 'serial' not in sys.modules and 'rclpy' not in [m for m in sys.modules if sys.modules[m]]; "
            "print(p.PROTOCOL_VERSION)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "(1, 0)"


# --- streaming decoder: fuzzing ------------------------------------------------
u8, u16, u32 = (st.integers(0, 2**b - 1) for b in (8, 16, 32))
i32 = st.integers(-2**31, 2**31 - 1)
four = lambda s: st.tuples(s, s, s, s)  # noqa: E731
configs = st.builds(LinkConfig, st.integers(1, 2**32 - 1), st.integers(1, 2**32 - 1),
                    st.integers(1, 65535), st.integers(1, 65535))
messages = st.one_of(
    st.builds(Hello, configs, u8, u8),
    st.builds(HelloAck, u8, u16, configs, u8, u8, u8),
    st.builds(Command, st.just(0), st.integers(0, 7), four(st.integers(-10000, 10000))),
    st.builds(Command, st.just(1), st.integers(0, 7), four(st.integers(-32768, 32767))),
    st.builds(State, u32, four(i32), u16, u16),
    st.builds(Heartbeat, u32, u32, u16, u16, u16, u16),
    st.builds(Nack, u8, u8, u16, u16),
)


@given(messages, u16)
@settings(max_examples=150, deadline=None)
def test_round_trip_random(msg, seq):
    assert decode_frame(encode(msg, seq)) == Frame(msg, seq)


@given(st.binary(max_size=3000), st.integers(1, 300))
@FUZZ
def test_random_bytes_never_raise_and_buffer_stays_bounded(data, chunk):
    dec = StreamDecoder()
    for i in range(0, len(data), chunk):
        for f in dec.feed(data[i:i + chunk]):
            assert encode(f.msg, f.seq) in data  # nothing is invented
        assert dec.pending < P.MAX_FRAME_SIZE
    s = dec.stats
    assert s.bytes_discarded + dec.pending <= len(data)


def _sent(msgs: list) -> list[bytes]:
    start = random.Random(len(msgs)).randrange(65536)
    return [encode(m, (start + i) % 65536) for i, m in enumerate(msgs)]


def _decode_all(stream: bytes, cuts: list[int], flush: bool = True) -> tuple[list[bytes], StreamDecoder]:
    """Feed ``stream`` split at ``cuts``; then flush (the line goes idle)."""
    dec, out, last = StreamDecoder(), [], 0
    for c in sorted({c % (len(stream) + 1) for c in cuts}) + [len(stream)]:
        out += dec.feed(stream[last:c])
        last = c
    if flush:
        out += dec.flush()
        assert dec.pending == 0
    return [encode(f.msg, f.seq) for f in out], dec


SYNCISH = [b"\xa5", b"\xa5\x5a", b"\xa5\x5a\x40", b"\xa5\x5a\x0a\x10", b"\xa5\x5a\x18\x20\x00", b"\xa5\x5a\x00\x55"]
garbage = st.lists(st.one_of(st.binary(max_size=12), st.sampled_from(SYNCISH)), max_size=4).map(b"".join)


@given(st.lists(messages, min_size=1, max_size=12), st.lists(garbage, min_size=13, max_size=13),
       st.lists(st.integers(0, 10**6), max_size=8))
@FUZZ
def test_resync_after_garbage_finds_every_frame(msgs, garbage, cuts):
    frames = _sent(msgs)
    stream = b"".join(g + f for g, f in zip(garbage, frames)) + garbage[-1]
    got, dec = _decode_all(stream, cuts)
    assert got == frames
    assert dec.stats.frames_ok == len(frames)


@st.composite
def corrupted_streams(draw):
    """Frames where some are bit-flipped (1-3 bits) or truncated, with garbage between."""
    frames = _sent(draw(st.lists(messages, min_size=2, max_size=10)))
    parts, intact = [], []
    for f in frames:
        parts.append(draw(garbage))
        action = draw(st.sampled_from(["keep", "keep", "flip", "truncate"]))
        if action == "flip":
            g = bytearray(f)
            for bit in draw(st.sets(st.integers(0, 8 * len(f) - 1), min_size=1, max_size=3)):
                g[bit // 8] ^= 1 << (bit % 8)
            parts.append(bytes(g))
        elif action == "truncate":
            parts.append(f[:draw(st.integers(1, len(f) - 1))])
        else:
            parts.append(f)
            intact.append(f)
    return b"".join(parts), frames, intact


@given(corrupted_streams(), st.lists(st.integers(0, 10**6), max_size=6))
@FUZZ
def test_corrupted_frames_are_never_accepted(case, cuts):
    stream, frames, intact = case
    got, dec = _decode_all(stream, cuts)
    assert got == intact  # every intact frame found, no corrupted one accepted
    assert dec.stats.frames_ok == len(intact)
    assert dec.pending < P.MAX_FRAME_SIZE


@given(corrupted_streams(), st.lists(st.integers(0, 10**6), min_size=1, max_size=10))
@FUZZ
def test_chunking_does_not_change_the_result(case, cuts):
    stream = case[0]
    whole, d1 = _decode_all(stream, [], flush=False)
    split, d2 = _decode_all(stream, cuts, flush=False)
    assert whole == split and d1.stats == d2.stats and d1.pending == d2.pending


def test_flush_releases_a_frame_held_behind_a_false_header():
    frame = encode(Command.pwm([1, 2, 3, 4]), 9)
    dec = StreamDecoder()
    assert dec.feed(b"\xa5\x5a\x12" + frame) == []  # waits for 8 + 0x12 bytes
    assert [encode(f.msg, f.seq) for f in dec.flush()] == [frame]
    assert dec.pending == 0 and dec.stats.truncated == 1 and dec.stats.bytes_discarded == 3
    assert dec.flush() == [] and dec.stats.truncated == 1


def test_counters_on_known_damage():
    good = encode(State(1, (1, 2, 3, 4)), 7)
    flipped = bytearray(encode(State(2, (1, 2, 3, 4)), 8))
    flipped[10] ^= 0x01
    dec = StreamDecoder()
    out = dec.feed(b"\x00\x01\x02" + good + bytes(flipped) + good + good[:5])
    assert [f.seq for f in out] == [7, 7]
    s = dec.stats
    assert (s.frames_ok, s.crc_errors, s.resyncs, s.bytes_discarded) == (2, 1, 2, 3 + len(good))
    assert dec.pending == 5
    dec.reset()
    assert dec.pending == 0 and dec.stats == P.StreamStats()


# --- sequence numbers --------------------------------------------------------
def test_seq_tracker_rules():
    t = SeqTracker()
    kinds = [t.update(s) for s in (65534, 65535, 0, 0, 3, 1, 4)]
    assert [k.kind for k in kinds] == [SeqKind.FIRST, SeqKind.IN_ORDER, SeqKind.IN_ORDER, SeqKind.DUPLICATE,
                                       SeqKind.GAP, SeqKind.LATE, SeqKind.IN_ORDER]
    assert kinds[4].lost == 2 and kinds[4].fresh and not kinds[5].fresh and not kinds[3].fresh
    assert (t.received, t.lost, t.duplicates, t.late, t.restarts) == (7, 2, 1, 1, 0)


def test_seq_tracker_detects_peer_restart():
    t = SeqTracker(restart_after=3)
    for s in range(1000, 1010):
        t.update(s)
    got = [t.update(s).kind for s in (0, 1, 2, 3)]
    assert got == [SeqKind.LATE, SeqKind.LATE, SeqKind.RESTART, SeqKind.IN_ORDER]
    assert t.restarts == 1 and t.late == 2
    t.reset()
    assert t.update(5).kind == SeqKind.FIRST


def test_half_range_boundary():
    t = SeqTracker()
    t.update(0)
    assert t.update(32767) == (SeqKind.GAP, 32766)
    t2 = SeqTracker()
    t2.update(0)
    assert t2.update(32768).kind == SeqKind.LATE


def test_wrap_delta_and_unwrapper():
    assert wrap_delta(0, 65535) == 1 and wrap_delta(65535, 0) == -1
    assert wrap_delta(5, 2**32 - 5, bits=32) == 10
    u = Unwrapper(32)
    values = [u.update(x) for x in (2**32 - 1000, 2**32 - 1, 500, 20_000, 19_000)]
    assert values == [2**32 - 1000, 2**32 - 1, 2**32 + 500, 2**32 + 20_000, 2**32 + 19_000]
