"""The serial port: open with pyserial, read, reconnect with backoff, find the Arduino with ``--port auto``.

A lost port (unplugged: reads fail or the device node vanishes) never ends the service: the link
closes it, counts a disconnect, and tries again after a backoff that doubles from
``backoff_initial_s`` to ``backoff_max_s``. With ``port="auto"`` every attempt scans again, so the
device is found under a new name too: first USB serial ports whose VID:PID is a known Arduino / USB
serial bridge, then every port matching the globs; a candidate is accepted when it answers
``C,HELLO`` with a valid hello line (and the expected device id, if one is given).

Every failure is logged at once with the port and the operating system's reason ("cannot open
/dev/ttyACM9: [Errno 2] No such file or directory"), and kept in :attr:`SerialLink.last_error` for the
status message. The same failure repeated is not logged at every retry: it is logged again after 1 s,
2 s, 4 s ... (at most every :data:`REPEAT_LOG_MAX_S`) with how many times it happened meanwhile
(:class:`FailureLog`).
"""

from __future__ import annotations

import errno
import glob
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial
from serial.tools import list_ports

from musclemon.serial_protocol import DEFAULT_BAUD, Hello, LineParser, format_command

log = logging.getLogger(__name__)

KNOWN_VID_PIDS: dict[tuple[int, int | None], str] = {
    (0x2341, None): "Arduino SA",
    (0x2A03, None): "Arduino (arduino.org)",
    (0x1A86, 0x7523): "CH340 USB serial (Arduino clones)",
    (0x0403, 0x6001): "FTDI FT232R",
    (0x0403, 0x6015): "FTDI FT231X",
    (0x10C4, 0xEA60): "Silicon Labs CP210x",
    (0x239A, None): "Adafruit",
}
"""USB vendor (and product) ids probed first by ``--port auto``; None matches any product."""
DEFAULT_PORT_GLOBS = ("/dev/ttyACM*", "/dev/ttyUSB*", "/dev/serial/by-id/*")
COMMON_BAUDS = (115200, 57600, 230400, 250000, 500000, 1000000, 38400, 9600)
"""Tried in turn after the configured rate when the port yields only garbage (autobaud)."""
REPEAT_LOG_FIRST_S = 1.0
REPEAT_LOG_MAX_S = 60.0
"""A repeated failure is logged again after 1 s, then at doubling intervals up to this, s."""
EPISODE_GAP_S = 60.0
"""A failure after this long without it starts a new episode (logged at once, count from 1), s."""

_HINTS = {
    errno.ENOENT: "is the Arduino plugged in? `--port auto` finds it under another name",
    errno.EACCES: "is this user in the group that owns the port (dialout)?",
    errno.EPERM: "is this user in the group that owns the port (dialout)?",
    errno.EBUSY: "another program has the port open",
    errno.EAGAIN: "another program has the port open",
    errno.ENOTTY: "that path is not a serial port",
    errno.EIO: "the device stopped answering (unplugged?)",
    errno.ENXIO: "the device is gone (unplugged?)",
    errno.ENODEV: "the device is gone (unplugged?)",
}
"""Advice added after the operating system's reason, by errno."""


def os_reason(exc: BaseException) -> str:
    """The operating system's reason behind a pyserial error, e.g. ``[Errno 2] No such file or directory``.

    pyserial wraps the OSError (or termios.error) it caught in a SerialException whose text repeats the
    port; the original is its ``__context__``. Without one, the exception's own text.
    """
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        code, text = _errno_text(e)
        if code is not None:
            hint = _HINTS.get(code)
            return f"[Errno {code}] {text}" + (f" ({hint})" if hint else "")
        e = e.__cause__ or e.__context__
    return str(exc) or type(exc).__name__


def _errno_text(e: BaseException) -> tuple[int | None, str]:
    if isinstance(e, serial.SerialException) and e.__context__ is not None:
        return None, ""  # look at what pyserial wrapped
    if isinstance(e, OSError) and e.errno is not None:
        return e.errno, e.strerror or os.strerror(e.errno)
    args = getattr(e, "args", ())
    if len(args) == 2 and isinstance(args[0], int) and isinstance(args[1], str):  # termios.error
        return args[0], args[1]
    return None, ""


@dataclass
class _Episode:
    text: str
    first_s: float
    last_log_s: float
    last_seen_s: float
    interval_s: float
    since_log: int = 0
    total: int = 1


class FailureLog:
    """Log each kind of failure at once, then its repeats at growing intervals with their count.

    ``report(kind, text)`` logs ``text`` the first time, when the text changes (a new reason is news),
    and when a kind comes back after ``episode_gap_s`` without it; otherwise it counts, and logs
    "``text`` [repeated N more times in the last T s, M in all over T2 s]" once the interval since the last line
    has passed, doubling the interval from ``first_s`` to ``max_s``. ``clear(kind)`` ends the episode
    and returns it (for a "connected after N failed attempts" line).

    Parameters
    ----------
    logger : logging.Logger
        Where the lines go.
    first_s, max_s : float
        First and longest interval between two lines of one repeated failure, s.
    episode_gap_s : float
        A failure after this long without it is logged at once again, s.
    clock : callable
        Monotonic time in s (tests pass their own).
    """

    def __init__(
        self,
        logger: logging.Logger,
        *,
        first_s: float = REPEAT_LOG_FIRST_S,
        max_s: float = REPEAT_LOG_MAX_S,
        episode_gap_s: float = EPISODE_GAP_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.logger = logger
        self.first_s = first_s
        self.max_s = max_s
        self.episode_gap_s = episode_gap_s
        self.clock = clock
        self._episodes: dict[str, _Episode] = {}

    def report(self, kind: str, text: str, *, level: int = logging.WARNING) -> None:
        now = self.clock()
        ep = self._episodes.get(kind)
        if ep is None or ep.text != text or now - ep.last_seen_s > self.episode_gap_s:
            self._episodes[kind] = _Episode(text, now, now, now, self.first_s)
            self.logger.log(level, "%s", text)
            return
        ep.since_log += 1
        ep.total += 1
        ep.last_seen_s = now
        if now - ep.last_log_s >= ep.interval_s:
            self.logger.log(
                level,
                "%s [repeated %d more times in the last %.0f s, %d in all over %.0f s]",
                text,
                ep.since_log,
                now - ep.last_log_s,
                ep.total,
                now - ep.first_s,
            )
            ep.since_log = 0
            ep.last_log_s = now
            ep.interval_s = min(2.0 * ep.interval_s, self.max_s)

    def clear(self, kind: str) -> _Episode | None:
        return self._episodes.pop(kind, None)

    def active(self, kind: str) -> _Episode | None:
        return self._episodes.get(kind)


@dataclass
class LinkCounters:
    connects: int = 0
    reconnects: int = 0
    disconnects: int = 0
    open_failures: int = 0
    probe_failures: int = 0
    bytes_read: int = 0
    write_failures: int = 0


def _vid_pid_match(vid: int | None, pid: int | None, wanted: dict[tuple[int, int | None], str]) -> bool:
    if vid is None:
        return False
    return any(v == vid and (p is None or p == pid) for v, p in wanted)


def candidate_ports(
    globs: tuple[str, ...] | list[str] = DEFAULT_PORT_GLOBS,
    vid_pids: dict[tuple[int, int | None], str] = KNOWN_VID_PIDS,
) -> list[str]:
    """Ports worth probing, known USB ids first, then glob matches (symlinks resolved, no duplicates)."""
    out: list[str] = []
    try:
        ports = list(list_ports.comports())
    except Exception:  # pyserial scans sysfs; a strange system must not stop the scan
        ports = []
    for p in ports:
        if _vid_pid_match(p.vid, p.pid, vid_pids):
            out.append(p.device)
    for pattern in globs:
        out.extend(sorted(glob.glob(pattern)))
    seen: set[str] = set()
    uniq = []
    for p in out:
        real = os.path.realpath(p)
        if real not in seen and os.path.exists(real):
            seen.add(real)
            uniq.append(p)
    return uniq


class SerialLink:
    """One device's serial port, kept open as long as the service runs.

    Parameters
    ----------
    port : str
        Device path, or ``"auto"`` to find the Arduino (see the module docstring).
    baud : int
        Baud rate (the protocol's default 115200; a pseudo-terminal ignores it).
    stop : threading.Event
        Set to stop waiting and reconnecting.
    read_timeout_s : float
        Longest a :meth:`read` call blocks, s.
    backoff_initial_s, backoff_max_s : float
        Reconnect backoff, doubling from the first to the second, s.
    port_globs : sequence of str
        Extra paths probed by ``--port auto``.
    device_id : str or None
        With ``--port auto``, accept only the device whose hello carries this id.
    probe_timeout_s : float
        How long ``--port auto`` waits for a candidate's hello, s.
    autobaud : bool
        After a wrong-baud drop, reopen at the next of :data:`COMMON_BAUDS`.
    """

    def __init__(
        self,
        port: str,
        *,
        baud: int = DEFAULT_BAUD,
        stop: threading.Event,
        read_timeout_s: float = 0.005,
        backoff_initial_s: float = 0.05,
        backoff_max_s: float = 2.0,
        port_globs: tuple[str, ...] | list[str] = DEFAULT_PORT_GLOBS,
        device_id: str | None = None,
        probe_timeout_s: float = 2.5,
        autobaud: bool = True,
    ) -> None:
        self.port = port
        self.baud = int(baud)
        self.bauds = [self.baud] + ([b for b in COMMON_BAUDS if b != self.baud] if autobaud else [])
        self._baud_i = 0
        self.stop = stop
        self.read_timeout_s = float(read_timeout_s)
        self.backoff_initial_s = float(backoff_initial_s)
        self.backoff_max_s = float(backoff_max_s)
        self.port_globs = tuple(port_globs)
        self.device_id = device_id
        self.probe_timeout_s = float(probe_timeout_s)
        self.counters = LinkCounters()
        self.epoch = 0  # +1 at each successful (re)connection
        self.port_name: str | None = None
        self.last_error = ""
        self._ser: serial.Serial | None = None
        self._pending = b""  # bytes read while probing, handed out by the next read()
        self._probe_error = ""
        self._backoff_s = self.backoff_initial_s
        self._next_attempt = 0.0
        self.failures = FailureLog(log)

    @property
    def connected(self) -> bool:
        return self._ser is not None

    def __enter__(self) -> SerialLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._ser.close()
            except Exception:  # closing a vanished port may fail; it is closed either way
                pass
        self._ser = None

    @property
    def current_baud(self) -> int:
        return self.bauds[self._baud_i % len(self.bauds)]

    def drop(self, reason: str, *, next_baud: bool = False) -> None:
        """Close the port on purpose (wrong baud, stall) and reconnect after the backoff.

        ``next_baud`` reopens at the next rate of :data:`COMMON_BAUDS` (when autobaud is on).
        """
        if next_baud and len(self.bauds) > 1:
            self._baud_i = (self._baud_i + 1) % len(self.bauds)
            log.warning("serial %s: trying %d baud next", self.port_name, self.current_baud)
        if self._ser is not None:
            self.last_error = f"{self.port_name}: {reason}"
            self.failures.report("drop", f"serial {self.last_error}; reconnecting")
            self.counters.disconnects += 1
            self.close()
            self._schedule_retry()

    def _schedule_retry(self) -> None:
        self._next_attempt = time.monotonic() + self._backoff_s
        self._backoff_s = min(self._backoff_s * 2.0, self.backoff_max_s)

    def _open(self, path: str) -> serial.Serial:
        ser = serial.Serial()
        ser.port = path
        ser.baudrate = self.current_baud
        ser.timeout = self.read_timeout_s
        ser.write_timeout = 0.5
        ser.exclusive = True
        ser.open()
        return ser

    def _connect(self) -> bool:
        if time.monotonic() < self._next_attempt:
            return False
        try:
            if self.port == "auto":
                found = self._probe()
                if found is None:
                    self.counters.open_failures += 1
                    self.last_error = self._probe_error
                    self.failures.report("open", f"serial: {self.last_error}")
                    self._schedule_retry()
                    return False
                self._ser, self.port_name, self._pending = found
            else:
                self._ser = self._open(self.port)
                self.port_name = self.port
                self._pending = b""
        except (serial.SerialException, OSError, ValueError) as exc:
            self.counters.open_failures += 1
            self.last_error = f"cannot open {self.port}: {os_reason(exc)}"
            self.failures.report("open", f"serial: {self.last_error}")
            self._schedule_retry()
            return False
        self.counters.connects += 1
        if self.epoch > 0:
            self.counters.reconnects += 1
        self.epoch += 1
        self._backoff_s = self.backoff_initial_s
        self.last_error = ""
        failed = self.failures.clear("open")
        if failed is not None:
            log.info(
                "serial: connected to %s after %d failed attempts over %.1f s",
                self.port_name,
                failed.total,
                time.monotonic() - failed.first_s,
            )
        else:
            # after a loss that was logged, say so at once; while losses are only counted, count these too
            losses = [ep for k in ("lost", "drop") if (ep := self.failures.active(k)) is not None]
            latest = max(losses, key=lambda ep: ep.last_seen_s, default=None)
            if latest is not None and latest.last_log_s == latest.last_seen_s:
                self.failures.clear("connect")
            self.failures.report("connect", f"serial: connected to {self.port_name}", level=logging.INFO)
        return True

    def _probe(self) -> tuple[serial.Serial, str, bytes] | None:
        ports = candidate_ports(self.port_globs)
        if not ports:
            self._probe_error = (
                f"no candidate serial port (no known USB serial device, nothing matches {' '.join(self.port_globs)})"
            )
        else:
            self._probe_error = f"no device answered on {', '.join(ports)}"
        reasons: list[str] = []
        for path in ports:
            if self.stop.is_set():
                return None
            try:
                ser = self._open(path)
            except (serial.SerialException, OSError, ValueError) as exc:
                reasons.append(f"cannot open {path}: {os_reason(exc)}")
                self._probe_error = f"no device answered; {'; '.join(reasons)}"
                continue
            try:
                hello, data = _await_hello(ser, self.probe_timeout_s, self.stop)
            except (serial.SerialException, OSError):
                hello, data = None, b""
            if hello is not None and (self.device_id is None or hello.device_id == self.device_id):
                return ser, path, data
            self.counters.probe_failures += 1
            ser.close()
        return None

    def read(self) -> tuple[bytes, int]:
        """Bytes available now (maybe none) and the host monotonic ns at which they were read.

        Never raises for a port problem: it reconnects (after the backoff) and returns ``b""``.
        """
        if self._ser is None and not self._connect():
            # Not connected: wait a little (bounded) so the caller's loop does not spin.
            self.stop.wait(min(self.read_timeout_s, max(0.0, self._next_attempt - time.monotonic())) or 0.001)
            return b"", time.monotonic_ns()
        if self._pending:
            data, self._pending = self._pending, b""
            self.counters.bytes_read += len(data)
            return data, time.monotonic_ns()
        ser = self._ser
        assert ser is not None
        try:
            data = ser.read(max(1, ser.in_waiting))
            if data and ser.in_waiting:
                data += ser.read(ser.in_waiting)
        except (serial.SerialException, OSError, TypeError) as exc:
            # TypeError: pyserial's read on a port closed under it. All mean the port is gone.
            self.last_error = f"{self.port_name} lost: {os_reason(exc)}"
            self.failures.report("lost", f"serial {self.last_error}")
            self.counters.disconnects += 1
            self.close()
            self._schedule_retry()
            return b"", time.monotonic_ns()
        self.counters.bytes_read += len(data)
        return data, time.monotonic_ns()

    def write(self, line: bytes) -> bool:
        """Send one command line; False (counted) if the port is closed or the write fails."""
        if self._ser is None:
            self.counters.write_failures += 1
            return False
        try:
            self._ser.write(line)
            return True
        except (serial.SerialException, OSError) as exc:
            self.counters.write_failures += 1
            self.last_error = f"write to {self.port_name} failed: {os_reason(exc)}"
            self.failures.report("write", f"serial: {self.last_error}")
            return False


def _await_hello(ser: serial.Serial, timeout_s: float, stop: threading.Event) -> tuple[Hello | None, bytes]:
    """Ask for a hello and wait for it; return it and every byte read meanwhile."""
    ser.write(format_command("HELLO"))
    parser = LineParser(adc="SIM")
    got = bytearray()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop.is_set():
        chunk = ser.read(max(1, ser.in_waiting))
        if not chunk:
            continue
        got += chunk
        res = parser.feed(chunk)
        for _, ev in res.events:
            if isinstance(ev, Hello):
                return ev, bytes(got)
    return None, bytes(got)
