"""``controller`` node: AIFO-FTSMC (dar_control.controllers) or a baseline
(dar_control.registry, parameter ``controller``) on ROS topics.

Subscribes /dar/joint_states and /dar/reference, publishes
/dar/effort_command and /dar/controller_state. A tick runs when a joint
state arrives; in lockstep it waits for the reference with the same stamp
(so the run equals the offline loop), in realtime it takes the latest
reference, moved to the state's stamp along its own derivatives
(trajectory.shift_reference): a planner a few ms late or early would
otherwise step the error by q̇_d times the lag at every hiccup (measured:
0.12-0.3° steps of e3 that saturated the torque). Safety: torque saturated by the core; malformed
messages are rejected and counted; the last command on exit is zero torque.

Stalls (realtime, issue 13; docs/hardware_bringup.md "Stalls"):

- joint states older than ``stale_timeout_s`` (steady clock): zero torque
  (the watchdog), as the myRIO does without commands;
- after a stale spell, a joint state stamped more than ``stale_timeout_s``
  before it arrives (a backlog delivered after a stop) is skipped, not
  answered late;
- a stale reference (none arrived for ``stale_timeout_s``, or the newest
  stamped that much before the state) with fresh joint states: the last
  point, moved on by at most ``stale_timeout_s``, is held with
  q̇_d = q̈_d = 0 (logged once);
  the reference followed comes to rest there, and back onto the path when
  it is fresh again, over ``hold_s`` each (or what a re-entry under way has
  left, if longer), from the reference followed last (C², so e does not step);
- the gap is bridged explicitly, not by ticking the core through it: the
  core sees the true (long) dt of the first state after a gap, and the
  reference it follows is moved onto the measured state and back onto the
  path over ``reentry_s`` (at least the gap's length, at most 2 s) by a
  quintic (dar_control.reentry) when the states resume after a gap longer
  than ``stale_timeout_s`` (this node or the plant stopped). e = ė = 0 at the
  re-entry, so nothing winds up (Û, the SOE memories and ∫ e see a
  continuous error). Measured offline (300 ms of zero torque at t = 3 s):
  resuming on the path gave 700-940° of error (the core reset: 40-160°); with
  the nominal dt instead of the long one, 3-5 N·m torque steps; this way
  ≤ 0.3° of controller error and ≤ 0.12 N·m per tick.
"""
from __future__ import annotations

from collections import OrderedDict

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from dar_control import registry
from dar_control.controllers import DEFAULT_CONTROLLER
from dar_control.adaptation import READINGS
from dar_control.model import DualArmModel
from dar_control.params import N_JOINTS, RobotParams
from dar_control.reentry import Reentry
from dar_control.recording import layout as L
from dar_control.trajectory import shift_reference

from .messages import ArrayMessage, MessageRejected, MonotonicStamp, RawJointStateReader, Reason, RejectCounter
from .params import ParamSpec, declare_parameters
from .runtime import announced_publisher, run_node
from .shared import RT_PRIORITY_SPEC, SCENARIO_SPECS, Freshness, realtime_priority, scenario_data
from .topics import loop_qos, recorded_qos

SPECS = SCENARIO_SPECS + (
    RT_PRIORITY_SPEC,
    ParamSpec("controller", DEFAULT_CONTROLLER, "AIFO-FTSMC scheme 1 (eq. 22/52) or 2 (eq. 36/53), robust or "
              "adaptive, or a baseline (docs/controllers.md)", choices=registry.controller_names(), read_only=True),
    ParamSpec("alpha", 0.95, "Fractional order of the sliding surface [-]", range=(0.01, 0.99), read_only=True),
    ParamSpec("adaptation", "", "Reading of the adaptation law (54); '' = the params file's controller.adaptation "
              "(config/paper.yaml: torque_space)", choices=["", *(r for r in READINGS if r != "none")], read_only=True),
    ParamSpec("integral_gain", 1.0, "c of the derivative_integral reading [-]", range=(0.0, 50.0), read_only=True),
    ParamSpec("torque_limit", [5.0] * N_JOINTS, "Torque saturation per joint [N m]", range=(0.0, 50.0),
              length=N_JOINTS),
    ParamSpec("stale_timeout_s", 0.05, "Realtime: joint states older than this (steady clock) give zero torque, "
              "a reference older than this is held [s]", range=(0.001, 60.0)),
    ParamSpec("reentry_s", 0.5, "Realtime: shortest time to bring the reference from the measured state back "
              "onto the path after a gap or a change between held and live reference [s]",
              range=(0.05, 5.0), read_only=True),
    ParamSpec("hold_s", 0.1, "Realtime: time to bring the reference to rest when it goes stale, and back onto the "
              "path when it is fresh again, the feedback continuous (the lag behind a path moving at v is "
              "about 0.2 v hold_s) [s]", range=(0.02, 2.0), read_only=True),
)

#: a re-entry lasts the gap's length, within [reentry_s, this] [s]
REENTRY_MAX_S = 2.0


class ControllerNode(Node):
    def __init__(self) -> None:
        super().__init__("controller")
        self.p = declare_parameters(self, SPECS, apply=self._apply)
        self.rt_priority = realtime_priority(self.p)     # run_node raises the process to it
        data = scenario_data(self.p["params_file"])
        name = self.p["controller"]      # alpha, adaptation, integral_gain go to the controllers that take them
        cfg = registry.controller_config(name, data, **{k: (self.p[k] if self.p[k] != "" else None)
                                                        for k in registry.options(name)
                                                        if k in ("alpha", "adaptation", "integral_gain")})
        self.core = registry.build(DualArmModel(RobotParams.from_dict(data["robot"])), cfg)
        self.core.warm_up()              # kernels loaded before the loop runs (realtime: no start stall)
        self._apply({"torque_limit": self.p["torque_limit"]})
        self.lockstep = self.p["mode"] == "lockstep"
        self.rejects = RejectCounter(self.get_logger())
        self.state_fresh = Freshness(self.p["stale_timeout_s"])
        self.ref_fresh = Freshness(self.p["stale_timeout_s"])
        self.state_stamps, self.ref_stamps = MonotonicStamp(), MonotonicStamp()
        self.refs: OrderedDict[int, tuple] = OrderedDict()   # stamp_ns -> (q_d, q̇_d, q̈_d)
        self.pending = None                                   # lockstep: a state waiting for its reference
        self.last_stamp = None
        self.safe = False
        self.reentry = Reentry(self.p["reentry_s"])
        self.held, self.held_ns = None, 0                     # realtime: the point held while the reference is stale
        self.provisional = False                              # realtime: the last tick held for one tick only
        self.last_ref = None                                  # realtime: the reference the core followed last
        self.late_states = 0                                  # realtime: states skipped as too old since the last log
        self.cmd_msg, self.state_msg = ArrayMessage(), ArrayMessage(L.CONTROLLER_FIELDS)
        self.state_rows = np.zeros((len(L.CONTROLLER_FIELDS), N_JOINTS))
        loop = loop_qos(self.lockstep)
        self.cmd_pub = announced_publisher(self, Float64MultiArray, L.EFFORT_COMMAND, loop)
        self.state_pub = announced_publisher(self, Float64MultiArray, L.CONTROLLER_STATE, recorded_qos(self.lockstep))
        # serialized messages, read by fixed offsets (shared.RawJointStateReader)
        self.read_state = RawJointStateReader().read
        self.read_ref = RawJointStateReader(required=("position", "velocity", "effort")).read
        inbox = loop_qos(self.lockstep, reader=True)
        self.create_subscription(JointState, L.JOINT_STATES, self.on_state, inbox, raw=True)
        self.create_subscription(JointState, L.REFERENCE, self.on_reference, inbox, raw=True)
        if not self.lockstep:   # realtime watchdog: a silent input stream gives zero torque
            self.create_timer(self.p["stale_timeout_s"] / 2, self.watchdog)
        self.get_logger().info(f"{cfg.name}, alpha = {cfg.alpha}, adaptation = {cfg.adaptation}, "
                               f"mode = {self.p['mode']}")

    def _apply(self, changed: dict) -> None:
        if "torque_limit" in changed:
            self.core.set_torque_limit(changed["torque_limit"])
        if "stale_timeout_s" in changed and hasattr(self, "state_fresh"):
            self.state_fresh.timeout_s = self.ref_fresh.timeout_s = float(changed["stale_timeout_s"])

    def on_reference(self, raw: bytes) -> None:
        try:
            r = self.read_ref(raw)
            if r.stamp_ns in self.refs:      # a repeat (lockstep start handshake): nothing new
                self.ref_fresh.mark()
                return
            if not self.lockstep:
                self.ref_stamps.check(r.stamp_ns)
            elif self.last_stamp is not None and r.stamp_ns <= self.last_stamp:
                # lockstep looks points up by stamp, so one may come after a later
                # one (seen: a late-matched reader got t = 1 ms before t = 0, and
                # rejecting t = 0 hung the graph); too old is a point whose state
                # was answered
                raise MessageRejected(Reason.STAMP_BACKWARDS,
                                      f"reference {r.stamp_ns} ns at or before the answered state {self.last_stamp} ns")
        except MessageRejected as err:
            self.rejects.reject(err.reason, err.detail)
            return
        self.ref_fresh.mark()
        self.refs[r.stamp_ns] = (r.position, r.velocity, r.effort)
        while len(self.refs) > 64:
            self.refs.popitem(last=False)
        if self.pending is not None and self.pending.stamp_ns in self.refs:
            self.tick(self.pending)

    def on_state(self, raw: bytes) -> None:
        try:
            s = self.read_state(raw)
            if s.stamp_ns == self.last_stamp or (self.pending is not None and s.stamp_ns == self.pending.stamp_ns):
                return                       # a repeat (lockstep start handshake): already handled
            self.state_stamps.check(s.stamp_ns)
        except MessageRejected as err:
            self.rejects.reject(err.reason, err.detail)
            return
        if (self.safe and not self.lockstep
                and self.get_clock().now().nanoseconds - s.stamp_ns > self.state_fresh.timeout_s * 1e9):
            # the backlog after a stop (of this node, or the plant's mid-send): a torque for it
            # would come too late, and the points around its stamp are gone; the next state
            # re-enters. Only while safe: the rig's stamps are only as good as its clock sync
            self.late_states += 1
            return
        self.state_fresh.mark()
        if not self.lockstep or s.stamp_ns in self.refs:
            self.tick(s)
        else:
            self.pending = s

    def tick(self, s) -> None:
        self.pending = None
        gap_s = 0.0 if self.last_stamp is None else (s.stamp_ns - self.last_stamp) * 1e-9
        if self.lockstep:
            ref = self.refs[s.stamp_ns]
        else:
            ref = self.realtime_reference(s, gap_s)
            if ref is None:
                return
        tau = self.core.step(s.position, s.velocity, ref[0], ref[1], ref[2], gap_s)
        self.last_stamp, self.last_ref = s.stamp_ns, ref
        if self.safe:
            late = f" ({self.late_states} joint states older than stale_timeout_s on arrival skipped)" \
                if self.late_states else ""
            self.get_logger().info(f"inputs fresh again: control resumed{late}")
            self.safe, self.late_states = False, 0
        self.cmd_pub.publish(self.cmd_msg.serialized(tau))
        last, rows = self.core.last, self.state_rows      # rows refilled in place (np.vstack: 9 us)
        rows[0], rows[1], rows[2], rows[3], rows[4], rows[5] = s.stamp_ns * 1e-9, last.e, last.s, last.U_hat, \
            last.saturated, tau
        self.state_pub.publish(self.state_msg.serialized(rows))

    def realtime_reference(self, s, gap_s: float):
        """The point the core follows at state ``s``: the latest reference moved to
        its stamp; held when stale; through a re-entry after a gap or a change of
        source (module docstring). None before the first reference."""
        if not self.refs:
            if self.last_stamp is not None:
                self.go_safe("no reference")
            return None
        # the newest point stamped at or before the state (one stamped after it, such as
        # the planner's points received while a late state was on its way, only when
        # there is none): moved on by a few ms, not back by tens
        stamp = next((k for k in reversed(self.refs) if k <= s.stamp_ns), next(iter(self.refs)))
        timeout = self.ref_fresh.timeout_s
        # a gap in the states: this node or the plant stopped, the torque was zero meanwhile
        lost_s = gap_s if self.last_stamp is not None and (gap_s > timeout or self.safe) else 0.0
        change = from_state = lost_s > 0.0 or self.provisional
        self.provisional = False
        behind_s = (s.stamp_ns - stamp) * 1e-9
        # fresh by arrival and by stamp: after a stop of this node its socket hands
        # out a backlog of old points, which must not be extrapolated to the state
        if self.ref_fresh.fresh and behind_s <= timeout:
            ref = shift_reference(*self.refs[stamp], behind_s)
            if self.held is not None:
                held_s = (s.stamp_ns - self.held_ns) * 1e-9 + timeout
                self.get_logger().info(f"reference fresh again after {held_s:.3f} s: back onto the path")
                self.held, change = None, True
        elif self.held is None:
            lag = min(behind_s, timeout)
            held = (shift_reference(*self.refs[stamp], lag)[0], np.zeros(N_JOINTS), np.zeros(N_JOINTS))
            if lost_s > 0.0:
                # this node was stopped: a reference may be queued behind this state,
                # so this tick holds without entering the hold; the next one decides
                # and starts the re-entry again from its state
                ref, self.provisional = held, True
            else:
                self.held, self.held_ns, change = held, s.stamp_ns, True
                age_s = min(max(self.ref_fresh.age_s(), behind_s), 1e9)
                self.get_logger().warning(f"reference stale ({age_s:.3f} s old): holding its last point")
                ref = held
        else:
            ref = self.held
        if change and self.last_stamp is not None:
            if from_state or self.last_ref is None:
                self.reentry.duration_s = min(max(self.p["reentry_s"], lost_s), REENTRY_MAX_S)
                self.reentry.start(s.stamp_ns, s.position, s.velocity, ref[0], ref[1])
            else:
                # only the source changed (a hold begun or ended), the feedback continuous: start
                # from the reference followed last so it stays C² and e does not step (reentry.py),
                # and take no less time than a re-entry under way had left
                p, v, a = shift_reference(*self.last_ref, gap_s)
                self.reentry.duration_s = max(self.p["hold_s"], self.reentry.remaining_s(s.stamp_ns))
                self.reentry.start(s.stamp_ns, p, v, ref[0], ref[1], a, ref[2])
        return self.reentry.apply(s.stamp_ns, *ref)

    def watchdog(self) -> None:
        # Before the first tick nothing is stale: a controller that never started
        # commands nothing (the plant stays braked, the planner holds the start).
        # A stale reference alone is held in tick(); only stale feedback zeroes the torque.
        if self.last_stamp is None or self.state_fresh.fresh:
            return
        self.go_safe(f"joint_states stale ({min(self.state_fresh.age_s(), 1e9):.3f} s old)")

    def go_safe(self, why: str) -> None:
        """Zero torque (the documented safe state) while an input is stale."""
        if not self.safe:
            self.get_logger().warning(f"{why}: sending zero torque")
            self.safe = True
        self.cmd_pub.publish(self.cmd_msg.serialized(np.zeros(N_JOINTS)))

    def on_exit(self) -> None:
        self.cmd_pub.publish(self.cmd_msg.serialized(np.zeros(N_JOINTS)))


def main(args=None) -> int:
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
