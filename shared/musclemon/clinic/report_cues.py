"""The session report's "Set-end cues" section: every cue of the recordings, as an HTML table.

One row per cue (raised and, usually, cleared): bed, set and repetition (from 1), what it said, the
measured value against the prescription's threshold, and when it was raised and cleared. The rules
of the cues: docs/adr/0094-set-end-cues.md; how to prescribe: docs/prescription.md.
"""

from __future__ import annotations

import html
import math
from collections.abc import Iterable
from datetime import UTC, datetime
from pathlib import Path

from musclemon.messages import musclemon_pb2 as pb
from musclemon.model.cues import KIND_NAMES
from musclemon.recording.cues import RecordedCue, read_cues


def _utc(ns: int | None) -> str:
    if ns is None:
        return "–"
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).strftime("%H:%M:%S UTC")


def measured_and_threshold(cue: pb.Cue) -> tuple[str, str]:
    """The value that raised the cue and the prescription's threshold, in words with their units."""
    if cue.kind == pb.CUE_KIND_VELOCITY_LOSS:
        what = "brachialis velocity loss" if cue.measure == pb.VELOCITY_LOSS_MEASURE_MUSCLE else "velocity loss"
        return f"{what} {cue.velocity_loss_pct:.1f} %", f"stop at {cue.velocity_loss_stop_pct:g} %"
    if cue.kind == pb.CUE_KIND_SHORT_RANGE:
        return (
            f"range of motion {math.degrees(cue.range_of_motion_rad):.0f}°",
            f"target {math.degrees(cue.target_range_of_motion_rad):.0f}°",
        )
    if cue.kind == pb.CUE_KIND_SET_COMPLETE:
        return f"{cue.repetitions} repetitions", f"{cue.prescribed_repetitions} prescribed"
    return "–", "–"


def _cleared(rc: RecordedCue) -> str:
    if rc.cleared is None:
        return "still standing when the recording ended"
    by = rc.cleared.cleared_by_repetition_number
    how = f"repetition {by} reached the target" if by else "the set ended"
    after_s = (rc.cleared.cleared_t_device_ns - rc.raised.raised_t_device_ns) / 1e9
    return f"{_utc(rc.cleared_utc_ns)} ({how}, {after_s:.1f} s after it was raised)"


def cues_html(cues: list[RecordedCue], undecodable: list[str] | None = None) -> str:
    """The section's HTML: a heading, then the table of ``cues`` or a line saying there were none, and a
    warning for cue messages that could not be read."""
    parts = ['<h2 id="set-end-cues">Set-end cues</h2>']
    if undecodable:
        parts.append(
            f'<p class="warn">{len(undecodable)} cue message(s) could not be decoded and are left out'
            f" (first: {html.escape(undecodable[0])})</p>"
        )
    if not cues:
        parts.append(
            "<p>No set-end cue in these recordings (a bed's setup raises them only with a [prescription]:"
            " docs/prescription.md).</p>"
        )
        return "\n".join(parts)
    parts.append(
        '<table class="cues"><caption>Cues raised by the estimator against the prescription'
        " (sets and repetitions numbered from 1)</caption>"
        "<tr><th>bed</th><th>set</th><th>repetition</th><th>cue</th><th>measured</th><th>threshold</th>"
        "<th>raised</th><th>cleared</th></tr>"
    )
    esc = html.escape
    for rc in sorted(cues, key=lambda c: (c.bed, c.raised.set_number, c.raised.repetition_number, c.raised.kind)):
        c = rc.raised
        measured, threshold = measured_and_threshold(c)
        parts.append(
            f"<tr><td>{esc(rc.bed)}</td><td>{c.set_number}</td><td>{c.repetition_number}</td>"
            f"<td>{esc(KIND_NAMES.get(c.kind, '?'))}</td><td>{esc(measured)}</td><td>{esc(threshold)}</td>"
            f"<td>{_utc(rc.raised_utc_ns)}</td><td>{esc(_cleared(rc))}</td></tr>"
        )
    parts.append("</table>")
    return "\n".join(parts)


def cues_section(files: Iterable[str | Path]) -> str:
    """The "Set-end cues" section of the report of ``files`` (reads only their cue topics)."""
    undecodable: list[str] = []
    cues = read_cues(list(files), undecodable=undecodable)
    return cues_html(cues, undecodable)
