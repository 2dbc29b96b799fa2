"""Device time → host time: offset and drift estimated continuously, host times strictly monotonic.

The device stamps each sample with its own clock (``micros()``, unwrapped to int64 ns by
:mod:`musclemon.acquisition.stream`); the host knows only when the line *arrived*. Arrival =
device time × (1 + drift) + offset + delay, with a delay ≥ 0 that varies (USB polling, scheduling,
lines read in chunks). The estimator tracks the lower envelope of ``arrival − device time``, which
is the least-delayed samples (docs/adr/0041-device-clock-mapping.md):

* the samples are cut into windows of ``window_s`` of device time; each window keeps its minimum of
  ``arrival − device`` (one point of the lower envelope);
* the drift is the least-squares slope of the last ``n_windows`` window minima, clamped to
  ``±max_drift_ppm`` (a crystal is within ±100 ppm, a ceramic resonator within ±0.5 %);
* the offset is the line through those minima, shifted down so no recent minimum lies below it.

Host time of a sample = device time mapped through the current estimate, then clamped: never after
its arrival (causality) and always at least 1 ns after the previous sample (monotonic). A new device
session (reset, reconnect) restarts the estimate and is flagged as a clock step.

Host times are UTC: host monotonic time plus a wall-clock anchor fixed at start, so a wall clock
step (NTP) never makes the stream go backwards.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np

NS_PER_S = 1_000_000_000


class WallAnchor:
    """Maps ``time.monotonic_ns()`` to UTC ns with one offset read at start (never steps)."""

    def __init__(self) -> None:
        self.offset_ns = time.time_ns() - time.monotonic_ns()

    def utc_ns(self, monotonic_ns: int | np.ndarray) -> int | np.ndarray:
        return monotonic_ns + self.offset_ns


class ClockMapper:
    """Continuous estimate of the device-to-host clock mapping.

    Parameters
    ----------
    window_s : float
        Device-time length of one envelope window, s (default 2 s).
    n_windows : int
        How many window minima the drift fit uses (default 30, i.e. one minute).
    max_drift_ppm : float
        Bound on |drift|, parts per million (default 20000 = 2 %); a larger apparent drift (a
        time-compressed simulation, a device whose clock runs wrong) is clamped and counted.

    Attributes
    ----------
    offset_ns : float
        Host monotonic ns at device time 0 under the current estimate.
    drift : float
        Dimensionless rate error: host ns per device ns minus 1.
    """

    def __init__(self, *, window_s: float = 2.0, n_windows: int = 30, max_drift_ppm: float = 20000.0) -> None:
        self.window_ns = int(window_s * NS_PER_S)
        self.max_drift = max_drift_ppm * 1e-6
        self._minima: deque[tuple[float, float]] = deque(maxlen=int(n_windows))
        self.drift_clamped = 0
        self._last_host_ns: int | None = None  # kept across restarts: host time never goes back
        self.restart()

    def restart(self) -> None:
        """Forget the estimate (new device session): the next sample is a clock step.

        The last host time is kept, so host times stay strictly increasing across sessions.
        """
        self._minima.clear()
        self._win_start: int | None = None
        self._win_index = 0
        self._win_min_t = 0.0
        self._win_min_d = float("inf")
        self.offset_ns = float("nan")
        self.drift = 0.0
        self.step_pending = True

    @property
    def last_host_ns(self) -> int | None:
        return self._last_host_ns

    def map(self, t_device_ns: np.ndarray, t_arrival_ns: np.ndarray | int) -> np.ndarray:
        """Host monotonic ns of each sample.

        Parameters
        ----------
        t_device_ns : (n,) int64 ndarray
            Unwrapped device times, ns, non-decreasing within the session.
        t_arrival_ns : (n,) int64 ndarray or int
            Host monotonic ns at which each sample's line was read (one value for a chunk).

        Returns
        -------
        (n,) int64 ndarray
            Host monotonic ns, strictly increasing across calls and never after arrival.
        """
        t_dev = np.asarray(t_device_ns, dtype=np.int64)
        n = t_dev.shape[0]
        arr = np.broadcast_to(np.asarray(t_arrival_ns, dtype=np.int64), (n,))
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        self._update(t_dev, arr)
        pred = (self.offset_ns + t_dev.astype(np.float64) * (1.0 + self.drift)).astype(np.int64)
        out = np.minimum(pred, arr)
        # Strictly increasing: a running maximum with +1 ns per sample, seeded by the last output.
        idx = np.arange(n, dtype=np.int64)
        floor = out - idx
        if self._last_host_ns is not None:
            floor[0] = max(int(floor[0]), self._last_host_ns + 1)
        out = np.maximum.accumulate(floor) + idx
        self._last_host_ns = int(out[-1])
        return out

    def _update(self, t_dev: np.ndarray, arr: np.ndarray) -> None:
        d = (arr - t_dev).astype(np.float64)
        if self._win_start is None:
            self._win_start = int(t_dev[0])
            self._win_index = 0
            self.offset_ns = float(d.min())
        # Feed the window minima; a chunk may span window boundaries.
        win = (t_dev - self._win_start) // self.window_ns
        changed = False
        w_first, w_last = int(win[0]), int(win[-1])
        if w_first == w_last == self._win_index:
            # Common case (a few lines of one read): all in the open window.
            i = int(np.argmin(d))
            if float(d[i]) < self._win_min_d:
                self._win_min_d, self._win_min_t = float(d[i]), float(t_dev[i])
            windows: list[int] = []
        else:
            windows = np.unique(win).tolist()
        for w in windows:
            if w > self._win_index:
                self._close_window()
                self._win_index = w
                changed = True
            sel = win == w
            i = int(np.argmin(d[sel]))
            if float(d[sel][i]) < self._win_min_d:
                self._win_min_d, self._win_min_t = float(d[sel][i]), float(t_dev[sel][i])
        if changed or not self._minima:
            self._fit()
        # The open window's minimum can only lower the offset (less delay seen).
        current = self.offset_ns + self._win_min_t * self.drift
        if self._win_min_d < current:
            self.offset_ns += self._win_min_d - current

    def _close_window(self) -> None:
        if np.isfinite(self._win_min_d):
            self._minima.append((self._win_min_t, self._win_min_d))
        self._win_min_d = float("inf")
        self._win_min_t = 0.0

    def _fit(self) -> None:
        pts = list(self._minima)
        if np.isfinite(self._win_min_d):
            pts.append((self._win_min_t, self._win_min_d))
        if not pts:
            return
        t = np.array([p[0] for p in pts])
        d = np.array([p[1] for p in pts])
        if len(pts) >= 3 and np.ptp(t) > 0:
            slope = float(np.polyfit(t - t.mean(), d, 1)[0])
            if abs(slope) > self.max_drift:
                self.drift_clamped += 1
                slope = float(np.clip(slope, -self.max_drift, self.max_drift))
            self.drift = slope
        # Lower envelope: the line with this slope lying at or below every minimum.
        self.offset_ns = float(np.min(d - t * self.drift))
