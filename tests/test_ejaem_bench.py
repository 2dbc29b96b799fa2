"""``musclemon bench ejaem`` runs and reports every case with its baseline (a short run; figures in docs)."""

from __future__ import annotations

from pathlib import Path

from musclemon.tools import bench, bench_ejaem

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "bed.toml"


def test_bench_reports_all_cases(capsys):
    assert "ejaem" in bench.BENCHES
    assert bench.main(["ejaem", "--batches", "10", "--setup", str(EXAMPLE)]) == 0
    rows = [
        line for line in capsys.readouterr().out.splitlines() if line.startswith("| EjaemStream") or "baseline" in line
    ]
    assert len(rows) == 4
    for row in rows:
        median, p99 = (float(c) for c in row.strip("|").split("|")[1:3])
        assert 0 < median <= p99


def test_bench_missing_setup(tmp_path, capsys):
    assert bench_ejaem.main(["--setup", str(tmp_path / "none.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err
