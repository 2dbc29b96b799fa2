"""The virtual Arduino: a real pty that speaks the protocol, answers commands, and injects faults."""

from __future__ import annotations

import os
import subprocess
import time

import numpy as np
import pytest
import serial

from musclemon import serial_protocol as sp
from musclemon.bedsetup import load_setup
from musclemon.simulate.arduino import VirtualArduino

from helpers.paths import EXAMPLE_SETUP
from helpers.proc import musclemon_cmd
from helpers.waiting import wait_for


class _Reader:
    """The host side: pyserial on the pty, everything parsed with the real parser."""

    def __init__(self, port: str) -> None:
        self.ser = serial.Serial(port, 115200, timeout=0.02)
        self.parser = sp.LineParser()
        self.parser._fresh = False
        self.seq: list[int] = []
        self.t_us: list[int] = []
        self.counts: list[int] = []
        self.events: list = []

    def pump(self) -> None:
        data = self.ser.read(max(1, self.ser.in_waiting))
        r = self.parser.feed(data)
        self.seq += r.seq.tolist()
        self.t_us += r.t_us.tolist()
        self.counts += r.counts.tolist()
        self.events += [e for _, e in r.events]

    def until(self, cond, timeout_s: float = 5.0, what: str = "") -> None:
        def ok():
            self.pump()
            return cond()

        wait_for(ok, timeout_s, interval_s=0.0, what=what)

    def send(self, verb: str, arg: float | None = None) -> None:
        self.ser.write(sp.format_command(verb, arg))

    def close(self) -> None:
        self.ser.close()


@pytest.fixture
def device(tmp_path):
    made = []

    def make(**kw):
        kw.setdefault("link", tmp_path / "tty")
        d = VirtualArduino(load_setup(EXAMPLE_SETUP), **kw).start()
        made.append(d)
        return d

    yield make
    for d in made:
        d.close()


def test_hello_then_nothing_until_start_then_samples(device):
    dev = device(autostart=False, rate_hz=80.0, time_scale=5.0, device_id="virt-7")
    assert os.path.realpath(dev.link) == dev.path and dev.path.startswith("/dev/pts/")
    r = _Reader(dev.port)
    try:
        r.send("HELLO")
        r.until(lambda: r.events, what="hello")
        assert r.events[0] == sp.Hello(1, "sim-1.0.0", "HX711", 80.0, "virt-7")
        end = time.monotonic() + 0.3  # absence over a short window: no samples before START
        while time.monotonic() < end:
            r.pump()
        assert r.seq == []
        r.send("START")
        r.until(lambda: len(r.seq) >= 50, what="samples")
        assert r.seq[:50] == list(range(50))
        assert np.all(np.diff(r.t_us) == 12500)
        assert sp.Ack("START", True) in r.events
    finally:
        r.close()


def test_stop_rate_tare_and_a_bad_command(device):
    dev = device(autostart=True, time_scale=5.0)
    r = _Reader(dev.port)
    try:
        r.until(lambda: len(r.seq) >= 5)
        r.send("RATE", 250)
        r.until(lambda: sp.Ack("RATE", True, "250") in r.events, what="rate ack")
        n = len(r.seq)
        r.until(lambda: len(r.seq) >= n + 20)
        assert np.all(np.diff(r.t_us[-15:]) == 4000)
        r.send("TARE")
        r.until(lambda: any(isinstance(e, sp.Ack) and e.verb == "TARE" for e in r.events), what="tare")
        tare = next(e for e in r.events if isinstance(e, sp.Ack) and e.verb == "TARE")
        assert 82000 < float(tare.detail) < 83000 + 40 * 2280
        r.ser.write(b"C,FLY\n")
        r.until(lambda: any(isinstance(e, sp.DeviceError) for e in r.events), what="error line")
        r.send("STOP")
        r.until(lambda: sp.Ack("STOP", True) in r.events, what="stop ack")
        n = len(r.seq)
        end = time.monotonic() + 0.2
        while time.monotonic() < end:
            r.pump()
        assert len(r.seq) == n, "samples after STOP"
        assert r.parser.counters.checksum_errors == 0 and r.parser.counters.malformed_lines == 0
    finally:
        r.close()


def test_counts_come_from_the_patient_simulator(device):
    from musclemon.simulate.patient import ExercisePlan, PatientSimulator

    dev = device(autostart=False, time_scale=0, seed=3, max_samples=400)
    r = _Reader(dev.port)
    try:
        r.send("START")
        r.until(lambda: len(r.seq) >= 400, what="400 samples")
    finally:
        r.close()
    want = PatientSimulator(load_setup(EXAMPLE_SETUP), ExercisePlan(), rate_hz=80.0, seed=3).block(400).adc_counts
    assert r.counts == want.tolist()


def test_unplug_makes_the_port_vanish_and_replug_gives_a_new_name(device, tmp_path):
    dev = device(time_scale=5.0)
    r = _Reader(dev.port)
    old = dev.path
    r.until(lambda: len(r.seq) >= 5)
    dev.unplug()
    with pytest.raises(serial.SerialException):
        end = time.monotonic() + 5  # what was buffered reads out first, then the read fails
        while time.monotonic() < end:
            r.ser.read(65536)
    r.close()
    wait_for(lambda: not os.path.exists(old), 5, what="pty gone")
    assert not dev.link.exists()
    dev.replug(link=tmp_path / "tty2")
    assert dev.link == tmp_path / "tty2" and os.path.realpath(dev.link) == dev.path
    r2 = _Reader(dev.port)
    try:
        r2.until(lambda: len(r2.seq) >= 5)
        assert r2.seq[0] < 10  # rebooted
    finally:
        r2.close()


def test_fault_lines_are_what_the_parser_counts(device):
    dev = device(time_scale=5.0)
    r = _Reader(dev.port)
    try:
        r.until(lambda: len(r.seq) >= 5)
        dev.inject_bad_checksum(2)
        dev.inject_overlong_line(300)
        dev.inject_non_ascii()
        dev.drop(7)
        r.until(
            lambda: (
                r.parser.counters.checksum_errors == 2
                and r.parser.counters.overlong_lines == 1
                and r.parser.counters.non_ascii_lines == 1
            ),
            what="counted faults",
        )
        r.until(lambda: len(r.seq) >= 60)
        gaps = np.diff(r.seq)
        assert sorted(gaps[gaps > 1].tolist()) == [3, 8]  # 2 bad checksums, 7 dropped
        assert set(r.seq) <= set(dev.sent_seq)
    finally:
        r.close()


def test_same_seed_same_bytes(tmp_path):
    outs = []
    for i in range(2):
        d = VirtualArduino(
            load_setup(EXAMPLE_SETUP), seed=11, time_scale=0, max_samples=200, autostart=False, link=tmp_path / f"t{i}"
        ).start()
        r = _Reader(d.port)
        try:
            r.send("START")
            r.until(lambda r=r: len(r.seq) >= 200)
            outs.append(r.counts)
        finally:
            r.close()
            d.close()
    assert outs[0] == outs[1]


def test_trial_file_is_played(device, tmp_path):
    trial = tmp_path / "t.csv"
    trial.write_text("t_s,force_N\n0,0\n1,10\n2,0\n")
    dev = device(trial=trial, noise_counts=0.0, time_scale=0, max_samples=160, autostart=False)
    r = _Reader(dev.port)
    try:
        r.send("START")
        r.until(lambda: len(r.seq) >= 160)
    finally:
        r.close()
    force = (np.array(r.counts) - 83000.0) / 2280.0
    assert force[80] == pytest.approx(10.0, abs=0.01) and force[0] == pytest.approx(0.0, abs=0.01)


def test_command_line_prints_ready_and_serves(tmp_path):
    link = tmp_path / "cli.tty"
    p = subprocess.Popen(
        musclemon_cmd(
            "simulate",
            "arduino",
            "--setup",
            str(EXAMPLE_SETUP),
            "--link",
            str(link),
            "--seed",
            "2",
            "--rate-hz",
            "80",
            "--duration-s",
            "20",
        ),
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        line = p.stdout.readline()
        assert "virtual arduino ready" in line and str(link) in line
        r = _Reader(str(link))
        try:
            r.until(lambda: len(r.seq) >= 5, 10)
        finally:
            r.close()
        os.killpg(p.pid, 15)
        assert p.wait(10) == 0
        assert not link.exists()
    finally:
        if p.poll() is None:
            os.killpg(p.pid, 9)
            p.wait()


def test_command_line_rejects_a_bad_setup_and_rate(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry]\n")
    p = subprocess.run(
        musclemon_cmd("simulate", "arduino", "--setup", str(bad)), capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 2 and "geometry.S1_mm is missing" in p.stderr
    p = subprocess.run(
        musclemon_cmd("simulate", "arduino", "--setup", str(EXAMPLE_SETUP), "--rate-hz", "5000"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2 and "--rate-hz 5000" in p.stderr


def test_command_line_fault_schedule_resets_the_device(tmp_path):
    link = tmp_path / "faulty.tty"
    p = subprocess.Popen(
        musclemon_cmd(
            "simulate",
            "arduino",
            "--setup",
            str(EXAMPLE_SETUP),
            "--link",
            str(link),
            "--rate-hz",
            "200",
            "--reset-every-s",
            "0.4",
            "--duration-s",
            "20",
        ),
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        assert "virtual arduino ready" in p.stdout.readline()
        r = _Reader(str(link))
        try:
            r.until(lambda: sum(isinstance(e, sp.Hello) for e in r.events) >= 2, 10, what="a reset's hello")
            r.until(lambda: any(b < a for a, b in zip(r.seq, r.seq[1:], strict=False)), 10, what="seq restart")
        finally:
            r.close()
    finally:
        os.killpg(p.pid, 15)
        assert p.wait(10) == 0
