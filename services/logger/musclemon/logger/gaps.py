"""Gap detection from the messages' own counters: ``header.batch_seq`` per key and source.

Zenoh's AdvancedSubscriber delivers each publisher's samples in order and fills holes from the
publisher's cache; what it cannot fill never arrives. So a jump of ``batch_seq`` from one written
message to the next of the same (key, source) is a loss for good, and its exact range is known. A
smaller ``batch_seq`` means the publisher restarted its count (or a replay looped): no gap. But not
quite always in order: when the subscriber starts under load, the reply to its history query can come
after the first live samples. A smaller ``batch_seq`` published *before* the last message (live mode)
is such a late message (:meth:`GapTracker.late`), not a restart: the count goes on from the last.

The tracker can be seeded from the newest earlier recording of the ward, so that a logger restarted
after the publisher's cache window records the hole between its files instead of starting blind.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from musclemon.errors import RecordingError
from musclemon.keys import Stream, parse_key
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import read_messages
from musclemon.recording.naming import recordings_of

GAP_STREAMS = frozenset({Stream.RAW, Stream.KINEMATICS, Stream.MUSCLES, Stream.SUMMARY, Stream.CUE})
"""Streams whose messages are counted without holes (a jump is a loss)."""


@dataclass(frozen=True)
class Gap:
    key: str
    source: str
    first_seq: int  # first missing batch_seq
    last_seq: int  # last missing batch_seq

    @property
    def count(self) -> int:
        return self.last_seq - self.first_seq + 1


def tracked(key: str) -> bool:
    """True for keys of the gap-free data streams (raw, kinematics, muscles, summary, cue)."""
    try:
        p = parse_key(key)
    except ValueError:
        return False
    return p.kind == "stream" and p.stream in GAP_STREAMS


class GapTracker:
    """Last ``batch_seq`` seen per (key, source); :meth:`see` returns the gap a new message reveals."""

    def __init__(self) -> None:
        self._last: dict[tuple[str, str], int] = {}
        self._last_publish_ns: dict[tuple[str, str], int] = {}  # 0: unknown (seeded from a file)

    def late(self, key: str, header: pb.Header) -> bool:
        """A live message behind the last one of its (key, source), published before it: delivered late
        (not a restart, whose first message is published after the last). A replay re-sends recorded
        publish times, so its step back is a loop, not late. A late message is not :meth:`see`n."""
        if header.mode == pb.GENERATION_MODE_REPLAY:
            return False
        k = (key, header.source)
        last = self._last.get(k)
        t = header.publish_time_ns
        return last is not None and header.batch_seq <= last and 0 < t < self._last_publish_ns.get(k, 0)

    def see(self, key: str, source: str, batch_seq: int, publish_time_ns: int = 0) -> Gap | None:
        k = (key, source)
        last = self._last.get(k)
        self._last[k] = batch_seq
        self._last_publish_ns[k] = publish_time_ns
        if last is None or batch_seq <= last:
            return None
        if batch_seq == last + 1:
            return None
        return Gap(key, source, last + 1, batch_seq - 1)

    def seed(self, key: str, source: str, batch_seq: int) -> None:
        k = (key, source)
        self._last[k] = max(batch_seq, self._last.get(k, -1))

    def __len__(self) -> int:
        return len(self._last)

    def seed_from_folder(self, folder: Path, ward: str) -> Path | None:
        """Seed from the newest recording of ``ward`` in ``folder`` (finished or torn); its path, or None.

        Reads only the tracked streams' headers. An unreadable file is skipped (the caller records it).
        """
        files = recordings_of(folder, ward)
        if not files:
            return None
        newest = files[-1]
        try:
            for m in read_messages(newest, topic_filter=tracked):
                h = peek_header(m.data)
                if h is not None:
                    self.seed(m.topic, h.source, h.batch_seq)
        except RecordingError:
            return None
        return newest


def peek_header(data: bytes) -> pb.Header | None:
    """The Header of a serialized musclemon message without parsing the rest (None if there is none).

    Every message has ``Header header = 1`` and the codec serializes in field order, so the payload
    starts with tag 0x0A and the header's length (a varint).
    """
    if len(data) < 2 or data[0] != 0x0A:
        return None
    n = 0
    shift = 0
    i = 1
    while i < len(data) and i < 6:
        b = data[i]
        n |= (b & 0x7F) << shift
        i += 1
        if not b & 0x80:
            break
        shift += 7
    else:
        return None
    if i + n > len(data):
        return None
    try:
        return pb.Header.FromString(data[i : i + n])
    except Exception:  # google.protobuf DecodeError and friends
        return None
