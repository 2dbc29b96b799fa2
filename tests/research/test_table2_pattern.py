"""The paper's Table 2 pattern, from the commands a researcher runs (`musclemon simulate trial`, then
`musclemon estimate --summary`): which muscles carry the load, and how much, against Li et al. (2019).

This is a self-consistency check on a simulated trial of the example bed, not a replication: the
paper's band, subject and Garner-Pandy paths are not public (docs/validation.md). What it holds the
model to: the flexors' mean forces ordered BRA > BICs > BICl > BRD (the paper's order), every flexor's
maximal force within 0.5-2x of Table 2's, and no triceps head above 30 N on average (Table 2: 0-20 N).
"""

from __future__ import annotations

import json
import subprocess

import pytest

from helpers.paths import EXAMPLE_SETUP
from helpers.proc import musclemon_cmd

TABLE2_MAX_FORCE_N = {"BICs": 74.13, "BICl": 52.42, "BRA": 171.93, "BRD": 5.94}  # magnitudes, paper Table 2


@pytest.fixture(scope="module", params=[1, 6], ids=["one repetition (the paper's set)", "six repetitions"])
def set_loads(request, tmp_path_factory) -> dict[str, dict]:
    d = tmp_path_factory.mktemp("t2")
    reps = request.param
    trial, states, summary = d / "trial.csv", d / "states.csv", d / "summary.json"
    sim = ["simulate", "trial", "--setup", str(EXAMPLE_SETUP), "--rate-hz", "80", "--seed", "1", "--out", str(trial)]
    sim += ["--sets", "1", "--reps-per-set", str(reps), "--rest-between-sets-s", "12"]
    for cmd in (
        sim,
        [
            "estimate",
            "--setup",
            str(EXAMPLE_SETUP),
            "--input",
            str(trial),
            "--out",
            str(states),
            "--summary",
            str(summary),
            "--progress",
            "never",
        ],
    ):
        p = subprocess.run(musclemon_cmd(*cmd), capture_output=True, text=True, timeout=300, check=False)
        assert p.returncode == 0, p.stderr
    doc = json.loads(summary.read_text())
    sets = doc["sets"]
    assert len(sets) == 1, f"expected one set, got {len(sets)}"
    return {x["name"]: x for x in sets[0]["loads"]}


def test_flexor_mean_forces_have_the_papers_order(set_loads):
    mean = {n: -set_loads[n]["mean_force_n"] for n in ("BRA", "BICs", "BICl", "BRD")}
    assert mean["BRA"] > mean["BICs"] > mean["BICl"] > mean["BRD"] > 0, mean


def test_flexor_maxima_are_within_half_and_twice_table2(set_loads):
    for name, paper in TABLE2_MAX_FORCE_N.items():
        ratio = -set_loads[name]["max_force_n"] / paper
        assert 0.5 <= ratio <= 2.0, f"{name}: max force {-set_loads[name]['maxForceN']:.1f} N is {ratio:.2f}x Table 2"


def test_no_triceps_head_carries_more_than_30_n_on_average(set_loads):
    for name in ("TRClg", "TRClt", "TRCm"):
        assert -set_loads[name]["mean_force_n"] <= 30.0, f"{name}: {-set_loads[name]['meanForceN']:.1f} N"
