"""Several beds' EJAEM batches in one stacked pass give each bed the very bits, and the very stream state,
it gets alone (exact replay whatever the round composition)."""

from __future__ import annotations

import numpy as np
import pytest

import musclemon.ejaem.stacked as stacked_module
from musclemon.bedsetup import load_setup, parse_setup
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
from musclemon.model.chain import BedChain
from musclemon.model.chain import process_many as chains_many
from musclemon.tools.bench_estimator import simulated_forces

from conftest import EXAMPLE_SETUP

_FIELDS = ("theta_rad", "omega_rad_s", "alpha_rad_s2", "band_length_m", "band_rate_m_s", "rope_force_n")
_FIELDS = (*_FIELDS, "rope_power_w", "flags")
_STATE_SKIP = {"setup", "solver", "band", "_fast_idx", "_offsets"}  # objects and a cache, not state

# (S1 mm, H mm, band): geometry and band differ per bed; degrees 1-4 and a fit whose top coefficient is −0.0
_BEDS = (
    (1080, 230, None),
    (1050, 220, "fit_degree = 1"),
    (1110, 245, "fit_degree = 2"),
    (1080, 260, "fit_degree = 4"),
    (1080, 230, "fit"),
    (1050, 220, None),
    (1110, 245, "fit_degree = 2"),
)
RATES_HZ = (100.0, 100.0, 100.0, 100.0, 100.0, 80.0, 80.0)  # two derivative window lengths: two stacks
_FIT = (
    "[band.fit]\ndegree = 3\ncoefficients = [0.0, 0.0096, 1e-5, -0.0]\nforce_min_N = 0.0\nforce_max_N = 30.0\n"
    "rms_residual_mm = 1.0\n\n[loadcell]"
)


def _setup(s1_mm: int, h_mm: int, band: str | None):
    text = EXAMPLE_SETUP.read_text()
    if (s1_mm, h_mm, band) == (1080, 230, None):
        return load_setup(EXAMPLE_SETUP)
    text = text.replace("S1_mm = 1080", f"S1_mm = {s1_mm}").replace("H_mm = 230", f"H_mm = {h_mm}")
    if band == "fit":
        text = text.replace("[loadcell]", _FIT)
    elif band is not None:
        text = text.replace("[band]\n", f"[band]\n{band}\n")
    return parse_setup(text, source="variant")


@pytest.fixture(scope="module")
def setups():
    return [_setup(*b) for b in _BEDS]


@pytest.fixture(scope="module")
def forces(setups):
    return [simulated_forces(s, 3000, r)[k % 8] for k, (s, r) in enumerate(zip(setups, RATES_HZ, strict=True))]


def _state(stream: EjaemStream) -> dict:
    out = {}
    for name, v in vars(stream).items():
        if name in _STATE_SKIP:
            continue
        out[name] = (type(v), v.dtype, v.shape, v.tobytes()) if isinstance(v, np.ndarray) else (type(v), v)
    return out


def _assert_same(want: EjaemResult | Exception, got: EjaemResult | Exception, where: str) -> None:
    if isinstance(want, Exception):
        assert type(got) is type(want) and str(got) == str(want), f"{where}: {got!r} vs {want!r}"
        return
    assert isinstance(got, EjaemResult), f"{where}: {got!r}"
    for name in _FIELDS:
        x, y = getattr(want, name), getattr(got, name)
        assert x.dtype == y.dtype and x.shape == y.shape, f"{where}: {name} {y.dtype}{y.shape} vs {x.dtype}{x.shape}"
        assert np.array_equal(x, y, equal_nan=True), f"{where}: {name} differs"
        assert x.tobytes() == y.tobytes(), f"{where}: {name} differs in its bits"


class _Feed:
    """One bed's raw batches: consecutive by default, with the faults a test round asks for."""

    def __init__(self, force: np.ndarray, rate_hz: float, force_max_n: float) -> None:
        self.force = force
        self.dt_ns = round(1e9 / rate_hz)
        self.force_max_n = force_max_n
        self.pos = 0
        self.seq = 1000
        self.t_ns = 5_000_000_000

    def batch(self, n: int, fault: str | None, rng: np.random.Generator) -> tuple:
        f = self.force[self.pos : self.pos + n].copy()
        n = f.size
        seq = np.arange(self.seq, self.seq + n, dtype=np.uint64)
        t = self.t_ns + np.arange(n, dtype=np.int64) * self.dt_ns
        gap = None
        j = int(rng.integers(n)) if n else 0
        if fault == "gap_flag" and n:
            gap = np.zeros(n, bool)
            gap[j] = True
        elif fault == "no_gap_flag":
            gap = np.zeros(n, bool)  # an all-False gap array is no gap
        elif fault == "seq_jump":
            seq += np.uint64(7)  # lost samples
        elif fault == "time_gap":
            t[j:] += 20 * self.dt_ns
        elif fault == "nan" and n:
            f[j] = np.nan
        elif fault == "out_of_range" and n:
            f[j] = 2.0 * self.force_max_n
        elif fault == "negative" and n:
            f[j] = -3.0
        elif fault == "time_back" and n:
            t[j:] -= 3 * self.dt_ns
        elif fault == "jitter" and n:
            t[j] += self.dt_ns // 50  # 2 % off the grid: _fast's general derivative
        elif fault == "reset" and n:
            seq = np.arange(n, dtype=np.uint64)
            gap = np.zeros(n, bool)
            gap[0] = True
        self.pos += n
        if n:
            self.seq = int(seq[-1]) + 1
            self.t_ns = int(t.max()) + self.dt_ns
        if fault == "malformed":
            f = f[:-1] if n else np.zeros(1)
        return seq, t, f, gap


_FAULTS = ("gap_flag", "no_gap_flag", "seq_jump", "time_gap", "nan", "out_of_range", "negative")
_FAULTS = (*_FAULTS, "time_back", "jitter", "reset", "malformed")
_SIZES = (10, 10, 10, 10, 10, 10, 1, 2, 3, 7, 13, 25, 0)


def test_stacked_streams_equal_streams_run_alone_bit_for_bit(setups, forces, monkeypatch):
    stacked_results = []
    real = stacked_module._stacked

    def counting(streams, batches):
        got = real(streams, batches)
        stacked_results.append(
            [(s.n_window, s._last_slack, len(s.band._c)) for s, r in zip(streams, got, strict=True) if r]
        )
        return got

    monkeypatch.setattr(stacked_module, "_stacked", counting)
    alone = [EjaemStream(s, nominal_rate_hz=r) for s, r in zip(setups, RATES_HZ, strict=True)]
    stacked = [EjaemStream(s, nominal_rate_hz=r) for s, r in zip(setups, RATES_HZ, strict=True)]
    feeds = [_Feed(f, r, st.band.force_max_n) for f, r, st in zip(forces, RATES_HZ, alone, strict=True)]
    rng = np.random.default_rng(11)
    flags_seen = 0
    batches_total = 0
    for rnd in range(240):
        members, batches = [], []
        for k, feed in enumerate(feeds):
            if rng.random() < 0.15:  # a bed may sit a round out
                continue
            n = int(rng.choice(_SIZES)) if rnd % 3 else 10
            # a fault now and then, and each kind at least once while every bed is warm
            fault = _FAULTS[(rnd // 7 + k) % len(_FAULTS)] if rnd % 7 == 3 else None
            if fault is None and rng.random() < 0.03:
                fault = str(rng.choice(_FAULTS))
            batches.append(feed.batch(n, fault, rng))
            members.append(k)
        got = process_many([stacked[k] for k in members], batches)
        for k, batch, res in zip(members, batches, got, strict=True):
            try:
                want = alone[k].process(*batch)
            except Exception as exc:
                want = exc
            _assert_same(want, res, f"round {rnd} bed {k}")
            if isinstance(want, EjaemResult):
                flags_seen |= int(np.bitwise_or.reduce(want.flags, initial=0))
            batches_total += 1
        for k in range(len(feeds)):  # every bed, in the round or not
            assert _state(stacked[k]) == _state(alone[k]), f"round {rnd} bed {k}: stream state differs"
    # the test means something: every kind of sample came by, and many batches went through the stacked pass
    # (about 45 %: the faults put beds through warm-up again; 96 % of a fault-free ward's batches stack)
    for flag in (SLACK, FORCE_OUT_OF_RANGE, GAP_BEFORE, TIME_INVALID, WARMUP, INVALID_INPUT):
        assert flags_seen & flag, flag
    beds = [b for r in stacked_results for b in r]
    assert len(beds) > 0.35 * batches_total, (len(beds), batches_total)
    assert {w for w, _, _ in beds} == {21, 17}  # both windows
    assert {s for _, s, _ in beds} == {False, True}  # taut and slack beds
    assert max(len({d for _, s, d in r if not s}) for r in stacked_results) >= 3  # several band degrees in one pass


def test_a_stream_twice_in_a_round_is_processed_in_order(setups, forces):
    a, b = (EjaemStream(setups[0], nominal_rate_hz=100.0) for _ in range(2))
    other = EjaemStream(setups[1], nominal_rate_hz=100.0)
    twin = EjaemStream(setups[1], nominal_rate_hz=100.0)
    fa, fo = _Feed(forces[0], 100.0, 35.0), _Feed(forces[1], 100.0, 35.0)
    rng = np.random.default_rng(0)
    for _ in range(60):
        first, second, third = fa.batch(10, None, rng), fa.batch(10, None, rng), fo.batch(10, None, rng)
        got = process_many([a, a, other], [first, second, third])
        _assert_same(b.process(*first), got[0], "first")
        _assert_same(b.process(*second), got[1], "second")
        _assert_same(twin.process(*third), got[2], "other")
        assert _state(a) == _state(b) and _state(other) == _state(twin)


def test_a_pass_that_raises_leaves_every_bed_to_its_own_process(setups, forces, monkeypatch):
    alone = [EjaemStream(s, nominal_rate_hz=100.0) for s in setups[:3]]
    stacked = [EjaemStream(s, nominal_rate_hz=100.0) for s in setups[:3]]
    feeds = [_Feed(f, 100.0, 35.0) for f in forces[:3]]
    rng = np.random.default_rng(1)
    for rnd in range(40):
        if rnd == 30:

            def broken(streams, batches):
                raise RuntimeError("boom")

            monkeypatch.setattr(stacked_module, "_stacked_ordered", broken)
        batches = [feed.batch(10, None, rng) for feed in feeds]
        got = process_many(stacked, batches)
        for k, (st, batch) in enumerate(zip(alone, batches, strict=True)):
            _assert_same(st.process(*batch), got[k], f"round {rnd} bed {k}")
            assert _state(st) == _state(stacked[k])


def test_mismatched_lists_raise_before_any_stream_moves(setups):
    s = EjaemStream(setups[0], nominal_rate_hz=100.0)
    before = _state(s)
    with pytest.raises(ValueError, match="1 streams for 2 batches"):
        process_many([s], [(np.arange(3), np.arange(3), np.ones(3), None)] * 2)
    assert _state(s) == before


def test_chains_get_the_kinematics_they_get_alone(setups, forces):
    idx = (0, 3, 5)
    alone = [BedChain(setups[k], nominal_rate_hz=RATES_HZ[k]) for k in idx]
    stacked = [BedChain(setups[k], nominal_rate_hz=RATES_HZ[k]) for k in idx]
    feeds = [_Feed(forces[k], RATES_HZ[k], 35.0) for k in idx]
    rng = np.random.default_rng(2)
    for rnd in range(60):
        batches = [feed.batch(10, "nan" if rnd == 40 else None, rng) for feed in feeds]
        got = chains_many(stacked, batches)
        for k, (chain, batch) in enumerate(zip(alone, batches, strict=True)):
            want = chain.process(*batch)
            _assert_same(want.kinematics, got[k].kinematics, f"round {rnd} chain {k}")
            assert _state(chain.ejaem) == _state(stacked[k].ejaem)
