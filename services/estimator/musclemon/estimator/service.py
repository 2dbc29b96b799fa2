"""The estimator's runtime: zenoh declarations, the input channels and the worker thread.

Raw batches wait in zenoh's own ring channel (``queue_max_batches`` of them), which the worker drains:
no Python callback, no thread hop and no GIL hand-over per batch (what that saves: docs/benchmarks.md).
When the ring is full zenoh drops its oldest batch; the worker sees the hole in the bed's ``batch_seq``
and counts it (``dropped_batches``), and the chain sees the gap in the sample sequence numbers and
flags it. The rarer events (setup updates, setup query replies, liveliness) come through callbacks that
only copy them into one bounded FIFO (:class:`~musclemon.bus.worker.Inbox`). One worker thread takes the
events in order, runs the bed's state machine (:mod:`musclemon.estimator.beds`) and publishes; it alone
calls zenoh after start-up; every round goes through :func:`musclemon.estimator.beds.estimate_round`
(docs/adr/0090-estimator-one-round-path.md).
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

from musclemon import keys
from musclemon.bus.service import Counters, mark_stopping
from musclemon.bus.worker import Inbox
from musclemon.errors import DecodeError, KeyParseError
from musclemon.estimator.beds import BedPhase, BedState, ChainFactory, estimate_round
from musclemon.estimator.config import EstimatorConfig, real_chain_factory
from musclemon.estimator.events import Alive, Event, RawIn, SetupDone, SetupReply, SetupUpdate
from musclemon.estimator.health import SERVICE, Health
from musclemon.estimator.publishing import BedPublishers, declare_publisher, stamp_and_put
from musclemon.keys import Stream
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

log = logging.getLogger("musclemon.estimator")

__all__ = ["Estimator", "EstimatorConfig", "RawIn", "SetupUpdate", "real_chain_factory"]

ACQUISITION = "acquisition"
HOUSEKEEPING_PERIOD_S = 0.1
"""How often setup retries and forgetting of departed beds are looked at."""
BED_STATUS_ROUNDS = 5
"""Every bed's status is re-announced once per this many status periods."""
GATHER_MIN_EXPECTED = 2.0
"""A round waits for more batches only when the input rate promises at least this many in the wait."""
IDLE_POLL_S = 0.002
"""How often an idle worker looks at the raw ring channels (zenoh's channels cannot wake it)."""
MAX_EVENTS_PER_ROUND = 2000
"""Events taken from the queue per round of the worker (bounds the time before status and retries)."""
MAX_CONTROL_EVENTS = 100_000
"""Control events (setups, replies, liveliness) waiting at most; beyond, dropped and counted."""


@dataclass
class _BedSlot:
    state: BedState
    pubs: BedPublishers
    query_in_flight: bool = False
    got_setup: bool = False
    next_query_t: float = 0.0
    last_data_t: float = 0.0
    query_attempts: int = 0


class Estimator:
    """The service object: call :meth:`declare` inside an ExitStack, then :meth:`work` until stop."""

    def __init__(self, session: Any, config: EstimatorConfig, stop: threading.Event) -> None:
        self.session = session
        self.cfg = config
        self.stop = stop
        self.ward = config.ward
        self.source = f"{SERVICE}/{config.instance}"
        self.shard = set(config.beds) if config.beds is not None else None
        self.counters = Counters()
        self.health = Health(ward=config.ward, instance=config.instance, counters=self.counters)
        self.factory: ChainFactory = config.chain_factory or real_chain_factory
        self.q: Inbox[Event] = Inbox(MAX_CONTROL_EVENTS, self.counters, drop_counter="control_drops")
        self.beds: dict[str, _BedSlot] = {}
        self._key_bed: dict[str, str | None] = {}
        self._status_pub: Any = None
        self._decode_logged: set[str] = set()
        self._status_round = 0
        self._raw_subs: list[Any] = []
        self._raw_batch_seq: dict[str, int] = {}  # per bed, the last raw header.batch_seq seen
        self._largest_round = 0  # raw batches of the largest round since the last status
        self._arrivals = 0  # raw batches taken since _rate_t0
        self._rate_t0 = time.monotonic()
        self._rate_hz = 0.0  # raw batches per second over the last half second or more
        self._drained_at = time.monotonic()  # when _take_raw last looked at the rings
        self._status_busy_s = 0.0  # time in rounds since the last status
        import zenoh

        self._put_kind = zenoh.SampleKind.PUT

    # ---- callbacks: enqueue only -----------------------------------------------------------------

    def _on_setup(self, sample: Any) -> None:
        if sample.kind == self._put_kind:
            self.q.put(SetupUpdate(str(sample.key_expr), sample.payload.to_bytes()))

    def _on_alive(self, sample: Any) -> None:
        self.q.put(Alive(str(sample.key_expr), sample.kind == self._put_kind))

    def _reply_handler(self, bed: str) -> Any:
        import zenoh

        def on_reply(reply: Any) -> None:
            if reply.ok is not None:
                self.q.put(SetupReply(bed, reply.ok.payload.to_bytes(), ""))
            else:
                self.q.put(SetupReply(bed, None, reply.err.payload.to_string()))

        def on_done() -> None:
            self.q.put(SetupDone(bed))

        return zenoh.handlers.Callback(self.q.guard(on_reply), self.q.guard(on_done))

    # ---- declarations ----------------------------------------------------------------------------

    def declare(self, stack: ExitStack) -> None:
        """Declare subscribers, liveliness token and status publisher; undeclared when ``stack`` closes."""
        import zenoh.ext as zx

        w = self.ward
        history = None
        if self.cfg.history_batches > 0:
            history = zx.HistoryConfig(detect_late_publishers=True, max_samples=self.cfg.history_batches)
        recovery = zx.RecoveryConfig(heartbeat=True)
        exprs = (
            [keys.stream_expr(w, Stream.RAW)]
            if self.shard is None
            else [keys.stream_expr(w, Stream.RAW, b) for b in sorted(self.shard)]
        )
        setup_exprs = (
            [keys.stream_expr(w, Stream.SETUP)]
            if self.shard is None
            else [keys.stream_expr(w, Stream.SETUP, b) for b in sorted(self.shard)]
        )
        for e in setup_exprs:
            stack.enter_context(self.session.declare_subscriber(e, self.q.guard(self._on_setup)))
        stack.enter_context(
            self.session.liveliness().declare_subscriber(
                keys.bed_alive_expr(w, ACQUISITION), self.q.guard(self._on_alive), history=True
            )
        )
        import zenoh

        for e in exprs:
            ring = zenoh.handlers.RingChannel(self.cfg.queue_max_batches)
            self._raw_subs.append(
                stack.enter_context(
                    zx.declare_advanced_subscriber(
                        self.session, e, ring, history=history, recovery=recovery, subscriber_detection=True
                    )
                )
            )
        self._status_pub = stack.enter_context(
            declare_publisher(self.session, keys.service_status_key(w, SERVICE, self.cfg.instance), cache_messages=1)
        )
        stack.enter_context(
            self.session.liveliness().declare_token(keys.service_alive_key(w, SERVICE, self.cfg.instance))
        )
        stack.callback(self._close_beds)

    def _close_beds(self) -> None:
        for slot in self.beds.values():
            slot.pubs.close()
        self.beds.clear()

    # ---- worker ----------------------------------------------------------------------------------

    def work(self) -> None:
        """Process events until ``stop`` is set; publish status every ``status_period_s``."""
        next_status = time.monotonic() + min(0.5, self.cfg.status_period_s)
        next_housekeeping = 0.0
        while not self.stop.is_set():
            events = self._take_control()
            raw = self._take_raw(MAX_EVENTS_PER_ROUND)
            if raw:
                # every round waits for company until gather_s after its oldest batch can have arrived:
                # a busy worker's rounds then stay as large as an idle worker's (ADR 0090)
                self._gather(raw[0])
                events += self._take_control()
                raw += self._take_raw(MAX_EVENTS_PER_ROUND - len(raw))
            elif not events:  # idle: a control event wakes the worker at once, a raw batch within IDLE_POLL_S
                events = self.q.take(MAX_CONTROL_EVENTS, IDLE_POLL_S)
            self._largest_round = max(self._largest_round, len(raw))
            if events or raw:
                t0 = time.monotonic()
                self._handle_round(events + raw)
                self._status_busy_s += time.monotonic() - t0
            now = time.monotonic()
            if now >= next_housekeeping:
                self._retry_queries(now)
                next_housekeeping = now + HOUSEKEEPING_PERIOD_S
            if now >= next_status:
                self._publish_status(now)
                next_status = now + self.cfg.status_period_s
        self._publish_status(time.monotonic(), final=True)

    def _take_control(self) -> list[Event]:
        """The control events waiting (setup, query replies, liveliness), in their order."""
        return self.q.take(MAX_CONTROL_EVENTS)

    def _take_raw(self, limit: int) -> list[Event]:
        """Up to ``limit`` raw batches from the ring channels, stamped with the rings' previous drain."""
        out: list[Event] = []
        now = time.monotonic()
        arrived_after, self._drained_at = self._drained_at, now
        for sub in self._raw_subs:
            while len(out) < limit:
                try:
                    sample = sub.try_recv()
                    if sample is None:
                        break
                    out.append(RawIn(str(sample.key_expr), sample.payload.to_bytes(), arrived_after))
                except Exception:  # a sample zenoh cannot hand over: counted, the others go on
                    self.counters.add("callback_errors")
                    log.exception("estimator: taking a raw batch failed")
                    break
        return out

    def _gather(self, first: Event) -> None:
        """Let the round wait for more beds' batches, until ``gather_s`` after ``first`` can have arrived.

        Only when the input rate says at least :data:`GATHER_MIN_EXPECTED` more batches will arrive in
        that time: then the round's beds share one stacked model pass, which costs far less CPU per
        batch than small rounds; a quiet ward is not delayed for nothing. The wait counts from the
        earliest moment ``first`` can have arrived (the rings' previous drain), so no batch waits
        longer than ``gather_s`` for company, and a batch found after a round longer than that goes at
        once (docs/adr/0090-estimator-one-round-path.md).
        """
        now = time.monotonic()
        if now - self._rate_t0 >= 0.5:
            self._rate_hz = self._arrivals / (now - self._rate_t0)
            self._arrivals, self._rate_t0 = 0, now
        if not isinstance(first, RawIn) or self.cfg.gather_s <= 0:
            return
        if self._rate_hz * self.cfg.gather_s < GATHER_MIN_EXPECTED:
            return
        wait = first.arrived_after_s + self.cfg.gather_s - now
        if wait > 0:
            self.stop.wait(wait)

    def _handle_round(self, events: list[Event]) -> None:
        """Handle events in order; the raw batches between two control events form one round."""
        raw: dict[str, list[pb.RawBatch]] = {}
        for ev in events:
            match ev:
                case RawIn(key, payload, _):
                    self._arrivals += 1
                    try:
                        got = self._decode_raw(key, payload)
                    except Exception:
                        self.counters.add("worker_errors")
                        log.exception("estimator: raw batch on %s failed", key)
                        continue
                    if got is not None:
                        raw.setdefault(got[0], []).append(got[1])
                case _:
                    if raw:  # a control event (a new setup, a bed leaving) applies after the batches before it
                        self._estimate_round(raw)
                        raw = {}
                    self._handle(ev)
        if raw:
            self._estimate_round(raw)

    def _estimate_round(self, raw: dict[str, list[pb.RawBatch]]) -> None:
        """One round: every bed's batches through :func:`estimate_round`, then published bed by bed.

        ``stacked`` False (``--no-stacked``, the benchmark's baseline) makes each bed a round of one.
        """
        work: list[tuple[_BedSlot, list[pb.RawBatch]]] = []
        for bed, msgs in raw.items():
            try:
                slot = self._slot(bed)
                slot.last_data_t = time.monotonic()
                self.counters.add("batches_in", len(msgs))
                if len(msgs) > 1:
                    self.counters.add("coalesced_batches", len(msgs) - 1)
                slot.state.received(msgs)
                work.append((slot, msgs))
            except Exception:  # never let one bed stop the worker
                self.counters.add("worker_errors")
                log.exception("estimator: bed %s failed", bed)
        groups = [work] if self.cfg.stacked else [[w] for w in work]
        for group in groups:
            if len(group) > 1:
                self.counters.add("stacked_batches", len(group))
            done = estimate_round([(slot.state, msgs) for slot, msgs in group])
            for (slot, _), got in zip(group, done, strict=True):
                if isinstance(got, Exception):
                    self.counters.add("worker_errors")
                    log.error("estimator: bed %s failed: %s: %s", slot.state.bed, type(got).__name__, got)
                    got = []
                try:
                    self._publish(slot, got)
                except Exception:
                    self.counters.add("worker_errors")
                    log.exception("estimator: publishing bed %s failed", slot.state.bed)

    def _handle(self, ev: Event) -> None:
        try:
            match ev:
                case SetupUpdate(key, payload):
                    self._handle_setup_update(key, payload)
                case SetupReply(bed, payload, error):
                    self._handle_setup_reply(bed, payload, error)
                case SetupDone(bed):
                    self._handle_setup_done(bed)
                case Alive(key, alive):
                    self._handle_alive(key, alive)
        except Exception:  # never let one event stop the worker
            self.counters.add("worker_errors")
            log.exception("estimator: event %s failed", type(ev).__name__)

    def _bed_of(self, key: str, stream: Stream) -> str | None:
        """The bed of a concrete key, if it is this stream of a bed in the shard (cached per key)."""
        cache_key = f"{stream}|{key}"
        if cache_key in self._key_bed:
            return self._key_bed[cache_key]
        bed: str | None = None
        try:
            p = keys.parse_key(key)
            if p.kind == "stream" and p.stream == stream and p.ward == self.ward:
                bed = p.bed
        except KeyParseError:
            bed = None
        if bed is not None and self.shard is not None and bed not in self.shard:
            bed = None
        if len(self._key_bed) < 100_000:
            self._key_bed[cache_key] = bed
        return bed

    def _slot(self, bed: str) -> _BedSlot:
        slot = self.beds.get(bed)
        if slot is None:
            state = BedState(
                self.ward, bed, self.factory, self.counters, max_pending_batches=self.cfg.max_pending_batches
            )
            pubs = BedPublishers(self.session, self.ward, bed, source=self.source, cache_batches=self.cfg.cache_batches)
            slot = _BedSlot(state, pubs, last_data_t=time.monotonic())
            self.beds[bed] = slot
            log.info("bed %s appeared", bed)
            self._query_setup(slot)
        return slot

    def _decode_error(self, key: str, exc: Exception) -> None:
        self.counters.add("decode_errors")
        if key not in self._decode_logged and len(self._decode_logged) < 1000:
            self._decode_logged.add(key)
            log.warning("estimator: %s (further errors on this key are only counted)", exc)

    def _decode_raw(self, key: str, payload: bytes) -> tuple[str, pb.RawBatch] | None:
        bed = self._bed_of(key, Stream.RAW)
        if bed is None:
            self.counters.add("foreign_batches")
            return None
        try:
            msg = codec.decode(payload, pb.RawBatch, key=key)
            if msg.header.bed and msg.header.bed != bed:
                raise DecodeError(f"header names bed {msg.header.bed!r}, the key bed {bed!r}", key=key)
        except DecodeError as exc:
            self._decode_error(key, exc)
            if bed in self.beds:
                self.beds[bed].state.mark_gap()
            return None
        self._count_missed(bed, int(msg.header.batch_seq))
        return bed, msg

    def _count_missed(self, bed: str, batch_seq: int) -> None:
        """Count the raw batches of ``bed`` that never arrived (ring overflow, or lost beyond recovery).

        The acquisition numbers its batches on the key from 0; zenoh's recovery delivers them in order.
        A step back is a restarted acquisition (or a replay), not a loss.
        """
        last = self._raw_batch_seq.get(bed)
        if last is not None and batch_seq > last + 1:
            self.counters.add("dropped_batches", batch_seq - last - 1)
        self._raw_batch_seq[bed] = batch_seq

    def _publish(self, slot: _BedSlot, outs: list) -> None:
        t_last, sent = 0, 0
        try:
            for out in outs:
                t_last = slot.pubs.publish(out)
                sent += 1
        finally:  # one count per bed and round, of what did go out
            self.counters.add("messages_out", sent)
        if outs:
            t_in = outs[-1].input_publish_time_ns
            if t_in > 0:
                self.health.record_latency(t_last - t_in)
        if slot.state.status_changed:
            self._publish_bed_status(slot)

    def _publish_bed_status(self, slot: _BedSlot) -> None:
        st = slot.state
        msg = pb.Status(
            header=codec.make_header(pb.Status, ward=self.ward, bed=st.bed, source=self.source),
            service=SERVICE,
            instance=self.cfg.instance,
            level=st.status.level,
            text=f"bed {st.bed}: {st.status.text}",
            beds=[st.bed],
        )
        msg.counters.update(st.counts)
        msg.counters["pending_batches"] = st.pending_batches
        slot.pubs.publish_status(msg)
        st.status_changed = False

    def _take_setup(self, slot: _BedSlot, msg: pb.Setup, *, via: str) -> None:
        """Hand a bed its Setup (an update or a query's reply) and publish what that closes or releases.

        Then ``gc.freeze()`` (constant time): the chain a setup builds is never scanned by a full
        collection again, as the start-up objects frozen in ``main`` are not; with 100 beds' objects in
        gen 2 a full collection stopped the worker for about 100 ms (docs/benchmarks.md, "Estimator").
        The price: cyclic garbage alive at that moment is never collected, a few objects per setup."""
        slot.got_setup = True
        self._publish(slot, slot.state.on_setup(msg, via=via))
        gc.freeze()

    def _handle_setup_update(self, key: str, payload: bytes) -> None:
        bed = self._bed_of(key, Stream.SETUP)
        if bed is None:
            return
        try:
            msg = codec.decode(payload, pb.Setup, key=key)
        except DecodeError as exc:
            self._decode_error(key, exc)
            return
        self._take_setup(self._slot(bed), msg, via="update")

    def _handle_setup_reply(self, bed: str, payload: bytes | None, err: str) -> None:
        slot = self.beds.get(bed)
        if slot is None:
            return
        key = keys.setup_key(self.ward, bed)
        if payload is None:
            slot.state.on_setup_unavailable(f"the acquisition refused the query on {key}: {err}")
            return
        try:
            msg = codec.decode(payload, pb.Setup, key=key)
        except DecodeError as exc:
            self._decode_error(key, exc)
            slot.state.on_setup_unavailable(f"the reply on {key} is not a Setup: {exc.reason}")
            return
        self._take_setup(slot, msg, via="query")

    def _handle_setup_done(self, bed: str) -> None:
        slot = self.beds.get(bed)
        if slot is None:
            return
        slot.query_in_flight = False
        if not slot.got_setup:
            key = keys.setup_key(self.ward, bed)
            slot.state.on_setup_unavailable(
                f"no acquisition answered the query on {key} within {self.cfg.setup_timeout_s:g} s"
                f" (attempt {slot.query_attempts}; retrying every {self.cfg.setup_retry_s:g} s)"
            )
            slot.next_query_t = time.monotonic() + self.cfg.setup_retry_s
            if slot.state.status_changed:
                self._publish_bed_status(slot)

    def _handle_alive(self, key: str, alive: bool) -> None:
        try:
            p = keys.parse_key(key)
        except KeyParseError:
            return
        bed = p.bed
        if p.kind != "bed_alive" or bed is None or (self.shard is not None and bed not in self.shard):
            return
        if not alive and bed not in self.beds:
            return
        slot = self._slot(bed)
        was_offline = slot.state.alive is False
        self._publish(slot, slot.state.on_alive(alive))
        if alive and was_offline:
            slot.got_setup = False
            self._query_setup(slot)  # a restarted acquisition may hold a new setup
        if not alive:
            slot.last_data_t = time.monotonic()
        if slot.state.status_changed:
            self._publish_bed_status(slot)

    def _query_setup(self, slot: _BedSlot) -> None:
        if slot.query_in_flight:
            return
        slot.query_in_flight = True
        slot.query_attempts += 1
        key = keys.setup_key(self.ward, slot.state.bed)
        try:
            self.session.get(key, self._reply_handler(slot.state.bed), timeout=self.cfg.setup_timeout_s)
        except Exception as exc:
            slot.query_in_flight = False
            slot.next_query_t = time.monotonic() + self.cfg.setup_retry_s
            slot.state.on_setup_unavailable(f"the query on {key} failed: {exc}")

    def _retry_queries(self, now: float) -> None:
        for bed, slot in list(self.beds.items()):
            st = slot.state
            if st.phase == BedPhase.WAITING_SETUP and not slot.query_in_flight and now >= slot.next_query_t:
                self._query_setup(slot)
            if st.alive is False and now - slot.last_data_t > self.cfg.forget_after_s:
                log.info("bed %s forgotten (acquisition gone for %.0f s)", bed, now - slot.last_data_t)
                slot.pubs.close()
                del self.beds[bed]
                self._raw_batch_seq.pop(bed, None)

    def _publish_status(self, now: float, *, final: bool = False) -> None:
        served = [b for b, s in self.beds.items() if s.state.served]
        pending = sum(s.state.pending_batches for s in self.beds.values())
        msg = self.health.status(
            beds_total=len(self.beds),
            beds_served=served,
            backlog=self._largest_round,
            pending=pending,
            busy_s=self._status_busy_s,
        )
        self._largest_round, self._status_busy_s = 0, 0.0
        if final:
            msg.text = "stopping: " + msg.text
            mark_stopping(msg)
        if self._status_pub is not None:
            try:
                stamp_and_put(self._status_pub, msg, self.source)
            except Exception:
                self.counters.add("status_errors")
        if not final and self.beds:
            # re-announce the bed statuses (changes go out at once), a fifth of the beds per period, so that a
            # status period never stalls the worker for long (100 beds: 20 messages)
            slots = list(self.beds.values())
            k = max(1, -(-len(slots) // BED_STATUS_ROUNDS))
            start = (self._status_round * k) % len(slots)
            self._status_round += 1
            for slot in (slots + slots)[start : start + k]:
                try:
                    self._publish_bed_status(slot)
                except Exception:
                    self.counters.add("status_errors")
