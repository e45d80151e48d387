"""The node helpers under their old name: the names of :mod:`.topics` (topic
names, QoS), :mod:`.messages` (stamps, builders, readers, validation) and
:mod:`.runtime` (``run_node``, executors, signals, domains), for imports
written before they were split."""
from __future__ import annotations

from .topics import (
    CLOCK_PUB_QOS, CLOCK_SUB_QOS, COMMAND_QOS, LATEST_QOS, LOCKSTEP_QOS, LOCKSTEP_WRITER_DEPTH,
    LOCKSTEP_WRITER_QOS, RECORDED_LOCKSTEP_QOS, STATE_QOS, TOPICS, loop_qos, recorded_qos)
from .messages import (
    JOINT_NAMES, ArrayMessage, JointArrays, JointStateMessage, MessageRejected, MonotonicStamp, RawArrayReader,
    RawClockReader, RawJointStateReader, Reason, RejectCounter, decode_float_array, float_array_msg,
    joint_state_msg, ns_to_stamp, read_joint_state, reference_msg, stamp_to_ns, validate_float_array,
    validate_joint_state, validate_reference)
from .runtime import (
    EXIT_CONFIG, EXIT_ERROR, EXIT_OK, ORPHAN_DEADLINE_S, DomainLease, announced_publisher, executor_kind,
    make_executor, publisher_matches, request_stop, ros_env_vars, run_node, spin_until_done)

__all__ = [
    'CLOCK_PUB_QOS', 'CLOCK_SUB_QOS', 'COMMAND_QOS', 'LATEST_QOS', 'LOCKSTEP_QOS', 'LOCKSTEP_WRITER_DEPTH',
    'LOCKSTEP_WRITER_QOS', 'RECORDED_LOCKSTEP_QOS', 'STATE_QOS', 'TOPICS', 'loop_qos', 'recorded_qos',
    'JOINT_NAMES', 'ArrayMessage', 'JointArrays', 'JointStateMessage', 'MessageRejected', 'MonotonicStamp',
    'RawArrayReader', 'RawClockReader', 'RawJointStateReader', 'Reason', 'RejectCounter', 'decode_float_array',
    'float_array_msg', 'joint_state_msg', 'ns_to_stamp', 'read_joint_state', 'reference_msg', 'stamp_to_ns',
    'validate_float_array', 'validate_joint_state', 'validate_reference', 'EXIT_CONFIG', 'EXIT_ERROR',
    'EXIT_OK', 'ORPHAN_DEADLINE_S', 'DomainLease', 'announced_publisher', 'executor_kind', 'make_executor',
    'publisher_matches', 'request_stop', 'ros_env_vars', 'run_node', 'spin_until_done',
]
