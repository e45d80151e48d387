"""The simulation session: every node as its own process over real DDS.

``run_session(options, mode, record_dir)`` starts the recorder, the fault
injector, the controller and the planner, waits until the recorder has
matched their topics, then starts the plant (or the myRIO bridge +
emulator), waits for the scenario to end (the plant stops itself), stops the
nodes (SIGINT, then SIGTERM, then SIGKILL, each with a timeout), finalises
the recording and computes the metrics from it (the same code and JSON as the
offline mode). Ctrl-C stops everything cleanly and keeps the recording, also
during start-up (the nodes hold SIGINT back until they can stop cleanly) and
when pressed again during the clean-up (ignored, with a note). Every process
of a session dies with it, whatever killed it: the kernel sends it SIGHUP
when the session's process goes (dar_control.nodes.process; a node then
stops within 1.5 s, zero torque and the bridge disabled first).

Environment: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a fresh
``ROS_DOMAIN_ID`` (an exclusive lease) unless the user set them;
``AMENT_PREFIX_PATH`` gains the venv (the PyPI ROS wheels do not set it).
"""
from __future__ import annotations

import functools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from dar_control.dds import apply_transport
from dar_control.errors import DarError
from dar_control.realtime import DEFAULT_PRIORITY, MAX_PRIORITY, check_priority, rt_throttling_warning

from .scenario import RunOptions, build_scenario

PLANTS = ("sim", "myrio-emulator")
#: the recorder's SCHED_FIFO priority this far below the loop's in a realtime session
RECORDER_PRIORITY_BELOW = 10
#: the simulated plant or the myRIO emulator this far above the loop: it stands
#: in for hardware, whose sampling clock does not wait for the controller's CPU
#: (1 kHz on-time gap to a bare loop, median of 6 pairs: 8.9 pp at the loop's
#: priority, -2.2 pp one above; docs/topics.md "Scheduling")
DEVICE_PRIORITY_ABOVE = 1


def device_priority(rt_priority: int) -> int:
    """The SCHED_FIFO priority of the plant or emulator beside a loop at
    ``rt_priority`` (0: the normal scheduler for all)."""
    return min(rt_priority + DEVICE_PRIORITY_ABOVE, MAX_PRIORITY) if rt_priority else 0


class SessionError(DarError, RuntimeError):
    """A node died or the scenario did not finish."""


@dataclass
class NodeProc:
    name: str
    argv: list[str]
    log: Path
    proc: subprocess.Popen | None = None
    code: int | None = None

    def start(self, env: dict) -> None:
        """Start the process (from the main thread: it dies with this one's,
        process.child_setup); a node running run_node gets SIGINT and SIGTERM
        held back until it handles them, the emulator does not."""
        from dar_control.nodes.process import PARENT_ENV, child_setup

        self._fh = open(self.log, "wb")
        me = os.getpid()
        self.proc = subprocess.Popen(self.argv, env={**env, PARENT_ENV: str(me)}, stdout=self._fh,
                                     stderr=subprocess.STDOUT, start_new_session=True,
                                     preexec_fn=functools.partial(child_setup, me, self.name not in _NOT_RUN_NODE))

    def poll(self) -> int | None:
        if self.proc is not None and self.code is None:
            self.code = self.proc.poll()
        return self.code

    def stop(self, timeout_s: float = 5.0, sigint_timeout_s: float = 15.0) -> int:
        """SIGINT (given ``sigint_timeout_s``), then SIGTERM, then SIGKILL (each
        ``timeout_s``). A clean exit (zero torque, up to 1 s of waiting for its
        acks, DDS teardown) takes ~0.5 s idle; under load in CI a controller
        took more than 5 s and the SIGTERM then counted as a failed node."""
        if self.proc is None:
            return 0
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(sigint_timeout_s if sig == signal.SIGINT else timeout_s)
            except subprocess.TimeoutExpired:
                continue
        self.code = self.proc.wait()
        self._fh.close()
        return self.code

    def tail(self, n: int = 15) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


def _exe(name: str) -> str:
    """A console script of this install (the venv's bin first, then PATH)."""
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else (shutil.which(name) or name)


def _ros_args(params: dict) -> list[str]:
    """``--ros-args -p name:=value ...`` (values quoted as YAML, recorder.ros_param)."""
    from dar_control.nodes.recorder import ros_param

    return ["--ros-args", *[a for k, val in params.items() for a in ("-p", ros_param(k, val))]]


def session_env(base: dict | None = None) -> tuple[dict, object | None]:
    """The environment of the node processes and the domain lease held for them."""
    from dar_control.nodes.runtime import DomainLease

    env = dict(os.environ if base is None else base)
    lease = None
    if "ROS_DOMAIN_ID" not in env:
        lease = DomainLease()
        env["ROS_DOMAIN_ID"] = str(lease.domain_id)
    elif env["ROS_DOMAIN_ID"].strip().isdigit():
        # the user's domain, held against this package's own leases (a test run
        # beside a session took the session's domain and read its joint states)
        domain = int(env["ROS_DOMAIN_ID"])
        lease = None if DomainLease.held_here(domain) else DomainLease.claim(domain)
        if lease is None and not DomainLease.held_here(domain):     # held by another process
            print(f"dar-sim: warning: ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']} is in use by another dar_aifo run on "
                  "this machine: their topics will mix (unset ROS_DOMAIN_ID to get a free one)", file=sys.stderr)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if "ROS_LOCALHOST_ONLY" in env and "ROS_AUTOMATIC_DISCOVERY_RANGE" in env:
        env.pop("ROS_LOCALHOST_ONLY")            # deprecated; it would override the range
    parts = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in parts:
        env["AMENT_PREFIX_PATH"] = os.pathsep.join([sys.prefix, *parts])
    env.setdefault("PYTHONUNBUFFERED", "1")
    # the loop's data over UDP loopback unless the user names a profile or
    # DAR_DDS_TRANSPORT=shm: an SHM reader that stalls stalls its writers (dar_control/dds.py)
    apply_transport(env)
    return env, lease


def node_commands(options: RunOptions, mode: str, record_dir: Path, config: dict, plant: str = "sim",
                  params_file: str | None = None, rt_priority: int = 0) -> list[tuple[str, list[str]]]:
    """(name, argv) of every node of a session, recorder first. ``rt_priority``
    (realtime only): the SCHED_FIFO priority of the loop's processes (bridge,
    fault injector, controller, planner); the plant or the emulator runs
    :data:`DEVICE_PRIORITY_ABOVE` above it, the recorder
    :data:`RECORDER_PRIORITY_BELOW` below it (dar_control/realtime.py)."""
    sim_time = mode == "lockstep"
    rt = rt_priority if mode == "realtime" else 0
    rt_param = {"rt_priority": rt} if rt else {}
    common = {"mode": mode, "params_file": params_file or ""} | rt_param
    st = {"use_sim_time": sim_time}
    # the controller, the fault injector and the planner read no node clock in
    # lockstep: they run on the stamps of the states they answer and of /clock
    # (sim time), and use_sim_time would only subscribe each to /clock once
    # more (docs/topics.md, "Time")
    ctrl = {**common, "controller": options.controller}
    if options.alpha is not None:
        ctrl["alpha"] = options.alpha
    if options.adaptation is not None:
        ctrl["adaptation"] = options.adaptation
    faults = {**common, "faults": options.faults}
    if options.kappa is not None:
        faults["kappa"] = options.kappa
    plan = dict(common)
    if options.arc_angle_deg is not None:
        plan["arc_angle_deg"] = options.arc_angle_deg
    from dar_control.recording import layout

    topics = list(layout.RUN_TOPICS) + ([layout.BRIDGE_STATUS] if plant == "myrio-emulator" else [])
    # below the loop, above everything else: at normal priority beside a SCHED_FIFO
    # loop it lost ~40 % of the commands (docs/hardware_bringup.md §4a)
    rec_rt = {"rt_priority": max(1, rt - RECORDER_PRIORITY_BELOW)} if rt else {}
    nodes = [("recorder", [_exe("recorder"), *_ros_args({**st, "output": str(record_dir), "topics": topics,
                                                          "config_json": json.dumps(config), **rec_rt})])]
    if plant == "sim":
        dev_rt = {"rt_priority": device_priority(rt)} if rt else {}
        nodes.append(("plant", [_exe("plant"), *_ros_args({**common, **dev_rt, "duration_s": options.duration or 0.0,
                                                             "min_subscribers": 3})]))
    elif plant == "myrio-emulator":
        # the emulated myRIO behind a real pty pair, and the bridge in front of it
        link = record_dir.parent / f".{record_dir.name}.myrio"
        emu = [_exe("dar-myrio-emulator"), "--pty", "--link", str(link), "--status-file", f"{link}.json",
               "--control", f"{link}.ctl"] + (["--params", params_file] if params_file else []) \
            + (["--rt-priority", str(device_priority(rt))] if rt else [])
        nodes.append(("myrio_emulator", emu))
        nodes.append(("myrio_bridge", [_exe("myrio_bridge"), *_ros_args(
            {"port": str(link), "enabled": True, "stale_ms": 50.0, "use_sim_time": False, "min_subscribers": 3,
             **rt_param})]))
    else:
        raise SessionError(f"--plant {plant!r} is unknown; allowed {list(PLANTS)}")
    nodes += [("fault_injector", [_exe("fault_injector"), *_ros_args(faults)]),
              ("controller", [_exe("controller"), *_ros_args(ctrl)]),
              ("trajectory_planner", [_exe("trajectory_planner"), *_ros_args(plan)])]
    return nodes


def run_session(options: RunOptions, mode: str = "lockstep", record_dir: str | Path | None = None, *,
                plant: str = "sim", progress: bool = True, timeout_s: float | None = None,
                rt_priority: int = DEFAULT_PRIORITY, on_poll=None) -> dict:
    """Run one session; returns {'bag': path, 'wall_time_s', 'codes': {node: exit code}}.

    ``on_poll(procs)``, if given, is called at every supervisor poll (0.2 s)
    once the plant side runs, with the NodeProcs (a soak's monitor: RSS, CPU).

    ``plant='myrio-emulator'`` replaces the plant node by the myRIO bridge and
    the emulator over a pty pair; that loop runs on wall-clock time, so the
    session runs in realtime mode. In realtime the loop's processes run
    SCHED_FIFO at ``rt_priority`` (0: the normal scheduler; a node that may
    not warns and runs normally).
    """
    if plant == "myrio-emulator":
        mode = "realtime"
    check_priority(rt_priority, "--rt-priority")
    scn = build_scenario(options)                  # validates the options before any process starts
    if mode == "realtime" and rt_priority and (note := rt_throttling_warning()):
        print(f"dar-sim: warning: {note}", file=sys.stderr)
    config = scn.describe() | {"mode": mode, "plant": plant}
    record_dir = Path(record_dir) if record_dir else Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    if record_dir.exists():
        raise SessionError(f"{record_dir} exists already, not overwriting")
    record_dir.parent.mkdir(parents=True, exist_ok=True)
    logs = record_dir.parent / f".{record_dir.name}.logs"
    logs.mkdir(parents=True, exist_ok=True)
    env, lease = session_env()
    procs = [NodeProc(n, argv, logs / f"{n}.log") for n, argv in
             node_commands(options, mode, record_dir, config, plant, options.params, rt_priority)]
    budget = timeout_s if timeout_s is not None else 60.0 + scn.duration * (3.0 if mode == "lockstep" else 1.5)
    t0 = time.monotonic()
    interrupted = False
    bar = _bar(progress, scn.duration)
    plant_proc = procs[1]
    status = Path(str(plant_proc.argv[plant_proc.argv.index("--status-file") + 1])) \
        if plant == "myrio-emulator" else None
    if status is not None:
        status.unlink(missing_ok=True)   # a previous run's "done" would end this one at once
    cpu0 = None
    intr = _Interrupts()
    try:
        _start_recorded_first(procs, env, lockstep=mode == "lockstep", check=intr.check)
        t_plant = time.monotonic()                   # the budget is the plant side's: start-up and run
        cpu0 = cpu_times()
        while plant_proc.poll() is None and not _emulated_done(status, scn.duration):
            _raise_if_dead(procs, but=plant_proc)
            if time.monotonic() - t_plant > budget:
                raise SessionError(f"the scenario did not finish within {budget:.0f} s:\n{plant_proc.tail()}")
            if bar is not None:
                bar.update(_sim_time(plant_proc.log) - bar.n)
            if on_poll is not None:
                on_poll(procs)
            time.sleep(0.2)                          # a supervisor poll, not a test wait
            intr.check()
        if status is None and plant_proc.code != 0:
            raise SessionError(f"node plant exited with code {plant_proc.code}:\n{plant_proc.tail()}")
    except KeyboardInterrupt:
        interrupted = True
    finally:
        intr.cleaning = True                    # a second Ctrl-C must not leave nodes running
        try:
            steal = steal_fraction(cpu0, cpu_times())
            if bar is not None:
                bar.close()
            codes = {}
            for p in reversed(procs):              # recorder last: it sees the final messages
                codes[p.name] = p.stop()
            if lease is not None:
                lease.release()
        finally:
            intr.restore()
    if interrupted or intr.hit is not None:        # a Ctrl-C is never lost, even one at the very end
        raise KeyboardInterrupt
    bad = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT)}
    if bad:
        raise SessionError(f"node(s) exited with errors: {bad} (logs in {logs})")
    return {"bag": record_dir, "wall_time_s": time.monotonic() - t0, "codes": codes, "config": config, "mode": mode,
            "logs": logs, "steps": scn.steps, "sim_time_s": scn.duration, "steal": steal, "plant": plant}


class _Interrupts:
    """SIGINT, SIGTERM and SIGHUP during a session (main thread only) set a flag
    that :meth:`check`, called at the session's polls, turns into
    KeyboardInterrupt: raised anywhere, it can be swallowed (seen: a Ctrl-C
    during a node's start landed in logging's fork handler, "Exception
    ignored in _releaseLock", and the session ran on). Once ``cleaning``, they
    are noted and ignored: the clean-up stops every node whatever is pressed."""

    def __init__(self) -> None:
        import threading

        self.hit: int | None = None
        self.cleaning = False
        self._old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                self._old[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        if self.cleaning:
            print(f"dar-sim: {signal.Signals(signum).name} ignored: stopping the nodes", file=sys.stderr, flush=True)
        elif self.hit is None:
            self.hit = signum

    def check(self) -> None:
        if self.hit is not None and not self.cleaning:
            raise KeyboardInterrupt

    def restore(self) -> None:
        for sig, h in self._old.items():
            signal.signal(sig, h)
        self._old = {}


def cpu_times() -> list[int] | None:
    """The aggregate ``cpu`` line of /proc/stat (user nice system idle iowait
    irq softirq steal ...), None where there is none (not Linux)."""
    try:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None


def steal_fraction(before: Sequence[int] | None, after: Sequence[int] | None) -> float | None:
    """Share of CPU time the hypervisor took between two :func:`cpu_times`.
    A realtime run is judged only when this is small: at 24-33 % steal
    (measured here while the host was busy) the 1 kHz graph of 6-7 processes
    on 2 cores fell behind by 8-600 ms, code unchanged."""
    if before is None or after is None:
        return None
    d = [b - a for a, b in zip(before, after)]
    total = sum(d[:8])
    return d[7] / total if total > 0 and len(d) > 7 else 0.0


#: the processes behind /dar/effort_applied, started last
_PLANT_SIDE = ("plant", "myrio_emulator", "myrio_bridge")
#: session processes that are not run_node nodes (their stop signals are not held back at start-up)
_NOT_RUN_NODE = ("myrio_emulator",)


def _raise_if_dead(procs: Sequence[NodeProc], but: NodeProc | None = None) -> None:
    dead = [p for p in procs if p is not but and p.poll() is not None]
    if dead:
        raise SessionError(f"node {dead[0].name} exited with code {dead[0].code}:\n{dead[0].tail()}")


def _start_recorded_first(procs: Sequence[NodeProc], env: dict, timeout_s: float = 180.0, *,
                          lockstep: bool = False, check=lambda: None) -> None:
    """Start the recorder and the graph, wait until the recorder has matched
    the graph's topics and their writers have matched their readers (the two
    sides of a match are seen apart, the writer's a few ms later at times:
    samples sent before it are lost to the recorder), then start the plant
    side. A reader matches each
    writer on its own schedule, at times seconds after the others (the
    recorder's effort_command 1.3 s late, seen here): a short realtime run
    started at once could end before its commands were recorded, and a
    lockstep run lose its first commands (the plant's start gate counts its
    own readers only; the recorder's readers are volatile). ``check`` raises
    KeyboardInterrupt after a Ctrl-C (:class:`_Interrupts`)."""
    from dar_control.nodes.runtime import publisher_matches
    from dar_control.nodes.recorder import matched_topics
    from dar_control.recording import layout as L

    # what the nodes started first publish, and how many readers each has among them (the recorder's included)
    # (realtime: the planner starts the path on the first applied torque)
    readers = {L.REFERENCE: 2, L.EFFORT_COMMAND: 2, L.CONTROLLER_STATE: 1, L.EFFORT_APPLIED: 1 if lockstep else 2,
               L.FAULT: 1}
    recorder = procs[0]
    first = [p for p in procs if p.name not in _PLANT_SIDE]
    for p in first:
        check()
        p.start(env)
    deadline = time.monotonic() + timeout_s

    def unmatched() -> list[str]:
        """Links whose reader (the recorder's) or writer has not reported the match yet."""
        late = [f"recorder's {t}" for t in sorted(set(readers) - matched_topics(recorder.log.read_text(errors="replace")))]
        writers: dict[str, int] = {}
        for p in first[1:]:
            writers.update(publisher_matches(p.log.read_text(errors="replace")))
        return late + [f"publisher {t}" for t, n in sorted(readers.items()) if writers.get(t, 0) < n]

    while late := unmatched():
        _raise_if_dead(first)
        if time.monotonic() > deadline:
            print(f"dar-sim: warning: not matched after {timeout_s:.0f} s: {', '.join(late)}; "
                  "starting anyway", file=sys.stderr)
            break
        time.sleep(0.1)                              # a supervisor poll, not a test wait
        check()
    for p in procs:
        if p.name in _PLANT_SIDE:
            check()
            p.start(env)


def _emulated_done(status: Path | None, duration: float) -> bool:
    """The emulated plant has been driven for ``duration`` (its status file)."""
    if status is None:
        return False
    try:
        return json.loads(status.read_text()).get("plant_t", 0.0) >= duration
    except (OSError, ValueError):
        return False


_PROGRESS = re.compile(rb"progress t = ([0-9.]+) s")


def _sim_time(log: Path) -> float:
    """The plant's last ``progress t = ... s`` log line (simulated seconds)."""
    try:
        with open(log, "rb") as fh:
            fh.seek(max(0, log.stat().st_size - 4096))
            hits = _PROGRESS.findall(fh.read())
    except OSError:
        return 0.0
    return float(hits[-1]) if hits else 0.0


def _bar(enabled: bool, total: float):
    if not enabled or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=round(total, 3), unit="s", desc="session", leave=False)
