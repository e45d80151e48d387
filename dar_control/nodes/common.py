"""Shared pieces of the dar_aifo nodes: topics, QoS, messages, validation, main().

Everything a node needs besides its core object, so that each node stays a
thin wrapper (STYLE §6). Parameters are in :mod:`dar_control.nodes.params`.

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

Executors: :func:`run_node` spins ``rclpy.experimental.EventsExecutor`` by
default (``executor='single'`` or ``DAR_ROS_EXECUTOR=single``: the
SingleThreadedExecutor); the MultiThreadedExecutor is refused. The
EventsExecutor of rclpy 7.1.6 dispatches nothing when spun without a timeout,
so every spin here passes a finite one (docs/topics.md "Executors"). On exit
every node waits (bounded) for its reliable writers' acknowledgements, so
what it sends last arrives.
"""
from __future__ import annotations

import array
import fcntl
import itertools
import os
import signal
import socket
import re
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from dar_control.errors import ConfigError, DarError, DimensionError, DomainError
from dar_control.params import JOINT_NAMES
from dar_control.realtime import limit_blas_threads, set_realtime_priority
from dar_control.recording import layout as L

from .process import ORPHAN_SIGNAL, accept_stop_signals, die_with_parent, expected_parent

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

def announced_publisher(node: Any, msg_type: Any, topic: str, qos: QoSProfile) -> Any:
    """A publisher that logs ``publisher <topic> matched: N subscription(s)``
    whenever its matches change: a reader's match and the writer's are seen
    apart, and a writer sends only to readers it has matched, so a session
    waits on both sides (:func:`publisher_matches`) before the loop runs."""
    def on_matched(status: Any) -> None:
        node.get_logger().info(f"publisher {topic} matched: {status.current_count} subscription(s)")
    return node.create_publisher(msg_type, topic, qos,
                                 event_callbacks=PublisherEventCallbacks(matched=on_matched))


def publisher_matches(log_text: str) -> dict[str, int]:
    """Each announced publisher's last reported subscription count (:func:`announced_publisher`)."""
    return {t: int(n) for t, n in re.findall(r"publisher (\S+) matched: (\d+) subscription", log_text)}


EXIT_OK, EXIT_ERROR, EXIT_CONFIG = 0, 1, 2
_INT32_MAX = 2**31 - 1


# --------------------------------------------------------------------- stamps
def ns_to_stamp(ns: int) -> Time:
    """Nanoseconds (>= 0) to ``builtin_interfaces/Time`` (int32 sec, uint32 nanosec)."""
    ns = int(ns)
    if ns < 0 or ns // 1_000_000_000 > _INT32_MAX:
        raise DomainError(f"stamp_ns = {ns} is outside [0, {_INT32_MAX}e9 + 999999999] ns")
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


# ------------------------------------------------------------------- messages
def _doubles(values: Any, what: str, n: int | None = None) -> array.array:
    a = np.ascontiguousarray(values, dtype=np.float64)
    if a.ndim != 1:
        raise DimensionError(f"{what} must be 1-D; got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise DimensionError(f"{what} has {a.shape[0]} elements; expected {n} (one per name)")
    out = array.array("d")
    out.frombytes(a.tobytes())
    return out


def joint_state_msg(names: Sequence[str], stamp_ns: int, position: Any,
                    velocity: Any = None, effort: Any = None, frame_id: str = "") -> JointState:
    """A JointState with every given field of ``len(names)``; ``None`` leaves a field empty."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    n = len(msg.name)
    msg.position = _doubles(position, "position", n)
    if velocity is not None:
        msg.velocity = _doubles(velocity, "velocity", n)
    if effort is not None:
        msg.effort = _doubles(effort, "effort", n)
    return msg


def reference_msg(stamp_ns: int, q_d: Any, qd_d: Any, qdd_d: Any,
                  names: Sequence[str] = JOINT_NAMES) -> JointState:
    """Reference point as JointState: position = q_d [rad], velocity = q̇_d [rad/s],
    effort = q̈_d, the desired *acceleration* in rad/s² (not a torque);
    ``header.stamp`` is the time the point applies (DESIGN §5)."""
    return joint_state_msg(names, stamp_ns, q_d, qd_d, qdd_d)


def float_array_msg(data: Any, labels: Sequence[tuple[str, int]]) -> Float64MultiArray:
    """Concatenated labelled segments, e.g. ``[('e', 4), ('s', 4), ('U', 4), ('sat', 4)]``.

    The ROS convention (std_msgs/MultiArrayLayout) describes one dense tensor:
    ``dim[0].stride`` = number of elements, ``dim[i].stride = dim[i].size *
    dim[i+1].stride``. Our payloads are a concatenation of 1-D blocks, so each
    dim is one segment with ``size`` = its length and ``stride`` = the number
    of elements from the segment's start to the end of the data (sizes of this
    and all following segments). Hence ``dim[0].stride`` is the total as the
    convention requires, a single segment is exactly the conventional 1-D
    layout, and segment i starts at ``data_offset + dim[0].stride - dim[i].stride``.
    ``data_offset`` is 0.
    """
    sizes = [int(s) for _, s in labels]
    names = [str(lbl) for lbl, _ in labels]
    if not labels or any(s < 0 for s in sizes) or len(set(names)) != len(names) or "" in names:
        raise DimensionError(f"labels must be unique non-empty (label, size >= 0) pairs; got {labels!r}")
    msg = Float64MultiArray()
    msg.data = _doubles(data, "data", sum(sizes))
    remaining = sum(sizes)
    for name, size in zip(names, sizes):
        msg.layout.dim.append(MultiArrayDimension(label=name, size=size, stride=remaining))
        remaining -= size
    msg.layout.data_offset = 0
    return msg


# ----------------------------------------------------------------- validation
class MessageRejected(DomainError):
    """An incoming message that cannot be used; ``reason`` is a short key for counting."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class Reason:
    DUPLICATE_NAME = "duplicate_name"
    UNEXPECTED_NAME = "unexpected_name"
    MISSING_NAME = "missing_name"
    WRONG_LENGTH = "wrong_length"
    NON_FINITE = "non_finite"
    STAMP_BACKWARDS = "stamp_backwards"
    BAD_LAYOUT = "bad_layout"
    UNDECODABLE = "undecodable"


def _finite(a: np.ndarray, what: str) -> np.ndarray:
    if not np.isfinite(a).all():
        bad = np.flatnonzero(~np.isfinite(a)).tolist()
        raise MessageRejected(Reason.NON_FINITE, f"{what} has non-finite values at indices {bad}")
    return a


@dataclass(frozen=True)
class JointArrays:
    """Validated JointState content in the expected name order; ``None`` = field was empty."""
    stamp_ns: int
    position: np.ndarray | None
    velocity: np.ndarray | None
    effort: np.ndarray | None


def validate_joint_state(msg: JointState, names: Sequence[str] = JOINT_NAMES, *,
                         required: Iterable[str] = ("position",)) -> JointArrays:
    """Check a JointState and return its arrays reordered to ``names``.

    Names must be exactly ``names`` in any order (duplicates, extra and missing
    names are rejected). Each of position/velocity/effort is either empty
    (allowed unless listed in ``required``) or one value per name, all finite.
    Raises :class:`MessageRejected` with the reason.
    """
    got = list(msg.name)
    expected = tuple(names)
    if tuple(got) == expected:
        order = None
    else:
        if len(set(got)) != len(got):
            dup = sorted({n for n in got if got.count(n) > 1})
            raise MessageRejected(Reason.DUPLICATE_NAME, f"names {dup} appear more than once")
        extra = [n for n in got if n not in expected]
        if extra:
            raise MessageRejected(Reason.UNEXPECTED_NAME, f"names {extra} not in {list(expected)}")
        missing = [n for n in expected if n not in got]
        if missing:
            raise MessageRejected(Reason.MISSING_NAME, f"names {missing} missing")
        order = np.array([got.index(n) for n in expected])
    req = set(required)
    out = {}
    for field in ("position", "velocity", "effort"):
        raw = getattr(msg, field)
        if len(raw) == 0 and field not in req:
            out[field] = None
            continue
        if len(raw) != len(got):
            raise MessageRejected(Reason.WRONG_LENGTH,
                                  f"{field} has {len(raw)} values for {len(got)} names")
        a = np.frombuffer(raw, dtype=np.float64) if isinstance(raw, array.array) \
            else np.asarray(raw, dtype=np.float64)
        a = a[order] if order is not None else a.copy()
        out[field] = _finite(a, field)
    return JointArrays(stamp_to_ns(msg.header.stamp), **out)


def validate_reference(msg: JointState, names: Sequence[str] = JOINT_NAMES) -> JointArrays:
    """A reference needs q_d, q̇_d and q̈_d (position, velocity, effort), see :func:`reference_msg`."""
    return validate_joint_state(msg, names, required=("position", "velocity", "effort"))


def validate_float_array(msg: Float64MultiArray, size: int, what: str = "data") -> np.ndarray:
    """Exactly ``size`` finite values (the layout is not required: a hand-made
    ``[τ1, τ2, τ3, τ4]`` command is accepted)."""
    if len(msg.data) != size:
        raise MessageRejected(Reason.WRONG_LENGTH, f"{what} has {len(msg.data)} values; expected {size}")
    return _finite(np.array(msg.data, dtype=np.float64), what)


def decode_float_array(msg: Float64MultiArray,
                       expected: Sequence[tuple[str, int]] | None = None) -> dict[str, np.ndarray]:
    """Inverse of :func:`float_array_msg`: label -> array (copies), layout checked.

    With ``expected`` the labels and sizes must match it exactly (in order).
    """
    dims = list(msg.layout.dim)
    if not dims:
        raise MessageRejected(Reason.BAD_LAYOUT, "layout has no labelled dimensions")
    sizes = [int(d.size) for d in dims]
    labels = [d.label for d in dims]
    strides = [int(d.stride) for d in dims]
    want = [sum(sizes[i:]) for i in range(len(sizes))]
    if strides != want or len(set(labels)) != len(labels) or "" in labels:
        raise MessageRejected(Reason.BAD_LAYOUT,
                              f"labels {labels}, sizes {sizes}, strides {strides}; expected strides {want} "
                              "and unique non-empty labels")
    if expected is not None and list(zip(labels, sizes)) != [(str(a), int(b)) for a, b in expected]:
        raise MessageRejected(Reason.BAD_LAYOUT, f"layout {list(zip(labels, sizes))} != expected {list(expected)}")
    off = int(msg.layout.data_offset)
    if len(msg.data) != off + want[0]:
        raise MessageRejected(Reason.WRONG_LENGTH, f"{len(msg.data)} values for data_offset {off} + {want[0]}")
    data = np.array(msg.data, dtype=np.float64)
    out, start = {}, off
    for label, size in zip(labels, sizes):
        out[label] = data[start:start + size]
        start += size
    return out


class MonotonicStamp:
    """Rejects stamps that go backwards (equal stamps too unless ``allow_equal``).

    Call :meth:`check` after the content has been validated: only accepted
    stamps move the tracker. :meth:`reset` after a deliberate time jump.
    """

    def __init__(self, allow_equal: bool = True):
        self.allow_equal = allow_equal
        self.last_ns: int | None = None

    def check(self, stamp: Time | int) -> int:
        ns = stamp if isinstance(stamp, int) else stamp_to_ns(stamp)
        last = self.last_ns
        if last is not None and (ns < last or (ns == last and not self.allow_equal)):
            raise MessageRejected(Reason.STAMP_BACKWARDS, f"stamp {ns} ns after {last} ns")
        self.last_ns = ns
        return ns

    def reset(self) -> None:
        self.last_ns = None


class RejectCounter:
    """Counts rejected messages per reason; warns at most once per ``period_s``
    per reason through ``logger`` with the running count. Never raises."""

    def __init__(self, logger: Any, *, what: str = "message", period_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic):
        self._logger, self._what, self._period, self._clock = logger, what, period_s, clock
        self.counts: dict[str, int] = {}
        self._last_log: dict[str, float] = {}
        self._at_last_log: dict[str, int] = {}

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def reject(self, reason: str, detail: str = "") -> None:
        try:
            n = self.counts[reason] = self.counts.get(reason, 0) + 1
            now = self._clock()
            last = self._last_log.get(reason)
            if last is None or now - last >= self._period:
                since = n - self._at_last_log.get(reason, 0)
                self._last_log[reason], self._at_last_log[reason] = now, n
                self._logger.warning(f"rejected {self._what} ({reason}): {detail} "
                                     f"[{n} so far, {since} since last report]")
        except Exception:  # a logging failure must not take the control loop down
            pass

    def call(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """``fn(*args, **kwargs)``, or ``None`` after counting a DomainError it raised."""
        try:
            return fn(*args, **kwargs)
        except DomainError as err:
            self.reject(getattr(err, "reason", type(err).__name__), getattr(err, "detail", str(err)))
            return None


# ------------------------------------------------------- environment / domains
def ros_env_vars(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """An environment for ROS processes: the domain, LOCALHOST discovery (DESIGN §9),
    the venv on AMENT_PREFIX_PATH (the PyPI wheels do not set it) and no
    ROS_LOCALHOST_ONLY (deprecated; it overrides the discovery range)."""
    env = dict(os.environ if base is None else base)
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    parts = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p and p != sys.prefix]
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([sys.prefix, *parts])
    return env


class DomainLease:
    """An exclusive ROS_DOMAIN_ID on this machine, held until :meth:`release`.

    Scheme: the candidate sequence starts at ``lo + (pid * 7 + k) mod n`` where
    k counts leases taken by this process (so consecutive tests in one process
    use different domains and parallel processes start apart), then walks the
    range 1..101 (valid with the default port mapping on Linux). A candidate is
    taken only if its lock file ``<tmp>/dar_aifo_ros_domains/<id>.lock`` can be
    ``flock``-ed exclusively, so two runs (pytest-xdist workers, two users)
    never share a domain; the kernel drops the lock if the process dies.
    """

    _counter = itertools.count()

    def __init__(self, lo: int = 1, hi: int = 101, lock_dir: str | None = None):
        self._dir = lock_dir or os.path.join(tempfile.gettempdir(), "dar_aifo_ros_domains")
        os.makedirs(self._dir, exist_ok=True)
        n = hi - lo + 1
        start = (os.getpid() * 7 + next(self._counter)) % n
        self._fd: int | None = None
        for i in range(n):
            cand = lo + (start + i) % n
            fd = os.open(os.path.join(self._dir, f"{cand}.lock"), os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                continue
            self._fd, self.domain_id = fd, cand
            return
        raise RuntimeError(f"no free ROS_DOMAIN_ID in [{lo}, {hi}] (lock files in {self._dir})")

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock
            self._fd = None

    def __enter__(self) -> "DomainLease":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.release()


# ------------------------------------------------------------------ executors
_EVENTS_SLICE_S = 30.0  # finite: EventsExecutor 7.1.6 dispatches nothing with timeout None


_KINDS = {"events": "events", "event": "events", "single": "single", "singlethreaded": "single"}


def executor_kind(kind: str | None = None) -> str:
    """Normalise ``kind`` (default ``$DAR_ROS_EXECUTOR``, else ``'events'``)."""
    k = (kind or os.environ.get("DAR_ROS_EXECUTOR") or "events").lower()
    if k not in _KINDS:
        raise ConfigError(f"executor = {k!r} is not one of ['events', 'single'] "
                          "(MultiThreadedExecutor starves in rclpy 7.1.6, rclpy#1452)")
    return _KINDS[k]


def make_executor(kind: str | None = None, context: Any = None) -> Any:
    """An EventsExecutor (``'events'``, default) or a SingleThreadedExecutor (``'single'``)."""
    if executor_kind(kind) == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:  # older Jazzy rclpy without the experimental executor
            return SingleThreadedExecutor(context=context)
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def spin_until_done(executor: Any, future: Future) -> None:
    """Spin until ``future`` completes (finite slices for the EventsExecutor)."""
    slice_s = None if isinstance(executor, SingleThreadedExecutor) else _EVENTS_SLICE_S
    while not future.done():
        executor.spin_until_future_complete(future, timeout_sec=slice_s)


# ------------------------------------------------------------------- run_node
class _StopSignal:
    """SIGINT/SIGTERM/SIGHUP (and :func:`request_stop`) complete ``future``.

    rclpy's own handlers shut the context down, after which the on-exit
    safety message cannot be published ("publisher's context is invalid"), so
    rclpy.init gets SignalHandlerOptions.NO and we handle the signals. A Python
    handler alone would run only when the main thread leaves the executor's C
    wait, so the C-level wakeup fd wakes a watcher thread that completes the
    future, which wakes the executor at once.

    The handlers stay in place through the clean-up: a second (third...)
    signal, e.g. ``ros2 launch`` passing on the Ctrl-C the terminal already
    sent, is noted on stderr and ignored, so the safe stop, the last writes
    and the exit code are not cut short. SIGHUP, which the kernel
    sends when the parent dies (process.die_with_parent), or any stop signal
    once the parent is gone, also arms a deadline: the process ends
    :data:`ORPHAN_DEADLINE_S` after it, cleaned up or not.
    """

    def __init__(self, signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM, ORPHAN_SIGNAL),
                 parent: int | None = None):
        self.future = Future()
        self.exit_code = EXIT_OK
        self.signum: int | None = None
        self.orphaned = False
        self.parent = expected_parent() if parent is None else parent
        self._lock = threading.Lock()
        self._stopping = False
        self._noted: set[int] = set()
        self._signals = signals
        self._installed = threading.current_thread() is threading.main_thread()
        if not self._installed:
            return
        self._rsock, self._wsock = socket.socketpair()
        self._wsock.setblocking(False)
        self._old_fd = signal.set_wakeup_fd(self._wsock.fileno(), warn_on_full_buffer=False)
        self._old = {s: signal.signal(s, lambda signum, frame: None) for s in signals}
        self._thread = threading.Thread(target=self._watch, name="dar-signal-watch", daemon=True)
        self._thread.start()

    def _watch(self) -> None:
        while True:
            try:
                data = self._rsock.recv(16)
            except OSError:
                return
            if not data:
                return
            for b in data:
                if b in self._signals:
                    self._on_signal(b)

    def _on_signal(self, signum: int) -> None:
        if signum == ORPHAN_SIGNAL or os.getppid() != self.parent:
            self._orphan()
        if not self.stop(EXIT_OK, signum) and signum not in self._noted:
            self._noted.add(signum)
            _note(f"{signal.Signals(signum).name} during the clean-up: ignored, finishing it")

    def _orphan(self) -> None:
        if self.orphaned:
            return
        self.orphaned = True
        _note(f"the parent process is gone: stopping, at most {ORPHAN_DEADLINE_S:g} s")
        t = threading.Timer(ORPHAN_DEADLINE_S, os._exit, (EXIT_ERROR,))
        t.daemon = True
        t.start()

    def stop(self, exit_code: int = EXIT_OK, signum: int | None = None) -> bool:
        """Complete the future (True), or nothing if it already was (False)."""
        with self._lock:
            if self._stopping:
                return False
            self._stopping, self.exit_code, self.signum = True, exit_code, signum
        self.future.set_result(signum or 0)
        return True

    def restore(self) -> None:
        """After the clean-up: the previous handlers back, except that a default
        one (KeyboardInterrupt, termination) becomes SIG_IGN: run_node is the
        process's main, so a late signal must not put a traceback or a signal
        exit code over the clean exit while the interpreter ends."""
        if not self._installed:
            return
        self._installed = False
        signal.set_wakeup_fd(self._old_fd)
        for s, h in self._old.items():
            signal.signal(s, signal.SIG_IGN if h in (signal.default_int_handler, signal.SIG_DFL) else h)
        self._wsock.close()
        self._thread.join(1.0)
        self._rsock.close()


#: a node whose parent died ends this long after the signal at the latest [s]
ORPHAN_DEADLINE_S = 1.5


def _note(text: str) -> None:
    """One line on stderr from any thread (no logging machinery: it may be mid-teardown)."""
    prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "dar node"
    try:
        os.write(2, f"{prog}: {text}\n".encode())
    except OSError:
        pass


_ACTIVE_STOP: _StopSignal | None = None


def request_stop(exit_code: int = EXIT_OK) -> bool:
    """End the current :func:`run_node` spin cleanly (e.g. a planner whose trajectory
    is done); ``run_node`` then returns ``exit_code``. False if nothing is spinning.
    Do not call ``rclpy.shutdown()`` instead: on_exit would find the context gone."""
    stop = _ACTIVE_STOP
    if stop is None:
        return False
    stop.stop(exit_code)
    return True


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def _flush_publishers(node: Any, timeout_s: float) -> None:
    """Wait (bounded) until reliable publishers' last messages are acknowledged,
    so the on-exit message is not lost when the participant goes away."""
    deadline = time.monotonic() + timeout_s
    for pub in list(node.publishers):
        if pub.topic_name in ("/rosout", "/parameter_events"):
            continue
        left = deadline - time.monotonic()
        if left <= 0:
            return
        try:
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
        except Exception:
            pass


def _raise_priority(nodes: Sequence[Any]) -> None:
    """SCHED_FIFO for the whole process at the highest ``rt_priority`` its
    nodes ask for (an attribute, set by realtime loop nodes from their
    ``rt_priority`` parameter), once they and the executor exist: start-up
    (imports, kernel loading) stays at normal priority, the DDS and executor
    threads already started are raised, later ones inherit it."""
    priority = max((int(getattr(n, "rt_priority", 0)) for n in nodes), default=0)
    if priority <= 0:
        return
    logger = nodes[0].get_logger()
    why = set_realtime_priority(priority)
    if why is None:
        logger.info(f"rt_priority: SCHED_FIFO priority {priority} on every thread")
    else:
        logger.warning(f"rt_priority: {why}; running at normal priority")


def run_node(node_factory: Callable[[], Any], args: Sequence[str] | None = None,
             executor: str | None = None, *, flush_timeout_s: float = 1.0) -> int:
    """The Jazzy ``main()`` idiom with a safety hook; returns the process exit code.

    ``rclpy.init`` (without rclpy's signal handlers) → ``node_factory()`` (a
    node, or a list of nodes sharing one executor) → spin until SIGINT,
    SIGTERM, SIGHUP (the parent died: process.die_with_parent, with a
    deadline of :data:`ORPHAN_DEADLINE_S`) or :func:`request_stop` →
    ``node.on_exit()`` where defined (the
    zero-torque action; the context is still valid, so it may publish) and,
    for every node, a bounded wait for its reliable publishers' acks (the last
    state of a finished run reaches the recorder) → destroy nodes →
    ``rclpy.try_shutdown()``. Signals during that clean-up are ignored
    (:class:`_StopSignal`); stop signals held back by a dar-sim session
    during start-up (process.child_setup) are delivered once the handlers
    are in place.

    Exit codes: 0 after a signal or ``request_stop()``; 2 for a start-up error
    (bad ``args``/executor, or a DarError such as ConfigError or an rclpy
    parameter exception from the factory), printed to stderr as one line that
    names the parameter; 1 for an exception while spinning or in on_exit
    (traceback printed). Usage: ``def main(args=None): return run_node(ControllerNode, args)``.
    """
    global _ACTIVE_STOP
    prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "dar node"
    if not die_with_parent():            # SIGHUP when the parent dies; gone already: nothing to run for
        print(f"{prog}: the parent process is gone; not starting", file=sys.stderr, flush=True)
        return EXIT_OK
    try:
        kind = executor_kind(executor)
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as err:
        accept_stop_signals()
        print(f"{prog}: start-up error: {_one_line(err)}", file=sys.stderr, flush=True)
        return EXIT_CONFIG
    stop = _ACTIVE_STOP = _StopSignal()
    accept_stop_signals()                 # a Ctrl-C held back during start-up (dar-sim) arrives now
    nodes: list[Any] = []
    exe = None
    code = EXIT_OK
    try:
        try:
            limit_blas_threads(1)         # 4x4 matrices; spinning BLAS workers livelock SCHED_FIFO (realtime.py)
            made = node_factory()
            nodes = list(made) if isinstance(made, (list, tuple)) else [made]
        except (DarError, ParameterException) as err:
            print(f"{prog}: start-up error: {_one_line(err)}", file=sys.stderr, flush=True)
            code = EXIT_CONFIG
        else:
            exe = make_executor(kind)
            for node in nodes:
                exe.add_node(node)
            _raise_priority(nodes)
            spin_until_done(exe, stop.future)
            code = stop.exit_code
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        traceback.print_exc()
        code = EXIT_ERROR
    finally:
        # the signal handlers stay until the end: a second signal cannot cut this short
        stop.stop()                       # later signals are noted and ignored
        _ACTIVE_STOP = None
        flush_s = min(flush_timeout_s, 0.2) if stop.orphaned else flush_timeout_s
        for node in nodes:
            on_exit = getattr(node, "on_exit", None)
            try:
                if callable(on_exit):
                    on_exit()
                _flush_publishers(node, flush_s)
            except Exception:
                traceback.print_exc()
                code = code or EXIT_ERROR
        if exe is not None:
            exe.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()
    return code
