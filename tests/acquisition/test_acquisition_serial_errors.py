"""A bed host that says what is wrong: serial failures logged at once with the OS reason, then summarised.

Real ports (a path that does not exist, /dev/null, a real pty), the service in-process and as a
subprocess, its status read from a real zenoh session on loopback.
"""

from __future__ import annotations

import logging
import os
import pty
import shutil
import threading

import pytest
import serial
import zenoh

from musclemon import keys
from musclemon.acquisition.serial_link import FailureLog, SerialLink, os_reason
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

from helpers.paths import EXAMPLE_SETUP
from helpers.waiting import wait_for

LINK_LOGGER = "musclemon.acquisition.serial_link"


def _open_error(path: str) -> BaseException:
    ser = serial.Serial()
    ser.port = path
    with pytest.raises((serial.SerialException, OSError)) as e:
        ser.open()
    return e.value


def test_os_reason_is_the_operating_systems_words_not_pyserials_wrapping(tmp_path):
    missing = _open_error(str(tmp_path / "ttyACM9"))
    assert os_reason(missing).startswith("[Errno 2] No such file or directory (is the Arduino plugged in?")
    assert "could not open port" not in os_reason(missing), "pyserial's wrapper repeats the port"
    not_a_tty = _open_error("/dev/null")
    assert os_reason(not_a_tty) == "[Errno 25] Inappropriate ioctl for device (that path is not a serial port)"


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_failure_log_logs_at_once_then_at_doubling_intervals_with_the_count(caplog):
    clock = _Clock()
    flog = FailureLog(logging.getLogger("test.failures"), first_s=1.0, max_s=4.0, episode_gap_s=30.0, clock=clock)
    with caplog.at_level(logging.WARNING, logger="test.failures"):
        for _ in range(80):  # a retry every 0.125 s (exact in binary) for 10 s
            flog.report("open", "cannot open /dev/ttyACM9: [Errno 2] No such file or directory")
            clock.t += 0.125
    lines = [r.getMessage() for r in caplog.records]
    # at once, then after 1, 2, 4, 4 s (capped): t = 0, 1.0, 3.0, 7.0 of the 10 s
    assert len(lines) == 4, lines
    assert lines[0] == "cannot open /dev/ttyACM9: [Errno 2] No such file or directory"
    assert lines[1].endswith("[repeated 8 more times in the last 1 s, 9 in all over 1 s]"), lines[1]
    assert lines[2].endswith("[repeated 16 more times in the last 2 s, 25 in all over 3 s]"), lines[2]
    assert lines[3].endswith("[repeated 32 more times in the last 4 s, 57 in all over 7 s]"), lines[3]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="test.failures"):
        flog.report("open", "cannot open /dev/ttyACM9: [Errno 13] Permission denied")  # a new reason: at once
        clock.t += 31.0
        flog.report("open", "cannot open /dev/ttyACM9: [Errno 13] Permission denied")  # after a quiet spell
    assert [r.getMessage() for r in caplog.records] == ["cannot open /dev/ttyACM9: [Errno 13] Permission denied"] * 2
    ep = flog.clear("open")
    assert ep is not None and ep.total == 1 and flog.active("open") is None


def test_a_real_pty_that_vanishes_is_logged_with_its_port_and_so_is_the_reconnection(tmp_path, caplog):
    master, slave = pty.openpty()
    path = tmp_path / "ttyACM0"  # a stable name, as /dev/serial/by-id gives one
    path.symlink_to(os.ttyname(slave))
    stop = threading.Event()
    link = SerialLink(str(path), stop=stop, backoff_initial_s=0.01, backoff_max_s=0.02)
    try:
        with caplog.at_level(logging.INFO, logger=LINK_LOGGER):
            wait_for(lambda: (link.read(), link.connected)[1], 5, what=f"{path} opened")
            os.close(master)  # the other end goes away: reads fail
            os.close(slave)
            wait_for(lambda: (link.read(), link.counters.disconnects)[1], 5, what="the loss noticed")
            master, slave = pty.openpty()  # replugged: the same name, another pty
            path.unlink()
            path.symlink_to(os.ttyname(slave))
            wait_for(lambda: (link.read(), link.counters.reconnects)[1], 5, what="the reconnection")
        msgs = [r.getMessage() for r in caplog.records]
        lost = [i for i, m in enumerate(msgs) if m.startswith(f"serial {path} lost: ")]
        connected = [i for i, m in enumerate(msgs) if m.startswith(f"serial: connected to {path}")]
        assert len(lost) == 1 and len(connected) == 2, msgs
        assert connected[0] < lost[0] < connected[1], "connected, lost, connected again: each said at once"
        assert link.last_error == ""
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_missing_port_is_logged_at_once_summarised_and_carried_by_the_status(harness, tmp_path, caplog):
    port = str(tmp_path / "ttyACM9")
    h = harness(dev={"link": tmp_path / "ttyACM9"}, port=port, backoff_max_s=0.1)  # the device appears there later
    want = f"serial: cannot open {port}: [Errno 2] No such file or directory"
    with caplog.at_level(logging.INFO, logger=LINK_LOGGER):
        h.start(device=False)
        wait_for(
            lambda: any(r.getMessage().startswith(want) for r in caplog.records), 2, what="the failure logged at once"
        )
        # the station sees the reason, not only a counter
        wait_for(
            lambda: (h.drain(), h.statuses and want.removeprefix("serial: ") in h.statuses[-1].text)[1],
            5,
            what="status text naming the port and the reason",
        )
        assert h.statuses[-1].level == pb.LEVEL_ERROR
        assert h.statuses[-1].text.startswith(f"serial disconnected: cannot open {port}: [Errno 2]")
        # ~30 retries over 3 s: one line at once, then the summaries after 1 s and 3 s (and no more)
        h.wait_counter("open_failures", 25, timeout_s=10)
        wait_for(lambda: sum(want in r.getMessage() for r in caplog.records) >= 3, 6, what="two summary lines")
        lines = [r.getMessage() for r in caplog.records if want in r.getMessage()]
        failures = h.counter("open_failures")
        assert len(lines) <= 4 < failures, f"{len(lines)} log lines for {failures} failures: {lines}"
        assert "[repeated " in lines[1] and " more times in the last 1 s," in lines[1], lines[1]
        assert " attempts over " in h.statuses[-1].text, h.statuses[-1].text
        h.dev.start()  # the device appears: one line saying so, with how long it took
        h.wait_samples(20)
        wait_for(
            lambda: any("failed attempts over" in r.getMessage() for r in caplog.records), 5, what="the recovery line"
        )
    rec = next(r.getMessage() for r in caplog.records if "failed attempts over" in r.getMessage())
    assert rec.startswith(f"serial: connected to {port} after ")


def test_the_console_script_prints_the_reason_at_once_and_publishes_it(service, bus_args, rendezvous, tmp_path):
    _, session = rendezvous
    setup = tmp_path / "bed.toml"
    shutil.copyfile(EXAMPLE_SETUP, setup)
    port = str(tmp_path / "ttyACM9")
    sub = session.declare_subscriber(keys.bed_status_key("w1", "9", "acquisition"), zenoh.handlers.FifoChannel(1000))
    try:
        p = service(
            "acquisition",
            "--ward",
            "w1",
            "--bed",
            "9",
            "--port",
            port,
            "--setup",
            str(setup),
            "--status-period-s",
            "0.2",
            *bus_args,
        )
        p.wait_line("ready")
        line = p.wait_line("cannot open", timeout_s=5)
        assert line == (
            f"WARNING musclemon.acquisition.serial_link: serial: cannot open {port}: [Errno 2] No such file or"
            " directory (is the Arduino plugged in? `--port auto` finds it under another name)"
        )
        got: list[pb.Status] = []

        def status_names_it() -> bool:
            while (s := sub.try_recv()) is not None:
                got.append(codec.decode(s.payload.to_bytes(), pb.Status))
            return any(f"cannot open {port}: [Errno 2] No such file or directory" in m.text for m in got)

        wait_for(status_names_it, 10, what="the status on the bus naming the port and the reason")
        assert p.stop() == 0, p.output
    finally:
        sub.undeclare()
