"""Soak runs of the ROS graph (``dar-bench --soak S`` / ``dar-soak``): one
recorded session of S simulated seconds, lockstep or realtime, watched while
it runs.

Printed once a wall minute (progress) and in the result:

rss_mib
    per node resident set size (/proc/PID/status VmRSS) at the first minute
    mark and at the last sample before the plant ends [MiB]; ``rss_growth``
    end / start - 1 per node (issue 13 asks <= 5 % over 1 h of lockstep).
    The first minute is skipped: imports, JIT caches and DDS discovery
    allocate then, and that is start-up, not growth.
cpu_us_per_tick
    CPU time of all the session's processes (user + system, /proc) per
    plant step, per wall minute [us]; ``cpu_per_tick_last_to_first`` the
    last full minute over the first (issue 13 asks <= 1.1: flat).
stalls_over_10ms
    lockstep: intervals > 10 ms between the recorder's receipts of
    consecutive joint states (a step that took that long); realtime:
    intervals > 10 ms between joint-state stamps after the first applied
    torque. Count and the longest [ms].
lost
    per topic, the messages the recorder should have and has not, from the
    bag's metadata.yaml counts: lockstep publishes every loop topic once per
    step (joint_states once more at t = 0), so lost = steps - count, floored
    at 0; realtime: effort_applied against fault, which the injector
    publishes in pairs.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from .proc import cpu_seconds, rss_bytes

MIB = 1024.0 * 1024.0


class SoakMonitor:
    """on_poll hook of :func:`dar_sim.session.run_session`: samples every
    node's RSS and CPU and the plant's simulated time once per ``period_s``."""

    def __init__(self, dt: float, period_s: float = 60.0, progress=None) -> None:
        self.dt, self.period_s, self.progress = dt, period_s, progress
        self.samples: list[dict] = []
        self._next = None
        self._last: dict | None = None

    def __call__(self, procs) -> None:
        from ..session import _sim_time

        now = time.monotonic()
        plant = procs[1]
        snap = {"wall": now, "sim_t": _sim_time(plant.log),
                "rss": {p.name: rss_bytes(p.proc.pid) for p in procs if p.proc is not None},
                "cpu": {p.name: cpu_seconds(p.proc.pid) for p in procs if p.proc is not None}}
        if None in snap["rss"].values() or None in snap["cpu"].values():
            return                                     # a process is ending: the run is over
        self._last = snap
        if self._next is None or now >= self._next:
            self._next = (self._next or now) + self.period_s
            self.samples.append(snap)
            if self.progress and len(self.samples) > 1:
                self.progress(self._line(self.samples[-2], snap))

    def finish(self) -> None:
        """Keep the last sample taken (the plant's end is between polls)."""
        if self._last is not None and (not self.samples or self._last is not self.samples[-1]):
            self.samples.append(self._last)

    def _line(self, a: dict, b: dict) -> str:
        ticks = (b["sim_t"] - a["sim_t"]) / self.dt
        cpu = sum(b["cpu"].values()) - sum(a["cpu"].values())
        per = cpu / ticks * 1e6 if ticks > 0 else float("nan")
        return (f"soak: t = {b['sim_t']:.0f} s simulated, {ticks / (b['wall'] - a['wall']):.0f} steps/s, "
                f"CPU {per:.0f} us/tick, RSS {sum(b['rss'].values()) / MIB:.0f} MiB in all")

    def figures(self) -> dict:
        s = self.samples
        out: dict = {"samples": len(s)}
        if len(s) < 3:
            return out
        start, end = s[1], s[-1]                       # s[0]: start-up (the first poll)
        out["rss_mib"] = {n: {"start": round(start["rss"][n] / MIB, 1), "end": round(end["rss"][n] / MIB, 1)}
                          for n in start["rss"]}
        out["rss_growth"] = {n: round(end["rss"][n] / start["rss"][n] - 1.0, 4) for n in start["rss"]}
        per_min = []
        for a, b in zip(s[:-1], s[1:]):
            ticks = (b["sim_t"] - a["sim_t"]) / self.dt
            full = b["wall"] - a["wall"] >= 0.9 * self.period_s
            if ticks > 0 and full:
                per_min.append(round((sum(b["cpu"].values()) - sum(a["cpu"].values())) / ticks * 1e6, 1))
        out["cpu_us_per_tick"] = per_min
        body = per_min[1:] if len(per_min) > 2 else per_min     # the first minute holds start-up
        out["cpu_per_tick_last_to_first"] = round(body[-1] / body[0], 3) if len(body) >= 2 else None
        out["steps_per_s"] = round((end["sim_t"] - start["sim_t"]) / self.dt / (end["wall"] - start["wall"]), 1)
        return out


def recorded_counts(bag: str | os.PathLike) -> dict[str, int]:
    """Messages per topic from the bag's metadata.yaml."""
    import yaml

    info = yaml.safe_load((Path(bag) / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {t["topic_metadata"]["name"]: int(t["message_count"]) for t in info["topics_with_message_count"]}


def _plant_steps(log: Path) -> int | None:
    import re

    hits = re.findall(r"done: (\d+) steps", log.read_text(errors="replace"))
    return int(hits[-1]) if hits else None


def lost_messages(bag, mode: str, steps: int | None) -> dict:
    from dar_control.recording import layout as L

    counts = recorded_counts(bag)
    if mode == "lockstep":
        if steps is None:
            return {"counts": counts, "lost": None}
        want = {t: steps + (1 if t == L.JOINT_STATES else 0) for t in L.RUN_TOPICS}
        lost = {t: max(0, want[t] - counts.get(t, 0)) for t in want}
    else:
        gap = counts.get(L.EFFORT_APPLIED, 0) - counts.get(L.FAULT, 0)
        lost = {L.FAULT: max(0, gap - 1), L.EFFORT_APPLIED: max(0, -gap)}   # +1: the on-exit zero torque
    return {"counts": counts, "lost": lost, "lost_total": int(sum(lost.values()))}


def stalls(bag, mode: str, over_s: float = 0.010) -> dict:
    from dar_control.recording import layout as L
    from dar_control.recording.bag import read_topic_arrays

    js = read_topic_arrays(bag, [L.JOINT_STATES])[L.JOINT_STATES]
    stamp, first = np.unique(js.stamp, return_index=True)
    if mode == "lockstep":
        t = np.sort(js.log_time[first])                # the recorder's receipt of each step's state
    else:
        live = np.flatnonzero(np.any(js["effort"][first] != 0.0, axis=1))
        t = stamp[live[0]:] if live.size else stamp[:0]
    d = np.diff(t) * 1e-9
    big = d[d > over_s]
    return {"stalls_over_10ms": int(big.size), "longest_gap_ms": round(float(d.max()) * 1e3, 2) if d.size else None}


def soak(sim_seconds: float, mode: str = "lockstep", record_dir: str | os.PathLike | None = None,
         period_s: float = 60.0, progress=print) -> dict:
    """One soak session (see the module doc); returns its figures."""
    import tempfile

    from ..scenario import RunOptions, build_scenario
    from ..session import run_session

    opts = RunOptions(duration=sim_seconds)
    dt = build_scenario(opts).dt
    bag = Path(record_dir) if record_dir else Path(tempfile.mkdtemp(prefix="dar_soak_")) / "bag"
    mon = SoakMonitor(dt, period_s, progress)
    t0 = time.monotonic()
    res = run_session(opts, mode, bag, progress=False, on_poll=mon)
    mon.finish()
    out = {"mode": mode, "sim_seconds": sim_seconds, "wall_time_s": round(time.monotonic() - t0, 1),
           "steal": res["steal"], "bag": str(bag)}
    out.update(mon.figures())
    out.update(lost_messages(bag, mode, _plant_steps(res["logs"] / "plant.log") if mode == "lockstep" else None))
    out.update(stalls(bag, mode))
    return out


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="dar-soak", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("seconds", type=float, help="simulated seconds (e.g. 3600 for the 1 h lockstep soak)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--record", default=None, metavar="DIR", help="the bag (default: a temp dir)")
    p.add_argument("--period", type=float, default=60.0, help="sampling period [wall s] (default 60)")
    p.add_argument("--json", default=None, metavar="PATH", help="write the figures as JSON")
    a = p.parse_args(argv)
    if not 1.0 <= a.seconds <= 1e5:
        p.error(f"seconds {a.seconds} is outside [1, 100000]")
    if not 1.0 <= a.period <= 3600.0:
        p.error(f"--period {a.period} is outside [1, 3600] s")
    out = soak(a.seconds, a.mode, a.record, a.period, progress=lambda s: print(s, file=sys.stderr, flush=True))
    text = json.dumps(out, indent=2)
    print(text)
    if a.json:
        Path(a.json).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
