"""The logger service as a subprocess on real zenoh sessions: every stream recorded unchanged, clean
stops (SIGTERM, SIGINT), SIGKILL loses at most the open chunk, rotation, and bad folders."""

from __future__ import annotations

import itertools
import signal
import threading
import time

import pytest

from musclemon import keys
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import METADATA_NAME, parse_recording_name, read_messages, scan
from musclemon.recording.naming import recordings_of

from helpers.batches import sine_raw_batch
from helpers.logger_bus import (
    SETUP_TOML,
    WARD,
    StatusWatch,
    adv_publisher,
    batch_seqs,
    events,
    other_msgs,
    setup_msg,
    start_logger,
    wait_subscribed,
)
from helpers.proc import musclemon_cmd
from helpers.waiting import wait_for


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_records_every_stream_unchanged_and_stops_cleanly(service, bus_args, peer_factory, tmp_path, sig) -> None:
    peer = peer_factory()
    watch = StatusWatch(peer)
    log = start_logger(service, tmp_path, bus_args)
    raw_key = keys.raw_key(WARD, "3")
    pub = adv_publisher(peer, raw_key)
    wait_subscribed(peer, raw_key)
    sent: dict[str, list[bytes]] = {raw_key: []}
    setup = codec.encode(setup_msg())
    peer.put(keys.setup_key(WARD, "3"), setup)
    for i in range(40):
        data = codec.encode(sine_raw_batch(i))
        pub.put(data)
        sent[raw_key].append(data)
    for key, msg in other_msgs().items():
        data = codec.encode(msg)
        peer.put(key, data)
        sent[key] = [data]
    total = 1 + sum(len(v) for v in sent.values())
    watch.wait_counter("messages_written", total)
    rc = log.stop(sig)
    assert rc == 0, log.output
    assert "logger stopped" in log.output
    (path,) = recordings_of(tmp_path, WARD)
    info = scan(path)
    assert info.complete, "SIGTERM/SIGINT must finish the file (summary, index, footer)"
    got: dict[str, list[bytes]] = {}
    for m in read_messages(path, recover=False):
        got.setdefault(m.topic, []).append(m.data)
    for key, datas in sent.items():
        assert got.get(key) == datas, f"{key}: stored bytes must equal the published bytes"
    from musclemon.contract import STREAM_TOPICS

    streams = {keys.parse_key(k).stream for k in got}
    assert set(STREAM_TOPICS) <= streams, f"every stream of the contract is recorded: {set(STREAM_TOPICS) - streams}"
    assert got[keys.setup_key(WARD, "3")] == [setup]
    schema = {t: s for t, (s, _) in info.topics.items()}
    assert schema[raw_key] == "musclemon.v2.RawBatch" and schema[keys.alarm_key(WARD, "3")] == "musclemon.v2.Alarm"
    meta = dict(info.metadata)
    assert meta[METADATA_NAME]["ward"] == WARD and meta[METADATA_NAME]["software_version"]
    from musclemon.logger.recorder import model_version

    assert meta[METADATA_NAME]["model_version"] == model_version() != "unknown"
    assert meta["setup/3"]["toml"] == SETUP_TOML and meta["setup/3"]["revision"] == "1"
    kinds = [e.kind for e in events(path)]
    assert kinds[0] == "file_opened" and kinds[-1] == "file_closed" and "gap" not in kinds
    ward, start = parse_recording_name(path)
    assert ward == WARD and abs(start.timestamp() - time.time()) < 120
    watch.undeclare()


def test_setups_served_before_the_logger_started_are_recorded(service, bus_args, peer_factory, tmp_path) -> None:
    peer = peer_factory()
    setup_key = keys.setup_key(WARD, "5")
    data = codec.encode(setup_msg("5"))

    def answer(query) -> None:
        query.reply(setup_key, data)

    q = peer.declare_queryable(keys.stream_expr(WARD, keys.Stream.SETUP, "5"), answer)
    log = start_logger(service, tmp_path, bus_args)
    watch = StatusWatch(peer)
    watch.wait_counter("messages_written", 1)
    assert log.stop() == 0
    (path,) = recordings_of(tmp_path, WARD)
    assert [m.data for m in read_messages(path) if m.topic == setup_key] == [data]
    assert dict(scan(path).metadata)["setup/5"]["sha256"] == setup_msg("5").sha256
    q.undeclare()


def test_a_bed_whose_setup_the_start_query_missed_is_asked_for_on_its_own(
    service, bus_args, peer_factory, tmp_path
) -> None:
    """The acquisition's queryable comes after the logger's start query; a second bed has none at all."""
    peer = peer_factory()
    watch = StatusWatch(peer)
    log = start_logger(service, tmp_path, bus_args)
    setup_key = keys.setup_key(WARD, "6")
    data = codec.encode(setup_msg("6"))
    asked: list[str] = []

    def answer(query) -> None:
        asked.append(str(query.key_expr))
        query.reply(setup_key, data)

    q = peer.declare_queryable(setup_key, answer)
    pubs = {bed: adv_publisher(peer, keys.raw_key(WARD, bed)) for bed in ("6", "7")}
    for bed, pub in pubs.items():
        wait_subscribed(peer, keys.raw_key(WARD, bed))
        for i in range(5):
            pub.put(codec.encode(sine_raw_batch(i, bed=bed)))
    watch.wait_counter("messages_written", 11)  # ten batches and bed 6's setup
    assert log.stop() == 0, log.output
    assert setup_key in asked, f"bed 6 is asked for on its own key (queries seen: {asked})"
    (path,) = recordings_of(tmp_path, WARD)
    meta = dict(scan(path).metadata)
    assert meta["setup/6"]["sha256"] == setup_msg("6").sha256 and "setup/7" not in meta
    missing = events(path, "setup_missing")
    assert [e.key for e in missing] == [keys.setup_key(WARD, "7")], "the file says which bed it cannot recompute"
    final = watch.by_instance[watch.latest.instance]
    assert final.counters["setups_missing"] == 1 and final.counters["setup_queries"] >= 3
    q.undeclare()


def test_the_last_setup_queries_are_waited_for_together_when_nobody_answers(
    service, bus_args, peer_factory, tmp_path
) -> None:
    """A queryable that holds the queries and never replies: ten beds' last queries cost one timeout, not ten."""
    peer = peer_factory()
    watch = StatusWatch(peer)
    held: list = []
    q = peer.declare_queryable(keys.stream_expr(WARD, keys.Stream.SETUP), held.append)  # kept: no final reply
    log = start_logger(service, tmp_path, bus_args)
    beds = [str(b) for b in range(10, 20)]
    for bed in beds:
        pub = adv_publisher(peer, keys.raw_key(WARD, bed))
        wait_subscribed(peer, keys.raw_key(WARD, bed))
        pub.put(codec.encode(sine_raw_batch(0, bed=bed)))
    watch.wait_counter("messages_written", len(beds))
    t0 = time.monotonic()
    assert log.stop() == 0, log.output
    took = time.monotonic() - t0
    assert took < 8.0, f"stopping took {took:.1f} s: the last queries (2 s timeout each) were waited for one by one"
    (path,) = recordings_of(tmp_path, WARD)
    assert sorted(keys.parse_key(e.key).bed for e in events(path, "setup_missing")) == sorted(beds)
    assert scan(path).complete
    q.undeclare()


def _kill_and_recover(service, bus_args, peer_factory, tmp_path, n: int, *flags: str, settle_s: float = 0.0):
    import subprocess

    peer = peer_factory()
    watch = StatusWatch(peer)
    log = start_logger(service, tmp_path, bus_args, *flags)
    raw_key = keys.raw_key(WARD, "3")
    pub = adv_publisher(peer, raw_key)
    wait_subscribed(peer, raw_key)
    for i in range(n):
        pub.put(codec.encode(sine_raw_batch(i)))
    watch.wait_counter("messages_written", n)  # all received and handed to the writer...
    if settle_s:
        t_end = time.monotonic() + settle_s
        wait_for(lambda: time.monotonic() > t_end, settle_s + 1)
    log.stop(signal.SIGKILL)  # ...and the process dies without finish()
    watch.undeclare()
    (path,) = recordings_of(tmp_path, WARD)
    assert not scan(path).complete
    fixed = tmp_path / "fixed.mcap"
    out = subprocess.run(musclemon_cmd("mcap", "recover", str(path), "-o", str(fixed)), capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    seqs = batch_seqs(fixed, raw_key)
    assert seqs == list(range(len(seqs))), "what is recovered is everything before the open chunk, in order"
    assert f"recovered {scan(fixed).message_count} messages" in out.stdout
    return n - len(seqs)


def test_sigkill_loses_at_most_the_open_chunk_size_bound(service, bus_args, peer_factory, tmp_path) -> None:
    """Chunks closed at 8 KiB only (the time bound set to 30 s): kill -9 loses the open chunk, no more."""
    n = 300
    lost = _kill_and_recover(service, bus_args, peer_factory, tmp_path, n, "--chunk-kb", "8", "--chunk-s", "30")
    per_chunk = 8 * 1024 // len(codec.encode(sine_raw_batch(0))) + 1
    print(f"SIGKILL, 8 KiB chunks: {n - lost} of {n} raw batches recovered, {lost} lost (<= {per_chunk} per chunk)")
    assert 0 < lost <= per_chunk, f"lost {lost}; the open chunk holds at most {per_chunk} batches"


def test_sigkill_after_a_quiet_chunk_s_loses_nothing(service, bus_args, peer_factory, tmp_path) -> None:
    """The time bound closes the open chunk even when no more messages come."""
    lost = _kill_and_recover(service, bus_args, peer_factory, tmp_path, 200, "--chunk-s", "0.2", settle_s=0.6)
    assert lost == 0, f"lost {lost}: a chunk older than --chunk-s must be on disk"


def test_rotation_by_size_keeps_every_message_in_named_complete_files(
    service, bus_args, peer_factory, tmp_path
) -> None:
    peer = peer_factory()
    watch = StatusWatch(peer)
    log = start_logger(service, tmp_path, bus_args, "--rotate-mb", "0.02", "--chunk-kb", "4")
    raw_key = keys.raw_key(WARD, "3")
    pub = adv_publisher(peer, raw_key)
    wait_subscribed(peer, raw_key)
    n = 600
    for i in range(n):
        pub.put(codec.encode(sine_raw_batch(i)))
    watch.wait_counter("messages_written", n)
    assert log.stop() == 0
    files = recordings_of(tmp_path, WARD)
    assert len(files) >= 3, f"{len(files)} files for ~{n * 250 // 1024} KiB at a 20 KiB rotation"
    for f in files:
        info = scan(f)
        assert info.complete and dict(info.metadata)[METADATA_NAME]["ward"] == WARD
        # the data section ends past the bound by at most one chunk; the summary repeats schemas and indexes
        assert info.file_bytes < 0.02 * 1024 * 1024 + 4 * 1024 + 24 * 1024, f"{f.name} is {info.file_bytes} bytes"
    assert batch_seqs(files, raw_key) == list(range(n)), "rotation must not lose or duplicate a message"
    opened = events(files, "file_opened")
    assert any("after" in e.text for e in opened), "a new file names the one before it"


def test_rotation_by_duration(service, bus_args, peer_factory, tmp_path) -> None:
    peer = peer_factory()
    watch = StatusWatch(peer)
    log = start_logger(service, tmp_path, bus_args, "--rotate-s", "0.4")
    watch.wait_counter("rotations", 2)
    assert log.stop() == 0
    files = recordings_of(tmp_path, WARD)
    assert len(files) >= 3 and all(scan(f).complete for f in files)
    starts = [parse_recording_name(f)[1].timestamp() for f in files]
    assert all(0.2 < b - a < 5 for a, b in itertools.pairwise(starts)), starts


def test_unwritable_folder_is_an_error_status_not_a_crash(service, bus_args, peer_factory, tmp_path) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    peer = peer_factory()
    watch = StatusWatch(peer)
    log = service(
        "logger",
        "--out",
        str(blocker / "rec"),
        "--ward",
        WARD,
        "--status-period-s",
        "0.2",
        "--retry-s",
        "0.3",
        *bus_args,
    )
    log.wait_line("ready", 20)
    wait_for(lambda: watch.latest is not None and watch.latest.level == pb.LEVEL_ERROR, 10, what="ERROR status")
    assert "cannot create folder" in watch.latest.text and "not-a-folder" in watch.latest.text
    assert "Not a directory" in watch.latest.text and "retrying" in watch.latest.text
    watch.wait_counter("write_errors", 3)  # it keeps retrying, it does not exit
    assert log.proc.poll() is None, "an unwritable folder must not end the service (no crash loop)"
    assert "ERROR cannot create folder" in log.output
    assert log.stop() == 0
    watch.undeclare()


def test_full_disk_is_an_error_status_and_writing_resumes_in_a_new_file(bus_args, peer_factory, tmp_path) -> None:
    """RLIMIT_FSIZE (prlimit) makes the kernel refuse writes past 64 KiB with EFBIG, as a full disk
    refuses them with ENOSPC: the logger turns ERROR, keeps the messages, and retries."""
    import shutil
    import subprocess

    if shutil.which("prlimit") is None:
        pytest.skip("prlimit (util-linux) is missing")
    peer = peer_factory()
    watch = StatusWatch(peer)

    cmd = [
        "prlimit",
        "--fsize=65536",
        *musclemon_cmd(
            "logger",
            "--out",
            str(tmp_path),
            "--ward",
            WARD,
            "--status-period-s",
            "0.2",
            "--retry-s",
            "0.3",
            "--chunk-kb",
            "4",
            *bus_args,
        ),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(line.rstrip() for line in proc.stdout), daemon=True)
    reader.start()
    try:
        wait_for(lambda: any("ready" in ln for ln in lines), 20, what="logger ready")
        raw_key = keys.raw_key(WARD, "3")
        pub = adv_publisher(peer, raw_key)
        wait_subscribed(peer, raw_key)
        for i in range(600):  # ~150 KiB: more than the limit
            pub.put(codec.encode(sine_raw_batch(i)))
        wait_for(lambda: watch.latest is not None and watch.latest.level == pb.LEVEL_ERROR, 15, what="ERROR status")
        assert "File too large" in watch.latest.text and "disk full" in watch.latest.text, watch.latest.text
        assert proc.poll() is None, "a full disk must not end the service"
        wait_for(lambda: watch.counter("files_opened") >= 2, 10, what="a retry that opens a new file")
    finally:
        import os

        os.killpg(proc.pid, signal.SIGTERM)
        rc = proc.wait(15)
        reader.join(2)
    assert rc == 0, "\n".join(lines)
    files = recordings_of(tmp_path, WARD)
    assert len(files) >= 2
    # every file is readable (the torn ones by recovery). After a failed write the open chunk is written
    # again into the next file (at least once): if the failing write had completed it, it is in both files,
    # and unique() (used by report and compare) drops the repeat.
    from musclemon.recording.reader import unique

    seqs = [m.decode().header.batch_seq for m in unique(read_messages(files)) if m.topic == raw_key]
    assert seqs == sorted(set(seqs)) and seqs[0] == 0, "in order, once each, from the first"
    assert seqs == list(range(len(seqs))), "nothing lost before the last message written"
    assert len(seqs) >= 300, f"{len(seqs)} of 600 batches written at 64 KiB a file"
    watch.undeclare()


def test_a_full_receive_queue_drops_with_a_count_and_gap_events(service, bus_args, peer_factory, tmp_path) -> None:
    """Bounded memory: beyond --max-queue-messages the callback drops, counts, and every hole it leaves is a
    gap event with its range: nothing disappears silently."""
    peer = peer_factory()
    watch = StatusWatch(peer)
    log = start_logger(service, tmp_path, bus_args, "--max-queue-messages", "3")
    raw_key = keys.raw_key(WARD, "3")
    pub = adv_publisher(peer, raw_key, cache=1)
    wait_subscribed(peer, raw_key)
    n = 3000
    for i in range(n):
        pub.put(codec.encode(sine_raw_batch(i)))
    pub.put(codec.encode(sine_raw_batch(n)))
    wait_for(lambda: watch.counter("messages_dropped_queue_full") > 0, 15, what="drops counted in the status")
    assert log.stop() == 0
    files = recordings_of(tmp_path, WARD)
    seqs = batch_seqs(files, raw_key)
    # no message twice, and some lost (these test messages carry no publish time, so one recovered from
    # the cache of 1 is logged when it came, after later ones)
    assert len(seqs) == len(set(seqs)) and len(seqs) < n + 1
    covered = set(seqs)
    for gap in events(files, "gap"):
        assert gap.key == raw_key
        covered |= set(range(gap.first_seq, gap.last_seq + 1))
    assert covered >= set(range(max(seqs) + 1)), "every missing batch below the last written one is a gap event"
    watch.undeclare()
