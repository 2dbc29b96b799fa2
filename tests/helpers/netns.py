"""Real hosts for tests: network namespaces joined by veth pairs to a bridge in a "switch" namespace.

Every address lives inside namespaces this module made (a private 10.x range, nothing in the
initial namespace), so no packet leaves for any other address. Each host gets
``/etc/netns/<ns>/hosts`` naming every host, which ``ip netns exec`` mounts over ``/etc/hosts``
for the processes it starts: the same command lines as in the compose file resolve ``router``.
:meth:`Ward.close` kills every process and deletes every namespace and file, whatever happened.
Cutting a host's cable is setting its switch port down (TCP sees nothing at all, as with a pulled
plug), so the session survives or dies by zenoh's lease, as on a real ward.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from helpers.proc import Proc

NETNS_ETC = Path("/etc/netns")


def netns_available() -> str | None:
    """None when namespaces can be made here, else the reason to skip."""
    if os.geteuid() != 0:
        return "needs root (ip netns)"
    if shutil.which("ip") is None:
        return "needs iproute2 (ip)"
    probe = f"mmprobe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"ip netns add fails here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


class Ward:
    """Hosts (namespaces) on one switch. ``hosts`` are names such as ``router``, ``bed-1``, ``station``."""

    def __init__(self, hosts: list[str], *, subnet: str = "10.77.0") -> None:
        self.tag = f"mm{os.getpid()}"  # interface names below stay within 15 characters
        self.switch = f"{self.tag}-switch"
        self.hosts = list(hosts)
        self.subnet = subnet
        self.ns: dict[str, str] = {h: f"{self.tag}-{h}" for h in hosts}
        self.addr: dict[str, str] = {h: f"{subnet}.{10 + i}" for i, h in enumerate(hosts)}
        self.port: dict[str, str] = {h: f"{self.tag}p{i}" for i, h in enumerate(hosts)}
        self.procs: list[Proc] = []
        self._made: list[str] = []

    def __enter__(self) -> Ward:
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _build(self) -> None:
        _sweep_stale()
        _ip("netns", "add", self.switch)
        self._made.append(self.switch)
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.switch, "link", "set", "br0", "up")
        hosts_file = "127.0.0.1 localhost\n::1 localhost\n" + "".join(f"{self.addr[h]} {h}\n" for h in self.hosts)
        for i, h in enumerate(self.hosts):
            ns = self.ns[h]
            _ip("netns", "add", ns)
            self._made.append(ns)
            etc = NETNS_ETC / ns
            etc.mkdir(parents=True, exist_ok=True)
            # as in a container's /etc/hosts, the machine's own host name is this host's address
            (etc / "hosts").write_text(hosts_file + f"{self.addr[h]} {socket.gethostname()}\n")
            _ip(
                "link",
                "add",
                f"{self.tag}h{i}",
                "netns",
                ns,
                "type",
                "veth",
                "peer",
                "name",
                self.port[h],
                "netns",
                self.switch,
            )
            _ip("-n", ns, "link", "set", f"{self.tag}h{i}", "name", "eth0")
            _ip("-n", ns, "addr", "add", f"{self.addr[h]}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", self.switch, "link", "set", self.port[h], "master", "br0")
            _ip("-n", self.switch, "link", "set", self.port[h], "up")

    def run(self, host: str, name: str, argv: list[str], **kw) -> Proc:
        p = Proc(["ip", "netns", "exec", self.ns[host], *argv], name=name, **kw)
        self.procs.append(p)
        return p

    def cut(self, host: str) -> None:
        """Pull the host's cable at the switch."""
        _ip("-n", self.switch, "link", "set", self.port[host], "down")

    def plug(self, host: str) -> None:
        _ip("-n", self.switch, "link", "set", self.port[host], "up")

    def close(self) -> None:
        for p in self.procs:
            p.kill()
        for ns in reversed(self._made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
            shutil.rmtree(NETNS_ETC / ns, ignore_errors=True)
        self._made.clear()


def _sweep_stale() -> None:
    """Delete namespaces this module made for a test process that no longer exists (a killed run)."""
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    for line in listed.splitlines():
        name = line.split()[0] if line.split() else ""
        m = re.fullmatch(r"mm(\d+)-[A-Za-z0-9_.-]+", name)
        if m and not Path(f"/proc/{m.group(1)}").exists():
            subprocess.run(["ip", "netns", "del", name], capture_output=True)
            shutil.rmtree(NETNS_ETC / name, ignore_errors=True)
    for d in NETNS_ETC.glob("mm*-*") if NETNS_ETC.is_dir() else []:
        m = re.fullmatch(r"mm(\d+)-[A-Za-z0-9_.-]+", d.name)
        if m and not Path(f"/proc/{m.group(1)}").exists():
            shutil.rmtree(d, ignore_errors=True)


def wait_until(cond: Callable[[], object], timeout_s: float, what: str, interval_s: float = 0.05) -> object:
    deadline = time.monotonic() + timeout_s
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(interval_s)
