"""Reading MCAP recordings back, finished or not.

- A finished file (summary and footer present) is read with mcap's seeking reader, in log-time order.
- A file whose writer was killed has no summary; the seeking reader rejects it. It is read with the
  non-seeking stream reader (``log_time_order=False``: records in file order), which yields every
  complete chunk and metadata record and stops at the torn tail. :func:`scan` says how many bytes
  were readable and why reading stopped; :func:`recover` writes a finished copy.

Several files are merged by log time (each file in its own order), so rotated files read as one.
"""

from __future__ import annotations

import collections
import heapq
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from google.protobuf.message import Message
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Header, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader

from musclemon.errors import DecodeError, RecordingError
from musclemon.messages import codec

TopicFilter = Callable[[str], bool]


def _message_classes() -> dict[str, type[Message]]:
    return {cls.DESCRIPTOR.full_name: cls for cls in codec.message_types()}


_CLASSES = _message_classes()


def message_class_for(schema_name: str) -> type[Message]:
    """The generated class of a musclemon schema name such as ``musclemon.v2.RawBatch``."""
    try:
        return _CLASSES[schema_name]
    except KeyError:
        raise RecordingError(f"schema {schema_name!r} is not a musclemon message type") from None


class SchemaVersionError(RecordingError):
    """A file recorded with another musclemon schema version than this musclemon reads."""


def _check_version(path: Path, schema_name: str, seen: set[str]) -> None:
    """Refuse a file of another schema version at its first such channel, naming both versions."""
    if schema_name in seen:
        return
    seen.add(schema_name)
    why = codec.version_mismatch(schema_name)
    if why is not None:
        raise SchemaVersionError(f"{path} was recorded with {why}")


@dataclass(frozen=True)
class RecordedMessage:
    """One message as stored: the exact bytes, its topic (the zenoh key) and both times (UTC ns)."""

    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes

    def decode(self) -> Message:
        """The message, validated by :func:`musclemon.messages.codec.decode` (:class:`DecodeError`)."""
        try:
            cls = message_class_for(self.schema_name)
        except RecordingError as exc:
            raise DecodeError(str(exc), key=self.topic) from None
        return codec.decode(self.data, cls, key=self.topic)


@dataclass
class RecordingInfo:
    """What one pass over a file found."""

    path: Path
    complete: bool
    file_bytes: int
    readable_bytes: int = 0
    message_count: int = 0
    topics: dict[str, tuple[str, int]] = field(default_factory=dict)  # topic -> (schema name, messages)
    topic_bytes: dict[str, int] = field(default_factory=dict)  # topic -> message payload bytes (uncompressed)
    start_log_time_ns: int | None = None
    end_log_time_ns: int | None = None
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    chunk_count: int = 0
    library: str = ""
    stopped_by: str = ""  # why reading stopped before the end ("" for a finished file)

    @property
    def lost_bytes(self) -> int:
        """Bytes after the last readable record (the open chunk of a killed writer)."""
        return max(0, self.file_bytes - self.readable_bytes)


def _open(path: Path):
    try:
        return open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"cannot read {path}: {exc.strerror or exc}") from None


def is_complete(path: str | Path) -> bool:
    """True if the file has its summary and footer (it was finished)."""
    p = Path(path)
    with _open(p) as f:
        try:
            return make_reader(f).get_summary() is not None
        except Exception:  # McapError, struct.error, EOFError...: mcap raises many kinds on torn files
            return False


def _check_magic(path: Path, f) -> None:
    head = f.read(8)
    f.seek(0)
    if head[:5] != b"\x89MCAP":
        raise RecordingError(f"{path} is not an MCAP file (starts with {head[:8]!r})")


class _Stream:
    """Records of a file in file order, stopping at a torn tail (remembered in ``stopped_by``)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.stopped_by = ""
        self.readable_bytes = 0
        self.chunk_count = 0

    def records(self, f) -> Iterator[object]:
        _check_magic(self.path, f)
        reader = StreamReader(f, emit_chunks=False, validate_crcs=True)
        it = iter(reader.records)
        while True:
            try:
                rec = next(it)
            except StopIteration:
                return
            except Exception as exc:  # EndOfFile, CRC, struct errors: the torn tail of a killed writer
                self.stopped_by = f"{type(exc).__name__}: {exc}".rstrip(": ")
                return
            if not isinstance(rec, McapMessage):
                # outside chunks the stream's position is exact; inside a chunk it is the chunk's end
                self.readable_bytes = f.tell()
            yield rec


def _iter_stream(path: Path, topic_filter: TopicFilter | None) -> Iterator[RecordedMessage]:
    """Messages of a file without its summary: mcap's non-seeking reader with ``log_time_order=False``
    (file order), which yields every complete chunk; the torn tail ends the iteration."""
    seen: set[str] = set()
    with _open(path) as f:
        _check_magic(path, f)
        it = iter(NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False))
        while True:
            try:
                sc, ch, rec = next(it)
            except StopIteration:
                return
            except Exception:  # EndOfFile, CRC, struct errors: the torn tail of a killed writer
                return
            _check_version(path, sc.name if sc else "", seen)
            if topic_filter is not None and not topic_filter(ch.topic):
                continue
            yield RecordedMessage(
                ch.topic, sc.name if sc else "", rec.log_time, rec.publish_time, rec.sequence, bytes(rec.data)
            )


def _iter_seeking(path: Path, topic_filter: TopicFilter | None) -> Iterator[RecordedMessage]:
    n = 0
    with _open(path) as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        seen: set[str] = set()
        for sc in summary.schemas.values() if summary is not None else ():
            _check_version(path, sc.name, seen)
        topics = None
        if topic_filter is not None and summary is not None:
            # only the wanted channels reach mcap's log-time queue, and mcap reads only the chunks that
            # hold them (its chunk indexes say which)
            topics = sorted({c.topic for c in summary.channels.values() if topic_filter(c.topic)})
            if not topics:
                return
        it = iter(reader.iter_messages(topics=topics, log_time_order=True))
        while True:
            try:
                sc, ch, rec = next(it)
            except StopIteration:
                return
            except Exception as exc:  # a CRC mismatch or a damaged chunk in a finished file
                raise RecordingError(
                    f"{path}: damaged after {n} messages ({type(exc).__name__}: {exc});"
                    " `musclemon mcap recover` keeps what is readable"
                ) from None
            n += 1
            if topic_filter is not None and not topic_filter(ch.topic):
                continue
            yield RecordedMessage(
                ch.topic, sc.name if sc else "", rec.log_time, rec.publish_time, rec.sequence, bytes(rec.data)
            )


def _iter_file(path: Path, topic_filter: TopicFilter | None, recover: bool | None) -> Iterator[RecordedMessage]:
    with _open(path) as f:
        _check_magic(path, f)
    if is_complete(path):
        yield from _iter_seeking(path, topic_filter)
    elif recover is False:
        raise RecordingError(f"{path} was not finished (its writer was killed?): read it with recover=True")
    else:
        yield from _iter_stream(path, topic_filter)


def read_messages(
    paths: str | Path | Iterable[str | Path],
    *,
    topic_filter: TopicFilter | None = None,
    recover: bool | None = None,
) -> Iterator[RecordedMessage]:
    """Messages of one or several files, merged by log time.

    Parameters
    ----------
    paths
        One file or several (rotated files of one session, or sessions to merge).
    topic_filter
        Keep only topics for which it returns True.
    recover
        ``None`` (default): read unfinished files by recovery; ``False``: refuse them
        (:class:`RecordingError`); ``True``: same as None.
    """
    ps = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
    if not ps:
        return iter(())
    if len(ps) == 1:
        return _iter_file(ps[0], topic_filter, recover)
    return heapq.merge(*(_iter_file(p, topic_filter, recover) for p in ps), key=lambda m: m.log_time_ns)


def unique(messages: Iterable[RecordedMessage], *, window: int = 100_000) -> Iterator[RecordedMessage]:
    """``messages`` without exact repeats (same topic, same bytes) among the last ``window`` of a topic.

    A logger restarted within a publisher's cache window receives the cache again, so the end of one
    file reappears at the start of the next; every musclemon message carries its publish time and
    ``batch_seq``, so equal bytes on a topic are the same message delivered twice.
    """
    seen: dict[str, tuple[collections.deque, set]] = {}
    for m in messages:
        d = seen.get(m.topic)
        if d is None:
            d = seen[m.topic] = (collections.deque(), set())
        order, keys_ = d
        h = hash(m.data)
        if h in keys_:
            continue
        order.append(h)
        keys_.add(h)
        if len(order) > window:
            keys_.discard(order.popleft())
        yield m


def read_metadata(path: str | Path) -> list[tuple[str, dict[str, str]]]:
    """Every metadata record of a file, in file order (finished or not).

    A finished file's metadata come through its summary's metadata index (no pass over the data);
    an unfinished one is scanned."""
    p = Path(path)
    if is_complete(p):
        with _open(p) as f:
            try:
                return [(m.name, dict(m.metadata)) for m in make_reader(f).iter_metadata()]
            except Exception:  # McapError, struct.error...: a damaged index is read the slow way below
                pass
    return scan(p).metadata


def scan(path: str | Path) -> RecordingInfo:
    """One pass over a file (finished or torn): topics, counts, times, metadata, where it stops."""
    p = Path(path)
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise RecordingError(f"cannot read {p}: {exc.strerror or exc}") from None
    info = RecordingInfo(path=p, complete=is_complete(p), file_bytes=size)
    stream = _Stream(p)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    counts: dict[str, int] = {}
    seen: set[str] = set()
    with _open(p) as f:
        for rec in stream.records(f):
            if isinstance(rec, Header):
                info.library = rec.library
            elif isinstance(rec, Schema):
                _check_version(p, rec.name, seen)
                schemas[rec.id] = rec.name
            elif isinstance(rec, Channel):
                channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
            elif isinstance(rec, McapMessage):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                counts[ch[0]] = counts.get(ch[0], 0) + 1
                info.topic_bytes[ch[0]] = info.topic_bytes.get(ch[0], 0) + len(rec.data)
                info.message_count += 1
                t = rec.log_time
                info.start_log_time_ns = t if info.start_log_time_ns is None else min(t, info.start_log_time_ns)
                info.end_log_time_ns = t if info.end_log_time_ns is None else max(t, info.end_log_time_ns)
            elif isinstance(rec, Metadata):
                info.metadata.append((rec.name, dict(rec.metadata)))
    info.readable_bytes = size if info.complete else stream.readable_bytes
    info.stopped_by = stream.stopped_by or ("" if info.complete else "no summary or footer")
    info.topics = {t: (next((s for tt, s in channels.values() if tt == t), ""), n) for t, n in counts.items()}
    for tt, s in channels.values():
        info.topics.setdefault(tt, (s, 0))
    if info.complete:
        with _open(p) as f:
            summary = make_reader(f).get_summary()
            info.chunk_count = len(summary.chunk_indexes) if summary is not None else 0
    return info


def overview(path: str | Path) -> tuple[int | None, int | None, set[str]]:
    """(first log time, last log time, topics) of a file: from its summary when finished (no data read),
    else by :func:`scan`."""
    p = Path(path)
    if is_complete(p):
        with _open(p) as f:
            summary = make_reader(f).get_summary()
        seen: set[str] = set()
        for sc in summary.schemas.values() if summary is not None else ():
            _check_version(p, sc.name, seen)
        if summary is not None and summary.statistics is not None:
            st = summary.statistics
            topics = {c.topic for c in summary.channels.values()}
            if st.message_count == 0:
                return None, None, topics
            return st.message_start_time, st.message_end_time, topics
    info = scan(p)
    return info.start_log_time_ns, info.end_log_time_ns, set(info.topics)


def recover(src: str | Path, dst: str | Path) -> RecordingInfo:
    """Write a finished copy of ``src`` (torn or not) to ``dst``: every readable message and metadata
    record, with the same topics and schemas. Returns :func:`scan` of ``dst``."""
    from musclemon.recording.writer import RecordingWriter

    src_p, dst_p = Path(src), Path(dst)
    if src_p.resolve() == dst_p.resolve():
        raise RecordingError(f"recover {src_p}: the output must be another file")
    stream = _Stream(src_p)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    with RecordingWriter(dst_p, chunk_duration_s=3600.0, chunk_size_bytes=1024 * 1024) as out, _open(src_p) as f:
        for rec in stream.records(f):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec.name
            elif isinstance(rec, Channel):
                channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
            elif isinstance(rec, Metadata):
                out.add_metadata(rec.name, dict(rec.metadata))
            elif isinstance(rec, McapMessage):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                out.write(
                    ch[0],
                    message_class_for(ch[1]),
                    bytes(rec.data),
                    log_time_ns=rec.log_time,
                    publish_time_ns=rec.publish_time,
                    sequence=rec.sequence,
                )
    return scan(dst_p)
