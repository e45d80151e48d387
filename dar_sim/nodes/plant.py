"""``plant`` node: the simulated dual-arm robot (dar_sim.plant) on ROS topics.

Subscribes /dar/effort_applied, publishes /dar/joint_states (effort = the
applied torque) and, in lockstep, /clock.

lockstep: once the controller, fault injector and planner are matched, the
plant publishes the state at t = 0 and then advances exactly one step of
``dt`` per command received, publishing /clock and the new state; after
``duration_s`` it stops (exit code 0). realtime: the plant publishes nothing
until /dar/joint_states has ``min_subscribers`` readers matched (the
controller, the fault injector and, in a recorded session, the recorder: a
loop closed before the recorder's match runs unrecorded, and a run judged
from that bag starts late; seen, 0.45 s lost); then a wall-clock timer at
``rate_hz`` advances the plant by the elapsed time, in steps of ``dt``, from
the first command on (before it the arms are held still, as by brakes). Each
step applies the latest command if it arrived at most ``stale_timeout_s``
before the step's end, else zero torque: the myRIO's watchdog zeroes the PWM
50 ms after the last command, and the arms keep moving. So a plant process
that lost its CPU for T ms catches up T ms of physics on its next tick (held
command for 50 ms, then zero torque), as the rig would have moved meanwhile,
instead of integrating T ms of a stale torque in one step or freezing time
(issue 13); catch-ups beyond ``MAX_CATCH_UP_S`` skip the rest, with a warning.
The catch-up runs before a command is taken if that comes first after the
stop (a command in flight when the process stopped is delivered when it
resumes): the stretch missed is the physics under the command in force then,
not under one that came in after it.
"""
from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from dar_control.nodes.messages import JointStateMessage, RawArrayReader, RejectCounter
from dar_control.nodes.params import ParamSpec, declare_parameters
from dar_control.nodes.runtime import announced_publisher, request_stop, run_node
from dar_control.nodes.shared import RT_PRIORITY_SPEC, SCENARIO_SPECS, realtime_priority
from dar_control.nodes.topics import loop_qos
from dar_control.params import N_JOINTS
from dar_control.recording import layout as L
from dar_control.recording.msgdefs import encode_clock

from ..scenario import RunOptions, build_scenario

SPECS = SCENARIO_SPECS + (
    RT_PRIORITY_SPEC,
    ParamSpec("duration_s", 0.0, "Simulated time before the plant stops (0: the whole path) [s]",
              range=(0.0, 1e6), read_only=True),
    ParamSpec("rate_hz", 1000.0, "Step rate in realtime mode [Hz]", range=(1.0, 5000.0), read_only=True),
    ParamSpec("min_subscribers", 2, "joint_states subscribers to wait for before t = 0 (lockstep) or before "
              "the first state (realtime): the controller, the fault injector (and the recorder)",
              range=(0, 32), read_only=True),
    ParamSpec("stale_timeout_s", 0.05, "Realtime: a command older than this is replaced by zero torque [s] "
              "(the myRIO's PWM watchdog)", range=(0.001, 60.0)),
)

#: realtime: the longest stretch of physics one late tick catches up [s]
MAX_CATCH_UP_S = 5.0
#: realtime: a tick this late is logged [s]
LATE_TICK_S = 0.02


class PlantNode(Node):
    def __init__(self, **node_kw) -> None:
        super().__init__("plant", **node_kw)
        self.p = declare_parameters(self, SPECS)
        self.rt_priority = realtime_priority(self.p)     # run_node raises the process to it
        scn = build_scenario(RunOptions(params=self.p["params_file"] or None,
                                        duration=self.p["duration_s"] or None))
        self.plant = scn.make_plant()
        self.plant.warm_up()             # before the first command, not during it
        self.dt = scn.dt
        self.dt_ns = int(round(scn.dt * 1e9))
        self.steps = scn.steps
        self.k = 0
        self.lockstep = self.p["mode"] == "lockstep"
        self.tau = np.zeros(N_JOINTS)
        self.zero = np.zeros(N_JOINTS)
        self.rejects = RejectCounter(self.get_logger())
        self.cmd_ns: int | None = None                   # realtime: when the latest command arrived (system clock)
        self.state_msg = JointStateMessage()
        loop = loop_qos(self.lockstep)
        self.state_pub = announced_publisher(self, JointState, L.JOINT_STATES, loop)
        self.clock_pub = self.create_publisher(Clock, L.CLOCK, loop) if self.lockstep else None
        self.read_effort = RawArrayReader(N_JOINTS, "effort_applied").read   # serialized, fixed offsets
        self.create_subscription(Float64MultiArray, L.EFFORT_APPLIED, self.on_effort,
                                 loop_qos(self.lockstep, reader=True), raw=True)
        self.started = False
        self.start_timer = self.create_timer(0.05, self.try_start)
        if not self.lockstep:
            self.t_wall = None
            self.create_timer(1.0 / self.p["rate_hz"], self.on_timer)
        self.get_logger().info(f"{self.steps} steps of {self.dt * 1e3:g} ms, mode = {self.p['mode']}")

    def publish_state(self, ns: int | None = None) -> None:
        """The state at ``ns`` (lockstep: default k dt; realtime passes the instant it integrated to)."""
        if ns is None:
            ns = self.k * self.dt_ns
        # the state first: it is on the loop's critical path (plant -> controller
        # -> fault injector -> plant); /clock only feeds the one-step-ahead planner
        self.state_pub.publish(self.state_msg.serialized(ns, self.plant.q, self.plant.qdot, self.tau))
        if self.clock_pub is not None:
            self.clock_pub.publish(encode_clock(ns))       # CDR bytes, as the state (shared.serialized)

    def try_start(self) -> None:
        """Once the joint-state subscribers are matched: realtime, let the timer
        stream; lockstep t = 0, publish the first state and /clock, and repeat
        both every 50 ms until the first command comes back. A volatile reader
        that matches the plant after a sample was sent never receives it (DDS
        discovery is not symmetric), and a lost first state would stall the
        loop; the nodes ignore repeats."""
        if not self.started:
            graph = not self.lockstep or (self.count_publishers(L.EFFORT_APPLIED) >= 1
                                          and self.count_publishers(L.REFERENCE) >= 1)
            ready = graph and self.state_pub.get_subscription_count() >= self.p["min_subscribers"]
            if ready:
                self.started = True
                self.get_logger().info(f"graph ready: {'t = 0' if self.lockstep else 'streaming'}")
                if self.lockstep:
                    self.publish_state()
                else:
                    self.start_timer.cancel()
        elif self.k == 0:
            self.publish_state()         # again: a reader may match after the first one was sent
        else:
            self.start_timer.cancel()

    def on_effort(self, raw: bytes) -> None:
        tau = self.rejects.call(self.read_effort, raw)
        if tau is None:
            return
        now = time.time_ns()             # the ROS clock without sim time, cheaper than get_clock().now()
        if (not self.lockstep and self.t_wall is not None and self.cmd_ns is not None
                and now - self.t_wall > LATE_TICK_S * 1e9):
            self.advance(now, "a command")   # this process stopped: the time missed ran under the last one
        self.cmd_ns = now
        self.tau = tau
        if self.lockstep and self.started:
            if self.k >= self.steps:
                return
            self.plant.step(tau, self.dt)
            self.k += 1
            self.publish_state()
            if self.k % 250 == 0:
                self.get_logger().info(f"progress t = {self.k * self.dt:.3f} s")
            if self.k >= self.steps:
                self.get_logger().info(f"done: {self.k} steps, t = {self.k * self.dt:.3f} s")
                request_stop()

    def on_timer(self) -> None:
        # One clock reading gives the steps and the stamp: the state is stamped
        # with the instant the physics was advanced to (t_wall, on a dt grid kept
        # within dt/2 of the wall clock), so stamp differences equal the plant's
        # steps. (Stamping at publish time, a separate reading, let preemption
        # between the two put up to ms of jitter into the controller's dt.)
        if not self.started:
            return
        now = time.time_ns()             # as in on_effort
        if self.t_wall is None or self.cmd_ns is None:   # braked until the first command
            self.t_wall = now
            self.publish_state(now)
            return
        self.advance(now, "its timer")

    def advance(self, now: int, by: str) -> None:
        """Integrate from ``t_wall`` to ``now`` [ns, system clock] under the latest
        command (zero torque from ``stale_timeout_s`` after it came) and publish the state;
        ``by``: what ran it (logged if late)."""
        n = (now - self.t_wall + self.dt_ns // 2) // self.dt_ns
        if n <= 0:
            return
        if n * self.dt > LATE_TICK_S:
            self.late_tick(n, by)
        if n * self.dt > MAX_CATCH_UP_S:
            n = int(MAX_CATCH_UP_S / self.dt)
            self.t_wall = now - n * self.dt_ns
        # a step applies the command if it arrived at most stale_timeout_s before the step's end
        held = min(n, max(0, (self.cmd_ns + int(self.p["stale_timeout_s"] * 1e9) - self.t_wall) // self.dt_ns))
        for i in range(n):
            self.plant.step(self.tau if i < held else self.zero, self.dt)
        self.t_wall += n * self.dt_ns
        k0, self.k = self.k, self.k + n
        self.publish_state(self.t_wall)
        if self.k // 250 != k0 // 250:
            self.get_logger().info(f"progress t = {self.plant.t:.3f} s")
        if self.plant.t >= self.steps * self.dt - 0.5 * self.dt:
            self.get_logger().info(f"done: {self.plant.t:.3f} s simulated in real time")
            request_stop()

    def late_tick(self, n: int, by: str) -> None:
        ms = (self.t_wall + n * self.dt_ns - self.cmd_ns) * 1e-6
        self.get_logger().warning(f"plant tick {n * self.dt * 1e3:.0f} ms late: caught up {n} steps on {by}, the last command "
                                  f"{ms:.0f} ms old at the end (zero torque after {self.p['stale_timeout_s'] * 1e3:g} ms)")


def main(args=None) -> int:
    return run_node(PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
