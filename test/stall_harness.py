"""Freeze one process of a running ``dar-sim`` session (SIGSTOP for T s, then
SIGCONT) and judge what the loop did after it (issue 13). Used by
test_stall_safety.py and by hand:

    python test/stall_harness.py trajectory_planner 0.3 --at 3.0 --duration 8

``at_s`` counts from the planner's "the path starts" log line (the path's
t = 0 within a few ms). Figures, from the recording against the offline run
of the same scenario (e = q - q_ref in degrees, per joint):

- ``fall_deg``: max |e| at the first sample after the freeze (what the
  physics did meanwhile: a stopped plant or controller means zero torque
  after 50 ms);
- ``peak_deg``: max |e| from the freeze to 1 s after it;
- ``excess_deg``: max |e| from 1 s to 2 s after the freeze, minus the
  offline run's over the same path-time window (> 0: worse than offline),
  ``tail_excess_deg`` the same from 1 s after the freeze to the end;
- ``torque_step_nm``: the largest change of the commanded torque between two
  samples from the freeze to 1 s after it (the zero torque of the safe state
  left out: stepping into and out of it is the freeze itself),
  ``offline_step_nm`` the offline run's largest anywhere,
  ``elsewhere_step_nm`` this run's largest from 1 s
  after the freeze on (the emulated rig's own chatter: ~2-3 N m; the
  saturation limit is 5 N m).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ros_harness import wait_until  # noqa: E402

#: the planner's log line when the loop closes, with its wall-clock stamp [s]
PATH_STARTS = re.compile(r"\[(\d+\.\d+)\] \[trajectory_planner\]: loop closed: the path starts")

#: the process of each node name (its console script)
EXES = {"trajectory_planner": "trajectory_planner", "plant": "plant", "controller": "controller",
        "fault_injector": "fault_injector", "recorder": "recorder", "myrio_bridge": "myrio_bridge",
        "myrio_emulator": "dar-myrio-emulator"}


def children(ppid: int) -> dict[int, str]:
    """pid -> command line of the live processes whose parent is ``ppid``."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            if int(fields[1]) != ppid or fields[0] == "Z":
                continue
            with open(f"/proc/{d}/cmdline", "rb") as f:
                out[int(d)] = f.read().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError, ValueError):
            continue
    return out


def node_pid(ppid: int, node: str) -> int:
    """The pid of ``node``'s process under ``ppid`` (its console script among the first two argv words)."""
    exe = EXES[node]
    hits = [pid for pid, cmd in children(ppid).items() if exe in [os.path.basename(w) for w in cmd.split(" ")[:2]]]
    if len(hits) != 1:
        raise RuntimeError(f"{len(hits)} processes of {exe} under {ppid}: {children(ppid)}")
    return hits[0]


def dar_sim_argv(record: Path, duration: float, plant: str = "sim") -> list[str]:
    exe = Path(sys.executable).parent / "dar-sim"
    return [str(exe), "--mode", "realtime", "--duration", str(duration), "--plant", plant, "--record", str(record),
            "--metrics-json", str(record.parent / f"{record.name}.json"), "--no-progress"]


def frozen_session(record: Path, node: str | None, freeze_s: float, at_s: float, duration: float, *,
                   plant: str = "sim", env: dict | None = None, timeout_s: float = 300.0) -> dict:
    """Run a realtime session into ``record``, SIGSTOP ``node`` (None: none) for
    ``freeze_s`` at ``at_s`` of path time; returns the session's exit code and output."""
    record = Path(record)
    logs = record.parent / f".{record.name}.logs"
    sim = subprocess.Popen(dar_sim_argv(record, duration, plant), env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    try:
        planner_log = logs / "trajectory_planner.log"

        def path_start():
            # the wall time the planner stamped on its log line (the file may show it late)
            m = planner_log.exists() and PATH_STARTS.search(planner_log.read_text(errors="replace"))
            return float(m.group(1)) if m else None

        t_start = wait_until(lambda: path_start() or sim.poll() is not None, timeout_s, "the path to start")
        stopped = None
        if node is not None and sim.poll() is None:
            pid = node_pid(sim.pid, node)
            time.sleep(max(0.0, t_start + at_s - time.time()))          # the schedule of the freeze itself
            os.kill(pid, signal.SIGSTOP)
            stopped = time.time() - t_start
            time.sleep(freeze_s)
            os.kill(pid, signal.SIGCONT)
        out, _ = sim.communicate(timeout=timeout_s)
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.wait()
    return {"code": sim.returncode, "output": out, "stopped_at_s": stopped, "bag": record, "logs": logs}


def freeze_figures(bag: Path, at_s: float, freeze_s: float, offline_run, delay_s: float = 0.0, *,
                   locate: bool = False) -> dict:
    """The figures of the module docstring; ``delay_s``: how much later the
    realtime path runs than wall time after the freeze (a stopped planner
    pauses its path: freeze_s - its max_step_s). ``locate``: take the freeze
    where the bag has it, the start of its longest gap between answered
    states if that is over half of ``freeze_s`` (a stopped plant or
    controller), not at ``at_s`` (the harness's clock, from the planner's log
    stamp, was 0.8 s off the plant's in some runs)."""
    from dar_sim.bench.sessions import load_session_run

    run, short = load_session_run(bag)
    # a recording short of the run has a late t = 0: the windows below would sit on other
    # events (seen: the object's lift fell into the window after the freeze, 0.12 deg "excess")
    if short:
        raise AssertionError(f"the recording does not cover the run: {short}")
    e = np.degrees(run.q - run.q_ref)
    t = run.t
    if locate and len(t) > 1:
        i = int(np.argmax(np.diff(t)))
        if t[i + 1] - t[i] > 0.5 * freeze_s:
            at_s = float(t[i])
    t1 = at_s + freeze_s
    after = t >= t1
    first = int(np.flatnonzero(after)[0])
    win = (t >= at_s - 0.02) & (t <= t1 + 1.0)
    t_off = offline_run.t + delay_s
    e_off = np.degrees(offline_run.q - offline_run.q_ref)

    def excess(lo, hi):
        mine, theirs = (t > lo) & (t <= hi), (t_off > lo) & (t_off <= min(hi, t[-1]))
        if not mine.any() or not theirs.any():
            return None
        return (np.abs(e[mine]).max(0) - np.abs(e_off[theirs]).max(0)).round(3).tolist()

    tau = run.torque_cmd[win]
    tau = tau[np.any(tau != 0.0, axis=1)]      # the safe state's zero torque: the freeze's own steps
    return {
        "fall_deg": np.abs(e[first]).round(3).tolist(),
        "peak_deg": np.abs(e[win]).max(0).round(3).tolist(),
        "excess_deg": excess(t1 + 1.0, t1 + 2.0),
        "tail_excess_deg": excess(t1 + 1.0, np.inf),
        "torque_step_nm": np.abs(np.diff(tau, axis=0)).max(0).round(3).tolist() if len(tau) > 1 else None,
        "offline_step_nm": np.abs(np.diff(offline_run.torque_cmd, axis=0)).max(0).round(3).tolist(),
        "elsewhere_step_nm": np.abs(np.diff(run.torque_cmd[t > t1 + 1.0], axis=0)).max(0).round(3).tolist()
        if (t > t1 + 1.0).sum() > 1 else None,
        "longest_state_gap_s": float(np.diff(t).max()),
    }


def main(argv=None) -> int:
    a = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    a.add_argument("node", choices=sorted(EXES) + ["none"])
    a.add_argument("freeze_s", type=float)
    a.add_argument("--at", type=float, default=3.0, help="path time of the SIGSTOP [s]")
    a.add_argument("--duration", type=float, default=8.0)
    a.add_argument("--plant", default="sim")
    a.add_argument("--out", default=None)
    a.add_argument("--figures-only", action="store_true", help="judge the bag in --out again, run nothing")
    a = a.parse_args(argv)
    from dar_sim.offline import run_offline
    from dar_sim.scenario import RunOptions, build_scenario

    out = Path(a.out or f"/tmp/stall/{a.node}-{int(a.freeze_s * 1e3)}-{int(time.time())}")
    out.mkdir(parents=True, exist_ok=True)
    node = None if a.node == "none" else a.node
    if a.figures_only:
        res = {"code": None, "stopped_at_s": None}
    else:
        res = frozen_session(out / "bag", node, a.freeze_s, a.at, a.duration, plant=a.plant)
        print(res["output"][-1500:])
    off = run_offline(build_scenario(RunOptions(duration=a.duration))).run
    delay = max(0.0, a.freeze_s - 0.05) if node == "trajectory_planner" else 0.0
    figs = freeze_figures(out / "bag", a.at, a.freeze_s, off, delay, locate=node in ("plant", "controller"))
    print(json.dumps({"code": res["code"], "stopped_at_s": res["stopped_at_s"], **figs}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
