"""``musclemon report FILE.mcap... --out report.html``: the session report a physiotherapist reads.

Who (the setup's pseudonymous patient id, never a name), which bed, when (ward local time) and how long;
per set and repetition, numbered from 1: range of motion, peak and mean concentric velocity, velocity
loss, time under tension, band force and the work of the flexors and extensors, as magnitudes with
direction words; incomplete sets marked; the session's alarms, gaps and replay marks; the paper's Figs.
11-12 per set with words on the axes; a glossary of every quantity; and, for researchers, the paper's
Table 2 in its own sign convention. Sections: :mod:`musclemon.clinic.report_sections`.

One self-contained HTML file: inline CSS and inline SVG charts, no script and no external resource, so
it opens anywhere and can be archived with the recording. Recordings of replayed, simulated or test
data carry a banner saying so (header.mode). Decisions: docs/adr/0092-report-for-a-person.md.

Reference: "Integrated System for Monitoring Muscular States during Elbow Flexor Resistance Training
in Bedridden Patients" (2019), Figs. 11-12 and Table 2 (the text is in shared/paper/).
"""

from __future__ import annotations

import argparse
import sys
from datetime import tzinfo
from pathlib import Path

from musclemon.clinic import report_sections as sec
from musclemon.clinic.htmlpage import esc, page
from musclemon.clinic.report_sections import THETA_COLOR
from musclemon.clinic.session_data import Session, load_session
from musclemon.errors import MusclemonError
from musclemon.recording.reader import SchemaVersionError

__all__ = ["THETA_COLOR", "Session", "load_session", "main", "render_html"]


def render_html(s: Session, *, tz: tzinfo | None = None) -> str:
    """The report's page: the session sections, then per bed its sections and per set the set sections."""
    ctx = sec.build_context(s, tz)
    body = [f"<h1>Training session report: ward {esc(s.ward or '?')}</h1>"]
    body += [section(ctx) for section in sec.SESSION_SECTIONS]
    for b in ctx.beds:
        body += [section(ctx, b) for section in sec.BED_SECTIONS]
        for v in b.sets:
            body += [section(ctx, b, v) for section in sec.SET_SECTIONS]
    if not ctx.beds:
        body.append("<p>No bed data in these recordings.</p>")
    body += [section(ctx) for section in sec.RESEARCH_SECTIONS]
    return page(f"musclemon session report, ward {s.ward}", [x for x in body if x])


def zone(name: str | None) -> tzinfo | None:
    """The ward's time zone by IANA name (``Europe/Berlin``); None: this machine's local zone."""
    if name is None:
        return None
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

    try:
        return ZoneInfo(name)
    except (ZoneInfoNotFoundError, ValueError):
        raise MusclemonError(f"--tz {name!r} is not a time zone (an IANA name such as Europe/Berlin)") from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon report",
        description="Session report (one self-contained HTML file): who, when, per bed, set and repetition the "
        "training quantities, alarms and gaps, Figs. 11-12 of the paper, a glossary, and Table 2 for researchers.",
    )
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="recordings of the session (merged by time)")
    p.add_argument("--out", required=True, metavar="report.html", help="the HTML file to write")
    p.add_argument("--tz", default=None, metavar="ZONE", help="the ward's time zone (default: this machine's)")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    files = [Path(f) for f in args.files]
    for f in files:
        if not f.is_file():
            parser.error(f"{f}: no such file")
    try:
        tz = zone(args.tz)
    except MusclemonError as exc:
        parser.error(str(exc))
    try:
        session = load_session(files)
        text = render_html(session, tz=tz)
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
    n_sets = sum(
        len(b.sets) + len({r.set_index for r in b.reps} - {st.set_index for st in b.sets})
        for b in session.beds.values()
    )
    print(f"report: {len(session.beds)} bed(s), {n_sets} set(s) -> {out} ({len(text.encode()) // 1024} KiB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
