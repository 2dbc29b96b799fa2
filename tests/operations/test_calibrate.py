"""``musclemon calibrate band|loadcell``: files in, setup out; refusals leave the setup untouched."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import numpy as np
import pytest

from musclemon.bedsetup import load_setup
from musclemon.ejaem.loadcell import calibrate_loadcell, find_plateaus, noise_sigma_counts, retare, tare
from musclemon.errors import CalibrationError
from musclemon.operations import calibrate

from helpers.paths import REPO
from helpers.waiting import wait_for

EXAMPLE = REPO / "examples" / "bed.toml"
G = 9.80665


@pytest.fixture
def bed(tmp_path) -> Path:
    p = tmp_path / "bed.toml"
    shutil.copy(EXAMPLE, p)
    return p


def _points_csv(path: Path, rows) -> Path:
    path.write_text("length_change_mm,force_N\n" + "".join(f"{a},{b}\n" for a, b in rows), encoding="utf-8")
    return path


def _counts(offset=83000.0, scale=2280.0, mass_kg=2.0, sigma=30.0, n_tare=300, n_move=80, n_load=300, seed=0):
    """A recorded calibration: slack band, the hand hanging the mass (swinging), the mass still."""
    rng = np.random.default_rng(seed)
    load = offset + scale * mass_kg * G
    swing = np.linspace(offset, load, n_move) + rng.normal(0, 3000.0, n_move)
    c = np.concatenate([np.full(n_tare, offset), swing, np.full(n_load, load)])
    return np.round(c + rng.normal(0, sigma, len(c)))


# ---- band ------------------------------------------------------------------------------------------


def test_band_fit_is_written_and_loads_again(bed, tmp_path, capsys):
    rows = [(0, 0), (20, 3), (40, 6.1), (60, 8.9), (80, 11.5), (100, 13.9), (150, 19.5), (200, 24.8), (250, 30.5)]
    pts = _points_csv(tmp_path / "points.csv", rows)
    png = tmp_path / "fig4.png"
    assert calibrate.main(["band", str(pts), "--setup", str(bed), "--degree", "3", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "degree 3 (given)" in out and "fit - point (mm)" in out and "θ0 = 38.16°" in out
    s = load_setup(bed)
    assert s.band.fit is not None and s.band.fit.degree == 3 and s.band.fit_degree == 3
    assert s.band.fit.force_max_n == 30.5
    assert [p[1] for p in s.band.points] == [r[1] for r in rows]
    assert png.stat().st_size > 10_000
    import matplotlib.image

    img = matplotlib.image.imread(png)
    red = (img[..., 0] > 0.7) & (img[..., 1] < 0.3) & (img[..., 2] < 0.3)
    assert red.sum() > 200, "the calibration points (red) should be drawn"


def test_band_without_points_uses_the_setup_and_dry_run_writes_nothing(bed, capsys):
    before = bed.read_text()
    assert calibrate.main(["band", "--setup", str(bed), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "degree 5: 0.696 mm <- chosen" in out
    assert "to 121.2° at 35 N" in out
    assert bed.read_text() == before


@pytest.mark.parametrize(
    ("rows", "match"),
    [
        ([(0, 0), (10, 2), (20, 1), (30, 3)], "not monotonic: force falls from 2 N at 10 mm to 1 N at 20 mm"),
        ([(0, 0), (10, 1), (10, 2), (30, 3)], "two calibration points at length change 10 mm"),
        ([(0, 0), (10, 1), (20, 2)], "3 calibration points; at least 4"),
    ],
)
def test_bad_band_points_are_refused_and_nothing_is_written(bed, tmp_path, capsys, rows, match):
    before = bed.read_text()
    pts = _points_csv(tmp_path / "p.csv", rows)
    assert calibrate.main(["band", str(pts), "--setup", str(bed)]) == 1
    assert match in capsys.readouterr().err
    assert bed.read_text() == before


def test_band_csv_without_header_or_with_text(bed, tmp_path, capsys):
    p = tmp_path / "p.csv"
    p.write_text("0,0\n10,1\n", encoding="utf-8")
    assert calibrate.main(["band", str(p), "--setup", str(bed)]) == 2
    assert "must name the columns length_change_mm and force_N" in capsys.readouterr().err
    p.write_text("length_change_mm,force_N\n0,0\n10,x\n", encoding="utf-8")
    assert calibrate.main(["band", str(p), "--setup", str(bed)]) == 2
    assert "line 3: expected two numbers" in capsys.readouterr().err
    assert calibrate.main(["band", str(tmp_path / "none.csv"), "--setup", str(bed)]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_band_bad_degree_is_a_usage_error(bed):
    with pytest.raises(SystemExit) as e:
        calibrate.main(["band", "--setup", str(bed), "--degree", "9"])
    assert e.value.code == 2


# ---- load cell: the algorithms ---------------------------------------------------------------------


def test_plateaus_tare_and_scale_from_a_recording():
    c = _counts()
    pl = find_plateaus(c)
    assert len(pl) == 2
    fit = calibrate_loadcell(c, known_mass_kg=2.0)
    assert fit.calibration.offset_counts == pytest.approx(83000.0, abs=5.0)
    assert fit.calibration.scale_counts_per_n == pytest.approx(2280.0, rel=1e-3)
    assert fit.noise_counts == pytest.approx(30.0, rel=0.2)
    assert fit.tare.stop <= 300 and fit.load.start >= 380


def test_reversed_cell_gives_a_negative_scale():
    fit = calibrate_loadcell(_counts(scale=-2000.0, mass_kg=1.5), known_mass_kg=1.5)
    assert fit.calibration.scale_counts_per_n == pytest.approx(-2000.0, rel=1e-3)


def test_phase_column_selects_the_samples():
    c = _counts()
    phase = np.array(["tare"] * 300 + ["move"] * 80 + ["load"] * 300)
    fit = calibrate_loadcell(c, known_mass_kg=2.0, phase=phase)
    assert fit.calibration.scale_counts_per_n == pytest.approx(2280.0, rel=1e-3)
    with pytest.raises(CalibrationError, match="0 samples marked 'load'"):
        calibrate_loadcell(c, known_mass_kg=2.0, phase=np.array(["tare"] * len(c)))


def test_loadcell_refusals():
    rng = np.random.default_rng(1)
    still = np.round(83000 + rng.normal(0, 30, 600))
    with pytest.raises(CalibrationError, match="only one steady level"):
        calibrate_loadcell(still, known_mass_kg=2.0)
    with pytest.raises(CalibrationError, match=r"moved the counts by only"):
        calibrate_loadcell(_counts(mass_kg=0.001), known_mass_kg=2.0)
    with pytest.raises(CalibrationError, match="known mass must be a positive number of kilograms, got -1"):
        calibrate_loadcell(_counts(), known_mass_kg=-1.0)
    with pytest.raises(CalibrationError, match="not steady during the tare"):
        tare(np.round(83000 + np.linspace(0, 20000, 300)))
    with pytest.raises(CalibrationError, match="ADC count 2 is nan"):
        noise_sigma_counts([1.0, 2.0, float("nan"), 4.0])
    with pytest.raises(CalibrationError, match="tare needs at least 20 samples"):
        tare(still[:5])


def test_retare_keeps_the_scale(bed):
    old = load_setup(bed).loadcell
    fit = retare(old, np.round(83250 + np.random.default_rng(2).normal(0, 30, 300)))
    assert fit.calibration.scale_counts_per_n == old.scale_counts_per_n
    assert fit.calibration.offset_counts == pytest.approx(83250, abs=5)


# ---- load cell: the command ------------------------------------------------------------------------


def test_loadcell_from_csv_writes_the_setup(bed, tmp_path, capsys):
    csv = tmp_path / "counts.csv"
    c = _counts(offset=81000.0, scale=2300.0)
    csv.write_text("t_s,counts\n" + "".join(f"{i / 80:.4f},{int(v)}\n" for i, v in enumerate(c)), encoding="utf-8")
    assert calibrate.main(["loadcell", "--setup", str(bed), "--from-csv", str(csv), "--known-mass-kg", "2"]) == 0
    out = capsys.readouterr().out
    assert "offset changed by" in out
    lc = load_setup(bed).loadcell
    assert lc.offset_counts == pytest.approx(81000.0, abs=5)
    assert lc.scale_counts_per_n == pytest.approx(2300.0, rel=1e-3)
    assert lc.known_mass_kg == 2.0 and lc.tare_utc.endswith("Z")


def test_loadcell_tare_only_from_csv(bed, tmp_path):
    csv = tmp_path / "slack.csv"
    c = np.round(83400 + np.random.default_rng(4).normal(0, 20, 240))
    csv.write_text("adc_counts\n" + "".join(f"{int(v)}\n" for v in c), encoding="utf-8")
    assert calibrate.main(["loadcell", "--setup", str(bed), "--from-csv", str(csv), "--tare-only"]) == 0
    lc = load_setup(bed).loadcell
    assert lc.offset_counts == pytest.approx(83400, abs=5) and lc.scale_counts_per_n == 2280.0


def test_loadcell_usage_errors(bed, tmp_path, capsys):
    for argv in (
        ["loadcell", "--setup", str(bed), "--known-mass-kg", "2"],  # no source
        ["loadcell", "--setup", str(bed), "--from-csv", "x.csv"],  # no mass
        ["loadcell", "--setup", str(bed), "--ward", "w", "--known-mass-kg", "2"],  # no bed
    ):
        with pytest.raises(SystemExit) as e:
            calibrate.main(argv)
        assert e.value.code == 2
    bad = tmp_path / "bad.csv"
    bad.write_text("volts\n1\n", encoding="utf-8")
    assert calibrate.main(["loadcell", "--setup", str(bed), "--from-csv", str(bad), "--known-mass-kg", "2"]) == 2
    assert "counts (or adc_counts) column" in capsys.readouterr().err


def test_loadcell_live_from_the_bus(bed, bus_args, peer_factory):
    from musclemon import keys
    from musclemon.messages import codec
    from musclemon.messages import musclemon_pb2 as pb

    c = _counts(offset=84000.0, scale=2250.0, n_tare=400, n_load=600)
    rc: list[int] = []
    argv = ["loadcell", "--setup", str(bed), "--ward", "wc", "--bed", "b1", "--known-mass-kg", "2"]
    worker = threading.Thread(target=lambda: rc.append(calibrate.main([*argv, "--duration-s", "1.5", *bus_args])))
    worker.start()
    try:
        s = peer_factory()
        pub = s.declare_publisher(keys.raw_key("wc", "b1"))
        wait_for(lambda: pub.matching_status.matching, 15.0, what="the calibrate subscriber")
        for i in range(0, len(c), 20):  # 1080 samples in about 1 s
            msg = pb.RawBatch(header=codec.make_header(pb.RawBatch, ward="wc", bed="b1", source="test/1"))
            msg.seq.extend(range(i, i + 20))
            msg.t_device_ns.extend(range(i * 10**7, (i + 20) * 10**7, 10**7))
            msg.t_host_ns.extend(range(i * 10**7, (i + 20) * 10**7, 10**7))
            msg.adc_counts.extend(int(v) for v in c[i : i + 20])
            msg.force_n.extend([0.0] * 20)
            msg.flags.extend([0] * 20)
            pub.put(codec.encode(msg))
            threading.Event().wait(0.02)
        pub.undeclare()
    finally:
        worker.join(30)
    assert rc == [0]
    lc = load_setup(bed).loadcell
    assert lc.offset_counts == pytest.approx(84000.0, abs=5)
    assert lc.scale_counts_per_n == pytest.approx(2250.0, rel=2e-3)


def test_the_documented_band_output_is_what_the_command_prints(capsys):
    # docs/ejaem.md quotes `musclemon calibrate band --setup examples/bed.toml --dry-run`: keep it true.
    doc = (REPO / "docs" / "ejaem.md").read_text(encoding="utf-8")
    block = doc.split("On the example setup", 1)[1].split("```", 2)[1]
    quoted = [line.strip() for line in block.splitlines() if line.strip()]
    assert len(quoted) >= 8
    assert calibrate.main(["band", "--setup", str(EXAMPLE), "--dry-run"]) == 0
    printed = [line.strip() for line in capsys.readouterr().out.splitlines()]
    for line in quoted:
        assert line in printed, f"docs/ejaem.md quotes {line!r}, the command no longer prints it"


def test_loadcell_live_without_samples_is_refused(bed, bus_args, capsys):
    before = bed.read_text()
    argv = ["loadcell", "--setup", str(bed), "--ward", "wc", "--bed", "b2", "--known-mass-kg", "2", "--wait-s", "0.5"]
    assert calibrate.main([*argv, *bus_args]) == 1
    assert "no samples on musclemon/wc/bed/b2/raw within 0.5 s" in capsys.readouterr().err
    assert bed.read_text() == before
    with pytest.raises(SystemExit) as e:
        calibrate.main([*argv[:-2], "--duration-s", "-1", *bus_args])
    assert e.value.code == 2


def test_band_uses_the_setups_fit_degree_when_no_degree_is_given(bed, capsys):
    bed.write_text(bed.read_text().replace("[band]\n", "[band]\nfit_degree = 3\n"), encoding="utf-8")
    assert calibrate.main(["band", "--setup", str(bed)]) == 0
    assert "degree 3 (given)" in capsys.readouterr().out
    s = load_setup(bed)
    assert s.band.fit.degree == 3 and s.band.fit_degree == 3
