"""``musclemon report FILE.mcap... --out report.html``: the session report a physiotherapist reads.

Per bed and per set: the Table 2 summary of the paper (work, maximal length change, mean and maximal
force of the band and of each muscle, with the paper's sign convention: elongation along the rope
or muscle path positive), the per-repetition table (range of motion, peak and mean concentric ω,
velocity loss, time under tension, work), and plots like the paper's Figs. 11 and 12 (θ, ω, rope
force, band length rate, rope power, flexor and extensor power; active and passive fibre forces,
fibre velocities, active and passive fibre powers, fibre length changes) over the set's time.

One self-contained HTML file: inline CSS, PNG images embedded as data URIs (matplotlib, Agg), no
script and no external resource, so it opens anywhere and can be archived with the recording.
Recordings of replayed, simulated or test data carry a banner saying so (header.mode).

Reference: "Integrated System for Monitoring Muscular States during Elbow Flexor Resistance Training
in Bedridden Patients" (2019), Figs. 11-12 and Table 2 (the text is in shared/paper/).
"""

from __future__ import annotations

import argparse
import base64
import html
import io
import sys
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from musclemon import keys
from musclemon.errors import DecodeError, KeyParseError, MusclemonError
from musclemon.messages import musclemon_pb2 as pb
from musclemon.messages.batches import muscle_arrays
from musclemon.recording import METADATA_NAME, SETUP_METADATA_PREFIX, read_metadata
from musclemon.recording.estimates import read_with_estimates
from musclemon.recording.reader import SchemaVersionError, unique
from musclemon.tools import report_cues

TABLE2_ORDER = ("rope", "TRClg", "TRCm", "TRClt", "BICs", "BICl", "BRA", "BRD")
EXTENSORS = ("TRClg", "TRClt", "TRCm")
FLEXORS = ("BICs", "BICl", "BRA", "BRD")
MUSCLE_COLORS = {
    "TRClg": "#1f77b4",
    "TRClt": "#17becf",
    "TRCm": "#9467bd",
    "BICs": "#2ca02c",
    "BICl": "#bcbd22",
    "BRA": "#ff7f0e",
    "BRD": "#8c564b",
}
THETA_COLOR = "#d62728"  # θ in Fig. 11; the browser test looks for it
_DEG = 180.0 / np.pi
_MODE_BANNER = {
    pb.GENERATION_MODE_REPLAY: "REPLAYED DATA: a recording published again, not a live patient",
    pb.GENERATION_MODE_DEMO: "SIMULATED PATIENT (demo): not a real patient",
    pb.GENERATION_MODE_TEST: "TEST DATA: not a real patient",
}

_REPORT_MUSCLE_FIELDS = {
    "active": "active_n",
    "passive": "passive_n",
    "velocity": "fiber_velocity_m_s",
    "active_power": "active_power_w",
    "passive_power": "passive_power_w",
    "length_change": "fiber_length_change_m",
}
"""The report's per-muscle columns and the MuscleBatch fields they come from."""


@dataclass
class _Series:
    t_ns: list[np.ndarray] = field(default_factory=list)
    cols: dict[str, list[np.ndarray]] = field(default_factory=dict)

    def add(self, t_ns, **cols) -> None:
        self.t_ns.append(np.asarray(t_ns, dtype=np.int64))
        for k, v in cols.items():
            self.cols.setdefault(k, []).append(np.asarray(v, dtype=float))

    def arrays(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        if not self.t_ns:
            return np.zeros(0, np.int64), {}
        t = np.concatenate(self.t_ns)
        order = np.argsort(t, kind="stable")
        return t[order], {k: np.concatenate(v)[order] for k, v in self.cols.items()}


@dataclass
class BedData:
    bed: str
    kin: _Series = field(default_factory=_Series)
    muscles: dict[str, _Series] = field(default_factory=dict)
    reps: list[pb.RepetitionSummary] = field(default_factory=list)
    sets: list[pb.SetSummary] = field(default_factory=list)
    setup_sha: str = ""
    modes: set[int] = field(default_factory=set)


@dataclass
class Session:
    files: list[Path]
    ward: str = ""
    beds: dict[str, BedData] = field(default_factory=dict)
    events: list[pb.Event] = field(default_factory=list)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    start_ns: int | None = None
    end_ns: int | None = None
    decode_errors: int = 0


def load_session(files: list[Path]) -> Session:
    """Everything the report shows, from one or several recordings (merged by time)."""
    s = Session(files=files)
    for f in files:
        s.metadata += read_metadata(f)
    for name, data in s.metadata:
        if name == METADATA_NAME and data.get("ward"):
            s.ward = s.ward or data["ward"]
    for m in unique(read_with_estimates(files)):
        try:
            p = keys.parse_key(m.topic)
        except KeyParseError:
            continue
        s.start_ns = m.log_time_ns if s.start_ns is None else min(s.start_ns, m.log_time_ns)
        s.end_ns = m.log_time_ns if s.end_ns is None else max(s.end_ns, m.log_time_ns)
        if p.kind == "service_event":
            try:
                s.events.append(m.decode())
            except DecodeError:
                s.decode_errors += 1
            continue
        if p.kind != "stream" or p.stream not in (
            keys.Stream.KINEMATICS,
            keys.Stream.MUSCLES,
            keys.Stream.SUMMARY,
            keys.Stream.SETUP,
        ):
            continue
        s.ward = s.ward or p.ward
        bed = s.beds.setdefault(p.bed, BedData(p.bed))
        try:
            msg = m.decode()
        except DecodeError:
            s.decode_errors += 1
            continue
        bed.modes.add(int(msg.header.mode))
        if p.stream == keys.Stream.KINEMATICS:
            bed.kin.add(
                msg.t_device_ns,
                theta=msg.theta_rad,
                omega=msg.omega_rad_s,
                force=msg.rope_force_n,
                band_rate=msg.band_rate_m_s,
                power=msg.rope_power_w,
            )
        elif p.stream == keys.Stream.MUSCLES:
            arrays = muscle_arrays(msg, tuple(_REPORT_MUSCLE_FIELDS.values()))
            for j, name in enumerate(msg.muscle_names):
                cols = {col: arrays[q][:, j] for col, q in _REPORT_MUSCLE_FIELDS.items()}
                bed.muscles.setdefault(name, _Series()).add(msg.t_device_ns, **cols)
        elif p.stream == keys.Stream.SUMMARY:
            kind = msg.WhichOneof("kind")
            if kind == "repetition":
                bed.reps.append(msg.repetition)
            elif kind == "set":
                bed.sets.append(msg.set)
        elif p.stream == keys.Stream.SETUP:
            bed.setup_sha = msg.sha256
    for name, data in s.metadata:
        if name.startswith(SETUP_METADATA_PREFIX):
            b = name[len(SETUP_METADATA_PREFIX) :]
            if b in s.beds and not s.beds[b].setup_sha:
                s.beds[b].setup_sha = data.get("sha256", "")
    return s


# ---- plots --------------------------------------------------------------------------------------


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _window(t_ns: np.ndarray, t0: int | None, t1: int | None) -> np.ndarray:
    if t0 is None or t1 is None or t1 <= t0:
        return np.ones(len(t_ns), dtype=bool)
    return (t_ns >= t0) & (t_ns <= t1)


def fig11(bed: BedData, t0: int | None, t1: int | None) -> str | None:
    """Body-level stimuli (Fig. 11): θ, ω, |F_rope|, dL_rope, rope power, flexor and extensor power."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, k = bed.kin.arrays()
    if len(t) == 0:
        return None
    sel = _window(t, t0, t1)
    ts = (t[sel] - t[sel][0]) / 1e9 if sel.any() else t[sel] / 1e9
    fig, ax = plt.subplots(6, 1, figsize=(9, 11), sharex=True)
    ax[0].plot(ts, k["theta"][sel] * _DEG, color=THETA_COLOR, lw=2)
    ax[0].set_ylabel("θ (deg)")
    ax[1].plot(ts, k["omega"][sel] * _DEG, color="#1f77b4")
    ax[1].set_ylabel("ω (deg/s)")
    ax[2].plot(ts, k["force"][sel], color="#2ca02c")
    ax[2].set_ylabel("|F_rope| (N)")
    ax[3].plot(ts, k["band_rate"][sel] * 1e3, color="#9467bd")
    ax[3].set_ylabel("dL_rope (mm/s)")
    ax[4].plot(ts, k["power"][sel], color="#8c564b")
    ax[4].set_ylabel("rope power (W)")
    for group, names, color in (("flexor", FLEXORS, "#ff7f0e"), ("extensor", EXTENSORS, "#17becf")):
        total = None
        for name in names:
            if name not in bed.muscles:
                continue
            tm, m = bed.muscles[name].arrays()
            p = np.interp(t[sel], tm, m["active_power"] + m["passive_power"]) if len(tm) else None
            if p is not None:
                total = p if total is None else total + p
        if total is not None:
            ax[5].plot(ts, total, color=color, label=group)
    ax[5].set_ylabel("muscle power (W)")
    if ax[5].get_legend_handles_labels()[0]:
        ax[5].legend(loc="upper right", fontsize=8)
    ax[5].set_xlabel("time in the set (s)")
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(f"Bed {bed.bed}: body-level stimuli (as Fig. 11)")
    fig.tight_layout()
    return _png(fig)


def fig12(bed: BedData, t0: int | None, t1: int | None) -> str | None:
    """Muscle-level stimuli (Fig. 12): F_A^m, F_P^m, v^m, P_A^m, P_P^m and fibre length change."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not bed.muscles:
        return None
    rows = (
        ("active", "F_A^m (N)", 1.0),
        ("passive", "F_P^m (N)", 1.0),
        ("velocity", "v^m (mm/s)", 1e3),
        ("active_power", "P_A^m (W)", 1.0),
        ("passive_power", "P_P^m (W)", 1.0),
        ("length_change", "Δl^m (mm)", 1e3),
    )
    fig, ax = plt.subplots(len(rows), 1, figsize=(9, 11), sharex=True)
    tmin = None
    for name in (*EXTENSORS, *FLEXORS):
        if name not in bed.muscles:
            continue
        t, m = bed.muscles[name].arrays()
        sel = _window(t, t0, t1)
        if not sel.any():
            continue
        tmin = t[sel][0] if tmin is None else min(tmin, t[sel][0])
        ts = (t[sel] - tmin) / 1e9
        for a, (col, _, scale) in zip(ax, rows, strict=True):
            a.plot(ts, m[col][sel] * scale, color=MUSCLE_COLORS.get(name, "#333333"), label=name, lw=1.2)
    for a, (_, label, _) in zip(ax, rows, strict=True):
        a.set_ylabel(label)
        a.grid(alpha=0.3)
    ax[0].legend(loc="upper right", fontsize=7, ncol=4)
    ax[-1].set_xlabel("time in the set (s)")
    fig.suptitle(f"Bed {bed.bed}: muscle-level stimuli (as Fig. 12)")
    fig.tight_layout()
    return _png(fig)


# ---- tables -------------------------------------------------------------------------------------


def _fmt(x: float, digits: int = 2) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def table2_html(st: pb.SetSummary) -> str:
    loads = {ld.name: ld for ld in st.loads}
    names = [n for n in TABLE2_ORDER if n in loads] + [n for n in loads if n not in TABLE2_ORDER]
    head = "".join(f"<th>{html.escape('F_rope' if n == 'rope' else n)}</th>" for n in names)
    rows = (
        ("Work (J)", lambda ld: _fmt(ld.work_j, 3)),
        ("Maximal change (mm)", lambda ld: _fmt(ld.max_length_change_m * 1e3, 2)),
        ("Average force (N)", lambda ld: _fmt(ld.mean_force_n, 2)),
        ("Maximal force (N)", lambda ld: _fmt(ld.max_force_n, 2)),
        ("Concentric work (J)", lambda ld: _fmt(ld.concentric_work_j, 3)),
        ("Eccentric work (J)", lambda ld: _fmt(ld.eccentric_work_j, 3)),
    )
    body = "".join(
        f"<tr><th>{label}</th>" + "".join(f"<td>{fn(loads[n])}</td>" for n in names) + "</tr>" for label, fn in rows
    )
    return (
        '<table class="t2"><caption>Table 2: work, maximal length change, average and maximal force '
        "(elongation along the rope or muscle path positive)</caption>"
        f"<tr><th></th>{head}</tr>{body}</table>"
    )


def reps_html(reps: list[pb.RepetitionSummary]) -> str:
    head = (
        "<tr><th>rep</th><th>range of motion (deg)</th><th>peak concentric ω (deg/s)</th>"
        "<th>mean concentric ω (deg/s)</th><th>velocity loss (%)</th><th>time under tension (s)</th>"
        "<th>concentric / eccentric (s)</th><th>peak rope force (N)</th><th>rope work (J)</th></tr>"
    )
    rows = []
    for r in sorted(reps, key=lambda r: r.rep_index):
        rope = next((ld for ld in r.loads if ld.name == "rope"), None)
        rows.append(
            f"<tr><td>{r.rep_index}</td><td>{_fmt(r.range_of_motion_rad * _DEG, 1)}</td>"
            f"<td>{_fmt(r.peak_concentric_omega_rad_s * _DEG, 1)}</td>"
            f"<td>{_fmt(r.mean_concentric_omega_rad_s * _DEG, 1)}</td><td>{_fmt(r.velocity_loss_pct, 1)}</td>"
            f"<td>{_fmt(r.time_under_tension_s, 2)}</td>"
            f"<td>{_fmt(r.concentric_duration_s, 2)} / {_fmt(r.eccentric_duration_s, 2)}</td>"
            f"<td>{_fmt(r.peak_rope_force_n, 1)}</td><td>{_fmt(rope.work_j if rope else float('nan'), 3)}</td></tr>"
        )
    return f'<table class="reps"><caption>Repetitions</caption>{head}{"".join(rows)}</table>'


# ---- the page -----------------------------------------------------------------------------------

_CSS = """
body{font-family:DejaVu Sans,Arial,sans-serif;margin:24px;color:#222;background:#fff}
h1{font-size:22px} h2{font-size:19px;border-bottom:2px solid #444;margin-top:32px} h3{font-size:16px}
table{border-collapse:collapse;margin:12px 0;font-size:13px} caption{text-align:left;font-weight:bold;margin:4px 0}
td,th{border:1px solid #aaa;padding:3px 8px;text-align:right} th{background:#eee}
.banner{background:#ffd400;color:#000;font-weight:bold;padding:10px;border:3px solid #000;margin:8px 0}
.meta td,.meta th{text-align:left} .warn{color:#a00} img{max-width:100%;display:block;margin:8px 0}
"""


def _utc(ns: int | None) -> str:
    if ns is None:
        return "–"
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def render_html(s: Session) -> str:
    esc = html.escape
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>musclemon session report, ward {esc(s.ward)}</title><style>{_CSS}</style></head><body>",
        f"<h1>Training session report: ward {esc(s.ward or '?')}</h1>",
    ]
    modes = set().union(*(b.modes for b in s.beds.values())) if s.beds else set()
    for mode, text in _MODE_BANNER.items():
        if mode in modes:
            parts.append(f'<div class="banner">{esc(text)}</div>')
    meta = next((d for n, d in s.metadata if n == METADATA_NAME), {})
    parts.append('<table class="meta">')
    for label, value in (
        ("recordings", ", ".join(f.name for f in s.files)),
        ("from", _utc(s.start_ns)),
        ("to", _utc(s.end_ns)),
        ("software version", meta.get("software_version", "–")),
        ("model version", meta.get("model_version", "–")),
        ("beds", ", ".join(sorted(s.beds)) or "none"),
    ):
        parts.append(f"<tr><th>{esc(label)}</th><td>{esc(value)}</td></tr>")
    parts.append("</table>")
    quality = [e for e in s.events if e.kind in ("gap", "miss", "dropped", "disk_error", "decode_error")]
    if quality or s.decode_errors:
        parts.append("<h2>Data quality</h2><ul>")
        for e in quality:
            parts.append(f'<li class="warn">{esc(e.kind)} {esc(e.key)}: {esc(e.text)}</li>')
        if s.decode_errors:
            parts.append(f'<li class="warn">{s.decode_errors} messages could not be decoded</li>')
        parts.append("</ul>")
    for bed_id in sorted(s.beds):
        bed = s.beds[bed_id]
        parts.append(f"<h2>Bed {esc(bed_id)}</h2>")
        if bed.setup_sha:
            parts.append(f"<p>setup sha256 {esc(bed.setup_sha[:16])}…</p>")
        sets = sorted(bed.sets, key=lambda x: x.set_index)
        if not sets:
            parts.append("<p>No completed set in this recording; the plots show the whole recording.</p>")
            if bed.reps:
                parts.append(reps_html(bed.reps))
            for img in (fig11(bed, None, None), fig12(bed, None, None)):
                if img:
                    parts.append(f'<img alt="plot" src="{img}">')
            continue
        for st in sets:
            dur = (st.t_end_device_ns - st.t_start_device_ns) / 1e9
            parts.append(
                f"<h3>Set {st.set_index}: {st.repetitions} repetitions, {dur:.1f} s, peak ω "
                f"{_fmt(st.peak_omega_rad_s * _DEG, 1)} deg/s, max velocity loss "
                f"{_fmt(st.max_velocity_loss_pct, 1)} %</h3>"
            )
            parts.append(table2_html(st))
            reps = [r for r in bed.reps if r.set_index == st.set_index]
            if reps:
                parts.append(reps_html(reps))
            for img in (
                fig11(bed, st.t_start_device_ns, st.t_end_device_ns),
                fig12(bed, st.t_start_device_ns, st.t_end_device_ns),
            ):
                if img:
                    parts.append(f'<img alt="plot of set {st.set_index}" src="{img}">')
    if not s.beds:
        parts.append("<p>No bed data in these recordings.</p>")
    parts.append(report_cues.cues_section(s.files))  # the "Set-end cues" section, its own module
    parts.append("</body></html>")
    return "\n".join(parts)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon report",
        description="Session report (one self-contained HTML file): per bed and set, Table 2, the repetitions, "
        "and plots like Figs. 11 and 12 of the paper.",
    )
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="recordings of the session (merged by time)")
    p.add_argument("--out", required=True, metavar="report.html", help="the HTML file to write")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    files = [Path(f) for f in args.files]
    for f in files:
        if not f.is_file():
            parser.error(f"{f}: no such file")
    try:
        session = load_session(files)
        text = render_html(session)
    except SchemaVersionError as exc:  # another version's file: named, as the usage errors are
        print(f"musclemon report: {exc}", file=sys.stderr)
        return 2
    except MusclemonError as exc:
        print(f"musclemon report: {exc}", file=sys.stderr)
        return 1
    out = Path(args.out)
    try:
        out.write_text(text, encoding="utf-8")
    except OSError as exc:
        print(f"musclemon report: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    n_sets = sum(len(b.sets) for b in session.beds.values())
    print(f"report: {len(session.beds)} bed(s), {n_sets} set(s) -> {out} ({len(text) // 1024} KiB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
