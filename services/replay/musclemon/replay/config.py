"""What a replay is asked to do (:class:`ReplayConfig`) and what it did (:class:`ReplayStats`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class ReplayConfig:
    files: list[Path]
    zenoh: Any = None
    rate: float = 1.0
    loop: bool = False
    start_offset_s: float = 0.0
    duration_s: float | None = None
    keys_expr: str | None = None
    remap_ward: str | None = None
    remap_beds: dict[str, str] = field(default_factory=dict)
    as_fast_as_possible: bool = False
    all_streams: bool = False
    wait_subscribers_s: float = 0.0
    wait_alive: list[str] = field(default_factory=list)  # services whose liveliness token must be up first
    linger_s: float = 1.0
    preroll_s: float = 0.5
    progress: bool | None = None  # None: when stderr is a terminal
    keyboard: bool | None = None  # None: when stdin is a terminal
    raw_cache: int = 1000
    allow_truncated: bool = False  # replay the readable part of an unfinished file instead of refusing it
    estimate_files: list[Path] = field(default_factory=list)  # recomputed estimates merged in (set by run())


@dataclass
class ReplayStats:
    """What a replay did: messages published (per key in ``topics``), skipped, passes, timing."""

    messages: int = 0
    topics: dict[str, int] = field(default_factory=dict)  # messages per published key
    skipped_decode_errors: int = 0
    loops: int = 0
    elapsed_s: float = 0.0
    lateness_ns: list[int] = field(default_factory=list)  # actual − due, per message (timed replays)

    def percentile_ms(self, q: float) -> float:
        if not self.lateness_ns:
            return float("nan")
        xs = sorted(self.lateness_ns)
        i = min(len(xs) - 1, max(0, math.ceil(q / 100.0 * len(xs)) - 1))
        return xs[i] / 1e6
