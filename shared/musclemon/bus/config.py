"""Zenoh configuration: embedded defaults < config file < flags, with the zenoh tools' flag names.

Embedded defaults (the demo needs nothing else): peer mode, listening on an ephemeral loopback port,
connecting to the ward's rendezvous endpoint ``tcp/127.0.0.1:7447`` and retrying for ever, multicast
scouting off, a transmit data queue of 16 batches (:data:`TX_DATA_QUEUE_BATCHES`). Peers that meet
through the rendezvous learn of each other by gossip and connect directly, so the rendezvous may
leave (docs/adr/0003-bus-defaults.md).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from musclemon.errors import ConfigError

DEFAULT_RENDEZVOUS = "tcp/127.0.0.1:7447"
DEFAULT_LISTEN = "tcp/127.0.0.1:0"
MODES = ("peer", "client", "router")
TX_DATA_QUEUE_KEY = "transport/link/tx/queue/size/data"
TX_DATA_QUEUE_BATCHES = 16
"""Batches (64 kB each, allocated when used) a link's data queue holds before a drop-congestion put is
dropped, against zenoh's 2. The estimator's outputs (drop congestion, so that a stalled subscriber never
stalls a ward) come in bursts: a round that catches up after a setup or a pause publishes hundreds of
7 kB MuscleBatches at once, and 128 kB filled in the ms its transmit thread waited for the CPU lost
them for good (docs/adr/0003-bus-defaults.md)."""


def add_bus_args(parser: argparse.ArgumentParser) -> None:
    """Add the zenoh flags of eclipse-zenoh/zenoh-python ``examples/common/common.py``."""
    g = parser.add_argument_group("zenoh bus")
    g.add_argument("--mode", "-m", choices=MODES, default=None, help="zenoh session mode (default: peer)")
    g.add_argument(
        "--connect",
        "-e",
        action="append",
        metavar="ENDPOINT",
        default=None,
        help=f"endpoint to connect to, repeatable (default: {DEFAULT_RENDEZVOUS}, retried until it answers)",
    )
    g.add_argument(
        "--listen",
        "-l",
        action="append",
        metavar="ENDPOINT",
        default=None,
        help=f"endpoint to listen on, repeatable (default: {DEFAULT_LISTEN})",
    )
    g.add_argument("--config", "-c", metavar="FILE.json5", default=None, help="zenoh configuration file")
    g.add_argument(
        "--no-multicast-scouting",
        action="store_true",
        default=False,
        help="disable multicast scouting (already off in the embedded defaults; kept for zenoh compatibility)",
    )
    g.add_argument(
        "--multicast-scouting",
        action="store_true",
        default=False,
        help="enable multicast scouting (off by default: hospital networks should not carry it)",
    )
    g.add_argument(
        "--cfg",
        action="append",
        metavar="KEY:VALUE",
        default=None,
        help="set any zenoh configuration key to a JSON5 value, e.g. --cfg 'transport/link/tx/lease:5000'",
    )
    g.add_argument("--print-config", action="store_true", help="print the resulting zenoh configuration and exit")


def build_config_dict(args: argparse.Namespace) -> dict[str, Any]:
    """The settings inserted on top of the config file (or zenoh's own defaults), as zenoh keys.

    A setting the file makes is kept unless a flag overrides it; the embedded defaults fill only what
    neither sets.
    """
    file_set = _settings_in_file(args.config) if args.config else set()
    mode = args.mode or ("peer" if "mode" not in file_set else None)
    conf: dict[str, Any] = {}
    if mode:
        conf["mode"] = mode
    effective = mode or "file"
    if args.connect:
        conf["connect/endpoints"] = list(args.connect)
    elif "connect/endpoints" not in file_set and effective in ("peer", "client"):
        conf["connect/endpoints"] = [DEFAULT_RENDEZVOUS]
    if args.listen:
        conf["listen/endpoints"] = list(args.listen)
    elif "listen/endpoints" not in file_set:
        if effective == "peer":
            conf["listen/endpoints"] = [DEFAULT_LISTEN]
        elif effective == "router":
            conf["listen/endpoints"] = [DEFAULT_RENDEZVOUS]
    if "scouting/multicast/enabled" not in file_set:
        conf["scouting/multicast/enabled"] = False
    if TX_DATA_QUEUE_KEY not in file_set:
        conf[TX_DATA_QUEUE_KEY] = TX_DATA_QUEUE_BATCHES
    if "connect/timeout_ms" not in file_set:
        conf["connect/timeout_ms"] = -1  # retry for ever: services start in any order
        conf["connect/exit_on_failure"] = False
    if args.no_multicast_scouting and args.multicast_scouting:
        raise ConfigError("--no-multicast-scouting and --multicast-scouting contradict each other")
    if args.multicast_scouting:
        conf["scouting/multicast/enabled"] = True
    if args.no_multicast_scouting:
        conf["scouting/multicast/enabled"] = False
    for item in args.cfg or []:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ConfigError(f"--cfg {item!r}: expected KEY:VALUE, e.g. 'transport/link/tx/lease:5000'")
        try:
            conf[key] = json.loads(value)
        except json.JSONDecodeError:
            conf[key] = value  # a bare string such as peer; zenoh checks it
    for ep in [*conf.get("connect/endpoints", []), *conf.get("listen/endpoints", [])]:
        _check_endpoint(ep)
    return conf


def _check_endpoint(ep: Any) -> None:
    if not isinstance(ep, str) or "/" not in ep:
        raise ConfigError(f"endpoint {ep!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")
    proto = ep.split("/", 1)[0]
    if proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws", "unixpipe", "vsock", "serial"):
        raise ConfigError(f"endpoint {ep!r}: unknown protocol {proto!r}")


_FILE_KEYS = (
    "mode",
    "connect/endpoints",
    "listen/endpoints",
    "scouting/multicast/enabled",
    "connect/timeout_ms",
    TX_DATA_QUEUE_KEY,
)


def _settings_in_file(path: str) -> set[str]:
    """Which of the keys we default are set by the zenoh config file at ``path``."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"--config {path!r}: no such file")
    try:
        import zenoh

        cfg = zenoh.Config.from_file(str(p))
    except Exception as exc:  # zenoh raises its own ZError; any failure is a config error
        raise ConfigError(f"--config {path!r}: not a valid zenoh configuration: {exc}") from None
    default = zenoh.Config()
    return {k for k in _FILE_KEYS if cfg.get_json(k) != default.get_json(k)}


def make_zenoh_config(args: argparse.Namespace) -> Any:
    """A ``zenoh.Config`` from the file (if any) with the defaults and flags inserted."""
    import zenoh

    conf_dict = build_config_dict(args)
    cfg = zenoh.Config.from_file(args.config) if args.config else zenoh.Config()
    for key, value in conf_dict.items():
        try:
            cfg.insert_json5(key, json.dumps(value))
        except Exception as exc:
            raise ConfigError(f"zenoh configuration key {key!r} = {value!r}: {exc}") from None
    return cfg


def config_from_parsed(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Any:
    """Build the zenoh config or end with ``parser.error`` naming the key and reason (exit 2)."""
    try:
        cfg = make_zenoh_config(args)
    except ConfigError as exc:
        parser.error(str(exc))
    if args.print_config:
        print(str(cfg))
        raise SystemExit(0)
    return cfg


def loopback_args(port: int, *, listen: bool = False) -> list[str]:
    """Flags for a test or the demo: talk to the rendezvous on 127.0.0.1:``port`` (or be it)."""
    ep = f"tcp/127.0.0.1:{port}"
    return ["--listen", ep, "--connect", ep] if listen else ["--connect", ep, "--listen", DEFAULT_LISTEN]
