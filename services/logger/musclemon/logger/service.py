"""The logger's bus side: one AdvancedSubscriber whose callback only enqueues, one worker that writes.

Every callback (samples, sample-miss reports, setup replies, cache replies) puts one :class:`Item` into
the shared :class:`~musclemon.bus.worker.Inbox`; the worker (the calling thread) hands each to the
:class:`~musclemon.logger.recorder.Recorder`, asks the publishers' caches for holes, and between
batches publishes the recorder's events and, every ``status_period_s``, the status.
"""

from __future__ import annotations

import logging
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

from musclemon import keys
from musclemon.bus.service import Counters, make_status, mark_stopping
from musclemon.bus.worker import Inbox, Worker
from musclemon.contract import topic_for_key
from musclemon.logger.recorder import SERVICE, Recorder, RecorderSettings
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

log = logging.getLogger(__name__)

BACKFILL_TIMEOUT_S = 5.0
IDLE_S = 0.05
"""How long an idle worker waits for an item before its timers run."""


@dataclass
class LoggerConfig:
    """Everything ``run`` needs (sizes in bytes, durations in seconds)."""

    zenoh: Any
    settings: RecorderSettings
    status_period_s: float = 1.0
    max_queue_messages: int = 1_000_000
    history_max_age_s: float | None = None  # None: the publishers' whole cache
    setup_query_timeout_s: float = 2.0
    backfill_timeout_s: float = BACKFILL_TIMEOUT_S


@dataclass(frozen=True, slots=True)
class Item:
    """What a callback got: ``kind`` sample, miss, setup, backfill or backfill_done; ``t`` its receive time."""

    kind: str
    key: str
    data: Any
    t: int


class LoggerService:
    """Call :meth:`declare` inside an ExitStack, then :meth:`work` until stop; closing the stack finishes."""

    def __init__(self, session: Any, config: LoggerConfig, stop: threading.Event) -> None:
        self.session, self.config, self.stop = session, config, stop
        self.s = config.settings
        self.counters = Counters()
        self.started = time.monotonic_ns()
        self.inbox: Inbox[Item] = Inbox(
            config.max_queue_messages, self.counters, drop_counter="messages_dropped_queue_full"
        )
        self.source_keys: dict[str, str] = {}
        self.pending_events: list[pb.Event] = []
        self.rec = Recorder(self.s, self.counters, publish_event=self.pending_events.append)
        self._status_seq = 0
        self._next_status = time.monotonic()
        self._worker = Worker(self.inbox, self._handle, stop, tick=self._tick, idle_s=IDLE_S, name="logger")

    # ---- callbacks (enqueue only) ----------------------------------------------------------------

    def _on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        if not self.inbox.put(Item("sample", key, sample.payload.to_bytes(), time.time_ns())):
            return  # the writer cannot keep up: bounded memory, counted loss (and a gap)
        si = sample.source_info
        if si is not None:
            sid = str(si.source_id)
            if sid not in self.source_keys:
                self.source_keys[sid] = key

    def _on_miss(self, miss: Any) -> None:
        self.inbox.put_control(Item("miss", str(miss.source), int(miss.nb), time.time_ns()))

    def _on_setup_reply(self, reply: Any) -> None:
        if reply.ok is not None:
            self.inbox.put_control(Item("setup", str(reply.ok.key_expr), reply.ok.payload.to_bytes(), time.time_ns()))

    def _backfill_handler(self, key: str, query: int) -> Any:
        import zenoh

        def on_reply(reply: Any) -> None:
            if reply.ok is not None:
                ok = reply.ok
                self.inbox.put_control(Item("backfill", str(ok.key_expr), ok.payload.to_bytes(), time.time_ns()))

        def on_done() -> None:
            self.inbox.put_control(Item("backfill_done", key, query, time.time_ns()))

        return zenoh.handlers.Callback(self.inbox.guard(on_reply), self.inbox.guard(on_done))

    # ---- declarations ----------------------------------------------------------------------------

    def declare(self, stack: ExitStack) -> None:
        """Publishers, the subscriber, its miss listener, the token and the setup query."""
        import zenoh
        import zenoh.ext as zext

        s, session = self.s, self.session
        event_key = keys.service_event_key(s.ward, SERVICE, s.instance)
        status_key = keys.service_status_key(s.ward, SERVICE, s.instance)
        enc = zenoh.Encoding
        self._event_pub = session.declare_publisher(event_key, encoding=enc(topic_for_key(event_key).encoding))
        self._status_pub = session.declare_publisher(status_key, encoding=enc(topic_for_key(status_key).encoding))
        self.rec.start()
        history = zext.HistoryConfig(detect_late_publishers=True, max_age=self.config.history_max_age_s)
        sub = zext.declare_advanced_subscriber(
            session,
            s.keys_expr,
            self.inbox.guard(self._on_sample),
            history=history,
            recovery=zext.RecoveryConfig(heartbeat=True),
            subscriber_detection=True,
        )
        miss_listener = sub.sample_miss_listener(self.inbox.guard(self._on_miss))
        token = session.liveliness().declare_token(keys.service_alive_key(s.ward, SERVICE, s.instance))
        # close order: the token last, after the final status (stack callbacks run in reverse)
        stack.callback(token.undeclare)
        stack.callback(self._finish)
        stack.callback(sub.undeclare)
        stack.callback(miss_listener.undeclare)
        session.get(
            keys.stream_expr(s.ward, keys.Stream.SETUP),
            self.inbox.guard(self._on_setup_reply),
            timeout=self.config.setup_query_timeout_s,
        )

    # ---- the worker ------------------------------------------------------------------------------

    def work(self) -> None:
        """Write what arrives until ``stop``; the rest is written when the stack closes."""
        while not self.stop.is_set():
            self._worker.step(IDLE_S)

    def _handle(self, item: Item) -> None:
        rec = self.rec
        if item.kind == "sample":
            rec.handle(item.key, item.data, item.t)
        elif item.kind == "miss":
            rec.handle_miss(item.key, item.data, self.source_keys.get(item.key, ""), item.t)
        elif item.kind == "setup":
            rec.handle_setup_reply(item.key, item.data, item.t)
        elif item.kind == "backfill":
            rec.handle_backfill(item.key, item.data, item.t)
        elif item.kind == "backfill_done":
            rec.backfill_done(item.key, item.data, item.t)

    def _tick(self) -> None:
        self._ask_caches()
        self._ask_setups()
        self.rec.tick()
        now = time.monotonic()
        if now >= self._next_status:
            self._next_status = now + self.config.status_period_s
            self.counters.set_gauge("queued_messages", self.inbox.qsize())  # received, not yet handed to the writer
            self._publish_status()
        self._flush_events()

    def _ask_caches(self) -> None:
        import zenoh

        for key, query in self.rec.backfill_requests():
            try:
                self.session.get(
                    keys.adv_expr(key),
                    self._backfill_handler(key, query),
                    timeout=self.config.backfill_timeout_s,
                    accept_replies=zenoh.ReplyKeyExpr.ANY,  # replies carry the data key, not the @adv one
                    consolidation=zenoh.ConsolidationMode.NONE,  # every cached message, not the latest
                )
            except Exception as exc:  # the gap is then settled as lost, with the reason
                self.counters.add("backfill_errors")
                log.warning("logger: cache query for %s failed: %s", key, exc)
                self.rec.backfill_done(key, query, time.time_ns())

    def _ask_setups(self) -> None:
        for bed in self.rec.setup_requests():
            try:
                self.session.get(
                    keys.setup_key(self.s.ward, bed),
                    self.inbox.guard(self._on_setup_reply),
                    timeout=self.config.setup_query_timeout_s,
                )
            except Exception as exc:  # asked again after setup_retry_s
                self.counters.add("setup_query_errors")
                log.warning("logger: setup query of bed %s failed: %s", bed, exc)

    def _last_setup_queries(self) -> None:
        """Before the last file closes: a query for each bed whose setup it still lacks, all sent at once
        and waited for together (at most ``setup_query_timeout_s`` in all), so that a logger stopped soon
        after start still writes recomputable files."""
        pending = []
        for bed in self.rec.missing_setups():
            self.counters.add("setup_queries")
            try:
                pending.append(
                    (bed, self.session.get(keys.setup_key(self.s.ward, bed), timeout=self.config.setup_query_timeout_s))
                )
            except Exception as exc:  # the file then says setup_missing
                self.counters.add("setup_query_errors")
                log.warning("logger: last setup query of bed %s failed: %s", bed, exc)
        for bed, replies in pending:
            try:
                for reply in replies:
                    if reply.ok is not None:
                        self.rec.handle_setup_reply(str(reply.ok.key_expr), reply.ok.payload.to_bytes(), time.time_ns())
            except Exception as exc:
                self.counters.add("setup_query_errors")
                log.warning("logger: last setup query of bed %s failed: %s", bed, exc)

    def _flush_events(self) -> None:
        for ev in self.pending_events:
            self._event_pub.put(codec.encode(ev))
        self.pending_events.clear()

    def _finish(self) -> None:
        """After the subscriber is gone: write what is queued, close the file, say so."""
        self._worker.finish(drain=True)
        self._last_setup_queries()
        self.rec.close()
        self._flush_events()
        self._publish_status(final=True)

    def _publish_status(self, *, final: bool = False) -> None:
        rec, counters = self.rec, self.counters
        self._status_seq += 1
        for k, v in rec.gauges().items():
            counters.set_gauge(k, v)
        msg = make_status(
            ward=self.s.ward,
            service=SERVICE,
            instance=self.s.instance,
            counters=counters,
            started_ns=self.started,
            level=rec.level,
            text=rec.text if not final else f"stopped; {rec.text}",
            batch_seq=self._status_seq,
        )
        if final:
            mark_stopping(msg)
        else:
            rec.write_own(rec.status_key, msg)
        try:
            self._status_pub.put(codec.encode(msg))
        except Exception:
            self.counters.add("status_publish_errors")
