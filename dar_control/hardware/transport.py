"""The serial transport of the myRIO bridge: one thread owns the port.

:class:`SerialLink` opens the port with ``serial.serial_for_url`` (a device,
a pty path, or ``loop://`` in tests), reads in a loop with a short timeout
(bytes -> :meth:`HostSession.receive`, a timeout -> :meth:`HostSession.idle`,
which is also the session's timer tick), writes what the session queues, and
reconnects with exponential back-off (:class:`~.bridge_core.Backoff`) when
the port fails or disappears (unplug) until it comes back (re-plug). Other
threads (the ROS executor) only call the locked setters; a write error seen
there is left to the reader thread to handle. On :meth:`stop` the thread
writes a disable command in its ``finally`` and closes the port.

No ROS here (STYLE §1, §8): the node and ``bench.py`` use the same class.
"""
from __future__ import annotations

import os
import select
import threading
import time
import traceback
from typing import Any, Callable

import serial

from .bridge_core import Backoff, LinkState
from .session import HostSession

_SERIAL_ERRORS = (serial.SerialException, OSError, ValueError)


class SerialLink:
    """Port owner for a :class:`HostSession`.

    Parameters
    ----------
    url : str
        Device path, pty path or pyserial URL.
    session : HostSession
        Its ``on_sample`` / ``on_event`` callbacks run in this link's thread,
        with the link's (re-entrant) lock held: keep them short.
    baudrate : int
        Ignored by ptys and ``loop://``.
    backoff : Backoff
        Delay policy between failed opens; reset after each accepted handshake.
    read_timeout_s : float
        Read timeout = idle-flush delay = timer resolution (docs/myrio_protocol.md
        §7 asks for >= 5 ms on the host).
    """

    def __init__(self, url: str, session: HostSession, *, baudrate: int = 921_600,
                 backoff: Backoff | None = None, read_timeout_s: float = 0.005,
                 write_timeout_s: float = 0.05, exclusive: bool = True,
                 serial_factory: Callable[..., Any] | None = None,
                 clock: Callable[[], int] = time.monotonic_ns):
        self.url = url
        self.session = session
        self.baudrate = int(baudrate)
        self.backoff = backoff or Backoff()
        self.read_timeout_s = float(read_timeout_s)
        self.write_timeout_s = float(write_timeout_s)
        self.exclusive = bool(exclusive)
        self._factory = serial_factory or serial.serial_for_url
        self._clock = clock
        self.lock = threading.RLock()
        self._port: Any = None
        self._fd: int | None = None        # the port's descriptor when it has one (posix devices, ptys)
        self._write_error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.open_errors = 0
        self.write_errors = 0
        self.internal_errors = 0
        self.last_error = ""
        self._handshakes_seen = 0

    # ------------------------------------------------------------ control
    def start(self) -> "SerialLink":
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="myrio-link", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread; it sends the disable command and closes the port."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        with self.lock:            # the thread did not finish: do it here
            if self._port is not None:
                self._shutdown_port()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def state(self) -> LinkState:
        return self.session.state

    def set_torque(self, tau_q: Any) -> None:
        with self.lock:
            self.session.set_torque(tau_q, self._clock())
            self._flush()

    def set_enabled(self, flag: bool) -> None:
        with self.lock:
            self.session.set_enabled(flag, self._clock())
            self._flush()

    def set_estop(self, flag: bool) -> None:
        with self.lock:
            self.session.set_estop(flag, self._clock())
            self._flush()

    def diagnostics(self) -> dict[str, float]:
        with self.lock:
            return self.session.diagnostics(self._clock())

    # ------------------------------------------------------------- thread
    def _flush(self) -> None:
        out = self.session.take_output()
        if not out or self._port is None or self._write_error is not None:
            return
        try:
            self._write(b"".join(out))
        except serial.SerialTimeoutException:
            self.write_errors += 1     # the peer is not reading; frames lost, link stays
        except _SERIAL_ERRORS as err:
            self.write_errors += 1
            self._write_error = err

    # The 1 kHz path goes to the descriptor when the port has one (pyserial's
    # posix ports are non-blocking): one select and one read per wake, where
    # read(in_waiting) + in_waiting + read cost two ioctls and pyserial's
    # timeout loop (py-spy: 14 % of the bridge's samples). Other ports (loop://,
    # test doubles) keep pyserial's calls; the errors are pyserial's.
    def _read_available(self) -> bytes:
        """What the port holds, waiting up to the read timeout for the first byte."""
        fd = self._fd
        if fd is None:
            data = self._port.read(self._port.in_waiting or 1)
            if data and self._port.in_waiting:    # woke on a frame's first byte: take the rest
                data += self._port.read(self._port.in_waiting)
            return data
        if not select.select([fd], [], [], self.read_timeout_s)[0]:
            return b""
        try:
            data = os.read(fd, 65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as err:
            raise serial.SerialException(f"read failed: {err}") from None
        if not data:
            raise serial.SerialException("device reports readiness to read but returned no data "
                                         "(device disconnected or multiple access on port?)")
        return data

    def _write(self, data: bytes) -> None:
        n = 0
        if self._fd is not None:
            try:
                n = os.write(self._fd, data)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError as err:
                raise serial.SerialException(f"write failed: {err}") from None
        if n < len(data):                     # the rest (or a port without a descriptor): pyserial's timed write
            self._port.write(data[n:])

    def _open(self) -> bool:
        try:
            port = self._factory(self.url, baudrate=self.baudrate, timeout=self.read_timeout_s,
                                 write_timeout=self.write_timeout_s, exclusive=self.exclusive)
            port.reset_input_buffer()
        except _SERIAL_ERRORS as err:
            self.open_errors += 1
            msg = f"cannot open {self.url}: {err}"
            if msg != self.last_error:
                self.session.on_event("warn", msg)
            self.last_error = msg
            return False
        fd = getattr(port, "fd", None) if isinstance(port, serial.Serial) else None
        with self.lock:
            self._port, self._write_error, self.last_error = port, None, ""
            self._fd = fd if isinstance(fd, int) and fd >= 0 else None
            self.session.on_event("info", f"opened {self.url}")
            self.session.opened(self._clock())
            self._flush()
        return True

    def _drop(self, why: str) -> None:
        with self.lock:
            port, self._port, self._fd = self._port, None, None
            self.session.on_event("warn", f"closing {self.url}: {why}")
            self.session.closed(self._clock())
        try:
            port.close()
        except _SERIAL_ERRORS:
            pass

    def _shutdown_port(self) -> None:
        port, self._port, self._fd = self._port, None, None
        try:
            port.write(b"".join(self.session.shutdown_frames()))
            port.flush()
        except _SERIAL_ERRORS:
            pass
        finally:
            try:
                port.close()
            except _SERIAL_ERRORS:
                pass
            self.session.closed(self._clock())

    def _run(self) -> None:
        delay = 0.0
        try:
            while not self._stop.is_set():
                if self._port is None:
                    if self._stop.wait(delay):
                        break
                    if not self._open():
                        delay = self.backoff.next_delay()
                        continue
                try:
                    data = self._read_available()
                except _SERIAL_ERRORS as err:
                    self._drop(f"read failed ({err})")
                    delay = self.backoff.next_delay()
                    continue
                try:
                    with self.lock:
                        now = self._clock()
                        if data:
                            self.session.receive(data, now)
                        else:
                            self.session.idle(now)
                        if self.session.counts["handshakes"] != self._handshakes_seen:
                            self._handshakes_seen = self.session.counts["handshakes"]
                            self.backoff.reset()
                        self._flush()
                        reopen, werr = self.session.reopen_requested, self._write_error
                except Exception:  # noqa: BLE001 - a bug must not leave the motors driven
                    self.internal_errors += 1
                    self.last_error = traceback.format_exc()
                    with self.lock:
                        self._shutdown_port()
                    self.session.on_event("error", f"internal error, outputs disabled, port reopened:\n{self.last_error}")
                    delay = self.backoff.next_delay()
                    continue
                if werr is not None or reopen:
                    self._drop(f"write failed ({werr})" if werr is not None else "handshake failed")
                    delay = self.backoff.next_delay()
        finally:
            with self.lock:
                if self._port is not None:
                    self._shutdown_port()
