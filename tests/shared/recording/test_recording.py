"""musclemon.recording: real MCAP files written, torn, corrupted and read back."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader, make_reader

from musclemon import keys
from musclemon.errors import DecodeError, RecordingError
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import (
    METADATA_NAME,
    RecordingWriter,
    parse_recording_name,
    read_messages,
    read_metadata,
    recording_name,
    recover,
    scan,
)
from musclemon.recording.naming import recordings_of, unused_path
from musclemon.recording.reader import is_complete

from helpers.batches import RAW, recorded_raw_batch, write_raw

KIN = keys.kinematics_key("w1", "3")


def test_round_trip_keeps_bytes_times_schema_and_metadata(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    with RecordingWriter(p) as w:
        w.add_metadata(METADATA_NAME, {"ward": "w1", "software_version": "0.1.0"})
        sent = write_raw(w, 50)
        kin = pb.KinematicsBatch(header=codec.make_header(pb.KinematicsBatch, ward="w1", bed="3"))
        w.write_message(KIN, kin, log_time_ns=10**18 + 5)
    assert is_complete(p)
    got = list(read_messages(p, recover=False))
    raw = [m for m in got if m.topic == RAW]
    assert [m.data for m in raw] == sent, "stored bytes must be the received bytes, unchanged and in order"
    assert raw[3].log_time_ns == 10**18 + 3000 and raw[3].publish_time_ns == 10**18 + 3000 - 7
    assert raw[3].schema_name == "musclemon.v2.RawBatch"
    assert raw[3].decode().header.batch_seq == 3
    assert got[1].topic == KIN, "seeking reader returns log-time order"
    assert read_metadata(p) == [(METADATA_NAME, {"ward": "w1", "software_version": "0.1.0"})]
    # the schema is a protobuf FileDescriptorSet under the full type name (what Foxglove/Rerun need)
    with open(p, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    enc = {s.name: s.encoding for s in summary.schemas.values()}
    assert enc == {"musclemon.v2.RawBatch": "protobuf", "musclemon.v2.KinematicsBatch": "protobuf"}
    assert {c.message_encoding for c in summary.channels.values()} == {"protobuf"}
    assert {c.topic for c in summary.channels.values()} == {RAW, KIN}
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}


def test_a_second_message_type_on_a_topic_is_refused(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path / "a.mcap") as w:
        write_raw(w, 1)
        with pytest.raises(RecordingError, match=r"carries musclemon.v2.RawBatch, refusing a second type .*Alarm"):
            w.write(RAW, pb.Alarm, b"\x0a\x00", log_time_ns=1, publish_time_ns=1)


def test_chunks_are_closed_by_time_as_well_as_size(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    w = RecordingWriter(p, chunk_size_bytes=10**9, chunk_duration_s=0.5)
    data = codec.encode(recorded_raw_batch(0))
    w.write(RAW, pb.RawBatch, data, log_time_ns=1, publish_time_ns=1, now_ns=0)
    w.write(RAW, pb.RawBatch, data, log_time_ns=2, publish_time_ns=2, now_ns=400_000_000)
    assert not w.maybe_flush(now_ns=499_999_999), "chunk younger than 0.5 s must stay open"
    assert w.maybe_flush(now_ns=500_000_000), "chunk 0.5 s old must be closed"
    w.write(RAW, pb.RawBatch, data, log_time_ns=3, publish_time_ns=3, now_ns=600_000_000)
    w.write(RAW, pb.RawBatch, data, log_time_ns=4, publish_time_ns=4, now_ns=1_200_000_000)  # closes on write
    w.close()
    assert scan(p).chunk_count == 2


def test_size_bound_makes_many_small_chunks(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    with RecordingWriter(p, chunk_size_bytes=2000) as w:
        write_raw(w, 100)
    info = scan(p)
    assert info.complete and info.message_count == 100
    assert info.chunk_count >= 10, f"a 2 kB chunk bound over ~{info.file_bytes} bytes gave {info.chunk_count} chunks"


def test_torn_file_recovers_every_closed_chunk(tmp_path: Path) -> None:
    p = tmp_path / "torn.mcap"
    w = RecordingWriter(p)
    w.add_metadata(METADATA_NAME, {"ward": "w1"})
    sent = write_raw(w, 95, flush_every=10)  # 9 closed chunks; 5 messages stay in the open chunk
    # the process dies here: no finish(). The OS has what flush() handed it.
    w.abandon()
    assert not is_complete(p)
    with open(p, "rb") as f, pytest.raises(Exception):  # noqa: B017 (the seeking reader's own error)
        list(make_reader(f).iter_messages())
    with pytest.raises(RecordingError, match="was not finished"):
        list(read_messages(p, recover=False))
    got = list(read_messages(p))
    assert [m.data for m in got] == sent[:90], "every closed chunk is read back, the open one is lost"
    info = scan(p)
    assert not info.complete and info.message_count == 90 and info.metadata == [(METADATA_NAME, {"ward": "w1"})]
    out = tmp_path / "fixed.mcap"
    fixed = recover(p, out)
    assert fixed.complete and fixed.message_count == 90 and fixed.metadata == info.metadata
    assert [m.data for m in read_messages(out, recover=False)] == sent[:90]


def test_truncation_inside_a_chunk_loses_only_that_chunk(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    with RecordingWriter(p) as w:
        write_raw(w, 40, flush_every=10)
    data = p.read_bytes()
    with open(p, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    last = max(chunks, key=lambda c: c.chunk_start_offset)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: last.chunk_start_offset + last.chunk_length // 2])
    info = scan(cut)
    assert info.message_count == 30 and not info.complete
    assert "EndOfFile" in info.stopped_by and info.lost_bytes > 0
    # the mcap library agrees (non-seeking reader, file order)
    n = 0
    with open(cut, "rb") as f, pytest.raises(Exception):  # noqa: B017
        for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
            n += 1
    assert n == 30


def test_a_flipped_byte_in_a_chunk_is_detected_by_its_crc(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    with RecordingWriter(p, compression="none") as w:
        write_raw(w, 20, flush_every=10)
    with open(p, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = bytearray(p.read_bytes())
    pos = chunks[1].chunk_start_offset + chunks[1].chunk_length - 20
    data[pos] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    assert data != p.read_bytes(), "the test must corrupt something"
    info = scan(bad)
    assert info.message_count == 10, "reading stops at the corrupted chunk"
    assert "CRC" in info.stopped_by.upper() or "crc" in info.stopped_by, info.stopped_by


def test_not_an_mcap_file_is_a_clear_error(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_text("hello")
    with pytest.raises(RecordingError, match=r"x.mcap is not an MCAP file"):
        list(read_messages(p))
    with pytest.raises(RecordingError, match=r"cannot read .*missing.mcap"):
        scan(tmp_path / "missing.mcap")


def test_writer_refuses_to_overwrite_and_names_unwritable_paths(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    RecordingWriter(p).close()
    with pytest.raises(RecordingError, match=r"cannot create .*a.mcap: File exists"):
        RecordingWriter(p)
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(RecordingError, match=r"cannot create .*file/b.mcap: Not a directory \(folder missing\)"):
        RecordingWriter(blocker / "b.mcap")
    with pytest.raises(RecordingError, match="compression 'lz5'"):
        RecordingWriter(tmp_path / "c.mcap", compression="lz5")


def test_disk_full_is_a_recording_error(tmp_path: Path) -> None:
    """A real EFBIG from the kernel (RLIMIT_FSIZE; Python ignores SIGXFSZ) stands for a full disk."""
    code = (
        "import resource, sys\n"
        "from musclemon.recording import RecordingWriter\n"
        "from musclemon.errors import RecordingError\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))\n"
        "w = RecordingWriter(sys.argv[1], chunk_size_bytes=1000)\n"
        "try:\n"
        "    for i in range(10000):\n"
        "        w.write('t', __import__('musclemon.messages.musclemon_pb2').messages.musclemon_pb2.Event,"
        " b'x' * 100, log_time_ns=i, publish_time_ns=i)\n"
        "except RecordingError as e:\n"
        "    print('ERR', i, e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "big.mcap")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    want = r"ERR \d+ cannot write .*big.mcap: File too large \(disk full or file size limit reached\)"
    assert re.search(want, out.stdout), out.stdout
    assert scan(tmp_path / "big.mcap").message_count > 100, "what was written before the error stays readable"


def test_a_finished_but_damaged_file_is_refused_by_name(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    with RecordingWriter(p, compression="none") as w:
        write_raw(w, 20, flush_every=10)
    data = bytearray(p.read_bytes())
    with open(p, "rb") as f:
        first = min(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    data[first.chunk_start_offset + first.chunk_length - 20] ^= 0xFF
    p.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=r"a.mcap: damaged after 0 messages .*mcap recover"):
        list(read_messages(p))


def test_several_files_merge_by_log_time(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    with RecordingWriter(a) as w:
        write_raw(w, 10, t0=100)
    with RecordingWriter(b) as w:
        write_raw(w, 10, t0=500)
    times = [m.log_time_ns for m in read_messages([b, a])]
    assert times == sorted(times) and len(times) == 20


def test_decode_of_a_bad_payload_names_the_topic(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    with RecordingWriter(p) as w:
        w.write(RAW, pb.RawBatch, b"\xff\xff", log_time_ns=1, publish_time_ns=1)
    (m,) = read_messages(p)
    with pytest.raises(DecodeError, match=r"musclemon/w1/bed/3/raw.*malformed"):
        m.decode()


def test_names_carry_ward_and_utc_start(tmp_path: Path) -> None:
    t = 1_797_222_612_345_678_080  # 2026-12-14T04:30:12.345Z
    name = recording_name("icu-a", t)
    assert name == "musclemon_icu-a_20261214T043012.345Z.mcap"
    ward, start = parse_recording_name(name)
    assert ward == "icu-a" and start.isoformat() == "2026-12-14T04:30:12.345000+00:00"
    (tmp_path / name).write_bytes(b"")
    assert unused_path(tmp_path, "icu-a", t).name == "musclemon_icu-a_20261214T043012.345Z-1.mcap"
    assert recordings_of(tmp_path, "icu-a") == [tmp_path / name]
    for n in (1, 2, 10):  # files begun in the same millisecond: oldest first by their counter
        (tmp_path / recording_name("icu-a", t, n)).write_bytes(b"")
    assert [p.name for p in recordings_of(tmp_path, "icu-a")] == [recording_name("icu-a", t, n) for n in (0, 1, 2, 10)]
    with pytest.raises(RecordingError, match="not a recording name"):
        parse_recording_name("x.mcap")
    with pytest.raises(ValueError, match="contains '/'"):
        recording_name("a/b", t)


def test_unique_drops_a_cache_delivered_twice_across_files(tmp_path: Path) -> None:
    """A logger restarted within the cache window writes the end of the previous file again."""
    from musclemon.recording.reader import unique

    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    sent = [codec.encode(recorded_raw_batch(i)) for i in range(30)]
    with RecordingWriter(a) as w:
        for i in range(20):
            w.write(RAW, pb.RawBatch, sent[i], log_time_ns=1000 + i, publish_time_ns=1000 + i)
    with RecordingWriter(b) as w:
        for i in range(10, 30):  # 10..19 again, from the publisher's cache
            w.write(RAW, pb.RawBatch, sent[i], log_time_ns=2000 + i, publish_time_ns=1000 + i)
    merged = list(read_messages([a, b]))
    assert len(merged) == 40
    assert [m.data for m in unique(merged)] == sent, "each message once, in order"
    assert len(list(unique(merged, window=10))) == 30, "a window as long as the overlap is enough"
    assert len(list(unique(merged, window=5))) == 40, "the window bounds the memory, and the look-back"
