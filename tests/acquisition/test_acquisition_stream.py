"""Sequence/time unwrapping, gap and reset detection, clock mapping and the counts → newton step."""

from __future__ import annotations

import numpy as np
import pytest

from musclemon.acquisition.clock import ClockMapper
from musclemon.acquisition.stream import SequenceTracker, convert_counts
from musclemon.bedsetup import LoadCellCalibration
from musclemon.messages import musclemon_pb2 as pb
from musclemon.serial_protocol import U32

RESET = pb.RAW_FLAG_DEVICE_RESET
GAP = pb.RAW_FLAG_GAP_BEFORE
STEP = pb.RAW_FLAG_CLOCK_STEP


def _proc(tr, seq, t=None, counts=None):
    seq = np.asarray(seq, dtype=np.int64)
    t = np.asarray(t if t is not None else seq * 12500, dtype=np.int64)
    counts = np.asarray(counts if counts is not None else np.zeros_like(seq))
    return tr.process(seq, t, counts)


def test_first_sample_starts_a_session_and_is_flagged():
    tr = SequenceTracker(first_session=100)
    (run,) = _proc(tr, [5, 6, 7])
    assert run.session == 100 and run.seq.tolist() == [5, 6, 7]
    assert run.flags[0] == RESET | STEP and run.flags[1:].tolist() == [0, 0]
    assert run.t_device_ns.tolist() == [62_500_000, 75_000_000, 87_500_000]


def test_gap_is_counted_and_flagged():
    tr = SequenceTracker(first_session=1)
    _proc(tr, [0, 1, 2])
    (run,) = _proc(tr, [5, 6, 9])
    assert run.seq.tolist() == [5, 6, 9]
    assert run.flags.tolist() == [GAP, 0, GAP]
    assert tr.counters.gaps == 2 and tr.counters.missing_samples == 4


def test_reset_mid_chunk_splits_into_two_sessions():
    tr = SequenceTracker(first_session=7)
    _proc(tr, [100, 101])
    runs = _proc(tr, [102, 103, 0, 1, 2])
    assert [r.session for r in runs] == [7, 8]
    assert runs[0].seq.tolist() == [102, 103] and runs[1].seq.tolist() == [0, 1, 2]
    assert runs[1].flags[0] == RESET | STEP
    assert tr.counters.resets == 1


def test_duplicates_and_stale_samples_are_dropped_never_published_twice():
    tr = SequenceTracker(first_session=1)
    _proc(tr, [1000, 1001, 1002])
    (run,) = _proc(tr, [1002, 1001, 1003, 1003, 1004])
    assert run.seq.tolist() == [1003, 1004]
    assert tr.counters.seq_errors == 3 and tr.counters.resets == 0


def test_a_long_step_back_is_a_reset_even_past_the_small_numbers():
    tr = SequenceTracker(first_session=1)
    _proc(tr, [5000, 5001])
    runs = _proc(tr, [150, 151])  # rebooted while the host was away; counted past 64 meanwhile
    assert [r.session for r in runs] == [2] and runs[0].seq.tolist() == [150, 151]
    assert tr.counters.resets == 1 and tr.counters.seq_errors == 0


def test_after_a_reconnect_any_step_back_is_a_reset():
    tr = SequenceTracker(first_session=1)
    _proc(tr, [100, 101])
    tr.expect_reset()
    (run,) = _proc(tr, [90, 91])
    assert run.session == 2 and run.flags[0] & RESET
    tr.expect_reset()  # a hello, then the device simply continues: no reset
    (run,) = _proc(tr, [92])
    assert run.session == 2 and tr.counters.resets == 1


def test_after_a_reconnect_a_clock_that_went_back_is_a_reset_even_if_the_sequence_did_not():
    tr = SequenceTracker(first_session=1)
    _proc(tr, [40, 41], [40 * 12500, 41 * 12500])
    tr.expect_reset()  # the port came back; the device rebooted and sent 60 samples nobody read
    (run,) = _proc(tr, [60, 61], [60 * 1000, 61 * 1000])  # seq forward, clock far behind
    assert run.session == 2 and run.flags[0] & RESET and tr.counters.resets == 1
    assert tr.counters.gaps == 0, "a reboot is a new session, not a gap in the old one"
    tr.expect_reset()  # a hello, the device simply continues (clock forward): no reset
    (run,) = _proc(tr, [62], [62 * 1000])
    assert run.session == 2 and tr.counters.resets == 1


def test_32_bit_wrap_of_sequence_and_clock_is_unwrapped():
    tr = SequenceTracker(first_session=1)
    seq = [U32 - 2, U32 - 1, 0, 1]
    t = [U32 - 20000, U32 - 7500, 5000, 17500]  # micros() wraps between the 2nd and 3rd sample
    (run,) = _proc(tr, seq, t)
    assert run.seq.tolist() == [U32 - 2, U32 - 1, U32, U32 + 1]
    assert np.diff(run.t_device_ns).tolist() == [12_500_000] * 3
    assert tr.counters.resets == 0 and tr.counters.gaps == 0
    (run2,) = _proc(tr, [2], [30000])
    assert run2.seq.tolist() == [U32 + 2] and run2.t_device_ns[0] == (U32 + 30000) * 1000


def test_clock_mapping_tracks_offset_and_drift_and_stays_monotonic_and_causal():
    rng = np.random.default_rng(3)
    rate, drift, off = 80.0, 150e-6, 7.0e9
    n = int(rate * 180)
    t_dev = (np.arange(n) * 1e9 / rate).astype(np.int64)
    arrival = (t_dev * (1 + drift) + off + 2e5 + rng.exponential(3e6, n)).astype(np.int64)
    c = ClockMapper()
    out = []
    for i in range(0, n, 4):  # lines arrive in chunks of 4; the chunk's read time is the arrival
        out.append(c.map(t_dev[i : i + 4], int(arrival[i : i + 4].max())))
    host = np.concatenate(out)
    assert np.all(np.diff(host) > 0)
    chunk_arrival = np.repeat(arrival.reshape(-1, 4).max(axis=1), 4)
    assert np.all(host <= chunk_arrival)
    # Chunked reads blur the envelope by about a millisecond: the drift comes out within 25 ppm.
    assert c.drift * 1e6 == pytest.approx(150, abs=25)
    true = t_dev * (1 + drift) + off
    late = slice(n // 2, None)
    assert np.max(np.abs(host[late] - true[late])) < 3.0e6  # within 3 ms after the first 90 s


def test_clock_restart_forgets_the_old_device():
    c = ClockMapper()
    a = c.map(np.array([0, 12_500_000]), 5_000_000_000)
    c.restart()
    b = c.map(np.array([0]), 5_100_000_000)
    assert b[0] > 0 and c.step_pending
    assert a[-1] <= 5_000_000_000


def test_clock_clamps_a_time_compressed_device():
    c = ClockMapper(window_s=0.1)
    t_dev = (np.arange(4000) * 12_500_000).astype(np.int64)  # 50 s of device time ...
    arrival = 1_000_000_000 + (np.arange(4000) * 125_000).astype(np.int64)  # ... in 0.5 s of host time
    host = np.concatenate([c.map(t_dev[i : i + 10], int(arrival[i + 9])) for i in range(0, 4000, 10)])
    assert np.all(np.diff(host) > 0) and np.all(host <= np.repeat(arrival[9::10], 10))
    assert c.drift_clamped > 0 and abs(c.drift) <= 0.02 + 1e-12


def test_convert_counts_uses_the_calibration_and_flags_saturation():
    lc = LoadCellCalibration(offset_counts=1000.0, scale_counts_per_n=100.0)
    counts = np.array([1000, 3000, (1 << 23) - 1])
    f, flags = convert_counts(counts, np.zeros(3, dtype=np.uint32), lc)
    assert f[:2].tolist() == [0.0, 20.0]
    assert flags.tolist() == [0, 0, pb.RAW_FLAG_SATURATED]


def test_convert_counts_without_calibration_is_nan_and_flagged():
    flags_in = np.array([GAP, 0], dtype=np.uint32)
    f, flags = convert_counts(np.array([1, 2]), flags_in, None)
    assert np.isnan(f).all()
    assert flags.tolist() == [GAP | pb.RAW_FLAG_UNCALIBRATED, pb.RAW_FLAG_UNCALIBRATED]
    assert flags_in.tolist() == [GAP, 0]  # input not mutated
