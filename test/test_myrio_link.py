"""The myRIO link with real processes over a real pty: the emulator
(``python -m dar_sim.myrio.emulator --pty``, its own pty pair and a symlink to
the slave), a raw protocol host, the bridge's ROS-free transport, and the
``myrio_bridge`` node (marker ``ros``). Every wait polls with a timeout.

Timing bounds allow for this 2-core VM, where the emulator's 1 kHz loop is
sometimes late by tens of ms when other processes run (its status file
reports ``late_max_ms``); the watchdog bound is checked on the emulator's
own clock as well as from the host.
"""
from __future__ import annotations

import json
import math
import os
import random
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from dar_control.hardware import protocol as P
from dar_control.hardware.bridge_core import BRIDGE_STATUS_FIELDS, Actuator, Backoff, LinkState
from dar_control.hardware.session import HostSession
from dar_control.hardware.transport import SerialLink
from dar_sim.myrio.link import write_control
from ros_harness import REPO, NodeProcess, wait_until

Q0 = np.array([0.0, 5 * math.pi / 6, math.pi, -5 * math.pi / 6])
START_TIMEOUT = 120.0      # the emulator builds the scenario and loads numba caches
WATCHDOG_S = 0.050
SCHED_SLACK_S = 0.030      # scheduling allowance on a loaded 2-core VM


class Emulator:
    def __init__(self, tmp_path: Path, *args: str, start=None):
        self.link = tmp_path / "myrio"
        self.status_path = tmp_path / "emu_status.json"
        self.control_path = tmp_path / "emu_control.json"
        argv = [sys.executable, "-m", "dar_sim.myrio.emulator", "--pty", "--link", str(self.link),
                "--status-file", str(self.status_path), "--control", str(self.control_path), *args]
        self.proc = start(argv, name="emulator") if start else \
            NodeProcess(argv, dict(os.environ), tmp_path / "emulator.log")
        self.proc.wait_for_output("serving", timeout=START_TIMEOUT)

    def status(self) -> dict:
        try:
            return json.loads(self.status_path.read_text())
        except (OSError, ValueError):
            return {}

    def wait(self, pred, timeout: float, what: str) -> dict:
        def ok():
            s = self.status()
            return s if s and pred(s) else None
        return wait_until(ok, timeout, f"emulator: {what}")

    def control(self, **kw) -> None:
        write_control(self.control_path, **kw)

    def stop(self) -> None:
        if self.proc.alive():
            self.proc.stop()


@pytest.fixture
def emulator(tmp_path):
    emus = []

    def make(*args: str) -> Emulator:
        e = Emulator(tmp_path, *args)
        emus.append(e)
        return e
    yield make
    for e in emus:
        e.stop()


class RawHost:
    """A minimal host written straight from docs/myrio_protocol.md."""

    def __init__(self, path: Path):
        self.port = serial.serial_for_url(str(path), timeout=0.002)
        self.port.reset_input_buffer()
        self.dec = P.StreamDecoder()
        self.seq = 0

    def send(self, msg) -> tuple[int, float]:
        seq = self.seq
        self.port.write(P.encode(msg, seq))
        self.seq = (seq + 1) % P.SEQ_MODULO
        return seq, time.monotonic()

    def pump(self) -> list[tuple[float, P.Frame]]:
        data = self.port.read(self.port.in_waiting or 1)
        t = time.monotonic()
        return [(t, f) for f in self.dec.feed(data)]

    def until(self, pred, timeout: float, what: str) -> tuple[float, P.Frame]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, f in self.pump():
                if pred(f.msg):
                    return t, f
        raise TimeoutError(f"no {what} within {timeout:g} s")

    def handshake(self) -> P.HelloAck:
        seq, _ = self.send(P.Hello())
        _, f = self.until(lambda m: isinstance(m, P.HelloAck) and m.hello_seq == seq, 2.0, "HELLO_ACK")
        return f.msg

    def close(self) -> None:
        self.port.close()


def is_state(m, flag: int = 0, clear: int = 0) -> bool:
    return isinstance(m, P.State) and (m.status & flag) == flag and not m.status & clear


# ===================================================== emulator, raw host
@pytest.mark.realtime
def test_emulator_zeroes_pwm_within_its_watchdog_when_the_host_goes_silent(emulator):
    emu = emulator("--watchdog-ms", "50")
    host = RawHost(emu.link)
    try:
        ack = host.handshake()
        assert ack.accepted and ack.config.watchdog_ms == 50
        duties = (2500, -2500, 1000, -1000)
        t_end = time.monotonic() + 0.3
        last_cmd = time.monotonic()
        enabled_seen = False
        while time.monotonic() < t_end:              # one command per STATE, like the bridge
            for _, f in host.pump():
                if isinstance(f.msg, P.State):
                    enabled_seen |= bool(f.msg.status & P.StatusFlags.ENABLED)
                    _, last_cmd = host.send(P.Command.pwm(duties))
        assert enabled_seen
        # the host goes silent
        t_trip, f = host.until(lambda m: is_state(m, P.StatusFlags.WATCHDOG), 2.0, "STATE with WATCHDOG")
        assert not f.msg.status & P.StatusFlags.ENABLED
        assert WATCHDOG_S - 0.002 <= t_trip - last_cmd <= WATCHDOG_S + SCHED_SLACK_S, t_trip - last_cmd
        s = emu.wait(lambda s: s["device"]["watchdog_trip_time"] is not None, 5.0, "watchdog trip recorded")
        d = s["device"]
        assert d["duties"] == [0, 0, 0, 0] and not d["enabled"] and d["watchdog_latched"]
        assert WATCHDOG_S <= d["watchdog_trip_time"] - d["last_cmd_time"] <= WATCHDOG_S + SCHED_SLACK_S
        # re-arming takes CLEAR_FAULTS, then ENABLE
        seq, _ = host.send(P.Command.pwm(duties))
        host.until(lambda m: isinstance(m, P.Nack) and m.code == P.NackCode.LATCHED and m.rejected_seq == seq,
                   2.0, "NACK LATCHED")
        host.send(P.Command.disable(clear_faults=True))
        host.until(lambda m: is_state(m, clear=P.StatusFlags.WATCHDOG), 2.0, "latch cleared")
        seq, _ = host.send(P.Command.pwm(duties))
        host.until(lambda m: is_state(m, P.StatusFlags.ENABLED) and m.last_cmd_seq == seq, 2.0, "ENABLED again")
    finally:
        host.close()


@pytest.mark.realtime
def test_emulator_survives_garbage_and_corrupted_frames_from_the_host(emulator):
    emu = emulator()
    host = RawHost(emu.link)
    rng = random.Random(7)
    try:
        host.handshake()
        good = P.encode(P.Command.disable(), 0)
        for _ in range(200):
            junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 120)))
            bad = bytearray(good)
            bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
            false_header = b"\xa5\x5a" + bytes([rng.randrange(256), rng.randrange(256)])
            host.port.write(junk + bytes(bad) + false_header)
        ack = host.handshake()                                   # still answers, after the idle flush
        assert ack.accepted
        s = emu.wait(lambda s: s["device"]["rx"]["crc_errors"] > 0, 5.0, "receive errors counted")
        rx = s["device"]["rx"]
        assert rx["bytes_discarded"] > 1000 and rx["resyncs"] > 0
        assert emu.proc.alive()
    finally:
        host.close()


@pytest.mark.realtime
def test_emulator_link_file_and_sigusr1_silence(tmp_path):
    link_file = tmp_path / "myrio.path"
    argv = [sys.executable, "-m", "dar_sim.myrio.emulator", "--pty", "--link-file", str(link_file),
            "--silence-s", "0.5"]
    proc = NodeProcess(argv, dict(os.environ), tmp_path / "emulator.log")
    try:
        proc.wait_for_output("serving", timeout=START_TIMEOUT)
        path = Path(link_file.read_text().strip())
        assert path.exists() and str(path).startswith("/dev/pts/")
        host = RawHost(path)
        try:
            host.handshake()
            gap_start, _ = host.until(lambda m: isinstance(m, P.State), 1.0, "STATE")
            proc.send_signal(signal.SIGUSR1)
            t0 = time.monotonic()
            while time.monotonic() - t0 < 5.0:           # find the gap in the STATE stream
                for t, f in host.pump():
                    if isinstance(f.msg, P.State):
                        if t - gap_start > 0.3:
                            assert t - gap_start < 1.5
                            return
                        gap_start = t
            raise AssertionError("no STATE gap of 0.3-1.5 s after SIGUSR1")
        finally:
            host.close()
    finally:
        proc.stop()


# ===================================================== ROS-free transport
@pytest.mark.realtime
def test_serial_link_reconnects_after_unplug_and_replug(emulator):
    emu = emulator()
    events = []
    session = HostSession(on_event=lambda lvl, txt: events.append(txt))
    link = SerialLink(str(emu.link), session, backoff=Backoff(0.02, 0.2)).start()
    try:
        wait_until(lambda: session.configured and not session.stale, 10.0, "first handshake")
        emu.control(unplug_s=1.0)
        wait_until(lambda: session.state == LinkState.DISCONNECTED, 5.0, "DISCONNECTED after unplug")
        wait_until(lambda: session.configured and session.counts["handshakes"] == 2, 10.0, "handshake after re-plug")
        assert session.counts["reconnects"] >= 2 and link.open_errors >= 1
        assert link.running
    finally:
        link.stop()


# ===================================================== the ROS node
def _status(msg) -> dict:
    return dict(zip(BRIDGE_STATUS_FIELDS, msg.data))


@pytest.fixture
def rig(ros_env, tmp_path):
    """Emulator + probe; ``rig.bridge(*params)`` starts the node on the emulator's link."""
    from sensor_msgs.msg import JointState as joint_state_type
    from std_msgs.msg import Float64MultiArray as float_array_type

    from dar_control.hardware.bridge_node import BRIDGE_STATUS

    class Rig:
        JS = "/dar/joint_states"
        ST = BRIDGE_STATUS
        JointState = joint_state_type
        Float64MultiArray = float_array_type

        def __init__(self):
            self.emu = None
            self.probe = ros_env.probe()
            self.probe.subscribe(self.JS, joint_state_type)
            self.probe.subscribe(self.ST, float_array_type)

        def start(self, *emu_args: str) -> "Rig":
            self.emu = Emulator(tmp_path, *emu_args, start=ros_env.start)
            return self

        def bridge(self, *params: str, params_file: str | None = None) -> NodeProcess:
            args = ["--ros-args"] + (["--params-file", params_file] if params_file else [])
            args += ["-p", f"port:={self.emu.link}", "-p", "status_rate_hz:=20.0", "-p", "reconnect_max_s:=0.2"]
            for p in params:
                args += ["-p", p]
            self.node = ros_env.start_module("dar_control.hardware.bridge_node", *args, name="myrio_bridge")
            return self.node

        # 60 s: the first wait also covers the bridge's start-up, which took
        # over 15 s on a fresh checkout in a slow phase of the CI VM
        def status(self, pred, timeout=60.0, clear=True):
            if clear:
                self.probe.clear(self.ST)
            msg = self.probe.wait_for_messages(self.ST, float_array_type, 1, timeout,
                                               predicate=lambda m: pred(_status(m)))[0]
            return _status(msg)

        def joint_states(self, n=1, timeout=60.0, clear=True):
            if clear:
                self.probe.clear(self.JS)
            return self.probe.wait_for_messages(self.JS, joint_state_type, n, timeout)

        def effort_publisher(self, tau):
            """Publish ``tau`` on /dar/effort_applied at 100 Hz until the returned event is set."""
            stop = threading.Event()
            msg = float_array_type(data=[float(x) for x in tau])

            def loop():
                while not stop.wait(0.01):
                    self.probe.publish("/dar/effort_applied", msg)
            threading.Thread(target=loop, daemon=True).start()
            return stop
    return Rig()


@pytest.mark.ros
@pytest.mark.realtime
def test_bridge_publishes_drives_and_disables_on_exit(rig):
    rig.start()
    node = rig.bridge(params_file=str(REPO / "config" / "hardware.yaml"))   # bring-up limits 0.5 N m, 30 %
    js = rig.joint_states(5)[-1]
    assert list(js.name) == ["q1", "q2", "q3", "q4"]
    np.testing.assert_allclose(js.position, Q0, atol=2e-3)       # 4096 counts/rev, held by the brake
    assert list(js.effort) == [0.0] * 4
    st = rig.status(lambda s: s["configured"] == 1)
    assert st["state"] == LinkState.CONNECTED and st["enabled"] == 0
    tau = [0.3, -0.2, 0.1, 0.0]
    stop = rig.effort_publisher(tau)
    try:
        res = rig.probe.set_parameters("/myrio_bridge", {"enabled": True})
        assert res[0].successful, res[0].reason
        rig.status(lambda s: s["state"] == LinkState.ACTIVE)
        s = rig.emu.wait(lambda s: s["device"]["enabled"], 10.0, "outputs enabled")
        assert tuple(s["device"]["duties"]) == Actuator().command(tau).duties
        drive = rig.probe.wait_for_messages(rig.JS, rig.JointState, 1, 10.0, predicate=lambda m: any(m.effort))[0]
        np.testing.assert_allclose(drive.effort, tau, atol=2e-3)
        bad = rig.probe.set_parameters("/myrio_bridge", {"torque_limit": [1.0, -1.0, 1.0, 1.0]})
        assert not bad[0].successful
        # stop the node while efforts still flow: only its exit path can disable the outputs
        trips = rig.emu.status()["device"]["watchdog_trips"]
        assert node.stop() == 0
        s = rig.emu.wait(lambda s: not s["device"]["enabled"], 5.0, "outputs disabled after the bridge exits")
        assert s["device"]["duties"] == [0, 0, 0, 0]
        assert s["device"]["watchdog_trips"] == trips   # disabled by the bridge, not by the watchdog
    finally:
        stop.set()


@pytest.mark.ros
@pytest.mark.realtime
def test_bridge_flags_stale_when_the_emulator_goes_silent_and_recovers(rig):
    rig.start()
    rig.bridge()
    rig.joint_states(5)
    rig.status(lambda s: s["configured"] == 1 and s["stale"] == 0)
    rig.emu.control(silent_s=1.5)
    stale = rig.status(lambda s: s["stale"] == 1)
    assert stale["stale_events"] >= 1 and stale["link_quality"] == 0.0
    # while silent: status keeps coming, joint states do not
    n0 = len(rig.probe.messages(rig.JS))
    rig.probe.clear(rig.ST)
    statuses = rig.probe.wait_for_messages(rig.ST, rig.Float64MultiArray, 8, 5.0)
    if all(_status(m)["stale"] == 1 for m in statuses):
        assert len(rig.probe.messages(rig.JS)) - n0 <= 1      # at most one already in flight
    back = rig.status(lambda s: s["stale"] == 0 and s["configured"] == 1, timeout=15.0)
    assert back["handshakes"] >= 2          # 1.5 s > link_timeout_ms: re-handshake on return
    rig.joint_states(5)


@pytest.mark.ros
@pytest.mark.realtime
def test_bridge_reconnects_after_unplug_and_replug(rig):
    rig.start()
    rig.bridge()
    rig.joint_states(3)
    rig.status(lambda s: s["configured"] == 1)
    rig.emu.control(unplug_s=1.0)
    gone = rig.status(lambda s: s["state"] == LinkState.DISCONNECTED)
    assert gone["stale"] == 1
    back = rig.status(lambda s: s["configured"] == 1 and s["stale"] == 0, timeout=15.0)
    assert back["reconnects"] >= 2 and back["handshakes"] >= 2
    js = rig.joint_states(5)[-1]
    np.testing.assert_allclose(js.position, Q0, atol=2e-3)
    assert rig.node.alive()


@pytest.mark.ros
@pytest.mark.realtime
def test_bridge_counts_corrupted_bytes_and_never_delivers_them(rig):
    rig.start("--corrupt", "0.002", "--drop", "0.01", "--seed", "3")
    rig.bridge("stale_ms:=200.0")
    rig.joint_states(3)
    for _ in range(3):
        rig.emu.control(garbage=4000)
        rig.status(lambda s: s["crc_errors"] > 0 or s["bytes_discarded"] > 0, timeout=10.0)
    st = rig.status(lambda s: s["crc_errors"] > 10 and s["seq_lost"] > 0 and s["configured"] == 1, timeout=20.0)
    assert st["bytes_discarded"] > 4000 and st["resyncs"] > 0
    assert 0.0 < st["link_quality"] < 1.0
    msgs = rig.joint_states(200, timeout=20.0)
    pos = np.array([m.position for m in msgs])
    assert np.all(np.isfinite(pos)) and np.abs(pos - Q0).max() < 2e-3   # a corrupted frame never got through
    assert rig.node.alive() and rig.emu.proc.alive()


@pytest.mark.ros
def test_every_hardware_yaml_key_is_a_declared_parameter():
    """rclpy ignores undeclared names in a params file: a typo would pass silently."""
    from dar_control.hardware.bridge_core import load_hardware_yaml
    from dar_control.hardware.bridge_node import SPECS
    names = {sp.name for sp in SPECS}
    flat = load_hardware_yaml()
    assert set(flat) <= names, sorted(set(flat) - names)
    assert names <= set(flat), sorted(names - set(flat))    # the file documents every parameter



@pytest.mark.ros
@pytest.mark.realtime
def test_bridge_holds_the_outputs_until_its_joint_states_have_their_readers(rig, ros_env):
    """min_subscribers: `enabled` drives only once that many readers listen (the
    session's recorder, controller and fault injector), so no loop runs unrecorded."""
    rig.start()
    rig.bridge("enabled:=true", "min_subscribers:=2")
    rig.joint_states(3)                                        # the rig's probe: one reader
    assert rig.status(lambda s: s["configured"] == 1)["enabled"] == 0
    second = ros_env.probe("second_reader")
    second.subscribe(rig.JS, rig.JointState)
    assert rig.status(lambda s: s["enabled"] == 1)["enabled"] == 1
