"""``fault_injector`` node: actuator faults between the controller and the
plant (or the myRIO bridge, on the rig), eq. 12, 16, 63, 64 and a small
fault library (dar_sim.faults: loss of effectiveness, bias, stuck actuator;
incipient or abrupt through the evolution rate).

Subscribes /dar/effort_command and /dar/joint_states, publishes
/dar/effort_applied and /dar/fault (what it injects). Fault time is the
joint-state stamp relative to the first one (realtime: to the one the
first command answers). ``enabled`` (runtime) switches
every fault off and on; ``faults`` (runtime) loads another fault set.

Pairing: a command answers one joint state. In lockstep each command is
paired with the oldest unanswered state (one of each per step), so a state
that reaches this node after the command still pairs exactly; in realtime
the latest state is used.
"""
from __future__ import annotations

from collections import deque

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from dar_control.errors import DarError
from dar_control.nodes.messages import ArrayMessage, RawArrayReader, RawJointStateReader, RejectCounter
from dar_control.nodes.params import ParamSpec, declare_parameters
from dar_control.nodes.runtime import announced_publisher, run_node
from dar_control.nodes.shared import RT_PRIORITY_SPEC, SCENARIO_SPECS, realtime_priority, scenario_data
from dar_control.nodes.topics import loop_qos, recorded_qos
from dar_control.params import N_JOINTS
from dar_control.recording import layout as L

from ..faults import FaultInjector, load_faults

SPECS = SCENARIO_SPECS + (
    RT_PRIORITY_SPEC,
    ParamSpec("faults", "paper", "Fault set: 'paper' (eq. 63-64), 'none' or a YAML file"),
    ParamSpec("kappa", 0.01, "Scale of the paper's phi1 [N m]", range=(0.0, 100.0)),
    ParamSpec("enabled", True, "Inject the faults (false: pass the command through)"),
)


class FaultInjectorNode(Node):
    def __init__(self) -> None:
        super().__init__("fault_injector")
        self.p = declare_parameters(self, SPECS, apply=self._apply)
        self.rt_priority = realtime_priority(self.p)     # run_node raises the process to it
        self.data = scenario_data(self.p["params_file"])
        self.injector = self._load(self.p["faults"], self.p["kappa"])
        self.injector.warm_up()          # else the first fault's onset loads the kernel: a 0.3 s stall
        self.injector.enabled = self.p["enabled"]
        self.lockstep = self.p["mode"] == "lockstep"
        self.rejects = RejectCounter(self.get_logger())
        self.states: deque = deque(maxlen=64)
        self.commands: deque = deque(maxlen=64)
        self.t0_ns = None
        self.last_state_ns = None
        self.applied_msg, self.fault_msg = ArrayMessage(), ArrayMessage(L.FAULT_FIELDS)
        self.fault_rows = np.zeros((len(L.FAULT_FIELDS), N_JOINTS))
        loop = loop_qos(self.lockstep)
        self.applied_pub = announced_publisher(self, Float64MultiArray, L.EFFORT_APPLIED, loop)
        self.fault_pub = announced_publisher(self, Float64MultiArray, L.FAULT, recorded_qos(self.lockstep))
        # serialized messages, read by fixed offsets (shared.RawJointStateReader)
        self.read_state = RawJointStateReader().read
        self.read_command = RawArrayReader(N_JOINTS, "effort_command").read
        inbox = loop_qos(self.lockstep, reader=True)
        self.create_subscription(JointState, L.JOINT_STATES, self.on_state, inbox, raw=True)
        self.create_subscription(Float64MultiArray, L.EFFORT_COMMAND, self.on_command, inbox, raw=True)
        self.get_logger().info(f"{len(self.injector.faults)} fault(s), enabled = {self.injector.enabled}")

    def _load(self, spec: str, kappa: float) -> FaultInjector:
        return FaultInjector(load_faults(spec, kappa=kappa, scenario=self.data))

    def _apply(self, changed: dict) -> None:
        """Runtime sets: a new fault set or kappa is loaded first, refused if invalid."""
        if "faults" in changed or "kappa" in changed:
            try:
                new = self._load(changed.get("faults", self.p["faults"]), changed.get("kappa", self.p["kappa"]))
            except DarError as err:
                raise type(err)(f"faults: {err}") from None
            new.enabled = self.injector.enabled
            self.injector = new
        if "enabled" in changed:
            self.injector.enabled = bool(changed["enabled"])
            self.get_logger().info(f"faults {'enabled' if self.injector.enabled else 'disabled'}")

    def on_state(self, raw: bytes) -> None:
        s = self.rejects.call(self.read_state, raw)
        if s is None:
            return
        if s.stamp_ns == self.last_state_ns:
            return                           # a repeat (lockstep start handshake)
        self.last_state_ns = s.stamp_ns
        if self.t0_ns is None and self.lockstep:
            self.t0_ns = s.stamp_ns
        if not self.lockstep:
            self.states.clear()
        self.states.append(s)
        self.pair()

    def on_command(self, raw: bytes) -> None:
        tau = self.rejects.call(self.read_command, raw)
        if tau is None:
            return
        self.commands.append(tau)
        self.pair()

    def pair(self) -> None:
        while self.commands and self.states:
            tau = self.commands.popleft()
            s = self.states.popleft() if self.lockstep else self.states[-1]
            if self.t0_ns is None:      # realtime: fault time counts from the first command
                self.t0_ns = s.stamp_ns
            t = (s.stamp_ns - self.t0_ns) * 1e-9
            applied, added = self.injector.apply(t, s.position, s.velocity, tau)
            self.applied_pub.publish(self.applied_msg.serialized(applied))
            rows = self.fault_rows                  # refilled in place (np.vstack: 9 us)
            rows[0], rows[1], rows[2] = s.stamp_ns * 1e-9, added, 0.0
            if self.injector.enabled:
                eta = rows[2]
                for f in self.injector.faults:
                    eta[f.joint - 1] = max(eta[f.joint - 1], f.evolution(t))
            self.fault_pub.publish(self.fault_msg.serialized(rows))

    def on_exit(self) -> None:
        self.applied_pub.publish(self.applied_msg.serialized(np.zeros(N_JOINTS)))


def main(args=None) -> int:
    return run_node(FaultInjectorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
