"""``musclemon replay FILE.mcap...``: publish recorded messages into the bus again, with their timing.

By default only the raw stream and the setups are replayed, so that a live estimator recomputes
everything; ``--all`` replays every recorded stream (e.g. to feed a viewer with no estimator).
Every replayed message is **marked**: its ``header.mode`` becomes ``GENERATION_MODE_REPLAY`` (the
message is decoded, the field set, and re-encoded deterministically); everything else is kept, so
no one takes a replay for a live patient (after IEEE 11073 SDC's Test/Demo generation modes).

Timing: message *i* is due at ``t0 + (log_time_i − log_time_first) / rate`` on the monotonic clock;
the replayer sleeps until 1 ms before, then spins, and records ``actual − due`` for every message
(the ``musclemon bench replay`` figure). On a terminal, a progress bar runs on stderr and the space
bar pauses and resumes (``q`` stops). Raw streams are published as the acquisition publishes them
(AdvancedPublisher with a cache and miss detection); setups are also served as a queryable, since a
fresh estimator queries a bed's setup when it first sees the bed.

An unfinished file (its writer was killed, or the file was cut short: no summary and footer) is
refused with exit status 2 and what is readable in it; ``--allow-truncated`` replays every complete
chunk of it (the torn tail is lost) after a warning that says how much.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from musclemon import keys
from musclemon.bus.config import add_bus_args, config_from_parsed
from musclemon.bus.service import install_stop_handlers
from musclemon.bus.session import open_session
from musclemon.contract import topic_for_key
from musclemon.errors import DecodeError, InvalidIdError, KeyParseError, MusclemonError
from musclemon.ids import validate_id
from musclemon.keys import Stream
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.model.version import model_version
from musclemon.recording import RecordedMessage, read_messages
from musclemon.recording.estimates import files_to_recompute, read_merged, recompute
from musclemon.recording.policy import EstimatePolicy
from musclemon.recording.reader import RecordingInfo, SchemaVersionError, is_complete, overview, scan

DEFAULT_STREAMS = (Stream.RAW, Stream.SETUP)
SPIN_S = 0.001  # spin (instead of sleeping) for the last millisecond before a message is due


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
    messages: int = 0
    skipped_decode_errors: int = 0
    loops: int = 0
    elapsed_s: float = 0.0
    lateness_ns: list[int] = field(default_factory=list)  # actual − due, per message (timed replays)
    topics: dict[str, int] = field(default_factory=dict)

    def percentile_ms(self, q: float) -> float:
        if not self.lateness_ns:
            return float("nan")
        xs = sorted(self.lateness_ns)
        i = min(len(xs) - 1, max(0, math.ceil(q / 100.0 * len(xs)) - 1))
        return xs[i] / 1e6


# ---- selection and re-marking (pure, tested without a bus) ----------------------------------------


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


def _window(cfg: ReplayConfig) -> tuple[int, int | None, int, set[str]]:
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


def _timeline(cfg: ReplayConfig, topic_filter, start: int, end: int | None) -> Iterator[RecordedMessage]:
    for m in read_merged(cfg.files, cfg.estimate_files, topic_filter=topic_filter):
        if m.log_time_ns < start:
            continue
        if end is not None and m.log_time_ns > end:
            return
        yield m


_END = object()


class _Prefetch:
    """Reads and marks the timeline on a thread, ahead of the clock: mcap parses a whole chunk at once
    (milliseconds), which must not happen while a message is due. Items: (log_time_ns, key, payload)."""

    def __init__(self, cfg: ReplayConfig, topic_filter, start: int, end: int | None, stop: threading.Event) -> None:
        import queue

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
            for m in _timeline(cfg, topic_filter, start, end):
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
        import queue

        while not self._stop.is_set():
            try:
                self.q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def __iter__(self):
        import queue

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


class _Keyboard:
    """Space pauses and resumes, q stops: cbreak mode on a terminal, restored on exit."""

    def __init__(self, stop: threading.Event) -> None:
        self.paused = threading.Event()
        self._stop = stop
        self._old: Any = None

    def __enter__(self) -> _Keyboard:
        import termios
        import tty

        fd = sys.stdin.fileno()
        self._old = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        threading.Thread(target=self._read, daemon=True, name="replay-keys").start()
        return self

    def _read(self) -> None:
        import select

        while not self._stop.is_set():
            r, _, _ = select.select([sys.stdin], [], [], 0.1)
            if not r:
                continue
            ch = sys.stdin.read(1)
            if ch == " ":
                if self.paused.is_set():
                    self.paused.clear()
                else:
                    self.paused.set()
            elif ch in ("q", "\x03"):
                self._stop.set()

    def __exit__(self, *exc: object) -> None:
        import termios

        if self._old is not None:
            termios.tcsetattr(sys.stdin.fileno(), termios.TCSADRAIN, self._old)


class _Progress:
    def __init__(self, total_s: float, enabled: bool) -> None:
        self.total_s = max(total_s, 1e-9)
        self.enabled = enabled
        self._next = 0.0

    def show(self, pos_s: float, n: int, paused: bool, *, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now < self._next and not force:
            return
        self._next = now + 0.2
        frac = min(1.0, max(0.0, pos_s / self.total_s))
        width = 30
        bar = "#" * int(frac * width) + "." * (width - int(frac * width))
        state = " PAUSED (space resumes)" if paused else ""
        sys.stderr.write(f"\r[{bar}] {frac * 100:5.1f}% {pos_s:8.1f}/{self.total_s:.1f} s {n:8d} msgs{state}   ")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


class _Publishers:
    """One publisher per replayed key; raw keys as the acquisition declares them (cache, miss detection)."""

    def __init__(self, session: Any, raw_cache: int) -> None:
        self.session = session
        self.raw_cache = raw_cache
        self._pubs: dict[str, Any] = {}

    def get(self, key: str) -> Any:
        pub = self._pubs.get(key)
        if pub is None:
            import zenoh
            import zenoh.ext as zext

            enc = zenoh.Encoding(topic_for_key(key).encoding)
            p = keys.parse_key(key)
            if p.kind == "stream" and p.stream == Stream.RAW:
                pub = zext.declare_advanced_publisher(
                    self.session,
                    key,
                    encoding=enc,
                    cache=zext.CacheConfig(max_samples=self.raw_cache),
                    sample_miss_detection=zext.MissDetectionConfig(heartbeat=0.5),
                    publisher_detection=True,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE,
                )
            else:
                pub = self.session.declare_publisher(
                    key,
                    encoding=enc,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE,
                )
            self._pubs[key] = pub
        return pub

    def close(self) -> None:
        for p in self._pubs.values():
            with contextlib.suppress(Exception):
                p.undeclare()
        self._pubs.clear()


def _serve_setup_queries(queryable: Any, setups: dict[str, bytes]) -> None:
    while True:
        q = queryable.try_recv()
        if q is None:
            return
        for key, data in setups.items():
            import zenoh

            if zenoh.KeyExpr(key).intersects(q.key_expr):
                q.reply(key, data, encoding=zenoh.Encoding(topic_for_key(key).encoding))
        q.drop()


def _wait_for_subscribers(session: Any, key_list: list[str], timeout_s: float, stop: threading.Event) -> bool:
    probes = [session.declare_publisher(k) for k in key_list]
    try:
        deadline = time.monotonic() + timeout_s
        while not stop.is_set():
            if all(p.matching_status.matching for p in probes):
                return True
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return False
    finally:
        for p in probes:
            p.undeclare()


def _wait_alive(session: Any, expr: str, cfg: ReplayConfig, stop: threading.Event) -> bool:
    """Wait until a liveliness token matches ``expr`` (its service declared its subscribers before it)."""
    deadline = time.monotonic() + max(cfg.wait_subscribers_s, 1.0)
    while not stop.is_set() and time.monotonic() < deadline:
        replies = list(session.liveliness().get(expr, timeout=0.5))
        if any(r.ok is not None for r in replies):
            return True
        time.sleep(0.05)
    return False


def _sleep_until(due_ns: int, stop: threading.Event, on_idle) -> None:
    """Sleep to 1 ms before ``due_ns`` (monotonic), in slices that let ``on_idle`` run, then spin."""
    while True:
        rest = (due_ns - time.monotonic_ns()) / 1e9
        if rest <= SPIN_S or stop.is_set():
            break
        time.sleep(min(rest - SPIN_S, 0.05))
        on_idle()
    while time.monotonic_ns() < due_ns and not stop.is_set():
        pass


def replay(cfg: ReplayConfig, stop: threading.Event, session: Any) -> ReplayStats:
    """Publish the files' selected messages on ``session`` until done or ``stop``; the timing figures."""
    import zenoh

    stats = ReplayStats()
    topic_filter = make_topic_filter(cfg)
    start, end, last, all_topics = _window(cfg)
    for f in cfg.estimate_files:
        all_topics |= overview(f)[2]
    topics = {t for t in all_topics if topic_filter(t)}
    raw_keys = sorted({remap_key(t, ward=cfg.remap_ward, beds=cfg.remap_beds) for t in topics if _is(t, Stream.RAW)})
    setup_topics = {t for t in topics if _is(t, Stream.SETUP)}
    # each bed's setup in force at the start (else its first one) is published and served before the timeline
    chosen: dict[str, RecordedMessage] = {}
    for m in read_messages(cfg.files, topic_filter=setup_topics.__contains__):
        if m.topic not in chosen or m.log_time_ns <= start:
            chosen[m.topic] = m
        if m.log_time_ns > start and len(chosen) == len(setup_topics):
            break
    setups: dict[str, bytes] = {}
    preroll: list[tuple[str, bytes]] = []
    for m in chosen.values():
        try:
            key, data = mark_replayed(m, ward=cfg.remap_ward, beds=cfg.remap_beds)
        except (DecodeError, KeyParseError):
            stats.skipped_decode_errors += 1
            continue
        setups[key] = data
        preroll.append((key, data))
    pubs = _Publishers(session, cfg.raw_cache)
    queryable = None
    if setups:
        target_ward = keys.parse_key(next(iter(setups))).ward
        queryable = session.declare_queryable(
            keys.stream_expr(target_ward, Stream.SETUP), zenoh.handlers.FifoChannel(64)
        )
    try:
        waited = cfg.wait_subscribers_s > 0 and raw_keys
        wanted = raw_keys + sorted(setups)
        if waited and not _wait_for_subscribers(session, wanted, cfg.wait_subscribers_s, stop):
            print(
                f"replay: no subscriber on every one of {', '.join(wanted)} after {cfg.wait_subscribers_s:g} s;"
                " replaying anyway",
                file=sys.stderr,
            )
        for service in cfg.wait_alive:
            ward = cfg.remap_ward or next(iter(sorted(keys.parse_key(t).ward for t in topics)), None)
            if ward is not None and not _wait_alive(session, keys.service_alive_expr(ward, service), cfg, stop):
                print(
                    f"replay: no {service} alive after {cfg.wait_subscribers_s:g} s; replaying anyway", file=sys.stderr
                )
        for t in sorted(topics):  # declared before the clock starts: a declaration takes milliseconds
            with contextlib.suppress(KeyParseError):
                pubs.get(remap_key(t, ward=cfg.remap_ward, beds=cfg.remap_beds))
        for key, data in preroll:
            pubs.get(key).put(data)
            stats.messages += 1
            stats.topics[key] = stats.topics.get(key, 0) + 1
        preroll_pending = set(setups)
        if preroll and not cfg.as_fast_as_possible:
            # let subscribers take the setups before the first raw batch (an estimator holds a bed's
            # batches only up to a bound while it has no setup)
            _sleep_until(
                time.monotonic_ns() + int(cfg.preroll_s * 1e9), stop, lambda: _serve_setup_queries(queryable, setups)
            )

        def idle() -> None:
            if queryable is not None:
                _serve_setup_queries(queryable, setups)

        total_s = (((end if end is not None else last) - start) / 1e9) / cfg.rate
        progress = _Progress(total_s, sys.stderr.isatty() if cfg.progress is None else cfg.progress)
        use_keys = sys.stdin.isatty() if cfg.keyboard is None else cfg.keyboard
        kb_cm = _Keyboard(stop) if use_keys else contextlib.nullcontext()
        t_begin = time.monotonic()
        # the reading thread holds the GIL at most 0.5 ms at a time (default 5 ms) while a message is due
        switch = sys.getswitchinterval()
        sys.setswitchinterval(0.0005)
        with contextlib.ExitStack() as es, kb_cm as kb:
            es.callback(sys.setswitchinterval, switch)
            while not stop.is_set():
                stats.loops += 1
                t0 = time.monotonic_ns()
                first: int | None = None
                reader = _Prefetch(cfg, topic_filter, start, end, stop)
                for log_time_ns, key, data in reader:
                    if stop.is_set():
                        break
                    if first is None:
                        first = log_time_ns
                    if key in preroll_pending:
                        preroll_pending.discard(key)
                        if setups.get(key) == data:
                            continue  # the pre-roll published this very setup already
                    pub = pubs.get(key)
                    if not cfg.as_fast_as_possible:
                        due = t0 + int((log_time_ns - first) / cfg.rate)
                        if kb is not None and kb.paused.is_set():
                            paused_at = time.monotonic_ns()
                            while kb.paused.is_set() and not stop.is_set():
                                progress.show((due - t0) / 1e9, stats.messages, True, force=True)
                                time.sleep(0.05)
                                idle()
                            shift = time.monotonic_ns() - paused_at
                            t0 += shift
                            due += shift
                        _sleep_until(due, stop, idle)
                        if stop.is_set():
                            break
                        pub.put(data)
                        stats.lateness_ns.append(time.monotonic_ns() - due)
                    else:
                        pub.put(data)
                    if key in setups:
                        setups[key] = data
                    stats.messages += 1
                    stats.topics[key] = stats.topics.get(key, 0) + 1
                    progress.show((time.monotonic_ns() - t0) / 1e9, stats.messages, False)
                    if stats.messages % 256 == 0:
                        idle()
                stats.skipped_decode_errors += reader.skipped
                if not cfg.loop:
                    break
            progress.show(total_s, stats.messages, False, force=True)
            progress.done()
        stats.elapsed_s = time.monotonic() - t_begin
        linger_end = time.monotonic() + cfg.linger_s
        while time.monotonic() < linger_end and not stop.is_set():
            idle()
            time.sleep(0.01)
    finally:
        pubs.close()
        if queryable is not None:
            queryable.undeclare()
    return stats


def _is(topic: str, stream: Stream) -> bool:
    try:
        p = keys.parse_key(topic)
    except KeyParseError:
        return False
    return p.kind == "stream" and p.stream == stream


# ---- CLI ----------------------------------------------------------------------------------------


def _parse_bed_map(items: list[str] | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items or []:
        a, sep, b = item.partition("=")
        if not sep:
            raise InvalidIdError(f"--remap-bed {item!r}: expected OLD=NEW, e.g. 3=7")
        out[validate_id(a.strip(), what="bed")] = validate_id(b.strip(), what="bed")
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon replay",
        description="Publish recorded MCAP files into the bus with their original timing (scaled by --rate). "
        "Default: the raw stream and setups only, so a live estimator recomputes; --all replays every stream. "
        "Replayed messages carry header.mode = GENERATION_MODE_REPLAY.",
    )
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="recordings (rotated files are merged by time)")
    p.add_argument("--rate", type=float, default=1.0, metavar="R", help="speed factor (default 1 = real time)")
    p.add_argument("--loop", action="store_true", help="start again at the end until stopped")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S", help="skip the first S seconds")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="replay S seconds of recording")
    p.add_argument("--keys", default=None, metavar="EXPR", help="replay only recorded keys matching EXPR")
    p.add_argument("--remap-ward", default=None, metavar="W2", help="publish under ward W2")
    p.add_argument("--remap-bed", action="append", default=None, metavar="OLD=NEW", help="publish bed OLD as NEW")
    p.add_argument("--as-fast-as-possible", action="store_true", help="ignore the timing")
    p.add_argument("--all", action="store_true", help="replay every stream, not only raw and setup")
    p.add_argument(
        "--wait-subscribers-s",
        type=float,
        default=0.0,
        metavar="S",
        help="wait up to S seconds for a subscriber of the raw keys before starting",
    )
    p.add_argument(
        "--wait-alive",
        action="append",
        default=[],
        metavar="SERVICE",
        help="wait (up to --wait-subscribers-s) until a SERVICE of the ward is alive, e.g. estimator",
    )
    p.add_argument("--linger-s", type=float, default=1.0, metavar="S", help="keep serving setups S s after the end")
    p.add_argument(
        "--preroll-s",
        type=float,
        default=0.5,
        metavar="S",
        help="publish the setups S seconds before the first recorded message (default 0.5)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")
    p.add_argument(
        "--allow-truncated",
        action="store_true",
        help="replay the readable part of an unfinished file (its writer was killed) instead of refusing it (exit 2)",
    )
    add_bus_args(p)
    return p


def config_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> ReplayConfig:
    if not args.rate > 0 or not math.isfinite(args.rate):
        parser.error(f"--rate must be a positive number, got {args.rate}")
    if args.start_offset < 0:
        parser.error(f"--start-offset must be >= 0 s, got {args.start_offset}")
    if args.linger_s < 0 or args.preroll_s < 0 or args.wait_subscribers_s < 0:
        parser.error("--linger-s, --preroll-s and --wait-subscribers-s must be >= 0")
    if args.duration is not None and not args.duration > 0:
        parser.error(f"--duration must be positive, got {args.duration}")
    files = [Path(f) for f in args.files]
    for f in files:
        if not f.is_file():
            parser.error(f"{f}: no such file")
    try:
        ward = validate_id(args.remap_ward, what="ward") if args.remap_ward else None
        beds = _parse_bed_map(args.remap_bed)
        alive = [validate_id(x, what="service") for x in args.wait_alive]
    except InvalidIdError as exc:
        parser.error(str(exc))
    if args.keys:
        import zenoh

        try:
            zenoh.KeyExpr(args.keys)
        except Exception as exc:
            parser.error(f"--keys {args.keys!r}: not a valid key expression ({exc})")
    return ReplayConfig(
        files=files,
        zenoh=config_from_parsed(parser, args),
        rate=args.rate,
        loop=args.loop,
        start_offset_s=args.start_offset,
        duration_s=args.duration,
        keys_expr=args.keys,
        remap_ward=ward,
        remap_beds=beds,
        as_fast_as_possible=args.as_fast_as_possible,
        all_streams=args.all,
        wait_subscribers_s=args.wait_subscribers_s,
        wait_alive=alive,
        linger_s=args.linger_s,
        preroll_s=args.preroll_s,
        progress=False if args.no_progress else None,
        allow_truncated=args.allow_truncated,
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    cfg = config_from_args(parser, args)
    stop = threading.Event()
    install_stop_handlers(stop)
    return run(cfg, stop)


def truncated_files(files: list[Path]) -> list[RecordingInfo]:
    """:func:`~musclemon.recording.reader.scan` of each file that was not finished (no summary/footer)."""
    return [scan(f) for f in files if not is_complete(f)]


def describe_truncated(info: RecordingInfo) -> str:
    """One line on an unfinished file: what is readable, what is lost, why reading stops."""
    return (
        f"{info.path} was not finished (its writer was killed, or the file is cut short):"
        f" {info.message_count} messages readable in {info.readable_bytes} of {info.file_bytes} bytes,"
        f" {info.lost_bytes} bytes at the end lost ({info.stopped_by or 'no summary or footer'})"
    )


def _failed(exc: MusclemonError) -> int:
    """Say why replay stops: exit 2 for a file of another schema version (named, as usage errors are), 1 for
    a damaged recording."""
    print(f"musclemon replay: {exc}", file=sys.stderr)
    return 2 if isinstance(exc, SchemaVersionError) else 1


def _recompute_estimates(cfg: ReplayConfig, tmp: Path) -> None:
    """Before the clock starts: the estimates the files' policy left out, recomputed if they are replayed
    (``--all``), with the model version used; without ``--all`` the estimator on the bus computes them."""
    todo = files_to_recompute(cfg.files, make_topic_filter(cfg))
    if todo:
        rc = recompute(todo, tmp / "recomputed.mcap")
        cfg.estimate_files = [tmp / "recomputed.mcap"]
        print(f"replay: {rc.notice()}", flush=True)
        return
    left_out = [f for f in cfg.files if files_to_recompute([f])]
    if left_out:
        print(
            f"replay: {', '.join(f.name for f in left_out)} hold no estimates (recording policy"
            f" {EstimatePolicy.RECOMPUTE.value}); the estimator on the bus computes them from the replayed raw"
            f" stream (here the model version would be {model_version()})",
            flush=True,
        )


def run(cfg: ReplayConfig, stop: threading.Event) -> int:
    """Replay ``cfg.files`` until done or ``stop``: 0, 1 for a damaged recording, 2 for an unfinished one
    (unless ``cfg.allow_truncated``)."""
    try:
        for f in cfg.files:
            overview(f)  # a file of another schema version is named before the bus is touched
        torn = truncated_files(cfg.files)
    except MusclemonError as exc:
        return _failed(exc)
    for info in torn:
        if not cfg.allow_truncated:
            print(
                f"musclemon replay: {describe_truncated(info)}; nothing replayed. Replay what is readable with"
                f" --allow-truncated, or write a finished copy with `musclemon mcap recover {info.path}`",
                file=sys.stderr,
            )
            return 2
        print(f"musclemon replay: warning: {describe_truncated(info)}; replaying what is readable", file=sys.stderr)
    try:
        session = open_session(cfg.zenoh, stop, what="musclemon replay")
        if session is None:
            return 0
        with session, tempfile.TemporaryDirectory(prefix="musclemon-replay-") as d:
            _recompute_estimates(cfg, Path(d))
            stats = replay(cfg, stop, session)
    except MusclemonError as exc:
        return _failed(exc)
    late = ""
    if stats.lateness_ns:
        late = f"; timing error p50 {stats.percentile_ms(50):.3f} ms, p99 {stats.percentile_ms(99):.3f} ms"
    skipped = f", {stats.skipped_decode_errors} undecodable skipped" if stats.skipped_decode_errors else ""
    torn_note = f" ({len(torn)} unfinished file{'s' if len(torn) > 1 else ''}: its torn tail lost)" if torn else ""
    print(
        f"replayed {stats.messages} messages on {len(stats.topics)} keys in {stats.elapsed_s:.2f} s"
        f"{late}{skipped}{torn_note}",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
