"""``--port auto`` candidate ordering by USB VID:PID and globs, and the backoff of SerialLink."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

from musclemon.acquisition import serial_link
from musclemon.acquisition.serial_link import SerialLink, candidate_ports


def test_known_usb_ids_come_first_then_globs_without_duplicates(monkeypatch, tmp_path):
    arduino = tmp_path / "ttyACM0"
    ch340 = tmp_path / "ttyUSB3"
    mouse = tmp_path / "ttyUSB9"
    other = tmp_path / "ttyS0"
    for p in (arduino, ch340, mouse, other):
        p.write_text("")
    ports = [
        SimpleNamespace(device=str(mouse), vid=0x046D, pid=0xC52B),  # a USB receiver: not ours
        SimpleNamespace(device=str(ch340), vid=0x1A86, pid=0x7523),  # CH340 clone
        SimpleNamespace(device=str(arduino), vid=0x2341, pid=0x0043),  # Arduino Uno
        SimpleNamespace(device=str(other), vid=None, pid=None),
    ]
    monkeypatch.setattr(serial_link.list_ports, "comports", lambda: ports)
    got = candidate_ports([str(tmp_path / "ttyUSB*")])
    assert got[:2] == [str(ch340), str(arduino)]
    assert got[2:] == [str(mouse)]  # the glob adds the others once; ttyS0 matches nothing


def test_missing_port_backoff_doubles_up_to_the_limit(tmp_path):
    stop = threading.Event()
    link = SerialLink(
        str(tmp_path / "absent"), stop=stop, read_timeout_s=0.002, backoff_initial_s=0.01, backoff_max_s=0.04
    )
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.5:
        data, _ = link.read()
        assert data == b""
    # 0.01 + 0.02 + 0.04 + 0.04 ... : about 13 attempts in 0.5 s, not hundreds.
    assert 5 <= link.counters.open_failures <= 20, link.counters
    assert "cannot open" in link.last_error and not link.connected
