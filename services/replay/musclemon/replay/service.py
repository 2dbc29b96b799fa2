"""Publishing a replay on the bus: publishers as the acquisition declares them, the setup queryable,
waiting for subscribers, and the timed loop (see :mod:`musclemon.replay.main` for the timing rule)."""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from typing import Any

from musclemon import keys
from musclemon.contract import topic_for_key
from musclemon.errors import DecodeError, KeyParseError
from musclemon.keys import Stream
from musclemon.recording import RecordedMessage, read_messages
from musclemon.recording.reader import overview
from musclemon.replay.config import ReplayConfig, ReplayStats
from musclemon.replay.terminal import Keyboard, Progress
from musclemon.replay.timeline import Prefetch, is_stream, make_topic_filter, mark_replayed, remap_key, window

SPIN_S = 0.001  # spin (instead of sleeping) for the last millisecond before a message is due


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


def _initial_setups(
    cfg: ReplayConfig, setup_topics: set[str], start: int, stats: ReplayStats
) -> list[tuple[str, bytes]]:
    """Each bed's setup in force at the start (else its first one), marked: published and served first."""
    chosen: dict[str, RecordedMessage] = {}
    for m in read_messages(cfg.files, topic_filter=setup_topics.__contains__):
        if m.topic not in chosen or m.log_time_ns <= start:
            chosen[m.topic] = m
        if m.log_time_ns > start and len(chosen) == len(setup_topics):
            break
    out: list[tuple[str, bytes]] = []
    for m in chosen.values():
        try:
            out.append(mark_replayed(m, ward=cfg.remap_ward, beds=cfg.remap_beds))
        except (DecodeError, KeyParseError):
            stats.skipped_decode_errors += 1
    return out


def _wait_for_peers(
    session: Any, cfg: ReplayConfig, wanted: list[str], topics: set[str], stop: threading.Event
) -> None:
    """``--wait-subscribers-s`` and ``--wait-alive``: wait, then replay anyway, saying so."""
    if (
        cfg.wait_subscribers_s > 0
        and wanted
        and not _wait_for_subscribers(session, wanted, cfg.wait_subscribers_s, stop)
    ):
        print(
            f"replay: no subscriber on every one of {', '.join(wanted)} after {cfg.wait_subscribers_s:g} s;"
            " replaying anyway",
            file=sys.stderr,
        )
    for service in cfg.wait_alive:
        ward = cfg.remap_ward or next(iter(sorted(keys.parse_key(t).ward for t in topics)), None)
        if ward is not None and not _wait_alive(session, keys.service_alive_expr(ward, service), cfg, stop):
            print(f"replay: no {service} alive after {cfg.wait_subscribers_s:g} s; replaying anyway", file=sys.stderr)


class _Player:
    """One replay's publishing side: the publishers, the setups served meanwhile, the counts."""

    def __init__(self, cfg: ReplayConfig, stop: threading.Event, pubs: _Publishers, queryable: Any) -> None:
        self.cfg, self.stop, self.pubs, self.queryable = cfg, stop, pubs, queryable
        self.stats = ReplayStats()
        self.setups: dict[str, bytes] = {}  # the latest setup published per key, served to queries
        self.preroll_pending: set[str] = set()

    def idle(self) -> None:
        if self.queryable is not None:
            _serve_setup_queries(self.queryable, self.setups)

    def published(self, key: str) -> None:
        self.stats.messages += 1
        self.stats.topics[key] = self.stats.topics.get(key, 0) + 1

    def preroll(self, setups: list[tuple[str, bytes]]) -> None:
        """Publish the setups before the timeline, and give subscribers ``preroll_s`` to take them."""
        for key, data in setups:
            self.setups[key] = data
            self.pubs.get(key).put(data)
            self.published(key)
        self.preroll_pending = set(self.setups)
        if setups and not self.cfg.as_fast_as_possible:
            # an estimator holds a bed's batches only up to a bound while it has no setup
            _sleep_until(time.monotonic_ns() + int(self.cfg.preroll_s * 1e9), self.stop, self.idle)

    def play(self, reader: Prefetch, progress: Progress, kb: Keyboard | None) -> None:
        """One pass over the timeline."""
        cfg, stop, stats = self.cfg, self.stop, self.stats
        t0 = time.monotonic_ns()
        first: int | None = None
        for log_time_ns, key, data in reader:
            if stop.is_set():
                break
            if first is None:
                first = log_time_ns
            if key in self.preroll_pending:
                self.preroll_pending.discard(key)
                if self.setups.get(key) == data:
                    continue  # the pre-roll published this very setup already
            pub = self.pubs.get(key)
            if not cfg.as_fast_as_possible:
                due = t0 + int((log_time_ns - first) / cfg.rate)
                if kb is not None and kb.paused.is_set():
                    shift = self._pause(kb, progress, (due - t0) / 1e9)
                    t0 += shift
                    due += shift
                _sleep_until(due, stop, self.idle)
                if stop.is_set():
                    break
                pub.put(data)
                stats.lateness_ns.append(time.monotonic_ns() - due)
            else:
                pub.put(data)
            if key in self.setups:
                self.setups[key] = data
            self.published(key)
            progress.show((time.monotonic_ns() - t0) / 1e9, stats.messages, False)
            if stats.messages % 256 == 0:
                self.idle()
        stats.skipped_decode_errors += reader.skipped

    def _pause(self, kb: Keyboard, progress: Progress, pos_s: float) -> int:
        """Wait while paused, serving setups; the pause's length (ns), by which the clock moves on."""
        paused_at = time.monotonic_ns()
        while kb.paused.is_set() and not self.stop.is_set():
            progress.show(pos_s, self.stats.messages, True, force=True)
            time.sleep(0.05)
            self.idle()
        return time.monotonic_ns() - paused_at

    def linger(self) -> None:
        linger_end = time.monotonic() + self.cfg.linger_s
        while time.monotonic() < linger_end and not self.stop.is_set():
            self.idle()
            time.sleep(0.01)


def replay(cfg: ReplayConfig, stop: threading.Event, session: Any) -> ReplayStats:
    """Publish the files' selected messages on ``session`` until done or ``stop``; the timing figures."""
    import zenoh

    topic_filter = make_topic_filter(cfg)
    start, end, last, all_topics = window(cfg)
    for f in cfg.estimate_files:
        all_topics |= overview(f)[2]
    topics = {t for t in all_topics if topic_filter(t)}
    raw_keys = sorted(
        {remap_key(t, ward=cfg.remap_ward, beds=cfg.remap_beds) for t in topics if is_stream(t, Stream.RAW)}
    )
    pubs = _Publishers(session, cfg.raw_cache)
    player = _Player(cfg, stop, pubs, None)
    setups = _initial_setups(cfg, {t for t in topics if is_stream(t, Stream.SETUP)}, start, player.stats)
    if setups:
        target_ward = keys.parse_key(setups[0][0]).ward
        player.queryable = session.declare_queryable(
            keys.stream_expr(target_ward, Stream.SETUP), zenoh.handlers.FifoChannel(64)
        )
    try:
        _wait_for_peers(session, cfg, raw_keys + sorted({k for k, _ in setups}) if raw_keys else [], topics, stop)
        for t in sorted(topics):  # declared before the clock starts: a declaration is slow
            with contextlib.suppress(KeyParseError):
                pubs.get(remap_key(t, ward=cfg.remap_ward, beds=cfg.remap_beds))
        player.preroll(setups)
        total_s = (((end if end is not None else last) - start) / 1e9) / cfg.rate
        progress = Progress(total_s, sys.stderr.isatty() if cfg.progress is None else cfg.progress)
        use_keys = sys.stdin.isatty() if cfg.keyboard is None else cfg.keyboard
        kb_cm = Keyboard(stop) if use_keys else contextlib.nullcontext()
        t_begin = time.monotonic()
        # a short switch interval keeps the reading thread from holding the GIL while a message is due
        switch = sys.getswitchinterval()
        sys.setswitchinterval(0.0005)
        with contextlib.ExitStack() as es, kb_cm as kb:
            es.callback(sys.setswitchinterval, switch)
            while not stop.is_set():
                player.stats.loops += 1
                player.play(Prefetch(cfg, topic_filter, start, end, stop), progress, kb)
                if not cfg.loop:
                    break
            progress.show(total_s, player.stats.messages, False, force=True)
            progress.done()
        player.stats.elapsed_s = time.monotonic() - t_begin
        player.linger()
    finally:
        pubs.close()
        if player.queryable is not None:
            player.queryable.undeclare()
    return player.stats
