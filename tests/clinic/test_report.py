"""musclemon report: Table 2, repetitions and Figs. 11-12 in one self-contained HTML file, rendered by a
real headless Chromium and checked pixel by pixel."""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from musclemon import keys
from musclemon.clinic import report
from musclemon.messages import batches, codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import METADATA_NAME, RecordingWriter

from helpers.logger_bus import WARD
from helpers.paths import REPO

BED = "3"
RATE = 80.0
MUSCLES = ("TRClg", "TRClt", "TRCm", "BICs", "BICl", "BRA", "BRD")
# Table 2 of the paper: work (J), max change (mm), mean force (N), max force (N)
TABLE2 = {
    "rope": (-6.24, 316.04, -17.34, -31.27),
    "TRClg": (0.0, 31.61, 0.0, 0.0),
    "TRCm": (-0.105, 30.13, -4.98, -26.21),
    "TRClt": (-0.502, 31.34, -20.19, -82.76),
    "BICs": (3.06, -55.08, -49.58, -74.13),
    "BICl": (2.02, -52.99, -36.62, -52.42),
    "BRA": (4.03, -34.89, -109.12, -171.93),
    "BRD": (0.308, -78.10, -3.43, -5.94),
}


def _h(cls, i: int = 0):
    return codec.make_header(cls, ward=WARD, bed=BED, source="estimator/t", mode=pb.GENERATION_MODE_DEMO, batch_seq=i)


def write_estimates(path: Path, *, n_batches: int = 60, batch: int = 8) -> Path:
    """Two repetitions (θ 20°→100°→20°, 3 s each) as the estimator would publish them, and their summaries."""
    t0 = 1_797_000_000_000_000_000
    with RecordingWriter(path) as w:
        w.add_metadata(METADATA_NAME, {"ward": WARD, "software_version": "0.1.0", "model_version": "test-model"})
        w.add_metadata("setup/3", {"toml": "", "sha256": "ab" * 32, "revision": "1", "origin": "test"})
        for b in range(n_batches):
            seq = np.arange(b * batch, (b + 1) * batch)
            t = seq / RATE
            theta = np.radians(20 + 40 * (1 - np.cos(2 * np.pi * t / 3.0)))
            omega = np.radians(40 * 2 * np.pi / 3.0 * np.sin(2 * np.pi * t / 3.0))
            force = 30 * np.sin(np.pi * np.clip(t % 3.0, 0, 3) / 3.0)
            tdev = (t * 1e9).astype(np.int64)
            kin = pb.KinematicsBatch(
                header=_h(pb.KinematicsBatch, b),
                device_session=1,
                seq=seq.tolist(),
                t_device_ns=tdev.tolist(),
                t_host_ns=(tdev + t0).tolist(),
                theta_rad=theta.tolist(),
                omega_rad_s=omega.tolist(),
                alpha_rad_s2=[0.0] * batch,
                band_length_m=(0.87 + 0.3 * force / 30).tolist(),
                band_rate_m_s=(0.1 * np.cos(t)).tolist(),
                rope_force_n=force.tolist(),
                rope_power_w=(-force * 0.1 * np.cos(t)).tolist(),
                flags=[0] * batch,
            )
            w.write_message(keys.kinematics_key(WARD, BED), kin, log_time_ns=t0 + int(tdev[0]))
            cols: dict[str, list] = {}
            for k in range(len(MUSCLES)):
                f = (k + 1) * 10 * (1 + np.sin(2 * np.pi * t / 3.0))
                for q, v in (
                    ("mt_length_m", np.full(batch, 0.3)),
                    ("moment_arm_m", np.full(batch, 0.02)),
                    ("force_n", f),
                    ("active_n", 0.8 * f),
                    ("passive_n", 0.2 * f),
                    ("fiber_length_m", np.full(batch, 0.1)),
                    ("fiber_velocity_m_s", 0.01 * np.cos(t + k)),
                    ("activation", np.full(batch, 0.3)),
                    ("active_power_w", 0.8 * f * 0.01),
                    ("passive_power_w", 0.2 * f * 0.01),
                    ("work_j", np.zeros(batch)),
                    ("fiber_length_change_m", 0.01 * np.sin(t + k)),
                ):
                    cols.setdefault(q, []).append(v)
            mus = batches.muscle_batch(
                header=_h(pb.MuscleBatch, b),
                samples=batches.Samples(1, seq, tdev, tdev + t0),
                muscle_names=MUSCLES,
                quantities={q: np.stack(v, axis=1) for q, v in cols.items()},
                solver_status=np.ones(batch, int),
                moment_residual_nm=np.zeros(batch),
                flags=np.zeros(batch, np.uint32),
            )
            w.write_message(keys.muscles_key(WARD, BED), mus, log_time_ns=t0 + int(tdev[0]) + 1)
        end = int(n_batches * batch / RATE * 1e9)
        for r in (1, 2):
            rep = pb.Summary(header=_h(pb.Summary, r - 1))
            rep.repetition.CopyFrom(
                pb.RepetitionSummary(
                    set_index=1,
                    rep_index=r,
                    t_start_device_ns=(r - 1) * 3 * 10**9,
                    t_end_device_ns=r * 3 * 10**9,
                    range_of_motion_rad=math.radians(80),
                    peak_concentric_omega_rad_s=math.radians(84 - 8 * r),
                    mean_concentric_omega_rad_s=math.radians(50),
                    velocity_loss_pct=0.0 if r == 1 else 9.5,
                    time_under_tension_s=2.9,
                    peak_rope_force_n=30.0,
                    concentric_duration_s=1.5,
                    eccentric_duration_s=1.4,
                    loads=[pb.LoadStats(name="rope", work_j=-3.12 * r)],
                )
            )
            w.write_message(keys.summary_key(WARD, BED), rep, log_time_ns=t0 + r * 3 * 10**9)
        st = pb.Summary(header=_h(pb.Summary, 2))
        st.set.CopyFrom(
            pb.SetSummary(
                set_index=1,
                t_start_device_ns=0,
                t_end_device_ns=end,
                repetitions=2,
                peak_omega_rad_s=math.radians(76),
                max_velocity_loss_pct=9.5,
            )
        )
        for name, (work, dl_mm, mean_f, max_f) in TABLE2.items():
            st.set.loads.add(
                name=name,
                work_j=work,
                max_length_change_m=dl_mm / 1e3,
                mean_force_n=mean_f,
                max_force_n=max_f,
                concentric_work_j=max(work, 0),
                eccentric_work_j=min(work, 0),
            )
        w.write_message(keys.summary_key(WARD, BED), st, log_time_ns=t0 + end + 1)
        gap = pb.Event(
            header=codec.make_header(pb.Event, ward=WARD, source="logger/x"),
            kind="gap",
            key=keys.raw_key(WARD, BED),
            first_seq=4,
            last_seq=6,
            text="3 messages lost for good",
        )
        w.write_message(keys.service_event_key(WARD, "logger", "x"), gap, log_time_ns=t0 + 5)
        for k, active in enumerate((True, False)):
            alarm = pb.Alarm(
                header=_h(pb.Alarm, k),
                condition="bed_offline",
                kind=pb.ALARM_KIND_TECHNICAL,
                priority=pb.ALARM_PRIORITY_HIGH,
                active=active,
                text="bed 3 offline" if active else "bed 3 back",
                since_ns=t0 + 2 * 10**9,
            )
            w.write_message(keys.alarm_key(WARD, BED), alarm, log_time_ns=t0 + (2 + k) * 10**9)
    return path


def test_report_holds_table2_reps_and_embedded_plots(tmp_path) -> None:
    rec = write_estimates(tmp_path / "s.mcap")
    out = tmp_path / "report.html"
    assert report.main([str(rec), "--out", str(out)]) == 0
    text = out.read_text()
    assert "<script" not in text and not re.search(r"""(src|href)=["']?(https?:|file:|//)""", text), (
        "the report must be self-contained"
    )
    # the session overview, then Fig. 11 (6 panels) and Fig. 12 (6 panels) of the one set
    assert len(re.findall(r"<svg ", text)) == 13
    assert "SIMULATED PATIENT" in text, "demo data must say so"
    assert "Bed 3, set 1: 2 repetitions" in text
    t2 = text[text.index('<table class="t2">') : text.index("</table>", text.index('<table class="t2">'))]
    cells = re.findall(r"<td>([^<]*)</td>", t2)
    # rope, TRClg, TRCm, TRClt, BICs, BICl, BRA, BRD: the paper's column order and values
    assert cells[:8] == ["-6.240", "0.000", "-0.105", "-0.502", "3.060", "2.020", "4.030", "0.308"]
    assert cells[8:16] == ["316.04", "31.61", "30.13", "31.34", "-55.08", "-52.99", "-34.89", "-78.10"]
    assert "<td>2</td><td>80.0</td><td>68.0</td><td>50.0</td><td>9.5</td>" in text, "rep 2 row in degrees"
    assert "gap on musclemon/w1/bed/3/raw: 3 messages lost for good" in text
    events = text[text.index("<h2>Alarms, gaps and replay marks</h2>") :]
    raised, cleared = events.index("alarm bed_offline raised: bed 3 offline"), events.index("bed_offline cleared")
    assert raised < cleared, "the session's alarms, in time order"
    assert "test-model" in text


def test_report_without_sets_shows_the_whole_recording(tmp_path) -> None:
    rec = tmp_path / "k.mcap"
    with RecordingWriter(rec) as w:
        kin = pb.KinematicsBatch(
            header=_h(pb.KinematicsBatch),
            seq=[0, 1],
            t_device_ns=[0, 10**7],
            t_host_ns=[1, 2],
            theta_rad=[0.1, 0.2],
            omega_rad_s=[0, 0],
            alpha_rad_s2=[0, 0],
            band_length_m=[0.9, 0.9],
            band_rate_m_s=[0, 0],
            rope_force_n=[1, 2],
            rope_power_w=[0, 0],
            flags=[0, 0],
        )
        w.write_message(keys.kinematics_key(WARD, BED), kin, log_time_ns=10**18)
    s = report.load_session([rec])
    text = report.render_html(s)
    assert "No repetition in this recording" in text and text.count("<svg ") == 1, "the overview only"


def test_report_bad_input(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as e:
        report.main([str(tmp_path / "none.mcap"), "--out", str(tmp_path / "r.html")])
    assert e.value.code == 2 and "none.mcap: no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.mcap"
    bad.write_text("not mcap")
    assert report.main([str(bad), "--out", str(tmp_path / "r.html")]) == 1
    assert "is not an MCAP file" in capsys.readouterr().err


def test_report_for_a_person_numbers_from_1_marks_incomplete_sets_and_defines_every_quantity(
    patient_sessions, tmp_path
) -> None:
    from musclemon.clinic.training import GLOSSARY

    from helpers.patient_sessions import NAME, PATIENT

    out = tmp_path / "r.html"
    assert report.main([str(patient_sessions.files[4]), "--out", str(out), "--tz", "UTC"]) == 0
    text = out.read_text()
    assert f"<h2>Bed 2: patient {PATIENT}</h2>" in text and f"<td>{PATIENT}</td>" in text
    assert NAME not in text and "Jane" not in text, "the setup's notes carry a name: it must not be shown"
    assert "set 0" not in text.lower() and "Bed 2, set 1: 4 repetitions" in text, "sets numbered from 1"
    reps = text[text.index('<table class="reps">') : text.index("</table>", text.index('<table class="reps">'))]
    assert [int(x) for x in re.findall(r"<tr><td>(\d+)</td>", reps)] == [1, 2, 3, 4], "repetitions from 1"
    assert "Bed 2, set 2: 2 repetitions" in text and "(INCOMPLETE: closed by the stop" in text, (
        "the set the stop cut short is marked"
    )
    sets = text[text.index('<table class="sets">') : text.index("</table>", text.index('<table class="sets">'))]
    assert sets.count('class="incomplete"') == 1 and "<b>INCOMPLETE</b>" in sets
    for term in GLOSSARY:
        assert f"<dt>{term}</dt>" in text.replace("&#x27;", "'"), f"glossary entry {term!r}"
    assert "J shortening" in text and "J lengthening" in text, "work with direction words"
    assert "F_A^m" not in text and "For researchers: the paper's Table 2" in text
    assert "2026-12-15 14:40" in text, "when, in the ward's time"


def test_report_says_when_the_setup_changed(patient_sessions, tmp_path) -> None:
    out = tmp_path / "r.html"
    assert report.main([str(patient_sessions.files[3]), "--out", str(out), "--tz", "UTC"]) == 0
    text = out.read_text()
    assert "The setup changed during this session (revisions 1, 2)" in text
    assert "the setup changed during the session: revision 2 (patient P-0042)" in text


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def _screenshot(html_path: Path, png: Path, width: int, height: int) -> np.ndarray:
    """A real headless Chromium's screenshot of a static page, as (height, width, 3) ints 0-255."""
    import matplotlib.image as mpimg

    exe = _chromium()
    if exe is None:
        pytest.skip("chromium is not installed (scripts/ensure_test_deps.py installs it during `make test`)")
    cmd = [
        exe,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-quic",
        "--no-first-run",
        "--hide-scrollbars",
        f"--user-data-dir={png.parent / (png.stem + '-profile')}",
        f"--window-size={width},{height}",
        f"--screenshot={png}",
        html_path.as_uri(),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    assert png.exists(), f"chromium wrote no screenshot (rc {proc.returncode}): {proc.stderr[-2000:]}"
    img = mpimg.imread(png)[..., :3]
    rgb = (img * 255).astype(int) if img.dtype != np.uint8 else img.astype(int)
    assert rgb.shape[:2] == (height, width), f"viewport {rgb.shape}"
    return rgb


def _mask(rgb: np.ndarray, color: str, tol: int = 30) -> np.ndarray:
    c = np.array([int(color[i : i + 2], 16) for i in (1, 3, 5)])
    return np.abs(rgb - c).sum(axis=2) < tol


def _keep_figure(png: Path, name: str) -> None:
    """With MUSCLEMON_UPDATE_FIGURES=1 the screenshot becomes the docs' figure (docs/therapist-guide.md)."""
    if os.environ.get("MUSCLEMON_UPDATE_FIGURES") == "1":
        shutil.copyfile(png, REPO / "docs" / "figures" / name)


@pytest.mark.browser
def test_report_renders_in_headless_chromium(tmp_path) -> None:
    rec = write_estimates(tmp_path / "s.mcap")
    html_path = tmp_path / "report.html"
    assert report.main([str(rec), "--out", str(html_path)]) == 0
    rgb = _screenshot(html_path, tmp_path / "shot.png", 1000, 2400)
    h, w, _ = rgb.shape
    assert _mask(rgb, "#ffd400").sum() > 5000, "the yellow 'simulated patient' banner must be on screen"
    theta = int(_mask(rgb, report.THETA_COLOR).sum())
    assert theta > 300, f"the elbow angle of the overview and Fig. 11 must be drawn ({theta} pixels of its colour)"
    assert _mask(rgb, "#ff7f0e", 40).sum() > 100, "BRA (and the flexor power) must be drawn"
    assert _mask(rgb, "#ffffff", 3).sum() < 0.97 * h * w, "the page must not be blank"


@pytest.mark.browser
def test_report_and_progress_pages_plot_the_patient_in_chromium(patient_sessions, tmp_path) -> None:
    from musclemon.clinic import progress
    from musclemon.clinic.report_sections import INCOMPLETE_SHADE

    from helpers.patient_sessions import PATIENT

    rep = tmp_path / "report.html"
    assert report.main([str(patient_sessions.files[4]), "--out", str(rep), "--tz", "UTC"]) == 0
    png = tmp_path / "report.png"
    rgb = _screenshot(rep, png, 1150, 1500)
    # the overview: the elbow angle drawn, the incomplete second set shaded orange behind it
    theta = _mask(rgb, report.THETA_COLOR)
    assert theta.sum() > 800, f"elbow angle pixels: {theta.sum()}"
    shade = _mask(rgb, INCOMPLETE_SHADE, 12)
    assert shade.sum() > 2000, f"the incomplete set's shading: {shade.sum()} pixels"
    rows = np.flatnonzero(shade.any(axis=1))
    cols = np.flatnonzero(shade[rows[0]])
    in_band = theta[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1].sum()
    assert in_band > 50, "the angle curve runs through the incomplete set's band"
    _keep_figure(png, "therapist-report.png")

    page = tmp_path / "progress.html"
    assert progress.main(["--patient", PATIENT, str(patient_sessions.folder), "--out", str(page), "--tz", "UTC"]) == 0
    png = tmp_path / "progress.png"
    rgb = _screenshot(page, png, 1150, 1500)
    fatigue = _mask(rgb, progress.TREND_COLORS["fatigue"], 20)
    assert fatigue.sum() > 300, f"the fatigue index trend: {fatigue.sum()} pixels"
    ys, xs = np.nonzero(fatigue)
    top_x = xs[np.argmin(ys)]
    mid = (xs.min() + xs.max()) / 2
    assert abs(top_x - mid) < 0.1 * (xs.max() - xs.min()), (
        f"the fatigue index peaks at session 3 of 5, the middle of the chart (peak at x={top_x}, middle {mid})"
    )
    left, right = ys[xs < xs.min() + 15].min(), ys[xs > xs.max() - 15].min()
    assert abs(int(left) - int(right)) < 25, "sessions 1 and 5 are equally fresh"
    assert ys.min() < left - 40, "session 3 is drawn well above sessions 1 and 5"
    _keep_figure(png, "therapist-progress.png")


def test_the_therapist_guide_explains_every_glossary_entry() -> None:
    from musclemon.clinic.training import GLOSSARY

    guide = (REPO / "docs" / "therapist-guide.md").read_text().lower()
    missing = [t for t in GLOSSARY if f"**{t.lower()}**" not in guide]
    assert not missing, f"docs/therapist-guide.md does not explain {missing}"
    for fig in ("figures/therapist-report.png", "figures/therapist-progress.png"):
        assert fig in guide and (REPO / "docs" / fig).is_file(), fig


@pytest.mark.slow
def test_bench_report_times_a_small_session(capsys) -> None:
    from musclemon.bench import cli as bench
    from musclemon.bench import report as bench_report

    assert "report" in bench.BENCHES
    assert bench_report.main(["--runs", "1", "--size", "1x40", "--policies", "recompute"]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("| 1 beds"))
    assert "recompute" in row, "the default policy's recording: its estimates recomputed by the report"
    cells = [c.strip() for c in row.strip("|").split("|")]
    mcap_mb, wall_s, cpu_s, html_mb = (float(c) for c in cells[1:5])
    assert 0.05 < mcap_mb < 10 and 0 < cpu_s < 60 and wall_s > 0 and 0.01 < html_mb < 2, row
    with pytest.raises(SystemExit):
        bench_report.main(["--size", "three"])
    with pytest.raises(SystemExit):
        bench_report.main(["--policies", "some"])
