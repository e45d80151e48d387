"""A node process's ties to whoever started it (issue 13); no rclpy here.

- :func:`die_with_parent`: the kernel sends the process :data:`ORPHAN_SIGNAL`
  (SIGHUP, "the session is gone") when its parent dies
  (``prctl(PR_SET_PDEATHSIG)``, Linux). Until run_node handles it, its
  default action ends the process at once (nothing to drive safe yet);
  run_node then stops the node cleanly within a deadline. The setting would come
  too late for a parent that died first, so it is checked afterwards, race
  free, against the pid the parent wrote into :data:`PARENT_ENV` (a
  ``dar-sim`` session) or the parent seen at start. PDEATHSIG fires when the
  parent *thread* that forked the child ends, so a session starts its nodes
  from its main thread.
- :func:`deferred_stop_signals` / :func:`accept_stop_signals`: a session
  starts its nodes with SIGINT and SIGTERM blocked (the mask survives exec),
  and :func:`~dar_control.nodes.runtime.run_node` unblocks them once its
  handlers are in place: a Ctrl-C during a node's imports is delivered then
  and stops it cleanly instead of raising KeyboardInterrupt in an import.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal

#: the pid of the process that started this one (set by dar-sim sessions)
PARENT_ENV = "DAR_PARENT_PID"
#: what the session blocks in its nodes until they handle them
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: what the kernel sends a node whose parent died
ORPHAN_SIGNAL = signal.SIGHUP
_PR_SET_PDEATHSIG = 1


def expected_parent() -> int:
    """The parent this process should have: :data:`PARENT_ENV`, else the current one."""
    try:
        return int(os.environ[PARENT_ENV])
    except (KeyError, ValueError):
        return os.getppid()


def die_with_parent(sig: int = ORPHAN_SIGNAL, parent: int | None = None) -> bool:
    """Ask for ``sig`` when the parent dies; False if it is already gone (the
    caller should then stop), True otherwise, also where prctl is missing
    (not Linux: nothing is promised there)."""
    parent = expected_parent() if parent is None else parent
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
            return True
    except (OSError, AttributeError):
        return True
    return os.getppid() == parent         # checked after the setting: no window for a missed death


def child_setup(parent: int, defer_signals: bool) -> None:
    """A session's ``preexec_fn`` (in the child, before exec): die with ``parent``
    (the session's pid; exit at once if it is gone already) and, for nodes
    that run :func:`~dar_control.nodes.runtime.run_node`, SIGINT and SIGTERM
    blocked until it handles them."""
    if not die_with_parent(ORPHAN_SIGNAL, parent):
        os._exit(0)
    if defer_signals:
        signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)


def accept_stop_signals() -> None:
    """Deliver the stop signals (a pending one now, to the handlers just installed)."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
