"""Set-end cues (issue 20, part 3; docs/adr/0094-set-end-cues.md): the rules of each cue, the muscle-level
velocity loss, and the cues of a fatiguing simulated patient through the estimator's own code path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from musclemon.bedsetup import Prescription
from musclemon.bus.service import Counters
from musclemon.estimator.beds import BedState
from musclemon.estimator.outputs import cue_messages
from musclemon.keys import Stream
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.model.cues import CueTracker, cue_text
from musclemon.model.summary import velocity_loss_pct

from helpers.cue_fixtures import REPS, STOP_PCT, TARGET_ROM_DEG, raw_batches, setup_message, setup_with_prescription

S = 1_000_000_000


def _rep(k: int, *, loss: float = 0.0, bra_loss: float = 0.0, rom_deg: float = 90.0, set_index: int = 0):
    """Repetition ``k`` (from 0) of a set: it ends at (k + 1) · 10 s."""
    return pb.RepetitionSummary(
        set_index=set_index,
        rep_index=k,
        t_start_device_ns=(10 * k + 2) * S,
        t_end_device_ns=(10 * k + 10) * S,
        range_of_motion_rad=math.radians(rom_deg),
        velocity_loss_pct=loss,
        bra_velocity_loss_pct=bra_loss,
    )


def _set(n_reps: int, *, set_index: int = 0, closed_s: float = 100.0) -> pb.SetSummary:
    return pb.SetSummary(
        set_index=set_index, repetitions=n_reps, t_end_device_ns=10 * n_reps * S, t_closed_device_ns=int(closed_s * S)
    )


def _events(cues: list[pb.Cue]) -> list[tuple]:
    return [(c.kind, c.active, c.set_number, c.repetition_number) for c in cues]


def test_velocity_loss_is_one_rule_for_both_measures() -> None:
    assert velocity_loss_pct(0.8, 1.0) == pytest.approx(20.0)
    assert velocity_loss_pct(1.2, 1.0) == 0.0, "a faster repetition than the best is no loss"
    assert velocity_loss_pct(0.5, 0.0) == 0.0, "no best yet: no loss"


def test_velocity_loss_cue_is_raised_once_by_the_crossing_repetition_and_cleared_when_the_set_ends() -> None:
    tr = CueTracker(Prescription(velocity_loss_stop_pct=20.0))
    losses = [0.0, 8.0, 19.9, 21.0, 26.0, 15.0]
    got = [tr.update([_rep(k, loss=x)]) for k, x in enumerate(losses)]
    assert [len(g) for g in got] == [0, 0, 0, 1, 0, 0], "raised at the first repetition at or past 20 %, once"
    (raised,) = got[3]
    assert (raised.active, raised.set_number, raised.repetition_number) == (True, 1, 4), "numbered from 1"
    assert (raised.velocity_loss_pct, raised.velocity_loss_stop_pct) == (21.0, 20.0)
    assert raised.raised_t_device_ns == 40 * S and raised.cleared_t_device_ns == 0
    assert raised.measure == pb.VELOCITY_LOSS_MEASURE_BODY
    assert raised.text == "END THE SET: velocity loss 21.0 % reached the stop at 20 % (set 1, repetition 4)"
    assert [c.kind for c in tr.standing] == [pb.CUE_KIND_VELOCITY_LOSS], "it stands after a slower rep (15 %)"
    (cleared,) = tr.update([_set(6, closed_s=75.5)])
    assert (cleared.active, cleared.repetition_number, cleared.raised_t_device_ns) == (False, 4, 40 * S)
    assert cleared.cleared_t_device_ns == 75_500_000_000 and cleared.cleared_by_repetition_number == 0
    assert cleared.text.endswith("cleared when the set ended") and tr.standing == []
    again = tr.update([_rep(0, loss=0.0, set_index=1), _rep(1, loss=30.0, set_index=1)])
    assert _events(again) == [(pb.CUE_KIND_VELOCITY_LOSS, True, 2, 2)], "the next set has its own cue"


def test_short_range_cue_clears_when_a_repetition_reaches_the_target_and_can_come_back() -> None:
    tr = CueTracker(Prescription(target_rom_rad=math.radians(80.0)))
    roms = [85.0, 70.0, 75.0, 82.0, 60.0]
    events = [c for k, rom in enumerate(roms) for c in tr.update([_rep(k, rom_deg=rom)])]
    assert _events(events) == [
        (pb.CUE_KIND_SHORT_RANGE, True, 1, 2),
        (pb.CUE_KIND_SHORT_RANGE, False, 1, 2),
        (pb.CUE_KIND_SHORT_RANGE, True, 1, 5),
    ]
    first, clear, _ = events
    assert math.degrees(first.range_of_motion_rad) == pytest.approx(70.0)
    assert math.degrees(first.target_range_of_motion_rad) == pytest.approx(80.0)
    assert clear.cleared_t_device_ns == 40 * S and clear.cleared_by_repetition_number == 4
    assert clear.text == "SHORT RANGE: 70° of motion, target 80° (set 1, repetition 2), cleared by repetition 4"
    (end,) = tr.update([_set(5)])
    assert (end.active, end.repetition_number, end.cleared_t_device_ns) == (False, 5, 100 * S)


def test_set_complete_cue_at_the_prescribed_repetition() -> None:
    tr = CueTracker(Prescription(repetitions_per_set=3))
    events = [c for k in range(5) for c in tr.update([_rep(k)])]
    assert _events(events) == [(pb.CUE_KIND_SET_COMPLETE, True, 1, 3)], "raised once, at the third repetition"
    assert (events[0].repetitions, events[0].prescribed_repetitions) == (3, 3)
    assert events[0].text == "SET COMPLETE: 3 of 3 repetitions done (set 1, repetition 3)"


def test_the_muscle_level_measure_follows_the_brachialis_loss() -> None:
    rx = Prescription(velocity_loss_stop_pct=20.0, velocity_loss_measure="muscle")
    tr = CueTracker(rx)
    assert tr.update([_rep(0), _rep(1, loss=25.0, bra_loss=12.0)]) == [], "the body level is not the measure"
    (c,) = tr.update([_rep(2, loss=18.0, bra_loss=22.5)])
    assert (c.measure, c.velocity_loss_pct, c.repetition_number) == (pb.VELOCITY_LOSS_MEASURE_MUSCLE, 22.5, 3)
    assert cue_text(c).startswith("END THE SET: brachialis velocity loss 22.5 %")


def test_cue_messages_get_headers_and_survive_the_codec() -> None:
    tr = CueTracker(Prescription(repetitions_per_set=1))
    msgs = cue_messages(ward="w", bed="7", mode=pb.GENERATION_MODE_TEST, first_batch_seq=4, cues=tr.update([_rep(0)]))
    back = codec.decode(codec.encode(msgs[0]), pb.Cue, key="musclemon/w/bed/7/cue")
    assert (back.header.bed, back.header.batch_seq, back.header.message_type) == ("7", 4, "musclemon.v2.Cue")
    assert back.kind == pb.CUE_KIND_SET_COMPLETE and back.active


# ---- a fatiguing simulated patient, through the estimator's own path (BedState, the real chain) --------------


def _real_factory(setup, rate_hz=None):
    from musclemon.estimator.service import real_chain_factory

    return real_chain_factory(setup, rate_hz)


@pytest.fixture(scope="module")
def estimated() -> list[tuple[int, list]]:
    """(raw batch index, outputs) of each batch of the fatiguing trial, then the bed going offline (-1)."""
    bed = BedState("w", "1", _real_factory, Counters())
    bed.on_alive(True)
    bed.on_setup(setup_message("w", "1"), via="query")
    out = [(i, bed.on_raw(m)) for i, m in enumerate(raw_batches("w", "1", seconds=33.0))]
    out.append((-1, bed.on_alive(False)))
    return out


def test_a_velocity_loss_crossing_raises_its_cue_with_the_crossing_repetition(estimated) -> None:
    reps = [
        (i, o.message.repetition)
        for i, outs in estimated
        for o in outs
        if o.stream == Stream.SUMMARY and o.message.WhichOneof("kind") == "repetition"
    ]
    cues = [(i, o.message) for i, outs in estimated for o in outs if o.stream == Stream.CUE]
    assert len(reps) == 5 and [r.rep_index for _, r in reps] == [0, 1, 2, 3, 4]
    loss = [r.velocity_loss_pct for _, r in reps]
    assert loss == sorted(loss) and loss[-1] > 35.0, f"the simulated fatigue: velocity loss grows, {loss}"
    crossing = next(k for k, x in enumerate(loss) if x >= STOP_PCT)
    assert crossing > 0
    vl = [(i, c) for i, c in cues if c.kind == pb.CUE_KIND_VELOCITY_LOSS]
    assert [c.active for _, c in vl] == [True, False], "raised once, cleared once"
    (i_raise, raised), (i_clear, cleared) = vl
    assert raised.repetition_number == crossing + 1 and raised.set_number == 1
    assert i_raise == reps[crossing][0], "the cue is published with the crossing repetition's own summary"
    assert i_raise < reps[crossing + 1][0], "within one repetition: before the next repetition ends"
    assert raised.velocity_loss_pct == pytest.approx(loss[crossing]) and raised.velocity_loss_stop_pct == STOP_PCT
    assert raised.raised_t_device_ns == reps[crossing][1].t_end_device_ns
    sets = [
        o.message.set
        for _, outs in estimated
        for o in outs
        if o.stream == Stream.SUMMARY and o.message.WhichOneof("kind") == "set"
    ]
    assert len(sets) == 1 and i_clear >= 0, "the set ended 10 s after the band went slack, not at the bed's exit"
    assert cleared.cleared_t_device_ns == sets[0].t_closed_device_ns > reps[-1][1].t_end_device_ns + 9 * S
    assert raised.header.bed == "1" and raised.header.mode == pb.GENERATION_MODE_TEST


def test_set_complete_and_short_range_cues_of_the_trial(estimated) -> None:
    cues = [c for _, outs in estimated for o in outs if o.stream == Stream.CUE for c in [o.message]]
    done = [c for c in cues if c.kind == pb.CUE_KIND_SET_COMPLETE]
    assert [(c.active, c.repetition_number, c.repetitions) for c in done] == [(True, REPS, REPS), (False, REPS, REPS)]
    short = [c for c in cues if c.kind == pb.CUE_KIND_SHORT_RANGE]
    assert [(c.active, c.repetition_number) for c in short] == [(True, 1), (False, 1)], "62° < 70° from the start"
    assert math.degrees(short[0].range_of_motion_rad) == pytest.approx(62.0, abs=1.5)
    assert math.degrees(short[0].target_range_of_motion_rad) == pytest.approx(TARGET_ROM_DEG)
    assert [c.header.batch_seq for c in cues] == list(range(len(cues))), "the cue key's own gap-free count"


def test_the_brachialis_velocity_loss_is_its_concentric_shortening_velocity_against_the_sets_best() -> None:
    from musclemon.model.chain import run_offline

    setup = setup_with_prescription()
    batches = raw_batches("w", "1", seconds=33.0)
    t_ns = np.concatenate([np.asarray(b.t_device_ns) for b in batches])
    force = np.concatenate([np.asarray(b.force_n) for b in batches])
    res = run_offline(setup, t_ns * 1e-9, force)
    reps = [s for s in res.summaries if isinstance(s, pb.RepetitionSummary)]
    bra = res.muscles.fiber_velocity_m_s[:, list(setup_names()).index("BRA")]
    means = []
    for r in reps:
        t_peak = r.t_start_device_ns + round(r.concentric_duration_s * 1e9)
        sel = (t_ns >= r.t_start_device_ns) & (t_ns <= t_peak)
        means.append(float(np.nanmean(bra[sel])))
        assert r.mean_concentric_bra_velocity_m_s == pytest.approx(means[-1], rel=1e-9)
    assert min(means) > 0, "the brachialis shortens while the elbow flexes (eq. 9, + shortening)"
    best = np.maximum.accumulate(means)
    want = 100.0 * (1.0 - np.asarray(means) / best)
    np.testing.assert_allclose([r.bra_velocity_loss_pct for r in reps], want, rtol=1e-9, atol=1e-9)
    body = np.array([r.velocity_loss_pct for r in reps])
    assert np.all(np.abs(want - body) < 5.0), f"muscle and body levels agree to a few % here: {want} vs {body}"
    assert any(isinstance(s, pb.Cue) for s in res.summaries), "offline estimation raises the cues too"


def setup_names() -> tuple[str, ...]:
    from musclemon.estimator.outputs import MUSCLE_NAMES

    return MUSCLE_NAMES


# ---- a recording's cues, read back (a real MCAP file) ---------------------------------------------------


def test_read_cues_pairs_raise_and_clear_in_a_real_file_and_the_section_lists_them(tmp_path) -> None:
    from musclemon.clinic.report_cues import cues_section
    from musclemon.recording import RecordingWriter, read_cues

    tr = CueTracker(Prescription(velocity_loss_stop_pct=20.0, repetitions_per_set=2))
    events = tr.update([_rep(0), _rep(1, loss=22.0)]) + tr.update([_set(2, closed_s=33.0)])
    assert [(c.kind, c.active) for c in events] == [
        (pb.CUE_KIND_VELOCITY_LOSS, True),
        (pb.CUE_KIND_SET_COMPLETE, True),
        (pb.CUE_KIND_VELOCITY_LOSS, False),
        (pb.CUE_KIND_SET_COMPLETE, False),
    ]
    msgs = cue_messages(ward="w", bed="3", mode=pb.GENERATION_MODE_TEST, first_batch_seq=0, cues=events)
    t0 = 1_797_000_000_000_000_000
    for k, m in enumerate(msgs):
        m.header.publish_time_ns = t0 + k * S
    # bed 4's recording began while its cue stood: only the clear is in the file
    orphan = cue_messages(ward="w", bed="4", mode=pb.GENERATION_MODE_TEST, first_batch_seq=7, cues=[events[3]])[0]
    orphan.header.publish_time_ns = t0 + 9 * S
    path = tmp_path / "cues.mcap"
    key3, key4 = keys_for("3"), keys_for("4")
    with RecordingWriter(path) as w:
        for k, m in enumerate(msgs):
            w.write_message(key3, m, log_time_ns=t0 + k * S)
            if k == 0:
                w.write_message(key3, m, log_time_ns=t0 + k * S + 1)  # delivered twice: read once
        w.write_message(key4, orphan, log_time_ns=t0 + 9 * S)
        w.write(key3, pb.Cue, b"\x0a\x02\x08\x09", log_time_ns=t0 + 10 * S, publish_time_ns=t0 + 10 * S)
    undecodable: list[str] = []
    cues = read_cues(path, undecodable=undecodable)
    assert [(c.bed, c.raised.kind, c.standing) for c in cues] == [
        ("3", pb.CUE_KIND_VELOCITY_LOSS, False),
        ("3", pb.CUE_KIND_SET_COMPLETE, False),
        ("4", pb.CUE_KIND_SET_COMPLETE, False),
    ]
    vl = cues[0]
    assert (vl.raised_utc_ns, vl.cleared_utc_ns) == (t0, t0 + 2 * S)
    assert vl.raised.active and vl.cleared is not None and vl.cleared.cleared_t_device_ns == 33 * S
    assert cues[2].raised_utc_ns is None and cues[2].raised.active, "an orphan clear: no raise time"
    assert len(undecodable) == 1 and "musclemon/w/bed/3/cue" in undecodable[0]
    page = cues_section([path])
    assert page.count("<tr><td>") == 3 and "1 cue message(s) could not be decoded" in page
    row = "<td>3</td><td>1</td><td>2</td><td>velocity loss</td><td>velocity loss 22.0 %</td><td>stop at 20 %</td>"
    assert row in page
    assert "(the set ended, 13.0 s after it was raised)" in page


def keys_for(bed: str) -> str:
    from musclemon import keys

    return keys.cue_key("w", bed)
