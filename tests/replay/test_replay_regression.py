"""Regression: record a simulated session with a live estimator, replay its raw stream into a fresh
estimator, record again: the estimator outputs of the two files match exactly (`musclemon compare`)."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest

from musclemon import keys
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import read_messages
from musclemon.recording.naming import recordings_of
from musclemon.research import compare as cmp

from helpers.live_session import (
    BATCH,
    BED,
    LastSeq,
    estimator_available,
    serve_setup,
    session_batches,
    start_estimator,
    wait_estimator_subscribed,
)
from helpers.logger_bus import WARD, StatusWatch, adv_publisher, setup_msg, start_logger
from helpers.proc import musclemon_cmd
from helpers.waiting import wait_for

pytestmark = pytest.mark.slow


def test_replayed_raw_stream_gives_the_same_estimates(service, bus_args, peer_factory, tmp_path) -> None:
    why = estimator_available()
    if why:
        pytest.skip(why)
    batches = session_batches()
    last_seq = len(batches) * BATCH - 1
    setup_data = codec.encode(setup_msg(BED))
    a_dir, b_dir = tmp_path / "a", tmp_path / "b"

    # ---- session A: a live acquisition (this test), a live estimator, the logger
    peer = peer_factory()
    q = serve_setup(peer, WARD, BED, setup_data)
    est = start_estimator(service, bus_args)
    log_a = start_logger(service, a_dir, bus_args, "--instance", "a")
    pub = adv_publisher(peer, keys.raw_key(WARD, BED))
    watch = LastSeq(peer)
    wait_estimator_subscribed(peer)
    wait_for(lambda: pub is not None, 1)
    peer.put(keys.setup_key(WARD, BED), setup_data)
    t_start = time.monotonic()
    for i, data in enumerate(batches):  # 20 times faster than the device's 10 batches/s, paced like it
        wait_for(lambda i=i: time.monotonic() >= t_start + i * 0.005, 5, interval_s=0.001)
        pub.put(data)
    wait_for(lambda: watch.covers(last_seq), 60, what="estimates of the whole session A")
    counts_a = dict(watch.counts)
    assert counts_a["kinematics"] == len(batches), f"one estimate per raw batch, got {counts_a}"
    status = StatusWatch(peer)
    status.wait_counter("messages_written", len(batches) + counts_a["kinematics"] + counts_a["muscles"], instance="a")
    assert log_a.stop() == 0, log_a.output
    assert est.stop() == 0, est.output
    pub.undeclare()
    q.undeclare()
    watch.close()
    (file_a,) = recordings_of(a_dir, WARD)
    kin_a = [m for m in read_messages(file_a) if m.topic == keys.kinematics_key(WARD, BED)]
    assert len(kin_a) == counts_a["kinematics"] > 0, "the logger must hold every estimate the bus carried"

    # ---- session B: a fresh estimator, the replay of A's raw stream and setup, another logger
    watch = LastSeq(peer)
    est = start_estimator(service, bus_args)
    log_b = start_logger(service, b_dir, bus_args, "--instance", "b")
    wait_estimator_subscribed(peer)
    rep = subprocess.run(
        musclemon_cmd(
            "replay",
            str(file_a),
            "--wait-subscribers-s",
            "20",
            "--wait-alive",
            "estimator",
            "--linger-s",
            "2",
            "--no-progress",
            *bus_args,
        ),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert rep.returncode == 0, rep.stdout + rep.stderr
    assert "messages on 2 keys" in rep.stdout, rep.stdout  # raw and setup only
    wait_for(lambda: watch.covers(last_seq), 60, what="estimates of the replayed session")
    counts_b = dict(watch.counts)
    status.wait_counter("messages_written", len(batches) + counts_b["kinematics"] + counts_b["muscles"], instance="b")
    assert log_b.stop() == 0
    assert est.stop() == 0
    watch.close()
    status.undeclare()
    (file_b,) = recordings_of(b_dir, WARD)

    # raw in B is A's raw marked REPLAY; the estimates carry that mark on
    raw_b = [m.decode() for m in read_messages(file_b) if m.topic == keys.raw_key(WARD, BED)]
    assert raw_b and all(m.header.mode == pb.GENERATION_MODE_REPLAY for m in raw_b)
    kin_b = [m.decode() for m in read_messages(file_b) if m.topic == keys.kinematics_key(WARD, BED)]
    assert all(m.header.mode == pb.GENERATION_MODE_REPLAY for m in kin_b), "replayed data stays marked downstream"

    out = subprocess.run(
        musclemon_cmd("compare", str(file_a), str(file_b), "--streams", "kinematics,muscles,summary"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, f"estimates differ after replay:\n{out.stdout}{out.stderr}"
    assert "the recordings hold the same data" in out.stdout
    c = cmp.compare([file_a], [file_b], topics={keys.kinematics_key(WARD, BED), keys.muscles_key(WARD, BED)})
    assert c.equal and all(t.count_a > 0 for t in c.topics)
    assert all(t.provenance_differences.get("mode", 0) == t.count_a for t in c.topics), "B is marked REPLAY"
    # the physiotherapist's report reads the real estimator's output
    from musclemon.clinic import report

    html_path = tmp_path / "report.html"
    assert report.main([str(file_a), "--out", str(html_path)]) == 0
    page = html_path.read_text()
    # the bed's overview, then Fig. 11 and Fig. 12 (6 charts each) of its set
    assert "Bed 3" in page and page.count("<svg ") >= 13 and "SIMULATED PATIENT" in page
    assert "Repetitions" in page, "the two simulated repetitions must be in the report"
    # and the raw streams differ only in provenance (mode), never in data
    raw = cmp.compare([file_a], [file_b], topics={keys.raw_key(WARD, BED)})
    assert raw.equal and raw.topics[0].provenance_differences == {"mode": len(batches)}


def test_skip_reason_names_the_missing_module() -> None:
    why = estimator_available()
    assert why == "" or "not built yet" in why
    assert Path(__file__).name.startswith("test_replay")
