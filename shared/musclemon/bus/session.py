"""Opening a zenoh session that honours the stop event while the router is not there yet.

In peer mode ``zenoh.open`` returns at once and connects in the background. In client mode it blocks
until a router answers; with ``connect/timeout_ms: -1`` that is for ever, inside native code, so SIGTERM
(systemd stop, compose down) would go unanswered. :func:`open_session` bounds each client attempt and
retries until the router answers or ``stop`` is set. Once open, a client reconnects by itself after a
router restart (checked by hand with zenoh 1.10).
"""

from __future__ import annotations

import json
import logging
import threading
from typing import Any

log = logging.getLogger(__name__)

CLIENT_ATTEMPT_MS = 1000
"""How long one client attempt waits for a router before the stop event is checked again."""


def session_mode(conf: Any) -> str:
    mode = json.loads(conf.get_json("mode"))
    return mode if isinstance(mode, str) else "peer"


def open_session(conf: Any, stop: threading.Event, *, what: str = "musclemon") -> Any | None:
    """``zenoh.open(conf)``, or None when ``stop`` was set before a client reached its router.

    Errors other than "no router yet" (a listen port taken, a bad certificate file) raise as from
    ``zenoh.open``. A client that cannot reach its router logs once, then retries quietly.
    """
    import zenoh

    if session_mode(conf) != "client":
        return zenoh.open(conf)
    timeout = json.loads(conf.get_json("connect/timeout_ms"))
    if not isinstance(timeout, int) or timeout < 0 or timeout > CLIENT_ATTEMPT_MS:
        conf.insert_json5("connect/timeout_ms", str(CLIENT_ATTEMPT_MS))
    conf.insert_json5("connect/exit_on_failure", "true")
    warned = False
    while True:
        try:
            return zenoh.open(conf)
        except Exception as exc:  # zenoh.ZError
            if "Unable to connect" not in str(exc):
                raise
            if not warned:
                endpoints = json.loads(conf.get_json("connect/endpoints"))
                log.warning("%s: no router answers at %s yet; retrying until one does", what, endpoints)
                print(f"{what}: waiting for a zenoh router at {endpoints}", flush=True)
                warned = True
        if stop.wait(0.05):
            return None
