"""The myRIO end of docs/myrio_protocol.md as a pure state machine (no port).

:class:`DeviceSession` is what the myRIO's LabVIEW/C code must do, written
in Python for the emulator and as an executable reference: handshake (§5.1),
COMMAND processing (§5.3), NACKs for refused frames (§4.7, §11), the command
watchdog and latches (§5.4), NACK rate limiting (§4.7), SEQ tracking of host
frames (§6), the idle flush (§7)
and the STATE / HEARTBEAT schedule (§5.2). Time ``now`` is in seconds
(monotonic), passed in.

Deviation kept on purpose: the frames drained in one tick are processed in
order (the spec lets the newest COMMAND of a tick supersede older ones;
in-order processing gives the same outputs, and honours a CLEAR_FAULTS that
shares a tick with the ENABLE after it).
"""
from __future__ import annotations

from typing import Any, Callable

from dar_control.hardware import protocol as P

F = P.StatusFlags
# plain ints (IntFlag arithmetic is slow in a 1 kHz loop)
_EN, _WD, _ES, _CF, _OV, _DF, _RX = (int(f) for f in (F.ENABLED, F.WATCHDOG, F.ESTOP, F.CONFIGURED, F.LOOP_OVERRUN,
                                                      F.DRIVER_FAULT, F.RX_ERROR))
_F_ENABLE, _F_ESTOP, _F_CLEAR = (int(f) for f in (P.CommandFlags.ENABLE, P.CommandFlags.ESTOP,
                                                  P.CommandFlags.CLEAR_FAULTS))
_IDLE_FLUSH_S = 0.002
_NACK_GAP_S = 0.1


class DeviceSession:
    def __init__(self, *, encoder_cpr: int = P.DEFAULT_ENCODER_CPR, watchdog_max_ms: int = P.DEFAULT_WATCHDOG_MS,
                 loop_hz: int = 1000, capabilities: int = 0,
                 pwm_freq_range: tuple[int, int] = (1000, 100_000)):
        self.encoder_cpr = int(encoder_cpr)
        self.watchdog_max_ms = int(watchdog_max_ms)
        self.loop_hz = int(loop_hz)
        self.capabilities = int(capabilities)
        self.pwm_range = pwm_freq_range
        self.decoder = P.StreamDecoder(report_rejected=True)   # refused frames come out to be NACKed
        self.host_seq = P.SeqTracker()
        self.config = P.LinkConfig(self.encoder_cpr, P.DEFAULT_PWM_FREQ_HZ, self.watchdog_max_ms,
                                   self._rate(P.DEFAULT_STATE_RATE_HZ))
        self.configured = False
        self.version_mismatch = False
        self.enabled = False
        self.watchdog_latched = False
        self.estop_latched = False
        self.driver_faulted = False
        self.duties: tuple[int, ...] = (0, 0, 0, 0)
        self.last_cmd_seq = 0
        self.last_cmd_time: float | None = None
        self.watchdog_trip_time: float | None = None
        self._tx_seq = 0
        self._out: list[bytes] = []
        self._last_byte = 0.0
        self._nack_time: dict[int, float] = {}
        self._ticks = 0
        self._next_hb = 0.0
        self._overrun = False
        self._rx_err_mark = 0
        self.t0: float | None = None
        self.counts = {"hellos": 0, "commands": 0, "nacks": 0, "watchdog_trips": 0, "states": 0,
                       "heartbeats": 0, "host_heartbeats": 0, "stale_commands": 0}
        self.host_hb: P.Heartbeat | None = None

    # ----------------------------------------------------------- helpers
    def _rate(self, requested: int) -> int:
        """The nearest rate not above ``requested`` that divides the loop rate."""
        k = max(1, -(-self.loop_hz // max(1, requested)))
        while self.loop_hz % k:
            k += 1
        return self.loop_hz // k

    def _send(self, msg: P.Message) -> None:
        self._out.append(P.encode(msg, self._tx_seq))
        self._tx_seq = (self._tx_seq + 1) % P.SEQ_MODULO

    def _nack(self, code: P.NackCode, typ: int, seq: int, detail: int, now: float) -> None:
        last = self._nack_time.get(code)
        if last is not None and now - last < _NACK_GAP_S:
            return
        self._nack_time[code] = now
        self.counts["nacks"] += 1
        self._send(P.Nack(code, typ, seq, detail))

    def _zero(self) -> None:
        self.enabled = False
        self.duties = (0, 0, 0, 0)

    @property
    def outputs_live(self) -> bool:
        return self.enabled and self.configured

    @property
    def status(self) -> int:
        s = ((_EN if self.outputs_live else 0) | (_WD if self.watchdog_latched else 0)
             | (_ES if self.estop_latched else 0) | (_CF if self.configured else 0)
             | (_OV if self._overrun else 0) | (_DF if self.driver_faulted else 0))
        return s | (_RX if self._rx_errors() != self._rx_err_mark else 0)

    def _rx_errors(self) -> int:
        """Receive errors of §4.5 RX_ERROR: every §7 counter but frames_ok and unknown_type
        (a TYPE of a newer minor version is no error); resyncs count bytes lost between frames."""
        st = self.decoder.stats
        return st.crc_errors + st.oversize + st.bad_length + st.payload_errors + st.truncated + st.resyncs

    # ------------------------------------------------------------- input
    def receive(self, data: bytes, now: float, drop: Callable[[], bool] | None = None) -> None:
        """Bytes from the host; ``drop()`` True discards a decoded frame (fault injection)."""
        if self.t0 is None:
            self.t0 = now
        if data:
            self._last_byte = now
        for frame in self.decoder.feed(data):
            if drop is None or not drop():
                self._handle(frame, now)

    def _handle(self, frame: P.Frame | P.Rejected, now: float) -> None:
        if isinstance(frame, P.Rejected):
            self._rejected(frame, now)
            return
        msg, seq = frame
        if isinstance(msg, P.Hello):
            self._hello(msg, seq, now)
        elif isinstance(msg, P.Command):
            self._command(msg, seq, now)
        elif isinstance(msg, P.Heartbeat):
            self.counts["host_heartbeats"] += 1
            self.host_hb = msg
            if self.configured:
                self.host_seq.update(seq)
        # HELLO_ACK / STATE / NACK from a host: nothing to do

    def _rejected(self, r: P.Rejected, now: float) -> None:
        """A CRC-valid frame the decoder refused (§5.3 step 2, §7): answered with a NACK, and
        nothing else changes (outputs, latches, configuration, SEQ tracking, the watchdog)."""
        if r.type == P.MsgType.HELLO and r.payload[0] != P.PROTOCOL_VERSION[0]:
            self._version_mismatch(r.seq)       # another major version: its fields are not ours to check
        elif r.type == P.MsgType.COMMAND and not self.configured:
            code = P.NackCode.VERSION if self.version_mismatch else P.NackCode.NOT_CONFIGURED
            self._nack(code, r.type, r.seq, 0, now)
        elif r.type in (P.MsgType.HELLO, P.MsgType.COMMAND) or r.code == P.NackCode.UNKNOWN_TYPE:
            self._nack(r.code, r.type, r.seq, r.detail, now)
        # an invalid HELLO_ACK from a host: counted (payload_errors) only

    def _version_mismatch(self, seq: int) -> None:
        self.counts["hellos"] += 1
        self._zero()
        self.configured, self.version_mismatch = False, True
        self._send(P.HelloAck(P.HelloResult.VERSION_MISMATCH, seq, self.config, self.capabilities))

    def _hello(self, h: P.Hello, seq: int, now: float) -> None:
        if h.version_major != P.PROTOCOL_VERSION[0]:
            self._version_mismatch(seq)
            return
        self.counts["hellos"] += 1
        self._zero()
        want = h.config
        lo, hi = self.pwm_range
        cfg = P.LinkConfig(self.encoder_cpr, min(max(want.pwm_freq_hz, lo), hi),
                           min(want.watchdog_ms, self.watchdog_max_ms), self._rate(want.state_rate_hz))
        self.config = cfg
        self.configured, self.version_mismatch = True, False
        self.watchdog_latched = False          # ESTOP stays latched across a HELLO
        self.host_seq.reset()
        self.host_seq.update(seq)
        self._ticks = 0
        result = P.HelloResult.OK if cfg == want else P.HelloResult.ADJUSTED
        self._send(P.HelloAck(result, seq, cfg, self.capabilities))

    def _command(self, c: P.Command, seq: int, now: float) -> None:
        if not self.configured:
            code = P.NackCode.VERSION if self.version_mismatch else P.NackCode.NOT_CONFIGURED
            self._nack(code, P.MsgType.COMMAND, seq, 0, now)
            return
        if c.mode == P.CommandMode.TORQUE and not self.capabilities & P.Capability.TORQUE_MODE:
            self._nack(P.NackCode.BAD_MODE, P.MsgType.COMMAND, seq, c.mode, now)
            return
        if not self.host_seq.update(seq).fresh:
            self.counts["stale_commands"] += 1
            return
        self.counts["commands"] += 1
        self.last_cmd_time = now
        self.last_cmd_seq = seq
        fl = c.flags
        if fl & _F_ESTOP:
            self.estop_latched = True
            self._zero()
            return
        if fl & _F_CLEAR and not fl & _F_ENABLE:
            self.watchdog_latched = self.estop_latched = False
        if fl & _F_ENABLE:
            if self.watchdog_latched or self.estop_latched or self.driver_faulted:
                self._zero()
                self._nack(P.NackCode.LATCHED, P.MsgType.COMMAND, seq, self.status, now)
            else:
                self.enabled = True
                self.duties = tuple(c.values)
        else:
            self._zero()
            if fl & _F_CLEAR:
                self.driver_faulted = False

    # -------------------------------------------------------------- loop
    def driver_fault(self) -> None:
        """A motor driver reported a fault (the emulator's plant diverged)."""
        self.driver_faulted = True
        self._zero()

    def overrun(self) -> None:
        self._overrun = True

    def tick(self, now: float, encoders: tuple[int, ...] | None, sample_time: float | None = None) -> list[bytes]:
        """One loop tick after the input was drained: idle flush, watchdog,
        STATE when due, HEARTBEAT every 100 ms. Returns the frames to send.

        ``encoders`` were latched at ``sample_time`` (default ``now``, same
        clock): the STATE's t_us is that instant, as the FPGA's sample clock
        would stamp it, not the (jittery) moment the loop got to send it.
        ``encoders=None``: no new sample this tick (timers only)."""
        if self.t0 is None:
            self.t0 = now if sample_time is None else min(now, sample_time)
        if self.decoder.pending and now - self._last_byte >= _IDLE_FLUSH_S:
            for frame in self.decoder.flush():
                self._handle(frame, now)
        if self.enabled and self.last_cmd_time is not None and \
                now - self.last_cmd_time >= self.config.watchdog_ms * 1e-3:
            self._zero()
            self.watchdog_latched = True
            self.watchdog_trip_time = now
            self.counts["watchdog_trips"] += 1
        t_us = int(max((now if sample_time is None else sample_time) - self.t0, 0.0) * 1e6) & 0xFFFF_FFFF
        if self.configured and encoders is not None:
            if self._ticks % (self.loop_hz // self.config.state_rate_hz) == 0:
                self._send(P.State(t_us, encoders, self.status, self.last_cmd_seq))
                self.counts["states"] += 1
                self._rx_err_mark = self._rx_errors()
                self._overrun = False
            self._ticks += 1
        if now >= self._next_hb:
            self._next_hb = now + P.HEARTBEAT_PERIOD_MS * 1e-3
            st, sq = self.decoder.stats, self.host_seq
            self._send(P.Heartbeat(int((now - self.t0) * 1000) & 0xFFFF_FFFF, st.frames_ok & 0xFFFF_FFFF,
                                   st.crc_errors & 0xFFFF, st.resyncs & 0xFFFF, sq.lost & 0xFFFF,
                                   (sq.duplicates + sq.late) & 0xFFFF))
            self.counts["heartbeats"] += 1
        out, self._out = self._out, []
        return out

    def snapshot(self) -> dict[str, Any]:
        st = self.decoder.stats
        return {
            "configured": self.configured, "enabled": self.outputs_live, "duties": list(self.duties),
            "watchdog_latched": self.watchdog_latched, "estop_latched": self.estop_latched,
            "driver_fault": self.driver_faulted, "status": self.status, "last_cmd_seq": self.last_cmd_seq,
            "last_cmd_time": self.last_cmd_time, "watchdog_trip_time": self.watchdog_trip_time,
            "config": {"encoder_cpr": self.config.encoder_cpr, "pwm_freq_hz": self.config.pwm_freq_hz,
                       "watchdog_ms": self.config.watchdog_ms, "state_rate_hz": self.config.state_rate_hz},
            "rx": {k: getattr(st, k) for k in ("frames_ok", "crc_errors", "oversize", "bad_length",
                                               "unknown_type", "payload_errors", "truncated", "resyncs",
                                               "bytes_discarded")},
            "host_seq": {"lost": self.host_seq.lost, "duplicates": self.host_seq.duplicates,
                         "late": self.host_seq.late, "restarts": self.host_seq.restarts},
            **self.counts,
        }
