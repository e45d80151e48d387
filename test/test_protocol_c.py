"""The C implementation (hardware/c) against the Python codec and the
documented test vectors: built with gcc -std=c99 -Wall -Wextra -Werror."""
from __future__ import annotations

import dataclasses
import json
import os
import random
import shutil
import subprocess
from pathlib import Path

import pytest

from dar_control.hardware import protocol as P
from dar_control.hardware.protocol import (
    Command, Frame, Heartbeat, Hello, HelloAck, LinkConfig, Nack, SeqTracker, State,
    StreamDecoder, decode_frame, encode, frame_from_dict, frame_to_dict,
)

ROOT = Path(__file__).resolve().parents[1]
CSRC = ROOT / "hardware" / "c"
CC = os.environ.get("CC", "gcc")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"]
SOURCES = [CSRC / "dar_proto.c", CSRC / "dar_proto_cli.c"]


from test_protocol import doc_table  # noqa: E402  the test vectors, read from the doc in one place


@pytest.fixture(scope="module")
def cli(tmp_path_factory) -> Path:
    if shutil.which(CC) is None:
        pytest.skip(f"C compiler {CC!r} not found on PATH; the C implementation is not tested")
    out = tmp_path_factory.mktemp("cbuild")
    exe = out / "dar_proto_cli"
    # Sanitizers catch out-of-bounds access in the parser; fall back when unavailable.
    for extra in (["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g", "-O1"], []):
        res = subprocess.run([CC, *CFLAGS, *extra, "-o", str(exe), *map(str, SOURCES)],
                             capture_output=True, text=True)
        if res.returncode == 0 and (not extra or _runs(exe)):
            return exe
        if not extra:
            pytest.fail(f"C build failed:\n{res.stderr}")
    raise AssertionError("unreachable")


def _runs(exe: Path) -> bool:
    try:
        return subprocess.run([str(exe), "crc"], input="00\n", capture_output=True, text=True,
                              timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def run(exe: Path, *args: str, stdin: str) -> list[str]:
    res = subprocess.run([str(exe), *args], input=stdin, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stderr == "", res.stderr
    return res.stdout.splitlines()


def encode_line(frame: Frame) -> str:
    return " ".join([frame.msg.TYPE.name, str(frame.seq), *map(str, frame.msg.wire_values())])


def random_message(rng: random.Random):
    u = lambda bits: rng.randrange(1 << bits)  # noqa: E731
    pick = lambda lo, hi: rng.choice([lo, hi, 0 if lo <= 0 <= hi else lo, rng.randint(lo, hi)])  # noqa: E731
    cfg = lambda: LinkConfig(pick(1, 2**32 - 1), pick(1, 2**32 - 1), pick(1, 65535), pick(1, 65535))  # noqa: E731
    kind = rng.randrange(7)
    if kind == 0:
        return Hello(cfg(), u(8), u(8))
    if kind == 1:
        return HelloAck(u(8), u(16), cfg(), u(8), u(8), u(8))
    if kind == 2:
        return Command(0, rng.randrange(8), tuple(pick(-10000, 10000) for _ in range(4)))
    if kind == 3:
        return Command(1, rng.randrange(8), tuple(pick(-32768, 32767) for _ in range(4)))
    if kind == 4:
        return State(pick(0, 2**32 - 1), tuple(pick(-2**31, 2**31 - 1) for _ in range(4)), u(16), u(16))
    if kind == 5:
        return Heartbeat(u(32), u(32), u(16), u(16), u(16), u(16))
    return Nack(u(8), u(8), u(16), u(16))


def python_kind(raw: bytes) -> dict:
    try:
        return frame_to_dict(decode_frame(raw))
    except P.FrameDecodeError as exc:
        return {"error": exc.kind}


def python_stream(parts: list[bytes], rejects: bool = False) -> list[dict]:
    """What the C ``stream`` (``rejects``) command prints for ``'/'.join(hex parts)``."""
    dec, out = StreamDecoder(report_rejected=rejects), []
    for k, part in enumerate(parts):
        if k:
            out += dec.flush()
        out += dec.feed(part)
    return [{"rejected": f.type, "seq": f.seq, "code": int(f.code), "detail": f.detail}
            if isinstance(f, P.Rejected) else frame_to_dict(f) for f in out] + [
        {"stats": dataclasses.asdict(dec.stats), "pending": dec.pending}]


def refused_frames(rng: random.Random, n: int) -> bytes:
    """CRC-valid frames with random payloads (many invalid) and unknown TYPEs, between good ones."""
    out = []
    for _ in range(n):
        typ = rng.choice([int(t) for t in P.MsgType] + [0x42, 0x00])
        size = P.PAYLOAD_SIZE.get(typ, rng.randrange(0, 12))
        payload = bytes(rng.choice([0, 0, 0xFF, 0x27, rng.randrange(256)]) for _ in range(size))
        body = P.SYNC + bytes((size, typ)) + rng.randrange(65536).to_bytes(2, "little") + payload
        out.append(body + P.crc16_ccitt_false(body).to_bytes(2, "little"))
        if rng.random() < 0.3:
            out.append(encode(random_message(rng), rng.randrange(65536)))
    return b"".join(out)


def corrupt_stream(rng: random.Random, n: int) -> bytes:
    parts = []
    for i in range(n):
        f = bytearray(encode(random_message(rng), rng.randrange(65536)))
        r = rng.random()
        if r < 0.15:
            f = f[:rng.randrange(1, len(f))]
        elif r < 0.35:
            for _ in range(rng.randint(1, 3)):
                f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
        parts.append(bytes(f))
        if rng.random() < 0.3:
            parts.append(rng.choice([b"\xa5", b"\xa5\x5a", b"\xa5\x5a\x40", bytes(rng.randrange(256) for _ in range(9))]))
    return b"".join(parts)


# --- documented vectors ------------------------------------------------------
def test_crc_check_value_and_random_data(cli):
    rng = random.Random(1)
    data = [b"123456789", b""] + [bytes(rng.randrange(256) for _ in range(rng.randrange(100))) for _ in range(200)]
    got = run(cli, "crc", stdin="".join(d.hex() + "\n" for d in data))
    assert got[0] == "29b1"
    assert got == [f"{P.crc16_ccitt_false(d):04x}" for d in data]


def test_c_decodes_documented_valid_vectors(cli):
    rows = doc_table("vectors:valid")
    got = run(cli, "decode", stdin="".join(h + "\n" for _, h, _ in rows))
    assert [json.loads(g) for g in got] == [json.loads(j) for _, _, j in rows]


def test_c_encodes_documented_valid_vectors(cli):
    rows = doc_table("vectors:valid")
    got = run(cli, "encode", stdin="".join(encode_line(frame_from_dict(json.loads(j))) + "\n" for _, _, j in rows))
    assert got == [h for _, h, _ in rows]


def test_c_rejects_documented_invalid_vectors(cli):
    rows = doc_table("vectors:invalid")
    got = run(cli, "decode", stdin="".join(h + "\n" for _, h, _ in rows))
    assert [json.loads(g) for g in got] == [{"error": kind} for _, _, kind in rows]


def test_c_encoder_validates(cli):
    lines = ["COMMAND 0 0 1 0 10001 0 0", "COMMAND 0 2 1 0 0 0 0", "COMMAND 0 0 8 0 0 0 0",
             "HELLO 0 1 0 4096 20000 0 1000", "HELLO_ACK 0 1 0 0 0 0 0 1 1 1", "BOGUS 0 1", "STATE 0 1 2"]
    assert run(cli, "encode", stdin="\n".join(lines) + "\n") == [
        "error payload", "error payload", "error payload", "error payload", "error payload",
        "error type", "error arg"]


@pytest.mark.parametrize("chunk", ["1", "5", "72", "4096"])
def test_c_stream_vector(cli, chunk):
    (stream_hex, accepted, stats, pending), = doc_table("vectors:stream")
    valid = {name: json.loads(j) for name, _, j in doc_table("vectors:valid")}
    got = [json.loads(g) for g in run(cli, "stream", chunk, stdin=stream_hex)]
    assert got[:-1] == [valid[n.strip()] for n in accepted.split(",")]
    assert got[-1] == {"stats": json.loads(stats), "pending": int(pending)}


# --- random frames from Python -------------------------------------------------
def test_c_decodes_random_frames_like_python(cli):
    rng = random.Random(2024)
    frames = [Frame(random_message(rng), rng.randrange(65536)) for _ in range(1500)]
    raws = [encode(f.msg, f.seq) for f in frames]
    got = run(cli, "decode", stdin="".join(r.hex() + "\n" for r in raws))
    assert [json.loads(g) for g in got] == [frame_to_dict(f) for f in frames]
    again = run(cli, "encode", stdin="".join(encode_line(f) + "\n" for f in frames))
    assert again == [r.hex() for r in raws]


def test_c_rejects_damaged_frames_like_python(cli):
    rng = random.Random(7)
    raws = []
    for _ in range(1500):
        f = bytearray(encode(random_message(rng), rng.randrange(65536)))
        r = rng.random()
        if r < 0.5:
            f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
        elif r < 0.7:
            f = f[:rng.randrange(len(f))]
        elif r < 0.85:
            i = rng.randrange(6, len(f) - 2)
            f[i] = rng.randrange(256)
            f[-2:] = P.crc16_ccitt_false(bytes(f[:-2])).to_bytes(2, "little")  # valid CRC, odd payload
        else:
            f[3] = rng.randrange(256)
        raws.append(bytes(f))
    got = run(cli, "decode", stdin="".join(r.hex() + "\n" for r in raws))
    assert [json.loads(g) for g in got] == [python_kind(r) for r in raws]


@pytest.mark.parametrize("seed", range(4))
def test_c_stream_parser_matches_python(cli, seed):
    rng = random.Random(seed)
    parts = [corrupt_stream(rng, 100) for _ in range(4)] + [bytes(rng.randrange(256) for _ in range(2000))]
    want = python_stream(parts)
    assert len(want) > 200  # most frames survive
    for chunk in ("1", str(rng.randint(2, 100))):
        got = [json.loads(g) for g in run(cli, "stream", chunk, stdin=" / ".join(p.hex() for p in parts))]
        assert got == want


def test_c_gives_the_documented_nack_of_each_refused_vector(cli):
    invalid = {name: h for name, h, _ in doc_table("vectors:invalid")}
    for name, code, detail in doc_table("vectors:nack"):
        (got, _) = [json.loads(g) for g in run(cli, "rejects", stdin=invalid[name])]
        raw = bytes.fromhex(invalid[name])
        assert got == {"rejected": raw[3], "seq": int.from_bytes(raw[4:6], "little"), "code": int(code),
                       "detail": int(detail)}, name


@pytest.mark.parametrize("seed", range(2))
def test_c_reports_refused_frames_with_the_nack_python_gives(cli, seed):
    """The parser callback's refused frames (the myRIO NACKs them, §5.3) and dar_validate's
    code and detail equal StreamDecoder(report_rejected=True)'s Rejected, in stream order."""
    rng = random.Random(100 + seed)
    parts = [refused_frames(rng, 300), corrupt_stream(rng, 50)]
    want = python_stream(parts, rejects=True)
    codes = {d["code"] for d in want if "rejected" in d}
    assert codes >= {int(c) for c in (P.NackCode.BAD_CONFIG, P.NackCode.BAD_MODE, P.NackCode.BAD_FLAGS,
                                       P.NackCode.OUT_OF_RANGE, P.NackCode.UNKNOWN_TYPE)}, codes
    for chunk in ("1", "33"):
        got = [json.loads(g) for g in run(cli, "rejects", chunk, stdin=" / ".join(p.hex() for p in parts))]
        assert got == want


def test_c_seq_tracker_matches_python(cli):
    rng = random.Random(3)
    seqs, s = [], 65530
    for _ in range(3000):
        s = (s + rng.choice([1, 1, 1, 1, 0, 2, 5, -1, -3, 40000, 30000])) % 65536
        seqs.append(s)
    t = SeqTracker(restart_after=3)
    want = [f"{int(u.kind)} {u.lost}" for u in map(t.update, seqs)]
    want.append(f"counters {t.received} {t.lost} {t.duplicates} {t.late} {t.restarts}")
    assert run(cli, "seq", "3", stdin="".join(f"{x}\n" for x in seqs)) == want
