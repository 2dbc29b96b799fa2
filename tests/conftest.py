"""Fixtures for every test: a state folder of its own, real zenoh sessions, subprocess services.

Zenoh tests use real sessions with explicit listen/connect on 127.0.0.1 and multicast scouting off;
each test gets its own port; sessions close in teardown; waits are conditions with deadlines.
Plain helpers live in tests/helpers/ (tests/README.md); this file holds fixtures only.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from helpers.peers import free_port, zenoh_config
from helpers.proc import Proc


@pytest.fixture(autouse=True)
def _state_dir(tmp_path_factory, monkeypatch) -> Path:
    """Every test's state files (the acquisition's setup revision) in a folder of its own, never in
    ~/.local/state; subprocess services inherit it through the environment."""
    d = tmp_path_factory.mktemp("state")
    monkeypatch.setenv("MUSCLEMON_STATE_DIR", str(d))
    return d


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


@pytest.fixture
def service() -> Iterator[Callable[..., Proc]]:
    """Start ``musclemon ARGS...`` as subprocesses; teardown kills every process group whatever happens."""
    started: list[Proc] = []

    def start(*args: str, **kw) -> Proc:
        p = Proc.musclemon(*args, **kw)
        started.append(p)
        return p

    yield start
    for p in started:
        p.kill()


@pytest.fixture
def harness(tmp_path, rendezvous):
    """Make acquisitions on virtual Arduinos (helpers/acquisition_harness.py); all closed in teardown."""
    from helpers.acquisition_harness import AcqHarness

    made: list[AcqHarness] = []

    def make(**kw) -> AcqHarness:
        h = AcqHarness(tmp_path, rendezvous, **kw)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


@pytest.fixture(scope="session")
def patient_sessions(tmp_path_factory):
    """Five simulated sessions of one patient (and another patient's) as MCAP files (helpers/patient_sessions.py)."""
    from helpers.patient_sessions import make

    return make(tmp_path_factory.mktemp("patient_sessions"))
