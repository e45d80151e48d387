"""``myrio_bridge``: the ROS 2 node between the controller graph and the myRIO.

    ros2 run dar_aifo myrio_bridge --ros-args --params-file config/hardware.yaml
    myrio_bridge --ros-args -p port:=/tmp/myrio -p enabled:=true      # the emulator's link

Publishes /dar/joint_states (q1..q4: position, velocity, effort = the torque
being applied) for every fresh STATE frame, and /dar/bridge_status
(Float64MultiArray, one dim ``field:<BRIDGE_STATUS_FIELDS>``) at
``status_rate_hz``. Subscribes /dar/effort_applied (4 torques, N m) and sends
one COMMAND per effort message (plus keep-alives).

Stale state: no joint_states are published while the state is stale (no
fresh STATE for ``stale_ms``): the controller must not act on it, and most
controllers cannot read a flag; /dar/bridge_status ``stale`` = 1 says why.
Publishing resumes with the first fresh STATE (filters re-primed).

Enable / e-stop: the bool parameters ``enabled`` and ``estop`` (runtime:
``ros2 param set /myrio_bridge enabled true``); stale efforts disable the
outputs (docs/hardware_bringup.md). On exit a disable command is written in
the link thread's ``finally`` and by ``on_exit``. The protocol, calibration
and timing rules are in the ROS-free core (bridge_core, session, transport).
"""
from __future__ import annotations

import math
import sys
import time
from typing import Any

import numpy as np

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from dar_control.errors import ConfigError
from dar_control.model import DualArmModel
from dar_control.nodes.messages import JointStateMessage, RawArrayReader, RejectCounter, float_array_msg
from dar_control.nodes.params import ParamSpec, declare_parameters
from dar_control.nodes.runtime import EXIT_ERROR, request_stop, run_node
from dar_control.nodes.shared import RT_PRIORITY_SPEC, realtime_priority, scenario_data
from dar_control.nodes.topics import LATEST_QOS, STATE_QOS, TOPICS
from dar_control.params import JOINT_NAMES, RobotParams
from dar_control.hardware import protocol as P
from dar_control.hardware.bridge_core import (BRIDGE_STATUS_FIELDS, MAPPINGS, NODE_NAME, Actuator, Backoff,
                                              LinkState, actuator_from_params)
from dar_control.hardware.session import FEEDBACK_FILTERS, HostSession, SessionConfig
from dar_control.hardware.transport import SerialLink

BRIDGE_STATUS = "/dar/bridge_status"
STATUS_LABELS = [("field:" + ",".join(BRIDGE_STATUS_FIELDS), len(BRIDGE_STATUS_FIELDS))]
_RO = {"read_only": True}
_4 = {"length": 4}

SPECS: tuple[ParamSpec, ...] = (
    RT_PRIORITY_SPEC,
    ParamSpec("port", "/dev/ttyUSB0", "serial device, pty path or pyserial URL of the myRIO link", **_RO),
    ParamSpec("baud", P.RECOMMENDED_BAUD, "UART baud rate (ignored by ptys)", range=(1200, 12_000_000), **_RO),
    ParamSpec("exclusive", True, "lock the port against a second opener (TIOCEXCL)", **_RO),
    ParamSpec("state_rate_hz", P.DEFAULT_STATE_RATE_HZ, "STATE rate requested in HELLO [Hz]", range=(1, 65535), **_RO),
    ParamSpec("watchdog_ms", P.DEFAULT_WATCHDOG_MS, "myRIO command watchdog requested in HELLO [ms]",
              range=(1, 65535), **_RO),
    ParamSpec("pwm_freq_hz", P.DEFAULT_PWM_FREQ_HZ, "PWM carrier requested in HELLO [Hz]", range=(1, 10_000_000), **_RO),
    ParamSpec("stale_ms", float(P.DEFAULT_STALE_MS), "no fresh STATE this long: state stale, outputs disabled [ms]",
              range=(1.0, 10_000.0), **_RO),
    ParamSpec("link_timeout_ms", float(P.DEFAULT_LINK_TIMEOUT_MS), "no valid frame this long: re-handshake [ms]",
              range=(10.0, 60_000.0), **_RO),
    ParamSpec("handshake_timeout_ms", 2000.0, "no HELLO_ACK this long: reopen the port [ms]",
              range=(100.0, 60_000.0), **_RO),
    ParamSpec("command_timeout_ms", 50.0, "an effort older than this disables the outputs [ms]",
              range=(1.0, 10_000.0), **_RO),
    ParamSpec("reconnect_initial_s", 0.05, "first reconnect delay; doubles per failure [s]", range=(0.001, 60.0), **_RO),
    ParamSpec("reconnect_max_s", 2.0, "longest reconnect delay [s]", range=(0.001, 600.0), **_RO),
    ParamSpec("enabled", False, "drive the motors; a false->true edge also clears the myRIO latches"),
    ParamSpec("min_subscribers", 0, "joint_states readers to wait for before 'enabled' drives the motors (a "
              "session: controller, fault injector, recorder; 0: none) [-]", range=(0, 32), **_RO),
    ParamSpec("estop", False, "latch the myRIO e-stop (clear: estop false, then enabled false->true)"),
    ParamSpec("rearm_after_watchdog", True, "clear a WATCHDOG latch automatically while enabled", **_RO),
    ParamSpec("torque_limit", [5.0] * 4, "|torque| limit per joint, convention A [N m]", range=(0.0, 100.0), **_4),
    ParamSpec("feedback_filter", "observer", "counts -> (q, qdot): observer (tracking filter driven by the "
              "nominal model under the applied torque), tracking (no model) or lowpass (Butterworth, lags "
              "4.5 ms at 50 Hz)", choices=list(FEEDBACK_FILTERS), **_RO),
    ParamSpec("observer_time_constant_ms", 20.0, "memory of the observer [ms]", range=(0.5, 1000.0), **_RO),
    ParamSpec("tracking_time_constant_ms", 6.0, "memory of the model-free tracking filter (longer: smoother, "
              "less robust to loop delay) [ms]", range=(0.5, 100.0), **_RO),
    ParamSpec("params_file", "", "scenario YAML whose robot section is the observer's nominal model "
              "('' = the packaged config/paper.yaml)", **_RO),
    ParamSpec("position_cutoff_hz", 50.0, "lowpass filter: cut-off on q, 0 = off (raw counts chatter) [Hz]",
              range=(0.0, 1e5), **_RO),
    ParamSpec("velocity_cutoff_hz", 50.0, "lowpass filter: cut-off on the velocity estimate, 0 = off [Hz]",
              range=(0.0, 1e5), **_RO),
    ParamSpec("status_rate_hz", 10.0, "rate of /dar/bridge_status [Hz]", range=(0.1, 1000.0), **_RO),
    ParamSpec("log_period_s", 5.0, "period of the summary log line [s]", range=(0.1, 3600.0), **_RO),
    # calibration (bridge_core.JointCalibration)
    ParamSpec("calibration.counts_per_rev", [4096] * 4, "encoder counts per encoder revolution (x4 decoded)",
              range=(1, 2**31 - 1), **_4, **_RO),
    ParamSpec("calibration.gear_ratio", [1.0] * 4, "encoder revolutions per joint revolution",
              range=(1e-6, 1e6), **_4, **_RO),
    ParamSpec("calibration.encoder_sign", [1.0, 1.0, -1.0, -1.0], "+1/-1: Magician angle direction per channel",
              choices=(-1.0, 1.0), **_4, **_RO),
    ParamSpec("calibration.zero_offset", [0.0, 0.0, 0.0, math.pi], "Magician joint angle at count 0 [rad]",
              range=(-100.0, 100.0), **_4, **_RO),
    ParamSpec("calibration.joint_mapping", "magician", "Magician linkage (q1 = pi/2 - J2, q1 + q2 = J3) or direct",
              choices=MAPPINGS, **_RO),
    ParamSpec("calibration.calibrated_on", "", "free text: when, who, how the calibration was measured", **_RO),
    # torque -> PWM (bridge_core.TorquePwmMap)
    ParamSpec("torque_map.torque_per_duty", [6.0] * 4, "joint torque at 100 % duty, at stall [N m]",
              range=(1e-6, 1e4), **_4, **_RO),
    ParamSpec("torque_map.deadband", [0.03] * 4, "duty that just starts the motor [fraction]",
              range=(0.0, 0.5), **_4, **_RO),
    ParamSpec("torque_map.deadband_blend", 0.005, "ramp width of the deadband step [fraction]",
              range=(1e-6, 0.5), **_RO),
    ParamSpec("torque_map.friction_offset", [0.0] * 4, "Coulomb friction feed-forward [N m]",
              range=(0.0, 100.0), **_4, **_RO),
    ParamSpec("torque_map.friction_velocity_band", 0.05, "velocity band of the friction sign [rad/s]",
              range=(1e-6, 100.0), **_RO),
    ParamSpec("torque_map.back_emf", [0.0] * 4, "duty per rad/s (1 / no-load speed at 100 %)",
              range=(0.0, 100.0), **_4, **_RO),
    ParamSpec("torque_map.pwm_sign", [1.0] * 4, "-1 where positive duty turns the counts negative",
              choices=(-1.0, 1.0), **_4, **_RO),
    ParamSpec("torque_map.duty_limit", [1.0] * 4, "|duty| limit per channel [fraction]", range=(0.001, 1.0), **_4),
)


def _check(p: Any) -> str | None:
    if p["reconnect_max_s"] < p["reconnect_initial_s"]:
        return f"reconnect_max_s = {p['reconnect_max_s']} is below reconnect_initial_s = {p['reconnect_initial_s']}"
    if p["stale_ms"] >= p["link_timeout_ms"]:
        return f"stale_ms = {p['stale_ms']} must be below link_timeout_ms = {p['link_timeout_ms']}"
    return None


def _actuator(p: Any) -> Actuator:
    return actuator_from_params({k: (val.tolist() if hasattr(val, "tolist") else val) for k, val in p.items()
                                 if k.startswith(("calibration.", "torque_map.")) or k == "torque_limit"})


def _nominal_dynamics(params_file: str) -> Any:
    """(q, q̇, τ) -> q̈ of the scenario's nominal robot (no object: the observer's
    bias state takes the object, friction and the rest)."""
    model = DualArmModel(RobotParams.from_dict(scenario_data(params_file)["robot"]))
    model.forward_dynamics(np.array(model.robot.q0, dtype=float), np.zeros(4), np.zeros(4))   # load the kernel now
    return model.forward_dynamics


class MyrioBridgeNode(Node):
    def __init__(self, **kwargs: Any):
        super().__init__(NODE_NAME, **kwargs)
        self.params = p = declare_parameters(self, SPECS, check=_check, apply=self._apply)
        self.rt_priority = realtime_priority(p)     # run_node raises the process to it
        log = self.get_logger()
        # Two threads need the GIL at 1 kHz here (the link thread and the
        # executor); CPython hands it over only every switch interval (5 ms by
        # default) when both are busy: 0.5 ms bounds that wait.
        sys.setswitchinterval(5e-4)
        self._ros_minus_mono_ns = self._clock_offset_ns()
        try:
            session = HostSession(SessionConfig(
                link=P.LinkConfig(p["calibration.counts_per_rev"][0].item(), p["pwm_freq_hz"], p["watchdog_ms"],
                                  p["state_rate_hz"]),
                stale_ms=p["stale_ms"], link_timeout_ms=p["link_timeout_ms"],
                handshake_timeout_ms=p["handshake_timeout_ms"], command_timeout_ms=p["command_timeout_ms"],
                feedback_filter=p["feedback_filter"], observer_time_constant_ms=p["observer_time_constant_ms"],
                tracking_time_constant_ms=p["tracking_time_constant_ms"],
                position_cutoff_hz=p["position_cutoff_hz"], velocity_cutoff_hz=p["velocity_cutoff_hz"],
                rearm_after_watchdog=p["rearm_after_watchdog"]),
                _actuator(p).warm_up(), on_sample=self._on_sample, on_event=self._on_event,
                accel_model=_nominal_dynamics(p["params_file"]) if p["feedback_filter"] == "observer" else None)
        except ValueError as err:
            raise ConfigError(f"node '{NODE_NAME}': {err}") from None
        if len(set(p["calibration.counts_per_rev"].tolist())) > 1:
            log.warning("calibration.counts_per_rev differ per joint: the myRIO's encoder_cpr is not checked")
        self._pub_js = self.create_publisher(JointState, TOPICS["joint_states"], STATE_QOS)
        self._js_msg = JointStateMessage(JOINT_NAMES)     # refilled per sample (link thread only)
        self._pub_status = self.create_publisher(Float64MultiArray, BRIDGE_STATUS, STATE_QOS)
        self._rejects = RejectCounter(log, what="effort_applied")
        self._read_effort = RawArrayReader(4, "effort_applied").read     # serialized, fixed offsets
        # the newest effort only: a queued one is late (nodes/topics.py)
        self.create_subscription(Float64MultiArray, TOPICS["effort_applied"], self._on_effort, LATEST_QOS,
                                 raw=True)
        self._link = SerialLink(p["port"], session, baudrate=p["baud"], exclusive=p["exclusive"],
                                backoff=Backoff(p["reconnect_initial_s"], p["reconnect_max_s"]))
        # held until the joint states have their readers: a loop that starts
        # first runs without its recording (seen: the recorder matched 1.1 s
        # late and a 0.5 s session recorded no closed-loop sample)
        self._want_enabled, self._held = p["enabled"], p["min_subscribers"] > 0
        self._link.set_enabled(self._want_enabled and not self._held)
        if self._held:
            self._hold_timer = self.create_timer(0.05, self._release)
        self._link.set_estop(p["estop"])
        self._throttle: dict[str, list[float]] = {}
        self._next_log = 0.0
        self.create_timer(1.0 / p["status_rate_hz"], self._publish_status)
        self._link.start()
        log.info(f"bridge on {p['port']} (enabled={p['enabled']})")

    # ---------------------------------------------------- parameters
    def _apply(self, changed: dict[str, Any]) -> None:
        p = {**self.params, **changed}
        if "torque_limit" in changed or "torque_map.duty_limit" in changed:
            act = _actuator(p)                    # validates again; DomainError refuses the set
            with self._link.lock:
                self._link.session.actuator = act
        if "estop" in changed:
            self._link.set_estop(changed["estop"])
        if "enabled" in changed:
            self._want_enabled = changed["enabled"]
            self._link.set_enabled(self._want_enabled and not self._held)
        self.get_logger().info(f"set {changed}")

    def _release(self) -> None:
        n = self._pub_js.get_subscription_count()
        if n >= self.params["min_subscribers"]:
            self._held = False
            self._hold_timer.cancel()
            state = "enabled" if self._want_enabled else "released"
            self.get_logger().info(f"joint_states has {n} reader(s): outputs {state}")
            self._link.set_enabled(self._want_enabled)

    # ------------------------------------------------------- traffic
    def _on_sample(self, s: Any) -> None:   # link thread
        # the sample instant (host monotonic, ClockSync) on the ROS clock through
        # a fixed offset: reading "now" on both clocks here instead let a GIL wait
        # between the two reads shift stamps by ms, backwards too (measured)
        stamp = max(s.stamp_ns + self._ros_minus_mono_ns, 0)
        self._pub_js.publish(self._js_msg.serialized(stamp, s.position, s.velocity, s.effort))

    def _clock_offset_ns(self) -> int:
        """ROS time − monotonic time [ns], from the closest of a few back-to-back reads."""
        best = None
        for _ in range(5):
            a = time.monotonic_ns()
            r = self.get_clock().now().nanoseconds
            b = time.monotonic_ns()
            if best is None or b - a < best[0]:
                best = (b - a, r - (a + b) // 2)
        return best[1]

    def _on_effort(self, raw: bytes) -> None:
        tau = self._rejects.call(self._read_effort, raw)
        if tau is not None:
            self._link.set_torque(tau)

    def _on_event(self, level: str, text: str) -> None:   # link thread; repeats at most 1/s
        now = time.monotonic()
        last = self._throttle.setdefault(text, [-math.inf, 0])
        if now - last[0] < 1.0:
            last[1] += 1
            return
        extra = f" (+{int(last[1])} more in the last {now - last[0]:.1f} s)" if last[1] else ""
        last[0], last[1] = now, 0
        log = self.get_logger()      # one call site per severity (rclpy refuses to mix them)
        if level == "error":
            log.error(text + extra)
        elif level == "warn":
            log.warning(text + extra)
        else:
            log.info(text + extra)

    def _publish_status(self) -> None:
        if not self._link.running:      # never expected: end the node rather than run blind
            self.get_logger().error("the link thread ended; stopping the bridge")
            request_stop(EXIT_ERROR)
            return
        d = self._link.diagnostics()
        d["stamp"] = self.get_clock().now().nanoseconds * 1e-9
        d["rejected_efforts"] = float(self._rejects.total)
        self._pub_status.publish(float_array_msg([d[f] for f in BRIDGE_STATUS_FIELDS], STATUS_LABELS))
        now = time.monotonic()
        if now >= self._next_log:
            self._next_log = now + self.params["log_period_s"]
            self.get_logger().info(
                f"link {LinkState(int(d['state'])).name.lower()}{' STALE' if d['stale'] else ''}: "
                f"{d['state_rate_hz']:.0f} state/s, {d['command_rate_hz']:.0f} cmd/s, quality "
                f"{d['link_quality']:.3f}, rtt p50 {d['rtt_us_p50']:.0f} us, crc errors {d['crc_errors']:.0f}, "
                f"watchdog trips {d['watchdog_trips']:.0f}, reconnects {d['reconnects']:.0f}")

    def on_exit(self) -> None:
        """run_node's finally: outputs off, port closed."""
        self._link.stop()


def main(args: list[str] | None = None) -> int:
    return run_node(MyrioBridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
