"""The live EJAEM: exact angles, causal derivatives, batching, and one flag for every kind of bad input."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from musclemon.bedsetup import load_setup, parse_setup
from musclemon.ejaem.band import BandModel
from musclemon.ejaem.derivative import filter_weights, frequency_response, local_quadratic, noise_gain
from musclemon.ejaem.geometry import band_length_m
from musclemon.ejaem.kernel import INITIAL_STATE, EjaemState
from musclemon.ejaem.stacked import process_many
from musclemon.ejaem.stream import (
    FORCE_OUT_OF_RANGE,
    GAP_BEFORE,
    INVALID_INPUT,
    SLACK,
    TIME_INVALID,
    WARMUP,
    EjaemResult,
    EjaemStream,
)
from musclemon.errors import ModelError, SetupError
from musclemon.messages.musclemon_pb2 import EstimateFlag

from helpers.paths import REPO

EXAMPLE = REPO / "examples" / "bed.toml"
RATE = 100.0
DT_NS = 10_000_000


@pytest.fixture(scope="module")
def setup():
    return load_setup(EXAMPLE)


def _force_for(setup, theta_rad):
    return BandModel.from_setup(setup).force_n(band_length_m(theta_rad, setup.geometry))


def _run(stream, force, *, t_ns=None, seq=None, gap=None, batch=None):
    n = len(force)
    t_ns = np.arange(n, dtype=np.int64) * DT_NS if t_ns is None else t_ns
    seq = np.arange(n, dtype=np.uint64) if seq is None else seq
    if batch is None:
        return stream.process(seq, t_ns, force, gap)
    parts = []
    for i in range(0, n, batch):
        g = None if gap is None else gap[i : i + batch]
        parts.append(stream.process(seq[i : i + batch], t_ns[i : i + batch], force[i : i + batch], g))
    return EjaemResult.concatenate(parts)


def _assert_same_bits(got: EjaemResult, want: EjaemResult, where: str) -> None:
    """Every field equal value for value and bit for bit (the sign of a zero too); NaN where NaN."""
    for f in dataclasses.fields(EjaemResult):
        x, y = getattr(got, f.name), getattr(want, f.name)
        assert x.dtype == y.dtype and x.shape == y.shape, f"{where}: {f.name} {x.dtype}{x.shape} vs {y.dtype}{y.shape}"
        if x.dtype.kind == "f":  # a NaN's sign bit is not a value (numpy's SIMD and scalar loops differ)
            nan = np.isnan(y)
            assert np.array_equal(np.isnan(x), nan), f"{where}: {f.name} NaN at other samples"
            x, y = x[~nan], y[~nan]
        assert x.tobytes() == y.tobytes(), f"{where}: {f.name} differs"


def _assert_same_state(a: EjaemState, b: EjaemState, where: str) -> None:
    assert a.hist_t_ns.tobytes() == b.hist_t_ns.tobytes(), f"{where}: history times"
    assert a.hist_theta_rad.tobytes() == b.hist_theta_rad.tobytes(), f"{where}: history angles"
    assert a[2:] == b[2:], f"{where}: {a[2:]} vs {b[2:]}"


def test_flag_values_are_the_contract():
    assert (SLACK, FORCE_OUT_OF_RANGE, GAP_BEFORE, TIME_INVALID, WARMUP, INVALID_INPUT) == (
        EstimateFlag.ESTIMATE_FLAG_SLACK,
        EstimateFlag.ESTIMATE_FLAG_FORCE_OUT_OF_RANGE,
        EstimateFlag.ESTIMATE_FLAG_GAP_BEFORE,
        EstimateFlag.ESTIMATE_FLAG_TIME_INVALID,
        EstimateFlag.ESTIMATE_FLAG_WARMUP,
        EstimateFlag.ESTIMATE_FLAG_INVALID_INPUT,
    )


def test_quadratic_motion_is_reproduced_exactly(setup):
    # θ(t) quadratic in time while taut: the local quadratic fit is exact, so ω and α are too.
    t = np.arange(300) / RATE
    theta = np.radians(50.0) + 0.3 * t - 0.05 * t**2  # 50° → 76°, all taut and in range
    res = _run(EjaemStream(setup, nominal_rate_hz=RATE), _force_for(setup, theta))
    np.testing.assert_allclose(res.theta_rad, theta, rtol=0, atol=1e-12)
    warm = res.has(WARMUP)
    assert warm[:20].all() and not warm[20:].any()  # a 21-sample window: 0.2 s at 100 Hz
    np.testing.assert_allclose(res.omega_rad_s[20:], 0.3 - 0.1 * t[20:], rtol=0, atol=1e-8)
    np.testing.assert_allclose(res.alpha_rad_s2[20:], -0.1, rtol=0, atol=1e-6)
    assert np.isnan(res.omega_rad_s[0]) and np.isnan(res.alpha_rad_s2[:2]).all()
    assert (res.flags[20:] == 0).all()


def test_jittered_timestamps_use_the_actual_times(setup):
    rng = np.random.default_rng(5)
    t_ns = np.arange(300, dtype=np.int64) * DT_NS + rng.integers(-2_000_000, 2_000_000, 300)  # ±2 ms
    t = t_ns * 1e-9
    theta = np.radians(60.0) + 0.5 * t - 0.1 * t**2
    res = _run(EjaemStream(setup, nominal_rate_hz=RATE), _force_for(setup, theta), t_ns=t_ns)
    np.testing.assert_allclose(res.omega_rad_s[20:], 0.5 - 0.2 * t[20:], rtol=0, atol=1e-7)


def test_local_quadratic_matches_polyfit():
    rng = np.random.default_rng(1)
    t_ns = np.cumsum(rng.integers(8_000_000, 12_000_000, 60)).astype(np.int64)
    y = np.sin(3e-9 * t_ns)
    out = np.arange(60)
    d1, d2, count = local_quadratic(t_ns, y, out, np.zeros(60, int), out, np.arange(-20, 1), 0.2)
    for i in (5, 30, 59):
        lo = max(0, i - 20)
        p = np.polyfit((t_ns[lo : i + 1] - t_ns[i]) * 1e-9, y[lo : i + 1], 2)
        assert d1[i] == pytest.approx(p[1], rel=1e-9)
        assert d2[i] == pytest.approx(2 * p[0], rel=1e-7)
    assert count[:3].tolist() == [1, 2, 3] and np.isnan(d1[0]) and np.isnan(d2[1])


def test_differentiator_lag_and_noise_gain_as_documented():
    # docs/ejaem.md states these for the default 21-sample window at 100 Hz.
    live = np.arange(-20, 1)
    g_omega, g_alpha = noise_gain(live, RATE)
    assert g_omega == pytest.approx(13.8, abs=0.1)
    assert g_alpha == pytest.approx(134.0, abs=1.0)
    for f_hz, g_doc, delay_ms in ((0.25, 1.010, 0.7), (0.5, 1.037, 2.8), (1.0, 1.135, 9.8), (2.0, 1.390, 26.5)):
        gain, delay = frequency_response(live, RATE, f_hz)
        assert gain == pytest.approx(g_doc, abs=1e-3) and delay * 1e3 == pytest.approx(delay_ms, abs=0.1)
    centred = np.arange(-10, 11)
    assert noise_gain(centred, RATE)[0] == pytest.approx(3.6, abs=0.01)
    assert frequency_response(centred, RATE, 1.0)[0] == pytest.approx(0.957, abs=1e-3)
    assert frequency_response(centred, RATE, 2.0)[1] == pytest.approx(0.0, abs=1e-12)
    h1, _ = filter_weights(live, RATE)
    assert h1.sum() == pytest.approx(0.0, abs=1e-9)


def test_batches_of_any_size_equal_one_call(setup):
    n = 1500
    t = np.arange(n) / RATE
    theta = np.radians(70.0 + 45.0 * np.sin(2 * math.pi * 0.25 * t))  # dips below θ0: slack periods
    force = _force_for(setup, theta) + np.random.default_rng(0).normal(0, 0.03, n)
    force[300] = np.nan
    force[301] = -3.0
    force[900] = 80.0
    t_ns = np.arange(n, dtype=np.int64) * DT_NS
    t_ns[500] = t_ns[499]  # repeated time
    t_ns[700:] += 5 * DT_NS  # a time gap
    seq = np.arange(n, dtype=np.uint64)
    seq[1100:] += 3  # lost samples
    gap = np.zeros(n, bool)
    gap[1300] = True
    one = EjaemStream(setup, nominal_rate_hz=RATE)
    whole = _run(one, force, t_ns=t_ns, seq=seq, gap=gap)
    assert whole.has(SLACK).any() and whole.has(TIME_INVALID).any() and whole.has(INVALID_INPUT).any()
    for batch in (1, 7, 10, 64):
        stream = EjaemStream(setup, nominal_rate_hz=RATE)
        parts = _run(stream, force, t_ns=t_ns, seq=seq, gap=gap, batch=batch)
        _assert_same_bits(parts, whole, f"batch {batch}")
        _assert_same_state(stream.state, one.state, f"batch {batch}")  # replay can go on from either


def test_one_batch_yields_every_flag(setup):
    stream = EjaemStream(setup, nominal_rate_hz=RATE)
    warm = _force_for(setup, np.radians(np.linspace(60, 62, 40)))
    first = stream.process(np.arange(40, dtype=np.uint64), np.arange(40, dtype=np.int64) * DT_NS, warm)
    assert first.has(WARMUP)[:20].all() and not first.has(WARMUP)[20:].any()
    force = np.array([15.0, 0.0, -0.2, np.nan, np.inf, -3.0, 50.0, 500.0, 15.0, 15.1, 15.2, 15.3])
    seq = np.arange(40, 52, dtype=np.uint64)
    seq[9:] += 5  # samples lost before index 9
    t_ns = (np.arange(40, 52) * DT_NS).astype(np.int64)
    t_ns[8] = t_ns[7]  # repeated device time
    res = stream.process(seq, t_ns, force)
    fl = res.flags
    assert fl.dtype == np.uint32
    assert fl[0] == 0
    assert fl[1] & SLACK and fl[2] & SLACK  # zero and slightly negative: a slack band, not bad input
    assert not fl[2] & INVALID_INPUT
    assert all(fl[i] & INVALID_INPUT for i in (3, 4, 5, 7))  # NaN, inf, −3 N, a length no angle reaches
    assert fl[6] & FORCE_OUT_OF_RANGE and not fl[6] & INVALID_INPUT
    assert fl[7] & FORCE_OUT_OF_RANGE
    assert fl[8] & TIME_INVALID
    assert fl[9] & GAP_BEFORE and fl[9] & WARMUP
    # Values: slack is the θ0 clamp, invalid input is NaN everywhere, a time fault keeps its angle.
    assert res.theta_rad[1] == res.theta_rad[2] == pytest.approx(stream.theta0_rad)
    assert res.band_length_m[1] == pytest.approx(setup.geometry.l0_m)
    for i in (3, 4, 5, 7):
        assert np.isnan([res.theta_rad[i], res.omega_rad_s[i], res.band_length_m[i], res.rope_force_n[i]]).all()
    assert np.isfinite(res.theta_rad[8]) and np.isnan(res.omega_rad_s[8])
    assert res.rope_force_n[2] == 0.0  # slightly negative reads as a slack band: no tension
    assert math.degrees(res.theta_rad[6]) > 121.0  # beyond calibration: tangent continuation, flagged
    assert np.isnan(res.omega_rad_s[9])  # derivatives restart after the gap


def test_gap_flag_from_acquisition_restarts_derivatives(setup):
    stream = EjaemStream(setup, nominal_rate_hz=RATE)
    force = _force_for(setup, np.radians(np.linspace(60, 80, 100)))
    gap = np.zeros(100, bool)
    gap[50] = True
    res = _run(stream, force, gap=gap)
    assert res.has(GAP_BEFORE).nonzero()[0].tolist() == [50]
    assert res.has(WARMUP)[50:70].all() and not res.has(WARMUP)[70:].any()
    assert np.isnan(res.omega_rad_s[50])


def test_long_time_step_is_a_gap(setup):
    stream = EjaemStream(setup, nominal_rate_hz=RATE)
    t_ns = np.arange(60, dtype=np.int64) * DT_NS
    t_ns[30:] += 2 * DT_NS  # 30 ms step: 3 periods > 2.5
    res = _run(stream, _force_for(setup, np.radians(np.full(60, 70.0))), t_ns=t_ns)
    assert res.has(GAP_BEFORE).nonzero()[0].tolist() == [30]


def test_out_of_order_time_is_flagged_and_skipped(setup):
    stream = EjaemStream(setup, nominal_rate_hz=RATE)
    theta = np.radians(50.0) + 0.3 * np.arange(80) / RATE
    t_ns = np.arange(80, dtype=np.int64) * DT_NS
    t_ns[40] = t_ns[35]  # from the past
    res = _run(stream, _force_for(setup, theta), t_ns=t_ns)
    assert res.has(TIME_INVALID).nonzero()[0].tolist() == [40]
    ok = np.arange(80) >= 21
    ok[40] = False
    np.testing.assert_allclose(res.omega_rad_s[ok], 0.3, atol=1e-8)  # the window just leaves it out


def test_slack_and_taut_are_never_mixed_in_a_window(setup):
    t = np.arange(400) / RATE
    theta = np.radians(30.0) + 0.6 * t  # crosses θ0 = 38.2° at t ≈ 0.24 s, then constant 0.6 rad/s
    res = _run(EjaemStream(setup, nominal_rate_hz=RATE), _force_for(setup, theta))
    slack = res.has(SLACK)
    first_taut = int(np.argmax(~slack))
    assert slack[:first_taut].all() and not slack[first_taut:].any()
    assert res.omega_rad_s[25:first_taut].tolist() == [0.0] * (first_taut - 25)  # the clamp does not move
    assert res.has(WARMUP)[first_taut : first_taut + 20].all()
    np.testing.assert_allclose(res.omega_rad_s[first_taut + 2 :], 0.6, atol=1e-8)


def test_rope_power_and_band_rate_follow_the_paper_convention(setup):
    t = np.arange(600) / RATE
    theta = np.radians(80.0 + 30.0 * np.sin(2 * math.pi * 0.5 * t))
    res = _run(EjaemStream(setup, nominal_rate_hz=RATE), _force_for(setup, theta))
    ok = ~res.has(WARMUP)
    numeric = np.gradient(res.band_length_m, t)  # dL/dt, up to the differentiator's ~4 % gain at 0.5 Hz
    np.testing.assert_allclose(res.band_rate_m_s[ok][5:-5], numeric[ok][5:-5], rtol=0.06, atol=0.02)
    g = setup.geometry
    chain = g.l1_m * (g.s1_m * np.sin(res.theta_rad) - g.h_m * np.cos(res.theta_rad)) / res.band_length_m
    np.testing.assert_allclose(res.band_rate_m_s[ok], chain[ok] * res.omega_rad_s[ok], rtol=1e-12)
    flexing = ok & (res.omega_rad_s > 0.05)
    extending = ok & (res.omega_rad_s < -0.05)
    assert (res.band_rate_m_s[flexing] > 0).all() and (res.rope_power_w[flexing] < 0).all()  # stretching
    assert (res.rope_power_w[extending] > 0).all()  # the band pulls the hand back
    np.testing.assert_allclose(res.rope_power_w, -res.rope_force_n * res.band_rate_m_s)


def test_reset_starts_over(setup):
    force = _force_for(setup, np.radians(np.linspace(60, 90, 120)))
    stream = EjaemStream(setup, nominal_rate_hz=RATE)
    a = _run(stream, force)
    stream.reset()
    b = _run(stream, force)  # same seq and times again: fine after a reset
    for f in dataclasses.fields(EjaemResult):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name))
    c = _run(stream, force)  # without a reset: in the past, until 21 in a row make it a clock step
    assert c.has(TIME_INVALID)[:20].all() and not c.has(TIME_INVALID)[20:].any()


def test_inputs_are_not_mutated_and_output_is_deterministic(setup):
    force = _force_for(setup, np.radians(np.linspace(40, 100, 200)))
    force[10] = np.nan
    before = force.copy()
    t_ns = np.arange(200, dtype=np.int64) * DT_NS
    a = _run(EjaemStream(setup, nominal_rate_hz=RATE), force, t_ns=t_ns, batch=10)
    b = _run(EjaemStream(setup, nominal_rate_hz=RATE), force, t_ns=t_ns, batch=10)
    np.testing.assert_array_equal(force, before)
    np.testing.assert_array_equal(a.omega_rad_s, b.omega_rad_s)


def test_malformed_batches_and_options_raise(setup):
    stream = EjaemStream(setup, nominal_rate_hz=RATE)
    with pytest.raises(ModelError, match=r"equal length: seq \(2,\), t_device_ns \(3,\)"):
        stream.process(np.arange(2), np.arange(3), np.ones(3))
    with pytest.raises(ModelError, match=r"gap_before has shape \(2,\)"):
        stream.process(np.arange(3), np.arange(3), np.ones(3), np.zeros(2, bool))
    with pytest.raises(ModelError, match="nominal_rate_hz must be a positive rate, got 0"):
        EjaemStream(setup, nominal_rate_hz=0)
    with pytest.raises(ModelError, match=r"1-D and of equal length: seq \(\)"):
        stream.process(1, 2, 3.0)
    with pytest.raises(ModelError, match="must be numeric arrays"):
        stream.process(np.arange(2), np.arange(2), ["a", "b"])
    with pytest.raises(ModelError, match="window_s"):
        EjaemStream(setup, nominal_rate_hz=RATE, window_s=-1.0)
    empty = stream.process(np.array([], np.uint64), np.array([], np.int64), np.array([]))
    assert len(empty) == 0


def test_unobservable_setup_is_refused(setup):
    g = dataclasses.replace(setup.geometry, l0_m=0.6)
    with pytest.raises(SetupError, match="taut at every angle"):
        EjaemStream(dataclasses.replace(setup, geometry=g), nominal_rate_hz=RATE)


@settings(max_examples=25, deadline=None)
@given(
    cuts=st.lists(st.integers(1, 399), max_size=12),
    faults=st.lists(
        st.tuples(st.integers(0, 399), st.sampled_from(["nan", "neg", "big", "dup", "back", "skip", "gap", "reset"])),
        max_size=8,
    ),
)
def test_any_batching_of_any_faulty_stream_is_identical(cuts, faults):
    setup = load_setup(EXAMPLE)
    n = 400
    t = np.arange(n) / RATE
    force = _force_for(setup, np.radians(65.0 + 40.0 * np.sin(2 * math.pi * 0.4 * t)))
    t_ns = np.arange(n, dtype=np.int64) * DT_NS
    seq = np.arange(n, dtype=np.uint64)
    gap = np.zeros(n, bool)
    for i, kind in faults:
        if kind == "nan":
            force[i] = np.nan
        elif kind == "neg":
            force[i] = -2.0
        elif kind == "big":
            force[i] = 60.0
        elif kind == "dup" and i > 0:
            t_ns[i] = t_ns[i - 1]
        elif kind == "back" and i > 5:
            t_ns[i] = t_ns[i - 5]
        elif kind == "skip":
            seq[i:] += 2
        elif kind == "gap":
            gap[i] = True
        elif kind == "reset":  # device restarted: seq and clock start again, acquisition flags it
            seq[i:] -= seq[i]
            t_ns[i:] -= t_ns[i]
            gap[i] = True
    whole = EjaemStream(setup, nominal_rate_hz=RATE).process(seq, t_ns, force, gap)
    stream = EjaemStream(setup, nominal_rate_hz=RATE)
    bounds = [0, *sorted(set(cuts)), n]
    parts = [stream.process(seq[a:b], t_ns[a:b], force[a:b], gap[a:b]) for a, b in itertools.pairwise(bounds) if b > a]
    _assert_same_bits(EjaemResult.concatenate(parts), whole, f"cuts {bounds}")
    assert np.isnan(whole.theta_rad[whole.has(INVALID_INPUT)]).all()


def test_warm_up_takes_omega_from_a_line_then_the_quadratic(setup):
    # For θ quadratic in time a least-squares line over k samples has the slope at the window's centre.
    t = np.arange(60) / RATE
    theta = np.radians(50.0) + 0.3 * t + 0.5 * t**2
    res = _run(EjaemStream(setup, nominal_rate_hz=RATE), _force_for(setup, theta))
    for i in (1, 4, 10):  # windows of 2, 5 and 11 samples: a line
        centre = t[i] - i / (2 * RATE)
        assert res.omega_rad_s[i] == pytest.approx(0.3 + 1.0 * centre, abs=1e-9)
    for i in (11, 15, 30):  # 12 samples and more: the quadratic, exact at the newest sample
        assert res.omega_rad_s[i] == pytest.approx(0.3 + 1.0 * t[i], abs=1e-8)
    assert res.has(WARMUP)[:20].all()


def test_device_reset_with_the_gap_flag_restarts_time_and_seq(setup):
    # After a device reset both seq and the device clock start again near 0; acquisition flags it.
    force = _force_for(setup, np.radians(np.linspace(60, 90, 200)))
    seq = np.concatenate([np.arange(100), np.arange(100)]).astype(np.uint64)
    t_ns = np.concatenate([np.arange(100), np.arange(100)]).astype(np.int64) * DT_NS
    gap = np.zeros(200, bool)
    gap[100] = True
    res = _run(EjaemStream(setup, nominal_rate_hz=RATE), force, t_ns=t_ns, seq=seq, gap=gap)
    assert not res.has(TIME_INVALID).any()
    assert res.has(GAP_BEFORE).nonzero()[0].tolist() == [100]
    assert res.has(WARMUP)[100:120].all() and not res.has(WARMUP)[120:].any()
    assert np.isfinite(res.omega_rad_s[101:]).all()
    for batch in (1, 10, 64):
        again = _run(EjaemStream(setup, nominal_rate_hz=RATE), force, t_ns=t_ns, seq=seq, gap=gap, batch=batch)
        np.testing.assert_array_equal(again.omega_rad_s, res.omega_rad_s)
    # Without the flag: refused as in the past until 21 in a row say the clock stepped back, then accepted.
    blind = _run(EjaemStream(setup, nominal_rate_hz=RATE), force, t_ns=t_ns, seq=seq)
    assert blind.has(TIME_INVALID)[100:120].all() and not blind.has(TIME_INVALID)[120:].any()
    assert blind.has(GAP_BEFORE).nonzero()[0].tolist() == [120]
    for batch in (1, 7, 64):
        again = _run(EjaemStream(setup, nominal_rate_hz=RATE), force, t_ns=t_ns, seq=seq, batch=batch)
        np.testing.assert_array_equal(again.flags, blind.flags)
        np.testing.assert_array_equal(again.omega_rad_s, blind.omega_rad_s)


def test_the_state_is_a_value_a_stream_can_resume_from(setup):
    # The kernel takes a state and returns the next one; it never changes the one it was given, so a
    # saved state replays the rest of the stream exactly (a checkpoint), even into another stream.
    force = _force_for(setup, np.radians(np.linspace(45, 95, 300)))
    force[[40, 41, 150]] = [np.nan, 0.0, -3.0]
    t_ns = np.arange(300, dtype=np.int64) * DT_NS
    t_ns[200] = t_ns[190]
    stream = EjaemStream(setup, nominal_rate_hz=RATE)
    assert stream.state is INITIAL_STATE
    head = _run(stream, force[:120], t_ns=t_ns[:120])
    saved = stream.state
    frozen = (saved.hist_t_ns.copy(), saved.hist_theta_rad.copy(), saved[2:])
    assert len(saved.hist_t_ns) == stream.n_window - 1 and saved.seg_count > stream.n_window
    assert saved.last_t_ns == int(t_ns[119]) and saved.last_seq == 119 and not saved.pending_restart
    tail = _run(stream, force[120:], t_ns=t_ns[120:], seq=np.arange(120, 300, dtype=np.uint64), batch=10)
    assert np.array_equal(saved.hist_t_ns, frozen[0]) and np.array_equal(saved.hist_theta_rad, frozen[1])
    assert saved[2:] == frozen[2]
    other = EjaemStream(setup, nominal_rate_hz=RATE)
    other.state = saved
    again = _run(other, force[120:], t_ns=t_ns[120:], seq=np.arange(120, 300, dtype=np.uint64), batch=33)
    _assert_same_bits(again, tail, "resumed from the saved state")
    whole = _run(EjaemStream(setup, nominal_rate_hz=RATE), force, t_ns=t_ns)
    _assert_same_bits(EjaemResult.concatenate([head, tail]), whole, "in two runs")
    assert tail.has(TIME_INVALID)[80] and tail.has(INVALID_INPUT)[30]
    # the state shares no memory with the caller's arrays: overwriting inputs and results changes nothing
    fresh = EjaemStream(setup, nominal_rate_hz=RATE)
    for a in range(0, 300, 10):
        f_in, t_in = force[a : a + 10].copy(), t_ns[a : a + 10].copy()
        res = fresh.process(np.arange(a, a + 10, dtype=np.uint64), t_in, f_in)
        _assert_same_bits(
            res, EjaemResult(*(getattr(whole, f.name)[a : a + 10] for f in dataclasses.fields(EjaemResult))), f"at {a}"
        )
        for arr in (f_in, t_in, res.theta_rad, res.omega_rad_s, res.band_length_m):
            arr[:] = 0


# (S1 mm, H mm, band): geometry and band differ per bed; band degrees 1-5 and a fit whose top coefficient
# is −0.0 (zero-padding to the round's highest degree must not change a bit); two rates, two windows
_BEDS = (
    (1080, 230, None, 100.0),
    (1050, 220, "fit_degree = 1", 100.0),
    (1110, 245, "fit_degree = 2", 100.0),
    (1080, 260, "fit_degree = 4", 100.0),
    (1080, 230, "fit", 100.0),
    (1050, 220, None, 80.0),
    (1110, 245, "fit_degree = 2", 80.0),
)
_FIT = (
    "[band.fit]\ndegree = 3\ncoefficients = [0.0, 0.0096, 1e-5, -0.0]\nforce_min_N = 0.0\nforce_max_N = 30.0\n"
    "rms_residual_mm = 1.0\n\n[loadcell]"
)


def _bed_setup(s1_mm: int, h_mm: int, band: str | None):
    text = EXAMPLE.read_text()
    text = text.replace("S1_mm = 1080", f"S1_mm = {s1_mm}").replace("H_mm = 230", f"H_mm = {h_mm}")
    if band == "fit":
        text = text.replace("[loadcell]", _FIT)
    elif band is not None:
        text = text.replace("[band]\n", f"[band]\n{band}\n")
    return parse_setup(text, source="variant")


def _faulty_feed(setup, rate_hz: float, n: int, rng: np.random.Generator) -> tuple:
    """A bed's samples (seq, t_ns, force, gap): movement through slack and taut with every kind of fault."""
    t = np.arange(n) / rate_hz
    f_hz = rng.uniform(0.3, 1.0)
    force = _force_for(setup, np.radians(60.0 + 45.0 * np.sin(2 * math.pi * f_hz * t))) + rng.normal(0, 0.03, n)
    dt_ns = round(1e9 / rate_hz)
    t_ns = np.arange(n, dtype=np.int64) * dt_ns + 5_000_000_000
    seq = np.arange(n, dtype=np.uint64) + np.uint64(1000)
    gap = np.zeros(n, bool)
    for i in rng.choice(np.arange(30, n - 30), 18, replace=False):
        kind = rng.integers(9)
        if kind == 0:
            force[i] = np.nan
        elif kind == 1:
            force[i] = 500.0  # beyond calibration and beyond reach
        elif kind == 2:
            force[i] = -3.0
        elif kind == 3:
            t_ns[i] = t_ns[i - 1]
        elif kind == 4:
            t_ns[i:] -= 40 * dt_ns  # back in time: 21 faults in a row, then a new clock
        elif kind == 5:
            seq[i:] += np.uint64(5)
        elif kind == 6:
            gap[i] = True
        elif kind == 7:  # a step of 2.2 (no gap), 2.7 or 8 periods: each bed's own threshold
            t_ns[i:] += round(float(rng.choice([1.2, 1.7, 7.0])) * dt_ns)
        else:
            t_ns[i] += dt_ns // 50  # off the grid: the general least squares
    return seq, t_ns, force, gap


def test_a_bed_gets_the_same_bits_whatever_else_is_in_its_round():
    # One kernel over the rows of a round, each row with its bed's constants: a bed's results and state
    # depend on its own stream only, not on which beds share its rounds nor on their batch sizes. Each
    # bed's twin stream below gets the very same batches alone (a round of one bed).
    rng = np.random.default_rng(7)
    setups = [_bed_setup(s1, h, band) for s1, h, band, _ in _BEDS]
    rates = [r for *_, r in _BEDS]
    feeds = [_faulty_feed(s, r, 900, rng) for s, r in zip(setups, rates, strict=True)]
    in_rounds = [EjaemStream(s, nominal_rate_hz=r) for s, r in zip(setups, rates, strict=True)]
    alone = [EjaemStream(s, nominal_rate_hz=r) for s, r in zip(setups, rates, strict=True)]
    pos = [0] * len(setups)
    flags_seen = 0
    mixed_rounds = 0
    while min(pos) < 900:
        members, batches = [], []
        for k, (seq, t_ns, force, gap) in enumerate(feeds):
            if pos[k] >= 900 or rng.random() < 0.2:  # a bed may sit a round out
                continue
            a = pos[k]
            b = min(900, a + int(rng.choice([10, 10, 10, 1, 2, 7, 13, 25, 0])))
            batches.append((seq[a:b], t_ns[a:b], force[a:b], gap[a:b] if rng.random() < 0.5 else None))
            members.append(k)
            pos[k] = b
        if members and rng.random() < 0.1 and pos[members[0]] + 5 <= 900:  # a stream twice: in order
            k = members[0]
            a, b = pos[k], pos[k] + 5
            batches.append(tuple(x[a:b] for x in feeds[k]))
            members.append(k)
            pos[k] = b
        got = process_many([in_rounds[k] for k in members], batches)
        slack_now = {bool(r.has(SLACK)[-1]) for r in got if len(r)}
        mixed_rounds += len(slack_now) == 2 and len({rates[k] for k in members}) == 2
        for k, batch, res in zip(members, batches, got, strict=True):
            want = alone[k].process(*batch)
            _assert_same_bits(res, want, f"bed {k} at sample {pos[k]}")
            flags_seen |= int(np.bitwise_or.reduce(want.flags, initial=0))
    for k in range(len(setups)):
        _assert_same_state(in_rounds[k].state, alone[k].state, f"bed {k} at the end")
    # the test means something: every kind of sample came by, in rounds mixing taut and slack beds of two rates
    for flag in (SLACK, FORCE_OUT_OF_RANGE, GAP_BEFORE, TIME_INVALID, WARMUP, INVALID_INPUT):
        assert flags_seen & flag, flag
    assert mixed_rounds > 20


def test_many_beds_errors_stay_with_their_bed(setup):
    streams = [EjaemStream(setup, nominal_rate_hz=RATE) for _ in range(3)]
    ok = (np.arange(5, dtype=np.uint64), np.arange(5, dtype=np.int64) * DT_NS, np.full(5, 10.0), None)
    with pytest.raises(ValueError, match="3 streams for 2 batches"):
        process_many(streams, [ok, ok])
    assert all(s.state is INITIAL_STATE for s in streams)  # before any stream moved
    bad = (np.arange(5), np.arange(4), np.ones(5), None)
    got = process_many(streams, [ok, bad, ok])
    assert isinstance(got[1], ModelError) and "t_device_ns (4,)" in str(got[1])
    assert streams[1].state is INITIAL_STATE
    alone = EjaemStream(setup, nominal_rate_hz=RATE).process(*ok)
    for res in (got[0], got[2]):
        _assert_same_bits(res, alone, "the beds beside a malformed batch")
    assert len(process_many([], [])) == 0
