"""Host end of the myRIO link as a pure state machine (no port, no ROS).

:class:`HostSession` implements docs/myrio_protocol.md §5 for the host:
handshake (HELLO every 200 ms until the matching HELLO_ACK, 2 s limit),
staleness (no fresh STATE for ``stale_ms``: joint state withheld, outputs
disabled), link loss (no valid frame for 500 ms: re-handshake), heartbeats,
command keep-alive, latch re-arming (CLEAR_FAULTS, then ENABLE once the myRIO
reports the latch clear) and the link diagnostics. Time is passed in (ns,
monotonic), so every rule is tested by feeding bytes and times
(test/test_bridge_core.py). The transport (:mod:`.transport`) owns the port.

Link states (:class:`~.bridge_core.LinkState`): DISCONNECTED (no port),
CONNECTED (port open; handshaking, or configured with outputs disabled),
ACTIVE (configured, state fresh, ``enabled``, effort fresh, no latch, and the
myRIO reports ENABLED).

Enable / e-stop: outputs are driven only while ``enabled`` and the last
effort is younger than ``command_timeout_ms`` (stale commands disable the
outputs; fresh ones resume). ``estop`` latches the myRIO's ESTOP. A latch is
cleared only on a rising edge of ``enabled`` (an operator action), except a
WATCHDOG latch with ``rearm_after_watchdog`` (the host itself stalled).

One state machine, one module (just past 500 lines): its rules read
together against §5 of the protocol document.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .. import validate as v
from ..errors import ConfigError
from ..filters import FEEDBACK_FILTERS, FeedbackFilter
from . import protocol as P
from .bridge_core import N, Actuator, ClockSync, LinkState

_MS = 1_000_000  # ns per ms
# plain ints: IntFlag arithmetic costs microseconds per operation in the 1 kHz path
_ENABLED = int(P.StatusFlags.ENABLED)
_WATCHDOG = int(P.StatusFlags.WATCHDOG)
_LATCHES = int(P.StatusFlags.WATCHDOG | P.StatusFlags.ESTOP)
_CLEAR = int(P.CommandFlags.CLEAR_FAULTS)




@dataclass(frozen=True)
class SessionConfig:
    """Timing of the host side (docs/myrio_protocol.md §5); times in ms."""

    link: P.LinkConfig = field(default_factory=P.LinkConfig)   # requested in HELLO
    stale_ms: float = P.DEFAULT_STALE_MS
    link_timeout_ms: float = P.DEFAULT_LINK_TIMEOUT_MS
    handshake_timeout_ms: float = 2000.0
    hello_retry_ms: float = P.HELLO_RETRY_MS
    command_timeout_ms: float = 50.0       # an effort older than this is stale: outputs disabled
    keepalive_ms: float = 10.0             # re-send the command at least this often while driving
    idle_command_ms: float = 20.0          # disable commands this often while not driving
    heartbeat_ms: float = P.HEARTBEAT_PERIOD_MS
    feedback_filter: str = "observer"      # FEEDBACK_FILTERS
    observer_time_constant_ms: float = 20.0    # memory of the observer
    tracking_time_constant_ms: float = 6.0     # memory of the model-free tracking filter
    position_cutoff_hz: float = 50.0       # lowpass: 0 = no low-pass on q
    velocity_cutoff_hz: float = 50.0       # 0: raw backward difference
    rearm_after_watchdog: bool = True      # clear a WATCHDOG latch by itself while enabled

    def __post_init__(self) -> None:
        if not isinstance(self.link, P.LinkConfig):
            raise ConfigError(f"link must be a LinkConfig, got {type(self.link).__name__}")
        for f in fields(self):
            if f.name.endswith("_ms"):
                v.positive(f.name, getattr(self, f.name))
        for name in ("position_cutoff_hz", "velocity_cutoff_hz"):
            v.in_range(name, getattr(self, name), 0.0, None)
        if self.feedback_filter not in FEEDBACK_FILTERS:
            raise ConfigError(f"feedback_filter = {self.feedback_filter!r} is unknown; allowed {list(FEEDBACK_FILTERS)}")
        if self.stale_ms >= self.link_timeout_ms:
            raise ConfigError(f"stale_ms = {self.stale_ms} must be below link_timeout_ms = {self.link_timeout_ms}")


@dataclass(frozen=True)
class JointSample:
    """One fresh STATE, calibrated and filtered."""

    stamp_ns: int                  # sample time on the host clock the session was fed (ClockSync)
    rx_ns: int                     # receive time, same clock
    device_us: int                 # unwrapped myRIO time
    counts: tuple[int, ...]
    position: np.ndarray           # q [rad] (low-passed if position_cutoff_hz > 0)
    velocity: np.ndarray           # q̇ [rad/s] (estimated)
    effort: np.ndarray             # torque being applied per the last command [N m], 0 when disabled
    status: int


class HostSession:
    """Host end of the protocol as a pure state machine.

    The transport calls :meth:`opened`, :meth:`receive` (bytes read),
    :meth:`idle` (a read timed out: flush the decoder), :meth:`closed`; the
    node calls :meth:`set_torque`, :meth:`set_enabled`, :meth:`set_estop`.
    Every call takes the current time ``now`` [ns, monotonic] and may queue
    frames; :meth:`take_output` hands them to the writer. Fresh STATE frames
    reach ``on_sample(JointSample)``; state changes reach ``on_event(level, text)``.
    ``reopen_requested`` asks the transport to close the port (the handshake
    failed or was refused) and retry after its back-off.

    Degenerate input: any byte content is counted, never raised; a torque with
    NaN or the wrong length raises DomainError before anything changes.
    """

    def __init__(self, config: SessionConfig | None = None, actuator: Actuator | None = None,
                 on_sample: Any = None, on_event: Any = None, accel_model: Any = None):
        self.config = config or SessionConfig()
        self.actuator = actuator or Actuator()
        # (q, q̇, τ) -> q̈ [rad/s²], convention A: the observer's predictor
        # (feedback_filter 'observer'; without one it is the model-free tracker)
        self._accel_model = accel_model
        self._filter = None                    # set by the handshake (rate-dependent)
        self._on_sample = on_sample
        self._on_event = on_event
        self.callback_errors = 0
        self.decoder = P.StreamDecoder()
        self.rx_seq = P.SeqTracker()
        self._unwrap = P.Unwrapper(32)
        self._clock = ClockSync()
        self._tx_seq = 0
        self._out: list[bytes] = []
        self._tx: dict[int, tuple[int, np.ndarray]] = {}   # seq -> (send time [ns], torque it drives [N m])
        self._device_applied = np.zeros(N)             # the torque of the last command the myRIO took
        self._tx_order: deque[int] = deque()
        self.enabled = False
        self.estop = False
        self._torque = np.zeros(N)
        self._torque_ns: int | None = None
        self._applied = np.zeros(N)
        self._clear_pending = False
        self._clear_seq: int | None = None
        self.counts = {k: 0 for k in ("nacks", "watchdog_trips", "stale_events", "reconnects", "handshakes",
                                      "saturated_commands", "commands", "states", "ignored")}
        self._totals = P.StreamStats()     # decoder counters of closed connections
        self._lost_total = 0
        self.device_hb: P.Heartbeat | None = None
        self._win = self._new_window(0)
        self._crc_at_window = 0
        self._reset_link(0)
        self.state = LinkState.DISCONNECTED

    # ------------------------------------------------------------ plumbing
    def on_event(self, level: str, text: str) -> None:
        """Report to the ``on_event`` callback; its exceptions are counted, not raised."""
        if self._on_event is not None:
            try:
                self._on_event(level, text)
            except Exception:  # noqa: BLE001 - a logger must not stop the link
                self.callback_errors += 1

    def on_sample(self, sample: "JointSample") -> None:
        if self._on_sample is not None:
            try:
                self._on_sample(sample)
            except Exception:  # noqa: BLE001 - a publisher must not stop the link
                self.callback_errors += 1

    @staticmethod
    def _new_window(now: int) -> dict[str, Any]:
        return {"t0": now, "states": 0, "commands": 0, "frames": 0, "lost": 0, "crc": 0, "rtt": []}

    def _reset_link(self, now: int) -> None:
        self.configured = False
        self.stale = True
        self.reopen_requested = False
        self.device_status = 0
        self.link_config: P.LinkConfig | None = None
        self._hello_seq: int | None = None
        self._hello_start = self._hello_tx = now
        self._last_rx = self._last_state = self._last_cmd = self._last_hb = now
        self._last_cmd_seq: int | None = None
        self._prev_t_us: int | None = None
        self._clear_seq = None
        self._qdot: np.ndarray | None = None
        self._driving = False
        self._clear_ns = now

    def _send(self, msg: P.Message, now: int) -> int:
        seq = self._tx_seq
        self._tx_seq = (seq + 1) % P.SEQ_MODULO
        self._out.append(P.encode(msg, seq))
        return seq

    def take_output(self) -> list[bytes]:
        out, self._out = self._out, []
        return out

    def _set_state(self, state: LinkState) -> None:
        if state != self.state:
            level = "warn" if state < self.state else "info"
            self.on_event(level, f"link {self.state.name.lower()} -> {state.name.lower()}")
            self.state = state

    @property
    def stats(self) -> P.StreamStats:
        """Receiver counters since construction (all connections)."""
        cur, tot = self.decoder.stats, self._totals
        return P.StreamStats(**{f.name: getattr(cur, f.name) + getattr(tot, f.name) for f in fields(P.StreamStats)})

    # ------------------------------------------------------ transport events
    def opened(self, now: int) -> None:
        """The port was (re)opened: fresh decoder, start the handshake."""
        self.decoder.reset()
        self.counts["reconnects"] += 1
        self._reset_link(now)
        self._set_state(LinkState.CONNECTED)
        self._start_handshake(now)

    def closed(self, now: int) -> None:
        self._totals = self.stats
        self.decoder.reset()
        self._lost_total += self.rx_seq.lost
        self.rx_seq.reset()
        self._reset_link(now)
        self._applied = np.zeros(N)
        self._set_state(LinkState.DISCONNECTED)

    def receive(self, data: bytes, now: int) -> None:
        for frame in self.decoder.feed(data):
            self._handle(frame, now)
        self.poll(now)

    def idle(self, now: int) -> None:
        for frame in self.decoder.flush():
            self._handle(frame, now)
        self.poll(now)

    def shutdown_frames(self) -> list[bytes]:
        """What to write before closing the port for good: outputs off."""
        self._send(P.Command.disable(), 0)
        self._applied = np.zeros(N)
        return self.take_output()

    # ------------------------------------------------------- node requests
    def set_torque(self, tau_q: Any, now: int) -> None:
        """The latest applied-effort command [N m]; sent at once while driving."""
        tau = v.finite_array("tau_q", tau_q, (N,))
        self._torque, self._torque_ns = tau, now
        if self._drive_wanted(now):
            self._command(now)

    def set_enabled(self, flag: bool, now: int) -> None:
        if flag and not self.enabled:
            self._clear_pending = True     # a rising edge of `enabled` re-arms the latches
        self.enabled = bool(flag)
        if self.configured:
            self._command(now)

    def set_estop(self, flag: bool, now: int) -> None:
        self.estop = bool(flag)
        if self.configured:
            self._command(now)

    # ----------------------------------------------------------- handshake
    def _start_handshake(self, now: int) -> None:
        self.configured = False
        self.stale = True
        self._hello_start = now
        self._send_hello(now)

    def _send_hello(self, now: int) -> None:
        self._hello_seq = self._send(P.Hello(self.config.link), now)
        self._hello_tx = now

    def _accept(self, ack: P.HelloAck, seq: int, now: int) -> None:
        want = self.config.link
        got = ack.config
        problems = []
        if not ack.accepted:
            problems.append(f"HELLO refused: result {P.HelloResult(ack.result).name if ack.result < 4 else ack.result}")
        if ack.version_major != P.PROTOCOL_VERSION[0]:
            problems.append(f"protocol version {ack.version_major}.{ack.version_minor} != {P.PROTOCOL_VERSION[0]}.x")
        cprs = set(self.actuator.calibration.counts_per_rev)
        if len(cprs) == 1 and got.encoder_cpr not in cprs:
            problems.append(f"myRIO encoder_cpr {got.encoder_cpr} != calibration counts_per_rev {cprs.pop()}")
        if got.watchdog_ms > want.watchdog_ms:
            problems.append(f"myRIO watchdog_ms {got.watchdog_ms} > requested {want.watchdog_ms}")
        if problems:
            self.on_event("error", "handshake refused: " + "; ".join(problems))
            self.reopen_requested = True
            return
        self.link_config = got
        if ack.result == P.HelloResult.ADJUSTED:
            self.on_event("warn", f"myRIO adjusted the link configuration: {got}")
        rate = got.state_rate_hz
        self._stale_ns = int(max(self.config.stale_ms, 5000.0 / rate) * _MS)
        dt = 1.0 / rate
        nyq = 0.45 * rate

        def cut(hz: float) -> float:
            return math.inf if hz <= 0 else min(hz, nyq)
        kind = self.config.feedback_filter
        tc = self.config.observer_time_constant_ms if kind == "observer" else self.config.tracking_time_constant_ms
        self._filter = FeedbackFilter(N, kind, dt, position_cutoff_hz=cut(self.config.position_cutoff_hz),
                                      velocity_cutoff_hz=cut(self.config.velocity_cutoff_hz),
                                      time_constant_s=tc * 1e-3, accel_model=self._accel_model)
        self._dt_nominal = dt
        self._lost_total += self.rx_seq.lost
        self.rx_seq.reset()
        self.rx_seq.update(seq)
        self._unwrap = P.Unwrapper(32)
        self._clock.reset()
        self._prev_t_us = None
        self.configured = True
        self.stale = True
        self._last_rx = self._last_state = now
        self.counts["handshakes"] += 1
        self.on_event("info", f"handshake accepted: {got.state_rate_hz} Hz state, watchdog {got.watchdog_ms} ms, "
                              f"{got.encoder_cpr} counts/rev")
        self._command(now)

    # -------------------------------------------------------------- frames
    def _handle(self, frame: P.Frame, now: int) -> None:
        msg = frame.msg
        if isinstance(msg, P.HelloAck):
            if not self.configured and msg.hello_seq == self._hello_seq:
                self._accept(msg, frame.seq, now)
            else:
                self.counts["ignored"] += 1
            return
        if not self.configured:
            self.counts["ignored"] += 1     # a stream from an earlier session: wait for our ACK
            return
        upd = self.rx_seq.update(frame.seq)
        self._last_rx = now
        self._win["frames"] += 1
        self._win["lost"] += upd.lost
        if not upd.fresh:
            return
        if isinstance(msg, P.State):
            self._on_state(msg, now)
        elif isinstance(msg, P.Heartbeat):
            self.device_hb = msg
        elif isinstance(msg, P.Nack):
            self.counts["nacks"] += 1
            if self.counts["nacks"] <= 3 or self.counts["nacks"] % 100 == 0:
                code = P.NackCode(msg.code).name if msg.code in P.NackCode._value2member_map_ else msg.code
                self.on_event("warn", f"myRIO NACK {code} of type 0x{msg.rejected_type:02x} seq "
                                      f"{msg.rejected_seq} (detail {msg.detail}); {self.counts['nacks']} so far")
        else:
            self.counts["ignored"] += 1

    def _on_state(self, st: P.State, now: int) -> None:
        prev = self.device_status
        self.device_status = status = st.status
        if status & _WATCHDOG and not prev & _WATCHDOG:
            self.counts["watchdog_trips"] += 1
            self.on_event("warn", "myRIO watchdog latched (no command for watchdog_ms)")
        if not status & _LATCHES:
            self._clear_pending = False
            self._clear_seq = None
        if st.last_cmd_seq != self._last_cmd_seq:
            self._last_cmd_seq = st.last_cmd_seq
            sent = self._tx.pop(st.last_cmd_seq, None)
            if sent is not None:
                self._win["rtt"].append((now - sent[0]) / 1000.0)
                self._device_applied = sent[1]
        t_us = self._unwrap.update(st.t_us)
        dt = self._dt_nominal
        if self._prev_t_us is not None and t_us > self._prev_t_us:
            dt = (t_us - self._prev_t_us) * 1e-6
        self._prev_t_us = t_us
        if self.stale:
            self._filter.reset()
        q_raw = self.actuator.calibration.counts_to_q(st.encoders)
        # the model only while the outputs drive the arms: disabled, they are
        # held by brakes and gears the model does not know (it would have the
        # observer learn "gravity is cancelled" and carry that into the first
        # enabled steps: measured, a 0.23 rad/s phantom velocity). The torque
        # is that of the command this STATE acknowledges (what the myRIO drove
        # while it sampled), not the one sent last.
        driven = not self.stale and status & _ENABLED
        q, qd = self._filter.step(q_raw, dt, self._device_applied if driven else None)
        self._qdot = qd
        self._last_state = now
        self.counts["states"] += 1
        self._win["states"] += 1
        if self.stale:
            self.stale = False
            self.on_event("info", "joint state fresh")
        effort = self._applied if status & _ENABLED else np.zeros(N)
        self.on_sample(JointSample(self._clock.update(t_us, now), now, t_us, st.encoders, q, qd,
                                   effort.copy(), st.status))
        self._update_state(now)

    # --------------------------------------------------------------- timers
    def poll(self, now: int) -> None:
        """Timers: HELLO retries, handshake timeout, link loss, staleness,
        heartbeat and command keep-alive."""
        if self.state == LinkState.DISCONNECTED or self.reopen_requested:
            return
        c = self.config
        if not self.configured:
            if now - self._hello_start >= c.handshake_timeout_ms * _MS:
                self.on_event("warn", f"no HELLO_ACK within {c.handshake_timeout_ms:g} ms; reopening the port")
                self.reopen_requested = True
            elif now - self._hello_tx >= c.hello_retry_ms * _MS:
                self._send_hello(now)
            return
        if now - self._last_rx >= c.link_timeout_ms * _MS:
            self.on_event("warn", f"no valid frame for {c.link_timeout_ms:g} ms: link lost, re-handshaking")
            self._send(P.Command.disable(), now)
            self._applied = np.zeros(N)
            self._update_state(now, force=LinkState.CONNECTED)
            self._start_handshake(now)
            return
        if not self.stale and now - self._last_state >= self._stale_ns:
            self.stale = True
            self.counts["stale_events"] += 1
            self.on_event("warn", f"no STATE for {self._stale_ns / _MS:g} ms: joint state stale, outputs disabled")
            self._command(now)
        if now - self._last_hb >= c.heartbeat_ms * _MS:
            self._heartbeat(now)
        wanted = self._drive_wanted(now)
        period = c.keepalive_ms if wanted else c.idle_command_ms
        if now - self._last_cmd >= period * _MS or (self._driving and not wanted):
            self._command(now)          # at once when driving must stop (stale effort, latch)
        self._update_state(now)

    def _heartbeat(self, now: int) -> None:
        s, t = self.stats, self.rx_seq
        self._send(P.Heartbeat(uptime_ms=(now // _MS) & 0xFFFF_FFFF, rx_frames_ok=s.frames_ok & 0xFFFF_FFFF,
                               rx_crc_errors=s.crc_errors & 0xFFFF, rx_resyncs=s.resyncs & 0xFFFF,
                               rx_seq_lost=(self._lost_total + t.lost) & 0xFFFF,
                               rx_seq_late=(t.duplicates + t.late) & 0xFFFF), now)
        self._last_hb = now

    def _latched(self) -> int:
        return self.device_status & _LATCHES

    def _drive_wanted(self, now: int) -> bool:
        return (self.configured and not self.stale and self.enabled and not self.estop
                and self._torque_ns is not None
                and now - self._torque_ns <= self.config.command_timeout_ms * _MS
                and not self._latched())

    def _command(self, now: int) -> None:
        latched = self._latched()
        applied = np.zeros(N)
        if self.estop:
            cmd = P.Command.estop()
        elif latched and self.enabled and not self.stale:
            may_clear = self._clear_pending or (latched == _WATCHDOG and self.config.rearm_after_watchdog)
            # one CLEAR_FAULTS at a time: again once the myRIO processed the last
            # one and still reports the latch, or when it was lost (not acknowledged
            # within idle_command_ms)
            resend = self._clear_seq is None or now - self._clear_ns >= self.config.idle_command_ms * _MS or (
                self._last_cmd_seq is not None and P.wrap_delta(self._last_cmd_seq, self._clear_seq) >= 0)
            cmd = P.Command.disable(clear_faults=bool(may_clear and resend))
        elif self._drive_wanted(now):
            act = self.actuator.command(self._torque, self._qdot)
            cmd = P.Command.pwm(act.duties)
            applied = act.applied
            if act.saturated:
                self.counts["saturated_commands"] += 1
        else:
            cmd = P.Command.disable()
        seq = self._send(cmd, now)
        if cmd.flags & _CLEAR:
            self._clear_seq, self._clear_ns = seq, now
        self._applied = applied
        self._driving = bool(cmd.flags & P.CommandFlags.ENABLE)
        self._last_cmd = now
        self.counts["commands"] += 1
        self._win["commands"] += 1
        self._tx[seq] = (now, applied)
        self._tx_order.append(seq)
        while len(self._tx_order) > 256:
            self._tx.pop(self._tx_order.popleft(), None)

    def _update_state(self, now: int, force: LinkState | None = None) -> None:
        if force is not None:
            self._set_state(force)
        elif self.state != LinkState.DISCONNECTED:
            driving = self._drive_wanted(now) and bool(self.device_status & _ENABLED)
            self._set_state(LinkState.ACTIVE if driving else LinkState.CONNECTED)

    # ---------------------------------------------------------- diagnostics
    def diagnostics(self, now: int) -> dict[str, float]:
        """The BRIDGE_STATUS_FIELDS (without ``stamp`` and ``rejected_efforts``)
        over the window since the previous call, which starts a new one."""
        w, self._win = self._win, self._new_window(now)
        s = self.stats
        span = max((now - w["t0"]) / 1e9, 1e-9)
        crc = s.crc_errors - self._crc_at_window
        self._crc_at_window = s.crc_errors
        denom = w["frames"] + w["lost"] + crc
        quality = 0.0 if (self.stale or not self.configured or denom == 0) else w["frames"] / denom
        rtt = np.array(w["rtt"]) if w["rtt"] else None
        hb = self.device_hb
        return {
            "state": float(self.state), "configured": float(self.configured), "stale": float(self.stale),
            "enabled": float(self.enabled), "estop": float(self.estop), "device_status": float(self.device_status),
            "link_quality": quality, "state_rate_hz": w["states"] / span, "command_rate_hz": w["commands"] / span,
            "rtt_us_p50": float(np.median(rtt)) if rtt is not None else math.nan,
            "rtt_us_p99": float(np.percentile(rtt, 99)) if rtt is not None else math.nan,
            "rtt_us_max": float(rtt.max()) if rtt is not None else math.nan,
            "crc_errors": float(s.crc_errors), "resyncs": float(s.resyncs), "bytes_discarded": float(s.bytes_discarded),
            "seq_lost": float(self._lost_total + self.rx_seq.lost),
            "device_crc_errors": float(hb.rx_crc_errors) if hb else 0.0,
            "device_seq_lost": float(hb.rx_seq_lost) if hb else 0.0,
            **{k: float(self.counts[k]) for k in ("nacks", "watchdog_trips", "stale_events", "reconnects",
                                                  "handshakes", "saturated_commands")},
        }
