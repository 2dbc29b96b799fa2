"""Health of the estimator: rates and latency over one status period, and the Status message."""

from __future__ import annotations

import time

import numpy as np

from musclemon.bus.service import Counters, make_status
from musclemon.messages import musclemon_pb2 as pb

SERVICE = "estimator"
MAX_LATENCY_SAMPLES = 100_000
"""Latencies kept per status period (a ward of 1000 beds at 10 batches/s for 10 s)."""


class Health:
    """Counters, gauges and per-period latency of the estimator instance."""

    def __init__(self, *, ward: str, instance: str, counters: Counters) -> None:
        self.ward = ward
        self.instance = instance
        self.counters = counters
        self.started_ns = time.monotonic_ns()
        self._latency_ns: list[int] = []
        self._last_t = time.monotonic()
        self._last_samples = 0
        self._last_dropped = 0
        self._batch_seq = 0

    def record_latency(self, ns: int) -> None:
        """Latency from the raw batch's publication to the publication of its last output (ns)."""
        if len(self._latency_ns) < MAX_LATENCY_SAMPLES:
            self._latency_ns.append(ns)

    def status(
        self, *, beds_total: int, beds_served: list[str], backlog: int, pending: int, busy_s: float = 0.0
    ) -> pb.Status:
        """The Status of the period since the last call (resets the period)."""
        now = time.monotonic()
        dt = max(now - self._last_t, 1e-9)
        samples = self.counters.get("samples_out")
        dropped = self.counters.get("dropped_batches")
        sps = (samples - self._last_samples) / dt
        dropped_now = dropped - self._last_dropped
        self._last_t, self._last_samples, self._last_dropped = now, samples, dropped
        lat = np.asarray(self._latency_ns, dtype=float) * 1e-9
        self._latency_ns = []
        c = self.counters
        c.set_gauge("beds_served", len(beds_served))
        c.set_gauge("beds_known", beds_total)
        c.set_gauge("samples_per_s", sps)
        c.set_gauge("input_backlog", backlog)  # raw batches of the period's largest worker round
        c.set_gauge("pending_batches", pending)
        c.set_gauge("worker_busy_pct", 100.0 * busy_s / dt)  # the worker's share of the period in rounds
        if lat.size:
            c.set_gauge("latency_p50_s", float(np.percentile(lat, 50)))
            c.set_gauge("latency_p99_s", float(np.percentile(lat, 99)))
            c.set_gauge("latency_max_s", float(lat.max()))
        for name in ("dropped_batches", "solver_failures", "decode_errors", "chain_errors", "callback_errors"):
            c.add(name, 0)  # always present, so a reader can rely on the key
        level = pb.LEVEL_INFO
        text = f"serving {len(beds_served)} of {beds_total} beds, {sps:.0f} samples/s, backlog {backlog}"
        if dropped_now:
            level = pb.LEVEL_WARNING
            text += (
                f"; dropped {dropped_now} raw batches in the last {dt:.1f} s"
                " (input ring full, or lost upstream beyond recovery)"
            )
        msg = make_status(
            ward=self.ward,
            service=SERVICE,
            instance=self.instance,
            counters=c,
            started_ns=self.started_ns,
            level=level,
            text=text,
            beds=sorted(beds_served, key=_bed_order),
            batch_seq=self._batch_seq,
        )
        self._batch_seq += 1
        return msg


def _bed_order(bed: str) -> tuple[int, int, str]:
    return (0, int(bed), "") if bed.isdigit() else (1, 0, bed)
