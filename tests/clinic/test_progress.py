"""musclemon progress: one simulated patient over five sessions (fatigue grows, then recovers) recorded to
real MCAP files by the estimator's round path; the trends on the page and in the CSV are the patient's."""

from __future__ import annotations

import csv
import re

import pytest

from musclemon.clinic import progress

from helpers.patient_sessions import FATIGUE_PCT, NAME, OTHER, PATIENT, PEAK_OMEGA_DEG_S, REPS_PER_SET, SETS


def _rows(path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def run(patient_sessions, tmp_path_factory):
    out = tmp_path_factory.mktemp("progress")
    html_path, csv_path = out / "progress.html", out / "progress.csv"
    rc = progress.main(
        [
            "--patient",
            PATIENT,
            str(patient_sessions.folder),
            "--out",
            str(html_path),
            "--csv",
            str(csv_path),
            "--tz",
            "UTC",
        ]
    )
    assert rc == 0
    return html_path.read_text(encoding="utf-8"), _rows(csv_path)


def test_the_fatigue_index_grows_and_recovers_as_simulated(run) -> None:
    _, rows = run
    assert [r["session"] for r in rows] == ["1", "2", "3", "4", "5"], "the patient's five sessions, in time order"
    fatigue = [float(r["fatigue_index_pct"]) for r in rows]
    for got, planned in zip(fatigue, FATIGUE_PCT, strict=True):
        assert abs(got - planned) < 3.0, f"fatigue index {fatigue} against the simulated velocity loss {FATIGUE_PCT}"
    assert fatigue[0] < fatigue[1] < fatigue[2] > fatigue[3] > fatigue[4], f"grows, then recovers: {fatigue}"
    losses = [[float(x) for x in r["velocity_loss_per_set_pct"].split()] for r in rows]
    assert all(len(x) == SETS for x in losses), losses
    assert abs(losses[2][0] - FATIGUE_PCT[2]) < 4.0 and abs(losses[0][1] - FATIGUE_PCT[0]) < 4.0


def test_counts_velocity_and_range_follow_the_plan(run) -> None:
    _, rows = run
    assert [int(r["sets"]) for r in rows] == [SETS] * 5
    assert [int(r["repetitions"]) for r in rows[:4]] == [SETS * REPS_PER_SET] * 4
    # session 5 stopped during its second set's third repetition: 4 + 2 repetitions, the second set incomplete
    assert int(rows[4]["repetitions"]) == REPS_PER_SET + 2 and rows[4]["complete_sets"] == "1"
    assert "1 incomplete set" in rows[4]["notes"]
    peak = [float(r["peak_velocity_deg_s"]) for r in rows]
    for got, planned in zip(peak, PEAK_OMEGA_DEG_S, strict=True):
        assert abs(got - planned) / planned < 0.08, f"peak concentric velocity {peak} against {PEAK_OMEGA_DEG_S}"
    rom = [float(r["range_of_motion_deg"]) for r in rows]
    # the band is slack below θ0 ≈ 38°, so the estimator sees 38°-100° of the 20°-100° movement
    assert all(55.0 < x < 68.0 for x in rom) and max(rom) - min(rom) < 1.0, rom
    force = [float(r["peak_band_force_n"]) for r in rows]
    assert all(20.0 < f < 32.0 for f in force), force
    flex = [float(r["flexor_shortening_work_j"]) for r in rows]
    ext = [float(r["extensor_shortening_work_j"]) for r in rows]
    assert all(f > 10 * e for f, e in zip(flex, ext, strict=True)), "the flexors do the lifting"
    assert flex[4] < 0.85 * flex[0], "six repetitions do less work than eight"


def test_other_patients_are_left_out_and_counted_and_a_setup_change_is_said(run) -> None:
    text, rows = run
    assert all(r["bed"] == "2" for r in rows), "P-0007 trained on bed 1: none of those sets"
    assert f"Left out: 3 bed recording(s) of other patients (3 bed recording(s) of patient {OTHER})" in text
    assert "the setup changed during this session" in rows[3]["notes"]
    assert "The setup changed during session(s) 4" in text
    assert NAME not in text, "a name in the setup's notes must never reach the page"
    assert PATIENT in text


def test_page_has_a_chart_per_trend_with_words(run) -> None:
    text, _ = run
    assert "<script" not in text
    assert len(re.findall(r"<svg ", text)) == 7
    for label in (
        "repetitions and sets per session",
        "mean range of motion (deg)",
        "peak concentric velocity",
        "velocity loss of each set",
        "band force (N)",
        "work per muscle group (J)",
        "fatigue index (%)",
    ):
        assert label in text, label
    assert "Fatigue index</dt>" in text and "Sánchez-Medina" in text


def test_bad_input_names_it(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as e:
        progress.main(["--patient", "Jane Doe", str(tmp_path), "--out", str(tmp_path / "p.html")])
    assert e.value.code == 2 and "is not a patient id" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        progress.main(["--patient", PATIENT, str(tmp_path / "nowhere"), "--out", str(tmp_path / "p.html")])
    assert e.value.code == 2 and "nowhere: no such file or folder" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        progress.main(["--patient", PATIENT, str(tmp_path), "--out", str(tmp_path / "p.html")])
    assert e.value.code == 2 and "no .mcap recording in" in capsys.readouterr().err
