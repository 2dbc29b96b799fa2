"""argparse types: a bad value exits 2 naming the flag, the value as typed and the rule."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from musclemon.argtypes import (
    float_in,
    fraction,
    int_in,
    non_negative_float,
    non_negative_int,
    port_number,
    positive_float,
    positive_int,
)


@pytest.mark.parametrize(
    ("kind", "text", "value"),
    [
        (positive_float, "0.5", 0.5),
        (non_negative_float, "0", 0.0),
        (positive_int, "3", 3),
        (non_negative_int, "0", 0),
        (port_number, "0", 0),
        (port_number, "65535", 65535),
        (fraction, "1", 1.0),
        (float_in(1, 1000, unit="Hz"), "80", 80.0),
        (int_in(1, 200), "200", 200),
    ],
)
def test_good_values_parse(kind, text, value) -> None:
    got = kind(text)
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize(
    ("kind", "text", "message"),
    [
        (positive_float, "0", "must be positive, got 0"),
        (positive_float, "-1.5", "must be positive, got -1.5"),
        (positive_float, "nan", "must be a finite number, got nan"),
        (positive_float, "inf", "must be a finite number, got inf"),
        (positive_float, "abc", "not a number: abc"),
        (non_negative_float, "-0.1", "must not be negative, got -0.1"),
        (positive_int, "0", "must be at least 1, got 0"),
        (positive_int, "2.5", "not a whole number: 2.5"),
        (non_negative_int, "-1", "must not be negative, got -1"),
        (port_number, "70000", "must be a TCP port (0-65535), got 70000"),
        (fraction, "1.5", "must be within 0-1, got 1.5"),
        (float_in(1, 1000, unit="Hz"), "5000", "must be within 1-1000 Hz, got 5000"),
        (int_in(1, 200), "0", "must be within 1-200, got 0"),
    ],
)
def test_bad_values_name_the_value_and_the_rule(kind, text, message) -> None:
    with pytest.raises(argparse.ArgumentTypeError) as info:
        kind(text)
    assert str(info.value) == message


def test_the_value_is_shown_as_typed_never_as_a_repr() -> None:
    with pytest.raises(argparse.ArgumentTypeError) as info:
        positive_float(str(np.float64(-1.0)))
    assert "np.float64" not in str(info.value) and "-1.0" in str(info.value)


def test_a_parser_exits_2_naming_the_flag(capsys) -> None:
    p = argparse.ArgumentParser(prog="t")
    p.add_argument("--window-s", type=positive_float, default=1.0)
    with pytest.raises(SystemExit) as info:
        p.parse_args(["--window-s", "0"])
    assert info.value.code == 2
    assert "argument --window-s: must be positive, got 0" in capsys.readouterr().err


def test_ids_and_bed_selections_are_refused_with_the_reason() -> None:
    from musclemon.argtypes import bed_selection, identifier

    assert identifier("ward")("icu-a") == "icu-a"
    with pytest.raises(argparse.ArgumentTypeError, match=r"ward id 'a/b' contains '/'"):
        identifier("ward")("a/b")
    assert bed_selection("1-3,icu") == ["1", "2", "3", "icu"]
    with pytest.raises(argparse.ArgumentTypeError, match="has an empty item"):
        bed_selection("1,,2")


@pytest.mark.parametrize(
    ("module", "argv", "needle"),
    [
        (
            "musclemon.acquisition.main",
            ["--ward", "w", "--bed", "1", "--port", "p", "--setup", "s", "--stall-s", "0"],
            "argument --stall-s: must be positive, got 0",
        ),
        (
            "musclemon.estimator.main",
            ["--gather-ms", "2000"],
            "argument --gather-ms: must be within 0-1000 ms, got 2000",
        ),
        (
            "musclemon.logger.main",
            ["--out", "x", "--max-queue-messages", "0"],
            "argument --max-queue-messages: must be at least 1, got 0",
        ),
        ("musclemon.viewer.main", ["--grpc-port", "-1"], "argument --grpc-port: must be a TCP port (0-65535), got -1"),
        ("musclemon.replay.main", ["f.mcap", "--duration", "nan"], "argument --duration: must be a finite number"),
    ],
)
def test_every_service_parser_exits_2_naming_the_flag(module, argv, needle, capsys) -> None:
    import importlib

    parser = importlib.import_module(module).build_parser()
    with pytest.raises(SystemExit) as info:
        parser.parse_args(argv)
    assert info.value.code == 2, f"{module}: a bad flag is a usage error"
    assert needle in capsys.readouterr().err
