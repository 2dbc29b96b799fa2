"""Shared fixtures: free loopback ports, real zenoh sessions, subprocess services.

Zenoh tests use real sessions with explicit listen/connect on 127.0.0.1 and multicast scouting off;
each test gets its own port; sessions close in teardown; waits are conditions with deadlines.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
EXAMPLE_SETUP = REPO / "examples" / "bed.toml"
SHARED_REFERENCE = REPO.parent / "shared" / "reference"


@pytest.fixture(autouse=True)
def _state_dir(tmp_path_factory, monkeypatch) -> Path:
    """Every test's state files (the acquisition's setup revision) in a folder of its own, never in
    ~/.local/state; subprocess services inherit it through the environment."""
    d = tmp_path_factory.mktemp("state")
    monkeypatch.setenv("MUSCLEMON_STATE_DIR", str(d))
    return d


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(cond: Callable[[], object], timeout_s: float = 10.0, interval_s: float = 0.02, what: str = "") -> object:
    """Poll ``cond`` until it returns a truthy value or the deadline passes (then fail the test)."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what or cond}")
        time.sleep(interval_s)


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


@pytest.fixture
def rendezvous() -> Iterator[tuple[int, object]]:
    """A zenoh peer listening on a free loopback port: (port, session). Services connect to it."""
    import zenoh

    port = free_port()
    s = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    try:
        yield port, s
    finally:
        s.close()


@pytest.fixture
def bus_args(rendezvous) -> list[str]:
    """Flags for a service to join the test's rendezvous."""
    port, _ = rendezvous
    return ["--connect", f"tcp/127.0.0.1:{port}", "--listen", "tcp/127.0.0.1:0"]


@pytest.fixture
def peer_factory(rendezvous) -> Iterator[Callable[[], object]]:
    """Open extra zenoh peers connected to the rendezvous; all are closed in teardown."""
    import zenoh

    port, _ = rendezvous
    opened: list = []

    def make():
        s = zenoh.open(zenoh_config(listen=["tcp/127.0.0.1:0"], connect=[f"tcp/127.0.0.1:{port}"]))
        opened.append(s)
        return s

    yield make
    for s in opened:
        s.close()


def musclemon_cmd(*args: str) -> list[str]:
    """The console script, as an installed user would run it."""
    exe = Path(sys.executable).with_name("musclemon")
    return [str(exe), *args] if exe.exists() else [sys.executable, "-m", "musclemon.cli", *args]


class ServiceProcess:
    """A service started through the console script in its own process group."""

    def __init__(self, args: list[str], *, env: dict[str, str] | None = None, cwd: Path | None = None) -> None:
        self.args = args
        self.proc = subprocess.Popen(
            musclemon_cmd(*args),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
            cwd=cwd,
        )
        self.lines: list[str] = []
        import threading

        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def wait_line(self, needle: str, timeout_s: float = 20.0) -> str:
        def find():
            for line in self.lines:
                if needle in line:
                    return line
            if self.proc.poll() is not None:
                pytest.fail(f"{self.args[0]} exited with {self.proc.returncode} before {needle!r}:\n{self.output}")
            return None

        return str(wait_for(find, timeout_s, what=f"{needle!r} from {self.args[0]}"))

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 15.0) -> int:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, sig)
        try:
            return self.proc.wait(timeout_s)
        finally:
            self.kill()

    def kill(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait(5)
        self._reader.join(2)


@pytest.fixture
def service() -> Iterator[Callable[..., ServiceProcess]]:
    """Start services as subprocesses; teardown kills every process group whatever happens."""
    started: list[ServiceProcess] = []

    def start(*args: str, **kw) -> ServiceProcess:
        p = ServiceProcess(list(args), **kw)
        started.append(p)
        return p

    yield start
    for p in started:
        p.kill()


@pytest.fixture(scope="session")
def patient_sessions(tmp_path_factory):
    """Five simulated sessions of one patient (and another patient's) as MCAP files: tests/_patient_sessions.py."""
    from _patient_sessions import make

    return make(tmp_path_factory.mktemp("patient_sessions"))
