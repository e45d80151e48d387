"""dar_control.realtime: SCHED_FIFO for every thread of a process (started
ones and later ones), a clear refusal where it is not permitted, and BLAS
limited to one thread. Each case runs in a child process: the test process
itself must never become real-time."""
import json
import os
import subprocess
import sys

import pytest

from dar_control.realtime import MAX_PRIORITY, set_realtime_priority

CHILD = r"""
import json, os, sys, threading
import numpy  # loaded before the limit, as in every node (threadpoolctl acts on loaded libraries)
from dar_control.realtime import limit_blas_threads, set_realtime_priority, thread_policies
stop = threading.Event()
before = threading.Thread(target=stop.wait); before.start()          # a thread that exists already
why = set_realtime_priority(int(sys.argv[1]))
after = threading.Thread(target=stop.wait); after.start()            # one started afterwards
pol = {tid: [p, prio] for tid, (p, prio) in thread_policies().items()}
limit_blas_threads(1)
from threadpoolctl import threadpool_info
blas = [i["num_threads"] for i in threadpool_info() if i.get("user_api") == "blas"]
stop.set(); before.join(); after.join()
print(json.dumps({"why": why, "policies": pol, "fifo": os.SCHED_FIFO, "blas": blas}))
"""


def _child(priority):
    out = subprocess.run([sys.executable, "-c", CHILD, str(priority)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def _may_raise_priority():
    try:
        return os.sched_get_priority_max(os.SCHED_FIFO) > 0 and (
            os.geteuid() == 0 or __import__("resource").getrlimit(__import__("resource").RLIMIT_RTPRIO)[0] > 0)
    except (AttributeError, OSError):
        return False


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling API")
def test_every_thread_runs_fifo_or_the_refusal_says_how_to_allow_it():
    res = _child(20)
    policies = res["policies"].values()
    assert len(res["policies"]) >= 3                    # main, the thread before, the thread after
    if _may_raise_priority():
        assert res["why"] is None
        assert all(p == [res["fifo"], 20] for p in policies), res["policies"]
    else:
        assert "CAP_SYS_NICE" in res["why"] and "rtprio" in res["why"]
        assert all(p[0] != res["fifo"] for p in policies)
    assert res["blas"] and all(n == 1 for n in res["blas"])


def test_priority_zero_changes_nothing_and_out_of_range_is_refused():
    res = _child(0)
    assert res["why"] is None and all(p[0] != res["fifo"] for p in res["policies"].values())
    for bad in (-1, MAX_PRIORITY + 1):
        with pytest.raises(ValueError, match=f"priority {bad} is outside"):
            set_realtime_priority(bad)


ORPHAN = r"""
import sys, time
from dar_control.realtime import CpusAwake
c = CpusAwake(1).__enter__()         # never left: this process exits with its spinner running
print(c.procs[0].pid, flush=True)
"""


def _gone(pid, timeout=10.0):
    import time
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":   # exited, not yet reaped
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.05)
    return False


def test_cpus_awake_spins_one_idle_class_process_per_cpu_and_never_outlives_its_parent():
    from dar_control.realtime import CpusAwake

    with CpusAwake() as awake:
        pids = [p.pid for p in awake.procs]
        assert len(pids) == len(os.sched_getaffinity(0))
        assert all(os.sched_getscheduler(pid) == os.SCHED_IDLE for pid in pids)
    assert all(_gone(pid) for pid in pids)
    out = subprocess.run([sys.executable, "-c", ORPHAN], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert _gone(int(out.stdout.split()[0])), "the spinner outlived its parent"


# ------------------------------------------- the loop's DDS transport (issue 13)
def _dds_threads(pid):
    """Fast DDS receive threads of a process: {'shm': [ports], 'udp': [ports]} (thread names dds.shm.N / dds.udp.N)."""
    import re

    out = {"shm": [], "udp": []}
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{task}/comm") as f:
                m = re.fullmatch(r"dds\.(shm|udp)\.(\d+)", f.read().strip())
        except OSError:
            continue
        if m:
            out[m.group(1)].append(int(m.group(2)))
    return out


def _udp_ports():
    """Local ports of the IPv4 UDP sockets (/proc/net/udp)."""
    with open("/proc/net/udp") as f:
        return {int(line.split()[1].split(":")[1], 16) for line in f.readlines()[1:]}


@pytest.mark.ros
@pytest.mark.parametrize("transport", ["udp", "shm"])
def test_session_nodes_carry_the_loop_over_udp_loopback_not_shared_memory(ros_env, transport):
    """A node started with a session's environment receives its data over UDP
    (sockets open on its receive threads' ports), with no shared-memory port (whose health check stalls its
    writers, dar_control/dds.py); DAR_DDS_TRANSPORT=shm, the control case,
    gives the SHM port back. Discovery is unchanged (LOCALHOST)."""
    import time

    from dar_sim.bench.graph import MEMBER
    from dar_sim.session import session_env

    env, _ = session_env({**ros_env.env, "DAR_DDS_TRANSPORT": transport})
    p = ros_env.start([*MEMBER, "_loop_pub", "--rate", "100", "--executor", "events"],
                      name=f"pub_{transport}", extra_env={k: v for k, v in env.items() if k not in ros_env.env})
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and len(_dds_threads(p.pid)["udp"]) < 2:   # metatraffic + data
        assert p.alive(), p.output()
        time.sleep(0.05)
    got = _dds_threads(p.pid)
    with open(f"/proc/{p.pid}/maps") as f:
        ports_mapped = "fastrtps_port" in f.read()
    if transport == "udp":
        assert got["shm"] == [] and not ports_mapped, got
        assert set(got["udp"]) <= _udp_ports(), got
    else:
        assert got["shm"] and ports_mapped, got


def _kernel(tmp_path, runtime, period=1_000_000):
    (tmp_path / "sched_rt_runtime_us").write_text(f"{runtime}\n")
    (tmp_path / "sched_rt_period_us").write_text(f"{period}\n")
    return str(tmp_path)


def test_rt_throttling_warning_where_the_loop_can_reach_the_budget(tmp_path):
    from dar_control.realtime import rt_throttling_warning

    root = _kernel(tmp_path, 950_000)
    note = rt_throttling_warning(cpus=2, root=root)
    assert note and "sched_rt_runtime_us = 950000 of 1000000" in note and "of 2 CPUs" in note
    assert rt_throttling_warning(cpus=8, root=root) is None              # ample CPUs
    assert rt_throttling_warning(cpus=2, root=_kernel(tmp_path, -1)) is None   # throttling off
    assert rt_throttling_warning(cpus=2, root=_kernel(tmp_path, 1_000_000)) is None   # the whole period: never throttled
    assert rt_throttling_warning(cpus=2, root=str(tmp_path / "missing")) is None
