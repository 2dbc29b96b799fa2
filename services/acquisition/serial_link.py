"""The serial port: open with pyserial, read, reconnect with backoff, find the Arduino with ``--port auto``.

A lost port (unplugged: reads fail or the device node vanishes) never ends the service: the link
closes it, counts a disconnect, and tries again after a backoff that doubles from
``backoff_initial_s`` to ``backoff_max_s``. With ``port="auto"`` every attempt scans again, so the
device is found under a new name too: first USB serial ports whose VID:PID is a known Arduino / USB
serial bridge, then every port matching the globs; a candidate is accepted when it answers
``C,HELLO`` with a valid hello line (and the expected device id, if one is given).
"""

from __future__ import annotations

import glob
import logging
import os
import threading
import time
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
        self._backoff_s = self.backoff_initial_s
        self._next_attempt = 0.0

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
            log.warning("serial %s: %s; reconnecting", self.port_name, reason)
            self.last_error = reason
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
                    self.last_error = "no device answered on any candidate port"
                    self._schedule_retry()
                    return False
                self._ser, self.port_name, self._pending = found
            else:
                self._ser = self._open(self.port)
                self.port_name = self.port
                self._pending = b""
        except (serial.SerialException, OSError, ValueError) as exc:
            self.counters.open_failures += 1
            self.last_error = f"cannot open {self.port}: {exc}"
            self._schedule_retry()
            return False
        self.counters.connects += 1
        if self.epoch > 0:
            self.counters.reconnects += 1
        self.epoch += 1
        self._backoff_s = self.backoff_initial_s
        self.last_error = ""
        log.info("serial: connected to %s", self.port_name)
        return True

    def _probe(self) -> tuple[serial.Serial, str, bytes] | None:
        for path in candidate_ports(self.port_globs):
            if self.stop.is_set():
                return None
            try:
                ser = self._open(path)
            except (serial.SerialException, OSError, ValueError):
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
            log.warning("serial %s lost: %s", self.port_name, exc)
            self.last_error = f"{self.port_name} lost: {exc}"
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
            self.last_error = f"write to {self.port_name} failed: {exc}"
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
