"""The setup's optional [prescription] (issue 20, part 3): SI conversion, round trip, and every input check
naming its field (docs/prescription.md)."""

from __future__ import annotations

import math
import re

import pytest

from musclemon.bedsetup import Prescription, parse_setup
from musclemon.errors import SetupError
from musclemon.operations import setup_cli

from helpers.paths import EXAMPLE_SETUP

BASE = EXAMPLE_SETUP.read_text()
FULL = 'repetitions_per_set = 8\nvelocity_loss_stop_pct = 20\ntarget_rom_deg = 80\nvelocity_loss_measure = "muscle"\n'


def _with(prescription: str) -> str:
    return BASE + "\n[prescription]\n" + prescription


def test_a_prescription_is_read_in_si_and_written_back_unchanged() -> None:
    s = parse_setup(_with(FULL))
    assert s.prescription == Prescription(
        repetitions_per_set=8,
        velocity_loss_stop_pct=20.0,
        target_rom_rad=pytest.approx(math.radians(80.0)),
        velocity_loss_measure="muscle",
    )
    again = parse_setup(s.to_toml())
    assert again.prescription == s.prescription and again.digest() == s.digest()


def test_no_prescription_and_a_partial_one() -> None:
    assert parse_setup(BASE).prescription is None, "examples/bed.toml has no [prescription]: no cues"
    rx = parse_setup(_with("velocity_loss_stop_pct = 25\n")).prescription
    assert rx == Prescription(velocity_loss_stop_pct=25.0), "the measure defaults to body level, the rest to none"
    assert "velocity_loss_measure" not in parse_setup(_with("repetitions_per_set = 6\n")).to_toml()


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        ("repetitions_per_set = 0\n", r"prescription\.repetitions_per_set must be a whole number from 1 to 50, got 0"),
        ("repetitions_per_set = 8.5\n", r"prescription\.repetitions_per_set must be a whole number .* got 8\.5"),
        ("repetitions_per_set = true\n", r"prescription\.repetitions_per_set must be a whole number .* got True"),
        (
            "repetitions_per_set = 51\n",
            r"prescription\.repetitions_per_set must be a whole number from 1 to 50, got 51",
        ),
        ('velocity_loss_stop_pct = "20 %"\n', r"prescription\.velocity_loss_stop_pct must be a number, got '20 %'"),
        ("velocity_loss_stop_pct = nan\n", r"prescription\.velocity_loss_stop_pct must be finite"),
        (
            "velocity_loss_stop_pct = 0.2\n",
            r"prescription\.velocity_loss_stop_pct = 0\.2 % is outside 5-75 %: was it "
            r"given as a fraction\? Write 20 for 20 %",
        ),
        ("velocity_loss_stop_pct = 90\n", r"prescription\.velocity_loss_stop_pct = 90 % is outside 5-75 %$"),
        (
            "target_rom_deg = 1.4\n",
            r"prescription\.target_rom_deg = 1\.4 degrees is outside 15-150 degrees: was it "
            r"given in radians\?",
        ),
        ("target_rom_deg = 170\n", r"prescription\.target_rom_deg = 170 degrees is outside 15-150 degrees$"),
        (
            'velocity_loss_stop_pct = 20\nvelocity_loss_measure = "biceps"\n',
            r'prescription\.velocity_loss_measure must be "body" or "muscle", got \'biceps\'',
        ),
        (
            'repetitions_per_set = 8\nvelocity_loss_measure = "muscle"\n',
            r"prescription\.velocity_loss_measure is given without prescription\.velocity_loss_stop_pct",
        ),
        ("repetitions_per_set = 8\nrest_s = 60\n", r"unknown key prescription\.rest_s \(allowed: repetitions_per_set,"),
        ("", r"prescription has none of repetitions_per_set, velocity_loss_stop_pct, target_rom_deg"),
    ],
    ids=lambda v: v if len(v) < 40 else v[:40],
)
def test_each_bad_input_names_its_field(lines: str, message: str) -> None:
    with pytest.raises(SetupError) as err:
        parse_setup(_with(lines), source="bed.toml")
    problems = err.value.problems
    assert len(problems) == 1, f"exactly the one problem, got {problems}"
    assert re.search(message, problems[0]), problems[0]
    assert str(err.value).startswith("bed.toml"), "the error names the file"


def test_a_prescription_that_is_not_a_table() -> None:
    with pytest.raises(SetupError, match=r"prescription must be a table \[prescription\], got 20"):
        parse_setup("prescription = 20\n" + BASE)


def test_setup_show_says_the_prescription(tmp_path, capsys) -> None:
    f = tmp_path / "bed.toml"
    f.write_text(_with(FULL))
    assert setup_cli.main(["show", str(f)]) == 0
    out = capsys.readouterr().out
    assert (
        "prescription: 8 repetitions per set, stop at 20 % velocity loss (brachialis shortening velocity),"
        " target range of motion 80 deg"
    ) in out, out


def test_the_guide_is_true(tmp_path, capsys) -> None:
    """docs/prescription.md: its example parses, `setup show` says what the guide quotes, and the quoted
    errors are the real ones."""
    guide = (EXAMPLE_SETUP.parent.parent / "docs" / "prescription.md").read_text()
    block = re.search(r"```toml\n(.*?)```", guide, re.S)
    assert block is not None and block.group(1).startswith("[prescription]\n")
    f = tmp_path / "bed.toml"
    f.write_text(BASE + "\n" + block.group(1))
    assert setup_cli.main(["show", str(f)]) == 0
    said = capsys.readouterr().out.splitlines()
    line = next(x for x in said if x.startswith("prescription: "))
    assert " ".join(line.split()) in " ".join(guide.split()), f"the guide quotes `setup show`: {line}"
    for quoted in re.findall(r"`(prescription\.[a-z_]+ = [^`]+)`", guide):
        field, value = quoted.split(" = ", 1)[0].split(".", 1)[1], quoted.split(" = ", 1)[1].split()[0]
        with pytest.raises(SetupError) as err:
            parse_setup(_with(f"{field} = {value}\n"))
        assert err.value.problems == [quoted], "the guide quotes the error exactly"
