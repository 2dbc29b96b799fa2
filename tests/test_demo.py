"""The demo: one command starts the ward on loopback, produces data, and stops on SIGINT leaving no process."""

from __future__ import annotations

import importlib.util
import re
import signal

import psutil
import pytest

from conftest import free_port, wait_for

HAVE_BEDS = all(
    importlib.util.find_spec(m) is not None for m in ("musclemon.acquisition.main", "musclemon.simulate.arduino")
)


def _counts(line: str) -> dict[str, int]:
    return {k: int(v) for k, v in re.findall(r"(\w+) (\d+)", line.split(":", 1)[1])}


@pytest.mark.slow
def test_demo_produces_data_and_stops_cleanly_on_sigint(service, tmp_path) -> None:
    port, web, grpc = free_port(), free_port(), free_port()
    out = tmp_path / "mcap"
    demo = service(
        "demo",
        "--beds",
        "2",
        "--port",
        str(port),
        "--web-port",
        str(web),
        "--grpc-port",
        str(grpc),
        "--out",
        str(out),
        "--report-every-s",
        "1",
        "--quiet",
    )
    demo.wait_line("musclemon demo: ready", timeout_s=30)
    me = psutil.Process(demo.proc.pid)
    if HAVE_BEDS:

        def raw_flowing():
            for line in reversed(demo.lines):
                if line.startswith("musclemon demo: messages so far:"):
                    return _counts(line).get("raw", 0) >= 5
            return False

        wait_for(raw_flowing, 60, 0.2, "raw batches from the simulated beds")
    children = me.children(recursive=True)
    assert children or not HAVE_BEDS, "the demo should have started its services"
    rc = demo.stop(signal.SIGINT, timeout_s=60)
    assert rc == 0, demo.output
    assert "musclemon demo: stopped" in demo.output
    left = [p for p in children if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    assert not left, f"processes left behind: {[p.cmdline() for p in left]}"
    if HAVE_BEDS and importlib.util.find_spec("musclemon.logger.main") is not None:
        assert list(out.glob("*.mcap")), f"no MCAP file in {out}: {demo.output[-2000:]}"


def test_demo_refuses_bad_arguments(service) -> None:
    p = service("demo", "--beds", "0")
    assert p.proc.wait(20) == 2
    p.kill()
    assert "--beds must be between 1 and 200" in p.output
