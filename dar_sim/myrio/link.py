"""The emulator's side of the serial link: the faults it injects (drop,
corrupt, delay, silence, unplug, garbage; set at start or through the
``--control`` file, :func:`write_control`) and its ports (a pseudo-terminal
pair behind a symlink, :class:`PtyPort`, or a real serial device,
:class:`SerialPort`)."""
from __future__ import annotations

import json
import os
import random
import tty
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from dar_control.errors import DomainError


# ---------------------------------------------------------------- faults
@dataclass
class FaultSettings:
    drop: float = 0.0
    corrupt: float = 0.0
    delay_ms: float = 0.0
    rx_drop: float = 0.0
    rx_corrupt: float = 0.0

    def update(self, d: dict[str, Any]) -> None:
        for f in fields(self):
            if f.name in d:
                x = float(d[f.name])
                hi = 60_000.0 if f.name == "delay_ms" else 1.0
                if not 0.0 <= x <= hi:
                    raise DomainError(f"{f.name} = {x!r} is out of range; allowed [0, {hi:g}]")
                setattr(self, f.name, x)


ACTIONS = ("silent_s", "unplug_s", "garbage")


class LinkFaults:
    """Fault injection on the emulator's side of the link (module docstring)."""

    def __init__(self, settings: FaultSettings | None = None, seed: int = 0):
        self.s = settings or FaultSettings()
        self.rng = random.Random(seed)
        self.silent_until = 0.0
        self._queue: list[tuple[float, bytes]] = []
        self.counts = {"dropped": 0, "corrupted": 0, "silenced": 0, "rx_dropped": 0, "rx_corrupted": 0,
                       "garbage_bytes": 0, "sent": 0}

    def _corrupt(self, data: bytes, p: float, key: str) -> bytes:
        if p <= 0.0:
            return data
        b = bytearray(data)
        for i in range(len(b)):
            if self.rng.random() < p:
                b[i] ^= self.rng.randrange(1, 256)
                self.counts[key] += 1
        return bytes(b)

    def outgoing(self, frame: bytes, now: float) -> None:
        if now < self.silent_until:
            self.counts["silenced"] += 1
            return
        if self.s.drop and self.rng.random() < self.s.drop:
            self.counts["dropped"] += 1
            return
        self._queue.append((now + self.s.delay_ms * 1e-3, self._corrupt(frame, self.s.corrupt, "corrupted")))

    def garbage(self, n: int, now: float) -> None:
        self._queue.append((now, bytes(self.rng.randrange(256) for _ in range(int(n)))))
        self.counts["garbage_bytes"] += int(n)

    def due(self, now: float) -> bytes:
        if not self._queue:
            return b""
        if now < self.silent_until:
            self._queue.clear()
            return b""
        ready = [f for t, f in self._queue if t <= now]
        self._queue = [(t, f) for t, f in self._queue if t > now]
        self.counts["sent"] += len(ready)
        return b"".join(ready)

    def incoming(self, data: bytes) -> bytes:
        return self._corrupt(data, self.s.rx_corrupt, "rx_corrupted")

    def drop_incoming(self) -> bool:
        if self.s.rx_drop and self.rng.random() < self.s.rx_drop:
            self.counts["rx_dropped"] += 1
            return True
        return False


def write_control(path: str | os.PathLike, **values: Any) -> None:
    """Write a control file for a running emulator atomically (JSON)."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(values))
    os.replace(tmp, p)


def atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


# ------------------------------------------------------------------ ports
class PtyPort:
    """A pty pair owned by the emulator: the bridge opens the slave (through
    ``link``, a symlink, or the path written to ``link_file``)."""

    can_unplug = True

    def __init__(self, link: str | None = None, link_file: str | None = None):
        self.link = Path(link) if link else None
        self.link_file = Path(link_file) if link_file else None
        self.master = self.slave = -1
        self.path = ""
        self.overflow_bytes = 0

    def open(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)     # no echo, no line discipline before the bridge sets it
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        if self.link is not None:
            tmp = self.link.with_name(f".{self.link.name}.tmp")
            tmp.unlink(missing_ok=True)
            os.symlink(self.path, tmp)
            os.replace(tmp, self.link)
        if self.link_file is not None:
            atomic_write(self.link_file, self.path + "\n")

    def close(self) -> None:
        if self.link is not None:
            self.link.unlink(missing_ok=True)
        if self.link_file is not None:
            self.link_file.unlink(missing_ok=True)
        for fd in (self.master, self.slave):
            if fd >= 0:
                os.close(fd)
        self.master = self.slave = -1

    def read(self) -> bytes:
        try:
            return os.read(self.master, 65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:          # EIO while nobody holds the slave
            return b""

    def write(self, data: bytes) -> None:
        try:
            n = os.write(self.master, data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            n = 0
        self.overflow_bytes += len(data) - n   # a full pty buffer: nobody reads, drop as a UART would


class SerialPort:
    """A real serial device (e.g. a USB-serial adapter wired null-modem to the bridge's)."""

    can_unplug = False

    def __init__(self, url: str, baud: int):
        self.url, self.baud, self.path = url, baud, url
        self.port: Any = None
        self.overflow_bytes = 0

    def open(self) -> None:
        import serial
        self.port = serial.serial_for_url(self.url, baudrate=self.baud, timeout=0, write_timeout=0)

    def close(self) -> None:
        if self.port is not None:
            self.port.close()
            self.port = None

    def read(self) -> bytes:
        return self.port.read(self.port.in_waiting or 0) if self.port.in_waiting else b""

    def write(self, data: bytes) -> None:
        import serial
        try:
            self.port.write(data)
        except serial.SerialTimeoutException:
            self.overflow_bytes += len(data)
