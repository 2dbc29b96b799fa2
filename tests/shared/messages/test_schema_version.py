"""A recording of another schema version is refused by every reader, naming both versions (exit 2).

The v1 file is written as a musclemon v1 logger wrote it: schema ``musclemon.v1.RawBatch`` (the
descriptor set of the same RawBatch under package ``musclemon.v1``, built with descriptor_pb2) and a
RawBatch whose header says ``musclemon.v1.RawBatch`` and schema version 1. The RawBatch shape did not
change from v1 to v2, so these are the bytes v1 recorded.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.writer import Writer
from mcap_protobuf.schema import build_file_descriptor_set

from musclemon import keys
from musclemon.clinic import report
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording.reader import SchemaVersionError, read_messages, scan
from musclemon.replay import main as replay
from musclemon.research import compare

from helpers.batches import recorded_raw_batch

RAW = keys.raw_key("w1", "3")


def write_v1(path: Path) -> Path:
    fds = build_file_descriptor_set(pb.RawBatch)
    for f in fds.file:
        f.package = "musclemon.v1"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="musclemon v1 (test)")
        sid = w.register_schema("musclemon.v1.RawBatch", "protobuf", fds.SerializeToString())
        cid = w.register_channel(RAW, "protobuf", sid)
        for i in range(3):
            msg = recorded_raw_batch(i)
            msg.header.message_type, msg.header.schema_version = "musclemon.v1.RawBatch", 1
            w.add_message(cid, log_time=10**18 + i, data=msg.SerializeToString(), publish_time=10**18 + i)
        w.finish()
    return path


WHY = r"v1\.mcap was recorded with schema musclemon\.v1; this musclemon reads musclemon\.v2"


def test_the_reader_names_the_files_version(tmp_path: Path) -> None:
    f = write_v1(tmp_path / "v1.mcap")
    with pytest.raises(SchemaVersionError, match=WHY):
        list(read_messages(f))
    with pytest.raises(SchemaVersionError, match=WHY):
        scan(f)
    assert codec.PACKAGE == "musclemon.v2" and codec.SCHEMA_VERSION == 2


@pytest.mark.parametrize("tool", ["replay", "report", "compare"])
def test_every_reader_exits_2_naming_the_version(tmp_path: Path, tool: str, capsys) -> None:
    f = write_v1(tmp_path / "v1.mcap")
    if tool == "replay":
        rc = replay.main([str(f), "--no-multicast-scouting"])
    elif tool == "report":
        rc = report.main([str(f), "--out", str(tmp_path / "r.html")])
    else:
        rc = compare.main([str(f), str(f)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "was recorded with schema musclemon.v1; this musclemon reads musclemon.v2" in err
    assert "Traceback" not in err
