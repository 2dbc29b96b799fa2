"""The estimator's per-bed logic without a bus: sequence tracking, the bed state machine, outputs.

Failure injection uses a chain that raises on a marked force (defined here, in the test file only);
everything else runs the real model chain.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from musclemon.bedsetup import load_setup
from musclemon.bus.service import Counters
from musclemon.estimator.beds import BedPhase, BedState, estimate_round
from musclemon.estimator.outputs import MUSCLE_NAMES, ChainOutputError, muscle_batches, summary_messages
from musclemon.estimator.sequence import SequenceTracker, split_batches
from musclemon.keys import Stream
from musclemon.messages import batches as mb
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

from helpers.batches import raw_batch
from helpers.paths import EXAMPLE_SETUP

RATE_HZ = 100.0
BOOM_N = 777.0  # a force the failing chain below refuses


def _setup_msg(text: str, revision: int = 1, *, sha: str | None = None) -> pb.Setup:
    return pb.Setup(
        header=codec.make_header(pb.Setup, ward="w", bed="1", source="acquisition/t"),
        toml=text,
        sha256=hashlib.sha256(text.encode()).hexdigest() if sha is None else sha,
        revision=revision,
        origin="test",
    )


def _force(n: int, start: int = 0) -> np.ndarray:
    """A taut band: a smooth force between 8 and 20 N."""
    k = np.arange(start, start + n)
    return 14.0 + 6.0 * np.sin(2 * math.pi * 0.5 * k / RATE_HZ)


def _raw(seq0: int, n: int, *, session: int = 0, force: np.ndarray | None = None, flags=None) -> pb.RawBatch:
    return raw_batch(
        0,
        _force(n, seq0) if force is None else force,
        seq0=seq0,
        ward="w",
        bed="1",
        source="acquisition/t",
        mode=pb.GENERATION_MODE_TEST,
        session=session,
        rate_hz=RATE_HZ,
        t_device0_ns=1_000_000_000,
        host_offset_ns=5,
        adc_counts=[0] * n,
        flags=flags,
    )


@pytest.fixture(scope="module")
def setup_text() -> str:
    return EXAMPLE_SETUP.read_text()


def real_factory(setup, rate_hz=None):
    from musclemon.estimator.service import real_chain_factory

    return real_chain_factory(setup, rate_hz)


class _FailingChain:
    """Wraps the real chain; raises on a batch containing BOOM_N (a bug triggered by bad data)."""

    def __init__(self, setup, rate_hz=None) -> None:
        self.inner = real_factory(setup, rate_hz)

    def process(self, seq, t_device_ns, force_n, gap_before=None):
        if np.any(force_n == BOOM_N):
            raise FloatingPointError("injected failure")
        return self.inner.process(seq, t_device_ns, force_n, gap_before=gap_before)


# ---- sequence tracking ---------------------------------------------------------------------------


def test_sequence_tracker_flags_gaps_duplicates_and_session_changes():
    t = SequenceTracker()
    z = np.zeros(4, np.uint32)
    s = t.split(0, np.array([5, 6, 7, 8], np.uint64), z)
    assert s.keep.all() and not s.gap_before.any()
    s = t.split(0, np.array([7, 8, 9, 11], np.uint64), z)  # overlap (recovery) and one missing sample
    assert s.keep.tolist() == [False, False, True, True]
    assert s.gap_before.tolist() == [False, False, False, True]
    assert (s.n_duplicates, s.n_gaps) == (2, 1)
    s = t.split(1, np.array([0, 1, 2, 3], np.uint64), z)  # device reset: new session
    assert s.session_changed and s.keep.all() and s.gap_before.tolist() == [True, False, False, False]
    s = t.split(1, np.array([4, 5, 6, 7], np.uint64), np.array([0, pb.RAW_FLAG_GAP_BEFORE, 0, 0], np.uint32))
    assert s.gap_before.tolist() == [False, True, False, False]
    t.mark_gap()
    s = t.split(1, np.array([8, 9, 10, 11], np.uint64), z)
    assert s.gap_before.tolist() == [True, False, False, False]
    s = t.split(1, np.array([3, 2, 12, 12], np.uint64), z)  # backwards and repeated
    assert s.keep.tolist() == [False, False, True, False]


_BATCH = hs.tuples(
    hs.integers(0, 2),  # bed
    hs.integers(0, 1),  # device session
    hs.lists(hs.integers(0, 40), min_size=1, max_size=6),  # sequence numbers
    hs.lists(hs.sampled_from([0, pb.RAW_FLAG_GAP_BEFORE, pb.RAW_FLAG_UNCALIBRATED]), min_size=6, max_size=6),
    hs.booleans(),  # a gap marked on the bed before this batch
)


@settings(max_examples=150, deadline=None)
@given(hs.lists(_BATCH, min_size=1, max_size=8), hs.integers(1, 8))
def test_a_round_classifies_each_beds_batches_as_one_by_one(batches, cut):
    """Several beds' batches in one pass (a round, in passes of ``cut`` batches) give each batch what its
    bed's tracker gives it alone, in the bed's order: the same keep, gaps, counts and tracker state."""
    alone = [SequenceTracker() for _ in range(3)]
    together = [SequenceTracker() for _ in range(3)]
    expected = []
    for bed, session, seq, flags, marked in batches:
        if marked:
            alone[bed].mark_gap()
        s = alone[bed].split(session, np.array(seq, np.uint64), np.array(flags[: len(seq)], np.uint32))
        common = np.bitwise_and.reduce(np.array(flags[: len(seq)], np.int64)[s.keep]) if s.keep.any() else 0xFFFFFFFF
        expected.append((s.keep.tolist(), s.gap_before.tolist(), s.n_gaps, s.n_duplicates, s.session_changed, common))
    passes: list[list[int]] = [[]]
    for i, (bed, *_, marked) in enumerate(batches):
        # a mark falls between two batches of its bed: they go in different passes (as the worker marks a
        # bed between rounds)
        if len(passes[-1]) == cut or (marked and any(batches[j][0] == bed for j in passes[-1])):
            passes.append([])
        passes[-1].append(i)
    got = {}
    for p in passes:
        for i in p:
            if batches[i][4]:
                together[batches[i][0]].mark_gap()
        used = sorted({batches[i][0] for i in p})
        order = sorted(p, key=lambda i: (used.index(batches[i][0]), i))  # a bed's batches in turn
        rows = [batches[i] for i in order]
        bounds = np.array([0, *np.cumsum([len(r[2]) for r in rows])], np.intp)
        split = split_batches(
            [together[b] for b in used],
            [used.index(r[0]) for r in rows],
            [r[1] for r in rows],
            np.concatenate([np.array(r[2], np.uint64) for r in rows]),
            np.concatenate([np.array(r[3][: len(r[2])], np.uint32) for r in rows]),
            bounds,
        )
        for j, i in enumerate(order):
            lo, hi = bounds[j], bounds[j + 1]
            kept, gaps, changed, common = split.counts[j].tolist()
            got[i] = (
                split.keep[lo:hi].tolist(),
                split.gap_before[lo:hi].tolist(),
                gaps,
                hi - lo - kept,
                bool(changed),
                common,
            )
    assert [got[i] for i in range(len(batches))] == expected
    for a, t in zip(alone, together, strict=True):
        assert (a.session, a.last_seq, a._pending_gap) == (t.session, t.last_seq, t._pending_gap)


# ---- the state machine ---------------------------------------------------------------------------


def test_batches_wait_for_the_setup_then_are_estimated_in_order(setup_text):
    c = Counters()
    bed = BedState("w", "1", real_factory, c)
    assert bed.phase == BedPhase.WAITING_SETUP and bed.status.level == pb.LEVEL_WARNING
    assert bed.on_raw(_raw(0, 10)) == [] and bed.on_raw(_raw(10, 10)) == []
    outs = bed.on_setup(_setup_msg(setup_text), via="query")
    assert bed.phase == BedPhase.SERVING and bed.status.level == pb.LEVEL_INFO
    kin = [o.message for o in outs if o.stream == Stream.KINEMATICS]
    mus = [o.message for o in outs if o.stream == Stream.MUSCLES]
    assert [list(k.seq) for k in kin] == [list(range(10)), list(range(10, 20))]
    assert [k.header.batch_seq for k in kin] == [0, 1]
    assert all(k.header.mode == pb.GENERATION_MODE_TEST for k in kin)
    assert list(mus[0].muscle_names) == list(MUSCLE_NAMES)
    assert len(mus[0].force_n) == 7 * 10
    theta = np.array(kin[1].theta_rad)
    assert np.all(np.isfinite(theta)) and np.all((theta > 0.5) & (theta < 2.7)), theta
    assert c.get("samples_out") == 20
    # the same setup again (query reply crossing an update) changes nothing
    assert bed.on_setup(_setup_msg(setup_text), via="update") == []


def test_invalid_setup_gives_an_error_status_and_no_estimates(setup_text):
    bed = BedState("w", "1", real_factory, Counters())
    bad = setup_text.replace("L0_mm = 870", "L0_mm = -870")
    assert bed.on_setup(_setup_msg(bad, 1), via="query") == []
    assert bed.phase == BedPhase.SETUP_INVALID
    assert bed.status.level == pb.LEVEL_ERROR and "L0_mm" in bed.status.text, bed.status.text
    assert bed.on_raw(_raw(0, 10)) == []
    # a corrupted message (sha256 does not match) is refused, naming why
    outs = bed.on_setup(_setup_msg(setup_text, 2, sha="0" * 64), via="update")
    assert outs == [] and "sha256" in bed.status.text
    # a later valid setup serves the batches that waited
    outs = bed.on_setup(_setup_msg(setup_text, 3), via="update")
    assert bed.phase == BedPhase.SERVING
    assert [list(o.message.seq) for o in outs if o.stream == Stream.KINEMATICS] == [list(range(10))]


def test_pending_buffer_is_bounded_and_counts_what_it_drops(setup_text):
    c = Counters()
    bed = BedState("w", "1", real_factory, c, max_pending_batches=3)
    for k in range(5):
        bed.on_raw(_raw(10 * k, 10))
    assert bed.pending_batches == 3 and c.get("unserved_batches") == 2
    outs = bed.on_setup(_setup_msg(setup_text), via="query")
    kin = [o.message for o in outs if o.stream == Stream.KINEMATICS]
    assert [k.seq[0] for k in kin] == [20, 30, 40]
    assert kin[0].flags[0] & pb.ESTIMATE_FLAG_GAP_BEFORE, "dropped batches leave a flagged gap"


def test_gap_in_raw_stream_is_flagged_not_differentiated_across(setup_text):
    bed = BedState("w", "1", real_factory, Counters())
    bed.on_setup(_setup_msg(setup_text), via="query")
    for k in range(5):
        bed.on_raw(_raw(10 * k, 10))
    outs = bed.on_raw(_raw(80, 10))  # samples 50..79 lost
    kin = next(o.message for o in outs if o.stream == Stream.KINEMATICS)
    assert kin.flags[0] & pb.ESTIMATE_FLAG_GAP_BEFORE
    assert not kin.flags[5] & pb.ESTIMATE_FLAG_GAP_BEFORE
    # right after the gap the derivative restarts: warm-up, and no velocity from across the gap
    assert kin.flags[1] & pb.ESTIMATE_FLAG_WARMUP
    assert bed.counts["gaps"] == 1
    # a device reset (new session, seq from 0) is a gap too
    outs = bed.on_raw(_raw(0, 10, session=1))
    kin = next(o.message for o in outs if o.stream == Stream.KINEMATICS)
    assert kin.flags[0] & pb.ESTIMATE_FLAG_GAP_BEFORE and kin.device_session == 1
    # a batch delivered twice (recovery overlap) is not estimated twice
    assert bed.on_raw(_raw(0, 10, session=1)) == []
    assert bed.counts["duplicate_samples"] == 10


def test_chain_failure_is_contained_counted_and_reported(setup_text):
    c = Counters()
    bed = BedState("w", "1", _FailingChain, c)
    bed.on_setup(_setup_msg(setup_text), via="query")
    assert bed.on_raw(_raw(0, 10))
    f = _force(10, 10)
    f[3] = BOOM_N
    assert bed.on_raw(_raw(10, 10, force=f)) == []
    assert bed.status.level == pb.LEVEL_ERROR and "injected failure" in bed.status.text
    assert c.get("chain_errors") == 1
    outs = bed.on_raw(_raw(20, 10))
    kin = next(o.message for o in outs if o.stream == Stream.KINEMATICS)
    assert kin.header.batch_seq == 1, "batch_seq counts published messages only"
    assert kin.flags[0] & pb.ESTIMATE_FLAG_GAP_BEFORE
    assert bed.status.level == pb.LEVEL_INFO and "1 estimation failures" in bed.status.text


def test_bad_samples_are_flagged_not_raised(setup_text):
    bed = BedState("w", "1", real_factory, Counters())
    bed.on_setup(_setup_msg(setup_text), via="query")
    f = _force(10)
    f[2] = np.nan
    f[4] = -50.0
    f[6] = 0.0  # slack band
    outs = bed.on_raw(_raw(0, 10, force=f))
    kin = next(o.message for o in outs if o.stream == Stream.KINEMATICS)
    assert kin.flags[2] & pb.ESTIMATE_FLAG_INVALID_INPUT and kin.flags[4] & pb.ESTIMATE_FLAG_INVALID_INPUT
    assert kin.flags[6] & pb.ESTIMATE_FLAG_SLACK
    assert bed.status.level == pb.LEVEL_INFO


def test_uncalibrated_load_cell_is_a_warning(setup_text):
    bed = BedState("w", "1", real_factory, Counters())
    bed.on_setup(_setup_msg(setup_text), via="query")
    outs = bed.on_raw(_raw(0, 10, force=np.full(10, np.nan), flags=[pb.RAW_FLAG_UNCALIBRATED] * 10))
    assert outs, "samples are still published, flagged"
    assert bed.status.level == pb.LEVEL_WARNING and "not calibrated" in bed.status.text


def test_liveliness_return_resets_sequence_tracking(setup_text):
    bed = BedState("w", "1", real_factory, Counters())
    bed.on_alive(True)
    bed.on_setup(_setup_msg(setup_text, 4), via="query")
    bed.on_raw(_raw(0, 50))
    bed.on_alive(False)
    assert bed.phase == BedPhase.OFFLINE and "offline" in bed.status.text
    bed.on_alive(True)  # restarted acquisition: seq from 0 again, same session number
    outs = bed.on_raw(_raw(0, 10))
    kin = next(o.message for o in outs if o.stream == Stream.KINEMATICS)
    assert list(kin.seq) == list(range(10)) and kin.flags[0] & pb.ESTIMATE_FLAG_GAP_BEFORE
    # and a restarted acquisition may number its setup from 0 again
    other = setup_text.replace("body_mass_kg = 70.0", "body_mass_kg = 80.0")
    bed.on_setup(_setup_msg(other, 0), via="query")
    assert bed.setup is not None and bed.setup.patient.body_mass_kg == 80.0


# ---- output messages -----------------------------------------------------------------------------


class _Muscles:
    def __init__(self, n: int, m: int = 7) -> None:
        for name in (
            "mt_length_m",
            "moment_arm_m",
            "force_n",
            "active_n",
            "passive_n",
            "fiber_length_m",
            "fiber_velocity_m_s",
            "activation",
            "active_power_w",
            "passive_power_w",
            "work_j",
        ):
            setattr(self, name, np.arange(n * m, dtype=float).reshape(n, m))
        self.solver_status = np.ones(n, np.uint32)
        self.moment_residual_nm = np.zeros(n)
        self.flags = np.zeros(n, np.uint32)


def muscle_batch(*, mode: int, batch_seq: int, samples: mb.Samples, **kw) -> pb.MuscleBatch:
    """The MuscleBatch of a chain call of one raw batch."""
    (msg,) = muscle_batches(modes=[mode], first_batch_seq=batch_seq, samples=[samples], **kw)
    return msg


def test_muscle_batch_layout_and_shape_errors():
    seq = np.arange(3, dtype=np.uint64)
    t = np.arange(3, dtype=np.int64) + 1
    kw = dict(ward="w", bed="1", mode=1, batch_seq=0, samples=mb.Samples(0, seq, t, t))
    msg = muscle_batch(muscles=_Muscles(3), flags=np.zeros(3, np.uint32), **kw)
    codec.decode(codec.encode(msg), pb.MuscleBatch)  # arrays consistent
    assert list(msg.muscle_names) == list(MUSCLE_NAMES)
    bra = mb.muscle_series(msg, "BRA", "force_n")
    assert list(bra) == [3.0, 10.0, 17.0], "column j of the (n, 7) arrays is muscle j"
    assert list(msg.force_n[:3]) == [0.0, 7.0, 14.0], "muscle-major: TRClg's three samples come first"
    with pytest.raises(ChainOutputError, match=r"mt_length_m has shape \(3, 6\), expected \(3, 7\)"):
        bad = _Muscles(3, 6)
        muscle_batch(muscles=bad, flags=np.zeros(3, np.uint32), **kw)


@pytest.mark.parametrize("n", [1, 10, 17, 300])
def test_muscle_batch_round_trips_every_array_bit_for_bit(n):
    """What the estimator builds, encoded and decoded, gives back each (n, 7) array: NaN and -0.0 too."""
    from musclemon.estimator.outputs import MUSCLE_FIELDS

    rng = np.random.default_rng(n)
    mus = _Muscles(n)
    for name in MUSCLE_FIELDS:
        a = rng.normal(size=(n, 7)) * 10.0 ** rng.integers(-6, 4)
        a[0, 0], a[-1, -1] = np.nan, -0.0
        setattr(mus, name, a)
    mus.solver_status = rng.integers(0, 5, n).astype(np.uint32)
    seq = np.arange(n, dtype=np.uint64)
    t = np.arange(n, dtype=np.int64) + 1
    flags = rng.integers(0, 4096, n).astype(np.uint32)
    kw = dict(ward="w", bed="1", mode=1, batch_seq=4, samples=mb.Samples(2, seq, t, t))
    got = codec.decode(codec.encode(muscle_batch(muscles=mus, flags=flags, **kw)), pb.MuscleBatch)
    arrays = mb.muscle_arrays(got)
    for name in MUSCLE_FIELDS:
        assert arrays[name].tobytes() == np.asarray(getattr(mus, name), float).tobytes(), name
    assert list(got.solver_status) == mus.solver_status.tolist() and list(got.flags) == flags.tolist()
    assert len(got.force_n) == 7 * n


def test_a_muscle_batch_without_the_optional_field_has_it_nan():
    mus = _Muscles(2)
    seq = np.arange(2, dtype=np.uint64)
    kw = dict(ward="w", bed="1", mode=1, batch_seq=0, samples=mb.Samples(0, seq, seq + 1, seq + 1))
    msg = muscle_batch(muscles=mus, flags=np.zeros(2, np.uint32), **kw)
    assert np.isnan(mb.muscle_arrays(msg, ["fiber_length_change_m"])["fiber_length_change_m"]).all()
    assert len(msg.fiber_length_change_m) == 14


@pytest.mark.parametrize("n", [0, 1, 10, 300])
def test_kinematics_batch_holds_each_quantity_in_its_field(n):
    from musclemon.estimator.outputs import KINEMATICS_FIELDS, kinematics_batches

    rng = np.random.default_rng(n)

    class Kin:
        pass

    kin = Kin()
    for name in KINEMATICS_FIELDS:
        a = rng.normal(size=n)
        if n:
            a[0] = np.nan
        setattr(kin, name, a)
    seq = np.arange(n, dtype=np.uint64)
    t = np.arange(n, dtype=np.int64) + 1
    flags = np.arange(n, dtype=np.uint32)
    kw = dict(ward="w", bed="1", modes=[1], first_batch_seq=4, samples=[mb.Samples(2, seq, t, t)])
    (got,) = kinematics_batches(kinematics=kin, flags=flags, **kw)
    want = pb.KinematicsBatch(header=got.header, device_session=2)
    want.seq.extend(seq.tolist())
    want.t_device_ns.extend(t.tolist())
    want.t_host_ns.extend(t.tolist())
    for name in KINEMATICS_FIELDS:
        getattr(want, name).extend(getattr(kin, name).tolist())
    want.flags.extend(flags.tolist())
    assert got.SerializeToString(deterministic=True) == want.SerializeToString(deterministic=True)


def test_summary_messages_accept_repetitions_and_sets_only():
    rep = pb.RepetitionSummary(set_index=1, rep_index=2, peak_rope_force_n=12.5)
    st = pb.SetSummary(set_index=1, repetitions=8)
    msgs = summary_messages(ward="w", bed="1", mode=2, first_batch_seq=5, summaries=[rep, st])
    assert [m.WhichOneof("kind") for m in msgs] == ["repetition", "set"]
    assert [m.header.batch_seq for m in msgs] == [5, 6] and msgs[0].header.mode == 2
    with pytest.raises(ChainOutputError, match="dict"):
        summary_messages(ward="w", bed="1", mode=2, first_batch_seq=0, summaries=[{"rep": 1}])


def test_example_setup_is_usable():
    assert load_setup(EXAMPLE_SETUP).patient.side == "right"


# ---- coalescing and end of set -------------------------------------------------------------------


def _trial_batches(setup_text: str, n: int) -> list[pb.RawBatch]:
    from musclemon.bedsetup import parse_setup
    from musclemon.simulate.patient import ExercisePlan, PatientSimulator

    plan = ExercisePlan(sets=1, reps_per_set=2, lead_in_s=0.3, rest_between_sets_s=3.0, pause_between_reps_s=0.5)
    force = PatientSimulator(parse_setup(setup_text), plan, rate_hz=RATE_HZ, seed=5).block(n).force_n
    return [_raw(k, 10, force=force[k : k + 10]) for k in range(0, n, 10)]


def _by_stream(outs) -> dict[Stream, list[bytes]]:
    d: dict[Stream, list[bytes]] = {}
    for o in outs:
        d.setdefault(o.stream, []).append(codec.encode(o.message))
    return d


def test_coalesced_batches_publish_exactly_what_single_batches_do(setup_text):
    batches = _trial_batches(setup_text, 1200)
    one = BedState("w", "1", real_factory, Counters())
    many = BedState("w", "1", real_factory, Counters())
    for b in (one, many):
        b.on_setup(_setup_msg(setup_text), via="query")
    single = [o for m in batches for o in one.on_raw(m)]
    grouped = [o for k in range(0, len(batches), 7) for o in many.on_raw_batches(batches[k : k + 7])]
    a, b = _by_stream(single), _by_stream(grouped)
    assert len(a[Stream.KINEMATICS]) == len(batches), "one output message per raw batch, whatever the grouping"
    assert a[Stream.SUMMARY], "the trial completes a repetition"
    assert a == b


def test_a_stacked_round_of_beds_publishes_exactly_what_each_bed_alone_does(setup_text):
    batches = _trial_batches(setup_text, 1200)
    beds = [str(k) for k in range(4)]
    alone = {b: BedState("w", b, real_factory, Counters()) for b in beds}
    stacked = {b: BedState("w", b, real_factory, Counters()) for b in beds}
    for b in beds:
        for st in (alone[b], stacked[b]):
            st.on_setup(_setup_msg(setup_text), via="query")
    want: list = []
    got: list = []
    for k in range(0, len(batches) - 8, 2):
        # each bed its own part of the trial, and bed 3 two batches a round (coalesced)
        msgs = {b: batches[k + 2 * i : k + 2 * i + (2 if b == "3" else 1)] for i, b in enumerate(beds)}
        for b in beds:
            want += alone[b].on_raw_batches(msgs[b])
        for b in beds:
            stacked[b].received(msgs[b])
        done = estimate_round([(stacked[b], msgs[b]) for b in beds])
        assert not any(isinstance(d, Exception) for d in done)
        for d in done:
            got += d
    assert want and _by_stream(want) == _by_stream(got)
    assert [alone[b].counts for b in beds] == [stacked[b].counts for b in beds]


def test_a_change_of_nominal_rate_in_a_round_rebuilds_the_chain_between_two_passes(setup_text):
    bed = BedState("w", "1", real_factory, Counters())
    bed.on_setup(_setup_msg(setup_text), via="query")
    slow = _raw(10, 10)
    slow.nominal_rate_hz = 50.0
    outs = bed.on_raw_batches([_raw(0, 10), slow])
    kin = [o.message for o in outs if o.stream == Stream.KINEMATICS]
    assert [k.seq[0] for k in kin] == [0, 10], "both batches estimated, in order"
    assert bed._chain_rate == 50.0
    assert kin[1].flags[0] & pb.ESTIMATE_FLAG_GAP_BEFORE, "a rebuilt chain restarts its derivatives"


def test_bed_going_offline_closes_its_set(setup_text):
    bed = BedState("w", "1", real_factory, Counters())
    bed.on_alive(True)
    bed.on_setup(_setup_msg(setup_text), via="query")
    bed.on_raw_batches(_trial_batches(setup_text, 1200))
    outs = bed.on_alive(False)
    kinds = [o.message.WhichOneof("kind") for o in outs if o.stream == Stream.SUMMARY]
    assert kinds[-1] == "set", kinds
    assert bed.on_alive(False) == [], "the set is closed once"


def test_a_load_beyond_the_muscles_is_flagged_and_counted_not_raised(setup_text):
    c = Counters()
    bed = BedState("w", "1", real_factory, c)
    other = BedState("w", "2", real_factory, c)
    for b in (bed, other):
        b.on_setup(_setup_msg(setup_text), via="query")
    outs = bed.on_raw(_raw(0, 10, force=np.full(10, 5000.0)))  # far beyond the band's range and the muscles
    kin = next(o.message for o in outs if o.stream == Stream.KINEMATICS)
    mus = next(o.message for o in outs if o.stream == Stream.MUSCLES)
    assert all(f & pb.ESTIMATE_FLAG_FORCE_OUT_OF_RANGE for f in kin.flags)
    assert all(s != pb.SOLVER_STATUS_SOLVED for s in mus.solver_status) or all(
        f & (pb.ESTIMATE_FLAG_INVALID_INPUT | pb.ESTIMATE_FLAG_LOAD_EXCEEDS_CAPACITY) for f in mus.flags
    )
    good = other.on_raw(_raw(0, 10))
    gm = next(o.message for o in good if o.stream == Stream.MUSCLES)
    assert list(gm.solver_status) == [pb.SOLVER_STATUS_SOLVED] * 10, "the other bed is untouched"


def test_status_of_a_bed_without_setup_follows_its_liveliness():
    bed = BedState("w", "1", real_factory, Counters())
    bed.on_setup_unavailable("no acquisition answered")
    bed.on_alive(False)
    assert bed.status.text.endswith("acquisition offline (liveliness token gone)")
    bed.on_alive(False)
    assert bed.status.text.count("offline") == 1
    bed.on_alive(True)
    assert bed.status.text == "not estimated: no setup (no acquisition answered)"


def test_outputs_payload_is_the_message_with_its_header_stamped():
    """What the publisher puts: the message with source and publish time, the rest untouched."""
    from musclemon.estimator.beds import Output

    msg = pb.Summary(
        header=codec.make_header(pb.Summary, ward="w", bed="3", mode=2, batch_seq=9, publish_time_ns=0),
        repetition=pb.RepetitionSummary(set_index=1, rep_index=2, peak_rope_force_n=12.5),
    )
    want = pb.Summary()
    want.CopyFrom(msg)
    out = Output(Stream.SUMMARY, msg, 77)
    stamped = codec.decode(out.payload(source="estimator/x", publish_time_ns=123), pb.Summary)
    want.header.source, want.header.publish_time_ns = "estimator/x", 123
    assert stamped.SerializeToString() == want.SerializeToString()


class _ShortChain:
    """The real chain, but its muscle forces lose their last row (a chain bug the bed must contain)."""

    def __init__(self, setup, rate_hz=None) -> None:
        self.inner = real_factory(setup, rate_hz)

    def process(self, seq, t_device_ns, force_n, gap_before=None):
        r = self.inner.process(seq, t_device_ns, force_n, gap_before=gap_before)
        r.muscles.force_n = r.muscles.force_n[:-1]
        return r


def test_a_bad_result_in_a_round_stays_its_beds(setup_text):
    """A chain result of the wrong shape fails that bed of the round only; the others publish as alone."""
    beds = [BedState("w", str(k), _ShortChain if k == 1 else real_factory, Counters()) for k in range(4)]
    twins = [BedState("w", str(k), real_factory, Counters()) for k in range(4)]
    for st in beds + twins:
        st.on_setup(_setup_msg(setup_text), via="query")
    for seq0 in (0, 10, 20):
        msgs = [_raw(seq0, 10) for _ in beds]
        for st, m in zip(beds, msgs, strict=True):
            st.received([m])
        done = estimate_round([(st, [m]) for st, m in zip(beds, msgs, strict=True)])
        assert done[1] == [], "bed 1's messages are not built"
        for k in (0, 2, 3):
            assert _by_stream(done[k]) == _by_stream(twins[k].on_raw(msgs[k]))
    assert beds[1].counts["chain_errors"] == 3 and "force_n has shape (9, 7)" in beds[1].status.text
    assert all(b.counts["chain_errors"] == 0 for b in (beds[0], beds[2], beds[3]))


def test_a_raw_batch_with_a_short_field_stops_its_bed_only_and_names_the_field(setup_text):
    """A raw batch whose force_n has fewer values than seq (not decoded: a caller's own message) is that
    bed's error, naming the batch and the field; the round's other beds are estimated as alone, and the
    bed's tracker has not taken the batch (its next good batch follows on)."""
    from musclemon.estimator.beds import RawBatchError

    beds = [BedState("w", str(k), real_factory, Counters()) for k in range(3)]
    twins = [BedState("w", str(k), real_factory, Counters()) for k in range(3)]
    for st in beds + twins:
        st.on_setup(_setup_msg(setup_text), via="query")
    msgs = [_raw(0, 10) for _ in beds]
    bad = pb.RawBatch()
    bad.CopyFrom(msgs[1])
    del bad.force_n[-1]
    done = estimate_round([(beds[0], [msgs[0]]), (beds[1], [bad]), (beds[2], [msgs[2]])])
    assert isinstance(done[1], RawBatchError)
    assert "force_n has 9 elements, seq has 10" in str(done[1]) and "bed 1" in str(done[1])
    for k in (0, 2):
        assert _by_stream(done[k]) == _by_stream(twins[k].on_raw(msgs[k]))
    assert beds[1].tracker.last_seq is None
    assert _by_stream(beds[1].on_raw(msgs[1])) == _by_stream(twins[1].on_raw(msgs[1]))


def test_a_setup_pushed_mid_set_publishes_that_sets_summary_and_numbers_the_sets_on() -> None:
    """Issue 20's bug: a setup pushed mid-set used to drop the open set's summary and restart set numbers at 0."""
    from helpers.cue_fixtures import BATCH, RATE_HZ, SETUP_TOML, raw_batches, setup_message

    bed = BedState("w", "1", real_factory, Counters())
    bed.on_alive(True)
    bed.on_setup(setup_message("w", "1"), via="query")
    batches = raw_batches("w", "1", seconds=60.0)  # two passes of a 5-repetition set and its rest
    mid = round(8.0 * RATE_HZ / BATCH)  # 8 s in: two repetitions of the first set done, the third under way

    def feed(part):  # rounds of ten raw batches, as a busy estimator takes them
        return [o for k in range(0, len(part), 10) for o in bed.on_raw_batches(part[k : k + 10])]

    out = feed(batches[:mid])
    pushed = setup_message("w", "1", SETUP_TOML.replace("repetitions_per_set = 4", "repetitions_per_set = 5"))
    pushed.revision = 2
    at_push = bed.on_setup(pushed, via="update")
    assert bed.setup_revision == 2
    out += at_push + feed(batches[mid:]) + bed.on_alive(False)

    def sets(outs):
        return [o.message.set for o in outs if o.stream == Stream.SUMMARY and o.message.WhichOneof("kind") == "set"]

    closed = sets(at_push)
    assert len(closed) == 1 and closed[0].set_index == 0 and closed[0].repetitions == 2, "the open set is kept"
    indices = [s.set_index for s in sets(out)]
    assert indices == list(range(len(indices))) and len(indices) >= 3, f"set numbers go on: {indices}"
    summaries = [o.message for o in out if o.stream == Stream.SUMMARY]
    reps = [m.repetition for m in summaries if m.WhichOneof("kind") == "repetition"]
    assert [r.set_index for r in reps] == sorted(r.set_index for r in reps)
    cues = [o.message for o in out if o.stream == Stream.CUE]
    assert {c.set_number for c in cues} <= {i + 1 for i in indices}
    assert [c.header.batch_seq for c in cues] == list(range(len(cues)))
