"""One helper for every process a test starts: the console script on loopback or a command in a netns host."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

_TAIL_LINES = 60  # a failure shows the end of the output, where the reason is


def musclemon_cmd(*args: str) -> list[str]:
    """The console script, as an installed user would run it."""
    exe = Path(sys.executable).with_name("musclemon")
    return [str(exe), *args] if exe.exists() else [sys.executable, "-m", "musclemon.cli", *args]


class Proc:
    """A command in its own process group, its output collected line by line.

    ``kill`` ends the whole group, so a service's children never outlive the test.
    """

    def __init__(
        self, argv: list[str], *, name: str | None = None, env: dict[str, str] | None = None, cwd: Path | None = None
    ) -> None:
        self.argv = argv
        self.name = name or Path(argv[0]).name
        self.lines: list[str] = []
        self.started_at = time.monotonic()
        self.proc = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
            cwd=cwd,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    @classmethod
    def musclemon(cls, *args: str, env: dict[str, str] | None = None, cwd: Path | None = None) -> Proc:
        """``musclemon ARGS...`` through the console script, named after its subcommand."""
        return cls(musclemon_cmd(*args), name=args[0] if args else "musclemon", env=env, cwd=cwd)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def tail(self) -> str:
        return "\n".join(self.lines[-_TAIL_LINES:])

    def wait_line(self, needle: str, timeout_s: float = 30.0, *, after: int = 0) -> str:
        """The first line from index ``after`` on that contains ``needle``; fails on exit or deadline."""
        deadline = time.monotonic() + timeout_s
        while True:
            for line in self.lines[after:]:
                if needle in line:
                    return line
            if self.proc.poll() is not None:
                pytest.fail(f"{self.name} exited with {self.proc.returncode} before {needle!r}:\n{self.tail()}")
            if time.monotonic() > deadline:
                pytest.fail(f"{self.name}: no {needle!r} after {timeout_s} s:\n{self.tail()}")
            time.sleep(0.02)

    def send(self, sig: int) -> None:
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 20.0) -> int | None:
        """Signal the group and wait; SIGKILL after ``timeout_s``. Returns the exit code (None if killed)."""
        if self.proc.poll() is None:
            self.send(sig)
        return self.wait(timeout_s)

    def wait(self, timeout_s: float = 20.0) -> int | None:
        """Wait for an exit already asked for (a second SIGTERM would force some services); then kill."""
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None
        finally:
            self.kill()

    def kill(self) -> None:
        self.send(signal.SIGKILL)
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            pass
        self._reader.join(2)
