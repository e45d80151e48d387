"""``bridge_bench``: the bridge's link figures over a real pty (for ``dar-bench``).

A myRIO emulator process (``python -m dar_sim.myrio.emulator --pty``; started
as a program, so dar_control still imports nothing from dar_sim) serves a pty;
the bridge's ROS-free core (:class:`~.transport.SerialLink` +
:class:`~.session.HostSession`, the same objects the node runs) drives it in
closed loop: every fresh STATE is calibrated, filtered and answered at once
with a COMMAND computed by a PD hold of q(0) (standing in for the controller,
so the emulated arms stay put). Figures over ``seconds`` after a 0.5 s warm-up:

bridge_frames_per_s
    fresh STATE frames received, calibrated and answered per second (the
    closed-loop sample rate; 1000 means the 1 kHz profile is sustained).
bridge_round_trip_us_p99
    99th percentile of COMMAND written -> first STATE whose ``last_cmd_seq``
    acknowledges it [µs]: host write + pty + the emulator's 1 kHz tick (up to
    1 ms of waiting by design, docs/myrio_protocol.md §5.2) + the way back.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from dar_control.hardware import protocol as P
from dar_control.hardware.bridge_core import Actuator
from dar_control.hardware.session import HostSession, SessionConfig
from dar_control.hardware.transport import SerialLink

_Q0 = np.array([0.0, 5 * np.pi / 6, np.pi, -5 * np.pi / 6])


def _wait(pred, timeout: float, what: str, proc: subprocess.Popen | None = None) -> None:
    ev = threading.Event()
    deadline = time.monotonic() + timeout
    while not pred():
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"the emulator exited ({proc.returncode}) before {what}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
        ev.wait(0.01)


def bridge_bench(seconds: float = 5.0, *, state_rate_hz: int = 1000,
                 emulator_argv: Sequence[str] | None = None, start_timeout_s: float = 60.0,
                 details: bool = False) -> dict:
    """Run the closed loop for ``seconds`` and return
    ``{'bridge_frames_per_s', 'bridge_round_trip_us_p99'}`` (with ``details``
    also the whole diagnostics window and the emulator's tick statistics)."""
    tmp = Path(tempfile.mkdtemp(prefix="dar_bridge_bench_"))
    link_path = tmp / "myrio"
    argv = list(emulator_argv or [sys.executable, "-m", "dar_sim.myrio.emulator"])
    argv += ["--pty", "--link", str(link_path), "--status-file", str(tmp / "status.json"), "--no-object"]
    log = open(tmp / "emulator.log", "wb")
    proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    link = None
    try:
        _wait(link_path.exists, start_timeout_s, f"the emulator's pty link {link_path}", proc)
        hold = {"k": np.array([3.0, 1.5, 3.0, 1.5]), "d": np.array([0.15, 0.08, 0.15, 0.08])}

        def on_sample(s) -> None:   # link thread, lock held: the "controller"
            session.set_torque(hold["k"] * (_Q0 - s.position) - hold["d"] * s.velocity, time.monotonic_ns())
        session = HostSession(SessionConfig(link=P.LinkConfig(state_rate_hz=state_rate_hz)),
                              Actuator(), on_sample=on_sample)
        link = SerialLink(str(link_path), session).start()
        link.set_enabled(True)
        _wait(lambda: session.configured and not session.stale, 30.0, "a configured, fresh link", proc)
        time.sleep(0.5)
        link.diagnostics()                      # starts the measured window
        time.sleep(seconds)
        d = link.diagnostics()
        out = {"bridge_frames_per_s": d["state_rate_hz"], "bridge_round_trip_us_p99": d["rtt_us_p99"]}
        if details:
            import json
            out["diagnostics"] = d
            try:
                st = json.loads((tmp / "status.json").read_text())
                out["emulator"] = {k: st[k] for k in ("ticks", "late_ticks_5ms", "late_max_ms", "overruns")}
            except (OSError, ValueError, KeyError):
                pass
        return out
    finally:
        if link is not None:
            link.stop()
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    import json
    secs = float(sys.argv[1]) if len(sys.argv) > 1 else 5.0
    print(json.dumps(bridge_bench(secs, details=True), indent=2, default=float))
    os._exit(0)
