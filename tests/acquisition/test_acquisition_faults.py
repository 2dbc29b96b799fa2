"""Every serial fault, injected by the virtual Arduino on a real pty while the service streams.

For each: the service never crashes, counts the fault on its status key, resumes the stream, and
never publishes a corrupt or duplicated sample (:meth:`AcqHarness.assert_clean`).
"""

from __future__ import annotations

import os

import numpy as np

from musclemon.messages import musclemon_pb2 as pb

from helpers.acquisition_harness import AcqHarness
from helpers.waiting import wait_for


def _streaming(h: AcqHarness, n: int = 40) -> int:
    h.wait_samples(n)
    return h.n_samples()


def _resumes(h: AcqHarness, after: int, more: int = 80) -> None:
    h.wait_samples(after + more)
    assert h.thread is not None and h.thread.is_alive(), "the service ended"


def test_garbage_bytes(harness):
    h = harness().start()
    n0 = _streaming(h)
    for _ in range(5):
        h.dev.inject_garbage(200)
    _resumes(h, n0)
    assert h.wait_counter("garbage_bytes", 200) >= 200
    h.assert_clean()


def test_partial_line(harness):
    h = harness().start()
    n0 = _streaming(h)
    h.dev.inject_partial_line()
    _resumes(h, n0)
    assert h.wait_counter("malformed_lines") >= 1
    h.assert_clean()


def test_overlong_line(harness):
    h = harness().start()
    n0 = _streaming(h)
    h.dev.inject_overlong_line(5000)
    _resumes(h, n0)
    assert h.wait_counter("overlong_lines") == 1
    h.assert_clean()


def test_non_ascii_line(harness):
    h = harness().start()
    n0 = _streaming(h)
    h.dev.inject_non_ascii()
    _resumes(h, n0)
    assert h.wait_counter("non_ascii_lines") == 1
    h.assert_clean()


def test_bad_checksums_are_dropped_and_leave_a_flagged_gap(harness):
    h = harness().start()
    n0 = _streaming(h)
    h.dev.inject_bad_checksum(3)
    _resumes(h, n0)
    assert h.wait_counter("checksum_errors") == 3
    assert h.wait_counter("missing_samples", 3) == 3
    s = h.samples()
    gaps = np.flatnonzero(np.diff(s["seq"]) != 1)
    assert len(gaps) == 1 and s["seq"][gaps[0] + 1] - s["seq"][gaps[0]] == 4
    assert s["flags"][gaps[0] + 1] & pb.RAW_FLAG_GAP_BEFORE
    h.assert_clean()


def test_dropped_samples_are_counted_as_a_gap(harness):
    h = harness().start()
    n0 = _streaming(h)
    h.dev.drop(25)
    _resumes(h, n0)
    assert h.wait_counter("gaps") == 1
    assert h.counter("missing_samples") == 25
    s = h.samples()
    i = int(np.flatnonzero(s["flags"] & pb.RAW_FLAG_GAP_BEFORE)[0])
    assert s["seq"][i] - s["seq"][i - 1] == 26
    h.assert_clean()


def test_reset_mid_stream_starts_a_new_device_session(harness):
    h = harness().start()
    n0 = _streaming(h)
    h.dev.reset()
    _resumes(h, n0)
    assert h.wait_counter("resets") == 1
    s = h.samples()
    sessions = sorted(set(s["session"].tolist()))
    assert len(sessions) == 2 and sessions[1] == sessions[0] + 1
    first_new = int(np.flatnonzero(s["session"] == sessions[1])[0])
    assert s["seq"][first_new] == 0
    assert s["flags"][first_new] & pb.RAW_FLAG_DEVICE_RESET and s["flags"][first_new] & pb.RAW_FLAG_CLOCK_STEP
    assert np.all(np.diff(s["seq"][s["session"] == sessions[1]]) == 1)
    h.assert_clean()


def test_wrong_baud_noise_makes_the_service_reconnect(harness):
    h = harness().start()
    n0 = _streaming(h)
    h.dev.wrong_baud(1.5)
    h.wait_counter("wrong_baud_suspected", 1, timeout_s=10)
    assert h.wait_counter("reconnects") >= 1
    wait_for(lambda: (h.drain(), h.statuses[-1].gauges["baud"] != 115200)[1], 5, what="autobaud to the next rate")
    _resumes(h, n0)
    assert h.counter("non_ascii_lines") > 0
    h.assert_clean()


def test_stall_is_detected_and_the_stream_resumes(harness):
    h = harness().start()
    n0 = _streaming(h)
    h.dev.stall(1.2)
    assert h.wait_counter("stalls") >= 1
    _resumes(h, n0)
    s = h.samples()
    # A hung firmware skips time, not sequence numbers: no gap, but a jump of the device clock.
    assert h.counter("missing_samples") == 0
    assert np.max(np.diff(s["t_dev"])) > 5e9  # 1.2 s of wall time at time scale 10
    h.assert_clean()


def test_unplug_port_vanishes_then_replug_under_the_same_name(harness):
    h = harness().start()
    # a reboot is recognised by the device's count going back (docs/serial-protocol.md): stream long enough
    # that the samples the rebooted device sends before the host reopens the port do not outnumber these
    n0 = _streaming(h, 600)
    old = h.dev.path
    h.dev.unplug()
    wait_for(lambda: not os.path.exists(old), 5, what="the pty to vanish")
    h.wait_counter("disconnects")
    wait_for(lambda: (h.drain(), h.statuses[-1].level == pb.LEVEL_ERROR)[1], 5, what="status error while unplugged")
    assert h.statuses[-1].gauges["connected"] == 0.0 and "disconnected" in h.statuses[-1].text
    h.dev.replug()  # new pty, same symlink, device reboots
    _resumes(h, n0)
    assert h.wait_counter("reconnects") >= 1 and h.wait_counter("resets") == 1
    h.assert_clean()


def test_replug_under_a_new_name_is_found_by_port_auto(harness, tmp_path):
    first = tmp_path / "ttyMM0"
    h = harness(dev={"link": first}, port="auto", port_globs=(str(tmp_path / "ttyMM*"),))
    h.start()
    n0 = _streaming(h)
    h.dev.unplug()
    h.wait_counter("disconnects")
    h.dev.replug(link=tmp_path / "ttyMM1")
    _resumes(h, n0)
    assert h.wait_counter("reconnects") >= 1
    wait_for(lambda: (h.drain(), "ttyMM1" in h.statuses[-1].text)[1], 5, what="status naming ttyMM1")
    h.assert_clean()


def test_port_auto_ignores_a_port_that_is_not_our_device(harness, tmp_path):
    # A pty that never answers with a hello is probed and skipped; the real device is then found.
    import pty

    master, slave = pty.openpty()
    try:
        os.symlink(os.ttyname(slave), tmp_path / "ttyMM0")
        h = harness(
            dev={"link": tmp_path / "ttyMM5"}, port="auto", port_globs=(str(tmp_path / "ttyMM*"),), probe_timeout_s=0.5
        )
        h.start()
        _streaming(h)
        assert h.wait_counter("probe_failures") >= 1
        wait_for(lambda: (h.drain(), "ttyMM5" in h.statuses[-1].text)[1], 5, what="status naming ttyMM5")
    finally:
        os.close(master)
        os.close(slave)


def test_missing_port_is_retried_until_it_appears(harness):
    h = harness()
    h.start(device=False)  # the service starts before the device exists
    h.wait_counter("open_failures", 2)
    assert h.statuses[-1].level == pb.LEVEL_ERROR
    h.dev.start()
    _streaming(h)
    h.assert_clean()


def test_random_drops_and_garbage_together_every_sent_sample_published_once(harness):
    h = harness(dev={"time_scale": 10.0, "max_samples": 1600})
    h.dev.drop_prob = 0.01
    h.dev.garbage_prob = 0.01
    h.start()
    assert h.dev.wait_done(20)
    sent = h.dev.counters["samples_sent"]
    dropped = h.dev.counters["samples_dropped"]
    assert dropped > 0 and h.dev.counters["garbage_bytes"] > 0, f"the faults did not happen: {h.dev.counters}"
    h.wait_samples(sent)
    s = h.samples()
    assert sorted(s["seq"].tolist()) == sorted(h.dev.sent_seq), "a sent sample was lost or one was invented"
    # Drops before the first and after the last sample are invisible to the host; all others are counted.
    first, last = min(h.dev.sent_seq), max(h.dev.sent_seq)
    inner_dropped = (last - first + 1) - sent
    assert h.wait_counter("missing_samples", inner_dropped) == inner_dropped
    assert h.counter("garbage_bytes") > 0
    h.assert_clean()


def test_an_unexpected_exception_in_the_loop_is_counted_and_the_stream_goes_on(harness, monkeypatch):
    from musclemon.serial_protocol import LineParser

    real = LineParser.feed
    calls = {"n": 0}

    def flaky(self, data):
        calls["n"] += 1
        if calls["n"] == 5:
            raise RuntimeError("injected bug")
        return real(self, data)

    monkeypatch.setattr(LineParser, "feed", flaky)
    h = harness().start()
    n0 = _streaming(h)
    assert h.wait_counter("loop_errors") == 1
    _resumes(h, n0)
    h.assert_clean()


def test_port_auto_with_device_id_picks_that_device_among_two(harness, tmp_path):
    from musclemon.simulate.arduino import VirtualArduino

    other = VirtualArduino(None, device_id="virt-other", link=tmp_path / "ttyMM0", autostart=False).start()
    try:
        h = harness(
            dev={"link": tmp_path / "ttyMM1"},
            port="auto",
            port_globs=(str(tmp_path / "ttyMM*"),),
            device_id="virt-1",
            probe_timeout_s=0.5,
        )
        h.start()
        _streaming(h)
        assert {b.device_id for b in h.batches} == {"virt-1"}
        assert h.wait_counter("probe_failures") >= 1  # virt-other answered, but is not ours
        assert other.counters["samples_sent"] == 0
    finally:
        other.close()
