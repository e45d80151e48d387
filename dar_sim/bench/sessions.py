"""Consecutive realtime sessions judged as issue 13 asks (``dar-bench
--realtime-sessions N``), and the on-demand stall reproduction.

Per session (``dar-sim --mode realtime`` or ``--plant myrio-emulator``, the
default SCHED_FIFO priorities, recorded):

max_gap_ms
    the longest interval between recorded /dar/joint_states stamps from the
    first applied torque (the first state whose effort is non-zero) to the
    end of the run [ms]. A stalled plant, or a loop process that stalled the
    plant's input, shows here.
max_e_last_s_deg, offline_max_e_last_s_deg, max_e_last_s_off_deg
    max |e| per joint over the last second before the object is taken (the
    ``grasp`` segment's start, t = 1..2 s of the paper's path) in the session
    and in the offline run of the same scenario, and the largest difference
    [deg]. Issue 13 asks <= 0.02 deg.
diverged
    any joint's max |e| over the run above 20 deg (a thrown arm).
short_of_the_run
    the recording does not cover the configured run (its t = 0 came late:
    the loop ran before the recorder had matched it), else None; such a
    session fails the error criterion whatever its figures.
steal
    the hypervisor's share of the CPU during the run (/proc/stat).

``freeze_recorder_s`` (the reproduction): SIGSTOP the recorder that long
once the plant has run ``freeze_at_s`` (simulated, from the first applied
torque; the plant logs its time every 0.25 s), then SIGCONT. With Fast DDS's
shared-memory transport (``transport='shm'``) this stalls the loop: its
writers re-open the frozen reader's port and the health check sleeps 333 ms
holding the send lock (dar_control/dds.py); with the session's UDP-loopback
profile (``'udp'``, the default) the loop runs on.
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Iterator

import numpy as np

#: a run whose max |e| exceeds this anywhere has lost an arm [deg]
DIVERGED_DEG = 20.0


def first_torque_gaps(bag: str | os.PathLike) -> dict:
    """Longest interval between recorded joint-state stamps after the first
    applied torque [ms], its time after that torque [s], the states counted."""
    from dar_control.recording import layout as L
    from dar_control.recording.bag import read_topic_arrays

    js = read_topic_arrays(bag, [L.JOINT_STATES])[L.JOINT_STATES]
    stamp, first = np.unique(js.stamp, return_index=True)
    live = np.flatnonzero(np.any(js["effort"][first] != 0.0, axis=1))
    if live.size == 0 or stamp.size - live[0] < 2:
        return {"max_gap_ms": None, "gap_at_s": None, "states": int(stamp.size)}
    s = stamp[live[0]:]
    d = np.diff(s)
    k = int(np.argmax(d))
    return {"max_gap_ms": float(d[k]) * 1e-6, "gap_at_s": float(s[k] - s[0]) * 1e-9, "states": int(s.size)}


def max_error_before_grasp(run, window_s: float = 1.0) -> list[float] | None:
    """max |e| per joint over the ``window_s`` before the ``grasp`` segment starts [deg]."""
    grasp = next((s for s in run.segments if s[0] == "grasp"), None)
    if grasp is None:
        return None
    sel = (run.t >= grasp[1] - window_s) & (run.t < grasp[1])
    if not sel.any():
        return None
    return [float(x) for x in np.degrees(np.abs(run.e[sel]).max(axis=0))]


@contextlib.contextmanager
def dds_transport(transport: str | None) -> Iterator[None]:
    """Sessions started in the block use ``transport`` ('udp', 'shm'; None:
    the session's default), through DAR_DDS_TRANSPORT."""
    from dar_control.dds import PROFILES_ENV, TRANSPORT_ENV

    if transport is None:
        yield
        return
    if PROFILES_ENV in os.environ:
        raise RuntimeError(f"{PROFILES_ENV} is set: unset it to compare DDS transports")
    old = os.environ.get(TRANSPORT_ENV)
    os.environ[TRANSPORT_ENV] = transport
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(TRANSPORT_ENV, None)
        else:
            os.environ[TRANSPORT_ENV] = old


class _RecorderFreeze:
    """on_poll hook of a session: once the plant's log shows ``at_s`` of
    simulated time (its clock runs from the first applied torque), SIGSTOP the
    recorder ``duration_s`` long, then SIGCONT."""

    def __init__(self, at_s: float, duration_s: float) -> None:
        self.at_s, self.duration_s = at_s, duration_s
        self.thread: threading.Thread | None = None

    def __call__(self, procs) -> None:
        from ..session import _sim_time

        if self.thread is None and _sim_time(procs[1].log) >= self.at_s:
            pid = next(p.proc.pid for p in procs if p.name == "recorder")
            self.thread = threading.Thread(target=self._freeze, args=(pid,), daemon=True)
            self.thread.start()

    def _freeze(self, pid: int) -> None:
        try:
            os.kill(pid, signal.SIGSTOP)
            time.sleep(self.duration_s)                 # the freeze itself
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)


def judge_session(duration: float = 30.0, plant: str = "sim", out_dir: str | os.PathLike | None = None,
                  transport: str | None = None, freeze_recorder_s: float = 0.0, freeze_at_s: float = 1.0,
                  offline: dict | None = None) -> dict:
    """One realtime session and its figures (see the module doc)."""
    from ..scenario import RunOptions
    from ..session import run_session

    opts = RunOptions(duration=duration)
    offline = offline if offline is not None else offline_reference(duration)
    if out_dir:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    bag = Path(tempfile.mkdtemp(prefix=time.strftime("rt-%H%M%S-"), dir=out_dir)) / "bag"
    hook = _RecorderFreeze(freeze_at_s, freeze_recorder_s) if freeze_recorder_s > 0 else None
    with dds_transport(transport):
        res = run_session(opts, "realtime", bag, plant=plant, progress=False, on_poll=hook)
    out = {"bag": str(bag), "plant": plant, "transport": transport or os.environ.get("DAR_DDS_TRANSPORT", "udp"),
           "steal": res["steal"], "wall_time_s": round(res["wall_time_s"], 1),
           "freeze_recorder_s": freeze_recorder_s}
    out.update(first_torque_gaps(bag))
    run, short = load_session_run(bag)
    out["short_of_the_run"] = short
    got = max_error_before_grasp(run)
    out["max_e_last_s_deg"] = got
    out["offline_max_e_last_s_deg"] = offline["max_e_last_s_deg"]
    out["max_e_last_s_off_deg"] = (max(abs(a - b) for a, b in zip(got, offline["max_e_last_s_deg"]))
                                   if got is not None else None)
    out["max_e_deg"] = float(np.degrees(np.abs(run.e).max()))
    out["diverged"] = out["max_e_deg"] > DIVERGED_DEG
    return out


def load_session_run(bag) -> tuple:
    """A realtime session's run and, if the recording does not cover the
    configured run, load_run's TruncatedRunWarning text (else None). The
    other warnings (a stall's gap drops a sample or two) are expected. Short
    means t = 0 came late (the recorder matched the joint states after the
    loop closed: 0.45 s lost, seen), so figures taken at fixed times would
    sit on other events of the path."""
    import warnings

    from dar_control.recording.run_io import TruncatedRunWarning, load_run

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        run = load_run(bag)
    short = [str(w.message) for w in seen if issubclass(w.category, TruncatedRunWarning)]
    return run, (short[0] if short else None)


def offline_reference(duration: float) -> dict:
    """The offline run's max |e| over the last second before the grasp."""
    from ..offline import run_offline
    from ..scenario import RunOptions, build_scenario

    run = run_offline(build_scenario(RunOptions(duration=duration))).run
    return {"max_e_last_s_deg": max_error_before_grasp(run), "max_e_deg": float(np.degrees(np.abs(run.e).max()))}


def realtime_sessions(n: int, duration: float = 30.0, plant: str = "sim", out_dir: str | None = None,
                      transport: str | None = None, freeze_recorder_s: float = 0.0, freeze_at_s: float = 1.0,
                      progress=print) -> list[dict]:
    """``n`` consecutive sessions; prints one line each; returns their figures."""
    ref = offline_reference(duration)
    rows = []
    for i in range(n):
        r = judge_session(duration, plant, out_dir, transport, freeze_recorder_s, freeze_at_s, ref)
        rows.append(r)
        if progress:
            progress(_line(i + 1, n, r))
    return rows


def _line(i: int, n: int, r: dict) -> str:
    e = r["max_e_last_s_off_deg"]
    steal = r["steal"]
    return (f"session {i}/{n} [{r['plant']}, {r['transport']}"
            + (f", recorder frozen {r['freeze_recorder_s']:g} s" if r["freeze_recorder_s"] else "") + "]: "
            f"max gap after first torque {r['max_gap_ms']:.1f} ms (at {r['gap_at_s']:.2f} s), "
            f"max |e| last 1 s before grasp off offline by {'-' if e is None else f'{e:.4f}'} deg, "
            f"max |e| {r['max_e_deg']:.2f} deg{' DIVERGED' if r['diverged'] else ''}"
            f"{' SHORT OF THE RUN' if r.get('short_of_the_run') else ''}, "
            f"steal {'-' if steal is None else f'{steal:.1%}'}")


def summary(rows: list[dict], max_gap_ms: float = 20.0, max_off_deg: float = 0.02) -> dict:
    """Counts against issue 13's criteria."""
    ok_gap = [r["max_gap_ms"] is not None and r["max_gap_ms"] <= max_gap_ms for r in rows]
    ok_e = [r["max_e_last_s_off_deg"] is not None and r["max_e_last_s_off_deg"] <= max_off_deg
            and not r.get("short_of_the_run") for r in rows]
    return {"sessions": len(rows), "gap_ok": int(sum(ok_gap)), "error_ok": int(sum(ok_e)),
            "diverged": int(sum(r["diverged"] for r in rows)),
            "short_of_the_run": int(sum(bool(r.get("short_of_the_run")) for r in rows)),
            "max_gap_ms": max((r["max_gap_ms"] or 0.0) for r in rows) if rows else None,
            "max_steal": max((r["steal"] or 0.0) for r in rows) if rows else None}


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="dar-bench --realtime-sessions", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("n", type=int, help="consecutive sessions")
    p.add_argument("--duration", type=float, default=30.0, help="simulated seconds per session (default 30)")
    p.add_argument("--plant", choices=("sim", "myrio-emulator"), default="sim")
    p.add_argument("--transport", choices=("udp", "shm"), default=None,
                   help="the loop's DDS transport (default: the session's, udp)")
    p.add_argument("--freeze-recorder", type=float, default=0.0, metavar="S",
                   help="the stall reproduction: SIGSTOP the recorder S seconds (e.g. 0.5)")
    p.add_argument("--freeze-at", type=float, default=1.0, metavar="S",
                   help="... once the plant has run S simulated seconds (default 1)")
    p.add_argument("--out", default=None, metavar="DIR", help="keep the bags here (default: a temp dir)")
    p.add_argument("--json", default=None, metavar="PATH", help="write the rows and the summary as JSON")
    a = p.parse_args(argv)
    if a.n < 1:
        p.error(f"n {a.n} must be at least 1")
    rows = realtime_sessions(a.n, a.duration, a.plant, a.out, a.transport, a.freeze_recorder, a.freeze_at,
                             progress=lambda s: print(s, flush=True))
    s = summary(rows)
    print(json.dumps(s))
    if a.json:
        Path(a.json).write_text(json.dumps({"rows": rows, "summary": s}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
