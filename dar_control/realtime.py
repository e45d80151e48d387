"""Scheduling of a control-loop process (Linux): real-time priority,
single-threaded BLAS, and CPUs kept from halting while a timing is measured
(:class:`CpusAwake`, used by ``dar-bench``). No ROS imports; the nodes call
these through :func:`dar_control.nodes.runtime.run_node`, the myRIO emulator
directly.

Why real-time priority. A 1 kHz loop spread over processes (device, bridge,
controller, fault injector) waits on the run queue at every hop when the
machine is busy: measured here (2 vCPUs, docs/hardware_bringup.md §4a), the
processes of an emulated-rig session waited 12-42 % of their time, the
state -> torque round trip reached ~10 ms, and the loop (stable up to ~8 ms
of delay) diverged in most runs. With SCHED_FIFO on the loop's processes the
kernel runs them as soon as their input arrives. This is what
ros2_control's controller_manager does for its control thread (SCHED_FIFO
priority 50 by default, a warning where it is not permitted). The recorder
must be real-time too, below the loop: at normal priority beside it, it was
starved and lost up to 40 % of the commands (a session runs it 10 below).

Why single-threaded BLAS. numpy's OpenBLAS starts one worker thread per CPU
and its callers spin (``exec_blas``) until the workers are done. Under
SCHED_FIFO a spinning caller keeps the CPU its own worker needs, and
processes of the same priority never get it back: seen here as a plant and
a controller at 100 % CPU each, the fault injector and the planner at 0 %
for as long as the run lasted (perf: 99.9 % of the plant's samples in
``exec_blas``). The loop's matrices are 4x4; BLAS threads cannot pay off.
"""
from __future__ import annotations

import os

from dar_control.errors import ConfigError

#: highest priority accepted (Linux SCHED_FIFO: 1-99; 99 is the kernel's own watchdogs')
MAX_PRIORITY = 98
PRIORITY_RANGE = (0, MAX_PRIORITY)
#: what a realtime ``dar-sim`` session gives its loop's processes (the
#: controller_manager's default; measured: docs/hardware_bringup.md §4a)
DEFAULT_PRIORITY = 50
PRIORITY_HELP = ("SCHED_FIFO priority of every thread of this process (0: the normal "
                 f"scheduler; 1-{MAX_PRIORITY}); needs CAP_SYS_NICE or an rtprio limit, else a warning and "
                 "the normal scheduler")


def check_priority(priority: int, what: str = "real-time priority") -> int:
    """``priority`` if it is in :data:`PRIORITY_RANGE`, else a ConfigError naming ``what``."""
    if not PRIORITY_RANGE[0] <= priority <= PRIORITY_RANGE[1]:
        raise ConfigError(f"{what} {priority} is outside {list(PRIORITY_RANGE)}")
    return priority


#: SCHED_FIFO CPU a realtime session's loop uses (plant/bridge, controller,
#: fault injector, recorder), in CPUs (docs/performance.md, "Realtime sessions")
LOOP_RT_CPUS = 1.6


def rt_throttling_warning(cpus: int | None = None, root: str = "/proc/sys/kernel") -> str | None:
    """A warning when the kernel's real-time throttling can stall the loop: RT
    tasks may use ``sched_rt_runtime_us`` of every ``sched_rt_period_us`` on a
    CPU, and a loop whose SCHED_FIFO share per CPU comes near that is stopped
    for the rest of the period (gaps of ~25 ms, exactly 1 s apart, measured
    on 2 CPUs). None where throttling is off (-1, or a runtime of the whole
    period: the kernel then never throttles) or the CPUs are ample."""
    try:
        with open(os.path.join(root, "sched_rt_runtime_us")) as fh:
            runtime = int(fh.read())
        with open(os.path.join(root, "sched_rt_period_us")) as fh:
            period = int(fh.read())
    except (OSError, ValueError):
        return None
    cpus = (os.cpu_count() or 1) if cpus is None else cpus
    if runtime < 0 or period <= 0 or runtime >= period or LOOP_RT_CPUS / cpus < 0.5 * runtime / period:
        return None
    return (f"real-time throttling is on (kernel.sched_rt_runtime_us = {runtime} of {period}) and the loop's "
            f"SCHED_FIFO processes use ~{LOOP_RT_CPUS} of {cpus} CPUs: the kernel may stop them for the rest of "
            f"a {period / 1e6:g} s period (gaps of ~25 ms, 1 s apart). A rig host wants more CPUs, or "
            "'sysctl kernel.sched_rt_runtime_us=-1' (docs/hardware_bringup.md)")


def limit_blas_threads(n: int = 1) -> None:
    """At most ``n`` BLAS/OpenMP threads in the libraries loaded so far (numpy's OpenBLAS: import
    numpy first), from now on (threadpoolctl)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=n)


def set_realtime_priority(priority: int) -> str | None:
    """SCHED_FIFO at ``priority`` for every thread of this process.

    Threads started afterwards inherit it from the thread that starts them.
    ``priority`` 0 leaves the scheduler alone. Returns None on success, else
    why it could not (the caller warns; the process keeps its normal
    scheduling, nothing half-applied is left when the first thread is refused).
    """
    if check_priority(priority) == 0:
        return None
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_FIFO is not available on this platform"
    param = os.sched_param(priority)
    try:
        tids = sorted(int(t) for t in os.listdir("/proc/self/task"))
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except ProcessLookupError:       # the thread ended meanwhile
            continue
        except PermissionError:
            return (f"SCHED_FIFO priority {priority} not permitted: run with CAP_SYS_NICE or allow it in "
                    f"/etc/security/limits.conf (e.g. '@realtime - rtprio {MAX_PRIORITY}', and the user in "
                    "group realtime)")
        except OSError as err:
            return f"SCHED_FIFO priority {priority}: {err}"
    return None


def thread_policies(pid: int | str = "self") -> dict[int, tuple[int, int]]:
    """(policy, priority) of every thread of process ``pid`` (default this one), by thread id."""
    out = {}
    for t in os.listdir(f"/proc/{pid}/task"):
        try:
            out[int(t)] = (os.sched_getscheduler(int(t)), os.sched_getparam(int(t)).sched_priority)
        except OSError:                  # the thread ended meanwhile
            continue
    return out


# One SCHED_IDLE spinner per CPU: the user-space stand-in for the kernel's
# ``idle=poll``. It runs only when nothing else wants the CPU (SCHED_IDLE
# yields to every normal and real-time task), so the CPU never halts and a
# task that wakes up finds it running. A halted vCPU of this VM takes
# hundreds of us to wake: a bare 1 kHz timer loop on the idle machine kept
# 0.55-0.63 of its periods within ±20 %, 0.992-0.998 with the spinners
# (3 interleaved pairs each, docs/topics.md "Scheduling"). The spinner
# stops when its parent goes (it checks on every turn).
_SPIN = ("import os, sys; os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0)); p = int(sys.argv[1])\n"
         "print('spinning', flush=True); sys.stdout.close()\n"
         "while os.getppid() == p: pass")


class CpusAwake:
    """``with CpusAwake():`` one SCHED_IDLE busy loop per CPU (``n``: that many) for the block (see above)."""

    def __init__(self, n: int | None = None):
        self.n = n or len(os.sched_getaffinity(0))
        self.procs: list = []

    def __enter__(self) -> "CpusAwake":
        import subprocess
        import sys

        self.procs = [subprocess.Popen([sys.executable, "-c", _SPIN, str(os.getpid())], stdout=subprocess.PIPE,
                                       text=True) for _ in range(self.n)]
        for p in self.procs:                 # each one idle-class and spinning before the block runs
            if p.stdout.readline().strip() != "spinning":
                self.__exit__()
                raise OSError("a CPU spinner did not start (SCHED_IDLE refused?)")
            p.stdout.close()
        return self

    def __exit__(self, *exc) -> None:
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait()
        self.procs = []
