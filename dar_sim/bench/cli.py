"""``dar-bench``: speed and memory figures (printed as a table, ``--json`` to a file).

Figures (all measured in the same run, on this machine):

controller_step_us_p50 / _p99
    one AifoFtsmc.step (scheme 2 adaptive, alpha 0.95) on a moving
    reference, wall time per call [us].
controller_step_growth_ratio
    median tick time of the last 10k-tick block over the first, across
    ``--ticks`` ticks (default 1e6): 1.0 means flat cost (bounded memory).
full_memory_gl_step_us_at_1e5
    a plain full-memory Grünwald–Letnikov derivative (4 channels) per tick
    once it holds 1e5 samples: what a naive controller would cost after
    100 s at 1 kHz.
offline_real_time_factor
    simulated time / wall time of the default offline scenario.
offline_loop_overhead_ratio, fast_run_wall_s, kernel_*_s
    the compiled offline loop (dar_sim.fastloop, what dar-tune and
    dar-compare run) on the default 10 s scenario against the sum of its
    kernels' own times, each kernel replaying the run's recorded inputs in a
    bare compiled loop in the same call (fastloop.loop_overhead; best of
    ``--loop-repeats`` for every figure). Issue 14 asks <= 1.3.
tune_evaluations_per_s, tune_trials_per_s, tune_sim_real_time_factor
    a real dar-tune study (scheme2-adaptive, TPE, the paper's faults + 7
    random scenarios of 10 s, journal storage in a temporary folder) of
    ``--tune-trials`` trials on ``--tune-jobs`` worker processes (default 2:
    this machine's cores), from the workers' start (fork, numba cache load)
    to the last trial: evaluations (scenario runs; a run stopped at the error
    limit counts as one) per second of wall time, trials per second and
    simulated seconds per wall second. A 300-trial tune is up to 2,400 runs.
lockstep_steps_per_s, bare_ring_steps_per_s, lockstep_cpu_us_per_step
    steps per second of the full node graph in lockstep (4 processes:
    plant, fault injector, controller, planner; from the plant's progress
    log) and laps per second of a bare 4-process rclpy ring with no work,
    measured in the same run (dar_sim.bench.graph); the graph's CPU per step
    (the four processes, /proc): this VM's speed drifts by up to 2x within
    an hour with no steal shown, and CPU per step drifts less.
lockstep_to_ring_ratio
    lockstep_steps_per_s / bare_ring_steps_per_s per interleaved pair,
    median over ``--pairs`` pairs (issue 3 asks >= 0.8).
realtime_on_time_fraction_500hz / _1khz, bare_loop_on_time_fraction_500hz / _1khz
    fraction of /dar/joint_states intervals within ±20 % of the period with
    the graph in realtime mode, beside a bare two-process timer loop, both
    timed by the same subscriber process (bench.graph, after 50 start-up
    messages; the graph was timed by an in-process Python-executor probe
    before, whose own jitter halved its figure: 0.30-0.34 against 0.64-0.74
    at 1 kHz, same hour): this VM stalls 100-300 ms a few times a minute, so
    only the comparison means something. The graph runs SCHED_FIFO as a
    realtime session's: the loop at ``--rt-priority`` (default 50; 0: the
    normal scheduler for all), the plant one above; the bare loop and the
    timing subscriber at the plant's priority. Both run with the CPUs kept
    awake (``--no-idle-poll``: free to halt; see bench_ros).
realtime_on_time_gap_pp_500hz / _1khz
    bare loop minus graph on-time fraction per interleaved pair [percentage
    points], median over the pairs (issue 3 asks <= 1).
    Every ROS figure is a median over ``--pairs`` interleaved (baseline,
    graph) pairs: the VM's speed drifts within minutes.
lockstep_hypervisor_steal, realtime_hypervisor_steal
    share of the CPU time the hypervisor took during the lockstep and the
    realtime pairs (/proc/stat): high values void the figures; low ones do not
    prove a quiet host (slow phases here showed none).
recorder_msgs_per_s, bridge_frames_per_s, bridge_round_trip_us_p99
    the recorder node and the myRIO bridge (dar_sim.bench.recorder, .bridge).
bag_writer_msgs_per_s, bag_writer_rss_bytes_per_msg
    BagWriter alone (dar_sim.bench.writer): write rate, and the memory an
    open bag keeps per message (a long recording's RSS growth).
mcap_writer_msgs_per_s, mcap_writer_rss_bytes_per_msg
    the same two for the mcap library's Writer on the same load (the peer
    BagWriter is kept against: docs/topics.md "Bags").
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from dar_control.realtime import DEFAULT_PRIORITY

from .proc import cpu_seconds


def _controller():
    from ..scenario import RunOptions, build_scenario

    scn = build_scenario(RunOptions())
    return scn, scn.make_controller()


def bench_controller(ticks: int = 1_000_000, block: int = 10_000, progress: bool = True) -> dict:
    """Per-tick cost of the default controller over ``ticks`` ticks."""
    scn, ctrl = _controller()
    dt = scn.dt
    period = scn.trajectory.duration
    # a reference that keeps moving for the whole benchmark: the paper's path
    # replayed periodically, tracked by a plant-free "measured" state with a
    # small error so every term of the law is exercised.
    grid = np.arange(int(round(period / dt))) * dt
    qd, qdd, qddd = scn.trajectory.sample_many(grid)
    n_ref = len(grid)
    times = np.empty(ticks)
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 1e-4, (n_ref, 4))
    perf = time.perf_counter
    step = ctrl.step
    report = max(ticks // 20, 1)
    for k in range(ticks):
        i = k % n_ref
        t0 = perf()
        step(qd[i] + noise[i], qdd[i], qd[i], qdd[i], qddd[i], dt)
        times[k] = perf() - t0
        if progress and k % report == 0 and k:
            print(f"  controller: {k}/{ticks} ticks", file=sys.stderr)
    us = times * 1e6
    first = np.median(us[:block])
    last = np.median(us[-block:])
    return {
        "controller_step_us_p50": float(np.percentile(us, 50)),
        "controller_step_us_p99": float(np.percentile(us, 99)),
        "controller_step_growth_ratio": float(last / first),
        "controller_ticks": ticks,
    }


def bench_full_memory_gl(n: int = 100_000, probe: int = 200) -> dict:
    """Tick cost of the full-memory GL reference once it holds ``n`` samples."""
    from dar_control.fractional import FullMemoryGL

    gl = FullMemoryGL(np.full(4, 0.95), 1e-3, capacity=n + probe)
    x = np.zeros(4)
    for k in range(n):
        x[:] = math.sin(k * 1e-3)
        gl.step(x)
    t0 = time.perf_counter()
    for k in range(probe):
        x[:] = math.sin((n + k) * 1e-3)
        gl.step(x)
    per = (time.perf_counter() - t0) / probe
    return {"full_memory_gl_step_us_at_1e5": per * 1e6, "full_memory_gl_bytes_at_1e5": int(gl.memory_bytes)}


def bench_offline() -> dict:
    from ..offline import run_offline
    from ..scenario import RunOptions, build_scenario

    scn = build_scenario(RunOptions())
    run_offline(build_scenario(RunOptions(duration=0.05)))  # JIT warm-up
    res = run_offline(scn)
    return {"offline_real_time_factor": scn.duration / res.wall_time_s, "offline_wall_time_s": res.wall_time_s,
            "offline_sim_time_s": scn.duration}


def bench_fast_loop(repeats: int = 5) -> dict:
    """The compiled loop's overhead over its kernels (fastloop.loop_overhead) on the default scenario."""
    from .. import fastloop
    from ..scenario import RunOptions, build_scenario

    return fastloop.loop_overhead(build_scenario(RunOptions()), repeats=repeats)


def bench_tune(trials: int = 60, jobs: int = 2, *, n_random: int = 7, duration: float | None = None) -> dict:
    """Evaluations per second of a real dar-tune study of ``trials`` trials on
    ``jobs`` worker processes, in a temporary folder (dar_sim.tune.runner.tune;
    dar-tune's defaults: scheme2-adaptive, the paper's faults + ``n_random``
    random scenarios of the whole path)."""
    import tempfile

    from ..tune.runner import tune
    from ..tune.study import TuneConfig

    with tempfile.TemporaryDirectory(prefix="dar_bench_tune_") as tmp:
        res = tune(TuneConfig(controller="scheme2-adaptive", out=tmp, trials=trials, jobs=jobs, n_random=n_random,
                              duration=duration), progress=False, report=False)
    run = res["run"]
    wall = run["wall_s"]
    return {"tune_evaluations_per_s": run["new_runs"] / wall, "tune_trials_per_s": run["new_trials"] / wall,
            "tune_sim_real_time_factor": run["new_sim_s"] / wall, "tune_wall_s": wall,
            "tune_trials": run["new_trials"], "tune_runs": run["new_runs"], "tune_pruned": res["states"]["PRUNED"],
            "tune_jobs": run["jobs"]}


#: units of the printed figures (the others are counts or flags)
UNITS = {"controller_step_us_p50": "us", "controller_step_us_p99": "us", "controller_step_growth_ratio": "-",
         "full_memory_gl_step_us_at_1e5": "us", "full_memory_gl_bytes_at_1e5": "B", "offline_real_time_factor": "x",
         "offline_wall_time_s": "s", "offline_sim_time_s": "s", "offline_loop_overhead_ratio": "- (<= 1.3)",
         "fast_run_wall_s": "s", "fast_real_time_factor": "x", "fast_run_sim_s": "s", "kernel_controller_s": "s",
         "kernel_plant_s": "s", "kernel_faults_s": "s", "kernel_sensor_s": "s",
         "tune_evaluations_per_s": "runs/s", "tune_trials_per_s": "trials/s", "tune_sim_real_time_factor": "x",
         "tune_wall_s": "s", "tune_trials": "trials", "tune_runs": "runs", "tune_pruned": "trials",
         "tune_jobs": "processes", "lockstep_steps_per_s": "steps/s", "bare_ring_steps_per_s": "laps/s",
         "lockstep_cpu_us_per_step": "us", "recorder_msgs_per_s": "msg/s", "bag_writer_msgs_per_s": "msg/s",
         "bag_writer_rss_bytes_per_msg": "B", "mcap_writer_msgs_per_s": "msg/s", "mcap_writer_rss_bytes_per_msg": "B"}


def _graph(mode: str, seconds: float, rate_hz: float = 1000.0, rt_priority: int = 0):
    """Start the four nodes of a session (no recorder; realtime: SCHED_FIFO at
    ``rt_priority``, the plant above it, as a session's); yield the env and the processes."""
    import contextlib
    import tempfile

    from ..session import NodeProc, _exe, _ros_args, device_priority, session_env

    @contextlib.contextmanager
    def run():
        env, lease = session_env({k: v for k, v in __import__("os").environ.items() if k != "ROS_DOMAIN_ID"})
        tmp = Path(tempfile.mkdtemp(prefix="dar_bench_"))
        common = {"mode": mode} | ({"rt_priority": rt_priority} if mode == "realtime" and rt_priority else {})
        dev = {"rt_priority": device_priority(rt_priority)} if "rt_priority" in common else {}
        procs = [NodeProc("plant", [_exe("plant"), *_ros_args({**common, **dev, "duration_s": seconds,
                                                                 "rate_hz": rate_hz, "min_subscribers": 2})],
                          tmp / "plant.log"),
                 # on stamps, not on the node clock, as in the session (session.node_commands)
                 NodeProc("fault_injector", [_exe("fault_injector"), *_ros_args(common)], tmp / "fi.log"),
                 NodeProc("controller", [_exe("controller"), *_ros_args(common)], tmp / "c.log"),
                 NodeProc("trajectory_planner", [_exe("trajectory_planner"), *_ros_args(common)],  # 250 Hz
                          tmp / "tp.log")]
        try:
            for p in procs:
                p.start(env)
            yield env, procs
        finally:
            for p in reversed(procs):
                p.stop()
            if lease is not None:
                lease.release()
    return run()


def bench_lockstep(seconds: float = 4.0) -> dict:
    """Steps per second of the lockstep graph and its CPU per step (all four
    processes, from /proc) between the plant's second and last progress marks."""
    import re

    pat = re.compile(r"\[(\d+\.\d+)\] \[plant\]: progress t = ([0-9.]+) s")
    samples = []                      # (sim time of the last mark, total CPU [s]) when a new mark shows up
    with _graph("lockstep", seconds) as (_, procs):
        deadline = time.monotonic() + 120 + seconds * 20
        seen = 0
        while procs[0].proc.poll() is None and time.monotonic() < deadline:
            marks = pat.findall(procs[0].log.read_text())
            if len(marks) > seen:
                seen = len(marks)
                cpu = [cpu_seconds(p.proc.pid) for p in procs]
                if None not in cpu:
                    samples.append((float(marks[-1][1]), sum(cpu)))
            time.sleep(0.01)
        code = procs[0].proc.wait(timeout=30)
        text = procs[0].log.read_text()
    marks = [(float(w), float(t)) for w, t in pat.findall(text)]
    if code != 0 or len(marks) < 3:
        return {"lockstep_steps_per_s": None}
    (w0, t0), (w1, t1) = marks[1], marks[-1]          # skip the first quarter second (start-up)
    out = {"lockstep_steps_per_s": (t1 - t0) / 1e-3 / (w1 - w0)}
    mid = [x for x in samples if x[0] >= t0]
    if len(mid) >= 2 and mid[-1][0] > mid[0][0]:
        out["lockstep_cpu_us_per_step"] = (mid[-1][1] - mid[0][1]) / ((mid[-1][0] - mid[0][0]) / 1e-3) * 1e6
    return out


def bench_realtime(rate_hz: float, seconds: float = 5.0, tolerance: float = 0.2,
                   rt_priority: int = 0) -> float | None:
    """On-time fraction of /dar/joint_states intervals with the graph in
    realtime mode, timed by the bare loop's own subscriber process
    (graph.loop_on_time_fraction, after the same 50 start-up messages,
    at the plant's priority, as the bare loop), so the two figures differ by
    the loop only."""
    from . import graph
    from ..session import device_priority

    with _graph("realtime", seconds + 30.0, rate_hz, rt_priority) as (env, procs):
        try:
            res = graph.loop_on_time_fraction("/dar/joint_states", rate_hz, seconds, tolerance=tolerance,
                                                  env=env, rt_priority=device_priority(rt_priority))
        except RuntimeError:
            return None
    return res["on_time_fraction"]


def bench_ros(pairs: int = 5, rt_priority: int = DEFAULT_PRIORITY, idle_poll: bool = True) -> dict:
    """The graph figures beside their bare baselines, in ``pairs`` interleaved
    (baseline, graph) pairs: this VM's speed drifts by up to 2x within
    minutes (the bare ring gave 568-3760 laps/s on one day, code unchanged),
    so one baseline and one graph run minutes apart compare two machines.
    Figures are medians over the pairs; the ratios are medians of the
    per-pair ratios. The realtime graph runs SCHED_FIFO as in a realtime
    session: the loop at ``rt_priority``, the plant above it
    (session.device_priority); the bare loop and the timing subscriber at the
    plant's priority (0: the normal scheduler for all). ``idle_poll``: the
    on-time pairs run with the CPUs kept awake (realtime.CpusAwake, the
    user-space ``idle=poll``), as a real-time host is tuned: else the bare
    loop, which leaves the CPUs idle, measures this VM's wake-up from halt
    (0.55-0.63 on time against 0.99 awake) and the graph, which keeps them
    busy, beats its own baseline by up to 27 pp."""
    import contextlib

    from dar_control.realtime import CpusAwake

    from . import graph
    from ..session import cpu_times, device_priority, steal_fraction

    before = cpu_times()
    ring, lock, cpu = [], [], []
    for _ in range(pairs):
        ring.append(graph.bare_ring_steps_per_s(steps=3000)["steps_per_s"])
        res = bench_lockstep()
        lock.append(res["lockstep_steps_per_s"])
        cpu.append(res.get("lockstep_cpu_us_per_step"))
    out = {"bare_ring_steps_per_s": _median(ring), "lockstep_steps_per_s": _median(lock),
           "lockstep_cpu_us_per_step": _median(cpu),
           "lockstep_to_ring_ratio": _median([b / a if a and b else None for a, b in zip(ring, lock)]),
           "lockstep_hypervisor_steal": steal_fraction(before, cpu_times())}
    before = cpu_times()
    for hz, tag in ((500.0, "500hz"), (1000.0, "1khz")):
        bare, looped = [], []
        for _ in range(pairs):
            with CpusAwake() if idle_poll else contextlib.nullcontext():
                # the bare loop at the plant's priority: it stands for the clock source
                bare.append(graph.bare_loop_on_time_fraction(hz, rt_priority=device_priority(rt_priority))
                            ["on_time_fraction"])
                looped.append(bench_realtime(hz, rt_priority=rt_priority))
        out[f"bare_loop_on_time_fraction_{tag}"] = _median(bare)
        out[f"realtime_on_time_fraction_{tag}"] = _median(looped)
        out[f"realtime_on_time_gap_pp_{tag}"] = _median([100.0 * (a - b) if a is not None and b is not None else None
                                                        for a, b in zip(bare, looped)])
    out["realtime_hypervisor_steal"] = steal_fraction(before, cpu_times())
    out["ros_pairs"] = pairs
    out["realtime_rt_priority"] = rt_priority
    out["realtime_idle_poll"] = idle_poll
    return out


def _median(values: list) -> float | None:
    """Median of the measured values (None: a run that gave no figure)."""
    got = [v for v in values if v is not None]
    return float(np.median(got)) if got else None


def bench_optional() -> dict:
    """The recorder node and the myRIO bridge under load (:mod:`.recorder`, :mod:`.bridge`), BagWriter alone."""
    from .bridge import bridge_bench
    from .recorder import record_bench
    from .writer import bench_writer, writer_memory_per_message

    out = {"recorder_msgs_per_s": record_bench(5.0), **bridge_bench(5.0)}
    for kind, key in (("ours", "bag_writer"), ("mcap", "mcap_writer")):
        out[f"{key}_msgs_per_s"] = bench_writer(writer=kind)
        out[f"{key}_rss_bytes_per_msg"] = writer_memory_per_message(writer=kind)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dar-bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ticks", type=int, default=1_000_000, help="controller ticks (default: %(default)s)")
    p.add_argument("--json", default=None, metavar="PATH", help="write the figures as JSON")
    p.add_argument("--no-ros", action="store_true", help="core figures only (no node processes)")
    p.add_argument("--pairs", type=int, default=5, help="interleaved (baseline, graph) pairs of the ROS "
                   "figures (default: %(default)s)")
    p.add_argument("--rt-priority", type=int, default=DEFAULT_PRIORITY, help="SCHED_FIFO priority of the "
                   "realtime graph and its bare loop, as a realtime session's; 0 = normal (default: %(default)s)")
    p.add_argument("--no-idle-poll", action="store_true", help="time the realtime on-time pairs with the CPUs "
                   "free to halt (default: kept awake by one SCHED_IDLE spinner per CPU, dar_control.realtime.CpusAwake)")
    p.add_argument("--transports", action="store_true", help="only the DDS transport comparison: ring laps/s, "
                   "bare-loop latency and lockstep steps/s over UDP loopback (the sessions' default) and over "
                   "shared memory, in --pairs interleaved pairs (bench_transports)")
    p.add_argument("--realtime-sessions", type=int, default=None, metavar="N", help="only N consecutive realtime "
                   "sessions judged as issue 13 asks (dar_sim.bench.sessions: max gap after the first torque, max |e| "
                   "before the grasp against offline, steal); with --session-duration, --plant, --transport, "
                   "--freeze-recorder")
    p.add_argument("--session-duration", type=float, default=30.0, metavar="S",
                   help="--realtime-sessions: simulated seconds each (default: %(default)s)")
    p.add_argument("--plant", choices=("sim", "myrio-emulator"), default="sim", help="--realtime-sessions: the plant")
    p.add_argument("--transport", choices=("udp", "shm"), default=None,
                   help="--realtime-sessions: the loop's DDS transport (default: the sessions', udp)")
    p.add_argument("--freeze-recorder", type=float, default=0.0, metavar="S", help="--realtime-sessions: the "
                   "stall reproduction, SIGSTOP the recorder S seconds once the plant has run 1 s")
    p.add_argument("--soak", type=float, default=None, metavar="S", help="only a soak run of S simulated seconds "
                   "(dar_sim.bench.soak: per-node RSS, CPU per tick per minute, stalls > 10 ms, messages lost)")
    p.add_argument("--soak-mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="--soak: the session's mode (default: %(default)s)")
    p.add_argument("--tune-trials", type=int, default=60, metavar="N", help="trials of the tune_evaluations_per_s "
                   "study (0: skip it) (default: %(default)s)")
    p.add_argument("--tune-jobs", type=int, default=2, metavar="J", help="its worker processes (default: %(default)s)")
    p.add_argument("--loop-repeats", type=int, default=5, metavar="R", help="repeats of the "
                   "offline_loop_overhead_ratio figures, best of R (default: %(default)s)")
    a = p.parse_args(argv)
    if a.realtime_sessions is not None or a.soak is not None:
        return _sessions_main(a)
    figures: dict = {}
    parts = [("offline", bench_offline), ("compiled offline loop", lambda: bench_fast_loop(max(1, a.loop_repeats))),
             *([("dar-tune study", lambda: bench_tune(a.tune_trials, max(1, a.tune_jobs)))] if a.tune_trials > 0
               else []),
             ("full-memory GL", bench_full_memory_gl), ("controller", lambda: bench_controller(a.ticks))]
    if a.transports:
        parts = [("DDS transports", lambda: bench_transports(max(1, a.pairs)))]
    elif not a.no_ros:
        parts += [("ROS graph", lambda: bench_ros(max(1, a.pairs), a.rt_priority, not a.no_idle_poll)),
                  ("recorder and bridge", bench_optional)]
    for name, fn in parts:
        print(f"measuring {name} ...", file=sys.stderr)
        figures.update(fn())
    width = max(map(len, figures))
    for k, val in figures.items():
        unit = f"  {UNITS[k]}" if k in UNITS and val is not None else ""
        print((f"{k:<{width}}  {val:.4g}" if isinstance(val, float) else f"{k:<{width}}  {val}") + unit)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(figures, indent=2))
    return 0


def _sessions_main(a: argparse.Namespace) -> int:
    """``--realtime-sessions N`` or ``--soak S``: print per-session lines and a JSON summary."""
    if a.realtime_sessions is not None:
        from . import sessions

        if a.realtime_sessions < 1:
            print(f"dar-bench: error: --realtime-sessions {a.realtime_sessions} must be at least 1", file=sys.stderr)
            return 2
        rows = sessions.realtime_sessions(a.realtime_sessions, a.session_duration, a.plant, None, a.transport,
                                          a.freeze_recorder, progress=lambda s: print(s, flush=True))
        out = {"rows": rows, "summary": sessions.summary(rows)}
        print(json.dumps(out["summary"]))
    else:
        from . import soak

        if not 1.0 <= a.soak <= 1e5:
            print(f"dar-bench: error: --soak {a.soak} is outside [1, 100000] s", file=sys.stderr)
            return 2
        out = soak.soak(a.soak, a.soak_mode, progress=lambda s: print(s, file=sys.stderr, flush=True))
        print(json.dumps(out, indent=2))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=2))
    return 0


def bench_transports(pairs: int = 3) -> dict:
    """The ROS baselines and the lockstep graph over UDP loopback (the
    sessions' transport, dar_control/dds.py) and over shared memory, in
    ``pairs`` interleaved (udp, shm) pairs; medians. What moving the loop off
    SHM costs: ``transport_shm_to_udp_lockstep`` is shm / udp steps per second."""
    from . import graph
    from .sessions import dds_transport

    got: dict[str, dict[str, list]] = {t: {"ring": [], "lat50": [], "lat99": [], "lock": [], "cpu": []}
                                       for t in ("udp", "shm")}
    for _ in range(pairs):
        for t in ("udp", "shm"):
            with dds_transport(t):
                got[t]["ring"].append(graph.bare_ring_steps_per_s(steps=3000)["steps_per_s"])
                loop = graph.bare_loop_on_time_fraction(1000.0)
                got[t]["lat50"].append(loop.get("latency_p50_us"))
                got[t]["lat99"].append(loop.get("latency_p99_us"))
                res = bench_lockstep()
                got[t]["lock"].append(res["lockstep_steps_per_s"])
                got[t]["cpu"].append(res.get("lockstep_cpu_us_per_step"))
    out: dict = {"transport_pairs": pairs}
    for t, g in got.items():
        out[f"transport_{t}_ring_laps_per_s"] = _median(g["ring"])
        out[f"transport_{t}_loop_latency_us_p50"] = _median(g["lat50"])
        out[f"transport_{t}_loop_latency_us_p99"] = _median(g["lat99"])
        out[f"transport_{t}_lockstep_steps_per_s"] = _median(g["lock"])
        out[f"transport_{t}_lockstep_cpu_us_per_step"] = _median(g["cpu"])
    out["transport_shm_to_udp_lockstep"] = _median([b / a if a and b else None
                                                    for a, b in zip(got["udp"]["lock"], got["shm"]["lock"])])
    return out


if __name__ == "__main__":
    sys.exit(main())
