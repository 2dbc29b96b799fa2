"""The one console command: a useful --help for the dispatcher and every subcommand that exists."""

from __future__ import annotations

import importlib.util
import subprocess

import pytest

from musclemon import cli

from helpers.proc import musclemon_cmd


def test_top_level_help_lists_every_command(capsys) -> None:
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in cli.COMMANDS:
        assert f"  {name}" in out


def test_unknown_command_exits_2(capsys) -> None:
    assert cli.main(["frobnicate"]) == 2
    assert "unknown command 'frobnicate'" in capsys.readouterr().err


def test_console_script_runs() -> None:
    r = subprocess.run(musclemon_cmd("--version"), capture_output=True, text=True, check=True)
    from musclemon._version import __version__

    assert r.stdout.strip() == __version__


@pytest.mark.parametrize("name", list(cli.COMMANDS))
def test_each_subcommand_has_a_useful_help(name: str, capsys) -> None:
    module = cli.COMMANDS[name][0]
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{module} not built yet")
    try:
        rc = cli.main([name, "--help"])
    except SystemExit as exc:  # argparse exits 0 after printing help
        rc = exc.code
    assert rc == 0
    out = capsys.readouterr().out
    assert "usage" in out.lower() and len(out) > 80, f"musclemon {name} --help says too little:\n{out}"
