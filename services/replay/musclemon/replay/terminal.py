"""A replay on a terminal: the space bar pauses and resumes, ``q`` stops, a progress bar on stderr."""

from __future__ import annotations

import sys
import threading
import time
from typing import Any


class Keyboard:
    """Space pauses and resumes, q stops: cbreak mode on a terminal, restored on exit."""

    def __init__(self, stop: threading.Event) -> None:
        self.paused = threading.Event()
        self._stop = stop
        self._old: Any = None

    def __enter__(self) -> Keyboard:
        import termios
        import tty

        fd = sys.stdin.fileno()
        self._old = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        threading.Thread(target=self._read, daemon=True, name="replay-keys").start()
        return self

    def _read(self) -> None:
        import select

        while not self._stop.is_set():
            r, _, _ = select.select([sys.stdin], [], [], 0.1)
            if not r:
                continue
            ch = sys.stdin.read(1)
            if ch == " ":
                if self.paused.is_set():
                    self.paused.clear()
                else:
                    self.paused.set()
            elif ch in ("q", "\x03"):
                self._stop.set()

    def __exit__(self, *exc: object) -> None:
        import termios

        if self._old is not None:
            termios.tcsetattr(sys.stdin.fileno(), termios.TCSADRAIN, self._old)


class Progress:
    def __init__(self, total_s: float, enabled: bool) -> None:
        self.total_s = max(total_s, 1e-9)
        self.enabled = enabled
        self._next = 0.0

    def show(self, pos_s: float, n: int, paused: bool, *, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now < self._next and not force:
            return
        self._next = now + 0.2
        frac = min(1.0, max(0.0, pos_s / self.total_s))
        width = 30
        bar = "#" * int(frac * width) + "." * (width - int(frac * width))
        state = " PAUSED (space resumes)" if paused else ""
        sys.stderr.write(f"\r[{bar}] {frac * 100:5.1f}% {pos_s:8.1f}/{self.total_s:.1f} s {n:8d} msgs{state}   ")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()
