"""A virtual Arduino on a real pseudo-terminal, speaking docs/serial-protocol.md.

``musclemon simulate arduino --setup bed.toml [--trial trial.csv] [--rate-hz 80] [--link PATH]``
creates a pseudo-terminal (:func:`os.openpty`), prints its path (and points the symlink ``--link``
at it), and streams the samples of the simulated patient (:mod:`musclemon.simulate.patient`) as
HX711 counts, so ``musclemon acquisition --port PATH`` runs unchanged against it. It answers the
host's commands (START, STOP, RATE, TARE, HELLO) as the firmware does.

:class:`VirtualArduino` is the same device in-process, for tests, the demo and the benchmark. Its
fault injection covers every fault the acquisition must survive: dropped samples, garbage bytes,
partial and over-long lines, non-ASCII bytes, wrong-baud noise, bad checksums, device resets,
stalls, and unplugging (the pty is closed, so the port vanishes) with replugging under the same or
a new name.

Time: the device clock is simulated (``t_us`` advances by 1/rate per sample, optionally with a
drift). ``time_scale`` 1 is real time; larger runs faster than real time; 0 runs as fast as the
reader takes the bytes (the pty's buffer throttles the device, nothing is lost).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import queue
import select
import sys
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path

import numpy as np

from musclemon.bedsetup import BedSetup, load_setup
from musclemon.bus.service import install_stop_handlers
from musclemon.errors import MusclemonError, SerialProtocolError
from musclemon.serial_protocol import (
    DEFAULT_RATE_HZ,
    MAX_RATE_HZ,
    MIN_RATE_HZ,
    PROTOCOL_VERSION,
    U32,
    Ack,
    DeviceError,
    Hello,
    format_samples,
    parse_command,
)

FIRMWARE = "sim-1.0.0"
"""Firmware string of the virtual device; ``sim`` tells the acquisition to mark data as demo."""
DEFAULT_OFFSET_COUNTS = 83000.0
DEFAULT_SCALE_COUNTS_PER_N = 2280.0
TARE_SAMPLES = 16
_BLOCK = 64  # samples generated per block when running faster than real time


class _FallbackPatient:
    """Force of slow elbow curls against the band, used only when the patient simulator is absent."""

    def __init__(self, rate_hz: float, seed: int) -> None:
        self.rate_hz = rate_hz
        self.k = 0
        self.rng = np.random.default_rng(seed)

    def force_n(self, n: int) -> np.ndarray:
        t = (self.k + np.arange(n)) / self.rate_hz
        self.k += n
        # 4 s repetitions, taut for the upper part of the motion only (band slack below θ0).
        phase = np.sin(2 * np.pi * t / 4.0)
        return np.clip(30.0 * phase, 0.0, None) + self.rng.normal(0.0, 0.05, n)


class _PatientSource:
    """ADC counts from musclemon.simulate.patient (its own noise, offset drift and 24-bit clamp), or
    from a trial file / the fallback curl pattern through the load-cell calibration plus ADC noise."""

    def __init__(
        self,
        setup: BedSetup | None,
        rate_hz: float,
        seed: int,
        trial: Path | None,
        *,
        offset_counts: float,
        scale_counts_per_n: float,
        noise_counts: float,
    ) -> None:
        self._trial: np.ndarray | None = None
        self._k = 0
        self._sim = None
        self._fallback: _FallbackPatient | None = None
        self._offset = offset_counts
        self._scale = scale_counts_per_n
        self._noise = noise_counts
        self._rng = np.random.default_rng(seed + 1)
        if trial is not None:
            self._trial = _load_trial_force(trial, rate_hz)
            return
        try:
            from musclemon.simulate.patient import ExercisePlan, PatientSimulator
        except ImportError:
            PatientSimulator = None  # this build has no patient simulator
        if setup is None or setup.loadcell is None or PatientSimulator is None:
            self._fallback = _FallbackPatient(rate_hz, seed)
            return
        self._sim = PatientSimulator(setup, ExercisePlan(), rate_hz=rate_hz, seed=seed)

    def counts(self, n: int) -> np.ndarray:
        """The next ``n`` samples as int64 HX711 counts."""
        if self._sim is not None:
            return np.asarray(self._sim.block(n).adc_counts, dtype=np.int64)
        if self._trial is not None:
            idx = (self._k + np.arange(n)) % self._trial.shape[0]
            self._k += n
            force = self._trial[idx]
        else:
            assert self._fallback is not None
            force = self._fallback.force_n(n)
        c = self._offset + force * self._scale + self._rng.normal(0.0, self._noise, n)
        return np.clip(np.rint(c), -(1 << 23), (1 << 23) - 1).astype(np.int64)


def _load_trial_force(path: Path, rate_hz: float) -> np.ndarray:
    """``t_s,force_N`` columns of a trial CSV (``musclemon simulate trial``), resampled to ``rate_hz``."""
    try:
        with open(path, encoding="utf-8") as f:
            header = f.readline().strip().split(",")
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        raise MusclemonError(f"trial file {str(path)!r} cannot be read: {exc}") from None
    try:
        it, iff = header.index("t_s"), header.index("force_N")
    except ValueError:
        raise MusclemonError(f"trial file {str(path)!r} needs columns t_s and force_N, has {header}") from None
    t, f = data[:, it], data[:, iff]
    if t.shape[0] < 2 or not np.all(np.diff(t) > 0):
        raise MusclemonError(f"trial file {str(path)!r}: t_s must increase and have at least 2 rows")
    grid = np.arange(t[0], t[-1], 1.0 / rate_hz)
    return np.interp(grid, t, f)


class VirtualArduino:
    """An HX711 bedside device on a real pseudo-terminal.

    Parameters
    ----------
    setup : BedSetup or None
        Gives the load-cell calibration used to turn the patient's force into counts (defaults
        83000 counts offset, 2280 counts/N when absent) and drives the patient simulator.
    rate_hz : float
        Sample rate, Hz (the host may change it with RATE).
    seed : int
        Seeds the patient and the ADC noise (deterministic output).
    device_id : str
        Id in the hello line.
    link : str or Path or None
        Symlink pointed at the pty (replaced atomically at each replug).
    time_scale : float
        1 = real time, k = k times faster, 0 = as fast as the reader reads.
    t0_us : int
        Device clock at boot, µs (set near 2**32 to exercise the wrap of ``micros()``).
    drift_ppm : float
        Device clock error, parts per million.
    max_samples : int or None
        Stop streaming after this many samples (then :meth:`wait_done` returns).
    record_write_times : bool
        Keep the host monotonic ns at which each sample line was written (benchmark).
    trial : Path or None
        Play a trial CSV (``t_s,force_N``) in a loop instead of the patient simulator.
    noise_counts : float
        Standard deviation of the ADC noise, counts (trial file and fallback only; the patient
        simulator adds its own load-cell noise).
    autostart : bool
        Stream samples from the start, as the firmware does after its hello line; False waits for a
        ``START`` command.
    """

    def __init__(
        self,
        setup: BedSetup | None = None,
        *,
        rate_hz: float = DEFAULT_RATE_HZ,
        seed: int = 0,
        device_id: str = "virtual-0",
        link: str | Path | None = None,
        time_scale: float = 1.0,
        t0_us: int = 0,
        drift_ppm: float = 0.0,
        max_samples: int | None = None,
        record_write_times: bool = False,
        trial: Path | None = None,
        noise_counts: float = 2.0,
        autostart: bool = True,
    ) -> None:
        if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
            raise MusclemonError(f"rate {rate_hz:g} Hz is outside {MIN_RATE_HZ:g}-{MAX_RATE_HZ:g} Hz")
        self.setup = setup
        self.rate_hz = float(rate_hz)
        self.seed = int(seed)
        self.device_id = device_id
        self.link = Path(link) if link is not None else None
        self.time_scale = float(time_scale)
        self.t0_us = int(t0_us)
        self.drift_ppm = float(drift_ppm)
        self.max_samples = max_samples
        self.record_write_times = record_write_times
        self.noise_counts = float(noise_counts)
        lc = setup.loadcell if setup is not None else None
        self.offset_counts = lc.offset_counts if lc else DEFAULT_OFFSET_COUNTS
        self.scale_counts_per_n = lc.scale_counts_per_n if lc else DEFAULT_SCALE_COUNTS_PER_N
        self._trial_path = trial
        self._source = self._make_source()
        self._rng = np.random.default_rng(self.seed + 2)
        self._actions: queue.Queue[Callable[[], None]] = queue.Queue()
        self._stop = threading.Event()
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self.path: str | None = None
        self.streaming = autostart
        # Device state: sequence and clock restart at a reset.
        self.seq = 0
        self._k = 0  # samples since boot (device clock base)
        self._boot_wall = 0.0
        self._emitted = 0  # samples generated (sent or dropped) since start(), for pacing
        self._pace_start = 0.0
        self._cmd_buf = b""
        self._tare: list[int] | None = None
        # Fault state.
        self.drop_prob = 0.0
        self.garbage_prob = 0.0
        self._drop_next = 0
        self._bad_crc_next = 0
        self._stall_until = 0.0
        self._stalled = False
        self._baud_noise_until = 0.0
        self.lock = threading.Lock()
        # What happened (tests read these).
        self.sent_seq: list[int] = []
        self.sent_counts: list[int] = []
        self.write_ns: dict[int, int] = {}
        self.commands: list[str] = []
        self.counters: dict[str, int] = {
            "samples_sent": 0,
            "samples_dropped": 0,
            "resets": 0,
            "unplugs": 0,
            "garbage_bytes": 0,
            "unread_drops": 0,
        }

    def _make_source(self) -> _PatientSource:
        return _PatientSource(
            self.setup,
            self.rate_hz,
            self.seed,
            self._trial_path,
            offset_counts=self.offset_counts,
            scale_counts_per_n=self.scale_counts_per_n,
            noise_counts=self.noise_counts,
        )

    # ---- lifecycle -------------------------------------------------------------------------------

    def __enter__(self) -> VirtualArduino:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> VirtualArduino:
        self._plug()
        self._boot()
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"virtual-arduino-{self.device_id}")
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        self._unplug_now()
        if self.link is not None:
            with contextlib.suppress(FileNotFoundError):
                if self.link.is_symlink():
                    self.link.unlink()

    def wait_done(self, timeout_s: float) -> bool:
        """Wait until ``max_samples`` have been generated."""
        return self._done.wait(timeout_s)

    @property
    def port(self) -> str:
        """What the host should open: the symlink if any, else the pty path."""
        if self.link is not None:
            return str(self.link)
        assert self.path is not None
        return self.path

    def _plug(self, link: Path | None = None) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no newline translation: a byte pipe like a USB CDC port
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        if link is not None:
            self.link = link
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".new")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            os.symlink(self.path, tmp)
            tmp.replace(self.link)

    def _unplug_now(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    def _boot(self) -> None:
        self.seq = 0
        self._k = 0
        self._write(Hello(PROTOCOL_VERSION, FIRMWARE, "HX711", self.rate_hz, self.device_id).to_line())

    # ---- fault injection (thread-safe; each runs in the device thread) ---------------------------

    def _do(self, fn: Callable[[], None], wait: bool = True) -> None:
        ev = threading.Event()

        def wrapped() -> None:
            try:
                fn()
            finally:
                ev.set()

        self._actions.put(wrapped)
        if wait and self._thread is not None and self._thread.is_alive():
            ev.wait(5)

    def inject_garbage(self, nbytes: int = 64) -> None:
        """Random bytes (newlines included) between two lines."""
        self._do(lambda: self._write(bytes(self._rng.integers(0, 256, nbytes, dtype=np.uint8))))

    def inject_partial_line(self) -> None:
        """Half a sample line, then the next line (as if bytes were lost on the wire)."""
        self._do(lambda: self._write(b"S,12345,99"))

    def inject_overlong_line(self, nbytes: int = 500) -> None:
        """A line far longer than any valid line (a stuck transmitter)."""
        self._do(lambda: self._write(b"S," + b"7" * nbytes + b"\n"))

    def inject_non_ascii(self) -> None:
        """A line with bytes above 0x7F."""
        self._do(lambda: self._write("S,1,2,3\u00e9\u00ff*0000\n".encode("latin-1")))

    def inject_bad_checksum(self, n: int = 1) -> None:
        """The next ``n`` samples go out with a wrong checksum (the host must drop them)."""

        def f() -> None:
            self._bad_crc_next += n

        self._do(f)

    def drop(self, n: int = 1) -> None:
        """The next ``n`` samples are generated but not sent (a gap of ``n``)."""

        def f() -> None:
            self._drop_next += n

        self._do(f)

    def wrong_baud(self, seconds: float) -> None:
        """Send what a wrong baud rate looks like (bytes, no valid line) for ``seconds`` of wall time."""

        def f() -> None:
            self._baud_noise_until = time.monotonic() + seconds

        self._do(f)

    def stall(self, seconds: float) -> None:
        """Send nothing for ``seconds`` of wall time, as a hung firmware: the clock runs on, the sequence not."""

        def f() -> None:
            self._stall_until = time.monotonic() + seconds

        self._do(f)

    def reset(self) -> None:
        """Reboot: hello line, sequence and clock from 0."""

        def f() -> None:
            self.counters["resets"] += 1
            self._boot()

        self._do(f)

    def unplug(self) -> None:
        """Close the pty: the port vanishes (reads on the host fail, the device node goes away)."""

        def f() -> None:
            self.counters["unplugs"] += 1
            self._unplug_now()
            if self.link is not None:
                with contextlib.suppress(FileNotFoundError):
                    self.link.unlink()

        self._do(f)

    def replug(self, link: str | Path | None = None, *, reboot: bool = True) -> None:
        """A new pty (a new /dev/pts name), the symlink moved to it (or a new symlink ``link``)."""

        def f() -> None:
            self._unplug_now()
            self._plug(Path(link) if link is not None else None)
            if reboot:
                self._boot()

        self._do(f)

    # ---- the device loop -------------------------------------------------------------------------

    def _run(self) -> None:
        self._pace_start = time.monotonic()
        self._emitted = 0
        try:
            while not self._stop.is_set():
                while True:
                    try:
                        self._actions.get_nowait()()
                    except queue.Empty:
                        break
                self._read_commands()
                if self._master is None or not self.streaming or self._done.is_set():
                    self._stop.wait(0.005)
                    self._pace_start = time.monotonic()
                    self._emitted = 0
                    continue
                now = time.monotonic()
                if now < self._stall_until:
                    self._stalled = True
                    self._stop.wait(min(0.005, self._stall_until - now))
                    continue
                if self._stalled:
                    self._end_stall(now)
                if now < self._baud_noise_until:
                    self._write(_baud_noise(self._rng, 32))
                    self._stop.wait(0.003)
                    continue
                n = self._due(now)
                if n == 0:
                    self._stop.wait(self._next_due_s(now))
                    continue
                self._emit(n)
        except Exception as exc:  # the device thread must report, not vanish silently
            print(f"virtual arduino {self.device_id}: {exc!r}", file=sys.stderr, flush=True)
            raise

    def _end_stall(self, now: float) -> None:
        """A hung firmware sent nothing; its clock ran on, its sequence did not (no seq gap)."""
        self._stalled = False
        if self.time_scale > 0:
            missed = max(0, int((now - self._pace_start) * self.time_scale * self.rate_hz) - self._emitted)
            self._k += missed
            self._emitted += missed

    def _due(self, now: float) -> int:
        if self.time_scale <= 0:
            n = _BLOCK
        else:
            target = int((now - self._pace_start) * self.time_scale * self.rate_hz) + 1
            n = min(max(0, target - self._emitted), 4 * _BLOCK)
        if self.max_samples is not None:
            left = self.max_samples - self.counters["samples_sent"] - self.counters["samples_dropped"]
            left -= self.counters["unread_drops"]
            if left <= 0:
                self._done.set()
                return 0
            n = min(n, left)
        return n

    def _next_due_s(self, now: float) -> float:
        if self.time_scale <= 0:
            return 0.0
        t_next = self._pace_start + (self._emitted + 1) / (self.rate_hz * self.time_scale)
        return max(0.0, min(0.01, t_next - now))

    def _emit(self, n: int) -> None:
        counts = self._source.counts(n)
        k = self._k + np.arange(n)
        t_us = self.t0_us + np.rint(k * (1e6 / self.rate_hz) * (1.0 + self.drift_ppm * 1e-6)).astype(np.int64)
        seq = self.seq + np.arange(n, dtype=np.int64)
        self.seq += n
        self._k += n
        self._emitted += n
        send = np.ones(n, dtype=bool)
        if self._drop_next:
            m = min(self._drop_next, n)
            send[:m] = False
            self._drop_next -= m
        if self.drop_prob > 0:
            send &= self._rng.random(n) >= self.drop_prob
        seq_s, t_s, c_s = seq[send], t_us[send], counts[send]
        data = format_samples(seq_s, t_s, c_s)
        if self._bad_crc_next and seq_s.size:
            lines = data.split(b"\n")
            m = min(self._bad_crc_next, seq_s.size)
            for i in range(m):
                lines[i] = lines[i][:-4] + (b"0000" if not lines[i].endswith(b"0000") else b"FFFF")
            self._bad_crc_next -= m
            data = b"\n".join(lines)
            send_idx = np.flatnonzero(send)
            send[send_idx[:m]] = False
            seq_s, c_s = seq[send], counts[send]
        if self.garbage_prob > 0 and self._rng.random() < self.garbage_prob * n:
            junk = bytes(self._rng.integers(0, 256, 16, dtype=np.uint8)).replace(b"\n", b"")
            data = junk + b"\n" + data
            self.counters["garbage_bytes"] += len(junk) + 1
        if self._tare is not None:
            self._tare.extend(c_s.tolist())
            if len(self._tare) >= TARE_SAMPLES:
                mean = sum(self._tare[:TARE_SAMPLES]) / TARE_SAMPLES
                self._tare = None
                data += Ack("TARE", True, f"{mean:.1f}").to_line()
        ok = self._write(data)
        with self.lock:
            if ok:
                self.counters["samples_sent"] += int(seq_s.size)
                self.sent_seq.extend((seq_s % U32).tolist())
                self.sent_counts.extend(c_s.tolist())
                if self.record_write_times:
                    t = time.monotonic_ns()
                    for s in seq_s.tolist():
                        self.write_ns[s] = t
            else:
                self.counters["unread_drops"] += int(seq_s.size)
            self.counters["samples_dropped"] += int(n - seq_s.size)

    def _write(self, data: bytes) -> bool:
        """Write all of ``data`` to the pty; False if the port is gone or (in real time) never drains."""
        mv = memoryview(data)
        deadline = time.monotonic() + (0.5 if self.time_scale > 0 else 3600.0)
        while mv:
            fd = self._master
            if fd is None or self._stop.is_set():
                return False
            try:
                k = os.write(fd, mv)
                mv = mv[k:]
            except BlockingIOError:
                if time.monotonic() > deadline:
                    return False
                self._read_commands()
                with contextlib.suppress(OSError, ValueError):
                    select.select([], [fd], [], 0.01)
            except OSError as exc:
                if exc.errno in (errno.EIO, errno.EBADF):
                    return False
                raise
        return True

    def _read_commands(self) -> None:
        fd = self._master
        if fd is None:
            return
        try:
            data = os.read(fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return  # EIO: no host has the port open
        if not data:
            return
        buf = self._cmd_buf + data
        *lines, self._cmd_buf = buf.split(b"\n")
        if len(self._cmd_buf) > 256:
            self._cmd_buf = b""
        for line in lines:
            self._command(line)

    def _command(self, line: bytes) -> None:
        try:
            cmd = parse_command(line)
        except SerialProtocolError as exc:
            self._write(DeviceError("BAD_COMMAND", str(exc)[:40].replace("*", "").replace(",", ";")).to_line())
            return
        self.commands.append(cmd.verb)
        if cmd.verb == "START":
            self.streaming = True
            self._write(Ack("START", True).to_line())
        elif cmd.verb == "STOP":
            self.streaming = False
            self._write(Ack("STOP", True).to_line())
        elif cmd.verb == "HELLO":
            self._write(Hello(PROTOCOL_VERSION, FIRMWARE, "HX711", self.rate_hz, self.device_id).to_line())
        elif cmd.verb == "RATE":
            assert cmd.arg is not None
            # The device clock continues; the sample period changes from here.
            self.t0_us = int(self.t0_us + self._k * 1e6 / self.rate_hz)
            self._k = 0
            self.rate_hz = float(cmd.arg)
            self._source = self._make_source()  # the patient restarts at the new rate
            self._pace_start = time.monotonic()
            self._emitted = 0
            self._write(Ack("RATE", True, f"{self.rate_hz:g}").to_line())
        elif cmd.verb == "TARE":
            self._tare = []


def _baud_noise(rng: np.random.Generator, n: int) -> bytes:
    """What 115200-baud ASCII looks like at a wrong rate: high-bit bytes, framing junk, rare newlines."""
    b = rng.integers(0x80, 0x100, n, dtype=np.uint8)
    b[rng.random(n) < 0.05] = 0x0A
    return bytes(b)


# ---- command line --------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon simulate arduino",
        description="A virtual bedside Arduino (HX711) on a pseudo-terminal, driven by the simulated patient.",
    )
    p.add_argument("--setup", type=Path, required=True, help="the bed's setup TOML (load cell, geometry)")
    p.add_argument("--trial", type=Path, default=None, help="play a trial CSV (t_s,force_N) in a loop instead")
    p.add_argument(
        "--rate-hz", type=float, default=DEFAULT_RATE_HZ, help=f"sample rate, Hz (default {DEFAULT_RATE_HZ:g})"
    )
    p.add_argument("--link", type=Path, default=None, help="symlink to create pointing at the pty (stable name)")
    p.add_argument("--device-id", default=None, help="device id in the hello line (default virtual-<seed>)")
    p.add_argument("--seed", type=int, default=0, help="seed of the patient and the ADC noise (default 0)")
    p.add_argument("--time-scale", type=float, default=1.0, help="1 real time, k k-times faster, 0 as fast as read")
    p.add_argument("--drift-ppm", type=float, default=0.0, help="device clock error, ppm (default 0)")
    p.add_argument("--duration-s", type=float, default=None, help="exit after this much wall time, s")
    p.add_argument("--drop-prob", type=float, default=0.0, help="fault: probability that a sample is not sent")
    p.add_argument("--garbage-prob", type=float, default=0.0, help="fault: probability per sample of garbage bytes")
    p.add_argument("--reset-every-s", type=float, default=None, help="fault: reboot the device every so many s")
    p.add_argument("--stall-every-s", type=float, default=None, help="fault: stall 1 s every so many s")
    p.add_argument("--unplug-every-s", type=float, default=None, help="fault: unplug for 1 s every so many s")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not MIN_RATE_HZ <= args.rate_hz <= MAX_RATE_HZ:
        parser.error(f"--rate-hz {args.rate_hz:g} is outside {MIN_RATE_HZ:g}-{MAX_RATE_HZ:g} Hz")
    for name in ("drop_prob", "garbage_prob"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            parser.error(f"--{name.replace('_', '-')} must be within 0-1, got {getattr(args, name)!r}")
    try:
        setup = load_setup(args.setup)
    except MusclemonError as exc:
        print(f"musclemon simulate arduino: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    install_stop_handlers(stop)
    try:
        dev = VirtualArduino(
            setup,
            rate_hz=args.rate_hz,
            seed=args.seed,
            device_id=args.device_id or f"virtual-{args.seed}",
            link=args.link,
            time_scale=args.time_scale,
            drift_ppm=args.drift_ppm,
            trial=args.trial,
        )
    except MusclemonError as exc:
        print(f"musclemon simulate arduino: {exc}", file=sys.stderr)
        return 2
    dev.drop_prob = args.drop_prob
    dev.garbage_prob = args.garbage_prob
    with dev:
        print(f"virtual arduino ready: port {dev.path} link {dev.link or '-'} device {dev.device_id}", flush=True)
        t0 = time.monotonic()
        schedule = {
            "reset": args.reset_every_s,
            "stall": args.stall_every_s,
            "unplug": args.unplug_every_s,
        }
        nxt = {k: t0 + v for k, v in schedule.items() if v}
        while not stop.wait(0.05):
            now = time.monotonic()
            if args.duration_s is not None and now - t0 >= args.duration_s:
                break
            for kind, due in list(nxt.items()):
                if now >= due:
                    nxt[kind] = now + float(schedule[kind] or 0)
                    if kind == "reset":
                        dev.reset()
                    elif kind == "stall":
                        dev.stall(1.0)
                    else:
                        dev.unplug()
                        stop.wait(1.0)
                        dev.replug()
                        print(f"virtual arduino replugged: port {dev.path}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
