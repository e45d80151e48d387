"""How a dar_aifo node runs: ``main()`` (:func:`run_node`), its executor,
stop signals and exit codes, publishers that announce their matches, and
the environment and ROS domain of a session.

Executors: :func:`run_node` spins ``rclpy.experimental.EventsExecutor`` by
default (``executor='single'`` or ``DAR_ROS_EXECUTOR=single``: the
SingleThreadedExecutor); the MultiThreadedExecutor is refused. The
EventsExecutor of rclpy 7.1.6 dispatches nothing when spun without a timeout,
so every spin here passes a finite one (docs/topics.md "Executors"). On exit
every node waits (bounded) for its reliable writers' acknowledgements, so
what it sends last arrives.
"""
from __future__ import annotations

import fcntl
import itertools
import os
import re
import signal
import socket
import sys
import tempfile
import threading
import time
import traceback
from typing import Any, Callable, Mapping, Sequence

import rclpy
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from dar_control.errors import ConfigError, DarError
from dar_control.realtime import limit_blas_threads, set_realtime_priority

from .process import ORPHAN_SIGNAL, accept_stop_signals, die_with_parent, expected_parent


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
    _held: set[int] = set()                  # the domains this process holds

    def __init__(self, lo: int = 1, hi: int = 101, lock_dir: str | None = None):
        self._dir = lock_dir or os.path.join(tempfile.gettempdir(), "dar_aifo_ros_domains")
        os.makedirs(self._dir, exist_ok=True)
        n = hi - lo + 1
        start = (os.getpid() * 7 + next(self._counter)) % n
        self._fd: int | None = None
        for i in range(n):
            if self._take(lo + (start + i) % n):
                return
        raise RuntimeError(f"no free ROS_DOMAIN_ID in [{lo}, {hi}] (lock files in {self._dir})")

    def _take(self, domain_id: int) -> bool:
        fd = os.open(os.path.join(self._dir, f"{domain_id}.lock"), os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            return False
        self._fd, self.domain_id = fd, domain_id
        DomainLease._held.add(domain_id)
        return True

    @classmethod
    def held_here(cls, domain_id: int) -> bool:
        """This process holds ``domain_id`` (a test harness that passes it on to a session)."""
        return int(domain_id) in cls._held

    @classmethod
    def claim(cls, domain_id: int, lock_dir: str | None = None) -> "DomainLease | None":
        """The lease of the one domain a user chose (ROS_DOMAIN_ID), so that no
        lease of this package hands it to another run meanwhile; None if a run
        of this package holds it already."""
        try:
            return cls(lo=int(domain_id), hi=int(domain_id), lock_dir=lock_dir)
        except RuntimeError:
            return None

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock
            self._fd = None
            DomainLease._held.discard(self.domain_id)

    def __del__(self) -> None:
        if getattr(self, "_fd", None) is not None:
            self.release()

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
