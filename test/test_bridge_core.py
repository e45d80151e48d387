"""The myRIO bridge's core without ROS and without a port: calibration round
trips, the torque -> PWM map and its saturation, back-off and clock mapping,
and the host session driven against the device session (dar_sim.myrio.device)
on a simulated clock."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dar_control.errors import ConfigError, DomainError
from dar_control.hardware import protocol as P
from dar_control.hardware.bridge_core import (BRIDGE_STATUS_FIELDS, DUTY_SCALE, Actuator, Backoff, ClockSync,
                                              JointCalibration, LinkState, TorquePwmMap, actuator_from_params,
                                              load_hardware_yaml)
from dar_control.hardware.session import HostSession, SessionConfig
from dar_sim.myrio.device import DeviceSession

Q0 = np.array([0.0, 5 * math.pi / 6, math.pi, -5 * math.pi / 6])
MS = 1_000_000

calibrations = st.builds(
    JointCalibration,
    counts_per_rev=st.tuples(*[st.sampled_from([1000, 2048, 4096, 16384])] * 4),
    gear_ratio=st.lists(st.floats(0.5, 100.0), min_size=4, max_size=4),
    encoder_sign=st.lists(st.sampled_from([-1.0, 1.0]), min_size=4, max_size=4),
    zero_offset=st.lists(st.floats(-4.0, 4.0), min_size=4, max_size=4),
    joint_mapping=st.sampled_from(["magician", "direct"]))


# ------------------------------------------------------------ calibration
def test_magician_mapping_hand_derived():
    """q1 = 90° − J2 and q1 + q2 = J3 (DESIGN §8), with J = sign·φ + offset."""
    cal = JointCalibration(encoder_sign=[1, 1, 1, 1], zero_offset=[0, 0, 0, 0])
    # channel 0 a quarter turn (J2 = 90°), channel 1 an eighth (J3 = 45°),
    # channel 2 at zero (J2 = 0), channel 3 half a turn (J3 = 180°)
    q = cal.counts_to_q([1024, 512, 0, 2048])
    np.testing.assert_allclose(q[:2], [0.0, math.pi / 4], atol=1e-12)            # q1 = 90° − 90°, q2 = 45° − q1
    np.testing.assert_allclose(q[2:], [math.pi / 2, math.pi / 2], atol=1e-12)    # q3 = 90° − 0, q4 = 180° − q3


def test_default_calibration_reads_the_same_counts_on_both_arms_at_q0():
    """Arm 2 faces arm 1: signs −1 and π on channel 3 make the arms read alike."""
    counts = JointCalibration().q_to_counts(Q0)
    assert counts.tolist() == [1024, 1707, 1024, 1707]


@settings(max_examples=200, deadline=None)
@given(cal=calibrations, counts=st.lists(st.integers(-2**24, 2**24), min_size=4, max_size=4))
def test_counts_to_q_to_counts_is_exact(cal, counts):
    assert cal.q_to_counts(cal.counts_to_q(counts)).tolist() == counts


@settings(max_examples=200, deadline=None)
@given(cal=calibrations, q=st.lists(st.floats(-7.0, 7.0), min_size=4, max_size=4))
def test_q_to_counts_to_q_within_resolution(cal, q):
    back = cal.counts_to_q(cal.q_to_counts(q))
    # rounding each channel by at most half a count, mixed through T
    bound = 0.5 * np.abs(cal.T) @ cal.rad_per_count + 1e-9
    assert np.all(np.abs(back - np.asarray(q)) <= bound)


@settings(max_examples=100, deadline=None)
@given(cal=calibrations, tau=st.lists(st.floats(-5, 5), min_size=4, max_size=4),
       qd=st.lists(st.floats(-5, 5), min_size=4, max_size=4))
def test_torque_mapping_conserves_power(cal, tau, qd):
    """Virtual work: τ_φ·φ̇ = τ_q·q̇, and the two maps are inverse."""
    tau, qd = np.array(tau), np.array(qd)
    assert np.dot(cal.channel_torque(tau), cal.channel_rate(qd)) == pytest.approx(np.dot(tau, qd), abs=1e-9)
    np.testing.assert_allclose(cal.joint_torque(cal.channel_torque(tau)), tau, atol=1e-12)


@pytest.mark.parametrize("kw, match", [
    ({"counts_per_rev": (4096, 0, 4096, 4096)}, "counts_per_rev"),
    ({"encoder_sign": [1, 0.5, 1, 1]}, "encoder_sign"),
    ({"gear_ratio": [1, 1, -2, 1]}, r"gear_ratio\[2\]"),
    ({"zero_offset": [0, math.nan, 0, 0]}, "zero_offset"),
    ({"joint_mapping": "scara"}, "joint_mapping"),
])
def test_calibration_refuses_bad_values(kw, match):
    with pytest.raises(DomainError, match=match):
        JointCalibration(**kw)


# ------------------------------------------------------------ torque map
MAPS = [TorquePwmMap(),
        TorquePwmMap(torque_per_duty=[6, 4, 6, 4], deadband=[0.05, 0.0, 0.02, 0.1], friction_offset=[0.1, 0, 0.2, 0],
                     back_emf=[0.02, 0.0, 0.01, 0.05], pwm_sign=[1, -1, 1, -1], duty_limit=[1, 1, 0.8, 1])]


@pytest.mark.parametrize("tmap", MAPS)
@settings(max_examples=200, deadline=None)
@given(tau=st.lists(st.floats(-3.0, 3.0), min_size=4, max_size=4),
       w=st.lists(st.floats(-3.0, 3.0), min_size=4, max_size=4))
def test_torque_pwm_round_trip(tmap, tau, w):
    """Unsaturated: the inverse map returns the torque to the duty quantum."""
    duty, sat = tmap.duty(tau, w)
    back = tmap.torque(duty, w)
    quantum = tmap.torque_per_duty / DUTY_SCALE            # 1 count of 1/100 %
    ok = ~sat
    assert np.all(np.abs(back - np.asarray(tau))[ok] <= quantum[ok] * (1 + tmap.deadband[ok] / tmap.deadband_blend))


def test_torque_pwm_saturation_and_limits():
    tmap = TorquePwmMap(duty_limit=[1.0, 0.5, 1.0, 0.3])
    duty, sat = tmap.duty([100.0, 100.0, -100.0, 0.5])
    assert duty.tolist()[:3] == [10000, 5000, -10000]
    assert sat.tolist() == [True, True, True, False]
    assert np.all(np.abs(duty) <= (tmap.duty_limit * DUTY_SCALE).round())


def test_torque_pwm_deadband_zero_and_sign():
    tmap = TorquePwmMap(deadband=[0.03] * 4, deadband_blend=0.005, torque_per_duty=[6.0] * 4)
    duty, _ = tmap.duty([0.0, 0.1, -0.1, 1e-6])
    assert duty[0] == 0
    # 0.1 N m: 0.1/6 = 1.67 % plus the full 3 % deadband
    assert duty[1] == round((0.1 / 6 + 0.03) * DUTY_SCALE) and duty[2] == -duty[1]
    assert 0 <= duty[3] <= 1                               # ramped inside the blend band: no jump at zero
    flipped, _ = TorquePwmMap(pwm_sign=[-1, 1, 1, 1]).duty([0.1, 0.1, 0.1, 0.1])
    assert flipped[0] == -flipped[1]


def test_torque_pwm_refuses_nan_and_bad_map():
    with pytest.raises(DomainError, match="tau_ch"):
        TorquePwmMap().duty([0.0, math.nan, 0.0, 0.0])
    with pytest.raises(DomainError, match="duty_limit"):
        TorquePwmMap(duty_limit=[1.0, 1.5, 1.0, 1.0])
    with pytest.raises(DomainError, match="pwm_sign"):
        TorquePwmMap(pwm_sign=[1, 1, 0, 1])


def test_actuator_limits_torque_and_reports_applied():
    act = Actuator(torque_limit=[0.5] * 4)
    a = act.command([2.0, -0.1, 0.2, -3.0], np.zeros(4))
    assert a.saturated
    np.testing.assert_allclose(a.applied, [0.5, -0.1, 0.2, -0.5], atol=2e-3)
    np.testing.assert_allclose(act.applied(a.duties, np.zeros(4)), a.applied)
    with pytest.raises(DomainError, match="tau_q"):
        act.command([0.0, 0.0, math.inf, 0.0])
    with pytest.raises(DomainError, match="wrong shape"):
        act.command([0.0, 0.0, 0.0])


# ------------------------------------------------------------ hardware.yaml
def test_hardware_yaml_matches_the_core_defaults():
    """config/hardware.yaml builds; it differs from the defaults only in the
    bring-up limits (torque_limit, torque_map.duty_limit)."""
    flat = load_hardware_yaml()
    act = actuator_from_params(flat)
    ref = Actuator()
    for name in ("counts_per_rev", "gear_ratio", "encoder_sign", "zero_offset", "joint_mapping"):
        assert np.array_equal(getattr(act.calibration, name), getattr(ref.calibration, name)), name
    for name in ("torque_per_duty", "deadband", "friction_offset", "back_emf", "pwm_sign"):
        assert np.array_equal(getattr(act.torque_map, name), getattr(ref.torque_map, name)), name
    assert np.all(act.torque_limit <= 1.0) and np.all(act.torque_map.duty_limit <= 0.5)


def test_hardware_params_refuse_unknown_keys():
    with pytest.raises(ConfigError, match="calibration.gear"):
        actuator_from_params({"calibration.gear": [1, 1, 1, 1]})


# ------------------------------------------------------------ policies
def test_backoff_doubles_to_its_cap_and_resets():
    b = Backoff(0.05, 0.3)
    assert [b.next_delay() for _ in range(5)] == pytest.approx([0.05, 0.1, 0.2, 0.3, 0.3])
    b.reset()
    assert b.next_delay() == pytest.approx(0.05)
    with pytest.raises(DomainError):
        Backoff(1.0, 0.5)


def test_clock_sync_removes_jitter_and_slews_never_steps():
    rng = np.random.default_rng(1)
    cs = ClockSync(drift_ppm=0.0)
    offset = 5_000_000_000
    stamps, devs = [], []
    for k in range(2000):
        dev_us = k * 1000
        # ≥ 50 µs in buffers; the first samples waited 7 ms more (a start-up backlog)
        host = dev_us * 1000 + offset + 50_000 + int(rng.exponential(200_000)) + (7_000_000 if k < 5 else 0)
        stamps.append(cs.update(dev_us, host))
        devs.append(dev_us * 1000)
    d_stamp, d_dev = np.diff(stamps), np.diff(devs)
    assert np.all(d_stamp > 0)                                  # never backwards
    assert np.all(np.abs(d_stamp / d_dev - 1.0) <= cs.slew + 1e-9)   # slewed, never stepped
    off = np.array(stamps) - np.array(devs)
    # after the slew, the offset is the least delay seen: constant, within the jitter floor
    assert np.ptp(off[1500:]) < 20_000
    assert off[-1] - offset == pytest.approx(50_000, abs=20_000)


# ------------------------------------------------------------ host session against the device
class Loop:
    """HostSession and DeviceSession wired back to back on a simulated clock."""

    def __init__(self, **cfg):
        self.samples, self.events = [], []
        self.now = 10 * MS
        self.host = HostSession(SessionConfig(**cfg), Actuator(), on_sample=self.samples.append,
                                on_event=lambda lvl, txt: self.events.append((lvl, txt)))
        self.dev = DeviceSession()
        self.counts = (1024, 1707, 1024, 1707)
        self.device_silent = False
        self.host_silent = False
        self.host.opened(self.now)

    def run(self, ms: float, effort=None):
        for _ in range(int(ms)):
            self.now += MS
            t = self.now / 1e9
            out = self.host.take_output()
            if not self.host_silent:
                for b in out:
                    self.dev.receive(b, t)
            frames = self.dev.tick(t, self.counts)
            if effort is not None:
                self.host.set_torque(effort, self.now)
            if self.device_silent:
                self.host.idle(self.now)
            else:
                self.host.receive(b"".join(frames), self.now)


def test_session_handshakes_streams_and_drives():
    lp = Loop()
    lp.run(5)
    assert lp.host.configured and lp.dev.configured
    assert lp.host.state == LinkState.CONNECTED and len(lp.samples) >= 3
    np.testing.assert_allclose(lp.samples[-1].position, JointCalibration().counts_to_q(lp.counts))
    lp.host.set_enabled(True, lp.now)
    lp.run(10, effort=[0.3, 0.0, -0.2, 0.0])
    assert lp.host.state == LinkState.ACTIVE and lp.dev.outputs_live
    tau = Actuator().applied(lp.dev.duties)
    np.testing.assert_allclose(tau, [0.3, 0.0, -0.2, 0.0], atol=2e-3)
    np.testing.assert_allclose(lp.samples[-1].effort, tau, atol=1e-9)


def test_session_stale_effort_disables_and_fresh_effort_resumes():
    lp = Loop(command_timeout_ms=30.0)
    lp.run(5)
    lp.host.set_enabled(True, lp.now)
    lp.run(10, effort=[0.3, 0, 0, 0])
    assert lp.dev.outputs_live
    lp.run(40)                                   # no effort for 40 ms > 30 ms
    assert not lp.dev.outputs_live and lp.host.state == LinkState.CONNECTED
    assert not lp.dev.watchdog_latched           # disabled by the host, not by the watchdog
    lp.run(5, effort=[0.3, 0, 0, 0])
    assert lp.dev.outputs_live


def test_session_goes_stale_when_the_device_is_silent_and_recovers():
    lp = Loop(stale_ms=20.0)
    lp.run(5)
    lp.host.set_enabled(True, lp.now)
    lp.run(5, effort=[0.1, 0, 0, 0])
    n = len(lp.samples)
    lp.device_silent = True
    lp.run(25, effort=[0.1, 0, 0, 0])
    assert lp.host.stale and lp.host.counts["stale_events"] == 1
    assert len(lp.samples) == n                  # nothing published while stale
    assert not lp.dev.outputs_live               # the host disabled the outputs
    lp.device_silent = False
    lp.run(5, effort=[0.1, 0, 0, 0])
    assert not lp.host.stale and len(lp.samples) > n and lp.dev.outputs_live


def test_session_link_loss_rehandshakes_and_handshake_timeout_reopens():
    lp = Loop()
    lp.run(5)
    lp.device_silent = True
    lp.run(510)
    assert not lp.host.configured and any("link lost" in t for _, t in lp.events)
    assert lp.host.state == LinkState.CONNECTED
    lp.device_silent = False
    lp.run(250)                                  # the next HELLO (every 200 ms) is answered
    assert lp.host.configured and lp.host.counts["handshakes"] == 2
    lp.device_silent = True
    lp.run(510 + 2100)
    assert lp.host.reopen_requested


def test_session_rearms_after_a_watchdog_latch():
    lp = Loop()
    lp.run(5)
    lp.host.set_enabled(True, lp.now)
    lp.run(5, effort=[0.1, 0, 0, 0])
    lp.host_silent = True                        # the host stalls: its frames are lost
    lp.run(60, effort=[0.1, 0, 0, 0])
    assert lp.dev.watchdog_latched and not lp.dev.outputs_live
    lp.host_silent = False
    lp.run(20, effort=[0.1, 0, 0, 0])            # CLEAR_FAULTS, then ENABLE
    assert lp.host.counts["watchdog_trips"] == 1
    assert lp.dev.outputs_live and not lp.dev.watchdog_latched


def test_session_estop_latches_until_enabled_rises_again():
    lp = Loop()
    lp.run(5)
    lp.host.set_enabled(True, lp.now)
    lp.run(5, effort=[0.1, 0, 0, 0])
    lp.host.set_estop(True, lp.now)
    lp.run(5, effort=[0.1, 0, 0, 0])
    assert lp.dev.estop_latched and not lp.dev.outputs_live
    lp.host.set_estop(False, lp.now)
    lp.run(30, effort=[0.1, 0, 0, 0])
    assert lp.dev.estop_latched                  # releasing the e-stop does not restart motion
    lp.host.set_enabled(False, lp.now)
    lp.host.set_enabled(True, lp.now)
    lp.run(30, effort=[0.1, 0, 0, 0])
    assert not lp.dev.estop_latched and lp.dev.outputs_live


def test_session_refuses_a_myrio_with_other_encoders():
    lp = Loop()
    lp.dev.encoder_cpr = 2000
    lp.run(5)
    assert not lp.host.configured and lp.host.reopen_requested
    assert any("encoder_cpr 2000" in t for lvl, t in lp.events if lvl == "error")


def test_session_diagnostics_fields():
    lp = Loop()
    lp.run(100)
    d = lp.host.diagnostics(lp.now)
    assert set(d) == set(BRIDGE_STATUS_FIELDS) - {"stamp", "rejected_efforts"}
    assert d["link_quality"] == 1.0 and d["state_rate_hz"] > 0


@settings(max_examples=300, deadline=None)
@given(chunks=st.lists(st.binary(max_size=80), max_size=30))
def test_session_never_raises_on_any_bytes(chunks):
    """Garbage, truncated and foreign frames are counted, never raised."""
    lp = Loop()
    lp.run(3)
    valid = P.encode(P.State(123, (1, 2, 3, 4), 8, 0), 7)
    for i, c in enumerate(chunks):
        lp.now += MS
        lp.host.receive(c + (valid if i % 3 == 0 else b""), lp.now)
        lp.host.idle(lp.now)
    lp.host.diagnostics(lp.now)


@settings(max_examples=200, deadline=None)
@given(chunks=st.lists(st.binary(max_size=80), max_size=30))
def test_device_never_raises_on_any_bytes(chunks):
    dev = DeviceSession()
    t = 0.0
    for c in chunks:
        t += 0.001
        dev.receive(c, t)
        dev.tick(t, (0, 0, 0, 0))
    assert not dev.outputs_live or dev.last_cmd_time is not None


# ------------------------------------------------------------ device watchdog (simulated time)
def test_device_watchdog_zeroes_outputs_after_watchdog_ms():
    dev = DeviceSession(watchdog_max_ms=50)
    dev.receive(P.encode(P.Hello(), 0), 0.0)
    dev.receive(P.encode(P.Command.pwm((2000, -2000, 0, 100)), 1), 0.001)
    dev.tick(0.001, (0, 0, 0, 0))
    assert dev.outputs_live and dev.duties == (2000, -2000, 0, 100)
    dev.tick(0.0505, (0, 0, 0, 0))
    assert dev.outputs_live                          # 49.5 ms: still driven
    out = dev.tick(0.0515, (0, 0, 0, 0))             # 50.5 ms
    assert not dev.outputs_live and dev.duties == (0, 0, 0, 0) and dev.watchdog_latched
    st_ = [P.decode_frame(f).msg for f in out if f[3] == P.MsgType.STATE][0]
    assert st_.status & P.StatusFlags.WATCHDOG and not st_.status & P.StatusFlags.ENABLED
    dev.receive(P.encode(P.Command.pwm((1, 1, 1, 1)), 2), 0.06)       # refused while latched
    assert not dev.outputs_live
    nacks = [P.decode_frame(f).msg for f in dev.tick(0.06, (0,) * 4) if f[3] == P.MsgType.NACK]
    assert nacks and nacks[0].code == P.NackCode.LATCHED
    dev.receive(P.encode(P.Command.disable(clear_faults=True), 3) + P.encode(P.Command.pwm((1, 1, 1, 1)), 4), 0.07)
    assert dev.outputs_live and not dev.watchdog_latched


def test_device_answers_commands_before_hello_with_nack():
    dev = DeviceSession()
    dev.receive(P.encode(P.Command.pwm((1, 1, 1, 1)), 9), 0.0)
    frames = [P.decode_frame(f).msg for f in dev.tick(0.0, (0,) * 4)]
    assert any(isinstance(m, P.Nack) and m.code == P.NackCode.NOT_CONFIGURED for m in frames)
    assert not any(isinstance(m, P.State) for m in frames)


def test_device_adjusts_rate_and_never_raises_watchdog():
    dev = DeviceSession(watchdog_max_ms=30, loop_hz=1000)
    dev.receive(P.encode(P.Hello(P.LinkConfig(state_rate_hz=300, watchdog_ms=100)), 5), 0.0)
    ack = [P.decode_frame(f).msg for f in dev.tick(0.0, (0,) * 4) if f[3] == P.MsgType.HELLO_ACK][0]
    assert ack.result == P.HelloResult.ADJUSTED and ack.hello_seq == 5
    assert ack.config.state_rate_hz == 250 and ack.config.watchdog_ms == 30


# ------------------------------------------------------------ layering
def test_core_imports_without_rclpy():
    code = ("import sys; sys.modules['rclpy'] = None\n"
            "import dar_control.hardware.bridge_core, dar_control.hardware.session, "
            "dar_control.hardware.transport, dar_sim.bench.bridge, dar_sim.myrio.emulator\n"
            "print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
