"""``musclemon logger``: record every stream of a ward into MCAP files, nothing lost.

One AdvancedSubscriber on the ward's key expression (history + recovery with heartbeat + sample-miss
listener) receives every stream: publishers with a cache (the acquisition's raw stream) are filled
from it after a logger restart or a network cut, plain publishers are received as usual. The callback
only enqueues ``(key, bytes, receive time)``; one thread writes (musclemon.logger.recorder).

Keys read: ``--keys`` (default everything of the ward, ``musclemon/<ward>/**``). Keys written:
``…/svc/logger/<instance>/status`` (Status, every ``--status-period-s``), ``…/event`` (Event: gaps,
files opened/closed, disk errors) and the liveliness token ``…/alive``. See services/logger/README.md.
"""

from __future__ import annotations

import argparse
import logging
import queue
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from musclemon import keys
from musclemon.bus.config import add_bus_args, config_from_parsed
from musclemon.bus.service import Counters, default_instance, install_stop_handlers, make_status, mark_stopping
from musclemon.bus.session import open_session
from musclemon.contract import topic_for_key
from musclemon.errors import InvalidIdError
from musclemon.ids import validate_id
from musclemon.logger.backfill import MAX_IN_FLIGHT
from musclemon.logger.recorder import SERVICE, Recorder, RecorderSettings
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording.policy import DEFAULT_POLICY, EstimatePolicy

log = logging.getLogger(__name__)

_MISS = "\x00miss"  # queue markers: a sample-miss report, a reply to the setup query, cache replies
_SETUP_REPLY = "\x00setup"
_BACKFILL = "\x00backfill"
_BACKFILL_DONE = "\x00backfill-done"
BACKFILL_TIMEOUT_S = 5.0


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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon logger",
        description="Record every stream of a ward (raw samples, setups, kinematics, muscles, summaries, "
        "status, alarms, events) into rotating MCAP files. Cached streams are recovered after a restart or "
        "a network cut; what cannot be recovered is recorded as a gap event.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the MCAP files (created if missing)")
    p.add_argument("--ward", default="demo", help="ward id (default: demo, as the other services)")
    p.add_argument(
        "--keys", default=None, metavar="EXPR", help="zenoh key expression to record (default: musclemon/<ward>/**)"
    )
    p.add_argument(
        "--rotate-mb", type=float, default=256.0, metavar="N", help="start a new file after N MiB (default: 256)"
    )
    p.add_argument(
        "--rotate-s", type=float, default=3600.0, metavar="S", help="start a new file after S seconds (default: 3600)"
    )
    p.add_argument(
        "--chunk-kb", type=float, default=256.0, metavar="N", help="close a chunk at N KiB uncompressed (default: 256)"
    )
    p.add_argument(
        "--chunk-s",
        type=float,
        default=0.5,
        metavar="S",
        help="close a chunk S seconds after its first message (default: 0.5); a SIGKILL loses at most this much",
    )
    p.add_argument(
        "--retry-s", type=float, default=5.0, metavar="S", help="after a disk error, try a new file every S seconds"
    )
    p.add_argument(
        "--buffer-messages", type=int, default=200_000, metavar="N", help="messages kept while the disk fails"
    )
    p.add_argument(
        "--max-queue-messages",
        type=int,
        default=1_000_000,
        metavar="N",
        help="received messages waiting for the writer, at most (default 1000000); beyond, counted drops and a gap",
    )
    p.add_argument(
        "--status-period-s", type=float, default=1.0, metavar="S", help="status publication period (default: 1)"
    )
    p.add_argument(
        "--no-resume", action="store_true", help="do not read the newest earlier file to detect gaps across a restart"
    )
    p.add_argument(
        "--no-backfill",
        action="store_true",
        help="record a hole in a stream as lost at once, without first asking the publishers' caches for it",
    )
    p.add_argument(
        "--backfill-timeout-s",
        type=float,
        default=BACKFILL_TIMEOUT_S,
        help=f"how long a cache query for a hole may take (default {BACKFILL_TIMEOUT_S:g} s)",
    )
    p.add_argument(
        "--backfill-max-queries",
        type=int,
        default=MAX_IN_FLIGHT,
        help=f"cache queries for holes out at once; the others wait their turn (default {MAX_IN_FLIGHT})",
    )
    p.add_argument(
        "--record-estimates",
        default=DEFAULT_POLICY.value,
        choices=[e.value for e in EstimatePolicy],
        help=f"the ward's recording policy (default {DEFAULT_POLICY.value}): 'recompute' writes raw, setups,"
        " summaries, alarms and status in full and leaves the per-sample estimates (kinematics, muscles) out,"
        " for readers to recompute; 'full' writes every estimate too (docs/adr/0091-recording-policy.md)",
    )
    p.add_argument("--instance", default=None, help="instance id in the status keys (default: <host>-<pid>)")
    add_bus_args(p)
    return p


def config_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> LoggerConfig:
    try:
        ward = validate_id(args.ward, what="ward")
        instance = args.instance or default_instance()
        keys.service_status_key(ward, SERVICE, instance)
    except InvalidIdError as exc:
        parser.error(str(exc))
    for name in ("rotate_mb", "rotate_s", "chunk_kb", "chunk_s", "retry_s", "status_period_s", "backfill_timeout_s"):
        v = getattr(args, name)
        if not v > 0:
            parser.error(f"--{name.replace('_', '-')} must be positive, got {v}")
    if args.max_queue_messages < 1:
        parser.error(f"--max-queue-messages must be >= 1, got {args.max_queue_messages}")
    if args.backfill_max_queries < 1:
        parser.error(f"--backfill-max-queries must be >= 1, got {args.backfill_max_queries}")
    if args.buffer_messages < 0:
        parser.error(f"--buffer-messages must be >= 0, got {args.buffer_messages}")
    expr = args.keys or keys.ward_expr(ward)
    try:
        import zenoh

        zenoh.KeyExpr(expr)
    except Exception as exc:  # zenoh.ZError
        parser.error(f"--keys {expr!r}: not a valid key expression ({exc})")
    zconf = config_from_parsed(parser, args)
    settings = RecorderSettings(
        out_dir=Path(args.out),
        ward=ward,
        instance=instance,
        keys_expr=expr,
        record_estimates=EstimatePolicy(args.record_estimates),
        rotate_bytes=int(args.rotate_mb * 1024 * 1024),
        rotate_s=float(args.rotate_s),
        chunk_size_bytes=int(args.chunk_kb * 1024),
        chunk_duration_s=float(args.chunk_s),
        retry_s=float(args.retry_s),
        buffer_messages=int(args.buffer_messages),
        resume=not args.no_resume,
        backfill=not args.no_backfill,
        backfill_max_queries=int(args.backfill_max_queries),
    )
    return LoggerConfig(
        zenoh=zconf,
        settings=settings,
        status_period_s=float(args.status_period_s),
        max_queue_messages=int(args.max_queue_messages),
        backfill_timeout_s=float(args.backfill_timeout_s),
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s logger %(levelname)s %(message)s")
    config = config_from_args(parser, args)
    stop = threading.Event()
    install_stop_handlers(stop)
    return run(config, stop)


def run(config: LoggerConfig, stop: threading.Event) -> int:
    """Record until ``stop`` is set; finish the open file; return 0."""
    import zenoh
    import zenoh.ext as zext

    s = config.settings
    counters = Counters()
    started = time.monotonic_ns()
    q: queue.SimpleQueue = queue.SimpleQueue()
    source_keys: dict[str, str] = {}

    max_queue = config.max_queue_messages

    def on_sample(sample: Any) -> None:
        try:
            if q.qsize() >= max_queue:  # the writer cannot keep up: bounded memory, counted loss
                counters.add("messages_dropped_queue_full")
                return
            key = str(sample.key_expr)
            q.put((key, sample.payload.to_bytes(), time.time_ns()))
            si = sample.source_info
            if si is not None:
                sid = str(si.source_id)
                if sid not in source_keys:
                    source_keys[sid] = key
        except Exception:
            counters.add("callback_errors")

    def on_miss(miss: Any) -> None:
        try:
            q.put((_MISS, (str(miss.source), int(miss.nb)), time.time_ns()))
        except Exception:
            counters.add("callback_errors")

    def backfill_handler(key: str, query: int) -> Any:
        def on_reply(reply: Any) -> None:
            try:
                if reply.ok is not None:
                    q.put((_BACKFILL, (str(reply.ok.key_expr), reply.ok.payload.to_bytes()), time.time_ns()))
            except Exception:
                counters.add("callback_errors")

        def on_done() -> None:
            q.put((_BACKFILL_DONE, (key, query), time.time_ns()))

        return zenoh.handlers.Callback(on_reply, on_done)

    def ask_caches() -> None:
        for key, query in rec.backfill_requests():
            try:
                session.get(
                    keys.adv_expr(key),
                    backfill_handler(key, query),
                    timeout=config.backfill_timeout_s,
                    accept_replies=zenoh.ReplyKeyExpr.ANY,  # replies carry the data key, not the @adv one
                    consolidation=zenoh.ConsolidationMode.NONE,  # every cached message, not the latest
                )
            except Exception as exc:  # the gap is then settled as lost, with the reason
                counters.add("backfill_errors")
                log.warning("logger: cache query for %s failed: %s", key, exc)
                rec.backfill_done(key, query, time.time_ns())

    def on_setup_reply(reply: Any) -> None:
        try:
            if reply.ok is not None:
                sm = reply.ok
                q.put((_SETUP_REPLY, (str(sm.key_expr), sm.payload.to_bytes()), time.time_ns()))
        except Exception:
            counters.add("callback_errors")

    session = open_session(config.zenoh, stop, what="musclemon logger")
    if session is None:
        return 0  # stopped before the router answered
    with session:
        event_key = keys.service_event_key(s.ward, SERVICE, s.instance)
        status_key = keys.service_status_key(s.ward, SERVICE, s.instance)
        event_pub = session.declare_publisher(event_key, encoding=zenoh.Encoding(topic_for_key(event_key).encoding))
        status_pub = session.declare_publisher(status_key, encoding=zenoh.Encoding(topic_for_key(status_key).encoding))
        pending_events: list[pb.Event] = []
        rec = Recorder(s, counters, publish_event=pending_events.append)
        rec.start()
        history = zext.HistoryConfig(detect_late_publishers=True, max_age=config.history_max_age_s)
        sub = zext.declare_advanced_subscriber(
            session,
            s.keys_expr,
            on_sample,
            history=history,
            recovery=zext.RecoveryConfig(heartbeat=True),
            subscriber_detection=True,
        )
        miss_listener = sub.sample_miss_listener(on_miss)
        token = session.liveliness().declare_token(keys.service_alive_key(s.ward, SERVICE, s.instance))
        session.get(keys.stream_expr(s.ward, keys.Stream.SETUP), on_setup_reply, timeout=config.setup_query_timeout_s)
        files = rec.writer.path if rec.writer else "none (see the error above)"
        print(f"logger ready: ward {s.ward}, keys {s.keys_expr}, writing {files}", flush=True)
        status_seq = 0
        next_status = time.monotonic()
        try:
            while not stop.is_set():
                _drain(q, rec, source_keys, stop)
                ask_caches()
                rec.tick()
                now = time.monotonic()
                if now >= next_status:
                    next_status = now + config.status_period_s
                    status_seq += 1
                    counters.set_gauge("queued_messages", q.qsize())  # received, not yet handed to the writer
                    _publish_status(rec, counters, status_pub, started, status_seq)
                for ev in pending_events:
                    event_pub.put(codec.encode(ev))
                pending_events.clear()
        finally:
            miss_listener.undeclare()
            sub.undeclare()
            _drain(q, rec, source_keys, None)
            rec.close()
            for ev in pending_events:
                event_pub.put(codec.encode(ev))
            status_seq += 1
            _publish_status(rec, counters, status_pub, started, status_seq, final=True)
            token.undeclare()
    unwritten = rec.gauges()["buffered_messages"]
    if unwritten:
        print(f"logger: ERROR {int(unwritten)} received messages could not be written: {rec.error}", flush=True)
    written = counters.get("messages_written")
    print(f"logger stopped: {written} messages in {len(rec.files)} file(s), {counters.get('gaps')} gap(s)", flush=True)
    for f in rec.files:
        print(f"  {f}", flush=True)
    return 0


def _drain(q: queue.SimpleQueue, rec: Recorder, source_keys: dict[str, str], stop: threading.Event | None) -> None:
    """Write what is queued; wait up to 50 ms for the first item when idle (so ticks keep coming)."""
    deadline = time.monotonic() + 0.05
    first = True
    while True:
        try:
            item = q.get(timeout=0.05) if first and stop is not None else q.get_nowait()
        except queue.Empty:
            return
        first = False
        key, data, t = item
        if key == _MISS:
            source, nb = data
            rec.handle_miss(source, nb, source_keys.get(source, ""), t)
        elif key == _SETUP_REPLY:
            rec.handle_setup_reply(data[0], data[1], t)
        elif key == _BACKFILL:
            rec.handle_backfill(data[0], data[1], t)
        elif key == _BACKFILL_DONE:
            rec.backfill_done(data[0], data[1], t)
        else:
            rec.handle(key, data, t)
        if time.monotonic() > deadline and stop is not None:
            return


def _publish_status(
    rec: Recorder, counters: Counters, pub: Any, started: int, seq: int, *, final: bool = False
) -> None:
    for k, v in rec.gauges().items():
        counters.set_gauge(k, v)
    text = rec.text if not final else f"stopped; {rec.text}"
    msg = make_status(
        ward=rec.s.ward,
        service=SERVICE,
        instance=rec.s.instance,
        counters=counters,
        started_ns=started,
        level=rec.level,
        text=text,
        batch_seq=seq,
    )
    if final:
        mark_stopping(msg)
    else:
        rec.write_own(rec.status_key, msg)
    try:
        pub.put(codec.encode(msg))
    except Exception:
        counters.add("status_publish_errors")


if __name__ == "__main__":
    sys.exit(main())
