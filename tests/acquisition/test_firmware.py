"""The Arduino sketch, compiled on the host against a shim of the Arduino/HX711 API, run, and parsed
with the Python parser: firmware and host cannot drift apart (docs/serial-protocol.md)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from musclemon import serial_protocol as sp

from helpers.paths import REPO

FIRMWARE = REPO / "services" / "acquisition" / "musclemon" / "acquisition" / "firmware"
HOST = FIRMWARE / "host"


@pytest.fixture(scope="module")
def firmware_exe(tmp_path_factory) -> Path:
    gxx = shutil.which("g++")
    if gxx is None:
        pytest.skip("g++ is not installed")
    exe = tmp_path_factory.mktemp("fw") / "musclemon_fw_host"
    cmd = [
        gxx,
        "-std=c++17",
        "-O1",
        "-Wall",
        "-Wextra",
        "-Werror",
        f"-I{HOST}",
        str(HOST / "host_main.cpp"),
        "-o",
        str(exe),
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, f"the sketch does not compile:\n{p.stderr}"
    return exe


def _run(exe: Path, duration_us: int, commands: list[tuple[int, str]] = (), start_us: int = 0) -> bytes:
    stdin = "".join(f"@{t} {c}\n" for t, c in commands)
    p = subprocess.run(
        [str(exe), str(duration_us), str(start_us)], input=stdin.encode(), capture_output=True, timeout=60
    )
    assert p.returncode == 0, p.stderr
    return p.stdout


def _parse(out: bytes) -> tuple[sp.ParseResult, sp.LineParser]:
    parser = sp.LineParser()
    parser._fresh = False  # the firmware's first byte is a line start: nothing may be partial
    return parser.feed(out), parser


def _clean(parser: sp.LineParser) -> None:
    c = parser.counters.as_dict()
    bad = {k: v for k, v in c.items() if k not in ("lines", "samples", "comments") and v}
    assert not bad, f"the Python parser rejected firmware output: {bad}"
    assert c["comments"] == 1, "one '# boot' line, which ends a line a reset may have cut"


def test_boot_hello_and_80_hz_stream_parse_cleanly(firmware_exe):
    out = _run(firmware_exe, 2_000_000)
    r, parser = _parse(out)
    _clean(parser)
    assert r.events[0] == (0, sp.Hello(1, "1.0.0", "HX711", 80.0, "ARD-HX711-01"))
    assert len(r) == 160
    assert r.seq.tolist() == list(range(160))
    assert np.all(np.diff(r.t_us) == 12500)
    assert r.counts.min() >= 83000 and r.counts.max() <= 83000 + 15 * 2280


def test_sample_lines_are_byte_identical_to_the_python_formatter(firmware_exe):
    out = _run(firmware_exe, 1_000_000)
    for line in out.splitlines(keepends=True):
        if line.startswith(b"S,"):
            assert sp.format_sample(*sp.parse_line(line)) == line


def test_commands_rate_stop_start_tare_hello_and_bad_ones(firmware_exe):
    cmds = [
        (0, sp.format_command("HELLO").decode().strip()),
        (500_000, sp.format_command("RATE", 250).decode().strip()),
        (1_000_000, "C,STOP"),  # without checksum, as a person types it
        (1_500_000, sp.format_command("START").decode().strip()),
        (1_600_000, sp.format_command("TARE").decode().strip()),
        (1_700_000, "C,RATE,1000"),  # 1 kHz does not fit 115200 baud
        (1_750_000, "C,START*0000"),
        (1_760_000, "C,JUMP"),
        (1_770_000, "C,RATE,12.5"),
        (1_780_000, "C," + "X" * 200),
    ]
    r, parser = _parse(_run(firmware_exe, 2_000_000, cmds))
    _clean(parser)
    events = [e for _, e in r.events]
    hellos = [e for e in events if isinstance(e, sp.Hello)]
    assert len(hellos) == 2
    acks = {(e.verb, e.ok) for e in events if isinstance(e, sp.Ack)}
    assert {("RATE", True), ("STOP", True), ("START", True), ("TARE", True), ("RATE", False)} <= acks
    assert [e.detail for e in events if isinstance(e, sp.Ack) and e.verb == "RATE" and not e.ok] == ["baud"]
    errors = [e.text for e in events if isinstance(e, sp.DeviceError)]
    assert errors == ["checksum", "unknown", "argument"], errors  # the over-long command is dropped whole
    tare = next(e for e in events if isinstance(e, sp.Ack) and e.verb == "TARE")
    assert 83000 <= int(tare.detail) <= 83000 + 15 * 2280
    # Sequence numbers never skip, whatever the rate or a stop; device time shows the stop.
    assert r.seq.tolist() == list(range(len(r)))
    dt = np.diff(r.t_us)
    t_rel = r.t_us - r.t_us[0]
    assert np.all(dt[(t_rel[1:] > 100_000) & (t_rel[1:] < 490_000)] == 12500)
    assert np.all(dt[(t_rel[1:] > 520_000) & (t_rel[1:] < 990_000)] == 4000)
    assert dt.max() >= 490_000  # the half second stopped


def test_micros_wrap_keeps_the_period(firmware_exe):
    start = (1 << 32) - 500_000  # micros() wraps after half a second
    r, parser = _parse(_run(firmware_exe, 1_000_000, start_us=start))
    _clean(parser)
    assert len(r) == 80
    assert np.all(np.diff(r.t_us) % (1 << 32) == 12500)
    assert r.t_us[0] == start and r.t_us[-1] < 500_000
