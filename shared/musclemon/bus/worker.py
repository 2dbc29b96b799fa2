"""Callbacks only enqueue, one worker does the work: the bounded inbox and its worker loop.

zenoh runs subscriber and reply callbacks on its own threads; a callback that blocks or calls zenoh
stalls the bus (zenoh-python ``docs/concepts.rst``). So a callback only :meth:`Inbox.put` s what it got:
that never blocks, a full inbox refuses the item and counts it, and an exception is counted too. A control
item (a setup reply, a miss report, the end of a backfill: rare, and lost only at the price of a wrong file)
is never refused: :meth:`Inbox.put_control`. One
worker (:class:`Worker`, on its own thread or the caller's) takes the items in order, hands each to
the service, and calls the service's ``tick`` between batches so timers run on a quiet bus as well.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from musclemon.bus.service import Counters

log = logging.getLogger(__name__)

T = TypeVar("T")


class Inbox(Generic[T]):
    """A bounded FIFO that callbacks put into without blocking; what does not fit is counted as dropped.

    ``drop_counter`` and ``error_counter`` name the counters in ``counters`` (the service's status)
    that count refused items and exceptions raised in a callback (:meth:`guard`).
    """

    def __init__(
        self,
        maxsize: int,
        counters: Counters | None = None,
        *,
        drop_counter: str = "queue_drops",
        error_counter: str = "callback_errors",
    ) -> None:
        if maxsize < 1:
            raise ValueError(f"an inbox holds at least 1 item, got maxsize {maxsize}")
        # Bounded by put(), so that put_control() may go past the bound. queue.Queue, not SimpleQueue: with
        # SimpleQueue.get waiting in the main thread, a SIGTERM handled there left the estimator hung.
        self._q: queue.Queue[T] = queue.Queue()
        self.maxsize = maxsize
        self.counters = counters if counters is not None else Counters()
        self.drop_counter = drop_counter
        self.error_counter = error_counter

    def put(self, item: T) -> bool:
        """Queue ``item`` if there is room (never waits); False and one counted drop if not."""
        if self._q.qsize() >= self.maxsize:
            self.counters.add(self.drop_counter)
            return False
        self._q.put(item)
        return True

    def put_control(self, item: T) -> None:
        """Queue ``item`` whatever the inbox holds: for the rare items a service must not lose (a setup
        reply, a sample-miss report), which a burst of data must not crowd out."""
        self._q.put(item)

    def guard(self, fn: Callable[..., object]) -> Callable[..., None]:
        """``fn`` as a zenoh callback: its exceptions are counted and logged at debug, never raised."""

        def callback(*args: object) -> None:
            try:
                fn(*args)
            except Exception:
                self.counters.add(self.error_counter)
                log.debug("callback %s failed", getattr(fn, "__name__", fn), exc_info=True)

        return callback

    @property
    def dropped(self) -> int:
        return self.counters.get(self.drop_counter)

    def qsize(self) -> int:
        return self._q.qsize()

    def take(self, limit: int, timeout_s: float = 0.0) -> list[T]:
        """Up to ``limit`` items in order; waits up to ``timeout_s`` for the first one (0: no wait)."""
        out: list[T] = []
        try:
            out.append(self._q.get(timeout=timeout_s) if timeout_s > 0 else self._q.get_nowait())
            while len(out) < limit:
                out.append(self._q.get_nowait())
        except queue.Empty:
            pass
        return out


@dataclass(eq=False)
class Worker(Generic[T]):
    """The one consumer of an :class:`Inbox`: hands every item to ``fn`` in order until ``stop``.

    Between batches of at most ``batch`` items it calls ``tick`` (timers, flushes, status). An
    exception in ``fn`` is counted (``handle_errors``) and logged (the first ten, then every
    1000th); the worker goes on. :meth:`run` works in the calling thread, :meth:`start` on its own;
    after ``stop`` both hand what is still queued to ``fn`` (``drain``) or leave it, and
    :attr:`left` says how many items were not handled.
    """

    inbox: Inbox[T]
    fn: Callable[[T], object]
    stop: threading.Event
    tick: Callable[[], object] | None = None
    idle_s: float = 0.02
    batch: int = 2000
    name: str = "worker"
    left: int = field(default=0, init=False)
    _thread: threading.Thread | None = field(default=None, init=False, repr=False)

    def run(self, *, drain: bool = True) -> int:
        """Work until ``stop`` is set, then drain (or not); returns :attr:`left`."""
        while not self.stop.is_set():
            self.step(self.idle_s)
        return self.finish(drain=drain)

    def step(self, timeout_s: float = 0.0) -> int:
        """One batch (waiting up to ``timeout_s`` for its first item), then ``tick``; items handled."""
        items = self.inbox.take(self.batch, timeout_s)
        for item in items:
            self.handle(item)
        if self.tick is not None:
            self.tick()
        return len(items)

    def handle(self, item: T) -> None:
        """One item; a failure is counted and logged, never fatal."""
        try:
            self.fn(item)
        except Exception:
            c = self.inbox.counters
            c.add("handle_errors")
            n = c.get("handle_errors")
            if n <= 10 or n % 1000 == 0:
                log.exception("%s: item %d could not be handled", self.name, n)

    def finish(self, *, drain: bool = True) -> int:
        """After stop: handle what is queued (``drain``) or count it as left; returns :attr:`left`."""
        while items := self.inbox.take(self.batch):
            if drain:
                for item in items:
                    self.handle(item)
            else:
                self.left += len(items)
        return self.left

    def start(self, *, drain: bool = True) -> Worker[T]:
        """Run on a daemon thread named ``name``."""
        self._thread = threading.Thread(target=self.run, kwargs={"drain": drain}, daemon=True, name=self.name)
        self._thread.start()
        return self

    def join(self, timeout_s: float = 5.0) -> bool:
        """Wait for the thread after ``stop`` was set; False if it is still running after ``timeout_s``."""
        if self._thread is None:
            return True
        self._thread.join(timeout_s)
        return not self._thread.is_alive()
