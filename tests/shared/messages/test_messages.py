"""Messages: round trip of every type, schema validity, generated code up to date, bad payloads."""

from __future__ import annotations

import filecmp
import math
import sys
from pathlib import Path

import pytest
from google.protobuf import descriptor_pb2

from musclemon import contract, keys
from musclemon.errors import DecodeError
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

from helpers.messages import ALL, sample_message
from helpers.paths import REPO


def test_every_contract_message_type_is_covered() -> None:
    names = {c.DESCRIPTOR.name for c in ALL}
    assert names == {
        "RawBatch",
        "KinematicsBatch",
        "MuscleBatch",
        "Summary",
        "Setup",
        "Status",
        "Alarm",
        "Cue",
        "Event",
        "CommandRequest",
        "CommandReply",
    }
    assert {t.message for t in contract.all_topics()} == set(ALL)


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.DESCRIPTOR.name)
def test_round_trip(cls) -> None:
    msg = sample_message(cls)
    data = codec.encode(msg)
    back = codec.decode(data, cls, key="k")
    assert back == msg
    assert codec.encode(back) == data, "encoding must be deterministic for exact replay"


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.DESCRIPTOR.name)
def test_wrong_type_is_refused(cls) -> None:
    other = pb.Alarm if cls is not pb.Alarm else pb.Event
    with pytest.raises(DecodeError, match=f"payload is a {other.DESCRIPTOR.full_name}"):
        codec.decode(codec.encode(sample_message(other)), cls, key="k")


def test_wrong_version_is_refused() -> None:
    msg = sample_message(pb.RawBatch)
    msg.header.schema_version = 3
    with pytest.raises(DecodeError, match="schema version 3, this musclemon reads 2"):
        codec.decode(msg.SerializeToString(), pb.RawBatch)


def test_a_payload_of_another_schema_package_is_named_by_its_version() -> None:
    """A musclemon.v1 payload (its header, as v1 wrote it: the same Header fields) is refused by version."""
    v1 = pb.Envelope(header=pb.Header(schema_version=1, message_type="musclemon.v1.MuscleBatch", ward="w"))
    why = r"payload is a musclemon\.v1\.MuscleBatch of schema musclemon\.v1; this musclemon reads musclemon\.v2"
    with pytest.raises(DecodeError, match=why):
        codec.decode(v1.SerializeToString(), pb.MuscleBatch, key="musclemon/w/bed/1/muscles")
    assert codec.version_mismatch("musclemon.v2.RawBatch") is None
    assert codec.version_mismatch("other.v1.Thing") is None, "not a musclemon schema: not a version question"


def test_truncated_payloads_are_refused_or_caught_by_the_array_check() -> None:
    data = codec.encode(sample_message(pb.RawBatch))
    refused = 0
    for cut in range(1, len(data)):
        try:
            codec.decode(data[:cut], pb.RawBatch, key="musclemon/w1/bed/3/raw")
        except DecodeError as exc:
            assert "musclemon/w1/bed/3/raw" in str(exc)
            refused += 1
    assert refused == len(data) - 1, "every strict prefix of a batch must be refused"


@pytest.mark.parametrize(
    ("payload", "why"),
    [
        (b"", "empty payload"),
        (b"\xff\xff\xff\xff", "malformed or truncated"),
        (b"garbage that is not protobuf at all \x00\x01", "malformed|no header"),
        (pb.RawBatch(seq=[1]).SerializeToString(), "no header"),
    ],
)
def test_malformed_payloads_raise_one_error_type(payload: bytes, why: str) -> None:
    with pytest.raises(DecodeError, match=why):
        codec.decode(payload, pb.RawBatch)


def test_inconsistent_arrays_are_refused() -> None:
    msg = sample_message(pb.RawBatch)
    msg.force_n.append(1.0)
    with pytest.raises(DecodeError, match="force_n has 3 elements but seq has 2"):
        codec.decode(msg.SerializeToString(), pb.RawBatch)
    mb = sample_message(pb.MuscleBatch)
    mb.activation.append(0.1)
    with pytest.raises(DecodeError, match="array activation has 3 elements but 1 muscles × 2 samples need 2"):
        codec.decode(mb.SerializeToString(), pb.MuscleBatch)


def test_infinite_force_is_refused() -> None:
    msg = sample_message(pb.RawBatch)
    msg.force_n[0] = math.inf
    with pytest.raises(DecodeError, match="infinite force"):
        codec.decode(msg.SerializeToString(), pb.RawBatch)


def test_encode_refuses_a_header_of_another_type() -> None:
    msg = sample_message(pb.RawBatch)
    msg.header.message_type = "musclemon.v2.Alarm"
    with pytest.raises(DecodeError, match=r"header\.message_type"):
        codec.encode(msg)


def test_decode_for_key_uses_the_contract_table() -> None:
    k = keys.raw_key("w1", "3")
    assert contract.topic_for_key(k).encoding == "application/protobuf;musclemon.v2.RawBatch"
    msg = contract.decode_for_key(k, codec.encode(sample_message(pb.RawBatch)))
    assert isinstance(msg, pb.RawBatch)
    with pytest.raises(DecodeError, match=r"payload is a musclemon\.v2\.Alarm"):
        contract.decode_for_key(k, codec.encode(sample_message(pb.Alarm)))
    with pytest.raises(DecodeError, match="not in the musclemon"):
        contract.decode_for_key("elsewhere/x", b"x")


def test_schemas_are_valid_file_descriptor_sets() -> None:
    """What the logger registers as MCAP schema must be a parseable, self-contained descriptor set."""
    from mcap_protobuf.schema import build_file_descriptor_set

    for cls in ALL:
        fds = build_file_descriptor_set(cls)
        data = fds.SerializeToString()
        back = descriptor_pb2.FileDescriptorSet.FromString(data)
        names = {m.name for f in back.file for m in f.message_type}
        assert cls.DESCRIPTOR.name in names
        assert all(f.package == "musclemon.v2" for f in back.file)


def test_generated_code_is_up_to_date(tmp_path: Path) -> None:
    pytest.importorskip("grpc_tools")
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import gen_messages
    finally:
        sys.path.pop(0)
    gen_messages.generate(tmp_path)
    for name in ("musclemon_pb2.py", "musclemon_pb2.pyi"):
        assert filecmp.cmp(tmp_path / name, REPO / "shared" / "musclemon" / "messages" / name, shallow=False), (
            f"{name} is stale: run .venv/bin/python scripts/gen_messages.py"
        )


def test_the_muscle_quantities_are_the_models_arrays_and_the_messages_fields() -> None:
    from musclemon.messages import batches
    from musclemon.model.states import SERIES_FIELDS

    assert batches.MUSCLE_QUANTITIES == SERIES_FIELDS
    assert batches.MUSCLE_QUANTITIES == codec.MUSCLE_ARRAYS


def test_another_versions_name_for_a_shared_shape_is_explicit() -> None:
    """The benchmark's beds feed the previous version's estimator: RawBatch is alike in v1 and v2."""
    h = codec.make_header(pb.RawBatch, ward="w", bed="1", package="musclemon.v1")
    assert (h.message_type, h.schema_version) == ("musclemon.v1.RawBatch", 1)
    msg = sample_message(pb.RawBatch)
    msg.header.CopyFrom(h)
    with pytest.raises(DecodeError, match=r"header\.message_type is 'musclemon\.v1\.RawBatch'"):
        codec.encode(msg)
    data = codec.encode(msg, package="musclemon.v1")
    assert codec.decode(data, pb.RawBatch, package="musclemon.v1").seq == msg.seq
    with pytest.raises(DecodeError, match=r"of schema musclemon\.v1; this musclemon reads musclemon\.v2"):
        codec.decode(data, pb.RawBatch)
