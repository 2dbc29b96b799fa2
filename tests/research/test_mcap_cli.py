"""musclemon mcap info|recover on finished, torn and damaged files."""

from __future__ import annotations

from pathlib import Path

from musclemon.recording import METADATA_NAME, RecordingWriter, read_messages, scan
from musclemon.research import mcap_cli

from helpers.batches import RAW, write_raw


def _torn(path: Path) -> Path:
    w = RecordingWriter(path)
    w.add_metadata(METADATA_NAME, {"ward": "w1", "setup": "x" * 100})
    write_raw(w, 25, flush_every=10)
    w.abandon()
    return path


def test_info_of_a_finished_file(tmp_path, capsys) -> None:
    p = tmp_path / "a.mcap"
    with RecordingWriter(p) as w:
        w.add_metadata(METADATA_NAME, {"ward": "w1"})
        write_raw(w, 12)
    assert mcap_cli.main(["info", str(p)]) == 0
    out = capsys.readouterr().out
    assert "finished" in out and "messages 12 from 2001-09-09T01:46:40.000+00:00" in out
    raw_bytes = scan(p).topic_bytes[RAW]
    assert raw_bytes > 12 * 100, "twelve raw batches of ten samples"
    assert f"       12  {raw_bytes:12d} B 100.0 %  {RAW}  [musclemon.v2.RawBatch]" in out
    assert f"    100.0 %  {raw_bytes:12d} B  raw" in out, "the raw stream is every byte of this file"
    assert "policy   not named (full)" in out
    assert "musclemon: {'ward': 'w1'}" in out


def test_info_and_recover_of_a_torn_file(tmp_path, capsys) -> None:
    p = _torn(tmp_path / "torn.mcap")
    assert mcap_cli.main(["info", str(p), "--metadata"]) == 0
    out = capsys.readouterr().out
    assert "NOT finished" in out and "messages 20 " in out and "setup = " + "x" * 100 in out
    assert mcap_cli.main(["recover", str(p)]) == 0
    out = capsys.readouterr().out
    fixed = tmp_path / "torn.recovered.mcap"
    assert f"recovered 20 messages in 1 topics and 1 metadata records from {p} into {fixed}" in out
    assert "the source stopped at byte" in out
    assert scan(fixed).complete and len(list(read_messages(fixed, recover=False))) == 20


def test_errors_exit_1_and_name_the_file(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"PK\x03\x04 not mcap")
    assert mcap_cli.main(["info", str(bad)]) == 1
    assert "bad.mcap is not an MCAP file" in capsys.readouterr().err
    p = _torn(tmp_path / "t.mcap")
    assert mcap_cli.main(["recover", str(p), "-o", str(p)]) == 1
    assert "the output must be another file" in capsys.readouterr().err
    out = tmp_path / "exists.mcap"
    out.write_bytes(b"")
    assert mcap_cli.main(["recover", str(p), "-o", str(out)]) == 1
    assert "exists.mcap: File exists" in capsys.readouterr().err
