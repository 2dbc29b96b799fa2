"""Zenoh configurations for test peers: explicit endpoints on loopback, multicast scouting off."""

from __future__ import annotations

import json


def zenoh_config(*, listen: list[str] | None = None, connect: list[str] | None = None, mode: str = "peer"):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("listen/endpoints", json.dumps(listen or []))
    c.insert_json5("connect/endpoints", json.dumps(connect or []))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/timeout_ms", "-1")
    c.insert_json5("connect/exit_on_failure", "false")
    return c
