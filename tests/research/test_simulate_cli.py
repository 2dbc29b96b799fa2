"""``musclemon simulate trial|roundtrip|arduino`` through the console script and in-process."""

from __future__ import annotations

import builtins
import subprocess

import numpy as np
import pytest

from musclemon.bedsetup import load_setup
from musclemon.research import simulate
from musclemon.simulate.patient import ExercisePlan, simulate_trial

from helpers.paths import REPO
from helpers.proc import musclemon_cmd

EXAMPLE = REPO / "examples" / "bed.toml"
SHORT = ["--sets", "1", "--reps-per-set", "2", "--rest-between-sets-s", "1"]


def test_trial_csv_through_the_console_script(tmp_path):
    out = tmp_path / "trial.csv"
    cmd = musclemon_cmd("simulate", "trial", "--setup", str(EXAMPLE), "--out", str(out), "--seed", "4", *SHORT)
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "written to" in r.stdout
    header = out.read_text(encoding="utf-8").splitlines()[0]
    assert header == ",".join(simulate.TRIAL_COLUMNS)
    assert header.startswith("t_s,force_N,theta_deg,omega_deg_s")
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    plan = ExercisePlan(sets=1, reps_per_set=2, rest_between_sets_s=1.0)
    tr = simulate_trial(load_setup(EXAMPLE), plan, rate_hz=100.0, seed=4)
    assert data.shape == (len(tr), len(simulate.TRIAL_COLUMNS))
    np.testing.assert_allclose(data[:, 1], tr.force_n, atol=1e-6)
    np.testing.assert_allclose(data[:, 2], np.degrees(tr.theta_rad), atol=1e-8)
    np.testing.assert_array_equal(data[:, 6], tr.adc_counts)


def test_trial_options_and_bad_input(tmp_path, capsys):
    out = tmp_path / "t.csv"
    argv = ["trial", "--setup", str(EXAMPLE), "--out", str(out), "--rate-hz", "80", "--duration-s", "2.5", *SHORT]
    assert simulate.main(argv) == 0
    assert len(out.read_text().splitlines()) == 1 + 200
    assert simulate.main(["trial", "--setup", str(tmp_path / "none.toml"), "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert simulate.main(["trial", "--setup", str(EXAMPLE), "--out", str(out), "--sets", "0"]) == 2
    assert "sets must be a whole number ≥ 1, got 0" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        simulate.main(["trial", "--setup", str(EXAMPLE), "--out", str(out), "--rate-hz", "0"])
    assert e.value.code == 2


def test_roundtrip_prints_the_validation_table_and_plots(tmp_path, capsys):
    png = tmp_path / "fig8.png"
    assert simulate.main(["roundtrip", "--setup", str(EXAMPLE), "--plot", str(png), *SHORT]) == 0
    out = capsys.readouterr().out
    assert "| θ RMS error, taut part (deg) |" in out and "realistic noise" in out
    m = simulate.roundtrip(load_setup(EXAMPLE), ExercisePlan(sets=1, reps_per_set=2, rest_between_sets_s=1.0))
    assert m["noise-free"]["theta_max_deg"] < 0.01
    assert m["realistic noise"]["theta_rms_deg"] < 0.5
    assert png.stat().st_size > 20_000


def test_arduino_is_delegated():
    r = subprocess.run(musclemon_cmd("simulate", "arduino", "--help"), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    assert "musclemon simulate arduino" in r.stdout


def test_arduino_missing_gives_a_clear_message(monkeypatch, capsys):
    real_import = builtins.__import__

    def fake_import_module(name, *a, **k):
        if name == "musclemon.simulate.arduino":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return real_import(name, *a, **k)

    monkeypatch.setattr(simulate.importlib, "import_module", fake_import_module)
    assert simulate.main(["arduino", "--setup", str(EXAMPLE)]) == 2
    assert "virtual Arduino (musclemon.simulate.arduino) is not in this build" in capsys.readouterr().err
