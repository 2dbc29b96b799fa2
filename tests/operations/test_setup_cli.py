"""``musclemon setup new|show|check|push``: prompts from a pipe, every problem explained, push over the bus."""

from __future__ import annotations

import io
import subprocess
from pathlib import Path

import pytest

from musclemon.bedsetup import load_setup
from musclemon.operations import setup_cli

from helpers.acquisition_harness import BED, WARD
from helpers.paths import EXAMPLE_SETUP
from helpers.peers import free_port
from helpers.proc import musclemon_cmd
from helpers.waiting import wait_for

GEOMETRY_DEFAULTS = "\n" * 6
POINTS = "0,0\n50 7.3\n100;12.8\n150, 17.2\n200,21.2\n\n"


def _new(tmp_path: Path, answers: str, *extra: str) -> tuple[int, str, Path]:
    out = tmp_path / "bed.toml"
    args = setup_cli.build_parser().parse_args(["new", str(out), *extra])
    buf = io.StringIO()
    rc = setup_cli.cmd_new(args, io.StringIO(answers), buf)
    return rc, buf.getvalue(), out


def test_new_with_defaults_typed_points_and_load_cell(tmp_path):
    answers = GEOMETRY_DEFAULTS + "\n" + POINTS + "83000\n2280\n" + "82.5\nleft\n-10\n"
    rc, text, out = _new(tmp_path, answers)
    assert rc == 0, text
    s = load_setup(out)
    assert s.geometry.s1_m == pytest.approx(1.080) and s.geometry.h_m == pytest.approx(0.230)
    assert len(s.band.points) == 5 and s.band.points[2] == (pytest.approx(0.100), 12.8)
    assert s.loadcell.offset_counts == 83000 and s.loadcell.scale_counts_per_n == 2280
    assert s.patient.body_mass_kg == 82.5 and s.patient.side == "left"
    assert s.patient.forearm_rotation_rad == pytest.approx(-0.17453, abs=1e-4)
    assert "[mm]" in text and "[kg]" in text and "(default 1080)" in text


def test_new_reprompts_bad_answers_with_the_reason(tmp_path):
    answers = (
        "abc\n-5\n1.08\n1080\n" + "\n" * 5 + "\n" + "0,0\n-1,2\n50,7\n100,12\n150,17\n\n" + "\n" + "500\n70\nup\nr\n\n"
    )
    rc, text, out = _new(tmp_path, answers)
    assert rc == 0, text
    assert "'abc' is not a number; try again" in text
    assert "geometry.S1_mm must be a positive length in millimetres, got -5; try again" in text
    assert (
        "geometry.S1_mm = 1.08 mm is implausible for S1 (elbow to anchor along the bed, expected 200-3000 mm):"
        " was it given in metres?; try again"
    ) in text
    assert "must be finite and not negative" in text
    assert "body mass must be between 20 and 350, got 500" in text
    assert "'up' is neither right nor left" in text
    s = load_setup(out)
    assert s.loadcell is None and s.patient.side == "right" and len(s.band.points) == 4


def test_new_needs_four_points(tmp_path):
    answers = GEOMETRY_DEFAULTS + "\n" + "0,0\n\n50,7\n100,12\n150,17\n\n" + "\n" + "\n\n\n"
    rc, text, _ = _new(tmp_path, answers)
    assert rc == 0 and "at least 4 points are needed" in text


def test_new_points_from_a_file(tmp_path):
    cal = tmp_path / "cal.csv"
    cal.write_text("length_mm,force_N\n0,0\n25,4\n50,7.3\n75,10.2\n")
    answers = GEOMETRY_DEFAULTS + f"{cal}\n" + "\n" + "\n\n\n"
    rc, text, out = _new(tmp_path, answers)
    assert rc == 0, text
    assert "4 points read from" in text
    assert load_setup(out).band.points[1] == (pytest.approx(0.025), 4.0)


def test_new_explains_an_invalid_whole_and_asks_again(tmp_path):
    # L0 = 3000 mm: the band never becomes taut; the second round fixes it.
    bad = "\n\n\n\n3000\n\n" + "\n" + POINTS + "\n" + "\n\n\n"
    good = "\n\n\n\n870\n\n" + "\n" + "y\n\n" + "\n" + "\n\n\n"
    rc, text, out = _new(tmp_path, bad + good)
    assert rc == 0, text
    assert "The setup is not valid" in text and "never becomes taut" in text
    assert "Answer again" in text
    assert load_setup(out).geometry.l0_m == pytest.approx(0.870)


def test_new_stops_cleanly_when_input_ends(tmp_path):
    rc, _, out = _new(tmp_path, "1080\n1384\n")
    assert rc == 1 and not out.exists()


def test_new_refuses_to_overwrite_without_force(tmp_path):
    (tmp_path / "bed.toml").write_text("x")
    rc, _, _ = _new(tmp_path, "")
    assert rc == 2 and (tmp_path / "bed.toml").read_text() == "x"


def test_new_as_a_subprocess_in_a_pipe(tmp_path):
    out = tmp_path / "piped.toml"
    answers = GEOMETRY_DEFAULTS + "\n" + POINTS + "\n" + "\n\n\n"
    p = subprocess.run(
        musclemon_cmd("setup", "new", str(out)), input=answers, text=True, capture_output=True, timeout=60
    )
    assert p.returncode == 0, p.stderr
    assert load_setup(out).patient.body_mass_kg == 70.0


def test_check_explains_every_problem(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[geometry]\nS1_mm = -3\n[patient]\nside = "up"\nbody_mass_kg = 7\n')
    assert setup_cli.main(["check", str(EXAMPLE_SETUP), str(bad)]) == 1
    out = capsys.readouterr().out
    assert f"{EXAMPLE_SETUP}: ok" in out
    for needle in (
        "geometry.S1_mm must be a positive length",
        "geometry.H_mm is missing",
        "section [band] is missing",
        "patient.side must be",
        "patient.body_mass_kg = 7 is outside",
    ):
        assert needle in out
    assert "9 problems" in out


def test_check_ok_is_exit_zero(capsys):
    assert setup_cli.main(["check", str(EXAMPLE_SETUP)]) == 0


def test_show_prints_the_units_and_the_taut_angle(capsys):
    assert setup_cli.main(["show", str(EXAMPLE_SETUP)]) == 0
    out = capsys.readouterr().out
    assert "S1 1080" in out and "θ0 = 38" in out and "scale 2280 counts/N" in out and "70 kg, right arm" in out


def test_push_accepted_by_the_running_acquisition(harness, tmp_path, rendezvous, capsys):
    port, _ = rendezvous
    h = harness().start()
    new = tmp_path / "pushed.toml"
    new.write_text(EXAMPLE_SETUP.read_text().replace("body_mass_kg = 70.0", "body_mass_kg = 64.0"))
    bus = ["--connect", f"tcp/127.0.0.1:{port}", "--listen", "tcp/127.0.0.1:0"]
    rc = setup_cli.main(["push", str(new), "--ward", WARD, "--bed", BED, *bus])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "accepted by acquisition/" in out and "revision 1" in out
    assert load_setup(h.setup_path).patient.body_mass_kg == 64.0
    wait_for(lambda: (h.drain(), any(s.revision == 1 for s in h.setups))[1], 5, what="setup announced")


def test_push_rejected_changes_nothing_and_says_why(harness, tmp_path, rendezvous, capsys):
    port, _ = rendezvous
    h = harness().start()
    before = h.setup_path.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(before.replace('side = "right"', 'side = "both"'))
    bus = ["--connect", f"tcp/127.0.0.1:{port}", "--listen", "tcp/127.0.0.1:0"]
    rc = setup_cli.main(["push", str(bad), "--ward", WARD, "--bed", BED, "--no-local-check", *bus])
    out = capsys.readouterr().out
    assert rc == 1
    assert "rejected by acquisition/" in out and "patient.side" in out and "nothing changed" in out
    assert h.setup_path.read_text() == before
    # Without --no-local-check the same file is not even sent.
    assert setup_cli.main(["push", str(bad), "--ward", WARD, "--bed", BED, *bus]) == 1
    assert "not sent" in capsys.readouterr().out


def test_push_without_an_acquisition_is_exit_3(tmp_path, capsys):
    port = free_port()
    bus = ["--connect", f"tcp/127.0.0.1:{port}", "--listen", "tcp/127.0.0.1:0"]
    rc = setup_cli.main(["push", str(EXAMPLE_SETUP), "--ward", "w9", "--bed", "9", "--timeout-s", "0.5", *bus])
    assert rc == 3
    assert "no acquisition answered for ward w9 bed 9" in capsys.readouterr().err


def test_push_bad_id_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as e:
        setup_cli.main(["push", str(EXAMPLE_SETUP), "--ward", "w/1", "--bed", "1"])
    assert e.value.code == 2
    assert "ward id 'w/1'" in capsys.readouterr().err


def test_new_with_defaults_from_an_existing_file_reproduces_it(tmp_path):
    answers = "\n" * 6 + "\n" + "\n" + "\n" + "\n\n" + "\n\n\n"  # geometry, file?, keep points?, done, lc, patient
    rc, text, out = _new(tmp_path, answers, "--defaults", str(EXAMPLE_SETUP))
    assert rc == 0, text
    assert "Keep the 15 points" in text
    assert load_setup(out) == load_setup(EXAMPLE_SETUP)


def test_pull_fetches_what_the_acquisition_serves(harness, tmp_path, rendezvous, capsys):
    port, _ = rendezvous
    h = harness().start()
    out = tmp_path / "pulled.toml"
    bus = ["--connect", f"tcp/127.0.0.1:{port}", "--listen", "tcp/127.0.0.1:0"]
    assert setup_cli.main(["pull", "--ward", WARD, "--bed", BED, "--out", str(out), *bus]) == 0
    assert out.read_text() == h.setup_path.read_text()
    assert "revision 0" in capsys.readouterr().out


def test_new_gives_up_after_three_invalid_rounds_and_writes_nothing(tmp_path):
    bad_round = "\n\n\n\n3000\n\n" + "\n" + "0,0\n50,7\n100,12\n150,17\n\n" + "\n" + "\n\n\n"
    rc, text, out = _new(tmp_path, bad_round + ("\n\n\n\n3000\n\n" + "\n" + "y\n\n" + "\n" + "\n\n\n") * 2)
    assert rc == 1 and not out.exists()
    assert text.count("The setup is not valid") == 3
