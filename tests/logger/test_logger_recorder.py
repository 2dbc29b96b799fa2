"""The logger's file side without a bus: bad input is counted and recorded, gaps are exact, setups
describe every file, and a failing disk buffers, counts and resumes."""

from __future__ import annotations

from pathlib import Path

import pytest

from musclemon import keys
from musclemon.bus.service import Counters
from musclemon.errors import RecordingError
from musclemon.logger.gaps import GapTracker, peek_header, tracked
from musclemon.logger.recorder import Recorder, RecorderSettings
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import METADATA_NAME, read_messages, scan
from musclemon.recording.naming import recordings_of
from musclemon.recording.policy import EstimatePolicy

from helpers.batches import sine_raw_batch
from helpers.logger_bus import WARD, events, other_msgs, setup_msg

RAW = keys.raw_key(WARD, "3")


def make(tmp_path: Path, **kw) -> tuple[Recorder, Counters, list[pb.Event]]:
    counters = Counters()
    published: list[pb.Event] = []
    s = RecorderSettings(out_dir=tmp_path, ward=WARD, instance="t", keys_expr=keys.ward_expr(WARD), **kw)
    rec = Recorder(s, counters, publish_event=published.append)
    rec.start()
    return rec, counters, published


def test_peek_header_reads_only_the_header() -> None:
    data = codec.encode(sine_raw_batch(42))
    h = peek_header(data)
    assert h is not None and h.batch_seq == 42 and h.message_type == "musclemon.v2.RawBatch"
    assert peek_header(b"") is None and peek_header(b"\x12\x00") is None
    assert peek_header(b"\x0a\xff\xff\xff\xff\xff\xff") is None, "an endless varint is no header"
    assert peek_header(b"\x0a\x10abc") is None, "a length beyond the payload is no header"


def test_gap_tracker_ranges_and_resets() -> None:
    g = GapTracker()
    assert g.see(RAW, "a", 0) is None and g.see(RAW, "a", 1) is None
    gap = g.see(RAW, "a", 5)
    assert (gap.first_seq, gap.last_seq, gap.count) == (2, 4, 3)
    assert g.see(RAW, "a", 0) is None, "a restarted count is no gap"
    assert g.see(RAW, "b", 7) is None, "the first message of a source is no gap"
    g.seed(RAW, "c", 9)
    assert g.see(RAW, "c", 12).first_seq == 10
    assert tracked(RAW) and not tracked(keys.setup_key(WARD, "3")) and not tracked("x/y")


def _at(i: int, publish_ns: int, mode: int = pb.GENERATION_MODE_LIVE) -> bytes:
    msg = sine_raw_batch(i)
    msg.header.publish_time_ns = publish_ns
    msg.header.mode = mode
    return codec.encode(msg)


def test_a_late_message_is_written_where_it_belongs_and_a_restart_is_still_a_restart(tmp_path) -> None:
    """A history reply that comes after the first live samples (a subscriber starting under load): the older
    messages are late, not a restarted count, so no false gap, and the file reads in order."""
    rec, counters, _ = make(tmp_path)
    t0, dt = 10**18, 10**8
    for i in [*range(12, 30), *range(0, 12), *range(30, 36)]:  # 12..29 live first, then the history 0..11
        rec.handle(RAW, _at(i, t0 + i * dt), t0 + 40 * dt + i)
    rec.handle(RAW, _at(0, t0 + 100 * dt), t0 + 100 * dt)  # published after the last: a restart
    rec.handle(RAW, _at(1, t0 + 101 * dt), t0 + 101 * dt)
    for i in (0, 1, 2):  # a replay looping over recorded publish times: a loop, not late
        rec.handle(RAW, _at(i, t0 + i * dt, pb.GENERATION_MODE_REPLAY), t0 + 200 * dt + i)
    rec.close()
    (f,) = recordings_of(tmp_path, WARD)
    seqs = [m.decode().header.batch_seq for m in read_messages(f) if m.topic == RAW]
    assert seqs == [*range(36), 0, 1, 0, 1, 2], "by log time: the late ones before 12, the restart and the loop after"
    assert counters.get("late_messages") == 12 and events(f, "gap") == []


def test_bad_payloads_and_unknown_keys_are_counted_and_recorded(tmp_path) -> None:
    rec, counters, published = make(tmp_path)
    rec.handle(RAW, b"\xff\xfe", 10**18)  # not protobuf
    rec.handle(RAW, codec.encode(setup_msg()), 10**18 + 1)  # a Setup on the raw key
    rec.handle(RAW, b"\xff", 10**18 + 2)  # second bad one on the key: counted only
    rec.handle(keys.bed_alive_key(WARD, "3", "acquisition"), b"x", 10**18 + 3)
    rec.handle(RAW, codec.encode(sine_raw_batch(0)), 10**18 + 4)
    rec.close()
    assert counters.get("decode_errors") == 3 and counters.get("unknown_keys") == 1
    assert counters.get("messages_written") == 1
    (f,) = recordings_of(tmp_path, WARD)
    errs = events(f, "decode_error")
    assert len(errs) == 1 and errs[0].key == RAW and "no header" in errs[0].text
    unknown = events(f, "unknown_key")
    assert unknown and "no message is published on bed_alive keys" in unknown[0].text
    assert [m.topic for m in read_messages(f) if m.schema_name == "musclemon.v2.RawBatch"] == [RAW]
    assert {e.kind for e in published} >= {"file_opened", "decode_error", "unknown_key", "file_closed"}


def test_wrong_schema_version_is_refused_by_name(tmp_path) -> None:
    rec, _, _ = make(tmp_path)
    msg = sine_raw_batch(0)
    msg.header.schema_version = 3
    rec.handle(RAW, msg.SerializeToString(), 10**18)
    old = sine_raw_batch(1)
    old.header.message_type, old.header.schema_version = "musclemon.v1.RawBatch", 1  # a v1 acquisition's batch
    rec.handle(keys.raw_key(WARD, "9"), old.SerializeToString(), 10**18 + 1)  # one event per key
    rec.close()
    (f,) = recordings_of(tmp_path, WARD)
    errs = [e.text for e in events(f, "decode_error")]
    assert "schema version 3, this logger reads 2" in errs[0]
    assert "payload is a musclemon.v1.RawBatch of schema musclemon.v1; this musclemon reads musclemon.v2" in errs[1]


def test_every_file_carries_the_setups_known_so_far(tmp_path) -> None:
    rec, _, _ = make(tmp_path, rotate_bytes=3000, chunk_size_bytes=1000)
    rec.handle(keys.setup_key(WARD, "3"), codec.encode(setup_msg("3")), 10**18)
    for i in range(40):
        rec.handle(RAW, codec.encode(sine_raw_batch(i)), 10**18 + i + 1)
    rec.close()
    files = recordings_of(tmp_path, WARD)
    assert len(files) >= 3
    for f in files:
        meta = dict(scan(f).metadata)
        assert meta["setup/3"]["sha256"] == setup_msg().sha256, f"{f.name} must describe bed 3's setup"
        assert meta["musclemon"]["ward"] == WARD
    assert dict(scan(files[1]).metadata)["musclemon"]["previous_file"] == files[0].name


def test_a_bed_seen_without_its_setup_is_asked_for_until_it_comes_and_a_file_without_it_says_so(tmp_path) -> None:
    """The start query can miss (routing not settled, a short-lived logger): each bed is asked for on its own."""
    clock = [0]
    counters = Counters()
    s = RecorderSettings(
        out_dir=tmp_path,
        ward=WARD,
        instance="t",
        keys_expr=keys.ward_expr(WARD),
        setup_retry_s=2.0,
        rotate_bytes=5000,
        chunk_size_bytes=1000,
    )
    rec = Recorder(s, counters, mono_ns=lambda: clock[0])
    rec.start()
    assert rec.setup_requests() == []
    rec.handle(RAW, codec.encode(sine_raw_batch(0)), 10**18)
    bed4 = keys.bed_status_key(WARD, "4", "acquisition")
    rec.handle(bed4, codec.encode(other_msgs("4")[bed4]), 10**18)
    rec.handle(
        keys.service_status_key(WARD, "estimator", "e1"),
        codec.encode(other_msgs()[keys.service_status_key(WARD, "estimator", "e1")]),
        10**18,
    )
    assert rec.setup_requests() == ["3", "4"], "each bed at first sight; a ward-level key names no bed"
    rec.handle(RAW, codec.encode(sine_raw_batch(1)), 10**18 + 1)
    assert rec.setup_requests() == [], "not again before setup_retry_s"
    clock[0] = int(2.5e9)
    assert rec.setup_requests() == ["3"], "bed 3 is sending again; bed 4 has gone quiet and is not asked"
    assert rec.missing_setups() == ["3", "4"]
    rec.handle_setup_reply(keys.setup_key(WARD, "3"), codec.encode(setup_msg("3")), 10**18 + 2)
    for i in range(2, 60):  # rotates: the next files hold bed 3's setup and no bed 4
        rec.handle(RAW, codec.encode(sine_raw_batch(i)), 10**18 + i + 1)
    clock[0] = int(9e9)
    assert rec.setup_requests() == [] and rec.missing_setups() == []
    rec.close()
    files = recordings_of(tmp_path, WARD)
    assert len(files) >= 2 and counters.get("setup_queries") == 3
    first = events(files[0], "setup_missing")
    assert [e.key for e in first] == [keys.setup_key(WARD, "4")], "bed 3's setup came into the first file"
    assert "bed 4" in first[0].text and "cannot be recomputed" in first[0].text
    assert dict(scan(files[0]).metadata)["setup/3"]["sha256"] == setup_msg("3").sha256
    for f in files[1:]:
        assert events(f, "setup_missing") == [] and "setup/3" in dict(scan(f).metadata)
    assert counters.get("setups_missing") == 1


def test_a_failing_disk_buffers_then_resumes_with_gap_and_drop_events(tmp_path, monkeypatch) -> None:
    now = [0]
    counters = Counters()
    s = RecorderSettings(out_dir=tmp_path, ward=WARD, instance="t", keys_expr="x", retry_s=1.0, buffer_messages=5)
    rec = Recorder(s, counters, mono_ns=lambda: now[0])
    rec.start()
    for i in range(3):
        rec.handle(RAW, codec.encode(sine_raw_batch(i)), 10**18 + i)
    w = rec.writer
    real_write = w.write

    def broken(*a, **kw):
        raise RecordingError(f"cannot write {w.path}: No space left on device (disk full or file size limit reached)")

    monkeypatch.setattr(w, "write", broken)
    rec.handle(RAW, codec.encode(sine_raw_batch(3)), 10**18 + 3)
    assert rec.level == pb.LEVEL_ERROR and "No space left on device" in rec.text and "retrying every 1 s" in rec.text
    assert rec.writer is None and counters.get("write_errors") >= 1
    # the open chunk (0, 1, 2) and the failed 3 wait in the buffer; 4 fills it to 5; 5..11 are dropped
    assert counters.get("messages_rewritten") == 4
    for i in range(4, 12):
        rec.handle(RAW, codec.encode(sine_raw_batch(i)), 10**18 + i)
    assert counters.get("messages_dropped") == 7
    rec.tick()  # too early to retry
    assert rec.writer is None
    now[0] = 2 * 10**9
    rec.tick()
    assert rec.writer is not None and rec.level == pb.LEVEL_INFO
    assert real_write is not None
    rec.handle(RAW, codec.encode(sine_raw_batch(12)), 10**18 + 12)
    rec.close()
    files = recordings_of(tmp_path, WARD)
    assert len(files) == 2
    assert not scan(files[0]).complete, "the broken file was abandoned, not finished"
    seqs = [m.decode().header.batch_seq for m in read_messages(files) if m.topic == RAW]
    assert seqs == [0, 1, 2, 3, 4, 12], "the open chunk and the buffer are written after the disk recovers"
    (dropped,) = events(files[1], "dropped")
    assert "7 messages dropped" in dropped.text
    (gap,) = events(files[1], "gap")
    assert (gap.key, gap.first_seq, gap.last_seq) == (RAW, 5, 11), "the dropped ones are a gap with their range"


def test_start_reads_the_previous_file_to_find_gaps_across_a_restart(tmp_path) -> None:
    rec, _, _ = make(tmp_path)
    for i in range(5):
        rec.handle(RAW, codec.encode(sine_raw_batch(i)), 10**18 + i)
    rec.close()
    rec2, counters, _ = make(tmp_path)
    assert rec2.resumed_from == recordings_of(tmp_path, WARD)[0]
    rec2.handle(RAW, codec.encode(sine_raw_batch(9)), 10**18 + 100)
    rec2.close()
    (gap,) = events(recordings_of(tmp_path, WARD)[-1], "gap")
    assert (gap.key, gap.first_seq, gap.last_seq) == (RAW, 5, 8) and counters.get("gap_messages") == 4


@pytest.mark.parametrize("bad", ["", "a b", "x/y"])
def test_cli_rejects_bad_ward_ids(bad, capsys) -> None:
    from musclemon.logger.main import build_parser, config_from_args

    parser = build_parser()
    with pytest.raises(SystemExit) as e:
        config_from_args(parser, parser.parse_args(["--out", "/tmp/x", "--ward", bad]))
    assert e.value.code == 2 and "ward id" in capsys.readouterr().err


def test_cli_rejects_non_positive_sizes(capsys) -> None:
    from musclemon.logger.main import build_parser, config_from_args

    parser = build_parser()
    with pytest.raises(SystemExit) as e:
        config_from_args(parser, parser.parse_args(["--out", "/tmp/x", "--rotate-mb", "0"]))
    assert e.value.code == 2 and "argument --rotate-mb: must be positive, got 0" in capsys.readouterr().err


def test_setup_reply_on_the_querys_wildcard_key_is_filed_under_the_beds_key(tmp_path) -> None:
    """The acquisition answers on the query's own key expression (musclemon/<ward>/bed/*/setup)."""
    rec, counters, _ = make(tmp_path)
    wildcard = keys.stream_expr(WARD, keys.Stream.SETUP)
    rec.handle_setup_reply(wildcard, codec.encode(setup_msg("4")), 10**18)
    no_bed = setup_msg("4")
    no_bed.header.bed = ""
    rec.handle_setup_reply(wildcard, codec.encode(no_bed), 10**18 + 1)
    rec.close()
    (f,) = recordings_of(tmp_path, WARD)
    assert [m.topic for m in read_messages(f) if m.schema_name == "musclemon.v2.Setup"] == [keys.setup_key(WARD, "4")]
    assert "setup/4" in dict(scan(f).metadata)
    assert counters.get("unknown_keys") == 1 and "names no bed" in events(f, "unknown_key")[0].text


def test_resume_reads_a_torn_previous_file(tmp_path) -> None:
    """After a SIGKILL the newest file has no summary; the restarted logger still reads its closed chunks."""
    rec, _, _ = make(tmp_path, chunk_size_bytes=1200)  # ~4 batches a chunk: 30 leave an open chunk
    for i in range(30):
        rec.handle(RAW, codec.encode(sine_raw_batch(i)), 10**18 + i)
    rec.writer.abandon()  # killed: no finish(); the open chunk is lost
    torn = recordings_of(tmp_path, WARD)[0]
    last = max(m.decode().header.batch_seq for m in read_messages(torn) if m.topic == RAW)
    assert not scan(torn).complete and 0 < last < 29
    rec2, _, _ = make(tmp_path)
    assert rec2.resumed_from == torn
    rec2.handle(RAW, codec.encode(sine_raw_batch(40)), 10**18 + 100)
    rec2.close()
    (gap,) = events(recordings_of(tmp_path, WARD)[-1], "gap")
    assert (gap.first_seq, gap.last_seq) == (last + 1, 39), "the lost open chunk and the pause are one gap"


def test_backfill_fills_a_hole_and_a_rewritten_chunk_does_not_reopen_it(tmp_path, monkeypatch) -> None:
    """With backfill on, a hole waits for its cache query; what comes back is written once, even when the
    chunk holding it must be written again after a disk error (it is not seen by the gap tracker twice)."""
    now = [0]
    counters = Counters()
    s = RecorderSettings(out_dir=tmp_path, ward=WARD, instance="t", keys_expr="x", retry_s=1.0, backfill=True)
    rec = Recorder(s, counters, mono_ns=lambda: now[0])
    rec.start()
    for i in (0, 1, 2, 6):  # 3..5 missed
        rec.handle(RAW, codec.encode(sine_raw_batch(i)), 10**18 + i)
    ((key, query),) = rec.backfill_requests()
    assert key == RAW and counters.get("gaps") == 0, "not lost yet: the caches are asked first"
    for i in (3, 4, 5, 4):  # the cache's copies (4 twice: a second publisher's cache)
        rec.handle_backfill(RAW, codec.encode(sine_raw_batch(i)), 10**18 + 100 + i)
    rec.backfill_done(key, query, 10**18 + 200)
    assert counters.get("messages_recovered") == 3 and counters.get("backfill_unneeded") == 1
    w = rec.writer

    def broken(*a, **kw):
        raise RecordingError(f"cannot write {w.path}: No space left on device")

    monkeypatch.setattr(w, "write", broken)
    rec.handle(RAW, codec.encode(sine_raw_batch(7)), 10**18 + 7)  # fails: the open chunk goes back to the buffer
    assert rec.writer is None
    now[0] = 2 * 10**9
    rec.tick()  # a new file: the open chunk (with the recovered 3..5) is written again
    rec.handle(RAW, codec.encode(sine_raw_batch(8)), 10**18 + 8)
    assert rec.backfill_requests() == [], "no hole reopened by the rewrite"
    rec.close()
    files = recordings_of(tmp_path, WARD)
    seqs = sorted({m.decode().header.batch_seq for m in read_messages(files) if m.topic == RAW})
    assert seqs == list(range(9))
    assert events(files, "gap") == [] and counters.get("gaps") == 0
    # (its `recovered` event was in the abandoned file's open chunk: events are published on the bus too)
    assert counters.get("gaps_recovered") == 1 and counters.get("gaps_detected") == 1


@pytest.mark.parametrize("policy", list(EstimatePolicy))
def test_the_policy_decides_which_streams_are_written_and_names_itself(tmp_path, policy) -> None:
    rec, counters, _ = make(tmp_path, record_estimates=policy)
    others = other_msgs()
    for i in range(3):
        rec.handle(RAW, codec.encode(sine_raw_batch(i)), 10**18 + i)
    for j, (key, msg) in enumerate(others.items()):
        rec.handle(key, codec.encode(msg), 10**18 + 10 + j)
    rec.close()
    (f,) = recordings_of(tmp_path, WARD)
    topics = scan(f).topics
    estimates = {keys.kinematics_key(WARD, "3"), keys.muscles_key(WARD, "3")}
    kept = {k for k in others if k not in estimates}
    assert kept and topics[RAW][1] == 3 and all(topics[k][1] == 1 for k in kept), "every other stream in full"
    meta = dict(scan(f).metadata)[METADATA_NAME]
    if policy is EstimatePolicy.RECOMPUTE:
        assert not estimates & set(topics), "the recompute policy writes no estimate"
        assert counters.get("messages_not_recorded") == 2
        assert (meta["record_estimates"], meta["streams_omitted"]) == ("recompute", "kinematics,muscles")
    else:
        assert all(topics[k][1] == 1 for k in estimates) and counters.get("messages_not_recorded") == 0
        assert (meta["record_estimates"], meta["streams_omitted"]) == ("full", "")
