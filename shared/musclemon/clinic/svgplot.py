"""Line and point charts as inline SVG, for the HTML pages of ``musclemon report`` and ``musclemon progress``.

Why not matplotlib: laying out and rasterizing its 6-panel figures, two per set, was most of a session
report's time, and a PNG of one ~200 KiB (docs/adr/0092-report-for-a-person.md). An inline SVG chart is
text the browser draws: no layout engine, no rasterizing, a few KiB per line once each line is reduced to
at most ``max_points`` vertices by keeping every bucket's minimum and maximum (peaks survive).

Coordinates are integers in a viewBox twice the displayed size (half-pixel precision, short text).
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

_SCALE = 2  # viewBox units per displayed pixel


@dataclass(frozen=True)
class Line:
    """One series: x and y (same length; NaN breaks the line), its colour and legend label."""

    x: np.ndarray
    y: np.ndarray
    color: str
    label: str = ""
    width: float = 1.5
    markers: bool = False


@dataclass(frozen=True)
class Chart:
    """A chart with words on its axes.

    Attributes
    ----------
    y_label, x_label : axis titles (words and units, e.g. "elbow angle (degrees)").
    lines : the series.
    spans : (x0, x1, colour) bands shaded behind the lines (e.g. the sets of a session).
    x_ticks : (position, label) pairs instead of numeric ticks (e.g. session dates).
    zero_line : draw y = 0 when it is inside the range.
    """

    y_label: str
    lines: Sequence[Line]
    x_label: str = ""
    title: str = ""
    spans: Sequence[tuple[float, float, str]] = field(default_factory=tuple)
    x_ticks: Sequence[tuple[float, str]] | None = None
    zero_line: bool = True
    y_include: Sequence[float] = ()  # values the y range must cover (0 for a trend read against zero)
    width: int = 900
    height: int = 150
    max_points: int = 300


def reduce_points(x: np.ndarray, y: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """At most about ``max_points`` of (x, y): per bucket of samples its first, minimum and maximum, in order."""
    n = len(x)
    if n <= max_points:
        return x, y
    size = math.ceil(n / max(1, max_points // 3))
    buckets = math.ceil(n / size)
    yy = np.full(buckets * size, np.nan)
    yy[:n] = y
    yy = yy.reshape(buckets, size)
    bad = ~np.isfinite(yy)
    lo = np.argmin(np.where(bad, np.inf, yy), axis=1)
    hi = np.argmax(np.where(bad, -np.inf, yy), axis=1)
    base = np.arange(buckets) * size
    idx = np.sort(np.stack([base, base + lo, base + hi], axis=1), axis=1).ravel()
    idx = idx[idx < n]
    keep = np.concatenate(([True], np.diff(idx) > 0))
    idx = idx[keep]
    return x[idx], y[idx]


def nice_ticks(lo: float, hi: float, target: int = 5) -> list[float]:
    """Round tick positions covering [lo, hi] (steps of 1, 2 or 5 × 10^k)."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else []
    raw = (hi - lo) / max(1, target)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(s * mag for s in (1, 2, 5, 10) if s * mag >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    out = []
    v = first
    while v <= hi + 1e-9 * step:
        out.append(0.0 if abs(v) < step * 1e-9 else v)
        v += step
    return out


def _fmt_tick(v: float) -> str:
    if v == int(v) and abs(v) < 1e6:
        return str(int(v))
    return f"{v:.3g}"


def _range(values: list[np.ndarray]) -> tuple[float, float]:
    finite = [v[np.isfinite(v)] for v in values]
    finite = [v for v in finite if v.size]
    if not finite:
        return 0.0, 1.0
    lo = float(min(v.min() for v in finite))
    hi = float(max(v.max() for v in finite))
    if hi - lo < 1e-12:
        pad = abs(hi) * 0.1 or 1.0
        return lo - pad, hi + pad
    pad = (hi - lo) * 0.05
    return lo - pad, hi + pad


def render(chart: Chart) -> str:
    """The chart as an ``<svg>`` element (inline in HTML; no script, no external resource)."""
    w, h = chart.width, chart.height
    left, right = 56, 12
    top = 36 if chart.title else 20  # the axis title is written above the plot, horizontally
    bottom = 34 if chart.x_label or chart.x_ticks else 18
    pw, ph = w - left - right, h - top - bottom
    xs = [np.asarray(ln.x, float) for ln in chart.lines]
    ys = [np.asarray(ln.y, float) for ln in chart.lines]
    span_x = [np.array([a, b], float) for a, b, _ in chart.spans]
    if chart.x_ticks:
        span_x.append(np.array([t for t, _ in chart.x_ticks], float))
    x0, x1 = _range(xs + span_x)
    if chart.x_ticks:  # category-like axis: no padding beyond the first and last tick
        x0, x1 = min(x0, min(t for t, _ in chart.x_ticks) - 0.5), max(x1, max(t for t, _ in chart.x_ticks) + 0.5)
    y0, y1 = _range([*ys, np.asarray(chart.y_include, float)])

    def px(x: np.ndarray | float) -> np.ndarray:
        return np.rint((left + (np.asarray(x, float) - x0) / (x1 - x0) * pw) * _SCALE)

    def py(y: np.ndarray | float) -> np.ndarray:
        return np.rint((top + (1 - (np.asarray(y, float) - y0) / (y1 - y0)) * ph) * _SCALE)

    s = _SCALE
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="chart" width="{w}" height="{h}" '
        f'viewBox="0 0 {w * s} {h * s}" font-family="DejaVu Sans,Arial,sans-serif" font-size="{11 * s}">',
        f'<rect x="{left * s}" y="{top * s}" width="{pw * s}" height="{ph * s}" fill="#fff" stroke="#999"/>',
    ]
    if chart.title:
        out.append(f'<text x="{4 * s}" y="{14 * s}" font-weight="bold">{html.escape(chart.title)}</text>')
    out.append(f'<text x="{4 * s}" y="{(top - 6) * s}" font-weight="bold">{html.escape(chart.y_label)}</text>')
    for a, b, color in chart.spans:
        xa, xb = float(px(max(a, x0))), float(px(min(b, x1)))
        if xb > xa:
            out.append(f'<rect x="{xa:.0f}" y="{top * s}" width="{xb - xa:.0f}" height="{ph * s}" fill="{color}"/>')
    for v in nice_ticks(y0, y1, 4):
        yv = float(py(v))
        out.append(f'<line x1="{left * s}" x2="{(left + pw) * s}" y1="{yv:.0f}" y2="{yv:.0f}" stroke="#e4e4e4"/>')
        out.append(f'<text x="{(left - 4) * s}" y="{yv + 4 * s:.0f}" text-anchor="end">{_fmt_tick(v)}</text>')
    if chart.zero_line and y0 < 0 < y1:
        yz = float(py(0.0))
        out.append(f'<line x1="{left * s}" x2="{(left + pw) * s}" y1="{yz:.0f}" y2="{yz:.0f}" stroke="#777"/>')
    ticks = chart.x_ticks if chart.x_ticks is not None else [(v, _fmt_tick(v)) for v in nice_ticks(x0, x1, 8)]
    for v, label in ticks:
        xv = float(px(v))
        if not left * s - 1 <= xv <= (left + pw) * s + 1:
            continue
        out.append(f'<line x1="{xv:.0f}" x2="{xv:.0f}" y1="{(top + ph) * s}" y2="{(top + ph + 4) * s}" stroke="#666"/>')
        out.append(f'<text x="{xv:.0f}" y="{(top + ph + 15) * s}" text-anchor="middle">{html.escape(label)}</text>')
    if chart.x_label:
        out.append(
            f'<text x="{(left + pw / 2) * s:.0f}" y="{(h - 4) * s}" text-anchor="middle">'
            f"{html.escape(chart.x_label)}</text>"
        )
    for ln, x, y in zip(chart.lines, xs, ys, strict=True):
        xr, yr = reduce_points(x, y, chart.max_points)
        ok = np.isfinite(xr) & np.isfinite(yr)
        X, Y = px(np.where(ok, xr, x0)), py(np.where(ok, yr, y0))
        # a NaN starts a new polyline
        breaks = np.flatnonzero(~ok)
        start = 0
        for stop in [*breaks.tolist(), len(xr)]:
            if stop - start >= 1:
                pts = " ".join(f"{int(a)},{int(b)}" for a, b in zip(X[start:stop], Y[start:stop], strict=True))
                if stop - start >= 2:
                    out.append(
                        f'<polyline fill="none" stroke="{ln.color}" stroke-width="{ln.width * s:g}" '
                        f'stroke-linejoin="round" points="{pts}"/>'
                    )
                if ln.markers or stop - start == 1:
                    out += [
                        f'<circle cx="{int(a)}" cy="{int(b)}" r="{3.5 * s:g}" fill="{ln.color}"/>'
                        for a, b in zip(X[start:stop], Y[start:stop], strict=True)
                    ]
            start = stop + 1
    labelled = [ln for ln in chart.lines if ln.label]
    if labelled:
        x = (left + pw - 6) * s
        for ln in reversed(labelled):
            tw = (len(ln.label) * 6.5 + 22) * s
            x -= tw
            yv = (top - 6) * s
            out.append(
                f'<rect x="{x:.0f}" y="{yv - 9 * s:.0f}" width="{tw - 4 * s:.0f}" height="{13 * s}" fill="#fff" '
                f'fill-opacity="0.8"/>'
            )
            out.append(
                f'<line x1="{x + 2 * s:.0f}" x2="{x + 14 * s:.0f}" y1="{yv - 3 * s:.0f}" y2="{yv - 3 * s:.0f}" '
                f'stroke="{ln.color}" stroke-width="{3 * s}"/>'
            )
            out.append(f'<text x="{x + 17 * s:.0f}" y="{yv:.0f}">{html.escape(ln.label)}</text>')
    out.append("</svg>")
    return "".join(out)
