"""The shell of musclemon's HTML pages (report, progress): one self-contained file, inline CSS, no script."""

from __future__ import annotations

import html
import math
from datetime import datetime, tzinfo

CSS = """
body{font-family:DejaVu Sans,Arial,sans-serif;margin:24px;color:#222;background:#fff;max-width:1250px}
h1{font-size:22px} h2{font-size:19px;border-bottom:2px solid #444;margin-top:32px} h3{font-size:16px;margin-top:22px}
table{border-collapse:collapse;margin:10px 0;font-size:13px} caption{text-align:left;font-weight:bold;margin:4px 0}
td,th{border:1px solid #aaa;padding:3px 7px;text-align:right;vertical-align:top} th{background:#eee}
.banner{background:#ffd400;color:#000;font-weight:bold;padding:10px;border:3px solid #000;margin:8px 0}
.meta td,.meta th,.gloss td,.gloss th{text-align:left} .warn{color:#a00} .incomplete{background:#ffe0cc}
.note{color:#555;font-size:13px}
table.progress{font-size:11px;width:100%} table.progress td,table.progress th{overflow-wrap:anywhere}
svg.chart{display:block;margin:2px 0}
dl.gloss dt{font-weight:bold;margin-top:6px} dl.gloss dd{margin-left:18px}
"""

NA = "–"


def esc(x: object) -> str:
    return html.escape(str(x))


def fmt(x: float | None, digits: int = 1) -> str:
    """A number for a table, or – when it is missing."""
    if x is None or not math.isfinite(x):
        return NA
    return f"{x:.{digits}f}"


def local_time(ns: int | None, tz: tzinfo | None, *, date: bool = True) -> str:
    """UTC ns as the ward's local time (``tz``; None: this machine's zone), with the zone's name."""
    if ns is None:
        return NA
    t = datetime.fromtimestamp(ns / 1e9).astimezone(tz)
    return t.strftime("%Y-%m-%d %H:%M:%S %Z" if date else "%H:%M:%S")


def duration(seconds: float) -> str:
    """``4 min 59 s`` / ``24.5 s``."""
    if not math.isfinite(seconds):
        return NA
    if seconds < 60:
        return f"{seconds:.1f} s"
    m, s = divmod(round(seconds), 60)
    if m < 60:
        return f"{m} min {s} s"
    h, m = divmod(m, 60)
    return f"{h} h {m} min"


def page(title: str, body: list[str]) -> str:
    return "\n".join(
        [
            "<!DOCTYPE html><html><head><meta charset='utf-8'>",
            f"<title>{esc(title)}</title><style>{CSS}</style></head><body>",
            *body,
            "</body></html>",
        ]
    )


def table(
    head: list[str], rows: list[list[str]], *, cls: str = "", caption: str = "", row_cls: list[str] | None = None
) -> str:
    """An HTML table; cells are already HTML (escape them before)."""
    out = [f'<table class="{cls}">' if cls else "<table>"]
    if caption:
        out.append(f"<caption>{caption}</caption>")
    out.append("<tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>")
    for i, r in enumerate(rows):
        rc = row_cls[i] if row_cls else ""
        out.append((f'<tr class="{rc}">' if rc else "<tr>") + "".join(f"<td>{c}</td>" for c in r) + "</tr>")
    out.append("</table>")
    return "".join(out)
