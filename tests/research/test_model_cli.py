"""``musclemon model curves|info``: the CSV users get, the figures and bad input."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from musclemon.bedsetup import load_setup
from musclemon.model.patient_model import MUSCLES, build_patient_model
from musclemon.research import model_cli

from helpers.paths import EXAMPLE_SETUP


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


def test_info_lists_l0_and_slack_before_and_after(capsys):
    assert model_cli.main(["info"]) == 0
    text = capsys.readouterr().out
    row = next(line for line in text.splitlines() if line.startswith("TRClt "))
    # PCSA, F0, l0 Table 1 → used (ADR 0024: 9.41 cm spans the MoBL excursion), slack Table 1 → used
    assert row.split()[1:5] == ["38.45", "1268.87", "6.17", "9.41"] and "19.64" in row
    assert "adr/0024" in text and "Ψ4 table max error" in text


def test_passive_writes_the_relaxed_arm_and_its_figure(tmp_path, capsys):
    out, png = tmp_path / "passive.csv", tmp_path / "passive.png"
    assert model_cli.main(["passive", "--out", str(out), "--plot", str(png)]) == 0
    err = capsys.readouterr().err
    assert "stiffness" in err and png.stat().st_size > 20_000
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 151 and rows[0]["angle_deg"] == "0" and rows[-1]["angle_deg"] == "150"
    moment = np.array([float(r["passive_moment_Nm"]) for r in rows])
    assert np.abs(moment[30:121]).max() <= 2.0 and moment[150] < -2.0
    assert float(rows[150]["TRCm_fiber_length_norm"]) == pytest.approx(1.17, abs=0.02)  # ADR 0024's L_LONG
    assert float(rows[90]["TRCm_passive_N"]) == 0.0  # below l0 at 90°: no passive force


def test_bad_setup_path_is_a_clear_error(tmp_path, capsys):
    rc = model_cli.main(["curves", "--setup", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "x.csv")])
    assert rc == 2
    assert "nope.toml" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()
