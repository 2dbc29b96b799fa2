"""Which recorded messages a replay publishes, re-marked as replayed, read ahead of the clock.

Selection and re-marking are pure (tested without a bus); :class:`Prefetch` reads and marks the
timeline on its own thread into a bounded queue that the publishing loop drains.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator

from musclemon import keys
from musclemon.errors import DecodeError, KeyParseError, MusclemonError
from musclemon.keys import Stream
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import RecordedMessage
from musclemon.recording.estimates import read_merged
from musclemon.recording.reader import overview
from musclemon.replay.config import ReplayConfig

DEFAULT_STREAMS = (Stream.RAW, Stream.SETUP)


def _default_selected(topic: str) -> bool:
    try:
        p = keys.parse_key(topic)
    except KeyParseError:
        return False
    return p.kind == "stream" and p.stream in DEFAULT_STREAMS


def make_topic_filter(cfg: ReplayConfig):
    """Which recorded topics to replay: ``--keys`` (matched on the recorded key), else raw + setup or all."""
    expr = None
    if cfg.keys_expr:
        import zenoh

        expr = zenoh.KeyExpr(cfg.keys_expr)

    def keep(topic: str) -> bool:
        if expr is not None:
            try:
                import zenoh

                if not expr.intersects(zenoh.KeyExpr(topic)):
                    return False
            except Exception:
                return False
            return True
        return True if cfg.all_streams else _default_selected(topic)

    return keep


def remap_key(key: str, *, ward: str | None, beds: dict[str, str]) -> str:
    """``key`` with its ward and bed replaced (``--remap-ward``, ``--remap-bed``); built by musclemon.keys."""
    if ward is None and not beds:
        return key
    p = keys.parse_key(key)
    w = ward or p.ward
    bed = beds.get(p.bed, p.bed) if p.bed is not None else None
    if p.kind == "stream":
        return keys.bed_stream_key(w, bed, p.stream)
    if p.kind == "bed_status":
        return keys.bed_status_key(w, bed, p.service)
    if p.kind == "service_status":
        return keys.service_status_key(w, p.service, p.instance)
    if p.kind == "service_event":
        return keys.service_event_key(w, p.service, p.instance)
    raise KeyParseError(f"key {key!r}: {p.kind} keys are not replayed")


def mark_replayed(
    m: RecordedMessage, *, ward: str | None = None, beds: dict[str, str] | None = None
) -> tuple[str, bytes]:
    """The key and payload to publish for a recorded message: header.mode = REPLAY (and remapped ids);
    every other field as recorded. Raises :class:`DecodeError` for a payload that does not decode."""
    beds = beds or {}
    msg = m.decode()
    h = msg.header
    h.mode = pb.GENERATION_MODE_REPLAY
    if ward is not None and h.ward:
        h.ward = ward
    if h.bed and h.bed in beds:
        h.bed = beds[h.bed]
    return remap_key(m.topic, ward=ward, beds=beds), codec.encode(msg)


# ---- the timeline -------------------------------------------------------------------------------


def window(cfg: ReplayConfig) -> tuple[int, int | None, int, set[str]]:
    """(first log time to replay, last one or None, last log time of the files, topics of the files)."""
    starts, ends, topics = [], [], set()
    for f in cfg.files:
        t_start, t_end, ts = overview(f)
        topics |= ts
        if t_start is not None:
            starts.append(t_start)
            ends.append(t_end)
    if not starts:
        raise MusclemonError(f"no messages in {', '.join(str(f) for f in cfg.files)}")
    start = min(starts) + int(cfg.start_offset_s * 1e9)
    end = None if cfg.duration_s is None else start + int(cfg.duration_s * 1e9)
    return start, end, max(ends), topics


def timeline(cfg: ReplayConfig, topic_filter, start: int, end: int | None) -> Iterator[RecordedMessage]:
    for m in read_merged(cfg.files, cfg.estimate_files, topic_filter=topic_filter):
        if m.log_time_ns < start:
            continue
        if end is not None and m.log_time_ns > end:
            return
        yield m


def is_stream(topic: str, stream: Stream) -> bool:
    """True if ``topic`` is a bed's ``stream`` key."""
    try:
        p = keys.parse_key(topic)
    except KeyParseError:
        return False
    return p.kind == "stream" and p.stream == stream


_END = object()


class Prefetch:
    """Reads and marks the timeline on a thread, ahead of the clock: mcap parses a whole chunk at once,
    which must not happen while a message is due. Items: (log_time_ns, key, payload)."""

    def __init__(self, cfg: ReplayConfig, topic_filter, start: int, end: int | None, stop: threading.Event) -> None:
        self.q: queue.Queue = queue.Queue(maxsize=4096)
        self.skipped = 0
        self.error: BaseException | None = None
        self._stop = stop
        self._args = (cfg, topic_filter, start, end)
        self._thread = threading.Thread(target=self._run, daemon=True, name="replay-read")
        self._thread.start()

    def _run(self) -> None:
        cfg, topic_filter, start, end = self._args
        try:
            for m in timeline(cfg, topic_filter, start, end):
                try:
                    key, data = mark_replayed(m, ward=cfg.remap_ward, beds=cfg.remap_beds)
                except (DecodeError, KeyParseError):
                    self.skipped += 1
                    continue
                if not self._put((m.log_time_ns, key, data)):
                    return
        except BaseException as exc:  # a damaged file: re-raised in the publishing thread
            self.error = exc
        self._put(_END)

    def _put(self, item: object) -> bool:
        """Queue ``item``, waiting while the queue is full; False if ``stop`` came first."""
        while not self._stop.is_set():
            try:
                self.q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def __iter__(self):
        while True:
            try:
                item = self.q.get(timeout=0.2)
            except queue.Empty:
                if self._stop.is_set():
                    return
                continue
            if item is _END:
                if self.error is not None:
                    raise self.error
                return
            yield item
