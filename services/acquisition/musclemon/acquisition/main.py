"""``musclemon acquisition``: read one bed's Arduino over serial and publish its force samples.

Pipeline (each step its own module): :mod:`.serial_link` (port, reconnect, ``--port auto``) →
:class:`musclemon.serial_protocol.LineParser` (frames, checksums, every dropped byte counted) →
:mod:`.stream` (sequence and time unwrapping, gaps, resets, newtons) → :mod:`.clock` (device → host
time) → batches → :mod:`.publisher` (AdvancedPublisher with cache, liveliness, status, setup,
commands). Flags, units and keys: services/acquisition/README.md.
"""

from __future__ import annotations

import argparse
import gc
import logging
import sys
import threading
from pathlib import Path

from musclemon.acquisition.config import (
    DEFAULT_BATCH_MAX_LATENCY_MS,
    DEFAULT_BATCH_MAX_SAMPLES,
    DEFAULT_CACHE_S,
    MODES,
    AcquisitionConfig,
)
from musclemon.acquisition.serial_link import DEFAULT_PORT_GLOBS
from musclemon.acquisition.service import serve
from musclemon.acquisition.setup_store import SetupStore
from musclemon.argtypes import float_in, identifier, positive_float, positive_int
from musclemon.bus.config import add_bus_args, config_from_parsed
from musclemon.bus.service import default_instance, install_stop_handlers
from musclemon.errors import MusclemonError, SetupError
from musclemon.serial_protocol import DEFAULT_BAUD, MAX_RATE_HZ, MIN_RATE_HZ


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon acquisition",
        description="Read one bed's Arduino (HX711 load cell) over serial and publish its force samples on the bus.",
    )
    p.add_argument("--ward", type=identifier("ward"), required=True, help="ward id")
    p.add_argument("--bed", type=identifier("bed"), required=True, help="bed id")
    p.add_argument(
        "--port", required=True, help="serial device (e.g. /dev/ttyACM0), or 'auto' to find it by USB id / hello line"
    )
    p.add_argument("--setup", required=True, type=Path, help="the bed's setup TOML (kept up to date by push/retare)")
    p.add_argument(
        "--state-dir",
        type=Path,
        default=None,
        help="folder of the setup's state file (revision, device sessions); default $MUSCLEMON_STATE_DIR,"
        " systemd's $STATE_DIRECTORY, $XDG_STATE_HOME/musclemon or ~/.local/state/musclemon",
    )
    p.add_argument("--baud", type=int, default=DEFAULT_BAUD, help=f"baud rate, bit/s (default {DEFAULT_BAUD})")
    p.add_argument(
        "--no-autobaud",
        action="store_true",
        help="keep --baud even when the port yields only garbage (default: try common rates in turn)",
    )
    p.add_argument(
        "--rate-hz",
        type=float_in(MIN_RATE_HZ, MAX_RATE_HZ, unit="Hz"),
        default=None,
        help="ask the device for this sample rate, Hz (default: keep its own)",
    )
    p.add_argument(
        "--batch-max-samples",
        type=positive_int,
        default=DEFAULT_BATCH_MAX_SAMPLES,
        help=f"publish a batch when it holds this many samples (default {DEFAULT_BATCH_MAX_SAMPLES})",
    )
    p.add_argument(
        "--batch-max-latency-ms",
        type=positive_float,
        default=DEFAULT_BATCH_MAX_LATENCY_MS,
        help=f"publish a batch when its oldest sample waited this long, ms (default {DEFAULT_BATCH_MAX_LATENCY_MS:g})",
    )
    p.add_argument(
        "--cache-s",
        type=positive_float,
        default=DEFAULT_CACHE_S,
        help=f"publisher cache for late or recovering subscribers, s of samples (default {DEFAULT_CACHE_S:g})",
    )
    p.add_argument(
        "--heartbeat-s", type=positive_float, default=0.5, help="sample-miss heartbeat period, s (default 0.5)"
    )
    p.add_argument("--status-period-s", type=positive_float, default=1.0, help="status report period, s (default 1)")
    p.add_argument(
        "--retare-window-s", type=positive_float, default=1.0, help="re-tare averaging window, s (default 1)"
    )
    p.add_argument(
        "--retare-max-spread-n",
        type=float,
        default=2.0,
        help="refuse a re-tare when the force varies more than this over the window, N (default 2)",
    )
    p.add_argument(
        "--stall-s", type=positive_float, default=2.0, help="no byte for this long: poke the device, then reconnect, s"
    )
    p.add_argument(
        "--garbage-timeout-s",
        type=positive_float,
        default=3.0,
        help="bytes but no valid line for this long (wrong baud?): reconnect, s (default 3)",
    )
    p.add_argument("--backoff-max-s", type=positive_float, default=2.0, help="longest reconnect backoff, s (default 2)")
    p.add_argument(
        "--port-glob",
        action="append",
        default=None,
        help=f"with --port auto: paths to probe, repeatable (default {' '.join(DEFAULT_PORT_GLOBS)})",
    )
    p.add_argument(
        "--device-id", type=identifier("device"), default=None, help="with --port auto: accept only this device id"
    )
    p.add_argument(
        "--probe-timeout-s",
        type=positive_float,
        default=2.5,
        help="with --port auto: wait this long for a candidate's hello (an Uno reboots on open), s (default 2.5)",
    )
    p.add_argument(
        "--instance",
        type=identifier("instance"),
        default=None,
        help="instance id in message sources (default <host>-<pid>)",
    )
    p.add_argument(
        "--data-mode",
        choices=sorted(MODES),
        default="live",
        help="generation mode stamped on messages (a simulated device forces demo)",
    )
    p.add_argument("--log-level", default="INFO", help="logging level (default INFO)")
    add_bus_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    conf = config_from_parsed(parser, args)
    try:
        SetupStore(args.setup, state_dir=args.state_dir)  # fail early, with every problem, before opening anything
    except SetupError as exc:
        print(f"musclemon acquisition: {exc}", file=sys.stderr)
        return 2
    cfg = AcquisitionConfig(
        ward=args.ward,
        bed=args.bed,
        port=args.port,
        setup_path=args.setup,
        state_dir=args.state_dir,
        zenoh_config=conf,
        baud=args.baud,
        rate_hz=args.rate_hz,
        batch_max_samples=args.batch_max_samples,
        batch_max_latency_s=args.batch_max_latency_ms / 1e3,
        cache_s=args.cache_s,
        heartbeat_s=args.heartbeat_s,
        status_period_s=args.status_period_s,
        retare_window_s=args.retare_window_s,
        retare_max_spread_n=args.retare_max_spread_n,
        stall_s=args.stall_s,
        garbage_timeout_s=args.garbage_timeout_s,
        backoff_max_s=args.backoff_max_s,
        port_globs=tuple(args.port_glob) if args.port_glob else DEFAULT_PORT_GLOBS,
        device_id=args.device_id,
        probe_timeout_s=args.probe_timeout_s,
        autobaud=not args.no_autobaud,
        instance=args.instance or default_instance(),
        mode=args.data_mode,
    )
    stop = threading.Event()
    install_stop_handlers(stop)
    # Everything allocated so far lives as long as the process: keep the collector off it, so a
    # full collection in the loop costs less (tail latency, docs/benchmarks.md).
    gc.collect()
    gc.freeze()
    return run(cfg, stop)


def run(config: AcquisitionConfig, stop: threading.Event) -> int:
    """Run until ``stop`` is set; returns 0 (every fault on the way is counted, not raised)."""
    return serve(config, stop)


__all__ = ["AcquisitionConfig", "MusclemonError", "build_parser", "main", "run"]
