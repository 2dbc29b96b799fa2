"""`musclemon bench ward` (the 100-bed load run of docs/reliability.md) cannot rot: a short run with
a few beds through the secured router loses nothing, and bad arguments are refused."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from musclemon.bench import ward as bench_ward


@pytest.mark.slow
def test_a_short_secured_load_run_loses_nothing():
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "musclemon.bench.ward",
            "--beds",
            "3",
            "--seconds",
            "2",
            "--workers",
            "1",
            "--linger-s",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0 and out.stdout.rstrip().endswith("nothing lost"), out.stdout[-2000:] + out.stderr[-2000:]
    result = json.loads(out.stdout[out.stdout.index("{") : out.stdout.rindex("}") + 1])
    assert result["samples_sent"] == 3 * 100 * 2 == result["samples_in_mcap"] == result["samples_seen_live"]
    assert result["beds_with_loss"] == {} and result["exit_codes"] == {"logger": 0, "router": 0}


@pytest.mark.parametrize("args", [["--beds", "0"], ["--rate-hz", "-1"], ["--workers", "0"], ["--seconds", "0"]])
def test_bad_arguments_are_refused(args, capsys):
    with pytest.raises(SystemExit) as exc:
        bench_ward.main(args)
    assert exc.value.code == 2
    assert "must be positive" in capsys.readouterr().err
