"""`musclemon bench estimator` runs end to end (one bed, a short window) and reports what it measured."""

from __future__ import annotations

import json

import pytest

from musclemon.tools import bench_estimator


@pytest.mark.slow
def test_bench_estimator_one_bed_short_run(tmp_path, capsys):
    out = tmp_path / "bench.json"
    rc = bench_estimator.main(
        [
            "--beds",
            "1",
            "--duration-s",
            "2",
            "--warmup-s",
            "0.5",
            "--baseline-batches",
            "50",
            "--cpu",
            "-1",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "baseline (chain alone" in text and "N=    1" in text
    res = json.loads(out.read_text())
    step = res["steps"][0]
    assert step["beds"] == 1
    assert step["samples_per_s"] > 50, "one bed at 100 Hz comes out at about 100 samples/s"
    assert step["dropped_batches"] == 0
    assert 0 < step["latency_p50_ms"] < 1000
    assert res["baseline"]["chain_batch_median_us"] > 0
    assert "baseline (the worker path in-process" in text
    base = res["baseline"]
    assert base["round_path_stacked_ms_per_batch"] > 0 and base["round_path_alone_ms_per_batch"] > 0
