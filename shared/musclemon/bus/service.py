"""What every long-running service shares: signal handling, counters, status reports, liveliness.

Shutdown: SIGINT and SIGTERM set one :class:`threading.Event`; loops wait on it with a timeout and
leave their ``with`` blocks, which undeclares everything and closes the session (exit code 0).
"""

from __future__ import annotations

import faulthandler
import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

log = logging.getLogger(__name__)


def default_instance() -> str:
    """An instance id unique per host and process: ``<host>-<pid>`` (valid as a key chunk)."""
    host = "".join(c if c.isalnum() or c in "-_" else "-" for c in socket.gethostname())[:40] or "host"
    return f"{host}-{os.getpid()}"


SHUTDOWN_DUMP_S = 8.0
"""A process still running this long after its stop signal writes every thread's stack to stderr."""


def install_stop_handlers(stop: threading.Event, *, watchdog_s: float | None = SHUTDOWN_DUMP_S) -> None:
    """SIGINT and SIGTERM set ``stop`` (only from the main thread; elsewhere, callers own stop).

    The first signal also arms a watchdog (``faulthandler``, which runs even when a thread holds the
    interpreter inside native code): a shutdown that hangs leaves the stacks of all threads on stderr
    after ``watchdog_s`` (None: no watchdog, for supervisors whose orderly stop takes long: the demo),
    so the supervisor's log says where, instead of only "killed".
    """
    if threading.current_thread() is not threading.main_thread():
        return

    def _handler(signum: int, _frame: Any) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        if not stop.is_set() and watchdog_s is not None:
            faulthandler.dump_traceback_later(watchdog_s, exit=False)
        stop.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)


class Counters:
    """Thread-safe monotonic counters and gauges, reported in :class:`pb.Status` messages."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._gauges: dict[str, float] = {}

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + n

    def set_gauge(self, name: str, value: float) -> None:
        with self._lock:
            self._gauges[name] = float(value)

    def get(self, name: str) -> int:
        with self._lock:
            return self._counts.get(name, 0)

    def snapshot(self) -> tuple[dict[str, int], dict[str, float]]:
        with self._lock:
            return dict(self._counts), dict(self._gauges)


def make_status(
    *,
    ward: str,
    bed: str = "",
    service: str,
    instance: str,
    counters: Counters,
    started_ns: int,
    level: int = pb.LEVEL_INFO,
    text: str = "",
    beds: list[str] | None = None,
    batch_seq: int = 0,
    mode: int = pb.GENERATION_MODE_LIVE,
) -> pb.Status:
    counts, gauges = counters.snapshot()
    msg = pb.Status(
        header=codec.make_header(
            pb.Status, ward=ward, bed=bed, source=f"{service}/{instance}", batch_seq=batch_seq, mode=mode
        ),
        service=service,
        instance=instance,
        level=level,
        text=text,
        uptime_ns=time.monotonic_ns() - started_ns,
        beds=beds or [],
    )
    msg.counters.update(counts)
    msg.gauges.update(gauges)
    return msg


STOPPING_GAUGE = "stopping"
"""Gauge of a service's last status before a planned stop (1): its liveliness token goes next, on purpose."""


def mark_stopping(target: Counters | pb.Status) -> None:
    """Mark a service's final status as a planned stop, before its liveliness token goes.

    Stations and the logger then tell a stop on purpose (a stopped bed) from a lost link (an alarm):
    both end the token, only a planned stop says so first, on the same session.
    """
    if isinstance(target, Counters):
        target.set_gauge(STOPPING_GAUGE, 1.0)
    else:
        target.gauges[STOPPING_GAUGE] = 1.0


def is_stopping(status: pb.Status) -> bool:
    """True if ``status`` is a service's announcement of its planned stop (:func:`mark_stopping`)."""
    return status.gauges.get(STOPPING_GAUGE, 0.0) >= 1.0


class Periodic:
    """Call ``fn`` every ``period_s`` on a daemon thread until ``stop`` is set (exceptions counted)."""

    def __init__(self, period_s: float, fn: Callable[[], None], stop: threading.Event, counters: Counters) -> None:
        self._period_s = period_s
        self._fn = fn
        self._stop = stop
        self._counters = counters
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"periodic-{fn.__name__}")

    def start(self) -> Periodic:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            try:
                self._fn()
            except Exception:
                self._counters.add("periodic_errors")
                log.exception("periodic task %s failed", self._fn.__name__)

    def join(self, timeout: float = 2.0) -> None:
        self._thread.join(timeout)
