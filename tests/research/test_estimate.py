"""``musclemon estimate``: CSV in, CSV and JSON out; bad input is a clear message and exit status 2."""

from __future__ import annotations

import csv
import json
import os
import pty
import subprocess

import numpy as np
import pytest

from musclemon.bedsetup import load_setup
from musclemon.messages import musclemon_pb2 as pb
from musclemon.research import estimate

from helpers.muscle_fixtures import NAMES, cosine_trial
from helpers.paths import EXAMPLE_SETUP
from helpers.proc import musclemon_cmd

EXPECTED_MUSCLE_SUFFIXES = (
    "mt_length_m",
    "moment_arm_m",
    "force_N",
    "active_N",
    "passive_N",
    "fiber_length_m",
    "fiber_velocity_m_s",
    "activation",
)


@pytest.fixture(scope="module")
def trial_csv(tmp_path_factory):
    setup = load_setup(EXAMPLE_SETUP)
    t, _, f = cosine_trial(setup, reps=3)
    path = tmp_path_factory.mktemp("trial") / "trial.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "video_angle_deg", "force_N"])  # an extra column, ignored
        for a, b in zip(t, f, strict=True):
            w.writerow([f"{a:.4f}", "12.5", f"{b:.5f}"])
    return path, t, f


def test_states_csv_has_exactly_the_documented_columns_and_one_row_per_sample(trial_csv, tmp_path, capsys):
    path, t, f = trial_csv
    out, summ = tmp_path / "states.csv", tmp_path / "summary.json"
    # the fixture's 125° top stretches the band past its last calibration point (35 N): flagged rows
    args = ["--setup", str(EXAMPLE_SETUP), "--input", str(path), "--out", str(out), "--summary", str(summ)]
    assert estimate.main(args) == 2
    assert "outside the band's calibrated range 0-35 N" in capsys.readouterr().err and not out.exists()
    assert estimate.main([*args, "--allow-bad-rows"]) == 0
    err = capsys.readouterr().err
    assert "writing states [" not in err, "no progress bar when stderr is not a terminal"
    assert f"{t.size} samples" in err and "1 sets, 3 repetitions" in err
    with out.open() as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    expected = ["t_s", "theta_deg", "omega_deg_s", "rope_length_m"]
    for m in NAMES:
        expected += [f"{m}_{s}" for s in EXPECTED_MUSCLE_SUFFIXES]
    expected += ["solver_status", "moment_residual_Nm", "flags"]
    assert header == expected
    assert len(rows) == t.size + 1
    data = np.array([[float(x) for x in r[:-3]] for r in rows[1:]])
    np.testing.assert_allclose(data[:, 0], np.round(t, 4), atol=1e-9)
    taut = f > 1.0
    assert data[taut, 1].max() == pytest.approx(125.0, abs=0.5)  # θ in degrees
    assert {r[-3] for r in rows[1:]} == {"SOLVED"}
    flags = [r[-1] for r in rows[1:]]
    assert "" in flags, "a sample with no flag has an empty flags cell"
    known = {n.removeprefix("ESTIMATE_FLAG_") for n in pb.EstimateFlag.keys()}  # noqa: SIM118 (an enum wrapper, not a dict)
    assert {part for cell in flags if cell for part in cell.split("|")} <= known
    slack = f < 0.05  # the band hangs slack: θ is the clamp θ0 and the row says so
    assert slack.any() and all("SLACK" in c.split("|") for c, s in zip(flags, slack, strict=True) if s)
    assert not any("SLACK" in c for c, tt in zip(flags, taut, strict=True) if tt)
    above = int(np.count_nonzero(np.round(f, 5) > 35.0))
    assert above > 0 and sum("FORCE_OUT_OF_RANGE" in c.split("|") for c in flags) == above
    assert f"warning: {path}: {above} of {t.size} samples have unusable forces ({above} outside" in err
    bra_force = data[:, header.index("BRA_force_N")]
    assert bra_force.max() > 50.0
    doc = json.loads(summ.read_text())
    assert doc["samples"] == t.size and doc["solver_status"] == {"SOLVER_STATUS_SOLVED": t.size}
    assert len(doc["sets"]) == 1 and len(doc["repetitions"]) == 3
    s = doc["sets"][0]
    assert s["set_index"] == 0 and s["repetitions"] == 3
    assert [x["name"] for x in s["loads"]] == ["rope", *NAMES]
    assert [g["group"] for g in s["groups"]] == [1, 2, 3, 4]


def test_unreadable_force_cells_fail_naming_file_line_and_column(tmp_path, capsys):
    path = tmp_path / "t.csv"
    path.write_text("t_s,force_N\n0.0,0\n0.0125,bad\n0.025,\n0.0375,3.0\n")
    out = tmp_path / "s.csv"
    assert estimate.main(["--setup", str(EXAMPLE_SETUP), "--input", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"musclemon estimate: {path}: 2 of 4 samples have unusable forces (2 unreadable cells); first:" in err
    assert f"  {path}:3: column force_N: 'bad' is not a number\n  {path}:4: column force_N: empty\n" in err
    assert "--allow-bad-rows" in err and not out.exists()


def test_allow_bad_rows_warns_with_the_lines_and_skips_them(tmp_path, capsys):
    path = tmp_path / "t.csv"
    path.write_text("t_s,force_N\n0.0,0\n0.0125,bad\n0.025,\n0.0375,3.0\n")
    out = tmp_path / "s.csv"
    args = ["--setup", str(EXAMPLE_SETUP), "--input", str(path), "--out", str(out), "--allow-bad-rows"]
    assert estimate.main(args) == 0
    rows = list(csv.reader(out.open()))
    assert [r[-3] for r in rows[1:]] == ["SOLVED", "SKIPPED", "SKIPPED", "SOLVED"]
    assert ["INVALID_INPUT" in r[-1].split("|") for r in rows[1:]] == [False, True, True, False]
    err = capsys.readouterr().err
    assert f"musclemon estimate: warning: {path}: 2 of 4 samples have unusable forces" in err
    assert f"{path}:3: column force_N: 'bad' is not a number" in err and "2 skipped" in err


def test_forces_in_millinewtons_fail_with_the_count_the_lines_and_the_unit(trial_csv, tmp_path, capsys):
    _, t, f = trial_csv
    mn = tmp_path / "mN.csv"
    with mn.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "force_N"])
        for a, b in zip(t, f, strict=True):
            w.writerow([f"{a:.4f}", f"{b * 1000:.2f}"])
    out = tmp_path / "s.csv"
    assert estimate.main(["--setup", str(EXAMPLE_SETUP), "--input", str(mn), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    hi = max(p[1] for p in load_setup(EXAMPLE_SETUP).band.points)
    n_out = int(np.count_nonzero(np.round(f * 1000, 2) > hi))
    assert n_out > 100, "the test needs many forces above the range"
    assert f"{n_out} outside the band's calibrated range 0-{hi:g} N" in err, err
    first = int(np.flatnonzero(np.round(f * 1000, 2) > hi)[0])
    assert f"  {mn}:{first + 2}: column force_N: {float(f'{f[first] * 1000:.2f}'):g} N is outside" in err, err
    assert "were the forces given in mN?" in err and "nothing written" in err
    assert not out.exists()
    args = ["--setup", str(EXAMPLE_SETUP), "--input", str(mn), "--out", str(out), "--allow-bad-rows"]
    assert estimate.main(args) == 0
    rows = list(csv.reader(out.open()))
    flagged = sum("FORCE_OUT_OF_RANGE" in r[-1].split("|") for r in rows[1:])
    assert flagged == n_out
    assert "warning:" in capsys.readouterr().err


def test_flag_names_join_the_enum_names_in_bit_order():
    bits = np.array([0, pb.ESTIMATE_FLAG_SLACK | pb.ESTIMATE_FLAG_WARMUP, pb.ESTIMATE_FLAG_INVALID_INPUT, 1 << 20])
    assert estimate.flag_names(bits).tolist() == ["", "SLACK|WARMUP", "INVALID_INPUT", str(1 << 20)]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("time,force_N\n0,1\n", "column 't_s' is missing"),
        ("t_s,force\n0,1\n", "column 'force_N' is missing"),
        ("t_s,force_N\n0,1\nabc,2\n", r":3: t_s 'abc' is not a number"),
        ("t_s,force_N\n0,1\n\n0.5,2\n0.25,2\n", ":5: t_s must increase, but t_s = 0.25 comes after t_s = 0.5 (line 4)"),
        ("t_s,force_N\n", "no samples after the header"),
        ("", "the file is empty"),
    ],
)
def test_bad_input_files_give_exit_2_and_a_message_naming_the_problem(tmp_path, capsys, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    rc = estimate.main(["--setup", str(EXAMPLE_SETUP), "--input", str(path), "--out", str(tmp_path / "o.csv")])
    assert rc == 2
    err = capsys.readouterr().err
    assert match in err and "np.float64" not in err
    assert not (tmp_path / "o.csv").exists()


def test_missing_input_and_bad_setup(tmp_path, capsys):
    rc = estimate.main(["--setup", str(EXAMPLE_SETUP), "--input", str(tmp_path / "nope.csv"), "--out", "x.csv"])
    assert rc == 2 and "cannot open" in capsys.readouterr().err
    bad = tmp_path / "bed.toml"
    bad.write_text("[geometry]\nS1_mm = -3\n")
    trial = tmp_path / "t.csv"
    trial.write_text("t_s,force_N\n0,1\n")
    rc = estimate.main(["--setup", str(bad), "--input", str(trial), "--out", str(tmp_path / "o.csv")])
    assert rc == 2 and "S1_mm" in capsys.readouterr().err


def test_console_script_draws_a_progress_bar_on_a_terminal(trial_csv, tmp_path):
    path, t, _ = trial_csv
    out = tmp_path / "states.csv"
    master, slave = pty.openpty()
    try:
        proc = subprocess.run(
            musclemon_cmd(
                "estimate", "--setup", str(EXAMPLE_SETUP), "--input", str(path), "--out", str(out), "--allow-bad-rows"
            ),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=slave,
            timeout=60,
            check=False,
        )
        os.close(slave)
        slave = -1
        chunks = []
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:
                break
            if not data:
                break
            chunks.append(data)
    finally:
        if slave >= 0:
            os.close(slave)
        os.close(master)
    text = b"".join(chunks).decode()
    assert proc.returncode == 0, text
    assert "writing states [" in text and "100%" in text
    assert sum(1 for _ in out.open()) == t.size + 1


def test_piqp_solver_option_gives_the_same_states(trial_csv, tmp_path):
    path = trial_csv[0]
    outs = {}
    for solver in ("waterfill", "piqp"):
        out = tmp_path / f"{solver}.csv"
        args = [
            "--setup",
            str(EXAMPLE_SETUP),
            "--input",
            str(path),
            "--out",
            str(out),
            "--solver",
            solver,
            "--allow-bad-rows",
        ]
        assert estimate.main(args) == 0
        rows = list(csv.reader(out.open()))
        cols = [i for i, c in enumerate(rows[0]) if c.endswith("_force_N")]
        outs[solver] = np.array([[float(r[i]) for i in cols] for r in rows[1:]])
    np.testing.assert_allclose(outs["piqp"], outs["waterfill"], rtol=1e-6, atol=1e-5)


def test_the_cues_of_the_prescription_go_to_the_cues_csv_and_the_summary(tmp_path, capsys):
    from helpers.cue_fixtures import REPS, SETUP_TOML, STOP_PCT, TARGET_ROM_DEG, raw_batches

    setup = tmp_path / "bed.toml"
    setup.write_text(SETUP_TOML)
    batches = raw_batches("w", "1", seconds=33.0)  # one fatiguing 5-repetition set, then the rest that ends it
    trial = tmp_path / "trial.csv"
    t_s = np.concatenate([np.asarray(b.t_device_ns) for b in batches]) * 1e-9
    force = np.concatenate([np.asarray(b.force_n) for b in batches])
    np.savetxt(trial, np.column_stack([t_s, force]), delimiter=",", header="t_s,force_N", comments="", fmt="%.6f")
    cues, summ = tmp_path / "cues.csv", tmp_path / "summary.json"
    args = ["--setup", str(setup), "--input", str(trial), "--out", str(tmp_path / "s.csv")]
    assert estimate.main([*args, "--summary", str(summ), "--cues", str(cues)]) == 0, capsys.readouterr().err
    with cues.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == estimate.CUE_COLUMNS
    by_kind = {r["kind"]: r for r in rows}
    assert sorted(by_kind) == ["SET_COMPLETE", "SHORT_RANGE", "VELOCITY_LOSS"] and len(rows) == 3
    done, short, vl = by_kind["SET_COMPLETE"], by_kind["SHORT_RANGE"], by_kind["VELOCITY_LOSS"]
    want = (f"{REPS}", f"{REPS}", "1")
    assert (done["repetition_number"], done["prescribed_repetitions"], done["set_number"]) == want
    assert short["repetition_number"] == "1" and float(short["range_of_motion_deg"]) < TARGET_ROM_DEG
    assert float(vl["velocity_loss_pct"]) >= STOP_PCT == float(vl["velocity_loss_stop_pct"]) and vl["measure"] == "body"
    summary = json.loads(summ.read_text())
    reps = summary["repetitions"]
    crossing = next(r for r in reps if r["velocity_loss_pct"] >= STOP_PCT)
    assert int(vl["repetition_number"]) == crossing["rep_index"] + 1
    assert float(vl["raised_t_s"]) == pytest.approx(int(crossing["t_end_device_ns"]) * 1e-9, abs=1e-6)
    assert 0 < float(vl["raised_t_s"]) < float(vl["cleared_t_s"]) <= t_s[-1]
    assert [c["kind"] for c in summary["cues"]] == [r["kind"] for r in rows], "the same cues in the summary"
    assert summary["cues"][0]["raised_t_s"] == pytest.approx(float(rows[0]["raised_t_s"]), rel=1e-5)


def test_a_setup_without_prescription_writes_an_empty_cues_csv_and_says_why(trial_csv, tmp_path, capsys):
    path, _, _ = trial_csv
    cues = tmp_path / "cues.csv"
    args = ["--setup", str(EXAMPLE_SETUP), "--input", str(path), "--out", str(tmp_path / "s.csv"), "--cues", str(cues)]
    assert estimate.main([*args, "--allow-bad-rows"]) == 0
    assert cues.read_text().strip() == ",".join(estimate.CUE_COLUMNS)
    assert "has no [prescription]" in capsys.readouterr().err
