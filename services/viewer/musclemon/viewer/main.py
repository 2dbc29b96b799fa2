"""``musclemon viewer``: the nurse-station dashboard of a ward, in Rerun.

Subscribes to the ward's kinematics, muscle states, summaries, setups, statuses and liveliness, and
streams them into an explicit ``rr.RecordingStream``: a served web viewer (default), a native viewer,
a running viewer, or an .rrd file. Raises technical and limit alarms per bed, logs them as Rerun text
logs and publishes them as ``pb.Alarm`` on each bed's alarm key. See services/viewer/README.md.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from contextlib import ExitStack
from pathlib import Path

from musclemon.argtypes import bed_selection, identifier, port_number, positive_float, positive_int
from musclemon.bus.config import add_bus_args, config_from_parsed
from musclemon.bus.service import default_instance, install_stop_handlers
from musclemon.bus.session import open_session
from musclemon.viewer.config import ViewerConfig

log = logging.getLogger("musclemon.viewer")


def build_parser() -> argparse.ArgumentParser:
    from musclemon.viewer.config import DEFAULT_BIND, DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT

    p = argparse.ArgumentParser(
        prog="musclemon viewer",
        description="Nurse-station dashboard: every bed of a ward live in Rerun, with technical and limit alarms."
        " With no sink flag, serves the web viewer on 127.0.0.1.",
    )
    p.add_argument("--ward", type=identifier("ward"), default="demo", help="ward id (default demo)")
    p.add_argument(
        "--beds",
        type=bed_selection,
        default=None,
        metavar="SELECTION",
        help="show exactly these beds, e.g. 1-20,31 (default: every bed of the ward as it appears)",
    )
    p.add_argument(
        "--instance",
        type=identifier("instance"),
        default=None,
        help="instance id in status keys (default: <host>-<pid>)",
    )
    g = p.add_argument_group("where the dashboard goes (several allowed)")
    g.add_argument("--serve-web", action="store_true", help="serve the bundled web viewer (the default)")
    g.add_argument(
        "--bind",
        default=DEFAULT_BIND,
        metavar="ADDR",
        help=f"address the web viewer and gRPC server listen on (default {DEFAULT_BIND}: this"
        " host only; 0.0.0.0 serves patient data on every interface)",
    )
    g.add_argument(
        "--advertise-host",
        default=None,
        metavar="HOST",
        help="host name or address browsers use to reach the viewer, in the printed URL and the web"
        " viewer's default data URL (default: the --bind address; 127.0.0.1 for 0.0.0.0)",
    )
    g.add_argument(
        "--web-port",
        type=port_number,
        default=DEFAULT_WEB_PORT,
        metavar="P",
        help=f"HTTP port of the web viewer (default {DEFAULT_WEB_PORT}; 0 = a free port)",
    )
    g.add_argument(
        "--grpc-port",
        type=port_number,
        default=DEFAULT_GRPC_PORT,
        metavar="P",
        help=f"port of the gRPC server browsers read from (default {DEFAULT_GRPC_PORT}; 0 = a free port)",
    )
    g.add_argument(
        "--server-memory-limit",
        default="1GiB",
        metavar="SIZE",
        help="memory the gRPC server keeps for late browsers; the oldest data goes first (default 1GiB)",
    )
    g.add_argument("--spawn", action="store_true", help="start a native Rerun viewer (needs a display)")
    g.add_argument(
        "--viewer-memory-limit",
        default="2GiB",
        metavar="SIZE",
        help="memory limit of a spawned native viewer (default 2GiB)",
    )
    g.add_argument("--save", default=None, metavar="FILE.rrd", help="also write the recording to this file")
    g.add_argument(
        "--no-footer",
        action="store_true",
        help="write --save without an RRD footer (constant memory over long sessions)",
    )
    a = p.add_argument_group("alarms (seconds)")
    a.add_argument("--no-data-s", type=float, default=5.0, help="no data for this long raises no_data (default 5)")
    a.add_argument(
        "--offline-grace-s",
        type=float,
        default=10.0,
        help="a --beds bed never seen online raises bed_offline after this (default 10)",
    )
    a.add_argument(
        "--estimator-grace-s",
        type=float,
        default=5.0,
        help="an unserved, silent online bed raises estimator_not_serving after this (default 5)",
    )
    a.add_argument(
        "--serial-fault-window-s",
        type=float,
        default=60.0,
        help="serial_faults stays raised this long after a fault counter grew (default 60)",
    )
    a.add_argument(
        "--limit-hold-s",
        type=float,
        default=3.0,
        help="limit alarms stay raised this long after the last sample beyond the limit (default 3)",
    )
    a.add_argument(
        "--near-max-fraction",
        type=float,
        default=0.9,
        help="muscle_near_max at this fraction of the muscle's F0 (default 0.9)",
    )
    a.add_argument("--no-publish-alarms", action="store_true", help="do not publish alarms on the bus")
    r = p.add_argument_group("rates and memory")
    r.add_argument(
        "--overview-rate-hz",
        type=float,
        default=5.0,
        help="samples per second of the overview tiles' series (default 5)",
    )
    r.add_argument(
        "--detail-rate-hz",
        type=float,
        default=20.0,
        help="samples per second of the detail series (default 20; 0: every sample)",
    )
    r.add_argument("--arm-rate-hz", type=float, default=2.0, help="3-D arm frames per second (default 2)")
    r.add_argument(
        "--flush-period-s",
        type=positive_float,
        default=1.0,
        help="seconds between sends to Rerun (batches are coalesced; default 1)",
    )
    r.add_argument(
        "--detail-period-s",
        type=positive_float,
        default=1.0,
        help="seconds between sends of the bed tabs' series and 3-D arm (default 1)",
    )
    r.add_argument(
        "--tile-plots",
        default="auto",
        choices=("auto", "0", "1", "2"),
        help="plots in each overview tile: 0 numbers only, 1 elbow angle, 2 angle and force; auto: 2 "
        "up to 3 beds, 0 beyond (default auto)",
    )
    r.add_argument(
        "--forget-after-s",
        type=positive_float,
        default=600.0,
        help="drop a bed from the dashboard this long after it went offline and silent (default 600)",
    )
    r.add_argument(
        "--setup-retry-s",
        type=positive_float,
        default=5.0,
        help="ask again this often for the setup of a shown bed that has none yet (default 5)",
    )
    r.add_argument(
        "--blueprint-debounce-s",
        type=positive_float,
        default=1.0,
        help="seconds to gather beds joining or leaving before sending a new layout (default 1)",
    )
    r.add_argument(
        "--status-period-s", type=positive_float, default=2.0, help="seconds between status messages (default 2)"
    )
    r.add_argument(
        "--queue-max", type=positive_int, default=50_000, help="input queue bound in messages (default 50000)"
    )
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    add_bus_args(p)
    for action in p._actions:  # one --connect for both: the scheme says which (see split_connect)
        if "--connect" in action.option_strings:
            action.help = (
                "repeatable. A Rerun URL (rerun+http://HOST:PORT/proxy) streams to a running viewer; a zenoh"
                " endpoint (tcp/HOST:PORT) joins the bus (default tcp/127.0.0.1:7447)"
            )
    return p


RERUN_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")


def split_connect(values: list[str] | None) -> tuple[list[str], list[str] | None]:
    """Split ``--connect`` values into Rerun viewer URLs and zenoh endpoints (None: zenoh's default)."""
    rerun_urls = [v for v in values or [] if v.startswith(RERUN_SCHEMES)]
    endpoints = [v for v in values or [] if not v.startswith(RERUN_SCHEMES)]
    return rerun_urls, (endpoints or None)


def config_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> ViewerConfig:
    """Validate the flags (``parser.error`` naming the value) and build the config."""
    import ipaddress

    from musclemon.viewer.alarms import AlarmSettings
    from musclemon.viewer.config import RecorderSettings, SinkPlan

    beds, instance = args.beds, args.instance or default_instance()
    try:
        ipaddress.ip_address(args.bind)
    except ValueError:
        parser.error(f"--bind {args.bind!r} is not an IP address (e.g. 127.0.0.1, or 0.0.0.0 for every interface)")
    try:
        alarm_settings = AlarmSettings(
            no_data_s=args.no_data_s,
            offline_grace_s=args.offline_grace_s,
            estimator_grace_s=args.estimator_grace_s,
            serial_fault_window_s=args.serial_fault_window_s,
            limit_hold_s=args.limit_hold_s,
            near_max_fraction=args.near_max_fraction,
        )
    except ValueError as exc:
        parser.error(str(exc))
    save = Path(args.save) if args.save else None
    if save is not None and save.suffix != ".rrd":
        parser.error(f"--save {args.save!r}: the file name must end in .rrd")
    rerun_urls, args.connect = split_connect(args.connect)
    if len(rerun_urls) > 1:
        parser.error(f"--connect: one Rerun viewer URL at a time, got {rerun_urls}")
    rerun_connect = rerun_urls[0] if rerun_urls else None
    serve_web = args.serve_web or not (args.spawn or rerun_connect or save)
    plan = SinkPlan(
        serve_web=serve_web,
        bind=args.bind,
        web_port=args.web_port,
        grpc_port=args.grpc_port,
        server_memory_limit=args.server_memory_limit,
        spawn=args.spawn,
        viewer_memory_limit=args.viewer_memory_limit,
        connect=rerun_connect,
        save=save,
        save_footer=not args.no_footer,
        advertise_host=args.advertise_host,
    )
    conf = config_from_parsed(parser, args)
    return ViewerConfig(
        ward=args.ward,
        zenoh_config=conf,
        instance=instance,
        beds=beds,
        sinks=plan,
        alarms=alarm_settings,
        recorder=RecorderSettings(
            overview_rate_hz=args.overview_rate_hz,
            detail_rate_hz=args.detail_rate_hz,
            arm_rate_hz=args.arm_rate_hz,
            flush_period_s=args.flush_period_s,
            detail_period_s=args.detail_period_s,
        ),
        tile_plots=None if args.tile_plots == "auto" else int(args.tile_plots),
        status_period_s=args.status_period_s,
        forget_after_s=args.forget_after_s,
        setup_retry_s=args.setup_retry_s,
        blueprint_debounce_s=args.blueprint_debounce_s,
        queue_max=args.queue_max,
        publish_alarms=not args.no_publish_alarms,
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    config = config_from_args(parser, args)
    logging.basicConfig(level=args.log_level, format="%(asctime)s viewer %(levelname)s %(message)s")
    stop = threading.Event()
    install_stop_handlers(stop)
    return run(config, stop)


def run(config: ViewerConfig, stop: threading.Event, *, ready: threading.Event | None = None) -> int:
    """Show the ward until ``stop`` is set; 0 on a clean stop, 1 if the session or a sink cannot start.

    ``ready`` (tests) is set once the sinks are open and every subscriber is declared.
    """

    from musclemon.viewer.service import ViewerService
    from musclemon.viewer.sinks import SinkError

    try:
        session = open_session(config.zenoh_config, stop, what="musclemon viewer")
    except Exception as exc:  # zenoh.ZError: e.g. a listen port is taken
        print(f"musclemon viewer: cannot open the zenoh session: {exc}", file=sys.stderr)
        return 1
    if session is None:
        return 0  # stopped before the router answered
    with session, ExitStack() as stack:
        svc = ViewerService(session, config, stop)
        try:
            lines = svc.open_sinks()
        except SinkError as exc:
            print(f"musclemon viewer: {exc}", file=sys.stderr)
            return 1
        stack.callback(svc.close)
        svc.declare(stack)
        shown = "every bed" if config.beds is None else f"beds {','.join(config.beds)}"
        print(f"musclemon viewer ready: ward {config.ward}, {shown}; " + "; ".join(lines), flush=True)
        if ready is not None:
            ready.set()
        svc.work()
    print("musclemon viewer stopped", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
