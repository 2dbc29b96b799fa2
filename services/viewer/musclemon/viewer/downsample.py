"""Time-grid decimation of the overview series, so a 12-hour shift stays small (ADR 0061).

A stream of samples at times ``t_ns`` keeps the first sample of each period of ``period_ns``
(bucket ``t_ns // period_ns``) that is later than the last kept one. The result is independent of how
the stream is cut into batches, never has two samples in one bucket, and keeps samples exactly (no
averaging, so a plotted value is a value the estimator produced).
"""

from __future__ import annotations

import numpy as np


class Decimator:
    """Keep at most one sample per ``period_ns`` bucket of a stream of increasing times.

    Parameters
    ----------
    period_ns : bucket width in nanoseconds (1e9 / rate_hz); 0 keeps every sample.
    """

    def __init__(self, period_ns: int) -> None:
        if period_ns < 0:
            raise ValueError(f"decimation period {period_ns} ns is negative")
        self.period_ns = int(period_ns)
        self._last_bucket: int | None = None

    @classmethod
    def from_rate(cls, rate_hz: float) -> Decimator:
        """A decimator for ``rate_hz`` samples per second (``rate_hz <= 0`` or inf: keep every sample)."""
        if not np.isfinite(rate_hz) or rate_hz <= 0:
            return cls(0)
        return cls(round(1e9 / rate_hz))

    def reset(self) -> None:
        """Forget the last kept bucket (after a device reset, when times may start again)."""
        self._last_bucket = None

    def select(self, t_ns: np.ndarray) -> np.ndarray:
        """Indices of the samples of this batch to keep.

        Parameters
        ----------
        t_ns : (n,) int64 ndarray, sample times (ns). Samples earlier than the last kept bucket are dropped.

        Returns
        -------
        (k,) intp ndarray of indices into ``t_ns``, increasing.
        """
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        if t.size == 0:
            return np.zeros(0, dtype=np.intp)
        if self.period_ns == 0:
            return np.arange(t.size, dtype=np.intp)
        bucket = t // self.period_ns
        start = self._last_bucket if self._last_bucket is not None else int(bucket[0]) - 1
        # Highest bucket seen before each sample: a sample out of order never opens an earlier bucket.
        seen = np.maximum.accumulate(np.concatenate([np.array([start], dtype=np.int64), bucket]))
        idx = np.flatnonzero(bucket > seen[:-1])
        self._last_bucket = int(seen[-1])
        return idx
