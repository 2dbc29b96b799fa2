"""The serial protocol (docs/serial-protocol.md): round trips, every rejected kind of line, fuzzing."""

from __future__ import annotations

import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from musclemon import serial_protocol as sp
from musclemon.errors import SerialProtocolError


def test_crc_is_crc16_xmodem():
    # The standard check value of CRC-16/XMODEM.
    assert sp.crc16(b"123456789") == 0x31C3


def test_sample_round_trip_including_extremes():
    for seq, t_us, counts in [(0, 0, 0), (1, 2, -3), (sp.U32 - 1, sp.U32 - 1, (1 << 23) - 1), (7, 12500, -(1 << 23))]:
        line = sp.format_sample(seq, t_us, counts)
        assert line.endswith(b"\n") and len(line) <= sp.MAX_LINE_BYTES
        assert sp.parse_line(line) == (seq, t_us, counts)


def test_sample_wraps_like_the_arduino():
    assert sp.parse_line(sp.format_sample(sp.U32 + 5, sp.U32 + 9, 1)) == (5, 9, 1)


def test_hello_ack_error_round_trip():
    hello = sp.Hello(sp.PROTOCOL_VERSION, "1.2.0", "HX711", 80.0, "ARD-00A1")
    assert sp.parse_line(hello.to_line()) == hello
    ack = sp.Ack("RATE", True, "1000")
    assert sp.parse_line(ack.to_line()) == ack
    err = sp.DeviceError("ADC_TIMEOUT", "no data from HX711 for 100 ms")
    assert sp.parse_line(err.to_line()) == err


@pytest.mark.parametrize(
    ("verb", "arg"), [("START", None), ("STOP", None), ("TARE", None), ("HELLO", None), ("RATE", 1000.0)]
)
def test_command_round_trip(verb, arg):
    assert sp.parse_command(sp.format_command(verb, arg)) == sp.Command(verb, arg)


def test_command_without_checksum_is_accepted_for_people_typing():
    assert sp.parse_command(b"C,RATE,80\r\n") == sp.Command("RATE", 80.0)


@pytest.mark.parametrize(
    ("line", "match"),
    [
        (b"C,START*0000\n", "checksum"),
        (b"C,JUMP\n", "unknown command"),
        (b"C,RATE,5000\n", "RATE"),
        (b"C,STOP,3\n", "no argument"),
        (b"hello\n", "not a command"),
    ],
)
def test_bad_commands_are_named(line, match):
    with pytest.raises(SerialProtocolError, match=match):
        sp.parse_command(line)


def test_format_command_refuses_bad_values():
    with pytest.raises(SerialProtocolError, match="RATE needs"):
        sp.format_command("RATE", 0.1)
    with pytest.raises(SerialProtocolError, match="unknown command"):
        sp.format_command("FLY")


def _stream(n: int, start: int = 0) -> bytes:
    k = np.arange(start, start + n)
    return sp.format_samples(k, k * 12500, 83000 + (k % 50))


def test_any_chunking_gives_the_same_samples():
    data = sp.Hello(1, "1.0", "HX711", 80, "A1").to_line() + _stream(500)
    whole = sp.LineParser().feed(data)
    p = sp.LineParser()
    rng = random.Random(1)
    parts, i = [], 0
    while i < len(data):
        j = i + rng.randint(1, 40)
        parts.append(p.feed(data[i:j]))
        i = j
    seq = np.concatenate([r.seq for r in parts])
    np.testing.assert_array_equal(seq, whole.seq)
    np.testing.assert_array_equal(np.concatenate([r.counts for r in parts]), whole.counts)
    assert len(whole) == 500 and whole.events[0] == (0, sp.Hello(1, "1.0", "HX711", 80.0, "A1"))
    assert p.counters.garbage_bytes == 0


def test_event_position_between_samples():
    data = _stream(3) + sp.Ack("STOP", True).to_line() + _stream(2, 3)
    r = sp.LineParser().feed(data)
    assert len(r) == 5 and r.events == [(3, sp.Ack("STOP", True, ""))]


def _count(data: bytes, *, fresh: bool = False) -> tuple[sp.ParseResult, sp.ParseCounters]:
    p = sp.LineParser()
    p._fresh = fresh
    good = _stream(2)
    r = p.feed(good + data + _stream(2, 2))
    return r, p.counters


@pytest.mark.parametrize(
    ("bad", "counter"),
    [
        (b"S,5,6,7*0000\n", "checksum_errors"),
        (b"S,5,6\n", "malformed_lines"),
        (b"S,5,6,7\xe9*1234\n", "non_ascii_lines"),
        (b"\x00\x01\x02\n", "non_ascii_lines"),
        (b"S," + b"9" * 300 + b"\n", "overlong_lines"),
        (sp.format_sample(5, 6, 1 << 24), "out_of_range"),
        (b"# a comment\n", "comments"),
        (b"\n", "malformed_lines"),
        (b"H,1,fw,HX711,80*0000\n", "checksum_errors"),
        (sp.frame("H,1,fw,HX711,5000,ID"), "malformed_lines"),
    ],
)
def test_every_bad_line_is_dropped_and_counted(bad, counter):
    r, c = _count(bad)
    np.testing.assert_array_equal(r.seq, [0, 1, 2, 3])  # the neighbours survive
    assert getattr(c, counter) == 1, c
    if counter != "comments":
        assert c.garbage_bytes >= 1


def test_overlong_line_across_many_chunks_is_one_drop():
    p = sp.LineParser()
    p.feed(_stream(1))
    for _ in range(20):
        assert len(p.feed(b"7" * 50)) == 0
    r = p.feed(b"777\n" + _stream(1, 1))
    assert r.seq.tolist() == [1]
    assert p.counters.overlong_lines == 1 and p.counters.garbage_bytes == 20 * 50 + 4


def test_partial_first_line_after_connect_is_not_a_device_error():
    p = sp.LineParser()
    r = p.feed(b"4,12500,83012*ABCD\n" + _stream(2))
    assert len(r) == 2
    assert p.counters.partial_lines == 1 and p.counters.malformed_lines == 0
    p.feed(b"S,9,9")  # unfinished line when the port is lost
    p.reset()
    assert p.counters.partial_lines == 2


def test_a_port_opened_between_cr_and_lf_cuts_a_partial_line_not_a_malformed_one():
    p = sp.LineParser()
    r = p.feed(b"\r\n" + _stream(2))
    assert len(r) == 2
    assert p.counters.partial_lines == 1 and p.counters.malformed_lines == 0
    p.feed(b"\r\n")  # later, an empty line is malformed
    assert p.counters.malformed_lines == 1


def test_adc_range_follows_the_hello():
    p = sp.LineParser(adc="ADS1115")
    assert len(p.feed(sp.format_sample(0, 0, 40000))) == 0
    p.feed(sp.Hello(1, "1", "HX711", 80, "X").to_line())
    assert len(p.feed(sp.format_sample(1, 1, 40000))) == 1


def test_parse_line_names_the_reason():
    with pytest.raises(SerialProtocolError, match="checksum_errors"):
        sp.parse_line(b"S,1,2,3*0000")


def test_frame_refuses_star_and_long_bodies():
    with pytest.raises(SerialProtocolError, match="contains"):
        sp.frame("E,X*Y")
    with pytest.raises(SerialProtocolError, match="longer"):
        sp.frame("E," + "x" * 200)


# ---- fuzzing -------------------------------------------------------------------------------------

_VALID = _stream(40)
_VALID_SET = {sp.parse_line(line) for line in _VALID.splitlines()}


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600), st.lists(st.integers(min_value=1, max_value=64), max_size=30))
def test_fuzz_random_bytes_never_raise_and_yield_only_framed_samples(data, cuts):
    p = sp.LineParser()
    out = []
    i = 0
    for c in [*cuts, len(data)]:
        r = p.feed(data[i : i + c])
        out.extend(zip(r.seq.tolist(), r.t_us.tolist(), r.counts.tolist(), strict=True))
        i += c
    for s, t, n in out:
        # Any sample accepted from random bytes must be a correctly framed line present in them.
        assert sp.format_sample(s, t, n).rstrip(b"\n") in data


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, len(_VALID) - 1), st.integers(0, 255)), min_size=1, max_size=20))
def test_fuzz_corrupted_stream_never_yields_a_sample_that_was_not_sent(flips):
    data = bytearray(_VALID)
    for pos, val in flips:
        data[pos] = val
    p = sp.LineParser()
    r = p.feed(bytes(data))
    got = set(zip(r.seq.tolist(), r.t_us.tolist(), r.counts.tolist(), strict=True))
    assert got <= _VALID_SET, got - _VALID_SET
    # Every line is either a sample or counted as dropped.
    c = p.counters
    dropped = c.checksum_errors + c.malformed_lines + c.non_ascii_lines + c.overlong_lines + c.partial_lines
    dropped += c.out_of_range + c.comments
    # Every complete line is a sample, an event or exactly one counted drop (over-long tails aside).
    assert c.lines <= len(r) + dropped + len(r.events) <= c.lines + c.overlong_lines


def test_fuzz_seeded_random_garbage_between_valid_lines():
    rng = np.random.default_rng(7)
    chunks = []
    for k in range(200):
        chunks.append(sp.format_sample(k, k * 100, k))
        if k % 7 == 0:
            chunks.append(bytes(rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8)))
    data = b"".join(chunks)
    r = sp.LineParser().feed(data)
    got = set(zip(r.seq.tolist(), r.t_us.tolist(), r.counts.tolist(), strict=True))
    assert got <= {(k, k * 100, k) for k in range(200)}
    assert len(got) >= 150  # garbage costs at most the line it touches
