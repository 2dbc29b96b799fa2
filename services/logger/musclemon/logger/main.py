"""``musclemon logger``: record every stream of a ward into MCAP files, nothing lost.

One AdvancedSubscriber on the ward's key expression (history + recovery with heartbeat + sample-miss
listener) receives every stream: publishers with a cache (the acquisition's raw stream) are filled
from it after a logger restart or a network cut, plain publishers are received as usual. The callback
only enqueues ``(key, bytes, receive time)``; one worker writes (musclemon.logger.service, musclemon.logger.recorder).

Keys read: ``--keys`` (default everything of the ward, ``musclemon/<ward>/**``). Keys written:
``…/svc/logger/<instance>/status`` (Status, every ``--status-period-s``), ``…/event`` (Event: gaps,
files opened/closed, disk errors) and the liveliness token ``…/alive``. See services/logger/README.md.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from contextlib import ExitStack
from pathlib import Path

from musclemon import keys
from musclemon.argtypes import identifier, non_negative_int, positive_float, positive_int
from musclemon.bus.config import add_bus_args, config_from_parsed
from musclemon.bus.service import default_instance, install_stop_handlers
from musclemon.bus.session import open_session
from musclemon.logger.backfill import MAX_IN_FLIGHT
from musclemon.logger.recorder import RecorderSettings
from musclemon.logger.service import BACKFILL_TIMEOUT_S, LoggerConfig, LoggerService
from musclemon.recording.policy import DEFAULT_POLICY, EstimatePolicy

__all__ = ["LoggerConfig", "build_parser", "config_from_args", "main", "run"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon logger",
        description="Record every stream of a ward (raw samples, setups, kinematics, muscles, summaries, "
        "status, alarms, events) into rotating MCAP files. Cached streams are recovered after a restart or "
        "a network cut; what cannot be recovered is recorded as a gap event.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the MCAP files (created if missing)")
    p.add_argument(
        "--ward", type=identifier("ward"), default="demo", help="ward id (default: demo, as the other services)"
    )
    p.add_argument(
        "--keys", default=None, metavar="EXPR", help="zenoh key expression to record (default: musclemon/<ward>/**)"
    )
    p.add_argument(
        "--rotate-mb",
        type=positive_float,
        default=256.0,
        metavar="N",
        help="start a new file after N MiB (default: 256)",
    )
    p.add_argument(
        "--rotate-s",
        type=positive_float,
        default=3600.0,
        metavar="S",
        help="start a new file after S seconds (default: 3600)",
    )
    p.add_argument(
        "--chunk-kb",
        type=positive_float,
        default=256.0,
        metavar="N",
        help="close a chunk at N KiB uncompressed (default: 256)",
    )
    p.add_argument(
        "--chunk-s",
        type=positive_float,
        default=0.5,
        metavar="S",
        help="close a chunk S seconds after its first message (default: 0.5); a SIGKILL loses at most this much",
    )
    p.add_argument(
        "--retry-s",
        type=positive_float,
        default=5.0,
        metavar="S",
        help="after a disk error, try a new file every S seconds",
    )
    p.add_argument(
        "--buffer-messages",
        type=non_negative_int,
        default=200_000,
        metavar="N",
        help="messages kept while the disk fails",
    )
    p.add_argument(
        "--max-queue-messages",
        type=positive_int,
        default=1_000_000,
        metavar="N",
        help="received messages waiting for the writer, at most (default 1000000); beyond, counted drops and a gap",
    )
    p.add_argument(
        "--status-period-s",
        type=positive_float,
        default=1.0,
        metavar="S",
        help="status publication period (default: 1)",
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
        type=positive_float,
        default=BACKFILL_TIMEOUT_S,
        help=f"how long a cache query for a hole may take (default {BACKFILL_TIMEOUT_S:g} s)",
    )
    p.add_argument(
        "--backfill-max-queries",
        type=positive_int,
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
    p.add_argument(
        "--instance",
        type=identifier("instance"),
        default=None,
        help="instance id in the status keys (default: <host>-<pid>)",
    )
    add_bus_args(p)
    return p


def config_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> LoggerConfig:
    ward, instance = args.ward, args.instance or default_instance()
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
    session = open_session(config.zenoh, stop, what="musclemon logger")
    if session is None:
        return 0  # stopped before the router answered
    s = config.settings
    with session, ExitStack() as stack:
        svc = LoggerService(session, config, stop)
        svc.declare(stack)
        files = svc.rec.writer.path if svc.rec.writer else "none (see the error above)"
        print(f"logger ready: ward {s.ward}, keys {s.keys_expr}, writing {files}", flush=True)
        svc.work()
    rec, counters = svc.rec, svc.counters
    unwritten = rec.gauges()["buffered_messages"]
    if unwritten:
        print(f"logger: ERROR {int(unwritten)} received messages could not be written: {rec.error}", flush=True)
    written = counters.get("messages_written")
    print(f"logger stopped: {written} messages in {len(rec.files)} file(s), {counters.get('gaps')} gap(s)", flush=True)
    for f in rec.files:
        print(f"  {f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
