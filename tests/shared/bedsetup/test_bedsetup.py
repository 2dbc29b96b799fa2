"""The per-bed setup file: the documented shape, SI conversion, and every kind of bad file (issue 2)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from musclemon.bedsetup import load_setup, parse_setup, save_setup
from musclemon.errors import SetupError

from helpers.paths import EXAMPLE_SETUP

# The exact shape the issue says outside tools will write.
MINIMAL = """
[geometry]          # millimetres, as measured with a ruler (the paper's Fig. 3)
S1_mm = 1080
S2_mm = 1384
L1_mm = 270
L2_mm = 304
L0_mm = 870
H_mm = 230

[band]              # calibration points of Fig. 4: [length change in mm, force in N]
calibration = [[0.0, 0.0], [40.0, 5.1], [80.0, 9.8], [120.0, 14.0]]

[patient]
body_mass_kg = 70.0
side = "right"
"""


def test_minimal_shape_is_accepted_and_converted_to_si() -> None:
    s = parse_setup(MINIMAL)
    assert s.geometry.s1_m == pytest.approx(1.080)
    assert s.geometry.h_m == pytest.approx(0.230)
    assert s.band.points[1] == (pytest.approx(0.040), 5.1)
    assert s.patient.side == "right" and s.patient.forearm_rotation_rad == 0.0
    assert s.loadcell is None
    # the paper's setup: the band becomes taut near 38 degrees (DESIGN.md)
    assert math.degrees(s.taut_angle_rad) == pytest.approx(38.16, abs=0.05)


def test_example_file_loads_and_round_trips(tmp_path: Path) -> None:
    s = load_setup(EXAMPLE_SETUP)
    assert s.loadcell is not None and s.loadcell.scale_counts_per_n == 2280.0
    out = tmp_path / "bed.toml"
    save_setup(s, out)
    assert load_setup(out) == s
    assert load_setup(out).digest() == s.digest()


def _with(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new)


@pytest.mark.parametrize(
    ("edit", "why"),
    [
        (("L1_mm = 270", "L1_mm = -270"), "geometry.L1_mm must be a positive length"),
        (("L1_mm = 270", 'L1_mm = "long"'), "geometry.L1_mm must be a number"),
        (("H_mm = 230\n", ""), "geometry.H_mm is missing"),
        (("L0_mm = 870", "L0_mm = 1500"), "never becomes taut over 0-150 degrees"),
        (("L0_mm = 870", "L0_mm = 500"), "taut at every angle"),
        (("[[0.0, 0.0], [40.0, 5.1], [80.0, 9.8], [120.0, 14.0]]", "[[0.0, 0.0], [40.0, 5.1]]"), "at least 4"),
        (("[80.0, 9.8]", "[40.0, 9.8]"), "two points at length change 40 mm"),
        (("[80.0, 9.8]", "[80.0, 4.0]"), "not monotonic: force falls from 5.1 N at 40 mm to 4 N at 80 mm"),
        (("[80.0, 9.8]", "[80.0]"), r"band.calibration\[2\] must be \[length change in mm, force in N\]"),
        (("[80.0, 9.8]", "[-80.0, 9.8]"), "negative length change"),
        (('side = "right"', 'side = "up"'), 'patient.side must be "right" or "left"'),
        (("body_mass_kg = 70.0", "body_mass_kg = 7.0"), "outside 20-350 kg"),
        (("[patient]", '[patient]\ncolour = "red"'), "unknown key patient.colour"),
        (("[geometry]", "wheels = 4\n[geometry]"), "unknown top-level key wheels"),
        (("[geometry]", "format_version = 9\n[geometry]"), "format_version is 9"),
    ],
)
def test_bad_setups_name_the_field_and_the_problem(edit: tuple[str, str], why: str) -> None:
    with pytest.raises(SetupError, match=why):
        parse_setup(_with(MINIMAL, *edit))


def test_every_problem_is_reported_at_once() -> None:
    text = _with(_with(MINIMAL, "L1_mm = 270", "L1_mm = 0"), 'side = "right"', "side = 3")
    with pytest.raises(SetupError) as info:
        parse_setup(text)
    assert len(info.value.problems) == 2, info.value.problems


def test_unreadable_files_are_setup_errors(tmp_path: Path) -> None:
    with pytest.raises(SetupError, match="does not exist"):
        load_setup(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry\nS1_mm = ", encoding="utf-8")
    with pytest.raises(SetupError, match=f"{bad}: not valid TOML"):
        load_setup(bad)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(SetupError, match="cannot be read"):
        load_setup(binary)


def test_mismatched_upper_arm_is_a_warning_not_an_error() -> None:
    s = parse_setup(_with(MINIMAL, "L2_mm = 304", "L2_mm = 250"))
    assert any("S2_mm − S1_mm" in w for w in s.warnings)


# ---- plausible ranges (issue 19 part 5): a value in the wrong unit is refused with the unit named ----

_LOADCELL = "\n[loadcell]\noffset_counts = 83000.0\nscale_counts_per_N = 2280.0\n"


_TIGHT_POINTS = "[[0.0, 0.0], [0.04, 5.1], [0.08, 9.8], [0.12, 14.0]]"


@pytest.mark.parametrize(
    ("edit", "why"),
    [
        (
            ("S1_mm = 1080", "S1_mm = 1.080"),
            "geometry.S1_mm = 1.08 mm is implausible for S1 (elbow to anchor along the bed, expected 200-3000 mm):"
            " was it given in metres?",
        ),
        (
            ("S2_mm = 1384", "S2_mm = 138.4"),
            "geometry.S2_mm = 138.4 mm is implausible for S2 (shoulder to anchor along the bed, expected 300-3500 mm):"
            " was it given in centimetres?",
        ),
        (
            ("L1_mm = 270", "L1_mm = 0.27"),
            "geometry.L1_mm = 0.27 mm is implausible for L1 (forearm, elbow to the hand holding the band,"
            " expected 150-500 mm): was it given in metres?",
        ),
        (
            ("L2_mm = 304", "L2_mm = 900"),
            "geometry.L2_mm = 900 mm is implausible for L2 (upper arm, shoulder to elbow, expected 180-450 mm)",
        ),
        (
            ("L0_mm = 870", "L0_mm = 0.87"),
            "geometry.L0_mm = 0.87 mm is implausible for L0 (band slack length, expected 100-3000 mm):"
            " was it given in metres?",
        ),
        (
            ("H_mm = 230", "H_mm = 2"),
            "geometry.H_mm = 2 mm is implausible for H (height of the anchor above the elbow, expected 10-1000 mm)",
        ),
        (
            ("[120.0, 14.0]", "[120.0, 14000.0]"),
            "band.calibration[3] = [120, 14000]: a force of 14000 N is implausible for an exercise band"
            " (expected 0-500 N): was it given in mN?",
        ),
        (
            ("[120.0, 14.0]", "[4000.0, 14.0]"),
            "band.calibration[3] = [4000, 14]: a length change of 4000 mm is implausible (expected 0-3000 mm)",
        ),
        (
            ("[[0.0, 0.0], [40.0, 5.1], [80.0, 9.8], [120.0, 14.0]]", _TIGHT_POINTS),
            "band.calibration spans only 0.12 mm of length change (expected at least 5 mm):"
            " were the lengths given in metres?",
        ),
        (
            ("body_mass_kg = 70.0", "body_mass_kg = 70000.0"),
            "patient.body_mass_kg = 70000 is outside 20-350 kg: was it given in grams?",
        ),
        (
            ('side = "right"', 'side = "right"\nheight_m = 175'),
            "patient.height_m = 175 is outside 0.5-2.5 m: was it given in centimetres?",
        ),
        (
            ('side = "right"', 'side = "right"\n' + _LOADCELL.replace("83000.0", "9e6")),
            "loadcell.offset_counts = 9e+06 is outside what a 24-bit ADC reads (-8388608 to 8388607 counts)",
        ),
        (
            ('side = "right"', 'side = "right"\n' + _LOADCELL.replace("2280.0", "0.002")),
            "loadcell.scale_counts_per_N = 0.002 is implausible (expected a magnitude of 0.5-1e+06 counts/N",
        ),
        (
            ('side = "right"', 'side = "right"\n' + _LOADCELL + "known_mass_kg = 2000.0\n"),
            "loadcell.known_mass_kg = 2000 is outside 0.05-100 kg: was it given in grams?",
        ),
        (
            ('side = "right"', 'side = "right"\n' + _LOADCELL + 'tare_utc = "yesterday"\n'),
            "loadcell.tare_utc = 'yesterday' is not an ISO 8601 time",
        ),
    ],
)
def test_implausible_values_are_refused_naming_field_range_and_unit(edit: tuple[str, str], why: str) -> None:
    with pytest.raises(SetupError, match=re.escape(why)) as info:
        parse_setup(_with(MINIMAL, *edit))
    assert len(info.value.problems) == 1, info.value.problems
    assert "np." not in str(info.value) and "float64" not in str(info.value)


def test_plausible_edges_are_accepted() -> None:
    text = _with(
        _with(MINIMAL, 'side = "right"', 'side = "right"\nheight_m = 1.75\n' + _LOADCELL),
        "body_mass_kg = 70.0",
        "body_mass_kg = 20.0",
    )
    s = parse_setup(text)
    assert s.patient.height_m == 1.75 and s.patient.body_mass_kg == 20.0 and s.loadcell is not None


def test_setup_check_refuses_metres_in_a_millimetre_field(tmp_path: Path, capsys) -> None:
    from musclemon.operations import setup_cli

    bad = tmp_path / "metres.toml"
    bad.write_text(_with(MINIMAL, "S1_mm = 1080", "S1_mm = 1.080"), encoding="utf-8")
    assert setup_cli.main(["check", str(bad)]) == 1
    out = capsys.readouterr().out
    assert out.startswith(f"{bad}: 1 problem:\n"), out
    assert "geometry.S1_mm = 1.08 mm is implausible for S1" in out and "was it given in metres?" in out


def test_patient_id_is_optional_validated_and_round_trips(tmp_path: Path) -> None:
    assert parse_setup(MINIMAL).patient.id == ""
    s = parse_setup(_with(MINIMAL, 'side = "right"', 'side = "right"\nid = "P-0042"'))
    assert s.patient.id == "P-0042"
    save_setup(s, tmp_path / "b.toml")
    assert load_setup(tmp_path / "b.toml").patient.id == "P-0042", "the id survives a save"
    for bad in ('"Jane Doe"', "42", '"P/1"'):
        with pytest.raises(SetupError, match=r"patient\.id = .* is not a pseudonymous id"):
            parse_setup(_with(MINIMAL, 'side = "right"', f'side = "right"\nid = {bad}'))
