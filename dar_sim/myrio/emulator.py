"""``dar-myrio-emulator``: a myRIO-1900 speaking docs/myrio_protocol.md, with
the simulated dual-arm plant behind it.

    dar-myrio-emulator --pty --link /tmp/myrio            # own pty; /tmp/myrio -> /dev/pts/N
    dar-myrio-emulator --pty --link-file /tmp/myrio.path  # writes the slave path into the file
    dar-myrio-emulator --port /dev/ttyUSB1 --baud 921600  # a real serial device (null-modem)

The bridge opens the link path (``-p port:=/tmp/myrio``); an unplug removes
the symlink and the pty, a re-plug makes a new pty and points the symlink at
it, as a USB adapter re-enumerating under /dev/serial/by-id does.

The loop runs at ``--loop-hz`` (1 kHz, like the LabVIEW timed loop): drain the
port, process frames (§5.3: handshake, commands, NACKs), run the watchdog,
advance the plant in real time with the torques the applied duties produce
(the bridge's calibration map inverted: config/hardware.yaml), send STATE
(encoders quantised to the calibration's counts/rev) and HEARTBEAT. While the
outputs are disabled the arms are held (``--no-brake``: they fall freely).
The plant's clock runs only while the outputs are enabled, so the object is
gripped ``--attach-time`` seconds of driven time after the first enable.

Link faults (emulator side; counted in the status file):
``drop`` fraction of outgoing frames discarded, ``corrupt`` per-byte
probability of a flipped byte in outgoing frames, ``delay_ms`` added to every
outgoing frame, ``rx_drop`` / ``rx_corrupt`` the same for what the host
sends, ``silent_s`` transmit nothing for T s (input still processed),
``unplug_s`` remove the pty for T s (pty mode), ``garbage`` N random bytes
sent once. Set them with command-line options at start, and at runtime by
writing a JSON object to the ``--control`` file (atomically: write + rename;
:func:`write_control`): setting keys replace the current values, the one-shot
actions (``silent_s``, ``unplug_s``, ``garbage``) run once per new version of
the file. SIGUSR1 = silent for ``--silence-s``; SIGUSR2 = unplug for
``--unplug-s``. ``--status-file`` receives a JSON snapshot every 100 ms.
"""
from __future__ import annotations

import argparse
import json
import select
import signal
import sys
import time
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from dar_control.errors import DarError, DomainError
from dar_control.hardware import protocol as P
from dar_control.hardware.bridge_core import Actuator, actuator_from_params, load_hardware_yaml
from dar_control.realtime import PRIORITY_HELP, check_priority, limit_blas_threads, set_realtime_priority

from .device import DeviceSession
from .link import ACTIONS, FaultSettings, LinkFaults, PtyPort, SerialPort, atomic_write

_I32 = 1 << 32


# ---------------------------------------------------------------- runner
class MyrioEmulator:
    """Loop of the emulated myRIO (module docstring). :meth:`run` until ``stop`` or ``duration``."""

    def __init__(self, port: Any, plant: Any, actuator: Actuator, device: DeviceSession,
                 faults: LinkFaults, *, loop_hz: int = 1000, brake: bool = True,
                 status_file: str | None = None, control_file: str | None = None,
                 silence_s: float = 1.0, unplug_s: float = 1.0, log: Any = None):
        self.port, self.plant, self.actuator, self.device, self.faults = port, plant, actuator, device, faults
        self.loop_hz = int(loop_hz)
        self.dt = 1.0 / self.loop_hz
        self.brake = brake
        self.status_file = Path(status_file) if status_file else None
        self.control_file = Path(control_file) if control_file else None
        self.silence_s, self.unplug_s = silence_s, unplug_s
        self.log = log or (lambda text: print(f"myrio-emulator: {text}", file=sys.stderr, flush=True))
        self.stop = False
        self.unplugged_until = 0.0
        self.counts = {"unplugs": 0, "overruns": 0, "plant_faults": 0, "control_errors": 0, "ticks": 0,
                       "late_ticks_5ms": 0}
        self.late_max_ms = 0.0
        self._control_stamp: Any = None
        self._pending: list[str] = []
        self._q0 = np.array(plant.q, dtype=float)
        self._t0 = time.monotonic()
        self._counts: tuple[int, ...] | None = None
        self._startup_control()

    def _startup_control(self) -> None:
        """A control file left from an earlier run: take its settings, not its one-shot actions."""
        if self.control_file is None or not self.control_file.exists():
            return
        st = self.control_file.stat()
        self._control_stamp = (st.st_ino, st.st_mtime_ns, st.st_size)
        try:
            d = json.loads(self.control_file.read_text())
            self.faults.s.update({k: val for k, val in d.items() if k not in ACTIONS})
        except (ValueError, OSError, AttributeError) as err:
            self.counts["control_errors"] += 1
            self.log(f"control file ignored: {err}")

    # runtime control
    def request(self, action: str) -> None:
        """From a signal handler: 'silent' or 'unplug' (handled in the loop)."""
        self._pending.append(action)

    def apply_control(self, d: dict[str, Any], now: float) -> None:
        self.faults.s.update(d)
        if d.get("silent_s"):
            self.faults.silent_until = now + float(d["silent_s"])
            self.log(f"silent for {float(d['silent_s']):g} s")
        if d.get("garbage"):
            self.faults.garbage(int(d["garbage"]), now)
        if d.get("unplug_s"):
            self.unplug(float(d["unplug_s"]), now)

    def unplug(self, seconds: float, now: float) -> None:
        if not self.port.can_unplug:
            self.log("unplug is only possible with --pty")
            return
        if self.unplugged_until:
            return
        self.port.close()
        self.unplugged_until = now + seconds
        self.counts["unplugs"] += 1
        self.log(f"unplugged for {seconds:g} s")

    def _poll_control(self, now: float) -> None:
        for action in self._pending:
            if action == "silent":
                self.apply_control({"silent_s": self.silence_s}, now)
            elif action == "unplug":
                self.apply_control({"unplug_s": self.unplug_s}, now)
        self._pending.clear()
        if self.control_file is None:
            return
        try:
            st = self.control_file.stat()
        except FileNotFoundError:
            return
        stamp = (st.st_ino, st.st_mtime_ns, st.st_size)
        if stamp == self._control_stamp:
            return
        self._control_stamp = stamp
        try:
            d = json.loads(self.control_file.read_text())
            if not isinstance(d, dict):
                raise DomainError("the control file must hold a JSON object")
            unknown = sorted(set(d) - {f.name for f in fields(FaultSettings)} - set(ACTIONS))
            if unknown:
                raise DomainError(f"unknown control key(s) {unknown}")
            self.apply_control(d, now)
            self.log(f"control: {d}")
        except (ValueError, OSError) as err:
            self.counts["control_errors"] += 1
            self.log(f"control file ignored: {err}")

    # physics
    def _advance_plant(self, steps: int) -> None:
        dev = self.device
        for _ in range(steps):
            if not dev.outputs_live and self.brake:
                self.plant.qdot[:] = 0.0      # held by the brake: at rest, time frozen
                return
            self._counts = None
            tau = self.actuator.applied(dev.duties, self.plant.qdot) if dev.outputs_live else np.zeros(4)
            try:
                self.plant.step(tau, self.dt)
            except DomainError as err:
                self.counts["plant_faults"] += 1
                self.log(f"plant diverged ({err}); DRIVER_FAULT, arms reset to q0")
                dev.driver_fault()
                self.plant.reset(self._q0)
                self._counts = None
                return

    def encoders(self) -> tuple[int, ...]:
        """The FPGA counters: q quantised by the calibration, as wrapping i32."""
        if self._counts is None:
            c = self.actuator.calibration.q_to_counts(self.plant.q)
            self._counts = tuple(int(((x + (_I32 >> 1)) % _I32) - (_I32 >> 1)) for x in c)
        return self._counts

    def status(self, now: float) -> dict[str, Any]:
        return {
            "mono": now, "path": self.port.path, "plant_t": self.plant.t, "q": self.plant.q.tolist(),
            "device": self.device.snapshot(), "faults": dict(self.faults.counts),
            "fault_settings": {f.name: getattr(self.faults.s, f.name) for f in fields(FaultSettings)},
            "silent": now < self.faults.silent_until, "unplugged": bool(self.unplugged_until),
            "overflow_bytes": self.port.overflow_bytes, "late_max_ms": self.late_max_ms, **self.counts,
        }

    def run(self, duration: float | None = None) -> None:
        period = self.dt
        start = next_t = time.monotonic()
        next_status = start
        plant_wall = start
        while not self.stop and (duration is None or time.monotonic() - start < duration):
            now = time.monotonic()
            self.counts["ticks"] += 1
            late = (now - next_t) * 1e3       # behind the tick's deadline [ms]
            if late > 5.0:
                self.counts["late_ticks_5ms"] += 1
            self.late_max_ms = max(self.late_max_ms, late)
            if self.unplugged_until:
                if now >= self.unplugged_until:
                    self.unplugged_until = 0.0
                    self.port.open()
                    self.log(f"re-plugged: {self.port.path}")
            else:
                data = self.port.read()
                if data:
                    self.device.receive(self.faults.incoming(data), now, self.faults.drop_incoming)
            self._poll_control(now)
            steps = int((now - plant_wall) / period)
            if steps > 50:                      # a stall: physics jumps, the myRIO reports it
                self.counts["overruns"] += 1
                self.device.overrun()
                plant_wall = now - period
                steps = 1
            # one STATE per physics step, stamped with the instant it samples:
            # stamps and counts stay consistent when the loop wakes late (2 steps)
            # or early (none), so the bridge's Δq/Δt and the controller's dt do too
            frames = [] if steps else self.device.tick(now, None)
            for _ in range(steps):
                self._advance_plant(1)
                plant_wall += period
                frames += self.device.tick(now, self.encoders(), plant_wall)
            for frame in frames:
                self.faults.outgoing(frame, now)
            out = self.faults.due(now)
            if out and not self.unplugged_until:
                self.port.write(out)
            if self.status_file is not None and now >= next_status:
                next_status = now + 0.1
                atomic_write(self.status_file, json.dumps(self.status(now)))
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                select.select([], [], [], delay)   # oversleeps less than time.sleep here (measured)
            elif delay < -2 * period:          # missed periods are skipped, not caught up
                self.device.overrun()
                next_t = time.monotonic()


# -------------------------------------------------------------------- CLI
def build_plant(params: str | None, attach_time: float | None, no_object: bool) -> Any:
    from ..plant import DualArmPlant, PlantConfig
    from ..scenario import RunOptions, build_scenario, lift_time
    scn = build_scenario(RunOptions(faults="none", params=params))
    at = None if no_object else (lift_time(scn.trajectory) if attach_time is None else attach_time)
    return DualArmPlant(PlantConfig.from_scenario(scn.data, attach_time=at, dt=scn.dt))


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="dar-myrio-emulator", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--pty", action="store_true", help="create a pty pair (the bridge opens the slave)")
    where.add_argument("--port", help="serial device or pyserial URL to serve instead")
    ap.add_argument("--link", help="with --pty: keep this symlink pointing at the slave")
    ap.add_argument("--link-file", help="with --pty: write the slave path into this file")
    ap.add_argument("--baud", type=int, default=P.RECOMMENDED_BAUD)
    ap.add_argument("--config", help="hardware.yaml with the calibration (default: the packaged one)")
    ap.add_argument("--params", help="scenario YAML merged over config/paper.yaml (plant parameters)")
    ap.add_argument("--loop-hz", type=int, default=1000, help="myRIO loop rate [Hz] (default 1000)")
    ap.add_argument("--watchdog-ms", type=int, default=P.DEFAULT_WATCHDOG_MS,
                    help="the emulator's own command watchdog; a HELLO may lower it (default 50)")
    ap.add_argument("--attach-time", type=float, help="object gripped after this driven time [s]")
    ap.add_argument("--no-object", action="store_true", help="never grip the object")
    ap.add_argument("--no-brake", action="store_true", help="let the arms fall while outputs are disabled")
    for name, help_ in (("drop", "fraction of outgoing frames dropped"),
                        ("corrupt", "per-byte probability of corrupting an outgoing byte"),
                        ("delay-ms", "delay added to every outgoing frame [ms]"),
                        ("rx-drop", "fraction of received frames ignored"),
                        ("rx-corrupt", "per-byte probability of corrupting a received byte")):
        ap.add_argument(f"--{name}", type=float, default=0.0, help=help_)
    ap.add_argument("--seed", type=int, default=0, help="seed of the fault injection")
    ap.add_argument("--control", help="JSON control file polled for runtime faults")
    ap.add_argument("--status-file", help="JSON status snapshot, rewritten every 100 ms")
    ap.add_argument("--silence-s", type=float, default=1.0, help="SIGUSR1: silent this long [s]")
    ap.add_argument("--unplug-s", type=float, default=1.0, help="SIGUSR2: unplugged this long [s]")
    ap.add_argument("--duration", type=float, help="exit after this many seconds")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help=f"{PRIORITY_HELP} (the myRIO's loop is real-time; default 0)")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = parser()
    args = ap.parse_args(argv)
    try:
        check_priority(args.rt_priority, "--rt-priority")
    except DarError as err:
        ap.error(str(err))
    limit_blas_threads(1)
    try:
        actuator = actuator_from_params(load_hardware_yaml(args.config)).warm_up()
        plant = build_plant(args.params, args.attach_time, args.no_object)
        plant.warm_up()                            # load the kernels before serving
        settings = FaultSettings()
        settings.update({"drop": args.drop, "corrupt": args.corrupt, "delay_ms": args.delay_ms,
                         "rx_drop": args.rx_drop, "rx_corrupt": args.rx_corrupt})
        cprs = set(actuator.calibration.counts_per_rev)
        device = DeviceSession(encoder_cpr=max(cprs), watchdog_max_ms=args.watchdog_ms, loop_hz=args.loop_hz)
    except DarError as err:
        print(f"dar-myrio-emulator: {err}", file=sys.stderr)
        return 2
    if args.pty:
        port: Any = PtyPort(args.link, args.link_file)
    else:
        port = SerialPort(args.port, args.baud)
    emu = MyrioEmulator(port, plant, actuator, device, LinkFaults(settings, args.seed),
                        loop_hz=args.loop_hz, brake=not args.no_brake, status_file=args.status_file,
                        control_file=args.control, silence_s=args.silence_s, unplug_s=args.unplug_s)

    def on_stop(signum: int, frame: Any) -> None:
        emu.stop = True
    signal.signal(signal.SIGINT, on_stop)
    signal.signal(signal.SIGTERM, on_stop)
    signal.signal(signal.SIGUSR1, lambda s, f: emu.request("silent"))
    signal.signal(signal.SIGUSR2, lambda s, f: emu.request("unplug"))
    why = set_realtime_priority(args.rt_priority)     # after start-up: imports and kernels at normal priority
    if why is not None:
        print(f"dar-myrio-emulator: warning: --rt-priority: {why}; running at normal priority", file=sys.stderr)
    elif args.rt_priority:
        print(f"myrio-emulator: SCHED_FIFO priority {args.rt_priority} on every thread", flush=True)
    try:
        port.open()
        print(f"myrio-emulator: serving {port.path}" + (f" (link {args.link})" if args.link else ""), flush=True)
        emu.run(args.duration)
    except OSError as err:
        print(f"dar-myrio-emulator: {err}", file=sys.stderr)
        return 1
    finally:
        port.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
