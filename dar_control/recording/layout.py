"""The topics of a dar_aifo run and the layout of each message: one place,
shared by the ROS nodes, the offline simulator's ``--record``, the recorder
and the analysis (docs/topics.md).

Float64MultiArray messages are labelled 2-D arrays (row-major), dimension
labels ``"field:<names>"`` and ``"joint:q1,q2,q3,q4"``. Those without a
header carry a ``stamp`` row: the time [s] of the joint state they answer
(the same value in every column), so a reader aligns them without relying on
arrival order.
"""
from __future__ import annotations

from dar_control.params import JOINT_NAMES

NAMESPACE = "/dar"
REFERENCE = "/dar/reference"                 # sensor_msgs/JointState: q_d, q̇_d, q̈_d (in effort) [rad, rad/s, rad/s²]
JOINT_STATES = "/dar/joint_states"           # sensor_msgs/JointState: q, q̇, applied torque (in effort) [rad, rad/s, N m]
EFFORT_COMMAND = "/dar/effort_command"       # std_msgs/Float64MultiArray (4): controller torque [N m]
EFFORT_APPLIED = "/dar/effort_applied"       # std_msgs/Float64MultiArray (4): torque after faults [N m]
CONTROLLER_STATE = "/dar/controller_state"   # std_msgs/Float64MultiArray (6 x 4): CONTROLLER_FIELDS
FAULT = "/dar/fault"                         # std_msgs/Float64MultiArray (3 x 4): FAULT_FIELDS
CLOCK = "/clock"                             # rosgraph_msgs/Clock (lockstep: published by the plant)
BRIDGE_STATUS = "/dar/bridge_status"         # std_msgs/Float64MultiArray: myRIO link diagnostics (hardware only)

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
FLOAT_ARRAY_TYPE = "std_msgs/msg/Float64MultiArray"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"

#: rows of /dar/controller_state: stamp [s], e [rad], s [rad s^(1-alpha)], Û [N m],
#: saturated (1/0), torque command [N m]
CONTROLLER_FIELDS = ("stamp", "e", "s", "U_hat", "saturated", "torque")
#: rows of /dar/fault: stamp [s], injected eta*phi [N m], evolution eta of eq. 16 (max over the joint's faults)
FAULT_FIELDS = ("stamp", "added", "eta")

TOPIC_TYPES = {
    REFERENCE: JOINT_STATE_TYPE,
    JOINT_STATES: JOINT_STATE_TYPE,
    EFFORT_COMMAND: FLOAT_ARRAY_TYPE,
    EFFORT_APPLIED: FLOAT_ARRAY_TYPE,
    CONTROLLER_STATE: FLOAT_ARRAY_TYPE,
    FAULT: FLOAT_ARRAY_TYPE,
    CLOCK: CLOCK_TYPE,
    BRIDGE_STATUS: FLOAT_ARRAY_TYPE,
}

#: the topics of every run (simulation and hardware); the hardware adds BRIDGE_STATUS
RUN_TOPICS = tuple(t for t in TOPIC_TYPES if t != BRIDGE_STATUS)

JOINT_DIM = ("joint", JOINT_NAMES)


def field_dims(fields: tuple[str, ...]) -> list[tuple[str, tuple[str, ...]]]:
    """Dimension spec (axis, entries) of a (fields x joints) array."""
    return [("field", fields), JOINT_DIM]


__all__ = [name for name in dir() if name.isupper()] + ["field_dims", "JOINT_NAMES"]
