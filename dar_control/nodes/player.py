"""``dar-play`` / ``player``: republish a recorded bag on its topics with the recorded timing.

    dar-play runs/r1 [--rate 2] [--loop] [--clock] [--topics /dar/joint_states ...]
                     [--start 3.0] [--end 5.0] [--wait-for-subscribers 1] [--delay 0.5]
    ros2 run dar_aifo player runs/r1 --clock

Messages go out as the recorded CDR bytes (``Publisher.publish(bytes)``, no
deserialization), with each topic's recorded QoS (reliability, durability and
history of the first offered profile; reliable keep-last publishers keep at
least :data:`RELIABLE_DEPTH` samples, so a reader that falls behind for a
moment loses nothing, and at the end of the bag the node waits up to
:data:`ACK_TIMEOUT_S` for reliable readers to acknowledge every message
before it goes away). Message k is published at the
absolute deadline ``t0 + (log_k - log_window_start) / rate`` on the monotonic
clock (no accumulated ``sleep(dt)`` drift; a late message goes out at once and
the next deadlines stay where they were). ``--start``/``--end`` are bag times
[s] relative to the bag's first message. ``--clock`` publishes
``rosgraph_msgs/Clock`` = the bag time of the messages about to go out
(whenever it advances) and skips the recorded ``/clock``, so sim-time nodes
follow the bag (under ``--loop`` the clock jumps back at each pass).

The bag is read by a background thread into a bounded queue; playback starts
after the queue is full or the bag is read (for the runs of this project,
the whole bag, so reading never competes with publishing). Ctrl-C, SIGTERM
or the end of the bag stop the node through :func:`~.common.run_node`; it
logs how many messages it published and how late they were (p50/p99/max).
"""
from __future__ import annotations

import argparse
import gc
import importlib
import math
import os
import queue
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import yaml

from dar_control.errors import BagError, ConfigError
from dar_control.recording import layout, mcap_files, msgdefs, read_messages
from dar_control.recording.channels import file_channels

_NS = 1_000_000_000
PREFETCH = 200_000          # messages read ahead (and the largest bag cached for --loop)
RELIABLE_DEPTH = 1000        # history depth of reliable keep-last publishers (>= the recorded one)
ACK_TIMEOUT_S = 5.0         # at the end of the bag, how long reliable readers get to acknowledge it all
SPIN_S = 0.0002             # the last 0.2 ms before a deadline are spun, not slept (see wait_until)


@dataclass(frozen=True)
class PlayOptions:
    """What ``dar-play`` is asked to do (validated by :func:`check_options`)."""

    bag: str
    rate: float = 1.0
    loop: bool = False
    clock: bool = False
    topics: tuple[str, ...] | None = None
    start: float | None = None          # [s] bag time from the first message
    end: float | None = None
    wait_for_subscribers: int = 0
    wait_timeout: float = 10.0
    delay: float = 0.0
    progress: bool = True


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str
    qos: dict[str, Any]                 # first offered profile (rosbag2 v9 form), {} if none recorded


# ------------------------------------------------------------- ROS-free core
def check_options(o: PlayOptions) -> PlayOptions:
    """ConfigError naming the option for a rate <= 0, a negative or inverted window, ..."""
    if not (o.rate > 0 and math.isfinite(o.rate)):
        raise ConfigError(f"--rate = {o.rate!r} is out of range; allowed (0, inf)")
    for name in ("start", "end"):
        x = getattr(o, name)
        if x is not None and not (x >= 0 and math.isfinite(x)):
            raise ConfigError(f"--{name} = {x!r} is out of range; allowed [0, inf) s")
    if o.start is not None and o.end is not None and o.end < o.start:
        raise ConfigError(f"--end = {o.end} s is before --start = {o.start} s")
    if o.wait_for_subscribers < 0 or not (o.wait_timeout >= 0) or not (o.delay >= 0):
        raise ConfigError("--wait-for-subscribers, --wait-timeout and --delay must be >= 0")
    return o


def bag_topics(path: str | os.PathLike[str]) -> dict[str, TopicInfo]:
    """Topics of a bag: every channel of every file, wherever its record stands
    (:func:`~dar_control.recording.channels.file_channels`)."""
    out: dict[str, TopicInfo] = {}
    for file in mcap_files(path):
        found = file_channels(file)
        for ch in found.channels.values():
            schema = found.schema_of(ch)
            try:
                profiles = yaml.safe_load(ch.metadata.get("offered_qos_profiles", "") or "[]") or []
            except yaml.YAMLError:
                profiles = []
            qos = profiles[0] if profiles and isinstance(profiles[0], dict) else {}
            out.setdefault(ch.topic, TopicInfo(ch.topic, schema.name if schema else "", qos))
    return out


def messages(path: str | os.PathLike[str], topics: set[str] | None, start: float | None,
             end: float | None) -> Iterator[tuple[str, int, bytes]]:
    """``(topic, log time ns, CDR bytes)`` in file order within [start, end] (seconds from the
    first message of the bag, any topic)."""
    first = None
    lo = None if start is None else round(start * _NS)
    hi = None if end is None else round(end * _NS)
    for topic, _, log, data in read_messages(path, raw=True):
        if first is None:
            first = log
        rel = log - first
        if hi is not None and rel > hi:
            return
        if (lo is not None and rel < lo) or (topics is not None and topic not in topics):
            continue
        yield topic, log, data


class Prefetch:
    """A thread that reads :func:`messages` into a bounded queue; iterate to consume."""

    _DONE = object()

    def __init__(self, gen: Iterator[Any], maxsize: int = PREFETCH):
        self._q: queue.Queue = queue.Queue(maxsize)
        self._gen = gen
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.finished = threading.Event()
        self._t = threading.Thread(target=self._run, name="dar-play-read", daemon=True)
        self._t.start()

    def _run(self) -> None:
        try:
            for item in self._gen:
                while not self._stop.is_set():
                    try:
                        self._q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self._stop.is_set():
                    return
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            self.error = exc
        finally:
            self.finished.set()
            while not self._stop.is_set():
                try:
                    self._q.put(self._DONE, timeout=0.1)
                    return
                except queue.Full:
                    continue

    def preroll(self, stop: threading.Event) -> None:
        """Wait until the queue is full or the bag is read (or ``stop``)."""
        while not (self.finished.is_set() or self._q.full() or stop.is_set()):
            stop.wait(0.01)

    def __iter__(self) -> Iterator[Any]:
        while True:
            item = self._q.get()
            if item is self._DONE:
                if self.error is not None:
                    raise self.error
                return
            yield item

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)


def wait_until(deadline_ns: int, stop: threading.Event) -> bool:
    """Block until monotonic time ``deadline_ns``; False if ``stop`` was set first.

    Sleeps (``Event.wait``, interruptible) until :data:`SPIN_S` before the
    deadline, then spins: a thread woken from sleep is late by the scheduler's
    wake-up latency (0.05-0.2 ms idle, ms under load, measured here), a spinning
    one is on the CPU already. At 1 kHz the spin costs about 10 % of a core.
    """
    left = (deadline_ns - time.monotonic_ns()) / _NS
    if left > SPIN_S and stop.wait(left - SPIN_S):
        return False
    while time.monotonic_ns() < deadline_ns:
        pass
    return not stop.is_set()


def lateness_summary(late_ns: Sequence[int]) -> str:
    if not len(late_ns):
        return "no message published"
    a = np.asarray(late_ns, dtype=float) / 1e6
    return (f"lateness p50 {np.percentile(a, 50):.3f} ms, p99 {np.percentile(a, 99):.3f} ms, "
            f"max {a.max():.3f} ms (message {int(np.argmax(a)) + 1} of {a.size})")


# --------------------------------------------------------------------- node
def _msg_class(msgtype: str) -> Any:
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _qos(profile: dict[str, Any], topic: str) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from .topics import CLOCK_PUB_QOS, STATE_QOS
    if not profile:
        return CLOCK_PUB_QOS if topic == layout.CLOCK else STATE_QOS
    rel = ReliabilityPolicy.BEST_EFFORT if profile.get("reliability") == "best_effort" else ReliabilityPolicy.RELIABLE
    dur = DurabilityPolicy.TRANSIENT_LOCAL if profile.get("durability") == "transient_local" \
        else DurabilityPolicy.VOLATILE
    hist = HistoryPolicy.KEEP_ALL if profile.get("history") == "keep_all" else HistoryPolicy.KEEP_LAST
    depth = max(1, int(profile.get("depth", 10) or 10))
    if rel == ReliabilityPolicy.RELIABLE and hist == HistoryPolicy.KEEP_LAST:
        depth = max(depth, RELIABLE_DEPTH)    # depth is not matched: a deeper writer history only loses less
    return QoSProfile(history=hist, depth=depth, reliability=rel, durability=dur)


def _raw_publish(pub: Any) -> Any:
    """``pub.publish`` for bytes without rclpy's per-call handle context (13 -> 2 us
    measured); safe because the publisher outlives the playback thread
    (on_exit joins it before the node is destroyed). Falls back to ``pub.publish``."""
    inner = getattr(pub, "_Publisher__publisher", None)
    return getattr(inner, "publish_raw", None) or pub.publish


def make_player_node(opts: PlayOptions, topics: dict[str, TopicInfo]) -> Any:
    from rclpy.node import Node

    from .runtime import request_stop
    from .topics import CLOCK_PUB_QOS

    class PlayerNode(Node):
        def __init__(self) -> None:
            super().__init__("dar_player")
            self.opts = opts
            self.pubs: dict[str, Any] = {}
            for name, info in topics.items():
                if opts.clock and name == layout.CLOCK:
                    continue
                self.pubs[name] = self.create_publisher(_msg_class(info.msgtype), name, _qos(info.qos, name))
            from rosgraph_msgs.msg import Clock
            self.clock_pub = self.create_publisher(Clock, layout.CLOCK, CLOCK_PUB_QOS) if opts.clock else None
            self.send = {name: _raw_publish(p) for name, p in self.pubs.items()}
            self.send_clock = _raw_publish(self.clock_pub) if self.clock_pub is not None else None
            self.stop_event = threading.Event()
            self.published = 0
            self.late: list[int] = []
            self._clock_ns = -1
            self.error: BaseException | None = None
            self.thread = threading.Thread(target=self._main, name="dar-play", daemon=True)
            self.get_logger().info(f"playing {opts.bag}: {sorted(self.pubs)} at rate {opts.rate:g}"
                                   + (" with /clock" if opts.clock else "") + (" (loop)" if opts.loop else ""))
            self.thread.start()

        # -- playback thread
        def _main(self) -> None:
            try:
                self._wait_for_subscribers()
                if self.opts.delay and self.stop_event.wait(self.opts.delay):
                    return
                self._play()
                if not self.stop_event.is_set():
                    self._wait_acked()
            except BaseException as exc:  # noqa: BLE001 - reported by on_exit
                self.error = exc
            finally:
                if not self.stop_event.is_set():
                    request_stop(0 if self.error is None else 1)

        def _wait_for_subscribers(self) -> None:
            n = self.opts.wait_for_subscribers
            if not n:
                return
            deadline = time.monotonic() + self.opts.wait_timeout
            while sum(p.get_subscription_count() for p in self.pubs.values()) < n:
                if time.monotonic() > deadline:
                    self.get_logger().warning(f"fewer than {n} subscription(s) matched after "
                                              f"{self.opts.wait_timeout:g} s; playing anyway")
                    return
                if self.stop_event.wait(0.01):
                    return

        def _wait_acked(self) -> None:
            """Destroying a publisher drops what its reliable readers have not acknowledged yet
            (a reader starved for a moment asks for the repair later): wait for their acks first."""
            from rclpy.duration import Duration
            deadline = time.monotonic() + ACK_TIMEOUT_S
            for name, pub in [*self.pubs.items(), (layout.CLOCK, self.clock_pub)]:
                left = deadline - time.monotonic()
                if pub is not None and not pub.wait_for_all_acked(Duration(nanoseconds=max(0, int(left * 1e9)))):
                    self.get_logger().warning(f"{name}: not every message acknowledged by its reliable "
                                              f"readers within {ACK_TIMEOUT_S:g} s of the end")

        def _play(self) -> None:
            # A full collection walks every object of rclpy & co. (~20 ms here, measured
            # mid-playback); frozen objects are skipped, so collections stay sub-ms.
            gc.collect()
            gc.freeze()
            o = self.opts
            wanted = set(self.pubs)
            cache: list[tuple[str, int, bytes]] | None = None
            origin = None
            bar = _bar(o)
            try:
                while not self.stop_event.is_set():
                    if cache is not None:
                        source: Any = cache
                    else:
                        src = Prefetch(messages(o.bag, wanted, o.start, o.end))
                        src.preroll(self.stop_event)
                        source = src
                    record: list | None = [] if cache is None and o.loop else None
                    first = last = None
                    self._clock_ns = -1                  # a new pass: the clock may jump back
                    try:
                        for topic, log, data in source:
                            if first is None:
                                first = log
                                now = time.monotonic_ns()
                                origin = now if origin is None else max(now, origin)
                            if not wait_until(origin + round((log - first) / o.rate), self.stop_event):
                                return
                            self._publish(topic, log, data, origin + round((log - first) / o.rate))
                            last = log
                            if record is not None:
                                record.append((topic, log, data))
                                if len(record) > PREFETCH:
                                    record = None
                            if bar is not None and self.published % 200 == 0:
                                bar.update((log - first) / _NS - bar.n)
                    finally:
                        if source is not cache:
                            source.close()
                    if first is None or not o.loop:
                        return
                    cache = record if record is not None else cache
                    origin += round((last - first) / o.rate)
            finally:
                if bar is not None:
                    bar.close()

        def _publish(self, topic: str, log: int, data: bytes, deadline: int) -> None:
            if self.send_clock is not None and log > self._clock_ns:
                self.send_clock(msgdefs.encode_clock(log))
                self._clock_ns = log
            self.send[topic](data)
            self.late.append(time.monotonic_ns() - deadline)
            self.published += 1

        # -- run_node hooks
        def on_exit(self) -> None:
            self.stop_event.set()
            self.thread.join(5.0)
            if self.error is not None:
                raise self.error
            self.get_logger().info(f"published {self.published} messages; {lateness_summary(self.late)}")

    return PlayerNode()


def _bar(o: PlayOptions):
    if not o.progress or not sys.stderr.isatty():
        return None
    from tqdm import tqdm
    return tqdm(desc="dar-play", unit="s bag", leave=False, bar_format="{desc}: {n:.2f} {unit} [{elapsed}]")


# ---------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dar-play", description=__doc__.split("\n\n")[0],
                                epilog="ROS arguments go after --ros-args.")
    p.add_argument("bag", help="bag directory or .mcap file")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default: %(default)s)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--clock", action="store_true",
                   help="publish /clock from the bag time (replaces a recorded /clock)")
    p.add_argument("--topics", nargs="+", default=None, metavar="TOPIC", help="only these topics")
    p.add_argument("--start", type=float, default=None, metavar="S",
                   help="bag time to start at [s from the first message]")
    p.add_argument("--end", type=float, default=None, metavar="S",
                   help="bag time to stop at [s from the first message]")
    p.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                   help="before playing, wait until N subscriptions (summed over the played topics) "
                        "have matched, at most --wait-timeout")
    p.add_argument("--wait-timeout", type=float, default=10.0, metavar="S", help="(default: %(default)s s)")
    p.add_argument("--delay", type=float, default=0.0, metavar="S", help="wait this long before playing [s]")
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    return p


def options_from_args(argv: Sequence[str]) -> PlayOptions:
    a = build_parser().parse_args(argv)
    return check_options(PlayOptions(
        bag=a.bag, rate=a.rate, loop=a.loop, clock=a.clock, topics=tuple(a.topics) if a.topics else None,
        start=a.start, end=a.end, wait_for_subscribers=a.wait_for_subscribers, wait_timeout=a.wait_timeout,
        delay=a.delay, progress=not a.no_progress))


def select_topics(opts: PlayOptions) -> dict[str, TopicInfo]:
    """The bag's topics that will be played; BagError/ConfigError if none or unknown."""
    if not Path(opts.bag).exists():
        raise BagError(f"{opts.bag} does not exist")
    topics = bag_topics(opts.bag)
    if opts.topics is not None:
        unknown = sorted(set(opts.topics) - set(topics))
        if unknown:
            raise ConfigError(f"--topics {unknown} not in the bag; it has {sorted(topics)}")
        topics = {k: v for k, v in topics.items() if k in opts.topics}
    if not topics:
        raise BagError(f"{opts.bag} holds no topic to play")
    return topics


def main(args: Sequence[str] | None = None) -> int:
    """``args``: a full argv, program name first (as ``rclpy.init`` takes it); default sys.argv."""
    from rclpy.utilities import remove_ros_args

    from .runtime import run_node
    argv = list(sys.argv if args is None else args)
    try:
        opts = options_from_args(remove_ros_args(argv)[1:])
        topics = select_topics(opts)
    except (ConfigError, BagError) as exc:
        print(f"dar-play: error: {exc}", file=sys.stderr)
        return 2
    return run_node(lambda: make_player_node(opts, topics), argv)


if __name__ == "__main__":
    raise SystemExit(main())
