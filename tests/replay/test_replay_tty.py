"""musclemon replay on a real pseudo-terminal: a progress bar, and the space bar pauses and resumes."""

from __future__ import annotations

import itertools
import os
import pty
import select
import subprocess
import threading
import time

from test_replay import RAW, Collector, make_session

from musclemon import keys

from helpers.proc import musclemon_cmd
from helpers.waiting import wait_for


class _Pty:
    def __init__(self, args: list[str]) -> None:
        self.master, slave = pty.openpty()
        self.proc = subprocess.Popen(
            args,
            stdin=slave,
            stdout=subprocess.PIPE,
            stderr=slave,
            start_new_session=True,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        os.close(slave)
        self.out = ""
        self._lock = threading.Lock()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        while True:
            try:
                r, _, _ = select.select([self.master], [], [], 0.1)
                if r:
                    data = os.read(self.master, 4096).decode(errors="replace")
                    if not data:
                        return
                    with self._lock:
                        self.out += data
                elif self.proc.poll() is not None:
                    return
            except OSError:
                return

    def text(self) -> str:
        with self._lock:
            return self.out

    def send(self, s: str) -> None:
        os.write(self.master, s.encode())

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
        os.close(self.master)


def test_space_pauses_and_resumes_with_a_progress_bar(tmp_path, bus_args, peer_factory) -> None:
    p = make_session(tmp_path / "a.mcap", n_raw=60, spacing_ms=20.0)  # 1.2 s of recording
    sub_s = peer_factory()
    col = Collector(sub_s, keys.ward_expr("w1"))
    term = _Pty(musclemon_cmd("replay", str(p), "--wait-subscribers-s", "10", "--linger-s", "0", *bus_args))
    try:
        wait_for(lambda: len(col.on(RAW)) >= 10, 20, what="replay under way")
        assert "%" in term.text() and "[" in term.text(), "a progress bar on the terminal"
        t_pause = time.monotonic()
        term.send(" ")
        wait_for(lambda: "PAUSED" in term.text(), 5, what="the PAUSED mark")
        n_paused = len(col.on(RAW))
        mark = term.text().count("PAUSED")
        wait_for(lambda: term.text().count("PAUSED") >= mark + 5, 10, what="the bar refreshed while paused")
        assert len(col.on(RAW)) <= n_paused + 1, "nothing is published while paused"
        term.send(" ")
        assert term.proc.wait(30) == 0
        paused_s = time.monotonic() - t_pause
        wait_for(lambda: len(col.on(RAW)) == 60, 10, what="every batch after resuming")
        arrivals = [t for _, t in col.on(RAW)]
        hole_s = max(b - a for a, b in itertools.pairwise(arrivals)) / 1e9
        assert hole_s > 0.2, f"the pause must hold the rest of the timeline back (largest gap {hole_s:.2f} s)"
        assert paused_s > 0.2
    finally:
        term.close()
