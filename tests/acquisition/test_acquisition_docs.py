"""The acquisition's docs say what the code does: README flags = parser flags, protocol examples parse."""

from __future__ import annotations

import re

from musclemon import serial_protocol as sp
from musclemon.acquisition.main import build_parser

from helpers.paths import REPO

README = REPO / "services" / "acquisition" / "README.md"
PROTOCOL = REPO / "docs" / "serial-protocol.md"
BUS_FLAGS = {
    "--mode",
    "--connect",
    "--listen",
    "--config",
    "--no-multicast-scouting",
    "--multicast-scouting",
    "--cfg",
    "--print-config",
}


def test_readme_flag_table_matches_the_parser():
    text = README.read_text()
    documented = set(re.findall(r"^\| `(--[a-z0-9-]+)` \|", text, flags=re.M))
    parser = {s for a in build_parser()._actions for s in a.option_strings if s.startswith("--")} - {"--help"}
    assert documented == parser - BUS_FLAGS, documented ^ (parser - BUS_FLAGS)
    for flag in BUS_FLAGS:
        assert f"`{flag}`" in text


def test_readme_defaults_match_the_parser():
    text = README.read_text()
    rows = dict(re.findall(r"^\| `(--[a-z0-9-]+)` \| [^|]* \| ([^|]+) \|", text, flags=re.M))
    for a in build_parser()._actions:
        flag = next((s for s in a.option_strings if s.startswith("--")), None)
        if flag in rows and isinstance(a.default, int | float) and not isinstance(a.default, bool):
            assert rows[flag].strip() == f"{a.default:g}", (flag, rows[flag], a.default)


def test_protocol_examples_parse():
    text = PROTOCOL.read_text()
    block = text.split("## Examples", 1)[1].split("```")[1]
    lines = [ln for ln in block.strip().splitlines() if ln]
    assert len(lines) >= 5
    for ln in lines:
        raw = ln.encode() + b"\n"
        if ln.startswith("C,"):
            sp.parse_command(raw)
        else:
            sp.parse_line(raw)
    assert sp.parse_line(b"H,1,1.0.0,HX711,80,ARD-HX711-01*858F") == sp.Hello(1, "1.0.0", "HX711", 80.0, "ARD-HX711-01")


def test_longest_sample_line_is_the_documented_38_bytes():
    line = sp.format_sample(sp.U32 - 1, sp.U32 - 1, -(1 << 23))
    assert len(line) == 38 and f"`{line.decode().strip()}\\n`" in PROTOCOL.read_text()
