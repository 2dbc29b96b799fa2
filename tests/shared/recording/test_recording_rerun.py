"""Rerun decodes our MCAP files, under every recording policy: `rerun FILE.mcap --save x.rrd`, then read x.rrd back."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from musclemon import keys
from musclemon.messages import batches, codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import METADATA_NAME, RecordingWriter
from musclemon.recording.policy import EstimatePolicy, policy_metadata, records_key

from helpers.batches import recorded_raw_batch


@pytest.mark.parametrize("policy", list(EstimatePolicy))
def test_rerun_decodes_protobuf_channels_field_by_field(tmp_path: Path, policy: EstimatePolicy) -> None:
    import rerun.chunk as rrc

    mcap = tmp_path / "session.mcap"
    raw = keys.raw_key("w1", "3")
    mus_key = keys.muscles_key("w1", "3")
    with RecordingWriter(mcap) as w:
        w.add_metadata(METADATA_NAME, {"ward": "w1", **policy_metadata(policy)})
        # two muscles, two samples: the muscle-major fields of the shape the estimator publishes
        mus = batches.muscle_batch(
            header=codec.make_header(pb.MuscleBatch, ward="w1", bed="3"),
            samples=batches.Samples(1, np.array([1, 2]), np.array([1, 2]), np.array([1, 2])),
            muscle_names=["BRA", "BRD"],
            quantities={"force_n": np.array([[171.93, 60.5], [172.5, 61.0]]), "active_n": np.full((2, 2), 150.0)},
            solver_status=np.array([1, 1]),
            moment_residual_nm=np.zeros(2),
            flags=np.zeros(2, np.uint32),
        )
        if records_key(policy, mus_key):  # the logger's decision under this policy
            w.write_message(mus_key, mus, log_time_ns=10**18)
        for i in range(20):
            w.write(
                raw,
                pb.RawBatch,
                codec.encode(recorded_raw_batch(i)),
                log_time_ns=10**18 + i * 10**8,
                publish_time_ns=10**18 + i * 10**8,
            )
    rrd = tmp_path / "x.rrd"
    rerun = Path(sys.executable).with_name("rerun")
    # --bind/--port: the importer's gRPC server must not listen on every interface nor on a fixed port
    out = subprocess.run(
        [str(rerun), str(mcap), "--save", str(rrd), "--bind", "127.0.0.1", "--port", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0 and rrd.exists(), out.stderr
    store = rrc.RrdReader(rrd).stream().collect()
    rows = []
    for ch in store.stream():
        if str(ch.entity_path) == f"/{raw}" and not ch.is_static:
            rb = ch.to_record_batch()
            rows += rb.column(rb.schema.get_field_index(f"{pb.RawBatch.DESCRIPTOR.full_name}:message")).to_pylist()
    assert len(rows) == 20, "Rerun must import one row per recorded RawBatch"
    msg = rows[7][0]
    assert msg["header"]["batch_seq"] == 7, "Rerun must decode the header through the registered schema"
    assert msg["seq"] == list(range(70, 80)) and msg["force_n"][2] == 1.0, "Rerun must decode the arrays"
    decoded = []
    for ch in store.stream():
        if str(ch.entity_path) == f"/{mus_key}" and not ch.is_static:
            rb = ch.to_record_batch()
            column = rb.schema.get_field_index(f"{pb.MuscleBatch.DESCRIPTOR.full_name}:message")
            decoded += rb.column(column).to_pylist()
    if policy is EstimatePolicy.RECOMPUTE:
        assert decoded == [], "a recompute file holds no muscle states for Rerun to import"
        return
    m = decoded[0][0]
    assert m["muscle_names"] == ["BRA", "BRD"], "Rerun must decode the muscle names"
    assert m["force_n"] == [171.93, 172.5, 60.5, 61.0], "Rerun must decode the muscle-major series (BRA, then BRD)"
    assert m["header"]["message_type"] == "musclemon.v2.MuscleBatch", "the file names its schema version"
