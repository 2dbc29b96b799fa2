"""The serial line protocol between the bedside Arduino and the host (docs/serial-protocol.md).

One module formats and parses every line, and both the acquisition service and the virtual Arduino
use it, so they cannot drift apart; the firmware's C++ framing code
(``services/acquisition/musclemon/acquisition/firmware/musclemon_hx711/musclemon_protocol.h``) is checked against this
parser by ``tests/acquisition/test_firmware.py``.

A frame is ASCII: ``<type>,<field>,...*<CRC>\\n`` where CRC is the CRC-16/XMODEM (polynomial
0x1021, initial value 0, :func:`binascii.crc_hqx`) of the bytes before ``*``, as four upper-case hex
digits. Device → host: ``H`` hello, ``S`` sample, ``A`` command acknowledgement, ``E`` device error;
lines starting with ``#`` are comments. Host → device: ``C`` commands (START, STOP, RATE, TARE,
HELLO).

:class:`LineParser` takes raw bytes as they arrive (any chunking), returns the valid samples as
numpy arrays and everything else as events, and counts every byte it throws away by reason. It
never raises on device input.
"""

from __future__ import annotations

import re
from binascii import crc_hqx
from dataclasses import dataclass, field
from itertools import repeat

import numpy as np

from musclemon.errors import SerialProtocolError

PROTOCOL_VERSION = 1
"""Version carried in the hello line; the host refuses a device speaking another one."""
MAX_LINE_BYTES = 96
"""Longest valid line, terminator included; anything longer is dropped as over-long."""
DEFAULT_BAUD = 115200
DEFAULT_RATE_HZ = 80.0
MAX_RATE_HZ = 1000.0
MIN_RATE_HZ = 1.0
U32 = 1 << 32

ADC_RANGES: dict[str, tuple[int, int]] = {
    "HX711": (-(1 << 23), (1 << 23) - 1),  # 24-bit two's complement
    "ADS1220": (-(1 << 23), (1 << 23) - 1),
    "ADS1256": (-(1 << 23), (1 << 23) - 1),
    "ADS1115": (-(1 << 15), (1 << 15) - 1),
    "SIM": (-(1 << 31), (1 << 31) - 1),
}
"""Counts a device of each ADC type can send; a sample outside its range is dropped as malformed."""

COMMANDS = ("START", "STOP", "RATE", "TARE", "HELLO")
"""Host → device command verbs."""

_ID_RE = re.compile(r"[A-Za-z0-9_.\-]{1,32}")
_FW_RE = re.compile(r"[A-Za-z0-9_.+\-]{1,16}")
_SAMPLE_RE = re.compile(rb"(S,(\d{1,10}),(\d{1,10}),(-?\d{1,10}))\*([0-9A-F]{4})\r?")
# The same, for a whole chunk at once: when every line matches, one C-level findall replaces the loop.
_SAMPLE_LINES_RE = re.compile(rb"^(S,(\d{1,10}),(\d{1,10}),(-?\d{1,10}))\*([0-9A-F]{4})\r?$", re.M)
_FRAME_RE = re.compile(rb"([HAE](?:,[\x20-\x29\x2b-\x7e]*)?)\*([0-9A-F]{4})\r?")
_COMMAND_RE = re.compile(rb"(C,([A-Z]{1,8})(?:,([0-9.]{1,10}))?)(?:\*([0-9A-F]{4}))?\r?")
# Printable ASCII plus TAB and CR: anything else marks a line as non-ASCII (wrong baud, noise).
_NOT_TEXT_RE = re.compile(rb"[^\x20-\x7e\t\r]")


def crc16(data: bytes) -> int:
    """CRC-16/XMODEM (poly 0x1021, init 0) of ``data``: the frame checksum."""
    return crc_hqx(data, 0)


def frame(body: str | bytes) -> bytes:
    """Append ``*CRC`` and the newline to a frame body such as ``b"S,1,2,3"``."""
    b = body.encode("ascii") if isinstance(body, str) else bytes(body)
    if b"*" in b or b"\n" in b:
        raise SerialProtocolError(f"frame body {b!r} contains '*' or a newline")
    out = b"%s*%04X\n" % (b, crc_hqx(b, 0))
    if len(out) > MAX_LINE_BYTES:
        raise SerialProtocolError(f"frame {out!r} is {len(out)} bytes, longer than {MAX_LINE_BYTES}")
    return out


# ---- formatting ----------------------------------------------------------------------------------


def format_sample(seq: int, t_us: int, counts: int) -> bytes:
    """One sample line: sequence number and device time wrap at 2**32, as on the Arduino."""
    b = b"S,%d,%d,%d" % (seq % U32, t_us % U32, counts)
    return b"%s*%04X\n" % (b, crc_hqx(b, 0))


def format_samples(seq: np.ndarray, t_us: np.ndarray, counts: np.ndarray) -> bytes:
    """Many sample lines at once (the virtual Arduino and the benchmark)."""
    out = []
    seqs = (np.asarray(seq) % U32).tolist()
    times = (np.asarray(t_us) % U32).tolist()
    for s, t, c in zip(seqs, times, np.asarray(counts).tolist(), strict=True):
        b = b"S,%d,%d,%d" % (s, t, c)
        out.append(b"%s*%04X\n" % (b, crc_hqx(b, 0)))
    return b"".join(out)


@dataclass(frozen=True)
class Hello:
    """The device's hello line: sent at boot and in answer to ``C,HELLO``."""

    protocol: int
    firmware: str
    adc: str
    rate_hz: float
    device_id: str

    def to_line(self) -> bytes:
        return frame(f"H,{self.protocol},{self.firmware},{self.adc},{_fmt_rate(self.rate_hz)},{self.device_id}")


@dataclass(frozen=True)
class Ack:
    """``A,<verb>,ok|err,<detail>``: the device's answer to a command."""

    verb: str
    ok: bool
    detail: str = ""

    def to_line(self) -> bytes:
        return frame(f"A,{self.verb},{'ok' if self.ok else 'err'},{self.detail}")


@dataclass(frozen=True)
class DeviceError:
    """``E,<code>,<text>``: a problem the device reports (ADC timeout, output overrun, bad command)."""

    code: str
    text: str = ""

    def to_line(self) -> bytes:
        return frame(f"E,{self.code},{self.text}")


@dataclass(frozen=True)
class Command:
    """``C,<VERB>[,<arg>]``: a host → device command."""

    verb: str
    arg: float | None = None

    def to_line(self) -> bytes:
        return format_command(self.verb, self.arg)


def _fmt_rate(rate_hz: float) -> str:
    return f"{rate_hz:g}"


def format_command(verb: str, arg: float | None = None) -> bytes:
    """A command line; ``RATE`` takes the new rate in Hz, the others no argument."""
    v = verb.upper()
    if v not in COMMANDS:
        raise SerialProtocolError(f"unknown command {verb!r} (one of {', '.join(COMMANDS)})")
    if v == "RATE":
        if arg is None or not MIN_RATE_HZ <= float(arg) <= MAX_RATE_HZ:
            raise SerialProtocolError(f"RATE needs a rate from {MIN_RATE_HZ:g} to {MAX_RATE_HZ:g} Hz, got {arg!r}")
        return frame(f"C,RATE,{_fmt_rate(float(arg))}")
    if arg is not None:
        raise SerialProtocolError(f"command {v} takes no argument, got {arg!r}")
    return frame(f"C,{v}")


def parse_command(line: bytes) -> Command:
    """Parse a host → device command line (the device side; the CRC may be omitted by a person typing).

    Raises :class:`SerialProtocolError` naming the line and the reason.
    """
    m = _COMMAND_RE.fullmatch(line.rstrip(b"\n"))
    if m is None:
        raise SerialProtocolError(f"not a command line: {line[:MAX_LINE_BYTES]!r}")
    body, verb, arg, crc = m.groups()
    if crc is not None and crc_hqx(body, 0) != int(crc, 16):
        raise SerialProtocolError(f"command {line!r}: checksum {crc.decode()} does not match {crc_hqx(body, 0):04X}")
    v = verb.decode()
    if v not in COMMANDS:
        raise SerialProtocolError(f"unknown command {v!r} in {line!r}")
    if v == "RATE":
        try:
            rate = float(arg) if arg is not None else float("nan")
        except ValueError:
            rate = float("nan")
        if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
            raise SerialProtocolError(f"RATE {arg!r} is not a rate from {MIN_RATE_HZ:g} to {MAX_RATE_HZ:g} Hz")
        return Command(v, rate)
    if arg is not None:
        raise SerialProtocolError(f"command {v} takes no argument, got {arg!r}")
    return Command(v)


# ---- parsing -------------------------------------------------------------------------------------


@dataclass
class ParseCounters:
    """What the parser threw away, by reason (monotonic; each dropped line counted once)."""

    lines: int = 0
    samples: int = 0
    checksum_errors: int = 0
    malformed_lines: int = 0
    non_ascii_lines: int = 0
    overlong_lines: int = 0
    partial_lines: int = 0
    out_of_range: int = 0
    comments: int = 0
    garbage_bytes: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class ParseResult:
    """Valid samples of one :meth:`LineParser.feed` call, in arrival order, and the other frames.

    ``seq`` and ``t_us`` are the device's 32-bit values (int64 arrays, not yet unwrapped), ``counts``
    the raw ADC counts (int64), all of shape (n_samples,). ``events`` lists :class:`Hello`,
    :class:`Ack` and :class:`DeviceError` with the number of samples that preceded each one in this
    chunk (so a hello between two samples is placed exactly).
    """

    seq: np.ndarray
    t_us: np.ndarray
    counts: np.ndarray
    events: list[tuple[int, Hello | Ack | DeviceError]] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.seq.shape[0])


_EMPTY = np.zeros(0, dtype=np.int64)


class LineParser:
    """Incremental, never-raising parser of the device's byte stream.

    Parameters
    ----------
    adc : str
        ADC type whose count range bounds a valid sample (updated by the hello line).
    max_line_bytes : int
        Lines longer than this (terminator included) are dropped as over-long.

    Notes
    -----
    Fast path: when every line of a chunk is a sample, one multi-line ``findall`` (in C) extracts
    all fields and the CRCs are checked with ``map``; otherwise each line goes through one compiled
    ``fullmatch`` and one C CRC, and anything else is classified and counted. A partial line at
    the start of a connection (the port was opened mid-line) is counted as ``partial_lines``, not
    as an error of the device.
    """

    def __init__(self, *, adc: str = "HX711", max_line_bytes: int = MAX_LINE_BYTES) -> None:
        self.counters = ParseCounters()
        self.max_line_bytes = int(max_line_bytes)
        self._tail = b""
        self._skipping = False  # inside an over-long line: drop up to the next newline
        self._fresh = True  # nothing parsed since (re)connect: a first broken line is partial
        self.set_adc(adc)

    def set_adc(self, adc: str) -> None:
        self.adc = adc
        self._lo, self._hi = ADC_RANGES.get(adc, ADC_RANGES["SIM"])

    def reset(self) -> None:
        """Forget the partial line (call on reconnect): the next first line may be partial."""
        if self._tail:
            self.counters.partial_lines += 1
            self.counters.garbage_bytes += len(self._tail)
        self._tail = b""
        self._skipping = False
        self._fresh = True

    def feed(self, data: bytes) -> ParseResult:
        """Parse ``data`` (any chunk of the stream); keep an unfinished last line for the next call."""
        c = self.counters
        buf = self._tail + data if self._tail else bytes(data)
        lines = buf.split(b"\n")
        tail = lines.pop()
        if self._skipping and lines:
            # The rest of an over-long line, up to its newline.
            c.garbage_bytes += len(lines[0]) + 1
            lines = lines[1:]
            self._skipping = False
        if self._skipping:
            c.garbage_bytes += len(tail)
            tail = b""
        elif len(tail) >= self.max_line_bytes:
            c.overlong_lines += 1
            c.garbage_bytes += len(tail)
            tail = b""
            self._skipping = True
        self._tail = tail

        seq_b: list[bytes] = []
        t_b: list[bytes] = []
        cnt_b: list[bytes] = []
        events: list[tuple[int, Hello | Ack | DeviceError]] = []
        c.lines += len(lines)
        fast = self._all_samples(lines)
        if fast is not None:
            seq_b, t_b, cnt_b = fast
            lines = []
        match = _SAMPLE_RE.fullmatch
        for line in lines:
            m = match(line)
            if m is not None:
                body, s, t, n, crc = m.groups()
                if crc_hqx(body, 0) == int(crc, 16):
                    seq_b.append(s)
                    t_b.append(t)
                    cnt_b.append(n)
                    continue
                c.checksum_errors += 1
                c.garbage_bytes += len(line) + 1
                self._fresh = False
                continue
            ev = self._other(line)
            if ev is not None:
                events.append((len(seq_b), ev))
        if not seq_b:
            return ParseResult(_EMPTY, _EMPTY, _EMPTY, events)
        self._fresh = False
        seq_l = list(map(int, seq_b))
        t_l = list(map(int, t_b))
        cnt_l = list(map(int, cnt_b))
        seq = np.array(seq_l, dtype=np.int64)
        t_us = np.array(t_l, dtype=np.int64)
        counts = np.array(cnt_l, dtype=np.int64)
        if max(seq_l) >= U32 or max(t_l) >= U32 or min(cnt_l) < self._lo or max(cnt_l) > self._hi:
            ok = (seq < U32) & (t_us < U32) & (counts >= self._lo) & (counts <= self._hi)
            bad = np.flatnonzero(~ok)
            c.out_of_range += int(bad.size)
            c.garbage_bytes += int(bad.size) * 24  # approximate: the lines are gone
            if events:
                # Keep each event after the same samples as before.
                kept_before = np.cumsum(ok)
                events = [(int(kept_before[i - 1]) if i > 0 else 0, e) for i, e in events]
            seq, t_us, counts = seq[ok], t_us[ok], counts[ok]
        c.samples += int(seq.size)
        return ParseResult(seq, t_us, counts, events)

    @staticmethod
    def _all_samples(lines: list[bytes]) -> tuple[list[bytes], list[bytes], list[bytes]] | None:
        """Fast path: if every line is a sample with a good checksum, their fields; else None."""
        if len(lines) < 4:
            return None
        found = _SAMPLE_LINES_RE.findall(b"\n".join(lines))
        if len(found) != len(lines):
            return None
        bodies, seq_b, t_b, cnt_b, crcs = zip(*found, strict=True)
        if list(map(crc_hqx, bodies, repeat(0))) != list(map(int, crcs, repeat(16))):
            return None  # a bad checksum somewhere: the per-line loop finds and counts it
        return list(seq_b), list(t_b), list(cnt_b)

    def _other(self, line: bytes) -> Hello | Ack | DeviceError | None:
        """Anything but a valid sample: another frame, a comment, or a counted drop."""
        c = self.counters
        fresh, self._fresh = self._fresh, False
        if len(line) + 1 > self.max_line_bytes:
            c.overlong_lines += 1
            c.garbage_bytes += len(line) + 1
            return None
        if _NOT_TEXT_RE.search(line):
            if fresh:
                c.partial_lines += 1
            else:
                c.non_ascii_lines += 1
            c.garbage_bytes += len(line) + 1
            return None
        stripped = line.rstrip(b"\r")
        if stripped.startswith(b"#"):
            c.comments += 1
            return None
        if stripped == b"":
            c.garbage_bytes += len(line) + 1
            if fresh:  # the port was opened between a line's "\r" and its "\n"
                c.partial_lines += 1
            else:
                c.malformed_lines += 1
            return None
        m = _FRAME_RE.fullmatch(line)
        if m is None:
            if fresh:
                c.partial_lines += 1
            else:
                c.malformed_lines += 1
            c.garbage_bytes += len(line) + 1
            return None
        body, crc = m.groups()
        if crc_hqx(body, 0) != int(crc, 16):
            c.checksum_errors += 1
            c.garbage_bytes += len(line) + 1
            return None
        try:
            ev = _decode_frame(body.decode("ascii"))
        except SerialProtocolError:
            c.malformed_lines += 1
            c.garbage_bytes += len(line) + 1
            return None
        if isinstance(ev, Hello):
            self.set_adc(ev.adc)
        return ev


def _decode_frame(body: str) -> Hello | Ack | DeviceError:
    parts = body.split(",")
    kind = parts[0]
    if kind == "H":
        if len(parts) != 6:
            raise SerialProtocolError(f"hello {body!r} has {len(parts) - 1} fields, expected 5")
        _, proto, fw, adc, rate, dev = parts
        try:
            p = int(proto)
            r = float(rate)
        except ValueError:
            raise SerialProtocolError(f"hello {body!r}: protocol or rate is not a number") from None
        if not (_FW_RE.fullmatch(fw) and _ID_RE.fullmatch(dev) and adc.isalnum()):
            raise SerialProtocolError(f"hello {body!r}: bad firmware, ADC or device id")
        if not MIN_RATE_HZ <= r <= MAX_RATE_HZ:
            raise SerialProtocolError(f"hello {body!r}: rate {r:g} Hz is outside {MIN_RATE_HZ:g}-{MAX_RATE_HZ:g}")
        return Hello(p, fw, adc, r, dev)
    if kind == "A":
        if len(parts) < 3 or parts[2] not in ("ok", "err"):
            raise SerialProtocolError(f"ack {body!r}: expected A,<verb>,ok|err[,detail]")
        return Ack(parts[1], parts[2] == "ok", ",".join(parts[3:]))
    if len(parts) < 2:
        raise SerialProtocolError(f"error frame {body!r}: expected E,<code>[,text]")
    return DeviceError(parts[1], ",".join(parts[2:]))


def parse_line(line: bytes) -> Hello | Ack | DeviceError | tuple[int, int, int]:
    """Parse one complete line strictly (tools and tests): a sample is ``(seq, t_us, counts)``.

    Raises :class:`SerialProtocolError` naming the line and the reason.
    """
    p = LineParser(adc="SIM")
    p._fresh = False
    r = p.feed(bytes(line).rstrip(b"\n") + b"\n")
    if len(r) == 1 and not r.events:
        return int(r.seq[0]), int(r.t_us[0]), int(r.counts[0])
    if len(r) == 0 and len(r.events) == 1:
        return r.events[0][1]
    reasons = [k for k, v in p.counters.as_dict().items() if v and k not in ("lines", "garbage_bytes")]
    raise SerialProtocolError(f"line {bytes(line)[:MAX_LINE_BYTES]!r} rejected: {', '.join(reasons) or 'empty'}")
