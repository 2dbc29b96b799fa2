"""``musclemon bench ejaem`` runs and reports every case with its baseline (a short run; figures in docs)."""

from __future__ import annotations

import pytest

from musclemon.bench import cli as bench
from musclemon.bench import ejaem as bench_ejaem

from helpers.paths import REPO

EXAMPLE = REPO / "examples" / "bed.toml"


def test_bench_reports_all_cases(capsys):
    assert "ejaem" in bench.BENCHES
    assert bench.main(["ejaem", "--batches", "10", "--beds", "3", "--setup", str(EXAMPLE)]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = [line for line in out if line.startswith(("| EjaemStream", "| process_many")) or "baseline" in line]
    assert len(rows) == 6
    round_, per_bed = (float(r.strip("|").split("|")[1]) for r in rows[3:5])
    assert "3 beds, one round" in rows[3] and round_ == pytest.approx(3 * per_bed, abs=0.2)
    for row in rows:
        median, p99 = (float(c) for c in row.strip("|").split("|")[1:3])
        assert 0 < median <= p99


def test_bench_missing_setup(tmp_path, capsys):
    assert bench_ejaem.main(["--setup", str(tmp_path / "none.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err
