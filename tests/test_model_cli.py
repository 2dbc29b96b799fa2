"""``musclemon model curves|info``: the CSV users get, the figures and bad input."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from musclemon.bedsetup import load_setup
from musclemon.model.patient_model import MUSCLES, build_patient_model
from musclemon.tools import model_cli
from tests.conftest import EXAMPLE_SETUP


def _read(path):
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_curves_csv_generic_model(tmp_path):
    out = tmp_path / "curves.csv"
    assert model_cli.main(["curves", "--out", str(out)]) == 0
    rows = _read(out)
    assert list(rows[0]) == ["angle_deg", "muscle", "mt_length_m", "moment_arm_m"]
    assert len(rows) == 151 * 7
    assert {r["muscle"] for r in rows} == set(MUSCLES)
    assert [float(r["angle_deg"]) for r in rows[::7]] == list(range(151))
    pm = build_patient_model()
    want = pm.exact_geometry(np.array([math.radians(90)]))
    at90 = {r["muscle"]: r for r in rows if r["angle_deg"] == "90"}
    for k, name in enumerate(MUSCLES):
        assert float(at90[name]["mt_length_m"]) == pytest.approx(want.mt_length_m[0, k], abs=1e-9)
        assert float(at90[name]["moment_arm_m"]) == pytest.approx(want.moment_arm_m[0, k], abs=1e-9)
    assert float(at90["BRA"]["moment_arm_m"]) > 0 > float(at90["TRClg"]["moment_arm_m"])


def test_curves_with_setup_and_plots(tmp_path):
    out = tmp_path / "c.csv"
    figs = tmp_path / "figs"
    rc = model_cli.main(
        ["curves", "--setup", str(EXAMPLE_SETUP), "--out", str(out), "--plot", str(figs), "--excursion"]
    )
    assert rc == 0
    rows = _read(out)
    assert "excursion_moment_arm_m" in rows[0]
    pm = build_patient_model(load_setup(EXAMPLE_SETUP))
    first = pm.exact_geometry(np.array([0.0]))
    assert float(rows[0]["mt_length_m"]) == pytest.approx(first.mt_length_m[0, 0], abs=1e-9)
    for name in ("fig9_lengths.png", "fig10_moment_arms.png"):
        data = (figs / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, name
    one = tmp_path / "both.png"
    assert model_cli.main(["curves", "--out", str(out), "--plot", str(one)]) == 0
    assert one.read_bytes()[:4] == b"\x89PNG"


def test_info_lists_slack_before_and_after(capsys):
    assert model_cli.main(["info"]) == 0
    text = capsys.readouterr().out
    assert "TRClt" in text and "(re-derived)" in text and "19.64" in text
    assert "Ψ4 table max error" in text


def test_bad_setup_path_is_a_clear_error(tmp_path, capsys):
    rc = model_cli.main(["curves", "--setup", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "x.csv")])
    assert rc == 2
    assert "nope.toml" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()
