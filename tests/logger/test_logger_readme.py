"""services/logger/README.md stays true: its commands parse, its flag table lists every logger flag."""

from __future__ import annotations

import re
import shlex

import pytest

from helpers.paths import REPO

README = REPO / "services" / "logger" / "README.md"


def _commands() -> list[list[str]]:
    text = README.read_text()
    blocks = re.findall(r"```sh\n(.*?)```", text, flags=re.S)
    return [shlex.split(line) for b in blocks for line in b.splitlines() if line.startswith("musclemon ")]


def _parser(name: str):
    from musclemon.clinic import report
    from musclemon.logger.main import build_parser as logger_parser
    from musclemon.replay import main as replay
    from musclemon.research import compare, mcap_cli

    return {
        "logger": logger_parser,
        "replay": replay.build_parser,
        "compare": compare.build_parser,
        "mcap": mcap_cli.build_parser,
        "report": report.build_parser,
    }[name]()


@pytest.mark.parametrize("argv", _commands(), ids=lambda a: " ".join(a[:3]))
def test_documented_commands_parse(argv: list[str]) -> None:
    assert argv[0] == "musclemon"
    args = _parser(argv[1]).parse_args(argv[2:])
    assert args is not None


def test_flag_table_lists_every_logger_flag() -> None:
    from musclemon.logger.main import build_parser

    text = README.read_text()
    table = text[text.index("## Logger flags") : text.index("## Keys")]
    bus = {
        "--mode",
        "--connect",
        "--listen",
        "--config",
        "--no-multicast-scouting",
        "--multicast-scouting",
        "--cfg",
        "--print-config",
        "--help",
    }
    documented = set(re.findall(r"`(--[a-z-]+)", table)) - bus
    flags = {o for a in build_parser()._actions for o in a.option_strings if o.startswith("--")} - bus
    assert flags == documented, f"undocumented {sorted(flags - documented)}, stale {sorted(documented - flags)}"
