"""The logger's file side: received samples → MCAP files, rotation, gap events, disk errors.

No zenoh here: :mod:`musclemon.logger.main` hands every sample over as ``(key, bytes, log_time_ns)``
from one thread. The bytes are stored unchanged; only the header is parsed (to check the type, take
the publish time and count gaps).

Failure of the file system (full disk, folder not writable) never ends the service: the file is
abandoned (it stays recoverable), the status turns ERROR naming path and reason, a ``disk_error``
event goes on the bus, messages wait in a bounded buffer, and a new file is tried every
``retry_s``. Messages that overflow the buffer are counted; when writing resumes, the jump in their
``batch_seq`` becomes a ``gap`` event in the new file and a ``dropped`` event gives the count.
"""

from __future__ import annotations

import collections
import logging
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from google.protobuf.message import Message

from musclemon import keys
from musclemon._version import __version__
from musclemon.bus.service import Counters
from musclemon.contract import Topic, topic_for_key
from musclemon.errors import DecodeError, KeyParseError, RecordingError
from musclemon.logger.backfill import MAX_IN_FLIGHT, BackfillBook, Settled
from musclemon.logger.gaps import Gap, GapTracker, peek_header, tracked
from musclemon.logger.setups import SetupBook
from musclemon.messages import SCHEMA_VERSION, codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.model.version import model_version
from musclemon.recording import METADATA_NAME, SETUP_METADATA_PREFIX, RecordingWriter
from musclemon.recording.naming import unused_path
from musclemon.recording.policy import DEFAULT_POLICY, EstimatePolicy, policy_metadata, records_key

log = logging.getLogger(__name__)
SERVICE = "logger"


@dataclass
class RecorderSettings:
    """What the recorder needs; sizes in bytes, durations in seconds."""

    out_dir: Path
    ward: str
    instance: str
    keys_expr: str
    record_estimates: EstimatePolicy = DEFAULT_POLICY  # which streams are written (musclemon.recording.policy)
    rotate_bytes: int = 256 * 1024 * 1024
    rotate_s: float = 3600.0
    chunk_size_bytes: int = 256 * 1024
    chunk_duration_s: float = 0.5
    retry_s: float = 5.0
    buffer_messages: int = 200_000
    resume: bool = True
    backfill: bool = False  # hold gaps open for a query of the publishers' caches (the service sets it)
    backfill_max_queries: int = MAX_IN_FLIGHT  # cache queries out at once
    setup_retry_s: float = 5.0  # a bed seen without its setup is asked for again this often
    extra_metadata: dict[str, str] = field(default_factory=dict)


class Recorder:
    """Writes what the bus delivers into rotating MCAP files; see the module docstring."""

    def __init__(
        self,
        settings: RecorderSettings,
        counters: Counters,
        *,
        publish_event: Callable[[pb.Event], None] | None = None,
        mono_ns: Callable[[], int] = time.monotonic_ns,
        utc_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.s = settings
        self.counters = counters
        self._publish_event = publish_event
        self._mono = mono_ns
        self._utc = utc_ns
        self.source = f"{SERVICE}/{settings.instance}"
        self.status_key = keys.service_status_key(settings.ward, SERVICE, settings.instance)
        self.event_key = keys.service_event_key(settings.ward, SERVICE, settings.instance)
        self.writer: RecordingWriter | None = None
        self.files: list[Path] = []
        self.error: str = ""
        self._file_started_mono = 0
        self._next_retry_mono = 0
        # (key, payload, log time, seen): seen by the gap tracker already (or recovered from a cache), not again
        self._buffer: collections.deque[tuple[str, bytes, int, bool]] = collections.deque()
        # samples in the open chunk: on a write error they go back to the buffer, so a failing disk
        # loses nothing that the buffer can hold
        self._unflushed: list[tuple[str, bytes, int, bool]] = []
        self._chunks_seen = 0
        self._dropped = 0
        self._event_seq = 0
        self._gaps = GapTracker()
        self.backfill = BackfillBook(max_in_flight=settings.backfill_max_queries)
        self.setups = SetupBook(retry_ns=int(settings.setup_retry_s * 1e9))
        self._key_facts: dict[str, _KeyFacts] = {}  # per contract key, parsed once
        self._warned_keys: set[str] = set()
        self._policy_keeps: dict[str, bool] = {}  # key -> written under the ward's policy
        self.resumed_from: Path | None = None

    # ---- lifecycle ----------------------------------------------------------------------------

    def start(self) -> None:
        """Seed the gap tracker from the previous recording, then open the first file."""
        if self.s.resume and self.s.out_dir.is_dir():
            self.resumed_from = self._gaps.seed_from_folder(self.s.out_dir, self.s.ward)
        self._open_file()

    def close(self) -> None:
        """Write what is buffered (if the disk allows) and finish the file."""
        if self.writer is None and self._buffer:
            self._open_file()
        if self.writer is not None:
            self._drain_buffer()
        for settled in self.backfill.settle_all():
            self._record_settled(settled, self._utc(), why="the logger stopped before its cache query ended")
        w = self.writer
        if w is None:
            return
        self._record_missing_setups()
        self._record_event("file_closed", text=f"{w.path.name}: {w.message_count} messages, shutdown")
        try:
            w.close()
        except RecordingError as exc:
            self._fail(exc)
        self.writer = None

    # ---- input --------------------------------------------------------------------------------

    def handle(self, key: str, data: bytes, log_time_ns: int) -> None:
        """One sample from the bus. Never raises: problems are counted and recorded as events."""
        if key == self.status_key or key == self.event_key:
            return  # written directly by write_own(); the bus echo is not stored twice
        self.counters.add("messages_received")
        kept = self._policy_keeps.get(key)
        if kept is None:
            kept = self._policy_keeps[key] = records_key(self.s.record_estimates, key)
        if not kept:
            self.counters.add("messages_not_recorded")  # left out by the ward's policy: readers recompute them
            return
        if self.writer is None:
            self._buffer_or_drop(key, data, log_time_ns)
            return
        self._write_sample(key, data, log_time_ns)

    def handle_setup_reply(self, key: str, data: bytes, log_time_ns: int) -> None:
        """A reply to the logger's setup query at start. A queryable that answers on the query's own
        (wildcard) key expression is accepted: the key is rebuilt from the Setup's header."""
        if "*" in key:
            h = peek_header(data)
            try:
                if h is None or not h.bed:
                    raise KeyParseError(f"setup reply on {key!r} names no bed in its header")
                key = keys.setup_key(h.ward or self.s.ward, h.bed)
            except (KeyParseError, ValueError) as exc:
                self.counters.add("unknown_keys")
                self._record_event("unknown_key", key=key, text=str(exc), log_ns=log_time_ns)
                return
        self.handle(key, data, log_time_ns)

    def handle_miss(self, source: str, nb: int, key: str, log_time_ns: int) -> None:
        """Zenoh's sample-miss listener: ``nb`` samples of publisher ``source`` are lost for good."""
        self.counters.add("zenoh_missed_samples", nb)
        self._record_event(
            "miss",
            key=key,
            text=f"zenoh: {nb} samples of publisher {source} could not be recovered",
            log_ns=log_time_ns,
        )

    def setup_requests(self) -> list[str]:
        """The beds whose setup to ask for now (:class:`SetupBook`): seen without one."""
        beds = self.setups.due(self._mono())
        self.counters.add("setup_queries", len(beds))
        return beds

    def missing_setups(self) -> list[str]:
        """The beds with messages in the open file but no setup in it."""
        return self.setups.missing_in_file() if self.writer is not None else []

    def backfill_requests(self) -> list[tuple[str, int]]:
        """(key, query id) of the cache queries to send now (:class:`BackfillBook`)."""
        reqs = self.backfill.requests()
        self.counters.add("backfill_queries", len(reqs))
        return reqs

    def handle_backfill(self, key: str, data: bytes, log_time_ns: int) -> None:
        """A message from a publisher's cache: written when it fills an open gap, else dropped (already here)."""
        header = peek_header(data)
        if header is None or not self.backfill.offer(key, header.source, header.batch_seq):
            self.counters.add("backfill_unneeded")
            return
        self.counters.add("messages_recovered")
        # logged at its publish time, so that readers (merging by log time) and replays see the stream in
        # order; the `recovered` event says when it came
        self._write_sample(key, data, header.publish_time_ns or log_time_ns, seen=True)

    def backfill_done(self, key: str, query: int, log_time_ns: int) -> None:
        """The cache query ``query`` of ``key`` ended: what is still missing is lost for good."""
        for settled in self.backfill.settle(key, query):
            self._record_settled(settled, log_time_ns, why="not in any publisher's cache")

    def write_own(self, key: str, msg: Message) -> None:
        """A message the logger itself publishes (its status), written straight into the file."""
        if self.writer is None:
            return
        try:
            self.writer.write_message(key, msg, log_time_ns=self._utc())
        except RecordingError as exc:
            self._fail(exc)

    def tick(self) -> None:
        """Called often (each loop turn): close old chunks, rotate by time, retry after an error."""
        now = self._mono()
        if self.writer is None:
            if now >= self._next_retry_mono:
                self._open_file()
                if self.writer is not None:
                    self._drain_buffer()
            return
        try:
            if self.writer.maybe_flush(now):
                self._chunks_seen = self.writer.chunks_closed
                self._unflushed.clear()
        except RecordingError as exc:
            self._fail(exc)
            return
        if now - self._file_started_mono >= self.s.rotate_s * 1e9:
            self._rotate("duration")

    # ---- status -------------------------------------------------------------------------------

    @property
    def level(self) -> int:
        return pb.LEVEL_ERROR if self.error else pb.LEVEL_INFO

    @property
    def text(self) -> str:
        if self.error:
            return f"{self.error}; retrying every {self.s.retry_s:g} s, {len(self._buffer)} messages waiting"
        w = self.writer
        return f"recording {w.path}" if w is not None else "not recording"

    def gauges(self) -> dict[str, float]:
        w = self.writer
        return {
            "buffered_messages": float(len(self._buffer)),
            "file_bytes": float(w.bytes_written if w else 0),
            "file_messages": float(w.message_count if w else 0),
        }

    # ---- internals ----------------------------------------------------------------------------

    def _write_sample(self, key: str, data: bytes, log_time_ns: int, *, seen: bool = False) -> None:
        """Write one message; ``seen``: the gap tracker has had it already (a rewrite) or must not (recovered)."""
        try:
            facts = self._facts(key)
        except KeyParseError as exc:
            self.counters.add("unknown_keys")
            if key not in self._warned_keys:
                self._warned_keys.add(key)
                self._record_event("unknown_key", key=key, text=str(exc), log_ns=log_time_ns)
            return
        topic = facts.topic
        header = peek_header(data)
        problem = _header_problem(header, topic.schema_name)
        if problem:
            self.counters.add("decode_errors")
            if key not in self._warned_keys:
                self._warned_keys.add(key)
                self._record_event(
                    "decode_error",
                    key=key,
                    text=f"{problem} ({len(data)} bytes); later ones are only counted",
                    log_ns=log_time_ns,
                )
            return
        assert header is not None
        if facts.tracked and not seen and self._gaps.late(key, header):
            # logged at its publish time, where it belongs, so that readers merging by log time see the
            # stream in order (as a message recovered from a cache is); it may fill an open gap
            self.counters.add("late_messages")
            if self.backfill.offer(key, header.source, header.batch_seq):
                self.counters.add("messages_recovered")
            log_time_ns, seen = header.publish_time_ns, True
        if facts.tracked and not seen:
            gap = self._gaps.see(key, header.source, header.batch_seq, header.publish_time_ns)
            if gap is not None:
                if self.s.backfill:
                    self.counters.add("gaps_detected")
                    self.backfill.add(gap)  # settled (recovered or recorded lost) when its cache query ends
                else:
                    self._record_gap(gap, log_time_ns)
        bed = facts.bed
        if topic.message is pb.Setup:
            self._remember_setup(bed, key, data)
        if bed:
            self.setups.saw(bed)
        w = self.writer
        if w is None:  # a gap event's write failed just now
            self._buffer_or_drop(key, data, log_time_ns, seen=True)
            return
        try:
            w.write(
                key,
                topic.message,
                data,
                log_time_ns=log_time_ns,
                publish_time_ns=header.publish_time_ns or log_time_ns,
                sequence=header.batch_seq,
            )
        except RecordingError as exc:
            self._unflushed.append((key, data, log_time_ns, True))
            self._fail(exc)
            return
        if w.chunks_closed != self._chunks_seen:
            self._chunks_seen = w.chunks_closed
            self._unflushed.clear()
        else:
            self._unflushed.append((key, data, log_time_ns, True))
        self.counters.add("messages_written")
        self.counters.add("bytes_written", len(data))
        if w.bytes_written >= self.s.rotate_bytes:
            self._rotate("size")

    def _facts(self, key: str) -> _KeyFacts:
        """The topic, bed and gap tracking of a key (:class:`KeyParseError` outside the contract)."""
        facts = self._key_facts.get(key)
        if facts is None:
            facts = self._key_facts[key] = _KeyFacts(topic_for_key(key), keys.parse_key(key).bed or "", tracked(key))
        return facts

    def _remember_setup(self, bed: str, key: str, data: bytes) -> None:
        try:
            msg = codec.decode(data, pb.Setup, key=key)
        except DecodeError:
            return
        if self.setups.got(bed, msg):
            self._write_setup_metadata(bed, msg)

    def _record_missing_setups(self) -> None:
        """Before a file closes: a ``setup_missing`` event for each bed in it without its setup."""
        for bed in self.missing_setups():
            self.counters.add("setups_missing")
            self._record_event(
                "setup_missing",
                key=keys.setup_key(self.s.ward, bed),
                text=f"bed {bed}: this file holds its messages but not its setup (no acquisition answered "
                "the setup query); it cannot be recomputed from this file alone",
            )

    def _write_setup_metadata(self, bed: str, msg: pb.Setup) -> None:
        if self.writer is None:
            return
        try:
            self.writer.add_metadata(
                SETUP_METADATA_PREFIX + bed,
                {"toml": msg.toml, "sha256": msg.sha256, "revision": str(msg.revision), "origin": msg.origin},
            )
        except RecordingError as exc:
            self._fail(exc)

    def _buffer_or_drop(self, key: str, data: bytes, log_time_ns: int, *, seen: bool = False) -> None:
        if len(self._buffer) < self.s.buffer_messages:
            self._buffer.append((key, data, log_time_ns, seen))
        else:
            self._dropped += 1
            self.counters.add("messages_dropped")

    def _drain_buffer(self) -> None:
        if self._dropped:
            n, self._dropped = self._dropped, 0
            self._record_event("dropped", text=f"{n} messages dropped while the disk could not be written")
        while self._buffer and self.writer is not None:
            key, data, t, seen = self._buffer.popleft()
            self._write_sample(key, data, t, seen=seen)

    def _open_file(self) -> None:
        start = self._utc()
        try:
            try:
                self.s.out_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise RecordingError(f"cannot create folder {self.s.out_dir}: {exc.strerror or exc}") from None
            path = unused_path(self.s.out_dir, self.s.ward, start)
            w = RecordingWriter(
                path, chunk_size_bytes=self.s.chunk_size_bytes, chunk_duration_s=self.s.chunk_duration_s
            )
            self.writer = w
            self._chunks_seen = 0
            self._unflushed.clear()
            w.add_metadata(METADATA_NAME, self._file_metadata(start))
            self.setups.new_file()
            for bed, msg in sorted(self.setups.setups.items()):
                self._write_setup_metadata(bed, msg)
        except RecordingError as exc:
            self._fail(exc)
            return
        if self.writer is None:
            return
        self._file_started_mono = self._mono()
        self.files.append(self.writer.path)
        self.counters.add("files_opened")
        if self.error:
            log.warning("writing again: %s", self.writer.path)
        self.error = ""
        prev = self.files[-2].name if len(self.files) > 1 else (self.resumed_from.name if self.resumed_from else "")
        self._record_event("file_opened", text=f"{self.writer.path.name}" + (f" after {prev}" if prev else ""))

    def _rotate(self, why: str) -> None:
        w = self.writer
        if w is None:
            return
        self._record_missing_setups()
        self._record_event("file_closed", text=f"{w.path.name}: {w.message_count} messages, rotation by {why}")
        try:
            w.close()
        except RecordingError as exc:
            self._fail(exc)
            return
        self._unflushed.clear()
        self.writer = None
        self.counters.add("rotations")
        self._open_file()

    def _fail(self, exc: RecordingError) -> None:
        msg = str(exc)
        first = not self.error
        self.error = msg
        self.counters.add("write_errors")
        if self.writer is not None:
            self.writer.abandon()
            self.writer = None
        if self._unflushed:  # the open chunk never reached the disk: write it again later
            self.counters.add("messages_rewritten", len(self._unflushed))
            self._buffer.extendleft(reversed(self._unflushed))
            self._unflushed.clear()
        self._chunks_seen = 0
        self._next_retry_mono = self._mono() + int(self.s.retry_s * 1e9)
        if first:
            log.error("%s", msg)
            print(f"logger: ERROR {msg}; retrying every {self.s.retry_s:g} s", flush=True)
        self._record_event("disk_error", text=msg)

    def _file_metadata(self, start_ns: int) -> dict[str, str]:
        return {
            "ward": self.s.ward,
            "software_version": __version__,
            "model_version": model_version(),
            "schema_version": str(SCHEMA_VERSION),
            "logger": self.source,
            "host": socket.gethostname(),
            "keys": self.s.keys_expr,
            "start_utc_ns": str(start_ns),
            "previous_file": self.files[-1].name if self.files else "",
            **policy_metadata(self.s.record_estimates),
            **self.s.extra_metadata,
        }

    def _record_settled(self, settled: Settled, log_ns: int, *, why: str) -> None:
        gap = settled.gap
        if settled.recovered:
            self.counters.add("gaps_recovered" if not settled.missing else "gaps_partly_recovered")
            text = f"{settled.recovered} of {gap.count} missing messages of {gap.source} recovered from the"
            self._record_range("recovered", gap, f"{text} publisher's cache", log_ns)
        for lost in settled.missing:
            self._record_gap(lost, log_ns, why=why)

    def _record_gap(self, gap: Gap, log_ns: int, *, why: str = "") -> None:
        self.counters.add("gaps")
        self.counters.add("gap_messages", gap.count)
        self._record_range("gap", gap, f"{gap.count} messages of {gap.source} lost for good", log_ns, why)

    def _record_range(self, kind: str, gap: Gap, text: str, log_ns: int, why: str = "") -> None:
        """An event about the batch_seq range of ``gap``: ``text (batch_seq a..b)[: why]``."""
        self._record_event(
            kind,
            key=gap.key,
            first_seq=gap.first_seq,
            last_seq=gap.last_seq,
            text=f"{text} (batch_seq {gap.first_seq}..{gap.last_seq})" + (f": {why}" if why else ""),
            log_ns=log_ns,
        )

    def _record_event(
        self,
        kind: str,
        *,
        key: str = "",
        first_seq: int = 0,
        last_seq: int = 0,
        text: str = "",
        log_ns: int | None = None,
    ) -> None:
        ev = pb.Event(
            header=codec.make_header(pb.Event, ward=self.s.ward, source=self.source, batch_seq=self._event_seq),
            kind=kind,
            key=key,
            first_seq=first_seq,
            last_seq=last_seq,
            text=text,
        )
        self._event_seq += 1
        if self._publish_event is not None:
            try:
                self._publish_event(ev)
            except Exception:  # the bus is best effort here; the file is the record
                self.counters.add("event_publish_errors")
        w = self.writer
        if w is None:
            return
        try:
            w.write_message(self.event_key, ev, log_time_ns=log_ns if log_ns is not None else self._utc())
        except RecordingError as exc:
            self.writer = w
            self._fail(exc)


@dataclass(frozen=True, slots=True)
class _KeyFacts:
    topic: Topic
    bed: str  # "" for a key of no bed
    tracked: bool  # a gap-free stream (musclemon.logger.gaps.tracked)


def _header_problem(header: pb.Header | None, expected: str) -> str:
    if header is None:
        return f"not a musclemon message (no header), expected {expected}"
    if header.message_type != expected and (why := codec.version_mismatch(header.message_type)) is not None:
        return f"payload is a {header.message_type} of {why}"
    if header.message_type != expected:
        return f"payload is a {header.message_type or 'message of unknown type'}, expected {expected}"
    if header.schema_version != SCHEMA_VERSION:
        return f"schema version {header.schema_version}, this logger reads {SCHEMA_VERSION}"
    return ""
