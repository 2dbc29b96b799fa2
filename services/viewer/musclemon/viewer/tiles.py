"""What a bed's tile on the ward overview says and which colour it shows (issue 19, part 1).

Pure functions of the bed's facts, so tests check every state without a viewer. The state is drawn
by the web viewer itself as a solid colour (a one-bar chart filling a strip), never by a glyph: the
station's Chromium has no colour-emoji font and draws emoji as striped boxes. Words say the same
thing for a nurse who cannot tell the colours apart.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

from musclemon.messages import musclemon_pb2 as pb

STALE_AFTER_S = 3.0
"""A live bed whose newest sample is older than this looks stale (grey) on its tile."""

# Colours of the state strip: far apart in hue and lightness, so a glance (and a pixel test) tells them apart.
STATE_COLORS: dict[str, tuple[int, int, int]] = {
    "HIGH": (220, 20, 20),
    "MEDIUM": (255, 140, 0),
    "LOW": (235, 215, 0),
    "ok": (30, 160, 70),
    "stale": (150, 150, 150),
    "stopped": (70, 110, 200),
    "offline": (220, 20, 20),
    "waiting": (110, 110, 110),
    "replay": (150, 80, 200),
    "cue": (0, 200, 170),
}
"""``cue``: a set-end cue stands (docs/adr/0094-set-end-cues.md): teal, unlike every alarm and state."""

CUE_ORDER: tuple[int, ...] = (pb.CUE_KIND_VELOCITY_LOSS, pb.CUE_KIND_SET_COMPLETE, pb.CUE_KIND_SHORT_RANGE)
"""Which standing cue heads the tile: ending the set first, then a complete set, then a short range."""


def cues_in_order(cues: Sequence[pb.Cue]) -> list[pb.Cue]:
    """Standing cues, the one that heads the tile first (:data:`CUE_ORDER`)."""
    rank = {k: i for i, k in enumerate(CUE_ORDER)}
    return sorted(cues, key=lambda c: rank.get(c.kind, len(rank)))


@dataclass(frozen=True)
class Latest:
    """The newest values shown of a bed: host time (UTC ns), angle (deg), band force (N)."""

    t_ns: int
    theta_deg: float
    force_n: float


@dataclass(frozen=True)
class TileState:
    """The tile's state: ``key`` of :data:`STATE_COLORS` and its headline in words."""

    key: str
    headline: str

    @property
    def color(self) -> tuple[int, int, int]:
        return STATE_COLORS[self.key]


def local_clock(t_ns: int) -> str:
    """``HH:MM:SS`` in the station's local time zone (the ward's clock, not UTC)."""
    return time.strftime("%H:%M:%S", time.localtime(t_ns / 1e9))


def tile_state(
    *,
    mode: str,
    alarms: Sequence[tuple[str, str, str]],
    online: bool | None,
    stopped: bool,
    latest: Latest | None,
    now_ns: int,
    cues: Sequence[pb.Cue] = (),
) -> TileState:
    """The bed's state, worst first: the highest active alarm, then stopped, no data, replayed, stale, a
    standing set-end cue, ok.

    ``alarms``: (priority name, title, text), highest first; ``online``: the acquisition's liveliness
    (None: never seen); ``stopped``: its acquisition said it stopped on purpose before it left;
    ``cues``: the bed's standing set-end cues (``pb.Cue``).
    """
    if alarms:
        prio, title, _ = alarms[0]
        more = f" (+{len(alarms) - 1} more)" if len(alarms) > 1 else ""
        return TileState(prio if prio in STATE_COLORS else "HIGH", f"{prio}: {title}{more}")
    if stopped and not online:
        return TileState("stopped", "STOPPED (planned stop, not an alarm)")
    if latest is None:
        if online is False:
            return TileState("offline", "OFFLINE")
        return TileState("waiting", "NO DATA yet" + (" (bed online)" if online else ""))
    age_s = (now_ns - latest.t_ns) / 1e9
    if mode == "replay":
        return TileState("replay", "REPLAYED data, not a patient now")
    if age_s > STALE_AFTER_S:
        return TileState("stale", f"STALE: newest sample {age_s:.0f} s old")
    if cues:
        first = cues_in_order(cues)[0]
        more = f" (+{len(cues) - 1} more)" if len(cues) > 1 else ""
        return TileState("cue", f"{first.text}{more}")
    return TileState("ok", "OK: live, no active alarm")


def status_markdown(
    bed: str,
    *,
    mode: str,
    alarms: Sequence[tuple[str, str, str]],
    rep: pb.RepetitionSummary | None,
    set_summary: pb.SetSummary | None,
    online: bool | None,
    stopped: bool = False,
    latest: Latest | None = None,
    now_ns: int | None = None,
    cues: Sequence[pb.Cue] = (),
) -> str:
    """The tile's text: state in words, the current numbers, data age, then every active alarm.

    The numbers come first so that a small tile still shows them; the alarm list follows in full (the
    text view scrolls), so no active alarm is out of reach. The bed id is in the view's title.
    """
    now_ns = time.time_ns() if now_ns is None else now_ns
    state = tile_state(
        mode=mode, alarms=alarms, online=online, stopped=stopped, latest=latest, now_ns=now_ns, cues=cues
    )
    lines = [f"**{state.headline}**  "]
    if mode == "replay":
        lines.append("REPLAYED DATA, not a patient now  ")
    elif mode in ("demo", "test"):
        lines.append(f"{'simulated patient (demo)' if mode == 'demo' else 'test data'}  ")
    if latest is not None:
        reps = f"rep **{rep.rep_index}**" if rep is not None else "rep **-**"
        loss = f"velocity loss **{rep.velocity_loss_pct:.1f} %**" if rep is not None else "velocity loss **-**"
        lines.append(f"angle **{latest.theta_deg:.0f}°** · force **{latest.force_n:.1f} N** · {reps} · {loss}  ")
        age_s = max(0.0, (now_ns - latest.t_ns) / 1e9)
        lines.append(f"newest sample {local_clock(latest.t_ns)} ({age_s:.0f} s old)  ")
    else:
        lines.append("no data from this bed yet  ")
    if set_summary is not None:
        lines.append(
            f"set {set_summary.set_index}: {set_summary.repetitions} reps, "
            f"max velocity loss {set_summary.max_velocity_loss_pct:.1f} %  "
        )
    if cues:
        lines.append(f"set-end cues ({len(cues)}):  ")
        lines += [f"- **{c.text}**" for c in cues_in_order(cues)]
        lines.append("")  # ends the list: the next line is not part of its last item
    if alarms:
        lines.append(f"active alarms ({len(alarms)}):  ")
        lines += [f"- **{p}** {title}: {text}" for p, title, text in alarms]
    else:
        lines.append("no active alarms")
    return "\n".join(lines)


CLOCK_PERIOD_S = 64
"""The clock's colour code repeats after this many seconds (8 x 8 steps of red and green)."""
CLOCK_BLUE = 97
"""Blue channel of every clock colour, which no state colour or series uses: finds the clock in a screenshot."""


def clock_color(t_ns: int) -> tuple[int, int, int]:
    """The colour of second ``t_ns // 1e9`` modulo :data:`CLOCK_PERIOD_S`: what the browser shows of the clock.

    A screenshot's clock colour gives the time the browser has drawn up to (:func:`clock_second`), so a
    test measures how far the page lags behind the station without reading text.
    """
    k = (int(t_ns) // 1_000_000_000) % CLOCK_PERIOD_S
    return (16 + 32 * (k % 8), 16 + 32 * (k // 8), CLOCK_BLUE)


def clock_second(rgb: tuple[int, int, int]) -> int:
    """Inverse of :func:`clock_color`: the second modulo :data:`CLOCK_PERIOD_S` (nearest step)."""
    r = min(7, max(0, round((rgb[0] - 16) / 32)))
    g = min(7, max(0, round((rgb[1] - 16) / 32)))
    return int(r + 8 * g)


def clock_markdown(t_ns: int) -> str:
    """The clock's words: a page that lags shows an old time here (compare with the wall clock)."""
    return (
        f"**station clock {local_clock(t_ns)}**, written every second. If it is behind the wall clock, "
        "this page is behind the beds: reload it."
    )
