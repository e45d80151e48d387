"""The ``recorder`` node: every topic of a run into one MCAP bag (DESIGN §7, docs/topics.md).

``ros2 run dar_aifo recorder --ros-args -p output:=runs/r1 -p config_json:='{"alpha": 0.95}'``

Thin (STYLE §6): raw subscriptions hand the CDR bytes of every message to
:class:`~dar_control.recording.BagWriter` unchanged; the bag is closed in
``on_exit``, which :func:`~dar_control.nodes.runtime.run_node` calls from its
``finally`` after SIGINT or SIGTERM, and prints how many messages each topic got.

Times.  ``log_time`` is the node clock's now when the callback runs: sim
time (the last /clock) with ``use_sim_time:=true`` (lockstep), the system
time otherwise (``time.time_ns()``, the same value at a third of the cost of
``Clock.now()``; decided at start-up) -- what ``ros2 bag record`` writes.
``publish_time`` is the same value: rclpy 7.1.6's EventsExecutor raises
``SystemError`` for callbacks that take a MessageInfo, so the sender's
timestamp is not available.  The analysis aligns by header stamps and
``stamp`` rows anyway (:mod:`dar_control.recording.run_io`).

QoS.  Every topic, /clock included, is subscribed RELIABLE, volatile,
keep-last ``queue_depth`` (1000).  Reliable matches the nodes' publishers
(``topics.STATE_QOS``, keep-last 10, and ``CLOCK_PUB_QOS``, keep-last 1, for
/clock: :data:`PUB_QOS`); a BEST_EFFORT publisher cannot match and is not
recorded.  The reader's depth is the recorder's own slack: with the
topics' depth 10 (10 ms at 1 kHz) the bench lost 0.6-14 % of 7 x 1 kHz on
this shared 2-core machine (load 2.5-3), with 1000 nothing, also at 2 x 7 kHz
(``dar_sim.bench.recorder``; ~32 µs of CPU per message with the EventsExecutor).
A topic enters the bag with its first message, with the offered QoS of the
publishers seen then (as rosbag2 does); topics without messages are added,
empty, when the bag closes.  Each subscription logs ``matched <topic>: N
publisher(s)`` when its match count changes (tests and the bench start
publishing only after that: a sample sent before the reader matched the
writer is dropped by DDS).

Loss bounds.  SIGINT/SIGTERM: nothing that reached a callback is lost
(messages still queued in DDS at the signal are not taken).  SIGKILL: the
open chunk is lost, at most ``chunk_size_kib`` of data and (with
``flush_period_s`` > 0) at most that much time; ``dar-bag-recover`` restores
the rest.  All seven topics at 1 kHz are ~1.1 MB/s, so the default 64 KiB
chunk is ~57 ms, ~400 messages: >= 99 % of a recording longer than ~6 s
survives (16 KiB: ~100 messages, test_recorder_node).

Parameters (read-only; a bad start-up value exits 2 with one line naming it):
``output`` (required), ``overwrite``, ``config_json`` (YAML-quote it on the
command line, :func:`ros_param` does), ``topics``, ``flush_period_s``,
``report_period_s``, ``queue_depth``, ``chunk_size_kib``, and the standard
``use_sim_time``.  Timers run on the steady clock, so flushes and reports
go on while sim time stands still.

Bench: :mod:`dar_sim.bench.recorder` (a publisher process and this node on
a leased domain).
"""
from __future__ import annotations

import functools
import json
import os
import re
import sys
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from dar_control.errors import BagError, ConfigError
from dar_control.nodes import runtime, topics
from dar_control.nodes.params import ParamSpec, declare_parameters
from dar_control.recording import BagWriter, layout, msgdefs
from dar_control.realtime import PRIORITY_HELP, PRIORITY_RANGE

MSG_CLASSES = {layout.JOINT_STATE_TYPE: JointState, layout.FLOAT_ARRAY_TYPE: Float64MultiArray,
               layout.CLOCK_TYPE: ClockMsg}
#: QoS the nodes publish with (nodes/topics.py; the bench publisher uses them)
PUB_QOS = {t: topics.CLOCK_PUB_QOS if t == layout.CLOCK else topics.STATE_QOS for t in layout.TOPIC_TYPES}

SPECS = [
    # a realtime session sets it below the loop's: at normal priority, beside a
    # SCHED_FIFO loop, this recorder lost ~40 % of /dar/effort_command (A/B)
    ParamSpec("rt_priority", 0, PRIORITY_HELP, range=PRIORITY_RANGE,
              read_only=True),
    ParamSpec("output", "", "bag directory to create (required); refused if it exists unless overwrite",
              read_only=True),
    ParamSpec("overwrite", False, "replace an existing bag directory at output", read_only=True),
    ParamSpec("config_json", "", "the run configuration, a JSON object stored in the bag ('' = {}); "
              "pass it YAML-quoted: config_json:='{...}'", read_only=True),
    ParamSpec("topics", list(layout.RUN_TOPICS), "topics to record (any of the layout's topics)",
              type="string_array", read_only=True),
    ParamSpec("flush_period_s", 1.0, "write the open chunk this often [s] (0 = only when it is full); "
              "bounds in time what a SIGKILL loses", range=(0.0, 3600.0), read_only=True),
    ParamSpec("report_period_s", 1.0, "log the message counts this often when they changed [s] (0 = never)",
              range=(0.0, 3600.0), read_only=True),
    ParamSpec("queue_depth", 1000, "keep-last depth of every subscription (reliable, volatile); the slack "
              "before a busy recorder drops messages, 1000 = 1 s per topic at 1 kHz",
              range=(1, 100_000), read_only=True),
    ParamSpec("chunk_size_kib", 64, "MCAP chunk size [KiB]; bounds in size what a SIGKILL loses",
              range=(1, 65536), read_only=True),
]


def _check(p: Mapping[str, Any]) -> str | None:
    if not p["output"].strip():
        return "parameter 'output' is required (the bag directory to create), e.g. -p output:=runs/r1"
    topics = list(p["topics"])
    unknown = [t for t in topics if t not in layout.TOPIC_TYPES]
    if unknown or not topics or len(set(topics)) != len(topics):
        return (f"parameter 'topics' = {topics} must be distinct topics of {sorted(layout.TOPIC_TYPES)}"
                + (f"; unknown {unknown}" if unknown else ""))
    try:
        config = json.loads(p["config_json"]) if p["config_json"].strip() else {}
    except json.JSONDecodeError as err:
        return f"parameter 'config_json' is not JSON ({err}); pass it YAML-quoted: config_json:='{{...}}'"
    if not isinstance(config, dict):
        return f"parameter 'config_json' must be a JSON object, got a {type(config).__name__}"
    return None


class RecorderNode(Node):
    """Raw subscriptions -> BagWriter; see the module docstring."""

    def __init__(self) -> None:
        super().__init__("recorder")
        self.params = p = declare_parameters(self, SPECS, check=_check)
        self.rt_priority = p["rt_priority"]     # run_node raises the process to it
        config = json.loads(p["config_json"]) if p["config_json"].strip() else {}
        for topic in p["topics"]:   # load the typestore now: the first message of a topic must not stall
            msgdefs.msgdef(layout.TOPIC_TYPES[topic])
        self.output = Path(p["output"])
        try:
            self.bag = BagWriter(self.output, config=config, overwrite=p["overwrite"],
                                 chunk_size=p["chunk_size_kib"] * 1024)
        except BagError as err:
            hint = "; set overwrite:=true to replace it" if "exists already" in str(err) else ""
            raise ConfigError(f"parameter 'output' = '{self.output}': {err}{hint}") from None
        try:
            self.topics = tuple(p["topics"])
            self.counts = dict.fromkeys(self.topics, 0)
            self._added: set[str] = set()
            clock = self.get_clock()
            # ROS time without sim time is the system time: time.time_ns() is 3x cheaper than Clock.now()
            self._now = (lambda: clock.now().nanoseconds) if self.get_parameter("use_sim_time").value \
                else time.time_ns
            self.qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=p["queue_depth"],
                                  reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
            for topic in self.topics:
                events = SubscriptionEventCallbacks(matched=functools.partial(self._on_matched, topic))
                self.create_subscription(MSG_CLASSES[layout.TOPIC_TYPES[topic]], topic,
                                         self._callback(topic), self.qos, raw=True,
                                         event_callbacks=events)
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            if p["flush_period_s"] > 0:
                self.create_timer(p["flush_period_s"], self.bag.flush, clock=steady)
            self._reported = -1
            if p["report_period_s"] > 0:
                self.create_timer(p["report_period_s"], self._report, clock=steady)
        except BaseException:
            self.bag.close()
            raise
        self.get_logger().info(f"recording {len(self.topics)} topics into {self.output}")

    def _callback(self, topic: str) -> Any:
        write, now, counts, added = self.bag.write, self._now, self.counts, self._added

        def on_message(data: bytes) -> None:   # the hot path: ~7000 calls/s
            if topic not in added:
                self._add(topic)
            write(topic, data, now())
            counts[topic] += 1
        return on_message

    def _on_matched(self, topic: str, status: Any) -> None:
        self.get_logger().info(f"matched {topic}: {status.current_count} publisher(s)")

    def _add(self, topic: str) -> None:
        try:
            offered = self.get_publishers_info_by_topic(topic)
        except Exception:  # noqa: BLE001 - graph query at shutdown: the QoS metadata is not worth a lost bag
            offered = []
        self.bag.add_topic(topic, layout.TOPIC_TYPES[topic], offered or self.qos)
        self._added.add(topic)

    def summary(self) -> str:
        return f"{sum(self.counts.values())} messages (" + ", ".join(
            f"{t}: {n}" for t, n in self.counts.items()) + ")"

    def _report(self) -> None:
        total = sum(self.counts.values())
        if total != self._reported:
            self._reported = total
            self.get_logger().info(f"received {self.summary()}")

    def close(self) -> None:
        """Finalise the bag (idempotent); every subscribed topic is in it, with or without messages."""
        if self.bag.closed:
            return
        try:
            for topic in self.topics:
                if topic not in self._added:
                    self._add(topic)
        finally:
            self.bag.close()
        print(f"recorder: wrote {self.output}: {self.summary()}", flush=True)

    def on_exit(self) -> None:
        self.close()

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> int:
    return runtime.run_node(RecorderNode, args)


def ros_param(name: str, value: Any) -> str:
    """``name:=value`` for ``--ros-args -p``: the value is YAML there, so strings are single-quoted
    (JSON text such as ``config_json`` included) and bools/lists spelled out."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, (list, tuple)):
        text = "[" + ",".join(ros_param("", v)[2:] for v in value) + "]"
    elif isinstance(value, (str, os.PathLike)):
        text = "'" + str(value).replace("'", "''") + "'"
    else:
        text = str(value)
    return f"{name}:={text}"


def recorder_argv(output: str | os.PathLike[str], *, config: Mapping[str, Any] | None = None,
                  **params: Any) -> list[str]:
    """``python -m dar_control.nodes.recorder --ros-args -p output:=... [-p config_json:=...] -p k:=v ...``."""
    argv = [sys.executable, "-m", "dar_control.nodes.recorder", "--ros-args", "-p", ros_param("output", output)]
    if config is not None:
        argv += ["-p", ros_param("config_json", json.dumps(config))]
    for k, v in params.items():
        argv += ["-p", ros_param(k, v)]
    return argv


def matched_topics(log_text: str) -> set[str]:
    """Topics whose subscription the recorder reported matched to >= 1 publisher (last report counts)."""
    last = {t: int(n) for t, n in re.findall(r"matched (\S+): (\d+) publisher", log_text)}
    return {t for t, n in last.items() if n > 0}


def received_count(log_text: str) -> int | None:
    """The recorder's last reported total of received messages (None before the first report)."""
    got = re.findall(r"received (\d+) messages", log_text)
    return int(got[-1]) if got else None


if __name__ == "__main__":
    sys.exit(main())
