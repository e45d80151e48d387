"""``trajectory_planner`` node: the object's path (Sec. 6.1) through inverse
kinematics to joint references q_d, q̇_d, q̈_d on /dar/reference.

lockstep: on each /clock tick t the planner publishes the point of the next
step, t + dt (and, on the first tick, that of t too), so the reference is
waiting at the controller before the plant's next state: the planner is off
the loop's critical path (plant -> controller -> fault injector -> plant).
realtime: a wall-clock timer at ``rate_hz``; the path's t = 0 is the first
torque on /dar/effort_applied (what reaches the plant or the myRIO bridge:
the loop is closed), before that the start point is held. Not the
controller's first command: the fault injector may be matched, or running,
a few hundred ms later (measured 241 ms), and a path that runs while the
plant is still braked saturates the controller and winds up its adaptation.
After the path ends the last point is held. The path's clock follows the
wall clock but advances at most ``max_step_s`` per tick: a planner that lost
its CPU resumes where it stopped, near the point the controller held
meanwhile (it moves a stale reference on by its stale_timeout_s, 50 ms, and
holds it), not T further down the path (issue 13: a 300 ms stop at 60°/s is
an 18° step).
"""
from __future__ import annotations

from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from dar_control.params import RobotParams
from dar_control.recording import layout as L
from dar_control.trajectory import PaperTrajectory, PathParams

from .messages import JointStateMessage, RawClockReader, RejectCounter
from .params import ParamSpec, declare_parameters
from .runtime import announced_publisher, run_node
from .shared import RT_PRIORITY_SPEC, SCENARIO_SPECS, realtime_priority, scenario_data
from .topics import STATE_QOS, loop_qos

SPECS = SCENARIO_SPECS + (
    RT_PRIORITY_SPEC,
    ParamSpec("arc_angle_deg", 0.0, "Phase-2 arc angle [deg] (0: the scenario's, 45)", range=(0.0, 90.0),
              read_only=True),
    ParamSpec("rate_hz", 250.0, "Reference rate in realtime mode [Hz]; the controller moves the latest point "
              "to each state's stamp, so 250 Hz costs < 2.4e-7 rad (trajectory.shift_reference)",
              range=(1.0, 5000.0), read_only=True),
    ParamSpec("max_step_s", 0.05, "Realtime: most path time one tick advances [s] (the controller's "
              "stale_timeout_s: after a longer stall the path resumes where the controller held it)",
              range=(0.001, 10.0), read_only=True),
)


class PlannerNode(Node):
    def __init__(self) -> None:
        super().__init__("trajectory_planner")
        self.p = declare_parameters(self, SPECS)
        self.rt_priority = realtime_priority(self.p)     # run_node raises the process to it
        over = {"trajectory": {"arc_angle_deg": self.p["arc_angle_deg"]}} if self.p["arc_angle_deg"] else None
        data = scenario_data(self.p["params_file"], over)
        self.traj = PaperTrajectory(RobotParams.from_dict(data["robot"]), PathParams.from_dict(data["trajectory"]))
        # the IK kernel loaded (compiled, on a fresh checkout) before the node
        # spins, as the other nodes' warm_up(): else the first /clock tick waits
        # for the compiler, minutes on a loaded 2-core machine (seen in CI)
        self.traj.sample(0.0)
        self.dt_ns = int(round(float(data.get("sim", {}).get("dt", 1e-3)) * 1e9))
        self.last_ns = None
        self.msg = JointStateMessage()
        lockstep = self.p["mode"] == "lockstep"
        self.pub = announced_publisher(self, JointState, L.REFERENCE, loop_qos(lockstep))
        self.path_wall_ns = None        # realtime: the wall time the path clock was last advanced to
        self.path_ns = 0                 # realtime: the path's clock, advanced at most max_step_s a tick
        self.max_step_ns = int(round(self.p["max_step_s"] * 1e9))
        if lockstep:
            # reliable, transient local (not the TimeSource profile): a lost tick would stall lockstep;
            # serialized, read by a fixed offset (shared.RawClockReader)
            self.rejects = RejectCounter(self.get_logger())
            self.read_clock = RawClockReader().read
            self.create_subscription(Clock, L.CLOCK, self.on_clock, loop_qos(True), raw=True)
        else:
            self.first_cmd_sub = self.create_subscription(Float64MultiArray, L.EFFORT_APPLIED,
                                                          self.on_first_command, STATE_QOS)
            self.create_timer(1.0 / self.p["rate_hz"], self.on_timer)
        self.get_logger().info(f"path of {self.traj.duration:.2f} s, arc {self.traj.end_angle_deg:.1f} deg end angle, "
                               f"mode = {self.p['mode']}")

    def publish_at(self, stamp_ns: int, t_s: float) -> None:
        q, qd, qdd = self.traj.sample(t_s)
        self.pub.publish(self.msg.serialized(stamp_ns, q, qd, qdd))   # effort = q̈_d [rad/s²]

    def on_clock(self, raw: bytes) -> None:
        ns = self.rejects.call(self.read_clock, raw)
        if ns is None:
            return
        if self.last_ns is None or ns <= self.last_ns:    # start (or /clock repeated at t = 0)
            self.publish_at(ns, ns * 1e-9)
        nxt = ns + self.dt_ns
        self.publish_at(nxt, nxt * 1e-9)
        self.last_ns = ns

    def on_first_command(self, msg: Float64MultiArray) -> None:
        if self.path_wall_ns is None:
            self.path_wall_ns = self.get_clock().now().nanoseconds
            self.get_logger().info("loop closed: the path starts")
            # only the first one matters: the 1 kHz stream would cost this node a
            # callback per ms for nothing
            self.destroy_subscription(self.first_cmd_sub)

    def on_timer(self) -> None:
        ns = self.get_clock().now().nanoseconds
        if self.path_wall_ns is not None:
            step = ns - self.path_wall_ns
            if step > self.max_step_ns:
                self.get_logger().warning(f"planner stalled {step * 1e-6:.0f} ms: the path resumes where it stopped")
            self.path_ns += min(max(step, 0), self.max_step_ns)
            self.path_wall_ns = ns
        self.publish_at(ns, self.path_ns * 1e-9)


def main(args=None) -> int:
    return run_node(PlannerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
