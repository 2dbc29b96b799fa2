"""The bedside firmware built for the Uno (avr-gcc, Arduino core) and run, as the very ELF a hospital
flashes, on an emulated ATmega328P (simavr) with a modelled HX711 and UART0 on a real pty.

Every assertion compares the firmware's output with what the modelled HX711 handed it, conversion
by conversion (:attr:`EmulatedUno.read_counts`), or with the Python side of the protocol. Skipped,
naming the Debian packages, on a machine without the toolchain (scripts/ensure_test_deps.py installs
them when it can). tests/acquisition/test_firmware.py stays the fast unit test of the framing.
"""

from __future__ import annotations

import binascii
import shutil

import numpy as np
import pytest
import serial

from musclemon import keys
from musclemon import serial_protocol as sp
from musclemon.bedsetup import load_setup
from musclemon.simulate.uno import FLASH_BYTES, RAM_BYTES, EmulatedUno, build, missing_toolchain, timing_figures

from helpers.paths import EXAMPLE_SETUP
from helpers.waiting import wait_for

HELLO = sp.Hello(1, "1.0.0", "HX711", 80.0, "ARD-HX711-01")


@pytest.fixture(scope="module")
def built():
    missing = missing_toolchain()
    if missing:
        pytest.skip(f"the AVR toolchain and simavr are not installed (Debian packages {' '.join(missing)})")
    return build()


@pytest.fixture
def uno(built, tmp_path):
    made: list[EmulatedUno] = []

    def make(**kw) -> EmulatedUno:
        kw.setdefault("link", tmp_path / "uno.tty")
        kw.setdefault("speed", 0.0)  # as fast as this machine goes: the same cycles, sooner
        u = EmulatedUno(load_setup(EXAMPLE_SETUP), **kw).start()
        made.append(u)
        return u

    yield make
    for u in made:
        u.close()
        assert u.returncode == 0, f"the emulator ended with {u.returncode}: {u.stderr_tail()}"


class _Host:
    """The host side: pyserial on the pty, every byte kept, everything parsed with the real parser."""

    def __init__(self, port: str) -> None:
        self.ser = serial.Serial(port, 115200, timeout=0.02)
        self.parser = sp.LineParser()
        self.raw = b""
        self.seq: list[int] = []
        self.t_us: list[int] = []
        self.counts: list[int] = []
        self.events: list[tuple[int, object]] = []  # (index of the next sample, event)

    def pump(self) -> None:
        data = self.ser.read(max(1, self.ser.in_waiting))
        self.raw += data
        n0 = len(self.seq)
        r = self.parser.feed(data)
        self.seq += r.seq.tolist()
        self.t_us += r.t_us.tolist()
        self.counts += r.counts.tolist()
        self.events += [(n0 + pos, ev) for pos, ev in r.events]

    def until(self, cond, timeout_s: float = 20.0, what: str = "") -> None:
        def ok():
            self.pump()
            return cond()

        wait_for(ok, timeout_s, interval_s=0.0, what=what)

    def send(self, line: bytes | str) -> None:
        self.ser.write(line if isinstance(line, bytes) else line.encode() + b"\n")

    def of(self, kind: type) -> list:
        return [e for _, e in self.events if isinstance(e, kind)]

    def after_last_hello(self) -> tuple[list[int], list[int], list[int]]:
        i = max(pos for pos, e in self.events if isinstance(e, sp.Hello))
        return self.seq[i:], self.t_us[i:], self.counts[i:]

    def complete_lines(self) -> list[bytes]:
        """Every whole line received after the first newline (the first may have begun before open)."""
        body = self.raw[self.raw.index(b"\n") + 1 :]
        return body[: body.rindex(b"\n") + 1].splitlines(keepends=True)

    def assert_clean(self, resets: int = 0, dropped_bytes: int = 0) -> None:
        """Nothing rejected but the line cut by opening the port, one line cut by each reset (ended by
        the "# boot" comment that comes first after a boot), and one line per byte the emulator's UART
        dropped because this host did not read in time (a loaded test machine; a real USB bridge does the
        same)."""
        c = self.parser.counters.as_dict()
        ok = ("lines", "samples", "partial_lines", "garbage_bytes", "comments", "malformed_lines")
        bad = {k: v for k, v in c.items() if k not in ok and v}
        assert not bad, f"the parser rejected firmware output: {bad}"
        assert c["partial_lines"] <= 1, "only the line cut by opening the port may be partial"
        assert c["malformed_lines"] <= resets + dropped_bytes, (
            f"{c['malformed_lines']} malformed lines, {resets} resets, {dropped_bytes} bytes dropped by the UART"
        )

    def close(self) -> None:
        self.ser.close()


@pytest.fixture
def host():
    opened: list[_Host] = []

    def make(port: str) -> _Host:
        h = _Host(port)
        opened.append(h)
        return h

    yield make
    for h in opened:
        h.close()


def _reboot(u: EmulatedUno, h: _Host, samples: int, what: str) -> None:
    """Reset the Uno and read until the hello of the boot that follows and ``samples`` samples after it.

    First the host reads until it has samples of the running boot: the pty may still hold that boot's
    hello (it keeps what came before the host opened it), and a hello counted only after the reset
    would be taken for the new boot's.
    """
    h.until(lambda: len(h.seq) > 0, what="the running boot's samples")
    n = len(h.of(sp.Hello))
    u.reset()
    h.until(lambda: len(h.of(sp.Hello)) > n and len(h.after_last_hello()[0]) >= samples, what=what)


# ---- the build ------------------------------------------------------------------------------------


def test_builds_for_the_uno_with_a_quarter_of_flash_and_ram_left(built, uno, host):
    assert built.elf.is_file() and built.elf.stat().st_size > 0
    assert built.flash_bytes <= 0.75 * FLASH_BYTES, f"flash {built.flash_bytes} of {FLASH_BYTES} B"
    assert built.ram_static_bytes <= 0.75 * RAM_BYTES, f"static RAM {built.ram_static_bytes} of {RAM_BYTES} B"
    # RAM with the stack at its deepest, measured on the running chip (stack painted at boot).
    u = uno()
    h = host(u.port)
    h.send(sp.format_command("HELLO"))
    h.send(sp.format_command("TARE"))
    h.until(lambda: any(isinstance(e, sp.Ack) and e.verb == "TARE" for e in h.of(sp.Ack)), what="a TARE ack")
    ram = u.request_stats()["ram_used_max_bytes"]
    assert built.ram_static_bytes < ram <= 0.75 * RAM_BYTES, f"RAM in use at most {ram} of {RAM_BYTES} B"
    assert u.build_info is not None and u.build_info.elf == built.elf


def test_build_outputs_stay_out_of_git(built):
    import subprocess

    from helpers.paths import REPO

    for path in (built.elf, built.emulator):
        r = subprocess.run(["git", "-C", str(REPO), "check-ignore", "-q", str(path)], capture_output=True)
        assert r.returncode == 0, f"{path} is not git-ignored"


# ---- the stream -----------------------------------------------------------------------------------


def test_boot_hello_then_80_hz_samples_with_the_hx711s_very_counts(uno, host):
    u = uno()
    h = host(u.port)
    _reboot(u, h, 40, what="hello and 40 samples")  # a boot whose hello comes after the port is open
    # The reset may cut a word short, and a conversion due before the firmware's power cycle then finds
    # the chip mid-word (a collision, as on a board): the steady stream is counted from here.
    before = u.request_stats()
    h.until(lambda: len(h.after_last_hello()[0]) >= 240, what="240 samples")
    h.assert_clean(resets=1)
    assert h.of(sp.Hello)[-1] == HELLO
    seq, t_us, counts = h.after_last_hello()
    assert seq == list(range(len(seq))), "from 0, every number once"
    dt = np.diff(t_us)
    # Each sample within one idle pass of loop() (16 µs) of when it can be taken, and no drift at all: the
    # firmware schedules from the due time, not from when it got round to it. When it can be taken is the
    # due time, or the HX711's data-ready where that comes later: the reset sets the phase of the two
    # clocks, and where a due time falls just before a data-ready, the sample waits for the first pass
    # after it, which micros() sees in its 4 µs steps.
    within_us = 16 + 4
    assert np.all(np.abs(dt - 12500) <= within_us), f"80 Hz: periods {sorted(set(dt.tolist()))} us"
    assert abs((t_us[-1] - t_us[0]) - 12500 * (len(t_us) - 1)) <= within_us
    assert counts == u.boot_counts(1, seq), "the firmware sends exactly what the HX711 converted"
    lc = load_setup(EXAMPLE_SETUP).loadcell
    assert lc is not None and abs(np.median(counts) - lc.offset_counts) < 40 * abs(lc.scale_counts_per_n)
    st = u.request_stats()
    new = {k: st[k] - before[k] for k in ("conversions", "overwritten", "collisions")}
    assert new["conversions"] >= 150 and new["overwritten"] == new["collisions"] == 0, (
        f"at 80 Hz every conversion is read once: {new} since the boot's first samples"
    )
    assert st["other_gain"] == 0, "always 25 pulses: channel A, gain 128"


def test_lines_are_byte_identical_to_the_python_formatter_with_a_crc_on_every_line(uno, host):
    u = uno()
    h = host(u.port)
    h.until(lambda: len(h.seq) >= 5, what="samples")  # the first line may have begun before the port was open
    for cmd in ("HELLO", "TARE"):
        h.send(sp.format_command(cmd))
    h.send("C,JUMP")
    h.until(
        lambda: h.of(sp.Hello) and h.of(sp.DeviceError) and h.of(sp.Ack) and len(h.seq) > 100,
        what="a hello, an ack, an error and samples",
    )
    lines = h.complete_lines()
    kinds = {ln[:1] for ln in lines}
    assert {b"S", b"H", b"A", b"E"} <= kinds, kinds
    for ln in lines:
        body, star, crc = ln.rstrip(b"\n").rpartition(b"*")
        assert star and crc == b"%04X" % binascii.crc_hqx(body, 0), f"no valid CRC on {ln!r}"
        parsed = sp.parse_line(ln)
        again = sp.format_sample(*parsed) if ln.startswith(b"S,") else parsed.to_line()
        assert again == ln, f"firmware {ln!r} != Python {again!r}"


def test_every_command_answers_as_docs_serial_protocol_says(uno, host):
    u = uno()
    h = host(u.port)
    h.until(lambda: len(h.seq) >= 10, what="samples")

    def answered(n_before: int, kind: type = sp.Ack) -> object:
        h.until(lambda: len(h.of(kind)) > n_before, what=f"an answer ({kind.__name__})")
        return h.of(kind)[-1]

    n = len(h.of(sp.Hello))
    h.send(sp.format_command("HELLO"))
    assert answered(n, sp.Hello) == HELLO
    n = len(h.of(sp.Ack))
    h.send(sp.format_command("RATE", 40))
    assert answered(n) == sp.Ack("RATE", True, "40")
    i_rate = len(h.seq)
    h.until(lambda: len(h.seq) >= i_rate + 20, what="samples at 40 Hz")
    assert np.all(np.abs(np.diff(h.t_us[i_rate + 1 : i_rate + 20]) - 25000) <= 16), "within one idle loop"
    n = len(h.of(sp.Ack))
    h.send("C,STOP")  # without a checksum, as a person types it
    assert answered(n) == sp.Ack("STOP", True, "")
    i_stop = len(h.seq)
    c0 = u.request_stats()["cycles"]
    h.until(lambda: u.request_stats(new_window=False)["cycles"] >= c0 + 16_000_000, what="a second of chip time")
    assert len(h.seq) <= i_stop + 1, "nothing is sampled while stopped"
    n = len(h.of(sp.Ack))
    h.send(sp.format_command("START"))
    assert answered(n) == sp.Ack("START", True, "")
    h.until(lambda: len(h.seq) >= i_stop + 10, what="samples after START")
    assert h.seq[i_stop - 1 :] == list(range(h.seq[i_stop - 1], h.seq[i_stop - 1] + len(h.seq) - i_stop + 1)), (
        "STOP uses no sequence number"
    )
    assert max(np.diff(h.t_us[i_stop - 1 :])) >= 1_000_000, "device time shows the stop"
    n = len(h.of(sp.Ack))
    h.send(sp.format_command("TARE"))
    tare = answered(n)
    pos = next(p for p, e in reversed(h.events) if e == tare)
    assert tare.verb == "TARE" and tare.ok
    assert int(tare.detail) == int(sum(h.counts[pos - 16 : pos]) / 16), "the mean of the 16 samples before it"
    for rate, ack in (
        (304, sp.Ack("RATE", False, "baud")),
        (303, sp.Ack("RATE", True, "303")),
        (80, sp.Ack("RATE", True, "80")),
    ):
        n = len(h.of(sp.Ack))
        h.send(sp.format_command("RATE", rate))
        assert answered(n) == ack, f"RATE {rate}"
    for line, text in (
        ("C,START*0000", "checksum"),
        ("C,JUMP", "unknown"),
        ("C,RATE,12.5", "argument"),
        ("C,RATE,0", "argument"),
        ("C,STOP,now", "argument"),
    ):
        n = len(h.of(sp.DeviceError))
        h.send(line)
        assert answered(n, sp.DeviceError) == sp.DeviceError("BAD_COMMAND", text), line
    # Longer than the firmware's 96-byte buffer: dropped whole, and the next command still works.
    n_err, n_ack, n_hello = len(h.of(sp.DeviceError)), len(h.of(sp.Ack)), len(h.of(sp.Hello))
    h.send("C,RATE," + "9" * 200)
    h.send(sp.format_command("HELLO"))
    answered(n_hello, sp.Hello)
    assert len(h.of(sp.DeviceError)) == n_err and len(h.of(sp.Ack)) == n_ack, "the over-long line got no answer"
    h.assert_clean()
    assert h.seq == list(range(h.seq[0], h.seq[0] + len(h.seq))), "no sample lost across all the commands"
    i0 = h.seq[0]
    assert h.counts == u.boot_counts(0, list(range(i0, i0 + len(h.seq)))), "and each is the HX711's value"


def test_the_sequence_restarts_at_each_reset_and_every_boot_matches_the_hx711(uno, host):
    u = uno()
    h = host(u.port)
    for boot in (1, 2):
        _reboot(u, h, 40, what=f"boot {boot}")
        seq, t_us, counts = h.after_last_hello()
        assert seq[0] == 0 and seq == list(range(len(seq))), f"boot {boot} counts from 0"
        assert t_us[0] < 200_000, f"the clock restarts too: first t_us {t_us[0]}"
        assert counts == u.boot_counts(boot, seq), f"boot {boot}: the HX711's values"
    h.assert_clean(resets=2)
    assert u.request_stats()["resets"] == 2


def test_a_stuck_hx711_is_reported_power_cycled_and_streaming_recovers(uno, host):
    u = uno()
    h = host(u.port)
    h.until(lambda: len(h.seq) >= 40, what="samples")
    u.stuck(1.7)
    i = len(h.seq)
    h.until(lambda: len(h.of(sp.DeviceError)) >= 3 and len(h.seq) >= i + 40, what="timeouts, then samples")
    errs = h.of(sp.DeviceError)
    assert set(errs) == {sp.DeviceError("ADC_TIMEOUT", "no data-ready in 500 ms")}
    assert 3 <= len(errs) <= 4, f"one per 500 ms of a 1.7 s outage: {len(errs)}"
    assert h.seq == list(range(h.seq[0], h.seq[0] + len(h.seq))), "a sample not taken uses no number"
    gap = max(np.diff(h.t_us))
    assert 1_600_000 <= gap <= 1_900_000, f"device time shows the outage: {gap} us"
    st = u.request_stats()
    # 1.7 s at 80 Hz less 4 settling periods after each power cycle; boot + one power cycle per timeout
    assert st["stuck_conversions"] >= 100 and st["power_downs"] >= 1 + 3, st
    i0 = h.seq[0]
    assert h.counts == u.boot_counts(0, list(range(i0, i0 + len(h.seq))))
    h.assert_clean(dropped_bytes=u.request_stats(new_window=False).get("uart_tx_dropped", 0))


def test_an_hx711_at_10_hz_paces_the_stream(uno, host):
    u = uno(hx711_rate_hz=10.0)
    h = host(u.port)
    h.until(lambda: len(h.seq) >= 15, what="samples at 10 Hz")
    assert np.all(np.abs(np.diff(h.t_us) - 100_000) <= 4_000), sorted(set(np.diff(h.t_us).tolist()))
    assert not h.of(sp.DeviceError), "waiting for a slow HX711 is no timeout"


def test_the_loop_keeps_80_hz_and_303_hz_with_time_and_line_to_spare(uno, host):
    """The emulator's cycle counts: the worst loop against the sample period, the line's occupancy."""
    u = uno(hx711_rate_hz=303.0)  # a faster ADC on the same wires: the firmware's own limit
    h = host(u.port)
    # The HX711 settles for 4 of its periods after the boot's power cycle (13.2 ms here): a RATE handled
    # in the first ~4 ms makes its first sample wait so long that the second one's due time falls before
    # the next conversion, and that sample is late too. Send RATE once the chip has converted.
    h.until(lambda: len(h.seq) >= 1, what="the boot's first sample")
    figures = {}
    for rate in (80, 303):
        h.send(sp.format_command("RATE", rate))
        h.until(lambda rate=rate: sp.Ack("RATE", True, str(rate)) in h.of(sp.Ack), what=f"RATE {rate}")
        u.request_stats()  # the window starts here
        # RATE restarts the schedule where it is handled: count from the second sample after its ack.
        i = max(pos for pos, e in h.events if e == sp.Ack("RATE", True, str(rate))) + 1
        h.until(lambda i=i, rate=rate: len(h.seq) >= i + 2 * rate, what=f"2 s at {rate} Hz")
        f = timing_figures(u.request_stats())
        period_us = 1e6 / rate
        dt = np.diff(h.t_us[i:])
        assert np.all(np.abs(dt - period_us) <= 0.02 * period_us), f"{rate} Hz kept: {sorted(set(dt.tolist()))}"
        # Short of the period by enough for the soak's worst loop and the longest lines' extra digits
        # (docs/serial-protocol.md, "Measured on the chip").
        assert f["sample_loop_busy_max_us"] < 0.6 * period_us, f
        assert f["loop_period_max_us"] < 0.6 * period_us, f
        assert f["line_occupancy"] < (0.3 if rate == 80 else 0.95), f
        figures[rate] = f
    st = u.request_stats()
    assert st["uart_tx_dropped"] == 0
    assert figures[303]["line_occupancy"] > 3 * figures[80]["line_occupancy"]
    h.assert_clean()
    assert h.seq == list(range(h.seq[0], h.seq[0] + len(h.seq)))


# ---- the command and the whole path ---------------------------------------------------------------


def test_simulate_uno_command_serves_a_port_and_stops_cleanly(built, service, tmp_path, host):
    link = tmp_path / "bed.tty"
    p = service("simulate", "uno", "--setup", str(EXAMPLE_SETUP), "--link", str(link))
    line = p.wait_line("emulated uno ready", 60)
    assert f"link {link}" in line and f"flash {built.flash_bytes} of" in line
    h = host(str(link))
    h.until(lambda: len(h.seq) >= 40, what="samples through the command's port")
    h.assert_clean()
    assert p.stop() == 0, p.output
    assert "emulated uno stats:" in p.output
    assert not link.exists(), "the link goes with the emulator"


def test_hx711_rate_other_than_10_or_80_is_refused(built, capsys):
    from musclemon.simulate import uno as uno_mod

    with pytest.raises(SystemExit) as e:
        uno_mod.main(["--setup", str(EXAMPLE_SETUP), "--hx711-rate-hz", "50"])
    assert e.value.code == 2
    assert "--hx711-rate-hz must be 10 or 80" in capsys.readouterr().err


@pytest.mark.slow
def test_emulated_uno_to_acquisition_estimator_and_logger_every_sample_in_mcap(
    uno, service, bus_args, peer_factory, tmp_path
) -> None:
    from musclemon.recording import read_messages
    from musclemon.recording.naming import recordings_of
    from musclemon.recording.reader import unique

    ward = "fw"
    setup = tmp_path / "bed.toml"
    shutil.copyfile(EXAMPLE_SETUP, setup)
    out = tmp_path / "rec"
    got = _RawWatch(peer_factory(), keys.raw_key(ward, "1"))
    log = service("logger", "--out", str(out), "--ward", ward, "--record-estimates", "full", *bus_args)
    log.wait_line("ready", 30)
    est = service("estimator", "--ward", ward, "--beds", "1", *bus_args)
    est.wait_line("ready", 60)
    # the bed's device is plugged in once the ward's services run: the emulator keeps real time only with a
    # core to itself, and the estimator's start (loading its compiled model) would take that core
    u = uno(speed=1.0)
    acq = service(
        "acquisition",
        "--ward",
        ward,
        "--bed",
        "1",
        "--port",
        u.port,
        "--setup",
        str(setup),
        "--data-mode",
        "test",
        *bus_args,
    )
    acq.wait_line("acquisition ready", 30)
    wait_for(lambda: u.reads >= 80, 30, what="the first second of samples")
    u.reset()  # the session under test: from seq 0, as a Uno reboots when its port opens
    wait_for(lambda: len(u.boot_reads) == 2 and u.reads - u.boot_reads[1] >= 8 * 80, 60, what="8 s after the reset")
    u.stuck(3600.0)  # the stream ends here, once the conversion in hand is read
    c0 = u.request_stats()["cycles"]
    wait_for(lambda: u.request_stats(new_window=False)["cycles"] >= c0 + 3_200_000, 10, what="0.2 s of chip time")
    modelled = u.read_counts[u.boot_reads[1] :]
    wait_for(lambda: len(got.seq_of_last_session()) >= len(modelled), 20, what="every sample on the bus")
    assert acq.stop() == 0, acq.output
    assert est.stop() == 0, est.output
    assert log.stop() == 0, log.output
    files = recordings_of(out, ward)
    msgs = list(unique(read_messages(files)))
    raw = [m.decode() for m in msgs if m.topic == keys.raw_key(ward, "1")]
    last = max(b.device_session for b in raw)
    seq = [s for b in raw if b.device_session == last for s in b.seq]
    counts = [c for b in raw if b.device_session == last for c in b.adc_counts]
    assert seq == list(range(len(modelled))), f"every sample once, in order: {len(seq)} of {len(modelled)}"
    assert counts == modelled, "the MCAP file holds the HX711's very counts"
    kin = [m.decode() for m in msgs if m.topic == keys.kinematics_key(ward, "1")]
    assert kin, "the estimator ran on the firmware's samples"
    got.undeclare()


class _RawWatch:
    """The raw batches of one bed, on a real subscriber (the callback only appends)."""

    def __init__(self, session, key: str) -> None:
        self.payloads: list[bytes] = []
        self._sub = session.declare_subscriber(key, lambda s: self.payloads.append(s.payload.to_bytes()))

    def seq_of_last_session(self) -> list[int]:
        from musclemon.messages import codec
        from musclemon.messages import musclemon_pb2 as pb

        batches = [codec.decode(p, pb.RawBatch) for p in list(self.payloads)]
        if not batches:
            return []
        last = max(b.device_session for b in batches)
        return [s for b in batches if b.device_session == last for s in b.seq]

    def undeclare(self) -> None:
        self._sub.undeclare()


@pytest.mark.slow
def test_acquisition_asks_for_its_rate_again_after_the_device_resets(uno, service, bus_args, peer_factory, tmp_path):
    from musclemon.messages import codec
    from musclemon.messages import musclemon_pb2 as pb

    setup = tmp_path / "bed.toml"
    shutil.copyfile(EXAMPLE_SETUP, setup)
    u = uno(speed=1.0)
    got = _RawWatch(peer_factory(), keys.raw_key("fw", "1"))
    acq = service(
        "acquisition",
        "--ward",
        "fw",
        "--bed",
        "1",
        "--port",
        u.port,
        "--setup",
        str(setup),
        "--rate-hz",
        "40",
        "--data-mode",
        "test",
        *bus_args,
    )
    acq.wait_line("acquisition ready", 30)

    def last_session() -> list[pb.RawBatch]:
        batches = [codec.decode(p, pb.RawBatch) for p in list(got.payloads)]
        last = max((b.device_session for b in batches), default=None)
        return [b for b in batches if b.device_session == last]

    wait_for(lambda: sum(len(b.seq) for b in last_session()) >= 20, 30, what="samples at 40 Hz")
    session = last_session()[0].device_session
    u.reset()  # the firmware boots at its own 80 Hz
    wait_for(
        lambda: last_session()[0].device_session > session and sum(len(b.seq) for b in last_session()) >= 60,
        30,
        what="60 samples after the reset",
    )
    t = np.array([t for b in last_session() for t in b.t_device_ns])
    assert np.all(np.abs(np.diff(t[-30:]) - 25_000_000) <= 20_000), "40 Hz again after the reset"
    assert acq.stop() == 0, acq.output
    got.undeclare()


@pytest.mark.slow
def test_soak_short_version(built) -> None:
    from musclemon.bench.uno import run_soak, soak_ok

    r = run_soak(8.0)
    assert soak_ok(r), r
    assert r["published"] >= 8 * 80 - 2
