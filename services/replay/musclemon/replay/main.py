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
import sys
import tempfile
import threading
from pathlib import Path

from musclemon.argtypes import non_negative_float, positive_float
from musclemon.bus.config import add_bus_args, config_from_parsed
from musclemon.bus.service import install_stop_handlers
from musclemon.bus.session import open_session
from musclemon.errors import InvalidIdError, MusclemonError
from musclemon.ids import validate_id
from musclemon.model.version import model_version
from musclemon.recording.estimates import files_to_recompute, recompute
from musclemon.recording.policy import EstimatePolicy
from musclemon.recording.reader import RecordingInfo, SchemaVersionError, is_complete, overview, scan
from musclemon.replay.config import ReplayConfig, ReplayStats
from musclemon.replay.service import SPIN_S, replay
from musclemon.replay.timeline import make_topic_filter, mark_replayed, remap_key

__all__ = [
    "SPIN_S",
    "ReplayConfig",
    "ReplayStats",
    "build_parser",
    "main",
    "make_topic_filter",
    "mark_replayed",
    "remap_key",
    "replay",
    "run",
]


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
    p.add_argument("--rate", type=positive_float, default=1.0, metavar="R", help="speed factor (default 1 = real time)")
    p.add_argument("--loop", action="store_true", help="start again at the end until stopped")
    p.add_argument("--start-offset", type=non_negative_float, default=0.0, metavar="S", help="skip the first S seconds")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S", help="replay S seconds of recording")
    p.add_argument("--keys", default=None, metavar="EXPR", help="replay only recorded keys matching EXPR")
    p.add_argument("--remap-ward", default=None, metavar="W2", help="publish under ward W2")
    p.add_argument("--remap-bed", action="append", default=None, metavar="OLD=NEW", help="publish bed OLD as NEW")
    p.add_argument("--as-fast-as-possible", action="store_true", help="ignore the timing")
    p.add_argument("--all", action="store_true", help="replay every stream, not only raw and setup")
    p.add_argument(
        "--wait-subscribers-s",
        type=non_negative_float,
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
    p.add_argument(
        "--linger-s", type=non_negative_float, default=1.0, metavar="S", help="keep serving setups S s after the end"
    )
    p.add_argument(
        "--preroll-s",
        type=non_negative_float,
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
