"""``musclemon bench model --json`` prints one JSON object that other tools can read (a smoke run, not a timing)."""

from __future__ import annotations

import json
import subprocess

from helpers.proc import musclemon_cmd


def test_bench_model_json_has_the_figures():
    proc = subprocess.run(
        musclemon_cmd(
            "bench", "model", "--json", "--seconds", "30", "--baseline-samples", "20", "--warmup-batches", "2"
        ),
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stdout
    doc = json.loads(lines[0])
    assert doc["samples_per_s"] > 0 and doc["baseline_samples_per_s"] > 0
    assert doc["ratio"] == doc["samples_per_s"] / doc["baseline_samples_per_s"]
    assert doc["baseline_samples"] == 20 and doc["batch"] == 80
    assert doc["solved_fraction"] > 0.99
    assert doc["cpu_pinned"] is not None and doc["versions"]["piqp"]
