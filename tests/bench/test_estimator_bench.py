"""`musclemon bench estimator` runs end to end (one bed, a short window) and reports what it measured."""

from __future__ import annotations

import json

import pytest

from musclemon.acquisition.config import samples_per_batch
from musclemon.bench import estimator as bench_estimator
from musclemon.bench import estimator_hot_path as bench_estimator_hot_path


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
    assert res["args"]["batch_samples"] == samples_per_batch(100.0) == 10, "the acquisition's batches at 100 Hz"
    step = res["steps"][0]
    assert step["beds"] == 1
    assert step["samples_per_s"] > 50, "one bed at 100 Hz comes out at about 100 samples/s"
    assert step["dropped_batches"] == 0
    assert 0 < step["latency_p50_ms"] < 1000
    assert res["baseline"]["chain_batch_median_us"] > 0
    assert "baseline (the worker path in-process" in text
    base = res["baseline"]
    assert base["round_path_stacked_ms_per_batch"] > 0 and base["round_path_alone_ms_per_batch"] > 0
    assert base["cold_round_path_idle_ms"] == 8.0, "the worker path cold too, the estimator's gather window idle"
    assert base["cold_round_path_stacked_ms_per_batch"] > 0 and base["cold_round_path_alone_ms_per_batch"] > 0
    assert "8 ms idle before each round, as the service" in text
    stages = base["breakdown_us_per_batch"]
    assert set(stages) == {*bench_estimator_hot_path.STAGES, "rest of the round"}
    assert all(v > 0 for k, v in stages.items() if k != "rest of the round"), stages
    assert "by stage (µs per batch, stacked): decode" in text
    by_thread = step["cpu_ms_per_batch_by_thread"]
    assert by_thread.get("worker", 0) > 0, "the estimator's main thread (its worker) is measured"
    assert sum(by_thread.values()) == pytest.approx(step["cpu_ms_per_batch"], rel=0.5)
    assert step["latency_windows"], "the latency per window of the run"
    assert 0 < step["worker_busy_pct"] < 100, "the worker's load, from the estimator's status"
    end_s, p50, p99 = step["latency_windows"][0]
    assert end_s == bench_estimator.LATENCY_WINDOW_S and 0 < p50 <= p99 < 1000


def test_latency_windows_split_the_run_where_the_tail_is():
    import numpy as np

    at = np.array([0.5, 1.0, 9.9, 10.1, 12.0, 35.0])
    lat = np.array([1.0, 2.0, 3.0, 100.0, 200.0, 7.0])
    got = bench_estimator.latency_windows(at, lat, 10.0)
    assert [w[0] for w in got] == [10.0, 20.0, 40.0], "windows without a measurement are left out"
    assert got[0][1] == 2.0 and got[0][2] == pytest.approx(np.percentile([1.0, 2.0, 3.0], 99))
    assert got[1][1] == 150.0 and got[2] == (40.0, 7.0, 7.0)
    assert bench_estimator.latency_windows(np.array([]), np.array([]), 10.0) == []


def test_pairs_are_read_pair_by_pair():
    """--pairs: each other estimator's CPU per batch over this tree's in the same pair, not over an average
    (the VM's speed changes between pairs)."""
    import dataclasses
    import math

    def run(estimator, pair, cpu, stacked=True):
        required = [f for f in dataclasses.fields(bench_estimator.StepResult) if f.default is dataclasses.MISSING]
        fields = {f.name: math.nan for f in required}
        fields |= {
            "beds": 100,
            "keeps_up": True,
            "meets_latency_target": True,
            "dropped_batches": 0,
            "coalesced_batches": 0,
            "cpu_ms_per_batch": cpu,
        }
        return bench_estimator.StepResult(**fields, estimator=estimator, pair=pair, stacked=stacked)

    runs = [
        run("this tree", 0, 0.3),
        run("/tmp/prev", 0, 0.4),
        run("/tmp/prev", 1, 1.2),
        run("this tree", 1, 0.6),
        run("this tree", 0, 0.6, stacked=False),
    ]
    got = bench_estimator.paired_ratios(runs)
    assert got["/tmp/prev"] == pytest.approx([4 / 3, 2.0])
    assert got["--no-stacked"] == pytest.approx([2.0])


def test_core_speed_is_timed_on_the_estimators_cpu():
    ms = bench_estimator.core_speed_ms(0)
    assert 10 < ms < 5000, "two million additions take tens to hundreds of ms on any core"


def test_steal_is_read_and_split_by_window():
    assert bench_estimator.steal_s(0) >= 0.0 and bench_estimator.steal_s(-1) >= bench_estimator.steal_s(0)
    at = [(1.0, 0.0), (2.0, 0.0), (3.0, 300.0), (4.0, 300.0)]
    assert bench_estimator.window_steal_ms(at, 2.0, 3.0) == 300.0
    assert bench_estimator.window_steal_ms(at, 0.0, 2.0) == 0.0
    assert bench_estimator.window_steal_ms(at, 3.0, 4.0) == 0.0


def test_the_hot_path_sleeps_between_rounds_outside_its_timings():
    """``--idle-ms``: the worker path with a sleep before each round, as the service's; the sleeps are in
    neither the CPU per batch nor the stage breakdown's wall time."""
    from musclemon.data import default_setup_path

    idle_s = 0.02
    res = bench_estimator_hot_path.measure(
        default_setup_path().read_text(),
        beds=2,
        batches=40,
        rate_hz=100.0,
        batch_samples=10,
        ward_beds=4,
        breakdown=True,
        idle_s=idle_s,
    )
    assert res["round_path_idle_ms"] == 20.0
    per_batch_sleep_us = idle_s / 2 * 1e6
    assert 0 < res["round_path_stacked_ms_per_batch"] * 1e3 < per_batch_sleep_us
    stages = res["breakdown_us_per_batch"]
    assert 0 < sum(stages.values()) < per_batch_sleep_us, stages
