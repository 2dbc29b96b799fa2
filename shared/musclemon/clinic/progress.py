"""``musclemon progress --patient ID FILES_OR_FOLDERS --out progress.html [--csv progress.csv]``: one
patient's training across sessions.

Reads every recording given (folders: their ``*.mcap`` files, also in sub-folders), joins rotated files
of one session (a file's ``previous_file`` metadata names the one before), and takes from each bed of
each recording the sets whose setup names the patient (``patient.id``). A *session* is one bed of one
chain of recordings. Per session: sets and repetitions, mean range of motion, peak concentric velocity,
each set's velocity loss, peak and mean band force, the work of the flexors and extensors (shortening
and lengthening, summed over the sets) and the fatigue index (:func:`musclemon.clinic.training.fatigue_index_pct`).
The page draws each as a trend over the sessions; the CSV holds the same table, one row per session.

Recordings of other patients (or without a patient id) are left out and counted on the page; a session
whose setup changed during it says so. Decisions: docs/adr/0093-progress-across-sessions.md.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from dataclasses import dataclass, field
from datetime import tzinfo
from pathlib import Path

import numpy as np

from musclemon.bedsetup import PATIENT_ID_RE
from musclemon.clinic import svgplot
from musclemon.clinic.htmlpage import NA, esc, fmt, local_time, page, table
from musclemon.clinic.report import zone
from musclemon.clinic.session_data import load_session
from musclemon.clinic.training import GLOSSARY, SetView, fatigue_index_pct, set_views
from musclemon.errors import MusclemonError
from musclemon.recording import METADATA_NAME, read_metadata
from musclemon.recording.reader import SchemaVersionError

_DEG = 180.0 / math.pi

COLUMNS: tuple[tuple[str, str], ...] = (
    ("session", "session"),
    ("start_local", "date and time (ward time)"),
    ("bed", "bed"),
    ("recordings", "recordings"),
    ("sets", "sets"),
    ("complete_sets", "complete sets"),
    ("repetitions", "repetitions"),
    ("range_of_motion_deg", "mean range of motion (deg)"),
    ("peak_velocity_deg_s", "peak concentric velocity (deg/s)"),
    ("velocity_loss_per_set_pct", "velocity loss per set, last repetition (%)"),
    ("peak_band_force_n", "peak band force (N)"),
    ("mean_band_force_n", "mean band force (N)"),
    ("flexor_shortening_work_j", "flexors' work shortening (J)"),
    ("flexor_lengthening_work_j", "flexors' work lengthening (J)"),
    ("extensor_shortening_work_j", "extensors' work shortening (J)"),
    ("extensor_lengthening_work_j", "extensors' work lengthening (J)"),
    ("fatigue_index_pct", "fatigue index (%)"),
    ("notes", "notes"),
)
"""(CSV column, page heading) of the progress table, in order."""


@dataclass
class SessionRow:
    """One session of the patient: the progress table's row."""

    start_ns: int
    bed: str
    recordings: list[str]
    sets: list[SetView]
    notes: list[str] = field(default_factory=list)

    @property
    def reps(self) -> list:
        return [r for v in self.sets for r in v.reps]

    def values(self) -> dict[str, float | str | list[float]]:
        reps = self.reps
        work = {"flexors": [0.0, 0.0], "extensors": [0.0, 0.0]}  # shortening, lengthening (magnitudes, J)
        for v in self.sets:
            for g, pw in v.work().items():
                for j in (pw.concentric_j, pw.eccentric_j):
                    if math.isfinite(j):
                        work[g][0 if j > 0 else 1] += abs(j)
        return {
            "bed": self.bed,
            "recordings": " ".join(self.recordings),
            "sets": len(self.sets),
            "complete_sets": sum(1 for v in self.sets if not v.incomplete),
            "repetitions": len(reps),
            "range_of_motion_deg": float(np.mean([r.range_of_motion_rad for r in reps])) * _DEG if reps else math.nan,
            "peak_velocity_deg_s": max((r.peak_concentric_omega_rad_s * _DEG for r in reps), default=math.nan),
            "velocity_loss_per_set_pct": [v.last_velocity_loss_pct for v in self.sets],
            "peak_band_force_n": max((r.peak_rope_force_n for r in reps), default=math.nan),
            "mean_band_force_n": float(np.mean([r.mean_rope_force_n for r in reps])) if reps else math.nan,
            "flexor_shortening_work_j": work["flexors"][0],
            "flexor_lengthening_work_j": work["flexors"][1],
            "extensor_shortening_work_j": work["extensors"][0],
            "extensor_lengthening_work_j": work["extensors"][1],
            "fatigue_index_pct": fatigue_index_pct(self.sets),
            "notes": "; ".join(self.notes),
        }


@dataclass
class Progress:
    patient: str
    sessions: list[SessionRow]
    other_patients: dict[str, int] = field(default_factory=dict)  # id ("" = none) -> bed-recordings left out
    unreadable: list[str] = field(default_factory=list)


def recording_files(paths: list[Path]) -> list[Path]:
    """The ``*.mcap`` files of ``paths`` (files as given, folders searched), each once, sorted by name."""
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            out += sorted(p.rglob("*.mcap"))
        elif p.is_file():
            out.append(p)
        else:
            raise MusclemonError(f"{p}: no such file or folder")
    seen: set[Path] = set()
    uniq = []
    for f in out:
        r = f.resolve()
        if r not in seen:
            seen.add(r)
            uniq.append(f)
    return sorted(uniq, key=lambda f: f.name)


def chains(files: list[Path]) -> list[list[Path]]:
    """Rotated files of one session joined: a file whose ``previous_file`` metadata names a file given
    here follows it."""
    by_name = {f.name: f for f in files}
    prev: dict[Path, Path] = {}
    for f in files:
        meta = next((d for n, d in read_metadata(f) if n == METADATA_NAME), {})
        p = by_name.get(meta.get("previous_file", ""))
        if p is not None and p != f:
            prev[f] = p
    nxt = {p: f for f, p in prev.items()}
    out = []
    for f in files:
        if f in prev:
            continue
        chain = [f]
        while chain[-1] in nxt and nxt[chain[-1]] not in chain:
            chain.append(nxt[chain[-1]])
        out.append(chain)
    return out


def collect(patient: str, files: list[Path]) -> Progress:
    """The patient's sessions in ``files`` (time order), and what was left out."""
    prog = Progress(patient, [])
    for chain in chains(files):
        try:
            s = load_session(chain, series=False)
        except SchemaVersionError:
            raise
        except MusclemonError as exc:
            prog.unreadable.append(f"{', '.join(f.name for f in chain)}: {exc}")
            continue
        for bed_id, bed in sorted(s.beds.items()):
            views = set_views(bed.sets, bed.reps, bed.kin_t_ns)
            mine = [v for v in views if bed.patient_at(v.t_start_device_ns) == patient]
            for pid in {bed.patient_at(v.t_start_device_ns) for v in views} - {patient}:
                prog.other_patients[pid] = prog.other_patients.get(pid, 0) + 1
            if not views and patient not in bed.patient_ids:
                for pid in bed.patient_ids or [""]:
                    prog.other_patients[pid] = prog.other_patients.get(pid, 0) + 1
            if not mine:
                continue
            start = bed.host_time_ns(mine[0].t_start_device_ns) or s.start_ns or 0
            row = SessionRow(start, bed_id, [f.name for f in chain], mine)
            if bed.setup_changed:
                others = [p for p in bed.patient_ids if p != patient]
                who = f" (also patient {', '.join(o or 'without id' for o in others)})" if others else ""
                row.notes.append(f"the setup changed during this session{who}")
            n_inc = sum(1 for v in mine if v.incomplete)
            if n_inc:
                row.notes.append(f"{n_inc} incomplete set(s)")
            prog.sessions.append(row)
    prog.sessions.sort(key=lambda r: r.start_ns)
    return prog


def table_rows(prog: Progress, tz: tzinfo | None) -> list[dict[str, str]]:
    """The progress table as text cells, keyed by :data:`COLUMNS` (the CSV and the page show the same)."""
    out = []
    for i, row in enumerate(prog.sessions):
        v = row.values()
        cells: dict[str, str] = {"session": str(i + 1), "start_local": local_time(row.start_ns, tz)}
        for key, _ in COLUMNS[2:]:
            x = v[key]
            if isinstance(x, list):
                cells[key] = " ".join(fmt(y) for y in x)
            elif isinstance(x, float):
                cells[key] = fmt(x, 2 if key.endswith("_j") else 1)
            else:
                cells[key] = str(x)
        out.append(cells)
    return out


def write_csv(path: Path, rows: list[dict[str, str]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow([k for k, _ in COLUMNS])
        for r in rows:
            w.writerow(["" if r[k] == NA else r[k] for k, _ in COLUMNS])


# ---- the page -----------------------------------------------------------------------------------------

TREND_COLORS = {
    "repetitions": "#1f77b4",
    "sets": "#2ca02c",
    "rom": "#9467bd",
    "velocity": "#d62728",
    "loss": "#ff7f0e",
    "force": "#2ca02c",
    "force_mean": "#98df8a",
    "flexors": "#ff7f0e",
    "flexors_len": "#ffbb78",
    "extensors": "#17becf",
    "extensors_len": "#9edae5",
    "fatigue": "#8c564b",
}


def _trend(label: str, x: np.ndarray, ticks: list[tuple[float, str]], lines: list[tuple[list[float], str, str]]) -> str:
    return svgplot.render(
        svgplot.Chart(
            y_label=label,
            x_label="session",
            x_ticks=ticks,
            lines=[
                svgplot.Line(x, np.asarray(y, float), color, name, width=2, markers=True) for y, color, name in lines
            ],
            height=170,
            y_include=(0.0,),
        )
    )


def trends(prog: Progress, tz: tzinfo | None) -> str:
    vals = [r.values() for r in prog.sessions]
    x = np.arange(1, len(vals) + 1, dtype=float)
    ticks = [
        (float(i + 1), f"{i + 1}: {local_time(r.start_ns, tz, date=True)[:10]}") for i, r in enumerate(prog.sessions)
    ]
    if len(ticks) > 8:  # keep the labels apart: numbers only
        ticks = [(float(i + 1), str(i + 1)) for i in range(len(vals))]
    col = TREND_COLORS

    def series(key: str) -> list[float]:
        return [float(v[key]) for v in vals]

    loss_x, loss_y = [], []
    for i, v in enumerate(vals):
        for y in v["velocity_loss_per_set_pct"]:
            loss_x.append(i + 1.0)
            loss_y.append(y)
    loss_chart = svgplot.render(
        svgplot.Chart(
            y_label="velocity loss of each set, last repetition (%): dots; the session's mean: line",
            x_label="session",
            x_ticks=ticks,
            lines=[
                svgplot.Line(np.asarray(loss_x), np.asarray(loss_y), col["loss"], "each set", width=0, markers=True),
                svgplot.Line(
                    x,
                    np.asarray([np.nanmean(v["velocity_loss_per_set_pct"] or [math.nan]) for v in vals]),
                    "#7f3f00",
                    "mean",
                    width=2,
                ),
            ],
            height=170,
            y_include=(0.0,),
        )
    )
    charts = [
        _trend(
            "repetitions and sets per session",
            x,
            ticks,
            [(series("repetitions"), col["repetitions"], "repetitions"), (series("sets"), col["sets"], "sets")],
        ),
        _trend("mean range of motion (deg)", x, ticks, [(series("range_of_motion_deg"), col["rom"], "")]),
        _trend("peak concentric velocity (deg/s)", x, ticks, [(series("peak_velocity_deg_s"), col["velocity"], "")]),
        loss_chart,
        _trend(
            "band force (N)",
            x,
            ticks,
            [
                (series("peak_band_force_n"), col["force"], "peak"),
                (series("mean_band_force_n"), col["force_mean"], "mean"),
            ],
        ),
        _trend(
            "work per muscle group (J)",
            x,
            ticks,
            [
                (series("flexor_shortening_work_j"), col["flexors"], "flexors shortening"),
                (series("flexor_lengthening_work_j"), col["flexors_len"], "flexors lengthening"),
                (series("extensor_shortening_work_j"), col["extensors"], "extensors shortening"),
                (series("extensor_lengthening_work_j"), col["extensors_len"], "extensors lengthening"),
            ],
        ),
        _trend("fatigue index (%)", x, ticks, [(series("fatigue_index_pct"), col["fatigue"], "")]),
    ]
    return '<h2>Trends</h2><div class="fig progress">' + "".join(charts) + "</div>"


def render_html(prog: Progress, tz: tzinfo | None) -> str:
    body = [f"<h1>Training progress: patient {esc(prog.patient)}</h1>"]
    n = len(prog.sessions)
    body.append(f"<p>{n} session(s) of patient {esc(prog.patient)}.</p>")
    if prog.other_patients:
        parts = [
            f"{k} bed recording(s) of patient {esc(pid)}" if pid else f"{k} bed recording(s) without a patient id"
            for pid, k in sorted(prog.other_patients.items())
        ]
        total = sum(prog.other_patients.values())
        body.append(f'<p class="note">Left out: {total} bed recording(s) of other patients ({"; ".join(parts)}).</p>')
    for u in prog.unreadable:
        body.append(f'<p class="warn">Not read: {esc(u)}</p>')
    changed = [i + 1 for i, r in enumerate(prog.sessions) if any("setup changed" in x for x in r.notes)]
    if changed:
        body.append(
            f'<p class="warn">The setup changed during session(s) {", ".join(map(str, changed))}: '
            "their numbers may mix two setups (see the notes).</p>"
        )
    if n:
        body.append(trends(prog, tz))
        rows = table_rows(prog, tz)
        body.append(
            table(
                [esc(h) for _, h in COLUMNS],
                [[esc(r[k]) for k, _ in COLUMNS] for r in rows],
                cls="progress",
                caption="Sessions (the same table as the CSV)",
            )
        )
    else:
        body.append("<p>No session of this patient in these recordings.</p>")
    keep = (
        "Set",
        "Repetition",
        "Incomplete set",
        "Range of motion",
        "Peak concentric velocity",
        "Velocity loss",
        "Band force",
        "Work of a muscle group",
        "Flexors / extensors",
        "Fatigue index",
    )
    items = "".join(f"<dt>{esc(k)}</dt><dd>{esc(GLOSSARY[k])}</dd>" for k in keep)
    body.append(f'<h2>Glossary</h2><dl class="gloss">{items}</dl>')
    return page(f"musclemon progress, patient {prog.patient}", body)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon progress",
        description="One patient's training over many recordings: trends per session (HTML) and the same table (CSV).",
    )
    p.add_argument("paths", nargs="+", metavar="FILE_OR_FOLDER", help="recordings (.mcap) or folders of them")
    p.add_argument("--patient", required=True, metavar="ID", help="the pseudonymous patient id (patient.id)")
    p.add_argument("--out", required=True, metavar="progress.html", help="the HTML page to write")
    p.add_argument("--csv", default=None, metavar="progress.csv", help="also write the table as CSV")
    p.add_argument("--tz", default=None, metavar="ZONE", help="the ward's time zone (default: this machine's)")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not PATIENT_ID_RE.match(args.patient):
        parser.error(f"--patient {args.patient!r} is not a patient id (letters, digits, '.', '_', '-'; no spaces)")
    try:
        tz = zone(args.tz)
        files = recording_files([Path(p) for p in args.paths])
    except MusclemonError as exc:
        parser.error(str(exc))
    if not files:
        parser.error(f"no .mcap recording in {', '.join(args.paths)}")
    try:
        prog = collect(args.patient, files)
        text = render_html(prog, tz)
        rows = table_rows(prog, tz)
    except SchemaVersionError as exc:
        print(f"musclemon progress: {exc}", file=sys.stderr)
        return 2
    except MusclemonError as exc:
        print(f"musclemon progress: {exc}", file=sys.stderr)
        return 1
    try:
        Path(args.out).write_text(text, encoding="utf-8")
        if args.csv:
            write_csv(Path(args.csv), rows)
    except OSError as exc:
        print(f"musclemon progress: cannot write {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    left = sum(prog.other_patients.values())
    print(
        f"progress: patient {args.patient}, {len(prog.sessions)} session(s) from {len(files)} recording(s); "
        f"{left} bed recording(s) of other patients left out -> {args.out}" + (f", {args.csv}" if args.csv else "")
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
