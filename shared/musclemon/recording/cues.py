"""The set-end cues of a recording (docs/adr/0094-set-end-cues.md): each cue once, raised and cleared.

The estimator publishes a ``Cue`` when it raises a cue and again when it clears it; the logger
records both on the bed's ``cue`` key. :func:`read_cues` pairs them up again.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from musclemon import keys
from musclemon.errors import DecodeError, KeyParseError
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording.reader import read_messages, unique


@dataclass
class RecordedCue:
    """One cue of one bed: the message that raised it (with its times, device clock) and, once cleared,
    the message that cleared it; ``raised_utc_ns``/``cleared_utc_ns`` are their publish times (UTC; None
    when the recording does not hold that message)."""

    ward: str
    bed: str
    raised: pb.Cue
    raised_utc_ns: int | None
    cleared: pb.Cue | None = None
    cleared_utc_ns: int | None = None

    @property
    def standing(self) -> bool:
        """Not cleared by the end of the recording."""
        return self.cleared is None


def _is_cue_topic(topic: str) -> bool:
    try:
        p = keys.parse_key(topic)
    except KeyParseError:
        return False
    return p.kind == "stream" and p.stream == keys.Stream.CUE


def read_cues(paths: str | Path | Iterable[str | Path], *, undecodable: list[str] | None = None) -> list[RecordedCue]:
    """Every cue of one or several recordings, in the order they were raised (:func:`pair_cues`).

    A message that fails to decode is left out, and why is appended to ``undecodable`` when given (the
    report says so).
    """

    def events() -> Iterator[tuple[str, str, pb.Cue, int | None]]:
        for m in unique(read_messages(paths, topic_filter=_is_cue_topic)):
            try:
                cue = m.decode()
            except DecodeError as exc:
                if undecodable is not None:
                    undecodable.append(str(exc))
                continue
            assert isinstance(cue, pb.Cue)
            p = keys.parse_key(m.topic)
            yield p.ward, p.bed or "", cue, int(cue.header.publish_time_ns) or m.log_time_ns

    return pair_cues(events())


def pair_cues(events: Iterable[tuple[str, str, pb.Cue, int | None]]) -> list[RecordedCue]:
    """Each cue once, from its raise and clear events ``(ward, bed, cue, UTC ns or None)`` in order.

    A clear without its raise (a recording that began while the cue stood) is listed with the clear's
    copy of the raised fields.
    """
    out: list[RecordedCue] = []
    open_: dict[tuple, RecordedCue] = {}
    for ward, bed, cue, t_utc in events:
        ident = (ward, bed, cue.kind, cue.set_number, cue.repetition_number, cue.raised_t_device_ns)
        if cue.active:
            rc = RecordedCue(ward, bed, cue, t_utc)
            open_[ident] = rc
            out.append(rc)
            continue
        rc = open_.pop(ident, None)
        if rc is None:
            raised = pb.Cue()
            raised.CopyFrom(cue)
            raised.active, raised.cleared_t_device_ns = True, 0
            rc = RecordedCue(ward, bed, raised, None)
            out.append(rc)
        rc.cleared, rc.cleared_utc_ns = cue, t_utc
    return out
