"""The sections of ``musclemon report``, one function each, so a section can be added without touching the
others: a session section is ``(ReportContext) -> str``, a bed section ``(ReportContext, BedReport) -> str``
and a set section ``(ReportContext, BedReport, SetView) -> str``, each returning HTML ("" to leave it out).
:data:`SESSION_SECTIONS`, :data:`BED_SECTIONS`, :data:`SET_SECTIONS` and :data:`RESEARCH_SECTIONS` give
their order (docs/adr/0092-report-for-a-person.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import tzinfo

import numpy as np

from musclemon.clinic import report_cues, svgplot
from musclemon.clinic.htmlpage import NA, duration, esc, fmt, local_time, table
from musclemon.clinic.session_data import BedData, Session
from musclemon.clinic.training import EXTENSORS, FLEXORS, GLOSSARY, SetView, group_work, set_views, work_words
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import METADATA_NAME

_DEG = 180.0 / np.pi
THETA_COLOR = "#d62728"  # the elbow angle in Fig. 11 and the overview; the browser test looks for it
FLEXOR_COLOR = "#ff7f0e"
EXTENSOR_COLOR = "#17becf"
MUSCLE_COLORS = {
    "TRClg": "#1f77b4",
    "TRClt": "#17becf",
    "TRCm": "#9467bd",
    "BICs": "#2ca02c",
    "BICl": "#bcbd22",
    "BRA": "#ff7f0e",
    "BRD": "#8c564b",
}
SET_SHADE = "#dde8f5"
INCOMPLETE_SHADE = "#ffd9bf"
TABLE2_ORDER = ("rope", "TRClg", "TRCm", "TRClt", "BICs", "BICl", "BRA", "BRD")
_MODE_BANNER = {
    pb.GENERATION_MODE_REPLAY: "REPLAYED DATA: a recording published again, not a live patient",
    pb.GENERATION_MODE_DEMO: "SIMULATED PATIENT (demo): not a real patient",
    pb.GENERATION_MODE_TEST: "TEST DATA: not a real patient",
}


@dataclass
class BedReport:
    """One bed of the report: its data, its sets (numbered from 1) and its patient id."""

    data: BedData
    sets: list[SetView]

    @property
    def bed(self) -> str:
        return self.data.bed

    @property
    def patient(self) -> str:
        ids = [p for p in self.data.patient_ids if p]
        return ", then ".join(ids) if ids else "not given in the setup"

    def window(self, v: SetView) -> tuple[int, int]:
        return v.t_start_device_ns, v.t_end_device_ns


@dataclass
class ReportContext:
    session: Session
    tz: tzinfo | None
    beds: list[BedReport]


def build_context(session: Session, tz: tzinfo | None) -> ReportContext:
    beds = [
        BedReport(b, set_views(b.sets, b.reps, b.kin_t_ns))
        for _, b in sorted(session.beds.items(), key=lambda kv: kv[0])
    ]
    return ReportContext(session, tz, beds)


# ---- session sections -----------------------------------------------------------------------------


def banners(ctx: ReportContext) -> str:
    modes = set().union(*(b.data.modes for b in ctx.beds)) if ctx.beds else set()
    out = "".join(f'<div class="banner">{esc(text)}</div>' for mode, text in _MODE_BANNER.items() if mode in modes)
    # estimates the recording policy left out, recomputed on reading: which model version did it
    out += "".join(f'<p class="note">{esc(r.notice())}</p>' for r in ctx.session.recomputed)
    return out


def who_when(ctx: ReportContext) -> str:
    """Who (patient id), which bed, when (ward local time) and how long, one row per bed."""
    s = ctx.session
    rows = []
    for b in ctx.beds:
        t = b.data.kin_host_ns
        start, end = (int(t.min()), int(t.max())) if len(t) else (None, None)
        complete = sum(1 for v in b.sets if not v.incomplete)
        rows.append(
            [
                esc(b.patient),
                esc(b.bed),
                esc(local_time(start, ctx.tz)),
                esc(local_time(end, ctx.tz, date=False)),
                esc(duration((end - start) / 1e9) if start is not None else NA),
                f"{len(b.sets)} ({complete} complete)",
                str(sum(len(v.reps) for v in b.sets)),
            ]
        )
    meta = next((d for n, d in s.metadata if n == METADATA_NAME), {})
    head = ["patient id", "bed", "from (ward time)", "to", "how long", "sets", "repetitions"]
    out = [table(head, rows, cls="meta", caption="Who, where, when")]
    out.append(
        f'<p class="note">Ward {esc(s.ward or "?")}; recordings {esc(", ".join(f.name for f in s.files))}; '
        f"software {esc(meta.get('software_version', NA))}, model {esc(meta.get('model_version', NA))}.</p>"
    )
    return "".join(out)


def events(ctx: ReportContext) -> str:
    """Alarms, gaps and replay marks of the session, in time order."""
    s = ctx.session
    items: list[tuple[int, str]] = []
    for t, e in s.events:
        if e.kind in ("gap", "miss", "dropped", "disk_error", "decode_error"):
            items.append((t, f"{e.kind} on {e.key}: {e.text}"))
    for b in ctx.beds:
        for t, a in b.data.alarms:
            state = "raised" if a.active else "cleared"
            items.append((t, f"bed {b.bed}: alarm {a.condition} {state}: {a.text}"))
        if pb.GENERATION_MODE_REPLAY in b.data.modes:
            t = int(b.data.kin_host_ns.min()) if len(b.data.kin_host_ns) else (s.start_ns or 0)
            items.append((t, f"bed {b.bed}: replayed data (published again from a recording)"))
        if b.data.setup_changed:
            for su in b.data.setups[1:]:
                pid = f" (patient {su.patient_id})" if su.patient_id else ""
                items.append(
                    (su.log_time_ns, f"bed {b.bed}: the setup changed during the session: revision {su.revision}{pid}")
                )
    if s.decode_errors:
        items.append((s.end_ns or 0, f"{s.decode_errors} messages could not be decoded"))
    if not items:
        return "<h2>Alarms, gaps and replay marks</h2><p>None in this session.</p>"
    lis = "".join(f'<li class="warn">{esc(local_time(t, ctx.tz, date=False))} {esc(x)}</li>' for t, x in sorted(items))
    return f"<h2>Alarms, gaps and replay marks</h2><ul>{lis}</ul>"


def glossary(ctx: ReportContext) -> str:
    items = "".join(f"<dt>{esc(k)}</dt><dd>{esc(v)}</dd>" for k, v in GLOSSARY.items())
    return f'<h2 id="glossary">Glossary: what each number means</h2><dl class="gloss">{items}</dl>'


# ---- bed sections -------------------------------------------------------------------------------------


def bed_heading(ctx: ReportContext, b: BedReport) -> str:
    out = f"<h2>Bed {esc(b.bed)}: patient {esc(b.patient)}</h2>"
    if b.data.setup_changed:
        revs = ", ".join(str(s.revision) for s in b.data.setups)
        out += f'<p class="warn">The setup changed during this session (revisions {esc(revs)}).</p>'
    bad = [s for s in b.data.setups if s.error]
    for s in bad:
        out += f'<p class="warn">Setup revision {s.revision} could not be read: {esc(s.error)}</p>'
    if not b.data.setups:
        out += '<p class="warn">The bed\'s setup is not in the recording: no patient id.</p>'
    return out


def session_overview(ctx: ReportContext, b: BedReport) -> str:
    """The whole session's elbow angle with its sets shaded (incomplete sets in orange)."""
    t = b.data.kin_t_ns
    if not len(t):
        return "<p>No estimates of this bed in the recording.</p>"
    t0 = int(t.min())
    spans = [
        (
            (v.t_start_device_ns - t0) / 60e9,
            (v.t_end_device_ns - t0) / 60e9,
            INCOMPLETE_SHADE if v.incomplete else SET_SHADE,
        )
        for v in b.sets
    ]
    chart = svgplot.Chart(
        y_label="elbow angle (deg)",
        x_label="minutes since the bed's first data (blue: sets, orange: incomplete sets)",
        lines=[svgplot.Line((t - t0) / 60e9, b.data.kin["theta"] * _DEG, THETA_COLOR)],
        spans=spans,
        height=170,
        max_points=900,
    )
    return svgplot.render(chart)


def sets_table(ctx: ReportContext, b: BedReport) -> str:
    """One row per set: repetitions, duration, velocities, range of motion, band force, groups' work."""
    if not b.sets:
        return "<p>No repetition in this recording.</p>"
    head = [
        "set",
        "repetitions",
        "duration (s)",
        "peak concentric velocity (deg/s)",
        "mean concentric velocity (deg/s)",
        "mean range of motion (deg)",
        "velocity loss, last repetition (%)",
        "time under tension (s)",
        "peak band force (N)",
        "flexors' work: lifting / lowering",
        "extensors' work: lifting / lowering",
        "complete?",
    ]
    rows, cls = [], []
    for v in b.sets:
        w = v.work()
        rows.append(
            [
                str(v.number),
                str(len(v.reps)),
                fmt(v.duration_s),
                fmt(v.peak_velocity_deg_s),
                fmt(v.mean_velocity_deg_s),
                fmt(v.mean_range_of_motion_deg),
                fmt(v.last_velocity_loss_pct),
                fmt(v.time_under_tension_s),
                fmt(v.peak_band_force_n),
                f"{work_words(w['flexors'].concentric_j)} / {work_words(w['flexors'].eccentric_j)}",
                f"{work_words(w['extensors'].concentric_j)} / {work_words(w['extensors'].eccentric_j)}",
                "yes" if not v.incomplete else f"<b>INCOMPLETE</b>: {esc(v.incomplete)}",
            ]
        )
        cls.append("incomplete" if v.incomplete else "")
    return table(head, rows, cls="sets", caption="Sets", row_cls=cls)


# ---- set sections -------------------------------------------------------------------------------------


def set_heading(ctx: ReportContext, b: BedReport, v: SetView) -> str:
    mark = f' <span class="warn">(INCOMPLETE: {esc(v.incomplete)})</span>' if v.incomplete else ""
    start = b.data.host_time_ns(v.t_start_device_ns)
    return (
        f"<h3>Bed {esc(b.bed)}, set {v.number}: {len(v.reps)} repetitions, {fmt(v.duration_s)} s, "
        f"from {esc(local_time(start, ctx.tz, date=False))}{mark}</h3>"
    )


def reps_table(ctx: ReportContext, b: BedReport, v: SetView) -> str:
    head = [
        "repetition",
        "range of motion (deg)",
        "peak concentric velocity (deg/s)",
        "mean concentric velocity (deg/s)",
        "velocity loss (%)",
        "time under tension (s)",
        "lifting / lowering (s)",
        "band force, peak / mean (N)",
        "flexors' work: lifting / lowering",
        "extensors' work: lifting / lowering",
    ]
    rows = []
    for k, r in enumerate(v.reps):
        w = group_work(list(r.loads))
        rows.append(
            [
                str(k + 1),
                fmt(r.range_of_motion_rad * _DEG),
                fmt(r.peak_concentric_omega_rad_s * _DEG),
                fmt(r.mean_concentric_omega_rad_s * _DEG),
                fmt(r.velocity_loss_pct),
                fmt(r.time_under_tension_s, 2),
                f"{fmt(r.concentric_duration_s, 2)} / {fmt(r.eccentric_duration_s, 2)}",
                f"{fmt(r.peak_rope_force_n)} / {fmt(r.mean_rope_force_n)}",
                f"{work_words(w['flexors'].concentric_j)} / {work_words(w['flexors'].eccentric_j)}",
                f"{work_words(w['extensors'].concentric_j)} / {work_words(w['extensors'].eccentric_j)}",
            ]
        )
    return table(head, rows, cls="reps", caption="Repetitions")


def _sel(t: np.ndarray, t0: int, t1: int) -> np.ndarray:
    return (t >= t0) & (t <= t1)


def fig11(ctx: ReportContext, b: BedReport, v: SetView) -> str:
    """Body-level stimuli of the set (as the paper's Fig. 11), words on the axes."""
    d = b.data
    if not len(d.kin_t_ns):
        return ""
    t0, t1 = b.window(v)
    sel = _sel(d.kin_t_ns, t0, t1)
    if not sel.any():
        return ""
    ts = (d.kin_t_ns[sel] - t0) / 1e9
    k = {c: a[sel] for c, a in d.kin.items()}
    rows = [
        ("elbow angle (deg)", [svgplot.Line(ts, k["theta"] * _DEG, THETA_COLOR, width=2)]),
        ("elbow velocity (deg/s, + bending)", [svgplot.Line(ts, k["omega"] * _DEG, "#1f77b4")]),
        ("band force (N)", [svgplot.Line(ts, k["force"], "#2ca02c")]),
        ("band stretching speed (mm/s)", [svgplot.Line(ts, k["band_rate"] * 1e3, "#9467bd")]),
        ("band power on the hand (W)", [svgplot.Line(ts, k["power"], "#8c564b")]),
    ]
    if d.muscle_names and len(d.mus_t_ns):
        ms = _sel(d.mus_t_ns, t0, t1)
        tm = (d.mus_t_ns[ms] - t0) / 1e9
        power = d.muscles["active_power"][ms] + d.muscles["passive_power"][ms]
        lines = []
        for label, names, color in (("flexors", FLEXORS, FLEXOR_COLOR), ("extensors", EXTENSORS, EXTENSOR_COLOR)):
            cols = [d.muscle_names.index(n) for n in names if n in d.muscle_names]
            if cols:
                lines.append(svgplot.Line(tm, power[:, cols].sum(axis=1), color, label))
        rows.append(("muscle power (W, + shortening)", lines))
    charts = [
        svgplot.render(
            svgplot.Chart(
                y_label=label,
                lines=lines,
                x_label="seconds since the set began" if i == len(rows) - 1 else "",
                height=115,
            )
        )
        for i, (label, lines) in enumerate(rows)
    ]
    return '<div class="fig fig11"><h4>Body level (as the paper\'s Fig. 11)</h4>' + "".join(charts) + "</div>"


def fig12(ctx: ReportContext, b: BedReport, v: SetView) -> str:
    """Muscle-level stimuli of the set (as the paper's Fig. 12), one line per muscle, words on the axes."""
    d = b.data
    if not d.muscle_names or not len(d.mus_t_ns):
        return ""
    t0, t1 = b.window(v)
    ms = _sel(d.mus_t_ns, t0, t1)
    if not ms.any():
        return ""
    tm = (d.mus_t_ns[ms] - t0) / 1e9
    rows = (
        ("active", "active fibre force (N)", 1.0),
        ("passive", "passive fibre force (N)", 1.0),
        ("velocity", "fibre speed (mm/s, + shortening)", 1e3),
        ("active_power", "active fibre power (W)", 1.0),
        ("passive_power", "passive fibre power (W)", 1.0),
        ("length_change", "fibre length change (mm, + longer)", 1e3),
    )
    order = [n for n in (*EXTENSORS, *FLEXORS) if n in d.muscle_names]
    charts = []
    for i, (col, label, scale) in enumerate(rows):
        a = d.muscles[col][ms]
        lines = [
            svgplot.Line(tm, a[:, d.muscle_names.index(n)] * scale, MUSCLE_COLORS.get(n, "#333"), n if i == 0 else "")
            for n in order
        ]
        charts.append(
            svgplot.render(
                svgplot.Chart(
                    y_label=label,
                    lines=lines,
                    x_label="seconds since the set began" if i == len(rows) - 1 else "",
                    height=115,
                    max_points=200,
                )
            )
        )
    note = (
        '<p class="note">TRClg, TRClt, TRCm: the triceps heads (extensors); BICl, BICs: biceps; BRA: brachialis; '
        "BRD: brachioradialis (flexors).</p>"
    )
    return '<div class="fig fig12"><h4>Muscle level (as the paper\'s Fig. 12)</h4>' + "".join(charts) + note + "</div>"


# ---- for researchers ----------------------------------------------------------------------------------


def table2_html(st: pb.SetSummary, number: int) -> str:
    loads = {ld.name: ld for ld in st.loads}
    names = [n for n in TABLE2_ORDER if n in loads] + [n for n in loads if n not in TABLE2_ORDER]
    head = [""] + [esc("F_rope" if n == "rope" else n) for n in names]
    rows = []
    for label, fn in (
        ("Work (J)", lambda ld: fmt(ld.work_j, 3)),
        ("Maximal change (mm)", lambda ld: fmt(ld.max_length_change_m * 1e3, 2)),
        ("Average force (N)", lambda ld: fmt(ld.mean_force_n, 2)),
        ("Maximal force (N)", lambda ld: fmt(ld.max_force_n, 2)),
        ("Concentric work (J)", lambda ld: fmt(ld.concentric_work_j, 3)),
        ("Eccentric work (J)", lambda ld: fmt(ld.eccentric_work_j, 3)),
    ):
        rows.append([f"<b>{label}</b>"] + [fn(loads[n]) for n in names])
    return table(head, rows, cls="t2", caption=f"Set {number}: Table 2 of the paper")


def research_table2(ctx: ReportContext) -> str:
    parts = [
        '<h2 id="table2">For researchers: the paper\'s Table 2</h2>',
        '<p class="note">In the paper\'s own sign convention: elongation along the band (rope) or the muscle '
        'path is positive, so every force is negative; "work" is the signed extreme of the running sum of '
        "force times length change over the set (docs/adr/0032-repetitions-sets-and-table2.md), not the total "
        "of the set's repetitions. The person's tables above use magnitudes and direction words instead.</p>",
    ]
    for b in ctx.beds:
        for v in b.sets:
            if v.summary is not None and len(v.summary.loads):
                parts.append(f"<h3>Bed {esc(b.bed)}</h3>" if v is b.sets[0] else "")
                parts.append(table2_html(v.summary, v.number))
    return "".join(parts)


def set_end_cues(ctx: ReportContext) -> str:
    """The estimator's set-end cues against the prescription (:mod:`musclemon.clinic.report_cues`)."""
    return report_cues.cues_section(ctx.session.files)


SessionSection = Callable[[ReportContext], str]
BedSection = Callable[[ReportContext, BedReport], str]
SetSection = Callable[[ReportContext, BedReport, SetView], str]

SESSION_SECTIONS: list[SessionSection] = [banners, who_when, events, set_end_cues]
BED_SECTIONS: list[BedSection] = [bed_heading, session_overview, sets_table]
SET_SECTIONS: list[SetSection] = [set_heading, reps_table, fig11, fig12]
RESEARCH_SECTIONS: list[SessionSection] = [glossary, research_table2]
