"""The per-bed setup file: the documented shape, SI conversion, and every kind of bad file (issue 2)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from musclemon.bedsetup import load_setup, parse_setup, save_setup
from musclemon.errors import SetupError

from conftest import EXAMPLE_SETUP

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
