"""The acquisition service in-process against a virtual Arduino on a real pty, over real zenoh.

The harness (helpers/acquisition_harness.py) runs :func:`musclemon.acquisition.main.run`
in a thread, the virtual Arduino in another, and reads the bus with an AdvancedSubscriber (history
and recovery, as the logger does) on the test's rendezvous session.
"""

from __future__ import annotations

import numpy as np
import pytest
import zenoh
import zenoh.ext

from musclemon import keys
from musclemon.acquisition.config import samples_per_batch
from musclemon.bedsetup import load_setup, parse_setup
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

from helpers.acquisition_harness import BED, WARD, AcqHarness
from helpers.paths import EXAMPLE_SETUP
from helpers.waiting import wait_for


def test_an_hour_at_80_hz_time_compressed_loses_and_duplicates_nothing(harness):
    n = 80 * 3600
    h = harness(dev={"time_scale": 0, "max_samples": n, "t0_us": (1 << 32) - 5_000_000}, batch_max_samples=80)
    h.start()
    assert h.dev.wait_done(60), "the virtual Arduino did not finish the hour"
    h.wait_samples(n, timeout_s=30)
    s = h.samples()
    assert s["seq"].tolist() == list(range(n)), "lost, duplicated or reordered samples"
    assert len(set(s["session"].tolist())) == 1
    assert np.all(np.diff(s["t_dev"]) == 12_500_000), "device time (micros() wrapped after 5 s) not unwrapped"
    assert np.all(np.diff(s["t_host"]) > 0)
    lc = load_setup(h.setup_path).loadcell
    np.testing.assert_allclose(s["force"], (s["counts"] - lc.offset_counts) / lc.scale_counts_per_n)
    assert s["flags"][0] == pb.RAW_FLAG_DEVICE_RESET | pb.RAW_FLAG_CLOCK_STEP and not s["flags"][1:].any()
    h.wait_counter("samples", n)
    assert h.counter("gaps") == 0 and h.counter("checksum_errors") == 0 and h.counter("garbage_bytes") == 0
    h.assert_clean()


def test_batches_follow_size_and_latency_limits(harness):
    h = harness(dev={"rate_hz": 80.0, "time_scale": 1.0}, batch_max_samples=10, batch_max_latency_s=0.05)
    h.start()
    h.wait_samples(40)
    sizes = [len(b.seq) for b in h.batches[1:]]
    assert max(sizes) <= 10
    # At 80 Hz a 50 ms latency bound closes a batch after about 4 samples, long before 10.
    assert np.median(sizes) <= 6, sizes
    b = h.batches[-1]
    assert b.device_id == "virt-1" and b.nominal_rate_hz == 80.0
    assert b.header.mode == pb.GENERATION_MODE_DEMO, "a simulated device must never be published as live"
    assert [x.header.batch_seq for x in h.batches] == list(range(len(h.batches)))


def test_samples_per_batch_is_the_batching_rule():
    """The benchmarks batch their simulated beds with ``samples_per_batch``: the size bound, or the samples
    that arrive until the first one at or past the latency bound."""
    assert samples_per_batch(100.0) == 10 and samples_per_batch(80.0) == 9 and samples_per_batch(1000.0) == 10
    assert samples_per_batch(10.0) == 2 and samples_per_batch(1.0) == 1
    assert samples_per_batch(100.0, max_latency_s=0.05) == 6 and samples_per_batch(80.0, max_latency_s=0.05) == 5
    assert samples_per_batch(100.0, max_samples=1) == 1
    with pytest.raises(ValueError, match="rate_hz"):
        samples_per_batch(0.0)


@pytest.mark.parametrize(("rate_hz", "smallest"), [(100.0, 10), (80.0, 8)])
def test_default_batches_are_the_ten_a_second_the_estimator_is_sized_for(harness, rate_hz, smallest):
    """The defaults (10 samples or 100 ms) give 100 Hz beds 10-sample batches and 80 Hz beds 8-9: about
    10 batches a second, the rate the estimator's sizing assumes (docs/adr/0042-acquisition-on-the-bus.md).
    At the former 50 ms they were 5-6 and 4-5 samples, twice the batches."""
    h = harness(dev={"rate_hz": rate_hz, "time_scale": 1.0})
    h.start()
    h.wait_samples(80)
    # the median: a batch is cut short by a session change, and by the latency bound when the host is
    # late to read the port (the virtual device's lines come in bursts then)
    sizes = [len(b.seq) for b in h.batches[1:]]
    assert np.median(sizes) >= smallest and max(sizes) <= 10, sizes


def test_ready_line_token_setup_queryable_and_status(harness, capsys):
    h = harness().start()
    out: list[str] = []
    # The token is declared just before the line is printed: wait for the line itself.
    wait_for(
        lambda: (out.append(capsys.readouterr().out), "acquisition ready" in "".join(out))[1], 5, what="the ready line"
    )
    h.wait_samples(10)
    replies = list(h.session.get(keys.setup_key(WARD, BED), timeout=5))
    msg = codec.decode(replies[0].ok.payload.to_bytes(), pb.Setup)
    assert msg.toml == h.setup_path.read_text() and msg.revision == 0
    assert load_setup(h.setup_path) == parse_setup(msg.toml)
    h.wait_counter("samples", 10)
    st = h.statuses[-1]
    assert st.service == "acquisition" and st.level == pb.LEVEL_INFO and "virt-1" in st.text
    assert st.gauges["connected"] == 1.0
    # At 80 Hz × 10 a sample waits for its batch at most the 100 ms latency bound (plus processing).
    assert 0.0 <= st.gauges["latency_p50_ms"] <= st.gauges["latency_p99_ms"] < 250.0


def test_uncalibrated_setup_publishes_nan_with_flag_and_warns(harness):
    text = EXAMPLE_SETUP.read_text()
    start = text.index("[loadcell]")
    end = text.index("[patient]")
    h = harness(setup_text=text[:start] + text[end:]).start()
    h.wait_samples(10)
    s = h.samples()
    assert np.isnan(s["force"]).all()
    assert np.all(s["flags"] & pb.RAW_FLAG_UNCALIBRATED)
    wait_for(lambda: h.counter("samples") > 0 and h.statuses[-1].level == pb.LEVEL_WARNING, 5, what="warning")
    assert "no load-cell calibration" in h.statuses[-1].text


def test_late_subscriber_recovers_history_from_the_publisher_cache(harness):
    h = harness(dev={"time_scale": 0, "max_samples": 800}, batch_max_samples=10).start()
    assert h.dev.wait_done(20)
    h.wait_samples(800)
    got: list[int] = []
    late = zenoh.ext.declare_advanced_subscriber(
        h.session,
        keys.raw_key(WARD, BED),
        zenoh.handlers.FifoChannel(100_000),
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
    )
    try:

        def drained() -> bool:
            while (s := late.try_recv()) is not None:
                got.extend(codec.decode(s.payload.to_bytes(), pb.RawBatch).seq)
            return len(got) >= 800

        wait_for(drained, 10, what="history from the cache")
    finally:
        late.undeclare()
    assert sorted(got) == list(range(800))


def _request(h: AcqHarness, verb: keys.Verb, toml: str = "") -> pb.CommandReply:
    req = pb.CommandRequest(
        header=codec.make_header(pb.CommandRequest, ward=WARD, bed=BED, source="test/1"),
        verb=verb.value,
        setup_toml=toml,
    )
    replies = list(h.session.get(keys.command_key(WARD, BED, verb), payload=codec.encode(req), timeout=10))
    assert len(replies) == 1
    return codec.decode(replies[0].ok.payload.to_bytes(), pb.CommandReply)


def test_setup_push_accepted_is_saved_announced_and_survives_restart(harness, tmp_path):
    h = harness().start()
    h.wait_samples(5)
    new = EXAMPLE_SETUP.read_text().replace("body_mass_kg = 70.0", "body_mass_kg = 81.5")
    rep = _request(h, keys.Verb.SETUP, new)
    assert rep.ok, rep.error
    assert "revision 1" in rep.detail
    assert h.setup_path.read_text() == new
    wait_for(lambda: (h.drain(), any(s.revision == 1 for s in h.setups))[1], 5, what="setup announcement")
    ann = next(s for s in h.setups if s.revision == 1)
    assert parse_setup(ann.toml).patient.body_mass_kg == 81.5 and ann.origin == "push from test/1"
    # A restart keeps it, with its revision: a new service on the same file serves it.
    h.close()
    h2 = harness(setup_text=h.setup_path.read_text()).start()
    replies = list(h2.session.get(keys.setup_key(WARD, BED), timeout=5))
    served = codec.decode(replies[0].ok.payload.to_bytes(), pb.Setup)
    assert served.revision == 1 and parse_setup(served.toml).patient.body_mass_kg == 81.5


def test_setup_push_rejected_changes_nothing_and_says_why(harness):
    h = harness().start()
    before = h.setup_path.read_text()
    bad = before.replace("body_mass_kg = 70.0", "body_mass_kg = 7.0").replace('side = "right"', 'side = "up"')
    rep = _request(h, keys.Verb.SETUP, bad)
    assert not rep.ok
    assert "patient.body_mass_kg" in rep.error and "patient.side" in rep.error
    assert h.setup_path.read_text() == before
    replies = list(h.session.get(keys.setup_key(WARD, BED), timeout=5))
    assert codec.decode(replies[0].ok.payload.to_bytes(), pb.Setup).revision == 0
    h.wait_counter("setups_rejected")


def test_garbage_command_payload_is_counted_and_answered(harness):
    h = harness().start()
    replies = list(h.session.get(keys.command_key(WARD, BED, keys.Verb.RETARE), payload=b"\x01\x02", timeout=5))
    rep = codec.decode(replies[0].ok.payload.to_bytes(), pb.CommandReply)
    assert not rep.ok and "malformed" in rep.error
    h.wait_counter("decode_errors")


def test_retare_with_slack_band(harness, tmp_path):
    trial = tmp_path / "slack.csv"
    trial.write_text("t_s,force_N\n0,0\n10,0\n")
    h = harness(dev={"trial": trial, "noise_counts": 3.0, "time_scale": 1.0}).start()
    h.wait_samples(5)
    rep = _request(h, keys.Verb.RETARE)
    assert rep.ok, rep.error
    new = load_setup(h.setup_path).loadcell
    assert new.offset_counts == pytest.approx(83000.0, abs=3.0)
    assert new.scale_counts_per_n == 2280.0
    assert "revision 1" in rep.detail
    wait_for(lambda: (h.drain(), any(s.revision == 1 for s in h.setups))[1], 5, what="setup announcement")


def test_retare_refused_when_the_band_moves(harness, tmp_path):
    trial = tmp_path / "moving.csv"
    trial.write_text("t_s,force_N\n0,0\n0.5,20\n1,0\n")
    h = harness(dev={"trial": trial, "time_scale": 1.0}).start()
    h.wait_samples(5)
    before = h.setup_path.read_text()
    rep = _request(h, keys.Verb.RETARE)
    assert not rep.ok and "band not at rest" in rep.error
    assert h.setup_path.read_text() == before


def test_stop_publishes_a_final_status_and_returns_zero(harness):
    h = harness().start()
    h.wait_samples(5)
    h.stop_event.set()
    h.thread.join(10)
    assert h.rc == 0
    alive = keys.bed_alive_key(WARD, BED, "acquisition")
    wait_for(lambda: not list(h.session.liveliness().get(alive, timeout=1.0)), 5, what="token gone")


def test_host_times_follow_the_device_schedule_smoothly(harness):
    import time as _time

    h = harness(dev={"time_scale": 1.0})
    h.start()
    h.wait_samples(240, timeout_s=20)  # 3 s at 80 Hz
    s = h.samples()
    offset = _time.time_ns() - _time.monotonic_ns()  # the service's WallAnchor, within microseconds
    # The virtual device takes sample k at pace_start + k / rate (host monotonic time); it may write
    # it later (a late thread), which is transport delay, not sampling time.
    taken = (h.dev._pace_start * 1e9 + s["seq"] * 1e9 / 80.0 + offset).astype(np.int64)
    late = slice(len(taken) // 2, None)
    lag_ms = (s["t_host"][late] - taken[late]) / 1e6
    assert lag_ms.min() > -2.0, f"host time before the sample was taken: {lag_ms.min():.2f} ms"
    assert np.median(lag_ms) < 20.0, np.median(lag_ms)
    # Smooth: host times step with the device period, not with the read jitter.
    steps_ms = np.diff(s["t_host"][late]) / 1e6
    assert np.median(steps_ms) == pytest.approx(12.5, abs=0.05)
    assert np.percentile(lag_ms, 95) - np.percentile(lag_ms, 5) < 3.0  # about 0.001 ms on an idle machine


def test_wildcard_setup_query_is_answered_on_the_beds_own_key(harness):
    """A station asking every bed for its setup must learn which bed each reply is from."""
    h = harness().start()
    h.wait_samples(5)
    replies = list(h.session.get(keys.stream_expr(WARD, keys.Stream.SETUP), timeout=5))
    oks = [r.ok for r in replies if r.ok is not None]
    assert [str(r.key_expr) for r in oks] == [keys.setup_key(WARD, BED)]
    assert codec.decode(oks[0].payload.to_bytes(), pb.Setup).header.bed == BED
