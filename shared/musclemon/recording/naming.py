"""File names of recordings: ``musclemon_<ward>_<UTC start>.mcap``.

The start time is UTC with milliseconds, ``20261214T043012.345Z``, so names sort in time order and a
file says where and when it began without being opened. A name already taken gets ``-1``, ``-2``...
"""

from __future__ import annotations

import re
from datetime import UTC, datetime
from pathlib import Path

from musclemon.errors import RecordingError
from musclemon.ids import validate_id

PREFIX = "musclemon_"
SUFFIX = ".mcap"
_NAME_RE = re.compile(r"^musclemon_(?P<ward>.+)_(?P<ts>\d{8}T\d{6}\.\d{3}Z)(?:-(?P<n>\d+))?\.mcap$")


def _stamp(start_ns: int) -> str:
    t = datetime.fromtimestamp(start_ns // 1_000_000_000, tz=UTC)
    ms = (start_ns // 1_000_000) % 1000
    return f"{t:%Y%m%dT%H%M%S}.{ms:03d}Z"


def recording_name(ward: str, start_ns: int, n: int = 0) -> str:
    """The file name of a recording of ``ward`` that began at ``start_ns`` (UTC, ns since the epoch)."""
    validate_id(ward, what="ward")
    tail = f"-{n}" if n else ""
    return f"{PREFIX}{ward}_{_stamp(start_ns)}{tail}{SUFFIX}"


def unused_path(folder: Path, ward: str, start_ns: int) -> Path:
    """A path in ``folder`` for a new recording that does not exist yet."""
    for n in range(1000):
        p = folder / recording_name(ward, start_ns, n)
        if not p.exists():
            return p
    raise RecordingError(f"{folder}: 1000 recordings of ward {ward!r} started at {_stamp(start_ns)}")


def parse_recording_name(name: str | Path) -> tuple[str, datetime]:
    """``(ward, UTC start)`` of a recording's file name; :class:`RecordingError` for other names."""
    m = _NAME_RE.match(Path(name).name)
    if not m:
        raise RecordingError(f"{Path(name).name!r} is not a recording name (musclemon_<ward>_<UTC start>.mcap)")
    ts = datetime.strptime(m.group("ts"), "%Y%m%dT%H%M%S.%fZ").replace(tzinfo=UTC)
    return m.group("ward"), ts


def recordings_of(folder: Path, ward: str) -> list[Path]:
    """The recordings of ``ward`` in ``folder``, oldest first."""
    out = []
    for p in folder.glob(f"{PREFIX}*{SUFFIX}"):
        try:
            w, ts = parse_recording_name(p)
        except RecordingError:
            continue
        if w == ward:
            n = int(_NAME_RE.match(p.name).group("n") or 0)  # type: ignore[union-attr]  # parsed above
            out.append((ts, n, p))  # by the counter, not the name: "-1.mcap" sorts before ".mcap"
    return [p for _, _, p in sorted(out)]
