"""From parsed serial samples to publishable samples: sequence unwrapping, gaps, resets, flags, newtons.

The device's sequence number and ``micros()`` clock are 32-bit and wrap (after 49.7 days at 1 kHz and
after 71.6 minutes respectively); this module unwraps both to int64 within a *device session*. A
session ends when the device restarts its sequence (a reset: the sequence goes backwards to a small
number) or a different device appears on the port. Each session gets a new ``device_session`` number
(+1), and its first sample carries ``RAW_FLAG_DEVICE_RESET`` and ``RAW_FLAG_CLOCK_STEP``
(docs/adr/0040-serial-protocol.md).

Within a session: a forward jump of the sequence is a gap (missing samples counted, next sample
flagged ``RAW_FLAG_GAP_BEFORE``); a short backward step (at most DUPLICATE_WINDOW, to a number not
below RESET_SEQ_LIMIT), or a repeated number, is a sample out of order and is dropped (counted
``seq_errors``), so no sample is ever published twice. Right after a (re)connection or a hello line
(:meth:`SequenceTracker.expect_reset`) any backward step is a reset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from musclemon.bedsetup import LoadCellCalibration
from musclemon.messages import musclemon_pb2 as pb
from musclemon.serial_protocol import ADC_RANGES, U32

_HALF = 1 << 31
RESET_SEQ_LIMIT = 64
"""A backward step of the sequence to a number below this is a device reset (the firmware restarts
at 0, and a few samples may be lost while the host notices)."""
DUPLICATE_WINDOW = 64
"""A backward step of at most this many numbers (to a number not below RESET_SEQ_LIMIT) is a stale or
repeated sample and is dropped; a longer one is a reset (the device rebooted while the host was away
and has counted past RESET_SEQ_LIMIT)."""


@dataclass
class Processed:
    """Samples ready to publish, each array of shape (n,)."""

    seq: np.ndarray  # uint64-valued int64: unwrapped device sequence number
    t_device_ns: np.ndarray  # int64, unwrapped device time
    counts: np.ndarray  # int64 raw ADC counts
    flags: np.ndarray  # uint32 RawFlag bits
    session: int

    def __len__(self) -> int:
        return int(self.seq.shape[0])


@dataclass
class StreamCounters:
    gaps: int = 0
    missing_samples: int = 0
    resets: int = 0
    seq_errors: int = 0
    time_errors: int = 0
    saturated: int = 0


class SequenceTracker:
    """Unwraps sequence numbers and device times of one port, detecting gaps and resets.

    Parameters
    ----------
    first_session : int
        ``device_session`` of the first session; each reset adds 1.
    """

    def __init__(self, *, first_session: int) -> None:
        self.session = int(first_session)
        self.counters = StreamCounters()
        self._started = False
        self._last_seq32: int | None = None
        self._seq_epoch = 0
        self._last_t32: int | None = None
        self._t_epoch = 0
        self._pending_flags = int(pb.RAW_FLAG_DEVICE_RESET | pb.RAW_FLAG_CLOCK_STEP)
        self._maybe_reset = False

    def expect_reset(self) -> None:
        """The next sample follows a (re)connection or a hello: if it goes backwards, it is a reset."""
        self._maybe_reset = True

    @property
    def last_seq(self) -> int | None:
        """Unwrapped sequence number of the last accepted sample, or None."""
        if self._last_seq32 is None:
            return None
        return self._seq_epoch * U32 + self._last_seq32

    def new_session(self) -> None:
        """Start a new device session (reset, or another device on the port)."""
        if self._started:
            self.session += 1
            self.counters.resets += 1
        self._last_seq32 = None
        self._seq_epoch = 0
        self._last_t32 = None
        self._t_epoch = 0
        self._pending_flags = int(pb.RAW_FLAG_DEVICE_RESET | pb.RAW_FLAG_CLOCK_STEP)

    def process(self, seq32: np.ndarray, t_us32: np.ndarray, counts: np.ndarray) -> list[Processed]:
        """Split a chunk of parsed samples into session runs with unwrapped numbers and flags.

        Returns one :class:`Processed` per session touched (usually one; two around a reset).
        """
        out: list[Processed] = []
        seq32 = np.asarray(seq32, dtype=np.int64)
        t_us32 = np.asarray(t_us32, dtype=np.int64)
        counts = np.asarray(counts, dtype=np.int64)
        start = 0
        n = seq32.shape[0]
        while start < n:
            run, next_start = self._run(seq32[start:], t_us32[start:], counts[start:])
            if run is not None and len(run):
                out.append(run)
            start += next_start
        return out

    def _run(self, seq32: np.ndarray, t32: np.ndarray, counts: np.ndarray) -> tuple[Processed | None, int]:
        """Process samples up to (not including) the first reset; return (run, samples consumed)."""
        prev = self._last_seq32
        if prev is None:
            d = np.empty(seq32.shape[0], dtype=np.int64)
            d[0] = 1
            d[1:] = np.diff(seq32)
        else:
            d = np.diff(seq32, prepend=prev)
        d = np.where(d < -_HALF, d + U32, d)  # a wrap of the 32-bit counter is a step forward
        back = d <= 0
        is_reset = back & ((seq32 < RESET_SEQ_LIMIT) | (d < -DUPLICATE_WINDOW))
        if self._maybe_reset:
            # after a reconnect or a hello, a step back of the sequence or of the device clock is a reboot:
            # the clock restarts at boot even when more samples were lost than the device had sent before
            clock_back = False
            if prev is not None and self._last_t32 is not None:
                dt0 = int(t32[0]) - self._last_t32
                clock_back = -_HALF <= dt0 < 0  # (a step below -2**31 µs is micros() wrapping forward)
            is_reset[0] |= bool(back[0]) or clock_back
            self._maybe_reset = False
        reset_at = np.flatnonzero(is_reset)
        end = int(reset_at[0]) if reset_at.size else seq32.shape[0]
        if end == 0:
            self.new_session()
            return None, 0
        seq32, t32, counts, d = seq32[:end], t32[:end], counts[:end], d[:end]
        # Out-of-order / repeated samples (not resets): drop. Recompute steps against kept samples.
        keep = d > 0
        if not keep.all():
            self.counters.seq_errors += int((~keep).sum())
            seq32, t32, counts = seq32[keep], t32[keep], counts[keep]
            if seq32.shape[0] == 0:
                return None, end
            d = np.diff(seq32, prepend=seq32[0] - 1 if prev is None else prev)
            d = np.where(d < -_HALF, d + U32, d)
            good = d > 0  # drops may expose another backward step: keep only increasing ones
            if not good.all():
                self.counters.seq_errors += int((~good).sum())
                seq32, t32, counts, d = seq32[good], t32[good], counts[good], d[good]
                if seq32.shape[0] == 0:
                    return None, end
        m = seq32.shape[0]
        flags = np.zeros(m, dtype=np.uint32)
        flags[0] |= self._pending_flags
        self._pending_flags = 0
        gap = d > 1
        if gap.any():
            self.counters.gaps += int(gap.sum())
            self.counters.missing_samples += int((d[gap] - 1).sum())
            flags[gap] |= pb.RAW_FLAG_GAP_BEFORE
        # Unwrap the sequence: the epoch grows at every 32-bit wrap.
        seq_steps = np.cumsum(d)
        base = (self._seq_epoch * U32 + prev) if prev is not None else int(seq32[0]) - 1
        seq64 = base + seq_steps
        # Unwrap device time: micros() wraps every 2**32 µs.
        prev_t = self._last_t32
        dt = np.diff(t32, prepend=t32[0] if prev_t is None else prev_t)
        dt = np.where(dt < -_HALF, dt + U32, dt)
        if (dt < 0).any():
            # Device time went backwards without a reset: keep the sample, flag the clock step.
            self.counters.time_errors += int((dt < 0).sum())
            flags[dt < 0] |= pb.RAW_FLAG_CLOCK_STEP
            dt = np.maximum(dt, 0)
        t_base = (self._t_epoch * U32 + prev_t) if prev_t is not None else int(t32[0])
        t64_us = t_base + np.cumsum(dt)
        self._last_seq32 = int(seq32[-1])
        self._seq_epoch = int(seq64[-1]) // U32
        self._last_t32 = int(t32[-1])
        self._t_epoch = int(t64_us[-1]) // U32
        self._started = True
        return Processed(seq64, t64_us * 1000, counts, flags, self.session), end


def convert_counts(
    counts: np.ndarray, flags: np.ndarray, loadcell: LoadCellCalibration | None, *, adc: str = "HX711"
) -> tuple[np.ndarray, np.ndarray]:
    """Raw counts → band force in newtons with the bed's load-cell calibration.

    Parameters
    ----------
    counts : (n,) int64 ndarray
        Raw ADC counts.
    flags : (n,) uint32 ndarray
        RawFlag bits so far; a copy with UNCALIBRATED / SATURATED added is returned.
    loadcell : LoadCellCalibration or None
        ``force_n = (counts − offset_counts) / scale_counts_per_N``; None gives NaN forces flagged
        ``RAW_FLAG_UNCALIBRATED``.
    adc : str
        The ADC type of the hello line; its rails (``ADC_RANGES``) mark ``RAW_FLAG_SATURATED``.

    Returns
    -------
    force_n : (n,) float64 ndarray
    flags : (n,) uint32 ndarray
    """
    flags = np.array(flags, dtype=np.uint32, copy=True)
    lo, hi = ADC_RANGES.get(adc, ADC_RANGES["SIM"])
    sat = (counts <= lo) | (counts >= hi)
    flags[sat] |= pb.RAW_FLAG_SATURATED
    if loadcell is None:
        flags |= pb.RAW_FLAG_UNCALIBRATED
        return np.full(counts.shape, np.nan), flags
    return np.asarray(loadcell.counts_to_newton(counts.astype(np.float64)), dtype=np.float64), flags
