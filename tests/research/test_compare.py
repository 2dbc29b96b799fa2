"""musclemon compare: where two recordings differ, provenance reported apart from data."""

from __future__ import annotations

import math
from pathlib import Path

from musclemon import keys
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import RecordingWriter
from musclemon.research import compare as cmp

from helpers.batches import sine_raw_batch
from helpers.logger_bus import WARD

KIN = keys.kinematics_key(WARD, "3")
RAW = keys.raw_key(WARD, "3")
STATUS = keys.service_status_key(WARD, "estimator", "e1")


def kin(i: int, *, theta: float = 0.5, source: str = "estimator/a", mode: int = pb.GENERATION_MODE_LIVE):
    return pb.KinematicsBatch(
        header=codec.make_header(
            pb.KinematicsBatch,
            ward=WARD,
            bed="3",
            source=source,
            mode=mode,
            batch_seq=i,
            publish_time_ns=10**18 + i * 7 + len(source),
        ),
        seq=[i],
        t_device_ns=[i],
        t_host_ns=[i],
        theta_rad=[theta + i],
        omega_rad_s=[float("nan")],
        alpha_rad_s2=[0],
        band_length_m=[0.9],
        band_rate_m_s=[0],
        rope_force_n=[3],
        rope_power_w=[0],
        flags=[0],
    )


def write(path: Path, msgs: list[tuple[str, object]]) -> Path:
    with RecordingWriter(path) as w:
        for i, (key, m) in enumerate(msgs):
            w.write_message(key, m, log_time_ns=10**18 + i)
    return path


def test_same_data_with_other_provenance_is_equal_and_says_so(tmp_path) -> None:
    a = write(tmp_path / "a.mcap", [(KIN, kin(i)) for i in range(5)] + [(RAW, sine_raw_batch(0))])
    b = write(
        tmp_path / "b.mcap",
        [(KIN, kin(i, source="estimator/bb", mode=pb.GENERATION_MODE_REPLAY)) for i in range(5)]
        + [(RAW, sine_raw_batch(0))],
    )
    c = cmp.compare([a], [b])
    assert c.equal, "publish time, source and mode are provenance, not data; NaN equals NaN"
    (td,) = [t for t in c.topics if t.topic == KIN]
    assert td.provenance_differences == {"publish_time_ns": 5, "source": 5, "mode": 5}
    text = cmp.format_comparison(c)
    assert f"same      {KIN}: 5 messages" in text and "provenance only" in text
    assert text.endswith("the recordings hold the same data")


def test_a_changed_value_is_named_by_topic_message_and_field(tmp_path) -> None:
    a = write(tmp_path / "a.mcap", [(KIN, kin(i)) for i in range(5)])
    b = write(tmp_path / "b.mcap", [(KIN, kin(i, theta=0.5 if i != 3 else 0.25)) for i in range(5)])
    c = cmp.compare([a], [b])
    assert not c.equal
    (td,) = c.topics
    assert td.differing_messages == 1
    assert td.first_difference == "message 3: theta_rad[0]: 3.5 != 3.25"
    assert cmp.format_comparison(c).endswith("the recordings DIFFER")


def test_missing_topics_and_counts(tmp_path) -> None:
    a = write(tmp_path / "a.mcap", [(KIN, kin(i)) for i in range(5)] + [(RAW, sine_raw_batch(0))])
    b = write(
        tmp_path / "b.mcap",
        [(KIN, kin(i)) for i in range(4)]
        + [
            (
                STATUS,
                pb.Status(header=codec.make_header(pb.Status, ward=WARD, source="estimator/e1"), service="estimator"),
            )
        ],
    )
    c = cmp.compare([a], [b])
    assert c.only_in_a == [RAW] and c.only_in_b == [], "status topics are skipped by default"
    text = cmp.format_comparison(c)
    assert f"only in A: {RAW}" in text and f"DIFFERENT {KIN}: 5 messages in A, 4 in B" in text
    assert cmp.compare([a], [b], include_status=True).only_in_b == [STATUS]


def test_first_field_difference_walks_nested_and_map_fields() -> None:
    x = pb.MuscleBatch(seq=[1, 2], muscle_names=["BRA", "BRD"], force_n=[1.0, 2.0, 3.0, 4.0])
    y = pb.MuscleBatch(seq=[1, 2], muscle_names=["BRA", "BRD"], force_n=[1.0, 2.0, 3.0, 4.5])
    assert cmp.first_field_difference(x, y) == "force_n[BRD, sample 1]: 4.0 != 4.5", "muscle-major, named"
    assert (
        cmp.first_field_difference(
            pb.Summary(repetition=pb.RepetitionSummary(loads=[pb.LoadStats(work_j=1.0)])),
            pb.Summary(repetition=pb.RepetitionSummary(loads=[pb.LoadStats(work_j=2.0)])),
        )
        == "repetition.loads[0].work_j: 1.0 != 2.0"
    )
    s1, s2 = pb.Status(), pb.Status()
    s1.counters["gaps"] = 1
    s2.counters["gaps"] = 2
    assert cmp.first_field_difference(s1, s2) == "counters['gaps']: 1 != 2"
    assert cmp._values_equal(math.nan, math.nan) and not cmp._values_equal(0.0, math.nan)


def test_cli_exit_codes_and_streams(tmp_path, capsys) -> None:
    a = write(tmp_path / "a.mcap", [(KIN, kin(i)) for i in range(3)] + [(RAW, sine_raw_batch(0))])
    b = write(tmp_path / "b.mcap", [(KIN, kin(i)) for i in range(3)] + [(RAW, sine_raw_batch(1))])
    assert cmp.main([str(a), str(a)]) == 0
    assert cmp.main([str(a), str(b)]) == 1
    out = capsys.readouterr().out
    assert f"DIFFERENT {RAW}: 1 messages differ; first at message 0: header.batch_seq: 0 != 1" in out
    assert cmp.main([str(a), str(b), "--streams", "kinematics"]) == 0
    try:
        cmp.main([str(a), str(tmp_path / "none.mcap")])
    except SystemExit as e:
        assert e.code == 2
    assert "none.mcap: no such file" in capsys.readouterr().err
    try:
        cmp.main([str(a), str(b), "--streams", "bogus"])
    except SystemExit as e:
        assert e.code == 2
    assert "'bogus' is not a valid Stream" in capsys.readouterr().err
