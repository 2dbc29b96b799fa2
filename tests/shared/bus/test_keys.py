"""The key space: building, parsing and id validation (issue 2)."""

from __future__ import annotations

import pytest

from musclemon import keys
from musclemon.errors import InvalidIdError, KeyParseError
from musclemon.ids import parse_bed_selection, validate_id


@pytest.mark.parametrize(
    ("bad", "why"),
    [
        ("", "empty"),
        ("a*b", r"'\*'"),
        ("a$b", r"'\$'"),
        ("a#b", "'#'"),
        ("a?b", r"'\?'"),
        ("a/b", "'/'"),
        ("a b", "white space"),
        ("x" * 65, "65 characters"),
        ("@admin", "'@'"),
        ("-lead", "starts with"),
    ],
)
def test_bad_ids_are_refused_with_the_reason(bad: str, why: str) -> None:
    with pytest.raises(InvalidIdError, match=why):
        validate_id(bad, what="bed")
    with pytest.raises(InvalidIdError, match=why):
        keys.raw_key("w1", bad)


def test_id_of_64_characters_is_accepted() -> None:
    assert validate_id("b" * 64, what="bed") == "b" * 64


def test_non_string_id_is_refused() -> None:
    with pytest.raises(InvalidIdError, match="must be a string"):
        validate_id(3, what="bed")  # type: ignore[arg-type]


def test_keys_have_the_documented_layout() -> None:
    assert keys.raw_key("w1", "3") == "musclemon/w1/bed/3/raw"
    assert keys.setup_key("w1", "3") == "musclemon/w1/bed/3/setup"
    assert keys.bed_status_key("w1", "3", "estimator") == "musclemon/w1/bed/3/status/estimator"
    assert keys.bed_alive_key("w1", "3", "acquisition") == "musclemon/w1/bed/3/alive/acquisition"
    assert keys.command_key("w1", "3", keys.Verb.RETARE) == "musclemon/w1/bed/3/cmd/retare"
    assert keys.service_status_key("w1", "logger", "h-1") == "musclemon/w1/svc/logger/h-1/status"
    assert keys.stream_expr("w1", keys.Stream.RAW) == "musclemon/w1/bed/*/raw"
    assert keys.ward_expr("w1") == "musclemon/w1/**"


@pytest.mark.parametrize(
    "key",
    [
        keys.raw_key("w", "b"),
        keys.muscles_key("w", "b"),
        keys.alarm_key("w", "b"),
        keys.bed_status_key("w", "b", "viewer"),
        keys.bed_alive_key("w", "b", "acquisition"),
        keys.command_key("w", "b", "setup"),
        keys.service_status_key("w", "estimator", "i"),
        keys.service_alive_key("w", "estimator", "i"),
        keys.service_event_key("w", "logger", "i"),
    ],
)
def test_every_built_key_parses_back(key: str) -> None:
    p = keys.parse_key(key)
    assert p.ward == "w"
    rebuilt = {
        "stream": lambda: keys.bed_stream_key(p.ward, p.bed, p.stream),
        "bed_status": lambda: keys.bed_status_key(p.ward, p.bed, p.service),
        "bed_alive": lambda: keys.bed_alive_key(p.ward, p.bed, p.service),
        "command": lambda: keys.command_key(p.ward, p.bed, p.verb),
        "service_status": lambda: keys.service_status_key(p.ward, p.service, p.instance),
        "service_alive": lambda: keys.service_alive_key(p.ward, p.service, p.instance),
        "service_event": lambda: keys.service_event_key(p.ward, p.service, p.instance),
    }[p.kind]()
    assert rebuilt == key


@pytest.mark.parametrize(
    ("key", "why"),
    [
        ("other/w/bed/1/raw", "not in the musclemon"),
        ("musclemon/w/bed/1/velocity", "unknown stream"),
        ("musclemon/w/bed/1/cmd/reboot", "unknown command"),
        ("musclemon/w/svc/logger/i/bogus", "does not match"),
        ("musclemon/w*/bed/1/raw", r"'\*'"),
        ("musclemon/w", "not in the musclemon"),
    ],
)
def test_foreign_keys_are_refused(key: str, why: str) -> None:
    with pytest.raises(KeyParseError, match=why):
        keys.parse_key(key)


def test_bed_selection_expands_ranges_and_ids() -> None:
    assert parse_bed_selection("1-3,31,icu-a,2") == ["1", "2", "3", "31", "icu-a"]
    with pytest.raises(InvalidIdError, match="backwards"):
        parse_bed_selection("5-1")
    with pytest.raises(InvalidIdError, match="empty item"):
        parse_bed_selection("1,,2")


def test_selectors_for_access_rules() -> None:
    assert keys.service_expr("w1", "estimator") == "musclemon/w1/svc/estimator/**"
    assert keys.command_expr("w1") == "musclemon/w1/bed/*/cmd/**"
    assert keys.command_expr("w1", "3") == "musclemon/w1/bed/3/cmd/**"
    assert keys.adv_expr("musclemon/w1/bed/3/**") == "musclemon/w1/bed/3/**/@adv/**"
    assert keys.adv_expr(keys.raw_key("w1", "3")) == "musclemon/w1/bed/3/raw/@adv/**"
