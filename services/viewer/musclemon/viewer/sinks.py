"""Where the recording goes: a served web viewer, a native viewer, a running viewer, an .rrd file.

Patient data is served only on the address asked for (ADR 0063). ``rr.serve_grpc`` and
``rr.serve_web_viewer`` bind every interface, so neither is used:

- ``--serve-web``: an in-process ``rr.GrpcServerSink(bind_ip=BIND, port=GRPC, server_memory_limit=...)``
  holds the data for browsers that connect late (bounded by the memory limit: the oldest data goes
  first), and the wheel's own ``rerun`` binary serves the web viewer's files on ``BIND:WEB`` only
  (``rerun --serve-web --bind BIND --web-viewer-port WEB <grpc url>``; given a URL it starts no server
  of its own).
- ``--spawn``: a native viewer ``rerun --bind BIND --port P --memory-limit ...`` as a subprocess, which
  the recording connects to (``rec.spawn`` would listen on every interface).
- ``--connect URL``: ``rr.GrpcSink(URL)``. ``--save FILE``: ``rr.FileSink(FILE)``.

Several at once are allowed; the recording is an explicit ``rr.RecordingStream``.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from urllib.parse import quote

import rerun as rr

from musclemon.errors import MusclemonError
from musclemon.viewer.config import SinkPlan

log = logging.getLogger(__name__)


class SinkError(MusclemonError):
    """A sink that cannot start (port taken, viewer binary missing or exiting at once)."""


def rerun_binary() -> str:
    """The ``rerun`` executable shipped in the rerun-sdk wheel (``rerun_cli/rerun``)."""
    import rerun_cli

    path = Path(rerun_cli.__file__).with_name("rerun")
    if not path.exists():
        raise SinkError(f"the rerun viewer binary is missing from the rerun-sdk wheel ({path})")
    return str(path)


def url_host(bind: str, advertise: str | None = None) -> str:
    """Host part of the URLs browsers are given (IPv6 in brackets).

    ``advertise`` when set; else the bind address, except for a wildcard bind (0.0.0.0, ::), which gives
    127.0.0.1: a wildcard is typical inside a container whose ports the host publishes on its loopback, and
    a browser on another machine needs ``--advertise-host`` (a name it can resolve) anyway.
    """
    host = advertise or ("127.0.0.1" if bind in ("0.0.0.0", "::", "") else bind)
    return f"[{host}]" if ":" in host else host


def _local(bind: str) -> str:
    """Where this process reaches its own sockets bound to ``bind``."""
    if bind in ("0.0.0.0", "", "::"):
        return "127.0.0.1" if bind != "::" else "[::1]"
    return f"[{bind}]" if ":" in bind else bind


def pick_port(bind: str, port: int) -> int:
    """``port``, or a free one on ``bind`` when it is 0; refuses a port already taken on ``bind``."""
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((bind, port))
        except OSError as exc:
            raise SinkError(f"cannot listen on {bind} port {port}: {exc.strerror or exc}") from None
        return int(s.getsockname()[1])


class Sinks:
    """Opens the planned sinks on ``rec``; :meth:`close` flushes, disconnects and stops the subprocesses."""

    def __init__(self, plan: SinkPlan, rec: rr.RecordingStream) -> None:
        self.plan = plan
        self.rec = rec
        self.web_url: str | None = None
        self.grpc_url: str | None = None
        self._procs: list[subprocess.Popen] = []
        self._reported: set[int] = set()

    def open(self, default_blueprint: object | None = None, *, timeout_s: float = 20.0) -> list[str]:
        """Start everything; returns one line per sink for the "ready" message.

        On :class:`SinkError` every subprocess started so far is stopped again.
        """
        try:
            return self._open(default_blueprint, timeout_s)
        except BaseException:
            for proc in self._procs:
                _stop(proc)
            self._procs.clear()
            raise

    def _open(self, default_blueprint: object | None, timeout_s: float) -> list[str]:
        p = self.plan
        sinks: list[object] = []
        lines: list[str] = []
        if p.serve_web:
            grpc_port = pick_port(p.bind, p.grpc_port)
            web_port = pick_port(p.bind, p.web_port)
            server = rr.GrpcServerSink(bind_ip=p.bind, port=grpc_port, server_memory_limit=p.server_memory_limit)
            sinks.append(server)
            host = url_host(p.bind, p.advertise_host)
            self.grpc_url = f"rerun+http://{host}:{grpc_port}/proxy"
            self.web_url = f"http://{host}:{web_port}/?url={quote(self.grpc_url, safe='')}"
            self._web_port = web_port
            lines.append(f"web viewer {self.web_url}")
            lines.append(f"gRPC {self.grpc_url} (server memory limit {p.server_memory_limit})")
        if p.spawn:
            headless = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
            if sys.platform.startswith("linux") and headless:
                raise SinkError("--spawn needs a display (DISPLAY or WAYLAND_DISPLAY is not set); use --serve-web")
            port = pick_port(p.bind, p.spawn_port)
            self._start(
                [
                    rerun_binary(),
                    "--bind",
                    p.bind,
                    "--port",
                    str(port),
                    "--memory-limit",
                    p.viewer_memory_limit,
                    "--expect-data-soon",
                ]
            )
            _wait_listening(p.bind, port, timeout_s, self._procs[-1], "native viewer")
            try:  # it listens before it opens its window: give a failing window a moment to show
                self._procs[-1].wait(1.0)
                raise SinkError(f"the native viewer exited with {self._procs[-1].returncode} (is there a display?)")
            except subprocess.TimeoutExpired:
                pass
            url = f"rerun+http://{_local(p.bind)}:{port}/proxy"
            sinks.append(rr.GrpcSink(url))
            lines.append(f"native viewer {url}")
        if p.connect is not None:
            sinks.append(rr.GrpcSink(p.connect))
            lines.append(f"connected to {p.connect}")
        if p.save is not None:
            p.save.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(p.save), write_footer=p.save_footer))
            lines.append(f"saving to {p.save}")
        if default_blueprint is not None:
            self.rec.set_sinks(*sinks, default_blueprint=default_blueprint)
        else:
            self.rec.set_sinks(*sinks)
        if p.serve_web:
            # The web viewer's files, on the bind address only, pointing browsers at our gRPC server.
            assert self.grpc_url is not None
            self._start(
                [
                    rerun_binary(),
                    "--serve-web",
                    "--bind",
                    p.bind,
                    "--web-viewer-port",
                    str(self._web_port),
                    self.grpc_url,
                ]
            )
            _wait_http(f"http://{_local(p.bind)}:{self._web_port}/", timeout_s, self._procs[-1])
        return lines

    def _start(self, cmd: list[str]) -> None:
        try:
            proc = subprocess.Popen(
                cmd,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
                env={**os.environ, "RERUN_ANALYTICS": "0"},
            )
        except OSError as exc:
            raise SinkError(f"cannot start {cmd[0]}: {exc}") from None
        self._procs.append(proc)

    def check(self) -> str | None:
        """A line saying which viewer subprocess died (once per death), or None."""
        for proc in self._procs:
            if proc.poll() is not None and proc.pid not in self._reported:
                self._reported.add(proc.pid)
                return f"viewer subprocess {' '.join(map(str, proc.args[1:3]))} exited with {proc.returncode}"
        return None

    def close(self) -> None:
        """Flush and disconnect (a sink that cannot take the last data is logged, not raised), stop children."""
        try:
            for step in (self.rec.flush, self.rec.disconnect):
                try:
                    step()
                except RuntimeError as exc:  # e.g. a GrpcSink whose viewer went away
                    log.warning("rerun %s: %s", step.__name__, exc)
        finally:
            for proc in self._procs:
                _stop(proc)
            self._procs.clear()


def _stop(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout_s)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait(timeout_s)


def _wait_http(url: str, timeout_s: float, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            raise SinkError(f"the web viewer server exited with {proc.returncode} before serving {url}")
        try:
            with urllib.request.urlopen(url, timeout=1.0) as r:
                if r.status == 200:
                    return
        except (urllib.error.URLError, OSError):
            pass
        if time.monotonic() > deadline:
            raise SinkError(f"the web viewer did not answer on {url} within {timeout_s} s")
        time.sleep(0.05)


def _wait_listening(host: str, port: int, timeout_s: float, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            raise SinkError(f"the {what} exited with {proc.returncode} (is there a display?)")
        try:
            with socket.create_connection((host if host not in ("0.0.0.0", "::") else "127.0.0.1", port), 0.5):
                return
        except OSError:
            pass
        if time.monotonic() > deadline:
            raise SinkError(f"the {what} did not listen on port {port} within {timeout_s} s")
        time.sleep(0.05)
