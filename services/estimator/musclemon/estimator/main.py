"""``musclemon estimator``: the full muscle model, live, for every bed of a ward (or a shard of it).

See services/estimator/README.md for the flags, the keys read and written, and the behaviour on
restarts, gaps and bad setups.
"""

from __future__ import annotations

import argparse
import gc
import logging
import os
import sys
import threading
from contextlib import ExitStack
from typing import Any

from musclemon.argtypes import bed_selection, float_in, identifier, non_negative_int, positive_float, positive_int
from musclemon.bus.config import add_bus_args, config_from_parsed
from musclemon.bus.service import default_instance, install_stop_handlers
from musclemon.bus.session import open_session

log = logging.getLogger("musclemon.estimator")


def build_parser() -> argparse.ArgumentParser:
    from musclemon.estimator.config import EstimatorConfig  # its defaults are the flags'

    p = argparse.ArgumentParser(
        prog="musclemon estimator",
        description="Run the muscle model (EJAEM → musculoskeletal model → static optimization → Hill model)"
        " live for every bed of a ward, or for a shard of its beds, and publish kinematics, muscle states"
        " and repetition/set summaries per bed.",
    )
    p.add_argument("--ward", type=identifier("ward"), default="demo", help="ward id (default demo)")
    p.add_argument(
        "--beds",
        type=bed_selection,
        default=None,
        metavar="SELECTION",
        help="serve only these beds, e.g. 1-20,31 (default: every bed of the ward); lets several estimators"
        " split a hospital",
    )
    p.add_argument(
        "--instance",
        type=identifier("instance"),
        default=None,
        help="instance id in status keys (default: <host>-<pid>)",
    )
    p.add_argument(
        "--status-period-s", type=positive_float, default=2.0, help="seconds between status messages (default 2)"
    )
    p.add_argument(
        "--history-batches",
        type=non_negative_int,
        default=5,
        help="raw batches per bed fetched from the acquisition's cache on start (warms the filters; default 5,"
        " 0 = none)",
    )
    p.add_argument(
        "--queue-max-batches",
        type=positive_int,
        default=20_000,
        help="input queue bound in raw batches; beyond it batches are dropped, counted and flagged as gaps"
        " (default 20000)",
    )
    p.add_argument(
        "--max-pending-batches",
        type=non_negative_int,
        default=50,
        help="raw batches kept per bed while it has no usable setup (default 50)",
    )
    p.add_argument("--setup-timeout-s", type=positive_float, default=2.0, help="timeout of a setup query (default 2 s)")
    p.add_argument(
        "--setup-retry-s",
        type=positive_float,
        default=5.0,
        help="seconds between setup queries of a bed without one (default 5)",
    )
    p.add_argument(
        "--forget-after-s",
        type=positive_float,
        default=300.0,
        help="forget a bed this many seconds after its acquisition's liveliness token went (default 300)",
    )
    p.add_argument(
        "--cache-batches",
        type=non_negative_int,
        default=100,
        help="output messages kept per key for subscribers that recover after a blip (default 100, 0 = no cache)",
    )
    p.add_argument(
        "--gil-switch-interval-ms",
        type=positive_float,
        default=float(os.environ.get("MUSCLEMON_GIL_SWITCH_MS", "1.0")),
        help="Python's thread switch interval: how long a zenoh callback may wait for the interpreter while the"
        " worker computes (default 1 ms; Python's own default is 5 ms)",
    )
    p.add_argument(
        "--gather-ms",
        type=float_in(0, 1000, unit="ms"),
        default=1e3 * EstimatorConfig.gather_s,
        help="a round waits for other beds' batches until this long after its oldest batch can have arrived, so"
        " that they share one stacked model pass; only when the input rate promises at least two more in that"
        " time, so a quiet ward is not delayed (default %(default)g ms; 0: never wait)",
    )
    p.add_argument(
        "--no-stacked",
        dest="stacked",
        action="store_false",
        help="make each bed a round of its own instead of all the round's beds in one stacked model pass"
        " (the same outputs, bit for bit; more CPU: the benchmark's baseline)",
    )
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    add_bus_args(p)
    return p


def config_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Any:
    """Validate the flags (``parser.error`` naming the value on a bad one) and build the config."""
    from musclemon.estimator.config import EstimatorConfig

    beds, instance = args.beds, args.instance or default_instance()
    conf = config_from_parsed(parser, args)
    return EstimatorConfig(
        ward=args.ward,
        zenoh_config=conf,
        instance=instance,
        beds=beds,
        status_period_s=args.status_period_s,
        history_batches=args.history_batches,
        queue_max_batches=args.queue_max_batches,
        max_pending_batches=args.max_pending_batches,
        setup_timeout_s=args.setup_timeout_s,
        setup_retry_s=args.setup_retry_s,
        forget_after_s=args.forget_after_s,
        cache_batches=args.cache_batches,
        gil_switch_interval_s=args.gil_switch_interval_ms / 1e3,
        gather_s=args.gather_ms / 1e3,
        stacked=args.stacked,
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    config = config_from_args(parser, args)
    logging.basicConfig(level=args.log_level, format="%(asctime)s estimator %(levelname)s %(message)s")
    stop = threading.Event()
    install_stop_handlers(stop)
    return run(config, stop)


def run(config: Any, stop: threading.Event) -> int:
    """Serve until ``stop`` is set; 0 on a clean stop, 1 if the session or the model cannot start."""

    from musclemon.estimator import sequence
    from musclemon.estimator.service import Estimator

    if config.chain_factory is None:
        try:
            from musclemon.model.chain import warm_up  # fail now, not on the first bed
        except ImportError as exc:
            print(f"musclemon estimator: the model chain is not available: {exc}", file=sys.stderr)
            return 1
        try:
            warm_up()  # the compiled loops are loaded before "ready", not on a ward's first batch
        except Exception as exc:
            print(f"musclemon estimator: the model chain does not run: {type(exc).__name__}: {exc}", file=sys.stderr)
            return 1
    sequence.warm_up()  # the sequence tracking's compiled pass too
    try:
        session = open_session(config.zenoh_config, stop, what="musclemon estimator")
    except Exception as exc:  # zenoh.ZError: e.g. a listen port is taken
        print(f"musclemon estimator: cannot open the zenoh session: {exc}", file=sys.stderr)
        return 1
    if session is None:
        return 0  # stopped before the router answered
    if config.gil_switch_interval_s:
        sys.setswitchinterval(config.gil_switch_interval_s)
    with session, ExitStack() as stack:
        est = Estimator(session, config, stop)
        est.declare(stack)
        gc.collect()
        gc.freeze()  # start-up objects never need collecting again: shorter GC pauses in the worker
        shard = "every bed" if config.beds is None else f"beds {','.join(config.beds)}"
        print(
            f"musclemon estimator ready: ward {config.ward}, {shard}, instance {config.instance}",
            flush=True,
        )
        est.work()
    print("musclemon estimator stopped", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
