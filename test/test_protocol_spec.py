"""docs/myrio_protocol.md against the emulated myRIO (dar_sim.myrio.device) and the codec:
the points issue 15 found open or contradicted, and the corner cases of §4-7 settled in §11.

The device is driven frame by frame on a simulated clock; its answers are decoded
with the codec. Invalid payloads are built by hand (the codec refuses to encode them).
"""
from __future__ import annotations

import random
import struct

import pytest

from dar_control.hardware import protocol as P
from dar_control.hardware.protocol import (Command, CommandFlags, Heartbeat, Hello, HelloAck, LinkConfig, Nack,
                                           NackCode, Rejected, State, StreamDecoder, encode, payload_fault)
from dar_sim.myrio.device import DeviceSession

ENC = (0, 0, 0, 0)
CMD = struct.Struct("<BB4h")
CFG = struct.Struct("<BBIIHH")


def raw_frame(typ: int, seq: int, payload: bytes) -> bytes:
    """A frame with a correct CRC around any payload."""
    body = P.SYNC + bytes((len(payload), typ)) + seq.to_bytes(2, "little") + payload
    return body + P.crc16_ccitt_false(body).to_bytes(2, "little")


class Rig:
    """A DeviceSession and a decoder of what it sends, on a clock advanced by hand [s]."""

    def __init__(self, **kw):
        self.dev = DeviceSession(**kw)
        self.rx = StreamDecoder()
        self.t = 1.0

    def send(self, data: bytes, dt: float = 0.2) -> list:
        """Deliver ``data``, run one tick; the answers other than STATE and HEARTBEAT."""
        self.t += dt                       # past the NACK rate limit of 100 ms per code
        self.dev.receive(data, self.t)
        out = b"".join(self.dev.tick(self.t, ENC))
        return [f.msg for f in self.rx.feed(out) if not isinstance(f.msg, (State, Heartbeat))]

    def configure(self) -> None:
        (ack,) = self.send(encode(Hello(), 100))
        assert isinstance(ack, HelloAck) and ack.accepted and self.dev.configured

    def enable(self, seq: int = 101) -> None:
        assert self.send(encode(Command.pwm((1000, -2000, 0, 500)), seq)) == []
        assert self.dev.outputs_live and self.dev.duties == (1000, -2000, 0, 500)


# ------------------------------------------------ §5.3 / §7: invalid payloads are NACKed
@pytest.mark.parametrize("mode, flags, values, code, detail", [
    (2, 1, (0, 0, 0, 0), NackCode.BAD_MODE, 2),
    (0, 0x09, (0, 0, 0, 0), NackCode.BAD_FLAGS, 0x09),
    (0, 1, (0, 0, 10001, -10001), NackCode.OUT_OF_RANGE, 2),
    (7, 0xF1, (20000, 0, 0, 0), NackCode.BAD_MODE, 7),           # several faults: mode first
    (0, 0x81, (-20000, 0, 0, 0), NackCode.BAD_FLAGS, 0x81),      # then flags, then range
], ids=["bad-mode", "bad-flags", "out-of-range", "mode-before-flags", "flags-before-range"])
def test_an_invalid_command_gets_its_nack_and_changes_nothing(mode, flags, values, code, detail):
    rig = Rig()
    rig.configure()
    rig.enable()
    before = rig.dev.snapshot()
    answers = rig.send(raw_frame(P.MsgType.COMMAND, 102, CMD.pack(mode, flags, *values)), dt=0.01)
    assert answers == [Nack(code, P.MsgType.COMMAND, 102, detail)]
    after = rig.dev.snapshot()
    assert after["duties"] == before["duties"] and after["enabled"]                 # outputs unchanged
    assert after["last_cmd_seq"] == 101 and after["last_cmd_time"] == before["last_cmd_time"]   # watchdog not fed
    assert after["rx"]["payload_errors"] == 1 and after["commands"] == before["commands"]


def test_an_invalid_command_before_the_hello_is_answered_not_configured():
    rig = Rig()
    answers = rig.send(raw_frame(P.MsgType.COMMAND, 5, CMD.pack(9, 0, 0, 0, 0, 0)))
    assert answers == [Nack(NackCode.NOT_CONFIGURED, P.MsgType.COMMAND, 5, 0)]


def test_torque_without_the_capability_is_bad_mode_with_the_mode_as_detail():
    rig = Rig()
    rig.configure()
    assert rig.send(encode(Command.torque((10, 0, 0, 0)), 101)) == [Nack(NackCode.BAD_MODE, P.MsgType.COMMAND, 101, 1)]


# ------------------------------------------------ §4.7: a HELLO with a zero field gets BAD_CONFIG
@pytest.mark.parametrize("field", range(4))
def test_a_hello_with_a_zero_field_gets_bad_config_and_changes_nothing(field):
    rig = Rig()
    rig.configure()
    rig.enable()
    before = rig.dev.snapshot()
    cfg = [4096, 20000, 50, 1000]
    cfg[field] = 0
    answers = rig.send(raw_frame(P.MsgType.HELLO, 200, CFG.pack(1, 0, *cfg)), dt=0.01)
    assert answers == [Nack(NackCode.BAD_CONFIG, P.MsgType.HELLO, 200, field)]       # and no HELLO_ACK
    after = rig.dev.snapshot()
    for key in ("configured", "enabled", "duties", "config", "host_seq", "hellos"):
        assert after[key] == before[key], key


def test_a_hello_of_another_major_version_is_answered_version_mismatch_whatever_its_fields():
    rig = Rig()
    rig.configure()
    (ack,) = rig.send(raw_frame(P.MsgType.HELLO, 300, CFG.pack(2, 0, 0, 0, 0, 0)))
    assert isinstance(ack, HelloAck) and ack.result == P.HelloResult.VERSION_MISMATCH and ack.hello_seq == 300
    assert not rig.dev.configured
    assert rig.send(encode(Command.disable(), 301)) == [Nack(NackCode.VERSION, P.MsgType.COMMAND, 301, 0)]


def test_an_unknown_type_is_nacked_unknown_type_and_counted():
    rig = Rig()
    rig.configure()
    assert rig.send(raw_frame(0x55, 400, b"\x01\x02\x03")) == [Nack(NackCode.UNKNOWN_TYPE, 0x55, 400, 0)]
    assert rig.dev.snapshot()["rx"]["unknown_type"] == 1


def test_nacks_are_rate_limited_per_code():
    rig = Rig()
    rig.configure()
    bad = [raw_frame(P.MsgType.COMMAND, 500 + k, CMD.pack(0, 0x10, 0, 0, 0, 0)) for k in range(3)]
    assert len(rig.send(b"".join(bad))) == 1                     # three in 0 ms: one NACK
    assert len(rig.send(raw_frame(P.MsgType.COMMAND, 503, CMD.pack(5, 0, 0, 0, 0, 0)), dt=0.01)) == 1  # other code
    assert rig.send(bad[0], dt=0.01) == []                       # BAD_FLAGS again within 100 ms
    assert len(rig.send(bad[1], dt=0.2)) == 1


# ------------------------------------------------ §6: refused frames are not tracked (they count as lost)
def test_the_myrio_counts_a_refused_host_frame_as_lost_in_its_seq_tracking():
    rig = Rig()
    rig.configure()                                              # HELLO seq 100
    rig.enable(101)
    rig.send(raw_frame(P.MsgType.COMMAND, 102, CMD.pack(3, 1, 0, 0, 0, 0)))
    rig.send(encode(Command.pwm((0, 0, 0, 0)), 103))
    snap = rig.dev.snapshot()
    assert snap["host_seq"]["lost"] == 1 and snap["rx"]["payload_errors"] == 1 and snap["last_cmd_seq"] == 103


def test_the_host_counts_a_refused_myrio_frame_as_lost_in_its_seq_tracking():
    from dar_control.hardware.bridge_core import Actuator
    from dar_control.hardware.session import HostSession, SessionConfig
    host = HostSession(SessionConfig(), Actuator())
    host.opened(0)
    (hello,) = [f for f in StreamDecoder().feed(b"".join(host.take_output())) if isinstance(f.msg, Hello)]
    host.receive(encode(HelloAck(P.HelloResult.OK, hello.seq, hello.msg.config), 6), 500_000)
    assert host.configured
    host.receive(encode(State(1, ENC), 7), 1_000_000)
    host.receive(raw_frame(0x66, 8, b""), 2_000_000)             # CRC-valid, unknown TYPE
    host.receive(encode(State(2, ENC), 9), 3_000_000)
    assert host.decoder.stats.unknown_type == 1 and host.rx_seq.lost == 1


# ------------------------------------------------ §10.4: the documented NACK of each refused vector
def test_the_emulated_myrio_answers_each_refused_vector_as_documented():
    from test_protocol import INVALID, doc_table
    rows = doc_table("vectors:nack")
    assert len(rows) == 5
    for name, code, detail in rows:
        raw, _ = INVALID[name]
        rig = Rig()
        rig.configure()
        assert rig.send(raw) == [Nack(int(code), raw[3], int.from_bytes(raw[4:6], "little"), int(detail))], name


# ------------------------------------------------ §11 corner cases
def test_estop_wins_over_enable_and_clear_faults_in_the_same_command():
    rig = Rig()
    rig.configure()
    rig.enable()
    every = int(CommandFlags.ENABLE | CommandFlags.ESTOP | CommandFlags.CLEAR_FAULTS)
    assert rig.send(encode(Command(0, every, (100, 0, 0, 0)), 102)) == []
    assert rig.dev.estop_latched and not rig.dev.outputs_live and rig.dev.last_cmd_seq == 102


def test_a_hello_is_never_subject_to_the_seq_rule():
    """A HELLO restarts the session whatever its SEQ (a repeated or older one too)."""
    rig = Rig()
    rig.configure()                                              # seq 100
    for seq in (100, 50):
        (ack,) = rig.send(encode(Hello(), seq))
        assert isinstance(ack, HelloAck) and ack.accepted and ack.hello_seq == seq


def test_a_nack_or_hello_ack_from_the_host_is_ignored():
    rig = Rig()
    rig.configure()
    rig.enable()
    assert rig.send(encode(Nack(NackCode.LATCHED, P.MsgType.STATE, 1, 0), 102), dt=0.01) == []
    assert rig.send(encode(HelloAck(0, 1), 103), dt=0.01) == []
    assert rig.dev.outputs_live and rig.dev.last_cmd_seq == 101


def test_rates_are_rounded_down_to_a_divisor_of_the_loop_and_never_above_it():
    rig = Rig(loop_hz=1000)
    for want, got in ((3000, 1000), (400, 250), (1, 1), (999, 500), (200, 200)):
        (ack,) = rig.send(encode(Hello(LinkConfig(state_rate_hz=want)), 10 + want))
        assert ack.config.state_rate_hz == got and ack.result == (P.HelloResult.OK if got == want else
                                                                  P.HelloResult.ADJUSTED)


def test_a_host_treats_an_unknown_hello_result_as_refused():
    assert not HelloAck(result=7, hello_seq=0).accepted
    assert HelloAck(result=1, hello_seq=0).accepted


def test_rx_error_reports_bytes_lost_between_frames_but_not_an_unknown_type():
    rig = Rig()
    rig.configure()
    rig.send(b"")                                                # a STATE clears the mark
    assert not rig.dev.status & P.StatusFlags.RX_ERROR
    rig.send(raw_frame(0x55, 1, b""), dt=0.01)
    assert not rig.dev.status & P.StatusFlags.RX_ERROR           # a newer minor version's TYPE
    rig.dev.receive(b"\x00\x13garbage", rig.t)
    assert rig.dev.status & P.StatusFlags.RX_ERROR


# ------------------------------------------------ the codec's two views of a payload agree
def test_payload_fault_agrees_with_the_decoder_on_random_payloads():
    rng = random.Random(15)
    dec = StreamDecoder(report_rejected=True)
    for _ in range(3000):
        typ = rng.choice([int(t) for t in P.MsgType] + [0x42])
        size = P.PAYLOAD_SIZE.get(typ, rng.randrange(0, 10))
        payload = bytes(rng.choice([0, 0, 255, rng.randrange(256)]) for _ in range(size))
        if typ == P.MsgType.COMMAND and rng.random() < 0.5:     # mostly plausible commands
            payload = CMD.pack(rng.choice([0, 1, 2]), rng.choice([0, 1, 7, 8, 0x40]),
                               *(rng.choice([0, 10000, 10001, -10001, -32768]) for _ in range(4)))
        (out,) = dec.feed(raw_frame(typ, 1, payload))
        fault = payload_fault(typ, payload)
        if isinstance(out, Rejected):
            assert fault == (out.code, out.detail) and fault is not None
        else:
            assert fault is None and out.msg == P.decode_frame(raw_frame(typ, 1, payload)).msg


def test_a_plain_decoder_still_only_counts_refused_frames():
    dec = StreamDecoder()
    assert dec.feed(raw_frame(P.MsgType.COMMAND, 1, CMD.pack(9, 0, 0, 0, 0, 0))) == []
    assert dec.stats.payload_errors == 1
