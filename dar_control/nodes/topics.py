"""Topic names and QoS profiles of the dar_aifo nodes.

Topics are absolute names under ``/dar`` (DESIGN §5), still remappable
(``--ros-args -r /dar/effort_applied:=/dar/effort_command``). QoS, with the
reasons and the evidence in docs/topics.md "QoS":

- every topic RELIABLE (lockstep cannot lose a sample, and a best-effort
  writer never reaches a reliable reader), keep-last 10, VOLATILE (a late
  joiner must not act on an old command or state);
- in lockstep the loop's links (joint_states, reference, effort_command,
  effort_applied, /clock) are TRANSIENT_LOCAL (:func:`loop_qos`), so a sample
  sent before its reader matched still reaches it; every sample carries its
  stamp, so history is never taken for a new step;
- in realtime the loop's readers keep the newest sample only
  (:data:`LATEST_QOS`): a queued sample is a late one;
- ``/clock`` is published RELIABLE, keep-last 1 (:data:`CLOCK_PUB_QOS`; the
  lockstep plant, which drives the planner with it, :data:`LOCKSTEP_QOS`, so
  no tick is replaced before it is taken); a reliable writer also reaches
  rclpy's BEST_EFFORT TimeSource, whose profile is :data:`CLOCK_SUB_QOS`.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from dar_control.recording import layout as L

#: topic names by role, from the one table (dar_control.recording.layout)
TOPICS: dict[str, str] = {
    "reference": L.REFERENCE,
    "joint_states": L.JOINT_STATES,
    "effort_command": L.EFFORT_COMMAND,
    "effort_applied": L.EFFORT_APPLIED,
    "controller_state": L.CONTROLLER_STATE,
    "fault": L.FAULT,
    "clock": L.CLOCK,
}

STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
COMMAND_QOS = STATE_QOS
CLOCK_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)
CLOCK_SUB_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
LOCKSTEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
LATEST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: Writers' depth in lockstep: the recorder is not part of the loop, so a
#: writer must hold what the recorder has not yet acknowledged (1 s at 1 ms).
LOCKSTEP_WRITER_DEPTH = 1000
LOCKSTEP_WRITER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=LOCKSTEP_WRITER_DEPTH,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
RECORDED_LOCKSTEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=LOCKSTEP_WRITER_DEPTH,
                                   reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.VOLATILE)


def loop_qos(lockstep: bool, *, reader: bool = False) -> QoSProfile:
    """QoS of a link of the control loop: :data:`LOCKSTEP_QOS` in lockstep (no
    sample may be lost to late matching), else :data:`STATE_QOS` for writers
    (a late joiner must not act on an old command) and :data:`LATEST_QOS` for
    readers (act on the newest sample, never on a queued one)."""
    if lockstep:
        return LOCKSTEP_QOS if reader else LOCKSTEP_WRITER_QOS
    return LATEST_QOS if reader else STATE_QOS


def recorded_qos(lockstep: bool) -> QoSProfile:
    """QoS of a topic only the recorder reads (controller_state, fault): in
    lockstep deep enough that a recorder falling behind the loop loses nothing."""
    return RECORDED_LOCKSTEP_QOS if lockstep else STATE_QOS
