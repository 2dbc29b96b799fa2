"""Services in client mode: they wait for the ward's router, honour SIGTERM while waiting, and start
once the router answers (systemd and compose stop services whose router is down)."""

from __future__ import annotations

import signal

import pytest

from helpers.paths import EXAMPLE_SETUP
from helpers.peers import free_port


def _service_args(name: str, tmp_path) -> list[str]:
    return {
        "estimator": ["estimator", "--ward", "w1"],
        "logger": ["logger", "--ward", "w1", "--out", str(tmp_path / "mcap")],
        "viewer": ["viewer", "--ward", "w1", "--save", str(tmp_path / "v.rrd")],
        "acquisition": [
            "acquisition",
            "--ward",
            "w1",
            "--bed",
            "1",
            "--port",
            str(tmp_path / "no.tty"),
            "--setup",
            str(tmp_path / "bed.toml"),
        ],
    }[name]


@pytest.mark.parametrize("name", ["estimator", "logger", "viewer", "acquisition"])
def test_client_waiting_for_its_router_stops_on_sigterm(name, service, tmp_path) -> None:
    (tmp_path / "bed.toml").write_text(EXAMPLE_SETUP.read_text())
    port = free_port()  # nobody listens here
    p = service(*_service_args(name, tmp_path), "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}")
    p.wait_line("waiting for a zenoh router", timeout_s=30)
    assert p.stop(signal.SIGTERM, timeout_s=10) == 0, p.output


@pytest.mark.slow
def test_client_starts_when_the_router_comes_up(service, tmp_path) -> None:
    port = free_port()
    est = service("estimator", "--ward", "w1", "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}")
    est.wait_line("waiting for a zenoh router", timeout_s=30)
    router = service("router", "--listen", f"tcp/127.0.0.1:{port}")
    router.wait_line("router ready", timeout_s=30)
    est.wait_line("estimator ready", timeout_s=30)
    assert est.stop(signal.SIGTERM) == 0, est.output
    assert router.stop(signal.SIGTERM) == 0, router.output
