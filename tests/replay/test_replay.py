"""musclemon replay: recorded messages back on a real bus, marked REPLAY, with their timing."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from musclemon import keys
from musclemon.errors import InvalidIdError, KeyParseError
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import RecordingWriter, read_messages
from musclemon.recording.reader import message_class_for
from musclemon.replay import main as rp

from helpers.batches import sine_raw_batch
from helpers.logger_bus import WARD, other_msgs, setup_msg
from helpers.waiting import wait_for

T0 = 1_797_000_000_000_000_000
RAW = keys.raw_key(WARD, "3")
SETUP = keys.setup_key(WARD, "3")
KIN = keys.kinematics_key(WARD, "3")


def make_session(path: Path, *, n_raw: int = 30, spacing_ms: float = 20.0) -> Path:
    """A recording: the setup, then ``n_raw`` raw batches every ``spacing_ms``, the other streams once."""
    with RecordingWriter(path) as w:
        w.write_message(SETUP, setup_msg(), log_time_ns=T0)
        for i in range(n_raw):
            t = T0 + 1_000_000 + int(i * spacing_ms * 1e6)
            w.write_message(RAW, sine_raw_batch(i), log_time_ns=t)
        for k, (key, msg) in enumerate(other_msgs().items()):
            w.write_message(key, msg, log_time_ns=T0 + 2_000_000 + k)
    return path


class Collector:
    def __init__(self, session, expr: str) -> None:
        self.got: list[tuple[str, bytes, int]] = []
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(expr, self._on)

    def _on(self, sample) -> None:
        with self._lock:
            self.got.append((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns()))

    def keys(self) -> set[str]:
        with self._lock:
            return {k for k, _, _ in self.got}

    def on(self, key: str) -> list[tuple[bytes, int]]:
        with self._lock:
            return [(d, t) for k, d, t in self.got if k == key]


def run_replay(session, cfg: rp.ReplayConfig) -> rp.ReplayStats:
    cfg.progress = False
    cfg.keyboard = False
    cfg.linger_s = 0.0
    cfg.preroll_s = 0.0
    return rp.replay(cfg, threading.Event(), session)


def _wait_match(session, key: str) -> None:
    probe = session.declare_publisher(key)
    wait_for(lambda: probe.matching_status.matching, 10, what=f"subscriber on {key}")
    probe.undeclare()


# ---- pure parts ---------------------------------------------------------------------------------


def test_marking_sets_replay_mode_and_keeps_everything_else(tmp_path) -> None:
    p = make_session(tmp_path / "a.mcap", n_raw=2)
    m = next(x for x in read_messages(p) if x.topic == RAW)
    key, data = rp.mark_replayed(m)
    assert key == RAW
    got = codec.decode(data, pb.RawBatch)
    orig = m.decode()
    assert orig.header.mode == pb.GENERATION_MODE_LIVE and got.header.mode == pb.GENERATION_MODE_REPLAY
    got.header.mode = orig.header.mode
    assert got == orig, "only header.mode may change"
    key, data = rp.mark_replayed(m, ward="w9", beds={"3": "7"})
    got = codec.decode(data, pb.RawBatch)
    assert key == keys.raw_key("w9", "7") and (got.header.ward, got.header.bed) == ("w9", "7")
    assert list(got.seq) == list(orig.seq) and list(got.force_n) == list(orig.force_n)


def test_remap_builds_keys_of_every_replayed_kind() -> None:
    beds = {"3": "7"}
    assert rp.remap_key(keys.bed_status_key(WARD, "3", "acquisition"), ward="w2", beds=beds) == keys.bed_status_key(
        "w2", "7", "acquisition"
    )
    assert rp.remap_key(keys.service_status_key(WARD, "estimator", "e1"), ward="w2", beds=beds) == (
        keys.service_status_key("w2", "estimator", "e1")
    )
    assert rp.remap_key(RAW, ward=None, beds={"4": "5"}) == RAW
    with pytest.raises(KeyParseError, match="command keys are not replayed"):
        rp.remap_key(keys.command_key(WARD, "3", "retare"), ward="w2", beds={})
    assert rp._parse_bed_map(["3=7", " 4 = 8 "]) == {"3": "7", "4": "8"}
    with pytest.raises(InvalidIdError, match="expected OLD=NEW"):
        rp._parse_bed_map(["3"])
    with pytest.raises(InvalidIdError, match="contains"):
        rp._parse_bed_map(["3=a*b"])


def test_default_selection_is_raw_and_setup_only() -> None:
    keep = rp.make_topic_filter(rp.ReplayConfig(files=[]))
    assert keep(RAW) and keep(SETUP)
    assert not keep(KIN) and not keep(keys.service_status_key(WARD, "logger", "x"))
    assert rp.make_topic_filter(rp.ReplayConfig(files=[], all_streams=True))(KIN)
    only = rp.make_topic_filter(rp.ReplayConfig(files=[], keys_expr=keys.stream_expr(WARD, keys.Stream.KINEMATICS)))
    assert only(KIN) and not only(RAW)


@pytest.mark.parametrize(
    ("argv", "msg"),
    [
        (["--rate", "0"], "argument --rate: must be positive, got 0"),
        (["--start-offset", "-1"], "argument --start-offset: must not be negative, got -1"),
        (["--remap-bed", "3"], "expected OLD=NEW"),
        (["--remap-ward", "a/b"], "contains '/'"),
        (["--keys", "a//b"], "not a valid key expression"),
    ],
)
def test_bad_arguments_exit_2_naming_the_value(tmp_path, capsys, argv, msg) -> None:
    p = make_session(tmp_path / "a.mcap", n_raw=1)
    with pytest.raises(SystemExit) as e:
        rp.main([str(p), *argv])
    assert e.value.code == 2
    assert msg in capsys.readouterr().err


def test_missing_file_exits_2(capsys, tmp_path) -> None:
    with pytest.raises(SystemExit) as e:
        rp.main([str(tmp_path / "nope.mcap")])
    assert e.value.code == 2 and "nope.mcap: no such file" in capsys.readouterr().err


# ---- on the bus ---------------------------------------------------------------------------------


def test_replay_publishes_raw_and_setup_marked_with_original_timing(tmp_path, peer_factory) -> None:
    p = make_session(tmp_path / "a.mcap", n_raw=30, spacing_ms=20.0)
    pub_s, sub_s = peer_factory(), peer_factory()
    col = Collector(sub_s, keys.ward_expr(WARD))
    _wait_match(pub_s, RAW)
    stats = run_replay(pub_s, rp.ReplayConfig(files=[p]))
    wait_for(lambda: len(col.on(RAW)) == 30, 10, what="30 raw batches")
    assert col.keys() == {RAW, SETUP}, "by default only raw and setup are replayed"
    assert stats.messages == 31
    originals = [m.decode() for m in read_messages(p, topic_filter=lambda t: t == RAW)]
    for (data, _), orig in zip(col.on(RAW), originals, strict=True):
        msg = codec.decode(data, pb.RawBatch)
        assert msg.header.mode == pb.GENERATION_MODE_REPLAY
        assert list(msg.seq) == list(orig.seq) and msg.header.publish_time_ns == orig.header.publish_time_ns
    arrivals = [t for _, t in col.on(RAW)]
    span_ms = (arrivals[-1] - arrivals[0]) / 1e6
    # generous bounds: other processes share the test machine; a wrong rate (x2, x0.5) still fails
    assert 0.9 * 580 < span_ms < 1.3 * 580, f"30 batches 20 ms apart arrived over {span_ms:.1f} ms"
    assert stats.percentile_ms(50) < 2.0, f"median lateness {stats.percentile_ms(50):.2f} ms"


def test_rate_offset_duration_and_all(tmp_path, peer_factory) -> None:
    p = make_session(tmp_path / "a.mcap", n_raw=40, spacing_ms=10.0)
    pub_s, sub_s = peer_factory(), peer_factory()
    col = Collector(sub_s, keys.ward_expr(WARD))
    _wait_match(pub_s, RAW)
    t = time.monotonic()
    stats = run_replay(pub_s, rp.ReplayConfig(files=[p], rate=4.0, all_streams=True))
    took = time.monotonic() - t
    assert took < 0.39 / 2, f"rate 4 replayed 0.39 s of recording in {took:.2f} s"
    wait_for(lambda: len(col.on(RAW)) == 40, 10, what="40 raw batches")
    assert set(other_msgs()) | {RAW, SETUP} == col.keys(), "--all replays every stream"
    assert stats.messages == 40 + 1 + len(other_msgs())
    # 0.1 s offset, 0.1 s duration: raw batches at 1 ms + i*10 ms within [100, 200] ms → i = 10..19
    col2 = Collector(sub_s, RAW)
    _wait_match(pub_s, RAW)
    run_replay(pub_s, rp.ReplayConfig(files=[p], start_offset_s=0.1, duration_s=0.1, as_fast_as_possible=True))
    wait_for(lambda: len(col2.on(RAW)) >= 10, 10, what="windowed batches")
    seqs = [codec.decode(d, pb.RawBatch).header.batch_seq for d, _ in col2.on(RAW)]
    assert seqs == list(range(10, 20)), seqs


def test_setup_is_served_to_a_query_during_replay(tmp_path, peer_factory) -> None:
    p = make_session(tmp_path / "a.mcap", n_raw=30, spacing_ms=20.0)
    pub_s, q_s = peer_factory(), peer_factory()
    cfg = rp.ReplayConfig(files=[p], remap_ward="w2", remap_beds={"3": "8"}, progress=False, keyboard=False)
    th = threading.Thread(target=rp.replay, args=(cfg, threading.Event(), pub_s))
    th.start()
    try:
        key = keys.setup_key("w2", "8")

        def ask():
            replies = list(q_s.get(key, timeout=1.0))
            return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]

        got = wait_for(ask, 10, what="a reply to the setup query")
    finally:
        th.join(10)
    msg = codec.decode(got[0], pb.Setup)
    assert msg.header.mode == pb.GENERATION_MODE_REPLAY and msg.header.bed == "8" and msg.sha256 == setup_msg().sha256


def test_loop_starts_again(tmp_path, peer_factory) -> None:
    p = make_session(tmp_path / "a.mcap", n_raw=5, spacing_ms=5.0)
    pub_s, sub_s = peer_factory(), peer_factory()
    col = Collector(sub_s, RAW)
    _wait_match(pub_s, RAW)
    stop = threading.Event()
    cfg = rp.ReplayConfig(files=[p], loop=True, progress=False, keyboard=False, linger_s=0)
    th = threading.Thread(target=rp.replay, args=(cfg, stop, pub_s))
    th.start()
    try:
        wait_for(lambda: len(col.on(RAW)) >= 12, 10, what="three loops")
    finally:
        stop.set()
        th.join(10)
    seqs = [codec.decode(d, pb.RawBatch).header.batch_seq for d, _ in col.on(RAW)]
    assert seqs[:12] == [0, 1, 2, 3, 4] * 2 + [0, 1]


def test_cli_replays_through_the_console_script(tmp_path, service, bus_args, peer_factory) -> None:
    p = make_session(tmp_path / "a.mcap", n_raw=10, spacing_ms=5.0)
    sub_s = peer_factory()
    col = Collector(sub_s, keys.ward_expr("w5"))
    proc = service(
        "replay",
        str(p),
        "--remap-ward",
        "w5",
        "--remap-bed",
        "3=4",
        "--wait-subscribers-s",
        "10",
        "--linger-s",
        "0",
        *bus_args,
    )
    assert proc.proc.wait(30) == 0, proc.output
    wait_for(lambda: len(col.on(keys.raw_key("w5", "4"))) == 10, 10, what="10 remapped batches")
    assert "replayed 11 messages on 2 keys" in proc.output
    assert "p99" in proc.output
    assert message_class_for("musclemon.v2.RawBatch") is pb.RawBatch


# ---- unfinished files (issue 19 part 5) ---------------------------------------------------------


def make_torn_session(tmp_path: Path, *, n_raw: int = 40) -> tuple[Path, int]:
    """A recording cut in the middle of its last chunk (a killed writer); returns it and its readable count."""
    whole = tmp_path / "whole.mcap"
    with RecordingWriter(whole, chunk_size_bytes=600) as w:
        w.write_message(SETUP, setup_msg(), log_time_ns=T0)
        for i in range(n_raw):
            w.write_message(RAW, sine_raw_batch(i), log_time_ns=T0 + 1_000_000 + i * 5_000_000)
    from mcap.reader import make_reader

    with whole.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 4, f"the test needs several chunks, got {len(chunks)}"
    last = max(chunks, key=lambda c: c.chunk_start_offset)
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(whole.read_bytes()[: last.chunk_start_offset + last.chunk_length // 2])
    readable = len(list(read_messages(torn)))
    assert 0 < readable < n_raw + 1, f"{readable} readable messages: nothing was lost"
    return torn, readable


def test_an_unfinished_file_is_refused_with_exit_2_saying_what_is_readable(tmp_path, capsys) -> None:
    torn, readable = make_torn_session(tmp_path)
    cfg = rp.ReplayConfig(files=[make_session(tmp_path / "fine.mcap", n_raw=2), torn])
    assert rp.run(cfg, threading.Event()) == 2  # refused before any bus is opened (cfg.zenoh is None)
    err = capsys.readouterr().err
    size = torn.stat().st_size
    assert f"musclemon replay: {torn} was not finished (its writer was killed, or the file is cut short):" in err
    assert f" {readable} messages readable in " in err and f" of {size} bytes, " in err and "EndOfFile" in err
    assert "nothing replayed" in err and "--allow-truncated" in err and f"musclemon mcap recover {torn}" in err


def test_allow_truncated_replays_every_readable_message(tmp_path, service, bus_args, peer_factory) -> None:
    torn, readable = make_torn_session(tmp_path)
    col = Collector(peer_factory(), keys.ward_expr(WARD))
    proc = service(
        "replay",
        str(torn),
        "--allow-truncated",
        "--as-fast-as-possible",
        "--wait-subscribers-s",
        "10",
        "--linger-s",
        "0",
        *bus_args,
    )
    assert proc.proc.wait(30) == 0, proc.output
    wait_for(lambda: len(col.on(RAW)) == readable - 1, 10, what=f"{readable - 1} raw batches")
    assert f"musclemon replay: warning: {torn} was not finished" in proc.output
    assert "replaying what is readable" in proc.output
    assert f"replayed {readable} messages on 2 keys" in proc.output
    assert "(1 unfinished file: its torn tail lost)" in proc.output
