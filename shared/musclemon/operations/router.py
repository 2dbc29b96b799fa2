"""``musclemon router``: the ward's zenoh router (a Python zenoh session in router mode).

Bed hosts, the estimator, the logger and the station connect to it; several routers mesh for several
wards (``--connect`` to the other routers). TLS, mutual TLS, user/password and access control are set
in its zenoh configuration file (``--config router.json5`` from ``musclemon pki ward``, or
compose/router-secure.json5); see docs/deployment.md and docs/adr/0080-ward-security.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time

from musclemon.argtypes import identifier, positive_float
from musclemon.bus.config import add_bus_args, config_from_parsed
from musclemon.bus.service import Counters, default_instance, install_stop_handlers, make_status

log = logging.getLogger("musclemon.router")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="musclemon router",
        description="Run the ward's zenoh router. Defaults: router mode, listening on tcp/127.0.0.1:7447 "
        "(give --listen tcp/0.0.0.0:7447 or a TLS endpoint to serve a real network).",
    )
    p.add_argument(
        "--ward", type=identifier("ward"), default=None, help="ward id: publish the router's status under this ward"
    )
    p.add_argument(
        "--instance",
        type=identifier("instance"),
        default=None,
        help="instance id in status keys (default: <host>-<pid>)",
    )
    p.add_argument("--status-period-s", type=positive_float, default=5.0, help="seconds between status messages")
    add_bus_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.mode is None:
        args.mode = "router"
    conf = config_from_parsed(parser, args)
    stop = threading.Event()
    install_stop_handlers(stop)
    return run(conf, stop, ward=args.ward, instance=args.instance or default_instance(), period_s=args.status_period_s)


def security_summary(conf) -> tuple[str, list[str]]:
    """One line on the router's TLS, authentication and access control, and its clear-text listeners
    on addresses other than loopback (which a ward must not have: docs/adr/0080-ward-security.md)."""

    def get(key: str):
        try:
            return json.loads(conf.get_json(key))
        except Exception:  # a key this zenoh does not know: report it as unset
            return None

    listen = get("listen/endpoints") or []
    protocols = get("transport/link/protocols")
    mtls = bool(get("transport/link/tls/enable_mtls"))
    usrpwd = bool(get("transport/auth/usrpwd/dictionary_file"))
    acl = get("access_control") or {}
    clear = [
        ep
        for ep in listen
        if not str(ep).startswith(("tls/", "quic/"))
        and not any(h in str(ep) for h in ("/127.", "/localhost:", "/[::1]:", "unixsock"))
    ]
    parts = [
        f"protocols {protocols if protocols else 'any'}",
        "mutual TLS" if mtls else "no client certificates",
        "user/password required" if usrpwd else "no passwords",
    ]
    if acl.get("enabled"):
        n_subjects = len(acl.get("subjects") or [])
        parts.append(f"access control on (default {acl.get('default_permission')}, {n_subjects} identities)")
    else:
        parts.append("access control off")
    return ", ".join(parts), clear


def run(conf, stop: threading.Event, *, ward: str | None, instance: str, period_s: float = 5.0) -> int:
    import zenoh

    from musclemon import contract, keys
    from musclemon.messages import codec

    logging.basicConfig(level=logging.INFO, format="%(asctime)s router %(levelname)s %(message)s")
    counters = Counters()
    started = time.monotonic_ns()
    try:
        session = zenoh.open(conf)
    except Exception as exc:  # zenoh.ZError: e.g. the port is taken
        print(f"musclemon router: cannot start: {exc}", file=sys.stderr)
        return 1
    with session:
        listen = json.loads(conf.get_json("listen/endpoints"))
        print(f"musclemon router ready: zid {session.info.zid()} listening on {listen}", flush=True)
        text, clear = security_summary(conf)
        print(f"musclemon router security: {text}", flush=True)
        if clear:
            log.warning("clear-text listener(s) %s off loopback: patient data readable on the network", clear)
        token = None
        if ward:
            token = session.liveliness().declare_token(keys.service_alive_key(ward, "router", instance))
        n = 0
        while not stop.wait(period_s):
            peers = len(list(session.info.peers_zid()))
            routers = len(list(session.info.routers_zid()))
            counters.set_gauge("peers", peers)
            counters.set_gauge("routers", routers)
            if ward:
                msg = make_status(
                    ward=ward,
                    service="router",
                    instance=instance,
                    counters=counters,
                    started_ns=started,
                    text=f"{peers} peers, {routers} routers",
                    batch_seq=n,
                )
                key = keys.service_status_key(ward, "router", instance)
                session.put(key, codec.encode(msg), encoding=zenoh.Encoding(contract.topic_for_key(key).encoding))
                n += 1
        if token is not None:
            token.undeclare()
    print("musclemon router stopped", flush=True)
    return 0
