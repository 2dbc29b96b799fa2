"""The shared inbox and worker: callbacks never block, drops are counted, order is kept, stop is clean."""

from __future__ import annotations

import threading

import pytest

from musclemon.bus.service import Counters
from musclemon.bus.worker import Inbox, Worker


def test_a_full_inbox_refuses_without_blocking_and_counts_each_drop() -> None:
    c = Counters()
    inbox: Inbox[int] = Inbox(3, c, drop_counter="dropped_here")
    assert [inbox.put(i) for i in range(5)] == [True, True, True, False, False]
    assert c.get("dropped_here") == 2 and inbox.dropped == 2, "two items did not fit"
    assert inbox.take(10) == [0, 1, 2], "the first three kept, in order"


def test_a_control_item_is_queued_even_when_data_filled_the_inbox() -> None:
    counters = Counters()
    box: Inbox[str] = Inbox(2, counters, drop_counter="drops")
    assert box.put("d1") and box.put("d2") and not box.put("d3")
    box.put_control("setup reply")
    assert not box.put("d4"), "data still waits for room"
    assert box.take(10) == ["d1", "d2", "setup reply"] and counters.get("drops") == 2


def test_take_keeps_order_and_honours_the_limit() -> None:
    inbox: Inbox[int] = Inbox(100)
    for i in range(10):
        inbox.put(i)
    assert inbox.take(4) == [0, 1, 2, 3]
    assert inbox.take(100) == [4, 5, 6, 7, 8, 9]
    assert inbox.take(1, timeout_s=0.01) == [], "an empty inbox gives nothing after the wait"


def test_guard_counts_a_callback_exception_instead_of_raising_it() -> None:
    inbox: Inbox[int] = Inbox(1)

    def broken(_sample: object) -> None:
        raise RuntimeError("boom")

    inbox.guard(broken)(object())
    assert inbox.counters.get("callback_errors") == 1


def test_an_inbox_needs_room() -> None:
    with pytest.raises(ValueError, match="maxsize 0"):
        Inbox(0)


def test_worker_thread_handles_in_order_and_drains_at_stop() -> None:
    stop = threading.Event()
    inbox: Inbox[int] = Inbox(10_000)
    got: list[int] = []
    started = threading.Event()
    gate = threading.Event()

    def handle(i: int) -> None:
        started.set()
        gate.wait(5)
        got.append(i)

    w = Worker(inbox, handle, stop, name="test-worker").start()
    for i in range(1000):
        assert inbox.put(i)
    assert started.wait(5), "the worker took the first item"
    stop.set()
    gate.set()
    assert w.join(5), "the worker thread ended after stop"
    assert got == list(range(1000)), "every queued item handled, in order, though stop came first"
    assert w.left == 0


def test_stop_without_drain_reports_what_is_left() -> None:
    stop = threading.Event()
    inbox: Inbox[int] = Inbox(100)
    for i in range(7):
        inbox.put(i)
    stop.set()
    w = Worker(inbox, lambda _i: None, stop)
    assert w.run(drain=False) == 7 and w.left == 7, "nothing handled, seven items reported left"


def test_a_failing_item_is_counted_and_the_worker_goes_on() -> None:
    stop = threading.Event()
    inbox: Inbox[int] = Inbox(100)
    got: list[int] = []

    def handle(i: int) -> None:
        if i == 2:
            raise ValueError("bad item")
        got.append(i)

    for i in range(5):
        inbox.put(i)
    ticks: list[int] = []
    w = Worker(inbox, handle, stop, tick=lambda: ticks.append(1))
    assert w.step() == 5
    assert got == [0, 1, 3, 4] and inbox.counters.get("handle_errors") == 1
    assert ticks == [1], "tick runs after each batch"
