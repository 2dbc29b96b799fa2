"""The network-namespace hosts of the fault tests: they talk over the switch, a cut cable cuts, and
nothing is left behind when a test fails inside them."""

from __future__ import annotations

import subprocess
import sys

import pytest

from helpers.netns import NETNS_ETC, Ward, netns_available

_SKIP = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(_SKIP is not None, reason=_SKIP or "")]

_ECHO_SERVER = (
    "import socket;s=socket.create_server(('0.0.0.0',5000));print('up',flush=True);c,_=s.accept();c.send(b'pong')"
)
_CLIENT = "import socket,sys;c=socket.create_connection((sys.argv[1],5000),timeout=1.5);print(c.recv(4).decode())"


def _client(ward: Ward, host: str, target: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["ip", "netns", "exec", ward.ns[host], sys.executable, "-c", _CLIENT, target],
        capture_output=True,
        text=True,
        timeout=10,
    )


def test_hosts_reach_each_other_by_name_and_a_cut_cable_cuts():
    with Ward(["router", "bed-1"]) as ward:
        server = ward.run("router", "echo", [sys.executable, "-c", _ECHO_SERVER])
        server.wait_line("up", 10)
        ward.cut("bed-1")
        cut = _client(ward, "bed-1", "router")
        assert cut.returncode != 0, "a pulled cable still carried traffic"
        ward.plug("bed-1")
        ok = _client(ward, "bed-1", "router")  # "router" resolves through /etc/netns/<ns>/hosts
        assert ok.stdout.strip() == "pong", ok.stderr
        names = [*ward.ns.values(), ward.switch]
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not any(n in listed for n in names), f"namespaces left behind: {listed}"
    assert not any((NETNS_ETC / n).exists() for n in names)


def test_everything_is_removed_when_the_test_fails_inside():
    with pytest.raises(RuntimeError, match="boom"), Ward(["a", "b"]) as ward:
        names = [*ward.ns.values(), ward.switch]
        proc = ward.run("a", "sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])
        raise RuntimeError("boom")
    assert proc.proc.poll() is not None, "a process outlived its host"
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not any(n in listed for n in names), f"namespaces left behind: {listed}"
