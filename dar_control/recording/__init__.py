"""MCAP recording shared by the recorder node, ``dar-sim --record``, analysis and playback.

ROS-free: nothing here imports rclpy at import time (rclpy messages are
accepted by ``BagWriter.write_message`` if rclpy is installed).

    from dar_control.recording import BagWriter, msgdefs, read_topic_arrays
    js = msgdefs.JointStateEncoder(["q1", "q2", "q3", "q4"])
    with raise_on_signals(), BagWriter("runs/r1", config=cfg) as bag:
        bag.add_topic("/dar/joint_states", msgdefs.JOINT_STATE)
        bag.write("/dar/joint_states", js.encode(t_ns, q, dq, tau), t_ns)
    arrays = read_topic_arrays("runs/r1")["/dar/joint_states"]  # .stamp, ["position"], .names
"""
from dar_control.recording import msgdefs
from dar_control.recording.bag import (ARRAY_TYPES, CONFIG_RECORD, BagWriter, Scan, SignalInterrupt, TopicArrays,
                                       TruncatedBagWarning, mcap_files, qos_profile,
                                       raise_on_signals, read_config, read_messages, read_topic_arrays)


def __getattr__(name: str):  # recover is imported lazily so `python -m dar_control.recording.recover` runs clean
    if name in ("RecoveryReport", "recover_bag"):
        from dar_control.recording import recover
        return getattr(recover, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ARRAY_TYPES", "CONFIG_RECORD", "BagWriter", "RecoveryReport", "Scan", "SignalInterrupt", "TopicArrays",
    "TruncatedBagWarning", "mcap_files", "msgdefs", "qos_profile", "raise_on_signals",
    "read_config", "read_messages", "read_topic_arrays", "recover_bag",
]
