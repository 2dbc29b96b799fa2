"""The bedside firmware built for the real chip and run on an emulated Arduino Uno.

``musclemon simulate uno --setup bed.toml --link PATH`` builds the sketch of
``services/acquisition/musclemon/acquisition/firmware`` for the Uno (ATmega328P, 16 MHz) and the emulator beside it
(``make -C services/acquisition/musclemon/acquisition/firmware``, Debian's avr-gcc, Arduino core and simavr; nothing is
downloaded), then runs the firmware's ELF unchanged under simavr with a modelled HX711 on pins 2
and 3 and UART0 on a pseudo-terminal, so ``musclemon acquisition --port PATH`` talks to the real
firmware binary exactly as to a board.

The HX711's conversions are the simulated patient's force through the setup's load-cell
calibration: the same source as the virtual Arduino (:class:`musclemon.simulate.arduino._PatientSource`,
one force model), one value per conversion at the HX711's rate (10 or 80 Hz, its RATE pin), fed to
the emulator through a pipe. Every conversion the firmware clocks out in full is reported back
(:attr:`EmulatedUno.read_counts`), so a test can compare what the chip produced with what the host
published, value by value.

Because the firmware is the real one, its hello line does not say ``sim``: start the acquisition
with ``--data-mode demo`` (or ``test``) so its data is never marked live.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from musclemon.argtypes import non_negative_float
from musclemon.bedsetup import BedSetup, load_setup
from musclemon.bus.service import install_stop_handlers
from musclemon.errors import MusclemonError
from musclemon.simulate.arduino import (
    DEFAULT_OFFSET_COUNTS,
    DEFAULT_SCALE_COUNTS_PER_N,
    _PatientSource,
)

FIRMWARE_DIR = Path(__file__).resolve().parents[3] / "services/acquisition/musclemon/acquisition/firmware"
"""The sketch, its emulator and their Makefile (a source checkout; nothing of it is installed)."""
DEFAULT_BUILD_DIR = Path(__file__).resolve().parents[3] / "build" / "firmware"
"""Where ``make`` puts the ELF, the HEX and the emulator (git-ignored)."""
F_CPU_HZ = 16_000_000
FLASH_BYTES = 32256
"""The Uno's 32 KiB of flash less the 512-byte optiboot bootloader."""
RAM_BYTES = 2048
HX711_RATES_HZ = (10.0, 80.0)
"""What an HX711 converts at (its RATE pin low or high)."""

# What the build and the emulator need, by the Debian package that provides it.
TOOLCHAIN: dict[str, str] = {
    "avr-g++": "gcc-avr",
    "avr-size": "binutils-avr",
    "/usr/lib/avr/include/avr/io.h": "avr-libc",
    "/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h": "arduino-core-avr",
    "/usr/share/arduino/Arduino.mk": "arduino-mk",
    "/usr/include/simavr/sim_avr.h": "libsimavr-dev",
    "pkg-config": "pkg-config",
    "make": "make",
    "cc": "gcc",
}


class FirmwareBuildError(MusclemonError):
    """The firmware or the emulator could not be built (the message carries make's last lines)."""


def missing_toolchain() -> list[str]:
    """Debian packages missing for the build and the emulator (empty when everything is there)."""
    missing = set()
    for what, pkg in TOOLCHAIN.items():
        found = Path(what).exists() if what.startswith("/") else shutil.which(what) is not None
        if not found:
            missing.add(pkg)
    if not missing and not _libelf_present():
        missing.add("libelf-dev")
    return sorted(missing)


def _libelf_present() -> bool:
    try:
        r = subprocess.run(["pkg-config", "--exists", "libelf"], capture_output=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


@dataclass(frozen=True)
class Build:
    """What ``make`` produced: the firmware's ELF, the emulator, and the firmware's size."""

    elf: Path
    emulator: Path
    flash_bytes: int
    """.text + .data: what is written to flash."""
    ram_static_bytes: int
    """.data + .bss: RAM taken before the stack."""


_build_lock = threading.Lock()


def build(build_dir: Path | None = None, *, timeout_s: float = 600.0) -> Build:
    """Build the firmware and the emulator (``make -C services/acquisition/musclemon/acquisition/firmware``);
    a no-op when they are up to date.

    Raises
    ------
    FirmwareBuildError
        When a package is missing (named) or make fails (its last lines in the message).
    """
    missing = missing_toolchain()
    if missing:
        raise FirmwareBuildError(
            f"cannot build the Uno firmware: missing Debian packages {' '.join(missing)}"
            f" (apt-get install {' '.join(missing)})"
        )
    if not (FIRMWARE_DIR / "Makefile").is_file():
        raise FirmwareBuildError(f"no firmware sources at {FIRMWARE_DIR}: building needs a checkout of musclemon")
    out = Path(build_dir or DEFAULT_BUILD_DIR).resolve()
    with _build_lock:
        try:
            p = subprocess.run(
                ["make", "-s", "-C", str(FIRMWARE_DIR), f"BUILD={out}", "firmware", "emulator"],
                capture_output=True,
                text=True,
                timeout=timeout_s,
            )
        except subprocess.TimeoutExpired:
            raise FirmwareBuildError(f"make -C {FIRMWARE_DIR} took longer than {timeout_s:g} s") from None
    if p.returncode != 0:
        tail = "\n".join((p.stdout + p.stderr).strip().splitlines()[-15:])
        raise FirmwareBuildError(f"make -C {FIRMWARE_DIR} BUILD={out} failed ({p.returncode}):\n{tail}")
    elf = out / "uno" / "musclemon_hx711.elf"
    flash, ram = firmware_size(elf)
    return Build(elf=elf, emulator=out / "uno_hx711_emu", flash_bytes=flash, ram_static_bytes=ram)


def firmware_size(elf: Path) -> tuple[int, int]:
    """(flash bytes, static RAM bytes) of an AVR ELF, from ``avr-size -A``."""
    p = subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True, timeout=30)
    if p.returncode != 0:
        raise FirmwareBuildError(f"avr-size cannot read {elf}: {p.stderr.strip()}")
    sections: dict[str, int] = {}
    for line in p.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sections[parts[0]] = int(parts[1])
    text, data, bss = (sections.get(s, 0) for s in (".text", ".data", ".bss"))
    return text + data, data + bss


def _parse_stats(line: str) -> dict[str, int]:
    out: dict[str, int] = {}
    for item in line.split()[1:]:
        k, _, v = item.partition("=")
        out[k] = int(v)
    return out


class EmulatedUno:
    """The bedside firmware's ELF on an emulated Uno with a modelled HX711, UART0 on a pty.

    Parameters
    ----------
    setup : BedSetup or None
        Its load-cell calibration turns the simulated patient's force into counts (defaults 83000
        counts offset, 2280 counts/N when absent), as for the virtual Arduino.
    link : str or Path or None
        Symlink pointed at the pty (a stable port name for ``musclemon acquisition --port``).
    seed : int
        Seeds the patient and the load-cell noise.
    hx711_rate_hz : float
        Conversion rate of the modelled HX711, Hz: 10 or 80 (its RATE pin). Any other value models
        a faster ADC on the same two wires, for measuring the firmware's limits.
    speed : float
        Emulated seconds per wall second: 1 real time, 0 as fast as the host machine allows.
    trial : Path or None
        Play a trial CSV (``t_s,force_N``) in a loop instead of the patient simulator.
    build_dir : Path or None
        Where to build (default ``build/firmware`` of the checkout).
    elf : Path or None
        Run this firmware ELF instead of the one built here (the emulator is still built).
    keep_reads : bool
        Keep every conversion read (:attr:`read_counts`); a long soak may only want the counters.
    """

    def __init__(
        self,
        setup: BedSetup | None = None,
        *,
        link: str | Path | None = None,
        seed: int = 0,
        hx711_rate_hz: float = 80.0,
        speed: float = 1.0,
        trial: Path | None = None,
        build_dir: Path | None = None,
        elf: Path | None = None,
        keep_reads: bool = True,
    ) -> None:
        if not 1.0 <= hx711_rate_hz <= 100_000.0:
            raise MusclemonError(f"HX711 rate {hx711_rate_hz:g} Hz is outside 1-100000 Hz")
        if speed < 0:
            raise MusclemonError(f"speed {speed:g} must be ≥ 0")
        lc = setup.loadcell if setup is not None else None
        self._source = _PatientSource(
            setup,
            hx711_rate_hz,
            seed,
            trial,
            offset_counts=lc.offset_counts if lc else DEFAULT_OFFSET_COUNTS,
            scale_counts_per_n=lc.scale_counts_per_n if lc else DEFAULT_SCALE_COUNTS_PER_N,
            noise_counts=2.0,
        )
        self.link = Path(link) if link is not None else None
        self.hx711_rate_hz = float(hx711_rate_hz)
        self.speed = float(speed)
        self.build_dir = build_dir
        self._elf_override = Path(elf) if elf is not None else None
        self.keep_reads = keep_reads
        self.build_info: Build | None = None
        self.path: str | None = None
        self.read_conversions: list[int] = []
        """Index of each conversion the firmware clocked out, in order."""
        self.read_counts: list[int] = []
        """Its value, counts: what the modelled HX711 handed to the firmware."""
        self.reads = 0
        self.boot_reads: list[int] = [0]
        """For each boot of the firmware (power-up, then each :meth:`reset`), the number of
        conversions read before it: sample ``seq`` of boot ``b`` is read ``boot_reads[b] + seq``."""
        self.stats: dict[str, int] = {}
        """The emulator's last stats line (cycles, conversions, loop maxima, UART bytes, RAM)."""
        self._stats_seen = threading.Event()
        self._stats_n = 0
        self._ready = threading.Event()
        self._proc: subprocess.Popen[bytes] | None = None
        self._ctl_w: int | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self.stderr_lines: list[str] = []

    # ---- lifecycle -------------------------------------------------------------------------------

    def __enter__(self) -> EmulatedUno:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def port(self) -> str:
        """What the host should open: the symlink if any, else the pty path."""
        if self.link is not None:
            return str(self.link)
        assert self.path is not None
        return self.path

    @property
    def elf(self) -> Path:
        assert self.build_info is not None
        return self._elf_override or self.build_info.elf

    def start(self, timeout_s: float = 30.0) -> EmulatedUno:
        """Build what is missing, start the emulator, and wait for its pty."""
        self.build_info = build(self.build_dir)
        ctl_r, ctl_w = os.pipe()
        cmd = [
            str(self.build_info.emulator),
            "--hx711-rate-hz",
            f"{self.hx711_rate_hz:g}",
            "--speed",
            f"{self.speed:g}",
            "--control-fd",
            str(ctl_r),
        ]
        if self.link is not None:
            cmd += ["--link", str(self.link)]
        cmd.append(str(self.elf))
        try:
            self._proc = subprocess.Popen(
                cmd,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                pass_fds=(ctl_r,),
                start_new_session=True,
            )
        finally:
            os.close(ctl_r)
        self._ctl_w = ctl_w
        for target, name in ((self._feed, "counts"), (self._read_events, "events"), (self._read_stderr, "stderr")):
            t = threading.Thread(target=target, daemon=True, name=f"emulated-uno-{name}")
            t.start()
            self._threads.append(t)
        if not self._ready.wait(timeout_s):
            self.close()
            raise MusclemonError(f"the emulated Uno did not start within {timeout_s:g} s: {self.stderr_tail()}")
        return self

    def close(self, timeout_s: float = 10.0) -> dict[str, int]:
        """Stop the emulator (its last stats line is kept in :attr:`stats`) and return the stats."""
        self._stop.set()
        proc = self._proc
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(MusclemonError):  # it may exit on its own meanwhile
                self._control("quit")
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        if self._ctl_w is not None:
            with contextlib.suppress(OSError):
                os.close(self._ctl_w)
            self._ctl_w = None
        for t in self._threads:
            t.join(5)
        if proc is not None and proc.stdin is not None:
            with contextlib.suppress(OSError):
                proc.stdin.close()
        return dict(self.stats)

    @property
    def returncode(self) -> int | None:
        return None if self._proc is None else self._proc.poll()

    def stderr_tail(self, n: int = 10) -> str:
        return " | ".join(self.stderr_lines[-n:]) or "(nothing on stderr)"

    # ---- control ---------------------------------------------------------------------------------

    def _control(self, line: str) -> None:
        if self._ctl_w is None:
            raise MusclemonError("the emulated Uno is not running")
        try:
            os.write(self._ctl_w, line.encode("ascii") + b"\n")
        except BrokenPipeError:
            raise MusclemonError(f"the emulated Uno has exited ({self.stderr_tail()})") from None

    def stuck(self, seconds: float) -> None:
        """The HX711 stops converting (DOUT never falls) for ``seconds`` of emulated time."""
        self._control(f"stuck {seconds * 1e3:.3f}")

    def reset(self) -> None:
        """Pull the AVR's reset line: the firmware starts over (hello, sequence from 0)."""
        self._control("reset")

    def boot_counts(self, boot: int, seq: list[int], timeout_s: float = 10.0) -> list[int]:
        """The counts the HX711 handed to the firmware for samples ``seq`` of boot ``boot`` (0: power-up,
        then one per :meth:`reset`), as :attr:`read_counts` records them.

        The emulator reports its reads on a pipe of its own, which on a loaded machine runs behind the
        serial line: this waits up to ``timeout_s`` for the reads of every sample of ``seq`` (a host that
        already has a sample compares it with its read, not with a read still on its way).

        Raises
        ------
        MusclemonError
            The reads were not reported within ``timeout_s``, or reads are not kept (``keep_reads``).
        """
        if not self.keep_reads:
            raise MusclemonError("this emulated Uno does not keep its reads (keep_reads=False)")
        need = max(seq, default=-1) + 1
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                if len(self.boot_reads) > boot and len(self.read_counts) >= self.boot_reads[boot] + need:
                    base = self.boot_reads[boot]
                    return [self.read_counts[base + s] for s in seq]
                have = (len(self.boot_reads) - 1, len(self.read_counts))
            if time.monotonic() > deadline:
                raise MusclemonError(
                    f"the emulated Uno reported {have[1]} reads over {have[0]} resets within {timeout_s:g} s,"
                    f" not the {need} of boot {boot}"
                )
            time.sleep(0.01)

    def request_stats(self, timeout_s: float = 5.0, *, new_window: bool = True) -> dict[str, int]:
        """A fresh stats line from the emulator; ``new_window`` starts a new window for its
        ``window_*`` figures (loop maxima, bytes sent) after this line."""
        with self._lock:
            n = self._stats_n
        self._control("stats" if new_window else "peek")
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self._stats_n > n:
                    return dict(self.stats)
            time.sleep(0.01)
        raise MusclemonError(f"the emulated Uno gave no stats within {timeout_s:g} s ({self.stderr_tail()})")

    # ---- threads ---------------------------------------------------------------------------------

    def _feed(self) -> None:
        """Conversion values into the emulator's stdin; the pipe's buffer paces us."""
        proc = self._proc
        assert proc is not None and proc.stdin is not None
        try:
            while not self._stop.is_set():
                block = self._source.counts(256)
                proc.stdin.write(block.astype("<i4").tobytes())
                proc.stdin.flush()
        except (BrokenPipeError, ValueError, OSError):
            pass  # the emulator has exited

    def _read_events(self) -> None:
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        for raw in proc.stdout:
            line = raw.decode("ascii", "replace").rstrip("\n")
            if line.startswith("R "):
                _, conv, counts, _cycle = line.split()
                with self._lock:
                    self.reads += 1
                    if self.keep_reads:
                        self.read_conversions.append(int(conv))
                        self.read_counts.append(int(counts))
            elif line.startswith("B "):
                with self._lock:
                    self.boot_reads.append(self.reads)
            elif line.startswith("stats "):
                with self._lock:
                    self.stats = _parse_stats(line)
                    self._stats_n += 1
            elif line.startswith("ready "):
                self.path = line.split()[1]
                self._ready.set()

    def _read_stderr(self) -> None:
        proc = self._proc
        assert proc is not None and proc.stderr is not None
        for raw in proc.stderr:
            self.stderr_lines.append(raw.decode("utf-8", "replace").rstrip("\n"))
            del self.stderr_lines[:-200]


def timing_figures(stats: dict[str, int]) -> dict[str, float]:
    """The emulator's cycle counts as times and the serial line's occupancy.

    ``line_occupancy`` is the transmitted bytes' share of the window on a real 8N1 line at the
    rate the firmware set (10 bits of (UBRR + 1) × 8 cycles with U2X); simavr 1.6 paces its UART
    with a whole number of microseconds per 11-bit word (it counts a parity bit), so
    ``line_occupancy_simavr`` is the share inside the emulator, a little higher.
    """
    cyc_us = 1e6 / F_CPU_HZ
    window_s = stats["window_cycles"] / F_CPU_HZ
    byte_cycles = stats["uart_byte_cycles"]
    baud = F_CPU_HZ * 10 / byte_cycles if byte_cycles else 0.0
    simavr_byte_us = 1e6 // (baud // 11) if baud else 0.0
    tx = stats["window_uart_tx_bytes"]
    return {
        "window_s": window_s,
        "loop_busy_max_us": stats["window_loop_busy_max_cycles"] * cyc_us,
        "loop_period_max_us": stats["window_loop_period_max_cycles"] * cyc_us,
        "sample_loop_busy_max_us": stats["window_sample_loop_busy_max_cycles"] * cyc_us,
        "uart_baud": baud,
        "tx_bytes_per_s": tx / window_s if window_s else 0.0,
        "line_occupancy": tx * byte_cycles / stats["window_cycles"] if stats["window_cycles"] else 0.0,
        "line_occupancy_simavr": tx * simavr_byte_us * 1e-6 / window_s if window_s else 0.0,
        "ram_used_max_bytes": float(stats["ram_used_max_bytes"]),
    }


# ---- command line --------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon simulate uno",
        description="The bedside firmware, built for the Uno, on an emulated Uno (simavr) with a modelled HX711 fed"
        " by the simulated patient; UART0 on a pseudo-terminal.",
    )
    p.add_argument("--setup", type=Path, required=True, help="the bed's setup TOML (load cell, geometry)")
    p.add_argument("--link", type=Path, default=None, help="symlink to create pointing at the pty (stable name)")
    p.add_argument("--seed", type=int, default=0, help="seed of the patient and the load-cell noise (default 0)")
    p.add_argument(
        "--hx711-rate-hz",
        type=float,
        default=80.0,
        help="the HX711's conversion rate, Hz: 10 or 80 (its RATE pin; default 80)",
    )
    p.add_argument(
        "--speed", type=non_negative_float, default=1.0, help="emulated s per wall s: 1 real time, 0 flat out"
    )
    p.add_argument("--trial", type=Path, default=None, help="play a trial CSV (t_s,force_N) in a loop instead")
    p.add_argument("--duration-s", type=float, default=None, help="exit after this much wall time, s")
    p.add_argument("--build-dir", type=Path, default=None, help=f"build folder (default {DEFAULT_BUILD_DIR})")
    p.add_argument("--elf", type=Path, default=None, help="run this firmware ELF instead of the one built here")
    p.add_argument(
        "--any-adc-rate",
        action="store_true",
        help="allow --hx711-rate-hz other than 10 or 80 (a faster ADC on the same wires, for timing limits)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.hx711_rate_hz not in HX711_RATES_HZ and not args.any_adc_rate:
        parser.error(f"--hx711-rate-hz must be 10 or 80 (an HX711's RATE pin), got {args.hx711_rate_hz:g}")
    try:
        setup = load_setup(args.setup)
    except MusclemonError as exc:
        print(f"musclemon simulate uno: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    install_stop_handlers(stop)
    uno = EmulatedUno(
        setup,
        link=args.link,
        seed=args.seed,
        hx711_rate_hz=args.hx711_rate_hz,
        speed=args.speed,
        trial=args.trial,
        build_dir=args.build_dir,
        elf=args.elf,
        keep_reads=False,
    )
    try:
        uno.start()
    except MusclemonError as exc:
        print(f"musclemon simulate uno: {exc}", file=sys.stderr)
        return 2
    b = uno.build_info
    assert b is not None
    print(
        f"emulated uno ready: port {uno.path} link {uno.link or '-'} firmware {uno.elf}"
        f" (flash {b.flash_bytes} of {FLASH_BYTES} B, RAM {b.ram_static_bytes} of {RAM_BYTES} B before the stack)",
        flush=True,
    )
    print(
        "note: this is the real firmware, its hello does not say 'sim': run the acquisition with --data-mode demo",
        file=sys.stderr,
        flush=True,
    )
    t0 = time.monotonic()
    try:
        while not stop.wait(0.1):
            if uno.returncode is not None:
                print(
                    f"musclemon simulate uno: the emulator exited with {uno.returncode}: {uno.stderr_tail()}",
                    file=sys.stderr,
                )
                return 1
            if args.duration_s is not None and time.monotonic() - t0 >= args.duration_s:
                break
    finally:
        stats = uno.close()
    print(
        "emulated uno stats: "
        + json.dumps({**stats, **{k: round(v, 3) for k, v in timing_figures(stats).items()}} if stats else {}),
        flush=True,
    )
    return 0


__all__ = ["Build", "EmulatedUno", "FirmwareBuildError", "build", "firmware_size", "main", "missing_toolchain"]

if __name__ == "__main__":
    raise SystemExit(main())
