"""rosbag2-compatible MCAP bags: :class:`BagWriter` and the readers.

A bag is a directory ``<dir>/`` holding ``<dir>_0.mcap`` and, once closed,
``metadata.yaml`` (rosbag2 version 9, storage ``mcap``), readable by rosbag2,
rosbags and the mcap tools.  The MCAP file has profile ``ros2``, one
``ros2msg`` schema per message type, ``cdr`` channels with the
``offered_qos_profiles`` / ``topic_type_hash`` metadata rosbag2 writes,
zstd-compressed chunks with message indexes, a summary section, a
``rosbag2`` metadata record and the run configuration as metadata record
``dar_aifo.config`` (every value a JSON string; also in ``custom_data`` of
metadata.yaml under keys ``dar_aifo.config.<key>``).

The code: :mod:`.bagformat` (record layouts, rosbag2 QoS and metadata, the
configuration record), :mod:`.writer` (:class:`BagWriter`: how a write
survives a signal and a SIGKILL), :mod:`.reader` (the readers). This module
keeps the names they had here.
"""
from dar_control.recording.bagformat import CONFIG_RECORD, CUSTOM_DATA_PREFIX, qos_profile
from dar_control.recording.reader import (ARRAY_TYPES, MissingTopicError, Scan, TopicArrays, TruncatedBagWarning,
                                          mcap_files, read_config, read_messages, read_topic_arrays, recorded_topics)
from dar_control.recording.writer import BagWriter, SignalInterrupt, raise_on_signals

__all__ = [
    "ARRAY_TYPES", "CONFIG_RECORD", "CUSTOM_DATA_PREFIX", "BagWriter", "MissingTopicError", "Scan", "SignalInterrupt",
    "TopicArrays", "TruncatedBagWarning", "mcap_files", "qos_profile", "raise_on_signals", "read_config",
    "read_messages", "read_topic_arrays", "recorded_topics",
]
